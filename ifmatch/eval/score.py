"""One method on one pair -> one row of ``results.csv`` (:func:`score_pair`).

The row schema is :data:`ROW_FIELDS` plus whatever extra per-pair fields a method's result carries
(:func:`row_extras`: e.g. a fit-quality figure per shape); the writers put the extra fields after the
fixed ones, so adding one breaks no table.
"""

from __future__ import annotations

import dataclasses
import json
import time
import warnings
import zlib
from collections.abc import Mapping
from typing import Any, Callable, Sequence

import numpy as np

from ..errors import InputError
from ..data.io import Shape, jsonable
from .metrics import evaluate_pair, keypoint_error
from .plan import Inputs, Job, Plan, Truth

__all__ = [
    "MESH_ONLY_METHODS",
    "CURVE_THRESHOLDS",
    "NOT_APPLICABLE",
    "SKIPPED",
    "ROW_FIELDS",
    "call_method",
    "row_extras",
    "outlier_flag_counts",
    "precision_recall",
    "new_row",
    "job_keypoints",
    "score_pair",
]

#: Method names that need triangle meshes on both sides ("*" on point clouds).
MESH_ONLY_METHODS: tuple[str, ...] = ("zoomout",)
#: Thresholds of the accuracy curves (normalised geodesic error), as ``metrics.accuracy_curve``.
CURVE_THRESHOLDS = np.linspace(0.0, 0.25, 101)
NOT_APPLICABLE = "*"
SKIPPED = "skipped"

ROW_FIELDS = [
    "variant", "method", "pair", "source", "target", "mode", "status", "error_x100", "median_error_x100",
    "n_points", "n_evaluable", "n_evaluated", "coverage", "n_no_gt", "n_no_pred", "n_pred_on_clutter", "seconds",
    "keypoint_error", "keypoint_error_x100", "n_keypoints", "outlier_tp", "outlier_fp", "outlier_fn",
    "outlier_tn", "outlier_precision", "outlier_recall", "method_timings", "message",
]

#: Per-shape fields a result (or a Matcher's timings) may carry; they become columns of their own.
EXTRA_ATTRIBUTES = ("quality_source", "quality_target")


def _flatten(prefix: str, value: Any) -> dict[str, Any]:
    """Scalars kept, mappings and dataclasses flattened to ``prefix_key`` columns, anything else dropped."""
    if value is None:
        return {}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    if isinstance(value, Mapping):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_flatten(f"{prefix}_{k}", v))
        return out
    if isinstance(value, np.ndarray) and value.size == 1:
        value = value.reshape(()).item()
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (bool, int, float, str)):
        return {prefix: value}
    return {}


def row_extras(result: Any, timings: Mapping | None = None) -> dict[str, Any]:
    """Extra per-pair fields of a method's result, for the rows (and ``results.csv``).

    Read from the result's ``quality_source`` / ``quality_target`` attributes (a number, a mapping or a
    dataclass of numbers: a fit-quality figure per shape), from its ``extras`` mapping (any names), and from
    the same two ``quality_*`` keys of the timings a ``.match`` returns. A name that clashes with
    :data:`ROW_FIELDS` gets the prefix ``extra_``.
    """
    extras: dict[str, Any] = {}
    for attr in EXTRA_ATTRIBUTES:
        extras.update(_flatten(attr, getattr(result, attr, None)))
        if isinstance(timings, Mapping):
            extras.update(_flatten(attr, timings.get(attr)))
    ex = getattr(result, "extras", None)
    if isinstance(ex, Mapping):
        for k, v in ex.items():
            extras.update(_flatten(str(k), v))
    return {(f"extra_{k}" if k in ROW_FIELDS else k): v for k, v in extras.items()}


