"""Which pairs an evaluation scores, against what, and checking every input before the first fit.

A :class:`Plan` lists the jobs (one ordered pair of one variant each, grouped by target shape so that a
target's geodesic distances serve all its pairs and are then released), the clean target meshes and the
files every job depends on. :func:`plan_benchmark` makes one from a folder written by ``ifmatch data
variants``; :func:`ifmatch.eval.dataset_plan.plan_dataset` from a public data set's usual layout.
:func:`load_inputs` then reads every file of the plan (a bad one becomes the reason its pairs are
skipped, not an error that ends the run) and :func:`check_out_dir` checks the output folder, both before
any method runs.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Sequence

import numpy as np

from ..errors import InputError
from ..data.datasets import load_pair_map
from ..data.io import Shape, check_out_not_input, load_shape

__all__ = [
    "PART_TO_WHOLE_VARIANTS",
    "Entry",
    "Item",
    "Job",
    "Plan",
    "Truth",
    "Inputs",
    "load_benchmark",
    "make_pairs",
    "read_pairs_file",
    "plan_benchmark",
    "check_out_dir",
    "load_inputs",
    "load_item",
    "why",
]

#: Variants evaluated part-to-whole: partial source, full clean target mesh.
PART_TO_WHOLE_VARIANTS: tuple[str, ...] = ("missing_parts",)


# ----------------------------------------------------------------------------------------------------------
# Reading the benchmark index
# ----------------------------------------------------------------------------------------------------------
@dataclass
class Entry:
    """One line of ``variants.json`` (paths resolved against the benchmark folder)."""

    variant: str
    shape: str
    file: Path
    gt: Path
    kind: str
    keypoints: Path | None
    source: str | None
    transform: dict | None = None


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


def load_benchmark(benchmark_dir: str | os.PathLike) -> tuple[dict, dict[str, list[Entry]]]:
    """Read ``variants.json``: the raw index and, per variant, its entries in index order.

    Parameters
    ----------
    benchmark_dir : folder written by ``ifmatch data variants``

    Returns
    -------
    index : dict
        The parsed ``variants.json``.
    variants : dict variant name -> list of :class:`Entry` (``shape``, ``file``, ``gt``, ``kind``,
        ``keypoints``, ``source``, ``transform``; paths resolved against ``benchmark_dir``). ``transform``
        (open-world benchmarks, :mod:`ifmatch.data.openworld`): how the file's frame was made from the clean
        mesh's (``x_file = scale * rotation @ x_clean + offset``); None: the file is in the clean frame.
    """
    root = Path(benchmark_dir)
    index = _read_index(root)
    out: dict[str, list[Entry]] = {}
    for i, e in enumerate(index["entries"]):
        try:
            variant, shape, file, gt = e["variant"], e["shape"], e["file"], e["gt"]
        except (KeyError, TypeError):
            raise InputError(f"{root / 'variants.json'}: entry {i} lacks variant/shape/file/gt") from None
        kind = e.get("kind", "mesh")
        if kind not in ("mesh", "cloud"):
            raise InputError(f"{root / 'variants.json'}: entry {i} has kind {kind!r} (expected mesh or cloud)")
        kp = e.get("keypoints")
        tf = e.get("transform")
        if tf is not None and not isinstance(tf, dict):
            raise InputError(f"{root / 'variants.json'}: entry {i} has a transform that is not an object")
        ent = Entry(str(variant), str(shape), root / file, root / gt, kind, root / kp if kp else None,
                    e.get("source"), tf)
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


def read_pairs_file(path: str | os.PathLike) -> list[tuple[str, str]]:
    """Read a pairs file: one ``SOURCE TARGET`` (or ``SOURCE,TARGET``) pair of shape names per line.

    Blank lines and ``#`` comments are skipped; a name may carry its file extension (``tr_reg_080.ply``).

    Returns
    -------
    list of (str, str)
        Shape names (file stems), in file order.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: pairs file not found")
    out = []
    for lineno, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
        s = line.split("#", 1)[0].strip()
        if not s:
            continue
        toks = s.replace(",", " ").replace(";", " ").split()
        if len(toks) != 2:
            raise InputError(f"{p}: line {lineno} is not a pair of shape names: {s[:60]!r}")
        out.append(tuple(_stem(t) for t in toks))
    if not out:
        raise InputError(f"{p}: no pairs in the file")
    return out


def _stem(name: str) -> str:
    for ext in (".ply", ".off", ".obj", ".stl", ".npy", ".xyz", ".pts"):
        if name.lower().endswith(ext):
            return name[: -len(ext)]
    return name


