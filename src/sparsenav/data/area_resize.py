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
the result is identical, but vectorised, in one of two ways:

- ``compiled=True`` (the default; ``sparsenav.data._area_kernel``, numba): the image is transposed
  (``cv2.transpose``) so that one pass over the column table computes the row sums of *all* source
  rows at once, each source row once (OpenCV recomputes a row shared by two destination rows), then
  the rows are accumulated as OpenCV does;
- ``compiled=False`` (no numba: the stream of a model that reads motion alone, whose process never
  loads numba and LLVM): the two tables as sparse matrices (scipy's CSR, float32, entries in table
  order), ``A_y (A_x S^T)^T``: scipy's product adds ``weight * source`` into a zeroed float32
  output one stored entry after the other, in the order of the row, which is OpenCV's per-pixel
  order, the first row entry included (``0 + p == p``). A quarter slower than the kernel,
  2.8 to 5.6 times faster than OpenCV on KITTI's and EuRoC's frames (BENCHMARKS.md, "Kernel design").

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
import scipy.sparse as sp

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


class AreaResize:
    """``cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)`` for gray uint8 frames of one size.

    ``AreaResize((W, H), (w, h))(img)`` returns a new (h, w) uint8 array, identical to OpenCV's;
    ``compiled``: the numba kernel (True) or the sparse products (False, no numba; module docstring).
    """

    def __init__(self, src_size: tuple[int, int], dst_size: tuple[int, int], compiled: bool = True) -> None:
        self.src_size = (int(src_size[0]), int(src_size[1]))
        self.dst_size = (int(dst_size[0]), int(dst_size[1]))
        self.compiled = bool(compiled)
        (W, H), (w, h) = self.src_size, self.dst_size
        # OpenCV: inv_scale = dsize / ssize, scale = 1 / inv_scale
        sx, sy = 1.0 / (w / W), 1.0 / (h / H)
        fast_path = abs(sx - round(sx)) < np.finfo(float).eps and abs(sy - round(sy)) < np.finfo(float).eps
        self.applies = sx >= 1.0 and sy >= 1.0 and not fast_path
        self.verified = False
        if self.applies:
            self._x = area_table(W, w, sx)
            self._y = area_table(H, h, sy)
            if not self.compiled:
                self._Ax = _table_matrix(self._x, (w, W))
                self._Ay = _table_matrix(self._y, (h, H))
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
        if not self.compiled:
            # row sums (w, H) of every source row, back to (H, w), then the rows accumulated
            rows = np.ascontiguousarray((self._Ax @ cv2.transpose(img).astype(np.float32)).T)
            s = self._Ay @ rows
            np.rint(s, out=s)  # saturate_cast: round half to even, then the clamp
            np.clip(s, 0.0, 255.0, out=s)
            return s.astype(np.uint8)
        from sparsenav.data._area_kernel import area_kernel

        (_, H), (w, h) = self.src_size, self.dst_size
        sc = self._scratch
        if not hasattr(sc, "hT"):
            sc.hT, sc.hb = np.empty((w, H), np.float32), np.empty((H, w), np.float32)
        out = np.empty((h, w), np.uint8)
        area_kernel(cv2.transpose(img), *self._x, *self._y, sc.hT, sc.hb, out)
        return out

    def __call__(self, img: np.ndarray) -> np.ndarray:
        if not self.verified or img.dtype != np.uint8 or img.shape != (self.src_size[1], self.src_size[0]):
            return self._opencv(img)
        return self._resize(img)


def _table_matrix(table: tuple[np.ndarray, np.ndarray, np.ndarray], shape: tuple[int, int]) -> sp.csr_matrix:
    """One axis's table as a float32 CSR matrix (destination x source), its entries in table order (the
    table is sorted by destination, and by source within one): the order scipy's product adds them in."""
    di, si, al = table
    indptr = np.searchsorted(di, np.arange(shape[0] + 1)).astype(np.int32)  # di is sorted: each row's run
    return sp.csr_matrix((al.astype(np.float32), si.astype(np.int32), indptr), shape=shape)
