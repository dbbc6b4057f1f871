"""Scenes of the synthetic flights: textured planes, procedural textures, the street and the field.

A scene is a list of ``TexturedPlane`` (the ground first). World frame: gravity-aligned, camera
style (x right, y down, z forward of the flight's start heading), origin at the first camera;
the flat ground is the plane ``y = ground_y`` (the first camera's height). Every scene is built
from the seed and the planned path, so objects never stand where the camera flies.

**Street** (``street_scene``; version 1, draws unchanged): an infinite textured ground, facade
walls on both sides of every straight run (half-width ``street_half_width`` +- 0.5 m) and a
facade ahead of every turn (a T-junction look). Walls are 4-12 m high (facades ahead 6-14 m)
plus ``wall_extra`` = the highest camera height above 1.6 m, so that a camera flown at 5 or
10 m still looks along a street canyon rather than over the walls' tops into an empty scene.
Walls that the path would pass through or come closer than ``clearance`` metres to (or 1.5
steps) are dropped.

**Field** (``field_scene``): open ground with sparse objects, so the ground is not always a
road between walls.

- The ground carries two texture layers: a *macro* layer (``field_macro_texture``, 1024 px at
  ``0.15 ppm`` texture pixels per metre, a 170 m tile at the default 40 ppm) with plots of
  different tone, furrowed plots (stripes) and bright dirt paths 1.3-2.7 m wide; and a
  *detail* layer (``grass_texture``, 1024 px at ``1.2 ppm``, a 21 m tile) of four noise octaves
  (1.3 m down to 4 cm) with grass tufts and pebbles. The image is the macro layer plus the
  detail layer around its mean, so the ground has texture from centimetres (seen from 1.6 m)
  to tens of metres (seen from 15 m); the two periods are incommensurate.
- Objects, about one per 7 m of path, each at 4-40 m beside a random point of the path and
  +-15 m along it, at least ``clearance + 1.5`` m (horizontally) plus its own radius from every
  camera position, and not overlapping another: boxes/crates (0.6-2.5 m, four sides and a
  top), fence rows of 4-9 posts 2.5-4 m apart (each post two crossed planes, 0.12-0.25 m wide,
  1.2-2.2 m tall), trees (two crossed vertical billboards with a canopy ellipse over a trunk,
  4-11 m tall) and huts (3-6 by 2.5-4.5 m, 2.2-3 m walls of planks, a pitched roof of tiles and
  triangular gables). Object textures are 512 px at ``1.5 ppm``.

Textures tile seamlessly (periodic noise, shapes drawn with their wrapped copies; the
version-1 ``_make_texture`` keeps its few clipped shapes). A plane's ``shape`` ("rect",
"gable", "tree") masks its rectangle analytically in plane coordinates.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from sparsenav.data.synthetic_flight import TurnSpec

__all__ = ["TexturedPlane", "TextureLayer", "street_scene", "field_scene", "field_macro_texture", "grass_texture",
           "shape_mask"]

_DOWN = np.array([0.0, 1.0, 0.0])


@dataclass(frozen=True)
class TextureLayer:
    """An extra texture on a plane: ``gain * (texture - 128)`` added to the plane's own."""

    texture: np.ndarray
    ppm: float
    offset: tuple[float, float] = (0.0, 0.0)
    gain: float = 1.0


