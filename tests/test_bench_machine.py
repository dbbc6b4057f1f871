"""The benchmarks' machine-state probe and the split of frame timings (sparsenav.bench.machine)."""

import math

import numpy as np
import pytest

from sparsenav.bench.machine import MIN_UNCONTENDED, SpeedProbe, split_timings, uncontended_mask
from sparsenav.bench.pipeline import _stats


def test_probe_measures_a_positive_rate():
    p = SpeedProbe(n=64, repeat=2)
    rates = [p() for _ in range(3)]
    assert all(math.isfinite(r) and r > 0 for r in rates)
    with pytest.raises(ValueError):
        SpeedProbe(n=4)


def test_a_frame_is_uncontended_only_when_both_neighbouring_probes_are_fast():
    # probes: before frame 0, between 0/1, 1/2, 2/3, after frame 3; max 40, threshold 32
    probes = [40, 39, 20, 35, 33]
    assert uncontended_mask(probes).tolist() == [True, False, False, True]
    assert uncontended_mask(probes, threshold=0.5).tolist() == [True, True, True, True]
    with pytest.raises(ValueError):
        uncontended_mask([40])
    with pytest.raises(ValueError):
        uncontended_mask(probes, threshold=0.0)


def test_split_timings_hand_computed():
    ms = [10, 10, 20, 30, 10, 10, 10, 10]
    probes = [40, 40, 40, 20, 20, 40, 40, 40, 40]
    # uncontended: frames 0, 1, 5, 6, 7 (both neighbours 40); contended: 2, 3, 4
    r = split_timings(ms, probes)
    assert r["frames"] == 8 and r["frames_uncontended"] == 5 == MIN_UNCONTENDED
    assert r["ms_per_frame_uncontended"] == pytest.approx(10.0)
    assert r["ms_per_frame_contended"] == pytest.approx(20.0)
    assert r["ms_per_frame_all_frames"] == pytest.approx(110 / 8)
    assert r["ms_per_frame"] == r["ms_per_frame_uncontended"] and r["frames_per_s"] == pytest.approx(100.0)
    assert r["machine_state"] == "uncontended frames"
    assert (r["probe_gmacs_min"], r["probe_gmacs_max"]) == (20, 40)
    with pytest.raises(ValueError):
        split_timings(ms, probes[:-1])


def test_a_series_contended_throughout_is_found_against_a_run_wide_reference():
    probes = [20, 21, 20, 21]  # a short series that never saw the machine's 40 GMAC/s
    assert uncontended_mask(probes).all()
    assert not uncontended_mask(probes, reference=40.0).any()
    r = split_timings([20, 21, 20], probes, reference=40.0)
    assert r["frames_uncontended"] == 0 and r["machine_state"].startswith("contended throughout")


def test_split_timings_with_a_probe_pair_per_frame():
    ms = [10, 30, 10, 10, 10, 10]
    pairs = [(40, 40), (40, 20), (38, 39), (40, 33), (36, 40), (40, 40)]  # frame 1 contended
    r = split_timings(ms, pairs)
    assert r["frames_uncontended"] == 5 and r["ms_per_frame"] == pytest.approx(10.0)
    assert r["ms_per_frame_contended"] == pytest.approx(30.0)
    with pytest.raises(ValueError):
        split_timings(ms, pairs[:-1])


def test_too_few_uncontended_frames_fall_back_to_all_frames():
    ms = [10, 20, 20, 20]
    probes = [40, 40, 20, 20, 20]  # only frame 0 is uncontended
    r = split_timings(ms, probes)
    assert r["frames_uncontended"] == 1
    assert r["ms_per_frame"] == pytest.approx(17.5) and r["machine_state"].startswith("contended throughout")


def test_pipeline_stats_carry_the_split_and_percentiles():
    ms = list(np.linspace(10, 20, 11))
    s = _stats(ms, [30.0] * 12)  # a steady machine: every frame uncontended
    assert s["n"] == 11 and s["frames_uncontended"] == 11
    assert s["ms_per_frame"] == pytest.approx(15.0) and s["p50_ms"] == pytest.approx(15.0)
    assert _stats([], [30.0])["n"] == 0


def test_pipeline_summary_names_both_figures_and_the_state():
    from sparsenav.bench.pipeline import format_results

    r = {"source": {"kind": "synthetic"}, "config": {}, "standalone_ms_per_frame": 16.0, "standalone_p50_ms": 15.0,
         "standalone_frames_per_s": 62.5, "corrector_ms_per_frame": 30.0, "corrector_p50_ms": 29.0,
         "corrector_frames_per_s": 33.3, "corrector_threaded_frames_per_s": None, "orb_ms_per_frame": 12.0,
         "standalone_frames_per_s_all_frames": 50.0, "corrector_frames_per_s_all_frames": float("nan"),
         "orb_ms_per_frame_all_frames": 14.0, "standalone_frames_uncontended": 7, "frames_timed": 10,
         "corrector_frames_uncontended": 3, "machine_state": {"standalone": "uncontended frames"}, "peak_mb": 250.0,
         "modes": {"standalone": "default model", "corrector": "ORB partner", "paper": "the paper's"},
         "targets": {"standalone_frames_per_s": 60.0, "corrector_frames_per_s": 40.0, "peak_mb": 300.0,
                     "mavlink_ms_per_frame": 0.3}, "mavlink_ms_per_frame": 0.061,
         "paper_frames_per_s": 55.0, "paper_ms_per_frame": 18.2, "paper_frames_uncontended": 15, "peak_mb_paper": 290.0,
         "paper_frames_timed": 20,  # a pass that streamed the frames twice; the others fall back to frames_timed
         "meets_targets": {"standalone_frames_per_s": True, "corrector_frames_per_s": False, "peak_mb": True,
                           "mavlink_ms_per_frame": True}}
    text = format_results(r)
    assert "62.5 frames/s (target >= 60: met)" in text and "33.3 frames/s (target >= 40: NOT met)" in text
    assert "55.0 frames/s (for information)" in text
    assert "standalone 50.0, corrector –" in text and "standalone 7 of 10, corrector 3 of 10, paper 15 of 20" in text
    assert "uncontended frames" in text and "the paper's configuration 290.0 MB" in text
    assert "(target < 300: met)" in text and "0.061 ms/frame median to a local receiver (target < 0.3: met)" in text
