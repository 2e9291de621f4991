"""The registry of benchmark variants, ``make_variant(s)`` and ``ifmatch data variants``.

:data:`VARIANTS` maps each name to its corruption (:mod:`ifmatch.data.corrupt`, :mod:`ifmatch.data.depth_scan`).
:func:`make_variant` makes one, seeded by ``(seed, variant, shape)`` (:func:`variant_rng`), so a variant does not
depend on which others are made; :func:`make_variants` writes every requested variant of the test meshes of a
humans folder, with ground truth and an index (``variants.json``); :func:`parse_overrides` reads the command
line's ``--set VARIANT.AMOUNT=VALUE``.
"""

from __future__ import annotations

import argparse
import inspect
import io as _bytes_io
import json
import os
import re
import typing
import zlib
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

import numpy as np

from ..config import parse_value
from ..errors import InputError
from . import io as ifio
from .formats import reason
from .io import atomic_write_bytes, check_out_not_input, jsonable
from .corrupt import (
    Variant,
    clutter,
    clutter_20,
    dense_noisy_cloud,
    density,
    missing_parts,
    noisy_cloud,
    outliers,
    outliers_noise,
    remeshed,
)
from .depth_scan import depth_scan
from .rng import check_seed

VARIANTS: dict[str, Callable[..., Variant]] = {
    "remeshed": remeshed,
    "density": density,
    "noisy_cloud": noisy_cloud,
    "dense_noisy_cloud": dense_noisy_cloud,
    "clutter": clutter,
    "clutter_20": clutter_20,
    "outliers": outliers,
    "outliers_noise": outliers_noise,
    "missing_parts": missing_parts,
    "depth_scan": depth_scan,
}
_WRAPS = {"clutter_20": clutter, "outliers_noise": outliers}  # variants that pass their **amounts on


def variant_rng(seed: int, variant: str, shape: str = "") -> np.random.Generator:
    """The generator of one (variant, shape): independent of which other variants or shapes are made."""
    return np.random.default_rng([int(seed), zlib.crc32(variant.encode()), zlib.crc32(shape.encode())])


def make_variant(
    name: str, vertices: np.ndarray, faces: np.ndarray, seed: int, shape: str = "", **params: Any
) -> Variant:
    """Make one variant by registry name, seeded by ``(seed, name, shape)``.

    Parameters
    ----------
    name : str
        A key of :data:`VARIANTS`.
    vertices : (V, 3) float
    faces : (F, 3) int
    seed : int
    shape : str
        The shape's name (part of the seed so each shape gets its own draw).
    **params
        Amounts overriding the variant's defaults; an unknown name is an :class:`InputError`.

    Returns
    -------
    Variant
    """
    if name not in VARIANTS:
        raise InputError(f"unknown variant {name!r}; known: {', '.join(VARIANTS)}")
    seed = check_seed(seed)
    try:
        return VARIANTS[name](vertices, faces, variant_rng(seed, name, shape), **params)
    except TypeError as exc:
        if "unexpected keyword" in str(exc):
            raise InputError(f"variant {name!r}: {exc}") from None
        raise


# ----------------------------------------------------------------------------------------------------------
# Writing a benchmark
# ----------------------------------------------------------------------------------------------------------


def _save_npy(path: Path, array: np.ndarray) -> None:
    buf = _bytes_io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def _save_geometry(path: Path, points: np.ndarray, faces: np.ndarray | None) -> None:
    if faces is None:
        ifio.save_cloud(path, points)
    else:
        ifio.save_mesh(path, points, faces)


def _load_mesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    s = ifio.load_shape(path)
    if s.faces is None:
        raise InputError(f"{path}: variants need a triangle mesh, this file holds a point cloud")
    return np.asarray(s.vertices, dtype=np.float64), np.asarray(s.faces, dtype=np.int64)


def _resolve_inputs(source: str | os.PathLike | Iterable, split: str) -> tuple[list[tuple[str, Path]], dict]:
    """(name, path) of each clean mesh, and the keypoints found beside them (name -> (K, 3))."""
    keypoints: dict[str, np.ndarray] = {}
    if isinstance(source, (str, os.PathLike)):
        root = Path(source)
        if not root.is_dir():
            raise InputError(f"{root}: not a folder (pass a humans/benchmark folder or a list of meshes)")
        split_file = root / "split.json"
        if split_file.exists():
            try:
                names = json.loads(split_file.read_text())[split]
                if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
                    raise TypeError("not a list of names")
            except (KeyError, TypeError, UnicodeDecodeError, json.JSONDecodeError) as exc:
                raise InputError(f"{split_file}: no readable {split!r} list ({reason(exc)})") from None
            items = [(n, root / "meshes" / f"{n}.ply") for n in names]
        else:
            folder = root / "meshes" if (root / "meshes").is_dir() else root
            items = [(p.stem, p) for p in sorted(folder.iterdir()) if p.suffix.lower() in (".ply", ".obj", ".off")]
        kp_file = root / "keypoints.npz"
        if kp_file.exists():
            try:
                with np.load(kp_file, allow_pickle=False) as z:
                    keypoints = {k: np.asarray(z[k], dtype=np.float64) for k in z.files}
            except Exception as exc:  # noqa: BLE001 - numpy and zipfile raise many types on a broken file
                raise InputError(f"{kp_file}: unreadable keypoints ({type(exc).__name__}: {reason(exc)})") from None
    else:
        items = [(Path(p).stem, Path(p)) for p in source]
    if not items:
        raise InputError(f"no meshes found in {source}")
    for n, p in items:
        if not p.exists():
            raise InputError(f"{p}: mesh listed for {n!r} does not exist")
    if len({n for n, _ in items}) != len(items):
        raise InputError("two input meshes share a name; variants are written by name")
    return items, keypoints


