"""Surface, near-surface and uniform samples with signed distances: the preprocessing of every shape.

Paper, supplementary "Pre-Processing": each shape (and, identically, the template) is scaled into the unit
sphere and aligned along Y; 400,000 points are sampled off the surface, aggressively close to it (surface
samples displaced by small Gaussian noise), with their signed distance; 20,000 surface points carry their
normals. The upstream code took these from DeepSDF's C++ tool: 47/50 of the volume samples near the
surface, 3/50 uniform in [-1, 1]^3, signs from 100 virtual scans, and wrote zero normals.

Here:

* surface samples are area-weighted with uniform barycentric coordinates and carry the **true face
  normals** (outward after :func:`ifmatch.data.sdf.orient_outward`), their face ids and barycentric
  coordinates (the template's pair gives the L_surf ground truth on every same-topology mesh,
  :func:`surface_targets`);
* near-surface samples are new surface samples plus isotropic Gaussian offsets, half with standard
  deviation ``sqrt(0.005) = 0.0707`` and half with ``sqrt(0.0005) = 0.0224``. These are DeepSDF's values
  (it draws ``N(0, variance)`` with variance 0.005 and 0.005 / 10, i.e. standard deviation = the square
  root) in DeepSDF's own frame, which is the same as ours: centre, divide by the largest vertex norm and
  by 1.03. For a 1.75 m body (radius ~0.9 m before scaling) they are about 6 cm and 2 cm, and the
  smaller one sits well inside the paper's SDR clamp eta = 0.1;
* signed distances come from :func:`ifmatch.data.sdf.signed_distance` (exact on watertight meshes, winding
  number otherwise), never from scans, and are computed on exactly the float32 points that are stored.

``preprocess_mesh`` returns the dict described in DEVELOPING.md ("Preprocessed shape"); ``preprocess_many``
and ``ifmatch preprocess`` write one ``.npz`` per mesh through the self-validating cache of
:mod:`ifmatch.data.cache`.
"""

from __future__ import annotations

import argparse
import ctypes
import math
import multiprocessing as mp
import os
import signal
import sys
import threading
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from tqdm import tqdm

from ifmatch import __version__
from ifmatch.data.cache import CacheWarning, atomic_save_npz, cache_key, cached_npz, load_entry
from ifmatch.errors import CacheError, IfmatchError, InputError
from ifmatch.mode import explicitly_quick
from ifmatch.paths import cache_dir
from ifmatch.data.io import MESH_SUFFIXES, check_mesh, check_out_not_input, load_mesh
from ifmatch.data.io import normalise as normalise_vertices
from ifmatch.data.rng import as_generator, check_seed
from ifmatch.data.sdf import METHODS, orient_outward, resolve_method, signed_distance

__all__ = [
    "NEAR_FRACTION",
    "SIGMAS",
    "SAMPLE_KEYS",
    "PREPROCESS_FORMAT",
    "MAX_SAMPLES",
    "default_sizes",
    "sample_surface",
    "sample_volume",
    "preprocess_mesh",
    "surface_targets",
    "preprocess_params",
    "check_preprocessed",
    "load_preprocessed",
    "preprocess_file",
    "preprocess_cached",
    "preprocess_many",
    "add_cli",
]

NEAR_FRACTION = 47 / 50
SIGMAS = (math.sqrt(0.005), math.sqrt(0.0005))
PREPROCESS_FORMAT = 1  # bump when the sampling changes: every cached entry then becomes stale
SAMPLE_KEYS = (
    "vertices",
    "faces",
    "normalisation_centre",
    "normalisation_scale",
    "surface_points",
    "surface_normals",
    "surface_face_ids",
    "surface_barycentric",
    "volume_points",
    "volume_sdf",
    "sdf_method",
)
FULL_SIZES = (20_000, 400_000)
MAX_SAMPLES = 20_000_000
"""The largest sample count per shape (50 x the paper's 400,000 volume samples; about 2 GB of memory)."""
QUICK_SIZES = (2_000, 20_000)


