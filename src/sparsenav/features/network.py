"""The 4-layer convolutional sparse-coding feature extractor (paper section 2, Fig. 2; DESIGN.md section 3).

Layer 1 correlates the K1-channel stack with three dictionaries (5x5, 3x3 and 1x1 by
default), zero-padded "same", stride 1, and concatenates their code maps; layers 2-4 use
one dictionary each with kernels 3, 3, 3 and strides 3, 2, 2 ("valid": no padding, output
size ``(h - k) // s + 1``; 200 -> 200 -> 66 -> 32 -> 15). Every output pixel is the
Batch-OMP code (``n_nonzero`` atoms) of its patch over the dictionary, then ReLU or the
sign split {max(0,x), max(0,-x)} (which doubles the channels a layer passes on). The
feature vector is the flattened layer-4 map (channel, row, column order). The
dictionaries are learned bottom-up by GSCNG (eq. 8-12, :mod:`sparsenav.features.gscng`).

Layout (as scikit-learn's ``_omp.py``): the compiled kernels are in
:mod:`sparsenav.features._network_kernels` and :mod:`sparsenav.features._omp_kernels`,
the OMP functions in :mod:`sparsenav.features.omp`; this module holds the estimator,
:class:`ConvSparseExtractor`.

Decisions (not fixed by the paper or DESIGN.md; the measurements behind them are in
docs/decisions.md, "Feature extractor"):

- patch vectors, and so the rows of every filter bank (K, d), are flattened in
  (kernel row, kernel column, channel) order, d = k·k·C_in;
- OMP selects atoms for the L2-normalised patch, as GSCNG was trained; the code kept is
  the code of the *raw* patch, i.e. the unit-patch code times the patch norm (OMP is
  scale-equivariant, so this is exactly OMP on the raw correlations), so contrast and
  the all-zero patches of the zero padding (zero codes) carry through.
  ``normalize_codes=True`` keeps the unit-patch codes instead (divide by norm + 1e-6);
- ``omp_tol`` (optional) stops a pixel once its squared residual is at most
  omp_tol × its squared patch norm (relative, so the same for every contrast);
- dictionaries are learned bottom-up: each bank's GSCNG gets ``gscng.n_patches`` patches
  cropped at uniformly random output positions of uniformly random training stacks
  (seeded by ``random_state``; bank b uses seed ``random_state + b``); patches of the zero
  padding are allowed, zero patches are dropped by GSCNG;
- patches are not mean-removed (with the DC removed, K2 hits the node cap at every ν;
  raw patches also keep the brightness changes across the K1 frames that carry motion);
  the default ν = 0.45 gives K2 ≈ 21 for the 5x5 bank on KITTI 07, the paper's optimum;
- layers 2-4 see sparse non-negative codes, whose GSCNG always grows to its node cap at any
  usual ν: their K2 is set by ``upper_max_nodes`` (default 32, 32, 16, each capped by
  ``gscng.max_nodes``), giving 225 x 16 = 3600 features; ``upper_nu`` optionally sets their ν.

Computation. With the default n_nonzero <= 2 and no patch norms, layer 1 runs as row
products plus the n <= 2 OMP kernel in one compiled call per frame, every layer keeps its
codes as (channel, value) lists and the next layer correlates them sparsely, so no dense
map exists below layer 4 (:mod:`sparsenav.features._network_kernels`). Dense maps given to
:meth:`ConvSparseExtractor.forward_from` (or made by :meth:`ConvSparseExtractor.layer_outputs`)
are turned into the same lists; every path gives the same features. With
``normalize_codes`` / ``omp_tol``: im2col (the largest kernel's, rows ordered by ring around
the centre, so the 3x3 and 1x1 patches are its first rows) and one float32 matrix product
per bank and band, which also give the patch norms. Scratch buffers are reused per thread
(:class:`_Workspace`).

Complexity C of eq. 6 (:meth:`ConvSparseExtractor.complexity_of`), multiply-adds per frame,
for a layer with P output pixels, patch dimension d = k²·C_in, K atoms and n non-zeros::

    P · (d·K + omp(K, n)),   omp(K, n) = Σ_{j=1..n} [(j-1)(j-2)/2 + (j-1) + j(j-1) + [j<n]·j·K]

summed over the three layer-1 banks and layers 2-4 (with ``omp_tol`` the update term is
counted for every step and j MACs for the residual energy are added: an upper bound).
ReLU, padding and patch copies are not multiply-adds. For n = 2: omp = 3 + K.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Iterable, Sequence

import numpy as np
from tqdm.auto import tqdm

from sparsenav.checks import all_finite
from sparsenav.config.features import ExtractorConfig
from sparsenav.errors import DataError, ModelFileError, UsageError
from sparsenav.features._network_kernels import (
    _crop_padded,
    _crop_strided,
    _im2col_strided,
    _layer1_codes,
    _layer1_layout,
    _map_to_lists,
    _sparse_correlate,
    _zero_border,
)
from sparsenav.features._omp_kernels import (
    _EPS32,
    _NO_LIST_CH,
    _NO_LIST_VAL,
    _NO_SCALE,
    _omp_scratch,
    _omp_small_blocked,
    _omp_small_core,
    _omp_tables,
)
from sparsenav.features.gscng import GSCNG
from sparsenav.features.omp import omp_encode, omp_macs_per_pixel, small_omp_mode

__all__ = ["ConvSparseExtractor"]

FORMAT = "sparsenav.extractor"
FORMAT_VERSION = 1
#: layer-1 pixels per band (5 rows at 200 x 200): the correlations of all banks stay in L2
_BAND_PIXELS = 1000


class _Workspace:
    """Scratch buffers reused from frame to frame (one per thread).

    ``get`` hands out a view of a buffer that only grows, so after the first frame inference
    allocates nothing large (a fresh multi-MB array per frame costs a page fault per 4 KiB
    page on first touch).
    """

    def __init__(self) -> None:
        self._bufs: dict[str, np.ndarray] = {}

    def get(self, name: str, shape: tuple[int, ...], dtype=np.float32) -> np.ndarray:
        size = math.prod(shape)
        buf = self._bufs.get(name)
        if buf is None or buf.size < size or buf.dtype != dtype:
            buf = np.empty(max(size, 1), dtype)
            self._bufs[name] = buf
        return buf[:size].reshape(shape)


def _geometry(input_shape, layer1_kernels, kernels, strides):
    """Spatial sizes of the input and the 4 layer outputs; validates the configuration.

    Parameters
    ----------
    input_shape : (H, W)
        Input frame size.
    layer1_kernels : list of int
        Layer-1 kernel sizes (odd, zero padding "same").
    kernels, strides : list of 3 int
        Kernel sizes and strides of layers 2-4 ("valid").

    Returns
    -------
    list of (h, w)
        The input's and each layer's output size (5 entries).

    Raises
    ------
    UsageError
        When the configuration is invalid or a layer does not fit the input.
    """
    H, W = (int(input_shape[0]), int(input_shape[1]))
    if len(kernels) != 3 or len(strides) != 3:
        raise UsageError("The extractor needs 3 kernels and 3 strides for layers 2-4.")
    if not layer1_kernels or any(k < 1 or k % 2 == 0 for k in layer1_kernels):
        raise UsageError("Layer-1 kernels must be odd sizes >= 1 (zero padding 'same').")
    sizes = [(H, W), (H, W)]
    h, w = H, W
    for i, (k, s) in enumerate(zip(kernels, strides)):
        if k < 1 or s < 1:
            raise UsageError("Kernel sizes and strides must be >= 1.")
        h, w = (h - k) // s + 1, (w - k) // s + 1
        if h < 1 or w < 1:
            raise UsageError(f"Layer {i + 2} (kernel {k}, stride {s}) does not fit the input {H}x{W}.")
        sizes.append((h, w))
    return sizes


class ConvSparseExtractor:
    """4-layer convolutional sparse-coding network with GSCNG-learned dictionaries (paper Fig. 2).

    Parameters
    ----------
    cfg : ExtractorConfig, optional
        Architecture (K1, kernels, strides), OMP (``n_nonzero``, ``sign_split``, ``omp_tol``,
        ``normalize_codes``) and the GSCNG settings; default ``ExtractorConfig()``.
    input_shape : (H, W)
        Frame size of the stacks (default 200 x 200).

    Attributes
    ----------
    filters_ : list of (K, d) float32, or None before ``fit``
        Unit-norm dictionaries: the layer-1 banks, then layers 2-4.
    gscng_ : list of GSCNG
        The fitted GSCNG of each bank (after ``fit``).
    k2_ : list of int
        Atoms per bank (K2).
    n_features_ : int
        Length of the feature vector (the flattened layer-4 map).

    Notes
    -----
    ``fit(stacks)`` learns the filters; ``transform(stacks)`` gives (n, F) float32 features.
    Filters are plain arrays (``get_filters`` / ``set_filters``, as the annealing of eq. 19
    moves them); ``forward_from`` recomputes from a cached intermediate map. An extractor can
    be shared by threads: each thread gets its own scratch buffers.
    """

    def __init__(self, cfg: ExtractorConfig | None = None, input_shape: tuple[int, int] = (200, 200)) -> None:
        self.cfg = cfg if cfg is not None else ExtractorConfig()
        self.input_shape = (int(input_shape[0]), int(input_shape[1]))
        self._sizes = _geometry(self.input_shape, self.cfg.layer1_kernels, self.cfg.kernels, self.cfg.strides)
        self.filters_: list[np.ndarray] | None = None
        self._grams: list[np.ndarray] = []
        self._l1_filters = None
        self._local = threading.local()

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state.pop("_local", None)  # per-thread scratch buffers are not state
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._local = threading.local()

    @property
    def _ws(self) -> _Workspace:
        ws = getattr(self._local, "ws", None)
        if ws is None:
            ws = self._local.ws = _Workspace()
        return ws

    # ------------------------------------------------------------------ structure
    @property
    def filter_layers(self) -> list[int]:
        """Layer index (0..3) of each filter bank."""
        return [0] * len(self.cfg.layer1_kernels) + [1, 2, 3]

    @property
    def _kernel_sizes(self) -> list[int]:
        return list(self.cfg.layer1_kernels) + list(self.cfg.kernels)

    @property
    def _mult(self) -> int:
        return 2 if self.cfg.sign_split else 1

    @property
    def k2_(self) -> list[int]:
        self._check_fitted()
        return [int(f.shape[0]) for f in self.filters_]

    def _channels(self, k2s: Sequence[int]) -> list[int]:
        """Channels of the input and of each layer's output map."""
        nb = len(self.cfg.layer1_kernels)
        m = self._mult
        return [self.cfg.k1, m * sum(k2s[:nb])] + [m * k for k in k2s[nb:]]

    def map_shapes(self) -> list[tuple[int, int, int]]:
        """(C, h, w) of the input stack and of the 4 layer outputs (5 entries; needs a fitted extractor)."""
        ch = self._channels(self.k2_)
        return [(c, h, w) for c, (h, w) in zip(ch, self._sizes)]

    @property
    def n_features_(self) -> int:
        c, h, w = self.map_shapes()[-1]
        return c * h * w

    def _check_fitted(self) -> None:
        if self.filters_ is None:
            raise UsageError("The feature extractor is not fitted yet; call fit() or load a model.")

    # ------------------------------------------------------------------ filters
    def get_filters(self) -> list[np.ndarray]:
        """Copies of the (K, d) unit-norm dictionaries: the layer-1 banks, then layers 2-4."""
        self._check_fitted()
        return [f.copy() for f in self.filters_]

    def set_filters(self, filters: Sequence[np.ndarray]) -> None:
        """Replace the dictionaries (same shapes); rows are re-normalised to unit length.

        Parameters
        ----------
        filters : sequence of (K, d) arrays
            One per bank, each of its bank's shape. Banks equal to the current ones are kept bit
            for bit (no re-normalisation), so the layers below a changed bank give the same maps.

        Raises
        ------
        UsageError
            When the number or a shape of the banks differs.
        """
        self._check_fitted()
        if len(filters) != len(self.filters_):
            raise UsageError(f"set_filters needs {len(self.filters_)} filter banks, got {len(filters)}.")
        new = []
        for i, (f, old) in enumerate(zip(filters, self.filters_)):
            f = np.array(f, dtype=np.float32)
            if f.shape != old.shape:
                raise UsageError(f"Filter bank {i} must have shape {old.shape}, got {f.shape}.")
            new.append(f)
        grams = list(self._grams)
        changed = [not np.array_equal(f, old) for f, old in zip(new, self.filters_)]
        self._install([f if c else old for f, c, old in zip(new, changed, self.filters_)], normalize=False)
        for i, c in enumerate(changed):  # re-normalise the changed banks; unchanged ones stay bit-identical
            if c:
                self.filters_[i] = np.ascontiguousarray(new[i] / np.linalg.norm(new[i], axis=1, keepdims=True))
                grams[i] = np.ascontiguousarray(self.filters_[i] @ self.filters_[i].T)
        self._grams = grams

    def _install(self, filters: list[np.ndarray], normalize: bool = True) -> None:
        out = []
        for i, f in enumerate(filters):
            f = np.asarray(f, dtype=np.float32)
            if not np.all(np.isfinite(f)):
                raise UsageError(f"Filter bank {i} contains NaN or infinite values.")
            n = np.linalg.norm(f, axis=1, keepdims=True)
            if np.any(n <= 0):
                raise UsageError(f"Filter bank {i} has an all-zero filter.")
            out.append(np.ascontiguousarray(f / n if normalize else f))
        self.filters_ = out
        self._grams = [np.ascontiguousarray(f @ f.T) for f in out]
        self._l1_filters = None

    def _layer1_plan(self):
        """:func:`_layer1_layout` of the current layer-1 filters, cached until the filters change."""
        ks = list(self.cfg.layer1_kernels)
        key = tuple(self.filters_[:len(ks)])
        if self._l1_filters is not None and all(a is b for a, b in zip(self._l1_filters[0], key)):
            return self._l1_filters[1]
        plan = _layer1_layout(self.filters_[:len(ks)], self._grams[:len(ks)], ks, self.cfg.k1, self._mult)
        self._l1_filters = (key, plan)
        return plan

    # ------------------------------------------------------------------ complexity
    @staticmethod
    def complexity_of(
        k1: int,
        k2s: Sequence[int],
        input_shape: tuple[int, int] = (200, 200),
        layer1_kernels: Sequence[int] = (5, 3, 1),
        kernels: Sequence[int] = (3, 3, 3),
        strides: Sequence[int] = (3, 2, 2),
        n_nonzero: int = 2,
        sign_split: bool = False,
        with_tol: bool = False,
    ) -> int:
        """Exact multiply-adds per frame (correlations + OMP) of a configuration: C of eq. 6.

        Parameters
        ----------
        k1 : int
            Input channels K1.
        k2s : sequence of int, or int
            Atoms per filter bank (the layer-1 banks, then layers 2-4), or one count for all.
        input_shape, layer1_kernels, kernels, strides
            The architecture, as in ``ExtractorConfig``.
        n_nonzero : int
            OMP non-zeros per pixel.
        sign_split : bool
            Layers pass on 2K channels.
        with_tol : bool
            Count the OMP with a tolerance (an upper bound).

        Returns
        -------
        int
            Σ over layers and banks of ``P · (d·K + omp(K, n))`` (module docstring).
        """
        nb = len(layer1_kernels)
        if isinstance(k2s, (int, np.integer)):
            k2s = [int(k2s)] * (nb + 3)
        k2s = [int(k) for k in k2s]
        if len(k2s) != nb + 3:
            raise UsageError(f"complexity_of needs {nb + 3} atom counts, got {len(k2s)}.")
        sizes = _geometry(input_shape, layer1_kernels, kernels, strides)
        m = 2 if sign_split else 1
        total = 0
        P = sizes[1][0] * sizes[1][1]
        for k, K in zip(layer1_kernels, k2s[:nb]):
            total += P * (k * k * k1 * K + omp_macs_per_pixel(K, n_nonzero, with_tol))
        c_in = m * sum(k2s[:nb])
        for li, (k, K) in enumerate(zip(kernels, k2s[nb:])):
            h, w = sizes[li + 2]
            total += h * w * (k * k * c_in * K + omp_macs_per_pixel(K, n_nonzero, with_tol))
            c_in = m * K
        return int(total)

    def complexity(self) -> int:
        """Multiply-adds per frame of this fitted network (:meth:`complexity_of`)."""
        c = self.cfg
        return self.complexity_of(c.k1, self.k2_, self.input_shape, c.layer1_kernels, c.kernels, c.strides,
                                  c.n_nonzero, c.sign_split, c.omp_tol is not None)

    # ------------------------------------------------------------------ computation
    def _omp_args(self):
        act = "sign_split" if self.cfg.sign_split else "relu"
        need_norm = self.cfg.normalize_codes or self.cfg.omp_tol is not None
        return act, need_norm

    def _encode(self, bank: int, X: np.ndarray, out: np.ndarray, off: int) -> None:
        """Codes of the patch columns X (d, P) over bank ``bank`` into out[off:, :]."""
        act, need_norm = self._omp_args()
        F = self.filters_[bank]
        corr = np.matmul(F, X, out=self._ws.get("corr", (F.shape[0], X.shape[1])))
        self._omp(bank, corr, X if need_norm else None, act, out, off)

    def _omp(self, bank: int, corr: np.ndarray, X: np.ndarray | None, act: str, out: np.ndarray, off: int) -> None:
        fast = small_omp_mode(self.cfg.n_nonzero, act)
        if X is None and fast is not None:  # float32, C-contiguous, shapes known: no argument checks
            _omp_small_blocked(corr, self._grams[bank], int(self.cfg.n_nonzero), _NO_SCALE, out, off, 0, fast,
                               _EPS32, _NO_LIST_CH, _NO_LIST_VAL, 0, 0)
            return
        sq = scale = tol = None
        if X is not None:
            sq = np.einsum("dp,dp->p", X, X)
            if self.cfg.normalize_codes:
                scale = (1.0 / (np.sqrt(sq) + 1e-6)).astype(np.float32)
            if self.cfg.omp_tol is not None:
                tol = (self.cfg.omp_tol * sq).astype(np.float32)
        omp_encode(corr, self._grams[bank], self.cfg.n_nonzero, activation=act, tol=tol, sq_norms=sq,
                   scale=scale, out=out, out_offset=off)

    def _layer0(self, stack: np.ndarray, out: np.ndarray | None = None, lists: bool = False):
        """Layer-1 map (C1, H, W) of one (K1, H, W) stack, or its codes as lists.

        Parameters
        ----------
        stack : (K1, H, W) float32
            One checked stack.
        out : array, optional
            Written in place (a view of the caller's buffer).
        lists : bool
            Row-product path only (:meth:`_fast_layer1`): return the codes as lists
            ``(channels, values)``, 2 entries per bank and pixel (reused buffers: use them at once).

        Notes
        -----
        Bands of rows. Default (no patch norms needed): :func:`_layer1_codes`, one matrix
        product per output row for all banks plus the column-tap sums, then per bank the n <= 2
        OMP kernel while the band is in cache. With ``normalize_codes`` / ``omp_tol``: one im2col
        of the largest kernel per band (rows in ring order, :func:`_layer1_layout`) serves all
        banks (bank b correlates with its first k_b²·K1 rows) and gives the patch norms.
        """
        K1, H, W = stack.shape
        ks = list(self.cfg.layer1_kernels)
        pad = max(ks) // 2
        ws = self._ws
        pos, pfilt, nrows, rowprod = self._layer1_plan()
        m = self._mult
        C1 = m * sum(self.k2_[:len(ks)])
        rows = max(1, min(H, _BAND_PIXELS // W))
        act, need_norm = self._omp_args()
        if not lists:
            out = np.empty((C1, H * W), np.float32) if out is None else out.reshape(C1, H * W)
        fast = None if need_norm else small_omp_mode(self.cfg.n_nonzero, act)
        if fast is not None:  # row products + the n <= 2 OMP kernel, band by band
            A, r0s, kb, Kb, tables, chan = rowprod
            xt = ws.get("l1_rows", (H + 2 * pad, K1, W + 2 * pad))  # (row, channel, column)
            _zero_border(xt, pad, H, W, rows_first=True)
            xt[pad:pad + H, :, pad:pad + W] = stack.transpose(1, 0, 2)
            cbuf = ws.get("l1_corr", (int(Kb.sum()) * rows * W,))
            tbuf = ws.get("l1_taps", (A.shape[0] * (W + 2 * pad),))
            if lists:
                (lst_ch, lst_val), target = self._list_buffers(0, H * W), ws.get("unused", (1, 1))
            else:
                lst_ch, lst_val, target = _NO_LIST_CH, _NO_LIST_VAL, out
            _layer1_codes(xt, H, W, rows, A, r0s, kb, Kb, tables, chan, int(self.cfg.n_nonzero), fast, _EPS32,
                          target, lst_ch, lst_val, cbuf, tbuf)
            return (lst_ch, lst_val) if lists else out.reshape(C1, H, W)
        xp = ws.get("l1_padded", (K1, H + 2 * pad, W + 2 * pad))
        _zero_border(xp, pad, H, W, rows_first=False)
        xp[:, pad:pad + H, pad:pad + W] = stack
        # with patch norms (normalize_codes / omp_tol): im2col, whose columns give the norms too;
        # flat buffers, so that every band's arrays are C-contiguous, the last, shorter band included
        buf = ws.get("l1_im2col", (len(pos) * K1 * rows * W,))
        cbuf = ws.get("l1_corr", (max(f.shape[0] for f in pfilt) * rows * W,))
        for y0 in range(0, H, rows):
            y1 = min(H, y0 + rows)
            n = (y1 - y0) * W
            X = buf[:len(pos) * K1 * n].reshape(len(pos) * K1, n)
            for i, (dy, dx) in enumerate(pos):
                X[i * K1:(i + 1) * K1].reshape(K1, y1 - y0, W)[:] = xp[:, y0 + dy:y1 + dy, dx:dx + W]
            off = 0
            for b in range(len(ks)):
                Xb = X[:nrows[b]]
                Kb = pfilt[b].shape[0]
                corr = np.matmul(pfilt[b], Xb, out=cbuf[:Kb * n].reshape(Kb, n))
                self._omp(b, corr, Xb, act, out[:, y0 * W:y1 * W], off)
                off += m * Kb
        return out.reshape(C1, H, W)

    def _layer_n(self, layer: int, m_in: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Map of layer ``layer`` (1..3) from its input map (C, h, w) (into ``out`` when given).

        When the OMP is the n <= 2 kernel (:meth:`_fast_layer1`), every map the layer below
        makes has at most 2 codes per bank and pixel: it is turned into code lists and
        correlated sparsely, as :meth:`transform` does, so both give the same features bit
        for bit. Other maps (or configurations): im2col and one matrix product.
        """
        ho, wo = self._sizes[layer + 1]
        C, h, w = m_in.shape
        bank = len(self.cfg.layer1_kernels) + layer - 1
        Kout = self._mult * self.filters_[bank].shape[0]
        if self._fast_layer1():
            lst = self._dense_to_lists(layer - 1, m_in)
            if lst is not None:
                return self._layer_from_lists(layer, lst, np.empty((Kout, ho, wo), np.float32) if out is None else out)
        k = self.cfg.kernels[layer - 1]
        s = self.cfg.strides[layer - 1]
        X = self._ws.get("im2col", (k * k * C, ho * wo))
        _im2col_strided(np.ascontiguousarray(m_in, dtype=np.float32), k, s, ho, wo, X)
        out = np.empty((Kout, ho * wo), np.float32) if out is None else out.reshape(Kout, ho * wo)
        self._encode(bank, X, out, 0)
        return out.reshape(Kout, ho, wo)

    def _list_stride(self, layer: int) -> int:
        """Code-list entries per pixel of layer ``layer``'s output (0-based): 2 per bank."""
        return 2 * (len(self.cfg.layer1_kernels) if layer == 0 else 1)

    def _list_buffers(self, layer: int, n_pixels: int):
        """The reused (channels, values) code-list buffers of layer ``layer``'s output (0-based)."""
        n = n_pixels * self._list_stride(layer)
        return self._ws.get(f"list_ch{layer}", (n,), np.int32), self._ws.get(f"list_val{layer}", (n,))

    def _layer_from_lists(self, layer: int, lists, out: np.ndarray | None):
        """Layer ``layer`` (1..3) from the code lists of the layer below: :func:`_sparse_correlate`,
        then the OMP into the map ``out``, or, with ``out=None``, into code lists of its own."""
        lst_ch, lst_val = lists
        bank = len(self.cfg.layer1_kernels) + layer - 1
        F = self.filters_[bank]
        cache = self.__dict__.setdefault("_ft_cache", {})  # per bank, until its filters change
        ft = cache.get(bank)
        if ft is None or ft[0] is not F:
            cache[bank] = ft = (F, np.ascontiguousarray(F.T), _omp_tables(self._grams[bank], _EPS32))
        ho, wo = self._sizes[layer + 1]
        corr = self._ws.get("corr", (F.shape[0], ho * wo))
        _sparse_correlate(lst_ch, lst_val, self._list_stride(layer - 1), self._sizes[layer][1], ft[1],
                          int(self.cfg.kernels[layer - 1]), int(self.cfg.strides[layer - 1]), ho, wo, corr)
        if out is None:
            res = self._list_buffers(layer, ho * wo)
            mode = small_omp_mode(self.cfg.n_nonzero, self._omp_args()[0])
            _omp_small_core(corr, ft[2], _omp_scratch(corr), int(self.cfg.n_nonzero), _NO_SCALE,
                            self._ws.get("unused", (1, 1)), 0, 0, mode, _EPS32, res[0], res[1], self._list_stride(layer), 0)
            return res
        Kout = self._mult * F.shape[0]
        out = out.reshape(Kout, ho * wo)
        self._omp(bank, corr, None, self._omp_args()[0], out, 0)
        return out.reshape(Kout, ho, wo)

    def _run_layer(self, layer: int, m_in: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        return self._layer0(m_in, out) if layer == 0 else self._layer_n(layer, m_in, out)

    def _check_maps(self, layer: int, maps: np.ndarray) -> np.ndarray:
        maps = np.asarray(maps)
        if not 0 <= layer <= 3:
            raise UsageError(f"Layer index must be 0..3, got {layer}.")
        want = self.map_shapes()[layer] if self.filters_ is not None else None
        if maps.ndim != 4 or (want is not None and tuple(maps.shape[1:]) != tuple(want)):
            what = "stacks (n, K1, H, W)" if layer == 0 else f"layer-{layer} maps (n, C, h, w)"
            raise DataError(f"Expected {what} of shape (n, {', '.join(map(str, want))}), got {maps.shape}.")
        if not all_finite(maps):
            raise DataError("The input maps contain NaN or infinite values.")
        return np.asarray(maps, dtype=np.float32)

    def _check_stacks(self, stacks: np.ndarray) -> np.ndarray:
        stacks = np.asarray(stacks)
        want = (self.cfg.k1, *self.input_shape)
        if stacks.ndim != 4 or tuple(stacks.shape[1:]) != want:
            raise DataError(f"Expected stacks of shape (n, {want[0]}, {want[1]}, {want[2]}) (K1 frames of "
                            f"{want[1]}x{want[2]}), got {stacks.shape}.")
        if len(stacks) == 0:
            raise DataError("No stacks given.")
        if not all_finite(stacks):
            raise DataError("The stacks contain NaN or infinite values.")
        return np.asarray(stacks, dtype=np.float32)

    def forward_from(self, layer: int, maps_in: np.ndarray, progress: bool = False) -> np.ndarray:
        """Features recomputed from layer ``layer`` on, from that layer's input.

        Parameters
        ----------
        layer : int
            0..3: 0 starts from the stacks, ``l`` from ``layer_outputs(...)[l - 1]``.
        maps_in : (n, C, h, w) array
            The stacks (layer 0) or the maps of layer ``layer - 1``.
        progress : bool
            Show a progress bar.

        Returns
        -------
        (n, F) float32
            The same features as :meth:`transform` of the stacks that made ``maps_in``.
        """
        self._check_fitted()
        maps_in = self._check_stacks(maps_in) if layer == 0 else self._check_maps(layer, maps_in)
        return self._forward(layer, maps_in, progress)

    def _forward(self, layer: int, maps_in: np.ndarray, progress: bool = False) -> np.ndarray:
        """:meth:`forward_from` on already checked float32 input."""
        feats = np.empty((len(maps_in), self.n_features_), np.float32)
        shapes = self.map_shapes()[1:]
        ws = self._ws
        # with the n <= 2 OMP every layer keeps its codes as lists and the next one correlates
        # them sparsely: no dense map below layer 4 and no im2col
        fused = self._fast_layer1()
        # a disabled tqdm still costs time to make: per-frame streaming calls skip it
        for i in (tqdm(range(len(maps_in)), desc="features", leave=False) if progress else range(len(maps_in))):
            m = maps_in[i]
            if fused:
                lists = self._layer0(m, lists=True) if layer == 0 else self._dense_to_lists(layer - 1, m)
                if lists is not None:
                    for li in range(max(layer, 1), 4):
                        lists = self._layer_from_lists(li, lists, feats[i].reshape(shapes[3]) if li == 3 else None)
                    continue
            for li in range(layer, 4):  # intermediate maps in reused buffers, the last one into feats
                dst = feats[i].reshape(shapes[li]) if li == 3 else ws.get(f"map{li}", shapes[li])
                m = self._run_layer(li, m, dst)
        return feats

    def _dense_to_lists(self, layer: int, m: np.ndarray):
        """Code lists of a dense output map of layer ``layer`` (0-based), or None when a pixel
        has more codes than that layer's OMP makes."""
        C, h, w = m.shape
        lst = self._list_buffers(layer, h * w)
        ok = _map_to_lists(np.ascontiguousarray(m, dtype=np.float32).reshape(C, h * w), self._list_stride(layer), *lst)
        return lst if ok else None

    def _fast_layer1(self) -> bool:
        """Layer 1 takes the row-product path of :func:`_layer1_codes` (no patch norms, n_nonzero <= 2)."""
        act, need_norm = self._omp_args()
        return not need_norm and small_omp_mode(self.cfg.n_nonzero, act) is not None

    def transform(self, stacks: np.ndarray, progress: bool = False, batch_size: int = 64) -> np.ndarray:
        """Features of K1-frame stacks.

        Parameters
        ----------
        stacks : (n, K1, H, W) array
            Stacks of frames in [0, 1] (finite).
        progress : bool
            Show a progress bar.
        batch_size : int
            Frames per progress update (frames are computed one at a time; memory stays at one
            frame's maps).

        Returns
        -------
        (n, F) float32
            The flattened layer-4 maps (channel, row, column order).

        Raises
        ------
        UsageError
            Before ``fit``.
        DataError
            On stacks of another shape, an empty batch, or non-finite values.
        """
        self._check_fitted()
        stacks = self._check_stacks(stacks)
        bs = max(1, int(batch_size))
        if not progress or len(stacks) <= bs:  # one batch (a streamed frame): no progress bar to make
            return self._forward(0, stacks, progress)
        feats = np.empty((len(stacks), self.n_features_), np.float32)
        with tqdm(total=len(stacks), desc="features", unit="frame", leave=False) as bar:
            for a in range(0, len(stacks), bs):
                b = min(len(stacks), a + bs)
                feats[a:b] = self._forward(0, stacks[a:b])
                bar.update(b - a)
        return feats

    def layer_outputs(self, stacks: np.ndarray, keep: Iterable[int] | None = None,
                      progress: bool = False) -> list[np.ndarray | None]:
        """Per-layer dense maps of the stacks.

        Parameters
        ----------
        stacks : (n, K1, H, W) array
            Stacks of frames in [0, 1].
        keep : iterable of int, optional
            Only these layers (0..3) are returned, the others are None.
        progress : bool
            Show a progress bar.

        Returns
        -------
        list of 4 (n, C, h, w) float32 arrays or None
            The outputs of layers 1-4.
        """
        self._check_fitted()
        stacks = self._check_stacks(stacks)
        keep = set(range(4)) if keep is None else {int(k) for k in keep}
        shapes = self.map_shapes()[1:]
        outs = [np.empty((len(stacks), *shapes[k]), np.float32) if k in keep else None for k in range(4)]
        last = max(keep) if keep else -1
        for i in tqdm(range(len(stacks)), desc="layer maps", disable=not progress, leave=False):
            m = stacks[i]
            for li in range(last + 1):
                m = self._run_layer(li, m)
                if outs[li] is not None:
                    outs[li][i] = m
        return outs

    # ------------------------------------------------------------------ training
    def fit(self, stacks: np.ndarray, progress: bool = True) -> ConvSparseExtractor:
        """Learn the dictionaries layer by layer by GSCNG (eq. 8-12) on patches of the training stacks.

        Parameters
        ----------
        stacks : (n, K1, H, W) array
            Training stacks in [0, 1].
        progress : bool
            Progress bars and one line per bank (atoms, epochs) on stderr.

        Returns
        -------
        ConvSparseExtractor
            self.

        Raises
        ------
        DataError
            On bad stacks, or when all training patches of a bank are zero.

        Notes
        -----
        Layer 1: each bank gets ``gscng.n_patches`` patches of the zero-padded stacks
        (:func:`_crop_padded`). Layers 2-4: the maps below are recomputed frame by frame with
        the banks learned so far and the patches are cut at random output positions
        (:func:`_crop_strided`), the patch count per stack drawn multinomially; the small maps
        of layers 2 and 3 are cached for the next layer.
        """
        stacks = self._check_stacks(stacks)
        cfg = self.cfg
        n = len(stacks)
        rng = np.random.default_rng(cfg.random_state)
        npatch = int(cfg.gscng.n_patches)
        self.gscng_ = []
        filters: list[np.ndarray] = []
        # layer 1: patches of the zero-padded stacks
        ks = list(cfg.layer1_kernels)
        pad = max(ks) // 2
        H, W = self.input_shape
        for b, k in enumerate(ks):
            fi = rng.integers(0, n, npatch)
            ys = rng.integers(0, H, npatch)
            xs = rng.integers(0, W, npatch)
            P = _crop_padded(stacks, fi, ys, xs, k, pad)
            filters.append(self._grow(P, b, f"layer 1 ({k}x{k})", progress))
        self._install(filters + [np.ones((1, 1), np.float32)] * 3)  # placeholders for layers 2-4
        # layers 2-4: patches of the maps below (recomputed frame by frame; the small maps are cached)
        cache: list[np.ndarray] | None = None
        for layer in (1, 2, 3):
            k, s = cfg.kernels[layer - 1], cfg.strides[layer - 1]
            counts = rng.multinomial(npatch, np.full(n, 1.0 / n))
            parts = []
            for i in tqdm(range(n), desc=f"layer {layer + 1} patches", disable=not progress, leave=False):
                m_in = self._layer0(stacks[i]) if layer == 1 else cache[i]
                if counts[i]:
                    parts.append(_crop_strided(m_in, rng, int(counts[i]), k, s))
            P = np.concatenate(parts, axis=0)
            bank = len(ks) + layer - 1
            filters[bank:] = [self._grow(P, bank, f"layer {layer + 1}", progress)]
            self._install(filters + [np.ones((1, 1), np.float32)] * (3 - layer))
            if layer < 3:
                new_cache = []
                for i in tqdm(range(n), desc=f"layer {layer + 1} maps", disable=not progress, leave=False):
                    m_in = self._layer0(stacks[i]) if layer == 1 else cache[i]
                    new_cache.append(self._layer_n(layer, m_in))
                cache = new_cache
        self._install(filters)
        return self

    def _grow(self, P: np.ndarray, bank: int, name: str, progress: bool) -> np.ndarray:
        if not np.any(np.abs(P).sum(axis=1) > 0):
            raise DataError(f"All training patches of {name} are zero; the training frames carry no signal.")
        gcfg = self.cfg.gscng
        nb = len(self.cfg.layer1_kernels)
        if bank >= nb:
            upd = {}
            if self.cfg.upper_max_nodes is not None:
                if len(self.cfg.upper_max_nodes) != 3:
                    raise UsageError("extractor.upper_max_nodes needs 3 values (layers 2-4).")
                upd["max_nodes"] = min(int(self.cfg.upper_max_nodes[bank - nb]), int(gcfg.max_nodes))
            if self.cfg.upper_nu is not None:
                upd["nu"] = float(self.cfg.upper_nu)
            gcfg = gcfg.model_copy(update=upd)
        g = GSCNG.from_config(gcfg, random_state=int(self.cfg.random_state) + bank)
        g.fit(P)
        self.gscng_.append(g)
        if progress:
            tqdm.write(f"{name}: {g.n_atoms_} atoms, {g.n_epochs_} epochs"
                       + ("" if g.converged_ else " (max_epochs reached)"), file=__import__("sys").stderr)
        return g.atoms_.astype(np.float32)

    # ------------------------------------------------------------------ persistence
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The filter banks as plain arrays (``filters_0``, ...), for ``.npz`` storage without pickle."""
        self._check_fitted()
        return {f"filters_{i}": f.copy() for i, f in enumerate(self.filters_)}

    def metadata(self) -> dict:
        """JSON-serialisable format, shapes, K2, complexity and configuration that go with ``to_arrays``."""
        self._check_fitted()
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "input_shape": list(self.input_shape),
            "k2": self.k2_,
            "filter_layers": self.filter_layers,
            "n_features": self.n_features_,
            "complexity": self.complexity(),
            "config": self.cfg.model_dump(mode="json"),
        }

    @classmethod
    def from_arrays(cls, cfg: ExtractorConfig | None, arrays: dict, meta: dict) -> ConvSparseExtractor:
        """Rebuild a fitted extractor from ``to_arrays()`` / ``metadata()`` (no code is run).

        Parameters
        ----------
        cfg : ExtractorConfig or None
            The configuration; None takes the stored one.
        arrays : dict
            ``filters_0`` ... as written by :meth:`to_arrays`.
        meta : dict
            As written by :meth:`metadata`.

        Returns
        -------
        ConvSparseExtractor
            With the filters exactly as stored (identical features).

        Raises
        ------
        ModelFileError
            When the file holds no extractor, another format version, or inconsistent or
            non-unit-norm filter banks.
        """
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise ModelFileError("The model file holds no sparsenav feature extractor.")
        if meta.get("format_version") != FORMAT_VERSION:
            raise ModelFileError(f"Feature extractor format version {meta.get('format_version')} is not "
                                 f"supported (this version reads {FORMAT_VERSION}).")
        if cfg is None:
            cfg = ExtractorConfig.model_validate(meta.get("config", {}))
        try:
            ext = cls(cfg, tuple(meta["input_shape"]))
            nbanks = len(ext.filter_layers)
            filters = [np.asarray(arrays[f"filters_{i}"], dtype=np.float32) for i in range(nbanks)]
        except (KeyError, TypeError, ValueError) as e:
            raise ModelFileError(f"The feature extractor in the model file is incomplete ({e}).") from None
        ks = ext._kernel_sizes
        nb = len(cfg.layer1_kernels)
        c_in = cfg.k1
        for i, f in enumerate(filters):
            if i == nb:
                c_in = ext._mult * sum(x.shape[0] for x in filters[:nb])
            elif i > nb:
                c_in = ext._mult * filters[i - 1].shape[0]
            d = ks[i] * ks[i] * c_in
            if f.ndim != 2 or f.shape[1] != d or f.shape[0] < 1:
                raise ModelFileError(f"Filter bank {i} in the model file has shape {f.shape}, expected (K, {d}).")
            if not np.all(np.isfinite(f)) or np.any(np.abs(np.linalg.norm(f, axis=1) - 1) > 1e-3):
                raise ModelFileError(f"Filter bank {i} in the model file is not a unit-norm dictionary.")
        ext._install(filters, normalize=False)  # stored exactly as saved: identical features
        return ext
