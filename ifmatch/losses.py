"""Loss terms of the training and test energies (Eq. 1, 5, 6, 7, 10), unweighted, and their weighted sums
(Eq. 8 ``total_loss``, Eq. 9 ``map_energy``).

Every function returns *unweighted* terms, averaged over points and shapes (the paper writes sums; means make
the weights independent of the point count). The weights live in the config (``loss_weights``) and
``total_loss`` is the one place where they are applied. L_SDR (Eq. 2-4) is in ``ifmatch.sdr``.

Where each equation runs: ``sdf_batch`` draws the points of L_SDF (training, inference, notebook 02);
``sdf_terms`` (Eq. 7), ``surface_loss`` (Eq. 1), ``smoothness_loss`` (Eq. 5) and ``volume_loss`` (Eq. 6) are
summed by ``total_loss`` in every training step (Eq. 8); ``map_energy`` (Eq. 9) is stage 1 of inference;
``ChamferTarget`` (Eq. 10, k-d trees) is stage 2, the retrieval of starting latents and a fit's final score.

Term names used across the package (the keys ``total_loss`` expects):

``sdf_value``, ``sdf_offsurface``, ``sdf_normal``, ``sdf_eikonal`` (Eq. 7, grouped under the weight ``sdf``),
``surf`` (Eq. 1), ``sdr`` (Eq. 4), ``sdr_surface`` (upstream's SDR on template surface points), ``smooth``
(Eq. 5), ``vol`` (Eq. 6), ``latent`` (auto-decoder prior), ``chamfer`` (Eq. 10).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from scipy.spatial import cKDTree

from .errors import InputError

SDF_TERMS = ("sdf_value", "sdf_offsurface", "sdf_normal", "sdf_eikonal")
"""Inner terms of L_SDF (Eq. 7); their weights are multiplied by the group weight ``sdf`` (Lambda_1)."""

VOLUME_FORMS = ("deformation", "displacement")


def _masked_mean(v: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of ``v`` over ``mask`` (pooled over shapes); exactly 0 (still in the graph) if the mask is empty."""
    v = torch.where(mask, v, torch.zeros_like(v))  # where, not multiply: NaN outside the mask must not leak
    return v.sum() / mask.sum().clamp(min=1)


def spatial_gradient(y: torch.Tensor, x: torch.Tensor, create_graph: bool = True) -> torch.Tensor:
    """Gradient of a scalar field w.r.t. its input points, by autograd.

    Parameters
    ----------
    y : (B, N) float tensor
        Field values, ``y[b, n] = f(x[b, n])`` (each value depends only on its own point).
    x : (B, N, 3) float tensor, requires grad
        The points ``y`` was computed from.
    create_graph : bool
        Keep the graph of the gradient (needed when a loss on the gradient is back-propagated).

    Returns
    -------
    (B, N, 3) float tensor, ``grad[b, n] = d y[b, n] / d x[b, n]``; zeros if ``y`` does not depend on ``x``.
    """
    if not x.requires_grad:
        raise InputError("spatial_gradient: x must require grad (call x.requires_grad_() before the forward)")
    if y.shape != x.shape[:-1]:
        raise InputError(f"spatial_gradient: y {tuple(y.shape)} must match x {tuple(x.shape)} without its last dim")
    (g,) = torch.autograd.grad(y, x, grad_outputs=torch.ones_like(y), create_graph=create_graph,
                               retain_graph=True, allow_unused=True)
    return torch.zeros_like(x) if g is None else g


