"""Hover and standstill: a camera that does not move does not move the trajectory (real frames that do
not move: a KITTI frame repeated, and the stationary EuRoC clip), on the stream and the batch path, and
the per-frame JSON carries the ground estimate."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.data.base import Sequence
from sparsenav.data.kitti import KittiSequence
from sparsenav.data.preprocess import prepare
from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.runtime.stream import navigate, run_batch
from sparsenav.training.model import NavigationModel


class Repeated(Sequence):
    """Frame ``k`` of a sequence shown ``n`` times (a camera that does not move), then frames k+1.. of it."""

    def __init__(self, seq, k: int, n: int, then: int = 0) -> None:
        super().__init__()
        self.inner, self.k, self.n, self.then = seq, k, n, then
        self.camera = seq.camera
        self.name = f"{seq.name}#{k}x{n}"
        self.cache_key = f"repeated|{seq.cache_key}|{k}|{n}|{then}"
        self.timestamps = np.arange(n + then) * 0.1
        self.poses = None
        self.heights = np.full(n + then, 1.65)

    def _num_frames(self) -> int:
        return self.n + self.then

    def _read(self, i: int) -> np.ndarray:
        return self.inner.frame(self.k if i < self.n else self.k + 1 + (i - self.n))


@pytest.fixture(scope="module")
def model(tiny_config):
    cfg = tiny_config(**{"motion.width": 160, "augment.skip": []})
    seq = SyntheticFlight(length=50, seed=3, width=160, height=120)
    return NavigationModel(cfg).fit([prepare(seq, cfg.preprocess, progress=False, motion=cfg.motion)], progress=False)


@pytest.mark.realdata
def test_a_repeated_kitti_frame_does_not_move_the_trajectory(kitti_root, model):
    seq = Repeated(KittiSequence(kitti_root, "07"), 20, 8, then=6)
    results = list(navigate(seq, model))
    moving = [r.standstill for r in results[9:]]
    assert [r.standstill for r in results[1:8]] == [True] * 7 and not any(moving)
    for r in results[1:8]:
        assert np.all(r.motion == 0.0) and r.vz == 0.0
    np.testing.assert_array_equal(results[7].pose, np.eye(4))  # warm-up and ready frames alike
    d = results[10].to_dict()
    assert d["standstill"] is False and len(d["t_over_h"]) == 3 and len(d["ground_normal"]) == 3
    assert 0.0 <= d["ground_confidence"] <= 1.0 and d["height_m"] == pytest.approx(1.65)
    assert 0.0 <= d["ground_wall_overlap"] <= 1.0  # measured: the share a wall explains too
    assert d["t_over_h_carried"] is None or len(d["t_over_h_carried"]) == 3
    assert np.linalg.norm(d["t_over_h"]) > 0.05  # moving again: the ground estimate sees the car drive
    # the batch path gives the same trajectory
    batch = run_batch(seq, model, progress=False)
    np.testing.assert_allclose(batch.motions[1:8], 0.0)
    np.testing.assert_allclose(batch.poses, np.asarray([r.pose for r in results]), atol=1e-4)


@pytest.mark.realdata
def test_the_stationary_euroc_clip_stays_put_through_the_cli(euroc_dir, model, tmp_path):
    m = tmp_path / "m.npz"
    model.save(m)
    jl = tmp_path / "f.jsonl"
    r = CliRunner().invoke(app, ["run", "--model", str(m), "--asl", str(euroc_dir), "--camera-height", "1.0",
                                 "--jsonl", str(jl), "--no-progress", "--out", str(tmp_path / "run")])
    assert r.exit_code == 0, r.output
    lines = [json.loads(x) for x in jl.read_text().splitlines()]
    assert len(lines) == 40 and sum(x["standstill"] for x in lines[1:]) >= 38  # the drone sits still (< 1 mm a frame)
    end = np.array(lines[-1]["pose"]).reshape(3, 4)
    assert np.linalg.norm(end[:, 3]) < 0.05  # against ~0.7 m a frame of the training flight
