"""Live video (sparsenav.data.video.VideoStream on a URL): ffmpeg streams the real KITTI 07 frames on
127.0.0.1 over UDP (MPEG-TS) and HTTP (MJPEG), and is stopped and restarted; skipped without ffmpeg."""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from sparsenav.data.sources import SourceSpec, open_sequences, open_source
from sparsenav.data.video import CameraStream, VideoStream, _stream_url, is_stream_url
from sparsenav.errors import DataError, UsageError

pytestmark = pytest.mark.filterwarnings("ignore:Video source .* ended after:RuntimeWarning")
FFMPEG = shutil.which("ffmpeg")
needs_ffmpeg = pytest.mark.skipif(FFMPEG is None, reason="ffmpeg is not installed (.ci/run installs Debian's package)")


# --- helpers -----------------------------------------------------------------------------------------
def _free_port(kind=socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class _Ffmpeg:
    """An ffmpeg sender of KITTI 07's first ``n`` frames at 10 fps (``-re``), killed at the end."""

    def __init__(self, images: Path, n: int, out: list[str], start: int = 0, log: Path | None = None) -> None:
        cmd = [FFMPEG, "-hide_banner", "-loglevel", "error", "-nostdin", "-re", "-framerate", "10",
               "-start_number", str(start), "-i", str(images / "%06d.png"), "-frames:v", str(n), *out]
        self.log = open(log, "w") if log else subprocess.DEVNULL  # noqa: SIM115
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=self.log, stderr=self.log)

    def wait(self, timeout: float = 60.0) -> None:
        self.proc.wait(timeout=timeout)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(timeout=10)
        if self.log is not subprocess.DEVNULL:
            self.log.close()


def _mpegts_udp(port: int) -> list[str]:
    return ["-c:v", "mpeg2video", "-q:v", "4", "-g", "10", "-pix_fmt", "yuv420p", "-f", "mpegts",
            f"udp://127.0.0.1:{port}?pkt_size=1316"]


def _mjpeg_http(port: int) -> list[str]:
    return ["-c:v", "mjpeg", "-q:v", "5", "-pix_fmt", "yuvj420p", "-f", "mpjpeg", "-listen", "1",
            f"http://127.0.0.1:{port}/"]


@pytest.fixture(scope="module")
def kitti07_images(request) -> Path:
    root = request.getfixturevalue("kitti_root")
    return root / "sequences" / "07" / "image_0"


_THUMBS: dict[str, np.ndarray] = {}


def _thumb(img: np.ndarray) -> np.ndarray:
    return cv2.resize(img, (96, 30), interpolation=cv2.INTER_AREA).astype(np.float32)


def _which_frames(images: Path, frames: list[np.ndarray], n: int) -> tuple[np.ndarray, np.ndarray]:
    """The KITTI frame each received frame shows (nearest thumbnail) and the distance to it."""
    key = str(images)
    if key not in _THUMBS:
        _THUMBS[key] = np.stack([_thumb(cv2.imread(str(images / f"{i:06d}.png"), cv2.IMREAD_GRAYSCALE))
                                 for i in range(160)])
    ref = _THUMBS[key][:n]
    got = np.stack([_thumb(f) for f in frames])
    d = np.abs(got[:, None] - ref[None]).mean(axis=(2, 3))
    return d.argmin(axis=1), d.min(axis=1)


def _read_all(vs: VideoStream, limit_s: float = 60.0, consumer_delay: float = 0.0):
    items = []
    t_end = time.monotonic() + limit_s
    for i, t, f in vs.stream():
        items.append((i, t, f, time.monotonic()))
        if consumer_delay:
            time.sleep(consumer_delay)
        if time.monotonic() > t_end:
            break
    return items


def _check_order(images: Path, items, n: int, min_share: float = 0.9) -> np.ndarray:
    frames = [f for _, _, f, _ in items]
    assert all(f is not None and f.shape == (370, 1226) and f.dtype == np.uint8 for f in frames)
    which, dist = _which_frames(images, frames, n)
    assert np.all(dist < 8.0), dist.max()  # each one is a KITTI frame (lossy codec: a few grey levels)
    assert np.all(np.diff(which) > 0), which  # in order, none twice
    assert len(which) >= min_share * n, (len(which), n)
    idx = [i for i, _, _, _ in items]
    ts = [t for _, t, _, _ in items]
    assert np.all(np.diff(idx) > 0) and np.all(np.diff(ts) >= 0)
    return which


