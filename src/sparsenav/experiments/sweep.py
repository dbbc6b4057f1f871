"""The ν × K1 study of Table 1: one training per grid cell, the table of J and its factors.

``run_sweep`` trains one model per cell (``extractor.gscng.nu`` = ν, ``extractor.k1`` = K1)
with the same code path on two back-ends: a ``concurrent.futures.ProcessPoolExecutor``
(default) or a ``dask.distributed.Client`` (``scheduler`` = the address of a running
scheduler, or a ``Client`` / ``LocalCluster`` object). Each cell runs ``train_cell``,
which catches its own errors: a failing cell becomes a table row with its error and does
not lose the other cells.

On a Dask cluster (``pip install 'sparsenav[dask]'``):

- The address is checked first: a malformed one is a usage error, a scheduler that does
  not answer within ``connect_timeout`` (10 s) an error, both before the output folder
  exists. With no worker on the scheduler the sweep says that it waits and gives up after
  ``worker_timeout`` (300 s; 0 waits without limit); cells left waiting when every worker
  has gone for that long become failed rows, the finished ones are kept.
- Workers must import the same sparsenav (and its dependencies) as the client, and read the
  training data **at the same absolute path** as the client: every data path is made
  absolute against the client's working folder before the cells are submitted
  (``os.path.abspath``, symbolic links kept), so a shared file system or an identical copy
  at that path is needed. Workers write nothing: each returns its cell's model file as bytes
  with the summary, and the client writes every output under ``out_dir``, each cell as
  soon as it finishes (Ctrl-C keeps them and the table of the finished cells).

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

import asyncio
import csv
import io
import os
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path
from typing import Any

from sparsenav.config import RootConfig
from sparsenav.errors import SparsenavError, UsageError
from sparsenav.io.atomic import atomic_open, atomic_write_json, atomic_write_text
from sparsenav.training.criterion import complex_criterion

__all__ = ["train_cell", "run_sweep", "connect_scheduler", "absolute_specs", "cell_name", "format_table_markdown",
           "SchedulerError", "TABLE_COLUMNS", "DASK_EXTRA"]

TABLE_COLUMNS = ["nu", "k1", "k2", "e_ratio", "eps_ratio", "c_ratio", "j"]
#: How to install what ``scheduler=`` needs.
DASK_EXTRA = "pip install 'sparsenav[dask]'"
CONNECT_TIMEOUT_S = 10.0
WORKER_TIMEOUT_S = 300.0
_PATH_KEYS = ("path", "poses", "calib")
_POLL_S = 0.2
_WORKER_CHECK_S = 2.0


class SchedulerError(SparsenavError):
    """The Dask scheduler does not answer, or no worker joins it (exit code 1)."""

    exit_code = 1


def cell_name(nu: float, k1: int) -> str:
    return f"{nu:g}_{k1}"


def train_cell(cfg_data: dict, specs: list[dict], nu: float, k1: int, progress: bool = False) -> dict:
    """Train one cell; never raises (errors go in the row) and writes nothing where it runs.

    The row carries the model file's bytes (``model_npz``, what ``NavigationModel.save``
    writes) and the training summary (``summary``): the client writes them, so a Dask
    worker's working folder and disk play no part.
    """
    t0 = time.perf_counter()
    row: dict[str, Any] = {"nu": float(nu), "k1": int(k1), "error": None}
    try:
        from sparsenav.experiments.protocols import DataSpec, load_training_data
        from sparsenav.training.model import NavigationModel

        cfg = RootConfig.model_validate(cfg_data)
        cfg.extractor.gscng.nu = float(nu)
        cfg.extractor.k1 = int(k1)
        cfg = RootConfig.model_validate(cfg.model_dump())
        prepared, geometric = load_training_data(cfg, [DataSpec(**s) for s in specs], progress=progress)
        model = NavigationModel(cfg).fit(prepared, geometric, progress=progress)
        n_l1 = len(cfg.extractor.layer1_kernels)
        with tempfile.TemporaryDirectory(prefix="sparsenav-cell-") as tmp:
            model.save(Path(tmp) / "model.npz")
            model_npz = (Path(tmp) / "model.npz").read_bytes()
        s = model.summary_
        crit = s["criterion"]
        row.update(
            k2=int(sum(s["k2"][:n_l1])), k2_all=_k2_text(s["k2"], n_l1), e_bar=crit["e_bar"], eps=crit["eps"], C=crit["C"],
            e_ratio=crit["e_ratio"], eps_ratio=crit["eps_ratio"], c_ratio=crit["c_ratio"], j=crit["j"],
            annealing_iterations=s["annealing"].get("iterations", 0),
            seconds_per_iteration=s["annealing"].get("seconds_per_iteration"),
            model_npz=model_npz, summary=s,
        )
    except BaseException as e:  # noqa: BLE001 - a cell's failure is data for the table
        if isinstance(e, KeyboardInterrupt):
            raise
        row["error"] = f"{type(e).__name__}: {e}".strip()
        row["traceback"] = traceback.format_exc(limit=6)
    row["seconds"] = time.perf_counter() - t0
    return row


def _write_cell(out: Path, row: dict) -> None:
    """Write a finished cell's ``model.npz`` and ``summary.json`` under ``out/cells`` (client side)."""
    model_npz, summary = row.pop("model_npz", None), row.pop("summary", None)
    if row.get("error") is not None or model_npz is None:
        return
    cell_dir = out / "cells" / cell_name(row["nu"], row["k1"])
    try:
        with atomic_open(cell_dir / "model.npz", "wb") as fh:
            fh.write(model_npz)
        atomic_write_json(cell_dir / "summary.json", summary)
    except OSError as e:
        row["error"] = f"could not write the cell's model under {cell_dir}: {e.strerror or e}"


