"""Flight plans of the synthetic flights: the street flight and a multirotor's (drone) flight.

Both planners work in the **level frames** of the camera (``sparsenav.geometry``, "Attitude and
the level frame"): camera-style axes (x right, y down, z forward) with y along gravity and the
camera's heading. They return the frame-aligned planar motions ``(dx, dz, yaw)`` of the level
frames (row 0 NaN; positive yaw = right turn), from which ``geometry.integrate_motions`` gives
the level poses exactly, and, for the drone, the vertical steps, the heights and the body
attitude. ``SyntheticFlight`` turns them into camera poses.

**Street flight** (``plan_street``; version 1, unchanged): constant height, straight runs of
``straight_frames`` frames alternating with turns; every block of four turns holds each of
left/right 45 and 90 degrees once (net heading 0), with a raised-cosine yaw rate over
``turn45_frames`` / ``turn90_frames`` frames, so that all five turn classes of
``sparsenav.models.labels`` appear. The forward step varies smoothly (``speed_variation``, two
sines of random periods), slows down in turns (``turn_slowdown``), and a small smooth lateral
drift (``drift``) is added. The body is level: attitudes are zero.

**Drone flight** (``plan_drone``). A multirotor flown like a survey or inspection pilot flies
(``SyntheticFlight``'s defaults in brackets):

- *Segments.* The flight starts with a hover of ``hover_frames`` frames (12-30), then
  alternates straight cruise legs of ``straight_frames`` frames (25-50) with turns as the street
  flight's (same blocks of four turn kinds, same raised-cosine yaw rate over ``turn45_frames`` /
  ``turn90_frames``; ``TurnSpec`` records them). In every block of four turns one turn, drawn,
  is preceded by a hover: forward speed, drift and yaw rate exactly 0 for ``hover_frames``
  frames (the frames still render, with sensor noise; the height may change meanwhile). The
  yaw rate is 0 outside turns.
- *Forward speed* (metres per frame). Each cruise leg has its own target, ``speed * U(0.6,
  1.3)`` (``speed`` 0.5), modulated by ``speed_variation`` (the street flight's two sines). In a
  turn the target is the speed whose centripetal acceleration at the turn's peak yaw rate is
  ``lateral_accel`` (3 m/s^2): a multirotor slows down to turn sharply, and its bank stays
  moderate. Near the ground the pilot flies slower: the target is at most ``SPEED_PER_HEIGHT``
  (0.15) heights per frame, which bounds the image motion of the ground. The targets become an
  acceleration-limited profile: low targets are widened by half the smoothing window, a
  forward/backward pass limits the change to ``max_accel`` (3 m/s^2, converted with
  ``rate_hz``), and a Hann window of ``SMOOTH_S`` (1 s) rounds the corners. The window is
  compact, so a hover's speed is exactly 0 and a turn keeps its speed.
- *Lateral drift* as the street flight's (``drift``), proportional to the forward speed.
- *Height profile* (metres of the camera above the ground). Holds of ``HOLD_FRAMES`` (15-50)
  frames alternate with climbs and descents between levels in ``altitude_range`` (2-15 m). The
  start is ``altitude`` (None: drawn in the range); the first transition climbs when the start
  is in the lower half of the range, then climbs and descents alternate, each of at least a
  quarter of the range (or to its end). A transition is a raised cosine whose peak vertical
  speed is ``max_climb_rate`` (2 m/s). The height profile is independent of the forward one:
  a climb may happen in a hover (straight up) or in cruise.
- *Attitude follows the acceleration.* A multirotor's thrust is along body -z (up); to follow
  the planned acceleration ``a`` against gravity ``g`` and a linear air drag ``DRAG * v`` (0.2/s,
  horizontal velocity) the body's down axis points along ``g - (a + DRAG v)``. In the heading
  frame (forward f, right r, down d): ``pitch = atan2(-A_f, g - A_d)`` (nose down to accelerate
  forward, and a few degrees nose down in steady cruise against the drag, nose up to brake),
  ``roll = atan2(A_r, hypot(A_f, g - A_d))`` (right wing down into a right turn, whose
  centripetal acceleration points right). ``a`` and ``v`` are central differences of the
  planned positions (m/s^2 and m/s with ``rate_hz``). The attitude lags the acceleration by a
  Hann window of ``ATTITUDE_LAG_S`` (0.4 s), and roll and pitch are each soft-limited to
  ``max_tilt_deg`` (20 degrees): unchanged up to three quarters of the limit, then a tanh knee
  (continuous slope) that never reaches it. Yaw is the heading, relative to the start. The plan
  is kinematic: the attitude is what the planned acceleration implies, not a simulated
  controller; the poses are built from it, so they are exact whatever it is.
- *Camera.* At the body's centre (no lever arm), looking along body x, tilted down by the
  flight's ``camera_tilt``.
- *Frame rate.* Segments, speeds and turns are in frames (the turn classes look 10 frames
  ahead), the limits and the smoothing in seconds: the defaults are tuned for 10 frames/s. At
  30 frames/s a cruise leg of 25-50 frames is too short to get going (the drone stays nearly
  still); scale ``speed`` and the frame counts with the rate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sparsenav.geometry import integrate_motions, yaw_rotation

__all__ = ["TurnSpec", "DronePlan", "plan_street", "plan_drone", "soft_limit", "GRAVITY", "DRAG",
           "SPEED_PER_HEIGHT", "SMOOTH_S", "ATTITUDE_LAG_S", "HOLD_FRAMES"]

#: m/s^2
GRAVITY = 9.81
#: linear drag of the horizontal velocity, 1/s: about 8 degrees of pitch at 7 m/s
DRAG = 0.2
#: most forward metres per frame per metre of height (a pilot flies slower near the ground)
SPEED_PER_HEIGHT = 0.15
#: full width (seconds) of the Hann window smoothing the forward-speed profile
SMOOTH_S = 1.0
#: full width (seconds) of the Hann window of the attitude's lag behind the acceleration
ATTITUDE_LAG_S = 0.4
#: frames of a height hold between climbs and descents
HOLD_FRAMES = (15, 50)


@dataclass(frozen=True)
class TurnSpec:
    """A planned turn: frames ``start..stop-1`` carry ``angle_deg`` (positive = right)."""

    start: int
    stop: int
    angle_deg: float


@dataclass
class DronePlan:
    """The planned drone flight (module docstring); every array is per frame, length N.

    ``motions``: planar motions (dx, dz, yaw) of the level frames, row 0 NaN. ``vertical_steps``:
    metres along gravity (positive down) of each step, row 0 NaN. ``level_poses``: level frames
    in the world (gravity-aligned, origin at the first camera, x right / y down / z forward of
    the start heading); ``heights``: camera above the ground (m), the ground is the plane
    ``y = heights[0]``; ``attitudes``: body (roll, pitch, yaw) rad, yaw relative to the start
    heading. ``hovers``: ``(start, stop)`` motion rows with forward speed 0 (a hover).
    """

    motions: np.ndarray
    vertical_steps: np.ndarray
    level_poses: np.ndarray
    heights: np.ndarray
    attitudes: np.ndarray
    turns: list[TurnSpec]
    hovers: list[tuple[int, int]] = field(default_factory=list)


def _raised_cosine(T: int) -> np.ndarray:
    """Yaw-rate weights of a turn over ``T`` frames (sum 1)."""
    w = 1.0 - np.cos(2.0 * np.pi * (np.arange(T) + 0.5) / T)
    return w / w.sum()


def _smooth_pair(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The street flight's two smooth signals in [-1, 1] (speed variation, drift)."""
    k = np.arange(n, dtype=float)
    ph = rng.uniform(0.0, 2.0 * np.pi, 4)
    per = rng.uniform([40.0, 17.0, 35.0, 13.0], [70.0, 29.0, 60.0, 23.0])
    smooth = lambda a, b: 0.65 * np.sin(2 * np.pi * k / per[a] + ph[a]) + 0.35 * np.sin(2 * np.pi * k / per[b] + ph[b])  # noqa: E731
    return smooth(0, 1), smooth(2, 3)


