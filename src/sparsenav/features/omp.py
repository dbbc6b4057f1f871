"""Batched Orthogonal Matching Pursuit on the Gram matrix (paper section 2, Fig. 2).

Every output pixel of a layer is the sparse code of its input patch over the layer's
dictionary D (K atoms of dimension d). The correlations of all patches with all atoms
come from one matrix product ``corr = D @ X`` (X: patches as columns, built by the
network's im2col); Batch-OMP (Rubinstein, Zibulevsky & Elad 2008) then needs only
``corr`` and the Gram matrix ``G = D Dᵀ``: per pixel, pick the atom with the largest
|residual correlation|, extend the Cholesky factor of G restricted to the chosen atoms
by one row, solve ``L Lᵀ γ = corr_I`` and update the residual correlations
``α = corr - G[:, I] γ``. The residual itself is never formed.

Two implementations, with identical results (tested against each other and against
scikit-learn's ``orthogonal_mp_gram``):

- :func:`batch_omp_numpy`: the algorithm vectorised across all pixels at once with numpy
  (the Cholesky rows of all pixels are updated together); a reference and fallback.
- :func:`omp_encode`: one compiled numba pass over the pixels that fuses the selection,
  the Cholesky update, the ReLU / sign split and the write into the output map. For
  ``n_nonzero`` <= 2 without tolerance (the extractor's default) a specialised kernel
  runs instead: per pixel one argmax, a K-term residual update against one Gram row and
  a closed-form 2x2 Cholesky solve (about 1.4x faster than the general kernel).
  The numpy version walks the (P, K) correlation array about ten times per atom; the fused
  kernel reads it once, which is what makes the extractor run at frame rate.

Stopping rules follow scikit-learn: at most ``n_nonzero`` atoms; a pixel stops early when
the best residual correlation is below machine epsilon (zero patches give zero codes),
when the chosen atom is already active, or when the chosen atoms are linearly dependent;
with ``tol`` it also stops once the squared residual norm ``‖x‖² - γᵀ corr_I`` is at most
``tol`` (absolute, per pixel), like scikit-learn's ``tol`` with ``norms_squared``.

Multiply-add count per pixel (used by ``ConvSparseExtractor.complexity``), for K atoms
and n non-zeros, step k = 1..n: Cholesky row ``(k-1)(k-2)/2 + (k-1)``, two triangular
solves ``k(k-1)``, residual-correlation update ``k·K`` — see :func:`omp_macs_per_pixel`.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sparsenav.errors import UsageError

__all__ = ["batch_omp_numpy", "omp_encode", "omp_macs_per_pixel", "gram_matrix"]


def gram_matrix(dictionary: np.ndarray) -> np.ndarray:
    """G = D Dᵀ for a (K, d) dictionary (atoms as rows)."""
    d = np.asarray(dictionary)
    return d @ d.T


def omp_macs_per_pixel(n_atoms: int, n_nonzero: int, with_tol: bool = False) -> int:
    """Exact multiply-adds of Batch-OMP for one pixel (n_nonzero steps, correlations excluded)."""
    n = min(int(n_nonzero), int(n_atoms))
    total = 0
    for k in range(1, n + 1):
        total += (k - 1) * (k - 2) // 2 + (k - 1)  # Cholesky row: forward substitution + wᵀw
        total += k * (k - 1)  # L y = c_I, Lᵀ γ = y
        if k < n or with_tol:
            total += k * n_atoms  # α = c - G[:, I] γ (not needed after the last step)
        if with_tol:
            total += k  # residual energy ‖x‖² - γᵀ c_I
    return total


def _check(corr: np.ndarray, gram: np.ndarray, n_nonzero: int) -> None:
    if corr.ndim != 2 or gram.ndim != 2 or gram.shape[0] != gram.shape[1]:
        raise UsageError("OMP needs a 2-D correlation array and a square Gram matrix.")
    if gram.shape[0] != corr.shape[1]:
        raise UsageError(f"OMP: correlations have {corr.shape[1]} atoms but the Gram matrix has {gram.shape[0]}.")
    if n_nonzero < 1:
        raise UsageError("OMP needs n_nonzero >= 1.")


def batch_omp_numpy(
    corr: np.ndarray,
    gram: np.ndarray,
    n_nonzero: int,
    tol: float | np.ndarray | None = None,
    sq_norms: np.ndarray | None = None,
) -> np.ndarray:
    """Batch-OMP vectorised across pixels with numpy.

    corr: (P, K) correlations ``Dᵀx`` of P patches; gram: (K, K). Returns dense codes (P, K).
    """
    corr = np.asarray(corr)
    gram = np.asarray(gram, dtype=corr.dtype)
    _check(corr, gram, n_nonzero)
    if tol is not None and sq_norms is None:
        raise UsageError("OMP with a tolerance needs the squared norms of the patches.")
    P, K = corr.shape
    n = min(int(n_nonzero), K)
    eps = np.finfo(corr.dtype).eps
    rows = np.arange(P)
    diag = np.diag(gram)
    idx = np.zeros((P, n), np.intp)
    L = np.zeros((P, n, n), corr.dtype)
    gamma = np.zeros((P, n), corr.dtype)
    nact = np.zeros(P, np.intp)
    alive = np.ones(P, bool)
    alpha = corr
    tolv = None if tol is None else np.broadcast_to(np.asarray(tol, corr.dtype), (P,))
    with np.errstate(all="ignore"):
        for k in range(n):
            j = np.argmax(np.abs(alpha), axis=1)
            aj = alpha[rows, j]
            ok = alive & (aj * aj >= eps)
            if k > 0:
                ok &= ~(idx[:, :k] == j[:, None]).any(axis=1)
                g = gram[idx[:, :k], j[:, None]]  # (P, k)
                w = _forward(L[:, :k, :k], g)
                d = diag[j] - np.einsum("pk,pk->p", w, w)
                ok &= d > eps
                L[:, k, :k] = w
                L[:, k, k] = np.sqrt(np.where(ok, d, 1.0))
            else:
                L[:, 0, 0] = np.sqrt(np.where(diag[j] > 0, diag[j], 1.0))
            alive = ok
            if not alive.any():
                break
            idx[alive, k] = j[alive]
            c_i = corr[rows[:, None], idx[:, : k + 1]]
            g_new = _backward(L[:, : k + 1, : k + 1], _forward(L[:, : k + 1, : k + 1], c_i))
            gamma[alive, : k + 1] = g_new[alive]
            nact[alive] = k + 1
            alpha = corr - np.einsum("pk,pkK->pK", g_new, gram[idx[:, : k + 1]])
            if tolv is not None:
                res = sq_norms - np.einsum("pk,pk->p", g_new, c_i)
                alive &= np.abs(res) > tolv
    out = np.zeros((P, K), corr.dtype)
    for k in range(n):
        out[rows, idx[:, k]] += np.where(nact > k, gamma[:, k], 0)
    return out


def _forward(L: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve L y = b for a batch of lower-triangular L (P, k, k), b (P, k)."""
    y = np.empty_like(b)
    for i in range(b.shape[1]):
        y[:, i] = (b[:, i] - np.einsum("pk,pk->p", L[:, i, :i], y[:, :i])) / L[:, i, i]
    return y


