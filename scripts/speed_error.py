"""What limits the translation of a leave-one-sequence-out run (docs/results.md, section 1): each fold's
held-out model's per-frame speed against the truth, and what its t_err would be with parts of the truth.
Reads the folds of ``sparsenav loso --out RUN``.

    .venv/bin/python scripts/speed_error.py --run RUN [--kitti ../shared/data/kitti] [--method model]

Per fold: the median ratio of the estimated per-frame speed to the truth's, the standard deviation of its
log and its autocorrelation at lags 1 / 5 / 20 frames, the mean ratio on turning frames (truth's yaw above
1 degree a frame) and on the others; then the t_err % (the run's segment lengths) of the estimate as it is,
with the true global scale (one factor a fold), with the true per-frame speed (the estimate's directions
and yaw kept), smoothed causally (an exponential average of the speed, ``--smooth``), and with its speed
blended with the ground-plane estimate's (``--blend``: weight of the estimate; the ground estimate on the
front-end it is meant to run on, ``motion.ground.compensate=ground``, times the 1.65 m camera height; frames
it does not measure keep the estimate's speed). The oracles are diagnostics, not methods: they use the truth.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _scaled(rel: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """Relative poses ``(N-1, 4, 4)`` with their translations scaled to ``speed`` ``(N-1,)`` (zero stays zero)."""
    out = rel.copy()
    s = np.linalg.norm(rel[:, :3, 3], axis=1)
    k = np.where(s > 1e-9, speed / np.maximum(s, 1e-9), 1.0)
    out[:, :3, 3] *= k[:, None]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True, help="the output folder of sparsenav loso")
    ap.add_argument("--kitti", default="../shared/data/kitti", help="the KITTI root the run used")
    ap.add_argument("--method", default="model", help="which estimate of the run (a sub-folder of each fold)")
    ap.add_argument("--smooth", default="0.7,0.5", help="weights of the newest speed in the causal average")
    ap.add_argument("--blend", default="0.75,0.5,0", help="weights of the estimate's speed against the ground estimate's")
    a = ap.parse_args(argv)

    from sparsenav.config.data import PreprocessConfig
    from sparsenav.config.motion import MotionConfig
    from sparsenav.data.base import parse_frame_range, split_bracket_range
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare
    from sparsenav.evaluation.ground import ground_bias_run, truth_t_over_h
    from sparsenav.evaluation.metrics import kitti_errors
    from sparsenav.geometry import integrate_relative, relative_poses
    from sparsenav.io.posefiles import read_kitti_poses

    run = Path(a.run)
    try:
        summary = json.loads((run / "summary.json").read_text())
    except (OSError, ValueError) as e:
        print(f"error: {run / 'summary.json'} is not the summary of a loso run ({e}).", file=sys.stderr)
        return 2
    lengths = summary["lengths_m"]
    smooth = [float(w) for w in a.smooth.split(",") if w]
    blend = [float(w) for w in a.blend.split(",") if w]
    cfg = MotionConfig(ground={"compensate": "ground"})
    rows = []
    for fold, fs in zip(summary["folds"], summary["fold_summaries"]):
        d = run / fold
        gt = read_kitti_poses(d / "gt_poses_kitti.txt")
        est = read_kitti_poses(d / a.method / "poses_kitti.txt")
        rg, re_ = relative_poses(gt), relative_poses(est)
        sg, se = np.linalg.norm(rg[:, :3, 3], axis=1), np.linalg.norm(re_[:, :3, 3], axis=1)
        yaw = np.abs(np.arctan2(rg[:, 0, 2], rg[:, 2, 2]))
        ok = (sg > 0.05) & (se > 1e-9)
        lr = np.log(se[ok] / sg[ok])
        x = lr - lr.mean()
        ac = [float(np.corrcoef(x[:-k], x[k:])[0, 1]) for k in (1, 5, 20)]
        ratio = se[ok] / sg[ok]
        turn = yaw[ok] > np.deg2rad(1.0)

        def t_err(rel, gt=gt):
            return kitti_errors(gt, integrate_relative(rel), lengths=lengths).t_err_pct

        cells = {"as is": t_err(re_), "true global scale": t_err(_scaled(re_, se * sg.sum() / se.sum())),
                 "true per-frame speed": t_err(_scaled(re_, np.where(se > 1e-9, sg, 0.0)))}
        for w in smooth:
            s = se.copy()
            for i in range(1, len(s)):
                s[i] = w * se[i] + (1.0 - w) * s[i - 1]
            cells[f"smoothed, weight {w:g}"] = t_err(_scaled(re_, s))
        if blend:
            # the fold's frames: the same KITTI sequence and range the run evaluated (its "eval" field)
            sid, rng = split_bracket_range(fs["eval"].split("/", 1)[1])
            i0, i1 = parse_frame_range(rng)
            seq = KittiSequence(a.kitti, sid).select(i0, i1)
            p = prepare(seq, PreprocessConfig(), progress=False, motion=cfg)
            tr = ground_bias_run(p.motion.images, p.motion.camera.K, truth_t_over_h(p.poses, seq.heights), cfg)["track"]
            g = np.linalg.norm(tr.t_over_h, axis=1)[1:] * float(np.median(seq.heights))
            for w in blend:
                cells[f"blended with the ground estimate, weight {w:g}"] = t_err(
                    _scaled(re_, np.where(np.isfinite(g), w * se + (1.0 - w) * g, se)))
        rows.append((fold, float(np.median(ratio)), float(np.std(lr)), ac, int(turn.sum()),
                     float(ratio[turn].mean()) if turn.any() else float("nan"), float(ratio[~turn].mean()), cells))
        print(f"fold {fold} done", file=sys.stderr, flush=True)

    print(f"{a.method}, held-out frames of {run} (segments {', '.join(f'{v:g}' for v in lengths)} m)\n")
    print("| fold | median speed ratio | sd of log ratio | autocorrelation, lag 1 / 5 / 20 | turning frames | ratio turning / straight |")
    print("| --- | --- | --- | --- | --- | --- |")
    for fold, med, sd, ac, nt, rt, rs, _ in rows:
        print(f"| {fold} | {med:.3f} | {sd:.3f} | {ac[0]:.2f} / {ac[1]:.2f} / {ac[2]:.2f} | {nt} | {rt:.3f} / {rs:.3f} |")
    print()
    names = list(rows[0][7])
    print("| t_err % | " + " | ".join(r[0] for r in rows) + " | mean |")
    print("| --- " * (len(rows) + 2) + "|")
    for nm in names:
        v = [r[7][nm] for r in rows]
        print(f"| {nm} | " + " | ".join(f"{x:.2f}" for x in v) + f" | {np.mean(v):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
