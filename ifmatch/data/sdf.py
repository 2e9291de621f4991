"""The one signed-distance function of the package: negative inside, positive outside.

Two routes, both through libigl (see ``docs/toolchain.md`` for timings):

``"exact"``
    ``igl.signed_distance`` with the angle-weighted pseudonormal sign test. Exact distance and sign for a
    closed, consistently oriented mesh; the sign is meaningless near a hole.
``"winding"``
    The exact unsigned distance (same closest-point query) with the sign of the fast generalised winding
    number (``w > 1/2`` is inside). Robust to holes, gaps and self-intersections, so it is the route for
    scans, partial shapes and triangle soups.
``"auto"``
    ``"exact"`` when the mesh is watertight (every edge shared by exactly two faces), else ``"winding"``.

Both routes depend on the face orientation: an inside-out mesh (marching-cubes output, a flipped export)
would give the opposite sign. Unless ``orient=False``, faces are first made consistent and outward per
connected component (:func:`orient_outward`; inner shells of hollow solids are recognised and kept).

Sign conventions differ between libraries (trimesh is positive inside); everything in this package goes
through :func:`signed_distance`, so there is one convention.
"""

from __future__ import annotations

import numpy as np

from ifmatch.data.io import check_mesh
from ifmatch.errors import InputError

__all__ = [
    "METHODS",
    "is_watertight",
    "is_consistently_oriented",
    "signed_volume",
    "orient_outward",
    "resolve_method",
    "coherent_order",
    "signed_distance",
]

METHODS = ("auto", "exact", "winding")


def _directed_edges(faces: np.ndarray) -> np.ndarray:
    """(3F, 2) directed edges (a, b) of every triangle, in face order."""
    return np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]], axis=0)


def _edge_codes(edges: np.ndarray, n: int) -> np.ndarray:
    """One int64 per (a, b) pair: a * n + b (n = number of vertices; fine up to ~3e9 vertices)."""
    return edges[:, 0].astype(np.int64) * np.int64(n) + edges[:, 1].astype(np.int64)


