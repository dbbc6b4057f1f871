"""Streaming navigation loop: a trained model on frames as they arrive (paper Fig. 1).

``Navigator(model, camera)`` is the one owner of a stream. It holds everything a stream
has — the rolling buffer of the K1 preprocessed frames (models reading sparse codes), the
motion front-end with its history of per-flow features, the corrector's partner odometry
(ORB-100 on the full-resolution frame, or the flow odometry on the front-end's flow),
synchronised frame by frame, the held geometric input, the pose and the warm-up — and calls
the trained ``NavigationModel``, which is stateless at run time: per frame the navigator
builds the model's ``ModelInputs`` (``training.inputs``; what ``model.inputs`` asks for) and
calls ``model.decide``. No ground truth is used at run time. Poses are integrated by eq.
21-22 (``T_i = T_{i-1} [R(yaw) | t]``, ``sparsenav.geometry``).

``navigate(source, model_or_navigator)`` is the embeddable API: an iterator of
``FrameResult`` (one per processed frame) over a finite ``Sequence`` or a live
``StreamSource``. ``run_batch`` is the same computation on a whole sequence at once
(``prepare`` + ``predict_sequence``); both give the same poses.

Decisions (not fixed by the paper / DESIGN.md):

- Warm-up: until K1 frames are buffered the model has no sample; frames 1..K1-2 move by
  the model's warm-up motion (``NavigationModel.warmup_motion_h``, the mean training
  motion, times the height; in corrector mode the partner's scaled motion g of the frame) and are emitted
  with ``ready = false`` and a null turn; frame 0 has no motion. ``run_batch`` and
  ``predict_sequence`` follow the same rule, so every path gives the same trajectory.
- Per frame the navigator makes what the model reads: the preprocessed frame (models
  reading sparse codes) and/or the frame at the motion front-end's working size (motion
  features, the flow partner); one undistortion each.
- A frame that cannot be read/decoded (``None`` from a stream, ``DataError`` from a
  sequence) is skipped with a warning: it does not enter the buffer, so the next
  motion spans the gap. Skipped frames are counted (``Navigator.n_skipped``).
- ``realtime``: frame i is due at ``wall0 + (t_i - t_0)``; early frames wait, a frame
  more than ``late_frames`` periods late is dropped unprocessed and counted
  (``n_dropped``). Live cameras are paced by the camera itself (no waiting needed).
- In corrector mode the ORB step runs in one worker thread while the frame is
  preprocessed and its features are computed (OpenCV and the compiled kernels release the
  GIL); only the decision waits for ORB, since the features do not depend on it.
- Threads: the per-frame work (one K1 stack) is too small for BLAS / numba / OpenCV
  thread pools, whose overhead multiplied the latency ~4x on 2 cores; the navigator
  limits them to ``RuntimeConfig.threads`` (default 1) and restores them on ``close()``.
- ``FrameResult.frame`` is the frame's index within the source as opened (after a
  ``--frames`` range), so it indexes the source's ground truth directly.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import sys
import threading
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import IO, TYPE_CHECKING, Any, Protocol

import numpy as np

from sparsenav.config.baseline import BaselineConfig
from sparsenav.config.data import PreprocessConfig
from sparsenav.config.runtime import RuntimeConfig
from sparsenav.data.base import CameraModel
from sparsenav.data.preprocess import Preprocessor, to_gray_uint8
from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import gravity_in_camera, integrate_motions, level_from_camera, relative_camera_rotations, se3_from_planar
from sparsenav.models.labels import N_CLASSES, TURN_CLASSES
from sparsenav.training.geometric import ground_motion_h
from sparsenav.training.inputs import InputSpec, ModelInputs
from sparsenav.training.model import NavigationModel

if TYPE_CHECKING:
    from sparsenav.motion.frontend import FeatureHistory, MotionFrontEnd

__all__ = [
    "FrameResult", "Trajectory", "Navigator", "navigate", "run_batch", "JsonLinesWriter", "stop_on_signals", "Measurements",
]


def _f(x: Any) -> float | None:
    x = float(x)
    return None if not math.isfinite(x) else x


@dataclass
class FrameResult:
    """The navigation output for one processed frame.

    ``motion`` = (dx, dz, yaw) from the previous processed frame (NaN for the first frame;
    the warm-up motion until the first full stack, ``ready`` false), ``pose`` the integrated 4x4 camera-to-world pose, ``turn`` the class index
    (None while warming up) with its ``memberships`` (eq. 5), ``latency_ms`` the wall
    time from receiving the frame to this result; ``geometric`` is the corrector's scaled
    geometric input g of the frame (corrector mode only); ``skipped``/``dropped`` are the
    running counts; ``height_m`` the camera height that scaled the motion (the previous
    frame's) and ``height_source`` where it came from ("training camera" when the run has no
    height: the scale is then the training camera's).
    """

    frame: int
    t: float
    motion: np.ndarray
    pose: np.ndarray
    turn: int | None
    memberships: np.ndarray | None
    latency_ms: float
    ready: bool
    geometric: np.ndarray | None = None
    skipped: int = 0
    dropped: int = 0
    height_m: float | None = None
    height_source: str | None = None
    attitude: np.ndarray | None = None
    ground: Any = None  #: the motion front-end's ``motion.ground.GroundMotion`` of this frame, or None
    carried: Any = None  #: the front-end's ``motion.carry.CarriedMotion`` of this frame (ground not trusted), or None
    standstill: bool = False
    vz: float | None = None  #: climb rate, m/s (positive up), from the ground estimate's vertical step

    @property
    def dx(self) -> float:
        return float(self.motion[0])

    @property
    def dz(self) -> float:
        return float(self.motion[1])

    @property
    def yaw(self) -> float:
        return float(self.motion[2])

    @property
    def turn_name(self) -> str | None:
        return None if self.turn is None else TURN_CLASSES[int(self.turn)]

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "frame": int(self.frame),
            "time": _f(self.t),
            "ready": bool(self.ready),
            "dx": _f(self.motion[0]),
            "dz": _f(self.motion[1]),
            "yaw": _f(self.motion[2]),
            "pose": [_f(v) for v in self.pose[:3, :4].ravel()],
            "turn": None if self.turn is None else int(self.turn),
            "turn_name": self.turn_name,
            "memberships": None if self.memberships is None else [_f(v) for v in self.memberships],
            "latency_ms": round(float(self.latency_ms), 3),
            "skipped": int(self.skipped),
            "dropped": int(self.dropped),
        }
        if self.geometric is not None:
            d["geometric"] = [_f(v) for v in self.geometric]
        d["height_m"] = None if self.height_m is None else _f(self.height_m)
        d["height_source"] = self.height_source
        g = self.ground
        measured = g is not None and g.measured
        d["t_over_h"] = [_f(v) for v in g.t_over_h] if measured else None
        d["ground_normal"] = None if g is None else [_f(v) for v in g.normal]
        d["ground_confidence"] = None if g is None else _f(g.confidence)
        d["ground_wall_overlap"] = _f(g.wall_overlap) if measured else None
        d["t_over_h_carried"] = None if self.carried is None else [_f(v) for v in self.carried.t_over_h]
        d["standstill"] = bool(self.standstill)
        d["vz"] = None if self.vz is None else _f(self.vz)
        if self.attitude is not None:
            d["attitude"] = [_f(v) for v in self.attitude]
        return d

    def to_json(self) -> str:
        """One JSON line (no NaN: missing values are null); ``pose`` is the 3x4 [R|t] row-major."""
        return json.dumps(self.to_dict(), separators=(",", ":"))


@dataclass
class Trajectory:
    """What a run produced, frame-aligned over the processed frames."""

    frames: np.ndarray  # (N,) source frame index
    timestamps: np.ndarray  # (N,) s
    motions: np.ndarray  # (N,3), NaN rows while warming up
    poses: np.ndarray  # (N,4,4)
    turns: np.ndarray  # (N,) int, -1 while warming up
    memberships: np.ndarray  # (N,5), NaN while warming up
    ms_per_frame: float = float("nan")
    n_skipped: int = 0
    n_dropped: int = 0
    mode: str = "standalone"
    latencies_ms: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return len(self.frames)


_NO_GROUND = np.full((1, 3), np.nan)


@dataclass
class _GroundRows:
    """One frame's ground estimate as the one-row arrays of a ``GroundTrack`` (``NavigationModel.ground_input``)."""

    t_over_h: np.ndarray
    rotation: np.ndarray
    normal: np.ndarray
    standstill: np.ndarray
    confidence: np.ndarray
    carried: np.ndarray


def _one_ground(st: Any) -> _GroundRows:
    """The ground rows of a front-end step (not measured: NaN translation, as ``GroundRecorder`` keeps it)."""
    g = None if st is None else st.ground
    c = getattr(st, "carried", None)
    carried = _NO_GROUND if c is None else np.asarray(c.t_over_h, float)[None]
    if g is None or not g.measured:
        normal = _NO_GROUND if g is None else np.asarray(g.normal, float)[None]
        return _GroundRows(_NO_GROUND, np.zeros((1, 3)), normal, np.array([bool(st is not None and st.standstill)]),
                           np.zeros(1), carried)
    return _GroundRows(np.asarray(g.t_over_h, float)[None], np.asarray(g.rotation, float)[None],
                       np.asarray(g.normal, float)[None], np.array([bool(st.standstill)]), np.array([float(g.confidence)]),
                       carried)


class Navigator:
    """The one owner of a stream: everything a stream has, around a stateless trained model.

    It holds the frame buffer of the K1-frame stack (models reading codes), the motion
    front-end (the working-size frames, the dense flow and its per-flow features, the
    history of the newest flows), the partner odometry of a corrector (ORB-100 on the full
    frame, in a worker thread, or the flow odometry on the front-end's flow), the held
    geometric input g, the integrated pose, the warm-up and the counts. Per frame it computes
    what ``model.inputs`` asks for and calls ``model.decide`` (see the module docstring).

    ``process(gray, t)`` returns the ``FrameResult`` of one frame; ``skip(frame, t)``
    records an unreadable frame; ``trajectory()`` gives everything processed so far.
    """

    def __init__(self, model: NavigationModel, camera: CameraModel | None, cfg: RuntimeConfig | None = None, *,
                 baseline_cfg: BaselineConfig | None = None, preprocess_cfg: PreprocessConfig | None = None) -> None:
        if camera is None:
            raise DataError("The source has no camera calibration; give one with --calib.")
        model.check_fitted()
        self.model = model
        self.camera = camera
        self.cfg = cfg or RuntimeConfig()
        self.spec: InputSpec = model.inputs
        self.mode = model.mode
        #: what the heights given to ``process`` are (for the per-frame output), e.g. "source", "rangefinder"
        self.height_source = "given"
        #: the camera's downward tilt from the body's forward axis, radians (levels an attitude given to ``process``)
        self.camera_tilt = 0.0
        self.partner = self.spec.partner
        pre_cfg = preprocess_cfg or model.config.preprocess
        self.preprocessor = Preprocessor(pre_cfg, camera) if self.spec.codes else None
        self.motion_preprocessor = None
        self.frontend: MotionFrontEnd | None = None
        self.history: FeatureHistory | None = None
        self.flow_partner = None
        if self.spec.motion_frames:
            from sparsenav.motion.frontend import FeatureHistory, MotionFrontEnd

            w, h = model.motion_size(camera)
            self.motion_preprocessor = Preprocessor(PreprocessConfig(width=w, height=h, undistort=pre_cfg.undistort,
                                                                     resize=model.config.motion.resize), camera,
                                                    resize_kernel=self.spec.codes)
            K = np.asarray(camera.scaled(w, h).K, float)
            self.frontend = MotionFrontEnd(model.config.motion, K, (w, h))
            self.history = FeatureHistory(self.spec.flows_kept)
            if self.partner == "flow":
                from sparsenav.baseline.flow_odometry import FlowOdometry

                self.flow_partner = FlowOdometry(K, (w, h), model.config.baseline.flow)
        self._baseline_cfg = baseline_cfg or model.config.baseline
        self._pool: ThreadPoolExecutor | None = None
        if self.partner == "orb" and self.cfg.orb_thread:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="sparsenav-orb")
        self._restore: list[Callable[[], None]] = []
        self._numba_tid: int | None = None
        if self.cfg.threads > 0:
            self._limit_threads(self.cfg.threads)
        self.reset()

    def _limit_threads(self, n: int) -> None:
        """Per-frame work is too small for thread pools: their overhead multiplies the latency."""
        try:
            from threadpoolctl import threadpool_limits

            self._restore.append(threadpool_limits(limits=n).restore_original_limits)
        except Exception:  # pragma: no cover - threadpoolctl missing or no pools
            pass
        import cv2

        prev = cv2.getNumThreads()
        cv2.setNumThreads(n)
        self._restore.append(lambda: cv2.setNumThreads(prev))
        self._numba_threads()

    def _numba_threads(self) -> None:
        # numba's thread count is per calling thread: set it for whichever thread calls process();
        # a model that reads motion alone never loads numba (~70 MB), so it is not imported here
        if self.cfg.threads <= 0 or self._numba_tid == threading.get_ident() or "numba" not in sys.modules:
            return
        try:
            import numba

            prev = numba.get_num_threads()
            numba.set_num_threads(min(self.cfg.threads, numba.config.NUMBA_NUM_THREADS))
            if self._numba_tid is None:
                self._restore.append(lambda: numba.set_num_threads(prev))
        except Exception:  # pragma: no cover - numba missing
            pass
        self._numba_tid = threading.get_ident()

    # -- state ------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the buffers, the partners' state, the pose and the counts (start of a new flight)."""
        self._stack: deque[np.ndarray] = deque(maxlen=max(1, self.spec.k1))
        self._count = 0  # frames given to the model since the reset
        self._last_g: np.ndarray | None = None
        self._last_g_out: np.ndarray | None = None  # the previous frame's prior outside the read-out's domain
        self._last_decide_height: float | None = None  # the height of the previous frame's step (the priors' unit)
        self._last_level: np.ndarray | None = None  # the previous frame's camera-to-level rotation (attitude)
        self._last_attitude: np.ndarray | None = None  # the previous frame's (roll, pitch, yaw), for the yaw fallback
        self._last_ground: np.ndarray | None = None  # the last held ground motion (a ground-scaled corrector)
        self._last_unit: np.ndarray | None = None  # the last held partner unit motion (a ground-scaled corrector)
        self._vertical = float("nan")  # this frame's vertical step over height from the ground estimate
        self._last_height: tuple[float, str] | None = None  # the last valid height given, and its source
        self._step_height: tuple[float, str] | None = None  # the height of the previous frame
        self._climb: float | None = None  # h_{i-1} / h_i - 1 of this frame; None or NaN: not measured or unchanged
        for part in (self.frontend, self.history, self.flow_partner):
            if part is not None:
                part.reset()
        self.orb = None
        if self.partner == "orb":
            from sparsenav.baseline.orb import OrbOdometry

            self.orb = OrbOdometry(self.camera, self._baseline_cfg)
        self.pose = np.eye(4)
        self.n_skipped = 0
        self.n_dropped = 0  # late frames the real-time loop dropped, and those a live source's reader replaced
        self._frames: list[int] = []
        self._times: list[float] = []
        self._motions: list[np.ndarray] = []
        self._poses: list[np.ndarray] = []
        self._turns: list[int] = []
        self._memb: list[np.ndarray] = []
        self._lat: list[float] = []

    def close(self) -> None:
        """Stop the ORB worker and give the libraries their thread counts back."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        while self._restore:
            try:
                self._restore.pop()()
            except Exception:  # pragma: no cover - restoring is best effort
                pass

    def __enter__(self) -> Navigator:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # -- per frame --------------------------------------------------------------------
    def skip(self, frame: int, t: float, reason: str = "could not be read") -> None:
        self.n_skipped += 1
        warnings.warn(f"frame {frame} (t={t:.3f} s) {reason}; skipped.", RuntimeWarning, stacklevel=2)

    def drop(self) -> None:
        self.n_dropped += 1

    def _inputs(self, gray: np.ndarray, geometric: np.ndarray | None, attitude: np.ndarray | None
                ) -> tuple[ModelInputs | None, np.ndarray | None, Any]:
        """This frame's model inputs (None before the first full stack), the geometric input g (units of
        camera height) and the motion front-end's step (None for a stream's first frame or a codes model)."""
        spec = self.spec
        orb_job = None
        if self.orb is not None and geometric is None and self._pool is not None:
            orb_job = self._pool.submit(self.orb.step, gray)  # beside the preprocessing and the features
        flow_unit = None
        st = None
        level = rotation = None
        if attitude is not None:
            level = level_from_camera(np.asarray(attitude, float), self.camera_tilt)
            if self._last_attitude is not None:  # the camera's rotation between the two attitudes
                rotation = relative_camera_rotations(np.asarray(attitude, float)[None], self.camera_tilt, self._last_attitude)[0]
        if self.frontend is not None:
            st = self.frontend.step(self.motion_preprocessor(gray),
                                    prior_normal=None if level is None else gravity_in_camera(level), climb=self._climb,
                                    prior_rotation=rotation)
            if st is not None:
                self.history.push(st.features)
                if self.flow_partner is not None:
                    flow_unit = self.flow_partner.step(st.flow).unit_motion()
        if spec.codes:
            f = self.preprocessor(gray)
            self._stack.append(f.astype(np.float32) / 255.0 if f.dtype == np.uint8 else f.astype(np.float32))
        self._count += 1
        ready = self._count >= spec.k1
        x = ModelInputs()
        if ready and spec.codes:
            x.codes = self.model.codes(np.stack(self._stack)[None])
        g = None
        if self.mode == "corrector":
            unit = flow_unit
            if self.partner == "orb":
                if geometric is None:
                    step = orb_job.result() if orb_job is not None else self.orb.step(gray)
                    geometric = step.unit_motion()
                unit = geometric
            unit = np.full(3, np.nan) if unit is None else np.asarray(unit, float).reshape(3)
        one = _one_ground(st)
        lv, lv_prev = (None, None) if level is None else (level[None], (level if self._last_level is None else self._last_level)[None])
        if np.all(np.isfinite(one.t_over_h)):  # the ground's planar motion and vertical step, once a frame
            levelled, vertical = ground_motion_h(one.t_over_h, one.rotation, one.normal, lv, lv_prev)
        else:
            levelled, vertical = np.full((1, 3), np.nan), np.full(1, np.nan)
        if self.mode == "corrector" and spec.ground_scaled:  # the partner's direction, the ground's speed
            speed, gm = self.model.ground_speed_h(one, lv, self._last_ground, lv_prev, levelled=levelled)
            self._last_ground = gm[0]
            g, u = self.model.partner_input(unit[None], speed, self._last_unit)
            self._last_unit = u[0]
        elif self.mode == "corrector":
            g = self.model.geometric_input(unit[None], self._last_g)
        elif spec.prior == "ground":
            fb = None if st is None else self.model.yaw_fallback(st.features[None])
            hd = None if attitude is None else self.model.heading_change(np.asarray(attitude, float)[None], self._last_attitude)
            hs = dict(heights=np.array([self._decide_height]), prev_height=self._last_decide_height)
            g = self.model.ground_input(one, lv, self._last_g, lv_prev, yaw_fallback=fb, heading=hd, levelled=levelled, **hs)
            x.tilt = self.model.camera_tilt(one, lv)
            x.g_out = self.model.ground_input(one, lv, self._last_g_out, lv_prev, yaw_fallback=fb, heading=hd, hold_weak=True,
                                              levelled=levelled, **hs)
            self._last_g_out = x.g_out[0]
            x.heights = hs["heights"]
        self._last_decide_height = self._decide_height  # the height the held priors are in units of
        # the ground's vertical step over height (positive down), for the climb rate
        self._vertical = float(vertical[0])
        if g is not None:
            self._last_g = g[0]
            x.g = g
        self._last_level = level
        self._last_attitude = None if attitude is None else np.asarray(attitude, float).reshape(3)
        if not ready:
            return None, g, st
        if spec.motion:
            x.motion = self.history.stacked(spec.readout_flows)[None]
            x.motion_classifier = self.history.stacked(spec.classifier_flows)[list(spec.classifier_columns)][None]
        return x, g, st

    def _height(self, height: float | None) -> tuple[float, str]:
        """This frame's camera height and where it comes from: the one given (finite and positive), else the
        last one given, else the model's reference height (the training camera's)."""
        if height is not None and math.isfinite(float(height)) and float(height) > 0:
            self._last_height = (float(height), self.height_source)
        if self._last_height is not None:
            return self._last_height
        return float(self.model.reference_height_), "training camera"

    def process(self, frame_gray: np.ndarray, t: float, frame: int | None = None,
                *, geometric: np.ndarray | None = None, height: float | None = None,
                attitude: np.ndarray | None = None, t_received: float | None = None) -> FrameResult:
        """Run one frame through the pipeline and integrate its motion (eq. 21-22).

        Corrector mode with the ORB partner: ``geometric`` is this frame's unit-scale
        geometric motion (dx, dz, yaw) from another odometry (e.g. the vehicle's own);
        without it the built-in ORB odometry measures it on ``frame_gray``. The flow
        partner runs on the motion front-end's own flow. ``height``: the camera's height above
        the ground at this frame, metres (a rangefinder, the source's ground truth); the motion
        into this frame is scaled by the previous frame's (the model decides in units of height).
        Without one, the last height given holds, and before any the model's reference height.
        ``attitude``: the body's (roll, pitch, yaw) at this frame from the autopilot or a log.
        """
        t0 = time.perf_counter() if t_received is None else t_received
        self._numba_threads()
        gray = to_gray_uint8(frame_gray)
        index = len(self._frames) if frame is None else int(frame)
        h_start = self._step_height  # the height at the start of this frame's motion
        self._step_height = self._height(height)
        if h_start is None:
            h_start = self._step_height
        self._decide_height = h_start[0]
        # the measured height change into this frame (the ground estimate's climb prior), when both are measured
        # and differ (``motion.frontend.climbs_from_heights``: an unchanged height says nothing of the climb)
        from sparsenav.motion.frontend import climbs_from_heights

        measured = h_start[1] != "training camera" and self._step_height[1] != "training camera"
        self._climb = float(climbs_from_heights(np.array([h_start[0], self._step_height[0]]))[1]) if measured else None
        x, g, st = self._inputs(gray, geometric, attitude)
        if x is None:
            # warm-up (no full stack yet): g in corrector mode, else the mean training motion (the model's rule)
            warm = self.model.warmup_motion_h if g is None else g[0]
            motion = np.full(3, np.nan) if not self._frames else np.asarray(warm, float).reshape(3).copy()
            turn = None
            memb = None
        else:
            p = self.model.decide(x)
            motion = np.asarray(p.motions[0], float).reshape(3).copy()
            turn = int(p.turn[0])
            memb = np.asarray(p.memberships[0], float).ravel()
        ground = None if st is None else st.ground
        standstill = bool(st is not None and st.standstill)
        if standstill and self._frames:
            motion[:] = 0.0  # a camera that does not move does not move the trajectory
        motion[:2] *= h_start[0]  # units of height -> metres
        g_metric = None if g is None else g[0] * np.array([h_start[0], h_start[0], 1.0])
        vz = None
        if self._times and math.isfinite(self._vertical):
            dt = float(t) - self._times[-1]
            if dt > 0:
                vz = 0.0 if standstill else -self._vertical * h_start[0] / dt  # climb rate, m/s: y is down
        if self._poses and np.all(np.isfinite(motion)):
            self.pose = self.pose @ se3_from_planar(motion)
        latency = (time.perf_counter() - t0) * 1000.0
        self._frames.append(index)
        self._times.append(float(t))
        self._motions.append(motion)
        self._poses.append(self.pose.copy())
        self._turns.append(-1 if turn is None else turn)
        self._memb.append(np.full(N_CLASSES, np.nan) if memb is None else memb)
        self._lat.append(latency)
        return FrameResult(frame=index, t=float(t), motion=motion, pose=self.pose.copy(), turn=turn,
                           memberships=memb, latency_ms=latency, ready=x is not None,
                           geometric=g_metric, skipped=self.n_skipped, dropped=self.n_dropped,
                           height_m=h_start[0], height_source=h_start[1],
                           attitude=None if attitude is None else np.asarray(attitude, float).reshape(3),
                           ground=ground, carried=None if st is None else st.carried, standstill=standstill, vz=vz)

    def trajectory(self) -> Trajectory:
        """Everything processed so far (safe to call at any time, e.g. on Ctrl-C)."""
        n = len(self._frames)
        lat = np.asarray(self._lat, float)
        return Trajectory(
            frames=np.asarray(self._frames, int),
            timestamps=np.asarray(self._times, float),
            motions=np.asarray(self._motions, float).reshape(n, 3),
            poses=np.asarray(self._poses, float).reshape(n, 4, 4),
            turns=np.asarray(self._turns, int),
            memberships=np.asarray(self._memb, float).reshape(n, N_CLASSES),
            ms_per_frame=float(lat.mean()) if n else float("nan"),
            n_skipped=self.n_skipped, n_dropped=self.n_dropped, mode=self.mode, latencies_ms=lat,
        )


# --- sources -------------------------------------------------------------------------------
def _iter_source(source: Any) -> Iterator[tuple[int, float, np.ndarray | None, str, float | None, np.ndarray | None]]:
    """(index, t, frame or None, reason, height or None, attitude or None) from a StreamSource or a finite
    Sequence (the heights and attitudes a sequence carries, per frame)."""
    if hasattr(source, "stream"):
        h = getattr(source, "heights_constant", None)  # a live source's --camera-height
        for i, t, frame in source.stream():
            yield i, t, frame, "could not be read or decoded", h, None
        return
    if not hasattr(source, "frame"):
        raise UsageError(f"navigate() needs a Sequence or a StreamSource, not {type(source).__name__}.")
    ts = np.asarray(getattr(source, "timestamps", np.zeros(0)), float)
    hs = getattr(source, "heights", None)
    att = getattr(source, "attitudes", None)
    for i in range(len(source)):
        t = float(ts[i]) if i < len(ts) else float("nan")
        try:
            frame, reason = source.frame(i), ""
        except DataError as e:
            frame, reason = None, f"could not be read ({str(e).rstrip('.')})"
        yield i, t, frame, reason, None if hs is None else float(hs[i]), None if att is None else np.asarray(att[i], float)


def _is_stop(stop: Any) -> bool:
    if stop is None:
        return False
    if hasattr(stop, "is_set"):
        return bool(stop.is_set())
    return bool(stop())


class Measurements(Protocol):
    """Live per-frame measurements from outside the camera (e.g. ``runtime.mavlink.MavlinkInput``), on the
    ``time.monotonic()`` clock at which a frame arrived; None when there is none recent enough."""

    def height_at(self, t: float) -> tuple[float, str] | None: ...

    def attitude_at(self, t: float) -> tuple[float, float, float] | None: ...


def navigate(source: Any, model: Any, *, cfg: RuntimeConfig | None = None, realtime: bool | None = None,
             stop: threading.Event | Callable[[], bool] | None = None, max_frames: int | None = None,
             progress: bool = False, measurements: Measurements | None = None, live_height: bool = True,
             live_attitude: bool = True) -> Iterator[FrameResult]:
    """Iterate the navigation results of ``source`` frame by frame (the embeddable API).

    ``model`` is a loaded ``NavigationModel`` or a ``Navigator`` (pass your own to read
    its counts and ``trajectory()`` afterwards). ``source`` is a ``Sequence`` or a
    ``StreamSource`` (``stream()`` yielding ``(index, t, frame or None)``). Unreadable
    frames are skipped and counted; ``realtime`` paces file sources at their timestamps
    and drops late frames; ``stop`` (an Event or a callable) ends the loop cleanly after
    the current frame. The source is closed at the end.

    Heights and attitude per frame: ``measurements`` (when given, and as far as
    ``live_height`` / ``live_attitude`` ask for them) queried at the frame's arrival on the
    monotonic clock, else what the source carries (``Sequence.heights`` / ``attitudes``).
    """
    cfg = cfg or (model.cfg if isinstance(model, Navigator) else RuntimeConfig())
    realtime = cfg.realtime if realtime is None else realtime
    own = not isinstance(model, Navigator)
    nav = Navigator(model, getattr(source, "camera", None), cfg) if own else model
    rate = float(getattr(source, "rate_hz", float("nan")) or float("nan"))
    period = 1.0 / rate if math.isfinite(rate) and rate > 0 else 0.1
    wall0: float | None = None
    src0 = 0.0
    bar = None
    if progress:
        from tqdm import tqdm

        total = len(source) if hasattr(source, "__len__") and not hasattr(source, "stream") else None
        bar = tqdm(total=total, desc="navigate", unit="frame", file=sys.stderr, leave=False)
    count = 0
    own_drops = 0
    try:
        if getattr(source, "heights", None) is not None or getattr(source, "heights_constant", None) is not None:
            nav.height_source = getattr(source, "height_source", "") or "source"
        nav.camera_tilt = float(getattr(source, "camera_tilt", 0.0) or 0.0)
        for k, (i, t, frame, reason, height, attitude) in enumerate(_iter_source(source)):
            if _is_stop(stop) or (max_frames is not None and count >= max_frames):
                break
            received = time.perf_counter()
            src_dropped = getattr(source, "n_dropped", None)  # a live stream's newest-frame reader
            if src_dropped is not None:
                nav.n_dropped = own_drops + int(src_dropped)
            if measurements is not None:
                now = time.monotonic()
                if live_height:
                    got = measurements.height_at(now)  # None: the last height received holds (Navigator._height)
                    height = None
                    if got is not None:
                        height, nav.height_source = float(got[0]), str(got[1])
                if live_attitude:
                    a = measurements.attitude_at(now)
                    attitude = None if a is None else np.asarray(a, float)
            t = float(t) if t is not None and math.isfinite(float(t)) else k * period
            if bar is not None:
                bar.update(1)
            if frame is None:
                nav.skip(i, t, reason)
                continue
            if realtime:
                if wall0 is None:
                    wall0, src0 = received, t
                due = wall0 + (t - src0)
                if received > due + cfg.late_frames * period:
                    nav.drop()
                    own_drops += 1
                    continue
                if received < due:
                    time.sleep(due - received)
                    received = time.perf_counter()
            try:
                res = nav.process(frame, t, i, height=height, attitude=attitude, t_received=received)
            except DataError as e:
                nav.skip(i, t, f"could not be processed ({e})")
                continue
            count += 1
            yield res
            if _is_stop(stop) or (max_frames is not None and count >= max_frames):
                break  # without reading (and waiting for) one more frame
    finally:
        if bar is not None:
            bar.close()
        close = getattr(source, "close", None)
        if callable(close):
            close()
        if own:
            nav.close()


def run_batch(seq: Any, model: NavigationModel, *, baseline_cfg: BaselineConfig | None = None,
              progress: bool = True) -> Trajectory:
    """The whole sequence at once: ``prepare`` + ORB (corrector) + ``predict_sequence``.

    Same computation as ``navigate`` on the same frames, vectorised over frames.
    """
    from sparsenav.data.preprocess import prepare

    t0 = time.perf_counter()
    spec = model.inputs
    prepared = prepare(seq, model.config.preprocess, progress=progress,
                       motion=model.config.motion if spec.motion_frames else None)
    geometric = None
    if spec.partner == "orb":
        from sparsenav.baseline.orb import run_orb

        orb = run_orb(seq, baseline_cfg or model.config.baseline, progress=progress)
        geometric = orb.unit_motions()
    motions, turns, memb = model.predict_sequence(prepared, geometric=geometric, progress=progress)
    motions = np.asarray(motions, float).copy()
    turns = np.asarray(turns).astype(int).copy()
    memb = np.asarray(memb, float).copy()
    n = len(motions)
    # frames before the first full K1 stack: the warm-up motion, turn -1 (predict_sequence's rule, as the stream)
    poses = integrate_motions(motions)
    ms = (time.perf_counter() - t0) * 1000.0 / max(n, 1)
    ts = np.asarray(getattr(seq, "timestamps", np.arange(n) * 0.1), float)[:n]
    return Trajectory(frames=np.arange(n), timestamps=ts, motions=motions, poses=poses, turns=turns,
                      memberships=memb, ms_per_frame=ms, mode=model.mode)


# --- output helpers ---------------------------------------------------------------------------
class JsonLinesWriter:
    """Writes one JSON line per result to a file or stdout, flushed per line."""

    def __init__(self, path: str | None = None, stream: IO[str] | None = None) -> None:
        self._own = path is not None and path != "-"
        self._fh: IO[str] = open(path, "w", encoding="utf-8") if self._own else (stream or sys.stdout)

    def write(self, result: FrameResult | dict) -> None:
        line = result.to_json() if isinstance(result, FrameResult) else json.dumps(result)
        try:
            self._fh.write(line + "\n")
            self._fh.flush()
        except BrokenPipeError:  # reader went away (e.g. `| head`): keep navigating silently
            self._fh = open("/dev/null", "w")  # noqa: SIM115

    def close(self) -> None:
        if self._own:
            self._fh.close()

    def __enter__(self) -> JsonLinesWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@contextlib.contextmanager
def stop_on_signals(event: threading.Event | None = None, quiet: bool = False) -> Iterator[threading.Event]:
    """Make Ctrl-C (SIGINT) and SIGTERM set ``event`` instead of killing the loop.

    The loop then ends after the current frame and the caller writes everything
    processed so far. A second Ctrl-C raises ``KeyboardInterrupt`` as usual. Outside
    the main thread (where handlers cannot be installed) nothing is changed.
    """
    event = event or threading.Event()
    if threading.current_thread() is not threading.main_thread():
        yield event
        return

    def handler(signum: int, _frame: Any) -> None:
        if event.is_set() and signum == signal.SIGINT:
            raise KeyboardInterrupt
        event.set()
        if not quiet:
            print("stopping: writing what was processed so far…", file=sys.stderr, flush=True)

    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, handler)
    try:
        yield event
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
