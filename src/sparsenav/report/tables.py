"""The report's tables: the summary, leave-one-sequence-out, the paper's Tables 1-3, the rest.

Each function appends its table(s), with the text that says what can be read from them, to
a ``render.Doc``. Every accuracy table states its segment lengths and stands beside the
paper's published numbers (``reference``); verdicts come from ``verdicts``.
"""

from __future__ import annotations

from typing import Any

from sparsenav.report.load import Loso, Protocol, Run, Stream, Sweep
from sparsenav.report.reference import (
    LEARNED,
    METHOD_NAMES,
    METHOD_ORDER,
    PAPER_K2_RANGE,
    PAPER_TABLE1,
    PAPER_TABLE2,
    PAPER_TABLE3,
    REFERENCE_ORB,
    REFERENCE_ORB_DOC,
    SHORT_NAMES,
)
from sparsenav.report.render import Doc, fmt, label, lengths
from sparsenav.report.verdicts import (
    loso_verdicts,
    protocol_verdict,
    summary_sentence,
    training_set_note,
    turn_verdicts,
    winner,
)

__all__ = ["summary_table", "loso_tables", "protocol_table", "table1", "table2", "table3", "stream_table",
           "training_time", "SUMMARY_REFERENCES"]

#: the reference rows every summary line is read against
SUMMARY_REFERENCES = ["orb100", "floor"]


def _tr(r: dict[str, Any] | None) -> str:
    if not r:
        return "–"
    return f"{fmt(r.get('t_err_pct'))} / {fmt(r.get('r_err_deg_per_100m'))}"


def _err(v: Any) -> str:
    """An error (% or deg/100 m) to two decimals; below 1e-4 it is the float rounding of an exact
    trajectory (the planar truth against itself: 1e-15 %, an arccos of 1e-6 deg/100 m) and shows as 0.00."""
    try:
        if v is not None and abs(float(v)) < 1e-4:
            return fmt(0.0)
    except (TypeError, ValueError):
        pass
    return fmt(v)


def _ordered(methods: list[str] | set[str]) -> list[str]:
    return [m for m in METHOD_ORDER if m in methods] + sorted(m for m in methods if m not in METHOD_ORDER)


def training_time(p: Protocol) -> str | None:
    """"Training time: 12.3 s." or "Models reused from `paper` ...", for protocols that train nothing."""
    if p.reused_from:
        src = f"`{p.reused_from}`" if p.reused_from != "an earlier training" else p.reused_from
        return f"Models reused from {src}: nothing was trained for this protocol."
    if p.summary.get("train_seconds") is not None:
        return f"Training time: {fmt(p.summary.get('train_seconds'), 1)} s."
    return None


# --- summary -----------------------------------------------------------------------------------------
def summary_table(doc: Doc, runs: list[Run]) -> None:
    """One table at the top: every unseen-frame protocol's learned rows against ORB-100 and the
    floor, and one sentence that says what wins."""
    doc.h(2, "Summary")
    entries: list[tuple[str, list[dict[str, dict[str, Any]]]]] = []
    lines: list[tuple[str, str, dict[str, dict[str, Any]], str, str]] = []  # name, eval, rows, lengths, best
    methods: set[str] = set()
    for run in runs:
        if run.loso and run.loso.fold_protocols:
            lo = run.loso
            sets = [lo.fold_rows(f) for f in lo.folds]
            present = {m for s in sets for m in s}
            cols = [m for m in LEARNED if m in present] + [m for m in SUMMARY_REFERENCES if m in present]
            methods |= set(cols)
            name = f"{lo.display} (every fold: {', '.join(lo.folds)})"
            entries.append((name, [{m: s[m] for m in cols if m in s} for s in sets]))
            w = winner(entries[-1][1], cols)
            lines.append((f"{lo.display}, mean of {len(lo.folds)} folds", "each held-out sequence", lo.mean_rows,
                          lengths(lo.summary.get("lengths_m")),
                          (SHORT_NAMES.get(w, w) + " (every fold)") if w else "none"))
    training = []
    for run in runs:
        for p in run.protocols:
            if p.training_set:
                training.append(p)
                continue
            rows = p.rows
            cols = [m for m in LEARNED if m in rows] + [m for m in SUMMARY_REFERENCES if m in rows]
            if not any(m in rows for m in LEARNED):
                continue
            methods |= set(cols)
            sub = {m: rows[m] for m in cols}
            entries.append((p.display, [sub]))
            w = winner([sub], cols)
            lines.append((p.display, label(p.eval), rows, lengths(p.summary.get("lengths_m")),
                          SHORT_NAMES.get(w, w) if w else "none"))
    if not lines:
        doc.p("No protocol with a learned row was evaluated on unseen frames, so there is nothing to summarise"
              + (f" (training-set results only: {', '.join(p.display for p in training)})." if training else "."))
        return
    cols = [m for m in LEARNED if m in methods] + [m for m in SUMMARY_REFERENCES if m in methods]
    doc.table(["protocol", "evaluated on"] + [SHORT_NAMES[m] for m in cols] + ["lowest t_err and r_err", "lengths"],
              [[n, ev] + [_tr(rows.get(m)) for m in cols] + [best, ln] for n, ev, rows, ln, best in lines],
              caption="t_err % / r_err deg/100 m on frames never used for training (ORB-100 borrows the "
                      "ground-truth step length; the floor moves every frame by the mean training motion)")
    doc.p("**What wins:** " + summary_sentence(entries, cols))
    if training:
        doc.p("Not in this table: " + ", ".join(f"`{p.display}` (training-set result: it evaluates {p.training_set}, "
                                                f"which it was trained on)" for p in training) + ".")


