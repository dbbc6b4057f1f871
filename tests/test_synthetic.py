"""Synthetic flight: exact ground truth, deterministic textured rendering, turns, homographies."""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
import pytest

from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.errors import UsageError
from sparsenav.geometry import motions_from_poses, relative_poses, rotation_angle


@pytest.fixture(scope="module")
def flight() -> SyntheticFlight:
    return SyntheticFlight(length=300, seed=0)


def _heading(poses: np.ndarray) -> np.ndarray:
    return np.unwrap(np.arctan2(poses[:, 0, 2], poses[:, 2, 2]))


def test_poses_match_planned_motions(flight):
    assert flight.poses.shape == (300, 4, 4)
    np.testing.assert_allclose(flight.poses[0], np.eye(4), atol=1e-15)
    m = motions_from_poses(flight.poses)
    assert np.isnan(m[0]).all() and np.isnan(flight.motions[0]).all()
    np.testing.assert_allclose(m[1:], flight.motions[1:], atol=1e-9, rtol=0)
    # planar: no motion along y, rotation about y only
    np.testing.assert_allclose(flight.poses[:, 1, 3], 0.0, atol=1e-9)
    np.testing.assert_allclose(flight.poses[:, 1, 1], 1.0, atol=1e-9)
    np.testing.assert_allclose(flight.timestamps, np.arange(300) / 10.0)
    assert flight.rate_hz == pytest.approx(10.0)
    # speed ~0.7 m/frame with a small lateral drift
    assert 0.5 < np.mean(flight.motions[1:, 1]) < 0.8
    assert 0 < np.abs(flight.motions[1:, 0]).max() < 0.1


def test_turns_45_and_90_both_directions(flight):
    h = np.rad2deg(_heading(flight.poses))
    changes = [h[t.stop - 1] - h[t.start - 1] for t in flight.turns if t.stop - t.start >= 8]
    rounded = {int(round(c)) for c in changes}
    assert {-90, -45, 45, 90} <= rounded
    for t in flight.turns:
        assert 1 <= t.stop - t.start <= 18
    # every turn class of DESIGN.md (look-ahead 10 frames, thresholds 22.5 / 67.5 deg) occurs
    d = h[10:] - h[:-10]
    classes = set(np.where(np.abs(d) < 22.5, 0, np.where(d < 0, np.where(d > -67.5, 1, 2), np.where(d < 67.5, 3, 4))))
    assert classes == {0, 1, 2, 3, 4}


def test_rendering_deterministic_textured_and_moving(flight):
    other = SyntheticFlight(length=300, seed=0)
    for i in (0, 57, 140, 299):
        a = flight.frame(i)
        assert a.dtype == np.uint8 and a.shape == (240, 320)
        np.testing.assert_array_equal(a, other.frame(i))
        np.testing.assert_array_equal(a, flight.frame(i))
        assert a.std() > 25
        kp = cv2.ORB_create(nfeatures=500).detect(a, None)
        assert len(kp) >= 100
    assert not np.array_equal(flight.frame(10), SyntheticFlight(length=300, seed=1).frame(10))
    for i in (1, 30, 120, 250):
        diff = np.abs(flight.frame(i).astype(float) - flight.frame(i - 1).astype(float)).mean()
        assert diff > 5.0


def _marker_plane(plane, col, row):
    tex = np.full((2048, 2048), 100, np.uint8)
    tex[28:37, 28:37] = 255  # 9x9 marker centred on texture pixel (32, 32)
    # place texture pixel (32, 32) on the plane coordinates (col, row) / ppm
    off = (32 - col, 32 - row)
    return dataclasses.replace(plane, texture=tex, offset=off)


def _project(K, pose, X):
    T = np.linalg.inv(pose)
    Xc = T[:3, :3] @ X + T[:3, 3]
    return K[0, 0] * Xc[0] / Xc[2] + K[0, 2], K[1, 1] * Xc[1] / Xc[2] + K[1, 2], Xc[2]


