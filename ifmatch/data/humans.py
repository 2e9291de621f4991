"""Synthetic human bodies from anny: the stand-in for the paper's SURREAL training set (``ifmatch data humans``).

Every body shares anny's mesh topology, so vertex index = ground-truth correspondence. A *family* names the
shape and pose distributions (:mod:`ifmatch.data.shapes`, :mod:`ifmatch.data.pose_templates`): ``wide``
(the default of ``ifmatch data humans``: anny's whole phenotype range, ages 18-80, wide activity templates,
the open-world benchmark's region held out) or ``classic`` (ifmatch 0.1's bodies byte for byte: anny's
WHO-calibrated adult prior, ages 18-75, the first activity templates; the default of :func:`make_humans` so
that the notebooks and the demo are unchanged). 10% of the poses are strongly bent. Bodies are written in
the canonical frame (Y up, facing +Z, +X the subject's left, metres) with the pelvis (anny's root joint) at
the origin. The family is recorded in ``split.json`` and ``params.json``.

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
import sys
import threading
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from ifmatch.data import pose_templates, poses, shapes
from ifmatch.data.io import anny_to_canonical, atomic_write_bytes, save_mesh
from ifmatch.data.rng import as_generator  # noqa: F401  (the data modules' one seed helper; tests/test_rng.py)
from ifmatch.data.shapes import ADULT_AGE_RANGE, sample_phenotypes
from ifmatch.errors import InputError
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
FAMILIES: tuple[str, ...] = ("wide", "classic")  # body families (pose + shape) of ``ifmatch data humans``
CLI_DEFAULT_FAMILY = "wide"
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


def _folder_bytes(folder: Path) -> int:
    total = 0
    for p in folder.rglob("*"):
        try:
            total += p.stat().st_size if p.is_file() else 0
        except OSError:  # a file renamed or deleted while we look
            pass
    return total


class CacheBuildProgress:
    """While anny constructs a model, watch its cache folder: once files are being written (a first build)
    or the construction has taken ``patience`` seconds (a warm one takes about 1.5 s; a first build parses
    the assets for a while before it writes anything), print one message and show a tqdm bar of the
    megabytes written, with the elapsed time (anny's build is a single call, so the folder's growth is the
    only progress there is to show). A warm construction stays silent.

    Parameters
    ----------
    folder : anny's cache folder
    label : what is being built (for the message)
    expected_mb : the bar's total (about 800 MB per topology for anny 0.6.2)
    enabled : False shows nothing
    interval : seconds between looks
    stream : where the message and the bar go (default ``sys.stderr``)
    patience : seconds after which a construction that wrote nothing yet is announced all the same
    """

    def __init__(self, folder: Path, label: str, *, expected_mb: float = 800.0, enabled: bool = True,
                 interval: float = 0.5, stream: Any = None, patience: float = 10.0) -> None:
        self.folder, self.label, self.expected_mb, self.enabled = Path(folder), label, expected_mb, enabled
        self.interval, self.stream, self.patience = interval, stream, patience
        self.messages = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bar: Any = None

    def _watch(self) -> None:
        from tqdm.auto import tqdm

        start, t0 = _folder_bytes(self.folder), time.monotonic()
        while not self._stop.wait(self.interval):
            grown = (_folder_bytes(self.folder) - start) / 1e6
            if self._bar is None and (grown > 1.0 or time.monotonic() - t0 > self.patience):
                stream = self.stream or sys.stderr
                print(f"anny: constructing {self.label}; on first use anny builds its cache in {self.folder} "
                      f"(about a minute on an idle machine, ~{self.expected_mb:.0f} MB written, ~1.7 GB of memory)",
                      file=stream, flush=True)
                self.messages += 1
                self._bar = tqdm(total=self.expected_mb, unit="MB", desc="anny cache", file=stream,
                                 bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} MB [{elapsed}]")
            if self._bar is not None:
                self._bar.n = min(grown, self.expected_mb)
                self._bar.refresh()

    def __enter__(self) -> "CacheBuildProgress":
        if self.enabled:
            self._thread = threading.Thread(target=self._watch, name="anny-cache-progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._bar is not None:
            self._bar.close()


def load_anny(topology: str = DEFAULT_TOPOLOGY, *, progress: bool = True) -> Any:
    """The anny full-body model for ``topology`` (local-ref poses, LBS skinning, float64), cached per process.

    The project's anny cache is used (:func:`ifmatch.paths.setup_anny_cache`); a topology whose cache is
    missing is built by anny (about 60 s and 1.7 GB the first time), with a message and a progress bar on
    stderr (:class:`CacheBuildProgress`) unless ``progress`` is False. ``sys.stdout`` is the same object
    before and after: anny's warp helpers replace it with ``sys.__stdout__`` when they are imported, which
    sends every later print of a Jupyter kernel to the wrong place.
    """
    if not isinstance(topology, str) or not topology:
        raise InputError(f"topology must be a non-empty string, got {topology!r}")
    if topology.startswith(("smpl", "legacy_default", "anny_from_soma")):
        raise InputError(f"anny topology {topology!r} is not usable offline here; use {DEFAULT_TOPOLOGY!r}")
    if topology not in _MODELS:
        cache = setup_anny_cache()
        stdout = sys.stdout
        try:
            import anny

            sys.stdout = stdout
            with CacheBuildProgress(cache, f"topology {topology!r}", enabled=progress):
                model = anny.Anny(topology=topology, skinning_method="lbs", pose_parameterization="local-ref")
        except (KeyError, ValueError) as exc:
            raise InputError(f"anny cannot build topology {topology!r}: {str(exc).splitlines()[0]}") from exc
        finally:
            sys.stdout = stdout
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
def _posed(model: Any, phenotypes: np.ndarray, pose: torch.Tensor) -> tuple[np.ndarray, np.ndarray]:
    """Canonical-frame vertices (B, V, 3) and 21 keypoints (B, 21, 3), pelvis (root joint) at the origin."""
    kw = {k: torch.as_tensor(phenotypes[:, i], dtype=model.dtype) for i, k in enumerate(model.phenotype_labels)}
    with torch.no_grad():
        out = model(pose_parameters=pose.to(model.dtype), phenotype_kwargs=kw)
    verts = out["vertices"].double()
    verts = verts - out["rest_bone_heads"][:, :1].double()  # the root joint only turns about itself: it stays put
    kp = torch.einsum("kv,bvd->bkd", keypoint_weights(model), verts)
    return anny_to_canonical(verts.numpy()), anny_to_canonical(kp.numpy())


def _split_streams(seed: int, splits: tuple[str, ...] = ("train", "test")) -> dict[str, dict[str, Any]]:
    """Independent (shape, pose) SeedSequences per split, with their spawn keys."""
    root = np.random.SeedSequence(seed)
    out = {}
    for split, ss in zip(splits, root.spawn(len(splits))):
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


def check_family(family: Any) -> str:
    """A body family name of :data:`FAMILIES` (``InputError`` otherwise)."""
    if family not in FAMILIES:
        raise InputError(f"unknown body family {family!r}; choose from {', '.join(FAMILIES)}")
    return str(family)


def check_out_dir(out: Path, overwrite: bool) -> None:
    """Refuse an output path that is a file, or a non-empty folder unless ``overwrite``."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if not overwrite and out.is_dir() and any(out.iterdir()):
        raise InputError(f"{out}: folder is not empty (pass --overwrite to replace its bodies)")


