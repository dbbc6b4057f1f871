"""The motion front-end (sparsenav.motion) on rendered frames with known motion, and the flow odometry."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from sparsenav.config.motion import MotionConfig
from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import yaw_rotation
from sparsenav.motion.features import GEOMETRIC_NAMES, FlowFeatures
from sparsenav.motion.frontend import MotionFrontEnd, track_sequence

W, H = 320, 97
#: KITTI-like intrinsics at the working size (fx ~ 185 px, principal point near the centre)
K = np.array([[185.0, 0.0, 159.5], [0.0, 185.0, 48.0], [0.0, 0.0, 1.0]])


def _texture(seed: int, size: int = 2048, blur: float = 2.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.random((size, size)).astype(np.float32)
    t = cv2.GaussianBlur(t, (0, 0), blur) + 0.5 * cv2.GaussianBlur(rng.random((size, size)).astype(np.float32), (0, 0), 8)
    t -= t.min()
    return (255 * t / t.max()).astype(np.uint8)


def _geo(feats: np.ndarray, ff: FlowFeatures, name: str) -> float:
    return float(feats[list(ff.names).index(name)])


def _far_image(tex: np.ndarray, R: np.ndarray) -> np.ndarray:
    """A scene at infinity seen by a camera rotated by R (camera-to-world): a pure homography."""
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    rays = np.linalg.inv(K) @ np.stack([uu.ravel(), vv.ravel(), np.ones(W * H)])
    d = R @ rays  # ray directions in the world
    # texture on a unit sphere-like map: azimuth and elevation
    az = np.arctan2(d[0], d[2])
    el = np.arctan2(d[1], np.hypot(d[0], d[2]))
    mx = (az * 400 + tex.shape[1] / 2).reshape(H, W).astype(np.float32)
    my = (el * 400 + tex.shape[0] / 2).reshape(H, W).astype(np.float32)
    return cv2.remap(tex, mx, my, cv2.INTER_LINEAR)


@pytest.mark.parametrize("yaw_deg", [-2.0, 1.0, 3.0])
def test_pure_yaw_is_a_homography_and_is_recovered(yaw_deg):
    """A rotation about the camera's y axis moves every pixel by K R^T K^-1: the rotation fit above the
    horizon and the yaw medians give the yaw (positive: a right turn) within 3 %, and no translation."""
    tex = _texture(1)
    yaw = np.radians(yaw_deg)
    f0 = _far_image(tex, np.eye(3))
    f1 = _far_image(tex, yaw_rotation(yaw))
    cfg = MotionConfig(compensate=False)
    fe = MotionFrontEnd(cfg, K, (W, H))
    assert fe.step(f0) is None
    st = fe.step(f1)
    ff = fe.features
    for name in ("upper_wy", "upper_yaw_median", "ground_wy", "ground_yaw_median"):
        assert _geo(st.features, ff, name) == pytest.approx(yaw, rel=0.03), name
    for name in ("upper_wx", "upper_wz"):
        assert abs(_geo(st.features, ff, name)) < 0.05 * abs(yaw), name
    for k in (1, 2):  # no forward motion (band 0, next to the horizon, divides by a small y: noisy)
        assert abs(_geo(st.features, ff, f"band{k}_tz_h_vertical")) < 0.02
        assert abs(_geo(st.features, ff, f"band{k}_tz_h_expansion")) < 0.02


def _ground_frames(tex: np.ndarray, tz_per_h: float, n: int, h: float = 1.65, ppm: float = 30.0) -> np.ndarray:
    """n frames of a camera at height h moving forward by tz_per_h * h per frame over a textured ground
    plane (below the horizon) under a textured sky at infinity (above it)."""
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    x = (uu - K[0, 2]) / K[0, 0]
    y = (vv - K[1, 2]) / K[1, 1]
    ground = y > 1e-3
    Z = np.where(ground, h / np.maximum(y, 1e-3), 0.0)
    X = x * Z
    out = []
    for i in range(n):
        z0 = i * tz_per_h * h
        mx = np.where(ground, X * ppm + tex.shape[1] / 2, uu * 3 % tex.shape[1])
        my = np.where(ground, ((Z + z0) * ppm) % tex.shape[0], vv * 3)
        out.append(cv2.remap(tex, mx.astype(np.float32), my.astype(np.float32), cv2.INTER_AREA if False else cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_WRAP))
    return np.stack(out)


@pytest.mark.parametrize("tz_per_h", [0.3, 1.0])
def test_forward_speed_over_the_ground_plane(tz_per_h):
    """Forward motion over a plane: the ground bands' Tz/h (exact plane relation) within 10 %, at KITTI's
    speed (0.3 ~ 0.5 m/frame at 1.65 m) and at about three times it; the compensated flow (from the second
    flow on) does not under-read the fast motion, the plain flow reads it lower."""
    tex = _texture(2, blur=1.5)
    frames = _ground_frames(tex, tz_per_h, 5)
    comp = track_sequence(frames, K, MotionConfig())[0]
    plain = track_sequence(frames, K, MotionConfig(compensate=False))[0]
    names = list(FlowFeatures(K, (W, H), MotionConfig()).names)
    for n in ("band2_tz_h_vertical", "band2_tz_h_expansion", "band1_tz_h_expansion"):
        j = names.index(n)
        for i in (3, 4):  # compensated by the previous flows' estimates
            assert comp[i, j] == pytest.approx(tz_per_h, rel=0.10), (n, i, comp[i, j])
    if tz_per_h > 0.5:  # at three times KITTI's speed the plain flow under-reads by far
        for n in ("band2_tz_h_vertical", "band2_tz_h_expansion"):
            assert plain[4, names.index(n)] < 0.7 * tz_per_h, n
    assert abs(comp[4, names.index("ground_wy")]) < 0.01  # no yaw


def test_flow_is_in_normalised_camera_coordinates():
    """The same motion seen at two working sizes gives the same features (the grid and geometric ones)."""
    tex = _texture(3)
    yaw = np.radians(1.5)
    cfg = MotionConfig(compensate=False, groups=["geometric"])
    vals = []
    for scale in (1.0, 0.75):
        w, h = int(round(W * scale)), int(round(H * scale))
        Ks = K.copy()
        Ks[:2] *= scale
        vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
        frames = []
        for R in (np.eye(3), yaw_rotation(yaw)):
            rays = np.linalg.inv(Ks) @ np.stack([uu.ravel(), vv.ravel(), np.ones(w * h)])
            d = R @ rays
            mx = (np.arctan2(d[0], d[2]) * 400 + 1024).reshape(h, w).astype(np.float32)
            my = (np.arctan2(d[1], np.hypot(d[0], d[2])) * 400 + 1024).reshape(h, w).astype(np.float32)
            frames.append(cv2.remap(tex, mx, my, cv2.INTER_LINEAR))
        F = track_sequence(np.stack(frames), Ks, cfg)[0]
        vals.append(F[1, GEOMETRIC_NAMES.index("upper_yaw_median")])
    assert vals[0] == pytest.approx(vals[1], rel=0.03) and vals[0] == pytest.approx(yaw, rel=0.03)


def test_synthetic_flight_yaw_and_speed_track_the_ground_truth():
    """On a rendered flight with exact ground truth (walls, turns, speed changes): the yaw estimate follows
    the true yaw (correlation > 0.98, slope within 10 %); the lowest ground band's horizontal expansion times
    the camera height gives the forward speed within 12 % (median ratio), and the vertical estimates follow
    it with the street canyon's bias (features.py, "Known limits"): the lower band (correlation > 0.95, bias
    below 1.6) and the band next to the horizon, which divides by a small y and is noisier (correlation > 0.9,
    bias below 1.7). Measured with the default flow (full working size, patches side by side): 0.998 / 1.005,
    1.062, band 2 0.967 / 1.271, band 1 0.912 / 1.606; with the preset's flow band 1 read 0.953 / 1.562."""
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.synthetic import SyntheticFlight

    flight = SyntheticFlight(length=80, seed=5, width=320, height=240)
    cfg = MotionConfig()
    p = prepare(flight, PreprocessConfig(width=200, height=200), progress=False, motion=cfg)
    F, ms = track_sequence(p.motion.images, p.motion.camera.K, cfg)
    names = FlowFeatures(p.motion.camera.K, (p.motion.images.shape[2], p.motion.images.shape[1]), cfg).names
    t = np.asarray(p.targets(), float)
    yaw_est = F[1:, list(names).index("upper_yaw_median")]
    assert np.corrcoef(yaw_est, t[1:, 2])[0, 1] > 0.98
    assert np.polyfit(t[1:, 2], yaw_est, 1)[0] == pytest.approx(1.0, abs=0.10)
    tz = F[1:, list(names).index("band2_tz_h_expansion")] * 1.6  # the flight's camera height
    assert np.median(tz / t[1:, 1]) == pytest.approx(1.0, abs=0.12)
    for n, corr, bias in (("band1_tz_h_vertical", 0.9, 1.7), ("band2_tz_h_vertical", 0.95, 1.6)):
        v = F[1:, list(names).index(n)] * 1.6
        assert np.corrcoef(v, t[1:, 1])[0, 1] > corr and 1.0 < np.median(v / t[1:, 1]) < bias, n
    assert np.all(ms[1:] > 0)