def sdf_terms(pred: torch.Tensor, grad: torch.Tensor, gt_sdf: torch.Tensor, on_surface: torch.Tensor,
              normals: torch.Tensor | None, *, offsurface_c: float = 100.0,
              normal_form: str = "cosine") -> dict[str, torch.Tensor]:
    """The four terms of L_SDF, Eq. 7 (unweighted means).

    Parameters
    ----------
    pred : (B, N) float tensor
        SDFNet output ``f(x)``.
    grad : (B, N, 3) float tensor
        ``grad_x f(x)`` (``spatial_gradient(pred, x)``).
    gt_sdf : (B, N) float tensor
        Known signed distance ``sigma_x``; NaN marks points whose SDF is unknown (they get only the eikonal
        and, if off-surface, the psi term). On-surface points have ``sigma = 0``.
    on_surface : (B, N) bool tensor
        True for surface samples ``x in dS``.
    normals : (B, N, 3) float tensor or None
        Unit surface normals (used on surface points only). None (point clouds, no reliable normals):
        ``sdf_normal`` is an exact zero.
    offsurface_c : float
        ``C`` of ``psi(f) = exp(-C |f|)`` (SIREN / upstream: 100).
    normal_form : {"cosine", "inner"}
        ``"inner"``: the paper's ``1 - <grad f, n>``. ``"cosine"`` (default, SIREN's form):
        ``1 - <grad f, n> / |grad f|``. The inner-product form is unbounded below when the normal weight
        exceeds the eikonal weight (upstream: 100 vs 50): stretching ``grad f`` along ``n`` lowers the sum.

    Returns
    -------
    dict of () tensors
        ``sdf_value``: mean ``|f - sigma|`` over points with known SDF;
        ``sdf_offsurface``: mean ``exp(-C |f|)`` over off-surface points;
        ``sdf_normal``: mean ``1 - <grad f, n>`` (or cosine form) over surface points;
        ``sdf_eikonal``: mean ``| |grad f| - 1 |`` over all points.
    """
    if pred.ndim != 2 or grad.shape != (*pred.shape, 3):
        raise InputError(f"sdf_terms: pred must be (B, N) and grad (B, N, 3), got {tuple(pred.shape)}, "
                         f"{tuple(grad.shape)}")
    if gt_sdf.shape != pred.shape or on_surface.shape != pred.shape:
        raise InputError(f"sdf_terms: gt_sdf {tuple(gt_sdf.shape)} and on_surface {tuple(on_surface.shape)} "
                         f"must match pred {tuple(pred.shape)}")
    if on_surface.dtype != torch.bool:
        raise InputError("sdf_terms: on_surface must be a bool tensor")
    if normal_form not in ("cosine", "inner"):
        raise InputError(f"sdf_terms: unknown normal_form {normal_form!r}")
    known = torch.isfinite(gt_sdf)
    safe_gt = torch.where(known, gt_sdf, torch.zeros_like(gt_sdf))
    value = _masked_mean((pred - safe_gt).abs(), known)
    offsurface = _masked_mean(torch.exp(-offsurface_c * pred.abs()), ~on_surface)
    gnorm = torch.linalg.vector_norm(grad, dim=-1)
    eikonal = (gnorm - 1.0).abs().mean()
    if normals is None:
        normal = pred.new_zeros(())
    else:
        if normals.shape != grad.shape:
            raise InputError(f"sdf_terms: normals {tuple(normals.shape)} must match grad {tuple(grad.shape)}")
        inner = (grad * normals).sum(-1)
        if normal_form == "cosine":
            inner = inner / gnorm.clamp(min=1e-8)
        normal = _masked_mean(1.0 - inner, on_surface)
    return {"sdf_value": value, "sdf_offsurface": offsurface, "sdf_normal": normal, "sdf_eikonal": eikonal}