def _backward(L: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Solve Lᵀ x = y for a batch of lower-triangular L."""
    x = np.empty_like(y)
    k = y.shape[1]
    for i in range(k - 1, -1, -1):
        x[:, i] = (y[:, i] - np.einsum("pk,pk->p", L[:, i + 1 :, i], x[:, i + 1 :])) / L[:, i, i]
    return x


@njit(cache=True, nogil=True)
def _omp_kernel(corr, gram, n_nonzero, sq_norms, tol, scale, out, out_off, mode, eps):  # pragma: no cover
    """corr (K, P); writes the codes of pixel p into out[out_off:out_off+K(·2), p].

    Pixels are processed in blocks of B; inside a block every loop runs over the pixels
    innermost (SIMD across pixels, like the numpy version but without its memory passes).
    mode 0: raw codes; 1: ReLU; 2: sign split {max(0,x), max(0,-x)} (2K channels).
    tol[0] < 0 disables the tolerance; scale.size == 0 means no per-pixel scaling.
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
    """best[q], idx[q], val[q] <- running max of |row[q]| over atoms k, its atom and the signed
    row value there (branch-free, SIMD across pixels)."""
    for q in range(nb):
        r = row[q]
        a = abs(r)
        m = a > best[q]
        idx[q] = k if m else idx[q]
        val[q] = r if m else val[q]
        best[q] = max(a, best[q])


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _argmax_resid_update(row, grow, x0, best, idx, val, k, nb):  # pragma: no cover
    """Same for the residual correlations |c_k - G[k, j0] x0| of the second OMP step
    (``val`` keeps the raw c_k of the arg-max, the right-hand side of the 2x2 solve)."""
    for q in range(nb):
        r = row[q]
        a = abs(r - grow[q] * x0[q])
        m = a > best[q]
        idx[q] = k if m else idx[q]
        val[q] = r if m else val[q]
        best[q] = max(a, best[q])


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _gather(table, ix, out, nb):  # pragma: no cover
    """out[q] = table[ix[q]] with unsigned (uint32) or int64 indices: signed int32 ones cost a
    negative-index fix-up per load; uint32 ones need none and gather 15 % faster than int64."""
    for q in range(nb):
        out[q] = table[ix[q]]


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _widen(src, dst, nb):  # pragma: no cover
    for q in range(nb):
        dst[q] = src[q]


_SIMD_BLOCK = 512


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _pair_tables(gram, eps):  # pragma: no cover
    """Per-atom and per-pair constants of the closed-form 2x2 Cholesky solve, computed with
    exactly the operations (and float types) of the per-pixel formula, so that looking them
    up gives bit-identical codes: l00[a] = sqrt(G_aa), w[a, b] = G_ab / l00[a],
    l11[a, b] = sqrt(G_bb - w²). Where the step is not allowed (atom a: G_aa <= 0; pair a, b:
    b == a or G_bb - w² <= eps) the table holds -1 instead, so a positive entry is the test
    (a square root of a positive number is positive; a gathered flag table would cost a
    byte gather per pixel)."""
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
    """The per-dictionary constants of :func:`_omp_small_core`: the Gram matrix, :func:`_pair_tables`
    (the pair tables flattened) and the Gram diagonal. Depend on the dictionary only."""
    l00, wt2, l112 = _pair_tables(gram, eps)
    K = gram.shape[0]
    gdiag = np.empty(K, gram.dtype)
    for k in range(K):
        gdiag[k] = gram[k, k]
    return gram, l00, wt2.ravel(), l112.ravel(), gdiag


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _omp_scratch(corr):  # pragma: no cover
    """The per-block work arrays of :func:`_omp_small_core` (independent of the dictionary)."""
    B = _SIMD_BLOCK
    dt = corr.dtype
    return (np.empty(B, np.bool_), np.empty(B, np.bool_), np.empty(B, dt), np.empty(B, dt), np.empty(B, dt),
            np.empty(B, dt), np.empty(B, dt), np.empty(B, dt), np.empty(B, dt), np.empty(B, dt), np.empty(B, dt),
            np.empty(B, dt), np.empty(B, dt), np.empty(B, dt), np.empty(B, np.uint32), np.empty(B, np.uint32),
            np.empty(B, np.int64), np.empty(B, np.int64), np.empty(B, np.uint32))


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _omp_small_blocked(corr, gram, n_nonzero, scale, out, out_off, col_off, mode, eps, lst_ch, lst_val, stride,
                       slot):  # pragma: no cover
    """:func:`_omp_small_core` with its tables and work arrays made for this call (callers
    that encode many bands with one dictionary make them once and call the core)."""
    _omp_small_core(corr, _omp_tables(gram, eps), _omp_scratch(corr), n_nonzero, scale, out, out_off, col_off, mode,
                    eps, lst_ch, lst_val, stride, slot)


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _omp_small_core(corr, tables, scratch, n_nonzero, scale, out, out_off, col_off, mode, eps, lst_ch, lst_val,
                    stride, slot):  # pragma: no cover
    """Batch-OMP for n_nonzero in {1, 2} without tolerance, pixel-blocked and branch-free:
    every pass runs atom-outer / pixel-inner over blocks of 512 pixels so that the compiler
    vectorises it across pixels (a per-pixel loop is dominated by branch mispredictions:
    2.4x slower at K = 21). Passes: arg-max |c| (keeping c at the arg-max); arg-max of the
    residual correlations |c_k - G[k, j0] c_j0 / G_j0j0| (keeping c_j1); the closed-form 2x2
    Cholesky solve with its per-pair constants looked up (:func:`_pair_tables`) by int64
    gathers and computed in a vectorised pass; zeroing of the block's output and two stores
    per pixel. Same selections (first maximum wins) and the same arithmetic as the scalar
    formula (``scale``, when given, multiplies the codes in float64 after the solve).

    Output: with an empty ``lst_ch``, pixel p's channel ch goes to out[ch, col_off + p] (the
    block is zeroed first). Otherwise the codes are kept as a list instead (``out`` unused):
    the two (channel, value) pairs of pixel p (channel counted from ``out_off``, after the
    activation, value 0 when unused; lower channel first) go to entries
    ``(col_off + p)*stride + slot`` and ``+ 1`` of ``lst_ch`` / ``lst_val``: the next layer's
    sparse correlation reads them (``ConvSparseExtractor``).

    ``tables``: :func:`_omp_tables` of the dictionary; ``scratch``: :func:`_omp_scratch` (reused
    from call to call, never shared between threads).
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


_MODES = {"none": 0, "relu": 1, "sign_split": 2}


def small_omp_mode(n_nonzero: int, activation: str) -> int | None:
    """The mode code of the specialised n_nonzero <= 2 kernel, or None when it does not apply."""
    return _MODES[activation] if int(n_nonzero) <= 2 else None


_NO_SCALE = np.zeros(0, np.float32)
_NO_LIST_CH = np.zeros(0, np.int32)
_NO_LIST_VAL = np.zeros(0, np.float32)
_EPS32 = float(np.finfo(np.float32).eps)


def omp_encode(
    corr: np.ndarray,
    gram: np.ndarray,
    n_nonzero: int,
    *,
    activation: str = "none",
    tol: float | np.ndarray | None = None,
    sq_norms: np.ndarray | None = None,
    scale: np.ndarray | None = None,
    out: np.ndarray | None = None,
    out_offset: int = 0,
) -> np.ndarray:
    """Sparse codes of all pixels in one compiled pass (fused Batch-OMP + activation).

    corr: (K, P) correlations, atoms along axis 0 (the layout of ``D @ X``); gram: (K, K).
    activation: ``"none"`` (signed codes), ``"relu"`` or ``"sign_split"`` (2K channels,
    positive parts then negative parts). ``scale`` multiplies each pixel's codes (P,).
    Writes into ``out[out_offset:out_offset + K(·2), :]`` when given (shape (C, P)), else
    returns a new (K or 2K, P) array. Results equal :func:`batch_omp_numpy`.
    """
    if activation not in _MODES:
        raise UsageError(f"Unknown OMP activation {activation!r}; use none, relu or sign_split.")
    corr = np.asarray(corr)
    if corr.dtype not in (np.float32, np.float64):
        corr = corr.astype(np.float32)
    gram = np.ascontiguousarray(gram, dtype=corr.dtype)
    _check(corr.T, gram, n_nonzero)
    K, P = corr.shape
    mode = _MODES[activation]
    nch = 2 * K if mode == 2 else K
    if out is None:
        out = np.empty((nch, P), corr.dtype)
        out_offset = 0
    elif out.ndim != 2 or out.shape[1] != P or out.shape[0] < out_offset + nch or out.dtype != corr.dtype:
        raise UsageError("omp_encode: the output array does not fit the correlations.")
    if tol is None:
        tol_a = np.full(1, -1.0, corr.dtype)
        sqn = np.zeros(1, corr.dtype)
        n = int(n_nonzero)
    else:
        if sq_norms is None:
            raise UsageError("OMP with a tolerance needs the squared norms of the patches.")
        tol_a = np.ascontiguousarray(np.broadcast_to(np.asarray(tol, corr.dtype), (P,)) if np.ndim(tol) else
                                     np.full(1, float(tol), corr.dtype))
        sqn = np.ascontiguousarray(sq_norms, dtype=corr.dtype)
        n = int(n_nonzero)
    sc = np.zeros(0, corr.dtype) if scale is None else np.ascontiguousarray(scale, dtype=corr.dtype)
    if tol is None and small_omp_mode(n, activation) is not None:
        _omp_small_blocked(np.ascontiguousarray(corr), gram, n, sc, out, int(out_offset), 0, mode,
                           float(np.finfo(corr.dtype).eps), _NO_LIST_CH, np.zeros(0, corr.dtype), 0, 0)
        return out
    _omp_kernel(corr, gram, n, sqn, tol_a, sc, out, int(out_offset), mode, float(np.finfo(corr.dtype).eps))
    return out
