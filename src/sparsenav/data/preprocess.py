"""Preprocessing (paper section 2: gray, undistort, resize to 200x200), cached frames,
K1 stacks, regression targets and augmentation.

``Preprocessor(cfg, camera)`` is the per-frame transform shared by offline sequences
and live streams: colour -> gray, undistortion with the source's calibration
(``cv2.initUndistortRectifyMap`` for ``radtan``, ``cv2.fisheye.initUndistortRectifyMap``
for ``equidistant``; the maps are built once per camera and the new camera matrix is
the original K, so the intrinsics stay those of the calibration), then
``cv2.INTER_AREA`` resize to ``cfg.width x cfg.height`` (with ``cfg.resize: halve_area``, an option
of the motion front-end, ``motion.resize``, after exact 2x2 halvings while the frame is at least twice
that size: ``Preprocessor.halvings``). ``output_camera`` is the
pinhole model of the resized image (``CameraModel.scaled``). The resize runs in
:class:`sparsenav.data.area_resize.AreaResize`: the same bytes as ``cv2.resize`` with
``INTER_AREA`` (checked against it once per frame size), about 6x faster.

``prepare(seq, cfg)`` reads every frame once (only the current full-resolution frame is
held), keeps the small images in a ``PreparedSequence`` and caches them on disk
(``cfg.cache_dir``, else ``$SPARSENAV_CACHE``, else ``~/.cache/sparsenav``) as ``.npz``
named by the sha1 of the sequence's ``cache_key``, its source frame numbers, the
preprocessing settings, the raw calibration and ``CACHE_VERSION``. A damaged or
mismatching cache file is ignored with a warning and rebuilt. An in-process LRU memo
(``MEMO_SIZE`` entries, independent of ``cfg.cache``) returns the same object for a
repeated call; its image array is read-only.

Decisions:
- Only the images are cached; timestamps, poses and names always come from the
  sequence itself (cheap, and never stale).
- ``cfg.cache = False`` turns off the disk cache only, not the in-process memo.
- Frames of 16-bit depth are reduced to 8 bits (``>> 8``); other dtypes are rejected.
- A frame whose size differs from the calibration's is a ``DataError`` (the
  undistortion maps and the intrinsics would not fit it).
- ``mirrored()`` also mirrors the principal point (``cx -> W - 1 - cx``).
- ``reversed()`` plays the frames backwards; timestamps become ``t0 + (t_end - t)``
  (increasing again). Each motion becomes the inverse of the original step, i.e.
  ``(dx, dz, yaw) -> -(R(yaw)^T (dx, dz), yaw)``: negated up to the rotation of the
  translation by the step's own yaw (exactly negated for straight steps).
- ``skipped(k)`` keeps every k-th frame (source frames 0, k, 2k, ...): each step
  becomes the composition of k original steps (about k times the speed).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
import threading
import warnings
from collections import OrderedDict
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from sparsenav.config.data import PreprocessConfig
from sparsenav.config.motion import MotionConfig
from sparsenav.data.base import CameraModel, Sequence
from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import level_from_camera, level_motions, mirror_poses, motions_from_poses
from sparsenav.io.atomic import atomic_save_npz

__all__ = ["Preprocessor", "PreparedSequence", "prepare", "to_gray_uint8", "cache_dir", "cache_path", "clear_memo", "CACHE_VERSION"]

CACHE_VERSION = 1
MEMO_SIZE = 8


def to_gray_uint8(frame: np.ndarray) -> np.ndarray:
    """2-D uint8 gray image from a gray/BGR/BGRA frame of 8 or 16 bits."""
    a = np.asarray(frame)
    if a.dtype == np.uint16:
        a = (a >> 8).astype(np.uint8)
    elif a.dtype != np.uint8:
        raise DataError(f"Frames must be 8- or 16-bit images, got dtype {a.dtype}.")
    if a.ndim == 3 and a.shape[2] == 1:
        a = a[:, :, 0]
    if a.ndim == 3 and a.shape[2] == 3:
        a = cv2.cvtColor(a, cv2.COLOR_BGR2GRAY)
    elif a.ndim == 3 and a.shape[2] == 4:
        a = cv2.cvtColor(a, cv2.COLOR_BGRA2GRAY)
    elif a.ndim != 2:
        raise DataError(f"Frames must be gray or colour images, got an array of shape {a.shape}.")
    return a


class Preprocessor:
    """Per-frame transform: gray -> undistort (once-built maps) -> INTER_AREA resize.

    ``resize_kernel``: ``AreaResize`` with its compiled kernel (default), or with its sparse products
    (``compiled=False``: the same bytes, about 0.05 ms slower a frame, but no numba: the streaming loop
    of a model that reads motion alone uses it, so that its process never loads numba and LLVM, ~70 MB).
    """

    def __init__(self, cfg: PreprocessConfig, camera: CameraModel, resize_kernel: bool = True) -> None:
        self.cfg = cfg
        self.camera = camera
        self.resize_kernel = bool(resize_kernel)
        self.maps: tuple[np.ndarray, np.ndarray] | None = None
        self._resize = None  # built at the first frame (the size is checked there)
        dist = np.asarray(camera.dist, float).ravel()
        if cfg.undistort and camera.model != "pinhole" and dist.size and np.any(dist != 0):
            K = np.asarray(camera.K, float)
            size = (int(camera.width), int(camera.height))
            if camera.model == "radtan":
                if dist.size not in (4, 5, 8, 12, 14):
                    raise DataError(f"radtan distortion needs 4, 5, 8, 12 or 14 coefficients, got {dist.size}.")
                self.maps = cv2.initUndistortRectifyMap(K, dist, None, K, size, cv2.CV_32FC1)
            elif camera.model == "equidistant":
                if dist.size != 4:
                    raise DataError(f"equidistant (fisheye) distortion needs 4 coefficients, got {dist.size}.")
                self.maps = cv2.fisheye.initUndistortRectifyMap(K, dist.reshape(4, 1), np.eye(3), K, size, cv2.CV_32FC1)
            else:
                raise DataError(f"Unknown camera model {camera.model!r} (expected pinhole, radtan or equidistant).")

    @property
    def output_camera(self) -> CameraModel:
        """Pinhole intrinsics of the output image."""
        return self.camera.scaled(self.cfg.width, self.cfg.height)

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        g = to_gray_uint8(frame)
        h, w = g.shape
        if (w, h) != (self.camera.width, self.camera.height):
            raise DataError(
                f"A {w}x{h} frame does not match the {self.camera.width}x{self.camera.height} camera calibration."
            )
        if self.maps is not None:
            g = cv2.remap(g, self.maps[0], self.maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
        if (w, h) != (self.cfg.width, self.cfg.height):
            halvings = self.halvings(w, h)
            for _ in range(halvings):  # OpenCV's integer-factor path: the exact 2x2 means, rounded
                g = cv2.resize(g, (g.shape[1] // 2, g.shape[0] // 2), interpolation=cv2.INTER_AREA)
            if self._resize is None:
                src = (w >> halvings, h >> halvings)
                if src == (self.cfg.width, self.cfg.height):
                    self._resize = lambda img: img
                else:
                    from sparsenav.data.area_resize import AreaResize

                    self._resize = AreaResize(src, (self.cfg.width, self.cfg.height), compiled=self.resize_kernel)
            g = self._resize(np.ascontiguousarray(g))
        return np.ascontiguousarray(g)

    def halvings(self, width: int, height: int) -> int:
        """How many times ``resize: halve_area`` halves a ``width`` x ``height`` frame before the area shrink: while
        both sides are even and at least twice the output's (0 for ``resize: area``). The halving is an exact 2x2
        mean, so the pixel grid maps as the one-step shrink's does (``CameraModel.scaled`` holds for both); the
        area shrink after it weighs a partly covered pair of pixels as a pair, which blurs edges by up to a
        quarter of an output pixel more than one INTER_AREA step."""
        if self.cfg.resize != "halve_area":
            return 0
        k = 0
        w, h = int(width), int(height)
        while w % 2 == 0 and h % 2 == 0 and w >= 2 * self.cfg.width and h >= 2 * self.cfg.height:
            w, h, k = w // 2, h // 2, k + 1
        return k


@dataclass
class PreparedSequence:
    """Preprocessed frames of a sequence with its ground truth (frame-aligned arrays)."""

    name: str
    images: np.ndarray  # (N, H, W) uint8
    timestamps: np.ndarray  # (N,)
    poses: np.ndarray | None  # (N, 4, 4) camera-to-world or None
    camera: CameraModel  # intrinsics of the preprocessed images
    raw_camera: CameraModel
    source_index: np.ndarray  # (N,) original frame numbers
    #: the same frames at the motion front-end's working size (``prepare(..., motion=cfg)``), or None
    motion: PreparedSequence | None = None
    #: per-frame camera height above the ground (N,) in metres, or None (``Sequence.heights``)
    heights: np.ndarray | None = None
    #: per-frame body attitude (N, 3) roll, pitch, yaw in radians, or None (``Sequence.attitudes``)
    attitudes: np.ndarray | None = None
    #: the camera's downward tilt from the body's forward axis, radians
    camera_tilt: float = 0.0
    #: where the heights come from (``Sequence.height_source``)
    height_source: str = ""

    def __len__(self) -> int:
        return int(len(self.images))

    @property
    def has_ground_truth(self) -> bool:
        return self.poses is not None

    def level_rotations(self) -> np.ndarray | None:
        """Per frame the rotation from the camera to its level frame ``(N,3,3)`` (``geometry.level_from_camera``),
        or None when the source gives no attitude (a level camera)."""
        if self.attitudes is None:
            return None
        return level_from_camera(np.asarray(self.attitudes, float), float(self.camera_tilt))

    def targets(self) -> np.ndarray:
        """Frame-aligned regression targets ``(N, 3)`` = (dx, dz, yaw); row 0 is NaN.

        With attitudes, the planar motion of the level frames (``geometry.level_motions``), as the
        paper's planar trajectory of a camera that pitches and rolls."""
        if self.poses is None:
            raise DataError(f"Sequence {self.name} has no ground-truth poses, so it has no motion targets.")
        L = self.level_rotations()
        return motions_from_poses(self.poses) if L is None else level_motions(self.poses, L)[0]

    def step_heights(self, default: float | None = None) -> np.ndarray:
        """Frame-aligned ``(N,)`` height of the camera at the start of each motion (row i: frame i-1; row 0 NaN):
        the unit of the motion over height; ``default`` for a sequence without heights (None: NaN)."""
        out = np.full(len(self), np.nan)
        if self.heights is not None:
            out[1:] = np.asarray(self.heights, float)[:-1]
        elif default is not None:
            out[1:] = float(default)
        return out

    def valid_indices(self, k1: int) -> np.ndarray:
        """Frames that have a full stack of ``k1`` frames: ``k1-1 .. N-1``."""
        if k1 < 1:
            raise UsageError(f"K1 must be at least 1, got {k1}.")
        return np.arange(k1 - 1, len(self))

    def stacks(self, k1: int, indices: np.ndarray | None = None, dtype=np.float32) -> np.ndarray:
        """``(n, k1, H, W)`` stacks in [0, 1]; the stack of frame i is frames i-k1+1 .. i."""
        if k1 < 1:
            raise UsageError(f"K1 must be at least 1, got {k1}.")
        idx = self.valid_indices(k1) if indices is None else np.asarray(indices, dtype=np.int64).ravel()
        if idx.size and (idx.min() < k1 - 1 or idx.max() >= len(self)):
            raise UsageError(
                f"Stack frames must lie in {k1 - 1}..{len(self) - 1} for K1={k1} in {self.name}, "
                f"got {int(idx.min())}..{int(idx.max())}."
            )
        frames = idx[:, None] + np.arange(-(k1 - 1), 1)[None, :]
        dtype = np.dtype(dtype)
        lut = np.arange(256, dtype=dtype) / dtype.type(255)  # == uint8.astype(dtype) / 255, one pass
        out = np.empty((len(idx), k1) + self.images.shape[1:], dtype)
        for j in range(len(idx)):  # per sample (not per pixel): no (n, k1, H, W) uint8 temporary
            np.take(lut, self.images[frames[j]], out=out[j])
        return out

    # -- augmentation -------------------------------------------------------------------
    def mirrored(self) -> PreparedSequence:
        """Left-right mirrored copy: dx and yaw negated, dz kept (``geometry.mirror_poses``)."""
        K = np.asarray(self.camera.K, float).copy()
        K[0, 2] = self.camera.width - 1 - K[0, 2]
        return replace(
            self,
            name=self.name + "+mirror",
            images=_readonly(self.images[:, :, ::-1]),
            poses=None if self.poses is None else mirror_poses(self.poses),
            camera=replace(self.camera, K=K),
            motion=None if self.motion is None else self.motion.mirrored(),
            attitudes=None if self.attitudes is None else np.asarray(self.attitudes, float) * np.array([-1.0, 1.0, -1.0]),
        )

    def reversed(self) -> PreparedSequence:
        """Time-reversed copy: each step becomes the inverse of the original one (motion negated)."""
        t = np.asarray(self.timestamps, float)
        return replace(
            self,
            name=self.name + "+reverse",
            images=_readonly(self.images[::-1]),
            timestamps=(t[0] + (t[-1] - t))[::-1] if len(t) else t,
            poses=None if self.poses is None else np.ascontiguousarray(self.poses[::-1]),
            source_index=np.ascontiguousarray(self.source_index[::-1]),
            motion=None if self.motion is None else self.motion.reversed(),
            heights=None if self.heights is None else np.ascontiguousarray(self.heights[::-1]),
            attitudes=None if self.attitudes is None else np.ascontiguousarray(self.attitudes[::-1]),
        )

    def skipped(self, k: int) -> PreparedSequence:
        """Every k-th frame (speed times k)."""
        if k < 1:
            raise UsageError(f"Frame skip must be at least 1, got {k}.")
        if k == 1:
            return self
        return replace(
            self,
            name=f"{self.name}+skip{k}",
            images=_readonly(self.images[::k]),
            timestamps=np.asarray(self.timestamps)[::k],
            poses=None if self.poses is None else np.ascontiguousarray(self.poses[::k]),
            source_index=np.asarray(self.source_index)[::k],
            motion=None if self.motion is None else self.motion.skipped(k),
            heights=None if self.heights is None else np.asarray(self.heights)[::k],
            attitudes=None if self.attitudes is None else np.asarray(self.attitudes)[::k],
        )

    def select(self, a: int | None, b: int | None) -> PreparedSequence:
        """Frames ``a:b`` (slice semantics, non-negative)."""
        n = len(self)
        a = 0 if a is None else a
        b = n if b is None else b
        if a < 0 or b > n or a >= b:
            raise UsageError(f"Frame range {a}:{b} is outside the {n} frames of {self.name}.")
        return replace(
            self,
            name=f"{self.name}[{a}:{b}]",
            images=_readonly(self.images[a:b]),
            timestamps=np.asarray(self.timestamps)[a:b],
            poses=None if self.poses is None else self.poses[a:b],
            source_index=np.asarray(self.source_index)[a:b],
            motion=None if self.motion is None else self.motion.select(a, b),
            heights=None if self.heights is None else np.asarray(self.heights)[a:b],
            attitudes=None if self.attitudes is None else np.asarray(self.attitudes)[a:b],
        )


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