def default_sizes() -> tuple[int, int]:
    """``(n_surface, n_volume)``: (20000, 400000) as in the paper, (2000, 20000) with ``IFMATCH_MODE=quick``
    (set, not merely unset: see :mod:`ifmatch.mode`)."""
    return QUICK_SIZES if explicitly_quick() else FULL_SIZES


def _count(n: Any, name: str) -> int:
    """A sample count: a non-negative integer of at most :data:`MAX_SAMPLES` (checked before any allocation)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
        raise InputError(f"{name} must be a non-negative integer, got {n!r}")
    if n > MAX_SAMPLES:
        raise InputError(f"{name} must be at most {MAX_SAMPLES:,} samples per shape (the paper uses "
                         f"{FULL_SIZES[0]:,} surface and {FULL_SIZES[1]:,} volume samples), got {int(n):,}")
    return int(n)


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator | int | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Area-weighted uniform samples on a triangle mesh, with true face normals.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    n : int
        Number of samples.
    rng : numpy Generator or int seed

    Returns
    -------
    points : (n, 3) float64 array
        ``sum_k barycentric[:, k] * vertices[faces[face_ids, k]]``.
    normals : (n, 3) float64 array
        Unit normal of each sample's face (right-hand rule on the face's vertex order).
    face_ids : (n,) int64 array
        Faces chosen with probability proportional to area (zero-area faces never).
    barycentric : (n, 3) float64 array
        Uniform on the triangle (nonnegative, rows sum to 1).

    Raises
    ------
    InputError
        Bad mesh, negative ``n``, or a mesh with zero total area.
    """
    v, f = check_mesh(vertices, faces, "sample_surface")
    n = _count(n, "n")
    rng = as_generator(rng)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    dbl_area = np.linalg.norm(cross, axis=1)
    cdf = np.cumsum(dbl_area)
    total = cdf[-1]
    if not total > 0:
        raise InputError("sample_surface: the mesh has zero surface area")
    face_ids = np.searchsorted(cdf, rng.random(n) * total, side="right")
    face_ids = np.minimum(face_ids, len(f) - 1).astype(np.int64)
    uv = rng.random((n, 2))
    fold = uv.sum(axis=1) > 1.0
    uv[fold] = 1.0 - uv[fold]  # reflect into the lower triangle: uniform on the triangle
    bary = np.column_stack([1.0 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]])
    tri = v[f[face_ids]]  # (n, 3 corners, 3)
    points = np.einsum("nk,nkd->nd", bary, tri)
    normals = cross[face_ids] / dbl_area[face_ids, None]
    return points, normals, face_ids, bary


