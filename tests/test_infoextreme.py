"""Boosted information-extreme classifier (eq. 5, 13-15)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sklearn.datasets import make_blobs
from sklearn.utils.estimator_checks import parametrize_with_checks

from sparsenav.errors import DataError, ModelFileError, UsageError
from sparsenav.models.infoextreme import BoostedInformationExtremeClassifier, hamming, information_criterion, pack_bits


def test_criterion_eq15_maximum_at_zero_errors():
    for zeta in (1e-1, 1e-2, 1e-4):
        s = np.linspace(0.0, 1.0, 1001)
        e = information_criterion(s / 2, s / 2, zeta)
        assert e[0] == pytest.approx(1.0, abs=1e-12)  # normed: E(0, 0) = 1
        assert np.all(np.diff(e) < 0)  # strictly decreasing on the working area
        assert e[-1] == pytest.approx(0.0, abs=1e-12)  # α + β = 1: no information
        grid = np.linspace(0, 1, 51)
        a, b = np.meshgrid(grid, grid)
        assert information_criterion(a, b, zeta).max() == pytest.approx(1.0)
    # a hand-computed value: α = 0.1, β = 0.2, ζ = 0.01
    ref = 0.7 / (np.log2(2.01) - np.log2(0.01)) * np.log2((2 - 0.3 + 0.01) / (0.3 + 0.01))
    assert information_criterion(0.1, 0.2, 0.01) == pytest.approx(ref)


def test_hamming_on_packed_bits():
    rng = np.random.default_rng(0)
    a = rng.random((17, 131)) < 0.4
    b = rng.random((5, 131)) < 0.6
    ref = (a[:, None, :] != b[None, :, :]).sum(axis=2)
    np.testing.assert_array_equal(hamming(pack_bits(a), pack_bits(b)), ref)
    # whole 64-bit words, zero padded, at least one word; bit order of np.packbits
    for n_bits in (0, 1, 63, 64, 65, 128):
        x = rng.random((3, n_bits)) < 0.5
        p = pack_bits(x)
        assert p.dtype == np.uint64 and p.shape == (3, max(1, -(-n_bits // 64)))
        back = np.unpackbits(p.view(np.uint8), axis=1)
        assert np.array_equal(back[:, :n_bits], x) and not back[:, n_bits:].any()


def _blobs(n=400, seed=0):
    X, y = make_blobs(n, centers=5, n_features=8, cluster_std=1.0, random_state=seed)
    return X, y


def test_well_separated_blobs_accuracy_and_attributes():
    X, y = _blobs()
    clf = BoostedInformationExtremeClassifier().fit(X[::2], y[::2])
    acc = (clf.predict(X[1::2]) == y[1::2]).mean()
    assert acc >= 0.95
    z = len(clf.classes_)
    assert clf.criteria_.shape == clf.radii_.shape == (z,)
    assert clf.support_vectors_.shape == (z, clf.n_bits_) and set(np.unique(clf.support_vectors_)) <= {0, 1}
    assert clf.n_bits_ == clf.tree_sizes_.sum()
    assert clf.mean_criterion_ == pytest.approx(clf.criteria_.mean())
    assert 1 <= clf.n_estimators_ <= 10 and clf.criterion_history_.shape == (clf.n_estimators_,)
    assert clf.mean_criterion_ == pytest.approx(clf.criterion_history_[-1])
    assert np.all((clf.criteria_ >= 0) & (clf.criteria_ <= 1))
    # E_z* is eq. 15 at the chosen radius's error rates
    np.testing.assert_allclose(clf.criteria_, information_criterion(clf.false_positive_rates_, clf.false_negative_rates_, clf.zeta))


def test_memberships_eq5_and_argmax():
    X, y = _blobs(300, 1)
    clf = BoostedInformationExtremeClassifier(n_estimators=5).fit(X, y)
    mu = clf.memberships(X)
    assert mu.shape == (300, 5) and np.all(mu > 0) and np.all(mu <= 1)
    h = clf.distances(X)
    np.testing.assert_allclose(mu, np.exp(-h / np.maximum(clf.radii_, 1)))  # eq. 5
    # the distances are those of the codes to the support vectors
    codes = clf.encode(X)
    np.testing.assert_array_equal(h, (codes[:, None, :] != clf.support_vectors_[None]).sum(axis=2))
    p = clf.predict_proba(X)
    np.testing.assert_allclose(p.sum(axis=1), 1.0)
    np.testing.assert_allclose(p, mu / mu.sum(axis=1, keepdims=True))
    pred = clf.predict(X)
    np.testing.assert_array_equal(clf.classes_[mu.argmax(axis=1)], pred)
    np.testing.assert_array_equal(clf.classes_[p.argmax(axis=1)], pred)
    np.testing.assert_array_equal(clf.classes_[clf.decision_function(X).argmax(axis=1)], pred)


def test_support_vector_eq14_and_radius_rule():
    X, y = _blobs(200, 2)
    clf = BoostedInformationExtremeClassifier(n_estimators=3).fit(X, y)
    bits = clf.encode(X).astype(float)
    means = np.stack([bits[y == c].mean(axis=0) for c in clf.classes_])
    np.testing.assert_array_equal(clf.support_vectors_, (means > means.mean(axis=0)).astype(np.uint8))
    sv = clf.support_vectors_
    d_sv = (sv[:, None, :] != sv[None]).sum(axis=2) + np.eye(len(sv), dtype=int) * 10**6
    assert np.all(clf.radii_ <= np.maximum(d_sv.min(axis=1) - 1, 0))  # admissible concentric radii
    h = clf.distances(X)
    for z, c in enumerate(clf.classes_):
        own = h[y == c, z]
        assert clf.false_negative_rates_[z] == pytest.approx((own > clf.radii_[z]).mean())
        syn = np.sort(h[y != c, z], kind="stable")[: own.size]
        assert clf.false_positive_rates_[z] == pytest.approx((syn <= clf.radii_[z]).mean())


def test_decision_paths_equal_sklearn_decision_path():
    X, y = _blobs(150, 4)
    clf = BoostedInformationExtremeClassifier(n_estimators=1, max_depth=4, random_state=0)
    clf.fit(X, y)
    # refit the same tree as the first boosting round (same bootstrap and seed)
    from sklearn.tree import DecisionTreeClassifier

    rng = np.random.default_rng(0)
    idx = rng.choice(len(X), size=len(X), replace=True, p=np.full(len(X), 1 / len(X)))
    tree = DecisionTreeClassifier(criterion="entropy", max_depth=4, random_state=int(rng.integers(2**31 - 1)))
    tree.fit(X.astype(np.float32)[idx], np.unique(y, return_inverse=True)[1][idx])
    np.testing.assert_array_equal(clf.encode(X), tree.decision_path(X.astype(np.float32)).toarray())


def test_compiled_paths_of_all_trees_equal_the_numpy_walk():
    X, y = _blobs(200, 5)
    clf = BoostedInformationExtremeClassifier(n_estimators=6, max_depth=4, random_state=1).fit(X, y)
    assert len(clf._trees) > 1
    ref = np.concatenate([clf._tree_bits(X.astype(np.float32), t) for t in range(len(clf._trees))], axis=1)
    np.testing.assert_array_equal(clf.encode(X), ref)
    np.testing.assert_array_equal(clf.encode(X[3:4].astype(np.float64)), ref[3:4])


def test_few_samples_walk_the_trees_in_python_with_the_vectorised_walks_bits():
    """A stream's single sample takes the Python walk (``_WALK_PAIRS``): every sample alone, and samples whose
    features sit on a threshold (float32 against float64, as numpy compares them), give the batch's bits."""
    X, y = _blobs(200, 5)
    clf = BoostedInformationExtremeClassifier(n_estimators=6, max_depth=4, random_state=1).fit(X, y)
    feat, thr, left, _, _ = clf._flat_trees()
    inner = left >= 0
    on = np.repeat(X[:1], inner.sum(), axis=0).astype(np.float32)
    on[np.arange(len(on)), feat[inner]] = thr[inner]  # rounded to float32: just above or below, or on it
    Xall = np.concatenate([X.astype(np.float32), on])
    batch = clf.encode(Xall)
    assert len(Xall) * len(clf._trees) > 64  # the batch walks the arrays
    for i in range(len(Xall)):
        np.testing.assert_array_equal(clf.encode(Xall[i:i + 1]), batch[i:i + 1])