@dataclass(eq=False)
class TexturedPlane:
    """A planar rectangle (or infinite plane) with a texture.

    World point of plane coordinates ``(s, t)`` (metres) is ``origin + s e1 + t e2``;
    texture pixel ``(col, row) = (s ppm + offset[0], t ppm + offset[1])`` (wrapped).
    ``size = (S, T)`` bounds ``0 <= s <= S, 0 <= t <= T``; ``None`` means infinite.
    ``shape`` masks the rectangle (``shape_mask``); ``overlays`` add texture layers
    (rendered with mipmaps only).
    """

    origin: np.ndarray
    e1: np.ndarray
    e2: np.ndarray
    size: tuple[float, float] | None
    texture: np.ndarray
    ppm: float
    offset: tuple[float, float] = (0.0, 0.0)
    kind: str = "wall"
    shape: str = "rect"
    overlays: tuple[TextureLayer, ...] = ()

    @property
    def normal(self) -> np.ndarray:
        return np.cross(self.e1, self.e2)

    @property
    def unit_normal(self) -> np.ndarray:
        """``normal`` normalised (computed once)."""
        n = self.__dict__.get("_unit_normal")
        if n is None:
            n = self.normal
            n = self.__dict__["_unit_normal"] = n / np.linalg.norm(n)
        return n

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


def shape_mask(shape: str, s: np.ndarray, t: np.ndarray, S: float, T: float) -> np.ndarray | None:
    """Inside-mask of plane coordinates ``(s, t)`` for ``shape`` (None: the whole rectangle).

    ``"gable"``: the triangle with its apex at the top centre (``t = 0``) and its base the
    bottom edge. ``"tree"``: a canopy ellipse over the upper 76 % and a trunk of width
    ``0.08 S + 0.16`` m below the middle (t grows downwards on vertical planes).
    """
    if shape == "rect":
        return None
    c = 0.5 * S
    if shape == "gable":
        return np.abs(s - c) <= c * (t * (1.0 / T))
    if shape == "tree":
        ry = 0.38 * T
        canopy = ((s - c) * (1.0 / c)) ** 2 + ((t - ry) * (1.0 / ry)) ** 2 <= 1.0
        trunk = (np.abs(s - c) <= 0.04 * S + 0.08) & (t >= 0.5 * T)
        return canopy | trunk
    raise ValueError(f"unknown plane shape {shape!r}")


# -- textures ---------------------------------------------------------------------------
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
    """A seamless procedural texture ``(size, size) uint8`` rich in corners and blobs (version 1)."""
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


def _wrapped(size: int, x: float, y: float, reach: float, draw: Callable[[int, int], None]) -> None:
    """Call ``draw(x', y')`` for every wrapped copy of a shape at ``(x, y)`` that reaches the tile."""
    for dx in (-size, 0, size):
        for dy in (-size, 0, size):
            if -reach <= x + dx < size + reach and -reach <= y + dy < size + reach:
                draw(int(x + dx), int(y + dy))


def _blobs(rng: np.random.Generator, img: np.ndarray, n: int, radius: tuple[float, float],
           values: tuple[float, float], elongation: float = 1.0) -> None:
    """Draw ``n`` filled ellipses (wrapped) of random radius, angle and value on ``img``."""
    size = img.shape[0]
    for _ in range(n):
        x, y = rng.uniform(0, size, 2)
        r = float(rng.uniform(*radius))
        ax = (max(1, int(round(r))), max(1, int(round(r / rng.uniform(1.0, elongation)))))
        ang = float(rng.uniform(0, 180))
        val = float(rng.uniform(*values))
        _wrapped(size, x, y, r + 1, lambda u, v, ax=ax, ang=ang, val=val: cv2.ellipse(img, (u, v), ax, ang, 0, 360, val, -1))


def _finish(img: np.ndarray, level: float, contrast: float) -> np.ndarray:
    img = (img - img.mean()) / (img.std() + 1e-6)
    return np.clip(level + contrast * img, 0, 255).astype(np.uint8)


def _wrap_dist(d: np.ndarray, period: float) -> np.ndarray:
    d = np.mod(d, period)
    return np.minimum(d, period - d)


