"""The report builder: every table and figure from results folders; absent parts reported, not fatal."""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
import pytest

from sparsenav.geometry import integrate_motions
from sparsenav.io.posefiles import write_kitti_poses
from sparsenav.report import PAPER_TABLE1, build_report, machine_info


def _poses(n: int, yaw: float, speed: float) -> np.ndarray:
    m = np.tile([0.0, speed, yaw], (n, 1))
    m[0] = np.nan
    return integrate_motions(m)


def _protocol(root: Path, name: str, train: list[str], ev: str, lengths: list[float], t_model: float,
              t_floor: float, history: bool = False, r_model: float | None = None, r_floor: float | None = None,
              model_yaw: float = 0.021, train_seconds: float = 12.5, model_file: bool = True) -> Path:
    d = root / name
    d.mkdir(parents=True)
    n = 60
    write_kitti_poses(d / "gt_poses_kitti.txt", _poses(n, 0.02, 0.7))
    rows = []
    for method, yaw, t in (("model", model_yaw, t_model), ("corrector", 0.0205, 3.0), ("orb100", 0.03, 12.0),
                           ("floor", 0.0, t_floor)):
        (d / method).mkdir()
        write_kitti_poses(d / method / "poses_kitti.txt", _poses(n, yaw, 0.7))
        r = 2 * t
        if method == "model" and r_model is not None:
            r = r_model
        if method == "floor" and r_floor is not None:
            r = r_floor
        rows.append({"method": method, "t_err_pct": t, "r_err_deg_per_100m": r, "ate_m": t / 10,
                     "turn_acc": 0.8 if method in ("model", "corrector") else None, "frames": n,
                     "ms_per_frame": 5.0})
    (d / "summary.json").write_text(json.dumps({"protocol": name, "train": train, "eval": ev, "lengths_m": lengths,
                                                "train_seconds": train_seconds, "rows": rows, "notes": ["a note"]}))
    if history:
        it = np.arange(31, dtype=float)
        best = np.maximum.accumulate(0.01 + 0.001 * np.sqrt(it))
        np.savez(d / "model.npz", **{"history/iteration": it, "history/best": best, "history/value": best,
                                      "history/e_ratio": best * 5})
    elif model_file:
        np.savez(d / "model.npz", weights=np.zeros(3))
    return d


@pytest.fixture
def results(tmp_path: Path) -> Path:
    root = tmp_path / "results"
    root.mkdir()
    _protocol(root, "paper", ["kitti/07[0:80]"], "kitti/07[0:160]", [10, 20, 30], 4.0, 20.0, history=True)
    _protocol(root, "cross", ["kitti/07[0:80]"], "kitti/00[100:200]", [10, 20], 25.0, 20.0, train_seconds=0.0,
              model_file=False)
    # the retrained model turns pi/2 more than the ground truth over the 59 steps: it ends 90 deg off
    _protocol(root, "retrain", ["kitti/00[0:100]"], "kitti/00[100:200]", [10, 20], 6.0, 20.0,
              model_yaw=0.02 + (np.pi / 2) / 59)
    sw = root / "sweep"
    sw.mkdir()
    (sw / "table.csv").write_text(
        "nu,k1,k2,e_ratio,eps_ratio,c_ratio,j,best,e_bar,eps,C,seconds,error\n"
        "0.6,3,12,0.2,0.5,1.0,0.1,False,0.2,0.02,1000,3.0,\n"
        "0.7,3,20,0.3,0.6,0.9,0.162,True,0.3,0.016,1100,3.1,\n")
    st = root / "stream"
    st.mkdir()
    (st / "run.json").write_text(json.dumps({"mode": "corrector", "frames": 80, "n_skipped": 1, "n_dropped": 0,
                                             "ms_per_frame": 9.5, "latency_ms_p50": 9.0, "latency_ms_p95": 12.0,
                                             "source": "kitti/07[80:160]"}))
    (root / "demo.json").write_text(json.dumps({
        "data": "real KITTI frames", "quick": False, "annealing_iterations": 150, "notes": ["sweep reduced"],
        "timings_s": {"total": 600.0}, "figures": {"fig5": ["paper"], "fig6a": ["cross"], "fig6b": ["retrain"]},
        "protocols": ["paper", "cross", "retrain"], "config_yaml": "extractor:\n  k1: 5\n"}))
    return root


