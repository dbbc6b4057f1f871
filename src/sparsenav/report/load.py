"""Reading runs: only the folders the report is given, and their direct subfolders.

A *run* is one results folder: the main job's (``sparsenav demo --out RUN``), the
protocols' (``sparsenav loso`` / ``sparsenav protocol --out RUN``), a sweep's, the flight table's
(``sparsenav flights``), a ``sparsenav run`` output, or one protocol folder. ``load_run(RUN)`` reads, in ``RUN``
itself and in each direct subfolder (never deeper, never a parent):

- protocol folders: ``summary.json`` with ``rows`` (``experiments.protocols.run_protocol``),
  beside ``gt_poses_kitti.txt``, ``<method>/poses_kitti.txt``, ``trajectories.png``;
- the leave-one-sequence-out folder: ``summary.json`` with ``folds`` (``RUN/loso/``), whose
  ``<fold>/summary.json`` are protocol folders of their own;
- a sweep: ``table.csv`` (Table 1);
- the flight table: ``summary.json`` with ``protocol`` "flights" (``experiments.flights``);
- a streaming run: ``run.json`` (+ ``metrics.json``, ``trajectory.png``);
- the annealing history of each protocol's training (``annealing_history.json`` / ``.csv``,
  an ``annealing`` entry of the summary, or the ``history/*`` arrays of ``model.npz``,
  read with ``allow_pickle=False``);
- ``demo.json`` and ``config.yaml``.

Unreadable or damaged files are skipped (the report says what is absent); nothing here raises
for content. Decisions: a protocol is a *training-set result* when a training label and the
evaluation label name the same sequence with overlapping frame ranges (``07[0:80]`` and
``07[0:160]``); its models were *reused* when the summary says so (``models_from``) or it
trained nothing (``train_seconds`` 0 and no model file): the source is the protocol of the
same run with the same training data that has a model file.
"""

from __future__ import annotations

import csv
import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Protocol", "Loso", "Stream", "Sweep", "Run", "load_run", "load_runs", "training_overlap",
           "LOSO_METRICS"]

#: the row keys averaged over the folds when a loso summary has no ``mean_rows``
LOSO_METRICS = ("t_err_pct", "r_err_deg_per_100m", "ate_m", "turn_acc", "t_err_planar_pct", "r_err_planar_deg_per_100m")
_SKIP_DIRS = {"report", "figures", "cells", "__pycache__"}


@dataclass
class Protocol:
    """One protocol's results folder (``summary.json`` of ``run_protocol``)."""

    name: str
    dir: Path
    summary: dict[str, Any]
    display: str = ""
    training_set: str | None = None  # the evaluated frames that were used for training, if any
    reused_from: str | None = None
    history: dict[str, np.ndarray] | None = None

    @property
    def rows(self) -> dict[str, dict[str, Any]]:
        return {str(r.get("method")): r for r in self.summary.get("rows", []) if isinstance(r, dict)}

    @property
    def train(self) -> list[str]:
        t = self.summary.get("train", [])
        return [str(x) for x in (t if isinstance(t, list) else [t])]

    @property
    def eval(self) -> str:
        return str(self.summary.get("eval", ""))

    @property
    def notes(self) -> list[str]:
        n = self.summary.get("notes") or []
        return [str(x) for x in (n if isinstance(n, list) else [n])]

    @property
    def is_kitti(self) -> bool:
        return "kitti" in self.eval.lower() or "kitti" in self.name.lower()

    @property
    def is_synthetic(self) -> bool:
        return "synthetic" in self.eval.lower()


@dataclass
class Loso:
    """The leave-one-sequence-out results: one protocol per held-out fold, and their mean."""

    dir: Path
    summary: dict[str, Any]
    folds: list[str]
    fold_protocols: dict[str, Protocol]
    mean_rows: dict[str, dict[str, Any]]
    display: str = "loso"

    def fold_rows(self, fold: str) -> dict[str, dict[str, Any]]:
        p = self.fold_protocols.get(fold)
        return p.rows if p is not None else {}

    @property
    def methods(self) -> list[str]:
        seen: list[str] = []
        for f in self.folds:
            seen += [m for m in self.fold_rows(f) if m not in seen]
        seen += [m for m in self.mean_rows if m not in seen]
        return seen


@dataclass
class Stream:
    dir: Path
    info: dict[str, Any]
    metrics: dict[str, Any]


@dataclass
class Sweep:
    dir: Path
    rows: list[dict[str, str]]


