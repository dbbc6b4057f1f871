"""SE(3) helpers, planar motion (dx, dz, yaw) <-> SE(3), trajectory integration.

Conventions (DESIGN.md section 2): camera x right, y down, z forward. A pose is the
4x4 camera-to-world transform T_i. The motion of frame i is the pose of camera i in
the frame of camera i-1, ``T_{i-1}^{-1} T_i``, reduced to the ground plane as
``(dx, dz, yaw)``: ``dx``/``dz`` are its translation along x/z of camera i-1 and
``yaw`` the rotation angle about camera y. With y pointing down, a positive yaw turns
the forward axis z towards +x, i.e. a **right** turn is positive.

Trajectory reconstruction (paper eq. 21-22) rebuilds the rotation by Rodrigues from
the rotation vector (0, yaw, 0) and composes ``T_i = T_{i-1} [R | t]``, i.e.
``R_pos[i] = R_pos[i-1] R`` and ``t_pos[i] = t_pos[i-1] + R_pos[i-1] t``. This is eq.
21-22 written for column vectors (the paper's ``t · R_pos`` is the row-vector form).
Motion arrays are frame-aligned: ``motions[i]`` moves frame i-1 to frame i, and
``motions[0]`` (no previous frame) is ignored.

**Attitude and the level frame** (a drone pitches and rolls; DESIGN.md section 8). An
autopilot reports the body's attitude as roll, pitch, yaw (radians, aerospace Z-Y-X order)
of the body FRD axes (x forward, y right, z down) in its local frame (x north/forward,
y east/right, z down). The camera is fixed to the body, looking forward along body x and
pitched down by ``camera_tilt`` (radians; 0: looking straight ahead). The **level frame** of
a camera has the camera's position and heading, camera-style axes (x right, y down, z
forward) and y along gravity; ``level_from_camera(attitudes, tilt)`` is the rotation from
the camera frame to it (the identity for a level camera, e.g. KITTI's). The paper's planar
motion (dx, dz, yaw) of a tilted camera is that of its level frames (``level_motions``);
the vertical step (positive down, as y) is returned beside it.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv


def se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Stack rotation(s) ``(...,3,3)`` and translation(s) ``(...,3)`` into ``(...,4,4)``."""
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    out = np.zeros(R.shape[:-2] + (4, 4))
    out[..., :3, :3] = R
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def inv_se3(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transform(s) ``(...,4,4)``."""
    T = np.asarray(T, float)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return se3(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def rodrigues(rotvec: np.ndarray) -> np.ndarray:
    """Rotation matrices from rotation vectors ``(...,3)`` (Rodrigues' formula,
    ``R = cos θ I + sin θ [k]x + (1 - cos θ) k k^T``, k the unit axis).

    Written out per entry: the stream calls it on one vector a few times a frame, where numpy's
    per-call cost, not the arithmetic, is the time (20 us a call against 30 for the matrix form). One
    vector (shape ``(3,)`` or ``(1, 3)``) takes the same operations on Python floats, in the same order and
    with numpy's own ``sqrt``, ``cos`` and ``sin``: the same bits, 5 against 39 us."""
    v = np.asarray(rotvec, float)
    if v.size == 3 and v.ndim <= 2:
        return _rodrigues_one(float(v.flat[0]), float(v.flat[1]), float(v.flat[2])).reshape(v.shape[:-1] + (3, 3))
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    theta = np.sqrt(x * x + y * y + z * z)
    small = theta < 1e-12
    inv = 1.0 / np.where(small, 1.0, theta)
    x, y, z = x * inv, y * inv, z * inv
    c, s = np.cos(theta), np.sin(theta)
    C = 1.0 - c
    xs, ys, zs = x * s, y * s, z * s
    xC, yC, zC = x * C, y * C, z * C
    xyC, yzC, zxC = x * yC, y * zC, z * xC
    R = np.stack([c + x * xC, xyC - zs, zxC + ys,
                  xyC + zs, c + y * yC, yzC - xs,
                  zxC - ys, yzC + xs, c + z * zC], axis=-1)
    return R.reshape(v.shape[:-1] + (3, 3))


def _rodrigues_one(x: float, y: float, z: float) -> np.ndarray:
    """``rodrigues`` of one vector, operation for operation (tests/test_geometry.py checks the bits)."""
    theta = float(np.sqrt(x * x + y * y + z * z))
    inv = 1.0 / (1.0 if theta < 1e-12 else theta)
    x, y, z = x * inv, y * inv, z * inv
    c, s = float(np.cos(theta)), float(np.sin(theta))
    C = 1.0 - c
    xs, ys, zs = x * s, y * s, z * s
    xC, yC, zC = x * C, y * C, z * C
    xyC, yzC, zxC = x * yC, y * zC, z * xC
    return np.array([[c + x * xC, xyC - zs, zxC + ys],
                     [xyC + zs, c + y * yC, yzC - xs],
                     [zxC - ys, yzC + xs, c + z * zC]])


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vectors of rotation matrices ``(...,3,3)`` (inverse of ``rodrigues``)."""
    R = np.asarray(R, float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    w = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    s = np.sin(theta)
    out = np.empty(R.shape[:-2] + (3,))
    regular = s > 1e-6
    out[regular] = (theta[regular] / (2 * s[regular]))[..., None] * w[regular]
    near0 = (~regular) & (cos > 0)
    out[near0] = 0.5 * w[near0]
    nearpi = (~regular) & (cos <= 0)
    if np.any(nearpi):
        Rp = R[nearpi]
        B = (Rp + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diagonal(B, axis1=-2, axis2=-1), 0, None))
        # fix signs from the off-diagonal terms relative to the largest component
        idx = np.argmax(axis, axis=-1)
        for n in range(len(Rp)):
            j = idx[n]
            a = B[n, j] / max(axis[n, j], 1e-12)
            axis[n] = a / np.linalg.norm(a)
        out[nearpi] = axis * theta[nearpi][..., None]
    return out


def rotation_angle(R: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotation matrix/matrices, robust near 0."""
    R = np.asarray(R, float)
    cos = np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    return np.arccos(cos)


def yaw_rotation(yaw: np.ndarray) -> np.ndarray:
    """Rotation(s) about camera y by ``yaw`` (rad): Rodrigues of (0, yaw, 0)."""
    yaw = np.asarray(yaw, float)
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.zeros(yaw.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 2] = s
    R[..., 1, 1] = 1.0
    R[..., 2, 0] = -s
    R[..., 2, 2] = c
    return R


def relative_poses(poses: np.ndarray) -> np.ndarray:
    """``T_{i-1}^{-1} T_i`` for i = 1..N-1: shape ``(N-1, 4, 4)``."""
    poses = np.asarray(poses, float)
    return inv_se3(poses[:-1]) @ poses[1:]


def planar_from_se3(T: np.ndarray) -> np.ndarray:
    """Reduce relative transform(s) ``(...,4,4)`` to ``(...,3)`` = (dx, dz, yaw).

    ``yaw = atan2(R[0,2], R[2,2])``: the heading of the new forward axis in the
    x-z plane of the old camera (exact for rotations about y).
    """
    T = np.asarray(T, float)
    dx = T[..., 0, 3]
    dz = T[..., 2, 3]
    yaw = np.arctan2(T[..., 0, 2], T[..., 2, 2])
    return np.stack([dx, dz, yaw], axis=-1)


def se3_from_planar(motion: np.ndarray) -> np.ndarray:
    """``(...,3)`` (dx, dz, yaw) -> ``(...,4,4)`` with R = Rodrigues(0, yaw, 0), t = (dx, 0, dz)."""
    m = np.asarray(motion, float)
    t = np.stack([m[..., 0], np.zeros_like(m[..., 0]), m[..., 1]], axis=-1)
    return se3(yaw_rotation(m[..., 2]), t)


def motions_from_poses(poses: np.ndarray) -> np.ndarray:
    """Frame-aligned planar motions ``(N,3)`` from poses ``(N,4,4)``; row 0 is NaN."""
    poses = np.asarray(poses, float)
    out = np.full((len(poses), 3), np.nan)
    if len(poses) > 1:
        out[1:] = planar_from_se3(relative_poses(poses))
    return out


def integrate_motions(motions: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Poses ``(N,4,4)`` from frame-aligned planar motions ``(N,3)`` by eq. 21-22.

    ``poses[0] = start`` (identity by default); ``motions[0]`` is ignored.
    """
    m = np.asarray(motions, float)
    n = len(m)
    poses = np.empty((n, 4, 4))
    poses[0] = np.eye(4) if start is None else np.asarray(start, float)
    if n > 1:
        steps = se3_from_planar(np.nan_to_num(m[1:]))
        for i in range(1, n):  # sequential by nature: N matrix products of 4x4
            poses[i] = poses[i - 1] @ steps[i - 1]
    return poses


def integrate_relative(rel: np.ndarray, start: np.ndarray | None = None) -> np.ndarray:
    """Poses ``(N+1,4,4)`` from full relative transforms ``(N,4,4)``."""
    rel = np.asarray(rel, float)
    poses = np.empty((len(rel) + 1, 4, 4))
    poses[0] = np.eye(4) if start is None else np.asarray(start, float)
    for i, T in enumerate(rel):
        poses[i + 1] = poses[i] @ T
    return poses


def step_lengths(poses: np.ndarray) -> np.ndarray:
    """Frame-aligned translation norm between consecutive poses (row 0 is 0)."""
    poses = np.asarray(poses, float)
    out = np.zeros(len(poses))
    if len(poses) > 1:
        out[1:] = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    return out


def path_length(poses: np.ndarray) -> float:
    return float(step_lengths(poses).sum())


MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0])


def mirror_poses(poses: np.ndarray) -> np.ndarray:
    """Poses of the horizontally mirrored camera: ``S T S`` with S = diag(-1,1,1,1).

    Mirroring the image flips x, so dx and yaw change sign and dz is kept.
    """
    return MIRROR @ np.asarray(poses, float) @ MIRROR


#: camera axes (x right, y down, z forward) from body FRD axes (x forward, y right, z down):
#: ``p_camera = CAMERA_FROM_FRD @ p_body`` for a camera looking along body x
CAMERA_FROM_FRD = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 0, 0] = 1.0
    R[..., 1, 1], R[..., 1, 2], R[..., 2, 1], R[..., 2, 2] = c, -s, s, c
    return R


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 1, 1] = 1.0
    R[..., 0, 0], R[..., 0, 2], R[..., 2, 0], R[..., 2, 2] = c, s, -s, c
    return R


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(np.shape(a) + (3, 3))
    R[..., 2, 2] = 1.0
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1] = c, -s, s, c
    return R


def euler_zyx(attitudes: np.ndarray) -> np.ndarray:
    """Body-to-local rotations ``(...,3,3)`` of attitudes ``(...,3)`` = (roll, pitch, yaw) in radians:
    ``Rz(yaw) Ry(pitch) Rx(roll)``, the aerospace convention of MAVLink's ATTITUDE message."""
    a = np.asarray(attitudes, float)
    return _rot_z(a[..., 2]) @ _rot_y(a[..., 1]) @ _rot_x(a[..., 0])


def euler_from_matrix(R: np.ndarray) -> np.ndarray:
    """(roll, pitch, yaw) ``(...,3)`` of body-to-local rotations ``(...,3,3)`` (inverse of ``euler_zyx``
    for pitch within +-90 degrees)."""
    R = np.asarray(R, float)
    roll = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    pitch = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([roll, pitch, yaw], axis=-1)


def camera_from_body(camera_tilt: float = 0.0) -> np.ndarray:
    """Rotation ``(3,3)`` taking body FRD vectors to camera-axis vectors for a camera looking along
    body x, pitched down by ``camera_tilt`` radians."""
    return CAMERA_FROM_FRD @ _rot_y(-float(camera_tilt)).T


def level_from_camera(attitudes: np.ndarray, camera_tilt: float = 0.0) -> np.ndarray:
    """Rotations ``(...,3,3)`` from each camera frame to its level frame (module docstring).

    Only roll and pitch matter (the level frame keeps the camera's heading); the yaw of
    ``attitudes`` is ignored. A level body with an untilted camera gives the identity.
    """
    a = np.asarray(attitudes, float)
    level_body = _rot_y(a[..., 1]) @ _rot_x(a[..., 0])  # body -> level FRD
    return CAMERA_FROM_FRD @ level_body @ camera_from_body(camera_tilt).T


def relative_camera_rotations(attitudes: np.ndarray, camera_tilt: float = 0.0, prev: np.ndarray | None = None
                              ) -> np.ndarray:
    """The camera's rotation into each frame from the autopilot's attitudes ``(N,3)`` (roll, pitch, yaw), as the
    motion's ``R`` of ``X_{i-1} = R X_i + t`` in camera axes ``(N,3,3)``: ``C R_b(i-1)^T R_b(i) C^T`` with ``R_b``
    the body-to-local rotations (``euler_zyx``) and ``C = camera_from_body(camera_tilt)``. Row 0 is the rotation
    from ``prev`` (the attitude of the frame before) or NaN. A non-finite attitude gives NaN rows."""
    a = np.asarray(attitudes, float).reshape(-1, 3)
    C = camera_from_body(camera_tilt)
    Rb = euler_zyx(a)
    Rp = np.empty_like(Rb)
    Rp[1:] = Rb[:-1]
    Rp[0] = np.nan if prev is None else euler_zyx(np.asarray(prev, float).reshape(3))
    return C @ np.swapaxes(Rp, -1, -2) @ Rb @ C.T


def gravity_in_camera(level: np.ndarray) -> np.ndarray:
    """The unit gravity direction (down) in camera axes ``(...,3)`` for level rotations ``(...,3,3)``
    (``level_from_camera``): the normal of flat ground, pointing from the camera to the ground."""
    L = np.asarray(level, float)
    return np.swapaxes(L, -1, -2)[..., :, 1]


def level_motions(poses: np.ndarray, level: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Frame-aligned planar motions ``(N,3)`` of the level frames and their vertical steps ``(N,)``
    (metres along gravity, positive down); row 0 NaN.

    ``level``: ``(N,3,3)`` rotations from each camera frame to its level frame
    (``level_from_camera``), or None for level cameras, where this is ``motions_from_poses``
    and the y translation of each step.
    """
    P = np.asarray(poses, float)
    if level is not None:
        L = np.asarray(level, float)
        if L.shape != (len(P), 3, 3):
            raise ValueError(f"level rotations of shape {L.shape} for {len(P)} poses")
        P = P.copy()
        P[:, :3, :3] = P[:, :3, :3] @ np.swapaxes(L, -1, -2)
    out = np.full((len(P), 3), np.nan)
    dy = np.full(len(P), np.nan)
    if len(P) > 1:
        rel = relative_poses(P)
        out[1:] = planar_from_se3(rel)
        dy[1:] = rel[:, 1, 3]
    return out, dy


def planar_ground_truth(poses: np.ndarray | None, attitudes: np.ndarray | None = None,
                        camera_tilt: float = 0.0) -> np.ndarray | None:
    """The ground truth an estimate of the planar trajectory is judged against ``(N,4,4)``: for a source with
    the body's attitude (a drone: it pitches, rolls and climbs) the planar motion of the level frames
    (``level_motions``) integrated by eq. 21-22, as the navigator outputs it (its vertical motion is the
    per-frame ``vz``, not in the trajectory); else, or where a pose is missing, the poses themselves."""
    if poses is None:
        return None
    P = np.asarray(poses, float)
    if attitudes is None or len(P) < 2 or not np.all(np.isfinite(P)):
        return P
    m, _ = level_motions(P, level_from_camera(np.asarray(attitudes, float), float(camera_tilt)))
    m[0] = 0.0
    return integrate_motions(m)


def planar_projection(poses: np.ndarray) -> np.ndarray:
    """The poses ``(N,4,4)`` reduced to the planar trajectory: each step's (dx, dz, yaw) in the previous
    camera's axes (``motions_from_poses``) integrated by eq. 21-22 from the first pose, its pitch, roll and
    vertical steps dropped. It is what a planar odometry outputs when every step is exact, so the KITTI
    errors of this trajectory against the poses are the lowest any planar estimate can score (the road's
    slope, the car's pitching and rolling), and the errors of an estimate against it measure only what a
    planar trajectory can represent (``experiments.protocols``: the ``planar_truth`` row and the planar
    metric). A missing (NaN) pose leaves the poses as they are."""
    P = np.asarray(poses, float)
    if len(P) < 2 or not np.all(np.isfinite(P)):
        return P.copy()
    m = motions_from_poses(P)
    m[0] = 0.0
    return integrate_motions(m, start=P[0])


def level_from_normal(normal: np.ndarray) -> np.ndarray:
    """Rotations ``(...,3,3)`` that take measured ground normals ``(...,3)`` (camera axes, towards the ground)
    onto the level frame's down axis (0, 1, 0) by the smallest rotation (about ``n x (0,1,0)``): the level
    frame of a camera whose attitude is not given, from the ground it sees (it keeps the heading). One normal
    (shape ``(3,)`` or ``(1, 3)``: the stream's, twice a frame) takes the same operations on Python floats, in
    the same order: the same bits, 8 against 69 us."""
    n = np.asarray(normal, float)
    if n.size == 3 and n.ndim <= 2:
        one = _level_from_normal_one(float(n.flat[0]), float(n.flat[1]), float(n.flat[2]))
        if one is not None:
            return one.reshape(n.shape[:-1] + (3, 3))
    n = n / np.sqrt(np.sum(n * n, axis=-1, keepdims=True))
    # n x (0, 1, 0) = (-n_z, 0, n_x), written out (np.cross's axis handling costs more than the product)
    axis = np.stack([-n[..., 2], np.zeros(n.shape[:-1]), n[..., 0]], axis=-1)
    s = np.hypot(n[..., 0], n[..., 2])[..., None]
    angle = np.arctan2(s[..., 0], n[..., 1])
    k = np.where(s > 1e-12, axis / np.where(s > 1e-12, s, 1.0), 0.0)
    return rodrigues(k * angle[..., None])


def _level_from_normal_one(a: float, b: float, c: float) -> np.ndarray | None:
    """``level_from_normal`` of one normal, operation for operation (tests/test_geometry.py checks the bits); None
    for a zero normal (numpy's division gives NaN where Python's raises)."""
    r = float(np.sqrt(a * a + b * b + c * c))
    if r == 0.0:
        return None
    a, b, c = a / r, b / r, c / r
    s = float(np.hypot(a, c))
    angle = float(np.arctan2(s, b))
    if s > 1e-12:
        k0, k2 = -c / s, a / s
    else:
        k0 = k2 = 0.0
    return _rodrigues_one(k0 * angle, 0.0 * angle, k2 * angle)


def cross_columns(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross products along the first axis: of two 3-vectors, of (3, m) arrays column by column, or of a
    3-vector against each column of a (3, m) array; ``np.cross`` without its axis handling (several times
    faster on short arrays, where the stream calls it)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def solve_small(A: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """``np.linalg.solve(A, b)`` for one small square system, or None where ``A`` is singular.

    LAPACK's ``dgesv`` (partial-pivoting LU, the routine ``np.linalg.solve`` calls) through scipy, without numpy's
    per-call wrapper: 2.7 against 8.7 us for an 8 x 8 system on the development VM, and the stream solves about
    fifteen such systems a frame (the ground fit, the flow features' IRLS, the depth carrier). The LU is scipy's
    LAPACK build, not numpy's, so a result can differ from ``np.linalg.solve``'s in the last bits."""
    _, _, x, info = _dgesv(A, b)
    return x if info == 0 else None
