"""The paper's feature front-end in training: GSCNG pre-training, code features, annealing.

Stage 1 of section 3 (``pretrain``): the 4-layer extractor's dictionaries are grown layer by
layer by GSCNG on the stacks of at most ``MAX_FIT_STACKS`` training samples spread evenly
over the samples (original copies first). Stage 2's fine-tuning (``anneal``) perturbs the
dictionaries of ``training.annealing.layers`` by eq. 19 (default: layer 4 only: the maps
entering the lowest perturbed layer are computed once and cached, every step recomputes
from that layer up); after each move every atom is re-normalised (the OMP coding assumes
unit atoms). The criterion J of eq. 6 is evaluated by the caller (``training.fit``): the
classifier's Ē on fixed trees, ε by validation by sequence.

``freeze`` turns the in-memory extractor into the arrays that are saved and rebuilds it
from them, so that a saved and re-loaded model predicts bit for bit the same
(``from_arrays`` re-normalises, which moves float32 atoms by an ulp and can flip OMP
selections).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from sparsenav.errors import UsageError

__all__ = ["MAX_FIT_STACKS", "BATCH", "pretrain", "code_features", "anneal", "freeze", "reference_complexity",
           "stacks_of", "normalise_atoms"]

MAX_FIT_STACKS = 256
BATCH = 32


def normalise_atoms(a: np.ndarray) -> np.ndarray:
    flat = a.reshape(a.shape[0], -1)
    n = np.linalg.norm(flat, axis=1, keepdims=True)
    return (flat / np.maximum(n, 1e-12)).reshape(a.shape).astype(a.dtype, copy=False)


def stacks_of(ts: Any, rows: np.ndarray, k1: int) -> np.ndarray:
    """The K1 stacks of the training samples ``rows`` (indices into the training set)."""
    out = []
    for c, sl in zip(ts.copies, ts.slices()):
        mine = rows[(rows >= sl.start) & (rows < sl.stop)] - sl.start
        if len(mine):
            out.append(np.asarray(c.seq.stacks(k1, c.indices[mine]), np.float32))
    return np.concatenate(out)


def _iter_batches(ts: Any, k1: int, progress: bool, desc: str):
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=ts.n, desc=desc, unit="stack", leave=False)
    for c, sl in zip(ts.copies, ts.slices()):
        for b in range(0, len(c.indices), BATCH):
            idx = c.indices[b : b + BATCH]
            yield slice(sl.start + b, sl.start + b + len(idx)), np.asarray(c.seq.stacks(k1, idx), np.float32)
            if bar is not None:
                bar.update(len(idx))
    if bar is not None:
        bar.close()


def pretrain(ts: Any, cfg: Any, progress: bool) -> Any:
    """Stage 1: a ``ConvSparseExtractor`` whose dictionaries GSCNG grows on the training stacks."""
    from sparsenav.features.network import ConvSparseExtractor

    rows = np.arange(ts.n)
    if len(rows) > MAX_FIT_STACKS:
        rows = rows[np.linspace(0, len(rows) - 1, MAX_FIT_STACKS).round().astype(int)]
    stacks = stacks_of(ts, rows, cfg.extractor.k1)
    shape = (int(stacks.shape[2]), int(stacks.shape[3]))
    return ConvSparseExtractor(cfg.extractor, input_shape=shape).fit(stacks, progress=progress)


def annealed_layers(ext: Any, cfg: Any) -> tuple[list[int], int]:
    """The 1-based annealed layers and the extractor's 0-based index of the lowest."""
    layers = sorted(set(cfg.training.annealing.layers))
    filter_layers = [int(lay) + 1 for lay in ext.filter_layers]
    bad = [lay for lay in layers if lay not in filter_layers]
    if bad:
        raise UsageError(f"training.annealing.layers {bad} are not layers of the network (it has {sorted(set(filter_layers))}).")
    return layers, layers[0] - 1