# --- streams of the real frames ----------------------------------------------------------------------
@needs_ffmpeg
@pytest.mark.realdata
def test_udp_mpegts_stream_of_kitti_frames(kitti07_images, tmp_path):
    port, n = _free_port(), 60
    sender: list[_Ffmpeg] = []
    starter = threading.Timer(0.5, lambda: sender.append(_Ffmpeg(kitti07_images, n, _mpegts_udp(port), log=tmp_path / "ff.log")))
    starter.start()  # the receiver binds the port first, then the sender starts
    try:
        t0 = time.monotonic()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            vs = VideoStream(f"udp://127.0.0.1:{port}", open_timeout=20, read_timeout=1.5, reconnect_tries=0)
            assert vs.live and vs.name == f"stream/udp://127.0.0.1:{port}"
            assert (vs.camera.width, vs.camera.height) == (1226, 370) and vs.camera_source == "assumed"
            assert vs.rate_hz == pytest.approx(10.0)
            items = _read_all(vs)
        which = _check_order(kitti07_images, items, n)
        assert which[0] <= 3
        ts = np.array([t for _, t, _, _ in items])
        assert t0 <= ts[0] and ts[-1] <= time.monotonic()  # the receive clock
        # after the opening probe the frames arrive at the sender's pace
        assert np.median(np.diff(ts[-20:])) == pytest.approx(0.1, abs=0.04)
        assert vs.n_received == len(items) + vs.n_dropped
        assert [str(w.message) for w in caught if "ended after" in str(w.message)]  # the end is said
    finally:
        starter.cancel()
        for s in sender:
            s.stop()


@needs_ffmpeg
@pytest.mark.realdata
def test_http_mjpeg_stream_of_kitti_frames(kitti07_images):
    port, n = _free_port(socket.SOCK_STREAM), 50
    ff = _Ffmpeg(kitti07_images, n, _mjpeg_http(port))
    try:
        vs = VideoStream(f"http://127.0.0.1:{port}/", open_timeout=20, read_timeout=1.5, reconnect_tries=0)
        items = _read_all(vs)
        which = _check_order(kitti07_images, items, n)
        assert which[0] == 0  # an HTTP stream starts with the first frame
    finally:
        ff.stop()


@needs_ffmpeg
@pytest.mark.realdata
def test_h264_udp_joined_mid_stream(kitti07_images):
    encoders = subprocess.run([FFMPEG, "-hide_banner", "-encoders"], capture_output=True, text=True, timeout=30).stdout
    if "libx264" not in encoders:
        pytest.skip("this ffmpeg has no libx264")
    port, n = _free_port(), 50
    ff = _Ffmpeg(kitti07_images, n, ["-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-g", "10",
                                     "-x264-params", "repeat-headers=1", "-pix_fmt", "yuv420p", "-f", "mpegts",
                                     f"udp://127.0.0.1:{port}?pkt_size=1316"])
    try:
        time.sleep(1.0)  # the stream runs before the receiver joins it
        vs = VideoStream(f"udp://127.0.0.1:{port}", open_timeout=20, read_timeout=1.5, reconnect_tries=0)
        items = _read_all(vs)
        frames = [f for _, _, f, _ in items if f is not None]
        which, dist = _which_frames(kitti07_images, frames, n)
        assert np.all(dist < 8.0) and np.all(np.diff(which) > 0)
        assert which[0] >= 8 and len(which) >= 0.8 * (n - which[0])  # from a keyframe on, nearly all
    finally:
        ff.stop()


# --- timeout, reconnection, late frames --------------------------------------------------------------
def test_open_timeout_when_nothing_is_sent():
    port = _free_port()
    t0 = time.monotonic()
    with pytest.raises(DataError) as e:
        VideoStream(f"udp://127.0.0.1:{port}", open_timeout=1.5)
    assert 1.4 < time.monotonic() - t0 < 6.0
    msg = str(e.value)
    assert msg == (f"No video came from udp://127.0.0.1:{port} within 1.5 s (is the sender running, and is the "
                   "address and port right?).")


def test_refused_http_and_tcp_urls_time_out_with_one_sentence():
    port = _free_port(socket.SOCK_STREAM)
    for url in (f"http://127.0.0.1:{port}/", f"tcp://127.0.0.1:{port}"):
        t0 = time.monotonic()
        with pytest.raises(DataError, match=r"^No video came from .* within 0.6 s \(.*\)\.$"):
            VideoStream(url, open_timeout=0.6)
        assert time.monotonic() - t0 < 3.0