def test_bad_frames_and_configuration():
    fe = MotionFrontEnd(MotionConfig(), K, (W, H))
    with pytest.raises(DataError, match="working size"):
        fe.step(np.zeros((H + 1, W), np.uint8))
    with pytest.raises(DataError, match="uint8"):
        fe.step(np.zeros((H, W), np.float32))
    with pytest.raises(UsageError, match="backward"):
        MotionFrontEnd(MotionConfig(compensate=True, backward=False), K, (W, H))
    with pytest.raises(DataError, match="camera matrix"):
        FlowFeatures(np.zeros((3, 3)), (W, H))


def test_flow_odometry_on_real_frames(kitti_root):
    """The flow partner on KITTI 07's first 80 frames (ground-truth step scale): a few per cent of drift,
    far below ORB-100's (13-18 % on these frames), and few failed frames."""
    from sparsenav.baseline.flow_odometry import FlowOdometryRecorder
    from sparsenav.baseline.orb import scale_from_gt
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare
    from sparsenav.evaluation.metrics import evaluate_trajectory

    cfg = MotionConfig()
    seq = KittiSequence(kitti_root, "07").select(0, 80)
    p = prepare(seq, PreprocessConfig(), progress=False, motion=cfg)
    m = p.motion
    rec = FlowOdometryRecorder(len(m.images), m.camera.K, (m.images.shape[2], m.images.shape[1]))
    track_sequence(m.images, m.camera.K, cfg, consumers=(rec,))
    res = rec.result()
    e = evaluate_trajectory(p.poses, res.poses(scale_from_gt(p.poses)), lengths=[10, 20, 30], step=10)
    assert e["t_err_pct"] < 6.0 and e["r_err_deg_per_100m"] < 20.0, e
    assert res.n_failed <= 8
