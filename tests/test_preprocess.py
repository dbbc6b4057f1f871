"""Preprocessing: gray/undistort/resize, prepared sequences, stacks, targets, augmentation, cache."""

from __future__ import annotations

import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from sparsenav.config.data import PreprocessConfig
from sparsenav.data.base import CameraModel, Sequence
from sparsenav.data.preprocess import PreparedSequence, Preprocessor, cache_path, clear_memo, prepare
from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.errors import DataError, UsageError
from sparsenav.geometry import integrate_motions, se3_from_planar

EUROC_K = np.array([[458.654, 0, 367.215], [0, 457.296, 248.375], [0, 0, 1.0]])
EUROC_D = np.array([-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05])
FISHEYE_D = np.array([0.0034823894022493434, 0.0007150348452162257, -0.0020532361418706202, 0.00020293673591811182])


class CountingSequence(Sequence):
    """Wraps a sequence and counts raw frame reads."""

    def __init__(self, inner: Sequence, tag: str = "") -> None:
        super().__init__()
        self.inner = inner
        self.name = inner.name
        self.camera = inner.camera
        self.timestamps = inner.timestamps
        self.poses = inner.poses
        self.cache_key = f"{inner.cache_key}:counting{tag}"
        self.reads = 0

    def _num_frames(self) -> int:
        return len(self.inner)

    def _read(self, i: int) -> np.ndarray:
        self.reads += 1
        return self.inner._read(i)


def _small_flight(n=40, seed=5):
    return SyntheticFlight(length=n, seed=seed, width=96, height=72)


def _cfg(tmp_path=None, **kw):
    base = dict(width=48, height=40)
    if tmp_path is not None:
        base["cache_dir"] = str(tmp_path)
    base.update(kw)
    return PreprocessConfig(**base)


# -- Preprocessor ---------------------------------------------------------------------------
def test_preprocessor_gray_colour_sizes_and_errors():
    cam = CameraModel(K=np.array([[100.0, 0, 63.5], [0, 100.0, 47.5], [0, 0, 1]]), width=128, height=96)
    pre = Preprocessor(PreprocessConfig(width=64, height=32), cam)
    rng = np.random.default_rng(0)
    gray = rng.integers(0, 256, (96, 128), dtype=np.uint8)
    out = pre(gray)
    assert out.dtype == np.uint8 and out.shape == (32, 64)
    np.testing.assert_array_equal(out, cv2.resize(gray, (64, 32), interpolation=cv2.INTER_AREA))
    bgr = rng.integers(0, 256, (96, 128, 3), dtype=np.uint8)
    np.testing.assert_array_equal(pre(bgr), pre(cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)))
    np.testing.assert_array_equal(pre(gray.astype(np.uint16) * 257), out)
    assert pre.maps is None  # pinhole: no undistortion
    oc = pre.output_camera
    assert (oc.width, oc.height) == (64, 32)
    # the centred principal point stays centred ((64 - 1) / 2, (32 - 1) / 2): pixel centres, CameraModel.scaled
    np.testing.assert_allclose(oc.K, [[50.0, 0, 31.5], [0, 100.0 / 3, 15.5], [0, 0, 1]])
    with pytest.raises(DataError, match="does not match"):
        pre(np.zeros((95, 128), np.uint8))
    with pytest.raises(DataError):
        pre(np.zeros((96, 128), np.float32))
    with pytest.raises(DataError):
        Preprocessor(PreprocessConfig(), CameraModel(K=cam.K, width=128, height=96, dist=np.ones(3), model="radtan"))


def _radtan_distort(x, y, d):
    k1, k2, p1, p2 = d
    r2 = x * x + y * y
    rad = 1 + k1 * r2 + k2 * r2 * r2
    return x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x), y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y


