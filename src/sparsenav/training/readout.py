"""The displacement read-out: the regularised OI-ELM, and the corrector's shrunk correction.

``fit_readout(X, Y, groups, cfg, g=None, column_weights=None)`` fits the
``OrthogonalIncrementalELM`` (eq. 16-18 with the ridge penalty and node count per output
chosen by validation by sequence, ``models.elm``) and returns a :class:`ReadOut`.

**Corrector mode** (paper Fig. 1): the ELM learns the correction ``y - g`` of the
geometric partner's motion g, and the read-out outputs ``g + s * correction``. The
correction must never make its input worse on a validation fold: per output, ``s`` in
[0, 1] is the least-squares shrinkage of the out-of-fold corrections (each fold's ELM
trained without that fold, with the node counts and penalties chosen on all training
data), lowered to the smallest of the folds' own optimal shrinkages ``B_f / D_f`` (``B_f``
the fold's sum of correction x (y - g), ``D_f`` its sum of squared corrections). A fold's
mean square error falls monotonically from s = 0 up to its own optimum, so every fold
improves on g (the weaker condition ``s <= 2 B_f / D_f`` would only keep it from getting
worse, with no margin for a sequence the folds have not seen); a fold where the
correction points the wrong way (``B_f <= 0``) gives ``s = 0``: g passes unchanged.

``drift_shrinkage`` then judges the correction where it matters, on the drift of the
trajectory (KITTI t_err and r_err of eq. 21-22's integration): on every validation fold's
original frames and their mirror images (each a whole training sequence, or a contiguous block of one;
``DRIFT_COPIES``) the corrected
motions ``g + s * oof`` are integrated, and the least-squares ``s`` is lowered until **no
fold's t_err or r_err exceeds g's own**: first the yaw's (r_err depends on it alone: the
largest of the least-squares value and the grid 1, 3/4, .., 0 below it that passes), then,
with that yaw, dx and dz (kept when they pass, else the pair of the grid with the lowest
mean relative t_err that passes); ``s = 0`` (g unchanged) always passes. (The out-of-fold
models see one sequence fewer than the final one, so the drift they show is pessimistic:
the check vetoes, it does not tune.)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["ReadOut", "fit_readout", "fit_gated_readout", "gated_correction", "new_elm", "validation_error", "shrinkage",
           "drift_shrinkage", "widest_margin_gate", "SHRINK_GRID", "GATE_TRANSLATION", "GATE_YAW"]

#: the shrinkages tried per output by ``drift_shrinkage``
SHRINK_GRID = (0.0, 0.25, 0.5, 0.75, 1.0)
#: the training copies whose drift the validation measures (``_drift_folds``): the recorded frames and their mirror
#: images, the same speeds and the turns the other way (out of fold as their original: one group). On the loso's
#: 07 fold the originals alone left the yaw gates 0.01, 0.02 and 0.04 rad tied (no training frame between) and the
#: tie went to the tightest; the frame-skipped copies (two and three times the speed) pick translation gates that
#: cost the held-out folds 6-15 points (docs/decisions.md, "The ground prior and its gated read-out")
DRIFT_COPIES = ("original", "mirror")
#: the gates tried by ``fit_gated_readout``: relative translation limits and yaw limits (rad a frame)
GATE_TRANSLATION = (0.1, 0.2, 0.3, 0.5)
GATE_YAW = (0.005, 0.01, 0.02, 0.04)
#: the camera tilts beyond the training ones the read-out is still trusted with (radians), and the factor over
#: the training cameras' largest pitch and roll rates
TILT_MARGIN = np.deg2rad(2.0)
OFF_AXIS_FACTOR = 1.5
#: the camera heights the read-out is trusted at: the training heights' range widened by this factor each way
HEIGHT_FACTOR = 1.25
#: the translation over height below which a gate is relative to this speed instead (a hover)
MIN_GATE_SPEED = 0.02


def new_elm(cfg: Any, **over: Any):
    """An ``OrthogonalIncrementalELM`` from ``ELMConfig`` (keyword overrides win)."""
    from sparsenav.models.elm import OrthogonalIncrementalELM

    p = dict(max_hidden=int(cfg.max_hidden), e0=cfg.e0, eps=cfg.eps, activation=cfg.activation, alpha=cfg.alpha,
             n_nodes=cfg.n_nodes, cv=cfg.cv, direct_link=cfg.direct_link, random_state=cfg.random_state)
    p.update(over)
    return OrthogonalIncrementalELM(**p)


def validation_error(elm: Any) -> float | None:
    """ε of eq. 6 from a fitted ELM's validation: the standardised validation MSE of each output
    at its chosen (nodes, penalty), averaged over the outputs (None when it did not validate)."""
    v = getattr(elm, "validation_", None)
    if not v:
        return None
    mse = np.asarray(v["mse"], float)  # (nodes, alphas, outputs)
    return float(np.mean(mse.reshape(-1, mse.shape[-1]).min(axis=0)))


def shrinkage(c: np.ndarray, r: np.ndarray, folds: list[np.ndarray]) -> np.ndarray:
    """Per output, the shrinkage s in [0, 1] of corrections ``c`` against residuals ``r = y - g``
    (rows of the out-of-fold predictions; ``folds``: the row indices of each fold), such that
    no fold gets worse than g alone (module docstring)."""
    c = np.asarray(c, float)
    r = np.asarray(r, float)
    D = (c * c).sum(axis=0)
    B = (c * r).sum(axis=0)
    s = np.where(D > 0, B / np.maximum(D, 1e-300), 0.0)
    for ix in folds:
        Df = (c[ix] ** 2).sum(axis=0)
        Bf = (c[ix] * r[ix]).sum(axis=0)
        cap = np.where(Df > 0, np.where(Bf > 0, Bf / np.maximum(Df, 1e-300), 0.0), np.inf)
        s = np.minimum(s, cap)
    return np.clip(s, 0.0, 1.0)


@dataclass
class ReadOut:
    """The fitted read-out (``elm``) and, in corrector mode, the shrinkage ``shrink`` (3,); a gated read-out
    (``gate``: the translation and yaw limits of ``gated_correction``) predicts the motion itself and moves
    the geometric prior g towards it within the gate."""

    elm: Any
    shrink: np.ndarray | None = None
    info: dict = field(default_factory=dict)
    gate: np.ndarray | None = None  #: (6,) relative translation, yaw, tilt and off-axis rate limits (rad), height range (m)

    def predict(self, X: np.ndarray, g: np.ndarray | None = None, tilt: np.ndarray | None = None,
                heights: np.ndarray | None = None, g_out: np.ndarray | None = None) -> np.ndarray:
        y = np.asarray(self.elm.predict(X), float).reshape(len(X), -1)
        if self.shrink is None:
            return y
        if g is None:
            from sparsenav.errors import UsageError

            raise UsageError("A corrector read-out needs the geometric motion g of every sample.")
        g = np.asarray(g, float)
        if self.gate is not None:
            out = g + self.shrink * gated_correction(y - g, g, self.gate, tilt, heights)
            if g_out is not None:  # outside the domain the motion is the prior's alone: its own rule there
                far = ~in_domain(self.gate, len(out), tilt, heights)
                out[far] = np.asarray(g_out, float)[far]
            return out
        return g + self.shrink * y


def in_domain(gate: np.ndarray, n: int, tilt: np.ndarray | None = None, heights: np.ndarray | None = None) -> np.ndarray:
    """``(n,)`` bool: the samples whose camera is like the training cameras by the domain limits of ``gate``
    (``gated_correction``): tilt from level and off-axis rate (``tilt`` ``(n, 2)``), height (``heights``)."""
    ok = np.ones(n, bool)
    if tilt is not None and len(gate) > 3:
        t = np.asarray(tilt, float).reshape(-1, 2)
        ok &= ~((t[:, 0] > gate[2]) | (t[:, 1] > gate[3]))
    if heights is not None and len(gate) > 5:
        h = np.asarray(heights, float).reshape(-1)
        ok &= ~((h < gate[4]) | (h > gate[5]))
    return ok


def gated_correction(c: np.ndarray, g: np.ndarray, gate: np.ndarray, tilt: np.ndarray | None = None,
                     heights: np.ndarray | None = None) -> np.ndarray:
    """The corrections ``c`` ``(n,3)`` of a prior ``g`` that lie within ``gate`` = (relative translation limit,
    yaw limit in rad[, camera tilt limit, off-axis rotation rate limit, rad]): a sample whose translation
    correction exceeds ``gate[0]`` times the prior's translation (at least ``MIN_GATE_SPEED``) gets no
    translation correction, one whose yaw correction exceeds ``gate[1]`` no yaw correction, one whose camera
    is tilted from level by more than ``gate[2]`` or pitches and rolls by more than ``gate[3]`` a frame
    (``tilt`` ``(n, 2)``, ``NavigationModel.camera_tilt``), or flies outside the heights ``gate[4]..gate[5]``
    (``heights`` ``(n,)``, metres) none at all: a read-out of flow statistics trained on
    level cameras reads rotation about the camera's own axes, which a pitched, rolled or rolling camera's are
    not (the domain the read-out was trained on; the ground estimate holds everywhere). The learned read-out corrects the geometry where it agrees with it, and
    leaves it alone where it disagrees grossly: on scenes unlike its training ones (another height, open
    ground, a tilted camera) a read-out of appearance-dependent flow statistics reads the speed 1.2-3 times
    the truth, while the ground estimate does not depend on the scene."""
    c = np.array(c, float, copy=True)
    g = np.asarray(g, float)
    speed = np.maximum(np.hypot(g[:, 0], g[:, 1]), MIN_GATE_SPEED)
    far_t = np.hypot(c[:, 0], c[:, 1]) > gate[0] * speed
    c[far_t, :2] = 0.0
    c[np.abs(c[:, 2]) > gate[1], 2] = 0.0
    c[~in_domain(gate, len(c), tilt, heights)] = 0.0
    return c


def fit_readout(X: np.ndarray, Y: np.ndarray, groups: np.ndarray, cfg: Any, g: np.ndarray | None = None,
                column_weights: np.ndarray | None = None, progress: bool = False) -> ReadOut:
    """Fit the read-out (module docstring); ``cfg`` is the ``ELMConfig``."""
    from sparsenav.models.validation import validation_folds

    target = Y if g is None else Y - g
    elm = new_elm(cfg, progress=progress).fit(X, target, groups=groups, column_weights=column_weights)
    info: dict[str, Any] = {"n_hidden": int(elm.n_hidden_), "nodes_per_output": [int(k) for k in elm.n_nodes_],
                            "alpha_per_output": [float(a) for a in elm.alpha_], "validation_mse_std": validation_error(elm),
                            "n_folds": (elm.validation_ or {}).get("n_folds", 0)}
    if g is None:
        return ReadOut(elm=elm, info=info)
    folds = validation_folds(len(X), groups, cfg.cv)
    if not folds:
        info["shrink_note"] = "too few samples to validate the correction: it is not applied"
        return ReadOut(elm=elm, shrink=np.zeros(target.shape[1]), info=info)
    oof, rows = _out_of_fold(X, target, folds, elm, cfg, column_weights)
    s = shrinkage(oof, target, rows)
    mse_g = [float(np.mean(target[va] ** 2)) for va in rows]
    mse_c = [float(np.mean((target[va] - s * oof[va]) ** 2)) for va in rows]
    info.update(shrink=[float(v) for v in s], shrink_mse_rule=[float(v) for v in s], fold_mse_geometric=mse_g,
                fold_mse_corrected=mse_c)
    ro = ReadOut(elm=elm, shrink=s, info=info)
    ro.oof_ = oof  # the out-of-fold corrections, for drift_shrinkage
    return ro


def _out_of_fold(X: np.ndarray, target: np.ndarray, folds: list, elm: Any, cfg: Any, column_weights: np.ndarray | None
                 ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Out-of-fold predictions of ``target`` (each fold's ELM trained without it, with ``elm``'s node counts and
    penalties) and the rows of each fold; a row no fold validates is zero."""
    oof = np.zeros_like(target)
    rows = []
    for tr, va in folds:
        sub = new_elm(cfg, alpha=0.0, n_nodes=None).fit(X[tr], target[tr], column_weights=column_weights)
        sub.set_choices(elm.n_nodes_, elm.alpha_)
        oof[va] = np.asarray(sub.predict(X[va]), float).reshape(len(va), -1)
        rows.append(va)
    return oof, rows


