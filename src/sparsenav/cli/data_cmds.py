"""``sparsenav info`` (what a data source holds) and ``sparsenav dump-config``.

``dump-config`` prints YAML that documents itself: above every key a comment with the
field's description (from the pydantic ``description=``, which names the unit) and its
bounds or choices; above every section the section's description. Comments do not
change the values, so the output loads back with ``--config``.
"""

from __future__ import annotations

import inspect
import re
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import numpy as np
import typer
import yaml
from pydantic import BaseModel

from sparsenav.cli.common import (
    ConfigOpt,
    SetOpt,
    app,
    check_outputs,
    echo_table,
    friendly_errors,
    make_config,
)
from sparsenav.cli.sources import SourceOptions, source_options
from sparsenav.data.base import CameraModel, Sequence, StreamSource
from sparsenav.data.sources import open_source
from sparsenav.geometry import path_length
from sparsenav.io.atomic import atomic_write_text

__all__ = ["info", "dump_config", "describe_source", "commented_yaml"]


def _camera_rows(cam: CameraModel | None, source: str | None) -> list[tuple[str, str]]:
    if cam is None:
        return [("intrinsics", "unknown until the first frame")]
    src = f" ({'assumed' if source == 'assumed' else 'from ' + source})" if source else ""
    rows = [
        ("resolution", f"{cam.width} x {cam.height}"),
        ("intrinsics", f"fx={cam.fx:.3f} fy={cam.fy:.3f} cx={cam.cx:.3f} cy={cam.cy:.3f}{src}"),
    ]
    if cam.model == "pinhole" or cam.dist.size == 0:
        rows.append(("distortion", "none (pinhole)"))
    else:
        rows.append(("distortion", f"{cam.model} [{' '.join(f'{d:.6g}' for d in cam.dist)}]"))
    return rows


def describe_source(src: Sequence | StreamSource) -> list[tuple[str, str]]:
    """The rows ``info`` prints for one opened source."""
    if isinstance(src, StreamSource):
        rate = "unknown" if not np.isfinite(src.rate_hz) else f"{src.rate_hz:.3f} Hz"
        return [("frames", "live stream (unknown length)"), ("rate", rate),
                *_camera_rows(src.camera, getattr(src, "camera_source", None)), ("ground truth", "none")]
    t = np.asarray(src.timestamps, float)
    rows = [("frames", str(len(src)))]
    rate = src.rate_hz
    rows.append(("rate", f"{rate:.3f} Hz" if np.isfinite(rate) else "unknown (one frame)"))
    rows.append(("time span", f"{t[0]:.6f} .. {t[-1]:.6f} s ({t[-1] - t[0]:.3f} s)"))
    rows += _camera_rows(src.camera, getattr(src, "camera_source", None))
    if src.poses is not None:
        gt_path = getattr(src, "ground_truth_path", None)
        rows.append(("ground truth", f"yes, {len(src.poses)} poses" + (f" from {gt_path}" if gt_path else "")))
        rows.append(("gt span", f"{t[0]:.6f} .. {t[-1]:.6f} s"))
        rows.append(("path length", f"{path_length(src.poses):.3f} m"))
    else:
        note = getattr(src, "ground_truth_note", None)
        rows.append(("ground truth", "no" + (f" ({note})" if note else "")))
    h = getattr(src, "heights", None)
    if h is None:
        rows.append(("height", "none given (the scale is the training camera's; --camera-height, --heights)"))
    else:
        h = np.asarray(h, float)
        span = f"{h.min():.3g} m" if np.ptp(h) < 1e-9 else f"{h.min():.3g} .. {h.max():.3g} m"
        rows.append(("height", f"{span} ({getattr(src, 'height_source', '') or 'source'})"))
    att = getattr(src, "attitudes", None)
    if att is not None:
        a = np.rad2deg(np.abs(np.asarray(att, float)[:, :2])).max(axis=0)
        rows.append(("attitude", f"roll up to {a[0]:.1f} deg, pitch up to {a[1]:.1f} deg; camera tilt "
                                 f"{np.rad2deg(float(getattr(src, 'camera_tilt', 0.0))):.1f} deg"))
    return rows


