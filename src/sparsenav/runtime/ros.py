"""Poses as ROS messages want them, without ROS installed (used by docs/runtime.md's ROS node).

``FrameResult.pose`` is the camera-to-world transform of the integrated trajectory. Its world
frame is the first camera's optical frame: x right, y down, z forward (KITTI's, and ROS's
``*_optical`` convention of REP 103), not the x forward / y left / z up of a ROS ``map`` or
``odom``. Publish it under its own frame id (default ``"sparsenav_world"``, never the image's
camera frame: the pose is not expressed in that frame) and, to see it beside REP-103 frames,
attach that frame to one with the static rotation ``OPTICAL_IN_FLU``, e.g.
``rosrun tf2_ros static_transform_publisher 0 0 0 -0.5 0.5 -0.5 0.5 odom sparsenav_world``.

Quaternions are ``(x, y, z, w)``, the order of ``geometry_msgs/Quaternion``, unit norm, w >= 0.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from sparsenav.io.posefiles import rotmat_to_quat

__all__ = ["pose_to_position_quaternion", "pose_stamped_fields", "WORLD_FRAME", "OPTICAL_IN_FLU"]

#: Default ``header.frame_id`` of published poses.
WORLD_FRAME = "sparsenav_world"
#: Orientation (x, y, z, w) of an optical frame (x right, y down, z forward) in a REP-103 frame
#: (x forward, y left, z up) at the same origin.
OPTICAL_IN_FLU = (-0.5, 0.5, -0.5, 0.5)


def pose_to_position_quaternion(T: Any) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """``((x, y, z), (qx, qy, qz, qw))`` of a 4x4 or 3x4 rigid transform [R|t]."""
    M = np.asarray(T, dtype=float)
    if M.shape not in ((4, 4), (3, 4)):
        raise ValueError(f"A pose must be a 4x4 or 3x4 matrix, got shape {M.shape}.")
    if not np.isfinite(M[:3]).all():
        raise ValueError("The pose holds NaN or infinite values.")
    R = M[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-4) or np.linalg.det(R) <= 0:
        raise ValueError("The pose's 3x3 block is not a rotation matrix (not orthonormal with determinant +1).")
    q = rotmat_to_quat(R)
    x, y, z = (float(v) for v in M[:3, 3])
    qx, qy, qz, qw = (float(v) for v in q)
    return (x, y, z), (qx, qy, qz, qw)


def pose_stamped_fields(T: Any, stamp: Any = None, frame_id: str = WORLD_FRAME) -> dict[str, Any]:
    """The fields of a ``geometry_msgs/PoseStamped`` as nested plain dicts.

    ``{"header": {"stamp", "frame_id"}, "pose": {"position": {x, y, z}, "orientation": {x, y, z, w}}}``;
    ``stamp`` is passed through (e.g. the image message's ``header.stamp``).
    """
    (x, y, z), (qx, qy, qz, qw) = pose_to_position_quaternion(T)
    return {
        "header": {"stamp": stamp, "frame_id": frame_id},
        "pose": {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
    }