@dataclass
class Run:
    """Everything the report reads from one run folder."""

    path: Path
    name: str
    demo: dict[str, Any] | None = None
    protocols: list[Protocol] = field(default_factory=list)
    loso: Loso | None = None
    sweeps: list[Sweep] = field(default_factory=list)
    streams: list[Stream] = field(default_factory=list)
    histories: list[tuple[str, dict[str, np.ndarray]]] = field(default_factory=list)
    config_text: str | None = None
    #: the flight table (``experiments.flights``: summary.json with protocol "flights") and its folder
    flights: dict[str, Any] | None = None
    flights_dir: Path | None = None

    def contents(self) -> str:
        """What was found, in a few words ("nothing the report uses" when empty)."""
        parts = []
        if self.demo:
            parts.append("the main job's demo.json")
        if self.loso:
            parts.append(f"leave-one-sequence-out ({len(self.loso.folds)} folds)")
        if self.protocols:
            parts.append(f"{len(self.protocols)} protocol{'s' if len(self.protocols) != 1 else ''} "
                         f"({', '.join(p.name for p in self.protocols)})")
        if self.sweeps:
            parts.append("a ν × K1 sweep")
        if self.streams:
            parts.append(f"{len(self.streams)} streaming run{'s' if len(self.streams) != 1 else ''}")
        if self.flights:
            parts.append(f"the flight table ({len(self.flights.get('flights', []))} flights)")
        return ", ".join(parts) if parts else "nothing the report uses"

    @property
    def empty(self) -> bool:
        return not (self.demo or self.loso or self.protocols or self.sweeps or self.streams or self.flights)


# --- files ---------------------------------------------------------------------------------------
def _read_json(p: Path) -> Any:
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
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


def _history_from_csv(p: Path) -> dict[str, np.ndarray] | None:
    try:
        with open(p, newline="", encoding="utf-8") as fh:
            rows = list(csv.DictReader(fh))
        h = {k: np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
             for k in (rows[0].keys() if rows else [])}
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return h if h and any(k in h for k in ("best", "value", "current", "j")) else None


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


def _history_of(d: Path, summary: dict[str, Any]) -> dict[str, np.ndarray] | None:
    h = _history_from(_read_json(d / "annealing_history.json"))
    if h is None:
        h = _history_from_csv(d / "annealing_history.csv")
    if h is None:
        h = _history_from(summary.get("annealing"))
    if h is None:
        h = _history_from_model(d / "model.npz")
    return h


# --- labels -----------------------------------------------------------------------------------------
_RANGE = re.compile(r"^(?P<name>.*?)(?:\[(?P<a>\d*):(?P<b>\d*)\])?$")


def _frames(lbl: str) -> tuple[str, int, int | None]:
    m = _RANGE.match(lbl.strip())
    if m is None:  # pragma: no cover - the pattern matches every string
        return lbl, 0, None
    a, b = m.group("a"), m.group("b")
    return m.group("name"), int(a) if a else 0, int(b) if b else None


def training_overlap(train: list[str], ev: str) -> str | None:
    """The evaluated frames that a training label also covers (``kitti/07[0:80]``), or None."""
    en, ea, eb = _frames(ev)
    for t in train:
        tn, ta, tb = _frames(t)
        if tn != en:
            continue
        lo = max(ea, ta)
        hi = tb if eb is None else (eb if tb is None else min(eb, tb))
        if hi is None or lo < hi:
            return f"{en}[{lo}:{'' if hi is None else hi}]"
    return None


# --- runs ----------------------------------------------------------------------------------------------
def _protocol(d: Path, s: dict[str, Any]) -> Protocol:
    p = Protocol(name=str(s.get("protocol") or d.name), dir=d, summary=s)
    p.display = p.name
    p.training_set = training_overlap(p.train, p.eval)
    p.history = _history_of(d, s)
    return p


def _loso(d: Path, s: dict[str, Any]) -> Loso:
    folds = [str(f) for f in s.get("folds", [])] if isinstance(s.get("folds"), list) else []
    if not folds:
        folds = sorted(c.name for c in d.iterdir() if c.is_dir() and (c / "summary.json").is_file())
    embedded = {}
    for fs in s.get("fold_summaries", []) or []:
        if isinstance(fs, dict) and isinstance(fs.get("rows"), list):
            embedded[str(fs.get("protocol", "")).rsplit("/", 1)[-1]] = fs
    protos: dict[str, Protocol] = {}
    for f in folds:
        fs = _read_json(d / f / "summary.json")
        if not (isinstance(fs, dict) and isinstance(fs.get("rows"), list)):
            fs = embedded.get(f)
        if fs is not None:
            fs = dict(fs)
            fs.setdefault("protocol", f"loso/{f}")
            protos[f] = _protocol(d / f, fs)
    mean = {str(r.get("method")): r for r in s.get("mean_rows", []) or [] if isinstance(r, dict)}
    if not mean and protos and len(protos) == len(folds):
        methods = [m for m in protos[folds[0]].rows if all(m in protos[f].rows for f in folds)]
        for m in methods:
            row: dict[str, Any] = {"method": m}
            for k in LOSO_METRICS:
                vals = [protos[f].rows[m].get(k) for f in folds]
                try:
                    row[k] = float(np.mean([float(v) for v in vals])) if all(v is not None for v in vals) else None
                except (TypeError, ValueError):
                    row[k] = None
            mean[m] = row
    return Loso(dir=d, summary=s, folds=folds, fold_protocols=protos, mean_rows=mean)