def call_method(fn: Callable, src: Shape, tgt: Shape) -> tuple[np.ndarray, np.ndarray | None, dict | None, dict]:
    """Run a method; returns (p2p, outlier mask or None, the method's own timings or None, extra row fields).

    A callable with a ``match`` method (``ifmatch.match.Matcher``) is called as ``fn.match(src, tgt)`` and may
    return ``(result, timings)``; any result with ``p2p_src_to_tgt`` (and optionally ``outlier``) is unpacked.
    """
    timings = None
    out = fn.match(src, tgt) if hasattr(fn, "match") and callable(fn.match) else fn(src, tgt)
    if isinstance(out, tuple) and len(out) == 2 and hasattr(out[0], "p2p_src_to_tgt"):
        out, timings = out
    outlier = None
    extras: dict = {}
    if hasattr(out, "p2p_src_to_tgt"):
        outlier = getattr(out, "outlier", None)
        extras = row_extras(out, timings)
        out = out.p2p_src_to_tgt
    if isinstance(timings, dict):
        timings = {k: v for k, v in timings.items() if k not in EXTRA_ATTRIBUTES}
    p2p = np.asarray(out)
    if p2p.ndim != 1 or len(p2p) != src.n_vertices:
        raise InputError(f"map has shape {p2p.shape}, expected ({src.n_vertices},)")
    if p2p.size and not np.issubdtype(p2p.dtype, np.integer):
        raise InputError(f"map has dtype {p2p.dtype}, expected integers")
    p2p = p2p.astype(np.int64)
    if p2p.size and (p2p.min() < -1 or p2p.max() >= tgt.n_vertices):
        raise InputError(f"map indices span [{p2p.min()}, {p2p.max()}], target has {tgt.n_vertices} points")
    if outlier is not None:
        outlier = np.asarray(outlier, dtype=bool).ravel()
        if len(outlier) != src.n_vertices:
            raise InputError(f"outlier mask has {len(outlier)} entries, source {src.n_vertices}")
    return p2p, outlier, timings, extras


def outlier_flag_counts(flag: np.ndarray, gt: np.ndarray) -> dict[str, int]:
    """Confusion counts of an outlier flag against gt == -1 (positives: points without ground truth).

    Parameters
    ----------
    flag : (n,) bool
        Points the method flags as outliers.
    gt : (n,) int
        Clean vertex per point, -1 for clutter/outliers.

    Returns
    -------
    dict with ``tp`` (flagged, gt == -1), ``fp`` (flagged, gt >= 0), ``fn`` (not flagged, gt == -1), ``tn``.
    """
    flag = np.asarray(flag, dtype=bool)
    bad = np.asarray(gt) < 0
    if flag.shape != bad.shape:
        raise InputError(f"flag has shape {flag.shape}, gt {bad.shape}")
    return {"tp": int((flag & bad).sum()), "fp": int((flag & ~bad).sum()),
            "fn": int((~flag & bad).sum()), "tn": int((~flag & ~bad).sum())}


def precision_recall(c: dict[str, int]) -> tuple[float, float]:
    """Precision and recall of confusion counts (NaN where undefined)."""
    p = c["tp"] / (c["tp"] + c["fp"]) if c["tp"] + c["fp"] else float("nan")
    r = c["tp"] / (c["tp"] + c["fn"]) if c["tp"] + c["fn"] else float("nan")
    return p, r


def is_mesh_only(name: str, fn: Callable, mesh_only: Sequence[str]) -> bool:
    return name in mesh_only or bool(getattr(fn, "requires_mesh", False))


def new_row(job: Job, method: str, n_points: int | None = None, n_evaluable: int | None = None) -> dict:
    """A row of :data:`ROW_FIELDS` (all None) with the pair's identity filled in."""
    row = {f: None for f in ROW_FIELDS}
    row.update(variant=job.variant, method=method, pair=job.k, source=job.src.shape, target=job.target,
               mode=job.mode, n_points=n_points, n_evaluable=n_evaluable)
    return row


