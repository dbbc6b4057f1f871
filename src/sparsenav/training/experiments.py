"""Real-data protocols: train, run beside ORB-100 and the constant-motion floor, write results.

``run_protocol`` trains the learned model (standalone, and the corrector when asked) on
the training specs, or reuses given models, runs it on the evaluation frames, runs the
ORB-100 baseline on exactly the same frames (scale: the ground-truth step length, "GT
step scale", labelled so), computes the constant-motion floor and writes::

    OUT/summary.json          protocol, train labels, eval label, lengths, rows, notes
    OUT/<method>/poses_kitti.txt, OUT/<method>/metrics.json   (model, corrector, orb100, orb100_const, floor)
    OUT/gt_poses_kitti.txt, OUT/trajectories.png, OUT/model.npz (+ OUT/corrector_model.npz)

Decisions:

- The **constant-motion floor** moves every frame by the mean ground-truth motion
  (dx, dz, yaw) of the original (not augmented) training sequences.
- Ground truth and every estimate start at the identity at the first evaluation frame.
- **Turn accuracy** compares the model's class (argmax of eq. 5) with the ground-truth
  labels of ``models.labels.turn_labels`` on the evaluation frames that have a full
  stack and a full look-ahead window; it is null for ORB and the floor.
- The corrector's geometric input on the evaluation frames is ORB-100's unit motion:
  it uses no ground truth (unlike the ORB row, which borrows the GT step length). The
  extra row ``orb100_const`` is ORB-100 scaled by the constant mean training speed, with its
  rotation outliers held as in ``NavigationModel.geometric_prior``, i.e.
  exactly the corrector's input: the corrector's gain over it is what it learned.
- When both are trained, the corrector starts from the standalone model's annealed
  dictionaries (``fit(init=...)``, decision rules re-trained on the corrector's targets),
  so the annealing runs once per protocol.
- This module is part of the training package but only imports OpenCV (through the data
  loaders and the ORB baseline) and matplotlib (plots) inside the functions that run them.

``PROTOCOLS`` holds the protocols of the issue as specs relative to a KITTI root
(``protocol_specs(name, root)``), and ``results_markdown`` writes the tables.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.config import RootConfig
from sparsenav.data.sources import SourceSpec
from sparsenav.errors import DataError, UsageError
from sparsenav.io.atomic import atomic_write_json

__all__ = [
    "DataSpec", "spec_to_dict", "load_training_data", "run_protocol", "PROTOCOLS", "protocol_specs",
    "results_markdown", "main",
]


#: The data-source specification of the training code is the one ``data.sources`` opens.
DataSpec = SourceSpec


def spec_to_dict(spec: Any) -> dict:
    """A source spec (``SourceSpec`` or a dict of its fields) as a plain JSON-able dict."""
    if isinstance(spec, SourceSpec):
        return spec.as_dict()
    if isinstance(spec, dict):
        names = {f.name for f in dataclasses.fields(SourceSpec)}
        return SourceSpec(**{k: v for k, v in spec.items() if k in names}).as_dict()
    raise UsageError(f"Not a data source specification: {spec!r}.")


def _kitti(root: str | Path, seq: str, a: int | None = None, b: int | None = None) -> DataSpec:
    return DataSpec("kitti", path=str(root), sequence=seq, frames=(a, b))


#: The protocols of the issue: training ranges, evaluation range, segment lengths (m).
PROTOCOLS: dict[str, dict] = {
    "paper": {"train": [("07", 0, 80)], "eval": ("07", 0, 160), "lengths": [10, 20, 30, 40, 50, 60, 70, 80],
              "mirror": False, "note": "the paper's protocol: evaluation frames 0:80 were used for training"},
    "paper-unseen": {"train": [("07", 0, 80)], "eval": ("07", 80, 160), "lengths": [10, 20, 30],
                     "mirror": False, "note": "the unseen half of the paper protocol (same model)"},
    "heldout": {"train": [("00", None, None), ("03", None, None), ("07", 0, 80)], "eval": ("07", 80, 160),
                "lengths": [10, 20, 30], "mirror": False, "note": ""},
    "heldout-mirror": {"train": [("00", None, None), ("03", None, None), ("07", 0, 80)], "eval": ("07", 80, 160),
                       "lengths": [10, 20, 30], "mirror": True, "note": "with horizontal-mirror augmentation"},
    "long": {"train": [("03", 0, 200), ("00", None, None), ("07", None, None)], "eval": ("03", 200, 400),
             "lengths": [100, 200], "mirror": False, "note": "standard KITTI lengths"},
}


def protocol_specs(name: str, kitti_root: str | Path) -> tuple[list[DataSpec], DataSpec, list[float], dict]:
    if name not in PROTOCOLS:
        raise UsageError(f"Unknown protocol {name!r}; choose one of {', '.join(PROTOCOLS)}.")
    p = PROTOCOLS[name]
    train = [_kitti(kitti_root, s, a, b) for s, a, b in p["train"]]
    s, a, b = p["eval"]
    return train, _kitti(kitti_root, s, a, b), [float(x) for x in p["lengths"]], p


def load_training_data(cfg: RootConfig, specs: list, progress: bool = True, orb: bool | None = None):
    """Open and preprocess the sources; in corrector mode (or ``orb=True``) also run ORB on them.

    Returns ``(prepared, geometric)`` with ``geometric`` the per-sequence ORB unit motions or None.
    """
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.sources import open_sequences

    seqs = open_sequences(specs)
    prepared = [prepare(s, cfg.preprocess, progress=progress) for s in seqs]
    need = (cfg.training.mode == "corrector") if orb is None else orb
    geometric = None
    if need:
        from sparsenav.baseline.orb import run_orb

        geometric = [run_orb(s, cfg.baseline, progress=progress).unit_motions() for s in seqs]
    return prepared, geometric


def _rebase(poses: np.ndarray) -> np.ndarray:
    from sparsenav.geometry import inv_se3

    return inv_se3(poses[0]) @ poses


def _model_cfg(cfg: RootConfig, mode: str, mirror: bool | None) -> RootConfig:
    c = cfg.model_copy(deep=True)
    c.training.mode = mode
    if mirror is not None:
        c.augment.mirror = bool(mirror)
    return RootConfig.model_validate(c.model_dump())


def run_protocol(
    name: str,
    train_specs: list,
    eval_spec: Any,
    cfg: RootConfig,
    out_dir: str | Path,
    lengths: list[float] | None,
    progress: bool = True,
    models: dict[str, Any] | None = None,
    methods: tuple[str, ...] = ("model", "corrector"),
    mirror: bool | None = None,
    note: str = "",
) -> dict:
    """Run one protocol and write its results folder (see the module docstring).

    ``models``: ``{"model": NavigationModel | path, "corrector": ...}`` to reuse trained models.
    """
    from sparsenav.baseline.orb import run_orb, scale_from_gt
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.sources import open_sequences
    from sparsenav.evaluation.metrics import evaluate_trajectory
    from sparsenav.geometry import integrate_motions
    from sparsenav.io.posefiles import write_kitti_poses
    from sparsenav.models.labels import turn_labels
    from sparsenav.training.pipeline import NavigationModel

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    models = dict(models or {})
    notes = [note] if note else []
    train_labels = [getattr(s, "label", str(s)) for s in train_specs]
    eval_label = getattr(eval_spec, "label", str(eval_spec))
    t_train = 0.0

    # ---- training data (prepared frames; ORB unit motions when a corrector is trained)
    need_train = any(m not in models for m in methods)
    prepared = geometric = None
    if need_train:
        prepared, geometric = load_training_data(cfg, train_specs, progress=progress, orb="corrector" in methods and "corrector" not in models)
    trained: dict[str, NavigationModel] = {}
    for m in methods:
        if m in models:
            obj = models[m]
            trained[m] = obj if isinstance(obj, NavigationModel) else NavigationModel.load(obj)
            continue
        mode = "standalone" if m == "model" else "corrector"
        t = time.perf_counter()
        init = trained.get("model") if mode == "corrector" else None  # keep the annealed dictionaries
        model = NavigationModel(_model_cfg(cfg, mode, mirror)).fit(
            prepared, geometric if mode == "corrector" else None, progress=progress, init=init)
        t_train += time.perf_counter() - t
        model.save(out / ("model.npz" if m == "model" else "corrector_model.npz"))
        trained[m] = model

    # ---- the floor: mean training motion of the original sequences
    ref = next(iter(trained.values()))
    floor_motion = np.asarray(ref.mean_motion_, float)

    # ---- evaluation frames
    (seq,) = open_sequences([eval_spec])
    if seq.poses is None:
        raise DataError(f"The evaluation sequence {seq.name} has no ground truth.")
    prep = prepare(seq, cfg.preprocess, progress=progress)
    gt = _rebase(np.asarray(seq.poses, float))
    write_kitti_poses(out / "gt_poses_kitti.txt", gt)
    n = len(gt)
    orb = run_orb(seq, cfg.baseline, progress=progress)
    lab = cfg.labels
    gt_labels = np.asarray(turn_labels(gt, lab.lookahead, lab.thresholds_deg))
    rows, trajs = [], {}

    def add(method: str, poses: np.ndarray, turns: np.ndarray | None, extra: dict) -> None:
        try:
            met = evaluate_trajectory(gt, poses, lengths=lengths, step=cfg.evaluation.step, align=cfg.evaluation.align)
        except DataError as e:
            met = {"error": str(e), "t_err_pct": None, "r_err_deg_per_100m": None, "ate_m": None}
        acc = None
        if turns is not None:
            k1 = extra.get("k1", 1)
            valid = np.arange(k1 - 1, max(k1 - 1, n - lab.lookahead))
            if len(valid):
                acc = float(np.mean(turns[valid] == gt_labels[valid]))
        d = out / method
        d.mkdir(exist_ok=True)
        write_kitti_poses(d / "poses_kitti.txt", poses)
        atomic_write_json(d / "metrics.json", {**met, "turn_acc": acc, **extra})
        rows.append({"method": method, "t_err_pct": met.get("t_err_pct"), "r_err_deg_per_100m": met.get("r_err_deg_per_100m"),
                     "ate_m": met.get("ate_m"), "turn_acc": acc, "frames": n, **extra,
                     "per_length": met.get("per_length"), "path_length_m": met.get("path_length_m")})
        trajs[method] = poses

    for m, model in trained.items():
        g = orb.unit_motions() if model.mode == "corrector" else None
        t = time.perf_counter()
        motions, turns, _ = model.predict_sequence(prep, geometric=g)
        ms = (time.perf_counter() - t) * 1000.0 / n
        s = model.summary_
        add(m, integrate_motions(motions), turns,
            {"k1": model.k1, "n_train_frames": s.get("n_samples"), "k2": s.get("k2"), "J": s.get("criterion", {}).get("j"),
             "ms_per_frame": ms, "train_seconds": s.get("timings", {}).get("total_s")})
    add("orb100", orb.poses(scale_from_gt(gt)), None,
        {"scale": "gt step length", "n_failed": int(orb.n_failed), "ms_per_frame": float(orb.ms_per_frame), "n_train_frames": 0})
    speed = float(ref.mean_speed_)
    g_prior = ref.geometric_prior(orb.unit_motions())
    g_prior[0] = np.nan
    add("orb100_const", integrate_motions(g_prior), None,
        {"scale": f"constant mean training speed {speed:.3f} m/frame, rotation outliers held "
                  "(exactly the corrector's geometric input)", "n_train_frames": 0})
    fm = np.tile(floor_motion, (n, 1))
    fm[0] = np.nan
    add("floor", integrate_motions(fm), None, {"motion": floor_motion.tolist(), "n_train_frames": 0})

    try:
        from sparsenav.plots import plot_trajectory_panels

        plot_trajectory_panels(out / "trajectories.png", gt, trajs, title=f"{name}: {eval_label}")
    except Exception as e:  # a plot never loses the numbers
        notes.append(f"trajectory plot failed: {type(e).__name__}: {e}")
    summary = {
        "protocol": name,
        "train": train_labels,
        "eval": eval_label,
        "lengths_m": lengths,
        "train_seconds": t_train,
        "rows": rows,
        "notes": notes + ["orb100 uses the ground-truth step length as its scale (GT step scale)"],
        "mirror": bool(mirror) if mirror is not None else cfg.augment.mirror,
    }
    atomic_write_json(out / "summary.json", summary)
    return summary


def _fmt(x: Any, nd: int = 2) -> str:
    if x is None or (isinstance(x, float) and not np.isfinite(x)):
        return "n/a"
    return f"{x:.{nd}f}"


def results_markdown(summaries: list[dict]) -> str:
    """One Markdown table per protocol summary (as written by ``run_protocol``)."""
    parts = []
    for s in summaries:
        lens = ", ".join(f"{x:g}" for x in (s.get("lengths_m") or []))
        parts.append(f"#### {s['protocol']}: train {' + '.join(s['train'])} -> eval {s['eval']} (lengths {lens} m)\n")
        parts.append("| method | t_err % | r_err deg/100 m | ATE m | turn acc | frames | train frames |")
        parts.append("| --- | --- | --- | --- | --- | --- | --- |")
        for r in s["rows"]:
            acc = "n/a" if r.get("turn_acc") is None else f"{100 * r['turn_acc']:.1f} %"
            parts.append(f"| {r['method']} | {_fmt(r['t_err_pct'])} | {_fmt(r['r_err_deg_per_100m'])} | "
                         f"{_fmt(r['ate_m'])} | {acc} | {r['frames']} | {r.get('n_train_frames') or 0} |")
        for n in s.get("notes", []):
            parts.append(f"\n- {n}")
        parts.append("")
    return "\n".join(parts) + "\n"


def main(argv: list[str] | None = None) -> None:
    """``python -m sparsenav.training.experiments --kitti ROOT --out DIR [--protocol NAME ...] [--set k=v ...]``."""
    import argparse

    from sparsenav.config import load_config
    from sparsenav.io.atomic import atomic_write_text

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--kitti", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--protocol", action="append", default=None)
    ap.add_argument("--config", default=None)
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--methods", default="model,corrector")
    a = ap.parse_args(argv)
    cfg = load_config(a.config, a.set)
    names = a.protocol or list(PROTOCOLS)
    methods = tuple(m for m in a.methods.split(",") if m)
    out = Path(a.out)
    done: list[dict] = []
    for name in names:
        train, ev, lengths, p = protocol_specs(name, a.kitti)
        reuse = None
        if name == "paper-unseen" and (out / "paper" / "model.npz").is_file():
            reuse = {"model": out / "paper" / "model.npz"}
            if (out / "paper" / "corrector_model.npz").is_file():
                reuse["corrector"] = out / "paper" / "corrector_model.npz"
        s = run_protocol(name, train, ev, cfg, out / name, lengths, models=reuse, methods=methods,
                         mirror=p["mirror"], note=p["note"])
        done.append(s)
        atomic_write_text(out / "results.md", results_markdown(done))
        print(json.dumps({"protocol": name, "rows": [{k: r[k] for k in ("method", "t_err_pct", "r_err_deg_per_100m", "ate_m", "turn_acc")} for r in s["rows"]]}))


if __name__ == "__main__":
    main()
