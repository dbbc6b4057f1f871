"""Cheap input checks shared by the feature extractor and the decision rules."""

from __future__ import annotations

import numpy as np

__all__ = ["all_finite"]


def all_finite(a: np.ndarray) -> bool:
    """np.isfinite(a).all() without a temporary of a's size: NaN and inf propagate through a
    sum, so a finite sum proves every element finite (a sum of finite values that overflows
    falls back to the elementwise test)."""
    with np.errstate(invalid="ignore", over="ignore"):
        total = np.add.reduce(np.ravel(a))
    return bool(np.isfinite(total)) or bool(np.isfinite(a).all())
