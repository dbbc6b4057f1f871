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
  modified GS and vectorised): a block of 64 candidates is projected off the kept basis
  with two matrix products, then each candidate off the nodes kept earlier in its block.
- A node is dropped when ``||v_r|| < eps * ||h_r||`` (eps relative to the node's own norm,
  so the rule does not depend on n or on the activation's range). At most n nodes can be
  kept (rank of H); the loop ends when n are kept.
- The residual norm that is reported and compared with ``e0`` is the RMS of the
  standardised residual, ``||E||_F / sqrt(n M)``: 1 for the mean predictor, unitless.
  ``residual_norms_[k]`` is its value after k kept nodes (index 0: no node).
- Activations (bounded, non-constant): ``sigmoid`` (default), ``tanh``, ``sin``, ``gaussian``
  (``exp(-a^2)``).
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
from sparsenav.models._common import FORMAT_VERSION, InputError, check_input, check_meta, require

__all__ = ["OrthogonalIncrementalELM", "ACTIVATIONS"]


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


class OrthogonalIncrementalELM(RegressorMixin, BaseEstimator):
    """Orthogonal incremental ELM regressor (eq. 1-4, 16-18), multi-output.

    Parameters: ``max_hidden`` (L_max, candidate nodes), ``e0`` (stop when the RMS
    standardised residual is <= e0), ``eps`` (relative norm below which a node is
    dropped), ``activation``, ``random_state``, ``progress`` (tqdm bar on stderr).

    Learned: ``n_hidden_`` (kept nodes), ``residual_norms_`` (n_hidden_+1,),
    ``hidden_weights_`` (n_features, n_hidden_), ``hidden_biases_``, ``output_weights_``
    (equivalent weights on the raw hidden outputs, standardised targets),
    ``orthogonal_weights_`` (eq. 17 weights of the normalised orthogonal basis),
    ``triangular_`` (R of H = QR), ``x_mean_``, ``x_scale_``, ``y_mean_``, ``y_scale_``,
    ``n_candidates_``, ``n_dropped_``.
    """

    def __init__(
        self,
        max_hidden: int = 1000,
        e0: float = 1e-3,
        eps: float = 1e-6,
        activation: str = "sigmoid",
        random_state: int | None = 0,
        progress: bool = False,
    ):
        self.max_hidden = max_hidden
        self.e0 = e0
        self.eps = eps
        self.activation = activation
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

    def fit(self, X: Any, Y: Any) -> "OrthogonalIncrementalELM":
        """Add hidden nodes one by one (eq. 16-18) until ``max_hidden`` or residual <= ``e0``."""
        self._check_params()
        X, Y = check_input(self, X, Y, reset=True, multi_output=True, y_numeric=True, dtype=(np.float64, np.float32))
        n, n_feat = X.shape
        self._y_shape = Y.shape[1:]
        Y2 = np.asarray(Y, dtype=np.float64).reshape(n, -1)
        m_out = Y2.shape[1]

        self.x_mean_ = X.mean(axis=0, dtype=np.float64)
        Xs = np.subtract(X, self.x_mean_, dtype=np.float64)
        x_std = np.sqrt(np.einsum("ij,ij->j", Xs, Xs) / n)
        active = x_std > 1e-12 * np.maximum(1.0, np.abs(self.x_mean_))
        self.x_scale_ = np.where(active, x_std, 1.0)
        Xs *= 1.0 / self.x_scale_
        Xs[:, ~active] = 0.0
        self.y_mean_ = Y2.mean(axis=0)
        y_std = Y2.std(axis=0)
        self.y_scale_ = np.where(y_std > 1e-12 * np.maximum(1.0, np.abs(self.y_mean_)), y_std, 1.0)
        E = (Y2 - self.y_mean_) / self.y_scale_  # residual, eq. 18 starts from Y
        act = ACTIVATIONS[self.activation]
        w_scale = 1.0 / np.sqrt(max(int(active.sum()), 1))
        rng = np.random.default_rng(self.random_state)

        L = int(self.max_hidden)
        cap = min(n, L)
        Q = np.empty((n, cap))
        R = np.zeros((cap, cap))
        C = np.zeros((cap, m_out))
        norm_scale = 1.0 / np.sqrt(n * m_out)
        res = [float(np.linalg.norm(E)) * norm_scale]
        kept_w: list[np.ndarray] = []
        kept_b: list[np.ndarray] = []
        r = 0
        n_cand = 0
        done = res[0] <= self.e0
        bar = tqdm(total=L, desc="OI-ELM nodes", unit="node", disable=not self.progress, leave=False)
        try:
            for start in range(0, L, _BLOCK):
                if done:
                    break
                bsz = min(_BLOCK, L - start)
                Wb = rng.standard_normal((n_feat, bsz)) * w_scale
                Wb[~active] = 0.0
                bb = rng.uniform(-1.0, 1.0, bsz)
                Hb = act(Xs @ Wb + bb)  # (n, bsz) raw hidden outputs h_r
                hn = np.linalg.norm(Hb, axis=0)
                r0 = r
                if r0 > 0:  # eq. 16 against the kept basis, twice (CGS2)
                    Qk = Q[:, :r0]
                    S = Qk.T @ Hb
                    V = Hb - Qk @ S
                    S2 = Qk.T @ V
                    V -= Qk @ S2
                    S += S2
                else:
                    V = Hb
                    S = np.zeros((0, bsz))
                keep_j = []
                for j in range(bsz):
                    n_cand += 1
                    v = V[:, j]
                    if r > r0:  # eq. 16 against the nodes kept earlier in this block
                        Qn = Q[:, r0:r]
                        s_new = Qn.T @ v
                        v = v - Qn @ s_new
                        s2 = Qn.T @ v
                        v -= Qn @ s2
                        s_new += s2
                    else:
                        s_new = np.zeros(0)
                    nv = float(np.linalg.norm(v))
                    if not hn[j] > 0 or nv < self.eps * hn[j]:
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
                    keep_j.append(j)
                    res.append(float(np.linalg.norm(E)) * norm_scale)
                    if res[-1] <= self.e0 or r >= cap:
                        done = True
                        break
                if keep_j:
                    kept_w.append(Wb[:, keep_j])
                    kept_b.append(bb[keep_j])
                bar.update(j + 1)
        finally:
            bar.close()

        self.n_hidden_ = r
        self.n_candidates_ = n_cand
        self.n_dropped_ = n_cand - r
        self.hidden_weights_ = np.concatenate(kept_w, axis=1) if kept_w else np.zeros((n_feat, 0))
        self.hidden_biases_ = np.concatenate(kept_b) if kept_b else np.zeros(0)
        self.triangular_ = R[:r, :r].copy()
        self.orthogonal_weights_ = C[:r].copy()
        self.output_weights_ = self._equivalent(r)
        self.residual_norms_ = np.asarray(res)
        return self

    # ------------------------------------------------------------------ inference
    def equivalent_weights(self, n_nodes: int | None = None) -> np.ndarray:
        """Output weights beta (eq. 1) of the first ``n_nodes`` kept nodes (all by default): the
        leading block of ``R beta = C``. A caller predicting often with the same prefixes can
        keep them and use :meth:`predict_prefixes`."""
        check_is_fitted(self, "output_weights_")
        k = self._n_nodes(n_nodes)
        return self.output_weights_ if k == self.n_hidden_ else self._equivalent(k)

    def predict_prefixes(self, X: Any, betas: dict[int, np.ndarray]) -> dict[int, np.ndarray]:
        """:meth:`predict` for several node counts at once, ``{k: beta_k}`` with beta_k from
        :meth:`equivalent_weights`: the hidden outputs are computed once, for the largest k."""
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
        """Equivalent weights of the first k nodes: the leading k-block of ``R beta = C``."""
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
        """Raw hidden-layer outputs H (eq. 2) of the first ``n_nodes`` kept nodes."""
        check_is_fitted(self, "output_weights_")
        k = self._n_nodes(n_nodes)
        X = check_input(self, X, reset=False, dtype=(np.float64, np.float32))
        act = ACTIVATIONS[self.activation]
        W = self.hidden_weights_[:, :k]
        inv_scale = 1.0 / self.x_scale_
        out = np.empty((X.shape[0], k))
        for a in range(0, X.shape[0], _ROW_CHUNK):
            Xs = np.subtract(X[a:a + _ROW_CHUNK], self.x_mean_, dtype=np.float64)
            Xs *= inv_scale  # the same arithmetic as in fit
            out[a:a + _ROW_CHUNK] = act(Xs @ W + self.hidden_biases_[:k])
        return out

    def _unscale(self, Ys: np.ndarray) -> np.ndarray:
        Y = Ys * self.y_scale_ + self.y_mean_
        return Y.reshape((Y.shape[0],) + self._y_shape)

    def predict(self, X: Any, n_nodes: int | None = None) -> np.ndarray:
        """Eq. 1 with the equivalent weights of the first ``n_nodes`` kept nodes (all by default)."""
        check_is_fitted(self, "output_weights_")
        k = self._n_nodes(n_nodes)
        beta = self.output_weights_ if k == self.n_hidden_ else self._equivalent(k)
        H = self.hidden_outputs(X, k)
        return self._unscale(H @ beta)

    def holdout_curve(self, X_val: Any, Y_val: Any, per_output: bool = False) -> np.ndarray:
        """Held-out mean square error for every node count k = 0..n_hidden_ (vectorised).

        Default: shape ``(n_hidden_+1,)``, the MSE of the standardised targets averaged over
        the outputs (1 ≈ the training-mean predictor). ``per_output=True``: shape
        ``(n_hidden_+1, n_outputs)`` in the targets' own units. Uses ``H R^{-1}`` once: the
        prefix solution of k nodes is the leading k-block of the triangular system.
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
        if k_all:
            G = solve_triangular(self.triangular_, H.T, trans="T", lower=False).T  # H R^{-1}
            C = self.orthogonal_weights_
            step = max(1, 2_000_000 // (k_all * m_out))
            for a in range(0, G.shape[0], step):
                P = np.cumsum(G[a:a + step, :, None] * C[None], axis=1)  # prefix predictions
                sse[1:] += ((Ys[a:a + step, None, :] - P) ** 2).sum(axis=0)
        mse = sse / max(Ys.shape[0], 1)
        if per_output:
            return mse * self.y_scale_ ** 2
        return mse.mean(axis=1)

    def truncate(self, n_nodes: int) -> "OrthogonalIncrementalELM":
        """A fitted copy that keeps only the first ``n_nodes`` nodes (the least-squares prefix)."""
        check_is_fitted(self, "output_weights_")
        k = self._n_nodes(n_nodes)
        arrays, meta = self.to_arrays(), self.metadata()
        for name in ("hidden_weights",):
            arrays[name] = arrays[name][:, :k]
        for name in ("hidden_biases", "orthogonal_weights"):
            arrays[name] = arrays[name][:k]
        arrays["triangular"] = arrays["triangular"][:k, :k]
        arrays["residual_norms"] = arrays["residual_norms"][:k + 1]
        return type(self).from_arrays(arrays, meta)

    # ------------------------------------------------------------------ storage
    _ARRAYS = ("x_mean", "x_scale", "y_mean", "y_scale", "hidden_weights", "hidden_biases",
               "triangular", "orthogonal_weights", "residual_norms")

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The learned state as plain numpy arrays (for ``.npz`` storage without pickle)."""
        check_is_fitted(self, "output_weights_")
        return {name: np.array(getattr(self, name + "_")) for name in self._ARRAYS}

    def metadata(self) -> dict[str, Any]:
        """JSON-serialisable parameters and shapes that go with ``to_arrays``."""
        check_is_fitted(self, "output_weights_")
        return {
            "estimator": type(self).__name__,
            "estimator_version": FORMAT_VERSION,
            "params": {k: v for k, v in self.get_params().items() if k != "progress"},
            "y_shape": list(self._y_shape),
            "n_features_in": int(self.n_features_in_),
            "n_candidates": int(self.n_candidates_),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> "OrthogonalIncrementalELM":
        """Rebuild a fitted estimator from ``to_arrays()`` / ``metadata()`` (runs no code)."""
        check_meta(meta, cls.__name__)
        require(arrays, list(cls._ARRAYS), cls.__name__)
        try:
            est = cls(**meta["params"])
            est._check_params()
            for name in cls._ARRAYS:
                setattr(est, name + "_", np.asarray(arrays[name], dtype=np.float64))
            k = est.hidden_biases_.shape[0]
            nf = int(meta["n_features_in"])
            m = est.y_mean_.shape[0]
            ok = (est.hidden_weights_.shape == (nf, k) and est.triangular_.shape == (k, k)
                  and est.orthogonal_weights_.shape == (k, m) and est.x_mean_.shape == (nf,)
                  and est.residual_norms_.shape == (k + 1,) and int(np.prod(meta["y_shape"])) == m)
            if not ok:
                raise ModelFileError(f"The stored {cls.__name__} has inconsistent array shapes.")
            est._y_shape = tuple(int(s) for s in meta["y_shape"])
            est.n_features_in_ = nf
            est.n_hidden_ = k
            est.n_candidates_ = int(meta.get("n_candidates", k))
            est.n_dropped_ = est.n_candidates_ - k
            est.output_weights_ = est._equivalent(k)
        except (KeyError, TypeError, ValueError, UsageError) as e:
            raise ModelFileError(f"The stored {cls.__name__} is damaged ({e}).") from None
        return est
