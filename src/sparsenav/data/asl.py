"""EuRoC MAV / TUM-VI sequences in the ASL folder layout.

``DIR/mav0/<camera>/data.csv`` (``timestamp [ns],filename``), ``DIR/mav0/<camera>/data/``
(the images) and ``DIR/mav0/<camera>/sensor.yaml`` (intrinsics, distortion, resolution,
rate, ``T_BS``; see ``sparsenav.data.calib.read_sensor_yaml``).

Ground truth, the first that exists of: ``gt_path`` (TUM format, or ASL csv when it
ends in ``.csv``), ``DIR/mav0/state_groundtruth_estimate0/data.csv`` (EuRoC),
``DIR/mav0/mocap0/data.csv`` (TUM-VI), ``DIR/mav0/vicon0/data.csv`` (EuRoC Vicon room),
``DIR/groundtruth_tum.txt`` (TUM format). The ASL csv columns used are
``timestamp_ns, px, py, pz, qw, qx, qy, qz`` (scalar first; further columns, e.g. the
velocities and biases of the state estimate, are ignored).

Decisions:

- these poses are of the **body** (IMU) frame: camera poses are ``T_WC = T_WB @ T_BS``,
  then re-based so that the first (associated) frame's camera pose is the identity;
- association: nearest ground-truth timestamp per frame (no interpolation: the ground
  truth runs at 100-200 Hz, so the nearest sample is < 5 ms away) within
  ``tolerance_s`` (default half the median frame period); partial coverage follows the
  policy of ``sparsenav.data.folder`` (``poses`` None + ``ground_truth_note``, restored
  by selecting a covered ``--frames`` range);
- frame timestamps are the csv nanoseconds / 1e9 (float64 seconds, ~0.2 us resolution);
- ``name`` is ``asl/<folder name>`` (``asl/<folder>/<camera>`` for a camera other than cam0).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from sparsenav.data.calib import read_sensor_yaml
from sparsenav.data.folder import ImageListSequence, associate_nearest, read_gray
from sparsenav.errors import DataError
from sparsenav.io.lines import read_lines
from sparsenav.io.posefiles import quat_to_rotmat, read_tum_poses

__all__ = ["AslSequence", "read_asl_image_csv", "read_asl_pose_csv", "find_asl_ground_truth"]


def read_asl_image_csv(path: Path) -> tuple[np.ndarray, list[str]]:
    """``(timestamps_ns int64, filenames)`` of an ASL camera ``data.csv``."""
    lines = read_lines(path, "Camera list")
    stamps, names = [], []
    for k, s in lines:
        parts = [p.strip() for p in s.split(",")]
        if len(parts) < 2 or not parts[1]:
            raise lines.error(k, f"expected 'timestamp_ns,filename', found {s[:60]!r}.")
        try:
            stamps.append(int(parts[0]))
        except ValueError:
            raise lines.error(k, f"timestamp {parts[0][:30]!r} is not an integer (ns).") from None
        names.append(parts[1])
    if not stamps:
        raise DataError(f"Camera list {path} lists no images.")
    t = np.asarray(stamps, np.int64)
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        raise DataError(f"Camera list {path}: timestamp of image {bad[0] + 2} does not increase.")
    return t, names


def read_asl_pose_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(timestamps s, T_WB (N,4,4))`` of an ASL ground-truth csv (ts_ns, p xyz, q wxyz, ...)."""
    lines = read_lines(path, "Ground-truth file")
    rows = []
    for k, s in lines:
        parts = s.split(",")
        if len(parts) < 8:
            raise lines.error(k, f"expected at least 8 columns (ts, px, py, pz, qw, qx, qy, qz), found {len(parts)}.")
        try:
            ts = int(parts[0])
            v = [float(x) for x in parts[1:8]]
        except ValueError:
            raise lines.error(k, f"not a number in {s[:60]!r}.") from None
        if not np.all(np.isfinite(v)) or np.linalg.norm(v[3:7]) < 1e-9:
            raise lines.error(k, "non-finite value or zero quaternion.")
        rows.append((ts, *v))
    if not rows:
        raise DataError(f"Ground-truth file {path} holds no poses.")
    ts = np.array([r[0] for r in rows], np.int64)
    A = np.array([r[1:] for r in rows], float)
    if np.any(np.diff(ts) < 0):
        raise DataError(f"Ground-truth file {path}: timestamps go back in time.")
    q_wxyz = A[:, 3:7] / np.linalg.norm(A[:, 3:7], axis=1, keepdims=True)
    T = np.zeros((len(A), 4, 4))
    T[:, :3, :3] = quat_to_rotmat(q_wxyz[:, [1, 2, 3, 0]])
    T[:, :3, 3] = A[:, :3]
    T[:, 3, 3] = 1.0
    return ts / 1e9, T


