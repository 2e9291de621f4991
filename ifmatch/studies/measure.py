"""What every bench measures beside its own figures: the load average, peak memory, torch's threads, and a
device sync before a clock is read.

With the machine record (:func:`ifmatch.eval.machine.machine_info`) they tell figures from different machines
and loads apart.
"""

from __future__ import annotations

import os
import resource
import sys

import torch

__all__ = ["torch_threads", "loadavg", "peak_rss_gb", "sync"]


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
