"""Markdown + HTML report that redoes the paper's tables and figures from results folders.

``build_report(results_dir, out_dir) -> (md_path, html_path)`` scans ``results_dir``
(recursively, a few levels) for

- protocol folders (``summary.json`` from ``training.experiments.run_protocol``: rows
  ``orb100`` / ``model`` / ``corrector`` / ``floor``, ``gt_poses_kitti.txt``,
  ``<method>/poses_kitti.txt``, ``trajectories.png``) -> Table 2 (KITTI), Table 3
  (other real sequences), Fig. 5 and Fig. 6;
- a sweep (``table.csv``) -> Table 1;
- annealing histories (``annealing_history.json`` / ``.csv``, or an ``annealing``
  entry of a summary) -> Fig. 4;
- the main job's ``demo.json`` (data used, configuration, stage timings, notes);

and writes ``report.md``, ``report.html`` (self-contained styling; figures as relative
links into ``figures/``) and the figures into ``out_dir``. Every table stands beside
the paper's published numbers and states the segment lengths used. A part that is
absent is reported as absent, never an error.

Decisions: a protocol is "KITTI" (Table 2) when its eval names a KITTI sequence and
"Table 3" otherwise (synthetic flights are reported in Table 2's place, marked as
such). Fig. 6 is made of the protocols whose ``figure`` tag (in ``demo.json``) is
``fig6a`` (trained on one sequence, tested on another) / ``fig6b`` (re-trained on the
new one); without tags, a protocol whose train and eval sequences differ counts as
Fig. 6a. Fig. 5 uses the protocol tagged ``fig5``, else the first KITTI protocol.
"""

from __future__ import annotations

import csv
import datetime as _dt
import html as _html
import json
import os
import platform
import shutil
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.io.atomic import atomic_write_text

__all__ = ["build_report", "PAPER_TABLE1", "PAPER_TABLE2", "PAPER_TABLE3", "machine_info", "package_versions"]

# Published numbers (paper section 5).
PAPER_TABLE1 = [  # nu, K1, K2, E/Emax, eps_min/eps, Cmin/C, J
    (0.6, 3, 18, 0.083, 0.112, 1.000, 0.009296),
    (0.6, 5, 18, 0.101, 0.188, 0.827, 0.015703),
    (0.6, 7, 18, 0.098, 0.200, 0.705, 0.013818),
    (0.7, 3, 21, 0.28, 0.688, 0.297, 0.057214),
    (0.7, 5, 21, 0.29, 0.756, 0.264, 0.057879),
    (0.7, 7, 21, 0.29, 0.775, 0.238, 0.053491),
    (0.8, 3, 46, 0.39, 0.968, 0.082, 0.030957),
    (0.8, 5, 46, 0.55, 1.000, 0.077, 0.04235),
    (0.8, 7, 46, 0.51, 1.000, 0.072, 0.03672),
]
PAPER_TABLE2 = [  # sequence, model t%, model deg/100m, ORB-100 t%, ORB-100 deg/100m
    ("KITTI-07", 1.57, 2.60, 2.24, 7.56),
    ("KITTI-09", 1.49, 2.12, 1.64, 6.89),
]
PAPER_TABLE3 = [
    ("TUM-outdoors 5", 4.31, 3.60, 6.24, 7.56),
    ("TUM-outdoors 6", 5.42, 3.68, 7.64, 8.11),
    ("TUM-outdoors 7", 4.33, 3.59, 6.44, 7.93),
    ("TUM-outdoors 8", 5.01, 3.61, 7.12, 7.99),
]
#: DESIGN.md section 6: ORB figures measured independently of this code base.
REFERENCE_ORB = [
    ("07[0:160]", "10-80 m", "17.7 / 51", "8.0 / 22", "1.65 / 1.45"),
    ("07[80:160]", "10-30 m", "13.7 / 37", "2.0 / 13", "1.8 / 2.0"),
    ("00[0:200]", "10-80 m", "27 / 72", "11 / 38", "3.6 / 2.8"),
    ("03[0:400]", "100, 200 m", "46 / 118", "6.3 / 5.1", "0.93 / 0.27"),
]
METHOD_NAMES = {"orb100": "ORB-100 (frame-to-frame, GT step scale)",
                "orb100_const": "ORB-100 (constant mean training speed, no GT)",
                "model": "proposed model (standalone)", "corrector": "ORB-100 + model corrector",
                "floor": "constant-motion floor"}
