"""Monocular odometry from the motion front-end's dense flow (the corrector's cheap partner).

The flow the motion front-end computes once per frame (``sparsenav.motion``) gives dense
correspondences for free: on a grid of the current frame's pixels (every
``cfg.grid_step`` pixels) the point q came from ``q - flow(q)`` of the previous frame.
The essential matrix comes from OpenCV's robust estimator (``cfg.estimator``, USAC by
default) and the pose from OpenCV's ``recoverPose`` check (``baseline.orb.recover_pose``),
exactly as the ORB baseline does with its keypoint matches, so the output is the same
unit-scale ``OrbStep`` / ``OrbResult`` (translation direction only; monocular scale is unknown).

Decisions: correspondences whose source falls outside the previous frame are dropped; a
frame fails (and holds the last good motion, constant velocity) when the median flow is
below ``cfg.min_flow`` pixels (no measurable translation: the direction would be noise),
when the estimator fails, or when fewer than ``cfg.min_inliers`` correspondences pass the
chirality check. It costs the robust estimate and the chirality check on about 480 points of
KITTI's 320 x 97 flow (0.9 + 1.2 ms with USAC, one thread, 2026-12-21; the chirality check was
``cv2.recoverPose``'s 2.0 ms before), on top of the flow the model computes anyway.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from sparsenav.baseline.orb import ESTIMATORS, OrbResult, OrbStep, camera_motion, essential_pose
from sparsenav.config.baseline import FlowOdometryConfig
from sparsenav.errors import DataError

__all__ = ["FlowOdometry", "FlowOdometryRecorder"]


class FlowOdometry:
    """Frame-to-frame odometry from dense flow fields of one working size (``step(flow)``)."""

    def __init__(self, K: np.ndarray, size: tuple[int, int], cfg: FlowOdometryConfig | None = None) -> None:
        self.cfg = cfg or FlowOdometryConfig()
        self.K = np.asarray(K, float)
        self.size = (int(size[0]), int(size[1]))
        w, h = self.size
        s = int(self.cfg.grid_step)
        vv, uu = np.mgrid[s // 2 : h : s, s // 2 : w : s]
        self._v, self._u = vv.ravel(), uu.ravel()
        self._cur = np.stack([uu.ravel(), vv.ravel()], axis=1).astype(np.float64)
        self._method = getattr(cv2, ESTIMATORS[self.cfg.estimator])
        self.reset()

    def reset(self) -> None:
        self._last_R = np.eye(3)
        self._last_t = np.zeros(3)
        self._have = False

    def _estimate(self, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray, int] | None:
        f = flow[self._v, self._u].astype(np.float64)
        prev = self._cur - f
        w, h = self.size
        inside = (prev[:, 0] >= 0) & (prev[:, 0] <= w - 1) & (prev[:, 1] >= 0) & (prev[:, 1] <= h - 1) & np.all(np.isfinite(f), axis=1)
        if inside.sum() < self.cfg.min_inliers or np.median(np.hypot(f[inside, 0], f[inside, 1])) < self.cfg.min_flow:
            return None
        p1, p2 = prev[inside], self._cur[inside]
        best = essential_pose(p1, p2, self.K, self._method, self.cfg.prob, self.cfg.threshold)
        if best is None or best[0] < self.cfg.min_inliers:
            return None
        n_in, R, t = best
        motion = camera_motion(R, t)
        if motion is None or not np.all(np.isfinite(motion[0])):
            return None
        return motion[0], motion[1], n_in

    def step(self, flow: np.ndarray) -> OrbStep:
        """The camera's motion since the previous frame from this frame's flow ``(h, w, 2)``."""
        t0 = time.perf_counter()
        fl = np.asarray(flow)
        if fl.shape != (self.size[1], self.size[0], 2):
            raise DataError(f"A flow of shape {fl.shape} does not match the flow odometry's {self.size[0]}x{self.size[1]}.")
        est = self._estimate(fl)
        ok = est is not None
        n_in = 0
        if ok:
            self._last_R, self._last_t, n_in = est
            self._have = True
        return OrbStep(self._last_R.copy(), self._last_t.copy(), ok, int(n_in), (time.perf_counter() - t0) * 1e3,
                       len(self._u))


class FlowOdometryRecorder:
    """A :func:`sparsenav.motion.frontend.track_sequence` consumer that runs :class:`FlowOdometry`
    on every flow and collects an ``OrbResult`` (frame-aligned; frame 0 has no motion)."""

    def __init__(self, n: int, K: np.ndarray, size: tuple[int, int], cfg: FlowOdometryConfig | None = None,
                 name: str = "") -> None:
        self.odo = FlowOdometry(K, size, cfg)
        self.rel_R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        self.t_unit = np.zeros((n, 3))
        self.ok = np.zeros(n, bool)
        self.n_inliers = np.zeros(n, int)
        self.ms = np.zeros(n)
        self.name = name

    def step_flow(self, i: int, flow: np.ndarray) -> None:
        st = self.odo.step(flow)
        self.ok[i], self.n_inliers[i], self.ms[i] = st.ok, st.n_inliers, st.ms
        if st.ok:
            self.rel_R[i], self.t_unit[i] = st.R, st.t_unit

    def result(self) -> OrbResult:
        return OrbResult(rel_R=self.rel_R, t_unit=self.t_unit, ok=self.ok, n_inliers=self.n_inliers, ms=self.ms,
                         name=self.name)
