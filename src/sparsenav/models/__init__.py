"""sparsenav.models: the decision rules (paper section 3) and the turn labels they learn from.

The estimators are imported lazily so that ``sparsenav.models.config`` (loaded by the root
configuration) does not pull in scikit-learn.
"""

from __future__ import annotations

from typing import Any

__all__ = ["OrthogonalIncrementalELM", "BoostedInformationExtremeClassifier", "information_criterion"]


def __getattr__(name: str) -> Any:
    if name == "OrthogonalIncrementalELM":
        from sparsenav.models.elm import OrthogonalIncrementalELM

        return OrthogonalIncrementalELM
    if name in ("BoostedInformationExtremeClassifier", "information_criterion"):
        from sparsenav.models import infoextreme

        return getattr(infoextreme, name)
    raise AttributeError(f"module 'sparsenav.models' has no attribute {name!r}")