def _is_loso(s: Any) -> bool:
    return isinstance(s, dict) and ("folds" in s or s.get("protocol") == "loso") and not isinstance(s.get("rows"), list)


def load_run(path: str | Path, name: str | None = None, exclude: Path | None = None) -> Run:
    """Read one run folder (see the module docstring); ``exclude``: a folder to skip (the report's own)."""
    root = Path(path)
    run = Run(path=root, name=name or root.resolve().name or str(root))
    demo = _read_json(root / "demo.json")
    run.demo = demo if isinstance(demo, dict) else None
    ex = exclude.resolve() if exclude is not None else None
    cands = [root]
    try:
        cands += sorted(c for c in root.iterdir() if c.is_dir() and not c.name.startswith(".")
                        and c.name not in _SKIP_DIRS and (ex is None or c.resolve() != ex))
    except OSError:
        pass
    protos = []
    fold_dirs: set[Path] = set()
    for c in cands:
        if c in fold_dirs:  # RUN is a loso folder itself: its folds are read as the loso table's
            continue
        s = _read_json(c / "summary.json") if (c / "summary.json").is_file() else None
        if _is_loso(s) and run.loso is None:
            run.loso = _loso(c, s)
            fold_dirs = {c / f for f in run.loso.folds}
        elif isinstance(s, dict) and s.get("protocol") == "flights" and run.flights is None:
            run.flights, run.flights_dir = s, c
        elif isinstance(s, dict) and isinstance(s.get("rows"), list):
            protos.append(_protocol(c, s))
        if (c / "table.csv").is_file():
            try:
                with open(c / "table.csv", newline="", encoding="utf-8") as fh:
                    rows = list(csv.DictReader(fh))
            except (OSError, csv.Error, UnicodeDecodeError):
                rows = []
            if rows:
                run.sweeps.append(Sweep(c, rows))
        if (c / "run.json").is_file():
            info = _read_json(c / "run.json")
            if isinstance(info, dict):
                met = _read_json(c / "metrics.json")
                run.streams.append(Stream(c, info, met if isinstance(met, dict) else {}))
    order = [str(n) for n in (run.demo or {}).get("protocols", []) or []]
    protos.sort(key=lambda p: (order.index(p.name) if p.name in order else len(order), p.name))
    run.protocols = protos
    for p in protos:
        p.reused_from = _reused_from(p, protos)
    for p in protos + (list(run.loso.fold_protocols.values()) if run.loso else []):
        if p.history is not None:
            run.histories.append((p.name, p.history))
    if run.demo and run.demo.get("config_yaml"):
        run.config_text = str(run.demo["config_yaml"])
    else:
        for c in [root] + [p.dir for p in protos]:
            try:
                run.config_text = (c / "config.yaml").read_text(encoding="utf-8")
                break
            except (OSError, UnicodeDecodeError):
                continue
    return run


def _reused_from(p: Protocol, protos: list[Protocol]) -> str | None:
    given = p.summary.get("models_from")
    if given:
        return str(given)
    try:
        trained_nothing = float(p.summary.get("train_seconds")) == 0.0
    except (TypeError, ValueError):
        return None
    if not trained_nothing or (p.dir / "model.npz").is_file() or (p.dir / "corrector_model.npz").is_file():
        return None
    for q in protos:
        if q is not p and q.train == p.train and ((q.dir / "model.npz").is_file()
                                                  or (q.dir / "corrector_model.npz").is_file()):
            return q.name
    return "an earlier training"


def load_runs(paths: list[str | Path] | str | Path, exclude: Path | None = None) -> list[Run]:
    """Read each run folder given; with several runs, names are shown as ``RUN/protocol``."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    runs = []
    names: set[str] = set()
    for i, p in enumerate(paths):
        name = Path(p).resolve().name or str(p)
        if name in names:
            name = f"{name}#{i + 1}"
        names.add(name)
        runs.append(load_run(p, name=name, exclude=exclude))
    if len(runs) > 1:
        for r in runs:
            for p in r.protocols:
                p.display = f"{r.name}/{p.name}"
            if r.loso:
                r.loso.display = f"{r.name}/loso"
                for fp in r.loso.fold_protocols.values():
                    fp.display = f"{r.name}/{fp.name}"
            r.histories = [(f"{r.name}/{n}", h) for n, h in r.histories]
    return runs
