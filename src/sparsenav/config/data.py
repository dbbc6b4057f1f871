"""Configuration of preprocessing and augmentation (owned by ``sparsenav.data``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

#: how a frame is shrunk to the working size (``data.preprocess.Preprocessor``)
ResizeMethod = Literal["area", "halve_area"]


class PreprocessConfig(BaseModel):
    """Paper section 2: gray, undistort, resize to 200x200."""

    model_config = ConfigDict(extra="forbid")

    width: int = Field(200, ge=8, description="output width in pixels")
    height: int = Field(200, ge=8, description="output height in pixels")
    undistort: bool = Field(True, description="undistort with the source's calibration before resizing")
    resize: ResizeMethod = Field("area", description="area: one INTER_AREA shrink to the output size (the paper's); halve_area: "
                                 "first halve by 2x2 means while the frame is at least twice the output on both axes and "
                                 "its sides are even, then INTER_AREA (about 2.4 times faster on KITTI's 1226 x 370; a "
                                 "partly covered pixel pair counts with both pixels)")
    cache: bool = Field(True, description="cache preprocessed frames on disk (keyed by source + settings)")
    cache_dir: str | None = Field(None, description="cache folder; default $SPARSENAV_CACHE or ~/.cache/sparsenav")


class AugmentConfig(BaseModel):
    """Training-set augmentation (DESIGN.md 'Evaluation discipline')."""

    model_config = ConfigDict(extra="forbid")

    mirror: bool = Field(True, description="add horizontally mirrored copies (dx, yaw negated; left/right turns swapped)")
    reverse: bool = Field(False, description="add time-reversed copies (motion negated)")
    skip: list[int] = Field(default_factory=lambda: [2, 3], description="extra frame-skip factors that scale the speed: a model "
                            "trained with [2, 3] works at up to three times the training speed (the paper preset: none)")
