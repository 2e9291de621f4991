"""The open-world benchmark: held-out bodies under file conventions (``ifmatch data open-world``).

What makes it *open world*, and how it is held out from training **by construction**:

- **Poses** come from the ``open_world`` pose family (:mod:`ifmatch.data.pose_templates`): its own templates,
  every pose inside the held-out region (``goalpost`` arms, ``side_stretch``, ``side_leg_raise``), which the
  ``wide`` training family rejects and redraws. Classic data sets (ifmatch 0.1) did not exclude it.
- **Body shapes** come from the ``open_world`` shape family (:mod:`ifmatch.data.shapes`): weight and muscle
  both in the held-out block [0.65, 0.90], which the ``wide`` family never comes within 0.05 of.
- **Streams**: its own seed sequence, ``SeedSequence([seed, OPEN_WORLD_TAG, split])`` (``split`` 0 = test,
  1 = validation), never one of ``ifmatch data humans``' streams.
- **File conventions**: every variant of every body is written under its own random rigid transform and
  unit: a facing (yaw 0-360 degrees about the body's up axis), a tilt of up to 20 degrees about a random
  horizontal axis, an up axis (Y up, or Z up as scanners and CAD tools write), a unit (m, cm or mm) and an
  offset of up to 2 m per axis. The corruption is applied first, in the clean frame (metres), so the
  ground truth stays exact; then ``x_file = scale * R @ x_clean + offset``.
- **Re-meshed FAUST-like**: ``remeshed`` has 5,000-7,000 near-isotropic vertices with new connectivity
  (:func:`ifmatch.data.corrupt.remeshed`); ``partial`` removes 20% of the surface of that re-meshed mesh
  (so it keeps none of anny's connectivity either); ``noisy_cloud``, ``outliers_noise`` and ``clutter`` are
  the paper's point-cloud variants (:mod:`ifmatch.data.corrupt`).

Layout (``DIR`` = ``--out``), one block per split (``test``, ``val``)::

    DIR/<split>/clean/meshes/<name>.ply    clean body, metres, canonical frame (Y up, facing +Z): geodesics
    DIR/<split>/clean/keypoints.npz        (21, 3) keypoints per body, clean frame
    DIR/<split>/clean/split.json           {"test": [names], "family": "open_world", ...}
    DIR/<split>/clean/params.json          every sampled phenotype and pose, the streams
    DIR/<split>/bench/variants.json        the ``ifmatch data variants`` index; each entry adds "transform"
    DIR/<split>/bench/<variant>/<name>.ply        corrupted geometry in its file frame
    DIR/<split>/bench/<variant>/<name>.gt.npy     index of the clean vertex of each point (-1 clutter/outlier)
    DIR/<split>/bench/transforms.json      "<variant>/<name>" -> the transform (rotation, scale, offset, ...)
    DIR/open_world.json                    what was made, how it is held out, the evaluate commands

Evaluate it unchanged: ``ifmatch evaluate --benchmark DIR/test/bench --clean DIR/test/clean --pairs 48 ...``
(``partial`` is scored partial-to-partial: both shapes keep their file frames, because the part-to-whole
protocol would hand the method the clean, canonically oriented target).
"""

from __future__ import annotations

import argparse
import io
import json
import os
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ifmatch.data import corrupt, humans, poses
from ifmatch.data.poses import _axis_angle  # Rodrigues, the pose sampler's
from ifmatch.data.io import atomic_write_bytes, jsonable, save_cloud, save_mesh
from ifmatch.errors import InputError

__all__ = [
    "OPEN_WORLD_TAG",
    "VARIANTS",
    "UNITS",
    "FileTransform",
    "random_transform",
    "up_rotation",
    "make_open_world",
    "add_cli",
]

OPEN_WORLD_TAG = 0x0BE11D  # part of every open-world seed sequence: never one of `data humans`' streams
SPLITS: dict[str, int] = {"test": 0, "val": 1}
NAME_PREFIX = {"test": "ow", "val": "owval"}
VARIANTS: tuple[str, ...] = ("remeshed", "noisy_cloud", "outliers_noise", "partial", "clutter")
UNITS: dict[str, float] = {"m": 1.0, "cm": 100.0, "mm": 1000.0}
MAX_TILT_DEG = 20.0
MAX_OFFSET_M = 2.0
REMESH_VERTICES = (5300, 7200)  # drawn per body; the remesher lands ~4% under its target: 5-7k
PARTIAL_FRACTION = 0.2


