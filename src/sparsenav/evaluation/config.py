"""Configuration of the evaluation (``sparsenav.evaluation``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class EvalConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    lengths: list[float] | None = Field(None, description="segment lengths in metres; default 100..800 as the KITTI devkit")
    step: int = Field(10, ge=1, description="segment start every `step` frames")
    align: str = Field("se3", pattern="^(none|se3|sim3)$", description="alignment for ATE")
