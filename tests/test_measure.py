"""ifmatch.studies.measure: the load, peak memory and thread count every bench record carries."""

import resource

import torch

from ifmatch.studies.measure import loadavg, peak_rss_gb, sync, torch_threads


def test_threads_and_load():
    assert torch_threads() == torch.get_num_threads() >= 1
    la = loadavg()
    assert la is None or (len(la) == 3 and all(v >= 0 for v in la))
    sync("cpu")  # nothing to wait for on the CPU


def test_peak_memory():
    blob = bytearray(64 * 1024 ** 2)  # 64 MiB touched: the peak is at least that much above nothing
    blob[::4096] = b"x" * len(blob[::4096])
    assert peak_rss_gb() >= 64 / 1024
    assert peak_rss_gb() == resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