def pair_indices(names: Sequence[str], pairs: str | int | list[tuple[str, str]], seed: int,
                 where: str) -> list[tuple[int, int]]:
    """Pairs as indices into ``names``: :func:`make_pairs` for a keyword/int, or named pairs (each checked)."""
    if not isinstance(pairs, list):
        return make_pairs(len(names), pairs, seed)
    pos = {n: i for i, n in enumerate(names)}
    out = []
    for a, b in pairs:
        for n in (a, b):
            if n not in pos:
                raise InputError(f"pair {a} -> {b} names shape {n!r}, which {where} does not have "
                                 f"({len(names)} shapes, e.g. {', '.join(list(names)[:3])})")
        out.append((pos[a], pos[b]))
    return out


def _clean_mesh_path(entry: Entry, benchmark_dir: Path, clean_dir: Path | None) -> Path:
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


def _humans_keypoints(clean_paths: Iterable[Path], clean_dir: Path | None) -> tuple[dict[str, np.ndarray], Path | None]:
    """keypoints.npz of the humans folder (``clean_dir``, else the folder above the clean meshes' folder)."""
    cands = [clean_dir / "keypoints.npz"] if clean_dir is not None else []
    for p in clean_paths:
        cands += [p.parent.parent / "keypoints.npz", p.parent / "keypoints.npz"]
    for c in dict.fromkeys(cands):
        if c.is_file():
            with np.load(c) as z:
                return {k: np.asarray(z[k], dtype=np.float64) for k in z.files}, c
    return {}, None


def _load_gt(path: Path, n: int) -> np.ndarray:
    if not path.is_file():
        raise InputError(f"{path}: ground-truth file missing")
    try:
        gt = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: not a readable .npy file ({exc})") from None
    if gt.ndim != 1 or not np.issubdtype(gt.dtype, np.integer):
        raise InputError(f"{path}: expected a 1-D integer array, got {gt.dtype} {gt.shape}")
    if len(gt) != n:
        raise InputError(f"{path}: {len(gt)} entries but the geometry has {n} points")
    if gt.size and gt.min() < -1:
        raise InputError(f"{path}: entries below -1")
    return gt.astype(np.int64)


# ----------------------------------------------------------------------------------------------------------
# Plans
# ----------------------------------------------------------------------------------------------------------
@dataclass
class Item:
    """One input shape: the file a method is handed and where its ground truth comes from.

    Attributes
    ----------
    variant, shape : str
        The variant (benchmark) or data set name, and the shape's name (its clean mesh's name).
    file : Path
    kind : "mesh", "cloud" or None (either)
    gt : Path or None
        Benchmark variants: for each point, the clean vertex it came from (-1: clutter/outlier).
    keypoints : Path or None
        ``.npz`` with ``keypoints`` (K, 3) and optionally ``visible`` (K,).
    template_vertices : (T,) int64 array or None
        Data sets with a reference topology: this shape's vertex for each template point.
    files : tuple of Path
        Every file the item's geometry and ground truth come from (for resume keys and the --out check).
    to_clean : FileTransform or None
        The file frame's relation to its clean mesh's frame (open-world benchmarks): the evaluation brings
        the item's points into the clean frame where coordinates are compared with the clean mesh (a
        prediction on an outlier or clutter point is charged through its nearest clean vertex). None: the
        file is in the clean mesh's frame.
    """

    variant: str
    shape: str
    file: Path
    kind: str | None = None
    gt: Path | None = None
    keypoints: Path | None = None
    template_vertices: np.ndarray | None = None
    files: tuple[Path, ...] = ()
    to_clean: Any = None

    def clean_frame(self, points: np.ndarray) -> np.ndarray:
        """(N, 3) points of this item's file -> the frame of its clean mesh."""
        return np.asarray(points, np.float64) if self.to_clean is None else self.to_clean.invert(points)

    @property
    def key(self) -> str:
        return f"{self.variant}/{self.shape}"


@dataclass
class Job:
    """One ordered pair of one variant.

    ``tgt`` is what the method is handed as target; None means the clean mesh of ``target`` itself
    (part-to-whole variants). ``pair_gt``: a per-pair ground-truth map file (SHREC'19).
    """

    variant: str
    k: int
    src: Item
    tgt: Item | None
    target: str
    mode: str
    pair_gt: Path | None = None

    @property
    def files(self) -> tuple[Path, ...]:
        return self.src.files + (self.tgt.files if self.tgt is not None else ()) + \
            ((self.pair_gt,) if self.pair_gt is not None else ())


