"""Streaming navigation loop: same poses as the batch run, skipped / dropped frames, corrector."""

from __future__ import annotations

import json
import time
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from sparsenav.config.runtime import RuntimeConfig
from sparsenav.data.base import StreamSource
from sparsenav.data.preprocess import prepare
from sparsenav.data.sources import SourceSpec, open_source
from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.geometry import integrate_motions, motions_from_poses, rotation_angle
from sparsenav.runtime.stream import FrameResult, Navigator, navigate, run_batch
from sparsenav.training.model import NavigationModel

#: the tests' additions to the tiny configuration: a smaller flow, no frame skipping
STREAM = ["motion.width=96", "augment.skip=[]"]


def _train(tiny_config, mode: str, seq, geometric=None, extra: list[str] | None = None) -> NavigationModel:
    cfg = tiny_config(STREAM, [f"training.mode={mode}"], extra or [])
    prep = prepare(seq, cfg.preprocess, progress=False, motion=cfg.motion)
    return NavigationModel(cfg).fit([prep], geometric=geometric, progress=False)


@pytest.fixture(scope="module")
def flight():
    return SyntheticFlight(length=60, seed=3, width=160, height=120)


@pytest.fixture(scope="module")
def models(flight, tiny_config):
    from sparsenav.baseline.orb import run_orb

    cfg = tiny_config(STREAM)
    geo = [run_orb(flight, cfg.baseline, progress=False).unit_motions()]
    return {"standalone": _train(tiny_config, "standalone", flight),  # the default: motion features, the ground prior
            "corrector": _train(tiny_config, "corrector", flight, geo, ["training.partner=orb"]),
            "corrector_flow": _train(tiny_config, "corrector", flight, None, ["training.partner=flow"]),
            "codes": _train(tiny_config, "standalone", flight, None, ["training.features=codes"]),
            "codes_corrector": _train(tiny_config, "corrector", flight, geo, ["training.features=codes", "training.partner=orb"]),
            "readout_only": _train(tiny_config, "standalone", flight, None, ["training.prior=none"]),
            "flow_ground": _train(tiny_config, "corrector", flight, None, ["training.partner=flow", "training.partner_scale=ground"]),
            # 160 x 120 frames halved once to 80 x 60, then shrunk to 64 x 48
            "halve_area": _train(tiny_config, "standalone", flight, None, ["motion.width=64", "motion.resize=halve_area"])}


@pytest.fixture(scope="module")
def video(flight, tmp_path_factory) -> Path:
    """A video file written with OpenCV (MJPG), frames of a synthetic flight."""
    p = tmp_path_factory.mktemp("video") / "flight.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (flight.width, flight.height))
    assert w.isOpened()
    for i in range(30):
        w.write(cv2.cvtColor(flight.frame(i), cv2.COLOR_GRAY2BGR))
    w.release()
    return p


@pytest.mark.parametrize("mode", ["standalone", "corrector", "corrector_flow", "codes", "codes_corrector", "readout_only",
                                  "flow_ground", "halve_area"])
def test_stream_gives_the_batch_poses_on_a_video_file(models, video, mode):
    model = models[mode]
    if mode == "halve_area":
        assert model.config.motion.resize == "halve_area" and model.motion_size(open_source(SourceSpec("video", path=str(video))).camera) == (64, 48)
    spec = SourceSpec("video", path=str(video))
    batch = run_batch(open_source(spec), model, progress=False)
    stream_src = open_source(spec, stream=True)
    assert hasattr(stream_src, "stream")
    nav = Navigator(model, stream_src.camera)
    results = list(navigate(stream_src, nav))
    traj = nav.trajectory()
    nav.close()
    assert len(results) == len(batch) == 30
    assert traj.n_skipped == 0 and traj.n_dropped == 0
    np.testing.assert_allclose(traj.poses, batch.poses, atol=1e-4)
    np.testing.assert_array_equal(traj.turns, batch.turns)
    k1 = model.k1
    assert [r.ready for r in results] == [i >= k1 - 1 for i in range(30)]
    # the integrated poses are eq. 21-22 of the emitted motions
    np.testing.assert_allclose(integrate_motions(traj.motions), traj.poses, atol=1e-12)
    # one warm-up rule for the stream, the batch run and predict_sequence (the protocols' path): frame 0
    # has no motion, frames 1..K1-2 the warm-up motion (the mean training motion; a corrector's g)
    assert np.all(np.isnan(traj.motions[0])) and np.all(np.isfinite(traj.motions[1:]))
    np.testing.assert_allclose(traj.motions[1 : k1 - 1], batch.motions[1 : k1 - 1], atol=1e-9)
    if model.mode == "standalone" and model.prior is None:
        np.testing.assert_allclose(traj.motions[1 : k1 - 1], np.tile(model.mean_motion_, (k1 - 2, 1)), atol=1e-12)
    prep = prepare(open_source(spec), model.config.preprocess, progress=False, motion=model.config.motion)
    geo = None
    if model.partner == "orb":
        from sparsenav.baseline.orb import run_orb

        geo = run_orb(open_source(spec), model.config.baseline, progress=False).unit_motions()
    np.testing.assert_allclose(model.predict_sequence(prep, geometric=geo)[0][1:], traj.motions[1:], atol=1e-4)