def find_asl_ground_truth(root: Path) -> Path | None:
    for p in (root / "mav0" / "state_groundtruth_estimate0" / "data.csv", root / "mav0" / "mocap0" / "data.csv",
              root / "mav0" / "vicon0" / "data.csv", root / "groundtruth_tum.txt"):
        if p.is_file():
            return p
    return None


def _read_gt(path: Path) -> tuple[np.ndarray, np.ndarray]:
    if path.suffix.lower() == ".csv":
        return read_asl_pose_csv(path)
    return read_tum_poses(path)


class AslSequence(ImageListSequence):
    """One camera of an EuRoC / TUM-VI recording (see module docstring)."""

    kind = "asl"

    def __init__(self, dir: str | os.PathLike, camera: str = "cam0", gt_path: str | os.PathLike | None = None,
                 tolerance_s: float | None = None) -> None:
        super().__init__()
        root = Path(dir)
        if not root.is_dir():
            raise DataError(f"ASL folder {root} does not exist.")
        cam_dir = root / "mav0" / camera
        if not cam_dir.is_dir():
            raise DataError(f"ASL camera folder {cam_dir} does not exist.")
        csv = cam_dir / "data.csv"
        t_ns, names = read_asl_image_csv(csv)
        data_dir = cam_dir / "data"
        if not data_dir.is_dir():
            raise DataError(f"ASL image folder {data_dir} does not exist.")
        present = set(os.listdir(data_dir))
        missing = [n for n in names if n not in present]
        if missing:
            raise DataError(f"{len(missing)} of the {len(names)} images listed in {csv} are missing, "
                            f"e.g. {data_dir / missing[0]}.")
        self.files = [data_dir / n for n in names]
        self.timestamps = t_ns / 1e9
        self.camera_name = camera
        self.name = f"asl/{root.resolve().name}" + ("" if camera == "cam0" else f"/{camera}")

        sensor = cam_dir / "sensor.yaml"
        info = read_sensor_yaml(sensor)
        first = read_gray(self.files[0])
        if (first.shape[1], first.shape[0]) != (info.camera.width, info.camera.height):
            raise DataError(f"{sensor} gives resolution {info.camera.width}x{info.camera.height} but "
                            f"{self.files[0]} is {first.shape[1]}x{first.shape[0]}.")
        self.camera = info.camera
        self.camera_source = str(sensor)
        self.T_BS = info.T_BS
        self.sensor_rate_hz = info.rate_hz

        if tolerance_s is None:
            if len(t_ns) > 1:
                tolerance_s = 0.5 * float(np.median(np.diff(t_ns))) / 1e9
            else:
                tolerance_s = 0.5 / info.rate_hz if info.rate_hz else 0.025
        self.tolerance_s = float(tolerance_s)

        gt = Path(gt_path) if gt_path is not None else find_asl_ground_truth(root)
        if gt is not None:
            t_gt, T_WB = _read_gt(gt)
            j, ok = associate_nearest(self.timestamps, t_gt, self.tolerance_s)
            if not ok.any():
                raise DataError(
                    f"Ground truth {gt} ({t_gt[0]:.3f}..{t_gt[-1]:.3f} s) has no pose within "
                    f"{self.tolerance_s:.3g} s of any frame ({self.timestamps[0]:.3f}..{self.timestamps[-1]:.3f} s)."
                )
            self._set_ground_truth(T_WB[j] @ self.T_BS, ok, str(gt))
        else:
            self.ground_truth_note = f"no ground truth in {root}"
        self.cache_key = self._make_cache_key(root, camera, [csv, sensor, gt])
