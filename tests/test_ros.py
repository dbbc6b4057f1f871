"""Poses for ROS messages (``sparsenav.runtime.ros``) and the ROS node of docs/runtime.md, run
against stand-ins for the ROS modules (no ROS installed) on real KITTI frames."""

from __future__ import annotations

import math
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sparsenav.geometry import se3, yaw_rotation
from sparsenav.runtime.ros import OPTICAL_IN_FLU, WORLD_FRAME, pose_stamped_fields, pose_to_position_quaternion

DOC = Path(__file__).resolve().parents[1] / "docs" / "runtime.md"


def test_identity():
    assert pose_to_position_quaternion(np.eye(4)) == ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))


def test_right_turn_of_90_degrees_about_camera_y():
    """yaw > 0 is a right turn (forward z goes to right x): a rotation of +90° about the camera's y axis."""
    T = se3(yaw_rotation(np.pi / 2), np.array([1.0, 2.0, 3.0]))
    assert T[:3, :3] @ np.array([0, 0, 1.0]) == pytest.approx([1, 0, 0], abs=1e-12)
    xyz, q = pose_to_position_quaternion(T)
    assert xyz == (1.0, 2.0, 3.0)
    assert q == pytest.approx((0.0, math.sqrt(0.5), 0.0, math.sqrt(0.5)), abs=1e-12)


def test_random_rotation_round_trip_unit_norm_and_3x4():
    rng = np.random.default_rng(7)
    for R in Rotation.random(20, random_state=3).as_matrix():
        t = rng.normal(size=3)
        T = se3(R, t)
        xyz, q = pose_to_position_quaternion(T)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12) and q[3] >= 0
        assert Rotation.from_quat(q).as_matrix() == pytest.approx(R, abs=1e-9)
        assert xyz == pytest.approx(tuple(t))
        assert pose_to_position_quaternion(T[:3]) == (xyz, q)


def test_message_fields_and_world_frame():
    f = pose_stamped_fields(se3(yaw_rotation(-0.3), np.zeros(3)), stamp=12.5)
    assert f["header"] == {"stamp": 12.5, "frame_id": WORLD_FRAME}
    o = f["pose"]["orientation"]
    assert (o["x"], o["y"], o["z"], o["w"]) == pytest.approx((0.0, math.sin(-0.15), 0.0, math.cos(-0.15)))
    assert f["pose"]["position"] == {"x": 0.0, "y": 0.0, "z": 0.0}
    assert pose_stamped_fields(np.eye(4), frame_id="odom")["header"]["frame_id"] == "odom"


def test_optical_in_flu():
    """Optical forward z is REP-103 forward x, optical right x is -y (left), optical down y is -z (up)."""
    R = Rotation.from_quat(OPTICAL_IN_FLU).as_matrix()
    assert R == pytest.approx(np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float), abs=1e-12)


@pytest.mark.parametrize("T,what", [
    (np.eye(3), "4x4 or 3x4"),
    (np.diag([1.0, 1.0, -1.0, 1.0]), "not a rotation"),
    (np.diag([2.0, 1.0, 1.0, 1.0]), "not a rotation"),
    (np.full((4, 4), np.nan), "NaN"),
])
def test_bad_poses(T, what):
    with pytest.raises(ValueError, match=what):
        pose_to_position_quaternion(T)


# --- the node of docs/runtime.md ---------------------------------------------------------------
class _Msg:
    """A genpy-like message: positional or keyword fields, unknown fields refused."""

    _fields: tuple[str, ...] = ()

    def __init__(self, *args, **kwargs):
        if args and kwargs:
            raise TypeError("positional and keyword fields mixed")
        kwargs.update(zip(self._fields, args))
        unknown = set(kwargs) - set(self._fields)
        if unknown:
            raise AttributeError(f"{type(self).__name__} has no fields {sorted(unknown)}")
        for k in self._fields:
            setattr(self, k, kwargs.get(k))


def _msg(name: str, *fields: str) -> type:
    return type(name, (_Msg,), {"_fields": fields})


class _Stamp:
    def __init__(self, t: float) -> None:
        self.t = t

    def to_sec(self) -> float:
        return self.t


