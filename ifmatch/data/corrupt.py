"""The benchmark variants of the paper: corrupted copies of clean test meshes, with ground truth.

Each variant is a function ``f(vertices, faces, rng, **amounts) -> Variant``. The output carries, for every
output point or vertex, the index of the clean-mesh vertex it came from (``gt``; the nearest corner of the
triangle it was sampled on or projected to), and ``-1`` for clutter and outlier points, which have no
counterpart on the surface.

Units
-----
Every length amount is expressed in the shape's **unit radius** ``r = 1.03 * max_i |v_i - c|`` with ``c`` the
bounding-box centre: the paper's normalisation to the unit sphere (``io.Normalisation``). A noise
``sigma=0.01`` is therefore 0.01 in the normalised frame whatever the shape's own units (about 9 mm on a
1.8 m human). The output stays in the shape's own units.

Variants and their defaults (main text §4, supplementary §5)
------------------------------------------------------------
=================== ==========================================================================================
``remeshed``        FAUST-remesh style: isotropic Botsch-Kobbelt remesh to ~5,000 vertices, tangential jitter
                    for irregular connectivity, re-projected on the surface (mesh).
``density``         5,000 points sampled with a density that varies 10x along a random direction (cloud).
``noisy_cloud``     NI-PC style: 5,000 surface points + Gaussian noise sigma 0.01 (cloud; the paper does not
                    give NI-PC's size or noise, these are our choice).
``dense_noisy_cloud`` De-PC: 45,000 surface points + Gaussian noise sigma 0.01 (cloud).
``clutter``         FAUST clutter: 10% of the output points uniform in the (padded) bounding box (cloud).
``clutter_20``      the same with 20% (the supplementary's "20% of the total points").
``outliers``        SHREC'19 scenario 2: 10,000 surface points of which 20% displaced by Gaussian noise with
                    sigma 0.1 (supplementary §5); those 20% have ``gt = -1``.
``outliers_noise``  scenario 3: as ``outliers`` plus Gaussian noise on the other 80%. The paper's "10%"
                    noise level has no stated unit; read as a std of 10% of the unit radius it would erase
                    the surface, so the default is sigma 0.01 and ``noise_sigma`` is a parameter.
``missing_parts``   scenario 4 (part-to-whole): remove 20% of the surface area beyond a random plane (or in
                    ``n_regions`` geodesic balls); the mesh is kept (mesh).
``depth_scan``      single-view virtual depth scan: pinhole camera in front of the shape, first hits only
                    (self-occlusion), depth noise growing with depth squared, depth quantisation (cloud).
=================== ==========================================================================================

``depth_scan`` lives in :mod:`ifmatch.data.depth_scan`; the registry :data:`~ifmatch.data.variants.VARIANTS`,
``make_variant(s)`` (which write them for the test split of a humans folder) and ``ifmatch data variants`` live in
:mod:`ifmatch.data.variants`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from ..errors import InputError
from .io import check_mesh, normalise
from .rng import as_generator

# ----------------------------------------------------------------------------------------------------------
# The result type and shared helpers
# ----------------------------------------------------------------------------------------------------------


@dataclass
class Variant:
    """One corrupted copy of a clean mesh.

    Attributes
    ----------
    points : (N, 3) float64
        Output vertices (mesh variants) or points (cloud variants), in the clean shape's units.
    faces : (F, 3) int64 or None
        Triangles into ``points``; None for point clouds.
    gt : (N,) int64
        For each output point, the index of the clean mesh vertex it came from; -1 for clutter/outliers.
    name : str
        The variant's registry name.
    params : dict
        Every amount used (defaults and overrides) plus what was drawn at random (directions, seeds).
    keypoints : (K, 3) float64 or None
        Keypoints passed through unchanged (``depth_scan``).
    keypoints_visible : (K,) bool or None
        Whether each keypoint is seen by the scan's camera (``depth_scan``).
    """

    points: np.ndarray
    faces: np.ndarray | None
    gt: np.ndarray
    name: str
    params: dict = field(default_factory=dict)
    keypoints: np.ndarray | None = None
    keypoints_visible: np.ndarray | None = None

    @property
    def is_cloud(self) -> bool:
        """True when the variant is a point cloud (no faces)."""
        return self.faces is None


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise InputError(f"{name} must be {'>= 0' if allow_zero else '> 0'}, got {value!r}")
    return v


def _fraction(name: str, value: float, lo_open: bool = True) -> float:
    v = float(value)
    if not (0.0 < v < 1.0) and not (v == 0.0 and not lo_open):
        raise InputError(f"{name} must lie in {'(0' if lo_open else '[0'}, 1), got {value!r}")
    return v


def _count(name: str, value: int) -> int:
    if isinstance(value, bool) or int(value) != value or int(value) < 1:
        raise InputError(f"{name} must be a positive integer, got {value!r}")
    return int(value)


def unit_radius(vertices: np.ndarray) -> tuple[np.ndarray, float]:
    """The paper's normalisation frame (:func:`ifmatch.data.io.normalise`): bounding-box centre and unit radius.

    Parameters
    ----------
    vertices : (V, 3) float

    Returns
    -------
    centre : (3,) float64
        Bounding-box centre.
    radius : float
        ``1.03 * max |v - centre|`` (the normalisation scale); every variant amount is measured in it.
    """
    _, t = normalise(np.asarray(vertices, dtype=np.float64))
    return t.centre, t.scale


def _face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)


def nearest_corner(vertices: np.ndarray, faces: np.ndarray, face_ids: np.ndarray, points: np.ndarray) -> np.ndarray:
    """For points lying on given triangles, the index of the nearest of the triangle's three corners.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    face_ids : (N,) int
        Triangle of each point.
    points : (N, 3) float
        Points on (or projected to) those triangles.

    Returns
    -------
    (N,) int64
        Vertex index, the ground-truth correspondence of each point.
    """
    corners = faces[face_ids]  # (N, 3)
    d = np.linalg.norm(vertices[corners] - points[:, None, :], axis=2)
    return corners[np.arange(len(points)), d.argmin(axis=1)].astype(np.int64)


def sample_surface(
    vertices: np.ndarray,
    faces: np.ndarray,
    n: int,
    rng: np.random.Generator,
    face_weights: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Sample points on a triangle mesh, uniformly by area (or by area times ``face_weights``).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    n : int
        Number of samples.
    rng : numpy Generator or int seed
    face_weights : (F,) float, optional
        Extra non-negative weight per face (density variation).

    Returns
    -------
    points : (n, 3) float64
    face_ids : (n,) int64
    """
    rng = as_generator(rng)
    p = _face_areas(vertices, faces)
    if face_weights is not None:
        p = p * face_weights
    if p.sum() <= 0:
        raise InputError("mesh has zero total area")
    face_ids = rng.choice(len(faces), size=n, p=p / p.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0  # reflect into the triangle: uniform barycentrics
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    a, b, c = (vertices[faces[face_ids, k]] for k in range(3))
    pts = a + u[:, None] * (b - a) + v[:, None] * (c - a)
    return pts, face_ids.astype(np.int64)


def project_to_mesh(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Closest points on a mesh and the nearest clean vertex of each (ground truth by projection).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    points : (N, 3) float

    Returns
    -------
    closest : (N, 3) float64
        Closest surface points.
    gt : (N,) int64
        Nearest corner of the triangle each point projects to.
    """
    import igl

    _, fid, closest = igl.point_mesh_squared_distance(
        np.ascontiguousarray(points, dtype=np.float64),
        np.ascontiguousarray(vertices, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int64),
    )
    return closest, nearest_corner(vertices, faces, fid.astype(np.int64), closest)


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    d = rng.normal(size=3)
    return d / np.linalg.norm(d)


def _surface_cloud(V, F, rng, n_points, sigma, r) -> tuple[np.ndarray, np.ndarray]:
    pts, fid = sample_surface(V, F, n_points, rng)
    gt = nearest_corner(V, F, fid, pts)
    if sigma > 0:
        pts = pts + rng.normal(scale=sigma * r, size=pts.shape)
    return pts, gt


# ----------------------------------------------------------------------------------------------------------
# The variants
# ----------------------------------------------------------------------------------------------------------


def remeshed(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    target_vertices: int = 5000,
    method: str = "isotropic",
    jitter: float = 0.3,
    iterations: int = 10,
) -> Variant:
    """A different, irregular triangulation of the same surface (FAUST-remesh style).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    rng : numpy Generator or int seed
    target_vertices : int
        Approximate vertex count of the output (FAUST remeshed: ~5,000).
    method : {"isotropic", "decimate"}
        ``isotropic``: Botsch-Kobbelt remeshing (gpytoolbox) at the edge length giving ``target_vertices``;
        ``decimate``: quadric decimation (fast-simplification), which keeps a subset of the clean vertices.
    jitter : float
        Tangential jitter of each vertex, as a fraction of the mean output edge length, before re-projection
        onto the clean surface: breaks the remesher's regularity (0 turns it off).
    iterations : int
        Remeshing iterations.

    Returns
    -------
    Variant
        Mesh, vertices in random order; ``gt`` = nearest corner of the clean triangle each output vertex
        projects to.
    """
    V, F = check_mesh(vertices, faces, "remeshed")
    rng = as_generator(rng)
    target_vertices = _count("target_vertices", target_vertices)
    jitter = _positive("jitter", jitter, allow_zero=True)
    if method == "isotropic":
        with warnings.catch_warnings():  # gpytoolbox imports deprecated scipy/numpy names
            warnings.simplefilter("ignore", DeprecationWarning)
            import gpytoolbox

        area = float(_face_areas(V, F).sum())
        # A regular triangulation with edge h has about A / (sqrt(3)/2 h^2) vertices.
        h = float(np.sqrt(2.0 * area / (np.sqrt(3.0) * target_vertices)))
        U, G = gpytoolbox.remesh_botsch(V, F.astype(np.int32), int(iterations), h, True)
        U, G = np.asarray(U, dtype=np.float64), np.asarray(G, dtype=np.int64)
    elif method == "decimate":
        import fast_simplification

        reduction = 1.0 - min(target_vertices / len(V), 1.0)
        U, G = fast_simplification.simplify(V.astype(np.float32), F.astype(np.int32), target_reduction=reduction)
        U, G = np.asarray(U, dtype=np.float64), np.asarray(G, dtype=np.int64)
    else:
        raise InputError(f"method must be 'isotropic' or 'decimate', got {method!r}")
    if len(G) == 0:
        raise InputError("remeshing produced an empty mesh; raise target_vertices")
    used = np.unique(G)
    used = used[rng.permutation(len(used))]  # decimation keeps clean vertices in clean order: hide it
    remap = -np.ones(len(U), dtype=np.int64)
    remap[used] = np.arange(len(used))
    U, G = U[used], remap[G]
    if jitter > 0:
        edges = np.concatenate([G[:, [0, 1]], G[:, [1, 2]], G[:, [2, 0]]])
        mean_edge = float(np.linalg.norm(U[edges[:, 0]] - U[edges[:, 1]], axis=1).mean())
        U = U + rng.normal(scale=jitter * mean_edge / np.sqrt(3.0), size=U.shape)
    U, gt = project_to_mesh(V, F, U)  # back onto the clean surface: only the tangential part stays
    return Variant(
        U, G, gt, "remeshed",
        {"target_vertices": target_vertices, "method": method, "jitter": jitter, "iterations": int(iterations)},
    )


def density(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    n_points: int = 5000,
    ratio: float = 10.0,
    direction: Sequence[float] | None = None,
) -> Variant:
    """Non-uniform surface sampling: density grows exponentially along a direction.

    The density at a surface point is proportional to ``ratio ** t`` where ``t`` in [0, 1] is the point's
    normalised position along ``direction`` over the shape; the densest end is ``ratio`` times the sparsest.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    rng : numpy Generator or int seed
    n_points : int
        Number of output points.
    ratio : float
        Densest-to-sparsest density ratio (>= 1).
    direction : (3,) float, optional
        Direction of increasing density; random when None (recorded in ``params``).

    Returns
    -------
    Variant
        Point cloud; ``gt`` = nearest corner of the sampled triangle.
    """
    V, F = check_mesh(vertices, faces, "density")
    rng = as_generator(rng)
    n_points = _count("n_points", n_points)
    ratio = float(ratio)
    if not np.isfinite(ratio) or ratio < 1.0:
        raise InputError(f"ratio must be >= 1, got {ratio!r}")
    d = _random_unit(rng) if direction is None else np.asarray(direction, dtype=np.float64)
    if d.shape != (3,) or np.linalg.norm(d) == 0:
        raise InputError("direction must be a non-zero 3-vector")
    d = d / np.linalg.norm(d)
    s = V @ d
    lo, span = s.min(), max(s.max() - s.min(), 1e-12)
    # Rejection sampling from an area-uniform proposal keeps the density continuous inside each triangle.
    pts_all, fid_all = [], []
    got = 0
    while got < n_points:
        m = max(2 * (n_points - got) * int(np.ceil(ratio)), 1024)
        p, fid = sample_surface(V, F, m, rng)
        t = (p @ d - lo) / span
        keep = rng.random(m) < ratio ** (np.clip(t, 0, 1) - 1.0)
        pts_all.append(p[keep])
        fid_all.append(fid[keep])
        got += int(keep.sum())
    pts = np.concatenate(pts_all)[:n_points]
    fid = np.concatenate(fid_all)[:n_points]
    return Variant(
        pts, None, nearest_corner(V, F, fid, pts), "density",
        {"n_points": n_points, "ratio": ratio, "direction": d.tolist()},
    )


def noisy_cloud(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    n_points: int = 5000,
    sigma: float = 0.01,
) -> Variant:
    """Points sampled uniformly on the surface plus isotropic Gaussian noise (NI-PC style).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    rng : numpy Generator or int seed
    n_points : int
        Number of points.
    sigma : float
        Noise standard deviation per coordinate, in unit radii.

    Returns
    -------
    Variant
        Point cloud; ``gt`` = nearest corner of the triangle each point was sampled on (before noise).
    """
    V, F = check_mesh(vertices, faces, "noisy_cloud")
    rng = as_generator(rng)
    n_points = _count("n_points", n_points)
    sigma = _positive("sigma", sigma, allow_zero=True)
    _, r = unit_radius(V)
    pts, gt = _surface_cloud(V, F, rng, n_points, sigma, r)
    return Variant(pts, None, gt, "noisy_cloud", {"n_points": n_points, "sigma": sigma})


def dense_noisy_cloud(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    n_points: int = 45000,
    sigma: float = 0.01,
) -> Variant:
    """The paper's De-PC: 45,000 surface points with Gaussian noise (see :func:`noisy_cloud`)."""
    v = noisy_cloud(vertices, faces, rng, n_points=n_points, sigma=sigma)
    v.name = "dense_noisy_cloud"
    return v


def clutter(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    fraction: float = 0.1,
    n_points: int = 5000,
    sigma: float = 0.0,
    padding: float = 0.1,
) -> Variant:
    """Surface points plus clutter: random points uniform in the padded bounding box.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    rng : numpy Generator or int seed
    fraction : float
        Fraction of the **output** points that are clutter (paper: 10%; supplementary sweep 15-30%).
        ``round(fraction * n_points)`` clutter points, the rest on the surface.
    n_points : int
        Total number of output points.
    sigma : float
        Gaussian noise on the surface points, in unit radii (0: clean samples).
    padding : float
        The box is the shape's bounding box grown by this much on every side, in unit radii.

    Returns
    -------
    Variant
        Point cloud, clutter at random positions in the array; ``gt = -1`` exactly on the clutter points.
    """
    V, F = check_mesh(vertices, faces, "clutter")
    rng = as_generator(rng)
    fraction = _fraction("fraction", fraction)
    n_points = _count("n_points", n_points)
    sigma = _positive("sigma", sigma, allow_zero=True)
    padding = _positive("padding", padding, allow_zero=True)
    _, r = unit_radius(V)
    n_clutter = int(round(fraction * n_points))
    pts, gt = _surface_cloud(V, F, rng, n_points - n_clutter, sigma, r)
    lo, hi = V.min(axis=0) - padding * r, V.max(axis=0) + padding * r
    junk = lo + rng.random((n_clutter, 3)) * (hi - lo)
    order = rng.permutation(n_points)  # clutter mixed in: its position in the file must not give it away
    return Variant(
        np.concatenate([pts, junk])[order], None, np.concatenate([gt, -np.ones(n_clutter, dtype=np.int64)])[order],
        "clutter",
        {"fraction": fraction, "n_points": n_points, "sigma": sigma, "padding": padding, "n_clutter": n_clutter},
    )


def clutter_20(vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator, **amounts: Any) -> Variant:
    """:func:`clutter` with 20% clutter by default (the supplementary's main setting)."""
    amounts.setdefault("fraction", 0.2)
    v = clutter(vertices, faces, rng, **amounts)
    v.name = "clutter_20"
    return v


def outliers(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    n_points: int = 10000,
    fraction: float = 0.2,
    outlier_sigma: float = 0.1,
    min_offset: float = 0.0,
    noise_sigma: float = 0.0,
) -> Variant:
    """Surface samples of which a fraction are turned into outliers by a strong Gaussian displacement.

    SHREC'19 scenario 2: subsample to 10,000 points and make 20% outliers; supplementary §5: "a stronger
    Gaussian noise with standard deviation sigma = 0.1 to 20% of the points".

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    rng : numpy Generator or int seed
    n_points : int
        Total number of points.
    fraction : float
        Fraction of the points made outliers (``round(fraction * n_points)`` of them, chosen at random).
    outlier_sigma : float
        Std of the outliers' displacement per coordinate, in unit radii.
    min_offset : float
        Redraw an outlier's displacement until its length is at least this (unit radii); 0 keeps plain
        Gaussian displacements, some of which stay close to the surface.
    noise_sigma : float
        Gaussian noise on the remaining (inlier) points, in unit radii.

    Returns
    -------
    Variant
        Point cloud; ``gt = -1`` exactly on the outliers.
    """
    V, F = check_mesh(vertices, faces, "outliers")
    rng = as_generator(rng)
    n_points = _count("n_points", n_points)
    fraction = _fraction("fraction", fraction)
    outlier_sigma = _positive("outlier_sigma", outlier_sigma)
    min_offset = _positive("min_offset", min_offset, allow_zero=True)
    noise_sigma = _positive("noise_sigma", noise_sigma, allow_zero=True)
    if min_offset > 4.0 * outlier_sigma:
        raise InputError("min_offset must be at most 4 * outlier_sigma (else redrawing never ends)")
    _, r = unit_radius(V)
    pts, gt = _surface_cloud(V, F, rng, n_points, 0.0, r)
    n_out = int(round(fraction * n_points))
    idx = rng.permutation(n_points)
    out, inl = idx[:n_out], idx[n_out:]
    offset = rng.normal(scale=outlier_sigma, size=(n_out, 3))
    short = np.linalg.norm(offset, axis=1) < min_offset
    while short.any():
        offset[short] = rng.normal(scale=outlier_sigma, size=(int(short.sum()), 3))
        short = np.linalg.norm(offset, axis=1) < min_offset
    pts[out] += offset * r
    if noise_sigma > 0:
        pts[inl] += rng.normal(scale=noise_sigma * r, size=(len(inl), 3))
    gt[out] = -1
    return Variant(
        pts, None, gt, "outliers",
        {"n_points": n_points, "fraction": fraction, "outlier_sigma": outlier_sigma, "min_offset": min_offset,
         "noise_sigma": noise_sigma, "n_outliers": n_out},
    )


def outliers_noise(
    vertices: np.ndarray, faces: np.ndarray, rng: np.random.Generator, *, noise_sigma: float = 0.01, **amounts: Any
) -> Variant:
    """SHREC'19 scenario 3: :func:`outliers` plus Gaussian noise ``noise_sigma`` (unit radii) on the inliers."""
    v = outliers(vertices, faces, rng, noise_sigma=noise_sigma, **amounts)
    v.name = "outliers_noise"
    return v


def missing_parts(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    fraction: float = 0.2,
    method: str = "plane",
    n_regions: int = 1,
    direction: Sequence[float] | None = None,
    shuffle: bool = True,
) -> Variant:
    """Part-to-whole partiality: remove connected regions of the surface, keep the remaining mesh.

    Faces are removed in order of a score (distance beyond a plane, or geodesic distance from a centre)
    until their area reaches ``fraction`` of the total, so the removed area matches ``fraction`` up to one
    face.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    rng : numpy Generator or int seed
    fraction : float
        Fraction of the surface area to remove (paper: not stated; default 0.2).
    method : {"plane", "ball"}
        ``plane``: everything beyond a plane with normal ``direction`` (random when None), the offset chosen
        to remove ``fraction``; ``ball``: ``n_regions`` geodesic balls (edge-graph Dijkstra, a face's
        distance = mean of its corners') around random vertices, each removing ``fraction / n_regions``.
    n_regions : int
        Number of balls (``ball`` only).
    direction : (3,) float, optional
        Plane normal pointing into the removed side (``plane`` only).
    shuffle : bool
        Randomly permute the kept vertices (the clean meshes share one topology, so keeping their order
        would hand a matcher the answer).

    Returns
    -------
    Variant
        Mesh of the kept faces (unreferenced vertices dropped, shuffled); ``gt`` = original index of each vertex;
        ``params["removed_area_fraction"]`` the area actually removed.
    """
    V, F = check_mesh(vertices, faces, "missing_parts")
    rng = as_generator(rng)
    fraction = _fraction("fraction", fraction)
    n_regions = _count("n_regions", n_regions)
    farea = _face_areas(V, F)
    total = farea.sum()
    removed = np.zeros(len(F), dtype=bool)
    params: dict[str, Any] = {"fraction": fraction, "method": method}

    def _remove_first(score: np.ndarray, amount: float) -> None:
        order = np.argsort(score, kind="stable")
        order = order[~removed[order] & np.isfinite(score[order])]
        k = int(np.searchsorted(np.cumsum(farea[order]), amount))
        removed[order[: k + 1]] = True

    if method == "plane":
        d = _random_unit(rng) if direction is None else np.asarray(direction, dtype=np.float64)
        if d.shape != (3,) or np.linalg.norm(d) == 0:
            raise InputError("direction must be a non-zero 3-vector")
        d = d / np.linalg.norm(d)
        _remove_first(-(V[F].mean(axis=1) @ d), fraction * total)  # the far side first
        params["direction"] = d.tolist()
    elif method == "ball":
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import dijkstra

        e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
        graph = coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(V), len(V))).tocsr()
        centres = []
        for _ in range(n_regions):
            c = int(rng.choice(np.unique(F[~removed])))
            dist = dijkstra(graph, directed=False, indices=c)
            _remove_first(dist[F].mean(axis=1), fraction * total / n_regions)
            centres.append(c)
        params.update(n_regions=n_regions, centres=centres)
    else:
        raise InputError(f"method must be 'plane' or 'ball', got {method!r}")
    keep_faces = F[~removed]
    if len(keep_faces) == 0:
        raise InputError("missing_parts removed the whole mesh; lower fraction")
    kept = np.unique(keep_faces)
    if shuffle:  # else the kept vertices stay in clean-mesh order, which leaks the correspondence
        kept = kept[rng.permutation(len(kept))]
    remap = -np.ones(len(V), dtype=np.int64)
    remap[kept] = np.arange(len(kept))
    params["removed_area_fraction"] = float(farea[removed].sum() / total)
    params["shuffle"] = bool(shuffle)
    return Variant(V[kept].copy(), remap[keep_faces], kept.astype(np.int64), "missing_parts", params)


# ----------------------------------------------------------------------------------------------------------
# Names that moved when this module was split (kept importable from here for callers written before)
# ----------------------------------------------------------------------------------------------------------
_MOVED = {
    "camera_frame": "depth_scan", "depth_scan": "depth_scan",
    "VARIANTS": "variants", "variant_rng": "variants", "make_variant": "variants", "make_variants": "variants",
    "parse_overrides": "variants",
}


def __getattr__(name: str) -> Any:
    """``corrupt.make_variants`` and the other moved names, looked up in their new module on first use."""
    if name in _MOVED:
        import importlib

        return getattr(importlib.import_module(f"{__package__}.{_MOVED[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
