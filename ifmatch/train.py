"""Training: latents and both hypernetworks end to end (paper §3.5, Eq. 8; supplementary §2.2).

One step, for a batch of B training shapes with latents z (B, L):

- SDFNet on the shape's own samples (``losses.sdf_batch``): surface points (sdf 0, true normals) and volume
  points (signed distances) -> the four L_SDF terms (Eq. 7).
- DeFieldNet on template surface samples t~ -> L_surf (Eq. 1) against the ground-truth images of t~ on the
  training mesh (same (face id, barycentric) pair on a mesh of the template's topology).
- DeFieldNet on template volume samples t with their sdf sigma_t -> L_SDR (Eq. 2-4: ``sdr.interpolated_sdf``
  of the shape's sdf samples at t + D(t)) and, through the Jacobian of D at t, L_smooth (Eq. 5) and L_vol
  (Eq. 6).
- The latent prior.

``StepLoss`` returns the unweighted terms, ``train_step`` weights them (``losses.total_loss``, Eq. 8) and takes
one optimiser step (``make_optimizer``); ``train`` is the loop around it. Checkpoints are written atomically
(``last.pt`` every ``checkpoint_every`` steps and at the end) with the resolved config beside them
(``config.json``); ``resume=True`` continues from ``last.pt`` with the same config and the same data order
(each epoch's permutation and each step's point draws are functions of the seed and the step number alone).
Multi-process training uses ``torch.distributed`` (``torchrun``; gloo on CPU, NCCL on GPU) with
DistributedDataParallel; only rank 0 writes. The command line (``ifmatch train``) is in
:mod:`ifmatch.commands`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from tqdm.auto import tqdm

from . import losses, sdr
from .allocator import retain_freed_memory
from .checkpoint import parse_device, read_checkpoint, restore_training_state, save_checkpoint
from .config import config_hash, from_dict, save_config
from .data.cache import atomic_write, hold_folder_lock, release_folder_lock
from .data.io import load_mesh
from .data.sampling import preprocess_cached, preprocess_many
from .errors import CheckpointError, DivergenceError, InputError
from .losses import loss_weights, total_loss
from .model import IFMatchModel

__all__ = ["ShapeSamples", "TrainingSet", "make_batch", "loss_weights", "StepLoss", "make_optimizer",
           "train_step", "step_indices", "step_batch", "rank_share", "reduce_latent_rows", "wrap_ddp", "train",
           "read_log", "load_training_set", "resume_key", "check_out_dir", "steps_per_epoch", "epoch_permutation",
           "BUDGET_FIELDS"]

log = logging.getLogger(__name__)

JACOBIAN_MODES = ("forward", "autograd")


# ----------------------------------------------------------------------------------------------------------
# data
# ----------------------------------------------------------------------------------------------------------
@dataclass
class ShapeSamples:
    """One training shape's preprocessed samples, as float32 tensors (normalised frame)."""

    name: str
    surface_points: torch.Tensor  # (Ns, 3)
    surface_normals: torch.Tensor  # (Ns, 3)
    volume_points: torch.Tensor  # (Nv, 3)
    volume_sdf: torch.Tensor  # (Nv,)
    surface_targets: torch.Tensor  # (Nt, 3) image of each template surface sample on this shape


