"""Frozen dataclass configs, named presets and strict overrides.

One :class:`Config` holds everything a run needs, in five sections::

    Config(data=DataConfig, model=ModelConfig, loss=LossConfig, train=TrainConfig, infer=InferConfig, name=str)

The dataclass defaults are the paper's values (ECCV 2022, §3.4 "Implementation details" and the supplementary);
where the paper is silent the default is the authors' public code (``docs/method_notes.md``) and the
field's comment says so. Three presets (:data:`PRESETS`):

``quick``
    tiny widths and point counts: seconds to a minute of training on 2 CPU cores (tests, CI, notebooks in
    quick mode). Numbers from it are not meaningful.
``cpu``
    the shipped model's sizes (it was trained with ``loss_preset("upstream")``, chosen on a validation split;
    README): 60 epochs of 500 bodies train on 2 CPU cores in 30-80 min. Small hypernetwork heads (the heads'
    parameters dominate the step time at small point counts, see docs/toolchain.md), a coarse training topology.
``paper``
    the paper's sizes: latent 512, SIREN width 256, heads 256, dropout 0.2, batch 20, 30 epochs, lr 1e-4,
    4000 surface and 8000 SDR points per shape. Needs a GPU.

Ablations are ``dataclasses.replace`` or :func:`apply_overrides` (``"loss.sdr=0"``). Everything is strict:
an unknown key, a wrong type or a value outside its choices raises :class:`~ifmatch.errors.InputError` with
a one-line message naming the key. The config is saved as JSON beside every checkpoint
(:func:`save_config`, :func:`load_config`).

Layer-count convention (SIREN's ``num_hidden_layers``): ``*_layers = k`` means ``k`` hidden-to-hidden
layers, so the MLP has ``k + 2`` linear layers and ``k + 1`` hidden activations. SDFNet with
``sdf_layers=3`` is ``3 -> H -> H -> H -> H -> 1`` (the paper's "4-layered MLP"); a hypernetwork head with
``hyper_layers=1`` is ``latent -> H -> H -> numel`` (as upstream). With latent 256 and widths 256 this gives
the ~105M parameters the public code has (tested in ``tests/test_model.py``).
"""

from __future__ import annotations

import collections.abc
import dataclasses
import hashlib
import json
import math
import os
import types
import typing
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Optional, Union

from .data.cache import atomic_write
from .errors import InputError
from .mode import explicitly_quick

__all__ = [
    "DataConfig", "ModelConfig", "LossConfig", "TrainConfig", "InferConfig", "Config",
    "LOSS_WEIGHTS", "loss_preset", "PRESETS", "get_preset", "default_preset_name",
    "apply_overrides", "parse_value", "to_dict", "from_dict", "config_hash", "save_config", "load_config",
]


