"""Boosted information-extreme classifier (paper section 3, eq. 5, 13-15).

Training (the paper's steps): sample weights ``w_j = 1/n``; each round bootstraps the
training set by the weights, fits an entropy decision tree (scikit-learn), encodes every
sample as the concatenated decision-path bits of all trees so far (one bit per tree node,
1 when the node is on the sample's root-to-leaf path), builds per class the support vector
of eq. 14 and the container radius maximising the normed Kullback criterion E_z (eq. 15,
13) one-against-all against a synthetic class, classifies the training set by the
membership of eq. 5, re-weights the mis-classified samples, and stops after
``n_estimators`` trees or when the averaged criterion Ē changes by less than ``tol``.
Hamming distances are XOR + popcount on bit-packed codes (``numpy.bitwise_count``).

Choices the paper leaves open (documented for docs/decisions.md):

- Synthetic class of class z: its ``n_z`` foreign samples nearest to the support vector
  b_z (all foreign samples when there are fewer); ties broken by sample order.
- Radii: ``{0, 1, ..., D_z - 1}``, D_z the Hamming distance from b_z to the nearest other
  support vector (eq. 13); when D_z = 0 the set is ``{0}``; with a single class it is
  ``{0..N_2}``. α_z = fraction of the synthetic class inside the container (h <= d, false
  positives), β_z = fraction of class z outside it (false negatives). Eq. 15 is computed
  exactly; note it is symmetric, E(α+β) = E(2-(α+β)), and equals 1 both at α=β=0 and at
  α=β=1. The *admissible* radii are those in the working area α_z < 0.5 and β_z < 0.5 (the
  classical information-extreme rule), which excludes the "inverted" maximum. E_z* is the
  maximum of E_z over admissible radii (smallest radius on ties); with no admissible
  radius E_z* = 0 and d_z* is the radius of least α_z + β_z.
- Eq. 5 is undefined for d_z* = 0: there the membership uses radius 1 (the container holds
  the support vector only). Memberships ``exp(-h/d)`` that underflow are clipped to the
  smallest positive double, so they lie in (0, 1]; ``decision_function`` returns the exact
  logarithm ``-h/d`` (for two classes, as scikit-learn, the difference class 1 − class 0).
  Ties in eq. 5's argmax go to the first class in ``classes_``.
- Weight update ("proportional to errors"): AdaBoost-SAMME, ``w_j *= exp(a_k [miss_j])``
  with ``a_k = log((1-err_k)/err_k) + log(Z-1)``, err_k the weighted training error of the
  round's rule, a_k clipped at 0; weights are unchanged when err_k = 0.
- Classes: ``classes_`` are the labels present in y (any integers or strings); a class
  without training samples is not modelled and is never predicted. One class: there is no
  alternative, α_z = 0, the radius covers its samples, E* = 1 and every input is predicted
  as that class (a caller using Ē as a quality measure should require two classes).
- ``support_vectors_`` are unpacked 0/1 ``uint8`` bits, shape (n_classes, n_bits_).
- Trees are kept as plain arrays (feature, threshold, children) and traversed here, with the
  same comparison as scikit-learn (``float32(x) <= threshold``), so a stored model is
  loaded without pickle.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.base import BaseEstimator, ClassifierMixin
from sklearn.tree import DecisionTreeClassifier
from sklearn.utils.multiclass import check_classification_targets
from sklearn.utils.validation import check_is_fitted
from tqdm.auto import tqdm

from sparsenav.errors import ModelFileError, UsageError
from sparsenav.models._common import FORMAT_VERSION, InputError, check_input, check_meta, require

__all__ = ["BoostedInformationExtremeClassifier", "information_criterion", "pack_bits", "hamming"]


def information_criterion(alpha: Any, beta: Any, zeta: float = 1e-2) -> np.ndarray:
    """Eq. 15: the normed Kullback measure of a rule.

    Parameters
    ----------
    alpha, beta : float or array
        False-positive rate α_z and false-negative rate β_z.
    zeta : float
        ζ > 0.

    Returns
    -------
    float64 array
        ``E = (1 - (α+β)) / (log2(2+ζ) - log2 ζ) · log2((2 - (α+β) + ζ) / ((α+β) + ζ))``:
        1 at α = β = 0, 0 at α + β = 1 (symmetric about it).
    """
    s = np.asarray(alpha, dtype=np.float64) + np.asarray(beta, dtype=np.float64)
    norm = np.log2(2.0 + zeta) - np.log2(zeta)
    return (1.0 - s) / norm * np.log2((2.0 - s + zeta) / (s + zeta))


#: at most this many (sample, tree) pairs walk the trees in Python (``_decision_paths``)
_WALK_PAIRS = 64


def _decision_paths(X32: np.ndarray, feat: np.ndarray, thr: np.ndarray, left: np.ndarray, right: np.ndarray,
                    offs: np.ndarray, bits: np.ndarray) -> None:
    """bits[i, offs[t] + node] = True for every node on sample i's root-to-leaf path in tree t
    (trees concatenated; child indices local to their tree, -1 at leaves). All samples and trees
    step down together, one tree level per pass (numpy; no compiler, so loading a model for
    inference pulls in neither numba nor LLVM). A few samples (the stream's one a frame) walk the trees in
    Python instead: the same comparisons (a float32 feature against a float64 threshold, exactly as numpy
    promotes it) without a dozen array operations per tree level: the encoding of one sample through three
    trees 12 against 134 us."""
    n, n_trees = X32.shape[0], offs.shape[0] - 1
    if n == 0 or n_trees == 0:
        return
    if n * n_trees <= _WALK_PAIRS:
        fl, tl, ll, rl = feat.tolist(), thr.tolist(), left.tolist(), right.tolist()
        for i, row in enumerate(X32.tolist()):
            for base in offs[:-1].tolist():
                g = base
                while True:
                    bits[i, g] = True
                    child = ll[g]
                    if child < 0:
                        break
                    g = base + (child if row[fl[g]] <= tl[g] else rl[g])
        return
    base = np.broadcast_to(offs[:-1], (n, n_trees)).ravel()  # global index of each pair's tree root
    rows = np.repeat(np.arange(n), n_trees)
    node = base.copy()
    active = np.ones(n * n_trees, bool)
    while active.any():
        bits[rows[active], node[active]] = True
        r, nd = rows[active], node[active]
        child = left[nd]
        inner = child >= 0
        go_left = X32[r, np.where(inner, feat[nd], 0)] <= thr[nd]
        nxt = base[active] + np.where(go_left, child, right[nd])
        idx = np.flatnonzero(active)
        node[idx[inner]] = nxt[inner]
        active[idx[~inner]] = False


def pack_bits(bits: np.ndarray) -> np.ndarray:
    """Pack a (n, n_bits) 0/1 array into (n, n_words) uint64 words (zero padded)."""
    bits = np.asarray(bits, dtype=bool)
    packed = np.packbits(bits, axis=1)
    n_bytes = max(8, -(-packed.shape[1] // 8) * 8)  # whole words, at least one
    if n_bytes == packed.shape[1]:
        return np.ascontiguousarray(packed).view(np.uint64)
    out = np.zeros((packed.shape[0], n_bytes), np.uint8)  # (np.pad costs more than the packing here)
    out[:, :packed.shape[1]] = packed
    return out.view(np.uint64)


def hamming(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamming distances between packed codes: XOR + popcount.

    Parameters
    ----------
    a, b : (n_a, n_words), (n_b, n_words) uint64
        Codes packed by :func:`pack_bits`.

    Returns
    -------
    (n_a, n_b) int64
        The number of differing bits of every pair (the ``Σ b_i ⊕ b*_i`` of eq. 5).
    """
    out = np.zeros((a.shape[0], b.shape[0]), dtype=np.int64)
    step = max(1, 4_000_000 // max(1, b.shape[0] * a.shape[1]))
    for i in range(0, a.shape[0], step):
        out[i:i + step] = np.bitwise_count(a[i:i + step, None, :] ^ b[None, :, :]).sum(axis=2, dtype=np.int64)
    return out


class BoostedInformationExtremeClassifier(ClassifierMixin, BaseEstimator):
    """Boosted information-extreme classifier (eq. 5, 13-15) on any numeric features.

    Parameters
    ----------
    n_estimators : int
        K, the maximum number of boosting rounds (trees).
    max_depth : int or None
        Depth of each entropy decision tree.
    tol : float
        Stop when the averaged criterion Ē changes by less than ``tol`` between rounds.
    zeta : float
        ζ of eq. 15 (keeps the logarithm finite).
    random_state : int or None
        Seed of the bootstraps and the trees.
    progress : bool
        A tqdm bar on stderr.

    Attributes
    ----------
    classes_ : (Z,) array
        The labels present in y.
    support_vectors_ : (Z, n_bits_) uint8
        b_z* of eq. 14, 0/1 bits.
    radii_ : (Z,) array
        d_z*, the container radii (eq. 13).
    criteria_ : (Z,) float
        E_z* (eq. 13, 15); ``mean_criterion_`` is Ē, their mean.
    false_positive_rates_, false_negative_rates_ : (Z,) float
        α_z and β_z at d_z*.
    n_estimators_ : int
        Rounds run.
    criterion_history_, error_history_ : arrays
        Ē and the weighted training error per round.
    n_bits_ : int
        N_2, the bits of the binary code.
    tree_sizes_ : int64 array
        Nodes of each tree.
    """

    def __init__(
        self,
        n_estimators: int = 10,
        max_depth: int | None = 4,
        tol: float = 1e-3,
        zeta: float = 1e-2,
        random_state: int | None = 0,
        progress: bool = False,
    ):
        self.n_estimators = n_estimators
        self.max_depth = max_depth
        self.tol = tol
        self.zeta = zeta
        self.random_state = random_state
        self.progress = progress

    # ------------------------------------------------------------------ encoding
    def _tree_bits(self, X32: np.ndarray, t: int) -> np.ndarray:
        """Decision-path bits (n, n_nodes) of tree t: 1 for every node on the root-to-leaf path."""
        feat, thr, left, right = self._trees[t]
        n = X32.shape[0]
        bits = np.zeros((n, left.shape[0]), dtype=bool)
        rows = np.arange(n)
        node = np.zeros(n, dtype=np.intp)
        while True:
            bits[rows, node] = True
            inner = left[node] >= 0
            if not inner.any():
                return bits
            f = np.where(inner, feat[node], 0)
            go_left = X32[rows, f] <= thr[node]
            node = np.where(inner, np.where(go_left, left[node], right[node]), node)

    def _encode(self, X: np.ndarray) -> np.ndarray:
        """Decision-path bits of all trees, concatenated (the compiled form of :meth:`_tree_bits`)."""
        X32 = np.ascontiguousarray(X, dtype=np.float32)
        if not self._trees:
            return np.zeros((X32.shape[0], 0), dtype=bool)
        feat, thr, left, right, offs = self._flat_trees()
        bits = np.zeros((X32.shape[0], int(offs[-1])), dtype=bool)
        _decision_paths(X32, feat, thr, left, right, offs, bits)
        return bits

    def _flat_trees(self):
        """The trees' arrays concatenated: the copy made when fitting / loading ended while
        ``_trees`` still holds the same arrays (prediction leaves the estimator unchanged)."""
        cached = getattr(self, "_flat_cache", None)
        if cached is not None and len(cached[0]) == len(self._trees) and all(
                a is t[0] for a, t in zip(cached[0], self._trees)):
            return cached[1]
        cat = lambda i, dt: np.ascontiguousarray(np.concatenate([t[i] for t in self._trees]), dtype=dt)  # noqa: E731
        offs = np.concatenate([[0], np.cumsum([t[2].shape[0] for t in self._trees])]).astype(np.int64)
        return (cat(0, np.int64), cat(1, np.float64), cat(2, np.int64), cat(3, np.int64), offs)

    def _cache_trees(self) -> None:
        self._flat_cache = ([t[0] for t in self._trees], self._flat_trees()) if self._trees else None

    def refit_rules(self, X, y) -> BoostedInformationExtremeClassifier:
        """Re-build the decision rules (eq. 13-15) for new features, the trees kept.

        The boosted trees (the binary feature induction) stay as fitted; the support vectors
        (eq. 14), radii and criteria E_z* are rebuilt from the codes of ``X``. Used by the
        annealing, which changes the features at every step.

        Parameters
        ----------
        X : (n, n_features) array
            Features.
        y : (n,) array
            Labels, each one of ``classes_``.

        Returns
        -------
        BoostedInformationExtremeClassifier
            self.
        """
        check_is_fitted(self, "classes_")
        y = np.asarray(y)
        yi = np.searchsorted(self.classes_, y)
        if np.any(yi >= len(self.classes_)) or np.any(self.classes_[np.minimum(yi, len(self.classes_) - 1)] != y):
            raise InputError("refit_rules got a class label the classifier was not fitted on.")
        bits = np.asarray(self.encode(X), bool)
        self._set_rules(self._build_rules(bits, yi, len(self.classes_)))
        return self

    # ------------------------------------------------------------------ rules
    def _build_rules(self, bits: np.ndarray, yi: np.ndarray, n_cls: int) -> dict[str, np.ndarray]:
        """Support vectors (eq. 14), radii and criteria (eq. 13, 15) for the current code."""
        freq = np.stack([bits[yi == z].mean(axis=0) for z in range(n_cls)])  # (Z, N2)
        sv = freq > freq.mean(axis=0)  # eq. 14
        packed = pack_bits(bits)
        sv_packed = pack_bits(sv)
        h = hamming(packed, sv_packed)  # (n, Z)
        d_sv = hamming(sv_packed, sv_packed)
        n_bits = bits.shape[1]
        radii = np.zeros(n_cls, dtype=np.int64)
        crit = np.zeros(n_cls)
        fpr = np.zeros(n_cls)
        fnr = np.zeros(n_cls)
        for z in range(n_cls):
            own = yi == z
            h_own = h[own, z]
            h_for = h[~own, z]
            n_z = h_own.shape[0]
            syn = np.sort(h_for, kind="stable")[:n_z]  # the n_z nearest foreign samples
            if n_cls > 1:
                d_max = int(np.delete(d_sv[z], z).min())
                n_rad = max(d_max, 1)
            else:
                n_rad = n_bits + 1
            radii_set = np.arange(n_rad)
            # cumulative counts of distances <= d
            own_in = np.searchsorted(np.sort(h_own), radii_set, side="right")
            beta = 1.0 - own_in / n_z
            if syn.shape[0]:
                alpha = np.searchsorted(syn, radii_set, side="right") / syn.shape[0]
            else:
                alpha = np.zeros(n_rad)
            e = information_criterion(alpha, beta, self.zeta)
            ok = (alpha < 0.5) & (beta < 0.5)
            if ok.any():
                j = int(np.argmax(np.where(ok, e, -np.inf)))
                crit[z] = e[j]
            else:
                j = int(np.argmin(alpha + beta))
                crit[z] = 0.0
            radii[z], fpr[z], fnr[z] = radii_set[j], alpha[j], beta[j]
        return {"sv": sv, "sv_packed": sv_packed, "radii": radii, "crit": crit, "fpr": fpr, "fnr": fnr, "h": h}

    @staticmethod
    def _log_mu(h: np.ndarray, radii: np.ndarray) -> np.ndarray:
        return -h / np.maximum(radii, 1)[None, :]  # log of eq. 5

    # ------------------------------------------------------------------ training
    def _check_params(self) -> None:
        if not isinstance(self.n_estimators, (int, np.integer)) or self.n_estimators < 1:
            raise UsageError(f"n_estimators must be a positive integer, got {self.n_estimators!r}.")
        if self.max_depth is not None and (not isinstance(self.max_depth, (int, np.integer)) or self.max_depth < 1):
            raise UsageError(f"max_depth must be a positive integer or None, got {self.max_depth!r}.")
        if not (np.isfinite(self.tol) and self.tol >= 0):
            raise UsageError(f"tol must be a non-negative number, got {self.tol!r}.")
        if not (np.isfinite(self.zeta) and self.zeta > 0):
            raise UsageError(f"zeta must be a positive number, got {self.zeta!r}.")

    def fit(self, X: Any, y: Any) -> BoostedInformationExtremeClassifier:
        """The boosting rounds of section 3: bootstrap, entropy tree, encode, eq. 13-15, re-weight.

        Parameters
        ----------
        X : (n, n_features) array
            Features.
        y : (n,) array
            Class labels (any integers or strings).

        Returns
        -------
        BoostedInformationExtremeClassifier
            self.

        Notes
        -----
        Round k: bootstrap the training set by the weights, fit tree T_k, encode every sample by
        the decision-path bits of T_1..T_k, build the rules (support vectors of eq. 14, the radius
        maximising E_z of eq. 15 over the admissible radii of eq. 13, one-against-all against the
        synthetic class), classify the training set by eq. 5 and re-weight (AdaBoost-SAMME). Stop
        after ``n_estimators`` rounds or when Ē changes by less than ``tol``.
        """
        self._check_params()
        X, y = check_input(self, X, y, reset=True, dtype=(np.float64, np.float32))
        try:
            check_classification_targets(y)
        except ValueError as e:
            raise InputError(f"{type(self).__name__}: {e}".rstrip(".") + ".") from None
        self.classes_, yi = np.unique(y, return_inverse=True)
        n, n_cls = X.shape[0], self.classes_.shape[0]
        X32 = np.asarray(X, dtype=np.float32)
        rng = np.random.default_rng(self.random_state)
        w = np.full(n, 1.0 / n)
        self._trees: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        blocks: list[np.ndarray] = []
        history: list[float] = []
        errors: list[float] = []
        rules: dict[str, np.ndarray] = {}
        for k in tqdm(range(int(self.n_estimators)), desc="boosting", unit="tree", disable=not self.progress, leave=False):
            idx = rng.choice(n, size=n, replace=True, p=w)
            tree = DecisionTreeClassifier(criterion="entropy", max_depth=self.max_depth,
                                          random_state=int(rng.integers(2**31 - 1)))
            tree.fit(X32[idx], yi[idx])
            tr = tree.tree_
            self._trees.append((tr.feature.astype(np.intp), tr.threshold.astype(np.float64),
                                tr.children_left.astype(np.intp), tr.children_right.astype(np.intp)))
            blocks.append(self._tree_bits(X32, k))
            bits = np.concatenate(blocks, axis=1)
            rules = self._build_rules(bits, yi, n_cls)
            pred = np.argmax(self._log_mu(rules["h"], rules["radii"]), axis=1)
            miss = pred != yi
            err = float(w[miss].sum())
            errors.append(err)
            history.append(float(rules["crit"].mean()))
            if len(history) > 1 and abs(history[-1] - history[-2]) < self.tol:
                break
            if 0.0 < err and n_cls > 1:  # AdaBoost-SAMME re-weighting
                err_c = min(err, 1.0 - 1e-12)
                a = max(0.0, np.log((1.0 - err_c) / err_c) + np.log(n_cls - 1.0))
                w = w * np.exp(a * miss)
                w /= w.sum()
        self._set_rules(rules)
        self.n_estimators_ = len(self._trees)
        self.criterion_history_ = np.asarray(history)
        self.error_history_ = np.asarray(errors)
        return self

    def _set_rules(self, rules: dict[str, np.ndarray]) -> None:
        self.support_vectors_ = rules["sv"].astype(np.uint8)
        self._sv_packed = pack_bits(self.support_vectors_)
        self.radii_ = rules["radii"]
        self.criteria_ = rules["crit"]
        self.mean_criterion_ = float(self.criteria_.mean())
        self.false_positive_rates_ = rules["fpr"]
        self.false_negative_rates_ = rules["fnr"]
        self.n_bits_ = int(self.support_vectors_.shape[1])
        self.tree_sizes_ = np.array([t[2].shape[0] for t in self._trees], dtype=np.int64)
        self._cache_trees()

    # ------------------------------------------------------------------ inference
    def encode(self, X: Any) -> np.ndarray:
        """Binary code (n, n_bits_) of X: concatenated decision-path bits of all trees (0/1 uint8)."""
        check_is_fitted(self, "support_vectors_")
        X = check_input(self, X, reset=False, dtype=(np.float64, np.float32))
        return self._encode(X).astype(np.uint8)

    def distances(self, X: Any) -> np.ndarray:
        """Hamming distances (n, n_classes) of X's codes to the support vectors b_z*."""
        check_is_fitted(self, "support_vectors_")
        X = check_input(self, X, reset=False, dtype=(np.float64, np.float32))
        return hamming(pack_bits(self._encode(X)), self._sv_packed)

    def _scores(self, X: Any) -> np.ndarray:
        return self._log_mu(self.distances(X), self.radii_)

    def memberships(self, X: Any) -> np.ndarray:
        """Eq. 5: ``μ_z(b) = exp(-h(b, b_z*) / d_z*)``, shape (n, n_classes), in (0, 1].

        A radius d_z* = 0 counts as 1; memberships that underflow are clipped to the smallest
        positive double.
        """
        return np.maximum(np.exp(self._scores(X)), np.finfo(np.float64).tiny)

    def decision_function(self, X: Any) -> np.ndarray:
        """log μ_z (n, n_classes); for two classes log μ_1 − log μ_0 (n,), as scikit-learn."""
        s = self._scores(X)
        if s.shape[1] == 2:
            return s[:, 1] - s[:, 0]
        if s.shape[1] == 1:
            return s[:, 0]
        return s

    def predict_proba(self, X: Any) -> np.ndarray:
        """Memberships normalised to sum 1 over the classes (computed stably from log μ)."""
        s = self._scores(X)
        s = s - s.max(axis=1, keepdims=True)
        p = np.exp(s)
        return p / p.sum(axis=1, keepdims=True)

    def predict(self, X: Any) -> np.ndarray:
        """``argmax_z μ_z`` (eq. 5); ties go to the first class of ``classes_``."""
        check_is_fitted(self, "support_vectors_")
        return self.classes_[np.argmax(self._scores(X), axis=1)]

    # ------------------------------------------------------------------ storage
    def to_arrays(self) -> dict[str, np.ndarray]:
        """The learned state as plain numpy arrays (for ``.npz`` storage without pickle)."""
        check_is_fitted(self, "support_vectors_")
        classes = np.asarray(self.classes_.tolist())
        if classes.dtype == object:
            raise ModelFileError("Class labels of mixed types cannot be stored; use integers or strings.")
        cat = lambda i: np.concatenate([t[i] for t in self._trees])  # noqa: E731
        return {
            "classes": classes,
            "tree_sizes": self.tree_sizes_.copy(),
            "tree_feature": cat(0).astype(np.int64),
            "tree_threshold": cat(1),
            "tree_left": cat(2).astype(np.int64),
            "tree_right": cat(3).astype(np.int64),
            "support_vectors": self.support_vectors_.copy(),
            "radii": self.radii_.copy(),
            "criteria": self.criteria_.copy(),
            "false_positive_rates": self.false_positive_rates_.copy(),
            "false_negative_rates": self.false_negative_rates_.copy(),
            "criterion_history": self.criterion_history_.copy(),
            "error_history": self.error_history_.copy(),
        }

    def metadata(self) -> dict[str, Any]:
        """JSON-serialisable parameters that go with ``to_arrays``."""
        check_is_fitted(self, "support_vectors_")
        return {
            "estimator": type(self).__name__,
            "estimator_version": FORMAT_VERSION,
            "params": {k: v for k, v in self.get_params().items() if k != "progress"},
            "n_features_in": int(self.n_features_in_),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> BoostedInformationExtremeClassifier:
        """Rebuild a fitted classifier from ``to_arrays()`` / ``metadata()`` (runs no code)."""
        check_meta(meta, cls.__name__)
        names = ["classes", "tree_sizes", "tree_feature", "tree_threshold", "tree_left", "tree_right",
                 "support_vectors", "radii", "criteria", "false_positive_rates", "false_negative_rates",
                 "criterion_history", "error_history"]
        require(arrays, names, cls.__name__)
        try:
            est = cls(**meta["params"])
            est._check_params()
            nf = int(meta["n_features_in"])
            sizes = np.asarray(arrays["tree_sizes"], dtype=np.int64)
            ends = np.cumsum(sizes)
            parts = {k: np.split(np.asarray(arrays[k]), ends[:-1]) for k in ("tree_feature", "tree_threshold", "tree_left", "tree_right")}
            est._trees = []
            for t, size in enumerate(sizes):
                f, th = parts["tree_feature"][t].astype(np.intp), parts["tree_threshold"][t].astype(np.float64)
                le, ri = parts["tree_left"][t].astype(np.intp), parts["tree_right"][t].astype(np.intp)
                inner = le >= 0
                valid = (f.shape[0] == size and np.all(le[inner] < size) and np.all(ri[inner] < size)
                         and np.all(ri[inner] >= 0) and np.all((f[inner] >= 0) & (f[inner] < nf)))
                if not valid:
                    raise ModelFileError(f"The stored {cls.__name__} has a damaged tree {t}.")
                est._trees.append((f, th, le, ri))
            est.classes_ = np.asarray(arrays["classes"])
            rules = {"sv": np.asarray(arrays["support_vectors"]).astype(bool),
                     "radii": np.asarray(arrays["radii"], dtype=np.int64),
                     "crit": np.asarray(arrays["criteria"], dtype=np.float64),
                     "fpr": np.asarray(arrays["false_positive_rates"], dtype=np.float64),
                     "fnr": np.asarray(arrays["false_negative_rates"], dtype=np.float64)}
            z = est.classes_.shape[0]
            if rules["sv"].shape != (z, int(sizes.sum())) or rules["radii"].shape != (z,):
                raise ModelFileError(f"The stored {cls.__name__} has inconsistent array shapes.")
            est._set_rules(rules)
            est.n_features_in_ = nf
            est.n_estimators_ = len(est._trees)
            est.criterion_history_ = np.asarray(arrays["criterion_history"], dtype=np.float64)
            est.error_history_ = np.asarray(arrays["error_history"], dtype=np.float64)
        except (KeyError, TypeError, ValueError, UsageError) as e:
            raise ModelFileError(f"The stored {cls.__name__} is damaged ({e}).") from None
        return est