class TrainingSet:
    """The template's samples and every training shape's samples, held in memory.

    Parameters
    ----------
    template : dict
        Preprocessed template (keys of ``sampling.preprocess_mesh``).
    shapes : list of (name, dict)
        Preprocessed training shapes of the template's topology.
    """

    def __init__(self, template: dict, shapes: list[tuple[str, dict]]):
        if not shapes:
            raise InputError("no training shapes")
        self.template = template
        tf = np.asarray(template["faces"])
        self.t_surface = torch.as_tensor(np.asarray(template["surface_points"], np.float32))
        self.t_volume = torch.as_tensor(np.asarray(template["volume_points"], np.float32))
        self.t_volume_sdf = torch.as_tensor(np.asarray(template["volume_sdf"], np.float32))
        fid = np.asarray(template["surface_face_ids"], np.int64)
        bary = np.asarray(template["surface_barycentric"], np.float64)
        self.shapes: list[ShapeSamples] = []
        for name, s in shapes:
            faces = np.asarray(s["faces"])
            if faces.shape != tf.shape or not np.array_equal(faces, tf):
                raise InputError(f"training shape {name!r} does not share the template's topology")
            v = np.asarray(s["vertices"], np.float64)
            targets = np.einsum("nk,nkd->nd", bary, v[tf[fid]]).astype(np.float32)
            self.shapes.append(
                ShapeSamples(
                    name=name,
                    surface_points=torch.as_tensor(np.asarray(s["surface_points"], np.float32)),
                    surface_normals=torch.as_tensor(np.asarray(s["surface_normals"], np.float32)),
                    volume_points=torch.as_tensor(np.asarray(s["volume_points"], np.float32)),
                    volume_sdf=torch.as_tensor(np.asarray(s["volume_sdf"], np.float32)),
                    surface_targets=torch.as_tensor(targets),
                )
            )
        self._knn = None

    def __len__(self) -> int:
        return len(self.shapes)

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.shapes]

    def fingerprint(self) -> str:
        """A short hash of the training set (names and sample counts), stored in checkpoints."""
        h = hashlib.sha256()
        for s in self.shapes:
            h.update(s.name.encode())
            h.update(str(tuple(s.volume_points.shape)).encode())
        h.update(str(tuple(self.t_volume.shape)).encode())
        return h.hexdigest()[:16]

    def knn(self):
        """Nearest-neighbour structures over each shape's volume samples (built once, for L_SDR)."""
        if self._knn is None:
            self._knn = sdr.KnnIndex([s.volume_points for s in self.shapes])
        return self._knn




def make_batch(data: TrainingSet, idx: np.ndarray, cfg, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """Draw the points of one step for shapes ``idx`` (B,).

    Per shape, in this order of draws from ``rng``: its L_SDF points (``losses.sdf_batch``: surface then
    volume samples), template surface samples for L_surf, template volume samples for L_SDR / L_smooth / L_vol.

    Returns
    -------
    dict of (B, N, ...) tensors: ``idx`` (B,), ``sdf_x``, ``sdf_gt``, ``sdf_on``, ``sdf_normals``,
    ``t_surface``, ``t_surface_gt``, ``t_volume``, ``t_volume_sdf``.
    """
    d = cfg.data
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in ("sdf_x", "sdf_gt", "sdf_on", "sdf_normals", "t_surface",
                                                         "t_surface_gt", "t_volume", "t_volume_sdf")}
    for i in idx:
        s = data.shapes[int(i)]
        b = losses.sdf_batch(rng, s.surface_points, d.n_sdf_surface, surface_normals=s.surface_normals,
                             volume_points=s.volume_points, volume_sdf=s.volume_sdf, n_volume=d.n_sdf_volume)
        for k, v in b.items():
            rows[k].append(v)
        c = rng.integers(0, len(data.t_surface), size=d.n_surface)
        rows["t_surface"].append(data.t_surface[c])
        rows["t_surface_gt"].append(s.surface_targets[c])
        e = rng.integers(0, len(data.t_volume), size=d.n_sdr)
        rows["t_volume"].append(data.t_volume[e])
        rows["t_volume_sdf"].append(data.t_volume_sdf[e])
    return {"idx": torch.as_tensor(np.asarray(idx), dtype=torch.long), **{k: torch.stack(v) for k, v in rows.items()}}


