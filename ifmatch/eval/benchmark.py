"""The benchmark runner: every method on every pair of every variant, scored like the paper's Tables 1-2.

Input: a folder written by ``ifmatch data variants`` (``variants.json`` plus, per variant and test body,
``<variant>/<shape>.ply`` and ``<variant>/<shape>.gt.npy``: the clean vertex each point came from, -1 for
clutter/outliers), and the clean test meshes they came from (the humans folder; all share one topology, so
vertex ``g`` of one clean mesh corresponds to vertex ``g`` of every other).

Protocol (our reading of the paper and its supplementary, "Evaluation")
----------------------------------------------------------------------
* **Pairs**: within each variant, ordered pairs of different test bodies (:func:`make_pairs`). Both shapes
  are the corrupted variant (the paper corrupts both shapes of a pair: point clouds, clutter, outliers,
  re-meshed), except for the part-to-whole variants (``missing_parts``): the source is the partial shape and
  the target the full **clean** mesh.
* **Error** of a pair (:func:`ifmatch.eval.metrics.evaluate_pair`): for each source point with ground truth
  (gt != -1) the true target vertex is its clean vertex ``g`` (shared topology); the predicted target point is
  mapped to its clean target vertex through the target's gt array. A prediction onto a clutter/outlier target
  point (target gt == -1) is charged through that point's **nearest clean target vertex by position** (the
  paper's Euclidean map F_Y), so matching onto clutter costs what it is geometrically worth and is counted
  (``n_pred_on_clutter``). A method's own -1 ("no prediction") is left out and counted (``n_no_pred``), and
  ``coverage`` (evaluated / evaluable points) is reported beside the error so that abstaining is visible.
  The error is the geodesic distance on the clean target mesh divided by sqrt(its area) (Princeton
  protocol); tables report x 100. One :class:`~ifmatch.eval.geodesics.GeodesicDistances` per clean target mesh
  serves every pair, variant and method that uses it (pairs are run grouped by target, and a target's
  distances are released once its pairs are done).
* **Table value** of a (variant, method): the mean over pairs of the per-pair mean error (each pair weighs
  the same); the point-pooled mean is in ``results.json`` too. Accuracy curves pool all points of all pairs.
* **Seconds per pair**: wall time of the method call, averaged over the pairs. Learned matchers cache their
  per-shape fit, so the first pair a shape appears in pays for its fit and later pairs reuse it: the number
  is the *amortised* per-pair time (total time / pairs), not the time of one isolated pair.
* **Keypoints** (supplementary, CMU-Panoptic protocol, :func:`ifmatch.eval.metrics.keypoint_error`, K = 32): on
  variants whose index entries carry keypoints (``depth_scan``) or, when asked, on any variant whose
  bodies have keypoints in the humans folder's ``keypoints.npz``. Source keypoints the scan does not see are
  left out. Reported raw (shape units, metres for the humans) and divided by sqrt(area of the clean target
  mesh) x 100, the same scale as the geodesic table ("scaled by shape diameter" in the paper is not more
  precise than that).
* **Outlier flag** (methods returning a MatchResult-like object with an ``outlier`` mask, e.g.
  :meth:`ifmatch.match.Matcher.match`): precision and recall of the flag against gt == -1, points pooled
  over the pairs, on every variant whose sources have gt == -1 points (clutter, outliers).
* **Mesh-only methods** (``zoomout``, or any callable with ``requires_mesh = True``) are not run when either
  shape of a pair is a point cloud: "*" in the tables, as in the paper.

Outputs in ``out_dir``: ``results.csv`` (one row per variant x method x pair), ``table.md`` / ``table.csv``
(rows: variants; columns: methods, mean error x 100, then seconds per pair), ``curves_<variant>.png``,
``outlier_flag.md`` / ``.csv`` (when there is a flag to score), ``results.json`` (everything, with the
command line, seed, package version and machine).
"""

from __future__ import annotations

import argparse
import csv
import io as _io
import json
import math
import os
import platform
import sys
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ..errors import InputError
from ..data.io import Shape, atomic_write_bytes, load_shape

__all__ = [
    "PART_TO_WHOLE_VARIANTS",
    "MESH_ONLY_METHODS",
    "BenchmarkResults",
    "load_benchmark",
    "make_pairs",
    "outlier_flag_counts",
    "evaluate_benchmark",
    "machine_info",
    "build_methods",
    "add_cli",
]

#: Variants evaluated part-to-whole: partial source, full clean target mesh.
PART_TO_WHOLE_VARIANTS: tuple[str, ...] = ("missing_parts",)
#: Method names that need triangle meshes on both sides ("*" on point clouds).
MESH_ONLY_METHODS: tuple[str, ...] = ("zoomout",)
#: Thresholds of the accuracy curves (normalised geodesic error), as ``metrics.accuracy_curve``.
CURVE_THRESHOLDS = np.linspace(0.0, 0.25, 101)
NOT_APPLICABLE = "*"

METHOD_CHOICES = ("ifmatch", "euclidean", "zoomout", "surface_only")


# ----------------------------------------------------------------------------------------------------------
# Reading the benchmark
# ----------------------------------------------------------------------------------------------------------
@dataclass
class _Entry:
    variant: str
    shape: str
    file: Path
    gt: Path
    kind: str
    keypoints: Path | None
    source: str | None


