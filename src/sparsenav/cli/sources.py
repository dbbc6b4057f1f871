"""The data-source options of the command line: one model, declared once, parsed once.

``SourceOptions`` holds every source option a command can take (``--kitti ROOT --sequence NN``,
``--asl``, ``--tum``, ``--images``, ``--rosbag``, ``--video``, ``--camera``, ``--synthetic`` and
their companions); ``SourceOptions.specs()`` validates the combination and turns it into the
``data.sources.SourceSpec`` list the library opens.

A command declares a parameter ``sources: SourceOptions`` and the decorator
:func:`source_options` puts the typer options in its place (all of them, or all but
``exclude``), so that every command spells, documents and checks its sources the same way::

    @app.command("baseline")
    @friendly_errors
    @source_options(exclude=("camera", "camera_mode"))
    def baseline_cmd(out: Path, sources: SourceOptions, ...) -> None:
        specs = sources.specs()
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from pydantic import BaseModel, ConfigDict

from sparsenav.data.base import parse_frame_range, split_bracket_range
from sparsenav.data.sources import SourceSpec
from sparsenav.errors import UsageError

__all__ = ["SourceOptions", "source_options", "SOURCE_OPTIONS", "KittiOpt"]


class SourceOptions(BaseModel):
    """The source options given on the command line (see the module docstring)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kitti: Optional[Path] = None
    sequence: Optional[list[str]] = None
    asl: Optional[list[str]] = None
    tum: Optional[list[str]] = None
    images: Optional[list[str]] = None
    poses: Optional[Path] = None
    calib: Optional[Path] = None
    video: Optional[str] = None
    camera: Optional[int] = None
    camera_mode: Optional[str] = None
    synthetic: bool = False
    length: int = 300
    seed: int = 0
    frames: Optional[str] = None
    rosbag: Optional[list[str]] = None
    topic: Optional[str] = None
    camera_info_topic: Optional[str] = None
    gt_topic: Optional[str] = None
    height_topic: Optional[str] = None
    altitude: Optional[float] = None
    flight: Optional[str] = None
    scene: Optional[str] = None
    camera_height: Optional[float] = None
    heights: Optional[Path] = None
    attitude: Optional[Path] = None
    camera_tilt: Optional[float] = None

    def specs(self, *, allow_many: bool = False, allow_stream: bool = False) -> list[SourceSpec]:
        """The sources named, in order; a combination that makes no sense is a ``UsageError``."""
        frames = self.frames
        specs: list[SourceSpec] = []
        if self.sequence and self.kitti is None:
            raise UsageError("--sequence needs --kitti ROOT.")
        if self.kitti is not None:
            if not self.sequence:
                raise UsageError("--kitti needs at least one --sequence NN.")
            for s in self.sequence:
                v, fr = _with_range(s, frames)
                specs.append(SourceSpec("kitti", path=str(self.kitti), sequence=v, frames=fr))
        poses, calib = self.poses, self.calib
        for kind, values in (("asl", self.asl), ("tum", self.tum), ("images", self.images)):
            for s in values or []:
                v, fr = _with_range(s, frames)
                specs.append(SourceSpec(kind, path=v, frames=fr,
                                        poses=str(poses) if (kind == "images" and poses) else None,
                                        calib=str(calib) if (kind in ("images", "tum") and calib) else None))
        for s in self.rosbag or []:
            v, fr = _with_range(s, frames)
            specs.append(SourceSpec("rosbag", path=v, frames=fr, topic=self.topic, camera_info_topic=self.camera_info_topic,
                                    gt_topic=self.gt_topic, poses=str(poses) if poses else None,
                                    calib=str(calib) if calib else None))
        for flag, value in (("--topic", self.topic), ("--camera-info-topic", self.camera_info_topic),
                            ("--gt-topic", self.gt_topic)):
            if value is not None and not self.rosbag:
                raise UsageError(f"{flag} applies to --rosbag only.")
        if self.video is not None:
            specs.append(SourceSpec("video", path=str(self.video), frames=parse_frame_range(frames),
                                    calib=str(calib) if calib else None))
        if self.camera_mode is not None and self.camera is None:
            raise UsageError("--camera-mode applies to --camera only.")
        if self.camera is not None:
            if frames is not None:
                raise UsageError("--frames does not apply to a live camera.")
            w, h, fps = _camera_mode(self.camera_mode)
            specs.append(SourceSpec("camera", index=self.camera, calib=str(calib) if calib else None, width=w, height=h,
                                    fps=fps))
        if self.synthetic:
            specs.append(SourceSpec("synthetic", length=self.length, seed=self.seed, frames=parse_frame_range(frames)))
        if poses is not None and not self.images and not self.rosbag:
            raise UsageError("--poses applies to --images and --rosbag only.")
        if self.height_topic is not None and not self.rosbag:
            raise UsageError("--height-topic applies to --rosbag only.")
        for flag, value in (("--altitude", self.altitude), ("--flight", self.flight), ("--scene", self.scene)):
            if value is not None and not self.synthetic:
                raise UsageError(f"{flag} applies to --synthetic only.")
        if self.flight is not None and self.flight not in ("street", "drone"):
            raise UsageError(f"--flight must be street or drone, not {self.flight!r}.")
        if self.scene is not None and self.scene not in ("street", "field"):
            raise UsageError(f"--scene must be street or field, not {self.scene!r}.")
        if self.altitude is not None and not (self.altitude > 0):
            raise UsageError(f"--altitude must be a positive number of metres, got {self.altitude:g}.")
        if not specs:
            raise UsageError(
                "No data source given: use --kitti ROOT --sequence NN, --asl DIR, --tum DIR, "
                "--images DIR, --rosbag BAG, --video FILE, --camera INDEX or --synthetic."
            )
        measured = {"camera_height": self.camera_height, "heights_file": None if self.heights is None else str(self.heights),
                    "attitude_file": None if self.attitude is None else str(self.attitude), "height_topic": self.height_topic}
        for sp in specs:
            for k, v in measured.items():
                setattr(sp, k, v)
            if self.camera_tilt is not None:
                sp.camera_tilt_deg = float(self.camera_tilt)
            if sp.kind == "synthetic":
                sp.flight = self.flight or "street"
                sp.scene, sp.altitude = self.scene, self.altitude
        if len(specs) > 1 and not allow_many:
            raise UsageError("This command takes one data source; several were given.")
        if not allow_stream and any(s.kind == "camera" for s in specs):
            raise UsageError("This command needs a finite sequence; a live camera (--camera) is accepted by 'run' only.")
        return specs