def sample_volume(
    vertices: np.ndarray,
    faces: np.ndarray,
    n: int,
    rng: np.random.Generator | int | None,
    *,
    near_fraction: float = NEAR_FRACTION,
    sigmas: Sequence[float] = SIGMAS,
    bound: float = 1.0,
    sdf_method: str = "auto",
    orient: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Near-surface and uniform samples with their signed distances (negative inside).

    Parameters
    ----------
    vertices : (V, 3) float array
        Usually normalised into the unit sphere (the sigmas and ``bound`` are in those units).
    faces : (F, 3) int array
    n : int
        Total number of samples.
    rng : numpy Generator or int seed
    near_fraction : float in [0, 1]
        ``round(n * near_fraction)`` near-surface samples (47/50 as DeepSDF), the rest uniform.
    sigmas : sequence of positive floats
        Standard deviations of the isotropic Gaussian offsets; the near-surface samples are split evenly
        between them (the first gets the remainder). Default ``(sqrt(0.005), sqrt(0.0005))``.
    bound : float
        Uniform samples are drawn in ``[-bound, bound]^3``.
    sdf_method : {"auto", "exact", "winding"}
        Passed to :func:`ifmatch.data.sdf.signed_distance`.
    orient : bool
        Passed to :func:`ifmatch.data.sdf.signed_distance` (False if the faces are already outward).

    Returns
    -------
    points : (n, 3) float32 array
        In blocks: near-surface with ``sigmas[0]``, with ``sigmas[1]``, ..., then uniform.
    sdf : (n,) float32 array
        Signed distance of each (float32) point to the mesh.
    """
    v, f = check_mesh(vertices, faces, "sample_volume")
    n = _count(n, "n")
    rng = as_generator(rng)
    if not (0.0 <= near_fraction <= 1.0):
        raise InputError(f"near_fraction must be in [0, 1], got {near_fraction}")
    sig = np.asarray(sigmas, dtype=np.float64).reshape(-1)
    if len(sig) == 0 or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
        raise InputError(f"sigmas must be positive finite numbers, got {sigmas!r}")
    if not (np.isfinite(bound) and bound > 0):
        raise InputError(f"bound must be positive, got {bound}")
    n_near = int(round(n * near_fraction))
    counts = np.full(len(sig), n_near // len(sig))
    counts[0] += n_near - counts.sum()
    base, _, _, _ = sample_surface(v, f, n_near, rng)
    scale = np.repeat(sig, counts)[:, None]
    near = base + rng.standard_normal((n_near, 3)) * scale
    uniform = rng.uniform(-bound, bound, size=(n - n_near, 3))
    points = np.concatenate([near, uniform], axis=0).astype(np.float32)
    sdf = signed_distance(points.astype(np.float64), v, f, method=sdf_method, orient=orient)
    return points, sdf.astype(np.float32)


def preprocess_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    n_surface: int | None = None,
    n_volume: int | None = None,
    seed: int = 0,
    normalise: bool = True,
    sdf_method: str = "auto",
    near_fraction: float = NEAR_FRACTION,
    sigmas: Sequence[float] = SIGMAS,
) -> dict[str, Any]:
    """Everything training needs about one mesh (or the template), in the normalised frame.

    Steps: normalise (bounding-box centre, largest norm x 1.03; skipped if ``normalise=False``), round the
    normalised vertices to float32 (so the stored mesh is exactly the one sampled), orient the faces
    consistently outward (triangle order kept, so face ids match the input topology), sample the surface
    and the volume. Surface and volume use independent streams of ``seed``, so changing one size does not
    change the other set.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    n_surface, n_volume : int, optional
        Default :func:`default_sizes` (20000 / 400000; 2000 / 20000 in quick mode).
    seed : int
    normalise : bool
    sdf_method : {"auto", "exact", "winding"}
    near_fraction, sigmas
        See :func:`sample_volume`.

    Returns
    -------
    dict with exactly :data:`SAMPLE_KEYS`:
        ``vertices`` (V, 3) float32, ``faces`` (F, 3) int64 (outward), ``normalisation_centre`` (3,) and
        ``normalisation_scale`` () float64 (so that ``x = x_n * scale + centre`` inverts exactly),
        ``surface_points`` (Ns, 3), ``surface_normals`` (Ns, 3), ``surface_face_ids`` (Ns,) int64,
        ``surface_barycentric`` (Ns, 3), ``volume_points`` (Nv, 3), ``volume_sdf`` (Nv,) float32, and
        ``sdf_method`` the route taken (``"exact"`` or ``"winding"``).
    """
    v, f = check_mesh(vertices, faces, "preprocess_mesh")
    d_surface, d_volume = default_sizes()
    n_surface = d_surface if n_surface is None else _count(n_surface, "n_surface")
    n_volume = d_volume if n_volume is None else _count(n_volume, "n_volume")
    seed = check_seed(seed)
    if normalise:
        vn, t = normalise_vertices(v)
        centre, scale = np.asarray(t.centre, dtype=np.float64), float(t.scale)
    else:
        vn, centre, scale = v, np.zeros(3), 1.0
    v32 = vn.astype(np.float32)
    v64 = v32.astype(np.float64)
    method = resolve_method(v64, f, sdf_method)
    f_out, _ = orient_outward(v64, f)
    s_rng, v_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(int(seed)).spawn(2))
    _, sn, sf, sb = sample_surface(v64, f_out, n_surface, s_rng)
    # Recompute the points from the stored (float32) barycentric coordinates: then surface_targets() on
    # the stored vertices reproduces surface_points bit for bit.
    sb = sb.astype(np.float32)
    sp = np.einsum("nk,nkd->nd", sb.astype(np.float64), v64[f_out[sf]])
    vp, vs = sample_volume(v64, f_out, n_volume, v_rng, near_fraction=near_fraction, sigmas=sigmas,
                           sdf_method=method, orient=False)
    return {
        "vertices": v32,
        "faces": f_out.astype(np.int64),
        "normalisation_centre": centre.astype(np.float64),
        "normalisation_scale": np.asarray(scale, dtype=np.float64),
        "surface_points": sp.astype(np.float32),
        "surface_normals": sn.astype(np.float32),
        "surface_face_ids": sf.astype(np.int64),
        "surface_barycentric": sb.astype(np.float32),
        "volume_points": vp,
        "volume_sdf": vs,
        "sdf_method": method,
    }


def surface_targets(sample: dict, vertices: np.ndarray) -> np.ndarray:
    """The images of the template's surface samples on a mesh of the same topology (L_surf ground truth).

    Parameters
    ----------
    sample : dict
        A preprocessed template (:func:`preprocess_mesh`): uses ``faces``, ``surface_face_ids`` and
        ``surface_barycentric``.
    vertices : (V, 3) float array
        The other mesh's vertices, in the frame the targets are wanted in (usually that mesh's own
        normalised ``vertices``). Same vertex count and order as the template.

    Returns
    -------
    (Ns, 3) float32 array
        ``sum_k bary[:, k] * vertices[faces[face_ids, k]]``; with the template's own vertices this is its
        ``surface_points``.
    """
    try:
        faces = np.asarray(sample["faces"], dtype=np.int64)
        fid = np.asarray(sample["surface_face_ids"], dtype=np.int64)
        bary = np.asarray(sample["surface_barycentric"], dtype=np.float64)
        n_template = len(sample["vertices"])
    except KeyError as exc:
        raise InputError(f"surface_targets: sample lacks {exc}") from None
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"surface_targets: vertices must have shape (V, 3), got {v.shape}")
    if len(v) != n_template:
        raise InputError(f"surface_targets: mesh has {len(v)} vertices, the template {n_template} "
                         "(surface targets need the template's topology)")
    return np.einsum("nk,nkd->nd", bary, v[faces[fid]]).astype(np.float32)


# ----------------------------------------------------------------------------------------------------------
# Cached, file-based and parallel preprocessing
# ----------------------------------------------------------------------------------------------------------
def preprocess_params(
    *,
    n_surface: int | None = None,
    n_volume: int | None = None,
    seed: int = 0,
    normalise: bool = True,
    sdf_method: str = "auto",
    near_fraction: float = NEAR_FRACTION,
    sigmas: Sequence[float] = SIGMAS,
) -> dict[str, Any]:
    """The resolved keyword arguments of :func:`preprocess_mesh`, checked (sizes filled in from the mode)."""
    d_surface, d_volume = default_sizes()
    if sdf_method not in METHODS:
        raise InputError(f"sdf method must be one of {METHODS}, got {sdf_method!r}")
    seed = check_seed(seed)
    return {
        "n_surface": d_surface if n_surface is None else _count(n_surface, "n_surface"),
        "n_volume": d_volume if n_volume is None else _count(n_volume, "n_volume"),
        "seed": int(seed),
        "normalise": bool(normalise),
        "sdf_method": sdf_method,
        "near_fraction": float(near_fraction),
        "sigmas": [float(s) for s in sigmas],
    }


def _key(vertices: np.ndarray, faces: np.ndarray, params: dict) -> str:
    return cache_key(vertices, faces, {**params, "format": PREPROCESS_FORMAT, "ifmatch": __version__})


def check_preprocessed(data: dict, where: str = "preprocessed entry") -> dict:
    """Check that a preprocessed entry is what :func:`preprocess_mesh` writes: shapes, dtypes, finite values.

    Parameters
    ----------
    data : dict
        Name -> array, with every key of :data:`SAMPLE_KEYS` (as :func:`ifmatch.data.cache.load_entry` returns).
    where : str
        Prefix of messages (the entry's path).

    Returns
    -------
    dict
        ``data`` itself.

    Raises
    ------
    CacheError
        Any inconsistency (wrong shapes, counts that disagree, NaN, face ids past the faces, an unknown
        ``sdf_method``): the entry is then rebuilt, never trusted.
    """
    def bad(msg: str) -> CacheError:
        return CacheError(f"{where}: invalid preprocessed entry ({msg})")

    missing = [k for k in SAMPLE_KEYS if k not in data]
    if missing:
        raise bad(f"lacks {missing}")
    arr = {k: np.asarray(data[k]) for k in SAMPLE_KEYS if k != "sdf_method"}
    ns = len(arr["surface_points"]) if arr["surface_points"].ndim else -1
    nv = len(arr["volume_points"]) if arr["volume_points"].ndim else -1
    shapes = {"vertices": (None, 3), "faces": (None, 3), "normalisation_centre": (3,), "normalisation_scale": (),
              "surface_points": (ns, 3), "surface_normals": (ns, 3), "surface_face_ids": (ns,),
              "surface_barycentric": (ns, 3), "volume_points": (nv, 3), "volume_sdf": (nv,)}
    for k, want in shapes.items():
        a = arr[k]
        if a.dtype.kind not in ("iu" if k in ("faces", "surface_face_ids") else "f"):
            raise bad(f"{k} has dtype {a.dtype}")
        if a.ndim != len(want) or any(w is not None and s != w for s, w in zip(a.shape, want)):
            raise bad(f"{k} has shape {a.shape}")
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise bad(f"{k} holds NaN or infinite values")
    n_vertices, n_faces = len(arr["vertices"]), len(arr["faces"])
    if n_vertices == 0 or n_faces == 0 or arr["faces"].min() < 0 or arr["faces"].max() >= n_vertices:
        raise bad("faces do not index the vertices")
    fid = arr["surface_face_ids"]
    if ns and (fid.min() < 0 or fid.max() >= n_faces):
        raise bad("surface_face_ids do not index the faces")
    if not float(arr["normalisation_scale"]) > 0:
        raise bad("normalisation_scale is not positive")
    if str(data["sdf_method"]) not in ("exact", "winding"):
        raise bad(f"sdf_method is {str(data['sdf_method'])[:20]!r}")
    return data


def load_preprocessed(path: str | os.PathLike, key: str | None = None) -> dict[str, Any]:
    """Read a preprocessed ``.npz`` entry and check it (:func:`ifmatch.data.cache.load_entry` + :func:`check_preprocessed`).

    Parameters
    ----------
    path : path-like
    key : str, optional
        The expected cache key (None: not checked).

    Returns
    -------
    dict
        :data:`SAMPLE_KEYS` (``sdf_method`` as str) plus ``cache_key`` when stored.

    Raises
    ------
    CacheError
        Missing, truncated, corrupt, stale or inconsistent entry (one short line).
    """
    return check_preprocessed(load_entry(path, key, SAMPLE_KEYS), str(path))


def preprocess_cached(vertices: np.ndarray, faces: np.ndarray, *, path: str | os.PathLike | None = None,
                      **kwargs: Any) -> dict[str, Any]:
    """:func:`preprocess_mesh` through the on-disk cache.

    Parameters
    ----------
    vertices, faces
        As :func:`preprocess_mesh`.
    path : path-like, optional
        Entry file; default ``<cache dir>/preprocess/<key>.npz`` (content-addressed).
    **kwargs
        :func:`preprocess_params`.

    Returns
    -------
    dict
        :data:`SAMPLE_KEYS` plus ``cache_key``.
    """
    v, f = check_mesh(vertices, faces, "preprocess_cached")
    params = preprocess_params(**kwargs)
    key = _key(v, f, params)
    if path is None:
        path = cache_dir() / "preprocess" / f"{key[:40]}.npz"
    data, _ = cached_npz(path, key, lambda: preprocess_mesh(v, f, **params), required=SAMPLE_KEYS,
                         check=lambda d: check_preprocessed(d, str(path)))
    return data


def _load_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    s = load_mesh(path)
    return s.vertices, s.faces


def preprocess_file(path: str | os.PathLike, out: str | os.PathLike, **kwargs: Any) -> tuple[Path, bool]:
    """Preprocess one mesh file into ``out`` (``.npz``) unless a valid entry is already there.

    Returns
    -------
    out : Path
    hit : bool
        True when the existing file was valid and kept.
    """
    check_out_not_input(out, path)
    v, f = _load_mesh(path)
    params = preprocess_params(**kwargs)
    key = _key(v, f, params)
    _, hit = cached_npz(out, key, lambda: preprocess_mesh(v, f, **params), required=SAMPLE_KEYS,
                        check=lambda d: check_preprocessed(d, str(out)))
    return Path(out), hit


_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def _die_with_parent(parent: int) -> None:
    """End this process when process ``parent`` ends (even by SIGKILL), so no worker outlives its pool's owner.

    Linux: ``prctl(PR_SET_PDEATHSIG, SIGTERM)``; elsewhere (or if prctl fails) a daemon thread that checks the
    parent pid every second. Either way, a parent that died before this call ends the process at once.
    """
    armed = False
    if sys.platform.startswith("linux"):
        try:
            armed = ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) == 0
        except (OSError, AttributeError):
            armed = False
    if not armed:
        def watch() -> None:
            while os.getppid() == parent:
                time.sleep(1.0)
            os._exit(1)

        threading.Thread(target=watch, name="ifmatch-parent-watch", daemon=True).start()
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)


def _worker_init(parent: int) -> None:
    """Worker set-up: end with the parent; one BLAS / OpenMP / torch / libigl thread (before any thread starts)."""
    _die_with_parent(parent)
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "IGL_NUM_THREADS"):
        os.environ[var] = "1"
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)


def _worker(job: tuple[str, str, dict]) -> str:
    """Load, preprocess and save one mesh (the mesh is re-read here so that jobs stay small)."""
    path, out, params = job
    v, f = check_mesh(*_load_mesh(path), path)
    data = preprocess_mesh(v, f, **params)
    atomic_save_npz(out, **data, cache_key=_key(v, f, params))
    return out


def _run_jobs(jobs: list[tuple[str, str, dict]], workers: int, bar: Any) -> list[str]:
    """Run the jobs here (one worker) or in a process pool whose workers end with this process; the failures."""
    failures: list[str] = []
    if workers == 1 or len(jobs) <= 1:
        for job in jobs:
            try:
                _worker(job)
            except IfmatchError as exc:
                failures.append(f"{job[0]}: {exc}")
            bar.update(1)
        return failures
    ctx = mp.get_context("spawn")  # no fork of a process that may hold torch / OpenMP threads
    with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx, initializer=_worker_init,
                             initargs=(os.getpid(),)) as pool:
        futures = {pool.submit(_worker, job): job for job in jobs}
        for fut in as_completed(futures):
            try:
                fut.result()
            except IfmatchError as exc:
                failures.append(f"{futures[fut][0]}: {exc}")
            bar.update(1)
    return failures


def preprocess_many(
    paths: Iterable[str | os.PathLike],
    out_dir: str | os.PathLike,
    *,
    workers: int = 2,
    progress: bool = True,
    names: Sequence[str] | None = None,
    **kwargs: Any,
) -> list[Path]:
    """Preprocess many mesh files into ``out_dir/<stem>.npz``, in parallel, skipping valid entries.

    Existing outputs are checked in this process (stale key, truncated / corrupt / inconsistent file or
    missing arrays give a :class:`~ifmatch.data.cache.CacheWarning` and a rebuild); only the misses go to
    the worker processes, each with one thread, which end if this process is killed.

    Parameters
    ----------
    paths : iterable of path-like
        Mesh files.
    out_dir : path-like
        Created if missing; must not be one of the inputs.
    workers : int
        Processes (1: in this process).
    progress : bool
        Show a tqdm bar.
    names : sequence of str, optional
        Output names (without ``.npz``) instead of the file stems.
    **kwargs
        :func:`preprocess_params`.

    Returns
    -------
    list of Path
        The output files, in input order.

    Raises
    ------
    InputError
        No paths, duplicate output names, an output that is an input, a bad mesh (after the other meshes
        were processed).
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("preprocess: no mesh files given")
    names = [p.stem for p in paths] if names is None else list(names)
    if len(names) != len(paths):
        raise InputError("preprocess: names and paths differ in length")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise InputError(f"preprocess: several inputs would write the same output {dup[0]}.npz")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise InputError(f"workers must be a positive integer, got {workers!r}")
    params = preprocess_params(**kwargs)
    out_dir = Path(out_dir)
    outs = [out_dir / f"{n}.npz" for n in names]
    check_out_not_input(out_dir, *paths)
    for out in outs:
        check_out_not_input(out, *paths)
    out_dir.mkdir(parents=True, exist_ok=True)
    jobs = []
    for p, out in zip(paths, outs):
        v, f = check_mesh(*_load_mesh(p), str(p))
        key = _key(v, f, params)
        if out.exists():
            try:
                load_preprocessed(out, key)
                continue
            except CacheError as exc:
                warnings.warn(f"{exc}; rebuilding", CacheWarning, stacklevel=2)
        jobs.append((str(p), str(out), params))
    bar = tqdm(total=len(paths), initial=len(paths) - len(jobs), desc="preprocess", unit="shape",
               disable=not progress)
    try:
        failures = _run_jobs(jobs, workers, bar)
    finally:
        bar.close()
    if failures:
        raise InputError(f"preprocess: {len(failures)} of {len(paths)} meshes failed; first: {failures[0]}")
    return outs


def _mesh_files(target: Path) -> list[Path]:
    if target.is_dir():
        files = sorted(p for p in target.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
        if not files:
            raise InputError(f"{target}: no mesh files ({', '.join(MESH_SUFFIXES)}) in this folder")
        return files
    if not target.exists():
        raise InputError(f"{target}: no such file or folder")
    return [target]


def _cli_count(option: str, text: str | None) -> int | None:
    """A count typed on the command line: an integer, also in scientific notation (``2e4``); None stays None."""
    if text is None:
        return None
    try:
        return int(text)
    except ValueError:
        pass
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value == int(value)):
        raise InputError(f"{option} must be a non-negative integer, got {text!r}")
    return int(value)


def _run_cli(args: argparse.Namespace) -> int:
    target = Path(args.mesh)
    files = _mesh_files(target)
    check_out_not_input(args.out, target, *files)
    names = None
    if args.template:
        if len(files) != 1:
            raise InputError("preprocess --template takes one mesh file, not a folder")
        names = ["template"]
    n_surface, n_volume = _cli_count("--n-surface", args.n_surface), _cli_count("--n-volume", args.n_volume)
    for option, n in (("--n-surface", n_surface), ("--n-volume", n_volume)):
        if n is not None:
            _count(n, option)
    outs = preprocess_many(
        files, args.out, workers=args.workers, names=names, progress=not args.quiet,
        n_surface=n_surface, n_volume=n_volume, seed=check_seed(args.seed, "--seed"), sdf_method=args.sdf_method,
    )
    if not args.quiet:
        print(f"preprocessed {len(outs)} mesh(es) into {args.out}")
    return 0


def add_cli(subparsers: argparse._SubParsersAction) -> None:
    """Register ``ifmatch preprocess MESH_OR_DIR --out DIR ...``."""
    n_s, n_v = default_sizes()
    p = subparsers.add_parser(
        "preprocess",
        help="surface / near-surface / uniform samples with signed distances, one .npz per mesh",
        description="Normalise each mesh into the unit sphere and write DIR/<mesh stem>.npz with surface "
        "samples (points, normals, face ids, barycentric) and volume samples with signed distances "
        "(negative inside). Valid existing outputs are kept; stale or damaged ones are rebuilt.",
    )
    p.add_argument("mesh", metavar="MESH_OR_DIR", help="a mesh file, or a folder of mesh files")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--template", action="store_true",
                   help="the input is the template mesh: write DIR/template.npz")
    p.add_argument("--n-surface", default=None, metavar="N",
                   help=f"surface samples per shape (default {n_s} in this mode)")
    p.add_argument("--n-volume", default=None, metavar="N",
                   help=f"volume samples per shape (default {n_v} in this mode)")
    p.add_argument("--seed", type=int, default=0, metavar="S")
    p.add_argument("--workers", type=int, default=2, metavar="W", help="parallel processes (default 2)")
    p.add_argument("--sdf-method", choices=METHODS, default="auto", metavar="M",
                   help="auto (exact if watertight, else winding), exact, or winding")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_run_cli)