# -- cache ----------------------------------------------------------------------------------
def cache_dir(cfg: PreprocessConfig) -> Path:
    """The cache folder: ``cfg.cache_dir``, else ``$SPARSENAV_CACHE``, else ``~/.cache/sparsenav``."""
    if cfg.cache_dir:
        return Path(cfg.cache_dir).expanduser()
    env = os.environ.get("SPARSENAV_CACHE")
    if env:
        return Path(env).expanduser()
    return Path.home() / ".cache" / "sparsenav"


def _cache_key(seq: Sequence, cfg: PreprocessConfig) -> str:
    cam = seq.camera
    src = np.ascontiguousarray(np.asarray(seq.source_index, dtype=np.int64))
    ident = {
        "version": CACHE_VERSION,
        "seq": str(seq.cache_key),
        "n": int(len(seq)),
        "source_index": hashlib.sha1(src.tobytes()).hexdigest(),
        "width": cfg.width,
        "height": cfg.height,
        "undistort": cfg.undistort,
        **({} if cfg.resize == "area" else {"resize": cfg.resize}),  # the one-step shrink keeps its caches' names
        "camera": {
            "K": np.asarray(cam.K, float).round(9).tolist(),
            "dist": np.asarray(cam.dist, float).round(12).tolist(),
            "model": cam.model,
            "size": [int(cam.width), int(cam.height)],
        },
    }
    return hashlib.sha1(json.dumps(ident, sort_keys=True).encode()).hexdigest()


