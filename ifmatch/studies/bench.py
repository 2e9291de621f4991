"""Benchmarks: ``python -m ifmatch.bench {preprocess,train,infer} [--tiny] [--compare REF]``.

Each benchmark prints what it does, then, as its **last line**, one JSON object with its numbers, a
``machine`` record (:func:`ifmatch.eval.machine.machine_info`: CPU model, cores, ``os.cpu_count()``) and
``torch_threads``, so results from different machines can be told apart. ``--tiny`` runs the same code paths
at toy sizes (a smoke test, numbers meaningless). ``--compare REF`` (a git ref or a folder holding an ifmatch
checkout) runs this code's bench and REF's side by side, interleaved, and prints both figures and their ratio
instead (:mod:`ifmatch.studies.bench_compare`).

The benches live in :mod:`~ifmatch.studies.bench_preprocess`, :mod:`~ifmatch.studies.bench_infer` and, for the
training step (its FLOP model, the ``torch.bmm`` reference and a synthetic training set), here. Add one by
adding a :class:`Benchmark` to :data:`BENCHMARKS`.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..cli import ArgumentParser, device, nonnegative_int, positive_int, preset_name, run
from ..eval.machine import machine_info
from ..nets import mlp_layer_shapes
from ..paths import setup_anny_cache
from ..train import TrainingSet, loss_weights
from .bench_compare import add_compare_arguments, compare
from .bench_infer import add_infer_arguments, bench_infer
from .bench_preprocess import add_preprocess_arguments, bench_preprocess
# the train bench's step below calls these under their former private names (its loop is left as it is until
# it calls the training's own step)
from .measure import loadavg as _loadavg
from .measure import peak_rss_gb as _peak_rss_gb
from .measure import sync as _sync
from .measure import torch_threads

__all__ = ["Benchmark", "BENCHMARKS", "bench_preprocess", "bench_train", "bench_infer",
           "train_step_flops", "fake_training_set", "build_parser", "main"]

TRAIN_TARGET_FLOP_RATIO = 0.35  # achieved step rate / plain torch.bmm rate
TRAIN_TARGET_RSS_GB = 6.0


@dataclass(frozen=True)
class Benchmark:
    """One subcommand: ``add_arguments(parser)`` adds its options; ``run(args)`` returns the JSON record."""

    help: str
    run: Callable[[argparse.Namespace], dict]
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None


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
      "jacobian" on ``loss.jacobian_points`` of them, default all; "plain" on the rest, and on all of them when
      both Jacobian weights are 0);
    - the hypernetwork heads (one per weight and per bias tensor of each target net), forward + backward (x3),
      once per call: Hyper-S once, Hyper-D once per DeFieldNet point set (``StepLoss`` calls it twice).

    Not counted: elementwise work (sines, ReLUs, dropout, losses), the RBF interpolation of L_SDR (K x K
    float64 solves per point), k-d tree queries and Adam. Those are what keeps a step from the matmul rate.

    Returns
    -------
    dict with ``total`` and a per-part breakdown (all in FLOPs, ints), and the per-point forward FLOPs.
    """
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
    use_sdf = m.use_sdfnet and any(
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
        n_jac = min(cfg.loss.jacobian_points or d.n_sdr, d.n_sdr) if need_jac else 0  # loss.jacobian_points
        out["defieldnet_volume"] = B * f_def * (n_jac * PASS_MULTIPLIER["jacobian"]
                                                + (d.n_sdr - n_jac) * PASS_MULTIPLIER["plain"])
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
        self.device = device
        self.shape = [int(batch), int(n), int(hidden), int(hidden)]
        self.a = torch.randn(batch, n, hidden, device=device)
        self.b = torch.randn(batch, hidden, hidden, device=device)
        self.c = torch.empty(batch, n, hidden, device=device)
        self.per_call = 2.0 * batch * n * hidden * hidden
        self.rates: list[float] = []
        torch.bmm(self.a, self.b, out=self.c)  # warm up

    def time(self, flops: float) -> float:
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
    p.add_argument("--preset", default="cpu", type=preset_name, help="config preset: quick | cpu | paper (default cpu)")
    p.add_argument("--steps", type=positive_int, default=None, help="timed steps (default 6; tiny 2)")
    p.add_argument("--warmup", type=nonnegative_int, default=None, help="untimed warm-up steps (default 2; tiny 1)")
    p.add_argument("--batch-size", type=positive_int, default=None, help="override the preset's batch size")
    p.add_argument("--threads", type=positive_int, default=None, help="torch threads (default: the preset's)")
    p.add_argument("--device", default="cpu", type=device, help="cpu or cuda")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="config override, e.g. --set loss.vol=0 (repeatable)")