@dataclass
class Plan:
    """Everything to evaluate, before any file is read.

    Attributes
    ----------
    kind : "benchmark" or "dataset"
    root : Path
        The benchmark folder or the data set's root.
    variants : list of str
        In table order.
    jobs : list of Job
        Grouped by target shape.
    clean_paths : dict shape name -> Path, or the one-line reason the clean mesh is missing
    keypoints : "auto", "all" or "none"
    human_kp : dict shape name -> (K, 3) keypoints of the humans folder (may be empty)
    meta : dict
        What ``results.json`` records about the inputs.
    input_dirs : list of Path
        Input folders, which ``--out`` may not be.
    """

    kind: str
    root: Path
    variants: list[str]
    jobs: list[Job]
    clean_paths: dict[str, Path | str]
    keypoints: str = "none"
    human_kp: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    input_dirs: list[Path] = field(default_factory=list)

    @property
    def input_files(self) -> list[Path]:
        files = {p for j in self.jobs for p in j.files}
        files |= {p for p in self.clean_paths.values() if isinstance(p, Path)}
        return sorted(files)


def _file_transform(entry: Entry, benchmark_dir: Path):
    """The :class:`ifmatch.data.openworld.FileTransform` of an index entry (None without one)."""
    if entry.transform is None:
        return None
    from ifmatch.data.openworld import FileTransform  # only open-world indices carry one

    try:
        return FileTransform.from_json(entry.transform)
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{benchmark_dir / 'variants.json'}: the transform of {entry.variant}/{entry.shape} "
                         f"is malformed ({type(exc).__name__}: {exc})") from None


def group_by_target(jobs: list[Job], targets: Sequence[str], variants: Sequence[str]) -> list[Job]:
    order = {s: n for n, s in enumerate(targets)}
    vorder = {v: n for n, v in enumerate(variants)}
    return sorted(jobs, key=lambda j: (order[j.target], vorder[j.variant], j.k))


def plan_benchmark(
    benchmark_dir: str | os.PathLike,
    *,
    clean_dir: str | os.PathLike | None = None,
    pairs: str | int | list[tuple[str, str]] = "consecutive",
    seed: int = 0,
    variants: Sequence[str] | None = None,
    part_to_whole: Sequence[str] = PART_TO_WHOLE_VARIANTS,
    keypoints: str = "auto",
) -> Plan:
    """The plan of a benchmark folder written by ``ifmatch data variants`` (module docstring of
    :mod:`ifmatch.eval.benchmark` for the protocol).

    Parameters
    ----------
    benchmark_dir : folder with ``variants.json``
    clean_dir : humans folder with ``meshes/<shape>.ply``; default: each entry's recorded ``source``
    pairs : "consecutive", "all", an int (:func:`make_pairs`) or a list of (source, target) shape names
    seed : int
        For drawing an int number of pairs.
    variants : subset of the index's variants (default all, in index order)
    part_to_whole : variants scored with the clean full mesh as target
    keypoints : "auto", "all" or "none"

    Returns
    -------
    Plan
        A clean mesh that cannot be found is recorded as the reason (its pairs are skipped, not an error).
    """
    bdir = Path(benchmark_dir)
    cdir = Path(clean_dir) if clean_dir is not None else None
    if keypoints not in ("auto", "all", "none"):
        raise InputError(f"keypoints must be 'auto', 'all' or 'none', got {keypoints!r}")
    index, by_variant = load_benchmark(bdir)
    if variants is not None:
        missing = [v for v in variants if v not in by_variant]
        if missing:
            raise InputError(f"variants {missing} not in {bdir / 'variants.json'} (has {', '.join(by_variant)})")
        by_variant = {v: by_variant[v] for v in variants}
    clean_paths: dict[str, Path | str] = {}
    for ents in by_variant.values():
        for e in ents:
            if e.shape not in clean_paths:
                try:
                    clean_paths[e.shape] = _clean_mesh_path(e, bdir, cdir)
                except InputError as exc:
                    clean_paths[e.shape] = str(exc)
    found = [p for p in clean_paths.values() if isinstance(p, Path)]
    human_kp, kp_file = _humans_keypoints(found, cdir) if keypoints != "none" else ({}, None)
    jobs = []
    for v, ents in by_variant.items():
        # a file written in a frame of its own (open world) records it in the index: the index is then part
        # of what the item's rows depend on (resume keys)
        items = [Item(v, e.shape, e.file, e.kind, e.gt, e.keypoints, None,
                      (e.file, e.gt) + ((e.keypoints,) if e.keypoints else ())
                      + ((bdir / "variants.json",) if e.transform is not None else ()),
                      _file_transform(e, bdir)) for e in ents]
        ptw = v in part_to_whole
        for k, (i, j) in enumerate(pair_indices([e.shape for e in ents], pairs, seed, f"variant {v!r}")):
            jobs.append(Job(v, k, items[i], None if ptw else items[j], ents[j].shape,
                            "part-to-whole" if ptw else "corrupted-to-corrupted"))
    meta = {
        "benchmark_dir": str(bdir.resolve()), "clean_dir": str(cdir.resolve()) if cdir else None,
        "benchmark_seed": index.get("seed"), "benchmark_overrides": index.get("overrides"),
        "part_to_whole": list(part_to_whole), "keypoints": keypoints,
        "clean_meshes": {s: str(p) for s, p in clean_paths.items()},
    }
    if kp_file is not None:
        meta["keypoints_file"] = str(kp_file)
    dirs = [bdir] + ([cdir] if cdir else []) + sorted({e.file.parent for es in by_variant.values() for e in es}
                                                      | {p.parent for p in found})
    return Plan("benchmark", bdir, list(by_variant), group_by_target(jobs, list(clean_paths), list(by_variant)),
                clean_paths, keypoints, human_kp, meta, dirs)


