"""Tests of sparsenav.geometry: SE(3) algebra, Rodrigues/log, planar motions, eq. 21-22."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sparsenav import geometry as g

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite).map(np.array)
# rotation vectors with angle below pi - 1e-3 (log is unique there)
rotvec = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1), st.floats(0.0, np.pi - 1e-3)).map(
    lambda a: (np.array(a[:3]) / max(np.linalg.norm(a[:3]), 1e-9)) * a[3] if np.linalg.norm(a[:3]) > 1e-3 else np.zeros(3)
)
pose = st.tuples(rotvec, vec3).map(lambda rt: g.se3(g.rodrigues(rt[0]), rt[1]))
planar = st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-np.pi + 1e-6, np.pi - 1e-6)).map(np.array)

SET = settings(max_examples=60, deadline=None)


@SET
@given(pose)
def test_inverse_is_inverse(T):
    assert np.allclose(g.inv_se3(T) @ T, np.eye(4), atol=1e-9)
    assert np.allclose(T @ g.inv_se3(T), np.eye(4), atol=1e-9)


@SET
@given(pose, pose, pose)
def test_composition_associative_and_inverse_of_product(A, B, C):
    assert np.allclose((A @ B) @ C, A @ (B @ C), atol=1e-9)
    assert np.allclose(g.inv_se3(A @ B), g.inv_se3(B) @ g.inv_se3(A), atol=1e-9)
    # composition stays in SE(3): orthonormal rotation, det +1, last row (0,0,0,1)
    P = A @ B @ C
    R = P[:3, :3]
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9)
    assert np.isclose(np.linalg.det(R), 1.0, atol=1e-9)
    assert np.allclose(P[3], [0, 0, 0, 1])


@SET
@given(rotvec)
def test_rodrigues_log_round_trip(v):
    R = g.rodrigues(v)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(g.log_so3(R), v, atol=1e-6)
    assert np.isclose(g.rotation_angle(R), np.linalg.norm(v), atol=1e-6)
    assert np.allclose(g.rodrigues(g.log_so3(R)), R, atol=1e-9)


def test_rodrigues_known_values():
    # 90 degrees about z maps x to y
    R = g.rodrigues(np.array([0, 0, np.pi / 2]))
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    assert np.allclose(g.rodrigues(np.zeros(3)), np.eye(3))
    # batched
    vs = np.array([[0, 0, 0.3], [0.1, -0.2, 0.4]])
    assert np.allclose(g.rodrigues(vs)[1], g.rodrigues(vs[1]))


def test_log_near_pi():
    for axis in (np.array([1.0, 0, 0]), np.array([0, 1.0, 1.0]) / np.sqrt(2), np.array([0.2, -0.5, 0.84])):
        axis = axis / np.linalg.norm(axis)
        R = g.rodrigues(axis * np.pi)
        v = g.log_so3(R)
        assert np.isclose(np.linalg.norm(v), np.pi, atol=1e-6)
        assert np.allclose(g.rodrigues(v), R, atol=1e-6)


@SET
@given(planar)
def test_planar_round_trip(m):
    T = g.se3_from_planar(m)
    assert np.allclose(g.planar_from_se3(T), m, atol=1e-9)
    # the rotation is Rodrigues of (0, yaw, 0)
    assert np.allclose(T[:3, :3], g.rodrigues(np.array([0.0, m[2], 0.0])), atol=1e-12)


def test_positive_yaw_is_right_turn():
    R = g.yaw_rotation(np.array(0.3))
    fwd = R @ [0, 0, 1]
    assert fwd[0] > 0 and fwd[2] > 0  # forward axis turned towards +x (right)


@SET
@given(st.lists(planar, min_size=2, max_size=12))
def test_integrate_motions_inverts_motions_from_poses(ms):
    m = np.array(ms)
    m[0] = np.nan
    P = g.integrate_motions(m)
    assert np.allclose(P[0], np.eye(4))
    back = g.motions_from_poses(P)
    assert np.all(np.isnan(back[0]))
    assert np.allclose(back[1:], m[1:], atol=1e-8)


def test_integrate_motions_eq21_22_by_hand():
    # forward 1 m, then turn right 90 deg while moving 1 m forward, then 1 m forward
    m = np.array([[np.nan] * 3, [0, 1, 0], [0, 1, np.pi / 2], [0, 1, 0]])
    P = g.integrate_motions(m)
    assert np.allclose(P[1][:3, 3], [0, 0, 1])
    assert np.allclose(P[2][:3, 3], [0, 0, 2])  # translation in the frame of i-1 (before turning)
    assert np.allclose(P[3][:3, 3], [1, 0, 2], atol=1e-12)  # now facing +x


@SET
@given(st.lists(pose, min_size=2, max_size=8))
def test_relative_and_integrate_relative_round_trip(ps):
    P = np.array(ps)
    rel = g.relative_poses(P)
    Q = g.integrate_relative(rel, start=P[0])
    assert np.allclose(Q, P, atol=1e-8)


def test_step_lengths_and_path_length():
    P = np.tile(np.eye(4), (4, 1, 1))
    P[:, :3, 3] = [[0, 0, 0], [3, 4, 0], [3, 4, 1], [3, 4, 1]]
    assert np.allclose(g.step_lengths(P), [0, 5, 1, 0])
    assert g.path_length(P) == pytest.approx(6.0)


@SET
@given(st.lists(planar, min_size=2, max_size=8))
def test_mirror_negates_dx_and_yaw(ms):
    m = np.array(ms)
    P = g.integrate_motions(m)
    mm = g.motions_from_poses(g.mirror_poses(P))
    assert np.allclose(mm[1:, 0], -m[1:, 0], atol=1e-8)
    assert np.allclose(mm[1:, 1], m[1:, 1], atol=1e-8)
    assert np.allclose(mm[1:, 2], -m[1:, 2], atol=1e-8)


def test_planar_ground_truth_of_a_drone_is_its_levelled_planar_trajectory():
    """``planar_ground_truth``: with the attitude, the planned planar motions of the level frames integrated
    (what the navigator outputs; the climbs are not in it); without, or with a missing pose, the poses."""
    from sparsenav.data.synthetic import SyntheticFlight
    from sparsenav.geometry import integrate_motions, planar_ground_truth

    fl = SyntheticFlight(80, seed=5, flight="drone", camera_tilt_deg=10.0)
    gt = planar_ground_truth(fl.poses, fl.attitudes, fl.camera_tilt)
    np.testing.assert_allclose(gt, integrate_motions(fl.motions), atol=1e-8)
    assert np.ptp(fl.poses[:, 1, 3]) > 0.5 and np.all(gt[:, 1, 3] == 0.0)  # it climbs; the planar truth does not
    np.testing.assert_array_equal(planar_ground_truth(fl.poses), fl.poses)  # no attitude: the poses
    partial = fl.poses.copy()
    partial[3] = np.nan
    assert np.isnan(planar_ground_truth(partial, fl.attitudes)[3]).all()
    assert planar_ground_truth(None, fl.attitudes) is None


def test_planar_projection_keeps_the_planar_steps_and_drops_pitch_roll_and_climb():
    """``planar_projection``: a planar trajectory is its own projection; a trajectory that also pitches, rolls
    and climbs projects onto the integral of its own steps' (dx, dz, yaw), which the KITTI metric then finds
    exact against the planar truth and not against the 3-D poses; a missing pose leaves the poses."""
    from sparsenav.evaluation.metrics import kitti_errors

    rng = np.random.default_rng(3)
    m = np.column_stack([rng.normal(0, 0.05, 60), rng.uniform(0.8, 1.2, 60), rng.normal(0, 0.02, 60)])
    m[0] = 0.0
    P = g.integrate_motions(m)
    np.testing.assert_allclose(g.planar_projection(P), P, atol=1e-12)
    rel = g.se3_from_planar(m[1:])
    wobble = g.rodrigues(np.column_stack([rng.normal(0, 0.01, 59), np.zeros(59), rng.normal(0, 0.01, 59)]))
    rel[:, :3, :3] = rel[:, :3, :3] @ wobble
    rel[:, 1, 3] = rng.normal(0, 0.02, 59)
    P3 = g.integrate_relative(rel)
    proj = g.planar_projection(P3)
    np.testing.assert_allclose(g.motions_from_poses(proj)[1:], g.motions_from_poses(P3)[1:], atol=1e-9)
    assert np.all(proj[:, 1, 3] == 0.0)
    k_planar = kitti_errors(proj, proj, lengths=[5.0, 10.0])
    k_3d = kitti_errors(P3, proj, lengths=[5.0, 10.0])
    assert k_planar.t_err < 1e-12 and k_planar.r_err < 1e-7
    assert k_3d.r_err > 1e-3 and k_3d.t_err > 1e-3
    partial = P3.copy()
    partial[4] = np.nan
    assert np.isnan(g.planar_projection(partial)[4]).all()


@pytest.mark.parametrize("tilt_deg", [0.0, 20.0])
def test_relative_camera_rotations_are_the_flights_own(tilt_deg):
    """The camera's rotation between two frames' attitudes (roll, pitch, yaw of the body, the camera pitched down
    by the tilt) is the rotation of the flight's own relative poses ``T_{i-1}^{-1} T_i``; row 0 is NaN without the
    attitude before, and the rotation from it with one."""
    from sparsenav.data.synthetic import SyntheticFlight

    f = SyntheticFlight(60, seed=7, flight="drone", width=64, height=48, camera_tilt_deg=tilt_deg)
    A = np.asarray(f.attitudes, float)
    assert np.ptp(A, axis=0).min() > 1e-3  # it rolls, pitches and turns
    P = np.asarray(f.poses, float)
    R = g.relative_camera_rotations(A, float(f.camera_tilt))
    np.testing.assert_allclose(R[1:], (np.linalg.inv(P[:-1]) @ P[1:])[:, :3, :3], atol=1e-12)
    assert np.isnan(R[0]).all()
    R1 = g.relative_camera_rotations(A[1:], float(f.camera_tilt), prev=A[0])
    np.testing.assert_allclose(R1, R[1:], atol=1e-12)


def _one_vector_cases() -> np.ndarray:
    rng = np.random.default_rng(7)
    v = np.concatenate([rng.normal(size=(400, 3)) * rng.choice([1e-9, 1e-4, 0.01, 0.3, 2.0, 3.1], size=(400, 1)),
                        [[0.0, 0.0, 0.0], [1e-13, 0.0, 0.0], [0.0, np.pi, 0.0], [0.0, 1.0, 0.0], [0.0, -1.0, 0.0],
                         [np.nan, 0.0, 0.0], [0.0, 1e-13, 1.0], [-2.0, 0.5, 1e-14]]])
    return v


def test_rodrigues_of_one_vector_is_the_batch_result_to_the_bit():
    """The one-vector path (the stream's) does the batch path's operations in its order: identical bits."""
    v = _one_vector_cases()
    batch = g.rodrigues(v)
    for i, w in enumerate(v):
        for shaped in (w, w[None]):
            one = g.rodrigues(shaped)
            assert one.shape == shaped.shape[:-1] + (3, 3)
            assert np.array_equal(one.reshape(3, 3), batch[i], equal_nan=True), (i, w)


def test_level_from_normal_of_one_normal_is_the_batch_result_to_the_bit():
    n = _one_vector_cases()
    n[:, 1] = np.abs(n[:, 1]) + 0.5 * (np.arange(len(n)) % 2)  # mostly towards the ground, some level with it
    with np.errstate(invalid="ignore"):  # the zero normal: NaN both ways
        batch = g.level_from_normal(n)
    for i, w in enumerate(n):
        for shaped in (w, w[None]):
            with np.errstate(invalid="ignore"):
                one = g.level_from_normal(shaped)
            assert one.shape == shaped.shape[:-1] + (3, 3)
            assert np.array_equal(one.reshape(3, 3), batch[i], equal_nan=True), (i, w)
    up = g.level_from_normal(np.array([0.0, 1.0, 0.0]))
    assert np.array_equal(up, np.eye(3))  # a level camera's frame is its own


def test_cross_columns_is_np_cross_along_the_first_axis():
    from sparsenav.geometry import cross_columns

    rng = np.random.default_rng(5)
    a, b = rng.normal(size=3), rng.normal(size=3)
    np.testing.assert_allclose(cross_columns(a, b), np.cross(a, b), rtol=0, atol=1e-15)
    A, B = rng.normal(size=(3, 7)), rng.normal(size=(3, 7))
    np.testing.assert_allclose(cross_columns(A, B), np.cross(A.T, B.T).T, rtol=0, atol=1e-15)
    np.testing.assert_allclose(cross_columns(a, B), np.cross(a, B.T).T, rtol=0, atol=1e-15)  # a vector against columns
