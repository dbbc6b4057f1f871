"""``train --init`` keeps the initial model's mode; ``run`` on assumed intrinsics warns, and refuses the corrector."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app

runner = CliRunner()

#: the tests' one addition to the tiny configuration (short synthetic flights)
LOOKAHEAD = {"labels.lookahead": 4}


def _run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _fit(tiny_config, mode: str, path):
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.synthetic import SyntheticFlight
    from sparsenav.training.model import NavigationModel

    cfg = tiny_config(**LOOKAHEAD, **{"training.mode": mode, "training.partner": "orb"})
    seq = SyntheticFlight(length=40, seed=3)
    prepared = prepare(seq, cfg.preprocess, progress=False, motion=cfg.motion)
    geo = None
    if mode == "corrector":  # any frame-aligned unit motions will do for these tests: the ground truth's
        t = np.asarray(prepared.targets(), float)
        geo = [t / np.maximum(np.linalg.norm(t[:, :2], axis=1, keepdims=True), 1e-9)]
    m = NavigationModel(cfg).fit([prepared], geo, progress=False)
    m.save(path)
    return path


@pytest.fixture(scope="module")
def models(tmp_path_factory, tiny_config):
    d = tmp_path_factory.mktemp("models")
    return {"standalone": _fit(tiny_config, "standalone", d / "standalone.npz"),
            "corrector": _fit(tiny_config, "corrector", d / "corrector.npz")}


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    from sparsenav.data.synthetic import SyntheticFlight

    seq = SyntheticFlight(length=24, seed=5)
    p = tmp_path_factory.mktemp("video") / "flight.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (seq.width, seq.height))
    assert w.isOpened()
    for i in range(len(seq)):
        w.write(cv2.cvtColor(seq.frame(i), cv2.COLOR_GRAY2BGR))
    w.release()
    return p


def test_train_init_keeps_the_corrector_mode(models, tmp_path, tiny_config):
    out = tmp_path / "re.npz"
    res = _run("train", "--synthetic", "--length", "40", "--seed", "4", "--init", models["corrector"], "--out", out,
               "--no-progress", *tiny_config.cli_sets(**LOOKAHEAD))
    assert res.exit_code == 0, res.output
    assert json.loads(out.with_suffix(".summary.json").read_text())["mode"] == "corrector"
    assert "training a corrector model (the mode of the --init model)" in res.stderr
    # --mode says otherwise: it wins, and the command says so
    out2 = tmp_path / "re2.npz"
    res = _run("train", "--synthetic", "--length", "40", "--seed", "4", "--init", models["corrector"], "--mode",
               "standalone", "--out", out2, "--no-progress", *tiny_config.cli_sets(**LOOKAHEAD))
    assert res.exit_code == 0, res.output
    assert json.loads(out2.with_suffix(".summary.json").read_text())["mode"] == "standalone"
    assert "training a standalone model (--mode; the --init model is corrector)" in res.stderr


def _assumed_warnings(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("warning:") and "assum" in ln]


def test_run_video_without_calib_warns_once(models, video, tmp_path):
    res = _run("run", "--model", models["standalone"], "--video", video, "--out", tmp_path / "o", "--jsonl", "off",
               "--no-progress")
    assert res.exit_code == 0, res.output
    w = _assumed_warnings(res.stderr)
    assert len(w) == 1, res.stderr
    assert "fx=288" in w[0] and "cx=159.5" in w[0] and "--calib" in w[0]


def test_run_corrector_refuses_assumed_intrinsics(models, video, tmp_path, monkeypatch):
    import sparsenav.runtime.stream as st

    def boom(*a, **k):
        raise AssertionError("streaming started")

    with monkeypatch.context() as mp:
        mp.setattr(st, "navigate", boom)
        res = _run("run", "--model", models["corrector"], "--video", video, "--out", tmp_path / "o", "--jsonl", "off",
                   "--no-progress")
    assert res.exit_code == 2, res.output
    err = res.stderr.strip().splitlines()[-1]
    assert err.startswith("error: ") and "--assume-intrinsics" in err and "--calib" in err
    assert not (tmp_path / "o").exists()
    res = _run("run", "--model", models["corrector"], "--video", video, "--out", tmp_path / "o", "--jsonl", "off",
               "--no-progress", "--assume-intrinsics")
    assert res.exit_code == 0, res.output
    assert len(_assumed_warnings(res.stderr)) == 1
    calib = tmp_path / "cam.yaml"
    calib.write_text("fx: 240\nfy: 240\ncx: 159.5\ncy: 119.5\n")
    res = _run("run", "--model", models["corrector"], "--video", video, "--calib", calib, "--out", tmp_path / "o2",
               "--jsonl", "off", "--no-progress")
    assert res.exit_code == 0, res.output
    assert not _assumed_warnings(res.stderr)


def test_train_on_images_without_calib_warns(tmp_path, tiny_config):
    """The motion features and both partners are in the camera's units: training on an image folder
    without a calibration says which intrinsics it assumes."""
    from sparsenav.data.synthetic import SyntheticFlight
    from sparsenav.io.posefiles import write_kitti_poses

    seq = SyntheticFlight(length=30, seed=6)
    d = tmp_path / "imgs"
    d.mkdir()
    for i in range(len(seq)):
        cv2.imwrite(str(d / f"{i:06d}.png"), seq.frame(i))
    write_kitti_poses(tmp_path / "poses.txt", seq.poses)
    res = _run("train", "--images", d, "--poses", tmp_path / "poses.txt", "--out", tmp_path / "m.npz", "--no-progress",
               *tiny_config.cli_sets(**LOOKAHEAD))
    assert res.exit_code == 0, res.output
    w = _assumed_warnings(res.stderr)
    assert len(w) == 1 and "--calib" in w[0], res.stderr
