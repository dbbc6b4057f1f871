"""ROS bag input: bags written here with the ``rosbags`` writer (ROS 1 and ROS 2) and read back.

The round trip uses the first 30 real KITTI 07 frames (skipped when ../shared/data is
absent); encodings, calibration, ground-truth topics and every error use small frames.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

import sparsenav.cli.data_cmds  # noqa: F401 - registers the commands
import sparsenav.cli.eval_cmds  # noqa: F401
from sparsenav.cli.common import app
from sparsenav.data.folder import read_gray
from sparsenav.data.rosbag import RosbagSequence
from sparsenav.data.sources import SourceSpec, open_source
from sparsenav.errors import DataError, UsageError
from sparsenav.io.posefiles import quat_to_rotmat, rotmat_to_quat, write_kitti_poses, write_tum_poses

pytest.importorskip("rosbags.highlevel", reason="the rosbags package is not installed")

T0_NS = 1_600_000_000_000_000_000  # header stamps start here (an epoch time, as a real recording)
LATENCY_NS = 4_000_000  # receive time = header stamp + 4 ms
K_SMALL = np.array([[40.0, 0.0, 15.5], [0.0, 41.0, 11.5], [0.0, 0.0, 1.0]])


class BagWriter:
    """Writes a ROS 1 ``.bag`` (``ros=1``) or a ROS 2 bag folder (``ros=2``) with the rosbags writer."""

    def __init__(self, path: Path, ros: int, storage: str = "sqlite3") -> None:
        from rosbags.typesys import Stores, get_typestore

        self.ros = ros
        self.path = path
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
        if ros == 1:
            from rosbags.rosbag1 import Writer

            self.w = Writer(path)
        else:
            from rosbags.rosbag2 import StoragePlugin, Writer

            plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
            self.w = Writer(path, version=9, storage_plugin=plugin)
        self.conns: dict[str, object] = {}

    def __enter__(self) -> BagWriter:
        self.w.open()
        return self

    def __exit__(self, *exc) -> None:
        self.w.close()

    def T(self, name: str):
        return self.ts.types[name]

    def header(self, stamp_ns: int, frame_id: str = "cam0"):
        t = self.T("builtin_interfaces/msg/Time")(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
        kw = {"seq": 0} if self.ros == 1 else {}
        return self.T("std_msgs/msg/Header")(stamp=t, frame_id=frame_id, **kw)

    def write(self, topic: str, msg, log_ns: int) -> None:
        mt = msg.__msgtype__
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, mt, typestore=self.ts)
        data = self.ts.serialize_ros1(msg, mt) if self.ros == 1 else self.ts.serialize_cdr(msg, mt)
        self.w.write(self.conns[topic], log_ns, data)

    def image(self, topic: str, stamp_ns: int, img: np.ndarray, encoding: str = "mono8",
              log_ns: int | None = None, step: int | None = None, data: np.ndarray | None = None) -> None:
        h, w = img.shape[:2]
        row = img[0].size * img.dtype.itemsize
        buf = np.ascontiguousarray(img).view(np.uint8).reshape(h, row)
        if step is not None and step > row:  # padded rows
            buf = np.hstack([buf, np.full((h, step - row), 7, np.uint8)])
        msg = self.T("sensor_msgs/msg/Image")(
            header=self.header(stamp_ns), height=h, width=w, encoding=encoding, is_bigendian=0,
            step=step or row, data=buf.reshape(-1) if data is None else data)
        self.write(topic, msg, stamp_ns + LATENCY_NS if log_ns is None else log_ns)

    def compressed(self, topic: str, stamp_ns: int, payload: bytes, fmt: str = "png") -> None:
        msg = self.T("sensor_msgs/msg/CompressedImage")(
            header=self.header(stamp_ns), format=fmt, data=np.frombuffer(payload, np.uint8))
        self.write(topic, msg, stamp_ns + LATENCY_NS)

    def camera_info(self, topic: str, stamp_ns: int, K: np.ndarray, w: int, h: int, D=(),
                    model: str = "plumb_bob", P: np.ndarray | None = None, binning: int = 0) -> None:
        P = np.hstack([K, np.zeros((3, 1))]) if P is None else P
        u = (lambda n: n.upper()) if self.ros == 1 else (lambda n: n)
        roi = self.T("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
        fields = {u("d"): np.asarray(D, float), u("k"): np.asarray(K, float).reshape(-1),
                  u("r"): np.eye(3).reshape(-1), u("p"): np.asarray(P, float).reshape(-1)}
        msg = self.T("sensor_msgs/msg/CameraInfo")(
            header=self.header(stamp_ns), height=h, width=w, distortion_model=model,
            binning_x=binning, binning_y=binning, roi=roi, **fields)
        self.write(topic, msg, stamp_ns + LATENCY_NS)

    def pose(self, topic: str, stamp_ns: int, T: np.ndarray, kind: str = "PoseStamped") -> None:
        q = rotmat_to_quat(T[:3, :3])
        P = self.T("geometry_msgs/msg/Point")(x=T[0, 3], y=T[1, 3], z=T[2, 3])
        Q = self.T("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2], w=q[3])
        pose = self.T("geometry_msgs/msg/Pose")(position=P, orientation=Q)
        hdr = self.header(stamp_ns, "world")
        if kind == "PoseStamped":
            msg = self.T("geometry_msgs/msg/PoseStamped")(header=hdr, pose=pose)
        elif kind == "Odometry":
            cov = np.zeros(36)
            pwc = self.T("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=cov)
            V = self.T("geometry_msgs/msg/Vector3")
            tw = self.T("geometry_msgs/msg/Twist")(linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0))
            twc = self.T("geometry_msgs/msg/TwistWithCovariance")(twist=tw, covariance=cov)
            msg = self.T("nav_msgs/msg/Odometry")(header=hdr, child_frame_id="body", pose=pwc, twist=twc)
        else:
            V = self.T("geometry_msgs/msg/Vector3")
            tr = self.T("geometry_msgs/msg/Transform")(translation=V(x=T[0, 3], y=T[1, 3], z=T[2, 3]), rotation=Q)
            msg = self.T("geometry_msgs/msg/TransformStamped")(header=hdr, child_frame_id="body", transform=tr)
        self.write(topic, msg, stamp_ns + LATENCY_NS)


def _bag_path(tmp_path: Path, ros: int, name: str = "rec") -> Path:
    return tmp_path / (f"{name}.bag" if ros == 1 else name)


def _small(i: int, w: int = 32, h: int = 24) -> np.ndarray:
    return np.random.default_rng(i).integers(0, 256, (h, w), dtype=np.uint8)


def _stamps(n: int, dt_ns: int = 50_000_000) -> list[int]:
    return [T0_NS + k * dt_ns for k in range(n)]


def _small_bag(tmp_path: Path, ros: int = 2, n: int = 6, info: bool = True, **kw) -> tuple[Path, list[np.ndarray]]:
    p = _bag_path(tmp_path, ros, kw.pop("name", "small"))
    imgs = [_small(i) for i in range(n)]
    with BagWriter(p, ros) as bw:
        if info:
            bw.camera_info("/cam0/camera_info", T0_NS, K_SMALL, 32, 24)
        for t, im in zip(_stamps(n), imgs):
            bw.image("/cam0/image_raw", t, im)
    return p, imgs


# --- the KITTI round trip --------------------------------------------------------------------
N_KITTI = 30  # 5.8 m of KITTI 07, enough for ORB and 2-4 m segments


def _kitti_inputs(kitti_root: Path):
    seq_dir = kitti_root / "sequences" / "07"
    files = sorted((seq_dir / "image_0").glob("*.png"))[:N_KITTI]
    times = np.loadtxt(seq_dir / "times.txt")[:N_KITTI]
    P0 = np.array(next(ln for ln in (seq_dir / "calib.txt").read_text().splitlines() if ln.startswith("P0:"))
                  .split()[1:], float).reshape(3, 4)
    gt = np.loadtxt(kitti_root / "poses" / "07.txt")[:N_KITTI].reshape(-1, 3, 4)
    gt = np.concatenate([gt, np.tile([[[0.0, 0.0, 0.0, 1.0]]], (N_KITTI, 1, 1))], axis=1)
    return files, times, P0[:, :3], gt


@pytest.fixture(scope="module", params=[1, 2], ids=["ros1", "ros2"])
def kitti_bag(request, tmp_path_factory, kitti_root):
    """A bag of KITTI 07[0:30] as mono8 images, its camera_info (K of P0) and the poses as PoseStamped."""
    ros = request.param
    files, times, K, gt = _kitti_inputs(kitti_root)
    p = _bag_path(tmp_path_factory.mktemp(f"kitti-ros{ros}"), ros, "kitti07")
    stamps = [T0_NS + int(round(t * 1e9)) for t in times]
    with BagWriter(p, ros) as bw:
        img0 = cv2.imread(str(files[0]), cv2.IMREAD_GRAYSCALE)
        bw.camera_info("/cam0/camera_info", stamps[0], K, img0.shape[1], img0.shape[0])
        for t, f, T in zip(stamps, files, gt):
            bw.image("/cam0/image_raw", t, cv2.imread(str(f), cv2.IMREAD_GRAYSCALE))
            bw.pose("/gt/pose", t, T)
    return p, files, np.asarray(stamps), K, gt


@pytest.mark.realdata
def test_kitti_bag_round_trip(kitti_bag):
    p, files, stamps, K, gt = kitti_bag
    seq = RosbagSequence(p, "/cam0/image_raw", gt_topic="/gt/pose")
    assert len(seq) == N_KITTI
    assert seq.name == "rosbag/kitti07/cam0/image_raw"
    # frames are exactly the PNGs, in random order too
    for i in (0, 5, 6, 7, 2, 11, 3):
        np.testing.assert_array_equal(seq.frame(i), read_gray(files[i]))
    assert seq.timestamps_source == "header.stamp"
    np.testing.assert_allclose(seq.timestamps, stamps / 1e9, rtol=0, atol=1e-6)
    np.testing.assert_allclose(seq.camera.K, K, atol=1e-9)
    assert (seq.camera.width, seq.camera.height) == (1226, 370) and seq.camera.model == "pinhole"
    assert seq.camera_source == f"{p}:/cam0/camera_info"
    np.testing.assert_allclose(seq.poses, gt, atol=1e-5)  # KITTI 07 starts at the identity
    assert abs(seq.rate_hz - 9.65) < 0.2
    # a frame range re-bases the poses on its first frame, frames keep their numbers
    view = seq.select(4, 10)
    np.testing.assert_allclose(view.poses, np.linalg.inv(gt[4]) @ gt[4:10], atol=1e-5)
    np.testing.assert_array_equal(view.frame(0), read_gray(files[4]))
    assert list(view.source_index) == list(range(4, 10))


@pytest.mark.realdata
def test_kitti_bag_through_open_source_and_pickle(kitti_bag):
    p, files, _, _, _ = kitti_bag
    seq = open_source(SourceSpec("rosbag", path=str(p), topic="/cam0/image_raw", frames=(2, 8)))
    assert len(seq) == 6 and seq.poses is None and "no ground truth given" in seq.ground_truth_note
    assert "/gt/pose" in seq.ground_truth_note  # the bag's pose topic is suggested
    copy = pickle.loads(pickle.dumps(seq))
    np.testing.assert_array_equal(copy.frame(1), read_gray(files[3]))
    np.testing.assert_array_equal(seq.frame(1), read_gray(files[3]))
    assert copy.cache_key == seq.cache_key and "rosbag|" in seq.cache_key


@pytest.mark.realdata
def test_cli_info_on_kitti_bag(kitti_bag):
    p = kitti_bag[0]
    res = CliRunner().invoke(app, ["info", "--rosbag", str(p), "--topic", "/cam0/image_raw", "--gt-topic", "/gt/pose"])
    assert res.exit_code == 0, res.output
    for text in ("rosbag/kitti07/cam0/image_raw", "frames        30", "1226 x 370", "fx=707.091",
                 "/cam0/camera_info", "ground truth  yes, 30 poses"):
        assert text in res.stdout, res.stdout


@pytest.mark.realdata
def test_cli_baseline_on_kitti_bag(kitti_bag, kitti_root, tmp_path):
    """ORB on the bag gives what ORB on the same KITTI frames gives (same pixels, K and ground truth)."""
    import json

    p = kitti_bag[0]
    common = ["--lengths", "2,4", "--no-progress"]
    res = CliRunner().invoke(app, ["baseline", "--rosbag", str(p), "--topic", "/cam0/image_raw", "--gt-topic",
                                   "/gt/pose", *common, "--out", str(tmp_path / "bag")])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(app, ["baseline", "--kitti", str(kitti_root), "--sequence", f"07[0:{N_KITTI}]",
                                   *common, "--out", str(tmp_path / "kitti")])
    assert res.exit_code == 0, res.output
    est = np.loadtxt(tmp_path / "bag" / "poses_kitti.txt")
    assert est.shape == (N_KITTI, 12)
    np.testing.assert_allclose(est, np.loadtxt(tmp_path / "kitti" / "poses_kitti.txt"), atol=1e-6)
    tum = np.loadtxt(tmp_path / "bag" / "poses_tum.txt")
    np.testing.assert_allclose(tum[:, 0], kitti_bag[2] / 1e9, atol=1e-6)  # the header stamps
    m_bag = json.loads((tmp_path / "bag" / "metrics.json").read_text())
    m_kitti = json.loads((tmp_path / "kitti" / "metrics.json").read_text())
    for key in ("t_err_pct", "ate_m", "rpe_trans_m"):
        assert m_bag[key] == pytest.approx(m_kitti[key], rel=1e-6, abs=1e-9), key
    # the KITTI rotations are orthonormal only to ~1e-5; as quaternions in the bag they become
    # exact rotations, which moves the rotation errors by a few 1e-4 relative
    for key in ("r_err_deg_per_100m", "rpe_rot_deg"):
        assert m_bag[key] == pytest.approx(m_kitti[key], rel=2e-3), key


@pytest.mark.realdata
def test_cli_train_and_run_on_kitti_bag(kitti_bag, tmp_path, tiny_config):
    """A (tiny) model trained on frames of the bag navigates the whole bag; the run has ground truth."""
    import json

    import sparsenav.cli.run_cmds  # noqa: F401
    import sparsenav.cli.train_cmds  # noqa: F401

    p = kitti_bag[0]
    model = tmp_path / "m.npz"
    sets = tiny_config.cli_sets(**{"labels.lookahead": 4})
    res = _cli("train", "--rosbag", f"{p}[0:20]", "--gt-topic", "/gt/pose", "--no-progress", "--out", str(model), *sets)
    assert res.exit_code == 0, res.output
    assert f"rosbag:{p}[0:20]" in res.output
    res = _cli("run", "--model", str(model), "--rosbag", str(p), "--topic", "/cam0/image_raw", "--gt-topic", "/gt/pose",
               "--lengths", "2,4", "--jsonl", "off", "--no-progress", "--out", str(tmp_path / "run"))
    assert res.exit_code == 0, res.output
    assert np.loadtxt(tmp_path / "run" / "poses_kitti.txt").shape == (N_KITTI, 12)
    assert json.loads((tmp_path / "run" / "metrics.json").read_text())["ate_m"] > 0


# --- encodings and layouts ---------------------------------------------------------------------
def test_encodings_and_padded_rows(tmp_path):
    rng = np.random.default_rng(3)
    bgr = rng.integers(0, 256, (24, 32, 3), dtype=np.uint8)
    g16 = rng.integers(0, 65536, (24, 32), dtype=np.uint16)
    gray = _small(9)
    p = tmp_path / "enc"
    ok, png = cv2.imencode(".png", bgr)
    ok2, jpg = cv2.imencode(".jpg", gray)
    with BagWriter(p, 2) as bw:
        for topic in ("/bgr", "/rgb", "/mono16", "/pad", "/png", "/jpg"):
            bw.camera_info(topic + "_info", T0_NS, K_SMALL, 32, 24)
        bw.image("/bgr", T0_NS, bgr, "bgr8")
        bw.image("/rgb", T0_NS, bgr[:, :, ::-1], "rgb8")
        bw.image("/mono16", T0_NS, g16, "mono16")
        bw.image("/pad", T0_NS, gray, "mono8", step=40)
        bw.compressed("/png", T0_NS, png.tobytes(), "bgr8; png compressed bgr8")
        bw.compressed("/jpg", T0_NS, jpg.tobytes(), "jpeg")
    want = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    for topic, expect in (("/bgr", want), ("/rgb", want), ("/png", want), ("/pad", gray),
                          ("/mono16", ((g16.astype(np.uint32) + 128) // 257).astype(np.uint8)),
                          ("/jpg", cv2.imdecode(jpg, cv2.IMREAD_GRAYSCALE))):
        seq = RosbagSequence(p, topic, camera_info_topic=topic + "_info")
        np.testing.assert_array_equal(seq.frame(0), expect, err_msg=topic)


def test_ros1_bag_without_header_stamps_uses_receive_times(tmp_path):
    p = tmp_path / "nostamp.bag"
    with BagWriter(p, 1) as bw:
        bw.camera_info("/cam/camera_info", 0, K_SMALL, 32, 24)
        for k in range(4):
            bw.image("/cam/image_raw", 0, _small(k), log_ns=T0_NS + k * 100_000_000)
    seq = RosbagSequence(p)  # the only image topic
    assert seq.topic == "/cam/image_raw" and seq.timestamps_source == "bag receive time"
    np.testing.assert_allclose(seq.timestamps - seq.timestamps[0], [0, 0.1, 0.2, 0.3], atol=1e-6)
    np.testing.assert_array_equal(seq.frame(3), _small(3))


def test_messages_with_the_same_receive_time_are_all_frames(tmp_path):
    p = tmp_path / "same"
    with BagWriter(p, 2) as bw:
        bw.camera_info("/cam0/camera_info", T0_NS, K_SMALL, 32, 24)
        for k in range(5):
            bw.image("/cam0/image_raw", T0_NS + k * 1000, _small(k), log_ns=T0_NS + (k // 2) * 10**8)
    seq = RosbagSequence(p, "/cam0/image_raw")
    for i in (4, 1, 0, 3, 2, 1):
        np.testing.assert_array_equal(seq.frame(i), _small(i))


def test_mcap_storage(tmp_path):
    p = tmp_path / "m"
    with BagWriter(p, 2, storage="mcap") as bw:
        bw.camera_info("/cam0/camera_info", T0_NS, K_SMALL, 32, 24)
        for k, t in enumerate(_stamps(3)):
            bw.image("/cam0/image_raw", t, _small(k))
    seq = RosbagSequence(p, "/cam0/image_raw")
    np.testing.assert_array_equal(seq.frame(2), _small(2))
    mcap = next(p.glob("*.mcap"))  # the storage file on its own opens too
    np.testing.assert_array_equal(RosbagSequence(mcap, "/cam0/image_raw").frame(1), _small(1))


# --- calibration ---------------------------------------------------------------------------------
@pytest.mark.parametrize("ros", [1, 2])
def test_camera_info_distortion_and_rectified_topic(tmp_path, ros):
    p = _bag_path(tmp_path, ros, "cal")
    P = np.array([[38.0, 0, 16.0, 0], [0, 38.0, 12.0, 0], [0, 0, 1, 0]])
    D = [-0.28, 0.07, 0.0002, 0.00002, 0.0]
    with BagWriter(p, ros) as bw:
        bw.camera_info("/cam0/camera_info", T0_NS, K_SMALL, 32, 24, D=D, P=P)
        bw.camera_info("/fish/camera_info", T0_NS, K_SMALL, 32, 24, D=[0.1, 0.01, -0.002, 0.0003], model="equidistant")
        for t in _stamps(2):
            bw.image("/cam0/image_raw", t, _small(0))
            bw.image("/cam0/image_rect", t, _small(1))
            bw.image("/fish/image_raw", t, _small(2))
    raw = RosbagSequence(p, "/cam0/image_raw")
    np.testing.assert_allclose(raw.camera.K, K_SMALL)
    assert raw.camera.model == "radtan" and np.allclose(raw.camera.dist, D)
    rect = RosbagSequence(p, "/cam0/image_rect")  # rectified: P, no distortion
    np.testing.assert_allclose(rect.camera.K, P[:, :3])
    assert rect.camera.model == "pinhole"
    fish = RosbagSequence(p, "/fish/image_raw")
    assert fish.camera.model == "equidistant" and len(fish.camera.dist) == 4


def test_calib_file_wins_and_explicit_camera_info_topic(tmp_path):
    p = tmp_path / "c"
    with BagWriter(p, 2) as bw:
        bw.camera_info("/calib/left", T0_NS, K_SMALL * [[1.5], [1.5], [1]], 32, 24)
        for t in _stamps(2):
            bw.image("/cam0/image_raw", t, _small(0))
    # no calibration: the assumed pinhole, as for every source without one (the commands warn)
    seq = RosbagSequence(p, "/cam0/image_raw")
    assert seq.camera_source == "assumed" and seq.camera.fx == pytest.approx(0.9 * 32)
    assert "no /cam0/camera_info topic): pass --camera-info-topic TOPIC or --calib FILE" in seq.calibration_note
    seq = RosbagSequence(p, "/cam0/image_raw", camera_info_topic="/calib/left")
    assert seq.camera.fx == 60.0
    y = tmp_path / "cam.yaml"
    y.write_text("fx: 30\nfy: 31\ncx: 16\ncy: 12\n")
    seq = RosbagSequence(p, "/cam0/image_raw", calib=y)
    assert seq.camera.fx == 30.0 and seq.camera_source == str(y)
    with pytest.raises(UsageError, match=r"Camera-info topic /nope .* does not exist; its CameraInfo topics are /calib/left"):
        RosbagSequence(p, "/cam0/image_raw", camera_info_topic="/nope")
    with pytest.raises(UsageError, match=r"holds sensor_msgs/Image messages, not sensor_msgs/CameraInfo"):
        RosbagSequence(p, "/cam0/image_raw", camera_info_topic="/cam0/image_raw")
    with pytest.raises(UsageError, match="either as --calib or as --camera-info-topic"):
        RosbagSequence(p, "/cam0/image_raw", camera_info_topic="/calib/left", calib=y)


@pytest.mark.parametrize("case, match", [
    ("zero", r"no valid camera matrix \(K is zero"),
    ("size", r"is for 64x48 images but the frames of /cam0/image_raw are 32x24"),
    ("binning", r"binning or a region of interest"),
])
def test_bad_camera_info(tmp_path, case, match):
    p = tmp_path / case
    with BagWriter(p, 2) as bw:
        K = np.zeros((3, 3)) if case == "zero" else K_SMALL
        w, h = (64, 48) if case == "size" else (32, 24)
        bw.camera_info("/cam0/camera_info", T0_NS, K, w, h, binning=2 if case == "binning" else 0)
        bw.image("/cam0/image_raw", T0_NS, _small(0))
    with pytest.raises(DataError, match=match):
        RosbagSequence(p, "/cam0/image_raw")


# --- ground truth --------------------------------------------------------------------------------
def _poses(n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    for k in range(n):
        a = 0.05 * k
        T[k, :3, :3] = quat_to_rotmat(np.array([0.0, np.sin(a / 2), 0.0, np.cos(a / 2)]))
        T[k, :3, 3] = [0.3 * k, 0.01 * k, 1.0 * k]
    return T


@pytest.mark.parametrize("kind", ["PoseStamped", "Odometry", "TransformStamped"])
def test_ground_truth_topics(tmp_path, kind):
    n = 6
    T = _poses(n + 2)
    p = tmp_path / kind
    with BagWriter(p, 2) as bw:
        bw.camera_info("/cam0/camera_info", T0_NS, K_SMALL, 32, 24)
        for k, t in enumerate(_stamps(n)):
            bw.image("/cam0/image_raw", t, _small(k))
        # the ground truth runs at 4x the frame rate, from 1 frame before the first frame (offset world)
        W = _poses(3)[2]
        for k in range(4 * (n + 1)):
            t = T0_NS - 50_000_000 + k * 12_500_000
            s = (t - T0_NS) / 50_000_000
            M = np.eye(4)
            M[:3, :3] = quat_to_rotmat(np.array([0.0, np.sin(0.025 * s), 0.0, np.cos(0.025 * s)]))
            M[:3, 3] = [0.3 * s, 0.01 * s, 1.0 * s]
            bw.pose("/vicon", t, W @ M, kind)
    seq = RosbagSequence(p, "/cam0/image_raw", gt_topic="/vicon")
    np.testing.assert_allclose(seq.poses, T[:n], atol=1e-9)
    assert seq.ground_truth_path == f"{p}:/vicon"


def test_ground_truth_partial_coverage_and_pose_files(tmp_path):
    n = 8
    T = _poses(n)
    p = tmp_path / "part"
    stamps = _stamps(n)
    with BagWriter(p, 2) as bw:
        bw.camera_info("/cam0/camera_info", T0_NS, K_SMALL, 32, 24)
        for k, t in enumerate(stamps):
            bw.image("/cam0/image_raw", t, _small(k))
            if k >= 3:
                bw.pose("/gt", t, T[k])
    seq = RosbagSequence(p, "/cam0/image_raw", gt_topic="/gt")
    assert seq.poses is None and "misses 3 of 8 frames" in seq.ground_truth_note and "--frames 3:8" in seq.ground_truth_note
    view = seq.select(3, 8)
    np.testing.assert_allclose(view.poses, np.linalg.inv(T[3]) @ T[3:], atol=1e-9)
    # a TUM file is associated by time, a KITTI file taken in order
    tum = tmp_path / "gt_tum.txt"
    write_tum_poses(tum, np.asarray(stamps) / 1e9, T)
    np.testing.assert_allclose(RosbagSequence(p, "/cam0/image_raw", poses=tum).poses, T, atol=1e-6)
    kit = tmp_path / "gt_kitti.txt"
    write_kitti_poses(kit, T)
    np.testing.assert_allclose(RosbagSequence(p, "/cam0/image_raw", poses=kit).poses, T, atol=1e-6)
    write_kitti_poses(kit, T[:5])
    with pytest.raises(DataError, match="has 5 poses for the 8 frames"):
        RosbagSequence(p, "/cam0/image_raw", poses=kit)
    write_tum_poses(tum, np.asarray(stamps) / 1e9 + 1000.0, T)
    with pytest.raises(DataError, match="has no pose within"):
        RosbagSequence(p, "/cam0/image_raw", poses=tum)
    with pytest.raises(UsageError, match="either as --gt-topic or as --poses"):
        RosbagSequence(p, "/cam0/image_raw", poses=tum, gt_topic="/gt")
    with pytest.raises(UsageError, match=r"has no topic /vicon; its pose topics are /gt"):
        RosbagSequence(p, "/cam0/image_raw", gt_topic="/vicon")
    with pytest.raises(UsageError, match=r"holds sensor_msgs/Image messages, not poses"):
        RosbagSequence(p, "/cam0/image_raw", gt_topic="/cam0/image_raw")


# --- errors --------------------------------------------------------------------------------------
def test_missing_and_unreadable_bags(tmp_path):
    with pytest.raises(DataError, match=r"ROS bag .*nope.bag does not exist\."):
        RosbagSequence(tmp_path / "nope.bag", "/cam0/image_raw")
    (tmp_path / "folder").mkdir()
    with pytest.raises(DataError, match=r"is a folder but not a ROS 2 bag \(it has no metadata.yaml\)"):
        RosbagSequence(tmp_path / "folder", "/cam0/image_raw")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(DataError, match=r"is not a ROS bag: expected a ROS 1 .bag file"):
        RosbagSequence(tmp_path / "x.txt", "/cam0/image_raw")
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 4)
    with pytest.raises(DataError, match=r"ROS bag .*junk.bag cannot be read \("):
        RosbagSequence(tmp_path / "junk.bag", "/cam0/image_raw")
    # a bag cut short (an interrupted copy)
    p, _ = _small_bag(tmp_path, ros=1, name="cut")
    data = p.read_bytes()
    (tmp_path / "cut2.bag").write_bytes(data[: len(data) // 2])
    with pytest.raises(DataError, match=r"cut2.bag cannot be read \("):
        RosbagSequence(tmp_path / "cut2.bag", "/cam0/image_raw")


@pytest.mark.parametrize("ros", [1, 2])
def test_unknown_and_wrong_topics(tmp_path, ros):
    p, _ = _small_bag(tmp_path, ros)
    with pytest.raises(UsageError, match=r"has no topic /cam1/image_raw; its image topics are /cam0/image_raw\."):
        RosbagSequence(p, "/cam1/image_raw")
    with pytest.raises(UsageError, match=r"Topic /cam0/camera_info of .* holds sensor_msgs/CameraInfo messages, "
                                         r"not images; its image topics are /cam0/image_raw\."):
        RosbagSequence(p, "/cam0/camera_info")
    assert len(RosbagSequence(p, "cam0/image_raw")) == 6  # the leading slash may be left out


def test_several_image_topics_need_topic_and_bag_without_images(tmp_path):
    p = tmp_path / "two"
    with BagWriter(p, 2) as bw:
        bw.image("/a/image_raw", T0_NS, _small(0))
        bw.image("/b/image_raw", T0_NS, _small(1))
    with pytest.raises(UsageError, match=r"several image topics \(/a/image_raw, /b/image_raw\); choose one with --topic"):
        RosbagSequence(p)
    q = tmp_path / "none"
    with BagWriter(q, 2) as bw:
        bw.camera_info("/cam0/camera_info", T0_NS, K_SMALL, 32, 24)
    with pytest.raises(DataError, match=r"it holds no image topic"):
        RosbagSequence(q)


def test_empty_topic(tmp_path):
    p = tmp_path / "empty"
    with BagWriter(p, 2) as bw:
        bw.camera_info("/cam0/camera_info", T0_NS, K_SMALL, 32, 24)
        bw.conns["/cam0/image_raw"] = bw.w.add_connection("/cam0/image_raw", "sensor_msgs/msg/Image", typestore=bw.ts)
    with pytest.raises(DataError, match=r"Topic /cam0/image_raw of ROS bag .* holds no messages\."):
        RosbagSequence(p, "/cam0/image_raw")


def test_undecodable_frames(tmp_path):
    p = tmp_path / "bad"
    good = cv2.imencode(".png", _small(0))[1].tobytes()
    with BagWriter(p, 2) as bw:
        bw.camera_info("/c/camera_info", T0_NS, K_SMALL, 32, 24)
        bw.camera_info("/t/camera_info", T0_NS, K_SMALL, 32, 24)
        bw.camera_info("/f/camera_info", T0_NS, K_SMALL, 32, 24)
        bw.camera_info("/s/camera_info", T0_NS, K_SMALL, 32, 24)
        for k, t in enumerate(_stamps(3)):
            bw.compressed("/c/image", t, good if k != 1 else b"\x89PNG not really")
            data = np.zeros(32 * 24 - (100 if k == 2 else 0), np.uint8)  # frame 2 is truncated
            bw.image("/t/image", t, _small(k), data=data)
            bw.image("/f/image", t, np.zeros((24, 32), np.float32), "32FC1")
            bw.image("/s/image", t, _small(k) if k != 2 else _small(k, 16, 12))
    c = RosbagSequence(p, "/c/image")
    np.testing.assert_array_equal(c.frame(0), _small(0))
    with pytest.raises(DataError, match=r"Frame 1 \(t=1600000000.054000 s\) of /c/image in .* cannot be decoded"):
        c.frame(1)
    t = RosbagSequence(p, "/t/image")
    with pytest.raises(DataError, match=r"Frame 2 .* of /t/image in .* is truncated: 668 bytes for 24 rows of 32 bytes"):
        t.frame(2)
    with pytest.raises(DataError, match=r"Frame 0 .* has encoding '32FC1' \(pixel type float32\); expected 8 or 16 bit"):
        RosbagSequence(p, "/f/image")
    s = RosbagSequence(p, "/s/image")
    with pytest.raises(DataError, match=r"Frame 2 .* is 16x12, but the sequence is 32x24"):
        s.frame(2)


# --- command line ----------------------------------------------------------------------------------
def _cli(*args: str):
    return CliRunner().invoke(app, list(args))


def test_cli_info_small_bag_and_errors(tmp_path):
    p, _ = _small_bag(tmp_path, ros=1)
    res = _cli("info", "--rosbag", str(p), "--topic", "/cam0/image_raw")
    assert res.exit_code == 0, res.output
    assert "frames        6" in res.stdout and "fx=40.000" in res.stdout and "20.000 Hz" in res.stdout
    res = _cli("info", "--rosbag", f"{p}[1:4]")
    assert res.exit_code == 0 and "frames        3" in res.stdout, res.output
    res = _cli("info", "--rosbag", str(p), "--topic", "/cam9/image_raw")
    assert res.exit_code == 2 and "its image topics are /cam0/image_raw" in res.output
    assert "Traceback" not in res.output and len(res.output.strip().splitlines()) == 1
    res = _cli("info", "--rosbag", str(tmp_path / "missing.bag"), "--topic", "/cam0/image_raw")
    assert res.exit_code == 1 and "does not exist" in res.output
    res = _cli("info", "--kitti", str(tmp_path), "--sequence", "07", "--topic", "/cam0/image_raw")
    assert res.exit_code == 2 and "--topic applies to --rosbag" in res.output
    res = _cli("info", "--rosbag", str(p), "--gt-topic", "/nope")
    assert res.exit_code == 2 and "has no topic /nope; it holds no pose topic" in res.output
    q, _ = _small_bag(tmp_path, ros=2, info=False, name="nocal")
    res = _cli("info", "--rosbag", str(q))
    assert res.exit_code == 0 and "fx=28.800 fy=28.800 cx=15.500 cy=11.500 (assumed)" in res.stdout, res.output


def test_cli_train_and_run_take_the_rosbag_options(tmp_path):
    import sparsenav.cli.run_cmds  # noqa: F401
    import sparsenav.cli.train_cmds  # noqa: F401

    p, _ = _small_bag(tmp_path, ros=2)
    res = _cli("train", "--rosbag", str(p), "--topic", "/cam9/image_raw", "--no-progress", "--out", str(tmp_path / "m.npz"))
    assert res.exit_code == 2 and "has no topic /cam9/image_raw; its image topics are /cam0/image_raw" in res.output, res.output
    assert not (tmp_path / "m.npz").exists()
    res = _cli("run", "--model", str(tmp_path / "m.npz"), "--out", str(tmp_path / "r"), "--synthetic",
               "--gt-topic", "/gt")
    assert res.exit_code == 2 and "--gt-topic applies to --rosbag only" in res.output, res.output
