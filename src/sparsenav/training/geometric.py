"""The geometric input g of the read-out: a partner odometry's unit motion, scaled (the corrector of
paper Fig. 1), or the ground plane's own motion over height (the default model's prior).

A monocular partner (ORB-100, or the flow odometry) measures the direction of the
translation, not its length. g of frame i is that unit motion with its translation scaled
by the mean training speed (the caller's unit: the model passes the mean speed over camera
height, ``mean_speed_h_``; a constant-speed prior, so no ground truth at run time). A frame whose unit motion is unusable — not finite, no translation, or
(``max_yaw``) a rotation beyond the plausible, an outlier — reuses the previous g; before
the first usable one g is straight ahead at the mean speed.

**The ground prior** (``ground_motion_h``, ``training.prior: ground``): the ground-plane estimate
of the motion front-end (``motion.ground``: translation over the previous camera's height, the
rotation, the normal) reduced to the paper's planar motion of the **level frames**, in units of
camera height: ``(dx/h, dz/h, yaw)`` and the vertical step over height (positive down). The level
rotation of a frame comes from the attitude when the source gives one
(``geometry.level_from_camera``), else from the ground normal the estimate measured
(``geometry.level_from_normal``; the previous frame's normal is ``R n``). A frame the estimate
did not measure holds the previous motion (``hold``); a frame at standstill is zero motion.
"""

from __future__ import annotations

import math

import numpy as np

from sparsenav.errors import DataError

__all__ = ["geometric_ok", "fill_geometric", "max_yaw_rad", "ground_motion_h", "hold"]


def max_yaw_rad(deg: float | None) -> float | None:
    return None if deg is None else math.radians(deg)


def geometric_ok(g: np.ndarray, max_yaw: float | None) -> np.ndarray:
    """Rows of unit motions ``(N,3)`` that are usable: finite, with a translation, and (when
    ``max_yaw`` is set, radians) a plausible rotation."""
    ok = np.all(np.isfinite(g), axis=1) & (np.hypot(g[:, 0], g[:, 1]) >= 1e-12)
    if max_yaw is not None:
        ok &= np.abs(np.nan_to_num(g[:, 2])) <= max_yaw
    return ok


def fill_geometric(g: np.ndarray, speed: float, max_yaw: float | None = None, prev: np.ndarray | None = None) -> np.ndarray:
    """Scale unit motions ``(N,3)`` by ``speed``; unusable rows reuse the previous g (``prev``
    before the first row; default straight ahead at ``speed``)."""
    g = np.asarray(g, float)
    if g.ndim != 2 or g.shape[1] != 3:
        raise DataError(f"The geometric motions must be an (N, 3) array, got shape {g.shape}.")
    out = np.empty_like(g)
    last = np.array([0.0, speed, 0.0]) if prev is None else np.asarray(prev, float).reshape(3)
    bad = ~geometric_ok(g, max_yaw)
    for i in range(len(g)):  # sequential hold, N steps of 3 numbers
        if not bad[i]:
            last = np.array([g[i, 0] * speed, g[i, 1] * speed, g[i, 2]])
        out[i] = last
    return out


def ground_motion_h(t_over_h: np.ndarray, rotation: np.ndarray, normal: np.ndarray,
                    level: np.ndarray | None = None, level_prev: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Planar level-frame motions ``(N,3)`` = (dx/h, dz/h, yaw) and vertical steps over height ``(N,)`` of
    frame-aligned ground estimates (module docstring); rows whose ``t_over_h`` is not finite are NaN.

    ``level``: ``(N,3,3)`` camera-to-level rotations from the attitude, or None (from the normals);
    ``level_prev``: those of the previous frames (default: ``level`` shifted by one frame, the first
    repeated), for a stream that gives one frame at a time."""
    from sparsenav.geometry import level_from_normal, rodrigues

    t = np.asarray(t_over_h, float).reshape(-1, 3)
    w = np.asarray(rotation, float).reshape(-1, 3)
    R = rodrigues(w if np.isfinite(w).all() else np.nan_to_num(w))  # (nan_to_num costs 13 us even when it has nothing to do)
    n_cur = np.asarray(normal, float).reshape(-1, 3)
    n_cur = np.where(np.all(np.isfinite(n_cur), axis=1, keepdims=True), n_cur, [0.0, 1.0, 0.0])
    if level is not None:
        L = np.asarray(level, float).reshape(-1, 3, 3)
        L_prev = np.concatenate([L[:1], L[:-1]]) if level_prev is None else np.asarray(level_prev, float).reshape(-1, 3, 3)
        L_cur = L
    else:
        L_cur = level_from_normal(n_cur)
        L_prev = level_from_normal(np.einsum("nij,nj->ni", R, n_cur))
    t_l = np.einsum("nij,nj->ni", L_prev, t)
    R_l = L_prev @ R @ np.swapaxes(L_cur, -1, -2)
    out = np.stack([t_l[:, 0], t_l[:, 2], np.arctan2(R_l[:, 0, 2], R_l[:, 2, 2])], axis=1)
    bad = ~np.all(np.isfinite(t), axis=1)
    out[bad] = np.nan
    vertical = np.where(bad, np.nan, t_l[:, 1])
    return out, vertical


def hold(m: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Frame-aligned rows ``(N,3)`` with every non-finite row replaced by the previous finite one (``start``
    before the first; zeros when None)."""
    m = np.asarray(m, float)
    out = m.copy()
    last = np.zeros(m.shape[1]) if start is None else np.asarray(start, float).reshape(m.shape[1])
    ok = np.all(np.isfinite(m), axis=1)
    for i in range(len(m)):  # sequential hold, N steps of 3 numbers
        if ok[i]:
            last = m[i]
        else:
            out[i] = last
    return out

