"""Ground-plane motion from one dense flow field: translation over camera height, the ground normal,
the rotation; and standstill.

**Model.** Camera axes x right, y down, z forward; normalised coordinates ``x = K^-1 (u, v, 1)``. The
motion of frame i is ``T_{i-1}^-1 T_i`` with rotation R and translation t: a point X of the current
camera frame is ``R X + t`` in the previous one. The ground is the plane ``n^T X = h_i`` of the
current frame (n the unit normal pointing from the camera to the ground, h_i the current camera's
height), so for a ground point ``1 / Z = (n^T x) / h_i`` and its two images are related exactly (not
to first order) by the plane-induced homography::

    x_prev ~ H x_cur,    H = R + u n^T = R (I + v n^T),    u = t / h_i,   v = R^T u        (1)

(Hartley and Zisserman, *Multiple View Geometry*, 2nd ed., eq. 13.2, written from the current
view to the previous one). The backward flow gives the correspondences: for a current pixel q,
``p = q - flow(q)`` is where it was in the previous frame. The previous camera's height is
``h_{i-1} = h_i + (R n)^T t``, so the reported translation over the *previous* height is::

    t / h_{i-1} = u / (1 + (R n)^T u) = R v / (1 + n^T v)                                     (2)

**Parametrisation and fit.** Eight unknowns: the rotation R (updated on the left, ``R <- Exp(dw) R``),
``v`` (3) and the normal n (2, in a tangent basis of the sphere at the current n). The residual of
a sample is its transfer error in pixels, ``(fx, fy) * (p - pi(H x))``, pi the perspective division.

1. *Candidates*: samples every ``sample_step`` pixels (more on large frames: at most ``2 max_points``
   samples) whose ray hits the prior ground plane near
   enough, ``n0^T x > horizon_margin`` (below the horizon the prior normal implies: for a pitched or
   rolled camera the horizon is a tilted line, not the principal point's row), with both positions
   ``border_px`` inside the frame.
2. *Hypotheses* (MSAC, Torr and Zisserman 2000): the previous frame's estimate, the identity (no
   motion) and ``hypotheses`` homographies from 4 candidates drawn one from each quadrant of the
   candidates (left/right of their median x, near/far of their median n0^T x: a minimal set spread
   over the ground, never four points on one car). Each is scored by its truncated squared transfer
   error over ``score_points`` evenly spread candidates. The best are decomposed (Ma, Soatto, Kosecka
   and Sastry, *An Invitation to 3-D Vision*, section 5.3.3: H scaled to unit middle singular value,
   the two normals from the eigenvectors of ``H^T H``; the one nearest n0 is kept, then R from the
   vectors orthogonal to it and ``u = (H - R) n``). A hypothesis whose normal is further than
   ``normal_cone_deg`` from n0 is not the ground and is skipped: a wall or a car's side loses against
   the ground however many samples it explains.
3. *Parallel planes*: the planes ``R (I + k v n^T)`` for the factors ``family`` (0.8-1.2) are scored
   too, and a sample that falls short of a plane's parallax (along the parallax direction) by more
   than ``msac_threshold_px`` costs ``below_penalty`` outliers more: nothing visible lies below the
   ground, so the road wins against a pavement or a kerb, parallel planes nearer than the road.
4. *Refinement*: Gauss-Newton with Tukey biweights (iteratively re-weighted least squares) on all
   candidates, the cut-off shrinking from ``msac_threshold_px`` to ``tukey_px``, plus a Gaussian
   prior on the normal (standard deviation ``prior_sigma_deg``; weight ``(flow_sigma_px /
   sigma_n)^2`` against the data's squared pixels) and one on the height change ``n^T v``
   (``climb_sigma``), centred on the measured height change where the heights are known (``climb``:
   ``n^T v = h_{i-1} / h_i - 1`` by eq. 2, from a rangefinder or a barometer), else on none. Without it a
   forward-looking camera confuses a climb with forward motion: over the rows of ground it sees, the
   parallax of a vertical step is nearly a pitch plus a forward step (the drone flights read the speed
   1.3-2 times the truth while they climb at 4 % of the height a frame). Where the autopilot's attitude is
   known (``prior_rotation``: the camera's rotation between the two frames' attitudes,
   ``geometry.relative_camera_rotations``) a third prior holds the rotation to it (standard deviation
   ``attitude_rotation_sigma_deg``), and it gives two more known hypotheses (the rotation alone and with
   the previous estimate's translation): from 10-14 m a level camera sees the
   ground only far ahead, over a narrow band of rows, where a yaw and a sideways step (a pitch and a forward
   step) move it alike; hovering or descending in a street a drone was read flying sideways at 0.2-0.3 m a
   frame with the yaw absorbing it, while the gyro measures the rotation to a small fraction of a degree a
   frame. The cut-off is absolute, not a multiple of a residual scale: parked cars and
   kerbs are a large share of the ground region and would inflate any scale estimated from the
   residuals. Then the inliers are eroded by ``erode`` cells of the sample grid (DIS smears a car's
   or a kerb's flow over the road beside it) and the fit is refined again on the rest.

**Why the normal prior.** One frame of flow over a street determines the normal poorly: cars parked
along the kerb are nearer than the road at the same pixels, and a plane tilted up towards them
(measured on KITTI 07: 4-8 degrees of pitch and roll) explains road and cars together within the
flow's error, and reads the speed 20-35 % low. The prior keeps the plane on the road; the data still
moves it when it is informative (a prior 1.5 degrees off, tests/test_ground.py). Chaining the
previous frame's normal as the prior (``track_normal``) lets that bias accumulate (median ratio
0.69 / 0.78 / 0.84 on KITTI 07 / 00 / 03), so by default the prior is ``reference_normal`` (a level
camera, as the flow features assume) or, when an autopilot reports the attitude, the gravity
direction (``geometry.gravity_in_camera``).

**Which flow.** At DIS's preset settings DIS reads a residual zoom only partly, so the ground's flow leans
towards whatever the front-end's motion compensation predicted: with the features' prior
(``MotionConfig.ground.compensate: none``) this estimate read 5-21 % high on KITTI. The default flow (the
full working size, patches side by side, its own previous estimate as the prior below the horizon,
``compensate: ground``) reads the KITTI sequences within 5 % (docs/results.md, "Ground-plane motion";
docs/decisions.md, "The default flow: no pull, the ground's own prior").

**Not measured** (``GroundMotion.measured`` False, ``t_over_h`` None, ``reason`` says why): fewer
than ``min_points`` candidates (no ground in view, e.g. a camera looking up), no hypothesis within
the cone, fewer than ``min_inliers`` inliers or an inlier share below ``min_inlier_share`` (sky,
far or untextured regions, a flow that no plane explains), a non-finite or degenerate fit
(``1 + n^T v <= 0.2``), a translation over height above ``max_t_over_h``, or a refined normal
outside the cone. **Confidence**: ``share_term * 1 / (1 + (residual / confidence_residual_px)^2)``
with ``share_term = (share - min_inlier_share) / (1 - min_inlier_share)`` clipped to [0, 1].

**Wall overlap** (``GroundMotion.wall_overlap``): the share of the fit's inliers that the best-scoring
hypothesis *outside* the normal cone (a wall) transfers within ``tukey_px`` too, and ``wall_share``, the
share of all candidates it transfers. When the parallax is small against the flow's error (a camera 14 m
up facing a facade, the drone street flight) a wall's flow and a ground plane's are the same within the
error, the fit is decided by its priors, and its translation can be several times the truth with a share
and a residual that look good: the overlap says so (near 1), and the wall explains more of the candidates
than the ground does. On KITTI the overlap exceeds 0.8 on 0 / 0 / 9 % of the frames of 00 / 03 / 07. Both
are reported (the per-frame JSON's ``ground_wall_overlap``); the depth carrier (``motion.carry``) trusts an
ambiguous fit (overlap from ``carry_max_overlap`` on) only where the scene's depths confirm it. With
``wall_share_margin`` set, a fit whose overlap reaches ``wall_overlap_min`` and whose wall explains that
much more of the candidates gets confidence 0; off by default (docs/decisions.md, "Ground-plane motion").

**Standstill** (:class:`StandstillDetector`): a camera that does not move gives a flow that is
zero up to noise and the jitter of its mount. When the ground is measured its rotation is removed
from the flow exactly (``K R K^-1``), and what is left must be no translation: the median length
over all samples below ``standstill_px``, the 90th percentile below ``standstill_p90_px`` (under
slow translation the far half of the image hardly moves, the near ground does), the ground's
translation over height below ``standstill_t_over_h`` and the rotation itself below
``standstill_rotation_deg`` (a camera that turns in place is moving: its turn must not be dropped).
Without a ground estimate the raw flow must be that small (a rotation then counts as motion).
The statistics use the samples where the current frame is textured (a central-difference gradient
of ``standstill_min_gradient`` grey levels): DIS measures nothing in sky, fog or an untextured
field, and its flow there is arbitrary (a hovering drone's view at 10 m is a third sky and fog).
Margins on real frames: docs/decisions.md, "Ground-plane motion".

Everything is vectorised numpy; one estimate costs about half of the DIS flow it reads, 1.7-2.1 ms at
KITTI's 320 x 97 on one core of the development VM at its nominal speed (``scripts/ground_speed.py``;
docs/results.md, "Ground-plane motion")."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sparsenav.config.motion import GroundConfig
from sparsenav.errors import DataError
from sparsenav.geometry import cross_columns, log_so3, solve_small

__all__ = ["GroundMotion", "GroundPlaneEstimator", "StandstillDetector", "GroundRecorder", "GroundTrack",
           "plane_homography", "not_measured", "check_intrinsics", "grid_step", "exp_so3"]

_DEGENERATE = 0.2  # 1 + n.v at or below this: the previous camera would be (almost) on the plane


@dataclass(frozen=True)
class GroundMotion:
    """The ground plane's motion between two frames (module docstring, eq. 1-2)."""

    measured: bool  #: False: too little ground, no plane, or a degenerate fit (``reason``)
    t_over_h: np.ndarray | None  #: (3,) translation over the previous camera's height, camera axes of frame i-1; None when not measured
    normal: np.ndarray  #: (3,) unit ground normal in the current camera frame, towards the ground (the prior when not measured)
    rotation: np.ndarray  #: (3,) rotation vector of R (zeros when not measured)
    inlier_share: float  #: share of the candidate samples within ``tukey_px`` of the fitted plane
    residual: float  #: robust residual scale of the inliers, pixels (per axis: median length / 1.1774)
    n_points: int  #: candidate ground samples
    n_inliers: int  #: samples within ``tukey_px`` of the fitted plane
    confidence: float  #: in [0, 1], from the inlier share and the residual (module docstring); 0 when not measured
    reason: str = ""  #: why it is not measured (one sentence), "" when measured
    ms: float = 0.0  #: time of the estimate, milliseconds
    wall_overlap: float = 0.0  #: share of the inliers a plane outside the normal cone explains as well (module docstring)
    wall_share: float = 0.0  #: share of the candidates that plane explains (compare ``inlier_share``)

    def homography(self) -> np.ndarray | None:
        """``H`` of eq. 1 in normalised coordinates (``x_prev ~ H x_cur``), or None when not measured."""
        if not self.measured or self.t_over_h is None:
            return None
        R = exp_so3(np.asarray(self.rotation, float))
        t = np.asarray(self.t_over_h, float)
        n = np.asarray(self.normal, float)
        a = float((R @ n) @ t)
        u = t / (1.0 - a)  # t / h_i from t / h_{i-1} (eq. 2 inverted)
        return R + np.outer(u, n)


