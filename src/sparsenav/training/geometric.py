"""The corrector's geometric input g (paper Fig. 1): a partner odometry's unit motion, scaled.

A monocular partner (ORB-100, or the flow odometry) measures the direction of the
translation, not its length. g of frame i is that unit motion with its translation scaled
by the mean training speed (the caller's unit: the model passes the mean speed over camera
height, ``mean_speed_h_``; a constant-speed prior, so no ground truth at run time). A frame whose unit motion is unusable — not finite, no translation, or
(``max_yaw``) a rotation beyond the plausible, an outlier — reuses the previous g; before
the first usable one g is straight ahead at the mean speed.
"""

from __future__ import annotations

import math

import numpy as np

from sparsenav.errors import DataError

__all__ = ["geometric_ok", "fill_geometric", "max_yaw_rad"]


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
