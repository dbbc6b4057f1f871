"""Video files and live cameras (OpenCV ``VideoCapture``); no ground truth.

- ``VideoSequence(path, calib=None)``: random access to a video file. The frame count
  and rate come from the container; when the container gives no count (some streams
  report 0) the file is decoded once to count it, and a missing rate is taken as
  30 fps (``rate_source`` says so). Frames are read sequentially while the requests
  are consecutive and by seeking otherwise; a frame that fails to decode is a
  ``DataError`` naming the file and the frame number. The capture is opened lazily
  and shared by the views ``select`` makes; it is not pickled (a copy sent to another
  process reopens the file).
- ``VideoStream(path, calib=None)`` of a file and ``CameraStream(index, calib=None)``:
  ``StreamSource`` whose ``stream()`` yields ``(i, t, frame)``; ``frame`` is ``None`` for a frame
  that fails to decode (``grab`` succeeded, ``retrieve`` did not); the end of the file ends the
  generator cleanly and releases the file. Video file timestamps are ``i / fps``.
- ``VideoStream(url, calib=None, open_timeout=10, read_timeout=3, reconnect_tries=3,
  latest_only=True)``: a network stream that OpenCV's FFmpeg backend reads (``is_stream_url``:
  ``udp://``, ``rtp://``, ``rtsp://``, ``rtsps://``, ``http://``/``https://`` (e.g. MJPEG), ``tcp://``,
  ``srt://``, ``rtmp://``). A ``scheme:/host`` that a ``pathlib.Path`` made of ``scheme://host`` is
  repaired. Live sources (streams and cameras) share these rules:

  - Open: the constructor opens the stream and waits for its first frame (it gives the frame
    size); attempts are repeated (every 0.2 s: a sender may not be up yet) until
    ``open_timeout`` s have passed, then one ``DataError`` sentence (the CLI exits 1). OpenCV's
    own open and read timeouts (``CAP_PROP_OPEN_TIMEOUT_MSEC``, ``CAP_PROP_READ_TIMEOUT_MSEC``) are
    set to the remaining time and ``read_timeout``.
  - Time: ``t = time.monotonic()`` when the frame was received (``grab`` returned): the clock of
    ``sparsenav.runtime.mavlink``'s input, so frames match the autopilot's readings. A camera's
    times are on the same clock (before, they counted from the stream's start).
  - Late frames (``latest_only=True``): a reader thread (``sparsenav-video``) grabs and decodes
    every frame as it comes into a queue; the consumer takes the oldest frame that has waited at
    most ``max_delay`` s (default 1 s) and drops, counting them (``source.n_dropped``), the older
    ones (the newest is always kept; at most 64 frames are queued), so a consumer that is a little
    slow for a while (the burst a stream delivers after its opening probe) catches up on every
    frame, one that stays slow works on recent frames and latency stays bounded (``max_delay=0``:
    only the newest frame). Frame indices count every received frame (gaps are the drops).
    ``latest_only=False`` reads in the consumer's thread, every frame, in order (recording).
  - Drop and reconnection: a read that fails (end of the stream, nothing for ``read_timeout`` s)
    is said once (a ``RuntimeWarning``) and the source re-opened up to ``reconnect_tries`` times
    after 0.5, 1, 2, 4 s, each with ``open_timeout``; the indices go on. When it does not come
    back the stream ends (one more warning); the run then ends as at the end of a file.
    ``source.n_reconnects`` counts the recoveries.
  - OpenCV's own warnings are silenced while a live source is open (it would repeat each timeout);
    FFmpeg's messages (a refused connection at each open attempt, every damaged packet) are
    limited to fatal ones: ``OPENCV_FFMPEG_LOGLEVEL`` is set to 8 unless the user set it (OpenCV
    reads it once, at its first use of FFmpeg in the process: set 24 to see FFmpeg's warnings).
  - FFmpeg's options for a stream (e.g. ``rtsp_transport;tcp``, ``fflags;nobuffer``) are OpenCV's
    ``OPENCV_FFMPEG_CAPTURE_OPTIONS`` environment variable (``key;value|key;value``).

  What streams (OpenCV 5.1's wheel, its bundled FFmpeg, on the development VM, with Debian's
  ffmpeg 5.1 as the sender; tests/test_video_stream.py): MPEG-2 video in MPEG-TS over UDP
  (all frames; opening probes the stream for about 2.5 s), H.264 in MPEG-TS over UDP joined
  mid-stream (``-g 10 -x264-params repeat-headers=1``: the frames before the first keyframe are
  lost, then all), MJPEG over HTTP (``ffmpeg -f mpjpeg -listen 1 http://...``: opens in 0.3 s).
  RTSP is read by the same path, but no RTSP server runs here (Debian's rtsp-server-perl does not
  accept ffmpeg's publishing), so it is untested.
- ``CameraStream(index, calib=None, width=None, height=None, fps=None, latest_only=True)``: the
  requested size and rate are set with ``CAP_PROP_FRAME_WIDTH`` / ``_HEIGHT`` / ``CAP_PROP_FPS``
  before the first frame; a camera that gives another mode is used as it is, with one warning
  that says what it gives. An unplugged camera is a drop (above).
- calibration: as for image folders (``sparsenav.data.calib.load_calibration``), else the
  assumed default pinhole for the frame size.
- frames are converted to 2-D gray uint8 with ``cv2.cvtColor``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import re
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from sparsenav.data.base import CameraModel, Sequence, StreamSource
from sparsenav.data.calib import default_camera, load_calibration
from sparsenav.errors import DataError

__all__ = ["VideoSequence", "VideoStream", "CameraStream", "to_gray", "is_stream_url", "STREAM_SCHEMES"]

DEFAULT_FPS = 30.0
#: URL schemes read as live network streams (OpenCV's FFmpeg backend)
STREAM_SCHEMES = ("udp", "rtp", "rtsp", "rtsps", "http", "https", "tcp", "srt", "rtmp")
_MAX_QUEUE = 64  # frames a live reader holds for a slow consumer
_BACKOFF = (0.5, 1.0, 2.0, 4.0)
_URL = re.compile(r"^([A-Za-z][A-Za-z0-9+.-]*):/+(.*)$")
log = logging.getLogger("sparsenav.video")


def is_stream_url(text: str | os.PathLike) -> bool:
    """Whether ``text`` names a network stream (a scheme of ``STREAM_SCHEMES``, ``scheme://...``)."""
    m = _URL.match(os.fspath(text))
    return bool(m) and m.group(1).lower() in STREAM_SCHEMES


def _stream_url(text: str | os.PathLike) -> str:
    """``scheme://rest``, also from ``scheme:/rest`` (what ``pathlib.Path`` makes of a URL)."""
    m = _URL.match(os.fspath(text))
    assert m is not None
    return f"{m.group(1).lower()}://{m.group(2)}"


def _redact(url: str) -> str:
    """The URL without a password (rtsp://user:secret@host -> rtsp://user@host)."""
    return re.sub(r"^([a-z0-9+.-]+://[^/@:]*):[^/@]*@", r"\1@", url)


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


_quiet_lock = threading.Lock()
_quiet_count = [0, None]


def _quiet_begin() -> None:
    """Silence OpenCV's log while a live source is open (reference-counted, process-wide)."""
    log_ = getattr(getattr(cv2, "utils", None), "logging", None)
    if log_ is None:
        return
    with _quiet_lock:
        if _quiet_count[0] == 0:
            _quiet_count[1] = log_.getLogLevel()
            log_.setLogLevel(log_.LOG_LEVEL_ERROR)
        _quiet_count[0] += 1


def _quiet_end() -> None:
    log_ = getattr(getattr(cv2, "utils", None), "logging", None)
    if log_ is None:
        return
    with _quiet_lock:
        if _quiet_count[0] > 0:
            _quiet_count[0] -= 1
            if _quiet_count[0] == 0 and _quiet_count[1] is not None:
                log_.setLogLevel(_quiet_count[1])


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


class _Live:
    """A live capture: open with a first frame, the newest-frame reader, drops and reconnection."""

    def __init__(self, name: str, opener: Callable[[], tuple[cv2.VideoCapture, tuple[float, np.ndarray] | None]],
                 reconnect_tries: int, latest_only: bool, max_delay: float = 1.0) -> None:
        self.name = name
        self.max_delay = float(max_delay)
        self._opener = opener
        self.reconnect_tries = int(reconnect_tries)
        self.latest_only = bool(latest_only)
        self.n_dropped = 0
        self.n_received = 0
        self.n_reconnects = 0
        self._cap: cv2.VideoCapture | None = None
        self._first: tuple[float, np.ndarray] | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._queue: deque[tuple[int, float, np.ndarray | None]] = deque()
        self._done = False
        self._thread: threading.Thread | None = None
        self._warned = False
        self._quiet = False

    def open(self) -> tuple[float, np.ndarray] | None:
        if not self._quiet:
            _quiet_begin()
            self._quiet = True
        try:
            self._cap, self._first = self._opener()
        except BaseException:
            self.release()
            raise
        return self._first

    # -- reading --------------------------------------------------------------------------------------
    def _frames(self) -> Iterator[tuple[int, float, np.ndarray | None]]:
        """Every frame as received, across reconnections (the reader thread's or the consumer's loop)."""
        i = 0
        first, self._first = self._first, None
        while not self._stop.is_set():
            if first is not None:
                t, frame = first
                first = None
                self.n_received += 1
                yield i, t, frame
                i += 1
                continue
            cap = self._cap
            if cap is None:
                return
            ok = cap.grab()
            t = time.monotonic()
            if not ok:
                if self._stop.is_set():
                    return
                first = self._reconnect(i)
                if first is None and self._cap is None:
                    return
                continue
            ok, frame = cap.retrieve()
            self.n_received += 1
            yield i, t, (to_gray(frame) if ok and frame is not None else None)
            i += 1

    def _reconnect(self, i: int) -> tuple[float, np.ndarray] | None:
        if self.reconnect_tries <= 0:
            warnings.warn(f"Video source {self.name} ended after {i} frames (no reconnection asked).",
                          RuntimeWarning, stacklevel=2)
            self._release_cap()
            return None
        if not self._warned:
            self._warned = True
            warnings.warn(f"Video source {self.name} dropped after {i} frames; reconnecting (up to "
                          f"{self.reconnect_tries} tries).", RuntimeWarning, stacklevel=2)
        else:
            log.info("Video source %s dropped again after %d frames; reconnecting.", self.name, i)
        self._release_cap()
        for k in range(self.reconnect_tries):
            if self._stop.wait(_BACKOFF[min(k, len(_BACKOFF) - 1)]):
                return None
            try:
                cap, first = self._opener()
            except DataError:
                continue
            if self._stop.is_set():
                cap.release()
                return None
            self._cap = cap
            self.n_reconnects += 1
            log.info("Video source %s is back (try %d).", self.name, k + 1)
            return first
        warnings.warn(f"Video source {self.name} did not come back after {self.reconnect_tries} tries; "
                      "the stream ends.", RuntimeWarning, stacklevel=2)
        return None

    def _reader(self) -> None:
        try:
            for item in self._frames():
                with self._cond:
                    self._queue.append(item)
                    while len(self._queue) > _MAX_QUEUE:
                        self._queue.popleft()
                        self.n_dropped += 1
                    self._cond.notify()
        finally:
            self._release_cap()
            with self._cond:
                self._done = True
                self._cond.notify_all()

    def _take(self) -> tuple[int, float, np.ndarray | None] | None:
        """The oldest queued frame that waited at most ``max_delay`` s (older ones are dropped and counted;
        the newest is always kept); None at the end of the stream. Called with the lock held."""
        while not self._queue and not self._done:
            self._cond.wait(0.1)
        if not self._queue:
            return None
        now = time.monotonic()
        while len(self._queue) > 1 and now - self._queue[0][1] > self.max_delay:
            self._queue.popleft()
            self.n_dropped += 1
        return self._queue.popleft()

    def stream(self) -> Iterator[tuple[int, float, np.ndarray | None]]:
        if self._cap is None and self._first is None:  # streamed before: open again
            self._stop.clear()
            self._done, self._thread = False, None
            self._queue.clear()
            self.open()
        if not self.latest_only:
            try:
                yield from self._frames()
            finally:
                self.release()
            return
        self._thread = threading.Thread(target=self._reader, name="sparsenav-video", daemon=True)
        self._thread.start()
        try:
            while True:
                with self._cond:
                    item = self._take()
                if item is None:
                    return
                yield item
        finally:
            self.release()

    # -- closing ----------------------------------------------------------------------------------------
    def _release_cap(self) -> None:
        cap, self._cap = self._cap, None
        if cap is not None:
            cap.release()

    def release(self, timeout: float = 5.0) -> None:
        """Stop the reader (it releases the capture: never under a read in progress) and close."""
        self._stop.set()
        th = self._thread
        if th is not None and th.is_alive() and th is not threading.current_thread():
            th.join(timeout)
        if th is None or not th.is_alive():
            self._release_cap()
        if self._quiet:
            self._quiet = False
            _quiet_end()


def _open_url(url: str, name: str, open_timeout: float, read_timeout: float) -> tuple[cv2.VideoCapture, tuple[float, np.ndarray]]:
    """Open a stream and read its first frame, retrying until ``open_timeout``; DataError otherwise."""
    deadline = time.monotonic() + float(open_timeout)
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, max(1, int(left * 1000)),
                                                    cv2.CAP_PROP_READ_TIMEOUT_MSEC, max(1, int(min(read_timeout, left) * 1000))])
        if cap.isOpened():
            ok, frame = cap.read()
            if ok and frame is not None:
                return cap, (time.monotonic(), to_gray(frame))
        cap.release()
        time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))
    raise DataError(f"No video came from {name} within {open_timeout:g} s (is the sender running, and is the "
                    "address and port right?).")