def _check_outputs(out: Path, source: Any, items: list[tuple[str, Path]], names: list[str]) -> None:
    """Refuse an output folder, or an output file, that is one of the inputs (before anything is written)."""
    inputs = [p for _, p in items]
    if isinstance(source, (str, os.PathLike)):
        inputs += [Path(source), Path(source) / "meshes"]
    check_out_not_input(out, *inputs)
    for shape, _ in items:
        for vname in names:
            check_out_not_input(out / vname / f"{shape}.ply", *inputs)


_jsonable = jsonable  # one implementation for every JSON record of the package (ifmatch.data.io.jsonable)


def make_variants(
    source: str | os.PathLike | Iterable[str | os.PathLike],
    out_dir: str | os.PathLike,
    seed: int,
    variants: Sequence[str] | None = None,
    split: str = "test",
    **overrides: dict[str, Any],
) -> list[dict]:
    """Write every requested variant of every clean test mesh, with ground truth and an index.

    Parameters
    ----------
    source : folder or list of mesh paths
        A humans/benchmark folder (its ``split.json`` ``split`` list of ``meshes/<name>.ply``; without
        ``split.json`` every mesh in ``meshes/`` or the folder itself), or explicit mesh files.
        ``keypoints.npz`` beside them (name -> (K, 3)) is carried through ``depth_scan``.
    out_dir : folder
        Receives ``<variant>/<shape>.ply`` (mesh, or cloud without faces), ``<variant>/<shape>.gt.npy``
        ((N,) int64, -1 = clutter/outlier), for ``depth_scan`` with keypoints ``<shape>.keypoints.npz``
        (``keypoints`` (K, 3), ``visible`` (K,)), and ``variants.json``.
    seed : int
        Same seed, same files. Each (variant, shape) has its own stream (:func:`variant_rng`).
    variants : list of str, optional
        Registry names; all of :data:`VARIANTS` when None.
    split : str
        Which list of ``split.json`` to read.
    **overrides : dict
        ``variant_name={"amount": value}``, e.g. ``clutter={"fraction": 0.2}``.

    Returns
    -------
    list of dict
        The index entries (also in ``variants.json``): variant, shape, file, gt, kind, n, params, seed.
    """
    names = list(VARIANTS) if variants is None else list(variants)
    for n in list(names) + list(overrides):
        if n not in VARIANTS:
            raise InputError(f"unknown variant {n!r}; known: {', '.join(VARIANTS)}")
    seed = check_seed(seed)
    items, keypoints = _resolve_inputs(source, split)
    out = Path(out_dir)
    _check_outputs(out, source, items, names)
    entries = []
    for shape, path in items:
        V, F = _load_mesh(path)
        for vname in names:
            params = dict(overrides.get(vname, {}))
            if vname == "depth_scan" and shape in keypoints and "keypoints" not in params:
                params["keypoints"] = keypoints[shape]
            var = make_variant(vname, V, F, seed, shape=shape, **params)
            rel = Path(vname) / f"{shape}.ply"
            _save_geometry(out / rel, var.points, var.faces)
            gt_rel = Path(vname) / f"{shape}.gt.npy"
            _save_npy(out / gt_rel, var.gt.astype(np.int64))
            entry = {
                "variant": vname, "shape": shape, "source": str(path), "file": rel.as_posix(),
                "gt": gt_rel.as_posix(), "kind": "cloud" if var.is_cloud else "mesh", "n": int(len(var.points)),
                "params": _jsonable(var.params), "seed": int(seed),
            }
            if var.keypoints is not None:
                kp_rel = Path(vname) / f"{shape}.keypoints.npz"
                buf = _bytes_io.BytesIO()
                np.savez(buf, keypoints=var.keypoints, visible=var.keypoints_visible)
                atomic_write_bytes(out / kp_rel, buf.getvalue())
                entry["keypoints"] = kp_rel.as_posix()
            entries.append(entry)
    index = {
        "seed": int(seed), "split": split, "variants": names, "overrides": _jsonable(overrides), "entries": entries,
    }
    atomic_write_bytes(out / "variants.json", json.dumps(index, indent=1).encode())
    return entries


# ----------------------------------------------------------------------------------------------------------
# Command line
# ----------------------------------------------------------------------------------------------------------