def job_keypoints(job: Job, plan: Plan, inp: Inputs) -> tuple[np.ndarray, np.ndarray] | None:
    """(source keypoints with unseen ones NaN, target keypoints) when the plan scores keypoints on this job."""
    if not (plan.keypoints == "all" or (plan.keypoints == "auto" and job.src.keypoints is not None)):
        return None

    def of(item):
        if item.key in inp.keypoints:
            kp, vis = inp.keypoints[item.key]
            return kp.copy(), vis
        if item.shape in plan.human_kp:
            return plan.human_kp[item.shape].copy(), None
        return None

    ks = of(job.src)
    if job.tgt is None:
        kt = (plan.human_kp[job.target].copy(), None) if job.target in plan.human_kp else None
    else:
        kt = of(job.tgt)
    if ks is None or kt is None or len(ks[0]) != len(kt[0]):
        return None
    kp_src = ks[0]
    if ks[1] is not None:
        kp_src[~ks[1]] = np.nan  # the scan does not see it: no neighbourhood to take
    return kp_src, kt[0]


def eval_vertex_subset(target: str, n_vertices: int, eval_points: int | None) -> np.ndarray | None:
    """The clean target vertices a pair is scored at: all (None) or a fixed random subset of ``eval_points``.

    The subset depends only on the target's name and vertex count (seeded by a CRC of the name), so every
    method, variant and pair with that target is scored at the same vertices, and the geodesic rows to solve
    are at most ``eval_points`` per target (the full protocol solves one row per ground-truth vertex: about
    80 s for a 13k-vertex body on a 2-core CPU). An unbiased estimate of the full protocol's mean.
    """
    if eval_points is None or eval_points >= n_vertices:
        return None
    rng = np.random.default_rng([zlib.crc32(target.encode()), int(n_vertices)])
    return np.sort(rng.choice(n_vertices, size=int(eval_points), replace=False))


def restrict_truth(truth: Truth, subset: np.ndarray | None) -> Truth:
    """``truth`` scored only at source points whose true target vertex is in ``subset`` (others: no ground
    truth, so they are left out and counted in ``n_no_gt``; None: ``truth`` unchanged)."""
    if subset is None:
        return truth
    if truth.eval_src is not None:
        keep = np.isin(truth.eval_tgt, subset)
        return dataclasses.replace(truth, eval_src=truth.eval_src[keep], eval_tgt=truth.eval_tgt[keep])
    if truth.src_gt is None:
        raise InputError("restricting the scored vertices needs the source's ground truth")
    gt = np.asarray(truth.src_gt)
    return dataclasses.replace(truth, src_gt=np.where(np.isin(gt, subset), gt, -1))


def n_evaluable_of(truth: Truth) -> int:
    """Source points (or template points) with ground truth."""
    if truth.eval_src is not None:
        return int(len(truth.eval_src))
    return int((truth.src_gt >= 0).sum()) if truth.src_gt is not None else 0


def _errors(p2p: np.ndarray, truth: Truth, tgt: Shape, tgt_clean: Shape, geo):
    if truth.eval_src is not None:  # data sets: evaluated at the points with ground truth
        return evaluate_pair(p2p[truth.eval_src], None, None, tgt_clean.vertices, tgt_clean.faces, geo,
                             gt_clean_src_to_tgt=truth.eval_tgt)
    # coordinates are compared with the clean mesh in its frame (an open-world file has a frame of its own)
    return evaluate_pair(p2p, truth.src_gt, truth.tgt_gt, tgt_clean.vertices, tgt_clean.faces, geo,
                         tgt_points=tgt.vertices if truth.tgt_points is None else truth.tgt_points)


