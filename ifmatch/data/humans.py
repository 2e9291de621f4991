"""Synthetic human bodies from anny: the stand-in for the paper's SURREAL training set (``ifmatch data humans``).

Every body shares anny's mesh topology, so vertex index = ground-truth correspondence. Shapes come from
anny's WHO-calibrated adult prior (``SimpleShapeDistribution``, morphological age 18-75), poses from
:mod:`ifmatch.data.poses` (activity templates + 10% strongly bent bodies). Bodies are written in the canonical
frame (Y up, facing +Z, +X the subject's left, metres) with the pelvis (anny's root joint) at the origin.

Train and test bodies come from independent random streams: ``SeedSequence(seed).spawn(2)`` gives one
stream per split, and each split stream spawns one shape and one pose stream. Their spawn keys are stored
in ``params.json``, so the split can be regenerated and checked. Grossly self-intersecting bodies
(:func:`self_intersection_fraction` above ``max_inside_fraction``) are rejected and redrawn from the same
stream. Same seed => same bytes.
"""

from __future__ import annotations

import argparse
import io as _io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ifmatch.data import poses
from ifmatch.errors import InputError
from ifmatch.data.io import anny_to_canonical, atomic_write_bytes, save_mesh
from ifmatch.data.rng import as_generator
from ifmatch.paths import setup_anny_cache

__all__ = [
    "KEYPOINT_LABELS",
    "DEFAULT_TOPOLOGY",
    "TEMPLATE_PHENOTYPE",
    "load_anny",
    "keypoint_weights",
    "prune_anny_cache",
    "self_intersection_fraction",
    "sample_phenotypes",
    "make_humans",
    "add_cli",
]

DEFAULT_TOPOLOGY = "anny-noeyes-notongue"
ADULT_AGE_RANGE = (18.0, 75.0)  # morphological age (years) of the adult shape prior
MAX_INSIDE_FRACTION = 0.06  # bodies with more vertices inside themselves are rejected (~5% of draws)
INSIDE_STRIDE = 7  # test every 7th vertex: ~8x faster, the fraction changes by < 0.005
INSIDE_OFFSET = 0.002  # metres: vertices are pushed this far outwards before the winding-number test
BATCH = 64

# The 21 COCO(+feet) keypoints that exist on every topology (anny's two eye keypoints fail without eyes).
KEYPOINT_LABELS: tuple[str, ...] = (
    "nose", "left_ear", "right_ear", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee", "right_knee", "left_ankle",
    "right_ankle", "left_big_toe", "right_big_toe", "left_small_toe", "right_small_toe", "left_heel",
    "right_heel",
)

# Template body: the mean of the adult prior (rounded; tests check it against a large prior sample).
TEMPLATE_PHENOTYPE: dict[str, float] = {
    "gender": 0.5, "age": 0.81, "muscle": 0.35, "weight": 0.58, "height": 0.37, "proportions": 0.5,
}

_MODELS: dict[str, Any] = {}
_KEYPOINT_WEIGHTS: dict[str, torch.Tensor] = {}


def load_anny(topology: str = DEFAULT_TOPOLOGY) -> Any:
    """The anny full-body model for ``topology`` (local-ref poses, LBS skinning, float64), cached per process.

    The project's anny cache is used (:func:`ifmatch.paths.setup_anny_cache`); a topology whose cache is
    missing is built by anny (about 60 s and 1.7 GB the first time).
    """
    if not isinstance(topology, str) or not topology:
        raise InputError(f"topology must be a non-empty string, got {topology!r}")
    if topology.startswith(("smpl", "legacy_default", "anny_from_soma")):
        raise InputError(f"anny topology {topology!r} is not usable offline here; use {DEFAULT_TOPOLOGY!r}")
    if topology not in _MODELS:
        setup_anny_cache()
        import anny

        try:
            model = anny.Anny(topology=topology, skinning_method="lbs", pose_parameterization="local-ref")
        except (KeyError, ValueError) as exc:
            raise InputError(f"anny cannot build topology {topology!r}: {str(exc).splitlines()[0]}") from exc
        model.eval()
        _MODELS[topology] = model
    return _MODELS[topology]