def cache_path(seq: Sequence, cfg: PreprocessConfig) -> Path:
    """Where ``prepare`` caches ``seq`` under ``cfg``."""
    return cache_dir(cfg) / f"frames-{_cache_key(seq, cfg)}.npz"


_MEMO: OrderedDict[str, PreparedSequence] = OrderedDict()
_MEMO_LOCK = threading.Lock()


def clear_memo() -> None:
    """Forget the in-process memo of prepared sequences."""
    with _MEMO_LOCK:
        _MEMO.clear()


def _load_cached(path: Path, key: str, n: int, cfg: PreprocessConfig) -> np.ndarray | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"][()]))
            images = z["images"]
        if meta.get("version") != CACHE_VERSION or meta.get("key") != key:
            raise ValueError("cache key or version mismatch")
        if images.dtype != np.uint8 or images.shape != (n, cfg.height, cfg.width):
            raise ValueError(f"unexpected array {images.dtype} {images.shape}")
        return images
    except Exception as e:  # noqa: BLE001 - any damage means: rebuild
        warnings.warn(f"Ignoring damaged preprocessing cache {path} ({e.__class__.__name__}: {e}); rebuilding it.",
                      stacklevel=3)
        return None


def prepare(seq: Sequence, cfg: PreprocessConfig, progress: bool = True, motion: MotionConfig | None = None
            ) -> PreparedSequence:
    """Read, preprocess and cache every frame of ``seq`` (see module docstring).

    ``motion``: also prepare the frames at the motion front-end's working size
    (``sparsenav.motion``; undistorted gray, area-resized, cached the same way) as
    ``PreparedSequence.motion``: what a model with motion features needs.
    """
    base = _prepare(seq, cfg, progress)
    if motion is None:
        return base
    w, h = motion.working_size(seq.camera.width, seq.camera.height)
    mcfg = PreprocessConfig(width=w, height=h, undistort=cfg.undistort, resize=motion.resize, cache=cfg.cache,
                            cache_dir=cfg.cache_dir)
    return replace(base, motion=_prepare(seq, mcfg, progress))


