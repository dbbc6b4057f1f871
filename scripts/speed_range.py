"""The speed range of a leave-one-sequence-out run (docs/results.md, "Speed range"): each fold's model
on its held-out sequence with every 2nd or 3rd frame dropped (twice or three times the recorded speed),
beside the floor at the training speed. Reads the folds of ``sparsenav loso --out RUN``.

    .venv/bin/python scripts/speed_range.py --run RUN [--kitti ../shared/data/kitti]

Prints a Markdown table of t_err % / r_err deg/100 m (segment lengths of the run) per fold and speed.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="the output folder of sparsenav loso")
    ap.add_argument("--kitti", default="../shared/data/kitti", help="the KITTI root the run used")
    ap.add_argument("--speeds", default="1,2,3", help="frame-skip factors, comma separated")
    a = ap.parse_args(argv)

    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare
    from sparsenav.evaluation.metrics import evaluate_trajectory
    from sparsenav.geometry import integrate_motions
    from sparsenav.training.model import NavigationModel

    run = Path(a.run)
    summary = json.loads((run / "summary.json").read_text())
    lengths = summary["lengths_m"]
    speeds = [int(k) for k in a.speeds.split(",")]
    cells: dict[tuple[str, int], str] = {}
    means: dict[int, list[tuple[float, float, float, float]]] = {k: [] for k in speeds}
    folds = summary["folds"]
    for fold, fs in zip(folds, summary["fold_summaries"]):
        model = NavigationModel.load(run / fold / "model.npz")
        seq_id, rng = fs["eval"].split("/")[-1].split("[")
        lo, hi = (int(x) for x in rng.rstrip("]").split(":"))
        prep = prepare(KittiSequence(a.kitti, seq_id).select(lo, hi), model.config.preprocess, progress=False,
                       motion=model.config.motion)
        for k in speeds:
            p = prep.skipped(k)
            e = evaluate_trajectory(p.poses, integrate_motions(model.predict_sequence(p)[0]), lengths=lengths)
            floor = np.tile(model.mean_motion_, (len(p), 1))
            f = evaluate_trajectory(p.poses, integrate_motions(floor), lengths=lengths)
            cells[fold, k] = (f"{e['t_err_pct']:.2f} / {e['r_err_deg_per_100m']:.2f} "
                              f"(floor {f['t_err_pct']:.1f} / {f['r_err_deg_per_100m']:.0f})")
            means[k].append((e["t_err_pct"], e["r_err_deg_per_100m"], f["t_err_pct"], f["r_err_deg_per_100m"]))
            print(f"fold {fold} x{k}: {cells[fold, k]}", file=sys.stderr, flush=True)
    print("| speed | " + " | ".join(f"held out {f}" for f in folds) + " | mean |")
    print("| --- " * (len(folds) + 2) + "|")
    for k in speeds:
        m = np.mean(np.array(means[k]), axis=0)
        print(f"| {k}x | " + " | ".join(cells[f, k] for f in folds)
              + f" | **{m[0]:.2f} / {m[1]:.2f}** (floor {m[2]:.1f} / {m[3]:.0f}) |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
