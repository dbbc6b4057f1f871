"""Configuration of the decision rules and turn labels (``sparsenav.models``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class ELMConfig(BaseModel):
    """Orthogonal incremental ELM (paper eq. 1-4, 16-18)."""

    model_config = ConfigDict(extra="forbid")

    max_hidden: int = Field(1000, ge=1, description="L_max: maximum number of hidden nodes (candidates)")
    e0: float = Field(1e-3, ge=0.0, description="E0: stop when the residual norm falls to E0 or below")
    eps: float = Field(1e-6, gt=0.0, description="drop a node whose orthogonal part has norm < eps")
    activation: str = Field("sigmoid", description="bounded, non-constant hidden activation: sigmoid | tanh | sin | gaussian")
    alpha: float | Literal["auto"] = Field(
        "auto", description="ridge penalty on the output weights (standardised units per sample); 'auto': chosen per "
        "output by validation by sequence (leave one training sequence out, or contiguous blocks); 0: eq. 17 as in the paper")
    n_nodes: int | Literal["auto"] | None = Field(
        "auto", description="hidden nodes used per output; 'auto': chosen per output by the same validation; null: all kept nodes")
    cv: int = Field(5, ge=2, description="contiguous validation blocks when the training data is one sequence")
    direct_link: bool = Field(True, description="offer the standardised inputs themselves as the first nodes (identity "
                              "activation) before the random ones (a functional-link ELM; docs/decisions.md, 'Read-out')")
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
    selection: Literal["balanced", "all"] = Field(
        "all", description="the classifier's training samples: 'balanced' (n_z per class, the paper) or 'all' (every "
        "training sample, so the classifier learns how rare turns are; docs/decisions.md, 'Turn classifier')")
    label_file: str | None = Field(None, description="CSV (frame, class) whose labels override the ground-truth ones")
