"""ifmatch.studies.machine: the machine record of every bench, against what os and /proc say."""

import os
import resource

from ifmatch.studies.machine import loadavg, machine_info, peak_rss_gb, torch_threads


def test_machine_record_matches_the_os():
    m = machine_info()
    assert m["os_cpu_count"] == os.cpu_count() and m["logical_cpus"] >= 1
    assert 1 <= m["usable_cpus"] <= os.cpu_count()
    assert m["physical_cores"] is None or 1 <= m["physical_cores"] <= m["logical_cpus"]
    assert torch_threads() >= 1


def test_load_and_peak_memory():
    la = loadavg()
    assert la is None or (len(la) == 3 and all(v >= 0 for v in la))
    blob = bytearray(64 * 1024 ** 2)  # 64 MiB touched: the peak is at least that much above nothing
    blob[::4096] = b"x" * len(blob[::4096])
    assert peak_rss_gb() >= 64 / 1024
    assert peak_rss_gb() == resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024 ** 2
