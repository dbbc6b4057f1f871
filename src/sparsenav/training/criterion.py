"""Complex criterion J of eq. 6: J = (Ē/E_max) · (ε_min/ε) · (C_min/C).

Definitions (the paper names the quantities; these fix them so that the numbers mean
something and Table 1 can be redone):

- **Ē** — the boosted information-extreme classifier's training criterion: the mean
  over the classes of the optimal normed Kullback measure E_z* (eq. 13, 15), as the
  classifier reports it (``mean_criterion_``).
- **E_max** — the criterion's maximum. The normed eq. 15 is 1 exactly when
  α_z = β_z = 0 (no false positive, no false negative), so ``E_max = 1``
  (``training.criterion.e_max``).
- **ε** — the regression error: the mean square error of the ELM's *standardised*
  (dx, dz, yaw) prediction (each target divided by its training standard deviation,
  so ε is unitless and a constant predictor scores about 1) by **validation by
  sequence** (leave one training sequence out, or contiguous blocks of a single one;
  ``models.validation``), not the training fit.
- **ε_min** — a documented floor, ``training.criterion.eps_min`` (default 0.01, i.e.
  an RMS error of 10 % of the motion's spread): an error below it is not rewarded
  further, so ``ε_min/ε`` is capped at 1.
- **C** — the exact count of multiply-adds per frame of the configured extractor
  (``ConvSparseExtractor.complexity()``).
- **C_min** — the complexity of the smallest configuration of the search domain. In
  the ν × K1 sweep it is the minimum C over the grid cells (the smallest cell gets
  ``C_min/C = 1`` as in Table 1); in a single training it is the complexity of the
  same architecture at the smallest K1 of ``training.sweep.k1s`` and the smallest K2
  the network has (``training.codes.reference_complexity``). During annealing C does
  not change (the filters move, their number does not), so C_min only scales J.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

from sparsenav.errors import UsageError

__all__ = ["CriterionValue", "complex_criterion"]


@dataclass(frozen=True)
class CriterionValue:
    """J and its three factors (the columns of Table 1)."""

    j: float
    e_ratio: float
    eps_ratio: float
    c_ratio: float

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def complex_criterion(
    e_bar: float, eps: float, c: float, e_max: float = 1.0, eps_min: float = 0.01, c_min: float | None = None
) -> CriterionValue:
    """Eq. 6: ``J = (e_bar/e_max) * min(1, eps_min/eps) * (c_min/c)``.

    ``eps == 0`` gives ``eps_ratio = 1``; ``c_min`` defaults to ``c`` (ratio 1).
    A non-finite ε (a failed regression) gives ``eps_ratio = 0``.
    """
    if not e_max > 0:
        raise UsageError(f"E_max must be positive, got {e_max}.")
    if not eps_min > 0:
        raise UsageError(f"epsilon_min must be positive, got {eps_min}.")
    if not c > 0:
        raise UsageError(f"The complexity C must be positive, got {c}.")
    if c_min is None:
        c_min = c
    if not c_min > 0:
        raise UsageError(f"C_min must be positive, got {c_min}.")
    e_ratio = float(e_bar) / float(e_max)
    eps = float(eps)
    if not math.isfinite(eps):
        eps_ratio = 0.0
    elif eps <= 0:
        eps_ratio = 1.0
    else:
        eps_ratio = min(1.0, float(eps_min) / eps)
    c_ratio = float(c_min) / float(c)
    return CriterionValue(j=e_ratio * eps_ratio * c_ratio, e_ratio=e_ratio, eps_ratio=eps_ratio, c_ratio=c_ratio)