def sdf_batch(rng: np.random.Generator, surface_points: torch.Tensor, n_surface: int, *,
              surface_normals: torch.Tensor | None = None, volume_points: torch.Tensor | None = None,
              volume_sdf: torch.Tensor | None = None, n_volume: int = 0, n_uniform: int = 0,
              generator: torch.Generator | None = None) -> dict[str, torch.Tensor | None]:
    """The points of one shape at which L_SDF (Eq. 7) is evaluated in one step, with their ground truth.

    The one SDF mini-batch builder: training (each shape of a batch), inference (stage 1 on a mesh or a point
    cloud) and notebook 02 draw their points here. Surface samples come first (SDF 0, their normals), then
    volume samples (known SDF), then uniform points in ``[-1, 1]^3`` (unknown SDF, NaN: they get only the
    eikonal and off-surface terms; a point cloud has no signed distance).

    Parameters
    ----------
    rng : numpy Generator
        Draws the sample indices (with replacement): ``n_surface`` surface indices, then ``n_volume`` volume
        indices.
    surface_points : (Ns, 3) float tensor
        Points on the surface (a mesh's surface samples, or a cloud's points).
    n_surface : int
    surface_normals : (Ns, 3) float tensor, optional
        Their unit normals; None (a cloud): the batch has no normals (``sdf_normal`` is then an exact zero).
    volume_points : (Nv, 3) float tensor, optional; volume_sdf : (Nv,) float tensor, optional
        Volume samples and their signed distances (both or neither; needed when ``n_volume > 0``).
    n_volume : int
    n_uniform : int
        Uniform points drawn with torch (``generator``, default torch's global generator).

    Returns
    -------
    dict
        ``sdf_x`` (N, 3), ``sdf_gt`` (N,) (NaN where unknown), ``sdf_on`` (N,) bool, ``sdf_normals`` (N, 3)
        (zeros off the surface) or None, with ``N = n_surface + n_volume + n_uniform``.
    """
    if n_volume and (volume_points is None or volume_sdf is None):
        raise InputError("sdf_batch: n_volume > 0 needs volume_points and volume_sdf")
    a = torch.as_tensor(rng.integers(0, len(surface_points), size=n_surface))
    xs, gts = [surface_points[a]], [torch.zeros(n_surface)]
    nrm = None if surface_normals is None else [surface_normals[a]]
    if n_volume:
        b = torch.as_tensor(rng.integers(0, len(volume_points), size=n_volume))
        xs.append(volume_points[b])
        gts.append(volume_sdf[b])
    if n_uniform:
        xs.append(torch.rand(n_uniform, 3, generator=generator) * 2 - 1)
        gts.append(torch.full((n_uniform,), float("nan")))
    n_off = n_volume + n_uniform
    if nrm is not None:
        nrm = torch.cat([*nrm, torch.zeros(n_off, 3)])
    return {"sdf_x": torch.cat(xs), "sdf_gt": torch.cat(gts),
            "sdf_on": torch.cat([torch.ones(n_surface, dtype=torch.bool), torch.zeros(n_off, dtype=torch.bool)]),
            "sdf_normals": nrm}


def surface_loss(pred: torch.Tensor, target: torch.Tensor, squared: bool = False) -> torch.Tensor:
    """L_surf, Eq. 1: mean distance between deformed template surface points and their ground-truth images.

    Parameters
    ----------
    pred : (B, N, 3) float tensor
        ``t_i + D(t_i)`` for template surface samples ``t_i``.
    target : (B, N, 3) float tensor
        Their corresponding points ``x_i`` on the training shape.
    squared : bool
        False: mean L2 distance (paper). True: mean squared distance (public code).

    Returns
    -------
    () float tensor
    """
    if pred.shape != target.shape or pred.shape[-1] != 3:
        raise InputError(f"surface_loss: shapes {tuple(pred.shape)} and {tuple(target.shape)} must be equal (.., 3)")
    diff = pred - target
    if squared:
        return diff.pow(2).sum(-1).mean()
    return torch.linalg.vector_norm(diff, dim=-1).mean()


