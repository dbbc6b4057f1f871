"""The application layer's commands: ``sparsenav loso`` and ``sparsenav protocol``."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from sparsenav.cli import app

runner = CliRunner()


def test_unknown_protocol_and_methods_are_one_sentence(tmp_path):
    r = runner.invoke(app, ["protocol", "nosuch", "--out", str(tmp_path / "p")])
    assert r.exit_code == 2 and "Unknown protocol 'nosuch'" in r.output and "sparsenav loso" in r.output
    assert not (tmp_path / "p").exists()
    r = runner.invoke(app, ["loso", "--out", str(tmp_path / "l"), "--methods", "model,nope"])
    assert r.exit_code == 2 and "--methods takes" in r.output
    r = runner.invoke(app, ["loso", "--out", str(tmp_path / "l"), "--kitti", str(tmp_path / "none")])
    assert r.exit_code == 2 and "not a KITTI odometry root" in r.output
    assert "Traceback" not in r.output


def test_loso_command_runs_the_folds_on_the_real_frames(kitti_root, tmp_path):
    out = tmp_path / "loso"
    r = runner.invoke(app, ["loso", "--kitti", str(kitti_root), "--out", str(out), "--methods", "model", "--no-progress",
                            "--set", "augment.skip=[]", "--set", "augment.mirror=false", "--set", "elm.max_hidden=40"])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["protocol"] == "loso" and s["folds"] == ["00", "03", "07"]
    rows = {row["method"]: row for row in s["mean_rows"]}
    assert set(rows) == {"model", "orb100", "orb100_const", "floor", "planar_truth"}
    # KITTI's road pitches and rolls: the exact planar steps are not exact on the devkit metric, only against
    # the planar truth (the lowest r_err a planar trajectory can have, over 4 deg/100 m on these 10-50 m segments)
    assert rows["planar_truth"]["r_err_deg_per_100m"] > 4.0 and rows["planar_truth"]["t_err_pct"] > 0.5
    assert rows["planar_truth"]["t_err_planar_pct"] < 1e-9 and rows["planar_truth"]["r_err_planar_deg_per_100m"] < 1e-5
    assert rows["model"]["r_err_planar_deg_per_100m"] < rows["model"]["r_err_deg_per_100m"]
    # trained on two sequences, below the constant-motion floor on the third, in both errors
    assert rows["model"]["t_err_pct"] < rows["floor"]["t_err_pct"]
    assert rows["model"]["r_err_deg_per_100m"] < rows["floor"]["r_err_deg_per_100m"]
    for fold in ("00", "03", "07"):
        assert (out / fold / "model.npz").is_file() and (out / fold / "summary.json").is_file()
    assert "| model |" in r.output


@pytest.mark.parametrize("name", ["paper-unseen"])
def test_protocol_command_reuses_the_paper_models(kitti_root, tmp_path, name):
    out = tmp_path / "p"
    tiny = ["--set", "extractor.gscng.n_patches=600", "--set", "extractor.gscng.max_nodes=16", "--set",
            "training.annealing.epochs_max=3", "--set", "elm.max_hidden=30", "--set", "classifier.n_estimators=3",
            "--set", "preprocess.width=64", "--set", "preprocess.height=64"]
    r = runner.invoke(app, ["protocol", "paper", name, "--preset", "paper", "--kitti", str(kitti_root), "--out", str(out),
                            "--methods", "model", "--no-progress", *tiny])
    assert r.exit_code == 0, r.output
    assert (out / "results.md").is_file() and "#### paper:" in r.output and f"#### {name}:" in r.output
    s = json.loads((out / name / "summary.json").read_text())
    assert s["models_from"] == str(out / "paper") and not (out / name / "model.npz").exists()
