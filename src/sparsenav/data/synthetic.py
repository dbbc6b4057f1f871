"""Built-in synthetic flights: a camera flying a street or a field of textured planes, exact ground truth.

``SyntheticFlight`` combines a **flight** (``flight="street"``: a level camera at a constant
height; ``flight="drone"``: a multirotor that climbs, descends, hovers, speeds up and slows
down, pitching and rolling with its acceleration; ``data.synthetic_flight``) with a **scene**
(``scene="street"``: a textured ground between facade walls; ``scene="field"``: open ground
with sparse boxes, fences, trees and huts; ``data.synthetic_scene``). The street flight flies
the street and the drone the field unless ``scene`` says otherwise; every combination works.

**The classic flight.** ``SyntheticFlight()`` with the street flight, the street scene, a level
camera at ``camera_height`` 1.6 m and no ``altitude`` is the version-1 flight: its frames, poses,
motions, ``cache_key`` and ``name`` are bit for bit those of version 1 (tests keep a hash). Its
renderer is version 1's (no mipmaps, fog on z-depth, sky gradient by image row).

**Frames and ground truth.**

- World: gravity-aligned, camera-style axes (x right, y down, z forward of the start heading),
  origin at the first camera. The flat ground is the plane ``y = ground_y`` (= ``heights[0]``).
- ``poses[i]``: camera-to-world pose of the (possibly tilted) camera, exact. The first pose is
  the identity only for a level camera; a drone's first pose carries its attitude and the
  camera tilt. (``select`` re-bases a view's poses on its first pose, as for every sequence;
  ``world_poses`` and ``level_poses`` keep the gravity-aligned world.)
- ``attitudes[i]``: the body's (roll, pitch, yaw) in radians as an autopilot reports it
  (aerospace Z-Y-X, FRD body in the local frame x forward / y right / z down of the start
  heading; yaw relative to the flight's start heading, also in a view). For the street
  flight roll and pitch are zero and the yaw is its heading.
- ``camera_tilt``: the camera's downward tilt from body x (radians; ``camera_tilt_deg``). The
  camera sits at the body's centre, so ``poses[i][:3, :3] = C euler_zyx(attitudes[i])
  camera_from_body(tilt)^T`` with ``C = geometry.CAMERA_FROM_FRD`` (local -> world axes).
- ``heights[i]``: camera above the ground, metres, exact: ``ground_y - poses[i][1, 3]``, the
  vertical distance to the flat ground, as a downward rangefinder on a level body would read
  it. ``height_source`` says so.
- ``motions``: the planned planar motions ``(dx, dz, yaw)`` of the **level frames** (row 0 NaN),
  ``vertical_steps``: their steps along gravity (metres, positive down, row 0 NaN). They equal
  ``geometry.level_motions(poses, level_from_camera(attitudes, camera_tilt))`` to rounding; for
  a level camera ``motions`` is ``motions_from_poses(poses)``.
- ``turns`` (``TurnSpec``), ``hovers`` (drone: ``(start, stop)`` motion rows of hovers); frame
  numbers of the whole flight, also in a view.
- ``ground_y``: world y of the ground plane (of the whole flight; not re-based in a view).

**Altitude.** ``altitude`` is the street flight's constant camera height (it overrides
``camera_height``) and the drone's take-off height (the start of its height profile; the
profile then climbs and descends within ``altitude_range``; None: drawn in the range). With a
higher camera the scene scales with the highest camera height ``h`` (``h_ref``): street walls
rise by ``h - 1.6`` m, and the fog distances (defaults 25 m and 60 m) scale by
``max(1, h / 1.6)``; the mipmapped ground keeps its texture at any height instead of aliasing.

**Rendering** (``frame(i)`` renders on demand, nothing of full length is stored; ``render(pose)``
renders any camera-to-world pose). Each plane carries a procedural texture at ``ppm`` texture
pixels per metre; its texture-to-image homography is ``H = K [R e1/ppm | R e2/ppm | R o' + t]``
(world-to-camera ``R, t``; plane origin ``o'`` of texture pixel (0, 0), in-plane axes ``e1,
e2``), the plane-induced homography ``K (R - t n^T / d) K^-1`` of the pinhole model with the
texture as the reference view. Planes are warped with ``cv2.warpPerspective`` (bilinear,
``BORDER_WRAP`` tiles the texture) and composited by depth: the z-depth of a plane along the
ray of pixel ``(u, v)`` is ``z = (n.p) / (n.r(u, v))``, ``r = K^-1 [u, v, 1]``, analytic for the
whole image; the nearest plane in front of the camera whose (shaped) rectangle contains the
hit point wins. A little seeded sensor noise (``noise``, grey levels) is added to every frame.
Except for the classic flight (``mipmap=None`` means: off only there):

- *Mipmaps.* Each texture has a pyramid of 2x2-averaged levels (``cv2.INTER_AREA``, periodic,
  down to 4x4 pixels). The level of a pixel is ``log2`` of the texture pixels per image pixel,
  between the footprint's area scale ``ppm d / (f |n.r|^1.5)`` and its longest axis (their
  geometric mean: ``+ 0.25 log2(|r| / |n.r|)``; ``d`` the plane's distance, ``f`` the focal
  length): sharper than the longest axis (which blurs the far ground), less aliased than the
  area. Two levels are blended trilinearly, each warped only over the rows (in chunks of 48
  rows) and columns that use it. A finite plane whose corners' levels span at most 1.5 takes
  one level for the whole plane, still blended between its two mip levels, and one under 600
  pixels the nearer level alone. An infinite plane's texture origin is moved by whole tiles
  next to the camera (the same image; small coordinates for warpPerspective's fixed point),
  and every warp samples a copy of its level tiled to fit the warp's source box
  (``_MipTexture``: warpPerspective is about 7 times slower outside its source array).
- Layers (``TextureLayer``, the field's detail) are added around their mean; shaped planes
  (gables, trees) are masked in plane coordinates.
- Fog on the distance along the ray (``fog_start`` to ``fog_end``; pixels entirely in the fog
  are not textured) towards a sky whose brightness follows the ray's elevation (205 from 24
  degrees above the horizon, 187.5 at it, 170 below), so a tilted or rolled camera sees a
  level horizon.
- Planes are culled by their corners against the view frustum in one vectorised pass.
- The sensor noise is the standard normal quantile of 12 random bits per pixel (a third of the
  time of ``standard_normal``; version 1 keeps ``standard_normal``).

Render time, 320 x 240, one thread, the 2-core development VM (contended by other work; each
frame timed five times, the fastest kept, mean over 50 frames): the classic flight 7.8 ms a
frame, the street at 10 m 7.3, the street flight over the field 8.8, the drone over the field
8.0 (tilted 20 degrees: 9.1), the drone in the street 9.0. Instructions a frame (callgrind):
45.8 M classic, 37.9 M street at 10 m, 51.9 M street over the field, 52.6 M drone over the
field tilted, 48.0 M drone in the street.

Decisions (not fixed by the paper or DESIGN.md):

- ``speed`` is in metres per *frame* (KITTI moves ~0.7 m/frame); ``rate_hz`` sets the
  timestamps and, for the drone, converts the accelerations and climb rates (per second) into
  frames.
- Focal length ``focal * width`` (default 0.75, about 67 deg horizontal field of view),
  principal point at the image centre ``((w-1)/2, (h-1)/2)``, no distortion.
- Scenes never put a wall or an object on the path (``clearance``).
"""