def plan_street(rng: np.random.Generator, n: int, p: dict) -> tuple[np.ndarray, list[TurnSpec]]:
    """Planar motions ``(n, 3)`` (row 0 NaN) and turns of the street flight (module docstring).

    ``p`` holds ``speed``, ``drift``, ``speed_variation``, ``turn_slowdown``, ``straight_frames``,
    ``turn45_frames``, ``turn90_frames``. The draws from ``rng`` are those of version 1.
    """
    yaw = np.zeros(n)
    turns: list[TurnSpec] = []
    order: list[float] = []
    i = 1
    while i < n:
        i += int(rng.integers(p["straight_frames"][0], p["straight_frames"][1] + 1))
        if i >= n:
            break
        if not order:  # each block of 4 turns holds every turn kind once: net heading 0
            order = list(rng.permutation([-45.0, -90.0, 45.0, 90.0]))
        angle = order.pop(0)
        lo, hi = p["turn45_frames"] if abs(angle) < 60 else p["turn90_frames"]
        T = int(rng.integers(lo, hi + 1))
        stop = min(i + T, n)
        yaw[i:stop] = np.deg2rad(angle) * _raised_cosine(T)[: stop - i]
        turns.append(TurnSpec(i, stop, float(np.rad2deg(yaw[i:stop].sum()))))
        i = stop
    s_speed, s_drift = _smooth_pair(rng, n)
    max_rate = max(np.abs(yaw).max(), 1e-9)
    dz = p["speed"] * (1.0 + p["speed_variation"] * s_speed) * (1.0 - p["turn_slowdown"] * np.abs(yaw) / max_rate)
    dx = p["drift"] * s_drift
    motions = np.stack([dx, dz, yaw], axis=1)
    motions[0] = np.nan
    return motions, turns


