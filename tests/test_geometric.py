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