def is_watertight(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when every undirected edge is shared by exactly two faces (closed, edge-manifold).

    Orientation is not checked here (see :func:`is_consistently_oriented`).

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    """
    v, f = check_mesh(vertices, faces, "is_watertight")
    e = np.sort(_directed_edges(f), axis=1)
    _, counts = np.unique(_edge_codes(e, len(v)), return_counts=True)
    return bool(np.all(counts == 2))


def is_consistently_oriented(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True when no directed edge is used twice (neighbouring faces traverse their shared edge oppositely).

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    """
    v, f = check_mesh(vertices, faces, "is_consistently_oriented")
    codes = _edge_codes(_directed_edges(f), len(v))
    return bool(len(np.unique(codes)) == len(codes))


def signed_volume(vertices: np.ndarray, faces: np.ndarray, *, per_component: np.ndarray | None = None):
    """Enclosed volume by the divergence theorem, positive for outward-facing triangles.

    Tetrahedra are formed with the vertex centroid as apex, so the value is translation invariant and,
    for a mesh with small holes, still close to the volume of the closed shape.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    per_component : (F,) int array, optional
        Component label of each face; then one volume per label ``0..max`` is returned.

    Returns
    -------
    float, or (C,) float64 array when ``per_component`` is given.
    """
    v, f = check_mesh(vertices, faces, "signed_volume")
    v = v - v.mean(axis=0)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    tet = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    if per_component is None:
        return float(tet.sum())
    return np.bincount(np.asarray(per_component, dtype=np.int64), weights=tet)


def orient_outward(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, bool]:
    """Faces made consistent and outward-facing (positive enclosed volume), per connected component.

    Faces are first made consistent within each connected patch (``igl.bfs_orient``). A patch with
    positive volume is kept. A patch with negative volume is flipped unless it is the inner shell of a
    hollow object: its nesting depth (the rounded winding number of one of its vertices with respect to
    all other patches, those made outward) is odd, so it legitimately faces inwards.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array

    Returns
    -------
    faces : (F, 3) int64 array
        Same triangles in the same order, possibly with reversed vertex order.
    changed : bool
        Whether any face was reversed.
    """
    import igl

    v, f = check_mesh(vertices, faces, "orient_outward")
    ff, comp = igl.bfs_orient(f)
    ff = np.array(ff, dtype=np.int64)
    comp = np.asarray(comp, dtype=np.int64)
    vol = signed_volume(v, ff, per_component=comp)
    flip_comp = vol < 0
    if len(vol) > 1 and flip_comp.any():
        outward = ff.copy()
        tentative = flip_comp[comp]
        outward[tentative] = outward[tentative][:, ::-1]
        for k in np.flatnonzero(flip_comp):
            mine = comp == k
            probe = v[ff[mine][0, 0]][None, :]
            depth = igl.fast_winding_number(v, np.ascontiguousarray(outward[~mine]), probe)[0]
            if int(round(float(depth))) % 2 == 1:
                flip_comp[k] = False  # inner shell of a hollow solid: inward is right
    flip = flip_comp[comp]
    ff[flip] = ff[flip][:, ::-1]
    return np.ascontiguousarray(ff), bool(np.any(ff != f))


_COHERENT_MIN_POINTS = 4096


def coherent_order(points: np.ndarray, bits: int = 8) -> np.ndarray:
    """A permutation that sorts points along a Morton (Z-order) curve on a ``2^bits`` grid.

    Consecutive queries then walk nearly the same path down libigl's AABB tree, which keeps it in cache:
    on the 26.7k-face anny body, 400k shuffled near-surface queries took 3.5 CPU-seconds, the same points
    in this order 1.9 (measured on these 2-core machines). The result does not depend on the order.

    Parameters
    ----------
    points : (N, 3) float array
    bits : int
        Grid resolution per axis (8: 256^3 cells, finer than the AABB leaves that matter).

    Returns
    -------
    (N,) int64 permutation.
    """
    p = np.asarray(points, dtype=np.float64)
    lo = p.min(axis=0)
    extent = float(np.max(p.max(axis=0) - lo))
    if not extent > 0:
        return np.arange(len(p), dtype=np.int64)
    q = np.minimum(((p - lo) * ((2**bits - 1) / extent)).astype(np.uint32), 2**bits - 1)
    code = np.zeros(len(p), dtype=np.uint32)
    for b in range(bits):
        for k in range(3):
            code |= ((q[:, k] >> b) & 1) << (3 * b + k)
    return np.argsort(code).astype(np.int64)


def resolve_method(vertices: np.ndarray, faces: np.ndarray, method: str = "auto") -> str:
    """The concrete route ``"exact"`` or ``"winding"`` that :func:`signed_distance` takes for ``method``."""
    if method not in METHODS:
        raise InputError(f"sdf method must be one of {METHODS}, got {method!r}")
    if method != "auto":
        return method
    return "exact" if is_watertight(vertices, faces) else "winding"


def signed_distance(
    points: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    method: str = "auto",
    orient: bool = True,
) -> np.ndarray:
    """Signed distance from each query point to a triangle mesh, negative inside.

    Parameters
    ----------
    points : (N, 3) float array
        Query points (any frame, same as ``vertices``).
    vertices : (V, 3) float array
    faces : (F, 3) int array
    method : {"auto", "exact", "winding"}
        See the module docstring. ``"auto"``: exact if :func:`is_watertight`, else winding.
    orient : bool
        Make the faces consistent and outward first (:func:`orient_outward`), so an inside-out mesh still
        gives negative values inside. Set False only if the orientation is known to be right.

    Returns
    -------
    sdf : (N,) float64 array
        ``|sdf|`` is the exact Euclidean distance to the surface for both routes; the routes differ only
        in how the sign is decided.

    Raises
    ------
    InputError
        Bad mesh or points, unknown method.
    """
    import igl

    v, f = check_mesh(vertices, faces, "signed_distance")
    p = np.asarray(points)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"signed_distance: points must have shape (N, 3), got {p.shape}")
    p = np.ascontiguousarray(p, dtype=np.float64)
    if not np.isfinite(p).all():
        raise InputError("signed_distance: points contain NaN or infinite coordinates")
    route = resolve_method(v, f, method)
    if len(p) == 0:
        return np.zeros(0, dtype=np.float64)
    if orient:
        f, _ = orient_outward(v, f)
    order = None
    if len(p) >= _COHERENT_MIN_POINTS:  # query in a cache-friendly order, scatter back afterwards
        order = coherent_order(p)
        p = np.ascontiguousarray(p[order])
    if route == "exact":
        s = igl.signed_distance(p, v, f, sign_type=igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_PSEUDONORMAL)[0]
        s = np.asarray(s, dtype=np.float64)
    else:
        # Exact unsigned distance, sign from the (fast, approximate) generalised winding number.
        d = igl.signed_distance(p, v, f, sign_type=igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_UNSIGNED)[0]
        w = igl.fast_winding_number(v, f, p)
        s = np.where(np.asarray(w) > 0.5, -np.abs(d), np.abs(d)).astype(np.float64)
    if order is None:
        return s
    out = np.empty_like(s)
    out[order] = s
    return out
