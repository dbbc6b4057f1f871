"""Command ``bench motion``: the motion front-end's cost per frame and speed bias on skipped frames."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from sparsenav.cli.common import bench_app, check_outputs, eprint, friendly_errors
from sparsenav.cli.sources import KittiOpt
from sparsenav.errors import UsageError


@bench_app.command("motion", help=(
    "The motion front-end (dense optical flow and its features) for each candidate working size, DIS preset and "
    "compensation: milliseconds per frame on one thread, and how well the speed features read motion at twice "
    "and three times the recorded speed (every 2nd / 3rd frame dropped).\n\n"
    "Example: sparsenav bench motion --kitti ../shared/data/kitti --json runs/bench_motion.json"))
@friendly_errors
def bench_motion_cmd(
    kitti: KittiOpt = None,
    sequence: Annotated[Optional[list[str]], typer.Option("--sequence", help="KITTI sequence(s), with a range: 00 or '00[0:200]' (default 00[0:200], 03[0:400], 07[0:160]).")] = None,
    default_only: Annotated[bool, typer.Option("--default-only", help="Only the default configuration.")] = False,
    json_path: Annotated[Optional[Path], typer.Option("--json", help="Write the results as JSON here.")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress messages on stderr.")] = True,
) -> None:
    from sparsenav.bench.motion import CANDIDATES, bench_motion, format_motion
    from sparsenav.data.base import parse_frame_range, split_bracket_range
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.experiments.main_job import find_kitti
    from sparsenav.io.atomic import atomic_write_json

    check_outputs(files=[("--json", json_path)])
    root = find_kitti(kitti)
    if root is None:
        raise UsageError("bench motion needs KITTI frames with ground truth: give --kitti ROOT.")
    seqs = []
    for s in sequence or ["00[0:200]", "03[0:400]", "07[0:160]"]:
        v, r = split_bracket_range(s)
        a, b = parse_frame_range(r)
        seqs.append(KittiSequence(root, v).select(a, b))
    cands = {k: v for k, v in CANDIDATES.items() if not default_only or not v}
    res = bench_motion(seqs, cands, progress=progress)
    typer.echo(format_motion(res))
    if json_path is not None:
        atomic_write_json(json_path, res)
        eprint(f"results written to {json_path}")
