"""``sparsenav bench extractor``: speed and memory of the convolutional sparse-coding extractor."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from sparsenav.cli.common import bench_app, check_outputs, echo_table, friendly_errors


@bench_app.command("extractor")
@friendly_errors
def bench_extractor_cmd(
    kitti: Annotated[Path, typer.Option("--kitti", help="KITTI odometry root (holds sequences/).")] = Path("../shared/data/kitti"),
    sequence: Annotated[str, typer.Option("--sequence", help="KITTI sequence to read frames from.")] = "07",
    nu: Annotated[Optional[float], typer.Option("--nu", help="GSCNG threshold nu (sets K2); default: the calibrated config default.")] = None,
    k1: Annotated[int, typer.Option("--k1", help="Frames per stack (K1).")] = 5,
    max_nodes: Annotated[Optional[int], typer.Option("--max-nodes", help="GSCNG node cap per dictionary; default: config default.")] = None,
    n_patches: Annotated[int, typer.Option("--patches", help="Training patches per dictionary.")] = 20000,
    frames: Annotated[int, typer.Option("--frames", help="Frames timed.")] = 20,
    json_out: Annotated[Optional[Path], typer.Option("--json", help="Also write the results as JSON.")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bars on stderr.")] = True,
) -> None:
    """Time the extractor on one thread at 200x200: ms/frame, GMAC/s vs the matmul roofline, memory."""
    from sparsenav.bench.extractor import bench_extractor
    from sparsenav.errors import UsageError
    from sparsenav.io.atomic import atomic_write_json

    check_outputs(files=[("--json", json_out)])
    if not (kitti / "sequences").is_dir():
        raise UsageError(f"{kitti} is not a KITTI odometry root (no sequences/ folder); pass --kitti.")
    res = bench_extractor(kitti, nu=nu, k1=k1, sequence=sequence, n_frames=frames, n_patches=n_patches,
                          max_nodes=max_nodes, progress=progress)
    echo_table([(k, json.dumps(v)) for k, v in res.items()])
    if json_out is not None:
        atomic_write_json(json_out, res)
