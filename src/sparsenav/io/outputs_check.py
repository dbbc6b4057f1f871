"""Check, before any work starts, that a command can write every one of its outputs.

Every command that writes calls ``check_outputs`` first, with its output folders and
files, so that no ORB run, training or streaming is wasted on an output that cannot be
written. Nothing is created: a folder that does not exist yet must be creatable (its
nearest existing ancestor is a folder with write permission), a folder that exists must
be a folder we may write in, a file must not be an existing folder and its folder must
be writable or creatable. A file that exists is fine: it is replaced atomically.

Each problem is a ``UsageError`` (exit code 2) naming the option and the path.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from pathlib import Path
from typing import Union

from sparsenav.errors import UsageError

__all__ = ["check_outputs"]

#: ``(option, path)``: the option that named the path (for the message) and the path, or None
Entry = tuple[str, Union[str, "os.PathLike[str]", None]]


def _nearest_existing(p: Path) -> Path:
    q = p
    while not os.path.lexists(q):
        parent = q.parent
        if parent == q:
            break
        q = parent
    return q


def _writable(folder: Path) -> bool:
    return os.access(folder, os.W_OK | os.X_OK)


def _check_folder(option: str, p: Path, what: str) -> None:
    """``p`` is (or can become) a folder we may create files in; ``what`` names it in messages."""
    if os.path.lexists(p):
        if not p.is_dir():
            raise UsageError(f"{what} is an existing file, not a folder; name a folder (it is created when missing).")
        if not _writable(p):
            raise UsageError(f"{what} cannot be written: no permission to write in {p}.")
        return
    anc = _nearest_existing(p)
    if not anc.is_dir():
        raise UsageError(f"{what} cannot be created: {anc} is a file, not a folder.")
    if not _writable(anc):
        raise UsageError(f"{what} cannot be created: no permission to write in {anc}.")


def check_outputs(folders: Iterable[Entry] = (), files: Iterable[Entry] = ()) -> None:
    """Raise ``UsageError`` unless every ``(option, path)`` can be written; ``None`` paths are skipped.

    ``folders``: output folders (created later by the command). ``files``: output files,
    including the fixed names a command writes inside its output folder.
    """
    for option, path in folders:
        if path is None:
            continue
        p = Path(path)
        _check_folder(option, p, f"{option} {p}")
    for option, path in files:
        if path is None:
            continue
        p = Path(path)
        if p.is_dir():
            raise UsageError(f"{option} {p} is a folder, not a file; name a file to write.")
        parent = p.parent
        if os.path.lexists(parent) and not parent.is_dir():
            raise UsageError(f"{option} {p} cannot be created: {parent} is a file, not a folder.")
        _check_folder(option, parent, f"{option} {p}")
