"""Benchmarks: ``python -m ifmatch.bench {preprocess,...} [--tiny]``.

Each benchmark prints what it does, then, as its **last line**, one JSON object with its numbers and a
``machine`` record (CPU model, cores, ``os.cpu_count()``) and ``torch_threads``, so results from different
machines can be told apart. ``--tiny`` runs the same code paths at toy sizes (a smoke test, numbers
meaningless).

Add a benchmark by adding a :class:`Benchmark` to :data:`BENCHMARKS` (``train`` and ``infer`` are meant to
live here too).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["Benchmark", "BENCHMARKS", "machine_info", "bench_preprocess", "main"]

PREPROCESS_TARGET_S = 3.0  # seconds per full-size shape on 2 cores


@dataclass(frozen=True)
class Benchmark:
    """One subcommand: ``add_arguments(parser)`` adds its options; ``run(args)`` returns the JSON record."""

    help: str
    run: Callable[[argparse.Namespace], dict]
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None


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


def _torch_threads() -> int | None:
    try:
        import torch
    except ImportError:
        return None
    return int(torch.get_num_threads())


def _bench_preprocess_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--repeats", type=int, default=None, help="timed preprocessing runs (default 3; tiny 1)")
    p.add_argument("--bodies", type=int, default=None, help="bodies for the humans rate (default 64; tiny 2)")


def bench_preprocess(args: argparse.Namespace) -> dict[str, Any]:
    """Full-size preprocessing of one 13k-vertex anny body, and the ``ifmatch data humans`` rate.

    The body is the ``template.ply`` that :func:`ifmatch.humans.make_humans` writes (mean adult, rest
    pose, canonical frame, 13,348 vertices), preprocessed with 20,000 surface and 400,000 volume samples
    and the exact SDF. ``seconds_per_shape`` is the median of ``--repeats`` runs of
    :func:`ifmatch.sampling.preprocess_mesh` (mesh already in memory), ``cpu_seconds_per_shape`` the
    CPU time of the same runs (all threads), ``sdf_seconds`` the median wall time of the signed-distance
    query alone on the same points.
    """
    import numpy as np

    from ifmatch.io import load_mesh
    from ifmatch.sampling import FULL_SIZES, preprocess_mesh
    from ifmatch.sdf import signed_distance

    tiny = bool(args.tiny)
    repeats = args.repeats if args.repeats is not None else (1 if tiny else 3)
    n_bodies = args.bodies if args.bodies is not None else (2 if tiny else 64)
    n_surface, n_volume = (500, 5000) if tiny else FULL_SIZES
    record: dict[str, Any] = {"benchmark": "preprocess", "tiny": tiny}

    with tempfile.TemporaryDirectory(prefix="ifmatch-bench-") as tmp:
        from ifmatch.humans import make_humans

        print(f"generating {n_bodies} anny bodies with ifmatch.humans.make_humans ...", flush=True)
        t0 = time.perf_counter()
        info = make_humans(tmp, n_train=n_bodies, n_test=0, seed=0, progress=False)
        wall = time.perf_counter() - t0
        record["bodies"] = n_bodies
        record["bodies_per_second"] = float(info.get("bodies_per_second", n_bodies / wall))
        record["bodies_note"] = (
            "ifmatch.humans.make_humans end to end (model load, shape+pose sampling, posing, "
            "self-intersection test, writing .ply files), as `ifmatch data humans` does; "
            f"{wall:.2f} s wall for {n_bodies} bodies"
        )
        mesh = load_mesh(Path(tmp) / "template.ply")
    v, f = mesh.vertices, mesh.faces
    record["mesh_vertices"], record["mesh_faces"] = int(len(v)), int(len(f))
    record["n_surface"], record["n_volume"] = n_surface, n_volume

    times, cpu_times, sdf_times = [], [], []
    for i in range(max(1, repeats)):
        t0, c0 = time.perf_counter(), time.process_time()
        d = preprocess_mesh(v, f, n_surface=n_surface, n_volume=n_volume, seed=i, sdf_method="exact")
        times.append(time.perf_counter() - t0)
        cpu_times.append(time.process_time() - c0)
        t0 = time.perf_counter()
        signed_distance(d["volume_points"], d["vertices"], d["faces"], method="exact", orient=False)
        sdf_times.append(time.perf_counter() - t0)
        print(f"preprocess run {i}: {times[-1]:.2f} s wall, {cpu_times[-1]:.2f} s CPU "
              f"(sdf alone {sdf_times[-1]:.2f} s wall)", flush=True)
    record["sdf_method"] = str(d["sdf_method"])
    record["inside_fraction"] = float(np.mean(d["volume_sdf"] < 0))
    record["seconds_per_shape"] = float(statistics.median(times))
    record["seconds_per_shape_runs"] = [round(t, 3) for t in times]
    # CPU seconds summed over this process's threads: the work, unlike the wall time, hardly depends on
    # what else runs on the machine.
    record["cpu_seconds_per_shape"] = float(statistics.median(cpu_times))
    record["sdf_seconds"] = float(statistics.median(sdf_times))
    record["target_seconds_per_shape"] = PREPROCESS_TARGET_S
    record["meets_target"] = bool(record["seconds_per_shape"] <= PREPROCESS_TARGET_S) if not tiny else None
    try:
        record["load_average_1min"] = float(os.getloadavg()[0])  # other jobs on the machine skew timings
    except OSError:
        pass
    return record


BENCHMARKS: dict[str, Benchmark] = {
    "preprocess": Benchmark(
        help="seconds per full-size shape (20k surface + 400k volume, exact SDF) and bodies per second",
        run=bench_preprocess,
        add_arguments=_bench_preprocess_args,
    ),
}


def build_parser() -> argparse.ArgumentParser:
    """The ``python -m ifmatch.bench`` parser, one subcommand per entry of :data:`BENCHMARKS`."""
    parser = argparse.ArgumentParser(prog="python -m ifmatch.bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, bench in BENCHMARKS.items():
        p = sub.add_parser(name, help=bench.help)
        p.add_argument("--tiny", action="store_true", help="toy sizes: a smoke test, numbers meaningless")
        if bench.add_arguments is not None:
            bench.add_arguments(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one benchmark and print its JSON record as the last line of stdout."""
    args = build_parser().parse_args(argv)
    from ifmatch.paths import setup_anny_cache

    setup_anny_cache()
    record = BENCHMARKS[args.benchmark].run(args)
    record["machine"] = machine_info()
    record["torch_threads"] = _torch_threads()
    sys.stdout.flush()
    print(json.dumps(record, sort_keys=True))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
