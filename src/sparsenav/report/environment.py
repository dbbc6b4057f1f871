"""The machine and the package versions a report was made with (also used by ``bench``)."""

from __future__ import annotations

import os
import platform
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["machine_info", "package_versions"]

_PACKAGES = ["sparsenav", "numpy", "scipy", "numba", "scikit-learn", "opencv-python-headless", "pydantic",
             "typer", "matplotlib", "dask", "tqdm", "pyyaml"]


def machine_info() -> dict[str, Any]:
    """Platform, CPU model (from /proc/cpuinfo) and core count."""
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        avail = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        avail = os.cpu_count()
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = round(int(line.split()[1]) / 1024 / 1024, 1)
    except OSError:
        pass
    return {"platform": platform.platform(), "python": platform.python_version(), "cpu": cpu or "unknown",
            "cores": os.cpu_count(), "cores_available": avail, "memory_gib": mem}


def package_versions() -> dict[str, str]:
    """Installed version of each package the report names ("not installed" otherwise)."""
    out = {}
    for p in _PACKAGES:
        try:
            out[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            out[p] = "not installed"
    return out