def score_pair(name: str, fn: Callable, job: Job, src: Shape, tgt: Shape, tgt_clean: Shape, truth: Truth,
               geodesics: Callable[[], Any], kp_pair: tuple[np.ndarray, np.ndarray] | None = None,
               mesh_only: Sequence[str] = MESH_ONLY_METHODS,
               eval_points: int | None = None) -> tuple[dict, tuple | None]:
    """Run one method on one pair and score it.

    Parameters
    ----------
    name, fn : the method (see :func:`call_method`)
    job : Job
    src, tgt : Shape
        What the method is handed (``tgt`` is ``tgt_clean`` for part-to-whole and data set pairs).
    tgt_clean : Shape
        The clean target mesh the error is measured on.
    truth : Truth
    geodesics : callable returning the target's GeodesicDistances (made on first use, shared by a target's pairs)
    kp_pair : (source keypoints, target keypoints) or None
    mesh_only : method names not run ("*") when a shape is a point cloud
    eval_points : int, optional
        Score at the source points whose true vertex is in :func:`eval_vertex_subset` (default: all points,
        the Princeton protocol). The outlier-flag counts always use every point.

    Returns
    -------
    row : dict
        :data:`ROW_FIELDS` plus the method's extra fields; ``status`` is "ok", "*" or "failed" (the
        exception's first line in ``message``; the run goes on).
    curve : ((T,) int64 counts at :data:`CURVE_THRESHOLDS`, n points, sum of errors) or None
    """
    full_truth = truth
    truth = restrict_truth(truth, eval_vertex_subset(job.target, tgt_clean.n_vertices, eval_points))
    n_evaluable = n_evaluable_of(truth)
    row = new_row(job, name, src.n_vertices, n_evaluable)
    if is_mesh_only(name, fn, mesh_only) and (src.is_cloud or tgt.is_cloud):
        row.update(status=NOT_APPLICABLE, message="needs meshes; this pair has a point cloud")
        return row, None
    t0 = time.perf_counter()
    try:
        p2p, outlier, own_t, extras = call_method(fn, src, tgt)
    except Exception as exc:  # noqa: BLE001 - one failing pair must not end a long benchmark run
        first = (str(exc).strip().splitlines() or [""])[0]
        row.update(status="failed", seconds=time.perf_counter() - t0, message=f"{type(exc).__name__}: {first}")
        warnings.warn(f"{name} failed on {job.variant} {job.src.shape}->{job.target}: {row['message']}",
                      stacklevel=2)
        return row, None
    row["seconds"] = time.perf_counter() - t0
    geo = geodesics()
    res = _errors(p2p, truth, tgt, tgt_clean, geo)
    e = res.errors
    row.update(status="ok", n_evaluated=int(len(e)), n_no_gt=res.n_no_gt, n_no_pred=res.n_no_pred,
               n_pred_on_clutter=res.n_pred_on_clutter,
               coverage=len(e) / n_evaluable if n_evaluable else float("nan"),
               error_x100=float(100 * e.mean()) if len(e) else float("nan"),
               median_error_x100=float(100 * np.median(e)) if len(e) else float("nan"))
    curve = (np.searchsorted(np.sort(e), CURVE_THRESHOLDS, side="right"), int(len(e)), float(e.sum()))
    if kp_pair is not None:
        kerr = keypoint_error(src.vertices if truth.src_points is None else truth.src_points, kp_pair[0], p2p,
                              tgt.vertices if truth.tgt_points is None else truth.tgt_points, kp_pair[1])
        ok = np.isfinite(kerr)
        if ok.any():
            row["keypoint_error"] = float(kerr[ok].mean())
            row["keypoint_error_x100"] = float(100 * kerr[ok].mean() / np.sqrt(geo.area))
        row["n_keypoints"] = int(ok.sum())
    has_clutter = full_truth.src_gt is not None and bool((full_truth.src_gt < 0).any())
    if outlier is not None and has_clutter:
        c = outlier_flag_counts(outlier, full_truth.src_gt)
        p, r = precision_recall(c)
        row.update(outlier_tp=c["tp"], outlier_fp=c["fp"], outlier_fn=c["fn"], outlier_tn=c["tn"],
                   outlier_precision=p, outlier_recall=r)
    if own_t:
        row["method_timings"] = json.dumps(jsonable(own_t), separators=(",", ":"))
    row.update(extras)
    return row, curve