def test_radtan_map_follows_the_distortion_equations():
    cam = CameraModel(K=EUROC_K, width=752, height=480, dist=EUROC_D, model="radtan")
    pre = Preprocessor(PreprocessConfig(width=200, height=200), cam)
    mx, my = pre.maps
    v, u = np.mgrid[0:480:37, 0:752:41].astype(float)
    x, y = (u - EUROC_K[0, 2]) / EUROC_K[0, 0], (v - EUROC_K[1, 2]) / EUROC_K[1, 1]
    xd, yd = _radtan_distort(x, y, EUROC_D)
    np.testing.assert_allclose(mx[0:480:37, 0:752:41], EUROC_K[0, 0] * xd + EUROC_K[0, 2], atol=0.02)
    np.testing.assert_allclose(my[0:480:37, 0:752:41], EUROC_K[1, 1] * yd + EUROC_K[1, 2], atol=0.02)
    # far from identity at the corners (strong barrel distortion)
    assert np.hypot(mx[0, 0] - 0, my[0, 0] - 0) > 20


@pytest.mark.parametrize("model", ["radtan", "equidistant"])
def test_undistort_inverts_distortion(model):
    """Distort a sharp synthetic pinhole frame with the model, undistort it: the original comes back."""
    fl = SyntheticFlight(length=3, seed=2, width=752, height=480, noise=0.0)
    img = fl.frame(1)
    K = EUROC_K
    vv, uu = np.mgrid[0:480, 0:752].astype(np.float32)
    pts = np.stack([uu.ravel(), vv.ravel()], 1)[:, None, :]
    if model == "radtan":
        dist = EUROC_D
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-6)
        und = cv2.undistortPoints(pts, K, dist, R=None, P=K, criteria=crit)
    else:
        dist = FISHEYE_D
        und = cv2.fisheye.undistortPoints(pts, K, dist.reshape(4, 1), P=K)
    und = und.reshape(480, 752, 2).astype(np.float32)
    distorted = cv2.remap(img, und[..., 0], und[..., 1], cv2.INTER_LINEAR)
    cam = CameraModel(K=K, width=752, height=480, dist=dist, model=model)
    restored = Preprocessor(PreprocessConfig(width=752, height=480), cam)(distorted)
    c = (slice(120, 360), slice(180, 572))
    err = np.abs(restored[c].astype(float) - img[c]).mean()
    base = np.abs(distorted[c].astype(float) - img[c]).mean()
    assert err < 0.25 * base, (err, base)
    assert err < 8.0


def _euroc_camera(euroc_dir: Path) -> CameraModel:
    text = (euroc_dir / "mav0" / "cam0" / "sensor.yaml").read_text()
    meta = yaml.safe_load("\n".join(line for line in text.splitlines() if not line.startswith("%")))
    fu, fv, cu, cv = meta["intrinsics"]
    w, h = meta["resolution"]
    K = np.array([[fu, 0, cu], [0, fv, cv], [0, 0, 1.0]])
    return CameraModel(K=K, width=w, height=h, dist=np.array(meta["distortion_coefficients"]), model="radtan")


@pytest.mark.realdata
def test_undistort_real_euroc_frame(euroc_dir):
    cam = _euroc_camera(euroc_dir)
    np.testing.assert_allclose(cam.K, EUROC_K)
    first = sorted((euroc_dir / "mav0" / "cam0" / "data").glob("*.png"))[0]
    raw = cv2.imread(str(first), cv2.IMREAD_UNCHANGED)
    full = Preprocessor(PreprocessConfig(width=752, height=480), cam)(raw)
    assert full.shape == (480, 752) and full.dtype == np.uint8
    assert not np.array_equal(full, cv2.cvtColor(raw, cv2.COLOR_BGR2GRAY) if raw.ndim == 3 else raw)
    assert full.std() > 20 and (full[100:380, 150:600] == 0).mean() < 0.01
    # undistortion moves the image content outwards: the centre is nearly unchanged, the border not
    gray = raw if raw.ndim == 2 else cv2.cvtColor(raw, cv2.COLOR_BGR2GRAY)
    centre = (slice(230, 270), slice(345, 390))
    assert np.abs(full[centre].astype(float) - gray[centre]).mean() < 12
    small = Preprocessor(PreprocessConfig(), cam)(raw)
    assert small.shape == (200, 200) and small.std() > 20