def field_macro_texture(rng: np.random.Generator, size: int = 1024) -> np.ndarray:
    """The field's large-scale layer: plots of five tones, furrowed plots and dirt paths (seamless)."""
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    img = 0.5 * _periodic_noise(rng, size, 4) + 0.3 * _periodic_noise(rng, size, 16) + 0.2 * _periodic_noise(rng, size, 64)
    plots = np.clip((_periodic_noise(rng, size, 8) * 5).astype(int), 0, 4)
    img += rng.uniform(-0.7, 0.7, 5).astype(np.float32)[plots]
    for kind in rng.choice(5, 2, replace=False):  # furrows: stripes with integer wave numbers (seamless)
        a, b = int(rng.integers(40, 120)), int(rng.integers(-40, 40))
        stripes = 0.35 * np.sin(2 * np.pi * (a * xx + b * yy) / size)
        img += np.where(plots == kind, stripes, 0.0).astype(np.float32)
    for _ in range(3):  # dirt paths: wrapped sine curves, soft edges
        along, across = (yy, xx) if rng.random() < 0.5 else (xx, yy)
        k1, k2 = int(rng.integers(1, 3)), int(rng.integers(2, 5))
        curve = (rng.uniform(0, size) + rng.uniform(20, 120) * np.sin(2 * np.pi * k1 * along / size + rng.uniform(0, 6.3))
                 + rng.uniform(5, 30) * np.sin(2 * np.pi * k2 * along / size + rng.uniform(0, 6.3)))
        half = float(rng.uniform(4.0, 8.0))
        d = _wrap_dist(across - curve, size)
        img += (0.9 * np.clip((half + 1.5 - d) / 3.0, 0.0, 1.0)).astype(np.float32)
    return _finish(img, float(rng.uniform(110.0, 135.0)), 38.0)


def grass_texture(rng: np.random.Generator, size: int = 1024) -> np.ndarray:
    """The field's detail layer: four noise octaves, grass tufts and pebbles (seamless)."""
    img = np.zeros((size, size), np.float32)
    for cells, amp in ((16, 0.35), (64, 0.3), (256, 0.25), (512, 0.12)):
        img += amp * _periodic_noise(rng, size, cells)
    f = (size / 1024) ** 2
    _blobs(rng, img, int(2500 * f), (1.0, 4.0), (-0.7, 0.5), elongation=3.0)  # tufts
    _blobs(rng, img, int(300 * f), (1.0, 3.0), (0.4, 0.9))  # pebbles
    _blobs(rng, img, int(60 * f), (6.0, 16.0), (-0.4, 0.4), elongation=2.0)  # clumps, bare patches
    return _finish(img, 128.0, 30.0)


