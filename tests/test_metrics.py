"""Tests of sparsenav.evaluation.metrics against hand-computed cases (KITTI devkit rules)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sparsenav import geometry as g
from sparsenav.errors import DataError, InsufficientLengthError, UsageError
from sparsenav.evaluation.metrics import (
    ate,
    evaluate_trajectory,
    kitti_errors,
    parse_lengths,
    rpe,
    suggest_lengths,
    trajectory_distances,
    umeyama,
)


def straight(n: int, step: float = 1.0) -> np.ndarray:
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 2, 3] = step * np.arange(n)
    return P


def curvy(n: int = 120, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    m = np.column_stack([rng.normal(0, 0.05, n), 1.0 + rng.normal(0, 0.1, n), rng.normal(0, 0.03, n)])
    m[0] = np.nan
    return g.integrate_motions(m)


def random_rigid(rng) -> np.ndarray:
    v = rng.normal(size=3)
    return g.se3(g.rodrigues(v / np.linalg.norm(v) * rng.uniform(0, np.pi)), rng.normal(0, 20, 3))


def test_zero_error_on_ground_truth():
    P = curvy()
    m = evaluate_trajectory(P, P, lengths=[10, 20, 40])
    assert m["t_err_pct"] == pytest.approx(0, abs=1e-9)
    assert m["r_err_deg_per_100m"] == pytest.approx(0, abs=1e-5)
    assert m["ate_m"] == pytest.approx(0, abs=1e-9)
    assert m["rpe_trans_m"] == pytest.approx(0, abs=1e-9)
    assert m["rpe_rot_deg"] == pytest.approx(0, abs=1e-4)
    assert set(m) >= {"t_err_pct", "r_err_deg_per_100m", "ate_m", "ate_align", "rpe_trans_m", "rpe_rot_deg",
                      "lengths_m", "per_length", "n_segments", "frames", "path_length_m"}
    assert m["frames"] == 120 and m["ate_align"] == "se3"
    assert set(m["per_length"]) == {"10", "20", "40"}


def test_constant_scale_error_by_hand():
    # gt: 1 m per frame along z; estimate 1.1 m per frame. For length L the devkit's last
    # frame is the first with dist > L, i.e. L+1 frames on (strict >), and the error is
    # divided by the nominal L: t_err = 0.1 (L+1) / L, r_err = 0.
    n = 60
    gt, est = straight(n), straight(n, 1.1)
    ke = kitti_errors(gt, est, lengths=[10, 20])
    firsts = np.arange(0, n, 10)
    exp = {L: [0.1 * (L + 1) / L for f in firsts if f + L + 1 < n] for L in (10, 20)}
    allv = exp[10] + exp[20]
    assert ke.n_segments == len(allv)
    assert ke.t_err_pct == pytest.approx(100 * np.mean(allv), rel=1e-12)
    assert ke.r_err == pytest.approx(0, abs=1e-12)
    assert ke.per_length["10"]["t_err_pct"] == pytest.approx(11.0)
    assert ke.per_length["20"]["t_err_pct"] == pytest.approx(10.5)
    assert ke.per_length["10"]["n"] == len(exp[10]) and ke.per_length["20"]["n"] == len(exp[20])


def test_scale_error_exactly_ten_percent_on_fine_grid():
    # with 0.1 m steps and a length 10 m the segment spans 10.1 m: t_err = 0.1 * 10.1 / 10
    ke = kitti_errors(straight(300, 0.1), straight(300, 0.11), lengths=[10])
    assert ke.t_err_pct == pytest.approx(10.1, rel=1e-9)


def test_constant_yaw_error_by_hand():
    # gt straight, 1 m/frame; the estimate turns by d every frame while stepping 1 m forward.
    # Over n = L+1 frames: rotation error n d, translation error |(sum sin kd, 0, sum cos kd) - (0,0,n)|.
    d = np.radians(0.5)
    n_frames = 40
    gt = straight(n_frames)
    m = np.zeros((n_frames, 3))
    m[:, 1] = 1.0
    m[:, 2] = d
    est = g.integrate_motions(m)
    L = 10
    k = np.arange(L + 1)
    chord = np.hypot(np.sin(k * d).sum(), np.cos(k * d).sum() - (L + 1))
    ke = kitti_errors(gt, est, lengths=[L])
    assert ke.r_err == pytest.approx((L + 1) * d / L, rel=1e-6)
    assert ke.r_err_deg_per_100m == pytest.approx(np.degrees((L + 1) * d / L) * 100, rel=1e-6)
    assert ke.t_err == pytest.approx(chord / L, rel=1e-6)


def test_rigid_transform_invariance():
    rng = np.random.default_rng(3)
    gt = curvy(100, 1)
    est = curvy(100, 2)
    base = evaluate_trajectory(gt, est, lengths=[10, 30])
    for _ in range(3):
        G = random_rigid(rng)
        both = evaluate_trajectory(G @ gt, G @ est, lengths=[10, 30])
        for k in ("t_err_pct", "r_err_deg_per_100m", "ate_m", "rpe_trans_m", "rpe_rot_deg"):
            assert both[k] == pytest.approx(base[k], rel=1e-7, abs=1e-9), k
        # the KITTI metric and RPE do not depend on the estimate's world frame; ATE (se3) neither
        H = random_rigid(rng)
        sep = evaluate_trajectory(gt, H @ est, lengths=[10, 30])
        for k in ("t_err_pct", "r_err_deg_per_100m", "ate_m", "rpe_trans_m"):
            assert sep[k] == pytest.approx(base[k], rel=1e-7, abs=1e-9), k


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.2, 5.0))
def test_ate_sim3_recovers_scale(seed, s):
    rng = np.random.default_rng(seed)
    gt = curvy(50, seed)
    G = random_rigid(rng)
    est = G @ gt.copy()
    est[:, :3, 3] *= s  # positions scaled about the origin: a similarity of gt
    a = ate(gt, est, align="sim3")
    assert a["rmse"] == pytest.approx(0, abs=1e-6)
    assert a["scale"] == pytest.approx(1 / s, rel=1e-6)
    assert ate(gt, est, align="se3")["rmse"] > 1e-3 or abs(s - 1) < 1e-3


def test_ate_known_offset_and_alignment_modes():
    gt = curvy(30)
    est = gt.copy()
    est[:, :3, 3] += [3.0, 0, 4.0]
    assert ate(gt, est, align="none")["rmse"] == pytest.approx(5.0)
    assert ate(gt, est, align="none")["max"] == pytest.approx(5.0)
    assert ate(gt, est, align="se3")["rmse"] == pytest.approx(0, abs=1e-9)
    with pytest.raises(UsageError):
        ate(gt, est, align="affine")


def test_umeyama_known_transform():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(20, 3))
    R = g.rodrigues(np.array([0.3, -0.2, 1.0]))
    t = np.array([1.0, 2.0, -3.0])
    s, R2, t2 = umeyama(src, 2.5 * src @ R.T + t, with_scale=True)
    assert s == pytest.approx(2.5) and np.allclose(R2, R) and np.allclose(t2, t)
    s, R3, t3 = umeyama(src, src @ R.T + t, with_scale=False)
    assert s == 1.0 and np.allclose(R3, R) and np.allclose(t3, t)


def test_rpe_by_hand():
    gt = straight(11)
    est = straight(11, 1.2)
    r = rpe(gt, est)
    assert r["trans_rmse_m"] == pytest.approx(0.2)
    assert r["rot_rmse_deg"] == pytest.approx(0, abs=1e-5)
    r2 = rpe(gt, est, delta=2)
    assert r2["trans_rmse_m"] == pytest.approx(0.4)


def test_too_short_raises_one_sentence_with_suggestion():
    gt = straight(91)  # 90 m
    with pytest.raises(InsufficientLengthError) as ei:
        kitti_errors(gt, gt)
    msg = str(ei.value)
    assert "90.0 m" in msg and "100, 200" in msg and "--lengths 9,18,27,36,45,54,63,72" in msg  # default_lengths(90)
    assert msg.replace("e.g.", "eg").count(". ") == 0 and "\n" not in msg and msg.endswith(".")
    # a length equal to the path does not fit either (strictly greater distance needed)
    with pytest.raises(InsufficientLengthError):
        kitti_errors(gt, gt, lengths=[90])
    assert kitti_errors(gt, gt, lengths=[89]).n_segments == 1


def test_bad_inputs():
    with pytest.raises(DataError):
        kitti_errors(straight(10), straight(9), lengths=[1])
    with pytest.raises(DataError):
        kitti_errors(np.zeros((10, 3, 3)), np.zeros((10, 3, 3)), lengths=[1])
    bad = straight(10)
    bad[4, 0, 3] = np.nan
    with pytest.raises(DataError, match="frame 4"):
        evaluate_trajectory(straight(10), bad, lengths=[1])
    with pytest.raises(UsageError):
        kitti_errors(straight(10), straight(10), lengths=[-1])
    with pytest.raises(UsageError):
        parse_lengths("10,x")
    assert parse_lengths("10, 20,40") == [10.0, 20.0, 40.0]
    assert parse_lengths(None) is None


def test_trajectory_distances_and_suggestions():
    P = straight(5, 2.0)
    assert np.allclose(trajectory_distances(P), [0, 2, 4, 6, 8])
    assert suggest_lengths(90.6) == [10.0 * i for i in range(1, 9)]
    assert suggest_lengths(285.0) == [20.0 * i for i in range(1, 9)]
    assert all(L < 18.0 for L in suggest_lengths(18.0))


def test_segment_start_step():
    gt = straight(41)
    assert kitti_errors(gt, gt, lengths=[5], step=10).n_segments == 4  # firsts 0, 10, 20, 30
    assert kitti_errors(gt, gt, lengths=[5], step=1).n_segments == 35  # first + 6 <= 40
