"""Configuration of the motion front-end (``sparsenav.motion``): dense optical flow and its features."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class MotionConfig(BaseModel):
    """Dense optical flow between consecutive frames (OpenCV DIS) and the features made from it.

    The flow runs on the undistorted gray frame resized to ``width`` x ``height`` (height
    ``None``: the source's aspect ratio). The working size and the DIS preset were chosen by
    the bias of the speed estimate on frame-skipped KITTI frames (docs/decisions.md, "Motion
    front-end").
    """

    model_config = ConfigDict(extra="forbid")

    width: int = Field(320, ge=32, description="flow working width in pixels")
    height: int | None = Field(None, ge=16, description="flow working height in pixels; null: keep the source's aspect ratio")
    preset: Literal["ultrafast", "fast", "medium"] = Field("medium", description="OpenCV DIS preset")
    finest_scale: int | None = Field(None, ge=0, le=6, description="DIS finest pyramid level (0: full working size); null: the preset's")
    coarsest_scale: int | None = Field(None, ge=0, le=12, description="DIS coarsest pyramid level; null: OpenCV's default (automatic)")
    descent_iterations: int | None = Field(None, ge=1, le=200, description="DIS gradient-descent iterations per patch; null: the preset's (medium: 25)")
    refinement_iterations: int | None = Field(None, ge=0, le=50, description="DIS variational-refinement iterations; null: the preset's (medium: 5)")
    compensate: bool = Field(True, description="motion-compensated flow: before DIS the previous frame is warped by the ground-plane and "
                             "rotation homographies of the previous frame's estimate, so DIS measures only the residual "
                             "(fast forward motion zooms the ground by up to 30 % a frame, which patch matching under-reads)")
    backward: bool = Field(True, description="compute the flow from the current frame back to the previous one and negate it: "
                           "under forward motion every current pixel then has its source inside the previous frame")
    grid: tuple[int, int] = Field((8, 4), description="grid statistics: cells across x down (mean and median of both flow components per cell)")
    horizon_margin: float = Field(0.02, ge=0.0, le=0.5, description="band around the horizon (normalised image units, |y| < margin) used by neither region")
    sample_step: int = Field(3, ge=1, le=16, description="pixel step of the flow samples used by the robust region fits")
    groups: list[Literal["grid", "geometric"]] = Field(
        default_factory=lambda: ["grid", "geometric"], description="feature groups: grid statistics and/or the calibrated geometric quantities")
    readout_flows: int = Field(1, ge=1, description="how many of a stack's K1-1 most recent flows feed the displacement read-out")
    classifier_flows: int = Field(1, ge=1, description="how many of a stack's K1-1 most recent flows feed the turn classifier")
    classifier_inputs: Literal["yaw", "all"] = Field(
        "yaw", description="which motion features of those flows feed the turn classifier: the three yaw estimates "
        "(the turn in progress is what predicts the coming one, and transfers) or every feature")

    def working_size(self, width: int, height: int) -> tuple[int, int]:
        """``(w, h)`` of the flow for a ``width`` x ``height`` source: ``width`` and ``height`` of this
        configuration, the height from the source's aspect ratio when it is null."""
        w = int(self.width)
        h = int(self.height) if self.height is not None else max(16, int(round(w * height / float(width))))
        return w, h
