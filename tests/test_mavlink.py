"""sparsenav.runtime.mavlink against real peers on 127.0.0.1: pymavlink receivers and senders, a
TCP server, a pseudo-terminal for the serial path, and MAVProxy as an independent receiver."""

from __future__ import annotations

import math
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pymavlink")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

from sparsenav.errors import UsageError  # noqa: E402
from sparsenav.geometry import (  # noqa: E402
    CAMERA_FROM_FRD,
    euler_zyx,
    integrate_motions,
    motions_from_poses,
    se3_from_planar,
    yaw_rotation,
)
from sparsenav.io.posefiles import rotmat_to_quat  # noqa: E402
from sparsenav.runtime.mavlink import (  # noqa: E402
    MavlinkInput,
    MavlinkLink,
    MavlinkOutput,
    _Series,
    bench_send,
    frd_from_camera,
    parse_message,
    parse_url,
)
from sparsenav.runtime.stream import FrameResult  # noqa: E402

f32 = np.float32
WARMUP = 3  # frames 0..2 not ready, as a navigator with K1 = 4


# --- helpers -----------------------------------------------------------------------------------------
def _receiver(port: int = 0):
    """A pymavlink receiver on 127.0.0.1 (udpin) and its port."""
    r = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    return r, r.port.getsockname()[1]


def _collect(conn, quiet: float = 0.4, limit: float = 10.0, until=None) -> list:
    """Messages from a pymavlink connection until ``quiet`` s pass without one (or ``until(msgs)``)."""
    out: list = []
    deadline = time.monotonic() + limit
    last = time.monotonic()
    while time.monotonic() < deadline:
        m = conn.recv_match(blocking=True, timeout=0.05)
        if m is not None and m.get_type() != "BAD_DATA":
            out.append(m)
            last = time.monotonic()
            if until is not None and until(out):
                break
        elif time.monotonic() - last > quiet:
            break
    return out


class _Collector:
    """Reads a pymavlink connection in a thread (a burst of frames overflows a socket nobody reads)."""

    def __init__(self, conn) -> None:
        self.conn, self.msgs, self._stop = conn, [], threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None and m.get_type() != "BAD_DATA":
                self.msgs.append(m)

    def stop(self, quiet: float = 0.4) -> list:
        n, t_end = -1, time.monotonic() + 10.0
        while n != len(self.msgs) and time.monotonic() < t_end:
            n = len(self.msgs)
            time.sleep(quiet)
        self._stop.set()
        self._th.join(timeout=2.0)
        return self.msgs


def _of(msgs, kind):
    return [m for m in msgs if m.get_type() == kind]


def _results(poses, times, warmup=WARMUP):
    motions = motions_from_poses(poses)
    out = []
    for i in range(len(poses)):
        ready = i >= warmup
        out.append(FrameResult(frame=i, t=float(times[i]), motion=motions[i].copy(), pose=poses[i].copy(),
                               turn=(i % 5) if ready else None, memberships=None, latency_ms=0.0, ready=ready))
    return out


@pytest.fixture(scope="module")
def kitti07(request):
    """The navigator-shaped trajectory of KITTI 07: the planar motions of the real ground truth,
    integrated (eq. 21-22), at the sequence's real timestamps."""
    root = request.getfixturevalue("kitti_root")
    from sparsenav.data.kitti import KittiSequence

    seq = KittiSequence(root, "07")
    planar = integrate_motions(motions_from_poses(np.asarray(seq.poses)))
    return planar, np.asarray(seq.timestamps, float)


