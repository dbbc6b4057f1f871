"""Motion features from one dense flow field, in normalised camera coordinates.

A pixel (u, v) of the working-size frame has normalised coordinates
``x = (u - cx) / fx``, ``y = (v - cy) / fy`` (intrinsics of the calibration scaled to the
working size), and its flow (du, dv) pixels becomes ``(a, b) = (du / fx, dv / fy)``:
units that do not depend on the camera or the resolution, so a read-out learned on one
camera applies to another.

For a camera moving by T = (Tx, Ty, Tz) and rotating by Ω = (Ωx, Ωy, Ωz) between the frames
(small motion, camera axes x right, y down, z forward), a static point at depth Z flows by
(Longuet-Higgins and Prazdny 1980)::

    a = (-Tx + x Tz) / Z + x y Ωx - (1 + x²) Ωy + y Ωz
    b = (-Ty + y Tz) / Z + (1 + y²) Ωx - x y Ωy - x Ωz

Ωy is the yaw (positive: a right turn, ``sparsenav.geometry``). Two regions come from the
calibration, not from pixel rows: the **horizon** is the row of the principal point
(y = 0, a camera mounted level), ``horizon_margin`` wide.

- **Above the horizon** the scene is far, so the flow is rotation-dominated: a robust fit
  of the rotational terms alone gives (Ωx, Ωy, Ωz) and the median of ``-a / (1 + x²)``
  gives the yaw directly.
- **Below the horizon** the scene is taken as the ground plane at height h, where
  ``1 / Z = y / h``: the flow is linear in (Ω, T / h). A robust fit gives all six, and
  ``(b - rotational part) / y²`` is ``Tz / h``: forward speed over camera height. Its
  median in three bands of the ground (from the vertical flow in the central columns, and
  from the horizontal expansion in the outer columns) is a second, simpler estimate,
  computed exactly rather than to first order: the rotation fitted above the horizon is
  removed from each sample's previous position by its homography, and a ground point
  moving from row y' to y (normalised, below the horizon) gives ``Tz/h = 1/y' - 1/y``, so
  that neither fast motion nor fast turns bias it.

Known limits (measured, tests/test_motion.py): near the horizon (band 0) the estimate
divides by a small y and is noisy; in a street canyon the walls above the horizon are
near, their expansion reads as pitch in the rotation fit, and the vertical estimates of
Tz/h come out 1.2-1.5 times too high (the horizontal expansion ones stay within 10 %).
The read-out learns the scale of each feature, so a bias that is the same everywhere
costs nothing; KITTI's sequences differ in it by about 15 %.

The opt-in group ``ground`` (not in the default ``groups``) holds the ground-plane motion estimate
of ``sparsenav.motion.ground`` (``GROUND_NAMES``): translation over the previous height, the unit
normal, the rotation vector, the inlier share, the residual (pixels) and whether it was measured
(1/0). Where it is not measured the translation, rotation and residual are 0, the normal is the
prior's. The front-end passes its own estimate; called alone, ``FlowFeatures`` fits one with the
reference normal as the prior.

Robust fits are iteratively re-weighted least squares with Huber weights (scale from the
median absolute residual), on flow samples every ``sample_step`` pixels. Grid statistics
are the mean and median of (a, b) in each cell of a ``grid`` (columns x rows) over the frame.

``FlowFeatures(K, size, cfg)(flow)`` returns one vector; ``names`` labels its entries.
Everything is numpy (no OpenCV): the flow itself comes from ``sparsenav.motion.flow``.
"""

from __future__ import annotations

import functools

import numpy as np

from sparsenav.config.motion import MotionConfig
from sparsenav.errors import DataError
from sparsenav.geometry import rodrigues, solve_small

__all__ = ["FlowFeatures", "GEOMETRIC_NAMES", "GROUND_NAMES", "feature_names"]

GEOMETRIC_NAMES = (
    "upper_wx", "upper_wy", "upper_wz",  # rotation fit above the horizon
    "ground_wx", "ground_wy", "ground_wz", "ground_tx_h", "ground_ty_h", "ground_tz_h",  # ground-plane fit
    "upper_yaw_median", "ground_yaw_median",  # robust one-number yaw estimates
    "band0_tz_h_vertical", "band1_tz_h_vertical", "band2_tz_h_vertical",  # Tz/h per ground band, from b
    "band0_tz_h_expansion", "band1_tz_h_expansion", "band2_tz_h_expansion",  # Tz/h per ground band, from a
    "upper_residual", "ground_residual", "ground_inliers",  # fit quality
)
GROUND_NAMES = (
    "gp_tx_h", "gp_ty_h", "gp_tz_h",  # translation over the previous camera's height
    "gp_nx", "gp_ny", "gp_nz",  # unit ground normal of the current frame
    "gp_wx", "gp_wy", "gp_wz",  # rotation vector
    "gp_inliers", "gp_residual", "gp_measured",  # inlier share, residual (pixels), 1 when measured
)
N_BANDS = 3
_HUBER = 1.345
_IRLS_ITERS = 3
_CENTRAL = 0.35  # |x| below this: the central columns of the ground median


