"""The flight table: a model trained on one camera height, flown at others and like a drone.

``run_flights(model, out)`` runs a trained model on the built-in synthetic flights of
``FLIGHTS`` — the street flight at 1.6, 5 and 10 m, and drone flights (climbs and descents,
hovering, pitch and roll, a tilted camera, open ground) — each twice: **with the height
input** (the flight's exact per-frame heights, as a rangefinder gives them) and **without**
(the model's reference height, the training camera's: the scale error is shown, not hidden).
Both are given the flight's exact attitude (roll, pitch and heading, as the autopilot reports
it): it levels the motion, gives the ground estimate its prior normal and the yaw where the
ground is lost.
Beside them on exactly the same frames: the flow odometry with the ground-truth step length
("GT step scale": its rotation and direction, the truth's speed) and the constant-motion floor
(the mean training motion in metres). Per flight ``OUT/<flight>/<method>/poses_kitti.txt`` and
``metrics.json``, ``OUT/<flight>/trajectories.png`` and ``flight.json``, and ``OUT/summary.json`` with every flight.

Decisions:

- The ground truth of a flight whose camera pitches and rolls is its planar motion in the
  level frames (``PreparedSequence.targets``, ``geometry.level_motions``) integrated by eq.
  21-22: the paper's planar trajectory (dx, dz, yaw) is what the navigator outputs; the
  vertical motion is reported per frame (``vz``), not in the trajectory.
- Segment lengths: the rule of every command (``evaluation.metrics.default_lengths``: the
  devkit's 100-800 m when two fit, else 10-80 % of the path), per flight, stated in the rows.
- ``scale`` is the median ratio of the estimated to the true step length over the frames
  that move (true step over 1 cm).
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.errors import DataError
from sparsenav.io.atomic import atomic_write_json

__all__ = ["FLIGHTS", "shifted_flights", "run_flights", "flight_rows_markdown", "scale_ratio", "train_kitti_model", "KITTI_TRAINING"]

#: the shared KITTI frames the flight table's model is trained on (all three sequences)
KITTI_TRAINING = {"00": (0, 200), "03": (0, 400), "07": (0, 160)}

#: the flights of the table: name -> ``SyntheticFlight`` keyword arguments (seeds unseen in any training)
FLIGHTS: dict[str, dict[str, Any]] = {
    "street-1.6m": {"length": 300, "seed": 21, "altitude": 1.6},
    "street-5m": {"length": 300, "seed": 22, "altitude": 5.0},
    "street-10m": {"length": 300, "seed": 23, "altitude": 10.0},
    "drone-field": {"length": 400, "seed": 24, "flight": "drone"},
    "drone-field-tilt20": {"length": 400, "seed": 25, "flight": "drone", "camera_tilt_deg": 20.0},
    "drone-street": {"length": 400, "seed": 26, "flight": "drone", "scene": "street"},
    "drone-street-tilt20": {"length": 400, "seed": 26, "flight": "drone", "scene": "street", "camera_tilt_deg": 20.0},
}


def shifted_flights(offset: int) -> dict[str, dict[str, Any]]:
    """``FLIGHTS`` with every seed shifted by ``offset``: the same kinds of flight over other streets and fields
    along other paths (a second draw of the table: ``sparsenav flights --seed-offset 100``, the draw that
    validates choices made for the flights, docs/results.md section 7)."""
    return {k: {**v, "seed": int(v["seed"]) + int(offset)} for k, v in FLIGHTS.items()}


def scale_ratio(est: np.ndarray, gt: np.ndarray, min_step: float = 0.01) -> float | None:
    """Median ratio of the estimated to the true step length (planar motions ``(N,3)``, row 0 ignored)
    over the frames whose true step exceeds ``min_step`` metres; None when none does."""
    e = np.hypot(est[1:, 0], est[1:, 1])
    g = np.hypot(gt[1:, 0], gt[1:, 1])
    ok = np.isfinite(e) & (g > min_step)
    return float(np.median(e[ok] / g[ok])) if ok.any() else None


def train_kitti_model(kitti_root: str | Path, cfg: Any, progress: bool = True) -> Any:
    """The model of ``cfg`` trained on ``KITTI_TRAINING`` (every shared KITTI sequence, at its 1.65 m)."""
    from sparsenav.data.sources import SourceSpec
    from sparsenav.experiments.protocols import load_training_data
    from sparsenav.training.model import NavigationModel

    specs = [SourceSpec("kitti", path=str(kitti_root), sequence=s, frames=r) for s, r in KITTI_TRAINING.items()]
    prepared, geometric = load_training_data(cfg, specs, progress=progress)
    model = NavigationModel(cfg)
    model.name = "flights: model"
    return model.fit(prepared, geometric, progress=progress)


#: per-frame correlation of the attitude error of ``noisy_attitudes`` (a first-order Gauss-Markov process)
ATTITUDE_ERROR_CORRELATION = 0.99


def noisy_attitudes(attitudes: np.ndarray, sigma_deg: float, seed: int) -> np.ndarray:
    """The attitudes ``(N,3)`` (roll, pitch, yaw, rad) as an autopilot's estimate of them: an error on each angle
    that is a first-order Gauss-Markov process, ``e_i = a e_{i-1} + w_i``, ``a = ATTITUDE_ERROR_CORRELATION``,
    ``w_i`` white with ``sigma_deg`` degrees, so the rotation between two frames is off by about ``sigma_deg``
    (a gyro's noise over one frame) and the attitude itself wanders within about seven times that (an AHRS's
    accelerometer and compass keep it bounded); ``e_0`` from the stationary distribution. Seeded."""
    a = np.asarray(attitudes, float).reshape(-1, 3)
    sig = np.deg2rad(float(sigma_deg))
    if sig <= 0:
        return a.copy()
    rng = np.random.default_rng(int(seed))
    w = rng.normal(0.0, sig, a.shape)
    e = np.empty_like(a)
    c = ATTITUDE_ERROR_CORRELATION
    e[0] = w[0] / np.sqrt(1.0 - c * c)
    for i in range(1, len(a)):  # N steps of 3 numbers
        e[i] = c * e[i - 1] + w[i]
    return a + e


def run_flights(model: Any, out_dir: str | Path, flights: dict[str, dict[str, Any]] | None = None,
                progress: bool = True, attitude_noise_deg: float = 0.0) -> dict:
    """Run ``model`` (a ``NavigationModel`` or a model file) on ``flights`` (default ``FLIGHTS``); see the
    module docstring. Returns the summary written to ``OUT/summary.json``. ``attitude_noise_deg``: the model
    gets the attitudes with an autopilot's error (``noisy_attitudes``, seeded by the flight's seed) instead of
    the exact ones; the ground truth stays exact."""
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.synthetic import SyntheticFlight
    from sparsenav.evaluation.metrics import default_lengths, evaluate_trajectory
    from sparsenav.geometry import (
        integrate_motions,
        level_motions,
        motions_from_poses,
        path_length,
        planar_ground_truth,
        step_lengths,
    )
    from sparsenav.io.posefiles import write_kitti_poses
    from sparsenav.training.frontends import motion_track
    from sparsenav.training.model import NavigationModel

    nm = model if isinstance(model, NavigationModel) else NavigationModel.load(model)
    cfg = nm.config
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    flights = dict(FLIGHTS if flights is None else flights)
    summaries = []
    for name, kw in flights.items():
        t0 = time.perf_counter()
        seq = SyntheticFlight(**kw)
        prep = prepare(seq, cfg.preprocess, progress=progress, motion=cfg.motion)
        planar = np.asarray(prep.targets(), float)
        gt = planar_ground_truth(prep.poses, prep.attitudes, prep.camera_tilt)
        gt = np.linalg.inv(gt[0]) @ gt
        n = len(gt)
        lengths = default_lengths(path_length(gt))
        given = prep  # what the model is given: the exact attitudes, or an autopilot's estimate of them
        if attitude_noise_deg > 0 and prep.attitudes is not None:
            att = noisy_attitudes(prep.attitudes, attitude_noise_deg, int(kw.get("seed", 0)) + 7919)
            given = replace(prep, attitudes=att, motion=None if prep.motion is None else replace(prep.motion, attitudes=att))
        fdir = out / name
        fdir.mkdir(parents=True, exist_ok=True)
        write_kitti_poses(fdir / "gt_poses_kitti.txt", gt)
        rows, trajs = [], {}

        def add(method: str, motions: np.ndarray, extra: dict, fdir: Path = fdir, gt: np.ndarray = gt, n: int = n,
                lengths: list = lengths, rows: list = rows, trajs: dict = trajs, planar: np.ndarray = planar) -> None:
            poses = integrate_motions(motions)
            try:
                met = evaluate_trajectory(gt, poses, lengths=lengths or None, step=cfg.evaluation.step,
                                          align=cfg.evaluation.align)
            except DataError as e:
                met = {"error": str(e), "t_err_pct": None, "r_err_deg_per_100m": None, "ate_m": None}
            d = fdir / method
            d.mkdir(exist_ok=True)
            write_kitti_poses(d / "poses_kitti.txt", poses)
            row = {"method": method, "t_err_pct": met.get("t_err_pct"), "r_err_deg_per_100m": met.get("r_err_deg_per_100m"),
                   "ate_m": met.get("ate_m"), "scale": scale_ratio(motions, planar), "frames": n, **extra}
            atomic_write_json(d / "metrics.json", {**met, **row})
            rows.append(row)
            trajs[method] = poses

        with_h, _, _ = nm.predict_sequence(given)
        add("model", with_h, {"height": "the flight's exact per-frame heights (a rangefinder)"})
        without_h, _, _ = nm.predict_sequence(given, heights=np.full(n, nm.reference_height_))
        add("model_no_height", without_h,
            {"height": f"none: the training camera's {nm.reference_height_:.3g} m (the scale error shows)"})
        tr = motion_track(prep, cfg, with_partner=True)
        L = prep.level_rotations()
        if L is None:
            flow = tr.partner.motions(np.hypot(planar[:, 0], planar[:, 1]))
        else:  # the 3-D relative motions at the true 3-D step length, then levelled like the ground truth
            flow = level_motions(tr.partner.poses_se3(step_lengths(prep.poses)), L)[0]
        add("flow_odometry_gt_scale", flow, {"scale_source": "ground-truth step length",
                                             "levelled": "by the flight's exact attitude" if L is not None else "no"})
        fm = np.tile(np.asarray(nm.mean_motion_, float), (n, 1))
        fm[0] = np.nan
        add("floor", fm, {"motion": np.asarray(nm.mean_motion_, float).tolist()})
        try:
            from sparsenav.plots import plot_trajectory_panels

            plot_trajectory_panels(fdir / "trajectories.png", gt, trajs, title=f"flight {name}")
        except Exception:  # noqa: BLE001 - a plot never loses the numbers
            pass
        h = np.asarray(prep.heights, float) if prep.heights is not None else np.full(n, np.nan)
        s = {"flight": name, "params": kw, "frames": n, "path_length_m": path_length(gt), "lengths_m": lengths,
             "height_range_m": [float(np.nanmin(h)), float(np.nanmax(h))],
             "gt_planar": prep.attitudes is not None, "rows": rows, "seconds": time.perf_counter() - t0,
             "mean_true_step_m": float(np.nanmean(np.hypot(*motions_from_poses(gt)[1:, :2].T)))}
        atomic_write_json(fdir / "flight.json", s)  # not summary.json: a flight is not a protocol folder
        summaries.append(s)
    summary = {"protocol": "flights", "model": {"features": nm.feature_set, "mode": nm.mode, "partner": nm.partner,
                                                 "reference_height_m": nm.reference_height_,
                                                 "sources": nm.summary_.get("sources")},
               "flights": summaries,
               "attitude_noise_deg": float(attitude_noise_deg),
               "notes": ["model: the flight's exact heights as the height input; model_no_height: none (the training "
                         "camera's height); both with the flight's " + (
                             "exact attitude (the autopilot's roll, pitch, heading)" if attitude_noise_deg <= 0 else
                             f"attitude with an autopilot's error ({attitude_noise_deg:g} deg a frame, "
                             "experiments.flights.noisy_attitudes)"),
                         "flow_odometry_gt_scale borrows the ground-truth step length",
                         "the ground truth of a tilted camera is its planar level-frame trajectory"]}
    atomic_write_json(out / "summary.json", summary)
    return summary


def flight_rows_markdown(summary: dict) -> str:
    """The flight table as Markdown: one row per flight and method."""
    def f(x: Any, nd: int = 2) -> str:
        return "n/a" if x is None else f"{x:.{nd}f}"

    lines = ["| flight | heights m | method | t_err % | r_err deg/100 m | scale (est/true step) |",
             "| --- | --- | --- | --- | --- | --- |"]
    for s in summary["flights"]:
        lo, hi = s["height_range_m"]
        hr = f"{lo:.3g}" if abs(hi - lo) < 1e-9 else f"{lo:.3g}-{hi:.3g}"
        for r in s["rows"]:
            lines.append(f"| {s['flight']} | {hr} | {r['method']} | {f(r['t_err_pct'])} | {f(r['r_err_deg_per_100m'])} | "
                         f"{f(r['scale'], 3)} |")
    return "\n".join(lines) + "\n"