class VideoStream(StreamSource):
    """A video file read once, front to back, or a live network stream (module docstring)."""

    def __init__(self, path: str | os.PathLike, calib: str | os.PathLike | None = None, *, open_timeout: float = 10.0,
                 read_timeout: float = 3.0, reconnect_tries: int = 3, latest_only: bool = True,
                 max_delay: float = 1.0) -> None:
        self.live = is_stream_url(path)
        self.max_delay = float(max_delay)
        self._live: _Live | None = None
        self._cap: cv2.VideoCapture | None = None
        if self.live:
            # FFmpeg's own messages (a refused connection at every open attempt, each damaged packet):
            # fatal ones only, unless the user chose; OpenCV reads this once, at its first FFmpeg use
            os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")
            self.url = _stream_url(path)
            self.name = f"stream/{_redact(self.url)}"
            self.path = None
            url, name = self.url, _redact(self.url)
            self._live = _Live(self.name, lambda: _open_url(url, name, open_timeout, read_timeout),
                               reconnect_tries, latest_only, max_delay)
            first = self._live.open()
            assert first is not None
            h, w = first[1].shape[:2]
            cap = self._live._cap
            fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0) if cap is not None else 0.0
            self.rate_hz = fps if np.isfinite(fps) and fps > 0 else float("nan")
            self.camera, self.camera_source = _camera(calib, w, h)
            return
        if re.match(r"^[A-Za-z][A-Za-z0-9+.-]+://", os.fspath(path)):
            raise DataError(f"Video URL {_redact(os.fspath(path))} has a scheme OpenCV's FFmpeg backend is not "
                            f"used for here (use one of {', '.join(STREAM_SCHEMES)}).")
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

    @property
    def n_dropped(self) -> int:
        """Frames the live reader dropped: waited over ``max_delay`` s, or beyond its queue (live streams)."""
        return 0 if self._live is None else self._live.n_dropped

    @property
    def n_reconnects(self) -> int:
        return 0 if self._live is None else self._live.n_reconnects

    @property
    def n_received(self) -> int | None:
        return None if self._live is None else self._live.n_received

    def stream(self) -> Iterator[tuple[int, float, np.ndarray | None]]:
        if self._live is not None:
            yield from self._live.stream()
            return
        assert self.path is not None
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
        if self._live is not None:
            self._live.release()
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def _open_camera(index: int, width: int | None, height: int | None, fps: float | None) -> cv2.VideoCapture:
    with _quiet_opencv():
        cap = cv2.VideoCapture(int(index))
    if not cap.isOpened():
        cap.release()
        raise DataError(f"Camera {index} cannot be opened (no such device or it is busy).")
    if width:
        cap.set(cv2.CAP_PROP_FRAME_WIDTH, float(width))
    if height:
        cap.set(cv2.CAP_PROP_FRAME_HEIGHT, float(height))
    if fps:
        cap.set(cv2.CAP_PROP_FPS, float(fps))
    return cap


