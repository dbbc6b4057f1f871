"""Growing sparse-coding neural gas (GSCNG; paper section 3, eq. 8-12; DESIGN.md section 3).

Learns a dictionary of unit-norm atoms from patch vectors. For each L2-normalised input
x (DESIGN.md step order):

1. rank the nodes by the similarity (wᵀx)² (eq. 8): winner s0, runner-up s1;
2. age every edge of s0 by one;
3. if s0 is *fixed*: when (w_s0ᵀx)² ≥ ν nothing more; otherwise insert a new non-fixed
   node w_r = x linked to s0 (age 0);
4. if s0 is *not fixed*: Oja's rule moves s0 and its graph neighbours towards x
   (eq. 9-11) with the learning rate η_t = η0 (η_final/η0)^(t/t_max) (eq. 12); the moved
   nodes are re-normalised; s0 becomes fixed when (w_s0ᵀx)² ≥ ν (with the moved w_s0);
   the edge s0-s1 is created or its age reset to 0;
5. edges older than a_max are removed, and nodes left without edges with them.

Epochs repeat over the patches until every node is fixed, or ``max_epochs`` (then
``converged_`` is False and a one-line notice is logged, no warning with a source line).

Decisions left open by the paper and DESIGN.md:

- each epoch visits the patches in a fresh seeded random order; the two initial nodes
  are two distinct random patches;
- only the winner's edges age, so only they can pass a_max: the removal step checks those
  (identical to scanning the whole graph);
- at ``max_nodes`` no node is inserted any more (``n_capped_`` counts the refused
  insertions); the number of atoms K2 is otherwise the outcome of ν;
- a node that becomes isolated is removed when it is not fixed (the paper's step 12); a fixed
  node stays, an atom already learned;
- when the graph falls below two nodes, the sample itself is inserted (the paper's
  algorithm needs a winner and a runner-up);
- zero (or near-zero, norm < 1e-8) input vectors are dropped before training;
- ``t_max`` defaults to n_samples × max_epochs, so η decays from η0 to η_final over
  the longest possible run.

The per-sample loop is inherently sequential and runs in one numba function.
"""

from __future__ import annotations

import logging

import numpy as np
from numba import njit

from sparsenav.errors import DataError

__all__ = ["GSCNG"]

#: the max_epochs notice goes here: one line on stderr when logging is not configured (the
#: ``logging`` module's last-resort handler), silenced with ``logging.getLogger(__name__).setLevel(...)``
log = logging.getLogger(__name__)


@njit(cache=True, nogil=True)
def _insert_node(W, active, fixed, x):  # pragma: no cover
    """Place a new non-fixed node at x in the first free slot; returns its index."""
    r = 0
    while active[r]:
        r += 1
    W[r] = x
    active[r] = True
    fixed[r] = False
    return r


@njit(cache=True, nogil=True)
def _link(age, deg, a, b):  # pragma: no cover
    """A new edge a-b of age 0 (the caller knows there was none)."""
    age[a, b] = 0
    age[b, a] = 0
    deg[a] += 1
    deg[b] += 1