def _camera_mode(text: str | None) -> tuple[int | None, int | None, float | None]:
    """``"640x480@30"`` -> (640, 480, 30.0); ``"640x480"`` -> (640, 480, None); None -> all None."""
    if text is None:
        return None, None, None
    import re

    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*(?:@\s*(\d+(?:\.\d*)?)\s*)?", text)
    if not m or int(m.group(1)) < 16 or int(m.group(2)) < 16 or (m.group(3) is not None and float(m.group(3)) <= 0):
        raise UsageError(f"--camera-mode takes WIDTHxHEIGHT or WIDTHxHEIGHT@FPS (e.g. 640x480@30), got {text!r}.")
    return int(m.group(1)), int(m.group(2)), None if m.group(3) is None else float(m.group(3))


def _with_range(value: str, frames: str | None) -> tuple[str, tuple[int | None, int | None]]:
    v, r = split_bracket_range(value)
    if r is not None and frames is not None:
        raise UsageError(f"Source {value!r} carries its own frame range; do not combine it with --frames.")
    return v, parse_frame_range(r if r is not None else frames)


#: the typer declaration of each field of ``SourceOptions``: (annotation, default)
SOURCE_OPTIONS: dict[str, tuple[Any, Any]] = {
    "kitti": (Annotated[Optional[Path], typer.Option("--kitti", help="KITTI odometry root (holds sequences/ and poses/).")], None),
    "sequence": (Annotated[Optional[list[str]], typer.Option(
        "--sequence", help="KITTI sequence number, optionally with a range: 07 or '07\\[0:80]' (repeatable).")], None),
    "asl": (Annotated[Optional[list[str]], typer.Option("--asl", help="EuRoC / TUM-VI folder (holds mav0/), optionally 'DIR\\[a:b]'.")], None),
    "tum": (Annotated[Optional[list[str]], typer.Option("--tum", help="TUM RGB-D folder (rgb.txt, groundtruth.txt).")], None),
    "images": (Annotated[Optional[list[str]], typer.Option("--images", help="Folder of images (sorted by name).")], None),
    "poses": (Annotated[Optional[Path], typer.Option("--poses", help="Pose file for --images or --rosbag (KITTI or TUM format).")], None),
    "calib": (Annotated[Optional[Path], typer.Option(
        "--calib", help="Calibration for --images/--tum/--video/--rosbag (KITTI calib.txt or YAML).")], None),
    "video": (Annotated[Optional[str], typer.Option(
        "--video", metavar="FILE|URL", help="Video file (no ground truth), or a live stream URL for 'run' (udp://, rtsp://, "
        "http:// MJPEG, tcp://; docs/runtime.md says which encodings work).")], None),
    "camera": (Annotated[Optional[int], typer.Option("--camera", help="Live camera index (OpenCV).")], None),
    "camera_mode": (Annotated[Optional[str], typer.Option(
        "--camera-mode", metavar="WxH[@FPS]", help="Capture mode asked of --camera, e.g. 640x480@30.")], None),
    "synthetic": (Annotated[bool, typer.Option("--synthetic", help="Built-in synthetic flight with exact ground truth.")], False),
    "length": (Annotated[int, typer.Option("--length", help="Frames of the synthetic flight.")], 300),
    "seed": (Annotated[int, typer.Option("--seed", help="Seed of the synthetic flight.")], 0),
    "frames": (Annotated[Optional[str], typer.Option("--frames", help="Frame range A:B applied to every source.")], None),
    "rosbag": (Annotated[Optional[list[str]], typer.Option(
        "--rosbag", help="ROS bag: a ROS 1 .bag file or a ROS 2 bag folder, optionally 'BAG\\[a:b]'.")], None),
    "topic": (Annotated[Optional[str], typer.Option(
        "--topic", help="Image topic of --rosbag, e.g. /cam0/image_raw (default: its only image topic).")], None),
    "camera_info_topic": (Annotated[Optional[str], typer.Option(
        "--camera-info-topic", help="CameraInfo topic of --rosbag (default: the image topic's sibling .../camera_info).")], None),
    "gt_topic": (Annotated[Optional[str], typer.Option(
        "--gt-topic", help="Ground-truth pose topic of --rosbag (PoseStamped, TransformStamped or Odometry; "
        "taken as the camera's pose).")], None),
    "height_topic": (Annotated[Optional[str], typer.Option(
        "--height-topic", help="sensor_msgs/Range topic of --rosbag: a downward rangefinder's camera heights.")], None),
    "altitude": (Annotated[Optional[float], typer.Option(
        "--altitude", metavar="METRES", help="--synthetic: the camera's height above the ground (street flight: "
        "constant; drone flight: its take-off height).")], None),
    "flight": (Annotated[Optional[str], typer.Option(
        "--flight", help="--synthetic: street (level, constant height; the default) or drone (climbs, descents, "
        "hovering, pitch and roll with the acceleration, over open ground).")], None),
    "scene": (Annotated[Optional[str], typer.Option(
        "--scene", help="--synthetic: street (walls) or field (open ground with sparse objects); default: the flight's.")], None),
    "camera_height": (Annotated[Optional[float], typer.Option(
        "--camera-height", metavar="METRES", help="The camera's height above the ground, every frame (the scale of the "
        "motion; over the source's own, e.g. KITTI's 1.65 m).")], None),
    "heights": (Annotated[Optional[Path], typer.Option(
        "--heights", metavar="FILE", help="Per-frame camera heights: lines 'frame height_m' or 'timestamp height_m' "
        "(frame numbers of the source; timestamps matched to the frames').")], None),
    "attitude": (Annotated[Optional[Path], typer.Option(
        "--attitude", metavar="FILE", help="Per-frame body attitude: lines 'timestamp roll pitch yaw' in radians, "
        "interpolated at the frame times.")], None),
    "camera_tilt": (Annotated[Optional[float], typer.Option(
        "--camera-tilt", metavar="DEG", help="The camera's downward tilt from the body's forward axis (with --attitude; "
        "--synthetic renders it).")], None),
}
assert set(SOURCE_OPTIONS) == set(SourceOptions.model_fields), "every source option is declared once"