def keypoint_weights(model: Any) -> torch.Tensor:
    """(21, V) regression weights of :data:`KEYPOINT_LABELS` for ``model``'s vertices (rows sum to 1).

    On the MakeHuman-based topologies these are anny's COCO regressor. Decimated topologies
    (``notoes_collapse*``) carry no map to the base mesh, so the full topology's weights are moved to the
    nearest decimated vertex in the rest pose (default phenotype): an approximation good to ~1 cm.
    """
    key = str(model.config.topology)
    if key in _KEYPOINT_WEIGHTS:
        return _KEYPOINT_WEIGHTS[key]
    import anny

    try:
        w = anny.KeypointsRegressor.coco(model, labels=list(KEYPOINT_LABELS)).regression_weights
        w = w.detach().to(torch.float64).cpu()
        if w.shape[1] != len(model.template_vertices):
            raise AssertionError
    except AssertionError:
        from scipy.spatial import cKDTree

        full = load_anny(DEFAULT_TOPOLOGY)
        w_full = keypoint_weights(full).numpy()
        with torch.no_grad():
            v_full = full()["vertices"][0].double().numpy()
            v_dec = model()["vertices"][0].double().numpy()
        nearest = cKDTree(v_dec).query(v_full)[1]
        w_np = np.zeros((len(KEYPOINT_LABELS), len(v_dec)))
        for k in range(len(KEYPOINT_LABELS)):
            np.add.at(w_np[k], nearest, w_full[k])
        w = torch.as_tensor(w_np)
    _KEYPOINT_WEIGHTS[key] = w
    return w


# ---------------------------------------------------------------------------------------------------------
# anny cache pruning
def _cache_key(func: Any, **kwargs: Any) -> str:
    """The file stem anny's ``cache_builder`` gives ``func(**kwargs)`` (mirrors anny 0.6.2's key)."""
    import hashlib

    from anny.models.model_data import _get_builder_metadata

    meta = _get_builder_metadata(func.__wrapped__, **kwargs)
    return f"{func.__name__}_{hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()[:32]}"


def cache_files_of(model: Any) -> tuple[str, list[str]]:
    """For an anny model: (the compact cache file it reads, the intermediate cache files built on the way).

    Names only (``<builder>_<hash>.safetensors``), relative to ``<ANNY_CACHE_DIR>/v<data version>/``.
    """
    from anny.models import build_compact_model_data, build_model_data
    from anny.models.full_model import load_data
    from anny.models.model_data import RigConfig, TopologyConfig

    cfg = model.config
    rig = RigConfig.from_string(cfg.rig) if isinstance(cfg.rig, str) else cfg.rig
    topo = TopologyConfig.from_string(cfg.topology) if isinstance(cfg.topology, str) else cfg.topology
    common = dict(rig=rig, topology=topo, local_changes=cfg.local_changes, facial_actions=cfg.facial_actions)
    rank = cfg.phenotype_blendshapes if isinstance(cfg.phenotype_blendshapes, int) else None
    compact = _cache_key(build_compact_model_data, **common, phenotypes=cfg.phenotypes, rank=rank)
    inter = [_cache_key(build_model_data, **common)]
    # the raw asset parse: MakeHuman topologies load it with their own eyes/tongue flags; the others are
    # transferred from the full "anny" topology (eyes and tongue kept)
    src_topo = topo if topo.base_mesh == "makehuman" else TopologyConfig.from_string("anny")
    src_rig = rig
    if topo.base_mesh != "makehuman":
        from anny.models.retopology import with_bone_orientation

        src_rig = with_bone_orientation(rig, "blender")
    try:
        rig_file, weights_file = src_rig.resolve_filenames()
        if rig_file is not None and weights_file is not None:
            inter.append(
                _cache_key(load_data, rig_filename=rig_file, weights_filename=weights_file,
                           eyes=src_topo.eyes, tongue=src_topo.tongue)
            )
    except Exception:  # noqa: BLE001 - an unknown rig layout: keep the raw parse rather than guess
        pass
    return compact + ".safetensors", [n + ".safetensors" for n in inter]