@njit(cache=True, nogil=True)
def _gscng_run(X, order_seed, nu, eps_b, eps_n, eta0, eta_final, t_max, a_max, max_epochs, max_nodes, init_a, init_b):  # pragma: no cover
    N, D = X.shape
    M = max_nodes
    W = np.zeros((M, D), X.dtype)
    active = np.zeros(M, np.bool_)
    fixed = np.zeros(M, np.bool_)
    age = np.full((M, M), -1, np.int64)  # -1: no edge
    deg = np.zeros(M, np.int64)
    W[0] = X[init_a]
    W[1] = X[init_b]
    active[0] = True
    active[1] = True
    age[0, 1] = 0
    age[1, 0] = 0
    deg[0] = 1
    deg[1] = 1
    n_active = 2
    t = 0
    capped = 0
    epochs = 0
    np.random.seed(order_seed)
    sims = np.zeros(M, X.dtype)
    converged = False
    for _epoch in range(max_epochs):
        epochs += 1
        order = np.random.permutation(N)
        for ii in range(N):
            x = X[order[ii]]
            if n_active < 2:
                r = _insert_node(W, active, fixed, x)
                n_active += 1
                for o in range(M):
                    if active[o] and o != r:
                        _link(age, deg, r, o)
                        break
                t += 1
                continue
            # eq. 8: winner and runner-up by (w'x)^2
            s0 = -1
            s1 = -1
            b0 = -1.0
            b1 = -1.0
            for m in range(M):
                if active[m]:
                    v = 0.0
                    for d in range(D):
                        v += W[m, d] * x[d]
                    v = v * v
                    sims[m] = v
                    if v > b0:
                        b1 = b0
                        s1 = s0
                        b0 = v
                        s0 = m
                    elif v > b1:
                        b1 = v
                        s1 = m
            for o in range(M):
                if age[s0, o] >= 0:
                    age[s0, o] += 1
                    age[o, s0] += 1
            if fixed[s0]:
                if b0 < nu:
                    if n_active < M:
                        r = _insert_node(W, active, fixed, x)
                        n_active += 1
                        _link(age, deg, r, s0)
                    else:
                        capped += 1
            else:
                eta = eta0 * (eta_final / eta0) ** (min(t, t_max) / t_max)
                # eq. 9 (winner) and eq. 10 (neighbours), then unit length
                for o in range(M):
                    if o == s0:
                        lr = eps_b * eta
                    elif age[s0, o] >= 0:
                        lr = eps_n * eta
                    else:
                        continue
                    c = 0.0
                    for d in range(D):
                        c += W[o, d] * x[d]
                    nrm = 0.0
                    for d in range(D):
                        W[o, d] += lr * c * (x[d] - c * W[o, d])
                        nrm += W[o, d] * W[o, d]
                    nrm = np.sqrt(nrm)
                    if nrm > 0:
                        for d in range(D):
                            W[o, d] /= nrm
                c = 0.0
                for d in range(D):
                    c += W[s0, d] * x[d]
                if c * c >= nu:
                    fixed[s0] = True
                if age[s0, s1] < 0:
                    deg[s0] += 1
                    deg[s1] += 1
                age[s0, s1] = 0
                age[s1, s0] = 0
            # remove edges older than a_max (only the winner's edges have aged) and isolated nodes
            for o in range(M):
                if age[s0, o] > a_max:
                    age[s0, o] = -1
                    age[o, s0] = -1
                    deg[s0] -= 1
                    deg[o] -= 1
                    if deg[o] == 0 and not fixed[o]:
                        active[o] = False
                        fixed[o] = False
                        n_active -= 1
            if deg[s0] == 0 and not fixed[s0]:
                active[s0] = False
                fixed[s0] = False
                n_active -= 1
            t += 1
        all_fixed = True
        for m in range(M):
            if active[m] and not fixed[m]:
                all_fixed = False
        if all_fixed:
            converged = True
            break
    return W, active, fixed, age, epochs, converged, capped, t