# -- PreparedSequence -----------------------------------------------------------------------
def test_prepare_shapes_and_stacks(tmp_path):
    fl = _small_flight()
    ps = prepare(fl, _cfg(tmp_path), progress=False)
    assert len(ps) == 40 and ps.images.shape == (40, 40, 48) and ps.images.dtype == np.uint8
    np.testing.assert_array_equal(ps.images[7], Preprocessor(_cfg(), fl.camera)(fl.frame(7)))
    assert (ps.camera.width, ps.camera.height) == (48, 40) and ps.raw_camera is fl.camera
    np.testing.assert_array_equal(ps.source_index, np.arange(40))
    np.testing.assert_allclose(ps.poses, fl.poses)
    k1 = 5
    np.testing.assert_array_equal(ps.valid_indices(k1), np.arange(4, 40))
    st = ps.stacks(k1)
    assert st.shape == (36, 5, 40, 48) and st.dtype == np.float32
    for j, i in enumerate(ps.valid_indices(k1)[::7]):
        for c in range(k1):
            np.testing.assert_array_equal(st[j * 7, c], ps.images[i - k1 + 1 + c].astype(np.float32) / 255)
    sel = ps.stacks(3, indices=np.array([2, 39, 10]), dtype=np.float64)
    assert sel.dtype == np.float64 and sel.shape == (3, 3, 40, 48)
    np.testing.assert_array_equal(sel[2, 0], ps.images[8] / 255.0)
    assert 0.0 <= st.min() and st.max() <= 1.0
    with pytest.raises(UsageError):
        ps.stacks(5, indices=np.array([3]))
    with pytest.raises(UsageError):
        ps.stacks(5, indices=np.array([40]))


def test_targets_and_mirror(tmp_path):
    fl = _small_flight(n=60, seed=1)
    ps = prepare(fl, _cfg(tmp_path), progress=False)
    t = ps.targets()
    assert t.shape == (60, 3) and np.isnan(t[0]).all()
    np.testing.assert_allclose(t[1:], fl.motions[1:], atol=1e-9)
    m = ps.mirrored()
    assert m.name.endswith("+mirror")
    np.testing.assert_allclose(m.targets()[1:], t[1:] * [-1, 1, -1], atol=1e-12)
    np.testing.assert_array_equal(m.images, ps.images[:, :, ::-1])
    assert m.camera.cx == pytest.approx(47 - ps.camera.cx)
    np.testing.assert_allclose(m.mirrored().targets()[1:], t[1:], atol=1e-12)
    nogt = PreparedSequence("x", ps.images, ps.timestamps, None, ps.camera, ps.raw_camera, ps.source_index)
    with pytest.raises(DataError, match="no ground-truth"):
        nogt.targets()


def test_reversed_negates_motion(tmp_path):
    fl = _small_flight(n=60, seed=1)
    ps = prepare(fl, _cfg(tmp_path), progress=False)
    t = ps.targets()
    r = ps.reversed()
    rt = r.targets()
    n = len(ps)
    np.testing.assert_array_equal(r.images, ps.images[::-1])
    np.testing.assert_array_equal(r.source_index, np.arange(n)[::-1])
    assert np.all(np.diff(r.timestamps) > 0)
    for j in range(1, n):
        # step j of the reversed sequence undoes step n-j of the original
        np.testing.assert_allclose(se3_from_planar(rt[j]) @ se3_from_planar(t[n - j]), np.eye(4), atol=1e-9)
    straight = np.abs(t[1:, 2]) < 1e-12
    assert straight.sum() > 5
    np.testing.assert_allclose(rt[1:][straight[::-1]], -t[1:][::-1][straight[::-1]], atol=1e-12)
    np.testing.assert_allclose(rt[1:, 2], -t[1:][::-1, 2], atol=1e-12)  # yaw always exactly negated