def _section(text: str, head: str) -> str:
    """The Markdown between ``## head...`` and the next ``## ``."""
    i = text.index("## " + head)
    j = text.find("\n## ", i + 3)
    return text[i:] if j < 0 else text[i:j]


def test_report_has_every_table_and_figure(results: Path, tmp_path: Path) -> None:
    md, html = build_report(results, tmp_path / "report")
    text = md.read_text()
    for head in ("Summary", "Table 1", "Table 2", "Table 3", "Fig. 4", "Fig. 5", "Fig. 6", "Real-time streaming run",
                 "Configuration, versions, machine, timings"):
        assert "## " + head in text, head
    # the paper's numbers beside ours
    assert "0.057879" in text and "1.57" in text and "7.56" in text and "4.31" in text
    # the sweep's best cell is marked, our rows are there with the segment lengths stated
    assert "(best J)" in text and "0.162" in text
    assert "10, 20, 30 m" in text and "10, 20 m" in text
    # verdicts against the floor (retrain: beats it on both errors; cross: does not)
    assert "the standalone model **beats** the constant-motion floor" in text
    assert "the standalone model does **not** beat the constant-motion floor" in text
    assert "the corrector **beats** ORB-100 (GT step scale)" in text
    # machine, versions, config, timings
    assert machine_info()["cpu"] in text and "numpy" in text and "k1: 5" in text and "600.0" in text
    # every referenced figure exists beside the Markdown page
    imgs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    names = {Path(i).name for i in imgs}
    assert {"fig4_annealing.png", "fig4_j.png", "fig5_trajectories.png", "fig6a_0.png", "fig6b_0.png"} <= names
    for rel in imgs:
        assert (md.parent / rel).is_file() and (md.parent / rel).stat().st_size > 1000, rel
    h = html.read_text()
    assert h.startswith("<!DOCTYPE html>") and "<style>" in h and h.count("<table>") >= 8
    assert h.count("<img") == len(imgs)


def test_html_is_self_contained_and_the_pngs_stay_beside_it(results: Path, tmp_path: Path) -> None:
    md, html = build_report(results, tmp_path / "report")
    h = html.read_text()
    srcs = re.findall(r'<img[^>]*\ssrc="([^"]*)"', h)
    assert len(srcs) >= 5
    assert all(s.startswith("data:image/png;base64,") for s in srcs), [s[:40] for s in srcs]
    assert not re.search(r'(src|href)="(?!data:)[^"#]', h)  # no relative link of any kind
    # the embedded bytes are the PNG beside the page, which the Markdown links
    rel = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md.read_text())[0]
    assert base64.b64decode(srcs[0].split(",", 1)[1]) == (md.parent / rel).read_bytes()