@pytest.mark.parametrize("which", ["ground", "wall"])
def test_homography_marker_lands_where_projected(which):
    fl = SyntheticFlight(length=60, seed=3)
    pose = fl.poses[5]
    cam_pos = pose[:3, 3]
    if which == "ground":
        k = 0
        target = cam_pos + pose[:3, :3] @ np.array([0.8, 0.0, 7.0])
        target[1] = fl.params["camera_height"]
    else:
        k = next(j for j, p in enumerate(fl.planes) if p.kind == "wall")
    pl = fl.planes[k]
    if which == "ground":
        d = target - pl.origin
        s, t = d @ pl.e1, d @ pl.e2
    else:
        # 14 m ahead of the camera along the wall, 1 m above the ground
        s = float((cam_pos - pl.origin) @ pl.e1) + 14.0
        t = pl.size[1] - 1.0
    fl._planes = list(fl.planes)
    fl._planes[k] = _marker_plane(pl, s * pl.ppm, t * pl.ppm)
    P = pl.origin + s * pl.e1 + t * pl.e2
    u, v, z = _project(fl.camera.K, pose, P)
    assert 2 < u < fl.width - 3 and 2 < v < fl.height - 3 and z > 0
    img, depth = fl.render(pose)
    ui, vi = int(round(u)), int(round(v))
    assert img[vi, ui] > 220, (which, u, v, img[vi - 2 : vi + 3, ui - 2 : ui + 3])
    assert depth[vi, ui] == pytest.approx(z, rel=0.02)
    # 0.6 m beside the marker the plane shows its uniform texture
    u2, v2, _ = _project(fl.camera.K, pose, P + 0.6 * pl.e1)
    assert abs(int(img[int(round(v2)), int(round(u2))]) - 100) <= 3


def test_ground_depth_is_analytic(flight):
    img, depth = flight.render(flight.poses[0])
    K, h = flight.camera.K, flight.params["camera_height"]
    u = int(K[0, 2])
    for v in (200, 220, 239):
        assert depth[v, u] == pytest.approx(h * K[1, 1] / (v - K[1, 2]), rel=1e-4)
    assert np.isinf(depth).any() and np.isfinite(depth).mean() > 0.5