def _read_index(benchmark_dir: Path) -> dict:
    path = benchmark_dir / "variants.json"
    if not path.is_file():
        raise InputError(f"{benchmark_dir}: no variants.json (write one with `ifmatch data variants`)")
    try:
        index = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(index, dict) or not isinstance(index.get("entries"), list):
        raise InputError(f"{path}: expected an object with an 'entries' list")
    return index


def load_benchmark(benchmark_dir: str | os.PathLike) -> tuple[dict, dict[str, list[_Entry]]]:
    """Read ``variants.json``: the raw index and, per variant, its entries in index order.

    Parameters
    ----------
    benchmark_dir : folder written by ``ifmatch data variants``

    Returns
    -------
    index : dict
        The parsed ``variants.json``.
    variants : dict variant name -> list of entries (``shape``, ``file``, ``gt``, ``kind``, ``keypoints``,
        ``source``; paths resolved against ``benchmark_dir``)
    """
    root = Path(benchmark_dir)
    index = _read_index(root)
    out: dict[str, list[_Entry]] = {}
    for i, e in enumerate(index["entries"]):
        try:
            variant, shape, file, gt = e["variant"], e["shape"], e["file"], e["gt"]
        except (KeyError, TypeError):
            raise InputError(f"{root / 'variants.json'}: entry {i} lacks variant/shape/file/gt") from None
        kind = e.get("kind", "mesh")
        if kind not in ("mesh", "cloud"):
            raise InputError(f"{root / 'variants.json'}: entry {i} has kind {kind!r} (expected mesh or cloud)")
        kp = e.get("keypoints")
        ent = _Entry(str(variant), str(shape), root / file, root / gt, kind, root / kp if kp else None,
                     e.get("source"))
        if any(x.shape == ent.shape for x in out.get(ent.variant, [])):
            raise InputError(f"{root / 'variants.json'}: shape {shape!r} listed twice for variant {variant!r}")
        out.setdefault(ent.variant, []).append(ent)
    if not out:
        raise InputError(f"{root / 'variants.json'}: no entries")
    return index, out


def make_pairs(n: int, pairs: str | int = "consecutive", seed: int = 0) -> list[tuple[int, int]]:
    """Ordered pairs (source, target) of different shapes among ``n``.

    Parameters
    ----------
    n : int
        Number of shapes (>= 2).
    pairs : "consecutive", "all" or int
        ``consecutive``: ``(i, i+1 mod n)`` for every i (n pairs; each shape once as source and once as
        target). ``all``: every ordered pair ``i != j`` (n (n-1) pairs). An int N: N distinct pairs drawn
        from ``all`` with ``seed`` (all of them if N >= n (n-1)), in sorted order.
    seed : int
        For the int case.

    Returns
    -------
    list of (int, int)
    """
    if n < 2:
        raise InputError(f"need at least 2 shapes to make pairs, got {n}")
    if isinstance(pairs, str) and pairs.strip().isdigit():
        pairs = int(pairs)
    if pairs == "consecutive":
        return [(i, (i + 1) % n) for i in range(n)]
    every = [(i, j) for i in range(n) for j in range(n) if i != j]
    if pairs == "all":
        return every
    if isinstance(pairs, (int, np.integer)) and not isinstance(pairs, bool):
        k = int(pairs)
        if k < 1:
            raise InputError(f"pairs must be >= 1, got {k}")
        if k >= len(every):
            return every
        pick = np.sort(np.random.default_rng(seed).choice(len(every), size=k, replace=False))
        return [every[i] for i in pick]
    raise InputError(f"pairs must be 'consecutive', 'all' or a positive integer, got {pairs!r}")


def _clean_mesh_path(entry: _Entry, benchmark_dir: Path, clean_dir: Path | None) -> Path:
    tried = []
    if clean_dir is not None:
        for c in (clean_dir / "meshes" / f"{entry.shape}.ply", clean_dir / f"{entry.shape}.ply"):
            tried.append(c)
            if c.is_file():
                return c
    elif entry.source:
        s = Path(entry.source)
        for c in ([s] if s.is_absolute() else [s, benchmark_dir / s, benchmark_dir.parent / s]):
            tried.append(c)
            if c.is_file():
                return c
    raise InputError(f"clean mesh of {entry.shape!r} not found (tried {', '.join(map(str, tried)) or 'nothing'}); "
                     "pass clean_dir / --clean")


def _humans_keypoints(clean_paths: Iterable[Path], clean_dir: Path | None) -> dict[str, np.ndarray]:
    """keypoints.npz of the humans folder (``clean_dir``, else the folder above the clean meshes' folder)."""
    cands = [clean_dir / "keypoints.npz"] if clean_dir is not None else []
    for p in clean_paths:
        cands += [p.parent.parent / "keypoints.npz", p.parent / "keypoints.npz"]
    for c in dict.fromkeys(cands):
        if c.is_file():
            with np.load(c) as z:
                return {k: np.asarray(z[k], dtype=np.float64) for k in z.files}
    return {}


def _load_gt(path: Path, n: int) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"{path}: ground-truth file missing")
    gt = np.load(path, allow_pickle=False)
    if gt.ndim != 1 or not np.issubdtype(gt.dtype, np.integer):
        raise InputError(f"{path}: expected a 1-D integer array, got {gt.dtype} {gt.shape}")
    if len(gt) != n:
        raise InputError(f"{path}: {len(gt)} entries but the geometry has {n} points")
    if gt.size and gt.min() < -1:
        raise InputError(f"{path}: entries below -1")
    return gt.astype(np.int64)


