"""The paper's feature extractor: growing sparse-coding neural gas (``gscng``), batched OMP (``omp``) and the
4-layer convolutional sparse-coding network (``network``). Modules are imported by name: importing the package
loads no numba (a model that reads motion alone never needs it)."""
