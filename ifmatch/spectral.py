"""Laplace-Beltrami spectra of meshes and the ZoomOut refinement of a point-to-point map.

Not part of the paper's method: its map is the nearest-neighbour map between the two deformed templates
(:mod:`ifmatch.match`). With ``infer.map_refine="zoomout"`` (``--zoomout`` of ``ifmatch match`` /
``ifmatch evaluate``) that map is then refined by spectral upsampling (ZoomOut, Melzi et al., SIGGRAPH Asia
2019), as learned matchers of this field are often post-processed:

1. the map ``T: source -> target`` becomes a ``k_init x k_init`` functional map ``C = Phi_s^+ Pi_T Phi_t``
   (``Phi``: the first Laplace-Beltrami eigenfunctions of each mesh, ``Pi_T`` the map's permutation-like matrix,
   ``+`` the mass-weighted pseudo-inverse);
2. ``k_final - k_init`` rounds of "functional map -> pointwise map (nearest neighbours in the spectral
   embedding) -> functional map one eigenfunction larger";
3. the pointwise map of the last, ``k_final x k_final``, functional map.

ZoomOut needs a triangle mesh on both sides (a Laplacian with a mass matrix): point clouds are left with the
template map. It keeps the map's large-scale choices (which arm is which) and smooths out the rest; it cannot
mend a map that is wrong at large scale, and on a partial shape its spectrum is not the whole body's: there it
makes the map much worse, so the Matcher skips it for a mesh with a long open boundary
(:func:`boundary_ratio`, ``infer.zoomout_max_boundary``).

The ZoomOut baseline (:func:`ifmatch.eval.baselines.zoomout`) builds its spectra with the same functions.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .data.io import Shape
from .errors import InputError

__all__ = ["referenced", "farthest_point_sample", "spectral_mesh", "Spectrum", "shape_spectrum", "zoomout_map",
           "boundary_ratio"]


def referenced(shape: Shape) -> tuple[np.ndarray, np.ndarray]:
    """Vertices used by some face, and the faces re-indexed onto them (drops isolated vertices)."""
    F = np.asarray(shape.faces, dtype=np.int64)
    if F.size == 0:
        raise InputError(f"shape {shape.name!r} has no faces (a point cloud has no Laplace-Beltrami spectrum)")
    if F.min() < 0 or F.max() >= shape.n_vertices:
        raise InputError(f"shape {shape.name!r}: face indices out of range")
    used = np.unique(F)
    remap = np.full(shape.n_vertices, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return used, remap[F]


def boundary_ratio(shape: Shape) -> float:
    """Total length of a mesh's open boundary (edges of one face only) over the square root of its area.

    Scale-free: 0 for a closed surface; a body cut by a plane (a part removed, a one-sided scan) has the cut's
    perimeter, about the body's girth there. Measured on the benchmarks' meshes: 0.00 for every complete
    re-meshed body, 0.87-4.7 for bodies with 20% of their area cut away (README, "Results: the open world").
    """
    if shape.is_cloud:
        raise InputError(f"{shape.name!r} is a point cloud: it has no boundary")
    V = np.asarray(shape.vertices, dtype=np.float64)
    F = np.asarray(shape.faces, dtype=np.int64)
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    u, count = np.unique(e, axis=0, return_counts=True)
    b = u[count == 1]
    length = float(np.linalg.norm(V[b[:, 0]] - V[b[:, 1]], axis=1).sum())
    area = 0.5 * float(np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum())
    return length / np.sqrt(area) if area > 0 else float("inf")


def farthest_point_sample(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """Deterministic Euclidean farthest point sampling.

    Parameters
    ----------
    points : (N, 3) float array
    n : int
        Number of samples (clipped to N).
    start : int
        First sample.

    Returns
    -------
    idx : (min(n, N),) int64 array
        Indices into ``points``, in sampling order.
    """
    P = np.asarray(points, dtype=np.float64)
    n = int(min(n, len(P)))
    idx = np.empty(n, dtype=np.int64)
    d = np.full(len(P), np.inf)
    cur = int(start)
    for i in range(n):
        idx[i] = cur
        d = np.minimum(d, np.einsum("ij,ij->i", P - P[cur], P - P[cur]))
        cur = int(np.argmax(d))
    return idx


def spectral_mesh(V: np.ndarray, F: np.ndarray, k: int, laplacian: str = "auto", name: str = "mesh"):
    """A pyFM TriMesh, area-normalised and centred, with its first ``k`` Laplace-Beltrami eigenpairs.

    The eigenpairs are pyFM's (shift-invert Lanczos, ``W x = lambda A x``, shift -0.01) but started from a
    fixed vector: left to itself ARPACK starts from a fresh random one on every call, which on a mesh with
    repeated eigenvalues (a partial shape in several pieces) picks another basis of the eigenspace each
    time, so the same pair gave another map on every run. ``laplacian``: "cotan", "robust" (the tufted
    Laplacian of Sharp & Crane 2020) or "auto" (cotan, and the robust one if the cotan eigensolve fails).
    """
    from pyFM.mesh import TriMesh
    from scipy.sparse.linalg import eigsh

    if laplacian not in ("auto", "cotan", "robust"):
        raise InputError(f"laplacian must be 'auto', 'cotan' or 'robust', got {laplacian!r}")
    tried = ["cotan", "robust"] if laplacian == "auto" else [laplacian]
    err: Exception | None = None
    for kind in tried:
        mesh = TriMesh(V, F, area_normalize=True, center=True, name=name)
        try:
            mesh.compute_operators(robust=(kind == "robust"))
            v0 = np.random.default_rng(0).uniform(-1.0, 1.0, mesh.stiffness.shape[0])
            mesh.eigenvalues, mesh.eigenvectors = eigsh(mesh.stiffness, k=k, M=mesh.mass, sigma=-0.01, v0=v0)
        except Exception as e:  # noqa: BLE001 - eigensolver failures on degenerate meshes; try the next Laplacian
            err = e
            continue
        ev, evec = mesh.eigenvalues, mesh.eigenvectors
        if evec is not None and np.isfinite(ev).all() and np.isfinite(evec).all() and len(ev) >= k:
            return mesh
        err = RuntimeError("non-finite or missing eigenpairs")
    raise InputError(f"zoomout: Laplace-Beltrami spectrum of {name!r} failed ({err})")


@dataclass
class Spectrum:
    """A mesh's spectrum for ZoomOut: ``used`` (referenced vertex indices of the shape), ``mesh`` (pyFM TriMesh
    of those vertices with ``k`` eigenpairs), ``samples`` (farthest-point sample indices into ``used``, or None
    for all of them), ``seconds`` (time to compute it)."""

    used: np.ndarray
    mesh: object
    samples: np.ndarray | None
    seconds: float

    @property
    def k(self) -> int:
        return int(self.mesh.eigenvectors.shape[1])


def shape_spectrum(shape: Shape, k: int, *, samples: int | None = 3000, laplacian: str = "auto") -> Spectrum:
    """The first ``k`` eigenpairs of a mesh (isolated vertices left out) and, for ZoomOut's rounds,
    ``samples`` farthest-point samples when the mesh has more referenced vertices (None: all of them)."""
    if shape.is_cloud:
        raise InputError(f"{shape.name!r} is a point cloud: a spectrum needs a triangle mesh")
    t0 = time.perf_counter()
    used, F = referenced(shape)
    if len(used) <= k:
        raise InputError(f"{shape.name!r} has {len(used)} referenced vertices, need more than {k} eigenpairs")
    mesh = spectral_mesh(np.asarray(shape.vertices, np.float64)[used], F, k, laplacian, shape.name or "mesh")
    sub = None
    if samples is not None:
        if int(samples) <= k:
            raise InputError(f"samples must exceed the number of eigenpairs ({k}), got {samples}")
        if int(samples) < len(used):
            sub = farthest_point_sample(mesh.vertices, int(samples))
    return Spectrum(used=used, mesh=mesh, samples=sub, seconds=time.perf_counter() - t0)


def zoomout_map(src: Shape, tgt: Shape, p2p: np.ndarray, *, k_init: int = 20, k_final: int = 120,
                samples: int | None = 3000, spectra: tuple[Spectrum, Spectrum] | None = None) -> np.ndarray:
    """A source -> target map refined by ZoomOut (module docstring), from ``k_init`` to ``k_final``.

    Parameters
    ----------
    src, tgt : Shape
        Triangle meshes.
    p2p : (n_src,) int array
        For each source vertex, a target vertex (e.g. the template map); entries < 0 (no prediction) are
        not allowed.
    k_init, k_final : int
        Sizes of the first and the last functional map (1 <= k_init <= k_final).
    samples : int or None
        ZoomOut's rounds run on this many farthest-point samples of each mesh (their cost is quadratic in
        the vertex count); the final map is computed for every vertex. None: all vertices.
    spectra : (source Spectrum, target Spectrum), optional
        Precomputed with :func:`shape_spectrum` (at least ``k_final`` eigenpairs each); computed otherwise.

    Returns
    -------
    p2p : (n_src,) int64 array
        For each source vertex, an index into ``tgt.vertices``; isolated source vertices (in no face) keep
        their input entry.
    """
    from pyFM.refine.zoomout import zoomout_refine
    from pyFM.spectral import mesh_FM_to_p2p, mesh_p2p_to_FM

    if not (1 <= int(k_init) <= int(k_final)):
        raise InputError(f"zoomout: need 1 <= k_init <= k_final, got {k_init}, {k_final}")
    p2p = np.asarray(p2p, dtype=np.int64)
    if p2p.shape != (src.n_vertices,):
        raise InputError(f"zoomout: the map has {p2p.shape} entries, the source {src.n_vertices} vertices")
    if len(p2p) and (p2p.min() < 0 or p2p.max() >= tgt.n_vertices):
        raise InputError("zoomout: the map must give every source vertex a target vertex index (no -1)")
    if spectra is None:
        spectra = (shape_spectrum(src, k_final, samples=samples), shape_spectrum(tgt, k_final, samples=samples))
    s, t = spectra
    for sp, who in ((s, "source"), (t, "target")):
        if sp.k < k_final:
            raise InputError(f"zoomout: the {who} spectrum has {sp.k} eigenpairs, k_final is {k_final}")
    # the initial map on referenced vertices only: a source vertex mapped to an isolated target vertex goes to
    # the nearest referenced one
    slot = np.full(tgt.n_vertices, -1, dtype=np.int64)
    slot[t.used] = np.arange(len(t.used))
    init = slot[p2p[s.used]]
    off = init < 0
    if off.any():
        _, nn = cKDTree(np.asarray(tgt.vertices)[t.used]).query(np.asarray(tgt.vertices)[p2p[s.used][off]], k=1)
        init[off] = nn
    # pyFM's naming: mesh1 = target, mesh2 = source, "p2p_21" = for each source vertex a target vertex
    mt, ms = t.mesh, s.mesh
    fm = mesh_p2p_to_FM(init, mt, ms, dims=int(k_init))
    nit = int(k_final) - int(k_init)
    if nit:
        sub = None
        if s.samples is not None or t.samples is not None:
            sub = (t.samples if t.samples is not None else np.arange(len(t.used)),
                   s.samples if s.samples is not None else np.arange(len(s.used)))
        fm = zoomout_refine(fm, mt.eigenvectors[:, :k_final], ms.eigenvectors[:, :k_final], nit, step=1,
                            A2=ms.A, subsample=sub)
    refined = np.asarray(mesh_FM_to_p2p(fm, mt, ms), dtype=np.int64)
    out = p2p.copy()
    out[s.used] = t.used[refined]
    return out