def test_skipped_scales_the_step():
    n = 21
    motion = np.tile([0.0, 0.5, 0.0], (n, 1))
    poses = integrate_motions(motion)
    cam = CameraModel(K=np.eye(3), width=4, height=4)
    ps = PreparedSequence("c", np.zeros((n, 4, 4), np.uint8), np.arange(n) * 0.1, poses, cam, cam, np.arange(n))
    s2 = ps.skipped(2)
    assert len(s2) == 11 and s2.name == "c+skip2"
    np.testing.assert_allclose(s2.targets()[1:], np.tile([0.0, 1.0, 0.0], (10, 1)), atol=1e-12)
    np.testing.assert_array_equal(s2.source_index, np.arange(0, n, 2))
    np.testing.assert_allclose(s2.timestamps, np.arange(0, n, 2) * 0.1)
    # with a turn, a skipped step is the composition of the k original steps
    curve = integrate_motions(np.tile([0.02, 0.6, 0.05], (n, 1)))
    ps = PreparedSequence("c", np.zeros((n, 4, 4), np.uint8), np.arange(n) * 0.1, curve, cam, cam, np.arange(n))
    step = se3_from_planar(np.array([0.02, 0.6, 0.05]))
    np.testing.assert_allclose(se3_from_planar(ps.skipped(3).targets()[1]), step @ step @ step, atol=1e-12)
    assert ps.skipped(1) is ps
    with pytest.raises(UsageError):
        ps.skipped(0)
    sub = ps.select(5, 9)
    assert len(sub) == 4 and sub.name == "c[5:9]"
    np.testing.assert_array_equal(sub.source_index, [5, 6, 7, 8])
    with pytest.raises(UsageError):
        ps.select(5, 30)


# -- cache ----------------------------------------------------------------------------------
def test_cache_round_trip_reads_frames_once(tmp_path):
    clear_memo()
    seq = CountingSequence(_small_flight(n=30, seed=9), tag="rt")
    cfg = _cfg(tmp_path)
    a = prepare(seq, cfg, progress=False)
    assert seq.reads == 30
    path = cache_path(seq, cfg)
    assert path.is_file() and path.parent == tmp_path
    b = prepare(seq, cfg, progress=False)  # in-process memo
    assert seq.reads == 30 and b is a
    assert not a.images.flags.writeable
    clear_memo()
    c = prepare(seq, cfg, progress=False)  # disk cache
    assert seq.reads == 30 and c is not a
    np.testing.assert_array_equal(c.images, a.images)
    np.testing.assert_array_equal(c.timestamps, a.timestamps)
    np.testing.assert_array_equal(c.poses, a.poses)
    # another frame range or other settings are other cache entries
    view = CountingSequence(_small_flight(n=30, seed=9), tag="rt").select(5, 25)
    assert cache_path(view, cfg) != path
    assert cache_path(seq, _cfg(tmp_path, width=40)) != path
    assert cache_path(seq, _cfg(tmp_path, undistort=False)) != path


def test_damaged_cache_is_rebuilt(tmp_path):
    clear_memo()
    seq = CountingSequence(_small_flight(n=12, seed=4), tag="dmg")
    cfg = _cfg(tmp_path)
    a = prepare(seq, cfg, progress=False)
    path = cache_path(seq, cfg)
    path.write_bytes(b"not an npz file")
    clear_memo()
    with pytest.warns(UserWarning, match="damaged preprocessing cache"):
        b = prepare(seq, cfg, progress=False)
    assert seq.reads == 24
    np.testing.assert_array_equal(a.images, b.images)
    clear_memo()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        prepare(seq, cfg, progress=False)  # the rebuilt file is valid
    assert seq.reads == 24


def test_cache_disabled_writes_nothing(tmp_path):
    clear_memo()
    seq = CountingSequence(_small_flight(n=6, seed=11), tag="off")
    cfg = _cfg(tmp_path, cache=False)
    prepare(seq, cfg, progress=False)
    assert not any(tmp_path.iterdir())


def test_cache_dir_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("SPARSENAV_CACHE", str(tmp_path / "envcache"))
    seq = _small_flight(n=4, seed=12)
    assert cache_path(seq, PreprocessConfig()).parent == tmp_path / "envcache"
    assert cache_path(seq, PreprocessConfig(cache_dir=str(tmp_path / "x"))).parent == tmp_path / "x"


