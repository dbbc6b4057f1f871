"""One-file container: numpy arrays + JSON metadata in a single ``.npz``.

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

__all__ = ["save_container", "load_container", "pack_state", "unpack_state"]

_META = "__meta__"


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
