"""ConvSparseExtractor (sparsenav.features.network): geometry, equations, determinism, I/O, real data."""

import json
import warnings

import numpy as np
import pytest
from sklearn.linear_model import orthogonal_mp_gram

from sparsenav.config.features import ExtractorConfig, GSCNGConfig
from sparsenav.errors import DataError, ModelFileError, UsageError
from sparsenav.features.network import ConvSparseExtractor

warnings.filterwarnings("ignore", message="GSCNG stopped", category=RuntimeWarning)


def _tiny_cfg(**kw):
    base = dict(k1=2, layer1_kernels=[3, 1], kernels=[3, 3, 1], strides=[2, 1, 1], n_nonzero=2,
                gscng=GSCNGConfig(nu=0.6, n_patches=400, max_nodes=6, max_epochs=5), random_state=0)
    base.update(kw)
    return ExtractorConfig(**base)


def _stacks(n=4, k1=2, h=15, w=13, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 1, size=(n, k1, h, w)).astype(np.float32)


@pytest.fixture(scope="module")
def tiny():
    ext = ConvSparseExtractor(_tiny_cfg(), input_shape=(15, 13)).fit(_stacks(), progress=False)
    return ext


def _omp_ref(D, patches, n):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        D = D.astype(np.float64)
        return orthogonal_mp_gram(D @ D.T, D @ patches.T.astype(np.float64), n_nonzero_coefs=n).reshape(len(D), -1).T


def test_shapes_padding_and_strides(tiny):
    st = _stacks(2, seed=1)
    maps = tiny.layer_outputs(st)
    k2 = tiny.k2_
    assert [m.shape for m in maps] == [(2, k2[0] + k2[1], 15, 13), (2, k2[2], 7, 6), (2, k2[3], 5, 4), (2, k2[4], 5, 4)]
    assert tiny.n_features_ == k2[4] * 20
    F = tiny.filters_
    # layer 1, 3x3 bank, "same" zero padding: check corner, edge and interior pixels
    xp = np.pad(st[0], ((0, 0), (1, 1), (1, 1)))
    for (y, x) in [(0, 0), (0, 7), (14, 12), (8, 5)]:
        patch = xp[:, y:y + 3, x:x + 3].transpose(1, 2, 0).reshape(1, -1)  # (row, col, channel)
        ref = np.maximum(_omp_ref(F[0], patch, 2)[0], 0)
        np.testing.assert_allclose(maps[0][0, :k2[0], y, x], ref, rtol=1e-4, atol=1e-5)
        ref1 = np.maximum(_omp_ref(F[1], st[0][:, y, x][None], 2)[0], 0)
        np.testing.assert_allclose(maps[0][0, k2[0]:, y, x], ref1, rtol=1e-4, atol=1e-5)
    # layer 2: kernel 3, stride 2, no padding
    m1 = maps[0][1]
    for (i, j) in [(0, 0), (6, 5), (3, 2)]:
        patch = m1[:, 2 * i:2 * i + 3, 2 * j:2 * j + 3].transpose(1, 2, 0).reshape(1, -1)
        ref = np.maximum(_omp_ref(F[2], patch, 2)[0], 0)
        np.testing.assert_allclose(maps[1][1, :, i, j], ref, rtol=1e-4, atol=1e-5)
    # transform correlates layer 2 from code lists: the same sums in another order
    np.testing.assert_allclose(tiny.transform(st), maps[3].reshape(2, -1), rtol=1e-5, atol=1e-6)


def test_forward_from_cached_layers(tiny):
    st = _stacks(3, seed=2)
    full = tiny.transform(st)
    maps = tiny.layer_outputs(st)
    for layer in (1, 2, 3):
        np.testing.assert_allclose(tiny.forward_from(layer, maps[layer - 1]), full, rtol=1e-6)
    np.testing.assert_allclose(tiny.forward_from(0, st), full, rtol=1e-6)
    kept = tiny.layer_outputs(st, keep=[2])
    assert kept[0] is None and kept[3] is None
    np.testing.assert_array_equal(kept[2], maps[2])


