"""Tests of the monocular ORB baseline: rendered pairs with known motion, real KITTI frames."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sparsenav import geometry as g
from sparsenav.baseline.orb import OrbOdometry, OrbResult, constant_scale, run_orb, scale_from_gt
from sparsenav.config.baseline import BaselineConfig
from sparsenav.data.base import CameraModel
from sparsenav.errors import DataError, UsageError
from sparsenav.evaluation.metrics import evaluate_trajectory

W, H, F = 640, 480, 500.0
CAM = CameraModel(K=np.array([[F, 0, (W - 1) / 2], [0, F, (H - 1) / 2], [0, 0, 1.0]]), width=W, height=H)


def _texture(seed: int = 0, size: int = 512) -> np.ndarray:
    rng = np.random.default_rng(seed)
    tex = np.zeros((size, size), np.float32)
    for cells, amp in ((8, 90.0), (32, 60.0), (128, 40.0)):
        small = rng.uniform(-1, 1, (cells, cells)).astype(np.float32)
        tex += amp * cv2.resize(small, (size, size), interpolation=cv2.INTER_CUBIC)
    return np.clip(128 + tex, 0, 255).astype(np.float32)


TEX = _texture()


def render(pose: np.ndarray) -> np.ndarray:
    """Exact perspective view of a textured ground plane (y = 1.5) and a wall (z = 20)."""
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([(u - CAM.cx) / F, (v - CAM.cy) / F, np.ones_like(u)], -1) @ pose[:3, :3].T
    c = pose[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s_wall = (20.0 - c[2]) / rays[..., 2]
        s_ground = np.where(rays[..., 1] > 1e-6, (1.5 - c[1]) / rays[..., 1], np.inf)
    use_ground = s_ground < s_wall
    s = np.where(use_ground, s_ground, s_wall)
    p = c + rays * s[..., None]
    ppm = 40.0
    a = np.where(use_ground, p[..., 0], p[..., 0]) * ppm
    b = np.where(use_ground, p[..., 2], p[..., 1] + 100.0) * ppm
    img = cv2.remap(TEX, (a % 512).astype(np.float32), (b % 512).astype(np.float32), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_WRAP)
    return img.astype(np.uint8)


def _pose(yaw_deg: float, forward: float) -> np.ndarray:
    return g.se3(g.yaw_rotation(np.radians(yaw_deg)), [0.0, 0.0, forward])


@pytest.mark.parametrize("estimator", ["ransac", "usac", "magsac"])
@pytest.mark.parametrize("yaw_deg", [4.0, -4.0])
def test_known_motion_recovered_with_rotation_sign(yaw_deg, estimator):
    odo = OrbOdometry(CAM, BaselineConfig(nfeatures=500, estimator=estimator))
    first = odo.step(render(np.eye(4)))
    assert not first.ok and np.allclose(first.R, np.eye(3)) and np.allclose(first.t_unit, 0)
    st = odo.step(render(_pose(yaw_deg, 1.0)))
    assert st.ok and st.n_inliers >= 20 and st.ms > 0
    m = g.planar_from_se3(g.se3(st.R, st.t_unit))
    assert np.sign(m[2]) == np.sign(yaw_deg)
    assert np.degrees(m[2]) == pytest.approx(yaw_deg, abs=0.5)
    assert np.linalg.norm(st.t_unit) == pytest.approx(1.0)
    assert st.t_unit[2] > 0.95  # moved forward, translation expressed in the frame of camera i-1


def test_estimator_is_validated_against_the_opencv_table():
    from typing import get_args

    from pydantic import ValidationError

    from sparsenav.baseline.orb import ESTIMATORS

    assert set(get_args(BaselineConfig.model_fields["estimator"].annotation)) == set(ESTIMATORS)
    assert all(hasattr(cv2, flag) for flag in ESTIMATORS.values())
    with pytest.raises(ValidationError):
        BaselineConfig(estimator="lmeds")


def test_model_configs_from_before_the_estimator_option_read_as_ransac():
    # model files written before baseline.estimator existed were trained with classic RANSAC;
    # a change of the default must come with a loader shim that keeps them on it
    from sparsenav.config import RootConfig

    data = RootConfig().model_dump(mode="json")
    del data["baseline"]["estimator"]
    assert RootConfig.model_validate(data).baseline.estimator == "ransac"


def test_failure_holds_last_good_motion():
    odo = OrbOdometry(CAM, BaselineConfig(nfeatures=500))
    odo.step(render(np.eye(4)))
    good = odo.step(render(_pose(4.0, 1.0)))
    blank = odo.step(np.full((H, W), 128, np.uint8))  # no keypoints at all
    assert good.ok and not blank.ok and blank.n_inliers == 0
    assert np.allclose(blank.R, good.R) and np.allclose(blank.t_unit, good.t_unit)
    assert odo.n_failed == 1


def test_result_fill_scale_and_integration():
    n = 5
    R = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
    R[1] = g.yaw_rotation(np.array(0.1))
    t = np.zeros((n, 3))
    t[1] = [0, 0, 1]
    t[3] = [0.6, 0, 0.8]
    ok = np.array([False, True, False, True, False])
    res = OrbResult(rel_R=R, t_unit=t, ok=ok, n_inliers=np.array([0, 30, 0, 40, 0]), ms=np.array([1, 2, 3, 4, 5.0]))
    assert res.n_failed == 2 and res.ms_per_frame == pytest.approx(3.5)
    m = res.unit_motions()
    assert np.all(np.isnan(m[0]))
    assert np.allclose(m[1], [0, 1, 0.1]) and np.allclose(m[2], m[1])  # held
    assert np.allclose(m[3], [0.6, 0.8, 0]) and np.allclose(m[4], m[3])
    raw = res.unit_motions(hold=False)
    assert np.allclose(raw[2], 0)
    sc = np.array([0, 2.0, 2.0, 1.0, 1.0])
    assert np.allclose(res.motions(sc)[1], [0, 2, 0.1])
    P = res.poses(sc)
    assert np.allclose(P, g.integrate_motions(res.motions(sc)))
    assert g.path_length(res.poses_se3(sc)) == pytest.approx(6.0)
    with pytest.raises(UsageError):
        res.motions(np.ones(3))
    assert np.allclose(constant_scale(4, 0.7), [0, 0.7, 0.7, 0.7])


def test_bad_frames_and_distortion():
    cam = CameraModel(K=CAM.K, width=W, height=H, dist=np.array([-0.1, 0.01, 0, 0]), model="radtan")
    odo = OrbOdometry(cam, BaselineConfig())
    with pytest.raises(DataError, match="calibration"):
        odo.step(np.zeros((100, 100), np.uint8))
    with pytest.raises(DataError, match="2-D"):
        odo.step(np.zeros((4, 5, 6, 7), np.uint8))
    st = odo.step(render(np.eye(4)))  # undistorted through the remap path
    assert not st.ok


@pytest.mark.realdata
@pytest.mark.parametrize("estimator", ["ransac", "usac", "magsac"])
def test_real_kitti07_first_40_frames(kitti_root, estimator):
    from sparsenav.data.kitti import KittiSequence

    seq = KittiSequence(kitti_root, "07").select(0, 40)
    res = run_orb(seq, BaselineConfig(nfeatures=100, estimator=estimator), progress=False)
    assert len(res) == 40 and res.ok[0] == False  # noqa: E712
    assert res.n_failed <= 12  # most frames measured
    assert res.ms_per_frame > 0
    ok = res.ok
    assert np.mean(res.t_unit[ok, 2] > 0.5) > 0.75  # the car drives forward (ORB-100 is noisy)
    assert np.allclose(np.linalg.norm(res.t_unit[ok], axis=1), 1.0)
    gt = g.inv_se3(seq.poses[0]) @ seq.poses
    sc = scale_from_gt(gt)
    full = res.poses_se3(sc)
    first_ok = int(np.argmax(ok))  # frames before the first measured one do not move (nothing to hold)
    assert g.path_length(full) == pytest.approx(float(sc[first_ok:].sum()), rel=1e-9)
    planar = res.poses(sc)
    assert g.path_length(planar) == pytest.approx(g.path_length(full), rel=0.03)  # dy dropped
    m = evaluate_trajectory(gt, planar, lengths=[5, 10])
    assert np.isfinite(m["t_err_pct"]) and 0 < m["t_err_pct"] < 60
    assert np.isfinite(m["r_err_deg_per_100m"])
    # the left turn at the start of 07 (positive yaw is right): heading goes left
    heading = np.degrees(np.nansum(res.motions(sc)[:, 2]))
    gt_heading = np.degrees(np.nansum(g.motions_from_poses(gt)[:, 2]))
    assert gt_heading < -10 and heading < 0


def test_rotation_gate_marks_implausible_frames_failed():
    odo = OrbOdometry(CAM, BaselineConfig(nfeatures=500, max_rotation_deg=2.0))
    odo.step(render(np.eye(4)))
    st = odo.step(render(_pose(4.0, 1.0)))
    assert not st.ok and odo.n_failed == 1


def _scene_pairs(seed: int, n: int = 300, noise_px: float = 0.5, outliers: float = 0.2):
    """Correspondences of a random scene seen from two poses (pixels of CAM): points 2-80 baselines deep (on
    both sides of recoverPose's 50-baseline limit), a share of outliers, with noise; the essential matrices and
    mask of ``findEssentialMat`` (RANSAC, so several candidates are possible)."""
    rng = np.random.default_rng(seed)
    yaw, pitch = rng.uniform(-0.1, 0.1, 2)
    R = g.yaw_rotation(yaw) @ cv2.Rodrigues(np.array([pitch, 0.0, 0.0]))[0]
    t = rng.normal(size=3) * [0.3, 0.1, 1.0]
    t /= np.linalg.norm(t)
    X = np.stack([rng.uniform(-20, 20, n), rng.uniform(-5, 5, n), rng.uniform(2, 80, n)])  # camera 1
    X2 = R @ X + t[:, None]
    K = CAM.K
    p1 = (K @ (X / X[2]))[:2].T + rng.normal(0, noise_px, (n, 2))
    p2 = (K @ (X2 / X2[2]))[:2].T + rng.normal(0, noise_px, (n, 2))
    bad = rng.random(n) < outliers
    p2[bad] = rng.uniform([0, 0], [W, H], (int(bad.sum()), 2))
    E, mask = cv2.findEssentialMat(p1, p2, K, method=cv2.RANSAC, prob=0.999, threshold=1.0)
    return p1, p2, K, E, mask


def test_recover_pose_equals_opencv_on_synthetic_scenes():
    """``recover_pose`` gives cv2.recoverPose's count, R and t exactly, for every candidate E, with the mask
    and without it, with points on both sides of the distance limit, and for an empty mask; across the scenes
    each of the four poses of the decomposition is the one chosen at least once."""
    from sparsenav.baseline.orb import recover_pose

    checked, chosen = 0, set()
    for seed in range(25):
        p1, p2, K, E, mask = _scene_pairs(seed, noise_px=0.3 + 0.1 * (seed % 5), outliers=0.05 * (seed % 6))
        assert E is not None
        for k in range(E.shape[0] // 3):
            Ek = E[3 * k : 3 * k + 3]
            for m in (mask, None):
                n_cv, R_cv, t_cv, _ = cv2.recoverPose(Ek, p1, p2, K, mask=None if m is None else m.copy())
                n, R, t = recover_pose(Ek, p1, p2, K, m)
                assert n == n_cv and np.array_equal(R, R_cv) and np.array_equal(t, t_cv), (seed, k)
                R1, _, t1 = cv2.decomposeEssentialMat(Ek)
                chosen.add((bool(np.array_equal(R, R1)), bool(np.array_equal(t, t1))))
                checked += 1
    assert checked >= 50 and len(chosen) == 4
    p1, p2, K, E, mask = _scene_pairs(3)
    n_cv, R_cv, t_cv, _ = cv2.recoverPose(E[:3], p1, p2, K, mask=np.zeros_like(mask))
    n, R, t = recover_pose(E[:3], p1, p2, K, np.zeros_like(mask))
    assert n == n_cv == 0 and np.array_equal(R, R_cv) and np.array_equal(t, t_cv)


def test_recover_pose_equals_opencv_on_real_flow_correspondences(kitti_root):
    """On the flow odometry's own correspondences (KITTI 07, the motion front-end's flow): the same count,
    R and t as cv2.recoverPose on every candidate."""
    from sparsenav.baseline.flow_odometry import FlowOdometry
    from sparsenav.baseline.orb import recover_pose
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.config.motion import MotionConfig
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare
    from sparsenav.motion.frontend import MotionFrontEnd

    seq = KittiSequence(kitti_root, "07").select(0, 25)
    p = prepare(seq, PreprocessConfig(), progress=False, motion=MotionConfig())
    imgs, K = p.motion.images, p.motion.camera.K
    fe = MotionFrontEnd(MotionConfig(), K, (imgs.shape[2], imgs.shape[1]))
    fo = FlowOdometry(K, (imgs.shape[2], imgs.shape[1]))
    checked, counts = 0, []
    for img in imgs:
        st = fe.step(img)
        if st is None:
            continue
        prev = fo._cur - st.flow[fo._v, fo._u].astype(np.float64)
        E, mask = cv2.findEssentialMat(prev, fo._cur, K, method=cv2.USAC_DEFAULT, prob=0.999, threshold=0.5)
        for k in range(E.shape[0] // 3):
            n_cv, R_cv, t_cv, _ = cv2.recoverPose(E[3 * k : 3 * k + 3], prev, fo._cur, K, mask=mask.copy())
            n, R, t = recover_pose(E[3 * k : 3 * k + 3], prev, fo._cur, K, mask)
            assert n == n_cv and np.array_equal(R, R_cv) and np.array_equal(t, t_cv)
            counts.append(n)
            checked += 1
    assert checked >= 20
    # the car starts from rest (0.07 m a frame: most points lie beyond 50 baselines), then most points pass
    assert min(counts) < 50 and max(counts) > 200
