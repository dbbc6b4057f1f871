"""ROS bags as a ``Sequence``: the image messages of one topic, read with ``rosbags``.

``RosbagSequence(path, topic)`` opens a ROS 1 ``.bag`` file, a ROS 2 bag folder (with
``metadata.yaml``) or a single ROS 2 ``.db3`` / ``.mcap`` file with the pure-Python
``rosbags`` package (no ROS install) and decodes frames with ``rosbags-image``.

Decisions:

- **frames**: the ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` messages of
  ``topic`` in bag order (receive time). Without ``topic`` the bag's only image topic is
  used (several -> ``UsageError`` listing them). The messages are indexed once when the
  sequence is opened (receive time and position); a frame is read and decoded only when
  asked for, consecutive frames from one open reader. Encodings are those of
  ``rosbags-image`` (mono8/16, bgr8, rgb8, bgra8, rgba8, 16-bit colour, Bayer, YUV 4:2:2,
  NV12/21, 8UC1/16UC1; JPEG/PNG for compressed images), converted to gray like the image
  files of ``sparsenav.data.folder`` (colour by OpenCV, 16 bit to 8 bit by /257, rounded);
  float images (depth) are refused. Every frame must have the first frame's size.
- **timestamps**: the messages' ``header.stamp`` (the capture time) when every one is
  non-zero and they increase, else the bag's receive times (``timestamps_source`` says
  which); seconds as float64.
- **calibration**, the first that applies: an explicit ``calib`` file (KITTI
  ``calib.txt`` or YAML, as for image folders; it wins over the bag); a
  ``sensor_msgs/CameraInfo`` topic, ``camera_info_topic`` or by default the sibling
  ``.../camera_info`` of the image topic (``/cam0/image_raw`` -> ``/cam0/camera_info``),
  taken from its first message; else the assumed default pinhole of
  ``sparsenav.data.calib.default_camera`` (``camera_source == "assumed"``, the rule of
  every source without calibration: the commands warn, and corrector mode refuses it
  unless ``--assume-intrinsics``; ``calibration_note`` names both ways to give one).
  From a CameraInfo, ``K`` and ``D`` with ``distortion_model`` (plumb_bob / rational_polynomial -> radtan, equidistant) are used
  for raw topics; for a rectified topic (last name part starting ``image_rect``) the
  left 3x3 block of ``P`` with no distortion. An all-zero ``K`` (uncalibrated), a size
  other than the frames', binning or a region of interest are ``DataError``.
- **heights** (optional): ``height_topic``, a ``sensor_msgs/Range`` topic of a downward
  rangefinder: per frame the valid reading (within its message's min/max range) nearest in time
  within the tolerance; a frame without one is a ``UsageError``.
- **ground truth** (optional), one of: ``gt_topic``, a ``geometry_msgs/PoseStamped``,
  ``PoseWithCovarianceStamped``, ``TransformStamped`` or ``nav_msgs/Odometry`` topic
  (times by the same header-stamp rule as the frames); or ``poses``, a TUM file
  (associated by time) or a KITTI file (one pose per frame, in order). Each frame takes
  the nearest pose within ``tolerance_s`` (default half the median frame period), with
  the partial-coverage policy of ``sparsenav.data.folder``; poses are re-based so that
  the first frame's pose is the identity. **The pose topic is taken as the camera's pose**
  (camera-to-world, an identity camera-body extrinsic): a bag's ``/tf`` tree is not read,
  so the pose of a body whose camera is mounted at an offset or rotation is used as it
  is (positions, ATE after alignment and RPE magnitudes are unaffected by a pure
  rotation offset; the axes of the relative motions are not).
- ``name`` is ``rosbag/<bag name><topic>``; the open reader is not pickled (a copy sent
  to another process reopens the bag).
"""

from __future__ import annotations