def _fake_ros(params: dict) -> tuple[dict[str, types.ModuleType], dict]:
    state: dict = {"published": {}, "subscribers": [], "shutdown": []}
    rospy = types.ModuleType("rospy")
    rospy.init_node = lambda name, **kw: state.setdefault("node", name)

    def get_param(name, default=KeyError):
        if name in params:
            return params[name]
        if default is KeyError:
            raise KeyError(name)
        return default

    class Publisher:
        def __init__(self, name, msg_type, queue_size=None):
            self.msg_type = msg_type
            self.msgs = state["published"].setdefault(name, [])

        def publish(self, msg):
            assert isinstance(msg, self.msg_type)
            self.msgs.append(msg)

    rospy.get_param = get_param
    rospy.Publisher = Publisher
    rospy.Subscriber = lambda topic, msg_type, cb, **kw: state["subscribers"].append((topic, cb))
    rospy.on_shutdown = state["shutdown"].append
    rospy.spin = lambda: None
    cv_bridge = types.ModuleType("cv_bridge")

    class CvBridge:
        def imgmsg_to_cv2(self, msg, desired_encoding="passthrough"):
            assert desired_encoding == "mono8"
            if msg.data is None:
                raise ValueError("undecodable")
            return msg.data

    cv_bridge.CvBridge = CvBridge
    mods = {"rospy": rospy, "cv_bridge": cv_bridge}
    for pkg, names in {"geometry_msgs": {"Point": ("x", "y", "z"), "Quaternion": ("x", "y", "z", "w"),
                                         "Pose": ("position", "orientation"), "PoseStamped": ("header", "pose")},
                       "sensor_msgs": {"Image": ("header", "data")},
                       "std_msgs": {"Header": ("seq", "stamp", "frame_id"), "String": ("data",)}}.items():
        mod, sub = types.ModuleType(pkg), types.ModuleType(f"{pkg}.msg")
        for n, fields in names.items():
            setattr(sub, n, _msg(n, *fields))
        mod.msg = sub
        mods[pkg], mods[f"{pkg}.msg"] = mod, sub
    return mods, state


def _doc_node_code() -> str:
    text = DOC.read_text(encoding="utf-8")
    part = text[text.index("### Example: a ROS 1 node"):]
    return part[part.index("```python\n") + len("```python\n"):part.index("\n```", part.index("```python\n"))]


@pytest.mark.realdata
def test_docs_ros_node_publishes_valid_world_poses(kitti_root, tmp_path, monkeypatch, tiny_config):
    from sparsenav.data.sources import SourceSpec, open_source
    from sparsenav.experiments.protocols import load_training_data
    from sparsenav.training.model import NavigationModel

    cfg = tiny_config(**{"labels.lookahead": 5})
    prepared, geometric = load_training_data(cfg, [SourceSpec("kitti", path=str(kitti_root), sequence="07",
                                                              frames=(0, 40))], progress=False)
    NavigationModel(cfg).fit(prepared, geometric, progress=False).save(tmp_path / "model.npz")
    seq = open_source(SourceSpec("kitti", path=str(kitti_root), sequence="07", frames=(40, 60)))
    cam = seq.camera
    mods, state = _fake_ros({"~K": cam.K.ravel().tolist(), "~width": cam.width, "~height": cam.height,
                             "~model": str(tmp_path / "model.npz")})
    for name, mod in mods.items():
        monkeypatch.setitem(sys.modules, name, mod)
    ns = {"__name__": "__main__"}
    exec(compile(_doc_node_code(), str(DOC), "exec"), ns)  # noqa: S102 - the documented node
    (topic, on_image), = state["subscribers"]
    assert topic == "/camera/image_raw"
    Image, Header = mods["sensor_msgs.msg"].Image, mods["std_msgs.msg"].Header
    n = len(seq)
    for i in range(n):
        on_image(Image(header=Header(seq=i, stamp=_Stamp(0.1 * i), frame_id="camera"), data=seq.frame(i)))
    with pytest.warns(RuntimeWarning, match="could not be decoded"):
        on_image(Image(header=Header(seq=n, stamp=_Stamp(0.1 * n), frame_id="camera"), data=None))
    traj_poses = ns["nav"].trajectory().poses
    for fn in state["shutdown"]:
        fn()
    poses = state["published"]["~pose"]
    assert len(poses) == n and len(state["published"]["~turn"]) == n - 2  # K1 - 1 = 2 frames fill the buffer
    assert poses[0].pose.orientation.w == pytest.approx(1.0)  # the first camera is the world frame
    for i, msg in enumerate(poses):
        assert msg.header.frame_id == WORLD_FRAME != "camera" and msg.header.stamp.to_sec() == pytest.approx(0.1 * i)
        o, p = msg.pose.orientation, msg.pose.position
        q = np.array([o.x, o.y, o.z, o.w], float)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-9) and o.w > 0
        assert Rotation.from_quat(q).as_matrix() == pytest.approx(traj_poses[i][:3, :3], abs=1e-9)
        assert (p.x, p.y, p.z) == pytest.approx(tuple(traj_poses[i][:3, 3]))
    assert max(abs(m.pose.orientation.y) for m in poses) > 1e-4  # the estimate turns: not all identity
