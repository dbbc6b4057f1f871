"""Configuration of the geometric ORB odometry (``sparsenav.baseline``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class FlowOdometryConfig(BaseModel):
    """Geometric odometry from the motion front-end's dense flow (the corrector's cheap partner)."""

    model_config = ConfigDict(extra="forbid")

    grid_step: int = Field(8, ge=2, le=64, description="correspondences: one per grid_step x grid_step pixels of the flow's working size")
    estimator: Literal["ransac", "usac", "magsac"] = Field("usac", description="robust essential-matrix estimator (OpenCV), as baseline.estimator")
    threshold: float = Field(0.5, gt=0.0, description="essential-matrix inlier threshold in pixels of the working size")
    prob: float = Field(0.999, gt=0.0, lt=1.0, description="confidence of the robust estimator")
    min_inliers: int = Field(30, ge=8, description="fewer inliers than this counts as a failed frame (held by constant velocity)")
    min_flow: float = Field(0.3, ge=0.0, description="median flow below this many pixels: no measurable translation, the frame is held")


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
    flow: FlowOdometryConfig = Field(default_factory=FlowOdometryConfig, description="the optical-flow odometry (corrector partner 'flow')")
