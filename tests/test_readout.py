"""The displacement read-out (sparsenav.training.readout): the per-fold shrinkage caps, fit_readout
with and without the geometric input g."""

import types

import numpy as np
import pytest

from sparsenav.config.models import ELMConfig
from sparsenav.errors import UsageError
from sparsenav.training.readout import ReadOut, drift_shrinkage, fit_readout, new_elm, shrinkage, validation_error


def test_shrinkage_is_the_least_squares_value_capped_by_every_fold_optimum():
    # 4 rows, 2 folds (rows 0-1, rows 2-3), 4 outputs
    c = np.array([[1.0, 2.0, 0.0, 1.0],
                  [1.0, 0.0, 0.0, 1.0],
                  [1.0, 1.0, 1.0, 1.0],
                  [1.0, 1.0, 1.0, 1.0]])
    r = np.array([[1.0, -1.0, 5.0, 0.4],
                  [1.0, 0.0, 5.0, 0.4],
                  [0.5, 1.0, 3.0, 0.6],
                  [0.5, 1.0, 3.0, 0.6]])
    folds = [np.array([0, 1]), np.array([2, 3])]
    s = shrinkage(c, r, folds)
    # output 0: least squares B/D = 3/4, fold optima 1 and 0.5 -> 0.5
    # output 1: fold 0 has B_f = -2 (the correction points the wrong way) -> 0
    # output 2: fold 0 has no correction (D_f = 0: no cap), fold 1's optimum 3, B/D = 6/2 -> clipped to 1
    # output 3: B/D = 2/4, fold optima 0.4 and 0.6 -> 0.4
    np.testing.assert_allclose(s, [0.5, 0.0, 1.0, 0.4])
    for ix in folds:  # no fold is worse than g alone
        assert np.all(((r[ix] - s * c[ix]) ** 2).sum(axis=0) <= (r[ix] ** 2).sum(axis=0) + 1e-12)


def test_shrinkage_of_no_correction_is_zero():
    s = shrinkage(np.zeros((4, 2)), np.ones((4, 2)), [np.arange(2), np.arange(2, 4)])
    np.testing.assert_array_equal(s, [0.0, 0.0])


def test_validation_error_is_the_mean_of_each_outputs_best_cell():
    mse = np.array([[[0.9, 0.5], [0.4, 0.8]], [[0.3, 0.7], [0.6, 0.2]]])  # (nodes, alphas, outputs)
    elm = types.SimpleNamespace(validation_={"mse": mse.tolist()})
    assert validation_error(elm) == pytest.approx((0.3 + 0.2) / 2)
    assert validation_error(types.SimpleNamespace(validation_=None)) is None
    assert validation_error(object()) is None


def test_new_elm_takes_the_config_and_the_overrides():
    cfg = ELMConfig(max_hidden=17, direct_link=True, cv=3, random_state=5)
    p = new_elm(cfg, alpha=0.25).get_params()
    assert (p["max_hidden"], p["direct_link"], p["cv"], p["random_state"], p["alpha"]) == (17, True, 3, 5, 0.25)
    assert p["n_nodes"] == cfg.n_nodes and p["activation"] == cfg.activation and p["e0"] == cfg.e0


