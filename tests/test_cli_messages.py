"""Messages that used to mislead (issue 15), ``--version``, and the help of boolean flags."""

from __future__ import annotations

import re
from importlib.metadata import version

import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.io.posefiles import write_kitti_poses

runner = CliRunner()


def _run(*args):
    return runner.invoke(app, [str(a) for a in args], terminal_width=200)


def _error(res, code: int) -> str:
    assert res.exit_code == code, res.output
    assert "Traceback" not in res.output
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert lines and lines[-1].startswith("error: "), res.output
    return lines[-1]


def _poses(n: int, step: float = 1.0) -> np.ndarray:
    p = np.tile(np.eye(4), (n, 1, 1))
    p[:, 2, 3] = np.arange(n) * step
    return p


@pytest.mark.parametrize("args", [["--sequence", "07", "--frames", "50:10"], ["--sequence", "07[50:10]"],
                                  ["--sequence", "07", "--frames", "10:10"]])
def test_reversed_frame_range(tmp_path, args):
    err = _error(_run("info", "--kitti", tmp_path, *args), 2)
    assert ("reversed" in err or "is empty" in err) and "start" in err and "outside" not in err


def test_reversed_frame_range_of_a_sequence_view():
    from sparsenav.data.synthetic import SyntheticFlight
    from sparsenav.errors import UsageError

    with pytest.raises(UsageError, match="is reversed: the start"):
        SyntheticFlight(length=20).select(15, 5)
    with pytest.raises(UsageError, match="outside the 20 frames"):
        SyntheticFlight(length=20).select(5, 40)


def test_model_that_is_a_folder_names_the_model_files(tmp_path):
    d = tmp_path / "runs"
    (d / "paper").mkdir(parents=True)
    (d / "model.npz").write_bytes(b"x")
    (d / "corrector_model.npz").write_bytes(b"x")
    (d / "model.anneal.npz").write_bytes(b"x")  # a checkpoint, not a model
    err = _error(_run("run", "--model", d, "--synthetic", "--length", "20", "--out", tmp_path / "o",
                      "--jsonl", "off", "--no-progress"), 2)
    assert "is a folder" in err and "does not exist" not in err
    assert "model.npz" in err and "corrector_model.npz" in err and "anneal" not in err
    # one level down (the main job's runs/demo/<protocol>/model.npz)
    (d / "model.npz").unlink()
    (d / "corrector_model.npz").unlink()
    (d / "paper" / "model.npz").write_bytes(b"x")
    err = _error(_run("run", "--model", d, "--synthetic", "--length", "20", "--out", tmp_path / "o",
                      "--jsonl", "off", "--no-progress"), 2)
    assert "paper/model.npz" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    err = _error(_run("train", "--synthetic", "--length", "20", "--init", empty, "--out", tmp_path / "m.npz"), 2)
    assert "is a folder" in err and "no model file" in err


def test_eval_est_that_is_a_folder(tmp_path):
    write_kitti_poses(tmp_path / "gt.txt", _poses(5))
    (tmp_path / "run").mkdir()
    write_kitti_poses(tmp_path / "run" / "poses_kitti.txt", _poses(5))
    err = _error(_run("eval", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "run"), 2)
    assert "--est" in err and "is a folder" in err and "does not exist" not in err
    assert "poses_kitti.txt" in err


def test_eval_count_mismatch_names_gt_frames(tmp_path):
    write_kitti_poses(tmp_path / "gt.txt", _poses(50))
    write_kitti_poses(tmp_path / "est.txt", _poses(20))
    err = _error(_run("eval", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "est.txt"), 1)
    assert "--gt-frames 0:20" in err


def test_missing_kitti_sequence_lists_the_present_ones(tmp_path):
    for s in ("07", "00", "03"):
        (tmp_path / "sequences" / s).mkdir(parents=True)
    err = _error(_run("info", "--kitti", tmp_path, "--sequence", "05"), 1)
    assert "05" in err and "00, 03, 07" in err
    bare = tmp_path / "bare"
    bare.mkdir()
    err = _error(_run("info", "--kitti", bare, "--sequence", "05"), 1)
    assert "no sequences" in err


def test_boolean_flags_show_as_flags_in_help():
    for cmd in (["train"], ["run"], ["baseline"], ["sweep"], ["demo"], ["bench", "pipeline"], ["info"]):
        res = _run(*cmd, "--help")
        assert res.exit_code == 0, res.output
        assert "<bool>" not in res.stdout, (cmd, res.stdout)
    res = _run("train", "--help")
    assert re.search(r"--mirror\s+--no-mirror", res.stdout)


def test_version():
    res = _run("--version")
    assert res.exit_code == 0, res.output
    assert res.stdout.strip() == f"sparsenav {version('sparsenav')}"


def test_run_help_example_paths_are_the_main_jobs():
    from sparsenav.experiments.main_job import _kitti_plan

    res = _run("run", "--help")
    assert "kitti07-half" not in res.stdout
    paths = re.findall(r"runs/demo/([\w-]+)/(\w+\.npz)", res.stdout)
    assert paths, res.stdout
    names = {p["name"] for p in _kitti_plan(__import__("pathlib").Path("."))[0] if not p.get("reuse")}
    for proto, f in paths:
        assert proto in names and f in ("model.npz", "corrector_model.npz")


def test_a_value_after_a_flag_says_it_is_a_flag(tmp_path):
    res = _run("train", "--synthetic", "--mirror", "true", "--out", tmp_path / "m.npz")
    assert res.exit_code == 2 and "Traceback" not in res.output
    assert "--mirror is a flag and takes no value: write --mirror (or --no-mirror)" in res.output
    assert "unexpected extra argument" not in res.output
    res = _run("train", "--synthetic", "stray", "--out", tmp_path / "m.npz")  # other extra arguments: click's message
    assert res.exit_code == 2 and "unexpected extra argument" in res.output
