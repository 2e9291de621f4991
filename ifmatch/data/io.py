"""Load, check and save meshes, point clouds and maps; normalisation; the canonical frame.

Vertex order is correspondence in this project (shapes that share a template's topology are matched vertex
by vertex), so nothing here ever reorders or merges the vertices of an indexed format (.ply, .off, .obj):
trimesh is always called with ``process=False`` (and ``maintain_order=True`` for .obj). Bad faces are
dropped with a warning instead; STL files carry no vertex identity, so their triangle soup is welded
(exact duplicates, first-occurrence order).

Every error caused by the user's input is an :class:`ifmatch.errors.InputError` with a one-line message.
Every write is atomic: the data go to a temporary file in the destination folder, then ``os.replace``.
"""

from __future__ import annotations

import io as _io
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ifmatch.data import formats
from ifmatch.errors import InputError

__all__ = [
    "MESH_SUFFIXES",
    "CLOUD_SUFFIXES",
    "Shape",
    "load_shape",
    "load_mesh",
    "load_points",
    "check_vertices",
    "check_faces",
    "check_mesh",
    "validate_geometry",
    "check_out_not_input",
    "save_mesh",
    "save_cloud",
    "save_map",
    "load_map",
    "atomic_write_bytes",
    "Normalisation",
    "normalise",
    "NORMALISATION_MARGIN",
    "ANNY_TO_CANONICAL",
    "anny_to_canonical",
    "canonical_to_anny",
]

MESH_SUFFIXES = (".ply", ".off", ".obj", ".stl")
CLOUD_SUFFIXES = (".ply", ".xyz", ".pts", ".npy")
NORMALISATION_MARGIN = 1.03
"""Paper + upstream: after centring, divide by the largest vertex norm times this margin."""

# Relative threshold under which a face counts as zero-area: |cross| <= eps * (bounding-box diagonal)^2.
_ZERO_AREA_EPS = 1e-14


# ----------------------------------------------------------------------------------------------------------
# Shape
# ----------------------------------------------------------------------------------------------------------
@dataclass
class Shape:
    """A mesh or a point cloud, as loaded.

    Attributes
    ----------
    vertices : (N, 3) float64 array
        Vertex / point positions, in file order.
    faces : (F, 3) int64 array or None
        Triangles (0-based vertex indices); None for a point cloud.
    normals : (N, 3) float64 array or None
        Per-point normals when the file carries them (clouds); None otherwise.
    name : str
        Usually the file stem.
    flags : dict
        Facts found while loading, e.g. ``watertight`` (bool), ``winding_consistent`` (bool),
        ``removed_faces`` (int), ``format`` (suffix), ``path`` (str).
    """

    vertices: np.ndarray
    faces: np.ndarray | None = None
    normals: np.ndarray | None = None
    name: str = ""
    flags: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.vertices = np.asarray(self.vertices, dtype=np.float64)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise InputError(f"shape {self.name!r}: vertices must have shape (N, 3), got {self.vertices.shape}")
        if self.faces is not None:
            self.faces = np.asarray(self.faces, dtype=np.int64)
            if self.faces.ndim != 2 or self.faces.shape[1] != 3:
                raise InputError(f"shape {self.name!r}: faces must have shape (F, 3), got {self.faces.shape}")
        if self.normals is not None:
            self.normals = np.asarray(self.normals, dtype=np.float64)
            if self.normals.shape != self.vertices.shape:
                raise InputError(
                    f"shape {self.name!r}: normals shape {self.normals.shape} != vertices {self.vertices.shape}"
                )

    @property
    def is_mesh(self) -> bool:
        """True when the shape has at least one face."""
        return self.faces is not None and len(self.faces) > 0

    @property
    def is_cloud(self) -> bool:
        """True when the shape has no faces (a point cloud)."""
        return not self.is_mesh

    @property
    def n_vertices(self) -> int:
        """Number of vertices / points N."""
        return int(self.vertices.shape[0])


