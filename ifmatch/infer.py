"""Inference: fit the latent of an unseen shape (paper §3.6, Eq. 9-10), networks frozen and in eval mode.

A fit of one input (mesh or point cloud) in the canonical frame (Y up, facing +Z) is a sequence of public
steps of :class:`Fitter`, which :meth:`Fitter.fit` runs in order (notebook 05 runs them one by one):

0. ``prepare``: normalise like the training shapes, seed the fit's random streams, list the rotations to try
   (a coarse yaw grid plus an upside-down flip for inputs that are not upright, else the identity).
1. ``retrieve_starts``: the training latents whose deformed templates fit the input best by Chamfer
   (``init="retrieval"``: docs/calibration.md showed mean-latent starts can land in far worse local minima), or the
   mean training latent (``init="mean"``), each at its best rotation.
2. ``stage1``, MAP (Eq. 9, ``losses.map_energy``): only the latent moves, under the SDF terms on the input
   (a mesh: its surface samples with normals and volume samples with exact signed distances, plus L_SDR; a
   point cloud: sdf 0 on its points, no normal term, eikonal and off-surface terms on random points) and the
   latent prior. Early stop on stall.
3. ``stage2``, Chamfer refinement (Eq. 10, ``losses.ChamferTarget``): bidirectional Chamfer between the
   deformed template and the input points, with early stopping.
4. ``final_score``: the Chamfer that ranks the starts; the best start's deformed template is the result.
5. ``refine_field`` (only with ``infer.refine_steps`` > 0; not in the paper): after every decision, the kept
   fit's predicted DeFieldNet weights take Adam steps of their own on stage 2's Chamfer, held near the
   latent's field by ``losses.field_change_penalty``; the refined field deforms the result's template.

The budget of a fit is a step count (``stage1_steps``, ``stage2_steps``, early stopping): the same input, seed
and machine give the same fit. A wall-clock cap (``infer.time_budget_s``) applies only when asked for, and a
stage it cuts short is reported by a one-line warning.

The result holds the deformed template (template points -> input frame), which :mod:`ifmatch.match` uses for
the map. Fits are cached (:class:`FitCache`) keyed by the geometry, the checkpoint and the inference config.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch
from tqdm.auto import tqdm

from . import losses, orient, sdr
from .config import apply_overrides, to_dict
from .data.cache import atomic_save_npz
from .data.io import Normalisation, Shape, normalise
from .data.sampling import preprocess_mesh
from .errors import InputError
from .nets import LayerParams, set_test_time_dropout

log = logging.getLogger(__name__)
ORIENT_STREAM = 0x0417  # the orientation search draws from its own stream: the fit's own stream is untouched


# ----------------------------------------------------------------------------------------------------------
@dataclass
class FitResult:
    """What the fit of one shape produced.

    Attributes
    ----------
    latent : (L,) float tensor, the fitted latent.
    rotation : (3, 3) array applied to the normalised input before fitting (identity without search).
    normalisation : the input's normalisation (original frame -> unit sphere).
    template_deformed : (T, 3) array, the template points deformed by the fitted field, in the input's
        ORIGINAL frame (rotation and normalisation undone).
    history : per-stage loss lists; timings : seconds per stage.
    score : final symmetric Chamfer of the kept start; start : its index among the ``n_starts`` tried.
    orientation : how the input's frame was decided (:mod:`ifmatch.orient`: ``how``, ``up_axis``, ``tilt_deg``,
        ``yaw_deg``, ``unit``, ``offset``, the hypotheses' ``scores`` and their ``margin``).
    quality : the fit-quality figure (:func:`ifmatch.orient.fit_quality`) and ``poor`` (the warning rule).
    """

    latent: torch.Tensor
    rotation: np.ndarray
    normalisation: Normalisation
    template_deformed: np.ndarray
    history: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    score: float = float("nan")
    start: int = 0
    n_starts: int = 1
    orientation: dict = field(default_factory=dict)
    quality: dict = field(default_factory=dict)

    def to_input_frame(self, x_norm: np.ndarray) -> np.ndarray:
        """Map points from the fitted (rotated, normalised) frame back to the input's frame."""
        return self.normalisation.invert(np.asarray(x_norm) @ self.rotation)


def yaw_grid(n_yaw: int, flip: bool) -> list[np.ndarray]:
    """Rotations about +Y at ``n_yaw`` equal steps, optionally each also turned upside down (about +Z)."""
    out = []
    for k in range(n_yaw):
        a = 2 * math.pi * k / n_yaw
        c, s = math.cos(a), math.sin(a)
        R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        out.append(R)
        if flip:
            F = np.diag([-1.0, -1.0, 1.0])  # 180 degrees about Z
            out.append(F @ R)
    return out