def test_corrector_orb_thread_or_not_gives_the_same_poses(models, flight):
    seq = flight.select(0, 25)
    out = []
    for threaded in (True, False):
        nav = Navigator(models["corrector"], seq.camera, RuntimeConfig(orb_thread=threaded))
        list(navigate(seq, nav))
        out.append(nav.trajectory().poses)
        nav.close()
    np.testing.assert_array_equal(out[0], out[1])


def test_json_line_of_a_frame(models, flight):
    before = cv2.getNumThreads()
    nav = Navigator(models["standalone"], flight.camera, RuntimeConfig(threads=1))
    assert cv2.getNumThreads() == 1
    res = [nav.process(flight.frame(i), float(flight.timestamps[i]), i) for i in range(4)]
    nav.close()
    assert cv2.getNumThreads() == before  # the libraries get their thread counts back
    first, last = json.loads(res[0].to_json()), json.loads(res[-1].to_json())
    assert first["ready"] is False and first["dx"] is None and first["turn"] is None
    assert last["ready"] is True and isinstance(last["dz"], float)
    assert 0 <= last["turn"] < 5 and len(last["memberships"]) == 5 and len(last["pose"]) == 12
    assert last["turn_name"] in ("forward", "left45", "left90", "right45", "right90")
    assert {"frame", "time", "yaw", "latency_ms", "skipped", "dropped"} <= set(last)


class _Flaky(StreamSource):
    """A stream whose frame ``bad`` cannot be decoded (``None``), like VideoStream."""

    def __init__(self, seq, bad: int) -> None:
        self.seq, self.bad = seq, bad
        self.name, self.camera, self.rate_hz = "flaky", seq.camera, 10.0
        self.closed = False

    def stream(self):
        for i in range(len(self.seq)):
            yield i, float(self.seq.timestamps[i]), None if i == self.bad else self.seq.frame(i)

    def close(self) -> None:
        self.closed = True


def test_undecodable_stream_frame_is_skipped_counted_and_run_goes_on(models, flight):
    src = _Flaky(flight.select(0, 20), bad=10)
    nav = Navigator(models["standalone"], src.camera)
    with pytest.warns(RuntimeWarning, match="frame 10"):
        res = list(navigate(src, nav))
    assert [r.frame for r in res] == [i for i in range(20) if i != 10]
    assert nav.n_skipped == 1 and res[-1].skipped == 1 and src.closed
    nav.close()


