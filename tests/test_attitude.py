"""Attitude, the level frame and level motions (sparsenav.geometry) against hand-computed cases."""

from __future__ import annotations

import numpy as np

from sparsenav.geometry import (
    camera_from_body,
    euler_from_matrix,
    euler_zyx,
    gravity_in_camera,
    integrate_motions,
    level_from_camera,
    level_motions,
    motions_from_poses,
)


def test_level_camera_is_identity():
    assert np.allclose(level_from_camera(np.zeros(3)), np.eye(3))
    assert np.allclose(gravity_in_camera(np.eye(3)), [0.0, 1.0, 0.0])


def test_tilted_camera_looks_down():
    tau = np.deg2rad(30.0)
    L = level_from_camera(np.zeros(3), tau)
    # the optical axis, in the level frame, points forward and down by the tilt (y is down)
    assert np.allclose(L @ [0.0, 0.0, 1.0], [0.0, np.sin(tau), np.cos(tau)])
    # gravity seen from the camera: mostly down, partly along the optical axis
    assert np.allclose(gravity_in_camera(L), [0.0, np.cos(tau), np.sin(tau)])


def test_pitch_and_roll_directions():
    # nose up by 10 degrees: the (untilted) optical axis points up, i.e. negative y of the level frame
    up = level_from_camera(np.array([0.0, np.deg2rad(10.0), 0.0])) @ [0.0, 0.0, 1.0]
    assert np.isclose(up[1], -np.sin(np.deg2rad(10.0)))
    # right wing down by 10 degrees: the camera's right axis points down
    right = level_from_camera(np.array([np.deg2rad(10.0), 0.0, 0.0])) @ [1.0, 0.0, 0.0]
    assert np.isclose(right[1], np.sin(np.deg2rad(10.0)))
    # the yaw does not change the level frame
    a = np.array([0.1, -0.2, 0.0])
    assert np.allclose(level_from_camera(a), level_from_camera(a + [0.0, 0.0, 1.3]))


def test_euler_round_trip_and_camera_mount():
    a = np.array([[0.1, -0.2, 0.3], [-0.5, 0.4, -2.0]])
    assert np.allclose(euler_from_matrix(euler_zyx(a)), a)
    C = camera_from_body(0.0)
    assert np.allclose(C @ [1.0, 0.0, 0.0], [0.0, 0.0, 1.0])  # body forward = optical axis
    assert np.allclose(C @ [0.0, 1.0, 0.0], [1.0, 0.0, 0.0])  # body right = image right
    assert np.allclose(C @ [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])  # body down = image down


def test_level_motions_remove_the_tilt():
    # a level trajectory (planar motions), seen by a camera pitched and rolled differently per frame
    rng = np.random.default_rng(0)
    m = np.column_stack([rng.normal(0, 0.05, 30), rng.uniform(0.3, 0.8, 30), rng.normal(0, 0.05, 30)])
    m[0] = np.nan
    level_poses = integrate_motions(m)
    climb = np.cumsum(rng.normal(0, 0.1, 30))
    level_poses[:, 1, 3] = climb  # vertical steps (y down)
    att = np.column_stack([rng.normal(0, 0.2, 30), rng.normal(0, 0.2, 30), np.zeros(30)])
    L = level_from_camera(att, np.deg2rad(15.0))
    cam_poses = level_poses.copy()
    cam_poses[:, :3, :3] = level_poses[:, :3, :3] @ L  # R_world_camera = R_world_level R_level_camera
    got, dy = level_motions(cam_poses, L)
    assert np.allclose(got[1:], m[1:], atol=1e-9)
    # each vertical step in the level frame of the step's start (pure yaw: the world's y)
    assert np.allclose(dy[1:], np.diff(climb), atol=1e-9)
    # without the level rotations the tilted camera's planar motion is wrong
    assert not np.allclose(motions_from_poses(cam_poses)[1:], m[1:], atol=1e-3)
    # a level camera: level_motions is motions_from_poses
    got0, _ = level_motions(level_poses)
    assert np.allclose(got0[1:], m[1:])