def absolute_specs(specs: list[dict]) -> list[dict]:
    """The source specs with every file path made absolute against this process's working folder.

    ``os.path.abspath`` (symbolic links kept): a worker elsewhere resolves the same name.
    """
    out = []
    for s in specs:
        s = dict(s)
        for key in _PATH_KEYS:
            if s.get(key) and s.get("kind") != "camera":
                s[key] = os.path.abspath(os.path.expanduser(str(s[key])))
        out.append(s)
    return out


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


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def connect_scheduler(address: str, connect_timeout: float = CONNECT_TIMEOUT_S, worker_timeout: float | None = WORKER_TIMEOUT_S,
                      notice: Callable[[str], None] = _stderr) -> Any:
    """A ``dask.distributed.Client`` on the scheduler at ``address`` that has at least one worker.

    Raises ``UsageError`` (exit 2) for a malformed address or without the ``dask`` extra,
    ``SchedulerError`` (exit 1) when nothing answers within ``connect_timeout`` seconds or
    no worker joins within ``worker_timeout`` (``None`` or 0: wait without limit; the wait
    is announced through ``notice``).
    """
    address = str(address).strip()
    if not address:
        raise UsageError("--scheduler is empty; give a Dask scheduler address such as tcp://host:8786.")
    try:
        from dask.distributed import Client
    except ImportError:
        raise UsageError(f"A Dask scheduler ({address}) needs the dask extra, which is not installed: {DASK_EXTRA}.") from None
    try:
        # a bare connection first: a failed ``Client(...)`` leaves an object whose clean-up prints a traceback
        asyncio.run(_probe(address, connect_timeout))
        client = Client(address, timeout=connect_timeout, set_as_default=False)
    except (ValueError, TypeError) as e:
        raise UsageError(f"--scheduler {address!r} is not a usable Dask scheduler address ({e}); "
                         "expected e.g. tcp://host:8786.") from None
    except (OSError, TimeoutError):
        raise SchedulerError(f"No Dask scheduler answered at {address} within {connect_timeout:g} s "
                             "(is `dask scheduler` running there? --connect-timeout sets the wait).") from None
    try:
        if not _n_workers(client):
            limit = f"up to {worker_timeout:g} s" if worker_timeout else "without a time limit"
            notice(f"waiting for Dask workers to join the scheduler at {address} ({limit}; start one with "
                   f"`dask worker {address}`)")
            try:
                client.wait_for_workers(1, timeout=worker_timeout or None)
            except (TimeoutError, OSError):
                raise SchedulerError(f"No Dask worker joined the scheduler at {address} within {worker_timeout:g} s "
                                     f"(start one with `dask worker {address}`; --worker-timeout sets the wait).") from None
    except BaseException:
        client.close()
        raise
    return client


