"""Camera heights and attitude for any source (sparsenav.data.measurements, the CLI's --camera-height,
--heights, --attitude, --height-topic): matching to frames, and bad input as one sentence, exit 2."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.data.measurements import attitudes_for, heights_for
from sparsenav.data.sources import SourceSpec, open_source
from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.errors import UsageError

runner = CliRunner()


@pytest.fixture(scope="module")
def flight():
    return SyntheticFlight(length=20, seed=2, width=64, height=48)


def test_heights_by_frame_number_follow_a_frame_range(flight, tmp_path):
    f = tmp_path / "h.txt"
    f.write_text("# frame height_m\n" + "".join(f"{i} {1.0 + 0.1 * i:.2f}\n" for i in range(20)))
    h, src = heights_for(flight.select(5, 10), heights_file=f)
    np.testing.assert_allclose(h, 1.0 + 0.1 * np.arange(5, 10))  # the source's own frame numbers
    assert "by frame number" in src


def test_heights_by_timestamp_nearest_within_half_a_period(flight, tmp_path):
    f = tmp_path / "h.csv"
    t = flight.timestamps + 0.02  # 20 ms late, under half the 0.1 s period
    f.write_text("".join(f"{x:.3f},{2 + x:.3f}\n" for x in t[::-1]))  # any order, commas
    h, src = heights_for(flight, heights_file=f)
    np.testing.assert_allclose(h, 2 + t, atol=1e-9)
    assert "by timestamp" in src
    f.write_text("".join(f"{x + 0.5:.3f} 2.0\n" for x in flight.timestamps))
    with pytest.raises(UsageError, match=r"no height within half a frame period of frame 0"):
        heights_for(flight, heights_file=f)


@pytest.mark.parametrize("text, match", [
    ("0 1.5\n1 0\n", r":2: the height \(0 m\) must be positive"),
    ("0 1.5\n1 -2\n", r":2: the height \(-2 m\) must be positive"),
    ("0 1.5\n1 nan\n", r":2: non-finite value"),
    ("0 1.5\n1 2 3\n", r":2: expected 2 numbers"),
    ("0 1.5\n1 abc\n", r":2: not a number"),
    ("0 1.5\n1 1.5\n", r"no height for frame 2 \(18 of the 20 frames are missing; it covers frames 0..1\)"),
    ("# nothing\n", r"holds no data lines"),
    ("0 1\n0 2\n", r"gives some frame numbers twice"),
])
def test_bad_heights_files_are_one_sentence(flight, tmp_path, text, match):
    f = tmp_path / "h.txt"
    f.write_text(text)
    with pytest.raises(UsageError, match=match):
        heights_for(flight, heights_file=f)


def test_constant_height_and_its_checks(flight):
    h, src = heights_for(flight, camera_height=4.5)
    assert np.all(h == 4.5) and src == "--camera-height 4.5 m"
    for bad in (0, -1, float("nan"), float("inf"), "x"):
        with pytest.raises(UsageError, match="--camera-height must be a positive number of metres"):
            heights_for(flight, camera_height=bad)


def test_attitude_file_is_interpolated_at_the_frame_times(flight, tmp_path):
    f = tmp_path / "att.txt"
    ts = np.arange(-0.05, 2.0, 0.05)  # 20 Hz, covering the 10 Hz frames
    yaw = np.pi - 0.01 + 0.01 * np.arange(len(ts))  # crosses +-pi: interpolated unwrapped
    f.write_text("".join(f"{t:.3f} {0.1 * t:.4f} {-0.05 * t:.4f} {(y + np.pi) % (2 * np.pi) - np.pi:.6f}\n"
                         for t, y in zip(ts, yaw)))
    a = attitudes_for(flight, f)
    t = flight.timestamps
    np.testing.assert_allclose(a[:, 0], 0.1 * t, atol=1e-4)
    np.testing.assert_allclose(a[:, 1], -0.05 * t, atol=1e-4)
    want = (np.interp(t, ts, yaw) + np.pi) % (2 * np.pi) - np.pi
    np.testing.assert_allclose(np.angle(np.exp(1j * (a[:, 2] - want))), 0, atol=1e-5)
    f.write_text("5.0 0 0 0\n6.0 0 0 0\n")
    with pytest.raises(UsageError, match=r"spans 5.000..6.000 s; the frames run 0.000..1.900 s"):
        attitudes_for(flight, f)


def test_the_spec_sets_the_source_heights_over_its_own(kitti_root, tmp_path):
    seq = open_source(SourceSpec("kitti", path=str(kitti_root), sequence="07", frames=(0, 5)))
    assert np.all(seq.heights == 1.65) and seq.height_source.startswith("KITTI camera mount")
    seq = open_source(SourceSpec("kitti", path=str(kitti_root), sequence="07", frames=(0, 5), camera_height=3.0,
                                 camera_tilt_deg=10.0))
    assert np.all(seq.heights == 3.0) and seq.camera_tilt == pytest.approx(np.deg2rad(10.0))


def test_bad_heights_on_the_command_line_write_nothing(tmp_path, kitti_root):
    bad = tmp_path / "h.txt"
    bad.write_text("0 1.65\n1 -1\n")
    model = tmp_path / "m.npz"
    model.write_bytes(b"x")  # never read: the source is opened first
    for extra, what in ((["--heights", str(bad)], "must be positive"), (["--camera-height", "-3"], "--camera-height"),
                        (["--heights", str(tmp_path / "none.txt")], "does not exist"),
                        (["--attitude", str(bad)], "expected 4 numbers"),
                        (["--camera-height", "2", "--heights", str(bad)], "not both"),
                        (["--height-topic", "/range"], "--height-topic applies to --rosbag only"),
                        (["--altitude", "5"], "--altitude applies to --synthetic only")):
        out = tmp_path / "out"
        r = runner.invoke(app, ["run", "--model", str(model), "--kitti", str(kitti_root), "--sequence", "07[0:10]",
                                "--out", str(out), "--no-progress", *extra])
        assert r.exit_code == 2, (extra, r.output)
        assert what in r.output and "Traceback" not in r.output
        assert not out.exists()


def test_rosbag_height_topic_from_a_range_sensor(tmp_path):
    from test_rosbag import BagWriter  # the tests' own bag writer

    p = tmp_path / "range.bag"
    flight = SyntheticFlight(length=12, seed=4, width=64, height=48)
    with BagWriter(p, 1) as bw:
        rng = bw.T("sensor_msgs/msg/Range")

        def reading(t_ns, r):
            return rng(header=bw.header(t_ns, "range"), radiation_type=1, field_of_view=0.05, min_range=0.2, max_range=40.0,
                       range=r)

        for i in range(len(flight)):
            t_ns = int(round(flight.timestamps[i] * 1e9)) + 1_000_000_000
            bw.image("/cam/image_raw", t_ns, flight.frame(i))
            bw.write("/range", reading(t_ns + 5_000_000, 2.0 + 0.1 * i), t_ns + 5_000_000)
            if i == 3:  # an out-of-range reading is ignored, the nearest valid one serves
                bw.write("/range", reading(t_ns + 1_000_000, 99.0), t_ns + 6_000_000)
    seq = open_source(SourceSpec("rosbag", path=str(p), topic="/cam/image_raw", height_topic="/range"))
    np.testing.assert_allclose(seq.heights, 2.0 + 0.1 * np.arange(12), atol=1e-6)
    assert "sensor_msgs/Range" in seq.height_source
    with pytest.raises(UsageError, match="has no topic /nope"):
        open_source(SourceSpec("rosbag", path=str(p), topic="/cam/image_raw", height_topic="/nope"))
    with pytest.raises(UsageError, match="not sensor_msgs/Range"):
        open_source(SourceSpec("rosbag", path=str(p), topic="/cam/image_raw", height_topic="/cam/image_raw"))
