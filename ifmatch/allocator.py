"""Keep freed memory in the process instead of handing it back to the kernel after every training step.

A training step allocates and frees the same few hundred megabytes of tensors each time (the DeFieldNet values
and tangents, their gradients). glibc's ``malloc`` trims the top of its heap as soon as more than
``M_TRIM_THRESHOLD`` is free there and maps large blocks with ``mmap``, so the next step faults the same pages
in again: about 12,000 page faults per cpu-preset step, measured with ``getrusage``. :func:`retain_freed_memory`
raises the trim threshold, pads heap growth and fixes the ``mmap`` threshold (``mallopt``), which brings that
to under 1,000 for no change in peak memory (the heap stays at the step's peak, which it reaches anyway).

It changes nothing but where freed memory waits, so results are bit-identical. Only glibc (Linux) has
``mallopt``; elsewhere, or with another allocator preloaded (``LD_PRELOAD`` jemalloc / tcmalloc, which keep
freed memory themselves), it does nothing and returns ``False``. ``IFMATCH_RETAIN_MEMORY=0`` turns it off.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

__all__ = ["retain_freed_memory", "ENV_VAR", "M_TRIM_THRESHOLD", "M_TOP_PAD", "M_MMAP_THRESHOLD"]

ENV_VAR = "IFMATCH_RETAIN_MEMORY"
# mallopt parameter numbers (glibc malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
# glibc refuses an mmap threshold above HEAP_MAX_SIZE / 2 (32 MiB on 64-bit)
_MMAP_MAX = 32 << 20

_applied: bool | None = None


def _glibc():
    if not sys.platform.startswith("linux") or os.environ.get("LD_PRELOAD"):
        return None
    name = ctypes.util.find_library("c") or "libc.so.6"
    try:
        libc = ctypes.CDLL(name)
        libc.gnu_get_libc_version  # only glibc has it (musl does not)
        return libc
    except (OSError, AttributeError):
        return None


def retain_freed_memory(trim_mb: int = 1024, top_pad_mb: int = 64, mmap_threshold_mb: int = 32) -> bool:
    """Tell glibc's ``malloc`` to keep up to ``trim_mb`` of freed memory, grow its heap ``top_pad_mb`` at a time
    and serve blocks under ``mmap_threshold_mb`` (at most 32) from the heap; once per process.

    Returns
    -------
    bool : whether the settings are in force (``False`` off glibc, under ``LD_PRELOAD``, or with
    ``IFMATCH_RETAIN_MEMORY=0``).
    """
    global _applied
    if _applied is not None:
        return _applied
    if os.environ.get(ENV_VAR, "1").strip() == "0":
        _applied = False
        return False
    libc = _glibc()
    if libc is None:
        _applied = False
        return False
    mmap = min(int(mmap_threshold_mb) << 20, _MMAP_MAX)
    ok = all(libc.mallopt(p, v) == 1 for p, v in ((M_TRIM_THRESHOLD, int(trim_mb) << 20),
                                                   (M_TOP_PAD, int(top_pad_mb) << 20), (M_MMAP_THRESHOLD, mmap)))
    _applied = bool(ok)
    return _applied
