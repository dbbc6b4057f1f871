"""KITTI odometry sequences (official folder layout).

``ROOT/sequences/NN/image_0/*.png`` (or ``image_1..3``), ``ROOT/sequences/NN/calib.txt``
(``P0``..``P3``; the intrinsics of ``image_k`` are the left 3x3 block of ``Pk``),
``ROOT/sequences/NN/times.txt`` and, optionally, ``ROOT/poses/NN.txt``.

Decisions:

- the frames are the PNGs present in the image folder (a partial download is fine);
  the first ``len(images)`` lines of ``times.txt`` and of the pose file are used, and
  either file being shorter than the images is a ``DataError`` naming both counts;
- the poses are taken verbatim from the official file (they already start at the
  identity in the world frame of frame 0); they are not re-based;
- colour cameras (``image_2``/``image_3``) are converted to gray on reading;
- ``sequence`` may be given as ``7``, ``"7"`` or ``"07"`` (numbers are zero-padded to
  two digits); other folder names are used as they are;
- ``heights`` are the recording car's camera height, 1.65 m above the road for every frame
  (``KITTI_CAMERA_HEIGHT``: the sensor setup of Geiger, Lenz, Stiller and Urtasun, "Vision meets
  Robotics: The KITTI Dataset", IJRR 2013, Fig. 3), the scale of the ground-plane motion.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sparsenav.data.calib import read_kitti_calib
from sparsenav.data.folder import ImageListSequence, image_size, list_images, read_times_txt
from sparsenav.errors import DataError, UsageError
from sparsenav.io.posefiles import read_kitti_poses

__all__ = ["KittiSequence", "normalise_sequence_id", "available_sequences", "KITTI_CAMERA_HEIGHT"]

_CAMERAS = {"image_0": "P0", "image_1": "P1", "image_2": "P2", "image_3": "P3"}

#: height of the KITTI cameras above the road, metres (the sensor setup of the KITTI paper, IJRR 2013)
KITTI_CAMERA_HEIGHT = 1.65


def normalise_sequence_id(sequence: str | int) -> str:
    s = str(sequence).strip()
    return f"{int(s):02d}" if s.isdigit() else s


def available_sequences(root: str | os.PathLike) -> list[str]:
    """The sequence folders under ``ROOT/sequences``, sorted (empty when there is none)."""
    d = Path(root) / "sequences"
    if not d.is_dir():
        return []
    return sorted(p.name for p in d.iterdir() if p.is_dir())


def _missing_sequence_message(root: Path, seq: str) -> str:
    if not (root / "sequences").is_dir():
        return f"KITTI root {root} has no sequences/ folder, so sequence {seq} cannot be read (is it the odometry root?)."
    have = available_sequences(root)
    if not have:
        return f"KITTI sequence {seq} is not under {root / 'sequences'}, which holds no sequences."
    return f"KITTI sequence {seq} is not under {root / 'sequences'}; the sequences there are {', '.join(have)}."


class KittiSequence(ImageListSequence):
    """One KITTI odometry sequence; ``name`` is ``kitti/NN`` (``kitti/NN/image_2`` for other cameras)."""

    kind = "kitti"

    def __init__(self, root: str | os.PathLike, sequence: str | int, camera: str = "image_0") -> None:
        super().__init__()
        if camera not in _CAMERAS:
            raise UsageError(f"KITTI camera must be one of {', '.join(_CAMERAS)}, got {camera!r}.")
        root = Path(root)
        seq = normalise_sequence_id(sequence)
        if not root.is_dir():
            raise DataError(f"KITTI root {root} does not exist.")
        seq_dir = root / "sequences" / seq
        if not seq_dir.is_dir():
            raise DataError(_missing_sequence_message(root, seq))
        img_dir = seq_dir / camera
        if not img_dir.is_dir():
            raise DataError(f"KITTI image folder {img_dir} does not exist.")
        self.files = [f for f in list_images(img_dir) if f.suffix.lower() == ".png"]
        if not self.files:
            raise DataError(f"KITTI image folder {img_dir} holds no PNG images.")
        n = len(self.files)
        self.sequence = seq
        self.camera_name = camera
        self.name = f"kitti/{seq}" if camera == "image_0" else f"kitti/{seq}/{camera}"

        w, h = image_size(self.files[0])
        calib = seq_dir / "calib.txt"
        self.camera = read_kitti_calib(calib, _CAMERAS[camera], w, h)
        self.camera_source = str(calib)
        times = seq_dir / "times.txt"
        self.timestamps = read_times_txt(times, n)
        self.heights = np.full(n, KITTI_CAMERA_HEIGHT)
        self.height_source = f"KITTI camera mount, {KITTI_CAMERA_HEIGHT:g} m above the road"

        pose_file = root / "poses" / f"{seq}.txt"
        if pose_file.is_file():
            P = read_kitti_poses(pose_file)
            if len(P) < n:
                raise DataError(f"Pose file {pose_file} has {len(P)} poses for {n} images.")
            self.poses = P[:n]
            self.ground_truth_path = str(pose_file)
        else:
            self.poses = None
            self.ground_truth_note = f"no pose file {pose_file}"
        self.cache_key = self._make_cache_key(seq_dir, f"{seq}|{camera}", [times, calib,
                                              pose_file if pose_file.is_file() else None])
