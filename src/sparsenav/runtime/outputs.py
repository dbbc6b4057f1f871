"""Files a navigation run writes (``sparsenav run``): poses, turns, metrics, plot.

``write_run_outputs(out_dir, traj, ...)`` writes, each atomically:
``poses_kitti.txt``, ``poses_tum.txt``, ``turns.csv`` (frame, class, name, 5
memberships), ``run.json`` (counts, timing, mode), and when ground truth is given
``gt_poses_kitti.txt`` / ``gt_poses_tum.txt`` (the ground truth of the processed frames,
re-based onto the first like the estimate, so ``evo_ape kitti gt_poses_kitti.txt
poses_kitti.txt`` needs no cutting by hand), ``metrics.json`` (the baseline's keys
``t_err_pct``, ``r_err_deg_per_100m``, ``ate_m``, ``lengths_m``, ``lengths_reason``,
``frames``, ``ms_per_frame`` plus ``turn_acc``) and ``trajectory.png``.
``RUN_OUTPUT_FILES`` lists the names (the CLI checks them before it starts).

Decisions: metrics use the ground truth of the processed frames only (skipped and
dropped frames are left out of both trajectories). Segment lengths follow the rule of
every command (``evaluation.metrics.default_lengths``) when none are given; when none
fits, t_err / r_err are ``None`` with ``drift_note`` and ATE / RPE are still written.
Turn accuracy is over the frames where the classifier had a sample, against the
ground-truth turn labels of the model's label configuration.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.io.atomic import atomic_write_json, atomic_write_text
from sparsenav.models.labels import TURN_CLASSES
from sparsenav.runtime.stream import Trajectory

__all__ = ["write_run_outputs", "evaluate_run", "turn_accuracy", "RUN_OUTPUT_FILES"]

#: Every file ``write_run_outputs`` may write into its folder (``sparsenav run`` adds config.yaml).
RUN_OUTPUT_FILES = ("poses_kitti.txt", "poses_tum.txt", "gt_poses_kitti.txt", "gt_poses_tum.txt", "turns.csv",
                    "metrics.json", "run.json", "trajectory.png")


def turn_accuracy(traj: Trajectory, gt_poses: np.ndarray, label_cfg: Any = None) -> tuple[float, int]:
    """Share of classified frames whose class equals the ground-truth turn label."""
    from sparsenav.models.labels import turn_labels

    lookahead = getattr(label_cfg, "lookahead", 10)
    thr = tuple(getattr(label_cfg, "thresholds_deg", (22.5, 67.5)))
    labels = np.asarray(turn_labels(np.asarray(gt_poses, float), lookahead, thr))
    have = traj.turns >= 0
    if not np.any(have):
        return float("nan"), 0
    pred = traj.turns[have]
    true = labels[traj.frames[have]]
    return float(np.mean(pred == true)), int(have.sum())


def _processed_gt(traj: Trajectory, gt_poses: np.ndarray) -> np.ndarray:
    """The ground truth of the processed frames, re-based so that it starts at the identity."""
    from sparsenav.geometry import inv_se3

    gt = np.asarray(gt_poses, float)[traj.frames]
    return inv_se3(gt[0]) @ gt


def evaluate_run(traj: Trajectory, gt_poses: np.ndarray, *, lengths: list[float] | None = None,
                 step: int = 10, align: str = "se3", label_cfg: Any = None,
                 lengths_origin: str = "--lengths") -> dict[str, Any]:
    """KITTI metrics (+ ATE, RPE, turn accuracy) of the processed frames against ground truth."""
    from sparsenav.evaluation.metrics import evaluate_poses

    gt = _processed_gt(traj, gt_poses)  # both trajectories start at the identity
    m = evaluate_poses(gt, traj.poses, lengths=lengths, step=step, align=align, lengths_origin=lengths_origin)
    m["ms_per_frame"] = float(traj.ms_per_frame)
    try:
        acc, n = turn_accuracy(traj, np.asarray(gt_poses, float), label_cfg)
    except Exception as e:  # labels need enough look-ahead; say so instead of failing the run
        acc, n = float("nan"), 0
        m["turn_acc_note"] = f"turn accuracy not computed ({e})"
    m["turn_acc"] = acc
    m["turn_frames"] = n
    m["mode"] = traj.mode
    m["n_skipped"] = int(traj.n_skipped)
    m["n_dropped"] = int(traj.n_dropped)
    return m


def _turns_csv(traj: Trajectory) -> str:
    head = "frame,time,class,name," + ",".join(f"mu_{n}" for n in TURN_CLASSES) + "\n"
    rows = []
    for f, t, c, mu in zip(traj.frames, traj.timestamps, traj.turns, traj.memberships):
        name = TURN_CLASSES[c] if c >= 0 else ""
        mus = ",".join("" if not np.isfinite(v) else f"{v:.6g}" for v in mu)
        rows.append(f"{int(f)},{t:.6f},{int(c)},{name},{mus}\n")
    return head + "".join(rows)


def write_run_outputs(out_dir: str | Path, traj: Trajectory, *, gt_poses: np.ndarray | None = None,
                      lengths: list[float] | None = None, step: int = 10, align: str = "se3",
                      label_cfg: Any = None, title: str = "", plot: bool = True,
                      extra: dict[str, Any] | None = None, lengths_origin: str = "--lengths") -> dict[str, Any]:
    """Write the run's files into ``out_dir``; returns the metrics (empty without ground truth)."""
    from sparsenav.io.posefiles import write_kitti_poses, write_tum_poses

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    info: dict[str, Any] = {
        "mode": traj.mode, "frames": int(len(traj)), "n_skipped": int(traj.n_skipped),
        "n_dropped": int(traj.n_dropped), "ms_per_frame": float(traj.ms_per_frame),
    }
    if len(traj.latencies_ms):
        info["latency_ms_p50"] = float(np.percentile(traj.latencies_ms, 50))
        info["latency_ms_p95"] = float(np.percentile(traj.latencies_ms, 95))
    info.update(extra or {})
    metrics: dict[str, Any] = {}
    if len(traj):
        write_kitti_poses(out / "poses_kitti.txt", traj.poses)
        write_tum_poses(out / "poses_tum.txt", traj.timestamps, traj.poses)
    else:
        atomic_write_text(out / "poses_kitti.txt", "")
        atomic_write_text(out / "poses_tum.txt", "# timestamp tx ty tz qx qy qz qw\n")
    atomic_write_text(out / "turns.csv", _turns_csv(traj))
    gt = _processed_gt(traj, gt_poses) if gt_poses is not None and len(traj) else None
    if gt is not None:
        write_kitti_poses(out / "gt_poses_kitti.txt", gt)
        write_tum_poses(out / "gt_poses_tum.txt", traj.timestamps, gt)
    if gt_poses is not None and len(traj) >= 2:
        metrics = evaluate_run(traj, gt_poses, lengths=lengths, step=step, align=align, label_cfg=label_cfg,
                               lengths_origin=lengths_origin)
        atomic_write_json(out / "metrics.json", metrics)
        if metrics.get("drift_note"):
            info["metrics_note"] = metrics["drift_note"]
    if plot and len(traj) >= 2:
        from sparsenav.plots import plot_trajectories

        plot_trajectories(out / "trajectory.png", gt, {f"model ({traj.mode})": traj.poses},
                          title=title or f"sparsenav run ({traj.mode})")
    atomic_write_json(out / "run.json", info)
    return metrics