def _object_texture(rng: np.random.Generator, kind: str, size: int = 512) -> np.ndarray:
    """Textures of the field's objects: "foliage", "planks", "roof", "crate", "post"."""
    yy, xx = np.mgrid[0:size, 0:size]
    img = 0.4 * _periodic_noise(rng, size, 8) + 0.3 * _periodic_noise(rng, size, 32) + 0.2 * _periodic_noise(rng, size, 128)
    if kind == "foliage":
        _blobs(rng, img, 900, (3.0, 12.0), (-0.8, 0.6), elongation=1.8)
        return _finish(img, float(rng.uniform(70.0, 100.0)), 40.0)
    if kind == "planks":
        per = int(rng.choice([16, 32]))
        img += np.where((xx % per) < 2, -0.8, 0.0) + 0.15 * np.sin(2 * np.pi * yy * 13 / size + (xx // per))
        return _finish(img, float(rng.uniform(95.0, 140.0)), 40.0)
    if kind == "roof":
        rh, tw = int(rng.choice([16, 32])), int(rng.choice([16, 32]))
        shift = ((yy // rh) % 2) * (tw // 2)
        img += np.where(((yy % rh) < 2) | (((xx + shift) % tw) < 2), -0.8, 0.0)
        return _finish(img, float(rng.uniform(60.0, 110.0)), 40.0)
    if kind == "crate":
        per = int(rng.choice([64, 128]))
        img += np.where(((xx % per) < 6) | ((yy % per) < 6) | (np.abs((xx % per) - (yy % per)) < 4), 0.7, 0.0)
        _blobs(rng, img, 80, (2.0, 8.0), (-0.6, 0.6))
        return _finish(img, float(rng.uniform(100.0, 160.0)), 45.0)
    # "post"
    img += 0.3 * np.sin(2 * np.pi * yy * 24 / size)
    return _finish(img, float(rng.uniform(60.0, 120.0)), 35.0)


# -- the street -------------------------------------------------------------------------
def _min_distance(pl: TexturedPlane, pts: np.ndarray) -> float:
    """Smallest distance from points ``(n, 3)`` to the (finite) rectangle ``pl``."""
    d = pts - pl.origin
    s = np.clip(d @ pl.e1, 0.0, pl.size[0])  # type: ignore[index]
    t = np.clip(d @ pl.e2, 0.0, pl.size[1])  # type: ignore[index]
    closest = pl.origin + s[:, None] * pl.e1 + t[:, None] * pl.e2
    return float(np.linalg.norm(pts - closest, axis=1).min())


def street_scene(rng: np.random.Generator, level_poses: np.ndarray, cam_pos: np.ndarray, turns: list[TurnSpec],
                 motions: np.ndarray, p: dict, ground_y: float, wall_extra: float = 0.0) -> list[TexturedPlane]:
    """The street scene (module docstring) around the path of ``level_poses``.

    ``cam_pos``: ``(N, 3)`` camera positions (for the clearance); ``motions``: planned planar
    motions (the clearance is at least 1.5 steps); ``p`` holds ``ppm``, ``street_half_width``,
    ``clearance``. With ``wall_extra = 0`` and a level flight the draws and planes are those of
    version 1.
    """
    ppm, h, W = p["ppm"], ground_y, p["street_half_width"]
    bank = [_make_texture(rng, 512, kind) for kind in ("facade", "facade", "brick", "noise", "facade", "blocks")]
    planes = [
        TexturedPlane(origin=np.array([0.0, h, 0.0]), e1=np.array([1.0, 0.0, 0.0]), e2=np.array([0.0, 0.0, 1.0]),
                      size=None, texture=_make_texture(rng, 1024, "ground"), ppm=ppm,
                      offset=tuple(rng.uniform(0, 1024, 2)), kind="ground")
    ]
    pos = level_poses[:, :3, 3].copy()
    pos[:, 1] = 0.0  # the path's footprint; walls stand on the ground y = h
    n = len(level_poses)
    # straight runs [a, b] (frame indices of equal heading) between the turns
    runs, a = [], 0
    for t in turns:
        runs.append((a, t.start - 1))
        a = t.stop - 1
    if a < n - 1:
        runs.append((a, n - 1))
    candidates: list[TexturedPlane] = []

    def wall(start: np.ndarray, along: np.ndarray, length: float) -> TexturedPlane:
        top = float(rng.uniform(4.0, 12.0)) + wall_extra  # wall height above the ground
        return TexturedPlane(origin=start + np.array([0.0, h - top, 0.0]), e1=along, e2=np.array([0.0, 1.0, 0.0]),
                             size=(length, top), texture=bank[int(rng.integers(len(bank)))], ppm=ppm,
                             offset=tuple(rng.uniform(0, 512, 2)), kind="wall")

    for a, b in runs:
        R = level_poses[a, :3, :3]
        fwd, right = R[:, 2].copy(), R[:, 0].copy()
        L = float((pos[b] - pos[a]) @ fwd)
        back = 10.0 if a == 0 else 1.0
        ahead = 40.0 if b == n - 1 else 0.0
        nxt = next((t for t in turns if t.start >= b), None)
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
            top = float(rng.uniform(6.0, 14.0)) + wall_extra
            span = W + 1.0
            o = pos[b] + D * fwd - span * right + np.array([0.0, h - top, 0.0])
            candidates.append(TexturedPlane(origin=o, e1=right, e2=np.array([0.0, 1.0, 0.0]), size=(2 * span, top),
                                            texture=bank[int(rng.integers(len(bank)))], ppm=ppm,
                                            offset=tuple(rng.uniform(0, 512, 2)), kind="facade"))
    margin = max(p["clearance"], 1.5 * float(np.nanmax(np.abs(motions[1:, 1]), initial=0.0)))
    for pl in candidates:
        if _min_distance(pl, cam_pos) >= margin:
            planes.append(pl)
    return planes


# -- the field --------------------------------------------------------------------------
def _vplane(center: np.ndarray, along: np.ndarray, width: float, top_y: float, height: float, tex: np.ndarray,
            ppm: float, rng: np.random.Generator, kind: str, shape: str = "rect") -> TexturedPlane:
    """A vertical plane of ``width`` x ``height`` centred on ``center`` (x, z) along ``along``."""
    o = np.array([center[0], top_y, center[2]]) - 0.5 * width * along
    return TexturedPlane(origin=o, e1=along, e2=_DOWN.copy(), size=(width, height), texture=tex, ppm=ppm,
                         offset=tuple(rng.uniform(0, tex.shape[0], 2)), kind=kind, shape=shape)


def _box_planes(c: np.ndarray, a: np.ndarray, la: float, lb: float, height: float, ground_y: float,
                tex: np.ndarray, ppm: float, rng: np.random.Generator, kind: str, top: bool = True) -> list[TexturedPlane]:
    """Four sides (and the top) of a box standing on the ground: centre ``c``, axis ``a`` (unit, xz)."""
    b = np.array([-a[2], 0.0, a[0]])
    top_y = ground_y - height
    out = []
    for axis, other, l_axis, l_other in ((a, b, la, lb), (b, a, lb, la)):
        for side in (-0.5, 0.5):
            out.append(_vplane(c + side * l_other * other, axis, l_axis, top_y, height, tex, ppm, rng, kind))
    if top:
        o = np.array([c[0], top_y, c[2]]) - 0.5 * la * a - 0.5 * lb * b
        out.append(TexturedPlane(origin=o, e1=a, e2=b, size=(la, lb), texture=tex, ppm=ppm,
                                 offset=tuple(rng.uniform(0, tex.shape[0], 2)), kind=kind))
    return out


def field_scene(rng: np.random.Generator, level_poses: np.ndarray, cam_pos: np.ndarray, p: dict,
                ground_y: float) -> list[TexturedPlane]:
    """The open field (module docstring) around the path of ``level_poses``.

    ``cam_pos``: ``(N, 3)`` camera positions; ``p`` holds ``ppm`` and ``clearance``.
    """
    ppm = p["ppm"]
    macro, detail = field_macro_texture(rng), grass_texture(rng)
    ground = TexturedPlane(origin=np.array([0.0, ground_y, 0.0]), e1=np.array([1.0, 0.0, 0.0]),
                           e2=np.array([0.0, 0.0, 1.0]), size=None, texture=macro, ppm=0.15 * ppm,
                           offset=tuple(rng.uniform(0, macro.shape[0], 2)), kind="ground",
                           overlays=(TextureLayer(detail, 1.2 * ppm, tuple(rng.uniform(0, detail.shape[0], 2)), 1.0),))
    oppm = 1.5 * ppm
    tex = {k: [_object_texture(rng, k) for _ in range(2)] for k in ("foliage", "planks", "roof", "crate", "post")}
    pick = lambda k: tex[k][int(rng.integers(2))]  # noqa: E731
    path = cam_pos[:, [0, 2]]
    n = len(level_poses)
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    want = int(length / 7.0) + 6
    clear = p["clearance"] + 1.5
    placed: list[tuple[float, float, float]] = []  # footprints (x, z, r) of the objects so far
    planes = [ground]

    def free(feet: list[tuple[float, float, float]]) -> bool:
        for x, z, r in feet:
            if np.min(np.hypot(path[:, 0] - x, path[:, 1] - z)) < r + clear:
                return False
            if any(np.hypot(x - x2, z - z2) < r + r2 + 0.5 for x2, z2, r2 in placed):
                return False
        return True

    count, attempts = 0, 0
    while count < want and attempts < 12 * want:
        attempts += 1
        k = int(rng.integers(n))
        R = level_poses[k, :3, :3]
        fwd, right = R[:, 2], R[:, 0]
        lateral = 4.0 + 36.0 * float(rng.random()) ** 1.5
        c = cam_pos[k] + (1.0 if rng.random() < 0.5 else -1.0) * lateral * right + float(rng.uniform(-15, 15)) * fwd
        c = np.array([c[0], ground_y, c[2]])
        ang = float(rng.uniform(0, np.pi))
        a = np.array([np.cos(ang), 0.0, np.sin(ang)])
        b = np.array([-a[2], 0.0, a[0]])
        kind = str(rng.choice(["box", "fence", "tree", "hut"], p=[0.35, 0.2, 0.3, 0.15]))
        if kind == "box":
            la, lb, hh = rng.uniform(0.6, 2.5), rng.uniform(0.6, 2.5), rng.uniform(0.5, 2.5)
            feet = [(c[0], c[2], 0.5 * float(np.hypot(la, lb)))]
            if not free(feet):
                continue
            planes += _box_planes(c, a, la, lb, hh, ground_y, pick("crate"), oppm, rng, "box")
        elif kind == "fence":
            m, gap = int(rng.integers(4, 10)), float(rng.uniform(2.5, 4.0))
            w, hh = float(rng.uniform(0.12, 0.25)), float(rng.uniform(1.2, 2.2))
            centers = [c + (j - 0.5 * (m - 1)) * gap * a for j in range(m)]
            feet = [(q[0], q[2], w) for q in centers]
            if not free(feet):
                continue
            t = pick("post")
            for q in centers:
                planes += [_vplane(q, a, w, ground_y - hh, hh, t, oppm, rng, "post"),
                           _vplane(q, b, w, ground_y - hh, hh, t, oppm, rng, "post")]
        elif kind == "tree":
            hh = float(rng.uniform(4.0, 11.0))
            w = hh * float(rng.uniform(0.35, 0.6))
            feet = [(c[0], c[2], 0.5 * w)]
            if not free(feet):
                continue
            t = pick("foliage")
            planes += [_vplane(c, a, w, ground_y - hh, hh, t, oppm, rng, "tree", "tree"),
                       _vplane(c, b, w, ground_y - hh, hh, t, oppm, rng, "tree", "tree")]
        else:
            la, lb = float(rng.uniform(3.0, 6.0)), float(rng.uniform(2.5, 4.5))
            hw, hr, oh = float(rng.uniform(2.2, 3.0)), float(rng.uniform(1.0, 2.0)), 0.3
            feet = [(c[0], c[2], 0.5 * float(np.hypot(la, lb)) + oh)]
            if not free(feet):
                continue
            planes += _box_planes(c, a, la, lb, hw, ground_y, pick("planks"), oppm, rng, "hut", top=False)
            eave_y, ridge_y = ground_y - hw, ground_y - hw - hr
            roof_tex = pick("roof")
            for side in (-1.0, 1.0):  # roof planes from the eaves (overhanging) up to the ridge along a
                eave = np.array([c[0], eave_y, c[2]]) + side * (0.5 * lb + oh) * b - (0.5 * la + oh) * a
                ridge = np.array([c[0], ridge_y, c[2]]) - (0.5 * la + oh) * a
                up = ridge - eave
                slope = float(np.linalg.norm(up))
                planes.append(TexturedPlane(origin=eave, e1=a.copy(), e2=up / slope, size=(la + 2 * oh, slope),
                                            texture=roof_tex, ppm=oppm, offset=tuple(rng.uniform(0, 512, 2)),
                                            kind="hut"))
            for side in (-0.5, 0.5):  # triangular gables at both ends
                planes.append(_vplane(c + side * la * a, b, lb, ridge_y, hr, pick("planks"), oppm, rng, "hut", "gable"))
        placed += feet
        count += 1
    return planes
