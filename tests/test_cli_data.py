"""``sparsenav info`` and ``sparsenav dump-config`` end to end (exit codes, no traceback)."""

from __future__ import annotations

import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

import sparsenav.cli.data_cmds  # noqa: F401 - registers the commands
from sparsenav.cli.common import app
from sparsenav.config import RootConfig

runner = CliRunner()


def _run(*args: str):
    return runner.invoke(app, list(args))



@pytest.mark.realdata
def test_info_kitti_07(kitti_root):
    res = _run("info", "--kitti", str(kitti_root), "--sequence", "07")
    assert res.exit_code == 0, res.output
    out = res.stdout
    assert out.startswith("kitti/07\n")
    for text in ("frames        160", "1226 x 370", "fx=707.091", "none (pinhole)", "ground truth  yes, 160 poses",
                 "path length   90.", "9.6"):
        assert text in out
    res = _run("info", "--kitti", str(kitti_root), "--sequence", "07[80:160]")
    assert res.exit_code == 0 and "kitti/07[80:160]" in res.stdout and "frames        80" in res.stdout


@pytest.mark.realdata
def test_info_euroc(euroc_dir):
    res = _run("info", "--asl", str(euroc_dir))
    assert res.exit_code == 0, res.output
    for text in ("frames        40", "752 x 480", "20.000 Hz", "radtan [-0.283408 0.0739591 0.00019359 1.76187e-05]",
                 "ground truth  yes, 40 poses", "1403715273.262143 .. 1403715275.212143"):
        assert text in res.stdout


def test_info_image_folder_assumed_camera(tmp_path):
    d = tmp_path / "frames"
    d.mkdir()
    for i in range(3):
        cv2.imwrite(str(d / f"{i:04d}.png"), np.full((20, 40), i * 40, np.uint8))
    res = _run("info", "--images", str(d))
    assert res.exit_code == 0, res.output
    assert "fx=36.000 fy=36.000 cx=19.500 cy=9.500 (assumed)" in res.stdout
    assert "ground truth  no" in res.stdout and "10.000 Hz" in res.stdout


@pytest.mark.parametrize(
    "args, code, words",
    [
        (["info", "--kitti", "/nonexistent/kitti", "--sequence", "07"], 1, "KITTI root /nonexistent/kitti does not exist"),
        (["info", "--images", "/nonexistent/frames"], 1, "does not exist"),
        (["info", "--kitti", "/x", "--sequence", "07", "--frames", "abc"], 2, "not of the form A:B"),
        (["info", "--sequence", "07"], 2, "--sequence needs --kitti"),
        (["info"], 2, "No data source given"),
        (["info", "--bogus"], 2, "No such option"),
        (["dump-config", "--set", "elm.nonexistent=3"], 2, "unknown configuration key"),
        (["dump-config", "--set", "novalue"], 2, "section.key=value"),
        (["dump-config", "--config", "/nonexistent.yaml"], 2, "does not exist"),
    ],
)
def test_error_exit_codes(args, code, words):
    res = _run(*args)
    assert res.exit_code == code, res.output
    assert words in res.output
    assert "Traceback" not in res.output


@pytest.mark.realdata
def test_info_frame_range_outside(kitti_root):
    res = _run("info", "--kitti", str(kitti_root), "--sequence", "07", "--frames", "100:400")
    assert res.exit_code == 2 and "outside the 160 frames of kitti/07" in res.output


def test_dump_config_defaults_overrides_and_file(tmp_path):
    res = _run("dump-config")
    assert res.exit_code == 0
    assert yaml.safe_load(res.stdout) == RootConfig().model_dump(mode="json")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("preprocess:\n  width: 128\n")
    res = _run("dump-config", "--config", str(cfg), "--set", "preprocess.height=96")
    assert res.exit_code == 0, res.output
    d = yaml.safe_load(res.stdout)
    assert d["preprocess"]["width"] == 128 and d["preprocess"]["height"] == 96
    out = tmp_path / "sub" / "dumped.yaml"
    res = _run("dump-config", "--set", "preprocess.width=64", "--out", str(out))
    assert res.exit_code == 0 and yaml.safe_load(out.read_text())["preprocess"]["width"] == 64


def test_help_has_example():
    for cmd in ("info", "dump-config"):
        res = _run(cmd, "--help")
        assert res.exit_code == 0 and "Example: sparsenav" in res.stdout


def test_module_entry_point_no_traceback(tmp_path):
    p = subprocess.run([sys.executable, "-m", "sparsenav", "info", "--images", str(tmp_path / "none")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 1
    assert "error:" in p.stderr and "does not exist" in p.stderr and "Traceback" not in p.stderr + p.stdout
