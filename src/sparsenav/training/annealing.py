"""Simulated annealing of Fig. 3 with the neighbour of eq. 19, maximising an objective.

The loop is Fig. 3 exactly::

    s_best = s_current = initial; T = T0
    for i = 1 .. epochs_max:
        s_i = neighbour(s_current)                 # eq. 19: s + U(-1, 1) * step_size, element-wise
        if f(s_i) >= f(s_current):  s_current = s_i;  if f(s_i) >= f(s_best): s_best = s_i
        elif exp((f(s_i) - f(s_current)) / T) > U(0, 1):  s_current = s_i
        T = c * T

Decision: the figure writes the exponent as ``(f(s_current) - f(s_i)) / T``, which is
positive in that branch (f(s_i) < f(s_current)) and would accept every worse state.
We use the Gibbs form ``exp((f(s_i) - f(s_current)) / T) < 1`` that the text describes
("randomly from the Gibbs distribution"): a worse state is accepted with probability
``exp(-Δ/T)``, ever less often as T cools.

A state is a numpy array, or a list / dict of numpy arrays. The objective returns a
float, or ``(value, factors)`` with ``factors`` a dict of floats (J's factors), which
the history keeps per iteration. The history has a row 0 for the initial state.

Ctrl-C (``KeyboardInterrupt``) during the loop returns the best state found so far
with ``interrupted=True`` (and writes the checkpoint when one is configured).
``resume`` (an ``AnnealingCheckpoint`` or the path of one) continues a run: current
and best state and value, T, iteration, the random generator's state and the history.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.config.training import AnnealingConfig
from sparsenav.errors import UsageError
from sparsenav.training.modelfile import load_container, pack_state, save_container, unpack_state

__all__ = [
    "AnnealingResult",
    "AnnealingCheckpoint",
    "simulated_annealing",
    "eq19_neighbour",
    "save_checkpoint",
    "load_checkpoint",
]

CHECKPOINT_FORMAT = "sparsenav.annealing-checkpoint"
CHECKPOINT_VERSION = 1

_BASE_KEYS = ("iteration", "T", "value", "current", "best", "accepted")


@dataclass
class AnnealingResult:
    best_state: Any
    best_value: float
    history: dict[str, np.ndarray]
    interrupted: bool = False
    current_state: Any = None
    current_value: float = float("nan")
    temperature: float = float("nan")
    iterations: int = 0
    best_factors: dict[str, float] = field(default_factory=dict)
    seconds: float = 0.0
    start_iteration: int = 0  #: iterations already done before this call (resume)


@dataclass
class AnnealingCheckpoint:
    current_state: Any
    current_value: float
    best_state: Any
    best_value: float
    temperature: float
    iteration: int
    rng_state: dict
    history: dict[str, list]
    best_factors: dict[str, float] = field(default_factory=dict)
    current_factors: dict[str, float] = field(default_factory=dict)


def _map(state: Any, fn: Callable[[np.ndarray], np.ndarray]) -> Any:
    if isinstance(state, np.ndarray):
        return fn(state)
    if isinstance(state, (list, tuple)):
        return [_map(s, fn) for s in state]
    if isinstance(state, dict):
        return {k: _map(v, fn) for k, v in state.items()}
    raise UsageError(f"An annealing state must be numpy arrays (or lists/dicts of them), got {type(state).__name__}.")


def _copy(state: Any) -> Any:
    return _map(state, lambda a: np.array(a, copy=True))


def eq19_neighbour(state: Any, rng: np.random.Generator, step_size: float) -> Any:
    """Eq. 19: every element moves by ``uniform(-1, 1) * step_size``."""
    return _map(state, lambda a: a + rng.uniform(-1.0, 1.0, size=a.shape).astype(a.dtype, copy=False) * step_size)


def _evaluate(objective: Callable, state: Any) -> tuple[float, dict[str, float]]:
    out = objective(state)
    if isinstance(out, tuple):
        value, factors = out
        return float(value), {k: float(v) for k, v in dict(factors).items()}
    return float(out), {}


def save_checkpoint(path: str | Path, ck: AnnealingCheckpoint) -> None:
    """Write a checkpoint (states as npz arrays, the rest as JSON) atomically."""
    a1, s_cur = pack_state(ck.current_state, "current")
    a2, s_best = pack_state(ck.best_state, "best")
    hist_arrays = {f"history/{k}": np.asarray(v, dtype=float) for k, v in ck.history.items()}
    meta = {
        "structure_current": s_cur,
        "structure_best": s_best,
        "current_value": ck.current_value,
        "best_value": ck.best_value,
        "temperature": ck.temperature,
        "iteration": ck.iteration,
        "rng_state": ck.rng_state,
        "history_keys": list(ck.history),
        "best_factors": ck.best_factors,
        "current_factors": ck.current_factors,
    }
    save_container(path, {**a1, **a2, **hist_arrays}, meta, CHECKPOINT_FORMAT, CHECKPOINT_VERSION)


def load_checkpoint(path: str | Path) -> AnnealingCheckpoint:
    arrays, meta = load_container(path, CHECKPOINT_FORMAT, CHECKPOINT_VERSION, what="annealing checkpoint")
    return AnnealingCheckpoint(
        current_state=unpack_state(arrays, meta["structure_current"], "current"),
        current_value=float(meta["current_value"]),
        best_state=unpack_state(arrays, meta["structure_best"], "best"),
        best_value=float(meta["best_value"]),
        temperature=float(meta["temperature"]),
        iteration=int(meta["iteration"]),
        rng_state=meta["rng_state"],
        history={k: arrays[f"history/{k}"].tolist() for k in meta["history_keys"]},
        best_factors=meta.get("best_factors", {}),
        current_factors=meta.get("current_factors", {}),
    )


def _rng_state_json(rng: np.random.Generator) -> dict:
    st = rng.bit_generator.state
    return _jsonable(st)


def _jsonable(o: Any) -> Any:
    if isinstance(o, dict):
        return {k: _jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer):
        return int(o)
    return o


def _restore_rng(st: dict) -> np.random.Generator:
    name = st.get("bit_generator", "PCG64")
    bg = getattr(np.random, name)()
    state = dict(st)
    if name == "MT19937" and isinstance(state.get("state"), dict):
        state["state"] = dict(state["state"])
        state["state"]["key"] = np.asarray(state["state"]["key"], dtype=np.uint32)
    bg.state = state
    return np.random.Generator(bg)


def simulated_annealing(
    objective: Callable[[Any], float | tuple[float, dict]],
    initial_state: Any,
    cfg: AnnealingConfig,
    neighbour: Callable[[Any, np.random.Generator], Any] | None = None,
    rng: np.random.Generator | int | None = None,
    progress: bool = True,
    callback: Callable[[int, dict], Any] | None = None,
    resume: AnnealingCheckpoint | str | Path | None = None,
    checkpoint: str | Path | None = None,
    desc: str = "annealing",
) -> AnnealingResult:
    """Maximise ``objective`` by Fig. 3 (see the module docstring).

    ``neighbour(state, rng)`` defaults to eq. 19 with ``cfg.step_size``. ``rng``: a
    generator or seed (default ``cfg.random_state``). ``callback(i, record)`` is called
    after every iteration; returning ``True`` stops the loop. ``checkpoint``: a path
    written every ``cfg.checkpoint_every`` iterations, at the end and on Ctrl-C.
    """
    if neighbour is None:
        step = cfg.step_size

        def neighbour(s: Any, g: np.random.Generator) -> Any:
            return eq19_neighbour(s, g, step)

    t_start = time.perf_counter()
    if resume is not None:
        ck = load_checkpoint(resume) if isinstance(resume, (str, Path)) else resume
        gen = _restore_rng(ck.rng_state)
        current, f_cur, cur_factors = _copy(ck.current_state), ck.current_value, dict(ck.current_factors)
        best, f_best, best_factors = _copy(ck.best_state), ck.best_value, dict(ck.best_factors)
        T, start = ck.temperature, ck.iteration
        history = {k: list(v) for k, v in ck.history.items()}
    else:
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(cfg.random_state if rng is None else rng)
        current = _copy(initial_state)
        f_cur, cur_factors = _evaluate(objective, current)
        best, f_best, best_factors = _copy(current), f_cur, dict(cur_factors)
        T, start = float(cfg.t0), 0
        history = {k: [] for k in _BASE_KEYS}
        for k in cur_factors:
            history[k] = []
        _append(history, 0, T, f_cur, f_cur, f_best, True, cur_factors)

    def make_ck(it: int) -> AnnealingCheckpoint:
        return AnnealingCheckpoint(current, f_cur, best, f_best, T, it, _rng_state_json(gen), history, best_factors, cur_factors)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.epochs_max, initial=start, desc=desc, unit="it", leave=True, dynamic_ncols=True)
    interrupted = False
    i = start
    rng_before = gen.bit_generator.state
    try:
        while i < cfg.epochs_max:
            i += 1
            cand = neighbour(current, gen)
            f_i, factors = _evaluate(objective, cand)
            accepted = False
            if f_i >= f_cur:
                accepted = True
                if f_i >= f_best:
                    best, f_best, best_factors = cand, f_i, factors
            elif math.exp(max(-700.0, (f_i - f_cur) / T)) > gen.uniform(0.0, 1.0):
                accepted = True
            if accepted:
                current, f_cur, cur_factors = cand, f_i, factors
            _append(history, i, T, f_i, f_cur, f_best, accepted, factors)
            T = cfg.c * T
            rng_before = gen.bit_generator.state  # the generator after the last completed iteration
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"J={f_cur:.5g} best={f_best:.5g} T={T:.3g}", refresh=False)
            if checkpoint is not None and i % cfg.checkpoint_every == 0:
                save_checkpoint(checkpoint, make_ck(i))
            if callback is not None and callback(i, {k: v[-1] for k, v in history.items()}) is True:
                break
    except KeyboardInterrupt:
        interrupted = True
        # the iteration in flight is dropped: history, states and the generator are as after
        # the last completed iteration, so a resumed run continues exactly
        i = int(history["iteration"][-1])
        gen.bit_generator.state = rng_before
    finally:
        if bar is not None:
            bar.close()
    if checkpoint is not None:
        save_checkpoint(checkpoint, make_ck(i))
    return AnnealingResult(
        best_state=best,
        best_value=f_best,
        history={k: np.asarray(v, dtype=float) for k, v in history.items()},
        interrupted=interrupted,
        current_state=current,
        current_value=f_cur,
        temperature=T,
        iterations=i,
        best_factors=best_factors,
        seconds=time.perf_counter() - t_start,
        start_iteration=start,
    )


def _append(history: dict[str, list], i: int, T: float, value: float, cur: float, best: float, acc: bool, factors: dict) -> None:
    history["iteration"].append(i)
    history["T"].append(T)
    history["value"].append(value)
    history["current"].append(cur)
    history["best"].append(best)
    history["accepted"].append(1.0 if acc else 0.0)
    for k in history:
        if k not in _BASE_KEYS:
            history[k].append(float(factors.get(k, float("nan"))))
