"""The data lines of a small text file: one reader for every line-oriented input.

Pose files, KITTI ``times.txt`` and ``calib.txt``, TUM RGB-D image lists, ASL ``data.csv``
files and label files are all "one record per line, blank lines (and ``#`` comments)
ignored, an error names the file and the line". :func:`read_lines` reads such a file once
and returns :class:`DataLines`::

    lines = read_lines(path, "Heights file")
    for k, text in lines:                          # 1-based line number, stripped text
        frame, height = lines.numbers(k, text, 2, "frame height_m")
        if height <= 0:
            raise lines.error(k, f"height {height!r} is not positive.")

Decisions:

- the whole file is read at once (these files are small), so a missing or unreadable file
  fails at :func:`read_lines`, before any record is used;
- lines are split as :meth:`str.splitlines` splits them and numbered from 1; a line is
  skipped when it is blank after :meth:`str.strip`, or when its stripped text starts with
  ``comment`` (``None``: no comments, for formats whose tools do not allow them, such as
  KITTI pose files); a comment after data on a line is not removed;
- a missing file is ``DataError("{what} {path} does not exist.")``; with ``check_text`` an
  undecodable file is ``"{what} {path} is not a text file."`` and an unreadable one
  ``"{what} {path} cannot be read (reason)."``; without it the file is decoded with
  ``errors`` (default ``"replace"``) and an ``OSError`` propagates;
- errors about a line read ``"{path}:{line}: message"`` (:meth:`DataLines.error`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sparsenav.errors import DataError

__all__ = ["DataLines", "read_lines"]


class DataLines:
    """The data lines of one text file, as read by :func:`read_lines`.

    Iterating yields ``(line number, stripped text)`` pairs in file order.

    Parameters
    ----------
    path : Path
        The file (it names the file in error messages).
    lines : list of (int, str)
        Its data lines: 1-based number and stripped text.
    """

    def __init__(self, path: Path, lines: list[tuple[int, str]]) -> None:
        self.path = path
        self._lines = lines

    def __iter__(self) -> Iterator[tuple[int, str]]:
        return iter(self._lines)

    def __len__(self) -> int:
        return len(self._lines)

    def __bool__(self) -> bool:
        return bool(self._lines)

    def fields(self, sep: str | None = None) -> Iterator[tuple[int, list[str]]]:
        """``(line number, fields)`` of every data line.

        Parameters
        ----------
        sep : str, optional
            None: split at runs of whitespace; otherwise at ``sep`` (e.g. ``","``), each field
            stripped (empty fields are kept).
        """
        for k, text in self._lines:
            yield k, (text.split() if sep is None else [f.strip() for f in text.split(sep)])

    def error(self, lineno: int, message: str) -> DataError:
        """A ``DataError`` that names the file and the line: ``"{path}:{lineno}: {message}"``.

        Returned, not raised, so the caller writes ``raise lines.error(k, "...")``.
        """
        return DataError(f"{self.path}:{lineno}: {message}")

    def numbers(self, lineno: int, text: str, n: int, fmt: str) -> np.ndarray:
        """Exactly ``n`` finite numbers of one line, separated by whitespace and/or commas.

        Parameters
        ----------
        lineno : int
            The line's number (for the messages).
        text : str
            The line's text.
        n : int
            How many numbers the line must hold.
        fmt : str
            What they are, for the message (e.g. ``"timestamp tx ty tz qx qy qz qw"``).

        Returns
        -------
        (n,) float64 array

        Raises
        ------
        DataError
            ``"expected {n} numbers ({fmt}), found {m}."``, ``"not a number in '...'."``
            (the first 60 characters) or ``"non-finite value (nan or inf)."``, after the
            file and line.
        """
        fields = text.replace(",", " ").split()
        if len(fields) != n:
            raise self.error(lineno, f"expected {n} numbers ({fmt}), found {len(fields)}.")
        try:
            vals = np.array([float(f) for f in fields])
        except ValueError:
            raise self.error(lineno, f"not a number in {text.strip()[:60]!r}.") from None
        if not np.all(np.isfinite(vals)):
            raise self.error(lineno, "non-finite value (nan or inf).")
        return vals


def read_lines(path: str | os.PathLike, what: str = "File", *, comment: str | None = "#", encoding: str = "utf-8",
               errors: str = "replace", check_text: bool = False) -> DataLines:
    """Read the data lines of a text file (module docstring).

    Parameters
    ----------
    path : str or path-like
        The file.
    what : str
        What the file is, as the start of a sentence: ``"Pose file"``, ``"The label file"``.
    comment : str or None
        Lines whose stripped text starts with it are skipped; None: only blank lines are.
    encoding : str
        Text encoding (``"utf-8-sig"`` drops a byte-order mark).
    errors : str
        How undecodable bytes are handled (``str.decode``); ignored with ``check_text``.
    check_text : bool
        Decode strictly, and report an undecodable or unreadable file as a ``DataError``.

    Returns
    -------
    DataLines

    Raises
    ------
    DataError
        When the file does not exist (or, with ``check_text``, is no text or cannot be read).
    """
    p = Path(path)
    if not p.is_file():
        raise DataError(f"{what} {p} does not exist.")
    if check_text:
        try:
            text = p.read_text(encoding=encoding, errors="strict")
        except UnicodeDecodeError:
            raise DataError(f"{what} {p} is not a text file.") from None
        except OSError as e:
            raise DataError(f"{what} {p} cannot be read ({e.strerror or e}).") from None
    else:
        text = p.read_text(encoding=encoding, errors=errors)
    out = []
    for k, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        if not s or (comment is not None and s.startswith(comment)):
            continue
        out.append((k, s))
    return DataLines(p, out)
