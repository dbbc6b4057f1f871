"""Every command checks its output locations before any work starts (issue 15).

An existing file where a folder is wanted, a folder where a file is wanted, a parent that is a
file or a folder without write permission: one sentence, exit code 2, and nothing has run (the
expensive step of each command is replaced by a function that fails the test if it is called).
"""

from __future__ import annotations

import os

import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.errors import UsageError

runner = CliRunner()


def _run(*args):
    return runner.invoke(app, [str(a) for a in args])


def _one_sentence(res, code: int = 2) -> str:
    text = res.output
    assert res.exit_code == code, text
    assert "Traceback" not in text, text
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), text
    return lines[0]


@pytest.fixture
def no_work(monkeypatch):
    """Replace each command's first expensive step by a failure."""

    def boom(*a, **k):
        raise AssertionError("work started before the output location was checked")

    import sparsenav.baseline.orb as orb
    import sparsenav.experiments.protocols as exps
    import sparsenav.training.model as pipe

    monkeypatch.setattr(orb, "run_orb", boom)
    monkeypatch.setattr(exps, "load_training_data", boom)
    monkeypatch.setattr(pipe.NavigationModel, "load", classmethod(lambda cls, p: boom()))
    return boom


@pytest.fixture
def a_file(tmp_path):
    f = tmp_path / "existing.txt"
    f.write_text("not a folder\n")
    return f


def test_baseline_out_is_a_file(no_work, a_file):
    err = _one_sentence(_run("baseline", "--synthetic", "--length", "20", "--out", a_file, "--no-progress"))
    assert str(a_file) in err and "is an existing file, not a folder" in err


def test_run_out_is_a_file(no_work, a_file, tmp_path):
    model = tmp_path / "m.npz"
    model.write_bytes(b"x")
    err = _one_sentence(_run("run", "--model", model, "--synthetic", "--length", "20", "--out", a_file,
                             "--no-progress", "--jsonl", "off"))
    assert "--out" in err and "not a folder" in err


def test_run_jsonl_is_a_folder(no_work, tmp_path):
    model = tmp_path / "m.npz"
    model.write_bytes(b"x")
    err = _one_sentence(_run("run", "--model", model, "--synthetic", "--length", "20", "--out", tmp_path / "o",
                             "--no-progress", "--jsonl", tmp_path))
    assert "--jsonl" in err and "is a folder" in err
    assert not (tmp_path / "o").exists()  # nothing created either


def test_report_out_is_a_file(a_file, tmp_path, monkeypatch):
    import sparsenav.report as rep

    def built(*a, **k):
        raise AssertionError("report built before the output location was checked")

    monkeypatch.setattr(rep, "build_report", built, raising=False)
    err = _one_sentence(_run("report", "--results", tmp_path, "--out", a_file))
    assert "not a folder" in err


def test_eval_json_is_a_folder(tmp_path):
    import numpy as np

    from sparsenav.io.posefiles import write_kitti_poses

    p = np.tile(np.eye(4), (5, 1, 1))
    p[:, 2, 3] = np.arange(5) * 2.0
    write_kitti_poses(tmp_path / "gt.txt", p)
    err = _one_sentence(_run("eval", "--gt", tmp_path / "gt.txt", "--est", tmp_path / "gt.txt", "--json", tmp_path))
    assert "--json" in err and "is a folder" in err


def test_train_out_below_a_file_fails_before_training(no_work, a_file):
    err = _one_sentence(_run("train", "--synthetic", "--length", "20", "--out", a_file / "m.npz", "--no-progress"))
    assert str(a_file) in err and "is a file, not a folder" in err


def test_train_sidecar_is_a_folder(no_work, tmp_path):
    (tmp_path / "m.summary.json").mkdir()
    err = _one_sentence(_run("train", "--synthetic", "--length", "20", "--out", tmp_path / "m.npz", "--no-progress"))
    assert "m.summary.json" in err and "is a folder" in err


def test_sweep_demo_dump_config_and_bench_check_their_outputs(no_work, a_file, tmp_path, monkeypatch):
    import sparsenav.experiments.main_job as demo

    monkeypatch.setattr(demo, "run_main_job", no_work)
    assert "not a folder" in _one_sentence(_run("sweep", "--synthetic", "--length", "20", "--out", a_file, "--no-progress"))
    assert "not a folder" in _one_sentence(_run("demo", "--synthetic", "--out", a_file, "--no-progress"))
    assert "is a folder" in _one_sentence(_run("dump-config", "--out", tmp_path))
    assert "is a folder" in _one_sentence(_run("bench", "pipeline", "--synthetic", "--json", tmp_path))
    assert "is a folder" in _one_sentence(_run("bench", "extractor", "--kitti", tmp_path, "--json", tmp_path))


@pytest.mark.skipif(os.name != "posix" or os.geteuid() == 0, reason="permissions are not enforced for root")
def test_folder_without_write_permission(tmp_path):
    from sparsenav.io.outputs_check import check_outputs

    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(UsageError, match="no permission to write"):
            check_outputs(folders=[("--out", ro / "sub")])
        with pytest.raises(UsageError, match="no permission to write"):
            check_outputs(files=[("--json", ro / "m.json")])
    finally:
        ro.chmod(0o755)


def test_check_outputs_accepts_what_can_be_written(tmp_path, a_file):
    from sparsenav.io.outputs_check import check_outputs

    check_outputs(folders=[("--out", tmp_path / "a" / "b"), ("--out", tmp_path)],
                  files=[("--json", tmp_path / "x" / "m.json"), ("--json", a_file), ("--jsonl", None)])
    assert not (tmp_path / "a").exists() and not (tmp_path / "x").exists()  # checked, not created


def test_os_errors_are_one_sentence(tmp_path, monkeypatch):
    """A write that fails anyway (disk full, a race) is one sentence, not a traceback."""
    import sparsenav.cli.data_cmds as dc

    def full(*a, **k):
        raise OSError(28, "No space left on device", str(tmp_path / "c.yaml"))

    monkeypatch.setattr(dc, "atomic_write_text", full)
    err = _one_sentence(_run("dump-config", "--out", tmp_path / "c.yaml"), code=1)
    assert "No space left on device" in err and "c.yaml" in err