def code_features(ext: Any, ts: Any, cfg: Any, keep_cache: bool, progress: bool) -> tuple[np.ndarray, np.ndarray | None]:
    """The code features of every training sample, and (``keep_cache``) the maps entering the
    lowest annealed layer, for the annealing."""
    k1 = cfg.extractor.k1
    low = annealed_layers(ext, cfg)[1] if keep_cache else 0
    cache = None
    parts = []
    for sl, stacks in _iter_batches(ts, k1, progress, "code features"):
        if keep_cache:
            m_in = stacks if low == 0 else ext.layer_outputs(stacks, keep=[low - 1])[low - 1]
            if cache is None:
                cache = np.empty((ts.n,) + m_in.shape[1:], np.float32)
            cache[sl] = m_in
            parts.append(np.asarray(ext.forward_from(low, m_in), np.float32))
        else:
            parts.append(np.asarray(ext.transform(stacks), np.float32))
    return np.concatenate(parts), cache


def anneal(ext: Any, cache: np.ndarray, cfg: Any, evaluate: Callable[[np.ndarray], tuple[float, dict]], progress: bool,
           resume: Any = None, checkpoint: Any = None) -> tuple[Any, dict[str, Any], np.ndarray]:
    """Stage 2's fine-tuning: simulated annealing (Fig. 3, eq. 19) of the dictionaries, maximising
    ``evaluate(code_features)``; returns (history, info, final code features). The extractor
    is left with the best state."""
    from sparsenav.training.annealing import simulated_annealing

    acfg = cfg.training.annealing
    layers, low = annealed_layers(ext, cfg)
    filter_layers = [int(lay) + 1 for lay in ext.filter_layers]
    all_filters = [np.array(f) for f in ext.get_filters()]
    idx = [i for i, lay in enumerate(filter_layers) if lay in layers]
    step = acfg.step_size

    def neighbour(state, rng):
        return [normalise_atoms(a + rng.uniform(-1.0, 1.0, a.shape).astype(a.dtype) * step) for a in state]

    def set_state(state) -> None:
        filt = list(all_filters)
        for i, a in zip(idx, state):
            filt[i] = a
        ext.set_filters(filt)

    def objective(state):
        set_state(state)
        return evaluate(np.asarray(ext.forward_from(low, cache), np.float32))

    res = simulated_annealing(objective, [all_filters[i] for i in idx], acfg, neighbour=neighbour,
                              rng=acfg.random_state, progress=progress, resume=resume, checkpoint=checkpoint)
    set_state(res.best_state)
    it = max(1, res.iterations - res.start_iteration)
    info = dict(iterations=int(res.iterations), resumed_from=int(res.start_iteration), interrupted=bool(res.interrupted),
                seconds=res.seconds, seconds_per_iteration=res.seconds / it, best_j=res.best_value, layers=layers)
    return res.history, info, np.asarray(ext.forward_from(low, cache), np.float32)


def freeze(ext: Any, cfg: Any) -> tuple[dict[str, np.ndarray], dict[str, Any], Any]:
    """(arrays, metadata, the extractor rebuilt from them): see the module docstring."""
    from sparsenav.features.network import ConvSparseExtractor

    arrays = {k: np.array(v) for k, v in ext.to_arrays().items()}
    meta = ext.metadata()
    return arrays, meta, ConvSparseExtractor.from_arrays(cfg.extractor, arrays, meta)


def recompute(ext: Any, ts: Any, cfg: Any, cache: np.ndarray | None) -> np.ndarray:
    """The code features of the training samples with ``ext`` (from the cache when there is one)."""
    if cache is not None:
        low = annealed_layers(ext, cfg)[1]
        return np.asarray(ext.forward_from(low, cache), np.float32)
    return np.concatenate([np.asarray(ext.transform(st), np.float32)
                           for _, st in _iter_batches(ts, cfg.extractor.k1, False, "")])


def reference_complexity(ext: Any, cfg: Any) -> int:
    """C_min of a single training: this architecture at the smallest K1 of the sweep and the smallest K2."""
    c = cfg.extractor
    k1_min = min(min(cfg.training.sweep.k1s), c.k1)
    k2_min = int(np.min(ext.k2_))
    return int(ext.complexity_of(k1_min, k2_min, ext.input_shape, c.layer1_kernels, c.kernels, c.strides,
                                 c.n_nonzero, c.sign_split, c.omp_tol is not None))