from __future__ import annotations

import hashlib
import json
import math

import cv2
import numpy as np
from scipy.special import ndtri

from sparsenav.data.base import CameraModel, Sequence
from sparsenav.data.synthetic_flight import TurnSpec, plan_drone, plan_street
from sparsenav.data.synthetic_scene import TexturedPlane, TextureLayer, field_scene, shape_mask, street_scene
from sparsenav.errors import UsageError
from sparsenav.geometry import integrate_motions, inv_se3, level_from_camera

__all__ = ["SyntheticFlight", "TexturedPlane", "TextureLayer", "TurnSpec", "FLIGHTS", "SCENES"]

_SCENE_VERSION = 1
#: version of the flights, scenes and renderer other than the classic flight (its parameters say so)
_VERSION = 2
FLIGHTS = ("street", "drone")
SCENES = ("street", "field")
_DEFAULT_SCENE = {"street": "street", "drone": "field"}
_CLASSIC_HEIGHT = 1.6
#: rows of a chunk of the mipmapped sampling
_STRIP = 48
#: pixels of a plane's box below which it is drawn from its nearer mip level alone
_TINY = 600
#: standard normal quantiles of 4096 equiprobable bins (the version-2 renderer's sensor noise)
_NORMAL_LUT = ndtri((np.arange(4096) + 0.5) / 4096).astype(np.float32)