# ----------------------------------------------------------------------------------------------------------
# the loss of one step
# ----------------------------------------------------------------------------------------------------------
class StepLoss(nn.Module):
    """Wraps the model so that one ``forward(batch)`` returns every unweighted term (DDP needs a forward).

    Parameters
    ----------
    model : IFMatchModel
    cfg : Config (its ``loss`` and ``model`` sections say which terms are on)
    data : TrainingSet (the shapes' full volume samples and their k-d trees, for L_SDR)
    jacobian : {"forward", "autograd"}
        How L_smooth / L_vol get the Jacobian of D: ``"forward"`` (default) by forward mode with the values
        (``model.displacement_jacobian_with``: first-order autograd only), ``"autograd"`` by three reverse-mode
        passes kept in the graph (``losses.jacobian``; always used while DeFieldNet dropout is active). The two
        agree up to float rounding (tests/test_train.py); only the speed differs.
    """

    def __init__(self, model: nn.Module, cfg, data: TrainingSet | None, *, jacobian: str = "forward"):
        super().__init__()
        if jacobian not in JACOBIAN_MODES:
            raise InputError(f"StepLoss: jacobian must be one of {JACOBIAN_MODES}, got {jacobian!r}")
        self.model = model
        self.cfg = cfg
        self.data = data
        self.jacobian = jacobian

    def _interpolate(self, deformed: torch.Tensor, idx: torch.Tensor):
        """Eq. 2-3: the SDF of each batch shape at ``deformed`` (B, N, 3), from its K nearest volume samples."""
        L = self.cfg.loss
        if not bool(torch.isfinite(deformed).all()):  # a diverged model: a NaN loss stops train(), not the k-d tree
            return deformed[..., 0] * float("nan"), {}
        shapes = [self.data.shapes[int(i)] for i in idx]
        return sdr.interpolated_sdf(deformed, [s.volume_points for s in shapes], [s.volume_sdf for s in shapes],
                                    k=L.sdr_k, kind=L.sdr_kernel, eps0=L.sdr_eps0, knn=self.data.knn(),
                                    knn_ids=idx.tolist())

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """The unweighted terms of Eq. 8 for one batch (``make_batch``); switched-off terms are exact zeros."""
        L = self.cfg.loss
        w = loss_weights(L)
        z = self.model.latents(batch["idx"])
        terms: dict[str, torch.Tensor] = {}
        zero = z.sum() * 0.0
        if self.cfg.model.use_sdfnet and any(w[k] != 0 for k in losses.SDF_TERMS):
            x = batch["sdf_x"].clone().requires_grad_(True)
            f = self.model.sdf(z, x)
            g = losses.spatial_gradient(f, x)
            terms.update(losses.sdf_terms(f, g, batch["sdf_gt"], batch["sdf_on"], batch["sdf_normals"],
                                          offsurface_c=L.offsurface_c))
        else:
            terms.update(sdf_value=zero, sdf_offsurface=zero, sdf_normal=zero, sdf_eikonal=zero)
        # L_surf on template surface samples
        pred = None
        if w["surf"] != 0 or w["sdr_surface"] != 0:
            pred = self.model.deform(z, batch["t_surface"])
        terms["surf"] = losses.surface_loss(pred, batch["t_surface_gt"], squared=L.surf_squared) if w["surf"] else zero
        # upstream's extra SDR on template *surface* points (sigma_t = 0, clamp sdr_surface_eta); off in the paper set
        terms["sdr_surface"] = zero
        if w["sdr_surface"] != 0:
            sig_s, _ = self._interpolate(pred, batch["idx"])
            terms["sdr_surface"] = sdr.sdr_loss(torch.zeros_like(sig_s), sig_s, eta=L.sdr_surface_eta)
        # template volume samples: SDR, smoothness, volume
        terms.update(self._volume_terms(z, batch, w, zero))
        terms["latent"] = losses.latent_loss(z)
        return terms

    def _volume_terms(self, z, batch, w, zero) -> dict[str, torch.Tensor]:
        """L_SDR (Eq. 4), L_smooth (Eq. 5) and L_vol (Eq. 6) on the template volume samples of the batch."""
        L = self.cfg.loss
        need_jac = w["smooth"] != 0 or w["vol"] != 0
        if w["sdr"] == 0 and not need_jac:
            return {"sdr": zero, "smooth": zero, "vol": zero}
        out = {}
        J = None
        M = L.jacobian_points if 0 < L.jacobian_points < batch["t_volume"].shape[1] else 0
        if need_jac and self.jacobian == "forward" and not self.model.defnet.drop.active:
            t = batch["t_volume"]
            params = self.model.deform_params(z)
            if M:  # tangents on the first M points only, plain values on the rest (for L_SDR)
                disp, J = self.model.displacement_jacobian_with(params, t[:, :M])
                disp = torch.cat([disp, self.model.displacement_with(params, t[:, M:])], dim=1)
            else:
                disp, J = self.model.displacement_jacobian_with(params, t)
        else:
            t = batch["t_volume"].clone().requires_grad_(need_jac)
            disp = self.model.displacement(z, t)
        if w["sdr"] != 0:
            sig_hat, info = self._interpolate(t + disp, batch["idx"])
            out["sdr"] = sdr.sdr_loss(batch["t_volume_sdf"], sig_hat, eta=L.sdr_eta)
            self.last_ill_conditioned = int(info.get("n_ill_conditioned", 0))
        else:
            out["sdr"] = zero
        if need_jac:
            if J is None:  # reverse mode: the same subset as forward mode (no saving there)
                J = losses.jacobian(disp, t)
                J = J[:, :M] if M else J
            out["smooth"] = losses.smoothness_loss(J)
            out["vol"] = losses.volume_loss(J, form=L.volume_form)
        else:
            out["smooth"] = out["vol"] = zero
        return out