def test_motion_is_recoverable_by_epipolar_geometry(flight):
    """ORB + essential matrix recovers the true rotation and heading of the translation."""
    orb = cv2.ORB_create(nfeatures=1000)
    K = flight.camera.K
    rel = relative_poses(flight.poses)
    turn = flight.turns[0]
    errors = []
    for i in (10, (turn.start + turn.stop) // 2, 45, 100):
        a, b = flight.frame(i - 1), flight.frame(i)
        ka, da = orb.detectAndCompute(a, None)
        kb, db = orb.detectAndCompute(b, None)
        matches = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(da, db)
        pa = np.float64([ka[m.queryIdx].pt for m in matches])
        pb = np.float64([kb[m.trainIdx].pt for m in matches])
        E, mask = cv2.findEssentialMat(pa, pb, K, cv2.RANSAC, 0.999, 1.0)
        _, R, t, _ = cv2.recoverPose(E, pa, pb, K, mask=mask)
        T = rel[i - 1]  # pose of camera i in camera i-1; OpenCV returns the inverse
        dR = rotation_angle(R @ T[:3, :3])
        t_true = -T[:3, :3].T @ T[:3, 3]
        cosang = float(t.ravel() @ t_true / np.linalg.norm(t_true))
        errors.append((np.rad2deg(dR), np.rad2deg(np.arccos(np.clip(cosang, -1, 1)))))
    errors = np.array(errors)
    assert errors[:, 0].max() < 1.0, errors
    assert errors[:, 1].max() < 10.0, errors


def test_select_view_and_cache_key(flight):
    view = flight.select(10, 50)
    assert len(view) == 40
    np.testing.assert_array_equal(view.frame(0), flight.frame(10))
    np.testing.assert_allclose(motions_from_poses(view.poses)[1:], view.motions[1:], atol=1e-9)
    assert np.isnan(view.motions[0]).all()
    assert flight.cache_key.startswith("synthetic:0:300:320x240:")
    assert SyntheticFlight(300, seed=0, speed=0.5).cache_key != flight.cache_key
    assert SyntheticFlight(300, seed=0).cache_key == flight.cache_key
    assert flight.camera.model == "pinhole" and flight.camera.width == 320


def test_bad_parameters():
    with pytest.raises(UsageError):
        SyntheticFlight(length=1)
    with pytest.raises(UsageError):
        SyntheticFlight(width=8)
    with pytest.raises(UsageError):
        SyntheticFlight(speed=0)


# -- version 2: altitude, the drone flight, the field, the mipmapped renderer ------------------------------

from sparsenav.data.sources import SourceSpec, open_source  # noqa: E402
from sparsenav.data.synthetic import TexturedPlane  # noqa: E402
from sparsenav.geometry import (  # noqa: E402
    CAMERA_FROM_FRD,
    camera_from_body,
    euler_zyx,
    gravity_in_camera,
    inv_se3,
    level_from_camera,
    level_motions,
    se3,
)
from sparsenav.models.labels import turn_labels  # noqa: E402
from sparsenav.motion.flow import DenseFlow  # noqa: E402

#: sha1 of frames 0, 57 and 140 and of the poses of SyntheticFlight(300, seed=0), version 1 (before the
#: drone, the field and the mipmapped renderer); OpenCV's warpPerspective rounding is part of the frames
CLASSIC_FRAMES_SHA1 = "38ed2c1e9fffbaa36a54da12f0ab268d2cfb08d9"
CLASSIC_POSES_SHA1 = "8dc6faa2c64f5aa28539a2117dae1ef5d691f8c0"


@pytest.fixture(scope="module")
def drone() -> SyntheticFlight:
    return SyntheticFlight(length=300, seed=0, flight="drone", camera_tilt_deg=20.0)


def _sha1(*arrays: np.ndarray) -> str:
    import hashlib

    h = hashlib.sha1()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def test_classic_flight_is_version_1(flight):
    assert _sha1(*(flight.frame(i) for i in (0, 57, 140))) == CLASSIC_FRAMES_SHA1
    assert _sha1(flight.poses) == CLASSIC_POSES_SHA1
    assert flight.cache_key == "synthetic:0:300:320x240:38d6ca9fdab0"
    assert flight.name == "synthetic(seed=0,n=300)" and flight.classic
    # the same flight asked for by its altitude; the new ground truth of a level street flight
    same = SyntheticFlight(300, seed=0, altitude=1.6)
    np.testing.assert_array_equal(same.frame(57), flight.frame(57))
    assert same.cache_key == flight.cache_key
    np.testing.assert_array_equal(flight.heights, 1.6)
    np.testing.assert_array_equal(flight.attitudes[:, :2], 0.0)  # level; the yaw is the heading
    np.testing.assert_allclose(flight.attitudes[1:, 2], np.angle(np.exp(1j * np.cumsum(flight.motions[1:, 2]))), atol=1e-12)
    assert flight.camera_tilt == 0.0 and flight.hovers == [] and flight.ground_y == 1.6
    np.testing.assert_array_equal(flight.vertical_steps[1:], 0.0)
    np.testing.assert_array_equal(flight.level_poses, flight.poses)


def _level_rotations(seq) -> np.ndarray:
    return level_from_camera(seq.attitudes, seq.camera_tilt)


def test_drone_ground_truth_agrees_with_itself(drone):
    P, att, tilt = drone.poses, drone.attitudes, drone.camera_tilt
    assert tilt == pytest.approx(np.deg2rad(20.0))
    # the world: gravity-aligned, origin at the first camera, which is tilted (its pose is not the identity)
    np.testing.assert_allclose(P[0, :3, 3], 0.0, atol=1e-12)
    assert not np.allclose(P[0], np.eye(4))
    # rotation = local axes -> world axes, the body's attitude, the camera mount
    R = CAMERA_FROM_FRD @ euler_zyx(att) @ camera_from_body(tilt).T
    np.testing.assert_allclose(P[:, :3, :3], R, atol=1e-12)
    # gravity seen by the camera, from the attitude alone, is the world's down axis in camera coordinates
    np.testing.assert_allclose(gravity_in_camera(_level_rotations(drone)), P[:, 1, :3], atol=1e-12)
    # heights: the camera's vertical distance to the ground plane (the scene's first plane)
    ground = drone.planes[0]
    assert ground.kind == "ground" and ground.size is None and ground.origin[1] == drone.ground_y
    np.testing.assert_allclose(drone.heights, drone.ground_y - P[:, 1, 3], atol=1e-12)
    assert drone.ground_y == drone.heights[0]
    # the planned level motions and vertical steps are those of the poses' level frames
    m, dy = level_motions(P, _level_rotations(drone))
    np.testing.assert_allclose(m[1:], drone.motions[1:], atol=1e-9)
    np.testing.assert_allclose(dy[1:], drone.vertical_steps[1:], atol=1e-9)
    np.testing.assert_allclose(-np.diff(drone.heights), drone.vertical_steps[1:], atol=1e-12)
    # ... also in a view, whose poses are re-based on its (tilted) first pose
    view = drone.select(40, 200)
    np.testing.assert_allclose(view.poses[0], np.eye(4), atol=1e-12)
    m, dy = level_motions(view.poses, _level_rotations(view))
    np.testing.assert_allclose(m[1:], view.motions[1:], atol=1e-9)
    np.testing.assert_allclose(dy[1:], view.vertical_steps[1:], atol=1e-9)
    np.testing.assert_allclose(view.world_poses, P[40:200])
    lp = view.level_poses  # gravity-aligned: rotations about y only, first the identity
    np.testing.assert_allclose(lp[:, 1, :3], np.tile([0.0, 1.0, 0.0], (160, 1)), atol=1e-12)
    np.testing.assert_allclose(lp[0], np.eye(4), atol=1e-12)
    # the rendered depth of the ground is the analytic one of the height and the attitude
    i = 120
    img, depth = drone.render(P[i])
    K = drone.camera.K
    n = gravity_in_camera(_level_rotations(drone))[i]
    for u, v in ((160, 230), (40, 200), (290, 180)):
        r = np.array([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], 1.0])
        if depth[v, u] < np.inf and abs(depth[v, u] - drone.heights[i] / (n @ r)) < 1e-3 * depth[v, u]:
            break
    else:
        pytest.fail("no ground pixel with the analytic depth")


