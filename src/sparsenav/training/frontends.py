"""The model's front-ends: motion tracks (dense flow features, flow odometry) and input blocks.

- ``motion_track(prepared, cfg, with_partner)``: the motion front-end
  (``sparsenav.motion``) over a ``PreparedSequence``'s working-size frames
  (``prepared.motion``): the frame-aligned per-flow features and, for a corrector whose
  partner is the flow odometry, that odometry on the very same flows. Memoised per process
  (a sequence, its copies and its settings), so the protocols, the folds and the trainings
  of one run compute each flow once.
- ``stacked_flows(features, indices, n)``: the per-sample motion block, the features of the
  ``n`` most recent of the stack's K1-1 flows (newest first).
- ``block_weights(sizes, shares)``: per-column factors giving each input block a share of
  the ELM's pre-activation variance (``OrthogonalIncrementalELM.fit(column_weights=...)``).

The flow and the flow odometry use OpenCV; they are imported when a track is computed.
"""

from __future__ import annotations

import hashlib
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np

from sparsenav.errors import DataError, UsageError

__all__ = ["MotionTrack", "motion_track", "stacked_flows", "block_weights", "clear_track_memo", "require_motion",
           "classifier_columns", "YAW_FEATURES"]

_MEMO: OrderedDict[str, MotionTrack] = OrderedDict()
_MEMO_SIZE = 64
_LOCK = threading.Lock()


@dataclass
class MotionTrack:
    features: np.ndarray  #: (N, F) float32 per-flow features, frame-aligned (row 0 NaN)
    partner: Any  #: ``OrbResult`` of the flow odometry on the same flows, or None
    ms: np.ndarray  #: (N,) front-end milliseconds per frame
    ground: Any = None  #: ``motion.ground.GroundTrack`` of the same flows (None when ``motion.ground.enabled`` is off)


def clear_track_memo() -> None:
    with _LOCK:
        _MEMO.clear()


def require_motion(prepared: Any) -> Any:
    """``prepared.motion``, or a clear error saying how to prepare it."""
    m = getattr(prepared, "motion", None)
    if m is None:
        raise UsageError(f"{prepared.name}: this model reads motion features; prepare the sequence with "
                         "prepare(seq, cfg.preprocess, motion=cfg.motion).")
    return m