def prune_anny_cache(
    cache_dir: str | os.PathLike | None = None,
    configs: list[tuple[str, list[str]]] | None = None,
    *,
    models: list[Any] | None = None,
) -> list[Path]:
    """Delete anny cache files that are never read back once a model's compact file exists.

    anny reads only ``build_compact_model_data_*`` on later constructions; ``build_model_data_*`` and
    ``load_data_*`` are intermediates (~0.8 GB per topology). A file is deleted only when it is an
    intermediate of a configuration whose compact file is present in the same folder.

    Parameters
    ----------
    cache_dir : anny's cache folder (default: the current ``ANNY_CACHE_DIR``); its ``v*`` subfolders are pruned
    configs : (compact file name, [intermediate file names]) pairs, e.g. from :func:`cache_files_of`
    models : anny models whose configurations are added to ``configs``

    Returns
    -------
    list of Path: the deleted files.
    """
    if cache_dir is None:
        from anny.paths import get_anny_cache_path

        cache_dir = get_anny_cache_path()
    root = Path(cache_dir)
    pairs = list(configs or []) + [cache_files_of(m) for m in (models or [])]
    deleted: list[Path] = []
    if not root.is_dir():
        return deleted
    folders = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith("v"))
    for folder in folders:
        for compact, intermediates in pairs:
            if not compact.startswith("build_compact_model_data_") or not (folder / compact).is_file():
                continue
            for name in intermediates:
                if name.startswith("build_compact_model_data_") or "/" in name or os.sep in name:
                    continue  # never delete a compact file, never leave the folder
                p = folder / name
                if p.is_file():
                    p.unlink()
                    deleted.append(p)
    return deleted


# ---------------------------------------------------------------------------------------------------------
# Geometry checks
def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals of a triangle mesh ((V, 3) vertices, (F, 3) faces)."""
    tri = vertices[faces]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    vn = np.zeros_like(vertices)
    for k in range(3):
        np.add.at(vn, faces[:, k], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def self_intersection_fraction(
    vertices: np.ndarray, faces: np.ndarray, *, offset: float = INSIDE_OFFSET, stride: int = 1
) -> float:
    """Fraction of vertices that lie inside the body: a cheap self-intersection measure.

    Each vertex is pushed ``offset`` (metres) outwards along its normal; on a body without
    self-intersection that point is outside (winding number ~0), while a vertex buried in another body part
    (an arm through the torso, thighs through the belly) stays inside (winding number ~1).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int, consistently oriented, outward normals
    offset : metres
    stride : test every ``stride``-th vertex only (speed)

    Returns
    -------
    float in [0, 1]
    """
    import igl

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    q = (v + offset * vertex_normals(v, f))[:: max(1, int(stride))]
    w = igl.fast_winding_number(v, f, q)
    return float(np.mean(w > 0.5))


# ---------------------------------------------------------------------------------------------------------
# Sampling
def _shape_distribution(model: Any) -> Any:
    from anny.shape_distribution import SimpleShapeDistribution

    lo, hi = (torch.tensor(a, dtype=model.dtype) for a in ADULT_AGE_RANGE)
    return SimpleShapeDistribution(model, morphological_age_distribution=torch.distributions.Uniform(lo, hi))


def sample_phenotypes(model: Any, n: int, rng: np.random.Generator | int) -> tuple[np.ndarray, np.ndarray]:
    """Adult phenotypes from anny's calibrated prior.

    Parameters
    ----------
    model : anny model
    n : number of bodies
    rng : generator or seed (a torch seed is drawn from it; torch's global RNG state is left untouched)

    Returns
    -------
    phenotypes : (n, 6) float64, columns in ``model.phenotype_labels`` order, values in [0, 1]
    morphological_age : (n,) float64 years
    """
    rng = as_generator(rng)
    dist = _shape_distribution(model)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(rng.integers(0, 2**63 - 1)))
        age, ph = dist.sample(n)
    cols = np.stack([ph[k].detach().double().cpu().numpy() for k in model.phenotype_labels], axis=1)
    return np.clip(cols, 0.0, 1.0), age.detach().double().cpu().numpy()


def _posed(model: Any, phenotypes: np.ndarray, pose: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Canonical-frame vertices (B, V, 3) and 21 keypoints (B, 21, 3), pelvis (root joint) at the origin."""
    kw = {k: torch.as_tensor(phenotypes[:, i], dtype=model.dtype) for i, k in enumerate(model.phenotype_labels)}
    with torch.no_grad():
        out = model(pose_parameters=pose.to(model.dtype), phenotype_kwargs=kw)
    verts = out["vertices"].double()
    verts = verts - out["rest_bone_heads"][:, :1].double()  # the root joint is never rotated: it stays put
    kp = torch.einsum("kv,bvd->bkd", keypoint_weights(model), verts)
    return anny_to_canonical(verts.numpy()), anny_to_canonical(kp.numpy())


def _split_streams(seed: int) -> dict[str, dict[str, Any]]:
    """Independent (shape, pose) SeedSequences for train and test, with their spawn keys."""
    root = np.random.SeedSequence(seed)
    out = {}
    for split, ss in zip(("train", "test"), root.spawn(2)):
        shape_ss, pose_ss = ss.spawn(2)
        out[split] = {
            "shape": shape_ss, "pose": pose_ss,
            "keys": {"entropy": seed, "shape_spawn_key": list(shape_ss.spawn_key),
                     "pose_spawn_key": list(pose_ss.spawn_key)},
        }
    return out


def _npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """A .npz archive with fixed timestamps (``numpy.savez`` stamps the current time: bytes would differ)."""
    buf = _io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            arr = _io.BytesIO()
            np.lib.format.write_array(arr, np.ascontiguousarray(arrays[name]), allow_pickle=False)
            zf.writestr(info, arr.getvalue())
    return buf.getvalue()


def _json_bytes(obj: Any) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=True) + "\n").encode("utf-8")