def not_measured(reason: str, normal: np.ndarray, n_points: int = 0, ms: float = 0.0) -> GroundMotion:
    """A :class:`GroundMotion` that says why nothing was measured."""
    return GroundMotion(measured=False, t_over_h=None, normal=np.asarray(normal, float).copy(), rotation=np.zeros(3),
                        inlier_share=0.0, residual=float("nan"), n_points=int(n_points), n_inliers=0, confidence=0.0,
                        reason=reason, ms=ms)


def plane_homography(R: np.ndarray, t_over_h_current: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """``R + (t / h_i) n^T`` (eq. 1): the homography from current to previous normalised coordinates."""
    return np.asarray(R, float) + np.outer(np.asarray(t_over_h_current, float), np.asarray(normal, float))


def check_intrinsics(K: np.ndarray, what: str) -> np.ndarray:
    """``K`` as a float 3x3 camera matrix with positive focal lengths, or a ``DataError`` naming ``what`` needs it."""
    K = np.asarray(K, float)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise DataError(f"{what} needs a 3x3 camera matrix with positive focal lengths, got {K.tolist()}.")
    return K


def grid_step(size: tuple[int, int], step: int, max_points: int) -> int:
    """The pixel step of a sample grid over a ``(width, height)`` frame: at least ``step``, grown until the grid
    has at most ``2 max_points`` samples (a fit's cost is proportional to them)."""
    w, h = int(size[0]), int(size[1])
    return max(int(step), math.ceil(math.sqrt(w * h / (2.0 * max_points))))


def _unit_normal(n: np.ndarray | None, default: np.ndarray) -> np.ndarray:
    if n is None:
        return default.copy()
    a = np.asarray(n, float).ravel()
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.linalg.norm(a) < 1e-9:
        raise DataError(f"A prior ground normal must be a finite nonzero 3-vector, got {np.asarray(n).tolist()}.")
    return a / np.linalg.norm(a)


def _tangent_basis(n: np.ndarray) -> np.ndarray:
    """(3, 2) orthonormal basis of the plane orthogonal to the unit vector n."""
    b1 = (np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])) - (n[0] if abs(n[0]) < 0.9 else n[1]) * n
    b1 /= math.sqrt(b1 @ b1)
    B = np.empty((3, 2))
    B[:, 0] = b1
    B[0, 1] = n[1] * b1[2] - n[2] * b1[1]
    B[1, 1] = n[2] * b1[0] - n[0] * b1[2]
    B[2, 1] = n[0] * b1[1] - n[1] * b1[0]
    return B


