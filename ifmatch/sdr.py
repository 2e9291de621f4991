"""Signed Distance Regularisation (SDR): RBF interpolation of a target's SDF samples and L_SDR.

Paper: Eq. 2 (kernel matrix), Eq. 3 (interpolated SDF), Eq. 4 (clamped SDR loss) and supplementary §1.

For each deformed template point ``x_hat`` we take its ``K`` nearest neighbours ``p_1..p_K`` among the
target's pre-computed SDF samples, build the ``K x K`` kernel matrix ``Phi_ij = phi(|p_i - p_j|)``, solve
``Phi w = Delta`` for the neighbours' SDF values ``Delta`` and evaluate ``sigma_hat = sum_k w_k phi(|x_hat - p_k|)``.

Design choices (see ``docs/method_notes.md``):

* Two kernels: the paper's shifted multiquadric ``sqrt(eps0 + r^2)`` (default) and the public code's linear
  ``phi(r) = r``.
* ``eps0`` is the *squared* shape parameter ``c^2``. Default ``DEFAULT_EPS0 = 1e-2`` (``c = 0.1``). Chosen by
  measurement for unit-sphere-normalised shapes with ~400k near-surface samples (DeepSDF-style two-scale
  Gaussian shell): there the 8 nearest samples lie within ~0.012 of a query (median nearest sample 0.005).
  On a radius-0.5 sphere sampled at that density (K = 8, queries within 0.1 of the surface):

  ====================  ===========  ========================  =========================
  kernel                mean |err|   gradient angle (median)    cond_1(Phi) median / max
  ====================  ===========  ========================  =========================
  linear                3.0e-3       10 deg                     5e1 / 9e2
  multiquadric 1e-4     1.4e-3       3.4 deg                    1e3 / 4e5
  multiquadric 1e-3     2.9e-4       0.7 deg                    5e4 / 4e7
  multiquadric 1e-2     3.7e-5       0.1 deg                    6e6 / 6e9
  multiquadric 1e-1     1.4e-5       0.1 deg                    6e8 / 2e12
  ====================  ===========  ========================  =========================

  (nearest-neighbour value: 2.9e-3). Larger ``eps0`` approaches the flat (polynomial) limit: no more accuracy
  on a thin cylinder (radius 0.03: 1.3e-4 for 1e-3 .. 1e-1), but worse conditioning. Hence 1e-2, i.e.
  ``c`` about ten neighbourhood radii. Solves run in float64 for that reason.
* The weights ``w`` depend only on centres and values, which are data: they are computed without autograd
  and gradients reach the query only through the final kernel evaluation ``phi(|x_hat - p_k|)``. Passing
  centres or values that require grad is refused rather than silently cut.
* Neighbour search: scipy cKDTree per shape (default). Measured on one thread of a shared 2-core machine,
  M = 100k targets, N = 8k queries, k = 8: tree build + query 0.10-0.14 s (query alone on a prebuilt
  ``KnnIndex`` 0.04-0.09 s) against 6.8-9.6 s for chunked ``torch.cdist`` + ``topk``; build trees once per
  target shape (``KnnIndex``) and reuse them.
* Micchelli's theorem (not the positivity argument of the supplementary) makes ``Phi`` non-singular for
  *distinct* centres for both kernels; duplicated or nearly coincident samples make it singular. Such
  systems are detected by their 1-norm condition number, counted, logged and solved by a truncated-spectrum
  pseudo-inverse (or replaced by the nearest centre's value); never silently.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree

from .errors import InputError

logger = logging.getLogger(__name__)

DEFAULT_EPS0 = 1e-2
"""Default squared multiquadric shape parameter (c = 0.1) for unit-sphere-normalised shapes."""

DEFAULT_MAX_COND = 1e12
"""1-norm condition number above which a float64 RBF system counts as ill-conditioned."""

KERNELS = ("multiquadric", "linear")

# sqrt'(0) is infinite; clamping r^2 keeps the linear kernel's gradient finite (zero) at a centre.
_R2_FLOOR = 1e-24


def rbf_kernel(r2: torch.Tensor, kind: str = "multiquadric", eps0: float = DEFAULT_EPS0) -> torch.Tensor:
    """Radial basis function of the squared distance (Eq. 2).

    Parameters
    ----------
    r2 : (...) float tensor
        Squared distances ``|p_i - p_j|^2``.
    kind : {"multiquadric", "linear"}
        ``"multiquadric"``: the paper's shifted multiquadric ``sqrt(eps0 + r^2)``.
        ``"linear"``: the public code's ``phi(r) = r`` (``eps0`` is ignored, as upstream).
    eps0 : float
        Squared shape parameter of the multiquadric, > 0.

    Returns
    -------
    (...) float tensor
        ``phi`` evaluated elementwise.
    """
    if kind == "multiquadric":
        if not eps0 > 0:
            raise InputError(f"multiquadric eps0 must be > 0, got {eps0}")
        return torch.sqrt(r2 + eps0)
    if kind == "linear":
        return torch.sqrt(torch.clamp(r2, min=_R2_FLOOR))
    raise InputError(f"unknown RBF kernel {kind!r}; expected one of {KERNELS}")


def clamp_sdf(x: torch.Tensor, eta: float) -> torch.Tensor:
    """``clamp(x, eta) = min(eta, max(-eta, x))`` of Eq. 4.

    Parameters
    ----------
    x : (...) float tensor
    eta : float, > 0

    Returns
    -------
    (...) float tensor
    """
    if not eta > 0:
        raise InputError(f"clamp eta must be > 0, got {eta}")
    return torch.clamp(x, min=-eta, max=eta)


def sdr_loss(sigma_template: torch.Tensor, sigma_hat: torch.Tensor, eta: float = 0.1) -> torch.Tensor:
    """L_SDR, Eq. 4: mean of ``|clamp(sigma_t, eta) - clamp(sigma_hat, eta)|``.

    The paper's L2 norm of a scalar difference is its absolute value; the paper's sum over template points is
    a mean here (over points and shapes), so the weight does not depend on the point count.

    Parameters
    ----------
    sigma_template : (B, N) float tensor
        SDF of the template samples ``t_i`` w.r.t. the template.
    sigma_hat : (B, N) float tensor
        Interpolated SDF of the deformed points ``t_i + D(t_i)`` w.r.t. the target (``interpolated_sdf``).
    eta : float
        Clamp threshold (paper: 0.1 for unit-sphere shapes).

    Returns
    -------
    () float tensor
    """
    if sigma_template.shape != sigma_hat.shape:
        raise InputError(f"sdr_loss: shapes differ {tuple(sigma_template.shape)} vs {tuple(sigma_hat.shape)}")
    return (clamp_sdf(sigma_template, eta) - clamp_sdf(sigma_hat, eta)).abs().mean()


def _check_points(name: str, x: torch.Tensor, ndim: int) -> None:
    if x.ndim != ndim or x.shape[-1] != 3:
        raise InputError(f"{name} must have {ndim} dims ending in 3, got shape {tuple(x.shape)}")


class KnnIndex:
    """k-d trees over each target shape's points, built once and queried many times.

    Parameters
    ----------
    points : (B, M, 3) tensor / array, or a sequence of (M_i, 3) tensors / arrays
        The target samples of each shape. Trees are built on detached float64 copies.

    Notes
    -----
    ``query(..., ids=...)`` picks which stored shape each batch row searches, so one index built over a whole
    data set serves every mini-batch. The returned indices refer to the rows of the points given here; the
    caller must gather from the same arrays.
    """

    def __init__(self, points: torch.Tensor | np.ndarray | Sequence[torch.Tensor | np.ndarray]):
        if isinstance(points, (torch.Tensor, np.ndarray)):
            if points.ndim != 3 or points.shape[-1] != 3:
                raise InputError(f"KnnIndex points must be (B, M, 3), got {tuple(points.shape)}")
            shapes = [points[b] for b in range(points.shape[0])]
        else:
            shapes = list(points)
        self.trees: list[cKDTree] = []
        for i, p in enumerate(shapes):
            a = p.detach().cpu().numpy() if isinstance(p, torch.Tensor) else np.asarray(p)
            if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] == 0:
                raise InputError(f"KnnIndex shape {i}: points must be a non-empty (M, 3) array, got {a.shape}")
            if not np.isfinite(a).all():
                raise InputError(f"KnnIndex shape {i}: non-finite points")
            self.trees.append(cKDTree(a.astype(np.float64)))

    def __len__(self) -> int:
        return len(self.trees)

    def sizes(self) -> list[int]:
        """Number of points of each stored shape."""
        return [t.n for t in self.trees]

    def query(self, queries: torch.Tensor, k: int = 8, ids: Sequence[int] | None = None,
              workers: int = 1) -> torch.Tensor:
        """Indices of the ``k`` nearest stored points of each query (no gradient).

        Parameters
        ----------
        queries : (B, N, 3) float tensor
        k : int
            Neighbours per query (must not exceed a shape's point count).
        ids : sequence of B ints, optional
            Stored shape searched by each batch row; default row ``b`` searches shape ``b``.
        workers : int
            cKDTree threads (1: keep to one thread next to torch).

        Returns
        -------
        (B, N, k) int64 tensor on ``queries.device``, sorted by increasing distance.
        """
        _check_points("queries", queries, 3)
        B = queries.shape[0]
        ids = list(range(B)) if ids is None else [int(i) for i in ids]
        if len(ids) != B:
            raise InputError(f"KnnIndex.query: {len(ids)} ids for a batch of {B}")
        q = queries.detach().to("cpu", torch.float64).numpy()
        out = np.empty((B, queries.shape[1], k), dtype=np.int64)
        for b, i in enumerate(ids):
            if not 0 <= i < len(self.trees):
                raise InputError(f"KnnIndex.query: shape id {i} out of range 0..{len(self.trees) - 1}")
            tree = self.trees[i]
            if k > tree.n:
                raise InputError(f"KnnIndex.query: k={k} exceeds the {tree.n} points of shape {i}")
            _, idx = tree.query(q[b], k=k, workers=workers)
            out[b] = idx.reshape(q.shape[1], k)
        return torch.from_numpy(out).to(queries.device)


def knn_indices(queries: torch.Tensor, points: torch.Tensor, k: int = 8, *, method: str = "kdtree",
                chunk_size: int = 1024) -> torch.Tensor:
    """Indices of the ``k`` nearest ``points`` of each query, per shape (not differentiable).

    Parameters
    ----------
    queries : (B, N, 3) float tensor
    points : (B, M, 3) float tensor
    k : int
    method : {"kdtree", "torch"}
        ``"kdtree"``: a scipy cKDTree per shape on detached float64 copies (default; much faster on CPU for
        large ``M``, see the module report). ``"torch"``: chunked ``torch.cdist`` + ``topk`` over query chunks
        of ``chunk_size`` (device-agnostic; memory ``B * chunk_size * M``).
    chunk_size : int
        Queries per chunk for ``method="torch"``.

    Returns
    -------
    (B, N, k) int64 tensor, neighbours sorted by increasing distance.
    """
    _check_points("queries", queries, 3)
    _check_points("points", points, 3)
    if queries.shape[0] != points.shape[0]:
        raise InputError(f"knn_indices: batch sizes differ ({queries.shape[0]} vs {points.shape[0]})")
    if not 1 <= k <= points.shape[1]:
        raise InputError(f"knn_indices: k={k} must be in 1..{points.shape[1]}")
    if method == "kdtree":
        return KnnIndex(points).query(queries, k=k)
    if method == "torch":
        q = queries.detach()
        p = points.detach()
        parts = []
        for s in range(0, q.shape[1], chunk_size):
            d2 = torch.cdist(q[:, s:s + chunk_size], p)
            parts.append(torch.topk(d2, k, dim=-1, largest=False, sorted=True).indices)
        return torch.cat(parts, dim=1)
    raise InputError(f"knn_indices: unknown method {method!r}; expected 'kdtree' or 'torch'")


def _pinv_solve(phi: torch.Tensor, values: torch.Tensor, max_cond: float) -> torch.Tensor:
    """Minimum-norm solve of symmetric systems with eigenvalues below max|lambda| / max_cond dropped.

    phi : (P, K, K) float64, values : (P, K) float64 -> (P, K) float64.
    """
    lam, vec = torch.linalg.eigh(phi)
    keep = lam.abs() > lam.abs().amax(dim=-1, keepdim=True) / max_cond
    inv_lam = torch.where(keep, 1.0 / torch.where(keep, lam, torch.ones_like(lam)), torch.zeros_like(lam))
    coef = (vec.transpose(-1, -2) @ values[..., None])[..., 0] * inv_lam
    return (vec @ coef[..., None])[..., 0]


def rbf_interpolate(query: torch.Tensor, centres: torch.Tensor, values: torch.Tensor, *,
                    kind: str = "multiquadric", eps0: float = DEFAULT_EPS0, ridge: float = 0.0,
                    max_cond: float = DEFAULT_MAX_COND, fallback: str = "pinv"
                    ) -> tuple[torch.Tensor, dict]:
    """Interpolated SDF at each query from its own K centres, Eq. 3: ``phi(x_hat) Phi^{-1} Delta``.

    Parameters
    ----------
    query : (B, N, 3) float tensor
        Points to evaluate at (deformed template points); gradients flow to it.
    centres : (B, N, K, 3) float tensor
        The K neighbours of each query (data: must not require grad).
    values : (B, N, K) float tensor
        Known SDF values at the centres (data: must not require grad).
    kind, eps0 : see ``rbf_kernel``.
    ridge : float
        Added to the diagonal of every ``Phi`` (0: exact interpolation; > 0: smoothing).
    max_cond : float
        Systems with 1-norm condition number above this (or singular / non-finite) are ill-conditioned.
    fallback : {"pinv", "nearest"}
        For ill-conditioned systems: ``"pinv"`` solves by the eigen-decomposition of ``Phi`` with eigenvalues
        below ``max|lambda| / max_cond`` dropped (minimum-norm least squares; still differentiable w.r.t. the
        query); ``"nearest"`` returns the value of the centre nearest to the query (no gradient there).

    Returns
    -------
    sigma_hat : (B, N) tensor, dtype of ``query``
    info : dict
        ``n_ill_conditioned`` (int), ``n_systems`` (int), ``ill_conditioned`` ((B, N) bool tensor),
        ``max_cond`` (float, largest finite condition number among the well-conditioned systems).
        A non-zero count is also logged as a warning on this module's logger.
    """
    _check_points("query", query, 3)
    if centres.ndim != 4 or centres.shape[-1] != 3 or centres.shape[:2] != query.shape[:2]:
        raise InputError(f"centres must be (B, N, K, 3) matching query {tuple(query.shape)}, "
                         f"got {tuple(centres.shape)}")
    if values.shape != centres.shape[:3]:
        raise InputError(f"values must be {tuple(centres.shape[:3])}, got {tuple(values.shape)}")
    if centres.requires_grad or values.requires_grad:
        raise InputError("rbf_interpolate: centres and values are data and must not require grad "
                         "(the RBF weights are treated as constants); detach them")
    if fallback not in ("pinv", "nearest"):
        raise InputError(f"unknown fallback {fallback!r}; expected 'pinv' or 'nearest'")
    B, N, K, _ = centres.shape
    c64 = centres.to(torch.float64)
    v64 = values.to(torch.float64)

    with torch.no_grad():
        # Pairwise squared distances via the Gram matrix of centred coordinates (precise in float64, and
        # several times faster than reducing a (B, N, K, K, 3) difference tensor).
        cc = c64 - c64.mean(-2, keepdim=True)
        sq = cc.pow(2).sum(-1)
        r2 = (sq[..., :, None] + sq[..., None, :] - 2.0 * cc @ cc.transpose(-1, -2)).clamp_(min=0.0)
        r2.diagonal(dim1=-2, dim2=-1).zero_()  # (B, N, K, K)
        phi = rbf_kernel(r2, kind, eps0)
        if ridge:
            phi = phi + ridge * torch.eye(K, dtype=phi.dtype, device=phi.device)
        # One LU for the weights and the inverse (for the exact 1-norm condition number).
        eye = torch.eye(K, dtype=phi.dtype, device=phi.device).expand(B, N, K, K)
        sol, lu_info = torch.linalg.solve_ex(phi, torch.cat([v64[..., None], eye], dim=-1))
        w = sol[..., 0]
        # 1-norm = largest absolute column sum (written out: much faster than matrix_norm on tiny matrices).
        cond = phi.abs().sum(-2).amax(-1) * sol[..., 1:].abs().sum(-2).amax(-1)
        bad = (lu_info != 0) | ~torch.isfinite(cond) | (cond > max_cond) | ~torch.isfinite(w).all(-1)
        n_bad = int(bad.sum())
        if n_bad and fallback == "pinv":
            w[bad] = _pinv_solve(phi[bad], v64[bad], max_cond)
        elif n_bad:
            w[bad] = 0.0
        good_cond = cond[~bad]
        info = {
            "n_ill_conditioned": n_bad,
            "n_systems": B * N,
            "ill_conditioned": bad,
            "max_cond": float(good_cond.max()) if good_cond.numel() else float("nan"),
        }

    q64 = query.to(torch.float64)
    d = q64[..., None, :] - c64
    rq = d[..., 0] ** 2 + d[..., 1] ** 2 + d[..., 2] ** 2  # (B, N, K), differentiable in query
    sigma = (rbf_kernel(rq, kind, eps0) * w).sum(-1)
    if n_bad and fallback == "nearest":
        nearest = v64.gather(-1, rq.detach().argmin(-1, keepdim=True))[..., 0]
        sigma = torch.where(bad, nearest, sigma)
    if n_bad:
        logger.warning("RBF interpolation: %d of %d systems ill-conditioned (cond_1 > %.1e or singular; "
                       "kernel %s, eps0 %g); used the %s fallback for them", n_bad, B * N, max_cond, kind,
                       eps0, fallback)
    return sigma.to(query.dtype), info


def interpolated_sdf(deformed: torch.Tensor, target_points: torch.Tensor | Sequence[torch.Tensor],
                     target_sdf: torch.Tensor | Sequence[torch.Tensor], *, k: int = 8, kind: str = "multiquadric",
                     eps0: float = DEFAULT_EPS0, knn: KnnIndex | None = None, knn_ids: Sequence[int] | None = None,
                     neighbours: torch.Tensor | None = None, **rbf_kwargs) -> tuple[torch.Tensor, dict]:
    """SDF of deformed points w.r.t. a target, by RBF interpolation of its K nearest SDF samples (Eq. 2-3).

    The one RBF assembly of the package (neighbour search, gather, solve): training (L_SDR and upstream's
    surface SDR), stage 1 of inference and notebook 03 call it.

    Parameters
    ----------
    deformed : (B, N, 3) float tensor
        Deformed template points ``t + D(t)``; gradients flow to it.
    target_points : (B, M, 3) float tensor, or a sequence of B (M_b, 3) tensors
        Each row's target SDF samples (all of them, not a mini-batch subset, for dense neighbourhoods); a
        sequence lets rows have different sample counts (and avoids stacking a data set's samples).
    target_sdf : (B, M) float tensor, or a sequence of B (M_b,) tensors
        Their signed distances (negative inside). Target points and values are data: they are detached.
    k : int
        Neighbours per point (paper / upstream: 8).
    kind, eps0 : see ``rbf_kernel``.
    knn : KnnIndex, optional
        Prebuilt trees over the targets (built here if None and ``neighbours`` is None).
    knn_ids : sequence of B ints, optional
        Which stored shape of ``knn`` each batch row uses (default: row ``b`` uses shape ``b``).
    neighbours : (B, N, k) int64 tensor, optional
        Precomputed neighbour indices into each row's target (e.g. ``knn.query`` run once and reused);
        then no search is done here.
    **rbf_kwargs
        ``ridge``, ``max_cond``, ``fallback`` of ``rbf_interpolate``.

    Returns
    -------
    sigma_hat : (B, N) tensor
    info : dict (see ``rbf_interpolate``)
    """
    _check_points("deformed", deformed, 3)
    B = deformed.shape[0]
    rows_p = [target_points[b] for b in range(len(target_points))]
    rows_s = [target_sdf[b] for b in range(len(target_sdf))]
    if len(rows_p) != B or len(rows_s) != B:
        raise InputError(f"batch sizes differ: deformed {B}, target points {len(rows_p)}, target sdf {len(rows_s)}")
    for b, (p, v) in enumerate(zip(rows_p, rows_s)):
        _check_points(f"target_points[{b}]", p, 2)
        if v.shape != p.shape[:1]:
            raise InputError(f"target_sdf[{b}] must be {tuple(p.shape[:1])}, got {tuple(v.shape)}")
    if neighbours is not None:
        idx = neighbours
        if idx.shape[:2] != deformed.shape[:2] or idx.ndim != 3:
            raise InputError(f"neighbours must be (B, N, k) matching {tuple(deformed.shape[:2])}, "
                             f"got {tuple(idx.shape)}")
    elif knn is None:
        if isinstance(target_points, torch.Tensor):
            idx = knn_indices(deformed, target_points, k=k)
        else:
            idx = KnnIndex(rows_p).query(deformed, k=k)
    else:
        ids = list(range(B)) if knn_ids is None else [int(i) for i in knn_ids]
        sizes = knn.sizes()
        for b, i in enumerate(ids):
            if not 0 <= i < len(sizes) or sizes[i] != len(rows_p[b]):
                raise InputError(f"knn shape {i} has {sizes[i] if 0 <= i < len(sizes) else 'no'} points but "
                                 f"target row {b} has {len(rows_p[b])}")
        idx = knn.query(deformed, k=k, ids=ids)
    # gathered where the samples live (a data set's samples stay on the CPU), used where the query is
    centres = torch.stack([p.detach()[n.to(p.device)] for p, n in zip(rows_p, idx)]).to(deformed.device)  # (B, N, k, 3)
    values = torch.stack([v.detach()[n.to(v.device)] for v, n in zip(rows_s, idx)]).to(deformed.device)  # (B, N, k)
    return rbf_interpolate(deformed, centres, values, kind=kind, eps0=eps0, **rbf_kwargs)
