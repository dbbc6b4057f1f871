"""Growing sparse-coding neural gas (sparsenav.features.gscng)."""

import numpy as np
import pytest

from sparsenav.errors import DataError
from sparsenav.features.gscng import GSCNG


def _clusters(rng, dirs, n_per, spread):
    X = np.concatenate([d + spread * rng.normal(size=(n_per, dirs.shape[1])) for d in dirs])
    signs = rng.choice([-1.0, 1.0], size=(len(X), 1))  # (w'x)^2 ignores the sign
    return X * signs


def test_finds_known_directions():
    rng = np.random.default_rng(0)
    dirs = np.linalg.qr(rng.normal(size=(12, 12)))[0][:4]  # 4 orthonormal directions
    X = _clusters(rng, dirs, 500, 0.05)
    g = GSCNG(nu=0.9, random_state=1).fit(X)
    assert g.converged_ and g.fixed_.all()
    np.testing.assert_allclose(np.linalg.norm(g.atoms_, axis=1), 1.0, atol=1e-12)
    sim = (g.atoms_ @ dirs.T) ** 2  # (K, 4)
    assert np.all(sim.max(axis=0) > 0.95)  # every direction has an atom
    assert np.all(sim.max(axis=1) > 0.8)  # every atom sits on a direction
    assert 4 <= g.n_atoms_ <= 12


def test_more_nodes_for_larger_nu():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(3000, 6))
    ks = [GSCNG(nu=nu, random_state=0).fit(X).n_atoms_ for nu in (0.5, 0.7, 0.9)]
    assert ks[0] < ks[1] < ks[2]


def test_deterministic_for_seed_and_graph_consistent():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(2000, 9))
    a = GSCNG(nu=0.7, random_state=5).fit(X)
    b = GSCNG(nu=0.7, random_state=5).fit(X)
    np.testing.assert_array_equal(a.atoms_, b.atoms_)
    assert a.n_epochs_ == b.n_epochs_
    assert a.edges_.shape[1] == 2 and np.all(a.edges_ < a.n_atoms_)
    assert np.all((a.edge_ages_ >= 0) & (a.edge_ages_ <= a.max_epochs * len(X)))
    assert np.all(a.edge_ages_ <= a.a_max)


def test_max_epochs_guard_is_reported(caplog):
    rng = np.random.default_rng(4)
    X = rng.normal(size=(500, 30))
    with caplog.at_level("WARNING", logger="sparsenav.features.gscng"):
        g = GSCNG(nu=0.95, max_epochs=1, max_nodes=8, random_state=0).fit(X)
    assert not g.converged_ and g.n_epochs_ == 1 and g.n_atoms_ <= 8 and g.n_capped_ > 0
    (msg,) = [r.getMessage() for r in caplog.records if "max_epochs" in r.getMessage()]
    assert "max_epochs=1" in msg and "\n" not in msg


def test_max_epochs_notice_is_one_line_without_a_source_line():
    """Printed as a user sees it (no logging configured): one line, not a warning with file:line and code."""
    import subprocess
    import sys

    code = ("import numpy as np; from sparsenav.features.gscng import GSCNG; "
            "X = np.random.default_rng(4).normal(size=(500, 30)); "
            "GSCNG(nu=0.95, max_epochs=1, max_nodes=8, random_state=0).fit(X)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "max_epochs=1" in lines[0], r.stderr
    assert "Warning" not in lines[0] and ".py:" not in lines[0]


def test_bad_input():
    with pytest.raises(DataError):
        GSCNG().fit(np.zeros((10, 4)))
    with pytest.raises(DataError):
        GSCNG().fit(np.full((10, 4), np.nan))
