"""Figures: trajectory top views (paper Fig. 5, 6), segment errors, curves (Fig. 4).

All figures are PNG (format from the suffix), written atomically; matplotlib is
imported lazily with the Agg backend so importing this module costs nothing and
never needs a display. Trajectories are drawn as a top view in the x-z plane of
the first camera (x right, z forward): ground truth dotted, estimates solid.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

from sparsenav.errors import DataError
from sparsenav.io.atomic import atomic_savefig

__all__ = ["plot_trajectories", "plot_trajectory_panels", "plot_segment_errors", "plot_curve"]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _xz(poses: np.ndarray, what: str) -> np.ndarray:
    p = np.asarray(poses, float)
    if p.ndim != 3 or p.shape[1:] not in ((4, 4), (3, 4)):
        raise DataError(f"Cannot plot {what}: poses must be (N,4,4), got shape {p.shape}.")
    return p[:, [0, 2], 3]


def _draw_top_view(ax, gt: np.ndarray | None, estimates: Mapping[str, np.ndarray]) -> None:
    if gt is not None:
        g = _xz(gt, "the ground truth")
        ax.plot(g[:, 0], g[:, 1], ":", color="k", lw=1.6, label="ground truth")
        ax.plot(g[0, 0], g[0, 1], "o", color="k", ms=4)
    for name, est in estimates.items():
        e = _xz(est, name)
        ax.plot(e[:, 0], e[:, 1], "-", lw=1.3, label=name)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("z [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)


def plot_trajectories(
    path: str | os.PathLike,
    gt: np.ndarray | None,
    estimates: Mapping[str, np.ndarray],
    title: str = "Trajectory (top view)",
) -> None:
    """One top view: ground truth dotted (may be ``None``), every estimate solid (Fig. 5)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 6.0))
    try:
        _draw_top_view(ax, gt, estimates)
        ax.set_title(title)
        fig.tight_layout()
        atomic_savefig(fig, path, dpi=120)
    finally:
        plt.close(fig)


def plot_trajectory_panels(
    path: str | os.PathLike,
    gt: np.ndarray | None,
    panels: Mapping[str, np.ndarray],
    title: str = "",
) -> None:
    """Side-by-side top views, one estimate per panel against the ground truth (Fig. 5 a-c)."""
    if not panels:
        raise DataError("No trajectories to plot.")
    plt = _plt()
    n = len(panels)
    fig, axes = plt.subplots(1, n, figsize=(4.6 * n, 4.8), squeeze=False)
    try:
        for k, (ax, (name, est)) in enumerate(zip(axes[0], panels.items())):
            _draw_top_view(ax, gt, {name: est})
            ax.set_title(f"({chr(ord('a') + k)}) {name}", fontsize=10)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        atomic_savefig(fig, path, dpi=120)
    finally:
        plt.close(fig)


def plot_segment_errors(path: str | os.PathLike, per_length_by_name: Mapping[str, Mapping[str, Mapping[str, float]]]) -> None:
    """Translation and rotation error per segment length, one line per method.

    ``per_length_by_name[name]`` is the ``per_length`` dict of ``evaluate_trajectory``.
    """
    if not per_length_by_name:
        raise DataError("No segment errors to plot.")
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    try:
        for name, per in per_length_by_name.items():
            keys = sorted(per, key=float)
            L = np.array([float(k) for k in keys])
            t = np.array([np.nan if per[k]["t_err_pct"] is None else per[k]["t_err_pct"] for k in keys], float)
            r = np.array([np.nan if per[k]["r_err_deg_per_100m"] is None else per[k]["r_err_deg_per_100m"] for k in keys], float)
            a1.plot(L, t, "o-", label=name)
            a2.plot(L, r, "o-", label=name)
        a1.set_xlabel("segment length [m]")
        a1.set_ylabel("translation error [%]")
        a2.set_xlabel("segment length [m]")
        a2.set_ylabel("rotation error [deg/100 m]")
        for a in (a1, a2):
            a.grid(True, alpha=0.3)
            a.legend(fontsize=8)
        fig.tight_layout()
        atomic_savefig(fig, path, dpi=120)
    finally:
        plt.close(fig)


def plot_curve(
    path: str | os.PathLike,
    series: Mapping[str, np.ndarray],
    xlabel: str = "iteration",
    ylabel: str = "",
    title: str = "",
    yscale: str = "linear",
) -> None:
    """Line plot of one or more series against their index (e.g. J per annealing iteration, Fig. 4).

    ``yscale`` is matplotlib's ("linear", "log"): a log axis keeps series of very different
    sizes readable (J of the main job's trainings spans 1e-5 to 1e-2). On a log axis,
    values <= 0 are left out of the line."""
    if not series:
        raise DataError("No series to plot.")
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.5, 4.0))
    try:
        for name, y in series.items():
            y = np.asarray(y, float).ravel()
            if yscale == "log":
                y = np.where(y > 0, y, np.nan)
            ax.plot(np.arange(len(y)), y, "-", label=name)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_yscale(yscale)
        if title:
            ax.set_title(title)
        ax.grid(True, alpha=0.3, which="both" if yscale == "log" else "major")
        if len(series) > 1:
            ax.legend(fontsize=8)
        fig.tight_layout()
        atomic_savefig(fig, path, dpi=120)
    finally:
        plt.close(fig)