# --- leave one sequence out ------------------------------------------------------------------------------
def loso_tables(doc: Doc, lo: Loso) -> None:
    """Per-fold errors (folds as column groups, and the mean), turn accuracy beside the
    majority-class floor, and the per-fold verdicts."""
    folds = lo.folds
    methods = _ordered(lo.methods)
    header = ["method"] + ["t_err %", "r_err deg/100 m"] * (len(folds) + 1)
    rows = []
    for m in methods:
        r = [METHOD_NAMES.get(m, m)]
        for f in folds:
            fr = lo.fold_rows(f).get(m)
            r += [fmt(fr.get("t_err_pct")) if fr else "–", fmt(fr.get("r_err_deg_per_100m")) if fr else "–"]
        mr = lo.mean_rows.get(m)
        r += [fmt(mr.get("t_err_pct")) if mr else "–", fmt(mr.get("r_err_deg_per_100m")) if mr else "–"]
        rows.append(r)
    doc.table(header, rows, groups=[(f"held out {f}:", 2) for f in folds] + [("mean:", 2)],
              caption=f"{lo.display}: each fold trains on the other sequences and evaluates on the held-out one; "
                      f"segment lengths {lengths(lo.summary.get('lengths_m'))}")
    if any((lo.fold_rows(f).get(m) or {}).get("t_err_planar_pct") is not None for f in folds for m in methods):
        prow = []
        for m in methods:
            r = [METHOD_NAMES.get(m, m)]
            for f in folds:
                fr = lo.fold_rows(f).get(m) or {}
                r += [_err(fr.get("t_err_planar_pct")), _err(fr.get("r_err_planar_deg_per_100m"))]
            mr = lo.mean_rows.get(m) or {}
            r += [_err(mr.get("t_err_planar_pct")), _err(mr.get("r_err_planar_deg_per_100m"))]
            prow.append(r)
        doc.table(header, prow, groups=[(f"held out {f}:", 2) for f in folds] + [("mean:", 2)],
                  caption="The same trajectories against the planar truth (the ground truth's own planar steps "
                          "integrated: what a planar trajectory can represent). The trajectory is planar (dx, dz, "
                          "yaw) and KITTI's road is not, so on the devkit metric above even the exact planar steps "
                          "score the planar-truth row; here that row is zero")
    plan = []
    for f in folds:
        p = lo.fold_protocols.get(f)
        if p is None:
            plan.append([f, "–", "no results for this fold", "–"])
            continue
        ntf = next((r.get("n_train_frames") for m, r in p.rows.items()
                    if m in LEARNED and r.get("n_train_frames")), None)
        plan.append([f, label(p.train), label(p.eval), fmt(ntf)])
    doc.table(["fold", "trained on", "evaluated on", "training samples"], plan, caption="The folds")
    learned = [m for m in LEARNED if m in methods]
    if learned:
        trows = []
        for m in learned + (["floor"] if "floor" in methods else []):
            name = "majority-class floor" if m == "floor" else METHOD_NAMES.get(m, m)
            trows.append([name] + [fmt((lo.fold_rows(f).get(m) or {}).get("turn_acc")) for f in folds]
                         + [fmt((lo.mean_rows.get(m) or {}).get("turn_acc"))])
        doc.table(["turn accuracy"] + [f"held out {f}" for f in folds] + ["mean"], trows,
                  caption="Turn accuracy on the held-out frames, beside the majority-class floor (the accuracy of "
                          "always answering the most frequent turn class)")
    verdicts = loso_verdicts(lo) + turn_verdicts(lo)
    if verdicts:
        doc.p("Verdicts (both errors must be lower on each fold for \"beats\"):")
        doc.ul(verdicts)
    notes = lo.summary.get("notes") or []
    notes = [str(n) for n in (notes if isinstance(notes, list) else [notes])]
    if lo.summary.get("feature_set"):
        notes.append(f"feature set: {lo.summary['feature_set']}")
    if notes:
        doc.ul(notes)


