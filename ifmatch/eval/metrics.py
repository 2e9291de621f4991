"""Correspondence metrics: Princeton geodesic error, its point-cloud composition, accuracy curves, keypoints.

Supplementary, section "Evaluation":

* Meshes (Eq. geod_error): ``eps_M = d_G(pred, gt) / sqrt(area(target))``, d_G on the target mesh; tables report
  the mean x 100. Partial shapes: only the points present are evaluated (the partial shape is the source,
  so this happens by itself: there is one error per source point).
* Point clouds (Eq. PCEvaluation): compose the predicted map with the Euclidean "nearest vertex of the
  underlying mesh" maps F_X, F_Y and measure on the mesh; see :func:`evaluate_pair` for our exact reading.
* Keypoints (CMU-Panoptic, K = 32): see :func:`keypoint_error`.

Statistics over pairs (the tables of ``ifmatch evaluate``; one value per pair, e.g. its mean error x 100):
:func:`median_over_pairs`, :func:`share_below`, :func:`share_above`, :func:`bootstrap_mean_ci` (percentile
bootstrap of the mean, pairs resampled, seeded) and :func:`paired_difference` (mean of per-pair differences
between two methods on the same pairs, with its bootstrap interval).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from .geodesics import GeodesicDistances

__all__ = [
    "GeodesicErrorResult",
    "geodesic_error",
    "cloud_to_mesh_vertices",
    "evaluate_pair",
    "accuracy_curve",
    "mean_error_x100",
    "keypoint_error",
    "median_over_pairs",
    "share_below",
    "share_above",
    "bootstrap_mean_ci",
    "paired_difference",
]


@dataclass(frozen=True)
class GeodesicErrorResult:
    """Per-point geodesic errors of one pair, with the points that were left out.

    Attributes
    ----------
    errors : (n_valid,) float64
        eps_M of every evaluated point (distance / sqrt(area)), in source-point order.
    valid : (n,) bool
        Which source points were evaluated (``errors`` = per-point values at ``valid``).
    n_no_gt : int
        Points left out because they have no ground truth (gt == -1: clutter / outliers).
    n_no_pred : int
        Points (with ground truth) left out because the method gave no prediction (pred == -1, flagged).
    n_pred_on_clutter : int
        Evaluated points whose prediction landed on a target point without ground truth (a clutter/outlier
        point); they were charged through that point's nearest target mesh vertex (see ``evaluate_pair``).
    """

    errors: np.ndarray
    valid: np.ndarray
    n_no_gt: int
    n_no_pred: int
    n_pred_on_clutter: int = 0

    @property
    def mean_x100(self) -> float:
        """Mean error x 100, the number the paper's tables report."""
        return mean_error_x100(self.errors)

    def per_point(self) -> np.ndarray:
        """(n,) float64 errors with NaN at points that were not evaluated (for colouring plots)."""
        out = np.full(self.valid.shape, np.nan)
        out[self.valid] = self.errors
        return out


