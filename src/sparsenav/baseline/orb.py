"""Monocular frame-to-frame ORB odometry with a keypoint cap (the paper's ORB-100 baseline).

Per frame, on the full-resolution undistorted gray image: ORB keypoints
(``cv2.ORB_create(nfeatures=cfg.nfeatures)``), brute-force Hamming matching with
cross-check against the previous frame, the essential matrix by a robust estimator
(``cv2.findEssentialMat``; ``cfg.estimator`` picks OpenCV's classic RANSAC, the default,
or its USAC ``USAC_DEFAULT`` / ``USAC_MAGSAC``) and OpenCV's ``recoverPose`` chirality check
(``recover_pose``: the same result in less time). OpenCV's ``(R, t)`` maps points
from camera i-1 to camera i (``X_i = R X_{i-1} + t``); the camera's motion in the
frame of camera i-1 is its inverse ``[R^T | -R^T t]``, with the translation a unit
direction (monocular scale is unknown).

Decisions (DESIGN.md leaves them open):

- A frame *fails* when fewer than 8 cross-checked matches exist, the essential matrix
  cannot be estimated, or fewer than ``cfg.min_inliers`` matches pass the chirality
  check of ``recoverPose``, or (only when ``cfg.max_rotation_deg`` is set; off by
  default, so the baseline stays the plain frame-to-frame method) when the rotation
  exceeds that many degrees. When ``findEssentialMat`` returns several candidate
  matrices, the one with the most chirality inliers is kept.
- ``OrbOdometry.step`` on a failed frame returns the last good motion (constant
  velocity; identity/zero before the first good frame) with ``ok = False``.
  ``OrbResult.rel_R`` / ``t_unit`` store the *measurement* as the architecture
  contract says (identity / zero where ``ok`` is False and at frame 0);
  ``motions``/``unit_motions``/``poses`` fill failed frames by constant velocity
  (``hold=True``, the default), which is exactly what ``step`` returned.
- Frame 0 has no motion: ``ok[0]`` is False and it is not counted in ``n_failed``.
- Scale: ``scale_from_gt(poses)`` gives the ground-truth step length of every frame
  ("GT step scale", the usual monocular-VO convention of the KITTI literature; it
  uses ground truth and says so in every output); otherwise a constant speed
  (``cfg.speed`` metres per frame).
- ``ms`` per frame is the time of ``step`` (undistortion, ORB, matching, RANSAC, pose),
  excluding reading the frame from disk.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import cv2
import numpy as np

from sparsenav.config.baseline import BaselineConfig
from sparsenav.data.base import CameraModel, Sequence
from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import integrate_motions, integrate_relative, planar_from_se3, se3, step_lengths

#: ``BaselineConfig.estimator`` -> OpenCV's ``findEssentialMat`` method flag name
ESTIMATORS = {"ransac": "RANSAC", "usac": "USAC_DEFAULT", "magsac": "USAC_MAGSAC"}

__all__ = ["ESTIMATORS", "OrbStep", "OrbOdometry", "OrbResult", "run_orb", "scale_from_gt", "constant_scale",
           "essential_pose", "recover_pose", "camera_motion"]


def recover_pose(E: np.ndarray, p1: np.ndarray, p2: np.ndarray, K: np.ndarray, mask: np.ndarray | None = None,
                 distance: float = 50.0) -> tuple[int, np.ndarray, np.ndarray]:
    """``cv2.recoverPose(E, p1, p2, K, mask=mask)``'s ``(n_good, R, t)``, in 55-60 % of its time (from a
    hundred points on; 0.30 against 0.36 ms on 60).

    OpenCV decomposes E into R1, R2 and +-t, triangulates every point for each of the four poses (a 4x4
    SVD a point, ``cv2.triangulatePoints``) and keeps the pose with the most points of the mask in front
    of both cameras and nearer than ``distance`` (50, its default, in units of the baseline), ties broken
    in the order (R1, t), (R2, t), (R1, -t), (R2, -t). Here the same tests run on the same triangulation,
    with two savings: only the mask's points are triangulated (the count ANDs the mask anyway), and the
    poses with -t need no triangulation of their own, because negating the last column of ``[R | t]``
    negates the last component of the null vector and nothing else (the DLT rows of the first camera
    have no fourth entry): every depth changes sign. ``R`` and ``t`` are ``cv2.decomposeEssentialMat``'s,
    so they are OpenCV's bit for bit; the counts are equal on every candidate of the tests (synthetic
    scenes with noise, outliers and points at the distance limit, and the flow odometry's real KITTI
    correspondences: tests/test_orb.py). On those 757 correspondence sets (about 480 points each, KITTI 00, 03
    and 07) it takes 1.20 ms against OpenCV's 2.03 (median, one thread, 2026-12-21). ``p1``, ``p2``: ``(n, 2)``
    pixels; ``mask``: ``(n,)`` or ``(n, 1)``, nonzero for the points to count (``findEssentialMat``'s inliers),
    None for all."""
    a = np.asarray(p1, np.float64).reshape(-1, 2)
    b = np.asarray(p2, np.float64).reshape(-1, 2)
    m = np.ones(len(a), bool) if mask is None else (np.asarray(mask).reshape(-1) != 0)
    R1, R2, t = cv2.decomposeEssentialMat(np.asarray(E, np.float64))
    if not m.any():
        return 0, R1, t  # OpenCV: four counts of 0, the first pose
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    x1 = np.stack([(a[m, 0] - cx) / fx, (a[m, 1] - cy) / fy])
    x2 = np.stack([(b[m, 0] - cx) / fx, (b[m, 1] - cy) / fy])
    P0 = np.eye(3, 4)
    d = float(distance)
    counts = {}  # (rotation index, sign of t) -> points of the mask in front of both cameras, nearer than d
    for j, R in enumerate((R1, R2)):
        P = np.hstack([R, t])
        Q = cv2.triangulatePoints(P0, P, x1, x2)  # (4, n) homogeneous, each of unit norm and arbitrary sign
        s = Q[2] * Q[3]
        rz = P[2, 0] * Q[0] + P[2, 1] * Q[1] + P[2, 2] * Q[2]  # (R X)_z, X unnormalised
        with np.errstate(divide="ignore", invalid="ignore"):
            z1 = Q[2] / Q[3]  # depth in the first camera
            z2 = rz / Q[3] + P[2, 3]  # in the second
            z2m = rz / -Q[3] - P[2, 3]  # in the second, for -t
        counts[j, 1] = int(np.count_nonzero((s > 0) & (z1 < d) & (z2 > 0) & (z2 < d)))
        counts[j, -1] = int(np.count_nonzero((s < 0) & (-z1 < d) & (z2m > 0) & (z2m < d)))
    # OpenCV's order on ties: (R1, t), (R2, t), (R1, -t), (R2, -t); argmax takes the first of the largest
    order = ((0, 1), (1, 1), (0, -1), (1, -1))
    j, sign = order[int(np.argmax([counts[k] for k in order]))]
    return counts[j, sign], (R1, R2)[j], t if sign > 0 else -t


def essential_pose(p1: np.ndarray, p2: np.ndarray, K: np.ndarray, method: int, prob: float, threshold: float
                   ) -> tuple[int, np.ndarray, np.ndarray] | None:
    """``(n_inliers, R, t)`` of the chirality check (``recover_pose``, OpenCV's ``recoverPose``) for the
    correspondences p1 -> p2 (pixels), the essential matrix by ``cv2.findEssentialMat`` with ``method``;
    when it returns several candidate matrices, the one with the most chirality inliers. None when no pose
    could be recovered."""
    try:
        E, mask = cv2.findEssentialMat(p1, p2, K, method=method, prob=float(prob), threshold=float(threshold))
    except cv2.error:  # degenerate minimal sets can make the 5-point solver assert
        return None
    if E is None or E.shape[0] < 3 or mask is None:
        return None
    best = None
    for k in range(E.shape[0] // 3):
        try:
            n_in, R, t = recover_pose(E[3 * k : 3 * k + 3], p1, p2, K, mask)
        except cv2.error:
            continue
        if best is None or n_in > best[0]:
            best = (int(n_in), R, t)
    return best


def camera_motion(R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """OpenCV's ``X2 = R X1 + t`` as the pose of camera 2 in camera 1, ``[R^T | -R^T t]``, with the
    translation a unit direction; None when it has none."""
    Rc = R.T
    tc = -R.T @ np.asarray(t).ravel()
    nrm = np.linalg.norm(tc)
    if not nrm > 0:
        return None
    return Rc, tc / nrm


@dataclass
class OrbStep:
    """Output of one :meth:`OrbOdometry.step`: motion of the camera since the previous frame."""

    R: np.ndarray  #: (3,3) rotation of camera i in the frame of camera i-1
    t_unit: np.ndarray  #: (3,) unit direction of camera i's position in frame i-1 (zero if none yet)
    ok: bool  #: measured this frame (False: constant-velocity hold, or first frame)
    n_inliers: int
    ms: float  #: processing time of this step in milliseconds
    n_matches: int = 0

    def unit_motion(self) -> np.ndarray:
        """Planar unit motion (dx, dz, yaw): translation direction along camera x/z, yaw =
        atan2(R[0,2], R[2,2]) (the reduction of ``OrbResult.unit_motions``)."""
        R = np.asarray(self.R, float)
        t = np.asarray(self.t_unit, float)
        return np.array([t[0], t[2], np.arctan2(R[0, 2], R[2, 2])])


class OrbOdometry:
    """Streaming frame-to-frame monocular ORB odometry (``step`` one gray frame at a time)."""

    def __init__(self, camera: CameraModel, cfg: BaselineConfig | None = None, undistort: bool = True) -> None:
        self.cfg = cfg or BaselineConfig()
        self.camera = camera
        self.K = np.asarray(camera.K, float)
        self._orb = cv2.ORB_create(nfeatures=int(self.cfg.nfeatures))
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
        self._method = getattr(cv2, ESTIMATORS[self.cfg.estimator])
        self._maps = None
        dist = np.asarray(camera.dist, float).ravel()
        if undistort and dist.size and np.any(dist != 0):
            size = (int(camera.width), int(camera.height))
            if camera.model == "equidistant":
                m1, m2 = cv2.fisheye.initUndistortRectifyMap(self.K, dist[:4], np.eye(3), self.K, size, cv2.CV_16SC2)
            else:
                m1, m2 = cv2.initUndistortRectifyMap(self.K, dist, None, self.K, size, cv2.CV_16SC2)
            self._maps = (m1, m2)
        self.reset()

    def reset(self) -> None:
        self._prev_kp: np.ndarray | None = None
        self._prev_des: np.ndarray | None = None
        self._last_R = np.eye(3)
        self._last_t = np.zeros(3)
        self.n_frames = 0
        self.n_failed = 0

    def _prepare(self, gray: np.ndarray) -> np.ndarray:
        g = np.asarray(gray)
        if g.ndim == 3:
            g = cv2.cvtColor(g, cv2.COLOR_BGR2GRAY)
        if g.ndim != 2:
            raise DataError(f"ORB odometry needs a 2-D gray frame, got shape {g.shape}.")
        if g.dtype != np.uint8:
            g = np.clip(g, 0, 255).astype(np.uint8)
        if self._maps is not None:
            if g.shape != (self.camera.height, self.camera.width):
                raise DataError(
                    f"Frame is {g.shape[1]}x{g.shape[0]} but the calibration is for "
                    f"{self.camera.width}x{self.camera.height}; ORB runs on full-resolution frames."
                )
            g = cv2.remap(g, self._maps[0], self._maps[1], cv2.INTER_LINEAR)
        return g

    def _estimate(self, kp1: np.ndarray, des1: np.ndarray, kp2: np.ndarray, des2: np.ndarray):
        """Relative motion from frame 1 to frame 2, or ``None``; also counts."""
        matches = self._matcher.match(des1, des2)
        n_m = len(matches)
        if n_m < 8:
            return None, 0, n_m
        i1 = np.fromiter((m.queryIdx for m in matches), int, n_m)
        i2 = np.fromiter((m.trainIdx for m in matches), int, n_m)
        p1, p2 = kp1[i1], kp2[i2]
        best = essential_pose(p1, p2, self.K, self._method, self.cfg.ransac_prob, self.cfg.ransac_threshold)
        if best is None:
            return None, 0, n_m
        n_in, R, t = best
        if n_in < self.cfg.min_inliers or not np.all(np.isfinite(R)) or not np.all(np.isfinite(t)):
            return None, n_in, n_m
        if self.cfg.max_rotation_deg is not None:
            ang = np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
            if ang > self.cfg.max_rotation_deg:
                return None, n_in, n_m
        motion = camera_motion(R, t)
        if motion is None:
            return None, n_in, n_m
        return motion, n_in, n_m

    def step(self, gray: np.ndarray) -> OrbStep:
        """Process the next frame; the motion is that of the camera since the previous frame."""
        t0 = time.perf_counter()
        g = self._prepare(gray)
        kps, des = self._orb.detectAndCompute(g, None)
        kp = np.array([k.pt for k in kps], dtype=np.float64).reshape(-1, 2)
        first = self._prev_kp is None
        est, n_in, n_m = (None, 0, 0)
        if not first and des is not None and self._prev_des is not None and len(kp) >= 8 and len(self._prev_kp) >= 8:
            est, n_in, n_m = self._estimate(self._prev_kp, self._prev_des, kp, des)
        self._prev_kp, self._prev_des = kp, des
        self.n_frames += 1
        if est is not None:
            self._last_R, self._last_t = est
            ok = True
        else:
            ok = False
            if not first:
                self.n_failed += 1
        ms = (time.perf_counter() - t0) * 1e3
        if first:
            return OrbStep(np.eye(3), np.zeros(3), False, 0, ms, 0)
        return OrbStep(self._last_R.copy(), self._last_t.copy(), ok, int(n_in), ms, int(n_m))


def scale_from_gt(poses: np.ndarray) -> np.ndarray:
    """Frame-aligned ground-truth step lengths ``(N,)`` ("GT step scale"; row 0 is 0)."""
    return step_lengths(np.asarray(poses, float))


def constant_scale(n: int, speed: float) -> np.ndarray:
    """Constant speed scale: ``speed`` metres every frame (row 0 is 0)."""
    s = np.full(int(n), float(speed))
    if n:
        s[0] = 0.0
    return s


@dataclass
class OrbResult:
    """Frame-aligned output of :func:`run_orb` (row i: motion from frame i-1 to frame i)."""

    rel_R: np.ndarray  #: (N,3,3) measured rotation; identity where not ok
    t_unit: np.ndarray  #: (N,3) measured unit translation; zero where not ok
    ok: np.ndarray  #: (N,) bool
    n_inliers: np.ndarray  #: (N,) int
    ms: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))  #: (N,) per-frame ms
    name: str = ""

    def __len__(self) -> int:
        return len(self.ok)

    @property
    def n_failed(self) -> int:
        """Frames after the first where the motion could not be measured."""
        return int((~self.ok[1:]).sum()) if len(self.ok) > 1 else 0

    @property
    def ms_per_frame(self) -> float:
        return float(np.mean(self.ms[1:])) if len(self.ms) > 1 else float(np.mean(self.ms)) if len(self.ms) else 0.0

    def held(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R, t_unit)`` with failed frames filled by the last good motion (constant velocity)."""
        n = len(self.ok)
        idx = np.where(self.ok, np.arange(n), -1)
        idx = np.maximum.accumulate(idx) if n else idx
        R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        t = np.zeros((n, 3))
        have = idx >= 0
        R[have] = self.rel_R[idx[have]]
        t[have] = self.t_unit[idx[have]]
        return R, t

    def _scale(self, scale: float | np.ndarray) -> np.ndarray:
        s = np.asarray(scale, float)
        if s.ndim == 0:
            return np.full(len(self.ok), float(s))
        if s.shape != (len(self.ok),):
            raise UsageError(f"A per-frame scale needs {len(self.ok)} values, got shape {s.shape}.")
        return s

    def relative_se3(self, scale: float | np.ndarray, hold: bool = True) -> np.ndarray:
        """``(N,4,4)`` scaled relative transforms (row 0 identity)."""
        R, t = self.held() if hold else (self.rel_R, self.t_unit)
        T = se3(R, t * self._scale(scale)[:, None])
        if len(T):
            T[0] = np.eye(4)
        return T

    def motions(self, scale: float | np.ndarray, hold: bool = True) -> np.ndarray:
        """Frame-aligned planar motions ``(N,3)`` = (dx, dz, yaw); row 0 NaN."""
        m = planar_from_se3(self.relative_se3(scale, hold))
        if len(m):
            m[0] = np.nan
        return m

    def unit_motions(self, hold: bool = True) -> np.ndarray:
        """Planar motions with unit translation (scale 1): the corrector's geometric input."""
        return self.motions(1.0, hold)

    def poses(self, scale: float | np.ndarray, hold: bool = True) -> np.ndarray:
        """Trajectory ``(N,4,4)`` from the planar motions by eq. 21-22 (``geometry.integrate_motions``)."""
        return integrate_motions(self.motions(scale, hold))

    def poses_se3(self, scale: float | np.ndarray, hold: bool = True) -> np.ndarray:
        """Trajectory ``(N,4,4)`` from the full 3-D relative motions."""
        return integrate_relative(self.relative_se3(scale, hold)[1:])


def run_orb(seq: Sequence, cfg: BaselineConfig | None = None, progress: bool = True, undistort: bool = True) -> OrbResult:
    """Run :class:`OrbOdometry` over every frame of ``seq`` (full resolution)."""
    from tqdm import tqdm

    cfg = cfg or BaselineConfig()
    n = len(seq)
    if n < 2:
        raise DataError(f"ORB odometry needs at least 2 frames; {seq.name} has {n}.")
    odo = OrbOdometry(seq.camera, cfg, undistort=undistort)
    rel_R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    t_unit = np.zeros((n, 3))
    ok = np.zeros(n, bool)
    n_in = np.zeros(n, int)
    ms = np.zeros(n)
    for i in tqdm(range(n), desc=f"ORB {seq.name}", unit="frame", disable=not progress, file=None):
        st = odo.step(seq.frame(i))
        ok[i], n_in[i], ms[i] = st.ok, st.n_inliers, st.ms
        if st.ok:
            rel_R[i], t_unit[i] = st.R, st.t_unit
    return OrbResult(rel_R=rel_R, t_unit=t_unit, ok=ok, n_inliers=n_in, ms=ms, name=seq.name)
