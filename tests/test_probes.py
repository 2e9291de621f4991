"""A fast subset of ``data_scripts/probe_inputs.py`` (the probe table, docs/probes.md) for CI.

The probes run as the script runs them (``data_scripts/probe_harness.py``): the command line's ``main`` in a
forked child with its own stderr, judged by the same rule (exit 2 and one stderr line without a traceback or
Python's internals). Covered here: a malicious checkpoint pickle, truncated OFF / PLY files, ``--out`` equal
to an input, and the tracebacks of issue 15 item 6. No model is trained and no fit runs: each probe must stop
at its first check.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "data_scripts"))

from _meshes import ellipsoid_body  # noqa: E402
from probe_files import off_bytes, ply_ascii_bytes  # noqa: E402
from probe_harness import Outcome, fork_run, one_line_error, run_api, run_cli  # noqa: E402

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="the probes fork")
needs_checkpoint = pytest.mark.skipif(importlib.util.find_spec("ifmatch.checkpoint") is None,
                                      reason="checkpoint format 2 (ifmatch/checkpoint.py) not in this checkout")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from ifmatch import cli

    cli.build_parser()  # import every command once, before the forks
    d = tmp_path_factory.mktemp("probes")
    v, f = ellipsoid_body()
    (d / "a.off").write_bytes(off_bytes(v, f))
    (d / "b.off").write_bytes(off_bytes(v * 1.1, f))
    lines = off_bytes(v, f).decode().splitlines(keepends=True)
    (d / "cut_faces.off").write_bytes("".join(lines[: 2 + len(v) + len(f) // 2]).encode())
    head, body = ply_ascii_bytes(v, f).decode().split("end_header\n")
    (d / "rows.ply").write_bytes((head + "end_header\n" + "".join(body.splitlines(keepends=True)[:400])).encode())
    humans = d / "humans"
    (humans / "meshes").mkdir(parents=True)
    (humans / "meshes" / "s0.off").write_bytes(off_bytes(v, f))
    (humans / "split.json").write_text(json.dumps({"train": ["s0"], "test": ["s0"]}))
    return d


def test_rule_rejects_tracebacks_and_accepts_one_line(files):
    def boom() -> int:
        raise ValueError("not enough values to unpack")

    tb = fork_run(boom, files)
    assert tb.rc == 1 and "Traceback" in tb.stderr
    assert not one_line_error(tb)[0]
    assert one_line_error(Outcome(2, "ifmatch: error: x.off: empty geometry\n", "", 0.0), "empty")[0]
    assert not one_line_error(Outcome(2, "ifmatch: error: cannot reshape array\n", "", 0.0))[0]
    assert not one_line_error(Outcome(2, "a\nb\n", "", 0.0))[0]


@needs_checkpoint
def test_malicious_checkpoint_never_runs(files):
    import builtins

    import torch

    marker = files / "PWNED"

    class Evil:
        def __reduce__(self):
            return builtins.open, (str(marker), "w")

    torch.save({"format": 2, "config": {}, "payload": Evil()}, files / "mal.pt")
    o = run_cli(["match", files / "a.off", files / "b.off", "--out", files / "m.txt", "--checkpoint",
                 files / "mal.pt"], files, timeout=600)
    ok, got = one_line_error(o, r"python objects|pickle|tensors")
    assert ok, got
    assert not marker.exists()


@pytest.mark.parametrize("name, must", [("cut_faces.off", r"face|truncat|expect|fewer|end"),
                                         ("rows.ply", r"truncat|expect|fewer|end|rows")])
def test_truncated_files_refused(files, name, must):
    from ifmatch.data.io import load_shape

    ok, got = one_line_error(run_api(lambda: str(load_shape(files / name)), files, timeout=300), must)
    assert ok, got


def test_match_out_equal_to_input_refused_before_fitting(files):
    before = (files / "a.off").read_bytes()
    # no --checkpoint and no fit settings: refused at once, before a model is loaded
    o = run_cli(["match", files / "a.off", files / "b.off", "--out", files / "x" / ".." / "a.off"], files, timeout=600)
    ok, got = one_line_error(o, r"--out")
    assert ok, got
    assert (files / "a.off").read_bytes() == before


@pytest.mark.parametrize("argv, must", [
    (["match", "A", "B", "--out", "m.txt", "--seed", "-1"], "seed"),
    (["preprocess", "A", "--out", "pre", "--seed", "-1"], "seed"),
    (["preprocess", "A", "--out", "pre", "--n-surface", "1e10"], "surface"),
    (["data", "variants", "--data", "humans", "--out", "var", "--variants", "clutter", "--set",
      "clutter.fraction=abc"], "fraction"),
    pytest.param(["train", "--data", "humans", "--out", "run", "--device", "foo"], "foo|device",
                 marks=needs_checkpoint),  # checked before the data (a template.ply is missing here)
    (["train", "--data", "humans", "--out", "run", "--limit", "-1"], "limit"),
    (["experiments", "training-size", "--data", "humans", "--bench", "humans", "--out", "ts", "--sizes", "abc"],
     "abc|sizes"),
])
def test_item6_one_line(files, argv, must):
    argv = [str(files / "a.off") if a == "A" else str(files / "b.off") if a == "B" else a for a in argv]
    ok, got = one_line_error(run_cli(argv, files, timeout=600), must)
    assert ok, got


def test_bench_bad_preset_and_bad_mode_one_line(files):
    from ifmatch.studies.bench import main

    ok, got = one_line_error(fork_run(lambda: main(["train", "--preset", "nosuch"]), files, timeout=300), "preset")
    assert ok, got
    o = run_cli(["train", "--data", "humans", "--out", "run"], files, env={"IFMATCH_MODE": "quik"}, timeout=300)
    ok, got = one_line_error(o, "IFMATCH_MODE")
    assert ok, got