def soft_limit(x: np.ndarray, limit: float) -> np.ndarray:
    """``x`` unchanged up to ``0.75 limit`` in magnitude, then a tanh knee towards ``limit`` (C1)."""
    x = np.asarray(x, float)
    k = 0.75 * limit
    a = np.abs(x)
    over = k + (limit - k) * np.tanh((a - k) / (limit - k))
    return np.sign(x) * np.where(a <= k, a, over)


def _height_profile(rng: np.random.Generator, n: int, start: float, lo: float, hi: float,
                    climb_per_frame: float) -> np.ndarray:
    """Heights ``(n,)``: holds and raised-cosine climbs/descents (module docstring)."""
    h = np.full(n, float(start))
    if hi - lo < 0.5:
        return h
    mid, step = 0.5 * (lo + hi), 0.25 * (hi - lo)
    up = start < mid
    f, cur = 0, float(start)
    while f < n:
        f += int(rng.integers(HOLD_FRAMES[0], HOLD_FRAMES[1] + 1))
        if f >= n:
            break
        target = float(rng.uniform(min(cur + step, hi), hi)) if up else float(rng.uniform(lo, max(cur - step, lo)))
        T = max(10, int(np.ceil(0.5 * np.pi * abs(target - cur) / climb_per_frame)))
        s = (np.arange(1, T + 1)) / T
        seg = cur + (target - cur) * 0.5 * (1.0 - np.cos(np.pi * s))
        stop = min(f + T, n)
        h[f:stop] = seg[: stop - f]
        h[stop:] = target
        cur, up, f = target, not up, stop
    return h


def _odd_frames(seconds: float, rate: float) -> int:
    """An odd window length of about ``seconds`` at ``rate`` frames per second (at least 3)."""
    return max(3, 2 * int(round(0.5 * seconds * rate)) + 1)


def _hann_smooth(x: np.ndarray, width: int) -> np.ndarray:
    """``x`` (along axis 0) smoothed by a normalised Hann window of ``width`` (odd) frames, edges held."""
    half = width // 2
    w = np.hanning(width + 2)[1:-1]
    w /= w.sum()
    x = np.asarray(x, float)
    if x.ndim > 1:
        return np.stack([_hann_smooth(x[:, j], width) for j in range(x.shape[1])], axis=1)
    xp = np.pad(x, half, mode="edge")
    return np.convolve(xp, w, mode="valid")


def _accel_limited(target: np.ndarray, a: float, start: float) -> np.ndarray:
    """Largest profile below ``target`` changing by at most ``a`` per step (forward/backward)."""
    v = np.array(target, float)
    v[0] = min(v[0], start)
    for k in range(1, len(v)):
        v[k] = min(v[k], v[k - 1] + a)
    for k in range(len(v) - 2, -1, -1):
        v[k] = min(v[k], v[k + 1] + a)
    return v


