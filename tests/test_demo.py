"""The main job (``sparsenav demo``) end to end on its reduced (quick) configuration."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.config import RootConfig
from sparsenav.demo import MAIN_JOB_ANNEALING, find_kitti, main_job_config
from sparsenav.errors import UsageError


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


def test_given_kitti_root_must_exist(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="not a KITTI odometry root"):
        find_kitti(tmp_path / "nope")


def test_help_says_what_each_command_does_with_an_example():
    for cmd in (["run"], ["report"], ["demo"], ["bench", "pipeline"]):
        r = CliRunner().invoke(app, cmd + ["--help"])
        assert r.exit_code == 0 and "Example:" in r.output, cmd
