"""``sparsenav bench extractor``: speed, throughput and memory of the feature extractor.

On one BLAS thread, for real KITTI stacks at 200x200: ms/frame per layer and in total,
frames/s, multiply-adds per frame (``ConvSparseExtractor.complexity``), the GMAC/s
achieved, the GMAC/s of a float32 matrix product on this machine (the roofline, 1024³,
best of 5 before and 5 after the timed frames, or the fastest probe if that is faster), the peak memory of inference (tracemalloc peak while a fresh copy
transforms, its scratch buffers included, plus the model) and the speed-up of the batched
OMP over scikit-learn's ``orthogonal_mp_gram`` called per patch on the same correlations
(layer-1 5x5 bank of one frame).

The whole extractor is timed frame by frame (``transform`` of one stack, passes over the test
stacks for at least 10 s and until 20 frames ran uncontended, at most 60 s), each frame
between two machine-state probes (:mod:`sparsenav.bench.machine`):
``frames_per_s`` / ``ms_per_frame`` are the mean over the uncontended frames (all frames
when fewer than 5 were), with the all-frames and contended figures and the best whole pass
(the figure of earlier versions) beside them. The per-layer times are the mean over the
uncontended ones of 60 probed calls each, judged against the fastest probe of the whole run.
"""

from __future__ import annotations

import time
import tracemalloc
import warnings
from pathlib import Path

import numpy as np

from sparsenav.bench.machine import SpeedProbe, split_timings, uncontended_mask
from sparsenav.config.features import ExtractorConfig, GSCNGConfig
from sparsenav.errors import DataError
from sparsenav.features.gscng import GSCNG
from sparsenav.features.network import ConvSparseExtractor
from sparsenav.features.omp import omp_encode

__all__ = ["load_kitti_stacks", "bench_extractor"]


def load_kitti_stacks(kitti_root: str | Path, sequence: str, n_stacks: int, k1: int, size=(200, 200)) -> np.ndarray:
    """K1-frame stacks (n, K1, H, W) float32 in [0, 1] from KITTI gray frames (cv2, INTER_AREA)."""
    import cv2

    folder = Path(kitti_root) / "sequences" / sequence / "image_0"
    files = sorted(folder.glob("*.png"))
    need = n_stacks + k1 - 1
    if len(files) < need:
        raise DataError(f"{folder} holds {len(files)} frames; the benchmark needs {need}.")
    frames = []
    for f in files[:need]:
        img = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise DataError(f"Cannot read image {f}.")
        frames.append(cv2.resize(img, (size[1], size[0]), interpolation=cv2.INTER_AREA))
    fr = np.stack(frames).astype(np.float32) / 255.0
    return np.stack([fr[i - k1 + 1:i + 1] for i in range(k1 - 1, need)])


def _best(fn, repeat: int) -> float:
    fn()
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return min(ts)


def _probed(fn, probe: SpeedProbe, n: int = 60) -> tuple[list[float], list[float]]:
    """ms of ``n`` calls of ``fn`` (after one warm-up call) and the machine-state probes
    around them, for :func:`bench.machine.split_timings`."""
    fn()
    probes, ms = [probe()], []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ms.append((time.perf_counter() - t) * 1e3)
        probes.append(probe())
    return ms, probes


def roofline_gmacs(n: int = 1024, repeat: int = 5) -> float:
    a = np.random.default_rng(0).random((n, n), dtype=np.float32)
    return n ** 3 / _best(lambda: a @ a, repeat) / 1e9