@dataclass
class Bodies:
    """Bodies drawn for one split (what :func:`draw_split` returns)."""

    vertices: list[np.ndarray] = field(default_factory=list)  # (V, 3) each, canonical frame, metres
    keypoints: list[np.ndarray] = field(default_factory=list)  # (21, 3) float32 each
    records: list[dict[str, Any]] = field(default_factory=list)  # JSON-able: phenotype, age, pose, inside
    rejected: int = 0
    rejected_by_template: dict[str, int] = field(default_factory=dict)
    drawn_by_template: dict[str, int] = field(default_factory=dict)


def draw_split(
    model: Any, rig: poses.PoseRig, faces: np.ndarray, n: int, streams: Mapping[str, Any], family: str, *,
    bent_fraction: float | None, max_inside_fraction: float, max_rounds: int, on_body: Any = None,
    label: str = "bodies", pose_family: str | None = None, shape_family: str | None = None,
) -> Bodies:
    """Draw ``n`` bodies of a family from one split's (shape, pose) streams, rejecting self-intersecting ones.

    Parameters
    ----------
    model, rig, faces : anny model, its :class:`~ifmatch.data.poses.PoseRig`, (F, 3) faces
    n : number of bodies
    streams : {"shape": SeedSequence, "pose": SeedSequence}
    family : body family (pose and shape family of the same name unless ``pose_family`` / ``shape_family``)
    bent_fraction : fraction of ``bent`` poses (None: the pose family's)
    max_inside_fraction : bodies with a larger :func:`self_intersection_fraction` are redrawn
    max_rounds : batches of redraws before giving up (``InputError``)
    on_body : called once per accepted body (a progress bar's ``update``)
    label : the split's name in error messages
    """
    shape_rng = np.random.default_rng(streams["shape"])
    pose_rng = np.random.default_rng(streams["pose"])
    out = Bodies()
    for _ in range(max_rounds):
        if len(out.records) == n:
            return out
        want = min(BATCH, n - len(out.records))
        ph, age = shapes.sample_shapes(model, want, shape_rng, shape_family or family)
        pose, recs = poses.sample_poses(rig, want, pose_rng, bent_fraction=bent_fraction, dtype=model.dtype,
                                        family=pose_family or family)
        verts, kps = _posed(model, ph, pose)
        for b in range(want):
            inside = self_intersection_fraction(verts[b], faces, stride=INSIDE_STRIDE)
            tname = recs[b]["template"]
            out.drawn_by_template[tname] = out.drawn_by_template.get(tname, 0) + 1
            if inside > max_inside_fraction:
                out.rejected += 1
                out.rejected_by_template[tname] = out.rejected_by_template.get(tname, 0) + 1
                continue
            out.vertices.append(verts[b])
            out.keypoints.append(kps[b].astype(np.float32))
            out.records.append({
                "phenotype": {k: float(ph[b, i]) for i, k in enumerate(model.phenotype_labels)},
                "morphological_age": float(age[b]), "pose": recs[b], "inside_fraction": inside,
            })
            if on_body is not None:
                on_body(1)
            if len(out.records) == n:
                return out
    if len(out.records) == n:
        return out
    raise InputError(
        f"{label}: only {len(out.records)} of {n} bodies passed the self-intersection test "
        f"(max_inside_fraction={max_inside_fraction}); raise it"
    )


