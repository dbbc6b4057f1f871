"""Configuration of the geometric ORB odometry (``sparsenav.baseline``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class BaselineConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    nfeatures: int = Field(100, ge=8, description="ORB keypoint cap (paper: 100)")
    scale: str = Field("gt", pattern="^(gt|constant)$", description="monocular scale: ground-truth step length or constant speed")
    speed: float = Field(1.0, gt=0.0, description="metres per frame when scale=constant")
    estimator: Literal["ransac", "usac", "magsac"] = Field(
        "ransac",
        description="robust essential-matrix estimator: OpenCV's classic RANSAC (the default, behind the "
        "published tables), 'usac' (cv2.USAC_DEFAULT) or 'magsac' (cv2.USAC_MAGSAC, MAGSAC++); "
        "the USAC ones are several times faster, see docs/decisions.md",
    )
    ransac_threshold: float = Field(1.0, gt=0.0, description="essential-matrix inlier threshold in pixels (MAGSAC++: its maximum)")
    ransac_prob: float = Field(0.999, gt=0.0, lt=1.0, description="confidence of the robust essential-matrix estimate")
    min_inliers: int = Field(10, ge=5, description="fewer inliers than this counts as a failed frame")
    max_rotation_deg: float | None = Field(
        None, gt=0.0, description="optional plausibility gate: a frame rotating more than this counts as failed (off by default)"
    )