# -- real KITTI frames ------------------------------------------------------------------------
class _MiniKitti(Sequence):
    """Minimal reader of a KITTI odometry sequence (left gray camera), for this test only."""

    def __init__(self, root: Path, seq: str) -> None:
        super().__init__()
        d = root / "sequences" / seq
        self.files = sorted((d / "image_0").glob("*.png"))
        P0 = next(line for line in (d / "calib.txt").read_text().splitlines() if line.startswith("P0"))
        P = np.array(P0.split()[1:], float).reshape(3, 4)
        h, w = cv2.imread(str(self.files[0]), cv2.IMREAD_GRAYSCALE).shape
        self.camera = CameraModel(K=P[:, :3], width=w, height=h)
        self.timestamps = np.loadtxt(d / "times.txt")[: len(self.files)]
        rows = np.loadtxt(root / "poses" / f"{seq}.txt")[: len(self.files)]
        self.poses = np.tile(np.eye(4), (len(rows), 1, 1))
        self.poses[:, :3, :] = rows.reshape(-1, 3, 4)
        self.name = f"kitti/{seq}"
        self.cache_key = f"minikitti:{d.resolve()}:{len(self.files)}"

    def _num_frames(self) -> int:
        return len(self.files)

    def _read(self, i: int) -> np.ndarray:
        return cv2.imread(str(self.files[i]), cv2.IMREAD_GRAYSCALE)


@pytest.mark.realdata
def test_prepare_real_kitti_frames(kitti_root, tmp_path):
    seq = _MiniKitti(kitti_root, "07").select(0, 21)
    ps = prepare(seq, PreprocessConfig(cache_dir=str(tmp_path)), progress=False)
    assert ps.images.shape == (21, 200, 200) and ps.images.std() > 20
    np.testing.assert_array_equal(ps.source_index, np.arange(21))
    assert ps.camera.fx == pytest.approx(seq.camera.fx * 200 / seq.camera.width)
    t = ps.targets()
    assert np.all((t[1:, 1] > 0.05) & (t[1:, 1] < 1.5))  # the car pulls away: 0.09 .. 0.23 m/frame
    assert np.all(np.abs(t[1:, 0]) < 0.05)
    st = ps.stacks(5)
    assert st.shape == (17, 5, 200, 200)
    assert np.abs(np.diff(st, axis=1)).mean() > 0.01  # consecutive frames differ


@pytest.mark.realdata
def test_prepare_with_the_project_kitti_loader(kitti_root, tmp_path):
    sources = pytest.importorskip("sparsenav.data.sources")
    from sparsenav.data.sources import SourceSpec

    seq = sources.open_source(SourceSpec("kitti", path=str(kitti_root), sequence="07", frames=(0, 21)))
    if len(seq) != 21:
        seq = seq.select(0, 21)
    ps = prepare(seq, PreprocessConfig(cache_dir=str(tmp_path)), progress=False)
    ref = prepare(_MiniKitti(kitti_root, "07").select(0, 21), PreprocessConfig(cache_dir=str(tmp_path)), progress=False)
    np.testing.assert_array_equal(ps.images, ref.images)
    np.testing.assert_allclose(ps.targets()[1:], ref.targets()[1:], atol=1e-6)


# -- AreaResize: OpenCV's INTER_AREA, the same bytes ------------------------------------------
@pytest.mark.parametrize("src,dst", [((1226, 370), (200, 200)), ((752, 480), (200, 200)), ((641, 479), (200, 200)),
                                     ((400, 333), (200, 200)), ((97, 61), (13, 17)), ((1226, 370), (320, 97)),
                                     ((752, 480), (320, 204))])
@pytest.mark.parametrize("compiled", [True, False])
def test_area_resize_equals_opencv_inter_area(src, dst, compiled):
    from sparsenav.data.area_resize import AreaResize

    r = AreaResize(src, dst, compiled=compiled)
    assert r.applies and r.verified
    rng = np.random.default_rng(sum(src))
    for img in (rng.integers(0, 256, (src[1], src[0]), dtype=np.uint8),
                np.full((src[1], src[0]), 255, np.uint8),  # the clamp at 255
                (np.add.outer(np.arange(src[1]), np.arange(src[0])) % 256).astype(np.uint8)):
        ref = cv2.resize(img, dst, interpolation=cv2.INTER_AREA)
        out = r._resize(img)  # the vectorised kernel itself, not a fallback
        assert out.dtype == np.uint8 and out.shape == (dst[1], dst[0])
        assert np.array_equal(out, ref)


