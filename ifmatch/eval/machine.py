"""The one record of the machine a result came from (``results.json`` of ``ifmatch evaluate``, the benches)."""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata
from pathlib import Path
from typing import Any

from .. import __version__

__all__ = ["machine_info"]

#: Packages whose versions change numbers or timings.
VERSIONED_PACKAGES = ("numpy", "scipy", "torch", "potpourri3d", "pyFM")


def _cpuinfo() -> tuple[str | None, int | None, int | None]:
    """CPU model, physical cores and logical CPUs from ``/proc/cpuinfo`` (None where it cannot be read)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None, None, None
    model, physical, logical = None, set(), 0
    for block in text.strip().split("\n\n"):
        fields = {}
        for line in block.splitlines():
            if ":" in line:
                k, v = line.split(":", 1)
                fields[k.strip().lower()] = v.strip()
        if "processor" in fields:
            logical += 1
            physical.add((fields.get("physical id"), fields.get("core id")))
        model = model or fields.get("model name") or fields.get("hardware") or fields.get("cpu model")
    return model, (len(physical) or None), (logical or None)


def machine_info() -> dict[str, Any]:
    """Facts that tell results from different machines apart.

    Returns
    -------
    dict
        ``hostname``, ``platform``, ``python``; ``cpu_model``, ``physical_cores``, ``logical_cpus`` (from
        ``/proc/cpuinfo``), ``cpu_count`` and ``os_cpu_count`` (both ``os.cpu_count()``), ``usable_cpus`` (the
        affinity mask); ``ifmatch`` (package version), ``versions`` of :data:`VERSIONED_PACKAGES`,
        ``omp_num_threads``; ``gpu`` when torch is already imported and sees a CUDA device (torch is not
        imported here: that costs seconds).
    """
    model, physical, logical = _cpuinfo()
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    versions = {}
    for pkg in VERSIONED_PACKAGES:
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    info: dict[str, Any] = {
        "hostname": platform.node(), "platform": platform.platform(), "python": platform.python_version(),
        "cpu_model": model or platform.processor() or "unknown", "physical_cores": physical,
        "logical_cpus": logical, "cpu_count": os.cpu_count(), "os_cpu_count": os.cpu_count(),
        "usable_cpus": usable, "ifmatch": __version__, "versions": versions,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
    }
    torch = sys.modules.get("torch")
    if torch is not None:
        try:
            if torch.cuda.is_available():
                info["gpu"] = torch.cuda.get_device_name(0)
        except Exception:  # noqa: BLE001 - optional information only
            pass
    return info
