"""Built-in synthetic flight: a camera moving along a street of textured planes.

The camera flies forward at a constant height through a corridor/street scene:
an infinite textured ground plane, facade walls on both sides of every straight
run, and a facade ahead of every turn (a T-junction look). The flight plan
alternates straight runs with left/right turns of about 45 and 90 degrees
(raised-cosine yaw-rate profile over ~8-18 frames), so all five turn classes of
DESIGN.md section 2 appear within a few hundred frames. A slow speed variation
and a small lateral drift are added.

Ground truth is exact: the planned frame-aligned planar motions ``(dx, dz, yaw)``
(``SyntheticFlight.motions``, row 0 NaN) are integrated with
``geometry.integrate_motions`` (eq. 21-22) into camera-to-world poses, first pose
identity, x right, y down, z forward; ``motions_from_poses(poses)`` gives the plan
back to rounding.

Rendering (``frame(i)`` renders on demand, nothing of full length is stored): each
plane carries a procedural texture (multi-scale periodic value noise, checkers,
rectangles/blobs, facade windows; generated from the seed) mapped on it at
``ppm`` texture pixels per metre. The texture-to-image homography of a plane is
``H = K [R e1/ppm | R e2/ppm | R o' + t]`` (world-to-camera ``R, t``; plane origin
``o'`` and in-plane axes ``e1, e2``); this is the plane-induced homography
``K (R - t n^T / d) K^-1`` of the paper's pinhole model, written with the texture as
the reference view. Every visible plane is warped with ``cv2.warpPerspective``
(``BORDER_WRAP`` tiles the texture) and the planes are composited by depth: the
depth of a plane along the ray of pixel ``(u, v)`` is ``z = (n.p) / (n.r(u, v))``
with ``r = K^-1 [u, v, 1]``, computed analytically for the whole image; the nearest
plane in front of the camera whose rectangle contains the ray's hit point wins.
Beyond ``fog_start`` the image fades to the sky gradient (which also limits aliasing
of the far ground); a little seeded sensor noise is added.

Decisions (not fixed by the paper or DESIGN.md):
- ``speed`` is in metres per *frame* (KITTI moves ~0.7 m/frame); ``rate_hz`` only
  sets the timestamps.
- Focal length ``focal * width`` (default 0.75, about 67 deg horizontal field of
  view), principal point at the image centre ``((w-1)/2, (h-1)/2)``, no distortion.
- Walls that the planned path would pass through or come closer than
  ``clearance`` metres to are dropped when the scene is built.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass

import cv2
import numpy as np

from sparsenav.data.base import CameraModel, Sequence
from sparsenav.errors import UsageError
from sparsenav.geometry import integrate_motions, inv_se3

__all__ = ["SyntheticFlight", "TexturedPlane", "TurnSpec"]

_SCENE_VERSION = 1


@dataclass
class TexturedPlane:
    """A planar rectangle (or infinite plane) with a texture.

    World point of plane coordinates ``(s, t)`` (metres) is ``origin + s e1 + t e2``;
    texture pixel ``(col, row) = (s ppm + offset[0], t ppm + offset[1])`` (wrapped).
    ``size = (S, T)`` bounds ``0 <= s <= S, 0 <= t <= T``; ``None`` means infinite.
    """

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    size: tuple[float, float] | None
    texture: np.ndarray
    ppm: float
    offset: tuple[float, float] = (0.0, 0.0)
    kind: str = "wall"

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.e1, self.e2)

    def corners(self) -> np.ndarray:
        """The 4 world corners ``(4, 3)`` of a finite plane."""
        S, T = self.size  # type: ignore[misc]
        o, a, b = self.origin, self.e1 * S, self.e2 * T
        return np.stack([o, o + a, o + a + b, o + b])

    def texture_point(self, col: float, row: float) -> np.ndarray:
        """World point drawn with texture pixel ``(col, row)`` (one tile, no wrap)."""
        s = (col - self.offset[0]) / self.ppm
        t = (row - self.offset[1]) / self.ppm
        return self.origin + s * self.e1 + t * self.e2


@dataclass(frozen=True)
class TurnSpec:
    """A planned turn: frames ``start..stop-1`` carry ``angle_deg`` (positive = right)."""

    start: int
    stop: int
    angle_deg: float


class SyntheticFlight(Sequence):
    """Synthetic monocular flight with exact ground truth (see module docstring).

    ``length`` frames of ``width`` x ``height`` at ``rate_hz``; ``speed`` metres per
    frame. Deterministic for a given ``seed`` and parameters.
    """

    def __init__(
        self,
        length: int = 300,
        seed: int = 0,
        width: int = 320,
        height: int = 240,
        rate_hz: float = 10.0,
        speed: float = 0.7,
        *,
        focal: float = 0.75,
        camera_height: float = 1.6,
        street_half_width: float = 5.0,
        drift: float = 0.03,
        speed_variation: float = 0.2,
        turn_slowdown: float = 0.25,
        straight_frames: tuple[int, int] = (12, 30),
        turn45_frames: tuple[int, int] = (8, 12),
        turn90_frames: tuple[int, int] = (12, 18),
        noise: float = 1.0,
        ppm: float = 40.0,
        fog_start: float = 25.0,
        fog_end: float = 60.0,
        clearance: float = 1.0,
    ) -> None:
        super().__init__()
        if length < 2:
            raise UsageError(f"A synthetic flight needs at least 2 frames, got {length}.")
        if width < 16 or height < 16:
            raise UsageError(f"Synthetic frames must be at least 16x16 pixels, got {width}x{height}.")
        if not (rate_hz > 0 and speed > 0 and focal > 0):
            raise UsageError("Synthetic flight rate_hz, speed and focal must be positive.")
        for name, (lo, hi) in (("straight_frames", straight_frames), ("turn45_frames", turn45_frames),
                               ("turn90_frames", turn90_frames)):
            if not 1 <= lo <= hi:
                raise UsageError(f"Synthetic flight {name} must be a range lo..hi with 1 <= lo <= hi, got {lo}..{hi}.")
        self.length = int(length)
        self.seed = int(seed)
        self.width, self.height = int(width), int(height)
        self.params = dict(
            rate_hz=float(rate_hz), speed=float(speed), focal=float(focal), camera_height=float(camera_height),
            street_half_width=float(street_half_width), drift=float(drift), speed_variation=float(speed_variation),
            turn_slowdown=float(turn_slowdown), straight_frames=list(straight_frames),
            turn45_frames=list(turn45_frames), turn90_frames=list(turn90_frames), noise=float(noise),
            ppm=float(ppm), fog_start=float(fog_start), fog_end=float(fog_end), clearance=float(clearance),
            version=_SCENE_VERSION,
        )
        phash = hashlib.sha1(json.dumps(self.params, sort_keys=True).encode()).hexdigest()[:12]
        self.cache_key = f"synthetic:{self.seed}:{self.length}:{self.width}x{self.height}:{phash}"
        self.name = f"synthetic(seed={self.seed},n={self.length})"

        f = focal * width
        K = np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])
        self.camera = CameraModel(K=K, width=self.width, height=self.height)
        self.timestamps = np.arange(self.length, dtype=float) / rate_hz
        self.heights = np.full(self.length, float(camera_height))  # exact: the camera flies level over flat ground
        self.height_source = "synthetic flight (exact)"

        self._motions, self.turns = self._plan(np.random.default_rng([self.seed, 1]))
        self._poses = integrate_motions(self._motions)
        self.poses = self._poses.copy()
        self._planes: list[TexturedPlane] | None = None
        # per-pixel normalised ray coordinates (x/z, y/z) of the camera
        self._xr = ((np.arange(width) - K[0, 2]) / K[0, 0]).astype(np.float32)
        self._yr = ((np.arange(height) - K[1, 2]) / K[1, 1]).astype(np.float32)
        rows = np.linspace(0.0, 1.0, height, dtype=np.float32)[:, None]
        self._sky = np.broadcast_to(205.0 - 35.0 * rows, (height, width)).astype(np.float32)

    # -- plan ----------------------------------------------------------------------------
    def _plan(self, rng: np.random.Generator) -> tuple[np.ndarray, list[TurnSpec]]:
        p = self.params
        n = self.length
        yaw = np.zeros(n)
        turns: list[TurnSpec] = []
        order: list[float] = []
        i = 1
        while i < n:
            i += int(rng.integers(p["straight_frames"][0], p["straight_frames"][1] + 1))
            if i >= n:
                break
            if not order:  # each block of 4 turns holds every turn kind once: net heading 0
                order = list(rng.permutation([-45.0, -90.0, 45.0, 90.0]))
            angle = order.pop(0)
            lo, hi = p["turn45_frames"] if abs(angle) < 60 else p["turn90_frames"]
            T = int(rng.integers(lo, hi + 1))
            stop = min(i + T, n)
            w = 1.0 - np.cos(2.0 * np.pi * (np.arange(T) + 0.5) / T)  # raised cosine, sums to T
            yaw[i:stop] = np.deg2rad(angle) * (w / w.sum())[: stop - i]
            turns.append(TurnSpec(i, stop, float(np.rad2deg(yaw[i:stop].sum()))))
            i = stop
        k = np.arange(n, dtype=float)
        ph = rng.uniform(0.0, 2.0 * np.pi, 4)
        per = rng.uniform([40.0, 17.0, 35.0, 13.0], [70.0, 29.0, 60.0, 23.0])
        smooth = lambda a, b: 0.65 * np.sin(2 * np.pi * k / per[a] + ph[a]) + 0.35 * np.sin(2 * np.pi * k / per[b] + ph[b])  # noqa: E731
        max_rate = max(np.abs(yaw).max(), 1e-9)
        dz = p["speed"] * (1.0 + p["speed_variation"] * smooth(0, 1)) * (1.0 - p["turn_slowdown"] * np.abs(yaw) / max_rate)
        dx = p["drift"] * smooth(2, 3)
        motions = np.stack([dx, dz, yaw], axis=1)
        motions[0] = np.nan
        return motions, turns

    @property
    def motions(self) -> np.ndarray:
        """Planned frame-aligned motions ``(N, 3)`` = (dx, dz, yaw) of this view (row 0 NaN)."""
        m = self._motions[self._offset : self._offset + len(self)].copy()
        m[0] = np.nan
        return m

    # -- scene ---------------------------------------------------------------------------
    @property
    def planes(self) -> list[TexturedPlane]:
        """The scene's planes (ground first); built from the seed on first use."""
        if self._planes is None:
            self._planes = self._build_scene(np.random.default_rng([self.seed, 2]))
        return self._planes

    def _build_scene(self, rng: np.random.Generator) -> list[TexturedPlane]:
        p = self.params
        ppm, h, W = p["ppm"], p["camera_height"], p["street_half_width"]
        bank = [_make_texture(rng, 512, kind) for kind in ("facade", "facade", "brick", "noise", "facade", "blocks")]
        planes = [
            TexturedPlane(origin=np.array([0.0, h, 0.0]), e1=np.array([1.0, 0.0, 0.0]), e2=np.array([0.0, 0.0, 1.0]),
                          size=None, texture=_make_texture(rng, 1024, "ground"), ppm=ppm,
                          offset=tuple(rng.uniform(0, 1024, 2)), kind="ground")
        ]
        pos = self._poses[:, :3, 3]
        n = self.length
        # straight runs [a, b] (frame indices of equal heading) between the turns
        runs, a = [], 0
        for t in self.turns:
            runs.append((a, t.start - 1))
            a = t.stop - 1
        if a < n - 1:
            runs.append((a, n - 1))
        candidates: list[TexturedPlane] = []

        def wall(start: np.ndarray, along: np.ndarray, length: float) -> TexturedPlane:
            top = float(rng.uniform(4.0, 12.0))  # wall height above the ground
            return TexturedPlane(origin=start + np.array([0.0, h - top, 0.0]), e1=along, e2=np.array([0.0, 1.0, 0.0]),
                                 size=(length, top), texture=bank[int(rng.integers(len(bank)))], ppm=ppm,
                                 offset=tuple(rng.uniform(0, 512, 2)), kind="wall")

        for a, b in runs:
            R = self._poses[a, :3, :3]
            fwd, right = R[:, 2].copy(), R[:, 0].copy()
            L = float((pos[b] - pos[a]) @ fwd)
            back = 10.0 if a == 0 else 1.0
            ahead = 40.0 if b == n - 1 else 0.0
            nxt = next((t for t in self.turns if t.start >= b), None)
            for side in (-1.0, 1.0):
                w_side = W + float(rng.uniform(-0.5, 0.5))
                extra = ahead
                if nxt is not None and np.sign(nxt.angle_deg) == -side:  # outer wall of the coming turn
                    extra = W + 2.0
                start = pos[a] + side * w_side * right - back * fwd
                candidates.append(wall(start, fwd, L + back + extra + 1.0))
            if nxt is not None:
                after = pos[nxt.stop - 1] if nxt.stop - 1 < n else pos[-1]
                D = float((after - pos[b]) @ fwd) + W
                top = float(rng.uniform(6.0, 14.0))
                span = W + 1.0
                o = pos[b] + D * fwd - span * right + np.array([0.0, h - top, 0.0])
                candidates.append(TexturedPlane(origin=o, e1=right, e2=np.array([0.0, 1.0, 0.0]), size=(2 * span, top),
                                                texture=bank[int(rng.integers(len(bank)))], ppm=ppm,
                                                offset=tuple(rng.uniform(0, 512, 2)), kind="facade"))
        margin = max(p["clearance"], 1.5 * float(np.nanmax(np.abs(self._motions[1:, 1]), initial=0.0)))
        for pl in candidates:
            if _min_distance(pl, pos) >= margin:
                planes.append(pl)
        return planes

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
        if noise_seed is not None and p["noise"] > 0:
            rng = np.random.default_rng([self.seed, 3, int(noise_seed)])
            img += np.float32(p["noise"]) * rng.standard_normal(img.shape, dtype=np.float32)
        return np.clip(np.rint(img), 0, 255).astype(np.uint8), depth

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


