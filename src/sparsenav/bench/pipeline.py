"""``sparsenav bench pipeline``: per-frame latency of the whole navigation pipeline.

Measures, on one thread (BLAS, numba and OpenCV limited to 1 thread), streaming frames
one at a time from the source exactly as ``sparsenav run`` does, four models:

- ``standalone``: the default model (motion features: undistortion and resize of the
  frame to the flow's working size, motion-compensated DIS flow, its features, the
  ELM read-out and the turn classifier, pose integration), in ms and frames/s;
- ``corrector_flow``: the default corrector, whose partner is the flow odometry on the
  model's own flow (the essential matrix by USAC on the flow's grid);
- ``corrector``: the corrector with the paper's partner, ORB-100 on the full-resolution
  frame, with ORB in the same thread and, for information, in its worker thread
  (``corrector_threaded_frames_per_s``);
- ``paper``: for information, the paper's configuration (``--preset paper``: the 4-layer
  sparse-coding network), standalone;
- the ORB baseline's per-frame time (``OrbOdometry.step``) in the same process, after the
  standalone model's passes and each in a pass of its own over the frames, with the models'
  essential-matrix estimator (``orb_ms_per_frame``) and with each of them
  (``orb_ms_per_frame_by_estimator``: classic RANSAC, USAC, MAGSAC++); not between the model's
  frames, whose caches ORB's full-resolution pyramid would empty (a stream of the standalone model
  runs no ORB);
- every timed frame between two machine-state probes (:mod:`sparsenav.bench.machine`): the
  headline figures are the mean over the frames the probes find uncontended (another
  tenant's work on the shared core halves the speed of a development VM within seconds),
  the ``*_all_frames`` figures beside them count every frame; fewer than 5 uncontended
  frames and the headline is all frames (``machine_state`` says which). Each pass streams
  the frames again (a fresh ``Navigator``) until 40 frames ran uncontended or a minute has
  passed (``*_stream_rounds`` in the results);
- the peak resident memory of each streaming process (``peak_mb``, the largest of the
  default model and the correctors, against the target; ``peak_mb_paper`` beside it: each mode streams in
  its own fresh subprocess, so training or other work never inflates the figure; a short
  run of each mode before it fills numba's on-disk cache, so that the figure is the steady
  state of an installed system, not a first run's one-off compilation), with where it
  grows (``peak_mb_after_imports``, ``_after_load``, ``_after_warmup``), and the resident memory by kind at
  the end of each stream (``rss_mb_at_end``: ``anon``, the process's own; ``file``, the mapped libraries,
  which move with the page cache's state; ``shmem``).

Decisions: frames before the first full K1 stack (no prediction yet) are not timed; a
warm-up pass over the first K1 + 1 frames loads the compiled kernels before timing, and
the garbage of start-up is collected (``gc.collect()``) before the timed passes;
reading/decoding the frame from disk is not part of the latency (a camera delivers it).
Without ``--model`` and friends the models are trained first on the source's first
``train_frames`` frames with the default configuration (and ``--preset paper`` for
``paper``: K1 = 5, the default nu, annealing off, which does not change the per-frame cost;
60 frames grow K2 = 19 / 10 / 6, 171 M multiply-adds per frame, about the 40 stacks of
``bench extractor``). ``config`` in the results says what was timed.
"""

from __future__ import annotations

import gc
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["bench_pipeline", "TARGETS"]

TARGETS = {"standalone_frames_per_s": 100.0, "corrector_flow_frames_per_s": 80.0, "corrector_frames_per_s": 40.0,
           "peak_mb": 250.0, "mavlink_ms_per_frame": 0.3}
#: the benchmark's models: key -> (description, configuration overrides)
MODES = {
    "standalone": ("default model (motion features)", ["training.mode=standalone"]),
    "corrector_flow": ("corrector, flow-odometry partner", ["training.mode=corrector", "training.partner=flow"]),
    "corrector": ("corrector, ORB-100 partner", ["training.mode=corrector", "training.partner=orb"]),
    "paper": ("the paper's configuration (sparse codes), standalone", ["training.mode=standalone"]),
}


