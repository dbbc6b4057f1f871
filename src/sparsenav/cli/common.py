"""Shared CLI pieces: the typer apps, source options, config options, error handling.

Every command module imports ``app`` (or ``bench_app``) from here and registers its
commands; ``sparsenav.cli.main`` imports the modules and runs the app. Errors derived
from ``SparsenavError`` are printed as one sentence with their exit code, no traceback.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path
from typing import Annotated, Any, Callable, Optional

import typer

from sparsenav.config import RootConfig, load_config
from sparsenav.data.base import parse_frame_range, split_bracket_range
from sparsenav.data.sources import SourceSpec
from sparsenav.errors import SparsenavError, UsageError

app = typer.Typer(
    name="sparsenav",
    help="Trainable visual navigation for compact drones (convolutional sparse coding + OI-ELM + "
    "information-extreme turn classifier), with an ORB baseline and KITTI evaluation.\n\n"
    "Example: sparsenav baseline --kitti ../shared/data/kitti --sequence 07 --out runs/orb07",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = typer.Typer(help="Speed and memory benchmarks (results go to BENCHMARKS.md).", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


def friendly_errors(fn: Callable) -> Callable:
    """Turn library errors into one line on stderr and an exit code."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except SparsenavError as e:
            typer.secho(f"error: {e}", err=True, fg=typer.colors.RED)
            raise typer.Exit(e.exit_code) from None
        except FileNotFoundError as e:
            typer.secho(f"error: file not found: {e.filename or e}.", err=True, fg=typer.colors.RED)
            raise typer.Exit(1) from None
        except KeyboardInterrupt:
            typer.secho("interrupted.", err=True)
            raise typer.Exit(130) from None

    return wrapper


# --- configuration options -----------------------------------------------------------
ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="YAML configuration file.")]
SetOpt = Annotated[
    Optional[list[str]],
    typer.Option("--set", help="Override a config value, e.g. --set extractor.gscng.nu=0.8 (repeatable)."),
]


def make_config(config: Path | None, sets: list[str] | None) -> RootConfig:
    return load_config(config, sets or [])


# --- source options --------------------------------------------------------------------
KittiOpt = Annotated[Optional[Path], typer.Option("--kitti", help="KITTI odometry root (holds sequences/ and poses/).")]
SequenceOpt = Annotated[
    Optional[list[str]],
    typer.Option("--sequence", help="KITTI sequence number, optionally with a range: 07 or '07\\[0:80]' (repeatable)."),
]
AslOpt = Annotated[Optional[list[str]], typer.Option("--asl", help="EuRoC / TUM-VI folder (holds mav0/), optionally 'DIR\\[a:b]'.")]
TumOpt = Annotated[Optional[list[str]], typer.Option("--tum", help="TUM RGB-D folder (rgb.txt, groundtruth.txt).")]
ImagesOpt = Annotated[Optional[list[str]], typer.Option("--images", help="Folder of images (sorted by name).")]
PosesOpt = Annotated[Optional[Path], typer.Option("--poses", help="Pose file for --images or --rosbag (KITTI or TUM format).")]
CalibOpt = Annotated[Optional[Path], typer.Option("--calib", help="Calibration for --images/--tum/--video/--rosbag (KITTI calib.txt or YAML).")]
VideoOpt = Annotated[Optional[Path], typer.Option("--video", help="Video file (no ground truth).")]
CameraOpt = Annotated[Optional[int], typer.Option("--camera", help="Live camera index (OpenCV).")]
SyntheticOpt = Annotated[bool, typer.Option("--synthetic", help="Built-in synthetic flight with exact ground truth.")]
LengthOpt = Annotated[int, typer.Option("--length", help="Frames of the synthetic flight.")]
SeedOpt = Annotated[int, typer.Option("--seed", help="Seed of the synthetic flight.")]
RosbagOpt = Annotated[Optional[list[str]], typer.Option(
    "--rosbag", help="ROS bag: a ROS 1 .bag file or a ROS 2 bag folder, optionally 'BAG\\[a:b]'.")]
TopicOpt = Annotated[Optional[str], typer.Option(
    "--topic", help="Image topic of --rosbag, e.g. /cam0/image_raw (default: its only image topic).")]
