"""The motion front-end: one dense flow per frame, its features, reused by every consumer.

``MotionFrontEnd(cfg, K, size)`` is the per-stream state (the previous frame and the
previous frame's estimate). ``step(frame)`` takes the undistorted gray frame at the
working size and returns a :class:`MotionStep` (the features of the flow from the previous
frame and the flow itself, which the flow odometry partner reuses), or None for the first
frame. ``track_sequence(images, K, cfg)`` runs it over a whole array of frames.

**Motion-compensated flow** (``cfg.compensate``, the default). DIS matches translated
patches; under fast forward motion the ground near the bottom of the frame zooms by up to a
third between frames and the flow there is under-read, more the faster the vehicle
(measured: docs/decisions.md, "Motion front-end"). So the previous frame is first warped by
the homographies the previous frame's estimate predicts — below the horizon the ground
plane's ``K R^T (I - (T/h) n^T) K^-1`` (n the ground normal, T/h the forward speed over
camera height), above it the rotation's ``K R^T K^-1`` — and DIS measures only the residual
between that prediction and the current frame. The flow returned is the full one: the
current pixel q came from ``H^-1 (q + r(q))`` of the previous frame, r the residual. The
prior is the previous estimate (rotation fitted above the horizon, forward speed of the
middle ground band); the first frame of a stream has none and is measured directly.
With ``cfg.ground.compensate`` ``ground`` (the default) or ``both`` the prior is the previous
frame's ground-plane estimate whenever it was measured from a compensated flow (an uncompensated
one under-reads fast motion, and the plane fitted to it more than the band medians: the second
flow of a stream still uses the features' prior): its exact homography ``K H^-1 K^-1`` (eq. 1 of
``sparsenav.motion.ground``) below the horizon and, with ``both``, its rotation above it. At DIS's
preset settings (finest level 1) DIS reads a residual zoom only partly, so the flow near the bottom
of the frame leans towards whatever the prior predicts: the features' band speed (1.7-2 times the
truth on KITTI) makes the measured ground move too fast. The default flow runs at the full working
size with its patches side by side, which reads the residual in full, and takes the ground estimate
as the prior (docs/decisions.md, "The default flow: no pull, the ground's own prior"); whatever moves
that estimate (the attitude's prior normal, the measured climbs) therefore moves the next frame's
flow a little, and the features with it.

**The ground's own flow** (``cfg.ground.flow`` ``own``, not the default). The ground fit reads a second flow
of its own instead, over the rows where its candidates can lie (``GroundPlaneEstimator.first_candidate_row``,
with ``cfg.ground.flow_margin_px`` rows above them, or the whole frame): DIS at the full working size with sparse
patches and no variational refinement (:data:`GROUND_FLOW_SETTINGS`), whose flow of the untextured road does
not follow its prior, the previous frame warped by the ground estimate's own homography (or, before there is
one, by the features' prior below the horizon). The features, the standstill check and the depth carrier keep
the shared flow; with ``ground.compensate: none`` the read-out's inputs are then those of the shared flow alone
and only the ground estimate changes, with ``ground`` (the default) the own estimate compensates the shared flow
too.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from sparsenav.config.motion import MotionConfig
from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import log_so3, rodrigues
from sparsenav.motion.carry import CarriedMotion, SceneDepthCarrier
from sparsenav.motion.features import FlowFeatures
from sparsenav.motion.flow import DenseFlow
from sparsenav.motion.ground import GroundMotion, GroundPlaneEstimator, StandstillDetector

__all__ = ["MotionStep", "MotionFrontEnd", "track_sequence", "climbs_from_heights", "MAX_PRIOR_ROTATION", "MAX_PRIOR_SPEED"]

#: the compensation prior is clipped to plausible motions (rad per frame, Tz/h per frame)
MAX_PRIOR_ROTATION = 0.15
MAX_PRIOR_SPEED = 2.0
_GROUND_NORMAL = np.array([0.0, 1.0, 0.0])
#: the own ground flow's DIS settings, whatever the shared flow's: ``medium`` at finest level 0, its patch of 8 at
#: stride 8, 16 descent and no refinement iterations (the flow without the pull, docs/decisions.md "Flow: DIS medium
#: at 320 px"), backward (the ground fit reads a backward flow)
GROUND_FLOW_SETTINGS = {"preset": "medium", "finest_scale": 0, "coarsest_scale": None, "patch_size": None, "patch_stride": 8,
                        "descent_iterations": 16, "refinement_iterations": 0, "backward": True}


@dataclass
class MotionStep:
    features: np.ndarray  #: (F,) float32 features of the flow from the previous frame
    flow: np.ndarray  #: (h, w, 2) float32: the pixel motion of each current pixel since the previous frame
    ms: float  #: time of the step (flow, compensation, ground estimate and features) in milliseconds
    ground: GroundMotion | None = None  #: the ground plane's motion (None when ``cfg.ground.enabled`` is off)
    standstill: bool = False  #: the camera did not move since the previous frame (``StandstillDetector``)
    flow_median_px: float = float("nan")  #: the standstill statistic: median flow length without the ground's rotation, pixels
    carried: CarriedMotion | None = None  #: the translation carried through the scene where the ground is not trusted


class MotionFrontEnd:
    """Dense flow and its features, frame by frame (see module docstring).

    ``K``: 3x3 intrinsics of the working-size frames; ``size``: their ``(width, height)``.
    """

    def __init__(self, cfg: MotionConfig | None, K: np.ndarray, size: tuple[int, int]) -> None:
        self.cfg = cfg or MotionConfig()
        if self.cfg.compensate and not self.cfg.backward:
            raise UsageError("motion.compensate needs motion.backward (the compensated flow is measured backwards).")
        self.K = np.asarray(K, float)
        self.size = (int(size[0]), int(size[1]))
        self.features = FlowFeatures(self.K, self.size, self.cfg)
        self._flow = DenseFlow(self.cfg)
        w, h = self.size
        self._Kinv = np.linalg.inv(self.K)
        vv, uu = np.mgrid[0:h, 0:w]
        self._qx = uu.ravel().astype(np.float32)
        self._qy = vv.ravel().astype(np.float32)
        # rows 0..n_top-1 lie above the horizon (the principal point's row): compensated by rotation
        self._n_top = int(np.clip(np.ceil(self.K[1, 2]), 0, h))
        names = self.features.names
        geo = "geometric" in self.cfg.groups
        self._rot_idx = [names.index(n) for n in ("upper_wx", "upper_wy", "upper_wz")] if geo else None
        self._tz_idx = names.index("band1_tz_h_vertical") if geo else None
        gcfg = self.cfg.ground
        self.ground = GroundPlaneEstimator(self.K, self.size, gcfg) if gcfg.enabled else None
        own = gcfg.enabled and gcfg.flow == "own"
        self._ground_flow = DenseFlow(self.cfg.model_copy(update=GROUND_FLOW_SETTINGS)) if own else None
        self.standstill = StandstillDetector(self.K, self.size, gcfg)
        self.carrier = SceneDepthCarrier(self.K, self.size, gcfg) if (gcfg.enabled and gcfg.carry) else None
        self.reset()

    @property
    def n_features(self) -> int:
        return self.features.n_features

    @property
    def names(self) -> tuple[str, ...]:
        return self.features.names

    def reset(self) -> None:
        """Forget the previous frame and the prior (start of a new stream)."""
        self._prev: np.ndarray | None = None
        self._prior: tuple[np.ndarray, float] | None = None
        self._ground_prev: GroundMotion | None = None  # the last frame's ground estimate (measured or not)
        self._ground_prior: np.ndarray | None = None  # its homography, when it is the compensation prior
        self._own_prior: np.ndarray | None = None  # its homography, when it compensates the ground's own flow
        if self.carrier is not None:
            self.carrier.reset()

    def _check(self, frame: np.ndarray) -> np.ndarray:
        f = np.ascontiguousarray(frame)
        if f.ndim != 2 or f.dtype != np.uint8:
            raise DataError(f"The motion front-end needs gray uint8 frames, got {f.dtype} of shape {f.shape}.")
        if (f.shape[1], f.shape[0]) != self.size:
            raise DataError(f"A {f.shape[1]}x{f.shape[0]} frame does not match the {self.size[0]}x{self.size[1]} flow working size.")
        return f

    def _homographies(self) -> tuple[np.ndarray, np.ndarray]:
        Hg = Hr = None
        if self._prior is not None:
            rot, tz = self._prior
            Rt = rodrigues(rot[None])[0].T
            Hg = self.K @ Rt @ (np.eye(3) - np.outer([0.0, 0.0, tz], _GROUND_NORMAL)) @ self._Kinv
            Hr = self.K @ Rt @ self._Kinv
        if self._ground_prior is not None:
            # x_prev ~ H x_cur (the ground estimate); the warp maps previous pixels onto current ones
            Hg = self.K @ np.linalg.inv(self._ground_prior) @ self._Kinv
            if Hr is None or self.cfg.ground.compensate == "both":
                R = rodrigues(np.asarray(self._ground_prev.rotation, float)[None])[0]
                Hr = self.K @ R.T @ self._Kinv
        return Hg, Hr

    def _warp_rows(self, prev: np.ndarray, H: np.ndarray, r0: int, r1: int) -> np.ndarray:
        """Rows ``r0:r1`` of the previous frame warped by ``H`` (previous pixels onto current ones): the destination
        starts at row ``r0``, so ``H`` is composed with that shift."""
        if r0:
            H = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, -float(r0)], [0.0, 0.0, 1.0]]) @ H
        return cv2.warpPerspective(prev, H, (self.size[0], r1 - r0), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)

    def _recompose(self, r: np.ndarray, H: np.ndarray, sl: slice, out: np.ndarray) -> None:
        """The full backward flow ``out[sl]`` of the pixels ``sl`` (flat indices of the working size) from the
        residual ``r`` measured against the previous frame warped by ``H``: the current pixel q came from
        ``H^-1 (q - r(q))``."""
        Hi = np.linalg.inv(H).astype(np.float32)
        px = self._qx[sl] - r[:, 0]
        py = self._qy[sl] - r[:, 1]
        z = Hi[2, 0] * px + Hi[2, 1] * py + Hi[2, 2]
        out[sl, 0] = self._qx[sl] - (Hi[0, 0] * px + Hi[0, 1] * py + Hi[0, 2]) / z
        out[sl, 1] = self._qy[sl] - (Hi[1, 0] * px + Hi[1, 1] * py + Hi[1, 2]) / z

    def _own_ground_flow(self, prev: np.ndarray, cur: np.ndarray, flow: np.ndarray, normal: np.ndarray | None
                         ) -> tuple[np.ndarray, bool]:
        """The flow the ground fit reads with ``ground.flow: own`` (module docstring): ``flow`` with the rows from
        the topmost candidate row (less the margin) down replaced by the own ground flow; and whether that flow was
        compensated. ``flow`` itself where no candidate row is left or fewer than 16 rows would be measured."""
        w, h = self.size
        margin = self.cfg.ground.flow_margin_px
        row = self.ground.first_candidate_row(normal)
        if row is None or h - row < 16:
            return flow, False
        r0 = 0 if margin is None else max(0, min(row - int(margin), h - 16))
        H = self._own_prior
        if H is not None:
            H = self.K @ np.linalg.inv(H) @ self._Kinv  # x_prev ~ H x_cur: the warp maps previous pixels onto current
        elif self.cfg.compensate:
            H = self._homographies()[0]
        out = np.empty_like(flow)  # rows r0: are written below, whichever way
        out[:r0] = flow[:r0]
        if H is None:
            out[r0:] = self._ground_flow(prev[r0:], cur[r0:])
            return out, False
        r = self._ground_flow(self._warp_rows(prev, H, r0, h), cur[r0:]).reshape(-1, 2)
        self._recompose(r, H, slice(r0 * w, h * w), out.reshape(-1, 2))
        return out, True

    def _compensated(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        Hg, Hr = self._homographies()
        w, h = self.size
        top = self._n_top  # rows above the horizon use the rotation, the rest the ground plane
        warped = np.empty_like(prev)
        # each region warped on its own rows only
        if top:
            warped[:top] = self._warp_rows(prev, Hr, 0, top)
        if top < h:
            warped[top:] = self._warp_rows(prev, Hg, top, h)
        r = self._flow(warped, cur).reshape(-1, 2)  # negated backward residual: cur(q) ~ warped(q - r(q))
        flow = np.empty((h * w, 2), np.float32)
        split = top * w
        for sl, H in ((slice(0, split), Hr), (slice(split, h * w), Hg)):
            if sl.start != sl.stop:
                self._recompose(r[sl], H, sl, flow)
        return flow.reshape(h, w, 2)

    def _update_prior(self, feats: np.ndarray) -> None:
        if self._rot_idx is None or not self.cfg.compensate:
            return
        rot = np.asarray(feats[self._rot_idx], float)
        tz = float(feats[self._tz_idx])
        if not (np.all(np.isfinite(rot)) and np.isfinite(tz)):
            self._prior = None
            return
        self._prior = (np.clip(rot, -MAX_PRIOR_ROTATION, MAX_PRIOR_ROTATION), float(np.clip(tz, 0.0, MAX_PRIOR_SPEED)))

    def _prior_normal(self, given: np.ndarray | None) -> np.ndarray | None:
        if given is not None:
            return given
        g = self._ground_prev
        if self.cfg.ground.track_normal and g is not None and g.measured:
            return g.normal
        return None  # the estimator's reference normal

    def step(self, frame: np.ndarray, prior_normal: np.ndarray | None = None, climb: float | None = None,
             prior_rotation: np.ndarray | None = None) -> MotionStep | None:
        """Features, flow, ground-plane motion and standstill of ``frame`` against the previous one
        (None for the first frame).

        ``prior_normal``: this frame's ground normal in camera axes from outside (the gravity
        direction of the autopilot's attitude, ``geometry.gravity_in_camera``), or None.
        ``climb``: the measured height change into this frame, ``h_{i-1} / h_i - 1`` (a rangefinder's
        heights), or None (``GroundPlaneEstimator.estimate``).
        ``prior_rotation``: the camera's rotation into this frame from the autopilot's attitudes (3x3,
        ``geometry.relative_camera_rotations``), or None: the prior of the ground fit's rotation, and the
        rotation the depth carrier uses where the ground is not measured.
        """
        cur = self._check(frame)
        prev, self._prev = self._prev, cur
        if prev is None:
            return None
        t0 = time.perf_counter()
        compensated = self.cfg.compensate and (self._prior is not None or self._ground_prior is not None)
        flow = self._compensated(prev, cur) if compensated else self._flow(prev, cur)
        ground = None
        if self.ground is not None:
            normal = self._prior_normal(prior_normal)
            gflow, own_compensated = flow, False
            if self._ground_flow is not None:
                gflow, own_compensated = self._own_ground_flow(prev, cur, flow, normal)
            ground = self.ground.estimate(gflow, prior_normal=normal, prior_motion=self._ground_prev,
                                          climb=climb, prior_rotation=prior_rotation)
            self._ground_prev = ground
            # an uncompensated flow under-reads fast motion, and a plane fitted to it even more than the band
            # medians: the ground estimate becomes the prior only from a compensated flow on
            plausible = (ground.measured and float(np.linalg.norm(ground.t_over_h)) <= MAX_PRIOR_SPEED
                         and float(np.max(np.abs(ground.rotation))) <= MAX_PRIOR_ROTATION)  # the same plausible range
            use = compensated and self.cfg.ground.compensate != "none" and plausible
            self._ground_prior = ground.homography() if use else None
            if self._ground_flow is not None:
                self._own_prior = ground.homography() if (own_compensated and plausible) else None
        still, med, _ = self.standstill.check(flow, ground, cur)
        feats = self.features(flow, ground=ground)
        carried = None
        if self.carrier is not None and not still:  # standing still, the kept depths stay valid
            gc = self.cfg.ground
            confident = bool(ground.measured and ground.confidence >= gc.carry_min_confidence)
            R0 = None if ground.measured else self.ground.prior_rotation(prior_rotation)
            if ground.measured:
                rot = np.asarray(ground.rotation, float)
            elif R0 is not None:
                rot = log_so3(R0[None])[0]  # the attitude's
            else:
                rot = None if self._rot_idx is None else np.asarray(feats[self._rot_idx], float)
            carried = self.carrier.step(flow, rot, ground.t_over_h if ground.measured else None, confident, ground.normal,
                                        climb, ambiguous=ground.wall_overlap >= gc.carry_max_overlap)
        self._update_prior(feats)
        return MotionStep(features=feats, flow=flow, ms=(time.perf_counter() - t0) * 1e3, ground=ground, standstill=still,
                          flow_median_px=med, carried=carried)


def climbs_from_heights(heights: np.ndarray | None) -> np.ndarray | None:
    """The measured height change into each frame, ``h_{i-1} / h_i - 1`` ``(N,)`` (row 0 NaN), of per-frame
    heights ``(N,)`` in metres: the centre of the ground estimate's prior on ``n^T v``
    (``motion.ground``, eq. 2). None for None; NaN where a height is not finite and positive, and where it
    did not change (a constant height, or a rangefinder reading held: no information on the climb, so the
    default prior, centred on none, applies)."""
    if heights is None:
        return None
    h = np.asarray(heights, float).reshape(-1)
    out = np.full(len(h), np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        out[1:] = h[:-1] / h[1:] - 1.0
    out[~np.isfinite(out)] = np.nan
    ok = np.isfinite(h) & (h > 0)
    out[1:][~(ok[1:] & ok[:-1])] = np.nan
    out[out == 0.0] = np.nan
    return out


def track_sequence(images: np.ndarray, K: np.ndarray, cfg: MotionConfig | None = None, *, consumers: tuple = (),
                   progress: bool = False, desc: str = "flow", prior_normals: np.ndarray | None = None,
                   climbs: np.ndarray | None = None, prior_rotations: np.ndarray | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Run the front-end over frames ``(N, h, w)`` uint8: frame-aligned features ``(N, F)``
    (row 0 NaN) and the per-frame milliseconds ``(N,)``.

    Each of ``consumers`` gets, for every frame i >= 1, ``consumer.step_flow(i, flow)`` if it has
    that method (e.g. a flow odometry) and ``consumer.step_motion(i, step)`` with the whole
    :class:`MotionStep` if it has that one (e.g. ``sparsenav.motion.ground.GroundRecorder``), so
    the flow is computed once for all of them. ``prior_normals``: ``(N, 3)`` ground normals in
    camera axes, one per frame (from the attitude), for the ground-plane estimate; ``climbs``: ``(N,)``
    the measured height change into each frame (``climbs_from_heights``; NaN where unknown); ``prior_rotations``:
    ``(N, 3, 3)`` the camera's rotation into each frame from the attitudes (``geometry.relative_camera_rotations``;
    NaN where unknown).
    """
    imgs = np.asarray(images)
    if imgs.ndim != 3:
        raise DataError(f"track_sequence needs frames of shape (N, h, w), got {imgs.shape}.")
    n, h, w = imgs.shape
    if prior_normals is not None:
        prior_normals = np.asarray(prior_normals, float)
        if prior_normals.shape != (n, 3):
            raise DataError(f"track_sequence needs one prior normal per frame, shape ({n}, 3), got {prior_normals.shape}.")
    if climbs is not None:
        climbs = np.asarray(climbs, float).reshape(-1)
        if climbs.shape != (n,):
            raise DataError(f"track_sequence needs one climb per frame, {n}, got {climbs.shape[0]}.")
    if prior_rotations is not None:
        prior_rotations = np.asarray(prior_rotations, float)
        if prior_rotations.shape != (n, 3, 3):
            raise DataError(f"track_sequence needs one prior rotation per frame, shape ({n}, 3, 3), got {prior_rotations.shape}.")
    fe = MotionFrontEnd(cfg, K, (w, h))
    F = np.full((n, fe.n_features), np.nan, np.float32)
    ms = np.zeros(n)
    flow_users = [c for c in consumers if hasattr(c, "step_flow")]
    step_users = [c for c in consumers if hasattr(c, "step_motion")]
    it = range(n)
    if progress:
        import sys

        from tqdm import tqdm

        it = tqdm(it, desc=desc, unit="frame", leave=False, file=sys.stderr)
    for i in it:
        st = fe.step(imgs[i], prior_normal=None if prior_normals is None else prior_normals[i],
                     climb=None if climbs is None else float(climbs[i]),
                     prior_rotation=None if prior_rotations is None else prior_rotations[i])
        if st is None:
            continue
        F[i] = st.features
        ms[i] = st.ms
        for c in flow_users:
            c.step_flow(i, st.flow)
        for c in step_users:
            c.step_motion(i, st)
    return F, ms


class FeatureHistory:
    """The last ``n`` per-frame feature vectors of a stream, newest first, for stacks of flows."""

    def __init__(self, n: int) -> None:
        self._d: deque = deque(maxlen=max(1, int(n)))

    def push(self, f: np.ndarray) -> None:
        self._d.appendleft(np.asarray(f, np.float32))

    def reset(self) -> None:
        self._d.clear()

    def __len__(self) -> int:
        return len(self._d)

    def stacked(self, k: int) -> np.ndarray:
        """The newest ``k`` vectors concatenated (newest first)."""
        if k > len(self._d):
            raise UsageError(f"{k} flows asked for, {len(self._d)} buffered.")
        return np.concatenate([self._d[j] for j in range(k)])