def _params(family: str, seed: int, topology: str, model: Any, n_faces: int, streams: dict, bent_fraction: float | None,
            max_inside_fraction: float, rejected: dict, bodies: list) -> dict[str, Any]:
    """The ``params.json`` record (classic keeps ifmatch 0.1's keys and values; ``family`` is added)."""
    import anny

    fam = poses.get_family(family)
    bent_fraction = fam.bent_fraction if bent_fraction is None else float(bent_fraction)
    if family == "classic":
        shape_prior = {"name": "anny.shape_distribution.SimpleShapeDistribution",
                       "morphological_age_range": list(shapes.ADULT_AGE_RANGE)}
        pose_sampler = {"templates": list(poses.DEFAULT_TEMPLATES), "bent_fraction": float(bent_fraction),
                        "noise_deg": poses.NOISE_DEG, "joint_ranges": poses.JOINT_RANGES}
    else:
        shape_prior = {"name": family, "description": shapes.SHAPE_FAMILY_NOTES[family],
                       "morphological_age_range": list(shapes.WIDE_AGE_RANGE),
                       "held_out_block": {k: list(v) for k, v in shapes.HELD_OUT_SHAPE.items()},
                       "held_out_margin": shapes.HELD_OUT_MARGIN}
        pose_sampler = {**fam.describe(), "bent_fraction": bent_fraction,
                        "held_out_boxes": dict(pose_templates.HELD_OUT_BOXES)}
    return {
        "seed": seed,
        "family": family,
        "topology": topology,
        "anny_version": anny.__version__,
        "n_vertices": int(len(model.template_vertices)),
        "n_faces": int(n_faces),
        "frame": "canonical: Y up, facing +Z, +X subject's left, metres; anny (x, y, z) -> (x, z, -y); "
                 "root joint (pelvis) at the origin",
        "skinning_method": "lbs",
        "pose_parameterization": "local-ref",
        "shape_prior": shape_prior,
        "template": {"phenotype": dict(TEMPLATE_PHENOTYPE), "pose": "rest (anny A-pose)"},
        "pose_sampler": pose_sampler,
        "self_intersection": {"max_inside_fraction": max_inside_fraction, "offset_m": INSIDE_OFFSET,
                              "vertex_stride": INSIDE_STRIDE, "rejected": rejected},
        "streams": {split: streams[split]["keys"] for split in ("train", "test")},
        "keypoint_labels": list(KEYPOINT_LABELS),
        "bodies": bodies,
    }


def write_template(model: Any, rig: poses.PoseRig, faces: np.ndarray, path: Path) -> None:
    """The template body: mean adult phenotype, rest (A-)pose, canonical frame."""
    tmpl_ph = np.array([[TEMPLATE_PHENOTYPE[k] for k in model.phenotype_labels]])
    tv, _ = _posed(model, tmpl_ph, torch.eye(4, dtype=model.dtype).expand(1, rig.bone_count, 4, 4))
    save_mesh(path, tv[0], faces)


