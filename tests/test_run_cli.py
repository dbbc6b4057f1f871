"""``sparsenav run``: output files, JSON lines, mode check, Ctrl-C leaves a complete trajectory."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.data.preprocess import prepare
from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.io.posefiles import read_kitti_poses, read_tum_poses, write_kitti_poses
from sparsenav.training.model import NavigationModel


@pytest.fixture(scope="module")
def model_file(tmp_path_factory, tiny_config) -> Path:
    seq = SyntheticFlight(length=50, seed=3)
    cfg = tiny_config()
    m = NavigationModel(cfg).fit([prepare(seq, cfg.preprocess, progress=False, motion=cfg.motion)], progress=False)
    p = tmp_path_factory.mktemp("model") / "model.npz"
    m.save(p)
    return p


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    seq = SyntheticFlight(length=30, seed=5)
    d = tmp_path_factory.mktemp("images")
    for i in range(len(seq)):
        cv2.imwrite(str(d / f"{i:06d}.png"), seq.frame(i))
    write_kitti_poses(d / "poses.txt", seq.poses)
    return d


def test_run_writes_every_output(model_file, folder, tmp_path):
    out = tmp_path / "run"
    jl = tmp_path / "frames.jsonl"
    r = CliRunner().invoke(app, ["run", "--model", str(model_file), "--images", str(folder), "--poses",
                                 str(folder / "poses.txt"), "--lengths", "2,4,6", "--jsonl", str(jl),
                                 "--no-progress", "--out", str(out)])
    assert r.exit_code == 0, r.output
    lines = [json.loads(x) for x in jl.read_text().splitlines()]
    assert len(lines) == 30 and [x["frame"] for x in lines] == list(range(30))
    poses = read_kitti_poses(out / "poses_kitti.txt")
    t, tum = read_tum_poses(out / "poses_tum.txt")
    assert len(poses) == len(tum) == 30
    np.testing.assert_allclose(tum[:, :3, 3], poses[:, :3, 3], atol=1e-9)
    np.testing.assert_allclose(np.array(lines[-1]["pose"]).reshape(3, 4), poses[-1, :3, :], atol=1e-9)
    turns = (out / "turns.csv").read_text().splitlines()
    assert turns[0].startswith("frame,time,class,name,mu_forward") and len(turns) == 31
    m = json.loads((out / "metrics.json").read_text())
    for k in ("t_err_pct", "r_err_deg_per_100m", "ate_m", "lengths_m", "frames", "ms_per_frame", "turn_acc"):
        assert k in m, k
    assert m["lengths_m"] == [2.0, 4.0, 6.0] and m["frames"] == 30
    assert (out / "trajectory.png").stat().st_size > 1000
    info = json.loads((out / "run.json").read_text())
    assert info["n_skipped"] == 0 and info["frames"] == 30 and info["interrupted"] is False


def test_batch_run_gives_the_stream_poses(model_file, folder, tmp_path):
    args = ["run", "--model", str(model_file), "--images", str(folder), "--jsonl", "off", "--no-progress"]
    r1 = CliRunner().invoke(app, args + ["--out", str(tmp_path / "s")])
    r2 = CliRunner().invoke(app, args + ["--batch", "--out", str(tmp_path / "b")])
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.output + r2.output
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "s" / "poses_kitti.txt"),
                               read_kitti_poses(tmp_path / "b" / "poses_kitti.txt"), atol=1e-4)


def test_run_refuses_a_model_of_another_mode(model_file, folder, tmp_path):
    r = CliRunner().invoke(app, ["run", "--model", str(model_file), "--images", str(folder), "--mode", "corrector",
                                 "--out", str(tmp_path / "x")])
    assert r.exit_code == 2
    assert "trained in standalone mode, not corrector" in r.output
    assert "Traceback" not in r.output


def test_run_with_a_damaged_model_file_is_one_sentence(folder, tmp_path):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"no model here")
    r = CliRunner().invoke(app, ["run", "--model", str(bad), "--images", str(folder), "--out", str(tmp_path / "x")])
    assert r.exit_code == 1 and "error:" in r.output and "Traceback" not in r.output


def test_ctrl_c_leaves_a_complete_trajectory(model_file, tmp_path):
    out = tmp_path / "live"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen(
        [sys.executable, "-m", "sparsenav", "run", "--model", str(model_file), "--synthetic", "--length", "400",
         "--realtime", "--no-progress", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    lines = []
    try:
        deadline = time.time() + 60
        while len(lines) < 6 and time.time() < deadline:
            line = p.stdout.readline()
            if not line:
                break
            lines.append(line)
        assert len(lines) >= 6, p.stderr.read()
        p.send_signal(signal.SIGINT)
        rest, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    lines += [x for x in rest.splitlines() if x.strip()]
    assert p.returncode == 130, err
    assert "interrupted" in err
    poses = read_kitti_poses(out / "poses_kitti.txt")
    assert len(poses) == len(lines) < 400
    last = json.loads(lines[-1])
    np.testing.assert_allclose(np.array(last["pose"]).reshape(3, 4), poses[-1, :3, :], atol=1e-9)
    assert len((out / "turns.csv").read_text().splitlines()) == len(lines) + 1
    assert json.loads((out / "run.json").read_text())["interrupted"] is True
    assert (out / "metrics.json").is_file()


def test_a_drone_run_is_judged_against_its_planar_level_frame_truth(model_file, tmp_path):
    """``run`` on a drone flight (it climbs, pitches and rolls): the ground truth beside the estimate is the planar
    trajectory of the level frames, the one the navigator outputs (geometry.planar_ground_truth), not the 3-D
    camera poses whose climbs no planar estimate has."""
    from sparsenav.geometry import integrate_motions

    out = tmp_path / "run"
    r = CliRunner().invoke(app, ["run", "--model", str(model_file), "--synthetic", "--flight", "drone", "--length", "80",
                                 "--seed", "5", "--out", str(out), "--no-progress", "--jsonl", "off"])
    assert r.exit_code == 0, r.output
    gt = read_kitti_poses(out / "gt_poses_kitti.txt")
    fl = SyntheticFlight(80, seed=5, flight="drone")
    np.testing.assert_allclose(gt, integrate_motions(fl.motions), atol=1e-5)
    assert np.ptp(fl.poses[:, 1, 3]) > 0.5 and np.abs(gt[:, 1, 3]).max() < 1e-6
