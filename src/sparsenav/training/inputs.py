"""What a trained model reads and what it returns: the protocol between a stream and the model.

A trained ``NavigationModel`` is stateless at run time. Whoever feeds it — the streaming
``runtime.stream.Navigator`` frame by frame, or ``NavigationModel.predict_sequence`` over a
whole prepared sequence — computes the inputs the model's :class:`InputSpec` asks for and
passes them as :class:`ModelInputs`; the model returns a :class:`Prediction`.

- ``InputSpec``: what the feeder must compute — the preprocessed K1-frame stack (a model
  reading the paper's sparse codes), the motion front-end's per-flow features of the
  ``readout_flows`` / ``classifier_flows`` most recent flows (a model reading motion), and
  the partner odometry (``orb`` on the full frame, ``flow`` on the front-end's flow) of a
  corrector.
- ``ModelInputs``: per sample (rows) the motion block of the read-out and of the turn
  classifier (``FeatureHistory.stacked`` in a stream, ``frontends.stacked_flows`` in a
  batch: the same numbers), the code features, and the corrector's geometric input g
  (``NavigationModel.geometric_input``).
- ``readout_matrix`` / ``classifier_matrix``: the decision rules' input matrices, in the
  one order training and inference share ([motion, codes, g] and [motion, codes]).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["InputSpec", "ModelInputs", "Prediction", "readout_matrix", "classifier_matrix"]


@dataclass(frozen=True)
class InputSpec:
    """What a stream must compute for a trained model (see module docstring)."""

    k1: int  #: frames per sample
    codes: bool  #: the model reads the sparse codes of the preprocessed K1-frame stack
    motion: bool  #: the model reads the motion front-end's features
    readout_flows: int  #: newest flows whose features feed the read-out
    classifier_flows: int  #: newest flows whose features feed the turn classifier
    classifier_columns: tuple[int, ...]  #: columns of the stacked classifier flows that feed the classifier
    partner: str | None  #: the corrector's geometric odometry: "orb", "flow" or None (standalone)
    prior: str | None = None  #: standalone's geometric prior: "ground" (the ground estimate's motion over height) or None
    partner_scale: str = "mean_speed"  #: a corrector's g scale: "mean_speed" or "ground" (the ground estimate's speed)

    @property
    def motion_frames(self) -> bool:
        """Whether the working-size frames of the motion front-end are needed (features, the flow partner, the
        ground prior)."""
        return self.motion or self.partner == "flow" or self.prior == "ground" or self.ground_scaled

    @property
    def ground_scaled(self) -> bool:
        """Whether a corrector's g takes its speed from the ground estimate."""
        return self.partner is not None and self.partner_scale == "ground"

    @property
    def geometric(self) -> bool:
        """Whether the model reads a geometric input g (a corrector's partner, or the ground prior)."""
        return self.partner is not None or self.prior is not None

    @property
    def flows_kept(self) -> int:
        """How many per-flow feature vectors a stream keeps."""
        return max(self.readout_flows, self.classifier_flows)


@dataclass
class ModelInputs:
    """The inputs of ``n`` samples (rows); a block the model does not read is None."""

    motion: np.ndarray | None = None  #: (n, F * readout_flows) newest flow first
    motion_classifier: np.ndarray | None = None  #: (n, len(classifier_columns))
    codes: np.ndarray | None = None  #: (n, C) sparse-code features of the K1-frame stacks
    g: np.ndarray | None = None  #: (n, 3) the geometric input in units of camera height (a partner's scaled motion, the ground prior)
    tilt: np.ndarray | None = None  #: (n, 2) the camera's tilt from level and off-axis rate, radians (the prior's gate)
    heights: np.ndarray | None = None  #: (n,) the camera height at the start of each motion, metres (the prior's gate)
    g_out: np.ndarray | None = None  #: (n, 3) the ground prior outside the read-out's domain (weak fits held)


@dataclass
class Prediction:
    """The decision of ``n`` samples."""

    motions: np.ndarray  #: (n, 3) dx, dz, yaw (rad): in units of camera height from ``decide``, metres from ``predict``
    turn: np.ndarray  #: (n,) int class index (``models.labels.TURN_CLASSES``)
    memberships: np.ndarray  #: (n, 5) eq. 5 memberships, normalised


def _hstack(parts: list[np.ndarray | None]) -> np.ndarray:
    parts = [p for p in parts if p is not None]
    return np.hstack([np.asarray(p, np.float32) for p in parts]) if len(parts) > 1 else np.asarray(parts[0], np.float32)


def readout_matrix(motion: np.ndarray | None, codes: np.ndarray | None, g: np.ndarray | None) -> np.ndarray:
    """The read-out's input ``[motion, codes, g]`` (float32; absent blocks left out)."""
    return _hstack([motion, codes, g])


def classifier_matrix(motion_classifier: np.ndarray | None, codes: np.ndarray | None) -> np.ndarray:
    """The turn classifier's input ``[motion, codes]`` (float32; absent blocks left out)."""
    return _hstack([motion_classifier, codes])
