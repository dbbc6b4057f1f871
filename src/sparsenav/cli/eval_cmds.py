"""Commands ``baseline`` (monocular ORB odometry) and ``eval`` (metrics of pose files).

Decisions:

- Output locations are checked before any work starts (``check_outputs``).
- Segment lengths: without ``--lengths`` (or ``evaluation.lengths``) the rule of every
  command, ``evaluation.metrics.default_lengths`` (the devkit's 100-800 m when at least
  two fit, else 10-80 % of the path); the output and ``metrics.json`` say which lengths
  and why (``lengths_reason``). When none fits, t_err / r_err are skipped with one
  notice, ATE / RPE are still reported, and the exit code is 0. Given lengths that do
  not fit: everything is written (``metrics.json`` with ATE / RPE), then exit code 1.
- ``baseline`` writes the ground truth of its frames beside the estimate
  (``gt_poses_kitti.txt``, ``gt_poses_tum.txt``, re-based like the estimate), so
  ``evo_ape kitti gt_poses_kitti.txt poses_kitti.txt`` works as it is.
- The estimate starts at the identity; the ground truth of a frame range is re-based
  onto its first frame (``inv(gt[0]) gt``) for plots and metrics.
- The baseline trajectory is integrated from the planar (dx, dz, yaw) stream by eq.
  21-22, the same stream the learned model produces; ``--integrate se3`` integrates the
  full 3-D relative motions instead.
- ``eval``: a TUM estimate against a TUM ground truth is associated by timestamp
  (nearest, at most ``--max-dt`` seconds apart, each ground-truth pose used once, as
  TUM's ``associate.py``); any other pairing is by index and must have equal lengths.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer

from sparsenav.cli.common import (
    LENGTHS_HELP,
    ConfigOpt,
    SetOpt,
    app,
    check_input_file,
    check_outputs,
    drift_outcome,
    echo_table,
    eprint,
    friendly_errors,
    intrinsics_notice,
    lengths_origin,
    make_config,
    metric_rows,
)
from sparsenav.cli.sources import SourceOptions, source_options
from sparsenav.data.base import parse_frame_range
from sparsenav.errors import DataError, UsageError

_BASELINE_HELP = (
    "Monocular frame-to-frame ORB odometry (keypoint cap, default 100) on full-resolution frames: "
    "poses, trajectory plot and, with ground truth, KITTI metrics.\n\n"
    "Example: sparsenav baseline --kitti ../shared/data/kitti --sequence 07 --lengths 10,20,30,40,50,60,70,80 "
    "--out runs/orb07"
)

_EVAL_HELP = (
    "KITTI t_err / r_err, ATE and RPE of an estimated pose file against ground truth (KITTI or TUM format).\n\n"
    "Example: sparsenav eval --gt ../shared/data/kitti/poses/07.txt --est runs/orb07/poses_kitti.txt "
    "--gt-frames 0:160 --lengths 10,20,40,80"
)


#: the files ``baseline`` writes into --out
BASELINE_FILES = ("poses_kitti.txt", "poses_tum.txt", "gt_poses_kitti.txt", "gt_poses_tum.txt", "metrics.json",
                  "trajectory.png", "config.yaml")


def _rebase(poses: np.ndarray) -> np.ndarray:
    from sparsenav.geometry import inv_se3

    p = np.asarray(poses, float)
    return inv_se3(p[0]) @ p


@app.command("baseline", help=_BASELINE_HELP)
@friendly_errors
@source_options(exclude=("camera", "camera_mode"))
def baseline_cmd(
    out: Annotated[Path, typer.Option("--out", help="Folder for poses_kitti.txt, poses_tum.txt, gt_poses_kitti.txt, gt_poses_tum.txt, metrics.json, trajectory.png, config.yaml.")],
    sources: SourceOptions,
    nfeatures: Annotated[Optional[int], typer.Option("--nfeatures", help="ORB keypoint cap (default 100, the paper's).")] = None,
    scale: Annotated[Optional[str], typer.Option("--scale", help="Monocular scale: gt (ground-truth step length) or constant (--speed).")] = None,
    speed: Annotated[Optional[float], typer.Option("--speed", help="Metres per frame for --scale constant.")] = None,
    lengths: Annotated[Optional[str], typer.Option("--lengths", help=LENGTHS_HELP)] = None,
    integrate: Annotated[str, typer.Option("--integrate", help="planar: eq. 21-22 on (dx, dz, yaw) (default); se3: full 3-D motions.")] = "planar",
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bar on stderr.")] = True,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    from sparsenav.baseline.orb import constant_scale, run_orb, scale_from_gt
    from sparsenav.data.sources import open_sequences
    from sparsenav.evaluation.metrics import evaluate_poses, parse_lengths
    from sparsenav.io.atomic import atomic_write_json, atomic_write_text
    from sparsenav.io.posefiles import write_kitti_poses, write_tum_poses
    from sparsenav.plots import plot_trajectories

    out = Path(out)
    check_outputs(folders=[("--out", out)], files=[("--out", out / f) for f in BASELINE_FILES])
    sets = list(set_ or [])
    if nfeatures is not None:
        sets.append(f"baseline.nfeatures={nfeatures}")
    if scale is not None:
        sets.append(f"baseline.scale={scale}")
    if speed is not None:
        sets.append(f"baseline.speed={speed}")
    if lengths is not None:  # recorded in config.yaml with the rest of the effective settings
        sets.append("evaluation.lengths=[" + ",".join(f"{v:g}" for v in parse_lengths(lengths)) + "]")
    cfg = make_config(config, sets)
    if integrate not in ("planar", "se3"):
        raise UsageError(f"--integrate must be planar or se3, not {integrate!r}.")
    seg = cfg.evaluation.lengths
    specs = sources.specs()
    seq = open_sequences(specs)[0]
    bcfg = cfg.baseline
    assumed = intrinsics_notice(seq)
    if assumed:
        eprint(assumed)
    gt = None if seq.poses is None else _rebase(seq.poses)
    if bcfg.scale == "gt" and gt is None:
        raise UsageError(
            f"{seq.name} has no ground truth, so --scale gt is impossible; use --scale constant --speed M (metres per frame)."
        )
    res = run_orb(seq, bcfg, progress=progress)
    if bcfg.scale == "gt":
        sc = scale_from_gt(gt)
        scale_desc = "ground-truth step length"
    else:
        sc = constant_scale(len(seq), bcfg.speed)
        scale_desc = f"constant speed {bcfg.speed:g} m/frame"
    est = res.poses(sc) if integrate == "planar" else res.poses_se3(sc)

    out.mkdir(parents=True, exist_ok=True)
    t = np.asarray(seq.timestamps, float)
    write_kitti_poses(out / "poses_kitti.txt", est)
    write_tum_poses(out / "poses_tum.txt", t, est)
    if gt is not None:  # the ground truth of these frames, re-based like the estimate (evo_ape kitti gt est)
        write_kitti_poses(out / "gt_poses_kitti.txt", gt)
        write_tum_poses(out / "gt_poses_tum.txt", t, gt)
    title = f"ORB-{bcfg.nfeatures} odometry, {seq.name} (scale: {scale_desc})"
    plot_trajectories(out / "trajectory.png", gt, {f"ORB-{bcfg.nfeatures}": est}, title=title)
    atomic_write_text(out / "config.yaml", cfg.to_yaml())

    typer.echo(f"ORB-{bcfg.nfeatures} baseline on {seq.name}: {len(seq)} frames, scale = {scale_desc}")
    rows = [("ms/frame", f"{res.ms_per_frame:.1f}"), ("failed frames", f"{res.n_failed} of {len(seq) - 1}")]
    if gt is None:
        echo_table(rows)
        typer.echo(f"no ground truth: no metrics; poses and plot in {out}")
        return
    m = evaluate_poses(gt, est, lengths=seg, step=cfg.evaluation.step, align=cfg.evaluation.align,
                       lengths_origin=lengths_origin(lengths))
    m.update({
        "ms_per_frame": res.ms_per_frame,
        "n_failed": res.n_failed,
        "scale": scale_desc,
        "integrate": integrate,
        "nfeatures": bcfg.nfeatures,
        "sequence": seq.name,
        "source": specs[0].label,
    })
    atomic_write_json(out / "metrics.json", m)
    echo_table(metric_rows(m) + rows)
    typer.echo(f"written to {out}")
    drift_outcome(m, out)


def associate_timestamps(t_gt: np.ndarray, t_est: np.ndarray, max_dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i_gt, i_est)`` of nearest timestamps at most ``max_dt`` apart, one-to-one."""
    t_gt = np.asarray(t_gt, float)
    t_est = np.asarray(t_est, float)
    j = np.clip(np.searchsorted(t_gt, t_est), 1, max(len(t_gt) - 1, 1))
    if len(t_gt) == 1:
        near = np.zeros(len(t_est), int)
    else:
        near = np.where(np.abs(t_gt[j - 1] - t_est) <= np.abs(t_gt[j] - t_est), j - 1, j)
    dt = np.abs(t_gt[near] - t_est)
    keep = dt <= max_dt
    ie = np.nonzero(keep)[0]
    ig = near[keep]
    # one-to-one: for a ground-truth pose matched twice keep the closest estimate
    order = np.lexsort((dt[ie], ig))
    ig, ie = ig[order], ie[order]
    first = np.ones(len(ig), bool)
    first[1:] = ig[1:] != ig[:-1]
    ig, ie = ig[first], ie[first]
    o = np.argsort(ie)
    return ig[o], ie[o]


