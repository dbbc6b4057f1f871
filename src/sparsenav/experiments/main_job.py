"""The main job (``sparsenav demo``): train, run, evaluate, report — the README's first command.

``run_main_job(out_dir, kitti_root=None, quick=False, ...)``:

1. finds the real KITTI frames (``--kitti ROOT``, else ``../shared/data/kitti``
   relative to the project root or the working directory, or ``$SPARSENAV_SHARED_DATA``);
   without them it uses the built-in synthetic flights;
2. runs the headline protocol ``loso`` with the default configuration (motion features):
   each of 00[0:200], 03[0:400], 07[0:160] held out in turn and trained on the other two
   (``experiments.protocols.run_loso``; standalone model, both correctors, ORB-100, the
   partners' inputs and the constant-motion floor on the same frames);
3. runs the paper's protocols with the paper's configuration (``--preset paper``: sparse
   codes, annealing) with ``experiments.protocols.run_protocol`` (each: standalone model and
   the ORB-100 corrector, ORB-100 and the constant-motion floor on the same frames):

   - ``paper``: train 07[0:80], evaluate 07[0:160] (the paper's protocol, Fig. 5; a
     training-set result);
   - ``paper-unseen``: the same models on the unseen half 07[80:160];
   - ``heldout``: train 00 + 03 + 07[0:80], evaluate 07[80:160];
   - ``cross``: the ``paper`` models on another sequence, 00[100:200] (Fig. 6a);
   - ``retrain``: re-trained on 00[0:100], evaluated on 00[100:200] (Fig. 6b);

4. a small ν × K1 sweep (Table 1) on 07[0:80] with reduced annealing (paper preset);
   then the flight table (``experiments.flights``): the default model trained on every shared
   KITTI sequence, flown on the synthetic flights at 1.6, 5 and 10 m and like a drone, with and
   without the height input;
5. streams a held-out sequence through loso's flow corrector with the real-time loop
   (``runtime.stream``; latency, same files as ``sparsenav run``);
6. writes ``demo.json`` and the report (``out_dir/report/report.md`` and ``.html``).

Decisions: the time budget (20 min on 2 cores) is met by reducing the annealing
iterations of the larger trainings (``MAIN_JOB_ANNEALING``: the paper protocol keeps
the paper's 3000, Fig. 4), the sweep's grid (``training.sweep.nus`` × K1 3/5) and iterations,
and the GSCNG patch count and node cap (``MAIN_JOB_OVERRIDES``); the report states all
of them. ``quick`` is a smoke-test configuration (tiny
images and synthetic flights, a handful of iterations) that runs in well under a
minute; its numbers mean nothing and the report says so. Each stage is timed.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sparsenav.config import RootConfig, apply_overrides, load_config, user_sets_key
from sparsenav.errors import UsageError
from sparsenav.io.atomic import atomic_write_json, atomic_write_text

__all__ = ["run_main_job", "find_kitti", "main_job_config", "MAIN_JOB_ANNEALING"]

PROJECT_ROOT = Path(__file__).resolve().parents[2]
#: annealing iterations per protocol of the main job (paper: 3000 everywhere); the paper protocol keeps
#: the paper's 3000 (Fig. 4), the larger trainings get fewer to fit the 20-minute budget on 2 cores
MAIN_JOB_ANNEALING = {"paper": 3000, "heldout": 300, "retrain": 1000}
DEFAULT_ANNEALING = 300
SWEEP_ANNEALING = 300
#: the main job's reductions for its time budget (the report lists them)
MAIN_JOB_OVERRIDES = [
    "extractor.gscng.n_patches=8000",
    "extractor.gscng.max_nodes=64",
]
QUICK_OVERRIDES = [
    "preprocess.width=48", "preprocess.height=48", "motion.width=96",
    "extractor.gscng.n_patches=600", "extractor.gscng.max_epochs=2", "extractor.gscng.max_nodes=24",
    "elm.max_hidden=40", "classifier.n_estimators=3", "labels.n_per_class=8",
    "training.annealing.epochs_max=4", "training.annealing.elm_hidden=20",
]


def find_kitti(kitti_root: str | Path | None) -> Path | None:
    """The KITTI root to use: the given one (must exist), else ../shared/data/kitti if present."""
    if kitti_root is not None:
        p = Path(kitti_root)
        if not (p / "sequences").is_dir():
            raise UsageError(f"--kitti {p} is not a KITTI odometry root (no sequences/ folder).")
        return p
    cands = []
    if os.environ.get("SPARSENAV_SHARED_DATA"):
        cands.append(Path(os.environ["SPARSENAV_SHARED_DATA"]) / "kitti")
    cands += [PROJECT_ROOT.parent / "shared" / "data" / "kitti", Path.cwd().parent / "shared" / "data" / "kitti",
              Path.cwd() / "shared" / "data" / "kitti"]
    for c in cands:
        if (c / "sequences").is_dir() and (c / "poses").is_dir():
            return c.resolve()
    return None


def main_job_config(base: RootConfig | None, quick: bool, *, config_file: str | Path | None = None,
                    overrides: Sequence[str] = (), preset: str | None = None) -> RootConfig:
    """The main job's configuration.

    - ``base``, a whole ``RootConfig`` (the Python API): used as it is, with the ``preset``
      and the quick reductions on top when given.
    - Otherwise: the defaults, then the main job's reductions (``MAIN_JOB_OVERRIDES``, or
      ``QUICK_OVERRIDES`` when ``quick``), then the user's YAML file and ``--set`` values. A
      value the user gives wins; every reduction the user does not touch stays, so that, e.g.,
      ``--set baseline.estimator=magsac`` changes the estimator and nothing else.
    - ``preset``: a named preset (``config.PRESETS``) under all of them; the main job runs
      ``loso`` without one and the paper's protocols with ``paper``.
    """
    from sparsenav.config import preset_overrides

    if base is not None:
        data = apply_overrides(base.model_dump(mode="json"), preset_overrides(preset) + (list(QUICK_OVERRIDES) if quick else []))
        return RootConfig.model_validate(data)
    reductions = QUICK_OVERRIDES if quick else MAIN_JOB_OVERRIDES
    return load_config(config_file, list(overrides), base_overrides=reductions, preset=preset)


def _kitti_plan(root: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    from sparsenav.experiments.protocols import DataSpec

    def k(seq: str, a: int | None = None, b: int | None = None) -> DataSpec:
        return DataSpec("kitti", path=str(root), sequence=seq, frames=(a, b))

    protos = [
        dict(name="paper", train=[k("07", 0, 80)], eval=k("07", 0, 160), lengths=[10, 20, 30, 40, 50, 60, 70, 80],
             note="the paper's protocol: trained on the first half of 07, evaluated on all of it (frames 0:80 were "
                  "seen in training)"),
        dict(name="paper-unseen", train=[k("07", 0, 80)], eval=k("07", 80, 160), lengths=[10, 20, 30],
             reuse="paper", note="the same models on the unseen half of 07 only"),
        dict(name="heldout", train=[k("00"), k("03"), k("07", 0, 80)], eval=k("07", 80, 160), lengths=[10, 20, 30],
             note="trained on 00, 03 and 07[0:80]; evaluated on unseen frames 07[80:160]"),
        dict(name="cross", train=[k("07", 0, 80)], eval=k("00", 100, 200), lengths=[10, 20, 30, 40, 50, 60],
             reuse="paper", note="trained on 07[0:80], tested on another sequence (Fig. 6a analogue)"),
        dict(name="retrain", train=[k("00", 0, 100)], eval=k("00", 100, 200), lengths=[10, 20, 30, 40, 50, 60],
             note="re-trained on the new sequence 00[0:100], tested on 00[100:200] (Fig. 6b analogue)"),
    ]
    sweep = dict(train=[k("07", 0, 80)], nus=None, k1s=[3, 5])  # nus: training.sweep.nus
    return protos, sweep


#: loso folds on the synthetic flights (no KITTI): each flight held out in turn
LOSO_LENGTHS_SYNTHETIC = [10.0, 20.0, 30.0, 40.0]
LOSO_LENGTHS_QUICK = [5.0, 10.0]


def _kitti_loso(root: Path) -> dict[str, Any]:
    from sparsenav.experiments.protocols import LOSO_FOLDS, DataSpec

    return {s: DataSpec("kitti", path=str(root), sequence=s, frames=ab) for s, ab in LOSO_FOLDS.items()}


def _synthetic_loso(quick: bool) -> dict[str, Any]:
    from sparsenav.experiments.protocols import DataSpec

    n = 70 if quick else 300
    return {f"flight{k}": DataSpec("synthetic", length=n, seed=k) for k in (1, 2, 3)}


def _synthetic_plan(quick: bool) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    from sparsenav.experiments.protocols import DataSpec

    n = 70 if quick else 300

    def s(seed: int, a: int | None = None, b: int | None = None, length: int = n) -> DataSpec:
        return DataSpec("synthetic", length=length, seed=seed, frames=(a, b))

    half = n // 2
    lengths_full = [5, 10, 15, 20] if quick else [10, 20, 40, 60, 80, 100]
    lengths_half = [5, 10] if quick else [10, 20, 30, 40]
    protos = [
        dict(name="paper", train=[s(1, 0, half)], eval=s(1), lengths=lengths_full,
             note="synthetic analogue of the paper's protocol: trained on the first half of flight 1, evaluated on all of it"),
        dict(name="heldout", train=[s(2), s(1, 0, half)], eval=s(1, half, n), lengths=lengths_half,
             note="trained on flight 2 and the first half of flight 1; evaluated on the unseen second half"),
        dict(name="cross", train=[s(1, 0, half)], eval=s(3, half, n), lengths=lengths_half, reuse="paper",
             note="trained on flight 1, tested on flight 3 (Fig. 6a analogue)"),
        dict(name="retrain", train=[s(3, 0, half)], eval=s(3, half, n), lengths=lengths_half,
             note="re-trained on flight 3's first half, tested on its second half (Fig. 6b analogue)"),
    ]
    if quick:
        protos = [protos[0], protos[2]]
        protos[1]["train"] = protos[0]["train"]
    sweep = dict(train=[s(1, 0, half)], nus=[0.6, 0.7] if quick else [0.6, 0.7, 0.8], k1s=[3] if quick else [3, 5])
    return protos, sweep


def _log(progress: bool, msg: str) -> None:
    if progress:
        print(f"[main job] {msg}", file=sys.stderr, flush=True)


def _flights_stage(out: Path, cfg: RootConfig, root: Path | None, quick: bool, progress: bool, stage: Any) -> None:
    """The flight table (``experiments.flights``): the default model trained on every shared KITTI sequence
    (without KITTI: on a synthetic street flight at 1.6 m), flown at other heights and like a drone."""
    from sparsenav.experiments.flights import FLIGHTS, run_flights, train_kitti_model
    from sparsenav.experiments.protocols import DataSpec, load_training_data
    from sparsenav.training.model import NavigationModel

    fdir = out / "flights"
    flights = FLIGHTS
    if quick:  # a smoke test: two short flights
        flights = {"street-5m": {**FLIGHTS["street-5m"], "length": 40}, "drone-field": {**FLIGHTS["drone-field"], "length": 60}}
    if root is not None:
        stage(f"flights: the default model trained on every shared KITTI sequence, flown on {len(flights)} synthetic flights")
        model = train_kitti_model(root, cfg, progress=progress)
    else:
        stage(f"flights: the default model trained on a synthetic street flight at 1.6 m, flown on {len(flights)} flights")
        prepared, geometric = load_training_data(cfg, [DataSpec("synthetic", length=70 if quick else 300, seed=7)],
                                                 progress=progress)
        model = NavigationModel(cfg)
        model.name = "flights: model"
        model.fit(prepared, geometric, progress=progress)
    fdir.mkdir(parents=True, exist_ok=True)
    model.save(fdir / "model.npz")
    run_flights(model, fdir, flights=flights, progress=progress)


def _stream_stage(out: Path, proto_dir: Path, eval_spec: Any, lengths: list[float] | None,
                  progress: bool) -> dict[str, Any]:
    """Stream the evaluation frames through the corrector (or the model) with the real-time loop."""
    from sparsenav.config.runtime import RuntimeConfig
    from sparsenav.data.sources import SourceSpec, open_source
    from sparsenav.experiments.protocols import spec_to_dict
    from sparsenav.runtime.outputs import write_run_outputs
    from sparsenav.runtime.stream import JsonLinesWriter, Navigator, navigate
    from sparsenav.training.model import NavigationModel

    mpath = next((proto_dir / f for f in ("corrector_flow_model.npz", "corrector_model.npz", "model.npz")
                  if (proto_dir / f).is_file()), proto_dir / "model.npz")
    model = NavigationModel.load(mpath)
    seq = open_source(SourceSpec(**spec_to_dict(eval_spec)))
    sdir = out / "stream"
    sdir.mkdir(parents=True, exist_ok=True)
    nav = Navigator(model, seq.camera, RuntimeConfig())
    with JsonLinesWriter(str(sdir / "frames.jsonl")) as w:
        for r in navigate(seq, nav, progress=progress):
            w.write(r)
    traj = nav.trajectory()
    nav.close()
    return write_run_outputs(sdir, traj, gt_poses=seq.poses, lengths=lengths, label_cfg=model.config.labels,
                             title=f"streamed {model.mode}: {getattr(eval_spec, 'label', '')}",
                             extra={"model": str(mpath.relative_to(out)), "source": getattr(eval_spec, "label", "")})


def run_main_job(out_dir: str | Path, kitti_root: str | Path | None = None, quick: bool = False, *,
                 synthetic: bool = False, workers: int | None = None, progress: bool = True,
                 config: RootConfig | None = None, config_file: str | Path | None = None,
                 overrides: Sequence[str] = (), sweep: bool = True) -> tuple[Path, Path]:
    """Train, run, evaluate and report (see module docstring); returns the report's (md, html).

    ``config`` is a whole configuration (it replaces the main job's reductions and annealing
    lengths); ``config_file`` / ``overrides`` are the command line's ``--config`` / ``--set``,
    applied on top of the reductions (see :func:`main_job_config`). The per-protocol annealing
    lengths stay unless the user names ``training.annealing.epochs_max``."""
    from sparsenav.experiments.protocols import run_protocol
    from sparsenav.experiments.sweep import run_sweep
    from sparsenav.report import build_report

    t_job = time.perf_counter()
    # the configuration first: a bad --config / --set is one sentence before anything is written
    cfg = main_job_config(config, quick, config_file=config_file, overrides=overrides)
    paper_cfg = main_job_config(config, quick, config_file=config_file, overrides=overrides, preset="paper")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    root = None if synthetic else find_kitti(kitti_root)
    atomic_write_text(out / "config.yaml", cfg.to_yaml())
    atomic_write_text(out / "config-paper.yaml", paper_cfg.to_yaml())
    if root is not None:
        protos, sweep_plan = _kitti_plan(root)
        loso_folds = _kitti_loso(root)
        data = f"real KITTI odometry frames from {root} (sequences 00, 03, 07; first 200/400/160 frames)"
    else:
        protos, sweep_plan = _synthetic_plan(quick)
        loso_folds = _synthetic_loso(quick)
        data = ("built-in synthetic flights (no KITTI frames found at ../shared/data/kitti; give --kitti ROOT)"
                if not synthetic else "built-in synthetic flights (--synthetic)")
    _log(progress, f"data: {data}")
    user_cfg = config is not None or user_sets_key(config_file, overrides, "training.annealing.epochs_max")

    def anneal_of(name: str) -> int:
        if quick or user_cfg:
            return cfg.training.annealing.epochs_max
        return int(MAIN_JOB_ANNEALING.get(name, DEFAULT_ANNEALING))

    iters = {p["name"]: anneal_of(p["name"]) for p in protos if not p.get("reuse")}
    loso_lengths = LOSO_LENGTHS_QUICK if (root is None and quick) else (None if root is not None else LOSO_LENGTHS_SYNTHETIC)
    demo: dict[str, Any] = {
        "data": data, "quick": bool(quick), "kitti_root": str(root) if root else None,
        "annealing_iterations": iters, "notes": [], "timings_s": {},
        "figures": {"fig5": ["paper"], "fig6a": ["cross"], "fig6b": ["retrain"]},
        "config_yaml": cfg.to_yaml(), "protocols": [p["name"] for p in protos], "headline": "loso",
        "configurations": {"loso": "the defaults (motion features; config.yaml)",
                           "paper protocols and the sweep": "--preset paper (config-paper.yaml)"},
    }
    if not quick and config is None:
        demo["notes"].append("main-job reductions for the 20-minute budget: " + ", ".join(MAIN_JOB_OVERRIDES)
                             + (" (the values given by --config / --set win)" if (config_file or overrides) else ""))

    def save_demo() -> None:
        demo["timings_s"]["total"] = time.perf_counter() - t_job
        atomic_write_json(out / "demo.json", demo)

    n_steps = 1 + len(protos) + (1 if sweep and sweep_plan else 0) + 3  # loso, protocols, sweep, flights, stream, report
    step = 0

    def stage(msg: str) -> None:  # the overall progress line: step i of n, time so far
        nonlocal step
        step += 1
        _log(progress, f"step {step} of {n_steps} ({time.perf_counter() - t_job:.0f} s): {msg}")

    from sparsenav.experiments.protocols import run_loso

    t = time.perf_counter()
    stage(f"leave one sequence out (the headline): folds {', '.join(loso_folds)}, features {cfg.training.features}")
    run_loso(None, cfg, out / "loso", progress=progress, folds=loso_folds, lengths=loso_lengths)
    demo["timings_s"]["protocol loso"] = time.perf_counter() - t
    save_demo()

    summaries: dict[str, dict] = {}
    for i, p in enumerate(protos, 1):
        t = time.perf_counter()
        stage(f"protocol {i} of {len(protos)}, {p['name']}: train {', '.join(s.label for s in p['train'])} -> "
              f"eval {p['eval'].label}" + (f" (models of {p['reuse']})" if p.get("reuse") else ""))
        reuse = None
        if p.get("reuse"):
            src = out / p["reuse"]
            reuse = {"model": src / "model.npz", "corrector": src / "corrector_model.npz"}
        pcfg = paper_cfg.model_copy(deep=True)
        pcfg.training.annealing.epochs_max = anneal_of(p["name"])
        summaries[p["name"]] = run_protocol(p["name"], p["train"], p["eval"], pcfg, out / p["name"],
                                            [float(x) for x in p["lengths"]], progress=progress, models=reuse,
                                            note=p.get("note", "") + " (paper preset)", models_from=p.get("reuse"))
        demo["timings_s"][f"protocol {p['name']}"] = time.perf_counter() - t
        save_demo()

    if sweep and sweep_plan:
        t = time.perf_counter()
        scfg = paper_cfg.model_copy(deep=True)
        if not quick and not user_cfg:
            scfg.training.annealing.epochs_max = SWEEP_ANNEALING
        if sweep_plan.get("nus") is None:
            sweep_plan["nus"] = list(cfg.training.sweep.nus)
        stage(f"sweep nu {sweep_plan['nus']} x K1 {sweep_plan['k1s']} "
              f"({scfg.training.annealing.epochs_max} annealing iterations per cell)")
        run_sweep(scfg, sweep_plan["train"], nus=sweep_plan["nus"], k1s=sweep_plan["k1s"], out_dir=out / "sweep",
                  workers=workers or (1 if quick else None), progress=progress)
        demo["notes"].append(
            f"Table 1 sweep: nu {sweep_plan['nus']} x K1 {sweep_plan['k1s']} on "
            f"{', '.join(s.label for s in sweep_plan['train'])}, {scfg.training.annealing.epochs_max} annealing "
            f"iterations per cell (paper: 3x3 grid, 3000 iterations)")
        demo["timings_s"]["sweep"] = time.perf_counter() - t
        save_demo()

    t = time.perf_counter()
    _flights_stage(out, cfg, root, quick, progress, stage)
    demo["timings_s"]["flights"] = time.perf_counter() - t
    save_demo()

    held = list(loso_folds)[-1]
    t = time.perf_counter()
    stage(f"streaming the unseen sequence {loso_folds[held].label} through loso/{held}'s flow corrector in the real-time loop")
    _stream_stage(out, out / "loso" / held, loso_folds[held], loso_lengths or [10.0, 20.0, 30.0, 40.0, 50.0], progress)
    demo["timings_s"]["stream"] = time.perf_counter() - t
    save_demo()

    t = time.perf_counter()
    stage(f"report into {out / 'report'}")
    md, html = build_report(out, out / "report")
    demo["timings_s"]["report"] = time.perf_counter() - t
    save_demo()
    md, html = build_report(out, out / "report")  # once more so the report shows the final timings
    # no "done" line here: the caller says it once (the CLI prints the report's path)
    return md, html
