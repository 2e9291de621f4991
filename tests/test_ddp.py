"""Tests for multi-process training (``ifmatch.train`` under torchrun / DDP, gloo on CPU).

The oracle is one process on the same global batch: world processes must compute the same gradients (up to
the summation order of the all-reduce), hence the same latents and network weights, as one process does.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch

from _fixtures import humans_dir, quick_cfg, subprocess_env, train_set  # noqa: F401
from _synthetic import ellipsoid_training_data, regression_config
from ifmatch import checkpoint as C
from ifmatch import train as T
from ifmatch.config import apply_overrides
from ifmatch.model import IFMatchModel


def _grads(model, cfg, data, batch, share=1.0):
    """Gradients of every parameter of ``share * Eq. 8`` on ``batch`` (a fresh backward)."""
    model.zero_grad(set_to_none=True)
    terms = T.StepLoss(model, cfg, data)(batch)
    total, _ = T.total_loss(terms, T.loss_weights(cfg.loss))
    (total * share).backward()
    return {n: p.grad.detach().clone() for n, p in model.named_parameters()}, terms


@pytest.mark.parametrize("batch_size", [4, 5])  # shares 2 + 2 and 3 + 2
def test_shares_of_two_processes_average_to_the_one_process_gradient(batch_size):
    template, shapes = ellipsoid_training_data(n_shapes=6)
    data = T.TrainingSet(template, shapes)
    cfg = apply_overrides(regression_config("paper"), [f"train.batch_size={batch_size}"])
    torch.manual_seed(0)
    model = IFMatchModel(cfg.model, len(data))
    step = 1  # the second batch of epoch 0 wraps around to the epoch's first shapes
    full, _, rows = T.step_batch(data, cfg, step)
    assert torch.equal(rows, torch.unique(full["idx"])) and len(full["idx"]) == batch_size
    single, single_terms = _grads(model, cfg, data, full)
    # what DDP does with the two processes' backward passes: average them (the latent rows included)
    parts = [T.step_batch(data, cfg, step, r, 2) for r in range(2)]
    for k in full:  # the two shares are exactly the global batch, interleaved
        assert torch.equal(torch.cat([parts[0][0][k], parts[1][0][k]]), torch.cat([full[k][0::2], full[k][1::2]]))
    assert [p[1] for p in parts] == [2 * len(p[0]["idx"]) / batch_size for p in parts]
    per_rank = [_grads(model, cfg, data, b, share) for b, share, _ in parts]
    for n, g in single.items():
        avg = (per_rank[0][0][n] + per_rank[1][0][n]) / 2
        # float32 sums of a few thousand terms in another order: relative error ~1e-6 of the largest entry
        tol = 1e-5 * float(g.abs().max()) + 1e-12
        assert float((avg - g).abs().max()) <= tol, n
    for k, v in single_terms.items():  # the share-weighted mean of the terms is the global batch's term
        mixed = sum(float(t[1][k].detach()) * p[1] / 2 for t, p in zip(per_rank, parts))
        assert mixed == pytest.approx(float(v.detach()), rel=1e-5, abs=1e-9), k
    unscaled = [_grads(model, cfg, data, b)[0] for b, _, _ in parts]
    lat = (unscaled[0]["latents.weight"] + unscaled[1]["latents.weight"]) / 2
    off = float((lat - single["latents.weight"]).abs().max()) / float(single["latents.weight"].abs().max())
    if batch_size == 5:  # without the shares the 3 + 2 split weights the second process's shapes 1.5 x
        assert off > 0.1
    else:
        assert off < 1e-5


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


OVERRIDES = ("train.batch_size=5", "train.max_steps=4", "train.log_every=1", "train.checkpoint_every=2")


@pytest.mark.slow
def test_two_nodes_give_the_latents_and_weights_of_one_process(humans_dir, train_set, tmp_path):
    # Two torchrun agents on this machine stand in for two nodes: c10d rendezvous, one process per node, gloo.
    # batch_size 5 on 6 shapes: shares of 3 + 2, and the second step's batch wraps around the epoch.
    port, run = _free_port(), tmp_path / "ddp"
    sets = [a for o in OVERRIDES for a in ("--set", o)]
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nnodes", "2", "--nproc-per-node", "1",
           "--rdzv-backend", "c10d", "--rdzv-endpoint", f"127.0.0.1:{port}", "--rdzv-id", "test-ddp",
           "-m", "ifmatch", "train", "--preset", "quick", "--data", str(humans_dir), "--out", str(run),
           "--set", "train.max_minutes=none", *sets, "--no-progress", "--workers", "1"]
    nodes = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=subprocess_env())
             for _ in range(2)]
    outs = [p.communicate(timeout=1800) for p in nodes]  # a hang guard, not a timing
    for p, (_, err) in zip(nodes, outs):
        assert p.returncode == 0, err[-3000:]
    summaries = [json.loads(line) for out, _ in outs for line in out.splitlines() if line.startswith("{")]
    assert len(summaries) == 1 and summaries[0]["world"] == 2 and summaries[0]["steps"] == 4  # rank 0 only
    assert sorted(x.name for x in run.iterdir()) == ["config.json", "last.pt", "log.jsonl", "loss_curves.png"]

    one = tmp_path / "one"
    T.train(quick_cfg(*OVERRIDES), train_set, one, progress=False)
    rows, ref = T.read_log(run / "log.jsonl"), T.read_log(one / "log.jsonl")
    assert [r["step"] for r in rows] == [r["step"] for r in ref] == [1, 2, 3, 4]
    for r, q in zip(rows, ref):  # the logged terms are the global batch's
        for k, v in q.items():
            if k != "seconds":
                assert r[k] == pytest.approx(v, rel=1e-4, abs=1e-7), (r["step"], k)
    a, b = C.read_checkpoint(run / "last.pt")["model"], C.read_checkpoint(one / "last.pt")["model"]
    assert a.keys() == b.keys()
    for k in a:
        # Adam moves each entry by at most ~lr = 1e-3 a step whatever the gradient's size; an entry whose
        # gradient is at rounding level can move either way, so 4 steps bound any difference by 4e-3. Rounding
        # differences of the all-reduce are ~1e-7 relative; a wrong share or latent reduction moves whole rows.
        diff = (a[k] - b[k]).abs()
        frac = float((diff > 1e-5).float().mean())
        print(f"{k}: max |diff| {float(diff.max()):.3g}, fraction above 1e-5 {frac:.3g}")
        assert float(diff.max()) < 4e-3, k
        assert frac < 0.01, k