CameraInfoTopicOpt = Annotated[Optional[str], typer.Option(
    "--camera-info-topic", help="CameraInfo topic of --rosbag (default: the image topic's sibling .../camera_info).")]
GtTopicOpt = Annotated[Optional[str], typer.Option(
    "--gt-topic", help="Ground-truth pose topic of --rosbag (PoseStamped, TransformStamped or Odometry; "
    "taken as the camera's pose).")]
FramesOpt = Annotated[Optional[str], typer.Option("--frames", help="Frame range A:B applied to every source.")]


def _with_range(value: str, frames: str | None) -> tuple[str, tuple[int | None, int | None]]:
    v, r = split_bracket_range(value)
    if r is not None and frames is not None:
        raise UsageError(f"Source {value!r} carries its own frame range; do not combine it with --frames.")
    return v, parse_frame_range(r if r is not None else frames)


def parse_sources(
    *,
    kitti: Path | None = None,
    sequence: list[str] | None = None,
    asl: list[str] | None = None,
    tum: list[str] | None = None,
    images: list[str] | None = None,
    poses: Path | None = None,
    calib: Path | None = None,
    video: Path | None = None,
    camera: int | None = None,
    synthetic: bool = False,
    length: int = 300,
    seed: int = 0,
    frames: str | None = None,
    rosbag: list[str] | None = None,
    topic: str | None = None,
    camera_info_topic: str | None = None,
    gt_topic: str | None = None,
    allow_many: bool = False,
    allow_stream: bool = False,
) -> list[SourceSpec]:
    """The sources named on the command line, in order; validates the combination."""
    specs: list[SourceSpec] = []
    if sequence and kitti is None:
        raise UsageError("--sequence needs --kitti ROOT.")
    if kitti is not None:
        if not sequence:
            raise UsageError("--kitti needs at least one --sequence NN.")
        for s in sequence:
            v, fr = _with_range(s, frames)
            specs.append(SourceSpec("kitti", path=str(kitti), sequence=v, frames=fr))
    for kind, values in (("asl", asl), ("tum", tum), ("images", images)):
        for s in values or []:
            v, fr = _with_range(s, frames)
            specs.append(SourceSpec(kind, path=v, frames=fr,
                                    poses=str(poses) if (kind == "images" and poses) else None,
                                    calib=str(calib) if (kind in ("images", "tum") and calib) else None))
    for s in rosbag or []:
        v, fr = _with_range(s, frames)
        specs.append(SourceSpec("rosbag", path=v, frames=fr, topic=topic, camera_info_topic=camera_info_topic,
                                gt_topic=gt_topic, poses=str(poses) if poses else None,
                                calib=str(calib) if calib else None))
    for flag, value in (("--topic", topic), ("--camera-info-topic", camera_info_topic), ("--gt-topic", gt_topic)):
        if value is not None and not rosbag:
            raise UsageError(f"{flag} applies to --rosbag only.")
    if video is not None:
        specs.append(SourceSpec("video", path=str(video), frames=parse_frame_range(frames),
                                calib=str(calib) if calib else None))
    if camera is not None:
        if frames is not None:
            raise UsageError("--frames does not apply to a live camera.")
        specs.append(SourceSpec("camera", index=camera, calib=str(calib) if calib else None))
    if synthetic:
        specs.append(SourceSpec("synthetic", length=length, seed=seed, frames=parse_frame_range(frames)))
    if poses is not None and not images and not rosbag:
        raise UsageError("--poses applies to --images and --rosbag only.")
    if not specs:
        raise UsageError(
            "No data source given: use --kitti ROOT --sequence NN, --asl DIR, --tum DIR, "
            "--images DIR, --rosbag BAG, --video FILE, --camera INDEX or --synthetic."
        )
    if len(specs) > 1 and not allow_many:
        raise UsageError("This command takes one data source; several were given.")
    if not allow_stream and any(s.kind == "camera" for s in specs):
        raise UsageError("This command needs a finite sequence; a live camera (--camera) is accepted by 'run' only.")
    return specs


def echo_table(rows: list[tuple[str, str]]) -> None:
    w = max((len(k) for k, _ in rows), default=0)
    for k, v in rows:
        typer.echo(f"  {k.ljust(w)}  {v}")


def eprint(msg: str) -> None:
    print(msg, file=sys.stderr)
