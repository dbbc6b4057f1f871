"""Real-data loaders (KITTI, EuRoC), small written folders (TUM RGB-D, image folder, video),
malformed input, undistortion and source opening."""

from __future__ import annotations

import os
import pickle
import re
from pathlib import Path

import cv2
import numpy as np
import pytest

from sparsenav.data.asl import AslSequence
from sparsenav.data.base import CameraModel, Sequence
from sparsenav.data.calib import (
    default_camera,
    load_calibration,
    read_kitti_calib,
    read_sensor_yaml,
    undistort,
)
from sparsenav.data.folder import ImageFolderSequence, associate_nearest, read_gray
from sparsenav.data.kitti import KittiSequence
from sparsenav.data.sources import SourceSpec, open_sequences, open_source, require_ground_truth
from sparsenav.data.tum_rgbd import TumRgbdSequence
from sparsenav.data.video import CameraStream, VideoSequence, VideoStream
from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import inv_se3, se3
from sparsenav.io.posefiles import (
    quat_to_rotmat,
    read_kitti_poses,
    rotmat_to_quat,
    write_kitti_poses,
    write_tum_poses,
)

EUROC_T_BS = np.array([
    [0.0148655429818, -0.999880929698, 0.00414029679422, -0.0216401454975],
    [0.999557249008, 0.0149672133247, 0.025715529948, -0.064676986768],
    [-0.0257744366974, 0.00375618835797, 0.999660727178, 0.00981073058949],
    [0.0, 0.0, 0.0, 1.0],
])


def _img(i: int, w: int = 32, h: int = 24, color: bool = False) -> np.ndarray:
    rng = np.random.default_rng(i)
    g = rng.integers(0, 256, (h, w), dtype=np.uint8)
    return np.dstack([g, g, g]) if color else g


def _write_frames(folder: Path, n: int, names=None, **kw) -> list[np.ndarray]:
    folder.mkdir(parents=True, exist_ok=True)
    imgs = [_img(i, **kw) for i in range(n)]
    for i, im in enumerate(imgs):
        cv2.imwrite(str(folder / (names[i] if names else f"{i:06d}.png")), im)
    return imgs


