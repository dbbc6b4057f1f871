"""The flight table (``sparsenav.experiments.flights``): every flight and method written, the truth of a
tilted camera planar, the scale ratio, a second draw with shifted seeds, and the command's bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from sparsenav.cli import app
from sparsenav.data.preprocess import prepare
from sparsenav.data.synthetic import SyntheticFlight
from sparsenav.experiments.flights import (
    ATTITUDE_ERROR_CORRELATION,
    FLIGHTS,
    flight_rows_markdown,
    noisy_attitudes,
    run_flights,
    scale_ratio,
    shifted_flights,
)
from sparsenav.training.model import NavigationModel

SMALL = {"width": 160, "height": 120}


@pytest.fixture(scope="module")
def model(tiny_config):
    cfg = tiny_config(**{"motion.width": 160, "augment.skip": []})
    seq = SyntheticFlight(length=60, seed=3, **SMALL)
    return NavigationModel(cfg).fit([prepare(seq, cfg.preprocess, progress=False, motion=cfg.motion)], progress=False)


def test_scale_ratio_is_the_median_step_ratio():
    gt = np.array([[np.nan] * 3, [0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.001, 0.0]])
    est = np.array([[np.nan] * 3, [0.0, 1.5, 0.0], [0.0, 2.0, 0.0], [0.0, 9.0, 0.0]])
    assert scale_ratio(est, gt) == pytest.approx(1.25)  # the still frame (under 1 cm) does not count
    assert scale_ratio(est, np.zeros_like(gt)) is None


def test_shifted_flights_keep_the_kinds_and_change_the_seeds():
    val = shifted_flights(100)
    assert list(val) == list(FLIGHTS)
    for k, v in val.items():
        assert v["seed"] == FLIGHTS[k]["seed"] + 100
        assert {a: b for a, b in v.items() if a != "seed"} == {a: b for a, b in FLIGHTS[k].items() if a != "seed"}
    assert shifted_flights(0) == FLIGHTS


def test_run_flights_writes_every_flight_and_method(model, tmp_path):
    flights = {"street": {"length": 40, "seed": 41, "altitude": 3.0, **SMALL},
               "drone-tilt": {"length": 40, "seed": 42, "flight": "drone", "camera_tilt_deg": 20.0, **SMALL}}
    s = run_flights(model, tmp_path, flights=flights, progress=False)
    assert [f["flight"] for f in s["flights"]] == ["street", "drone-tilt"]
    for f in s["flights"]:
        methods = [r["method"] for r in f["rows"]]
        assert methods == ["model", "model_no_height", "flow_odometry_gt_scale", "floor"]
        for m in methods:
            met = json.loads((tmp_path / f["flight"] / m / "metrics.json").read_text())
            assert met["method"] == m
            assert len((tmp_path / f["flight"] / m / "poses_kitti.txt").read_text().splitlines()) == 40
        rows = {r["method"]: r for r in f["rows"]}
        assert rows["model"]["t_err_pct"] is not None and np.isfinite(rows["model"]["t_err_pct"])
        assert rows["floor"]["t_err_pct"] > rows["flow_odometry_gt_scale"]["t_err_pct"]
    # the street flight keeps 3 m: the model told its height reads metres, told the training camera's it does not
    street = {r["method"]: r for r in s["flights"][0]["rows"]}
    assert s["flights"][0]["height_range_m"] == [pytest.approx(3.0), pytest.approx(3.0)]
    assert abs(street["model"]["scale"] - 1.0) < abs(street["model_no_height"]["scale"] - 1.0)
    # the tilted drone's truth is its planar level-frame motion: the written truth has no vertical component
    gt = np.loadtxt(tmp_path / "drone-tilt" / "gt_poses_kitti.txt").reshape(-1, 3, 4)
    np.testing.assert_allclose(gt[:, 1, 3], 0.0, atol=1e-9)
    assert json.loads((tmp_path / "summary.json").read_text())["protocol"] == "flights"
    table = flight_rows_markdown(s)
    assert table.count("\n") == 2 + 2 * 4 and "| street | 3 | model |" in table


def test_flights_command_bad_input(tmp_path):
    r = CliRunner().invoke(app, ["flights", "--out", str(tmp_path / "o"), "--model", str(tmp_path / "none.npz")])
    assert r.exit_code != 0 and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["flights", "--out", str(tmp_path / "o"), "--seed-offset", "-1"])
    assert r.exit_code != 0 and "Traceback" not in r.output
    r = CliRunner().invoke(app, ["flights", "--out", str(tmp_path / "o"), "--attitude-noise", "-0.1"])
    assert r.exit_code != 0 and "Traceback" not in r.output


def test_noisy_attitudes_are_an_autopilots_bounded_error():
    """The error of each angle is a Gauss-Markov process: its frame-to-frame change has the given standard
    deviation (the gyro over one frame, to sampling error), the error itself that of the stationary process,
    sigma / sqrt(1 - a^2), bounded; seeded; no noise gives the attitudes back."""
    n = 20000
    att = np.zeros((n, 3))
    noisy = noisy_attitudes(att, 0.05, seed=4)
    e = np.degrees(noisy - att)
    a = ATTITUDE_ERROR_CORRELATION
    step = e[1:] - a * e[:-1]
    np.testing.assert_allclose(step.std(axis=0), 0.05, rtol=0.03)
    np.testing.assert_allclose(e.std(axis=0), 0.05 / np.sqrt(1 - a * a), rtol=0.2)
    assert np.array_equal(noisy, noisy_attitudes(att, 0.05, seed=4))
    assert not np.array_equal(noisy, noisy_attitudes(att, 0.05, seed=5))
    assert np.array_equal(noisy_attitudes(att[:10] + 1.0, 0.0, seed=4), att[:10] + 1.0)


def test_the_model_is_given_the_noisy_attitudes_and_the_truth_stays_exact(model, tmp_path):
    """With an attitude error the truth written is the same and the model's motion is not (it levels and rotates
    by what it is given); the summary says what it was given."""
    flights = {"drone": {"length": 30, "seed": 42, "flight": "drone", **SMALL}}
    exact = run_flights(model, tmp_path / "exact", flights=flights, progress=False)
    noisy = run_flights(model, tmp_path / "noisy", flights=flights, progress=False, attitude_noise_deg=0.5)
    assert (tmp_path / "exact" / "drone" / "gt_poses_kitti.txt").read_text() == (
        tmp_path / "noisy" / "drone" / "gt_poses_kitti.txt").read_text()
    pe = np.loadtxt(tmp_path / "exact" / "drone" / "model" / "poses_kitti.txt")
    pn = np.loadtxt(tmp_path / "noisy" / "drone" / "model" / "poses_kitti.txt")
    assert np.abs(pe - pn).max() > 1e-6
    assert exact["attitude_noise_deg"] == 0.0 and noisy["attitude_noise_deg"] == 0.5
    assert "autopilot's error" in noisy["notes"][0]
