"""``sparsenav bench motion``: the motion front-end's cost per frame and its speed bias on skipped frames.

For each candidate configuration (working size, DIS preset, motion compensation) and each
sequence, the front-end runs on the frames (one thread) at the recorded speed and with
every 2nd and 3rd frame dropped (twice and three times the speed). Reported per
configuration:

- ``ms_per_frame``: the front-end's time per frame (flow, compensation, features), the
  mean over frames the machine-state probe finds uncontended (``bench.machine``), and the
  DIS flow alone;
- ``speed_ratio``: for each speed feature (the ground bands' Tz/h), the median of
  ``true forward motion / feature`` at skip 2 and 3 divided by its value at skip 1. 1.0
  means the feature reads fast motion as well as slow; below 1 it over-reads, above 1 it
  under-reads (the flow falls behind the motion);
- ``correlation``: the feature's correlation with the true forward motion at each speed.

The working size and DIS preset of ``MotionConfig`` were chosen with it
(docs/decisions.md, "Motion front-end").
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from sparsenav.motion.frontend import GROUND_FLOW_SETTINGS

__all__ = ["CANDIDATES", "bench_motion", "format_motion"]

#: candidate front-end configurations: name -> MotionConfig fields
CANDIDATES: dict[str, dict[str, Any]] = {
    "default (320 px, medium, compensated)": {},
    "320 px, medium, not compensated": {"compensate": False},
    "320 px, fast, compensated": {"preset": "fast"},
    "160 px, medium, finest scale 0, compensated": {"width": 160, "finest_scale": 0},
    "480 px, medium, compensated": {"width": 480},
    "320 px, medium with 12 descent iterations, compensated": {"descent_iterations": 12},
    "320 px, medium with 2 refinement iterations, compensated": {"refinement_iterations": 2},
    # the flow without the pull towards its prior (docs/decisions.md, "Flow"): full size, sparse patches
    "320 px at finest scale 0, patch stride 8, 16 descent and no refinement iterations, compensated":
        {k: GROUND_FLOW_SETTINGS[k] for k in ("finest_scale", "patch_stride", "descent_iterations", "refinement_iterations")},
    # the default's flow for the features, that flow a second time for the ground fit (docs/decisions.md)
    "default, the ground fit on its own flow (ground.flow own)": {"ground": {"flow": "own"}},
}
_SPEED_FEATURES = ("band1_tz_h_vertical", "band2_tz_h_vertical", "band1_tz_h_expansion", "band2_tz_h_expansion")


def bench_motion(sequences: list[Any], candidates: dict[str, dict[str, Any]] | None = None,
                 progress: bool = True) -> dict[str, Any]:
    """Run the benchmark on ``sequences`` (``Sequence`` objects with ground truth); JSON-ready results."""
    from sparsenav.bench.machine import SpeedProbe, one_thread, split_timings
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.config.motion import MotionConfig
    from sparsenav.data.preprocess import prepare
    from sparsenav.motion.flow import DenseFlow
    from sparsenav.motion.frontend import MotionFrontEnd

    one_thread()
    candidates = candidates or CANDIDATES
    probe = SpeedProbe()
    out: dict[str, Any] = {"sequences": [s.name for s in sequences], "configurations": {}}
    for name, fields in candidates.items():
        cfg = MotionConfig(**fields)
        res: dict[str, Any] = {"config": cfg.model_dump(mode="json"), "per_sequence": {}}
        ms_all, pairs, dis_ms = [], [], []
        for seq in sequences:
            p = prepare(seq, PreprocessConfig(), progress=False, motion=cfg).motion
            K = np.asarray(p.camera.K, float)
            size = (p.images.shape[2], p.images.shape[1])
            per: dict[str, Any] = {}
            ratios: dict[str, dict[int, float]] = {f: {} for f in _SPEED_FEATURES}
            corr: dict[str, dict[int, float]] = {f: {} for f in _SPEED_FEATURES}
            for k in (1, 2, 3):
                q = p.skipped(k) if k > 1 else p
                fe = MotionFrontEnd(cfg, K, size)
                names = list(fe.names)
                F = np.full((len(q.images), fe.n_features), np.nan)
                last = probe()
                for i in range(len(q.images)):
                    t0 = time.perf_counter()
                    st = fe.step(q.images[i])
                    dt = (time.perf_counter() - t0) * 1e3
                    after = probe()
                    if st is not None:
                        F[i] = st.features
                        if k == 1:
                            ms_all.append(dt)
                            pairs.append((last, after))
                    last = after
                dz = np.asarray(q.targets(), float)[1:, 1]
                for f in _SPEED_FEATURES:
                    v = F[1:, names.index(f)]
                    ok = np.abs(v) > 1e-6
                    ratios[f][k] = float(np.median(dz[ok] / v[ok]))
                    corr[f][k] = float(np.corrcoef(v, dz)[0, 1])
            dis = DenseFlow(cfg)
            for i in range(1, min(len(p.images), 60)):
                t0 = time.perf_counter()
                dis(p.images[i - 1], p.images[i])
                dis_ms.append((time.perf_counter() - t0) * 1e3)
            per["speed_ratio"] = {f: {f"skip{k}": ratios[f][k] / ratios[f][1] for k in (2, 3)} for f in _SPEED_FEATURES}
            per["correlation"] = {f: {f"skip{k}": corr[f][k] for k in (1, 2, 3)} for f in _SPEED_FEATURES}
            res["per_sequence"][seq.name] = per
            if progress:
                import sys

                print(f"{name}: {seq.name} done", file=sys.stderr, flush=True)
        st = split_timings(np.asarray(ms_all), np.asarray(pairs, float).reshape(-1, 2))
        res["ms_per_frame"] = st["ms_per_frame"]
        res["ms_per_frame_all_frames"] = st["ms_per_frame_all_frames"]
        res["dis_ms_per_frame_median"] = float(np.median(dis_ms)) if dis_ms else float("nan")
        res["working_size"] = list(size)
        # the mean over the sequences and the speed features, per skip
        for key in ("speed_ratio",):
            res[key] = {f"skip{k}": float(np.mean([res["per_sequence"][s][key][f][f"skip{k}"]
                                                   for s in res["per_sequence"] for f in _SPEED_FEATURES])) for k in (2, 3)}
        res["correlation"] = {f"skip{k}": float(np.mean([res["per_sequence"][s]["correlation"][f][f"skip{k}"]
                                                        for s in res["per_sequence"] for f in _SPEED_FEATURES]))
                              for k in (1, 2, 3)}
        out["configurations"][name] = res
    return out


def format_motion(r: dict[str, Any]) -> str:
    lines = [f"sequences: {', '.join(r['sequences'])}",
             "configuration | working size | ms/frame (DIS alone) | speed ratio skip2 / skip3 (1 = no under-read) | "
             "correlation skip1 / 2 / 3"]
    for name, c in r["configurations"].items():
        lines.append(f"{name} | {c['working_size'][0]}x{c['working_size'][1]} | {c['ms_per_frame']:.2f} "
                     f"({c['dis_ms_per_frame_median']:.2f}) | {c['speed_ratio']['skip2']:.3f} / {c['speed_ratio']['skip3']:.3f} | "
                     f"{c['correlation']['skip1']:.2f} / {c['correlation']['skip2']:.2f} / {c['correlation']['skip3']:.2f}")
    return "\n".join(lines)
