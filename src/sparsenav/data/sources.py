"""Open the data sources named on the command line (``SourceSpec``) as sequences or streams.

``open_source(spec)`` returns a ``Sequence`` for kitti, asl, tum, images, video,
synthetic (``SyntheticFlight`` with the spec's ``flight``, ``scene``, ``altitude`` and
``camera_tilt_deg``) and rosbag, and a ``StreamSource`` for camera (and for video with ``stream=True``). A
spec's frame range is applied with ``Sequence.select`` (out of range -> ``UsageError``);
for a video stream the range skips the frames before A and stops at B.

Heights and attitude (``data.measurements``): ``camera_height`` or ``heights_file`` set the
camera's height above the ground of every frame (over the source's own, e.g. KITTI's 1.65 m),
``attitude_file`` the body attitude, ``camera_tilt_deg`` the camera's mount (a synthetic flight
renders with it); a live source takes only a constant ``camera_height``
(``heights_constant``); ``height_topic`` reads a rosbag's rangefinder.

A video whose path is a network stream URL (``sparsenav.data.video.is_stream_url``: udp://,
rtsp://, http://, tcp://, ...) is always a live ``VideoStream``; a command that needs a finite
sequence (``stream=False``, ``open_sequences``) refuses it with a ``UsageError``. A camera's
``width``, ``height`` and ``fps`` are the capture mode asked of it (``CameraStream``).

``require_ground_truth(seq)`` returns the poses or raises a ``DataError`` that says why
there are none (e.g. which frames the ground truth misses and which ``--frames`` range
is covered).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from sparsenav.data.base import CameraModel, Sequence, StreamSource, reversed_range_message
from sparsenav.errors import DataError, UsageError

__all__ = ["SourceSpec", "open_source", "open_sequences", "require_ground_truth", "RangeStream"]


@dataclass
class SourceSpec:
    """One data source: what a command line names and ``open_source`` opens; JSON-able via ``as_dict``."""

    kind: str  # kitti | asl | tum | images | video | camera | synthetic | rosbag
    path: str | None = None
    sequence: str | None = None
    frames: tuple[int | None, int | None] = (None, None)
    poses: str | None = None
    calib: str | None = None
    length: int = 300
    seed: int = 0
    index: int | None = None
    topic: str | None = None  # rosbag: the image topic; camera_info_topic, gt_topic: see data/rosbag.py
    camera_info_topic: str | None = None
    gt_topic: str | None = None
    width: int | None = None  # camera: the capture mode asked (CAP_PROP_FRAME_WIDTH / _HEIGHT / CAP_PROP_FPS)
    height: int | None = None
    fps: float | None = None
    # synthetic: the flight ("street" | "drone"), the scene (None: the flight's; "street" | "field"), the
    # altitude in metres (None: the flight's default) and the camera's downward tilt in degrees
    flight: str = "street"
    scene: str | None = None
    altitude: float | None = None
    camera_tilt_deg: float = 0.0
    # any source: its camera height (constant metres, or a per-frame heights file), a per-frame attitude
    # file (``data.measurements``); rosbag: a sensor_msgs/Range topic of a downward rangefinder
    camera_height: float | None = None
    heights_file: str | None = None
    attitude_file: str | None = None
    height_topic: str | None = None

    def __post_init__(self) -> None:
        self.frames = tuple(self.frames)  # a list after a JSON round trip

    def as_dict(self) -> dict:
        """Plain dict (frames as a list), e.g. to send to a worker process."""
        d = dataclasses.asdict(self)
        d["frames"] = list(self.frames)
        return d

    @property
    def label(self) -> str:
        a, b = self.frames
        rng = "" if (a, b) == (None, None) else f"[{'' if a is None else a}:{'' if b is None else b}]"
        if self.kind == "kitti":
            return f"kitti/{self.sequence}{rng}"
        if self.kind == "synthetic":
            return f"synthetic(seed={self.seed},n={self.length}{''.join(',' + t for t in self._synthetic_tags())}){rng}"
        if self.kind == "camera":
            return f"camera{self.index}"
        if self.kind == "rosbag":
            return f"rosbag:{self.path}{':' + self.topic if self.topic else ''}{rng}"
        return f"{self.kind}:{self.path}{rng}"

    def _synthetic_tags(self) -> list[str]:
        """The tags ``SyntheticFlight.name`` carries: a drone, a scene other than the flight's, the
        altitude, the tilt (none for the classic street flight)."""
        tags = []
        if self.flight != "street":
            tags.append(self.flight)
        if self.scene is not None and self.scene != {"street": "street", "drone": "field"}.get(self.flight):
            tags.append(self.scene)
        if self.altitude is not None:
            tags.append(f"alt={float(self.altitude):g}")
        if self.camera_tilt_deg:
            tags.append(f"tilt={float(self.camera_tilt_deg):g}")
        return tags


class RangeStream(StreamSource):
    """Frames ``start:stop`` of another stream (indices kept as in the source)."""

    def __init__(self, inner: StreamSource, start: int | None, stop: int | None) -> None:
        self.inner = inner
        self.start = start or 0
        self.stop = stop
        self.name = inner.name + f"[{self.start}:{'' if stop is None else stop}]"
        self.camera: CameraModel | None = inner.camera
        self.rate_hz = inner.rate_hz

    def stream(self) -> Iterator[tuple[int, float, np.ndarray | None]]:
        gen = self.inner.stream()
        try:
            for i, t, f in gen:
                if self.stop is not None and i >= self.stop:
                    break
                if i >= self.start:
                    yield i, t, f
        finally:
            gen.close()

    def close(self) -> None:
        self.inner.close()


def _apply_range(seq: Sequence, frames: tuple[int | None, int | None]) -> Sequence:
    a, b = frames
    if (a, b) == (None, None):
        return seq
    return seq.select(a, b)


def open_source(spec: SourceSpec, stream: bool = False) -> Sequence | StreamSource:
    """Open one source (see the module docstring), with the heights and attitude the spec gives
    (``data.measurements.apply_measurements``)."""
    from sparsenav.data.measurements import apply_measurements

    src = _open(spec, stream)
    if isinstance(src, StreamSource):
        if spec.heights_file is not None or spec.attitude_file is not None:
            src.close()
            raise UsageError(f"{spec.label} is a live source: a heights or attitude file needs a finite sequence "
                             "(for a live stream: --camera-height METRES, or --height-from mavlink).")
        if spec.camera_tilt_deg:
            src.camera_tilt = math.radians(float(spec.camera_tilt_deg))
        if spec.camera_height is not None:
            from sparsenav.data.measurements import camera_height_value

            src.heights_constant = camera_height_value(spec.camera_height)
            src.height_source = f"--camera-height {src.heights_constant:g} m"
        return src
    return apply_measurements(src, spec)


def _open(spec: SourceSpec, stream: bool) -> Sequence | StreamSource:
    kind = spec.kind
    calib = getattr(spec, "calib", None)
    frames = tuple(getattr(spec, "frames", None) or (None, None))
    if kind == "kitti":
        from sparsenav.data.kitti import KittiSequence

        if spec.path is None or spec.sequence is None:
            raise UsageError("A KITTI source needs a root folder and a sequence number.")
        seq: Sequence = KittiSequence(spec.path, spec.sequence)
    elif kind == "asl":
        from sparsenav.data.asl import AslSequence

        seq = AslSequence(_need_path(spec))
    elif kind == "tum":
        from sparsenav.data.tum_rgbd import TumRgbdSequence

        seq = TumRgbdSequence(_need_path(spec), calib=calib)
    elif kind == "images":
        from sparsenav.data.folder import ImageFolderSequence

        seq = ImageFolderSequence(_need_path(spec), poses=getattr(spec, "poses", None), calib=calib)
    elif kind == "video":
        from sparsenav.data.video import VideoSequence, VideoStream, is_stream_url

        live = is_stream_url(_need_path(spec))
        if live and not stream:
            raise UsageError(f"{spec.path} is a live stream, not a finite sequence; this command needs a video file.")
        if stream:
            vs = VideoStream(_need_path(spec), calib=calib)
            a, b = frames
            if a is not None and b is not None and a >= b:
                raise UsageError(reversed_range_message(f"{a}:{b}", a, b))
            return vs if (a, b) == (None, None) else RangeStream(vs, a, b)
        seq = VideoSequence(_need_path(spec), calib=calib)
    elif kind == "camera":
        from sparsenav.data.video import CameraStream

        if frames != (None, None):
            raise UsageError("--frames does not apply to a live camera.")
        index = getattr(spec, "index", None)
        if index is None:
            raise UsageError("A camera source needs a device index.")
        return CameraStream(index, calib=calib, width=getattr(spec, "width", None), height=getattr(spec, "height", None),
                            fps=getattr(spec, "fps", None))
    elif kind == "rosbag":
        from sparsenav.data.rosbag import RosbagSequence

        seq = RosbagSequence(_need_path(spec), spec.topic, camera_info_topic=spec.camera_info_topic, calib=calib,
                             gt_topic=spec.gt_topic, poses=spec.poses, height_topic=spec.height_topic)
    elif kind == "synthetic":
        try:
            from sparsenav.data.synthetic import SyntheticFlight
        except ModuleNotFoundError as e:  # pragma: no cover - only while the module is missing
            if e.name != "sparsenav.data.synthetic":
                raise
            raise UsageError("The synthetic flight is not available in this installation.") from None
        seq = SyntheticFlight(length=getattr(spec, "length", 300), seed=getattr(spec, "seed", 0),
                              flight=getattr(spec, "flight", "street") or "street", scene=getattr(spec, "scene", None),
                              altitude=getattr(spec, "altitude", None),
                              camera_tilt_deg=float(getattr(spec, "camera_tilt_deg", 0.0) or 0.0))
    else:
        raise UsageError(f"Unknown source kind {kind!r}.")
    return _apply_range(seq, frames)


def _need_path(spec: SourceSpec) -> str:
    if not spec.path:
        raise UsageError(f"A {spec.kind} source needs a path.")
    return spec.path


def open_sequences(specs: Iterable[SourceSpec]) -> list[Sequence]:
    """Open finite sequences (frame ranges applied); a live camera is a ``UsageError``."""
    out = []
    for spec in specs:
        if spec.kind == "camera":
            raise UsageError("A live camera (--camera) is not a finite sequence; this command needs one.")
        if spec.kind == "video" and spec.path:
            from sparsenav.data.video import is_stream_url

            if is_stream_url(spec.path):
                raise UsageError(f"{spec.path} is a live stream, not a finite sequence; this command needs a video file.")
        src = open_source(spec)
        assert isinstance(src, Sequence)
        out.append(src)
    return out


def require_ground_truth(seq: Sequence) -> np.ndarray:
    """``seq.poses``, or a ``DataError`` explaining why the sequence has none."""
    if seq.poses is not None:
        return np.asarray(seq.poses)
    note = getattr(seq, "ground_truth_note", None)
    raise DataError(f"{seq.name} has no ground truth" + (f": {note}." if note else "."))
