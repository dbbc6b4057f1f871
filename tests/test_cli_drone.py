"""``sparsenav run`` into the aircraft, with real peers on 127.0.0.1: a pymavlink receiver reads the
estimates of a run on real KITTI frames, a pymavlink "autopilot" feeds heights and attitude back, and
ffmpeg streams the real frames as live video."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.geometry import CAMERA_FROM_FRD
from sparsenav.io.posefiles import read_kitti_poses

pytest.importorskip("pymavlink")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mav  # noqa: E402

runner = CliRunner()
FFMPEG = shutil.which("ffmpeg")


@pytest.fixture(scope="module")
def kitti_model(kitti_root, tmp_path_factory, tiny_config) -> Path:
    """A small default (motion) model trained on the first 80 frames of KITTI 00."""
    p = tmp_path_factory.mktemp("model") / "m.npz"
    r = runner.invoke(app, ["train", "--kitti", str(kitti_root), "--sequence", "00[0:80]", "--out", str(p), "--no-progress",
                            *tiny_config.cli_sets(**{"augment.skip": [], "motion.width": 160})])
    assert r.exit_code == 0, r.output
    return p


@pytest.fixture(scope="module")
def kitti_readout_model(kitti_root, tmp_path_factory, tiny_config) -> Path:
    """The same model without the ground prior (``training.prior=none``): its motion is the read-out's alone, in
    units of camera height, so twice the height is exactly twice dx and dz (with the default prior the read-out
    is gated off outside the training heights and the ground estimate, which the attitude moves, takes over). Its
    flow is compensated by the features' own prior (``motion.ground.compensate=none``): with the default's ground
    compensation the attitude sent moves the ground estimate, so the next frame's warp, and the read-out's inputs
    with it (by 4 % here, where the attitude sent is 2 degrees off KITTI's level camera)."""
    p = tmp_path_factory.mktemp("model") / "m.npz"
    r = runner.invoke(app, ["train", "--kitti", str(kitti_root), "--sequence", "00[0:80]", "--out", str(p), "--no-progress",
                            *tiny_config.cli_sets(**{"augment.skip": [], "motion.width": 160, "training.prior": "none",
                                                     "motion.ground.compensate": "none"})])
    assert r.exit_code == 0, r.output
    return p


class _Peer:
    """A pymavlink peer on 127.0.0.1 (udpin) that collects what it hears in a thread and, as an autopilot,
    can send DISTANCE_SENSOR and ATTITUDE back to whoever talks to it, at ``rate`` Hz."""

    def __init__(self, height_cm: int | None = None, attitude: tuple[float, float, float] | None = None,
                 rate: float = 25.0) -> None:
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
        self.port = self.conn.port.getsockname()[1]
        self.msgs: list = []
        self.height_cm, self.attitude, self.rate = height_cm, attitude, rate
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _loop(self) -> None:
        next_send = time.monotonic()
        while not self._stop.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.01)
            if m is not None and m.get_type() != "BAD_DATA":
                self.msgs.append(m)
            if time.monotonic() >= next_send and self.msgs:  # the companion's address is known once it spoke
                next_send += 1.0 / self.rate
                boot_ms = int(time.monotonic() * 1000) & 0xFFFFFFFF
                if self.height_cm is not None:
                    self.conn.mav.distance_sensor_send(boot_ms, 20, 4000, self.height_cm, mav.MAV_DISTANCE_SENSOR_LASER,
                                                       0, mav.MAV_SENSOR_ROTATION_PITCH_270, 0)
                if self.attitude is not None:
                    self.conn.mav.attitude_send(boot_ms, *self.attitude, 0.0, 0.0, 0.0)

    def of(self, kind: str) -> list:
        return [m for m in self.msgs if m.get_type() == kind]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        self.conn.close()


def _run(model: Path, kitti_root: Path, out: Path, *extra: str) -> list[dict]:
    jl = out.parent / f"{out.name}.jsonl"
    r = runner.invoke(app, ["run", "--model", str(model), "--kitti", str(kitti_root), "--sequence", "07[0:30]",
                            "--jsonl", str(jl), "--no-progress", "--out", str(out), *extra])
    assert r.exit_code == 0, r.output
    return [json.loads(x) for x in jl.read_text().splitlines()]


@pytest.mark.realdata
def test_a_receiver_reads_every_estimate_of_a_run_on_kitti_frames(kitti_model, kitti_root, tmp_path):
    peer = _Peer()
    try:
        lines = _run(kitti_model, kitti_root, tmp_path / "run", "--mavlink", f"udpout:127.0.0.1:{peer.port}")
        time.sleep(0.5)
    finally:
        peer.close()
    ready = [x for x in lines if x["ready"]]
    vpe = peer.of("VISION_POSITION_ESTIMATE")
    assert len(vpe) == len(ready) >= 25
    # time order and values: usec from each frame's own time (KITTI times.txt)
    assert [m.usec for m in vpe] == [round(x["time"] * 1e6) for x in ready]
    # the exact frame conversion: camera (x right, y down, z forward) -> local FRD (x forward, y right, z down)
    poses = read_kitti_poses(tmp_path / "run" / "poses_kitti.txt")
    got = np.array([[m.x, m.y, m.z] for m in vpe])
    want = (CAMERA_FROM_FRD.T @ poses[[x["frame"] for x in ready], :3, 3].T).T
    np.testing.assert_allclose(got, want, atol=1e-5)  # MAVLink floats are float32
    yaw = np.array([m.yaw for m in vpe])
    heading = np.arctan2(poses[[x["frame"] for x in ready], 0, 2], poses[[x["frame"] for x in ready], 2, 2])
    np.testing.assert_allclose(yaw, heading, atol=1e-5)  # a right turn (camera +yaw) is a positive FRD yaw
    turns = peer.of("NAMED_VALUE_INT")
    assert [t.value for t in turns] == [x["turn"] for x in ready] and {t.name for t in turns} == {"turn"}
    assert len(peer.of("VISION_SPEED_ESTIMATE")) == len(ready)
    hb = [m for m in peer.of("HEARTBEAT") if m.type == mav.MAV_TYPE_ONBOARD_CONTROLLER]
    assert hb and all(m.get_srcComponent() == 197 for m in hb)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert run["mavlink"]["output"]["lost"] == 0 and run["mavlink"]["output"]["sent"] >= 3 * len(ready)


