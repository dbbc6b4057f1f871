"""Orthogonal incremental ELM (eq. 1-4, 16-18)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.special import expit
from sklearn.utils.estimator_checks import parametrize_with_checks

from sparsenav.errors import DataError, ModelFileError, UsageError
from sparsenav.models.elm import OrthogonalIncrementalELM

#: the paper's construction without the ridge read-out: eq. 17 output weights on all kept nodes
EQ17 = {"alpha": 0.0, "n_nodes": None}


def _smooth(n, seed):
    rng = np.random.default_rng(seed)
    X = rng.uniform(-2, 2, (n, 2))
    Y = np.c_[np.sin(X[:, 0]) * np.cos(X[:, 1]), 0.25 * X[:, 0] ** 2 - 0.5 * X[:, 1]]
    return X, Y


def test_fits_smooth_function_to_small_error():
    X, Y = _smooth(400, 0)
    Xt, Yt = _smooth(400, 1)
    m = OrthogonalIncrementalELM(max_hidden=300, e0=0.0, **EQ17).fit(X, Y)
    assert m.n_hidden_ > 20
    rmse_train = np.sqrt(((m.predict(X) - Y) ** 2).mean())
    rmse_test = np.sqrt(((m.predict(Xt) - Yt) ** 2).mean())
    assert rmse_train < 1e-3 and rmse_test < 1e-2, (rmse_train, rmse_test)


def test_stops_at_e0_and_residual_non_increasing():
    X, Y = _smooth(300, 2)
    m = OrthogonalIncrementalELM(max_hidden=500, e0=1e-2, **EQ17).fit(X, Y)
    r = m.residual_norms_
    assert r.shape == (m.n_hidden_ + 1,)
    assert r[0] == pytest.approx(1.0)  # RMS of the standardised targets
    assert np.all(np.diff(r) <= 1e-12)
    assert r[-1] <= 1e-2 < r[-2]  # stopped at the first node that reached E0
    assert m.n_candidates_ < 500


def test_residual_norms_match_eq18_and_prefix_least_squares():
    """Residual after k nodes equals the least-squares residual of the first k raw hidden columns."""
    X, Y = _smooth(120, 3)
    m = OrthogonalIncrementalELM(max_hidden=40, e0=0.0, eps=1e-8, **EQ17).fit(X, Y)
    H = m.hidden_outputs(X)
    Ys = (Y - m.y_mean_) / m.y_scale_
    for k in (1, 5, 17, m.n_hidden_):
        beta, *_ = np.linalg.lstsq(H[:, :k], Ys, rcond=None)
        res = np.linalg.norm(Ys - H[:, :k] @ beta) / np.sqrt(Ys.size)
        assert res == pytest.approx(m.residual_norms_[k], rel=1e-6, abs=1e-10)


def test_all_nodes_kept_equals_least_squares_on_same_hidden_layer():
    X, Y = _smooth(200, 4)
    m = OrthogonalIncrementalELM(max_hidden=60, e0=0.0, eps=1e-10, **EQ17).fit(X, Y)
    assert m.n_hidden_ == 60 and m.n_dropped_ == 0
    # rebuild the hidden layer independently from the stored weights (eq. 2)
    Xs = (X - m.x_mean_) / m.x_scale_
    H = expit(Xs @ m.hidden_weights_ + m.hidden_biases_)
    Ys = (Y - m.y_mean_) / m.y_scale_
    beta, *_ = np.linalg.lstsq(H, Ys, rcond=None)
    np.testing.assert_allclose(m.output_weights_, beta, rtol=1e-5, atol=1e-6 * np.abs(beta).max())
    np.testing.assert_allclose(m.predict(X), H @ beta * m.y_scale_ + m.y_mean_, atol=1e-9)


def test_equivalent_weights_reproduce_training_outputs():
    """Y - residual of eq. 18 (the training-time output Q C) equals H beta_eq."""
    X, Y = _smooth(150, 5)
    m = OrthogonalIncrementalELM(max_hidden=80, e0=0.0, **EQ17).fit(X, Y)
    H = m.hidden_outputs(X)
    R, C = m.triangular_, m.orthogonal_weights_
    Q = H @ np.linalg.inv(R)  # orthonormal basis of eq. 16
    np.testing.assert_allclose(Q.T @ Q, np.eye(m.n_hidden_), atol=1e-6)
    np.testing.assert_allclose(H @ m.output_weights_, Q @ C, atol=1e-8)
    ys = (Y - m.y_mean_) / m.y_scale_
    assert np.sqrt(((ys - H @ m.output_weights_) ** 2).mean()) == pytest.approx(m.residual_norms_[-1], rel=1e-6, abs=1e-12)


def test_redundant_nodes_are_dropped():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(30, 4))
    Y = rng.normal(size=(30, 3))
    m = OrthogonalIncrementalELM(max_hidden=100, e0=0.0, **EQ17).fit(X, Y)
    assert m.n_hidden_ == 30  # rank of H is at most n
    assert m.residual_norms_[-1] < 1e-8  # interpolation


def test_prefix_prediction_and_holdout_curve():
    X, Y = _smooth(300, 6)
    Xv, Yv = _smooth(100, 7)
    m = OrthogonalIncrementalELM(max_hidden=50, e0=0.0, **EQ17).fit(X, Y)
    curve = m.holdout_curve(Xv, Yv)
    per = m.holdout_curve(Xv, Yv, per_output=True)
    assert curve.shape == (m.n_hidden_ + 1,) and per.shape == (m.n_hidden_ + 1, 2)
    for k in (0, 1, 10, m.n_hidden_):
        p = m.predict(Xv, n_nodes=k)
        np.testing.assert_allclose(per[k], ((p - Yv) ** 2).mean(axis=0), rtol=1e-8, atol=1e-14)
        ref = (((p - Yv) / m.y_scale_) ** 2).mean()
        assert curve[k] == pytest.approx(ref, rel=1e-8)
        small = m.truncate(k)
        np.testing.assert_allclose(small.predict(Xv), p, atol=1e-10)
    assert curve[0] > 10 * curve[-1]
    with pytest.raises(UsageError):
        m.predict(Xv, n_nodes=m.n_hidden_ + 1)


def test_prefix_predictions_in_one_pass_equal_predict():
    X, Y = _smooth(200, 6)
    Xv, _ = _smooth(40, 7)
    m = OrthogonalIncrementalELM(max_hidden=40, e0=0.0, **EQ17).fit(X, Y)
    ks = [0, 3, 17, m.n_hidden_]
    got = m.predict_prefixes(Xv, {k: m.equivalent_weights(k) for k in ks})
    assert sorted(got) == sorted(ks)
    for k in ks:
        np.testing.assert_allclose(got[k], m.predict(Xv, n_nodes=k), rtol=1e-12, atol=1e-12)
    assert m.predict_prefixes(Xv, {}) == {}
    with pytest.raises(UsageError):
        m.predict_prefixes(Xv, {5: m.equivalent_weights(4)})


def test_seeded_determinism_and_seed_matters():
    X, Y = _smooth(100, 8)
    a = OrthogonalIncrementalELM(max_hidden=30, random_state=3).fit(X, Y)
    b = OrthogonalIncrementalELM(max_hidden=30, random_state=3).fit(X, Y)
    c = OrthogonalIncrementalELM(max_hidden=30, random_state=4).fit(X, Y)
    np.testing.assert_array_equal(a.predict(X), b.predict(X))
    np.testing.assert_array_equal(a.residual_norms_, b.residual_norms_)
    assert not np.allclose(a.hidden_weights_, c.hidden_weights_)


@pytest.mark.parametrize("activation", ["sigmoid", "tanh", "sin", "gaussian"])
def test_activations_and_one_dimensional_target(activation):
    X, Y = _smooth(200, 9)
    m = OrthogonalIncrementalELM(max_hidden=100, activation=activation).fit(X, Y[:, 0])
    p = m.predict(X)
    assert p.shape == (200,)
    assert np.sqrt(((p - Y[:, 0]) ** 2).mean()) < 0.05


def test_high_dimensional_sparse_inputs_not_saturated():
    rng = np.random.default_rng(1)
    X = rng.random((200, 5000)).astype(np.float32)
    X[X < 0.95] = 0.0  # sparse, non-negative like OMP codes after ReLU
    X[:, :100] = 0.0  # constant columns get no weight
    Y = X[:, 100:200].sum(axis=1, keepdims=True) + 0.1 * rng.normal(size=(200, 1))
    m = OrthogonalIncrementalELM(max_hidden=50, e0=0.0, **EQ17).fit(X, Y)
    assert np.all(m.hidden_weights_[:100] == 0)
    pre = ((X - m.x_mean_) / m.x_scale_) @ m.hidden_weights_ + m.hidden_biases_
    assert 0.5 < pre.std() < 2.5
    X2 = X.copy()
    X2[:, :100] = 5.0  # a column constant in training cannot act at prediction time
    np.testing.assert_allclose(m.predict(X2), m.predict(X))


def test_bad_input_and_parameters():
    X, Y = _smooth(50, 0)
    with pytest.raises(DataError):
        OrthogonalIncrementalELM().fit(X[:40], Y)
    Xn = X.copy()
    Xn[3, 1] = np.nan
    with pytest.raises(DataError):
        OrthogonalIncrementalELM().fit(Xn, Y)
    with pytest.raises(UsageError):
        OrthogonalIncrementalELM(activation="relu").fit(X, Y)
    with pytest.raises(UsageError):
        OrthogonalIncrementalELM(max_hidden=0).fit(X, Y)
    m = OrthogonalIncrementalELM(max_hidden=10).fit(X, Y)
    with pytest.raises(DataError):
        m.predict(X[:, :1])
    # one clean row skips scikit-learn's validation; bad rows still get its error
    row = X[:1].copy()
    np.testing.assert_allclose(m.predict(row), m.predict(X)[:1], rtol=1e-12)  # BLAS: 1 row vs 50
    for bad in (np.nan, np.inf):
        row[0, 1] = bad
        with pytest.raises(DataError):
            m.predict(row)
    with pytest.raises(DataError):
        m.predict(X[:0])


def test_store_and_load_roundtrip():
    X, Y = _smooth(100, 1)
    m = OrthogonalIncrementalELM(max_hidden=40).fit(X, Y)
    arrays, meta = m.to_arrays(), m.metadata()
    import json

    meta = json.loads(json.dumps(meta))
    m2 = OrthogonalIncrementalELM.from_arrays(arrays, meta)
    np.testing.assert_array_equal(m2.predict(X), m.predict(X))
    np.testing.assert_array_equal(m2.n_nodes_, m.n_nodes_)
    np.testing.assert_array_equal(m2.alpha_, m.alpha_)
    bad = dict(arrays)
    bad["triangular"] = bad["triangular"][:-1]
    with pytest.raises(ModelFileError):
        OrthogonalIncrementalELM.from_arrays(bad, meta)
    with pytest.raises(ModelFileError):
        OrthogonalIncrementalELM.from_arrays(arrays, {**meta, "estimator": "Other"})


@parametrize_with_checks(
    [OrthogonalIncrementalELM(max_hidden=30)],
    expected_failed_checks=lambda est: {
        "check_sample_weight_equivalence_on_dense_data":
            "the default validation cuts the rows into contiguous blocks, so duplicated rows move the folds "
            "(with fixed alpha and n_nodes weights equal duplicates: test_sample_weight_equals_duplicated_rows)",
    },
)
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_clean_rows_skip_sklearn_validation():
    # per-frame inference: a clean float row must not go through validate_data (its cost is
    # the size of the ELM itself); anything else must
    from unittest import mock

    import sparsenav.models._common as common
    from sparsenav.models.infoextreme import BoostedInformationExtremeClassifier

    X, Y = _smooth(80, 3)
    elm = OrthogonalIncrementalELM(max_hidden=8).fit(X, Y)
    clf = BoostedInformationExtremeClassifier(n_estimators=3).fit(X, (X[:, 0] > np.median(X[:, 0])).astype(int))
    with mock.patch.object(common, "validate_data", side_effect=AssertionError("validate_data called")):
        for dt in (np.float32, np.float64):
            elm.predict(X[:1].astype(dt))
            clf.predict_proba(X[:2].astype(dt))
        with pytest.raises(AssertionError):
            elm.predict(X[:1].tolist())  # a list is not a clean ndarray


@pytest.mark.slow
def test_default_read_out_generalises_on_friedman1():
    """The issue's case: eq. 17 alone interpolates (R^2 = -102); the defaults must generalise."""
    from sklearn.datasets import make_friedman1
    from sklearn.metrics import r2_score

    X, y = make_friedman1(n_samples=1500, noise=0.1, random_state=3)
    Y = np.c_[y, np.sin(3 * X[:, 0])]
    m = OrthogonalIncrementalELM(random_state=0).fit(X[:1000], Y[:1000])
    assert r2_score(Y[1000:], m.predict(X[1000:])) >= 0.85
    plain = OrthogonalIncrementalELM(random_state=0, **EQ17).fit(X[:1000], Y[:1000])
    assert r2_score(Y[1000:], plain.predict(X[1000:])) < 0.5  # what the penalty is for


