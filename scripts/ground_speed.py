"""Milliseconds of the ground-plane estimate a frame on one thread, KITTI 320 x 97 (docs/results.md).

    .venv/bin/python scripts/ground_speed.py --kitti ../shared/data/kitti

The front-end runs once over 00[0:200], 03[0:400] and 07[0:160] to get its flows (and each frame's
prior); then the estimator alone runs over all of them, ``time.perf_counter`` around the whole
sequence, one thread (``threadpoolctl``, ``cv2.setNumThreads(1)``), three repetitions (the best and the
median are printed). DIS alone on the same frames is timed beside it: the development VM's speed swings
2-4x, and DIS took 3.5 ms a frame when the front-end was tuned (docs/decisions.md).
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", default="../shared/data/kitti")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)

    from sparsenav.bench.machine import one_thread
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.config.motion import MotionConfig
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare
    from sparsenav.motion.flow import DenseFlow
    from sparsenav.motion.frontend import MotionFrontEnd
    from sparsenav.motion.ground import GroundPlaneEstimator

    one_thread()
    cfg = MotionConfig()
    seqs = []
    for sid, n in (("00", 200), ("03", 400), ("07", 160)):
        p = prepare(KittiSequence(args.kitti, sid).select(0, n), PreprocessConfig(), progress=False, motion=cfg)
        m = p.motion
        fe = MotionFrontEnd(cfg, m.camera.K, (m.images.shape[2], m.images.shape[1]))
        flows = [st.flow for st in (fe.step(f) for f in m.images) if st is not None]
        seqs.append((m.images, m.camera.K, flows))
    n_frames = sum(len(f) for *_, f in seqs)
    est_ms, dis_ms = [], []
    for _ in range(int(args.repeat)):
        t0 = time.perf_counter()
        for _, K, flows in seqs:
            est = GroundPlaneEstimator(K, (flows[0].shape[1], flows[0].shape[0]), cfg.ground)
            prev = None
            for f in flows:
                prev = est.estimate(f, prior_motion=prev)
        est_ms.append((time.perf_counter() - t0) / n_frames * 1e3)
        dis = DenseFlow(cfg)
        t0 = time.perf_counter()
        for imgs, _, _ in seqs:
            for i in range(1, len(imgs)):
                dis(imgs[i - 1], imgs[i])
        dis_ms.append((time.perf_counter() - t0) / n_frames * 1e3)
    print(f"ground estimate: best {min(est_ms):.2f} ms, median {np.median(est_ms):.2f} ms a frame over {n_frames} frames; "
          f"DIS alone: best {min(dis_ms):.2f}, median {np.median(dis_ms):.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
