"""Shared fixtures. Real data lives in ../shared/data (read in place, never copied)."""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("SPARSENAV_SHARED_DATA", ROOT.parent / "shared" / "data"))
KITTI_ROOT = SHARED_DATA / "kitti"
EUROC_DIR = SHARED_DATA / "euroc" / "V1_01_easy_head"


@pytest.fixture(scope="session")
def kitti_root() -> Path:
    if not (KITTI_ROOT / "sequences").is_dir():
        pytest.skip(f"real KITTI frames not found at {KITTI_ROOT} (set SPARSENAV_SHARED_DATA)")
    return KITTI_ROOT


@pytest.fixture(scope="session")
def euroc_dir() -> Path:
    if not (EUROC_DIR / "mav0").is_dir():
        pytest.skip(f"EuRoC clip not found at {EUROC_DIR} (set SPARSENAV_SHARED_DATA)")
    return EUROC_DIR


@pytest.fixture(autouse=True)
def _isolated_cache(tmp_path_factory, monkeypatch):
    """Keep the preprocessing cache of tests out of the user's home folder."""
    cache = tmp_path_factory.getbasetemp() / "sparsenav-cache"
    monkeypatch.setenv("SPARSENAV_CACHE", str(cache))
    monkeypatch.setenv("MPLBACKEND", "Agg")


#: The configuration of a fast training (a second or two on synthetic frames): 48 x 48 frames,
#: K1 = 3, a small GSCNG, ELM and classifier, no annealing. Tests add what they test.
TINY_OVERRIDES = (
    "preprocess.width=48", "preprocess.height=48", "extractor.k1=3",
    "extractor.gscng.n_patches=600", "extractor.gscng.max_epochs=2", "extractor.gscng.max_nodes=16",
    "elm.max_hidden=30", "classifier.n_estimators=2", "labels.n_per_class=6",
    "training.annealing.enabled=false",
)


class TinyConfig:
    """The ``tiny_config`` factory: :data:`TINY_OVERRIDES`, then the extra overrides given.

    Extras are ``"section.key=value"`` strings, or lists of them, and keyword arguments with
    dotted keys (``**{"training.mode": "corrector"}``; non-string values are written as JSON,
    which the override parser reads as YAML). Later overrides win.

    - ``tiny_config(*extra, preset=None, **dotted)`` -> ``RootConfig`` (``load_config``);
    - ``tiny_config.overrides(*extra, **dotted)`` -> the override strings;
    - ``tiny_config.cli_sets(*extra, **dotted)`` -> ``["--set", "k=v", ...]`` for a CLI call.
    """

    def overrides(self, *extra: str | Iterable[str], **dotted) -> list[str]:
        out = list(TINY_OVERRIDES)
        for e in extra:
            out += [e] if isinstance(e, str) else list(e)
        out += [f"{k}={v if isinstance(v, str) else json.dumps(v)}" for k, v in dotted.items()]
        return out

    def __call__(self, *extra: str | Iterable[str], preset: str | None = None, **dotted):
        from sparsenav.config import load_config

        return load_config(None, self.overrides(*extra, **dotted), preset=preset)

    def cli_sets(self, *extra: str | Iterable[str], **dotted) -> list[str]:
        return [x for s in self.overrides(*extra, **dotted) for x in ("--set", s)]


@pytest.fixture(scope="session")
def tiny_config() -> TinyConfig:
    """Factory of fast-training configurations (:class:`TinyConfig`); session-scoped, so
    module-scoped fixtures can use it."""
    return TinyConfig()


def _prepared_sequence(name: str, n: int, speed: float = 1.0, yaw: float = 0.0, first: int = 0, poses: bool = True,
                       seed: int = 0, size: int = 8, height: float | None = 1.0):
    """A hand-made ``PreparedSequence``: constant forward speed (m/frame) and yaw rate (rad/frame),
    random ``size`` x ``size`` frames, source frames ``first ..``, the camera ``height`` metres above the
    ground (None: no heights)."""
    from sparsenav.data.base import CameraModel
    from sparsenav.data.preprocess import PreparedSequence
    from sparsenav.geometry import integrate_motions

    m = np.tile([0.0, speed, yaw], (n, 1))
    m[0] = np.nan
    c = (size - 1) / 2
    cam = CameraModel(K=np.array([[float(size), 0, c], [0, float(size), c], [0, 0, 1]]), width=size, height=size)
    imgs = np.random.default_rng(seed).integers(0, 256, (n, size, size), dtype=np.uint8)
    return PreparedSequence(name=name, images=imgs, timestamps=np.arange(n) * 0.1,
                            poses=integrate_motions(m) if poses else None, camera=cam, raw_camera=cam,
                            source_index=np.arange(first, first + n),
                            heights=None if height is None else np.full(n, float(height)))


@pytest.fixture(scope="session")
def prepared_sequence():
    """Factory of small hand-made prepared sequences with known motion (``_prepared_sequence``)."""
    return _prepared_sequence
