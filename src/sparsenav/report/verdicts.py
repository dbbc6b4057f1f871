"""Verdicts: which row beats which, said only when both errors say so.

The rule (issue 15): row A **beats** row B when A's t_err *and* r_err are both lower on
the same frames; one lower and one higher is said as such ("lower t_err but higher
r_err"), never as "beats". Over the folds of the leave-one-sequence-out protocol, "beats B
on every fold" needs both errors lower on each fold. A protocol whose evaluated frames
were used in training is named a training-set result before its verdict.
"""

from __future__ import annotations

import math
from typing import Any

from sparsenav.report.load import Loso, Protocol
from sparsenav.report.reference import LEARNED, METHOD_NAMES, PARTNER_INPUT
from sparsenav.report.render import fmt

__all__ = ["compare", "versus", "protocol_verdict", "training_set_note", "loso_verdicts", "turn_verdicts",
           "winner", "summary_sentence", "VERDICT_NAMES"]

#: how a verdict names each row
VERDICT_NAMES = {
    "model": "the standalone model", "corrector": "the corrector", "corrector_flow": "the flow corrector",
    "orb100": "ORB-100 (GT step scale)", "orb100_const": "ORB-100 at the constant training speed (its own input)",
    "flow_const": "the optical flow at the constant training speed (its own input)",
    "floor": "the constant-motion floor",
}


def _num(r: dict[str, Any] | None, k: str) -> float:
    try:
        x = float(r.get(k)) if r else math.nan
    except (TypeError, ValueError):
        return math.nan
    return x if math.isfinite(x) else math.nan


def _shown(x: float) -> float:
    """The value as the tables show it (2 decimals): a difference the reader cannot see is no difference."""
    return round(x, 2)


def compare(a: dict[str, Any] | None, b: dict[str, Any] | None) -> str:
    """``"beats"`` (both errors lower, at the tables' 2 decimals), ``"loses"`` (neither lower),
    ``"lower_t"`` / ``"lower_r"`` (only that one lower), or ``"unknown"`` (a row or an error missing)."""
    ta, tb = _num(a, "t_err_pct"), _num(b, "t_err_pct")
    ra, rb = _num(a, "r_err_deg_per_100m"), _num(b, "r_err_deg_per_100m")
    if any(math.isnan(x) for x in (ta, tb, ra, rb)):
        return "unknown"
    lt, lr = _shown(ta) < _shown(tb), _shown(ra) < _shown(rb)
    return "beats" if lt and lr else "lower_t" if lt else "lower_r" if lr else "loses"


def _errs(a: dict[str, Any], b: dict[str, Any]) -> str:
    return (f"t_err {fmt(a.get('t_err_pct'))} vs {fmt(b.get('t_err_pct'))} %, r_err {fmt(a.get('r_err_deg_per_100m'))} "
            f"vs {fmt(b.get('r_err_deg_per_100m'))} deg/100 m")


def _how(c: str, a: dict[str, Any] | None = None, b: dict[str, Any] | None = None) -> str:
    """How row a compares with row b: each error lower, equal (at the tables' 2 decimals) or higher."""
    if c in ("beats", "unknown") or a is None or b is None:
        return {"beats": "both errors lower", "unknown": "no result"}.get(c, c)

    def word(k: str) -> str:
        x, y = _shown(_num(a, k)), _shown(_num(b, k))
        return "lower" if x < y else "equal" if x == y else "higher"

    t, r = word("t_err_pct"), word("r_err_deg_per_100m")
    if t == r:
        return "neither error lower" if t == "higher" else f"both errors {t}"
    if {t, r} == {"lower", "higher"}:
        return "lower t_err but higher r_err" if t == "lower" else "lower r_err but higher t_err"
    return f"{t} t_err, {r} r_err"


def no_worse(a: dict[str, Any] | None, b: dict[str, Any] | None) -> bool:
    """Both errors of a lower than or equal to b's (at the tables' 2 decimals)."""
    vals = [(_num(a, k), _num(b, k)) for k in ("t_err_pct", "r_err_deg_per_100m")]
    return all(not math.isnan(x) and not math.isnan(y) and _shown(x) <= _shown(y) for x, y in vals)


def versus(a_name: str, b_name: str, a: dict[str, Any] | None, b: dict[str, Any] | None) -> str | None:
    """One clause comparing row ``a`` with row ``b`` (None when either row is missing)."""
    if not a or not b:
        return None
    c = compare(a, b)
    A, B = VERDICT_NAMES.get(a_name, a_name), VERDICT_NAMES.get(b_name, b_name)
    if c == "unknown":
        return f"{A} and {B} cannot be compared (an error is missing)"
    if c == "beats":
        return f"{A} **beats** {B} ({_errs(a, b)})"
    if c == "loses":
        return f"{A} does **not** beat {B} ({_errs(a, b)})"
    return (f"{A} does **not** beat {B}: {_how(c, a, b)} ({_errs(a, b)})")


def _references(m: str, available: set[str] | list[str]) -> list[str]:
    refs = ["floor", "orb100"] + ([PARTNER_INPUT[m]] if m in PARTNER_INPUT else [])
    return [r for r in refs if r in available]


def training_set_note(p: Protocol) -> str | None:
    if not p.training_set:
        return None
    return (f"**Training-set result.** The evaluated frames include {p.training_set}, which were used for "
            f"training, so its learned rows do not show what the model learned; the unseen-frame protocols do.")


