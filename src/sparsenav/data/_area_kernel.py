"""The compiled kernel of :class:`sparsenav.data.area_resize.AreaResize` (``compiled=True``).

Apart from its module so that a process that resizes without numba (the stream of a model that reads
motion alone: ``AreaResize(compiled=False)``) never imports numba and LLVM (about 70 MB resident).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["area_kernel"]


@njit(cache=True, nogil=True, boundscheck=False)
def area_kernel(srcT, xdi, xsi, xal, ydi, ysi, yal, hT, hb, dst):  # pragma: no cover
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