def _proc_status_mb() -> dict[str, float]:
    """The memory fields of ``/proc/self/status`` (``VmHWM``, ``RssAnon``, ...) in MB; empty where the kernel
    does not give them (not Linux)."""
    out: dict[str, float] = {}
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            name, _, rest = line.partition(":")
            parts = rest.split()
            if len(parts) == 2 and parts[1] == "kB":
                out[name] = int(parts[0]) / 1024.0
    except (OSError, ValueError):  # pragma: no cover - not Linux
        return {}
    return out


def _peak_mb() -> float:
    """Peak resident memory of this process (VmHWM; ru_maxrss would carry the parent's peak across fork+exec)."""
    peak = _proc_status_mb().get("VmHWM")
    return peak if peak is not None else resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _rss_parts_mb() -> dict[str, float]:
    """This process's resident memory now, by kind (``/proc/self/status``): ``anon`` (its own heap and
    arrays), ``file`` (mapped files: the libraries' code and data, shared with other processes and
    reclaimable) and ``shmem``; empty where the kernel does not say. The file part moves with the page
    cache's state: minutes after a fresh checkout's install the same imports measured 27 MB more than after the
    cache was dropped (BENCHMARKS.md, "Where the memory goes")."""
    status = _proc_status_mb()
    return {kind: status[name] for name, kind in (("RssAnon", "anon"), ("RssFile", "file"), ("RssShmem", "shmem"))
            if name in status}


def _open(spec: dict[str, Any]):
    from sparsenav.data.sources import SourceSpec, open_source

    return open_source(SourceSpec(**spec))


def _stats(ms: list[float], probes: Any) -> dict[str, Any]:
    """Per-frame statistics; ``probes``: each frame's (before, after) machine-state probes,
    or one probe more than ``ms`` in a chain (:func:`bench.machine.split_timings`)."""
    from sparsenav.bench.machine import split_timings

    a = np.asarray(ms, float)
    out = split_timings(a, probes)  # NaN figures when no frame was timed
    q = np.percentile(a, [50, 95]) if len(a) else (float("nan"), float("nan"))
    out.update({"p50_ms": float(q[0]), "p95_ms": float(q[1]), "n": int(len(a))})
    return out


