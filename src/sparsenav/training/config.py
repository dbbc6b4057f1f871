"""Configuration of training: annealing, complex criterion, sweep (``sparsenav.training``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class AnnealingConfig(BaseModel):
    """Simulated annealing of Fig. 3 / eq. 19 (paper defaults)."""

    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    c: float = Field(0.98, gt=0.0, lt=1.0, description="cooling factor")
    t0: float = Field(10.0, gt=0.0, description="initial temperature T0")
    epochs_max: int = Field(3000, ge=0, description="iterations")
    step_size: float = Field(0.001, gt=0.0, description="eq. 19 step size")
    random_state: int = 0


class CriterionConfig(BaseModel):
    """Complex criterion J of eq. 6."""

    model_config = ConfigDict(extra="forbid")

    e_max: float = Field(1.0, gt=0.0, description="E_max: the maximum of the normed criterion (eq. 15) is 1")
    eps_min: float = Field(1e-3, gt=0.0, description="epsilon_min: documented floor of the regression MSE")


class SweepConfig(BaseModel):
    """The nu x K1 study of Table 1."""

    model_config = ConfigDict(extra="forbid")

    nus: list[float] = Field(default_factory=lambda: [0.6, 0.7, 0.8])
    k1s: list[int] = Field(default_factory=lambda: [3, 5, 7])
    workers: int | None = Field(None, description="local processes; default the number of cores")


class TrainingConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    mode: str = Field("standalone", pattern="^(standalone|corrector)$")
    annealing: AnnealingConfig = Field(default_factory=AnnealingConfig)
    criterion: CriterionConfig = Field(default_factory=CriterionConfig)
    sweep: SweepConfig = Field(default_factory=SweepConfig)
