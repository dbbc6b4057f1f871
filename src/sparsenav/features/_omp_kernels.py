"""Compiled Batch-OMP kernels (numba) behind :func:`sparsenav.features.omp.omp_encode`.

Private: the public entry points are :mod:`sparsenav.features.omp` (``omp_encode``,
``batch_omp_numpy``) and :class:`sparsenav.features.network.ConvSparseExtractor`, which
calls :func:`_omp_small_core` / :func:`_omp_small_blocked` directly on its checked buffers.
This module holds no state and validates nothing: callers pass C-contiguous arrays of one
float type and the sizes they promise.

Two kernels compute the same codes (paper section 2, Fig. 2: "OMP and rectifier function
y = max(0, x) ... or {max(0, x), max(0, -x)}"; DESIGN.md section 3):

- :func:`_omp_kernel`, the general Batch-OMP (Rubinstein, Zibulevsky & Elad 2008) for any
  ``n_nonzero`` and an optional residual tolerance, fused with the activation;
- :func:`_omp_small_core`, ``n_nonzero`` <= 2 without tolerance (the extractor's default):
  one arg-max, one residual update against a Gram row and a closed-form 2x2 Cholesky
  solve whose per-atom and per-pair constants are looked up (:func:`_omp_tables`).

Calling conventions shared by both and by the extractor:

- ``corr`` is (K, P): the correlations ``D @ X`` of P patches with K atoms;
- ``mode``: 0 raw codes, 1 ReLU, 2 sign split (2K channels: positive parts, then negative);
- an empty ``scale`` (:data:`_NO_SCALE`) means no per-pixel scaling, an empty ``lst_ch``
  (:data:`_NO_LIST_CH`) means "write dense maps, not code lists";
- ``eps`` is the float type's machine epsilon (:data:`_EPS32` for float32).

Why the kernels are shaped as they are (blocks of pixels, branch-free passes, unsigned
gathers) is recorded with its measurements in BENCHMARKS.md, "Kernel design".
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: pixels per block of :func:`_omp_small_core` (its work arrays have this length)
_SIMD_BLOCK = 512

#: the empty arrays that mean "none" in the kernels' arguments (no scaling, no code lists)
_NO_SCALE = np.zeros(0, np.float32)
_NO_LIST_CH = np.zeros(0, np.int32)
_NO_LIST_VAL = np.zeros(0, np.float32)
#: machine epsilon of float32, the extractor's dtype
_EPS32 = float(np.finfo(np.float32).eps)


@njit(cache=True, nogil=True)
def _omp_kernel(corr, gram, n_nonzero, sq_norms, tol, scale, out, out_off, mode, eps):  # pragma: no cover
    """General Batch-OMP with the activation fused, pixel-blocked (any ``n_nonzero``, optional tolerance).

    Parameters
    ----------
    corr : (K, P) float32 or float64
        Correlations of P patches with K atoms.
    gram : (K, K), same dtype
        Gram matrix ``G = D Dᵀ`` of the dictionary.
    n_nonzero : int
        At most this many atoms per pixel (at most K).
    sq_norms : (P,) or (1,)
        Squared patch norms ``‖x‖²``; read only when the tolerance is on.
    tol : (1,) or (P,)
        ``tol[0] < 0`` switches the tolerance off; otherwise a pixel stops once its squared
        residual ``‖x‖² - γᵀ c_I`` is at most ``tol`` (one value, or one per pixel).
    scale : (P,) or empty
        Per-pixel factor applied to the codes; empty for none.
    out : (C, P)
        Output map; pixel p's codes go to rows ``out_off .. out_off + K`` (2K with the sign
        split), which are zeroed first.
    out_off : int
        First output row.
    mode : int
        0 raw codes, 1 ReLU, 2 sign split.
    eps : float
        Machine epsilon of the dtype (the stopping thresholds).

    Returns
    -------
    None
        The codes are written into ``out``.

    Notes
    -----
    Per pixel and step s: pick the atom with the largest residual correlation
    ``|α_k|``, ``α = c - G[:, I] γ``; extend the Cholesky factor L of ``G[I, I]`` by one row
    (forward substitution, ``L[s, s] = sqrt(G_jj - wᵀw)``); solve ``L Lᵀ γ = c_I``. A pixel
    stops when ``|α_j|² < eps`` (zero patches give zero codes), when the atom is already
    chosen, when ``G_jj - wᵀw <= eps`` (linearly dependent atoms), or on the tolerance.
    Pixels run in blocks of 512 with the pixel loop innermost, so the compiler vectorises
    across pixels; α of a block is one small dense product ``corr - G Z`` with Z the block's
    dense codes (a per-pixel gather ``G[I, k]`` does not vectorise).
    """
    K, P = corr.shape
    n = min(n_nonzero, K)
    B = 512
    dt = corr.dtype
    use_tol = tol[0] >= 0
    use_scale = scale.size > 0
    idx = np.zeros((n, B), np.int64)
    L = np.zeros((n, n, B), dt)
    gam = np.zeros((n, B), dt)
    y = np.zeros(n, dt)
    g = np.zeros(n, dt)
    w = np.zeros(n, dt)
    nact = np.zeros(B, np.int64)
    alive = np.zeros(B, np.bool_)
    best = np.zeros(B, dt)
    bj = np.zeros(B, np.int64)
    Z = np.zeros((K, B), dt)
    A = np.zeros(B, dt)
    nch = 2 * K if mode == 2 else K
    for p0 in range(0, P, B):
        b = min(B, P - p0)
        for q in range(b):
            alive[q] = True
            nact[q] = 0
        for s in range(n):
            # residual correlations alpha = corr - G[:, I] gamma, and their arg-max |.|
            for q in range(b):
                best[q] = -1.0
                bj[q] = 0
            if s == 0:
                for k in range(K):
                    for q in range(b):
                        a = abs(corr[k, p0 + q])
                        if a > best[q]:
                            best[q] = a
                            bj[q] = k
            else:
                # alpha = corr - G Z with Z the block's dense codes: a small dense product that
                # vectorises across pixels (a per-pixel gather G[I, k] does not)
                for q in range(b):
                    for m in range(s):
                        Z[idx[m, q], q] = gam[m, q]
                for k in range(K):
                    for q in range(b):
                        A[q] = corr[k, p0 + q]
                    for a_ in range(K):
                        gka = gram[k, a_]
                        for q in range(b):
                            A[q] -= gka * Z[a_, q]
                    for q in range(b):
                        a = abs(A[q])
                        if a > best[q]:
                            best[q] = a
                            bj[q] = k
                for q in range(b):
                    for m in range(s):
                        Z[idx[m, q], q] = 0.0
            any_alive = False
            for q in range(b):
                if not alive[q]:
                    continue
                j = bj[q]
                if best[q] * best[q] < eps:
                    alive[q] = False
                    continue
                dup = False
                for m in range(s):
                    if idx[m, q] == j:
                        dup = True
                if dup:
                    alive[q] = False
                    continue
                if s > 0:
                    ww = 0.0
                    for i in range(s):
                        v = gram[idx[i, q], j]
                        for m in range(i):
                            v -= L[i, m, q] * w[m]
                        w[i] = v / L[i, i, q]
                        ww += w[i] * w[i]
                    d = gram[j, j] - ww
                    if d <= eps:
                        alive[q] = False
                        continue
                    for i in range(s):
                        L[s, i, q] = w[i]
                    L[s, s, q] = np.sqrt(d)
                else:
                    if gram[j, j] <= 0:
                        alive[q] = False
                        continue
                    L[0, 0, q] = np.sqrt(gram[j, j])
                idx[s, q] = j
                na = s + 1
                for i in range(na):  # L y = c_I
                    v = corr[idx[i, q], p0 + q]
                    for m in range(i):
                        v -= L[i, m, q] * y[m]
                    y[i] = v / L[i, i, q]
                for i in range(na - 1, -1, -1):  # Lᵀ γ = y
                    v = y[i]
                    for m in range(i + 1, na):
                        v -= L[m, i, q] * g[m]
                    g[i] = v / L[i, i, q]
                for i in range(na):
                    gam[i, q] = g[i]
                nact[q] = na
                if use_tol:
                    r = sq_norms[p0 + q]
                    for i in range(na):
                        r -= g[i] * corr[idx[i, q], p0 + q]
                    if abs(r) <= tol[p0 + q if tol.size > 1 else 0]:
                        alive[q] = False
                        continue
                any_alive = True
            if not any_alive:
                break
        for k in range(nch):
            for q in range(b):
                out[out_off + k, p0 + q] = 0.0
        for q in range(b):
            sc = scale[p0 + q] if use_scale else 1.0
            for m in range(nact[q]):
                v = gam[m, q] * sc
                if mode == 0:
                    out[out_off + idx[m, q], p0 + q] = v
                elif v > 0:
                    out[out_off + idx[m, q], p0 + q] = v
                elif mode == 2:
                    out[out_off + K + idx[m, q], p0 + q] = -v


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _argmax_abs_update(row, best, idx, val, k, nb):  # pragma: no cover
    """Running arg-max of |row| over the atoms, branch-free (SIMD across pixels).

    Parameters
    ----------
    row : (nb,)
        Correlations of atom ``k`` with the block's pixels.
    best, idx, val : (nb,)
        Running maximum of ``|row|``, its atom (uint32) and the signed value there; updated
        in place. The first maximum wins (strict ``>``).
    k : uint32
        The atom of ``row``.
    nb : int
        Pixels in the block.
    """
    for q in range(nb):
        r = row[q]
        a = abs(r)
        m = a > best[q]
        idx[q] = k if m else idx[q]
        val[q] = r if m else val[q]
        best[q] = max(a, best[q])


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _argmax_resid_update(row, grow, x0, best, idx, val, k, nb):  # pragma: no cover
    """Running arg-max of the second OMP step's residual correlations ``|c_k - G[k, j0] x0|``.

    Parameters
    ----------
    row : (nb,)
        Correlations ``c_k`` of atom ``k``.
    grow : (nb,)
        ``G[k, j0]`` per pixel (gathered from the Gram row of atom k at each pixel's first atom).
    x0 : (nb,)
        First-step code ``c_j0 / G_j0j0`` per pixel.
    best, idx, val : (nb,)
        As in :func:`_argmax_abs_update`, but ``val`` keeps the raw ``c_k`` of the arg-max
        (the right-hand side of the 2x2 solve).
    k : uint32
        The atom of ``row``.
    nb : int
        Pixels in the block.
    """
    for q in range(nb):
        r = row[q]
        a = abs(r - grow[q] * x0[q])
        m = a > best[q]
        idx[q] = k if m else idx[q]
        val[q] = r if m else val[q]
        best[q] = max(a, best[q])


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _gather(table, ix, out, nb):  # pragma: no cover
    """``out[q] = table[ix[q]]`` for the block's pixels.

    Parameters
    ----------
    table : 1-D
        Values to gather from.
    ix : (nb,) uint32 or int64
        Indices. Unsigned ones need no negative-index fix-up per load (signed int32 ones do).
    out : (nb,)
        Destination.
    nb : int
        Pixels in the block.
    """
    for q in range(nb):
        out[q] = table[ix[q]]


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _widen(src, dst, nb):  # pragma: no cover
    """``dst[q] = src[q]`` for the block's pixels (uint32 atoms to int64 channel arithmetic)."""
    for q in range(nb):
        dst[q] = src[q]


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _pair_tables(gram, eps):  # pragma: no cover
    """Per-atom and per-pair constants of the closed-form 2x2 Cholesky solve.

    Parameters
    ----------
    gram : (K, K)
        Gram matrix of the dictionary.
    eps : float
        Machine epsilon of its dtype.

    Returns
    -------
    l00 : (K,)
        ``sqrt(G_aa)``, or -1 where ``G_aa <= 0`` (atom a cannot be chosen).
    w : (K, K)
        ``G_ab / l00[a]``.
    l11 : (K, K)
        ``sqrt(G_bb - w[a, b]²)``, or -1 where the pair is not allowed (``b == a`` or
        ``G_bb - w² <= eps``: linearly dependent).

    Notes
    -----
    The constants are computed with exactly the operations and float types of the per-pixel
    formula, so looking them up gives bit-identical codes. A positive entry is the test of
    "allowed" (a square root of a positive number is positive), so no flag table is gathered.
    """
    K = gram.shape[0]
    dt = gram.dtype
    l00 = np.full(K, -1.0, dt)
    w = np.zeros((K, K), dt)
    l11 = np.full((K, K), -1.0, dt)
    for a in range(K):
        if gram[a, a] <= 0:
            continue
        la = np.sqrt(gram[a, a])
        l00[a] = la
        for b in range(K):
            wb = gram[a, b] / la
            dd = gram[b, b] - wb * wb
            w[a, b] = wb
            if b != a and dd > eps:
                l11[a, b] = np.sqrt(dd)
    return l00, w, l11


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _omp_tables(gram, eps):  # pragma: no cover
    """The per-dictionary constants of :func:`_omp_small_core` (parameters as :func:`_pair_tables`).

    Returns
    -------
    tables : tuple
        ``(gram, l00, w.ravel(), l11.ravel(), diag(gram))`` (:func:`_pair_tables`, the pair
        tables flattened for the gathers). They depend on the dictionary only: compute them
        once per dictionary.
    """
    l00, wt2, l112 = _pair_tables(gram, eps)
    K = gram.shape[0]
    gdiag = np.empty(K, gram.dtype)
    for k in range(K):
        gdiag[k] = gram[k, k]
    return gram, l00, wt2.ravel(), l112.ravel(), gdiag


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _omp_scratch(corr):  # pragma: no cover
    """The per-block work arrays of :func:`_omp_small_core` (independent of the dictionary).

    Parameters
    ----------
    corr : array
        Only its dtype is used.

    Returns
    -------
    scratch : tuple of 19 arrays of 512 entries
        Reused from call to call by one thread; never share them between threads.
    """
    B = _SIMD_BLOCK
    dt = corr.dtype
    return (np.empty(B, np.bool_), np.empty(B, np.bool_), np.empty(B, dt), np.empty(B, dt), np.empty(B, dt),
            np.empty(B, dt), np.empty(B, dt), np.empty(B, dt), np.empty(B, dt), np.empty(B, dt), np.empty(B, dt),
            np.empty(B, dt), np.empty(B, dt), np.empty(B, dt), np.empty(B, np.uint32), np.empty(B, np.uint32),
            np.empty(B, np.int64), np.empty(B, np.int64), np.empty(B, np.uint32))


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _omp_small_core(corr, tables, scratch, n_nonzero, scale, out, out_off, col_off, mode, eps, lst_ch, lst_val,
                    stride, slot):  # pragma: no cover
    """Batch-OMP for ``n_nonzero`` in {1, 2} without tolerance, pixel-blocked and branch-free.

    Parameters
    ----------
    corr : (K, P)
        Correlations of P patches with K atoms.
    tables : tuple
        :func:`_omp_tables` of the dictionary.
    scratch : tuple
        :func:`_omp_scratch` (one per thread).
    n_nonzero : int
        1 or 2 (2 needs K >= 2; otherwise one atom).
    scale : (P,) or empty
        Per-pixel factor, applied in float64 after the solve and rounded once; empty for none.
    out : (C, P') array
        Dense output (unused when code lists are written).
    out_off : int
        First output channel (dense maps), or the channel offset of the listed channels.
    col_off : int
        Pixel p of ``corr`` is pixel ``col_off + p`` of the output.
    mode : int
        0 raw codes, 1 ReLU, 2 sign split.
    eps : float
        Machine epsilon of the dtype.
    lst_ch, lst_val : (P'·stride,) int32 / float, or empty
        Empty: write dense maps. Otherwise pixel p's two (channel, value) pairs (channel after
        the activation, counted from ``out_off``; value 0 when unused; lower channel first) go
        to entries ``(col_off + p)*stride + slot`` and ``+ 1``, the layout the next layer's
        sparse correlation reads (:func:`sparsenav.features._network_kernels._sparse_correlate`).
    stride, slot : int
        Entries per pixel in the lists, and the first entry of this dictionary.

    Returns
    -------
    None
        Codes go to ``out`` (the block's rows are zeroed first) or to the lists.

    Notes
    -----
    The same selections (first maximum wins) and arithmetic as the general kernel with
    ``n_nonzero=2``, in passes that run atom-outer / pixel-inner over blocks of 512 pixels:

    1. arg-max ``|c_k|`` -> atom j0, keeping ``c_j0``; ``x0 = c_j0 / G_j0j0``;
    2. arg-max of the residual correlations ``|c_k - G[k, j0] x0|`` -> atom j1, keeping ``c_j1``;
    3. the 2x2 Cholesky solve ``y0 = c_j0 / l00``, ``y1 = (c_j1 - w y0) / l11``,
       ``γ1 = y1 / l11``, ``γ0 = (y0 - w γ1) / l00`` with the constants of the pair (j0, j1)
       gathered from the tables; a pixel keeps one atom where the pair is not allowed or
       ``|α_j1|² < eps``, none where ``|c_j0|² < eps``;
    4. the block's output is zeroed and each pixel's two codes are stored (the second atom
       first, since j1 == j0 when unused), after the ReLU / sign split.

    j0 and j1 are uint32 (full SIMD width in the arg-max passes, gathers without
    negative-index checks); the channel arithmetic uses int64 copies.
    """
    K, P = corr.shape
    B = _SIMD_BLOCK
    use_scale = scale.size > 0
    gram, l00, wt, l11, gdiag = tables
    # j0, j1 are uint32: that keeps the arg-max passes at full SIMD width and the gathers
    # free of negative-index checks; a64, b64 are the int64 atoms for the channel arithmetic
    va, pr, la, wb, lb, gd, c0, c1, best, x0, best2, grow, v0, v1, j0, j1, a64, b64, ab = scratch
    two = n_nonzero >= 2 and K >= 2
    nch = 2 * K if mode == 2 else K
    listed = lst_ch.size > 0
    for p0 in range(0, P, B):
        nb = min(B, P - p0)
        for q in range(nb):
            best[q] = -1.0
            j0[q] = 0
            c0[q] = 0.0
            best2[q] = -1.0
            j1[q] = 0
            c1[q] = 0.0
        for k in range(K):
            _argmax_abs_update(corr[k, p0:p0 + nb], best, j0, c0, np.uint32(k), nb)
        _gather(gdiag, j0, gd, nb)
        for q in range(nb):
            g = gd[q]
            x0[q] = c0[q] / g if g > 0 else 0.0
        if two:
            for k in range(K):
                _gather(gram[k], j0, grow, nb)
                _argmax_resid_update(corr[k, p0:p0 + nb], grow, x0, best2, j1, c1, np.uint32(k), nb)
        for q in range(nb):
            ab[q] = j0[q] * np.uint32(K) + j1[q]
        _gather(l00, j0, la, nb)
        _gather(wt, ab, wb, nb)
        _gather(l11, ab, lb, nb)
        _widen(j0, a64, nb)
        _widen(j1, b64, nb)
        for q in range(nb):
            bb = best[q]
            b2 = best2[q]
            valid = (bb * bb >= eps) & (la[q] > 0)
            va[q] = valid
            pr[q] = two & valid & (b2 * b2 >= eps) & (lb[q] > 0)
        for q in range(nb):
            y0 = c0[q] / la[q]
            y1 = (c1[q] - wb[q] * y0) / lb[q]
            u1 = y1 / lb[q]
            u0 = (y0 - wb[q] * u1) / la[q]
            pair = pr[q]
            v0[q] = (u0 if pair else x0[q]) if va[q] else 0.0
            v1[q] = u1 if pair else 0.0
        if use_scale:  # in float64, rounded once to float32
            for q in range(nb):
                s = np.float64(scale[p0 + q])
                v0[q] = np.float64(v0[q]) * s
                v1[q] = np.float64(v1[q]) * s
        for q in range(nb):
            b64[q] = b64[q] if pr[q] else a64[q]
        if listed:  # two (channel, value) entries per pixel, in ascending channel order
            for q in range(nb):
                e = (col_off + p0 + q) * stride + slot
                t0 = v0[q]
                t1 = v1[q]
                if mode == 2:  # sign split: the negative part is channel K + atom
                    ca = out_off + a64[q] + (K if t0 < 0 else 0)
                    cb = out_off + b64[q] + (K if t1 < 0 else 0)
                    t0 = abs(t0)
                    t1 = abs(t1)
                else:
                    ca = out_off + a64[q]
                    cb = out_off + b64[q]
                    if mode == 1:
                        t0 = t0 if t0 > 0 else 0.0
                        t1 = t1 if t1 > 0 else 0.0
                sw = cb < ca  # selects, not a branch: the order is data-dependent
                lst_ch[e] = cb if sw else ca
                lst_val[e] = t1 if sw else t0
                lst_ch[e + 1] = ca if sw else cb
                lst_val[e + 1] = t0 if sw else t1
            continue
        # zero the block, then two stores per pixel (the second atom first: j1 == j0 when unused)
        for k in range(nch):
            row = out[out_off + k]
            for q in range(nb):
                row[col_off + p0 + q] = 0.0
        for q in range(nb):
            p = col_off + p0 + q
            a = a64[q]
            b = b64[q]
            t0 = v0[q]
            t1 = v1[q]
            if mode == 0:
                out[out_off + b, p] = t1
                out[out_off + a, p] = t0
            else:
                out[out_off + b, p] = t1 if t1 > 0 else 0.0
                out[out_off + a, p] = t0 if t0 > 0 else 0.0
                if mode == 2:
                    out[out_off + K + b, p] = -t1 if t1 < 0 else 0.0
                    out[out_off + K + a, p] = -t0 if t0 < 0 else 0.0


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _omp_small_blocked(corr, gram, n_nonzero, scale, out, out_off, col_off, mode, eps, lst_ch, lst_val, stride,
                       slot):  # pragma: no cover
    """:func:`_omp_small_core` with its tables and work arrays made for this call.

    Callers that encode many bands with one dictionary make :func:`_omp_tables` and
    :func:`_omp_scratch` once and call the core. Parameters as :func:`_omp_small_core`, with
    the Gram matrix ``gram`` in place of ``tables`` and ``scratch``.
    """
    _omp_small_core(corr, _omp_tables(gram, eps), _omp_scratch(corr), n_nonzero, scale, out, out_off, col_off, mode,
                    eps, lst_ch, lst_val, stride, slot)
