"""NavigationModel: extractor + orthogonal incremental ELM + turn classifier (paper Fig. 1, section 3).

Training (``fit``), the three stages of section 3:

1. **GSCNG pre-training** of the 4-layer extractor, layer by layer, on the training
   stacks (``ConvSparseExtractor.fit``; patches come from at most ``_MAX_FIT_STACKS``
   training stacks spread evenly over the samples).
2. **Classifier training**, then **fine-tuning of the filters by simulated annealing**
   (Fig. 3, eq. 19) maximising J of eq. 6 (``training.criterion``), the ELM and the
   classifier re-trained at every step.
3. **ELM training** for the displacement (standalone) or its correction (corrector).

Decisions (the paper and DESIGN.md leave them open):

- *Held-out frames.* The last ``elm.holdout_fraction`` of every training sequence's
  samples (a contiguous tail, never a random pick, since neighbouring frames are near
  copies) is held out. A sample of an augmented copy is held out when all its frames
  come from the held-out tail of its original (via ``source_index``), used for training
  when none does, and dropped when it straddles the cut. ε of eq. 6 is the MSE of the
  standardised prediction on these frames; the ELM's node count is chosen on them
  (``elm.select_on_holdout``) **per output** (dx, dz, yaw each take the prefix of hidden
  nodes with the least held-out error, 0 nodes = the training mean), and the final ELM
  is then re-fitted on all samples with the largest of these counts; each output is
  predicted with its own count (one prefix solution per distinct count).
- *Targets* are standardised per component (dx, dz, yaw) with the training mean and
  standard deviation (the ELM also standardises its input columns itself).
- *Annealing state*: the dictionaries of the layers in ``training.annealing.layers``
  (default: layer 4 only, the affordable choice: the maps entering the lowest
  perturbed layer are computed once and cached, every step recomputes only from that
  layer up). After the eq. 19 move every atom is re-normalised to unit length (the
  OMP coding assumes unit atoms); the state kept is the normalised one. During
  annealing ε is measured with an ELM of ``training.annealing.elm_hidden`` nodes (a
  smaller read-out than the final one, so that one step stays a fraction of a second);
  the classifier's decision rules (support vectors, radii and Ē, eq. 13-15) are re-trained
  at each step on its balanced n_z selection with the boosted trees (the binary feature
  induction, fitted once on the pre-trained features) kept fixed: re-growing the trees
  costs ~0.2 s per tree on thousands of features; after the annealing the classifier is
  re-fitted in full (trees and rules) on the fine-tuned features.
- *C_min* in a single training (``reference_complexity``): the complexity of the same
  architecture at the smallest K1 of ``training.sweep.k1s`` and the smallest K2 the
  network has in any of its banks. C does not change during annealing.
- *Corrector mode* (Fig. 1): the geometric input g of frame i is the ORB unit motion
  (``OrbResult.unit_motions()``, failures already held by constant velocity) with its
  translation scaled by the mean training speed (metres per frame, a constant-speed
  prior, so no ground truth at run time); a frame where g is not finite or has zero
  translation reuses the previous g (before the first one: straight ahead at the mean
  speed). The ELM's input is [features, g repeated ceil(F/9) times] (the ELM
  standardises each column and draws weights N(0, 1/N), so three g columns among
  thousands of features would be lost in the random hidden projections; repeated, the
  g block carries a quarter of the pre-activation variance); it learns y - g and
  outputs g + correction.
- *Augmentation* (``augment.mirror``/``reverse``/``skip``): copies made by
  ``PreparedSequence.mirrored()/reversed()/skipped(k)``. In corrector mode g is mirrored
  (dx, yaw negated) or inverted and re-aligned for reversal; frame skipping has no
  matching geometric stream and is not applied in corrector mode (noted in the summary).
- *Label file* (``labels.label_file``): its frame numbers are those of the **first**
  training sequence; it overrides that sequence's labels (and, class-mirrored, those of
  its mirrored copy); the other sequences and time-reversed copies keep the
  ground-truth labels.
- *Frames before K1-1* (no full stack yet) in ``predict_sequence`` repeat the first
  valid prediction (constant motion); ``step`` returns None until K1 frames are buffered.
- Stacks are float32 in [0, 1] (``uint8 / 255``), exactly as ``PreparedSequence.stacks``.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence as Seq

import numpy as np

from sparsenav.config import RootConfig
from sparsenav.errors import DataError, ModelFileError, UsageError
from sparsenav.training.annealing import simulated_annealing
from sparsenav.training.criterion import complex_criterion
from sparsenav.training.modelfile import load_container, save_container

__all__ = ["NavigationModel", "Prediction", "StepResult", "TURN_NAMES", "MODEL_FORMAT", "MODEL_VERSION"]

MODEL_FORMAT = "sparsenav.navigation-model"
MODEL_VERSION = 2  # 2: per-output ELM node counts (elm_nodes_per_output)
TURN_NAMES = ("forward", "left45", "left90", "right45", "right90")
N_CLASSES = 5
_MAX_FIT_STACKS = 256
_BATCH = 32


@dataclass
class Prediction:
    motions: np.ndarray  #: (n, 3) dx, dz (m), yaw (rad)
    turn: np.ndarray  #: (n,) int class index
    memberships: np.ndarray  #: (n, 5) eq. 5 memberships, normalised


@dataclass
class StepResult:
    index: int  #: number of frames given to ``step`` before this one
    motion: np.ndarray  #: (3,)
    turn: int
    turn_name: str
    memberships: np.ndarray  #: (5,)
    geometric: np.ndarray | None = None  #: the scaled geometric motion g used (corrector mode)


# --- helpers ------------------------------------------------------------------------------
def _progress(it, progress: bool, **kw):
    if not progress:
        return it
    from tqdm.auto import tqdm

    return tqdm(it, **kw)


def _log(progress: bool, msg: str) -> None:
    if progress:
        import sys

        print(msg, file=sys.stderr, flush=True)


def _blas_limit(n: int | None):
    """Context limiting the BLAS / OpenMP thread pools to ``n`` threads (None: unchanged)."""
    import contextlib

    if n is None:
        return contextlib.nullcontext()
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=int(n))


def _geometric_ok(g: np.ndarray, max_yaw: float | None) -> np.ndarray:
    """Rows of ORB unit motions ``(N,3)`` that are usable: finite, with a translation, and
    (when ``max_yaw`` is set, radians) a plausible rotation."""
    ok = np.all(np.isfinite(g), axis=1) & (np.hypot(g[:, 0], g[:, 1]) >= 1e-12)
    if max_yaw is not None:
        ok &= np.abs(np.nan_to_num(g[:, 2])) <= max_yaw
    return ok


def _fill_geometric(g: np.ndarray, speed: float, max_yaw: float | None = None) -> np.ndarray:
    """Scale ORB unit motions by ``speed``; unusable rows (non-finite, zero translation, or a
    yaw beyond ``max_yaw``: an ORB outlier) reuse the previous g."""
    g = np.asarray(g, float)
    if g.ndim != 2 or g.shape[1] != 3:
        raise DataError(f"The geometric motions must be an (N, 3) array, got shape {g.shape}.")
    out = np.empty_like(g)
    prev = np.array([0.0, speed, 0.0])
    bad = ~_geometric_ok(g, max_yaw)
    for i in range(len(g)):  # sequential hold, N steps of 3 numbers
        if not bad[i]:
            prev = np.array([g[i, 0] * speed, g[i, 1] * speed, g[i, 2]])
        out[i] = prev
    return out


def _invert_planar(m: np.ndarray) -> np.ndarray:
    from sparsenav.geometry import inv_se3, planar_from_se3, se3_from_planar

    return planar_from_se3(inv_se3(se3_from_planar(np.nan_to_num(m))))


def _normalise_atoms(a: np.ndarray) -> np.ndarray:
    flat = a.reshape(a.shape[0], -1)
    n = np.linalg.norm(flat, axis=1, keepdims=True)
    return (flat / np.maximum(n, 1e-12)).reshape(a.shape).astype(a.dtype, copy=False)


def _rules_mean_criterion(clf: Any, F: np.ndarray, y: np.ndarray) -> float:
    """Ē of the information-extreme rules (eq. 13-15) re-trained on new features, trees kept.

    The boosted trees of ``clf`` (the binary feature induction) stay fixed; the support
    vectors (eq. 14), radii and criteria (eq. 13, 15) are rebuilt for the codes of ``F``.
    """
    if hasattr(clf, "refit_rules"):  # public form, when the classifier offers it
        return float(clf.refit_rules(F, y).mean_criterion_)
    bits = np.asarray(clf.encode(F), bool)
    yi = np.searchsorted(clf.classes_, y)
    rules = clf._build_rules(bits, yi, len(clf.classes_))
    return float(np.mean(rules["crit"]))


def _memberships5(clf: Any, X: np.ndarray) -> np.ndarray:
    """Normalised memberships over the 5 classes (absent training classes get 0)."""
    p = np.asarray(clf.predict_proba(X), float)
    classes = np.asarray(getattr(clf, "classes_", np.arange(p.shape[1]))).astype(int)
    out = np.zeros((len(X), N_CLASSES))
    out[:, classes] = p
    return out


@dataclass
class _Samples:
    """Per-sample bookkeeping of the training set (all copies concatenated)."""

    copies: list  # (prepared, indices, geometric or None)
    targets: np.ndarray  # (n, 3) metric motion
    labels: np.ndarray  # (n,)
    g: np.ndarray | None  # (n, 3) scaled geometric motion
    train: np.ndarray  # bool
    hold: np.ndarray  # bool
    origin: np.ndarray  # (n,) index of the original sequence


class NavigationModel:
    """The navigation system of Fig. 1 (see the module docstring for the training decisions)."""

    def __init__(self, cfg: RootConfig | None = None) -> None:
        self.config = cfg if cfg is not None else RootConfig()
        self._reset_buffers()

    # -- properties -------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self.config.training.mode

    @property
    def k1(self) -> int:
        return self.config.extractor.k1

    def _check_fitted(self) -> None:
        if not hasattr(self, "elm_"):
            raise UsageError("This NavigationModel is not trained yet: call fit() or load a model file.")

    # -- data assembly -----------------------------------------------------------------------
    def _copies(self, sequences: list, geometric: list | None, notes: list[str]) -> list[tuple]:
        aug = self.config.augment
        out = []
        for o, seq in enumerate(sequences):
            g = None if geometric is None else np.asarray(geometric[o], float)
            out.append((o, seq, g, "original"))
            if aug.mirror:
                gm = None if g is None else g * np.array([-1.0, 1.0, -1.0])
                out.append((o, seq.mirrored(), gm, "mirror"))
            if aug.reverse:
                gr = None
                if g is not None:
                    # reversed row j moves original frame N-j to N-1-j: the inverse of original row N-j
                    inv = _invert_planar(g)
                    gr = np.full_like(g, np.nan)
                    gr[1:] = inv[::-1][:-1]
                out.append((o, seq.reversed(), gr, "reverse"))
            for k in aug.skip:
                if k <= 1:
                    continue
                if g is not None:
                    notes.append(f"frame skipping x{k} not applied in corrector mode (no geometric stream for skipped frames)")
                    continue
                out.append((o, seq.skipped(k), None, f"skip{k}"))
        return out

    def _assemble(self, sequences: list, geometric: list | None, notes: list[str]) -> _Samples:
        from sparsenav.models.labels import turn_labels

        k1 = self.k1
        lab = self.config.labels
        frac = self.config.elm.holdout_fraction
        cutoffs = []
        for seq in sequences:
            v = np.asarray(seq.valid_indices(k1))
            if len(v) < 4:
                raise DataError(f"Sequence {seq.name} has {len(seq.images)} frames; training needs at least K1+3 = {k1 + 3}.")
            src = np.asarray(seq.source_index)
            pos = min(len(v) - 1, max(1, int(round((1.0 - frac) * len(v)))))
            cutoffs.append(src[v[pos] - k1 + 1])
        copies, T, L, G, TR, HO, OR = [], [], [], [], [], [], []
        for o, seq, g, kind in self._copies(sequences, geometric, notes):
            if seq.poses is None:
                raise DataError(f"Sequence {seq.name} has no ground truth; training needs poses.")
            v = np.asarray(seq.valid_indices(k1))
            tg = np.asarray(seq.targets(), float)[v]
            lb_all = np.asarray(turn_labels(seq.poses, lab.lookahead, lab.thresholds_deg))
            if lab.label_file and o == 0 and kind in ("original", "mirror"):
                from sparsenav.models.labels import MIRROR_CLASS, apply_label_file

                base = np.asarray(turn_labels(sequences[0].poses, lab.lookahead, lab.thresholds_deg))
                manual = apply_label_file(base, lab.label_file, np.asarray(sequences[0].source_index))
                lb_all = manual if kind == "original" else MIRROR_CLASS[manual]
            lb = lb_all[v]
            src = np.asarray(seq.source_index)
            win = np.stack([src[v - d] for d in range(k1)], axis=1)
            hold = np.all(win >= cutoffs[o], axis=1)
            train = np.all(win < cutoffs[o], axis=1)
            keep = (hold | train) & np.all(np.isfinite(tg), axis=1)
            copies.append((seq, v[keep], kind))
            T.append(tg[keep])
            L.append(lb[keep])
            TR.append(train[keep])
            HO.append(hold[keep])
            OR.append(np.full(int(keep.sum()), o))
            if geometric is not None:
                G.append(g[v[keep]])
        return _Samples(
            copies=copies,
            targets=np.concatenate(T),
            labels=np.concatenate(L).astype(int),
            g=np.concatenate(G) if G else None,
            train=np.concatenate(TR),
            hold=np.concatenate(HO),
            origin=np.concatenate(OR),
        )

    def _iter_stacks(self, samples: _Samples, progress: bool, desc: str):
        """Yield ``(slice, stacks)`` batches over all samples in order."""
        k1 = self.k1
        total = sum(len(ix) for _, ix, _ in samples.copies)
        bar = None
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=total, desc=desc, unit="stack", leave=False)
        start = 0
        for seq, ix, _ in samples.copies:
            for b in range(0, len(ix), _BATCH):
                idx = ix[b : b + _BATCH]
                stacks = np.asarray(seq.stacks(k1, idx), np.float32)
                yield slice(start, start + len(idx)), stacks
                start += len(idx)
                if bar is not None:
                    bar.update(len(idx))
        if bar is not None:
            bar.close()

    # -- fit -----------------------------------------------------------------------------------
    def fit(
        self,
        sequences: list,
        geometric: list[np.ndarray] | None = None,
        progress: bool = True,
        *,
        init: "NavigationModel | None" = None,
        anneal: bool | None = None,
        checkpoint: str | Path | None = None,
        resume: str | Path | None = None,
    ) -> "NavigationModel":
        """Train stages 1-3 on ``sequences`` (``PreparedSequence`` list).

        ``geometric``: per sequence the frame-aligned ORB unit motions ``(N,3)``
        (required in corrector mode). ``init``: start from that model's dictionaries
        (stage 1 skipped; annealed again only when ``anneal`` is True). ``anneal``
        defaults to ``training.annealing.enabled`` (or False with ``init``).
        ``checkpoint``/``resume``: annealing checkpoint file to write / continue from.
        """
        with _blas_limit(self.config.training.blas_threads):
            return self._fit(sequences, geometric, progress, init=init, anneal=anneal, checkpoint=checkpoint, resume=resume)

    def _fit(self, sequences, geometric, progress, *, init, anneal, checkpoint, resume) -> "NavigationModel":
        from sparsenav.features.network import ConvSparseExtractor

        t0 = time.perf_counter()
        cfg = self.config
        if not sequences:
            raise UsageError("Training needs at least one sequence.")
        if self.mode == "corrector":
            if geometric is None or len(geometric) != len(sequences):
                raise UsageError("Corrector mode needs the ORB unit motions of every training sequence (geometric=...).")
            for seq, g in zip(sequences, geometric):
                if len(g) != len(seq.images):
                    raise DataError(f"The geometric motions of {seq.name} have {len(g)} rows for {len(seq.images)} frames.")
        else:
            geometric = None
        if init is not None:
            init._check_fitted()
            if init.k1 != self.k1:
                raise UsageError(f"--init model has K1 = {init.k1} but the configuration asks for K1 = {self.k1}.")
            cfg.extractor = init.config.extractor.model_copy(deep=True)
        do_anneal = (cfg.training.annealing.enabled if init is None else False) if anneal is None else bool(anneal)
        notes: list[str] = []
        timings: dict[str, float] = {}

        # mean training speed (metres per frame) for the corrector's constant-speed prior
        steps = np.concatenate([np.asarray(s.targets(), float)[1:] for s in sequences])
        self.mean_speed_ = float(np.nanmean(np.hypot(steps[:, 0], steps[:, 1])))
        self.mean_motion_ = np.nanmean(steps, axis=0)
        geo_scaled = None
        if geometric is not None:
            geo_scaled = [_fill_geometric(g, self.mean_speed_, self._max_geo_yaw) for g in geometric]

        _log(progress, "assembling training samples ...")
        samples = self._assemble(sequences, geo_scaled, notes)
        n = len(samples.targets)
        if samples.train.sum() < 4 or samples.hold.sum() < 2:
            raise DataError(f"Too few training samples ({int(samples.train.sum())} training, {int(samples.hold.sum())} held out).")

        # ---- stage 1: GSCNG pre-training
        t = time.perf_counter()
        if init is not None:
            self.extractor_ = ConvSparseExtractor.from_arrays(cfg.extractor, init._ext_arrays, init._ext_meta)
            timings["stage1_gscng_s"] = 0.0
        else:
            _log(progress, "stage 1/3: GSCNG pre-training of the extractor")
            pick = np.flatnonzero(samples.train)
            if len(pick) > _MAX_FIT_STACKS:
                pick = pick[np.linspace(0, len(pick) - 1, _MAX_FIT_STACKS).round().astype(int)]
            stacks = self._gather_stacks(samples, pick)
            shape = (int(stacks.shape[2]), int(stacks.shape[3]))
            self.extractor_ = ConvSparseExtractor(cfg.extractor, input_shape=shape).fit(stacks, progress=progress)
            del stacks
            timings["stage1_gscng_s"] = time.perf_counter() - t
        ext = self.extractor_

        # ---- cache the maps entering the lowest annealed layer (or the features when not annealing)
        t = time.perf_counter()
        layers = sorted(set(cfg.training.annealing.layers))  # 1-based, as in the paper's Fig. 2
        filter_layers = [int(l) + 1 for l in ext.filter_layers]
        bad = [l for l in layers if l not in filter_layers]
        if bad:
            raise UsageError(f"training.annealing.layers {bad} are not layers of the network (it has {sorted(set(filter_layers))}).")
        low = layers[0] - 1  # the extractor's 0-based index of the lowest annealed layer
        cache: np.ndarray | None = None
        feats_parts = []
        for sl, stacks in self._iter_stacks(samples, progress, "features"):
            if do_anneal:
                m_in = stacks if low == 0 else ext.layer_outputs(stacks, keep=[low - 1])[low - 1]
                if cache is None:
                    cache = np.empty((n,) + m_in.shape[1:], np.float32)
                cache[sl] = m_in
                feats_parts.append(np.asarray(ext.forward_from(low, m_in), np.float32))
            else:
                feats_parts.append(np.asarray(ext.transform(stacks), np.float32))
        feats = np.concatenate(feats_parts)
        timings["features_s"] = time.perf_counter() - t

        # classifier: balanced n_z selection of the samples
        from sparsenav.models.labels import balanced_selection

        sel = np.asarray(balanced_selection(samples.labels, cfg.labels.n_per_class, cfg.classifier.random_state))
        if len(sel) == 0:
            raise DataError("No labelled samples to train the turn classifier.")

        resid = samples.targets - (samples.g if samples.g is not None else 0.0)
        resid = samples.targets - (samples.g if samples.g is not None else 0.0)
        self._t_mu = resid[samples.train].mean(axis=0)
        self._t_sd = np.maximum(resid[samples.train].std(axis=0), 1e-9)
        y_std = (resid - self._t_mu) / self._t_sd

        c_now = float(ext.complexity())
        c_min = float(self.reference_complexity())
        crit = cfg.training.criterion

        clf_trees = self._new_classifier().fit(feats[sel], samples.labels[sel])

        def evaluate(F: np.ndarray, n_hidden: int) -> tuple[float, dict]:
            X = self._inputs(F, samples.g)
            e_bar = _rules_mean_criterion(clf_trees, F[sel], samples.labels[sel])
            elm = self._new_elm(n_hidden).fit(X[samples.train], y_std[samples.train])
            curves = elm.holdout_curve(X[samples.hold], y_std[samples.hold], per_output=True)
            eps = float(np.mean(np.min(curves, axis=0)))  # each output at its best node count
            v = complex_criterion(e_bar, eps, c_now, crit.e_max, crit.eps_min, c_min)
            return v.j, {**v.as_dict(), "e_bar": e_bar, "eps": eps}

        # ---- stage 2: classifier, then annealing of the filters
        _log(progress, "stage 2/3: classifier training and simulated-annealing fine-tuning")
        t = time.perf_counter()
        j0, f0 = evaluate(feats, cfg.training.annealing.elm_hidden)
        history = None
        ann_info: dict[str, Any] = {"enabled": do_anneal}
        if do_anneal and cfg.training.annealing.epochs_max > 0:
            all_filters = [np.array(f) for f in ext.get_filters()]
            idx = [i for i, l in enumerate(filter_layers) if l in layers]
            step = cfg.training.annealing.step_size

            def neighbour(state, rng):
                return [_normalise_atoms(a + rng.uniform(-1.0, 1.0, a.shape).astype(a.dtype) * step) for a in state]

            def objective(state):
                filt = list(all_filters)
                for i, a in zip(idx, state):
                    filt[i] = a
                ext.set_filters(filt)
                F = np.asarray(ext.forward_from(low, cache), np.float32)
                return evaluate(F, cfg.training.annealing.elm_hidden)

            res = simulated_annealing(
                objective, [all_filters[i] for i in idx], cfg.training.annealing, neighbour=neighbour,
                rng=cfg.training.annealing.random_state, progress=progress, resume=resume, checkpoint=checkpoint,
            )
            filt = list(all_filters)
            for i, a in zip(idx, res.best_state):
                filt[i] = a
            ext.set_filters(filt)
            feats = np.asarray(ext.forward_from(low, cache), np.float32)
            history = res.history
            it = max(1, res.iterations - res.start_iteration)
            ann_info.update(
                iterations=int(res.iterations), resumed_from=int(res.start_iteration),
                interrupted=bool(res.interrupted), seconds=res.seconds,
                seconds_per_iteration=res.seconds / it, best_j=res.best_value, initial_j=j0, layers=layers,
            )
            if res.interrupted:
                notes.append(f"annealing interrupted at iteration {res.iterations}; the best state so far was kept")
        # freeze the dictionaries as they will be stored: the in-memory extractor is rebuilt from
        # the stored arrays (from_arrays re-normalises, which moves float32 atoms by an ulp and
        # can flip OMP selections), so a saved and re-loaded model predicts bit for bit the same
        if init is not None and history is None:  # --init without annealing: the very same stored arrays
            self._ext_arrays, self._ext_meta = init._ext_arrays, init._ext_meta
        else:
            self._ext_arrays = {k: np.array(v) for k, v in ext.to_arrays().items()}
            self._ext_meta = ext.metadata()
        self.extractor_ = ext = ConvSparseExtractor.from_arrays(cfg.extractor, self._ext_arrays, self._ext_meta)
        if cache is not None:
            feats = np.asarray(ext.forward_from(low, cache), np.float32)
        else:
            feats = np.concatenate([np.asarray(ext.transform(st), np.float32)
                                    for _, st in self._iter_stacks(samples, False, "features")])
        del cache
        timings["stage2_anneal_s"] = time.perf_counter() - t
        self.annealing_history_ = history

        # final classifier on the (fine-tuned) features
        self.classifier_ = self._new_classifier().fit(feats[sel], samples.labels[sel])

        # ---- stage 3: ELM with the node count chosen on held-out frames
        _log(progress, "stage 3/3: ELM training")
        t = time.perf_counter()
        X = self._inputs(feats, samples.g)
        elm = self._new_elm(cfg.elm.max_hidden).fit(X[samples.train], y_std[samples.train])
        curves = elm.holdout_curve(X[samples.hold], y_std[samples.hold], per_output=True)  # (k+1, 3)
        if cfg.elm.select_on_holdout:
            n_out = [int(np.argmin(curves[:, k])) for k in range(curves.shape[1])]
        else:
            n_out = [int(elm.n_hidden_)] * curves.shape[1]
        eps_hold = float(np.mean([curves[n, k] for k, n in enumerate(n_out)]))
        keep = np.unique(np.round(np.geomspace(1, len(curves), 60)).astype(int) - 1)
        hold_curve = {"nodes": keep.tolist(), "mse_dx_dz_yaw": curves[keep].tolist()}
        # final read-out on all samples (training + held out), with the selected node counts
        n_nodes = max(1, max(n_out))
        self.elm_ = self._new_elm(n_nodes).fit(X, y_std)
        self.n_nodes_ = [min(n, int(self.elm_.n_hidden_)) for n in n_out]
        timings["stage3_elm_s"] = time.perf_counter() - t

        e_bar = float(self.classifier_.mean_criterion_)
        final = complex_criterion(e_bar, eps_hold, c_now, crit.e_max, crit.eps_min, c_min)
        timings["total_s"] = time.perf_counter() - t0
        train_acc = float(np.mean(np.asarray(self.classifier_.predict(feats[sel])) == samples.labels[sel]))
        self.summary_ = {
            "mode": self.mode,
            "k1": self.k1,
            "k2": [int(k) for k in np.atleast_1d(ext.k2_)],
            "filter_layers": [int(l) for l in filter_layers],
            "n_features": int(ext.n_features_),
            "input_shape": list(ext.input_shape),
            "criterion": {**final.as_dict(), "e_bar": e_bar, "eps": eps_hold, "C": c_now, "C_min": c_min,
                          "e_max": crit.e_max, "eps_min": crit.eps_min},
            "criterion_before_annealing": f0,
            "annealing": ann_info,
            "elm": {"n_hidden": int(getattr(self.elm_, "n_hidden_", n_nodes)), "selected_nodes": self.n_nodes_,
                    "holdout_mse_std": eps_hold, "holdout_curve": hold_curve},
            "classifier": {"train_accuracy": train_acc, "n_samples": int(len(sel)),
                           "class_counts": np.bincount(samples.labels[sel], minlength=N_CLASSES).tolist()},
            "n_samples": int(n), "n_train": int(samples.train.sum()), "n_holdout": int(samples.hold.sum()),
            "mean_speed_m_per_frame": self.mean_speed_,
            "sources": [str(getattr(s, "name", f"seq{i}")) for i, s in enumerate(sequences)],
            "augmentation": sorted({kind for _, _, kind in samples.copies}),
            "timings": timings,
            "init": init is not None,
            "notes": sorted(set(notes)),
        }
        self._reset_buffers()
        return self

    def _gather_stacks(self, samples: _Samples, positions: np.ndarray) -> np.ndarray:
        out = []
        start = 0
        for seq, ix, _ in samples.copies:
            mine = positions[(positions >= start) & (positions < start + len(ix))] - start
            if len(mine):
                out.append(np.asarray(seq.stacks(self.k1, ix[mine]), np.float32))
            start += len(ix)
        return np.concatenate(out)

    # -- components ---------------------------------------------------------------------------
    def _new_elm(self, n_hidden: int):
        from sparsenav.models.elm import OrthogonalIncrementalELM

        e = self.config.elm
        return OrthogonalIncrementalELM(max_hidden=int(n_hidden), e0=e.e0, eps=e.eps, activation=e.activation,
                                        random_state=e.random_state)

    def _new_classifier(self):
        from sparsenav.models.infoextreme import BoostedInformationExtremeClassifier

        c = self.config.classifier
        return BoostedInformationExtremeClassifier(n_estimators=c.n_estimators, max_depth=c.max_depth, tol=c.tol,
                                                   zeta=c.zeta, random_state=c.random_state)

    def _inputs(self, F: np.ndarray, g: np.ndarray | None) -> np.ndarray:
        """The ELM input: the features, and in corrector mode g repeated ``_g_repeat`` times.

        The ELM standardises every column and draws hidden weights N(0, 1/N), so three g
        columns among thousands of features would barely reach the hidden nodes; repeating
        them R = ceil(F/9) times gives the g block a quarter of the pre-activation variance.
        """
        if self.mode != "corrector":
            return F
        if g is None:
            raise UsageError("A corrector-mode model needs the geometric (ORB) motion of every frame.")
        r = max(1, math.ceil(F.shape[1] / 9))
        return np.hstack([F, np.tile(np.asarray(g, np.float32), (1, r))])

    def reference_complexity(self) -> int:
        """C_min of a single training: this architecture at the smallest K1 of the sweep and the smallest K2."""
        ext = self.extractor_
        c = self.config.extractor
        k1_min = min(min(self.config.training.sweep.k1s), self.k1)
        k2_min = int(np.min(ext.k2_))
        return int(ext.complexity_of(k1_min, k2_min, ext.input_shape, c.layer1_kernels, c.kernels, c.strides,
                                     c.n_nonzero, c.sign_split, c.omp_tol is not None))

    # -- inference ------------------------------------------------------------------------------
    def _decide(self, F: np.ndarray, g: np.ndarray | None) -> Prediction:
        X = self._inputs(F.astype(np.float32), g)
        y = np.empty((len(X), len(self.n_nodes_)))
        # each output with its own held-out node count: one hidden-layer pass for all of them,
        # and their output weights kept until the ELM changes (a streamed frame is one row)
        cache = self.__dict__.get("_betas")
        if cache is None or cache[0] is not self.elm_ or cache[1] != tuple(self.n_nodes_):
            betas = {n: self.elm_.equivalent_weights(n) for n in sorted(set(self.n_nodes_))}
            cache = self._betas = (self.elm_, tuple(self.n_nodes_), betas)
        for n, yn in self.elm_.predict_prefixes(X, cache[2]).items():
            cols = [k for k, m in enumerate(self.n_nodes_) if m == n]
            y[:, cols] = yn[:, cols]
        y = y * self._t_sd + self._t_mu
        if g is not None and self.mode == "corrector":
            y = y + g
        mem = _memberships5(self.classifier_, F)
        return Prediction(motions=np.asarray(y, float), turn=np.argmax(mem, axis=1).astype(int), memberships=mem)

    def predict(self, stacks: np.ndarray, geometric: np.ndarray | None = None) -> Prediction:
        """Per stack ``(n, K1, H, W)`` float32 in [0,1]; ``geometric``: ``(n,3)`` ORB unit motions (corrector)."""
        self._check_fitted()
        stacks = np.asarray(stacks, np.float32)
        if stacks.ndim != 4 or stacks.shape[1] != self.k1:
            raise DataError(f"predict expects stacks of shape (n, {self.k1}, H, W), got {stacks.shape}.")
        g = None
        if self.mode == "corrector":
            if geometric is None:
                raise UsageError("A corrector-mode model needs the geometric (ORB) motion of every stack.")
            g = _fill_geometric(np.asarray(geometric, float).reshape(-1, 3), self.mean_speed_, self._max_geo_yaw)
        F = np.concatenate([np.asarray(self.extractor_.transform(stacks[b : b + _BATCH]), np.float32)
                            for b in range(0, len(stacks), _BATCH)])
        return self._decide(F, g)

    def predict_sequence(self, prepared: Any, geometric: np.ndarray | None = None, progress: bool = False):
        """Frame-aligned ``(motions (N,3), turns (N,), memberships (N,5))`` for a ``PreparedSequence``.

        Row 0 of motions is NaN; rows 1..K1-2 (no full stack yet) repeat the first valid prediction.
        """
        with _blas_limit(self.config.training.blas_threads):
            return self._predict_sequence(prepared, geometric, progress)

    def _predict_sequence(self, prepared: Any, geometric: np.ndarray | None, progress: bool):
        self._check_fitted()
        N = len(prepared.images)
        v = np.asarray(prepared.valid_indices(self.k1))
        if len(v) == 0:
            raise DataError(f"Sequence {prepared.name} has {N} frames; the model needs at least K1 = {self.k1}.")
        g_all = None
        if self.mode == "corrector":
            if geometric is None:
                raise UsageError("A corrector-mode model needs the geometric (ORB) motions of the sequence.")
            if len(geometric) != N:
                raise DataError(f"The geometric motions have {len(geometric)} rows for {N} frames of {prepared.name}.")
            g_all = _fill_geometric(geometric, self.mean_speed_, self._max_geo_yaw)
        feats = []
        for b in _progress(range(0, len(v), _BATCH), progress, desc="predict", unit="batch", leave=False):
            feats.append(np.asarray(self.extractor_.transform(prepared.stacks(self.k1, v[b : b + _BATCH])), np.float32))
        pred = self._decide(np.concatenate(feats), None if g_all is None else g_all[v])
        motions = np.full((N, 3), np.nan)
        turns = np.zeros(N, int)
        mem = np.zeros((N, N_CLASSES))
        motions[v] = pred.motions
        turns[v] = pred.turn
        mem[v] = pred.memberships
        first = v[0]
        motions[1:first] = pred.motions[0]
        turns[:first] = pred.turn[0]
        mem[:first] = pred.memberships[0]
        return motions, turns, mem

    def _reset_buffers(self) -> None:
        self._buf: deque = deque(maxlen=max(1, self.k1))
        self._count = 0
        self._last_g: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the buffered frames (start of a new stream)."""
        self._reset_buffers()

    def step(self, frame: np.ndarray, geometric_motion: Any = None) -> StepResult | None:
        """Feed one preprocessed uint8 frame; None until K1 frames are buffered.

        ``geometric_motion``: this frame's ORB unit motion (3,) in corrector mode; None,
        non-finite or zero translation reuses the previous g. It may also be a callable
        returning it: it is called once the features are computed, so that a geometric
        odometry can run in another thread meanwhile (the features do not depend on it).
        """
        self._check_fitted()
        f = np.asarray(frame)
        if f.ndim != 2:
            raise DataError(f"step expects one gray (H, W) frame, got shape {f.shape}.")
        if self._buf and self._buf[-1].shape != f.shape:
            raise DataError(f"Frame of shape {f.shape} after frames of shape {self._buf[-1].shape}.")
        self._buf.append(f.astype(np.float32) / 255.0 if f.dtype == np.uint8 else f.astype(np.float32))
        index = self._count
        self._count += 1
        F = None
        if len(self._buf) >= self.k1:
            F = np.asarray(self.extractor_.transform(np.stack(self._buf)[None]), np.float32)
        g = None
        if self.mode == "corrector":
            if callable(geometric_motion):
                geometric_motion = geometric_motion()
            prev = self._last_g if self._last_g is not None else np.array([0.0, 1.0, 0.0])
            gm = None if geometric_motion is None else np.asarray(geometric_motion, float).reshape(3)
            ok = gm is not None and bool(_geometric_ok(gm[None], self._max_geo_yaw)[0])
            unit = gm if ok else prev
            self._last_g = unit
            g = _fill_geometric(unit[None], self.mean_speed_)
        if F is None:
            return None
        p = self._decide(F, g)
        t = int(p.turn[0])
        return StepResult(index=index, motion=p.motions[0], turn=t, turn_name=TURN_NAMES[t],
                          memberships=p.memberships[0], geometric=None if g is None else g[0])

    def geometric_prior(self, unit_motions: np.ndarray) -> np.ndarray:
        """The corrector's geometric input g for frame-aligned ORB unit motions ``(N,3)``:
        scaled by the mean training speed, failures and rotation outliers held (no ground truth)."""
        check_speed = getattr(self, "mean_speed_", None)
        if check_speed is None:
            raise UsageError("geometric_prior needs a fitted model (its mean training speed).")
        return _fill_geometric(np.asarray(unit_motions, float), float(check_speed), self._max_geo_yaw)

    @property
    def _max_geo_yaw(self) -> float | None:
        """The corrector's ORB rotation-outlier gate in radians (None: off)."""
        deg = self.config.training.geometric_max_yaw_deg
        return None if deg is None else math.radians(deg)

    # -- persistence -----------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """One ``.npz`` (arrays) with JSON metadata (format version, config, summary); atomic."""
        self._check_fitted()
        arrays: dict[str, np.ndarray] = {}
        ea, em = self._ext_arrays, self._ext_meta
        arrays.update({f"extractor/{k}": v for k, v in ea.items()})
        la, lm = self.elm_.to_arrays(), self.elm_.metadata()
        arrays.update({f"elm/{k}": v for k, v in la.items()})
        ca, cm = self.classifier_.to_arrays(), self.classifier_.metadata()
        arrays.update({f"classifier/{k}": v for k, v in ca.items()})
        arrays.update({"scaler/t_mu": self._t_mu, "scaler/t_sd": self._t_sd, "mean_motion": np.asarray(self.mean_motion_)})
        if self.annealing_history_ is not None:
            arrays.update({f"history/{k}": np.asarray(v) for k, v in self.annealing_history_.items()})
        meta = {
            "config": self.config.model_dump(mode="json"),
            "mode": self.mode,
            "k1": self.k1,
            "mean_speed": self.mean_speed_,
            "elm_nodes_per_output": self.n_nodes_,
            "extractor": em,
            "elm": lm,
            "classifier": cm,
            "summary": self.summary_,
        }
        save_container(path, arrays, meta, MODEL_FORMAT, MODEL_VERSION)

    @classmethod
    def load(cls, path: str | Path) -> "NavigationModel":
        """Load a model file (``allow_pickle=False``); other versions / damaged files raise ``ModelFileError``."""
        from pydantic import ValidationError

        from sparsenav.features.network import ConvSparseExtractor
        from sparsenav.models.elm import OrthogonalIncrementalELM
        from sparsenav.models.infoextreme import BoostedInformationExtremeClassifier

        arrays, meta = load_container(path, MODEL_FORMAT, MODEL_VERSION, what="model")
        try:
            cfg = RootConfig.model_validate(meta["config"])
        except (ValidationError, KeyError):
            raise ModelFileError(f"The model file {path} holds an invalid configuration.") from None

        def sub(prefix: str) -> dict[str, np.ndarray]:
            return {k[len(prefix) + 1 :]: v for k, v in arrays.items() if k.startswith(prefix + "/")}

        m = cls(cfg)
        try:
            m._ext_arrays, m._ext_meta = sub("extractor"), meta["extractor"]
            m.extractor_ = ConvSparseExtractor.from_arrays(cfg.extractor, m._ext_arrays, m._ext_meta)
            m.elm_ = OrthogonalIncrementalELM.from_arrays(sub("elm"), meta["elm"])
            m.classifier_ = BoostedInformationExtremeClassifier.from_arrays(sub("classifier"), meta["classifier"])
            sc = sub("scaler")
            m._t_mu, m._t_sd = sc["t_mu"], sc["t_sd"]
            m.mean_speed_ = float(meta["mean_speed"])
            m.n_nodes_ = [int(n) for n in meta["elm_nodes_per_output"]]
            m.mean_motion_ = arrays["mean_motion"]
            m.summary_ = meta.get("summary", {})
        except KeyError as e:
            raise ModelFileError(f"The model file {path} is incomplete (missing {e}).") from None
        hist = sub("history")
        m.annealing_history_ = hist or None
        m._reset_buffers()
        return m
