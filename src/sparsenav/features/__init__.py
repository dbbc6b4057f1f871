"""sparsenav.features: GSCNG dictionaries, batched OMP and the 4-layer convolutional sparse-coding extractor.

The modules are imported lazily, so that ``sparsenav.features.config`` (loaded by the root
configuration) does not pull in numba: a model that reads motion alone never needs it.
"""

from __future__ import annotations

from typing import Any

__all__ = ["GSCNG", "ConvSparseExtractor", "batch_omp_numpy", "omp_encode"]


def __getattr__(name: str) -> Any:
    if name == "GSCNG":
        from sparsenav.features.gscng import GSCNG

        return GSCNG
    if name == "ConvSparseExtractor":
        from sparsenav.features.network import ConvSparseExtractor

        return ConvSparseExtractor
    if name in ("batch_omp_numpy", "omp_encode"):
        from sparsenav.features import omp

        return getattr(omp, name)
    raise AttributeError(f"module 'sparsenav.features' has no attribute {name!r}")