import dataclasses
import os
import weakref
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.data.base import CameraModel
from sparsenav.data.calib import default_camera, load_calibration, normalise_model
from sparsenav.data.folder import ImageListSequence, associate_nearest
from sparsenav.errors import DataError, UsageError
from sparsenav.io.posefiles import detect_pose_format, quat_to_rotmat, read_kitti_poses, read_tum_poses

__all__ = ["RosbagSequence", "IMAGE_TYPES", "POSE_TYPES", "CAMERA_INFO_TYPE", "bag_topics"]

IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
RANGE_TYPES = ("sensor_msgs/msg/Range",)
CAMERA_INFO_TYPE = "sensor_msgs/msg/CameraInfo"
POSE_TYPES = ("geometry_msgs/msg/PoseStamped", "geometry_msgs/msg/PoseWithCovarianceStamped",
              "geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Odometry")
BAG_FILE_SUFFIXES = (".bag", ".db3", ".mcap")


def _short(t: str) -> str:
    """``sensor_msgs/msg/Image`` -> ``sensor_msgs/Image``."""
    return t.replace("/msg/", "/")


def _check_path(path: Path) -> None:
    if not path.exists():
        raise DataError(f"ROS bag {path} does not exist.")
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise DataError(f"{path} is a folder but not a ROS 2 bag (it has no metadata.yaml).")
    elif path.suffix.lower() not in BAG_FILE_SUFFIXES:
        raise DataError(f"{path} is not a ROS bag: expected a ROS 1 .bag file, a ROS 2 bag folder "
                        f"or a .db3/.mcap file.")


def _open_reader(path: Path) -> Any:
    """An opened ``rosbags`` ``AnyReader`` on ``path``; ``DataError`` when the bag cannot be read."""
    try:
        from rosbags.highlevel import AnyReader, AnyReaderError
        from rosbags.typesys import Stores, get_typestore
    except ModuleNotFoundError:  # pragma: no cover - they are dependencies
        raise UsageError("Reading ROS bags needs the rosbags and rosbags-image packages "
                         "(pip install rosbags rosbags-image).") from None
    _check_path(path)
    # ROS 2 bags without embedded definitions (older rosbag2) need a type store; the
    # image/camera/pose messages are the same in every ROS 2 distribution
    try:
        reader = AnyReader([path], default_typestore=get_typestore(Stores.LATEST))
        reader.open()
    except Exception as e:  # a damaged bag surfaces as AnyReaderError, OSError, struct.error, ...
        detail = " ".join(str(a) for a in e.args if a) if isinstance(e, AnyReaderError) else str(e)
        detail = " ".join((detail or type(e).__name__).split()).rstrip(".")  # one line
        raise DataError(f"ROS bag {path} cannot be read ({detail[:200]}).") from None
    return reader


def bag_topics(reader: Any) -> dict[str, tuple[str | None, int]]:
    """``{topic: (message type, message count)}`` of an open reader."""
    return {name: (info.msgtype, int(info.msgcount)) for name, info in reader.topics.items()}


def _list(topics: dict[str, tuple[str | None, int]], types: tuple[str, ...]) -> list[str]:
    return sorted(t for t, (mt, _) in topics.items() if mt in types)


def _stamp_ns(msg: Any) -> int:
    header = getattr(msg, "header", None)
    if header is None:
        return 0
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _field(msg: Any, name: str) -> Any:
    """A CameraInfo field by its ROS 2 (``k``) or ROS 1 (``K``) name."""
    return getattr(msg, name) if hasattr(msg, name) else getattr(msg, name.upper())


def _choose_times(header_ns: np.ndarray, log_ns: np.ndarray) -> tuple[np.ndarray, str]:
    if len(header_ns) and np.all(header_ns > 0) and np.all(np.diff(header_ns) > 0):
        return header_ns, "header.stamp"
    return log_ns, "bag receive time"


