"""numba cache hygiene (sparsenav._jit_cache)."""

import os
import re
from pathlib import Path

import sparsenav
from sparsenav._jit_cache import KERNEL_MODULES, drop_stale_caches, sources_stamp

PKG = Path(sparsenav.__file__).resolve().parent


def test_the_kernel_module_list_is_complete():
    found = sorted(str(p.relative_to(PKG)) for p in PKG.rglob("*.py") if re.search(r"^@njit", p.read_text(), re.M))
    assert found == sorted(KERNEL_MODULES)


def _fake_package(tmp_path: Path) -> Path:
    root = tmp_path / "pkg"
    for rel in KERNEL_MODULES:
        f = root / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text("# kernel\n")
        (f.parent / "__pycache__").mkdir(exist_ok=True)
        (f.parent / "__pycache__" / f"{f.stem}._k-1.py311.nbi").write_text("index")
        (f.parent / "__pycache__" / f"{f.stem}._k-1.py311.1.nbc").write_text("code")
        (f.parent / "__pycache__" / f"{f.stem}.cpython-311.pyc").write_text("bytecode")
    return root


def test_caches_are_dropped_when_a_kernel_source_changes_and_kept_otherwise(tmp_path):
    root = _fake_package(tmp_path)
    nb = lambda: sorted(p.name for p in root.glob("**/__pycache__/*.nb?"))  # noqa: E731
    assert drop_stale_caches(root) is True and nb() == []  # no stamp yet: dropped, stamp written
    assert (root / "__pycache__" / "numba-sources.stamp").read_text() == sources_stamp(root)
    assert len(list(root.glob("**/*.pyc"))) == len(KERNEL_MODULES)  # only numba's files go
    cache = root / "features" / "__pycache__" / "_network_kernels._k-1.py311.nbi"
    cache.write_text("index")
    assert drop_stale_caches(root) is False and cache.exists()  # unchanged sources: kept
    omp = root / "features" / "_omp_kernels.py"
    st = omp.stat()
    os.utime(omp, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # only the callee's file changes
    assert drop_stale_caches(root) is True and not cache.exists()
    assert drop_stale_caches(root) is False