def _data(n=90, seed=0):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-1, 1, (n, 3))
    f = np.c_[0.5 * X[:, 0], np.sin(2 * X[:, 1]), 0.2 * X[:, 2] ** 2]
    return X, f, np.repeat(np.arange(3), n // 3)


def test_fit_readout_without_g_is_the_validated_elm():
    X, Y, groups = _data()
    cfg = ELMConfig(max_hidden=30)
    ro = fit_readout(X, Y, groups, cfg)
    assert ro.shrink is None and ro.info["n_folds"] == 3
    assert ro.info["n_hidden"] == ro.elm.n_hidden_ and len(ro.info["nodes_per_output"]) == 3
    assert ro.info["validation_mse_std"] == pytest.approx(validation_error(ro.elm))
    np.testing.assert_array_equal(ro.predict(X), ro.elm.predict(X))
    ref = new_elm(cfg).fit(X, Y, groups=groups)  # the same ELM as fitting it directly
    np.testing.assert_array_equal(ro.elm.predict(X), ref.predict(X))


def test_fit_readout_with_g_learns_the_correction_and_never_worsens_a_fold():
    X, f, groups = _data(seed=1)
    g = np.random.default_rng(2).normal(0, 0.05, f.shape) + np.array([0.0, 1.0, 0.0])
    Y = g + f  # the partner's motion plus a learnable correction
    ro = fit_readout(X, Y, groups, ELMConfig(max_hidden=30), g=g)
    assert ro.shrink.shape == (3,) and np.all((ro.shrink >= 0) & (ro.shrink <= 1))
    assert ro.shrink[0] > 0.8 and ro.shrink[1] > 0.8  # a real correction is kept
    assert len(ro.info["fold_mse_geometric"]) == 3
    for mg, mc in zip(ro.info["fold_mse_geometric"], ro.info["fold_mse_corrected"]):
        assert mc <= mg + 1e-12
    assert ro.oof_.shape == Y.shape
    np.testing.assert_allclose(ro.predict(X, g), g + ro.shrink * ro.elm.predict(X))
    with pytest.raises(UsageError, match="needs the geometric motion g"):
        ro.predict(X)


def test_fit_readout_with_too_few_samples_does_not_apply_a_correction():
    X, f, _ = _data(n=3)
    ro = fit_readout(X, f + 1.0, np.zeros(3, int), ELMConfig(max_hidden=5, alpha=0.0, n_nodes=None, cv=2),
                     g=np.ones((3, 3)))
    np.testing.assert_array_equal(ro.shrink, [0.0, 0.0, 0.0])
    assert "not applied" in ro.info["shrink_note"]
    np.testing.assert_array_equal(ro.predict(X, np.ones((3, 3))), np.ones((3, 3)))


def test_drift_shrinkage_leaves_a_read_out_without_out_of_fold_corrections_alone():
    ro = ReadOut(elm=None, shrink=np.array([0.5, 0.5, 0.5]))
    drift_shrinkage(ro, ts=None, G=np.zeros((0, 3)))
    np.testing.assert_array_equal(ro.shrink, [0.5, 0.5, 0.5])
    assert ro.info == {}


def _two_sequences(tiny_config, prepared_sequence):
    from sparsenav.training.samples import assemble

    cfg = tiny_config(**{"augment.mirror": False, "augment.skip": [], "labels.lookahead": 4})
    return assemble([prepared_sequence("a", 40, speed=1.0, yaw=0.04), prepared_sequence("b", 40, speed=0.8, yaw=-0.03, seed=1)], cfg)


def test_drift_shrinkage_vetoes_a_correction_that_makes_the_drift_worse(tiny_config, prepared_sequence):
    ts = _two_sequences(tiny_config, prepared_sequence)
    G = ts.targets.copy()  # a perfect partner: any correction can only add drift
    ro = ReadOut(elm=None, shrink=np.array([1.0, 1.0, 1.0]))
    ro.oof_ = np.random.default_rng(0).normal(0, 0.05, G.shape)
    drift_shrinkage(ro, ts, G)
    np.testing.assert_array_equal(ro.shrink, [0.0, 0.0, 0.0])
    assert len(ro.info["fold_drift_geometric"]) == 2  # one fold per training sequence
    assert ro.info["fold_drift_corrected"] == ro.info["fold_drift_geometric"]


def test_drift_shrinkage_keeps_a_correction_that_removes_the_drift(tiny_config, prepared_sequence):
    ts = _two_sequences(tiny_config, prepared_sequence)
    G = ts.targets + np.array([0.02, -0.1, 0.01])  # a biased partner
    ro = ReadOut(elm=None, shrink=np.array([1.0, 1.0, 1.0]))
    ro.oof_ = ts.targets - G  # the exact correction
    drift_shrinkage(ro, ts, G)
    np.testing.assert_array_equal(ro.shrink, [1.0, 1.0, 1.0])
    for (t, r), (t0, r0) in zip(ro.info["fold_drift_corrected"], ro.info["fold_drift_geometric"]):
        assert t < t0 and r < r0


def test_drift_shrinkage_judges_the_yaw_first_and_keeps_a_good_translation(tiny_config, prepared_sequence):
    ts = _two_sequences(tiny_config, prepared_sequence)
    G = ts.targets + np.array([0.02, -0.1, 0.0])  # the partner's translation is biased, its yaw exact
    ro = ReadOut(elm=None, shrink=np.array([1.0, 1.0, 1.0]))
    ro.oof_ = ts.targets - G  # the exact translation correction ...
    ro.oof_[:, 2] = np.random.default_rng(1).normal(0, 0.02, ts.n)  # ... and a yaw correction that is noise
    drift_shrinkage(ro, ts, G)
    np.testing.assert_array_equal(ro.shrink, [1.0, 1.0, 0.0])


def test_the_drift_folds_are_the_recorded_frames_and_their_mirror_images_not_the_skipped_copies(tiny_config,
                                                                                                 prepared_sequence):
    """``_drift_folds`` (``DRIFT_COPIES``): with mirroring and frame skipping on, the validation measures the drift of
    each training sequence's original frames and of their mirror image (its ground truth the mirrored one: the
    turns the other way), and not of the frame-skipped copies; each fold's rows are those of its copy."""
    from sparsenav.training.readout import DRIFT_COPIES, _drift_folds
    from sparsenav.training.samples import assemble

    assert DRIFT_COPIES == ("original", "mirror")
    cfg = tiny_config(**{"augment.mirror": True, "augment.skip": [2], "labels.lookahead": 4})
    ts = assemble([prepared_sequence("a", 40, speed=1.0, yaw=0.04), prepared_sequence("b", 40, speed=0.8, yaw=-0.03, seed=1)], cfg)
    kinds = sorted({c.kind for c in ts.copies})
    assert "skip2" in kinds and "mirror" in kinds
    folds = _drift_folds(ts)
    assert len(folds) == 4  # two sequences, each original and mirrored
    spans = [(sl.start, sl.stop, c.kind) for c, sl in zip(ts.copies, ts.slices())]
    seen = []
    for rows, gt, lens in folds:
        (kind,) = {k for a, b, k in spans if a <= rows[0] < b and rows[-1] < b}
        seen.append(kind)
        assert lens and np.allclose(gt[0], np.eye(4))
        turn = np.arctan2(gt[-1][0, 2], gt[-1][2, 2])  # the heading at the end: a sign per copy
        assert np.sign(turn) == np.sign(np.mean(ts.targets[rows, 2])), kind  # the rows are the copy's own motion
    assert sorted(seen) == ["mirror", "mirror", "original", "original"]


def test_the_gate_passes_what_agrees_and_outside_the_domain_the_prior_is_the_motion():
    """``gated_correction``: a correction beyond the translation limit (relative to g's speed) or the yaw
    limit is dropped; outside the domain (tilt, off-axis rate, heights) nothing passes. ``ReadOut.predict``
    with ``g_out``: outside the domain the motion is ``g_out`` (the prior with its own rule there)."""
    from sparsenav.training.readout import gated_correction, in_domain

    g = np.array([[0.0, 0.4, 0.0]] * 4)
    c = np.array([[0.0, 0.1, 0.005],   # within 0.5 x 0.4 and 0.01 rad: passes
                  [0.0, 0.3, 0.005],   # translation beyond: the translation is dropped, the yaw passes
                  [0.0, 0.1, 0.05],    # yaw beyond: dropped
                  [0.0, 0.1, 0.005]])  # out of the domain (too high): nothing
    gate = np.array([0.5, 0.01, 0.1, 0.05, 1.0, 2.0])
    tilt = np.zeros((4, 2))
    h = np.array([1.6, 1.6, 1.6, 3.0])
    out = gated_correction(c, g, gate, tilt, h)
    np.testing.assert_allclose(out, [[0.0, 0.1, 0.005], [0.0, 0.0, 0.005], [0.0, 0.1, 0.0], [0.0, 0.0, 0.0]])
    assert in_domain(gate, 4, tilt, h).tolist() == [True, True, True, False]
    assert in_domain(gate, 2, np.array([[0.2, 0.0], [0.0, 0.06]])).tolist() == [False, False]
    assert np.all(gated_correction(c, g, gate, np.array([[0.2, 0.0]] * 4), None) == 0.0)
    elm = types.SimpleNamespace(predict=lambda X: g + c)
    ro = ReadOut(elm=elm, shrink=np.ones(3), gate=gate)
    g_out = np.full((4, 3), 7.0)
    np.testing.assert_allclose(ro.predict(np.zeros((4, 1)), g, tilt, h), g + out)
    np.testing.assert_allclose(ro.predict(np.zeros((4, 1)), g, tilt, h, g_out), np.vstack([(g + out)[:3], g_out[3:]]))


def test_tied_gates_go_to_the_middle_of_the_tie_and_a_clear_winner_wins():
    """``widest_margin_gate``: the lowest score wins; gates scoring the same (no training frame between them)
    give the middle one, of two the looser; infinite scores never win, and with none finite the tightest."""
    from sparsenav.training.readout import widest_margin_gate

    grid = (0.005, 0.01, 0.02, 0.04)
    assert widest_margin_gate(grid, [0.9, 0.7, 0.8, 1.0]) == 0.01
    assert widest_margin_gate(grid, [0.9, 0.7, 0.7, 0.7]) == 0.02          # three tied: the middle
    assert widest_margin_gate(grid, [0.9, 0.9, 0.7, 0.7]) == 0.04          # two tied: the looser
    assert widest_margin_gate(grid, [0.7, 0.7 * (1 + 1e-12), 0.8, 0.9]) == 0.01  # equal to rounding
    assert widest_margin_gate(grid, [0.7, 0.7 + 1e-6, 0.8, 0.9]) == 0.005  # a real difference is not a tie
    assert widest_margin_gate(grid, [np.inf, np.inf, 0.8, np.inf]) == 0.02
    assert widest_margin_gate(grid, [np.inf] * 4) == 0.005
    with pytest.raises(ValueError):
        widest_margin_gate(grid, [0.1, 0.2])