def _check_count(name: str, n: Any, minimum: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < minimum:
        raise InputError(f"{name} must be an integer >= {minimum}, got {n!r}")
    return int(n)


def make_humans(
    out_dir: str | os.PathLike,
    n_train: int,
    n_test: int,
    seed: int,
    topology: str = DEFAULT_TOPOLOGY,
    *,
    progress: bool = True,
    bent_fraction: float = 0.1,
    max_inside_fraction: float = MAX_INSIDE_FRACTION,
    max_rounds: int = 50,
) -> dict[str, Any]:
    """Write a synthetic human data set (layout in DEVELOPING.md, "ifmatch data humans").

    Parameters
    ----------
    out_dir : output folder (created; existing files of the same names are replaced)
    n_train, n_test : numbers of bodies (``tr_reg_000`` .. train first, then test)
    seed : non-negative integer; same seed and arguments => byte-identical files
    topology : anny topology (default the watertight 13,348-vertex ``anny-noeyes-notongue``)
    progress : show a tqdm bar
    bent_fraction : fraction of strongly bent poses per split
    max_inside_fraction : reject bodies with a larger :func:`self_intersection_fraction`
    max_rounds : give up (InputError) when a split still lacks bodies after this many redraw rounds

    Returns
    -------
    dict: ``out_dir``, ``train``/``test`` name lists, ``rejected`` (per split), ``seconds``,
    ``bodies_per_second``.
    """
    import time

    from tqdm.auto import tqdm

    n_train = _check_count("n_train", n_train, 1)
    n_test = _check_count("n_test", n_test, 0)
    seed = _check_count("seed", seed, 0)
    if not 0.0 <= float(bent_fraction) <= 1.0:
        raise InputError(f"bent_fraction must lie in [0, 1], got {bent_fraction}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    model = load_anny(topology)
    try:
        prune_anny_cache(models=[model])
    except OSError:
        pass  # a read-only cache is fine: pruning only saves disk
    rig = poses.PoseRig.from_model(model)
    faces = model.get_triangular_faces().cpu().numpy().astype(np.int64)
    (out / "meshes").mkdir(parents=True, exist_ok=True)

    # template: mean adult phenotype, rest (A-)pose
    tmpl_ph = np.array([[TEMPLATE_PHENOTYPE[k] for k in model.phenotype_labels]])
    tv, _ = _posed(model, tmpl_ph, torch.eye(4, dtype=model.dtype).expand(1, rig.bone_count, 4, 4))
    save_mesh(out / "template.ply", tv[0], faces)

    streams = _split_streams(seed)
    counts = {"train": n_train, "test": n_test}
    names = {"train": [f"tr_reg_{i:03d}" for i in range(n_train)],
             "test": [f"tr_reg_{i:03d}" for i in range(n_train, n_train + n_test)]}
    keypoints: dict[str, np.ndarray] = {}
    bodies: list[dict[str, Any]] = []
    rejected = {"train": 0, "test": 0}
    bar = tqdm(total=n_train + n_test, desc="anny bodies", unit="body", disable=not progress)
    for split in ("train", "test"):
        shape_rng = np.random.default_rng(streams[split]["shape"])
        pose_rng = np.random.default_rng(streams[split]["pose"])
        done = 0
        rounds = 0
        while done < counts[split]:
            rounds += 1
            if rounds > max_rounds:
                raise InputError(
                    f"{split}: only {done} of {counts[split]} bodies passed the self-intersection test "
                    f"(max_inside_fraction={max_inside_fraction}); raise it"
                )
            want = min(BATCH, counts[split] - done)
            ph, age = sample_phenotypes(model, want, shape_rng)
            pose, recs = poses.sample_poses(rig, want, pose_rng, bent_fraction=bent_fraction, dtype=model.dtype)
            verts, kps = _posed(model, ph, pose)
            for b in range(want):
                inside = self_intersection_fraction(verts[b], faces, stride=INSIDE_STRIDE)
                if inside > max_inside_fraction:
                    rejected[split] += 1
                    continue
                name = names[split][done]
                save_mesh(out / "meshes" / f"{name}.ply", verts[b], faces)
                keypoints[name] = kps[b].astype(np.float32)
                bodies.append({
                    "name": name, "split": split,
                    "phenotype": {k: float(ph[b, i]) for i, k in enumerate(model.phenotype_labels)},
                    "morphological_age": float(age[b]),
                    "pose": recs[b],
                    "inside_fraction": inside,
                })
                done += 1
                bar.update(1)
                if done == counts[split]:
                    break
    bar.close()

    atomic_write_bytes(out / "keypoints.npz", _npz_bytes(keypoints))
    atomic_write_bytes(out / "split.json", _json_bytes(
        {"train": names["train"], "test": names["test"], "topology": topology, "seed": seed}))
    import anny

    params = {
        "seed": seed,
        "topology": topology,
        "anny_version": anny.__version__,
        "n_vertices": int(verts.shape[1]),
        "n_faces": int(len(faces)),
        "frame": "canonical: Y up, facing +Z, +X subject's left, metres; anny (x, y, z) -> (x, z, -y); "
                 "root joint (pelvis) at the origin",
        "skinning_method": "lbs",
        "pose_parameterization": "local-ref",
        "shape_prior": {"name": "anny.shape_distribution.SimpleShapeDistribution",
                        "morphological_age_range": list(ADULT_AGE_RANGE)},
        "template": {"phenotype": dict(TEMPLATE_PHENOTYPE), "pose": "rest (anny A-pose)"},
        "pose_sampler": {"templates": list(poses.DEFAULT_TEMPLATES), "bent_fraction": float(bent_fraction),
                         "noise_deg": poses.NOISE_DEG, "joint_ranges": poses.JOINT_RANGES},
        "self_intersection": {"max_inside_fraction": max_inside_fraction, "offset_m": INSIDE_OFFSET,
                              "vertex_stride": INSIDE_STRIDE,
                              "rejected": rejected},
        "streams": {split: streams[split]["keys"] for split in ("train", "test")},
        "keypoint_labels": list(KEYPOINT_LABELS),
        "bodies": bodies,
    }
    atomic_write_bytes(out / "params.json", _json_bytes(params))
    seconds = time.perf_counter() - t0
    return {
        "out_dir": str(out), "train": names["train"], "test": names["test"], "rejected": rejected,
        "seconds": seconds, "bodies_per_second": (n_train + n_test) / seconds,
    }


# ---------------------------------------------------------------------------------------------------------
# Command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ifmatch data humans`` (shared with ``data_scripts/make_humans.py``)."""
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--n-train", type=int, required=True, metavar="N", help="number of training bodies")
    p.add_argument("--n-test", type=int, default=0, metavar="M",
                   help="number of held-out test bodies (independent shape and pose stream; default 0)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="random seed; the same seed gives byte-identical files (default 0)")
    p.add_argument("--topology", default=DEFAULT_TOPOLOGY, metavar="T",
                   help=f"anny mesh topology (default {DEFAULT_TOPOLOGY}, 13,348 vertices, watertight; "
                        "notoes_collapse10pc has 1,229 vertices)")
    p.add_argument("--bent-fraction", type=float, default=0.1, metavar="F",
                   help="fraction of strongly bent poses (default 0.1, as in the paper)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ifmatch data humans``."""
    res = make_humans(args.out, args.n_train, args.n_test, args.seed, args.topology,
                      progress=not args.no_progress, bent_fraction=args.bent_fraction)
    print(f"wrote {len(res['train'])} train + {len(res['test'])} test bodies to {res['out_dir']} "
          f"({res['bodies_per_second']:.1f} bodies/s, rejected {sum(res['rejected'].values())})")
    return 0


def add_cli(subparsers: Any) -> None:
    """Register ``humans`` under ``ifmatch data``."""
    p = subparsers.add_parser(
        "humans",
        help="synthetic anny bodies with dense ground-truth correspondence (the SURREAL stand-in)",
        description="Write synthetic human bodies (shared topology: vertex index = correspondence): "
                    "template.ply, meshes/tr_reg_NNN.ply (train, then test), keypoints.npz, split.json, "
                    "params.json. Shapes from anny's adult prior, poses from activity templates plus 10%% "
                    "strongly bent bodies; canonical frame (Y up, facing +Z, metres).",
    )
    add_arguments(p)
    p.set_defaults(func=run_cli)
