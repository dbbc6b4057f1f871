"""``build_report``: read the runs, lay out the sections, write ``report.md`` and ``report.html``.

Section order: what was read, the summary (every unseen-frame protocol against ORB-100
and the floor, one sentence on what wins), leave one sequence out (the headline, when
run), Table 1, Fig. 4, Table 2 (the paper protocol labelled as a training-set result),
Table 3, Fig. 5, Fig. 6, the streaming run, and the configuration, versions, machine and
timings.

Decisions: Fig. 6 is made of the protocols whose ``figure`` tag (in ``demo.json``) is
``fig6a`` (trained on one sequence, tested on another) / ``fig6b`` (re-trained on the new
one); without tags, a protocol whose train and eval sequences differ counts as Fig. 6a.
Fig. 5 uses the protocol tagged ``fig5``, else the first KITTI protocol.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sparsenav.io.atomic import atomic_write_text
from sparsenav.report import figures, tables
from sparsenav.report.environment import machine_info, package_versions
from sparsenav.report.load import Protocol, Run, load_runs
from sparsenav.report.reference import LEARNED, METHOD_NAMES, SHORT_NAMES
from sparsenav.report.render import Doc, fmt, label

__all__ = ["build_report"]

_TRAJ_METHODS = ["orb100", "model", "corrector", "corrector_flow"]


def _tag_protocols(run: Run) -> dict[str, list[Protocol]]:
    tags: dict[str, list[Protocol]] = {"fig5": [], "fig6a": [], "fig6b": []}
    by_name = {p.name: p for p in run.protocols}
    dtags = (run.demo or {}).get("figures", {}) or {}
    for tag, names in dtags.items():
        for n in names if isinstance(names, list) else [names]:
            if n in by_name and tag in tags:
                tags[tag].append(by_name[n])
    if not tags["fig5"]:
        kit = [p for p in run.protocols if p.is_kitti] or run.protocols
        tags["fig5"] = kit[:1]
    if not tags["fig6a"] and not dtags:
        for p in run.protocols:
            if label(p.train).split("[")[0] != p.eval.split("[")[0]:
                tags["fig6a"].append(p)
    return tags


def _panel_caption(p: Protocol, drawn: list[str], lead: str) -> str:
    letters = ", ".join(f"({chr(ord('a') + k)}) {METHOD_NAMES.get(m, m)}" for k, m in enumerate(drawn))
    rows = p.rows
    errs = "; ".join(f"{SHORT_NAMES.get(m, m)} t_err {fmt(rows[m].get('t_err_pct'))} %, "
                     f"r_err {fmt(rows[m].get('r_err_deg_per_100m'))} deg/100 m"
                     for m in drawn if m in rows and m in LEARNED)
    parts = [f"{lead} — {p.display}: trained on {label(p.train)}, evaluated on {label(p.eval)}"
             + (" (training-set result)" if p.training_set else "")]
    parts.append("ground truth dotted, reconstruction solid" + (f": {letters}" if letters else ""))
    if errs:
        parts.append(errs)
    if drawn:
        parts.append(figures.heading_caption(p, drawn))
    return "; ".join(parts) + "."


def _run_items(runs: list[Run]) -> list[str]:
    items = []
    for r in runs:
        items.append(f"`{r.path}`: {r.contents()}")
    return items


def _demo_items(demo: dict[str, Any]) -> list[str]:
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
    return items


def build_report(results_dir: str | Path | Sequence[str | Path], out_dir: str | Path) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` (+ ``figures/``) into ``out_dir``.

    ``results_dir``: one run folder or a list of them; only those folders and their direct
    subfolders are read (``load``). The HTML page embeds its figures; the PNGs stay in
    ``out_dir/figures`` for the Markdown page. Returns ``(md_path, html_path)``."""
    paths = [results_dir] if isinstance(results_dir, (str, Path)) else list(results_dir)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figdir = out / "figures"
    runs = load_runs(paths, exclude=out)
    protos = [p for r in runs for p in r.protocols]

    doc = Doc()
    doc.h(1, "sparsenav report")
    doc.p("sparsenav implements \"The Model and Training Algorithm of Compact Drone Autonomous Visual Navigation "
          "System\": convolutional sparse coding (GSCNG + OMP), orthogonal incremental ELM, boosted "
          "information-extreme turn classifier, simulated-annealing fine-tuning of J, against a monocular "
          "ORB-100 odometry, standalone and as a corrector of ORB. Its default model reads motion instead of "
          "appearance: dense optical flow features (motion-compensated DIS, in normalised camera coordinates) "
          "with a regularised OI-ELM read-out validated by sequence, and as a corrector it can partner a flow "
          "odometry on the same flow (docs/decisions.md). The leave-one-sequence-out table comes first: it "
          "says what the default model does on sequences it never saw. The paper's own configuration "
          "(--preset paper) runs the paper's protocols and figures after it.")
    doc.p(f"Generated {_dt.datetime.now().isoformat(timespec='seconds')}. Runs read (each folder and its direct "
          "subfolders, nothing else):")
    doc.ul(_run_items(runs))
    for r in runs:
        if r.demo:
            items = _demo_items(r.demo)
            if items:
                if len(runs) > 1:
                    doc.p(f"Main job `{r.name}`:")
                doc.ul(items)

    tables.summary_table(doc, runs)

    for r in runs:
        if r.loso is None:
            continue
        lo = r.loso
        doc.h(2, f"Leave one sequence out — {lo.display} (the headline)")
        tables.loso_tables(doc, lo)
        for f in lo.folds:
            p = lo.fold_protocols.get(f)
            if p is None:
                continue
            safe = p.display.replace("/", "_").replace("#", "_")
            rel, drawn = figures.trajectory_panels(p, figdir, f"{safe}.png", _TRAJ_METHODS,
                                                    f"held out {f}: {label(p.eval)}")
            if rel:
                doc.img(rel, _panel_caption(p, drawn, f"Fold {f} (held out)"))
            else:
                doc.p(f"The trajectories of fold {f} were not found.")

    tables.table1(doc, [s for r in runs for s in r.sweeps])

    doc.h(2, "Fig. 4 — criterion against annealing iteration")
    hists = [h for r in runs for h in r.histories]
    figs = figures.fig4(hists, figdir)
    if figs:
        for rel, cap in figs:
            doc.img(rel, cap)
        doc.ul([figures.describe_history(n, h) for n, h in hists])
    else:
        doc.p("No annealing history was found in the runs read (annealing disabled or not saved).")

    tables.table2(doc, protos)
    tables.table3(doc, protos)

    tagged = [(r, _tag_protocols(r)) for r in runs]
    doc.h(2, "Fig. 5 — ORB-100, proposed model, corrector against ground truth")
    any5 = False
    for r, tags in tagged:
        for p in tags["fig5"][:1]:
            any5 = True
            safe = "" if len(runs) == 1 else f"_{r.name}".replace("#", "_")
            rel, drawn = figures.trajectory_panels(p, figdir, f"fig5_trajectories{safe}.png", _TRAJ_METHODS,
                                                    f"{label(p.eval)}")
            if rel:
                doc.img(rel, _panel_caption(p, drawn, "Fig. 5 analogue"))
            else:
                doc.p(f"The trajectories of {p.display} were not found.")
    if not any5:
        doc.p("No protocol results were found, so Fig. 5 is not redone here.")

    doc.h(2, "Fig. 6 — trained on one sequence, tested on another; then re-trained")
    any6 = False
    for r, tags in tagged:
        for tag, what in (("fig6a", "(a) trained on another sequence"),
                          ("fig6b", "(b) after re-training on the new sequence")):
            for k, p in enumerate(tags[tag]):
                safe = "" if len(runs) == 1 else f"{r.name}_".replace("#", "_")
                rel, drawn = figures.trajectory_panels(p, figdir, f"{safe}{tag}_{k}.png", _TRAJ_METHODS,
                                                        f"{what}: {label(p.eval)}")
                if rel:
                    any6 = True
                    doc.img(rel, _panel_caption(p, drawn, f"Fig. 6{what[:3]} {what[4:]}"))
    if not any6:
        doc.p("No cross-sequence protocol was run, so Fig. 6 is not redone here.")

    _flights(doc, runs, figdir)

    doc.h(2, "Real-time streaming run")
    streams = [s for r in runs for s in r.streams]
    if not streams:
        doc.p("No streaming run (`sparsenav run`) was found in the runs read.")
    for i, st in enumerate(streams):
        tables.stream_table(doc, st)
        rel = figures.copy_fig(st.dir / "trajectory.png", figdir, f"stream_{i}.png")
        if rel:
            doc.img(rel, f"Streamed trajectory (`{st.dir}`) against ground truth")

    _environment(doc, runs)

    md_path, html_path = out / "report.md", out / "report.html"
    atomic_write_text(md_path, doc.markdown())
    atomic_write_text(html_path, doc.html("sparsenav report", base=out))
    return md_path, html_path