# --- the frame conversion ----------------------------------------------------------------------------
def test_frd_from_camera_is_the_exact_axis_change():
    C = CAMERA_FROM_FRD
    # camera x right, y down, z forward -> FRD x forward, y right, z down
    np.testing.assert_array_equal(C.T @ np.array([1.0, 2.0, 3.0]), [3.0, 1.0, 2.0])
    prev = se3_from_planar(np.array([0.4, 2.0, -0.2]))
    prev[1, 3] = 0.5  # the camera 0.5 m below the first frame's
    motion = np.array([0.1, 0.7, 0.05])  # a right turn of 0.05 rad
    pose = prev @ se3_from_planar(motion)
    s = frd_from_camera(pose, motion, 0.1)
    np.testing.assert_array_equal(s.position, [pose[2, 3], pose[0, 3], pose[1, 3]])
    assert s.attitude[2] == pytest.approx(-0.2 + 0.05, abs=1e-12)  # positive yaw = right turn, in both frames
    assert s.attitude[0] == 0.0 and s.attitude[1] == 0.0
    np.testing.assert_allclose(s.rotation, C.T @ pose[:3, :3] @ C, atol=1e-12)
    np.testing.assert_allclose(s.velocity, C.T @ (pose[:3, 3] - prev[:3, 3]) / 0.1, atol=1e-12)
    # in today's body frame: the step (dx, dz) of the previous camera frame, turned back by the step's yaw
    np.testing.assert_allclose(s.body_velocity, C.T @ yaw_rotation(0.05).T @ [1.0, 0.0, 7.0], atol=1e-12)
    assert s.yaw_rate == pytest.approx(0.5)
    x, y, z, w = rotmat_to_quat(s.rotation)
    np.testing.assert_allclose(s.quaternion, [w, x, y, z], atol=1e-12)
    # roll and pitch of an attitude input, with the navigator's yaw
    s2 = frd_from_camera(pose, motion, 0.1, roll=0.1, pitch=-0.2)
    np.testing.assert_allclose(s2.rotation, euler_zyx(np.array([0.1, -0.2, s.attitude[2]])), atol=1e-12)
    np.testing.assert_allclose(s2.velocity, s.velocity, atol=1e-12)
    np.testing.assert_allclose(s2.rotation @ s2.body_velocity, s.velocity, atol=1e-12)
    x, y, z, w = rotmat_to_quat(s2.rotation)
    np.testing.assert_allclose(s2.quaternion, [w, x, y, z], atol=1e-12)
    # no motion or no interval: no velocity
    assert np.isnan(frd_from_camera(pose).velocity).all() and np.isnan(frd_from_camera(pose, motion, 0.0).yaw_rate)


