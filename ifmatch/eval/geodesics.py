"""Geodesic distances on a target mesh, computed once per mesh and reused by every pair that uses it.

The Princeton protocol (Kim et al. 2011; supplementary Eq. "geodesic error") needs, for every evaluated
point, the geodesic distance on the target between the predicted and the true vertex. We use the heat method
of potpourri3d with its robust option on (intrinsic mollification + intrinsic Delaunay triangulation): on badly
shaped meshes the plain cotan heat method can be tens of percent off, the robust one stays ~1% off exact.

Rows are computed lazily, one heat solve per source vertex (~3 ms at 13.6k vertices), and only for the
sources that are needed: ground-truth vertices of the evaluated points. A full float32 (V, V) matrix is 708 MB
at 13.6k vertices; ``matrix()`` builds it on request.

Multiple connected components (SHREC'19 meshes have them): the heat method returns meaningless *finite*
values on components that do not contain the source (it solves a Poisson problem per component), and
``igl.exact_geodesic`` returns 0 there. Both are wrong, so we label the components ourselves and overwrite
every distance between different components with a fill value, by default an estimate of the geodesic
diameter of the mesh (the largest double-sweep eccentricity over its components). A map that jumps to another
component is therefore charged the largest error the mesh can give, never a silently small one.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..data.io import check_mesh
from ..errors import InputError

__all__ = [
    "GeodesicDistances",
    "exact_geodesic",
    "surface_area",
    "vertex_components",
]


def surface_area(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Total area of a triangle mesh.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array

    Returns
    -------
    float
        Sum of the triangle areas, in squared units of ``vertices``.
    """
    V, F = check_mesh(vertices, faces, "geodesics")
    e1 = V[F[:, 1]] - V[F[:, 0]]
    e2 = V[F[:, 2]] - V[F[:, 0]]
    return float(0.5 * np.linalg.norm(np.cross(e1, e2), axis=1).sum())


def vertex_components(n_vertices: int, faces: np.ndarray) -> np.ndarray:
    """Connected component label of every vertex (vertices joined by an edge share a label).

    Parameters
    ----------
    n_vertices : int
    faces : (F, 3) int array

    Returns
    -------
    labels : (V,) int64 array
        Labels 0..C-1. A vertex used by no face is a component of its own.
    """
    F = np.asarray(faces, dtype=np.int64)
    rows = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    cols = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    adj = sp.coo_matrix((np.ones(len(rows), dtype=np.int8), (rows, cols)), shape=(n_vertices, n_vertices))
    _, labels = connected_components(adj, directed=False)
    return labels.astype(np.int64)


def exact_geodesic(vertices: np.ndarray, faces: np.ndarray, source: int) -> np.ndarray:
    """Exact polyhedral geodesic distances from one vertex (MMP algorithm of libigl). A test oracle: 0.1-1 s.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    source : int
        Source vertex index.

    Returns
    -------
    dist : (V,) float64 array
        Distances from ``source``; ``inf`` on vertices of other connected components (libigl itself
        reports 0 there, which we do not pass on).
    """
    V, F = check_mesh(vertices, faces, "geodesics")
    source = int(source)
    if not 0 <= source < len(V):
        raise InputError(f"source vertex {source} is not in [0, {len(V)})")
    import igl

    empty = np.array([], dtype=np.int64)
    d = igl.exact_geodesic(V, F, np.array([source], dtype=np.int64), empty, np.arange(len(V), dtype=np.int64), empty)
    d = np.asarray(d, dtype=np.float64)
    labels = vertex_components(len(V), F)
    d[labels != labels[source]] = np.inf
    return d


