"""ATE and RPE of ``sparsenav.evaluation.metrics`` against evo's Python API on a real estimate.

The estimate is the ORB-100 baseline on KITTI 07[0:60] (two scales: the ground-truth step
length, and a constant 0.5 m/frame so that the Sim(3) scale is far from 1). The pairing is
the same in both: sparsenav's ``rpe(delta=1)`` is evo's consecutive pairs, ``rpe(delta=d)``
evo's ``all_pairs=True`` (sparsenav uses every overlapping pair).

One known difference is checked as such: the KITTI ground-truth rotations are orthonormal
only to ~1.6e-7, and sparsenav's rotation angle, ``arccos((tr R - 1) / 2)`` (the KITTI
devkit's formula), is ill-conditioned near 0 for such matrices (up to 0.0025 deg on a
0.08 deg frame-to-frame error), while evo's logarithm goes through a nearest rotation.
On ground truth projected onto SO(3) the two agree to 1e-9; on the raw file to 1e-4
relative in the RMSE.
"""

from __future__ import annotations

import numpy as np
import pytest

from sparsenav.evaluation.metrics import ate, rpe

pytestmark = pytest.mark.realdata

N = 60


@pytest.fixture(scope="module")
def trajectories(kitti_root):
    """``(gt, {name: estimate})`` for KITTI 07[0:60]."""
    from sparsenav.baseline.orb import constant_scale, run_orb, scale_from_gt
    from sparsenav.config import RootConfig
    from sparsenav.data.kitti import KittiSequence

    seq = KittiSequence(kitti_root, "07").select(0, N)
    gt = np.asarray(seq.poses, float)
    res = run_orb(seq, RootConfig().baseline, progress=False)
    return gt, {"gt-scale": res.poses(scale_from_gt(gt)), "constant-0.5": res.poses(constant_scale(N, 0.5))}


@pytest.fixture(scope="module")
def evo():
    """evo's metrics and trajectory modules (skipped with the reason when evo is not installed)."""
    pytest.importorskip("evo", reason="evo is not installed (pip install evo, or the 'test' extra)")
    from evo.core import metrics, trajectory

    return metrics, trajectory


def _orthonormalised(P: np.ndarray) -> np.ndarray:
    P = P.copy()
    U, _, Vt = np.linalg.svd(P[:, :3, :3])
    P[:, :3, :3] = U @ Vt
    return P


def _evo_ape(evo, gt, est, align: str) -> tuple[dict, float]:
    metrics, trajectory = evo
    ref = trajectory.PosePath3D(poses_se3=list(gt))
    traj = trajectory.PosePath3D(poses_se3=list(est))
    scale = 1.0
    if align != "none":
        _, _, scale = traj.align(ref, correct_scale=(align == "sim3"))
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, traj))
    return ape.get_all_statistics(), float(scale)


def _evo_rpe(evo, gt, est, delta: int, relation: str) -> float:
    metrics, trajectory = evo
    rel = {"trans": metrics.PoseRelation.translation_part, "rot": metrics.PoseRelation.rotation_angle_deg}[relation]
    m = metrics.RPE(rel, delta=delta, delta_unit=metrics.Unit.frames, all_pairs=delta > 1)
    m.process_data((trajectory.PosePath3D(poses_se3=list(gt)), trajectory.PosePath3D(poses_se3=list(est))))
    return float(m.get_statistic(metrics.StatisticsType.rmse))


@pytest.mark.parametrize("align", ["none", "se3", "sim3"])
@pytest.mark.parametrize("name", ["gt-scale", "constant-0.5"])
def test_ate_matches_evo_ape(trajectories, evo, name, align):
    gt, ests = trajectories
    est = ests[name]
    ours = ate(gt, est, align=align)
    stats, scale = _evo_ape(evo, gt, est, align)
    for key in ("rmse", "mean", "median", "max"):
        assert ours[key] == pytest.approx(stats[key], rel=1e-9, abs=1e-12), key
    assert ours["scale"] == pytest.approx(scale, rel=1e-9)
    if name == "constant-0.5" and align == "sim3":
        assert abs(ours["scale"] - 1.0) > 0.1  # a real scale correction was compared (0.81)
    assert ours["rmse"] > 0.05  # a real error, not two copies of the ground truth


@pytest.mark.parametrize("delta", [1, 5])
@pytest.mark.parametrize("name", ["gt-scale", "constant-0.5"])
def test_rpe_matches_evo_rpe(trajectories, evo, name, delta):
    gt, ests = trajectories
    est = ests[name]
    ours = rpe(gt, est, delta=delta)
    assert ours["trans_rmse_m"] == pytest.approx(_evo_rpe(evo, gt, est, delta, "trans"), rel=1e-9)
    # rotation: the same definition exactly on rotations of SO(3) ...
    exact = _orthonormalised(gt)
    assert rpe(exact, est, delta=delta)["rot_rmse_deg"] == pytest.approx(_evo_rpe(evo, exact, est, delta, "rot"), rel=1e-9)
    # ... and within the arccos conditioning on the raw KITTI file (module docstring)
    assert ours["rot_rmse_deg"] == pytest.approx(_evo_rpe(evo, gt, est, delta, "rot"), rel=1e-4)
    assert ours["trans_rmse_m"] > 0.01 and ours["rot_rmse_deg"] > 0.1