# ----------------------------------------------------------------------------------------------------------
# the loop
# ----------------------------------------------------------------------------------------------------------
def _dist_info() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _maybe_init_distributed() -> bool:
    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        dist.init_process_group(backend=backend)
        return True
    return False


# Train fields that only set the budget or the bookkeeping: a resumed run may change them (e.g. give a run
# that stopped at its time limit more minutes or epochs) without changing what it computes per step.
BUDGET_FIELDS = ("epochs", "max_steps", "max_minutes", "checkpoint_every", "log_every", "num_threads")


def resume_key(cfg) -> str:
    """Hash of everything a resumed run must share with its checkpoint (all but ``BUDGET_FIELDS``)."""
    base = replace(cfg.train, **{f: getattr(type(cfg.train)(), f) for f in BUDGET_FIELDS})
    return config_hash(replace(cfg, train=base, infer=type(cfg.infer)()))


def steps_per_epoch(n_shapes: int, batch_size: int) -> int:
    return max(1, math.ceil(n_shapes / batch_size))


def epoch_permutation(seed: int, epoch: int, n: int) -> np.ndarray:
    """The data order of one epoch: a function of (seed, epoch) alone, so a resumed run sees the same order."""
    return np.random.default_rng([seed, epoch, 7]).permutation(n)


def step_indices(seed: int, step: int, n_shapes: int, batch_size: int, rank: int = 0, world: int = 1) -> np.ndarray:
    """The training shapes of optimiser step ``step`` (0-based) on process ``rank`` of ``world``.

    Epoch ``step // steps_per_epoch`` in the order of :func:`epoch_permutation`; the last partial batch of an
    epoch wraps around to the epoch's first shapes; each process takes ``batch[rank::world]``.
    """
    spe = steps_per_epoch(n_shapes, batch_size)
    epoch, k = divmod(step, spe)
    perm = epoch_permutation(seed, epoch, n_shapes)
    idx = perm[k * batch_size:(k + 1) * batch_size]
    if len(idx) < batch_size:  # last partial batch: wrap around (same every time for this epoch)
        idx = np.concatenate([idx, perm[: batch_size - len(idx)]])
    return idx[rank::world]


