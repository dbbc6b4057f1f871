"""Compiled kernels (numba) and array helpers of :class:`sparsenav.features.network.ConvSparseExtractor`.

Private: the extractor is the interface. Nothing here holds state or validates its
arguments; the extractor passes C-contiguous float32 buffers of the sizes given.

The network's maths (paper section 2, Fig. 2; DESIGN.md section 3) is: correlate every
patch with every atom of the layer's dictionary, then Batch-OMP + ReLU per pixel
(:mod:`sparsenav.features._omp_kernels`). These kernels compute the correlations without
forming what a textbook implementation forms:

- layer 1 (:func:`_layer1_codes`): per output row, one float32 matrix product of all
  banks' (atom, column tap) rows with the (kernel row, channel) input rows under it, the
  column taps added by :func:`_fold_row` (no im2col), then the n <= 2 OMP of each band of
  rows while it is in cache; the layout comes from :func:`_layer1_layout`;
- layers 2-4 (:func:`_sparse_correlate`): from the code lists of the layer below, 2
  (channel, value) entries per bank and pixel, so only the non-zero codes cost
  multiply-adds and no dense map exists below layer 4; :func:`_map_to_lists` makes the
  same lists from a dense map;
- :func:`_im2col_strided`: the patch matrix of a strided layer, for the paths that need
  dense patches (patch norms, ``n_nonzero`` > 2).

Training helpers: :func:`_crop_padded` and :func:`_crop_strided` cut the GSCNG training
patches (eq. 8-12 learn the dictionaries from them); :func:`_zero_border` clears the
padding of a reused buffer.

Patch vectors are flattened in (kernel row, kernel column, channel) order everywhere.
The choices made for speed (row products, code lists, loop shapes) and their measured
effect are in BENCHMARKS.md, "Kernel design".
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sparsenav.features._omp_kernels import _EPS32, _NO_SCALE, _omp_scratch, _omp_small_core, _omp_tables


@njit(cache=True, nogil=True, boundscheck=False)
def _im2col_strided(m, k, s, ho, wo, X):  # pragma: no cover
    """Patch matrix of a "valid" layer with kernel k and stride s, in one pass.

    Parameters
    ----------
    m : (C, h, w) float32
        Input map.
    k, s : int
        Kernel size and stride.
    ho, wo : int
        Output size, ``(h - k) // s + 1`` and ``(w - k) // s + 1``.
    X : (k·k·C, ho·wo) float32
        Output: ``X[(dy*k + dx)*C + c, oy*wo + ox] = m[c, oy*s + dy, ox*s + dx]``.

    Notes
    -----
    Each input row is read contiguously (the strided numpy slices of the same copy are slower).
    """
    C = m.shape[0]
    for c in range(C):
        for oy in range(ho):
            for dy in range(k):
                row = m[c, oy * s + dy]
                for dx in range(k):
                    dst = X[(dy * k + dx) * C + c]
                    base = oy * wo
                    for ox in range(wo):
                        dst[base + ox] = row[ox * s + dx]


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _fold_row(T, r0, K, k, o, W, dst, ob):  # pragma: no cover
    """Add the k column taps of one output row of one bank.

    Parameters
    ----------
    T : (M, Wp) float32
        Per-column-tap partial sums of :func:`_layer1_codes`'s row product: row ``r0 + a*k + dx``
        holds atom a's correlation with column tap dx at every padded column.
    r0 : int
        First row of this bank in ``T``.
    K, k : int
        Atoms and kernel size of the bank.
    o : int
        Column offset of the bank in the padded row (``pad - k // 2``).
    W : int
        Output columns.
    dst : (K, n) float32
        The band's correlations; ``dst[a, ob + x] = Σ_dx T[r0 + a*k + dx, o + dx + x]``.
    ob : int
        First column of this row in ``dst``.

    Notes
    -----
    The loops index slices from 0: an offset index such as ``t[o + x]`` costs a
    negative-index check per element.
    """
    for a in range(K):
        d = dst[a, ob:ob + W]
        r = r0 + a * k
        t = T[r, o:o + W]  # slices, so that the loops index from 0 (an offset index such as
        for x in range(W):  # t[o + x] costs a negative-index check per element)
            d[x] = t[x]
        for dx in range(1, k):
            t = T[r + dx, o + dx:o + dx + W]
            for x in range(W):
                d[x] += t[x]


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _layer1_codes(xt, H, W, rows, A, r0s, ks, Ks, tables, chan_off, n_nonzero, mode, eps, out, lst_ch, lst_val,
                  cbuf, tbuf):  # pragma: no cover
    """All of layer 1 of one frame in one call: correlations and Batch-OMP + activation, band by band.

    Parameters
    ----------
    xt : (H + 2·pad, K1, W + 2·pad) float32
        The zero-padded stack in (row, channel, column) order, so the kmax input rows of all K1
        channels under output row y are one contiguous (kmax·K1, Wp) block.
    H, W : int
        Output size (the input's: zero padding "same", stride 1).
    rows : int
        Output rows per band.
    A : (Σ K_b·k_b, kmax·K1) float32
        Rows (atom, column tap) of every bank, columns (kernel row, channel); a smaller
        kernel sits in its centred kernel rows (:func:`_layer1_layout`).
    r0s, ks, Ks : (n_banks,) int64
        Each bank's first row in ``A``, kernel size and atom count.
    tables : tuple
        Each bank's :func:`~sparsenav.features._omp_kernels._omp_tables`.
    chan_off : (n_banks,) int64
        Each bank's first output channel.
    n_nonzero, mode : int
        1 or 2 non-zeros; activation mode (0 none, 1 ReLU, 2 sign split).
    eps : float
        float32 machine epsilon.
    out : (C1, H·W) float32
        Dense codes (unused when code lists are written).
    lst_ch, lst_val : int32 / float32 arrays, or empty
        Non-empty: the codes as 2 (channel, value) entries per bank and pixel instead,
        2·n_banks entries per pixel, lower channel first.
    cbuf : float32 buffer of at least Σ K_b · rows · W
        The band's correlations of all banks, one after the other.
    tbuf : float32 buffer of at least M · Wp
        The row product's partial sums T.

    Notes
    -----
    Per output row y: ``T = A @ xt[y:y + kmax]`` (one float32 matrix product, kmax·K1
    columns instead of im2col's kmax²·K1), then :func:`_fold_row` per bank gives the
    correlations of the row; once a band is complete, each bank's n <= 2 OMP
    (:func:`~sparsenav.features._omp_kernels._omp_small_core`) encodes it while it is in
    cache.
    """
    nb = len(tables)
    S = 2 * nb
    scratch = _omp_scratch(cbuf)
    Wp = xt.shape[2]
    kr = A.shape[1]
    M = A.shape[0]
    T = tbuf[:M * Wp].reshape((M, Wp))
    kmax = kr // xt.shape[1]
    pad = kmax // 2
    for y0 in range(0, H, rows):
        y1 = min(H, y0 + rows)
        n = (y1 - y0) * W
        corrs = []  # each bank's (K, n) correlations of this band, one after the other in cbuf
        c0 = 0
        for b in range(nb):
            corrs.append(cbuf[c0:c0 + Ks[b] * n].reshape((Ks[b], n)))
            c0 += Ks[b] * n
        for y in range(y0, y1):
            np.dot(A, xt[y:y + kmax].reshape((kr, Wp)), T)
            for b in range(nb):
                _fold_row(T, r0s[b], Ks[b], ks[b], pad - ks[b] // 2, W, corrs[b], (y - y0) * W)
        for b in range(nb):
            _omp_small_core(corrs[b], tables[b], scratch, n_nonzero, _NO_SCALE, out, chan_off[b], y0 * W, mode, eps,
                            lst_ch, lst_val, S, 2 * b)


@njit(cache=True, nogil=True, error_model="numpy", boundscheck=False)
def _map_to_lists(m, S, lst_ch, lst_val):  # pragma: no cover
    """The code lists of a dense (C, P) map, in the order :func:`_layer1_codes` writes them.

    Parameters
    ----------
    m : (C, P) float32
        Dense codes.
    S : int
        Entries per pixel.
    lst_ch, lst_val : (P·S,) int32 / float32
        Output: per pixel its non-zero channels in ascending order, padded with (0, 0.0).

    Returns
    -------
    bool
        False when a pixel has more than S non-zero channels (the lists are then incomplete).

    Notes
    -----
    The order is the one the OMP kernels write, so :func:`_sparse_correlate` adds the same
    terms in the same order whichever path made the lists.
    """
    C, P = m.shape
    for e in range(P * S):
        lst_ch[e] = 0
        lst_val[e] = 0.0
    cnt = np.zeros(P, np.int64)
    for c in range(C):  # channel-outer: contiguous reads, ascending channel per pixel
        row = m[c]
        for p in range(P):
            v = row[p]
            if v != 0.0:
                n = cnt[p]
                if n >= S:
                    return False
                lst_ch[p * S + n] = c
                lst_val[p * S + n] = v
                cnt[p] = n + 1
    return True


@njit(cache=True, nogil=True, fastmath=True, error_model="numpy", boundscheck=False)
def _sparse_correlate(lst_ch, lst_val, S, W, FT, k, st, ho, wo, out):  # pragma: no cover
    """Correlations of the next layer from code lists (no dense map, no im2col).

    Parameters
    ----------
    lst_ch, lst_val : int32 / float32
        Code lists of the input map, S entries per pixel (:func:`_layer1_codes`,
        :func:`_map_to_lists`, or the OMP kernel's list output).
    S : int
        Entries per pixel; even (2 per bank).
    W : int
        Input map width.
    FT : (k·k·C, K) float32
        The transposed filter bank (rows in (kernel row, kernel column, channel) order).
    k, st : int
        Kernel size and stride.
    ho, wo : int
        Output size.
    out : (K, ho·wo) float32
        ``out[j, oy*wo + ox] = Σ v · FT[(dy*k + dx)*C + c, j]`` over the k x k input pixels
        ``(st*oy + dy, st*ox + dx)`` and their S (channel c, value v) entries.

    Notes
    -----
    Only the S listed channels of a pixel cost multiply-adds, not all C. The non-zero terms
    are added in the im2col row order, two entries at a time into a pixel-major accumulator
    of one output row, with the atom loop's trip count a compile-time constant for the
    default bank sizes 32 and 16; the sums equal the dense product's up to float rounding.
    """
    K = FT.shape[1]
    C = FT.shape[0] // (k * k)
    acc = np.empty((wo, K), np.float32)
    for oy in range(ho):
        acc[:] = 0.0
        for dy in range(k):
            for dx in range(k):
                r0 = (dy * k + dx) * C
                for ox in range(wo):
                    e0 = ((st * oy + dy) * W + st * ox + dx) * S
                    a = acc[ox]
                    for e in range(e0, e0 + S, 2):
                        v0 = lst_val[e]
                        v1 = lst_val[e + 1]
                        ra = FT[r0 + lst_ch[e]]
                        rb = FT[r0 + lst_ch[e + 1]]
                        if K == 32:  # the default bank sizes, as compile-time trip counts
                            for j in range(32):
                                a[j] += v0 * ra[j] + v1 * rb[j]
                        elif K == 16:
                            for j in range(16):
                                a[j] += v0 * ra[j] + v1 * rb[j]
                        else:
                            for j in range(K):
                                a[j] += v0 * ra[j] + v1 * rb[j]
        for ox in range(wo):
            p = oy * wo + ox
            for j in range(K):
                out[j, p] = acc[ox, j]


def _layer1_layout(filters, grams, ks, K1, mult):
    """The layer-1 filters in the layouts of the extractor's two layer-1 paths.

    Parameters
    ----------
    filters : list of (K_b, k_b·k_b·K1) float32
        The layer-1 banks (unit-norm atoms as rows).
    grams : list of (K_b, K_b) float32
        Their Gram matrices.
    ks : list of int
        Their (odd) kernel sizes.
    K1 : int
        Input channels.
    mult : int
        Output channels per atom (2 with the sign split).

    Returns
    -------
    pos : list of (dy, dx)
        Patch positions of the largest kernel ordered by ring (Chebyshev radius from the
        centre), so that the patch of every smaller kernel is a prefix: the row order of
        the shared im2col of the patch-norm path.
    perm_f : list of arrays
        Each bank's filters with columns permuted to that order.
    nrows : list of int
        Each bank's im2col rows, k_b²·K1.
    rowprod : tuple
        The arguments of :func:`_layer1_codes`: the stacked (atom, column tap) x (kernel
        row, channel) matrix of all banks, each bank's first row, kernel size and atom count,
        the OMP tables and the first output channels.
    """
    kmax = max(ks)
    r = kmax // 2
    pos = sorted(((dy, dx) for dy in range(kmax) for dx in range(kmax)),
                 key=lambda q: (max(abs(q[0] - r), abs(q[1] - r)), q))
    perm_f, nrows, blocks = [], [], []
    r0s = [0]
    for b, k in enumerate(ks):
        o = r - k // 2
        cols = [((dy - o) * k + (dx - o)) * K1 + c for dy, dx in pos[:k * k] for c in range(K1)]
        perm_f.append(np.ascontiguousarray(filters[b][:, cols]))
        nrows.append(k * k * K1)
        # row-product path: rows (atom, column tap dx), columns (kernel row of the largest
        # kernel, channel); a smaller kernel sits in its centred kernel rows, zeros elsewhere
        K = filters[b].shape[0]
        blk = np.zeros((K, k, kmax, K1), np.float32)
        blk[:, :, o:o + k, :] = filters[b].reshape(K, k, k, K1).transpose(0, 2, 1, 3)
        blocks.append(blk.reshape(K * k, kmax * K1))
        r0s.append(r0s[-1] + K * k)
    chan = np.cumsum([0] + [mult * f.shape[0] for f in filters[:len(ks)]])[:-1].astype(np.int64)
    rowprod = (np.ascontiguousarray(np.concatenate(blocks, 0)), np.array(r0s[:-1], np.int64),
               np.array(ks, np.int64), np.array([f.shape[0] for f in filters[:len(ks)]], np.int64),
               tuple(_omp_tables(np.ascontiguousarray(g), _EPS32) for g in grams[:len(ks)]), chan)
    return pos, perm_f, nrows, rowprod


def _zero_border(xp: np.ndarray, pad: int, H: int, W: int, rows_first: bool) -> None:
    """Zero the ``pad``-wide border of a reused padded buffer (the interior is overwritten).

    Parameters
    ----------
    xp : (C, H + 2·pad, W + 2·pad), or (H + 2·pad, C, W + 2·pad) with ``rows_first``
        The buffer.
    pad : int
        Border width (0: nothing to do).
    H, W : int
        Interior size.
    rows_first : bool
        The buffer is in (row, channel, column) order.
    """
    if not pad:
        return
    v = xp.transpose(1, 0, 2) if rows_first else xp  # (C, Hp, Wp) view
    v[:, :pad] = 0.0
    v[:, H + pad:] = 0.0
    v[:, pad:H + pad, :pad] = 0.0
    v[:, pad:H + pad, W + pad:] = 0.0


def _crop_padded(stacks: np.ndarray, fi, ys, xs, k: int, pad: int) -> np.ndarray:
    """GSCNG training patches of layer 1: k x k patches of the zero-padded stacks.

    Parameters
    ----------
    stacks : (n, K1, H, W) float32
        Training stacks.
    fi, ys, xs : (m,) int arrays
        Stack index and centre (row, column) of each patch.
    k : int
        Kernel size (odd).
    pad : int
        Padding of the layer (the largest kernel's half width); positions outside the
        stack read zeros.

    Returns
    -------
    (m, k·k·K1) float32
        Patches in (kernel row, kernel column, channel) order.
    """
    n, K1, H, W = stacks.shape
    r = k // 2
    dy = np.arange(k) - r
    yy = ys[:, None] + dy[None, :]  # (m, k)
    xx = xs[:, None] + dy[None, :]
    vy = (yy >= 0) & (yy < H)
    vx = (xx >= 0) & (xx < W)
    yc = np.clip(yy, 0, H - 1)
    xc = np.clip(xx, 0, W - 1)
    # (m, k, k, K1)
    P = stacks[fi[:, None, None], :, yc[:, :, None], xc[:, None, :]]
    P = P * (vy[:, :, None] & vx[:, None, :])[..., None]
    return P.reshape(len(fi), -1).astype(np.float32)


def _crop_strided(m_in: np.ndarray, rng: np.random.Generator, count: int, k: int, s: int) -> np.ndarray:
    """GSCNG training patches of a layer 2-4: patches at random output positions.

    Parameters
    ----------
    m_in : (C, h, w) float32
        The layer's input map.
    rng : numpy Generator
        Draws the output rows, then the output columns.
    count : int
        Patches to cut.
    k, s : int
        Kernel size and stride ("valid").

    Returns
    -------
    (count, k·k·C) float32
        Patches in (kernel row, kernel column, channel) order.
    """
    C, h, w = m_in.shape
    ho, wo = (h - k) // s + 1, (w - k) // s + 1
    oy = rng.integers(0, ho, count) * s
    ox = rng.integers(0, wo, count) * s
    d = np.arange(k)
    P = m_in[:, oy[:, None, None] + d[None, :, None], ox[:, None, None] + d[None, None, :]]  # (C, m, k, k)
    return np.ascontiguousarray(P.transpose(1, 2, 3, 0)).reshape(count, -1)