def jacobian(y: torch.Tensor, x: torch.Tensor, create_graph: bool = True) -> torch.Tensor:
    """Point-wise Jacobian of a 3-vector field by three autograd passes.

    Parameters
    ----------
    y : (B, N, 3) float tensor
        Field values, ``y[b, n] = F(x[b, n])``; each output must depend only on its own point (true for
        coordinate MLPs), which is what lets one backward pass per output component give all points at once.
    x : (B, N, 3) float tensor, requires grad
    create_graph : bool
        Keep the graph (needed to train through L_smooth / L_vol).

    Returns
    -------
    (B, N, 3, 3) float tensor, ``J[b, n, i, j] = d y_i / d x_j`` at ``x[b, n]``.
    """
    if not x.requires_grad:
        raise InputError("jacobian: x must require grad (call x.requires_grad_() before the forward)")
    if y.shape != x.shape or y.shape[-1] != 3:
        raise InputError(f"jacobian: y {tuple(y.shape)} and x {tuple(x.shape)} must both be (B, N, 3)")
    ones = torch.ones_like(y[..., 0])
    rows = []
    for i in range(3):
        (g,) = torch.autograd.grad(y[..., i], x, grad_outputs=ones, create_graph=create_graph,
                                   retain_graph=True, allow_unused=True)
        rows.append(torch.zeros_like(x) if g is None else g)
    return torch.stack(rows, dim=-2)


def det3(m: torch.Tensor) -> torch.Tensor:
    """Determinant of (..., 3, 3) matrices by cofactor expansion (a polynomial: smooth gradients even at
    singular matrices, where ``torch.linalg.det``'s backward is fragile)."""
    return (m[..., 0, 0] * (m[..., 1, 1] * m[..., 2, 2] - m[..., 1, 2] * m[..., 2, 1])
            - m[..., 0, 1] * (m[..., 1, 0] * m[..., 2, 2] - m[..., 1, 2] * m[..., 2, 0])
            + m[..., 0, 2] * (m[..., 1, 0] * m[..., 2, 1] - m[..., 1, 1] * m[..., 2, 0]))


def smoothness_loss(j_disp: torch.Tensor) -> torch.Tensor:
    """L_smooth, Eq. 5: mean Frobenius norm of the displacement's Jacobian ``grad D(t)``.

    Parameters
    ----------
    j_disp : (B, N, 3, 3) float tensor
        ``jacobian(D(t), t)``.

    Returns
    -------
    () float tensor (zero for a translation).
    """
    if j_disp.shape[-2:] != (3, 3):
        raise InputError(f"smoothness_loss: expected (..., 3, 3), got {tuple(j_disp.shape)}")
    return torch.linalg.matrix_norm(j_disp, ord="fro").mean()


def volume_loss(j_disp: torch.Tensor, form: str = "deformation") -> torch.Tensor:
    """L_vol, Eq. 6: mean ``|det(J) - 1|``.

    Parameters
    ----------
    j_disp : (B, N, 3, 3) float tensor
        Jacobian of the displacement ``D`` (``jacobian(D(t), t)``).
    form : {"deformation", "displacement"}
        ``"deformation"`` (default, the paper's intent): ``J = I + grad D``, the Jacobian of the deformation
        ``t -> t + D(t)``; zero for rigid motions. ``"displacement"`` (public code): ``J = grad D`` itself,
        which is zero only when ``D`` is itself volume preserving (and is 1 for D = 0).

    Returns
    -------
    () float tensor
    """
    if j_disp.shape[-2:] != (3, 3):
        raise InputError(f"volume_loss: expected (..., 3, 3), got {tuple(j_disp.shape)}")
    if form == "deformation":
        m = j_disp + torch.eye(3, dtype=j_disp.dtype, device=j_disp.device)
    elif form == "displacement":
        m = j_disp
    else:
        raise InputError(f"volume_loss: unknown form {form!r}; expected one of {VOLUME_FORMS}")
    return (det3(m) - 1.0).abs().mean()


