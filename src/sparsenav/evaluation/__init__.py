"""Trajectory evaluation: KITTI t_err / r_err, ATE (Umeyama SE(3)/Sim(3)), RPE."""

from sparsenav.evaluation.metrics import (
    DEFAULT_LENGTHS,
    KittiErrors,
    ate,
    evaluate_trajectory,
    kitti_errors,
    parse_lengths,
    rpe,
    suggest_lengths,
    trajectory_distances,
    umeyama,
)

__all__ = [
    "DEFAULT_LENGTHS", "KittiErrors", "ate", "evaluate_trajectory", "kitti_errors", "parse_lengths",
    "rpe", "suggest_lengths", "trajectory_distances", "umeyama",
]