def source_options(*, exclude: tuple[str, ...] = ()) -> Callable[[Callable], Callable]:
    """Decorator: the command's ``sources: SourceOptions`` parameter becomes the typer source options
    (all but ``exclude``, which keep their defaults), collected into one ``SourceOptions``."""
    unknown = set(exclude) - set(SOURCE_OPTIONS)
    if unknown:
        raise ValueError(f"unknown source options {sorted(unknown)}")
    names = [n for n in SOURCE_OPTIONS if n not in exclude]

    def decorate(fn: Callable) -> Callable:
        sig = inspect.signature(fn)
        if "sources" not in sig.parameters:
            raise TypeError(f"{fn.__name__} has no 'sources' parameter")
        params = []
        for p in sig.parameters.values():
            if p.name == "sources":
                params += [inspect.Parameter(n, inspect.Parameter.KEYWORD_ONLY, default=SOURCE_OPTIONS[n][1],
                                             annotation=SOURCE_OPTIONS[n][0]) for n in names]
            else:
                params.append(p.replace(kind=inspect.Parameter.KEYWORD_ONLY))

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            given = {n: kwargs.pop(n) for n in names if n in kwargs}
            return fn(*args, sources=SourceOptions(**given), **kwargs)

        wrapper.__signature__ = sig.replace(parameters=params)  # type: ignore[attr-defined]
        # evaluated once here (the command's own annotations are strings under ``from __future__ import
        # annotations``): every reader (typer, the help's flag rendering) then sees the same option objects
        hints = typing.get_type_hints(fn, include_extras=True)
        annotations = {k: hints.get(k, v) for k, v in fn.__annotations__.items() if k != "sources"}
        annotations.update({n: SOURCE_OPTIONS[n][0] for n in names})
        wrapper.__annotations__ = annotations
        return wrapper

    return decorate


#: ``--kitti ROOT`` alone, for commands that pick their own sequences (the benchmarks)
KittiOpt = SOURCE_OPTIONS["kitti"][0]
