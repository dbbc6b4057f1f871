"""NavigationModel: the trained navigation system of paper Fig. 1 — front-ends, regularised OI-ELM
read-out and boosted information-extreme turn classifier.

- ``fit`` trains it by the recipe of ``training.fit`` (one function a step).
- At run time it is **stateless**: whoever feeds it (the streaming ``runtime.stream.Navigator``,
  or ``predict_sequence`` over a whole prepared sequence) computes what ``inputs``
  (:class:`training.inputs.InputSpec`) asks for and calls ``decide`` with
  :class:`training.inputs.ModelInputs` (motion features and g in, motion and turn out). The
  corrector's geometric input g of a partner's unit motions is ``geometric_input``.
- ``save`` / ``load`` go through the model file code (``training.modelfile``).

**Motion over height.** Flow over the ground measures translation over camera height (DESIGN.md
section 8), so the model learns and decides the motion in units of the camera's height above the
ground: ``decide`` returns (dx/h, dz/h, yaw), the corrector's g is in the same units, and whoever
feeds the model multiplies dx and dz by the height of the camera at the start of each motion
(the previous frame's). A model trained on KITTI at 1.65 m thus gives metric motion at 5 m.
Without a height the model's ``reference_height_`` (the median training height) is used: the
scale is then the training camera's.

The **warm-up rule**, one for every path: before the first full stack (frames 1..K1-2) the
motion is the mean training motion (``warmup_motion_h`` times the height), or in corrector
mode the partner's scaled motion g of that frame (the corrector's output with no correction);
frame 0 has none.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.config import RootConfig
from sparsenav.errors import DataError, UsageError
from sparsenav.models.labels import N_CLASSES
from sparsenav.training.geometric import fill_geometric, max_yaw_rad
from sparsenav.training.inputs import InputSpec, ModelInputs, Prediction, classifier_matrix, readout_matrix

__all__ = ["NavigationModel", "Prediction", "prepared_for", "blas_limit"]

_BATCH = 32


def blas_limit(n: int | None):
    """Context limiting the BLAS / OpenMP thread pools to ``n`` threads (None: unchanged)."""
    if n is None:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=int(n))


def prepared_for(seq: Any, cfg: RootConfig, progress: bool) -> Any:
    """A ``PreparedSequence`` as the model needs it (a raw ``Sequence`` is prepared here)."""
    if hasattr(seq, "images") and hasattr(seq, "valid_indices"):
        return seq
    from sparsenav.data.preprocess import prepare

    return prepare(seq, cfg.preprocess, progress=progress, motion=cfg.motion)


def _motion_level(prepared: Any) -> np.ndarray | None:
    """The camera-to-level rotations of a prepared sequence's frames (None: no attitude)."""
    return prepared.level_rotations() if hasattr(prepared, "level_rotations") else None


def _memberships5(clf: Any, X: np.ndarray) -> np.ndarray:
    """Normalised memberships over the 5 classes (absent training classes get 0)."""
    p = np.asarray(clf.predict_proba(X), float)
    classes = np.asarray(getattr(clf, "classes_", np.arange(p.shape[1]))).astype(int)
    out = np.zeros((len(X), N_CLASSES))
    out[:, classes] = p
    return out


