"""The main job (``sparsenav demo``) end to end on its reduced (quick) configuration."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.config import RootConfig
from sparsenav.errors import UsageError
from sparsenav.experiments.main_job import MAIN_JOB_ANNEALING, find_kitti, main_job_config


@pytest.mark.slow
def test_main_job_quick_runs_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    r = CliRunner().invoke(app, ["demo", "--quick", "--synthetic", "--no-progress", "--out", str(out)])
    assert r.exit_code == 0, r.output
    demo = json.loads((out / "demo.json").read_text())
    assert demo["quick"] is True and "synthetic" in demo["data"]
    assert demo["timings_s"]["total"] > 0 and "sweep" in demo["timings_s"]
    for proto in demo["protocols"]:
        s = json.loads((out / proto / "summary.json").read_text())
        assert {row["method"] for row in s["rows"]} >= {"model", "corrector", "orb100", "floor"}
    assert (out / "sweep" / "table.csv").is_file()
    assert len((out / "stream" / "frames.jsonl").read_text().splitlines()) > 10
    md = (out / "report" / "report.md").read_text()
    for head in ("Table 1", "Table 2", "Table 3", "Fig. 4", "Fig. 5", "Fig. 6", "Real-time streaming run"):
        assert head in md, head
    assert "reduced (quick) configuration" in md and "(best J)" in md
    assert "not redone" not in md.split("## Table 3")[0]  # Table 1 and 2 are redone
    for rel in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md):
        assert (out / "report" / rel).is_file(), rel
    assert (out / "report" / "report.html").read_text().count("<img") >= 4


def test_main_job_configuration():
    quick = main_job_config(None, quick=True)
    assert quick.preprocess.width == 48 and quick.training.annealing.epochs_max < 10
    full = main_job_config(None, quick=False)
    assert full.preprocess.width == 200 and full.extractor.k1 == 5 and full.extractor.gscng.nu == RootConfig().extractor.gscng.nu
    assert MAIN_JOB_ANNEALING["paper"] == 3000  # the paper protocol keeps the paper's iterations


def test_user_values_win_over_the_main_job_reductions_and_only_they(tmp_path: Path) -> None:
    from sparsenav.config import user_sets_key

    full = main_job_config(None, quick=False)
    assert full.extractor.gscng.n_patches == 8000 and full.extractor.gscng.max_nodes == 64  # the reductions
    one = main_job_config(None, quick=False, overrides=["baseline.estimator=magsac"])
    assert one.baseline.estimator == "magsac"
    assert one.model_dump(exclude={"baseline"}) == full.model_dump(exclude={"baseline"})  # nothing else moved
    cap = main_job_config(None, quick=False, overrides=["extractor.gscng.max_nodes=32"])
    assert cap.extractor.gscng.max_nodes == 32 and cap.extractor.gscng.n_patches == 8000
    f = tmp_path / "c.yaml"
    f.write_text("training:\n  annealing:\n    epochs_max: 7\nextractor:\n  gscng:\n    n_patches: 5000\n")
    filed = main_job_config(None, quick=False, config_file=f)
    assert filed.extractor.gscng.n_patches == 5000 and filed.extractor.gscng.max_nodes == 64
    assert user_sets_key(f, [], "training.annealing.epochs_max")
    assert not user_sets_key(f, [], "training.annealing.c")
    assert user_sets_key(None, ["training.annealing.epochs_max=5"], "training.annealing.epochs_max")
    assert not user_sets_key(None, ["baseline.estimator=usac"], "training.annealing.epochs_max")
    given = RootConfig()
    assert main_job_config(given, quick=False).extractor.gscng.n_patches == given.extractor.gscng.n_patches


def test_given_kitti_root_must_exist(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="not a KITTI odometry root"):
        find_kitti(tmp_path / "nope")


def test_help_says_what_each_command_does_with_an_example():
    for cmd in (["run"], ["report"], ["demo"], ["bench", "pipeline"]):
        r = CliRunner().invoke(app, cmd + ["--help"])
        assert r.exit_code == 0 and "Example:" in r.output, cmd