class GeodesicDistances:
    """Geodesic distances on one mesh, row by row, cached: one instance per target mesh serves every pair.

    Parameters
    ----------
    vertices : (V, 3) float array
    faces : (F, 3) int array
    method : {"heat", "exact"}
        "heat": potpourri3d ``MeshHeatMethodDistanceSolver(use_robust=True)``, ~1% mean relative error,
        a few ms per row. "exact": ``igl.exact_geodesic`` per row, 0.1-1 s per row (for small meshes/tests).
    cache : bool
        Keep computed rows (float32, 4 V bytes each) for later calls. With ``False`` only ``matrix()`` keeps
        nothing either and ``pair_distances`` holds one row at a time (O(V) memory).
    cross_component : "diameter" or float
        Distance reported between vertices of different connected components: the estimated geodesic
        diameter of the mesh (default) or a given value (e.g. ``np.inf``).
    t_coef : float
        Heat method time step coefficient (potpourri3d default 1.0).

    Attributes
    ----------
    n_vertices : int
    area : float
        Total surface area (for the Princeton normalisation by sqrt(area)).
    labels : (V,) int64
        Connected component of each vertex.
    n_components : int
    """

    def __init__(
        self,
        vertices: np.ndarray,
        faces: np.ndarray,
        *,
        method: Literal["heat", "exact"] = "heat",
        cache: bool = True,
        cross_component: Literal["diameter"] | float = "diameter",
        t_coef: float = 1.0,
    ) -> None:
        if method not in ("heat", "exact"):
            raise InputError(f"method must be 'heat' or 'exact', got {method!r}")
        if not (cross_component == "diameter" or isinstance(cross_component, (int, float))):
            raise InputError(f"cross_component must be 'diameter' or a number, got {cross_component!r}")
        self.vertices, self.faces = check_mesh(vertices, faces, "geodesics")
        self.method = method
        self.cache = bool(cache)
        self.n_vertices = len(self.vertices)
        self.area = surface_area(self.vertices, self.faces)
        self.labels = vertex_components(self.n_vertices, self.faces)
        self.n_components = int(self.labels.max()) + 1
        self._used = np.unique(self.faces)
        self._compact = np.full(self.n_vertices, -1, dtype=np.int64)  # vertex -> index among referenced ones
        self._compact[self._used] = np.arange(len(self._used))
        self._cross_component = cross_component
        self._diameter: float | None = None
        self._t_coef = float(t_coef)
        self._solver = None
        self._rows: dict[int, np.ndarray] = {}
        self._matrix: np.ndarray | None = None
        self.n_solves = 0  # number of single-source solves done so far (for tests and timings)

    # -- raw single-source solves -------------------------------------------------------------------------
    def _solve(self, source: int) -> np.ndarray:
        """Distances from one vertex, float64, with the component fix NOT yet applied.

        Solvers run on the referenced vertices only (potpourri3d drops vertices used by no face); an isolated
        vertex is a component of its own, at distance 0 from itself and ``inf`` from everything else.
        """
        self.n_solves += 1
        d = np.full(self.n_vertices, np.inf)
        s = int(self._compact[source])
        if s < 0:
            d[source] = 0.0
            return d
        if self.method == "exact":
            d[self._used] = exact_geodesic(self.vertices[self._used], self._compact[self.faces], s)
            return d
        if self._solver is None:
            import potpourri3d as pp3d

            self._solver = pp3d.MeshHeatMethodDistanceSolver(
                self.vertices[self._used], self._compact[self.faces], t_coef=self._t_coef, use_robust=True
            )
        d[self._used] = np.asarray(self._solver.compute_distance(s), dtype=np.float64)
        return d

    def _fill_value(self) -> float:
        if self._cross_component != "diameter":
            return float(self._cross_component)
        if self._diameter is None:
            # Double sweep per component: the farthest vertex from any vertex, then the farthest from that;
            # a lower bound of the diameter that is tight on the shapes we evaluate on (2 solves/component).
            diam = 0.0
            for c in range(self.n_components):
                members = np.flatnonzero(self.labels == c)
                if len(members) < 2:
                    continue
                d = self._solve(int(members[0]))[members]
                far = int(members[int(np.nanargmax(np.where(np.isfinite(d), d, -1.0)))])
                d = self._solve(far)[members]
                diam = max(diam, float(np.nanmax(np.where(np.isfinite(d), d, 0.0))))
            self._diameter = diam
        return self._diameter

    def _row(self, source: int) -> np.ndarray:
        if self._matrix is not None:
            return self._matrix[source]
        row = self._rows.get(source)
        if row is None:
            d = self._solve(source)
            same = self.labels == self.labels[source]
            if not np.isfinite(d[same]).all():
                raise InputError(f"geodesic solve from vertex {source} returned non-finite distances")
            if not same.all():
                d[~same] = self._fill_value()
            row = d.astype(np.float32)
            if self.cache:
                self._rows[source] = row
        return row

    def _check_indices(self, idx: np.ndarray, what: str) -> np.ndarray:
        idx = np.asarray(idx)
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise InputError(f"{what} must be integer vertex indices, got dtype {idx.dtype}")
        idx = idx.astype(np.int64).ravel()
        if idx.size and (idx.min() < 0 or idx.max() >= self.n_vertices):
            raise InputError(f"{what} must lie in [0, {self.n_vertices}), got [{idx.min()}, {idx.max()}]")
        return idx

    # -- public API -----------------------------------------------------------------------------------------
    @property
    def diameter(self) -> float:
        """Estimated geodesic diameter (largest double-sweep eccentricity over the components)."""
        if self._diameter is None:
            saved = self._cross_component
            self._cross_component = "diameter"
            try:
                self._fill_value()
            finally:
                self._cross_component = saved
        return float(self._diameter)

    @property
    def n_cached_rows(self) -> int:
        """Number of rows held in memory."""
        return self.n_vertices if self._matrix is not None else len(self._rows)

    def distances_from(self, sources: np.ndarray) -> np.ndarray:
        """Distances from each source vertex to every vertex.

        Parameters
        ----------
        sources : (S,) int array
            Source vertex indices (repeats allowed; each is solved once).

        Returns
        -------
        dist : (S, V) float32 array
        """
        sources = self._check_indices(sources, "sources")
        out = np.empty((len(sources), self.n_vertices), dtype=np.float32)
        for i, s in enumerate(sources):
            out[i] = self._row(int(s))
        return out

    def matrix(self) -> np.ndarray:
        """The full (V, V) float32 distance matrix, row i = distances from vertex i (4 V^2 bytes).

        Reuses rows already cached; with ``cache=True`` the matrix replaces the row cache and is kept.
        """
        if self._matrix is not None:
            return self._matrix
        M = np.empty((self.n_vertices, self.n_vertices), dtype=np.float32)
        for s in range(self.n_vertices):
            M[s] = self._row(s)
            if self.cache:
                self._rows.pop(s, None)  # hold each row once: it now lives in M
        if self.cache:
            self._matrix = M
            self._rows.clear()
        return M

    def pair_distances(self, a_idx: np.ndarray, b_idx: np.ndarray) -> np.ndarray:
        """Geodesic distance between vertex ``a_idx[i]`` and vertex ``b_idx[i]`` for every i.

        One row is solved per *unique* ``b`` vertex (pass the ground-truth vertices as ``b``: they are the
        same for every method evaluated on a pair, so the rows are shared by all of them), and the row is
        read at the ``a`` vertices.

        Parameters
        ----------
        a_idx : (n,) int array
            E.g. predicted target vertices.
        b_idx : (n,) int array
            E.g. ground-truth target vertices (the row sources).

        Returns
        -------
        dist : (n,) float64 array
        """
        a = self._check_indices(a_idx, "a_idx")
        b = self._check_indices(b_idx, "b_idx")
        if a.shape != b.shape:
            raise InputError(f"a_idx and b_idx must have the same length, got {a.shape} and {b.shape}")
        out = np.empty(len(a), dtype=np.float64)
        if len(a) == 0:
            return out
        if self._matrix is not None:
            out[:] = self._matrix[b, a]
            return out
        order = np.argsort(b, kind="stable")
        b_sorted = b[order]
        starts = np.flatnonzero(np.r_[True, b_sorted[1:] != b_sorted[:-1]])
        ends = np.r_[starts[1:], len(b_sorted)]
        for s, e in zip(starts, ends):
            sel = order[s:e]
            out[sel] = self._row(int(b_sorted[s]))[a[sel]]
        return out

    def clear(self) -> None:
        """Drop every cached row (and the matrix)."""
        self._rows.clear()
        self._matrix = None
