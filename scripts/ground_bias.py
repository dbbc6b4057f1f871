"""The ground-plane motion table of docs/results.md ("Ground-plane motion").

    .venv/bin/python scripts/ground_bias.py --kitti ../shared/data/kitti [--synthetic-length 300]

For each sequence, with the front-end as the ground estimate is meant to run
(``motion.ground.compensate=ground``: its own estimate compensates the next flow below the horizon):
the median ratio of the estimated |t|/h to the truth, the share of frames within +-15 %, the share
measured, the milliseconds of the ground estimate per frame (one thread); with the default flow this is the
default front-end. Beside it, with the features' compensation prior (``motion.ground.compensate=none``, the
default until 2026-12-21's default flow): the same estimate's median ratio and share within +-15 %, and the
medians of the old flow features
``ground_tz_h`` and ``band1_tz_h_vertical`` over the same truth. The
synthetic flights are rendered here: the street flight (1.6 m), the same at 5 m, and the same with a
pitching and rolling camera (``sparsenav.evaluation.ground.attitude_flight``), with the attitude's
gravity direction as the prior, with the previous frame's normal instead (no attitude) and with the
level reference normal (no attitude, not tracked). Also the front-end's whole step (DIS included) in
milliseconds, to place the timing on a machine whose speed swings.

``--truth-compensation`` (a diagnostic, KITTI only): the same estimate when the flow of each frame is
compensated by the truth's own ground homography (the recorded motion, the 1.65 m height, the previous
frame's fitted normal) instead of the previous frame's estimate, its translation times each of
``--prior-scale`` (default 1). DIS then measures a residual near zero wherever the road is 1.65 m below the
camera. The slope of the median ratio over the scale is the flow's **pull**: how far the measured ground
follows the compensation prior (0: DIS reads the residual in full; 1: it reads nothing but the prior).
Where the pull is large, the truth's compensation drags the estimate towards the truth, so its median is
not the scene's ground; the own compensation's fixed point (the estimate equals its prior) is.

``--set motion.KEY=VALUE`` (repeatable): the front-end's configuration for every row (e.g. the DIS
settings), as ``sparsenav --set`` takes it; ``motion.ground.compensate`` is then set per row as above.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

#: the KITTI frames of the table: every frame ../shared/data holds of each sequence
KITTI_RANGES = (("00", 200), ("03", 400), ("07", 160))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kitti", default="../shared/data/kitti", help="KITTI odometry root")
    ap.add_argument("--synthetic-length", type=int, default=300, help="frames of each synthetic flight")
    ap.add_argument("--skip-synthetic", action="store_true")
    ap.add_argument("--skip-kitti", action="store_true")
    ap.add_argument("--truth-compensation", action="store_true",
                    help="KITTI only: compensate each flow by the truth's ground homography (a diagnostic)")
    ap.add_argument("--prior-scale", default="1", help="with --truth-compensation: comma-separated factors of the "
                    "truth's translation in the compensation (e.g. 0.8,1,1.2: the slope is the flow's pull)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="motion.KEY=VALUE",
                    help="front-end configuration for every row (repeatable)")
    args = ap.parse_args(argv)
    base = motion_config(args.overrides)
    if args.truth_compensation:
        scales = [float(v) for v in args.prior_scale.split(",") if v.strip()]
        return truth_compensated(args.kitti, base, scales)

    from sparsenav.bench.machine import one_thread
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.synthetic import SyntheticFlight
    from sparsenav.evaluation.ground import attitude_flight, ground_bias_run, truth_t_over_h

    one_thread()
    new = with_compensation(base, "ground")
    old = with_compensation(base, "none")
    rows = []

    def add(name: str, images, K, truth, cfg=new, prior=None, with_old=True):
        t0 = time.perf_counter()
        r = ground_bias_run(images, K, truth, cfg, prior_normals=prior)
        wall = (time.perf_counter() - t0) / max(1, len(images) - 1) * 1e3
        o = ground_bias_run(images, K, truth, old, prior_normals=prior) if with_old else None
        rows.append((name, len(images), r, o, wall))
        print(f"{name}: median {r['median_ratio']:.3f} within {r['within']:.2f} measured {r['measured']:.2f} "
              f"ms {r['ms']:.2f} (whole step {wall:.1f})", file=sys.stderr, flush=True)

    if not args.skip_kitti:
        for sid, n in KITTI_RANGES:
            seq = KittiSequence(args.kitti, sid).select(0, n)
            p = prepare(seq, PreprocessConfig(), progress=False, motion=new)
            add(f"KITTI {sid}[0:{n}]", p.motion.images, p.motion.camera.K, truth_t_over_h(p.poses, seq.heights))
    if not args.skip_synthetic:
        L = int(args.synthetic_length)
        for h in (1.6, 5.0):
            fl = SyntheticFlight(length=L, camera_height=h)
            imgs = np.stack([fl.frame(i) for i in range(L)])
            add(f"synthetic street, h = {h:g} m", imgs, fl.camera.K, truth_t_over_h(fl.poses, h))
        f = attitude_flight(SyntheticFlight(length=L))
        truth = truth_t_over_h(f.poses, f.heights)
        add("synthetic, pitch -6+-2 roll +-3 deg, attitude prior", f.images, f.K, truth, prior=f.gravity)
        tracked = new.model_copy(update={"ground": new.ground.model_copy(update={"track_normal": True})})
        add("the same, no attitude: previous normal (track_normal)", f.images, f.K, truth, tracked, with_old=False)
        add("the same, no attitude: level reference normal", f.images, f.K, truth, with_old=False)

    print("| sequence | frames | median ratio | within +-15 % | measured | ms/frame (ground) | features' prior: median / within | "
          "old ground_tz_h | old band1_tz_h_vertical |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for name, n, r, o, _ in rows:
        if o is not None:
            og, ob = o["old_ground_tz_h"]["median_ratio"], o["old_band1_tz_h_vertical"]["median_ratio"]
            olds = f"{o['median_ratio']:.3f} / {o['within']:.2f} | {og:.3f} | {ob:.3f}"
        else:
            olds = "- | - | -"
        print(f"| {name} | {n} | {r['median_ratio']:.3f} | {r['within']:.2f} | {r['measured']:.2f} | {r['ms']:.2f} | {olds} |")
    ms = [r["ms"] for _, _, r, _, _ in rows]
    steps = [w for *_, w in rows]
    print(f"\nground estimate: {np.mean(ms):.2f} ms a frame on average; the front-end's whole step (DIS, compensation, "
          f"features, ground, standstill): {np.mean(steps):.1f} ms")
    return 0


def motion_config(overrides: list[str]):
    """The front-end configuration of the rows: the defaults with ``--set motion.KEY=VALUE`` applied."""
    from sparsenav.config import load_config
    from sparsenav.errors import UsageError

    for o in overrides:
        if not o.startswith("motion."):
            raise SystemExit(f"ground_bias.py: --set takes motion.KEY=VALUE, got {o!r}.")
    try:
        return load_config(overrides=overrides).motion
    except UsageError as e:
        raise SystemExit(f"ground_bias.py: {e}") from None


def with_compensation(cfg, mode: str):
    """``cfg`` with ``ground.compensate`` set to ``mode``."""
    return cfg.model_copy(update={"ground": cfg.ground.model_copy(update={"compensate": mode})})


def truth_compensated(kitti: str, base, scales: list[float]) -> int:
    """The KITTI rows with the truth's ground homography as each flow's compensation (module docstring)."""
    from sparsenav.bench.machine import one_thread
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.data.kitti import KittiSequence
    from sparsenav.data.preprocess import prepare
    from sparsenav.evaluation.ground import ground_bias, truth_t_over_h
    from sparsenav.geometry import relative_poses
    from sparsenav.motion.frontend import MotionFrontEnd

    one_thread()
    cfg = with_compensation(base, "ground")
    heads = "".join(f" median ratio, the truth's compensation x {s:g} | within +-15 % |" for s in scales)
    pull = len(scales) > 1
    print("| sequence | frames | median ratio, own compensation | within +-15 % |" + heads + (" pull |" if pull else ""))
    print("| --- | --- | --- | --- |" + " --- | --- |" * len(scales) + (" --- |" if pull else ""))
    for sid, n in KITTI_RANGES:
        seq = KittiSequence(kitti, sid).select(0, n)
        p = prepare(seq, PreprocessConfig(), progress=False, motion=cfg)
        truth = truth_t_over_h(p.poses, seq.heights)
        rel = relative_poses(p.poses)  # x_prev = R x_cur + t
        imgs, K = p.motion.images, p.motion.camera.K
        out = []
        for scale in [None] + scales:
            fe = MotionFrontEnd(cfg, K, (imgs.shape[2], imgs.shape[1]))
            est = np.full((len(imgs), 3), np.nan)
            for i in range(len(imgs)):
                if scale is not None and i >= 2:  # from the third frame on: the second has no rotation prior above the horizon
                    R, t = rel[i - 1, :3, :3], scale * rel[i - 1, :3, 3] / float(seq.heights[i])
                    fe._ground_prior = R + np.outer(t, fe._ground_prev.normal)  # ground points: x_prev ~ (R + t n^T / h) x_cur
                st = fe.step(imgs[i])
                if st is not None and st.ground.measured:
                    est[i] = st.ground.t_over_h
            out.append(ground_bias(est, truth))
        cells = "".join(f" {o['median_ratio']:.3f} | {o['within']:.2f} |" for o in out)
        tail = ""
        if pull:  # least-squares slope of the median ratio over the scale
            tail = f" {np.polyfit(scales, [o['median_ratio'] for o in out[1:]], 1)[0]:.2f} |"
        print(f"| KITTI {sid}[0:{n}] | {n} |{cells}{tail}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