def test_ridge_weights_equal_the_closed_form_on_the_hidden_layer():
    X, Y = _smooth(150, 11)
    for alpha in (1e-4, 0.1):
        m = OrthogonalIncrementalELM(max_hidden=60, e0=0.0, alpha=alpha, n_nodes=None).fit(X, Y)
        H = m.hidden_outputs(X)
        Ys = (Y - m.y_mean_) / m.y_scale_
        n, k = H.shape
        beta = np.linalg.solve(H.T @ H + n * alpha * np.eye(k), H.T @ Ys)
        np.testing.assert_allclose(m.output_weights_, beta, rtol=1e-6, atol=1e-8)
        np.testing.assert_allclose(m.alpha_, alpha)
        # a prefix: the same closed form on its first columns
        beta10 = np.linalg.solve(H[:, :10].T @ H[:, :10] + n * alpha * np.eye(10), H[:, :10].T @ Ys)
        np.testing.assert_allclose(m.predict(X, n_nodes=10), H[:, :10] @ beta10 * m.y_scale_ + m.y_mean_, atol=1e-8)


def test_auto_choices_per_output_by_validation():
    """A pure-noise output takes the training mean (0 nodes) or a heavy penalty; a smooth one many nodes."""
    rng = np.random.default_rng(5)
    X, Y = _smooth(400, 12)
    Y = np.c_[Y[:, 0], rng.normal(size=400)]
    m = OrthogonalIncrementalELM(max_hidden=200).fit(X, Y)
    assert m.validation_["n_folds"] == 5
    mse = np.asarray(m.validation_["mse"])
    assert mse.shape == (len(m.validation_["node_grid"]), len(m.validation_["alpha_grid"]), 2)
    assert m.n_nodes_[0] >= 20
    noise_pred = m.predict(X)[:, 1]
    assert np.std(noise_pred) < 0.3 * np.std(Y[:, 1])  # it did not fit the noise
    # a chosen pair is the grid's best for its output
    for j in range(2):
        i, a = np.unravel_index(np.argmin(mse[:, :, j]), mse.shape[:2])
        assert m.alpha_[j] == m.validation_["alpha_grid"][a]


