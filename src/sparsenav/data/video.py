"""Video files and live cameras (OpenCV ``VideoCapture``); no ground truth.

- ``VideoSequence(path, calib=None)``: random access to a video file. The frame count
  and rate come from the container; when the container gives no count (some streams
  report 0) the file is decoded once to count it, and a missing rate is taken as
  30 fps (``rate_source`` says so). Frames are read sequentially while the requests
  are consecutive and by seeking otherwise; a frame that fails to decode is a
  ``DataError`` naming the file and the frame number. The capture is opened lazily
  and shared by the views ``select`` makes; it is not pickled (a copy sent to another
  process reopens the file).
- ``VideoStream(path, calib=None)`` and ``CameraStream(index, calib=None)``: ``StreamSource``
  whose ``stream()`` yields ``(i, t, frame)``; ``frame`` is ``None`` for a frame that
  fails to decode (``grab`` succeeded, ``retrieve`` did not); the end of the file or a
  disconnected camera (``grab`` fails) ends the generator cleanly and releases the
  device. Video timestamps are ``i / fps``; camera timestamps are seconds since the
  stream started (monotonic clock).
- calibration: as for image folders (``sparsenav.data.calib.load_calibration``), else the
  assumed default pinhole for the frame size.
- frames are converted to 2-D gray uint8 with ``cv2.cvtColor``.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sparsenav.data.base import CameraModel, Sequence, StreamSource
from sparsenav.data.calib import default_camera, load_calibration
from sparsenav.errors import DataError

__all__ = ["VideoSequence", "VideoStream", "CameraStream", "to_gray"]

DEFAULT_FPS = 30.0


def to_gray(frame: np.ndarray) -> np.ndarray:
    if frame.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        frame = frame[:, :, 0] if frame.shape[2] == 1 else cv2.cvtColor(frame, code)
    if frame.dtype == np.uint16:
        frame = ((frame.astype(np.uint32) + 128) // 257).astype(np.uint8)
    return np.ascontiguousarray(frame)


def _open_capture(path: Path) -> cv2.VideoCapture:
    if not path.is_file():
        raise DataError(f"Video file {path} does not exist.")
    with _quiet_opencv():
        cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise DataError(f"Video file {path} cannot be opened (unknown format or damaged).")
    return cap


@contextlib.contextmanager
def _quiet_opencv() -> Iterator[None]:
    """Silence OpenCV's own warnings while probing a device (we raise one clear error instead)."""
    log = getattr(getattr(cv2, "utils", None), "logging", None)
    if log is None:
        yield
        return
    old = log.getLogLevel()
    log.setLogLevel(log.LOG_LEVEL_ERROR)
    try:
        yield
    finally:
        log.setLogLevel(old)


def _camera(calib: str | os.PathLike | None, w: int, h: int) -> tuple[CameraModel, str]:
    if calib is not None:
        return load_calibration(calib, w, h), str(calib)
    return default_camera(w, h), "assumed"


