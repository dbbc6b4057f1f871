"""Orthogonal incremental extreme learning machine (paper section 3, eq. 1-4, 16-18).

A single-hidden-layer network ``o = sum_r beta_r phi(w_r^T x + b_r)`` (eq. 1) whose random
additive hidden nodes are added one at a time. Each new node's output vector h_r over the
training set is made orthogonal to the kept ones by Gram-Schmidt (eq. 16), dropped when
its orthogonal part is too small, given the output weight of eq. 17 and the residual is
updated by eq. 18. The loop stops after ``max_hidden`` candidate nodes (the paper's L_max
iterations) or as soon as the residual norm is <= ``e0`` (the paper's "≥" is a typo).
The kept columns satisfy ``H = Q R`` (Q orthonormal, R upper triangular); the output of
the orthogonal basis is ``Q C``, so the equivalent weights on the raw hidden outputs are
``beta = R^{-1} C`` (one triangular solve) and inference is one matrix product.

Choices the paper leaves open (documented for docs/decisions.md):

- Inputs and targets are standardised per column inside the estimator (a column with
  zero spread gets scale 1 and, for inputs, zero hidden weights so it cannot act at
  prediction time). Everything below is in standardised units.
- Hidden weights ``w ~ N(0, 1/N_active)`` over the ``N_active`` non-constant inputs and
  biases ``b ~ U(-1, 1)``: after standardisation a pre-activation has about unit variance,
  so sigmoid/tanh are not saturated even for 20,000-dimensional sparse features.
  Candidates are drawn in blocks of 64 from ``numpy.random.default_rng(random_state)``.
- Gram-Schmidt is "classical Gram-Schmidt applied twice" (CGS2, numerically as stable as
  modified GS and vectorised; one projection, :func:`sparsenav.models._elm_kernels.cgs2`):
  a block of 64 candidates is projected off the kept basis with two matrix products per
  pass, then each candidate off the nodes kept earlier in its block.
- A node is dropped when ``||v_r|| < eps * ||h_r||`` (eps relative to the node's own norm,
  so the rule does not depend on n or on the activation's range). At most n nodes can be
  kept (rank of H); the loop ends when n are kept.
- The residual norm that is reported and compared with ``e0`` is the RMS of the
  standardised residual, ``||E||_F / sqrt(n M)``: 1 for the mean predictor, unitless.
  ``residual_norms_[k]`` is its value after k kept nodes (index 0: no node).
- Activations (bounded, non-constant): ``sigmoid`` (default), ``tanh``, ``sin``, ``gaussian``
  (``exp(-a^2)``).

**A read-out that generalises** (the paper's eq. 17 interpolates: with as many nodes as
samples it fits the training set exactly). The output weights carry a ridge penalty:
for the first k kept nodes, ``beta = argmin ||Y - H_k beta||^2 / n + alpha ||beta||^2`` in
standardised units. With ``H = QR`` and ``C = Q^T Y`` (eq. 17's weights) this is
``beta = (R_k^T R_k + n alpha I)^{-1} R_k^T C_k``, computed from the SVD of the k x k block
``R_k``, so every (k, alpha) of a grid costs one small SVD per k and no pass over the data.
``alpha = 0`` is exactly eq. 17 (the least-squares prefix solution).

``alpha="auto"`` and ``n_nodes="auto"`` (the defaults) choose the penalty and the node
count **per output** by validation: ``fit(X, Y, groups=...)`` leaves one group out at a
time (one sequence, when the groups are sequences); without groups the rows are cut into
``cv`` contiguous blocks, never shuffled, since neighbouring rows of a time series are near
copies. The construction is re-run on each fold's training part (same seeded candidate
stream), the validation MSE of every (k, alpha) of the grids ``node_grid`` x ``alpha_grid``
is summed over the folds, each output takes its best pair, and the final model is built on
all rows with those choices (``n_nodes_``, ``alpha_``, ``validation_``).

``direct_link=True`` (a random-vector functional-link variant) offers the standardised input
columns themselves as the first candidate nodes (identity activation), before the random
ones: the same orthogonal construction, eq. 16-18, then starts from the linear least-squares
fit, and a node count of about the number of inputs is a ridge regression. A read-out of a
few physically meaningful inputs (the motion features) extrapolates linearly where sigmoid
nodes saturate (docs/decisions.md, "Direct links").

Layout (as scikit-learn's ``_omp.py``): the numeric core of eq. 16-18 (the CGS2
projection and the block-by-block construction) is in :mod:`sparsenav.models._elm_kernels`;
this module holds the estimator (standardisation, the candidate stream, the read-out and
its validation, storage).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import expit
from sklearn.base import BaseEstimator, RegressorMixin
from sklearn.utils.validation import check_is_fitted
from tqdm.auto import tqdm

from sparsenav.errors import ModelFileError, UsageError
from sparsenav.models._common import InputError, check_input, check_meta, require
from sparsenav.models._elm_kernels import add_block
from sparsenav.models.validation import validation_folds

__all__ = ["OrthogonalIncrementalELM", "ACTIVATIONS", "ALPHA_GRID"]

#: version of the stored ELM state (2: ridge penalties and per-output node counts)
ELM_FORMAT_VERSION = 2


def clone_params(est: OrthogonalIncrementalELM) -> OrthogonalIncrementalELM:
    """A new unfitted estimator with the same parameters."""
    return type(est)(**est.get_params())


def _gaussian(a: np.ndarray) -> np.ndarray:
    np.square(a, out=a)
    np.negative(a, out=a)
    return np.exp(a, out=a)


ACTIVATIONS = {
    "sigmoid": lambda a: expit(a, out=a),
    "tanh": lambda a: np.tanh(a, out=a),
    "sin": lambda a: np.sin(a, out=a),
    "gaussian": _gaussian,
}

_BLOCK = 64  # candidate nodes drawn and orthogonalised together
_ROW_CHUNK = 4096  # rows per matrix product at prediction time
#: default penalties tried by ``alpha="auto"`` (standardised units, per sample)
ALPHA_GRID = tuple(float(a) for a in np.logspace(-6, 1, 8))
_N_NODE_STEPS = 14  # node counts tried by ``n_nodes="auto"``: 0 and a geometric grid up to the kept nodes


class OrthogonalIncrementalELM(RegressorMixin, BaseEstimator):
    """Orthogonal incremental ELM regressor (eq. 1-4, 16-18), multi-output, with a validated ridge read-out.

    Parameters
    ----------
    max_hidden : int
        L_max: candidate random nodes offered (kept or dropped).
    e0 : float
        Stop once the RMS standardised residual is <= e0.
    eps : float
        A node is dropped when ``‖v‖ < eps · ‖h‖`` (its orthogonal part is too small).
    activation : {"sigmoid", "tanh", "sin", "gaussian"}
        φ of eq. 1 for the random nodes.
    alpha : float or "auto"
        Ridge penalty of the read-out (standardised units, per sample); 0 is eq. 17;
        "auto" chooses it per output by validation from ``alpha_grid``.
    n_nodes : int, None or "auto"
        Kept nodes the read-out uses (a prefix); None: all; "auto": per output by validation.
    cv : int
        Contiguous validation blocks when ``fit`` gets no groups.
    alpha_grid : sequence of float, optional
        Penalties tried by ``alpha="auto"`` (default :data:`ALPHA_GRID`).
    direct_link : bool
        Offer the standardised inputs themselves (identity activation) as the first candidates.
    random_state : int or None
        Seed of the candidate stream.
    progress : bool
        A tqdm bar on stderr.

    Attributes
    ----------
    n_hidden_ : int
        Kept nodes.
    n_linear_ : int
        Kept direct links (the first nodes).
    residual_norms_ : (n_hidden_ + 1,)
        RMS standardised residual after k kept nodes (index 0: no node).
    hidden_weights_ : (n_features, n_hidden_)
        w_r of eq. 1 (on standardised inputs); ``hidden_biases_`` (n_hidden_,) b_r.
    triangular_ : (n_hidden_, n_hidden_)
        R of ``H = Q R``.
    orthogonal_weights_ : (n_hidden_, n_outputs)
        Eq. 17's weights of the normalised orthogonal basis, ``C = Qᵀ Y``.
    output_weights_ : (K, n_outputs)
        β of eq. 1 on the raw hidden outputs (standardised targets): each output with its
        own node count ``n_nodes_`` and penalty ``alpha_`` (zero rows past its count).
    n_nodes_, alpha_ : (n_outputs,)
        The read-out's choices per output.
    validation_ : dict or None
        The validation grid and its MSE (nodes x alphas x outputs), when it ran.
    x_mean_, x_scale_, y_mean_, y_scale_ : arrays
        The standardisation.
    n_candidates_, n_dropped_ : int
        Candidates examined and dropped.
    """

    def __init__(
        self,
        max_hidden: int = 1000,
        e0: float = 1e-3,
        eps: float = 1e-6,
        activation: str = "sigmoid",
        alpha: float | str = "auto",
        n_nodes: int | str | None = "auto",
        cv: int = 5,
        alpha_grid: Any = None,
        direct_link: bool = False,
        random_state: int | None = 0,
        progress: bool = False,
    ):
        self.max_hidden = max_hidden
        self.e0 = e0
        self.eps = eps
        self.activation = activation
        self.alpha = alpha
        self.n_nodes = n_nodes
        self.cv = cv
        self.alpha_grid = alpha_grid
        self.direct_link = direct_link
        self.random_state = random_state
        self.progress = progress

    def __sklearn_tags__(self):
        tags = super().__sklearn_tags__()
        tags.target_tags.multi_output = True
        tags.target_tags.single_output = True
        return tags

    # ------------------------------------------------------------------ training
    def _check_params(self) -> None:
        if not isinstance(self.max_hidden, (int, np.integer)) or self.max_hidden < 1:
            raise UsageError(f"max_hidden must be a positive integer, got {self.max_hidden!r}.")
        if not (np.isfinite(self.e0) and self.e0 >= 0):
            raise UsageError(f"e0 must be a non-negative number, got {self.e0!r}.")
        if not (np.isfinite(self.eps) and self.eps > 0):
            raise UsageError(f"eps must be a positive number, got {self.eps!r}.")
        if self.activation not in ACTIVATIONS:
            raise UsageError(f"Unknown activation {self.activation!r}; choose one of {', '.join(ACTIVATIONS)}.")
        if not (self.alpha == "auto" or (isinstance(self.alpha, (int, float, np.floating, np.integer))
                                         and not isinstance(self.alpha, bool) and np.isfinite(self.alpha) and self.alpha >= 0)):
            raise UsageError(f"alpha must be a non-negative number or 'auto', got {self.alpha!r}.")
        if not (self.n_nodes is None or self.n_nodes == "auto"
                or (isinstance(self.n_nodes, (int, np.integer)) and not isinstance(self.n_nodes, bool) and self.n_nodes >= 0)):
            raise UsageError(f"n_nodes must be a non-negative integer, None (all kept nodes) or 'auto', got {self.n_nodes!r}.")
        if not isinstance(self.direct_link, (bool, np.bool_)):
            raise UsageError(f"direct_link must be True or False, got {self.direct_link!r}.")
        if not isinstance(self.cv, (int, np.integer)) or self.cv < 2:
            raise UsageError(f"cv must be an integer of at least 2 (contiguous validation blocks), got {self.cv!r}.")
        if self.alpha_grid is not None:
            g = np.asarray(self.alpha_grid, float).ravel()
            if g.size == 0 or not np.all(np.isfinite(g)) or np.any(g < 0):
                raise UsageError("alpha_grid must hold non-negative numbers.")

    @property
    def _auto(self) -> bool:
        return self.alpha == "auto" or self.n_nodes == "auto"

    def fit(self, X: Any, Y: Any, groups: Any = None, sample_weight: Any = None,
            column_weights: Any = None) -> OrthogonalIncrementalELM:
        """Build the hidden layer (eq. 16-18) and choose the read-out.

        Parameters
        ----------
        X : (n, n_features) array
            Inputs.
        Y : (n,) or (n, m) array
            Targets.
        groups : (n,) array, optional
            One label per row (e.g. its sequence); validation leaves one group out at a time.
            Without groups (or with one group): ``cv`` contiguous blocks of rows, never shuffled.
        sample_weight : (n,) array, optional
            Per-row weights of the least squares and of the validation errors.
        column_weights : (n_features,) array, optional
            Per input column, a factor applied after standardisation, so a block of columns can
            be given more or less of the hidden nodes' pre-activation variance (0 switches a
            column off); default 1.

        Returns
        -------
        OrthogonalIncrementalELM
            self.

        Notes
        -----
        Nodes are added until ``max_hidden`` candidates or residual <= ``e0``. With "auto"
        choices the construction is re-run on each fold's training rows (same seeded candidate
        stream), the validation error of every (node count, penalty) of the grids is summed over
        the folds, each output takes its best pair, and the final model is built on all rows.
        Too few rows to validate: all nodes with penalty 1e-3.
        """
        self._check_params()
        X, Y = check_input(self, X, Y, reset=True, multi_output=True, y_numeric=True, dtype=(np.float64, np.float32))
        n = X.shape[0]
        self._y_shape = Y.shape[1:]
        Y2 = np.asarray(Y, dtype=np.float64).reshape(n, -1)
        m_out = Y2.shape[1]
        sw = None
        if sample_weight is not None:
            sw = np.asarray(sample_weight, float).ravel()
            if sw.shape != (n,) or not np.all(np.isfinite(sw)) or np.any(sw < 0) or not sw.sum() > 0:
                raise InputError(f"sample_weight must hold {n} non-negative finite weights, not all zero.")
        cw = None
        if column_weights is not None:
            cw = np.asarray(column_weights, float).ravel()
            if cw.shape != (X.shape[1],) or not np.all(np.isfinite(cw)) or np.any(cw < 0):
                raise InputError(f"column_weights must hold {X.shape[1]} non-negative finite factors.")
        folds = None
        if self._auto:
            folds = validation_folds(n, groups, self.cv)
        self._construct(X, Y2, sw, cw)
        a_grid = self._alpha_candidates()
        k_all = self.n_hidden_
        if folds:
            k_grid = self._node_candidates(k_all)
            sse = np.zeros((len(k_grid), len(a_grid), m_out))
            for tr, va in folds:
                sub = clone_params(self)
                sub._construct(X[tr], Y2[tr], None if sw is None else sw[tr], cw)
                sse += sub._grid_sse(X[va], Y2[va], k_grid, a_grid, self.y_scale_, None if sw is None else sw[va])
            best = sse.reshape(-1, m_out).argmin(axis=0)
            ki, ai = np.unravel_index(best, sse.shape[:2])
            nodes = [min(int(k_grid[i]), k_all) for i in ki]
            alphas = [float(a_grid[j]) for j in ai]
            self.validation_ = {"n_folds": len(folds), "node_grid": [int(k) for k in k_grid],
                                "alpha_grid": [float(a) for a in a_grid],
                                "mse": (sse / (n if sw is None else sw.sum())).tolist()}  # (nodes, alphas, outputs), standardised units
        else:
            self.validation_ = None
            nodes, alphas = [], []
        fixed_k = k_all if self.n_nodes in (None, "auto") else min(int(self.n_nodes), k_all)
        fixed_a = 0.0 if self.alpha == "auto" else float(self.alpha)
        if self.n_nodes != "auto" or not folds:
            nodes = [fixed_k] * m_out
        if self.alpha != "auto" or not folds:
            alphas = [fixed_a if self.alpha != "auto" else 0.0] * m_out
        if self._auto and not folds:
            # too few rows to validate: fall back to a mild penalty on all nodes
            alphas = [fixed_a if self.alpha != "auto" else 1e-3] * m_out
        self.n_nodes_ = np.asarray(nodes, int)
        self.alpha_ = np.asarray(alphas, float)
        self.output_weights_ = self._combined_weights()
        return self

    def _alpha_candidates(self) -> np.ndarray:
        if self.alpha != "auto":
            return np.array([float(self.alpha)])
        return np.asarray(self.alpha_grid if self.alpha_grid is not None else ALPHA_GRID, float).ravel()

    def _node_candidates(self, k_all: int) -> np.ndarray:
        if self.n_nodes != "auto":
            k = k_all if self.n_nodes is None else min(int(self.n_nodes), k_all)
            return np.array([k])
        if k_all == 0:
            return np.array([0])
        g = np.round(np.geomspace(1, k_all, _N_NODE_STEPS)).astype(int)
        lin = [self.n_linear_] if 0 < getattr(self, "n_linear_", 0) <= k_all else []  # the direct links alone: ridge
        return np.unique(np.concatenate([[0], g, lin])).astype(int)

    def _construct(self, X: np.ndarray, Y2: np.ndarray, sw: np.ndarray | None = None,
                   cw: np.ndarray | None = None) -> None:
        """The incremental orthogonal construction (eq. 16-18) on X, Y2, standardised here.

        Parameters
        ----------
        X : (n, n_features) array
            Inputs (standardised per column; a column with zero spread, or weight 0, is off).
        Y2 : (n, m) array
            Targets (standardised per column).
        sw : (n,) array, optional
            Row weights of the least squares (rows scaled by ``sqrt(sw)``).
        cw : (n_features,) array, optional
            Factors on the standardised columns.

        Notes
        -----
        Candidates come in blocks of 64 (:data:`_BLOCK`): ``w ~ N(0, 1/Σ gain²)`` over the
        active inputs, ``b ~ U(-1, 1)``; each block goes through
        :func:`sparsenav.models._elm_kernels.add_block`. Sets the fitted attributes with all
        kept nodes and no penalty (eq. 17).
        """
        n, n_feat = X.shape
        m_out = Y2.shape[1]
        wn = np.ones(n) / n if sw is None else sw / sw.sum()  # normalised row weights
        self.x_mean_ = wn @ X.astype(np.float64, copy=False)
        Xs = np.subtract(X, self.x_mean_, dtype=np.float64)
        x_std = np.sqrt(wn @ (Xs * Xs))
        active = x_std > 1e-12 * np.maximum(1.0, np.abs(self.x_mean_))
        if cw is not None:
            active &= cw > 0
        gain = np.ones(n_feat) if cw is None else np.where(cw > 0, cw, 1.0)
        self.x_scale_ = np.where(active, x_std / gain, 1.0)  # standardised column times its weight
        Xs *= 1.0 / self.x_scale_
        Xs[:, ~active] = 0.0
        self.y_mean_ = wn @ Y2
        y_std = np.sqrt(wn @ (Y2 - self.y_mean_) ** 2)
        self.y_scale_ = np.where(y_std > 1e-12 * np.maximum(1.0, np.abs(self.y_mean_)), y_std, 1.0)
        rw = np.ones(n) if sw is None else np.sqrt(sw)  # row factors of the weighted least squares
        n_eff = float(n if sw is None else sw.sum())  # a row of weight 2 counts as two rows
        E = (Y2 - self.y_mean_) / self.y_scale_ * rw[:, None]  # residual, eq. 18 starts from Y
        act = ACTIVATIONS[self.activation]
        w_scale = 1.0 / np.sqrt(max(float(np.sum(gain[active] ** 2)), 1e-12)) if active.any() else 1.0
        rng = np.random.default_rng(self.random_state)

        L = int(self.max_hidden)
        lin_cols = np.flatnonzero(active) if self.direct_link else np.zeros(0, int)
        cap = min(n, L + len(lin_cols))
        Q = np.empty((n, cap))
        R = np.zeros((cap, cap))
        C = np.zeros((cap, m_out))
        norm_scale = 1.0 / np.sqrt(n_eff * m_out)
        res = [float(np.linalg.norm(E)) * norm_scale]
        kept_w: list[np.ndarray] = []
        kept_b: list[np.ndarray] = []
        r = 0
        n_cand = 0
        n_linear = 0
        done = res[0] <= self.e0
        bar = tqdm(total=L, desc="OI-ELM nodes", unit="node", disable=not self.progress, leave=False)
        try:
            blocks = [(None, 0)] if len(lin_cols) else []  # the direct links first, then random blocks
            blocks += [(start, min(_BLOCK, L - start)) for start in range(0, L, _BLOCK)]
            for start, bsz in blocks:
                if done:
                    break
                if start is None:  # direct links: the standardised (weighted) input columns themselves
                    bsz = len(lin_cols)
                    Wb = np.zeros((n_feat, bsz))
                    Wb[lin_cols, np.arange(bsz)] = 1.0
                    bb = np.zeros(bsz)
                    Hb = Xs @ Wb
                else:
                    Wb = rng.standard_normal((n_feat, bsz)) * w_scale
                    Wb[~active] = 0.0
                    bb = rng.uniform(-1.0, 1.0, bsz)
                    Hb = act(Xs @ Wb + bb)  # (n, bsz) raw hidden outputs h_r
                if sw is not None:
                    Hb *= rw[:, None]
                keep_j, r, seen, done = add_block(Hb, Q, R, C, E, r, res, eps=self.eps, e0=self.e0, cap=cap,
                                                  norm_scale=norm_scale)
                n_cand += seen
                if keep_j:
                    kept_w.append(Wb[:, keep_j])
                    kept_b.append(bb[keep_j])
                    if start is None:
                        n_linear = len(keep_j)
                if start is not None:
                    bar.update(seen)
        finally:
            bar.close()

        self.n_features_in_ = n_feat
        self.n_linear_ = n_linear
        self.n_hidden_ = r
        self.n_candidates_ = n_cand
        self.n_dropped_ = n_cand - r
        self.hidden_weights_ = np.concatenate(kept_w, axis=1) if kept_w else np.zeros((n_feat, 0))
        self.hidden_biases_ = np.concatenate(kept_b) if kept_b else np.zeros(0)
        self.triangular_ = R[:r, :r].copy()
        self.orthogonal_weights_ = C[:r].copy()
        self.residual_norms_ = np.asarray(res)
        self._n_train = n_eff
        self.n_nodes_ = np.full(m_out, r, int)
        self.alpha_ = np.zeros(m_out)
        self.output_weights_ = self._equivalent(r)

    def _grid_sse(self, Xv: np.ndarray, Yv: np.ndarray, k_grid: np.ndarray, a_grid: np.ndarray,
                  unit: np.ndarray, wv: np.ndarray | None = None) -> np.ndarray:
        """Validation sum of squared errors ``(len(k_grid), len(a_grid), m)`` in units of ``unit``.

        For k nodes and penalty α the weights are ``V diag(s / (s² + n α)) Uᵀ C_k`` from the SVD
        ``R_k = U diag(s) Vᵀ`` of the leading k x k block of R: one small SVD per k, no pass over
        the training data. Rows weighted by ``wv``.
        """
        k_all = self.n_hidden_
        H = self.hidden_outputs(Xv) if k_all else np.zeros((len(Xv), 0))
        m_out = Yv.shape[1]
        wv = np.ones(len(Xv)) if wv is None else wv
        out = np.zeros((len(k_grid), len(a_grid), m_out))
        for i, k in enumerate(k_grid):
            k = min(int(k), k_all)
            if k == 0:
                P = np.zeros((len(Xv), m_out))
                out[i] = (wv @ ((P * self.y_scale_ + self.y_mean_ - Yv) / unit) ** 2)[None]
                continue
            U, sv, Vt = np.linalg.svd(self.triangular_[:k, :k])
            UC = U.T @ self.orthogonal_weights_[:k]
            A = H[:, :k] @ Vt.T
            for j, a in enumerate(a_grid):
                d = sv / (sv ** 2 + self._n_train * a)
                P = A @ (d[:, None] * UC)
                out[i, j] = wv @ ((P * self.y_scale_ + self.y_mean_ - Yv) / unit) ** 2
        return out

    def _ridge(self, k: int, alpha: float) -> np.ndarray:
        """Output weights ``(k, m)`` of the first k nodes with penalty alpha (eq. 17 when 0).

        ``beta = argmin ‖Y - H_k beta‖² / n + alpha ‖beta‖²`` = ``(R_kᵀ R_k + n alpha I)⁻¹ R_kᵀ C_k``,
        from the SVD of R_k; alpha = 0 is the triangular solve ``R_k beta = C_k``.
        """
        if k == 0:
            return np.zeros((0, self.orthogonal_weights_.shape[1]))
        if alpha == 0:
            return solve_triangular(self.triangular_[:k, :k], self.orthogonal_weights_[:k], lower=False)
        U, sv, Vt = np.linalg.svd(self.triangular_[:k, :k])
        d = sv / (sv ** 2 + self._n_train * alpha)
        return Vt.T @ (d[:, None] * (U.T @ self.orthogonal_weights_[:k]))

    def _combined_weights(self, n_nodes: int | None = None) -> np.ndarray:
        """``(K, m)`` weights on the first K hidden outputs: output j with its own node count and
        penalty (zero rows past its count); ``n_nodes`` forces one count for every output."""
        m_out = self.orthogonal_weights_.shape[1]
        counts = self.n_nodes_ if n_nodes is None else np.full(m_out, n_nodes, int)
        K = int(counts.max()) if len(counts) else 0
        B = np.zeros((K, m_out))
        cache: dict[tuple[int, float], np.ndarray] = {}
        for j in range(m_out):
            key = (int(counts[j]), float(self.alpha_[j]))
            if key not in cache:
                cache[key] = self._ridge(*key)
            B[: key[0], j] = cache[key][:, j]
        return B

    def set_choices(self, n_nodes: Any, alpha: Any) -> OrthogonalIncrementalELM:
        """Use the given node count and penalty per output and recompute the weights.

        Parameters
        ----------
        n_nodes : int or (m,) array
            Node counts (cut to the kept nodes), e.g. another fit's ``n_nodes_``.
        alpha : float or (m,) array
            Penalties, e.g. another fit's ``alpha_``.

        Returns
        -------
        OrthogonalIncrementalELM
            self.
        """
        check_is_fitted(self, "output_weights_")
        m_out = self.orthogonal_weights_.shape[1]
        k = np.minimum(np.broadcast_to(np.asarray(n_nodes, int), (m_out,)), self.n_hidden_)
        a = np.broadcast_to(np.asarray(alpha, float), (m_out,))
        if np.any(k < 0) or np.any(~np.isfinite(a)) or np.any(a < 0):
            raise UsageError("set_choices needs non-negative node counts and penalties.")
        self.n_nodes_, self.alpha_ = k.copy(), a.copy()
        self.output_weights_ = self._combined_weights()
        return self

    # ------------------------------------------------------------------ inference
    def equivalent_weights(self, n_nodes: int | None = None) -> np.ndarray:
        """Output weights β (eq. 1) on the raw hidden outputs.

        Parameters
        ----------
        n_nodes : int, optional
            None: the fitted weights; else those of the first ``n_nodes`` kept nodes, each output
            with its penalty ``alpha_``.

        Returns
        -------
        (K, m) array
            A caller predicting often with the same prefixes can keep them and use
            :meth:`predict_prefixes`.
        """
        check_is_fitted(self, "output_weights_")
        if n_nodes is None:
            return self.output_weights_
        return self._combined_weights(self._n_nodes(n_nodes))

    def predict_prefixes(self, X: Any, betas: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """:meth:`predict` for several node counts at once; the hidden outputs are computed once.

        Parameters
        ----------
        X : (n, n_features) array
            Inputs.
        betas : dict
            ``{k: beta_k}`` with ``beta_k`` from :meth:`equivalent_weights`.

        Returns
        -------
        dict
            ``{k: predictions}``.
        """
        check_is_fitted(self, "output_weights_")
        if not betas:
            return {}
        ks = [self._n_nodes(k) for k in betas]
        for k, b in zip(ks, betas.values()):
            if np.shape(b)[0] != k:
                raise UsageError(f"The output weights for {k} nodes have {np.shape(b)[0]} rows.")
        H = self.hidden_outputs(X, max(ks))
        return {k: self._unscale(H[:, :k] @ b) for k, b in zip(ks, betas.values())}

    def _equivalent(self, k: int) -> np.ndarray:
        """Least-squares weights of the first k nodes: the leading k-block of ``R beta = C``."""
        if k == 0:
            return np.zeros((0, self.orthogonal_weights_.shape[1]))
        return solve_triangular(self.triangular_[:k, :k], self.orthogonal_weights_[:k], lower=False)

    def _n_nodes(self, n_nodes: int | None) -> int:
        if n_nodes is None:
            return self.n_hidden_
        k = int(n_nodes)
        if k < 0 or k > self.n_hidden_:
            raise UsageError(f"n_nodes must be between 0 and {self.n_hidden_} (the kept hidden nodes), got {n_nodes}.")
        return k

    def hidden_outputs(self, X: Any, n_nodes: int | None = None) -> np.ndarray:
        """Raw hidden-layer outputs H (eq. 2) of the first ``n_nodes`` kept nodes.

        Parameters
        ----------
        X : (n, n_features) array
            Inputs (standardised with the training statistics, as in ``fit``).
        n_nodes : int, optional
            Default: all kept nodes.

        Returns
        -------
        (n, k) float64
            The direct links (identity) first, then φ(wᵀx + b) of the random nodes.
        """
        check_is_fitted(self, "hidden_weights_")
        k = self._n_nodes(n_nodes)
        X = check_input(self, X, reset=False, dtype=(np.float64, np.float32))
        act = ACTIVATIONS[self.activation]
        W = self.hidden_weights_[:, :k]
        inv_scale = 1.0 / self.x_scale_
        lin = min(int(getattr(self, "n_linear_", 0)), k)  # the first nodes are direct links (no activation)
        out = np.empty((X.shape[0], k))
        for a in range(0, X.shape[0], _ROW_CHUNK):
            Xs = np.subtract(X[a:a + _ROW_CHUNK], self.x_mean_, dtype=np.float64)
            Xs *= inv_scale  # the same arithmetic as in fit
            P = Xs @ W + self.hidden_biases_[:k]
            if lin < k:
                P[:, lin:] = act(P[:, lin:])
            out[a:a + _ROW_CHUNK] = P
        return out

    def _unscale(self, Ys: np.ndarray) -> np.ndarray:
        Y = Ys * self.y_scale_ + self.y_mean_
        return Y.reshape((Y.shape[0],) + self._y_shape)

    def predict(self, X: Any, n_nodes: int | None = None) -> np.ndarray:
        """Eq. 1: ``H β``, in the targets' units.

        Parameters
        ----------
        X : (n, n_features) array
            Inputs.
        n_nodes : int, optional
            None: the fitted read-out (each output with its own node count and penalty); else
            the first ``n_nodes`` kept nodes for every output.

        Returns
        -------
        (n,) or (n, m) array
            Predictions, in the shape of the training targets.
        """
        check_is_fitted(self, "output_weights_")
        beta = self.output_weights_ if n_nodes is None else self._combined_weights(self._n_nodes(n_nodes))
        H = self.hidden_outputs(X, beta.shape[0])
        return self._unscale(H @ beta)

    def holdout_curve(self, X_val: Any, Y_val: Any, per_output: bool = False) -> np.ndarray:
        """Held-out mean square error for every node count k = 0..n_hidden_.

        Parameters
        ----------
        X_val, Y_val : arrays
            Held-out inputs and targets.
        per_output : bool
            Return the error per output, in the targets' own units.

        Returns
        -------
        (n_hidden_ + 1,) or (n_hidden_ + 1, m) array
            Default: the MSE of the standardised targets averaged over the outputs (1 ≈ the
            training-mean predictor).

        Notes
        -----
        Each output uses its penalty ``alpha_``; without a penalty the prefix solutions come
        from ``H R⁻¹`` at once (the solution of k nodes is the leading k-block of the
        triangular system).
        """
        check_is_fitted(self, "output_weights_")
        Yv = np.asarray(Y_val, dtype=np.float64)
        H = self.hidden_outputs(X_val)
        if Yv.shape[0] != H.shape[0]:
            raise InputError(f"X_val has {H.shape[0]} rows but Y_val has {Yv.shape[0]}.")
        Yv = Yv.reshape(Yv.shape[0], -1)
        if Yv.shape[1] != self.y_mean_.shape[0] or not np.all(np.isfinite(Yv)):
            raise InputError(f"Y_val must be finite with {self.y_mean_.shape[0]} output column(s).")
        Ys = (Yv - self.y_mean_) / self.y_scale_
        k_all, m_out = self.n_hidden_, Ys.shape[1]
        sse = np.zeros((k_all + 1, m_out))
        sse[0] = (Ys ** 2).sum(axis=0)
        if k_all and np.all(self.alpha_ == 0):
            G = solve_triangular(self.triangular_, H.T, trans="T", lower=False).T  # H R^{-1}
            C = self.orthogonal_weights_
            step = max(1, 2_000_000 // (k_all * m_out))
            for a in range(0, G.shape[0], step):
                P = np.cumsum(G[a:a + step, :, None] * C[None], axis=1)  # prefix predictions
                sse[1:] += ((Ys[a:a + step, None, :] - P) ** 2).sum(axis=0)
        elif k_all:
            for k in range(1, k_all + 1):
                B = self._combined_weights(k)
                sse[k] = ((Ys - H[:, :k] @ B) ** 2).sum(axis=0)
        mse = sse / max(Ys.shape[0], 1)
        if per_output:
            return mse * self.y_scale_ ** 2
        return mse.mean(axis=1)

    def truncate(self, n_nodes: int) -> OrthogonalIncrementalELM:
        """A fitted copy that keeps only the first ``n_nodes`` nodes, every output using them with its penalty ``alpha_``."""
        check_is_fitted(self, "output_weights_")
        k = self._n_nodes(n_nodes)
        arrays, meta = self.to_arrays(), self.metadata()
        for name in ("hidden_weights",):
            arrays[name] = arrays[name][:, :k]
        for name in ("hidden_biases", "orthogonal_weights"):
            arrays[name] = arrays[name][:k]
        arrays["triangular"] = arrays["triangular"][:k, :k]
        arrays["residual_norms"] = arrays["residual_norms"][:k + 1]
        arrays["n_nodes"] = np.full_like(arrays["n_nodes"], k)
        arrays["output_weights"] = self._combined_weights(k)
        return type(self).from_arrays(arrays, meta)

    # ------------------------------------------------------------------ storage
    _ARRAYS = ("x_mean", "x_scale", "y_mean", "y_scale", "hidden_weights", "hidden_biases",
               "triangular", "orthogonal_weights", "residual_norms", "n_nodes", "alpha", "output_weights")

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The learned state as plain numpy arrays (for ``.npz`` storage without pickle)."""
        check_is_fitted(self, "output_weights_")
        return {name: np.array(getattr(self, name + "_")) for name in self._ARRAYS}

    def metadata(self) -> dict[str, Any]:
        """JSON-serialisable parameters and shapes that go with ``to_arrays``."""
        check_is_fitted(self, "output_weights_")
        params = {k: v for k, v in self.get_params().items() if k != "progress"}
        if params.get("alpha_grid") is not None:
            params["alpha_grid"] = [float(a) for a in np.asarray(params["alpha_grid"], float).ravel()]
        return {
            "estimator": type(self).__name__,
            "estimator_version": ELM_FORMAT_VERSION,
            "params": params,
            "y_shape": list(self._y_shape),
            "n_features_in": int(self.n_features_in_),
            "n_candidates": int(self.n_candidates_),
            "n_train": float(self._n_train),
            "n_linear": int(self.n_linear_),
            "validation": self.validation_,
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> OrthogonalIncrementalELM:
        """Rebuild a fitted estimator from ``to_arrays()`` / ``metadata()`` (runs no code).

        Parameters
        ----------
        arrays : dict
            As written by :meth:`to_arrays`.
        meta : dict
            As written by :meth:`metadata`.

        Returns
        -------
        OrthogonalIncrementalELM
            The stored output weights are used as they are (recomputing them under another BLAS
            thread count can differ in the last bit).

        Raises
        ------
        ModelFileError
            When the state is of another estimator or version, incomplete or inconsistent.
        """
        check_meta(meta, cls.__name__, ELM_FORMAT_VERSION)
        require(arrays, list(cls._ARRAYS), cls.__name__)
        try:
            est = cls(**meta["params"])
            est._check_params()
            for name in cls._ARRAYS:
                setattr(est, name + "_", np.asarray(arrays[name], dtype=np.float64))
            est.n_nodes_ = np.asarray(arrays["n_nodes"]).astype(int)
            k = est.hidden_biases_.shape[0]
            nf = int(meta["n_features_in"])
            m = est.y_mean_.shape[0]
            ok = (est.hidden_weights_.shape == (nf, k) and est.triangular_.shape == (k, k)
                  and est.orthogonal_weights_.shape == (k, m) and est.x_mean_.shape == (nf,)
                  and est.residual_norms_.shape == (k + 1,) and int(np.prod(meta["y_shape"])) == m
                  and est.n_nodes_.shape == (m,) and est.alpha_.shape == (m,)
                  and np.all((est.n_nodes_ >= 0) & (est.n_nodes_ <= k)) and np.all(est.alpha_ >= 0)
                  and est.output_weights_.shape == (int(est.n_nodes_.max()) if m else 0, m))
            if not ok:
                raise ModelFileError(f"The stored {cls.__name__} has inconsistent array shapes.")
            est._y_shape = tuple(int(s) for s in meta["y_shape"])
            est.n_features_in_ = nf
            est.n_hidden_ = k
            est.n_candidates_ = int(meta.get("n_candidates", k))
            est.n_dropped_ = est.n_candidates_ - k
            est._n_train = float(meta["n_train"])
            est.n_linear_ = int(meta.get("n_linear", 0))
            est.validation_ = meta.get("validation")
            # the stored output weights are used as they are: recomputing them (an SVD per node count)
            # under another BLAS thread count can differ in the last bit
        except (KeyError, TypeError, ValueError, UsageError) as e:
            raise ModelFileError(f"The stored {cls.__name__} is damaged ({e}).") from None
        return est
