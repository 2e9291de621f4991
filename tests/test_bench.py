"""Smoke tests of ``python -m ifmatch.bench {preprocess,train,infer} --tiny``: the last line is the JSON record;
and the training-step FLOP model against torch.profiler's own matmul FLOP count."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from ifmatch.studies.bench import BENCHMARKS, build_parser, fake_training_set, machine_info, train_step_flops

ENV = {**os.environ, "OMP_NUM_THREADS": "1", "IFMATCH_MODE": "quick"}


def _run_bench(*argv, timeout=300):
    r = subprocess.run([sys.executable, "-m", "ifmatch.bench", *argv], capture_output=True, text=True, env=ENV,
                       timeout=timeout)
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads(r.stdout.strip().splitlines()[-1])
    assert rec["machine"]["os_cpu_count"] == os.cpu_count() and "torch_threads" in rec
    return rec


def test_parser_and_registry():
    assert {"preprocess", "train", "infer"} <= set(BENCHMARKS)
    args = build_parser().parse_args(["preprocess", "--tiny", "--repeats", "1"])
    assert args.benchmark == "preprocess" and args.tiny and args.repeats == 1
    args = build_parser().parse_args(["train", "--preset", "paper", "--steps", "1", "--device", "cuda"])
    assert args.preset == "paper" and args.steps == 1 and args.device == "cuda"
    args = build_parser().parse_args(["infer", "--geodesic-sources", "10"])
    assert args.preset == "cpu" and args.geodesic_sources == 10 and args.checkpoint is None
    m = machine_info()
    assert m["os_cpu_count"] == os.cpu_count() and m["logical_cpus"] >= 1


def test_preprocess_tiny_last_line_is_json():
    rec = _run_bench("preprocess", "--tiny")
    assert rec["benchmark"] == "preprocess" and rec["tiny"] is True
    assert rec["seconds_per_shape"] > 0 and rec["bodies_per_second"] > 0 and rec["bodies_note"]
    assert rec["mesh_vertices"] == 13348 and rec["sdf_method"] == "exact"
    assert 0 < rec["inside_fraction"] < 1


def test_train_flop_model_matches_profiler():
    """train_step_flops counts what torch.profiler counts for the matmuls of one real step (quick preset)."""
    from torch.profiler import ProfilerActivity, profile

    from ifmatch.config import get_preset
    from ifmatch.losses import total_loss
    from ifmatch.model import IFMatchModel
    from ifmatch.train import StepLoss, loss_weights, make_batch

    cfg = get_preset("quick")
    B = cfg.train.batch_size
    data = fake_training_set(cfg, B)
    assert len(data) == B and len(data.template["vertices"]) == 1229 and len(data.template["faces"]) == 2454
    torch.manual_seed(0)
    model = IFMatchModel(cfg.model, cfg.data.n_train)
    step = StepLoss(model, cfg, data)
    batch = make_batch(data, np.arange(B), cfg, np.random.default_rng(0))
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        total, _ = total_loss(step(batch), loss_weights(cfg.loss))
        total.backward()
    counted = sum(e.flops for e in prof.key_averages() if e.flops)
    fl = train_step_flops(cfg)
    assert fl["hyper_d_calls"] == 2
    assert fl["points_per_step"] == B * (cfg.data.n_sdf_surface + cfg.data.n_sdf_volume + cfg.data.n_surface
                                         + cfg.data.n_sdr)
    # the profiler also counts the small elementwise multiplies and the RBF solve's bmm; the model does not
    assert 0.97 * counted <= fl["total"] <= counted
    # without the Jacobian terms the volume set is a plain forward + backward
    from dataclasses import replace

    no_jac = replace(cfg, loss=replace(cfg.loss, smooth=0.0, vol=0.0))
    assert train_step_flops(no_jac)["defieldnet_volume"] == fl["defieldnet_volume"] // 4


def test_train_tiny_last_line_is_json():
    rec = _run_bench("train", "--tiny", "--preset", "quick", "--steps", "2", "--warmup", "1")
    assert rec["benchmark"] == "train" and rec["preset"] == "quick" and rec["tiny"] is True
    for k in ("seconds_per_step", "points_per_second", "gflops", "flop_ratio", "peak_rss_gb", "batch_size",
              "bmm_reference_gflops", "cpu_seconds_per_step"):
        assert rec[k] > 0, k
    assert len(rec["seconds_per_step_runs"]) == 2 and rec["batch_size"] == 4 and rec["torch_threads"] >= 1
    assert rec["flops_per_step"] == rec["flops_breakdown"]["sdfnet"] + rec["flops_breakdown"]["defieldnet_surface"] \
        + rec["flops_breakdown"]["defieldnet_volume"] + rec["flops_breakdown"]["hyper_s"] \
        + rec["flops_breakdown"]["hyper_d"]
    assert rec["loadavg"] is None or len(rec["loadavg"]) == 3


@pytest.mark.slow
def test_infer_tiny_last_line_is_json():
    rec = _run_bench("infer", "--tiny", "--geodesic-sources", "50", "--set", "infer.stage1_steps=5",
                     "--set", "infer.stage2_steps=5")
    assert rec["benchmark"] == "infer" and rec["tiny"] is True and rec["model"].startswith("freshly initialised")
    for k in ("stage1_seconds", "stage2_seconds", "map_seconds", "seconds_per_shape", "geodesic_seconds_per_pair",
              "geodesic_setup_seconds", "peak_rss_gb"):
        assert rec[k] > 0, k
    assert rec["stage1_steps_run"] <= 5 and rec["stage2_steps_run"] <= 5
    assert rec["geodesic_rows_solved"] == 50 and rec["geodesic_setup_extrapolated"] is True
    assert rec["geodesic_pair_points"] == rec["body_vertices"] == 1229
