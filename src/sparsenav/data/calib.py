"""Calibration files -> ``CameraModel``; default cameras; undistortion.

Formats read:

- **KITTI** ``calib.txt``: lines ``P0: 12 floats`` (3x4 projection, row-major). The
  intrinsics are the left 3x3 block of the camera's projection matrix (the KITTI images
  are rectified, so ``P_k = K [I | t_k]``); there is no distortion.
- **ASL** ``sensor.yaml`` (EuRoC, TUM-VI): ``intrinsics [fu, fv, cu, cv]``,
  ``distortion_model`` (``radial-tangential`` -> ``"radtan"`` k1 k2 p1 p2,
  ``equidistant`` -> ``"equidistant"`` k1..k4), ``distortion_coefficients``,
  ``resolution [w, h]``, ``rate_hz``, ``T_BS`` (4x4 body-from-sensor, identity when
  absent). The ``%YAML:1.0`` directive line is dropped before parsing and unknown tags
  (``!!opencv-matrix``) read as plain mappings.
- **plain YAML**: ``fx fy cx cy`` (or ``K`` as a 3x3 list, or ``intrinsics``), optional
  ``dist`` (list), ``model`` (``pinhole``/``radtan``/``equidistant``; default radtan
  when ``dist`` is non-zero), optional ``width``/``height`` (checked against the images).

Without calibration a **default pinhole** is assumed: focal length 0.9 x image width
(a ~58 degree horizontal field of view, typical of webcams and KITTI-like cameras),
principal point at the image centre ((w - 1) / 2, (h - 1) / 2: pixel centres at integer coordinates, as
everywhere in sparsenav, ``CameraModel.scaled``), no distortion.

TUM RGB-D Freiburg defaults (from the TUM RGB-D "file formats / intrinsic camera
calibration" page), OpenCV order k1 k2 p1 p2 k3:

- fr1: fx 517.3 fy 516.5 cx 318.6 cy 255.3, d = 0.2624 -0.9531 -0.0054 0.0026 1.1633
- fr2: fx 520.9 fy 521.0 cx 325.1 cy 249.7, d = 0.2312 -0.7849 -0.0033 -0.0001 0.9172
- fr3: fx 535.4 fy 539.2 cx 320.1 cy 247.6, no distortion (the fr3 images are undistorted)
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sparsenav.data.base import CameraModel
from sparsenav.errors import DataError
from sparsenav.io.lines import read_lines

__all__ = [
    "default_camera", "freiburg_camera", "read_kitti_calib", "read_sensor_yaml", "SensorInfo",
    "read_calib_yaml", "load_calibration", "normalise_model", "undistort", "FREIBURG",
]

DEFAULT_FOCAL_FACTOR = 0.9

FREIBURG: dict[str, tuple[tuple[float, float, float, float], tuple[float, ...]]] = {
    "freiburg1": ((517.3, 516.5, 318.6, 255.3), (0.2624, -0.9531, -0.0054, 0.0026, 1.1633)),
    "freiburg2": ((520.9, 521.0, 325.1, 249.7), (0.2312, -0.7849, -0.0033, -0.0001, 0.9172)),
    "freiburg3": ((535.4, 539.2, 320.1, 247.6), ()),
}


def _K(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def default_camera(width: int, height: int) -> CameraModel:
    """The assumed pinhole: f = 0.9 x width, principal point at the centre, ``((w - 1) / 2, (h - 1) / 2)`` in
    pixel-centre coordinates (``w / 2`` until 2026-12-21: half a pixel right of and below the centre)."""
    f = DEFAULT_FOCAL_FACTOR * width
    return CameraModel(K=_K(f, f, (width - 1) / 2.0, (height - 1) / 2.0), width=int(width), height=int(height))


def freiburg_camera(which: str, width: int = 640, height: int = 480) -> CameraModel:
    """TUM RGB-D default intrinsics of ``"freiburg1"``, ``"freiburg2"`` or ``"freiburg3"``."""
    (fx, fy, cx, cy), d = FREIBURG[which]
    return CameraModel(K=_K(fx, fy, cx, cy), width=width, height=height, dist=np.array(d, float),
                       model="radtan" if d else "pinhole")


_MODEL_NAMES = {
    "pinhole": "pinhole", "none": "pinhole",
    "radtan": "radtan", "radial-tangential": "radtan", "radial_tangential": "radtan",
    "plumb_bob": "radtan", "rational_polynomial": "radtan", "brown": "radtan",
    "equidistant": "equidistant", "fisheye": "equidistant", "kannala_brandt": "equidistant",
    "kannala-brandt": "equidistant", "equi": "equidistant",
}


def normalise_model(name: str | None, dist: np.ndarray, where: str) -> str:
    """Map a distortion-model name to ``pinhole``/``radtan``/``equidistant`` and check the coefficient count."""
    d = np.asarray(dist, float)
    if name is None:
        model = "radtan" if np.any(d != 0) else "pinhole"
    else:
        model = _MODEL_NAMES.get(str(name).strip().lower())
        if model is None:
            raise DataError(f"{where}: unknown distortion model {name!r} (use radtan or equidistant).")
        if model == "pinhole" and np.any(d != 0):
            model = "radtan"
    if model == "radtan" and len(d) not in (4, 5, 8):
        raise DataError(f"{where}: radial-tangential distortion needs 4, 5 or 8 coefficients, got {len(d)}.")
    if model == "equidistant" and len(d) != 4:
        raise DataError(f"{where}: equidistant distortion needs 4 coefficients, got {len(d)}.")
    return model


# --- KITTI --------------------------------------------------------------------------------
def read_kitti_calib(path: str | os.PathLike, key: str, width: int, height: int) -> CameraModel:
    """Intrinsics of projection ``key`` (``"P0"``..``"P3"``) of a KITTI ``calib.txt``."""
    lines = read_lines(path, "Calibration file", comment=None)
    p = lines.path
    found = None
    for k, s in lines:
        name, sep, rest = s.partition(":")
        if not sep:
            raise lines.error(k, f"expected 'NAME: numbers', found {s[:40]!r}.")
        if name.strip() != key:
            continue
        try:
            vals = [float(v) for v in rest.split()]
        except ValueError:
            raise lines.error(k, f"not a number in the {key} line.") from None
        if len(vals) != 12:
            raise lines.error(k, f"{key} needs 12 numbers (a 3x4 matrix), found {len(vals)}.")
        found = np.array(vals).reshape(3, 4)
    if found is None:
        raise DataError(f"Calibration file {p} has no {key} line.")
    K = found[:, :3].copy()
    if K[2, 2] == 0 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DataError(f"Calibration file {p}: {key} does not hold a valid camera matrix.")
    K = K / K[2, 2]
    return CameraModel(K=K, width=int(width), height=int(height))


# --- YAML ---------------------------------------------------------------------------------
class _TolerantLoader(yaml.SafeLoader):
    """SafeLoader that reads unknown tags (``!!opencv-matrix``) as plain values."""


def _unknown_tag(loader: yaml.SafeLoader, suffix: str, node: yaml.Node) -> Any:
    if isinstance(node, yaml.MappingNode):
        return loader.construct_mapping(node, deep=True)
    if isinstance(node, yaml.SequenceNode):
        return loader.construct_sequence(node, deep=True)
    return loader.construct_scalar(node)


_TolerantLoader.add_multi_constructor("!", _unknown_tag)
_TolerantLoader.add_multi_constructor("tag:yaml.org,2002:opencv", _unknown_tag)


def load_yaml(path: Path) -> dict:
    if not path.is_file():
        raise DataError(f"Calibration file {path} does not exist.")
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = text.splitlines()
    dropped = 0
    if lines and lines[0].lstrip().startswith("%YAML"):
        dropped = 2 if len(lines) > 1 and lines[1].strip() == "---" else 1
        lines = lines[dropped:]
    try:
        data = yaml.load("\n".join(lines), Loader=_TolerantLoader)  # noqa: S506 - SafeLoader subclass
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"{path}:{mark.line + 1 + dropped}" if mark else str(path)
        raise DataError(f"{where}: not valid YAML ({getattr(e, 'problem', None) or 'syntax error'}).") from None
    if not isinstance(data, dict):
        raise DataError(f"Calibration file {path} does not hold a YAML mapping.")
    return data


def _numbers(value: Any, where: str, name: str, n: int | None = None) -> np.ndarray:
    if isinstance(value, dict) and "data" in value:  # {rows, cols, data} matrices
        value = value["data"]
    try:
        arr = np.asarray(value, float).reshape(-1)
    except (TypeError, ValueError):
        raise DataError(f"{where}: {name} must be a list of numbers.") from None
    if n is not None and arr.size != n:
        raise DataError(f"{where}: {name} needs {n} numbers, found {arr.size}.")
    if not np.all(np.isfinite(arr)):
        raise DataError(f"{where}: {name} holds a non-finite value.")
    return arr


@dataclass(frozen=True)
class SensorInfo:
    """Contents of an ASL ``sensor.yaml``."""

    camera: CameraModel
    rate_hz: float | None
    T_BS: np.ndarray


def read_sensor_yaml(path: str | os.PathLike) -> SensorInfo:
    """Parse an ASL (EuRoC / TUM-VI) camera ``sensor.yaml``."""
    p = Path(path)
    d = load_yaml(p)
    where = str(p)
    for key in ("intrinsics", "resolution"):
        if key not in d:
            raise DataError(f"{where}: missing '{key}'.")
    fu, fv, cu, cv = _numbers(d["intrinsics"], where, "intrinsics", 4)
    w, h = (int(v) for v in _numbers(d["resolution"], where, "resolution", 2))
    dist = _numbers(d.get("distortion_coefficients", []) or [], where, "distortion_coefficients")
    model = normalise_model(d.get("distortion_model"), dist, where)
    if model == "pinhole":
        dist = np.zeros(0)
    cam = CameraModel(K=_K(fu, fv, cu, cv), width=w, height=h, dist=dist, model=model)
    T = d.get("T_BS")
    T_BS = np.eye(4) if T is None else _numbers(T, where, "T_BS", 16).reshape(4, 4)
    if T is not None and not np.allclose(T_BS[:3, :3] @ T_BS[:3, :3].T, np.eye(3), atol=1e-4):
        raise DataError(f"{where}: T_BS does not hold a rotation.")
    rate = d.get("rate_hz")
    return SensorInfo(camera=cam, rate_hz=float(rate) if rate is not None else None, T_BS=T_BS)


def read_calib_yaml(path: str | os.PathLike, width: int, height: int) -> CameraModel:
    """Parse a plain YAML calibration (fx fy cx cy [dist] [model]) or an ASL sensor.yaml."""
    p = Path(path)
    d = load_yaml(p)
    where = str(p)
    if "intrinsics" in d and "resolution" in d:
        cam = read_sensor_yaml(p).camera
    else:
        if all(k in d for k in ("fx", "fy", "cx", "cy")):
            fx, fy, cx, cy = (float(_numbers(d[k], where, k, 1)[0]) for k in ("fx", "fy", "cx", "cy"))
        elif "K" in d or "camera_matrix" in d:
            K = _numbers(d.get("K", d.get("camera_matrix")), where, "K", 9).reshape(3, 3)
            fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        elif "intrinsics" in d:
            fx, fy, cx, cy = _numbers(d["intrinsics"], where, "intrinsics", 4)
        else:
            raise DataError(f"{where}: needs fx, fy, cx, cy (or K, or intrinsics).")
        if fx <= 0 or fy <= 0:
            raise DataError(f"{where}: focal lengths must be positive.")
        raw = d.get("dist", d.get("distortion_coefficients", d.get("D")))
        dist = _numbers(raw if raw is not None else [], where, "dist")
        model = normalise_model(d.get("model", d.get("distortion_model")), dist, where)
        if model == "pinhole":
            dist = np.zeros(0)
        w = int(d.get("width", width))
        h = int(d.get("height", height))
        cam = CameraModel(K=_K(fx, fy, cx, cy), width=w, height=h, dist=dist, model=model)
    if (cam.width, cam.height) != (int(width), int(height)):
        raise DataError(
            f"{where}: calibration is for {cam.width}x{cam.height} images but the frames are {width}x{height}."
        )
    return cam


def load_calibration(path: str | os.PathLike, width: int, height: int, kitti_key: str = "P0") -> CameraModel:
    """A KITTI ``calib.txt`` (key ``kitti_key``) or a YAML calibration, detected from the content."""
    p = Path(path)
    if not p.is_file():
        raise DataError(f"Calibration file {p} does not exist.")
    head = p.read_text(encoding="utf-8", errors="replace").lstrip()[:4]
    if len(head) >= 3 and head[0] == "P" and head[1].isdigit() and head[2] == ":":
        return read_kitti_calib(p, kitti_key, width, height)
    return read_calib_yaml(p, width, height)


# --- undistortion (OpenCV lives in data/, not in core modules) ------------------------------
def undistort(image: np.ndarray, camera: CameraModel, interpolation: int | None = None) -> np.ndarray:
    """Undistort ``image`` to the pinhole of the same K (radtan: cv2.undistort; equidistant: cv2.fisheye)."""
    import cv2

    if camera.model == "pinhole" or camera.dist.size == 0:
        return image
    K = np.asarray(camera.K, float)
    h, w = image.shape[:2]
    if camera.model == "equidistant":
        m1, m2 = cv2.fisheye.initUndistortRectifyMap(K, camera.dist.reshape(4, 1), np.eye(3), K, (w, h), cv2.CV_32FC1)
    else:
        m1, m2 = cv2.initUndistortRectifyMap(K, camera.dist, None, K, (w, h), cv2.CV_32FC1)
    return cv2.remap(image, m1, m2, cv2.INTER_LINEAR if interpolation is None else interpolation,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