class _MipTexture:
    """Mip levels of a texture (2x2 means, ``cv2.INTER_AREA``, periodic) down to 4x4 pixels, which
    levels are flat (standard deviation below 0.5 grey levels: drawn as their mean, without a warp),
    and tiled copies of the levels.

    ``warpPerspective`` with ``BORDER_WRAP`` is about 7 times slower where it samples outside the
    source array; so ``warp`` shifts the homography by whole tiles to put the source box of the
    pixels it draws inside a copy of the level tiled to at least its size plus 512 pixels, and wraps
    only when that box is larger or the pixels reach the plane's horizon. Same image.
    """

    def __init__(self, tex: np.ndarray) -> None:
        levels = [tex]
        while min(levels[-1].shape) >= 8 and all(s % 2 == 0 for s in levels[-1].shape):
            a = levels[-1]
            levels.append(cv2.resize(a, (a.shape[1] // 2, a.shape[0] // 2), interpolation=cv2.INTER_AREA))
        self.levels = levels
        self.flat = [float(a.mean()) if a.std() < 0.5 else None for a in levels]
        self._tiled: dict[int, np.ndarray] = {}

    def tiled(self, lev: int) -> np.ndarray:
        t = self._tiled.get(lev)
        if t is None:
            a = self.levels[lev]
            reps = [max(2, -(-(n + 512) // n)) for n in a.shape]
            t = self._tiled[lev] = np.tile(a, reps)
        return t

    def warp(self, lev: int, H: np.ndarray, Hinv: np.ndarray, x0: int, y0: int, ra: int, rb: int, ca: int,
             cb: int) -> np.ndarray | float:
        """Level ``lev`` (``H``: the homography of level 0, ``Hinv`` its inverse) on image rows
        ``y0 + ra..rb``, columns ``x0 + ca..cb``; a flat level is its mean."""
        if self.flat[lev] is not None:
            return np.float32(self.flat[lev])
        k = 2.0**lev
        c = 0.5 * (k - 1.0)
        ox, oy = x0 + ca, y0 + ra
        w, h = int(cb - ca), int(rb - ra)
        # level texels -> pixels of the box: shift(-ox, -oy) @ H @ S_l, S_l = [[k, 0, c], [0, k, c], [0, 0, 1]]
        Hl = H.copy()
        Hl[0] -= ox * H[2]
        Hl[1] -= oy * H[2]
        Hl[:, 2] += c * (Hl[:, 0] + Hl[:, 1])
        Hl[:, :2] *= k
        # the source box: the box's corners through Hinv (level 0), to level texels
        q = Hinv @ np.array([[ox, ox + w - 1.0, ox, ox + w - 1.0], [oy, oy, oy + h - 1.0, oy + h - 1.0], [1.0] * 4])
        level = self.levels[lev]
        if q[2].min() > 0:
            cx, cy = (q[0] / q[2] - c) / k, (q[1] / q[2] - c) / k
            th, tw = level.shape
            sx, sy = math.floor((cx.min() - 1.0) / tw) * tw, math.floor((cy.min() - 1.0) / th) * th
            tiled = self.tiled(lev)
            if cx.max() - sx + 2.0 < tiled.shape[1] and cy.max() - sy + 2.0 < tiled.shape[0]:
                Hl[:, 2] += sx * Hl[:, 0] + sy * Hl[:, 1]
                level = tiled
        return cv2.warpPerspective(level, Hl, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


class SyntheticFlight(Sequence):
    """Synthetic monocular flight with exact ground truth (see module docstring).

    Parameters
    ----------
    length, seed, width, height, rate_hz
        Frames, seed (deterministic for a seed and the parameters), frame size in pixels, frame
        rate (timestamps ``i / rate_hz``).
    speed
        Mean forward step, metres per frame; None: 0.7 for the street flight, 0.5 for the drone
        (whose cruise legs draw 0.6-1.3 times it).
    flight : {"street", "drone"}
        The street flight (level, constant height) or the multirotor's (``data.synthetic_flight``).
    scene : {"street", "field"} or None
        None: the street for the street flight, the field for the drone.
    altitude : float or None
        Metres above the ground: the street flight's constant camera height (overrides
        ``camera_height``), the drone's take-off height (None: drawn in ``altitude_range``).
    camera_tilt_deg
        Downward tilt of the camera from the body's forward axis, degrees (both flights).
    focal, camera_height, drift, speed_variation, turn_slowdown, noise, ppm, clearance
        As in version 1 (``camera_height``: the street flight's height when ``altitude`` is None).
    street_half_width
        Metres from the street's axis to its walls; None: 5 times ``sqrt(max(1, h_ref / 1.6))``.
    straight_frames
        Frames of a straight run; None: (12, 30) for the street flight, (25, 50) for the drone.
    turn45_frames, turn90_frames
        Frames of a 45 / 90 degree turn.
    fog_start, fog_end
        Metres; None: 25 and 60 times ``max(1, h_ref / 1.6)``, ``h_ref`` the highest camera height
        (the street's height, or the top of the drone's range).
    altitude_range
        The drone's heights (metres of the camera above the ground), default 2 to 15.
    hover_frames
        Frames of a drone hover (one at the start, one in every block of four turns).
    max_tilt_deg
        The drone's roll and pitch limit (soft), degrees.
    max_accel, lateral_accel, max_climb_rate
        The drone's forward acceleration limit and turn's centripetal acceleration (m/s^2), and
        its peak vertical speed (m/s).
    mipmap : bool or None
        The version-2 renderer (mipmaps, layers, shapes; module docstring); None: off for the classic
        flight only. False renders with version 1's renderer, which draws no texture layers (the
        field's detail) and no shapes (trees and gables as rectangles): for comparisons only.
    """

    def __init__(
        self,
        length: int = 300,
        seed: int = 0,
        width: int = 320,
        height: int = 240,
        rate_hz: float = 10.0,
        speed: float | None = None,
        *,
        flight: str = "street",
        scene: str | None = None,
        altitude: float | None = None,
        camera_tilt_deg: float = 0.0,
        focal: float = 0.75,
        camera_height: float = 1.6,
        street_half_width: float | None = None,
        drift: float = 0.03,
        speed_variation: float = 0.2,
        turn_slowdown: float = 0.25,
        straight_frames: tuple[int, int] | None = None,
        turn45_frames: tuple[int, int] = (8, 12),
        turn90_frames: tuple[int, int] = (12, 18),
        noise: float = 1.0,
        ppm: float = 40.0,
        fog_start: float | None = None,
        fog_end: float | None = None,
        clearance: float = 1.0,
        altitude_range: tuple[float, float] = (2.0, 15.0),
        hover_frames: tuple[int, int] = (12, 30),
        max_tilt_deg: float = 20.0,
        max_accel: float = 3.0,
        lateral_accel: float = 3.0,
        max_climb_rate: float = 2.0,
        mipmap: bool | None = None,
    ) -> None:
        super().__init__()
        if length < 2:
            raise UsageError(f"A synthetic flight needs at least 2 frames, got {length}.")
        if width < 16 or height < 16:
            raise UsageError(f"Synthetic frames must be at least 16x16 pixels, got {width}x{height}.")
        if speed is None:
            speed = 0.5 if flight == "drone" else 0.7
        if not (rate_hz > 0 and speed > 0 and focal > 0):
            raise UsageError("Synthetic flight rate_hz, speed and focal must be positive.")
        if flight not in FLIGHTS:
            raise UsageError(f"Unknown synthetic flight {flight!r}: use one of {', '.join(FLIGHTS)}.")
        scene = _DEFAULT_SCENE[flight] if scene is None else scene
        if scene not in SCENES:
            raise UsageError(f"Unknown synthetic scene {scene!r}: use one of {', '.join(SCENES)}.")
        if altitude is not None and not altitude > 0:
            raise UsageError(f"The synthetic flight's altitude must be positive metres, got {altitude}.")
        if not camera_height > 0:
            raise UsageError(f"The synthetic camera height must be positive metres, got {camera_height}.")
        if not -90.0 < camera_tilt_deg < 90.0:
            raise UsageError(f"The camera tilt must be within -90..90 degrees, got {camera_tilt_deg}.")
        lo_alt, hi_alt = (float(v) for v in altitude_range)
        if not 0 < lo_alt <= hi_alt:
            raise UsageError(f"The drone's altitude range must be 0 < lo <= hi metres, got {lo_alt}..{hi_alt}.")
        if straight_frames is None:
            straight_frames = (25, 50) if flight == "drone" else (12, 30)
        for name, (lo, hi) in (("straight_frames", straight_frames), ("turn45_frames", turn45_frames),
                               ("turn90_frames", turn90_frames), ("hover_frames", hover_frames)):
            if not 1 <= lo <= hi:
                raise UsageError(f"Synthetic flight {name} must be a range lo..hi with 1 <= lo <= hi, got {lo}..{hi}.")
        if not (max_tilt_deg > 0 and max_accel > 0 and lateral_accel > 0 and max_climb_rate > 0):
            raise UsageError("The drone's max_tilt_deg, max_accel, lateral_accel and max_climb_rate must be positive.")
        street_h = float(altitude) if (altitude is not None and flight == "street") else float(camera_height)
        classic = flight == "street" and scene == "street" and street_h == _CLASSIC_HEIGHT and camera_tilt_deg == 0.0
        h_ref = street_h if flight == "street" else max(hi_alt, float(altitude or 0.0))
        scale = max(1.0, h_ref / _CLASSIC_HEIGHT)
        if street_half_width is None:
            street_half_width = 5.0 * float(np.sqrt(scale))
        fog_start = 25.0 * scale if fog_start is None else float(fog_start)
        fog_end = 60.0 * scale if fog_end is None else float(fog_end)
        if not 0 < fog_start < fog_end:
            raise UsageError(f"Synthetic fog needs 0 < fog_start < fog_end, got {fog_start} and {fog_end}.")
        self.length = int(length)
        self.seed = int(seed)
        self.width, self.height = int(width), int(height)
        self.flight, self.scene = flight, scene
        self.classic = classic and not mipmap
        self.params = dict(
            rate_hz=float(rate_hz), speed=float(speed), focal=float(focal), camera_height=street_h,
            street_half_width=float(street_half_width), drift=float(drift), speed_variation=float(speed_variation),
            turn_slowdown=float(turn_slowdown), straight_frames=list(straight_frames),
            turn45_frames=list(turn45_frames), turn90_frames=list(turn90_frames), noise=float(noise),
            ppm=float(ppm), fog_start=fog_start, fog_end=fog_end, clearance=float(clearance),
            version=_SCENE_VERSION,
        )
        if not classic:  # the classic flight keeps version 1's parameters (and cache key)
            self.params.update(flight=flight, scene=scene, camera_tilt_deg=float(camera_tilt_deg),
                               mipmap=bool(True if mipmap is None else mipmap), version=_VERSION)
            if flight == "drone":
                self.params.update(altitude=None if altitude is None else float(altitude),
                                   altitude_range=[lo_alt, hi_alt], hover_frames=list(hover_frames),
                                   max_tilt_deg=float(max_tilt_deg), max_accel=float(max_accel),
                                   lateral_accel=float(lateral_accel), max_climb_rate=float(max_climb_rate))
        elif mipmap:
            self.params.update(mipmap=True, version=_VERSION)
        self._mip = bool(self.params.get("mipmap", False))
        phash = hashlib.sha1(json.dumps(self.params, sort_keys=True).encode()).hexdigest()[:12]
        self.cache_key = f"synthetic:{self.seed}:{self.length}:{self.width}x{self.height}:{phash}"
        tags = _tags(flight, scene, altitude, camera_tilt_deg)
        self.name = f"synthetic(seed={self.seed},n={self.length}{''.join(',' + t for t in tags)})"

        f = focal * width
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        self.camera = CameraModel(K=K, width=self.width, height=self.height)
        self.timestamps = np.arange(self.length, dtype=float) / rate_hz
        self.camera_tilt = float(np.deg2rad(camera_tilt_deg))

        n = self.length
        if flight == "street":
            self._motions, self.turns = plan_street(np.random.default_rng([self.seed, 1]), n, self.params)
            self.hovers: list[tuple[int, int]] = []
            level = integrate_motions(self._motions)
            self._vsteps = np.where(np.arange(n) == 0, np.nan, 0.0)
            self.heights = np.full(n, street_h)
            self.attitudes = np.zeros((n, 3))  # a level body: no roll or pitch; its heading, as a compass reads it
            self.attitudes[:, 2] = np.angle(np.exp(1j * np.cumsum(np.nan_to_num(self._motions[:, 2]))))
        else:
            plan = plan_drone(np.random.default_rng([self.seed, 4]), n, {
                **self.params, "altitude": None if altitude is None else float(altitude),
                "altitude_range": (lo_alt, hi_alt), "hover_frames": tuple(hover_frames),
                "max_tilt_deg": float(max_tilt_deg), "max_accel": float(max_accel),
                "lateral_accel": float(lateral_accel), "max_climb_rate": float(max_climb_rate)})
            self._motions, self.turns, self.hovers = plan.motions, plan.turns, plan.hovers
            level, self._vsteps = plan.level_poses, plan.vertical_steps
            self.heights, self.attitudes = plan.heights, plan.attitudes
        self.height_source = "synthetic flight: exact height of the camera above the flat ground"
        self.ground_y = float(self.heights[0])
        self._level = level
        if classic:
            self._poses = level
        else:
            self._poses = level.copy()
            self._poses[:, :3, :3] = level[:, :3, :3] @ level_from_camera(self.attitudes, self.camera_tilt)
        self.poses = self._poses.copy()
        self._planes: list[TexturedPlane] | None = None
        self._mips: dict[int, tuple[np.ndarray, _MipTexture]] = {}
        self._cull: tuple[list[TexturedPlane], list[int], np.ndarray] | None = None
        # per-pixel normalised ray coordinates (x/z, y/z) of the camera
        self._xr = ((np.arange(width) - K[0, 2]) / K[0, 0]).astype(np.float32)
        self._yr = ((np.arange(height) - K[1, 2]) / K[1, 1]).astype(np.float32)
        rows = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
        self._sky = np.broadcast_to(205.0 - 35.0 * rows, (height, width)).astype(np.float32)
        if self._mip:
            self._rnorm = np.sqrt(1.0 + self._xr[None, :] ** 2 + self._yr[:, None] ** 2).astype(np.float32)
            self._log_rnorm = np.log2(self._rnorm)

    # -- ground truth --------------------------------------------------------------------
    @property
    def motions(self) -> np.ndarray:
        """Planned planar motions ``(N, 3)`` = (dx, dz, yaw) of the level frames of this view (row 0 NaN)."""
        m = self._motions[self._offset : self._offset + len(self)].copy()
        m[0] = np.nan
        return m

    @property
    def vertical_steps(self) -> np.ndarray:
        """Planned steps ``(N,)`` along gravity (metres, positive down) of this view (row 0 NaN)."""
        v = self._vsteps[self._offset : self._offset + len(self)].copy()
        v[0] = np.nan
        return v

    @property
    def world_poses(self) -> np.ndarray:
        """Camera poses ``(N, 4, 4)`` of this view in the flight's gravity-aligned world (not re-based)."""
        return self._poses[self._offset : self._offset + len(self)].copy()

    @property
    def level_poses(self) -> np.ndarray:
        """Poses ``(N, 4, 4)`` of the level frames of this view, re-based on its first (gravity-aligned)."""
        P = self._level[self._offset : self._offset + len(self)]
        return inv_se3(P[0]) @ P

    # -- scene ---------------------------------------------------------------------------
    @property
    def planes(self) -> list[TexturedPlane]:
        """The scene's planes (ground first); built from the seed on first use."""
        if self._planes is None:
            cam = self._poses[:, :3, 3]
            if self.scene == "street":
                extra = max(0.0, float(self.heights.max()) - _CLASSIC_HEIGHT) if not self.classic else 0.0
                self._planes = street_scene(np.random.default_rng([self.seed, 2]), self._level, cam, self.turns,
                                            self._motions, self.params, self.ground_y, extra)
            else:
                self._planes = field_scene(np.random.default_rng([self.seed, 5]), self._level, cam, self.params,
                                           self.ground_y)
        return self._planes

    # -- rendering -----------------------------------------------------------------------
    def _read(self, i: int) -> np.ndarray:
        img, _ = self.render(self._poses[i], noise_seed=i)
        return img

    def render(self, pose: np.ndarray, noise_seed: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Render the scene from camera-to-world ``pose``: ``(uint8 image, float32 depth)``.

        ``depth`` is the z-depth of the visible plane per pixel (``inf`` for sky).
        Sensor noise is added only when ``noise_seed`` is given (deterministic).
        All per-pixel work of a finite plane is restricted to the bounding box of its
        projection (clipped at the near plane).
        """
        if self._mip:
            img, depth = self._render_mip(pose)
        else:
            img, depth = self._render_v1(pose)
        if noise_seed is not None and self.params["noise"] > 0:
            rng = np.random.default_rng([self.seed, 3, int(noise_seed)])
            if self._mip:  # normal quantiles of 12 random bits: a third of the time of standard_normal
                u = np.frombuffer(rng.bytes(2 * img.size), np.uint16).reshape(img.shape) >> 4
                img += np.float32(self.params["noise"]) * np.take(_NORMAL_LUT, u)
            else:
                img += np.float32(self.params["noise"]) * rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8), depth

    def _render_v1(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Version 1's renderer (the classic flight): float image before noise, z-depth."""
        p = self.params
        Wd, Hd = self.width, self.height
        T = inv_se3(pose)
        R, t = T[:3, :3], T[:3, 3]
        K = self.camera.K
        near = 0.05
        img = self._sky.copy()
        depth = np.full((Hd, Wd), np.inf, np.float32)
        for pl in self.planes:
            if pl.size is None:
                roi = (0, Wd, 0, Hd)
            else:
                roi = self._roi(pl.corners() @ R.T + t, near)
                if roi is None:
                    continue
            x0, x1, y0, y1 = roi
            xr, yr = self._xr[None, x0:x1], self._yr[y0:y1, None]
            pc = R @ pl.origin + t
            e1c, e2c = R @ pl.e1, R @ pl.e2
            nc = np.cross(e1c, e2c)
            den = nc[0] * xr + nc[1] * yr + np.float32(nc[2])
            with np.errstate(divide="ignore", invalid="ignore"):
                z = np.float32(nc @ pc) / den
            dview = depth[y0:y1, x0:x1]
            win = (z > near) & (z < dview)
            if pl.size is not None:
                # plane coordinates of the hit point X = z r: s = e1c.(X - pc), t = e2c.(X - pc)
                s = z * (e1c[0] * xr + e1c[1] * yr + np.float32(e1c[2])) - np.float32(e1c @ pc)
                tt = z * (e2c[0] * xr + e2c[1] * yr + np.float32(e2c[2])) - np.float32(e2c @ pc)
                S, Tt = pl.size
                win &= (s >= 0) & (s <= S) & (tt >= 0) & (tt <= Tt)
            if not win.any():
                continue
            off = pl.origin - (pl.e1 * pl.offset[0] + pl.e2 * pl.offset[1]) / pl.ppm
            M = np.stack([R @ pl.e1 / pl.ppm, R @ pl.e2 / pl.ppm, R @ off + t], axis=1)
            H = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]]) @ K @ M
            warped = cv2.warpPerspective(pl.texture, H, (x1 - x0, y1 - y0), flags=cv2.INTER_LINEAR,
                                         borderMode=cv2.BORDER_WRAP)
            np.copyto(img[y0:y1, x0:x1], warped, where=win, casting="unsafe")
            np.copyto(dview, z, where=win)
        fog = np.clip((depth - p["fog_start"]) * (1.0 / (p["fog_end"] - p["fog_start"])), 0.0, 1.0)
        img += fog * (self._sky - img)
        return img, depth

    def _render_mip(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The version-2 renderer (module docstring): float image before noise, z-depth."""
        p = self.params
        Wd, Hd = self.width, self.height
        T = inv_se3(pose)
        R, t = T[:3, :3], T[:3, 3]
        K = self.camera.K
        f = float(K[0, 0])
        near = 0.05
        # sky by elevation of the ray: up = -(world y) of the ray direction
        Rw = np.asarray(pose, float)[:3, :3]
        up = -(float(Rw[1, 0]) * self._xr[None, :] + float(Rw[1, 1]) * self._yr[:, None] + float(Rw[1, 2])) / self._rnorm
        sky = (187.5 + 17.5 * np.clip(up * 2.5, -1.0, 1.0)).astype(np.float32)
        img = sky.copy()
        depth = np.full((Hd, Wd), np.inf, np.float32)
        cam = np.asarray(pose, float)[:3, 3]
        fog_end = np.float32(p["fog_end"])
        for pl, roi, corners in self._visible(R, t, near):
            x0, x1, y0, y1 = roi
            xr, yr = self._xr[None, x0:x1], self._yr[y0:y1, None]
            # float32 per pixel: the camera-frame vectors as Python floats (a NumPy float64 scalar would
            # promote the arrays to float64)
            pc = R @ pl.origin + t
            e1c, e2c = R @ pl.e1, R @ pl.e2
            nc = R @ pl.unit_normal
            dist = float(nc @ pc)
            n0, n1, n2 = (float(v) for v in nc)
            den = n0 * xr + n1 * yr + n2
            with np.errstate(divide="ignore", invalid="ignore"):
                z = dist / den
            dview = depth[y0:y1, x0:x1]
            win = (z > near) & (z < dview)
            if pl.size is not None:
                a0, a1, a2 = (float(v) for v in e1c)
                b0, b1, b2 = (float(v) for v in e2c)
                s = z * (a0 * xr + a1 * yr + a2) - float(e1c @ pc)
                tt = z * (b0 * xr + b1 * yr + b2) - float(e2c @ pc)
                S, Tt = pl.size
                win &= (s >= 0) & (s <= S) & (tt >= 0) & (tt <= Tt)
                m = shape_mask(pl.shape, s, tt, S, Tt)
                if m is not None:
                    win &= m
            if not win.any():
                continue
            np.copyto(dview, z, where=win)
            # a finite plane in front of the camera: its level at the corners (the extremes, but for the
            # small |r| term) decides whether one level serves the whole plane, and its corners' distance
            # whether the fog can hide any of it; the ground: per pixel, and fog-masked
            lam_geo: np.ndarray | float | None = None
            fogged = True
            if corners is not None:
                nr = np.abs(corners @ nc) / corners[:, 2]
                lam_c = (np.log2(abs(dist) / f) - 1.75 * np.log2(nr)
                         + 0.125 * np.log2(1.0 + (corners[:, 0] ** 2 + corners[:, 1] ** 2) / corners[:, 2] ** 2))
                if lam_c.max() - lam_c.min() <= 1.5:
                    lam_geo = 0.5 * float(lam_c.max() + lam_c.min())
                fogged = bool(np.linalg.norm(corners, axis=1).max() >= fog_end)
            vis = win
            if fogged:
                vis = win & (z * self._rnorm[y0:y1, x0:x1] < fog_end)  # pixels not entirely in the fog
                if not vis.any():
                    np.copyto(img[y0:y1, x0:x1], sky[y0:y1, x0:x1], where=win)
                    continue
            if lam_geo is None:
                lam_geo = cv2.log(np.abs(den))  # SIMD natural log (numpy's log2 of float32 is libm's, per element)
                lam_geo *= np.float32(-1.75 / math.log(2.0))
                lam_geo += float(np.log2(abs(dist) / f)) + 0.25 * self._log_rnorm[y0:y1, x0:x1]
                lam_geo[~vis] = np.nan
            val = self._sample(pl.texture, pl.ppm, pl.offset, pl, R, t, cam, lam_geo, roi)
            for layer in pl.overlays:
                extra = self._sample(layer.texture, layer.ppm, layer.offset, pl, R, t, cam, lam_geo, roi)
                extra -= np.float32(128.0)
                extra *= np.float32(layer.gain)
                val += extra
            if fogged:
                np.copyto(val, sky[y0:y1, x0:x1], where=~vis)
            np.copyto(img[y0:y1, x0:x1], val, where=win)
        rng_ = depth * self._rnorm
        fog = np.clip((rng_ - p["fog_start"]) * (1.0 / (p["fog_end"] - p["fog_start"])), 0.0, 1.0)
        img += fog * (sky - img)
        return img, depth

    def _pyramid(self, tex: np.ndarray) -> _MipTexture:
        """The mipmapped texture of ``tex`` (``_MipTexture``), cached per array."""
        hit = self._mips.get(id(tex))
        if hit is not None and hit[0] is tex:
            return hit[1]
        mip = _MipTexture(tex)
        self._mips[id(tex)] = (tex, mip)
        return mip

    def _sample(self, tex: np.ndarray, ppm: float, offset: tuple[float, float], pl: TexturedPlane, R: np.ndarray,
                t: np.ndarray, cam: np.ndarray, lam_geo: np.ndarray | float,
                roi: tuple[int, int, int, int]) -> np.ndarray:
        """Trilinear mipmapped texture of one layer over ``roi`` (float32; NaN or any value where
        ``lam_geo`` is NaN, i.e. outside the plane's pixels). ``lam_geo``: the level per pixel less
        ``log2(ppm)``, or one level for the whole plane."""
        x0, x1, y0, y1 = roi
        mip = self._pyramid(tex)
        top = len(mip.levels) - 1
        off = pl.origin - (pl.e1 * offset[0] + pl.e2 * offset[1]) / ppm
        if pl.size is None:  # move the texture origin next to the camera by whole tiles
            th, tw = tex.shape
            d = cam - off
            off = off + pl.e1 * (np.floor(d @ pl.e1 * ppm / tw) * tw / ppm) + pl.e2 * (np.floor(d @ pl.e2 * ppm / th) * th / ppm)
        M = np.stack([R @ pl.e1 / ppm, R @ pl.e2 / ppm, R @ off + t], axis=1)
        H = self.camera.K @ M
        Hinv = np.linalg.inv(H)
        if not isinstance(lam_geo, np.ndarray):
            # a small or frontal plane: one level for the whole plane, blended between its two levels
            lam_c = min(max(float(lam_geo) + float(np.log2(ppm)), 0.0), float(top))
            lev = min(int(np.floor(lam_c)), top - 1) if top > 0 else 0
            frac = lam_c - lev
            out = np.zeros((y1 - y0, x1 - x0), np.float32)
            pairs = ((lev, 1.0 - frac), (lev + 1, frac))
            if (y1 - y0) * (x1 - x0) < _TINY:  # a few pixels: the nearer level alone
                pairs = ((lev, 1.0),) if frac < 0.5 else ((lev + 1, 1.0),)
            for lv, w in pairs:
                if w > 1e-3 and lv <= top:
                    out += np.float32(w) * mip.warp(lv, H, Hinv, x0, y0, 0, y1 - y0, 0, x1 - x0)
            return out
        lam = lam_geo + np.float32(np.log2(ppm))
        np.clip(lam, 0.0, top, out=lam)
        rmin, rmax = np.fmin.reduce(lam, axis=1), np.fmax.reduce(lam, axis=1)
        out = np.zeros(lam.shape, np.float32)
        # each level over the rows that use it, in chunks of rows, each over the columns that use it there
        # (a rolled horizon's level bands are diagonal: one box per level would cover most of the plane)
        lo, hi = int(np.floor(np.nanmin(rmin))), int(np.ceil(np.nanmax(rmax)))
        for lev in range(lo, hi + 1):
            need = (rmin < lev + 1) & (rmax > lev - 1) if lo < hi else ~np.isnan(rmin)
            rows = np.flatnonzero(need)
            if len(rows) == 0:
                continue
            for r0 in range(int(rows[0]), int(rows[-1]) + 1, _STRIP):
                r1 = min(r0 + _STRIP, int(rows[-1]) + 1)
                band = lam[r0:r1]
                cmin, cmax = np.fmin.reduce(band, axis=0), np.fmax.reduce(band, axis=0)
                cols = np.flatnonzero((cmin < lev + 1) & (cmax > lev - 1) if lo < hi else ~np.isnan(cmin))
                if len(cols) == 0:
                    continue
                ca, cb = int(cols[0]), int(cols[-1]) + 1
                warped = mip.warp(lev, H, Hinv, x0, y0, r0, r1, ca, cb)
                if lo == hi:
                    out[r0:r1, ca:cb] = warped
                    continue
                w = band[:, ca:cb] - np.float32(lev)
                np.abs(w, out=w)
                np.subtract(np.float32(1.0), w, out=w)
                np.maximum(w, 0.0, out=w)
                w *= warped
                out[r0:r1, ca:cb] += w
        return out

    def _visible(self, R: np.ndarray, t: np.ndarray,
                 near: float) -> list[tuple[TexturedPlane, tuple[int, int, int, int], np.ndarray | None]]:
        """The planes (in scene order) not outside the view frustum or beyond the fog, with their
        pixel boxes ``(x0, x1, y0, y1)`` (``_roi``; one vectorised pass for planes in front) and, for a
        finite plane entirely in front of the camera, its corners in camera coordinates ``(4, 3)``."""
        planes = self.planes
        c = self._cull
        if c is None or len(c[0]) != len(planes) or any(a is not b for a, b in zip(c[0], planes, strict=True)):
            finite = [k for k, pl in enumerate(planes) if pl.size is not None]
            corners = np.stack([planes[k].corners() for k in finite]) if finite else np.zeros((0, 4, 3))
            self._cull = c = (list(planes), finite, corners)
        _, finite, corners = c
        full = (0, self.width, 0, self.height)
        rois: list[tuple[int, int, int, int] | None] = [None if pl.size is not None else full for pl in planes]
        cams: list[np.ndarray | None] = [None] * len(planes)
        if finite:
            K = self.camera.K
            q = corners @ R.T + t  # (P, 4, 3) camera coordinates
            x, y, z = q[..., 0], q[..., 1], q[..., 2]
            m = 2.0  # pixels of margin
            out = (np.all(z <= near, axis=1) | (z.min(axis=1) >= self.params["fog_end"] * 1.5)
                   | np.all(K[0, 0] * x < (-K[0, 2] - m) * z, axis=1)
                   | np.all(K[0, 0] * x > (self.width - 1 - K[0, 2] + m) * z, axis=1)
                   | np.all(K[1, 1] * y < (-K[1, 2] - m) * z, axis=1)
                   | np.all(K[1, 1] * y > (self.height - 1 - K[1, 2] + m) * z, axis=1))
            front = ~out & np.all(z >= near, axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                u = K[0, 0] * x / z + K[0, 2]
                v = K[1, 1] * y / z + K[1, 2]
            x0 = np.maximum(np.floor(u.min(axis=1)) - 1, 0)
            x1 = np.minimum(np.ceil(u.max(axis=1)) + 2, self.width)
            y0 = np.maximum(np.floor(v.min(axis=1)) - 1, 0)
            y1 = np.minimum(np.ceil(v.max(axis=1)) + 2, self.height)
            for j, k in enumerate(finite):
                if out[j]:
                    continue
                if front[j]:
                    if x0[j] < x1[j] and y0[j] < y1[j]:
                        rois[k] = (int(x0[j]), int(x1[j]), int(y0[j]), int(y1[j]))
                        cams[k] = q[j]
                else:
                    rois[k] = self._roi(q[j], near)
        return [(pl, roi, cq) for pl, roi, cq in zip(planes, rois, cams, strict=True) if roi is not None]

    def _roi(self, c: np.ndarray, near: float) -> tuple[int, int, int, int] | None:
        """Pixel box ``(x0, x1, y0, y1)`` of a camera-frame polygon ``c`` clipped at z = near."""
        z = c[:, 2]
        if np.all(z <= near) or z.min() >= self.params["fog_end"] * 1.5:
            return None
        pts = []
        for k in range(len(c)):  # Sutherland-Hodgman against z >= near
            a, b = c[k], c[(k + 1) % len(c)]
            if a[2] >= near:
                pts.append(a)
            if (a[2] >= near) != (b[2] >= near):
                pts.append(a + (near - a[2]) / (b[2] - a[2]) * (b - a))
        q = np.array(pts)
        K = self.camera.K
        u = K[0, 0] * q[:, 0] / q[:, 2] + K[0, 2]
        v = K[1, 1] * q[:, 1] / q[:, 2] + K[1, 2]
        x0, x1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, self.width)
        y0, y1 = max(int(np.floor(v.min())) - 1, 0), min(int(np.ceil(v.max())) + 2, self.height)
        if x0 >= x1 or y0 >= y1:
            return None
        return x0, x1, y0, y1

    def _num_frames(self) -> int:
        return self.length


def _tags(flight: str, scene: str, altitude: float | None, camera_tilt_deg: float) -> list[str]:
    """Name tags of a non-classic flight: the flight, a non-default scene, the altitude, the tilt."""
    tags = []
    if flight != "street":
        tags.append(flight)
    if scene != _DEFAULT_SCENE[flight]:
        tags.append(scene)
    if altitude is not None:
        tags.append(f"alt={float(altitude):g}")
    if camera_tilt_deg:
        tags.append(f"tilt={float(camera_tilt_deg):g}")
    return tags
