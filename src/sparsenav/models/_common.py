"""Input validation and model-state helpers shared by the decision rules.

Errors raised on bad input are ``InputError``: a ``sparsenav.errors.DataError`` (the CLI
prints its one sentence) that is also a ``ValueError`` (what scikit-learn's estimator
checks and scikit-learn users expect).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from sklearn.utils.validation import validate_data

from sparsenav.checks import all_finite
from sparsenav.errors import DataError, ModelFileError

FORMAT_VERSION = 1


class InputError(DataError, ValueError):
    """Bad input to a decision rule (a ``DataError`` and a ``ValueError``)."""


class InputTypeError(DataError, TypeError):
    """Input of a non-numeric type (a ``DataError`` and a ``TypeError``)."""


def _sentence(msg: str) -> str:
    msg = " ".join(str(msg).split())
    return msg if msg.endswith((".", "!", "?")) else msg + "."


_FLOATS = (np.dtype(np.float32), np.dtype(np.float64))


def _already_valid(estimator: Any, X: Any, y: Any, reset: bool, kwargs: dict[str, Any]) -> bool:
    """True when ``validate_data`` would return X unchanged: prediction on a finite, non-empty
    2-D float ndarray of the fitted width, for an estimator fitted without feature names.
    Per-frame inference calls the decision rules with one row; the full scikit-learn check
    costs about as much as the ELM itself."""
    return (not reset and isinstance(y, str) and y == "no_validation" and type(X) is np.ndarray
            and set(kwargs) <= {"dtype"} and {np.dtype(d) for d in kwargs.get("dtype", ())} == set(_FLOATS)
            and X.ndim == 2 and X.dtype in _FLOATS and X.shape[0] > 0
            and X.shape[1] == getattr(estimator, "n_features_in_", -1)
            and not hasattr(estimator, "feature_names_in_") and all_finite(X))


def check_input(estimator: Any, X: Any, y: Any = "no_validation", *, reset: bool, **kwargs: Any) -> Any:
    """``sklearn.utils.validation.validate_data`` with its errors re-raised as ``InputError``
    (skipped, with the same result, for input it would pass through unchanged)."""
    if _already_valid(estimator, X, y, reset, kwargs):
        return X
    try:
        return validate_data(estimator, X, y, reset=reset, **kwargs)
    except InputError:
        raise
    except (ValueError, TypeError) as e:
        if isinstance(e, TypeError):
            raise InputTypeError(_sentence(f"{type(estimator).__name__}: {e}")) from None
        raise InputError(_sentence(f"{type(estimator).__name__}: {e}")) from None


def require(arrays: dict[str, np.ndarray], names: list[str], what: str) -> None:
    """Raise ``ModelFileError`` when a stored model lacks one of ``names``."""
    missing = [n for n in names if n not in arrays]
    if missing:
        raise ModelFileError(f"The stored {what} lacks the array(s) {', '.join(missing)}.")


def check_meta(meta: dict[str, Any], cls_name: str, version: int = FORMAT_VERSION) -> None:
    if not isinstance(meta, dict) or meta.get("estimator") != cls_name:
        found = meta.get("estimator") if isinstance(meta, dict) else None
        raise ModelFileError(f"The stored model is a {found!r}, not a {cls_name}.")
    if meta.get("estimator_version") != version:
        raise ModelFileError(
            f"The stored {cls_name} has version {meta.get('estimator_version')!r}; this sparsenav reads version {version}."
        )