def test_corrupt_image_in_a_folder_is_skipped(models, flight, tmp_path):
    for i in range(16):
        cv2.imwrite(str(tmp_path / f"{i:06d}.png"), flight.frame(i))
    (tmp_path / "000008.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    seq = open_source(SourceSpec("images", path=str(tmp_path)))
    nav = Navigator(models["standalone"], seq.camera)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = list(navigate(seq, nav))
    assert any("000008.png" in str(x.message) for x in w)
    assert len(res) == 15 and 8 not in [r.frame for r in res] and nav.trajectory().n_skipped == 1
    nav.close()


def test_realtime_paces_and_drops_late_frames(models):
    fast = SyntheticFlight(length=40, seed=4, width=160, height=120, rate_hz=2000.0)  # 0.5 ms per frame
    nav = Navigator(models["standalone"], fast.camera)
    res = list(navigate(fast, nav, realtime=True))
    assert nav.n_dropped > 0 and len(res) + nav.n_dropped == 40
    nav.close()
    slow = SyntheticFlight(length=6, seed=4, width=160, height=120, rate_hz=20.0)
    nav = Navigator(models["standalone"], slow.camera)
    t0 = time.perf_counter()
    res = list(navigate(slow, nav, realtime=True))
    assert time.perf_counter() - t0 >= 5 / 20.0 - 0.01  # waited for the frames' times
    assert len(res) == 6 and nav.n_dropped == 0
    nav.close()


def test_stop_event_ends_the_loop_and_keeps_what_was_processed(models, flight):
    import threading

    stop = threading.Event()
    nav = Navigator(models["standalone"], flight.camera)
    n = 0
    r = None
    for r in navigate(flight, nav, stop=stop):  # noqa: B007 - the last result is checked below
        n += 1
        if n == 7:
            stop.set()
    assert n == 7 and len(nav.trajectory()) == 7
    assert isinstance(r, FrameResult)
    nav.close()


def _heading_errors(gt: np.ndarray, est: np.ndarray) -> float:
    R = np.swapaxes(gt[:, :3, :3], 1, 2) @ est[:, :3, :3]
    return float(np.degrees(rotation_angle(R)).mean())


def test_corrector_removes_a_known_geometric_bias(tiny_config):
    """Geometry with a known bias (rotation under-estimated by 30 %, plus a spurious drift of
    0.01 rad per frame): the corrector, trained on one flight, corrects another."""

    def biased_unit(seq) -> np.ndarray:
        m = motions_from_poses(seq.poses)
        unit = m.copy()
        nrm = np.hypot(m[:, 0], m[:, 1])
        unit[:, :2] = m[:, :2] / nrm[:, None]
        unit[:, 2] = 0.7 * m[:, 2] + 0.01
        return unit

    train = SyntheticFlight(length=150, seed=11, width=160, height=120)
    test = SyntheticFlight(length=50, seed=12, width=160, height=120)
    model = _train(tiny_config, "corrector", train, [biased_unit(train)], ["elm.max_hidden=200", "training.partner=orb"])
    g = biased_unit(test)
    nav = Navigator(model, test.camera)
    for i in range(len(test)):
        nav.process(test.frame(i), float(test.timestamps[i]), i, geometric=g[i])
    corrected = nav.trajectory()
    nav.close()
    # the geometry alone at the model's mean speed (what the corrector starts from)
    geo = g.copy()
    geo[:, :2] *= model.mean_speed_
    geo[0] = np.nan  # the warm-up of a corrector is g itself
    geometric_only = integrate_motions(geo)
    err_geo = _heading_errors(test.poses, geometric_only)
    err_cor = _heading_errors(test.poses, corrected.poses)
    assert err_cor < 0.5 * err_geo, (err_cor, err_geo)
    end_geo = np.linalg.norm(geometric_only[-1, :3, 3] - test.poses[-1, :3, 3])
    end_cor = np.linalg.norm(corrected.poses[-1, :3, 3] - test.poses[-1, :3, 3])
    assert end_cor < 0.5 * end_geo, (end_cor, end_geo)


@pytest.mark.parametrize("mode", ["readout_only", "corrector_flow"])
def test_the_motion_scales_with_the_camera_height(models, flight, mode):
    """A read-out decides in units of camera height: twice the height, twice dx and dz, the same yaw; the motion
    into a frame is scaled by the previous frame's height. (Constant heights: a change of height is a climb, which
    the ground estimate reads, tests/test_ground.py.)"""
    model = models[mode]
    assert model.reference_height_ == pytest.approx(1.6)  # the synthetic flight's exact heights

    def run(heights):  # with the flight's attitudes, as the batch path below reads them
        with Navigator(model, flight.camera) as nav:
            return [nav.process(flight.frame(i), float(flight.timestamps[i]), i, height=heights[i],
                                attitude=flight.attitudes[i]) for i in range(12)]

    base = run(np.full(12, 1.6))
    up = run(np.full(12, 3.2))
    for i in range(1, 12):
        np.testing.assert_allclose(up[i].motion[:2], 2.0 * base[i].motion[:2], rtol=1e-12)
        assert up[i].motion[2] == base[i].motion[2]
        assert up[i].height_m == pytest.approx(3.2) and up[i].height_source == "given"
    step = np.full(12, 1.6)
    step[6:] = 3.2
    r = run(step)
    assert [x.height_m for x in r[5:9]] == pytest.approx([1.6, 1.6, 3.2, 3.2])  # frame 6's motion starts at frame 5
    # the batch path scales by the same rule
    prep = prepare(flight, model.config.preprocess, progress=False, motion=model.config.motion)
    # the same heights and attitudes as the stream: they are priors of the ground fit, whose estimate compensates
    # the next frame's flow (motion.ground.compensate: ground), so the read-out's inputs follow them
    m1 = model.predict_sequence(prep.select(0, 12), heights=np.full(12, 1.6))[0]
    m2 = model.predict_sequence(prep.select(0, 12), heights=np.full(12, 3.2))[0]
    np.testing.assert_allclose(m2[1:, :2], 2.0 * m1[1:, :2], rtol=1e-12)
    np.testing.assert_allclose(m1[1:], np.array([x.motion for x in base[1:]]), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(m2[1:], np.array([x.motion for x in up[1:]]), rtol=1e-6, atol=1e-9)
    # without a height: the training camera's (the reference height), said so per frame
    with Navigator(model, flight.camera) as nav:
        r = [nav.process(flight.frame(i), 0.1 * i, i) for i in range(4)]
    assert r[3].height_m == pytest.approx(model.reference_height_) and r[3].height_source == "training camera"
    assert r[3].to_dict()["height_m"] == pytest.approx(1.6)


def test_the_default_model_reads_the_ground_in_units_of_height_and_its_read_out_only_where_it_was_trained(models, flight):
    """The default model (the ground prior, its read-out gated): within the training heights (1.6 m, widened by
    ``HEIGHT_FACTOR``) the whole decision is in units of height, so 1.8 m gives 1.125 times 1.6 m's motion; outside
    them the read-out is off and the motion is the ground estimate's, again in units of height: 3.2 m gives
    exactly four times 0.8 m's (both outside), and not twice 1.6 m's where the read-out moved the estimate."""
    from sparsenav.training.readout import HEIGHT_FACTOR

    model = models["standalone"]
    assert model.prior == "ground"
    lo, hi = model.readout_.gate[4:6]
    assert (lo, hi) == pytest.approx((1.6 / HEIGHT_FACTOR, 1.6 * HEIGHT_FACTOR))

    def run(h):
        with Navigator(model, flight.camera) as nav:
            return np.array([nav.process(flight.frame(i), float(flight.timestamps[i]), i, height=h).motion for i in range(12)])

    m16, m18, m08, m32 = run(1.6), run(1.8), run(0.8), run(3.2)
    np.testing.assert_allclose(m18[1:, :2], 1.125 * m16[1:, :2], rtol=1e-12)
    np.testing.assert_allclose(m32[1:, :2], 4.0 * m08[1:, :2], rtol=1e-12)
    np.testing.assert_array_equal(m32[1:, 2], m08[1:, 2])
    ready = slice(model.k1 - 1, 12)  # the read-out decides from the first full stack on
    assert np.any(np.abs(m32[ready, :2] - 2.0 * m16[ready, :2]) > 1e-6), "the read-out moved nothing at 1.6 m"


def test_a_drone_flight_streamed_with_its_heights_and_attitude_gives_the_batch_motion(models):
    """The default model on a climbing, pitching and turning drone flight: the stream given each frame's height
    (a rangefinder) and attitude (the autopilot) gives the batch motion of the same flight, whose heights and
    attitudes come with the sequence: the climb prior, the levelling and the yaw fallback agree on both paths.
    The yaw fallback is the autopilot's heading change, wrapped."""
    from sparsenav.data.synthetic import SyntheticFlight

    model = models["standalone"]
    seq = SyntheticFlight(70, seed=26, flight="drone", width=160, height=120).select(40, 64)
    prep = prepare(seq, model.config.preprocess, progress=False, motion=model.config.motion)
    batch = model.predict_sequence(prep)[0]
    with Navigator(model, seq.camera) as nav:
        stream = np.array([nav.process(seq.frame(i), float(seq.timestamps[i]), i, height=float(seq.heights[i]),
                                       attitude=seq.attitudes[i]).motion for i in range(len(seq))])
    assert np.ptp(seq.heights) > 0.5  # it climbs
    np.testing.assert_allclose(stream[1:], batch[1:], rtol=1e-6, atol=1e-9)
    att = np.array([[0.0, 0.0, 3.1], [0.0, 0.0, -3.1], [0.1, 0.0, -3.0]])
    np.testing.assert_allclose(model.heading_change(att, np.array([0.0, 0.0, 3.0])), [0.1, 2 * np.pi - 6.2, 0.1], atol=1e-12)
    assert np.isnan(model.heading_change(att)[0]) and model.heading_change(None) is None
