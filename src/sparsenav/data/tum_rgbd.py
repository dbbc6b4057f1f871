"""TUM RGB-D sequences (``rgbd_dataset_freiburgN_*`` folders).

``DIR/rgb.txt`` (``timestamp filename`` per line, ``#`` comments), the colour images it
lists (read as gray), and optionally ``DIR/groundtruth.txt`` (TUM format: the pose of
the colour camera's optical centre in the motion-capture world, so no body-to-camera
transform is needed).

Decisions:

- intrinsics: a calibration file when given (``calib=``, any format of
  ``sparsenav.data.calib.load_calibration``), else the Freiburg defaults chosen from
  ``freiburg1``/``freiburg2``/``freiburg3`` (or ``fr1``..``fr3``) in the folder name (values
  in ``sparsenav.data.calib``), else the assumed default pinhole;
- association: nearest ground-truth timestamp per frame within ``tolerance_s``
  (default 0.02 s, the TUM tools' default); partial coverage follows the policy of
  ``sparsenav.data.folder``; poses are re-based so the first frame is the identity;
- ``name`` is ``tum/<folder name>``.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from sparsenav.data.calib import default_camera, freiburg_camera, load_calibration
from sparsenav.data.folder import ImageListSequence, associate_nearest, image_size
from sparsenav.errors import DataError
from sparsenav.io.lines import read_lines
from sparsenav.io.posefiles import read_tum_poses

__all__ = ["TumRgbdSequence", "read_tum_file_list", "freiburg_of"]

_FR = re.compile(r"(?:freiburg|fr)([123])(?![0-9])", re.IGNORECASE)


def freiburg_of(folder_name: str) -> str | None:
    m = _FR.search(folder_name)
    return f"freiburg{m.group(1)}" if m else None


def read_tum_file_list(path: Path) -> tuple[np.ndarray, list[str]]:
    """``(timestamps s, relative filenames)`` of a TUM ``rgb.txt`` / ``depth.txt``."""
    lines = read_lines(path, "Image list")
    stamps, names = [], []
    for k, s in lines:
        parts = s.split()
        if len(parts) < 2:
            raise lines.error(k, f"expected 'timestamp filename', found {s[:60]!r}.")
        try:
            stamps.append(float(parts[0]))
        except ValueError:
            raise lines.error(k, f"timestamp {parts[0][:30]!r} is not a number.") from None
        names.append(parts[1])
    if not stamps:
        raise DataError(f"Image list {path} lists no images.")
    t = np.asarray(stamps, float)
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        raise DataError(f"Image list {path}: timestamp of image {bad[0] + 2} does not increase.")
    return t, names


class TumRgbdSequence(ImageListSequence):
    """A TUM RGB-D recording (colour stream as gray); see module docstring."""

    kind = "tum"

    def __init__(self, dir: str | os.PathLike, tolerance_s: float = 0.02,
                 calib: str | os.PathLike | None = None) -> None:
        super().__init__()
        root = Path(dir)
        if not root.is_dir():
            raise DataError(f"TUM RGB-D folder {root} does not exist.")
        if tolerance_s <= 0:
            raise DataError(f"The association tolerance must be positive, got {tolerance_s}.")
        lst = root / "rgb.txt"
        t, names = read_tum_file_list(lst)
        self.files = [root / n for n in names]
        missing = [f for f in self.files if not f.is_file()]
        if missing:
            raise DataError(f"{len(missing)} of the {len(names)} images listed in {lst} are missing, e.g. {missing[0]}.")
        self.timestamps = t
        self.tolerance_s = float(tolerance_s)
        self.name = f"tum/{root.resolve().name}"

        w, h = image_size(self.files[0])
        fr = freiburg_of(root.resolve().name)
        if calib is not None:
            self.camera = load_calibration(calib, w, h)
            self.camera_source = str(calib)
        elif fr is not None:
            cam = freiburg_camera(fr, w, h)
            if (w, h) != (640, 480):
                raise DataError(f"{root} looks like TUM {fr} but its images are {w}x{h}, not 640x480; give --calib.")
            self.camera = cam
            self.camera_source = f"TUM {fr} defaults"
        else:
            self.camera = default_camera(w, h)
            self.camera_source = "assumed"

        gt = root / "groundtruth.txt"
        if gt.is_file():
            t_gt, P = read_tum_poses(gt)
            j, ok = associate_nearest(t, t_gt, self.tolerance_s)
            if not ok.any():
                raise DataError(f"Ground truth {gt} ({t_gt[0]:.3f}..{t_gt[-1]:.3f} s) has no pose within "
                                f"{self.tolerance_s:.3g} s of any frame ({t[0]:.3f}..{t[-1]:.3f} s).")
            self._set_ground_truth(P[j], ok, str(gt))
        else:
            self.ground_truth_note = f"no {gt}"
        self.cache_key = self._make_cache_key(root, "", [lst, gt if gt.is_file() else None,
                                                         Path(calib) if calib else None])
