"""The main job's own lines on stderr: one overall progress line per step, one final line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from typer.testing import CliRunner


@pytest.fixture
def fake_stages(monkeypatch):
    """The main job with its expensive stages replaced: only its own logging is exercised."""
    import sparsenav.experiments.main_job as demo
    import sparsenav.experiments.protocols as experiments
    import sparsenav.experiments.sweep as sweep

    calls = []

    def run_protocol(name, train, ev, cfg, out_dir, lengths, progress=True, models=None, note="", models_from=None,
                     methods=None):
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        calls.append(name)
        return {"protocol": name, "rows": []}

    def run_loso(root, cfg, out_dir, progress=True, folds=None, lengths=None, methods=None):
        Path(out_dir).mkdir(parents=True, exist_ok=True)
        calls.append("loso")
        return {"protocol": "loso"}

    monkeypatch.setattr(experiments, "run_protocol", run_protocol)
    monkeypatch.setattr(experiments, "run_loso", run_loso)
    monkeypatch.setattr(sweep, "run_sweep", lambda *a, **k: None)
    monkeypatch.setattr(demo, "_stream_stage", lambda *a, **k: {})

    def flights(out, cfg, root, quick, progress, stage):
        stage("flights: (faked)")

    monkeypatch.setattr(demo, "_flights_stage", flights)
    return calls


def test_main_job_prints_step_i_of_n_and_one_final_line(fake_stages, tmp_path: Path, capsys) -> None:
    from sparsenav.experiments.main_job import run_main_job

    run_main_job(tmp_path / "out", synthetic=True, quick=True, progress=True)
    err = capsys.readouterr().err
    steps = re.findall(r"^\[main job\] step (\d+) of (\d+) \(\d+ s\): (.*)$", err, flags=re.M)
    n = len(fake_stages) + 4  # loso, protocols, sweep, flights, streaming, report
    assert [int(i) for i, _, _ in steps] == list(range(1, n + 1)) and {int(t) for _, t, _ in steps} == {n}
    assert fake_stages[0] == "loso" and steps[0][2].startswith("leave one sequence out (the headline)")
    protos = [what for _, _, what in steps if what.startswith("protocol ")]
    assert protos[0].startswith(f"protocol 1 of {len(fake_stages) - 1}, {fake_stages[1]}: train ")
    assert "(models of paper)" in protos[1]  # a protocol that reuses models says whose
    assert "done" not in err  # the caller prints the final line


def test_demo_command_prints_its_final_line_once(fake_stages, tmp_path: Path) -> None:
    from sparsenav.cli import app

    r = CliRunner().invoke(app, ["demo", "--quick", "--synthetic", "--out", str(tmp_path / "out")])
    assert r.exit_code == 0, r.output
    assert len(re.findall(r"done", r.output)) == 1 and "main job done; report:" in r.output
