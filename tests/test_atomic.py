"""Atomically written files get the permissions a plain ``open()`` would give them."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from sparsenav.io.atomic import atomic_save_npz, atomic_write_json, atomic_write_text

pytestmark = pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")


@pytest.fixture
def umask():
    old = os.umask(0o022)
    try:
        yield lambda m: os.umask(m)
    finally:
        os.umask(old)


def _mode(p) -> int:
    return stat.S_IMODE(os.stat(p).st_mode)


@pytest.mark.parametrize("mask", [0o022, 0o002, 0o077, 0o027])
def test_new_files_follow_the_umask(tmp_path, umask, mask):
    umask(mask)
    plain = tmp_path / "plain.txt"
    with open(plain, "w") as fh:
        fh.write("x")
    atomic_write_text(tmp_path / "a.txt", "x")
    atomic_write_json(tmp_path / "a.json", {"a": 1})
    atomic_save_npz(tmp_path / "a.npz", x=np.zeros(3))
    for name in ("a.txt", "a.json", "a.npz"):
        assert _mode(tmp_path / name) == _mode(plain) == 0o666 & ~mask, name


def test_a_replaced_file_keeps_its_mode(tmp_path, umask):
    p = tmp_path / "report.md"
    p.write_text("old")
    p.chmod(0o640)
    atomic_write_text(p, "new")
    assert p.read_text() == "new" and _mode(p) == 0o640
