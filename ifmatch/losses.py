"""Loss terms of the training and test energies (Eq. 1, 5, 6, 7, 8, 10), unweighted, and their weighted sum.

Every function returns *unweighted* terms, averaged over points and shapes (the paper writes sums; means make
the weights independent of the point count). The weights live in the config and ``total_loss`` is the one
place where they are applied. L_SDR (Eq. 2-4) is in ``ifmatch.sdr``.

Term names used across the package (the keys ``total_loss`` expects):

``sdf_value``, ``sdf_offsurface``, ``sdf_normal``, ``sdf_eikonal`` (Eq. 7, grouped under the weight ``sdf``),
``surf`` (Eq. 1), ``sdr`` (Eq. 4), ``smooth`` (Eq. 5), ``vol`` (Eq. 6), ``latent`` (auto-decoder prior),
``chamfer`` (Eq. 10).
"""

from __future__ import annotations

from collections.abc import Mapping

import torch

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


def _auto_chunk(b: int, m: int, budget: int = 1 << 24) -> int:
    return max(1, budget // max(1, b * m))


def nearest_indices(a: torch.Tensor, b: torch.Tensor, chunk_size: int | None = None) -> torch.Tensor:
    """Index of the nearest ``b`` point of each ``a`` point, per shape, in chunks over ``a`` (no gradient).

    Parameters
    ----------
    a : (B, N, 3) float tensor
    b : (B, M, 3) float tensor
    chunk_size : int, optional
        ``a`` points per chunk (default: about 16M distances per chunk).

    Returns
    -------
    (B, N) int64 tensor
    """
    return _nearest_both(a, b, chunk_size, need_ba=False)[0]


def _nearest_both(a: torch.Tensor, b: torch.Tensor, chunk_size: int | None, need_ba: bool = True):
    if a.ndim != 3 or b.ndim != 3 or a.shape[-1] != 3 or b.shape[-1] != 3 or a.shape[0] != b.shape[0]:
        raise InputError(f"chamfer: expected (B, N, 3) and (B, M, 3), got {tuple(a.shape)}, {tuple(b.shape)}")
    if a.shape[1] == 0 or b.shape[1] == 0:
        raise InputError("chamfer: empty point set")
    B, N, _ = a.shape
    M = b.shape[1]
    c = chunk_size or _auto_chunk(B, M)
    with torch.no_grad():
        a_ = a.detach()
        b_ = b.detach()
        bb = b_.pow(2).sum(-1)  # (B, M)
        idx_ab = torch.empty(B, N, dtype=torch.long, device=a.device)
        best_ba = torch.full((B, M), float("inf"), dtype=a.dtype, device=a.device)
        idx_ba = torch.zeros(B, M, dtype=torch.long, device=a.device)
        for s in range(0, N, c):
            ac = a_[:, s:s + c]
            d2 = ac.pow(2).sum(-1)[..., None] + bb[:, None, :] - 2.0 * ac @ b_.transpose(1, 2)  # (B, c, M)
            idx_ab[:, s:s + c] = d2.argmin(-1)
            if need_ba:
                val, arg = d2.min(1)  # (B, M)
                better = val < best_ba
                best_ba = torch.where(better, val, best_ba)
                idx_ba = torch.where(better, arg + s, idx_ba)
    return idx_ab, idx_ba


def chamfer_terms(a: torch.Tensor, b: torch.Tensor, chunk_size: int | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Both halves of the bidirectional squared-distance Chamfer distance, Eq. 10 (means, not sums).

    Nearest neighbours are found without autograd in chunks of ``a`` (never a full ``N x M`` matrix unless it
    fits one chunk); the distances to the found neighbours are then recomputed with autograd, which gives
    the same gradient as differentiating the min.

    Parameters
    ----------
    a : (B, N, 3) float tensor
        E.g. the deformed template ``D(t) + t``.
    b : (B, M, 3) float tensor
        E.g. the input shape's points.
    chunk_size : int, optional
        ``a`` points per chunk.

    Returns
    -------
    a_to_b : () tensor, mean over ``a`` points and shapes of ``min_b |a - b|^2``
    b_to_a : () tensor, mean over ``b`` points and shapes of ``min_a |a - b|^2``
    """
    idx_ab, idx_ba = _nearest_both(a, b, chunk_size)
    nb = b.gather(1, idx_ab[..., None].expand(-1, -1, 3))
    na = a.gather(1, idx_ba[..., None].expand(-1, -1, 3))
    return (a - nb).pow(2).sum(-1).mean(), (b - na).pow(2).sum(-1).mean()


def chamfer_distance(a: torch.Tensor, b: torch.Tensor, chunk_size: int | None = None) -> torch.Tensor:
    """Eq. 10: ``a_to_b + b_to_a`` of ``chamfer_terms``. Returns a () tensor."""
    ab, ba = chamfer_terms(a, b, chunk_size)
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
