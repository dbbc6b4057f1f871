"""The report builder: every table and figure from results folders; absent parts reported, not fatal."""

from __future__ import annotations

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
              t_floor: float, history: bool = False) -> None:
    d = root / name
    d.mkdir(parents=True)
    n = 60
    write_kitti_poses(d / "gt_poses_kitti.txt", _poses(n, 0.02, 0.7))
    rows = []
    for method, yaw, t in (("model", 0.021, t_model), ("corrector", 0.0205, 3.0), ("orb100", 0.03, 12.0),
                           ("floor", 0.0, t_floor)):
        (d / method).mkdir()
        write_kitti_poses(d / method / "poses_kitti.txt", _poses(n, yaw, 0.7))
        rows.append({"method": method, "t_err_pct": t, "r_err_deg_per_100m": 2 * t, "ate_m": t / 10,
                     "turn_acc": 0.8 if method in ("model", "corrector") else None, "frames": n,
                     "ms_per_frame": 5.0})
    (d / "summary.json").write_text(json.dumps({"protocol": name, "train": train, "eval": ev, "lengths_m": lengths,
                                                "train_seconds": 12.5, "rows": rows, "notes": ["a note"]}))
    if history:
        it = np.arange(31, dtype=float)
        best = np.maximum.accumulate(0.01 + 0.001 * np.sqrt(it))
        np.savez(d / "model.npz", **{"history/iteration": it, "history/best": best, "history/value": best,
                                      "history/e_ratio": best * 5})


@pytest.fixture
def results(tmp_path: Path) -> Path:
    root = tmp_path / "results"
    root.mkdir()
    _protocol(root, "paper", ["kitti/07[0:80]"], "kitti/07[0:160]", [10, 20, 30], 4.0, 20.0, history=True)
    _protocol(root, "cross", ["kitti/07[0:80]"], "kitti/00[100:200]", [10, 20], 25.0, 20.0)
    _protocol(root, "retrain", ["kitti/00[0:100]"], "kitti/00[100:200]", [10, 20], 6.0, 20.0)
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
    (root / "demo.json").write_text(json.dumps({"data": "real KITTI frames", "quick": False, "annealing_iterations": 150,
                                                "notes": ["sweep reduced"], "timings_s": {"total": 600.0},
                                                "figures": {"fig5": ["paper"], "fig6a": ["cross"], "fig6b": ["retrain"]},
                                                "config_yaml": "extractor:\n  k1: 5\n"}))
    return root


def test_report_has_every_table_and_figure(results: Path, tmp_path: Path) -> None:
    md, html = build_report(results, tmp_path / "report")
    text = md.read_text()
    for head in ("Table 1", "Table 2", "Table 3", "Fig. 4", "Fig. 5", "Fig. 6", "Real-time streaming run",
                 "Configuration, versions, machine, timings"):
        assert head in text, head
    # the paper's numbers beside ours
    assert "0.057879" in text and "1.57" in text and "7.56" in text and "4.31" in text
    # the sweep's best cell is marked, our rows are there with the segment lengths stated
    assert "(best J)" in text and "0.162" in text
    assert "10, 20, 30 m" in text and "10, 20 m" in text
    # verdicts against the floor (paper: beats it; cross: does not)
    assert "**beats** the constant-motion floor" in text
    assert "does **not** beat the constant-motion floor" in text
    assert "reduces ORB-100's translation error" in text
    # machine, versions, config, timings
    assert machine_info()["cpu"] in text and "numpy" in text and "k1: 5" in text and "600.0" in text
    # every referenced figure exists, in both pages
    imgs = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", text)
    names = {Path(i).name for i in imgs}
    assert {"fig4_annealing.png", "fig4_j.png", "fig5_trajectories.png", "fig6a_0.png", "fig6b_0.png"} <= names
    for rel in imgs:
        assert (md.parent / rel).is_file() and (md.parent / rel).stat().st_size > 1000, rel
    h = html.read_text()
    assert h.startswith("<!DOCTYPE html>") and "<style>" in h and h.count("<table>") >= 8
    assert all(f'src="{rel}"' in h for rel in imgs)


def test_report_of_an_empty_folder_says_what_is_missing(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    md, html = build_report(tmp_path / "empty", tmp_path / "rep")
    text = md.read_text()
    assert "Table 1 is not redone here" in text
    assert "No annealing history was found" in text
    assert "No KITTI protocol was run" in text
    assert "Table 3 is not redone here" in text
    assert "Fig. 5 is not redone here" in text and "Fig. 6 is not redone here" in text
    assert str(PAPER_TABLE1[4][6]) in text  # the paper's table is still shown
    assert html.is_file()


def test_damaged_parts_do_not_break_the_report(results: Path, tmp_path: Path) -> None:
    (results / "paper" / "model.npz").write_bytes(b"not a zip")
    (results / "cross" / "model" / "poses_kitti.txt").write_text("1 2 3\n")
    (results / "retrain" / "summary.json").write_text("{broken")
    md, _ = build_report(results, tmp_path / "r2")
    text = md.read_text()
    assert "No annealing history was found" in text
    assert "retrain" not in text.split("Table 2")[1].split("Table 3")[0]
