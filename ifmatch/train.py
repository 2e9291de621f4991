"""Training: latents and both hypernetworks end to end (paper §3.5, Eq. 8; supplementary §2.2).

One step, for a batch of B training shapes with latents z (B, L):

- SDFNet on the shape's own samples: surface points (sdf 0, true normals) and volume points (signed
  distances) -> the four L_SDF terms (Eq. 7).
- DeFieldNet on template surface samples t~ -> L_surf (Eq. 1) against the ground-truth images of t~ on the
  training mesh (same (face id, barycentric) pair on a mesh of the template's topology).
- DeFieldNet on template volume samples t with their sdf sigma_t -> L_SDR (Eq. 2-4: RBF interpolation of
  the shape's sdf samples at t + D(t)) and, through the Jacobian of D at t, L_smooth (Eq. 5) and L_vol (Eq. 6).
- The latent prior.

Checkpoints are written atomically (``last.pt`` every ``checkpoint_every`` steps and at the end) with the
resolved config beside them (``config.json``); ``--resume`` continues from ``last.pt`` with the same config
and the same data order (each epoch's permutation and each step's point draws are functions of the seed and
the step number alone). Multi-process training uses ``torch.distributed`` (``torchrun``; gloo on CPU, NCCL
on GPU) with DistributedDataParallel; only rank 0 writes.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from . import __version__
from .errors import CheckpointError, InputError

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = 1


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
            from .sdr import KnnIndex

            self._knn = KnnIndex([s.volume_points for s in self.shapes])
        return self._knn


def _draw(rng: np.random.Generator, n_avail: int, n: int) -> np.ndarray:
    return rng.integers(0, n_avail, size=n)


def make_batch(data: TrainingSet, idx: np.ndarray, cfg, rng: np.random.Generator) -> dict[str, torch.Tensor]:
    """Draw the points of one step for shapes ``idx`` (B,). Returns a dict of (B, N, ...) tensors."""
    d = cfg.data
    sdf_x, sdf_gt, sdf_on, sdf_n = [], [], [], []
    t_s, t_s_gt, t_v, t_v_sdf = [], [], [], []
    for i in idx:
        s = data.shapes[int(i)]
        a = _draw(rng, len(s.surface_points), d.n_sdf_surface)
        b = _draw(rng, len(s.volume_points), d.n_sdf_volume)
        sdf_x.append(torch.cat([s.surface_points[a], s.volume_points[b]]))
        sdf_gt.append(torch.cat([torch.zeros(len(a)), s.volume_sdf[b]]))
        sdf_on.append(torch.cat([torch.ones(len(a), dtype=torch.bool), torch.zeros(len(b), dtype=torch.bool)]))
        sdf_n.append(torch.cat([s.surface_normals[a], torch.zeros(len(b), 3)]))
        c = _draw(rng, len(data.t_surface), d.n_surface)
        t_s.append(data.t_surface[c])
        t_s_gt.append(s.surface_targets[c])
        e = _draw(rng, len(data.t_volume), d.n_sdr)
        t_v.append(data.t_volume[e])
        t_v_sdf.append(data.t_volume_sdf[e])
    st = torch.stack
    return {
        "idx": torch.as_tensor(np.asarray(idx), dtype=torch.long),
        "sdf_x": st(sdf_x), "sdf_gt": st(sdf_gt), "sdf_on": st(sdf_on), "sdf_normals": st(sdf_n),
        "t_surface": st(t_s), "t_surface_gt": st(t_s_gt), "t_volume": st(t_v), "t_volume_sdf": st(t_v_sdf),
    }


# ----------------------------------------------------------------------------------------------------------
# the loss of one step
# ----------------------------------------------------------------------------------------------------------
def loss_weights(loss_cfg) -> dict[str, float]:
    """Weights of every named term: Λ1 times SIREN's inner SDF weights, then Λ2..Λ5 and the latent prior."""
    L = loss_cfg
    return {
        "sdf_value": L.sdf * L.sdf_value,
        "sdf_offsurface": L.sdf * L.sdf_offsurface,
        "sdf_normal": L.sdf * L.sdf_normal,
        "sdf_eikonal": L.sdf * L.sdf_eikonal,
        "surf": L.surf,
        "sdr": L.sdr,
        "sdr_surface": L.sdr_surface,
        "smooth": L.smooth,
        "vol": L.vol,
        "latent": L.latent,
    }


