"""The ν × K1 study of Table 1: one training per grid cell, the table of J and its factors.

``run_sweep`` trains one model per cell (``extractor.gscng.nu`` = ν, ``extractor.k1`` = K1)
with the same code path on two back-ends: a ``concurrent.futures.ProcessPoolExecutor``
(default) or a ``dask.distributed.Client`` (``scheduler`` = the address of a running
scheduler, or a ``Client`` / ``LocalCluster`` object). Each cell runs ``train_cell``,
which catches its own errors: a failing cell becomes a table row with its error and does
not lose the other cells.

Table columns (Table 1): ν, K1, K2, Ē/E_max, ε_min/ε, C_min/C, J. Decisions: K2 is the
number of layer-1 filters (the three multi-scale banks together, i.e. the channels of the
layer-1 map: the K2 of Fig. 2 and of eq. 20's K1·K2 term); every bank is listed in
``k2_all`` as ``5x5+3x3+1x1 / layer 2 / layer 3 / layer 4``; C_min is the minimum C over the cells that succeeded, so
the smallest cell gets C_min/C = 1 as in Table 1, and J is recomputed with that C_min
(the cells' own J used their single-training C_min). E_max and ε_min are those of
``training.criterion``.

Outputs: ``OUT/table.csv``, ``OUT/table.md`` (best J marked with ``**``),
``OUT/cells/<nu>_<k1>/model.npz`` and ``summary.json``, ``OUT/sweep.json``.
"""

from __future__ import annotations

import csv
import io
import os
import time
import traceback
from pathlib import Path
from typing import Any

from sparsenav.config import RootConfig
from sparsenav.errors import UsageError
from sparsenav.io.atomic import atomic_write_json, atomic_write_text
from sparsenav.training.criterion import complex_criterion

__all__ = ["train_cell", "run_sweep", "cell_name", "format_table_markdown", "TABLE_COLUMNS"]

TABLE_COLUMNS = ["nu", "k1", "k2", "e_ratio", "eps_ratio", "c_ratio", "j"]


def cell_name(nu: float, k1: int) -> str:
    return f"{nu:g}_{k1}"


def train_cell(cfg_data: dict, specs: list[dict], nu: float, k1: int, out_dir: str, progress: bool = False) -> dict:
    """Train one cell and write its model + summary; never raises (errors go in the row)."""
    t0 = time.perf_counter()
    row: dict[str, Any] = {"nu": float(nu), "k1": int(k1), "error": None}
    cell_dir = Path(out_dir) / "cells" / cell_name(nu, k1)
    try:
        from sparsenav.training.experiments import DataSpec, load_training_data
        from sparsenav.training.pipeline import NavigationModel

        cfg = RootConfig.model_validate(cfg_data)
        cfg.extractor.gscng.nu = float(nu)
        cfg.extractor.k1 = int(k1)
        cfg = RootConfig.model_validate(cfg.model_dump())
        prepared, geometric = load_training_data(cfg, [DataSpec(**s) for s in specs], progress=progress)
        model = NavigationModel(cfg).fit(prepared, geometric, progress=progress)
        n_l1 = len(cfg.extractor.layer1_kernels)
        cell_dir.mkdir(parents=True, exist_ok=True)
        model.save(cell_dir / "model.npz")
        s = model.summary_
        crit = s["criterion"]
        row.update(
            k2=int(sum(s["k2"][:n_l1])), k2_all=_k2_text(s["k2"], n_l1), e_bar=crit["e_bar"], eps=crit["eps"], C=crit["C"],
            e_ratio=crit["e_ratio"], eps_ratio=crit["eps_ratio"], c_ratio=crit["c_ratio"], j=crit["j"],
            annealing_iterations=s["annealing"].get("iterations", 0),
            seconds_per_iteration=s["annealing"].get("seconds_per_iteration"),
        )
        atomic_write_json(cell_dir / "summary.json", s)
    except BaseException as e:  # noqa: BLE001 - a cell's failure is data for the table
        if isinstance(e, KeyboardInterrupt):
            raise
        row["error"] = f"{type(e).__name__}: {e}".strip()
        row["traceback"] = traceback.format_exc(limit=6)
    row["seconds"] = time.perf_counter() - t0
    return row


def _k2_text(k2: list[int], n_l1: int) -> str:
    """``23+14+5 / 32 / 32 / 16``: the layer-1 banks, then layers 2-4."""
    return "+".join(str(k) for k in k2[:n_l1]) + "".join(f" / {k}" for k in k2[n_l1:])


