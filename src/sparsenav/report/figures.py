"""Figures of the report and the captions that describe what *this* run's figures show.

- Fig. 4: Ē/E_max (eq. 15 over E_max) and J (eq. 6) of the best annealing state against the
  iteration, one line per training; J on a log axis (the trainings' J differ by orders of
  magnitude). The captions state, from the histories, whether each line rises or is flat.
- Fig. 5 / 6 and the leave-one-sequence-out folds: top-view panels, ground truth dotted against
  each method (ORB-100 first, then the learned rows); the caption gives each trajectory's
  heading error at its last frame, computed from the poses.

Every figure is a PNG in ``figures/`` beside the report (written atomically by
``sparsenav.plots``); a figure that cannot be drawn falls back to the protocol's own
``trajectories.png`` or is left out, never failing the report.
"""

from __future__ import annotations

import math
import os
import shutil
from pathlib import Path

import numpy as np

from sparsenav.report.load import Protocol
from sparsenav.report.reference import METHOD_NAMES, SHORT_NAMES
from sparsenav.report.render import fmt

__all__ = ["copy_fig", "read_poses", "heading_deg", "heading_errors", "heading_caption", "trajectory_panels",
           "fig4", "describe_history", "best_index"]


def copy_fig(src: Path, figdir: Path, name: str) -> str | None:
    """Copy a figure into ``figdir`` (atomically); its path relative to the report folder."""
    if not src.is_file():
        return None
    figdir.mkdir(parents=True, exist_ok=True)
    dst = figdir / name
    tmp = figdir / f".{name}.tmp"
    shutil.copyfile(src, tmp)
    os.replace(tmp, dst)
    return f"{figdir.name}/{name}"


def read_poses(p: Path) -> np.ndarray | None:
    if not p.is_file():
        return None
    try:
        from sparsenav.io.posefiles import read_kitti_poses

        return read_kitti_poses(p)
    except Exception:  # a damaged file: the figure is left out, the report says so
        return None


# --- headings -----------------------------------------------------------------------------------
def heading_deg(poses: np.ndarray) -> float:
    """Heading of the last pose: the camera's forward (z) axis in the x-z plane, degrees."""
    R = np.asarray(poses, float)[-1, :3, :3]
    return math.degrees(math.atan2(R[0, 2], R[2, 2]))


def heading_errors(p: Protocol, methods: list[str]) -> dict[str, float]:
    """Heading error (estimate minus ground truth, wrapped to ±180°) at the last frame of each
    method's trajectory; methods without readable poses are left out."""
    gt = read_poses(p.dir / "gt_poses_kitti.txt")
    if gt is None or not len(gt):
        return {}
    g = heading_deg(gt)
    out = {}
    for m in methods:
        est = read_poses(p.dir / m / "poses_kitti.txt")
        if est is not None and len(est):
            out[m] = (heading_deg(est) - g + 180.0) % 360.0 - 180.0
    return out


def heading_caption(p: Protocol, methods: list[str]) -> str:
    """"heading error at the last frame: ORB-100 +3°, model +88° (...)" from the poses."""
    he = heading_errors(p, methods)
    if not he:
        return "heading errors not computed (poses not found)"
    worst = max(he, key=lambda m: abs(he[m]))
    s = "heading error at the last frame (estimate − ground truth): " + ", ".join(
        f"{SHORT_NAMES.get(m, m)} {he[m]:+.0f}°" for m in he)
    if abs(he[worst]) >= 45.0:
        s += (f"; {SHORT_NAMES.get(worst, worst)} ends {abs(he[worst]):.0f}° off the ground truth's heading (its "
              "yaw errors add up over the trajectory)")
    return s


def trajectory_panels(p: Protocol, figdir: Path, name: str, methods: list[str],
                      title: str) -> tuple[str | None, list[str]]:
    """Top-view panels ground truth (dotted) vs each method (solid), like Fig. 5 (a)-(c); returns the
    figure's path relative to the report folder (None if neither drawn nor found) and the methods drawn."""
    gt = read_poses(p.dir / "gt_poses_kitti.txt")
    panels, drawn = {}, []
    for m in methods:
        est = read_poses(p.dir / m / "poses_kitti.txt")
        if est is not None:
            panels[METHOD_NAMES.get(m, m)] = est
            drawn.append(m)
    if gt is None or not panels:
        return copy_fig(p.dir / "trajectories.png", figdir, name), []
    try:
        from sparsenav.plots import plot_trajectory_panels

        figdir.mkdir(parents=True, exist_ok=True)
        plot_trajectory_panels(figdir / name, gt, panels, title=title)
        return f"{figdir.name}/{name}", drawn
    except Exception:  # plotting failed: fall back to the protocol's own figure
        return copy_fig(p.dir / "trajectories.png", figdir, name), []


