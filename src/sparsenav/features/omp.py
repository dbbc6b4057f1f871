"""Batched Orthogonal Matching Pursuit on the Gram matrix (paper section 2, Fig. 2; DESIGN.md section 3).

Every output pixel of a layer of the extractor is the sparse code of its input patch
over the layer's dictionary D (K atoms of dimension d), followed by the rectifier
``y = max(0, x)`` or the sign split ``{max(0, x), max(0, -x)}`` (paper section 2). The
correlations of all patches with all atoms come from one matrix product ``corr = D @ X``
(X: patches as columns); Batch-OMP (Rubinstein, Zibulevsky & Elad 2008) then needs only
``corr`` and the Gram matrix ``G = D Dᵀ``: per pixel, pick the atom with the largest
|residual correlation|, extend the Cholesky factor of G restricted to the chosen atoms
by one row, solve ``L Lᵀ γ = corr_I`` and update the residual correlations
``α = corr - G[:, I] γ``. The residual itself is never formed.

Public functions (the layout of scikit-learn's ``_omp.py``: private kernels in
:mod:`sparsenav.features._omp_kernels`, the functions here):

- :func:`omp_encode`: all pixels in one compiled pass that fuses the selection, the
  Cholesky update, the activation and the write into the output map; for
  ``n_nonzero`` <= 2 without tolerance (the extractor's default) a specialised kernel
  with a closed-form 2x2 solve runs instead;
- :func:`batch_omp_numpy`: the same algorithm vectorised across pixels with numpy, the
  reference (the two agree with each other and with scikit-learn's ``orthogonal_mp_gram``);
- :func:`omp_macs_per_pixel`: the multiply-adds of one pixel (the complexity C of eq. 6);
- :func:`gram_matrix`, :func:`small_omp_mode`.

Stopping rules follow scikit-learn: at most ``n_nonzero`` atoms; a pixel stops early when
the best residual correlation is below machine epsilon (zero patches give zero codes),
when the chosen atom is already active, or when the chosen atoms are linearly dependent;
with ``tol`` it also stops once the squared residual norm ``‖x‖² - γᵀ corr_I`` is at most
``tol`` (absolute, per pixel), like scikit-learn's ``tol`` with ``norms_squared``.
"""

from __future__ import annotations

import numpy as np

from sparsenav.errors import UsageError
from sparsenav.features._omp_kernels import _NO_LIST_CH, _omp_kernel, _omp_small_blocked

__all__ = ["batch_omp_numpy", "omp_encode", "omp_macs_per_pixel", "gram_matrix"]


def gram_matrix(dictionary: np.ndarray) -> np.ndarray:
    """G = D Dᵀ for a (K, d) dictionary (atoms as rows).

    Parameters
    ----------
    dictionary : (K, d) array
        Atoms as rows.

    Returns
    -------
    (K, K) array
        The Gram matrix, in the dictionary's dtype.
    """
    d = np.asarray(dictionary)
    return d @ d.T


