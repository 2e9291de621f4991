"""``python -m ifmatch.bench preprocess``: seconds per full-size preprocessed shape, and bodies per second."""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ..cli import positive_int
from ..data.humans import make_humans
from ..data.io import load_mesh
from ..data.sampling import FULL_SIZES, preprocess_mesh
from ..data.sdf import signed_distance

__all__ = ["PREPROCESS_TARGET_S", "add_preprocess_arguments", "bench_preprocess"]

PREPROCESS_TARGET_S = 3.0  # seconds per full-size shape on 2 cores


def add_preprocess_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``python -m ifmatch.bench preprocess``."""
    p.add_argument("--repeats", type=positive_int, default=None, help="timed preprocessing runs (default 3; tiny 1)")
    p.add_argument("--bodies", type=positive_int, default=None, help="bodies for the humans rate (default 64; tiny 2)")


def bench_preprocess(args: argparse.Namespace) -> dict[str, Any]:
    """Full-size preprocessing of one 13k-vertex anny body, and the ``ifmatch data humans`` rate.

    The body is the ``template.ply`` that :func:`ifmatch.data.humans.make_humans` writes (mean adult, rest
    pose, canonical frame, 13,348 vertices), preprocessed with 20,000 surface and 400,000 volume samples
    and the exact SDF. ``seconds_per_shape`` is the median of ``--repeats`` runs of
    :func:`ifmatch.data.sampling.preprocess_mesh` (mesh already in memory), ``cpu_seconds_per_shape`` the
    CPU time of the same runs (all threads), ``sdf_seconds`` the median wall time of the signed-distance
    query alone on the same points.
    """
    tiny = bool(args.tiny)
    repeats = args.repeats if args.repeats is not None else (1 if tiny else 3)
    n_bodies = args.bodies if args.bodies is not None else (2 if tiny else 64)
    n_surface, n_volume = (500, 5000) if tiny else FULL_SIZES
    record: dict[str, Any] = {"benchmark": "preprocess", "tiny": tiny}

    with tempfile.TemporaryDirectory(prefix="ifmatch-bench-") as tmp:
        print(f"generating {n_bodies} anny bodies with ifmatch.data.humans.make_humans ...", flush=True)
        t0 = time.perf_counter()
        info = make_humans(tmp, n_train=n_bodies, n_test=0, seed=0, progress=False)
        wall = time.perf_counter() - t0
        record["bodies"] = n_bodies
        record["bodies_per_second"] = float(info.get("bodies_per_second", n_bodies / wall))
        record["bodies_note"] = (
            "ifmatch.data.humans.make_humans end to end (model load, shape+pose sampling, posing, "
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
