"""``bench pipeline``'s streaming worker, run as the benchmark runs it (a fresh subprocess)."""

from __future__ import annotations

import pytest

from sparsenav.baseline.orb import ESTIMATORS
from sparsenav.bench.pipeline import _run_worker
from sparsenav.data.preprocess import prepare
from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.training.model import NavigationModel


@pytest.mark.slow
def test_worker_times_the_model_and_orb_with_every_estimator(tmp_path, tiny_config):
    seq = SyntheticFlight(length=40, seed=3)
    cfg = tiny_config(**{"baseline.estimator": "magsac"})
    model = tmp_path / "m.npz"
    NavigationModel(cfg).fit([prepare(seq, cfg.preprocess, progress=False, motion=cfg.motion)], progress=False).save(model)
    source = {"kind": "synthetic", "length": 40, "seed": 3, "frames": [None, None]}
    r = _run_worker({"model": str(model), "source": source, "frames": 12, "max_s": 0.0, "time_orb": True})
    assert r["mode"] == "standalone" and r["same_thread_stream_rounds"] == 1
    assert r["same_thread"]["n"] == 12 - 2  # frames before the first full K1 = 3 stack give no prediction
    assert r["same_thread"]["ms_per_frame_all_frames"] > 0
    assert r["orb_estimator"] == "magsac"
    assert set(r["orb_by_estimator"]) == set(ESTIMATORS)
    for e, v in r["orb_by_estimator"].items():
        assert v["ms_per_frame_all_frames"] > 0, e
    assert r["orb_ms_per_frame"] == pytest.approx(r["orb_by_estimator"]["magsac"]["ms_per_frame"], nan_ok=True)
    assert 0 < r["peak_mb_after_imports"] <= r["peak_mb"]
    # the resident memory by kind: the process's own arrays and the mapped libraries, together at most the peak
    parts = r["rss_mb_at_end"]
    assert parts["anon"] > 0 and parts["file"] > 0
    assert parts["anon"] + parts["file"] + parts.get("shmem", 0.0) <= r["peak_mb"] + 1.0
