"""How biased the ground-plane motion estimate is (``sparsenav.motion.ground``) on sequences with
ground truth.

The truth of frame i is ``|t_i| / h_{i-1}``: the length of the ground-truth relative translation
(``geometry.relative_poses``) over the height of the previous camera (KITTI: 1.65 m for every frame,
``sequence.heights``). ``ground_bias(estimates, truth)`` compares per-frame estimates of it:

- ``median_ratio``: the median of estimate / truth over the frames that were measured;
- ``within``: the share of frames whose ratio lies within ``1 +- tolerance`` (a frame that was not
  measured counts as outside);
- ``measured``: the share of frames with an estimate.

Only frames that move (truth at least ``min_truth``, 0.02 by default: 3 cm a frame at KITTI's height)
count; the ratio of a frame that stands still is not defined (standstill is tested on its own).

``ground_bias_run(images, K, truth, cfg)`` runs the motion front-end over frames and returns the
statistics, the milliseconds of the ground estimate per frame, and the same statistics of the old flow
features ``ground_tz_h`` and ``band1_tz_h_vertical`` (read as |T|/h) when the geometric group is on.
``attitude_flight(flight, ...)`` renders a synthetic flight with a pitching and rolling camera (exact
ground truth, and the attitude an autopilot would report).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsenav.config.motion import MotionConfig
from sparsenav.errors import DataError
from sparsenav.geometry import gravity_in_camera, level_from_camera, relative_poses

__all__ = ["truth_t_over_h", "ground_bias", "ground_bias_run", "attitude_flight", "AttitudeFlight"]


def truth_t_over_h(poses: np.ndarray, heights: float | np.ndarray) -> np.ndarray:
    """Frame-aligned ``|t_i| / h_{i-1}`` ``(N,)`` from camera-to-world poses ``(N, 4, 4)`` and the camera's
    height(s) (a number or ``(N,)``); row 0 NaN."""
    P = np.asarray(poses, float)
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise DataError(f"Ground truth needs camera-to-world poses of shape (N, 4, 4), got {P.shape}.")
    h = np.broadcast_to(np.asarray(heights, float), (len(P),))
    if not np.all(np.isfinite(h) & (h > 0)):
        raise DataError("Camera heights must be positive and finite to scale the ground truth.")
    out = np.full(len(P), np.nan)
    if len(P) > 1:
        out[1:] = np.linalg.norm(relative_poses(P)[:, :3, 3], axis=1) / h[:-1]
    return out


def ground_bias(estimates: np.ndarray, truth: np.ndarray, *, tolerance: float = 0.15, min_truth: float = 0.02) -> dict:
    """Median ratio, share within ``1 +- tolerance`` and share measured (module docstring).

    Parameters
    ----------
    estimates : ndarray, shape (N,) or (N, 3)
        Estimated |t|/h, or translations over height (their length is taken); NaN where not measured.
    truth : ndarray, shape (N,)
        Frame-aligned truth (``truth_t_over_h``).
    tolerance : float
        Half-width of the band around a ratio of 1 that counts as within.
    min_truth : float
        Frames that move less than this (in camera heights) do not count.

    Returns
    -------
    dict
        ``median_ratio``, ``within``, ``measured`` (shares of the moving frames), ``frames`` (how many
        moved), ``tolerance``.
    """
    e = np.asarray(estimates, float)
    if e.ndim == 2:
        if e.shape[1] != 3:
            raise DataError(f"Ground estimates must be (N,) lengths or (N, 3) translations, got shape {e.shape}.")
        e = np.linalg.norm(e, axis=1)
    t = np.asarray(truth, float)
    if e.shape != t.shape:
        raise DataError(f"{len(e)} ground estimates for {len(t)} ground-truth frames.")
    moving = np.isfinite(t) & (t >= min_truth)
    n = int(moving.sum())
    if n == 0:
        raise DataError(f"No frame moves by at least {min_truth:g} camera heights: the ground bias is not defined.")
    meas = moving & np.isfinite(e)
    ratio = e[meas] / t[meas]
    return {
        "median_ratio": float(np.median(ratio)) if len(ratio) else float("nan"),
        "within": float(np.count_nonzero(np.abs(ratio - 1.0) <= tolerance) / n),
        "measured": float(meas.sum() / n),
        "frames": n,
        "tolerance": float(tolerance),
    }


def ground_bias_run(images: np.ndarray, K: np.ndarray, truth: np.ndarray, cfg: MotionConfig | None = None, *,
                    prior_normals: np.ndarray | None = None, tolerance: float = 0.15) -> dict:
    """The motion front-end over frames ``(N, h, w)`` at the working size (intrinsics ``K``) against the truth
    ``(N,)``: ``ground_bias`` of the ground estimate, its mean milliseconds per frame (``ms``), and
    ``old_ground_tz_h`` / ``old_band1_tz_h_vertical``: ``ground_bias`` of those two flow features.
    ``track``: the :class:`~sparsenav.motion.ground.GroundTrack` itself."""
    from sparsenav.motion.frontend import track_sequence
    from sparsenav.motion.ground import GroundRecorder

    cfg = cfg or MotionConfig()
    imgs = np.asarray(images)
    rec = GroundRecorder(len(imgs))
    F, _ = track_sequence(imgs, K, cfg, consumers=(rec,), prior_normals=prior_normals)
    tr = rec.result()
    out = ground_bias(tr.t_over_h, truth, tolerance=tolerance)
    out["ms"] = float(np.mean(tr.ms[1:])) if len(tr) > 1 else float("nan")
    out["standstill_frames"] = int(tr.standstill.sum())
    out["track"] = tr
    from sparsenav.motion.features import feature_names

    names = feature_names(cfg)
    for name in ("ground_tz_h", "band1_tz_h_vertical"):
        if name in names:
            out[f"old_{name}"] = ground_bias(F[:, names.index(name)], truth, tolerance=tolerance)
    return out


@dataclass
class AttitudeFlight:
    """A synthetic flight rendered with a pitching and rolling camera (``attitude_flight``)."""

    images: np.ndarray  #: (N, h, w) uint8
    K: np.ndarray  #: intrinsics of the images
    poses: np.ndarray  #: (N, 4, 4) camera-to-world of the tilted camera
    heights: np.ndarray  #: (N,) camera height above the ground, metres
    attitudes: np.ndarray  #: (N, 3) body (roll, pitch, yaw) in radians, as an autopilot reports them (yaw 0)
    gravity: np.ndarray  #: (N, 3) the ground normal in camera axes from the attitude (``geometry.gravity_in_camera``)


def attitude_flight(flight, pitch_deg: tuple[float, float, float] = (-6.0, 2.0, 37.0),
                    roll_deg: tuple[float, float, float] = (0.0, 3.0, 23.0), camera_tilt_deg: float = 0.0) -> AttitudeFlight:
    """Render ``flight`` (a ``sparsenav.data.synthetic.SyntheticFlight``) with the body pitching and rolling.

    ``pitch_deg`` / ``roll_deg``: (mean, amplitude, period in frames) of a sinusoid, degrees (aerospace
    convention: a negative pitch is nose down, the camera looking down as a multirotor's does when it
    flies forwards). The body keeps the flight's heading and position, so the camera's height is the
    flight's ``camera_height`` and the ground normal in camera axes is the gravity direction of the
    attitude. Each frame carries the flight's sensor noise (seeded by its index)."""
    n = len(flight)
    k = np.arange(n, dtype=float)
    sin = lambda p: p[0] + p[1] * np.sin(2.0 * np.pi * k / p[2])  # noqa: E731
    att = np.stack([np.deg2rad(sin(roll_deg)), np.deg2rad(sin(pitch_deg)), np.zeros(n)], axis=1)
    L = level_from_camera(att, np.deg2rad(camera_tilt_deg))
    poses = np.array(flight.poses, float)
    poses[:, :3, :3] = poses[:, :3, :3] @ L  # camera -> level -> world
    images = np.stack([flight.render(poses[i], noise_seed=i)[0] for i in range(n)])
    h = float(flight.params["camera_height"])
    return AttitudeFlight(images=images, K=np.asarray(flight.camera.K, float), poses=poses, heights=np.full(n, h),
                          attitudes=att, gravity=gravity_in_camera(L))
