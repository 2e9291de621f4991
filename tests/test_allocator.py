"""ifmatch.allocator: glibc keeps freed memory, so a repeated large allocation stops faulting its pages in."""

import os
import subprocess
import sys
import textwrap

import pytest

from ifmatch import allocator

# a child process: a training step's pattern (eight 16 MB tensors alive at once, then all freed), ten times;
# print the minor page faults the last ten cost
CHILD = textwrap.dedent("""
    import resource, sys, torch
    from ifmatch.allocator import retain_freed_memory
    on = retain_freed_memory() if sys.argv[1] == "on" else False
    def churn():
        for _ in range(10):
            step = [torch.ones(4 << 20) for _ in range(8)]
            del step
    churn()
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    churn()
    print(int(on), resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
""")


def _faults(mode: str) -> tuple[int, int]:
    env = {k: v for k, v in os.environ.items() if k not in ("LD_PRELOAD", allocator.ENV_VAR)}
    # glibc's thresholds adapt to the heap's layout, which address-space randomisation varies from run to run:
    # start the child from fixed ones that trim (glibc's own initial values), so that "off" faults every time
    env.update(MALLOC_MMAP_THRESHOLD_="131072", MALLOC_TRIM_THRESHOLD_="131072")
    out = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True, env=env, check=True)
    on, faults = out.stdout.split()
    return int(on), int(faults)


@pytest.mark.skipif(allocator._glibc() is None and not os.environ.get("LD_PRELOAD"), reason="needs glibc")
def test_retained_memory_is_reused_without_page_faults():
    on, faults_on = _faults("on")
    off, faults_off = _faults("off")
    assert on == 1 and off == 0
    # without it every 16 MB tensor is mapped afresh and its pages fault in again (4,096 per tensor); with it
    # (mallopt overrides the thresholds the process started with) the heap keeps them
    assert faults_off > 10 * 8 * 4096 * 0.9
    assert faults_on < faults_off / 10


def test_switched_off_by_the_environment_and_applied_once(monkeypatch):
    monkeypatch.setattr(allocator, "_applied", None)
    monkeypatch.setenv(allocator.ENV_VAR, "0")
    assert allocator.retain_freed_memory() is False
    monkeypatch.delenv(allocator.ENV_VAR)
    assert allocator.retain_freed_memory() is False  # decided once per process
    monkeypatch.setattr(allocator, "_applied", None)
    monkeypatch.setenv("LD_PRELOAD", "/usr/lib/libjemalloc.so.2")  # another allocator keeps memory itself
    assert allocator.retain_freed_memory() is False
