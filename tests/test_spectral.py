"""ZoomOut refinement of a point-to-point map (ifmatch.spectral) and its use by the Matcher (infer.map_refine)."""

import numpy as np
import pytest
import trimesh

from ifmatch.data.io import Shape
from ifmatch.errors import InputError
from ifmatch.eval.geodesics import GeodesicDistances
from ifmatch.eval.metrics import geodesic_error
from _meshes import asymmetric_blob, permuted
from ifmatch.spectral import boundary_ratio, farthest_point_sample, referenced, shape_spectrum, zoomout_map


def _scrambled(gt, V_tgt, F_tgt, share, seed):
    """The ground-truth map with a share of its entries moved to a random vertex 2-4 rings away (local noise,
    what the template map's nearest neighbours get wrong)."""
    rng = np.random.default_rng(seed)
    adj = trimesh.Trimesh(V_tgt, F_tgt, process=False).vertex_neighbors
    out = gt.copy()
    for i in rng.choice(len(gt), int(share * len(gt)), replace=False):
        j = out[i]
        for _ in range(int(rng.integers(2, 5))):
            j = int(rng.choice(adj[j]))
        out[i] = j
    return out


def test_zoomout_map_reduces_local_noise_of_a_map():
    V, F = asymmetric_blob(3)
    V2, F2, gt = permuted(V, F, 0)
    noisy = _scrambled(gt, V2, F2, 0.4, 1)
    geo = GeodesicDistances(V2, F2)
    before = geodesic_error(noisy, gt, geo).mean_x100
    after_p2p = zoomout_map(Shape(V, F, name="a"), Shape(V2 * 3.0 + 1.0, F2, name="b"), noisy, k_init=10,
                            k_final=40, samples=None)
    assert after_p2p.dtype == np.int64 and after_p2p.shape == (len(V),)
    after = geodesic_error(after_p2p, gt, geo).mean_x100
    assert before > 1.0 and after < 0.5 * before, (before, after)


def test_zoomout_map_keeps_a_correct_map_and_runs_on_samples():
    V, F = asymmetric_blob(3)
    V2, F2, gt = permuted(V, F, 2)
    geo = GeodesicDistances(V2, F2)
    p2p = zoomout_map(Shape(V, F), Shape(V2, F2), gt, k_init=20, k_final=60, samples=300)
    assert geodesic_error(p2p, gt, geo).mean_x100 < 1.0
    # precomputed spectra give the same map
    s, t = shape_spectrum(Shape(V, F), 60, samples=300), shape_spectrum(Shape(V2, F2), 60, samples=300)
    np.testing.assert_array_equal(zoomout_map(Shape(V, F), Shape(V2, F2), gt, k_init=20, k_final=60,
                                              spectra=(s, t)), p2p)
    # k_init == k_final: no rounds, just the functional map's own pointwise map
    assert zoomout_map(Shape(V, F), Shape(V2, F2), gt, k_init=30, k_final=30, spectra=(s, t)).shape == (len(V),)


def test_zoomout_map_isolated_vertices_keep_their_entry_and_are_never_targets():
    V, F = asymmetric_blob(2)
    V_src = np.vstack([V, [[5.0, 5.0, 5.0]]])  # one isolated source vertex
    V_tgt = np.vstack([V, [[9.0, 9.0, 9.0]]])  # one isolated target vertex
    init = np.arange(len(V_src))
    init[3] = len(V_tgt) - 1  # mapped onto the isolated target vertex: goes to its nearest referenced one
    p2p = zoomout_map(Shape(V_src, F), Shape(V_tgt, F), init, k_init=10, k_final=30, samples=None)
    assert p2p[-1] == init[-1]
    assert (p2p[:-1] < len(V)).all()


def test_zoomout_map_errors():
    V, F = asymmetric_blob(2)
    mesh, cloud = Shape(V, F, name="m"), Shape(V, name="c")
    ident = np.arange(len(V))
    with pytest.raises(InputError, match="point cloud"):
        zoomout_map(mesh, cloud, ident)
    with pytest.raises(InputError, match="no -1"):
        zoomout_map(mesh, mesh, np.where(ident == 0, -1, ident), k_init=5, k_final=10)
    with pytest.raises(InputError, match="entries"):
        zoomout_map(mesh, mesh, ident[:-1], k_init=5, k_final=10)
    with pytest.raises(InputError, match="k_init <= k_final"):
        zoomout_map(mesh, mesh, ident, k_init=20, k_final=10)
    few = shape_spectrum(mesh, 10, samples=None)
    with pytest.raises(InputError, match="eigenpairs"):
        zoomout_map(mesh, mesh, ident, k_init=5, k_final=20, spectra=(few, few))
    with pytest.raises(InputError, match="must exceed"):
        shape_spectrum(mesh, 10, samples=10)
    with pytest.raises(InputError, match="no faces"):
        referenced(Shape(V, np.zeros((0, 3), np.int64)))


def test_farthest_point_sample_is_deterministic_and_spread():
    P = np.random.default_rng(0).uniform(size=(500, 3))
    idx = farthest_point_sample(P, 40)
    np.testing.assert_array_equal(idx, farthest_point_sample(P, 40))
    assert len(set(idx.tolist())) == 40


def test_boundary_ratio_tells_a_closed_surface_from_a_cut_one():
    V, F = asymmetric_blob(3)
    assert boundary_ratio(Shape(V, F)) == 0.0
    assert boundary_ratio(Shape(V * 1000.0, F)) == 0.0
    # a cap cut off by a plane: the open boundary is the cut's perimeter, scale-free
    keep = V[F].mean(1)[:, 0] < 0.8
    cut = boundary_ratio(Shape(V, F[keep]))
    assert cut > 0.5
    assert np.isclose(boundary_ratio(Shape(V * 1000.0, F[keep])), cut)
    with pytest.raises(InputError, match="point cloud"):
        boundary_ratio(Shape(V))
