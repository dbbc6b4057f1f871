"""Configuration of training: annealing, complex criterion, sweep (``sparsenav.training``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class AnnealingConfig(BaseModel):
    """Simulated annealing of Fig. 3 / eq. 19 (paper defaults)."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(True, description="fine-tune the filters by simulated annealing of J (stage 2)")
    c: float = Field(0.98, gt=0.0, lt=1.0, description="cooling factor")
    t0: float = Field(10.0, gt=0.0, description="initial temperature T0")
    epochs_max: int = Field(3000, ge=0, description="iterations")
    step_size: float = Field(0.001, gt=0.0, description="eq. 19 step size")
    random_state: int = Field(0, description="seed of the filter perturbations and acceptance draws")
    layers: list[int] = Field(
        default_factory=lambda: [4],
        description="network layers (1-4) whose filters are perturbed; lower layers' maps are cached",
    )
    elm_hidden: int = Field(
        60, ge=1, description="ELM hidden nodes used for epsilon during annealing (the final ELM uses elm.max_hidden)"
    )
    checkpoint_every: int = Field(100, ge=1, description="iterations between checkpoints (when a checkpoint path is set)")


class CriterionConfig(BaseModel):
    """Complex criterion J of eq. 6 (definitions in ``sparsenav.training.criterion``)."""

    model_config = ConfigDict(extra="forbid")

    e_max: float = Field(1.0, gt=0.0, description="E_max: the maximum of the normed criterion (eq. 15) is 1")
    eps_min: float = Field(
        0.01, gt=0.0, description="epsilon_min: floor of the standardised held-out regression MSE (eps_min/eps capped at 1)"
    )


class SweepConfig(BaseModel):
    """The nu x K1 study of Table 1."""

    model_config = ConfigDict(extra="forbid")

    nus: list[float] = Field(default_factory=lambda: [0.6, 0.7, 0.8], description="GSCNG thresholds nu of the grid")
    k1s: list[int] = Field(default_factory=lambda: [3, 5, 7], description="frames per stack K1 of the grid")
    workers: int | None = Field(None, description="local processes; default the number of cores")


class TrainingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    mode: str = Field("standalone", pattern="^(standalone|corrector)$",
                      description="standalone: the network alone; corrector: the network corrects ORB's motion (Fig. 1)")
    blas_threads: int | None = Field(
        1, ge=1, description="BLAS threads while training and in predict_sequence (1: the many small matrix "
        "products run ~10x faster single-threaded on a shared 2-core machine); null: library default",
    )
    geometric_max_yaw_deg: float | None = Field(
        10.0, gt=0.0, description="corrector mode: an ORB frame that turns by more than this (deg/frame) is an "
        "outlier and is replaced by the previous geometric motion (KITTI cars turn < 4 deg/frame at 10 Hz); "
        "null: off",
    )
    features: Literal["motion", "codes", "motion+codes"] = Field(
        "motion", description="what the decision rules read: 'motion' (dense optical flow features, sparsenav.motion; "
        "the default, it generalises to unseen sequences), 'codes' (the paper's sparse codes of the 4-layer network) "
        "or both, with the block weights chosen by validation (docs/decisions.md, 'Feature sets')")
    prior: Literal["none", "ground"] = Field(
        "ground", description="standalone mode's geometric prior: 'ground' (the ground plane's own motion over camera "
        "height from the motion front-end, training.geometric; the read-out's motion replaces it where the two agree "
        "within a gate chosen by validation by sequence, and where the camera is like the training cameras: tilt, "
        "pitch and roll rates, height; training.readout.fit_gated_readout) or 'none' (the read-out's motion alone)")
    prior_min_confidence: float = Field(
        0.25, ge=0.0, le=1.0, description="the ground prior: a frame whose ground fit has a confidence below this holds the "
        "previous translation and keeps its own yaw (or the autopilot's heading change); 0: every measured frame counts "
        "(NavigationModel.ground_input)")
    partner_scale: Literal["mean_speed", "ground"] = Field(
        "mean_speed", description="corrector mode: the scale of the partner's unit motion in g: 'mean_speed' (the mean "
        "training speed, the paper's constant-speed prior) or 'ground' (the ground-plane estimate's own speed over "
        "camera height, frame by frame)")
    partner: Literal["orb", "flow"] = Field(
        "flow", description="corrector mode's geometric odometry: 'flow' (from the motion front-end's flow, OpenCV USAC) "
        "or 'orb' (the paper's ORB-100 on the full-resolution frame)")
    code_shares: list[float] = Field(
        default_factory=lambda: [0.0, 0.1, 0.25, 0.5], description="features 'motion+codes': candidate shares of the "
        "read-out's input variance given to the code block (the rest to the motion block), chosen by validation")
    geometric_share: float = Field(0.25, gt=0.0, lt=1.0, description="corrector mode: share of the read-out's input "
                                   "variance given to the geometric motion g (the rest to the features)")
    annealing: AnnealingConfig = Field(default_factory=AnnealingConfig)
    criterion: CriterionConfig = Field(default_factory=CriterionConfig)
    sweep: SweepConfig = Field(default_factory=SweepConfig)