class _Bag:
    """The open reader of a bag and a cursor on the frame topic, shared by a sequence's views."""

    def __init__(self, path: Path, connections_key: tuple) -> None:
        self.path = path
        self.key = connections_key  # (topic,) identifies the connections after reopening
        self.reader: Any = None
        self.conns: list[Any] = []
        self.cursor: Iterator | None = None
        self.next = -1
        self._finalizer: Any = None

    def _open(self) -> None:
        self.reader = _open_reader(self.path)
        (topic,) = self.key
        self.conns = [c for c in self.reader.connections if c.topic == topic]
        self._finalizer = weakref.finalize(self, _close_reader, self.reader)

    def raw(self, i: int, log_ns: int, ordinal: int) -> tuple[Any, bytes]:
        """``(connection, raw bytes)`` of frame ``i`` (receive time ``log_ns``, ``ordinal``-th at that time)."""
        if self.reader is None:
            self._open()
        if self.cursor is None or i != self.next:
            self._drop_cursor()
            self.cursor = self.reader.messages(connections=self.conns, start=int(log_ns))
            for _ in range(ordinal):
                next(self.cursor, None)
        item = next(self.cursor, None)
        if item is None or item[1] != log_ns:
            self._drop_cursor()
            raise DataError(f"Frame {i} of {self.path} is missing from the bag (it changed since it was opened).")
        self.next = i + 1
        return item[0], item[2]

    def _drop_cursor(self) -> None:
        if self.cursor is not None:
            self.cursor.close()
        self.cursor, self.next = None, -1

    def close(self) -> None:
        self._drop_cursor()
        if self._finalizer is not None:
            self._finalizer()
        self.reader, self._finalizer = None, None


def _close_reader(reader: Any) -> None:
    try:
        reader.close()
    except Exception:  # pragma: no cover - already closed
        pass


