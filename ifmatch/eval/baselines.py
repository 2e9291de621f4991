"""Baselines with the matcher's signature: ``match_fn(src: Shape, tgt: Shape, **kw) -> p2p (n_src,) int64``.

``p2p[i]`` is, for source vertex/point i, an index into the target's vertices/points (the same direction
as the method's map, "source to target"; in pyFM's naming this is ``p2p_21`` with mesh 1 = target).

* :func:`euclidean_nn`: nearest neighbour after normalising both shapes, i.e. what a user gets with no
  method at all (a floor any method must beat on aligned, similar shapes).
* :func:`zoomout`: the paper's axiomatic ZoomOut baseline (supplementary "Baselines"): a functional map on
  40 Laplace-Beltrami eigenfunctions per shape fitted to 20 WKS descriptors, refined by spectral
  upsampling (ZoomOut) to 120 x 120. Meshes only: the paper marks point-cloud entries with "*".

The third baseline of the ablations (template deformation without field regularisers) comes from the trained
model, not from here.
"""

from __future__ import annotations

import time
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from ..data.io import Shape, normalise
from ..spectral import farthest_point_sample, referenced, spectral_mesh

__all__ = ["euclidean_nn", "zoomout", "farthest_point_sample", "BASELINES"]


def euclidean_nn(src: Shape, tgt: Shape) -> np.ndarray:
    """Nearest target vertex/point of every source vertex/point, after ``io.normalise`` of each shape.

    Parameters
    ----------
    src, tgt : Shape
        Meshes or point clouds.

    Returns
    -------
    p2p : (n_src,) int64 array
        Index into ``tgt.vertices``.
    """
    Vs, _ = normalise(src.vertices)
    Vt, _ = normalise(tgt.vertices)
    _, idx = cKDTree(Vt).query(Vs, k=1)
    return np.asarray(idx, dtype=np.int64)


