"""Trajectory accuracy: the KITTI odometry metric, ATE and RPE (DESIGN.md section 6).

``kitti_errors`` follows the KITTI devkit (``evaluate_odometry.cpp``) exactly:

- cumulative path distances are taken from the ground truth;
- for every first frame ``f = 0, step, 2 step, ...`` and every length ``L`` the last
  frame is the first ``l`` with ``dist[l] > dist[f] + L`` (strictly greater; segments
  that do not fit are skipped);
- the pose error is ``E = (est_f^-1 est_l)^-1 (gt_f^-1 gt_l)``;
- ``t_err = |t(E)| / L`` and ``r_err = acos(clip((tr R(E) - 1) / 2, -1, 1)) / L``, i.e.
  both divided by the *nominal* length L, not the segment's actual length;
- the reported errors are plain means over all segments (every length pooled), as the
  devkit's summary: ``t_err`` in percent and ``r_err`` in degrees per 100 m
  (rad/m * 180/pi * 100).

Per-length means and segment counts are reported too (a length with no segment has
``n = 0`` and ``None`` errors, so the JSON stays valid). When no segment fits,
``InsufficientLengthError`` is raised (never an empty result). Distances are float64
(the devkit uses float32; this can only move a segment end that lies within float32
rounding of a length boundary).

ATE aligns the estimated positions onto the ground truth by Umeyama's method (SE(3),
Sim(3) or none) and reports statistics of the position residuals. RPE is the
frame-to-frame (``delta`` frames) relative pose error, RMSE of translation and rotation.

Segment lengths when none are given (``default_lengths``, the one rule of every command):

- the KITTI devkit's 100-800 m when at least two of them fit the path (path > 200 m;
  a t_err from the 100 m segments alone rests on a handful of segments). Lengths longer
  than the path get no segment, as in the devkit;
- otherwise eight lengths at 10 %, 20 %, ... 80 % of the path, the step rounded down to
  one significant digit and never below 1 m (a 90.6 m path: 9, 18, ... 72 m; 145 m: 10 ...
  80 m; 4 m: 1, 2, 3 m);
- none when not even 1 m is 80 % of the path (shorter than 1.25 m): ``evaluate_poses``
  then skips t_err / r_err (``None``, with ``drift_note``) and still reports ATE and RPE.

``evaluate_poses`` applies the rule and records the lengths and the reason
(``lengths_m``, ``lengths_reason``) in its result.
"""

from __future__ import annotations

from collections.abc import Sequence as Seq
from dataclasses import dataclass, field

import numpy as np

from sparsenav.errors import DataError, InsufficientLengthError, UsageError
from sparsenav.geometry import inv_se3, rotation_angle

__all__ = [
    "DEFAULT_LENGTHS", "KittiErrors", "kitti_errors", "trajectory_distances", "suggest_lengths",
    "default_lengths", "umeyama", "ate", "rpe", "evaluate_trajectory", "evaluate_poses", "parse_lengths",
]

#: The KITTI devkit's segment lengths in metres.
DEFAULT_LENGTHS: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)

_ALIGNS = ("none", "se3", "sim3")


