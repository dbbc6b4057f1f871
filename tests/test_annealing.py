"""Simulated annealing (Fig. 3, eq. 19): acceptance rule, cooling, best state, Ctrl-C, resume."""

import math

import numpy as np
import pytest

from sparsenav.config.training import AnnealingConfig
from sparsenav.training.annealing import (
    eq19_neighbour,
    load_checkpoint,
    simulated_annealing,
)


def test_eq19_neighbour_elementwise_range():
    rng = np.random.default_rng(0)
    s = [np.zeros((50, 40)), {"a": np.ones(1000)}]
    n = eq19_neighbour(s, rng, 0.001)
    d0 = n[0] - s[0]
    d1 = n[1]["a"] - 1.0
    assert np.all(np.abs(d0) <= 0.001) and np.all(np.abs(d1) <= 0.001)
    assert d0.std() == pytest.approx(0.001 / math.sqrt(3), rel=0.05)  # U(-1,1) * step
    assert len(np.unique(d0)) == d0.size  # independent per element
    assert np.all(s[0] == 0)  # the input is not modified


def test_accepts_every_improvement_and_cools():
    cfg = AnnealingConfig(epochs_max=50, c=0.9, t0=10.0)
    res = simulated_annealing(lambda s: float(s[0]), np.zeros(1), cfg,
                              neighbour=lambda s, g: s + 1.0, progress=False)
    h = res.history
    assert np.all(h["accepted"][1:] == 1)
    assert res.best_value == 50.0 and res.best_state[0] == 50.0
    np.testing.assert_allclose(h["T"][1:], 10.0 * 0.9 ** np.arange(50))
    assert res.temperature == pytest.approx(10.0 * 0.9 ** 50)


def test_worse_states_accepted_with_gibbs_probability():
    # every candidate is worse than the current state by delta; T almost constant
    delta, T0, n = 0.5, 1.0, 4000
    cfg = AnnealingConfig(epochs_max=n, c=1 - 1e-12, t0=T0)
    res = simulated_annealing(lambda s: -delta * float(s[0]), np.zeros(1), cfg,
                              neighbour=lambda s, g: s + 1.0, rng=123, progress=False)
    acc = res.history["accepted"][1:]
    p = math.exp(-delta / T0)
    assert abs(acc.mean() - p) < 4 * math.sqrt(p * (1 - p) / n)
    # the best state stays the initial one
    assert res.best_value == 0.0 and res.best_state[0] == 0.0


def test_acceptance_falls_with_temperature():
    cfg = AnnealingConfig(epochs_max=400, c=0.98, t0=10.0)
    res = simulated_annealing(lambda s: -0.5 * float(s[0]), np.zeros(1), cfg,
                              neighbour=lambda s, g: s + 1.0, rng=1, progress=False)
    acc = res.history["accepted"][1:]
    assert acc[:50].mean() > 0.8 and acc[-100:].mean() == 0.0


def test_returns_best_state_of_noisy_search_and_factors():
    target = np.array([0.3, -0.2])

    def f(s):
        j = -float(np.sum((s - target) ** 2))
        return j, {"e_ratio": 1.0, "eps_ratio": -j}

    cfg = AnnealingConfig(epochs_max=300, step_size=0.05, t0=1e-3, c=0.98)
    res = simulated_annealing(f, np.zeros(2), cfg, rng=0, progress=False)
    vals = res.history["value"]
    assert res.best_value == pytest.approx(vals.max())
    assert f(res.best_state)[0] == pytest.approx(res.best_value)
    assert res.best_value > f(np.zeros(2))[0]
    assert "eps_ratio" in res.history and len(res.history["eps_ratio"]) == 301
    np.testing.assert_array_equal(res.history["best"], np.maximum.accumulate(res.history["best"]))


def test_seeded_reproducible():
    cfg = AnnealingConfig(epochs_max=30, step_size=0.1)
    f = lambda s: -float(np.sum(s ** 2))  # noqa: E731
    a = simulated_annealing(f, np.ones(3), cfg, rng=5, progress=False)
    b = simulated_annealing(f, np.ones(3), cfg, rng=5, progress=False)
    np.testing.assert_array_equal(a.best_state, b.best_state)
    np.testing.assert_array_equal(a.history["value"], b.history["value"])


def test_ctrl_c_keeps_best_and_resume_matches_uninterrupted(tmp_path):
    cfg = AnnealingConfig(epochs_max=60, step_size=0.1, t0=0.5, checkpoint_every=10)
    f = lambda s: -float(np.sum((s["w"] - 1.0) ** 2))  # noqa: E731
    full = simulated_annealing(f, {"w": np.zeros(4)}, cfg, rng=3, progress=False)

    calls = {"n": 0}

    def f_interrupt(s):
        calls["n"] += 1
        if calls["n"] == 26:  # initial + 24 iterations done, interrupted in the 25th
            raise KeyboardInterrupt
        return f(s)

    ck = tmp_path / "ck.npz"
    part = simulated_annealing(f_interrupt, {"w": np.zeros(4)}, cfg, rng=3, progress=False, checkpoint=ck)
    assert part.interrupted and part.iterations == 24
    assert part.best_value == pytest.approx(full.history["best"][24])
    loaded = load_checkpoint(ck)
    assert loaded.iteration == 24
    rest = simulated_annealing(f, None, cfg, progress=False, resume=ck)
    assert not rest.interrupted
    np.testing.assert_allclose(rest.history["value"], full.history["value"])
    np.testing.assert_allclose(rest.best_state["w"], full.best_state["w"])


def test_damaged_checkpoint_refused(tmp_path):
    from sparsenav.errors import ModelFileError

    p = tmp_path / "bad.npz"
    p.write_bytes(b"not a zip")
    with pytest.raises(ModelFileError, match="damaged"):
        load_checkpoint(p)
