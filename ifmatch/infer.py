"""Inference: fit the latent of an unseen shape (paper §3.6, Eq. 9-10), networks frozen and in eval mode.

Stages, for one input (mesh or point cloud) in the canonical frame (Y up, facing +Z):

0. Normalise like the training shapes; optional rotation search over a coarse yaw grid (plus an
   upside-down flip) for inputs that are not upright; the latent starts from the mean training latent
   (``init="mean"``) or from the training latent whose deformed template fits the input best by Chamfer
   (``init="retrieval"``: docs/calibration.md showed mean-latent starts can land in far worse local minima).
1. MAP (Eq. 9): only the latent moves, under the SDF terms on the input (a mesh: its surface samples with
   normals and volume samples with exact signed distances, plus L_SDR; a point cloud: sdf 0 on its points, no
   normal term, eikonal and off-surface terms on random points) and the latent prior. Early stop on stall.
2. Chamfer refinement (Eq. 10): bidirectional Chamfer between the deformed template and the input points,
   with early stopping. Nearest neighbours come from k-d trees (no dense distance matrix), distances stay
   differentiable through the gathered points.

The result holds the deformed template (template points -> input frame), which :mod:`ifmatch.match` uses for
the map. Fits are cached on disk keyed by the geometry, the checkpoint and the inference config.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

from .errors import InputError
from .data.io import Normalisation, Shape, normalise

log = logging.getLogger(__name__)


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


# ----------------------------------------------------------------------------------------------------------
# Chamfer through k-d trees
# ----------------------------------------------------------------------------------------------------------
class NNChamfer:
    """Bidirectional squared Chamfer (Eq. 10) between moving points A and a fixed target B.

    The tree over B is built once; the tree over A is rebuilt every call (A is the deformed template, a few
    thousand points). Only the nearest-neighbour *indices* come from the trees; the distances are computed in
    torch from the gathered points, so gradients reach A. ``trim`` drops that fraction of the largest
    B->A distances (robust to clutter; 0 = the paper's plain Chamfer).
    """

    def __init__(self, target: np.ndarray, trim: float = 0.0):
        self.target_np = np.asarray(target, np.float64)
        self.target = torch.as_tensor(self.target_np, dtype=torch.float32)
        self.tree = cKDTree(self.target_np)
        self.trim = float(trim)

    def __call__(self, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        a_np = a.detach().cpu().numpy().astype(np.float64)
        _, ia = self.tree.query(a_np, k=1, workers=1)
        d_ab = ((a - self.target[ia]) ** 2).sum(-1)
        _, ib = cKDTree(a_np).query(self.target_np, k=1, workers=1)
        d_ba = ((self.target - a[ib]) ** 2).sum(-1)
        if self.trim > 0:
            keep = max(1, int(round(len(d_ba) * (1 - self.trim))))
            d_ba = torch.topk(d_ba, keep, largest=False).values
        return d_ab.mean(), d_ba.mean()


# ----------------------------------------------------------------------------------------------------------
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
    """

    def __init__(self, model, cfg, template: dict, *, dense_template: np.ndarray | None = None,
                 checkpoint_id: str = "", cache_dir: Path | None = None):
        from .nets import set_test_time_dropout

        self.model = model.eval()
        # the config decides, not how the model was built: a Matcher override reaches an already loaded model
        set_test_time_dropout(self.model, bool(getattr(cfg.model, "test_time_dropout", False)))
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
        self._deadline: float | None = None
        self._memory: dict[str, FitResult] = {}  # fits of this process, by cache key (N shapes cost N fits)
        self.cache_dir = Path(cache_dir) if cache_dir else None
        with torch.no_grad():
            self.train_latents = self.model.latents.weight.detach().clone()

    # -- helpers -------------------------------------------------------------------------------------------
    def _chamfer_points(self, rng: np.random.Generator) -> torch.Tensor:
        n = min(self.cfg.infer.n_points, len(self.t_surface))
        return self.t_surface[rng.choice(len(self.t_surface), n, replace=False)]

    def _deform(self, z: torch.Tensor, pts: torch.Tensor) -> torch.Tensor:
        return self.model.deform(z[None], pts[None])[0]

    def _past_deadline(self) -> bool:
        return self._deadline is not None and time.perf_counter() > self._deadline

    @torch.no_grad()
    def _retrieve(self, target_pts: np.ndarray, rotations: list[np.ndarray], rng,
                  n_best: int = 1) -> list[tuple[torch.Tensor, np.ndarray, float]]:
        """The ``n_best`` starts (latent, rotation, Chamfer), best first, each a different training latent at
        its best rotation, ranked by the symmetric Chamfer between its deformed template and the input.
        With ``init="mean"`` the only latent is the mean training latent (its best rotation)."""
        I = self.cfg.infer
        tpl = self.t_surface[rng.choice(len(self.t_surface), min(I.retrieval_points, len(self.t_surface)), replace=False)]
        sub = target_pts[rng.choice(len(target_pts), min(4 * len(tpl), len(target_pts)), replace=False)]
        cands = self.train_latents
        if I.init == "mean":
            cands = cands.mean(0, keepdim=True)
        chunk = 32
        sub_t = torch.as_tensor(sub, dtype=torch.float32)
        best_per_latent: dict[int, tuple[float, int]] = {}
        for i in range(0, len(cands), chunk):
            zc = cands[i:i + chunk]
            d = self.model.deform(zc, tpl[None].expand(len(zc), -1, -1))  # (C, P, 3)
            for r, R in enumerate(rotations):
                tgt = sub_t @ torch.as_tensor(R.T, dtype=torch.float32)  # (M, 3)
                d2 = torch.cdist(d, tgt[None].expand(len(zc), -1, -1)).pow(2)  # (C, P, M), chunked over C
                c = d2.min(dim=2).values.mean(1) + d2.min(dim=1).values.mean(1)  # symmetric Chamfer, (C,)
                for j, cj in enumerate(c.tolist()):
                    if cj < best_per_latent.get(i + j, (math.inf, 0))[0]:
                        best_per_latent[i + j] = (cj, r)
        ranked = sorted(best_per_latent.items(), key=lambda kv: kv[1][0])[:max(1, n_best)]
        return [(cands[j].clone(), rotations[r], c) for j, (c, r) in ranked]

    # -- stage 1 -------------------------------------------------------------------------------------------
    def _stage1(self, z: torch.Tensor, shape_n: Shape, samples: dict | None, rng) -> tuple[torch.Tensor, list]:
        from . import losses, sdr
        from .train import loss_weights

        I, L = self.cfg.infer, self.cfg.loss
        if I.stage1_steps <= 0 or not getattr(self.cfg.model, "use_sdfnet", True):
            return z, []
        w = loss_weights(L)
        z = z.clone().requires_grad_(True)
        opt = torch.optim.Adam([z], lr=I.stage1_lr)
        hist: list[float] = []
        pts = torch.as_tensor(np.asarray(shape_n.vertices, np.float32))
        use_sdr = samples is not None and I.use_sdr and w["sdr"] != 0
        if samples is not None:
            sp = torch.as_tensor(np.asarray(samples["surface_points"], np.float32))
            sn = torch.as_tensor(np.asarray(samples["surface_normals"], np.float32))
            vp = torch.as_tensor(np.asarray(samples["volume_points"], np.float32))
            vs = torch.as_tensor(np.asarray(samples["volume_sdf"], np.float32))
            knn = sdr.KnnIndex([vp]) if use_sdr else None
        stop = EarlyStop(z, I.patience, I.min_delta)
        n = I.n_points
        for it in range(I.stage1_steps):
            if self._past_deadline():
                break
            if samples is not None:
                a = torch.as_tensor(rng.integers(0, len(sp), n))
                b = torch.as_tensor(rng.integers(0, len(vp), n))
                x = torch.cat([sp[a], vp[b]])
                gt = torch.cat([torch.zeros(n), vs[b]])
                on = torch.cat([torch.ones(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool)])
                nrm = torch.cat([sn[a], torch.zeros(n, 3)])
            else:  # point cloud: sdf 0 on its points, random points for eikonal / off-surface
                a = torch.as_tensor(rng.integers(0, len(pts), n))
                x = torch.cat([pts[a], torch.rand(n, 3) * 2 - 1])
                gt = torch.cat([torch.zeros(n), torch.full((n,), float("nan"))])
                on = torch.cat([torch.ones(n, dtype=torch.bool), torch.zeros(n, dtype=torch.bool)])
                nrm = None
            x = x[None].clone().requires_grad_(True)
            f = self.model.sdf(z[None], x)
            g = losses.spatial_gradient(f, x)
            terms = losses.sdf_terms(f, g, gt[None], on[None], None if nrm is None else nrm[None],
                                     offsurface_c=L.offsurface_c)
            total = sum(w[k] * v for k, v in terms.items() if w[k] != 0)
            if use_sdr:
                e = torch.as_tensor(rng.integers(0, len(self.t_volume), n))
                t = self.t_volume[e][None]
                deformed = self.model.deform(z[None], t)
                nb = knn.query(deformed, k=L.sdr_k)[0]  # (N, k)
                sig_hat, _ = sdr.rbf_interpolate(deformed, vp[nb][None], vs[nb][None],
                                                 kind=L.sdr_kernel, eps0=L.sdr_eps0)
                total = total + w["sdr"] * sdr.sdr_loss(self.t_volume_sdf[e][None], sig_hat, eta=L.sdr_eta)
            total = total + I.latent_weight * losses.latent_loss(z[None])
            opt.zero_grad()
            total.backward()
            opt.step()
            v = float(total.detach())
            hist.append(v)
            if stop.update(v, z):
                break
        return stop.best_z, hist

    # -- stage 2 -------------------------------------------------------------------------------------------
    def _stage2(self, z: torch.Tensor, target_pts: np.ndarray, rng) -> tuple[torch.Tensor, list]:
        from .losses import latent_loss

        I = self.cfg.infer
        if I.stage2_steps <= 0:
            return z, []
        z = z.clone().requires_grad_(True)
        opt = torch.optim.Adam([z], lr=I.stage2_lr)
        sub = target_pts
        if len(sub) > I.max_target_points:
            sub = sub[rng.choice(len(sub), I.max_target_points, replace=False)]
        ch = NNChamfer(sub, trim=I.chamfer_trim)
        tpl = self._chamfer_points(rng)
        hist: list[float] = []
        stop = EarlyStop(z, I.patience, I.min_delta)
        for it in range(I.stage2_steps):
            if self._past_deadline():
                break
            d = self._deform(z, tpl)
            a, b = ch(d)
            total = a + b + I.latent_weight * latent_loss(z[None])
            opt.zero_grad()
            total.backward()
            opt.step()
            v = float(a.detach() + b.detach())
            hist.append(v)
            if stop.update(v, z):
                break
        return stop.best_z, hist

    # -- public --------------------------------------------------------------------------------------------
    def cache_key(self, shape: Shape, seed: int = 0) -> str:
        """Key of a fit: geometry, checkpoint, inference config, dense template and the fit's seed."""
        from .config import to_dict

        h = hashlib.sha256()
        h.update(_hash_arrays(shape.vertices, shape.faces).encode())
        h.update(f"seed={int(seed)}".encode())
        h.update(self.checkpoint_id.encode())
        h.update(json.dumps(to_dict(self.cfg)["infer"], sort_keys=True).encode())
        if self.cfg.model.test_time_dropout:  # only then, so that keys of fits without it stay as they were
            h.update(b"test_time_dropout")
        h.update(_hash_arrays(self.dense.numpy()).encode())
        return h.hexdigest()[:24]

    def fit(self, shape: Shape, *, seed: int = 0, use_cache: bool = True) -> FitResult:
        """Fit one shape (mesh or cloud, original frame). See the module docstring for the stages."""
        if len(shape.vertices) < 10:
            raise InputError(f"{shape.name or 'input'}: too few points to fit ({len(shape.vertices)})")
        key = self.cache_key(shape, seed)
        if use_cache and key in self._memory:  # a shape met again in another pair of the same run
            return self._memory[key]
        if use_cache and self.cache_dir is not None:
            hit = self._load_cached(key, shape)
            if hit is not None:
                self._memory[key] = hit
                return hit
        I = self.cfg.infer
        rng = np.random.default_rng(seed)
        torch.manual_seed(seed)
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        vn, norm = normalise(np.asarray(shape.vertices, np.float64))
        rotations = yaw_grid(I.n_rotations, I.rotation_flip) if I.rotation_search else [np.eye(3)]
        self._deadline = t0 + I.time_budget_s if I.time_budget_s else None
        n_starts = 1 if I.init == "mean" else I.n_restarts
        starts = self._retrieve(vn, rotations, rng, n_best=n_starts)
        timings["init"] = time.perf_counter() - t0
        timings["stage1"] = timings["stage2"] = 0.0
        best = None
        for k, (z0, R, _) in enumerate(starts):
            if k > 0 and self._past_deadline():
                break
            vr = vn @ R.T
            t1 = time.perf_counter()
            samples = None
            if shape.is_mesh and I.use_sdr:
                samples = self._mesh_samples(vr, shape.faces, seed)
            shape_r = Shape(vertices=vr, faces=shape.faces, normals=None, name=shape.name)
            z1, h1 = self._stage1(z0, shape_r, samples, rng)
            timings["stage1"] += time.perf_counter() - t1
            t2 = time.perf_counter()
            z2, h2 = self._stage2(z1, vr, rng)
            timings["stage2"] += time.perf_counter() - t2
            score = self._final_chamfer(z2, vr, rng)
            if best is None or score < best[0]:
                best = (score, z2, R, h1, h2, k)
        score, z2, R, h1, h2, k_best = best
        self._deadline = None
        with torch.no_grad():
            dense = self._deform(z2, self.dense).numpy().astype(np.float64)
        res = FitResult(latent=z2, rotation=R, normalisation=norm,
                        template_deformed=norm.invert(dense @ R),
                        history={"stage1": h1, "stage2": h2}, timings=timings, score=float(score), start=int(k_best),
                        n_starts=len(starts))
        if self.cache_dir is not None:
            self._save_cached(key, res)
        self._memory[key] = res
        return res

    @torch.no_grad()
    def _final_chamfer(self, z: torch.Tensor, target_pts: np.ndarray, rng) -> float:
        """Symmetric Chamfer of the fitted template to the input (how restarts are compared)."""
        I = self.cfg.infer
        sub = target_pts
        if len(sub) > I.max_target_points:
            sub = sub[rng.choice(len(sub), I.max_target_points, replace=False)]
        a, b = NNChamfer(sub, trim=I.chamfer_trim)(self._deform(z, self._chamfer_points(rng)))
        return float(a + b)

    def fit_many(self, shapes: list[Shape], *, seed: int = 0, progress: bool = True) -> list[FitResult]:
        """Fit N shapes once each (N fits, not N^2, for all pairs among them)."""
        from tqdm.auto import tqdm

        return [self.fit(s, seed=seed) for s in tqdm(shapes, desc="fit", disable=not progress, unit="shape")]

    def _mesh_samples(self, v: np.ndarray, f: np.ndarray, seed: int) -> dict:
        from .data.sampling import preprocess_mesh

        I = self.cfg.infer
        return preprocess_mesh(v, f, n_surface=I.n_points * 2, n_volume=I.n_points * 8, seed=seed, normalise=False)

    # -- cache ---------------------------------------------------------------------------------------------
    def _cache_path(self, key: str) -> Path:
        return self.cache_dir / f"fit-{key}.npz"

    def _save_cached(self, key: str, res: FitResult) -> None:
        from .data.cache import atomic_save_npz

        self.cache_dir.mkdir(parents=True, exist_ok=True)
        atomic_save_npz(self._cache_path(key), key=np.array(key), latent=res.latent.numpy(), rotation=res.rotation,
                        centre=res.normalisation.centre, scale=np.array(res.normalisation.scale),
                        template_deformed=res.template_deformed,
                        history=np.array(json.dumps(res.history)), timings=np.array(json.dumps(res.timings)),
                        score=np.array(res.score), start=np.array(res.start), n_starts=np.array(res.n_starts))

    def _load_cached(self, key: str, shape: Shape) -> FitResult | None:
        p = self._cache_path(key)
        if not p.exists():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                if str(z["key"]) != key:
                    raise ValueError("stale key")
                res = FitResult(latent=torch.as_tensor(z["latent"]), rotation=z["rotation"],
                                normalisation=Normalisation(centre=z["centre"], scale=float(z["scale"])),
                                template_deformed=z["template_deformed"], history=json.loads(str(z["history"])),
                                timings={"cached": 0.0}, score=float(z["score"]), start=int(z["start"]),
                                n_starts=int(z["n_starts"]))
            return res
        except Exception as exc:  # corrupt or stale: refit
            log.warning("fit cache %s unreadable (%s): refitting", p.name, exc)
            p.unlink(missing_ok=True)
            return None