METHOD_ORDER = ["orb100", "orb100_const", "model", "corrector", "floor"]
SIDE_BY_SIDE = ["orb100", "model", "corrector", "floor"]
_PACKAGES = ["sparsenav", "numpy", "scipy", "numba", "scikit-learn", "opencv-python-headless", "pydantic",
             "typer", "matplotlib", "dask", "tqdm", "pyyaml"]


# --- environment --------------------------------------------------------------------------
def machine_info() -> dict[str, Any]:
    """Platform, CPU model (from /proc/cpuinfo) and core count."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        avail = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        avail = os.cpu_count()
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = round(int(line.split()[1]) / 1024 / 1024, 1)
    except OSError:
        pass
    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu or "unknown",
            "cores": os.cpu_count(), "cores_available": avail, "memory_gib": mem}


def package_versions() -> dict[str, str]:
    out = {}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = "not installed"
    return out


# --- reading results ------------------------------------------------------------------------
def _read_json(p: Path) -> Any:
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None


def _walk(root: Path, name: str, depth: int = 4) -> list[Path]:
    found = []
    root = Path(root)
    for dirpath, dirnames, filenames in os.walk(root):
        rel = Path(dirpath).relative_to(root)
        if len(rel.parts) >= depth:
            dirnames[:] = []
        dirnames[:] = sorted(d for d in dirnames if not d.startswith(".") and d != "report")
        if name in filenames:
            found.append(Path(dirpath) / name)
    return sorted(found)


def _load_protocols(root: Path) -> list[dict[str, Any]]:
    out = []
    for p in _walk(root, "summary.json"):
        s = _read_json(p)
        if isinstance(s, dict) and isinstance(s.get("rows"), list):
            s = dict(s)
            s["_dir"] = p.parent
            s.setdefault("protocol", p.parent.name)
            out.append(s)
    return out


def _load_sweep(root: Path) -> tuple[list[dict[str, str]], Path] | None:
    for p in _walk(root, "table.csv"):
        try:
            with open(p, newline="", encoding="utf-8") as fh:
                rows = list(csv.DictReader(fh))
        except OSError:
            continue
        if rows:
            return rows, p.parent
    return None


def _history_from(obj: Any) -> dict[str, np.ndarray] | None:
    if isinstance(obj, dict) and "history" in obj and isinstance(obj["history"], dict):
        obj = obj["history"]
    if not isinstance(obj, dict):
        return None
    try:
        h = {k: np.asarray(v, float) for k, v in obj.items() if isinstance(v, list)}
    except (TypeError, ValueError):
        return None
    if not h or not any(k in h for k in ("best", "value", "current", "j")):
        return None
    return h


def _load_histories(root: Path, protocols: list[dict[str, Any]]) -> list[tuple[str, dict[str, np.ndarray]]]:
    out = []
    seen = set()
    for name in ("annealing_history.json", "annealing.json", "history.json"):
        for p in _walk(root, name):
            h = _history_from(_read_json(p))
            if h is not None and p not in seen:
                seen.add(p)
                out.append((str(p.parent.relative_to(root)) or ".", h))
    for name in ("annealing_history.csv", "annealing.csv"):
        for p in _walk(root, name):
            try:
                with open(p, newline="", encoding="utf-8") as fh:
                    rows = list(csv.DictReader(fh))
                h = {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
                     for k in (rows[0].keys() if rows else [])}
            except (OSError, ValueError, KeyError):
                continue
            if h and p not in seen:
                seen.add(p)
                out.append((str(p.parent.relative_to(root)) or ".", h))
    for s in protocols:
        h = _history_from(s.get("annealing"))
        if h is None:
            h = _history_from_model(s["_dir"] / "model.npz")
        if h is not None:
            out.append((str(s["protocol"]), h))
    return out


def _history_from_model(p: Path) -> dict[str, np.ndarray] | None:
    """The annealing history a model file stores as ``history/<key>`` arrays (no code is run)."""
    if not p.is_file():
        return None
    try:
        with np.load(p, allow_pickle=False) as z:
            h = {k.split("/", 1)[1]: np.asarray(z[k], float) for k in z.files if k.startswith("history/")}
    except Exception:  # a damaged model file: no curve, the report says so
        return None
    return h if h and any(k in h for k in ("best", "value")) else None


# --- formatting -------------------------------------------------------------------------------
def _fmt(v: Any, nd: int = 2) -> str:
    if v is None:
        return "–"
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    try:
        x = float(v)
    except (TypeError, ValueError):
        return str(v)
    if not np.isfinite(x):
        return "–"
    if x != 0 and abs(x) < 10 ** (-nd):
        return f"{x:.2e}"
    return f"{x:.{nd}f}"


def _label(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return ", ".join(_label(x) for x in v)
    if isinstance(v, dict):
        return v.get("label") or v.get("name") or json.dumps(v)
    return str(v)


def _lengths(v: Any) -> str:
    if not v:
        return "KITTI devkit default (100-800 m)"
    try:
        return ", ".join(f"{float(x):g}" for x in v) + " m"
    except (TypeError, ValueError):
        return str(v)


class _Doc:
    """Blocks rendered to Markdown and HTML from one description."""

    def __init__(self) -> None:
        self.blocks: list[tuple] = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def ul(self, items: list[str]) -> None:
        self.blocks.append(("ul", items))

    def table(self, header: list[str], rows: list[list[str]], caption: str | None = None) -> None:
        self.blocks.append(("table", header, rows, caption))

    def img(self, rel: str, caption: str) -> None:
        self.blocks.append(("img", rel, caption))

    def pre(self, text: str) -> None:
        self.blocks.append(("pre", text))

    def markdown(self) -> str:
        out = []
        for b in self.blocks:
            k = b[0]
            if k == "h":
                out.append("#" * b[1] + " " + b[2])
            elif k == "p":
                out.append(b[1])
            elif k == "ul":
                out.append("\n".join(f"- {x}" for x in b[1]))
            elif k == "table":
                _, header, rows, cap = b
                lines = []
                if cap:
                    lines.append(f"*{cap}*\n")
                lines.append("| " + " | ".join(header) + " |")
                lines.append("| " + " | ".join("---" for _ in header) + " |")
                lines += ["| " + " | ".join(str(c).replace("|", "/") for c in r) + " |" for r in rows]
                out.append("\n".join(lines))
            elif k == "img":
                alt = b[2].replace("[", "(").replace("]", ")")
                out.append(f"![{alt}]({b[1]})\n\n*{b[2]}*")
            elif k == "pre":
                out.append("```\n" + b[1].rstrip("\n") + "\n```")
        return "\n\n".join(out) + "\n"

    def html(self, title: str) -> str:
        e = _html.escape
        body = []
        for b in self.blocks:
            k = b[0]
            if k == "h":
                body.append(f"<h{b[1]}>{e(b[2])}</h{b[1]}>")
            elif k == "p":
                body.append(f"<p>{_inline(b[1])}</p>")
            elif k == "ul":
                body.append("<ul>" + "".join(f"<li>{_inline(x)}</li>" for x in b[1]) + "</ul>")
            elif k == "table":
                _, header, rows, cap = b
                t = ["<table>"]
                if cap:
                    t.append(f"<caption>{_inline(cap)}</caption>")
                t.append("<tr>" + "".join(f"<th>{e(str(c))}</th>" for c in header) + "</tr>")
                t += ["<tr>" + "".join(f"<td>{_inline(str(c))}</td>" for c in r) + "</tr>" for r in rows]
                t.append("</table>")
                body.append("".join(t))
            elif k == "img":
                body.append(f'<figure><img src="{e(b[1])}" alt="{e(b[2])}"><figcaption>{e(b[2])}</figcaption></figure>')
            elif k == "pre":
                body.append(f"<pre>{e(b[1])}</pre>")
        css = ("body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;padding:0 1em;color:#222;"
               "line-height:1.45}table{border-collapse:collapse;margin:1em 0;font-size:.92em}"
               "th,td{border:1px solid #bbb;padding:.25em .6em;text-align:right}th{background:#eee}"
               "td:first-child,th:first-child{text-align:left}caption{caption-side:top;text-align:left;"
               "font-style:italic;padding:.3em 0}img{max-width:100%;border:1px solid #ddd}"
               "figure{margin:1em 0}figcaption{font-style:italic;color:#555}pre{background:#f6f6f6;"
               "padding:.6em;overflow:auto;font-size:.85em}code{background:#f2f2f2;padding:0 .2em}")
        return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{e(title)}</title>"
                f"<style>{css}</style></head><body>\n" + "\n".join(body) + "\n</body></html>\n")


def _inline(text: str) -> str:
    """Escape, then render `code` and **bold** spans."""
    import re

    s = _html.escape(text)
    s = re.sub(r"`([^`]+)`", r"<code>\1</code>", s)
    s = re.sub(r"\*\*([^*]+)\*\*", r"<strong>\1</strong>", s)
    return s


# --- figures -----------------------------------------------------------------------------------
def _copy_fig(src: Path, figdir: Path, name: str) -> str | None:
    if not src.is_file():
        return None
    figdir.mkdir(parents=True, exist_ok=True)
    dst = figdir / name
    tmp = figdir / f".{name}.tmp"
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)
    return f"figures/{name}"


def _read_poses(p: Path) -> np.ndarray | None:
    if not p.is_file():
        return None
    try:
        from sparsenav.io.posefiles import read_kitti_poses

        return read_kitti_poses(p)
    except Exception:  # a damaged file: the figure is left out, the report says so
        return None


def _protocol_panels(s: dict[str, Any], figdir: Path, name: str, methods: list[str], title: str) -> str | None:
    """Top-view panels ground truth (dotted) vs each method (solid), like Fig. 5 (a)-(c)."""
    d: Path = s["_dir"]
    gt = _read_poses(d / "gt_poses_kitti.txt")
    panels = {}
    for m in methods:
        est = _read_poses(d / m / "poses_kitti.txt")
        if est is not None:
            panels[METHOD_NAMES.get(m, m)] = est
    if gt is None or not panels:
        return _copy_fig(d / "trajectories.png", figdir, name)
    try:
        from sparsenav.plots import plot_trajectory_panels

        figdir.mkdir(parents=True, exist_ok=True)
        plot_trajectory_panels(figdir / name, gt, panels, title=title)
        return f"figures/{name}"
    except Exception:  # plotting failed: fall back to the protocol's own figure
        return _copy_fig(d / "trajectories.png", figdir, name)


def _best_index(h: dict[str, np.ndarray]) -> np.ndarray:
    """Index of the best state so far at every iteration (from the candidate values)."""
    v = np.asarray(h.get("value", h.get("best")), float)
    v = np.where(np.isfinite(v), v, -np.inf)
    idx = np.zeros(len(v), int)
    for i in range(1, len(v)):  # sequential running argmax (ties keep the later one, as Fig. 3's >=)
        idx[i] = i if v[i] >= v[idx[i - 1]] else idx[i - 1]
    return idx


def _j_curve(histories: list[tuple[str, dict[str, np.ndarray]]], figdir: Path) -> list[str]:
    """Fig. 4: Ē/E_max of the best state, and J of the best state, against the iteration."""
    if not histories:
        return []
    out = []
    try:
        from sparsenav.plots import plot_curve

        figdir.mkdir(parents=True, exist_ok=True)
        e_curves, j_curves = {}, {}
        for name, h in histories:
            j_curves[name] = h.get("best", h.get("j", h.get("value")))
            if "e_ratio" in h:
                e_curves[name] = np.asarray(h["e_ratio"], float)[_best_index(h)]
        if e_curves:
            plot_curve(figdir / "fig4_annealing.png", e_curves, xlabel="annealing iteration", ylabel="Ē / E_max",
                       title="Fig. 4 analogue: Ē/E_max (eq. 15) of the best state")
            out.append("figures/fig4_annealing.png")
        plot_curve(figdir / "fig4_j.png", j_curves, xlabel="annealing iteration", ylabel="J (eq. 6)",
                   title="Complex criterion J of the best state")
        out.append("figures/fig4_j.png")
    except Exception:  # a figure never loses the report
        pass
    return out


# --- sections ------------------------------------------------------------------------------------
def _rows_by_method(s: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {str(r.get("method")): r for r in s.get("rows", []) if isinstance(r, dict)}


def _is_kitti(s: dict[str, Any]) -> bool:
    return "kitti" in _label(s.get("eval", "")).lower() or "kitti" in str(s.get("protocol", "")).lower()


def _is_synthetic(s: dict[str, Any]) -> bool:
    return "synthetic" in _label(s.get("eval", "")).lower()


def _protocol_table(doc: _Doc, s: dict[str, Any]) -> None:
    rows = _rows_by_method(s)
    out = []
    for m in METHOD_ORDER + [k for k in rows if k not in METHOD_ORDER]:
        r = rows.get(m)
        if r is None:
            continue
        out.append([METHOD_NAMES.get(m, m), _fmt(r.get("t_err_pct")), _fmt(r.get("r_err_deg_per_100m")),
                    _fmt(r.get("ate_m")), _fmt(r.get("turn_acc")), _fmt(r.get("frames"))])
    doc.table(["method", "t_err %", "r_err deg/100 m", "ATE m", "turn accuracy", "frames"], out,
              caption=(f"{s.get('protocol')}: trained on {_label(s.get('train'))}, evaluated on "
                       f"{_label(s.get('eval'))}; segment lengths {_lengths(s.get('lengths_m'))}"))
    verdict = []
    fl, mo, co, ob = (rows.get(k) for k in ("floor", "model", "corrector", "orb100"))

    def t(r: dict | None) -> float:
        try:
            return float(r.get("t_err_pct")) if r else float("nan")
        except (TypeError, ValueError):
            return float("nan")

    if mo and fl and np.isfinite(t(mo)) and np.isfinite(t(fl)):
        verdict.append("the standalone model **beats** the constant-motion floor" if t(mo) < t(fl) else
                       "the standalone model does **not** beat the constant-motion floor: it has learned no "
                       "usable motion on these unseen frames")
    if co and ob and np.isfinite(t(co)) and np.isfinite(t(ob)):
        verdict.append(f"the corrector {'reduces' if t(co) < t(ob) else 'does not reduce'} ORB-100's "
                       f"translation error ({_fmt(t(ob))} % -> {_fmt(t(co))} %)")
    oc = rows.get("orb100_const")
    if co and oc and np.isfinite(t(co)) and np.isfinite(t(oc)):
        verdict.append(f"against ORB-100 at the constant training speed (like the corrector, no ground truth) it "
                       f"{'reduces' if t(co) < t(oc) else 'does not reduce'} the error ({_fmt(t(oc))} % -> {_fmt(t(co))} %)")
    if co and fl and np.isfinite(t(co)) and np.isfinite(t(fl)):
        verdict.append(f"the corrector {'beats' if t(co) < t(fl) else 'does not beat'} the floor")
    if verdict:
        doc.p("Verdict: " + "; ".join(verdict) + ".")
    if s.get("notes"):
        notes = s["notes"] if isinstance(s["notes"], list) else [s["notes"]]
        doc.ul([str(n) for n in notes])
    if s.get("train_seconds") is not None:
        doc.p(f"Training time: {_fmt(s.get('train_seconds'), 1)} s.")


def _table1(doc: _Doc, sweep: tuple[list[dict[str, str]], Path] | None, root: Path) -> None:
    doc.h(2, "Table 1 — partial and complex criteria against ν and K1")
    doc.table(["ν", "K1", "K2", "Ē/E_max", "ε_min/ε", "C_min/C", "J"],
              [[f"{a:g}", str(b), str(c), f"{d:g}", f"{e:g}", f"{f:.3f}", f"{g:g}"] for a, b, c, d, e, f, g in PAPER_TABLE1],
              caption="Paper, Table 1 (KITTI-07, 3000 annealing iterations)")
    if sweep is None:
        doc.p("No ν × K1 sweep was run for this report (no `table.csv` under the results folder), so Table 1 "
              "is not redone here.")
        return
    rows, where = sweep
    try:
        from sparsenav.config import RootConfig

        nu0 = RootConfig().extractor.gscng.nu
        doc.p(f"ν is this implementation's GSCNG threshold; its scale is not the paper's (here the default ν = {nu0:g} "
              "is calibrated to grow K2 ≈ 21 in the 5x5 bank, the paper's optimum at ν = 0.7), so compare cells by K2.")
    except Exception:  # pragma: no cover - configuration not importable
        pass
    alias = {"ν": ("nu",), "K1": ("k1", "K1"), "K2": ("k2", "K2"), "Ē/E_max": ("e_ratio", "E_ratio", "e_bar_ratio"),
             "ε_min/ε": ("eps_ratio",), "C_min/C": ("c_ratio",), "J": ("j", "J"), "C": ("complexity", "c", "C"),
             "ε": ("eps",), "Ē": ("e_bar",), "seconds": ("seconds", "train_seconds")}
    keys = rows[0].keys()
    cols = [(h, next((a for a in al if a in keys), None)) for h, al in alias.items()]
    cols = [(h, k) for h, k in cols if k is not None]
    used = {k2 for _, k2 in cols}
    extra = [k for k in keys if k not in used and k != "best" and k != "traceback"
             and (k != "error" or any(r.get("error") for r in rows))]
    header = [h for h, _ in cols] + list(extra)

    def cell(r: dict[str, str], k: str) -> str:
        v = r.get(k, "")
        try:
            x = float(v)
        except (TypeError, ValueError):
            return str(v)
        return f"{x:g}" if k in ("nu", "k1", "K1", "k2", "K2") else (f"{x:.3g}" if abs(x) < 1e6 else f"{x:.4g}")

    best = None
    jkey = next((k for _, k in cols if k in ("j", "J")), None)
    if "best" in keys:
        best = next((i for i, r in enumerate(rows) if str(r.get("best")).lower() == "true"), None)
    elif jkey:
        try:
            best = max(range(len(rows)), key=lambda i: float(rows[i][jkey]))
        except (TypeError, ValueError):
            best = None
    out_rows = []
    for i, r in enumerate(rows):
        cells = [cell(r, k) for _, k in cols] + [str(r.get(k, "")) for k in extra]
        if i == best:
            cells[0] = f"**{cells[0]}** (best J)"
        out_rows.append(cells)
    doc.table(header, out_rows, caption=f"This implementation (from {where.relative_to(root) if where != root else '.'}/table.csv)")
    md = where / "table.md"
    if md.is_file():
        doc.p(f"The sweep's own table is in `{md.relative_to(root) if md.is_relative_to(root) else md}`.")


def _table2(doc: _Doc, protos: list[dict[str, Any]]) -> None:
    doc.h(2, "Table 2 — KITTI: proposed model vs ORB-100, and the corrector")
    doc.table(["sequence", "model t %", "model deg/100 m", "ORB-100 t %", "ORB-100 deg/100 m"],
              [[a, f"{b:g}", f"{c:g}", f"{d:g}", f"{e:g}"] for a, b, c, d, e in PAPER_TABLE2],
              caption="Paper, Table 2 (whole sequences, KITTI devkit lengths 100-800 m; the paper gives no corrector numbers)")
    doc.table(["frames", "lengths", "ORB-100 f2f, GT step scale", "ORB-2000 f2f", "ORB-SLAM3 mono 2000, Sim(3)"],
              [list(r) for r in REFERENCE_ORB],
              caption="Reference figures on ../shared/data (t_err % / r_err deg/100 m), measured independently (DESIGN.md §6)")
    kit = [s for s in protos if _is_kitti(s)]
    syn = [s for s in protos if _is_synthetic(s)]
    if not kit and not syn:
        doc.p("No KITTI protocol was run for this report.")
    if kit:
        doc.p("This implementation. The real frames in ../shared/data are the first 160-400 frames of each "
              "sequence (90-285 m), so the segment lengths are shorter than the paper's and each table says which. "
              "Learned rows count only frames never used for training, except the `paper` protocol, which (as the "
              "paper did) evaluates on a sequence whose first half was used for training; its note says so.")
        joint = []
        for s in kit:
            rows = _rows_by_method(s)
            joint.append([str(s.get("protocol")), _label(s.get("eval"))]
                         + [f"{_fmt(rows[m].get('t_err_pct'))} / {_fmt(rows[m].get('r_err_deg_per_100m'))}"
                            if m in rows else "–" for m in SIDE_BY_SIDE] + [_lengths(s.get("lengths_m"))])
        doc.table(["protocol", "eval frames", "ORB-100", "model", "corrector", "floor", "lengths"], joint,
                  caption="Side by side, t_err % / r_err deg/100 m (the paper's Table 2 layout plus corrector and floor)")
        for s in kit:
            _protocol_table(doc, s)
    if syn:
        doc.p("Synthetic flights (no real KITTI frames were available; exact ground truth):" if not kit else
              "Synthetic flights:")
        for s in syn:
            _protocol_table(doc, s)


def _table3(doc: _Doc, protos: list[dict[str, Any]]) -> None:
    doc.h(2, "Table 3 — other real sequences")
    doc.table(["sequence", "model t %", "model deg/100 m", "ORB-100 t %", "ORB-100 deg/100 m"],
              [[a, f"{b:g}", f"{c:g}", f"{d:g}", f"{e:g}"] for a, b, c, d, e in PAPER_TABLE3],
              caption="Paper, Table 3 (TUM outdoors)")
    other = [s for s in protos if not _is_kitti(s) and not _is_synthetic(s)]
    if not other:
        doc.p("No other real sequence with ground truth was given (the paper's TUM-outdoors sequences are not in "
              "../shared/data; its EuRoC clip barely moves), so Table 3 is not redone here.")
        return
    for s in other:
        _protocol_table(doc, s)


def _tag_protocols(protos: list[dict[str, Any]], demo: dict[str, Any] | None) -> dict[str, list[dict[str, Any]]]:
    tags: dict[str, list[dict[str, Any]]] = {"fig5": [], "fig6a": [], "fig6b": []}
    by_name = {str(s.get("protocol")): s for s in protos}
    dtags = (demo or {}).get("figures", {}) if isinstance(demo, dict) else {}
    for tag, names in dtags.items():
        for n in names if isinstance(names, list) else [names]:
            if n in by_name and tag in tags:
                tags[tag].append(by_name[n])
    if not tags["fig5"]:
        kit = [s for s in protos if _is_kitti(s)] or protos
        tags["fig5"] = kit[:1]
    if not tags["fig6a"] and not dtags:
        for s in protos:
            tr, ev = _label(s.get("train")), _label(s.get("eval"))
            if tr.split("[")[0] != ev.split("[")[0]:
                tags["fig6a"].append(s)
    return tags


def _stream_section(doc: _Doc, root: Path, figdir: Path) -> None:
    runs = [p.parent for p in _walk(root, "run.json", depth=2)]
    doc.h(2, "Real-time streaming run")
    if not runs:
        doc.p("No streaming run (`sparsenav run`) was found under the results folder.")
        return
    for d in runs:
        info = _read_json(d / "run.json") or {}
        met = _read_json(d / "metrics.json") or {}
        rel = d.relative_to(root)
        rows = [["source", str(info.get("source", "–"))], ["model mode", str(info.get("mode", "–"))],
                ["frames processed", _fmt(info.get("frames"))], ["skipped / dropped",
                f"{_fmt(info.get('n_skipped'))} / {_fmt(info.get('n_dropped'))}"],
                ["latency mean / p50 / p95 ms", f"{_fmt(info.get('ms_per_frame'), 1)} / "
                 f"{_fmt(info.get('latency_ms_p50'), 1)} / {_fmt(info.get('latency_ms_p95'), 1)}"]]
        if met:
            rows += [["t_err % / r_err deg/100 m", f"{_fmt(met.get('t_err_pct'))} / {_fmt(met.get('r_err_deg_per_100m'))}"],
                     ["segment lengths", _lengths(met.get("lengths_m"))], ["turn accuracy", _fmt(met.get("turn_acc"))]]
        doc.table(["item", "value"], rows, caption=f"Frame-by-frame run in `{rel}` (the loop of `sparsenav run`, "
                                                   f"JSON lines in `{rel}/frames.jsonl` when written)")
        fig = _copy_fig(d / "trajectory.png", figdir, f"stream_{str(rel).replace('/', '_')}.png")
        if fig:
            doc.img(fig, f"Streamed trajectory ({rel}) against ground truth")


# --- entry point ------------------------------------------------------------------------------------
def build_report(results_dir: str | Path, out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` (+ ``figures/``) into ``out_dir``."""
    root = Path(results_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figdir = out / "figures"
    demo = _read_json(root / "demo.json")
    demo = demo if isinstance(demo, dict) else None
    protos = _load_protocols(root)
    sweep = _load_sweep(root)
    hists = _load_histories(root, protos)
    tags = _tag_protocols(protos, demo)

    doc = _Doc()
    doc.h(1, "sparsenav report")
    doc.p("Reproduction of \"The Model and Training Algorithm of Compact Drone Autonomous Visual Navigation "
          "System\": convolutional sparse coding (GSCNG + OMP), orthogonal incremental ELM, boosted "
          "information-extreme turn classifier, simulated-annealing fine-tuning of J, against a monocular "
          "ORB-100 odometry, standalone and as a corrector of ORB.")
    doc.p(f"Generated {_dt.datetime.now().isoformat(timespec='seconds')} from `{root}`.")
    if demo:
        items = []
        if demo.get("data"):
            items.append(f"data: {demo['data']}")
        if demo.get("quick"):
            items.append("**reduced (quick) configuration**: numbers are a smoke test, not results")
        ai = demo.get("annealing_iterations")
        if isinstance(ai, dict) and ai:
            items.append("annealing iterations: " + ", ".join(f"{k} {v}" for k, v in ai.items()) + " (paper: 3000)"
                         + (" — reduced for the time budget of the main job" if min(ai.values()) < 3000 else ""))
        elif isinstance(ai, (int, float)):
            items.append(f"annealing iterations: {ai} (paper: 3000)"
                         + (" — reduced for the time budget of the main job" if ai < 3000 else ""))
        for n in demo.get("notes", []) or []:
            items.append(str(n))
        if items:
            doc.ul(items)

    _table1(doc, sweep, root)

    doc.h(2, "Fig. 4 — criterion against annealing iteration")
    rels = _j_curve(hists, figdir)
    if rels:
        for rel in rels:
            what = "Ē/E_max" if rel.endswith("annealing.png") else "J"
            doc.img(rel, f"{what} of the best state against simulated-annealing iteration, one line per training "
                         "(the paper's Fig. 4: Ē rises fast to ~1000 iterations and is flat after ~2500 of 3000)")
        for name, h in hists:
            y = h.get("best", h.get("j", h.get("value")))
            if y is not None and len(y):
                doc.p(f"{name}: {len(y) - 1} iterations, J {_fmt(y[0], 4)} -> {_fmt(np.nanmax(y), 4)}.")
    else:
        doc.p("No annealing history was found under the results folder (annealing disabled or not saved).")

    _table2(doc, protos)
    _table3(doc, protos)

    doc.h(2, "Fig. 5 — ORB-100, proposed model, corrector against ground truth")
    if tags["fig5"]:
        s = tags["fig5"][0]
        rel = _protocol_panels(s, figdir, "fig5_trajectories.png", ["orb100", "model", "corrector"],
                               f"{_label(s.get('eval'))}: (a) ORB-100 (b) model (c) corrector")
        if rel:
            doc.img(rel, f"Ground truth (dotted) and reconstructed (solid): (a) ORB-100, (b) model, (c) corrector — "
                         f"{s.get('protocol')}, evaluated on {_label(s.get('eval'))}")
        else:
            doc.p(f"The trajectories of {s.get('protocol')} were not found.")
    else:
        doc.p("No protocol results were found, so Fig. 5 is not redone here.")

    doc.h(2, "Fig. 6 — trained on one sequence, tested on another; then re-trained")
    any6 = False
    for tag, what in (("fig6a", "(a) trained on another sequence"), ("fig6b", "(b) after re-training on the new sequence")):
        for k, s in enumerate(tags[tag]):
            rel = _protocol_panels(s, figdir, f"{tag}_{k}.png", ["model", "corrector"],
                                   f"{what}: {_label(s.get('eval'))}")
            if rel:
                any6 = True
                rows = _rows_by_method(s)
                m = rows.get("model", {})
                doc.img(rel, f"{what} — {s.get('protocol')}: trained on {_label(s.get('train'))}, evaluated on "
                             f"{_label(s.get('eval'))}; model t_err {_fmt(m.get('t_err_pct'))} %")
    if not any6:
        doc.p("No cross-sequence protocol was run, so Fig. 6 is not redone here.")

    _stream_section(doc, root, figdir)

    doc.h(2, "Configuration, versions, machine, timings")
    mi = machine_info()
    doc.table(["item", "value"], [[k, str(v)] for k, v in mi.items()], caption="Machine")
    doc.table(["package", "version"], [[k, v] for k, v in package_versions().items()], caption="Versions")
    timing_rows = []
    if demo and isinstance(demo.get("timings_s"), dict):
        timing_rows += [[k, _fmt(v, 1)] for k, v in demo["timings_s"].items()]
    for s in protos:
        if s.get("train_seconds") is not None:
            timing_rows.append([f"train {s.get('protocol')}", _fmt(s.get("train_seconds"), 1)])
    if timing_rows:
        doc.table(["stage", "seconds"], timing_rows, caption="Timings (wall clock)")
    ms_rows = []
    for s in protos:
        for m, r in _rows_by_method(s).items():
            if r.get("ms_per_frame") is not None:
                ms_rows.append([str(s.get("protocol")), METHOD_NAMES.get(m, m), _fmt(r.get("ms_per_frame"), 1)])
    if ms_rows:
        doc.table(["protocol", "method", "ms per frame"], ms_rows, caption="Per-frame processing time")
    cfg_text = None
    if demo and demo.get("config_yaml"):
        cfg_text = str(demo["config_yaml"])
    else:
        for p in [root / "config.yaml"] + [s["_dir"] / "config.yaml" for s in protos]:
            if p.is_file():
                cfg_text = p.read_text(encoding="utf-8")
                break
    if cfg_text:
        doc.p("Configuration (root config, YAML):")
        doc.pre(cfg_text)
    else:
        doc.p("No configuration file was found beside the results.")

    md_path, html_path = out / "report.md", out / "report.html"
    atomic_write_text(md_path, doc.markdown())
    atomic_write_text(html_path, doc.html("sparsenav report"))
    return md_path, html_path
