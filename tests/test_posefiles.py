"""KITTI / TUM pose files: round trips, format detection, errors naming file and line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from sparsenav.errors import DataError
from sparsenav.io.posefiles import (
    detect_pose_format,
    quat_to_rotmat,
    read_kitti_poses,
    read_poses_any,
    read_tum_poses,
    rotmat_to_quat,
    write_kitti_poses,
    write_tum_poses,
)

finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)
quat = st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4).filter(lambda q: np.linalg.norm(q) > 1e-3)
pose = st.tuples(quat, st.tuples(finite, finite, finite))


def _poses(items) -> np.ndarray:
    P = np.zeros((len(items), 4, 4))
    for k, (q, t) in enumerate(items):
        P[k, :3, :3] = Rotation.from_quat(np.asarray(q) / np.linalg.norm(q)).as_matrix()
        P[k, :3, 3] = t
        P[k, 3, 3] = 1
    return P


@settings(max_examples=40, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(pose, min_size=1, max_size=6))
def test_kitti_round_trip(tmp_path, items):
    P = _poses(items)
    f = tmp_path / "p.txt"
    write_kitti_poses(f, P)
    Q = read_kitti_poses(f)
    np.testing.assert_allclose(Q, P, atol=1e-6, rtol=0)
    assert detect_pose_format(f) == "kitti"


@settings(max_examples=40, deadline=None, database=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(pose, min_size=1, max_size=6), st.floats(0, 2e9, allow_nan=False))
def test_tum_round_trip(tmp_path, items, t0):
    P = _poses(items)
    t = t0 + 0.05 * np.arange(len(P))
    f = tmp_path / "p.tum"
    write_tum_poses(f, t, P)
    t2, Q = read_tum_poses(f)
    np.testing.assert_allclose(t2, t, atol=1e-6, rtol=0)
    np.testing.assert_allclose(Q, P, atol=1e-6, rtol=0)
    ts, Q2 = read_poses_any(f)
    assert ts is not None and np.allclose(Q2, Q)


def test_quaternion_known_values():
    # 90 degrees about z: (x, y, z, w) = (0, 0, sin45, cos45)
    R = quat_to_rotmat(np.array([0, 0, np.sqrt(0.5), np.sqrt(0.5)]))
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    q = rotmat_to_quat(R)
    np.testing.assert_allclose(q, [0, 0, np.sqrt(0.5), np.sqrt(0.5)], atol=1e-12)


def test_tum_comments_commas_and_normalisation(tmp_path):
    f = tmp_path / "gt.txt"
    f.write_text("# header\n\n1.0 1 2 3 0 0 0 2\n2.0, 4, 5, 6, 0, 0, 0, 1\n")
    t, P = read_tum_poses(f)
    np.testing.assert_allclose(t, [1.0, 2.0])
    np.testing.assert_allclose(P[:, :3, :3], np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(P[1, :3, 3], [4, 5, 6])


@pytest.mark.parametrize(
    "text, reader, line, words",
    [
        ("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", read_kitti_poses, 2, "expected 12 numbers"),
        ("1 0 0 0 0 1 0 0 0 0 1 x\n", read_kitti_poses, 1, "not a number"),
        ("1 0 0 0 0 1 0 0 0 0 1 nan\n", read_kitti_poses, 1, "non-finite"),
        ("# c\n1 0 0 0 0 0 0 1\n2 0 0 0 0 0 0\n", read_tum_poses, 3, "expected 8 numbers"),
        ("1 0 0 0 0 0 0 0\n", read_tum_poses, 1, "quaternion is zero"),
        ("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", read_tum_poses, 2, "back in time"),
        ("# c\n1 2 3\n", read_poses_any, 2, "neither a KITTI"),
    ],
)
def test_malformed_lines_name_file_and_line(tmp_path, text, reader, line, words):
    f = tmp_path / "bad.txt"
    f.write_text(text)
    with pytest.raises(DataError) as e:
        reader(f)
    assert f"{f}:{line}:" in str(e.value) and words in str(e.value)


def test_missing_empty_and_bad_shape(tmp_path):
    with pytest.raises(DataError, match="does not exist"):
        read_kitti_poses(tmp_path / "nope.txt")
    (tmp_path / "empty.txt").write_text("\n# only a comment\n")
    with pytest.raises(DataError, match="holds no poses"):
        read_poses_any(tmp_path / "empty.txt")
    with pytest.raises(DataError, match="shape"):
        write_kitti_poses(tmp_path / "x.txt", np.zeros((3, 3, 3)))
    with pytest.raises(DataError, match="timestamps for"):
        write_tum_poses(tmp_path / "x.txt", np.zeros(2), np.broadcast_to(np.eye(4), (3, 4, 4)))
    assert not (tmp_path / "x.txt").exists()


def test_real_kitti_pose_file(kitti_root: Path):
    P = read_kitti_poses(kitti_root / "poses" / "07.txt")
    assert P.shape == (1101, 4, 4)
    np.testing.assert_allclose(P[0], np.eye(4), atol=1e-6)
    R = P[:, :3, :3]
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
