"""Image-file sequences: the shared base of the file loaders, and a plain image folder.

``ImageListSequence`` is a ``Sequence`` over a list of image files (KITTI, ASL, TUM
RGB-D and image folders all are). It reads frames with OpenCV as 2-D ``uint8`` gray
(colour -> gray by ``cv2.cvtColor``; 16-bit -> 8-bit by /257, i.e. full range), and
raises ``DataError`` naming the file when a frame cannot be decoded. A JPEG without
its end-of-image marker counts as truncated (OpenCV would silently return a partly
grey image).

Ground truth that is associated by timestamp (ASL, TUM RGB-D, image folder + TUM
poses) follows one policy: each frame takes the nearest ground-truth pose within the
tolerance; if every frame has one, ``poses`` is set; if only some have one, ``poses``
is ``None`` and ``ground_truth_note`` says how many frames lack ground truth and which
``--frames`` range is covered — selecting a fully covered range with ``select`` (what
``--frames`` does) brings the poses back. If no frame associates at all the ground
truth belongs to another recording: that is a ``DataError``.

``ImageFolderSequence`` decisions:

- images are the files with extension png, jpg, jpeg, bmp, tif, tiff (any case),
  sorted by name in natural order (``img2`` before ``img10``; the same as plain sorting
  for zero-padded names);
- frame timestamps come from ``times.txt`` in the folder (or in its parent, the KITTI
  layout; at least one line per image, extra lines ignored), else from the file names
  when every name is a timestamp (a number with a decimal point, or >= 1e8: ASL-style
  nanoseconds when > 1e12, else seconds; zero-padded frame numbers are not), else
  ``i / rate_hz``;
- a KITTI pose file needs one pose per image (a longer one is cut to the images, a
  shorter one is an error); a TUM file is associated by timestamp when the frames have
  real timestamps (tolerance: half the median frame period), else taken in order (it
  then needs one pose per image and provides the frame timestamps);
- poses are re-based so that the first frame's pose is the identity;
- calibration only when given (``calib=``: KITTI ``calib.txt`` P0, YAML fx fy cx cy,
  or ASL ``sensor.yaml``); otherwise the assumed default pinhole of
  ``sparsenav.data.calib.default_camera`` (``camera_source == "assumed"``).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from sparsenav.data.base import Sequence
from sparsenav.data.calib import default_camera, load_calibration
from sparsenav.errors import DataError
from sparsenav.geometry import inv_se3
from sparsenav.io.lines import read_lines
from sparsenav.io.posefiles import detect_pose_format, read_kitti_poses, read_tum_poses

__all__ = [
    "IMAGE_EXTENSIONS", "read_gray", "image_size", "natural_key", "list_images",
    "ImageListSequence", "ImageFolderSequence", "associate_nearest", "read_times_txt", "rebase_poses",
]

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def read_gray(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as a 2-D uint8 gray array; ``DataError`` naming the file if it cannot be."""
    import cv2

    p = Path(path)
    try:
        buf = np.fromfile(p, dtype=np.uint8)
    except OSError as e:
        raise DataError(f"Image {p} cannot be read ({e.strerror or 'no such file'}).") from None
    if p.suffix.lower() in (".jpg", ".jpeg") and b"\xff\xd9" not in buf[-64:].tobytes():
        raise DataError(f"Image {p} is truncated (no JPEG end marker).")
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    if img is None:
        raise DataError(f"Image {p} cannot be decoded (truncated or not an image).")
    if img.ndim == 3:
        if img.shape[2] == 1:
            img = img[:, :, 0]
        elif img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
        else:
            raise DataError(f"Image {p} has {img.shape[2]} channels; expected 1, 3 or 4.")
    if img.dtype == np.uint16:
        img = ((img.astype(np.uint32) + 128) // 257).astype(np.uint8)
    elif img.dtype != np.uint8:
        raise DataError(f"Image {p} has pixel type {img.dtype}; expected 8 or 16 bit.")
    return np.ascontiguousarray(img)


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """``(width, height)`` of an image file (decodes it)."""
    img = read_gray(path)
    return int(img.shape[1]), int(img.shape[0])


_DIGITS = re.compile(r"(\d+)")


def natural_key(name: str) -> tuple:
    return tuple(int(t) if t.isdigit() else t.lower() for t in _DIGITS.split(name))


def list_images(folder: Path) -> list[Path]:
    """Image files of ``folder`` in natural name order."""
    if not folder.is_dir():
        raise DataError(f"Image folder {folder} does not exist.")
    files = [f for f in folder.iterdir() if f.suffix.lower() in IMAGE_EXTENSIONS and f.is_file()]
    if not files:
        raise DataError(f"Image folder {folder} holds no images ({', '.join(e[1:] for e in IMAGE_EXTENSIONS)}).")
    return sorted(files, key=lambda f: natural_key(f.name))


def read_times_txt(path: Path, n: int) -> np.ndarray:
    """First ``n`` timestamps (s) of a one-number-per-line file (KITTI ``times.txt``)."""
    lines = read_lines(path, "Timestamp file")
    vals = []
    for k, s in lines:
        try:
            vals.append(float(s.split()[0]))
        except ValueError:
            raise lines.error(k, f"not a timestamp: {s[:40]!r}.") from None
        if len(vals) == n:
            break
    if len(vals) < n:
        raise DataError(f"Timestamp file {path} has {len(vals)} timestamps for {n} images.")
    t = np.asarray(vals, float)
    if np.any(np.diff(t) <= 0):
        k = int(np.nonzero(np.diff(t) <= 0)[0][0]) + 1
        raise DataError(f"Timestamp file {path}: timestamp {k + 1} does not increase.")
    return t


def rebase_poses(poses: np.ndarray, ref: int = 0) -> np.ndarray:
    """Express poses in the frame of pose ``ref`` (which becomes the identity)."""
    return inv_se3(poses[ref])[None] @ poses


def associate_nearest(t_frames: np.ndarray, t_ref: np.ndarray, tolerance: float) -> tuple[np.ndarray, np.ndarray]:
    """For each frame time, the index of the nearest reference time and whether it is within ``tolerance``."""
    t_ref = np.asarray(t_ref, float)
    t_frames = np.asarray(t_frames, float)
    j = np.clip(np.searchsorted(t_ref, t_frames), 1, len(t_ref) - 1) if len(t_ref) > 1 else np.zeros(len(t_frames), int)
    if len(t_ref) > 1:
        left_closer = np.abs(t_frames - t_ref[j - 1]) <= np.abs(t_ref[j] - t_frames)
        j = np.where(left_closer, j - 1, j)
    ok = np.abs(t_ref[j] - t_frames) <= tolerance
    return j, ok


def _ranges(mask: np.ndarray) -> list[tuple[int, int]]:
    """Maximal runs ``[a, b)`` where ``mask`` is true."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0].tolist(), np.nonzero(d == -1)[0].tolist()))


class ImageListSequence(Sequence):
    """A ``Sequence`` over image files; subclasses fill the attributes in ``__init__``."""

    kind = "images"

    def __init__(self) -> None:
        super().__init__()
        self.files: list[Path] = []
        self.poses = None
        self.ground_truth_path: str | None = None
        self.ground_truth_note: str | None = None
        self.camera_source = "assumed"
        self._gt_full: np.ndarray | None = None
        self._gt_ok: np.ndarray | None = None

    def _num_frames(self) -> int:
        return len(self.files)

    def _read(self, i: int) -> np.ndarray:
        img = read_gray(self.files[i])
        if img.shape != (self.camera.height, self.camera.width):
            raise DataError(
                f"Image {self.files[i]} is {img.shape[1]}x{img.shape[0]}, "
                f"but the sequence is {self.camera.width}x{self.camera.height}."
            )
        return img

    def frame_path(self, i: int) -> str | None:
        return str(self.files[self._offset + i])

    def _make_cache_key(self, root: Path, extra: str, meta_files: list[Path | None]) -> str:
        def mt(p: Path | None) -> str:
            try:
                return str(p.stat().st_mtime_ns) if p is not None else "-"
            except OSError:
                return "-"

        stamps = ",".join(mt(p) for p in [self.files[0], self.files[-1], *meta_files])
        return f"{self.kind}|{root.resolve()}|{extra}|n={len(self.files)}|{stamps}"

    def _set_ground_truth(self, gt_full: np.ndarray, ok: np.ndarray, path: str) -> None:
        """Apply the coverage policy (module docstring) to associated camera poses."""
        n = len(ok)
        if not ok.any():
            raise DataError(f"Ground truth {path} has no pose near any frame time.")
        first = int(np.argmax(ok))
        full = np.full((n, 4, 4), np.nan)
        full[ok] = inv_se3(gt_full[first])[None] @ gt_full[ok]
        self.ground_truth_path = path
        self._gt_full, self._gt_ok = full, ok
        if ok.all():
            self.poses = full
            self.ground_truth_note = None
        else:
            self.poses = None
            self.ground_truth_note = self._coverage_note(ok, 0)

    def _coverage_note(self, ok: np.ndarray, offset: int) -> str:
        runs = _ranges(ok)
        missing = [(a, b) for a, b in _ranges(~ok)]
        miss_txt = ", ".join(f"{a + offset}" if b - a == 1 else f"{a + offset}-{b - 1 + offset}" for a, b in missing[:4])
        if len(missing) > 4:
            miss_txt += ", ..."
        a, b = max(runs, key=lambda r: r[1] - r[0]) if runs else (0, 0)
        hint = f"; the longest covered range is --frames {a + offset}:{b + offset}" if runs else ""
        return (f"ground truth {self.ground_truth_path} misses {int((~ok).sum())} of {len(ok)} frames "
                f"(frames {miss_txt}){hint}")

    def select(self, start: int | None, stop: int | None) -> Sequence:
        view = super().select(start, stop)
        if self._gt_ok is not None and self.poses is None:
            o, n = view._offset, len(view)
            ok = self._gt_ok[o:o + n]
            if ok.all():
                view.poses = self._gt_full[o:o + n]
                view.ground_truth_note = None
            else:
                view.ground_truth_note = self._coverage_note(ok, o)
        return view


class ImageFolderSequence(ImageListSequence):
    """A folder of images, with optional KITTI/TUM poses and calibration (see module docstring)."""

    kind = "images"

    def __init__(self, dir: str | os.PathLike, poses: str | os.PathLike | None = None,
                 calib: str | os.PathLike | None = None, rate_hz: float = 10.0) -> None:
        super().__init__()
        folder = Path(dir)
        if rate_hz <= 0:
            raise DataError(f"The frame rate must be positive, got {rate_hz}.")
        self.files = list_images(folder)
        n = len(self.files)
        w, h = image_size(self.files[0])
        self.name = f"images/{folder.resolve().name}"

        times_file = next((p for p in (folder / "times.txt", folder.parent / "times.txt") if p.is_file()), None)
        real_times = True
        if times_file is not None:
            self.timestamps = read_times_txt(times_file, n)
            self.timestamps_source = str(times_file)
        else:
            stamps = self._timestamps_from_names()
            if stamps is not None:
                self.timestamps = stamps
                self.timestamps_source = "file names"
            else:
                self.timestamps = np.arange(n) / float(rate_hz)
                self.timestamps_source = f"assumed {rate_hz:g} Hz"
                real_times = False

        if calib is not None:
            self.camera = load_calibration(calib, w, h)
            self.camera_source = str(calib)
        else:
            self.camera = default_camera(w, h)
            self.camera_source = "assumed"

        if poses is not None:
            self._load_poses(Path(poses), real_times, n)

        self.cache_key = self._make_cache_key(
            folder, "", [times_file, Path(poses) if poses else None, Path(calib) if calib else None]
        )

    def _timestamps_from_names(self) -> np.ndarray | None:
        stems = [f.stem for f in self.files]
        try:
            v = np.array([float(s) for s in stems])
        except ValueError:
            return None
        # a zero-padded frame number (000042.png) is not a time: require a decimal point
        # (TUM style, 1305031102.175304) or an epoch-sized value (seconds or nanoseconds)
        if not all("." in s for s in stems) and v.min() < 1e8:
            return None
        if len(v) > 1 and np.any(np.diff(v) <= 0):
            return None
        return v / 1e9 if v.min() > 1e12 else v

    def _load_poses(self, path: Path, real_times: bool, n: int) -> None:
        fmt = detect_pose_format(path)
        if fmt == "kitti":
            P = read_kitti_poses(path)
            if len(P) < n:
                raise DataError(f"Pose file {path} has {len(P)} poses for {n} images.")
            self.poses = rebase_poses(P[:n])
            self.ground_truth_path = str(path)
            return
        t, P = read_tum_poses(path)
        if not real_times:
            if len(P) < n:
                raise DataError(f"Pose file {path} has {len(P)} poses for {n} images (taken in order).")
            self.poses = rebase_poses(P[:n])
            self.timestamps = t[:n]
            self.timestamps_source = str(path)
            self.ground_truth_path = str(path)
            return
        dt = np.median(np.diff(self.timestamps)) if n > 1 else 0.1
        j, ok = associate_nearest(self.timestamps, t, 0.5 * dt)
        if not ok.any():
            raise DataError(
                f"Pose file {path} ({t[0]:.3f}..{t[-1]:.3f} s) has no pose within {0.5 * dt:.3g} s of any "
                f"frame time ({self.timestamps[0]:.3f}..{self.timestamps[-1]:.3f} s)."
            )
        self._set_ground_truth(P[j], ok, str(path))
