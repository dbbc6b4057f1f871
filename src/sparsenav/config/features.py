"""Configuration of the convolutional sparse-coding extractor and GSCNG (``sparsenav.features``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class GSCNGConfig(BaseModel):
    """Growing sparse-coding neural gas (paper section 3, eq. 8-12; DESIGN.md section 3)."""

    model_config = ConfigDict(extra="forbid")

    nu: float = Field(0.45, gt=0.0, le=1.0, description="similarity threshold nu: a fixed winner with (w'x)^2 < nu spawns a node "
                      "(0.45 gives K2 ~ 21 for the 5x5 bank on KITTI 07, the paper's optimum; see docs/decisions.md, 'Feature extractor')")
    eps_b: float = Field(0.1, gt=0.0, lt=1.0, description="winner update strength eps_b (eq. 9)")
    eps_n: float = Field(0.006, gt=0.0, lt=1.0, description="neighbour update strength eps_n << eps_b (eq. 10)")
    eta0: float = Field(1.0, gt=0.0, description="initial learning rate eta_0 (eq. 12)")
    eta_final: float = Field(0.05, gt=0.0, description="final learning rate eta_final (eq. 12)")
    t_max: int | None = Field(None, ge=1, description="steps over which eta decays; default one epoch x max_epochs")
    a_max: int = Field(50, ge=1, description="edges older than a_max are removed")
    max_epochs: int = Field(20, ge=1, description="guard: stop after this many epochs even if nodes are not all fixed")
    max_nodes: int = Field(256, ge=2, description="guard: no insertion beyond this many nodes")
    n_patches: int = Field(20000, ge=100, description="patches sampled per dictionary from the training frames")


class ExtractorConfig(BaseModel):
    """4-layer network of Fig. 2 (DESIGN.md section 3)."""

    model_config = ConfigDict(extra="forbid")

    k1: int = Field(5, ge=1, description="number of consecutive frames stacked as input channels (K1)")
    layer1_kernels: list[int] = Field(default_factory=lambda: [5, 3, 1], description="layer-1 multi-scale kernel sizes")
    kernels: list[int] = Field(default_factory=lambda: [3, 3, 3], description="kernel sizes of layers 2-4")
    strides: list[int] = Field(default_factory=lambda: [3, 2, 2], description="strides of layers 2-4")
    n_nonzero: int = Field(2, ge=1, description="OMP non-zeros per pixel")
    sign_split: bool = Field(False, description="double maps as {max(0,x), max(0,-x)} instead of ReLU")
    omp_tol: float | None = Field(None, ge=0.0, lt=1.0, description="optional OMP stop: squared residual <= omp_tol x squared patch norm")
    normalize_codes: bool = Field(False, description="codes of the unit-norm patch (contrast-invariant) instead of OMP codes of the raw patch (= unit-patch codes x patch norm)")
    upper_max_nodes: list[int] | None = Field(default_factory=lambda: [32, 32, 16],
                                              description="GSCNG node cap of layers 2-4 (their K2: sparse ReLU codes always grow to the cap); None: gscng.max_nodes")
    upper_nu: float | None = Field(None, gt=0.0, le=1.0, description="GSCNG nu of layers 2-4; None: gscng.nu")
    gscng: GSCNGConfig = Field(default_factory=GSCNGConfig)
    random_state: int = Field(0, description="seed of the patch sampling and GSCNG (bank b uses random_state + b)")
