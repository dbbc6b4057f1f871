"""CLI train / sweep / run on a few real KITTI frames with a reduced configuration."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app

REDUCED = [
    "preprocess.width=48", "preprocess.height=48", "extractor.k1=3",
    "extractor.gscng.n_patches=300", "extractor.gscng.max_epochs=2", "extractor.gscng.max_nodes=10",
    "training.annealing.epochs_max=3", "training.annealing.elm_hidden=10",
    "elm.max_hidden=20", "classifier.n_estimators=2", "labels.n_per_class=6", "labels.lookahead=4",
]


def _sets():
    out = []
    for s in REDUCED:
        out += ["--set", s]
    return out


runner = CliRunner()


@pytest.fixture(scope="module")
def cli_model(kitti_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "m.npz"
    r = runner.invoke(app, ["train", "--kitti", str(kitti_root), "--sequence", "07[0:24]", "--sequence", "00[0:12]",
                            "--mirror", "--no-progress", "--out", str(out)] + _sets())
    assert r.exit_code == 0, r.output
    return out, r.output


@pytest.fixture(scope="module")
def cli_codes_model(kitti_root, tmp_path_factory):
    """The paper's preset: sparse codes, GSCNG, annealing."""
    out = tmp_path_factory.mktemp("cli") / "codes.npz"
    r = runner.invoke(app, ["train", "--kitti", str(kitti_root), "--sequence", "07[0:24]", "--preset", "paper",
                            "--no-progress", "--out", str(out)] + _sets())
    assert r.exit_code == 0, r.output
    return out, r.output


def test_cli_train_writes_model_and_summary(cli_model):
    out, text = cli_model
    assert out.is_file() and out.with_suffix(".yaml").is_file()
    s = json.loads(out.with_suffix(".summary.json").read_text())
    assert s["sources"] == ["kitti/07[0:24]", "kitti/00[0:12]"]
    assert "mirror" in s["augmentation"] and s["features"] == "motion"
    assert s["validation"] == "leave one training sequence out"
    for key in ("features", "J", "training time", "annealing", "ELM"):
        assert key in text


def test_cli_train_paper_preset(cli_codes_model):
    out, text = cli_codes_model
    s = json.loads(out.with_suffix(".summary.json").read_text())
    assert s["features"] == "codes" and s["annealing"]["iterations"] == 3 and len(s["k2"]) >= 3
    assert "K2 per bank" in text


def test_cli_run_with_trained_model(cli_model, kitti_root, tmp_path):
    out, _ = cli_model
    r = runner.invoke(app, ["run", "--model", str(out), "--kitti", str(kitti_root), "--sequence", "07[24:40]",
                            "--jsonl", "off", "--no-progress", "--out", str(tmp_path / "run"), "--lengths", "5"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "run" / "poses_kitti.txt").is_file()
    poses = np.loadtxt(tmp_path / "run" / "poses_kitti.txt")
    assert poses.shape == (16, 12) and np.all(np.isfinite(poses))


def test_cli_init_retrains_decision_rules(cli_codes_model, kitti_root, tmp_path):
    out, _ = cli_codes_model
    new = tmp_path / "re.npz"
    r = runner.invoke(app, ["train", "--kitti", str(kitti_root), "--sequence", "07[40:64]", "--init", str(out),
                            "--no-progress", "--out", str(new)] + _sets())
    assert r.exit_code == 0, r.output
    s = json.loads(new.with_suffix(".summary.json").read_text())
    assert s["init"] is True and s["timings"]["stage1_gscng_s"] == 0.0


def test_cli_errors_are_one_sentence(tmp_path, kitti_root):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    r = runner.invoke(app, ["train", "--kitti", str(kitti_root), "--sequence", "07[0:20]", "--init", str(bad),
                            "--out", str(tmp_path / "x.npz")])
    assert r.exit_code == 1 and "damaged" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["train", "--kitti", str(kitti_root), "--sequence", "07", "--out", str(tmp_path / "x.txt")])
    assert r.exit_code == 2 and ".npz" in r.output
    r = runner.invoke(app, ["train", "--out", str(tmp_path / "x.npz")])
    assert r.exit_code == 2 and "No data source" in r.output
    r = runner.invoke(app, ["sweep", "--synthetic", "--nus", "0.6,abc", "--out", str(tmp_path / "sw")])
    assert r.exit_code == 2 and "--nus" in r.output