def test_boosting_beats_single_round_on_interleaved_classes():
    rng = np.random.default_rng(0)
    X = rng.uniform(0, 1, (800, 2))
    y = np.floor(X[:, 0] * 8).astype(int) % 2  # 8 interleaved stripes: a depth-2 tree cannot encode them
    tr, te = slice(0, 400), slice(400, None)
    one = BoostedInformationExtremeClassifier(n_estimators=1, max_depth=2).fit(X[tr], y[tr])
    many = BoostedInformationExtremeClassifier(n_estimators=20, max_depth=2, tol=0.0).fit(X[tr], y[tr])
    acc1 = (one.predict(X[te]) == y[te]).mean()
    acck = (many.predict(X[te]) == y[te]).mean()
    assert many.n_estimators_ == 20
    assert acck > acc1 + 0.1, (acc1, acck)
    assert many.mean_criterion_ > one.mean_criterion_


def test_stops_when_criterion_settles():
    X, y = _blobs(200, 5)
    clf = BoostedInformationExtremeClassifier(n_estimators=50, tol=1e-3).fit(X, y)
    assert clf.n_estimators_ < 50
    h = clf.criterion_history_
    assert abs(h[-1] - h[-2]) < 1e-3


def test_seeded_determinism_any_labels_and_absent_classes():
    X, y = _blobs(200, 6)
    labels = np.array([3, 7, -1, 12, 40])[y]  # any integers; class 0..4 of the turn model are absent
    a = BoostedInformationExtremeClassifier(random_state=1).fit(X, labels)
    b = BoostedInformationExtremeClassifier(random_state=1).fit(X, labels)
    np.testing.assert_array_equal(a.classes_, [-1, 3, 7, 12, 40])
    np.testing.assert_array_equal(a.predict(X), b.predict(X))
    np.testing.assert_array_equal(a.memberships(X), b.memberships(X))
    assert set(np.unique(a.predict(X))) <= set(a.classes_)