# ----------------------------------------------------------------------------------------------------------
# Running one method on one pair
# ----------------------------------------------------------------------------------------------------------
def _call_method(fn: Callable, src: Shape, tgt: Shape) -> tuple[np.ndarray, np.ndarray | None, dict | None]:
    """Run a method; returns (p2p, outlier mask or None, the method's own timings or None).

    A callable with a ``match`` method (``ifmatch.match.Matcher``) is called as ``fn.match(src, tgt)`` and may
    return ``(result, timings)``; any result with ``p2p_src_to_tgt`` (and optionally ``outlier``) is unpacked.
    """
    timings = None
    out = fn.match(src, tgt) if hasattr(fn, "match") and callable(fn.match) else fn(src, tgt)
    if isinstance(out, tuple) and len(out) == 2 and hasattr(out[0], "p2p_src_to_tgt"):
        out, timings = out
    outlier = None
    if hasattr(out, "p2p_src_to_tgt"):
        outlier = getattr(out, "outlier", None)
        out = out.p2p_src_to_tgt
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
    return p2p, outlier, timings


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


def _precision_recall(c: dict[str, int]) -> tuple[float, float]:
    p = c["tp"] / (c["tp"] + c["fp"]) if c["tp"] + c["fp"] else float("nan")
    r = c["tp"] / (c["tp"] + c["fn"]) if c["tp"] + c["fn"] else float("nan")
    return p, r


def _is_mesh_only(name: str, fn: Callable, mesh_only: Sequence[str]) -> bool:
    return name in mesh_only or bool(getattr(fn, "requires_mesh", False))


# ----------------------------------------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------------------------------------
ROW_FIELDS = [
    "variant", "method", "pair", "source", "target", "mode", "status", "error_x100", "median_error_x100",
    "n_points", "n_evaluable", "n_evaluated", "coverage", "n_no_gt", "n_no_pred", "n_pred_on_clutter", "seconds",
    "keypoint_error", "keypoint_error_x100", "n_keypoints", "outlier_tp", "outlier_fp", "outlier_fn",
    "outlier_tn", "outlier_precision", "outlier_recall", "method_timings", "message",
]