class NavigationModel:
    """The navigation system of Fig. 1 (see the module docstring).

    Trained attributes: ``readout_`` (``training.readout.ReadOut``), ``classifier_``,
    ``mean_speed_`` (metres per frame) and ``mean_motion_`` (3,) of the training sequences,
    the same in units of camera height ``mean_speed_h_`` / ``mean_motion_h_``,
    ``reference_height_`` (metres: the median training height, the unit of a run without a
    height) and ``training_heights_`` (their range and sources), ``block_shares_``,
    ``summary_``, ``annealing_history_``; with codes ``extractor_`` and its stored arrays
    ``extractor_arrays_`` / ``extractor_meta_``.
    """

    def __init__(self, cfg: RootConfig | None = None) -> None:
        self.config = cfg if cfg is not None else RootConfig()
        self.name = "model"

    # -- what it is ------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.config.training.mode

    @property
    def k1(self) -> int:
        return self.config.extractor.k1

    @property
    def feature_set(self) -> str:
        return self.config.training.features

    @property
    def uses_motion(self) -> bool:
        return "motion" in self.feature_set

    @property
    def uses_codes(self) -> bool:
        return "codes" in self.feature_set

    @property
    def partner(self) -> str | None:
        """The corrector's geometric partner (``orb`` or ``flow``), None in standalone mode."""
        return self.config.training.partner if self.mode == "corrector" else None

    @property
    def prior(self) -> str | None:
        """Standalone mode's geometric prior (``ground``: the ground estimate's motion over height), or None."""
        p = self.config.training.prior
        return p if (self.mode == "standalone" and p != "none") else None

    @property
    def max_geometric_yaw(self) -> float | None:
        """A partner's frame turning by more than this (rad) is an outlier (``training.geometric_max_yaw_deg``)."""
        return max_yaw_rad(self.config.training.geometric_max_yaw_deg)

    @property
    def inputs(self) -> InputSpec:
        """What a stream must compute for this model (``training.inputs``)."""
        m = self.config.motion
        cols: tuple[int, ...] = ()
        if self.uses_motion:
            from sparsenav.motion.features import feature_names
            from sparsenav.training.frontends import classifier_columns

            cols = tuple(int(c) for c in classifier_columns(list(feature_names(m)), m.classifier_inputs, m.classifier_flows))
        return InputSpec(k1=self.k1, codes=self.uses_codes, motion=self.uses_motion, readout_flows=m.readout_flows,
                         classifier_flows=m.classifier_flows, classifier_columns=cols, partner=self.partner,
                         prior=self.prior, partner_scale=self.config.training.partner_scale)

    def motion_size(self, camera: Any) -> tuple[int, int]:
        """The ``(width, height)`` of the motion front-end's frames for a raw camera."""
        return self.config.motion.working_size(int(camera.width), int(camera.height))

    @property
    def warmup_motion_h(self) -> np.ndarray:
        """The motion reported before the first full stack, in units of camera height: the mean training motion."""
        self.check_fitted()
        return np.asarray(self.mean_motion_h_, float).copy()

    def check_fitted(self) -> None:
        if not hasattr(self, "readout_"):
            raise UsageError("This NavigationModel is not trained yet: call fit() or load a model file.")

    def check_config(self) -> None:
        m = self.config.motion
        if self.uses_motion and max(m.readout_flows, m.classifier_flows) > self.k1 - 1:
            raise UsageError(f"motion.readout_flows and motion.classifier_flows must be at most K1-1 = {self.k1 - 1} "
                             f"(the flows of a stack), got {m.readout_flows} and {m.classifier_flows}.")

    def new_classifier(self):
        """An untrained turn classifier of this configuration."""
        from sparsenav.models.infoextreme import BoostedInformationExtremeClassifier

        c = self.config.classifier
        return BoostedInformationExtremeClassifier(n_estimators=c.n_estimators, max_depth=c.max_depth, tol=c.tol,
                                                   zeta=c.zeta, random_state=c.random_state)

    # -- training ----------------------------------------------------------------------------------
    def fit(self, sequences: list, geometric: list[np.ndarray] | None = None, progress: bool = True, *,
            init: NavigationModel | None = None, anneal: bool | None = None, checkpoint: str | Path | None = None,
            resume: str | Path | None = None) -> NavigationModel:
        """Train on ``sequences`` (``PreparedSequence`` list, prepared with ``motion=cfg.motion`` when
        the model reads motion; raw ``Sequence`` objects are prepared here) by ``training.fit``.

        ``geometric``: per sequence the frame-aligned ORB unit motions ``(N,3)`` (corrector mode with
        the ``orb`` partner). ``init``: start from that model's dictionaries (GSCNG skipped; annealed
        again only when ``anneal`` is True). ``anneal`` defaults to ``training.annealing.enabled``
        (or False with ``init``). ``checkpoint``/``resume``: annealing checkpoint file to write /
        continue from.
        """
        from sparsenav.training.fit import fit_model

        with blas_limit(self.config.training.blas_threads):
            return fit_model(self, sequences, geometric, progress, init=init, anneal=anneal, checkpoint=checkpoint,
                             resume=resume)

    def reference_complexity(self) -> int:
        """C_min of a single training (codes models): this architecture at the smallest K1 of the sweep and K2."""
        from sparsenav.training.codes import reference_complexity

        if not hasattr(self, "extractor_"):
            raise UsageError("This model has no convolutional network (training.features is 'motion').")
        return reference_complexity(self.extractor_, self.config)

    # -- the decision (stateless) ------------------------------------------------------------------------
    def decide(self, x: ModelInputs) -> Prediction:
        """Motion (in units of camera height: dx/h, dz/h, yaw) and turn of the samples of ``x`` (the read-out
        of eq. 16-18 and the memberships of eq. 5)."""
        X = readout_matrix(x.motion, x.codes, None if self.prior is not None else x.g)  # a prior gates, it is no input
        y = self.readout_.predict(X, x.g, x.tilt, x.heights, x.g_out)
        mem = _memberships5(self.classifier_, classifier_matrix(x.motion_classifier, x.codes))
        return Prediction(motions=np.asarray(y, float), turn=np.argmax(mem, axis=1).astype(int), memberships=mem)

    def codes(self, stacks: np.ndarray) -> np.ndarray:
        """Sparse-code features ``(n, C)`` float32 of stacks ``(n, K1, H, W)`` in [0, 1] (in batches)."""
        return np.concatenate([np.asarray(self.extractor_.transform(stacks[b : b + _BATCH]), np.float32)
                               for b in range(0, len(stacks), _BATCH)])

    def geometric_input(self, unit_motions: np.ndarray, prev: np.ndarray | None = None) -> np.ndarray:
        """The corrector's geometric input g ``(n,3)`` in units of camera height, of frame-aligned unit motions
        ``(n,3)``: scaled by the mean training speed over height, failures and rotation outliers holding the
        previous g (``prev`` before the first row; straight ahead at the mean speed when None). No ground truth
        is used."""
        speed = getattr(self, "mean_speed_h_", None)
        if speed is None:
            raise UsageError("geometric_input needs a fitted model (its mean training speed).")
        return fill_geometric(np.asarray(unit_motions, float), float(speed), self.max_geometric_yaw, prev)

    def ground_input(self, ground: Any, level: np.ndarray | None = None, prev: np.ndarray | None = None,
                     level_prev: np.ndarray | None = None, yaw_fallback: np.ndarray | None = None,
                     heading: np.ndarray | None = None, hold_weak: bool = False,
                     levelled: np.ndarray | None = None, heights: np.ndarray | None = None,
                     prev_height: float | None = None) -> np.ndarray:
        """The ground prior g ``(n,3)`` in units of camera height of frame-aligned ground estimates (a
        ``motion.ground.GroundTrack`` or anything with its ``t_over_h``, ``rotation``, ``normal``, ``standstill``
        and ``confidence``; ``training.geometric.ground_motion_h``): standstill frames are zero motion; frames
        not measured hold the previous g (``prev`` before the first; the mean training motion when None), but
        for their yaw, which is ``heading`` ``(n,)`` where it is finite (the autopilot's heading change,
        ``heading_change``: its gyro measures a turn the camera cannot see), else ``yaw_fallback`` ``(n,)``
        (the flow's rotation fitted above the horizon, ``yaw_fallback``). With ``hold_weak`` (the prior outside
        the read-out's domain, where it is the motion alone: ``ModelInputs.g_out``), frames measured with a
        confidence below ``training.prior_min_confidence`` hold the previous translation and keep their own
        yaw (or the heading where given): a weak fit's rotation is still good (far points fix it), its
        translation is not (a strip of far ground between walls reads the speed 1.3-1.8 times the truth). In
        the domain the read-out corrects such frames, and holding them there costs the read-out (validated:
        docs/decisions.md, "The ground prior and its gated read-out"). ``levelled``: the planar motions
        ``ground_motion_h`` gives for these rows, when the caller has them already (a stream computes them once
        a frame). Where the track has ``carried`` translations (``motion.carry``: the scale carried through the
        scene's depths where the ground is not trusted), with ``hold_weak`` (outside the domain) a frame whose
        ground is not measured, a weak frame and a confident frame the scene's depths contradict (a wall ahead)
        take it instead of holding; a weak frame without a carried translation holds (validated on the flights:
        docs/decisions.md, "Scale carried through the scene"). In the domain a lost frame holds (the carried
        translation was worse there at two and three times the training speed, the same). ``heights`` ``(n,)``: the height each row's motion is scaled by (``step_heights``; ``prev_height``
        that of ``prev``): a held translation keeps its speed in metres, not in units of height (a drone that
        climbs from 12 to 14 m while its ground is lost does not speed up by a sixth); None: the same height
        throughout."""
        from sparsenav.training.geometric import ground_motion_h, hold

        if levelled is None:
            m, _ = ground_motion_h(ground.t_over_h, ground.rotation, ground.normal, level, level_prev)
        else:
            m = np.array(levelled, float).reshape(-1, 3)
        missing = ~np.all(np.isfinite(m), axis=1)
        still = np.asarray(ground.standstill, bool)
        thr = float(self.config.training.prior_min_confidence)
        conf = getattr(ground, "confidence", None)
        weak = np.zeros(len(m), bool)
        if hold_weak and thr > 0 and conf is not None:
            weak = ~missing & (np.asarray(conf, float).reshape(-1) < thr) & ~still
        own_yaw = m[:, 2].copy()
        # the translation carried through the scene (``motion.carry``) where the ground is not trusted, outside the
        # domain only (weak frames included); in it a lost frame holds: carried there, the loso folds run at twice
        # and three times their speed lost 1.7 and 2.7 points of t_err (docs/decisions.md)
        carried = getattr(ground, "carried", None)
        sub = np.zeros(len(m), bool)
        if carried is not None and hold_weak:
            c = np.asarray(carried, float).reshape(-1, 3)
            want = np.all(np.isfinite(c), axis=1) & ~still
            if np.any(want):  # (levelled only when some row takes it: a stream calls this twice a frame)
                rot = np.asarray(ground.rotation, float).reshape(-1, 3)
                nrm = np.asarray(ground.normal, float).reshape(-1, 3)
                cm, _ = ground_motion_h(c, rot, nrm, level, level_prev)
                sub = want & np.all(np.isfinite(cm[:, :2]), axis=1)
                m[sub, :2] = cm[sub, :2]
                m[sub & missing, 2] = 0.0  # a placeholder: the yaw of a frame whose ground is lost comes below
        held = weak & ~sub  # a weak frame with a carried translation is not held; its yaw follows the weak rule
        m[held] = np.nan
        m[still] = 0.0
        start = np.array(self.mean_motion_h_ if prev is None else prev, float).reshape(3)
        h = None if heights is None else np.asarray(heights, float).reshape(-1)
        if h is not None and len(h) != len(m):
            raise DataError(f"ground_input needs one height per row, got {len(h)} for {len(m)} rows.")
        if h is not None:
            ok = np.isfinite(h) & (h > 0)  # row 0 of a sequence has no step: its neighbour's height
            h = np.interp(np.arange(len(h)), np.flatnonzero(ok), h[ok]) if ok.any() else None
        if h is not None:  # hold metres, not units of height
            m[:, :2] *= h[:, None]
            start[:2] *= h[0] if prev is None or prev_height is None else float(prev_height)
        out = hold(m, start=start)
        if h is not None:
            out[:, :2] /= h[:, None]
        out[weak, 2] = own_yaw[weak]
        lost = missing & ~still
        if yaw_fallback is not None:
            fb = np.asarray(yaw_fallback, float).reshape(-1)
            use = lost & np.isfinite(fb)
            out[use, 2] = fb[use]
        if heading is not None:
            hd = np.asarray(heading, float).reshape(-1)
            use = (lost | weak) & np.isfinite(hd)
            out[use, 2] = hd[use]
        return out

    def yaw_fallback(self, features: np.ndarray) -> np.ndarray | None:
        """The rotation about the camera's y axis fitted above the horizon, per frame (``upper_wy`` of the flow
        features ``(n, F)``), or None when the features have no geometric group: the yaw of a frame whose
        ground is not measured when there is no attitude (it under-reads a fast turn: 10 degrees a frame read
        as 1.5 on the drone flight)."""
        from sparsenav.motion.features import feature_names

        names = feature_names(self.config.motion)
        if "upper_wy" not in names:
            return None
        return np.asarray(features, float).reshape(-1, len(names))[:, names.index("upper_wy")]

    @staticmethod
    def heading_change(attitudes: np.ndarray | None, prev_attitude: np.ndarray | None = None) -> np.ndarray | None:
        """The autopilot's heading change into each frame ``(n,)``, radians wrapped to (-pi, pi], of attitudes
        ``(n, 3)`` (roll, pitch, yaw per frame; ``prev_attitude`` the frame before the first, else row 0 is NaN);
        a right turn is positive, as the planar yaw of the motion. None for None."""
        if attitudes is None:
            return None
        a = np.asarray(attitudes, float).reshape(-1, 3)[:, 2]
        p0 = np.nan if prev_attitude is None else float(np.asarray(prev_attitude, float).reshape(3)[2])
        prev = np.concatenate([[p0], a[:-1]])
        return np.angle(np.exp(1j * (a - prev)))

    @staticmethod
    def camera_tilt(ground: Any, level: np.ndarray | None = None) -> np.ndarray:
        """Per frame how far the camera is from a level car's ``(n, 2)``, radians: its tilt from level (from the
        attitude's gravity, ``level``, when given, else from the ground normal the estimate measured) and its
        rotation about the camera's own x and z axes a frame (pitch and roll rates, from the ground estimate);
        0 where there is no estimate. The domain gate of the learned correction (``gated_correction``)."""
        from sparsenav.geometry import gravity_in_camera

        n = gravity_in_camera(np.asarray(level, float)) if level is not None else np.asarray(ground.normal, float)
        ny = np.asarray(n, float).reshape(-1, 3)[:, 1]
        ny = ny if np.isfinite(ny).all() else np.nan_to_num(ny, nan=1.0)  # (nan_to_num's cost when there is nothing to do)
        tilt = np.arccos(np.clip(ny, -1.0, 1.0))
        w = np.asarray(ground.rotation, float).reshape(-1, 3)
        w = w if np.isfinite(w).all() else np.nan_to_num(w)
        return np.stack([tilt, np.hypot(w[:, 0], w[:, 2])], axis=1)

    def partner_input(self, unit_motions: np.ndarray, speed_h: np.ndarray, prev_unit: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
        """A corrector's g ``(n,3)`` with the ground estimate's speed (``training.partner_scale: ground``): the
        partner's unit motions, held over failures and rotation outliers as ``geometric_input`` holds them
        (``prev_unit`` before the first), times ``speed_h`` ``(n,)`` (the ground's speed over height, per frame).
        Returns ``(g, held unit motions)``."""
        u = fill_geometric(np.asarray(unit_motions, float), 1.0, self.max_geometric_yaw, prev_unit)
        g = u.copy()
        g[:, :2] *= np.asarray(speed_h, float).reshape(-1, 1)
        return g, u

    def ground_speed_h(self, ground: Any, level: np.ndarray | None = None, prev: np.ndarray | None = None,
                       level_prev: np.ndarray | None = None, levelled: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
        """The ground estimate's planar speed over height ``(n,)`` (held over unmeasured frames, 0 at standstill)
        and the held ground motions ``(n,3)`` it comes from (``ground_input``)."""
        gm = self.ground_input(ground, level, prev, level_prev, levelled=levelled)
        return np.hypot(gm[:, 0], gm[:, 1]), gm

    def step_heights(self, prepared: Any, heights: np.ndarray | None = None) -> np.ndarray:
        """``(N,)`` the height each frame's motion is scaled by: ``heights`` (per frame, metres) or the
        sequence's own, taken at the start of the motion (row i: frame i-1), else the reference height."""
        if heights is not None:
            h = np.asarray(heights, float)
            if h.shape != (len(prepared),):
                raise DataError(f"{len(h)} heights for the {len(prepared)} frames of {prepared.name}.")
            out = np.full(len(h), np.nan)
            out[1:] = h[:-1]
            return out
        return prepared.step_heights(default=self.reference_height_)

    # -- batch inference -------------------------------------------------------------------------------
    def predict(self, stacks: np.ndarray, geometric: np.ndarray | None = None,
                heights: np.ndarray | None = None) -> Prediction:
        """Metric motion and turn per stack ``(n, K1, H, W)`` float32 in [0,1] (models reading codes only; a
        model with motion features needs the frames' flow: use ``predict_sequence`` or the stream).
        ``heights`` ``(n,)``: the camera height at the start of each stack's motion (default: the
        reference height)."""
        self.check_fitted()
        if self.inputs.motion_frames:
            raise UsageError("This model reads motion (optical flow between frames): use predict_sequence() or the stream "
                             "(sparsenav.runtime.stream.Navigator).")
        stacks = np.asarray(stacks, np.float32)
        if stacks.ndim != 4 or stacks.shape[1] != self.k1:
            raise DataError(f"predict expects stacks of shape (n, {self.k1}, H, W), got {stacks.shape}.")
        g = None
        if self.mode == "corrector":
            if geometric is None:
                raise UsageError("A corrector-mode model needs the geometric (ORB) motion of every stack.")
            g = self.geometric_input(np.asarray(geometric, float).reshape(-1, 3))
        from sparsenav.training.samples import metric

        p = self.decide(ModelInputs(codes=self.codes(stacks), g=g))
        h = np.full(len(stacks), self.reference_height_) if heights is None else np.asarray(heights, float).reshape(-1)
        p.motions = metric(p.motions, h)
        return p

    def geometric_unit_motions(self, prepared: Any, geometric: np.ndarray | None = None,
                               heights: np.ndarray | None = None) -> np.ndarray | None:
        """The partner's unit motions ``(N,3)`` for a sequence: ``geometric`` (ORB) or the flow odometry (on the
        track of ``heights``, ``motion_track``)."""
        if self.mode != "corrector":
            return None
        if self.partner == "flow":
            from sparsenav.training.frontends import motion_track

            return motion_track(prepared, self.config, with_partner=True, heights=heights).partner.unit_motions()
        if geometric is None:
            raise UsageError("A corrector-mode model with the ORB partner needs the geometric (ORB) motions of the sequence.")
        return np.asarray(geometric, float)

    def predict_sequence(self, prepared: Any, geometric: np.ndarray | None = None, progress: bool = False,
                         heights: np.ndarray | None = None):
        """Frame-aligned metric ``(motions (N,3), turns (N,), memberships (N,5))`` for a ``PreparedSequence``.

        Row 0 of motions is NaN (no previous frame); rows 1..K1-2 (no full stack yet) are the
        warm-up motion (module docstring), with turn -1 and NaN memberships. ``geometric``: the
        ORB unit motions ``(N,3)`` of a corrector with the ORB partner. ``heights``: per frame the
        camera's height in metres (default: the sequence's, else ``reference_height_``).
        """
        with blas_limit(self.config.training.blas_threads):
            return self._predict_sequence(prepared, geometric, progress, heights)

    def _predict_sequence(self, prepared: Any, geometric: np.ndarray | None, progress: bool, heights: np.ndarray | None):
        from sparsenav.training.frontends import motion_track, stacked_flows
        from sparsenav.training.samples import metric

        self.check_fitted()
        prepared = prepared_for(prepared, self.config, progress)
        spec = self.inputs
        N = len(prepared.images)
        v = np.asarray(prepared.valid_indices(self.k1))
        if len(v) == 0:
            raise DataError(f"Sequence {prepared.name} has {N} frames; the model needs at least K1 = {self.k1}.")
        x = ModelInputs()
        g_all = None
        tr = None
        if spec.motion_frames:
            tr = motion_track(prepared, self.config, with_partner=spec.partner == "flow", progress=progress,
                              heights=heights)
        if self.mode == "corrector":
            unit = self.geometric_unit_motions(prepared, geometric, heights)
            if len(unit) != N:
                raise DataError(f"The geometric motions have {len(unit)} rows for {N} frames of {prepared.name}.")
            if spec.ground_scaled:
                g_all = self.partner_input(unit, self.ground_speed_h(tr.ground, _motion_level(prepared))[0])[0]
            else:
                g_all = self.geometric_input(unit)
        elif spec.prior == "ground":
            from sparsenav.training.geometric import ground_motion_h

            level = _motion_level(prepared)
            levelled, _ = ground_motion_h(tr.ground.t_over_h, tr.ground.rotation, tr.ground.normal, level)
            hs = self.step_heights(prepared, heights)
            prior = dict(yaw_fallback=self.yaw_fallback(tr.features),
                         heading=self.heading_change(getattr(prepared, "attitudes", None)), levelled=levelled, heights=hs)
            g_all = self.ground_input(tr.ground, level, **prior)
            x.g_out = self.ground_input(tr.ground, level, hold_weak=True, **prior)[v]
            x.tilt = self.camera_tilt(tr.ground, level)[v]
            x.heights = hs[v]
        if g_all is not None:
            x.g = g_all[v]
        if spec.motion:
            x.motion = stacked_flows(tr.features, v, spec.readout_flows)
            x.motion_classifier = stacked_flows(tr.features, v, spec.classifier_flows)[:, list(spec.classifier_columns)]
        if spec.codes:
            x.codes = np.concatenate([np.asarray(self.extractor_.transform(prepared.stacks(self.k1, v[b : b + _BATCH])),
                                                 np.float32) for b in range(0, len(v), _BATCH)])
        pred = self.decide(x)
        motions = np.full((N, 3), np.nan)
        turns = np.full(N, -1, int)
        mem = np.full((N, N_CLASSES), np.nan)
        motions[v] = pred.motions
        turns[v] = pred.turn
        mem[v] = pred.memberships
        motions[1 : v[0]] = self.warmup_motion_h if g_all is None else g_all[1 : v[0]]
        if tr is not None and tr.ground is not None:  # a camera that does not move does not move the trajectory
            motions[np.asarray(tr.ground.standstill, bool)] = 0.0
        return metric(motions, self.step_heights(prepared, heights)), turns, mem

    # -- persistence --------------------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """One ``.npz`` (arrays) with JSON metadata (format version, config, summary); atomic
        (``training.modelfile.save_model``)."""
        from sparsenav.training.modelfile import save_model

        save_model(self, path)

    @classmethod
    def load(cls, path: str | Path) -> NavigationModel:
        """Load a model file (``allow_pickle=False``); other versions / damaged files raise ``ModelFileError``
        (``training.modelfile.load_model``)."""
        from sparsenav.training.modelfile import load_model

        return load_model(path, cls)