class _Capture:
    """The open capture and its read position, shared by a VideoSequence and its views."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.cap: cv2.VideoCapture | None = None
        self.next = 0

    def read(self, i: int) -> np.ndarray | None:
        if self.cap is None:
            self.cap = _open_capture(self.path)
            self.next = 0
        if i != self.next:
            self.cap.set(cv2.CAP_PROP_POS_FRAMES, float(i))
        ok, frame = self.cap.read()
        self.next = i + 1 if ok else -1
        return frame if ok else None

    def release(self) -> None:
        if self.cap is not None:
            self.cap.release()
            self.cap = None


class VideoSequence(Sequence):
    """A video file as a random-access ``Sequence`` (see module docstring)."""

    kind = "video"

    def __init__(self, path: str | os.PathLike, calib: str | os.PathLike | None = None) -> None:
        super().__init__()
        p = Path(path)
        cap = _open_capture(p)
        try:
            n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
            fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
            w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
            h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
            if n <= 0:
                n = 0
                while cap.grab():
                    n += 1
            if w <= 0 or h <= 0:
                cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                ok, fr = cap.read()
                if not ok:
                    raise DataError(f"Video file {p} has no readable frame.")
                h, w = fr.shape[:2]
        finally:
            cap.release()
        if n <= 0:
            raise DataError(f"Video file {p} holds no frames.")
        self.path = p
        self.rate_source = "container"
        if not np.isfinite(fps) or fps <= 0:
            fps, self.rate_source = DEFAULT_FPS, f"assumed {DEFAULT_FPS:g} fps"
        self.fps = fps
        self._n = n
        self.timestamps = np.arange(n) / fps
        self.poses = None
        self.ground_truth_path = None
        self.ground_truth_note = "a video file has no ground truth"
        self.camera, self.camera_source = _camera(calib, w, h)
        self.name = f"video/{p.stem}"
        st = p.stat()
        self.cache_key = f"video|{p.resolve()}|n={n}|{st.st_size}|{st.st_mtime_ns}"
        self._capture = _Capture(p)

    def _num_frames(self) -> int:
        return self._n

    def _read(self, i: int) -> np.ndarray:
        frame = self._capture.read(i)
        if frame is None:
            raise DataError(f"Frame {i} of video {self.path} cannot be decoded.")
        g = to_gray(frame)
        if g.shape != (self.camera.height, self.camera.width):
            raise DataError(f"Frame {i} of video {self.path} is {g.shape[1]}x{g.shape[0]}, "
                            f"not {self.camera.width}x{self.camera.height}.")
        return g

    def frame_path(self, i: int) -> str | None:
        return f"{self.path}#{self._offset + i}"

    def close(self) -> None:
        self._capture.release()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_capture"] = _Capture(self.path)
        return state


class VideoStream(StreamSource):
    """A video file read once, front to back, as a ``StreamSource``."""

    def __init__(self, path: str | os.PathLike, calib: str | os.PathLike | None = None) -> None:
        p = Path(path)
        cap = _open_capture(p)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
        cap.release()
        self.path = p
        self.rate_hz = fps if np.isfinite(fps) and fps > 0 else DEFAULT_FPS
        self.camera, self.camera_source = _camera(calib, w, h) if w > 0 and h > 0 else (None, "unknown")
        self.name = f"video/{p.stem}"
        self._cap: cv2.VideoCapture | None = None

    def stream(self) -> Iterator[tuple[int, float, np.ndarray | None]]:
        self._cap = cap = _open_capture(self.path)
        try:
            i = 0
            while cap.grab():
                ok, frame = cap.retrieve()
                yield i, i / self.rate_hz, (to_gray(frame) if ok and frame is not None else None)
                i += 1
        finally:
            cap.release()
            self._cap = None

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class CameraStream(StreamSource):
    """A live camera (OpenCV device index) as a ``StreamSource``."""

    def __init__(self, index: int, calib: str | os.PathLike | None = None) -> None:
        with _quiet_opencv():
            cap = cv2.VideoCapture(int(index))
        if not cap.isOpened():
            cap.release()
            raise DataError(f"Camera {index} cannot be opened (no such device or it is busy).")
        self.index = int(index)
        fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.rate_hz = fps if np.isfinite(fps) and fps > 0 else float("nan")
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
        self.camera, self.camera_source = _camera(calib, w, h) if w > 0 and h > 0 else (None, "unknown")
        self.name = f"camera{index}"
        self._cap: cv2.VideoCapture | None = cap

    def stream(self) -> Iterator[tuple[int, float, np.ndarray | None]]:
        cap = self._cap
        if cap is None:
            with _quiet_opencv():
                cap = cv2.VideoCapture(self.index)
            if not cap.isOpened():
                raise DataError(f"Camera {self.index} cannot be opened (no such device or it is busy).")
            self._cap = cap
        t0 = time.monotonic()
        try:
            i = 0
            while cap.grab():
                t = time.monotonic() - t0
                ok, frame = cap.retrieve()
                yield i, t, (to_gray(frame) if ok and frame is not None else None)
                i += 1
        finally:
            self.close()

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
