"""Tests of ifmatch.model: shapes, batching, dropout modes, gradients, parameter counts, identity at init."""

import dataclasses

import pytest
import torch

from ifmatch.config import PRESETS, ModelConfig, apply_overrides, get_preset
from ifmatch.errors import InputError
from ifmatch.model import IFMatchModel, count_parameters, describe

QUICK = get_preset("quick").model


def _model(cfg: ModelConfig = QUICK, n: int = 6, seed: int = 0) -> IFMatchModel:
    torch.manual_seed(seed)
    return IFMatchModel(cfg, n)


def _pts(B: int, N: int, seed: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, N, 3, generator=g) * 2 - 1


def test_output_shapes_and_deform_adds_displacement():
    m = _model().eval()
    z = m.latent(torch.tensor([0, 3, 5]))
    x = _pts(3, 40)
    assert z.shape == (3, QUICK.latent_dim)
    assert m.sdf(z, x).shape == (3, 40)
    d = m.displacement(z, x)
    assert d.shape == (3, 40, 3)
    torch.testing.assert_close(m.deform(z, x), x + d)


def test_latent_init_and_mean():
    m = _model(n=200)
    w = m.latents.weight
    assert w.std().item() == pytest.approx(0.01, rel=0.1)
    torch.testing.assert_close(m.mean_latent(), w.mean(0))
    assert not m.mean_latent().requires_grad
    with pytest.raises(InputError):
        m.latent(torch.tensor([200]))
    with pytest.raises(InputError):
        m.latent(torch.tensor([0.0]))


def test_batching_matches_shapes_alone_and_latents_matter():
    m = _model().eval()
    idx = torch.tensor([0, 1, 2, 1])
    z = m.latent(idx)
    x = _pts(1, 64).expand(4, -1, -1)  # the same points for every shape
    with torch.no_grad():
        s, d = m.sdf(z, x), m.deform(z, x)
        for k in range(4):
            torch.testing.assert_close(s[k], m.sdf(z[k:k + 1], x[k:k + 1])[0], rtol=1e-5, atol=1e-6)
            torch.testing.assert_close(d[k], m.deform(z[k:k + 1], x[k:k + 1])[0], rtol=1e-5, atol=1e-6)
    # the same latent gives the same field, different latents different fields
    torch.testing.assert_close(s[1], s[3]) ; torch.testing.assert_close(d[1], d[3])
    assert (s[0] - s[1]).abs().max() > 1e-5 and (d[0] - d[2]).abs().max() > 1e-5


def test_params_then_with_equals_direct_and_chunking():
    m = _model().eval()
    z = m.latent(torch.tensor([1, 4]))
    x = _pts(2, 101)
    with torch.no_grad():
        ps, pd = m.sdf_params(z), m.deform_params(z)
        torch.testing.assert_close(m.sdf_with(ps, x), m.sdf(z, x))
        torch.testing.assert_close(m.deform_with(pd, x), m.deform(z, x))
        torch.testing.assert_close(m.sdf_with(ps, x, chunk=30), m.sdf_with(ps, x), rtol=1e-5, atol=1e-6)
        torch.testing.assert_close(m.deform_with(pd, x, chunk=7), m.deform_with(pd, x), rtol=1e-5, atol=1e-6)
        # one parameter set evaluated on several point sets
        p1 = m.deform_params(z[:1])
        torch.testing.assert_close(m.deform_with(p1, x)[1], m.deform_with(p1, x[1:2])[0], rtol=1e-5, atol=1e-6)


def test_bad_inputs():
    m = _model()
    z = m.latent(torch.tensor([0]))
    with pytest.raises(InputError):
        m.sdf(z, torch.rand(1, 5, 2))
    with pytest.raises(InputError):
        m.deform(torch.rand(1, QUICK.latent_dim + 1), torch.rand(1, 5, 3))
    with pytest.raises(InputError):
        IFMatchModel(QUICK, 0)
    with pytest.raises(InputError):
        IFMatchModel(get_preset("quick"), 3)  # a whole Config, not its model section


def test_dropout_train_vs_eval_and_test_time_dropout():
    cfg = dataclasses.replace(QUICK, dropout=0.2, sdf_dropout=0.2, def_dropout=0.2)
    m = _model(cfg)
    z = m.latent(torch.tensor([0, 1]))
    x = _pts(2, 50)
    m.train()
    assert not torch.equal(m.sdf(z, x), m.sdf(z, x))
    assert not torch.equal(m.deform(z, x), m.deform(z, x))
    m.eval()
    with torch.no_grad():
        assert torch.equal(m.sdf(z, x), m.sdf(z, x)) and torch.equal(m.deform(z, x), m.deform(z, x))
    tt = _model(dataclasses.replace(cfg, test_time_dropout=True)).eval()
    with torch.no_grad():
        zt = tt.latent(torch.tensor([0]))
        assert not torch.equal(tt.deform(zt, x[:1]), tt.deform(zt, x[:1]))


