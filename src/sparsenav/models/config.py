"""Configuration of the decision rules and turn labels (``sparsenav.models``)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ELMConfig(BaseModel):
    """Orthogonal incremental ELM (paper eq. 1-4, 16-18)."""

    model_config = ConfigDict(extra="forbid")

    max_hidden: int = Field(1000, ge=1, description="L_max: maximum number of hidden nodes")
    e0: float = Field(1e-3, ge=0.0, description="E0: stop when the residual norm falls to E0 or below")
    eps: float = Field(1e-6, gt=0.0, description="drop a node whose orthogonal part has norm < eps")
    activation: str = Field("sigmoid", description="bounded, non-constant hidden activation: sigmoid | tanh | sin | gaussian")
    select_on_holdout: bool = Field(True, description="choose the node count on held-out training frames")
    holdout_fraction: float = Field(0.25, gt=0.0, lt=0.9, description="share of each training sequence (its last frames) held out to choose the node count")
    random_state: int = Field(0, description="seed of the random hidden-node candidates")


class ClassifierConfig(BaseModel):
    """Boosted information-extreme classifier (paper eq. 5, 13-15)."""

    model_config = ConfigDict(extra="forbid")

    n_estimators: int = Field(10, ge=1, description="K: maximum number of boosting rounds (trees)")
    max_depth: int | None = Field(4, ge=1, description="depth of each entropy decision tree")
    tol: float = Field(1e-3, ge=0.0, description="stop when the averaged E changes by less than tol")
    zeta: float = Field(1e-2, gt=0.0, description="zeta of eq. 15")
    random_state: int = Field(0, description="seed of the balanced sample selection and the trees")


class LabelConfig(BaseModel):
    """Turn classes from ground truth (DESIGN.md section 2)."""

    model_config = ConfigDict(extra="forbid")

    lookahead: int = Field(30, ge=1, description="frames ahead over which the heading change is measured (30 frames = 3 s at 10 Hz: the shortest window in which KITTI 00/07 show all five classes)")
    thresholds_deg: tuple[float, float] = Field((22.5, 67.5), description="class boundaries in degrees")
    n_per_class: int = Field(30, ge=1, description="n_z: balanced samples per class for training the classifier")
    label_file: str | None = Field(None, description="CSV (frame, class) whose labels override the ground-truth ones")