def _image_to_gray(msg: Any, where: str) -> np.ndarray:
    """A ``sensor_msgs/Image`` or ``CompressedImage`` as a 2-D uint8 gray array."""
    import cv2
    from rosbags.image import ImageError, compressed_image_to_cvimage, image_to_cvimage

    try:
        if hasattr(msg, "format"):  # CompressedImage
            img = compressed_image_to_cvimage(msg)
            if img is None:
                raise DataError(f"{where} cannot be decoded ({msg.format or 'unknown'} data is damaged or not an image).")
            if img.ndim == 3:
                img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
            if img.dtype != np.uint8:
                raise DataError(f"{where} has pixel type {img.dtype}; expected 8 bit.")
            return np.array(img, dtype=np.uint8, copy=True)
        msg = _unpadded(msg, where)
        raw = image_to_cvimage(msg)
        if raw.dtype == np.uint8:
            return np.array(image_to_cvimage(msg, "mono8"), dtype=np.uint8, copy=True)
        if raw.dtype == np.uint16:
            g16 = np.asarray(image_to_cvimage(msg, "mono16"), np.uint32)
            return ((g16 + 128) // 257).astype(np.uint8)
        raise DataError(f"{where} has encoding {msg.encoding!r} (pixel type {raw.dtype}); expected 8 or 16 bit images.")
    except DataError:
        raise
    except ImageError as e:
        raise DataError(f"{where} cannot be converted to gray ({str(e).rstrip('.')}).") from None
    except (AssertionError, TypeError, ValueError, cv2.error):
        raise DataError(f"{where} cannot be decoded (damaged or truncated image data).") from None


_BYTES = {8: 1, 16: 2, 32: 4, 64: 8}


def _unpadded(msg: Any, where: str) -> Any:
    """The message with rows of exactly ``width`` pixels (``rosbags-image`` ignores ``step``)."""
    from rosbags.image.image import to_cvtype

    depth, _, _, nchan = to_cvtype(msg.encoding)
    row = int(msg.width) * nchan * _BYTES.get(depth, 1)
    h, step = int(msg.height), int(msg.step)
    data = np.asarray(msg.data)
    if step < row or data.size < step * h:
        raise DataError(f"{where} is truncated: {data.size} bytes for {h} rows of {max(step, row)} bytes.")
    if step == row and data.size == row * h:
        return msg
    return dataclasses.replace(msg, data=data[: step * h].reshape(h, step)[:, :row].reshape(-1), step=row)


class RosbagSequence(ImageListSequence):
    """The image messages of one topic of a ROS bag (see module docstring)."""

    kind = "rosbag"

    def __init__(self, path: str | os.PathLike, topic: str | None = None, *, camera_info_topic: str | None = None,
                 calib: str | os.PathLike | None = None, gt_topic: str | None = None,
                 poses: str | os.PathLike | None = None, tolerance_s: float | None = None,
                 height_topic: str | None = None) -> None:
        super().__init__()
        p = Path(path)
        if gt_topic is not None and poses is not None:
            raise UsageError("Give the ground truth either as --gt-topic or as --poses, not both.")
        if calib is not None and camera_info_topic is not None:
            raise UsageError("Give the calibration either as --calib or as --camera-info-topic, not both.")
        reader = _open_reader(p)
        try:
            topics = bag_topics(reader)
            topic = self._image_topic(p, topics, topic)
            self.topic = topic
            conns = [c for c in reader.connections if c.topic == topic]
            log_ns, header_ns, first = self._index(reader, p, topic, conns)
            self.path = p
            self.name = f"rosbag/{p.name if p.is_dir() else p.stem}{topic if topic.startswith('/') else '/' + topic}"
            t_ns, self.timestamps_source = _choose_times(header_ns, log_ns)
            self.timestamps = t_ns / 1e9
            self._log_ns = log_ns
            # ordinal of each message among those with the same receive time (for random access)
            same = np.concatenate([[False], np.diff(log_ns) == 0])
            ordinal = np.zeros(len(log_ns), np.int64)
            for k in np.nonzero(same)[0]:
                ordinal[k] = ordinal[k - 1] + 1
            self._ordinal = ordinal
            self._bag = _Bag(p, (topic,))

            gray = _image_to_gray(first, self._where(0))
            h, w = gray.shape
            self.calibration_note: str | None = None
            self.camera, self.camera_source = self._camera(reader, p, topics, topic, camera_info_topic, calib, w, h)
            n = len(log_ns)
            if tolerance_s is None:
                tolerance_s = 0.5 * float(np.median(np.diff(self.timestamps))) if n > 1 else 0.05
            self.tolerance_s = float(tolerance_s)
            if gt_topic is not None:
                self._gt_from_topic(reader, p, topics, gt_topic)
            elif poses is not None:
                self._gt_from_file(Path(poses), n)
            else:
                have = _list(topics, POSE_TYPES)
                self.ground_truth_note = ("no ground truth given; the bag has pose topics "
                                          f"{', '.join(have)} (use --gt-topic TOPIC)" if have else
                                          "no ground truth given (use --gt-topic TOPIC or --poses FILE)")
            if height_topic is not None:
                self._heights_from_topic(reader, p, topics, height_topic)
        finally:
            _close_reader(reader)
        self.cache_key = self._bag_cache_key(p, [calib, poses], gt_topic, camera_info_topic)  # heights are not in the images

    # -- opening ----------------------------------------------------------------------
    @staticmethod
    def _image_topic(p: Path, topics: dict[str, tuple[str | None, int]], topic: str | None) -> str:
        images = _list(topics, IMAGE_TYPES)
        listing = (f"its image topics are {', '.join(images)}" if images
                   else "it holds no image topic (sensor_msgs/Image or sensor_msgs/CompressedImage)")
        if topic is None:
            if len(images) == 1:
                return images[0]
            if not images:
                raise DataError(f"ROS bag {p}: {listing}.")
            raise UsageError(f"ROS bag {p} has several image topics ({', '.join(images)}); choose one with --topic.")
        if topic not in topics and not topic.startswith("/") and "/" + topic in topics:
            topic = "/" + topic
        if topic not in topics:
            raise UsageError(f"ROS bag {p} has no topic {topic}; {listing}.")
        mt = topics[topic][0]
        if mt not in IMAGE_TYPES:
            raise UsageError(f"Topic {topic} of {p} holds {_short(mt or 'mixed')} messages, not images; {listing}.")
        return topic

    def _where(self, i: int) -> str:
        return f"Frame {i} (t={self._log_ns[i] / 1e9:.6f} s) of {self.topic} in {self.path}"

    @staticmethod
    def _index(reader: Any, p: Path, topic: str, conns: list[Any]) -> tuple[np.ndarray, np.ndarray, Any]:
        log, head, first = [], [], None
        for k, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
            try:
                msg = reader.deserialize(raw, conn.msgtype)
            except Exception as e:
                raise DataError(f"Message {k} of {topic} in {p} cannot be read ({str(e).rstrip('.')[:120]}).") from None
            if first is None:
                first = msg
            log.append(t)
            head.append(_stamp_ns(msg))
        if not log:
            raise DataError(f"Topic {topic} of ROS bag {p} holds no messages.")
        return np.asarray(log, np.int64), np.asarray(head, np.int64), first

    def _camera(self, reader: Any, p: Path, topics: dict, topic: str, info_topic: str | None,
                calib: str | os.PathLike | None, w: int, h: int) -> tuple[CameraModel, str]:
        if calib is not None:
            return load_calibration(calib, w, h), str(calib)
        explicit = info_topic is not None
        if not explicit:
            info_topic = topic.rsplit("/", 1)[0] + "/camera_info" if "/" in topic else "camera_info"
        if info_topic in topics and topics[info_topic][1] > 0:
            mt = topics[info_topic][0]
            if mt != CAMERA_INFO_TYPE:
                raise UsageError(f"Topic {info_topic} of {p} holds {_short(mt or 'mixed')} messages, "
                                 f"not sensor_msgs/CameraInfo.")
            return self._camera_from_info(reader, p, topic, info_topic, w, h), f"{p}:{info_topic}"
        if explicit:
            infos = _list(topics, (CAMERA_INFO_TYPE,))
            have = f"its CameraInfo topics are {', '.join(infos)}" if infos else "it holds no CameraInfo topic"
            what = "holds no messages" if info_topic in topics else "does not exist"
            raise UsageError(f"Camera-info topic {info_topic} of {p} {what}; {have}.")
        self.calibration_note = (f"ROS bag {p} has no camera calibration for {topic} (no {info_topic} topic): "
                                 f"pass --camera-info-topic TOPIC or --calib FILE")
        return default_camera(w, h), "assumed"

    @staticmethod
    def _camera_from_info(reader: Any, p: Path, topic: str, info_topic: str, w: int, h: int) -> CameraModel:
        conns = [c for c in reader.connections if c.topic == info_topic]
        conn, _, raw = next(iter(reader.messages(connections=conns)))
        where = f"{p}:{info_topic}"
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception as e:
            raise DataError(f"The first message of {where} cannot be read ({str(e).rstrip('.')[:120]}).") from None
        K = np.asarray(_field(msg, "k"), float).reshape(3, 3)
        P = np.asarray(_field(msg, "p"), float).reshape(3, 4)
        D = np.asarray(_field(msg, "d"), float).reshape(-1)
        if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise DataError(f"{where} holds no valid camera matrix (K is zero: an uncalibrated camera); "
                            f"pass --calib FILE.")
        if (int(msg.width), int(msg.height)) not in ((0, 0), (w, h)):
            raise DataError(f"{where} is for {msg.width}x{msg.height} images but the frames of {topic} are {w}x{h}.")
        roi = msg.roi
        if int(msg.binning_x) > 1 or int(msg.binning_y) > 1 or (
                int(roi.width) and (int(roi.width), int(roi.height)) != (w, h)):
            raise DataError(f"{where} uses binning or a region of interest, which sparsenav does not support; "
                            f"pass --calib FILE with the intrinsics of the frames.")
        if topic.rsplit("/", 1)[-1].startswith("image_rect"):
            if P[0, 0] <= 0 or P[1, 1] <= 0:
                raise DataError(f"{where} holds no valid projection matrix P for the rectified topic {topic}.")
            return CameraModel(K=P[:, :3].copy(), width=w, height=h)
        if not np.any(D != 0):  # no coefficients, or all zero (a rectified or ideal camera)
            return CameraModel(K=K, width=w, height=h)
        model = normalise_model(msg.distortion_model or None, D, where)
        return CameraModel(K=K, width=w, height=h, dist=D, model=model)

    # -- ground truth -------------------------------------------------------------------
    def _gt_from_topic(self, reader: Any, p: Path, topics: dict, gt_topic: str) -> None:
        have = _list(topics, POSE_TYPES)
        listing = f"its pose topics are {', '.join(have)}" if have else "it holds no pose topic"
        if gt_topic not in topics:
            raise UsageError(f"ROS bag {p} has no topic {gt_topic}; {listing}.")
        mt = topics[gt_topic][0]
        if mt not in POSE_TYPES:
            raise UsageError(f"Topic {gt_topic} of {p} holds {_short(mt or 'mixed')} messages, not poses "
                             f"(PoseStamped, PoseWithCovarianceStamped, TransformStamped or Odometry); {listing}.")
        conns = [c for c in reader.connections if c.topic == gt_topic]
        log, head, T = [], [], []
        for k, (conn, t, raw) in enumerate(reader.messages(connections=conns)):
            msg = reader.deserialize(raw, conn.msgtype)
            if hasattr(msg, "transform"):
                pos, q = msg.transform.translation, msg.transform.rotation
            else:
                pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
                pos, q = pose.position, pose.orientation
            v = np.array([pos.x, pos.y, pos.z, q.x, q.y, q.z, q.w], float)
            if not np.all(np.isfinite(v)) or np.linalg.norm(v[3:]) < 1e-9:
                raise DataError(f"Message {k} of {gt_topic} in {p} holds a non-finite value or a zero quaternion.")
            M = np.eye(4)
            M[:3, :3] = quat_to_rotmat(v[3:] / np.linalg.norm(v[3:]))
            M[:3, 3] = v[:3]
            log.append(t)
            head.append(_stamp_ns(msg))
            T.append(M)
        if not T:
            raise DataError(f"Topic {gt_topic} of ROS bag {p} holds no messages.")
        t_ns, _ = _choose_times(np.asarray(head, np.int64), np.asarray(log, np.int64))
        order = np.argsort(t_ns, kind="stable")
        self._associate(t_ns[order] / 1e9, np.asarray(T)[order], f"{p}:{gt_topic}")

    def _heights_from_topic(self, reader: Any, p: Path, topics: dict, height_topic: str) -> None:
        """The camera height of every frame from a ``sensor_msgs/Range`` topic (a downward rangefinder): the
        reading nearest each frame within the tolerance, readings outside their own min/max range or not
        finite ignored; a frame without one is a ``UsageError``."""
        have = _list(topics, RANGE_TYPES)
        listing = f"its range topics are {', '.join(have)}" if have else "it holds no sensor_msgs/Range topic"
        if height_topic not in topics:
            raise UsageError(f"ROS bag {p} has no topic {height_topic}; {listing}.")
        if topics[height_topic][0] not in RANGE_TYPES:
            raise UsageError(f"Topic {height_topic} of {p} holds {_short(topics[height_topic][0] or 'mixed')} messages, "
                             f"not sensor_msgs/Range; {listing}.")
        conns = [c for c in reader.connections if c.topic == height_topic]
        log, head, h = [], [], []
        for conn, t, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            r = float(msg.range)
            if not (np.isfinite(r) and r > 0 and float(msg.min_range) <= r <= float(msg.max_range)):
                continue
            log.append(t)
            head.append(_stamp_ns(msg))
            h.append(r)
        if not h:
            raise UsageError(f"Topic {height_topic} of ROS bag {p} holds no valid range reading.")
        t_ns, _ = _choose_times(np.asarray(head, np.int64), np.asarray(log, np.int64))
        order = np.argsort(t_ns, kind="stable")
        j, ok = associate_nearest(self.timestamps, t_ns[order] / 1e9, self.tolerance_s)
        if not np.all(ok):
            k = int(np.flatnonzero(~ok)[0])
            raise UsageError(f"Topic {height_topic} of {p} has no range reading within {self.tolerance_s:.3g} s of frame {k} "
                             f"(t = {self.timestamps[k]:.3f} s); give the height another way (--camera-height, --heights).")
        self.heights = np.asarray(h, float)[order][j]
        self.height_source = f"{p.name}:{height_topic} (sensor_msgs/Range)"

    def _gt_from_file(self, path: Path, n: int) -> None:
        if detect_pose_format(path) == "kitti":
            P = read_kitti_poses(path)
            if len(P) < n:
                raise DataError(f"Pose file {path} has {len(P)} poses for the {n} frames of {self.topic}.")
            self._set_ground_truth(P[:n], np.ones(n, bool), str(path))
            return
        t, P = read_tum_poses(path)
        self._associate(t, P, str(path))

    def _associate(self, t_gt: np.ndarray, T: np.ndarray, label: str) -> None:
        j, ok = associate_nearest(self.timestamps, t_gt, self.tolerance_s)
        if not ok.any():
            raise DataError(
                f"Ground truth {label} ({t_gt[0]:.3f}..{t_gt[-1]:.3f} s) has no pose within {self.tolerance_s:.3g} s "
                f"of any frame ({self.timestamps[0]:.3f}..{self.timestamps[-1]:.3f} s, {self.timestamps_source})."
            )
        self._set_ground_truth(T[j], ok, label)

    def _bag_cache_key(self, p: Path, files: list, gt_topic: str | None, info_topic: str | None) -> str:
        def stat(q: Path) -> str:
            try:
                st = q.stat()
                return f"{st.st_size}:{st.st_mtime_ns}"
            except OSError:
                return "-"

        parts = sorted(p.iterdir()) if p.is_dir() else [p]
        stamps = ",".join(stat(q) for q in [*parts, *(Path(f) for f in files if f is not None)])
        return (f"rosbag|{p.resolve()}|{self.topic}|{info_topic}|{gt_topic}|n={len(self._log_ns)}|"
                f"{int(self._log_ns[0])}-{int(self._log_ns[-1])}|{stamps}")

    # -- Sequence -----------------------------------------------------------------------
    def _num_frames(self) -> int:
        return len(self._log_ns)

    def _read(self, i: int) -> np.ndarray:
        conn, raw = self._bag.raw(i, int(self._log_ns[i]), int(self._ordinal[i]))
        try:
            msg = self._bag.reader.deserialize(raw, conn.msgtype)
        except Exception:
            raise DataError(f"{self._where(i)} cannot be read (the message is damaged).") from None
        img = _image_to_gray(msg, self._where(i))
        if img.shape != (self.camera.height, self.camera.width):
            raise DataError(f"{self._where(i)} is {img.shape[1]}x{img.shape[0]}, "
                            f"but the sequence is {self.camera.width}x{self.camera.height}.")
        return img

    def frame_path(self, i: int) -> str | None:
        return f"{self.path}:{self.topic}#{self._offset + i}"

    def close(self) -> None:
        self._bag.close()

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_bag"] = _Bag(self.path, (self.topic,))
        return state
