"""KITTI and TUM pose files: read, write (atomically), detect the format.

- **KITTI**: one line per frame, 12 floats = the 3x4 camera-to-world matrix [R|t]
  row-major. Blank lines are ignored; no comments (a ``#`` line is reported as
  malformed, since the KITTI devkit would choke on it too).
- **TUM**: ``timestamp tx ty tz qx qy qz qw`` (seconds, metres, unit quaternion with
  the scalar last); ``#`` comment lines and blank lines are ignored; commas are
  accepted as separators. Quaternions are normalised on reading; a zero quaternion is
  an error. Timestamps must not decrease (association relies on sorted times).

Every error is a ``DataError`` naming the file and, where it applies, the line
(:func:`sparsenav.io.lines.read_lines`).
Values are written with 12 significant digits (``%.12e``) so that a round trip is
exact to far below 1e-6.
"""

from __future__ import annotations

import os

import numpy as np
from scipy.spatial.transform import Rotation

from sparsenav.errors import DataError
from sparsenav.io.atomic import atomic_write_text
from sparsenav.io.lines import read_lines

__all__ = [
    "read_kitti_poses", "write_kitti_poses", "read_tum_poses", "write_tum_poses",
    "read_poses_any", "detect_pose_format", "quat_to_rotmat", "rotmat_to_quat",
]


def quat_to_rotmat(q_xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(...,3,3)`` from quaternions ``(...,4)`` in (x, y, z, w) order."""
    q = np.asarray(q_xyzw, float)
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))


def rotmat_to_quat(R: np.ndarray) -> np.ndarray:
    """Quaternions ``(...,4)`` (x, y, z, w), w >= 0, from rotation matrices ``(...,3,3)``."""
    R = np.asarray(R, float)
    q = Rotation.from_matrix(R.reshape(-1, 3, 3)).as_quat()
    q = np.where(q[:, 3:4] < 0, -q, q)
    return q.reshape(R.shape[:-2] + (4,))


def read_kitti_poses(path: str | os.PathLike) -> np.ndarray:
    """Read a KITTI pose file -> ``(N, 4, 4)`` camera-to-world transforms."""
    lines = read_lines(path, "Pose file", comment=None, check_text=True)
    rows = [lines.numbers(k, s, 12, "a 3x4 matrix row-major") for k, s in lines]
    if not rows:
        raise DataError(f"Pose file {lines.path} holds no poses.")
    M = np.stack(rows).reshape(-1, 3, 4)
    out = np.zeros((len(M), 4, 4))
    out[:, :3, :] = M
    out[:, 3, 3] = 1.0
    return out


def _check_poses(poses: np.ndarray) -> np.ndarray:
    P = np.asarray(poses, float)
    if P.ndim != 3 or P.shape[1:] not in ((4, 4), (3, 4)):
        raise DataError(f"Poses must have shape (N,4,4) or (N,3,4), got {P.shape}.")
    if not np.all(np.isfinite(P)):
        raise DataError("Poses contain non-finite values; nothing was written.")
    return P


def write_kitti_poses(path: str | os.PathLike, poses: np.ndarray) -> None:
    """Write ``(N,4,4)`` (or ``(N,3,4)``) poses as a KITTI pose file, atomically."""
    P = _check_poses(poses)
    rows = P[:, :3, :].reshape(len(P), 12)
    text = "".join(" ".join(f"{v:.12e}" for v in r) + "\n" for r in rows)
    atomic_write_text(path, text)


def read_tum_poses(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM trajectory -> ``(timestamps (N,) s, poses (N,4,4))``."""
    lines = read_lines(path, "Pose file", check_text=True)
    rows, linenos = [], []
    for k, s in lines:
        v = lines.numbers(k, s, 8, "timestamp tx ty tz qx qy qz qw")
        n = np.linalg.norm(v[4:])
        if n < 1e-9:
            raise lines.error(k, "the quaternion is zero.")
        v[4:] /= n
        rows.append(v)
        linenos.append(k)
    if not rows:
        raise DataError(f"Pose file {lines.path} holds no poses.")
    A = np.stack(rows)
    t = A[:, 0]
    bad = np.nonzero(np.diff(t) < 0)[0]
    if len(bad):
        raise lines.error(linenos[bad[0] + 1], f"timestamp {t[bad[0] + 1]!r} goes back in time.")
    poses = np.zeros((len(A), 4, 4))
    poses[:, :3, :3] = quat_to_rotmat(A[:, 4:8])
    poses[:, :3, 3] = A[:, 1:4]
    poses[:, 3, 3] = 1.0
    return t, poses


def write_tum_poses(path: str | os.PathLike, timestamps: np.ndarray, poses: np.ndarray) -> None:
    """Write a TUM trajectory (``timestamp tx ty tz qx qy qz qw``), atomically."""
    P = _check_poses(poses)
    t = np.asarray(timestamps, float).reshape(-1)
    if len(t) != len(P):
        raise DataError(f"{len(t)} timestamps for {len(P)} poses; they must match.")
    q = rotmat_to_quat(P[:, :3, :3])
    lines = ["# timestamp tx ty tz qx qy qz qw\n"]
    for ti, tr, qi in zip(t, P[:, :3, 3], q):
        lines.append(f"{ti:.9f} " + " ".join(f"{v:.12e}" for v in (*tr, *qi)) + "\n")
    atomic_write_text(path, "".join(lines))


def detect_pose_format(path: str | os.PathLike) -> str:
    """``"kitti"`` (12 columns) or ``"tum"`` (8 columns), from the first data line."""
    lines = read_lines(path, "Pose file", check_text=True)
    for k, s in lines:
        n = len(s.replace(",", " ").split())
        if n == 12:
            return "kitti"
        if n == 8:
            return "tum"
        raise lines.error(k, f"{n} columns is neither a KITTI pose file (12) nor a TUM trajectory (8).")
    raise DataError(f"Pose file {lines.path} holds no poses.")


def read_poses_any(path: str | os.PathLike) -> tuple[np.ndarray | None, np.ndarray]:
    """Read a KITTI or TUM pose file -> ``(timestamps or None, poses (N,4,4))``."""
    if detect_pose_format(path) == "kitti":
        return None, read_kitti_poses(path)
    return read_tum_poses(path)