def bench_train(args: argparse.Namespace) -> dict[str, Any]:
    """Seconds per training step of a preset on synthetic data, its achieved matmul rate and peak memory.

    Runs what :func:`ifmatch.train.train` runs per step (``make_batch``, then ``train_step``: ``StepLoss``,
    ``total_loss``, ``backward``, Adam from ``make_optimizer``) on a :func:`fake_training_set` of
    ``batch_size`` shapes with the preset's sizes and a model whose latent table has the preset's ``n_train``
    rows. ``gflops`` = :func:`train_step_flops` /
    ``seconds_per_step``; ``flop_ratio`` = that over :func:`bmm_reference_gflops` timed in the same run.
    """
    import numpy as np
    import torch

    from ifmatch.allocator import retain_freed_memory
    from ifmatch.config import apply_overrides, get_preset
    from ifmatch.model import IFMatchModel
    from ifmatch.train import StepLoss, make_batch, make_optimizer, train_step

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
    retained = retain_freed_memory()  # as train() does
    B = cfg.train.batch_size
    torch.manual_seed(0)
    load_before = _loadavg()
    t0 = time.perf_counter()
    data = fake_training_set(cfg, n_shapes=B, n_template_vertices=1229)
    data.knn()  # k-d trees are built once per training run, not per step
    setup_s = time.perf_counter() - t0
    model = IFMatchModel(cfg.model, cfg.data.n_train).to(device)
    opt = make_optimizer(model, cfg)
    step_loss = StepLoss(model, cfg, data)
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
        ends: dict[str, float] = {}  # train_step's phases: forward, backward, optimizer

        def mark(phase: str) -> None:
            _sync(device)
            ends[phase] = time.perf_counter()

        total, _ = train_step(model, step_loss, opt, batch, mark=mark)
        tc, td, te = ends["forward"], ends["backward"], ends["optimizer"]
        c1 = time.process_time()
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
        "retain_freed_memory": retained,
    }
    if device.startswith("cuda"):
        rec["cuda_max_memory_gb"] = torch.cuda.max_memory_allocated() / 1024 ** 3
        rec["cuda_device"] = torch.cuda.get_device_name()
    return rec


BENCHMARKS: dict[str, Benchmark] = {
    "preprocess": Benchmark(
        help="seconds per full-size shape (20k surface + 400k volume, exact SDF) and bodies per second",
        run=bench_preprocess,
        add_arguments=add_preprocess_arguments,
    ),
    "train": Benchmark(
        help="seconds per training step of a preset (synthetic data), achieved GFLOP/s vs torch.bmm, peak RSS",
        run=bench_train,
        add_arguments=_bench_train_args,
    ),
    "infer": Benchmark(
        help="seconds per fitted 13k-vertex body (stages), map seconds, geodesic evaluation per pair",
        run=bench_infer,
        add_arguments=add_infer_arguments,
    ),
}


def _run_one(args: argparse.Namespace) -> int:
    """Run the chosen benchmark (or, with ``--compare``, it and REF's side by side); print the JSON last."""
    setup_anny_cache()
    if args.compare is not None:
        record = compare(args.benchmark, args.compare, args.argv, repeats=args.compare_repeats)
    else:
        record = BENCHMARKS[args.benchmark].run(args)
        record["machine"] = machine_info()
        record["torch_threads"] = torch_threads()
    sys.stdout.flush()
    print(json.dumps(record, sort_keys=True))
    return 0


def build_parser() -> ArgumentParser:
    """The ``python -m ifmatch.bench`` parser, one subcommand per entry of :data:`BENCHMARKS`."""
    parser = ArgumentParser(prog="python -m ifmatch.bench", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    for name, bench in BENCHMARKS.items():
        p = sub.add_parser(name, help=bench.help)
        p.add_argument("--tiny", action="store_true", help="toy sizes: a smoke test, numbers meaningless")
        if bench.add_arguments is not None:
            bench.add_arguments(p)
        add_compare_arguments(p)
        p.set_defaults(func=_run_one)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one benchmark and print its JSON record as the last line of stdout; the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)

    def build() -> ArgumentParser:
        parser = build_parser()
        parser.set_defaults(argv=argv)  # --compare reruns the same command line for each side
        return parser

    return run(build, argv, prog="python -m ifmatch.bench")


if __name__ == "__main__":
    raise SystemExit(main())
