"""One rule for the segment lengths of every command, and the ground truth written beside the estimate."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.evaluation import metrics as M
from sparsenav.evaluation.metrics import DEFAULT_LENGTHS
from sparsenav.geometry import inv_se3
from sparsenav.io.posefiles import read_kitti_poses, read_tum_poses, write_kitti_poses

runner = CliRunner()


def _run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _line(n: int, step: float) -> np.ndarray:
    p = np.tile(np.eye(4), (n, 1, 1))
    p[:, 2, 3] = np.arange(n) * step
    p[:, 0, 3] = 0.1 * np.sin(np.arange(n) / 5.0) * step
    return p


@pytest.mark.parametrize("path, expected", [
    (1500.0, list(DEFAULT_LENGTHS)),
    (285.0, list(DEFAULT_LENGTHS)),          # KITTI 03 of ../shared/data: 100 and 200 m fit
    (145.0, [10, 20, 30, 40, 50, 60, 70, 80]),  # 00: only 100 m would fit
    (90.6, [9, 18, 27, 36, 45, 54, 63, 72]),  # 07
    (25.0, [2, 4, 6, 8, 10, 12, 14, 16]),
    (4.0, [1, 2, 3]),
    (1.3, [1]),
    (1.2, []),
    (0.006, []),  # the EuRoC clip
])
def test_default_lengths(path, expected):
    got = M.default_lengths(path)
    assert got == [float(x) for x in expected]
    assert all(x >= 1.0 for x in got) and all(x <= 0.8 * path or path > 200 for x in got)


def test_evaluate_poses_says_which_lengths_and_why():
    gt = _line(60, 1.5)  # ~88 m
    m = M.evaluate_poses(gt, gt.copy())
    assert m["lengths_m"] == [8.0, 16.0, 24.0, 32.0, 40.0, 48.0, 56.0, 64.0]
    assert "10-80 %" in m["lengths_reason"] and "devkit" in m["lengths_reason"]
    assert m["t_err_pct"] == pytest.approx(0.0, abs=1e-9)
    m = M.evaluate_poses(gt, gt.copy(), lengths=[5, 10], lengths_origin="--lengths")
    assert m["lengths_m"] == [5.0, 10.0] and m["lengths_reason"] == "given with --lengths"
    tiny = _line(20, 0.01)
    m = M.evaluate_poses(tiny, tiny.copy())
    assert m["t_err_pct"] is None and m["r_err_deg_per_100m"] is None and m["lengths_m"] == []
    assert "drift_note" in m and np.isfinite(m["ate_m"]) and np.isfinite(m["rpe_trans_m"])
    json.dumps(m, allow_nan=False)


@pytest.mark.realdata
def test_baseline_short_path_uses_the_rule_and_exits_0(kitti_root, tmp_path):
    out = tmp_path / "orb"
    res = _run("baseline", "--kitti", kitti_root, "--sequence", "07[0:20]", "--out", out, "--no-progress")
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["lengths_m"] and max(m["lengths_m"]) <= 0.8 * m["path_length_m"]
    assert "10-80 %" in m["lengths_reason"]
    assert m["lengths_reason"] in res.stdout
    # the ground truth of the evaluated frames beside the estimate, re-based like the estimate
    gt = read_kitti_poses(kitti_root / "poses" / "07.txt")[:20]
    gk = read_kitti_poses(out / "gt_poses_kitti.txt")
    np.testing.assert_allclose(gk, inv_se3(gt[0]) @ gt, atol=1e-6)
    t_gt, p_gt = read_tum_poses(out / "gt_poses_tum.txt")
    t_est, _ = read_tum_poses(out / "poses_tum.txt")
    np.testing.assert_allclose(t_gt, t_est)
    assert len(p_gt) == len(read_kitti_poses(out / "poses_kitti.txt")) == 20
    # `eval` of the two written files gives the command's own numbers, with no cutting by hand
    ev = _run("eval", "--gt", out / "gt_poses_kitti.txt", "--est", out / "poses_kitti.txt", "--json", tmp_path / "e.json")
    assert ev.exit_code == 0, ev.output
    e = json.loads((tmp_path / "e.json").read_text())
    assert e["lengths_m"] == m["lengths_m"] and e["t_err_pct"] == pytest.approx(m["t_err_pct"], rel=1e-6)


@pytest.mark.realdata
def test_baseline_no_length_fits_still_reports_ate(euroc_dir, tmp_path):
    out = tmp_path / "orb"
    res = _run("baseline", "--asl", euroc_dir, "--frames", "0:12", "--out", out, "--no-progress")
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["t_err_pct"] is None and np.isfinite(m["ate_m"])
    notices = [ln for ln in res.stderr.splitlines() if ln.startswith("notice:")]
    assert len(notices) == 1 and "t_err" in notices[0]
    assert (out / "gt_poses_tum.txt").is_file()


@pytest.mark.realdata
def test_baseline_explicit_lengths_that_do_not_fit_exit_1_after_writing(kitti_root, tmp_path):
    out = tmp_path / "orb"
    res = _run("baseline", "--kitti", kitti_root, "--sequence", "07[0:20]", "--lengths", "100,200", "--out", out,
               "--no-progress")
    assert res.exit_code == 1, res.output
    err = res.stderr.strip().splitlines()[-1]
    assert err.startswith("error: ") and "--lengths" in err
    m = json.loads((out / "metrics.json").read_text())  # nothing computed is lost
    assert m["t_err_pct"] is None and np.isfinite(m["ate_m"])


def test_eval_short_path_and_no_length(tmp_path):
    write_kitti_poses(tmp_path / "gt.txt", _line(40, 1.0))
    res = _run("eval", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "gt.txt", "--json", tmp_path / "m.json")
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "m.json").read_text())["lengths_m"] == [3.0, 6.0, 9.0, 12.0, 15.0, 18.0, 21.0, 24.0]
    write_kitti_poses(tmp_path / "tiny.txt", _line(10, 0.05))
    res = _run("eval", "--gt", tmp_path / "tiny.txt", "--est", tmp_path / "tiny.txt")
    assert res.exit_code == 0, res.output
    assert "ATE" in res.stdout and "not computed" in res.stdout


# --- run ------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def model_file(tmp_path_factory, tiny_config):
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.synthetic import SyntheticFlight
    from sparsenav.training.model import NavigationModel

    cfg = tiny_config()
    m = NavigationModel(cfg).fit([prepare(SyntheticFlight(length=50, seed=3), cfg.preprocess, progress=False, motion=cfg.motion)],
                                 progress=False)
    p = tmp_path_factory.mktemp("model") / "model.npz"
    m.save(p)
    return p


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    from sparsenav.data.synthetic import SyntheticFlight

    seq = SyntheticFlight(length=30, seed=5)
    d = tmp_path_factory.mktemp("images")
    for i in range(len(seq)):
        cv2.imwrite(str(d / f"{i:06d}.png"), seq.frame(i))
    write_kitti_poses(d / "poses.txt", seq.poses)
    return d


@pytest.mark.parametrize("batch", [False, True])
def test_run_writes_gt_and_uses_the_rule(model_file, folder, tmp_path, batch):
    out = tmp_path / "run"
    res = _run("run", "--model", model_file, "--images", folder, "--poses", folder / "poses.txt", "--jsonl", "off",
               "--no-progress", "--out", out, *(["--batch"] if batch else []))
    assert res.exit_code == 0, res.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["lengths_m"] and "10-80 %" in m["lengths_reason"] and m["lengths_reason"] in res.stderr
    est = read_kitti_poses(out / "poses_kitti.txt")
    gt = read_kitti_poses(out / "gt_poses_kitti.txt")
    assert gt.shape == est.shape
    np.testing.assert_allclose(gt[0], np.eye(4), atol=1e-9)
    assert json.loads((out / "run.json").read_text())["frames"] == len(gt)
    full = read_kitti_poses(folder / "poses.txt")
    frames = np.loadtxt(out / "turns.csv", delimiter=",", skiprows=1, usecols=0, dtype=int, ndmin=1)
    np.testing.assert_allclose(gt, inv_se3(full[frames[0]]) @ full[frames], atol=1e-6)
    t_gt, _ = read_tum_poses(out / "gt_poses_tum.txt")
    t_est, _ = read_tum_poses(out / "poses_tum.txt")
    np.testing.assert_allclose(t_gt, t_est)
