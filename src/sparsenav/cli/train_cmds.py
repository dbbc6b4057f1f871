"""Command ``train``: one navigation model.

Decisions:

- ``train --out MODEL`` writes the model file, ``MODEL`` with suffix ``.yaml`` (the
  configuration used) and ``.summary.json`` (the training summary), and the annealing
  checkpoint ``MODEL`` with suffix ``.anneal.npz`` (``--resume`` takes it back).
- Ctrl-C during the annealing keeps the best filters found so far, finishes stage 3 and
  saves the model (the summary notes the interruption); Ctrl-C elsewhere stops with exit
  code 130 and writes nothing.
- ``--init MODEL`` keeps that model's extractor configuration and dictionaries (K1 and
  the preprocessing must match the data you give it); annealing is skipped unless
  ``--anneal``. It keeps the initial model's mode, partner and feature set too (a
  corrector stays a corrector) unless ``--mode`` / ``--partner`` / ``--features`` say
  otherwise; the command says which mode it trains and why.
- ``--out`` and the files beside it are checked before any data is read or trained on.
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
    check_input_file,
    check_model_file,
    check_outputs,
    echo_table,
    eprint,
    friendly_errors,
    intrinsics_notice,
    make_config,
)
from sparsenav.cli.sources import SourceOptions, source_options
from sparsenav.errors import UsageError

_TRAIN_HELP = (
    "Train a navigation model on one or more sequences: the motion front-end's dense-flow features (default) "
    "or the paper's sparse codes (--preset paper: GSCNG pre-training, simulated-annealing fine-tuning of J), "
    "the turn classifier and the regularised OI-ELM read-out, validated by sequence.\n\n"
    "Example: sparsenav train --kitti ../shared/data/kitti --sequence 00 --sequence 03 --out runs/m.npz"
)



def _train_outputs(out: Path) -> list[Path]:
    """The files ``train --out MODEL`` writes: the model, its configuration, summary and annealing checkpoint."""
    return [out, out.with_suffix(".yaml"), out.with_suffix(".summary.json"), out.with_suffix(".anneal.npz")]


def _fmt(x, nd: int = 4) -> str:
    return "n/a" if x is None else f"{x:.{nd}g}"


@app.command("train", help=_TRAIN_HELP)
@friendly_errors
@source_options(exclude=("camera", "camera_mode"))
def train_cmd(
    out: Annotated[Path, typer.Option("--out", help="Model file to write (.npz).")],
    sources: SourceOptions,
    config: ConfigOpt = None,
    set_: SetOpt = None,
    preset: PresetOpt = None,
    features: Annotated[Optional[str], typer.Option("--features", help="motion, codes or motion+codes (default: training.features).")] = None,
    partner: Annotated[Optional[str], typer.Option("--partner", help="Corrector's geometric partner: flow or orb (default: training.partner).")] = None,
    mirror: Annotated[Optional[bool], typer.Option("--mirror/--no-mirror", help="Add horizontally mirrored copies of the training frames (default: augment.mirror).", show_default=False)] = None,
    mode: Annotated[Optional[str], typer.Option("--mode", help="standalone or corrector (default: the --init model's mode, else training.mode).")] = None,
    init: Annotated[Optional[Path], typer.Option("--init", help="Start from this model: keep its dictionaries and mode, re-train the decision rules.")] = None,
    anneal: Annotated[bool, typer.Option("--anneal", help="With --init: re-anneal the dictionaries too.")] = False,
    resume: Annotated[Optional[Path], typer.Option("--resume", help="Continue the annealing from this checkpoint.")] = None,
    progress: Annotated[bool, typer.Option("--progress/--no-progress", help="Progress bars on stderr.")] = True,
) -> None:
    import time

    from sparsenav.experiments.protocols import load_training_data
    from sparsenav.io.atomic import atomic_write_json, atomic_write_text
    from sparsenav.training.model import NavigationModel

    if out.suffix != ".npz":
        raise UsageError(f"--out must name a .npz model file, got {out}.")
    check_outputs(files=[("--out", p) for p in _train_outputs(out)])
    check_model_file(init, "--init")
    if resume is not None:
        check_input_file(resume, "--resume", "checkpoint", ("*.anneal.npz",))
        if not resume.is_file():
            raise UsageError(f"Checkpoint {resume} does not exist.")
    cfg = make_config(config, set_, preset)
    if mode is not None:
        if mode not in ("standalone", "corrector"):
            raise UsageError(f"--mode must be standalone or corrector, not {mode!r}.")
        cfg.training.mode = mode
    if features is not None:
        if features not in ("motion", "codes", "motion+codes"):
            raise UsageError(f"--features must be motion, codes or motion+codes, not {features!r}.")
        cfg.training.features = features
    if partner is not None:
        if partner not in ("flow", "orb"):
            raise UsageError(f"--partner must be flow or orb, not {partner!r}.")
        cfg.training.partner = partner
    if mirror is not None:
        cfg.augment.mirror = bool(mirror)
    if anneal and init is None:
        raise UsageError("--anneal re-anneals the dictionaries of an --init model; without --init training anneals anyway.")
    specs = sources.specs(allow_many=True)
    init_model = NavigationModel.load(init) if init is not None else None
    if init_model is not None and features is None:
        cfg.training.features = init_model.feature_set  # the --init model's front-ends, as its mode
    if init_model is not None and mode is None:
        cfg.training.mode = init_model.mode
        if partner is None:
            cfg.training.partner = init_model.config.training.partner
        why = "the mode of the --init model"
    elif init_model is not None:
        why = f"--mode; the --init model is {init_model.mode}"
    else:
        why = "--mode" if mode is not None else "training.mode of the configuration"
    eprint(f"training a {cfg.training.mode} model ({why}) on {cfg.training.features} features"
           + (f", partner {cfg.training.partner}" if cfg.training.mode == "corrector" else ""))
    t0 = time.perf_counter()
    eprint(f"loading {len(specs)} source(s): {', '.join(s.label for s in specs)}")
    from sparsenav.data.sources import open_sequences

    for seq in open_sequences(specs):  # the motion features and both partners are in the camera's units
        assumed = intrinsics_notice(seq)
        if assumed:
            eprint(assumed)
    prepared, geometric = load_training_data(cfg, specs, progress=progress)
    ckpt = out.with_suffix(".anneal.npz")
    model = NavigationModel(cfg)
    model.name = out.name
    model.fit(prepared, geometric, progress=progress, init=init_model,
                                     anneal=(True if anneal else None), checkpoint=ckpt, resume=resume)
    model.summary_["sources"] = [s.label for s in specs]
    model.summary_["timings"]["with_loading_s"] = time.perf_counter() - t0
    model.save(out)
    atomic_write_text(out.with_suffix(".yaml"), model.config.to_yaml())
    atomic_write_json(out.with_suffix(".summary.json"), model.summary_)
    s = model.summary_
    c = s["criterion"]
    ann = s["annealing"]
    rows = [
        ("model", str(out)),
        ("mode", s["mode"] + (f" (partner {s['partner']})" if s.get("partner") else "")),
        ("features", s["features"] + f" ({s['n_features']} read-out inputs)"),
        ("sources", ", ".join(s["sources"])),
        ("samples", f"{s['n_samples']} ({', '.join(s['augmentation'])}); validation: {s['validation']}"),
        ("K1", str(s["k1"])),
        ("K2 per bank", ", ".join(str(k) for k in s["k2"]) or "n/a (no convolutional network)"),
        ("J", f"{_fmt(c['j'])} = E/E_max {_fmt(c['e_ratio'], 3)} x eps_min/eps {_fmt(c['eps_ratio'], 3)} x C_min/C {_fmt(c['c_ratio'], 3)}"),
        ("annealing", "off" if not ann.get("enabled") else
         f"{ann.get('iterations', 0)} iterations, {_fmt(ann.get('seconds_per_iteration'), 3)} s/it, J {_fmt(ann.get('initial_j'))} -> {_fmt(ann.get('best_j'))}"
         + (" (interrupted)" if ann.get("interrupted") else "")),
        ("ELM", f"{s['readout']['n_hidden']} nodes fitted; used per output dx/dz/yaw "
                f"{'/'.join(str(n) for n in s['readout']['nodes_per_output'])}, penalty "
                f"{'/'.join(_fmt(a, 2) for a in s['readout']['alpha_per_output'])} "
                f"(validation MSE {_fmt(s['readout']['validation_mse_std'], 3)}, standardised)"),
        *([("correction", "shrunk by " + "/".join(f"{v:.2f}" for v in s["readout"]["shrink"])
            + " (dx/dz/yaw; 1 = full, 0 = the partner alone)")] if s["readout"].get("shrink") else []),
        ("turn classifier", f"{100 * s['classifier']['train_accuracy']:.1f} % on its {s['classifier']['n_samples']} training samples"),
        ("training time", f"{s['timings']['with_loading_s']:.1f} s"),
    ]
    for n in s.get("notes", []):
        rows.append(("note", n))
    typer.echo("trained:")
    echo_table(rows)
