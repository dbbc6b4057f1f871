"""Keep numba's on-disk caches of sparsenav's kernels consistent after an update.

numba (``cache=True``) stamps each module's cache with that module's own source file only
(modification time and size). A kernel that calls a kernel of another module has the callee
compiled into its own cache entry; after an update that changes only the callee's file, the
caller's entry still holds the old callee: the caller silently runs the old code, and when
the new module's data (tables, work arrays) changed layout it can crash the process (seen
during development: "Fatal Python error: Aborted" in layer 1 after a change to the OMP kernels). That happens with an editable install after a
``git pull`` (the quick start's setup), where unchanged files keep their caches.

So before the kernels are imported, :func:`drop_stale_caches` compares a stamp of all the
package's kernel modules (path, modification time, size) with the one stored beside the
caches and, when it differs, deletes the package's numba cache files (``*.nbi``, ``*.nbc``
under its ``__pycache__`` folders): the next call recompiles, as after a fresh install. Only
this package's own cache files are touched; a read-only install (numba then caches elsewhere,
and an update rewrites every file) is left alone.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["KERNEL_MODULES", "drop_stale_caches", "sources_stamp"]

_PACKAGE = Path(__file__).resolve().parent

#: the modules with numba kernels (``@njit``), relative to the package; a test checks the list
KERNEL_MODULES = ("data/_area_kernel.py", "features/_network_kernels.py", "features/_omp_kernels.py", "features/gscng.py")

_STAMP = "__pycache__/numba-sources.stamp"


def sources_stamp(root: Path = _PACKAGE) -> str:
    """A digest of the kernel modules' paths, modification times and sizes."""
    h = hashlib.sha256()
    for rel in KERNEL_MODULES:
        try:
            st = (root / rel).stat()
            h.update(f"{rel}\0{st.st_mtime_ns}\0{st.st_size}\n".encode())
        except OSError:
            h.update(f"{rel}\0missing\n".encode())
    return h.hexdigest()


def drop_stale_caches(root: Path = _PACKAGE) -> bool:
    """Delete the package's numba cache files when the kernel sources changed since the last
    check; True when they were dropped. Never raises (a cache is an optimisation)."""
    try:
        stamp = sources_stamp(root)
        path = root / _STAMP
        try:
            if path.read_text() == stamp:
                return False
        except OSError:
            pass
        if not os.access(root, os.W_OK):
            return False
        for pattern in ("*.nbi", "*.nbc"):
            for f in root.glob(f"**/__pycache__/{pattern}"):
                try:
                    f.unlink()
                except OSError:
                    pass
        path.parent.mkdir(exist_ok=True)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        tmp.write_text(stamp)
        os.replace(tmp, path)
        return True
    except OSError:
        return False
