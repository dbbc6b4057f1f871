"""The ``Sequence`` interface every data source implements, and frame ranges.

Conventions (DESIGN.md section 2, KITTI convention): camera frame x right, y down,
z forward; ``poses[i]`` is the 4x4 camera-to-world transform of frame i in the
world frame of the sequence's first ground-truth pose (the KITTI pose-file meaning).
Frames are returned raw (distorted, full resolution) as 2-D ``uint8`` gray images;
``sparsenav.data.preprocess`` turns them into the network's input.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from sparsenav.errors import UsageError


@dataclass(frozen=True)
class CameraModel:
    """Pinhole intrinsics plus distortion.

    ``model`` is ``"pinhole"`` (no distortion), ``"radtan"`` (OpenCV k1 k2 p1 p2 [k3])
    or ``"equidistant"`` (fisheye k1..k4, TUM-VI). ``width``/``height`` are the raw
    image size the intrinsics refer to.
    """

    K: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(0))
    model: str = "pinhole"

    @property
    def fx(self) -> float:
        return float(self.K[0, 0])

    @property
    def fy(self) -> float:
        return float(self.K[1, 1])

    @property
    def cx(self) -> float:
        return float(self.K[0, 2])

    @property
    def cy(self) -> float:
        return float(self.K[1, 2])

    def scaled(self, width: int, height: int) -> CameraModel:
        """Intrinsics for the image resized to ``width`` x ``height`` (distortion dropped).

        Pixel centres sit at integer coordinates (OpenCV's and KITTI's convention), and OpenCV's resizes
        (``INTER_AREA``, its exact 2x2 halving, ``INTER_LINEAR``) align the two images' pixel *edges*:
        output pixel ``u`` covers source ``[u / s, (u + 1) / s)``, so its centre is source
        ``(u + 0.5) / s - 0.5``. Hence ``fx' = s fx`` and ``cx' = s (cx + 0.5) - 0.5`` (the same in y).
        Scaling the principal point alone (``s cx``) puts it ``(1 - s) / 2`` pixels off: 0.37 pixel at
        KITTI's 1241 -> 320, which moved the ground estimate's median speed on KITTI 07 by 1 % (the rows
        near the horizon carry the far road, whose depth is the inverse of its small height below it).
        """
        sx, sy = width / self.width, height / self.height
        K = self.K.astype(float).copy()
        K[0, :] *= sx
        K[1, :] *= sy
        K[0, 2] += 0.5 * (sx - 1.0)  # the pixel-centre convention (above)
        K[1, 2] += 0.5 * (sy - 1.0)
        return CameraModel(K=K, width=width, height=height, dist=np.zeros(0), model="pinhole")


class Sequence(ABC):
    """A finite, random-access sequence of gray frames with optional ground truth.

    Subclasses set ``name``, ``camera``, ``timestamps`` (seconds, float64, length N)
    and ``poses`` (``(N, 4, 4)`` float64 or ``None``) and implement ``_read(i)``.
    ``frame(i)`` returns a 2-D uint8 array and raises ``DataError`` naming the file
    when a frame cannot be read. ``select(a, b)`` gives a view of frames a..b-1
    (indices re-based to 0, ``source_index`` keeps the original numbers; poses re-based
    so that the view's first pose is the identity, as a trajectory of its own).
    """

    name: str
    camera: CameraModel
    timestamps: np.ndarray
    poses: np.ndarray | None
    #: stable identity for the preprocessing cache (e.g. absolute path + file stats)
    cache_key: str
    #: per-frame height of the camera above the ground ``(N,)`` in metres, or None when the source
    #: does not know it (DESIGN.md section 8: the scale of monocular motion over the ground)
    heights: np.ndarray | None = None
    #: where ``heights`` come from (e.g. "KITTI camera mount, 1.65 m"), for messages and reports
    height_source: str = ""
    #: per-frame body attitude ``(N,3)`` = (roll, pitch, yaw) in radians as an autopilot reports it
    #: (``sparsenav.geometry``, "Attitude and the level frame"), or None (a level camera is assumed)
    attitudes: np.ndarray | None = None
    #: the camera's downward tilt from the body's forward axis, radians
    camera_tilt: float = 0.0

    def __init__(self) -> None:
        self._offset = 0
        self._length: int | None = None

    # -- to implement -------------------------------------------------------------
    @abstractmethod
    def _num_frames(self) -> int: ...

    @abstractmethod
    def _read(self, i: int) -> np.ndarray:
        """Raw gray uint8 frame at the *underlying* index i."""

    def frame_path(self, i: int) -> str | None:  # pragma: no cover - informative
        """The file frame i comes from, when there is one (for messages)."""
        return None

    # -- provided -------------------------------------------------------------------
    def __len__(self) -> int:
        return self._length if self._length is not None else self._num_frames()

    def frame(self, i: int) -> np.ndarray:
        n = len(self)
        if not 0 <= i < n:
            raise IndexError(f"frame {i} outside 0..{n - 1} of {self.name}")
        return self._read(self._offset + i)

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self.frame(i)

    @property
    def source_index(self) -> np.ndarray:
        """Original frame numbers of this view."""
        return np.arange(self._offset, self._offset + len(self))

    @property
    def has_ground_truth(self) -> bool:
        return self.poses is not None

    @property
    def rate_hz(self) -> float:
        t = np.asarray(self.timestamps, float)
        if len(t) < 2:
            return float("nan")
        dt = np.median(np.diff(t))
        return float(1.0 / dt) if dt > 0 else float("nan")

    def select(self, start: int | None, stop: int | None) -> Sequence:
        """A view of frames ``start:stop`` (Python slice semantics, no negative step)."""
        import copy

        n = len(self)
        a = 0 if start is None else start
        b = n if stop is None else stop
        if a >= b:
            raise UsageError(reversed_range_message(f"{a}:{b}", a, b))
        if a < 0 or b > n:
            raise UsageError(f"Frame range {a}:{b} is outside the {n} frames of {self.name}.")
        view = copy.copy(self)
        view._offset = self._offset + a
        view._length = b - a
        view.timestamps = np.asarray(self.timestamps)[a:b]
        for per_frame in ("heights", "attitudes"):
            v = getattr(self, per_frame, None)
            if v is not None:
                setattr(view, per_frame, np.asarray(v)[a:b])
        if self.poses is None:
            view.poses = None
        else:
            P = np.asarray(self.poses)[a:b]
            # re-based so the view's first pose is the identity; a general inverse, since
            # real pose files (KITTI) are orthonormal only to ~1e-5
            view.poses = np.linalg.inv(P[0]) @ P
        view.name = f"{self.name}[{view._offset}:{view._offset + b - a}]" if (a, b) != (0, n) else self.name
        return view


class StreamSource(ABC):
    """A source of unknown length (live camera, or a video read as a stream).

    ``stream()`` yields ``(index, timestamp_s, frame_or_None)``; ``None`` marks a frame
    that could not be read/decoded (the consumer skips it with a warning and counts it).
    """

    name: str
    camera: CameraModel | None
    rate_hz: float

    @abstractmethod
    def stream(self) -> Iterator[tuple[int, float, np.ndarray | None]]: ...

    def close(self) -> None:  # noqa: B027 - optional, a no-op unless the source holds a device
        pass


_RANGE = re.compile(r"^\s*(-?\d*)\s*:\s*(-?\d*)\s*$")


def parse_frame_range(text: str | None) -> tuple[int | None, int | None]:
    """Parse ``"A:B"`` (either side may be empty) into ``(A, B)``; ``None`` -> ``(None, None)``.

    A reversed or empty range (``A >= B``) is a ``UsageError`` saying so.
    """
    if text is None or text == "":
        return None, None
    m = _RANGE.match(text)
    if not m:
        raise UsageError(f"Frame range {text!r} is not of the form A:B (e.g. 0:80).")
    a = int(m.group(1)) if m.group(1) not in ("", "-") else None
    b = int(m.group(2)) if m.group(2) not in ("", "-") else None
    if (a is not None and a < 0) or (b is not None and b < 0):
        raise UsageError(f"Frame range {text!r} must use non-negative frame numbers.")
    if a is not None and b is not None and a >= b:
        raise UsageError(reversed_range_message(text, a, b))
    return a, b


def reversed_range_message(text: str, a: int, b: int) -> str:
    """The message for a frame range ``A:B`` with ``A >= B``."""
    if a == b:
        return f"Frame range {text.strip()} is empty: the start ({a}) must be below the end ({b})."
    return f"Frame range {text.strip()} is reversed: the start ({a}) must be below the end ({b}), e.g. {b}:{a}."


_BRACKET = re.compile(r"^(?P<value>.*?)\[(?P<range>[^\[\]]*)\]$")


def split_bracket_range(value: str) -> tuple[str, str | None]:
    """``"07[0:80]"`` -> ``("07", "0:80")``; ``"07"`` -> ``("07", None)``."""
    m = _BRACKET.match(value.strip())
    if not m:
        return value.strip(), None
    return m.group("value"), m.group("range")
