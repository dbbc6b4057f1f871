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
