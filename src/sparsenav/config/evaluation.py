"""Configuration of the evaluation (``sparsenav.evaluation``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class EvalConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    lengths: list[float] | None = Field(None, description="segment lengths (m) for t_err / r_err; null: the KITTI devkit's 100-800 m when at least two fit the path, else 10-80 % of it (evaluation.metrics.default_lengths)")
    step: int = Field(10, ge=1, description="segment start every `step` frames")
    align: str = Field("se3", pattern="^(none|se3|sim3)$", description="alignment of the estimate before ATE")
