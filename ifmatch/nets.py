"""Batched SIREN / ReLU MLPs whose weights come from a hypernetwork, and the hypernetwork itself.

Each shape of a batch has its *own* small MLP (SDFNet 3 -> 1 or DeFieldNet 3 -> 3), predicted from the shape's
latent code by a :class:`HyperNetwork`. The MLPs are therefore not ``nn.Module`` s with parameters but a list of
per-shape tensors ``[(W (B, out, in), b (B, out)), ...]`` evaluated with one ``torch.baddbmm`` per layer
(:func:`batched_mlp`).

Initialisation (SIREN, Sitzmann et al. 2020, §3.2 and its supplementary on hypernetworks):

- sine layers compute ``sin(omega_0 * (W x + b))``; the first layer's weights are ``U(-1/in, 1/in)``, the
  other layers' ``U(-sqrt(6/in)/omega_0, sqrt(6/in)/omega_0)`` (:func:`siren_init_`); biases
  ``U(-1/sqrt(in), 1/sqrt(in))`` (PyTorch's ``nn.Linear`` default, which SIREN keeps);
- ReLU layers: He/Kaiming uniform ``U(-sqrt(6/in), sqrt(6/in))`` (:func:`relu_init_`), the linear output layer
  ``U(-sqrt(3/in), sqrt(3/in))``;
- each hypernetwork head is a ReLU MLP whose *last* layer weight is scaled by 1/100 and whose last bias is a
  flattened sample of the target layer's own init, so with near-zero latents the head outputs (almost) that
  sample: a fresh model predicts a valid SIREN for every shape.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .errors import InputError

__all__ = [
    "siren_init_", "relu_init_", "bias_init_", "init_target_layer_", "mlp_layer_shapes", "batched_mlp",
    "batched_mlp_jacobian", "relu_mlp_jacobian",
    "Dropout", "set_test_time_dropout", "BatchedMLP", "HyperHead", "HyperNetwork", "ACTIVATIONS",
]

ACTIVATIONS = ("sine", "relu")
LayerParams = list[tuple[Tensor, Tensor]]


# --------------------------------------------------------------------------------------------------------
# initialisation of the target networks
# --------------------------------------------------------------------------------------------------------
@torch.no_grad()
def siren_init_(weight: Tensor, is_first: bool, omega_0: float = 30.0,
                generator: torch.Generator | None = None) -> Tensor:
    """SIREN weight init in place.

    Parameters
    ----------
    weight : (out, in) tensor
    is_first : the first layer (input coordinates) gets ``U(-1/in, 1/in)``; every later layer
        ``U(-sqrt(6/in)/omega_0, sqrt(6/in)/omega_0)`` so that ``omega_0 * W x`` has unit-scale arguments.
    omega_0 : the sine frequency used in the forward pass.
    """
    fan_in = weight.shape[-1]
    bound = 1.0 / fan_in if is_first else math.sqrt(6.0 / fan_in) / omega_0
    return weight.uniform_(-bound, bound, generator=generator)


@torch.no_grad()
def relu_init_(weight: Tensor, generator: torch.Generator | None = None, gain: float = math.sqrt(2.0)) -> Tensor:
    """Kaiming-uniform init in place, ``U(-gain*sqrt(3/in), gain*sqrt(3/in))`` (gain sqrt(2) for ReLU layers)."""
    fan_in = weight.shape[-1]
    bound = gain * math.sqrt(3.0 / fan_in)
    return weight.uniform_(-bound, bound, generator=generator)


@torch.no_grad()
def bias_init_(bias: Tensor, fan_in: int, generator: torch.Generator | None = None) -> Tensor:
    """PyTorch's ``nn.Linear`` bias init in place, ``U(-1/sqrt(in), 1/sqrt(in))`` (SIREN keeps it)."""
    bound = 1.0 / math.sqrt(fan_in)
    return bias.uniform_(-bound, bound, generator=generator)