def test_set_filters_changes_only_above(tiny):
    st = _stacks(2, seed=3)
    maps = tiny.layer_outputs(st)
    ext = ConvSparseExtractor.from_arrays(tiny.cfg, tiny.to_arrays(), tiny.metadata())
    filt = ext.get_filters()
    rng = np.random.default_rng(0)
    filt[-1] = filt[-1] + 0.3 * rng.normal(size=filt[-1].shape)
    ext.set_filters(filt)
    np.testing.assert_allclose(np.linalg.norm(ext.get_filters()[-1], axis=1), 1.0, rtol=1e-6)
    new = ext.layer_outputs(st)
    np.testing.assert_array_equal(new[2], maps[2])
    assert not np.allclose(new[3], maps[3])
    np.testing.assert_allclose(ext.forward_from(3, maps[2]), new[3].reshape(2, -1), rtol=1e-6)
    with pytest.raises(UsageError):
        ext.set_filters(filt[:-1])
    with pytest.raises(UsageError):
        ext.set_filters(filt[:-1] + [filt[-1][:, :-1]])


def test_set_filters_after_transform_leaves_no_stale_derived_state(tiny):
    # the layer-1 plan and the upper layers' transposed filters and OMP tables are cached per
    # filter bank; after set_filters the same object must compute what a fresh one computes
    st = _stacks(2, seed=4)
    ext = ConvSparseExtractor.from_arrays(tiny.cfg, tiny.to_arrays(), tiny.metadata())
    before = ext.transform(st)  # fills the caches
    rng = np.random.default_rng(1)
    filt = ext.get_filters()
    for b in (0, len(filt) - 2):  # a layer-1 bank and an upper-layer bank
        filt[b] = filt[b] + 0.3 * rng.normal(size=filt[b].shape)
    ext.set_filters(filt)
    fresh = ConvSparseExtractor.from_arrays(ext.cfg, ext.to_arrays(), ext.metadata())
    after = ext.transform(st)
    np.testing.assert_array_equal(after, fresh.transform(st))
    assert not np.array_equal(after, before)


def test_complexity_hand_count():
    # input 7x7, K1=2; layer 1: 3x3 (2 atoms) + 1x1 (3 atoms); layer 2: 3x3 stride 2 -> 3x3;
    # layers 3, 4: 1x1 stride 1; 2 atoms each.
    kw = dict(input_shape=(7, 7), layer1_kernels=[3, 1], kernels=[3, 1, 1], strides=[2, 1, 1])
    c1 = ConvSparseExtractor.complexity_of(2, [2, 3, 2, 2, 2], n_nonzero=1, **kw)
    assert c1 == 49 * (9 * 2 * 2) + 49 * (1 * 2 * 3) + 9 * (9 * 5 * 2) + 9 * (2 * 2) + 9 * (2 * 2)
    c2 = ConvSparseExtractor.complexity_of(2, [2, 3, 2, 2, 2], n_nonzero=2, **kw)
    assert c2 == c1 + 49 * (3 + 2) + 49 * (3 + 3) + 9 * (3 + 2) * 3
    cs = ConvSparseExtractor.complexity_of(2, [2, 3, 2, 2, 2], n_nonzero=1, sign_split=True, **kw)
    assert cs == 49 * 36 + 49 * 6 + 9 * (9 * 10 * 2) + 9 * (4 * 2) + 9 * (4 * 2)
    ext = ConvSparseExtractor(_tiny_cfg(), input_shape=(15, 13)).fit(_stacks(), progress=False)
    assert ext.complexity() == ConvSparseExtractor.complexity_of(2, ext.k2_, (15, 13), [3, 1], [3, 3, 1], [2, 1, 1], 2)


def test_fit_transform_deterministic(tiny):
    st = _stacks(2, seed=4)
    other = ConvSparseExtractor(_tiny_cfg(), input_shape=(15, 13)).fit(_stacks(), progress=False)
    for a, b in zip(tiny.get_filters(), other.get_filters()):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(tiny.transform(st), other.transform(st))


