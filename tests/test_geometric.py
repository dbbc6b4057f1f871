"""The corrector's geometric input g (sparsenav.training.geometric): scaling, the hold rule, outliers."""

import math

import numpy as np
import pytest

from sparsenav.errors import DataError
from sparsenav.training.geometric import fill_geometric, geometric_ok, max_yaw_rad

NAN = np.nan

#: unit motions: good, not finite, good with a turn, no translation, a big rotation, good
G = np.array([
    [0.0, 1.0, 0.0],
    [NAN, 1.0, 0.0],
    [0.6, 0.8, 0.1],
    [0.0, 0.0, 0.05],
    [0.0, 1.0, 0.5],
    [-0.6, 0.8, -0.02],
])


def test_usable_rows():
    assert geometric_ok(G, None).tolist() == [True, False, True, False, True, True]
    assert geometric_ok(G, 0.2).tolist() == [True, False, True, False, False, True]
    inf = np.array([[0.0, np.inf, 0.0], [0.0, 1.0, np.inf], [1e-13, 0.0, 0.0]])
    assert geometric_ok(inf, None).tolist() == [False, False, False]


def test_translation_is_scaled_by_the_speed_yaw_is_not_and_bad_rows_hold_the_last_g():
    out = fill_geometric(G, speed=2.0)
    expected = np.array([
        [0.0, 2.0, 0.0],
        [0.0, 2.0, 0.0],  # not finite: the previous g
        [1.2, 1.6, 0.1],
        [1.2, 1.6, 0.1],  # no translation: held
        [0.0, 2.0, 0.5],  # no yaw limit: a big rotation is used
        [-1.2, 1.6, -0.02],
    ])
    np.testing.assert_allclose(out, expected, rtol=0, atol=1e-15)


def test_rotation_outliers_are_held_with_a_yaw_limit():
    out = fill_geometric(G, speed=2.0, max_yaw=max_yaw_rad(10.0))  # 0.1745 rad: 0.5 is an outlier, 0.1 is not
    np.testing.assert_allclose(out[4], [1.2, 1.6, 0.1], atol=1e-15)
    np.testing.assert_allclose(out[5], [-1.2, 1.6, -0.02], atol=1e-15)


def test_before_the_first_usable_row_g_is_straight_ahead_or_the_given_previous_one():
    g = np.array([[NAN, NAN, NAN], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    np.testing.assert_array_equal(fill_geometric(g, speed=0.7)[:2], [[0.0, 0.7, 0.0]] * 2)
    prev = np.array([0.1, 0.5, -0.01])
    np.testing.assert_array_equal(fill_geometric(g, speed=0.7, prev=prev)[:2], [prev, prev])
    np.testing.assert_array_equal(fill_geometric(g, speed=0.7, prev=prev)[2], [0.0, 0.7, 0.0])
    assert fill_geometric(np.zeros((0, 3)), speed=1.0).shape == (0, 3)


def test_the_input_is_not_modified():
    g = G.copy()
    fill_geometric(g, speed=3.0, max_yaw=0.2)
    np.testing.assert_array_equal(g, G)


@pytest.mark.parametrize("shape", [(4,), (4, 2), (2, 3, 1)])
def test_shape_errors(shape):
    with pytest.raises(DataError, match=r"must be an \(N, 3\) array"):
        fill_geometric(np.zeros(shape), speed=1.0)


def test_max_yaw_rad():
    assert max_yaw_rad(None) is None
    assert max_yaw_rad(180.0) == pytest.approx(math.pi)


def test_the_ground_prior_holds_weak_and_lost_translations_and_takes_the_yaw_it_can():
    """``NavigationModel.ground_input``: a frame not measured holds the previous g with the heading's yaw (the
    autopilot's) or else the flow's; with ``hold_weak`` (the prior outside the read-out's domain) a weak fit
    (confidence below ``training.prior_min_confidence``) holds the translation and keeps its own yaw unless
    the heading is given; standstill is zero motion."""
    from types import SimpleNamespace

    from sparsenav.config import load_config
    from sparsenav.training.model import NavigationModel

    t = np.array([[NAN] * 3, [0.0, 0.0, 0.30], [0.01, 0.0, 0.40], [NAN] * 3, [0.0, 0.0, 0.50], [0.0, 0.0, 0.0]])
    rot = np.array([[0.0] * 3, [0.0, 0.01, 0.0], [0.0, 0.02, 0.0], [0.0] * 3, [0.0, -0.03, 0.0], [0.0] * 3])
    track = SimpleNamespace(t_over_h=t, rotation=rot, normal=np.tile([0.0, 1.0, 0.0], (6, 1)),
                            standstill=np.array([False, False, False, False, False, True]),
                            confidence=np.array([0.0, 0.9, 0.1, 0.0, 0.8, 0.9]))

    def model(thr):
        m = NavigationModel(load_config(None, [f"training.prior_min_confidence={thr}"]))
        m.mean_motion_h_ = np.array([0.0, 0.2, 0.0])
        return m

    ref = model(0.0).ground_input(track)
    assert ref[0].tolist() == [0.0, 0.2, 0.0] and np.all(ref[5] == 0.0)  # before any estimate; standstill
    np.testing.assert_allclose(ref[3], ref[2])  # not measured, no fallback: the previous g whole
    np.testing.assert_allclose(model(0.25).ground_input(track), ref)  # without hold_weak the weak fit counts
    out = model(0.25).ground_input(track, hold_weak=True)
    np.testing.assert_allclose(out[2, :2], ref[1, :2])  # weak: the translation of the last good fit
    assert out[2, 2] == ref[2, 2] != ref[1, 2]  # ... and its own yaw
    np.testing.assert_allclose(out[[1, 4, 5]], ref[[1, 4, 5]])
    fb = np.array([9.0, 9.0, 9.0, 0.07, 9.0, 9.0])
    hd = np.array([NAN, 1.0, 0.05, NAN, 2.0, 3.0])
    np.testing.assert_allclose(model(0.25).ground_input(track, yaw_fallback=fb, hold_weak=True)[3], [*ref[1, :2], 0.07])
    both = model(0.25).ground_input(track, yaw_fallback=fb, heading=hd, hold_weak=True)
    assert both[2, 2] == 0.05 and both[3, 2] == 0.07 and both[1, 2] == ref[1, 2] and both[4, 2] == ref[4, 2]
    assert np.all(both[5] == 0.0)