def _remove_stale_meshes(folder: Path, keep: set[str]) -> None:
    """Delete ``tr_reg_*.ply`` files of an earlier data set that the new one does not rewrite."""
    for p in folder.glob("tr_reg_*.ply"):
        if p.stem not in keep:
            p.unlink()


def _write_bodies(out: Path, names: dict[str, list[str]], drawn: dict[str, Bodies], faces: np.ndarray,
                  ) -> tuple[list[dict[str, Any]], dict[str, dict[str, int]]]:
    """Write the meshes and keypoints.npz of every split; returns the body records and the draw counts."""
    keypoints: dict[str, np.ndarray] = {}
    records: list[dict[str, Any]] = []
    stats: dict[str, dict[str, int]] = {"rejected": {}, "rejected_by_template": {}, "drawn_by_template": {}}
    for split, got in drawn.items():
        for name, v, k, rec in zip(names[split], got.vertices, got.keypoints, got.records):
            save_mesh(out / "meshes" / f"{name}.ply", v, faces)
            keypoints[name] = k
            records.append({"name": name, "split": split, **rec})
        stats["rejected"][split] = got.rejected
        for key in ("rejected_by_template", "drawn_by_template"):
            for t, c in getattr(got, key).items():
                stats[key][t] = stats[key].get(t, 0) + c
    atomic_write_bytes(out / "keypoints.npz", _npz_bytes(keypoints))
    return records, stats


def _check_arguments(n_train: Any, n_test: Any, seed: Any, family: Any, bent_fraction: Any) -> tuple[int, int, int, str]:
    n_train = _check_count("n_train", n_train, 1)
    n_test = _check_count("n_test", n_test, 0)
    seed = _check_count("seed", seed, 0)
    family = check_family(family)
    if bent_fraction is not None and not 0.0 <= float(bent_fraction) <= 1.0:
        raise InputError(f"bent_fraction must lie in [0, 1], got {bent_fraction}")
    return n_train, n_test, seed, family


def _prepared_model(topology: str, progress: bool) -> tuple[Any, poses.PoseRig, np.ndarray]:
    """The anny model (its cache pruned), its pose rig and its (F, 3) int64 faces."""
    model = load_anny(topology, progress=progress)
    try:
        prune_anny_cache(models=[model])
    except OSError:
        pass  # a read-only cache is fine: pruning only saves disk
    return model, poses.PoseRig.from_model(model), model.get_triangular_faces().cpu().numpy().astype(np.int64)


def make_humans(
    out_dir: str | os.PathLike,
    n_train: int,
    n_test: int,
    seed: int,
    topology: str = DEFAULT_TOPOLOGY,
    *,
    family: str = "classic",
    progress: bool = True,
    bent_fraction: float | None = None,
    max_inside_fraction: float = MAX_INSIDE_FRACTION,
    max_rounds: int = 50,
    overwrite: bool = True,
) -> dict[str, Any]:
    """Write a synthetic human data set (layout in DEVELOPING.md, "ifmatch data humans").

    Parameters
    ----------
    out_dir : output folder (created)
    n_train, n_test : numbers of bodies (``tr_reg_000`` .. train first, then test)
    seed : non-negative integer; same seed, family and arguments => byte-identical files
    topology : anny topology (default the watertight 13,348-vertex ``anny-noeyes-notongue``)
    family : ``classic`` (default of this function: ifmatch 0.1's bodies, byte for byte) or ``wide`` (the
        default of ``ifmatch data humans``); see :mod:`ifmatch.data.pose_templates` and
        :mod:`ifmatch.data.shapes`
    progress : show a tqdm bar
    bent_fraction : fraction of strongly bent poses per split (None: the family's, 0.1)
    max_inside_fraction : reject bodies with a larger :func:`self_intersection_fraction`
    max_rounds : give up (InputError) when a split still lacks bodies after this many redraw batches
    overwrite : replace the bodies of a non-empty ``out_dir`` (its other ``tr_reg_*.ply`` are deleted);
        False refuses a non-empty folder

    Returns
    -------
    dict: ``out_dir``, ``family``, ``train``/``test`` name lists, ``rejected`` (per split),
    ``rejected_by_template`` / ``drawn_by_template`` (both splits), ``seconds``, ``bodies_per_second``.
    """
    from tqdm.auto import tqdm

    n_train, n_test, seed, family = _check_arguments(n_train, n_test, seed, family, bent_fraction)
    t0 = time.perf_counter()
    out = Path(out_dir)
    check_out_dir(out, overwrite)
    model, rig, faces = _prepared_model(topology, progress)
    (out / "meshes").mkdir(parents=True, exist_ok=True)
    write_template(model, rig, faces, out / "template.ply")

    streams = _split_streams(seed)
    counts = {"train": n_train, "test": n_test}
    names = {"train": [f"tr_reg_{i:03d}" for i in range(n_train)],
             "test": [f"tr_reg_{i:03d}" for i in range(n_train, n_train + n_test)]}
    bar = tqdm(total=n_train + n_test, desc="anny bodies", unit="body", disable=not progress)
    drawn = {split: draw_split(model, rig, faces, counts[split], streams[split], family,
                               bent_fraction=bent_fraction, max_inside_fraction=max_inside_fraction,
                               max_rounds=max_rounds, on_body=bar.update, label=split)
             for split in ("train", "test")}
    bar.close()
    records, stats = _write_bodies(out, names, drawn, faces)
    split_json = {"train": names["train"], "test": names["test"], "topology": topology, "seed": seed,
                  "family": family}
    atomic_write_bytes(out / "split.json", _json_bytes(split_json))
    params = _params(family, seed, topology, model, len(faces), streams, bent_fraction, max_inside_fraction,
                     stats["rejected"], records)
    atomic_write_bytes(out / "params.json", _json_bytes(params))
    _remove_stale_meshes(out / "meshes", set(names["train"]) | set(names["test"]))
    seconds = time.perf_counter() - t0
    return {
        "out_dir": str(out), "family": family, "train": names["train"], "test": names["test"],
        **stats, "seconds": seconds, "bodies_per_second": (n_train + n_test) / seconds,
    }