def _frame_metadata(seq: Sequence, n: int) -> dict:
    """The per-frame heights and attitude of ``seq`` (checked against its length) and their digest."""
    out: dict = {"heights": None, "attitudes": None, "camera_tilt": float(getattr(seq, "camera_tilt", 0.0) or 0.0),
                 "height_source": str(getattr(seq, "height_source", "") or "")}
    h = hashlib.sha1(repr((out["camera_tilt"], out["height_source"])).encode())
    for name, cols in (("heights", None), ("attitudes", 3)):
        v = getattr(seq, name, None)
        if v is None:
            continue
        a = np.array(v, dtype=float)
        if len(a) != n or (cols is not None and a.shape[1:] != (cols,)):
            raise DataError(f"Sequence {seq.name} has {name} of shape {a.shape} for {n} frames.")
        a.setflags(write=False)
        out[name] = a
        h.update(name.encode())
        h.update(np.ascontiguousarray(a).tobytes())
    out["digest"] = h.hexdigest()
    return out


def _prepare(seq: Sequence, cfg: PreprocessConfig, progress: bool) -> PreparedSequence:
    n = len(seq)
    if n == 0:
        raise DataError(f"Sequence {seq.name} has no frames.")
    key = _cache_key(seq, cfg)
    per_frame = _frame_metadata(seq, n)
    memo_key = key + "|" + per_frame.pop("digest")  # the images are cached by ``key``; the per-frame data come from seq
    with _MEMO_LOCK:
        hit = _MEMO.get(memo_key)
        if hit is not None:
            _MEMO.move_to_end(memo_key)
    if hit is not None:
        return hit
    pre = Preprocessor(cfg, seq.camera)
    path = cache_dir(cfg) / f"frames-{key}.npz"
    images = _load_cached(path, key, n, cfg) if cfg.cache else None
    if images is None:
        images = np.empty((n, cfg.height, cfg.width), np.uint8)
        for i in tqdm(range(n), desc=f"preprocess {seq.name}", unit="frame", file=sys.stderr,
                      disable=not progress, leave=False):
            images[i] = pre(seq.frame(i))
        if cfg.cache:
            meta = {"version": CACHE_VERSION, "key": key, "name": seq.name, "cache_key": str(seq.cache_key)}
            try:
                atomic_save_npz(path, images=images, meta=np.array(json.dumps(meta)))
            except OSError as e:
                warnings.warn(f"Could not write the preprocessing cache {path} ({e}); continuing without it.",
                              stacklevel=2)
    images.setflags(write=False)
    poses = None if seq.poses is None else np.array(seq.poses, dtype=float)
    if poses is not None and len(poses) != n:
        raise DataError(f"Sequence {seq.name} has {len(poses)} poses for {n} frames.")
    out = PreparedSequence(
        name=seq.name,
        images=images,
        timestamps=np.array(seq.timestamps, dtype=float),
        poses=poses,
        camera=pre.output_camera,
        raw_camera=seq.camera,
        source_index=np.array(seq.source_index, dtype=np.int64),
        **per_frame,
    )
    with _MEMO_LOCK:
        _MEMO[memo_key] = out
        _MEMO.move_to_end(memo_key)
        while len(_MEMO) > MEMO_SIZE:
            _MEMO.popitem(last=False)
    return out
