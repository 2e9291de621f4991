"""Tests of ``python -m ifmatch.bench``: the registry and parser, one-line errors for bad values, and the train
bench (``--tiny``: the last line is the JSON record; the training-step FLOP model against torch.profiler's own
matmul FLOP count)."""

import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import torch
from torch.profiler import ProfilerActivity, profile

from _studies import BENCH_ENV, HANG_GUARD_S, run_bench
from ifmatch.config import get_preset
from ifmatch.losses import total_loss
from ifmatch.model import IFMatchModel
from ifmatch.studies.bench import BENCHMARKS, build_parser, fake_training_set, main, train_step_flops
from ifmatch.train import StepLoss, loss_weights, make_batch


def test_parser_and_registry():
    assert {"preprocess", "train", "infer"} <= set(BENCHMARKS)
    args = build_parser().parse_args(["preprocess", "--tiny", "--repeats", "1"])
    assert args.benchmark == "preprocess" and args.tiny and args.repeats == 1 and args.compare is None
    args = build_parser().parse_args(["train", "--preset", "paper", "--steps", "1", "--device", "cpu"])
    assert args.preset == "paper" and args.steps == 1 and args.device == "cpu"
    args = build_parser().parse_args(["infer", "--geodesic-sources", "10", "--compare", "HEAD~1"])
    assert args.preset == "cpu" and args.geodesic_sources == 10 and args.checkpoint is None
    assert args.compare == "HEAD~1" and args.compare_repeats == 2


BAD = [
    (["train", "--preset", "nosuch"], "unknown preset 'nosuch'"),
    (["infer", "--preset", "nosuch"], "unknown preset 'nosuch'"),
    (["--preset", "nosuch"], "invalid choice"),
    (["nosuch"], "invalid choice"),
    (["train", "--steps", "0"], "--steps: '0' is not a positive integer"),
    (["train", "--warmup", "-1"], "--warmup: '-1' is not an integer >= 0"),
    (["train", "--batch-size", "x"], "--batch-size: 'x' is not a positive integer"),
    (["train", "--threads", "-2"], "--threads"),
    (["train", "--device", "foo"], "unknown device 'foo'"),
    (["infer", "--geodesic-sources", "0"], "--geodesic-sources"),
    (["preprocess", "--repeats", "0"], "--repeats"),
    (["preprocess", "--bodies", "-3"], "--bodies"),
    (["train", "--compare", "HEAD", "--compare-repeats", "0"], "--compare-repeats"),
]


@pytest.mark.parametrize("argv, message", BAD, ids=lambda v: " ".join(v) if isinstance(v, list) else None)
def test_bad_values_are_one_line_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1 and message in err, err


@pytest.mark.parametrize("argv, message", [
    (["train", "--set", "garbage"], "section.key=value"),
    (["train", "--set", "loss.nosuch=1"], "unknown config key 'loss.nosuch'"),
    (["infer", "--checkpoint", "/nonexistent/model.pt"], "not found"),
    (["train", "--compare", "/nonexistent/and-no-git-ref"], "neither a folder nor a commit"),
])
def test_bad_values_found_while_running_are_one_line_errors(argv, message, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and message in err and err.startswith("python -m ifmatch.bench: error:")


def test_python_dash_m_bench_bad_preset_is_one_line():
    """As the user types it: no traceback."""
    r = subprocess.run([sys.executable, "-m", "ifmatch.bench", "train", "--preset", "nosuch"], capture_output=True,
                       text=True, env=BENCH_ENV, timeout=HANG_GUARD_S)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_train_flop_model_matches_profiler():
    """train_step_flops counts what torch.profiler counts for the matmuls of one real step (quick preset)."""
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
    # the Jacobian on a quarter of the volume points (loss.jacobian_points): the model follows the profiler
    sub = replace(cfg, loss=replace(cfg.loss, jacobian_points=cfg.data.n_sdr // 4))
    model.zero_grad(set_to_none=True)
    with profile(activities=[ProfilerActivity.CPU], with_flops=True) as prof:
        total, _ = total_loss(StepLoss(model, sub, data)(batch), loss_weights(sub.loss))
        total.backward()
    counted_sub = sum(e.flops for e in prof.key_averages() if e.flops)
    assert 0.97 * counted_sub <= train_step_flops(sub)["total"] <= counted_sub < 0.9 * counted
    # without the Jacobian terms the volume set is a plain forward + backward
    no_jac = replace(cfg, loss=replace(cfg.loss, smooth=0.0, vol=0.0))
    assert train_step_flops(no_jac)["defieldnet_volume"] == fl["defieldnet_volume"] // 4
    # without SDFNet (the w/o SDFNet ablation) neither SDFNet nor Hyper-S is counted
    no_sdf = replace(cfg, model=replace(cfg.model, use_sdfnet=False))
    assert train_step_flops(no_sdf)["sdfnet"] == train_step_flops(no_sdf)["hyper_s"] == 0


def test_train_tiny_last_line_is_json():
    rec = run_bench("train", "--tiny", "--preset", "quick", "--steps", "2", "--warmup", "1")
    assert rec["benchmark"] == "train" and rec["preset"] == "quick" and rec["tiny"] is True
    for k in ("seconds_per_step", "points_per_second", "gflops", "flop_ratio", "peak_rss_gb", "batch_size",
              "bmm_reference_gflops", "cpu_seconds_per_step"):
        assert rec[k] > 0, k
    assert len(rec["seconds_per_step_runs"]) == 2 and rec["batch_size"] == 4 and rec["torch_threads"] >= 1
    assert rec["flops_per_step"] == rec["flops_breakdown"]["sdfnet"] + rec["flops_breakdown"]["defieldnet_surface"] \
        + rec["flops_breakdown"]["defieldnet_volume"] + rec["flops_breakdown"]["hyper_s"] \
        + rec["flops_breakdown"]["hyper_d"]
    assert rec["loadavg"] is None or len(rec["loadavg"]) == 3
