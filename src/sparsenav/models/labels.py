"""The 5 turn classes (paper section 4: forward, left 45, left 90, right 45, right 90).

Labels come from the ground-truth heading change over a look-ahead window
(DESIGN.md section 2) or from a manual label file that overrides them.

Choices (documented for docs/decisions.md):

- ``heading_change[i]`` is the yaw of frame ``j = min(i + lookahead, N-1)`` relative to
  frame i, about the camera y axis of frame i (``atan2(R[0,2], R[2,2])`` of
  ``T_i^{-1} T_j``, see ``sparsenav.geometry``): positive = right turn. The last
  ``lookahead`` frames see a shortened window (the last frame has change 0, "forward").
- Classes: ``|change| < t1`` forward; ``t1 <= |change| < t2`` the 45 class; ``>= t2`` the
  90 class; the side by the sign (defaults t1 = 22.5 deg, t2 = 67.5 deg).
- Label file: CSV lines ``frame,class`` (comma, semicolon, tab or spaces), an optional
  header line, blank lines and ``#`` comments skipped; ``class`` is an index 0..4 or a
  name (``forward``, ``left45``, ``left 45``, ``left_45`` ... case-insensitive). A frame
  listed twice is an error. Frame numbers are those of the source sequence; frames of the
  file that are not in the labelled range are ignored.
- ``balanced_selection`` takes up to ``n_per_class`` frames per class, drawn without
  replacement with the seed; a class with fewer frames contributes all of them (no
  over-sampling); absent classes contribute none. Indices are returned sorted.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import inv_se3
from sparsenav.io.lines import read_lines

__all__ = [
    "TURN_CLASSES", "MIRROR_CLASS", "N_CLASSES", "heading_change", "turn_labels", "read_label_file",
    "apply_label_file", "balanced_selection", "class_counts",
]

TURN_CLASSES = ("forward", "left45", "left90", "right45", "right90")
N_CLASSES = len(TURN_CLASSES)
MIRROR_CLASS = np.array([0, 3, 4, 1, 2])  # class of the horizontally mirrored sample

_NAMES = {name: i for i, name in enumerate(TURN_CLASSES)}
_NAMES.update({"fwd": 0, "straight": 0})


def _check_poses(poses: np.ndarray) -> np.ndarray:
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4) or P.shape[0] == 0:
        raise DataError(f"Poses must be an array of shape (N, 4, 4) with N >= 1, got shape {P.shape}.")
    if not np.all(np.isfinite(P)):
        raise DataError("Poses contain non-finite values.")
    return P


def heading_change(poses: np.ndarray, lookahead: int) -> np.ndarray:
    """(N,) heading change (rad) from frame i to frame min(i+lookahead, N-1); positive = right."""
    P = _check_poses(poses)
    if int(lookahead) < 1:
        raise UsageError(f"The label look-ahead must be at least 1 frame, got {lookahead}.")
    n = P.shape[0]
    j = np.minimum(np.arange(n) + int(lookahead), n - 1)
    rel = inv_se3(P) @ P[j]
    ch = np.arctan2(rel[:, 0, 2], rel[:, 2, 2])
    ch[j == np.arange(n)] = 0.0  # the last frame has no window
    return ch


def turn_labels(poses: np.ndarray, lookahead: int = 10, thresholds_deg: tuple[float, float] = (22.5, 67.5)) -> np.ndarray:
    """(N,) class index 0..4 from the heading change over ``lookahead`` frames."""
    t1, t2 = (float(t) for t in thresholds_deg)
    if not (0.0 < t1 < t2):
        raise UsageError(f"Turn thresholds must satisfy 0 < t1 < t2 degrees, got {tuple(thresholds_deg)}.")
    ch = np.degrees(heading_change(poses, lookahead))
    a = np.abs(ch)
    size = np.where(a < t1, 0, np.where(a < t2, 1, 2))  # 0 forward, 1 -> 45, 2 -> 90
    right = ch > 0
    out = np.where(size == 0, 0, np.where(right, size + 2, size))
    return out.astype(np.int64)


def _parse_class(token: str) -> int | None:
    t = token.strip().lower()
    if re.fullmatch(r"[+-]?\d+", t):
        v = int(t)
        return v if 0 <= v < N_CLASSES else None
    return _NAMES.get(re.sub(r"[\s_\-]+", "", t))


def read_label_file(path: str | Path) -> dict[int, int]:
    """Read a manual label file (CSV ``frame,class``) into {frame: class index}."""
    p = Path(path)
    try:
        lines = read_lines(p, "The label file", encoding="utf-8-sig", errors="strict")
    except (OSError, UnicodeDecodeError) as e:
        raise DataError(f"The label file {p} cannot be read ({e.__class__.__name__}).") from None
    out: dict[int, int] = {}
    first = True
    for lineno, s in lines:
        if re.search(r"[,;\t]", s):
            fields = [f.strip() for f in re.split(r"[,;\t]", s)]
            while len(fields) > 2 and fields[-1] == "":
                fields.pop()  # a trailing delimiter
        else:
            fields = s.split(None, 1)
        is_first, first = first, False
        if len(fields) != 2:
            if is_first and not re.match(r"^\d", s):
                continue  # header
            raise DataError(f"{p}:{lineno}: expected 'frame,class', got {s!r}.")
        frame_tok, cls_tok = fields
        if not re.fullmatch(r"\d+", frame_tok):
            if is_first:
                continue  # header such as "frame,class"
            raise DataError(f"{p}:{lineno}: the frame number {frame_tok!r} is not a non-negative integer.")
        cls = _parse_class(cls_tok)
        if cls is None:
            raise DataError(
                f"{p}:{lineno}: unknown class {cls_tok!r}; use 0..{N_CLASSES - 1} or one of {', '.join(TURN_CLASSES)}."
            )
        frame = int(frame_tok)
        if frame in out:
            raise DataError(f"{p}:{lineno}: frame {frame} is labelled twice.")
        out[frame] = cls
    return out


def apply_label_file(labels: np.ndarray, path: str | Path, source_index: np.ndarray | None = None) -> np.ndarray:
    """Copy of ``labels`` with the frames of the label file overridden.

    ``source_index[k]`` is the source frame number of ``labels[k]`` (identity by default);
    file frames outside it are ignored.
    """
    out = np.array(labels, dtype=np.int64, copy=True)
    src = np.arange(out.shape[0]) if source_index is None else np.asarray(source_index, dtype=np.int64)
    if src.shape != out.shape:
        raise DataError(f"source_index has shape {src.shape} but the labels have shape {out.shape}.")
    manual = read_label_file(path)
    if manual:
        frames = np.fromiter(manual.keys(), dtype=np.int64, count=len(manual))
        classes = np.fromiter(manual.values(), dtype=np.int64, count=len(manual))
        order = np.argsort(frames)
        frames, classes = frames[order], classes[order]
        pos = np.searchsorted(frames, src)
        pos_c = np.minimum(pos, len(frames) - 1)
        hit = frames[pos_c] == src
        out[hit] = classes[pos_c[hit]]
    return out


def balanced_selection(labels: np.ndarray, n_per_class: int = 30, seed: int = 0) -> np.ndarray:
    """Sorted indices of up to ``n_per_class`` samples of every class present (seeded)."""
    y = np.asarray(labels).ravel()
    if int(n_per_class) < 1:
        raise UsageError(f"n_per_class must be at least 1, got {n_per_class}.")
    rng = np.random.default_rng(seed)
    picks = []
    for c in np.unique(y):
        idx = np.flatnonzero(y == c)
        if idx.shape[0] > n_per_class:
            idx = rng.choice(idx, size=int(n_per_class), replace=False)
        picks.append(idx)
    return np.sort(np.concatenate(picks)) if picks else np.zeros(0, dtype=np.int64)


def class_counts(labels: np.ndarray) -> dict[str, int]:
    """How many frames each of the 5 classes has, by name (all 5 keys, zeros included)."""
    y = np.asarray(labels, dtype=np.int64).ravel()
    if y.size and (y.min() < 0 or y.max() >= N_CLASSES):
        raise DataError(f"Turn labels must be class indices 0..{N_CLASSES - 1}.")
    counts = np.bincount(y, minlength=N_CLASSES)
    return {name: int(counts[i]) for i, name in enumerate(TURN_CLASSES)}
