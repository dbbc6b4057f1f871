"""Where a standalone frame's time goes (BENCHMARKS.md, "Where the standalone frame goes"): a model streamed
over KITTI frames with the ``Navigator``, one thread, each part of the frame timed by a wrapper.

    .venv/bin/python scripts/frame_parts.py --model MODEL [--kitti ../shared/data/kitti] [--sequence 07]
        [--frames 0:160] [--rounds 4]

MODEL: a model file (``sparsenav train``, or a fold's ``model.npz`` / ``corrector_flow_model.npz`` of
``sparsenav loso --out``). Prints, for the round with the lowest mean frame time, the milliseconds a frame of
each part (nested parts are indented under the part that calls them) and of the whole ``Navigator.process``.
The wrappers cost about 1 us a call, so the parts add up to a little more than a frame streamed without them.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time

# (label, module, class, attribute, depth): depth indents the parts called inside another
PARTS = (
    ("preprocess (the motion stream's resize)", "sparsenav.data.preprocess", "Preprocessor", "__call__", 0),
    ("motion front-end step", "sparsenav.motion.frontend", "MotionFrontEnd", "step", 0),
    ("compensated flow (warps + DIS + recomposition)", "sparsenav.motion.frontend", "MotionFrontEnd", "_compensated", 1),
    ("DIS", "sparsenav.motion.flow", "DenseFlow", "__call__", 2),
    ("ground-plane estimate", "sparsenav.motion.ground", "GroundPlaneEstimator", "estimate", 1),
    ("robust refinement (Gauss-Newton)", "sparsenav.motion.ground", "GroundPlaneEstimator", "_refine", 2),
    ("flow features", "sparsenav.motion.features", "FlowFeatures", "__call__", 1),
    ("geometric fits", "sparsenav.motion.features", "FlowFeatures", "_geometric", 2),
    ("standstill check", "sparsenav.motion.ground", "StandstillDetector", "check", 1),
    ("depth carrier", "sparsenav.motion.carry", "SceneDepthCarrier", "step", 1),
    ("flow-odometry partner (corrector models)", "sparsenav.baseline.flow_odometry", "FlowOdometry", "step", 0),
    ("ground prior (twice a frame)", "sparsenav.training.model", "NavigationModel", "ground_input", 0),
    ("read-out and classifier", "sparsenav.training.model", "NavigationModel", "decide", 0),
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True, help="a model file (standalone or corrector)")
    ap.add_argument("--kitti", default="../shared/data/kitti", help="KITTI odometry root")
    ap.add_argument("--sequence", default="07")
    ap.add_argument("--frames", default="0:160", help="A:B, the frames streamed")
    ap.add_argument("--rounds", type=int, default=4, help="rounds after one warm-up round; the fastest is shown")
    a = ap.parse_args(argv)

    import importlib

    from sparsenav.bench.machine import one_thread
    from sparsenav.config.runtime import RuntimeConfig
    from sparsenav.data.base import parse_frame_range
    from sparsenav.data.sources import SourceSpec, open_source
    from sparsenav.errors import SparsenavError
    from sparsenav.runtime.stream import Navigator
    from sparsenav.training.model import NavigationModel

    one_thread()
    try:
        i0, i1 = parse_frame_range(a.frames)
        model = NavigationModel.load(a.model)
        seq = open_source(SourceSpec("kitti", path=a.kitti, sequence=a.sequence, frames=(i0, i1)))
    except (ValueError, SparsenavError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    frames = [seq.frame(i) for i in range(len(seq))]
    acc: dict[str, float] = {}
    for label, mod, cls, attr, _ in PARTS:
        owner = getattr(importlib.import_module(mod), cls)
        f = getattr(owner, attr)

        def timed(*args, _f=f, _label=label, **kw):
            t0 = time.perf_counter()
            try:
                return _f(*args, **kw)
            finally:
                acc[_label] = acc.get(_label, 0.0) + time.perf_counter() - t0

        setattr(owner, attr, functools.wraps(f)(timed))

    def one_round() -> tuple[float, dict[str, float]]:
        acc.clear()
        nav = Navigator(model, seq.camera, RuntimeConfig(orb_thread=False))
        total, n = 0.0, 0
        for i, fr in enumerate(frames):
            t0 = time.perf_counter()
            r = nav.process(fr, float(seq.timestamps[i]), i)
            dt = time.perf_counter() - t0
            if r.ready:
                total, n = total + dt, n + 1
        nav.close()
        return total / max(1, n) * 1e3, {k: v / len(frames) * 1e3 for k, v in acc.items()}

    one_round()
    best = min((one_round() for _ in range(max(1, a.rounds))), key=lambda r: r[0])
    print(f"{a.model} on KITTI {a.sequence}[{i0}:{i1}], one thread: {best[0]:.2f} ms a frame "
          f"({1e3 / best[0]:.1f} frames/s), the fastest of {a.rounds} rounds\n")
    print("| part | ms a frame | share of the frame |")
    print("| --- | --- | --- |")
    for label, *_, depth in PARTS:
        v = best[1].get(label, 0.0)
        print(f"| {'· ' * depth}{label} | {v:.2f} | {100 * v / best[0]:.0f} % |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
