"""The machine a bench ran on, and what it did meanwhile: CPU model and cores, load average, peak memory.

Every bench record carries :func:`machine_info` and ``torch_threads`` so that figures from different machines
can be told apart, and its load average before and after (other jobs on the machine skew timings).
"""

from __future__ import annotations

import os
import platform
import resource
import sys
from pathlib import Path
from typing import Any

import torch

__all__ = ["machine_info", "torch_threads", "loadavg", "peak_rss_gb", "sync"]


def machine_info() -> dict[str, Any]:
    """CPU model, physical cores and logical CPUs (``/proc/cpuinfo``), ``os.cpu_count()``, usable CPUs."""
    model, physical, logical = None, set(), 0
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        text = ""
    for block in text.strip().split("\n\n"):
        fields = {}
        for line in block.splitlines():
            if ":" in line:
                k, v = line.split(":", 1)
                fields[k.strip()] = v.strip()
        if "processor" in fields:
            logical += 1
            model = model or fields.get("model name")
            physical.add((fields.get("physical id"), fields.get("core id")))
    try:
        usable = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        usable = os.cpu_count()
    return {
        "cpu_model": model or platform.processor() or None,
        "physical_cores": len(physical) or None,
        "logical_cpus": logical or None,
        "os_cpu_count": os.cpu_count(),
        "usable_cpus": usable,
        "python": platform.python_version(),
    }


def torch_threads() -> int:
    """Threads of torch's intra-op pool in this process."""
    return int(torch.get_num_threads())


def loadavg() -> list[float] | None:
    """The 1, 5 and 15 minute load averages (None where the platform has none)."""
    try:
        return [round(float(v), 2) for v in os.getloadavg()]
    except OSError:
        return None


def peak_rss_gb() -> float:
    """Peak resident set size of this process (``resource.getrusage(RUSAGE_SELF).ru_maxrss``, KiB on Linux)."""
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if sys.platform == "darwin":  # bytes there
        kb /= 1024
    return float(kb) / 1024 ** 2


def sync(device: str) -> None:
    """Wait for the device's queued work (CUDA), so that a wall-clock reading covers it."""
    if str(device).startswith("cuda"):
        torch.cuda.synchronize()
