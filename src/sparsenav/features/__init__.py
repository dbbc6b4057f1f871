"""sparsenav.features: GSCNG dictionaries, batched OMP and the 4-layer convolutional sparse-coding extractor."""

from sparsenav.features.gscng import GSCNG
from sparsenav.features.network import ConvSparseExtractor
from sparsenav.features.omp import batch_omp_numpy, omp_encode

__all__ = ["GSCNG", "ConvSparseExtractor", "batch_omp_numpy", "omp_encode"]
