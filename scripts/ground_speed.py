"""Milliseconds of the ground-plane estimate a frame on one thread, KITTI 320 x 97 (docs/results.md).

    .venv/bin/python scripts/ground_speed.py --kitti ../shared/data/kitti [--synthetic]

The front-end (``motion.ground.compensate=ground``) runs once over 00[0:200], 03[0:400] and 07[0:160]
(with ``--synthetic`` also the 300-frame street flights at 1.6 and 5 m, 320 x 240) to get its flows;
then the estimator alone runs over all of them, ``time.perf_counter`` around the whole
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
    ap.add_argument("--synthetic", action="store_true", help="also time the synthetic street flights (320 x 240)")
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
    cfg = MotionConfig(ground={"compensate": "ground"})
    seqs, names = [], []

    def add(name, images, K):
        fe = MotionFrontEnd(cfg, K, (images.shape[2], images.shape[1]))
        flows = [st.flow for st in (fe.step(f) for f in images) if st is not None]
        seqs.append((images, K, flows))
        names.append(name)

    for sid, n in (("00", 200), ("03", 400), ("07", 160)):
        p = prepare(KittiSequence(args.kitti, sid).select(0, n), PreprocessConfig(), progress=False, motion=cfg)
        add(sid, p.motion.images, p.motion.camera.K)
    n_frames = sum(len(f) for *_, f in seqs)  # the KITTI frames: the budget's figure
    if args.synthetic:
        from sparsenav.data.synthetic import SyntheticFlight

        for h in (1.6, 5.0):
            fl = SyntheticFlight(length=300, camera_height=h)
            add(f"synthetic {h:g} m", np.stack([fl.frame(i) for i in range(300)]), fl.camera.K)
    est_ms, dis_ms, per_seq = [], [], [[] for _ in seqs]
    for _ in range(int(args.repeat)):
        total = 0.0
        for j, (_, K, flows) in enumerate(seqs):
            est = GroundPlaneEstimator(K, (flows[0].shape[1], flows[0].shape[0]), cfg.ground)
            prev = None
            t1 = time.perf_counter()
            for f in flows:
                prev = est.estimate(f, prior_motion=prev)
            dt = time.perf_counter() - t1
            per_seq[j].append(dt / len(flows) * 1e3)
            total += dt if j < 3 else 0.0
        est_ms.append(total / n_frames * 1e3)
        dis = DenseFlow(cfg)
        t0 = time.perf_counter()
        for imgs, _, _ in seqs[:3]:
            for i in range(1, len(imgs)):
                dis(imgs[i - 1], imgs[i])
        dis_ms.append((time.perf_counter() - t0) / n_frames * 1e3)
    print(f"ground estimate: best {min(est_ms):.2f} ms, median {np.median(est_ms):.2f} ms a frame over {n_frames} KITTI frames; "
          f"DIS alone: best {min(dis_ms):.2f}, median {np.median(dis_ms):.2f} ms")
    print("per sequence (best): " + ", ".join(f"{name} {min(v):.2f} ms" for name, v in zip(names, per_seq)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