def _as_index(a: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 1:
        raise InputError(f"{what} must be a 1-D index array, got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise InputError(f"{what} must hold integer indices, got dtype {a.dtype}")
    return a.astype(np.int64)


def geodesic_error(
    p2p_pred: np.ndarray,
    p2p_gt: np.ndarray,
    target_geodesics: GeodesicDistances,
    target_area: float | None = None,
) -> GeodesicErrorResult:
    """Princeton geodesic error of a vertex map (supplementary Eq. geod_error).

    Parameters
    ----------
    p2p_pred : (n,) int array
        For each source point, the predicted target mesh vertex; -1 = no prediction (excluded, counted).
    p2p_gt : (n,) int array
        For each source point, the true target mesh vertex; -1 = no ground truth (excluded, counted).
    target_geodesics : GeodesicDistances
        Distances on the target mesh; rows are solved at the (unique) ground-truth vertices and cached.
    target_area : float, optional
        Target surface area; default ``target_geodesics.area``.

    Returns
    -------
    GeodesicErrorResult
        ``errors[i] = d_G(pred_i, gt_i) / sqrt(area)`` for the evaluated points.
    """
    pred = _as_index(p2p_pred, "p2p_pred")
    gt = _as_index(p2p_gt, "p2p_gt")
    if pred.shape != gt.shape:
        raise InputError(f"p2p_pred and p2p_gt must have the same length, got {len(pred)} and {len(gt)}")
    area = target_geodesics.area if target_area is None else float(target_area)
    if not np.isfinite(area) or area <= 0:
        raise InputError(f"target area must be positive, got {area}")
    has_gt = gt >= 0
    has_pred = pred >= 0
    valid = has_gt & has_pred
    d = target_geodesics.pair_distances(pred[valid], gt[valid])
    return GeodesicErrorResult(
        errors=d / np.sqrt(area),
        valid=valid,
        n_no_gt=int((~has_gt).sum()),
        n_no_pred=int((has_gt & ~has_pred).sum()),
    )


def cloud_to_mesh_vertices(points: np.ndarray, mesh_vertices: np.ndarray) -> np.ndarray:
    """The Euclidean map F of the supplementary: nearest mesh vertex of every point.

    Parameters
    ----------
    points : (n, 3) float array
    mesh_vertices : (V, 3) float array

    Returns
    -------
    idx : (n,) int64 array
        Index into ``mesh_vertices``.
    """
    P = np.asarray(points, dtype=np.float64)
    M = np.asarray(mesh_vertices, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or M.ndim != 2 or M.shape[1] != 3 or len(M) == 0:
        raise InputError(f"points and mesh_vertices must be (n, 3) arrays, got {P.shape} and {M.shape}")
    if len(P) == 0:
        return np.zeros(0, dtype=np.int64)
    _, idx = cKDTree(M).query(P, k=1)
    return idx.astype(np.int64)


def evaluate_pair(
    pred_map_src_to_tgt: np.ndarray,
    src_gt_vertices: np.ndarray | None,
    tgt_gt_vertices: np.ndarray | None,
    tgt_mesh_vertices: np.ndarray,
    tgt_mesh_faces: np.ndarray,
    geodesics: GeodesicDistances | None = None,
    *,
    tgt_points: np.ndarray | None = None,
    gt_clean_src_to_tgt: np.ndarray | None = None,
) -> GeodesicErrorResult:
    """Geodesic error of a point map between two (possibly corrupted) shapes, measured on the clean target mesh.

    This is supplementary Eq. PCEvaluation, ``eps_P = eps_M(F_Y o pred(X), Pi o F_X(X))``, composed as follows.
    Source point i (a vertex of a mesh, or a point of a noisy / cluttered / partial cloud):

    1. **True target vertex** (``Pi o F_X``): ``F_X(i) = src_gt_vertices[i]``, the clean source-mesh vertex
       the point came from (our variants store it; it is exact, where the paper's nearest vertex would be
       perturbed by noise). Clean source meshes and clean target meshes share topology, so the true target
       vertex is that same index (``Pi`` = identity), unless ``gt_clean_src_to_tgt`` gives ``Pi`` (datasets
       such as SHREC'19 whose meshes do not share topology). ``src_gt_vertices[i] == -1`` (clutter,
       outliers) or ``Pi == -1`` (no ground truth): left out and counted.
    2. **Predicted target vertex** (``F_Y o pred``): ``j = pred_map_src_to_tgt[i]`` indexes the target's
       points. If the target is a variant with ``tgt_gt_vertices``, ``F_Y(j) = tgt_gt_vertices[j]``, its
       clean target vertex; a prediction on a target point with ``tgt_gt_vertices[j] == -1`` (clutter or an
       outlier point) is charged through that point's nearest clean target vertex, which is the paper's
       ``F_Y`` (so matching to clutter costs, and is counted in ``n_pred_on_clutter``). If the target's gt
       is unknown (``tgt_gt_vertices is None``) and ``tgt_points`` is given, ``F_Y`` is the nearest vertex
       of the clean target mesh; if both are None the target *is* the clean mesh (``F_Y`` = identity).
       ``j == -1`` (no prediction, e.g. a flagged outlier): left out and counted.
    3. ``eps = d_G(predicted vertex, true vertex) / sqrt(area(clean target mesh))``.

    Parameters
    ----------
    pred_map_src_to_tgt : (n_src,) int array
        For each source point an index into the target's points (or -1).
    src_gt_vertices : (n_src,) int array or None
        Clean source-mesh vertex of each source point (-1: none). None: the source is the clean mesh itself
        (``arange(n_src)``).
    tgt_gt_vertices : (n_tgt,) int array or None
        Clean target-mesh vertex of each target point (-1: none), or None (see step 2).
    tgt_mesh_vertices : (V, 3) float array
        Clean target mesh, in the same frame as ``tgt_points`` (only used for nearest-vertex lookups and for
        building ``geodesics`` when it is not given).
    tgt_mesh_faces : (F, 3) int array
    geodesics : GeodesicDistances, optional
        Distances on the clean target mesh; pass one instance for every pair that shares the target.
    tgt_points : (n_tgt, 3) float array, optional
        Target point coordinates; required to charge predictions on clutter and when ``tgt_gt_vertices`` is
        None for a target that is not the clean mesh.
    gt_clean_src_to_tgt : (V_src,) int array, optional
        Ground-truth map between the clean meshes (for each clean source vertex its clean target vertex,
        -1 = none). None: shared topology (identity).

    Returns
    -------
    GeodesicErrorResult
        One error per evaluated source point.
    """
    pred = _as_index(pred_map_src_to_tgt, "pred_map_src_to_tgt")
    n_src = len(pred)
    Vt = np.asarray(tgt_mesh_vertices, dtype=np.float64)
    if geodesics is None:
        geodesics = GeodesicDistances(Vt, tgt_mesh_faces)
    elif geodesics.n_vertices != len(Vt):
        raise InputError(f"geodesics has {geodesics.n_vertices} vertices, the target mesh {len(Vt)}")
    n_mesh = len(Vt)

    # Step 1: true target vertex of each source point.
    src_gt = np.arange(n_src, dtype=np.int64) if src_gt_vertices is None else _as_index(src_gt_vertices, "src_gt_vertices")
    if len(src_gt) != n_src:
        raise InputError(f"src_gt_vertices has {len(src_gt)} entries, the map {n_src}")
    if gt_clean_src_to_tgt is None:
        true_v = src_gt
    else:
        pi = _as_index(gt_clean_src_to_tgt, "gt_clean_src_to_tgt")
        if src_gt.size and src_gt.max() >= len(pi):
            raise InputError(f"src_gt_vertices reach {src_gt.max()}, gt_clean_src_to_tgt has {len(pi)} entries")
        true_v = np.where(src_gt >= 0, pi[np.maximum(src_gt, 0)], -1)
    if true_v.size and true_v.max() >= n_mesh:
        raise InputError(f"ground-truth target vertices reach {true_v.max()}, the target mesh has {n_mesh}")

    # Step 2: predicted target vertex of each source point.
    if tgt_gt_vertices is not None:
        tgt_gt = _as_index(tgt_gt_vertices, "tgt_gt_vertices")
        n_tgt = len(tgt_gt)
    elif tgt_points is not None:
        n_tgt = len(tgt_points)
    else:
        n_tgt = n_mesh
    if pred.size and pred.max() >= n_tgt:
        raise InputError(f"predicted indices reach {pred.max()}, the target has {n_tgt} points")
    if tgt_points is not None and len(tgt_points) != n_tgt:
        raise InputError(f"tgt_points has {len(tgt_points)} rows, tgt_gt_vertices {n_tgt}")

    has_pred = pred >= 0
    pred_v = np.full(n_src, -1, dtype=np.int64)
    n_on_clutter = 0
    if tgt_gt_vertices is not None:
        if tgt_gt.size and tgt_gt.max() >= n_mesh:
            raise InputError(f"tgt_gt_vertices reach {tgt_gt.max()}, the target mesh has {n_mesh} vertices")
        pred_v[has_pred] = tgt_gt[pred[has_pred]]
        on_clutter = has_pred & (pred_v < 0)
        if on_clutter.any():
            if tgt_points is None:
                raise InputError("predictions hit target points without ground truth; pass tgt_points to charge them")
            pred_v[on_clutter] = cloud_to_mesh_vertices(np.asarray(tgt_points)[pred[on_clutter]], Vt)
        n_on_clutter = int((on_clutter & (true_v >= 0)).sum())
    elif tgt_points is not None:
        pred_v[has_pred] = cloud_to_mesh_vertices(np.asarray(tgt_points)[pred[has_pred]], Vt)
    else:
        pred_v[has_pred] = pred[has_pred]

    res = geodesic_error(pred_v, true_v, geodesics)
    return GeodesicErrorResult(res.errors, res.valid, res.n_no_gt, res.n_no_pred, n_on_clutter)


def _errors_array(errors: np.ndarray | GeodesicErrorResult) -> np.ndarray:
    e = errors.errors if isinstance(errors, GeodesicErrorResult) else np.asarray(errors, dtype=np.float64).ravel()
    if not np.isfinite(e).all():
        raise InputError("errors contain NaN or inf (pass only evaluated points, e.g. GeodesicErrorResult.errors)")
    return e


def accuracy_curve(
    errors: np.ndarray | GeodesicErrorResult, thresholds: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative accuracy curve (Kim et al. 2011): fraction of points with error <= t, for each t.

    Parameters
    ----------
    errors : (n,) float array or GeodesicErrorResult
        Normalised geodesic errors (distance / sqrt(area)); pool several pairs by concatenating.
    thresholds : (T,) float array, optional
        Default ``np.linspace(0, 0.25, 101)``.

    Returns
    -------
    thresholds : (T,) float64
    fraction : (T,) float64 in [0, 1], non-decreasing in t for sorted thresholds.
    """
    e = np.sort(_errors_array(errors))
    t = np.linspace(0.0, 0.25, 101) if thresholds is None else np.asarray(thresholds, dtype=np.float64).ravel()
    if len(e) == 0:
        raise InputError("accuracy_curve needs at least one error")
    frac = np.searchsorted(e, t, side="right") / len(e)
    return t, frac


def mean_error_x100(errors: np.ndarray | GeodesicErrorResult) -> float:
    """Mean normalised geodesic error x 100 (the paper's tables). NaN for an empty set."""
    e = _errors_array(errors)
    return float(100.0 * e.mean()) if len(e) else float("nan")


def keypoint_error(
    src_points: np.ndarray,
    src_keypoints: np.ndarray,
    p2p_src_to_tgt: np.ndarray,
    tgt_points: np.ndarray,
    tgt_keypoints: np.ndarray,
    k: int = 32,
    *,
    reduce: str = "mean",
) -> np.ndarray:
    """Keypoint error of the CMU-Panoptic protocol (supplementary Eq. "key-point error").

    ``eps_i = d_E(G(pred(N(kappa^X_i))), kappa^Y_i)``, read literally:

    * ``N(kappa^X_i)``: the ``k`` (= 32) source points nearest (Euclidean) to source keypoint i;
    * ``pred``: their images under the predicted map, ``k`` target points (points mapped to -1 are dropped);
    * ``G``: for each image point, its nearest *target keypoint*;
    * ``d_E``: Euclidean distance, in the target's units, between that keypoint and the corresponding
      target keypoint ``kappa^Y_i`` (keypoints are in correspondence by index).

    ``G`` returns one keypoint per neighbour, so the formula yields ``k`` distances per keypoint; the paper
    does not say how they are combined. ``reduce="mean"`` (default) averages the ``k`` distances, i.e. the
    fraction of the neighbourhood sent to the wrong keypoint weighted by how far wrong; ``reduce="vote"``
    takes the keypoint most of the ``k`` images are nearest to (ties: the nearest to the images' mean) and
    reports its distance. Either way the error is 0 when every neighbour lands in the Voronoi cell of the
    right keypoint, and is quantised to inter-keypoint distances.

    Parameters
    ----------
    src_points : (n_src, 3) float array
    src_keypoints : (K, 3) float array
    p2p_src_to_tgt : (n_src,) int array
        For each source point an index into ``tgt_points`` (-1: no prediction).
    tgt_points : (n_tgt, 3) float array
    tgt_keypoints : (K, 3) float array
        Target keypoints, row i in correspondence with ``src_keypoints[i]``. NaN rows (keypoints not
        annotated) give NaN errors.
    k : int
        Neighbourhood size (32 in the paper).
    reduce : {"mean", "vote"}

    Returns
    -------
    errors : (K,) float64
        Per-keypoint error in target units; NaN where the keypoint is missing or no neighbour was mapped.
    """
    Ps = np.asarray(src_points, dtype=np.float64)
    Ks = np.asarray(src_keypoints, dtype=np.float64)
    Pt = np.asarray(tgt_points, dtype=np.float64)
    Kt = np.asarray(tgt_keypoints, dtype=np.float64)
    p2p = _as_index(p2p_src_to_tgt, "p2p_src_to_tgt")
    for name, a in (("src_points", Ps), ("src_keypoints", Ks), ("tgt_points", Pt), ("tgt_keypoints", Kt)):
        if a.ndim != 2 or a.shape[1] != 3:
            raise InputError(f"{name} must be an (n, 3) array, got shape {a.shape}")
    if len(Ks) != len(Kt):
        raise InputError(f"source and target have {len(Ks)} and {len(Kt)} keypoints")
    if len(p2p) != len(Ps):
        raise InputError(f"p2p_src_to_tgt has {len(p2p)} entries, src_points {len(Ps)}")
    if p2p.size and p2p.max() >= len(Pt):
        raise InputError(f"p2p_src_to_tgt reaches {p2p.max()}, tgt_points has {len(Pt)} points")
    if reduce not in ("mean", "vote"):
        raise InputError(f"reduce must be 'mean' or 'vote', got {reduce!r}")
    k = int(min(k, len(Ps)))
    if k < 1:
        raise InputError("keypoint_error needs k >= 1 and at least one source point")

    K = len(Ks)
    errors = np.full(K, np.nan)
    ok_t = np.isfinite(Kt).all(axis=1)
    if not ok_t.any():
        return errors
    kp_ids = np.flatnonzero(ok_t)
    kp_tree = cKDTree(Kt[kp_ids])  # G: nearest annotated target keypoint
    src_tree = cKDTree(Ps)
    for i in range(K):
        if not (ok_t[i] and np.isfinite(Ks[i]).all()):
            continue
        _, nbrs = src_tree.query(Ks[i], k=k)  # N(kappa^X_i)
        img = p2p[np.atleast_1d(nbrs)]
        img = img[img >= 0]
        if len(img) == 0:
            continue
        y = Pt[img]
        _, g = kp_tree.query(y, k=1)
        g = kp_ids[g]
        dist = np.linalg.norm(Kt[g] - Kt[i], axis=1)
        if reduce == "mean":
            errors[i] = dist.mean()
        else:
            labels, counts = np.unique(g, return_counts=True)
            best = labels[counts == counts.max()]
            if len(best) > 1:
                best = best[np.argmin(np.linalg.norm(Kt[best] - y.mean(axis=0), axis=1))]
            errors[i] = float(np.linalg.norm(Kt[int(np.atleast_1d(best)[0])] - Kt[i]))
    return errors


# ----------------------------------------------------------------------------------------------------------
# Statistics over pairs
# ----------------------------------------------------------------------------------------------------------
def _values(values: np.ndarray, what: str = "values") -> np.ndarray:
    x = np.asarray(values, dtype=np.float64).ravel()
    if not np.isfinite(x).all():
        raise InputError(f"{what} contain NaN or inf (pass the pairs that were scored)")
    return x


def median_over_pairs(values: np.ndarray) -> float:
    """Median of the per-pair values ((n,) floats); NaN for none."""
    x = _values(values)
    return float(np.median(x)) if len(x) else float("nan")


def share_below(values: np.ndarray, threshold: float) -> float:
    """Fraction of the per-pair values strictly below ``threshold`` (e.g. pairs under 5); NaN for none.

    Parameters
    ----------
    values : (n,) float array
    threshold : float

    Returns
    -------
    float in [0, 1]
    """
    x = _values(values)
    return float((x < threshold).mean()) if len(x) else float("nan")


def share_above(values: np.ndarray, threshold: float) -> float:
    """Fraction of the per-pair values strictly above ``threshold`` (e.g. pairs over 15); NaN for none."""
    x = _values(values)
    return float((x > threshold).mean()) if len(x) else float("nan")


def _bootstrap_means(x: np.ndarray, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    n = len(x)
    out = np.empty(n_boot)
    chunk = max(1, 2_000_000 // n)  # bounded memory for many pairs
    for s in range(0, n_boot, chunk):
        m = min(chunk, n_boot - s)
        out[s:s + m] = x[rng.integers(0, n, size=(m, n))].mean(axis=1)
    return out


def bootstrap_mean_ci(values: np.ndarray, *, n_boot: int = 10_000, level: float = 0.95,
                      seed: int = 0) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean: the pairs are resampled with replacement.

    Each of ``n_boot`` resamples draws ``n`` of the ``n`` values with replacement (numpy's default
    generator seeded with ``seed``) and takes its mean; the interval is the ``(1 - level) / 2`` and
    ``(1 + level) / 2`` quantiles (linear interpolation) of those means.

    Parameters
    ----------
    values : (n,) float array
        One value per pair.
    n_boot : int
        Resamples (>= 1).
    level : float in (0, 1)
    seed : int

    Returns
    -------
    (low, high) : floats; NaN for no values, ``(x, x)`` for one.
    """
    x = _values(values)
    if n_boot < 1 or not 0 < level < 1:
        raise InputError(f"need n_boot >= 1 and 0 < level < 1, got {n_boot} and {level}")
    if len(x) == 0:
        return float("nan"), float("nan")
    means = _bootstrap_means(x, int(n_boot), np.random.default_rng(seed))
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def paired_difference(a: np.ndarray, b: np.ndarray, *, n_boot: int = 10_000, level: float = 0.95,
                      seed: int = 0) -> tuple[float, float, float]:
    """Mean of the per-pair differences ``a - b`` of two methods on the same pairs, with its bootstrap
    interval (:func:`bootstrap_mean_ci` of the differences: pairs are resampled, both methods together).

    Parameters
    ----------
    a, b : (n,) float arrays
        The two methods' values on the same n pairs, in the same order.

    Returns
    -------
    (mean difference, low, high) : floats (negative: ``a`` lower, i.e. better for an error)
    """
    x, y = _values(a, "a"), _values(b, "b")
    if x.shape != y.shape:
        raise InputError(f"paired values must have the same length, got {len(x)} and {len(y)}")
    d = x - y
    lo, hi = bootstrap_mean_ci(d, n_boot=n_boot, level=level, seed=seed)
    return (float(d.mean()) if len(d) else float("nan")), lo, hi