@needs_ffmpeg
@pytest.mark.realdata
def test_reconnection_when_ffmpeg_restarts(kitti07_images):
    port = _free_port(socket.SOCK_STREAM)
    first = _Ffmpeg(kitti07_images, 15, _mjpeg_http(port))
    second: list[_Ffmpeg] = []
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            vs = VideoStream(f"http://127.0.0.1:{port}/", open_timeout=5, read_timeout=1.0, reconnect_tries=3,
                             latest_only=False)
            items = []
            for i, t, f in vs.stream():
                items.append((i, t, f, time.monotonic()))
                if len(items) == 15 and not second:  # the sender stops after 15 frames; a new one takes over
                    first.wait(30)
                    second.append(_Ffmpeg(kitti07_images, 15, _mjpeg_http(port), start=100))
                if len(items) == 28:
                    break
        dropped = [str(w.message) for w in caught if "dropped" in str(w.message)]
        assert dropped == [f"Video source stream/http://127.0.0.1:{port}/ dropped after 15 frames; reconnecting "
                           "(up to 3 tries)."]
        assert vs.n_reconnects == 1
        idx = [i for i, _, _, _ in items]
        assert idx == list(range(28))  # the indices go on across the reconnection
        which, dist = _which_frames(kitti07_images, [f for _, _, f, _ in items[15:]], 120)
        assert np.all(dist < 8.0) and which[0] >= 100  # frames of the second sender
    finally:
        first.stop()
        for s in second:
            s.stop()


@needs_ffmpeg
@pytest.mark.realdata
def test_late_frames_are_dropped_when_the_consumer_is_slow(kitti07_images):
    port, n = _free_port(socket.SOCK_STREAM), 40
    ff = _Ffmpeg(kitti07_images, n, _mjpeg_http(port))
    try:
        vs = VideoStream(f"http://127.0.0.1:{port}/", open_timeout=20, read_timeout=1.0, reconnect_tries=0)
        items = _read_all(vs, consumer_delay=0.35)  # a consumer 3.5x slower than the camera
    finally:
        ff.stop()
    assert vs.n_dropped >= 15 and vs.n_received == len(items) + vs.n_dropped
    idx = np.array([i for i, _, _, _ in items])
    assert np.all(np.diff(idx) > 0) and np.max(np.diff(idx)) >= 3  # gaps: the frames replaced by newer ones
    age = np.array([got - t for _, t, _, got in items[1:-1]])
    # a frame that waited more than max_delay (1 s) is dropped: the latency stays bounded, it does not grow
    assert age.max() < vs.max_delay + 0.35 + 0.2 and age[-5:].max() < vs.max_delay + 0.55
    which, _ = _which_frames(kitti07_images, [f for _, _, f, _ in items], n)
    assert np.all(np.diff(which) > 0)


# --- bad input and small things ----------------------------------------------------------------------
def test_stream_urls_and_their_repair():
    assert is_stream_url("udp://127.0.0.1:5600") and is_stream_url("RTSP://cam/live") and is_stream_url("http://x/")
    assert not is_stream_url("flight.mp4") and not is_stream_url("/tmp/a.avi") and not is_stream_url("file:///a.mp4")
    # what pathlib.Path makes of a URL (a typer Path option): one slash
    assert is_stream_url(Path("udp://127.0.0.1:5600")) and _stream_url(Path("udp://127.0.0.1:5600")) == "udp://127.0.0.1:5600"
    with pytest.raises(DataError, match=r"^Video URL ftp://x/a has a scheme"):
        VideoStream("ftp://x/a")


def test_live_streams_are_not_finite_sequences():
    with pytest.raises(UsageError, match=r"^udp://127.0.0.1:5600 is a live stream, not a finite sequence"):
        open_source(SourceSpec("video", path="udp://127.0.0.1:5600"), stream=False)
    with pytest.raises(UsageError, match="is a live stream"):
        open_sequences([SourceSpec("video", path="http://127.0.0.1:8080/")])


def test_camera_mode_and_missing_camera():
    with pytest.raises(DataError, match="Camera 97 cannot be opened"):
        CameraStream(97, width=1280, height=720, fps=30)
    with pytest.raises(DataError, match="Camera width must be positive"):
        CameraStream(0, width=0)
    with pytest.raises(DataError, match="Camera 97 cannot be opened"):
        open_source(SourceSpec("camera", index=97, width=640, height=480, fps=30.0), stream=True)