def inference_config(cfg, overrides: Sequence[str] = ()):
    """The config a fit runs with: ``cfg`` (e.g. a checkpoint's) without a wall-clock cap, then ``overrides``.

    The default budget of a fit is its step count, so that the same input, seed and machine give the same
    map; a cap stored with an older checkpoint (its training preset's) is dropped here, and applies only when
    an override asks for it (``infer.time_budget_s=60``).
    """
    return apply_overrides(replace(cfg, infer=replace(cfg.infer, time_budget_s=None)), list(overrides))


# ----------------------------------------------------------------------------------------------------------
#: Inference settings added after fits were first cached, and the value at which each behaves as before it
#: existed: left out of a fit's cache key at that value (so that those fits are found again).
KEY_NEUTRAL_SETTINGS = {"race_steps": 0, "stage2_target_points": 0, "orient_facing_rule": "chamfer", "seed": 0,
                        "refine_steps": 0, "refine_lr": 1e-4, "refine_weight": 1e-3, "refine_points": 500,
                        "orient_facing_candidates": "turned"}

#: Inference settings that act on the map after the fits (:mod:`ifmatch.match`): never part of a fit's key.
MAP_ONLY_SETTINGS = ("map_refine", "zoomout_k_init", "zoomout_k_final", "zoomout_samples", "zoomout_max_boundary")


class EarlyStop:
    """Keeps the best latent of a stage and says when to stop: after ``patience`` steps without a relative
    improvement of ``min_delta`` (``patience`` 0 = never stop early). Both stages' losses are non-negative."""

    def __init__(self, z: torch.Tensor, patience: int, min_delta: float):
        self.best, self.best_z, self.bad = math.inf, z.detach().clone(), 0
        self.patience, self.min_delta = patience, min_delta

    def update(self, v: float, z: torch.Tensor) -> bool:
        """Record loss ``v`` of the current ``z``; True when the stage should stop."""
        if v < self.best * (1 - self.min_delta):
            self.best, self.best_z, self.bad = v, z.detach().clone(), 0
            return False
        self.bad += 1
        return bool(self.patience) and self.bad >= self.patience