def test_street_flight_with_a_tilted_camera():
    fl = SyntheticFlight(60, seed=2, camera_tilt_deg=15.0)
    assert fl.name == "synthetic(seed=2,n=60,tilt=15)"
    np.testing.assert_array_equal(fl.attitudes[:, :2], 0.0)
    np.testing.assert_allclose(gravity_in_camera(_level_rotations(fl)), fl.poses[:, 1, :3], atol=1e-12)
    m, dy = level_motions(fl.poses, _level_rotations(fl))
    np.testing.assert_allclose(m[1:], fl.motions[1:], atol=1e-9)
    np.testing.assert_allclose(dy[1:], 0.0, atol=1e-12)
    # the tilted camera's own planar motion is not the level one
    assert not np.allclose(motions_from_poses(fl.poses)[1:], fl.motions[1:], atol=1e-3)


def test_drone_flight_climbs_descends_hovers_tilts_and_turns(drone):
    h, att, m = drone.heights, np.rad2deg(drone.attitudes), drone.motions
    # heights between a few metres and 15 m, with climbs and descents of several metres
    assert 2.0 - 1e-9 <= h.min() and h.max() <= 15.0 + 1e-9 and h.max() - h.min() > 5.0
    dh = np.diff(h)
    assert dh[dh > 0].sum() > 3.0 and -dh[dh < 0].sum() > 3.0
    assert np.abs(dh).max() * drone.rate_hz <= 2.0 + 1e-6  # the peak climb rate, m/s
    # hovers: forward speed, drift and yaw exactly 0 for at least 12 frames, at the start and later
    assert len(drone.hovers) >= 2 and drone.hovers[0][0] == 1
    for a, b in drone.hovers:
        assert b - a >= 12
        np.testing.assert_array_equal(m[a:b], 0.0)
    a, b = drone.hovers[1]
    still = next(k for k in range(a, b) if abs(dh[k - 1]) < 1e-6)  # a hover frame without a climb
    diff = np.abs(drone.frame(still).astype(float) - drone.frame(still - 1).astype(float)).mean()
    assert 0.3 < diff < 2.5  # the sensor noise only
    # forward speed varies between the cruise legs (m/frame)
    moving = m[1:, 1][m[1:, 1] > 0.02]
    assert np.percentile(moving, 90) > 2.0 * np.percentile(moving, 10)
    # pitch and roll: up to the limit, never beyond, smooth
    assert 12.0 < np.abs(att[:, 1]).max() < 20.0 and 10.0 < np.abs(att[:, 0]).max() < 20.0
    assert np.abs(np.diff(att[:, :2], axis=0)).max() < 8.0
    # the body tilts into its acceleration: nose down to speed up, right wing down in right turns
    accel = np.gradient(np.nan_to_num(m[:, 1]))
    assert np.corrcoef(accel[2:-2], att[2:-2, 1])[0, 1] < -0.5
    turning = np.abs(np.nan_to_num(m[:, 2])) > 0.01
    assert np.mean(np.sign(att[turning, 0]) == np.sign(m[turning, 2])) > 0.95
    # yaw: the heading relative to the start
    np.testing.assert_allclose(drone.attitudes[1:, 2], np.cumsum(m[1:, 2]), atol=1e-12)
    # all five turn classes of the classifier, on the level frames
    assert set(turn_labels(drone.level_poses).tolist()) == {0, 1, 2, 3, 4}


