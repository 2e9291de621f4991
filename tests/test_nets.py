"""Tests of ifmatch.nets: SIREN / ReLU init, the batched MLP against a per-shape loop, hypernetwork init."""

import math

import pytest
import torch
import torch.nn.functional as F

from ifmatch.errors import InputError
from ifmatch.nets import (
    BatchedMLP, Dropout, HyperHead, HyperNetwork, batched_mlp, batched_mlp_jacobian, bias_init_, init_target_layer_,
    mlp_layer_shapes, relu_init_, relu_mlp_jacobian, set_test_time_dropout, siren_init_,
)


def _uniform_std(bound: float) -> float:
    return bound / math.sqrt(3.0)


def test_siren_init_ranges():
    g = torch.Generator().manual_seed(0)
    w = siren_init_(torch.empty(256, 3), is_first=True, omega_0=30.0, generator=g)
    assert w.abs().max() <= 1 / 3 and w.std().item() == pytest.approx(_uniform_std(1 / 3), rel=0.05)
    w = siren_init_(torch.empty(256, 256), is_first=False, omega_0=30.0, generator=g)
    bound = math.sqrt(6 / 256) / 30
    assert w.abs().max() <= bound and w.abs().max() > 0.95 * bound
    assert w.std().item() == pytest.approx(_uniform_std(bound), rel=0.02)
    b = bias_init_(torch.empty(4096), 256, generator=g)
    assert b.abs().max() <= 1 / 16 and b.std().item() == pytest.approx(_uniform_std(1 / 16), rel=0.05)


def test_relu_init_preserves_second_moment():
    g = torch.Generator().manual_seed(0)
    w = relu_init_(torch.empty(512, 512), generator=g)
    assert w.abs().max() <= math.sqrt(6 / 512)
    x = torch.randn(4000, 512, generator=g)
    h = torch.relu(x @ w.T)
    # He init: E[h^2] of a ReLU layer's output equals the input's per-unit variance (1 here)
    assert (h ** 2).mean().item() == pytest.approx(1.0, rel=0.1)


def test_init_target_layer_out_scale():
    g = torch.Generator().manual_seed(1)
    W, b = init_target_layer_(torch.empty(3, 64), torch.empty(3), 2, 3, "relu", out_scale=0.01, generator=g)
    assert W.abs().max() <= 0.01 * math.sqrt(3 / 64) and b.abs().max() <= 0.01 / 8
    with pytest.raises(InputError):
        init_target_layer_(torch.empty(3, 4), torch.empty(3), 0, 2, "tanh")


def test_mlp_layer_shapes():
    assert mlp_layer_shapes(3, 8, 2, 1) == [(8, 3), (8, 8), (8, 8), (1, 8)]
    assert mlp_layer_shapes(3, 8, 0, 3) == [(8, 3), (3, 8)]
    with pytest.raises(InputError):
        mlp_layer_shapes(3, 0, 1, 1)


def _random_params(B, shapes, g):
    return [(torch.randn(B, o, i, generator=g) * 0.3, torch.randn(B, o, generator=g) * 0.3) for o, i in shapes]


