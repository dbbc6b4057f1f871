"""Commands of the application layer (``sparsenav.experiments``): ``loso``, ``protocol``, ``flights``, ``sweep``
and ``demo``.

- ``loso``: the headline leave-one-sequence-out protocol on a KITTI root (each of 00[0:200],
  03[0:400], 07[0:160] held out in turn), every row beside ORB-100 and the constant-motion
  floor; ``OUT/<fold>/`` and ``OUT/summary.json`` (the report reads them).
- ``protocol``: the paper's protocols by name (``paper``, ``paper-unseen``, ``heldout``,
  ``heldout-mirror``, ``long``), each in ``OUT/<name>/``, with ``OUT/results.md``.
- ``sweep``: the ν × K1 study of Table 1; ``demo``: the main job.

Decisions: ``--kitti`` defaults to the shared KITTI frames (``../shared/data/kitti``) when
they are there, as the main job's; every output location is checked before any work.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from sparsenav.cli.common import (
    ConfigOpt,
    PresetOpt,
    SetOpt,
    app,
    check_outputs,
    eprint,
    friendly_errors,
    make_config,
)
from sparsenav.cli.sources import SourceOptions, source_options
from sparsenav.errors import UsageError

KittiRootOpt = Annotated[Optional[Path], typer.Option(
    "--kitti", help="KITTI odometry root (default: ../shared/data/kitti when it is there).")]
MethodsOpt = Annotated[Optional[str], typer.Option(
    "--methods", help="Learned rows, comma-separated: model, corrector (ORB-100 partner), corrector_flow "
    "(default: all three for loso, model,corrector for the paper's protocols).")]


def _kitti_root(kitti: Path | None) -> Path:
    from sparsenav.experiments.main_job import find_kitti

    root = find_kitti(kitti)
    if root is None:
        raise UsageError("No KITTI frames found: give the odometry root with --kitti ROOT (it holds sequences/ and poses/).")
    return root


def _methods(text: str | None) -> tuple[str, ...] | None:
    from sparsenav.experiments.protocols import METHODS

    if text is None:
        return None
    names = tuple(m.strip() for m in text.split(",") if m.strip())
    bad = [m for m in names if m not in METHODS]
    if bad or not names:
        raise UsageError(f"--methods takes a comma-separated list of {', '.join(METHODS)}; got {text!r}.")
    return names


def _floats(text: str, what: str) -> list[float]:
    try:
        vals = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise UsageError(f"{what} must be a comma-separated list of numbers, got {text!r}.") from None
    if not vals:
        raise UsageError(f"{what} is empty.")
    return vals


@app.command("loso", help=(
    "The leave-one-sequence-out protocol, the headline table: each of KITTI 00[0:200], 03[0:400] and 07[0:160] held "
    "out in turn and trained on the other two, lengths 10-50 m; the learned rows beside ORB-100 (ground-truth step "
    "scale), the partners at constant speed and the constant-motion floor on the same frames.\n\n"
    "Example: sparsenav loso --kitti ../shared/data/kitti --out runs/loso"))
@friendly_errors
def loso_cmd(
    out: Annotated[Path, typer.Option("--out", help="Results folder: OUT/<fold>/ per held-out sequence and OUT/summary.json.")],
    kitti: KittiRootOpt = None,
    methods: MethodsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    preset: PresetOpt = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress messages on stderr.")] = True,
) -> None:
    check_outputs(folders=[("--out", out)])
    from sparsenav.experiments.protocols import DEFAULT_METHODS, run_loso

    cfg = make_config(config, set_, preset)
    root = _kitti_root(kitti)
    s = run_loso(root, cfg, out, progress=progress, methods=_methods(methods) or DEFAULT_METHODS["loso"])
    typer.echo(_mean_table(s))
    eprint(f"written to {out} (summary.json; the report: sparsenav report --runs {out} --out {out / 'report'})")


def _mean_table(s: dict) -> str:
    def f(x):  # noqa: ANN001, ANN202
        return "n/a" if x is None else f"{x:.2f}"

    lines = ["| mean over the folds | t_err % | r_err deg/100 m | planar truth: t_err % | r_err | ATE m | turn acc |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in s["mean_rows"]:
        acc = "n/a" if r.get("turn_acc") is None else f"{r['turn_acc']:.3f}"
        lines.append(f"| {r['method']} | {f(r['t_err_pct'])} | {f(r['r_err_deg_per_100m'])} | {f(r.get('t_err_planar_pct'))} | "
                     f"{f(r.get('r_err_planar_deg_per_100m'))} | {f(r['ate_m'])} | {acc} |")
    return "\n".join(lines)


@app.command("flights", help=(
    "The flight table: a model trained at one camera height flown on synthetic flights at 1.6, 5 and 10 m and "
    "like a drone (climbs, hover, pitch and roll, a tilted camera, open ground), with and without the height "
    "input, beside the flow odometry with ground-truth step scale and the constant-motion floor.\n\n"
    "Without --model it trains the default model on the shared KITTI frames (00[0:200], 03[0:400], 07[0:160]) "
    "and keeps it in OUT/model.npz.\n\n"
    "Example: sparsenav flights --kitti ../shared/data/kitti --out runs/flights"))
@friendly_errors
def flights_cmd(
    out: Annotated[Path, typer.Option("--out", help="Results folder: OUT/<flight>/ per flight, OUT/summary.json.")],
    model: Annotated[Optional[Path], typer.Option("--model", help="Model file to fly (default: train the default model on KITTI).")] = None,
    kitti: KittiRootOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    seed_offset: Annotated[int, typer.Option("--seed-offset", min=0, help="Shift every flight's seed by this: the same kinds of "
                                             "flight over other scenes along other paths (100: the validation draw).")] = 0,
    attitude_noise: Annotated[float, typer.Option("--attitude-noise", min=0.0, help="Give the model the attitudes with an "
                                                  "autopilot's error of this many degrees a frame (a bounded random "
                                                  "error, experiments.flights.noisy_attitudes); 0: exact.")] = 0.0,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress messages on stderr.")] = True,
) -> None:
    from sparsenav.cli.common import check_model_file

    check_outputs(folders=[("--out", out)], files=[("--out", out / "model.npz")] if model is None else [])
    check_model_file(model, "--model")
    from sparsenav.experiments.flights import flight_rows_markdown, run_flights, shifted_flights, train_kitti_model

    if model is None:
        cfg = make_config(config, set_)
        root = _kitti_root(kitti)
        eprint(f"training the default model on the KITTI frames of {root} ...")
        nm = train_kitti_model(root, cfg, progress=progress)
        out.mkdir(parents=True, exist_ok=True)
        nm.save(out / "model.npz")
        model = out / "model.npz"
    s = run_flights(model, out, flights=shifted_flights(seed_offset) if seed_offset else None, progress=progress,
                    attitude_noise_deg=attitude_noise)
    typer.echo(flight_rows_markdown(s), nl=False)
    eprint(f"written to {out} (summary.json)")


@app.command("protocol", help=(
    "The paper's protocols on KITTI by name (paper, paper-unseen, heldout, heldout-mirror, long; default all), "
    "each in OUT/<name>/ with the learned rows beside ORB-100 and the constant-motion floor, and OUT/results.md.\n\n"
    "Example: sparsenav protocol paper paper-unseen --preset paper --kitti ../shared/data/kitti --out runs/paper"))
@friendly_errors
def protocol_cmd(
    names: Annotated[Optional[list[str]], typer.Argument(help="Protocols to run, in order (default: all).", show_default=False)] = None,
    out: Annotated[Path, typer.Option("--out", help="Results folder: OUT/<name>/ per protocol and OUT/results.md.")] = Path("runs/protocols"),
    kitti: KittiRootOpt = None,
    methods: MethodsOpt = None,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    preset: PresetOpt = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress messages on stderr.")] = True,
) -> None:
    from sparsenav.experiments.protocols import PROTOCOLS, results_markdown, run_protocols

    chosen = list(names or PROTOCOLS)
    bad = [n for n in chosen if n not in PROTOCOLS]
    if bad:
        raise UsageError(f"Unknown protocol {bad[0]!r}; choose from {', '.join(PROTOCOLS)} (the leave-one-sequence-out "
                         "protocol is 'sparsenav loso').")
    check_outputs(folders=[("--out", out)])
    cfg = make_config(config, set_, preset)
    root = _kitti_root(kitti)
    done = run_protocols(chosen, root, cfg, out, methods=_methods(methods), progress=progress)
    typer.echo(results_markdown(done), nl=False)
    eprint(f"written to {out} (results.md)")


_SWEEP_HELP = (
    "The nu x K1 study of Table 1: one training per grid cell (local processes, or a Dask cluster with "
    "--scheduler), table of K2, E/E_max, eps_min/eps, C_min/C and J as Markdown and CSV.\n\n"
    "Example: sparsenav sweep --kitti ../shared/data/kitti --sequence '07[0:80]' --nus 0.6,0.7,0.8 "
    "--k1s 3,5,7 --out runs/sweep"
)


@app.command("sweep", help=_SWEEP_HELP)
@friendly_errors
@source_options(exclude=("camera", "camera_mode", "rosbag", "topic", "camera_info_topic", "gt_topic", "height_topic"))
def sweep_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output folder (table.md, table.csv, cells/<nu>_<k1>/model.npz).")],
    sources: SourceOptions,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    preset: Annotated[Optional[str], typer.Option("--preset", help="Configuration preset before --config / --set (default 'paper': the study is of the paper's network).")] = "paper",
    mirror: Annotated[bool, typer.Option("--mirror", help="Add horizontally mirrored copies of the training frames.")] = False,
    mode: Annotated[Optional[str], typer.Option("--mode", help="standalone or corrector (default: training.mode).")] = None,
    nus: Annotated[Optional[str], typer.Option("--nus", help="GSCNG thresholds nu, e.g. 0.6,0.7,0.8 (default: training.sweep.nus).")] = None,
    k1s: Annotated[Optional[str], typer.Option("--k1s", help="Frames per stack K1, e.g. 3,5,7 (default: training.sweep.k1s).")] = None,
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="Dask scheduler address (e.g. tcp://host:8786); default local processes. Workers must see the data at the same absolute path; the client writes all outputs.")] = None,
    connect_timeout: Annotated[float, typer.Option("--connect-timeout", help="Seconds to wait for the --scheduler to answer.")] = 10.0,
    worker_timeout: Annotated[float, typer.Option("--worker-timeout", help="Seconds to wait for a Dask worker to join (0: no limit).")] = 300.0,
    workers: Annotated[Optional[int], typer.Option("--workers", help="Local worker processes (default: training.sweep.workers or the cores).")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bar on stderr.")] = True,
) -> None:
    check_outputs(folders=[("--out", out)])  # before any training
    from sparsenav.experiments.sweep import connect_scheduler, format_table_markdown, run_sweep
    from sparsenav.io.atomic import atomic_write_text

    cfg = make_config(config, set_, preset)
    if "codes" not in cfg.training.features:
        raise UsageError("The nu x K1 study varies the sparse-coding network: it needs training.features codes or "
                         "motion+codes (the default preset of sweep is 'paper').")
    if mode is not None:
        if mode not in ("standalone", "corrector"):
            raise UsageError(f"--mode must be standalone or corrector, not {mode!r}.")
        cfg.training.mode = mode
    if mirror:
        cfg.augment.mirror = True
    if workers is not None and workers < 1:
        raise UsageError(f"--workers must be at least 1, got {workers}.")
    nu_list = _floats(nus, "--nus") if nus is not None else None
    k1_list = None
    if k1s is not None:
        k1_list = [int(k) for k in _floats(k1s, "--k1s")]
        if any(k < 1 for k in k1_list):
            raise UsageError("--k1s must be positive integers.")
    if nu_list is not None and any(not 0 < v <= 1 for v in nu_list):
        raise UsageError("--nus must lie in (0, 1].")
    if connect_timeout <= 0:
        raise UsageError(f"--connect-timeout must be positive, got {connect_timeout:g}.")
    if worker_timeout < 0:
        raise UsageError(f"--worker-timeout must be 0 (no limit) or positive, got {worker_timeout:g}.")
    specs = sources.specs(allow_many=True)
    # the scheduler and its workers before anything is written
    client = connect_scheduler(scheduler, connect_timeout, worker_timeout, notice=eprint) if scheduler is not None else None
    try:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "config.yaml", cfg.to_yaml())
        rows = run_sweep(cfg, specs, nu_list, k1_list, out, scheduler=client, workers=workers, progress=progress,
                         worker_timeout=worker_timeout, notice=eprint)
    finally:
        if client is not None:
            client.close()
    typer.echo(format_table_markdown(rows), nl=False)
    failed = [r for r in rows if r.get("error")]
    typer.echo(f"wrote {out / 'table.md'}, {out / 'table.csv'} and {len(rows) - len(failed)} model(s) under {out / 'cells'}")
    if failed:
        for r in failed:
            eprint(f"cell nu={r['nu']:g} K1={r['k1']} failed: {r['error']}")
        raise typer.Exit(1)


@app.command("demo", help=(
    "The main job: train (real KITTI frames if found, else synthetic flights), run, evaluate and "
    "write the report.\n\nExample: sparsenav demo --out runs/demo --kitti ../shared/data/kitti"))
@friendly_errors
def demo_cmd(
    out: Annotated[Path, typer.Option("--out", help="Results folder; the report goes to OUT/report/.")] = Path("runs/demo"),
    kitti: Annotated[Optional[Path], typer.Option("--kitti", help="KITTI odometry root (default: ../shared/data/kitti if present).")] = None,
    synthetic: Annotated[bool, typer.Option("--synthetic", help="Use the built-in synthetic flights even when KITTI is present.")] = False,
    quick: Annotated[bool, typer.Option("--quick", help="Reduced configuration that runs in about a minute (for tests).")] = False,
    workers: Annotated[Optional[int], typer.Option("--workers", help="Processes for the sweep (default: cores).")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bars on stderr.")] = True,
    config: ConfigOpt = None,
    set_: SetOpt = None,
) -> None:
    check_outputs(folders=[("--out", out)])  # before any training
    from sparsenav.experiments.main_job import run_main_job

    md, html = run_main_job(out, kitti_root=kitti, quick=quick, synthetic=synthetic, workers=workers,
                            progress=progress, config_file=config, overrides=list(set_ or []))
    eprint(f"main job done; report: {html}")