def _worker(args: dict[str, Any]) -> dict[str, Any]:
    """Stream the source through one model in this (fresh) process; returns timings."""
    from sparsenav.bench.machine import one_thread

    one_thread()
    from sparsenav.baseline.orb import ESTIMATORS, OrbOdometry
    from sparsenav.config.runtime import RuntimeConfig
    from sparsenav.runtime.stream import Navigator
    from sparsenav.training.model import NavigationModel

    peak_imports = _peak_mb()
    model = NavigationModel.load(args["model"])
    seq = _open(args["source"])
    n = min(len(seq), int(args["frames"]))
    min_uncontended, max_s = int(args.get("min_uncontended", 40)), float(args.get("max_s", 60.0))
    out: dict[str, Any] = {"mode": model.mode, "frames": n, "peak_mb_after_imports": peak_imports,
                           "peak_mb_after_load": _peak_mb()}
    passes = [("same_thread", False)] + ([("threaded", True)] if model.partner == "orb" else [])
    # warm-up: the first frames load the compiled kernels (about a second), which is start-up
    # time, not per-frame latency
    warm = Navigator(model, seq.camera, RuntimeConfig(orb_thread=False))
    for i in range(min(n, model.k1 + 1)):
        warm.process(seq.frame(i), float(seq.timestamps[i]), i)
    warm.close()
    out["peak_mb_after_warmup"] = _peak_mb()
    # start-up garbage (model loading, kernel loading) is collected now rather than by a full
    # collection inside the timed frames (one took 100 ms in a profiled run; in steady state
    # 150 frames triggered none)
    gc.collect()
    from sparsenav.bench.machine import SpeedProbe, uncontended_mask

    probe = SpeedProbe()
    for name, threaded in passes:
        ms, pairs = [], []
        t_start, rounds = time.perf_counter(), 0
        # the stream runs again (a fresh Navigator) until 40 frames ran uncontended or a minute
        # has passed, so that a run sees the machine's fast state when it has one
        while True:
            nav = Navigator(model, seq.camera, RuntimeConfig(orb_thread=threaded))
            last = probe()
            for i in range(n):
                frame = seq.frame(i)
                t0 = time.perf_counter()
                r = nav.process(frame, float(seq.timestamps[i]), i)
                dt = (time.perf_counter() - t0) * 1000.0
                after = probe()
                if r.ready:
                    ms.append(dt)
                    pairs.append((last, after))
                last = after
            nav.close()
            rounds += 1
            frame_probes = np.asarray(pairs, float).reshape(-1, 2)
            if int(uncontended_mask(frame_probes).sum()) >= min_uncontended or not pairs \
                    or time.perf_counter() - t_start >= max_s:
                break
        out[f"{name}_stream_rounds"] = rounds
        out[name] = _stats(ms, frame_probes)
    if args.get("time_orb"):
        # ORB-100 with each essential-matrix estimator (the model's own first), each in its own pass
        # over the frames as in a stream, after the model's passes: run between the model's frames, ORB's
        # full-resolution pyramid evicted the model's working set from the caches and slowed the
        # standalone frame by up to 30 % (10.2 -> 13.2 ms, three estimators interleaved; BENCHMARKS.md,
        # "Method"). The price: ORB-100, the yardstick, now runs a minute after the model's frames, not
        # between them, so on a VM whose speed swings their ratio compares two moments
        own = model.config.baseline.estimator
        by = {}
        for e in [own] + [e for e in ESTIMATORS if e != own]:
            orb = OrbOdometry(seq.camera, model.config.baseline.model_copy(update={"estimator": e}))
            orb_ms, orb_pairs = [], []
            last = probe()
            for i in range(n):
                st = orb.step(seq.frame(i))
                after = probe()
                if i > 0:
                    orb_ms.append(st.ms)
                    orb_pairs.append((last, after))
                last = after
            by[e] = _stats(orb_ms, np.asarray(orb_pairs, float).reshape(-1, 2))
        out["orb_estimator"] = own
        out["orb_ms_per_frame"] = by[own]["ms_per_frame"]
        out["orb_ms_per_frame_all_frames"] = by[own]["ms_per_frame_all_frames"]
        out["orb_by_estimator"] = {e: {k: by[e][k] for k in ("ms_per_frame", "ms_per_frame_all_frames",
                                                              "frames_uncontended")} for e in ESTIMATORS}
    out["peak_mb"] = _peak_mb()
    out["rss_mb_at_end"] = _rss_parts_mb()
    return out


def _run_worker(args: dict[str, Any], timeout: float = 1800.0) -> dict[str, Any]:
    from sparsenav.errors import DataError

    cmd = [sys.executable, "-m", "sparsenav.bench.pipeline", "--worker", json.dumps(args)]
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    if p.returncode != 0:
        tail = (p.stderr or "").strip().splitlines()[-1:] or ["no message"]
        raise DataError(f"The benchmark worker failed: {tail[0]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def _train(spec: dict[str, Any], mode: str, path: Path, train_frames: int, progress: bool, quick: bool,
           orb_estimator: str = "ransac") -> None:
    from sparsenav.baseline.orb import run_orb
    from sparsenav.config import load_config
    from sparsenav.data.preprocess import prepare
    from sparsenav.training.model import NavigationModel

    sets = ["extractor.k1=5", "training.annealing.enabled=false", f"baseline.estimator={orb_estimator}"] + MODES[mode][1]
    if quick:
        sets += ["extractor.gscng.n_patches=2000", "extractor.gscng.max_epochs=3", "extractor.gscng.max_nodes=32",
                 "elm.max_hidden=100"]
    cfg = load_config(None, sets, preset="paper" if mode == "paper" else None)
    seq = _open(spec)
    seq = seq.select(0, min(len(seq), train_frames))
    prep = prepare(seq, cfg.preprocess, progress=progress, motion=cfg.motion)
    geo = ([run_orb(seq, cfg.baseline, progress=progress).unit_motions()]
           if cfg.training.mode == "corrector" and cfg.training.partner == "orb" else None)
    NavigationModel(cfg).fit([prep], geometric=geo, progress=progress).save(path)