# --- output on a real trajectory ---------------------------------------------------------------------
@pytest.mark.realdata
def test_vision_messages_for_kitti07_match_the_trajectory(kitti07):
    poses, times = kitti07
    results = _results(poses, times)
    recv, port = _receiver()
    try:
        out = MavlinkOutput(f"udpout:127.0.0.1:{port}")
        col = _Collector(recv)
        for r in results:
            out.send_frame(r)
            time.sleep(0.002)  # faster than the camera, slow enough for a Python receiver
        msgs = col.stop()
        stats = out.stats()
        out.close()
    finally:
        recv.close()
    n, ready = len(results), len(results) - WARMUP
    vpe, vse, turns = _of(msgs, "VISION_POSITION_ESTIMATE"), _of(msgs, "VISION_SPEED_ESTIMATE"), _of(msgs, "NAMED_VALUE_INT")
    assert (len(vpe), len(vse), len(turns)) == (ready, ready, ready)
    assert stats["lost"] == 0 and stats["frames"] == n and stats["estimates"] == ready
    assert {(m.get_srcSystem(), m.get_srcComponent()) for m in msgs} == {(1, 197)}
    usec = np.array([m.usec for m in vpe])
    assert np.all(np.diff(usec) > 0)
    np.testing.assert_array_equal(usec, np.round(times[WARMUP:] * 1e6).astype(np.int64))
    np.testing.assert_array_equal([m.usec for m in vse], usec)
    # position: the axis change, exact to the message's float32
    p = poses[WARMUP:, :3, 3]
    got = np.array([[m.x, m.y, m.z] for m in vpe])
    np.testing.assert_array_equal(got, np.stack([p[:, 2], p[:, 0], p[:, 1]], axis=1).astype(f32))
    assert np.all(got[:, 2] == 0.0)  # the planar navigator's height
    # attitude: the integrated yaw, 0 roll and pitch
    yaw = np.cumsum(np.nan_to_num(motions_from_poses(poses)[:, 2]))[WARMUP:]
    np.testing.assert_allclose([m.yaw for m in vpe], np.remainder(yaw + np.pi, 2 * np.pi) - np.pi, atol=2e-6)
    assert all(m.roll == 0.0 and m.pitch == 0.0 and m.reset_counter == 0 for m in vpe)
    # velocity: the pose difference over the frame interval, in the local FRD frame
    dp = (poses[WARMUP:, :3, 3] - poses[WARMUP - 1:-1, :3, 3]) / np.diff(times)[WARMUP - 1:, None]
    np.testing.assert_allclose([[m.x, m.y, m.z] for m in vse], (CAMERA_FROM_FRD.T @ dp.T).T, rtol=1e-6, atol=1e-5)
    speed = np.linalg.norm([[m.x, m.y] for m in vse], axis=1)
    assert 3.0 < np.median(speed) < 9.0  # KITTI 07: about 0.6 m a frame at 10 Hz
    # covariance: diagonal, the position's growing with the path
    c0, c1 = np.array(vpe[0].covariance), np.array(vpe[-1].covariance)
    diag = [0, 6, 11, 15, 18, 20]
    assert np.all(np.delete(c0, diag) == 0) and c0[0] == c0[6] == c0[11] and c0[15] == pytest.approx(0.05 ** 2)
    assert c1[0] > c0[0] and c1[0] == pytest.approx((0.1 + 0.02 * np.sum(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1))) ** 2, rel=1e-5)
    assert np.array(vse[0].covariance)[[0, 4, 8]] == pytest.approx([0.09] * 3)
    # the turn command: the class index per ready frame, time in ms
    assert [m.name for m in turns] == ["turn"] * ready
    assert [m.value for m in turns] == [r.turn for r in results[WARMUP:]]
    np.testing.assert_array_equal([m.time_boot_ms for m in turns], usec // 1000)


@pytest.mark.realdata
def test_odometry_mode_for_kitti07(kitti07):
    poses, times = kitti07[0][:40], kitti07[1][:40]
    results = _results(poses, times)
    att = (0.05, -0.1, 9.9)  # an autopilot's attitude: its roll and pitch are sent, its yaw is not
    recv, port = _receiver()
    try:
        with MavlinkOutput(f"udpout:127.0.0.1:{port}", message="ODOMETRY") as out:
            col = _Collector(recv)
            for r in results:
                out.send_frame(r, attitude=att)
                time.sleep(0.002)
            odo = _of(col.stop(), "ODOMETRY")
    finally:
        recv.close()
    assert len(odo) == len(results) - WARMUP
    for m, r, prev in zip(odo, results[WARMUP:], results[WARMUP - 1:]):
        s = frd_from_camera(r.pose, r.motion, r.t - prev.t, roll=att[0], pitch=att[1])
        assert (m.frame_id, m.child_frame_id) == (mav.MAV_FRAME_LOCAL_FRD, mav.MAV_FRAME_BODY_FRD)
        assert m.estimator_type == mav.MAV_ESTIMATOR_TYPE_VIO and m.reset_counter == 0
        assert m.time_usec == round(r.t * 1e6)
        np.testing.assert_array_equal([m.x, m.y, m.z], s.position.astype(f32))
        np.testing.assert_allclose(m.q, s.quaternion, atol=1e-6)
        R = euler_zyx(np.array([att[0], att[1], s.attitude[2]]))
        x, y, z, w = rotmat_to_quat(R)
        np.testing.assert_allclose(m.q, [w, x, y, z], atol=1e-6)
        np.testing.assert_allclose([m.vx, m.vy, m.vz], R.T @ s.velocity, rtol=1e-5, atol=1e-5)
        assert math.isnan(m.rollspeed) and math.isnan(m.pitchspeed)
        assert m.yawspeed == pytest.approx(r.motion[2] / (r.t - prev.t), rel=1e-5, abs=1e-6)
        assert m.pose_covariance[0] > 0 and m.velocity_covariance[0] == pytest.approx(0.09)


def test_unknown_message_name_is_refused_before_the_link_opens():
    with pytest.raises(UsageError, match=r"^Unknown MAVLink message 'pose'.*\.$"):
        MavlinkOutput("udpout:127.0.0.1:9", message="pose")
    assert parse_message("Vision") == "vision" and parse_message("VISION_POSITION_ESTIMATE") == "vision"
    assert parse_message("odometry") == "odometry"


# --- heartbeat, resets, the turn ---------------------------------------------------------------------
def test_heartbeat_once_a_second_with_our_ids():
    recv, port = _receiver()
    try:
        with MavlinkLink(f"udpout:127.0.0.1:{port}", source_system=42, source_component=191):
            t0 = time.monotonic()
            hb = []
            while time.monotonic() - t0 < 2.6:
                m = recv.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
                if m is not None:
                    hb.append((time.monotonic(), m))
    finally:
        recv.close()
    assert len(hb) == 3  # at 0, 1 and 2 s
    assert np.diff([t for t, _ in hb]) == pytest.approx([1.0, 1.0], abs=0.25)
    m = hb[0][1]
    assert (m.get_srcSystem(), m.get_srcComponent()) == (42, 191)
    assert (m.type, m.autopilot, m.system_status) == (mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                                      mav.MAV_STATE_ACTIVE)
    assert m.mavlink_version == 3


def test_timesync_requests_are_answered_with_the_monotonic_clock():
    with MavlinkLink("udpin:127.0.0.1:0", heartbeat_period=None) as link:
        ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{link.local_port}", source_system=1, source_component=1)
        try:
            before = time.monotonic_ns()
            ap.mav.send(mav.MAVLink_timesync_message(0, 123456789))
            got = _of(_collect(ap, quiet=1.0, until=lambda ms: bool(_of(ms, "TIMESYNC"))), "TIMESYNC")
        finally:
            ap.close()
    assert len(got) == 1 and got[0].ts1 == 123456789 and before <= got[0].tc1 <= time.monotonic_ns()


def test_reset_counter_rises_on_reset_and_on_a_new_run():
    motion = np.array([0.0, 0.5, 0.0])
    run = [FrameResult(frame=i, t=0.1 * i, motion=motion if i else np.full(3, np.nan),
                       pose=se3_from_planar(motion * i), turn=0, memberships=None, latency_ms=0.0, ready=i >= 1)
           for i in range(4)]
    recv, port = _receiver()
    try:
        with MavlinkOutput(f"udpout:127.0.0.1:{port}", heartbeat_period=None) as out:
            for r in run:
                out.send_frame(r)
            out.reset()  # Navigator.reset(): a new flight
            out.reset()  # twice without a frame between: still one reset
            for r in run:
                out.send_frame(r)
            for r in run:  # a new run seen in the results themselves (motion NaN, time back)
                out.send_frame(r)
            assert out.reset_counter == 2
            msgs = _collect(recv)
    finally:
        recv.close()
    vpe = _of(msgs, "VISION_POSITION_ESTIMATE")
    assert [m.reset_counter for m in vpe] == [0] * 3 + [1] * 3 + [2] * 3
    assert [m.reset_counter for m in _of(msgs, "VISION_SPEED_ESTIMATE")] == [0] * 3 + [1] * 3 + [2] * 3
    assert len(_of(msgs, "NAMED_VALUE_INT")) == 9


def test_warmup_frames_send_positions_only_when_asked():
    motion = np.array([0.0, 0.5, 0.0])
    run = [FrameResult(frame=i, t=0.1 * i, motion=motion if i else np.full(3, np.nan), pose=se3_from_planar(motion * i),
                       turn=None if i < 2 else 1, memberships=None, latency_ms=0.0, ready=i >= 2) for i in range(4)]
    recv, port = _receiver()
    try:
        with MavlinkOutput(f"udpout:127.0.0.1:{port}", heartbeat_period=None, send_warmup=True) as out:
            for r in run:
                out.send_frame(r)
            msgs = _collect(recv)
    finally:
        recv.close()
    assert [m.x for m in _of(msgs, "VISION_POSITION_ESTIMATE")] == [0.0, 0.5, 1.0, 1.5]
    assert len(_of(msgs, "VISION_SPEED_ESTIMATE")) == 2 and len(_of(msgs, "NAMED_VALUE_INT")) == 2


# --- a link that drops and comes back ----------------------------------------------------------------
def _frame(i):
    m = np.array([0.0, 0.1, 0.0])
    return FrameResult(frame=i, t=0.02 * i, motion=m, pose=se3_from_planar(m * i), turn=0, memberships=None,
                       latency_ms=0.0, ready=True)


def test_udp_receiver_gone_and_back_warns_once_and_recovers():
    recv, port = _receiver()
    out = MavlinkOutput(f"udpout:127.0.0.1:{port}", heartbeat_period=0.2)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for i in range(10):
                out.send_frame(_frame(i))
            assert len(_of(_collect(recv, quiet=0.2), "VISION_POSITION_ESTIMATE")) == 10
            recv.close()  # the receiver goes away
            i = 10
            t_end = time.monotonic() + 1.5
            while time.monotonic() < t_end:
                out.send_frame(_frame(i))
                i += 1
                time.sleep(0.02)
            assert not out.link.up and out.link.n_lost > 0
            recv, _ = _receiver(port)  # ...and comes back on the same port
            got = []
            t_end = time.monotonic() + 8.0
            while time.monotonic() < t_end and len(got) < 5:
                out.send_frame(_frame(i))
                i += 1
                got += _of(_collect(recv, quiet=0.05, limit=0.1), "VISION_POSITION_ESTIMATE")
            assert len(got) >= 5 and out.link.up
        drops = [w for w in caught if issubclass(w.category, RuntimeWarning) and "dropped" in str(w.message)]
        assert len(drops) == 1, [str(w.message) for w in caught]
        assert str(drops[0].message).startswith(f"MAVLink link udpout:127.0.0.1:{port} dropped (connection refused)")
        s = out.stats()
        assert s["drops"] == 1 and s["reconnects"] == 1 and s["lost"] > 0
    finally:
        out.close()
        recv.close()


def test_tcp_peer_reset_and_back():
    server = socket.create_server(("127.0.0.1", 0))
    server.settimeout(5.0)
    port = server.getsockname()[1]
    parser = mav.MAVLink(None)
    parser.robust_parsing = True

    def read(conn, seconds):
        msgs = []
        conn.settimeout(0.05)
        t_end = time.monotonic() + seconds
        while time.monotonic() < t_end:
            try:
                data = conn.recv(65535)
            except TimeoutError:
                continue
            if not data:
                break
            msgs += [m for m in (parser.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
        return msgs

    out = MavlinkOutput(f"tcp:127.0.0.1:{port}", heartbeat_period=0.3)
    try:
        conn, _ = server.accept()
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for i in range(5):
                out.send_frame(_frame(i))
            assert len(_of(read(conn, 0.3), "VISION_POSITION_ESTIMATE")) == 5
            conn.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
            conn.close()  # a reset
            deadline = time.monotonic() + 3.0
            while out.link.up and time.monotonic() < deadline:
                out.send_frame(_frame(0))
                time.sleep(0.02)
            assert not out.link.up
            conn, _ = server.accept()  # the link thread connects again
            deadline = time.monotonic() + 3.0
            while not out.link.up and time.monotonic() < deadline:
                time.sleep(0.02)
            for i in range(5):
                out.send_frame(_frame(i))
            assert len(_of(read(conn, 0.5), "VISION_POSITION_ESTIMATE")) == 5
        assert len([w for w in caught if "dropped" in str(w.message)]) == 1
        assert out.link.n_reconnects == 1
        conn.close()
    finally:
        out.close()
        server.close()


def test_serial_link_on_a_pseudo_terminal_and_unplugged():
    pytest.importorskip("serial")
    master, slave = os.openpty()
    name = os.ttyname(slave)
    os.close(slave)
    parser = mav.MAVLink(None)
    parser.robust_parsing = True
    out = MavlinkOutput(f"{name},115200", heartbeat_period=None)
    try:
        for i in range(5):
            out.send_frame(_frame(i))
        msgs: list = []
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and len(_of(msgs, "NAMED_VALUE_INT")) < 5:
            if select.select([master], [], [], 0.1)[0]:
                msgs += [m for m in (parser.parse_buffer(os.read(master, 65535)) or []) if m.get_type() != "BAD_DATA"]
        assert len(_of(msgs, "VISION_POSITION_ESTIMATE")) == 5 and len(_of(msgs, "NAMED_VALUE_INT")) == 5
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            os.close(master)  # unplugged
            master = None
            deadline = time.monotonic() + 3.0
            while out.link.up and time.monotonic() < deadline:
                out.send_frame(_frame(0))
                time.sleep(0.02)
        assert not out.link.up and len([w for w in caught if "dropped" in str(w.message)]) == 1
    finally:
        out.close()
        if master is not None:
            os.close(master)


# --- input -------------------------------------------------------------------------------------------
def _distance(cm, orientation=mav.MAV_SENSOR_ROTATION_PITCH_270, lo=20, hi=4000):
    return mav.MAVLink_distance_sensor_message(0, lo, hi, cm, mav.MAV_DISTANCE_SENSOR_LASER, 0, orientation, 255)


def test_input_heights_and_attitude_from_a_pymavlink_autopilot():
    inp = MavlinkInput("udpin:127.0.0.1:0", max_age=0.3, heartbeat_period=None)
    ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{inp.link.local_port}", source_system=1, source_component=1)
    try:
        ap.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, mav.MAV_STATE_ACTIVE)
        # the input asks the autopilot for its streams
        cmds = _of(_collect(ap, quiet=1.0, until=lambda ms: len(_of(ms, "COMMAND_LONG")) >= 3), "COMMAND_LONG")
        assert {int(c.param1) for c in cmds} == {mav.MAVLINK_MSG_ID_ATTITUDE, mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                                mav.MAVLINK_MSG_ID_DISTANCE_SENSOR}
        assert all(c.command == mav.MAV_CMD_SET_MESSAGE_INTERVAL and c.param2 == 50000 and c.target_system == 1
                   for c in cmds) and inp.autopilot == (1, 1)
        assert inp.height_at(time.monotonic()) is None and inp.attitude_at(time.monotonic()) is None
        # level flight at 3.30 m (twice KITTI's camera height) by the rangefinder
        for _ in range(5):
            ap.mav.send(mav.MAVLink_attitude_message(0, 0.0, 0.0, 1.0, 0, 0, 0))
            ap.mav.send(_distance(330))
            time.sleep(0.02)
        ap.mav.send(_distance(5000))  # beyond max_distance
        ap.mav.send(_distance(10))  # below min_distance
        ap.mav.send(_distance(120, orientation=mav.MAV_SENSOR_ROTATION_NONE))  # a forward rangefinder
        ap.mav.send(mav.MAVLink_global_position_int_message(0, 0, 0, 0, 12345, 0, 0, 0, 0))
        time.sleep(0.15)
        now = time.monotonic()
        assert inp.height_at(now) == (pytest.approx(3.30), "rangefinder")
        assert inp.attitude_at(now) == pytest.approx((0.0, 0.0, 1.0))
        assert inp.n_out_of_range == 2 and inp.n_ranges == 5
        # banked: the slant range is tilt-compensated with the attitude of its time
        for _ in range(3):
            ap.mav.send(mav.MAVLink_attitude_message(0, 0.2, -0.1, 1.0, 0, 0, 0))
            ap.mav.send(_distance(330))
            time.sleep(0.02)
        time.sleep(0.1)
        assert inp.height_at(time.monotonic())[0] == pytest.approx(3.30 * math.cos(0.2) * math.cos(-0.1), abs=1e-6)
        assert inp.attitude_at(time.monotonic()) == pytest.approx((0.2, -0.1, 1.0), abs=1e-6)
        # stale after max_age
        time.sleep(0.45)
        assert inp.height_at(time.monotonic()) is None and inp.attitude_at(time.monotonic()) is None
        # the altitude above home when there is no rangefinder reading
        ap.mav.send(mav.MAVLink_global_position_int_message(0, 0, 0, 0, 12345, 0, 0, 0, 0))
        time.sleep(0.1)
        assert inp.height_at(time.monotonic()) == (pytest.approx(12.345), "home")
        assert inp.stats()["home"] == 2
    finally:
        ap.close()
        inp.close()


def test_input_home_only_and_rangefinder_only():
    with MavlinkInput("udpin:127.0.0.1:0", height="rangefinder", request_hz=None, heartbeat_period=None) as inp:
        ap = mavutil.mavlink_connection(f"udpout:127.0.0.1:{inp.link.local_port}", source_system=1, source_component=1)
        ap.mav.send(mav.MAVLink_global_position_int_message(0, 0, 0, 0, 5000, 0, 0, 0, 0))
        time.sleep(0.2)
        assert inp.height_at(time.monotonic()) is None and inp.n_home == 1
        ap.close()
    with pytest.raises(UsageError, match="Unknown MAVLink height source 'baro'"):
        MavlinkInput("udpin:127.0.0.1:0", height="baro")


def test_series_matches_by_time():
    s = _Series(10.0, 1)
    s.add(10.0, (1.0,))
    s.add(10.2, (3.0,))
    assert s.at(10.1, 0.5) == pytest.approx((2.0,))  # interpolated
    assert s.at(10.3, 0.5) == (3.0,)  # after the newest: held while fresh
    assert s.at(10.71, 0.5) is None  # stale
    assert s.at(9.8, 0.5) == (1.0,) and s.at(9.4, 0.5) is None
    assert s.at(10.1, 0.08) is None  # both readings further than max_age
    a = _Series(10.0, 3, angles=True)
    a.add(0.0, (0.0, 0.0, math.pi - 0.1))
    a.add(1.0, (0.0, 0.0, -math.pi + 0.1))  # across +-pi
    assert abs(a.at(0.5, 1.0)[2]) == pytest.approx(math.pi)
    assert a.at(0.25, 1.0)[2] == pytest.approx(math.pi - 0.05)


# --- MAVProxy as an independent receiver -------------------------------------------------------------
def _mavproxy() -> str | None:
    here = Path(sys.executable).parent / "mavproxy.py"
    return str(here) if here.is_file() else shutil.which("mavproxy.py")


def test_mavproxy_receives_and_logs_our_messages(tmp_path):
    exe = _mavproxy()
    if exe is None:
        pytest.skip("MAVProxy is not installed (.ci/run installs it with pip --no-deps: its opencv-python "
                    "dependency would replace opencv-python-headless)")
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    tlog = tmp_path / "mav.tlog"
    log = open(tmp_path / "mavproxy.out", "w")  # noqa: SIM115
    proc = subprocess.Popen([sys.executable, exe, f"--master=udpin:127.0.0.1:{port}", "--daemon", "--non-interactive",
                             f"--logfile={tlog}", f"--state-basedir={tmp_path}", "--default-modules=",
                             "--cmd=set flushlogs 1"],  # the log on disk as it is received: the test reads it live
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, cwd=tmp_path)

    def ours() -> list:
        """Our messages in MAVProxy's telemetry log so far (a record still being written is read next time)."""
        if not tlog.exists():
            return []
        logged = mavutil.mavlink_connection(str(tlog))
        msgs = []
        while (m := logged.recv_match()) is not None:
            if m.get_type() != "BAD_DATA" and m.get_srcSystem() == 1 and m.get_srcComponent() == 197:
                msgs.append(m)
        logged.close()
        return msgs

    def out_text() -> str:
        return (tmp_path / "mavproxy.out").read_text()[-500:]

    try:
        deadline = time.monotonic() + 60.0
        while "Waiting for heartbeat" not in (tmp_path / "mavproxy.out").read_text():
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail("MAVProxy did not start: " + out_text())
            time.sleep(0.1)
        # MAVProxy logs a link's messages only some time after it has seen its heartbeat, and under load it lags
        # behind its socket (on SIGTERM what is still queued is not logged): fixed warm-up and wind-down times lost
        # frames on loaded CI machines (the first 23 once; in a later run, after a 1.5 s warm-up and a 0.5 s wind-down,
        # 5 of the 20 checked ones). So the test waits for the log itself: unchecked frames until one is logged, the
        # 20 checked ones, then unchecked frames until one sent after them is logged; MAVProxy reads its socket in
        # order, so none of the checked ones is pending then.
        with MavlinkOutput(f"udpout:127.0.0.1:{port}", heartbeat_period=0.2) as out:
            k = 0

            def send_until_logged(frame: int, what: str) -> None:
                nonlocal k
                usec = round(_frame(frame).t * 1e6)
                deadline, next_read = time.monotonic() + 60.0, 0.0
                while True:
                    out.send_frame(_frame(k))
                    k += 1
                    time.sleep(0.01)
                    if time.monotonic() >= next_read:
                        if any(m.usec >= usec for m in _of(ours(), "VISION_POSITION_ESTIMATE")):
                            return
                        next_read = time.monotonic() + 0.25
                    if proc.poll() is not None or time.monotonic() > deadline:
                        pytest.fail(f"MAVProxy logged no {what} frame in 60 s: " + out_text())

            send_until_logged(0, "warm-up")
            checked = k
            results = [_frame(i) for i in range(checked, checked + 20)]
            for r in results:
                out.send_frame(r)
                time.sleep(0.01)
            k += 20
            send_until_logged(k, "trailing")
            assert out.link.up and out.link.n_lost == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)
        log.close()
    msgs = ours()
    first, last = round(results[0].t * 1e6), round(results[-1].t * 1e6)  # the checked frames: every message, in order
    vpe = [m for m in _of(msgs, "VISION_POSITION_ESTIMATE") if first <= m.usec <= last]
    speed = [m for m in _of(msgs, "VISION_SPEED_ESTIMATE") if first <= m.usec <= last]
    turns = [m for m in _of(msgs, "NAMED_VALUE_INT") if first // 1000 <= m.time_boot_ms <= last // 1000]
    assert len(vpe) == 20 and len(speed) == 20 and len(turns) == 20
    assert [round(m.x, 5) for m in vpe] == [round(0.1 * i, 5) for i in range(checked, checked + 20)]
    assert [m.usec for m in vpe] == [round(r.t * 1e6) for r in results]
    assert _of(msgs, "HEARTBEAT")


# --- bad input ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("url", ["", "udp:127.0.0.1", "udpout:127.0.0.1", "udpout:127.0.0.1:99999", "tcp::5760",
                                 "tcp:127.0.0.1:0", "COM3", "ttyUSB0:57600", "/dev/ttyUSB0:fast", "http://x:1"])
