"""Numeric core of :class:`sparsenav.models.elm.OrthogonalIncrementalELM` (numpy, not compiled).

Private: the estimator is the interface. The orthogonal incremental construction of the
paper's section 3 (eq. 16-18; DESIGN.md section 4) on arrays, with no estimator state:

- :func:`cgs2`, the one Gram-Schmidt projection (eq. 16), for a block of candidate nodes
  against the kept basis and for one candidate against the nodes kept earlier in its block;
- :func:`add_block`, eq. 16-18 for one block of candidates: orthogonalise, drop the
  redundant ones, output weight (eq. 17), residual update (eq. 18), stopping rule.

The basis is kept normalised: the kept columns satisfy ``H = Q R`` with Q orthonormal and
R upper triangular, and ``C = Qᵀ Y`` holds eq. 17's weights of the normalised basis.
"""

from __future__ import annotations

import numpy as np

__all__ = ["cgs2", "add_block"]


def cgs2(Q: np.ndarray, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project A off the span of the orthonormal columns of Q, classical Gram-Schmidt twice (eq. 16).

    Parameters
    ----------
    Q : (n, r) array
        Orthonormal columns (a view into the basis; r may be 0).
    A : (n,) or (n, b) array
        One vector or a block of column vectors.

    Returns
    -------
    V : array, A's shape
        ``A - Q S``, orthogonal to Q. When r = 0 it is A itself (not a copy).
    S : (r,) or (r, b) array
        The coefficients ``S = Qᵀ A`` accumulated over both passes, so that
        ``A = Q S + V``.

    Notes
    -----
    Eq. 16 subtracts ``<v_i, h_r> / <v_i, v_i> · v_i`` for every kept v_i; with a
    normalised basis that is ``h - Q Qᵀ h``. Done once in floating point ("classical"
    Gram-Schmidt) it loses orthogonality when h is nearly in the span; a second pass
    (CGS2) restores it to working precision, as stable as modified Gram-Schmidt while
    staying two matrix products per pass.
    """
    if Q.shape[1] == 0:
        return A, np.zeros((0,) + A.shape[1:])
    S = Q.T @ A
    V = A - Q @ S
    S2 = Q.T @ V
    V -= Q @ S2
    S += S2
    return V, S


def add_block(Hb: np.ndarray, Q: np.ndarray, R: np.ndarray, C: np.ndarray, E: np.ndarray, r: int, res: list[float],
              *, eps: float, e0: float, cap: int, norm_scale: float) -> tuple[list[int], int, int, bool]:
    """Offer a block of candidate hidden nodes to the basis, one by one (eq. 16-18).

    Parameters
    ----------
    Hb : (n, b) array
        The candidates' output vectors h (eq. 2's columns; rows weighted as the least squares).
    Q : (n, cap) array
        Orthonormal basis; columns ``:r`` are kept. Updated in place.
    R : (cap, cap) array
        Upper-triangular factor of ``H = Q R``. Updated in place.
    C : (cap, m) array
        Eq. 17's output weights of the normalised basis, ``C[i] = q_iᵀ E``. Updated in place.
    E : (n, m) array
        Residual (eq. 18 starts from the targets). Updated in place.
    r : int
        Kept nodes so far.
    res : list of float
        Residual norms, one appended per kept node.
    eps : float
        A node is dropped when ``‖v‖ < eps · ‖h‖`` (or ``‖h‖`` is 0): relative, so the rule
        depends on neither n nor the activation's range.
    e0 : float
        Stop once the residual norm is at most e0 (the paper's "≥" is a typo).
    cap : int
        Stop once this many nodes are kept (at most n: the rank of H).
    norm_scale : float
        Residual norm = ``‖E‖_F · norm_scale`` (the RMS of the standardised residual).

    Returns
    -------
    kept : list of int
        Columns of ``Hb`` kept, in order.
    r : int
        Kept nodes after the block.
    seen : int
        Candidates examined (all of the block unless it stopped early).
    done : bool
        The residual reached e0 or the basis reached cap.

    Notes
    -----
    The block is projected off the kept basis at once (:func:`cgs2`, two matrix products
    per pass), then each candidate off the nodes kept earlier in its block. A kept node
    with orthogonal part v gets ``q = v / ‖v‖``, the column ``[S; s_new; ‖v‖]`` of R,
    ``c = qᵀ E`` (eq. 17: ``β_r = vᵀE / vᵀv = c / ‖v‖``) and ``E -= q c`` (eq. 18).
    """
    hn = np.linalg.norm(Hb, axis=0)
    r0 = r
    V, S = cgs2(Q[:, :r0], Hb)  # eq. 16 against the kept basis
    kept: list[int] = []
    for j in range(Hb.shape[1]):
        v, s_new = cgs2(Q[:, r0:r], V[:, j])  # eq. 16 against the nodes kept earlier in this block
        nv = float(np.linalg.norm(v))
        if not hn[j] > 0 or nv < eps * hn[j]:
            continue  # redundant node: r = r - 1 in the paper
        q = v / nv
        Q[:, r] = q
        R[:r0, r] = S[:, j]
        R[r0:r, r] = s_new
        R[r, r] = nv
        c = q @ E  # eq. 17: beta_r = v^T E / v^T v = c / ||v||
        E -= np.outer(q, c)  # eq. 18
        C[r] = c
        r += 1
        kept.append(j)
        res.append(float(np.linalg.norm(E)) * norm_scale)
        if res[-1] <= e0 or r >= cap:
            return kept, r, j + 1, True
    return kept, r, Hb.shape[1], False
