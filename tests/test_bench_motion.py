"""``sparsenav bench motion`` (sparsenav.bench.motion) on a few synthetic frames: the fields it documents."""

import math

import numpy as np
import pytest

import sparsenav.bench.machine as machine
from sparsenav.bench.motion import _SPEED_FEATURES, CANDIDATES, bench_motion, format_motion
from sparsenav.data.synthetic import SyntheticFlight


@pytest.fixture(scope="module")
def result():
    mp = pytest.MonkeyPatch()
    mp.setattr(machine, "one_thread", lambda: None)  # keep this test process's thread settings
    try:
        seqs = [SyntheticFlight(length=10, seed=1, width=160, height=120), SyntheticFlight(length=9, seed=2, width=160, height=120)]
        cands = {"small": {"width": 64}, "small, not compensated": {"width": 64, "compensate": False}}
        return bench_motion(seqs, cands, progress=False), seqs
    finally:
        mp.undo()


def test_reports_every_configuration_and_sequence(result):
    r, seqs = result
    assert r["sequences"] == [s.name for s in seqs]
    assert list(r["configurations"]) == ["small", "small, not compensated"]
    for c in r["configurations"].values():
        assert set(c["per_sequence"]) == {s.name for s in seqs}
        assert c["working_size"][0] == 64 and c["working_size"][1] > 0
    assert r["configurations"]["small"]["config"]["width"] == 64
    assert r["configurations"]["small, not compensated"]["config"]["compensate"] is False


def test_timings_are_positive_milliseconds(result):
    r, _ = result
    for c in r["configurations"].values():
        assert c["ms_per_frame"] > 0 and c["ms_per_frame_all_frames"] > 0 and c["dis_ms_per_frame_median"] > 0


def test_speed_ratios_and_correlations_per_feature_and_skip(result):
    r, seqs = result
    for c in r["configurations"].values():
        for per in c["per_sequence"].values():
            assert set(per["speed_ratio"]) == set(_SPEED_FEATURES) and set(per["correlation"]) == set(_SPEED_FEATURES)
            for f in _SPEED_FEATURES:
                assert set(per["speed_ratio"][f]) == {"skip2", "skip3"}
                assert set(per["correlation"][f]) == {"skip1", "skip2", "skip3"}
        # the summary: the mean over the sequences and the speed features
        for k in ("skip2", "skip3"):
            mean = np.mean([p["speed_ratio"][f][k] for p in c["per_sequence"].values() for f in _SPEED_FEATURES])
            assert c["speed_ratio"][k] == pytest.approx(mean)
        for k in ("skip1", "skip2", "skip3"):
            mean = np.mean([p["correlation"][f][k] for p in c["per_sequence"].values() for f in _SPEED_FEATURES])
            assert c["correlation"][k] == pytest.approx(mean, nan_ok=True)
            assert math.isnan(c["correlation"][k]) or -1.0 <= c["correlation"][k] <= 1.0


def test_format_motion_has_a_line_per_configuration(result):
    r, seqs = result
    text = format_motion(r)
    lines = text.splitlines()
    assert lines[0] == f"sequences: {seqs[0].name}, {seqs[1].name}" and len(lines) == 2 + 2
    assert lines[2].startswith("small | 64x") and lines[3].startswith("small, not compensated | 64x")


def test_the_default_candidates_include_the_default_configuration():
    assert CANDIDATES["default (320 px, medium, compensated)"] == {}


def test_speed_ratio_is_the_documented_median_ratio(result):
    """speed_ratio = median(true forward motion / feature) at skip k over the same at skip 1,
    recomputed here for one sequence and feature."""
    from sparsenav.config.data import PreprocessConfig
    from sparsenav.config.motion import MotionConfig
    from sparsenav.data.preprocess import prepare
    from sparsenav.motion.frontend import MotionFrontEnd

    r, seqs = result
    cfg = MotionConfig(width=64)
    p = prepare(seqs[0], PreprocessConfig(), progress=False, motion=cfg).motion
    feature = _SPEED_FEATURES[0]

    def median_ratio(q):
        fe = MotionFrontEnd(cfg, np.asarray(p.camera.K, float), (p.images.shape[2], p.images.shape[1]))
        v = np.full(len(q.images), np.nan)
        for i, img in enumerate(q.images):
            st = fe.step(img)
            if st is not None:
                v[i] = st.features[list(fe.names).index(feature)]
        dz, v = np.asarray(q.targets(), float)[1:, 1], v[1:]
        ok = np.abs(v) > 1e-6
        return np.median(dz[ok] / v[ok])

    want = median_ratio(p.skipped(2)) / median_ratio(p)
    assert r["configurations"]["small"]["per_sequence"][seqs[0].name]["speed_ratio"][feature]["skip2"] == pytest.approx(want)
