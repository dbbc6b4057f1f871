"""The nu x K1 sweep: Dask LocalCluster and local processes, table files, failing cells."""

from __future__ import annotations

import csv

import pytest

from sparsenav.config import load_config
from sparsenav.experiments.protocols import DataSpec

TINY = [
    "preprocess.width=40", "preprocess.height=40",
    "extractor.gscng.n_patches=300", "extractor.gscng.max_epochs=2", "extractor.gscng.max_nodes=10",
    "training.annealing.epochs_max=2", "training.annealing.elm_hidden=10",
    "elm.max_hidden=20", "classifier.n_estimators=2", "labels.n_per_class=6", "labels.lookahead=5",
]
SPEC = DataSpec("synthetic", length=36, seed=2)


def test_sweep_on_dask_local_cluster(tmp_path):
    from dask.distributed import Client, LocalCluster

    from sparsenav.experiments.sweep import run_sweep

    cfg = load_config(None, TINY, preset="paper")
    with LocalCluster(n_workers=1, threads_per_worker=2, processes=False, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        rows = run_sweep(cfg, [SPEC], nus=[0.6], k1s=[2, 3], out_dir=tmp_path, scheduler=client, progress=False)
    assert [(r["nu"], r["k1"]) for r in rows] == [(0.6, 2), (0.6, 3)]
    assert all(r["error"] is None for r in rows), [r.get("traceback") for r in rows]
    assert sum(r["best"] for r in rows) == 1
    assert min(r["c_ratio"] for r in rows) < 1.0 and max(r["c_ratio"] for r in rows) == pytest.approx(1.0)
    for r in rows:
        assert r["j"] == pytest.approx(r["e_ratio"] * r["eps_ratio"] * r["c_ratio"])
        assert (tmp_path / "cells" / f"0.6_{r['k1']}" / "model.npz").is_file()
        assert (tmp_path / "cells" / f"0.6_{r['k1']}" / "summary.json").is_file()
    md = (tmp_path / "table.md").read_text()
    assert "| ν | K1 | K2 |" in md and "(best)" in md
    table = list(csv.DictReader((tmp_path / "table.csv").open()))
    assert [t["k1"] for t in table] == ["2", "3"] and set(table[0]) >= {"nu", "k1", "k2", "e_ratio", "eps_ratio", "c_ratio", "j"}


def test_failing_cell_is_reported_local_processes(tmp_path):
    from sparsenav.experiments.sweep import run_sweep

    cfg = load_config(None, TINY, preset="paper")
    # K1 = 40 needs more frames than the 36 of the flight: that cell fails, the other one is kept
    rows = run_sweep(cfg, [SPEC], nus=[0.6], k1s=[2, 40], out_dir=tmp_path, workers=2, progress=False)
    ok = [r for r in rows if r["error"] is None]
    bad = [r for r in rows if r["error"] is not None]
    assert len(ok) == 1 and len(bad) == 1 and bad[0]["k1"] == 40
    assert ok[0]["best"] and ok[0]["c_ratio"] == pytest.approx(1.0)
    assert "failed" in (tmp_path / "table.md").read_text()


def test_train_cell_returns_the_model_and_writes_nothing(tmp_path, monkeypatch):
    """A cell runs where its worker is: it writes nothing there and returns the model file's bytes."""
    from sparsenav.experiments.protocols import spec_to_dict
    from sparsenav.experiments.sweep import train_cell
    from sparsenav.training.model import NavigationModel

    work = tmp_path / "worker"
    work.mkdir()
    monkeypatch.chdir(work)
    row = train_cell(load_config(None, TINY, preset="paper").model_dump(mode="json"), [spec_to_dict(SPEC)], 0.6, 2)
    assert row["error"] is None, row.get("traceback")
    assert list(work.iterdir()) == []
    (tmp_path / "m.npz").write_bytes(row["model_npz"])
    model = NavigationModel.load(tmp_path / "m.npz")
    assert model.config.extractor.k1 == 2 and row["summary"]["criterion"]["j"] == pytest.approx(row["j"])