def field_change_penalty(disp: torch.Tensor, j_disp: torch.Tensor, disp0: torch.Tensor, j_disp0: torch.Tensor,
                         disp_weight: float = 100.0) -> torch.Tensor:
    """How far a refined deformation field moved from a reference field (ours, not the paper's).

    ``mean ||grad D - grad D0||_F^2 + disp_weight * mean ||D - D0||^2`` over template points: the penalty of the
    field refinement (``infer.refine_steps``), which lets the predicted DeFieldNet weights move to fit an input
    better while keeping the field close to the one its latent predicted; the Jacobian part resists local
    stretching and shearing (the tangential sliding a Chamfer term cannot see), the displacement part drift.

    Parameters
    ----------
    disp, disp0 : (B, N, 3) float tensors
        The refined and the reference displacement ``D(t)`` at the same template points.
    j_disp, j_disp0 : (B, N, 3, 3) float tensors
        Their Jacobians (``model.displacement_jacobian_with``).
    disp_weight : float
        Weight of the displacement part (the Jacobian part has weight 1).

    Returns
    -------
    () float tensor, zero when the fields agree.
    """
    if disp.shape != disp0.shape or j_disp.shape != j_disp0.shape or j_disp.shape[-2:] != (3, 3) \
            or disp.shape[-1] != 3 or disp.shape[:-1] != j_disp.shape[:-2]:
        raise InputError(f"field_change_penalty: shapes {tuple(disp.shape)}, {tuple(j_disp.shape)}, "
                         f"{tuple(disp0.shape)}, {tuple(j_disp0.shape)} do not match (B, N, 3) / (B, N, 3, 3)")
    return (j_disp - j_disp0).pow(2).sum((-1, -2)).mean() + disp_weight * (disp - disp0).pow(2).sum(-1).mean()


def latent_loss(z: torch.Tensor) -> torch.Tensor:
    """Latent prior: mean over shapes of ``|z|^2`` (DeepSDF's zero-mean Gaussian prior on the codes).

    Parameters
    ----------
    z : (B, L) float tensor

    Returns
    -------
    () float tensor. Upstream's ``mean(z**2)`` over elements equals this divided by ``L``, so its weight 1e6
    corresponds to 1e6 / L here.
    """
    if z.ndim != 2:
        raise InputError(f"latent_loss: z must be (B, L), got {tuple(z.shape)}")
    return z.pow(2).sum(-1).mean()


