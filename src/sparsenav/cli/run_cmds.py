"""Commands ``run`` (navigate with a trained model) and ``report``.

Decisions for ``run``:

- every output location (``--out``, its files, ``--jsonl``) is checked before the model
  is loaded or a frame is read;
- a source without calibration (a video, an image folder, a camera) runs on assumed
  intrinsics (focal length 0.9 x the image width, principal point at the centre) with
  one warning that names them; in corrector mode ORB needs the real camera matrix, so
  the command refuses unless ``--assume-intrinsics`` confirms them;
- segment lengths follow the rule of every command (``evaluation.metrics.default_lengths``);
  the ground truth of the processed frames is written beside the estimate
  (``gt_poses_kitti.txt``, ``gt_poses_tum.txt``).
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Annotated, Optional

import typer

from sparsenav.cli.common import (
    LENGTHS_HELP,
    ConfigOpt,
    SetOpt,
    app,
    check_model_file,
    check_outputs,
    drift_outcome,
    eprint,
    friendly_errors,
    intrinsics_notice,
    lengths_origin,
    make_config,
)
from sparsenav.cli.sources import SourceOptions, source_options
from sparsenav.errors import UsageError

_RUN_HELP = (
    "Navigate with a trained model: per-frame JSON lines (motion, pose, turn, latency), then the "
    "trajectory, turns and (with ground truth) metrics.\n\n"
    "The main job (sparsenav demo) leaves its models in runs/demo/<protocol>/model.npz and, for the "
    "corrector, corrector_model.npz.\n\n"
    "Example: sparsenav run --model runs/demo/paper/model.npz --kitti ../shared/data/kitti "
    "--sequence '07[80:160]' --jsonl runs/run07/frames.jsonl --out runs/run07\n\n"
    "Example (corrector): sparsenav run --model runs/demo/heldout/corrector_model.npz --kitti ../shared/data/kitti "
    "--sequence '07[80:160]' --jsonl off --out runs/run07c"
)


@app.command("run", help=_RUN_HELP)
@friendly_errors
@source_options()
def run_cmd(
    model: Annotated[Path, typer.Option("--model", help="Model file written by 'sparsenav train'.")],
    out: Annotated[Path, typer.Option("--out", help="Folder for poses_kitti.txt, poses_tum.txt, gt_poses_*.txt, turns.csv, metrics.json, run.json, trajectory.png, config.yaml.")],
    sources: SourceOptions,
    mode: Annotated[Optional[str], typer.Option("--mode", help="Expected model mode: standalone or corrector (checked against the model file).")] = None,
    lengths: Annotated[Optional[str], typer.Option("--lengths", help=LENGTHS_HELP)] = None,
    jsonl: Annotated[str, typer.Option("--jsonl", help="Where the per-frame JSON lines go: '-' stdout (default), a file, or 'off'.")] = "-",
    realtime: Annotated[bool, typer.Option("--realtime", help="Pace a file at its frame rate; drop (and count) frames when processing falls behind.")] = False,
    batch: Annotated[bool, typer.Option("--batch", help="Process the whole sequence at once (prepare + predict_sequence) instead of streaming.")] = False,
    max_frames: Annotated[Optional[int], typer.Option("--max-frames", help="Stop after this many processed frames.")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bar on stderr.")] = True,
    assume_intrinsics: Annotated[bool, typer.Option("--assume-intrinsics", help="Run a corrector on a source without calibration, on the assumed intrinsics (focal length 0.9 x image width); better: --calib FILE.")] = False,
    mavlink: Annotated[Optional[str], typer.Option("--mavlink", metavar="URL", help="Send the estimate to the flight controller over MAVLink: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT or a serial device with its baud rate (/dev/ttyAMA0:921600). Per frame VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE (or ODOMETRY) and NAMED_VALUE_INT turn; HEARTBEAT once a second.")] = None,
    mavlink_message: Annotated[str, typer.Option("--mavlink-message", help="vision (VISION_POSITION_ESTIMATE + VISION_SPEED_ESTIMATE, ArduPilot) or odometry (ODOMETRY, PX4 and ArduPilot).")] = "vision",
    mavlink_system: Annotated[int, typer.Option("--mavlink-system", help="MAVLink source system id (a companion computer uses its autopilot's).")] = 1,
    mavlink_component: Annotated[int, typer.Option("--mavlink-component", help="MAVLink source component id (197: visual-inertial odometry).")] = 197,
    height_from: Annotated[str, typer.Option("--height-from", help="Where the camera height comes from: source (the source's own, --camera-height or --heights) or mavlink (DISTANCE_SENSOR from a downward rangefinder, else the altitude above home, on the --mavlink link).")] = "source",
    attitude_from: Annotated[str, typer.Option("--attitude-from", help="Where the attitude comes from: source (--attitude FILE, a synthetic flight) or mavlink (ATTITUDE on the --mavlink link).")] = "source",
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    from sparsenav.runtime.outputs import RUN_OUTPUT_FILES

    check_outputs(folders=[("--out", out)],
                  files=[("--out", out / f) for f in (*RUN_OUTPUT_FILES, "config.yaml")]
                  + [("--jsonl", None if jsonl in ("-", "off") else Path(jsonl))])
    check_model_file(model, "--model")
    cfg = make_config(config, set_)
    if mode is not None and mode not in ("standalone", "corrector"):
        raise UsageError(f"--mode must be standalone or corrector, not {mode!r}.")
    from sparsenav.evaluation.metrics import parse_lengths

    seg = parse_lengths(lengths) if lengths is not None else cfg.evaluation.lengths
    specs = sources.specs(allow_stream=True)
    spec = specs[0]
    for flag, value in (("--height-from", height_from), ("--attitude-from", attitude_from)):
        if value not in ("source", "mavlink"):
            raise UsageError(f"{flag} must be source or mavlink, not {value!r}.")
        if value == "mavlink" and mavlink is None:
            raise UsageError(f"{flag} mavlink needs the link: --mavlink URL.")
    if batch and (mavlink is not None):
        raise UsageError("--mavlink streams to a flight controller frame by frame; it cannot be combined with --batch.")
    link = _open_mavlink(mavlink, mavlink_message, mavlink_system, mavlink_component, height_from, attitude_from)
    try:
        _run(model, out, spec, cfg, seg, mode, jsonl, realtime, batch, max_frames, progress, assume_intrinsics, lengths, link)
    finally:
        if link is not None:
            link[0].link.close()


def _open_mavlink(url: str | None, message: str, system: int, component: int, height_from: str, attitude_from: str):
    """The MAVLink output (and input, for --height-from / --attitude-from mavlink), checked before any output
    is written: a malformed or unreachable address or an unknown message name is one sentence, exit 2."""
    if url is None:
        return None
    from sparsenav.runtime.mavlink import MavlinkInput, MavlinkOutput, parse_message, parse_url

    parse_url(url)
    msg = parse_message(message)
    out = MavlinkOutput(url, message=msg, source_system=system, source_component=component)
    inp = MavlinkInput(out.link) if "mavlink" in (height_from, attitude_from) else None
    return out, inp, height_from == "mavlink", attitude_from == "mavlink"


def _run(model, out, spec, cfg, seg, mode, jsonl, realtime, batch, max_frames, progress, assume_intrinsics,  # noqa: ANN001
         lengths, link) -> None:
    from sparsenav.data.sources import open_source
    from sparsenav.geometry import planar_ground_truth
    from sparsenav.io.atomic import atomic_write_text
    from sparsenav.runtime.outputs import write_run_outputs
    from sparsenav.runtime.stream import JsonLinesWriter, Navigator, navigate, run_batch, stop_on_signals
    from sparsenav.training.model import NavigationModel

    # the source first (its heights and attitude files are checked there), then the model; a video file is read
    # sequentially as a stream (undecodable frames skipped, not fatal)
    source = open_source(spec, stream=(spec.kind == "video" and not batch))
    is_stream = hasattr(source, "stream")
    try:
        if batch and (is_stream or realtime):
            raise UsageError("--batch needs a finite sequence and cannot be combined with --realtime or --camera.")
        nm = NavigationModel.load(model)
        if mode is not None and nm.mode != mode:
            raise UsageError(
                f"The model {model} was trained in {nm.mode} mode, not {mode}; train one with "
                f"'sparsenav train ... --mode {mode}' or drop --mode."
            )
        assumed = intrinsics_notice(source, refuse=(nm.mode == "corrector"), confirmed=assume_intrinsics)
    except BaseException:
        if is_stream:
            source.close()
        raise
    if assumed:
        eprint(assumed)
    live_height = link is not None and link[2]
    if not live_height and getattr(source, "heights", None) is None and getattr(source, "heights_constant", None) is None:
        eprint(f"notice: {source.name} gives no camera height (--camera-height, --heights, --height-from mavlink): the "
               f"motion is scaled by the training camera's height, {nm.reference_height_:.3g} m.")
    # a drone's planar trajectory is judged against the planar level-frame truth (geometry.planar_ground_truth)
    gt = None if is_stream else planar_ground_truth(getattr(source, "poses", None), getattr(source, "attitudes", None),
                                                    float(getattr(source, "camera_tilt", 0.0) or 0.0))
    label_cfg = getattr(getattr(nm, "config", None), "labels", None)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.yaml", cfg.to_yaml())
    extra = {"model": str(model), "source": spec.label, "realtime": bool(realtime), "batch": bool(batch)}
    t0 = time.perf_counter()
    if batch:
        traj = run_batch(source, nm, progress=progress)
        extra["wall_s"] = time.perf_counter() - t0
        metrics = write_run_outputs(out, traj, gt_poses=gt, lengths=seg, step=cfg.evaluation.step,
                                    align=cfg.evaluation.align, label_cfg=label_cfg, title=f"{spec.label}",
                                    extra=extra, lengths_origin=lengths_origin(lengths))
        _summary(out, traj, metrics)
        drift_outcome(metrics, out)
        return
    writer = None if jsonl == "off" else JsonLinesWriter(None if jsonl == "-" else jsonl)
    nav = Navigator(nm, getattr(source, "camera", None), cfg.runtime)
    interrupted = False
    try:
        with stop_on_signals() as stop, warnings.catch_warnings():
            warnings.simplefilter("always", RuntimeWarning)
            warnings.showwarning = _short_warning
            mav_out, mav_in = (link[0], link[1]) if link is not None else (None, None)
            for res in navigate(source, nav, cfg=cfg.runtime, realtime=realtime or cfg.runtime.realtime,
                                stop=stop, max_frames=max_frames, progress=progress, measurements=mav_in,
                                live_height=link is not None and link[2], live_attitude=link is not None and link[3]):
                if mav_out is not None:
                    mav_out.send_frame(res, attitude=res.attitude)  # usec and velocity from the frame's own time
                if writer is not None:
                    writer.write(res)
            interrupted = stop.is_set()
    except KeyboardInterrupt:
        interrupted = True
    finally:
        if writer is not None:
            writer.close()
        traj = nav.trajectory()
        nav.close()
        extra["wall_s"] = time.perf_counter() - t0
        extra["interrupted"] = interrupted
        if link is not None:
            extra["mavlink"] = {"output": link[0].stats(), "input": None if link[1] is None else link[1].stats()}
        for k in ("n_dropped", "n_reconnects"):
            if getattr(source, k, None) is not None:
                extra[f"source_{k}"] = int(getattr(source, k))
        metrics = write_run_outputs(out, traj, gt_poses=gt, lengths=seg, step=cfg.evaluation.step,
                                    align=cfg.evaluation.align, label_cfg=label_cfg, title=f"{spec.label}",
                                    extra=extra, lengths_origin=lengths_origin(lengths))
    _summary(out, traj, metrics, interrupted)
    if interrupted:
        raise typer.Exit(130)
    drift_outcome(metrics, out)


def _short_warning(message, category, filename, lineno, file=None, line=None) -> None:  # noqa: ANN001
    eprint(f"warning: {message}")


def _summary(out: Path, traj, metrics: dict, interrupted: bool = False) -> None:
    msg = (f"{'interrupted: ' if interrupted else ''}{len(traj)} frames processed, {traj.n_skipped} skipped, "
           f"{traj.n_dropped} dropped, {traj.ms_per_frame:.1f} ms/frame; written to {out}")
    if metrics and metrics.get("t_err_pct") is not None:
        msg += (f"; t_err {metrics['t_err_pct']:.2f} %, r_err {metrics['r_err_deg_per_100m']:.2f} deg/100 m "
                f"over {', '.join(f'{v:g}' for v in metrics['lengths_m'])} m ({metrics.get('lengths_reason', '')})")
    if metrics:
        msg += f"; ATE {metrics['ate_m']:.3f} m"
    eprint(msg)


#: the runs ``report`` reads when given none: the main job's default output folder
REPORT_DEFAULT_RUNS = Path("runs/demo")


@app.command("report", help=(
    "Write the Markdown + HTML report (summary, leave-one-sequence-out, paper Tables 1-3, Fig. 4-6 analogues) "
    "from the run folders given; only those folders and their direct subfolders are read. The HTML page "
    "embeds its figures (one file to mail or attach); the PNGs stay in OUT/figures.\n\n"
    "Example: sparsenav report --runs runs/demo --out runs/demo/report"))
@friendly_errors
def report_cmd(
    out: Annotated[Path, typer.Option("--out", help="Folder for report.md, report.html and figures/.")],
    runs: Annotated[Optional[list[Path]], typer.Option(
        "--runs", metavar="DIR", help="A run folder to read, e.g. the main job's --out (repeatable; default: runs/demo).")] = None,
    results: Annotated[Optional[Path], typer.Option("--results", hidden=True, help="Old name of --runs.")] = None,
) -> None:
    check_outputs(folders=[("--out", out)])  # before any run is read
    from sparsenav.report import build_report, load_runs

    given = list(runs or []) + ([results] if results is not None else [])
    if not given:
        if not REPORT_DEFAULT_RUNS.is_dir():
            raise UsageError(f"No --runs given and the main job's folder {REPORT_DEFAULT_RUNS} does not exist here; "
                             "name the run folders to report on with --runs DIR (repeatable).")
        given = [REPORT_DEFAULT_RUNS]
    for r in given:
        if not r.exists():
            raise UsageError(f"--runs {r}: no such folder.")
        if not r.is_dir():
            raise UsageError(f"--runs {r} is a file, not a run folder.")
    for run in load_runs(given, exclude=out):
        eprint(f"{'warning: ' if run.empty else ''}run {run.path}: {run.contents()}")
    md, html = build_report(given, out)
    eprint(f"report written: {md} and {html} (from {len(given)} run{'s' if len(given) != 1 else ''})")