class CameraStream(StreamSource):
    """A live camera (OpenCV device index) as a ``StreamSource`` (module docstring)."""

    def __init__(self, index: int, calib: str | os.PathLike | None = None, *, width: int | None = None,
                 height: int | None = None, fps: float | None = None, reconnect_tries: int = 3,
                 latest_only: bool = True) -> None:
        for what, v in (("width", width), ("height", height), ("fps", fps)):
            if v is not None and not (v > 0):
                raise DataError(f"Camera {what} must be positive, not {v}.")
        self.index = int(index)
        self.name = f"camera{index}"
        self._live = _Live(self.name, lambda: (_open_camera(self.index, width, height, fps), None),
                           reconnect_tries, latest_only)
        self._live.open()
        cap = self._live._cap
        assert cap is not None
        got_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.rate_hz = got_fps if np.isfinite(got_fps) and got_fps > 0 else float("nan")
        w = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH) or 0)
        h = int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT) or 0)
        asked = (width and w != int(width)) or (height and h != int(height)) or (fps and abs(self.rate_hz - float(fps)) > 0.5)
        if asked:
            warnings.warn(f"Camera {index} gives {w}x{h} at {self.rate_hz:g} fps, not the "
                          f"{width or w}x{height or h} at {fps or self.rate_hz:g} fps asked; using what it gives.",
                          RuntimeWarning, stacklevel=2)
        self.camera, self.camera_source = _camera(calib, w, h) if w > 0 and h > 0 else (None, "unknown")

    @property
    def n_dropped(self) -> int:
        return self._live.n_dropped

    @property
    def n_reconnects(self) -> int:
        return self._live.n_reconnects

    def stream(self) -> Iterator[tuple[int, float, np.ndarray | None]]:
        yield from self._live.stream()

    def close(self) -> None:
        self._live.release()