@app.command(
    "info",
    help="Show what a data source holds: frames, resolution, rate, intrinsics, distortion and ground truth.\n\n"
    "Example: sparsenav info --kitti ../shared/data/kitti --sequence 07",
)
@friendly_errors
@source_options()
def info(
    sources: SourceOptions,
) -> None:
    specs = sources.specs(allow_many=True, allow_stream=True)
    for spec in specs:
        src = open_source(spec)
        try:
            typer.echo(src.name)
            echo_table(describe_source(src))
        finally:
            if isinstance(src, StreamSource):
                src.close()


_HEADER = ("# sparsenav configuration: defaults, then --config FILE, then --set overrides.\n"
           "# Load it with --config FILE; a file may give only the keys it changes.\n")


def _one_line(text: str) -> str:
    return " ".join(text.replace("``", "").split())


def _section_comment(name: str, field: Any, model: type[BaseModel]) -> str:
    """A section's description: the field's, else its class docstring's or module docstring's first line."""
    if field.description:
        return _one_line(field.description)
    for doc in (model.__doc__, getattr(sys.modules.get(model.__module__), "__doc__", None)):
        if doc and doc.strip() and doc is not BaseModel.__doc__:
            return _one_line(inspect.cleandoc(doc).split("\n\n")[0])
    return f"{name} settings"


_CHOICES = re.compile(r"^\^\(([\w|]+)\)\$$")


def _constraints(field: Any) -> str:
    """``(>= 8)``, ``(one of: gt, constant)`` ... from the field's validation metadata."""
    parts = []
    for m in field.metadata:
        for attr, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            v = getattr(m, attr, None)
            if v is not None:
                parts.append(f"{sym} {v:g}" if isinstance(v, float) else f"{sym} {v}")
        pat = getattr(m, "pattern", None)
        if isinstance(pat, str) and _CHOICES.match(pat):
            parts.append("one of: " + ", ".join(_CHOICES.match(pat).group(1).split("|")))
    args = getattr(field.annotation, "__args__", ())
    if getattr(field.annotation, "__origin__", None) is not None and all(isinstance(a, str) for a in args) and args:
        parts.append("one of: " + ", ".join(args))  # typing.Literal
    return f" ({'; '.join(parts)})" if parts else ""


def commented_yaml(cfg: BaseModel, indent: int = 0) -> str:
    """``cfg`` as block YAML with a ``# description`` comment line above every key."""
    pad = " " * indent
    out = []
    for name, field in type(cfg).model_fields.items():
        value = getattr(cfg, name)
        if isinstance(value, BaseModel):
            out.append(f"{pad}# {_section_comment(name, field, type(value))}\n{pad}{name}:\n")
            out.append(commented_yaml(value, indent + 2))
            continue
        desc = _one_line(field.description or name.replace("_", " "))
        out.append(f"{pad}# {desc}{_constraints(field)}\n{pad}{name}: {_flow(_json(cfg, name))}\n")
    return "".join(out)


def _json(cfg: BaseModel, name: str) -> Any:
    return cfg.model_dump(mode="json", include={name})[name]


def _flow(value: Any) -> str:
    """One value as one line of YAML (lists in flow style, strings quoted where YAML needs it)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=10**6, allow_unicode=True)
    if text.endswith("\n...\n"):
        text = text[: -len("...\n")]
    return text.strip()


@app.command(
    "dump-config",
    help="Print the full configuration (defaults, then --config FILE, then --set overrides) as YAML, each key "
    "with its description as a comment; the output loads back with --config.\n\n"
    "Example: sparsenav dump-config --set extractor.gscng.nu=0.8 > my.yaml",
)
@friendly_errors
def dump_config(
    config: ConfigOpt = None,
    sets: SetOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Write the YAML to this file (atomically).")] = None,
) -> None:
    check_outputs(files=[("--out", out)])
    text = _HEADER + commented_yaml(make_config(config, sets))
    if out is not None:
        atomic_write_text(out, text)
        typer.echo(f"wrote {out}", err=True)
    else:
        typer.echo(text, nl=False)