def _finish(rows: list[dict], cfg: RootConfig) -> list[dict]:
    ok = [r for r in rows if r.get("error") is None]
    if ok:
        c_min = min(r["C"] for r in ok)
        crit = cfg.training.criterion
        for r in ok:
            v = complex_criterion(r["e_bar"], r["eps"], r["C"], crit.e_max, crit.eps_min, c_min)
            r.update(e_ratio=v.e_ratio, eps_ratio=v.eps_ratio, c_ratio=v.c_ratio, j=v.j, C_min=c_min)
        best = max(ok, key=lambda r: r["j"])
        for r in rows:
            r["best"] = r is best
    rows.sort(key=lambda r: (r["nu"], r["k1"]))
    return rows


def format_table_markdown(rows: list[dict]) -> str:
    head = "| ν | K1 | K2 | Ē/E_max | ε_min/ε | C_min/C | J |\n| --- | --- | --- | --- | --- | --- | --- |\n"
    lines = []
    for r in rows:
        if r.get("error"):
            lines.append(f"| {r['nu']:g} | {r['k1']} | failed: {r['error'][:120].replace('|', '/')} | | | | |")
            continue
        j = f"{r['j']:.6f}"
        if r.get("best"):
            j = f"**{j}** (best)"
        lines.append(f"| {r['nu']:g} | {r['k1']} | {r['k2']} ({r.get('k2_all', '')}) | {r['e_ratio']:.3f} | {r['eps_ratio']:.3f} | "
                     f"{r['c_ratio']:.3f} | {j} |")
    return head + "\n".join(lines) + "\n"


def _format_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    cols = TABLE_COLUMNS + ["k2_all", "best", "e_bar", "eps", "C", "seconds", "error"]
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: r.get(k, "") if r.get(k) is not None else "" for k in cols})
    return buf.getvalue()


def run_sweep(
    cfg: RootConfig,
    train_specs: list,
    nus: list[float] | None = None,
    k1s: list[int] | None = None,
    out_dir: str | Path = "runs/sweep",
    scheduler: Any = None,
    workers: int | None = None,
    progress: bool = True,
) -> list[dict]:
    """Train every (ν, K1) cell; return the table rows (see the module docstring)."""
    from sparsenav.training.experiments import spec_to_dict

    nus = list(nus if nus is not None else cfg.training.sweep.nus)
    k1s = list(k1s if k1s is not None else cfg.training.sweep.k1s)
    if not nus or not k1s:
        raise UsageError("The sweep needs at least one nu and one K1.")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg_data = cfg.model_dump(mode="json")
    specs = [spec_to_dict(s) for s in train_specs]
    cells = [(nu, k1) for nu in nus for k1 in k1s]
    t0 = time.perf_counter()
    rows: list[dict] = []
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(cells), desc="sweep cells", unit="cell")

    def done(row: dict) -> None:
        rows.append(row)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(f"{cell_name(row['nu'], row['k1'])}: " + (f"J={row['j']:.4g}" if row.get("error") is None else "failed"))

    if scheduler is None:
        from concurrent.futures import ProcessPoolExecutor
        import multiprocessing as mp

        n = workers or cfg.training.sweep.workers or os.cpu_count() or 1
        with ProcessPoolExecutor(max_workers=min(n, len(cells)), mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(train_cell, cfg_data, specs, nu, k1, str(out)): (nu, k1) for nu, k1 in cells}
            from concurrent.futures import as_completed

            for f in as_completed(futs):
                nu, k1 = futs[f]
                try:
                    done(f.result())
                except Exception as e:  # a worker that died
                    done({"nu": nu, "k1": k1, "error": f"{type(e).__name__}: {e}"})
    else:
        from dask.distributed import Client, as_completed as das_completed

        own = not isinstance(scheduler, Client)
        client = Client(scheduler) if own else scheduler
        try:
            futs = [client.submit(train_cell, cfg_data, specs, nu, k1, str(out), pure=False, key=f"cell-{cell_name(nu, k1)}-{time.time_ns()}")
                    for nu, k1 in cells]
            keys = {f.key: c for f, c in zip(futs, cells)}
            for f in das_completed(futs):
                nu, k1 = keys[f.key]
                try:
                    done(f.result())
                except Exception as e:
                    done({"nu": nu, "k1": k1, "error": f"{type(e).__name__}: {e}"})
        finally:
            if own:
                client.close()
    if bar is not None:
        bar.close()
    rows = _finish(rows, cfg)
    atomic_write_text(out / "table.md", format_table_markdown(rows))
    atomic_write_text(out / "table.csv", _format_csv(rows))
    atomic_write_json(out / "sweep.json", {"rows": rows, "train": [getattr(s, "label", str(s)) for s in train_specs],
                                           "seconds": time.perf_counter() - t0, "config": cfg_data})
    return rows
