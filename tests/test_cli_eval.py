"""End-to-end tests of the ``baseline`` and ``eval`` commands."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav import geometry as g
from sparsenav.cli import app
from sparsenav.io.posefiles import read_kitti_poses, write_kitti_poses, write_tum_poses

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, [str(a) for a in args])


def _curvy(n: int = 80, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = np.column_stack([rng.normal(0, 0.05, n), 1.0 + rng.normal(0, 0.1, n), rng.normal(0, 0.03, n)])
    return g.integrate_motions(m)


def _one_line_error(res) -> str:
    err = res.stderr.strip().splitlines()[-1]
    assert err.startswith("error: ") and "Traceback" not in res.output + res.stderr
    return err


@pytest.mark.realdata
def test_baseline_end_to_end(kitti_root, tmp_path):
    out = tmp_path / "orb"
    res = _run("baseline", "--kitti", kitti_root, "--sequence", "07[0:30]", "--lengths", "5,10", "--out", out,
               "--no-progress")
    assert res.exit_code == 0, res.output + res.stderr
    for f in ("poses_kitti.txt", "poses_tum.txt", "metrics.json", "trajectory.png", "config.yaml"):
        assert (out / f).is_file(), f
    m = json.loads((out / "metrics.json").read_text())
    for k in ("t_err_pct", "r_err_deg_per_100m", "ate_m", "lengths_m", "frames", "ms_per_frame", "n_failed",
              "scale", "per_length", "rpe_trans_m", "rpe_rot_deg"):
        assert k in m, k
    assert m["frames"] == 30 and m["lengths_m"] == [5.0, 10.0] and m["scale"] == "ground-truth step length"
    assert np.isfinite(m["t_err_pct"]) and m["ms_per_frame"] > 0
    assert m["per_length"]["5"]["n"] > 0
    assert len(read_kitti_poses(out / "poses_kitti.txt")) == 30
    import yaml

    saved = yaml.safe_load((out / "config.yaml").read_text())
    assert saved["evaluation"]["lengths"] == [5.0, 10.0] and saved["baseline"]["nfeatures"] == 100
    assert "t_err" in res.stdout and "deg/100 m" in res.stdout
    # the written poses evaluate to the same numbers through `eval`
    gt = tmp_path / "gt.txt"
    write_kitti_poses(gt, read_kitti_poses(kitti_root / "poses" / "07.txt")[:30])
    ev = _run("eval", "--gt", gt, "--est", out / "poses_kitti.txt", "--lengths", "5,10", "--json", tmp_path / "e.json")
    assert ev.exit_code == 0, ev.output + ev.stderr
    e = json.loads((tmp_path / "e.json").read_text())
    assert e["t_err_pct"] == pytest.approx(m["t_err_pct"], rel=1e-6)
    assert e["r_err_deg_per_100m"] == pytest.approx(m["r_err_deg_per_100m"], rel=1e-5)
    ev2 = _run("eval", "--gt", kitti_root / "poses" / "07.txt", "--gt-frames", "0:30", "--est",
               out / "poses_kitti.txt", "--lengths", "5,10")
    assert ev2.exit_code == 0, ev2.output + ev2.stderr


@pytest.mark.realdata
def test_baseline_too_short_for_the_devkit_uses_the_length_rule(kitti_root, tmp_path):
    """Without --lengths a path shorter than the devkit's segments gets 10-80 % of it (issue 15): exit 0."""
    out = tmp_path / "orb"
    res = _run("baseline", "--kitti", kitti_root, "--sequence", "07[0:20]", "--out", out, "--no-progress",
               "--scale", "constant", "--speed", "0.6")
    assert res.exit_code == 0, res.output
    assert (out / "poses_kitti.txt").is_file() and (out / "trajectory.png").is_file()
    m = json.loads((out / "metrics.json").read_text())
    assert m["lengths_m"] and "10-80 %" in m["lengths_reason"] and np.isfinite(m["t_err_pct"])


def test_eval_gt_against_itself_is_zero(tmp_path):
    P = _curvy()
    f = tmp_path / "gt.txt"
    write_kitti_poses(f, P)
    res = _run("eval", "--gt", f, "--est", f, "--lengths", "10,20", "--json", tmp_path / "m.json")
    assert res.exit_code == 0, res.output + res.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["t_err_pct"] == pytest.approx(0, abs=1e-6) and m["ate_m"] == pytest.approx(0, abs=1e-6)
    assert m["r_err_deg_per_100m"] == pytest.approx(0, abs=1e-3)
    assert "t_err" in res.stdout