# --- one protocol --------------------------------------------------------------------------------------------
def protocol_table(doc: Doc, p: Protocol) -> None:
    rows = p.rows
    out = []
    for m in _ordered(list(rows)):
        r = rows[m]
        out.append([METHOD_NAMES.get(m, m), fmt(r.get("t_err_pct")), fmt(r.get("r_err_deg_per_100m")),
                    fmt(r.get("ate_m")), fmt(r.get("turn_acc")), fmt(r.get("frames"))])
    doc.table(["method", "t_err %", "r_err deg/100 m", "ATE m", "turn accuracy", "frames"], out,
              caption=(f"{p.display}{' (training-set result)' if p.training_set else ''}: trained on {label(p.train)}, "
                       f"evaluated on {label(p.eval)}; segment lengths {lengths(p.summary.get('lengths_m'))}"))
    note = training_set_note(p)
    if note:
        doc.p(note)
    v = protocol_verdict(p)
    if v:
        doc.p(v)
    if p.notes:
        doc.ul(p.notes)
    t = training_time(p)
    if t:
        doc.p(t)


# --- Table 1 -------------------------------------------------------------------------------------------------
_ALIAS = {"ν": ("nu",), "K1": ("k1", "K1"), "K2": ("k2", "K2"), "Ē/E_max": ("e_ratio", "E_ratio", "e_bar_ratio"),
          "ε_min/ε": ("eps_ratio",), "C_min/C": ("c_ratio",), "J": ("j", "J"), "C": ("complexity", "c", "C"),
          "ε": ("eps",), "Ē": ("e_bar",), "seconds": ("seconds", "train_seconds")}


def _k2_note(rows: list[dict[str, str]], k2key: str | None) -> str:
    lo, hi = PAPER_K2_RANGE
    try:
        k2 = sorted({int(float(r[k2key])) for r in rows if k2key and r.get(k2key) not in (None, "")})
    except (TypeError, ValueError):
        k2 = []
    if not k2:
        return "The sweep's table has no K2 column, so its cells cannot be matched to the paper's."
    inside = [k for k in k2 if lo <= k <= hi]
    span = f"{k2[0]}-{k2[-1]}" if len(k2) > 1 else str(k2[0])
    if not inside:
        return (f"**What can be compared.** ν is this implementation's GSCNG threshold, on a different scale from "
                f"the paper's, and no cell's K2 ({span}) falls in the paper's range ({lo}-{hi}): no cell of this "
                "sweep matches a cell of the paper's, neither by ν nor by K2, so the values cannot be compared "
                "cell by cell. What can be compared is the direction of change: how Ē/E_max, ε_min/ε and J move "
                "as ν and K1 grow within each table. C_min/C is relative to the smallest cell of each grid, so its "
                "values (and J's) only mean something within their own table.")
    return (f"**What can be compared.** ν is this implementation's GSCNG threshold, on a different scale from the "
            f"paper's; K2 counts the same thing (layer-1 filters). Cells with K2 in the paper's range ({lo}-{hi}): "
            f"K2 = {', '.join(map(str, inside))}; only these can be set beside the paper's cell of the same K1 and "
            f"nearest K2. The other cells (K2 {', '.join(str(k) for k in k2 if k not in inside) or 'none'}) have no "
            "counterpart in the paper. C_min/C is relative to the smallest cell of each grid, so its values (and "
            "J's) only mean something within their own table.")


