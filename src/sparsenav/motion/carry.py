"""Scale carried through the scene where the ground is not seen: depths triangulated while the ground
gives the metric motion, the next frames' translations from those depths.

**Why.** The ground-plane estimate (``sparsenav.motion.ground``) gives the translation over the camera
height only where the ground is in view and its flow tells it from everything else. A level camera 10-14 m
up in a street sees facades below the horizon; flying at a facade that fills the frame, the facade's flow is
explained by a ground plane within the flow's error (``GroundMotion.wall_overlap`` near 1) and the fit reads
the speed several times too fast. Holding the last speed there (the prior's old rule) loses whatever the
drone does meanwhile. Monocular odometry's answer is scale propagation: the scene's depths, triangulated
from a motion of known length, fix the length of the next motion, and so on (Nister, Naroditsky and
Bergen, "Visual odometry", CVPR 2004; the 3-D-to-2-D step of Scaramuzza and Fraundorfer's tutorial, IEEE
RAM 2011).

**Model** (the conventions of ``motion.ground``: camera x right, y down, z forward; frame i's motion
``X_{i-1} = R X_i + t``; the backward flow puts the current pixel q at ``p = q - flow(q)`` in the previous
frame). Depths are kept as inverse depths over the frame's own camera height, ``rho = h / Z``.

1. *Triangulation* at frame i, when its motion ``(R, t / h_{i-1})`` is known: for every sample q the depth
   ``Z`` along the current ray x (``x_z = 1``) solving ``Z R x + t = lambda x_p`` in least squares,
   ``Z = -((x_p x R x) . (x_p x t)) / |x_p x R x|^2``, kept where the parallax
   (the angle between the rays ``x_p`` and ``R x`` times the focal length) reaches ``carry_min_parallax_px``
   (near the focus of expansion a depth is noise), ``0 < Z`` and the previous ray within ``carry_tukey_px``
   of the epipolar plane of ``(R x, t)`` (what moved, or what DIS could not match: sky); then
   ``rho_i = h_i / Z`` with ``h_i / h_{i-1} = 1 - (R n)^T t / h_{i-1}`` (eq. 2 of ``motion.ground``; n the frame's ground normal) or the measured height change.
   Standing still (``StandstillDetector``) the kept depths stay as they are.
2. *Translation* at frame i+1 from the kept depths of frame i: every sample q' of frame i+1 whose previous
   position ``p' = q' - flow(q')`` falls between four kept depths gets the 3-D point ``X_i = x_{p'} / rho_i(p')``
   (rho the inverse depth over height, bilinear in the sample grid: exact on a plane), and ``t / h_i``
   solves ``a x (X_i - t) = 0`` for the current rays ``a = R x_{q'}`` (linear in t) by iteratively
   re-weighted least squares on the angle between ``a`` and ``X_i - t`` in pixels (the reprojection error
   to first order), Tukey weights shrinking to ``carry_tukey_px``, at most ``carry_max_points`` points; R is
   the frame's rotation, given. The result is in the ground estimate's unit, ``t / h_{i-1}`` of frame i+1.
3. *Which motion a frame's depths come from*: the ground estimate's where it is trusted outright (measured,
   its confidence at least ``carry_min_confidence`` and its wall overlap below ``carry_max_overlap``, or
   nothing could be carried), else the carried translation of step 2 (the chain goes on), else none (the
   chain breaks: no depths, nothing carried until the ground is trusted again). A confident fit that a wall
   explains as well (overlap from ``carry_max_overlap``) is trusted where the carried translation is within
   ``carry_agree`` of it (the scene's depths confirm it), but the chain goes on from the carried translation,
   not from the fit: flying at a facade from 14 m the fits drifted up a few per cent a frame to 1.7 times the
   truth, each confirmed by a chain triangulated from the one before (docs/decisions.md, "Scale carried
   through the scene"); only a fit trusted outright renews the chain's scale. A carried translation is
   reported only for frames whose ground is not trusted (``CarriedMotion``; ``MotionStep.carried``).

The scale drifts along a chain (each step re-triangulates from the last carried motion; from 14 m over a
field, where the parallax is 1-2 pixels, a chain lost 10-15 % a frame, the depths kept being those whose noise
enlarged their parallax): it bridges the stretches where the ground is lost or a wall is ahead, it does not
replace the ground. How the prior uses it: ``NavigationModel.ground_input``; measured on the flights:
docs/decisions.md, "Scale carried through the scene". Vectorised numpy, no per-pixel loop; about 0.2 ms a
frame for the depths and 0.5 ms for a carried translation at 320 x 97 on the development VM.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sparsenav.config.motion import GroundConfig
from sparsenav.errors import DataError
from sparsenav.geometry import cross_columns, solve_small
from sparsenav.motion.ground import check_intrinsics, exp_so3, grid_step

__all__ = ["CarriedMotion", "SceneDepthCarrier"]


@dataclass(frozen=True)
class CarriedMotion:
    """The translation of one frame from the depths carried from the previous frame (module docstring)."""

    t_over_h: np.ndarray  #: (3,) t / h_{i-1} in camera axes of frame i-1, the ground estimate's unit
    n_points: int  #: 3-D points the translation was solved from
    residual: float  #: median reprojection error of the inliers, pixels


def _norm(a: np.ndarray) -> np.ndarray:
    return np.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2])


class SceneDepthCarrier:
    """Depths of the scene kept from frame to frame, and the translation they give (module docstring).

    ``K``: intrinsics of the flow's working size; ``size``: its ``(width, height)``. Per frame
    ``step(flow, rotation, ground_t_over_h, confident, normal, climb, ambiguous)`` returns a :class:`CarriedMotion`
    or None.
    """

    def __init__(self, K: np.ndarray, size: tuple[int, int], cfg: GroundConfig | None = None) -> None:
        self.cfg = cfg or GroundConfig()
        K = check_intrinsics(K, "The depth carrier")
        w, h = int(size[0]), int(size[1])
        self.K, self.size = K, (w, h)
        self._fx, self._fy, self._cx, self._cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        s = grid_step(self.size, self.cfg.carry_step, self.cfg.max_points)
        self.step_px = s
        self._off = s // 2
        vv, uu = np.mgrid[self._off : h : s, self._off : w : s]
        self._shape = vv.shape
        self._flat = (vv.ravel() * w + uu.ravel()).astype(np.intp)
        self._u = uu.ravel().astype(float)
        self._v = vv.ravel().astype(float)
        self._x = np.stack([(self._u - self._cx) / self._fx, (self._v - self._cy) / self._fy, np.ones(self._u.size)])
        self.reset()

    def reset(self) -> None:
        """Forget the kept depths (a new stream)."""
        self._depth: np.ndarray | None = None  # (rows, cols) h / Z of the last frame's samples, NaN where not kept

    @property
    def has_depths(self) -> bool:
        return self._depth is not None

    # -- step 2 -------------------------------------------------------------------------------
    def _points(self, pu: np.ndarray, pv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """3-D points in the previous frame (units of its height) at previous pixels (pu, pv), bilinear in the
        kept depths; and which samples have one (all four neighbours kept)."""
        D = self._depth  # inverse depth: linear in the image on a plane, so the bilinear blend is exact there
        r, c = self._shape
        gu = (pu - self._off) / self.step_px
        gv = (pv - self._off) / self.step_px
        ok = np.isfinite(gu) & np.isfinite(gv) & (gu >= 0) & (gv >= 0) & (gu <= c - 1) & (gv <= r - 1)
        gu, gv = gu[ok], gv[ok]
        c0 = np.minimum(gu.astype(np.intp), c - 2 if c > 1 else 0)
        r0 = np.minimum(gv.astype(np.intp), r - 2 if r > 1 else 0)
        c1, r1 = np.minimum(c0 + 1, c - 1), np.minimum(r0 + 1, r - 1)
        a, b = gu - c0, gv - r0
        d = ((1 - a) * (1 - b) * D[r0, c0] + a * (1 - b) * D[r0, c1] + (1 - a) * b * D[r1, c0] + a * b * D[r1, c1])
        good = np.isfinite(d) & (d > 0)
        idx = np.flatnonzero(ok)[good]
        d = d[good]
        xp = np.array([(pu[idx] - self._cx) / self._fx, (pv[idx] - self._cy) / self._fy, np.ones(len(idx))])
        have = np.zeros(len(pu), bool)
        have[idx] = True
        return xp / d, have

    def _translation(self, X: np.ndarray, q: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, float, int] | None:
        """``t`` from 3-D points ``X`` (3, m) of the previous frame seen at the current pixels ``q`` (2, m): each
        point's current ray ``a = R x_q`` must pass through ``X - t``, ``a x (X - t) = 0``, linear in t; solved by
        iteratively re-weighted least squares on the angle between ``a`` and ``X - t`` in pixels (the reprojection
        error to first order), Tukey weights shrinking from 8 to ``carry_tukey_px`` (no start needed)."""
        cfg = self.cfg
        f = 0.5 * (self._fx + self._fy)
        xq = np.array([(q[0] - self._cx) / self._fx, (q[1] - self._cy) / self._fy, np.ones(q.shape[1])])
        a = R @ xq
        a /= _norm(a)
        c_lo = float(cfg.carry_tukey_px)
        iters = int(cfg.carry_iterations)
        w = 1.0 / np.maximum(X[0] * X[0] + X[1] * X[1] + X[2] * X[2], 1e-12)
        t = np.zeros(3)
        for it in range(iters + 1):
            # A = sum w (I - a a^T), b = sum w (X - a (a . X)): the normal equations of |a x (X - t)|^2
            aw = a * w
            A = np.eye(3) * w.sum() - aw @ a.T
            b = X @ w - aw @ (a[0] * X[0] + a[1] * X[1] + a[2] * X[2])
            t = solve_small(A + 1e-12 * np.eye(3), b)
            if t is None or not np.isfinite(t).all():
                return None
            d = X - t[:, None]
            dn = _norm(d)
            e = f * _norm(cross_columns(a, d)) / np.maximum(dn, 1e-12)
            e[a[0] * d[0] + a[1] * d[1] + a[2] * d[2] <= 0] = np.inf  # behind the camera
            c = c_lo if it >= iters - 1 else max(c_lo, 8.0 * (c_lo / 8.0) ** (it / max(1, iters - 1)))
            w = np.maximum(1.0 - (e / c) ** 2, 0.0) ** 2 / np.maximum(dn * dn, 1e-12)
            if np.count_nonzero(w) < cfg.carry_min_points:
                return None
        inl = e < c_lo
        n_in = int(inl.sum())
        if n_in < cfg.carry_min_points:
            return None
        return t, float(np.median(e[inl])), n_in

    # -- step 1 -------------------------------------------------------------------------------
    def _triangulate(self, xp: np.ndarray, R: np.ndarray, t: np.ndarray, scale: float) -> np.ndarray:
        """Inverse depths ``h / Z`` ``(rows, cols)`` of the current samples, h the current height (NaN where not kept)."""
        Rx = R @ self._x
        a = cross_columns(xp, Rx)  # x_p x R x
        b = cross_columns(xp, t)  # x_p x t
        aa = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
        nxp = _norm(xp)
        # a static point's previous ray lies in the epipolar plane of (R x, t): its distance from that plane, in
        # pixels, rejects what moved, what DIS could not match (sky, untextured ground) and wrong motions
        nrm = cross_columns(t, Rx)  # the epipolar plane's normal, t x R x
        with np.errstate(divide="ignore", invalid="ignore"):
            Z = -(a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) / aa
            # the parallax in pixels: the angle between the rays (x_p, R x) times the focal length
            par = np.sqrt(aa) / (nxp * _norm(Rx)) * self._fx
            epi = np.abs(nrm[0] * xp[0] + nrm[1] * xp[1] + nrm[2] * xp[2]) / (_norm(nrm) * nxp) * self._fx
        keep = np.isfinite(Z) & (Z > 0) & (par >= self.cfg.carry_min_parallax_px) & (epi < self.cfg.carry_tukey_px)
        with np.errstate(divide="ignore", invalid="ignore"):
            rho = np.where(keep, 1.0 / (Z * scale), np.nan)  # inverse depth over height, h / Z
        return rho.reshape(self._shape)

    def step(self, flow: np.ndarray, rotation: np.ndarray | None, ground_t_over_h: np.ndarray | None, confident: bool,
             normal: np.ndarray, climb: float | None = None, ambiguous: bool = False) -> CarriedMotion | None:
        """One frame (module docstring): the carried translation where the ground is not trusted and depths are
        kept, then this frame's depths from the trusted or the carried motion.

        ``flow``: the frame's backward flow ``(h, w, 2)``, pixels; ``rotation``: its rotation vector (the ground
        estimate's, or another measurement), None when unknown; ``ground_t_over_h``: the ground estimate's
        ``t / h_{i-1}``; ``confident``: it is measured with enough confidence; ``ambiguous``: a wall explains its
        inliers as well (``GroundMotion.wall_overlap``), so it is trusted only where the carried translation
        agrees with it within ``carry_agree`` (or nothing can be carried); ``normal``: the frame's ground normal
        in camera axes (for the height ratio); ``climb``: the measured ``h_{i-1} / h_i - 1``, or None."""
        w, h = self.size
        f = np.asarray(flow)
        if f.shape != (h, w, 2):
            raise DataError(f"A flow of shape {f.shape} does not match the depth carrier's {w}x{h} working size.")
        if rotation is None or not np.isfinite(rotation).all():
            self._depth = None
            return None
        R = exp_so3(np.asarray(rotation, float))
        fl = f.reshape(-1, 2)[self._flat].astype(float)
        pu, pv = self._u - fl[:, 0], self._v - fl[:, 1]
        carried = None
        g = None if ground_t_over_h is None else np.asarray(ground_t_over_h, float)
        confident = bool(confident and g is not None and np.isfinite(g).all())
        if not (confident and not ambiguous) and self._depth is not None:
            X, have = self._points(pu, pv)
            if int(have.sum()) >= self.cfg.carry_min_points:
                idx = np.flatnonzero(have)
                if len(idx) > self.cfg.carry_max_points:  # evenly thinned: the solve's cost, not its accuracy
                    keep = np.linspace(0, len(idx) - 1, int(self.cfg.carry_max_points)).astype(np.intp)
                    idx, X = idx[keep], X[:, keep]
                sol = self._translation(X, np.array([self._u[idx], self._v[idx]]), R)
                if sol is not None:
                    carried = CarriedMotion(t_over_h=sol[0], n_points=sol[2], residual=sol[1])
        # the translation the depths are triangulated from: the carried one wherever there is one (an ambiguous fit
        # that the scene's depths confirm is trusted, nothing carried is reported, but the chain keeps its own scale:
        # a fit that drifts slowly would otherwise confirm itself frame after frame), else the trusted ground's
        t = g if confident else None
        if carried is not None:
            t = carried.t_over_h
            if confident and float(np.linalg.norm(g - t)) <= self.cfg.carry_agree * float(np.linalg.norm(t)):
                carried = None
        if t is None or not np.isfinite(t).all() or float(np.linalg.norm(t)) < 1e-6:
            self._depth = None  # the chain breaks (no motion of known length, or none at all: no parallax)
            return carried
        if climb is not None and math.isfinite(float(climb)) and climb > -1.0:
            ratio = 1.0 / (1.0 + float(climb))  # h_i / h_{i-1}
        else:
            n = np.asarray(normal, float)
            ratio = 1.0 - float((R @ n) @ t)
        if not (ratio > 0.2):
            self._depth = None
            return carried
        xp = np.array([(pu - self._cx) / self._fx, (pv - self._cy) / self._fy, np.ones(len(pu))])
        self._depth = self._triangulate(xp, R, t, 1.0 / ratio)
        return carried
