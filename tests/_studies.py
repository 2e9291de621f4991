"""Shared by the studies' tests: a one-variant benchmark of the session's humans, tiny training/fit budgets, and
``python -m ifmatch.bench`` run as a user runs it."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from ifmatch.data.variants import make_variants

TINY_TRAIN = ["train.max_steps=4", "train.max_minutes=none", "train.checkpoint_every=100"]
TINY_INFER = ["infer.stage1_steps=3", "infer.stage2_steps=3", "infer.n_points=128", "infer.retrieval_points=64"]
BENCH_ENV = {**os.environ, "OMP_NUM_THREADS": "1", "IFMATCH_MODE": "quick"}
HANG_GUARD_S = 1800  # a hang guard only (a loaded 2-core machine took over 300 s once), never a timing


@pytest.fixture(scope="module")
def tiny_bench(humans_dir, tmp_path_factory):
    """A benchmark with the ``noisy_cloud`` variant (400 points) of ``humans_dir``'s test bodies."""
    d = tmp_path_factory.mktemp("exp_bench")
    make_variants(humans_dir, d, 0, variants=["noisy_cloud"], noisy_cloud={"n_points": 400})
    return d


def run_bench(*argv: str) -> dict:
    """``python -m ifmatch.bench ARGV`` in a subprocess: exit status 0, and its last line's JSON record."""
    r = subprocess.run([sys.executable, "-m", "ifmatch.bench", *argv], capture_output=True, text=True,
                       env=BENCH_ENV, timeout=HANG_GUARD_S)
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads(r.stdout.strip().splitlines()[-1])
    assert rec["machine"]["os_cpu_count"] == os.cpu_count()
    return rec