class GSCNG:
    """Growing sparse-coding neural gas (eq. 8-12), scikit-learn style.

    Parameters
    ----------
    nu : float
        ν in (0, 1]: a fixed winner with ``(w_s0ᵀx)² < ν`` spawns a node; a non-fixed winner
        becomes fixed once ``(w_s0ᵀx)² ≥ ν``. Larger ν grows more atoms.
    eps_b, eps_n : float
        ε_b and ε_n of eq. 9-11 (winner and neighbour update strengths, ε_n ≪ ε_b).
    eta0, eta_final : float
        η_0 and η_final of eq. 12.
    t_max : int, optional
        Steps over which η decays (eq. 12); default n_samples × max_epochs.
    a_max : int
        Edges older than a_max are removed.
    max_epochs : int
        Stop after this many epochs even if nodes are not all fixed.
    max_nodes : int
        No insertion beyond this many nodes.
    random_state : int or None
        Seed of the initial nodes and of the epochs' sample orders.

    Attributes
    ----------
    atoms_ : (K, dim) float64
        Unit-norm atoms, K grown from the data for ν.
    fixed_ : (K,) bool
        Which nodes ended fixed.
    edges_ : (E, 2) int64, edge_ages_ : (E,) int64
        The graph's edges (node pairs) and their ages.
    n_epochs_, n_steps_ : int
        Epochs and steps run.
    converged_ : bool
        Every node fixed before ``max_epochs``.
    n_capped_ : int
        Insertions refused at ``max_nodes``.
    """

    def __init__(
        self,
        nu: float = 0.7,
        eps_b: float = 0.1,
        eps_n: float = 0.006,
        eta0: float = 1.0,
        eta_final: float = 0.05,
        t_max: int | None = None,
        a_max: int = 50,
        max_epochs: int = 20,
        max_nodes: int = 256,
        random_state: int | None = 0,
    ) -> None:
        self.nu = nu
        self.eps_b = eps_b
        self.eps_n = eps_n
        self.eta0 = eta0
        self.eta_final = eta_final
        self.t_max = t_max
        self.a_max = a_max
        self.max_epochs = max_epochs
        self.max_nodes = max_nodes
        self.random_state = random_state

    @classmethod
    def from_config(cls, cfg, random_state: int | None = 0) -> GSCNG:
        """Build from a :class:`sparsenav.config.features.GSCNGConfig`."""
        return cls(nu=cfg.nu, eps_b=cfg.eps_b, eps_n=cfg.eps_n, eta0=cfg.eta0, eta_final=cfg.eta_final,
                   t_max=cfg.t_max, a_max=cfg.a_max, max_epochs=cfg.max_epochs, max_nodes=cfg.max_nodes,
                   random_state=random_state)

    def fit(self, X: np.ndarray) -> GSCNG:
        """Grow the dictionary on the patch vectors X (module docstring, eq. 8-12).

        Parameters
        ----------
        X : (n_samples, dim) array
            Patch vectors; they are L2-normalised here, and (near-)zero ones (norm < 1e-8) dropped.

        Returns
        -------
        GSCNG
            self.

        Raises
        ------
        DataError
            On a non-2-D or non-finite X, fewer than two non-zero vectors, or ν outside (0, 1].
        """
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] < 1:
            raise DataError("GSCNG needs a 2-D array of patch vectors (n_samples, dim).")
        if not np.all(np.isfinite(X)):
            raise DataError("GSCNG input contains NaN or infinite values.")
        norms = np.linalg.norm(X, axis=1)
        X = X[norms > 1e-8] / norms[norms > 1e-8, None]
        if len(X) < 2:
            raise DataError("GSCNG needs at least two non-zero patch vectors.")
        if not 0 < self.nu <= 1:
            raise DataError(f"GSCNG threshold nu must be in (0, 1], got {self.nu}.")
        rng = np.random.default_rng(self.random_state)
        a, b = rng.choice(len(X), size=2, replace=False)
        t_max = int(self.t_max) if self.t_max is not None else len(X) * int(self.max_epochs)
        W, active, fixed, age, epochs, converged, capped, t = _gscng_run(
            np.ascontiguousarray(X), int(rng.integers(0, 2**31 - 1)), float(self.nu), float(self.eps_b),
            float(self.eps_n), float(self.eta0), float(self.eta_final), max(1, t_max), int(self.a_max),
            int(self.max_epochs), int(max(2, self.max_nodes)), int(a), int(b),
        )
        keep = np.flatnonzero(active)
        atoms = W[keep]
        atoms /= np.linalg.norm(atoms, axis=1, keepdims=True)
        sub = age[np.ix_(keep, keep)]
        iu = np.triu_indices(len(keep), 1)
        has = sub[iu] >= 0
        self.atoms_ = atoms
        self.fixed_ = fixed[keep].copy()
        self.edges_ = np.stack([iu[0][has], iu[1][has]], axis=1).astype(np.int64)
        self.edge_ages_ = sub[iu][has].astype(np.int64)
        self.n_epochs_ = int(epochs)
        self.converged_ = bool(converged)
        self.n_capped_ = int(capped)
        self.n_steps_ = int(t)
        if not converged:
            log.warning("notice: GSCNG stopped at max_epochs=%d with %d of %d nodes not fixed; the dictionary is "
                        "used as it is (extractor.gscng.max_epochs raises the limit).",
                        self.max_epochs, int((~self.fixed_).sum()), len(keep))
        return self

    @property
    def n_atoms_(self) -> int:
        return int(self.atoms_.shape[0])
