"""Shared CLI pieces: the typer apps, config options, error handling (the source options: ``cli.sources``).

Every command module imports ``app`` (or ``bench_app``) from here and registers its
commands; ``sparsenav.cli.main`` imports the modules and runs the app. Errors derived
from ``SparsenavError`` are printed as one sentence with their exit code, no traceback;
so are operating-system errors (a disk that is full, a permission that changed).

Also here, for every command: ``check_outputs`` (re-exported from
``sparsenav.io.outputs_check``; each command calls it before any work starts),
``check_input_file`` (a folder given where a file is wanted names the files it holds),
``intrinsics_notice`` (the warning for assumed camera intrinsics), ``--version``, and
boolean flags shown as flags in the help (``--mirror``, not ``--mirror <bool>``).
"""

from __future__ import annotations

import functools
import inspect
import sys
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
import typer.core

from sparsenav.config import RootConfig, load_config
from sparsenav.errors import SparsenavError, UsageError
from sparsenav.io.outputs_check import check_outputs

__all__ = ["app", "bench_app", "friendly_errors", "check_outputs", "check_input_file", "intrinsics_notice"]


def _flags_as_flags(fn: Callable) -> None:
    """Boolean options of ``fn`` show no ``<bool>`` value in the help (typer's rich help prints
    one, which reads as if ``--mirror true`` were the syntax; it is a plain flag)."""
    from typer.models import OptionInfo

    try:
        hints = typing.get_type_hints(fn, include_extras=True)
    except Exception:  # pragma: no cover - an unresolvable annotation: typer reports it itself
        return
    # string annotations (``from __future__ import annotations``) are evaluated afresh by
    # every reader, so the evaluated hint replaces the string in the annotations dict that
    # the function and its functools.wraps wrappers share, and typer reads the changed one
    annotations = inspect.unwrap(fn).__annotations__
    for name, hint in hints.items():
        if typing.get_origin(hint) is not Annotated:
            continue
        base, *meta = typing.get_args(hint)
        if base not in (bool, Optional[bool]):
            continue
        for m in meta:
            if isinstance(m, OptionInfo) and m.metavar is None:
                m.metavar = ""
                annotations[name] = hint


class _HelpFlag:
    """Mixin: the ``--help`` option too is shown as a flag."""

    def get_help_option(self, ctx: Any) -> Any:
        opt = super().get_help_option(ctx)  # type: ignore[misc]
        if opt is not None:
            opt.metavar = ""
        return opt


_BOOL_WORDS = {"true", "false", "yes", "no", "on", "off", "1", "0"}


def _flag_value_hint(cmd: Any, args: list[str]) -> str | None:
    """``--mirror true``: the sentence saying that a flag takes no value (or None)."""
    flags = {}
    for p in cmd.params:
        if getattr(p, "is_flag", False):
            for o in p.opts:
                flags[o] = p.secondary_opts[0] if p.secondary_opts else None
    for a, b in zip(args, args[1:]):
        if a in flags and b.lower() in _BOOL_WORDS:
            neg = f" (or {flags[a]})" if flags[a] else ""
            return f"{a} is a flag and takes no value: write {a}{neg}, not '{a} {b}'."
    return None


class _Command(_HelpFlag, typer.core.TyperCommand):
    """A command whose ``--mirror true`` error says that the flag takes no value (typer's
    vendored click raises the usage error; its type lives in ``typer.core._click``)."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        given = list(args)
        try:
            return super().parse_args(ctx, args)
        except typer.core._click.exceptions.UsageError as e:
            hint = _flag_value_hint(self, given) if "unexpected extra argument" in e.message else None
            if hint is None:
                raise
            raise typer.core._click.exceptions.UsageError(hint, ctx) from None


class _Group(_HelpFlag, typer.core.TyperGroup):
    pass


class _App(typer.Typer):
    """``typer.Typer`` whose commands show boolean options as flags in the help."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("cls", _Group)
        super().__init__(*args, **kwargs)

    def command(self, *args: Any, **kwargs: Any) -> Callable[[Callable], Callable]:
        kwargs.setdefault("cls", _Command)
        register = super().command(*args, **kwargs)

        def decorator(fn: Callable) -> Callable:
            _flags_as_flags(fn)
            return register(fn)

        return decorator


app = _App(
    name="sparsenav",
    help="Trainable visual navigation for compact drones (convolutional sparse coding + OI-ELM + "
    "information-extreme turn classifier), with an ORB baseline and KITTI evaluation.\n\n"
    "Example: sparsenav baseline --kitti ../shared/data/kitti --sequence 07 --out runs/orb07",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
bench_app = _App(help="Speed and memory benchmarks (results go to BENCHMARKS.md).", no_args_is_help=True)
app.add_typer(bench_app, name="bench")


def _package_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("sparsenav")
    except PackageNotFoundError:  # running from a source tree that is not installed
        from sparsenav import __version__

        return f"{__version__} (not installed)"


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"sparsenav {_package_version()}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", help="Print the version and exit.", is_eager=True,
                                          callback=_print_version)] = False,
) -> None:
    pass


_flags_as_flags(_root)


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
        except OSError as e:  # after the up-front checks: a full disk, a permission changed meanwhile
            where = f"{e.filename}: " if e.filename else ""
            typer.secho(f"error: {where}{e.strerror or e}.", err=True, fg=typer.colors.RED)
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


PresetOpt = Annotated[
    Optional[str],
    typer.Option("--preset", help="Named configuration preset applied before --config and --set: 'paper' (the paper's "
                 "sparse codes, annealing, eq. 17 ELM and ORB-100 partner)."),
]