@torch.no_grad()
def init_target_layer_(weight: Tensor, bias: Tensor, layer_index: int, n_layers: int, activation: str,
                       omega_0: float = 30.0, out_scale: float = 1.0,
                       generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
    """Initialise one layer of a target MLP in place (the sample a hypernetwork head's bias is set to).

    Parameters
    ----------
    weight : (out, in), bias : (out,)
    layer_index, n_layers : position of the layer; the last one is the linear output layer.
    activation : "sine" (SIREN init, the output layer too, as SIREN does) or "relu" (Kaiming; output layer
        LeCun-uniform).
    out_scale : multiplies the output layer's weight and bias (DeFieldNet uses a small value so that the
        deformation of a fresh model is close to the identity).
    """
    if activation not in ACTIVATIONS:
        raise InputError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
    is_last = layer_index == n_layers - 1
    if activation == "sine":
        siren_init_(weight, is_first=layer_index == 0, omega_0=omega_0, generator=generator)
    elif is_last:
        relu_init_(weight, generator=generator, gain=1.0)
    else:
        relu_init_(weight, generator=generator)
    bias_init_(bias, weight.shape[-1], generator=generator)
    if is_last:
        weight.mul_(out_scale)
        bias.mul_(out_scale)
    return weight, bias


def mlp_layer_shapes(in_features: int, hidden: int, n_hidden_layers: int, out_features: int) -> list[tuple[int, int]]:
    """``(out, in)`` of each linear layer: ``in -> hidden``, ``n_hidden_layers`` x ``hidden -> hidden``,
    ``hidden -> out`` (SIREN's ``num_hidden_layers`` convention: ``n_hidden_layers + 2`` layers)."""
    if min(in_features, hidden, out_features) <= 0 or n_hidden_layers < 0:
        raise InputError("MLP sizes must be positive and n_hidden_layers non-negative")
    return [(hidden, in_features)] + [(hidden, hidden)] * n_hidden_layers + [(out_features, hidden)]


# --------------------------------------------------------------------------------------------------------
# the batched target MLP
# --------------------------------------------------------------------------------------------------------
def _check_mlp_call(params: Sequence, x: Tensor, activation: str) -> None:
    """The checks :func:`batched_mlp` and :func:`batched_mlp_jacobian` share (one-line InputError)."""
    if activation not in ACTIVATIONS:
        raise InputError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
    if x.dim() != 3:
        raise InputError(f"points must be (B, N, in), got shape {tuple(x.shape)}")
    if len(params) == 0:
        raise InputError("an MLP needs at least one layer")


def _layer_for(i: int, W: Tensor, b: Tensor, h: Tensor, B: int) -> tuple[Tensor, Tensor]:
    """Layer ``i``'s ``(W, b)`` checked against its input ``h`` (B, N, in) and broadcast to ``B`` shapes."""
    if W.dim() != 3 or b.dim() != 2 or W.shape[:2] != b.shape or W.shape[2] != h.shape[2]:
        raise InputError(f"layer {i}: weight {tuple(W.shape)} / bias {tuple(b.shape)} do not fit input "
                         f"{tuple(h.shape)}")
    if W.shape[0] != B:
        if W.shape[0] != 1:
            raise InputError(f"layer {i}: parameters for {W.shape[0]} shapes, points for {B}")
        W, b = W.expand(B, -1, -1), b.expand(B, -1)
    return W, b


def batched_mlp(params: Sequence[tuple[Tensor, Tensor]], x: Tensor, activation: str = "sine",
                omega_0: float = 30.0, dropout: float = 0.0, training: bool = False) -> Tensor:
    """Evaluate a batch of *different* MLPs, one per shape.

    Parameters
    ----------
    params : list of ``(W (B, out, in), b (B, out))``, one pair per linear layer. ``B == 1`` broadcasts over
        the points' batch.
    x : (B, N, in) float tensor of points.
    activation : "sine" -> hidden layers ``sin(omega_0 * (W x + b))`` (the first layer too); "relu" ->
        ``relu(W x + b)``. The last layer is linear.
    dropout, training : dropout with probability ``dropout`` after each hidden activation when ``training``.

    Returns
    -------
    (B, N, out) float tensor.
    """
    _check_mlp_call(params, x, activation)
    B = x.shape[0]
    h = x
    last = len(params) - 1
    for i, (W, b) in enumerate(params):
        W, b = _layer_for(i, W, b, h, B)
        # (B, N, in) @ (B, in, out) + (B, 1, out)
        h = torch.baddbmm(b.unsqueeze(1), h, W.transpose(1, 2))
        if i < last:
            h = torch.sin(omega_0 * h) if activation == "sine" else torch.relu(h)
            if dropout > 0.0 and training:
                h = F.dropout(h, p=dropout, training=True)
    return h


def batched_mlp_jacobian(params: Sequence[tuple[Tensor, Tensor]], x: Tensor, activation: str = "relu",
                         omega_0: float = 30.0, fused: bool = True) -> tuple[Tensor, Tensor]:
    """The outputs of :func:`batched_mlp` (no dropout) and their Jacobian w.r.t. the input points, by forward mode.

    The chain rule layer by layer, ``J = W_L A_{L-1} W_{L-1} ... A_1 W_1`` with ``A_k`` the diagonal of the
    activation's derivative at layer ``k``'s pre-activation (ReLU: the 0/1 mask; sine: ``omega_0 cos(omega_0
    a)``). The ``in`` tangents of a hidden layer ride with its values in one matmul per layer
    are ``in`` more rows of the layer's matmul (``(B, in N, H) @ W^T``), so that the Jacobian costs first-order
    autograd only (no double backward, which ``losses.jacobian``'s reverse-mode passes need) for the same
    matmul FLOPs.

    Parameters
    ----------
    params : list of ``(W (B, out, in), b (B, out))`` (``B == 1`` broadcasts), as :func:`batched_mlp`
    x : (B, N, in) float tensor
    activation, omega_0 : as :func:`batched_mlp`
    fused : bool
        ReLU only: :func:`relu_mlp_jacobian` (one product per layer for values and tangents, a written-out
        backward; first order only). ``False``: the layer-by-layer autograd version below, which also allows
        a double backward. Both give the same values and gradients up to rounding.

    Returns
    -------
    y : (B, N, out) float tensor, equal to ``batched_mlp(params, x, activation, omega_0)`` up to rounding
    jac : (B, N, out, in) float tensor, ``jac[b, n, i, j] = d y[b, n, i] / d x[b, n, j]``
    """
    _check_mlp_call(params, x, activation)
    if fused and activation == "relu":
        return relu_mlp_jacobian(params, x)
    B, N, d = x.shape
    h, tangents = x, None  # tangents: (B, d * N, width), rows j * N + n = d h[n] / d x[n, j]
    last = len(params) - 1
    for i, (W, b) in enumerate(params):
        W, b = _layer_for(i, W, b, h, B)
        Wt = W.transpose(1, 2)  # (B, in, out)
        width = W.shape[1]
        pre = torch.baddbmm(b.unsqueeze(1), h, Wt)
        if tangents is None:  # first layer: the tangent of x_j is e_j, so W e_j = row j of W^T for every point
            t_pre = Wt.unsqueeze(2)  # (B, d, 1, width), broadcast over the points
        else:
            t_pre = torch.bmm(tangents, Wt).view(B, d, N, width)
        if i == last:
            return pre, t_pre.expand(B, d, N, width).permute(0, 2, 3, 1)
        if activation == "sine":
            h = torch.sin(omega_0 * pre)
            slope = omega_0 * torch.cos(omega_0 * pre)
        else:
            h = torch.relu(pre)
            slope = (pre > 0).to(pre.dtype)
        tangents = (slope.unsqueeze(1) * t_pre).reshape(B, d * N, width)
    raise AssertionError("unreachable")


class _ReluMLPJacobian(torch.autograd.Function):
    """A ReLU MLP's values and input Jacobian in one pass, with a hand-written backward (see
    :func:`relu_mlp_jacobian`). Inputs: ``x (B, N, d)`` then ``W_0, b_0, W_1, b_1, ...`` (each ``(B, ...)``)."""

    @staticmethod
    def forward(ctx, x: Tensor, *flat: Tensor) -> tuple[Tensor, Tensor]:
        B, N, d = x.shape
        Ws, bs = flat[0::2], flat[1::2]
        last = len(Ws) - 1
        # layer 0: the tangent of x_j is e_j, so the pre-activation tangents are W_0's columns at every point
        pre = torch.baddbmm(bs[0].unsqueeze(1), x, Ws[0].transpose(1, 2))  # (B, N, w)
        if last == 0:
            ctx.save_for_backward(x, *flat)
            ctx.n_layers = 0
            jac = Ws[0].unsqueeze(1).expand(B, N, *Ws[0].shape[1:])
            return pre, jac.contiguous()
        w = pre.shape[2]
        # S: (B, (1 + d) N, w), rows [0, N) the layer's outputs, rows [N (1 + j), N (2 + j)) their d/dx_j
        S = torch.empty(B, (1 + d) * N, w, dtype=x.dtype, device=x.device)
        S4 = S.view(B, 1 + d, N, w)
        mask = pre > 0
        torch.clamp_min(pre, 0.0, out=S4[:, 0])
        torch.mul(mask.unsqueeze(1), Ws[0].transpose(1, 2).unsqueeze(2), out=S4[:, 1:])
        layers = [S]
        for i in range(1, last + 1):
            P = torch.bmm(layers[-1], Ws[i].transpose(1, 2))  # values and tangents through W_i in one product
            P4 = P.view(B, 1 + d, N, P.shape[2])
            P4[:, 0] += bs[i].unsqueeze(1)
            if i == last:
                break
            P4.mul_(P4[:, 0:1] > 0)  # ReLU on the values, its 0/1 derivative on the tangents
            layers.append(P)
        ctx.save_for_backward(x, *flat, *layers)
        ctx.n_layers = len(layers)
        # copies (small: out = 3), so that the outputs are not views of one buffer
        return P4[:, 0].clone(), P4[:, 1:].permute(0, 2, 3, 1).contiguous()  # (B, N, out), (B, N, out, d)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gy: Tensor | None, gjac: Tensor | None):
        saved = ctx.saved_tensors
        x = saved[0]
        B, N, d = x.shape
        n_params = len(saved) - 1 - ctx.n_layers
        flat = saved[1:1 + n_params]
        layers = saved[1 + n_params:]
        Ws = flat[0::2]
        last = len(Ws) - 1
        out_w = Ws[-1].shape[1]
        if gy is None:
            gy = x.new_zeros(B, N, out_w)
        if gjac is None:
            gjac = x.new_zeros(B, N, out_w, d)
        grads: list[Tensor | None] = [None] * (2 * (last + 1))
        if last == 0:
            grads[0] = torch.bmm(gy.transpose(1, 2), x) + gjac.sum(1)
            grads[1] = gy.sum(1)
            gx = torch.bmm(gy, Ws[0]) if ctx.needs_input_grad[0] else None
            return (gx, *grads)
        G = torch.empty(B, 1 + d, N, out_w, dtype=x.dtype, device=x.device)
        G[:, 0] = gy
        G[:, 1:] = gjac.permute(0, 3, 1, 2)
        G = G.view(B, (1 + d) * N, out_w)
        for i in range(last, 0, -1):
            S = layers[i - 1]
            grads[2 * i] = torch.bmm(G.transpose(1, 2), S)
            grads[2 * i + 1] = G.view(B, 1 + d, N, -1)[:, 0].sum(1)
            G = torch.bmm(G, Ws[i])  # d loss / d S_{i-1}
            G4 = G.view(B, 1 + d, N, G.shape[2])
            G4.mul_(S.view(B, 1 + d, N, -1)[:, 0:1] > 0)  # back through the ReLU (values > 0 iff pre > 0)
        G4 = G.view(B, 1 + d, N, -1)
        g_pre = G4[:, 0]  # (B, N, w0)
        # W_0: the values' term x^T g_pre, and the tangents' W_0[:, :, j] = sum over points of their gradient
        grads[0] = torch.bmm(g_pre.transpose(1, 2), x) + G4[:, 1:].sum(2).transpose(1, 2)
        grads[1] = g_pre.sum(1)
        gx = torch.bmm(g_pre, Ws[0]) if ctx.needs_input_grad[0] else None
        return (gx, *grads)


def relu_mlp_jacobian(params: Sequence[tuple[Tensor, Tensor]], x: Tensor) -> tuple[Tensor, Tensor]:
    """:func:`batched_mlp_jacobian` for ReLU MLPs, fused: one product per layer for values and tangents.

    The values and the ``d`` tangent rows of every point share one ``(B, (1 + d) N, width)`` buffer, so each
    layer is one ``bmm`` forward and two backward (input and weight gradient), the ReLU and its 0/1 derivative
    are one in-place mask, and the backward is written out (first order only: no double backward through the
    Jacobian). Same values and parameter gradients as :func:`batched_mlp_jacobian` up to rounding
    (tests/test_nets.py). The gradient w.r.t. ``x`` comes from the values ``y`` alone: a ReLU MLP's Jacobian
    is piecewise constant in ``x``.

    Parameters
    ----------
    params : list of ``(W (B, out, in), b (B, out))``, as :func:`batched_mlp` (``B == 1`` broadcasts)
    x : (B, N, d) float tensor

    Returns
    -------
    y : (B, N, out) ; jac : (B, N, out, d)
    """
    _check_mlp_call(params, x, "relu")
    B = x.shape[0]
    flat: list[Tensor] = []
    h_width = x.shape[2]
    for i, (W, b) in enumerate(params):
        W, b = _layer_for(i, W, b, x.new_empty(B, 1, h_width), B)
        flat += [W, b]
        h_width = W.shape[1]
    return _ReluMLPJacobian.apply(x, *flat)


class Dropout(nn.Module):
    """Dropout that follows train/eval mode, or stays on in eval when ``always`` (test-time dropout)."""

    def __init__(self, p: float, always: bool = False) -> None:
        super().__init__()
        if not 0.0 <= p < 1.0:
            raise InputError(f"dropout must be in [0, 1), got {p!r}")
        self.p, self.always = float(p), bool(always)

    @property
    def active(self) -> bool:
        return self.p > 0.0 and (self.training or self.always)

    def forward(self, x: Tensor) -> Tensor:
        return F.dropout(x, p=self.p, training=True) if self.active else x

    def extra_repr(self) -> str:
        return f"p={self.p}, always={self.always}"


def set_test_time_dropout(module: nn.Module, on: bool) -> int:
    """Switch test-time dropout of every :class:`Dropout` inside ``module``; returns how many were set."""
    n = 0
    for m in module.modules():
        if isinstance(m, Dropout):
            m.always = bool(on)
            n += 1
    return n


class BatchedMLP(nn.Module):
    """Parameter-free module around :func:`batched_mlp` so that ``model.train()/eval()`` reach its dropout."""

    def __init__(self, activation: str = "sine", omega_0: float = 30.0, dropout: float = 0.0,
                 test_time_dropout: bool = False) -> None:
        super().__init__()
        if activation not in ACTIVATIONS:
            raise InputError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
        self.activation, self.omega_0 = activation, float(omega_0)
        self.drop = Dropout(dropout, always=test_time_dropout)

    def forward(self, params: Sequence[tuple[Tensor, Tensor]], x: Tensor) -> Tensor:
        """params: list of ``(W (B, out, in), b (B, out))``; x : (B, N, in) -> (B, N, out)."""
        return batched_mlp(params, x, self.activation, self.omega_0, self.drop.p, self.drop.active)


# --------------------------------------------------------------------------------------------------------
# hypernetwork
# --------------------------------------------------------------------------------------------------------
class HyperHead(nn.Module):
    """One hypernetwork head: a ReLU MLP ``latent -> hidden (-> hidden)* -> out_numel``.

    Dropout follows each hidden ReLU. The last layer's weight is Kaiming-normal times ``last_scale`` (1/100)
    and its bias is zero until :meth:`set_output_bias` puts the target layer's init sample there.

    Parameters
    ----------
    latent_dim, hidden : widths; n_hidden_layers : hidden -> hidden layers (0 gives latent -> hidden -> out).
    out_numel : number of target parameters this head predicts (one weight or bias tensor, flattened).
    dropout : probability after each hidden ReLU; test_time_dropout keeps it on in eval mode.
    """

    def __init__(self, latent_dim: int, hidden: int, n_hidden_layers: int, out_numel: int, dropout: float = 0.0,
                 last_scale: float = 0.01, test_time_dropout: bool = False) -> None:
        super().__init__()
        if min(latent_dim, hidden, out_numel) <= 0 or n_hidden_layers < 0:
            raise InputError("hypernetwork head sizes must be positive and n_hidden_layers non-negative")
        self.out_numel = out_numel
        layers: list[nn.Module] = []
        d_in = latent_dim
        for _ in range(n_hidden_layers + 1):
            lin = nn.Linear(d_in, hidden)
            # He init for the ReLU layers (SIREN's hypernetwork uses Kaiming-normal); bias: nn.Linear default
            nn.init.kaiming_normal_(lin.weight, nonlinearity="relu", mode="fan_in")
            layers += [lin, nn.ReLU(), Dropout(dropout, always=test_time_dropout)]
            d_in = hidden
        self.hidden = nn.Sequential(*layers)
        self.out = nn.Linear(d_in, out_numel)
        with torch.no_grad():
            nn.init.kaiming_normal_(self.out.weight, nonlinearity="relu", mode="fan_in")
            self.out.weight.mul_(last_scale)
            self.out.bias.zero_()

    @torch.no_grad()
    def set_output_bias(self, flat: Tensor) -> None:
        """Set the last bias to ``flat`` (out_numel,), a sample of the target layer's initialisation."""
        if flat.numel() != self.out_numel:
            raise InputError(f"bias sample has {flat.numel()} values, head predicts {self.out_numel}")
        self.out.bias.copy_(flat.reshape(-1))

    def forward(self, z: Tensor) -> Tensor:
        """z : (B, latent_dim) -> (B, out_numel)."""
        return self.out(self.hidden(z))


class HyperNetwork(nn.Module):
    """Predict every weight and bias of a target MLP from a latent code, one :class:`HyperHead` per tensor.

    Parameters
    ----------
    latent_dim : size of the latent code.
    layer_shapes : ``(out, in)`` of each target linear layer (see :func:`mlp_layer_shapes`).
    hidden, n_hidden_layers, dropout, last_scale, test_time_dropout : of every head (see :class:`HyperHead`).
    activation, omega_0 : the target MLP's hidden activation, for its initialisation.
    out_init_scale : scale of the target's output-layer init (see :func:`init_target_layer_`).
    generator : optional, makes the target init samples reproducible independently of the global RNG.
    """

    def __init__(self, latent_dim: int, layer_shapes: Sequence[tuple[int, int]], hidden: int = 256,
                 n_hidden_layers: int = 1, dropout: float = 0.0, activation: str = "sine", omega_0: float = 30.0,
                 out_init_scale: float = 1.0, last_scale: float = 0.01, test_time_dropout: bool = False,
                 generator: torch.Generator | None = None) -> None:
        super().__init__()
        if len(layer_shapes) == 0:
            raise InputError("a target network needs at least one layer")
        self.layer_shapes = [tuple(int(v) for v in s) for s in layer_shapes]
        self.activation = activation
        self.weight_heads = nn.ModuleList()
        self.bias_heads = nn.ModuleList()
        n = len(self.layer_shapes)
        for i, (d_out, d_in) in enumerate(self.layer_shapes):
            W, b = torch.empty(d_out, d_in), torch.empty(d_out)
            init_target_layer_(W, b, i, n, activation, omega_0, out_init_scale, generator=generator)
            hw = HyperHead(latent_dim, hidden, n_hidden_layers, d_out * d_in, dropout, last_scale, test_time_dropout)
            hb = HyperHead(latent_dim, hidden, n_hidden_layers, d_out, dropout, last_scale, test_time_dropout)
            hw.set_output_bias(W.flatten())
            hb.set_output_bias(b)
            self.weight_heads.append(hw)
            self.bias_heads.append(hb)

    @property
    def n_target_params(self) -> int:
        """Number of target-network parameters predicted per shape."""
        return sum(o * i + o for o, i in self.layer_shapes)

    def forward(self, z: Tensor) -> LayerParams:
        """z : (B, latent_dim) -> list of ``(W (B, out, in), b (B, out))`` per target layer."""
        if z.dim() != 2:
            raise InputError(f"latents must be (B, latent_dim), got shape {tuple(z.shape)}")
        B = z.shape[0]
        out: LayerParams = []
        for (d_out, d_in), hw, hb in zip(self.layer_shapes, self.weight_heads, self.bias_heads):
            out.append((hw(z).view(B, d_out, d_in), hb(z).view(B, d_out)))
        return out
