"""Batched OMP (sparsenav.features.omp) against planted codes and scikit-learn."""

import warnings

import numpy as np
import pytest
from sklearn.linear_model import orthogonal_mp_gram

from sparsenav.errors import UsageError
from sparsenav.features.omp import batch_omp_numpy, omp_encode, omp_macs_per_pixel


def _dict(rng, k, d):
    D = rng.normal(size=(k, d))
    return D / np.linalg.norm(D, axis=1, keepdims=True)


def _sk(G, C, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return orthogonal_mp_gram(G, C, **kw).T


@pytest.mark.parametrize("n", [1, 2, 3])
def test_recovers_planted_sparse_code(n):
    rng = np.random.default_rng(n)
    D = np.linalg.qr(rng.normal(size=(40, 40)))[0][:25]  # 25 orthonormal atoms in R^40
    codes = np.zeros((200, 25))
    for p in range(200):
        codes[p, rng.choice(25, n, replace=False)] = rng.uniform(0.5, 2.0, n) * rng.choice([-1, 1], n)
    X = codes @ D
    G = D @ D.T
    for got in (batch_omp_numpy(X @ D.T, G, n), omp_encode((X @ D.T).T, G, n).T):
        np.testing.assert_allclose(got, codes, atol=1e-10)


@pytest.mark.parametrize("n", [1, 2, 4])
def test_matches_sklearn_random(n):
    rng = np.random.default_rng(10 + n)
    D = _dict(rng, 21, 45)
    X = rng.normal(size=(45, 300))
    G, C = D @ D.T, D @ X
    ref = _sk(G, C, n_nonzero_coefs=n)
    np.testing.assert_allclose(batch_omp_numpy(C.T, G, n), ref, atol=1e-10)
    np.testing.assert_allclose(omp_encode(C, G, n).T, ref, atol=1e-10)


def test_matches_sklearn_with_tolerance():
    rng = np.random.default_rng(3)
    D = _dict(rng, 30, 20)
    X = rng.normal(size=(20, 200))
    G, C = D @ D.T, D @ X
    sq = (X ** 2).sum(0)
    tol = 0.4 * sq.mean()
    ref = _sk(G, C, tol=tol, norms_squared=sq)
    np.testing.assert_allclose(batch_omp_numpy(C.T, G, 30, tol=tol, sq_norms=sq), ref, atol=1e-9)
    np.testing.assert_allclose(omp_encode(C, G, 30, tol=tol, sq_norms=sq).T, ref, atol=1e-9)


def test_matches_sklearn_on_real_patches(kitti_root):
    cv2 = pytest.importorskip("cv2")
    img = cv2.imread(str(kitti_root / "sequences" / "07" / "image_0" / "000000.png"), cv2.IMREAD_GRAYSCALE)
    img = cv2.resize(img, (200, 200), interpolation=cv2.INTER_AREA).astype(np.float64) / 255
    win = np.lib.stride_tricks.sliding_window_view(img, (5, 5))[::7, ::7].reshape(-1, 25)  # (P, 25)
    rng = np.random.default_rng(0)
    D = win[rng.choice(len(win), 18, replace=False)]
    D = D / np.linalg.norm(D, axis=1, keepdims=True)
    G, C = D @ D.T, D @ win.T
    ref = _sk(G, C, n_nonzero_coefs=2)
    np.testing.assert_allclose(omp_encode(C, G, 2).T, ref, atol=1e-8)
    np.testing.assert_allclose(batch_omp_numpy(C.T, G, 2), ref, atol=1e-8)


def test_residual_never_grows():
    rng = np.random.default_rng(5)
    D = _dict(rng, 32, 16)
    X = rng.normal(size=(16, 100))
    G, C = D @ D.T, D @ X
    prev = (X ** 2).sum(0)
    for n in range(1, 9):
        Z = omp_encode(C, G, n).T
        res = ((X - D.T @ Z.T) ** 2).sum(0)
        assert np.all(res <= prev + 1e-9)
        prev = res


def test_activations_and_zero_patches():
    rng = np.random.default_rng(6)
    D = _dict(rng, 10, 8)
    X = rng.normal(size=(8, 50))
    X[:, :5] = 0.0
    G, C = D @ D.T, (D @ X).astype(np.float32)
    raw = omp_encode(C, G, 2)
    assert np.all(raw[:, :5] == 0)
    np.testing.assert_array_equal(omp_encode(C, G, 2, activation="relu"), np.maximum(raw, 0))
    split = omp_encode(C, G, 2, activation="sign_split")
    np.testing.assert_array_equal(split, np.concatenate([np.maximum(raw, 0), np.maximum(-raw, 0)]))
    assert raw.dtype == np.float32


def test_bad_input():
    with pytest.raises(UsageError):
        omp_encode(np.zeros((3, 4)), np.eye(5), 1)
    with pytest.raises(UsageError):
        omp_encode(np.zeros((3, 4)), np.eye(3), 1, activation="tanh")


def test_macs_per_pixel_hand_count():
    # n=1: one update skipped -> 0; n=2: Cholesky row 1, solves 2, one update of K
    assert omp_macs_per_pixel(10, 1) == 0
    assert omp_macs_per_pixel(10, 2) == 0 + (0 + 1 + 2) + 10
    assert omp_macs_per_pixel(10, 3) == (0 + 1 + 2) + 10 + (1 + 2 + 6) + 20
    assert omp_macs_per_pixel(10, 2, with_tol=True) == 10 + 1 + 3 + 20 + 2


@pytest.mark.parametrize("n", [1, 2])
def test_small_kernel_matches_numpy_with_scale_and_split(n):
    # n <= 2 without tol runs the specialised kernel; compare with the vectorised reference
    rng = np.random.default_rng(20 + n)
    D = _dict(rng, 13, 9)
    X = rng.normal(size=(9, 300))
    X[:, :3] = 0.0
    G, C = D @ D.T, D @ X
    ref = batch_omp_numpy(C.T, G, n).T
    sc = rng.uniform(0.5, 2.0, 300)
    split = omp_encode(C, G, n, activation="sign_split", scale=sc)
    np.testing.assert_allclose(split, np.concatenate([np.maximum(ref, 0), np.maximum(-ref, 0)]) * sc, atol=1e-10)
    np.testing.assert_allclose(omp_encode(C, G, n, tol=0.0, sq_norms=(X ** 2).sum(0)), ref, atol=1e-10)
