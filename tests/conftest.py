"""Shared fixtures. Real data lives in ../shared/data (read in place, never copied)."""

from __future__ import annotations

import os
from pathlib import Path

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