# ----------------------------------------------------------------------------------------------------------
# The output folder
# ----------------------------------------------------------------------------------------------------------
def check_out_dir(out_dir: str | os.PathLike, plan: Plan | None = None) -> Path:
    """Refuse an output folder that is an input, or that cannot be written, before anything runs.

    Parameters
    ----------
    out_dir : the folder the results go to (created if missing)
    plan : Plan, optional
        Its input folders and files may not be ``out_dir``.

    Returns
    -------
    Path
        ``out_dir``, created, with a probe file written and removed.

    Raises
    ------
    InputError
        ``out_dir`` is a file, equals an input folder or file, or cannot be created or written.
    """
    out = Path(out_dir)
    if plan is not None:  # the package's one check (same file or folder, through links and ..)
        check_out_not_input(out, *plan.input_dirs, *plan.input_files, option="--out")
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=out)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise InputError(f"{out}: cannot write there ({exc.strerror or exc})") from None
    return out


# ----------------------------------------------------------------------------------------------------------
# Reading every input before the first fit
# ----------------------------------------------------------------------------------------------------------
@dataclass
class Truth:
    """What one pair is scored against (:func:`ifmatch.eval.score.score_pair`).

    Benchmark variants: ``src_gt`` (n_src,) clean vertex of each source point (-1: none) and ``tgt_gt``
    (n_tgt,) the same for the target's points, or None when the target is the clean mesh. Data sets:
    ``eval_src`` (E,) source vertices with ground truth and ``eval_tgt`` (E,) their true target vertices.
    ``src_points`` / ``tgt_points``: the source's / target's points in their clean meshes' frame, where
    the file is in a frame of its own (:attr:`Item.to_clean`); None: the shape's own points.
    """

    src_gt: np.ndarray | None = None
    tgt_gt: np.ndarray | None = None
    eval_src: np.ndarray | None = None
    eval_tgt: np.ndarray | None = None
    src_points: np.ndarray | None = None
    tgt_points: np.ndarray | None = None


@dataclass
class Inputs:
    """Every file of a plan, read: shapes by item key, clean meshes by name, keypoints by item key, and
    per job its :class:`Truth` or the one-line reason it is skipped."""

    shapes: dict[str, tuple[Shape, np.ndarray | None]]
    clean: dict[str, Shape]
    keypoints: dict[str, tuple[np.ndarray, np.ndarray | None] | None]
    truths: list[Truth | str]
    bad: dict[str, str]


def why(exc: BaseException) -> str:
    """The one-line reason an input could not be used (an InputError's message, else the exception's type too)."""
    msg = (str(exc).strip().splitlines() or [""])[0]
    return msg if isinstance(exc, InputError) else f"{type(exc).__name__}: {msg}"


def load_item(it: Item, plan_kind: str) -> tuple[Shape, np.ndarray | None]:
    """One item's shape (named by its key) and ground truth (None without), checked against the index."""
    s = load_shape(it.file, allow_cloud=it.kind != "mesh" or plan_kind == "benchmark")
    if it.kind is not None and (it.kind == "mesh") != s.is_mesh:
        raise InputError(f"{it.file}: index says {it.kind} but the file holds a {'mesh' if s.is_mesh else 'cloud'}")
    s.name = it.key
    gt = _load_gt(it.gt, s.n_vertices) if it.gt is not None else None
    if it.template_vertices is not None and it.template_vertices.size and \
            it.template_vertices.max() >= s.n_vertices:
        raise InputError(f"{it.file}: its correspondence file reaches vertex {int(it.template_vertices.max())}, "
                         f"the mesh has {s.n_vertices}")
    return s, gt