def bench_pipeline(*, model: str | Path | None = None, corrector_model: str | Path | None = None,
                   flow_corrector_model: str | Path | None = None, paper_model: str | Path | None = None,
                   source: dict[str, Any] | None = None, frames: int = 150, train_frames: int = 60,
                   progress: bool = True, quick: bool = False, orb_estimator: str = "ransac",
                   modes: tuple[str, ...] = tuple(MODES)) -> dict[str, Any]:
    """Run the benchmark; returns the JSON-ready results (see module docstring).

    ``model`` / ``flow_corrector_model`` / ``corrector_model`` / ``paper_model``: the model
    files to time (default: trained here). ``orb_estimator`` is ORB-100's essential-matrix
    estimator of the models the benchmark trains; given models keep their own. ``modes``:
    which of ``MODES`` to time.

    ``source`` is a ``SourceSpec`` as a dict; default KITTI 07 from ../shared/data when
    present, else a synthetic flight at KITTI-like resolution.
    """
    from sparsenav.errors import UsageError
    from sparsenav.report import machine_info
    from sparsenav.training.model import NavigationModel

    bad = [m for m in modes if m not in MODES]
    if bad or "standalone" not in modes:
        raise UsageError(f"bench pipeline modes must include 'standalone' and come from {', '.join(MODES)}.")
    if source is None:
        source = default_source()
    t_all = time.perf_counter()
    given = {"standalone": model, "corrector": corrector_model, "corrector_flow": flow_corrector_model, "paper": paper_model}
    res: dict[str, Any] = {"source": source, "threads": 1, "targets": {k: v for k, v in TARGETS.items()
                                                                        if not k.endswith("_frames_per_s")
                                                                        or k[: -len("_frames_per_s")] in modes},
                           "modes": {m: MODES[m][0] for m in modes}}
    runs: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="sparsenav-bench-") as tmp:
        paths = {}
        for mode in modes:
            if given[mode] is not None:
                paths[mode] = str(given[mode])
                continue
            p = Path(tmp) / f"{mode}.npz"
            if progress:
                print(f"training the {MODES[mode][0]} for the benchmark ...", file=sys.stderr)
            t = time.perf_counter()
            _train(source, mode, p, train_frames, progress, quick, orb_estimator)
            res[f"{mode}_train_s"] = time.perf_counter() - t
            paths[mode] = str(p)
        # a short run of each mode in its own process first: it fills numba's on-disk cache, so
        # that the measured processes load the compiled kernels instead of compiling them (a
        # cold-cache compile raised the streaming process's peak by about 20 MB)
        if progress:
            print("filling the compiled-kernel cache ...", file=sys.stderr)
        for mode in modes:
            _run_worker({"model": paths[mode], "source": source, "frames": min(frames, 12), "max_s": 0.0})
        for mode in modes:
            if progress:
                print(f"streaming ({MODES[mode][0]}) ...", file=sys.stderr)
            runs[mode] = _run_worker({"model": paths[mode], "source": source, "frames": frames,
                                      "time_orb": mode == "standalone"})
        config: dict[str, Any] = {}
        for mode in modes:
            m = NavigationModel.load(paths[mode])
            c: dict[str, Any] = {"features": m.feature_set, "partner": m.partner, "k1": m.k1}
            if m.inputs.motion_frames:
                c["motion"] = {"working_size": list(m.motion_size(_open(source).camera)), "preset": m.config.motion.preset,
                               "compensate": m.config.motion.compensate}
            if m.uses_codes:
                ext = m.extractor_
                c.update({"nu": m.config.extractor.gscng.nu, "k2": [int(k) for k in np.atleast_1d(ext.k2_)],
                          "complexity_madds": int(ext.complexity()),
                          "image": [m.config.preprocess.width, m.config.preprocess.height]})
            if m.partner == "orb":
                c.update({"orb_nfeatures": m.config.baseline.nfeatures, "orb_estimator": m.config.baseline.estimator})
            config[mode] = c
        res["config"] = config
    sa = runs["standalone"]
    keys = ("frames_per_s", "ms_per_frame", "p50_ms", "p95_ms", "frames_per_s_all_frames", "frames_uncontended")
    res.update({f"{mode}_{key}": w["same_thread"][key] for mode, w in runs.items() for key in keys})
    res.update({f"{mode}_frames_timed": w["same_thread"]["n"] for mode, w in runs.items()})  # every round of its pass
    co = runs.get("corrector", {})
    res.update({
        "corrector_threaded_frames_per_s": co.get("threaded", {}).get("frames_per_s"),
        "corrector_threaded_frames_per_s_all_frames": co.get("threaded", {}).get("frames_per_s_all_frames"),
        "orb_ms_per_frame": sa.get("orb_ms_per_frame"),
        "orb_estimator": sa.get("orb_estimator"),
        "orb_ms_per_frame_by_estimator": {e: v["ms_per_frame"] for e, v in sa.get("orb_by_estimator", {}).items()},
        "orb_by_estimator": sa.get("orb_by_estimator"),
        "timing": ("mean over the frames the machine-state probe finds uncontended (sparsenav.bench.machine); "
                   "*_all_frames: every frame"),
        "orb_ms_per_frame_all_frames": sa.get("orb_ms_per_frame_all_frames"),
        "machine_state": {k: v["same_thread"].get("machine_state") for k, v in runs.items()},
        "probe_gmacs_min_median_max": [sa["same_thread"].get(f"probe_gmacs_{q}") for q in ("min", "median", "max")],
        # the target is the product's: the default model and the correctors; the paper's configuration
        # (for information) loads numba and its compiled kernels on top
        "peak_mb": max(w["peak_mb"] for m, w in runs.items() if m != "paper"),
        **{f"peak_mb_{mode}": w["peak_mb"] for mode, w in runs.items()},
        "peak_mb_steps": {mode: {k: w.get(k) for k in ("peak_mb_after_imports", "peak_mb_after_load",
                                                         "peak_mb_after_warmup", "peak_mb")} for mode, w in runs.items()},
        # the resident memory by kind at the end of each stream: anon is what the process itself holds, file the
        # mapped libraries (shared, reclaimable; larger right after an install, while the page cache holds them fresh)
        "rss_mb_at_end": {mode: w.get("rss_mb_at_end") for mode, w in runs.items()},
        "peak_mb_after_imports": sa.get("peak_mb_after_imports"),
        "peak_mb_after_model_load": sa.get("peak_mb_after_load"),
        "frames_timed": sa["same_thread"]["n"],
        "stream_rounds": {**{m: w.get("same_thread_stream_rounds") for m, w in runs.items()},
                          "corrector_threaded": co.get("threaded_stream_rounds")},
        "machine": machine_info(),
    })
    # MAVLink out: the per-frame messages of a run sent to a pymavlink receiver on 127.0.0.1 (runtime.mavlink)
    if progress:
        print("sending MAVLink to a local receiver ...", file=sys.stderr)
    from sparsenav.runtime.mavlink import bench_send

    res["mavlink"] = bench_send(n=2000)
    res["mavlink_ms_per_frame"] = res["mavlink"].get("ms_median")
    res["wall_s"] = time.perf_counter() - t_all
    below = ("peak_mb", "mavlink_ms_per_frame")  # targets that are upper bounds
    res["meets_targets"] = {k: (res.get(k, float("nan")) < v if k in below else res.get(k, float("nan")) >= v)
                            for k, v in res["targets"].items()}
    return res