def table1(doc: Doc, sweeps: list[Sweep]) -> None:
    doc.h(2, "Table 1 — partial and complex criteria against ν and K1")
    doc.table(["ν", "K1", "K2", "Ē/E_max", "ε_min/ε", "C_min/C", "J"],
              [[f"{a:g}", str(b), str(c), f"{d:g}", f"{e:g}", f"{f:.3f}", f"{g:g}"]
               for a, b, c, d, e, f, g in PAPER_TABLE1],
              caption="Paper, Table 1 (section 5; KITTI-07, 3000 annealing iterations)")
    if not sweeps:
        doc.p("No ν × K1 sweep was run for this report (no `table.csv` in the runs read), so Table 1 "
              "is not redone here.")
        return
    for sw in sweeps:
        rows = sw.rows
        keys = rows[0].keys()
        cols = [(h, next((a for a in al if a in keys), None)) for h, al in _ALIAS.items()]
        cols = [(h, k) for h, k in cols if k is not None]
        used = {k2 for _, k2 in cols}
        extra = [k for k in keys if k not in used and k not in ("best", "traceback")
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
        doc.p(_k2_note(rows, next((k for h, k in cols if h == "K2"), None)))
        doc.table(header, out_rows, caption=f"This implementation (from `{sw.dir}/table.csv`)")
        if (sw.dir / "table.md").is_file():
            doc.p(f"The sweep's own table is in `{sw.dir / 'table.md'}`.")


# --- Tables 2 and 3 -------------------------------------------------------------------------------------------
def table2(doc: Doc, protos: list[Protocol]) -> None:
    doc.h(2, "Table 2 — KITTI: proposed model vs ORB-100, and the corrector")
    doc.table(["sequence", "model t %", "model deg/100 m", "ORB-100 t %", "ORB-100 deg/100 m"],
              [[a, f"{b:g}", f"{c:g}", f"{d:g}", f"{e:g}"] for a, b, c, d, e in PAPER_TABLE2],
              caption="Paper, Table 2 (section 5; whole sequences, KITTI devkit lengths 100-800 m; the paper gives "
                      "no corrector numbers)")
    doc.table(["frames", "lengths", "ORB-100 f2f, GT step scale", "ORB-2000 f2f", "ORB-SLAM3 mono 2000, Sim(3)"],
              [list(r) for r in REFERENCE_ORB],
              caption=f"Reference figures on ../shared/data (t_err % / r_err deg/100 m), measured independently "
                      f"(`{REFERENCE_ORB_DOC}`)")
    kit = [p for p in protos if p.is_kitti]
    syn = [p for p in protos if p.is_synthetic and not p.is_kitti]
    if not kit and not syn:
        doc.p("No KITTI protocol was run for this report.")
    if kit:
        trained_on = [p for p in kit if p.training_set]
        doc.p("This implementation. The real frames in ../shared/data are the first 160-400 frames of each "
              "sequence (90-285 m), so the segment lengths are shorter than the paper's and each table says which. "
              + ("Learned rows count only frames never used for training, except "
                 + ", ".join(f"`{p.display}` (it evaluates {p.training_set}, which it was trained on, as the paper "
                             "did)" for p in trained_on) + ": a training-set result, labelled so."
                 if trained_on else "Every learned row here counts only frames never used for training."))
        methods = [m for m in ["orb100", "model", "corrector", "corrector_flow", "floor"]
                   if any(m in p.rows for p in kit)]
        joint = [[p.display + (" (training set)" if p.training_set else ""), label(p.eval)]
                 + [_tr(p.rows.get(m)) for m in methods] + [lengths(p.summary.get("lengths_m"))] for p in kit]
        doc.table(["protocol", "eval frames"] + [SHORT_NAMES[m] for m in methods] + ["lengths"], joint,
                  caption="Side by side, t_err % / r_err deg/100 m (the paper's Table 2 layout plus corrector and "
                          "floor)")
        for p in kit:
            protocol_table(doc, p)
    if syn:
        doc.p("Synthetic flights (no real KITTI frames were available; exact ground truth):" if not kit else
              "Synthetic flights:")
        for p in syn:
            protocol_table(doc, p)


def table3(doc: Doc, protos: list[Protocol]) -> None:
    doc.h(2, "Table 3 — other real sequences")
    doc.table(["sequence", "model t %", "model deg/100 m", "ORB-100 t %", "ORB-100 deg/100 m"],
              [[a, f"{b:g}", f"{c:g}", f"{d:g}", f"{e:g}"] for a, b, c, d, e in PAPER_TABLE3],
              caption="Paper, Table 3 (section 5; TUM outdoors)")
    other = [p for p in protos if not p.is_kitti and not p.is_synthetic]
    if not other:
        doc.p("No other real sequence with ground truth was given (the paper's TUM-outdoors sequences are not in "
              "../shared/data; its EuRoC clip barely moves), so Table 3 is not redone here.")
        return
    for p in other:
        protocol_table(doc, p)


# --- streaming ------------------------------------------------------------------------------------------------
def stream_table(doc: Doc, st: Stream) -> None:
    info, met = st.info, st.metrics
    rows = [["source", str(info.get("source", "–"))], ["model mode", str(info.get("mode", "–"))],
            ["frames processed", fmt(info.get("frames"))],
            ["skipped / dropped", f"{fmt(info.get('n_skipped'))} / {fmt(info.get('n_dropped'))}"],
            ["latency mean / p50 / p95 ms", f"{fmt(info.get('ms_per_frame'), 1)} / "
             f"{fmt(info.get('latency_ms_p50'), 1)} / {fmt(info.get('latency_ms_p95'), 1)}"]]
    if met:
        rows += [["t_err % / r_err deg/100 m", f"{fmt(met.get('t_err_pct'))} / {fmt(met.get('r_err_deg_per_100m'))}"],
                 ["segment lengths", lengths(met.get("lengths_m"))], ["turn accuracy", fmt(met.get("turn_acc"))]]
    doc.table(["item", "value"], rows, caption=f"Frame-by-frame run in `{st.dir}` (the loop of `sparsenav run`, "
                                               f"JSON lines in `{st.dir / 'frames.jsonl'}` when written)")