def test_drone_flight_deterministic(drone):
    other = SyntheticFlight(length=300, seed=0, flight="drone", camera_tilt_deg=20.0)
    assert other.cache_key == drone.cache_key and drone.name == "synthetic(seed=0,n=300,drone,tilt=20)"
    np.testing.assert_array_equal(other.poses, drone.poses)
    np.testing.assert_array_equal(other.attitudes, drone.attitudes)
    for i in (0, 150, 299):
        np.testing.assert_array_equal(other.frame(i), drone.frame(i))
    seed1 = SyntheticFlight(length=300, seed=1, flight="drone", camera_tilt_deg=20.0)
    assert not np.allclose(seed1.heights, drone.heights)
    assert not np.array_equal(seed1.frame(10), drone.frame(10))
    assert SyntheticFlight(300, seed=0, flight="drone").cache_key != drone.cache_key


def _horizontal_distance(points_xz: np.ndarray, path: np.ndarray) -> float:
    return float(np.min(np.hypot(points_xz[:, None, 0] - path[None, :, 0], points_xz[:, None, 1] - path[None, :, 2])))


def test_field_has_open_ground_and_sparse_objects(drone):
    kinds = [pl.kind for pl in drone.planes]
    assert kinds[0] == "ground" and kinds.count("ground") == 1
    assert {"box", "post", "tree", "hut"} <= set(kinds)
    assert "wall" not in kinds and len(kinds) < 400
    assert drone.planes[0].overlays  # the detail layer on the macro layer
    path = drone.poses[:, :3, 3]
    for pl in drone.planes[1:]:
        assert _horizontal_distance(pl.corners()[:, [0, 2]], path) > drone.params["clearance"]
    # the ground is textured from 2 m and from 15 m, with objects in view now and then
    for h_cam in (2.0, 15.0):
        pose = _pose((0.0, -0.1, 0.3), np.deg2rad(20.0), [2.0, drone.ground_y - h_cam, 3.0])
        img, depth = drone.render(pose, noise_seed=0)
        ground, _ = _ground_mask(drone, pose, depth)
        assert ground.mean() > 0.5 and img[ground].std() > 15, h_cam
    assert max(len(cv2.ORB_create(nfeatures=500).detect(drone.frame(i), None)) for i in (60, 180)) >= 100