@pytest.mark.parametrize("src,dst", [((400, 400), (200, 200)), ((100, 100), (200, 200)), ((300, 100), (200, 200))])
def test_area_resize_leaves_other_opencv_paths_to_opencv(src, dst):
    # integer factors on both axes (OpenCV's resizeAreaFast) and enlarging are not this path
    from sparsenav.data.area_resize import AreaResize

    r = AreaResize(src, dst)
    assert not r.applies
    img = np.random.default_rng(1).integers(0, 256, (src[1], src[0]), dtype=np.uint8)
    assert np.array_equal(r(img), cv2.resize(img, dst, interpolation=cv2.INTER_AREA))


@pytest.mark.parametrize("compiled,dst", [(True, (200, 200)), (False, (200, 200)), (False, (320, 97))])
def test_area_resize_real_frames_and_threads(kitti_root, compiled, dst):
    import threading

    from sparsenav.data.area_resize import AreaResize

    files = sorted((kitti_root / "sequences" / "07" / "image_0").glob("*.png"))[:24]
    imgs = [cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in files]
    r = AreaResize((imgs[0].shape[1], imgs[0].shape[0]), dst, compiled=compiled)
    assert r.verified
    refs = [cv2.resize(g, dst, interpolation=cv2.INTER_AREA) for g in imgs]
    outs: dict[int, np.ndarray] = {}

    def work(i0):  # one resizer shared by threads: per-thread scratch buffers
        for i in range(i0, len(imgs), 3):
            outs[i] = r(imgs[i])

    ts = [threading.Thread(target=work, args=(i,)) for i in range(3)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert all(np.array_equal(outs[i], refs[i]) for i in range(len(imgs)))


@pytest.mark.parametrize("compiled", [True, False])
def test_area_resize_pickles(compiled):
    import pickle

    from sparsenav.data.area_resize import AreaResize

    r = AreaResize((641, 479), (200, 200), compiled=compiled)
    img = np.random.default_rng(3).integers(0, 256, (479, 641), dtype=np.uint8)
    r2 = pickle.loads(pickle.dumps(r))
    assert r2.verified and np.array_equal(r2(img), r(img))


@pytest.mark.parametrize("compiled", [True, False])
def test_area_resize_falls_back_to_opencv_when_they_differ(monkeypatch, compiled):
    # an OpenCV that computes INTER_AREA otherwise: the check at construction fails and every
    # frame goes to OpenCV, so the preprocessed bytes never depend on the implementation
    from sparsenav.data.area_resize import AreaResize

    monkeypatch.setattr(AreaResize, "_opencv", lambda self, img: np.zeros((self.dst_size[1], self.dst_size[0]), np.uint8))
    r = AreaResize((641, 479), (200, 200), compiled=compiled)
    assert r.applies and not r.verified
    img = np.random.default_rng(2).integers(1, 256, (479, 641), dtype=np.uint8)
    assert not np.any(r(img))


def test_preprocessor_without_the_kernel_never_loads_numba():
    # the stream of a motion model preprocesses with resize_kernel=False: its process must not import numba
    # (about 70 MB resident, against the stream's memory budget), and its frames are the kernel's bytes
    import subprocess
    import sys

    code = """
import sys
import numpy as np
from sparsenav.config.data import PreprocessConfig
from sparsenav.data.calib import CameraModel
from sparsenav.data.preprocess import Preprocessor
K = np.array([[718.9, 0, 607.2], [0, 718.9, 185.2], [0, 0, 1.0]])
cam = CameraModel(K=K, dist=np.zeros(5), width=1226, height=370)
p = Preprocessor(PreprocessConfig(width=320, height=97), cam, resize_kernel=False)
img = np.random.default_rng(0).integers(0, 256, (370, 1226), dtype=np.uint8)
out = p(img)
assert p._resize.verified and not p._resize.compiled
assert "numba" not in sys.modules, "numba was imported"
sys.stdout.buffer.write(out.tobytes())
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, timeout=120)
    assert r.returncode == 0, r.stderr.decode()[-500:]
    img = np.random.default_rng(0).integers(0, 256, (370, 1226), dtype=np.uint8)
    assert r.stdout == cv2.resize(img, (320, 97), interpolation=cv2.INTER_AREA).tobytes()


# -- resize: halve_area (the motion front-end's shrink) ------------------------------------------------
def _pinhole(w, h):
    return CameraModel(K=np.array([[w * 0.8, 0, (w - 1) / 2], [0, w * 0.8, (h - 1) / 2], [0, 0, 1.0]]), dist=np.zeros(5),
                       width=w, height=h, model="pinhole")


@pytest.mark.parametrize("src, dst, k", [((1226, 370), (320, 97), 1), ((1280, 720), (320, 180), 2), ((1241, 376), (320, 97), 0),
                                         ((640, 480), (320, 240), 1), ((600, 480), (320, 240), 0), ((752, 480), (320, 204), 1)])
def test_halve_area_halves_while_the_sides_are_even_and_twice_the_output(src, dst, k):
    """Halvings: while both sides are even and at least twice the output's; then one area shrink. The result is
    OpenCV's 2x2 mean (rounded) followed by INTER_AREA, the same with the compiled area kernel; ``area`` is the one
    INTER_AREA step."""
    cfg = PreprocessConfig(width=dst[0], height=dst[1], resize="halve_area")
    pre = Preprocessor(cfg, _pinhole(*src), resize_kernel=False)
    assert pre.halvings(*src) == k
    assert Preprocessor(PreprocessConfig(width=dst[0], height=dst[1]), _pinhole(*src)).halvings(*src) == 0
    img = np.random.default_rng(1).integers(0, 256, (src[1], src[0]), dtype=np.uint8)
    want = img
    for _ in range(k):
        means = want.reshape(want.shape[0] // 2, 2, want.shape[1] // 2, 2).astype(float).mean(axis=(1, 3))
        half = cv2.resize(want, (want.shape[1] // 2, want.shape[0] // 2), interpolation=cv2.INTER_AREA)
        assert np.abs(half - means).max() <= 0.5  # the exact 2x2 mean, rounded
        want = half
    want = want if want.shape[::-1] == dst else cv2.resize(want, dst, interpolation=cv2.INTER_AREA)
    got = pre(img)
    assert got.shape == (dst[1], dst[0])
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(Preprocessor(cfg, _pinhole(*src), resize_kernel=True)(img), want)


def test_halve_area_keeps_the_pixel_grid_of_the_one_step_shrink():
    """On a linear ramp an area shrink returns the ramp's value at each output pixel's centre (``CameraModel.scaled``'s
    grid); halving first returns the same within a grey level, so the intrinsics of the output stay those of the
    one-step shrink. On an edge it blurs by up to a quarter of an output pixel more (a partly covered pair of pixels
    counts with both)."""
    src, dst = (1226, 370), (320, 97)
    x, y = np.meshgrid(np.arange(src[0], dtype=float), np.arange(src[1], dtype=float))
    ramp = np.rint(20 + 0.12 * x + 0.1 * y).astype(np.uint8)
    one = Preprocessor(PreprocessConfig(width=dst[0], height=dst[1]), _pinhole(*src), resize_kernel=False)(ramp)
    two = Preprocessor(PreprocessConfig(width=dst[0], height=dst[1], resize="halve_area"), _pinhole(*src), resize_kernel=False)(ramp)
    sx, sy = src[0] / dst[0], src[1] / dst[1]
    u, v = np.meshgrid((np.arange(dst[0]) + 0.5) * sx - 0.5, (np.arange(dst[1]) + 0.5) * sy - 0.5)
    centre = 20 + 0.12 * u + 0.1 * v
    assert np.abs(one - centre).max() <= 1.0 and np.abs(two.astype(float) - centre).max() <= 1.0
    edge = np.where(x < 613.4 + 0.5 * y / 370, 30, 230).astype(np.uint8)  # a slanted vertical edge
    a = Preprocessor(PreprocessConfig(width=dst[0], height=dst[1]), _pinhole(*src), resize_kernel=False)(edge).astype(float)
    b = Preprocessor(PreprocessConfig(width=dst[0], height=dst[1], resize="halve_area"), _pinhole(*src),
                     resize_kernel=False)(edge).astype(float)
    assert np.abs(a - b).max() <= 0.25 * 200 + 1 and np.abs(a.sum(axis=1) - b.sum(axis=1)).max() <= 0.3 * 200


@pytest.mark.parametrize("resize", ["area", "halve_area"])
def test_scaled_intrinsics_follow_the_pixel_grid_of_the_resized_image(resize):
    """``CameraModel.scaled`` gives each output pixel the ray through its centre: a picture of the rays (the
    grey level a linear function of the normalised image coordinates, KITTI 07's calibration with its
    off-centre principal point) shrunk to the working size reads the same function of the rays that the scaled
    intrinsics give the output pixels. Scaling the principal point alone (``s cx``, 0.37 pixel off) misses
    it by about half a grey level on average."""
    K = np.array([[707.0912, 0.0, 601.8873], [0.0, 707.0912, 183.1104], [0.0, 0.0, 1.0]])
    src, dst = (1226, 370), (320, 97)
    cam = CameraModel(K=K, width=src[0], height=src[1], dist=np.zeros(0), model="pinhole")

    def picture(Km, w, h):
        u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
        return 128.0 + 80.0 * (u - Km[0, 2]) / Km[0, 0] + 200.0 * (v - Km[1, 2]) / Km[1, 1]

    ramp = np.clip(np.rint(picture(K, *src)), 0, 255).astype(np.uint8)
    assert ramp.min() > 0 and ramp.max() < 255  # no clipping: the ramp is linear everywhere
    got = Preprocessor(PreprocessConfig(width=dst[0], height=dst[1], resize=resize), cam, resize_kernel=False)(ramp)
    Ks = cam.scaled(*dst).K
    bias = float(np.mean(got - picture(Ks, *dst)))
    assert abs(bias) < 0.1, bias
    naive = Ks.copy()
    naive[0, 2], naive[1, 2] = K[0, 2] * dst[0] / src[0], K[1, 2] * dst[1] / src[1]
    assert abs(float(np.mean(got - picture(naive, *dst)))) > 0.4  # the test can tell the two apart
    # and the rays themselves: output pixel u's centre is source (u + 0.5) / s - 0.5
    s = dst[0] / src[0]
    u = np.arange(dst[0], dtype=float)
    np.testing.assert_allclose((u - Ks[0, 2]) / Ks[0, 0], ((u + 0.5) / s - 0.5 - K[0, 2]) / K[0, 0], atol=1e-12)


def test_halve_area_has_its_own_cache_and_motion_frames_use_it(tmp_path):
    from sparsenav.config.motion import MotionConfig

    seq = SyntheticFlight(length=6, seed=2, width=256, height=192)
    a = cache_path(seq, PreprocessConfig(width=64, height=48, cache_dir=str(tmp_path)))
    b = cache_path(seq, PreprocessConfig(width=64, height=48, resize="halve_area", cache_dir=str(tmp_path)))
    assert a != b
    clear_memo()
    m = prepare(seq, PreprocessConfig(cache_dir=str(tmp_path)), progress=False, motion=MotionConfig(width=64, resize="halve_area")).motion
    assert m.images.shape == (6, 48, 64)
    pre = Preprocessor(PreprocessConfig(width=64, height=48, resize="halve_area"), seq.camera, resize_kernel=False)
    assert pre.halvings(256, 192) == 2
    np.testing.assert_array_equal(m.images[3], pre(seq.frame(3)))
    clear_memo()
    old = prepare(seq, PreprocessConfig(cache_dir=str(tmp_path)), progress=False, motion=MotionConfig(width=64, resize="area")).motion
    assert not np.array_equal(old.images, m.images)