def _flights(doc: Doc, runs: list[Run], figdir: Path) -> None:
    """The flight table (``experiments.flights``): the model flown at other heights and like a drone."""
    doc.h(2, "Flights at other heights and like a drone")
    found = [r for r in runs if r.flights]
    if not found:
        doc.p("No flight table (`sparsenav flights`, the main job's `flights/`) was found in the runs read.")
        return
    for r in found:
        s = r.flights
        m = s.get("model", {})
        doc.p(f"The {m.get('features', '?')} model ({m.get('mode', '?')}) trained on {', '.join(m.get('sources') or []) or '?'} "
              f"(reference height {m.get('reference_height_m', float('nan')):.3g} m), flown on synthetic flights it never "
              "saw: with the height input (the flight's exact heights, as a rangefinder gives them) and without it "
              "(the training camera's height: the scale error shows), both with the flight's exact attitude (roll, "
              "pitch and heading, as the autopilot reports it), beside the flow odometry with the ground-truth "
              "step length and the constant-motion floor on the same frames. A tilted camera is judged on its planar "
              "level-frame trajectory. Targets with the height: t_err at most 10 % and r_err at most 10 deg/100 m "
              "on every flight.")
        rows = []
        for f in s.get("flights", []):
            lo, hi = f.get("height_range_m", [float("nan")] * 2)
            hr = f"{lo:.3g}" if abs(hi - lo) < 1e-9 else f"{lo:.3g}-{hi:.3g}"
            lens = f.get("lengths_m") or []
            lr = f"{min(lens):g}-{max(lens):g}" if lens else "none"
            for row in f.get("rows", []):
                rows.append([f["flight"], hr, lr, row["method"], fmt(row.get("t_err_pct")), fmt(row.get("r_err_deg_per_100m")),
                             fmt(row.get("scale"), 3)])
        doc.table(["flight", "heights m", "lengths m", "method", "t_err %", "r_err deg/100 m", "scale (est / true step)"], rows)
        for f in s.get("flights", [])[:8]:
            rel = figures.copy_fig(r.flights_dir / f["flight"] / "trajectories.png", figdir, f"flight_{f['flight']}.png")
            if rel:
                doc.img(rel, f"Flight {f['flight']}: the methods against the ground truth (dotted)")


