"""Per-frame camera heights and attitudes for any source, from the command line or from files.

Monocular flow over the ground measures translation over camera height (DESIGN.md section 8),
so every source knows, or is told, how high its camera is above the ground:

- ``camera_height`` (``--camera-height METRES``): one height for every frame;
- a **heights file** (``--heights FILE``): lines ``frame height_m`` or ``timestamp height_m``
  (blank lines and ``#`` comments skipped). The first column holds frame numbers when every
  value in it is a whole number written without a decimal point (as pose files number frames:
  the source's original frame numbers, so a ``--frames`` range still finds its frames), and
  timestamps in seconds otherwise, matched to the frames' timestamps like the pose files of an
  image folder: the nearest within half the median frame period;
- an **attitude file** (``--attitude FILE``): lines ``timestamp roll pitch yaw`` (radians; the
  body's roll, pitch and yaw as an autopilot logs them, ``sparsenav.geometry``), linearly
  interpolated at the frame timestamps (angles unwrapped first); the frames must lie within
  the file's span (half a frame period of slack at either end);
- ``camera_tilt`` (``--camera-tilt DEG``): the camera's downward tilt from the body's forward
  axis, which the attitude needs to level the camera.

Bad input is one sentence (``UsageError``, exit 2) naming the file and the line, before any
output is written: a height that is zero, negative or not finite, a file with fewer heights
than frames, frames or times that the file does not cover.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.errors import UsageError

__all__ = ["read_columns", "heights_for", "attitudes_for", "apply_measurements", "camera_height_value"]


def read_columns(path: str | Path, what: str, ncols: int) -> tuple[list[str], np.ndarray, list[int]]:
    """The first-column texts, the numeric columns ``(n, ncols)`` and the line numbers of a whitespace- or comma-separated
    text file (blank lines and ``#`` comments skipped; ``io.lines``); ``what`` names the file in messages.
    Every problem is a ``UsageError`` (the file is a command-line input) naming the file and the line."""
    from sparsenav.errors import DataError
    from sparsenav.io.lines import read_lines

    p = Path(path)
    if not p.is_file():
        raise UsageError(f"The {what} file {p} does not exist.")
    keys: list[str] = []
    rows: list[np.ndarray] = []
    linenos: list[int] = []
    try:
        lines = read_lines(p, f"The {what} file", check_text=True)
        fmt = {1: "frame-or-timestamp height_m", 3: "timestamp roll pitch yaw"}.get(ncols, f"{ncols + 1} columns")
        for k, text in lines:
            vals = lines.numbers(k, text, ncols + 1, fmt)
            keys.append(text.replace(",", " ").split()[0])
            rows.append(vals[1:])
            linenos.append(k)
    except DataError as e:
        raise UsageError(str(e)) from None
    if not rows:
        raise UsageError(f"The {what} file {p} holds no data lines.")
    return keys, np.asarray(rows, float), linenos


def _is_frame_column(keys: list[str]) -> bool:
    return all(k.lstrip("+").isdigit() and float(k) < 1e8 for k in keys)


def _frame_period(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) if len(t) > 1 else 0.1


def camera_height_value(value: Any) -> float:
    """A ``--camera-height`` checked: a positive, finite number of metres (else one ``UsageError`` sentence)."""
    try:
        h = float(value)
    except (TypeError, ValueError):
        h = float("nan")
    if not (math.isfinite(h) and h > 0):
        raise UsageError(f"--camera-height must be a positive number of metres, got {value!r}.")
    return h


def heights_for(seq: Any, *, camera_height: float | None = None, heights_file: str | Path | None = None
                ) -> tuple[np.ndarray, str]:
    """The heights ``(N,)`` of ``seq``'s frames from a constant or a heights file (module docstring), and a
    phrase saying where they come from."""
    n = len(seq)
    if camera_height is not None:
        if heights_file is not None:
            raise UsageError("Give the camera height as --camera-height or --heights, not both.")
        h = camera_height_value(camera_height)
        return np.full(n, h), f"--camera-height {h:g} m"
    if heights_file is None:
        raise UsageError("heights_for needs camera_height or heights_file.")
    p = Path(heights_file)
    keys, vals, linenos = read_columns(p, "heights", 1)
    hv = vals[:, 0]
    bad = np.flatnonzero(~(hv > 0))
    if bad.size:
        raise UsageError(f"{p}:{linenos[bad[0]]}: the height ({hv[bad[0]]:g} m) must be positive.")
    if _is_frame_column(keys):
        frames = np.asarray([int(k) for k in keys])
        if len(np.unique(frames)) != len(frames):
            raise UsageError(f"Heights file {p} gives some frame numbers twice.")
        lut = dict(zip(frames.tolist(), hv.tolist()))
        want = np.asarray(seq.source_index, int)
        missing = [int(f) for f in want if int(f) not in lut]
        if missing:
            raise UsageError(f"Heights file {p} has no height for frame {missing[0]} ({len(missing)} of the {n} frames "
                             f"are missing; it covers frames {frames.min()}..{frames.max()}).")
        return np.asarray([lut[int(f)] for f in want], float), f"{p} (by frame number)"
    from sparsenav.data.folder import associate_nearest

    t = np.asarray(seq.timestamps, float)
    order = np.argsort(vals_t := np.asarray([float(k) for k in keys]))
    j, ok = associate_nearest(t, vals_t[order], 0.5 * _frame_period(t))
    if not np.all(ok):
        k = int(np.flatnonzero(~ok)[0])
        raise UsageError(f"Heights file {p}: no height within half a frame period of frame {k} (t = {t[k]:.3f} s); "
                         f"its times span {vals_t.min():.3f}..{vals_t.max():.3f} s, the frames "
                         f"{t[0]:.3f}..{t[-1]:.3f} s.")
    return hv[order][j], f"{p} (by timestamp)"


def attitudes_for(seq: Any, attitude_file: str | Path) -> np.ndarray:
    """The body attitude ``(N,3)`` (roll, pitch, yaw) at ``seq``'s frame times, interpolated from the file."""
    p = Path(attitude_file)
    keys, vals, _ = read_columns(p, "attitude", 3)
    ts = np.asarray([float(k) for k in keys])
    order = np.argsort(ts)
    ts, vals = ts[order], vals[order]
    if np.any(np.diff(ts) <= 0):
        raise UsageError(f"Attitude file {p} gives some timestamps twice.")
    t = np.asarray(seq.timestamps, float)
    slack = 0.5 * _frame_period(t)
    if t[0] < ts[0] - slack or t[-1] > ts[-1] + slack:
        raise UsageError(f"Attitude file {p} spans {ts[0]:.3f}..{ts[-1]:.3f} s; the frames run "
                         f"{t[0]:.3f}..{t[-1]:.3f} s (are they on the same clock?).")
    un = np.unwrap(vals, axis=0)
    out = np.stack([np.interp(t, ts, un[:, k]) for k in range(3)], axis=1)
    return (out + np.pi) % (2 * np.pi) - np.pi


def apply_measurements(seq: Any, spec: Any) -> Any:
    """Set ``seq.heights`` / ``attitudes`` / ``camera_tilt`` from a ``SourceSpec``'s ``camera_height``,
    ``heights_file``, ``attitude_file`` and ``camera_tilt_deg`` (fields left None change nothing)."""
    if getattr(spec, "camera_height", None) is not None or getattr(spec, "heights_file", None) is not None:
        seq.heights, seq.height_source = heights_for(seq, camera_height=spec.camera_height, heights_file=spec.heights_file)
    if getattr(spec, "attitude_file", None) is not None:
        seq.attitudes = attitudes_for(seq, spec.attitude_file)
    tilt = getattr(spec, "camera_tilt_deg", None)
    if tilt is not None and spec.kind != "synthetic":
        if not (math.isfinite(float(tilt)) and -90.0 <= float(tilt) <= 90.0):
            raise UsageError(f"--camera-tilt must be an angle in degrees between -90 and 90, got {tilt!r}.")
        seq.camera_tilt = math.radians(float(tilt))
    return seq
