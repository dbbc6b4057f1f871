"""Configuration of the motion front-end (``sparsenav.motion``): dense optical flow, its features, the
ground-plane motion estimate and standstill detection."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from sparsenav.config.data import ResizeMethod


class GroundConfig(BaseModel):
    """The ground-plane motion estimate (``sparsenav.motion.ground``) and standstill detection.

    Every threshold was chosen by measurement on the real frames (docs/decisions.md,
    "Ground-plane motion"); pixels are pixels of the flow's working size.
    """

    model_config = ConfigDict(extra="forbid")

    enabled: bool = Field(True, description="estimate the ground plane's motion every frame (MotionStep.ground); off: ground is None")
    sample_step: int = Field(4, ge=1, le=64, description="pixel step of the flow samples the ground fit uses (at least; see max_points)")
    horizon_margin: float = Field(0.04, ge=0.0, le=0.5, description="candidate ground samples: rays that hit the prior ground plane "
                                  "with n.x > this (normalised units; inverse depth times camera height), i.e. nearer than h / margin")
    border_px: float = Field(2.0, ge=0.0, description="samples whose current or previous position lies within this many pixels of "
                             "the frame's edge are not used (DIS is least reliable there)")
    max_points: int = Field(1000, ge=16, description="the sample step grows beyond sample_step until the grid has at most twice "
                            "this many samples (about half of them lie on the ground; the cost of a fit is proportional to them): "
                            "320 x 97 keeps step 4, 320 x 240 gets step 7")
    min_points: int = Field(60, ge=8, description="fewer candidate ground samples than this: not measured")
    min_inliers: int = Field(40, ge=8, description="fewer inliers of the fitted plane than this: not measured")
    min_inlier_share: float = Field(0.2, ge=0.0, le=1.0, description="a smaller share of the candidates fitting the plane: not measured")
    hypotheses: int = Field(48, ge=0, le=1024, description="random minimal (4-point) homography hypotheses a frame, on top of the "
                            "previous frame's estimate and the identity")
    score_points: int = Field(192, ge=16, description="candidates (evenly spread) that score the hypotheses")
    msac_threshold_px: float = Field(1.0, gt=0.0, description="truncation of the hypotheses' squared transfer error (MSAC), pixels")
    tukey_px: float = Field(0.6, gt=0.0, description="final Tukey biweight cut-off of the refinement, pixels: residuals beyond it "
                            "have no weight (the flow's own error on textured ground is 0.2-0.3 px)")
    irls_iterations: int = Field(3, ge=1, le=50, description="Gauss-Newton iterations of the robust refinement; the cut-off shrinks "
                                 "from msac_threshold_px to tukey_px over them")
    erode: int = Field(1, ge=0, le=4, description="after a first refinement, inliers within this many sample cells of an "
                       "outlier are dropped and the fit refined again: DIS smears the flow of a car or a kerb over the road "
                       "beside it")
    prior_sigma_deg: float = Field(0.3, gt=0.0, description="standard deviation of the Gaussian prior on the ground normal, degrees "
                                   "(the prior normal: the reference, the previous estimate or the autopilot's gravity direction)")
    climb_sigma: float | None = Field(0.01, gt=0.0, description="standard deviation of the prior on the height change per frame, "
                                      "as a share of the height (n.v of eq. 1; a car keeps its height, a drone climbs a few "
                                      "per cent a frame at most); null: no prior")
    measured_climb_sigma: float = Field(0.001, gt=0.0, description="the same prior's standard deviation where the heights "
                                        "are measured (a rangefinder or barometer, per frame): centred on the measured change "
                                        "h_prev / h - 1, a share of the height")
    attitude_rotation_sigma_deg: float | None = Field(0.05, gt=0.0, description="standard deviation, degrees a frame, of the "
                                                      "prior on the fit's rotation where the autopilot's attitude gives it (the "
                                                      "camera's rotation between the two frames' attitudes: a gyro integrated over "
                                                      "one frame); null: the attitude's rotation is not used")
    family: list[float] = Field(default_factory=lambda: [0.8, 0.85, 0.9, 0.95, 1.05, 1.1, 1.15, 1.2],
                                description="besides the best hypothesis, the parallel planes at these times its parallax are "
                                "scored too (a kerb or a pavement is a parallel plane nearer than the road)")
    below_penalty: float = Field(1.0, ge=0.0, description="a sample that falls short of a hypothesis' parallax by more than "
                                 "msac_threshold_px (it would lie below the ground) costs this many outliers more: "
                                 "nothing visible lies below the ground")
    flow_sigma_px: float = Field(0.3, gt=0.0, description="flow error assumed in weighing the normal prior against the data, pixels")
    normal_cone_deg: float = Field(15.0, gt=0.0, le=90.0, description="a fitted normal further than this from the prior normal is "
                                   "not the ground (a wall, a car's side): not measured")
    max_t_over_h: float = Field(3.0, gt=0.0, description="a translation over height above this per frame is implausible: not measured")
    reference_normal: tuple[float, float, float] = Field(
        (0.0, 1.0, 0.0), description="the ground normal in camera axes (pointing to the ground) when nothing else is known: a level camera")
    track_normal: bool = Field(False, description="use the previous frame's fitted normal as the prior instead of reference_normal "
                               "(for an unknown mount without attitude; in cluttered streets the normal then drifts, measured)")
    compensate: Literal["none", "ground", "both"] = Field(
        "ground", description="what the motion compensation of the next frame takes from this estimate: none (the "
        "features' band speed and upper rotation: the model files written before 2026-12-21's default flow), ground (the "
        "default: its homography below the horizon, the features' rotation above), both (its homography below and its "
        "rotation above); docs/decisions.md, \"The default flow: no pull, the ground's own prior\"")
    flow: Literal["shared", "own"] = Field(
        "shared", description="the flow the ground fit reads: shared (the features' flow, one DIS pass a frame; with the "
        "preset's DIS settings instead of the default's its ground follows the compensation prior by about a third on "
        "KITTI's road) or own (a second DIS pass, of the whole frame or "
        "its rows below flow_margin_px, at the full working size with sparse patches and no refinement, compensated by "
        "the ground's own previous estimate: no such pull, the front-end 1.2-1.4 times as long; with compensate ground, "
        "the default, its estimate is the shared flow's prior too; docs/decisions.md, \"The ground's own flow\")")
    flow_margin_px: int | None = Field(None, ge=0, description="with flow own: measure the own flow only from this many rows "
                                       "above the topmost candidate row down (on KITTI's view with 24 the front-end 1.1-1.3 "
                                       "instead of 1.4 times as long, but the crop's edge costs the fit's rotation); null: the whole frame")
    confidence_residual_px: float = Field(0.5, gt=0.0, description="residual scale at which the confidence is halved, pixels")
    wall_overlap_min: float = Field(0.8, ge=0.0, le=1.0, description="a wall ahead: where the best plane outside the normal cone "
                                    "explains at least this share of the ground fit's inliers (GroundMotion.wall_overlap) ...")
    wall_share_margin: float | None = Field(None, ge=0.0, description="... and this much more of the candidates than the ground "
                                            "fit does (GroundMotion.wall_share against inlier_share), the ground fit's confidence "
                                            "is 0: the flow below the horizon is a wall's (0.05 was tried); null, the default: "
                                            "off, the overlap and the wall's share are reported only (three draws of the flights, "
                                            "docs/decisions.md)")
    carry: bool = Field(True, description="carry the scale through the scene where the ground is not trusted: depths "
                        "triangulated from the last trusted motion give the next translations (motion.carry)")
    carry_min_confidence: float = Field(0.35, ge=0.0, le=1.0, description="the ground estimate is trusted for the depths "
                                        "(it renews the chain's scale, and nothing is carried) from this confidence on; below "
                                        "it the chain goes on, and outside the read-out's domain the prior takes the carried "
                                        "translation instead of the fit (NavigationModel.ground_input; chosen on the flights' "
                                        "validation draw: docs/decisions.md, 'Scale carried through the scene')")
    carry_max_overlap: float = Field(0.8, ge=0.0, le=1.0, description="... and while its wall overlap stays below this (a wall "
                                     "explains its inliers as well: trusted only where the carried translation agrees, carry_agree)")
    carry_step: int = Field(6, ge=1, le=64, description="pixel step of the carried depths' sample grid (at least; grows "
                            "like sample_step with max_points)")
    carry_min_parallax_px: float = Field(1.0, gt=0.0, description="a depth is kept where the two rays' parallax reaches this "
                                         "many pixels (flow error 0.2-0.3 px: depths within about 30 %)")
    carry_tukey_px: float = Field(1.0, gt=0.0, description="Tukey cut-off of the carried translation's reprojection error, pixels")
    carry_iterations: int = Field(6, ge=1, le=50, description="re-weighted least-squares iterations of the carried translation")
    carry_min_points: int = Field(50, ge=8, description="fewer 3-D points (or inliers) than this: nothing carried")
    carry_max_points: int = Field(400, ge=16, description="at most this many 3-D points (evenly thinned) solve a carried translation")
    carry_agree: float = Field(0.15, gt=0.0, description="an ambiguous ground fit (wall overlap from carry_max_overlap on) is trusted "
                               "where the carried translation is within this share of it")
    standstill_px: float = Field(0.15, gt=0.0, description="standstill: the median length of the flow left after the ground "
                                 "estimate's rotation is removed below this many pixels ...")
    standstill_p90_px: float = Field(0.4, gt=0.0, description="... and its 90th percentile below this (a moving camera's near "
                                     "ground moves even when the far half does not) ...")
    standstill_t_over_h: float = Field(0.02, gt=0.0, description="... and, when the ground is measured, its translation over "
                                       "height below this ...")
    standstill_rotation_deg: float = Field(0.25, gt=0.0, description="... and its rotation below this many degrees a frame (a "
                                           "camera that turns in place is not standing still)")
    standstill_min_gradient: float = Field(6.0, ge=0.0, description="standstill: the flow statistics use the samples where the "
                                           "current frame's central-difference gradient reaches this many grey levels "
                                           "(untextured sky, fog or snow gives DIS no flow to measure; all samples when "
                                           "fewer than a fifth are textured)")


class MotionConfig(BaseModel):
    """Dense optical flow between consecutive frames (OpenCV DIS) and the features made from it.

    The flow runs on the undistorted gray frame resized to ``width`` x ``height`` (height
    ``None``: the source's aspect ratio). The working size and the DIS preset were chosen by
    the bias of the speed estimate on frame-skipped KITTI frames (docs/decisions.md, "Motion
    front-end"); DIS runs at the full working size with its patches side by side (finest level 0,
    stride 8, 16 descent iterations, 1 refinement iteration), whose flow of weakly textured ground
    does not lean towards the compensation prior, and the ground estimate is that prior below the
    horizon (``ground.compensate: ground``; docs/decisions.md, "The default flow: no pull, the
    ground's own prior"). Model files written before keep their own settings.
    """

    model_config = ConfigDict(extra="forbid")

    width: int = Field(320, ge=32, description="flow working width in pixels")
    height: int | None = Field(None, ge=16, description="flow working height in pixels; null: keep the source's aspect ratio")
    resize: ResizeMethod = Field("area", description="how the frame is shrunk to the working size (preprocess.resize): "
                                 "area, one INTER_AREA shrink; halve_area halves by 2x2 means first where the sides are even "
                                 "and at least twice the working size (0.5 ms a frame instead of 1.3 on KITTI's 1226 x 370, "
                                 "but the flow corrector's loso t_err 5.19 -> 6.72 %: docs/decisions.md, 'Motion front-end')")
    preset: Literal["ultrafast", "fast", "medium"] = Field("medium", description="OpenCV DIS preset")
    finest_scale: int | None = Field(0, ge=0, le=6, description="DIS finest pyramid level (0, the default: the full working size, "
                                     "whose flow of untextured ground does not lean towards the compensation prior); null: the preset's (medium: 1)")
    coarsest_scale: int | None = Field(None, ge=0, le=12, description="DIS coarsest pyramid level; null: OpenCV's default (automatic)")
    patch_size: int | None = Field(None, ge=4, le=32, description="DIS patch size, pixels of the level searched; null: the preset's (medium: 8)")
    patch_stride: int | None = Field(8, ge=1, le=32, description="DIS patch stride, pixels of the level searched (8, the default: "
                                     "patches side by side at the full working size); null: the preset's (medium: 3)")
    descent_iterations: int | None = Field(16, ge=1, le=200, description="DIS gradient-descent iterations per patch (default 16); null: the preset's (medium: 25)")
    refinement_iterations: int | None = Field(1, ge=0, le=50, description="DIS variational-refinement iterations (default 1); null: the preset's (medium: 5)")
    compensate: bool = Field(True, description="motion-compensated flow: before DIS the previous frame is warped by the ground-plane and "
                             "rotation homographies of the previous frame's estimate, so DIS measures only the residual "
                             "(fast forward motion zooms the ground by up to 30 % a frame, which patch matching under-reads)")
    backward: bool = Field(True, description="compute the flow from the current frame back to the previous one and negate it: "
                           "under forward motion every current pixel then has its source inside the previous frame")
    grid: tuple[int, int] = Field((8, 4), description="grid statistics: cells across x down (mean and median of both flow components per cell)")
    horizon_margin: float = Field(0.02, ge=0.0, le=0.5, description="band around the horizon (normalised image units, |y| < margin) used by neither region")
    sample_step: int = Field(3, ge=1, le=16, description="pixel step of the flow samples used by the robust region fits")
    groups: list[Literal["grid", "geometric", "ground"]] = Field(
        default_factory=lambda: ["grid", "geometric"], description="feature groups: grid statistics, the calibrated geometric quantities "
        "and/or the ground-plane motion estimate (gp_*; opt-in)")
    ground: GroundConfig = Field(default_factory=GroundConfig, description="the ground-plane motion estimate and standstill detection")
    readout_flows: int = Field(1, ge=1, description="how many of a stack's K1-1 most recent flows feed the displacement read-out")
    classifier_flows: int = Field(1, ge=1, description="how many of a stack's K1-1 most recent flows feed the turn classifier")
    classifier_inputs: Literal["yaw", "all"] = Field(
        "yaw", description="which motion features of those flows feed the turn classifier: the three yaw estimates "
        "(the turn in progress is what predicts the coming one, and transfers) or every feature")

    @model_validator(mode="after")
    def _patches_cover_the_frame(self) -> MotionConfig:
        size = 8 if self.patch_size is None else self.patch_size  # every DIS preset's patch is 8 pixels
        if self.patch_stride is not None and self.patch_stride > size:
            raise ValueError(f"patch_stride {self.patch_stride} is larger than the patch size {size}: DIS would leave pixels "
                             "between the patches unmatched")
        return self

    def working_size(self, width: int, height: int) -> tuple[int, int]:
        """``(w, h)`` of the flow for a ``width`` x ``height`` source: ``width`` and ``height`` of this
        configuration, the height from the source's aspect ratio when it is null."""
        w = int(self.width)
        h = int(self.height) if self.height is not None else max(16, int(round(w * height / float(width))))
        return w, h