# ----------------------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------------------
def check_vertices(vertices: Any, where: str = "geometry") -> np.ndarray:
    """Check an (N, 3) array of finite real coordinates, N >= 1.

    Parameters
    ----------
    vertices : (N, 3) array-like
    where : str
        Prefix of messages (usually the file path or the function's name).

    Returns
    -------
    (N, 3) C-contiguous float64 array (a copy only when needed).

    Raises
    ------
    InputError
        Empty, wrong shape, not real numbers (strings, booleans, complex, objects), NaN or infinite values.
    """
    try:
        v = np.asarray(vertices)
    except (TypeError, ValueError) as exc:  # ragged nested lists
        raise InputError(f"{where}: vertices are not an (N, 3) array ({formats.reason(exc)})") from None
    if v.size == 0:
        raise InputError(f"{where}: empty geometry (no vertices)")
    if v.ndim != 2 or v.shape[1] != 3:
        raise InputError(f"{where}: vertices must have shape (N, 3), got {v.shape}")
    if not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)) or v.dtype == bool:
        raise InputError(f"{where}: vertices are not real numbers (dtype {v.dtype})")
    v = np.ascontiguousarray(v, dtype=np.float64)
    bad = ~np.isfinite(v).all(axis=1)
    if bad.any():
        n_bad = int(bad.sum())
        raise InputError(f"{where}: {n_bad} {'vertex has' if n_bad == 1 else 'vertices have'} NaN or infinite "
                         f"coordinates (first at index {int(np.flatnonzero(bad)[0])})")
    return v