def test_street_at_altitude_keeps_walls_and_ground():
    for alt in (5.0, 10.0):
        fl = SyntheticFlight(120, seed=0, altitude=alt)
        assert fl.name == f"synthetic(seed=0,n=120,alt={alt:g})" and not fl.classic
        np.testing.assert_array_equal(fl.heights, alt)
        np.testing.assert_allclose(fl.poses[:, 1, 3], 0.0, atol=1e-12)
        assert fl.planes[0].origin[1] == alt
        walls = [pl for pl in fl.planes if pl.kind in ("wall", "facade")]
        assert len(walls) >= 4 and all(pl.origin[1] < -2.0 for pl in walls)  # tops above the camera
        assert fl.params["fog_start"] == pytest.approx(25.0 * alt / 1.6)
        assert fl.params["street_half_width"] == pytest.approx(5.0 * np.sqrt(alt / 1.6))
        for i in (0, 60):
            img = fl.frame(i)
            assert img.std() > 25 and len(cv2.ORB_create(nfeatures=500).detect(img, None)) >= 100
        # the far ground keeps its texture (mipmaps, not aliasing into noise or nothing)
        img, depth = fl.render(fl.poses[0])
        ground, zg = _ground_mask(fl, fl.poses[0], depth)
        assert ground.sum() > 2000 and img[ground].std() > 10


# -- the renderer against the flow of the plane-induced homography ----------------------------------------

def _pose(att: tuple[float, float, float], tilt: float, pos) -> np.ndarray:
    return se3(CAMERA_FROM_FRD @ euler_zyx(np.asarray(att, float)) @ camera_from_body(tilt).T, np.asarray(pos, float))