# --- Fig. 4 ------------------------------------------------------------------------------------------
def best_index(h: dict[str, np.ndarray]) -> np.ndarray:
    """Index of the best state so far at every iteration (from the candidate values)."""
    v = np.asarray(h.get("value", h.get("best")), float)
    v = np.where(np.isfinite(v), v, -np.inf)
    idx = np.zeros(len(v), int)
    for i in range(1, len(v)):  # sequential running argmax (ties keep the later one, as Fig. 3's >=)
        idx[i] = i if v[i] >= v[idx[i - 1]] else idx[i - 1]
    return idx


def _j_of(h: dict[str, np.ndarray]) -> np.ndarray | None:
    y = h.get("best", h.get("j", h.get("value")))
    return None if y is None else np.asarray(y, float).ravel()


def _e_of(h: dict[str, np.ndarray]) -> np.ndarray | None:
    if "e_ratio" not in h:
        return None
    return np.asarray(h["e_ratio"], float)[best_index(h)]


def _flat(y: np.ndarray, rtol: float = 1e-3) -> bool:
    """No change beyond ``rtol`` of the largest value (Ē/E_max: a change a plot cannot show)."""
    f = y[np.isfinite(y)]
    return len(f) < 2 or float(np.ptp(f)) <= 1e-12 + rtol * float(np.max(np.abs(f)))


def _last_change(y: np.ndarray) -> int:
    d = np.flatnonzero(np.abs(np.diff(np.nan_to_num(y))) > 0)
    return int(d[-1] + 1) if len(d) else 0


def describe_history(name: str, h: dict[str, np.ndarray]) -> str:
    """One line per training: how Ē/E_max and J of the best state moved, from the history."""
    j = _j_of(h)
    parts = []
    n = len(j) - 1 if j is not None else 0
    e = _e_of(h)
    if e is not None and len(e):
        if _flat(e):
            parts.append(f"Ē/E_max flat at {fmt(e[0], 3)}")
        else:
            parts.append(f"Ē/E_max {fmt(e[0], 3)} → {fmt(e[-1], 3)} (last change at iteration {_last_change(e)})")
    if j is not None and len(j):
        if _flat(j, rtol=0.0):
            parts.append(f"J flat at {fmt(j[0], 4)}")
        else:
            gain = f"{100.0 * (np.nanmax(j) / j[0] - 1.0):+.3g} %, " if j[0] > 0 else ""
            parts.append(f"J {j[0]:.4g} → {np.nanmax(j):.4g} ({gain}last gain at iteration {_last_change(j)})")
    return f"{name}: {n} iterations, " + ", ".join(parts) + "."


def fig4(histories: list[tuple[str, dict[str, np.ndarray]]], figdir: Path) -> list[tuple[str, str]]:
    """Fig. 4's figures with captions that describe these curves; [] when there is no history."""
    if not histories:
        return []
    out = []
    try:
        from sparsenav.plots import plot_curve

        figdir.mkdir(parents=True, exist_ok=True)
        e_curves = {n: e for n, h in histories if (e := _e_of(h)) is not None}
        j_curves = {n: j for n, h in histories if (j := _j_of(h)) is not None}
        paper = ("The paper's Fig. 4 (section 5) rises fast to ~1000 iterations and is flat after ~2500 of 3000.")
        if e_curves:
            flat = [n for n, e in e_curves.items() if _flat(e)]
            rising = [n for n in e_curves if n not in flat]
            if not rising:
                what = (f"In this run the line is flat in every training ({', '.join(flat)}): the annealing never "
                        "moved to a best state with a different Ē, so whatever J gained came from ε or C.")
            elif not flat:
                what = f"In this run it rises in every training ({', '.join(rising)})."
            else:
                what = (f"In this run it rises in {', '.join(rising)} and is flat in {', '.join(flat)} (there J "
                        "gained only through ε or C).")
            plot_curve(figdir / "fig4_annealing.png", e_curves, xlabel="annealing iteration", ylabel="Ē / E_max",
                       title="Fig. 4 analogue: Ē/E_max (eq. 15) of the best state")
            out.append((f"{figdir.name}/fig4_annealing.png",
                        f"Ē/E_max of the best state against the simulated-annealing iteration, one line per "
                        f"training. {what} {paper}"))
        if j_curves:
            pos = all(np.all(j[np.isfinite(j)] > 0) for j in j_curves.values())
            flat = [n for n, j in j_curves.items() if _flat(j, rtol=0.0)]
            what = ("J is flat in every training." if len(flat) == len(j_curves) else
                    f"J improves in {', '.join(n for n in j_curves if n not in flat)}"
                    + (f" and is flat in {', '.join(flat)}." if flat else "."))
            plot_curve(figdir / "fig4_j.png", j_curves, xlabel="annealing iteration", ylabel="J (eq. 6)",
                       title="Complex criterion J of the best state", yscale="log" if pos else "linear")
            out.append((f"{figdir.name}/fig4_j.png",
                        f"J (eq. 6) of the best state against the simulated-annealing iteration, one line per "
                        f"training, {'log' if pos else 'linear'} axis. {what}"))
    except Exception:  # a figure never loses the report
        pass
    return out