def _load_keypoints(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    try:
        with np.load(path, allow_pickle=False) as z:
            kp = np.asarray(z["keypoints"], dtype=np.float64).copy()
            vis = np.asarray(z["visible"], dtype=bool) if "visible" in z.files else None
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: unreadable keypoints ({exc})") from None
    if kp.ndim != 2 or kp.shape[1] != 3 or (vis is not None and vis.shape != (len(kp),)):
        raise InputError(f"{path}: keypoints must be (K, 3) with a (K,) visible mask")
    return kp, vis


def _job_truth(job: Job, inp: Inputs) -> Truth:
    """The ground truth of one job from the loaded files (InputError: why the job cannot be scored)."""
    for it in (job.src, job.tgt):
        if it is not None and it.key in inp.bad:
            raise InputError(inp.bad[it.key])
    if job.target not in inp.clean:
        raise InputError(inp.bad.get(f"clean:{job.target}", f"clean mesh of {job.target!r} not loaded"))
    src, src_gt = inp.shapes[job.src.key]
    tgt_clean = inp.clean[job.target]
    if job.pair_gt is not None:
        m = load_pair_map(job.pair_gt, n_source=src.n_vertices, n_target=tgt_clean.n_vertices)
        return Truth(eval_src=np.arange(src.n_vertices, dtype=np.int64), eval_tgt=m)
    if job.src.template_vertices is not None:
        a, b = job.src.template_vertices, job.tgt.template_vertices
        if b is None or len(a) != len(b):
            raise InputError(f"{job.src.shape} and {job.target}: correspondence files of different lengths "
                             f"({len(a)} and {None if b is None else len(b)})")
        return Truth(eval_src=a, eval_tgt=b)
    if src_gt is not None and src_gt.size and src_gt.max() >= tgt_clean.n_vertices:
        raise InputError(f"{job.src.gt}: gt reaches vertex {src_gt.max()}, the clean target mesh "
                         f"{job.target!r} has {tgt_clean.n_vertices} (not one topology?)")
    tgt_gt = inp.shapes[job.tgt.key][1] if job.tgt is not None else None
    src_pts = job.src.clean_frame(src.vertices) if job.src.to_clean is not None else None
    tgt_pts = None
    if job.tgt is not None and job.tgt.to_clean is not None:
        tgt_pts = job.tgt.clean_frame(inp.shapes[job.tgt.key][0].vertices)
    return Truth(src_gt=src_gt, tgt_gt=tgt_gt, src_points=src_pts, tgt_points=tgt_pts)


def load_inputs(plan: Plan) -> Inputs:
    """Read every file of ``plan`` once; a file that does not load is recorded, not raised.

    Returns
    -------
    Inputs
        ``bad`` maps an item key (or ``"clean:<name>"``) to the one-line reason; every job that needs it
        gets that reason instead of a :class:`Truth`.

    Raises
    ------
    InputError
        When no job at all can be scored (the first reason is given).
    """
    inp = Inputs({}, {}, {}, [], {})
    items = {it.key: it for j in plan.jobs for it in (j.src, j.tgt) if it is not None}
    for key, it in items.items():
        try:
            inp.shapes[key] = load_item(it, plan.kind)
            if plan.keypoints != "none" and it.keypoints is not None and it.keypoints.is_file():
                inp.keypoints[key] = _load_keypoints(it.keypoints)
        except Exception as exc:  # noqa: BLE001 - one bad file must not end the run
            inp.bad[key] = why(exc)
    for name in dict.fromkeys(j.target for j in plan.jobs):
        p = plan.clean_paths.get(name)
        if plan.kind == "dataset" and f"{plan.variants[0]}/{name}" in inp.shapes:
            inp.clean[name] = inp.shapes[f"{plan.variants[0]}/{name}"][0]
            continue
        if plan.kind == "dataset":
            inp.bad[f"clean:{name}"] = inp.bad.get(f"{plan.variants[0]}/{name}", f"{name}: not loaded")
            continue
        try:
            if not isinstance(p, Path):
                raise InputError(p or f"clean mesh of {name!r} not found")
            inp.clean[name] = load_shape(p, allow_cloud=False)
        except Exception as exc:  # noqa: BLE001
            inp.bad[f"clean:{name}"] = why(exc)
    for job in plan.jobs:
        try:
            inp.truths.append(_job_truth(job, inp))
        except Exception as exc:  # noqa: BLE001
            inp.truths.append(why(exc))
    if plan.jobs and all(isinstance(t, str) for t in inp.truths):
        raise InputError(f"no pair can be evaluated: {inp.truths[0]}")
    return inp
