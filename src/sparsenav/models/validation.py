"""Validation splits for time series of frames: by group (sequence), or contiguous blocks.

Neighbouring frames of a video are near copies, so a random split validates on frames
whose neighbours were trained on and rewards memorising. Every choice a model makes
(penalties, node counts, block weights, ε of eq. 6) is validated on whole groups:

- ``validation_folds(n, groups)`` with two or more distinct groups: leave one group out
  at a time (with sequences as groups: leave one sequence out);
- with no groups, or a single one: ``cv`` contiguous blocks of rows, each held out once.

Callers that stack augmented copies of a sequence (mirrored, frame-skipped) give every
copy the group of its original sequence, so no frame is on both sides of a split.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sparsenav.errors import UsageError

__all__ = ["validation_folds", "contiguous_blocks"]


def contiguous_blocks(n: int, k: int) -> np.ndarray:
    """Block label ``0..k-1`` of each of ``n`` rows, in order (blocks of equal size, +-1)."""
    if n < 1:
        return np.zeros(0, int)
    k = max(1, min(int(k), n))
    return np.minimum((np.arange(n) * k) // n, k - 1)


def validation_folds(n: int, groups: Any = None, cv: int = 5, min_rows: int = 2) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(train_rows, validation_rows), ...]`` for ``n`` rows (see module docstring).

    Folds whose training or validation part has fewer than ``min_rows`` rows are dropped;
    an empty list means there is too little data to validate.
    """
    if groups is not None:
        g = np.asarray(groups).ravel()
        if len(g) != n:
            raise UsageError(f"groups has {len(g)} labels for {n} rows.")
        labels = np.unique(g)
    else:
        labels = np.zeros(1)
    if groups is None or len(labels) < 2:
        g = contiguous_blocks(n, cv)
        labels = np.unique(g)
    folds = []
    for lab in labels:
        va = np.flatnonzero(g == lab)
        tr = np.flatnonzero(g != lab)
        if len(va) >= min_rows and len(tr) >= min_rows:
            folds.append((tr, va))
    return folds