def test_malformed_urls_are_one_sentence(url):
    with pytest.raises(UsageError) as e:
        parse_url(url)
    msg = str(e.value)
    assert msg.startswith("MAVLink URL") and msg.endswith(".") and "\n" not in msg


def test_url_forms():
    assert parse_url("udpout:127.0.0.1:14550").kind == "udpout"
    assert parse_url("udpin:0.0.0.0:0").port == 0
    s = parse_url("/dev/ttyAMA0:921600")
    assert (s.kind, s.device, s.baud) == ("serial", "/dev/ttyAMA0", 921600)
    assert parse_url("/dev/ttyUSB0,57600").baud == 57600 and parse_url("serial:/dev/ttyS1").baud == 57600


def test_unreachable_peers_are_one_sentence():
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]  # bound, not listening: refused
    try:
        with pytest.raises(UsageError, match=rf"^MAVLink peer tcp:127.0.0.1:{port} refused the connection"):
            MavlinkOutput(f"tcp:127.0.0.1:{port}")
    finally:
        s.close()
    with pytest.raises(UsageError, match="cannot be resolved"):
        MavlinkOutput("udpout:no-such-host.invalid:14550")
    with pytest.raises(UsageError, match=r"^MAVLink serial device /dev/ttyNOPE9 does not exist"):
        MavlinkOutput("/dev/ttyNOPE9:921600")
    with pytest.raises(UsageError, match="cannot be opened"):
        MavlinkOutput("/dev/null:57600")  # not a tty
    busy = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    busy.bind(("127.0.0.1", 0))
    try:
        with pytest.raises(UsageError, match=r"cannot be opened: address already in use\.$"):
            MavlinkInput(f"udpin:127.0.0.1:{busy.getsockname()[1]}")
    finally:
        busy.close()


# --- cost --------------------------------------------------------------------------------------------
def test_bench_send_to_a_local_receiver():
    r = bench_send(n=300)
    assert r["frames"] == 300 and r["lost"] == 0 and r["received"] == r["sent"] == 3 * 300 - 1
    assert 0 < r["ms_median"] < 5.0  # the target is 0.3 ms (about 0.06 on the development VM); CI may be slower
    r = bench_send(n=50, message="odometry")
    assert r["received"] == r["sent"] == 2 * 50 - 1


def test_link_threads_end_on_close():
    before = {t.ident for t in threading.enumerate()}
    link = MavlinkLink("udpin:127.0.0.1:0")
    link.close()
    assert not [t for t in threading.enumerate() if t.ident not in before and t.name == "sparsenav-mavlink"]