def check_faces(faces: Any, n_vertices: int, where: str = "geometry") -> np.ndarray:
    """Check (F, 3) triangle indices, F >= 1, integer-valued and inside ``[0, n_vertices)``.

    Parameters
    ----------
    faces : (F, 3) array-like of integers (integral floats are accepted)
    n_vertices : int
    where : str
        Prefix of messages.

    Returns
    -------
    (F, 3) C-contiguous int64 array.

    Raises
    ------
    InputError
        Empty, wrong shape, non-integer or out-of-range indices.
    """
    try:
        f = np.asarray(faces)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: faces are not an (F, 3) array ({formats.reason(exc)})") from None
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise InputError(f"{where}: faces must be triangles of shape (F, 3) with F >= 1, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer) or f.dtype == bool:
        if (not np.issubdtype(f.dtype, np.floating) or not np.all(np.isfinite(f))
                or not np.all(np.mod(f, 1) == 0) or np.abs(f).max() > 2**62):
            raise InputError(f"{where}: face indices are not integers")
    f = np.ascontiguousarray(f, dtype=np.int64)
    if f.min() < 0 or f.max() >= n_vertices:
        bad = int(((f < 0) | (f >= n_vertices)).any(axis=1).sum())
        raise InputError(f"{where}: {bad} faces index outside the {n_vertices} vertices "
                         f"(indices {f.min()}..{f.max()})")
    return f


def check_mesh(vertices: Any, faces: Any, where: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """The one validator of an in-memory triangle mesh (every module of the package calls this one).

    Parameters
    ----------
    vertices : (V, 3) array-like of finite reals
    faces : (F, 3) array-like of integers in ``[0, V)``, F >= 1
    where : str
        Prefix of messages (a path, a function or variant name).

    Returns
    -------
    vertices : (V, 3) C-contiguous float64 array
    faces : (F, 3) C-contiguous int64 array
        The dtypes libigl wants. Nothing is reordered or removed (see :func:`validate_geometry` for that).

    Raises
    ------
    InputError
        ``faces`` None (a point cloud where a mesh is needed), or as :func:`check_vertices` / :func:`check_faces`.
    """
    if faces is None:
        raise InputError(f"{where}: needs a triangle mesh, got a point cloud (faces is None)")
    v = check_vertices(vertices, where)
    return v, check_faces(faces, len(v), where)


def validate_geometry(
    vertices: np.ndarray, faces: np.ndarray | None = None, *, where: str = "geometry"
) -> tuple[np.ndarray, np.ndarray | None, dict]:
    """Check vertices (and faces) and drop bad faces, never touching the vertices.

    Parameters
    ----------
    vertices : (N, 3) array-like
    faces : (F, 3) array-like of ints, or None
    where : str
        Prefix for messages (usually the file path).

    Returns
    -------
    vertices : (N, 3) float64 array
        Same order as given.
    faces : (F', 3) int64 array or None
        Faces with degenerate (repeated index, zero area) and duplicate (same vertex set) faces removed;
        the first of a set of duplicates is kept. None when ``faces`` was None or empty.
    flags : dict
        ``removed_faces``, ``watertight``, ``winding_consistent`` (meshes only).

    Raises
    ------
    InputError
        Empty geometry, non-finite coordinates, faces that are not integer triangles, indices outside
        ``[0, N)``, or no face left after cleaning.
    """
    v = check_vertices(vertices, where)
    flags: dict[str, Any] = {}
    if faces is None:
        return v, None, flags
    f = np.asarray(faces)
    if f.size == 0:
        return v, None, flags
    f = check_faces(f, len(v), where)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    diag2 = float(np.sum((v.max(0) - v.min(0)) ** 2))
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    zero_area = np.linalg.norm(cross, axis=1) <= _ZERO_AREA_EPS * max(diag2, np.finfo(float).tiny)
    degenerate = repeated | zero_area
    # Duplicates: same vertex set, whatever the orientation; keep the first occurrence.
    key = np.sort(f, axis=1)
    _, first = np.unique(key, axis=0, return_index=True)
    duplicate = np.ones(len(f), dtype=bool)
    duplicate[first] = False
    duplicate &= ~degenerate
    n_deg, n_dup = int(degenerate.sum()), int(duplicate.sum())
    if n_deg or n_dup:
        warnings.warn(f"{where}: removed {n_deg} degenerate and {n_dup} duplicate faces "
                      "(vertices are kept as they are)", stacklevel=3)
        f = f[~(degenerate | duplicate)]
    if len(f) == 0:
        raise InputError(f"{where}: no valid face left after removing degenerate and duplicate faces")
    flags["removed_faces"] = n_deg + n_dup
    flags.update(_topology_flags(f))
    return v, f, flags


def _topology_flags(faces: np.ndarray) -> dict:
    """Watertight = every undirected edge used by exactly two faces; consistent = they run opposite ways."""
    a = np.concatenate([faces[:, 0], faces[:, 1], faces[:, 2]])
    b = np.concatenate([faces[:, 1], faces[:, 2], faces[:, 0]])
    n = int(faces.max()) + 1
    # Edges as int64 keys (fast on large meshes): undirected min*n+max, directed a*n+b.
    _, counts = np.unique(np.minimum(a, b) * n + np.maximum(a, b), return_counts=True)
    watertight = bool(np.all(counts == 2))
    # A directed edge appearing twice means two neighbours traverse it the same way: inconsistent winding.
    _, dcounts = np.unique(a * n + b, return_counts=True)
    consistent = bool(np.all(dcounts == 1))
    return {"watertight": watertight, "winding_consistent": consistent}


# ----------------------------------------------------------------------------------------------------------
# Loading
# ----------------------------------------------------------------------------------------------------------
_READERS = {".ply": formats.read_ply, ".off": formats.read_off, ".obj": formats.read_obj, ".stl": formats.read_stl}


def _read_raw(p: Path, suffix: str) -> tuple[Any, Any, Any]:
    """(vertices, faces or None, normals or None) as the file holds them, before validation."""
    if suffix in (".xyz", ".pts"):
        data, ncols = formats.read_text_points(p)
        return data[:, :3], None, (data[:, 3:6] if suffix == ".xyz" and ncols == 6 else None)
    if suffix == ".npy":
        vertices, normals = formats.read_npy_cloud(p)
        return vertices, None, normals
    raw = _READERS[suffix](p.read_bytes(), str(p))
    vertices, faces = raw["vertices"], raw["faces"]
    if len(vertices) == 0:
        raise InputError(f"{p}: empty geometry (no vertices)")
    return vertices, faces, raw["normals"]


def load_shape(path: str | os.PathLike, *, allow_cloud: bool = True) -> Shape:
    """Load a mesh (.ply .off .obj .stl) or a point cloud (.ply without faces, .xyz, .pts, .npy).

    Parameters
    ----------
    path : str or path-like
    allow_cloud : bool
        When False, a file without faces is an error.

    Returns
    -------
    Shape
        ``vertices`` (N, 3) float64 in file order; ``faces`` (F, 3) int64 or None; ``normals`` (N, 3) for
        clouds that carry them (.ply ``nx ny nz``, .xyz with exactly 6 columns, .npy of shape (N, 6)).
        ``flags`` holds ``format``, ``path`` and, for meshes, ``watertight``, ``winding_consistent`` and
        ``removed_faces``. A mesh that is not watertight is accepted.

    Raises
    ------
    InputError
        Missing file, unknown or unreadable format, empty geometry, NaN/inf coordinates, faces indexing past
        the vertices; a cloud when ``allow_cloud`` is False.

    Notes
    -----
    Text clouds (.xyz, .pts): lines before the first row with three numbers are a header and skipped
    (e.g. a point count); the first three numeric columns are the coordinates, further columns are ignored
    (except .xyz with exactly 6 columns: normals).
    """
    p = Path(path)
    if not p.exists():
        raise InputError(f"{p}: no such file")
    if not p.is_file():
        raise InputError(f"{p}: not a file")
    suffix = p.suffix.lower()
    if suffix not in MESH_SUFFIXES + CLOUD_SUFFIXES:
        raise InputError(f"{p}: unknown format {suffix or '(no suffix)'!r}; "
                         f"expected one of {', '.join(sorted(set(MESH_SUFFIXES + CLOUD_SUFFIXES)))}")
    where = str(p)
    try:
        vertices, faces, normals = _read_raw(p, suffix)
    except OSError as exc:  # e.g. no read permission: the documented one-line InputError, not an OSError
        raise InputError(f"{p}: cannot read the file ({exc.strerror or type(exc).__name__})") from None
    v, f, flags = validate_geometry(vertices, faces, where=where)
    if f is None and not allow_cloud:
        raise InputError(f"{p}: has no faces (a point cloud) but a mesh is required")
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64)
        if not np.isfinite(normals).all():
            raise InputError(f"{p}: normals contain NaN or infinite values")
    flags.update(format=suffix, path=str(p))
    return Shape(vertices=v, faces=f, normals=normals if f is None else None, name=p.stem, flags=flags)


def load_mesh(path: str | os.PathLike) -> Shape:
    """Load a triangle mesh; a file without faces is an :class:`InputError`. See :func:`load_shape`."""
    return load_shape(path, allow_cloud=False)


def load_points(path: str | os.PathLike) -> Shape:
    """Load any supported file as a point cloud: the vertices (and normals, if any), faces dropped.

    A mesh's vertices are taken in file order, so a mesh file is a valid point-cloud input.
    """
    s = load_shape(path, allow_cloud=True)
    flags = dict(s.flags)
    flags["from_mesh"] = s.is_mesh
    return Shape(vertices=s.vertices, faces=None, normals=s.normals, name=s.name, flags=flags)


# ----------------------------------------------------------------------------------------------------------
# Saving
# ----------------------------------------------------------------------------------------------------------
def _same_path(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.realpath(a) == os.path.realpath(b)


def check_out_not_input(out: str | os.PathLike, *inputs: str | os.PathLike | None, option: str = "--out") -> Path:
    """Refuse an output path that is one of the inputs (the same file or folder, through links and ``..``).

    Call it before the first write of any command that reads files and writes one (``match``, ``evaluate``,
    ``preprocess``, ``data variants``): writing there would replace the input.

    Parameters
    ----------
    out : path-like
        The file or folder about to be written.
    *inputs : path-like or None
        Every file or folder read (None entries are skipped).
    option : str
        The option named in the message.

    Returns
    -------
    Path
        ``out``.

    Raises
    ------
    InputError
        ``out`` is one of ``inputs``.
    """
    o = Path(out)
    for i in inputs:
        if i is not None and _same_path(o, Path(i)):
            raise InputError(f"{option} {o} is also an input ({i}); writing there would replace it: "
                             "choose another output path")
    return o


def jsonable(x: Any) -> Any:
    """``x`` with numpy arrays/scalars, tuples and paths made JSON-serialisable; NaN and inf become None."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, Path):
        return str(x)
    return x


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (:func:`ifmatch.data.cache.atomic_write`: temp file, fsync, replace)."""
    from .cache import atomic_write

    return atomic_write(path, lambda fh: fh.write(data))


def _ply_bytes(vertices: np.ndarray, faces: np.ndarray | None = None, normals: np.ndarray | None = None) -> bytes:
    """Binary little-endian PLY with double coordinates (trimesh's exporter writes float32)."""
    n = len(vertices)
    props = ["x", "y", "z"] + (["nx", "ny", "nz"] if normals is not None else [])
    head = ["ply", "format binary_little_endian 1.0", "comment written by ifmatch", f"element vertex {n}"]
    head += [f"property double {k}" for k in props]
    if faces is not None:
        head += [f"element face {len(faces)}", "property list uchar int vertex_indices"]
    head.append("end_header")
    vrec = np.empty(n, dtype=[(k, "<f8") for k in props])
    for i, k in enumerate(props[:3]):
        vrec[k] = vertices[:, i]
    if normals is not None:
        for i, k in enumerate(props[3:]):
            vrec[k] = normals[:, i]
    out = ("\n".join(head) + "\n").encode("ascii") + vrec.tobytes()
    if faces is not None:
        frec = np.empty(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
        frec["n"] = 3
        frec["i"] = faces
        out += frec.tobytes()
    return out


def save_mesh(path: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray) -> Path:
    """Save a triangle mesh atomically; the format follows the suffix (.ply .off .obj .stl).

    Parameters
    ----------
    path : str or path-like
    vertices : (N, 3) float array
    faces : (F, 3) int array, 0-based

    Returns
    -------
    Path
        The written file. .ply is binary with double coordinates, .off/.obj are text with 17 significant
        digits, so .ply/.off/.obj round-trip exactly and keep the vertex order.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in MESH_SUFFIXES:
        raise InputError(f"{p}: cannot save a mesh as {suffix or '(no suffix)'!r}; use one of {', '.join(MESH_SUFFIXES)}")
    v = check_vertices(vertices, str(p))
    f = check_faces(faces, len(v), str(p))
    if suffix == ".ply":
        data = _ply_bytes(v, f)
    elif suffix == ".off":
        buf = _io.StringIO()
        buf.write(f"OFF\n{len(v)} {len(f)} 0\n")
        np.savetxt(buf, v, fmt="%.17g")
        np.savetxt(buf, np.column_stack([np.full(len(f), 3), f]), fmt="%d")
        data = buf.getvalue().encode("ascii")
    elif suffix == ".obj":
        buf = _io.StringIO()
        buf.write("# written by ifmatch\n")
        np.savetxt(buf, v, fmt="v %.17g %.17g %.17g")
        np.savetxt(buf, f + 1, fmt="f %d %d %d")
        data = buf.getvalue().encode("ascii")
    else:  # .stl
        import trimesh

        data = trimesh.Trimesh(v, f, process=False).export(file_type="stl")
    return atomic_write_bytes(p, data)


def save_cloud(path: str | os.PathLike, points: np.ndarray, normals: np.ndarray | None = None) -> Path:
    """Save a point cloud atomically: .ply (no faces), .xyz (3 or 6 columns) or .npy ((N, 3) or (N, 6)).

    Parameters
    ----------
    path : str or path-like
    points : (N, 3) float array
    normals : (N, 3) float array or None
    """
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in (".ply", ".xyz", ".npy"):
        raise InputError(f"{p}: cannot save a cloud as {suffix or '(no suffix)'!r}; use .ply, .xyz or .npy")
    v = check_vertices(points, str(p))
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        if n.shape != v.shape:
            raise InputError(f"{p}: normals shape {n.shape} does not match points {v.shape}")
        if not np.isfinite(n).all():
            raise InputError(f"{p}: normals contain NaN or infinite values")
    if suffix == ".ply":
        data = _ply_bytes(v, None, n)
    elif suffix == ".xyz":
        buf = _io.StringIO()
        np.savetxt(buf, v if n is None else np.hstack([v, n]), fmt="%.17g")
        data = buf.getvalue().encode("ascii")
    else:
        buf = _io.BytesIO()
        np.save(buf, v if n is None else np.hstack([v, n]), allow_pickle=False)
        data = buf.getvalue()
    return atomic_write_bytes(p, data)


def save_map(path: str | os.PathLike, p2p: np.ndarray) -> Path:
    """Save a point-to-point map: one 0-based integer per line; -1 means "no match" (e.g. an outlier).

    Parameters
    ----------
    p2p : (N,) int array
        ``p2p_21[i]`` = index into shape 1 of point i of shape 2 (see DEVELOPING.md, Maps).
    """
    p = Path(path)
    m = np.asarray(p2p)
    if m.ndim != 1:
        raise InputError(f"{p}: a map must be a 1-D array, got shape {m.shape}")
    if not np.issubdtype(m.dtype, np.integer):
        if m.size and not (np.isfinite(m).all() and np.all(np.mod(m, 1) == 0)):
            raise InputError(f"{p}: map entries must be integers")
    m = m.astype(np.int64)
    if m.size and m.min() < -1:
        raise InputError(f"{p}: map entries must be >= -1 (got {m.min()})")
    text = "".join(f"{int(x)}\n" for x in m)
    return atomic_write_bytes(p, text.encode("ascii"))


def load_map(path: str | os.PathLike, *, n_source: int | None = None, n_target: int | None = None) -> np.ndarray:
    """Load a map written by :func:`save_map` (one 0-based int per line, -1 allowed).

    Parameters
    ----------
    n_source : int, optional
        Expected number of entries.
    n_target : int, optional
        Number of points of the indexed shape; entries must be < n_target.

    Returns
    -------
    (N,) int64 array

    Raises
    ------
    InputError
        Missing file, a line that is not an integer, an entry < -1 or >= n_target, a wrong length.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such map file")
    vals: list[int] = []
    with open(p, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            s = line.strip()
            if not s:
                continue
            try:
                v = int(s)
            except ValueError:
                raise InputError(f"{p}: line {lineno} is not an integer: {formats.excerpt(s)}") from None
            if not -1 <= v < 2**62:
                raise InputError(f"{p}: map entries must be >= -1 and index a shape (line {lineno}: {formats.excerpt(s)})")
            vals.append(v)
    m = np.asarray(vals, dtype=np.int64)
    if m.size == 0:
        raise InputError(f"{p}: empty map file")
    if m.min() < -1:
        raise InputError(f"{p}: map entries must be >= -1 (got {m.min()} at line {int(np.argmin(m)) + 1})")
    if n_target is not None and m.max() >= n_target:
        raise InputError(f"{p}: map entry {m.max()} is out of range for a target with {n_target} points")
    if n_source is not None and len(m) != n_source:
        raise InputError(f"{p}: map has {len(m)} entries, expected {n_source}")
    return m


# ----------------------------------------------------------------------------------------------------------
# Normalisation
# ----------------------------------------------------------------------------------------------------------
def _like(x: Any, a: np.ndarray) -> Any:
    """``a`` as the array type of ``x`` (a torch tensor of the same dtype/device, or numpy)."""
    if type(x).__module__.startswith("torch"):
        import torch

        return torch.as_tensor(a, dtype=x.dtype, device=x.device)
    return a


@dataclass(frozen=True)
class Normalisation:
    """The similarity ``x_n = (x - centre) / scale`` that puts a shape inside the unit sphere.

    Attributes
    ----------
    centre : (3,) float64 array
    scale : float
        Positive.
    """

    centre: np.ndarray
    scale: float

    def __post_init__(self) -> None:
        c = np.asarray(self.centre, dtype=np.float64).reshape(-1)
        if c.shape != (3,) or not np.isfinite(c).all():
            raise InputError(f"normalisation centre must be 3 finite numbers, got {self.centre!r}")
        s = float(self.scale)
        if not (np.isfinite(s) and s > 0):
            raise InputError(f"normalisation scale must be a positive finite number, got {self.scale!r}")
        object.__setattr__(self, "centre", c)
        object.__setattr__(self, "scale", s)

    def apply(self, x: Any) -> Any:
        """Original frame -> normalised frame. ``x``: (..., 3) numpy array or torch tensor."""
        if not type(x).__module__.startswith("torch"):
            x = np.asarray(x, dtype=np.float64)
        return (x - _like(x, self.centre)) / self.scale

    def invert(self, x: Any) -> Any:
        """Normalised frame -> original frame. ``x``: (..., 3) numpy array or torch tensor."""
        if not type(x).__module__.startswith("torch"):
            x = np.asarray(x, dtype=np.float64)
        return x * self.scale + _like(x, self.centre)

    def to_dict(self) -> dict:
        """JSON-friendly ``{"centre": [x, y, z], "scale": s}``."""
        return {"centre": [float(c) for c in self.centre], "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, d: dict) -> "Normalisation":
        """Inverse of :meth:`to_dict`; unknown or missing keys are an :class:`InputError`."""
        if not isinstance(d, dict) or set(d) != {"centre", "scale"}:
            raise InputError(f"normalisation dict must have exactly the keys 'centre' and 'scale', got {d!r}")
        return cls(centre=np.asarray(d["centre"], dtype=np.float64), scale=float(d["scale"]))

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Normalisation) and np.array_equal(self.centre, other.centre)
                and self.scale == other.scale)

    def __hash__(self) -> int:
        return hash((tuple(self.centre.tolist()), self.scale))


def normalise(vertices: np.ndarray, *, margin: float = NORMALISATION_MARGIN) -> tuple[np.ndarray, Normalisation]:
    """Centre at the bounding-box centre and scale into the unit sphere (paper + upstream).

    Parameters
    ----------
    vertices : (N, 3) float array
    margin : float
        The largest vertex norm after centring is multiplied by this (1.03), so every normalised point
        lies within radius ``1 / margin``.

    Returns
    -------
    vertices_n : (N, 3) float64 array
    normalisation : Normalisation
        ``normalisation.invert(vertices_n)`` gives ``vertices`` back.
    """
    v = check_vertices(vertices, "normalise")
    if not (np.isfinite(margin) and margin > 0):
        raise InputError(f"normalise: margin must be positive, got {margin}")
    centre = 0.5 * (v.min(axis=0) + v.max(axis=0))
    radius = float(np.linalg.norm(v - centre, axis=1).max())
    if radius <= 0:
        raise InputError("normalise: all vertices coincide, cannot scale")
    t = Normalisation(centre=centre, scale=radius * margin)
    return t.apply(v), t


# ----------------------------------------------------------------------------------------------------------
# Canonical frame
# ----------------------------------------------------------------------------------------------------------
ANNY_TO_CANONICAL = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
"""Rotation R with canonical = R @ anny: anny is Z up / -Y front, canonical is Y up / +Z front."""


def _rotate(x: Any, r: np.ndarray) -> Any:
    if type(x).__module__.startswith("torch"):
        if x.shape[-1] != 3:
            raise InputError(f"expected points of shape (..., 3), got {tuple(x.shape)}")
        return x @ _like(x, r.T)
    a = np.asarray(x)
    if a.shape[-1:] != (3,):
        raise InputError(f"expected points of shape (..., 3), got {a.shape}")
    return a @ r.T.astype(np.result_type(a.dtype, np.float32))


def anny_to_canonical(x: Any) -> Any:
    """anny frame (Z up, front -Y) -> canonical (Y up, front +Z, +X subject's left): (x, y, z) -> (x, z, -y).

    ``x``: (..., 3) numpy array or torch tensor; the result has the same type (float dtype kept).
    """
    return _rotate(x, ANNY_TO_CANONICAL)


def canonical_to_anny(x: Any) -> Any:
    """Inverse of :func:`anny_to_canonical`: (x, y, z) -> (x, -z, y). ``x``: (..., 3) array or tensor."""
    return _rotate(x, ANNY_TO_CANONICAL.T)