def _check_choice(section: str, key: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise InputError(f"{section}.{key} must be one of {list(choices)}, got {value!r}")


def _check_positive(section: str, obj: Any, keys: tuple[str, ...], allow_zero: bool = False) -> None:
    for k in keys:
        v = getattr(obj, k)
        if v is None:
            continue
        if (v < 0) if allow_zero else (v <= 0):
            kind = "non-negative" if allow_zero else "positive"
            raise InputError(f"{section}.{k} must be {kind}, got {v!r}")


# --------------------------------------------------------------------------------------------------------
# sections
# --------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DataConfig:
    """Training data and per-step point counts (all counts are per shape)."""

    # anny topology of the synthetic training bodies: "anny-noeyes-notongue" (full, ~13k vertices, paper
    # scale) or a coarse one such as "notoes_collapse10pc" (~1.2k vertices; cpu/quick, see docs/calibration.md)
    topology: str = "anny-noeyes-notongue"
    # number of synthetic training bodies / held-out test bodies (`ifmatch data humans`)
    n_train: int = 1000
    n_test: int = 100
    # seed of data generation and preprocessing samples
    seed: int = 0
    # preprocessing sizes: surface samples with normals (paper: 20,000) and volume points with SDF (paper:
    # 400,000 near-surface + uniform)
    n_surface_pre: int = 20000
    n_volume_pre: int = 400000
    # standard deviations of the two Gaussian near-surface offsets (DeepSDF: variances 0.005 and 0.0005)
    near_std_wide: float = 0.0707
    near_std_narrow: float = 0.0224
    # fraction of volume points drawn uniformly in [-1, 1]^3 (DeepSDF / upstream: 3/50)
    uniform_fraction: float = 0.06
    # template surface points per shape per step for L_surf (paper: 4000)
    n_surface: int = 4000
    # template volume points per shape per step for L_SDR, L_smooth, L_vol (paper: 8000)
    n_sdr: int = 8000
    # SDF supervision per shape per step: surface points (value 0, normals) and volume points (upstream:
    # 4000 surface, 4000 near-surface + 4000 uniform)
    n_sdf_surface: int = 4000
    n_sdf_volume: int = 8000

    def __post_init__(self) -> None:
        _check_positive("data", self, ("n_train", "n_surface_pre", "n_volume_pre", "near_std_wide",
                                       "near_std_narrow", "n_surface", "n_sdr", "n_sdf_surface",
                                       "n_sdf_volume"))
        _check_positive("data", self, ("n_test", "seed"), allow_zero=True)
        if not 0.0 <= self.uniform_fraction <= 1.0:
            raise InputError(f"data.uniform_fraction must be in [0, 1], got {self.uniform_fraction!r}")
        if not self.topology:
            raise InputError("data.topology must not be empty")


@dataclass(frozen=True)
class ModelConfig:
    """Latents, Hyper-S/SDFNet and Hyper-D/DeFieldNet (see the module docstring for the layer convention)."""

    # latent code size alpha_S (paper: 512)
    latent_dim: int = 512
    # std of the latent initialisation N(0, std^2) (upstream/DIF-Net: 0.01)
    latent_init_std: float = 0.01
    # SDFNet width (paper: 256 below 1000 training shapes, 512 above 2000) and hidden-to-hidden layers
    sdf_hidden: int = 256
    sdf_layers: int = 3
    # DeFieldNet width and hidden-to-hidden layers
    def_hidden: int = 256
    def_layers: int = 3
    # width of each hypernetwork head and its hidden-to-hidden layers (upstream: latent -> 256 -> 256 -> numel)
    hyper_hidden: int = 256
    hyper_layers: int = 1
    # dropout after each hidden ReLU of every hypernetwork head (paper: "20% dropout")
    dropout: float = 0.2
    # dropout after the hidden activations of SDFNet / DeFieldNet themselves. The paper says all four MLPs use
    # 20% dropout; upstream has it in SDFNet's hidden layers only (DeFieldNet: none).
    sdf_dropout: float = 0.2
    def_dropout: float = 0.2
    # SIREN frequency omega_0 (first and hidden layers)
    omega_0: float = 30.0
    # DeFieldNet hidden activation: "relu" (paper) or "sine" (public code)
    def_activation: str = "relu"
    # scale of the init of DeFieldNet's last layer (weight and bias of the sample the hypernetwork head's bias
    # is set to). Small, so that a fresh model's deformation is close to the identity (the template starts
    # where it is); with a ReLU DeFieldNet and standard init the displacement at init would be O(0.1-1).
    def_out_init_scale: float = 0.01
    # scale of the last layer of each hypernetwork head (SIREN's hypernetwork init: 1/100)
    hyper_last_scale: float = 0.01
    # keep dropout active in eval mode (the public code never switched it off at test time)
    test_time_dropout: bool = False
    # False: the "w/o SDFNet" ablation (no Hyper-S, no SDFNet, no L_SDF)
    use_sdfnet: bool = True

    def __post_init__(self) -> None:
        _check_positive("model", self, ("latent_dim", "sdf_hidden", "def_hidden", "hyper_hidden", "omega_0",
                                        "def_out_init_scale", "hyper_last_scale"))
        _check_positive("model", self, ("sdf_layers", "def_layers", "hyper_layers", "latent_init_std"),
                        allow_zero=True)
        for k in ("dropout", "sdf_dropout", "def_dropout"):
            p = getattr(self, k)
            if not 0.0 <= p < 1.0:
                raise InputError(f"model.{k} must be in [0, 1), got {p!r}")
        _check_choice("model", "def_activation", self.def_activation, ("relu", "sine"))


@dataclass(frozen=True)
class LossConfig:
    """Loss weights and loss options. Losses return unweighted terms; these weights combine them.

    Outer weights are the paper's Lambda_1..Lambda_5 (Eq. 8); the inner SDF weights are SIREN's (the paper
    "uses the same coefficients as Sitzmann et al."). :data:`LOSS_WEIGHTS` holds the paper set and the
    public code's set.
    """

    # Lambda_1 .. Lambda_5
    sdf: float = 1.0
    surf: float = 500.0
    sdr: float = 50.0
    smooth: float = 5.0
    vol: float = 20.0
    # weight of the latent prior ``losses.latent_loss`` = mean over shapes of |alpha|^2 (sum over entries).
    # Not in the paper's Eq. 8 (the paper is silent). Our default 1e-3 is a DeepSDF-like prior: with 1e6 the
    # prior term dominated every other term at initialisation (1500 vs ~300 for the rest, quick preset) and
    # pins the codes. Upstream's 1e6 multiplies mean(alpha^2) over *entries*: 1e6/256 in this form.
    latent: float = 1e-3
    # inner weights of L_SDF (SIREN): |f - sigma| on volume points and surface value, exp(-C|f|) off surface,
    # 1 - <grad f, n> on the surface, | |grad f| - 1 | everywhere
    sdf_value: float = 3e3
    sdf_offsurface: float = 1e2
    sdf_normal: float = 1e2
    sdf_eikonal: float = 5e1
    offsurface_c: float = 100.0
    # SDR interpolant: "multiquadric" sqrt(eps0 + r^2) (paper) or "linear" phi(r) = r (public code)
    sdr_kernel: str = "multiquadric"
    # multiquadric shift eps0 (squared length, normalised unit-sphere frame; the paper leaves it open).
    # Measured (sdr.py docstring, sphere at 400k-sample density, K=8): mean abs error 2.9e-4 at 1e-3,
    # 3.7e-5 at 1e-2 (max condition 6e9, fine in float64), 1.4e-5 at 1e-1 (cond 2e12). Default 1e-2.
    sdr_eps0: float = 1e-2
    # clamp eta of Eq. 4 (paper: 0.1 after fitting shapes in the unit sphere)
    sdr_eta: float = 0.1
    # neighbours of the RBF interpolation
    sdr_k: int = 8
    # upstream's extra SDR on template *surface* points (their SDF is 0): weight (0 = off) and clamp
    sdr_surface: float = 0.0
    sdr_surface_eta: float = 0.5
    # L_vol: "deformation" |det(I + grad D) - 1| (a volume-preserving map t -> t + D(t)) or "displacement"
    # |det(grad D) - 1| (what the public code computes)
    volume_form: str = "deformation"
    # L_surf: Euclidean norm (paper, Eq. 1) or squared norm (public code)
    surf_squared: bool = False
    # L_smooth and L_vol (Eq. 5-6) on the first this many of each shape's SDR volume points only (they are
    # i.i.d. draws, so it is a random subset: an unbiased estimate of the same means, from fewer Jacobians);
    # 0 = on every SDR point, as in the paper. L_SDR always uses every point
    jacobian_points: int = 0

    def __post_init__(self) -> None:
        _check_positive("loss", self, ("sdf", "surf", "sdr", "smooth", "vol", "latent", "sdf_value",
                                       "sdf_offsurface", "sdf_normal", "sdf_eikonal", "offsurface_c",
                                       "sdr_eps0", "sdr_surface"), allow_zero=True)
        _check_positive("loss", self, ("sdr_eta", "sdr_k", "sdr_surface_eta"))
        _check_positive("loss", self, ("jacobian_points",), allow_zero=True)
        _check_choice("loss", "sdr_kernel", self.sdr_kernel, ("multiquadric", "linear"))
        _check_choice("loss", "volume_form", self.volume_form, ("deformation", "displacement"))
        if self.sdr_kernel == "multiquadric" and self.sdr_eps0 <= 0:
            raise InputError(f"loss.sdr_eps0 must be positive for the multiquadric kernel, got {self.sdr_eps0!r}")


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation of networks and training latents (Adam)."""

    batch_size: int = 20
    epochs: int = 30
    # learning rate of the hypernetworks (paper: 1e-4)
    lr: float = 1e-4
    # learning rate of the latent codes; None = same as lr (the paper gives one rate)
    lr_latent: Optional[float] = None
    seed: int = 0
    # save a checkpoint every this many optimiser steps (and at the end)
    checkpoint_every: int = 1000
    log_every: int = 50
    # torch intra-op threads
    num_threads: int = 2
    # optional caps: stop after this many steps / minutes of wall time (whichever comes first)
    max_steps: Optional[int] = None
    max_minutes: Optional[float] = None
    # optional gradient-norm clip (None = off; neither paper nor upstream clip)
    grad_clip: Optional[float] = None

    def __post_init__(self) -> None:
        _check_positive("train", self, ("batch_size", "epochs", "lr", "lr_latent", "checkpoint_every",
                                        "log_every", "num_threads", "max_steps", "max_minutes", "grad_clip"))
        _check_positive("train", self, ("seed",), allow_zero=True)


#: the signed axes an input's up direction may be given as (``infer.orient_up``, ``ifmatch match --up``)
ORIENT_AXES = ("x", "y", "z", "-x", "-y", "-z")


@dataclass(frozen=True)
class InferConfig:
    """Test-time fitting (§3.5): stage 1 MAP latent fit, stage 2 Chamfer refinement, then the map."""

    # stage 1: latent only, networks frozen, SDF terms (+ SDR where the input has reliable SDF). Upstream:
    # Adam lr 1e-4, ~750 steps
    stage1_steps: int = 750
    stage1_lr: float = 1e-4
    # use L_SDR at stage 1 when the input has reliable SDF (False = the "test w/o SDR" ablation)
    use_sdr: bool = True
    # stage 2: bidirectional Chamfer between deformed template and input. Upstream: Adam lr 1e-3, 1000 steps
    stage2_steps: int = 1000
    stage2_lr: float = 1e-3
    # early stopping on either stage: stop when the loss has not improved by min_delta (relative) for
    # `patience` steps; patience 0 = off (upstream: no early stop)
    patience: int = 100
    min_delta: float = 1e-4
    # template surface points deformed per step (upstream: 8000 at test time)
    n_points: int = 8000
    # at most this many input points enter the Chamfer term (a random subset of larger inputs)
    max_target_points: int = 20000
    # of those, at most this many enter stage 2's optimisation (a fixed random subset per start; 0 = all of
    # them); the final score that compares starts and facings still uses all max_target_points
    stage2_target_points: int = 0
    # fraction of the largest input -> template Chamfer distances dropped (robust to clutter); 0 = Eq. 10
    chamfer_trim: float = 0.0
    # weight of the latent prior mean(alpha^2) added to both stages' objectives. 0 = none (Eq. 10 has no prior
    # term); a training-size prior weight (upstream: 1e6 on mean(alpha^2)) would pin the latent when added to an unweighted Chamfer
    latent_weight: float = 0.0
    # latent initialisation: "mean" (mean training latent) or "retrieval" (the training latents whose deformed
    # templates fit the input best by Chamfer; docs/calibration.md: mean init was up to 13x worse). The paper does
    # not say; upstream starts from training latent #0.
    init: str = "retrieval"
    # number of retrieved latents refined independently (the best final fit wins); 1 with init="mean"
    n_restarts: int = 3
    # successive halving of the starts: every start runs this many stage-1 steps, only the one with the lowest
    # Chamfer (final_score) goes on with the rest of stage 1 and stage 2; 0 = every start is fitted in full
    race_steps: int = 0
    # field refinement (not in the paper, which moves the latent only): after stage 2 and every decision (start,
    # facing), the kept fit's predicted DeFieldNet weights themselves take refine_steps Adam steps (lr
    # refine_lr) on stage 2's Chamfer plus refine_weight x losses.field_change_penalty (how far the field moved
    # from the latent's own, on refine_points template volume points); 0 = off (the paper)
    refine_steps: int = 0
    refine_lr: float = 1e-4
    refine_weight: float = 1e-3
    refine_points: int = 500
    # the map's refinement (not in the paper, whose map is the nearest neighbours between the two deformed
    # templates): "none" or "zoomout" (ifmatch.spectral.zoomout_map: the template map turned into a
    # zoomout_k_init x zoomout_k_init functional map and upsampled to zoomout_k_final, the rounds on
    # zoomout_samples farthest-point samples per mesh). Triangle meshes only: a pair with a point cloud keeps
    # the template map, and so does a mesh whose open boundary is longer than zoomout_max_boundary x the square
    # root of its area (ifmatch.spectral.boundary_ratio: a partial body, where ZoomOut made the map much worse).
    # The fits do not depend on these (left out of their cache keys)
    map_refine: str = "none"
    zoomout_k_init: int = 20
    zoomout_k_final: int = 120
    zoomout_samples: int = 3000
    zoomout_max_boundary: float = 0.5
    # template surface points per training latent when ranking them for retrieval
    retrieval_points: int = 1000
    # grid search over yaw angles (about +Y) for inputs that are not aligned, and how many angles
    rotation_search: bool = False
    n_rotations: int = 8
    # also try each yaw upside down (180 degrees about +Z)
    rotation_flip: bool = False
    # Loop-subdivision levels of the template on which the final map is evaluated (0 = training template)
    dense_template_subdiv: int = 0
    # optional wall-clock cap per shape (seconds); None (every preset) = the step budgets above alone, so the
    # same input, seed and machine give the same map. A cap makes the map depend on the machine's load; a stage
    # it cuts short is reported by a warning. ifmatch.infer.inference_config drops a cap stored with a checkpoint.
    time_budget_s: Optional[float] = None
    # added to every fit's seed (its samples, batches and target subsets): rerun a benchmark with another value
    # to see how much of a difference between two settings is the random draws alone
    seed: int = 0
    # a source point whose distance to its deformed template exceeds this (normalised frame, unit sphere) is
    # flagged as an outlier by the map (ifmatch.match)
    outlier_threshold: float = 0.04
    # input conventions (ifmatch.orient): "search" decides the up axis and facing from the model's own evidence
    # (hypotheses ranked by a cheap retrieval Chamfer, the best few refined by short fits and scored by the
    # fitted energy); "canonical" takes the file's frame as is (the paper's setting; ifmatch <= 0.2's maps)
    orient: str = "search"
    # fix the orientation instead (`ifmatch match --up/--yaw`): the signed file axis that is up, the facing
    orient_up: Optional[str] = None
    orient_yaw: Optional[float] = None
    # the search: facings per up direction, also the input's principal axes as up directions, training latents
    # of the coarse ranking, hypotheses refined in round 1 (plus the 180-degree partners of the best two) and
    # their Chamfer steps, hypotheses kept for round 2 (plus the best one's partner) and their steps, the rule
    # (ifmatch.orient.RULES; "chamfer" was chosen on validation bodies), a finer local grid around the decision
    # (tilt/yaw by the Chamfer of the fitted template: it did not help in the study, so off)
    orient_yaws: int = 12
    orient_principal: bool = True
    orient_latents: int = 32
    orient_refine: int = 6
    orient_first_steps: int = 15
    orient_keep: int = 2
    orient_steps: int = 45
    orient_rule: str = "chamfer"
    orient_local: bool = False
    # after the search, fit the decided frame turned by 180 degrees about up in full too and keep the fit with
    # the lower final Chamfer in file units: front/back is what the short fits of the search get wrong most
    # (open-world validation bodies: 1 of 2 back-to-front decisions turned around, none broken); costs a
    # second full fit. Only a searched frame is checked (not --up/--yaw/--canonical)
    orient_facing_check: bool = True
    # how the facing check chooses (ifmatch.orient.FACING_RULES): "unexplained", the lower share of input points
    # farther than outlier_threshold from the fit (ties: the Chamfer); "chamfer", the lower final Chamfer in file
    # units (the rule before this option existed); "auto", unexplained for meshes and chamfer for point clouds.
    # Chosen on the open-world validation bodies (shipped model, default pipeline): meshes back to front 3 -> 2
    # of 12 with the unexplained share; clouds 1 and 1 (a tie: clouds keep the first rule)
    orient_facing_rule: str = "auto"
    # which frames the facing check fits in full beside the decided one (ifmatch.orient.FACING_CANDIDATES):
    # "survivors", the search's other round-2 survivors and the decided frame turned by 180 degrees about up, a
    # survivor within 40 degrees of the turned frame standing in for it (2.5 full fits per shape on average);
    # "turned", the turned frame only (the check before this option). Chosen on the open-world validation
    # bodies (shipped model, --refine --zoomout --set infer.stage2_steps=500): back to front 2 -> 1 of 12, mean
    # error x100 16.66 -> 6.80; on the test bodies 2.82 -> 2.82 (3 back-to-front searches mended either way)
    orient_facing_candidates: str = "survivors"
    # the fit-quality warning (ifmatch.orient.is_poor): share of input points farther than outlier_threshold
    # from the fitted template, and the RMS Chamfer relative to the shape's radius (calibrated on validation
    # bodies: docs/results/orientation/table.md)
    quality_max_unexplained: float = 0.2
    quality_max_chamfer: float = 0.08

    def __post_init__(self) -> None:
        _check_positive("infer", self, ("stage1_lr", "stage2_lr", "refine_lr", "refine_points", "n_points",
                                        "max_target_points", "n_restarts",
                                        "retrieval_points", "n_rotations", "time_budget_s", "outlier_threshold",
                                        "orient_yaws", "orient_latents", "orient_refine",
                                        "quality_max_unexplained", "quality_max_chamfer"))
        _check_positive("infer", self, ("orient_steps", "orient_first_steps", "orient_keep"), allow_zero=True)
        _check_choice("infer", "orient", self.orient, ("search", "canonical"))
        _check_choice("infer", "map_refine", self.map_refine, ("none", "zoomout"))
        _check_positive("infer", self, ("zoomout_k_init", "zoomout_k_final", "zoomout_samples"))
        _check_positive("infer", self, ("zoomout_max_boundary",), allow_zero=True)
        if self.zoomout_k_final < self.zoomout_k_init:
            raise InputError(f"infer.zoomout_k_final ({self.zoomout_k_final}) must be >= infer.zoomout_k_init "
                             f"({self.zoomout_k_init})")
        if self.zoomout_samples <= self.zoomout_k_final:
            raise InputError(f"infer.zoomout_samples ({self.zoomout_samples}) must exceed infer.zoomout_k_final "
                             f"({self.zoomout_k_final})")
        _check_choice("infer", "orient_facing_rule", self.orient_facing_rule, ("auto", "chamfer", "unexplained"))
        _check_choice("infer", "orient_facing_candidates", self.orient_facing_candidates, ("turned", "survivors"))
        if self.orient_up is not None:
            _check_choice("infer", "orient_up", str(self.orient_up).lower().lstrip("+"), ORIENT_AXES)
        _check_positive("infer", self, ("stage1_steps", "stage2_steps", "patience", "min_delta", "latent_weight",
                                        "race_steps", "stage2_target_points", "dense_template_subdiv", "seed",
                                        "refine_steps", "refine_weight"),
                        allow_zero=True)
        if not 0.0 <= self.chamfer_trim < 1.0:
            raise InputError(f"infer.chamfer_trim must be in [0, 1), got {self.chamfer_trim!r}")
        _check_choice("infer", "init", self.init, ("mean", "retrieval"))


@dataclass(frozen=True)
class Config:
    """A whole run: five sections and a name (the preset it came from, or a label)."""

    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    infer: InferConfig = field(default_factory=InferConfig)
    name: str = "paper"


SECTIONS: dict[str, type] = {"data": DataConfig, "model": ModelConfig, "loss": LossConfig,
                             "train": TrainConfig, "infer": InferConfig}


# --------------------------------------------------------------------------------------------------------
# loss weight sets
# --------------------------------------------------------------------------------------------------------
LOSS_WEIGHTS: dict[str, dict[str, Any]] = {
    # the paper: Lambda = (1, 500, 50, 5, 20), SIREN's inner SDF weights, multiquadric SDR, det(I + grad D)
    "paper": dict(sdf=1.0, surf=500.0, sdr=50.0, smooth=5.0, vol=20.0, latent=1e-3,
                  sdf_value=3e3, sdf_offsurface=1e2, sdf_normal=1e2, sdf_eikonal=5e1, offsurface_c=100.0,
                  sdr_kernel="multiquadric", sdr_eps0=1e-2, sdr_eta=0.1, sdr_k=8,
                  sdr_surface=0.0, sdr_surface_eta=0.5, volume_form="deformation", surf_squared=False,
                  jacobian_points=0),
    # the public code (docs/method_notes.md): off-surface 5e2, surf 5e3 squared, vol 0.1 on det(grad D), linear kernel,
    # SDR 2e2 on near-surface points (clamp 0.1) + 2e2 on template surface points (clamp 0.5)
    "upstream": dict(sdf=1.0, surf=5e3, sdr=2e2, smooth=5.0, vol=0.1, latent=1e6 / 256,
                     sdf_value=3e3, sdf_offsurface=5e2, sdf_normal=1e2, sdf_eikonal=5e1, offsurface_c=100.0,
                     sdr_kernel="linear", sdr_eps0=1e-3, sdr_eta=0.1, sdr_k=8,
                     sdr_surface=2e2, sdr_surface_eta=0.5, volume_form="displacement", surf_squared=True,
                     jacobian_points=0),
}


def loss_preset(name: str) -> LossConfig:
    """The :class:`LossConfig` of a named weight set (``"paper"`` or ``"upstream"``)."""
    if name not in LOSS_WEIGHTS:
        raise InputError(f"unknown loss weight set {name!r}; choose one of {sorted(LOSS_WEIGHTS)}")
    return LossConfig(**LOSS_WEIGHTS[name])


# --------------------------------------------------------------------------------------------------------
# presets
# --------------------------------------------------------------------------------------------------------
def _quick() -> Config:
    return Config(
        name="quick",
        data=DataConfig(topology="notoes_collapse10pc", n_train=8, n_test=4, n_surface_pre=2000,
                        n_volume_pre=4000, n_surface=256, n_sdr=256, n_sdf_surface=256, n_sdf_volume=512),
        model=ModelConfig(latent_dim=16, sdf_hidden=32, sdf_layers=1, def_hidden=32, def_layers=1,
                          hyper_hidden=32, hyper_layers=1, dropout=0.0, sdf_dropout=0.0, def_dropout=0.0),
        loss=loss_preset("paper"),
        train=TrainConfig(batch_size=4, epochs=5, lr=1e-3, lr_latent=1e-3, checkpoint_every=20, log_every=5,
                          num_threads=1, max_minutes=1.0),
        infer=InferConfig(stage1_steps=20, stage1_lr=1e-3, stage2_steps=30, stage2_lr=1e-3, patience=10,
                          n_points=512, max_target_points=2000, retrieval_points=256, n_restarts=1, n_rotations=4,
                          dense_template_subdiv=0),
    )


def _cpu() -> Config:
    # ~4.6M parameters, mostly in the heads' last layers (hyper_hidden + 1) x numel: Adam costs ~0.05 s/it.
    # Untuned first choice: learning rates above the paper's because the budget is ~2 h, not 12 h on an A100.
    return Config(
        name="cpu",
        data=DataConfig(topology="notoes_collapse10pc", n_train=500, n_test=20, n_surface_pre=20000,
                        n_volume_pre=50000, n_surface=1000, n_sdr=1000, n_sdf_surface=500, n_sdf_volume=1000),
        model=ModelConfig(latent_dim=128, sdf_hidden=64, sdf_layers=2, def_hidden=128, def_layers=2,
                          hyper_hidden=64, hyper_layers=1, dropout=0.2, sdf_dropout=0.0, def_dropout=0.0),
        loss=loss_preset("paper"),
        train=TrainConfig(batch_size=8, epochs=60, lr=3e-4, lr_latent=1e-3, checkpoint_every=100,
                          log_every=50, num_threads=1, max_minutes=120.0),  # 1 thread: bench train measured 0.64 s/step vs 3.6 s/step with 2 on the shared 2-core machine
        # sized for ~20 s per shape on 2 CPU cores (bench infer): 1,000 points per step, early stopping,
        # two retrieved starts; the paper/upstream run 750 + 1000 steps on 8,000 points on a GPU
        infer=InferConfig(stage1_steps=100, stage1_lr=1e-3, stage2_steps=250, stage2_lr=1e-3, patience=30,
                          n_points=1000, max_target_points=10000, retrieval_points=256, n_restarts=2,
                          dense_template_subdiv=1),
    )


def _paper() -> Config:
    return Config(name="paper")


PRESETS: dict[str, Config] = {"quick": _quick(), "cpu": _cpu(), "paper": _paper()}


def get_preset(name: str) -> Config:
    """The named preset (``"quick"``, ``"cpu"`` or ``"paper"``)."""
    if name not in PRESETS:
        raise InputError(f"unknown preset {name!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[name]


def default_preset_name() -> str:
    """``"quick"`` when ``IFMATCH_MODE=quick`` is set (see :mod:`ifmatch.mode`), else ``"cpu"``."""
    return "quick" if explicitly_quick() else "cpu"


# --------------------------------------------------------------------------------------------------------
# typed parsing (overrides from strings, dicts from JSON)
# --------------------------------------------------------------------------------------------------------
def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _split_optional(tp: Any) -> tuple[Any, bool]:
    """(base type, is_optional) of ``T``, ``Optional[T]`` or ``T | None``."""
    if typing.get_origin(tp) in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:
            raise TypeError(f"unsupported field type {tp!r}")
        return args[0], True
    return tp, False


def _parse_string(key: str, text: str, tp: Any) -> Any:
    """Parse the text of an override by the field's type; InputError naming ``key`` when it does not fit."""
    base, optional = _split_optional(tp)
    s = text.strip()
    if optional and s.lower() in ("none", "null"):
        return None
    try:
        if base is bool:
            low = s.lower()
            if low in ("true", "1"):
                return True
            if low in ("false", "0"):
                return False
            raise ValueError
        if base is int:
            return int(s)
        if base is float:
            v = float(s)
            if not math.isfinite(v):
                raise ValueError
            return v
        if base is str:
            return s
    except ValueError:
        pass
    else:
        raise TypeError(f"unsupported field type {tp!r} for {key}")
    names = {bool: "a bool (true/false/1/0)", int: "an int", float: "a finite float", str: "a string"}
    extra = " or none" if optional else ""
    raise InputError(f"{key} must be {names[base]}{extra}, got {text!r}")


def parse_value(key: str, text: str, tp: Any) -> Any:
    """Parse the text of a ``KEY=VALUE`` setting by a type: the one strict parser of every ``--set``.

    Parameters
    ----------
    key : str
        Named in messages.
    text : str
        The value as typed.
    tp : type
        ``bool``, ``int``, ``float``, ``str``, optional (``T | None``: ``none``/``null``), or a sequence of one
        of these (``Sequence[int]``, ``tuple[float, ...]``, ``list[int]``), written ``[a,b]`` or ``a,b``.

    Raises
    ------
    InputError
        One line naming ``key`` when the text does not fit the type (e.g. ``abc`` for a float).
    """
    base, optional = _split_optional(tp)
    if typing.get_origin(base) not in (list, tuple, collections.abc.Sequence):
        return _parse_string(key, text, tp)
    s = text.strip()
    if optional and s.lower() in ("none", "null"):
        return None
    items = s.removeprefix("[").removesuffix("]").split(",") if s else []
    if not items or any(not t.strip() for t in items):
        raise InputError(f"{key} must be a list such as [1,2], got {text!r}")
    elem = typing.get_args(base)[0] if typing.get_args(base) else str
    return [_parse_string(key, t, elem) for t in items]


def _check_value(key: str, value: Any, tp: Any) -> Any:
    """Check a value from a dict/JSON against the field's type (ints are accepted for floats)."""
    base, optional = _split_optional(tp)
    if value is None:
        if optional:
            return None
        raise InputError(f"{key} must not be null")
    ok = False
    if base is bool:
        ok = isinstance(value, bool)
    elif base is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif base is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if ok:
            value = float(value)
    elif base is str:
        ok = isinstance(value, str)
    if not ok:
        raise InputError(f"{key} must be of type {getattr(base, '__name__', base)}, got {value!r}")
    return value


def apply_overrides(cfg: Config, overrides: list[str] | tuple[str, ...]) -> Config:
    """Return a copy of ``cfg`` with ``"section.key=value"`` overrides applied (``"name=label"`` for the name).

    Values are parsed by the field's type: int, float, bool (``true``/``false``/``1``/``0``), str, and
    ``none``/``null`` for optional fields. Each section is re-validated after the change.

    Raises
    ------
    InputError
        malformed item, unknown section or key, value of the wrong type or outside its choices.
    """
    if isinstance(overrides, str):
        raise InputError("overrides must be a list of 'section.key=value' strings, not one string")
    sections = {name: getattr(cfg, name) for name in SECTIONS}
    new_name = cfg.name
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise InputError(f"override {item!r} is not of the form section.key=value")
        lhs, text = item.split("=", 1)
        lhs = lhs.strip()
        if lhs == "name":
            new_name = text.strip()
            continue
        if lhs.count(".") != 1:
            raise InputError(f"override key {lhs!r} must be section.key with section in {list(SECTIONS)}")
        sec, key = lhs.split(".")
        if sec not in SECTIONS:
            raise InputError(f"unknown config section {sec!r} in override {item!r}; sections: {list(SECTIONS)}")
        types = _field_types(SECTIONS[sec])
        if key not in types:
            raise InputError(f"unknown config key {lhs!r}; {sec} keys: {sorted(types)}")
        value = _parse_string(lhs, text, types[key])
        sections[sec] = replace(sections[sec], **{key: value})
    return Config(name=new_name, **sections)


def to_dict(cfg: Config) -> dict[str, Any]:
    """A plain, JSON-ready dict ``{"name": ..., "data": {...}, "model": {...}, ...}``."""
    if not isinstance(cfg, Config):
        raise InputError(f"expected a Config, got {type(cfg).__name__}")
    return dataclasses.asdict(cfg)


def from_dict(d: dict[str, Any]) -> Config:
    """Rebuild a :class:`Config` from :func:`to_dict` output.

    A section or key missing from ``d`` takes its default (a config or checkpoint written before that field
    existed: a new field's default must reproduce the behaviour from before it). Anything unknown is refused,
    and values must have the field's type (an int is accepted for a float field, as JSON writes ``500.0`` as
    ``500`` in some tools): one :class:`~ifmatch.errors.InputError` line naming the key.
    """
    if not isinstance(d, dict):
        raise InputError(f"a config must be a dict, got {type(d).__name__}")
    unknown = sorted(map(str, set(d) - set(SECTIONS) - {"name"}))
    if unknown:
        raise InputError(f"unknown config section(s) {unknown}")
    name = _check_value("name", d.get("name", Config().name), str)
    built = {}
    for sec, cls in SECTIONS.items():
        sub = d.get(sec, {})
        if not isinstance(sub, dict):
            raise InputError(f"config section {sec!r} must be a dict, got {type(sub).__name__}")
        types = _field_types(cls)
        unknown = sorted(map(str, set(sub) - set(types)))
        if unknown:
            raise InputError(f"unknown config key(s) {[f'{sec}.{k}' for k in unknown]}")
        built[sec] = cls(**{k: _check_value(f"{sec}.{k}", v, types[k]) for k, v in sub.items()})
    return Config(name=name, **built)


#: ``--fast`` of ``ifmatch match`` / ``ifmatch evaluate`` (applied before any ``--set``): 40 stage-1 steps
#: instead of 100, 500 points per step instead of 1,000, stage 2's Chamfer on a fixed 2,500-point subset of the
#: input. About 0.46x the CPU-seconds of a fit (``bash data_scripts/speed_knobs.sh``); held-out error within
#: the noise of the random draws (README, "Benchmarks"). Not the default: every table was measured without it.
FAST_OVERRIDES: tuple[str, ...] = ("infer.stage1_steps=40", "infer.n_points=500",
                                   "infer.stage2_target_points=2500")

#: ``--refine`` of ``ifmatch match`` / ``ifmatch evaluate``: the field refinement (``infer.refine_steps``; not in
#: the paper, so not the default). On the open-world bodies with the orientation given: -1.41 (validation) and
#: -1.16 (test) mean geodesic error x 100 for 3-5 more seconds per fit (README, "Results: the open world").
REFINE_OVERRIDES: tuple[str, ...] = ("infer.refine_steps=100",)

#: ``--zoomout`` of ``ifmatch match`` / ``ifmatch evaluate``: the template map refined by ZoomOut
#: (``infer.map_refine``, :mod:`ifmatch.spectral`; not in the paper, so not the default). Meshes only.
ZOOMOUT_OVERRIDES: tuple[str, ...] = ("infer.map_refine=zoomout",)


def flag_overrides(fast: bool = False, refine: bool = False, zoomout: bool = False) -> list[str]:
    """The ``--set``'s that ``--fast``, ``--refine`` and ``--zoomout`` stand for, in that order (any ``--set``
    applies after)."""
    return ((list(FAST_OVERRIDES) if fast else []) + (list(REFINE_OVERRIDES) if refine else [])
            + (list(ZOOMOUT_OVERRIDES) if zoomout else []))


#: settings added after configs were hashed (checkpoints, study folders, finished runs): at these values they
#: are left out of :func:`config_hash`, so that the hashes of configs from before them stay as they were
HASH_NEUTRAL: dict[tuple[str, str], Any] = {("loss", "jacobian_points"): 0, ("infer", "seed"): 0,
                                             ("infer", "refine_steps"): 0, ("infer", "refine_lr"): 1e-4,
                                             ("infer", "refine_weight"): 1e-3, ("infer", "refine_points"): 500,
                                             ("infer", "map_refine"): "none", ("infer", "zoomout_k_init"): 20,
                                             ("infer", "zoomout_k_final"): 120, ("infer", "zoomout_samples"): 3000,
                                             ("infer", "zoomout_max_boundary"): 0.5}


def config_hash(cfg: Config, sections: tuple[str, ...] | None = None) -> str:
    """A short stable hash (12 hex digits) of the config's settings.

    ``name`` is not hashed (it is a label). ``sections`` restricts the hash to some sections, e.g.
    ``("data", "model", "loss")`` to check that a checkpoint matches the model it is loaded into whatever the
    training budget or inference settings.
    """
    d = to_dict(cfg)
    keys = tuple(SECTIONS) if sections is None else tuple(sections)
    for k in keys:
        if k not in SECTIONS:
            raise InputError(f"unknown config section {k!r}; sections: {list(SECTIONS)}")
    for (sec, key), neutral in HASH_NEUTRAL.items():
        if d[sec].get(key) == neutral:
            d[sec].pop(key)
    payload = json.dumps({k: d[k] for k in keys}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()[:12]


def save_config(path: str | os.PathLike, cfg: Config) -> Path:
    """Write the config as JSON, atomically (:func:`ifmatch.data.cache.atomic_write`)."""
    text = json.dumps(to_dict(cfg), indent=2, sort_keys=True) + "\n"
    return atomic_write(path, lambda f: f.write(text.encode()))


def load_config(path: str | os.PathLike) -> Config:
    """Read a config written by :func:`save_config` (see :func:`from_dict`: missing fields take defaults)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise InputError(f"cannot read config {path}: {e.strerror or e}") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"config {path} is not valid JSON: {e.msg} (line {e.lineno})") from None
    return from_dict(d)
