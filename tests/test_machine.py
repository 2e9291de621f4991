"""The one machine record: what both former copies (eval.benchmark's and studies.bench's) reported."""

import os

from ifmatch.eval.machine import machine_info


def test_machine_info_has_the_fields_of_both_former_records():
    m = machine_info()
    # eval.benchmark's results.json fields
    for k in ("hostname", "platform", "python", "cpu_model", "cpu_count", "ifmatch", "versions", "omp_num_threads"):
        assert k in m, k
    # studies.bench's fields
    for k in ("physical_cores", "logical_cpus", "os_cpu_count", "usable_cpus"):
        assert k in m, k
    assert m["os_cpu_count"] == m["cpu_count"] == os.cpu_count()
    assert m["cpu_model"] and m["logical_cpus"] >= 1 and 1 <= m["usable_cpus"] <= os.cpu_count()
    assert "numpy" in m["versions"]