@dataclass
class BenchmarkResults:
    """Everything :func:`evaluate_benchmark` measured (also written to ``results.json``).

    Attributes
    ----------
    rows : list of dict
        One per variant x method x pair (the columns of ``results.csv``, :data:`ROW_FIELDS`).
    summary : dict variant -> method -> dict
        ``status`` ("ok", "*" not applicable, "failed"), ``n_pairs``, ``n_ok``, ``n_failed``,
        ``mean_error_x100`` (mean over pairs), ``pooled_error_x100`` (mean over points),
        ``seconds_per_pair`` (amortised), ``coverage``, keypoint and outlier-flag numbers where measured.
    curves : dict variant -> method -> (thresholds (T,), fractions (T,))
        Pooled accuracy curves; thresholds in normalised error (not x 100; the figures show x 100).
    meta : dict
        Command line, seed, machine, benchmark, methods, notes.
    out_dir : Path
    files : dict name -> Path
        The files written.
    """

    rows: list[dict]
    summary: dict[str, dict[str, dict]]
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]
    meta: dict
    out_dir: Path
    files: dict[str, Path] = field(default_factory=dict)

    def error(self, variant: str, method: str) -> float | str:
        """The table value: mean error x 100 over pairs, or "*" where the method does not apply."""
        s = self.summary[variant][method]
        return NOT_APPLICABLE if s["status"] == NOT_APPLICABLE else s["mean_error_x100"]

    def to_json(self) -> dict:
        """A JSON-serialisable dict of everything (the content of ``results.json``)."""
        return {
            "meta": self.meta,
            "summary": self.summary,
            "curves": {v: {m: {"thresholds": t.tolist(), "fractions": f.tolist()} for m, (t, f) in d.items()}
                       for v, d in self.curves.items()},
            "rows": self.rows,
            "files": {k: str(p) for k, p in self.files.items()},
        }


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith(("model name", "hardware", "cpu model")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict:
    """Machine facts for results.json: host, OS, Python, CPU model (from /proc/cpuinfo), cores, versions."""
    from importlib import metadata

    versions = {}
    for pkg in ("numpy", "scipy", "torch", "potpourri3d", "pyFM"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            pass
    from .. import __version__

    info = {
        "hostname": platform.node(), "platform": platform.platform(), "python": platform.python_version(),
        "cpu_model": _cpu_model(), "cpu_count": os.cpu_count(), "ifmatch": __version__, "versions": versions,
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
    }
    torch = sys.modules.get("torch")  # only when a method already imported it (importing it costs seconds)
    if torch is not None:
        try:
            if torch.cuda.is_available():
                info["gpu"] = torch.cuda.get_device_name(0)
        except Exception:  # noqa: BLE001 - optional information only
            pass
    return info


def _finite_mean(xs: Iterable[float]) -> float:
    a = np.array([x for x in xs if x is not None and np.isfinite(x)], dtype=np.float64)
    return float(a.mean()) if len(a) else float("nan")


def _fmt(x: Any, digits: int = 2) -> str:
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}"


def _csv_bytes(header: list[str], rows: list[list[Any]]) -> bytes:
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow(["" if (isinstance(x, float) and not math.isfinite(x)) or x is None else x for x in r])
    return buf.getvalue().encode()


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _jsonable(x: Any) -> Any:  # one implementation for every JSON record of the package
    from ..data.io import jsonable

    return jsonable(x)


def write_curves_figure(path: Path, variant: str, curves: dict[str, tuple[np.ndarray, np.ndarray]]) -> Path:
    """Write one variant's accuracy curves (every method; thresholds on the tables' x 100 scale) to ``path``
    atomically; also used by ``data_scripts/merge_tables.py --curves``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.5, 3.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    try:
        from ..viz.plots import plot_accuracy_curves
    except ImportError:
        plot_accuracy_curves = None
    x100 = {m: (100 * np.asarray(t), np.asarray(f)) for m, (t, f) in curves.items()}  # the tables' scale
    if plot_accuracy_curves is not None:
        plot_accuracy_curves(x100, ax=ax)
    else:
        for name, (t, f) in x100.items():
            ax.plot(t, 100 * f, label=name)
        ax.set_xlabel("geodesic error (x 100 / sqrt(area))")
        ax.set_ylabel("% correspondences")
        ax.set_ylim(0, 100)
        ax.grid(alpha=0.3)
        if curves:
            ax.legend(loc="lower right")
    ax.set_title(variant)
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(path, buf.getvalue())


# ----------------------------------------------------------------------------------------------------------
# The runner
# ----------------------------------------------------------------------------------------------------------
def evaluate_benchmark(
    benchmark_dir: str | os.PathLike,
    methods: dict[str, Callable],
    out_dir: str | os.PathLike,
    *,
    clean_dir: str | os.PathLike | None = None,
    pairs: str | int = "consecutive",
    progress: bool = True,
    seed: int = 0,
    variants: Sequence[str] | None = None,
    part_to_whole: Sequence[str] = PART_TO_WHOLE_VARIANTS,
    mesh_only: Sequence[str] = MESH_ONLY_METHODS,
    keypoints: str = "auto",
    geodesic_method: str = "heat",
    notes: Sequence[str] = (),
    command: Sequence[str] | None = None,
) -> BenchmarkResults:
    """Run every method on the pairs of every variant and write the result files (module docstring).

    Parameters
    ----------
    benchmark_dir : folder
        Written by ``ifmatch data variants`` (``variants.json``).
    methods : dict name -> callable
        ``fn(src: Shape, tgt: Shape) -> p2p_src_to_tgt`` ((n_src,) int, indices into the target's points,
        -1 = no prediction), or an object with ``.match(src, tgt)`` returning a result with
        ``p2p_src_to_tgt`` and ``outlier`` (optionally as ``(result, timings)``). A method that raises on a
        pair is recorded as failed for that pair (with the message) and the run goes on. Shapes handed to
        methods are named ``"<variant>/<shape>"``; clean part-to-whole targets keep their file stem.
    out_dir : folder
        Receives the output files (created).
    clean_dir : folder, optional
        The humans folder with ``meshes/<shape>.ply`` (and ``keypoints.npz``). Default: each entry's
        ``source`` path in ``variants.json`` (tried as given, then relative to the benchmark folder).
    pairs : "consecutive", "all" or int
        See :func:`make_pairs`.
    progress : bool
        tqdm bar over the (variant, pair) jobs.
    seed : int
        For sampling ``pairs`` when it is an int (recorded).
    variants : list of str, optional
        Subset of the variants in the index (default all, in index order).
    part_to_whole : variant names
        Evaluated with the clean full mesh as target.
    mesh_only : method names
        Not run ("*") where a shape of the pair is a point cloud.
    keypoints : {"auto", "all", "none"}
        ``auto``: keypoint error on variants whose entries carry keypoints (depth_scan); ``all``: also on every
        other variant when the humans folder has ``keypoints.npz``; ``none``: never.
    geodesic_method : {"heat", "exact"}
        Passed to :class:`~ifmatch.eval.geodesics.GeodesicDistances` ("exact" is for tiny test meshes).
    notes : list of str
        Extra lines for table.md and results.json (e.g. a method that was skipped).
    command : list of str, optional
        The command line to record (default ``sys.argv``).

    Returns
    -------
    BenchmarkResults
    """
    from .geodesics import GeodesicDistances
    from .metrics import evaluate_pair, keypoint_error

    t_start = time.perf_counter()
    bdir = Path(benchmark_dir)
    out = Path(out_dir)
    cdir = Path(clean_dir) if clean_dir is not None else None
    if not methods:
        raise InputError("no methods to evaluate")
    for name, fn in methods.items():
        if not callable(fn) and not hasattr(fn, "match"):
            raise InputError(f"method {name!r} is not callable")
    if keypoints not in ("auto", "all", "none"):
        raise InputError(f"keypoints must be 'auto', 'all' or 'none', got {keypoints!r}")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    index, by_variant = load_benchmark(bdir)
    if variants is not None:
        missing = [v for v in variants if v not in by_variant]
        if missing:
            raise InputError(f"variants {missing} not in {bdir / 'variants.json'} (has {', '.join(by_variant)})")
        by_variant = {v: by_variant[v] for v in variants}

    # Clean meshes (one per body), humans keypoints.
    clean_paths: dict[str, Path] = {}
    for ents in by_variant.values():
        for e in ents:
            if e.shape not in clean_paths:
                clean_paths[e.shape] = _clean_mesh_path(e, bdir, cdir)
    human_kp = _humans_keypoints(clean_paths.values(), cdir) if keypoints != "none" else {}
    clean_cache: dict[str, Shape] = {}

    def clean(shape: str) -> Shape:
        if shape not in clean_cache:
            s = load_shape(clean_paths[shape], allow_cloud=False)
            clean_cache[shape] = s
        return clean_cache[shape]

    # Jobs: (variant, pair index, source entry, target entry), grouped by target body.
    jobs = []
    for v, ents in by_variant.items():
        for k, (i, j) in enumerate(make_pairs(len(ents), pairs, seed)):
            jobs.append((v, k, ents[i], ents[j]))
    order = {s: n for n, s in enumerate(clean_paths)}
    jobs.sort(key=lambda j: (order[j[3].shape], list(by_variant).index(j[0]), j[1]))
    remaining_per_target: dict[str, int] = {}
    for j in jobs:
        remaining_per_target[j[3].shape] = remaining_per_target.get(j[3].shape, 0) + 1

    shape_cache: dict[tuple[str, str], tuple[Shape, np.ndarray]] = {}

    def variant_shape(e: _Entry) -> tuple[Shape, np.ndarray]:
        key = (e.variant, e.shape)
        if key not in shape_cache:
            s = load_shape(e.file)
            if (e.kind == "mesh") != s.is_mesh:
                raise InputError(f"{e.file}: index says {e.kind} but the file holds a "
                                 f"{'mesh' if s.is_mesh else 'cloud'}")
            s.name = f"{e.variant}/{e.shape}"
            shape_cache[key] = (s, _load_gt(e.gt, s.n_vertices))
        return shape_cache[key]

    def entry_keypoints(e: _Entry) -> tuple[np.ndarray, np.ndarray | None] | None:
        if e.keypoints is not None and e.keypoints.is_file():
            with np.load(e.keypoints) as z:
                kp = np.asarray(z["keypoints"], dtype=np.float64).copy()
                vis = np.asarray(z["visible"], dtype=bool) if "visible" in z.files else None
            return kp, vis
        if e.shape in human_kp:
            return human_kp[e.shape].copy(), None
        return None

    from tqdm.auto import tqdm

    geodesics: dict[str, GeodesicDistances] = {}
    rows: list[dict] = []
    curve_counts: dict[tuple[str, str], list] = {}
    bar = tqdm(total=len(jobs), desc="evaluate", unit="pair", disable=not progress)
    for v, k, es, et in jobs:
        bar.set_postfix_str(f"{v} {es.shape}->{et.shape}", refresh=False)
        ptw = v in part_to_whole
        src, src_gt = variant_shape(es)
        tgt_clean = clean(et.shape)
        if ptw:
            tgt, tgt_gt = tgt_clean, None
        else:
            tgt, tgt_gt = variant_shape(et)
        if et.shape not in geodesics:
            geodesics[et.shape] = GeodesicDistances(tgt_clean.vertices, tgt_clean.faces, method=geodesic_method)
        geo = geodesics[et.shape]
        if src_gt.size and src_gt.max() >= tgt_clean.n_vertices:
            raise InputError(f"{es.gt}: gt reaches vertex {src_gt.max()}, the clean target mesh "
                             f"{et.shape!r} has {tgt_clean.n_vertices} (not one topology?)")
        kp_pair = None
        if keypoints == "all" or (keypoints == "auto" and es.keypoints is not None):
            ks, kt = entry_keypoints(es), (None if ptw else entry_keypoints(et))
            if ptw and et.shape in human_kp:
                kt = (human_kp[et.shape].copy(), None)
            if ks is not None and kt is not None and len(ks[0]) == len(kt[0]):
                kp_src = ks[0]
                if ks[1] is not None:
                    kp_src[~ks[1]] = np.nan  # the scan does not see it: no neighbourhood to take
                kp_pair = (kp_src, kt[0])
        n_evaluable = int((src_gt >= 0).sum())
        has_clutter = bool((src_gt < 0).any())
        for name, fn in methods.items():
            row = {f: None for f in ROW_FIELDS}
            row.update(variant=v, method=name, pair=k, source=es.shape, target=et.shape,
                       mode="part-to-whole" if ptw else "corrupted-to-corrupted",
                       n_points=src.n_vertices, n_evaluable=n_evaluable)
            if _is_mesh_only(name, fn, mesh_only) and (src.is_cloud or tgt.is_cloud):
                row.update(status=NOT_APPLICABLE, message="needs meshes; this pair has a point cloud")
                rows.append(row)
                continue
            t0 = time.perf_counter()
            try:
                p2p, outlier, own_t = _call_method(fn, src, tgt)
            except Exception as exc:  # noqa: BLE001 - one failing pair must not end a long benchmark run
                first = (str(exc).strip().splitlines() or [""])[0]
                row.update(status="failed", seconds=time.perf_counter() - t0, message=f"{type(exc).__name__}: {first}")
                warnings.warn(f"{name} failed on {v} {es.shape}->{et.shape}: {row['message']}", stacklevel=2)
                rows.append(row)
                continue
            row["seconds"] = time.perf_counter() - t0
            res = evaluate_pair(p2p, src_gt, tgt_gt, tgt_clean.vertices, tgt_clean.faces, geo,
                                tgt_points=tgt.vertices)
            e = res.errors
            row.update(status="ok", n_evaluated=int(len(e)), n_no_gt=res.n_no_gt, n_no_pred=res.n_no_pred,
                       n_pred_on_clutter=res.n_pred_on_clutter,
                       coverage=len(e) / n_evaluable if n_evaluable else float("nan"),
                       error_x100=float(100 * e.mean()) if len(e) else float("nan"),
                       median_error_x100=float(100 * np.median(e)) if len(e) else float("nan"))
            cc = curve_counts.setdefault((v, name), [np.zeros(len(CURVE_THRESHOLDS), np.int64), 0, 0.0])
            cc[0] += np.searchsorted(np.sort(e), CURVE_THRESHOLDS, side="right")
            cc[1] += len(e)
            cc[2] += float(e.sum())
            if kp_pair is not None:
                kerr = keypoint_error(src.vertices, kp_pair[0], p2p, tgt.vertices, kp_pair[1])
                ok = np.isfinite(kerr)
                if ok.any():
                    row["keypoint_error"] = float(kerr[ok].mean())
                    row["keypoint_error_x100"] = float(100 * kerr[ok].mean() / np.sqrt(geo.area))
                row["n_keypoints"] = int(ok.sum())
            if outlier is not None and has_clutter:
                c = outlier_flag_counts(outlier, src_gt)
                p, r = _precision_recall(c)
                row.update(outlier_tp=c["tp"], outlier_fp=c["fp"], outlier_fn=c["fn"], outlier_tn=c["tn"],
                           outlier_precision=p, outlier_recall=r)
            if own_t:
                row["method_timings"] = json.dumps(_jsonable(own_t), separators=(",", ":"))
            rows.append(row)
        remaining_per_target[et.shape] -= 1
        if remaining_per_target[et.shape] == 0:
            geodesics.pop(et.shape, None)  # its pairs are done: release the cached rows
        bar.update(1)
    bar.close()

    rows.sort(key=lambda r: (list(by_variant).index(r["variant"]), list(methods).index(r["method"]), r["pair"]))
    summary = _summarise(rows, by_variant, methods, curve_counts)
    curves = {v: {m: (CURVE_THRESHOLDS.copy(), cc[0] / cc[1]) for (vv, m), cc in curve_counts.items()
                  if vv == v and cc[1] > 0} for v in by_variant}
    all_notes = list(notes) + [
        "error: mean over pairs of the per-pair mean geodesic error / sqrt(area of the clean target mesh), x 100.",
        "seconds per pair: amortised (learned matchers cache each shape's fit: the first pair with a shape pays "
        "for its fit, later pairs reuse it).",
        "* = the method needs meshes and the variant has point clouds (as in the paper).",
        f"part-to-whole variants (partial source -> full clean target): {', '.join(part_to_whole) or 'none'}.",
        "predictions onto clutter/outlier target points are charged through their nearest clean target vertex.",
    ]
    meta = {
        "command": list(sys.argv if command is None else command),
        "benchmark_dir": str(bdir.resolve()), "clean_dir": str(cdir.resolve()) if cdir else None,
        "benchmark_seed": index.get("seed"), "benchmark_overrides": index.get("overrides"),
        "pairs": pairs, "seed": int(seed), "methods": list(methods), "variants": list(by_variant),
        "part_to_whole": list(part_to_whole), "mesh_only": list(mesh_only), "keypoints": keypoints,
        "geodesic_method": geodesic_method, "n_jobs": len(jobs),
        "clean_meshes": {s: str(p) for s, p in clean_paths.items()},
        "machine": machine_info(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "seconds_total": None, "notes": all_notes,
    }
    results = BenchmarkResults(rows=rows, summary=summary, curves=curves, meta=meta, out_dir=out)
    meta["seconds_total"] = time.perf_counter() - t_start
    _write_outputs(results, list(by_variant), list(methods))
    return results


def _summarise(rows, by_variant, methods, curve_counts) -> dict:
    summary: dict[str, dict[str, dict]] = {}
    for v in by_variant:
        summary[v] = {}
        for m in methods:
            rs = [r for r in rows if r["variant"] == v and r["method"] == m]
            ok = [r for r in rs if r["status"] == "ok"]
            na = [r for r in rs if r["status"] == NOT_APPLICABLE]
            failed = [r for r in rs if r["status"] == "failed"]
            if rs and len(na) == len(rs):
                status = NOT_APPLICABLE
            elif not ok:
                status = "failed"
            else:
                status = "ok"
            cc = curve_counts.get((v, m))
            s = {
                "status": status, "n_pairs": len(rs), "n_ok": len(ok), "n_failed": len(failed),
                "n_not_applicable": len(na),
                "mean_error_x100": _finite_mean(r["error_x100"] for r in ok),
                "pooled_error_x100": float(100 * cc[2] / cc[1]) if cc and cc[1] else float("nan"),
                "seconds_per_pair": _finite_mean(r["seconds"] for r in ok),
                "seconds_total": float(sum(r["seconds"] for r in ok)),
                "coverage": (sum(r["n_evaluated"] for r in ok) / max(1, sum(r["n_evaluable"] for r in ok)))
                if ok else float("nan"),
                "n_pred_on_clutter": int(sum(r["n_pred_on_clutter"] for r in ok)),
                "failures": sorted({r["message"] for r in failed}),
            }
            kp = [r for r in ok if r["keypoint_error"] is not None]
            if kp:
                s["keypoint_error"] = _finite_mean(r["keypoint_error"] for r in kp)
                s["keypoint_error_x100"] = _finite_mean(r["keypoint_error_x100"] for r in kp)
                s["n_keypoint_pairs"] = len(kp)
            fl = [r for r in ok if r["outlier_tp"] is not None]
            if fl:
                c = {k: int(sum(r[f"outlier_{k}"] for r in fl)) for k in ("tp", "fp", "fn", "tn")}
                p, rcl = _precision_recall(c)
                s["outlier_flag"] = {**c, "precision": p, "recall": rcl, "n_pairs": len(fl)}
            summary[v][m] = s
    return summary


def _cell(s: dict, key: str, digits: int) -> str:
    if s["status"] == NOT_APPLICABLE:
        return NOT_APPLICABLE
    if s["status"] == "failed":
        return "failed"
    txt = _fmt(s[key], digits)
    if s["n_failed"]:
        txt += f" ({s['n_ok']}/{s['n_ok'] + s['n_failed']} pairs)"
    return txt


def _write_outputs(res: BenchmarkResults, variants: list[str], methods: list[str]) -> None:
    out = res.out_dir
    out.mkdir(parents=True, exist_ok=True)
    files = res.files
    # results.csv
    files["results.csv"] = atomic_write_bytes(
        out / "results.csv", _csv_bytes(ROW_FIELDS, [[r[f] for f in ROW_FIELDS] for r in res.rows]))
    # table.csv / table.md
    header = ["variant", "pairs"] + [f"{m} (err x100)" for m in methods] + [f"{m} (s/pair)" for m in methods]
    trows = []
    for v in variants:
        n = max(s["n_pairs"] for s in res.summary[v].values())
        trows.append([v, str(n)] + [_cell(res.summary[v][m], "mean_error_x100", 2) for m in methods]
                     + [_cell(res.summary[v][m], "seconds_per_pair", 3) for m in methods])
    csv_rows = []
    for v in variants:
        n = max(s["n_pairs"] for s in res.summary[v].values())
        r: list[Any] = [v, n]
        for key in ("mean_error_x100", "seconds_per_pair"):
            for m in methods:
                s = res.summary[v][m]
                r.append(s["status"] if s["status"] != "ok" else round(s[key], 6))
        csv_rows.append(r)
    files["table.csv"] = atomic_write_bytes(out / "table.csv", _csv_bytes(header, csv_rows))
    md = ["# Mean geodesic error x 100 and seconds per pair", "", _md_table(header, trows), ""]
    kp_rows = [[v] + [_fmt(res.summary[v][m].get("keypoint_error_x100"), 2) + " / "
                      + _fmt(res.summary[v][m].get("keypoint_error"), 4)
                      if "keypoint_error" in res.summary[v][m] else "" for m in methods]
               for v in variants if any("keypoint_error" in res.summary[v][m] for m in methods)]
    if kp_rows:
        md += ["## Keypoint error (x100 / sqrt(area)  /  raw, shape units)", "",
               _md_table(["variant"] + methods, kp_rows), ""]
    md += ["Notes:", ""] + [f"- {n}" for n in res.meta["notes"]]
    failures = [(v, m, res.summary[v][m]["failures"]) for v in variants for m in methods
                if res.summary[v][m]["failures"]]
    md += [f"- {m} failed on {v}: {'; '.join(f)}" for v, m, f in failures]
    files["table.md"] = atomic_write_bytes(out / "table.md", ("\n".join(md) + "\n").encode())
    # outlier flag
    fl = [(v, m, res.summary[v][m]["outlier_flag"]) for v in variants for m in methods
          if "outlier_flag" in res.summary[v][m]]
    if fl:
        h = ["variant", "method", "precision", "recall", "tp", "fp", "fn", "pairs"]
        body = [[v, m, _fmt(f["precision"], 3), _fmt(f["recall"], 3), str(f["tp"]), str(f["fp"]), str(f["fn"]),
                 str(f["n_pairs"])] for v, m, f in fl]
        text = ("# Outlier flag against gt == -1 (clutter / outlier points), pooled over pairs\n\n"
                + _md_table(h, body) + "\n")
        files["outlier_flag.md"] = atomic_write_bytes(out / "outlier_flag.md", text.encode())
        files["outlier_flag.csv"] = atomic_write_bytes(
            out / "outlier_flag.csv",
            _csv_bytes(h, [[v, m, f["precision"], f["recall"], f["tp"], f["fp"], f["fn"], f["n_pairs"]]
                           for v, m, f in fl]))
    # curves
    for v in variants:
        if res.curves.get(v):
            files[f"curves_{v}.png"] = write_curves_figure(out / f"curves_{v}.png", v, res.curves[v])
    files["results.json"] = out / "results.json"
    atomic_write_bytes(out / "results.json", json.dumps(_jsonable(res.to_json()), indent=1).encode())


# ----------------------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------------------
def build_methods(names: Sequence[str], checkpoint: str | os.PathLike | None = None,
                  surface_only_checkpoint: str | os.PathLike | None = None,
                  infer_overrides: Sequence[str] = ()) -> tuple[dict[str, Callable], list[str]]:
    """The methods of ``ifmatch evaluate --methods``, and notes on the ones skipped.

    Parameters
    ----------
    names : method names among ``ifmatch``, ``euclidean``, ``zoomout``, ``surface_only``
    checkpoint : the model for ``ifmatch`` (default: the shipped model)
    surface_only_checkpoint : a model trained with ``--set loss.sdr=0 --set loss.smooth=0 --set loss.vol=0``
        (the "w/o field regularisers", 3D-CODED-like baseline); ``surface_only`` is skipped without it.
    infer_overrides : ``"infer.key=value"`` items for both learned matchers (e.g. ``infer.chamfer_trim=0.1``)

    Returns
    -------
    methods : dict name -> callable
    notes : list of str
    """
    methods: dict[str, Callable] = {}
    notes: list[str] = []
    for n in names:
        if n not in METHOD_CHOICES:
            raise InputError(f"unknown method {n!r}; choose from {', '.join(METHOD_CHOICES)}")
    if len(set(names)) != len(names):
        raise InputError(f"a method is listed twice in {','.join(names)}")
    for n in names:
        if n == "ifmatch":
            from ..match import Matcher

            methods[n] = Matcher(Path(checkpoint) if checkpoint else None, overrides=list(infer_overrides))
        elif n == "euclidean":
            from .baselines import euclidean_nn

            methods[n] = euclidean_nn
        elif n == "zoomout":
            from .baselines import zoomout

            methods[n] = zoomout
        elif n == "surface_only":
            if not surface_only_checkpoint:
                notes.append("surface_only skipped: no --surface-only-checkpoint given (train one with "
                             "--set loss.sdr=0 --set loss.smooth=0 --set loss.vol=0).")
                continue
            from ..match import Matcher

            methods[n] = Matcher(Path(surface_only_checkpoint), overrides=list(infer_overrides))
    if not methods:
        raise InputError("no method left to evaluate (" + " ".join(notes) + ")")
    return methods, notes


def _parse_pairs(text: str) -> str | int:
    t = text.strip()
    if t in ("consecutive", "all"):
        return t
    if t.isdigit() and int(t) > 0:
        return int(t)
    raise argparse.ArgumentTypeError(f"expected 'consecutive', 'all' or a positive integer, got {text!r}")


def _cli(args: argparse.Namespace) -> int:
    names = [s.strip() for s in args.methods.split(",") if s.strip()]
    methods, notes = build_methods(names, args.checkpoint, args.surface_only_checkpoint, args.infer_overrides)
    for n in notes:
        print(f"note: {n}", file=sys.stderr)
    variants = [s.strip() for s in args.variants.split(",") if s.strip()] if args.variants else None
    res = evaluate_benchmark(args.benchmark, methods, args.out, clean_dir=args.clean, pairs=args.pairs,
                             progress=not args.no_progress, seed=args.seed, variants=variants,
                             keypoints=args.keypoints, notes=notes)
    print((res.out_dir / "table.md").read_text())
    print(f"wrote {', '.join(sorted(res.files))} to {res.out_dir}")
    return 0


def add_cli(subparsers: Any) -> None:
    """Register ``ifmatch evaluate`` on the top-level subparsers."""
    p = subparsers.add_parser(
        "evaluate",
        help="run methods on a variants benchmark and write the paper-style tables, curves and results",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Evaluate methods on every variant of a benchmark written by `ifmatch data variants`.\n"
            "Pairs of different test bodies per variant; both shapes corrupted, except part-to-whole\n"
            "(missing_parts: partial source -> clean full target). Error: mean geodesic error on the clean\n"
            "target mesh / sqrt(area), x 100 (Princeton protocol). Writes OUT/results.csv, table.md,\n"
            "table.csv, curves_<variant>.png, outlier_flag.md (when a method flags outliers), results.json."
        ),
        epilog="example:\n  ifmatch evaluate --benchmark data/variants --clean data/humans --out results \\\n"
        "      --methods ifmatch,euclidean,zoomout --pairs 10",
    )
    p.add_argument("--benchmark", required=True, type=Path, metavar="DIR", help="folder with variants.json")
    p.add_argument("--checkpoint", type=Path, default=None, metavar="CKPT",
                   help="model for the 'ifmatch' method (default: the shipped model)")
    p.add_argument("--out", required=True, type=Path, metavar="RESULTS", help="output folder")
    p.add_argument("--methods", default="ifmatch,euclidean,zoomout,surface_only", metavar="A,B",
                   help=f"comma-separated subset of {','.join(METHOD_CHOICES)} (default: all)")
    p.add_argument("--clean", type=Path, default=None, metavar="DIR",
                   help="humans folder with the clean meshes (default: the paths recorded in variants.json)")
    p.add_argument("--pairs", type=_parse_pairs, default="consecutive", metavar="N",
                   help="'consecutive' (default), 'all', or a number of pairs drawn at random per variant")
    p.add_argument("--surface-only-checkpoint", type=Path, default=None, metavar="CKPT",
                   help="model trained with --set loss.sdr=0 --set loss.smooth=0 --set loss.vol=0 "
                   "(the 'surface_only' method; skipped without it)")
    p.add_argument("--variants", default="", metavar="A,B", help="comma-separated subset of variants (default: all)")
    p.add_argument("--keypoints", choices=("auto", "all", "none"), default="auto",
                   help="keypoint error: on variants with keypoints (auto), on all variants (all), or never")
    p.add_argument("--seed", type=int, default=0, help="seed for drawing --pairs N (default 0)")
    p.add_argument("--set", dest="infer_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="inference override for the learned matchers, e.g. --set infer.chamfer_trim=0.1 or "
                   "--set infer.time_budget_s=none (repeatable)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cli)