def bench_extractor(
    kitti_root: str | Path = Path("../shared/data/kitti"),
    nu: float | None = None,
    k1: int = 5,
    sequence: str = "07",
    n_train: int = 40,
    n_frames: int = 20,
    n_patches: int = 20000,
    max_nodes: int | None = None,
    n_nonzero: int = 2,
    progress: bool = True,
    n_passes: int = 4,
    min_timing_s: float = 10.0,
    max_timing_s: float = 60.0,
) -> dict:
    """Defaults: the configuration specified by the paper's optimum (K1 = 5, the calibrated
    default nu of GSCNGConfig, default node caps), KITTI 07 from ../shared/data."""
    import numba
    from threadpoolctl import threadpool_limits

    if not (Path(kitti_root) / "sequences" / sequence / "image_0").is_dir():
        raise DataError(f"No KITTI sequence {sequence} under {kitti_root} (expected sequences/{sequence}/image_0); "
                        "pass the KITTI odometry root.")
    numba.set_num_threads(1)
    base = GSCNGConfig()
    nu = base.nu if nu is None else float(nu)
    max_nodes = base.max_nodes if max_nodes is None else int(max_nodes)
    stacks = load_kitti_stacks(kitti_root, sequence, max(n_train, n_frames), k1)
    cfg = ExtractorConfig(k1=k1, n_nonzero=n_nonzero,
                          gscng=GSCNGConfig(nu=nu, n_patches=n_patches, max_nodes=max_nodes))
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ext = ConvSparseExtractor(cfg).fit(stacks[:n_train], progress=progress)
    fit_s = time.perf_counter() - t0
    test = stacks[:n_frames]
    with threadpool_limits(1):
        probe = SpeedProbe()
        per_layer = []
        m = test[0]
        shapes = ext.map_shapes()[1:]
        if ext._fast_layer1():  # the path transform takes: code lists between the layers
            per_layer.append(_probed(lambda: ext._layer0(m, lists=True), probe))
            lists = ext._layer0(m, lists=True)
            for layer in (1, 2, 3):
                dst = np.empty(shapes[3], np.float32) if layer == 3 else None
                lin = lists
                per_layer.append(_probed(lambda layer=layer, lin=lin, dst=dst: ext._layer_from_lists(layer, lin, dst), probe))
                lists = ext._layer_from_lists(layer, lin, dst)
        else:
            for layer in range(4):  # into a reused output map, as transform does
                m_in, dst = m, np.empty(shapes[layer], np.float32)
                per_layer.append(_probed(lambda layer=layer, m_in=m_in, dst=dst: ext._run_layer(layer, m_in, dst), probe))
                m = dst
        best_pass = _best(lambda: ext.transform(test), 3) / len(test)
        roof_before = roofline_gmacs()
        probes, ms = [probe()], []
        # every frame between two machine-state probes (bench.machine); passes go on for at
        # least min_timing_s, and beyond until 20 frames ran uncontended (at most max_timing_s),
        # so that a run sees the machine's fast state when it has one within a minute
        t_start, passes = time.perf_counter(), 0
        while True:
            for i in range(len(test)):
                one = test[i:i + 1]
                t = time.perf_counter()
                ext.transform(one)
                ms.append((time.perf_counter() - t) * 1e3)
                probes.append(probe())
            passes += 1
            elapsed = time.perf_counter() - t_start
            if passes >= n_passes and elapsed >= min_timing_s and (
                    int(uncontended_mask(probes).sum()) >= 20 or elapsed >= max_timing_s):
                break
        # the frames and each layer's calls judged against the fastest probe of the whole run
        # (a layer's second of timing alone may have been contended throughout)
        ref = max([max(probes)] + [max(p) for _, p in per_layer])
        timing = split_timings(ms, probes, reference=ref)
        layer_t = [split_timings(t, p, reference=ref) for t, p in per_layer]
        per_layer = [lt["ms_per_frame"] for lt in layer_t]
        total = timing["ms_per_frame"] / 1e3
        # the machine's uncontended rate: the best of both samplings and of the probes (a
        # sampling that falls in a contended second alone would inflate the fraction)
        roof = max(roof_before, roofline_gmacs(), ref)
        # OMP alone vs scikit-learn per patch, on the layer-1 5x5 bank's correlations of one frame
        k = cfg.layer1_kernels[0]
        pad = max(cfg.layer1_kernels) // 2
        xp = np.pad(test[0], ((0, 0), (pad, pad), (pad, pad)))
        o = pad - k // 2
        H, W = ext.input_shape
        X = np.empty((k * k * k1, H * W), np.float32)
        for dy in range(k):
            for dx in range(k):
                r = (dy * k + dx) * k1
                X[r:r + k1].reshape(k1, H, W)[:] = xp[:, o + dy:o + dy + H, o + dx:o + dx + W]
        corr = ext.filters_[0] @ X
        G = ext._grams[0]
        ours = _best(lambda: omp_encode(corr, G, n_nonzero), 5)
        from sklearn.linear_model import orthogonal_mp_gram

        sel = np.random.default_rng(0).choice(H * W, 400, replace=False)
        G64, C64 = G.astype(np.float64), corr[:, sel].astype(np.float64)

        def sk():
            for p in range(len(sel)):
                orthogonal_mp_gram(G64, C64[:, p], n_nonzero_coefs=min(n_nonzero, len(G64)))

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sk_per_patch = _best(sk, 1) / len(sel)
    # GSCNG alone on 100,000 real 5x5xK1 patches (the "seconds, not minutes")
    rng = np.random.default_rng(0)
    n_p, kk = 100_000, cfg.layer1_kernels[0]
    H, W = ext.input_shape
    si = rng.integers(0, len(stacks), n_p)
    yy = rng.integers(0, H - kk + 1, n_p)
    xx = rng.integers(0, W - kk + 1, n_p)
    ar = np.arange(kk)
    P100k = stacks[si[:, None, None, None], np.arange(k1)[None, :, None, None],
                   (yy[:, None] + ar)[:, None, :, None], (xx[:, None] + ar)[:, None, None, :]]
    P100k = np.ascontiguousarray(P100k.transpose(0, 2, 3, 1).reshape(n_p, -1))
    g100k = GSCNG.from_config(cfg.gscng, random_state=0)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        g100k.fit(P100k)
    gscng_100k_s = time.perf_counter() - t0
    fresh = ConvSparseExtractor.from_arrays(ext.cfg, ext.to_arrays(), ext.metadata())
    tracemalloc.start()  # a fresh copy, so that its reused scratch buffers are counted
    fresh.transform(test[:4])
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    model_bytes = sum(f.nbytes for f in ext.filters_) + sum(g.nbytes for g in ext._grams)
    import resource

    macs = ext.complexity()
    return {
        "device": "CPU, 1 BLAS thread",
        "sequence": sequence,
        "nu": nu,
        "k1": k1,
        "k2": ext.k2_,
        "k2_layer1": int(sum(ext.k2_[:len(cfg.layer1_kernels)])),
        "n_nonzero": n_nonzero,
        "n_features": ext.n_features_,
        "fit_s": round(fit_s, 2),
        "gscng_100k_patches_s": round(gscng_100k_s, 2),
        "gscng_100k_patches_k2": int(len(g100k.atoms_)),
        "gscng_100k_patches_epochs": int(g100k.n_epochs_),
        "ms_per_layer": [round(x, 3) for x in per_layer],
        **{f"ms_layer{i + 1}": round(x, 3) for i, x in enumerate(per_layer)},
        "layer_calls_uncontended": [lt["frames_uncontended"] for lt in layer_t],
        "timing": ("layers and whole extractor: mean over the calls the machine-state probe finds "
                   "uncontended (sparsenav.bench.machine); all frames beside it for the whole extractor"),
        "ms_per_frame": round(total * 1e3, 3),
        "frames_per_s": round(1.0 / total, 2),
        "machine_state": timing["machine_state"],
        "frames_timed": timing["frames"],
        "timing_s": round(elapsed, 1),
        "frames_uncontended": timing["frames_uncontended"],
        "frames_per_s_all_frames": round(timing["frames_per_s_all_frames"], 2),
        "frames_per_s_contended": round(timing["frames_per_s_contended"], 2),
        "frames_per_s_best_pass": round(1.0 / best_pass, 2),
        "probe_gmacs_min_median_max": [round(timing[f"probe_gmacs_{k}"], 1) for k in ("min", "median", "max")],
        "macs_per_frame": int(macs),
        "gmacs": round(macs / total / 1e9, 3),
        "roofline_gmacs": round(roof, 2),
        "fraction_of_roofline": round(macs / total / 1e9 / roof, 4),
        "fraction_of_roofline_all_frames": round(macs / (timing["ms_per_frame_all_frames"] / 1e3) / 1e9 / roof, 4),
        "omp_ms_per_frame_5x5_bank": round(ours * 1e3, 3),
        "sklearn_omp_ms_per_frame_5x5_bank": round(sk_per_patch * H * W * 1e3, 1),
        "omp_speedup_vs_sklearn": round(sk_per_patch * H * W / ours, 1),
        "peak_mb": round((peak + model_bytes) / 2**20, 2),
        "process_max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
    }