def protocol_verdict(p: Protocol) -> str | None:
    """The verdict paragraph of one protocol table."""
    rows = p.rows
    clauses = []
    for m in [x for x in LEARNED if x in rows]:
        for ref in _references(m, rows):
            c = versus(m, ref, rows[m], rows[ref])
            if c is None:
                continue
            if m == "model" and ref == "floor" and compare(rows[m], rows[ref]) == "loses" and not p.training_set:
                c += ": it has learned no usable motion on these unseen frames"
            clauses.append(c)
    if not clauses:
        return None
    head = "Verdict on the training set (not evidence of learning): " if p.training_set else "Verdict: "
    return head + "; ".join(clauses) + "."


# --- leave one sequence out --------------------------------------------------------------------------
def _fold_list(fs: list[str]) -> str:
    return ", ".join(fs)


def loso_verdicts(loso: Loso) -> list[str]:
    """One sentence per learned row and reference: "beats X on every fold" only when it does."""
    out = []
    methods = loso.methods
    for m in [x for x in LEARNED if x in methods]:
        for ref in _references(m, methods):
            per = {f: compare(loso.fold_rows(f).get(m), loso.fold_rows(f).get(ref)) for f in loso.folds}
            A, B = VERDICT_NAMES.get(m, m), VERDICT_NAMES.get(ref, ref)
            wins = [f for f, c in per.items() if c == "beats"]
            if per and len(wins) == len(per):
                out.append(f"{A} **beats** {B} on every fold (both errors lower on "
                           f"{_fold_list(list(per))}).")
                continue
            rest = "; ".join(f"{f}: {_how(c, loso.fold_rows(f).get(m), loso.fold_rows(f).get(ref))}"
                             for f, c in per.items() if c != "beats")
            if ref == PARTNER_INPUT.get(m):  # a corrector against its own input: is it ever worse?
                nw = [f for f in loso.folds if no_worse(loso.fold_rows(f).get(m), loso.fold_rows(f).get(ref))]
                if len(nw) == len(loso.folds):
                    out.append(f"{A} is **no worse** than {B} on any fold, and beats it on "
                               f"{_fold_list(wins) if wins else 'none'} ({rest}).")
                    continue
            if wins:
                out.append(f"{A} does **not** beat {B} on every fold: both errors lower on {_fold_list(wins)} only "
                           f"({rest}).")
            else:
                out.append(f"{A} does **not** beat {B} on any fold ({rest}).")
    return out


def turn_verdicts(loso: Loso) -> list[str]:
    """Turn accuracy of each learned row against the majority-class floor, fold by fold."""
    out = []
    for m in [x for x in LEARNED if x in loso.methods]:
        above, below, missing = [], [], []
        for f in loso.folds:
            rows = loso.fold_rows(f)
            a, b = _num(rows.get(m), "turn_acc"), _num(rows.get("floor"), "turn_acc")
            if math.isnan(a) or math.isnan(b):
                missing.append(f)
            elif a > b:
                above.append(f)
            else:
                below.append(f)
        A = VERDICT_NAMES.get(m, m)
        if missing and not above and not below:
            continue
        if above and not below and not missing:
            out.append(f"{A}'s turn accuracy is above the majority-class floor on every fold.")
        elif not above:
            out.append(f"{A}'s turn accuracy is **not** above the majority-class floor on any fold"
                       + (f" (no value on {_fold_list(missing)})" if missing else "") + ".")
        else:
            out.append(f"{A}'s turn accuracy is above the majority-class floor on {_fold_list(above)} only"
                       + (f" (not on {_fold_list(below)})" if below else "")
                       + (f" (no value on {_fold_list(missing)})" if missing else "") + ".")
    return out


# --- the summary --------------------------------------------------------------------------------------
def winner(per_fold_rows: list[dict[str, dict[str, Any]]], methods: list[str]) -> str | None:
    """The method whose t_err and r_err are both lower than every other method's, on every
    given row set (one per fold; one set for an ordinary protocol); None when there is none."""
    if not per_fold_rows:
        return None
    for m in methods:
        if all(m in rows and all(compare(rows[m], rows[o]) == "beats" for o in methods if o != m and o in rows)
               for rows in per_fold_rows):
            return m
    return None


def summary_sentence(entries: list[tuple[str, list[dict[str, dict[str, Any]]]]], methods: list[str]) -> str:
    """One sentence: which row wins each unseen-frame protocol, and where a learned row beats
    both ORB-100 and the floor (both errors, every fold). ``entries``: (name, row sets)."""
    if not entries:
        return "No protocol was evaluated on unseen frames, so nothing can be said to win."
    by_winner: dict[str, list[str]] = {}
    for name, sets in entries:
        present = [m for m in methods if any(m in s for s in sets)]
        w = winner(sets, present)
        by_winner.setdefault(w or "", []).append(name)
    parts = [f"{METHOD_NAMES.get(w, w)} has both errors lowest in {', '.join(ns)}" for w, ns in by_winner.items() if w]
    if "" in by_winner:
        parts.append(f"no single row has both errors lowest in {', '.join(by_winner[''])}")
    learned_wins = []
    for name, sets in entries:
        for m in [x for x in LEARNED if x in methods]:
            if sets and all(m in s and all(compare(s[m], s[r]) == "beats" for r in ("orb100", "floor") if r in s)
                            and ("orb100" in s or "floor" in s) for s in sets):
                learned_wins.append(f"{VERDICT_NAMES[m]} in {name}")
    if learned_wins:
        parts.append("a learned row beats both ORB-100 and the floor on both errors: " + ", ".join(learned_wins))
    else:
        parts.append("no learned row beats both ORB-100 and the floor on both errors in any of them")
    return "On the unseen frames, " + "; ".join(parts) + "."
