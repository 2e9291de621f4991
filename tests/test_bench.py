"""Smoke test of ``python -m ifmatch.bench preprocess --tiny``: the last line is the JSON record."""

import json
import os
import subprocess
import sys

from ifmatch.bench import BENCHMARKS, build_parser, machine_info


def test_parser_and_registry():
    assert "preprocess" in BENCHMARKS
    args = build_parser().parse_args(["preprocess", "--tiny", "--repeats", "1"])
    assert args.benchmark == "preprocess" and args.tiny and args.repeats == 1
    m = machine_info()
    assert m["os_cpu_count"] == os.cpu_count() and m["logical_cpus"] >= 1


def test_preprocess_tiny_last_line_is_json():
    env = {**os.environ, "OMP_NUM_THREADS": "1", "IFMATCH_MODE": "quick"}
    r = subprocess.run([sys.executable, "-m", "ifmatch.bench", "preprocess", "--tiny"], capture_output=True,
                       text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads(r.stdout.strip().splitlines()[-1])
    assert rec["benchmark"] == "preprocess" and rec["tiny"] is True
    assert rec["seconds_per_shape"] > 0 and rec["bodies_per_second"] > 0 and rec["bodies_note"]
    assert rec["mesh_vertices"] == 13348 and rec["sdf_method"] == "exact"
    assert 0 < rec["inside_fraction"] < 1
    assert rec["machine"]["os_cpu_count"] == os.cpu_count() and "torch_threads" in rec