def check_out_dir(out_dir: Path, *, resume: bool, overwrite: bool) -> None:
    """Refuse to start a fresh run over an existing ``last.pt`` unless asked to (``overwrite``).

    Without this guard a forgotten ``--resume`` silently replaces hours of training by step 0.
    """
    ckpt = Path(out_dir) / "last.pt"
    if ckpt.exists() and not resume and not overwrite:
        raise InputError(f"{ckpt} already exists: pass --resume (resume=True) to continue it, --overwrite "
                         "(overwrite=True) to start again from step 0, or choose another output folder")


def make_optimizer(model: nn.Module, cfg) -> torch.optim.Optimizer:
    """Adam over the hypernetworks (``train.lr``) and the latent table (``train.lr_latent``, default ``lr``).

    torch's fused Adam (one kernel over all parameters: 4 instead of 13 ms per cpu-preset step, the same update
    up to float rounding); a checkpoint resumes with the options it was saved with."""
    T = cfg.train
    params = [p for n, p in model.named_parameters() if not n.startswith("latents")]
    latents = list(model.latents.parameters())

    def groups():  # fresh dicts per try: torch.optim fills its options (fused=True among them) into the ones given
        return [{"params": params, "lr": T.lr}, {"params": latents, "lr": T.lr_latent or T.lr}]

    try:
        return torch.optim.Adam(groups(), fused=True)
    except (RuntimeError, TypeError):  # a device or dtype fused Adam does not support
        return torch.optim.Adam(groups())


def rank_share(n_local: int, batch_size: int, world: int) -> float:
    """Factor on one process's loss so that DDP's gradient *average* is the gradient of the global batch's mean.

    Every term is a mean over the process's ``n_local`` shapes (equal point counts per shape), and DDP
    averages the processes' gradients: ``sum_r (1/world) s_r grad(mean_r) = grad((1/B) sum_i l_i)`` when
    ``s_r = n_r world / B``. It is 1 when ``world`` divides ``batch_size``; with 5 shapes on 2 processes
    (3 + 2) an unscaled average would weight the second process's shapes 1.5 times as much as the first's.
    """
    return n_local * world / batch_size


def reduce_latent_rows(weight: torch.Parameter, rows: torch.Tensor, world: int) -> None:
    """All-reduce the gradient of the latent table in the rows of the global batch only, averaged as DDP does.

    The latent table is left out of DDP's bucketed all-reduce (:func:`wrap_ddp`), which would average all
    ``n_shapes x latent_dim`` entries, the rows of the other processes' shapes and of shapes in no batch
    included; here only the ``len(rows) x latent_dim`` entries that can be non-zero travel. A row used on
    several processes (a batch that wraps around an epoch) gets the sum of their contributions.

    Parameters
    ----------
    weight : (n_shapes, L) parameter, the latent table (its ``.grad`` is updated in place)
    rows : (R,) long tensor, the distinct shapes of the global batch
    world : int, the number of processes
    """
    if weight.grad is None:
        weight.grad = torch.zeros_like(weight)
    buf = weight.grad[rows].contiguous()
    dist.all_reduce(buf)
    weight.grad[rows] = buf / world


def wrap_ddp(step_loss: nn.Module) -> nn.Module:
    """DistributedDataParallel around a ``StepLoss``, with the latent table left to :func:`reduce_latent_rows`."""
    nn.parallel.DistributedDataParallel._set_params_and_buffers_to_ignore_for_model(step_loss, ["model.latents.weight"])
    return nn.parallel.DistributedDataParallel(step_loss, find_unused_parameters=True)


def _global_terms(terms: dict[str, torch.Tensor], share: float, world: int) -> dict[str, torch.Tensor]:
    """The terms of the global batch: the processes' means, weighted by their shares (for logs and summaries)."""
    names = list(terms)
    v = torch.stack([terms[k].detach().float() for k in names]) * (share / world)
    dist.all_reduce(v)
    return dict(zip(names, v.unbind()))


