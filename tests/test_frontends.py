"""The model's front-ends (sparsenav.training.frontends): stacked flows, block weights, classifier
columns, the motion track and its memo."""

import types

import numpy as np
import pytest

from sparsenav.errors import DataError, UsageError
from sparsenav.training.frontends import (
    YAW_FEATURES,
    block_weights,
    classifier_columns,
    clear_track_memo,
    motion_track,
    require_motion,
    stacked_flows,
)


def test_stacked_flows_newest_first():
    F = (10.0 * np.arange(8)[:, None] + np.arange(2)[None, :])  # row i: [10 i, 10 i + 1]
    out = stacked_flows(F, np.array([3, 5, 7]), 3)
    assert out.dtype == np.float32 and out.shape == (3, 6)
    np.testing.assert_array_equal(out, [[30, 31, 20, 21, 10, 11],
                                        [50, 51, 40, 41, 30, 31],
                                        [70, 71, 60, 61, 50, 51]])
    np.testing.assert_array_equal(stacked_flows(F, np.array([1, 4]), 1), [[10, 11], [40, 41]])
    assert stacked_flows(F, np.zeros(0, int), 2).shape == (0, 4)


def test_stacked_flows_refuses_frames_without_enough_flows():
    F = np.zeros((6, 2))
    with pytest.raises(UsageError, match="fewer than 3 flows"):
        stacked_flows(F, np.array([2, 4]), 3)  # frame 2 has flows 2 and 1 only (row 0 has none)
    with pytest.raises(UsageError, match="At least one flow"):
        stacked_flows(F, np.array([3]), 0)


def test_block_weights_give_each_block_its_share_of_the_variance():
    w = block_weights([2, 3, 1], [0.5, 0.75, 0.0])
    np.testing.assert_allclose(w, [0.5, 0.5, 0.5, 0.5, 0.5, 0.0])
    # after standardisation every column has variance 1; scaled, block b's columns sum to share_b
    sizes, shares = [4, 16], [0.25, 0.75]
    w = block_weights(sizes, shares)
    var = w ** 2
    assert var[:4].sum() == pytest.approx(0.25) and var[4:].sum() == pytest.approx(0.75)
    np.testing.assert_array_equal(block_weights([3], [-1.0]), [0.0, 0.0, 0.0])  # a negative share counts as 0
    assert block_weights([], []).shape == (0,)
    assert block_weights([0, 2], [1.0, 1.0]).tolist() == [np.sqrt(0.5)] * 2  # an empty block has no columns
    with pytest.raises(UsageError, match="one share per block"):
        block_weights([1, 2], [1.0])


def test_classifier_columns():
    names = ["a", "upper_wy", "b", "ground_yaw_median", "upper_yaw_median"]
    np.testing.assert_array_equal(classifier_columns(names, "all", 2), np.arange(10))
    # the yaw estimates, in YAW_FEATURES order, of each flow (flow d's columns are offset by d * F)
    assert [names[i] for i in classifier_columns(names, "yaw", 1)] == list(YAW_FEATURES)
    np.testing.assert_array_equal(classifier_columns(names, "yaw", 2), [1, 4, 3, 6, 9, 8])
    with pytest.raises(UsageError, match="geometric feature group"):
        classifier_columns(["a", "b"], "yaw", 1)


def test_require_motion():
    m = object()
    assert require_motion(types.SimpleNamespace(name="s", motion=m)) is m
    with pytest.raises(UsageError, match="^s07: this model reads motion features"):
        require_motion(types.SimpleNamespace(name="s07", motion=None))


@pytest.fixture(scope="module")
def prepared(tiny_config):
    from sparsenav.data.preprocess import prepare
    from sparsenav.data.synthetic import SyntheticFlight

    cfg = tiny_config(**{"motion.width": 96})
    return prepare(SyntheticFlight(length=6, seed=4), cfg.preprocess, progress=False, motion=cfg.motion), cfg


def test_motion_track_is_frame_aligned_and_memoised(prepared):
    prep, cfg = prepared
    clear_track_memo()
    t = motion_track(prep, cfg)
    n = len(prep.motion.images)
    assert t.features.shape[0] == n and t.features.dtype == np.float32 and t.ms.shape == (n,)
    assert np.all(np.isnan(t.features[0])) and np.all(np.isfinite(t.features[1:]))
    assert t.partner is None
    assert motion_track(prep, cfg) is t  # the memo
    clear_track_memo()
    again = motion_track(prep, cfg)
    assert again is not t
    np.testing.assert_array_equal(again.features, t.features)  # recomputed: the same flow features
    with_partner = motion_track(prep, cfg, with_partner=True)
    assert with_partner is not again and with_partner.partner is not None  # another key: the partner runs
    np.testing.assert_array_equal(with_partner.features, t.features)


def test_motion_track_of_a_copy_is_its_own(prepared):
    prep, cfg = prepared
    mirrored = motion_track(prep.mirrored(), cfg)
    assert not np.array_equal(mirrored.features[1:], motion_track(prep, cfg).features[1:])


def test_motion_track_needs_two_frames(prepared):
    prep, cfg = prepared
    with pytest.raises(DataError, match="at least 2 frames"):
        motion_track(prep.select(0, 1), cfg)
