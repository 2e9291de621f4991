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

* **Data sets** (``ifmatch evaluate --dataset {faust,scape,shrec19,smal} --root DIR``,
  :mod:`ifmatch.eval.dataset_plan`): clean meshes in a public data set's usual layout, scored on the
  target mesh itself against the data set's own ground truth (template correspondences or per-pair maps).
* **Bad input files** (unreadable mesh, wrong gt length, missing clean mesh) are found before the first
  method runs (:func:`ifmatch.eval.plan.load_inputs`); every pair that needs one is a ``skipped`` row with
  the reason, and the run goes on. ``--out`` is checked first (writable, not an input).
* **Resume**: each finished (pair, method) row is written to ``OUT/pairs`` as it ends
  (:mod:`ifmatch.eval.store`) and each learned fit to the Fitter's cache (``OUT/fits`` from the command
  line); a rerun into the same folder reuses both, so finished pairs are not redone. Ctrl-C writes the
  partial tables of what is done (:class:`EvaluationInterrupted`; the command exits 130).

Outputs in ``out_dir`` (:mod:`ifmatch.eval.tables`): ``results.csv`` (one row per variant x method x pair,
plus any extra per-pair fields a method returns), ``table.md`` / ``table.csv`` (rows: variants; columns:
methods, mean error x 100, then seconds per pair), ``curves_<variant>.png``, ``outlier_flag.md`` / ``.csv``
(when there is a flag to score), ``results.json`` (everything, with the command line, seed, package version
and machine).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
from tqdm.auto import tqdm

from ..config import REFINE_OVERRIDES, ZOOMOUT_OVERRIDES, flag_overrides
from ..errors import InputError
from .dataset_plan import DATASET_CHOICES, plan_dataset
from .geodesics import GeodesicDistances
from .machine import machine_info
from .plan import (
    PART_TO_WHOLE_VARIANTS,
    Inputs,
    Job,
    Plan,
    Truth,
    check_out_dir,
    load_benchmark,
    load_inputs,
    load_item,
    make_pairs,
    plan_benchmark,
    read_pairs_file,
    why,
)
from .baselines import euclidean_nn, zoomout
from .score import (
    CURVE_THRESHOLDS,
    MESH_ONLY_METHODS,
    NOT_APPLICABLE,
    SKIPPED,
    job_keypoints,
    new_row,
    outlier_flag_counts,
    score_pair,
)
from .store import RowStore, method_signature
from .tables import choose_baselines, pair_statistics, summarise, write_curves_figure, write_outputs

__all__ = [
    "PART_TO_WHOLE_VARIANTS",
    "MESH_ONLY_METHODS",
    "METHOD_CHOICES",
    "BenchmarkResults",
    "EvaluationInterrupted",
    "load_benchmark",
    "make_pairs",
    "outlier_flag_counts",
    "evaluate_benchmark",
    "evaluate_dataset",
    "run_plan",
    "machine_info",
    "build_methods",
    "write_curves_figure",
    "add_cli",
]

METHOD_CHOICES = ("ifmatch", "euclidean", "zoomout", "surface_only")


@dataclass
class BenchmarkResults:
    """Everything :func:`evaluate_benchmark` measured (also written to ``results.json``).

    Attributes
    ----------
    rows : list of dict
        One per variant x method x pair (the columns of ``results.csv``, :data:`~ifmatch.eval.score.ROW_FIELDS`
        plus the methods' extra fields).
    summary : dict variant -> method -> dict
        ``status`` ("ok", "*" not applicable, "failed", "skipped", "not run"), ``n_pairs``, ``n_ok``,
        ``n_failed``, ``mean_error_x100`` (mean over pairs), ``pooled_error_x100`` (mean over points),
        ``seconds_per_pair`` (amortised), ``coverage``, keypoint and outlier-flag numbers where measured.
    curves : dict variant -> method -> (thresholds (T,), fractions (T,))
        Pooled accuracy curves; thresholds in normalised error (not x 100; the figures show x 100).
    meta : dict
        Command line, seed, machine, benchmark, methods, notes.
    out_dir : Path
    files : dict name -> Path
        The files written.
    stats : dict
        Statistics over pairs and paired differences (:func:`ifmatch.eval.tables.pair_statistics`).
    """

    rows: list[dict]
    summary: dict[str, dict[str, dict]]
    curves: dict[str, dict[str, tuple[np.ndarray, np.ndarray]]]
    meta: dict
    out_dir: Path
    files: dict[str, Path] = field(default_factory=dict)
    stats: dict = field(default_factory=dict)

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
            "stats": self.stats,
        }


