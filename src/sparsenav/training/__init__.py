"""sparsenav.training: complex criterion J (eq. 6), simulated annealing (Fig. 3, eq. 19),
the NavigationModel (fit / predict / step / save / load), the ν × K1 sweep (Table 1) and
the real-data protocols.

Names are imported lazily: ``sparsenav.config`` imports ``sparsenav.training.config``,
so this package must not import the pipeline (which imports ``sparsenav.config``) eagerly.
"""

from importlib import import_module
from typing import Any

_EXPORTS = {
    "AnnealingResult": "annealing", "simulated_annealing": "annealing",
    "CriterionValue": "criterion", "complex_criterion": "criterion",
    "NavigationModel": "pipeline", "Prediction": "pipeline", "StepResult": "pipeline",
}
__all__ = list(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(import_module(f"sparsenav.training.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'sparsenav.training' has no attribute {name!r}")
