"""Command ``bench pipeline``: per-frame latency, frames/s and peak memory of the navigation pipeline."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from sparsenav.cli.common import bench_app, check_outputs, eprint, friendly_errors
from sparsenav.cli.sources import KittiOpt
from sparsenav.errors import UsageError


@bench_app.command("pipeline", help=(
    "Per-frame latency and frames/s on one thread of the default model (motion features), the corrector "
    "with each partner (flow odometry, ORB-100) and the paper's configuration, ORB-100's per-frame time and "
    "the peak memory while streaming.\n\n"
    "Example: sparsenav bench pipeline --kitti ../shared/data/kitti --json runs/bench_pipeline.json"))
@friendly_errors
def bench_pipeline_cmd(
    model: Annotated[Optional[Path], typer.Option("--model", help="Standalone model file (default: train one with the default configuration).")] = None,
    corrector_model: Annotated[Optional[Path], typer.Option("--corrector-model", help="Corrector model with the ORB-100 partner (default: train one).")] = None,
    flow_corrector_model: Annotated[Optional[Path], typer.Option("--flow-corrector-model", help="Corrector model with the flow partner (default: train one).")] = None,
    paper_model: Annotated[Optional[Path], typer.Option("--paper-model", help="Model of the paper's configuration (default: train one with --preset paper).")] = None,
    skip_paper: Annotated[bool, typer.Option("--skip-paper", help="Do not time the paper's configuration.")] = False,
    kitti: KittiOpt = None,
    sequence: Annotated[str, typer.Option("--sequence", help="KITTI sequence to stream.")] = "07",
    synthetic: Annotated[bool, typer.Option("--synthetic", help="Stream a synthetic flight instead of KITTI.")] = False,
    frames: Annotated[int, typer.Option("--frames", help="Frames to stream per mode.")] = 150,
    json_path: Annotated[Optional[Path], typer.Option("--json", help="Write the results as JSON here.")] = None,
    orb_estimator: Annotated[str, typer.Option("--orb-estimator", help="Essential-matrix estimator of ORB-100 in the models the benchmark trains: ransac (default), usac or magsac; given models keep theirs. Every estimator's ORB time is measured either way.")] = "ransac",
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress messages on stderr.")] = True,
) -> None:
    from sparsenav.baseline.orb import ESTIMATORS
    from sparsenav.bench.pipeline import bench_pipeline, default_source, format_results
    from sparsenav.io.atomic import atomic_write_json

    check_outputs(files=[("--json", json_path)])
    if frames < 2:
        raise UsageError("--frames must be at least 2.")
    if orb_estimator not in ESTIMATORS:
        raise UsageError(f"--orb-estimator must be one of {', '.join(ESTIMATORS)}, got {orb_estimator!r}.")
    for p in (model, corrector_model, flow_corrector_model, paper_model):
        if p is not None and not p.is_file():
            raise UsageError(f"Model file {p} does not exist.")
    if synthetic:
        source = {"kind": "synthetic", "length": max(frames, 60), "seed": 0, "frames": [None, None]}
    elif kitti is not None:
        source = {"kind": "kitti", "path": str(kitti), "sequence": sequence, "frames": [None, None]}
    else:
        source = default_source()
    from sparsenav.bench.pipeline import MODES

    modes = tuple(m for m in MODES if not (skip_paper and m == "paper"))
    res = bench_pipeline(model=model, corrector_model=corrector_model, flow_corrector_model=flow_corrector_model,
                         paper_model=paper_model, source=source, frames=frames, progress=progress,
                         orb_estimator=orb_estimator, modes=modes)
    typer.echo(format_results(res))
    if json_path is not None:
        atomic_write_json(json_path, res)
        eprint(f"results written to {json_path}")
