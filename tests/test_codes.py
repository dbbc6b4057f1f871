"""The paper's feature front-end in training (sparsenav.training.codes): pre-training, code
features, the annealing cache, freeze / recompute."""

import numpy as np
import pytest

import sparsenav.training.codes as codes
from sparsenav.errors import UsageError
from sparsenav.features.network import ConvSparseExtractor
from sparsenav.training.samples import assemble

K1 = 3


@pytest.fixture(scope="module")
def setup(tiny_config, prepared_sequence):
    """A training set of two sequences of 24 x 24 frames (original and mirrored copies) and a
    pre-trained extractor."""
    cfg = tiny_config(**{"augment.skip": [], "labels.lookahead": 4, "training.annealing.enabled": True,
                         "training.annealing.epochs_max": 3, "training.sweep.k1s": [2, 3]})
    ts = assemble([prepared_sequence("a", 9, size=24), prepared_sequence("b", 7, size=24, seed=1)], cfg)
    return cfg, ts, codes.pretrain(ts, cfg, progress=False)


def _all_stacks(ts):
    return np.concatenate([np.asarray(c.seq.stacks(K1, c.indices), np.float32) for c in ts.copies])


def test_normalise_atoms():
    a = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 0.0]], np.float32).reshape(3, 1, 2)
    out = codes.normalise_atoms(a)
    assert out.shape == a.shape and out.dtype == np.float32
    np.testing.assert_allclose(out.reshape(3, 2), [[0.6, 0.8], [0.0, 0.0], [1.0, 0.0]], rtol=1e-6)


def test_stacks_of_rows_of_several_copies(setup):
    cfg, ts, _ = setup
    assert [c.kind for c in ts.copies] == ["original", "mirror", "original", "mirror"]
    rows = np.array([1, 6, 8, 20])  # copy 0 rows 1 and 6, copy 1 row 1, copy 3 row 1
    got = codes.stacks_of(ts, rows, K1)
    c0, c1, c3 = ts.copies[0], ts.copies[1], ts.copies[3]
    assert ts.slices()[3].start == 19
    want = np.concatenate([c0.seq.stacks(K1, c0.indices[[1, 6]]), c1.seq.stacks(K1, c1.indices[[1]]),
                           c3.seq.stacks(K1, c3.indices[[1]])])
    np.testing.assert_array_equal(got, want)


def test_pretrain_fits_on_at_most_max_fit_stacks_spread_over_the_samples(setup, monkeypatch):
    cfg, ts, ext = setup
    assert ext.input_shape == (24, 24) and ext.filters_ is not None
    ref = ConvSparseExtractor(cfg.extractor, input_shape=(24, 24)).fit(_all_stacks(ts), progress=False)
    assert ts.n == 24  # all 24 samples
    assert all(np.array_equal(a, b) for a, b in zip(ext.get_filters(), ref.get_filters()))
    monkeypatch.setattr(codes, "MAX_FIT_STACKS", 5)
    few = codes.pretrain(ts, cfg, progress=False)
    rows = np.array([0, 6, 12, 17, 23])  # linspace(0, 23, 5), rounded
    ref5 = ConvSparseExtractor(cfg.extractor, input_shape=(24, 24)).fit(codes.stacks_of(ts, rows, K1), progress=False)
    assert all(np.array_equal(a, b) for a, b in zip(few.get_filters(), ref5.get_filters()))


def test_code_features_are_the_transform_of_every_sample_in_order(setup):
    cfg, ts, ext = setup
    F, cache = codes.code_features(ext, ts, cfg, keep_cache=False, progress=False)
    assert cache is None and F.shape == (ts.n, ext.n_features_) and F.dtype == np.float32
    np.testing.assert_array_equal(F, ext.transform(_all_stacks(ts)))
    assert np.count_nonzero(F) > 0


def test_the_annealing_cache_holds_the_maps_entering_the_lowest_annealed_layer(setup):
    cfg, ts, ext = setup
    assert codes.annealed_layers(ext, cfg) == ([4], 3)
    F, cache = codes.code_features(ext, ts, cfg, keep_cache=True, progress=False)
    np.testing.assert_array_equal(F, codes.code_features(ext, ts, cfg, keep_cache=False, progress=False)[0])
    np.testing.assert_array_equal(cache, ext.layer_outputs(_all_stacks(ts), keep=[2])[2])
    low = cfg.model_copy(deep=True)
    low.training.annealing.layers = [1, 3]
    assert codes.annealed_layers(ext, low) == ([1, 3], 0)
    F1, cache1 = codes.code_features(ext, ts, low, keep_cache=True, progress=False)
    np.testing.assert_array_equal(cache1, _all_stacks(ts))  # layer 1 annealed: the stacks themselves
    np.testing.assert_array_equal(F1, F)
    bad = cfg.model_copy(deep=True)
    bad.training.annealing.layers = [5]
    with pytest.raises(UsageError, match=r"layers \[5\] are not layers of the network"):
        codes.annealed_layers(ext, bad)


def test_freeze_and_recompute_give_the_same_codes(setup):
    cfg, ts, ext = setup
    F, cache = codes.code_features(ext, ts, cfg, keep_cache=True, progress=False)
    arrays, meta, frozen = codes.freeze(ext, cfg)
    assert set(arrays) == set(ext.to_arrays()) and meta == ext.metadata()
    assert all(np.array_equal(a, b) for a, b in zip(frozen.get_filters(), ext.get_filters()))
    np.testing.assert_array_equal(codes.recompute(frozen, ts, cfg, None), F)
    np.testing.assert_array_equal(codes.recompute(frozen, ts, cfg, cache), F)
    np.testing.assert_array_equal(codes.recompute(ext, ts, cfg, cache), F)


def test_anneal_moves_only_the_annealed_bank_and_leaves_the_best_state(setup):
    cfg, ts, ext0 = setup
    arrays, meta, ext = codes.freeze(ext0, cfg)  # a copy: the module's extractor stays as it is
    F0, cache = codes.code_features(ext, ts, cfg, keep_cache=True, progress=False)
    before = ext.get_filters()
    seen = []

    def evaluate(F):
        seen.append(F)
        return float(np.abs(F).sum()), {}

    history, info, F = codes.anneal(ext, cache, cfg, evaluate, progress=False)
    assert info["iterations"] == 3 and info["layers"] == [4] and info["resumed_from"] == 0
    after = ext.get_filters()
    assert all(np.array_equal(a, b) for a, b in zip(after[:-1], before[:-1]))  # layers 1-3 untouched
    np.testing.assert_allclose(np.linalg.norm(after[-1], axis=1), 1.0, rtol=1e-5)  # unit atoms after eq. 19
    np.testing.assert_array_equal(F, ext.forward_from(3, cache))  # the features of the state it keeps
    assert info["best_j"] == pytest.approx(max(float(np.abs(f).sum()) for f in seen))
    assert float(np.abs(F).sum()) == pytest.approx(info["best_j"])
    assert len(seen) == 4 and not np.array_equal(seen[1], F0)  # the initial state, then 3 moves


def test_reference_complexity_is_the_smallest_k1_and_k2(setup):
    cfg, ts, ext = setup
    c = cfg.extractor
    assert codes.reference_complexity(ext, cfg) == ext.complexity_of(2, min(ext.k2_), (24, 24), c.layer1_kernels,
                                                                     c.kernels, c.strides, c.n_nonzero, c.sign_split)
    assert codes.reference_complexity(ext, cfg) < ext.complexity()
