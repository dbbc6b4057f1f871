"""Configuration of the geometric ORB odometry (``sparsenav.baseline``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class BaselineConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    nfeatures: int = Field(100, ge=8, description="ORB keypoint cap (paper: 100)")
    scale: str = Field("gt", pattern="^(gt|constant)$", description="monocular scale: ground-truth step length or constant speed")
    speed: float = Field(1.0, gt=0.0, description="metres per frame when scale=constant")
    ransac_threshold: float = Field(1.0, gt=0.0, description="essential-matrix RANSAC threshold in pixels")
    ransac_prob: float = Field(0.999, gt=0.0, lt=1.0)
    min_inliers: int = Field(10, ge=5, description="fewer inliers than this counts as a failed frame")
    max_rotation_deg: float | None = Field(
        None, gt=0.0, description="optional plausibility gate: a frame rotating more than this counts as failed (off by default)"
    )
