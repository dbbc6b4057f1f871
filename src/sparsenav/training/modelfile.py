"""The model file: one ``.npz`` of numpy arrays + JSON metadata, and the navigation model in it.

``save_model`` / ``load_model`` write and read a ``NavigationModel`` (format
``MODEL_FORMAT``, version ``MODEL_VERSION``): its configuration, the read-out's ELM, the
corrector's shrinkage, the classifier, the extractor's dictionaries (models reading codes),
the mean training motion and the annealing history. ``save_container`` /
``load_container`` are the container underneath (the annealing checkpoints use it too).

The metadata is stored as the UTF-8 bytes of a JSON document in the array
``__meta__`` (uint8). Loading uses ``allow_pickle=False``: a file from a stranger
runs no code. The metadata carries ``format`` and ``format_version``; a file of
another format or version, or a damaged file, raises ``ModelFileError`` with one
sentence. Writing goes through ``sparsenav.io.atomic`` (no half-written files).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from sparsenav.errors import ModelFileError
from sparsenav.io.atomic import atomic_save_npz

__all__ = ["save_container", "load_container", "pack_state", "unpack_state", "save_model", "load_model",
           "MODEL_FORMAT", "MODEL_VERSION"]

_META = "__meta__"
MODEL_FORMAT = "sparsenav.navigation-model"
MODEL_VERSION = 4  # 4: motion in units of camera height; 3: feature sets, ridge read-out, corrector shrinkage


def save_container(path: str | Path, arrays: dict[str, np.ndarray], meta: dict[str, Any], fmt: str, version: int) -> None:
    """Write ``arrays`` and ``meta`` (JSON-serialisable) atomically to ``path``."""
    meta = dict(meta)
    meta["format"] = fmt
    meta["format_version"] = int(version)
    from sparsenav.io.atomic import _json_default  # same encoder as atomic_write_json

    text = json.dumps(meta, default=_json_default)
    out = {k: np.asarray(v) for k, v in arrays.items()}
    for k, v in out.items():
        if v.dtype == object:
            raise TypeError(f"array {k!r} has dtype object and cannot be stored without pickle")
    out[_META] = np.frombuffer(text.encode("utf-8"), dtype=np.uint8)
    atomic_save_npz(path, **out)


def load_container(path: str | Path, fmt: str, version: int, what: str = "model") -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Read a container written by ``save_container``; check format and version."""
    p = Path(path)
    if not p.is_file():
        raise ModelFileError(f"The {what} file {p} does not exist.")
    try:
        with np.load(p, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as e:
        raise ModelFileError(f"The {what} file {p} is damaged or not a sparsenav file ({e.__class__.__name__}).") from None
    if _META not in arrays:
        raise ModelFileError(f"The {what} file {p} is not a sparsenav {what} (no metadata).")
    try:
        meta = json.loads(arrays.pop(_META).tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise ModelFileError(f"The {what} file {p} has damaged metadata.") from None
    if not isinstance(meta, dict) or meta.get("format") != fmt:
        found = meta.get("format") if isinstance(meta, dict) else None
        raise ModelFileError(f"The file {p} is not a sparsenav {what} (format {found!r}, expected {fmt!r}).")
    if meta.get("format_version") != version:
        raise ModelFileError(
            f"The {what} file {p} has format version {meta.get('format_version')!r}; this sparsenav reads version {version}."
        )
    return arrays, meta


# --- nested states of numpy arrays ------------------------------------------------------
def pack_state(state: Any, prefix: str) -> tuple[dict[str, np.ndarray], Any]:
    """Flatten an array / list / dict-of-arrays state into npz arrays + a JSON structure."""
    if isinstance(state, np.ndarray) or np.isscalar(state):
        return {prefix: np.asarray(state)}, {"kind": "array"}
    if isinstance(state, (list, tuple)):
        arrays: dict[str, np.ndarray] = {}
        subs = []
        for i, s in enumerate(state):
            a, st = pack_state(s, f"{prefix}/{i}")
            arrays.update(a)
            subs.append(st)
        return arrays, {"kind": "list", "items": subs}
    if isinstance(state, dict):
        arrays = {}
        subs = {}
        for k, s in state.items():
            a, st = pack_state(s, f"{prefix}/{k}")
            arrays.update(a)
            subs[str(k)] = st
        return arrays, {"kind": "dict", "items": subs}
    raise TypeError(f"cannot store a state of type {type(state).__name__}")


def unpack_state(arrays: dict[str, np.ndarray], structure: Any, prefix: str) -> Any:
    kind = structure["kind"]
    if kind == "array":
        return np.array(arrays[prefix])
    if kind == "list":
        return [unpack_state(arrays, st, f"{prefix}/{i}") for i, st in enumerate(structure["items"])]
    if kind == "dict":
        return {k: unpack_state(arrays, st, f"{prefix}/{k}") for k, st in structure["items"].items()}
    raise ModelFileError(f"unknown state structure {kind!r}.")


# --- the navigation model -------------------------------------------------------------------
def save_model(model: Any, path: str | Path) -> None:
    """Write a trained ``NavigationModel`` to ``path`` (atomic)."""
    model.check_fitted()
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {
        "config": model.config.model_dump(mode="json"),
        "mode": model.mode,
        "k1": model.k1,
        "features": model.feature_set,
        "partner": model.partner,
        "mean_speed": model.mean_speed_,
        "mean_speed_h": model.mean_speed_h_,
        "reference_height": model.reference_height_,
        "training_heights": model.training_heights_,
        "block_shares": model.block_shares_,
        "summary": model.summary_,
    }
    if model.uses_codes:
        arrays.update({f"extractor/{k}": v for k, v in model.extractor_arrays_.items()})
        meta["extractor"] = model.extractor_meta_
    elm = model.readout_.elm
    arrays.update({f"elm/{k}": v for k, v in elm.to_arrays().items()})
    meta["elm"] = elm.metadata()
    meta["readout_info"] = model.readout_.info
    if model.readout_.shrink is not None:
        arrays["readout/shrink"] = np.asarray(model.readout_.shrink, float)
    if model.readout_.gate is not None:
        arrays["readout/gate"] = np.asarray(model.readout_.gate, float)
    arrays.update({f"classifier/{k}": v for k, v in model.classifier_.to_arrays().items()})
    meta["classifier"] = model.classifier_.metadata()
    arrays["mean_motion"] = np.asarray(model.mean_motion_)
    arrays["mean_motion_h"] = np.asarray(model.mean_motion_h_)
    if model.annealing_history_ is not None:
        arrays.update({f"history/{k}": np.asarray(v) for k, v in model.annealing_history_.items()})
    save_container(path, arrays, meta, MODEL_FORMAT, MODEL_VERSION)


#: settings added after model files of this version were first written, with the value those files were trained
#: with: a file without the key gets this one, not today's default (which changed: docs/decisions.md, "The default
#: flow: no pull, the ground's own prior"). Keys that every file has keep the file's own value anyway.
LEGACY_DEFAULTS: dict[tuple[str, ...], Any] = {("motion", "patch_size"): None, ("motion", "patch_stride"): None}


def _with_legacy_defaults(config: Any) -> Any:
    """``config`` (a model file's configuration) with every ``LEGACY_DEFAULTS`` key it lacks set to its value there."""
    if not isinstance(config, dict):
        return config
    for path, value in LEGACY_DEFAULTS.items():
        node = config
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if isinstance(node, dict) and path[-1] not in node:
            node[path[-1]] = value
    return config


def load_model(path: str | Path, cls: type | None = None) -> Any:
    """Read a model file written by ``save_model`` (``allow_pickle=False``: it runs no code); a file of
    another format or version, damaged or incomplete, raises ``ModelFileError`` with one sentence."""
    from pydantic import ValidationError

    from sparsenav.config import RootConfig
    from sparsenav.models.elm import OrthogonalIncrementalELM
    from sparsenav.models.infoextreme import BoostedInformationExtremeClassifier
    from sparsenav.training.readout import ReadOut

    if cls is None:
        from sparsenav.training.model import NavigationModel as cls
    arrays, meta = load_container(path, MODEL_FORMAT, MODEL_VERSION, what="model")
    try:
        cfg = RootConfig.model_validate(_with_legacy_defaults(meta["config"]))
    except (ValidationError, KeyError):
        raise ModelFileError(f"The model file {path} holds an invalid configuration.") from None

    def sub(prefix: str) -> dict[str, np.ndarray]:
        return {k[len(prefix) + 1 :]: v for k, v in arrays.items() if k.startswith(prefix + "/")}

    m = cls(cfg)
    try:
        if m.uses_codes:
            from sparsenav.features.network import ConvSparseExtractor

            m.extractor_arrays_, m.extractor_meta_ = sub("extractor"), meta["extractor"]
            m.extractor_ = ConvSparseExtractor.from_arrays(cfg.extractor, m.extractor_arrays_, m.extractor_meta_)
        elm = OrthogonalIncrementalELM.from_arrays(sub("elm"), meta["elm"])
        shrink = arrays.get("readout/shrink")
        if m.mode == "corrector" and shrink is None:
            raise KeyError("readout/shrink")
        gate = arrays.get("readout/gate")
        if m.prior is not None and (shrink is None or gate is None):
            raise KeyError("readout/gate")
        m.readout_ = ReadOut(elm=elm, shrink=None if shrink is None else np.asarray(shrink, float),
                             info=meta.get("readout_info", {}), gate=None if gate is None else np.asarray(gate, float))
        m.classifier_ = BoostedInformationExtremeClassifier.from_arrays(sub("classifier"), meta["classifier"])
        m.mean_speed_ = float(meta["mean_speed"])
        m.mean_motion_ = np.asarray(arrays["mean_motion"], float)
        m.mean_speed_h_ = float(meta["mean_speed_h"])
        m.mean_motion_h_ = np.asarray(arrays["mean_motion_h"], float)
        m.reference_height_ = float(meta["reference_height"])
        m.training_heights_ = dict(meta["training_heights"])
        m.block_shares_ = dict(meta.get("block_shares", {}))
        m.summary_ = meta.get("summary", {})
    except KeyError as e:
        raise ModelFileError(f"The model file {path} is incomplete (missing {e}).") from None
    m.annealing_history_ = sub("history") or None
    return m