def widest_margin_gate(grid: tuple[float, ...], scores: list[float], rtol: float = 1e-9) -> float:
    """The gate of ``grid`` (ascending) with the lowest validation ``scores``; where several score the same
    (within ``rtol``: no training frame's disagreement lies between them, so the validation cannot tell them
    apart) the middle one of them, of two the looser. The tied gates span a gap in the training frames'
    disagreements; the middle keeps the widest margin to the frames on both sides, where ``min`` gave every tie
    to the tightest gate (on the loso 07 fold, before its drift was measured on the mirror images too, that
    cost the held-out sequence two frames of its first turn: docs/decisions.md, "The ground prior and its
    gated read-out"). Non-finite scores never win; when none is finite the tightest gate is returned."""
    s = np.asarray(scores, float)
    if len(s) != len(grid) or not len(s):
        raise ValueError(f"{len(s)} scores for {len(grid)} gates")
    finite = np.isfinite(s)
    if not finite.any():
        return float(grid[0])
    best = float(s[finite].min())
    tied = np.flatnonzero(finite & (np.abs(s - best) <= rtol * max(abs(best), 1e-12)))
    return float(grid[tied[len(tied) // 2]])


def fit_gated_readout(X: np.ndarray, Y: np.ndarray, groups: np.ndarray, cfg: Any, g: np.ndarray, ts: Any,
                      column_weights: np.ndarray | None = None, step: int = 10, heights: np.ndarray | None = None,
                      tilt: np.ndarray | None = None, progress: bool = False) -> ReadOut:
    """The read-out of a model with a geometric prior (``training.prior: ground``): the ELM predicts the motion
    from the features alone (as a standalone read-out), and the output is the prior g moved to that prediction
    wherever the two agree within a gate (``gated_correction``); elsewhere it is g. The gate is how far the
    read-out may move the geometry: the yaw limit and the translation limit (each from a finite grid: the
    read-out never moves the geometry by more than half its speed) are chosen by validation by sequence, on
    the drift of the folds' trajectories with the out-of-fold predictions (the yaw by the folds' mean r_err,
    the translation by their mean t_err, each relative to g's own); the domain limits are the training cameras'
    largest tilt from level plus ``TILT_MARGIN``, their largest pitch and roll rate times ``OFF_AXIS_FACTOR``
    (``tilt`` ``(n, 2)``, 99.5th percentiles) and their heights' range widened by ``HEIGHT_FACTOR`` each way. Gates the
    validation scores the same are settled by ``widest_margin_gate`` (the middle one). Within the gate the prediction
    is taken whole (no shrinkage: the out-of-fold models see one training sequence fewer, and their weaker
    predictions would shrink a correction the gate already bounds)."""
    from sparsenav.models.validation import validation_folds

    elm = new_elm(cfg, progress=progress).fit(X, Y, groups=groups, column_weights=column_weights)
    info: dict[str, Any] = {"n_hidden": int(elm.n_hidden_), "nodes_per_output": [int(k) for k in elm.n_nodes_],
                            "alpha_per_output": [float(a) for a in elm.alpha_], "validation_mse_std": validation_error(elm),
                            "n_folds": (elm.validation_ or {}).get("n_folds", 0), "readout": "gated correction of the prior"}
    g = np.asarray(g, float)
    folds = validation_folds(len(X), groups, cfg.cv)
    dfolds = _drift_folds(ts)
    if not folds or not dfolds:
        info["shrink_note"] = "too few samples or folds to validate the correction: it is not applied"
        return ReadOut(elm=elm, shrink=np.zeros(Y.shape[1]), info=info, gate=np.array([0.0, 0.0]))
    pred, _ = _out_of_fold(X, Y, folds, elm, cfg, column_weights)
    raw = pred - g
    base = _fold_drift(dfolds, g, raw, np.zeros(3), heights, step)

    def score(gate: tuple[float, float], k: int) -> float:
        d = _fold_drift(dfolds, g, gated_correction(raw, g, np.asarray(gate)), np.ones(3), heights, step)
        if not d or not base:
            return np.inf
        return float(np.mean([x[k] / max(x0[k], 1e-9) for x, x0 in zip(d, base)]))

    scores_y = [score((0.0, v), 1) for v in GATE_YAW]
    tau_y = widest_margin_gate(GATE_YAW, scores_y)
    scores_t = [score((v, tau_y), 0) for v in GATE_TRANSLATION]
    tau_t = widest_margin_gate(GATE_TRANSLATION, scores_t)
    t = np.zeros((0, 2)) if tilt is None else np.asarray(tilt, float).reshape(-1, 2)
    tau_tilt = (float(np.percentile(t[:, 0], 99.5)) if len(t) else 0.0) + TILT_MARGIN
    tau_off = (float(np.percentile(t[:, 1], 99.5)) if len(t) else 0.0) * OFF_AXIS_FACTOR
    hs = np.asarray(heights, float) if heights is not None else np.ones(1)
    gate = np.array([tau_t, tau_y, tau_tilt, tau_off, float(hs.min()) / HEIGHT_FACTOR, float(hs.max()) * HEIGHT_FACTOR])
    c = gated_correction(raw, g, gate, tilt)
    ro = ReadOut(elm=elm, shrink=np.ones(Y.shape[1]), info=info, gate=gate)
    ro.info.update(gate_translation=float(tau_t), gate_yaw_rad=float(tau_y), gate_tilt_rad=float(tau_tilt),
                   gate_off_axis_rad=float(tau_off),
                   # each gate's validation score (None: not measurable), so a tie can be read off the model file
                   gate_scores_yaw=[float(v) if np.isfinite(v) else None for v in scores_y],
                   gate_scores_translation=[float(v) if np.isfinite(v) else None for v in scores_t],
                   gate_share_translation=float(np.mean(np.hypot(c[:, 0], c[:, 1]) > 0)),
                   gate_share_yaw=float(np.mean(c[:, 2] != 0)),
                   fold_drift_geometric=[list(x) for x in base],
                   fold_drift_corrected=[list(x) for x in _fold_drift(dfolds, g, c, np.ones(3), heights, step)])
    return ro


def _drift_folds(ts: Any) -> list[tuple[np.ndarray, np.ndarray, list[float]]]:
    """The validation folds whose drift can be measured: per copy of a kind in ``DRIFT_COPIES`` and group, the
    sample rows, the re-based ground truth of their frames and the segment lengths that fit it."""
    from sparsenav.evaluation.metrics import default_lengths
    from sparsenav.geometry import inv_se3, path_length

    folds = []
    for c, sl in zip(ts.copies, ts.slices()):
        if c.kind not in DRIFT_COPIES:
            continue
        rows = np.arange(sl.start, sl.stop)
        for grp in np.unique(ts.groups[rows]):
            r = rows[ts.groups[rows] == grp]
            frames = c.indices[r - sl.start]
            a, b = int(frames[0]) - 1, int(frames[-1]) + 1  # the motion of frames[0] starts at frames[0]-1
            if b - a < 3 or np.any(np.diff(frames) != 1):
                continue
            gt = np.asarray(c.seq.poses[a:b], float)
            gt = inv_se3(gt[0]) @ gt
            lens = default_lengths(path_length(gt))
            if not lens:
                continue
            folds.append((r, gt, lens))
    return folds


def _fold_drift(folds: list, G: np.ndarray, corr: np.ndarray, s: np.ndarray, heights: np.ndarray | None,
                step: int) -> list[tuple[float, float]]:
    """Per fold (t_err, r_err) of the trajectory of ``G + s * corr`` (in metres with ``heights``); [] when a
    fold's metric cannot be computed."""
    from sparsenav.errors import DataError
    from sparsenav.evaluation.metrics import kitti_errors
    from sparsenav.geometry import integrate_motions
    from sparsenav.training.samples import metric

    out = []
    for r, gt, lens in folds:
        m = np.full((len(r) + 1, 3), np.nan)
        m[1:] = metric(G[r] + s * corr[r], None if heights is None else heights[r])
        try:
            e = kitti_errors(gt, integrate_motions(m), lengths=lens, step=step)
        except DataError:
            return []
        out.append((e.t_err_pct, e.r_err_deg_per_100m))
    return out


def drift_shrinkage(ro: ReadOut, ts: Any, G: np.ndarray, step: int = 10, heights: np.ndarray | None = None) -> None:
    """Re-choose ``ro.shrink`` on the folds' drift (module docstring); updates ``ro.info``.

    ``G`` and the corrections are in units of camera height when ``heights`` ``(n,)`` is given (each
    sample's height): the trajectories are integrated in metres, against the metric ground truth."""
    oof = getattr(ro, "oof_", None)
    if oof is None or ro.shrink is None:
        return
    cap = np.asarray(ro.shrink, float)
    folds = _drift_folds(ts)
    if not folds:
        ro.info["shrink_note"] = "no validation fold long enough for a drift metric: the MSE rule's shrinkage is kept"
        return

    def drift(s: np.ndarray) -> list[tuple[float, float]]:
        return _fold_drift(folds, G, oof, s, heights, step)

    base = drift(np.zeros(3))
    if not base:
        return

    def worse(d: list, k: int) -> bool:  # k: 0 t_err, 1 r_err
        return not d or any(x[k] > x0[k] + 1e-9 for x, x0 in zip(d, base))

    # rotation first: r_err depends on the yaw correction only (the largest grid value up to the
    # least-squares one that leaves every fold's r_err no worse than g's)
    s = cap.copy()
    yaw_steps = [cap[2]] + [v for v in SHRINK_GRID[::-1] if v < cap[2]]
    for v in yaw_steps:
        s[2] = v
        if v == 0 or not worse(drift(s * np.array([0.0, 0.0, 1.0])), 1):
            break
    # then translation, with that yaw: the least-squares dx, dz, or the best grid pair under which no
    # fold's t_err (nor r_err) is worse than g's
    d = drift(s)
    if worse(d, 0) or worse(d, 1):
        best, best_score = np.array([0.0, 0.0, s[2]]), np.inf
        for cx in [v for v in SHRINK_GRID if v <= cap[0] + 1e-12]:
            for cz in [v for v in SHRINK_GRID if v <= cap[1] + 1e-12]:
                c = np.array([cx, cz, s[2]])
                dc = drift(c)
                if worse(dc, 0) or worse(dc, 1):
                    continue
                score = float(np.mean([x[0] / max(x0[0], 1e-9) for x, x0 in zip(dc, base)]))
                if score < best_score:
                    best, best_score = c, score
        if not np.isfinite(best_score):
            best = np.zeros(3)
        s = best
    ro.shrink = s
    ro.info.update(shrink=[float(v) for v in s], shrink_rule="least squares on the out-of-fold corrections, lowered "
                   "until no validation fold's t_err or r_err is worse than g's",
                   fold_drift_geometric=[list(x) for x in base], fold_drift_corrected=[list(x) for x in drift(s)],
                   fold_drift_least_squares=[list(x) for x in drift(cap)])