def train_step(model: nn.Module, step_loss: nn.Module, optimizer: torch.optim.Optimizer,
               batch: dict[str, torch.Tensor], *, mark: Callable[[str], None] | None = None,
               share: float = 1.0, latent_rows: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """One optimiser step on Eq. 8: the terms of ``batch``, their weighted sum, backward, clip, Adam.

    Parameters
    ----------
    model : IFMatchModel (its parameters are clipped when ``train.grad_clip`` is set)
    step_loss : StepLoss, or a DistributedDataParallel around one (:func:`wrap_ddp`)
    optimizer : from :func:`make_optimizer`
    batch : from :func:`make_batch`, on the model's device (this process's share of the global batch)
    mark : callable, optional
        Called with ``"forward"``, ``"backward"`` and ``"optimizer"`` as each phase ends (the train bench
        times the phases with it).
    share : float
        Under DDP, :func:`rank_share` of this process (its loss is scaled by it before backward).
    latent_rows : (R,) long tensor, optional
        Under DDP, the distinct shapes of the global batch (:func:`reduce_latent_rows`); required there.

    Returns
    -------
    total : () tensor, the weighted energy (``losses.total_loss``); terms : dict of the unweighted terms. Under
    DDP both are those of the global batch (the share-weighted mean over processes), equal to what one
    process computes on the whole batch.
    """
    ddp = isinstance(step_loss, nn.parallel.DistributedDataParallel)
    if ddp and latent_rows is None:
        raise InputError("train_step under DDP needs latent_rows (the global batch's shapes)")
    cfg = getattr(step_loss, "module", step_loss).cfg
    terms = step_loss(batch)
    total, _ = total_loss(terms, loss_weights(cfg.loss))
    if mark:
        mark("forward")
    optimizer.zero_grad(set_to_none=True)
    (total * share if share != 1.0 else total).backward()
    if ddp:
        world = dist.get_world_size()
        reduce_latent_rows(model.latents.weight, latent_rows, world)
        terms = _global_terms({**terms, "total": total}, share, world)
        total = terms.pop("total")
    if mark:
        mark("backward")
    if cfg.train.grad_clip:
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
    optimizer.step()
    if mark:
        mark("optimizer")
    return total, terms


def step_batch(data: TrainingSet, cfg, step: int, rank: int = 0, world: int = 1
               ) -> tuple[dict[str, torch.Tensor], float, torch.Tensor]:
    """This process's share of step ``step``'s global batch, its :func:`rank_share` and the batch's shapes.

    The points are drawn for the whole global batch from one stream (``[seed, step, 0]``) and each process
    keeps rows ``rank::world``: ``world`` processes see together exactly the batch one process sees, so a
    DDP run follows the one-process run up to rounding (tests/test_ddp.py).

    Returns
    -------
    batch : dict (``make_batch``) of this process's rows; share : float; rows : (R,) long tensor of the
    distinct shapes of the global batch
    """
    T = cfg.train
    idx = step_indices(T.seed, step, len(data), T.batch_size)
    batch = make_batch(data, idx, cfg, np.random.default_rng([T.seed, step, 0]))
    rows = torch.unique(batch["idx"])
    if world > 1:
        batch = {k: v[rank::world].contiguous() for k, v in batch.items()}
    return batch, rank_share(len(batch["idx"]), len(idx), world), rows


def _resume_from(ckpt: Path, cfg, data: TrainingSet, model: nn.Module, optimizer) -> int:
    """Load model and optimizer state of a run to resume; returns its step (refuses another config or data)."""
    state = read_checkpoint(ckpt)
    if resume_key(from_dict(state["config"])) != resume_key(cfg):
        raise CheckpointError(f"{ckpt} was made with another config; resume needs the same config "
                              f"(see {ckpt.parent / 'config.json'})")
    if state.get("data_fingerprint") != data.fingerprint():
        raise CheckpointError(f"{ckpt} was trained on other data; resume needs the same training set")
    step = restore_training_state(ckpt, state, model, optimizer)
    log.info("resumed from %s at step %d", ckpt, step)
    return step


def _start_out_dir(out_dir: Path, cfg, step: int) -> None:
    """Rank 0: the run folder, its config, and a log that holds exactly the steps up to ``step``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    save_config(out_dir / "config.json", cfg)
    if step == 0 and (out_dir / "log.jsonl").exists():
        (out_dir / "log.jsonl").unlink()
    elif step > 0:
        _truncate_log(out_dir / "log.jsonl", step)


def train(cfg, data: TrainingSet, out_dir: Path, *, resume: bool = False, overwrite: bool = False,
          progress: bool = True, device: str = "cpu", on_finish: Callable[[Path], None] | None = None) -> dict:
    """Train ``cfg`` on ``data``, writing ``out_dir/{last.pt, config.json, log.jsonl}``.

    Returns a summary dict (steps, seconds, last terms). Killing the process loses at most the steps since
    the last checkpoint; ``resume=True`` continues from ``out_dir/last.pt`` (same config required). A fresh
    run into a folder that already holds ``last.pt`` is an ``InputError`` unless ``overwrite=True``.
    ``on_finish(out_dir)`` is called on rank 0 after the last checkpoint (the command line writes the loss
    figure with it: :func:`ifmatch.commands.write_loss_figure`).
    """
    out_dir = Path(out_dir)
    check_out_dir(out_dir, resume=resume, overwrite=overwrite)
    device = parse_device(device)
    started_dist = _maybe_init_distributed()
    rank, world = _dist_info()
    lock = hold_folder_lock(out_dir) if rank == 0 else None  # a second training into out_dir is refused
    T = cfg.train
    if T.batch_size < world:  # each process takes batch[rank::world]: an empty share crashes make_batch
        raise InputError(f"train.batch_size ({T.batch_size}) must be at least the number of processes ({world})")
    torch.manual_seed(T.seed)
    if T.num_threads:
        torch.set_num_threads(T.num_threads)
    retain_freed_memory()  # no page faults on every step's tensors (ifmatch/allocator.py); results unchanged
    model = IFMatchModel(cfg.model, len(data)).to(device)
    optimizer = make_optimizer(model, cfg)
    step = 0
    ckpt = out_dir / "last.pt"
    if resume and ckpt.exists():
        step = _resume_from(ckpt, cfg, data, model, optimizer)
    elif resume and rank == 0:
        log.warning("--resume given but %s does not exist: starting from scratch", ckpt)
    if rank == 0:
        _start_out_dir(out_dir, cfg, step)
    step_loss: nn.Module = StepLoss(model, cfg, data)
    if world > 1:
        step_loss = wrap_ddp(step_loss)
    spe = steps_per_epoch(len(data), T.batch_size)
    total_steps = T.max_steps if T.max_steps else T.epochs * spe
    t0 = time.time()
    bar = None
    if progress and rank == 0:
        bar = tqdm(total=total_steps, initial=step, desc="train", unit="step", dynamic_ncols=True)
    model.train()
    last_terms: dict[str, float] = {}
    stopped = "steps"
    while step < total_steps:
        if T.max_minutes and (time.time() - t0) > 60 * T.max_minutes:
            stopped = "time"
            break
        batch, share, rows = step_batch(data, cfg, step, rank, world)
        total, terms = train_step(model, step_loss, optimizer, {k: v.to(device) for k, v in batch.items()},
                                  share=share, latent_rows=rows.to(device))
        _stop_if_diverged(step + 1, total, terms, ckpt)
        step += 1
        last_terms = {k: float(v.detach()) for k, v in terms.items()}
        last_terms["total"] = float(total.detach())
        if rank == 0:
            if step % T.log_every == 0 or step == total_steps:
                row = {"step": step, "epoch": (step - 1) // spe, "seconds": round(time.time() - t0, 3), **last_terms}
                with open(out_dir / "log.jsonl", "a") as fh:
                    fh.write(json.dumps(row) + "\n")
            if step % T.checkpoint_every == 0:
                save_checkpoint(ckpt, model, optimizer, cfg, step, data)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(loss=f"{last_terms['total']:.4g}", surf=f"{last_terms['surf']:.3g}")
    if bar is not None:
        bar.close()
    if rank == 0:
        save_checkpoint(ckpt, model, optimizer, cfg, step, data)
        if on_finish is not None:
            on_finish(out_dir)
        release_folder_lock(lock)
    if world > 1:
        dist.barrier()
    if started_dist:
        dist.destroy_process_group()
    return {"steps": step, "seconds": time.time() - t0, "stopped": stopped, "last": last_terms, "rank": rank,
            "world": world}


def _stop_if_diverged(step: int, total: torch.Tensor, terms: dict[str, torch.Tensor], ckpt: Path) -> None:
    """One DivergenceError line naming ``step`` when its loss is NaN/inf (nothing of that step is saved)."""
    if bool(torch.isfinite(total)):
        return
    bad = [k for k, v in terms.items() if not bool(torch.isfinite(v))]
    kept = f"{ckpt} (step {read_checkpoint(ckpt)['step']}) is kept" if ckpt.exists() else "no checkpoint was written"
    raise DivergenceError(f"training diverged at step {step}: the loss is {float(total.detach())} (non-finite "
                          f"terms: {', '.join(bad) or 'none'}); {kept}; lower train.lr / train.lr_latent or set "
                          "train.grad_clip")


def _truncate_log(path: Path, step: int) -> None:
    """Drop the log rows after ``step`` (written by a run killed after its last checkpoint), atomically.

    Without this a resumed run appends those steps a second time.
    """
    if not path.exists():
        return
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    keep = []
    for line in lines:
        try:
            row = json.loads(line)
        except json.JSONDecodeError:  # a row cut short by the kill
            continue
        if int(row.get("step", 0)) <= step:
            keep.append(line)
    if len(keep) != len(lines):
        atomic_write(path, lambda fh: fh.write("".join(x + "\n" for x in keep).encode()))


def read_log(path: Path) -> list[dict]:
    """The per-step loss log (JSON lines) of a run."""
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]


# ----------------------------------------------------------------------------------------------------------
# from a humans folder to a TrainingSet
# ----------------------------------------------------------------------------------------------------------
def load_training_set(data_dir: Path, cfg, *, split: str = "train", workers: int = 1, limit: int | None = None,
                      progress: bool = True) -> TrainingSet:
    """Preprocess (cached) the template and the ``split`` shapes of a humans folder, and hold them in memory."""
    data_dir = Path(data_dir)
    split_file = data_dir / "split.json"
    if not split_file.is_file():
        raise InputError(f"{data_dir} is not a data folder made by `ifmatch data humans` (no split.json)")
    names = json.loads(split_file.read_text())[split]
    if limit is not None:
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 1:
            raise InputError(f"limit must be a positive number of training shapes, got {limit!r}")
        names = names[:limit]
    d = cfg.data
    kw = dict(n_surface=d.n_surface_pre, n_volume=d.n_volume_pre, seed=cfg.train.seed)
    t = load_mesh(data_dir / "template.ply")
    template = preprocess_cached(t.vertices, t.faces, **kw)
    pre_dir = data_dir / "preprocessed" / f"s{d.n_surface_pre}-v{d.n_volume_pre}-seed{cfg.train.seed}"
    paths = preprocess_many([data_dir / "meshes" / f"{n}.ply" for n in names], pre_dir, workers=workers,
                            progress=progress, names=names, **kw)
    shapes = []
    for n, p in zip(names, paths):
        with np.load(p, allow_pickle=False) as z:
            shapes.append((n, {k: z[k] for k in ("vertices", "faces", "surface_points", "surface_normals",
                                                 "volume_points", "volume_sdf")}))
    return TrainingSet(template, shapes)
