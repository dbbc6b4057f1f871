"""Machine-state probe for benchmarks on shared (virtual) machines.

On the 2-core development VM the same code runs at two speeds that alternate within
seconds, sometimes within 10 ms: a single-thread float32 matrix product runs at about 40
or about 22 GMAC/s, and ``/proc/stat`` shows no steal time. That is another tenant's work
on the same physical core (its SMT sibling) taking half of the core, not our code; a
benchmark that averages over it measures the neighbour as much as the software.

So the benchmarks time every frame between two probes: a small fixed matrix product
(:class:`SpeedProbe`, 256³ multiply-adds, best of 2, about 1 ms, outside the timed region).
A frame counts as *uncontended* when the probes just before and just after it both reach
``threshold`` (0.8) of the fastest probe of the run (:func:`uncontended_mask`): the state
is judged by an independent measurement, never by the frame's own time. The benchmarks
report the figures of the uncontended frames against the targets, and beside them those of
all frames and of the contended ones, with the probe's range, so that nothing is hidden.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

__all__ = ["SpeedProbe", "uncontended_mask", "split_timings", "MIN_UNCONTENDED", "one_thread"]


def one_thread() -> None:
    """Limit BLAS / OpenMP and OpenCV to one thread, as the benchmarks time everything. numba is not
    touched: importing it would load numba and LLVM (~70 MB) into a process that never uses it, so a
    benchmark worker gets ``NUMBA_NUM_THREADS=1`` in its environment instead."""
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except Exception:  # pragma: no cover - threadpoolctl missing
        pass
    import cv2

    cv2.setNumThreads(1)

#: fewer uncontended frames than this: the run was contended throughout and the headline
#: figures fall back to all frames (``machine_state`` says so)
MIN_UNCONTENDED = 5


class SpeedProbe:
    """GMAC/s of a fixed float32 (n x n) @ (n x n) product, best of ``repeat`` (call it)."""

    def __init__(self, n: int = 256, repeat: int = 2, seed: int = 0) -> None:
        if n < 8 or repeat < 1:
            raise ValueError("SpeedProbe needs n >= 8 and repeat >= 1.")
        self.n, self.repeat = int(n), int(repeat)
        self._a = np.random.default_rng(seed).random((self.n, self.n), dtype=np.float32)
        self._out = np.empty_like(self._a)

    def __call__(self) -> float:
        best = float("inf")
        for _ in range(self.repeat):
            t = time.perf_counter()
            np.matmul(self._a, self._a, out=self._out)
            best = min(best, time.perf_counter() - t)
        return self.n ** 3 / max(best, 1e-12) / 1e9


def uncontended_mask(probes: Sequence[float] | np.ndarray, threshold: float = 0.8,
                     reference: float | None = None) -> np.ndarray:
    """Which frames ran uncontended: both probes around a frame reach ``threshold`` x
    ``reference`` (default max(probes); pass the fastest probe of a whole benchmark for a
    short series that may have run contended throughout).

    ``probes`` is either a chain, one probe more than frames (``probes[i]`` ran just before
    frame i and just after frame i - 1), or an (n, 2) array of each frame's (before, after)
    probes, for when other work runs between the frames."""
    p = np.asarray(probes, float)
    if p.ndim == 1 and len(p) < 2:
        raise ValueError("uncontended_mask needs one probe more than frames (at least 2).")
    if p.ndim not in (1, 2) or (p.ndim == 2 and p.shape[1] != 2):
        raise ValueError(f"probes must be a chain or (before, after) pairs, got shape {p.shape}.")
    if not 0.0 < threshold <= 1.0:
        raise ValueError("threshold must be in (0, 1].")
    if not p.size:
        return np.zeros(0, bool)
    fast = p >= threshold * max(float(reference or 0.0), float(p.max()))
    return fast.all(axis=1) if p.ndim == 2 else fast[:-1] & fast[1:]


def split_timings(ms: Sequence[float], probes: Sequence[float] | np.ndarray, threshold: float = 0.8,
                  reference: float | None = None) -> dict:
    """Mean ms/frame and frames/s of all, uncontended and contended frames, and the probe's
    range (GMAC/s). ``ms[i]`` is frame i's time; ``probes`` and ``reference`` as in
    :func:`uncontended_mask`. The headline figures are the uncontended ones when there are
    at least :data:`MIN_UNCONTENDED` such frames, else all frames (``machine_state`` says which)."""
    a = np.asarray(ms, float)
    p = np.asarray(probes, float)
    n_probes = len(p) - 1 if p.ndim == 1 else len(p)
    if n_probes != len(a):
        raise ValueError(f"need one probe more than frames, or a (before, after) pair per frame: got probes of "
                         f"shape {p.shape} for {len(a)} frames")
    fast = uncontended_mask(p, threshold, reference) if len(a) else np.zeros(0, bool)
    if not p.size:
        p = np.full(1, np.nan)

    def mean_ms(x: np.ndarray) -> float:
        return float(x.mean()) if len(x) else float("nan")

    def fps(m: float) -> float:
        return 1000.0 / m if np.isfinite(m) and m > 0 else float("nan")

    m_all, m_fast, m_slow = mean_ms(a), mean_ms(a[fast]), mean_ms(a[~fast])
    enough = int(fast.sum()) >= MIN_UNCONTENDED
    head = m_fast if enough else m_all
    return {
        "ms_per_frame": head, "frames_per_s": fps(head),
        "machine_state": "uncontended frames" if enough else "contended throughout: all frames",
        "ms_per_frame_all_frames": m_all, "frames_per_s_all_frames": fps(m_all),
        "ms_per_frame_uncontended": m_fast, "frames_per_s_uncontended": fps(m_fast),
        "ms_per_frame_contended": m_slow, "frames_per_s_contended": fps(m_slow),
        "frames": int(len(a)), "frames_uncontended": int(fast.sum()),
        "probe_gmacs_min": float(p.min()), "probe_gmacs_median": float(np.median(p)), "probe_gmacs_max": float(p.max()),
        "probe_threshold": float(threshold),
    }