def default_source() -> dict[str, Any]:
    """KITTI 07 in ../shared/data when present (project root or CWD), else a synthetic flight."""
    from sparsenav.experiments.main_job import find_kitti

    root = find_kitti(None)
    if root is not None:
        return {"kind": "kitti", "path": str(root), "sequence": "07", "frames": [None, None]}
    return {"kind": "synthetic", "length": 200, "seed": 0, "frames": [None, None]}


def format_results(r: dict[str, Any]) -> str:
    def f(x: Any, nd: int = 1) -> str:
        return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{nd}f}"

    ok = r.get("meets_targets", {})
    lines = [f"source: {r['source'].get('kind')} {r['source'].get('sequence') or ''}"]
    for mode, what in r.get("modes", {}).items():
        t = r["targets"].get(f"{mode}_frames_per_s")
        tgt = "for information" if t is None else f"target >= {t:g}: {'met' if ok.get(f'{mode}_frames_per_s') else 'NOT met'}"
        extra = (f"; ORB in a thread: {f(r.get('corrector_threaded_frames_per_s'))} frames/s" if mode == "corrector" else "")
        lines.append(f"{mode:15s} {f(r.get(f'{mode}_ms_per_frame'), 2)} ms/frame (median {f(r.get(f'{mode}_p50_ms'), 2)})  "
                     f"{f(r.get(f'{mode}_frames_per_s'))} frames/s ({tgt}){extra}  [{what}; peak {f(r.get(f'peak_mb_{mode}'))} MB]")
    lines += [
        f"ORB-100         {f(r['orb_ms_per_frame'], 2)} ms/frame ({r.get('orb_estimator')}); by estimator: "
        + ", ".join(f"{e} {f(v, 2)}" for e, v in (r.get("orb_ms_per_frame_by_estimator") or {}).items()) + " ms/frame",
        "all frames (contended ones included): " + ", ".join(
            f"{m} {f(r.get(f'{m}_frames_per_s_all_frames'))}" for m in r.get("modes", {})) + " frames/s; uncontended frames: "
        # each pass counts its own frames: it streams the frames again until enough ran uncontended
        + ", ".join(f"{m} {r.get(f'{m}_frames_uncontended')} of {r.get(f'{m}_frames_timed', r.get('frames_timed'))}"
                    for m in r.get("modes", {})),
        f"headline figures from: {r.get('machine_state')}",
        f"peak memory {f(r['peak_mb'])} MB while streaming the default model and the correctors (target < "
        f"{r['targets'].get('peak_mb', float('nan')):g}: {'met' if ok.get('peak_mb') else 'NOT met'}); the paper's "
        f"configuration {f(r.get('peak_mb_paper'))} MB",
        "resident at the end, own (anon) + mapped files: " + ", ".join(
            f"{m} {f(v.get('anon'))} + {f(v.get('file'))} MB" for m, v in (r.get("rss_mb_at_end") or {}).items() if v),
        f"MAVLink out      {f(r.get('mavlink_ms_per_frame'), 3)} ms/frame median to a local receiver (target < "
        f"{r['targets'].get('mavlink_ms_per_frame', float('nan')):g}: {'met' if ok.get('mavlink_ms_per_frame') else 'NOT met'})",
        f"configuration: {r.get('config')}",
    ]
    return "\n".join(lines)


if __name__ == "__main__":  # worker entry point (a fresh process per measured mode)
    if len(sys.argv) == 3 and sys.argv[1] == "--worker":
        print(json.dumps(_worker(json.loads(sys.argv[2]))))
    else:
        print("usage: python -m sparsenav.bench.pipeline --worker JSON (internal; use `sparsenav bench pipeline`)",
              file=sys.stderr)
        sys.exit(2)