def _check_poses(poses: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(poses, dtype=float)
    if p.ndim != 3 or p.shape[1:] != (4, 4):
        raise DataError(f"The {what} poses must be an (N, 4, 4) array, got shape {p.shape}.")
    if not np.all(np.isfinite(p)):
        bad = int(np.argmax(~np.all(np.isfinite(p), axis=(1, 2))))
        raise DataError(f"The {what} poses are not finite (first at frame {bad}).")
    return p


def _check_pair(gt: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    gt = _check_poses(gt, "ground-truth")
    est = _check_poses(est, "estimated")
    if len(gt) != len(est):
        raise DataError(f"The ground truth has {len(gt)} poses but the estimate has {len(est)}; they must match frame by frame.")
    if len(gt) < 2:
        raise DataError(f"A trajectory of {len(gt)} pose(s) cannot be evaluated; at least 2 are needed.")
    return gt, est


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length ``(N,)`` along the positions of ``poses`` (devkit trajectoryDistances)."""
    p = np.asarray(poses, float)[:, :3, 3]
    d = np.zeros(len(p))
    if len(p) > 1:
        d[1:] = np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))
    return d


def _nice_floor(x: float) -> float:
    """Largest 1, 2 or 5 x 10^k not above ``x``."""
    if x <= 0:
        return 0.0
    k = np.floor(np.log10(x))
    for m in (5.0, 2.0, 1.0):
        if m * 10**k <= x:
            return float(m * 10**k)
    return float(10 ** (k - 1) * 5)


def suggest_lengths(path_length_m: float, count: int = 8) -> list[float]:
    """``count`` evenly spaced round lengths that fit in a path of ``path_length_m`` metres."""
    s = _nice_floor(0.9 * path_length_m / count)
    if s <= 0:
        return []
    return [float(s * (i + 1)) for i in range(count)]


def _floor_1sig(x: float) -> float:
    """``x`` rounded down to one significant digit (9.06 -> 9, 14.5 -> 10, 0.37 -> 0.3)."""
    if x <= 0:
        return 0.0
    k = np.floor(np.log10(x))
    return float(np.floor(x / 10**k + 1e-9) * 10**k)


#: Shortest segment length the rule gives (metres).
MIN_DEFAULT_LENGTH = 1.0


def default_lengths(path_length_m: float) -> list[float]:
    """The segment lengths used when none are given (module docstring); ``[]`` when none is meaningful."""
    p = float(path_length_m)
    if not np.isfinite(p) or p <= 0:
        return []
    if p > DEFAULT_LENGTHS[1]:
        return list(DEFAULT_LENGTHS)
    s = max(_floor_1sig(p / 10.0), MIN_DEFAULT_LENGTH)
    return [float(k * s) for k in range(1, 9) if k * s <= 0.8 * p + 1e-9]


def default_lengths_reason(path_length_m: float) -> str:
    """One sentence: which lengths ``default_lengths`` gives for this path, and why."""
    p = float(path_length_m)
    lens = default_lengths(p)
    if lens == list(DEFAULT_LENGTHS):
        return f"the KITTI devkit's 100-800 m (the path is {p:.0f} m)"
    if lens:
        return (f"10-80 % of the {p:.3g} m path, rounded down: the devkit's 100-800 m need a path "
                f"over {DEFAULT_LENGTHS[1]:g} m")
    return f"the path is {p:.3g} m, too short for a segment of at least {MIN_DEFAULT_LENGTH:g} m within 80 % of it"


def _fmt_len(x: float) -> str:
    return f"{x:g}"


def parse_lengths(text: str | Seq[float] | None) -> list[float] | None:
    """``"10,20,30"`` -> ``[10.0, 20.0, 30.0]``; ``None`` stays ``None`` (devkit default)."""
    if text is None:
        return None
    if isinstance(text, str):
        parts = [p for p in text.replace(" ", "").split(",") if p]
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise UsageError(f"--lengths expects comma-separated metres such as 10,20,40, got {text!r}.") from None
    else:
        vals = [float(v) for v in text]
    if not vals or any(not np.isfinite(v) or v <= 0 for v in vals):
        raise UsageError(f"Segment lengths must be positive numbers of metres, got {text!r}.")
    return vals


@dataclass
class KittiErrors:
    """Result of :func:`kitti_errors`.

    ``segments`` is ``(n, 4)``: first frame, length (m), t_err (fraction), r_err (rad/m).
    """

    t_err: float  #: mean translation error, fraction (0.1 = 10 %)
    r_err: float  #: mean rotation error, rad/m
    lengths: list[float]
    per_length: dict[str, dict[str, float]]
    n_segments: int
    segments: np.ndarray = field(repr=False)
    path_length_m: float = 0.0

    @property
    def t_err_pct(self) -> float:
        return 100.0 * self.t_err

    @property
    def r_err_deg_per_100m(self) -> float:
        return float(np.degrees(self.r_err) * 100.0)

    def to_dict(self) -> dict:
        return {
            "t_err_pct": self.t_err_pct,
            "r_err_deg_per_100m": self.r_err_deg_per_100m,
            "lengths_m": list(self.lengths),
            "per_length": self.per_length,
            "n_segments": self.n_segments,
            "path_length_m": self.path_length_m,
        }


def kitti_errors(gt: np.ndarray, est: np.ndarray, lengths: Seq[float] | None = None, step: int = 10) -> KittiErrors:
    """KITTI odometry t_err / r_err over sub-sequences (devkit calcSequenceErrors)."""
    gt, est = _check_pair(gt, est)
    lens = list(DEFAULT_LENGTHS) if lengths is None else [float(x) for x in lengths]
    if not lens or any(not np.isfinite(x) or x <= 0 for x in lens):
        raise UsageError(f"Segment lengths must be positive numbers of metres, got {lens}.")
    if int(step) < 1:
        raise UsageError(f"The segment step must be at least 1 frame, got {step}.")
    dist = trajectory_distances(gt)
    n = len(gt)
    firsts = np.arange(0, n, int(step))
    L = np.asarray(lens, float)
    # first frame whose distance is strictly greater than dist[first] + L
    last = np.searchsorted(dist, dist[firsts][:, None] + L[None, :], side="right")
    ok = last < n
    fi, li = np.nonzero(ok)
    if len(fi) == 0:
        path = float(dist[-1])
        sug = default_lengths(path)
        hint = (f" give shorter ones, e.g. --lengths {','.join(_fmt_len(x) for x in sug)} (the default for this path)"
                if sug else " it is too short for t_err and r_err")
        raise InsufficientLengthError(
            f"The ground-truth path is {path:.1f} m long, too short for every segment length asked "
            f"({', '.join(_fmt_len(x) for x in lens)} m):{hint}."
        )
    f = firsts[fi]
    lst = last[fi, li]
    seg_len = L[li]
    d_gt = inv_se3(gt[f]) @ gt[lst]
    d_est = inv_se3(est[f]) @ est[lst]
    E = inv_se3(d_est) @ d_gt
    t_err = np.linalg.norm(E[:, :3, 3], axis=1) / seg_len
    r_err = rotation_angle(E[:, :3, :3]) / seg_len
    per_length: dict[str, dict[str, float]] = {}
    for j, length in enumerate(lens):
        m = li == j
        cnt = int(m.sum())
        per_length[_fmt_len(length)] = {
            "t_err_pct": float(100.0 * t_err[m].mean()) if cnt else None,
            "r_err_deg_per_100m": float(np.degrees(r_err[m].mean()) * 100.0) if cnt else None,
            "n": cnt,
        }
    segments = np.stack([f.astype(float), seg_len, t_err, r_err], axis=1)
    return KittiErrors(
        t_err=float(t_err.mean()), r_err=float(r_err.mean()), lengths=lens, per_length=per_length,
        n_segments=int(len(f)), segments=segments, path_length_m=float(dist[-1]),
    )


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares ``dst ~ s R src + t`` (Umeyama 1991); returns ``(s, R, t)``.

    ``src``, ``dst`` are ``(N, 3)``; ``s = 1`` when ``with_scale`` is false.
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise DataError(f"Umeyama alignment needs two (N, 3) point sets of equal shape, got {src.shape} and {dst.shape}.")
    if len(src) < 2:
        raise DataError("Umeyama alignment needs at least 2 points.")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    if with_scale:
        var_s = (xs**2).sum() / len(src)
        s = float(np.trace(np.diag(D) @ S) / var_s) if var_s > 0 else 1.0
    else:
        s = 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def ate(gt: np.ndarray, est: np.ndarray, align: str = "se3") -> dict[str, float]:
    """Absolute trajectory error of positions after alignment (``none``, ``se3`` or ``sim3``).

    Returns ``rmse``, ``mean``, ``median``, ``max`` (metres) and the Sim(3) ``scale`` (1 otherwise).
    """
    gt, est = _check_pair(gt, est)
    if align not in _ALIGNS:
        raise UsageError(f"Alignment must be one of none, se3, sim3, got {align!r}.")
    pg, pe = gt[:, :3, 3], est[:, :3, 3]
    if align == "none":
        s, R, t = 1.0, np.eye(3), np.zeros(3)
    else:
        s, R, t = umeyama(pe, pg, with_scale=(align == "sim3"))
    res = np.linalg.norm(pg - (s * pe @ R.T + t), axis=1)
    return {
        "rmse": float(np.sqrt(np.mean(res**2))),
        "mean": float(res.mean()),
        "median": float(np.median(res)),
        "max": float(res.max()),
        "scale": float(s),
    }


def rpe(gt: np.ndarray, est: np.ndarray, delta: int = 1) -> dict[str, float]:
    """Relative pose error over ``delta`` frames: RMSE of translation (m) and rotation (deg)."""
    gt, est = _check_pair(gt, est)
    if not 1 <= int(delta) < len(gt):
        raise UsageError(f"RPE delta must be between 1 and {len(gt) - 1} frames, got {delta}.")
    d = int(delta)
    d_gt = inv_se3(gt[:-d]) @ gt[d:]
    d_est = inv_se3(est[:-d]) @ est[d:]
    E = inv_se3(d_gt) @ d_est
    tr = np.linalg.norm(E[:, :3, 3], axis=1)
    rot = np.degrees(rotation_angle(E[:, :3, :3]))
    return {"trans_rmse_m": float(np.sqrt(np.mean(tr**2))), "rot_rmse_deg": float(np.sqrt(np.mean(rot**2)))}


def evaluate_trajectory(
    gt: np.ndarray, est: np.ndarray, lengths: Seq[float] | None = None, step: int = 10, align: str = "se3"
) -> dict:
    """All metrics of an estimated trajectory against ground truth, as one JSON-ready dict."""
    ke = kitti_errors(gt, est, lengths=lengths, step=step)
    a = ate(gt, est, align=align)
    r = rpe(gt, est, delta=1)
    return {
        "t_err_pct": ke.t_err_pct,
        "r_err_deg_per_100m": ke.r_err_deg_per_100m,
        "ate_m": a["rmse"],
        "ate_align": align,
        "ate_scale": a["scale"],
        "rpe_trans_m": r["trans_rmse_m"],
        "rpe_rot_deg": r["rot_rmse_deg"],
        "lengths_m": ke.lengths,
        "per_length": ke.per_length,
        "n_segments": ke.n_segments,
        "frames": int(len(gt)),
        "path_length_m": ke.path_length_m,
        "step": int(step),
    }


def evaluate_poses(
    gt: np.ndarray, est: np.ndarray, lengths: Seq[float] | None = None, *, step: int = 10, align: str = "se3",
    lengths_origin: str = "--lengths",
) -> dict:
    """``evaluate_trajectory`` with the segment-length rule of every command (module docstring).

    ``lengths=None``: ``default_lengths`` of the ground-truth path. The result says which
    lengths were used (``lengths_m``) and why (``lengths_reason``; ``lengths_origin`` names
    where given lengths came from, e.g. ``--lengths``). When no segment fits, t_err and
    r_err are ``None``, ``drift_note`` says why, and ATE / RPE are still there; given
    lengths that do not fit also set ``lengths_given_do_not_fit`` (the command exits 1 after
    writing its outputs: the user asked for something this path cannot give).
    """
    gt, est = _check_pair(gt, est)
    path = float(trajectory_distances(gt)[-1])
    if lengths is None:
        lens = default_lengths(path)
        reason = default_lengths_reason(path)
    else:
        lens = [float(x) for x in lengths]
        reason = f"given with {lengths_origin}"
    note = None
    if lens:
        try:
            m = evaluate_trajectory(gt, est, lengths=lens, step=step, align=align)
        except InsufficientLengthError as e:
            note = str(e)
    else:
        note = f"t_err and r_err are not computed: {reason}."
    if note is not None:
        a = ate(gt, est, align=align)
        r = rpe(gt, est, delta=1)
        m = {
            "t_err_pct": None, "r_err_deg_per_100m": None, "ate_m": a["rmse"], "ate_align": align,
            "ate_scale": a["scale"], "rpe_trans_m": r["trans_rmse_m"], "rpe_rot_deg": r["rot_rmse_deg"],
            "lengths_m": [], "per_length": {}, "n_segments": 0, "frames": int(len(gt)), "path_length_m": path,
            "step": int(step), "drift_note": note,
        }
        if lengths is not None:
            m["lengths_given_do_not_fit"] = lens
    m["lengths_reason"] = reason
    return m