def plan_drone(rng: np.random.Generator, n: int, p: dict) -> DronePlan:
    """The drone flight of ``n`` frames (module docstring).

    ``p`` holds ``speed``, ``rate_hz``, ``drift``, ``speed_variation``, ``straight_frames``,
    ``turn45_frames``, ``turn90_frames``, ``hover_frames``, ``altitude`` (None: drawn),
    ``altitude_range``, ``max_accel``, ``max_climb_rate``, ``lateral_accel``, ``max_tilt_deg``.
    """
    rate = p["rate_hz"]
    lo, hi = p["altitude_range"]
    start = p["altitude"] if p["altitude"] is not None else float(rng.uniform(lo, hi))
    heights = _height_profile(rng, n, start, lo, hi, p["max_climb_rate"] / rate)

    # -- segments: hover at the start, then cruise / (hover) / turn ...
    yaw = np.zeros(n)
    target = np.zeros(n)  # forward metres per frame of each motion row (row 0 unused)
    turns: list[TurnSpec] = []
    hovers: list[tuple[int, int]] = []
    order: list[float] = []
    hover_slot = 0
    i = 1 + int(rng.integers(p["hover_frames"][0], p["hover_frames"][1] + 1))
    hovers.append((1, min(i, n)))
    cruise = p["speed"]
    while i < n:
        if not order:
            order = list(rng.permutation([-45.0, -90.0, 45.0, 90.0]))
            hover_slot = int(rng.integers(4))
        cruise = p["speed"] * float(rng.uniform(0.6, 1.3))
        S = int(rng.integers(p["straight_frames"][0], p["straight_frames"][1] + 1))
        target[i : i + S] = cruise
        i += S
        if i >= n:
            break
        if 4 - len(order) == hover_slot:
            H = int(rng.integers(p["hover_frames"][0], p["hover_frames"][1] + 1))
            hovers.append((i, min(i + H, n)))
            i += H
            if i >= n:
                break
        angle = order.pop(0)
        tlo, thi = p["turn45_frames"] if abs(angle) < 60 else p["turn90_frames"]
        T = int(rng.integers(tlo, thi + 1))
        stop = min(i + T, n)
        w = _raised_cosine(T)
        yaw[i:stop] = np.deg2rad(angle) * w[: stop - i]
        peak_rate = np.deg2rad(abs(angle)) * w.max() * rate  # rad/s
        target[i:stop] = min(cruise, p["lateral_accel"] / peak_rate / rate)
        turns.append(TurnSpec(i, stop, float(np.rad2deg(yaw[i:stop].sum()))))
        i = stop
    s_speed, s_drift = _smooth_pair(rng, n)
    moving = target > 0
    target = np.where(moving, target * (1.0 + p["speed_variation"] * s_speed), 0.0)
    h_min = np.minimum(heights, np.roll(heights, 1))
    target = np.minimum(target, SPEED_PER_HEIGHT * h_min)
    # acceleration-limited, smoothed profile that keeps low targets (hovers, turns) where planned
    width = _odd_frames(SMOOTH_S, rate)
    half = width // 2
    widened = np.array([target[max(k - half, 0) : k + half + 1].min() for k in range(n)])
    v = _accel_limited(widened, p["max_accel"] / rate**2, 0.0)
    v = _hann_smooth(v, width)
    for a, b in hovers:  # exactly still (the window is compact: this only removes rounding)
        v[a:b] = 0.0
    dx = p["drift"] * s_drift * np.minimum(v / max(p["speed"], 1e-9), 1.5)
    motions = np.stack([dx, v, yaw], axis=1)
    motions[0] = np.nan
    dy = np.full(n, np.nan)
    dy[1:] = -(heights[1:] - heights[:-1])  # positive down

    level = integrate_motions(motions)
    level[:, 1, 3] = heights[0] - heights
    attitudes = _attitudes(level, np.cumsum(np.nan_to_num(yaw)), rate, p["max_tilt_deg"])
    return DronePlan(motions=motions, vertical_steps=dy, level_poses=level, heights=heights,
                     attitudes=attitudes, turns=turns, hovers=hovers)


def _attitudes(level: np.ndarray, heading: np.ndarray, rate: float, max_tilt_deg: float) -> np.ndarray:
    """(roll, pitch, yaw) ``(N,3)`` from the planned level poses (module docstring)."""
    pos = level[:, :3, 3]
    if len(pos) > 2:
        vel = np.gradient(pos, axis=0) * rate
        acc = np.gradient(vel, axis=0) * rate
    else:
        vel = np.zeros_like(pos)
        acc = np.zeros_like(pos)
    Rt = np.swapaxes(yaw_rotation(heading), -1, -2)  # world -> heading frame (x right, y down, z fwd)
    a_h = np.einsum("nij,nj->ni", Rt, acc)
    v_h = np.einsum("nij,nj->ni", Rt, vel)
    A_r = a_h[:, 0] + DRAG * v_h[:, 0]
    A_d = a_h[:, 1]
    A_f = a_h[:, 2] + DRAG * v_h[:, 2]
    pitch = np.arctan2(-A_f, GRAVITY - A_d)
    roll = np.arctan2(A_r, np.hypot(A_f, GRAVITY - A_d))
    if len(pos) > 2:
        roll, pitch = _hann_smooth(np.stack([roll, pitch], axis=1), _odd_frames(ATTITUDE_LAG_S, rate)).T
    lim = np.deg2rad(max_tilt_deg)
    return np.stack([soft_limit(roll, lim), soft_limit(pitch, lim), heading], axis=1)