def test_eval_tum_association_by_timestamp(tmp_path):
    P = _curvy(60)
    t = np.arange(60) * 0.1
    write_tum_poses(tmp_path / "gt.tum", t, P)
    # estimate: every other frame, timestamps 4 ms off, expressed in another world frame
    G = g.se3(g.rodrigues(np.array([0.0, 0.5, 0.0])), [5.0, 0.0, -2.0])
    write_tum_poses(tmp_path / "est.tum", t[::2] + 0.004, G @ P[::2])
    res = _run("eval", "--gt", tmp_path / "gt.tum", "--est", tmp_path / "est.tum", "--lengths", "10",
               "--step", "1", "--json", tmp_path / "m.json")
    assert res.exit_code == 0, res.output + res.stderr
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["frames"] == 30 and "30 of 30" in m["association"]
    assert m["t_err_pct"] == pytest.approx(0, abs=1e-5) and m["ate_m"] == pytest.approx(0, abs=1e-5)
    far = _run("eval", "--gt", tmp_path / "gt.tum", "--est", tmp_path / "est.tum", "--max-dt", "0.001")
    assert far.exit_code == 1 and "timestamps" in _one_line_error(far)


def test_eval_bad_inputs(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    write_kitti_poses(a, _curvy(50))
    write_kitti_poses(b, _curvy(40))
    res = _run("eval", "--gt", a, "--est", b, "--lengths", "5")
    assert res.exit_code == 1 and "50 poses" in _one_line_error(res)
    res = _run("eval", "--gt", a, "--est", a, "--align", "affine")
    assert res.exit_code == 2 and "--align" in _one_line_error(res)
    res = _run("eval", "--gt", a, "--est", tmp_path / "missing.txt")
    assert res.exit_code == 1 and "missing.txt" in _one_line_error(res)
    res = _run("eval", "--gt", a, "--est", a, "--lengths", "100")  # a 50 m path: given lengths that do not fit
    assert res.exit_code == 1 and "--lengths" in _one_line_error(res)
    res = _run("eval", "--gt", a, "--est", a)  # no --lengths: the rule picks lengths that fit
    assert res.exit_code == 0 and "10-80 %" in res.stdout
    res = _run("eval", "--gt", a, "--est", a, "--lengths", "ten")
    assert res.exit_code == 2
    res = _run("eval", "--gt", a, "--est", a, "--gt-frames", "0:99")
    assert res.exit_code == 2


def test_baseline_bad_usage(tmp_path):
    res = _run("baseline", "--out", tmp_path / "x")
    assert res.exit_code == 2 and "No data source" in _one_line_error(res)
    res = _run("baseline", "--synthetic", "--length", "10", "--scale", "bogus", "--out", tmp_path / "x")
    assert res.exit_code == 2 and "scale" in _one_line_error(res)
    res = _run("baseline", "--synthetic", "--length", "10", "--integrate", "euler", "--out", tmp_path / "x")
    assert res.exit_code == 2


def test_plots_write_pngs(tmp_path):
    import cv2

    from sparsenav.errors import DataError
    from sparsenav.plots import plot_curve, plot_segment_errors, plot_trajectories, plot_trajectory_panels

    gt, est = _curvy(40, 1), _curvy(40, 2)
    plot_trajectories(tmp_path / "t.png", gt, {"a": est, "b": gt}, title="x")
    plot_trajectories(tmp_path / "nogt.png", None, {"a": est})
    plot_trajectory_panels(tmp_path / "p.png", gt, {"ORB": est, "model": gt, "corrector": est}, title="Fig. 5")
    per = {"10": {"t_err_pct": 5.0, "r_err_deg_per_100m": 9.0, "n": 3},
           "20": {"t_err_pct": None, "r_err_deg_per_100m": None, "n": 0}}
    plot_segment_errors(tmp_path / "s.png", {"ORB": per})
    plot_curve(tmp_path / "j.png", {"J": np.linspace(0, 1, 50)}, ylabel="J")
    for name in ("t", "nogt", "p", "s", "j"):
        img = cv2.imread(str(tmp_path / f"{name}.png"))
        assert img is not None and img.shape[0] > 100 and img.std() > 1, name
    wide = cv2.imread(str(tmp_path / "p.png"))
    assert wide.shape[1] > 2 * wide.shape[0]  # three panels side by side
    assert not list(tmp_path.glob(".*.tmp"))  # atomic: no temporary files left
    with pytest.raises(DataError):
        plot_trajectory_panels(tmp_path / "e.png", gt, {})
    with pytest.raises(DataError):
        plot_trajectories(tmp_path / "e.png", gt, {"bad": np.zeros((3, 3))})