def omp_macs_per_pixel(n_atoms: int, n_nonzero: int, with_tol: bool = False) -> int:
    """Exact multiply-adds of Batch-OMP for one pixel (correlations excluded).

    Parameters
    ----------
    n_atoms : int
        K, the atoms of the dictionary.
    n_nonzero : int
        n, the non-zeros per pixel (at most K count).
    with_tol : bool
        Count the residual-energy test of a tolerance (every step then also updates α).

    Returns
    -------
    int
        ``Σ_{k=1..n} [(k-1)(k-2)/2 + (k-1) + k(k-1) + [k<n or tol]·k·K + [tol]·k]``.

    Notes
    -----
    Step k: the new Cholesky row ``(k-1)(k-2)/2 + (k-1)`` (forward substitution and wᵀw), the
    two triangular solves ``k(k-1)``, the residual-correlation update ``k·K`` (not needed after
    the last step without a tolerance) and, with a tolerance, k for ``‖x‖² - γᵀ c_I``. For
    n = 2 without tolerance: 3 + K. :meth:`ConvSparseExtractor.complexity_of` adds it per pixel
    to the correlations' d·K (the complexity C of the paper's eq. 6).
    """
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
    """Batch-OMP vectorised across pixels with numpy (the reference of :func:`omp_encode`).

    Parameters
    ----------
    corr : (P, K) array
        Correlations ``Dᵀx`` of P patches (pixels along axis 0, unlike :func:`omp_encode`).
    gram : (K, K) array
        Gram matrix ``G = D Dᵀ``.
    n_nonzero : int
        At most this many atoms per pixel.
    tol : float or (P,) array, optional
        Stop a pixel once its squared residual ``‖x‖² - γᵀ c_I`` is at most ``tol``.
    sq_norms : (P,) array, optional
        Squared patch norms ``‖x‖²``; needed with ``tol``.

    Returns
    -------
    (P, K) array
        Dense signed codes, in ``corr``'s dtype.

    Raises
    ------
    UsageError
        On inconsistent shapes, ``n_nonzero < 1``, or ``tol`` without ``sq_norms``.

    Notes
    -----
    The Cholesky rows of all pixels are updated together; each step walks the (P, K)
    correlations several times, so it serves as a reference and fallback, not at frame rate.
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
    """Solve Lᵀ x = y for a batch of lower-triangular L (P, k, k), y (P, k)."""
    x = np.empty_like(y)
    k = y.shape[1]
    for i in range(k - 1, -1, -1):
        x[:, i] = (y[:, i] - np.einsum("pk,pk->p", L[:, i + 1 :, i], x[:, i + 1 :])) / L[:, i, i]
    return x


#: activation name -> the kernels' ``mode``
_MODES = {"none": 0, "relu": 1, "sign_split": 2}


def small_omp_mode(n_nonzero: int, activation: str) -> int | None:
    """The mode code of the specialised ``n_nonzero`` <= 2 kernel, or None when it does not apply.

    Parameters
    ----------
    n_nonzero : int
        Non-zeros per pixel.
    activation : {"none", "relu", "sign_split"}
        The activation after the OMP.

    Returns
    -------
    int or None
        0, 1 or 2 (the kernels' ``mode``) when ``n_nonzero`` <= 2, else None.
    """
    return _MODES[activation] if int(n_nonzero) <= 2 else None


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

    Parameters
    ----------
    corr : (K, P) array
        Correlations, atoms along axis 0 (the layout of ``D @ X``); float32 and float64 are
        kept, other dtypes become float32.
    gram : (K, K) array
        Gram matrix ``G = D Dᵀ`` (converted to ``corr``'s dtype).
    n_nonzero : int
        At most this many atoms per pixel.
    activation : {"none", "relu", "sign_split"}
        Signed codes, ``max(0, x)``, or the sign split ``{max(0, x), max(0, -x)}`` (2K
        channels: positive parts, then negative parts) of the paper's section 2.
    tol : float or (P,) array, optional
        Stop a pixel once its squared residual is at most ``tol`` (absolute).
    sq_norms : (P,) array, optional
        Squared patch norms; needed with ``tol``.
    scale : (P,) array, optional
        Multiplies each pixel's codes (e.g. ``1 / ‖x‖`` for the codes of unit patches).
    out : (C, P) array, optional
        Written at rows ``out_offset .. out_offset + K`` (2K with the sign split); its dtype
        must be ``corr``'s.
    out_offset : int
        First row of ``out``.

    Returns
    -------
    (K or 2K, P) array
        The codes: ``out`` itself when given, else a new array.

    Raises
    ------
    UsageError
        On an unknown activation, inconsistent shapes, an ``out`` that does not fit, or
        ``tol`` without ``sq_norms``.

    Notes
    -----
    The result equals :func:`batch_omp_numpy` followed by the activation. ``n_nonzero`` <= 2
    without ``tol`` runs :func:`~sparsenav.features._omp_kernels._omp_small_core`, every other
    case the general :func:`~sparsenav.features._omp_kernels._omp_kernel`; both give the same
    codes.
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