async def _probe(address: str, timeout: float) -> None:
    """Connect and ask for the peer's identity; ``OSError`` unless a Dask scheduler answers in time."""
    from distributed.comm import connect
    from distributed.security import Security

    async def ask() -> Any:
        comm = await connect(address, timeout=timeout, **Security().get_connection_args("client"))
        try:
            await comm.write({"op": "identity", "reply": True})
            return await comm.read()
        finally:
            await comm.close()

    try:
        ident = await asyncio.wait_for(ask(), timeout)
    except TimeoutError:
        raise OSError(f"no answer within {timeout:g} s") from None
    if not (isinstance(ident, dict) and ident.get("type") == "Scheduler"):
        raise OSError("the peer is not a Dask scheduler")


def _n_workers(client: Any) -> int:
    return len(client.nthreads())


def run_sweep(
    cfg: RootConfig,
    train_specs: list,
    nus: list[float] | None = None,
    k1s: list[int] | None = None,
    out_dir: str | Path = "runs/sweep",
    scheduler: Any = None,
    workers: int | None = None,
    progress: bool = True,
    connect_timeout: float = CONNECT_TIMEOUT_S,
    worker_timeout: float | None = WORKER_TIMEOUT_S,
    notice: Callable[[str], None] = _stderr,
) -> list[dict]:
    """Train every (ν, K1) cell; return the table rows (see the module docstring).

    ``scheduler``: ``None`` (local processes), an address (connected with
    :func:`connect_scheduler` before ``out_dir`` is created), or a ``Client`` / cluster.
    """
    from sparsenav.experiments.protocols import spec_to_dict

    if "codes" not in cfg.training.features:
        raise UsageError("The nu x K1 study varies the sparse-coding network: it needs training.features codes or "
                         "motion+codes (e.g. load_config(preset='paper')).")
    nus = list(nus if nus is not None else cfg.training.sweep.nus)
    k1s = list(k1s if k1s is not None else cfg.training.sweep.k1s)
    if not nus or not k1s:
        raise UsageError("The sweep needs at least one nu and one K1.")
    cfg_data = cfg.model_dump(mode="json")
    specs = absolute_specs([spec_to_dict(s) for s in train_specs])
    cells = [(nu, k1) for nu in nus for k1 in k1s]
    client, own = None, False
    if scheduler is not None:
        client, own = _client_for(scheduler, connect_timeout, worker_timeout, notice)
    out = Path(out_dir)
    t0 = time.perf_counter()
    rows: list[dict] = []
    bar = None
    try:
        out.mkdir(parents=True, exist_ok=True)
        if progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(cells), desc="sweep cells", unit="cell")

        def done(row: dict) -> None:
            _write_cell(out, row)
            rows.append(row)
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(f"{cell_name(row['nu'], row['k1'])}: "
                                    + (f"J={row['j']:.4g}" if row.get("error") is None else "failed"))

        if client is None:
            _run_local(cfg_data, specs, cells, workers or cfg.training.sweep.workers or os.cpu_count() or 1, done)
        else:
            _run_dask(client, cfg_data, specs, cells, done, worker_timeout, notice)
    except KeyboardInterrupt:
        if rows:  # the finished cells' models are written; keep their table too
            _write_tables(out, _finish(rows, cfg), cfg_data, train_specs, time.perf_counter() - t0, interrupted=True)
        raise
    finally:
        if bar is not None:
            bar.close()
        if own:
            client.close()
    rows = _finish(rows, cfg)
    _write_tables(out, rows, cfg_data, train_specs, time.perf_counter() - t0)
    return rows