class EvaluationInterrupted(KeyboardInterrupt):
    """Ctrl-C during an evaluation, after the partial tables were written; ``results`` holds them."""

    def __init__(self, results: BenchmarkResults, done: int, total: int):
        super().__init__(f"interrupted after {done} of {total} pairs: wrote the partial table to "
                         f"{results.out_dir / 'table.md'}; rerun the same command to resume")
        self.results = results


# ----------------------------------------------------------------------------------------------------------
# The runner
# ----------------------------------------------------------------------------------------------------------
def _check_methods(methods: dict[str, Callable]) -> None:
    if not methods:
        raise InputError("no methods to evaluate")
    for name, fn in methods.items():
        if not callable(fn) and not hasattr(fn, "match"):
            raise InputError(f"method {name!r} is not callable")


def evaluate_benchmark(
    benchmark_dir: str | os.PathLike,
    methods: dict[str, Callable],
    out_dir: str | os.PathLike,
    *,
    clean_dir: str | os.PathLike | None = None,
    pairs: str | int | list[tuple[str, str]] = "consecutive",
    progress: bool = True,
    seed: int = 0,
    variants: Sequence[str] | None = None,
    part_to_whole: Sequence[str] = PART_TO_WHOLE_VARIANTS,
    mesh_only: Sequence[str] = MESH_ONLY_METHODS,
    keypoints: str = "auto",
    geodesic_method: str = "heat",
    notes: Sequence[str] = (),
    command: Sequence[str] | None = None,
    resume: bool = True,
    baselines: Sequence[str] | None = None,
    n_bootstrap: int = 10_000,
    bootstrap_seed: int = 0,
    eval_points: int | None = None,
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
        Receives the output files (created; refused if it is an input or cannot be written).
    clean_dir : folder, optional
        The humans folder with ``meshes/<shape>.ply`` (and ``keypoints.npz``). Default: each entry's
        ``source`` path in ``variants.json`` (tried as given, then relative to the benchmark folder).
    pairs : "consecutive", "all", int, or a list of (source, target) shape names
        See :func:`make_pairs` and :func:`ifmatch.eval.plan.read_pairs_file`.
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
    resume : bool
        Reuse the rows an earlier run stored in ``out_dir/pairs`` when their key matches (default).
    baselines : method names, optional
        Compared against in the paired differences (default :func:`ifmatch.eval.tables.choose_baselines`).
    n_bootstrap, bootstrap_seed : int
        Resamples and seed of the bootstrap intervals.
    eval_points : int, optional
        Score each pair at a fixed random subset of its target's vertices (``--eval-points``; default all).

    Returns
    -------
    BenchmarkResults

    Raises
    ------
    EvaluationInterrupted
        On Ctrl-C, after writing the tables of the pairs done so far.
    """
    t_start = time.perf_counter()
    _check_methods(methods)
    plan = plan_benchmark(benchmark_dir, clean_dir=clean_dir, pairs=pairs, seed=seed, variants=variants,
                          part_to_whole=part_to_whole, keypoints=keypoints)
    return run_plan(plan, methods, out_dir, progress=progress, mesh_only=mesh_only,
                    geodesic_method=geodesic_method, notes=notes, command=command, resume=resume,
                    run_meta={"pairs": pairs, "seed": int(seed)}, t_start=t_start, baselines=baselines,
                    n_bootstrap=n_bootstrap, bootstrap_seed=bootstrap_seed, eval_points=eval_points)


def evaluate_dataset(
    dataset: str,
    root: str | os.PathLike,
    methods: dict[str, Callable],
    out_dir: str | os.PathLike,
    *,
    pairs: str | int | list[tuple[str, str]] | None = None,
    split: str = "test",
    seed: int = 0,
    progress: bool = True,
    mesh_only: Sequence[str] = MESH_ONLY_METHODS,
    geodesic_method: str = "heat",
    notes: Sequence[str] = (),
    command: Sequence[str] | None = None,
    resume: bool = True,
    baselines: Sequence[str] | None = None,
    n_bootstrap: int = 10_000,
    bootstrap_seed: int = 0,
    eval_points: int | None = None,
) -> BenchmarkResults:
    """Like :func:`evaluate_benchmark` on a public data set in its usual layout
    (:func:`ifmatch.eval.dataset_plan.plan_dataset`: ``dataset``, ``root``, ``pairs``, ``split``)."""
    t_start = time.perf_counter()
    _check_methods(methods)
    plan = plan_dataset(dataset, root, pairs=pairs, split=split, seed=seed)
    return run_plan(plan, methods, out_dir, progress=progress, mesh_only=mesh_only,
                    geodesic_method=geodesic_method, notes=notes, command=command, resume=resume,
                    run_meta={"pairs": pairs if pairs is not None else plan.meta["default_pairs"],
                              "seed": int(seed)}, t_start=t_start, baselines=baselines,
                    n_bootstrap=n_bootstrap, bootstrap_seed=bootstrap_seed, eval_points=eval_points)


@dataclass
class _Run:
    """What a run has produced so far (kept when it is interrupted)."""

    rows: list[dict] = field(default_factory=list)
    curve_counts: dict[tuple[str, str], list] = field(default_factory=dict)
    n_done: int = 0


def _run_job(job: Job, truth: Truth, plan: Plan, inp: Inputs, methods: dict[str, Callable], sigs: dict[str, str],
             store: RowStore, run: _Run, geodesics: dict, mesh_only: Sequence[str], geodesic_method: str,
             eval_points: int | None = None) -> None:
    """Every method on one pair: a stored row when its key matches, else :func:`score_pair` (then stored)."""
    src = inp.shapes[job.src.key][0]
    tgt_clean = inp.clean[job.target]
    tgt = tgt_clean if job.tgt is None else inp.shapes[job.tgt.key][0]
    kp_pair = job_keypoints(job, plan, inp)
    extra = tuple(p for p in (plan.clean_paths.get(job.target),) if isinstance(p, Path))
    if kp_pair is not None and plan.meta.get("keypoints_file"):
        extra += (Path(plan.meta["keypoints_file"]),)

    def geo() -> GeodesicDistances:
        if job.target not in geodesics:
            geodesics[job.target] = GeodesicDistances(tgt_clean.vertices, tgt_clean.faces, method=geodesic_method)
        return geodesics[job.target]

    for name, fn in methods.items():
        key = store.key(job, name, sigs[name], extra)
        hit = store.get(job, name, key)
        if hit is not None:
            row, curve = hit
        else:
            row, curve = score_pair(name, fn, job, src, tgt, tgt_clean, truth, geo, kp_pair, mesh_only,
                                    eval_points=eval_points)
            if row["status"] == "ok":
                store.put(job, name, key, row, curve)
        run.rows.append(row)
        if curve is not None:
            cc = run.curve_counts.setdefault((job.variant, name), [np.zeros(len(CURVE_THRESHOLDS), np.int64), 0, 0.0])
            cc[0] += curve[0]
            cc[1] += curve[1]
            cc[2] += curve[2]


def _run_jobs(plan: Plan, inp: Inputs, methods: dict[str, Callable], store: RowStore, run: _Run, *,
              mesh_only: Sequence[str], geodesic_method: str, progress: bool,
              eval_points: int | None = None) -> None:
    """The jobs in plan order; a target's geodesic distances are released once its pairs are done."""
    sigs = {name: method_signature(fn) for name, fn in methods.items()}
    remaining = Counter(j.target for j in plan.jobs)
    geodesics: dict[str, GeodesicDistances] = {}
    bar = tqdm(total=len(plan.jobs), desc="evaluate", unit="pair", disable=not progress)
    try:
        for job, truth in zip(plan.jobs, inp.truths):
            bar.set_postfix_str(f"{job.variant} {job.src.shape}->{job.target}", refresh=False)
            if isinstance(truth, str):  # a bad input file: every method's row says why
                for name in methods:
                    row = new_row(job, name)
                    row.update(status=SKIPPED, message=truth)
                    run.rows.append(row)
            else:
                _run_job(job, truth, plan, inp, methods, sigs, store, run, geodesics, mesh_only, geodesic_method,
                         eval_points)
            remaining[job.target] -= 1
            if remaining[job.target] == 0:
                geodesics.pop(job.target, None)  # its pairs are done: release the cached rows
            run.n_done += 1
            bar.update(1)
    finally:
        bar.close()


def _notes(plan: Plan, notes: Sequence[str], store: RowStore, run: _Run, interrupted: bool) -> list[str]:
    out = list(notes) + [
        "error: mean over pairs of the per-pair mean geodesic error / sqrt(area of the clean target mesh), x 100.",
        "seconds per pair: amortised (learned matchers cache each shape's fit: the first pair with a shape pays "
        "for its fit, later pairs reuse it).",
        "* = the method needs meshes and the variant has point clouds (as in the paper).",
    ]
    if plan.kind == "benchmark":
        out += [f"part-to-whole variants (partial source -> full clean target): "
                f"{', '.join(plan.meta['part_to_whole']) or 'none'}.",
                "predictions onto clutter/outlier target points are charged through their nearest clean target "
                "vertex (in the clean mesh's frame: a file's stored transform, if any, is undone first)."]
    else:
        out += plan.meta.get("notes", [])
    if store.n_reused:
        out.append(f"{store.n_reused} rows reused from an earlier run ({store.folder}); their seconds are "
                   "those of that run.")
    if interrupted:
        out.append(f"INTERRUPTED after {run.n_done} of {len(plan.jobs)} pairs: a partial table; rerun the same "
                   "command to resume.")
    return out


def _finish(plan: Plan, methods: dict[str, Callable], out: Path, run: _Run, meta: dict, t_start: float,
            stats_opts: dict) -> BenchmarkResults:
    variants, names = plan.variants, list(methods)
    vi, mi = {v: i for i, v in enumerate(variants)}, {m: i for i, m in enumerate(names)}
    rows = sorted(run.rows, key=lambda r: (vi[r["variant"]], mi[r["method"]], r["pair"]))
    summary = summarise(rows, variants, names, run.curve_counts)
    curves = {v: {m: (CURVE_THRESHOLDS.copy(), cc[0] / cc[1]) for (vv, m), cc in run.curve_counts.items()
                  if vv == v and cc[1] > 0} for v in variants}
    stats = pair_statistics(rows, variants, names, **stats_opts)
    results = BenchmarkResults(rows=rows, summary=summary, curves=curves, meta=meta, out_dir=out, stats=stats)
    meta["seconds_total"] = time.perf_counter() - t_start
    write_outputs(results, variants, names)
    return results


def run_plan(plan: Plan, methods: dict[str, Callable], out_dir: str | os.PathLike, *, progress: bool = True,
             mesh_only: Sequence[str] = MESH_ONLY_METHODS, geodesic_method: str = "heat",
             notes: Sequence[str] = (), command: Sequence[str] | None = None, resume: bool = True,
             run_meta: dict | None = None, t_start: float | None = None, baselines: Sequence[str] | None = None,
             n_bootstrap: int = 10_000, bootstrap_seed: int = 0,
             eval_points: int | None = None) -> BenchmarkResults:
    """Check ``out_dir`` and every input, run the plan's jobs (resuming stored rows), write the outputs.

    See :func:`evaluate_benchmark` for the parameters; ``run_meta`` adds ``pairs`` and ``seed`` to the record;
    ``eval_points``: score each pair at a fixed subset of its target's vertices
    (:func:`ifmatch.eval.score.eval_vertex_subset`; default every point).
    """
    t_start = time.perf_counter() if t_start is None else t_start
    started = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    _check_methods(methods)
    stats_opts = {"baselines": None if baselines is None else list(baselines), "n_boot": int(n_bootstrap),
                  "seed": int(bootstrap_seed)}
    choose_baselines(list(methods), stats_opts["baselines"])  # a bad name fails now, not after the run
    out = check_out_dir(out_dir, plan)
    inp = load_inputs(plan)
    protocol = {"geodesic_method": geodesic_method, "keypoints": plan.keypoints}
    if eval_points is not None:  # only when set, so rows stored by a full-protocol run keep their keys
        protocol["eval_points"] = int(eval_points)
    store = RowStore(out / "pairs", protocol, resume=resume)
    run = _Run()
    interrupted = False
    try:
        _run_jobs(plan, inp, methods, store, run, mesh_only=mesh_only, geodesic_method=geodesic_method,
                  progress=progress, eval_points=eval_points)
    except KeyboardInterrupt:
        interrupted = True
    inputs = {k: v for k, v in plan.meta.items() if k not in ("part_to_whole", "keypoints", "clean_meshes",
                                                               "notes", "default_pairs", "keypoints_file")}
    meta = {
        "command": list(sys.argv if command is None else command), **inputs, **(run_meta or {}),
        "methods": list(methods), "variants": list(plan.variants),
        **({"part_to_whole": plan.meta["part_to_whole"]} if plan.kind == "benchmark" else {}),
        "mesh_only": list(mesh_only), "keypoints": plan.keypoints, "geodesic_method": geodesic_method,
        "eval_points": eval_points, "n_jobs": len(plan.jobs), "clean_meshes": plan.meta["clean_meshes"],
        "machine": machine_info(), "started": started, "seconds_total": None,
        "notes": _notes(plan, notes, store, run, interrupted),
    }
    if store.n_reused:
        meta["resumed_rows"] = store.n_reused
    if interrupted:
        meta["interrupted"] = {"pairs_done": run.n_done, "pairs_total": len(plan.jobs)}
    results = _finish(plan, methods, out, run, meta, t_start, stats_opts)
    if interrupted:
        raise EvaluationInterrupted(results, run.n_done, len(plan.jobs))
    return results


# ----------------------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------------------
def _check_method_names(names: Sequence[str]) -> None:
    for n in names:
        if n not in METHOD_CHOICES:
            raise InputError(f"unknown method {n!r}; choose from {', '.join(METHOD_CHOICES)}")
    if len(set(names)) != len(names):
        raise InputError(f"a method is listed twice in {','.join(names)}")


def build_methods(names: Sequence[str], checkpoint: str | os.PathLike | None = None,
                  surface_only_checkpoint: str | os.PathLike | None = None,
                  infer_overrides: Sequence[str] = (),
                  cache_dir: str | os.PathLike | None = None) -> tuple[dict[str, Callable], list[str]]:
    """The methods of ``ifmatch evaluate --methods``, and notes on the ones skipped.

    Parameters
    ----------
    names : method names among ``ifmatch``, ``euclidean``, ``zoomout``, ``surface_only``
    checkpoint : the model for ``ifmatch`` (default: the shipped model)
    surface_only_checkpoint : a model trained with ``--set loss.sdr=0 --set loss.smooth=0 --set loss.vol=0``
        (the "w/o field regularisers", 3D-CODED-like baseline); ``surface_only`` is skipped without it.
    infer_overrides : ``"infer.key=value"`` items for both learned matchers (e.g. ``infer.chamfer_trim=0.1``)
    cache_dir : folder, optional
        The learned matchers keep their fits there (``<cache_dir>/<method>``), so a rerun does not refit.

    Returns
    -------
    methods : dict name -> callable
    notes : list of str
    """
    from ..match import Matcher  # torch: imported only when methods are built

    _check_method_names(names)
    methods: dict[str, Callable] = {}
    notes: list[str] = []

    def fits(n: str) -> Path | None:
        return Path(cache_dir) / n if cache_dir is not None else None

    for n in names:
        if n == "ifmatch":
            methods[n] = Matcher(Path(checkpoint) if checkpoint else None, overrides=list(infer_overrides),
                                 cache_dir=fits(n))
        elif n == "euclidean":
            methods[n] = euclidean_nn
        elif n == "zoomout":
            methods[n] = zoomout
        elif n == "surface_only":
            if not surface_only_checkpoint:
                notes.append("surface_only skipped: no --surface-only-checkpoint given (train one with "
                             "--set loss.sdr=0 --set loss.smooth=0 --set loss.vol=0).")
                continue
            methods[n] = Matcher(Path(surface_only_checkpoint), overrides=list(infer_overrides), cache_dir=fits(n))
    if not methods:
        raise InputError("no method left to evaluate (" + " ".join(notes) + ")")
    return methods, notes


def _parse_pairs(text: str) -> str | int | Path:
    t = text.strip()
    if t in ("consecutive", "all"):
        return t
    if t.isdigit() and int(t) > 0:
        return int(t)
    if Path(t).is_file():
        return Path(t)
    raise argparse.ArgumentTypeError(f"expected 'consecutive', 'all', a positive integer or an existing pairs "
                                     f"file, got {text!r}")


def _positive_int(text: str) -> int:
    if text.strip().isdigit() and int(text) > 0:
        return int(text)
    raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")


def _plan_from_args(args: argparse.Namespace) -> Plan:
    pairs = read_pairs_file(args.pairs) if isinstance(args.pairs, Path) else args.pairs
    if args.dataset:
        if args.root is None:
            raise InputError("--dataset needs --root DIR (the data set's folder)")
        if args.clean is not None or args.variants:
            raise InputError("--clean and --variants are for --benchmark, not --dataset")
        return plan_dataset(args.dataset, args.root, pairs=pairs, split=args.split, seed=args.seed)
    if args.root is not None:
        raise InputError("--root is for --dataset; a benchmark folder is given with --benchmark")
    variants = [s.strip() for s in args.variants.split(",") if s.strip()] if args.variants else None
    return plan_benchmark(args.benchmark, clean_dir=args.clean, pairs="consecutive" if pairs is None else pairs,
                          seed=args.seed, variants=variants, keypoints=args.keypoints)


def _cli(args: argparse.Namespace) -> int:
    names = [s.strip() for s in args.methods.split(",") if s.strip()]
    _check_method_names(names)
    plan = _plan_from_args(args)
    check_out_dir(args.out, plan)  # before the checkpoints load and long before the first fit
    overrides = flag_overrides(args.fast, args.refine, args.zoomout) + list(args.infer_overrides) \
        + (["infer.orient=canonical"] if args.canonical else [])
    methods, notes = build_methods(names, args.checkpoint, args.surface_only_checkpoint, overrides,
                                   cache_dir=args.out / "fits")
    for n in notes:
        print(f"note: {n}", file=sys.stderr)
    if args.fit_shard is not None:
        return fit_shard(plan, methods, *args.fit_shard, progress=not args.no_progress)
    pairs = args.pairs if args.pairs is not None else plan.meta.get("default_pairs", "consecutive")
    try:
        baselines = [s.strip() for s in args.baselines.split(",") if s.strip()] if args.baselines else None
        res = run_plan(plan, methods, args.out, progress=not args.no_progress, notes=notes, resume=not args.fresh,
                       run_meta={"pairs": str(pairs) if isinstance(pairs, Path) else pairs, "seed": args.seed},
                       baselines=baselines, n_bootstrap=args.bootstrap, eval_points=args.eval_points)
    except EvaluationInterrupted as exc:
        print(f"ifmatch: {exc}", file=sys.stderr)
        return 130
    print((res.out_dir / "table.md").read_text())
    print(f"wrote {', '.join(sorted(res.files))} to {res.out_dir}")
    return 0


def _parse_shard(text: str) -> tuple[int, int]:
    k, sep, n = text.partition("/")
    try:
        k_, n_ = int(k), int(n)
    except ValueError:
        k_, n_ = 0, 0
    if not sep or n_ < 1 or not 1 <= k_ <= n_:
        raise argparse.ArgumentTypeError(f"expected K/N with 1 <= K <= N, got {text!r}")
    return k_, n_


def fit_shard(plan: Plan, methods: dict[str, Callable], k: int, n: int, *, progress: bool = True) -> int:
    """Fit the ``k``-th of ``n`` shares of the plan's input shapes with each learned method, into its fit cache.

    The shapes of every job (sources and targets, sorted by key) are dealt out in turn; ``n`` processes with
    ``k = 1..n`` fit all of them once, and a run of the same command without ``--fit-shard`` then scores
    every pair from the cached fits. Returns the exit status.
    """
    learned = {name: m for name, m in methods.items() if hasattr(m, "fit")}
    if not learned:
        raise InputError("--fit-shard: no learned method among --methods (nothing to fit)")
    items = {it.key: it for j in plan.jobs for it in (j.src, j.tgt) if it is not None}
    keys = sorted(items)[k - 1::n]
    shapes = {}
    for key in keys:  # only this share's files (no clean meshes, no ground truth: the scoring run reads those)
        try:
            shapes[key] = load_item(items[key], plan.kind)[0]
        except Exception as exc:  # noqa: BLE001 - the scoring run records it as a skipped row
            print(f"not fitted: {key}: {why(exc)}")
    for name, m in learned.items():
        for key in tqdm(list(shapes), desc=f"fit {name} {k}/{n}", unit="shape", disable=not progress):
            m.fit(shapes[key])
    print(f"fitted {len(shapes)} of {len(items)} shapes (share {k}/{n}) with {', '.join(learned)}; "
          f"rerun without --fit-shard to score the pairs")
    return 0


def add_cli(subparsers: Any) -> None:
    """Register ``ifmatch evaluate`` on the top-level subparsers."""
    p = subparsers.add_parser(
        "evaluate",
        help="run methods on a variants benchmark or a data set and write the paper-style tables, curves and results",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "Evaluate methods on every variant of a benchmark written by `ifmatch data variants`\n"
            "(--benchmark), or on a public data set in its usual layout (--dataset NAME --root DIR).\n"
            "Pairs of different test bodies per variant; both shapes corrupted, except part-to-whole\n"
            "(missing_parts: partial source -> clean full target). Error: mean geodesic error on the clean\n"
            "target mesh / sqrt(area), x 100 (Princeton protocol). Writes OUT/results.csv, table.md,\n"
            "table.csv, curves_<variant>.png, outlier_flag.md (when a method flags outliers), results.json.\n"
            "Each finished pair is kept in OUT/pairs and each fit in OUT/fits: rerunning the same command\n"
            "resumes (Ctrl-C writes the partial table and exits 130). A bad input file is a skipped row."
        ),
        epilog="examples:\n  ifmatch evaluate --benchmark data/variants --clean data/humans --out results \\\n"
        "      --methods ifmatch,euclidean,zoomout --pairs 10\n"
        "  ifmatch evaluate --dataset faust --root MPI-FAUST --out results/faust --methods ifmatch,euclidean",
    )
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--benchmark", type=Path, metavar="DIR", help="folder with variants.json")
    src.add_argument("--dataset", choices=DATASET_CHOICES, default=None,
                     help="a public data set in its usual layout under --root (FAUST: training/registrations or "
                     "the remeshed shapes/ + corres/; SCAPE remeshed; SHREC'19 models/ + groundtruth/; SMAL "
                     "meshes of one topology)")
    p.add_argument("--root", type=Path, default=None, metavar="DIR", help="the data set's folder (--dataset)")
    p.add_argument("--split", choices=("test", "train", "all"), default="test",
                   help="data set shapes to pair (--dataset; default the usual test split where there is one)")
    p.add_argument("--checkpoint", type=Path, default=None, metavar="CKPT",
                   help="model for the 'ifmatch' method (default: the shipped model)")
    p.add_argument("--out", required=True, type=Path, metavar="RESULTS", help="output folder")
    p.add_argument("--methods", default="ifmatch,euclidean,zoomout,surface_only", metavar="A,B",
                   help=f"comma-separated subset of {','.join(METHOD_CHOICES)} (default: all)")
    p.add_argument("--clean", type=Path, default=None, metavar="DIR",
                   help="humans folder with the clean meshes (default: the paths recorded in variants.json)")
    p.add_argument("--pairs", type=_parse_pairs, default=None, metavar="N|FILE",
                   help="'consecutive' (benchmark default), 'all' (data set default), a number of pairs drawn at "
                   "random per variant, or a file of 'SOURCE TARGET' shape names, one pair per line")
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
    p.add_argument("--canonical", action="store_true",
                   help="the learned matchers take every file's frame as canonical (no orientation search; "
                   "the maps of ifmatch <= 0.2)")
    p.add_argument("--fast", action="store_true",
                   help="the learned matchers fit in about half the time (ifmatch.config.FAST_OVERRIDES; "
                   "--set applies after it)")
    p.add_argument("--refine", action="store_true",
                   help="the learned matchers refine each fit's field after the latent (not in the paper; "
                   + " ".join(REFINE_OVERRIDES) + "; --set applies after it)")
    p.add_argument("--zoomout", action="store_true",
                   help="the learned matchers' mesh-to-mesh maps are refined by ZoomOut (not in the paper; "
                   + " ".join(ZOOMOUT_OVERRIDES) + "; pairs with a point cloud or a partial mesh keep the template "
                   "map)")
    p.add_argument("--fresh", action="store_true",
                   help="recompute every pair even if OUT/pairs holds it from an earlier run (fits in OUT/fits "
                   "are still reused: their cache key covers the checkpoint and config)")
    p.add_argument("--baselines", default="", metavar="A,B",
                   help="methods the others are compared with pair by pair (default: euclidean, zoomout, "
                   "surface_only among the methods)")
    p.add_argument("--eval-points", type=_positive_int, default=None, metavar="N",
                   help="score each pair at the source points whose true vertex lies in a fixed random subset "
                        "of N vertices of the clean target (the same for every method and pair with that "
                        "target): at most N geodesic rows per target instead of one per vertex (default: "
                        "every point, the Princeton protocol)")
    p.add_argument("--bootstrap", type=_positive_int, default=10_000, metavar="N",
                   help="bootstrap resamples of the pairs for the 95%% intervals (default 10000, seed 0)")
    p.add_argument("--fit-shard", type=_parse_shard, default=None, metavar="K/N",
                   help="only fit the K-th of N shares of the input shapes into OUT/fits and stop (run K=1..N "
                   "in N processes, then the same command without it scores every pair from those fits)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=_cli)