class StepLoss(nn.Module):
    """Wraps the model so that one ``forward(batch)`` returns every unweighted term (DDP needs a forward)."""

    def __init__(self, model: nn.Module, cfg, data: TrainingSet | None):
        super().__init__()
        self.model = model
        self.cfg = cfg
        self.data = data

    def _interpolate(self, deformed: torch.Tensor, idx: torch.Tensor):
        """Eq. 2-3: the SDF of each batch shape at ``deformed`` (B, N, 3), from its K nearest volume samples."""
        from . import sdr

        L = self.cfg.loss
        nb = self.data.knn().query(deformed, k=L.sdr_k, ids=idx.tolist())  # (B, N, k), no gradient
        shapes = [self.data.shapes[int(i)] for i in idx]
        centres = torch.stack([s.volume_points[n] for s, n in zip(shapes, nb)])
        values = torch.stack([s.volume_sdf[n] for s, n in zip(shapes, nb)])
        return sdr.rbf_interpolate(deformed, centres, values, kind=L.sdr_kernel, eps0=L.sdr_eps0)

    def forward(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        from . import losses, sdr

        L = self.cfg.loss
        w = loss_weights(L)
        z = self.model.latents(batch["idx"])
        terms: dict[str, torch.Tensor] = {}
        zero = z.sum() * 0.0
        use_sdf = getattr(self.cfg.model, "use_sdfnet", True) and any(
            w[k] != 0 for k in ("sdf_value", "sdf_offsurface", "sdf_normal", "sdf_eikonal")
        )
        if use_sdf:
            x = batch["sdf_x"].clone().requires_grad_(True)
            f = self.model.sdf(z, x)
            g = losses.spatial_gradient(f, x)
            terms.update(
                losses.sdf_terms(f, g, batch["sdf_gt"], batch["sdf_on"], batch["sdf_normals"], offsurface_c=L.offsurface_c)
            )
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
        need_jac = w["smooth"] != 0 or w["vol"] != 0
        if w["sdr"] != 0 or need_jac:
            t = batch["t_volume"].clone().requires_grad_(need_jac)
            disp = self.model.displacement(z, t)
            deformed = t + disp
            if w["sdr"] != 0:
                sig_hat, info = self._interpolate(deformed, batch["idx"])
                terms["sdr"] = sdr.sdr_loss(batch["t_volume_sdf"], sig_hat, eta=L.sdr_eta)
                self.last_ill_conditioned = int(info.get("n_ill_conditioned", 0))
            else:
                terms["sdr"] = zero
            if need_jac:
                J = losses.jacobian(disp, t)
                terms["smooth"] = losses.smoothness_loss(J)
                terms["vol"] = losses.volume_loss(J, form=L.volume_form)
            else:
                terms["smooth"] = terms["vol"] = zero
        else:
            terms["sdr"] = terms["smooth"] = terms["vol"] = zero
        terms["latent"] = losses.latent_loss(z)
        return terms


# ----------------------------------------------------------------------------------------------------------
# checkpoints
# ----------------------------------------------------------------------------------------------------------
def atomic_torch_save(obj: Any, path: Path) -> None:
    """Write ``obj`` to ``path`` so that a kill at any moment leaves either the old file or the new one."""
    from .data.cache import atomic_write

    atomic_write(path, lambda fh: torch.save(obj, fh))


TEMPLATE_KEYS = ("vertices", "faces", "surface_points", "surface_normals", "surface_face_ids",
                 "surface_barycentric", "volume_points", "volume_sdf")


def template_arrays(template: dict) -> dict:
    """The parts of the preprocessed template that inference needs, stored inside every checkpoint."""
    return {k: np.asarray(template[k]) for k in TEMPLATE_KEYS if k in template}


def save_checkpoint(path: Path, model: nn.Module, optimizer, cfg, step: int, data: TrainingSet | None, extra=None) -> None:
    from .config import config_hash, to_dict

    extra = dict(extra or {})
    if data is not None:
        extra.setdefault("template", template_arrays(data.template))

    state = {
        "format": CHECKPOINT_FORMAT,
        "ifmatch_version": __version__,
        "config": to_dict(cfg),
        "config_hash": config_hash(cfg),
        "n_shapes": model.latents.num_embeddings,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "step": step,
        "train_names": data.names if data is not None else None,
        "data_fingerprint": data.fingerprint() if data is not None else None,
        "extra": extra,
    }
    atomic_torch_save(state, path)


def read_checkpoint(path: Path) -> dict:
    """Load a checkpoint dict, with clear errors for missing, corrupt, foreign or other-version files."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    try:
        state = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as exc:  # torch raises many kinds for truncated files
        raise CheckpointError(f"checkpoint {path} is unreadable or corrupt ({type(exc).__name__})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT or "config" not in state:
        raise CheckpointError(f"{path} is not an ifmatch checkpoint (format {CHECKPOINT_FORMAT})")
    ver = state.get("ifmatch_version")
    if ver != __version__:
        raise CheckpointError(f"{path} was written by ifmatch {ver}, this is {__version__}; retrain or use that version")
    return state


def export_checkpoint(src: Path, dst: Path, *, provenance: dict | None = None) -> Path:
    """Write a shippable copy of a training checkpoint: no optimizer state, plus a provenance record.

    ``provenance`` (command, seed, wall time, machine, ...) is stored under ``extra['provenance']`` and shown
    by ``describe_checkpoint``. The copy loads with :func:`load_model` like the original.
    """
    state = read_checkpoint(src)
    state["optimizer"] = None
    state["extra"] = dict(state.get("extra", {}))
    state["extra"]["provenance"] = dict(provenance or {})
    state["extra"]["provenance"].setdefault("exported_from_step", int(state["step"]))
    atomic_torch_save(state, Path(dst))
    return Path(dst)


def describe_checkpoint(path: Path) -> dict:
    """Step, config name, parameter count and provenance of a checkpoint (for READMEs and `--help`)."""
    state = read_checkpoint(path)
    n = sum(int(v.numel()) for v in state["model"].values())
    return {"step": int(state["step"]), "config": state["config"].get("name"), "parameters": n,
            "n_training_shapes": int(state["n_shapes"]), "provenance": state.get("extra", {}).get("provenance", {})}


def load_model(path: Path, *, device: str = "cpu"):
    """Rebuild the model of a checkpoint. Returns ``(model, cfg, state)``; the model is in eval mode."""
    from .config import from_dict
    from .model import IFMatchModel

    state = read_checkpoint(path)
    cfg = from_dict(state["config"])
    model = IFMatchModel(cfg.model, state["n_shapes"])
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:
        raise CheckpointError(f"{path}: weights do not fit the config stored with them ({str(exc).splitlines()[0]})") from None
    model.to(device).eval()
    return model, cfg, state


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
    from dataclasses import replace

    from .config import config_hash

    base = replace(cfg.train, **{f: getattr(type(cfg.train)(), f) for f in BUDGET_FIELDS})
    return config_hash(replace(cfg, train=base, infer=type(cfg.infer)()))


def steps_per_epoch(n_shapes: int, batch_size: int) -> int:
    return max(1, math.ceil(n_shapes / batch_size))


def epoch_permutation(seed: int, epoch: int, n: int) -> np.ndarray:
    """The data order of one epoch: a function of (seed, epoch) alone, so a resumed run sees the same order."""
    return np.random.default_rng([seed, epoch, 7]).permutation(n)


def check_out_dir(out_dir: Path, *, resume: bool, overwrite: bool) -> None:
    """Refuse to start a fresh run over an existing ``last.pt`` unless asked to (``overwrite``).

    Without this guard a forgotten ``--resume`` silently replaces hours of training by step 0.
    """
    ckpt = Path(out_dir) / "last.pt"
    if ckpt.exists() and not resume and not overwrite:
        raise InputError(f"{ckpt} already exists: pass --resume (resume=True) to continue it, --overwrite "
                         "(overwrite=True) to start again from step 0, or choose another output folder")


def train(cfg, data: TrainingSet, out_dir: Path, *, resume: bool = False, overwrite: bool = False,
          progress: bool = True, device: str = "cpu") -> dict:
    """Train ``cfg`` on ``data``, writing ``out_dir/{last.pt, config.json, log.jsonl, loss_curves.png}``.

    Returns a summary dict (steps, seconds, last terms). Killing the process loses at most the steps since
    the last checkpoint; ``resume=True`` continues from ``out_dir/last.pt`` (same config required). A fresh
    run into a folder that already holds ``last.pt`` is an ``InputError`` unless ``overwrite=True``.
    """
    from .config import from_dict, save_config
    from .losses import total_loss
    from .model import IFMatchModel

    out_dir = Path(out_dir)
    check_out_dir(out_dir, resume=resume, overwrite=overwrite)
    started_dist = _maybe_init_distributed()
    rank, world = _dist_info()
    T = cfg.train
    if T.batch_size < world:  # each process takes batch[rank::world]: an empty share crashes make_batch
        raise InputError(f"train.batch_size ({T.batch_size}) must be at least the number of processes ({world})")
    torch.manual_seed(T.seed)
    if T.num_threads:
        torch.set_num_threads(T.num_threads)
    model = IFMatchModel(cfg.model, len(data)).to(device)
    params = [p for n, p in model.named_parameters() if not n.startswith("latents")]
    optimizer = torch.optim.Adam(
        [{"params": params, "lr": T.lr}, {"params": model.latents.parameters(), "lr": T.lr_latent or T.lr}]
    )
    step = 0
    ckpt = out_dir / "last.pt"
    if resume and ckpt.exists():
        state = read_checkpoint(ckpt)
        if resume_key(from_dict(state["config"])) != resume_key(cfg):
            raise CheckpointError(f"{ckpt} was made with another config; resume needs the same config (see {out_dir/'config.json'})")
        if state.get("data_fingerprint") != data.fingerprint():
            raise CheckpointError(f"{ckpt} was trained on other data; resume needs the same training set")
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        step = int(state["step"])
        log.info("resumed from %s at step %d", ckpt, step)
    elif resume and rank == 0:
        log.warning("--resume given but %s does not exist: starting from scratch", ckpt)
    if rank == 0:
        out_dir.mkdir(parents=True, exist_ok=True)
        save_config(out_dir / "config.json", cfg)
        if step == 0 and (out_dir / "log.jsonl").exists():
            (out_dir / "log.jsonl").unlink()
        elif step > 0:
            _truncate_log(out_dir / "log.jsonl", step)
    step_loss: nn.Module = StepLoss(model, cfg, data)
    if world > 1:
        step_loss = nn.parallel.DistributedDataParallel(step_loss, find_unused_parameters=True)
    weights = loss_weights(cfg.loss)
    spe = steps_per_epoch(len(data), T.batch_size)
    total_steps = T.max_steps if T.max_steps else T.epochs * spe
    t0 = time.time()
    bar = None
    if progress and rank == 0:
        from tqdm.auto import tqdm

        bar = tqdm(total=total_steps, initial=step, desc="train", unit="step", dynamic_ncols=True)
    model.train()
    last_terms: dict[str, float] = {}
    stopped = "steps"
    while step < total_steps:
        if T.max_minutes and (time.time() - t0) > 60 * T.max_minutes:
            stopped = "time"
            break
        epoch, k = divmod(step, spe)
        perm = epoch_permutation(T.seed, epoch, len(data))
        idx = perm[k * T.batch_size:(k + 1) * T.batch_size]
        if len(idx) < T.batch_size:  # last partial batch: wrap around (same every time for this epoch)
            idx = np.concatenate([idx, perm[: T.batch_size - len(idx)]])
        idx = idx[rank::world]
        rng = np.random.default_rng([T.seed, step, rank])
        batch = make_batch(data, idx, cfg, rng)
        batch = {k_: v.to(device) for k_, v in batch.items()}
        terms = step_loss(batch)
        total, weighted = total_loss(terms, weights)
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        if T.grad_clip:
            torch.nn.utils.clip_grad_norm_(model.parameters(), T.grad_clip)
        optimizer.step()
        step += 1
        last_terms = {k_: float(v.detach()) for k_, v in terms.items()}
        last_terms["total"] = float(total.detach())
        if rank == 0:
            if step % T.log_every == 0 or step == total_steps:
                row = {"step": step, "epoch": epoch, "seconds": round(time.time() - t0, 3), **last_terms}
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
        _write_loss_figure(out_dir)
    if world > 1:
        dist.barrier()
    if started_dist:
        dist.destroy_process_group()
    return {"steps": step, "seconds": time.time() - t0, "stopped": stopped, "last": last_terms, "rank": rank, "world": world}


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
        from .data.cache import atomic_write

        atomic_write(path, lambda fh: fh.write("".join(x + "\n" for x in keep).encode()))


def read_log(path: Path) -> list[dict]:
    """The per-step loss log (JSON lines) of a run."""
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]


def _write_loss_figure(out_dir: Path) -> None:
    path = out_dir / "log.jsonl"
    if not path.exists():
        return
    rows = read_log(path)
    if not rows:
        return
    # a Figure of its own (Agg canvas), never pyplot: switching the global backend would make every later
    # figure of a notebook that trains vanish
    from matplotlib.figure import Figure

    from .viz.plots import plot_loss_curves

    from .viz.plots import BOOKKEEPING

    # switched-off terms are exactly 0 and have no place on a log axis; the total goes on its own panel
    terms = [k for k in rows[-1] if k not in BOOKKEEPING and k != "total"
             and any(isinstance(r.get(k), (int, float)) and r.get(k) > 0 for r in rows)]
    fig = Figure(figsize=(11, 4))
    ax_terms, ax_total = fig.subplots(1, 2)
    if terms:
        plot_loss_curves(rows, ax=ax_terms, terms=terms, title="unweighted terms")
    plot_loss_curves(rows, ax=ax_total, terms=["total"], title="weighted total (Eq. 8)")
    fig.savefig(out_dir / "loss_curves.png", dpi=110, bbox_inches="tight")


# ----------------------------------------------------------------------------------------------------------
# from a humans folder to a TrainingSet
# ----------------------------------------------------------------------------------------------------------
def load_training_set(data_dir: Path, cfg, *, split: str = "train", workers: int = 1, limit: int | None = None,
                      progress: bool = True) -> TrainingSet:
    """Preprocess (cached) the template and the ``split`` shapes of a humans folder, and hold them in memory."""
    from .data.io import load_mesh
    from .data.sampling import preprocess_cached, preprocess_many

    data_dir = Path(data_dir)
    split_file = data_dir / "split.json"
    if not split_file.is_file():
        raise InputError(f"{data_dir} is not a data folder made by `ifmatch data humans` (no split.json)")
    names = json.loads(split_file.read_text())[split]
    if limit:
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


def add_cli(sub) -> None:
    p = sub.add_parser(
        "train",
        help="train latents and both hypernetworks from a humans folder",
        description="Train the model (paper Eq. 8). Checkpoints OUT/last.pt atomically; --resume continues. "
        "Run under torchrun for several processes/GPUs.",
    )
    p.add_argument("--preset", default="cpu", help="quick | cpu | paper (default: cpu)")
    p.add_argument("--data", required=True, type=Path, help="folder written by `ifmatch data humans`")
    p.add_argument("--out", required=True, type=Path, help="run folder (checkpoints, logs, figures)")
    from .config import LOSS_WEIGHTS

    p.add_argument("--loss-weights", default=None, choices=sorted(LOSS_WEIGHTS),
                   help="replace the preset's whole loss section by a named weight set (config.LOSS_WEIGHTS): "
                   "paper (the presets' default) or upstream (the public code's); --set applies after it")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, e.g. --set loss.sdr=0 (repeatable; strict)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    p.add_argument("--overwrite", action="store_true",
                   help="start from step 0 even if OUT/last.pt exists (without it, or --resume, that is an error)")
    p.add_argument("--limit", type=int, default=None, help="use only the first N training shapes")
    p.add_argument("--device", default="cpu", help="cpu or cuda")
    p.add_argument("--workers", type=int, default=2, help="preprocessing processes")
    p.add_argument("--no-progress", action="store_true")
    p.set_defaults(func=_cli_train)


def _cli_train(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from .config import apply_overrides, get_preset, loss_preset

    logging.basicConfig(level=logging.INFO, format="%(message)s")
    cfg = get_preset(args.preset)
    if args.loss_weights:
        cfg = replace(cfg, loss=loss_preset(args.loss_weights))
    cfg = apply_overrides(cfg, args.overrides)
    check_out_dir(args.out, resume=args.resume, overwrite=args.overwrite)  # before minutes of preprocessing
    data = load_training_set(args.data, cfg, limit=args.limit, workers=args.workers, progress=not args.no_progress)
    summary = train(cfg, data, args.out, resume=args.resume, overwrite=args.overwrite,
                    progress=not args.no_progress, device=args.device)
    if summary["rank"] == 0:
        print(json.dumps({k: v for k, v in summary.items() if k != "last"} | {"total": summary["last"].get("total")}))
    return 0