def _client_for(scheduler: Any, connect_timeout: float, worker_timeout: float | None,
                notice: Callable[[str], None]) -> tuple[Any, bool]:
    """(client, whether this call owns it) for an address, a ``Client`` or a cluster object."""
    if isinstance(scheduler, (str, os.PathLike)):
        return connect_scheduler(str(scheduler), connect_timeout, worker_timeout, notice), True
    from dask.distributed import Client

    if isinstance(scheduler, Client):
        return scheduler, False
    return Client(scheduler, set_as_default=False), True


def _run_local(cfg_data: dict, specs: list[dict], cells: list, n: int, done: Callable[[dict], None]) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    with ProcessPoolExecutor(max_workers=min(n, len(cells)), mp_context=mp.get_context("spawn")) as ex:
        futs = {ex.submit(train_cell, cfg_data, specs, nu, k1): (nu, k1) for nu, k1 in cells}
        for f in as_completed(futs):
            nu, k1 = futs[f]
            try:
                done(f.result())
            except Exception as e:  # a worker that died
                done({"nu": nu, "k1": k1, "error": f"{type(e).__name__}: {e}"})


def _run_dask(client: Any, cfg_data: dict, specs: list[dict], cells: list, done: Callable[[dict], None],
              worker_timeout: float | None, notice: Callable[[str], None]) -> None:
    """Submit the cells, collect the rows; cells still pending when no worker has been there for
    ``worker_timeout`` seconds become failed rows (the finished ones are kept)."""
    from dask.distributed import as_completed

    stamp = time.time_ns()
    futs = {client.submit(train_cell, cfg_data, specs, nu, k1, pure=False, key=f"cell-{cell_name(nu, k1)}-{stamp}"): (nu, k1)
            for nu, k1 in cells}
    pending = dict(futs)
    ac = as_completed(list(futs), loop=client.loop)
    alone_since: float | None = None
    last_check = time.monotonic()
    while pending:
        batch = ac.next_batch(block=False)
        for f in batch:
            nu, k1 = pending.pop(f)
            try:
                done(f.result())
            except Exception as e:  # the worker died, the task was cancelled, ...
                done({"nu": nu, "k1": k1, "error": f"{type(e).__name__}: {e}".strip()})
        if batch or not pending:
            alone_since = None
            continue
        time.sleep(_POLL_S)
        now = time.monotonic()
        if now - last_check < _WORKER_CHECK_S:
            continue
        last_check = now
        try:
            n = _n_workers(client)
        except OSError:
            n = 0
        if n:
            alone_since = None
        elif alone_since is None:
            alone_since = now
            limit = f"up to {worker_timeout:g} s" if worker_timeout else "without a time limit"
            notice(f"no Dask worker left on the scheduler; {len(pending)} cell(s) wait for one ({limit})")
        elif worker_timeout and now - alone_since >= worker_timeout:
            for f, (nu, k1) in pending.items():
                f.cancel()
                done({"nu": nu, "k1": k1, "error": f"no Dask worker was on the scheduler for {worker_timeout:g} s (--worker-timeout)"})
            pending.clear()


def _write_tables(out: Path, rows: list[dict], cfg_data: dict, train_specs: list, seconds: float,
                  interrupted: bool = False) -> None:
    atomic_write_text(out / "table.md", format_table_markdown(rows))
    atomic_write_text(out / "table.csv", _format_csv(rows))
    atomic_write_json(out / "sweep.json", {"rows": rows, "train": [getattr(s, "label", str(s)) for s in train_specs],
                                           "seconds": seconds, "interrupted": interrupted, "config": cfg_data})