def _log_so3(R: np.ndarray) -> np.ndarray:
    """The rotation vector of one rotation matrix (``geometry.log_so3`` for one matrix away from pi, cheaper)."""
    c = max(-1.0, min(1.0, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)))
    th = math.acos(c)
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    sn = math.sin(th)
    if sn < 1e-6:
        return 0.5 * w if c > 0 else log_so3(R[None])[0]
    return (th / (2.0 * sn)) * w


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of one rotation vector (Rodrigues' formula; ``geometry.rodrigues`` for one vector, cheaper)."""
    th = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
    if th < 1e-12:
        return np.eye(3)
    k0, k1, k2 = w[0] / th, w[1] / th, w[2] / th
    s, c1 = math.sin(th), 1.0 - math.cos(th)
    return np.array([[1.0 - c1 * (k1 * k1 + k2 * k2), -s * k2 + c1 * k0 * k1, s * k1 + c1 * k0 * k2],
                     [s * k2 + c1 * k0 * k1, 1.0 - c1 * (k0 * k0 + k2 * k2), -s * k0 + c1 * k1 * k2],
                     [-s * k1 + c1 * k0 * k2, s * k0 + c1 * k1 * k2, 1.0 - c1 * (k0 * k0 + k1 * k1)]])


def _middle(a: np.ndarray) -> float:
    """The lower median of a 1-D array (a split point, so no averaging)."""
    k = (len(a) - 1) // 2
    return float(np.partition(a, k)[k])


def _erode(mask: np.ndarray, k: int) -> np.ndarray:
    """Binary erosion of a 2-D mask by a (2k+1) x (2k+1) square (outside the mask counts as False)."""
    out = mask.copy()
    for _ in range(k):
        m = out
        out = m.copy()
        out[1:, :] &= m[:-1, :]
        out[:-1, :] &= m[1:, :]
        out[:, 1:] &= m[:, :-1]
        out[:, :-1] &= m[:, 1:]
        out[1:, 1:] &= m[:-1, :-1]
        out[1:, :-1] &= m[:-1, 1:]
        out[:-1, 1:] &= m[1:, :-1]
        out[:-1, :-1] &= m[1:, 1:]
        out[0, :] = out[-1, :] = False
        out[:, 0] = out[:, -1] = False
    return out


def _dlt4(x: np.ndarray, y: np.ndarray, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Homographies ``(N, 3, 3)`` (``H[2, 2] = 1``) through 4 correspondences each (arrays ``(N, 4)``) and
    whether each was solvable: the 8 x 8 linear system of ``p = pi(H x)``, batched."""
    N = x.shape[0]
    A = np.zeros((N, 8, 8))
    b = np.empty((N, 8))
    A[:, :4, 0], A[:, :4, 1], A[:, :4, 2] = x, y, 1.0
    A[:, :4, 6], A[:, :4, 7], b[:, :4] = -px * x, -px * y, px
    A[:, 4:, 3], A[:, 4:, 4], A[:, 4:, 5] = x, y, 1.0
    A[:, 4:, 6], A[:, 4:, 7], b[:, 4:] = -py * x, -py * y, py
    ok = np.abs(np.linalg.det(A)) > 1e-14
    A[~ok] = np.eye(8)
    h = np.linalg.solve(A, b[..., None])[..., 0]
    H = np.concatenate([h, np.ones((N, 1))], axis=1).reshape(N, 3, 3)
    return H, ok & np.all(np.isfinite(H), axis=(1, 2))


def _plane_normals(H: np.ndarray, n0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plane normal of homographies ``(k, 3, 3)`` nearest ``n0`` (Ma et al. 5.3.3) and each one's
    scaled ``H / sigma_2``. A homography without parallax (a pure rotation) gets ``n0``."""
    lam, V = np.linalg.eigh(np.swapaxes(H, 1, 2) @ H)  # ascending: the squared singular values of H
    Hn = H / np.sqrt(np.maximum(lam[:, 1], 1e-300))[:, None, None]  # scaled to a unit middle singular value
    lam = lam / np.maximum(lam[:, 1:2], 1e-300)  # lam[0] = s3^2, lam[1] = 1, lam[2] = s1^2
    v1, v3 = V[:, :, 2], V[:, :, 0]
    a = np.sqrt(np.clip(1.0 - lam[:, 0], 0.0, None))[:, None]
    b = np.sqrt(np.clip(lam[:, 2] - 1.0, 0.0, None))[:, None]
    cands = np.stack([b * v1 - a * v3, b * v1 + a * v3], axis=1)  # (k, 2, 3): the two normals up to sign
    cands /= np.maximum(np.sqrt(np.sum(cands * cands, axis=2, keepdims=True)), 1e-12)
    dots = cands @ n0
    j = np.argmax(np.abs(dots), axis=1)
    k = np.arange(len(H))
    n = cands[k, j] * np.where(dots[k, j] < 0, -1.0, 1.0)[:, None]
    n[(lam[:, 2] - lam[:, 0]) < 1e-10] = n0
    return n, Hn


def _rotation_and_v(Hn: np.ndarray, n: np.ndarray, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R and v of a homography scaled to unit middle singular value, given its plane normal n:
    R maps the vectors orthogonal to n as H does, ``u = (H - R) n``, ``v = R^T u``. The sign of H
    is the one that puts the previous points ``H x`` in front of the camera."""
    if np.mean(Hn[2, 0] * x + Hn[2, 1] * y + Hn[2, 2]) < 0:
        Hn = -Hn
    B = _tangent_basis(n)
    w1, w2 = B[:, 0], B[:, 1]
    h1, h2 = Hn @ w1, Hn @ w2
    # Gram-Schmidt: the nearest orthonormal pair to (h1, h2), then the right-handed third column
    e1 = h1 / math.sqrt(h1 @ h1)
    e2 = h2 - (h2 @ e1) * e1
    e2 /= math.sqrt(e2 @ e2)
    W = np.empty((3, 3))
    E = np.empty((3, 3))
    W[:, 0], W[:, 1], W[:, 2] = w1, w2, cross_columns(w1, w2)
    E[:, 0], E[:, 1], E[:, 2] = e1, e2, cross_columns(e1, e2)
    R = E @ W.T
    u = (Hn - R) @ n
    return R, R.T @ u


class GroundPlaneEstimator:
    """Robust fit of the ground plane's homography to a backward flow (module docstring).

    ``K``: 3x3 intrinsics of the flow's working size; ``size``: its ``(width, height)``.
    ``estimate(flow, prior_normal=None, prior_motion=None)`` returns a :class:`GroundMotion`.
    """

    def __init__(self, K: np.ndarray, size: tuple[int, int], cfg: GroundConfig | None = None) -> None:
        self.cfg = cfg or GroundConfig()
        K = check_intrinsics(K, "The ground-plane estimate")
        w, h = int(size[0]), int(size[1])
        if w < 8 or h < 8:
            raise DataError(f"The ground-plane estimate needs a flow of at least 8x8 pixels, got {w}x{h}.")
        self.K, self.size = K, (w, h)
        self._fx, self._fy, self._cx, self._cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        s = grid_step(self.size, self.cfg.sample_step, self.cfg.max_points)
        self.sample_step = s
        vv, uu = np.mgrid[s // 2 : h : s, s // 2 : w : s]
        self._u = uu.ravel().astype(float)
        self._v = vv.ravel().astype(float)
        self._flat = (vv.ravel() * w + uu.ravel()).astype(np.intp)
        self._x = (self._u - self._cx) / self._fx
        self._y = (self._v - self._cy) / self._fy
        b = float(self.cfg.border_px)
        self._grid_shape = vv.shape
        self._inside_cur = (self._u >= b) & (self._u <= w - 1 - b) & (self._v >= b) & (self._v <= h - 1 - b)
        # a fixed table of draws: the estimate is a pure function of its inputs (no random state)
        self._draws = np.random.default_rng(20261218).random((int(self.cfg.hypotheses), 4))
        self._subsets: dict[int, np.ndarray] = {}
        ref = np.asarray(self.cfg.reference_normal, float)
        self.reference_normal = _unit_normal(ref, ref)
        self._cos_cone = float(np.cos(np.deg2rad(self.cfg.normal_cone_deg)))
        self._prior_weight = float((self.cfg.flow_sigma_px / np.deg2rad(self.cfg.prior_sigma_deg)) ** 2)
        cs = self.cfg.climb_sigma
        self._climb_weight = 0.0 if cs is None else float((self.cfg.flow_sigma_px / cs) ** 2)
        self._measured_climb_weight = float((self.cfg.flow_sigma_px / self.cfg.measured_climb_sigma) ** 2)
        rs = self.cfg.attitude_rotation_sigma_deg
        self._rotation_weight = 0.0 if rs is None else float((self.cfg.flow_sigma_px / np.deg2rad(rs)) ** 2)

    def prior_rotation(self, R: Any) -> np.ndarray | None:
        """The attitude's rotation the fit takes (``estimate``'s ``prior_rotation``), re-orthonormalised; None where
        there is none: None given, a non-finite matrix (the attitude unknown), or ``attitude_rotation_sigma_deg``
        null (the attitude's rotation is not used). A matrix that is not 3x3 is a ``DataError``."""
        if R is None:
            return None
        M = np.asarray(R, float)
        if M.shape != (3, 3):
            raise DataError(f"A prior rotation must be a 3x3 matrix, got shape {M.shape}.")
        if not self._rotation_weight or not np.all(np.isfinite(M)):
            return None
        U, _, Vt = np.linalg.svd(M)
        return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt

    def first_candidate_row(self, prior_normal: np.ndarray | None = None) -> int | None:
        """The topmost pixel row of a sample that can be a ground candidate under ``prior_normal`` (below its
        horizon by ``horizon_margin``; ``estimate``'s rule before the flow is read), None where none can: the rows a
        flow must cover for the fit (the front-end's own ground flow, ``GroundConfig.flow``)."""
        _, ok = self._below_horizon(_unit_normal(prior_normal, self.reference_normal))
        if not ok.any():
            return None
        return int(self._v[ok].min())

    def _below_horizon(self, n0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``s = n0 . (x, y, 1)`` of every sample and which samples can be candidates before the flow is read:
        below the prior plane's horizon by ``horizon_margin`` and inside the current frame's border."""
        s0 = n0[0] * self._x + n0[1] * self._y + n0[2]
        return s0, (s0 > self.cfg.horizon_margin) & self._inside_cur

    # -- helpers ----------------------------------------------------------------------------
    def _score_subset(self, m: int) -> np.ndarray:
        """The indices of the ``score_points`` evenly spread candidates of ``m`` (cached: a frame's candidate count
        takes few values, and ``np.linspace`` costs more than the scoring's arithmetic on a slow core)."""
        sub = self._subsets.get(m)
        if sub is None:
            sub = np.linspace(0, m - 1, min(int(self.cfg.score_points), m)).astype(np.intp)
            if len(self._subsets) < 256:
                self._subsets[m] = sub
        return sub

    def _transfer_e2(self, H: np.ndarray, x, y, px, py) -> tuple[np.ndarray, np.ndarray]:
        """Squared transfer errors in pixels ``(N, m)`` of homographies ``(N, 3, 3)`` at the given samples, and
        where they are valid (finite, the point in front of the camera). One batched matrix product for the
        transferred points (half the time of the nine broadcast products it replaced; sums in BLAS's order)."""
        G = H @ np.array([x, y, np.ones_like(x)])  # (N, 3, m)
        g2 = G[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            ex = self._fx * (px - G[:, 0] / g2)
            ey = self._fy * (py - G[:, 1] / g2)
            e2 = ex * ex + ey * ey
        return e2, np.isfinite(e2) & (g2 > 0)

    def _transfer_cost(self, H: np.ndarray, x, y, px, py) -> np.ndarray:
        """MSAC cost ``sum min(e^2, T^2)`` of homographies ``(N, 3, 3)`` over the given samples."""
        e2, valid = self._transfer_e2(H, x, y, px, py)
        T2 = float(self.cfg.msac_threshold_px) ** 2
        return np.where(valid, np.minimum(e2, T2), T2).sum(axis=1)

    def _family_cost(self, R, v, n, ks, x, y, px, py) -> np.ndarray:
        """MSAC cost of the parallel planes ``R (I + k v n^T)`` for the factors ``ks``, plus the penalty for
        samples below each plane (they fall short of its parallax along the parallax direction)."""
        T = float(self.cfg.msac_threshold_px)
        s = n[0] * x + n[1] * y + n[2]
        g = R @ np.array([x, y, np.ones_like(x)])  # the rotation alone: points at infinity
        Rv = R @ v
        fx, fy = self._fx, self._fy
        ginf0, ginf1 = g[0] / g[2], g[1] / g[2]
        k = np.asarray(ks, float)[:, None]
        z = g[2] + k * (Rv[2] * s)
        p0 = (g[0] + k * (Rv[0] * s)) / z
        p1 = (g[1] + k * (Rv[1] * s)) / z
        e2 = (fx * (px - p0)) ** 2 + (fy * (py - p1)) ** 2
        d0, d1 = fx * (p0 - ginf0), fy * (p1 - ginf1)  # the plane's parallax, pixels
        m0, m1 = fx * (px - ginf0), fy * (py - ginf1)  # the measured one
        dl = np.sqrt(d0 * d0 + d1 * d1) + 1e-12
        short = dl - (m0 * d0 + m1 * d1) / dl
        cost = np.minimum(e2, T * T).sum(axis=1)
        if self.cfg.below_penalty > 0:
            cost += self.cfg.below_penalty * T * T * np.count_nonzero(short > T, axis=1)
        return cost

    def _residuals(self, R, v, n, x, y, px, py):
        s = n[0] * x + n[1] * y + n[2]
        Y0, Y1, Y2 = x + v[0] * s, y + v[1] * s, 1.0 + v[2] * s
        g0 = R[0, 0] * Y0 + R[0, 1] * Y1 + R[0, 2] * Y2
        g1 = R[1, 0] * Y0 + R[1, 1] * Y1 + R[1, 2] * Y2
        g2 = R[2, 0] * Y0 + R[2, 1] * Y1 + R[2, 2] * Y2
        iz = 1.0 / g2
        p0, p1 = g0 * iz, g1 * iz
        return s, iz, p0, p1, self._fx * (px - p0), self._fy * (py - p1)

    def _refine(self, R, v, n, n0, x, y, px, py, start_lo: bool = False, climb: float | None = None,
                R0: np.ndarray | None = None):
        """Tukey-IRLS Gauss-Newton on (rotation, v, normal) with the priors (module docstring, 4); ``R0``: the
        attitude's rotation (its prior), or None."""
        cfg = self.cfg
        fx, fy = self._fx, self._fy
        m = len(x)
        X = np.array([x, y, np.ones(m)])  # (3, m) homogeneous current points
        PQ = np.array([px, py])  # (2, m) the measured previous points
        F = np.array([[fx], [fy]])
        # the Jacobian (8, 2, m): its x rows then its y rows, so J.reshape(8, 2 m) is [Jx | Jy]; each block of
        # rows is written as the two image axes at once (half the numpy calls, the same arithmetic)
        J = np.empty((8, 2, m))
        J2 = J.reshape(8, 2 * m)
        r = np.empty((2, m))
        iters = int(cfg.irls_iterations)
        c_hi, c_lo = float(cfg.msac_threshold_px), float(cfg.tukey_px)
        if start_lo:  # a second pass from a converged fit: the final cut-off throughout, fewer iterations
            c_hi, iters = c_lo, max(1, iters // 2)
        lam = self._prior_weight
        lam_h = self._climb_weight if climb is None else self._measured_climb_weight
        lam_r = self._rotation_weight
        for it in range(iters):
            c = c_lo if iters == 1 else max(c_lo, c_hi * (c_lo / c_hi) ** (it / max(1, iters - 2)))
            s = n @ X
            Rv = R @ v
            g = (R + Rv[:, None] * n) @ X  # H x, H = R (I + v n^T)
            iz = 1.0 / g[2]
            P = g[:2] * iz  # (2, m) the predicted previous points p
            p0, p1 = P
            np.subtract(PQ, P, out=r)
            r *= F  # the transfer error in pixels
            e2 = r[0] * r[0] + r[1] * r[1]
            w = 1.0 - e2 * (1.0 / (c * c))
            np.maximum(w, 0.0, out=w)
            w *= w
            B = _tangent_basis(n)
            # rotation (left update, Exp(dw) R): the rotational flow of the predicted point p
            p01 = p0 * p1
            np.multiply(p01, -fx, out=J[0, 0])
            np.multiply(p1 * p1 + 1.0, -fy, out=J[0, 1])
            np.multiply(p0 * p0 + 1.0, fx, out=J[1, 0])
            np.multiply(p01, fy, out=J[1, 1])
            np.multiply(p1, -fx, out=J[2, 0])
            np.multiply(p0, fy, out=J[2, 1])
            # v and the normal: dg = R[:, k] s and (R v) (b_j . x), through the projection's Jacobian
            FI = F * iz  # (fx, fy) / z
            np.multiply(R[:2].T[:, :, None] - R[2][:, None, None] * P, FI * s, out=J[3:6])
            BX = B.T @ X
            np.multiply(BX[:, None, :], (Rv[:2, None] - P * Rv[2]) * FI, out=J[6:8])
            Jw = J2 * np.tile(w, 2)
            A = Jw @ J2.T
            gr = Jw @ r.ravel()
            A[6, 6] += lam
            A[7, 7] += lam
            gr[6:] += lam * (B.T @ n0)
            if lam_h:
                jh = np.zeros(8)  # d(n.v): the prior on the height change
                jh[3:6] = n
                jh[6:] = B.T @ v
                A += lam_h * (jh[:, None] * jh)
                gr -= lam_h * (float(n @ v) - (climb or 0.0)) * jh
            if R0 is not None:  # the attitude's rotation: the left update dw towards Log(R0 R^T)
                A[0, 0] += lam_r
                A[1, 1] += lam_r
                A[2, 2] += lam_r
                gr[:3] += lam_r * _log_so3(R0 @ R.T)
            A.flat[::9] += 1e-9
            d = solve_small(A, gr)
            if d is None or not math.isfinite(float(d.sum())):
                return None
            R = exp_so3(d[:3]) @ R
            v = v + d[3:6]
            n = n + B @ d[6:]
            n = n / math.sqrt(n @ n)
        return R, v, n

    # -- the estimate -------------------------------------------------------------------------
    def estimate(self, flow: np.ndarray, prior_normal: np.ndarray | None = None,
                 prior_motion: GroundMotion | None = None, climb: float | None = None,
                 prior_rotation: np.ndarray | None = None) -> GroundMotion:
        """The ground plane's motion from one backward flow (module docstring, eq. 1-2).

        Parameters
        ----------
        flow : ndarray, shape (h, w, 2)
            Backward flow in pixels of the working size: the current pixel q was at ``q - flow(q)``.
        prior_normal : array_like, shape (3,), optional
            The prior ground normal in the current camera frame, towards the ground (the gravity
            direction from the attitude, or the previous frame's normal); None: ``cfg.reference_normal``.
            It sets the horizon that selects the candidates and the Gaussian prior of the fit.
        prior_motion : GroundMotion, optional
            The previous frame's estimate, tried as a hypothesis (motion is smooth).
        climb : float, optional
            The measured height change ``h_{i-1} / h_i - 1`` (previous over current height, minus one:
            positive when the camera descends), the centre of the prior on ``n^T v``; None or NaN: 0.
        prior_rotation : array_like, shape (3, 3), optional
            The camera's rotation ``R`` into this frame from the autopilot's attitudes
            (``geometry.relative_camera_rotations``): a known hypothesis and the centre of the prior on the
            fit's rotation (``attitude_rotation_sigma_deg``); None, or a non-finite matrix: no such prior.

        Returns
        -------
        GroundMotion
            ``measured`` False (with ``reason``) when there is too little ground or no valid plane.

        Raises
        ------
        DataError
            A flow of another size, a prior normal that is not a finite nonzero 3-vector, or a prior rotation that
            is not a 3x3 matrix.
        """
        t0 = time.perf_counter()
        cfg = self.cfg
        w, h = self.size
        f = np.asarray(flow)
        if f.shape != (h, w, 2):
            raise DataError(f"A flow of shape {f.shape} does not match the ground estimate's {w}x{h} working size.")
        n0 = _unit_normal(prior_normal, self.reference_normal)
        climb0 = None if climb is None or not math.isfinite(float(climb)) else float(climb)
        R0 = self.prior_rotation(prior_rotation)
        fl = f.reshape(-1, 2)[self._flat].astype(float)
        pu = self._u - fl[:, 0]
        pv = self._v - fl[:, 1]
        b = float(cfg.border_px)
        s0, below = self._below_horizon(n0)
        with np.errstate(invalid="ignore"):
            cand = below & (pu >= b) & (pu <= w - 1 - b) & (pv >= b) & (pv <= h - 1 - b)
        m = int(cand.sum())

        def fail(reason: str, n_pts: int = m) -> GroundMotion:
            return not_measured(reason, n0, n_pts, (time.perf_counter() - t0) * 1e3)

        if m < cfg.min_points:
            return fail(f"only {m} flow samples lie on the prior ground plane (below its horizon), fewer than {cfg.min_points}.")
        x, y, sc = self._x[cand], self._y[cand], s0[cand]
        px = (pu[cand] - self._cx) / self._fx
        py = (pv[cand] - self._cy) / self._fy
        sub = self._score_subset(m)
        xs, ys, pxs, pys = x[sub], y[sub], px[sub], py[sub]

        # hypotheses with known parameters: the previous estimate and no motion
        known_R, known_v, known_n = [np.eye(3)], [np.zeros(3)], [n0]
        if prior_motion is not None and prior_motion.measured and prior_motion.t_over_h is not None:
            Rp = exp_so3(np.asarray(prior_motion.rotation, float))
            Hp = prior_motion.homography()
            n_p = np.asarray(prior_motion.normal, float)
            known_R.append(Rp)
            known_v.append(Rp.T @ (Hp - Rp) @ n_p)
            known_n.append(n_p)
        if R0 is not None:  # the attitude's rotation with the previous speed, and alone
            if len(known_R) > 1:
                known_R.append(R0)
                known_v.append(known_v[1])
                known_n.append(known_n[1])
            known_R.append(R0)
            known_v.append(np.zeros(3))
            known_n.append(n0)
        Hk = np.stack([Ri @ (np.eye(3) + np.outer(vi, ni)) for Ri, vi, ni in zip(known_R, known_v, known_n)])
        nk = len(Hk)

        # random minimal hypotheses, one sample from each quadrant of the candidates
        H = Hk
        if len(self._draws):
            xm, sm = _middle(x), _middle(sc)
            quads = [np.flatnonzero((x < xm) & (sc < sm)), np.flatnonzero((x >= xm) & (sc < sm)),
                     np.flatnonzero((x < xm) & (sc >= sm)), np.flatnonzero((x >= xm) & (sc >= sm))]
            if min(len(q) for q in quads) > 0:
                idx = np.stack([q[np.minimum((self._draws[:, j] * len(q)).astype(np.intp), len(q) - 1)]
                                for j, q in enumerate(quads)], axis=1)
                Hr, ok = _dlt4(x[idx], y[idx], px[idx], py[idx])
                H = np.concatenate([Hk, Hr[ok]])
        cost = self._transfer_cost(H, xs, ys, pxs, pys)  # all hypotheses scored at once
        jk = int(np.argmin(cost[:nk]))
        R, v, n = known_R[jk], known_v[jk], known_n[jk]
        top = nk + np.flatnonzero(cost[nk:] < cost[jk])
        top = top[np.argsort(cost[top])]
        wall = None  # the best-scoring hypothesis that is not the ground (its normal outside the cone)
        if len(top):
            nd, Hn = _plane_normals(H[top], n0)
            inside = nd @ n0 >= self._cos_cone  # a wall or a car's side is not the ground
            valid = np.flatnonzero(inside)
            if len(valid):
                j0 = valid[0]  # the lowest cost among the valid ones (sorted)
                R, v = _rotation_and_v(Hn[j0], nd[j0], xs[:16], ys[:16])
                n = nd[j0]
            off = np.flatnonzero(~inside)
            if len(off):
                wall = H[top[off[0]]]

        # the parallel planes: the road below a kerb or a pavement that the best hypothesis found
        if len(cfg.family) and float(v @ v) > 0:
            ks = [1.0] + list(cfg.family)
            fc = self._family_cost(R, v, n, ks, xs, ys, pxs, pys)
            v = v * ks[int(np.argmin(fc))]

        fit = self._refine(R, v, n, n0, x, y, px, py, climb=climb0, R0=R0)
        if fit is None:
            return fail("the ground-plane fit is degenerate (singular normal equations).")
        R, v, n = fit
        if cfg.erode > 0:
            # the inliers away from any outlier on the sample grid (DIS smears a car's or a kerb's flow over the
            # road beside it); refined again on those alone, from the first fit
            _, _, _, _, ex, ey = self._residuals(R, v, n, x, y, px, py)
            good = np.zeros(len(self._x), bool)
            good[np.flatnonzero(cand)[(ex * ex + ey * ey) < cfg.tukey_px ** 2]] = True
            core = _erode(good.reshape(self._grid_shape), int(cfg.erode)).ravel()[cand]
            if core.sum() >= cfg.min_inliers:
                fit2 = self._refine(R, v, n, n0, x[core], y[core], px[core], py[core], start_lo=True, climb=climb0, R0=R0)
                if fit2 is not None:
                    R, v, n = fit2
        _, _, _, _, ex, ey = self._residuals(R, v, n, x, y, px, py)
        e = np.hypot(ex, ey)
        inl = e < cfg.tukey_px
        n_in = int(inl.sum())
        share = n_in / m
        resid = _middle(e[inl]) / 1.1774 if n_in else float("nan")
        den = 1.0 + float(n @ v)
        t = R @ v / den if den > _DEGENERATE else None
        reason = ""
        if not (np.isfinite(R).all() and np.isfinite(v).all() and np.isfinite(n).all()):
            reason = "the ground-plane fit did not converge (non-finite parameters)."
        elif float(n @ n0) < self._cos_cone:
            reason = f"the fitted plane's normal is more than {cfg.normal_cone_deg:g} degrees from the prior normal (not the ground)."
        elif n_in < cfg.min_inliers or share < cfg.min_inlier_share:
            reason = (f"only {n_in} of {m} candidate samples ({share:.0%}) fit a ground plane (at least {cfg.min_inliers} and "
                      f"{cfg.min_inlier_share:.0%} needed).")
        elif t is None:
            reason = "the fitted plane passes (almost) through the previous camera centre (degenerate)."
        elif float(np.linalg.norm(t)) > cfg.max_t_over_h:
            reason = f"the fitted translation over height {np.linalg.norm(t):.2f} exceeds {cfg.max_t_over_h:g} per frame."
        if reason:
            return GroundMotion(measured=False, t_over_h=None, normal=n0.copy(), rotation=np.zeros(3), inlier_share=share,
                                residual=resid, n_points=m, n_inliers=n_in, confidence=0.0, reason=reason,
                                ms=(time.perf_counter() - t0) * 1e3)
        share_term = float(np.clip((share - cfg.min_inlier_share) / max(1e-9, 1.0 - cfg.min_inlier_share), 0.0, 1.0))
        overlap = wall_share = 0.0
        if wall is not None:
            e2w, valid = self._transfer_e2(wall[None], x, y, px, py)
            inw = valid[0] & (e2w[0] < cfg.tukey_px ** 2)
            overlap = float(np.count_nonzero(inw & inl)) / n_in
            wall_share = float(np.count_nonzero(inw)) / m
        wall_ahead = (cfg.wall_share_margin is not None and overlap >= cfg.wall_overlap_min
                      and wall_share >= share + cfg.wall_share_margin)
        conf = 0.0 if wall_ahead else share_term / (1.0 + (resid / cfg.confidence_residual_px) ** 2)
        return GroundMotion(measured=True, t_over_h=t, normal=n, rotation=_log_so3(R), inlier_share=share,
                            residual=resid, n_points=m, n_inliers=n_in, confidence=float(conf), reason="",
                            ms=(time.perf_counter() - t0) * 1e3, wall_overlap=overlap, wall_share=wall_share)


class StandstillDetector:
    """Standstill from the flow (module docstring): ``check(flow, ground=None) -> (still, median_px, p90_px)``.

    ``K``: intrinsics of the working size, ``size``: its ``(width, height)``. The statistics are the
    median and 90th percentile of the flow's length on a grid of samples every 4 pixels, after the
    rotation of the ground estimate (when it was measured) is removed from it exactly: what is left is
    the translation's parallax (plus noise)."""

    def __init__(self, K: np.ndarray, size: tuple[int, int], cfg: GroundConfig | None = None) -> None:
        self.cfg = cfg or GroundConfig()
        w, h = int(size[0]), int(size[1])
        self.size = (w, h)
        self.K = np.asarray(K, float)
        self._Kinv = np.linalg.inv(self.K)
        s = 4
        vv, uu = np.mgrid[s // 2 : h : s, s // 2 : w : s]
        self._flat = (vv.ravel() * w + uu.ravel()).astype(np.intp)
        self._q = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)]).astype(float)
        self._cos_rot = float(np.cos(np.deg2rad(self.cfg.standstill_rotation_deg)))

    def textured(self, frame: np.ndarray) -> np.ndarray | None:
        """The samples where ``frame`` (the current frame, gray, working size) has texture: a central-difference
        gradient of at least ``standstill_min_gradient`` grey levels; None (every sample) when under a fifth has."""
        w, h = self.size
        img = np.asarray(frame, np.int16)
        if img.shape != (h, w) or self.cfg.standstill_min_gradient <= 0:
            return None
        u = np.clip(self._q[0].astype(np.intp), 1, w - 2)
        v = np.clip(self._q[1].astype(np.intp), 1, h - 2)
        gx = img[v, u + 1] - img[v, u - 1]
        gy = img[v + 1, u] - img[v - 1, u]
        ok = np.maximum(np.abs(gx), np.abs(gy)) >= self.cfg.standstill_min_gradient
        return ok if ok.sum() >= 0.2 * ok.size else None

    def lengths(self, flow: np.ndarray, rotation: np.ndarray | None = None, frame: np.ndarray | None = None
                ) -> tuple[float, float]:
        """(median, 90th percentile) of the flow's length, pixels, with the flow of ``rotation`` (a rotation
        vector, the camera's R) removed first when given, over the textured samples of ``frame`` when given
        (``textured``)."""
        w, h = self.size
        f = np.asarray(flow)
        if f.shape != (h, w, 2):
            raise DataError(f"A flow of shape {f.shape} does not match the standstill detector's {w}x{h} working size.")
        g = f.reshape(-1, 2)[self._flat].astype(float)
        du, dv = g[:, 0], g[:, 1]
        if rotation is not None:
            # a pure rotation moves the current pixel q to K R K^-1 q in the previous frame
            p = (self.K @ exp_so3(np.asarray(rotation, float)) @ self._Kinv) @ self._q
            du = du - (self._q[0] - p[0] / p[2])
            dv = dv - (self._q[1] - p[1] / p[2])
        ln = np.hypot(du, dv)
        keep = None if frame is None else self.textured(frame)
        if keep is not None:
            ln = ln[keep]
        ln = ln[np.isfinite(ln)]
        if not len(ln):
            return float("inf"), float("inf")
        k50, k90 = (len(ln) - 1) // 2, int(0.9 * (len(ln) - 1))
        part = np.partition(ln, [k50, k90])
        return float(part[k50]), float(part[k90])

    def check(self, flow: np.ndarray, ground: GroundMotion | None = None, frame: np.ndarray | None = None
              ) -> tuple[bool, float, float]:
        """Whether the camera stood still (module docstring, "Standstill").

        Parameters
        ----------
        flow : ndarray, shape (h, w, 2)
            The frame's backward flow, pixels of the working size.
        ground : GroundMotion, optional
            The frame's ground estimate: its rotation is removed from the flow and its translation and
            rotation must be small; without one (or not measured) the raw flow decides.
        frame : ndarray, optional
            The current frame (gray uint8, working size): the statistics use its textured samples only.

        Returns
        -------
        still : bool
        median_px, p90_px : float
            The median and 90th percentile of the flow's length it was decided on, pixels.
        """
        cfg = self.cfg
        measured = ground is not None and ground.measured and ground.t_over_h is not None
        rot = np.asarray(ground.rotation, float) if measured else None
        med, p90 = self.lengths(flow, rot, frame)
        still = med < cfg.standstill_px and p90 < cfg.standstill_p90_px
        if still and measured:
            still = (float(np.linalg.norm(ground.t_over_h)) < cfg.standstill_t_over_h
                     and math.cos(float(np.linalg.norm(rot))) >= self._cos_rot)
        return bool(still), med, p90


@dataclass
class GroundTrack:
    """Frame-aligned ground-plane estimates of a sequence (row 0, with no previous frame, not measured)."""

    t_over_h: np.ndarray  #: (N, 3), NaN where not measured
    normal: np.ndarray  #: (N, 3)
    rotation: np.ndarray  #: (N, 3), zeros where not measured
    measured: np.ndarray  #: (N,) bool
    inlier_share: np.ndarray  #: (N,)
    residual: np.ndarray  #: (N,) pixels
    confidence: np.ndarray  #: (N,)
    standstill: np.ndarray  #: (N,) bool
    flow_median_px: np.ndarray  #: (N,) the standstill statistic: median flow length without the ground's rotation
    ms: np.ndarray  #: (N,) milliseconds of each ground estimate
    #: (N, 3) t / h_{i-1} carried through the scene where the ground is not trusted (``motion.carry``), NaN elsewhere
    carried: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.measured)


class GroundRecorder:
    """A :func:`sparsenav.motion.frontend.track_sequence` consumer that keeps every frame's ground
    estimate and standstill flag (``step_motion(i, step)``); ``result()`` gives a :class:`GroundTrack`."""

    def __init__(self, n: int) -> None:
        self.t_over_h = np.full((n, 3), np.nan)
        self.normal = np.full((n, 3), np.nan)
        self.rotation = np.zeros((n, 3))
        self.measured = np.zeros(n, bool)
        self.inlier_share = np.zeros(n)
        self.residual = np.full(n, np.nan)
        self.confidence = np.zeros(n)
        self.standstill = np.zeros(n, bool)
        self.flow_median_px = np.full(n, np.nan)
        self.ms = np.zeros(n)
        self.carried = np.full((n, 3), np.nan)

    def step_motion(self, i: int, step) -> None:
        self.standstill[i] = bool(step.standstill)
        c = getattr(step, "carried", None)
        if c is not None:
            self.carried[i] = c.t_over_h
        self.flow_median_px[i] = float(step.flow_median_px)
        g = step.ground
        if g is None:
            return
        self.normal[i] = g.normal
        self.inlier_share[i], self.residual[i], self.confidence[i], self.ms[i] = g.inlier_share, g.residual, g.confidence, g.ms
        if g.measured:
            self.measured[i] = True
            self.t_over_h[i] = g.t_over_h
            self.rotation[i] = g.rotation

    def result(self) -> GroundTrack:
        return GroundTrack(t_over_h=self.t_over_h, normal=self.normal, rotation=self.rotation, measured=self.measured,
                           inlier_share=self.inlier_share, residual=self.residual, confidence=self.confidence,
                           standstill=self.standstill, flow_median_px=self.flow_median_px, ms=self.ms, carried=self.carried)