def zoomout(
    src: Shape,
    tgt: Shape,
    *,
    k_init: int = 40,
    k_final: int = 120,
    n_descr: int = 20,
    k_descr: int | None = None,
    step: int = 1,
    subsample: int | Literal["auto"] | None = "auto",
    w_descr: float = 1e-1,
    w_lap: float = 1e-3,
    w_dcomm: float = 1.0,
    w_orient: float = 0.0,
    laplacian: Literal["auto", "cotan", "robust"] = "auto",
    timings: dict | None = None,
) -> np.ndarray:
    """ZoomOut baseline with pyFM: functional map on ``k_init`` eigenfunctions from WKS, upsampled to ``k_final``.

    Steps: (1) both meshes are area-normalised and centred, and their first ``k_final`` Laplace-Beltrami
    eigenpairs computed (cotan Laplacian; with ``laplacian="auto"`` the robust tufted Laplacian of
    Sharp & Crane 2020 is used if the cotan eigensolve fails or is non-finite). (2) ``n_descr`` WKS
    descriptors from the first ``k_descr`` (default ``k_init``) eigenpairs. (3) A ``k_init x k_init``
    functional map fitted by pyFM (descriptor preservation, Laplacian commutativity, descriptor
    commutativity). (4) ZoomOut: ``(k_final - k_init) / step`` rounds of "functional map -> pointwise map ->
    functional map one size larger". (5) The final pointwise map from the ``k_final x k_final`` map.

    Isolated vertices (used by no face) have no spectral embedding: they get the image of their nearest
    (Euclidean) referenced source vertex, and are never returned as targets.

    Parameters
    ----------
    src, tgt : Shape
        Triangle meshes. Point clouds raise :class:`InputError` (the paper marks them "*").
    k_init, k_final : int
        Initial and final functional map sizes (paper: 40 and 120).
    n_descr : int
        Number of WKS energies (paper: 20).
    k_descr : int, optional
        Eigenpairs used by the WKS; default ``k_init``.
    step : int
        ZoomOut size increase per round (1 in the ZoomOut paper).
    subsample : int, "auto" or None
        Run the ZoomOut rounds on this many (Euclidean, deterministic) farthest-point samples of each mesh;
        the final pointwise map is still computed for every vertex. Each round is a nearest-neighbour search
        in up to ``k_final`` dimensions, quadratic in the vertex count: at 10k vertices the 80 full-size
        rounds take minutes, on 3000 samples seconds. "auto": 3000 samples when a mesh has more vertices,
        else none. None: never subsample.
    w_descr, w_lap, w_dcomm, w_orient : float
        pyFM ``fit`` weights (only their ratios matter); ``w_orient > 0`` adds the orientation term (BCICP-like).
    laplacian : {"auto", "cotan", "robust"}
    timings : dict, optional
        If given, filled with the seconds spent in "spectrum", "descriptors", "fit", "zoomout", "total".

    Returns
    -------
    p2p : (n_src,) int64 array
        For each source vertex, an index into ``tgt.vertices``.
    """
    for s, role in ((src, "source"), (tgt, "target")):
        if s.is_cloud:
            raise InputError(f"zoomout needs triangle meshes; the {role} {s.name!r} is a point cloud")
    if not (1 <= k_init <= k_final):
        raise InputError(f"zoomout: need 1 <= k_init <= k_final, got {k_init}, {k_final}")
    if step < 1 or (k_final - k_init) % step:
        raise InputError(f"zoomout: step {step} must be >= 1 and divide k_final - k_init = {k_final - k_init}")
    k_descr = k_init if k_descr is None else int(k_descr)
    if not 1 <= k_descr <= k_final:
        raise InputError(f"zoomout: k_descr must lie in [1, k_final], got {k_descr}")
    if laplacian not in ("auto", "cotan", "robust"):
        raise InputError(f"zoomout: laplacian must be 'auto', 'cotan' or 'robust', got {laplacian!r}")

    from pyFM.functional import FunctionalMapping

    t0 = time.perf_counter()
    used_s, Fs = referenced(src)
    used_t, Ft = referenced(tgt)
    for used, s in ((used_s, src), (used_t, tgt)):
        if len(used) <= k_final:
            raise InputError(f"zoomout: {s.name!r} has {len(used)} referenced vertices, need more than k_final={k_final}")
    # mesh 1 = target, mesh 2 = source: pyFM's p2p_21 is then "for each source vertex, a target vertex".
    mesh_t = spectral_mesh(tgt.vertices[used_t], Ft, k_final, laplacian, tgt.name or "target")
    mesh_s = spectral_mesh(src.vertices[used_s], Fs, k_final, laplacian, src.name or "source")
    t1 = time.perf_counter()

    model = FunctionalMapping(mesh_t, mesh_s)
    model.compute_spectral_descriptors(n_descr=n_descr, descr_type="WKS", k_descr=k_descr)
    t2 = time.perf_counter()
    model.fit(K=(k_init, k_init), w_descr=w_descr, w_lap=w_lap, w_dcomm=w_dcomm, w_orient=w_orient)
    t3 = time.perf_counter()
    nit = (k_final - k_init) // step
    if subsample == "auto":
        subsample = 3000 if max(len(used_s), len(used_t)) > 3000 else None
    sub = None
    if subsample is not None:
        if int(subsample) <= k_final:
            raise InputError(f"zoomout: subsample must exceed k_final={k_final}, got {subsample}")
        if int(subsample) < max(len(used_s), len(used_t)):
            sub = (farthest_point_sample(mesh_t.vertices, int(subsample)),
                   farthest_point_sample(mesh_s.vertices, int(subsample)))
    if nit > 0:
        from pyFM.refine import mesh_zoomout_refine

        fm = mesh_zoomout_refine(model.FM_12, model.mesh1, model.mesh2, nit=nit, step=step, subsample=sub)
    else:
        fm = model.FM_12
    p2p_used = np.asarray(model.get_p2p(fm), dtype=np.int64)  # (len(used_s),) into the used target vertices
    t4 = time.perf_counter()

    p2p = np.empty(src.n_vertices, dtype=np.int64)
    p2p[used_s] = used_t[p2p_used]
    if len(used_s) < src.n_vertices:
        isolated = np.setdiff1d(np.arange(src.n_vertices), used_s)
        _, nn = cKDTree(src.vertices[used_s]).query(src.vertices[isolated], k=1)
        p2p[isolated] = p2p[used_s[nn]]
    if timings is not None:
        timings.update(spectrum=t1 - t0, descriptors=t2 - t1, fit=t3 - t2, zoomout=t4 - t3,
                       total=time.perf_counter() - t0)
    return p2p


BASELINES = {"euclidean_nn": euclidean_nn, "zoomout": zoomout}
"""Name -> match function, for the benchmark runner."""