# ---------------------------------------------------------------------------------------------------------
# File-frame transforms
def up_rotation(up: str) -> np.ndarray:
    """(3, 3) rotation from the canonical Y-up frame to a file with ``up`` ("Y" or "Z") as its up axis.

    Z up: canonical (x, y, z) -> (x, -z, y), a quarter turn about +X (the anny/scanner convention: Y up
    becomes Z up, the front +Z becomes -Y).
    """
    if up == "Y":
        return np.eye(3)
    if up == "Z":
        return np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
    raise InputError(f"up axis must be 'Y' or 'Z', got {up!r}")


@dataclass(frozen=True)
class FileTransform:
    """``x_file = scale * rotation @ x_clean + offset`` (clean: metres, canonical frame).

    Attributes
    ----------
    rotation : (3, 3) = ``up_rotation(up) @ tilt @ yaw``
    scale : file units per metre (``UNITS[unit]``)
    offset : (3,) in file units
    up : "Y" or "Z", the file's up axis
    unit : "m", "cm" or "mm"
    yaw_deg : facing, rotation about the body's up axis (canonical +Y) applied first
    tilt_deg, tilt_axis : tilt about a horizontal axis (canonical frame) applied after the yaw
    """

    rotation: np.ndarray
    scale: float
    offset: np.ndarray
    up: str
    unit: str
    yaw_deg: float
    tilt_deg: float
    tilt_axis: np.ndarray

    def apply(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) clean-frame points -> file frame."""
        return self.scale * np.asarray(x, dtype=np.float64) @ self.rotation.T + self.offset

    def invert(self, y: np.ndarray) -> np.ndarray:
        """(N, 3) file-frame points -> clean frame (metres)."""
        return ((np.asarray(y, dtype=np.float64) - self.offset) / self.scale) @ self.rotation

    def to_json(self) -> dict[str, Any]:
        return {"rotation": self.rotation.tolist(), "scale": self.scale, "offset": self.offset.tolist(),
                "up": self.up, "unit": self.unit, "yaw_deg": self.yaw_deg, "tilt_deg": self.tilt_deg,
                "tilt_axis": self.tilt_axis.tolist(),
                "formula": "x_file = scale * rotation @ x_clean + offset; rotation = up @ tilt @ yaw"}

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> "FileTransform":
        return cls(np.asarray(d["rotation"], dtype=np.float64), float(d["scale"]),
                   np.asarray(d["offset"], dtype=np.float64), str(d["up"]), str(d["unit"]), float(d["yaw_deg"]),
                   float(d["tilt_deg"]), np.asarray(d["tilt_axis"], dtype=np.float64))


def random_transform(rng: np.random.Generator) -> FileTransform:
    """A random facing, tilt (<= 20 degrees), up axis, unit and offset (<= 2 m per axis)."""
    yaw = float(rng.uniform(0.0, 360.0))
    tilt = float(rng.uniform(0.0, MAX_TILT_DEG))
    phi = float(rng.uniform(0.0, 2.0 * np.pi))
    axis = np.array([np.cos(phi), 0.0, np.sin(phi)])
    up = ("Y", "Z")[int(rng.integers(2))]
    unit = tuple(UNITS)[int(rng.integers(len(UNITS)))]
    scale = UNITS[unit]
    offset = rng.uniform(-MAX_OFFSET_M, MAX_OFFSET_M, size=3) * scale
    rot = up_rotation(up) @ _axis_angle(axis, tilt) @ _axis_angle(np.array([0.0, 1.0, 0.0]), yaw)
    return FileTransform(rot, scale, offset, up, unit, yaw, tilt, axis)


# ---------------------------------------------------------------------------------------------------------
# Variants in the clean frame
def make_variant(name: str, vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator,
                 remesh_vertices: int) -> corrupt.Variant:
    """One open-world variant of a clean body (clean frame, metres); ``gt`` indexes the clean vertices."""
    if name == "remeshed":
        return corrupt.remeshed(vertices, faces, rng, target_vertices=remesh_vertices)
    if name == "partial":  # a re-meshed body with 20% of its surface cut away: no anny connectivity left
        r = corrupt.remeshed(vertices, faces, rng, target_vertices=remesh_vertices)
        cut = corrupt.missing_parts(r.points, r.faces, rng, fraction=PARTIAL_FRACTION)
        out = corrupt.Variant(cut.points, cut.faces, r.gt[cut.gt], "partial",
                              {"remeshed": r.params, "missing_parts": cut.params})
        return out
    if name in ("noisy_cloud", "outliers_noise", "clutter"):
        return getattr(corrupt, name)(vertices, faces, rng)
    raise InputError(f"unknown open-world variant {name!r}; choose from {', '.join(VARIANTS)}")


def _save_npy(path: Path, array: np.ndarray) -> None:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    atomic_write_bytes(path, buf.getvalue())


def _rng(seed: int, split: str, *parts: str | int) -> np.random.Generator:
    key = [int(seed), OPEN_WORLD_TAG, SPLITS[split]] + [zlib.crc32(p.encode()) if isinstance(p, str) else int(p)
                                                        for p in parts]
    return np.random.default_rng(key)


# ---------------------------------------------------------------------------------------------------------
# Writing
def _write_clean(folder: Path, names: list[str], bodies: humans.Bodies, faces: np.ndarray, meta: dict) -> None:
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    for name, v in zip(names, bodies.vertices):
        save_mesh(folder / "meshes" / f"{name}.ply", v, faces)
    atomic_write_bytes(folder / "keypoints.npz", humans._npz_bytes(dict(zip(names, bodies.keypoints))))
    atomic_write_bytes(folder / "split.json", humans._json_bytes(
        {"train": [], "test": names, "topology": meta["topology"], "seed": meta["seed"], "family": "open_world"}))
    records = [{"name": n, "split": "test", **r} for n, r in zip(names, bodies.records)]
    atomic_write_bytes(folder / "params.json", humans._json_bytes({**meta, "bodies": records}))


def _write_variants(folder: Path, clean: Path, names: list[str], bodies: humans.Bodies, faces: np.ndarray,
                    seed: int, split: str, variants: Sequence[str], remesh: tuple[int, int]) -> list[dict]:
    entries, transforms = [], {}
    for i, name in enumerate(names):
        V = bodies.vertices[i]
        for vname in variants:
            rng = _rng(seed, split, vname, i)
            n_remesh = int(rng.integers(remesh[0], remesh[1] + 1))
            var = make_variant(vname, V, faces, rng, n_remesh)
            tf = random_transform(rng)
            rel, gt_rel = Path(vname) / f"{name}.ply", Path(vname) / f"{name}.gt.npy"
            pts = tf.apply(var.points)
            if var.faces is None:
                save_cloud(folder / rel, pts)
            else:
                save_mesh(folder / rel, pts, var.faces)
            _save_npy(folder / gt_rel, var.gt.astype(np.int64))
            transforms[f"{vname}/{name}"] = tf.to_json()
            entries.append({
                "variant": vname, "shape": name, "source": os.path.relpath(clean / "meshes" / f"{name}.ply", folder),
                "file": rel.as_posix(), "gt": gt_rel.as_posix(), "kind": "cloud" if var.faces is None else "mesh",
                "n": int(len(pts)), "params": jsonable(var.params), "seed": int(seed),
                "transform": tf.to_json(),
            })
    index = {"seed": int(seed), "split": "test", "open_world_split": split, "variants": list(variants),
             "overrides": {}, "entries": entries}
    atomic_write_bytes(folder / "variants.json", json.dumps(index, indent=1).encode())
    atomic_write_bytes(folder / "transforms.json", humans._json_bytes(transforms))
    return entries


def _check_args(n_bodies: Any, n_val: Any, seed: Any, variants: Sequence[str], remesh: Sequence[int]) -> None:
    humans._check_count("n_bodies", n_bodies, 2)
    humans._check_count("n_val", n_val, 0)
    humans._check_count("seed", seed, 0)
    bad = [v for v in variants if v not in VARIANTS]
    if bad or not variants:
        raise InputError(f"unknown open-world variant {bad[0] if bad else '(none)'!r}; choose from "
                         f"{', '.join(VARIANTS)}")
    if len(remesh) != 2 or not (4 <= int(remesh[0]) <= int(remesh[1])):
        raise InputError(f"remesh_vertices must be (lo, hi) with 4 <= lo <= hi, got {remesh!r}")


def make_open_world(
    out_dir: str | os.PathLike, n_bodies: int = 24, seed: int = 0, *, n_val: int | None = None,
    topology: str = humans.DEFAULT_TOPOLOGY, variants: Sequence[str] = VARIANTS,
    remesh_vertices: tuple[int, int] = REMESH_VERTICES, progress: bool = True, overwrite: bool = False,
) -> dict[str, Any]:
    """Write the open-world test and validation benchmarks (layout in the module docstring).

    Parameters
    ----------
    out_dir : output folder (must be empty unless ``overwrite``)
    n_bodies : test bodies (>= 2; >= 20 for a report)
    seed : non-negative integer; same arguments => byte-identical files
    n_val : validation bodies (default ``n_bodies // 2``; 0 = none), from their own stream
    topology : anny topology of the clean bodies (default the 13,348-vertex one)
    variants : subset of :data:`VARIANTS`
    remesh_vertices : (lo, hi) vertex count of the re-meshed variants, drawn per body (FAUST: 5,000-7,000)
    progress : tqdm bar over the bodies
    overwrite : write into a non-empty folder

    Returns
    -------
    dict: ``out_dir``, per split the names and the number of variant files, ``rejected`` bodies, ``seconds``.
    """
    import time

    from tqdm.auto import tqdm

    n_val = n_bodies // 2 if n_val is None and isinstance(n_bodies, int) else n_val
    _check_args(n_bodies, n_val, seed, list(variants), tuple(remesh_vertices))
    out = Path(out_dir)
    humans.check_out_dir(out, overwrite)
    t0 = time.perf_counter()
    model = humans.load_anny(topology, progress=progress)
    rig = poses.PoseRig.from_model(model)
    faces = model.get_triangular_faces().cpu().numpy().astype(np.int64)
    counts = {"test": int(n_bodies), "val": int(n_val)}
    bar = tqdm(total=sum(counts.values()), desc="open-world bodies", unit="body", disable=not progress)
    summary: dict[str, Any] = {"out_dir": str(out), "rejected": {}}
    for split, n in counts.items():
        if n == 0:
            continue
        root = np.random.SeedSequence([int(seed), OPEN_WORLD_TAG, SPLITS[split]])
        shape_ss, pose_ss = root.spawn(2)
        bodies = humans.draw_split(model, rig, faces, n, {"shape": shape_ss, "pose": pose_ss}, "open_world",
                                   bent_fraction=0.0, max_inside_fraction=humans.MAX_INSIDE_FRACTION,
                                   max_rounds=50, on_body=bar.update, label=f"open-world {split}")
        names = [f"{NAME_PREFIX[split]}_{i:03d}" for i in range(n)]
        meta = _meta(seed, split, topology, root)
        _write_clean(out / split / "clean", names, bodies, faces, meta)
        entries = _write_variants(out / split / "bench", out / split / "clean", names, bodies, faces, int(seed),
                                  split, list(variants), tuple(int(r) for r in remesh_vertices))
        summary[split] = {"names": names, "variant_files": len(entries)}
        summary["rejected"][split] = bodies.rejected
    bar.close()
    atomic_write_bytes(out / "open_world.json", humans._json_bytes(_description(out, seed, counts, variants)))
    summary["seconds"] = time.perf_counter() - t0
    return summary


def _meta(seed: int, split: str, topology: str, root: np.random.SeedSequence) -> dict[str, Any]:
    from ifmatch.data import pose_templates, shapes

    import anny

    return {
        "seed": int(seed), "family": "open_world", "open_world_split": split, "topology": topology,
        "anny_version": anny.__version__,
        "frame": "canonical: Y up, facing +Z, +X subject's left, metres; root joint (pelvis) at the origin",
        "shape_prior": {"name": "open_world", "description": shapes.SHAPE_FAMILY_NOTES["open_world"]},
        "pose_sampler": {**poses.get_family("open_world").describe(),
                         "held_out_boxes": dict(pose_templates.HELD_OUT_BOXES)},
        "streams": {"entropy": list(root.entropy), "shape_spawn_key": [0], "pose_spawn_key": [1]},
        "self_intersection": {"max_inside_fraction": humans.MAX_INSIDE_FRACTION},
        "keypoint_labels": list(humans.KEYPOINT_LABELS),
    }


def _description(out: Path, seed: int, counts: dict[str, int], variants: Sequence[str]) -> dict[str, Any]:
    from ifmatch.data import pose_templates, shapes

    return {
        "seed": int(seed), "bodies": counts, "variants": list(variants),
        "held_out_poses": dict(pose_templates.HELD_OUT_BOXES),
        "held_out_shapes": {k: list(v) for k, v in shapes.HELD_OUT_SHAPE.items()},
        "training_family_margin": shapes.HELD_OUT_MARGIN,
        "file_conventions": {"yaw_deg": [0, 360], "tilt_deg_max": MAX_TILT_DEG, "up": ["Y", "Z"],
                             "units": dict(UNITS), "offset_m_max": MAX_OFFSET_M},
        "evaluate": {s: f"ifmatch evaluate --benchmark {out / s / 'bench'} --clean {out / s / 'clean'} "
                        f"--pairs {2 * n} --out results/open_world_{s}" for s, n in counts.items() if n},
        "notes": "partial is scored partial-to-partial (both in file frames); transforms.json holds each "
                 "file's transform (x_file = scale * rotation @ x_clean + offset)",
    }


# ---------------------------------------------------------------------------------------------------------
# Command line
def _cli(args: argparse.Namespace) -> int:
    variants = [v.strip() for v in args.variants.split(",") if v.strip()] if args.variants else list(VARIANTS)
    res = make_open_world(args.out, args.n_bodies, args.seed, n_val=args.n_val, topology=args.topology,
                          variants=variants, remesh_vertices=tuple(args.remesh_vertices),
                          progress=not args.no_progress, overwrite=args.overwrite)
    n_files = sum(res[s]["variant_files"] for s in SPLITS if s in res)
    print(f"wrote the open-world benchmark to {res['out_dir']}: "
          + ", ".join(f"{s} {len(res[s]['names'])} bodies" for s in SPLITS if s in res)
          + f", {n_files} variant files ({res['seconds']:.0f} s); evaluate commands in "
          f"{Path(res['out_dir']) / 'open_world.json'}")
    return 0


def add_cli(subparsers: Any) -> None:
    """Register ``open-world`` under ``ifmatch data``."""
    p = subparsers.add_parser(
        "open-world",
        help="the open-world benchmark: held-out poses and shapes, random facing/up axis/unit/offset",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description=__doc__.split("\n\n", 1)[1].split("Evaluate it unchanged")[0],
    )
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (must be empty unless --overwrite)")
    p.add_argument("--n-bodies", type=int, default=24, metavar="N", help="test bodies (default 24)")
    p.add_argument("--n-val", type=int, default=None, metavar="M",
                   help="validation bodies, own stream (default N // 2; 0 = none)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (same seed, same bytes; default 0)")
    p.add_argument("--topology", default=humans.DEFAULT_TOPOLOGY, metavar="T",
                   help=f"anny topology of the clean bodies (default {humans.DEFAULT_TOPOLOGY})")
    p.add_argument("--variants", default="", metavar="A,B", help=f"subset of {','.join(VARIANTS)} (default all)")
    p.add_argument("--remesh-vertices", type=int, nargs=2, default=list(REMESH_VERTICES), metavar=("LO", "HI"),
                   help="target vertex count range of the re-meshed variants (default 5300 7200: 5-7k vertices)")
    p.add_argument("--overwrite", action="store_true", help="write into a non-empty --out folder")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.set_defaults(func=_cli)