class LatentAdam:
    """Adam (Kingma & Ba 2015) on the one latent of a fit: the arithmetic of ``torch.optim.Adam``'s
    single-tensor path (betas (0.9, 0.999), eps 1e-8, no weight decay), without its machinery.

    ``torch.optim.Optimizer`` imports ``torch._dynamo`` on first use (about 2 CPU-s and a thousand files, once
    per process, inside the first fit); a fit needs none of it. ``step(grad)`` updates the latent in place.
    """

    def __init__(self, z: torch.Tensor, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.z, self.lr, self.eps = z, float(lr), float(eps)
        self.beta1, self.beta2 = betas
        self.exp_avg = torch.zeros_like(z, memory_format=torch.preserve_format)
        self.exp_avg_sq = torch.zeros_like(z, memory_format=torch.preserve_format)
        self.t = 0

    @torch.no_grad()
    def step(self, grad: torch.Tensor) -> None:
        """One Adam update of the latent with gradient ``grad`` (the latent's shape)."""
        self.t += 1
        self.exp_avg.lerp_(grad, 1 - self.beta1)
        self.exp_avg_sq.mul_(self.beta2).addcmul_(grad, grad, value=1 - self.beta2)
        step = float(self.t)
        bias_correction1 = 1 - self.beta1 ** step
        bias_correction2 = 1 - self.beta2 ** step
        step_size = self.lr / bias_correction1
        denom = (self.exp_avg_sq.sqrt() / bias_correction2 ** 0.5).add_(self.eps)
        self.z.addcdiv_(self.exp_avg, denom, value=-step_size)


def _hash_arrays(*arrays) -> str:
    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"none")
            continue
        a = np.ascontiguousarray(a)
        h.update(str(a.dtype).encode() + str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


# ----------------------------------------------------------------------------------------------------------
class FitCache:
    """Fits by cache key: an in-memory memo of this process over an optional folder of ``fit-<key>.npz`` files.

    Parameters
    ----------
    folder : path, optional
        Where fits are stored (atomically) and found again by a later process; None: memory only.
    """

    def __init__(self, folder: Path | None = None):
        self.folder = Path(folder) if folder else None
        self.memory: dict[str, FitResult] = {}  # fits of this process (N shapes cost N fits, not N^2)

    def path(self, key: str) -> Path:
        """The file of a key (needs a folder)."""
        return self.folder / f"fit-{key}.npz"

    def get(self, key: str) -> FitResult | None:
        """The fit of ``key`` from memory, else from the folder (then kept in memory); None if absent.

        A corrupt or stale file is removed with a warning (the caller refits)."""
        if key in self.memory:
            return self.memory[key]
        if self.folder is None or not self.path(key).exists():
            return None
        p = self.path(key)
        try:
            with np.load(p, allow_pickle=False) as z:
                if str(z["key"]) != key:
                    raise ValueError("stale key")
                res = FitResult(latent=torch.as_tensor(z["latent"]), rotation=z["rotation"],
                                normalisation=Normalisation(centre=z["centre"], scale=float(z["scale"])),
                                template_deformed=z["template_deformed"], history=json.loads(str(z["history"])),
                                timings={"cached": 0.0}, score=float(z["score"]), start=int(z["start"]),
                                n_starts=int(z["n_starts"]),
                                orientation=json.loads(str(z["orientation"])) if "orientation" in z else {},
                                quality=json.loads(str(z["quality"])) if "quality" in z else {})
        except Exception as exc:  # corrupt or stale: refit
            log.warning("fit cache %s unreadable (%s): refitting", p.name, exc)
            p.unlink(missing_ok=True)
            return None
        self.memory[key] = res
        return res

    def put(self, key: str, res: FitResult) -> None:
        """Keep ``res`` in memory and, with a folder, write it there (atomically)."""
        if self.folder is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
            atomic_save_npz(self.path(key), key=np.array(key), latent=res.latent.numpy(), rotation=res.rotation,
                            centre=res.normalisation.centre, scale=np.array(res.normalisation.scale),
                            template_deformed=res.template_deformed,
                            history=np.array(json.dumps(res.history)), timings=np.array(json.dumps(res.timings)),
                            score=np.array(res.score), start=np.array(res.start), n_starts=np.array(res.n_starts),
                            orientation=np.array(json.dumps(res.orientation)),
                            quality=np.array(json.dumps(res.quality)))
        self.memory[key] = res


# ----------------------------------------------------------------------------------------------------------
@dataclass
class FitInput:
    """One input prepared for a fit (:meth:`Fitter.prepare`): its normalised points and the fit's state.

    Attributes
    ----------
    shape : the input as given (original frame).
    points : (N, 3) float64, its vertices / points normalised into the unit sphere.
    normalisation : original frame -> unit sphere.
    rotations : the (3, 3) rotations the starts are tried at.
    rng : the fit's numpy stream (every step draws from it, in order).
    seed : the fit's seed (also seeds torch and the input's samples).
    t0 : ``time.perf_counter()`` when the fit started.
    deadline : ``time.perf_counter()`` value after which a stage stops (a cap was asked for), else None.
    cuts : one line per stage a cap cut short.
    """

    shape: Shape
    points: np.ndarray
    normalisation: Normalisation
    rotations: list[np.ndarray]
    rng: np.random.Generator
    seed: int
    t0: float
    deadline: float | None = None
    cuts: list[str] = field(default_factory=list)
    _samples: dict = field(default_factory=dict, repr=False)

    def rotated(self, rotation: np.ndarray) -> np.ndarray:
        """(N, 3) the normalised points turned by ``rotation`` (the frame a start is fitted in)."""
        return self.points @ np.asarray(rotation).T


class Start(NamedTuple):
    """A starting latent (``retrieve_starts``): its latent, rotation, Chamfer, and training index (-1: mean)."""

    latent: torch.Tensor
    rotation: np.ndarray
    chamfer: float
    index: int


@dataclass
class FrameFit:
    """One fit of a prepared input in one orientation's frame (:meth:`Fitter._fit_in_frame`), best start kept.

    latent, rotation : the kept start's fitted latent and rotation; score : its final Chamfer (normalised
    units); file_score : the same in the input's file units (comparable across frames: each has its own
    normalisation); history : per stage the energy of every step; start, n_starts : which start was kept of
    how many; timings : seconds per step of the fit; inp, decision : the input and orientation it belongs to.
    """

    latent: torch.Tensor
    rotation: np.ndarray
    score: float
    file_score: float
    history: dict
    start: int
    n_starts: int
    timings: dict
    inp: FitInput
    decision: object


class Fitter:
    """Fits latents of unseen shapes with a trained model.

    Parameters
    ----------
    model : IFMatchModel (eval mode is enforced; ``test_time_dropout`` in its config keeps dropout on)
    cfg : Config of the checkpoint (its ``infer`` section drives the fit; pass a modified copy to change it)
    template : dict of the preprocessed template (``surface_points``, ``volume_points``, ``volume_sdf``,
        ``vertices``, ``faces``) in the normalised frame
    dense_template : optional (T, 3) points of the template (normalised frame) used for the final map;
        default: the template's vertices.
    checkpoint_id : str, part of the cache key; cache_dir : optional folder of the :class:`FitCache`.
    """

    def __init__(self, model, cfg, template: dict, *, dense_template: np.ndarray | None = None,
                 checkpoint_id: str = "", cache_dir: Path | None = None):
        self.model = model.eval()
        # the config decides, not how the model was built: a Matcher override reaches an already loaded model
        set_test_time_dropout(self.model, bool(cfg.model.test_time_dropout))
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.cfg = cfg
        self.template = template
        self.t_vertices = torch.as_tensor(np.asarray(template["vertices"], np.float32))
        self.t_surface = torch.as_tensor(np.asarray(template["surface_points"], np.float32))
        self.t_volume = torch.as_tensor(np.asarray(template["volume_points"], np.float32))
        self.t_volume_sdf = torch.as_tensor(np.asarray(template["volume_sdf"], np.float32))
        self.dense = torch.as_tensor(
            np.asarray(dense_template if dense_template is not None else template["vertices"], np.float32)
        )
        self.checkpoint_id = checkpoint_id
        self.cache = FitCache(cache_dir)
        with torch.no_grad():
            self.train_latents = self.model.latents.weight.detach().clone()

    @property
    def cache_dir(self) -> Path | None:
        return self.cache.folder

    # -- helpers -------------------------------------------------------------------------------------------
    def _chamfer_points(self, rng: np.random.Generator) -> torch.Tensor:
        n = min(self.cfg.infer.n_points, len(self.t_surface))
        return self.t_surface[rng.choice(len(self.t_surface), n, replace=False)]

    def _deform(self, z: torch.Tensor, pts: torch.Tensor, refined: LayerParams | None = None) -> torch.Tensor:
        """Template points deformed by the field of latent ``z``, or by refined DeFieldNet weights ``refined``."""
        if refined is not None:
            return pts + self.model.displacement_with(refined, pts[None])[0]
        return self.model.deform(z[None], pts[None])[0]

    def _target(self, inp: FitInput, rotation: np.ndarray, at_most: int = 0) -> losses.ChamferTarget:
        """The input points of a start (at most ``max_target_points``, drawn from ``inp.rng``) for Eq. 10;
        ``at_most`` > 0 draws a smaller subset of those (stage 2's ``stage2_target_points``)."""
        I = self.cfg.infer
        sub = inp.rotated(rotation)
        if len(sub) > I.max_target_points:
            sub = sub[inp.rng.choice(len(sub), I.max_target_points, replace=False)]
        if 0 < at_most < len(sub):
            sub = sub[inp.rng.choice(len(sub), at_most, replace=False)]
        return losses.ChamferTarget(sub, trim=I.chamfer_trim)

    def _cut(self, inp: FitInput, what: str) -> bool:
        """True (and a one-line warning) once the fit's wall-clock cap has passed."""
        if inp.deadline is None or time.perf_counter() <= inp.deadline:
            return False
        msg = (f"fit {inp.shape.name or 'input'}: the wall-clock cap infer.time_budget_s="
               f"{self.cfg.infer.time_budget_s:g} s cut {what}")
        inp.cuts.append(msg)
        log.warning(msg)
        return True

    def input_samples(self, vertices: np.ndarray, faces: np.ndarray, seed: int) -> dict:
        """Surface samples with normals and volume samples with signed distances of a mesh input (stage 1)."""
        I = self.cfg.infer
        return preprocess_mesh(vertices, faces, n_surface=I.n_points * 2, n_volume=I.n_points * 8, seed=seed,
                               normalise=False)

    # -- the steps of a fit --------------------------------------------------------------------------------
    def prepare(self, shape: Shape, seed: int = 0) -> FitInput:
        """Step 0: normalise ``shape``, seed numpy and torch with ``seed``, start the clock of a capped fit."""
        if len(shape.vertices) < 10:
            raise InputError(f"{shape.name or 'input'}: too few points to fit ({len(shape.vertices)})")
        I = self.cfg.infer
        rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        t0 = time.perf_counter()
        vn, norm = normalise(np.asarray(shape.vertices, np.float64))
        rotations = yaw_grid(I.n_rotations, I.rotation_flip) if I.rotation_search else [np.eye(3)]
        return FitInput(shape=shape, points=vn, normalisation=norm, rotations=rotations, rng=rng, seed=int(seed),
                        t0=t0, deadline=t0 + I.time_budget_s if I.time_budget_s else None)

    @torch.no_grad()
    def retrieve_starts(self, inp: FitInput, n_best: int | None = None) -> list[Start]:
        """Step 1: the ``n_best`` starts, best first, each a different training latent at its best rotation.

        Ranked by the symmetric Chamfer (``losses.ChamferTarget.score``) between the latent's deformed
        template (``retrieval_points`` template surface samples) and a subset of the input. With
        ``init="mean"`` the only latent is the mean training latent. ``n_best`` defaults to ``n_restarts``
        (1 with ``init="mean"``).
        """
        I = self.cfg.infer
        n_best = (1 if I.init == "mean" else I.n_restarts) if n_best is None else n_best
        rng = inp.rng
        n_tpl = min(I.retrieval_points, len(self.t_surface))
        tpl = self.t_surface[rng.choice(len(self.t_surface), n_tpl, replace=False)]
        sub = inp.points[rng.choice(len(inp.points), min(4 * len(tpl), len(inp.points)), replace=False)]
        cands = self.train_latents
        if I.init == "mean":
            cands = cands.mean(0, keepdim=True)
        target = losses.ChamferTarget(sub)
        chunk = 32
        best_per_latent: dict[int, tuple[float, int]] = {}
        for i in range(0, len(cands), chunk):
            zc = cands[i:i + chunk]
            d = self.model.deform(zc, tpl[None].expand(len(zc), -1, -1)).cpu().numpy()  # (C, P, 3)
            for r, R in enumerate(inp.rotations):
                for j in range(len(zc)):
                    # Chamfer(d, sub R^T) = Chamfer(d R, sub): one tree over the input serves every rotation
                    c = target.score(d[j].astype(np.float64) @ R)
                    if c < best_per_latent.get(i + j, (math.inf, 0))[0]:
                        best_per_latent[i + j] = (c, r)
        ranked = sorted(best_per_latent.items(), key=lambda kv: kv[1][0])[:max(1, n_best)]
        return [Start(cands[j].clone(), inp.rotations[r], c, -1 if I.init == "mean" else j)
                for j, (c, r) in ranked]

    def stage1(self, inp: FitInput, z: torch.Tensor, rotation: np.ndarray, steps: int | None = None
               ) -> tuple[torch.Tensor, list[float]]:
        """Step 2, MAP (Eq. 9): Adam on the latent alone under ``losses.map_energy``, ``steps`` steps (default
        ``infer.stage1_steps``; a fresh Adam state each call).

        A mesh input (with ``infer.use_sdr``) gives its surface and volume samples (``input_samples``) and
        L_SDR; a point cloud gives SDF 0 on its points and uniform points for the eikonal / off-surface terms.
        Skipped (``z`` unchanged, empty history) without SDFNet or steps. Returns the best latent seen and the
        energy of every step.
        """
        I, L = self.cfg.infer, self.cfg.loss
        w = losses.loss_weights(L)
        steps = I.stage1_steps if steps is None else int(steps)
        if steps <= 0 or not self.cfg.model.use_sdfnet:
            return z, []
        vr = inp.rotated(rotation)
        samples = None
        if inp.shape.is_mesh and I.use_sdr:
            key = np.asarray(rotation).tobytes()
            if key not in inp._samples:  # restarts at the same rotation share the input's samples
                inp._samples[key] = self.input_samples(vr, inp.shape.faces, inp.seed)
            samples = inp._samples[key]
        z = z.clone().requires_grad_(True)
        opt = LatentAdam(z, I.stage1_lr)
        hist: list[float] = []
        rng, n = inp.rng, I.n_points
        use_sdr = samples is not None and I.use_sdr and w["sdr"] != 0
        if samples is not None:
            sp, sn, vp, vs = (torch.as_tensor(np.asarray(samples[k], np.float32)) for k in
                              ("surface_points", "surface_normals", "volume_points", "volume_sdf"))
            knn = sdr.KnnIndex([vp]) if use_sdr else None
        else:
            pts = torch.as_tensor(np.asarray(vr, np.float32))
        stop = EarlyStop(z, I.patience, I.min_delta)
        for it in range(steps):
            if self._cut(inp, f"stage 1 at step {it} of {steps}"):
                break
            if samples is not None:
                b = losses.sdf_batch(rng, sp, n, surface_normals=sn, volume_points=vp, volume_sdf=vs, n_volume=n)
            else:  # point cloud: sdf 0 on its points, random points for eikonal / off-surface
                b = losses.sdf_batch(rng, pts, n, n_uniform=n)
            x = b["sdf_x"][None].clone().requires_grad_(True)
            f = self.model.sdf(z[None], x)
            nrm = None if b["sdf_normals"] is None else b["sdf_normals"][None]
            terms = losses.sdf_terms(f, losses.spatial_gradient(f, x), b["sdf_gt"][None], b["sdf_on"][None], nrm,
                                     offsurface_c=L.offsurface_c)
            if use_sdr:
                e = torch.as_tensor(rng.integers(0, len(self.t_volume), n))
                deformed = self.model.deform(z[None], self.t_volume[e][None])
                sig_hat, _ = sdr.interpolated_sdf(deformed, vp[None], vs[None], k=L.sdr_k, kind=L.sdr_kernel,
                                                  eps0=L.sdr_eps0, knn=knn)
                terms["sdr"] = sdr.sdr_loss(self.t_volume_sdf[e][None], sig_hat, eta=L.sdr_eta)
            terms["latent"] = losses.latent_loss(z[None])
            total, _ = losses.map_energy(terms, w, I.latent_weight)
            opt.step(torch.autograd.grad(total, z)[0])
            v = float(total.detach())
            hist.append(v)
            if stop.update(v, z):
                break
        return stop.best_z, hist

    def stage2(self, inp: FitInput, z: torch.Tensor, rotation: np.ndarray, *,
               on_step: Callable[[int, torch.Tensor, float], None] | None = None) -> tuple[torch.Tensor, list[float]]:
        """Step 3, Chamfer refinement (Eq. 10): Adam on the latent under ``losses.ChamferTarget``.

        ``on_step(n, z, chamfer)`` is called after the n-th update with the updated latent and the Chamfer
        of the latent before it (to watch the refinement). Returns the best latent seen and the Chamfer of
        every step.
        """
        I = self.cfg.infer
        if I.stage2_steps <= 0:
            return z, []
        z = z.clone().requires_grad_(True)
        opt = LatentAdam(z, I.stage2_lr)
        target = self._target(inp, rotation, I.stage2_target_points)
        tpl = self._chamfer_points(inp.rng)
        hist: list[float] = []
        stop = EarlyStop(z, I.patience, I.min_delta)
        for it in range(I.stage2_steps):
            if self._cut(inp, f"stage 2 at step {it} of {I.stage2_steps}"):
                break
            a, b = target(self._deform(z, tpl))
            total = a + b + I.latent_weight * losses.latent_loss(z[None])
            opt.step(torch.autograd.grad(total, z)[0])
            v = float(a.detach() + b.detach())
            hist.append(v)
            if on_step is not None:
                on_step(it + 1, z.detach().clone(), v)
            if stop.update(v, z):
                break
        return stop.best_z, hist

    def refine_field(self, inp: FitInput, z: torch.Tensor, rotation: np.ndarray
                     ) -> tuple[LayerParams | None, list[float]]:
        """Step 5, field refinement (``infer.refine_steps`` > 0; not in the paper, which moves the latent only).

        The DeFieldNet weights that latent ``z`` predicts become free: Adam (``refine_lr``) on stage 2's
        Chamfer plus ``refine_weight`` x :func:`ifmatch.losses.field_change_penalty` against the latent's own
        field on ``refine_points`` template volume points. Returns the refined weights (None when off) and the
        Chamfer of every step. The hypernetworks and the latent stay as they are.
        """
        I = self.cfg.infer
        if I.refine_steps <= 0:
            return None, []
        m = self.model
        if m.defnet.drop.active:
            raise InputError("infer.refine_steps needs the DeFieldNet without dropout (model.test_time_dropout=false)")
        with torch.no_grad():
            field0 = [(W.detach(), b.detach()) for W, b in m.deform_params(z.detach()[None])]
            vol = self.t_volume[torch.as_tensor(inp.rng.integers(0, len(self.t_volume), I.refine_points))][None]
            d0, j0 = m.displacement_jacobian_with(field0, vol)
        free = [(W.clone().requires_grad_(True), b.clone().requires_grad_(True)) for W, b in field0]
        leaves = [t for layer in free for t in layer]
        opts = [LatentAdam(t, I.refine_lr) for t in leaves]  # Adam per tensor, as torch.optim.Adam
        target = self._target(inp, rotation, I.stage2_target_points)
        tpl = self._chamfer_points(inp.rng)
        hist: list[float] = []
        for it in range(I.refine_steps):
            if self._cut(inp, f"the field refinement at step {it} of {I.refine_steps}"):
                break
            a, b = target(self._deform(z, tpl, free))
            d, j = m.displacement_jacobian_with(free, vol)
            total = a + b + I.refine_weight * losses.field_change_penalty(d, j, d0, j0)
            for opt, g in zip(opts, torch.autograd.grad(total, leaves)):
                opt.step(g)
            hist.append(float(a.detach() + b.detach()))
        return [(W.detach(), b.detach()) for W, b in free], hist

    @torch.no_grad()
    def final_score(self, inp: FitInput, z: torch.Tensor, rotation: np.ndarray,
                    refined: LayerParams | None = None) -> float:
        """Step 4: symmetric Chamfer (Eq. 10) of the fitted template to the input (how starts are compared);
        ``refined``: DeFieldNet weights from :meth:`refine_field` instead of the latent's."""
        target = self._target(inp, rotation)
        a, b = target(self._deform(z, self._chamfer_points(inp.rng), refined))
        return float(a + b)

    @torch.no_grad()
    def template_in_input_frame(self, inp: FitInput, z: torch.Tensor, rotation: np.ndarray,
                                refined: LayerParams | None = None) -> np.ndarray:
        """(T, 3) the dense template deformed by latent ``z`` (or by refined weights ``refined``), in the input's
        original frame."""
        dense = self._deform(z, self.dense, refined).numpy().astype(np.float64)
        return inp.normalisation.invert(dense @ rotation)

    # -- public --------------------------------------------------------------------------------------------
    def cache_key(self, shape: Shape, seed: int = 0) -> str:
        """Key of a fit: geometry, checkpoint, inference config, dense template and the fit's seed."""
        h = hashlib.sha256()
        h.update(_hash_arrays(shape.vertices, shape.faces).encode())
        h.update(f"seed={int(seed)}".encode())
        h.update(self.checkpoint_id.encode())
        infer = to_dict(self.cfg)["infer"]
        for k, v in KEY_NEUTRAL_SETTINGS.items():  # at these values the keys of older fits stay as they were
            if infer.get(k) == v:
                infer.pop(k, None)
        for k in MAP_ONLY_SETTINGS:
            infer.pop(k, None)
        h.update(json.dumps(infer, sort_keys=True).encode())
        if self.cfg.model.test_time_dropout:  # only then, so that keys of fits without it stay as they were
            h.update(b"test_time_dropout")
        h.update(_hash_arrays(self.dense.numpy()).encode())
        return h.hexdigest()[:24]

    def fit(self, shape: Shape, *, seed: int = 0, use_cache: bool = True) -> FitResult:
        """Fit one shape (mesh or cloud, original frame): the steps of the module docstring, best start kept.

        With ``use_cache`` a fit met before (this process, or the cache folder) is returned as it was; every
        new fit is stored.
        """
        if len(shape.vertices) < 10:
            raise InputError(f"{shape.name or 'input'}: too few points to fit ({len(shape.vertices)})")
        key = self.cache_key(shape, seed)
        if use_cache:
            hit = self.cache.get(key)
            if hit is not None:
                return hit
        seed = int(seed) + self.cfg.infer.seed  # infer.seed shifts every fit's random draws (in the key above)
        inp = self.prepare(shape, seed)
        decision = orient.decide(self, inp, np.random.default_rng([int(seed), ORIENT_STREAM]))
        best = self._fit_in_frame(inp, decision)
        facing, tpl = None, None
        if decision.how == "search" and self.cfg.infer.orient_facing_check:
            # front/back is the search's main failure: fit the facing turned by 180 degrees (or, with
            # infer.orient_facing_candidates=survivors, the search's other survivors) in full as well and keep the
            # best fit by infer.orient_facing_rule (each frame has its own normalisation, so the Chamfer is
            # compared in file units and the unexplained share relative to the shape's size)
            v = np.asarray(shape.vertices, np.float64)
            cands = orient.facing_candidates(decision, v, self.cfg.infer.orient_facing_candidates)
            fits = [best] + [self._fit_in_frame(self.prepare(shape, seed), d) for _, d in cands]
            labels = ["search"] + [name for name, _ in cands]
            timings = {k: sum(f.timings[k] for f in fits) for k in best.timings}  # every fit's cost
            tpls = [self.template_in_input_frame(f.inp, f.latent, f.rotation) for f in fits]
            scores = [f.file_score for f in fits]
            unexplained = [self._unexplained(f.inp, t) for f, t in zip(fits, tpls)]
            rule = orient.resolve_facing_rule(self.cfg.infer.orient_facing_rule, shape.is_mesh)
            keep = orient.facing_choice(scores, unexplained, rule)
            best, tpl = replace(fits[keep], timings=timings), tpls[keep]
            facing = {"kept": labels[keep], "labels": labels, "file_scores": scores,
                      "unexplained": unexplained, "rule": rule,
                      "rotations": [np.asarray(d.rotation, np.float64).tolist()
                                    for d in [decision] + [c for _, c in cands]]}
        inp, R = best.inp, best.rotation
        if tpl is None:
            tpl = self.template_in_input_frame(inp, best.latent, R)  # only the kept fit's dense template
        # the fit-quality figure and its warning judge the latent's own fit (what they were calibrated on)
        extra = self._orientation_and_quality(inp, best.decision, R, tpl, best.score)
        if facing is not None:
            extra["orientation"]["facing_check"] = facing
        score, history, timings = best.score, best.history, best.timings
        if self.cfg.infer.refine_steps > 0:  # after every decision, so that starts and facings compare as before
            t3 = time.perf_counter()
            refined, h3 = self.refine_field(inp, best.latent, R)
            score = self.final_score(inp, best.latent, R, refined)
            tpl = self.template_in_input_frame(inp, best.latent, R, refined)
            timings, history = {**timings, "refine": time.perf_counter() - t3}, {**history, "refine": h3}
            extra["quality"]["refined_score"], extra["quality"]["latent_score"] = score, best.score
        res = FitResult(latent=best.latent, rotation=R, normalisation=inp.normalisation, template_deformed=tpl,
                        history=history, timings=timings, score=score, start=best.start,
                        n_starts=best.n_starts, **extra)
        self.cache.put(key, res)
        return res

    def _fit_in_frame(self, inp: FitInput, decision) -> "FrameFit":
        """Steps 1-4 of one prepared input in the frame of an orientation ``decision``: every start, best kept."""
        shape = inp.shape
        if decision.how != "canonical":  # the input normalised in the decided frame (its bbox is that frame's)
            inp.normalisation = decision.normalisation
            inp.points = decision.normalisation.apply(np.asarray(shape.vertices, np.float64))
            inp.rotations = [R @ decision.rotation for R in inp.rotations]
        starts = self.retrieve_starts(inp)
        timings = {"orient": decision.seconds, "init": time.perf_counter() - inp.t0 - decision.seconds,
                   "stage1": 0.0, "stage2": 0.0}
        best = None
        raced = self._race(inp, starts, timings)
        for k, st in enumerate(starts):
            if raced is not None and k != raced[0]:
                continue
            left = f"the restarts ({len(starts) - k} of {len(starts)} starts not tried)"
            if k > 0 and raced is None and self._cut(inp, left):
                break
            t1 = time.perf_counter()
            if raced is None:
                z1, h1 = self.stage1(inp, st.latent, st.rotation)
            else:  # the race's winner goes on from its latent with the rest of stage 1
                z1, h1 = self.stage1(inp, raced[1], st.rotation, steps=self.cfg.infer.stage1_steps - len(raced[2]))
                h1 = raced[2] + h1
            timings["stage1"] += time.perf_counter() - t1
            t2 = time.perf_counter()
            z2, h2 = self.stage2(inp, z1, st.rotation)
            timings["stage2"] += time.perf_counter() - t2
            score = self.final_score(inp, z2, st.rotation)
            if best is None or score < best[0]:
                best = (score, z2, st.rotation, h1, h2, k)
        score, z2, R, h1, h2, k_best = best
        return FrameFit(latent=z2, rotation=R, score=float(score),
                        file_score=float(score) * float(inp.normalisation.scale) ** 2,
                        history={"stage1": h1, "stage2": h2}, start=int(k_best), n_starts=len(starts),
                        timings=timings, inp=inp, decision=decision)

    def _race(self, inp: FitInput, starts: list[Start], timings: dict) -> tuple[int, torch.Tensor, list] | None:
        """Successive halving of the starts (``infer.race_steps`` > 0 and more than one start): each runs
        ``race_steps`` stage-1 steps and is scored by :meth:`final_score`; returns the winner's index, latent
        and stage-1 history (None: no race, every start is fitted in full). Its time counts as stage 1."""
        K = min(self.cfg.infer.race_steps, self.cfg.infer.stage1_steps)
        if K <= 0 or len(starts) < 2 or not self.cfg.model.use_sdfnet:
            return None
        t1 = time.perf_counter()
        best = None
        for k, st in enumerate(starts):
            z, h = self.stage1(inp, st.latent, st.rotation, steps=K)
            score = self.final_score(inp, z, st.rotation)
            if best is None or score < best[0]:
                best = (score, k, z, h)
        timings["stage1"] += time.perf_counter() - t1
        return best[1], best[2], best[3]

    def _fit_quality(self, inp: FitInput, tpl: np.ndarray, score: float, margin: float) -> dict:
        """:func:`ifmatch.orient.fit_quality` of a fitted dense template ``tpl`` in the input's frame, both
        scaled by the input's normalisation (distances relative to the shape's size)."""
        s = inp.normalisation.scale
        v = np.asarray(inp.shape.vertices, np.float64)
        return orient.fit_quality(v / s, tpl / s, score, margin, self.cfg.infer.outlier_threshold)

    def _unexplained(self, inp: FitInput, tpl: np.ndarray) -> float:
        """Share of the input's points farther than ``infer.outlier_threshold`` from a fitted dense template."""
        return self._fit_quality(inp, tpl, 0.0, float("nan"))["unexplained"]

    def _orientation_and_quality(self, inp: FitInput, decision, R: np.ndarray, tpl: np.ndarray,
                                 score: float) -> dict:
        """``FitResult.orientation`` and ``FitResult.quality`` of a finished fit (:mod:`ifmatch.orient`)."""
        I = self.cfg.infer
        v = np.asarray(inp.shape.vertices, np.float64)
        o = {"how": decision.how, **orient.describe(R, v, inp.normalisation), "margin": decision.margin,
             "scores": decision.scores}
        q = self._fit_quality(inp, tpl, score, decision.margin)
        q["poor"] = orient.is_poor(q, I.quality_max_unexplained, I.quality_max_chamfer)
        return {"orientation": o, "quality": q}

    def fit_many(self, shapes: list[Shape], *, seed: int = 0, progress: bool = True) -> list[FitResult]:
        """Fit N shapes once each (N fits, not N^2, for all pairs among them)."""
        return [self.fit(s, seed=seed) for s in tqdm(shapes, desc="fit", disable=not progress, unit="shape")]