@app.command("eval", help=_EVAL_HELP)
@friendly_errors
def eval_cmd(
    gt: Annotated[Path, typer.Option("--gt", help="Ground-truth pose file (KITTI or TUM format).")],
    est: Annotated[Path, typer.Option("--est", help="Estimated pose file (KITTI or TUM format).")],
    lengths: Annotated[Optional[str], typer.Option("--lengths", help=LENGTHS_HELP)] = None,
    align: Annotated[str, typer.Option("--align", help="ATE alignment: none, se3 or sim3.")] = "se3",
    step: Annotated[int, typer.Option("--step", help="Segment start every STEP frames (devkit: 10).")] = 10,
    gt_frames: Annotated[Optional[str], typer.Option("--gt-frames", help="Use frames A:B of the ground-truth file (a KITTI pose file covers the whole sequence).")] = None,
    max_dt: Annotated[float, typer.Option("--max-dt", help="TUM vs TUM: largest timestamp difference (s) to associate.")] = 0.02,
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Also write the metrics to this JSON file.")] = None,
) -> None:
    from sparsenav.evaluation.metrics import evaluate_poses, parse_lengths
    from sparsenav.io.atomic import atomic_write_json
    from sparsenav.io.posefiles import read_poses_any

    check_outputs(files=[("--json", json_out)])
    check_input_file(gt, "--gt", "pose", ("*.txt",), prefer=lambda n: Path(n).name.startswith("gt_"))
    check_input_file(est, "--est", "pose", ("*.txt",), prefer=lambda n: not Path(n).name.startswith("gt_"))
    if align not in ("none", "se3", "sim3"):
        raise UsageError(f"--align must be none, se3 or sim3, not {align!r}.")
    if step < 1:
        raise UsageError(f"--step must be at least 1, got {step}.")
    if max_dt <= 0:
        raise UsageError(f"--max-dt must be positive, got {max_dt}.")
    seg = parse_lengths(lengths)
    t_gt, p_gt = read_poses_any(gt)
    t_est, p_est = read_poses_any(est)
    if gt_frames is not None:
        a, b = parse_frame_range(gt_frames)
        a = 0 if a is None else a
        b = len(p_gt) if b is None else b
        if not 0 <= a < b <= len(p_gt):
            raise UsageError(f"--gt-frames {gt_frames} is outside the {len(p_gt)} poses of {gt}.")
        p_gt = p_gt[a:b]
        t_gt = None if t_gt is None else t_gt[a:b]
    how = "by index"
    if t_gt is not None and t_est is not None:
        ig, ie = associate_timestamps(t_gt, t_est, max_dt)
        if len(ig) < 2:
            raise DataError(
                f"Only {len(ig)} timestamps of {est} lie within {max_dt:g} s of one in {gt}; "
                "the files do not cover the same time span (or use --max-dt)."
            )
        p_gt, p_est = p_gt[ig], p_est[ie]
        how = f"by timestamp ({len(ig)} of {len(t_est)} estimated poses matched)"
    elif len(p_gt) != len(p_est):
        what = f"frames {gt_frames} of {gt} hold" if gt_frames is not None else f"{gt} has"
        if len(p_gt) > len(p_est) and gt_frames is None:
            fix = (f"pass --gt-frames A:B with the estimated frames, e.g. --gt-frames 0:{len(p_est)} "
                   f"when the estimate starts at frame 0")
        elif len(p_gt) > len(p_est):
            fix = f"give --gt-frames a range of {len(p_est)} frames, those of the estimate"
        else:
            fix = "the ground truth must cover every estimated frame"
        raise DataError(f"{what} {len(p_gt)} poses but {est} has {len(p_est)}; poses are paired by index, "
                        f"so the counts must match: {fix}.")
    m = evaluate_poses(p_gt, p_est, lengths=seg, step=step, align=align)
    m["association"] = how
    if json_out is not None:
        atomic_write_json(json_out, m)
    typer.echo(f"{est} against {gt}, paired {how}")
    echo_table(metric_rows(m))
    drift_outcome(m, json_out)
