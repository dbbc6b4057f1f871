"""OpenCV's ``INTER_AREA`` downscaling of a gray uint8 image, the same bytes, vectorised.

For a non-integer shrink factor OpenCV (``resizeArea``) builds, per axis, a table of
(destination index, source index, weight) entries (``computeResizeAreaTab``: the overlap
of each source pixel with the destination cell, in double, rounded to float); then per
entry of the row table it recomputes the weighted row sums of one source row, one float
multiply-add at a time, and accumulates ``sum += beta * row`` over the rows of each
destination row, rounding to uint8 at the end (``saturate_cast``: round half to even).
The float additions into one destination pixel form a serial dependency chain, which is
what makes it slow (the figures: BENCHMARKS.md, "Kernel design").

:class:`AreaResize` does the same float operations in the same order for every pixel, so
the result is identical, but vectorised: the image is transposed (``cv2.transpose``) so
that one pass over the column table computes the row sums of *all* source rows at once,
each source row once (OpenCV recomputes a row shared by two destination rows), then the
rows are accumulated as OpenCV does.

Decisions:

- It applies where OpenCV takes that path: shrinking on both axes (scale >= 1) and not an
  integer factor on both (OpenCV then uses ``resizeAreaFast``, other arithmetic). Other
  sizes use ``cv2.resize`` itself.
- Identity with ``cv2.resize`` is checked once per (source size, destination size) on a
  random image when the resizer is built (``verified``); on a mismatch (another OpenCV
  build or version that computes differently) it falls back to ``cv2.resize``, so the
  preprocessed frames, and the caches and models built from them, never depend on which
  implementation ran.
"""

from __future__ import annotations

import math
import threading

import cv2
import numpy as np
from numba import njit

__all__ = ["AreaResize", "area_table"]


def area_table(ssize: int, dsize: int, scale: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """OpenCV's ``computeResizeAreaTab`` for one axis: (destination index, source index, weight)."""
    di, si, al = [], [], []
    for d in range(dsize):
        f1 = d * scale
        f2 = f1 + scale
        cell = min(scale, ssize - f1)
        s1, s2 = math.ceil(f1), math.floor(f2)
        s2 = min(s2, ssize - 1)
        s1 = min(s1, s2)
        if s1 - f1 > 1e-3:
            di.append(d), si.append(s1 - 1), al.append(np.float32((s1 - f1) / cell))
        for s in range(s1, s2):
            di.append(d), si.append(s), al.append(np.float32(1.0 / cell))
        if f2 - s2 > 1e-3:
            di.append(d), si.append(s2), al.append(np.float32(min(min(f2 - s2, 1.0), cell) / cell))
    return np.array(di, np.int64), np.array(si, np.int64), np.array(al, np.float32)


@njit(cache=True, nogil=True, boundscheck=False)
def _area_kernel(srcT, xdi, xsi, xal, ydi, ysi, yal, hT, hb, dst):  # pragma: no cover
    """``srcT``: the (W, H) transposed uint8 source; ``hT`` (w, H), ``hb`` (H, w) float32
    scratch; ``dst`` (h, w) uint8. No fastmath: the float operations are OpenCV's."""
    H = srcT.shape[1]
    w = hT.shape[0]
    for d in range(w):
        row = hT[d]
        for y in range(H):
            row[y] = 0.0
    # row sums of every source row: table entry k adds source column xsi[k] times its weight
    # into destination column xdi[k], in table order (OpenCV's order for each pixel)
    for k in range(len(xdi)):
        a = xal[k]
        o = hT[xdi[k]]
        g = srcT[xsi[k]]
        for y in range(H):
            o[y] += np.float32(g[y]) * a
    for y0 in range(0, H, 32):  # back to (H, w), in blocks of rows
        y1 = min(H, y0 + 32)
        for d in range(w):
            row = hT[d]
            for y in range(y0, y1):
                hb[y, d] = row[y]
    s = np.zeros(w, np.float32)
    prev = ydi[0]
    for j in range(len(ydi)):
        beta = yal[j]
        dy = ydi[j]
        b = hb[ysi[j]]
        if dy != prev:
            D = dst[prev]
            for x in range(w):
                D[x] = min(255.0, max(0.0, np.rint(s[x])))
                s[x] = beta * b[x]
            prev = dy
        else:
            for x in range(w):
                s[x] += beta * b[x]
    D = dst[prev]
    for x in range(w):
        D[x] = min(255.0, max(0.0, np.rint(s[x])))


class AreaResize:
    """``cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)`` for gray uint8 frames of one size.

    ``AreaResize((W, H), (w, h))(img)`` returns a new (h, w) uint8 array, identical to OpenCV's.
    """

    def __init__(self, src_size: tuple[int, int], dst_size: tuple[int, int]) -> None:
        self.src_size = (int(src_size[0]), int(src_size[1]))
        self.dst_size = (int(dst_size[0]), int(dst_size[1]))
        (W, H), (w, h) = self.src_size, self.dst_size
        # OpenCV: inv_scale = dsize / ssize, scale = 1 / inv_scale
        sx, sy = 1.0 / (w / W), 1.0 / (h / H)
        fast_path = abs(sx - round(sx)) < np.finfo(float).eps and abs(sy - round(sy)) < np.finfo(float).eps
        self.applies = sx >= 1.0 and sy >= 1.0 and not fast_path
        self.verified = False
        if self.applies:
            self._x = area_table(W, w, sx)
            self._y = area_table(H, h, sy)
            self._scratch = threading.local()  # per thread: one resizer may serve several threads
            probe = np.random.default_rng(0).integers(0, 256, (H, W), dtype=np.uint8)
            self.verified = bool(np.array_equal(self._resize(probe), self._opencv(probe)))

    def __getstate__(self) -> dict:  # the per-thread scratch does not pickle (and need not)
        state = dict(self.__dict__)
        state.pop("_scratch", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.applies:
            self._scratch = threading.local()

    def _opencv(self, img: np.ndarray) -> np.ndarray:
        return cv2.resize(img, self.dst_size, interpolation=cv2.INTER_AREA)

    def _resize(self, img: np.ndarray) -> np.ndarray:
        (_, H), (w, h) = self.src_size, self.dst_size
        sc = self._scratch
        if not hasattr(sc, "hT"):
            sc.hT, sc.hb = np.empty((w, H), np.float32), np.empty((H, w), np.float32)
        out = np.empty((h, w), np.uint8)
        _area_kernel(cv2.transpose(img), *self._x, *self._y, sc.hT, sc.hb, out)
        return out

    def __call__(self, img: np.ndarray) -> np.ndarray:
        if not self.verified or img.dtype != np.uint8 or img.shape != (self.src_size[1], self.src_size[0]):
            return self._opencv(img)
        return self._resize(img)