def test_groups_leave_one_group_out():
    from sparsenav.models.validation import validation_folds

    g = np.repeat([7, 3, 9], [40, 25, 35])
    folds = validation_folds(len(g), g)
    assert len(folds) == 3
    for tr, va in folds:
        assert len(set(g[va])) == 1 and set(g[va]).isdisjoint(set(g[tr]))
        assert len(tr) + len(va) == len(g)
    one = validation_folds(50, np.zeros(50), cv=5)  # one group: contiguous blocks
    assert len(one) == 5
    for _tr, va in one:
        assert np.all(np.diff(va) == 1)  # a block of consecutive rows
    X, Y = _smooth(100, 13)
    m = OrthogonalIncrementalELM(max_hidden=40).fit(X, Y, groups=np.repeat([0, 1, 2, 3], 25))
    assert m.validation_["n_folds"] == 4


def test_sample_weight_equals_duplicated_rows():
    X, Y = _smooth(80, 14)
    w = np.ones(80)
    w[::3] = 2.0
    Xd = np.concatenate([X, X[::3]])
    Yd = np.concatenate([Y, Y[::3]])
    for params in ({"alpha": 0.01, "n_nodes": 20}, EQ17):
        a = OrthogonalIncrementalELM(max_hidden=30, e0=0.0, eps=1e-10, **params).fit(X, Y, sample_weight=w)
        b = OrthogonalIncrementalELM(max_hidden=30, e0=0.0, eps=1e-10, **params).fit(Xd, Yd)
        np.testing.assert_allclose(a.predict(X), b.predict(X), rtol=1e-6, atol=1e-7)


def test_column_weights_switch_columns_off_and_scale_blocks():
    X, Y = _smooth(200, 15)
    rng = np.random.default_rng(0)
    Xn = np.c_[X, rng.normal(size=(200, 6))]  # six noise columns
    off = OrthogonalIncrementalELM(max_hidden=40, **EQ17).fit(Xn, Y, column_weights=[1, 1, 0, 0, 0, 0, 0, 0])
    assert np.all(off.hidden_weights_[2:] == 0)
    Xn2 = Xn.copy()
    Xn2[:, 2:] = rng.normal(size=(200, 6)) * 10  # switched-off columns cannot act
    np.testing.assert_allclose(off.predict(Xn2), off.predict(Xn), rtol=1e-12, atol=1e-12)
    # a weight scales the column's share of the pre-activation variance
    m = OrthogonalIncrementalELM(max_hidden=40, **EQ17).fit(Xn, Y, column_weights=[3, 3, 1, 1, 1, 1, 1, 1])
    Xs = (Xn - m.x_mean_) / m.x_scale_
    np.testing.assert_allclose(Xs.std(axis=0), [3, 3, 1, 1, 1, 1, 1, 1], rtol=1e-9)