def test_sign_split_doubles_channels():
    ext = ConvSparseExtractor(_tiny_cfg(sign_split=True), input_shape=(15, 13)).fit(_stacks(), progress=False)
    maps = ext.layer_outputs(_stacks(1, seed=5))
    k2 = ext.k2_
    assert maps[0].shape[1] == 2 * (k2[0] + k2[1]) and maps[3].shape[1] == 2 * k2[4]
    assert ext.filters_[2].shape[1] == 9 * 2 * (k2[0] + k2[1])


def test_save_load_roundtrip(tiny, tmp_path):
    from sparsenav.io.atomic import atomic_save_npz, atomic_write_json

    atomic_save_npz(tmp_path / "m.npz", **tiny.to_arrays())
    atomic_write_json(tmp_path / "m.json", tiny.metadata())
    with np.load(tmp_path / "m.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads((tmp_path / "m.json").read_text())
    ext = ConvSparseExtractor.from_arrays(None, arrays, meta)
    st = _stacks(2, seed=6)
    np.testing.assert_array_equal(ext.transform(st), tiny.transform(st))
    bad = dict(meta, format_version=99)
    with pytest.raises(ModelFileError):
        ConvSparseExtractor.from_arrays(None, arrays, bad)
    arrays["filters_2"] = arrays["filters_2"][:, :-1]
    with pytest.raises(ModelFileError):
        ConvSparseExtractor.from_arrays(None, arrays, meta)


def test_bad_input(tiny):
    with pytest.raises(DataError):
        tiny.transform(np.zeros((2, 3, 15, 13), np.float32))
    with pytest.raises(DataError):
        tiny.transform(np.full((1, 2, 15, 13), np.nan, np.float32))
    with pytest.raises(UsageError):
        ConvSparseExtractor(_tiny_cfg()).transform(_stacks())
    with pytest.raises(UsageError):
        ConvSparseExtractor(_tiny_cfg(kernels=[9, 9, 9]), input_shape=(15, 13))


@pytest.mark.realdata
def test_real_kitti_features(kitti_root):
    cv2 = pytest.importorskip("cv2")
    files = sorted((kitti_root / "sequences" / "07" / "image_0").glob("*.png"))[:9]
    fr = np.stack([cv2.resize(cv2.imread(str(f), cv2.IMREAD_GRAYSCALE), (200, 200), interpolation=cv2.INTER_AREA)
                   for f in files]).astype(np.float32) / 255
    st = np.stack([fr[i - 4:i + 1] for i in range(4, 9)])
    cfg = ExtractorConfig(gscng=GSCNGConfig(nu=0.5, n_patches=2000, max_nodes=12, max_epochs=5))
    ext = ConvSparseExtractor(cfg).fit(st, progress=False)
    F = ext.transform(st)
    assert F.shape == (5, ext.n_features_) and F.dtype == np.float32
    assert np.all(np.isfinite(F)) and np.count_nonzero(F) > 0
    assert not np.allclose(F[0], F[-1])


@pytest.mark.parametrize("kernels", [[5, 3, 1], [7, 3]])
def test_every_layer1_bank_codes_its_own_patch(kernels):
    # layer-1 banks of several sizes (a smaller one sits in the centred rows of the largest
    # one's row products): every bank's codes equal OMP of its own (row, col, channel) patch
    cfg = _tiny_cfg(layer1_kernels=kernels, upper_max_nodes=[4, 3, 2])
    st = _stacks(2, seed=7)
    ext = ConvSparseExtractor(cfg, input_shape=(15, 13)).fit(st, progress=False)
    nb = len(kernels)
    assert ext.k2_[nb:] == [min(4, 6), 3, 2]
    m0 = ext.layer_outputs(st[:1], keep=[0])[0][0]
    r = max(kernels) // 2
    xp = np.pad(st[0], ((0, 0), (r, r), (r, r)))
    off = 0
    for b, k in enumerate(kernels):
        K = ext.k2_[b]
        o = r - k // 2
        for (y, x) in [(0, 0), (7, 12), (14, 3), (1, 11)]:
            patch = xp[:, o + y:o + y + k, o + x:o + x + k].transpose(1, 2, 0).reshape(1, -1)
            ref = np.maximum(_omp_ref(ext.filters_[b], patch, 2)[0], 0)
            np.testing.assert_allclose(m0[off:off + K, y, x], ref, rtol=1e-4, atol=1e-5)
        off += K


def test_layer1_bands_do_not_change_codes(monkeypatch):
    # layer 1 runs in bands of rows (correlations and OMP per band, written at a column offset);
    # a band size that leaves a short last band gives the one-band result (up to the float
    # rounding of matrix products of another width)
    import sparsenav.features.network as net

    cfg = _tiny_cfg(layer1_kernels=[5, 3, 1], upper_max_nodes=[4, 3, 2])
    st = _stacks(2, h=23, w=17, seed=8)
    ext = ConvSparseExtractor(cfg, input_shape=(23, 17)).fit(st, progress=False)
    whole = ext._layer0(st[1])
    monkeypatch.setattr(net, "_BAND_PIXELS", 17 * 5)  # 5 rows per band: 4 bands of 5, one of 3
    banded = ext._layer0(st[1])
    np.testing.assert_allclose(banded, whole, rtol=1e-5, atol=1e-6)
    assert np.count_nonzero(whole) > 0
    # and the codes are those of the generic kernel on the whole frame's correlations
    from sparsenav.features.omp import batch_omp_numpy

    xp = np.pad(st[1], ((0, 0), (2, 2), (2, 2)))
    off = 0
    for b, k in enumerate([5, 3, 1]):
        o = 2 - k // 2
        P = np.stack([xp[:, o + y:o + y + k, o + x:o + x + k].transpose(1, 2, 0).reshape(-1)
                      for y in range(23) for x in range(17)])
        D = ext.filters_[b]
        ref = np.maximum(batch_omp_numpy((P @ D.T).astype(np.float32), D @ D.T, 2), 0).T.reshape(-1, 23, 17)
        np.testing.assert_allclose(whole[off:off + len(D)], ref, rtol=1e-4, atol=1e-5)
        off += len(D)


def test_reused_buffers_do_not_leak_between_frames_or_threads(tiny):
    # forward_from keeps its scratch arrays and intermediate maps from frame to frame (per
    # thread): results must equal freshly allocated layer-by-layer maps, in any call order
    import threading

    a, b = _stacks(3, seed=11), _stacks(2, seed=12)
    def fresh(st):
        out = []
        for s in st:
            m = s
            for li in range(4):
                m = tiny._run_layer(li, m)  # no out=: new arrays every layer
            out.append(m.reshape(-1))
        return np.stack(out)

    ref_a, ref_b = fresh(a), fresh(b)
    assert np.array_equal(tiny.transform(a), ref_a)
    assert np.array_equal(tiny.transform(b), ref_b)
    assert np.array_equal(tiny.transform(a[1:2]), ref_a[1:2])
    maps = tiny.layer_outputs(b)
    assert np.array_equal(tiny.forward_from(2, maps[1]), ref_b)
    results = {}
    def work(name, st):
        results[name] = [tiny.transform(st) for _ in range(5)]
    threads = [threading.Thread(target=work, args=(n, st)) for n, st in (("a", a), ("b", b))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert all(np.array_equal(f, ref_a) for f in results["a"])
    assert all(np.array_equal(f, ref_b) for f in results["b"])


def test_finiteness_check_without_temporaries():
    from sparsenav.checks import all_finite

    x = np.zeros((2, 3, 4), np.float32)
    assert all_finite(x)
    for bad in (np.nan, np.inf, -np.inf):
        y = x.copy()
        y[1, 2, 3] = bad
        assert not all_finite(y)
    y = x.copy()
    y[0, 0, 0], y[1, 1, 1] = np.inf, -np.inf  # inf - inf: the sum is NaN, still caught
    assert not all_finite(y)
    big = np.full(4, np.finfo(np.float64).max)  # finite values whose sum overflows
    assert all_finite(big)


@pytest.mark.parametrize("sign_split,stride,n_nonzero", [(False, 3, 2), (True, 3, 2), (False, 2, 2), (True, 2, 2),
                                                         (False, 3, 1)])
def test_layer1_code_lists_and_sparse_layer2_equal_the_map_path(sign_split, stride, n_nonzero):
    # transform keeps layer 1's codes as (channel, value) lists and correlates layer 2 from
    # them; the lists must hold exactly the map's codes; the features must equal those from
    # the dense layer-1 map (the same lists rebuilt from it) bit for bit, and those of the
    # dense im2col + matrix product up to the summation order
    from sparsenav.features._network_kernels import _im2col_strided

    cfg = _tiny_cfg(kernels=[3, 3, 1], strides=[stride, 1, 1], sign_split=sign_split, n_nonzero=n_nonzero)
    st = _stacks(3, seed=21)
    ext = ConvSparseExtractor(cfg, input_shape=(15, 13)).fit(st, progress=False)
    maps = ext.layer_outputs(st, keep=[0])
    via_map = ext.forward_from(1, maps[0])
    assert np.array_equal(ext.transform(st), via_map)
    assert np.count_nonzero(via_map) > 0
    ho, wo = ext.map_shapes()[2][1:]
    X = np.empty((9 * maps[0].shape[1], ho * wo), np.float32)
    _im2col_strided(maps[0][0], 3, stride, ho, wo, X)
    dense_corr = ext.filters_[2] @ X  # the matrix-product correlations agree to rounding
    lists = ext._layer0(st[0], lists=True)
    from sparsenav.features._network_kernels import _sparse_correlate

    sparse_corr = np.empty_like(dense_corr)
    _sparse_correlate(lists[0], lists[1], 2 * len(cfg.layer1_kernels), 13, np.ascontiguousarray(ext.filters_[2].T),
                      3, stride, ho, wo, sparse_corr)
    np.testing.assert_allclose(sparse_corr, dense_corr, rtol=1e-5, atol=1e-6)
    ch, val = ext._layer0(st[0], lists=True)
    S = 2 * len(cfg.layer1_kernels)
    dense = np.zeros((15 * 13, maps[0].shape[1]), np.float32)
    np.add.at(dense, (np.repeat(np.arange(15 * 13), S), ch[:15 * 13 * S]), val[:15 * 13 * S])
    assert np.array_equal(dense.T.reshape(maps[0][0].shape), maps[0][0])


def test_patch_norm_path_agrees_with_the_row_product_path():
    # normalize_codes needs the patch norms, so layer 1 takes the im2col + matrix-product
    # path; its codes must be the row-product path's codes divided by the patch norm (+ 1e-6)
    cfg = _tiny_cfg(layer1_kernels=[5, 3, 1], upper_max_nodes=[4, 3, 2])
    st = _stacks(2, h=17, w=19, seed=31)
    ext = ConvSparseExtractor(cfg, input_shape=(17, 19)).fit(st, progress=False)
    norm = ConvSparseExtractor.from_arrays(cfg.model_copy(update={"normalize_codes": True}), ext.to_arrays(),
                                           ext.metadata())
    assert ext._fast_layer1() and not norm._fast_layer1()
    rowprod, viaim2col = ext._layer0(st[1]), norm._layer0(st[1])
    xp = np.pad(st[1], ((0, 0), (2, 2), (2, 2)))
    off = 0
    for b, k in enumerate([5, 3, 1]):
        o = 2 - k // 2
        sq = sum(xp[:, o + dy:o + dy + 17, o + dx:o + dx + 19] ** 2 for dy in range(k) for dx in range(k)).sum(0)
        K = ext.k2_[b]
        np.testing.assert_allclose(viaim2col[off:off + K], rowprod[off:off + K] / (np.sqrt(sq) + 1e-6),
                                   rtol=1e-4, atol=1e-6)
        off += K
    assert np.count_nonzero(rowprod) > 0
