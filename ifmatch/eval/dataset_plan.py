"""Plans for public data sets in their usual layouts (``ifmatch evaluate --dataset NAME --root DIR``).

The loaders are :mod:`ifmatch.data.datasets`; this module turns a data set into a
:class:`~ifmatch.eval.plan.Plan` whose pairs are scored on the clean target mesh itself, against the data
set's own ground truth:

========  =====================================================================  ========================
name      layout under ``--root``                                                ground truth
========  =====================================================================  ========================
faust     ``training/registrations/tr_reg_XXX.ply`` (the official archive), or   identity (one topology);
          the remeshed FAUST_r: ``shapes/`` (``off/``) + ``corres/`` ``.vts``      remeshed: ``.vts`` files
scape     the remeshed SCAPE_r: ``shapes/`` (``off/``) + ``corres/`` ``.vts``      ``.vts`` files
shrec19   meshes ``1.obj`` ... in ``models/`` (``off/``, ``meshes/``, ...) and     per-pair maps
          ``groundtruth/x_y.txt`` (``FARMgt_txt/``, ``corres/x_y.map``, ...)
smal      meshes of one topology in the root (or ``shapes/``, ``meshes/``)        identity (one topology)
========  =====================================================================  ========================

Shapes: the usual test split (FAUST 80-99, SCAPE 51-70, SMAL ``test.txt`` when there is one; ``--split all``
for every shape). Pairs: every ordered pair of different shapes (SHREC'19: the pairs with a ground-truth
file, in the official list's order when it is there), or the pairs of a ``--pairs`` file.

Scoring, remeshed and shared-topology data sets (the usual protocol of the remeshed benchmarks): at every
template point ``t`` the prediction at source vertex ``vts_src[t]`` is compared with ``vts_tgt[t]``; a shared
topology is the case ``vts = arange(N)``. SHREC'19: every source vertex against its target vertex in
``x_y.txt`` (the track's own evaluation scores only the 6,890 SMPL-registration points of each source, which
need the track's ``.mat`` files; we score all vertices).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

from ..data import datasets as ds
from ..errors import InputError
from .plan import Item, Job, Plan, group_by_target, pair_indices

__all__ = ["DATASET_CHOICES", "load_dataset", "plan_dataset"]

DATASET_CHOICES = ("faust", "scape", "shrec19", "smal")
_SMAL_DIRS = ("", "shapes", "meshes", "off", "models")
_SPLIT_NAMES = {"faust": "tr_reg_080 ... tr_reg_099", "scape": "mesh051 ... mesh070"}


def _has_registrations(root: Path) -> bool:
    return any(d.is_dir() and any(d.glob("tr_reg_*.ply"))
               for d in (root / "training" / "registrations", root / "registrations", root))


def _smal_pattern(root: Path) -> str:
    for sub in _SMAL_DIRS:
        d = root / sub if sub else root
        for ext in (".ply", ".off", ".obj"):
            if d.is_dir() and any(p.is_file() for p in d.glob(f"*{ext}")):
                return f"{sub}/*{ext}" if sub else f"*{ext}"
    raise InputError(f"{root}: no SMAL meshes (.ply, .off or .obj) in the folder or in "
                     f"{', '.join(s + '/' for s in _SMAL_DIRS if s)}")


def load_dataset(name: str, root: str | os.PathLike) -> tuple[ds.Dataset, str]:
    """The data set ``name`` under ``root`` (all splits) and the layout it was read in.

    Returns
    -------
    dataset : :class:`ifmatch.data.datasets.Dataset`
    layout : "registrations", "remeshed", "shrec19" or "shared topology"
    """
    if name not in DATASET_CHOICES:
        raise InputError(f"unknown data set {name!r}; choose from {', '.join(DATASET_CHOICES)}")
    root = Path(root)
    if not root.is_dir():
        raise InputError(f"{root}: {name} root folder does not exist" if not root.exists()
                         else f"{root}: {name} root must be a folder")
    if name == "faust":
        if _has_registrations(root):
            return ds.load_faust_registrations(root), "registrations"
        return ds.load_remeshed(root, "faust_r"), "remeshed"
    if name == "scape":
        return ds.load_remeshed(root, "scape_r"), "remeshed"
    if name == "shrec19":
        return ds.load_shrec19(root), "shrec19"
    return ds.load_shared_topology(root, _smal_pattern(root), name="smal"), "shared topology"


def _select(data: ds.Dataset, name: str, split: str) -> tuple[list[ds.ShapeRecord], str]:
    if split == "all" or name == "shrec19":
        return list(data), "all"
    chosen = [r for r in data if r.split == split]
    if chosen:
        return chosen, split
    if name == "smal" and not any(r.split for r in data):
        return list(data), "all (no train.txt / test.txt)"
    usual = f" ({name}'s {split} split is {_SPLIT_NAMES[name]})" if name in _SPLIT_NAMES and split == "test" else ""
    raise InputError(f"{data.root}: no {split} shapes among the {len(data)} found{usual}; pass --split all")


def plan_dataset(name: str, root: str | os.PathLike, *, pairs: str | int | list[tuple[str, str]] | None = None,
                 split: str = "test", seed: int = 0) -> Plan:
    """The plan of a public data set (module docstring).

    Parameters
    ----------
    name : one of :data:`DATASET_CHOICES`
    root : the data set's folder
    pairs : None (every ordered pair; SHREC'19: its ground-truth pairs), "consecutive", "all", an int, or a
        list of (source, target) shape names
    split : "test" (default), "train" or "all"
    seed : for drawing an int number of pairs

    Returns
    -------
    Plan
        One variant named after the data set; every job's target is the clean target mesh itself.

    Raises
    ------
    InputError
        Wrong root or layout, a missing or malformed ground-truth file, a pair naming a shape that is not
        there, an empty split.
    """
    if split not in ("test", "train", "all"):
        raise InputError(f"split must be 'test', 'train' or 'all', got {split!r}")
    data, layout = load_dataset(name, root)
    records, used_split = _select(data, name, split)
    names = [r.name for r in records]
    items = {r.name: Item(name, r.name, r.path, "mesh", None, None, r.template_vertices,
                          (r.path,) + _truth_files(r, data)) for r in records}
    jobs: list[Job] = []
    default_pairs = "all"
    if name == "shrec19":
        named = None if pairs is None else _named_pairs(names, pairs, seed)
        prs = [p for p in ds.shrec19_pairs(data.root, pairs=named) if p.source in items and p.target in items]
        for k, p in enumerate(prs):
            jobs.append(Job(name, k, items[p.source], items[p.target], p.target, "mesh-to-mesh", p.gt_path))
        default_pairs = "ground-truth pairs"
    else:
        for k, (i, j) in enumerate(pair_indices(names, "all" if pairs is None else pairs, seed, f"{name} at {root}")):
            jobs.append(Job(name, k, items[names[i]], items[names[j]], names[j], "mesh-to-mesh"))
    if not jobs:
        raise InputError(f"{data.root}: no pairs to evaluate")
    notes = [f"data set {name} ({layout} layout) at {Path(root).resolve()}: {len(records)} shapes "
             f"(split {used_split}), {len(jobs)} ordered pairs, scored on the clean target mesh against the data "
             "set's ground truth" + (" at every template point." if layout != "shrec19" else
                                     " at every source vertex (x_y maps).")]
    meta = {"dataset": name, "dataset_root": str(Path(root).resolve()), "layout": layout, "split": used_split,
            "n_shapes": len(records), "clean_meshes": {r.name: str(r.path) for r in records},
            "notes": notes, "default_pairs": default_pairs}
    targets = list(dict.fromkeys(names))
    return Plan("dataset", data.root, [name], group_by_target(jobs, targets, [name]),
                {r.name: r.path for r in records}, "none", {}, meta,
                [data.root] + sorted({r.path.parent for r in records}))


def _named_pairs(names: Sequence[str], pairs, seed: int) -> list[tuple[str, str]]:
    if isinstance(pairs, list):
        pair_indices(names, pairs, seed, "the data set")  # checks every name
        return pairs
    return [(names[i], names[j]) for i, j in pair_indices(names, pairs, seed, "the data set")]


def _truth_files(r: ds.ShapeRecord, data: ds.Dataset) -> tuple[Path, ...]:
    """The ``.vts`` file a remeshed record's ground truth came from (for resume keys)."""
    for sub in ("correspondences", "corres"):
        p = data.root / sub / f"{r.name}.vts"
        if p.is_file():
            return (p,)
    return ()