def _environment(doc: Doc, runs: list[Run]) -> None:
    doc.h(2, "Configuration, versions, machine, timings")
    doc.table(["item", "value"], [[k, str(v)] for k, v in machine_info().items()], caption="Machine")
    doc.table(["package", "version"], [[k, v] for k, v in package_versions().items()], caption="Versions")
    timing_rows = []
    for r in runs:
        pre = f"{r.name}: " if len(runs) > 1 else ""
        if r.demo and isinstance(r.demo.get("timings_s"), dict):
            timing_rows += [[pre + k, fmt(v, 1)] for k, v in r.demo["timings_s"].items()]
        folds = list(r.loso.fold_protocols.values()) if r.loso else []
        for p in r.protocols + folds:
            if p.reused_from:
                timing_rows.append([f"train {p.display}", f"reused from {p.reused_from}"])
            elif p.summary.get("train_seconds") is not None:
                timing_rows.append([f"train {p.display}", fmt(p.summary.get("train_seconds"), 1)])
    if timing_rows:
        doc.table(["stage", "seconds"], timing_rows, caption="Timings (wall clock)")
    ms_rows = []
    for r in runs:
        folds = list(r.loso.fold_protocols.values()) if r.loso else []
        for p in r.protocols + folds:
            for m, row in p.rows.items():
                if row.get("ms_per_frame") is not None:
                    ms_rows.append([p.display, METHOD_NAMES.get(m, m), fmt(row.get("ms_per_frame"), 1)])
    if ms_rows:
        doc.table(["protocol", "method", "ms per frame"], ms_rows, caption="Per-frame processing time")
    cfgs = [(r, r.config_text) for r in runs if r.config_text]
    if cfgs:
        for r, text in cfgs:
            doc.p("Configuration (root config, YAML)" + (f" of `{r.name}`" if len(runs) > 1 else "") + ":")
            doc.pre(text)
    else:
        doc.p("No configuration file was found beside the results.")
