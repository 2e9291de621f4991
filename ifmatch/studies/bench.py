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

from ifmatch.threads import configure_threads

__all__ = ["Benchmark", "BENCHMARKS", "machine_info", "bench_preprocess", "main"]

PREPROCESS_TARGET_S = 3.0  # seconds per full-size shape on 2 cores
TRAIN_TARGET_FLOP_RATIO = 0.35  # achieved step rate / plain torch.bmm rate
TRAIN_TARGET_RSS_GB = 6.0
INFER_TARGET_S = 20.0  # seconds per 13k-vertex shape on 2 cores
GEODESIC_TARGET_S = 2.0  # seconds per evaluated pair once the target's distances exist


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

    The body is the ``template.ply`` that :func:`ifmatch.data.humans.make_humans` writes (mean adult, rest
    pose, canonical frame, 13,348 vertices), preprocessed with 20,000 surface and 400,000 volume samples
    and the exact SDF. ``seconds_per_shape`` is the median of ``--repeats`` runs of
    :func:`ifmatch.data.sampling.preprocess_mesh` (mesh already in memory), ``cpu_seconds_per_shape`` the
    CPU time of the same runs (all threads), ``sdf_seconds`` the median wall time of the signed-distance
    query alone on the same points.
    """
    import numpy as np

    from ifmatch.data.io import load_mesh
    from ifmatch.data.sampling import FULL_SIZES, preprocess_mesh
    from ifmatch.data.sdf import signed_distance

    tiny = bool(args.tiny)
    repeats = args.repeats if args.repeats is not None else (1 if tiny else 3)
    n_bodies = args.bodies if args.bodies is not None else (2 if tiny else 64)
    n_surface, n_volume = (500, 5000) if tiny else FULL_SIZES
    record: dict[str, Any] = {"benchmark": "preprocess", "tiny": tiny}

    with tempfile.TemporaryDirectory(prefix="ifmatch-bench-") as tmp:
        from ifmatch.data.humans import make_humans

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


# ----------------------------------------------------------------------------------------------------------
# common helpers
# ----------------------------------------------------------------------------------------------------------
def _loadavg() -> list[float] | None:
    try:
        return [round(float(v), 2) for v in os.getloadavg()]
    except OSError:
        return None


def _peak_rss_gb() -> float:
    """Peak resident set size of this process (``resource.getrusage(RUSAGE_SELF).ru_maxrss``, KiB on Linux)."""
    import resource

    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    if sys.platform == "darwin":  # bytes there
        kb /= 1024
    return float(kb) / 1024 ** 2


def _sync(device: str) -> None:
    if str(device).startswith("cuda"):
        import torch

        torch.cuda.synchronize()


# ----------------------------------------------------------------------------------------------------------
# train: FLOP model of one step
# ----------------------------------------------------------------------------------------------------------
# Multipliers of a network's forward matmul FLOPs for each way a point set goes through it in one training
# step (autograd; elementwise work is not counted):
#   "plain"    forward (1) + backward to the weights and the inputs (2)                                 = 3
#   "gradient" forward (1) + the spatial gradient kept in the graph (one input-VJP pass, 1) + backward of
#              the forward graph (2) + double backward of the gradient graph (2: the gradient pass's
#              matmuls by W^T get a gradient for their input and for W)                                   = 6
#   "jacobian" forward (1) + three input-VJP passes, one per output component (3) + backward of the
#              forward graph (2) + double backward of the three gradient graphs (3 x 2)                  = 12
PASS_MULTIPLIER = {"plain": 3, "gradient": 6, "jacobian": 12}


def mlp_forward_flops(layer_shapes) -> int:
    """Forward matmul FLOPs of one point through an MLP: ``sum 2 * in * out`` over its ``(out, in)`` layers."""
    return int(sum(2 * int(o) * int(i) for o, i in layer_shapes))


def hyper_head_flops(latent_dim: int, hidden: int, n_hidden_layers: int, out_numel: int) -> int:
    """Forward matmul FLOPs of one hypernetwork head for one latent: ``latent -> hidden (-> hidden)* -> numel``."""
    return 2 * (latent_dim * hidden + n_hidden_layers * hidden * hidden + hidden * out_numel)


def train_step_flops(cfg, batch_size: int | None = None) -> dict[str, Any]:
    """FLOPs of one training step of ``StepLoss`` + ``backward`` as :mod:`ifmatch.train` runs it.

    Counted from the layer sizes only: matmul FLOPs (``2 * in * out`` per point per linear layer) of SDFNet and
    DeFieldNet on every point set of the step, times the pass multiplier of :data:`PASS_MULTIPLIER`:

    - SDFNet on ``n_sdf_surface + n_sdf_volume`` points per shape, with the eikonal/normal gradient ("gradient");
    - DeFieldNet on ``n_surface`` template surface points (L_surf, "plain");
    - DeFieldNet on ``n_sdr`` template volume points (L_SDR, and the Jacobian for L_smooth / L_vol:
      "jacobian"; "plain" when both Jacobian weights are 0);
    - the hypernetwork heads (one per weight and per bias tensor of each target net), forward + backward (x3),
      once per call: Hyper-S once, Hyper-D once per DeFieldNet point set (``StepLoss`` calls it twice).

    Not counted: elementwise work (sines, ReLUs, dropout, losses), the RBF interpolation of L_SDR (K x K
    float64 solves per point), k-d tree queries and Adam. Those are what keeps a step from the matmul rate.

    Returns
    -------
    dict with ``total`` and a per-part breakdown (all in FLOPs, ints), and the per-point forward FLOPs.
    """
    from ifmatch.nets import mlp_layer_shapes
    from ifmatch.train import loss_weights

    m, d = cfg.model, cfg.data
    B = int(batch_size or cfg.train.batch_size)
    w = loss_weights(cfg.loss)
    sdf_shapes = mlp_layer_shapes(3, m.sdf_hidden, m.sdf_layers, 1)
    def_shapes = mlp_layer_shapes(3, m.def_hidden, m.def_layers, 3)
    f_sdf, f_def = mlp_forward_flops(sdf_shapes), mlp_forward_flops(def_shapes)

    def heads(shapes) -> int:
        return sum(hyper_head_flops(m.latent_dim, m.hyper_hidden, m.hyper_layers, o * i)
                   + hyper_head_flops(m.latent_dim, m.hyper_hidden, m.hyper_layers, o) for o, i in shapes)

    out: dict[str, Any] = {"sdfnet_forward_per_point": f_sdf, "defieldnet_forward_per_point": f_def}
    use_sdf = getattr(m, "use_sdfnet", True) and any(
        w[k] != 0 for k in ("sdf_value", "sdf_offsurface", "sdf_normal", "sdf_eikonal"))
    n_sdf = d.n_sdf_surface + d.n_sdf_volume
    out["sdfnet"] = B * n_sdf * f_sdf * PASS_MULTIPLIER["gradient"] if use_sdf else 0
    hyper_d_calls = 0
    out["defieldnet_surface"] = 0
    if w["surf"] != 0 or w["sdr_surface"] != 0:
        out["defieldnet_surface"] = B * d.n_surface * f_def * PASS_MULTIPLIER["plain"]
        hyper_d_calls += 1
    need_jac = w["smooth"] != 0 or w["vol"] != 0
    out["defieldnet_volume"] = 0
    if w["sdr"] != 0 or need_jac:
        out["defieldnet_volume"] = B * d.n_sdr * f_def * PASS_MULTIPLIER["jacobian" if need_jac else "plain"]
        hyper_d_calls += 1
    out["hyper_s"] = B * heads(sdf_shapes) * PASS_MULTIPLIER["plain"] if use_sdf else 0
    out["hyper_d"] = B * heads(def_shapes) * PASS_MULTIPLIER["plain"] * hyper_d_calls
    out["hyper_d_calls"] = hyper_d_calls
    out["points_per_step"] = B * ((n_sdf if use_sdf else 0) + (d.n_surface if out["defieldnet_surface"] else 0)
                                  + (d.n_sdr if out["defieldnet_volume"] else 0))
    out["total"] = int(sum(out[k] for k in ("sdfnet", "defieldnet_surface", "defieldnet_volume", "hyper_s",
                                             "hyper_d")))
    return out


class BmmReference:
    """Rate (GFLOP/s) of plain ``torch.bmm`` (B, N, H) @ (B, H, H), the reference of ``flop_ratio``.

    The shapes are those of DeFieldNet's hidden layers in the step (B shapes, N points, width H): what the
    step's matmuls would reach without autograd, elementwise work or data handling. :meth:`time` runs about
    ``flops`` FLOPs of it and records the rate; the benchmark calls it after every timed step, so the step
    and its reference see the same machine load, and uses the median rate.
    """

    def __init__(self, batch: int, n: int, hidden: int, device: str = "cpu"):
        import torch

        self.device = device
        self.shape = [int(batch), int(n), int(hidden), int(hidden)]
        self.a = torch.randn(batch, n, hidden, device=device)
        self.b = torch.randn(batch, hidden, hidden, device=device)
        self.c = torch.empty(batch, n, hidden, device=device)
        self.per_call = 2.0 * batch * n * hidden * hidden
        self.rates: list[float] = []
        torch.bmm(self.a, self.b, out=self.c)  # warm up

    def time(self, flops: float) -> float:
        import torch

        calls = max(1, int(round(flops / self.per_call)))
        _sync(self.device)
        t0 = time.perf_counter()
        for _ in range(calls):
            torch.bmm(self.a, self.b, out=self.c)
        _sync(self.device)
        rate = calls * self.per_call / (time.perf_counter() - t0) / 1e9
        self.rates.append(rate)
        return rate

    @property
    def gflops(self) -> float:
        return float(statistics.median(self.rates))


def fake_training_set(cfg, n_shapes: int, *, n_template_vertices: int = 1229, seed: int = 0):
    """A :class:`ifmatch.train.TrainingSet` of synthetic samples with the preset's preprocessing sizes.

    Every "shape" is a sphere of radius 0.5 (surface samples on it with their normals, volume samples around it
    with their exact signed distance |p| - 0.5, the template's topology): the networks and the RBF
    interpolation see data of the right sizes and a valid SDF; the geometry does not change a step's cost.
    The template has ``n_template_vertices`` vertices on the sphere and ``2 V - 4`` random faces (a closed
    mesh's count: 1229 vertices / 2454 faces is the cpu preset's ``notoes_collapse10pc``).
    """
    import numpy as np

    from ifmatch.train import TrainingSet

    rng = np.random.default_rng(seed)
    d = cfg.data
    V, F = int(n_template_vertices), 2 * int(n_template_vertices) - 4

    def sphere(n):
        p = rng.normal(size=(n, 3))
        return (p / np.linalg.norm(p, axis=1, keepdims=True)).astype(np.float32)

    def samples(faces):
        n = sphere(d.n_surface_pre)
        vol = sphere(d.n_volume_pre) * 0.5 + rng.normal(scale=d.near_std_wide, size=(d.n_volume_pre, 3))
        vol = vol.astype(np.float32)
        bary = rng.dirichlet(np.ones(3), size=d.n_surface_pre)
        return {
            "vertices": sphere(V) * 0.5, "faces": faces,
            "surface_points": n * 0.5, "surface_normals": n,
            "surface_face_ids": rng.integers(0, F, d.n_surface_pre), "surface_barycentric": bary,
            "volume_points": vol, "volume_sdf": (np.linalg.norm(vol, axis=1) - 0.5).astype(np.float32),
        }

    faces = rng.integers(0, V, size=(F, 3)).astype(np.int64)
    template = samples(faces)
    shapes = [(f"fake_{i:03d}", samples(faces)) for i in range(n_shapes)]
    return TrainingSet(template, shapes)


def _bench_train_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="cpu", help="config preset: quick | cpu | paper (default cpu)")
    p.add_argument("--steps", type=int, default=None, help="timed steps (default 6; tiny 2)")
    p.add_argument("--warmup", type=int, default=None, help="untimed warm-up steps (default 2; tiny 1)")
    p.add_argument("--batch-size", type=int, default=None, help="override the preset's batch size")
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: the preset's)")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. --set loss.vol=0 (repeatable)")


def bench_train(args: argparse.Namespace) -> dict[str, Any]:
    """Seconds per training step of a preset on synthetic data, its achieved matmul rate and peak memory.

    Runs what :func:`ifmatch.train.train` runs per step (``make_batch``, ``StepLoss``, ``total_loss``,
    ``backward``, Adam) on a :func:`fake_training_set` of ``batch_size`` shapes with the preset's sizes and a
    model whose latent table has the preset's ``n_train`` rows. ``gflops`` = :func:`train_step_flops` /
    ``seconds_per_step``; ``flop_ratio`` = that over :func:`bmm_reference_gflops` timed in the same run.
    """
    import numpy as np
    import torch

    from ifmatch.config import apply_overrides, get_preset
    from ifmatch.losses import total_loss
    from ifmatch.model import IFMatchModel
    from ifmatch.train import StepLoss, loss_weights, make_batch

    tiny = bool(args.tiny)
    preset = "quick" if tiny and args.preset == "cpu" else args.preset
    cfg = apply_overrides(get_preset(preset), args.overrides)
    if args.batch_size:
        from dataclasses import replace

        cfg = replace(cfg, train=replace(cfg.train, batch_size=int(args.batch_size)))
    steps = args.steps if args.steps is not None else (2 if tiny else 6)
    warmup = args.warmup if args.warmup is not None else (1 if tiny else 2)
    device = args.device
    threads = args.threads or cfg.train.num_threads
    if threads:
        torch.set_num_threads(int(threads))
    B = cfg.train.batch_size
    torch.manual_seed(0)
    load_before = _loadavg()
    t0 = time.perf_counter()
    data = fake_training_set(cfg, n_shapes=B, n_template_vertices=1229)
    data.knn()  # k-d trees are built once per training run, not per step
    setup_s = time.perf_counter() - t0
    model = IFMatchModel(cfg.model, cfg.data.n_train).to(device)
    params = [p for n, p in model.named_parameters() if not n.startswith("latents")]
    opt = torch.optim.Adam([{"params": params, "lr": cfg.train.lr},
                            {"params": model.latents.parameters(), "lr": cfg.train.lr_latent or cfg.train.lr}])
    step_loss = StepLoss(model, cfg, data)
    weights = loss_weights(cfg.loss)
    model.train()
    rng = np.random.default_rng(0)
    phases = {"batch": [], "forward": [], "backward": [], "optimizer": []}
    fl = train_step_flops(cfg)
    ref = BmmReference(B, cfg.data.n_sdr, cfg.model.def_hidden, device=device)
    totals, cpu_totals, ref_rates = [], [], []
    for it in range(warmup + steps):
        # batch["idx"] picks latents *and* training shapes (k-d trees, samples): the B fake shapes in turn.
        # Adam still updates the whole latent table of n_train rows, as in training.
        idx = rng.permutation(B)
        _sync(device)
        c0, ta = time.process_time(), time.perf_counter()
        batch = make_batch(data, idx, cfg, np.random.default_rng([0, it]))
        batch = {k: v.to(device) for k, v in batch.items()}
        _sync(device)
        tb = time.perf_counter()
        terms = step_loss(batch)
        total, _ = total_loss(terms, weights)
        _sync(device)
        tc = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        total.backward()
        _sync(device)
        td = time.perf_counter()
        opt.step()
        _sync(device)
        te, c1 = time.perf_counter(), time.process_time()
        msg = ""
        if it >= warmup:
            for k, v in zip(phases, (tb - ta, tc - tb, td - tc, te - td)):
                phases[k].append(v)
            totals.append(te - ta)
            cpu_totals.append(c1 - c0)
            r = ref.time(fl["total"] / 4)  # a quarter of the step's FLOPs: the rate, not the time, matters
            ref_rates.append(r)
            msg = f"; bmm reference {r:.1f} GFLOP/s"
        print(f"step {it}{' (warm-up)' if it < warmup else ''}: {te - ta:.3f} s "
              f"(batch {tb - ta:.3f}, forward {tc - tb:.3f}, backward {td - tc:.3f}, adam {te - td:.3f}); "
              f"loss {float(total.detach()):.4g}{msg}", flush=True)
    sps = float(statistics.median(totals))
    achieved = fl["total"] / sps / 1e9
    per_step_ratio = [fl["total"] / t / 1e9 / r for t, r in zip(totals, ref_rates)]
    rec: dict[str, Any] = {
        "benchmark": "train", "tiny": tiny, "preset": cfg.name, "device": device, "batch_size": B,
        "steps_timed": steps, "warmup_steps": warmup,
        "seconds_per_step": sps, "seconds_per_step_runs": [round(t, 4) for t in totals],
        "phase_seconds": {k: float(statistics.median(v)) for k, v in phases.items()},
        "points_per_step": fl["points_per_step"],
        "points_per_second": fl["points_per_step"] / sps,
        "flops_per_step": fl["total"], "flops_breakdown": {k: v for k, v in fl.items() if k != "total"},
        "cpu_seconds_per_step": float(statistics.median(cpu_totals)),
        "gflops": achieved, "bmm_reference_gflops": ref.gflops, "bmm_reference_shape": ref.shape,
        "flop_ratio": achieved / ref.gflops, "flop_ratio_per_step": [round(v, 3) for v in per_step_ratio],
        "target_flop_ratio": TRAIN_TARGET_FLOP_RATIO,
        "peak_rss_gb": _peak_rss_gb(), "target_peak_rss_gb": TRAIN_TARGET_RSS_GB,
        "meets_targets": None if tiny else bool(achieved / ref.gflops >= TRAIN_TARGET_FLOP_RATIO
                                                and _peak_rss_gb() <= TRAIN_TARGET_RSS_GB),
        "parameters": int(sum(p.numel() for p in model.parameters())),
        "setup_seconds": setup_s, "data": "fake_training_set: synthetic spheres with the preset's sizes",
        "loadavg_before": load_before, "loadavg": _loadavg(),
        "allocator": "jemalloc" if "jemalloc" in os.environ.get("LD_PRELOAD", "") else "default (glibc)",
    }
    if device.startswith("cuda"):
        rec["cuda_max_memory_gb"] = torch.cuda.max_memory_allocated() / 1024 ** 3
        rec["cuda_device"] = torch.cuda.get_device_name()
    return rec


# ----------------------------------------------------------------------------------------------------------
# infer: fitting one full-size body, the map, and the geodesic evaluation of a pair
# ----------------------------------------------------------------------------------------------------------
def _bench_infer_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="cpu", help="preset of a fresh model and of the infer settings (default cpu)")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="trained checkpoint (default: ifmatch/assets/model_cpu.pt if present, else a fresh model)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads (default: IFMATCH_THREADS, else 1; docs/threads.md)")
    p.add_argument("--geodesic-sources", type=int, default=None,
                   help="solve only this many distance rows and extrapolate the one-off setup time "
                        "(default: every row the 13k-vertex map needs, i.e. the real cost)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="inference override, e.g. --set infer.stage2_steps=100 (repeatable)")


def _fresh_fitter(cfg, work: Path):
    """A :class:`ifmatch.infer.Fitter` around a freshly initialised model of ``cfg`` (untrained: the fit's
    cost per step is that of a trained model; only where early stopping ends may differ) and the template of
    ``cfg.data.topology`` (mean body from :func:`ifmatch.data.humans.make_humans`, preprocessed with the preset's
    sizes), with the preset's dense template for the map."""
    import torch

    from ifmatch.data.humans import make_humans
    from ifmatch.infer import Fitter
    from ifmatch.data.io import load_mesh
    from ifmatch.match import dense_template_points
    from ifmatch.model import IFMatchModel
    from ifmatch.data.sampling import preprocess_mesh

    make_humans(work / "tpl", n_train=1, n_test=0, seed=0, topology=cfg.data.topology, progress=False)
    t = load_mesh(work / "tpl" / "template.ply")
    template = preprocess_mesh(t.vertices, t.faces, n_surface=cfg.data.n_surface_pre,
                               n_volume=cfg.data.n_volume_pre, seed=0)
    torch.manual_seed(0)
    model = IFMatchModel(cfg.model, cfg.data.n_train)
    dense = dense_template_points(template["vertices"], template["faces"], cfg.infer.dense_template_subdiv)
    return Fitter(model, cfg, template, dense_template=dense)


def bench_infer(args: argparse.Namespace) -> dict[str, Any]:
    """Fit one 13k-vertex anny body, map it, and evaluate a 13k-vertex map by geodesic error.

    - body: one ``anny-noeyes-notongue`` body from :func:`ifmatch.data.humans.make_humans` (``--tiny``: the coarse
      ``notoes_collapse10pc`` topology and the quick preset);
    - model: ``--checkpoint``, else ``ifmatch/assets/model_cpu.pt`` if it exists (through
      :class:`ifmatch.match.Matcher`), else a fresh model of the preset (``model`` says which);
    - ``stage1_seconds`` / ``stage2_seconds``: :meth:`ifmatch.infer.Fitter.fit`'s own timings (stage 1
      includes sampling the input mesh and its exact SDF), ``seconds_per_shape`` the wall time of the whole
      fit (retrieval init included); ``map_seconds``: :func:`ifmatch.match.map_through_templates` for a
      13k x 13k pair (the body's fit on both sides: same sizes as two different bodies);
    - ``geodesic_setup_seconds``: the one-off distance rows of the target that a map of all its vertices
      needs (one heat solve per ground-truth vertex); ``geodesic_seconds_per_pair``: then
      :func:`ifmatch.eval.metrics.geodesic_error` of another 13k-vertex map on that target.
    """
    import numpy as np
    import torch

    from ifmatch.config import apply_overrides, get_preset
    from ifmatch.eval.geodesics import GeodesicDistances
    from ifmatch.data.humans import make_humans
    from ifmatch.data.io import load_mesh
    from ifmatch.match import map_through_templates
    from ifmatch.eval.metrics import geodesic_error

    tiny = bool(args.tiny)
    preset = "quick" if tiny and args.preset == "cpu" else args.preset
    load_before = _loadavg()
    rec: dict[str, Any] = {"benchmark": "infer", "tiny": tiny}
    with tempfile.TemporaryDirectory(prefix="ifmatch-bench-") as tmp:
        work = Path(tmp)
        ckpt = args.checkpoint
        if ckpt is None and not tiny:
            from ifmatch.paths import ASSETS_DIR

            if (ASSETS_DIR / "model_cpu.pt").exists():
                ckpt = ASSETS_DIR / "model_cpu.pt"
        t0 = time.perf_counter()
        if ckpt is not None:
            from ifmatch.match import Matcher

            fitter = Matcher(ckpt, overrides=args.overrides).fitter
            cfg = fitter.cfg
            rec["model"] = f"checkpoint {ckpt}"
        else:
            cfg = apply_overrides(get_preset(preset), args.overrides)
            fitter = _fresh_fitter(cfg, work)
            rec["model"] = (f"freshly initialised {cfg.name}-preset model (untrained; per-step cost as trained, "
                            "early stopping may end at other steps)")
        configure_threads(args.threads)  # the package's policy (docs/threads.md); --threads overrides it
        rec["model_setup_seconds"] = time.perf_counter() - t0
        topology = "notoes_collapse10pc" if tiny else "anny-noeyes-notongue"
        if ckpt is None and cfg.data.topology == topology:  # the template's folder already holds such a body
            body_dir = work / "tpl"
        else:
            body_dir = work / "body"
            make_humans(body_dir, n_train=1, n_test=0, seed=1, topology=topology, progress=False)
        # A trained model fits a posed body; a fresh model's near-identity deformation does not, and its
        # k-d tree queries (Chamfer, retrieval) between far-apart point sets cost several times those of a
        # converged fit. So a fresh model fits the mean rest-pose body (make_humans' template.ply, the same
        # topology and vertex count), which its undeformed template already matches, as a trained fit would.
        body_file = body_dir / ("meshes/tr_reg_000.ply" if ckpt is not None else "template.ply")
        body = load_mesh(body_file)
        rec["body"] = "posed body tr_reg_000 (seed 1)" if ckpt is not None else "mean rest-pose body (template.ply)"
        rec.update(preset=cfg.name, topology=topology, body_vertices=int(len(body.vertices)),
                   body_faces=int(len(body.faces)), template_vertices=int(len(fitter.t_vertices)),
                   dense_template_points=int(len(fitter.dense)))
    I = cfg.infer
    rec["infer_settings"] = {k: getattr(I, k) for k in ("init", "stage1_steps", "stage2_steps", "patience",
                                                         "n_points", "max_target_points", "retrieval_points",
                                                         "rotation_search", "dense_template_subdiv")}

    print(f"fitting a {len(body.vertices)}-vertex body ({rec['model']}) ...", flush=True)
    c0, t0 = time.process_time(), time.perf_counter()
    fit = fitter.fit(body, seed=0, use_cache=False)
    rec["seconds_per_shape"] = time.perf_counter() - t0
    rec["cpu_seconds_per_shape"] = time.process_time() - c0
    tm = fit.timings
    rec["init_seconds"] = float(tm.get("init", 0.0))
    rec["stage1_seconds"] = float(tm.get("stage1", 0.0))
    rec["stage2_seconds"] = float(tm.get("stage2", 0.0))
    n1, n2 = len(fit.history.get("stage1", [])), len(fit.history.get("stage2", []))
    rec["stage1_steps_run"], rec["stage2_steps_run"] = n1, n2
    # what a fit that never stops early would cost (stage 1 includes the one-off input sampling: a bound)
    if n1 and n2:
        rec["seconds_per_shape_all_steps"] = (rec["init_seconds"] + rec["stage1_seconds"] * I.stage1_steps / n1
                                              + rec["stage2_seconds"] * I.stage2_steps / n2)
    rec["target_seconds_per_shape"] = INFER_TARGET_S
    print(f"fit: {rec['seconds_per_shape']:.2f} s (init {rec['init_seconds']:.2f}, stage 1 {rec['stage1_seconds']:.2f}"
          f" s / {n1} steps, stage 2 {rec['stage2_seconds']:.2f} s / {n2} steps)", flush=True)

    v = np.asarray(body.vertices)
    t0 = time.perf_counter()
    res = map_through_templates(v, fit.template_deformed, fit.template_deformed, v,
                                src_scale=fit.normalisation.scale, outlier_threshold=I.outlier_threshold)
    rec["map_seconds"] = time.perf_counter() - t0

    # geodesic evaluation of maps of all the target's vertices (ground truth: identity)
    n = len(v)
    gt = np.arange(n)
    G = GeodesicDistances(v, body.faces)
    S = n if args.geodesic_sources is None else max(1, min(int(args.geodesic_sources), n))
    if tiny and args.geodesic_sources is None:
        S = min(n, 200)
    print(f"geodesics: solving {S} of {n} distance rows ...", flush=True)
    t0 = time.perf_counter()
    if S == n:
        geodesic_error(res.p2p_src_to_tgt, gt, G)  # solves every row the map needs, once
        gt_eval = gt
    else:
        G.distances_from(gt[:S])
        gt_eval = gt[np.arange(n) % S]  # a map of all n sources whose ground truth lies in the solved rows
    setup = time.perf_counter() - t0
    rec["geodesic_rows_solved"] = int(G.n_solves)
    rec["geodesic_setup_extrapolated"] = bool(S < n)
    rec["geodesic_setup_seconds"] = setup * (n / S)
    rng = np.random.default_rng(0)
    pred = rng.integers(0, n, n)  # another method's map on the same target
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        err = geodesic_error(pred, gt_eval, G)
        times.append(time.perf_counter() - t0)
    rec["geodesic_seconds_per_pair"] = float(statistics.median(times))
    rec["geodesic_pair_points"] = int(err.valid.sum())
    rec["target_geodesic_seconds_per_pair"] = GEODESIC_TARGET_S
    if not tiny:
        rec["meets_targets"] = bool(rec["seconds_per_shape"] <= INFER_TARGET_S
                                    and rec["geodesic_seconds_per_pair"] <= GEODESIC_TARGET_S)
    rec["peak_rss_gb"] = _peak_rss_gb()
    rec["loadavg_before"], rec["loadavg"] = load_before, _loadavg()
    return rec


BENCHMARKS: dict[str, Benchmark] = {
    "preprocess": Benchmark(
        help="seconds per full-size shape (20k surface + 400k volume, exact SDF) and bodies per second",
        run=bench_preprocess,
        add_arguments=_bench_preprocess_args,
    ),
    "train": Benchmark(
        help="seconds per training step of a preset (synthetic data), achieved GFLOP/s vs torch.bmm, peak RSS",
        run=bench_train,
        add_arguments=_bench_train_args,
    ),
    "infer": Benchmark(
        help="seconds per fitted 13k-vertex body (stages), map seconds, geodesic evaluation per pair",
        run=bench_infer,
        add_arguments=_bench_infer_args,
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