def make_config(config: Path | None, sets: list[str] | None, preset: str | None = None) -> RootConfig:
    return load_config(config, sets or [], preset=preset)


def check_input_file(path: Path, option: str, what: str, patterns: tuple[str, ...] = ("*",),
                     exclude: tuple[str, ...] = (), prefer: Callable[[str], bool] | None = None) -> None:
    """``UsageError`` when ``path`` (given with ``option``) is a folder: name the ``what`` files in it.

    Files matching ``patterns`` directly in the folder are listed, else those one level down
    (``runs/demo`` holds ``paper/model.npz``); names ending in one of ``exclude`` are left out.
    The example names the first file for which ``prefer`` is true. A path that does not
    exist is left to the reader, which says so.
    """
    p = Path(path)
    if not p.is_dir():
        return

    def found(globs: list[str]) -> list[str]:
        hits = sorted({str(f.relative_to(p)) for g in globs for f in p.glob(g) if f.is_file()})
        return [h for h in hits if not h.endswith(exclude)] if exclude else hits

    hits = found(list(patterns)) or found([f"*/{g}" for g in patterns])
    if hits:
        more = f" and {len(hits) - 8} more" if len(hits) > 8 else ""
        listing = f"the {what} files in it: {', '.join(hits[:8])}{more}"
        best = next((h for h in hits if prefer(h)), hits[0]) if prefer else hits[0]
        example = f" (e.g. {option} {p / best})"
    else:
        listing, example = f"it holds no {what} file", ""
    raise UsageError(f"{option} {p} is a folder, not a {what} file; {listing}{example}.")


def check_model_file(path: Path | None, option: str = "--model") -> None:
    """``check_input_file`` for a model (``*.npz`` without annealing checkpoints)."""
    if path is not None:
        check_input_file(path, option, "model", ("*.npz",), exclude=(".anneal.npz",))


def intrinsics_notice(src: Any, *, refuse: bool = False, confirmed: bool = False) -> str | None:
    """The one-line warning for a source whose intrinsics are assumed (no calibration), or None.

    ``refuse``: the command needs the real camera matrix (ORB in corrector mode): a
    ``UsageError`` unless ``confirmed`` (``--assume-intrinsics``).
    """
    how = "pass --calib FILE (KITTI calib.txt, or YAML with fx, fy, cx, cy)"
    source = getattr(src, "camera_source", None)
    cam = getattr(src, "camera", None)
    if source == "assumed" and cam is not None:
        what = (f"assuming fx={cam.fx:g} fy={cam.fy:g} cx={cam.cx:g} cy={cam.cy:g} "
                f"(focal length 0.9 x the {cam.width}-pixel image width, principal point at the centre)")
    elif source == "unknown":
        what = "assuming a focal length of 0.9 x the image width and the principal point at the centre"
    else:
        return None
    if refuse and not confirmed:
        raise UsageError(
            f"{src.name} has no calibration, and corrector mode needs the real camera matrix for ORB: "
            f"{how}, or accept the assumed intrinsics with --assume-intrinsics."
        )
    return f"warning: {src.name} has no calibration: {what}; {how} for the real camera."


#: help of every command's --lengths
LENGTHS_HELP = ("Segment lengths in metres for t_err/r_err, e.g. 10,20,40,80 (default: the KITTI devkit's 100-800 m "
                "when at least two fit the path, else 10-80 % of the path rounded, never below 1 m).")


def lengths_origin(cli_lengths: str | None) -> str:
    """Where given segment lengths came from, for ``lengths_reason`` (``--lengths`` or the configuration)."""
    return "--lengths" if cli_lengths is not None else "evaluation.lengths of the configuration"


def drift_outcome(metrics: dict, where: str | Path | None = None) -> None:
    """After the outputs are written: one notice when t_err / r_err were skipped by the
    length rule (exit 0), or the error when the given lengths do not fit (exit 1)."""
    from sparsenav.errors import InsufficientLengthError

    note = metrics.get("drift_note") if metrics else None
    if not note:
        return
    if metrics.get("lengths_given_do_not_fit"):
        raise InsufficientLengthError(note + (f" The other outputs are written to {where}." if where else ""))
    eprint(f"notice: {note}")


def metric_rows(m: dict) -> list[tuple[str, str]]:
    """The rows ``baseline`` and ``eval`` print for a metrics dict of ``evaluate_poses``."""
    if m.get("t_err_pct") is None:
        drift = [("lengths", f"none ({m.get('lengths_reason', '')})"), ("t_err", "not computed"),
                 ("r_err", "not computed")]
    else:
        lens = ", ".join(f"{v:g}" for v in m["lengths_m"]) + f" m ({m['n_segments']} segments"
        lens += f"; {m['lengths_reason']})" if m.get("lengths_reason") else ")"
        drift = [("lengths", lens), ("t_err", f"{m['t_err_pct']:.2f} %"),
                 ("r_err", f"{m['r_err_deg_per_100m']:.2f} deg/100 m")]
    return [
        ("frames", str(m["frames"])),
        ("path length", f"{m['path_length_m']:.1f} m" if m["path_length_m"] >= 1 else f"{m['path_length_m']:.3g} m"),
        *drift,
        (f"ATE ({m['ate_align']})", f"{m['ate_m']:.3f} m"),
        ("RPE", f"{m['rpe_trans_m']:.3f} m, {m['rpe_rot_deg']:.3f} deg per frame"),
    ]


def echo_table(rows: list[tuple[str, str]]) -> None:
    w = max((len(k) for k, _ in rows), default=0)
    for k, v in rows:
        typer.echo(f"  {k.ljust(w)}  {v}")


def eprint(msg: str) -> None:
    print(msg, file=sys.stderr)