@pytest.mark.parametrize("activation", ["relu", "sine"])
def test_gradients_reach_latents_and_every_hypernetwork_parameter(activation):
    cfg = dataclasses.replace(QUICK, def_activation=activation, dropout=0.2)
    m = _model(cfg).train()
    idx = torch.tensor([0, 2])
    x = _pts(2, 30).requires_grad_()
    z = m.latent(idx)
    sdf = m.sdf(z, x)
    # an eikonal-style term needs second derivatives through the batched SIREN
    (grad_x,) = torch.autograd.grad(sdf.sum(), x, create_graph=True)
    loss = sdf.pow(2).mean() + (grad_x.norm(dim=-1) - 1).pow(2).mean() + m.deform(z, x).pow(2).mean()
    loss.backward()
    assert m.latents.weight.grad[idx].abs().sum(1).min() > 0
    assert m.latents.weight.grad[1].abs().sum() == 0  # not in the batch
    for name, p in m.named_parameters():
        if name != "latents.weight":
            assert p.grad is not None and p.grad.abs().sum() > 0, name


@pytest.mark.parametrize("activation", ["relu", "sine"])
@pytest.mark.parametrize("preset", ["quick", "cpu"])
def test_fresh_model_is_near_identity_and_sdf_small(activation, preset):
    cfg = dataclasses.replace(get_preset(preset).model, def_activation=activation)
    m = _model(cfg, n=4).eval()
    z = m.latents.weight
    x = _pts(4, 2000)
    with torch.no_grad():
        d = m.displacement(z, x)
        s = m.sdf(z, x)
    assert d.pow(2).mean().sqrt() < 0.02 and d.abs().max() < 0.1
    # SDFNet predicts a SIREN at init: outputs of order 1/omega_0, not O(1)
    assert 1e-3 < s.std() < 0.2 and s.abs().max() < 1.0


def test_without_the_small_output_init_a_relu_field_is_far_from_identity():
    # documents why def_out_init_scale exists: with the standard ReLU init the template starts torn apart
    cfg = dataclasses.replace(get_preset("cpu").model, def_activation="relu", def_out_init_scale=1.0)
    m = _model(cfg, n=2).eval()
    with torch.no_grad():
        d = m.displacement(m.latents.weight, _pts(2, 2000))
    assert d.pow(2).mean().sqrt() > 0.1


def test_without_sdfnet():
    cfg = dataclasses.replace(QUICK, use_sdfnet=False)
    m = _model(cfg)
    assert m.hyper_s is None and m.sdfnet is None
    z = m.latent(torch.tensor([0]))
    with pytest.raises(InputError, match="use_sdfnet"):
        m.sdf(z, _pts(1, 5))
    assert m.deform(z, _pts(1, 5)).shape == (1, 5, 3)
    c = m.parameter_counts()
    assert c["hyper_s"] == 0 and c["sdfnet_per_shape"] == 0 and c == count_parameters(cfg, 6)


@pytest.mark.parametrize("preset", ["quick", "cpu"])
def test_parameter_counts_match_the_analytic_count(preset):
    cfg = get_preset(preset).model
    m = _model(cfg, n=10)
    c = m.parameter_counts()
    assert c == count_parameters(cfg, 10)
    assert c["total"] == sum(p.numel() for p in m.parameters())
    assert c["latents"] == 10 * cfg.latent_dim


def test_parameter_counts_of_upstream_sizes():
    # docs/method_notes.md: heads latent -> 256 -> 256 -> numel; ~105M parameters at width 256, ~411M at width 512
    c256 = count_parameters(ModelConfig(latent_dim=256, sdf_hidden=256, def_hidden=256, hyper_hidden=256))
    c512 = count_parameters(ModelConfig(latent_dim=512, sdf_hidden=512, def_hidden=512, hyper_hidden=256))
    assert 103e6 < c256["networks"] < 107e6
    assert 405e6 < c512["networks"] < 415e6
    # the hypernetwork dwarfs the nets it predicts: (hyper_hidden + 1) parameters per predicted parameter
    assert c256["hyper_d"] > 256 * c256["defieldnet_per_shape"]


def test_describe_every_preset(capsys):
    counts = {}
    for name in sorted(PRESETS):
        text = describe(get_preset(name))
        print(text)
        assert "Hyper-S" in text and "Hyper-D" in text and "total" in text
        counts[name] = count_parameters(get_preset(name).model, get_preset(name).data.n_train)["total"]
    assert counts["quick"] < 2e5 < counts["cpu"] < 1e7 < counts["paper"]
    assert "SDFNet off" in describe(apply_overrides(get_preset("quick"), ["model.use_sdfnet=false"]))
    assert describe(QUICK).startswith("model:")
    with pytest.raises(InputError):
        describe("paper")
    assert "quick" in capsys.readouterr().out