def _min_distance(pl: TexturedPlane, pts: np.ndarray) -> float:
    """Smallest distance from points ``(n, 3)`` to the (finite) rectangle ``pl``."""
    d = pts - pl.origin
    s = np.clip(d @ pl.e1, 0.0, pl.size[0])  # type: ignore[index]
    t = np.clip(d @ pl.e2, 0.0, pl.size[1])  # type: ignore[index]
    closest = pl.origin + s[:, None] * pl.e1 + t[:, None] * pl.e2
    return float(np.linalg.norm(pts - closest, axis=1).min())


def _periodic_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """Value noise in [0, 1] that tiles seamlessly: a wrapped random grid, cubic-upsampled."""
    g = rng.random((cells, cells)).astype(np.float32)
    pad = 2
    gp = np.pad(g, pad, mode="wrap")
    scale = size / cells
    big = cv2.resize(gp, (int(round((cells + 2 * pad) * scale)),) * 2, interpolation=cv2.INTER_CUBIC)
    o = int(round(pad * scale))
    return big[o : o + size, o : o + size]


def _make_texture(rng: np.random.Generator, size: int, kind: str) -> np.ndarray:
    """A seamless procedural texture ``(size, size) uint8`` rich in corners and blobs."""
    img = np.zeros((size, size), np.float32)
    for cells, amp in ((4, 0.45), (16, 0.3), (64, 0.2), (size // 4, 0.1)):
        img += amp * _periodic_noise(rng, size, cells)
    yy, xx = np.mgrid[0:size, 0:size]
    if kind in ("ground", "blocks", "noise"):
        per = int(rng.choice([32, 64, 128]))
        img += 0.25 * (((xx // per) + (yy // per)) % 2)
    if kind == "facade":
        px, py = int(rng.choice([32, 64])), int(rng.choice([64, 128]))
        wx, wy = int(px * rng.uniform(0.45, 0.7)), int(py * rng.uniform(0.4, 0.65))
        win = ((xx % px) < wx) & ((yy % py) < wy)
        img += np.where(win, -0.6, 0.0).astype(np.float32)
    if kind == "brick":
        bh, bw = int(rng.choice([16, 32])), int(rng.choice([64, 128]))
        shift = ((yy // bh) % 2) * (bw // 2)
        mortar = ((yy % bh) < 3) | (((xx + shift) % bw) < 3)
        img += np.where(mortar, 0.5, 0.0).astype(np.float32)
    n_shapes = {"ground": 220, "blocks": 140}.get(kind, 70) * (size // 512) ** 2
    for _ in range(n_shapes):
        c = (int(rng.integers(size)), int(rng.integers(size)))
        val = float(rng.uniform(-0.6, 0.6))
        if rng.random() < 0.5:
            r = int(rng.integers(3, 18))
            cv2.circle(img, c, r, val, -1)
        else:
            w, h = int(rng.integers(4, 40)), int(rng.integers(4, 40))
            cv2.rectangle(img, c, (min(c[0] + w, size - 1), min(c[1] + h, size - 1)), val, -1)
    img = (img - img.mean()) / (img.std() + 1e-6)
    level = float(rng.uniform(90.0, 150.0))
    return np.clip(level + 45.0 * img, 0, 255).astype(np.uint8)