# ---------------------------------------------------------------------------------------------------------
# Command line
def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``ifmatch data humans`` (shared with ``data_scripts/make_humans.py``)."""
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created; must be empty unless "
                   "--overwrite)")
    p.add_argument("--n-train", type=int, required=True, metavar="N", help="number of training bodies (>= 1)")
    p.add_argument("--n-test", type=int, default=0, metavar="M",
                   help="number of held-out test bodies (independent shape and pose stream; default 0)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="random seed (>= 0); the same seed and family give byte-identical files (default 0)")
    p.add_argument("--family", default=CLI_DEFAULT_FAMILY, metavar="F",
                   help=f"body family: {' or '.join(FAMILIES)} (default {CLI_DEFAULT_FAMILY}: wide poses "
                        "and shapes, the open-world benchmark's region held out; classic: ifmatch 0.1's "
                        "sampler, byte for byte)")
    p.add_argument("--topology", default=DEFAULT_TOPOLOGY, metavar="T",
                   help=f"anny mesh topology (default {DEFAULT_TOPOLOGY}, 13,348 vertices, watertight; "
                        "notoes_collapse10pc has 1,229 vertices)")
    p.add_argument("--bent-fraction", type=float, default=None, metavar="F",
                   help="fraction of strongly bent poses (default 0.1, as in the paper)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the bodies of a non-empty --out folder (its other tr_reg_*.ply are deleted)")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def run_cli(args: argparse.Namespace) -> int:
    """Entry point of ``ifmatch data humans``."""
    res = make_humans(args.out, args.n_train, args.n_test, args.seed, args.topology, family=args.family,
                      progress=not args.no_progress, bent_fraction=args.bent_fraction, overwrite=args.overwrite)
    print(f"wrote {len(res['train'])} train + {len(res['test'])} test bodies ({res['family']} family) to "
          f"{res['out_dir']} ({res['bodies_per_second']:.1f} bodies/s, rejected {sum(res['rejected'].values())})")
    return 0


def add_cli(subparsers: Any) -> None:
    """Register ``humans`` under ``ifmatch data``."""
    p = subparsers.add_parser(
        "humans",
        help="synthetic anny bodies with dense ground-truth correspondence (the SURREAL stand-in)",
        description="Write synthetic human bodies (shared topology: vertex index = correspondence): "
                    "template.ply, meshes/tr_reg_NNN.ply (train, then test), keypoints.npz, split.json, "
                    "params.json. Family 'wide' (default): shapes across anny's whole phenotype range (ages "
                    "18-80), poses from activity templates (turns, crossed arms, arms overhead, hands behind "
                    "back/head, crouches, kneeling, one leg, bending forward, per-body-part mixes) plus 10% "
                    "strongly bent bodies; family 'classic': ifmatch 0.1's bodies. Canonical frame (Y up, "
                    "facing +Z, metres).",
    )
    add_arguments(p)
    p.set_defaults(func=run_cli)