def _key(m: Any, cfg: Any, with_partner: bool, climbs: np.ndarray | None = None) -> str:
    h = hashlib.sha1()
    h.update(str(m.name).encode())
    h.update(np.ascontiguousarray(np.asarray(m.source_index, np.int64)).tobytes())
    imgs = np.asarray(m.images)
    h.update(str(imgs.shape).encode())
    h.update(np.ascontiguousarray(imgs[:: max(1, len(imgs) // 8), ::7, ::7]).tobytes())
    h.update(np.asarray(m.camera.K, float).round(9).tobytes())
    h.update(cfg.motion.model_dump_json().encode())
    if getattr(m, "attitudes", None) is not None:  # the ground estimate's prior normals
        h.update(np.ascontiguousarray(np.asarray(m.attitudes, float)).tobytes())
        h.update(repr(float(m.camera_tilt)).encode())
    if climbs is not None:  # the ground estimate's measured height changes
        h.update(np.ascontiguousarray(np.nan_to_num(np.asarray(climbs, float), nan=-9.0)).tobytes())
    if with_partner:
        h.update(cfg.baseline.flow.model_dump_json().encode())
    return h.hexdigest()


def motion_track(prepared: Any, cfg: Any, with_partner: bool = False, progress: bool = False,
                 heights: np.ndarray | None = None) -> MotionTrack:
    """The motion front-end over ``prepared.motion`` (see module docstring); ``cfg`` is a ``RootConfig``.
    ``heights`` ``(N,)``: the camera heights the run uses (default: the sequence's own, ``prepared.heights``);
    their changes centre the ground estimate's climb prior (``motion.frontend.climbs_from_heights``), so a
    run told another height (or none) never sees the sequence's own."""
    from sparsenav.baseline.flow_odometry import FlowOdometryRecorder
    from sparsenav.geometry import gravity_in_camera, relative_camera_rotations
    from sparsenav.motion.frontend import climbs_from_heights, track_sequence
    from sparsenav.motion.ground import GroundRecorder

    m = require_motion(prepared)
    if heights is None:
        heights = getattr(prepared, "heights", None)
    climbs = climbs_from_heights(heights)
    if climbs is not None and len(climbs) != len(np.asarray(m.images)):
        raise DataError(f"{prepared.name}: {len(climbs)} heights for {len(np.asarray(m.images))} frames.")
    if climbs is not None and not np.any(np.isfinite(climbs)):
        climbs = None  # a constant height: the prior's default centre, and the same track as without heights
    key = _key(m, cfg, with_partner, climbs)
    with _LOCK:
        hit = _MEMO.get(key)
        if hit is not None:
            _MEMO.move_to_end(key)
            return hit
    imgs = np.asarray(m.images)
    if imgs.ndim != 3 or len(imgs) < 2:
        raise DataError(f"{prepared.name}: the motion front-end needs at least 2 frames.")
    K = np.asarray(m.camera.K, float)
    size = (imgs.shape[2], imgs.shape[1])
    rec = FlowOdometryRecorder(len(imgs), K, size, cfg.baseline.flow, name=m.name) if with_partner else None
    grec = GroundRecorder(len(imgs)) if cfg.motion.ground.enabled else None
    normals = rotations = None
    if getattr(m, "attitudes", None) is not None:  # the autopilot's gravity as the ground's prior normal, its rotations
        normals = gravity_in_camera(m.level_rotations())
        rotations = relative_camera_rotations(np.asarray(m.attitudes, float), float(m.camera_tilt))
    F, ms = track_sequence(imgs, K, cfg.motion, consumers=tuple(c for c in (rec, grec) if c is not None), progress=progress,
                           desc=f"flow {prepared.name}", prior_normals=normals, climbs=climbs, prior_rotations=rotations)
    out = MotionTrack(features=F, partner=None if rec is None else rec.result(), ms=ms,
                      ground=None if grec is None else grec.result())
    with _LOCK:
        _MEMO[key] = out
        while len(_MEMO) > _MEMO_SIZE:
            _MEMO.popitem(last=False)
    return out


def stacked_flows(features: np.ndarray, indices: np.ndarray, n: int) -> np.ndarray:
    """``(len(indices), n*F)``: for sample frame i the features of flows i, i-1, ..., i-n+1."""
    idx = np.asarray(indices, int)
    if n < 1:
        raise UsageError(f"At least one flow per sample is needed, got {n}.")
    if idx.size and idx.min() - (n - 1) < 1:
        raise UsageError(f"Sample frame {int(idx.min())} has fewer than {n} flows before it (motion flows must be "
                         "at most K1-1).")
    return np.concatenate([features[idx - d] for d in range(n)], axis=1).astype(np.float32, copy=False)


YAW_FEATURES = ("upper_wy", "upper_yaw_median", "ground_yaw_median")


def classifier_columns(names: list[str], inputs: str, n_flows: int) -> np.ndarray:
    """Columns of a stacked motion block (``n_flows`` x ``names``) that feed the turn classifier:
    every one (``inputs='all'``) or the yaw estimates of each flow (``'yaw'``)."""
    F = len(names)
    per = np.arange(F) if inputs == "all" else np.array([names.index(n) for n in YAW_FEATURES if n in names], int)
    if per.size == 0:
        raise UsageError("motion.classifier_inputs 'yaw' needs the geometric feature group (motion.groups).")
    return np.concatenate([per + F * d for d in range(n_flows)])


def block_weights(sizes: list[int], shares: list[float]) -> np.ndarray:
    """Per-column factors: block b's columns get ``sqrt(share_b / size_b)``, so that, after the
    ELM's standardisation, block b carries ``share_b`` of the pre-activation variance."""
    if len(sizes) != len(shares):
        raise UsageError("block_weights needs one share per block.")
    parts = [np.full(int(n), np.sqrt(max(float(s), 0.0) / max(int(n), 1))) for n, s in zip(sizes, shares)]
    return np.concatenate(parts) if parts else np.zeros(0)