def _ground_mask(fl: SyntheticFlight, pose: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels whose rendered depth is the ground plane's, and the ground's z-depth per pixel."""
    K = fl.camera.K
    v, u = np.mgrid[0 : fl.height, 0 : fl.width].astype(float)
    r = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    n = pose[:3, :3].T @ np.array([0.0, 1.0, 0.0])  # down, in camera coordinates
    with np.errstate(divide="ignore"):
        zg = (fl.ground_y - pose[1, 3]) / (r @ n)
    return (zg > 0) & np.isfinite(depth) & (np.abs(depth - zg) <= 1e-3 * zg), zg


def _homography_flow_error(fl: SyntheticFlight, P0: np.ndarray, P1: np.ndarray) -> tuple[float, float, float]:
    """DIS backward flow of two rendered frames against the ground's homography flow: the median and
    90th percentile of the error (pixels) over ground pixels, and their share of the image."""
    a, d0 = fl.render(P0, noise_seed=7)
    b, d1 = fl.render(P1, noise_seed=8)
    flow = DenseFlow()(a, b)  # flow(q) = q - p_prev
    T = inv_se3(P0) @ P1  # camera 1 in camera 0: X0 = R X1 + t
    R, t = T[:3, :3], T[:3, 3]
    n = P1[:3, :3].T @ np.array([0.0, 1.0, 0.0])
    d = fl.ground_y - P1[1, 3]  # distance of camera 1 to the ground, along n
    K = fl.camera.K
    H = K @ (R + np.outer(t, n) / d) @ np.linalg.inv(K)  # q1 -> p0
    v, u = np.mgrid[0 : fl.height, 0 : fl.width].astype(float)
    q = np.stack([u, v, np.ones_like(u)], -1)
    p = q @ H.T
    p = p[..., :2] / p[..., 2:]
    analytic = q[..., :2] - p
    m1, _ = _ground_mask(fl, P1, d1)
    m0, _ = _ground_mask(fl, P0, d0)
    pi = np.rint(p).astype(int)
    inside = (pi[..., 0] >= 0) & (pi[..., 0] < fl.width) & (pi[..., 1] >= 0) & (pi[..., 1] < fl.height)
    src = np.zeros_like(m1)
    src[inside] = m0[pi[..., 1][inside], pi[..., 0][inside]]
    mask = cv2.erode((m1 & src).astype(np.uint8), np.ones((9, 9), np.uint8)).astype(bool)
    mask[:8], mask[-8:], mask[:, :8], mask[:, -8:] = False, False, False, False
    err = np.linalg.norm(flow - analytic, axis=-1)[mask]
    return float(np.median(err)), float(np.percentile(err, 90)), float(mask.mean())


@pytest.mark.parametrize("h_cam, att_deg, tilt_deg", [
    (1.6, (0.0, 0.0, 0.0), 0.0),  # low, level
    (4.0, (-10.0, 15.0, -60.0), 35.0),  # rolled left, nose up, tilted down
    (15.0, (8.0, -12.0, 30.0), 20.0),  # high, rolled right, nose down, tilted
])
def test_rendered_flow_is_the_ground_homography(h_cam, att_deg, tilt_deg):
    fl = SyntheticFlight(60, seed=0, flight="drone")
    att0, tilt = np.deg2rad(att_deg), np.deg2rad(tilt_deg)
    pos0 = np.array([3.0, fl.ground_y - h_cam, 5.0])
    heading = np.array([np.sin(att0[2]), 0.0, np.cos(att0[2])])
    pos1 = pos0 + 0.04 * h_cam * heading + np.array([0.02, -0.01, 0.0]) * h_cam  # forward, right, up
    att1 = att0 + np.deg2rad([1.0, -0.7, 1.5])
    med, p90, share = _homography_flow_error(fl, _pose(att0, tilt, pos0), _pose(att1, tilt, pos1))
    assert share > 0.25 and med < 0.2 and p90 < 1.0, (med, p90, share)


@pytest.mark.parametrize("which", ["lowest", "highest"])
def test_flight_frames_flow_is_the_ground_homography(drone, which):
    moving = np.flatnonzero(np.nan_to_num(drone.motions[:, 1]) > 0.1)
    i = int(moving[np.argmin(drone.heights[moving])] if which == "lowest" else moving[np.argmax(drone.heights[moving])])
    med, p90, share = _homography_flow_error(drone, drone.poses[i - 1], drone.poses[i])
    assert share > 0.25 and med < 0.2 and p90 < 1.0, (i, drone.heights[i], med, p90, share)


def test_street_at_10m_flow_is_the_ground_homography():
    fl = SyntheticFlight(60, seed=0, altitude=10.0, speed=1.0)
    med, p90, share = _homography_flow_error(fl, fl.poses[4], fl.poses[5])
    assert share > 0.05 and med < 0.25, (med, p90, share)


def test_mipmapped_marker_lands_where_projected():
    """A bright square on the ground, seen from 12 m by a rolled, pitched, tilted camera (texture levels
    above 0): the centroid of its image is the area-weighted centroid of its projection."""
    fl = SyntheticFlight(60, seed=3, flight="drone", camera_tilt_deg=25.0)
    pose = _pose(np.deg2rad([6.0, -10.0, 20.0]), np.deg2rad(25.0), [1.0, fl.ground_y - 12.0, 2.0])
    ppm, size = 100.0, 2048
    tex = np.full((size, size), 100, np.uint8)
    c0 = 1000
    tex[c0 - 32 : c0 + 32, c0 - 32 : c0 + 32] = 250  # 0.64 m square centred on texel (999.5, 999.5)
    R = pose[:3, :3]
    hit = pose[:3, 3] + R[:, 2] * (12.0 / R[1, 2])  # where the optical axis meets the ground
    target = hit + np.array([1.5, 0.0, -2.0])
    origin = np.array([0.0, fl.ground_y, 0.0])
    off = tuple(c0 - 0.5 - (target - origin)[[0, 2]] * ppm)  # texel (c0 - 0.5) on the target
    fl._planes = [TexturedPlane(origin=origin, e1=np.array([1.0, 0.0, 0.0]), e2=np.array([0.0, 0.0, 1.0]),
                                size=None, texture=tex, ppm=ppm, offset=off, kind="ground")]
    img, _ = fl.render(pose)
    # the expected centroid: points of the square projected, weighted by the image area they cover
    s = (np.arange(400) + 0.5) / 400 * 0.64 - 0.32
    g = target[None, None, :] + s[:, None, None] * np.array([1.0, 0, 0]) + s[None, :, None] * np.array([0, 0, 1.0])
    Xc = (g.reshape(-1, 3) - pose[:3, 3]) @ R
    K = fl.camera.K
    u, v = K[0, 0] * Xc[:, 0] / Xc[:, 2] + K[0, 2], K[1, 1] * Xc[:, 1] / Xc[:, 2] + K[1, 2]
    w = 1.0 / Xc[:, 2] ** 3  # image area per plane area: f^2 (n.X) / z^3, n.X the plane's distance
    eu, ev = float((w * u).sum() / w.sum()), float((w * v).sum() / w.sum())
    x0, y0 = int(eu) - 15, int(ev) - 15
    patch = img[y0 : y0 + 31, x0 : x0 + 31].astype(float) - 100.0
    assert patch.max() > 60 and patch[0].max() < 2 and patch[-1].max() < 2  # the whole square, mip-blurred
    yy, xx = np.mgrid[y0 : y0 + 31, x0 : x0 + 31]
    cu, cv_ = (patch * xx).sum() / patch.sum(), (patch * yy).sum() / patch.sum()
    print(f"marker centroid error {cu - eu:+.3f} {cv_ - ev:+.3f} px")
    assert abs(cu - eu) < 0.2 and abs(cv_ - ev) < 0.2, (cu, eu, cv_, ev)


# -- sources, parameters -------------------------------------------------------------------------------------

@pytest.mark.parametrize("kw, label", [
    ({}, "synthetic(seed=0,n=30)"),
    ({"flight": "drone", "camera_tilt_deg": 20.0}, "synthetic(seed=0,n=30,drone,tilt=20)"),
    ({"altitude": 5.0}, "synthetic(seed=0,n=30,alt=5)"),
    ({"flight": "drone", "scene": "street", "altitude": 4.0}, "synthetic(seed=0,n=30,drone,street,alt=4)"),
    ({"scene": "field", "frames": (2, 20)}, "synthetic(seed=0,n=30,field)[2:20]"),
])
def test_source_spec_opens_the_synthetic_flights(kw, label):
    spec = SourceSpec("synthetic", length=30, **kw)
    assert spec.label == label
    seq = open_source(spec)
    assert seq.name == label
    again = SourceSpec(**spec.as_dict())  # a JSON round trip, as to a worker
    assert again.label == label and open_source(again).cache_key == seq.cache_key
    flight = seq if isinstance(seq, SyntheticFlight) else None
    if "frames" not in kw:
        assert flight is not None and flight.flight == kw.get("flight", "street")
        assert flight.camera_tilt == pytest.approx(np.deg2rad(kw.get("camera_tilt_deg", 0.0)))
    assert len(seq.heights) == len(seq) and seq.attitudes.shape == (len(seq), 3)


def test_bad_new_parameters():
    for kw in ({"flight": "plane"}, {"scene": "forest"}, {"altitude": 0.0}, {"camera_tilt_deg": 95.0},
               {"flight": "drone", "altitude_range": (5.0, 2.0)}, {"flight": "drone", "hover_frames": (0, 3)},
               {"fog_start": 50.0, "fog_end": 40.0}, {"flight": "drone", "max_tilt_deg": 0.0}):
        with pytest.raises(UsageError):
            SyntheticFlight(length=20, **kw)