@pytest.mark.realdata
def test_heights_and_attitude_from_the_autopilot_set_the_scale(kitti_readout_model, kitti_root, tmp_path):
    kitti_model = kitti_readout_model
    base = _run(kitti_model, kitti_root, tmp_path / "base")  # KITTI's own 1.65 m
    att = (0.02, -0.03, 0.5)
    peer = _Peer(height_cm=330, attitude=att)  # twice KITTI's camera height
    try:
        lines = _run(kitti_model, kitti_root, tmp_path / "high", "--mavlink", f"udpout:127.0.0.1:{peer.port}",
                     "--height-from", "mavlink", "--attitude-from", "mavlink")
    finally:
        peer.close()
    assert base[5]["height_m"] == pytest.approx(1.65) and base[5]["height_source"].startswith("KITTI camera mount")
    late = [k for k, x in enumerate(lines) if k >= 6 and x["height_source"] == "rangefinder"]
    assert len(late) >= 20  # after the first readings every frame is scaled by the rangefinder
    for k in late:
        # the rangefinder's 3.30 m, tilt-compensated by the attitude sent (cos 0.02 x cos 0.03)
        assert lines[k]["height_m"] == pytest.approx(3.30 * np.cos(att[0]) * np.cos(att[1]), rel=1e-4)
        scale = lines[k]["height_m"] / 1.65
        np.testing.assert_allclose([lines[k]["dx"], lines[k]["dz"]], [scale * base[k]["dx"], scale * base[k]["dz"]],
                                   rtol=1e-6, atol=1e-9)
        assert lines[k]["yaw"] == pytest.approx(base[k]["yaw"], abs=1e-12)
        np.testing.assert_allclose(lines[k]["attitude"], att, atol=1e-6)


def test_bad_mavlink_input_is_one_sentence_before_any_output(tmp_path, kitti_root):
    free = socket.socket()
    free.bind(("127.0.0.1", 0))
    port = free.getsockname()[1]
    free.close()  # nobody listens there
    model = tmp_path / "none.npz"  # never loaded: the link is checked first
    model.write_bytes(b"x")
    for extra, what in ((["--mavlink", "udpout:nowhere"], "udpout"), (["--mavlink", f"tcp:127.0.0.1:{port}"], "127.0.0.1"),
                        (["--mavlink", "udpout:127.0.0.1:14550", "--mavlink-message", "gps"], "gps"),
                        (["--height-from", "mavlink"], "--mavlink URL")):
        out = tmp_path / "out"
        r = runner.invoke(app, ["run", "--model", str(model), "--kitti", str(kitti_root), "--sequence", "07[0:10]",
                                "--out", str(out), *extra])
        assert r.exit_code == 2, (extra, r.output)
        assert what in r.output and "Traceback" not in r.output
        assert not out.exists()


@pytest.mark.realdata
@pytest.mark.skipif(FFMPEG is None, reason="ffmpeg is not installed (apt-get install ffmpeg)")
def test_run_on_a_live_udp_stream_of_kitti_frames(kitti_model, kitti_root, tmp_path):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    n = 60
    cmd = [FFMPEG, "-hide_banner", "-loglevel", "error", "-nostdin", "-re", "-framerate", "10", "-i",
           str(kitti_root / "sequences" / "07" / "image_0" / "%06d.png"), "-frames:v", str(n), "-c:v", "mpeg2video",
           "-q:v", "4", "-g", "10", "-pix_fmt", "yuv420p", "-f", "mpegts", f"udp://127.0.0.1:{port}?pkt_size=1316"]
    sender: list[subprocess.Popen] = []
    timer = threading.Timer(1.0, lambda: sender.append(subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)))
    timer.start()  # the run opens (binds) the port first
    jl = tmp_path / "live.jsonl"
    try:
        r = runner.invoke(app, ["run", "--model", str(kitti_model), "--video", f"udp://127.0.0.1:{port}", "--jsonl", str(jl),
                                "--no-progress", "--out", str(tmp_path / "live")])
    finally:
        timer.cancel()
        for p in sender:
            p.kill()
            p.wait(timeout=10)
    assert r.exit_code == 0, r.output
    lines = [json.loads(x) for x in jl.read_text().splitlines()]
    assert len(lines) >= 0.9 * n  # processed live, at the sender's pace
    assert all(b["time"] > a["time"] for a, b in zip(lines, lines[1:]))
    assert sum(x["ready"] for x in lines) >= 0.9 * n - 3
    run = json.loads((tmp_path / "live" / "run.json").read_text())
    assert run["source"] == f"video:udp://127.0.0.1:{port}"