def test_single_class_and_ties():
    X, _ = _blobs(50, 7)
    clf = BoostedInformationExtremeClassifier().fit(X, np.full(50, 2))
    np.testing.assert_array_equal(clf.predict(X), 2)
    np.testing.assert_allclose(clf.predict_proba(X), 1.0)
    assert clf.criteria_[0] == pytest.approx(1.0)
    # identical inputs with different labels: every code ties, predictions stay defined
    Xt = np.zeros((20, 3))
    yt = np.r_[np.zeros(10, int), np.ones(10, int)]
    tied = BoostedInformationExtremeClassifier().fit(Xt, yt)
    np.testing.assert_array_equal(tied.predict(Xt), 0)  # ties go to the first class
    np.testing.assert_allclose(tied.predict_proba(Xt), 0.5)
    assert np.all(tied.criteria_ == 0)  # no admissible rule: no information


def test_bad_input_and_parameters():
    X, y = _blobs(60, 8)
    with pytest.raises(DataError):
        BoostedInformationExtremeClassifier().fit(X, y[:-1])
    with pytest.raises(DataError):
        BoostedInformationExtremeClassifier().fit(X, y + 0.5)  # continuous target
    with pytest.raises(UsageError):
        BoostedInformationExtremeClassifier(n_estimators=0).fit(X, y)
    clf = BoostedInformationExtremeClassifier().fit(X, y)
    with pytest.raises(DataError):
        clf.predict(X[:, :3])


def test_store_and_load_roundtrip():
    X, y = _blobs(200, 9)
    clf = BoostedInformationExtremeClassifier(n_estimators=4).fit(X, y)
    arrays, meta = clf.to_arrays(), json.loads(json.dumps(clf.metadata()))
    assert all(a.dtype != object for a in arrays.values())
    back = BoostedInformationExtremeClassifier.from_arrays(arrays, meta)
    np.testing.assert_array_equal(back.predict(X), clf.predict(X))
    np.testing.assert_array_equal(back.memberships(X), clf.memberships(X))
    assert back.mean_criterion_ == clf.mean_criterion_
    bad = dict(arrays)
    bad["tree_left"] = bad["tree_left"] + 1000
    with pytest.raises(ModelFileError):
        BoostedInformationExtremeClassifier.from_arrays(bad, meta)


@parametrize_with_checks([BoostedInformationExtremeClassifier(n_estimators=3)])
def test_sklearn_estimator_checks(estimator, check):
    check(estimator)


def test_refit_rules_on_training_features_reproduces_the_rules():
    from sklearn.datasets import make_blobs

    X, y = make_blobs(n_samples=150, centers=3, random_state=1)
    clf = BoostedInformationExtremeClassifier(n_estimators=5, random_state=0).fit(X, y)
    crit, radii = clf.criteria_.copy(), clf.radii_.copy()
    clf.refit_rules(X, y)
    np.testing.assert_allclose(clf.criteria_, crit)
    np.testing.assert_array_equal(clf.radii_, radii)
    # new (shifted) features give new rules with the trees kept
    clf.refit_rules(X + 3.0, y)
    assert clf.n_bits_ == len(clf.support_vectors_[0])
    with pytest.raises(ValueError):
        clf.refit_rules(X, np.full(len(y), 9))