def amount_types(name: str) -> dict[str, Any]:
    """The amounts a variant takes (its keyword-only parameters, with those of the function it wraps) and their types.

    Parameters
    ----------
    name : str
        A key of :data:`VARIANTS`.

    Returns
    -------
    dict
        Amount name -> type annotation (``int``, ``float``, ``str``, ``bool``, ``Sequence[int] | None`` ...).
    """
    fns = [_WRAPS[name], VARIANTS[name]] if name in _WRAPS else [VARIANTS[name]]
    types: dict[str, Any] = {}
    for fn in fns:  # the wrapper's own amounts (e.g. outliers_noise's noise_sigma) last: they win
        hints = typing.get_type_hints(fn)
        for p in inspect.signature(fn).parameters.values():
            if p.kind is inspect.Parameter.KEYWORD_ONLY:
                types[p.name] = hints[p.name]
    return types


def parse_overrides(items: Sequence[str]) -> dict[str, dict[str, Any]]:
    """Parse ``variant.amount=value`` strings into ``make_variants`` overrides, strictly.

    Each value is parsed by the amount's type with :func:`ifmatch.config.parse_value` (the parser of every
    ``--set`` of the package): ``abc`` for a float, ``0.5`` for an int, an unknown variant or amount are
    one-line :class:`InputError`. Lists are written ``[160,120]`` (or ``160,120``).

    Examples
    --------
    >>> parse_overrides(["clutter.fraction=0.2", "depth_scan.image_size=[160,120]"])
    {'clutter': {'fraction': 0.2}, 'depth_scan': {'image_size': [160, 120]}}
    """
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, eq, value = item.partition("=")
        vname, dot, amount = key.strip().partition(".")
        amount = amount.strip()
        if not eq or not dot or not vname or not amount:
            raise InputError(f"--set expects VARIANT.AMOUNT=VALUE, got {item!r}")
        if vname not in VARIANTS:
            raise InputError(f"--set {item!r}: unknown variant {vname!r}; known: {', '.join(VARIANTS)}")
        types = amount_types(vname)
        if amount not in types:
            raise InputError(f"--set {item!r}: {vname} has no amount {amount!r}; "
                             f"amounts: {', '.join(sorted(types))}")
        try:
            parsed = parse_value(f"{vname}.{amount}", value, types[amount])
        except TypeError:  # a type no text maps to (keypoints: an array)
            raise InputError(f"--set {item!r}: {vname}.{amount} cannot be set on the command line") from None
        out.setdefault(vname, {})[amount] = parsed
    return out


def _cli(args: argparse.Namespace) -> int:
    names = None if not args.variants else [s.strip() for s in args.variants.split(",") if s.strip()]
    overrides = parse_overrides(args.set or [])
    seed = check_seed(args.seed, "--seed")
    entries = make_variants(args.data, args.out, seed, variants=names, split=args.split, **overrides)
    print(f"wrote {len(entries)} variant files to {args.out} (index: {Path(args.out) / 'variants.json'})")
    return 0


def add_cli(subparsers: argparse._SubParsersAction) -> None:
    """Register ``ifmatch data variants``."""
    def _summary(fn: Callable) -> str:
        first = (fn.__doc__ or "").strip().splitlines()[0]
        return re.sub(r":func:`(\w+)`", r"\1", first).replace("``", "")

    lines = "\n".join(f"  {name:<18} {_summary(fn)}" for name, fn in VARIANTS.items())
    p = subparsers.add_parser(
        "variants",
        help="write the paper's corrupted benchmark variants of clean test meshes, with ground truth",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=(
            "For each clean test mesh (the 'test' list of DIR/split.json, meshes in DIR/meshes/) write\n"
            "  OUT/<variant>/<shape>.ply      mesh, or point cloud (no faces)\n"
            "  OUT/<variant>/<shape>.gt.npy   index of the clean vertex each point came from, -1 = clutter/outlier\n"
            "  OUT/variants.json              index: variant, shape, files, params, seed\n"
            "Lengths are in unit radii (the paper's unit-sphere normalisation: 1.03 x the largest vertex\n"
            "distance from the bounding-box centre). Variants (defaults = the paper's amounts):\n" + lines
        ),
        epilog="example:\n  ifmatch data variants --data data/humans --out data/variants --seed 0 \\\n"
        "      --variants clutter,outliers --set clutter.fraction=0.2 --set outliers.n_points=5000\n"
        "Amount names are the keyword arguments of the functions in ifmatch.data.corrupt / depth_scan.",
    )
    p.add_argument("--data", required=True, metavar="DIR", help="humans/benchmark folder with split.json and meshes/")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="random seed (same seed, same files; default 0)")
    p.add_argument("--variants", default="", metavar="A,B", help="comma-separated subset (default: all)")
    p.add_argument("--split", default="test", help="which split.json list to corrupt (default: test)")
    p.add_argument(
        "--set", action="append", metavar="VARIANT.AMOUNT=VALUE",
        help="override an amount, e.g. clutter.fraction=0.2 or missing_parts.method=ball (repeatable)",
    )
    p.set_defaults(func=_cli)