class ChamferTarget:
    """A fixed point set ``B`` and its k-d tree, for the Chamfer distance (Eq. 10) of moving sets ``A``.

    The one Chamfer of the package: the stage-2 refinement, the retrieval of starting latents and the final
    score of a fit all call it. The tree over ``B`` is built once; the tree over ``A`` (a few thousand
    deformed template points) is rebuilt every call. Only the nearest-neighbour *indices* come from the
    trees; the distances are computed in torch from the gathered points, so gradients reach ``A`` (the same
    gradient as differentiating the min).

    Parameters
    ----------
    points : (M, 3) array or tensor
        ``B``, e.g. the input shape's points (data: detached, kept as float64 for the trees).
    trim : float in [0, 1)
        Fraction of the largest ``B -> A`` distances left out of ``b_to_a`` (robust to clutter; 0 = Eq. 10).
    """

    def __init__(self, points: np.ndarray | torch.Tensor, trim: float = 0.0):
        p = points.detach().cpu().numpy() if isinstance(points, torch.Tensor) else np.asarray(points)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise InputError(f"chamfer: target points must be a non-empty (M, 3) array, got {p.shape}")
        if not 0.0 <= float(trim) < 1.0:
            raise InputError(f"chamfer: trim must be in [0, 1), got {trim}")
        self.points_np = p.astype(np.float64)
        self.points = torch.as_tensor(self.points_np, dtype=torch.float32)
        self.tree = cKDTree(self.points_np)
        self.trim = float(trim)
        self._cast: dict = {}

    def _points_like(self, a: torch.Tensor) -> torch.Tensor:
        """The target in ``a``'s dtype and device (float32 tensors are kept; others cast from float64)."""
        key = (a.dtype, a.device)
        if key not in self._cast:
            src = self.points if a.dtype == torch.float32 else torch.as_tensor(self.points_np)
            self._cast[key] = src.to(device=a.device, dtype=a.dtype)
        return self._cast[key]

    def _n_kept(self) -> int:
        return max(1, int(round(len(self.points_np) * (1 - self.trim))))

    def __call__(self, a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Both halves of the squared-distance Chamfer between ``a`` and the target (means, not sums).

        Parameters
        ----------
        a : (N, 3) float tensor
            E.g. the deformed template ``t + D(t)``; gradients flow to it.

        Returns
        -------
        a_to_b : () tensor, mean over ``a`` of ``min_b |a - b|^2``
        b_to_a : () tensor, mean over the (kept) target points of ``min_a |a - b|^2``
        """
        if a.ndim != 2 or a.shape[-1] != 3 or len(a) == 0:
            raise InputError(f"chamfer: moving points must be a non-empty (N, 3) tensor, got {tuple(a.shape)}")
        a_np = a.detach().cpu().numpy().astype(np.float64)
        b = self._points_like(a)
        _, ia = self.tree.query(a_np, k=1, workers=1)
        d_ab = ((a - b[torch.as_tensor(ia, device=a.device)]) ** 2).sum(-1)
        _, ib = cKDTree(a_np).query(self.points_np, k=1, workers=1)
        d_ba = ((b - a[torch.as_tensor(ib, device=a.device)]) ** 2).sum(-1)
        if self.trim > 0:
            d_ba = torch.topk(d_ba, self._n_kept(), largest=False).values
        return d_ab.mean(), d_ba.mean()

    def score(self, a: np.ndarray) -> float:
        """``a_to_b + b_to_a`` without autograd, from the trees' float64 distances (for ranking fits).

        Parameters
        ----------
        a : (N, 3) float array
        """
        a = np.asarray(a, np.float64)
        d_ab, _ = self.tree.query(a, k=1, workers=1)
        d_ba, _ = cKDTree(a).query(self.points_np, k=1, workers=1)
        d_ba = d_ba ** 2
        if self.trim > 0:
            d_ba = np.sort(d_ba)[: self._n_kept()]
        return float((d_ab ** 2).mean() + d_ba.mean())


def chamfer_terms(a: torch.Tensor, b: torch.Tensor | np.ndarray, *, trim: float = 0.0
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Both halves of the bidirectional squared-distance Chamfer distance, Eq. 10 (means, not sums).

    ``ChamferTarget(b, trim)(a)`` for one shape; for a batch, the mean over shapes of each half (every row has
    the same point counts, so that is the mean over all points and shapes).

    Parameters
    ----------
    a : (N, 3) or (B, N, 3) float tensor
        E.g. the deformed template ``D(t) + t``; gradients flow to it.
    b : (M, 3) or (B, M, 3) float tensor or array
        E.g. the input shape's points (data).
    trim : float
        See :class:`ChamferTarget`.

    Returns
    -------
    a_to_b : () tensor, mean over ``a`` points (and shapes) of ``min_b |a - b|^2``
    b_to_a : () tensor, mean over ``b`` points (and shapes) of ``min_a |a - b|^2``
    """
    if a.ndim == 2:
        return ChamferTarget(b, trim)(a)
    if a.ndim != 3 or len(b) != len(a) or np.ndim(b) != 3:
        raise InputError(f"chamfer: expected (B, N, 3) and (B, M, 3), got {tuple(a.shape)}, {tuple(np.shape(b))}")
    halves = [ChamferTarget(bi, trim)(ai) for ai, bi in zip(a, b)]
    return torch.stack([h[0] for h in halves]).mean(), torch.stack([h[1] for h in halves]).mean()


def chamfer_distance(a: torch.Tensor, b: torch.Tensor | np.ndarray, *, trim: float = 0.0) -> torch.Tensor:
    """Eq. 10: ``a_to_b + b_to_a`` of :func:`chamfer_terms`. Returns a () tensor."""
    ab, ba = chamfer_terms(a, b, trim=trim)
    return ab + ba


def total_loss(terms: Mapping[str, torch.Tensor], weights: Mapping[str, float]
               ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Weighted sum of named unweighted terms (Eq. 8 for training, Eq. 9 at test time).

    Parameters
    ----------
    terms : mapping name -> () tensor
    weights : mapping name -> float
        One weight per term. A key that is not a term but a *group* prefix (``"sdf"`` for ``"sdf_value"``,
        ...) multiplies the weights of every term named ``<group>_<...>``: ``sdf`` is Lambda_1 and
        ``sdf_value`` etc. are the inner weights of Eq. 7. A zero effective weight switches a term off (it is
        left out of the sum; this is how ablations are made).

    Returns
    -------
    total : () tensor
    weighted : dict name -> () tensor, ``weight * term`` for the terms that are switched on

    Raises
    ------
    KeyError
        A term has no weight, or a weight names neither a term nor a group of terms (names listed).
    InputError
        A weight is negative or not finite, or a term is not a scalar.
    """
    names = set(terms)
    groups = {k for k in weights if k not in names and any(t.startswith(k + "_") for t in names)}
    unknown = sorted(set(weights) - names - groups)
    missing = sorted(names - set(weights))
    if unknown or missing:
        raise KeyError(f"total_loss: weights for unknown terms {unknown}; terms without a weight {missing}")
    for k, w in weights.items():
        if not (float(w) >= 0.0 and float(w) < float("inf")):
            raise InputError(f"total_loss: weight {k!r} must be finite and >= 0, got {w}")
    weighted: dict[str, torch.Tensor] = {}
    total = None
    for name, term in terms.items():
        if term.ndim != 0:
            raise InputError(f"total_loss: term {name!r} must be a scalar, got shape {tuple(term.shape)}")
        w = float(weights[name])
        for g in groups:
            if name.startswith(g + "_"):
                w *= float(weights[g])
        if w == 0.0:
            continue
        weighted[name] = w * term
        total = weighted[name] if total is None else total + weighted[name]
    if total is None:
        ref = next(iter(terms.values()), None)
        total = torch.zeros(()) if ref is None else ref.new_zeros(())
    return total, weighted


def loss_weights(loss_cfg) -> dict[str, float]:
    """Weights of every named term of Eq. 8: Lambda_1 times SIREN's inner SDF weights, then Lambda_2..Lambda_5,
    upstream's extra SDR on template surface points and the latent prior.

    Parameters
    ----------
    loss_cfg : ``ifmatch.config.LossConfig``

    Returns
    -------
    dict name -> float, the keys :func:`total_loss` expects for a training step.
    """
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


MAP_TERMS = (*SDF_TERMS, "sdr", "latent")
"""Terms of the test-time MAP energy (Eq. 9 and the latent prior)."""


def map_energy(terms: Mapping[str, torch.Tensor], weights: Mapping[str, float], latent_weight: float = 0.0
               ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Eq. 9, the stage-1 energy of inference: ``Lambda_1 L_SDF + Lambda_3 L_SDR`` plus a latent prior.

    Parameters
    ----------
    terms : mapping name -> () tensor
        The four ``sdf_*`` terms of :func:`sdf_terms`, optionally ``sdr`` (inputs with a reliable signed
        distance) and ``latent`` (:func:`latent_loss` of the fitted latent); nothing else.
    weights : mapping name -> float
        The training weights (:func:`loss_weights`): Eq. 9 uses the same Lambda_1 (with SIREN's inner
        weights) and Lambda_3 as Eq. 8.
    latent_weight : float
        Weight of ``latent`` (``infer.latent_weight``; the paper has no prior term at test time: 0).

    Returns
    -------
    total, weighted : as :func:`total_loss` (zero-weight terms are left out).
    """
    extra = sorted(set(terms) - set(MAP_TERMS))
    if extra:
        raise InputError(f"map_energy: terms {extra} are not in Eq. 9 (allowed: {list(MAP_TERMS)})")
    return total_loss(terms, {k: (latent_weight if k == "latent" else weights[k]) for k in terms})