def _irls(AT: np.ndarray, y: np.ndarray, iters: int = _IRLS_ITERS) -> tuple[np.ndarray, float, float]:
    """Huber IRLS solution of ``A θ ≈ y`` with ``AT = A^T`` (unknowns x rows, C-contiguous);
    returns (θ, robust residual scale, inlier fraction).

    Each iteration solves the weighted normal equations (a few unknowns, thousands of rows);
    the scale is 1.4826 times the median absolute residual."""
    good = np.isfinite(y)
    if not good.all():
        AT, y = np.ascontiguousarray(AT[:, good]), y[good]
    p, n = AT.shape
    if n < p:
        return np.zeros(p), 0.0, 0.0
    w = np.empty(n)
    theta = np.zeros(p)
    scale = 0.0
    ridge = 1e-12 * np.eye(p)
    r = np.abs(y)
    Aw = np.empty_like(AT)
    for it in range(iters):
        A1 = AT if it == 0 else np.multiply(AT, w, out=Aw)  # unit weights at first: A^T itself
        theta = solve_small(A1 @ AT.T + ridge, A1 @ y)
        if theta is None:
            return np.zeros(p), 0.0, 0.0
        r = y - theta @ AT
        np.abs(r, out=r)
        scale = 1.4826 * float(np.partition(r, n // 2)[n // 2]) + 1e-12
        np.maximum(r, 1e-12, out=w)
        np.divide(_HUBER * scale, w, out=w)
        np.minimum(w, 1.0, out=w)
    inl = float(np.mean(r <= 2.5 * scale))
    return theta, scale, inl


def feature_names(cfg: MotionConfig) -> tuple[str, ...]:
    """The names of a flow's features under ``cfg``, in their order (they depend on nothing else)."""
    return _feature_names(tuple(int(v) for v in cfg.grid), tuple(cfg.groups))


@functools.lru_cache(maxsize=32)
def _feature_names(grid: tuple[int, ...], groups: tuple[str, ...]) -> tuple[str, ...]:
    # cached: a stream asks for them every frame (the yaw fallback's column), 30 us to build
    gx, gy = grid
    names: list[str] = []
    if "grid" in groups:
        for stat in ("mean", "median"):
            for comp in ("a", "b"):
                names += [f"grid_{stat}_{comp}_{r}_{c}" for r in range(gy) for c in range(gx)]
    if "geometric" in groups:
        names += list(GEOMETRIC_NAMES)
    if "ground" in groups:
        names += list(GROUND_NAMES)
    if not names:
        raise DataError("motion.groups is empty: choose grid, geometric and/or ground.")
    return tuple(names)


def ground_features(g) -> np.ndarray:
    """The ``GROUND_NAMES`` values of a ``GroundMotion`` (module docstring): finite, zeros where not measured."""
    out = np.zeros(len(GROUND_NAMES))
    out[3:6] = g.normal
    if g.measured and g.t_over_h is not None:
        out[0:3] = g.t_over_h
        out[6:9] = g.rotation
        out[10] = g.residual if np.isfinite(g.residual) else 0.0
        out[11] = 1.0
    out[9] = g.inlier_share
    return out


def _median(v: np.ndarray) -> float:
    """Median of a 1-D array (the mean of the two middle values for an even length); 0 when empty."""
    n = len(v)
    if n == 0:
        return 0.0
    h = n // 2
    part = np.partition(v, [h - 1, h] if n % 2 == 0 else h)
    return float(part[h]) if n % 2 else 0.5 * float(part[h - 1] + part[h])


def _row_medians(a: np.ndarray) -> np.ndarray:
    """``np.median(a, axis=1)`` of a 2-D array, the same numbers (NaN for a row with a NaN) at half its cost: one
    partition of every row at the middle element(s) and the last (numpy's own NaN check), without the generic
    reduction's wrappers."""
    n = a.shape[1]
    h = n // 2
    p = np.partition(a, [h - 1, h, n - 1] if n % 2 == 0 else [h, n - 1], axis=1)
    m = p[:, h] if n % 2 else (p[:, h - 1] + p[:, h]) / 2.0
    nan = np.isnan(p[:, -1])
    if nan.any():
        m[nan] = np.nan
    return m


def _median_finite(v: np.ndarray, ok: np.ndarray) -> float:
    """Median of ``v`` over the entries where ``ok`` (0 when none)."""
    return _median(v[ok]) if ok.any() else 0.0


class FlowFeatures:
    """Feature vector of one flow field (see module docstring).

    ``K``: 3x3 intrinsics at the working size; ``size``: ``(width, height)`` of the flow.
    """

    def __init__(self, K: np.ndarray, size: tuple[int, int], cfg: MotionConfig | None = None) -> None:
        self.cfg = cfg or MotionConfig()
        K = np.asarray(K, float)
        if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
            raise DataError(f"The motion front-end needs a 3x3 camera matrix with positive focal lengths, got {K.tolist()}.")
        self.K = K
        self.width, self.height = int(size[0]), int(size[1])
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        self._fx, self._fy = fx, fy
        s = int(self.cfg.sample_step)
        vv, uu = np.mgrid[s // 2 : self.height : s, s // 2 : self.width : s]
        x = (uu.ravel() - cx) / fx
        y = (vv.ravel() - cy) / fy
        self._flat = (vv.ravel() * self.width + uu.ravel()).astype(np.intp)
        m = float(self.cfg.horizon_margin)
        up = y < -m
        gr = y > m
        self._up_idx = self._flat[up]
        self._gr_idx = self._flat[gr]
        xu, yu = x[up], y[up]
        xg, yg = x[gr], y[gr]
        self._inv_xu1 = 1.0 / (1.0 + xu ** 2)
        self._inv_xg1 = 1.0 / (1.0 + xg ** 2)
        # rotation-only model above the horizon: [a; b] = A_up @ (wx, wy, wz) (stored as A_up^T)
        self._A_up = np.ascontiguousarray(np.concatenate([
            np.stack([xu * yu, -(1.0 + xu ** 2), yu], axis=1),
            np.stack([1.0 + yu ** 2, -xu * yu, -xu], axis=1),
        ]).T)  # transposed: unknowns x rows
        # ground plane (1/Z = y/h): [a; b] = A_gr @ (wx, wy, wz, tx/h, ty/h, tz/h) (stored as A_gr^T)
        z = np.zeros_like(xg)
        self._A_gr = np.ascontiguousarray(np.concatenate([
            np.stack([xg * yg, -(1.0 + xg ** 2), yg, -yg, z, xg * yg], axis=1),
            np.stack([1.0 + yg ** 2, -xg * yg, -xg, z, -yg, yg ** 2], axis=1),
        ]).T)  # transposed: unknowns x rows
        self._xg, self._yg = xg, yg
        # ground bands: thirds of the ground's extent in y (from the calibration, not pixel rows);
        # vertical estimates use the central columns, expansion estimates the outer ones
        ymax = float(yg.max()) if len(yg) else m
        edges = np.linspace(m, ymax + 1e-9, N_BANDS + 1)
        band = np.clip(np.searchsorted(edges, yg, side="right") - 1, 0, N_BANDS - 1)
        central = np.abs(xg) < _CENTRAL
        self._band_c, self._band_o = [], []
        for k in range(N_BANDS):
            for dst, sel in ((self._band_c, (band == k) & central), (self._band_o, (band == k) & ~central)):
                ix = np.flatnonzero(sel)
                dst.append((ix, xg[ix], yg[ix]))
        self._n_up, self._n_gr = int(up.sum()), int(gr.sum())
        # grid cells: the same number of samples in every cell
        gx, gy = (int(v) for v in self.cfg.grid)
        if gx < 1 or gy < 1:
            raise DataError(f"The flow grid must have at least one cell each way, got {self.cfg.grid}.")
        ce = np.linspace(0, self.width, gx + 1)
        re = np.linspace(0, self.height, gy + 1)
        nc = max(1, int((ce[1] - ce[0]) // s))
        nr = max(1, int((re[1] - re[0]) // s))
        cells = []
        for r in range(gy):
            rows = np.linspace(re[r], re[r + 1] - 1, nr).round().astype(int)
            for c in range(gx):
                cols = np.linspace(ce[c], ce[c + 1] - 1, nc).round().astype(int)
                cells.append((rows[:, None] * self.width + cols[None, :]).ravel())
        self._cells = np.stack(cells).astype(np.intp)  # (gx*gy, nr*nc)
        self.names = feature_names(self.cfg)
        self._ground = None  # the ground-plane estimator, made when the ground group is called without an estimate

    @property
    def n_features(self) -> int:
        return len(self.names)

    def normalised(self, flow: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flattened (a, b) = (du / fx, dv / fy) of a ``(h, w, 2)`` pixel flow."""
        f = np.asarray(flow)
        if f.shape != (self.height, self.width, 2):
            raise DataError(f"A flow of shape {f.shape} does not match the {self.width}x{self.height} working size.")
        f = f.reshape(-1, 2)
        return f[:, 0] / self._fx, f[:, 1] / self._fy

    def __call__(self, flow: np.ndarray, ground=None) -> np.ndarray:
        """The feature vector of a flow; ``ground``: its ``GroundMotion`` for the ground group (fitted here when None)."""
        a, b = self.normalised(flow)
        parts = []
        if "grid" in self.cfg.groups:
            ca, cb = a[self._cells], b[self._cells]
            parts += [ca.mean(axis=1), cb.mean(axis=1), _row_medians(ca), _row_medians(cb)]
        if "geometric" in self.cfg.groups:
            parts.append(self._geometric(a, b))
        if "ground" in self.cfg.groups:
            if ground is None:
                if self._ground is None:
                    from sparsenav.motion.ground import GroundPlaneEstimator

                    self._ground = GroundPlaneEstimator(self.K, (self.width, self.height), self.cfg.ground)
                ground = self._ground.estimate(flow)
            parts.append(ground_features(ground))
        return np.concatenate(parts).astype(np.float32)

    def _derotated_previous(self, x: np.ndarray, y: np.ndarray, a: np.ndarray, b: np.ndarray, Rt: np.ndarray):
        """The previous position of samples at (x, y) with flow (a, b), rotated by ``Rt`` (R^T of the
        camera's rotation) into the current frame's orientation (normalised coordinates)."""
        px, py = (x - a, y - b) if self.cfg.backward else (x, y)
        den = Rt[2, 0] * px + Rt[2, 1] * py + Rt[2, 2]
        return (Rt[0, 0] * px + Rt[0, 1] * py + Rt[0, 2]) / den, (Rt[1, 0] * px + Rt[1, 1] * py + Rt[1, 2]) / den

    def _geometric(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        out = np.zeros(len(GEOMETRIC_NAMES))
        w_up = np.zeros(3)
        if self._n_up >= 3:
            au, bu = a[self._up_idx], b[self._up_idx]
            w_up, s_u, _ = _irls(self._A_up, np.concatenate([au, bu]))
            out[0:3] = w_up
            out[9] = -_median(au * self._inv_xu1)
            out[17] = s_u
        if self._n_gr >= 6:
            ag, bg = a[self._gr_idx], b[self._gr_idx]
            th_g, s_g, inl = _irls(self._A_gr, np.concatenate([ag, bg]))
            out[3:9] = th_g
            out[10] = -_median(ag * self._inv_xg1)
            # translational part of the ground flow: each sample's two positions with the rotation seen above
            # the horizon removed exactly (the previous position rotated into the current orientation, a
            # homography), then the exact ground-plane relation (not first order): a ground point moving
            # from y' to y (normalised rows below the horizon) gives Tz/h = 1/y' - 1/y, and from x' to x
            # Tz/h = (1 - x'/x) / y'
            wx, wy, wz = w_up if self._n_up >= 3 else th_g[:3]
            Rt = rodrigues(np.array([[wx, wy, wz]]))[0].T
            xg, yg = self._xg, self._yg
            px, py = self._derotated_previous(xg, yg, ag, bg, Rt)  # all ground samples at once
            cy_ = yg if self.cfg.backward else yg + bg
            cx_ = xg if self.cfg.backward else xg + ag
            with np.errstate(divide="ignore", invalid="ignore"):
                vert = 1.0 / py - 1.0 / cy_
                expn = (1.0 - px / cx_) / py
            ok_v = py > 1e-4
            ok_e = ok_v & (np.abs(cx_) > 1e-4)
            for k, (c, _, _) in enumerate(self._band_c):
                if len(c):
                    out[11 + k] = _median_finite(vert[c], ok_v[c])
            for k, (o, _, _) in enumerate(self._band_o):
                if len(o):
                    out[14 + k] = _median_finite(expn[o], ok_e[o])
            out[18] = s_g
            out[19] = inl
        return out