def test_report_of_an_empty_folder_says_what_is_missing(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    md, html = build_report(tmp_path / "empty", tmp_path / "rep")
    text = md.read_text()
    assert "nothing the report uses" in text
    assert "nothing to summarise" in text
    assert "Table 1 is not redone here" in text
    assert "No annealing history was found" in text
    assert "No KITTI protocol was run" in text
    assert "Table 3 is not redone here" in text
    assert "Fig. 5 is not redone here" in text and "Fig. 6 is not redone here" in text
    assert str(PAPER_TABLE1[4][6]) in text  # the paper's table is still shown
    assert "Leave one sequence out" not in text
    assert html.is_file()


def test_damaged_parts_do_not_break_the_report(results: Path, tmp_path: Path) -> None:
    (results / "paper" / "model.npz").write_bytes(b"not a zip")
    (results / "cross" / "model" / "poses_kitti.txt").write_text("1 2 3\n")
    (results / "retrain" / "summary.json").write_text("{broken")
    md, _ = build_report(results, tmp_path / "r2")
    text = md.read_text()
    assert "No annealing history was found" in text
    assert "retrain" not in text.split("## Table 2")[1].split("## Table 3")[0]


# --- which runs are read --------------------------------------------------------------------------
def _unrelated(parent: Path) -> None:
    _protocol(parent / "someone-elses", "unrelated-xyz", ["kitti/03"], "kitti/00[0:50]", [10], 1.0, 9.0)
    deep = parent / "results" / "archive" / "old"
    deep.mkdir(parents=True)
    _protocol(deep, "buried-abc", ["kitti/03"], "kitti/00[0:50]", [10], 1.0, 9.0)


def test_report_command_reads_only_the_runs_it_is_given(results: Path, tmp_path: Path, monkeypatch) -> None:
    from typer.testing import CliRunner

    from sparsenav.cli import app

    _unrelated(tmp_path)
    r = CliRunner().invoke(app, ["report", "--runs", str(results), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 0, r.output
    text = (tmp_path / "rep" / "report.md").read_text()
    assert "unrelated-xyz" not in text and "buried-abc" not in text
    assert "paper" in text and "retrain" in text
    assert f"`{results}`: the main job's demo.json, 3 protocols (paper, cross, retrain)" in text  # says what it read
    assert f"run {results}: " in r.output and "3 protocols" in r.output
    # without --runs: the main job's folder runs/demo (relative to the working folder), never --out's parent
    work = tmp_path / "work"
    (work / "runs").mkdir(parents=True)
    (results).rename(work / "runs" / "demo")
    _unrelated(work / "runs")
    monkeypatch.chdir(work)
    r = CliRunner().invoke(app, ["report", "--out", "runs/rep"])
    assert r.exit_code == 0, r.output
    text = (work / "runs" / "rep" / "report.md").read_text()
    assert "unrelated-xyz" not in text and "retrain" in text and "`runs/demo`" in text


def test_report_command_names_a_missing_run(tmp_path: Path, monkeypatch) -> None:
    from typer.testing import CliRunner

    from sparsenav.cli import app

    r = CliRunner().invoke(app, ["report", "--runs", str(tmp_path / "nope"), "--out", str(tmp_path / "rep")])
    assert r.exit_code == 2 and "no such folder" in r.output and "Traceback" not in r.output
    monkeypatch.chdir(tmp_path)
    r = CliRunner().invoke(app, ["report", "--out", "rep"])
    assert r.exit_code == 2 and "--runs" in r.output and "runs/demo" in r.output


def test_several_runs_are_told_apart(results: Path, tmp_path: Path) -> None:
    other = tmp_path / "second"
    _protocol(other, "heldout", ["kitti/00"], "kitti/07[80:160]", [10], 30.0, 20.0)
    md, _ = build_report([results, other], tmp_path / "rep")
    text = md.read_text()
    assert "results/paper" in text and "second/heldout" in text


# --- verdicts ---------------------------------------------------------------------------------------
def test_verdict_needs_both_errors_lower(tmp_path: Path) -> None:
    from sparsenav.report.verdicts import compare, versus

    a, b = {"t_err_pct": 57.05, "r_err_deg_per_100m": 213.0}, {"t_err_pct": 58.22, "r_err_deg_per_100m": 202.0}
    assert compare(a, b) == "lower_t" and compare(b, a) == "lower_r"
    assert compare({"t_err_pct": 1, "r_err_deg_per_100m": 1}, b) == "beats"
    assert compare(b, {"t_err_pct": 1, "r_err_deg_per_100m": 1}) == "loses"
    assert compare(a, {"t_err_pct": 57.05, "r_err_deg_per_100m": None}) == "unknown"
    # a difference the tables do not show (2 decimals) is no difference
    assert compare({"t_err_pct": 38.699, "r_err_deg_per_100m": 2},
                   {"t_err_pct": 38.701, "r_err_deg_per_100m": 1}) == "loses"
    s = versus("model", "floor", a, b)
    assert "**beats**" not in s and "lower t_err but higher r_err" in s and "213.00 vs 202.00" in s
    # in a report: the case, on unseen frames
    root = tmp_path / "r"
    _protocol(root, "heldout", ["kitti/00"], "kitti/07[80:160]", [10], 57.05, 58.22, r_model=213.0, r_floor=202.0)
    text = build_report(root, tmp_path / "rep")[0].read_text()
    assert "the standalone model **beats** the constant-motion floor" not in text
    assert "the standalone model does **not** beat the constant-motion floor: lower t_err but higher r_err" in text


def test_training_set_results_are_named_as_such(results: Path, tmp_path: Path) -> None:
    from sparsenav.report.load import training_overlap

    assert training_overlap(["kitti/07[0:80]"], "kitti/07[0:160]") == "kitti/07[0:80]"
    assert training_overlap(["kitti/07[0:80]"], "kitti/07[80:160]") is None
    assert training_overlap(["kitti/00", "kitti/03"], "kitti/00[100:200]") == "kitti/00[100:200]"
    assert training_overlap(["kitti/00[0:100]"], "kitti/00[100:200]") is None
    syn = "synthetic(seed=1,n=70)"
    assert training_overlap([f"{syn}[0:35]"], syn) == f"{syn}[0:35]"
    text = build_report(results, tmp_path / "rep")[0].read_text()
    t2 = _section(text, "Table 2")
    paper = t2[t2.index("*paper (training-set result)"):t2.index("*cross")]
    assert "**Training-set result.**" in paper and "kitti/07[0:80]" in paper
    assert "Verdict on the training set (not evidence of learning):" in paper
    assert "| paper (training set) |" in t2


# --- the summary ---------------------------------------------------------------------------------------
def test_summary_at_the_top_covers_unseen_protocols_only(results: Path, tmp_path: Path) -> None:
    text = build_report(results, tmp_path / "rep")[0].read_text()
    assert text.index("## Summary") < text.index("## Table 1")
    s = _section(text, "Summary")
    table = [ln for ln in s.splitlines() if ln.startswith("| ")]
    assert table[0].startswith("| protocol | evaluated on | model | corrector | ORB-100 | floor |")
    names = [ln.split("|")[1].strip() for ln in table[2:]]
    assert names == ["cross", "retrain"]  # paper evaluates frames it was trained on
    assert "Not in this table: `paper` (training-set result" in s
    # one sentence on what wins: the corrector has both errors lowest in both protocols (3 / 6 vs ORB 12 / 24)
    (what,) = [ln for ln in s.splitlines() if ln.startswith("**What wins:**")]
    assert what.count(". ") == 0 and what.endswith(".")
    assert "ORB-100 + model corrector has both errors lowest in cross, retrain" in what
    assert "the corrector in cross" in what


# --- Fig. 4 -----------------------------------------------------------------------------------------------------
def test_j_curve_has_a_log_axis(results: Path, tmp_path: Path, monkeypatch) -> None:
    import sparsenav.plots as plots

    scales = {}
    real = plots.atomic_savefig

    def spy(fig, path, **kw):
        scales[Path(path).name] = fig.axes[0].get_yscale()
        real(fig, path, **kw)

    monkeypatch.setattr(plots, "atomic_savefig", spy)
    build_report(results, tmp_path / "rep")
    assert scales["fig4_j.png"] == "log"
    assert scales["fig4_annealing.png"] == "linear"


def test_fig4_caption_describes_this_run(results: Path, tmp_path: Path) -> None:
    text = _section(build_report(results, tmp_path / "rep")[0].read_text(), "Fig. 4")
    assert "In this run it rises in every training (paper)" in text
    assert "log axis" in text
    # a flat Ē/E_max (as in every training of the main job) is said to be flat
    it = np.arange(31, dtype=float)
    best = np.maximum.accumulate(0.01 + 0.001 * np.sqrt(it))
    np.savez(results / "paper" / "model.npz", **{"history/best": best, "history/value": best,
                                                  "history/e_ratio": np.full(31, 0.29)})
    text = _section(build_report(results, tmp_path / "rep2")[0].read_text(), "Fig. 4")
    assert "In this run the line is flat in every training (paper)" in text
    assert "paper: 30 iterations, Ē/E_max flat at 0.290" in text
    assert "rises in" not in text


# --- Table 1 ----------------------------------------------------------------------------------------------------
def test_table1_says_what_can_be_compared(results: Path, tmp_path: Path) -> None:
    (results / "sweep" / "table.csv").write_text(
        "nu,k1,k2,e_ratio,eps_ratio,c_ratio,j,best\n0.4,3,55,0.2,0.5,1.0,0.1,False\n0.45,5,150,0.3,0.6,0.9,0.16,True\n")
    text = _section(build_report(results, tmp_path / "rep")[0].read_text(), "Table 1")
    assert "compare cells by K2" not in text
    assert "no cell's K2 (55-150) falls in the paper's range (18-46)" in text
    assert "cannot be compared cell by cell" in text and "direction of change" in text


# --- Fig. 5 / 6 ----------------------------------------------------------------------------------------------------
def test_fig6_has_the_orb_panel_and_states_heading_errors(results: Path, tmp_path: Path) -> None:
    text = _section(build_report(results, tmp_path / "rep")[0].read_text(), "Fig. 6")
    caps = [ln for ln in text.splitlines() if ln.startswith("*Fig. 6")]
    assert len(caps) == 2
    for c in caps:
        assert "(a) ORB-100" in c and "(b) proposed model" in c and "(c) ORB-100 + model corrector" in c
        assert "heading error at the last frame" in c
    (b,) = [c for c in caps if "retrain" in c]
    assert re.search(r"model [+-]90°", b) and "model ends 90° off the ground truth's heading" in b
    (a,) = [c for c in caps if "cross" in c]
    assert re.search(r"model [+-]3°", a) and "ends" not in a.split("heading error")[1]


def test_reused_models_say_where_they_come_from(results: Path, tmp_path: Path) -> None:
    text = build_report(results, tmp_path / "rep")[0].read_text()
    t2 = _section(text, "Table 2")
    cross = t2[t2.index("*cross"):t2.index("*retrain")]
    assert "Models reused from `paper`" in cross and "Training time" not in cross
    assert "| train cross | reused from paper |" in text
    assert "Training time: 12.5 s." in t2


def test_citations_resolve_inside_the_project(results: Path, tmp_path: Path) -> None:
    md, html = build_report(results, tmp_path / "rep")
    text = md.read_text() + html.read_text()
    assert "DESIGN.md" not in text
    project = Path(__file__).resolve().parents[1]
    cited = set(re.findall(r"docs/[\w./-]+\.md", text))
    assert cited, "the reference figures cite a project doc"
    for c in cited:
        assert (project / c).is_file(), c


# --- leave one sequence out ------------------------------------------------------------------------------------------
#: per fold: method -> (t_err, r_err, turn_acc); the corrector beats the floor on every fold, ORB-100 on 00 and 03 only
#: (07: lower t_err, higher r_err); the flow corrector exists on two folds only
LOSO = {
    "00": {"model": (40.0, 120.0, 0.50), "corrector": (20.0, 60.0, 0.62), "corrector_flow": (9.0, 8.0, 0.70),
           "orb100": (27.0, 72.0, None), "orb100_const": (30.0, 72.0, None), "flow_const": (11.0, 9.5, None),
           "floor": (48.0, 126.0, 0.55)},
    "03": {"model": (45.0, 110.0, 0.40), "corrector": (25.0, 70.0, 0.65), "corrector_flow": (8.0, 7.0, 0.66),
           "orb100": (46.0, 118.0, None), "orb100_const": (50.0, 118.0, None), "flow_const": (9.0, 9.0, None),
           "floor": (50.0, 130.0, 0.60)},
    "07": {"model": (38.0, 100.0, 0.52), "corrector": (12.0, 45.0, 0.58),
           "orb100": (13.7, 37.0, None), "orb100_const": (20.0, 50.0, None), "floor": (45.0, 120.0, 0.50)},
}
_LOSO_EVAL = {"00": "kitti/00[0:200]", "03": "kitti/03[0:400]", "07": "kitti/07[0:160]"}


def _write_loso(run: Path) -> Path:
    lo = run / "loso"
    summaries = []
    for fold, methods in LOSO.items():
        d = lo / fold
        d.mkdir(parents=True)
        n = 50
        write_kitti_poses(d / "gt_poses_kitti.txt", _poses(n, 0.01, 0.8))
        rows = []
        for m, (t, r, acc) in methods.items():
            (d / m).mkdir()
            write_kitti_poses(d / m / "poses_kitti.txt", _poses(n, 0.01 + (0.004 if m == "model" else 0.0), 0.8))
            rows.append({"method": m, "t_err_pct": t, "r_err_deg_per_100m": r, "ate_m": t / 10, "turn_acc": acc,
                         "frames": n, "n_train_frames": 400 if m in ("model", "corrector", "corrector_flow") else 0})
        s = {"protocol": f"loso/{fold}", "train": [v for k, v in _LOSO_EVAL.items() if k != fold],
             "eval": _LOSO_EVAL[fold], "lengths_m": [10, 20, 30, 40, 50], "train_seconds": 30.0, "rows": rows,
             "notes": [f"held out {fold}"]}
        (d / "summary.json").write_text(json.dumps(s))
        summaries.append(s)
    mean_rows = []
    for m in LOSO["00"]:
        if all(m in LOSO[f] for f in LOSO):
            vals = np.array([[np.nan if v is None else v for v in LOSO[f][m]] for f in LOSO], float)
            mv = vals.mean(axis=0)
            mean_rows.append({"method": m, "t_err_pct": mv[0], "r_err_deg_per_100m": mv[1], "ate_m": mv[0] / 10,
                              "turn_acc": None if np.isnan(mv[2]) else mv[2], "frames": 150})
    (lo / "summary.json").write_text(json.dumps({
        "protocol": "loso", "folds": list(LOSO), "lengths_m": [10, 20, 30, 40, 50], "fold_summaries": summaries,
        "mean_rows": mean_rows, "notes": ["each sequence held out in turn"], "feature_set": "motion"}))
    return lo


def test_loso_is_the_headline_table(results: Path, tmp_path: Path) -> None:
    _write_loso(results)
    md, html = build_report(results, tmp_path / "rep")
    text = md.read_text()
    # right after the summary, before everything else
    assert text.index("## Summary") < text.index("## Leave one sequence out") < text.index("## Table 1")
    lo = _section(text, "Leave one sequence out")
    lines = lo.splitlines()
    head = next(ln for ln in lines if ln.startswith("| method |"))
    assert head.count("t_err %") == 4 and "held out 00: t_err %" in head and "mean: r_err deg/100 m" in head
    corr = next(ln for ln in lines if ln.startswith("| ORB-100 + model corrector |"))
    assert [c.strip() for c in corr.split("|")[2:-1]] == ["20.00", "60.00", "25.00", "70.00", "12.00", "45.00",
                                                          "19.00", "58.33"]
    assert "| optical flow (constant mean training speed, no GT) |" in lo
    flow = next(ln for ln in lines if ln.startswith("| optical flow + model corrector |"))
    assert flow.split("|")[6].strip() == "–"  # no result on fold 07, no mean
    # the verdict rule per fold
    assert "the corrector **beats** the constant-motion floor on every fold" in lo
    assert "the corrector does **not** beat ORB-100 (GT step scale) on every fold: both errors lower on 00, 03 only " \
           "(07: lower t_err but higher r_err)" in lo
    assert "the corrector **beats** ORB-100 at the constant training speed (its own input) on every fold" in lo
    assert "the flow corrector does **not** beat the constant-motion floor on every fold" in lo
    # turn accuracy beside the majority-class floor
    maj = next(ln for ln in lines if ln.startswith("| majority-class floor |"))
    assert [c.strip() for c in maj.split("|")[2:-1]] == ["0.55", "0.60", "0.50", "0.55"]
    assert "the standalone model's turn accuracy is above the majority-class floor on 07 only (not on 00, 03)" in lo
    assert "the corrector's turn accuracy is above the majority-class floor on every fold" in lo
    # a trajectory figure per fold, ORB-100 first, heading errors stated
    caps = [ln for ln in lines if ln.startswith("*Fold ")]
    assert len(caps) == 3 and all("(a) ORB-100" in c and "heading error at the last frame" in c for c in caps)
    for f in LOSO:
        assert (tmp_path / "rep" / "figures" / f"loso_{f}.png").is_file()
    # the summary includes loso, with the every-fold rule
    s = _section(text, "Summary")
    row = next(ln for ln in s.splitlines() if ln.startswith("| loso, mean of 3 folds |"))
    assert "19.00 / 58.33" in row
    assert "loso (every fold: 00, 03, 07)" in s
    # fold trainings are listed with their times; their histories would be in Fig. 4
    assert "| train loso/07 | 30.0 |" in text
    assert all(s_.startswith("data:") for s_ in re.findall(r'<img[^>]*\ssrc="([^"]*)"', html.read_text()))
    assert "against the planar truth" not in lo  # no planar metric in these summaries: no table for it


def test_loso_planar_metric_table_beside_the_devkit_one(tmp_path: Path) -> None:
    """Rows that carry the errors against the planar truth get a second table, the planar-truth row is a row
    of both (its own rounding shows as 0.00) and the devkit table is unchanged."""
    lo = _write_loso(tmp_path / "run")
    for path in [lo / f / "summary.json" for f in LOSO] + [lo / "summary.json"]:
        s = json.loads(path.read_text())
        for rows in ([s["rows"]] if "rows" in s else [s["mean_rows"]] + [fs["rows"] for fs in s["fold_summaries"]]):
            for r in rows:
                r["t_err_planar_pct"], r["r_err_planar_deg_per_100m"] = r["t_err_pct"] / 2, r["r_err_deg_per_100m"] / 4
            rows.append({"method": "planar_truth", "t_err_pct": 1.5, "r_err_deg_per_100m": 6.0, "ate_m": 0.1,
                         "turn_acc": None, "frames": 50, "t_err_planar_pct": 3e-15, "r_err_planar_deg_per_100m": 2e-6})
        path.write_text(json.dumps(s))
    text = build_report(lo, tmp_path / "rep")[0].read_text()
    sec = _section(text, "Leave one sequence out")
    devkit, planar = sec.split("against the planar truth")
    pt = "| planar ground truth (the exact planar steps: the lowest error of a planar trajectory) |"
    assert next(ln for ln in devkit.splitlines() if ln.startswith(pt))[len(pt):] == " 1.50 | 6.00 |" * 4
    assert next(ln for ln in planar.splitlines() if ln.startswith(pt))[len(pt):] == " 0.00 | 0.00 |" * 4
    corr = next(ln for ln in planar.splitlines() if ln.startswith("| ORB-100 + model corrector |"))
    assert [c.strip() for c in corr.split("|")[2:-1]] == ["10.00", "15.00", "12.50", "17.50", "6.00", "11.25",
                                                          "9.50", "14.58"]
    corr = next(ln for ln in devkit.splitlines() if ln.startswith("| ORB-100 + model corrector |"))
    assert corr.split("|")[2].strip() == "20.00"


def test_loso_folder_as_a_run_of_its_own(tmp_path: Path) -> None:
    lo = _write_loso(tmp_path / "run")
    text = build_report(lo, tmp_path / "rep")[0].read_text()
    assert "## Leave one sequence out" in text
    assert "leave-one-sequence-out (3 folds)" in text
    assert "loso/00" not in _section(text, "Table 2")  # folds are not read a second time as protocols


def test_loso_without_mean_rows_or_fold_files(tmp_path: Path) -> None:
    lo = _write_loso(tmp_path / "run")
    s = json.loads((lo / "summary.json").read_text())
    del s["mean_rows"]
    (lo / "summary.json").write_text(json.dumps(s))
    (lo / "07" / "summary.json").unlink()  # the embedded fold summary is used instead
    text = _section(build_report(tmp_path / "run", tmp_path / "rep")[0].read_text(), "Leave one sequence out")
    corr = next(ln for ln in text.splitlines() if ln.startswith("| ORB-100 + model corrector |"))
    assert "19.00" in corr and "58.33" in corr


def test_equal_errors_are_said_equal_and_no_worse():
    from sparsenav.report.verdicts import _how, compare, no_worse

    a = {"t_err_pct": 5.0, "r_err_deg_per_100m": 8.2}
    b = {"t_err_pct": 22.0, "r_err_deg_per_100m": 8.2}
    assert compare(a, b) == "lower_t" and _how(compare(a, b), a, b) == "lower t_err, equal r_err"
    assert no_worse(a, b) and not no_worse(b, a)
    assert _how("loses", b, a) == "higher t_err, equal r_err"
