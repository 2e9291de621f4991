"""Tests for ifmatch.train: the loss falls, determinism, checkpoints, resume (in process and after SIGKILL),
the batch-size check of DDP, ablation switches and CLI errors. Tiny anny data, quick preset."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from _fixtures import QUICK_STEPS, humans_dir, quick_cfg, quick_run, subprocess_env, train_set  # noqa: F401
from _synthetic import ellipsoid_training_data, regression_config
from ifmatch import checkpoint as C
from ifmatch import cli
from ifmatch.config import apply_overrides, config_hash
from ifmatch import train as T
from ifmatch.errors import CheckpointError, InputError
from ifmatch.model import IFMatchModel

TERMS = ("sdf_value", "sdf_offsurface", "sdf_normal", "sdf_eikonal", "surf", "sdr_surface", "sdr", "smooth",
         "vol", "latent", "total")


def _losses(rows):
    """The logged loss values of each row (everything but the wall time)."""
    return [{k: v for k, v in r.items() if k != "seconds"} for r in rows]


def _short_run(data, out, *overrides, steps=3):
    cfg = quick_cfg(f"train.max_steps={steps}", "train.log_every=1", *overrides)
    T.train(cfg, data, out, progress=False)
    return T.read_log(out / "log.jsonl")


def _steps_of(rows):
    return [r["step"] for r in rows]


# ----------------------------------------------------------------------------------------------------------
# the loss falls, determinism
# ----------------------------------------------------------------------------------------------------------
def test_quick_loss_falls(quick_run):
    rows = quick_run["rows"]
    assert _steps_of(rows) == list(range(1, QUICK_STEPS + 1))
    for k in ("total", "surf"):
        v = np.array([r[k] for r in rows])
        assert np.isfinite(v).all()
        first, last = v[:10].mean(), v[-10:].mean()
        assert last < 0.8 * first, f"{k}: first 10 mean {first:.4g}, last 10 mean {last:.4g}"
    assert quick_run["summary"]["steps"] == QUICK_STEPS
    for name in ("last.pt", "config.json", "log.jsonl"):
        assert (quick_run["dir"] / name).stat().st_size > 0
    assert not (quick_run["dir"] / "loss_curves.png").exists()  # figures are the command line's (on_finish)


def test_same_seed_same_losses(train_set, quick_run, tmp_path):
    # The session run is the same config with a larger max_steps, which must not change the first steps.
    rows = _short_run(train_set, tmp_path / "a", steps=5)
    assert _losses(rows) == _losses(quick_run["rows"][:5])
    other = _short_run(train_set, tmp_path / "b", "train.seed=1", steps=2)
    assert other[0]["total"] != rows[0]["total"]


# ----------------------------------------------------------------------------------------------------------
# regression: the losses of the first steps stay what they were before the refactor of issue 13
# ----------------------------------------------------------------------------------------------------------
# Recorded with the code of commit 4a741d4 (before the one-function-per-equation refactor of issue 13), by the
# calls of the test below, on the project's 2-core x86-64 machine.
RECORDED_TRAIN_PAPER = {  # term -> its value at steps 1, 2, 3
    "sdf_value": [0.2307417392730713, 0.1369244009256363, 0.09703858941793442],
    "sdf_offsurface": [7.250463909258542e-07, 0.020451487973332405, 0.1737152636051178],
    "sdf_normal": [1.0608350038528442, 0.7993869185447693, 0.6791354417800903],
    "sdf_eikonal": [0.7346963286399841, 0.6069552302360535, 0.5637782216072083],
    "surf": [0.5968332886695862, 0.5726826190948486, 0.5575568675994873],
    "sdr_surface": [-0.0, -0.0, -0.0],
    "sdr": [0.037722572684288025, 0.03384392336010933, 0.0409555546939373],
    "smooth": [0.020974621176719666, 0.04422634094953537, 0.08566026389598846],
    "vol": [0.008320512250065804, 0.06082293391227722, 0.12328991293907166],
    "latent": [0.0012173019349575043, 0.0012307733995839953, 0.0012054627295583487],
    "total": [1135.6175537109375, 812.5758666992188, 688.31005859375],
}
RECORDED_TRAIN_UPSTREAM = {  # term -> its value at steps 1, 2, 3
    "sdf_value": [0.2307417392730713, 0.13698239624500275, 0.09602544456720352],
    "sdf_offsurface": [7.250463909258542e-07, 0.020365893840789795, 0.19678455591201782],
    "sdf_normal": [1.0608350038528442, 0.7993749976158142, 0.6514410972595215],
    "sdf_eikonal": [0.7346963286399841, 0.6069214940071106, 0.5685140490531921],
    "surf": [0.3914516270160675, 0.3652213215827942, 0.3445625901222229],
    "sdr_surface": [0.04036020115017891, 0.0364711657166481, 0.04570116847753525],
    "sdr": [0.033574655652046204, 0.03006409853696823, 0.03618864715099335],
    "smooth": [0.020974621176719666, 0.045433491468429565, 0.08979304134845734],
    "vol": [1.0, 1.000007152557373, 1.0000739097595215],
    "latent": [0.0012173019349575043, 0.0011734673753380775, 0.0009609205299057066],
    "total": [2812.049072265625, 2375.73828125, 2223.531982421875],
}

# Tolerance from float32 arithmetic: unit roundoff u = 6e-8; each term is a mean over at most
# B * (n_sdf_surface + n_sdf_volume) = 3072 float32 values whose summation order may change with the CPU's
# vector width and the thread count (relative error <= n * u = 1.8e-4 in the worst case, ~sqrt(n) * u = 3e-6
# typically), carried through two Adam updates, which normalise the gradient and so do not amplify relative
# errors. A changed draw, weight or term moves these values by far more (checked by breaking each).
TRAIN_RTOL, TRAIN_ATOL = 2e-4, 1e-9


@pytest.mark.parametrize("loss", ["paper", "upstream"])
def test_training_losses_match_the_values_recorded_before_the_refactor(tmp_path, loss):
    template, shapes = ellipsoid_training_data()
    T.train(regression_config(loss), T.TrainingSet(template, shapes), tmp_path, progress=False)
    rows = T.read_log(tmp_path / "log.jsonl")
    assert _steps_of(rows) == [1, 2, 3]
    recorded = RECORDED_TRAIN_PAPER if loss == "paper" else RECORDED_TRAIN_UPSTREAM
    assert set(rows[0]) - {"step", "epoch", "seconds"} == set(recorded)
    for term, values in recorded.items():
        np.testing.assert_allclose([r[term] for r in rows], values, rtol=TRAIN_RTOL, atol=TRAIN_ATOL, err_msg=term)


def test_jacobian_points_put_smoothness_and_volume_on_a_subset_and_sdr_on_every_point():
    template, shapes = ellipsoid_training_data(n_shapes=4)
    data = T.TrainingSet(template, shapes)
    cfg = regression_config("paper")
    n = cfg.data.n_sdr
    M = n // 4
    sub = apply_overrides(cfg, [f"loss.jacobian_points={M}"])
    torch.manual_seed(0)
    model = IFMatchModel(cfg.model, len(data))
    batch = T.make_batch(data, np.arange(4), cfg, np.random.default_rng(0))
    first = dict(batch, t_volume=batch["t_volume"][:, :M], t_volume_sdf=batch["t_volume_sdf"][:, :M])
    full = T.StepLoss(model, cfg, data)(batch)
    on_first = T.StepLoss(model, cfg, data)(first)
    for mode in ("forward", "autograd"):
        terms = T.StepLoss(model, sub, data, jacobian=mode)(batch)
        for k in ("smooth", "vol"):  # the first M points' Jacobians only
            assert float(terms[k]) == pytest.approx(float(on_first[k]), rel=1e-5), (mode, k)
            assert float(terms[k]) != pytest.approx(float(full[k]), rel=1e-3), (mode, k)
        assert float(terms["sdr"]) == pytest.approx(float(full["sdr"]), rel=1e-6), mode  # every point
    # a subset as large as the batch is the full term; 0 (the default) leaves every config hash as it was
    same = T.StepLoss(model, apply_overrides(cfg, [f"loss.jacobian_points={n}"]), data)(batch)
    assert float(same["smooth"]) == pytest.approx(float(full["smooth"]), rel=1e-6)
    assert config_hash(apply_overrides(cfg, ["loss.jacobian_points=0"])) == config_hash(cfg)
    assert config_hash(sub) != config_hash(cfg)
    with pytest.raises(InputError, match="jacobian_points"):
        apply_overrides(cfg, ["loss.jacobian_points=-1"])


@pytest.mark.parametrize("activation", ["relu", "sine"])
def test_forward_mode_jacobian_step_equals_the_autograd_step(activation):
    # StepLoss's default forward-mode Jacobian against the three reverse-mode passes (losses.jacobian): same
    # terms and same gradients of every parameter up to float32 rounding (a mean of 2,000 float32 values
    # summed in another order: relative error ~1e-6; the gradients go through one more matmul chain)
    template, shapes = ellipsoid_training_data(n_shapes=4)
    data = T.TrainingSet(template, shapes)
    cfg = apply_overrides(regression_config("paper"), [f"model.def_activation={activation}"])
    assert cfg.loss.smooth > 0 and cfg.loss.vol > 0
    torch.manual_seed(0)
    model = IFMatchModel(cfg.model, len(data))
    batch = T.make_batch(data, np.arange(4), cfg, np.random.default_rng(0))
    out = {}
    for mode in ("forward", "autograd"):
        model.zero_grad(set_to_none=True)
        terms = T.StepLoss(model, cfg, data, jacobian=mode)(batch)
        T.total_loss(terms, T.loss_weights(cfg.loss))[0].backward()
        out[mode] = ({k: float(v.detach()) for k, v in terms.items()},
                     {n: q.grad.clone() for n, q in model.named_parameters() if q.grad is not None})
    (ft, fg), (at, ag) = out["forward"], out["autograd"]
    for k in at:
        assert ft[k] == pytest.approx(at[k], rel=1e-5, abs=1e-9), k
    assert fg.keys() == ag.keys()
    for n in ag:
        assert float((fg[n] - ag[n]).abs().max()) <= 1e-4 * float(ag[n].abs().max()) + 1e-12, n
    with pytest.raises(InputError, match="jacobian must be one of"):
        T.StepLoss(model, cfg, data, jacobian="finite-differences")


def test_train_step_is_one_adam_step_on_the_weighted_terms():
    template, shapes = ellipsoid_training_data(n_shapes=4)
    data = T.TrainingSet(template, shapes)
    cfg = regression_config("upstream")
    torch.manual_seed(0)
    model = IFMatchModel(cfg.model, len(data))
    opt = T.make_optimizer(model, cfg)
    assert [g["lr"] for g in opt.param_groups] == [cfg.train.lr, cfg.train.lr_latent]
    assert sum(len(g["params"]) for g in opt.param_groups) == len(list(model.parameters()))
    step_loss = T.StepLoss(model, cfg, data)
    batch = T.make_batch(data, np.arange(4), cfg, np.random.default_rng(0))
    before = model.latents.weight.detach().clone()
    phases = []
    total, terms = T.train_step(model, step_loss, opt, batch, mark=phases.append)
    assert phases == ["forward", "backward", "optimizer"]
    w = T.loss_weights(cfg.loss)
    assert total.item() == pytest.approx(sum(w[k] * v.item() for k, v in terms.items()), rel=1e-5)
    assert not torch.equal(model.latents.weight, before)  # the latents moved ...
    again, _ = T.train_step(model, step_loss, opt, batch)
    assert again.item() < total.item()  # ... and the same batch now costs less


def test_the_fused_adam_takes_the_steps_plain_adam_takes():
    # make_optimizer uses torch's fused Adam: three steps on the same batch land where the plain one lands
    template, shapes = ellipsoid_training_data(n_shapes=4)
    data = T.TrainingSet(template, shapes)
    cfg = regression_config("upstream")
    batch = T.make_batch(data, np.arange(4), cfg, np.random.default_rng(0))
    ends = []
    for fused in (True, False):
        torch.manual_seed(0)
        model = IFMatchModel(cfg.model, len(data))
        start = torch.cat([p.detach().flatten() for p in model.parameters()])
        opt = T.make_optimizer(model, cfg)
        if not fused:
            opt = torch.optim.Adam([{"params": g["params"], "lr": g["lr"]} for g in opt.param_groups])
        assert all(bool(g.get("fused")) is fused for g in opt.param_groups)
        for _ in range(3):
            T.train_step(model, T.StepLoss(model, cfg, data), opt, batch)
        ends.append(torch.cat([p.detach().flatten() for p in model.parameters()]))
        assert float((ends[-1] - start).abs().max()) > 1e-4  # the steps moved the parameters
    torch.testing.assert_close(ends[0], ends[1], rtol=1e-4, atol=1e-6)


def test_make_optimizer_falls_back_to_plain_adam_where_fused_is_refused(monkeypatch):
    # a device or dtype without fused Adam: the second try gets fresh groups (not the first try's, which torch
    # filled with fused=True), with every parameter in them
    real = torch.optim.Adam

    def no_fused(groups, **kw):
        if kw.get("fused"):
            real(groups, **kw)
            raise RuntimeError("fused Adam is not supported here")
        return real(groups, **kw)

    monkeypatch.setattr(torch.optim, "Adam", no_fused)
    cfg = regression_config("upstream")
    model = IFMatchModel(cfg.model, 4)
    opt = T.make_optimizer(model, cfg)
    assert not any(g.get("fused") for g in opt.param_groups)
    assert sum(len(g["params"]) for g in opt.param_groups) == len(list(model.parameters()))
    assert [g["lr"] for g in opt.param_groups] == [cfg.train.lr, cfg.train.lr_latent]


def test_step_indices_cover_each_epoch_and_split_across_processes():
    n, bs = 10, 4
    spe = T.steps_per_epoch(n, bs)
    for epoch in range(2):
        seen = np.concatenate([T.step_indices(0, epoch * spe + k, n, bs) for k in range(spe)])
        assert len(seen) == spe * bs and set(seen) == set(range(n))  # the last batch wraps around
        np.testing.assert_array_equal(seen[:n], T.epoch_permutation(0, epoch, n))
    full = T.step_indices(0, 1, n, bs)
    np.testing.assert_array_equal(np.sort(np.concatenate([T.step_indices(0, 1, n, bs, r, 2) for r in range(2)])),
                                  np.sort(full))


# ----------------------------------------------------------------------------------------------------------
# resume
# ----------------------------------------------------------------------------------------------------------
def test_resume_with_changed_config_or_data_fails(quick_run, train_set, tmp_path):
    run = tmp_path / "run"
    shutil.copytree(quick_run["dir"], run)
    cfg_text = (run / "config.json").read_text()
    changed = quick_cfg(f"train.max_steps={QUICK_STEPS}", "train.log_every=1", "loss.surf=400")
    with pytest.raises(CheckpointError, match="another config"):
        T.train(changed, train_set, run, resume=True, progress=False)
    assert (run / "config.json").read_text() == cfg_text  # the refused resume did not overwrite it
    fewer = T.TrainingSet(train_set.template, [(s.name, _pre(train_set, i)) for i, s in
                                              enumerate(train_set.shapes[:-1])])
    with pytest.raises(CheckpointError, match="other data"):
        T.train(quick_run["cfg"], fewer, run, resume=True, progress=False)


def _pre(data, i):
    """A TrainingSet input dict rebuilt from a loaded shape (vertices only matter through surface_targets)."""
    s = data.shapes[i]
    tv = np.asarray(data.template["vertices"])
    return {"vertices": tv, "faces": data.template["faces"], "surface_points": s.surface_points.numpy(),
            "surface_normals": s.surface_normals.numpy(), "volume_points": s.volume_points.numpy(),
            "volume_sdf": s.volume_sdf.numpy()}


class _Killed(Exception):
    pass


def test_resume_in_process_continues_exactly(quick_run, train_set, tmp_path, monkeypatch):
    """A run dies after step 13 (checkpoint at 10, log rows up to 13); resume gives steps 1..20 once each,
    and the losses of the uninterrupted run (the session run: same seed, same per-step draws)."""
    cfg = quick_cfg("train.max_steps=20", "train.log_every=1", "train.checkpoint_every=10")
    run = tmp_path / "run"
    real = T.make_batch
    calls = {"n": 0}

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 14:
            raise _Killed
        return real(*a, **k)

    monkeypatch.setattr(T, "make_batch", dying)
    with pytest.raises(_Killed):
        T.train(cfg, train_set, run, progress=False)
    monkeypatch.setattr(T, "make_batch", real)
    assert C.read_checkpoint(run / "last.pt")["step"] == 10
    assert _steps_of(T.read_log(run / "log.jsonl")) == list(range(1, 14))
    summary = T.train(cfg, train_set, run, resume=True, progress=False)
    assert summary["steps"] == 20 and C.read_checkpoint(run / "last.pt")["step"] == 20
    rows = T.read_log(run / "log.jsonl")
    assert _steps_of(rows) == list(range(1, 21))
    # same config but max_steps / checkpoint_every, neither of which changes steps 1..20
    assert _losses(rows) == _losses(quick_run["rows"][:20])


def test_fresh_run_over_a_checkpoint_is_refused_and_keeps_it(train_set, tmp_path):
    run = tmp_path / "run"
    T.train(quick_cfg("train.max_steps=2", "train.log_every=1"), train_set, run, progress=False)
    before = (run / "last.pt").read_bytes(), (run / "log.jsonl").read_text()
    with pytest.raises(InputError, match="already exists.*--resume.*--overwrite"):
        T.train(quick_cfg("train.max_steps=3"), train_set, run, progress=False)
    assert ((run / "last.pt").read_bytes(), (run / "log.jsonl").read_text()) == before
    summary = T.train(quick_cfg("train.max_steps=1"), train_set, run, overwrite=True, progress=False)
    assert summary["steps"] == 1 and C.read_checkpoint(run / "last.pt")["step"] == 1


def test_cli_refuses_a_fresh_run_over_a_checkpoint_before_preprocessing(tmp_path, monkeypatch, capsys):
    from ifmatch import cli

    (tmp_path / "last.pt").write_bytes(b"hours of training")
    monkeypatch.setattr(T, "load_training_set", lambda *a, **k: pytest.fail("preprocessed before the check"))
    rc = cli.main(["train", "--preset", "quick", "--data", str(tmp_path / "no_data"), "--out", str(tmp_path)])
    assert rc != 0 and "already exists" in capsys.readouterr().err
    assert (tmp_path / "last.pt").read_bytes() == b"hours of training"


def test_resume_without_checkpoint_starts_from_scratch(train_set, quick_run, tmp_path):
    cfg = quick_cfg("train.max_steps=2", "train.log_every=1")
    summary = T.train(cfg, train_set, tmp_path / "new", resume=True, progress=False)
    assert summary["steps"] == 2
    assert _losses(T.read_log(tmp_path / "new" / "log.jsonl")) == _losses(quick_run["rows"][:2])


@pytest.mark.slow
def test_resume_after_sigkill(humans_dir, quick_run, tmp_path):
    run = tmp_path / "run"
    sets = ["--set", "train.max_steps=60", "--set", "train.checkpoint_every=10", "--set", "train.max_minutes=none"]
    args = ["train", "--preset", "quick", "--data", str(humans_dir), "--out", str(run), *sets, "--no-progress",
            "--workers", "1"]
    proc = subprocess.Popen([sys.executable, "-m", "ifmatch", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, env=subprocess_env())
    deadline = time.time() + 1800  # a hang guard: a loaded machine may take minutes to the first checkpoint
    try:
        while not (run / "last.pt").exists() and proc.poll() is None and time.time() < deadline:
            time.sleep(0.02)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, f"training ended before the kill: {proc.stderr.read()[-2000:]}"
    killed_at = C.read_checkpoint(run / "last.pt")["step"]
    assert killed_at in (10, 20, 30, 40, 50)
    assert cli.main([*args, "--resume"]) == 0
    assert C.read_checkpoint(run / "last.pt")["step"] == 60
    rows = T.read_log(run / "log.jsonl")
    assert _steps_of(rows) == list(range(5, 61, 5))  # quick preset logs every 5 steps; no step twice
    # the uninterrupted session run (same seed and step budget; it logs every step and checkpoints at other
    # steps, neither of which changes the losses): the same losses at every logged step, bit for bit
    ref = {r["step"]: r for r in _losses(quick_run["rows"])}
    assert _losses(rows) == [ref[s] for s in _steps_of(rows)]


# ----------------------------------------------------------------------------------------------------------
# DDP
# ----------------------------------------------------------------------------------------------------------
# (two processes against one on the same global batch: tests/test_ddp.py)
def test_batch_smaller_than_world_is_an_input_error(train_set, tmp_path, monkeypatch):
    monkeypatch.setattr(T, "_dist_info", lambda: (0, 2))
    with pytest.raises(InputError, match="at least the number of processes"):
        T.train(quick_cfg("train.batch_size=1", "train.max_steps=1"), train_set, tmp_path, progress=False)
    assert not (tmp_path / "last.pt").exists()


# ----------------------------------------------------------------------------------------------------------
# ablation switches
# ----------------------------------------------------------------------------------------------------------
def test_without_field_regularisers(train_set, tmp_path):
    rows = _short_run(train_set, tmp_path, "loss.sdr=0", "loss.smooth=0", "loss.vol=0")
    for r in rows:
        assert r["sdr"] == r["smooth"] == r["vol"] == 0.0
        assert r["surf"] > 0 and r["sdf_value"] > 0 and np.isfinite(r["total"])


def test_without_sdfnet(train_set, tmp_path):
    rows = _short_run(train_set, tmp_path, "model.use_sdfnet=false")
    for r in rows:
        assert r["sdf_value"] == r["sdf_offsurface"] == r["sdf_normal"] == r["sdf_eikonal"] == 0.0
        assert r["surf"] > 0 and r["sdr"] > 0 and np.isfinite(r["total"])
    model, cfg, _ = C.load_model(tmp_path / "last.pt")
    assert model.sdfnet is None and cfg.model.use_sdfnet is False


def test_linear_sdr_kernel_changes_only_sdr(train_set, quick_run, tmp_path):
    r = _short_run(train_set, tmp_path, "loss.sdr_kernel=linear", steps=1)[0]
    ref = quick_run["rows"][0]  # same seed: same init and same first batch
    assert r["surf"] == ref["surf"] and r["sdf_value"] == ref["sdf_value"]
    assert np.isfinite(r["sdr"]) and r["sdr"] != ref["sdr"]


def test_displacement_volume_form(train_set, quick_run, tmp_path):
    # near-identity init: det(I + grad D) ~ 1 (paper form, L_vol ~ 0), det(grad D) ~ 0 (public code, L_vol ~ 1)
    r = _short_run(train_set, tmp_path, "loss.volume_form=displacement", steps=2)
    assert r[0]["vol"] > 0.5 > quick_run["rows"][0]["vol"]
    assert all(np.isfinite(x["total"]) for x in r)


def test_sine_deformation_network(train_set, tmp_path):
    rows = _short_run(train_set, tmp_path, "model.def_activation=sine")
    assert all(np.isfinite(r[k]) for r in rows for k in TERMS)
    _, cfg, _ = C.load_model(tmp_path / "last.pt")
    assert cfg.model.def_activation == "sine"


def test_grad_clip_is_applied(train_set, tmp_path, monkeypatch):
    seen = []
    real = torch.nn.utils.clip_grad_norm_

    def spy(params, max_norm, *a, **k):
        seen.append(max_norm)
        return real(params, max_norm, *a, **k)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", spy)
    _short_run(train_set, tmp_path / "a", steps=2)
    assert seen == []
    _short_run(train_set, tmp_path / "b", "train.grad_clip=0.5", steps=2)
    assert seen == [0.5, 0.5]


# ----------------------------------------------------------------------------------------------------------
# CLI errors
# ----------------------------------------------------------------------------------------------------------
def test_cli_missing_data_dir_exits_2(tmp_path, capsys):
    code = cli.main(["train", "--preset", "quick", "--data", str(tmp_path / "missing_dir"), "--out",
                     str(tmp_path / "r"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert len(err) == 1 and err[0].startswith("ifmatch: error:") and "missing_dir" in err[0], err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("item", ["train.no_such_key=1", "nosection.x=1", "train.max_steps=ten", "loss.sdr"])
def test_cli_bad_override_exits_2(humans_dir, tmp_path, capsys, item):
    code = cli.main(["train", "--preset", "quick", "--data", str(humans_dir), "--out", str(tmp_path / "r"),
                     "--set", item, "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("ifmatch: error:")
    assert not (tmp_path / "r").exists()


def test_cli_loss_weights_replaces_the_loss_section_then_set_applies(humans_dir, tmp_path):
    from ifmatch.config import LOSS_WEIGHTS

    run = tmp_path / "up"
    code = cli.main(["train", "--preset", "quick", "--data", str(humans_dir), "--out", str(run), "--loss-weights",
                     "upstream", "--set", "loss.smooth=7", "--set", "train.max_steps=1", "--no-progress",
                     "--workers", "1"])
    assert code == 0
    loss = json.loads((run / "config.json").read_text())["loss"]
    assert loss["smooth"] == 7.0  # --set after the weight set
    assert {k: v for k, v in loss.items() if k != "smooth"} == {
        k: v for k, v in LOSS_WEIGHTS["upstream"].items() if k != "smooth"}
    assert loss != {**LOSS_WEIGHTS["paper"], "smooth": 7.0}
    with pytest.raises(SystemExit):
        cli.main(["train", "--data", str(humans_dir), "--out", str(run), "--loss-weights", "nope"])