@pytest.mark.parametrize("activation", ["sine", "relu"])
def test_batched_mlp_matches_per_shape_loop(activation):
    g = torch.Generator().manual_seed(0)
    B, N = 3, 17
    params = _random_params(B, mlp_layer_shapes(3, 5, 2, 2), g)
    x = torch.randn(B, N, 3, generator=g)
    out = batched_mlp(params, x, activation=activation, omega_0=2.0)
    assert out.shape == (B, N, 2)
    for s in range(B):
        h = x[s]
        for i, (W, b) in enumerate(params):
            h = F.linear(h, W[s], b[s])
            if i < len(params) - 1:
                h = torch.sin(2.0 * h) if activation == "sine" else torch.relu(h)
        torch.testing.assert_close(out[s], h, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("activation", ["relu", "sine"])
@pytest.mark.parametrize("n_hidden", [0, 2])
@pytest.mark.parametrize("param_batch", [3, 1])
def test_batched_mlp_jacobian_is_jacrev_of_batched_mlp(activation, n_hidden, param_batch):
    # oracle: torch.func.jacrev of the plain forward, point by point, in float64 (no rounding to argue about)
    g = torch.Generator().manual_seed(1)
    B, N = 3, 11
    params = [(W.double(), b.double()) for W, b in _random_params(param_batch, mlp_layer_shapes(3, 6, n_hidden, 3), g)]
    x = torch.randn(B, N, 3, generator=g, dtype=torch.float64)
    y, jac = batched_mlp_jacobian(params, x, activation=activation, omega_0=2.0)
    assert y.shape == (B, N, 3) and jac.shape == (B, N, 3, 3)
    torch.testing.assert_close(y, batched_mlp(params, x, activation=activation, omega_0=2.0), rtol=1e-12, atol=1e-12)
    for s in range(B):
        sp = [(W[min(s, param_batch - 1)][None], b[min(s, param_batch - 1)][None]) for W, b in params]

        def f(p, sp=sp):
            return batched_mlp(sp, p.view(1, 1, 3), activation=activation, omega_0=2.0).view(3)

        oracle = torch.func.vmap(torch.func.jacrev(f))(x[s])
        torch.testing.assert_close(jac[s], oracle, rtol=1e-10, atol=1e-12)


def test_batched_mlp_jacobian_gradients_are_those_of_the_reverse_mode_jacobian():
    # training back-propagates through the Jacobian: the parameter gradients of a loss on (y, J) must equal
    # those through torch.autograd's create_graph Jacobian (losses.jacobian's way), float64
    g = torch.Generator().manual_seed(2)
    params = [(W.double().requires_grad_(), b.double().requires_grad_())
              for W, b in _random_params(2, mlp_layer_shapes(3, 5, 2, 3), g)]
    x = torch.randn(2, 7, 3, generator=g, dtype=torch.float64)

    def loss(y, jac):
        return (jac ** 2).sum() + jac.det().sum() + y.pow(3).sum()

    y, jac = batched_mlp_jacobian(params, x, activation="relu")
    fwd = torch.autograd.grad(loss(y, jac), [t for p in params for t in p])
    xr = x.clone().requires_grad_(True)
    yr = batched_mlp(params, xr, activation="relu")
    rows = [torch.autograd.grad(yr[..., i].sum(), xr, create_graph=True)[0] for i in range(3)]
    rev = torch.autograd.grad(loss(yr, torch.stack(rows, dim=-2)), [t for p in params for t in p])
    for a, b in zip(fwd, rev):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("n_hidden", [0, 1, 2])
@pytest.mark.parametrize("param_batch", [3, 1])
def test_fused_relu_jacobian_matches_the_autograd_one_in_values_and_every_gradient(n_hidden, param_batch):
    # relu_mlp_jacobian writes its backward out by hand: every input's gradient (weights, biases, points) of a
    # loss on both outputs, and of each output alone, against the layer-by-layer autograd version, float64
    g = torch.Generator().manual_seed(3)
    params = [(W.double().requires_grad_(), b.double().requires_grad_())
              for W, b in _random_params(param_batch, mlp_layer_shapes(3, 6, n_hidden, 3), g)]
    x = torch.randn(3, 11, 3, generator=g, dtype=torch.float64, requires_grad=True)
    leaves = [x] + [t for p in params for t in p]
    losses = [lambda y, j: (j ** 2).sum() + j.det().sum() + y.pow(3).sum(),
              lambda y, j: (y * torch.arange(3.0, dtype=y.dtype)).sum(), lambda y, j: j.sin().sum()]
    for loss in losses:
        y, jac = relu_mlp_jacobian(params, x)
        fused = torch.autograd.grad(loss(y, jac), leaves, allow_unused=True, materialize_grads=True)
        y0, jac0 = batched_mlp_jacobian(params, x, activation="relu", fused=False)
        plain = torch.autograd.grad(loss(y0, jac0), leaves, allow_unused=True, materialize_grads=True)
        torch.testing.assert_close(y, y0, rtol=1e-12, atol=1e-12)
        torch.testing.assert_close(jac, jac0, rtol=1e-12, atol=1e-12)
        for a, b in zip(fused, plain):
            torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    # the default ReLU path is the fused one, and it leaves no graph for a second derivative
    y, jac = batched_mlp_jacobian(params, x, activation="relu")
    (gx,) = torch.autograd.grad(jac.sum() + y.sum(), x, create_graph=True)
    with pytest.raises(RuntimeError):
        gx.sum().backward()


def test_batched_mlp_jacobian_rejects_bad_shapes():
    params = _random_params(2, mlp_layer_shapes(3, 4, 1, 3), torch.Generator().manual_seed(0))
    with pytest.raises(InputError, match="parameters for 2 shapes"):
        batched_mlp_jacobian(params, torch.zeros(3, 5, 3))
    with pytest.raises(InputError, match="points must be"):
        batched_mlp_jacobian(params, torch.zeros(5, 3))


def test_batched_mlp_broadcasts_one_parameter_set():
    g = torch.Generator().manual_seed(0)
    params = _random_params(1, mlp_layer_shapes(3, 4, 1, 1), g)
    x = torch.randn(4, 9, 3, generator=g)
    out = batched_mlp(params, x)
    for s in range(4):
        torch.testing.assert_close(out[s], batched_mlp(params, x[s:s + 1])[0])


def test_batched_mlp_rejects_bad_shapes():
    g = torch.Generator().manual_seed(0)
    params = _random_params(2, mlp_layer_shapes(3, 4, 1, 1), g)
    with pytest.raises(InputError):
        batched_mlp(params, torch.randn(2, 5, 2))           # wrong input dim
    with pytest.raises(InputError):
        batched_mlp(params, torch.randn(3, 5, 3))           # 2 parameter sets, 3 point sets
    with pytest.raises(InputError):
        batched_mlp(params, torch.randn(5, 3))              # not batched
    with pytest.raises(InputError):
        batched_mlp(params, torch.randn(2, 5, 3), activation="tanh")


def test_hyperhead_near_zero_latent_outputs_its_bias_sample():
    torch.manual_seed(0)
    sample = siren_init_(torch.empty(64, 64), is_first=False).flatten()
    head = HyperHead(32, 64, 1, sample.numel(), dropout=0.0)
    head.set_output_bias(sample)
    z = torch.randn(5, 32) * 0.01
    out = head(z)
    assert out.shape == (5, sample.numel())
    # the 1/100-scaled last layer adds a perturbation far smaller than the sample's spread ...
    assert (out - sample).std().item() < 0.3 * sample.std().item()
    # ... which still depends on the latent
    assert (out[0] - out[1]).abs().max().item() > 0
    with pytest.raises(InputError):
        head.set_output_bias(torch.zeros(3))


def test_hypernetwork_predicts_siren_init_statistics():
    torch.manual_seed(0)
    H, omega = 128, 30.0
    shapes = mlp_layer_shapes(3, H, 2, 1)
    hyper = HyperNetwork(64, shapes, hidden=64, n_hidden_layers=1, activation="sine", omega_0=omega)
    z = torch.randn(4, 64) * 0.01
    params = hyper(z)
    assert len(params) == len(shapes) and hyper.n_target_params == sum(o * i + o for o, i in shapes)
    for i, ((W, b), (o, n_in)) in enumerate(zip(params, shapes)):
        assert W.shape == (4, o, n_in) and b.shape == (4, o)
        bound = 1 / n_in if i == 0 else math.sqrt(6 / n_in) / omega
        # the init range, up to the small latent-dependent perturbation of the 1/100-scaled last head layer
        assert torch.quantile(W.abs().flatten(), 0.99).item() <= 1.5 * bound
        if W[0].numel() > 100:
            assert W.std().item() == pytest.approx(_uniform_std(bound), rel=0.15)
        assert torch.quantile(b.abs().flatten(), 0.99).item() <= 1.5 / math.sqrt(n_in)


def test_fresh_hyper_sdfnet_outputs_like_a_siren_at_init():
    g = torch.Generator().manual_seed(0)
    shapes = mlp_layer_shapes(3, 128, 2, 1)
    x = torch.rand(1, 4000, 3, generator=g) * 2 - 1
    stds_siren, stds_hyper = [], []
    for seed in range(4):
        torch.manual_seed(seed)
        plain = [init_target_layer_(torch.empty(o, i), torch.empty(o), k, len(shapes), "sine") for k, (o, i) in enumerate(shapes)]
        plain = [(W[None], b[None]) for W, b in plain]
        stds_siren.append(batched_mlp(plain, x).std().item())
        hyper = HyperNetwork(32, shapes, hidden=32, n_hidden_layers=1, activation="sine")
        with torch.no_grad():
            out = batched_mlp(hyper(torch.randn(1, 32) * 0.01), x)
        stds_hyper.append(out.std().item())
        assert out.abs().max().item() < 1.0
    ratio = sum(stds_hyper) / sum(stds_siren)
    assert 0.5 < ratio < 2.0, (stds_hyper, stds_siren)


def test_dropout_modes():
    torch.manual_seed(0)
    x = torch.ones(1000)
    d = Dropout(0.5)
    d.train()
    assert not torch.equal(d(x), d(x))
    d.eval()
    assert torch.equal(d(x), x)
    always = Dropout(0.5, always=True).eval()
    assert not torch.equal(always(x), x)
    assert torch.equal(Dropout(0.0).train()(x), x)
    with pytest.raises(InputError):
        Dropout(1.0)


def test_hyperhead_dropout_follows_mode_and_test_time_flag():
    torch.manual_seed(0)
    z = torch.randn(2, 8)
    head = HyperHead(8, 16, 1, 10, dropout=0.2)
    head.train()
    assert not torch.equal(head(z), head(z))
    head.eval()
    assert torch.equal(head(z), head(z))
    tt = HyperHead(8, 16, 1, 10, dropout=0.2, test_time_dropout=True).eval()
    assert not torch.equal(tt(z), tt(z))


def test_set_test_time_dropout_switches_a_built_module():
    torch.manual_seed(0)
    z = torch.randn(2, 8)
    head = HyperHead(8, 16, 1, 10, dropout=0.2).eval()
    assert torch.equal(head(z), head(z))
    assert set_test_time_dropout(head, True) >= 1
    assert not torch.equal(head(z), head(z))  # on in eval mode, as the public code runs at test time
    set_test_time_dropout(head, False)
    assert torch.equal(head(z), head(z))


def test_batched_mlp_module_dropout():
    torch.manual_seed(0)
    params = _random_params(2, mlp_layer_shapes(3, 32, 1, 1), torch.Generator().manual_seed(0))
    x = torch.randn(2, 50, 3)
    net = BatchedMLP("sine", 30.0, dropout=0.2)
    net.train()
    assert not torch.equal(net(params, x), net(params, x))
    net.eval()
    torch.testing.assert_close(net(params, x), batched_mlp(params, x))


def test_gradients_reach_latent_and_every_head():
    torch.manual_seed(0)
    hyper = HyperNetwork(8, mlp_layer_shapes(3, 16, 1, 3), hidden=16, n_hidden_layers=1, activation="relu",
                         dropout=0.2)
    z = (torch.randn(2, 8) * 0.01).requires_grad_()
    x = torch.rand(2, 30, 3)
    batched_mlp(hyper(z), x, activation="relu").pow(2).sum().backward()
    assert z.grad is not None and z.grad.abs().sum() > 0
    for name, p in hyper.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
