"""IFMatch's model: per-shape latents, Hyper-S -> SDFNet and Hyper-D -> DeFieldNet (paper §3, Fig. 2).

``latents[s]`` (alpha_S) is the only per-shape state. Two separate hypernetworks map it to the weights of two
per-shape MLPs: SDFNet ``f_theta : R^3 -> R`` (SIREN, predicts the signed distance of the shape, negative
inside) and DeFieldNet ``D_omega : R^3 -> R^3`` (ReLU in the paper, sine in the public code) whose output is a
*displacement* added to the template point: ``deform(t) = t + D(t)``. The branches share only the latent.

Initialisation: latents N(0, 0.01^2); each head predicts (almost) a SIREN / ReLU-net init sample (see
:mod:`ifmatch.nets`). DeFieldNet's output layer sample is scaled by ``ModelConfig.def_out_init_scale``
(default 0.01) so that a fresh model deforms the template by a small displacement (~1e-2 of the unit sphere
or less) whichever activation: training starts from the identity map. Without it a ReLU DeFieldNet would
start with displacements of order 0.1-1, i.e. a template already torn apart.

To evaluate many point sets with one hypernetwork pass, call :meth:`IFMatchModel.sdf_params` /
:meth:`IFMatchModel.deform_params` once and then :meth:`sdf_with` / :meth:`deform_with`.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor, nn

from .config import Config, ModelConfig
from .errors import InputError
from .nets import BatchedMLP, HyperNetwork, LayerParams, batched_mlp_jacobian, mlp_layer_shapes

__all__ = ["IFMatchModel", "count_parameters", "describe"]


def _check_points(x: Tensor, name: str) -> None:
    if x.dim() != 3 or x.shape[-1] != 3:
        raise InputError(f"{name} must be (B, N, 3), got shape {tuple(x.shape)}")


def _chunked(net: BatchedMLP, params: LayerParams, x: Tensor, chunk: Optional[int]) -> Tensor:
    """Evaluate ``net(params, x)`` over chunks of the points (x : (B, N, 3)) to bound memory."""
    if chunk is None or x.shape[1] <= chunk:
        return net(params, x)
    if chunk <= 0:
        raise InputError(f"chunk must be positive, got {chunk}")
    return torch.cat([net(params, x[:, i:i + chunk]) for i in range(0, x.shape[1], chunk)], dim=1)


class IFMatchModel(nn.Module):
    """Latent codes + Hyper-S/SDFNet + Hyper-D/DeFieldNet.

    Parameters
    ----------
    cfg : ModelConfig
    n_shapes : number of training shapes (rows of the latent table).
    """

    def __init__(self, cfg: ModelConfig, n_shapes: int) -> None:
        super().__init__()
        if not isinstance(cfg, ModelConfig):
            raise InputError(f"IFMatchModel needs a ModelConfig, got {type(cfg).__name__}")
        if not isinstance(n_shapes, int) or n_shapes <= 0:
            raise InputError(f"n_shapes must be a positive int, got {n_shapes!r}")
        self.cfg = cfg
        self.n_shapes = n_shapes
        self.latents = nn.Embedding(n_shapes, cfg.latent_dim)
        nn.init.normal_(self.latents.weight, mean=0.0, std=cfg.latent_init_std)

        head = dict(hidden=cfg.hyper_hidden, n_hidden_layers=cfg.hyper_layers, dropout=cfg.dropout,
                    omega_0=cfg.omega_0, last_scale=cfg.hyper_last_scale, test_time_dropout=cfg.test_time_dropout)
        self.hyper_s: Optional[HyperNetwork] = None
        self.sdfnet: Optional[BatchedMLP] = None
        if cfg.use_sdfnet:
            self.hyper_s = HyperNetwork(cfg.latent_dim, mlp_layer_shapes(3, cfg.sdf_hidden, cfg.sdf_layers, 1),
                                        activation="sine", out_init_scale=1.0, **head)
            self.sdfnet = BatchedMLP("sine", cfg.omega_0, cfg.sdf_dropout, cfg.test_time_dropout)
        self.hyper_d = HyperNetwork(cfg.latent_dim, mlp_layer_shapes(3, cfg.def_hidden, cfg.def_layers, 3),
                                    activation=cfg.def_activation, out_init_scale=cfg.def_out_init_scale, **head)
        self.defnet = BatchedMLP(cfg.def_activation, cfg.omega_0, cfg.def_dropout, cfg.test_time_dropout)

    # ---- latents -------------------------------------------------------------------------------------
    def latent(self, idx: Tensor) -> Tensor:
        """idx : (B,) int64 shape indices -> (B, latent_dim) latent codes (differentiable)."""
        if idx.dtype not in (torch.int64, torch.int32):
            raise InputError(f"shape indices must be integers, got {idx.dtype}")
        if idx.numel() and (int(idx.min()) < 0 or int(idx.max()) >= self.n_shapes):
            raise InputError(f"shape index out of range [0, {self.n_shapes})")
        return self.latents(idx)

    @torch.no_grad()
    def mean_latent(self) -> Tensor:
        """(latent_dim,) mean of the training latents (a detached copy): the prior mode for test-time fits."""
        return self.latents.weight.mean(dim=0).clone()

    # ---- SDFNet --------------------------------------------------------------------------------------
    def _check_z(self, z: Tensor) -> None:
        if z.dim() != 2 or z.shape[1] != self.cfg.latent_dim:
            raise InputError(f"latents must be (B, {self.cfg.latent_dim}), got shape {tuple(z.shape)}")

    def sdf_params(self, z: Tensor) -> LayerParams:
        """z : (B, L) -> SDFNet parameters, list of ``(W (B, out, in), b (B, out))`` (Hyper-S)."""
        if self.hyper_s is None:
            raise InputError("this model was built with use_sdfnet=False: it has no SDFNet")
        self._check_z(z)
        return self.hyper_s(z)

    def sdf_with(self, params: LayerParams, x: Tensor, chunk: Optional[int] = None) -> Tensor:
        """Signed distance (negative inside) of points x : (B, N, 3) under given SDFNet params -> (B, N)."""
        if self.sdfnet is None:
            raise InputError("this model was built with use_sdfnet=False: it has no SDFNet")
        _check_points(x, "points")
        return _chunked(self.sdfnet, params, x, chunk).squeeze(-1)

    def sdf(self, z: Tensor, x: Tensor, chunk: Optional[int] = None) -> Tensor:
        """z : (B, L), x : (B, N, 3) -> predicted signed distance (B, N)."""
        return self.sdf_with(self.sdf_params(z), x, chunk)

    # ---- DeFieldNet ----------------------------------------------------------------------------------
    def deform_params(self, z: Tensor) -> LayerParams:
        """z : (B, L) -> DeFieldNet parameters, list of ``(W (B, out, in), b (B, out))`` (Hyper-D)."""
        self._check_z(z)
        return self.hyper_d(z)

    def displacement_with(self, params: LayerParams, t: Tensor, chunk: Optional[int] = None) -> Tensor:
        """Displacement D(t) (B, N, 3) of template points t : (B, N, 3) under given DeFieldNet params."""
        _check_points(t, "template points")
        return _chunked(self.defnet, params, t, chunk)

    def displacement_jacobian_with(self, params: LayerParams, t: Tensor) -> tuple[Tensor, Tensor]:
        """D(t) (B, N, 3) and its Jacobian ``dD_i/dt_j`` (B, N, 3, 3) under given DeFieldNet params, by forward
        mode (:func:`ifmatch.nets.batched_mlp_jacobian`; equal to ``losses.jacobian`` up to rounding). Only
        without active DeFieldNet dropout (a dropout mask would have to be drawn once for values and tangents)."""
        _check_points(t, "template points")
        if self.defnet.drop.active:
            raise InputError("displacement_jacobian_with: DeFieldNet dropout is active; use losses.jacobian")
        return batched_mlp_jacobian(params, t, self.defnet.activation, self.defnet.omega_0)

    def deform_with(self, params: LayerParams, t: Tensor, chunk: Optional[int] = None) -> Tensor:
        """Deformed template points ``t + D(t)`` (B, N, 3) under given DeFieldNet params."""
        return t + self.displacement_with(params, t, chunk)

    def displacement(self, z: Tensor, t: Tensor, chunk: Optional[int] = None) -> Tensor:
        """z : (B, L), t : (B, N, 3) -> D(t) (B, N, 3)."""
        return self.displacement_with(self.deform_params(z), t, chunk)

    def deform(self, z: Tensor, t: Tensor, chunk: Optional[int] = None) -> Tensor:
        """z : (B, L), t : (B, N, 3) -> deformed template points ``t + D(t)`` (B, N, 3)."""
        return self.deform_with(self.deform_params(z), t, chunk)

    # ---- bookkeeping ---------------------------------------------------------------------------------
    def parameter_counts(self) -> dict[str, int]:
        """Trainable parameter counts: ``latents``, ``hyper_s``, ``hyper_d``, ``networks`` (both hypernetworks),
        ``total``, and the per-shape sizes of the predicted nets ``sdfnet_per_shape``, ``defieldnet_per_shape``."""
        def n(m: Optional[nn.Module]) -> int:
            return 0 if m is None else sum(p.numel() for p in m.parameters())

        c = {"latents": n(self.latents), "hyper_s": n(self.hyper_s), "hyper_d": n(self.hyper_d)}
        c["networks"] = c["hyper_s"] + c["hyper_d"]
        c["total"] = c["networks"] + c["latents"]
        c["sdfnet_per_shape"] = 0 if self.hyper_s is None else self.hyper_s.n_target_params
        c["defieldnet_per_shape"] = self.hyper_d.n_target_params
        return c


def count_parameters(cfg: ModelConfig, n_shapes: int = 0) -> dict[str, int]:
    """The same counts as :meth:`IFMatchModel.parameter_counts`, computed without building the model
    (the paper-scale model has ~10^8 parameters)."""
    def head(numel: int) -> int:
        h, L = cfg.hyper_hidden, cfg.latent_dim
        return (L * h + h) + cfg.hyper_layers * (h * h + h) + (h * numel + numel)

    def hyper(shapes: list[tuple[int, int]]) -> tuple[int, int]:
        return sum(head(o * i) + head(o) for o, i in shapes), sum(o * i + o for o, i in shapes)

    hs, ns = hyper(mlp_layer_shapes(3, cfg.sdf_hidden, cfg.sdf_layers, 1)) if cfg.use_sdfnet else (0, 0)
    hd, nd = hyper(mlp_layer_shapes(3, cfg.def_hidden, cfg.def_layers, 3))
    c = {"latents": n_shapes * cfg.latent_dim, "hyper_s": hs, "hyper_d": hd, "networks": hs + hd}
    c["total"] = c["networks"] + c["latents"]
    c["sdfnet_per_shape"], c["defieldnet_per_shape"] = ns, nd
    return c


def describe(cfg: Config | ModelConfig, n_shapes: Optional[int] = None) -> str:
    """A short text table of the model's sizes: parameters of each part, per-shape predicted nets.

    ``n_shapes`` defaults to ``cfg.data.n_train`` for a full :class:`Config`.
    """
    if isinstance(cfg, Config):
        name, mcfg = cfg.name, cfg.model
        n_shapes = cfg.data.n_train if n_shapes is None else n_shapes
    elif isinstance(cfg, ModelConfig):
        name, mcfg, n_shapes = "model", cfg, (0 if n_shapes is None else n_shapes)
    else:
        raise InputError(f"describe needs a Config or ModelConfig, got {type(cfg).__name__}")
    c = count_parameters(mcfg, n_shapes)
    m = mcfg
    lines = [
        f"{name}: latent {m.latent_dim}, SDFNet {'off' if not m.use_sdfnet else f'3-{m.sdf_hidden}x{m.sdf_layers + 1}-1 sine'},"
        f" DeFieldNet 3-{m.def_hidden}x{m.def_layers + 1}-3 {m.def_activation}, heads L-{m.hyper_hidden}x{m.hyper_layers + 1}-numel,"
        f" dropout {m.dropout}",
        f"  Hyper-S   {c['hyper_s']:>13,d}   (SDFNet per shape {c['sdfnet_per_shape']:,d})",
        f"  Hyper-D   {c['hyper_d']:>13,d}   (DeFieldNet per shape {c['defieldnet_per_shape']:,d})",
        f"  latents   {c['latents']:>13,d}   ({n_shapes} x {m.latent_dim})",
        f"  total     {c['total']:>13,d}",
    ]
    return "\n".join(lines)