def _random_poses(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    return se3(quat_to_rotmat(q / np.linalg.norm(q, axis=1, keepdims=True)), rng.normal(size=(n, 3)))


# --- KITTI ---------------------------------------------------------------------------------
@pytest.mark.realdata
@pytest.mark.parametrize("seq, n, w, h, fx", [("00", 200, 1241, 376, 718.856), ("03", 400, 1242, 375, 721.5377),
                                               ("07", 160, 1226, 370, 707.0912)])
def test_kitti_real(kitti_root, seq, n, w, h, fx):
    s = KittiSequence(kitti_root, seq)
    assert len(s) == n and s.name == f"kitti/{seq}"
    assert (s.camera.width, s.camera.height) == (w, h) and s.camera.model == "pinhole"
    assert s.camera.fx == pytest.approx(fx) and s.camera.fy == pytest.approx(fx)
    f0 = s.frame(0)
    assert f0.dtype == np.uint8 and f0.shape == (h, w)
    assert s.timestamps.shape == (n,) and s.timestamps[0] == 0.0 and np.all(np.diff(s.timestamps) > 0)
    assert s.poses.shape == (n, 4, 4)
    np.testing.assert_allclose(s.poses[0], np.eye(4), atol=1e-6)
    full = read_kitti_poses(kitti_root / "poses" / f"{seq}.txt")
    assert len(full) > n
    np.testing.assert_array_equal(s.poses, full[:n])
    assert 9.0 < s.rate_hz < 10.5
    assert str(kitti_root.resolve()) in s.cache_key and f"n={n}" in s.cache_key


@pytest.mark.realdata
def test_kitti_07_times_and_sequence_number(kitti_root):
    s = KittiSequence(kitti_root, 7)
    t = np.loadtxt(kitti_root / "sequences" / "07" / "times.txt")
    np.testing.assert_array_equal(s.timestamps, t)
    assert s.frame_path(159).endswith("000159.png")
    v = s.select(80, 160)
    assert len(v) == 80 and v.name == "kitti/07[80:160]"
    np.testing.assert_array_equal(v.frame(0), s.frame(80))
    # a view is a trajectory of its own: re-based so that its first pose is the identity
    np.testing.assert_allclose(v.poses, np.linalg.inv(s.poses[80]) @ s.poses[80:], atol=1e-4)  # KITTI R is orthonormal to ~1e-5
    np.testing.assert_allclose(v.poses[0], np.eye(4), atol=1e-9)


def _fake_kitti(root: Path, n: int = 4, n_poses: int | None = 6, camera: str = "image_0", color=False) -> Path:
    seq = root / "sequences" / "05"
    _write_frames(seq / camera, n, color=color)
    (seq / "calib.txt").write_text(
        "P0: 700 0 16 0 0 700 12 0 0 0 1 0\nP1: 700 0 16 -380 0 700 12 0 0 0 1 0\n"
        "P2: 710 0 15 47 0 711 11 0.1 0 0 1 0.006\nP3: 710 0 15 -333 0 711 11 2 0 0 1 0.003\n"
    )
    (seq / "times.txt").write_text("".join(f"{0.1 * i:.6e}\n" for i in range(n + 2)))
    if n_poses is not None:
        P = np.broadcast_to(np.eye(4), (n_poses, 4, 4)).copy()
        P[:, 2, 3] = np.arange(n_poses)
        write_kitti_poses(root / "poses" / "05.txt", P)
    return root


def test_kitti_color_camera_uses_p2(tmp_path):
    root = _fake_kitti(tmp_path, camera="image_2", color=True)
    s = KittiSequence(root, "5", camera="image_2")
    assert s.name == "kitti/05/image_2"
    assert (s.camera.fx, s.camera.fy, s.camera.cx, s.camera.cy) == (710, 711, 15, 11)
    assert s.frame(1).shape == (24, 32) and s.frame(1).ndim == 2
    np.testing.assert_array_equal(s.frame(1), _img(1))
    assert len(s.poses) == 4 and s.poses[3, 2, 3] == 3
    with pytest.raises(UsageError):
        KittiSequence(root, "05", camera="image_9")


def test_kitti_short_pose_file(tmp_path):
    root = _fake_kitti(tmp_path, n=4, n_poses=3)
    with pytest.raises(DataError) as e:
        KittiSequence(root, "05")
    msg = str(e.value)
    assert str(root / "poses" / "05.txt") in msg and "3 poses" in msg and "4 images" in msg


def test_kitti_no_pose_file_and_malformed(tmp_path):
    root = _fake_kitti(tmp_path, n_poses=None)
    s = KittiSequence(root, "05")
    assert s.poses is None and not s.has_ground_truth
    with pytest.raises(DataError, match="no ground truth"):
        require_ground_truth(s)
    pf = root / "poses" / "05.txt"
    pf.parent.mkdir()
    pf.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n" * 2 + "1 0 0 0 0 1 0\n" + "1 0 0 0 0 1 0 0 0 0 1 0\n")
    with pytest.raises(DataError, match=f"{pf}:3:"):
        KittiSequence(root, "05")
    pf.unlink()
    calib = root / "sequences" / "05" / "calib.txt"
    calib.write_text("P0: 700 0 16 0 0 700 12 0 0 0 1\n")
    with pytest.raises(DataError, match=f"{calib}:1: P0 needs 12 numbers"):
        KittiSequence(root, "05")
    calib.write_text("P0: 700 0 16 0 0 700 12 0 0 0 1 0\nhello\n")
    with pytest.raises(DataError, match=f"{calib}:2:"):
        KittiSequence(root, "05")
    calib.write_text("P1: 700 0 16 0 0 700 12 0 0 0 1 0\n")
    with pytest.raises(DataError, match="has no P0 line"):
        KittiSequence(root, "05")


def test_kitti_missing_paths(tmp_path):
    with pytest.raises(DataError, match=f"KITTI root {tmp_path / 'nope'} does not exist"):
        KittiSequence(tmp_path / "nope", "00")
    root = _fake_kitti(tmp_path)
    with pytest.raises(DataError, match=re.escape(f"KITTI sequence 06 is not under {root / 'sequences'}; "
                                                  "the sequences there are 05.")):
        KittiSequence(root, "06")
    (root / "sequences" / "05" / "times.txt").write_text("0.0\n0.1\n")
    with pytest.raises(DataError, match="2 timestamps for 4 images"):
        KittiSequence(root, "05")
    (root / "sequences" / "05" / "times.txt").unlink()
    with pytest.raises(DataError, match="times.txt does not exist"):
        KittiSequence(root, "05")


def test_truncated_images_raise_naming_the_file(tmp_path):
    root = _fake_kitti(tmp_path)
    s = KittiSequence(root, "05")
    f = root / "sequences" / "05" / "image_0" / "000002.png"
    data = f.read_bytes()
    f.write_bytes(data[: len(data) // 2])
    s.frame(1)
    with pytest.raises(DataError, match=str(f)):
        s.frame(2)
    ok, buf = cv2.imencode(".jpg", _img(0, 64, 48))
    j = tmp_path / "t.jpg"
    j.write_bytes(buf.tobytes()[: buf.size // 2])
    with pytest.raises(DataError, match=f"{j} is truncated"):
        read_gray(j)
    j.write_bytes(b"not an image")
    with pytest.raises(DataError, match=str(j)):
        read_gray(j)
    img16 = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000)
    cv2.imwrite(str(tmp_path / "d.png"), img16)
    np.testing.assert_array_equal(read_gray(tmp_path / "d.png"), np.round(img16 / 257).astype(np.uint8))


# --- EuRoC / ASL -------------------------------------------------------------------------------
@pytest.mark.realdata
def test_euroc_real(euroc_dir):
    s = AslSequence(euroc_dir)
    assert len(s) == 40 and s.name == "asl/V1_01_easy_head"
    c = s.camera
    assert (c.width, c.height, c.model) == (752, 480, "radtan")
    np.testing.assert_allclose([c.fx, c.fy, c.cx, c.cy], [458.654, 457.296, 367.215, 248.375])
    np.testing.assert_allclose(c.dist, [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
    np.testing.assert_allclose(s.T_BS, EUROC_T_BS)
    assert s.timestamps[0] == pytest.approx(1403715273.262142976, abs=1e-6)
    assert s.timestamps[-1] == pytest.approx(1403715275.212143104, abs=1e-6)
    assert s.rate_hz == pytest.approx(20.0, rel=1e-3) and s.tolerance_s == pytest.approx(0.025, rel=1e-3)
    assert s.frame(0).shape == (480, 752) and s.frame(39).dtype == np.uint8
    # first camera pose is the identity; the last from the TUM file by hand: T_WC = T_WB T_BS, re-based
    np.testing.assert_allclose(s.poses[0], np.eye(4), atol=1e-12)
    rows = np.loadtxt(euroc_dir / "groundtruth_tum.txt")
    T_WB = se3(quat_to_rotmat(rows[:, 4:8]), rows[:, 1:4])
    j0 = np.argmin(np.abs(rows[:, 0] - s.timestamps[0]))
    j1 = np.argmin(np.abs(rows[:, 0] - s.timestamps[-1]))
    expect = inv_se3(T_WB[j0] @ EUROC_T_BS) @ T_WB[j1] @ EUROC_T_BS
    np.testing.assert_allclose(s.poses[-1], expect, atol=1e-9)
    # "barely moves": a centimetre or so over 2 s
    assert 0.001 < np.linalg.norm(s.poses[-1][:3, 3]) < 0.1


@pytest.mark.realdata
def test_euroc_undistortion_plausible(euroc_dir):
    s = AslSequence(euroc_dir)
    img = s.frame(0)
    u = undistort(img, s.camera)
    assert u.shape == img.shape and u.dtype == np.uint8
    ref = cv2.undistort(img, s.camera.K, s.camera.dist)
    assert np.abs(u.astype(int) - ref.astype(int)).mean() < 1.0
    # barrel distortion (k1 < 0) removed with the same K: every output pixel samples inside the
    # source (no black fill), and the content moves outwards, away from the principal point
    assert (u == 0).mean() < 0.01
    c = (slice(200, 280), slice(330, 410))  # the centre hardly moves
    assert np.corrcoef(u[c].ravel().astype(float), img[c].ravel().astype(float))[0, 1] > 0.9
    assert np.abs(u.astype(int) - img.astype(int)).mean() > 5


@pytest.mark.parametrize("model", ["radtan", "equidistant"])
def test_undistort_inverts_the_distortion_model(model):
    w, h = 160, 120
    K = np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]])
    dist = np.array([-0.28, 0.07, 2e-4, 2e-5]) if model == "radtan" else np.array([0.05, -0.02, 0.01, -0.003])
    cam = CameraModel(K=K, width=w, height=h, dist=dist, model=model)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    pattern = lambda x, y: (128 + 100 * np.sin(x / 9.0) * np.cos(y / 7.0)).astype(np.float32)  # noqa: E731
    # distorted image: each distorted pixel shows the ideal image at its undistorted position
    pts = np.stack([xx.ravel(), yy.ravel()], 1).reshape(-1, 1, 2).astype(np.float64)
    if model == "radtan":
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-9)
        und = cv2.undistortPoints(pts, K, dist, R=None, P=K, criteria=crit)
    else:
        und = cv2.fisheye.undistortPoints(pts, K, dist, None, K)
    und = und.reshape(h, w, 2)
    distorted = pattern(und[..., 0], und[..., 1])
    ideal = pattern(xx, yy)
    out = undistort(distorted, cam)
    c = (slice(30, 90), slice(40, 120))
    err = np.abs(out[c] - ideal[c]).mean()
    assert err < 0.5
    assert np.abs(distorted[c] - ideal[c]).mean() > 4 * err  # the test would fail without undistortion


def _fake_asl(root: Path, n: int = 6, gt: str = "csv", t0: int = 1_000_000_000_000, cover=None,
              T_BS=None, model="radial-tangential") -> tuple[Path, np.ndarray, np.ndarray]:
    cam = root / "mav0" / "cam0"
    t = t0 + np.arange(n, dtype=np.int64) * 50_000_000
    _write_frames(cam / "data", n, names=[f"{x}.png" for x in t])
    (cam / "data.csv").write_text("#timestamp [ns],filename\n" + "".join(f"{x},{x}.png\n" for x in t))
    T = np.eye(4) if T_BS is None else T_BS
    dist = "[-0.28, 0.07, 0.0002, 0.00002]" if model == "radial-tangential" else "[0.01, 0.02, -0.01, 0.001]"
    (cam / "sensor.yaml").write_text(
        "%YAML:1.0\nsensor_type: camera\nT_BS:\n  cols: 4\n  rows: 4\n  data: ["
        + ", ".join(f"{v:.12f}" for v in T.ravel()) + "]\nrate_hz: 20\nresolution: [32, 24]\n"
        f"camera_model: pinhole\nintrinsics: [30.0, 31.0, 16.0, 12.0]\ndistortion_model: {model}\n"
        f"distortion_coefficients: {dist}\n"
    )
    # body poses at 200 Hz, offset by 1 ms from the frames
    tg = np.arange(t0 - 20_000_000, t[-1] + 20_000_000, 5_000_000) + 1_000_000
    if cover is not None:
        tg = tg[(tg >= t[cover[0]] - 3_000_000) & (tg <= t[cover[1] - 1] + 3_000_000)]
    P = _random_poses(len(tg), seed=3)
    if gt == "csv":
        qx = rotmat_to_quat(P[:, :3, :3])
        d = root / "mav0" / "state_groundtruth_estimate0"
        d.mkdir(parents=True)
        lines = ["#timestamp, p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z [], v...\n"]
        for ti, p, qq in zip(tg, P, qx):
            lines.append(f"{ti}," + ",".join(f"{v:.12f}" for v in (*p[:3, 3], qq[3], qq[0], qq[1], qq[2])) + ",0,0,0\n")
        (d / "data.csv").write_text("".join(lines))
    else:
        write_tum_poses(root / "groundtruth_tum.txt", tg / 1e9, P)
    return root, tg / 1e9, P


@pytest.mark.parametrize("gt", ["csv", "tum"])
def test_asl_body_to_camera_and_association(tmp_path, gt):
    T_BS = se3(quat_to_rotmat(np.array([0.1, -0.2, 0.3, 0.9]) / np.linalg.norm([0.1, -0.2, 0.3, 0.9])), [0.1, -0.05, 0.02])
    root, tg, P = _fake_asl(tmp_path / "rec", gt=gt, T_BS=T_BS)
    s = AslSequence(root)
    j = np.array([np.argmin(np.abs(tg - ti)) for ti in s.timestamps])
    T_WC = P[j] @ T_BS
    np.testing.assert_allclose(s.poses, inv_se3(T_WC[0]) @ T_WC, atol=1e-7)
    assert s.ground_truth_path.endswith("data.csv" if gt == "csv" else "groundtruth_tum.txt")


def test_asl_partial_ground_truth_policy(tmp_path):
    root, _, _ = _fake_asl(tmp_path / "rec", n=8, cover=(2, 6))
    s = AslSequence(root)
    assert s.poses is None
    assert "misses 4 of 8 frames" in s.ground_truth_note and "--frames 2:6" in s.ground_truth_note
    with pytest.raises(DataError, match="--frames 2:6"):
        require_ground_truth(s)
    v = s.select(2, 6)
    assert v.poses is not None and len(v.poses) == 4 and v.ground_truth_note is None
    np.testing.assert_allclose(v.poses[0], np.eye(4), atol=1e-9)
    assert s.select(1, 5).poses is None
    with pytest.raises(DataError, match="no pose within"):
        AslSequence(root, tolerance_s=1e-6)


def test_asl_equidistant_and_errors(tmp_path):
    root, _, _ = _fake_asl(tmp_path / "rec", model="equidistant", gt="tum")
    s = AslSequence(root)
    assert s.camera.model == "equidistant" and s.camera.dist.shape == (4,)
    u = undistort(s.frame(0), s.camera)
    assert u.shape == (24, 32)
    csv = root / "mav0" / "cam0" / "data.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join(lines[:3] + ["12x34,foo.png"] + lines[3:]) + "\n")
    with pytest.raises(DataError, match=f"{csv}:4:"):
        AslSequence(root)
    csv.write_text("\n".join(lines + ["1000900000000,missing.png"]) + "\n")
    with pytest.raises(DataError, match="1 of the 7 images .* are missing"):
        AslSequence(root)
    with pytest.raises(DataError, match="does not exist"):
        AslSequence(root, camera="cam1")
    with pytest.raises(DataError, match=f"ASL folder {tmp_path / 'x'} does not exist"):
        AslSequence(tmp_path / "x")


def test_sensor_yaml_errors(tmp_path):
    f = tmp_path / "sensor.yaml"
    f.write_text("%YAML:1.0\nintrinsics: [1, 2, 3]\nresolution: [4, 5]\n")
    with pytest.raises(DataError, match="intrinsics needs 4 numbers"):
        read_sensor_yaml(f)
    f.write_text("%YAML:1.0\nintrinsics: [1, 2, 3, 4]\nresolution: [4, 5]\ndistortion_model: weird\n")
    with pytest.raises(DataError, match="unknown distortion model"):
        read_sensor_yaml(f)
    f.write_text("%YAML:1.0\nintrinsics: [1, 2, 3, 4]\nresolution: [4, 5\n")
    with pytest.raises(DataError, match=f"{f}:\\d+: not valid YAML"):
        read_sensor_yaml(f)
    f.write_text("%YAML:1.0\nintrinsics: [1, 2, 3, 4]\nresolution: [4, 5]\nT_BS: !!opencv-matrix\n  rows: 4\n  "
                 "cols: 4\n  data: [1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]\n")
    info = read_sensor_yaml(f)
    assert info.camera.model == "pinhole" and np.allclose(info.T_BS, np.eye(4)) and info.rate_hz is None


# --- TUM RGB-D -----------------------------------------------------------------------------------
def _fake_tum(root: Path, n: int = 5, w: int = 640, h: int = 480) -> tuple[Path, np.ndarray, np.ndarray]:
    rgb = root / "rgb"
    t = 1305031102.175304 + np.arange(n) / 30.0
    names = [f"{x:.6f}.png" for x in t]
    _write_frames(rgb, n, names=names, w=w, h=h, color=True)
    (root / "rgb.txt").write_text("# color images\n# file: 'x.bag'\n# timestamp filename\n"
                                  + "".join(f"{x:.6f} rgb/{nm}\n" for x, nm in zip(t, names)))
    tg = np.arange(t[0] - 0.05, t[-1] + 0.05, 0.01) + 0.002
    P = _random_poses(len(tg), seed=5)
    write_tum_poses(root / "groundtruth.txt", tg, P)
    return root, tg, P


def test_tum_rgbd_freiburg_defaults_and_association(tmp_path):
    root, tg, P = _fake_tum(tmp_path / "rgbd_dataset_freiburg1_xyz")
    s = TumRgbdSequence(root)
    assert len(s) == 5 and s.name == "tum/rgbd_dataset_freiburg1_xyz"
    c = s.camera
    np.testing.assert_allclose([c.fx, c.fy, c.cx, c.cy], [517.3, 516.5, 318.6, 255.3])
    np.testing.assert_allclose(c.dist, [0.2624, -0.9531, -0.0054, 0.0026, 1.1633])
    assert c.model == "radtan" and s.camera_source == "TUM freiburg1 defaults"
    j = np.array([np.argmin(np.abs(tg - ti)) for ti in s.timestamps])
    np.testing.assert_allclose(s.poses, inv_se3(P[j[0]]) @ P[j], atol=1e-7)
    assert s.frame(2).shape == (480, 640)
    np.testing.assert_array_equal(s.frame(2), _img(2, 640, 480))


def test_tum_rgbd_fr3_fr2_calib_override_and_unknown(tmp_path):
    s3 = TumRgbdSequence(_fake_tum(tmp_path / "rgbd_dataset_freiburg3_long_office")[0])
    assert s3.camera.model == "pinhole" and s3.camera.fx == 535.4 and s3.camera.cy == 247.6
    s2 = TumRgbdSequence(_fake_tum(tmp_path / "rgbd_dataset_freiburg2_desk")[0])
    np.testing.assert_allclose(s2.camera.dist, [0.2312, -0.7849, -0.0033, -0.0001, 0.9172])
    y = tmp_path / "cam.yaml"
    y.write_text("fx: 500\nfy: 501\ncx: 320\ncy: 240\n")
    s = TumRgbdSequence(tmp_path / "rgbd_dataset_freiburg2_desk", calib=y)
    assert (s.camera.fx, s.camera.fy, s.camera.model, s.camera_source) == (500, 501, "pinhole", str(y))
    other = _fake_tum(tmp_path / "my_recording", w=64, h=48)[0]
    s = TumRgbdSequence(other)
    assert s.camera_source == "assumed" and s.camera.fx == pytest.approx(0.9 * 64)
    lst = other / "rgb.txt"
    lst.write_text(lst.read_text() + "12.5\n")
    with pytest.raises(DataError, match=f"{lst}:9: expected 'timestamp filename'"):
        TumRgbdSequence(other)


# --- image folder ----------------------------------------------------------------------------------
def test_image_folder_order_default_camera_and_kitti_poses(tmp_path):
    names = ["img1.png", "img2.jpg", "img10.png", "img3.bmp"]
    d = tmp_path / "frames"
    imgs = _write_frames(d, 4, names=names)
    (d / "notes.txt").write_text("not an image")
    s = ImageFolderSequence(d)
    assert [f.name for f in s.files] == ["img1.png", "img2.jpg", "img3.bmp", "img10.png"]
    assert s.camera_source == "assumed" and s.poses is None and s.name == "images/frames"
    assert (s.camera.fx, s.camera.fy, s.camera.cx, s.camera.cy) == (0.9 * 32, 0.9 * 32, 15.5, 11.5)
    np.testing.assert_allclose(s.timestamps, np.arange(4) / 10.0)
    np.testing.assert_array_equal(s.frame(3), imgs[2])  # img10 is the fourth (natural order)
    P = _random_poses(6)
    write_kitti_poses(tmp_path / "p.txt", P)
    s = ImageFolderSequence(d, poses=tmp_path / "p.txt")
    np.testing.assert_allclose(s.poses, inv_se3(P[0]) @ P[:4], atol=1e-9)
    write_kitti_poses(tmp_path / "short.txt", P[:3])
    with pytest.raises(DataError, match="3 poses for 4 images"):
        ImageFolderSequence(d, poses=tmp_path / "short.txt")
    with pytest.raises(DataError, match="holds no images"):
        ImageFolderSequence(_empty(tmp_path))
    with pytest.raises(DataError, match="does not exist"):
        ImageFolderSequence(tmp_path / "none")


def _empty(tmp_path: Path) -> Path:
    e = tmp_path / "empty"
    e.mkdir()
    return e


def test_image_folder_tum_poses(tmp_path):
    d = tmp_path / "frames"
    _write_frames(d, 5)
    P = _random_poses(7, seed=1)
    tt = 100.0 + 0.1 * np.arange(7)
    write_tum_poses(tmp_path / "gt.tum", tt, P)
    s = ImageFolderSequence(d, poses=tmp_path / "gt.tum")  # no frame times: in order
    np.testing.assert_allclose(s.timestamps, tt[:5])
    np.testing.assert_allclose(s.poses, inv_se3(P[0]) @ P[:5], atol=1e-9)
    (d / "times.txt").write_text("".join(f"{100.2 + 0.1 * i + 0.01:.6f}\n" for i in range(5)))
    s = ImageFolderSequence(d, poses=tmp_path / "gt.tum")  # by timestamp: frame i -> pose i+2
    assert s.poses is not None
    np.testing.assert_allclose(s.poses, inv_se3(P[2]) @ P[2:7], atol=1e-9)
    (d / "times.txt").write_text("".join(f"{0.1 * i:.6f}\n" for i in range(5)))
    with pytest.raises(DataError, match="no pose within"):
        ImageFolderSequence(d, poses=tmp_path / "gt.tum")


def test_image_folder_calibration_files(tmp_path):
    d = tmp_path / "frames"
    _write_frames(d, 2)
    (tmp_path / "calib.txt").write_text("P0: 40 0 15 0 0 41 11 0 0 0 1 0\n")
    s = ImageFolderSequence(d, calib=tmp_path / "calib.txt")
    assert (s.camera.fx, s.camera.fy, s.camera.cx, s.camera.cy) == (40, 41, 15, 11)
    (tmp_path / "c.yaml").write_text("fx: 40\nfy: 40\ncx: 16\ncy: 12\ndist: [0.1, -0.01, 0, 0]\n")
    s = ImageFolderSequence(d, calib=tmp_path / "c.yaml")
    assert s.camera.model == "radtan" and np.allclose(s.camera.dist, [0.1, -0.01, 0, 0])
    (tmp_path / "e.yaml").write_text("fx: 40\nfy: 40\ncx: 16\ncy: 12\nmodel: fisheye\ndist: [0.1, 0, 0, 0]\n")
    assert ImageFolderSequence(d, calib=tmp_path / "e.yaml").camera.model == "equidistant"
    (tmp_path / "w.yaml").write_text("fx: 40\nfy: 40\ncx: 16\ncy: 12\nwidth: 640\nheight: 480\n")
    with pytest.raises(DataError, match="640x480 images but the frames are 32x24"):
        ImageFolderSequence(d, calib=tmp_path / "w.yaml")
    (tmp_path / "b.yaml").write_text("fx: 40\n")
    with pytest.raises(DataError, match="needs fx, fy, cx, cy"):
        load_calibration(tmp_path / "b.yaml", 32, 24)
    assert read_kitti_calib(tmp_path / "calib.txt", "P0", 32, 24).cx == 15


def test_associate_nearest_known_answer():
    j, ok = associate_nearest(np.array([0.0, 1.04, 1.96, 5.0]), np.array([0.0, 1.0, 2.0, 3.0]), 0.05)
    np.testing.assert_array_equal(j, [0, 1, 2, 3])
    np.testing.assert_array_equal(ok, [True, True, True, False])


# --- video ------------------------------------------------------------------------------------------
def _write_video(path: Path, n: int = 12, w: int = 64, h: int = 48, fps: float = 15.0) -> None:
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert vw.isOpened()
    for i in range(n):
        f = np.full((h, w, 3), 30, np.uint8)
        f[:, (i * 4) % w:(i * 4) % w + 8] = 220  # a bar that moves with the frame number
        vw.write(f)
    vw.release()


def test_video_sequence_random_access(tmp_path):
    v = tmp_path / "clip.avi"
    _write_video(v)
    s = VideoSequence(v)
    assert len(s) == 12 and s.name == "video/clip" and s.poses is None
    assert s.rate_hz == pytest.approx(15.0) and (s.camera.width, s.camera.height) == (64, 48)
    seq_frames = [s.frame(i) for i in range(12)]
    assert all(f.shape == (48, 64) and f.dtype == np.uint8 for f in seq_frames)
    for i in (7, 2, 11, 0, 5, 6):
        np.testing.assert_array_equal(s.frame(i), seq_frames[i])
    bars = [int(np.argmax(f[24] > 128)) for f in seq_frames]
    assert bars == [(i * 4) % 64 for i in range(12)]
    view = s.select(3, 9)
    np.testing.assert_array_equal(view.frame(0), seq_frames[3])
    clone = pickle.loads(pickle.dumps(s))
    np.testing.assert_array_equal(clone.frame(4), seq_frames[4])
    s.close()


def test_video_stream_and_errors(tmp_path):
    v = tmp_path / "clip.avi"
    _write_video(v, n=9)
    vs = VideoStream(v)
    items = list(vs.stream())
    assert [i for i, _, _ in items] == list(range(9))
    assert items[3][1] == pytest.approx(3 / 15.0) and all(f is not None and f.ndim == 2 for _, _, f in items)
    rs = open_source(SourceSpec("video", path=str(v), frames=(2, 5)), stream=True)
    assert [i for i, _, _ in rs.stream()] == [2, 3, 4]
    with pytest.raises(DataError, match="does not exist"):
        VideoSequence(tmp_path / "none.avi")
    (tmp_path / "bad.avi").write_bytes(b"\x00" * 100)
    with pytest.raises(DataError, match=str(tmp_path / "bad.avi")):
        VideoSequence(tmp_path / "bad.avi")
    with pytest.raises(DataError, match="Camera 97 cannot be opened"):
        CameraStream(97)


# --- sources -----------------------------------------------------------------------------------------
def test_open_source_kinds_and_ranges(tmp_path):
    root = _fake_kitti(tmp_path / "k", n=5)
    s = open_source(SourceSpec("kitti", path=str(root), sequence="05", frames=(1, 4)))
    assert isinstance(s, Sequence) and len(s) == 3 and s.name == "kitti/05[1:4]"
    np.testing.assert_array_equal(s.source_index, [1, 2, 3])
    with pytest.raises(UsageError, match="outside the 5 frames"):
        open_source(SourceSpec("kitti", path=str(root), sequence="05", frames=(0, 9)))
    d = tmp_path / "imgs"
    _write_frames(d, 3)
    assert len(open_source(SourceSpec("images", path=str(d)))) == 3
    tum = _fake_tum(tmp_path / "rgbd_dataset_freiburg3_x", n=3)[0]
    asl = _fake_asl(tmp_path / "asl", n=4)[0]
    v = tmp_path / "c.avi"
    _write_video(v, n=4)
    seqs = open_sequences([SourceSpec("tum", path=str(tum)), SourceSpec("asl", path=str(asl), frames=(1, None)),
                           SourceSpec("video", path=str(v))])
    assert [len(x) for x in seqs] == [3, 3, 4]
    assert len({x.cache_key for x in seqs}) == 3
    with pytest.raises(UsageError):
        open_sequences([SourceSpec("camera", index=0)])
    with pytest.raises(UsageError, match="Unknown source kind"):
        open_source(SourceSpec("lidar", path="x"))


def test_open_source_synthetic():
    pytest.importorskip("sparsenav.data.synthetic")
    s = open_source(SourceSpec("synthetic", length=12, seed=1, frames=(2, 10)))
    assert len(s) == 8 and s.poses is not None


def test_cache_key_changes_with_files(tmp_path):
    root = _fake_kitti(tmp_path, n=3)
    k1 = KittiSequence(root, "05").cache_key
    f = root / "sequences" / "05" / "image_0" / "000002.png"
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10_000_000))
    assert KittiSequence(root, "05").cache_key != k1


def test_default_camera():
    c = default_camera(640, 480)
    assert (c.fx, c.fy, c.cx, c.cy, c.model) == (576.0, 576.0, 319.5, 239.5, "pinhole")  # the centre, pixel centres
    # scaled to any size the principal point stays at the centre
    h = c.scaled(320, 97)
    assert (h.cx, h.cy) == (159.5, 48.0)
