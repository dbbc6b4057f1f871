"""Real-data protocols: train, run beside ORB-100 and the constant-motion floor, write results.

``run_protocol`` trains the learned models (standalone, and the correctors when asked) on
the training specs, or reuses given models, runs them on the evaluation frames, runs the
ORB-100 baseline on exactly the same frames (scale: the ground-truth step length, "GT
step scale", labelled so), computes the constant-motion floor and writes::

    OUT/summary.json          protocol, train labels, eval label, lengths, rows, notes
    OUT/<method>/poses_kitti.txt, OUT/<method>/metrics.json
    OUT/gt_poses_kitti.txt, OUT/trajectories.png, OUT/<model>.npz

Methods (rows): ``model`` (standalone), ``corrector`` (corrector with the ORB-100 partner,
the paper's Fig. 1), ``corrector_flow`` (corrector with the flow-odometry partner),
``orb100`` (GT step scale), ``orb100_const`` and ``flow_const`` (each partner's unit motion
at the constant mean training speed, rotation outliers held: exactly what the corrector
sees, so a corrector against its ``_const`` row is what the correction learned), ``floor``,
``planar_truth`` (the ground truth's own planar steps integrated, ``geometry.planar_projection``).

**The planar metric.** The trajectory is planar (dx, dz, yaw, the paper's eq. 21-22), and KITTI's
ground truth is not: the road climbs and the car pitches and rolls, so even the exact planar
steps score a t_err and an r_err on the devkit metric (the ``planar_truth`` row: about 1.6 % and
6.4 deg/100 m on the 10-50 m segments of the loso folds). Every row therefore also carries the
errors against the planar truth (``t_err_planar_pct``, ``r_err_planar_deg_per_100m``, and
``planar`` in its ``metrics.json``): what the estimate got wrong of what a planar trajectory can
represent. The devkit metric stays the headline; the planar one says how much of it is the
representation. For a source with the body's attitude (a drone) the planar truth is its planar
level-frame truth (``geometry.planar_ground_truth``), the one ``run`` and ``flights`` judge it against.

``run_loso`` is the headline protocol ``loso``: each of 00[0:200], 03[0:400], 07[0:160] held
out in turn and trained on the other two, lengths 10-50 m; per fold a ``run_protocol``
folder and the mean over the folds in ``OUT/summary.json``.

Decisions:

- The **constant-motion floor** moves every frame by the mean ground-truth motion
  (dx, dz, yaw) of the original (not augmented) training sequences. Its **turn accuracy**
  is the majority-class floor: every frame gets the most frequent training class.
- Ground truth and every estimate start at the identity at the first evaluation frame.
- **Turn accuracy** compares the model's class (argmax of eq. 5) with the ground-truth
  labels of ``models.labels.turn_labels`` on the evaluation frames that have a full
  stack and a full look-ahead window; it is null for the odometry rows.
- The correctors' geometric inputs on the evaluation frames use no ground truth (unlike
  the ``orb100`` row, which borrows the GT step length).
- When a codes model and an ORB corrector are both trained, the corrector starts from the
  standalone model's annealed dictionaries (``fit(init=...)``), so the annealing runs once.
- OpenCV (through the data loaders, the ORB baseline and the motion front-end) and
  matplotlib (plots) are imported inside the functions that run them.

``PROTOCOLS`` holds the protocols as specs relative to a KITTI root
(``protocol_specs(name, root)``), and ``results_markdown`` writes the tables.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.config import RootConfig
from sparsenav.data.sources import SourceSpec
from sparsenav.errors import DataError, UsageError
from sparsenav.io.atomic import atomic_write_json

__all__ = [
    "DataSpec", "spec_to_dict", "load_training_data", "run_protocol", "run_loso", "mean_rows", "PROTOCOLS",
    "protocol_specs", "results_markdown", "run_protocols", "METHODS", "LOSO_FOLDS", "LOSO_LENGTHS",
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
    """Open and preprocess the sources (with the motion front-end's frames); with ``orb`` (default:
    a corrector with the ORB partner) also run ORB-100 on them.

    Returns ``(prepared, geometric)`` with ``geometric`` the per-sequence ORB unit motions or None.
    """
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.sources import open_sequences

    seqs = open_sequences(specs)
    prepared = [prepare(s, cfg.preprocess, progress=progress, motion=cfg.motion) for s in seqs]
    need = (cfg.training.mode == "corrector" and cfg.training.partner == "orb") if orb is None else orb
    geometric = None
    if need:
        from sparsenav.baseline.orb import run_orb

        geometric = [run_orb(s, cfg.baseline, progress=progress).unit_motions() for s in seqs]
    return prepared, geometric


def _rebase(poses: np.ndarray) -> np.ndarray:
    from sparsenav.geometry import inv_se3

    return inv_se3(poses[0]) @ poses


#: method -> (mode, partner, model file)
METHODS: dict[str, tuple[str, str | None, str]] = {
    "model": ("standalone", None, "model.npz"),
    "corrector": ("corrector", "orb", "corrector_model.npz"),
    "corrector_flow": ("corrector", "flow", "corrector_flow_model.npz"),
}


def _model_cfg(cfg: RootConfig, mode: str, partner: str | None, mirror: bool | None) -> RootConfig:
    c = cfg.model_copy(deep=True)
    c.training.mode = mode
    if partner is not None:
        c.training.partner = partner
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
    models_from: str | None = None,
) -> dict:
    """Run one protocol and write its results folder (see the module docstring).

    ``models``: ``{"model": NavigationModel | path, "corrector": ..., "corrector_flow": ...}`` to
    reuse trained models (``models_from`` names where they come from, for the report).
    """
    from sparsenav.baseline.orb import run_orb, scale_from_gt
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.sources import open_sequences
    from sparsenav.evaluation.metrics import evaluate_trajectory, kitti_errors
    from sparsenav.geometry import integrate_motions, planar_ground_truth, planar_projection
    from sparsenav.io.posefiles import write_kitti_poses
    from sparsenav.models.labels import turn_labels
    from sparsenav.training.frontends import motion_track
    from sparsenav.training.model import NavigationModel
    from sparsenav.training.samples import metric

    bad = [m for m in methods if m not in METHODS]
    if bad:
        raise UsageError(f"Unknown method(s) {', '.join(bad)}; choose from {', '.join(METHODS)}.")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    models = dict(models or {})
    notes = [note] if note else []
    train_labels = [getattr(s, "label", str(s)) for s in train_specs]
    eval_label = getattr(eval_spec, "label", str(eval_spec))
    t_train = 0.0

    # ---- training data (prepared frames; ORB unit motions when an ORB corrector is trained)
    to_train = [m for m in methods if m not in models]
    prepared = geometric = None
    if to_train:
        prepared, geometric = load_training_data(cfg, train_specs, progress=progress,
                                                 orb=any(METHODS[m][1] == "orb" for m in to_train))
    trained: dict[str, NavigationModel] = {}
    for m in methods:
        if m in models:
            obj = models[m]
            trained[m] = obj if isinstance(obj, NavigationModel) else NavigationModel.load(obj)
            continue
        mode, partner, fname = METHODS[m]
        t = time.perf_counter()
        mcfg = _model_cfg(cfg, mode, partner, mirror)
        base = trained.get("model")
        init = base if (mode == "corrector" and base is not None and base.uses_codes and "codes" in mcfg.training.features) else None
        model = NavigationModel(mcfg)
        model.name = f"{name}: {m}"
        model.fit(prepared, geometric if partner == "orb" else None, progress=progress, init=init)
        t_train += time.perf_counter() - t
        model.save(out / fname)
        trained[m] = model

    # ---- the floor: mean training motion of the original sequences
    ref = next(iter(trained.values()))
    floor_motion = np.asarray(ref.mean_motion_, float)

    # ---- evaluation frames
    (seq,) = open_sequences([eval_spec])
    if seq.poses is None:
        raise DataError(f"The evaluation sequence {seq.name} has no ground truth.")
    prep = prepare(seq, cfg.preprocess, progress=progress, motion=cfg.motion)
    gt = _rebase(np.asarray(seq.poses, float))
    write_kitti_poses(out / "gt_poses_kitti.txt", gt)
    # the truth a planar trajectory can represent (module docstring, "planar metric"): with the body's attitude its
    # planar level-frame truth (what ``run`` and ``flights`` judge a drone against), else the poses' planar steps
    att = getattr(seq, "attitudes", None)
    planar = (planar_projection(gt) if att is None
              else _rebase(planar_ground_truth(np.asarray(seq.poses, float), att, float(getattr(seq, "camera_tilt", 0.0)))))
    n = len(gt)
    orb = run_orb(seq, cfg.baseline, progress=progress)
    lab = cfg.labels
    gt_labels = np.asarray(turn_labels(gt, lab.lookahead, lab.thresholds_deg))
    rows, trajs = [], {}
    k1 = ref.k1

    def add(method: str, poses: np.ndarray, turns: np.ndarray | None, extra: dict) -> None:
        try:
            met = evaluate_trajectory(gt, poses, lengths=lengths, step=cfg.evaluation.step, align=cfg.evaluation.align)
        except DataError as e:
            met = {"error": str(e), "t_err_pct": None, "r_err_deg_per_100m": None, "ate_m": None}
        try:  # the drift alone (ATE and RPE are the devkit row's)
            ke = kitti_errors(planar, poses, lengths=lengths, step=cfg.evaluation.step)
            pm = {"t_err_pct": ke.t_err_pct, "r_err_deg_per_100m": ke.r_err_deg_per_100m, "per_length": ke.per_length}
            met["planar"] = pm
        except DataError:
            pm = {}
        acc = None
        if turns is not None:
            valid = np.arange(k1 - 1, max(k1 - 1, n - lab.lookahead))
            if len(valid):
                acc = float(np.mean(turns[valid] == gt_labels[valid]))
        d = out / method
        d.mkdir(exist_ok=True)
        write_kitti_poses(d / "poses_kitti.txt", poses)
        atomic_write_json(d / "metrics.json", {**met, "turn_acc": acc, **extra})
        rows.append({"method": method, "t_err_pct": met.get("t_err_pct"), "r_err_deg_per_100m": met.get("r_err_deg_per_100m"),
                     "ate_m": met.get("ate_m"), "turn_acc": acc, "frames": n,
                     "t_err_planar_pct": pm.get("t_err_pct"), "r_err_planar_deg_per_100m": pm.get("r_err_deg_per_100m"), **extra,
                     "per_length": met.get("per_length"), "path_length_m": met.get("path_length_m")})
        if method != "planar_truth":  # drawn, it would hide the ground truth's dotted line
            trajs[method] = poses

    for m, model in trained.items():
        g = orb.unit_motions() if model.partner == "orb" else None
        t = time.perf_counter()
        motions, turns, _ = model.predict_sequence(prep, geometric=g)
        ms = (time.perf_counter() - t) * 1000.0 / n
        s = model.summary_
        add(m, integrate_motions(motions), turns,
            {"k1": model.k1, "n_train_frames": s.get("n_samples"), "k2": s.get("k2"), "J": s.get("criterion", {}).get("j"),
             "features": model.feature_set, "partner": model.partner,
             "ms_per_frame": ms, "train_seconds": s.get("timings", {}).get("total_s")})
    add("orb100", orb.poses(scale_from_gt(gt)), None,
        {"scale": "gt step length", "n_failed": int(orb.n_failed), "ms_per_frame": float(orb.ms_per_frame), "n_train_frames": 0})
    speed = float(ref.mean_speed_)
    step_h = ref.step_heights(prep)  # g is in units of camera height
    g_prior = metric(ref.geometric_input(orb.unit_motions()), step_h)
    g_prior[0] = np.nan
    add("orb100_const", integrate_motions(g_prior), None,
        {"scale": f"constant mean training speed {speed:.3f} m/frame, rotation outliers held "
                  "(exactly the ORB corrector's geometric input)", "n_train_frames": 0})
    if "corrector_flow" in trained:  # the flow corrector's own input, from its own (memoised) motion track
        tr = motion_track(prep, trained["corrector_flow"].config, with_partner=True)
        fp = metric(ref.geometric_input(tr.partner.unit_motions()), step_h)
        fp[0] = np.nan
        add("flow_const", integrate_motions(fp), None,
            {"scale": f"constant mean training speed {speed:.3f} m/frame, rotation outliers held "
                      "(exactly the flow corrector's geometric input)", "n_failed": int(tr.partner.n_failed),
             "ms_per_frame": float(np.mean(tr.ms[1:]) + tr.partner.ms_per_frame), "n_train_frames": 0})
    fm = np.tile(floor_motion, (n, 1))
    fm[0] = np.nan
    majority = int(ref.summary_.get("turn_majority_class", 0))
    add("floor", integrate_motions(fm), np.full(n, majority),
        {"motion": floor_motion.tolist(), "n_train_frames": 0,
         "turn": f"majority training class {majority} for every frame"})
    add("planar_truth", planar, None,
        {"n_train_frames": 0, "what": "the ground truth's own planar motion (dx, dz, yaw of every step) integrated: "
                                      "the lowest error a planar trajectory can have against the 6-DoF truth"})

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
        "features": ref.feature_set,
    }
    if models_from:
        summary["models_from"] = models_from
    atomic_write_json(out / "summary.json", summary)
    return summary


#: the leave-one-sequence-out folds: held-out sequence -> frames (the headline protocol)
LOSO_FOLDS: dict[str, tuple[int, int]] = {"00": (0, 200), "03": (0, 400), "07": (0, 160)}
LOSO_LENGTHS = [10.0, 20.0, 30.0, 40.0, 50.0]


def mean_rows(fold_summaries: list[dict]) -> list[dict]:
    """Rows with the mean of every numeric metric over the folds (methods present in every fold)."""
    methods = [r["method"] for r in fold_summaries[0]["rows"]]
    out = []
    for m in methods:
        rs = [next((r for r in s["rows"] if r["method"] == m), None) for s in fold_summaries]
        if any(r is None for r in rs):
            continue
        row: dict[str, Any] = {"method": m}
        for key in ("t_err_pct", "r_err_deg_per_100m", "ate_m", "turn_acc", "t_err_planar_pct", "r_err_planar_deg_per_100m"):
            vals = [r.get(key) for r in rs]
            row[key] = None if any(v is None for v in vals) else float(np.mean(vals))
        row["frames"] = int(sum(r.get("frames") or 0 for r in rs))
        row["n_train_frames"] = int(sum(r.get("n_train_frames") or 0 for r in rs))
        out.append(row)
    return out


def run_loso(kitti_root: str | Path | None, cfg: RootConfig, out_dir: str | Path, progress: bool = True,
             methods: tuple[str, ...] = ("model", "corrector", "corrector_flow"),
             folds: dict[str, Any] | None = None, lengths: list[float] | None = None) -> dict:
    """The ``loso`` protocol (module docstring): ``OUT/<fold>/`` per held-out sequence and ``OUT/summary.json``.

    ``folds``: fold name -> the ``DataSpec`` held out (each trained on all the others); default
    ``LOSO_FOLDS`` of the KITTI root ``kitti_root``.
    """
    if folds is None:
        if kitti_root is None:
            raise UsageError("run_loso needs a KITTI root or the fold specifications.")
        folds = {s: _kitti(kitti_root, s, a, b) for s, (a, b) in LOSO_FOLDS.items()}
    if len(folds) < 2:
        raise UsageError("Leaving one sequence out needs at least two sequences.")
    lengths = list(lengths or LOSO_LENGTHS)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    done = []
    for held, spec in folds.items():
        train = [sp for name, sp in folds.items() if name != held]
        s = run_protocol(f"loso/{held}", train, spec, cfg, out / held, lengths,
                         progress=progress, methods=methods,
                         note=f"leave one sequence out: trained on {' + '.join(t.label for t in train)}, "
                              f"{held} never seen in training")
        done.append(s)
    summary = {
        "protocol": "loso",
        "folds": list(folds),
        "lengths_m": lengths,
        "fold_summaries": done,
        "mean_rows": mean_rows(done),
        "features": cfg.training.features,
        "notes": ["each fold: trained on the other two sequences (augmentation "
                  f"{'mirror, ' if cfg.augment.mirror else ''}skip {cfg.augment.skip}), evaluated on frames it never saw",
                  "orb100 uses the ground-truth step length as its scale (GT step scale)"],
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
        parts.append("| method | t_err % | r_err deg/100 m | planar truth: t_err % | r_err | ATE m | turn acc | frames | "
                     "train frames |")
        parts.append("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
        for r in s["rows"]:
            acc = "n/a" if r.get("turn_acc") is None else f"{100 * r['turn_acc']:.1f} %"
            parts.append(f"| {r['method']} | {_fmt(r['t_err_pct'])} | {_fmt(r['r_err_deg_per_100m'])} | "
                         f"{_fmt(r.get('t_err_planar_pct'))} | {_fmt(r.get('r_err_planar_deg_per_100m'))} | "
                         f"{_fmt(r['ate_m'])} | {acc} | {r['frames']} | {r.get('n_train_frames') or 0} |")
        for n in s.get("notes", []):
            parts.append(f"\n- {n}")
        parts.append("")
    return "\n".join(parts) + "\n"


#: the methods of each protocol when none are asked for
DEFAULT_METHODS = {"loso": ("model", "corrector", "corrector_flow"), "other": ("model", "corrector")}


def run_protocols(names: list[str], kitti_root: str | Path, cfg: RootConfig, out_dir: str | Path,
                  methods: tuple[str, ...] | None = None, progress: bool = True) -> list[dict]:
    """The named protocols of ``PROTOCOLS`` in order, each in ``OUT/<name>/``, and ``OUT/results.md``.

    ``paper-unseen`` reuses the models of ``paper`` when that ran first into the same folder
    (its note says so)."""
    from sparsenav.io.atomic import atomic_write_text

    out = Path(out_dir)
    done: list[dict] = []
    for name in names:
        train, ev, lengths, p = protocol_specs(name, kitti_root)
        reuse = None
        if name == "paper-unseen" and (out / "paper" / "model.npz").is_file():
            reuse = {"model": out / "paper" / "model.npz"}
            if (out / "paper" / "corrector_model.npz").is_file():
                reuse["corrector"] = out / "paper" / "corrector_model.npz"
        s = run_protocol(name, train, ev, cfg, out / name, lengths, models=reuse, methods=methods or DEFAULT_METHODS["other"],
                         mirror=p["mirror"], note=p["note"], progress=progress,
                         models_from=str(out / "paper") if reuse else None)
        done.append(s)
        atomic_write_text(out / "results.md", results_markdown(done))
    return done
