"""Baselines: Euclidean nearest neighbour and pyFM ZoomOut on small meshes with known correspondence."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from ifmatch.eval.baselines import BASELINES, euclidean_nn, farthest_point_sample, zoomout
from ifmatch.errors import InputError
from ifmatch.eval.geodesics import GeodesicDistances
from ifmatch.data.io import Shape
from ifmatch.eval.metrics import geodesic_error
from _meshes import asymmetric_blob, permuted


def _bend(V, radius):
    """Bend the x axis into an arc of the given radius in the x-y plane (stretch ~ thickness / radius)."""
    x, y = V[:, 0], V[:, 1]
    return np.stack([(radius + y) * np.sin(x / radius), (radius + y) * np.cos(x / radius) - radius, V[:, 2]], axis=1)


def test_euclidean_nn_recovers_a_permutation():
    V, F = asymmetric_blob(3)
    V2, F2, gt = permuted(V, F, 0)
    p2p = euclidean_nn(Shape(V, F), Shape(V2, F2))
    assert p2p.dtype == np.int64 and p2p.shape == (len(V),)
    np.testing.assert_array_equal(p2p, gt)


def test_euclidean_nn_normalises_each_shape_and_takes_clouds():
    V, F = asymmetric_blob(2)
    V2, _, gt = permuted(V, F, 1)
    # scaled and moved copy, given as a cloud: normalisation undoes the similarity
    p2p = euclidean_nn(Shape(V, F), Shape(3.0 * V2 + [5.0, -2.0, 1.0]))
    np.testing.assert_array_equal(p2p, gt)


def test_zoomout_on_a_rigidly_moved_permuted_copy():
    V, F = asymmetric_blob(3)
    V2, F2, gt = permuted(V, F, 2)
    R = Rotation.from_euler("xyz", [30, 50, 10], degrees=True).as_matrix()
    V2 = V2 @ R.T + [0.3, 1.0, 2.0]  # extrinsic changes: the intrinsic method must not care
    timings: dict = {}
    p2p = zoomout(Shape(V, F, name="a"), Shape(V2, F2, name="b"), timings=timings)
    assert p2p.dtype == np.int64 and p2p.shape == (len(V),)
    err = geodesic_error(p2p, gt, GeodesicDistances(V2, F2))
    assert err.mean_x100 < 2.0
    assert set(timings) == {"spectrum", "descriptors", "fit", "zoomout", "total"}
    # the ZoomOut rounds on farthest-point samples only (the large-mesh route), final map on all vertices
    p2p_sub = zoomout(Shape(V, F), Shape(V2, F2), subsample=300)
    assert geodesic_error(p2p_sub, gt, GeodesicDistances(V2, F2)).mean_x100 < 2.0


def test_farthest_point_sample_is_spread_and_deterministic():
    P = np.random.default_rng(0).uniform(size=(500, 3))
    idx = farthest_point_sample(P, 50)
    assert len(np.unique(idx)) == 50 and idx[0] == 0
    np.testing.assert_array_equal(idx, farthest_point_sample(P, 50))
    # covering radius of FPS is within 2x the best possible, so well below a random subset's
    from scipy.spatial import cKDTree

    cover = cKDTree(P[idx]).query(P)[0].max()
    rand = cKDTree(P[np.random.default_rng(1).choice(500, 50, replace=False)]).query(P)[0].max()
    assert cover < rand


def test_zoomout_on_a_bent_rotated_copy_beats_euclidean_nn():
    V, F = asymmetric_blob(3)
    R = Rotation.from_euler("xyz", [0, 0, 60], degrees=True).as_matrix()
    Vb = _bend(V, 5.0) @ R.T  # a mild, nearly isometric bend (+-20% stretch at the surface), then a turn
    V2, F2, gt = permuted(Vb, F, 3)
    src, tgt = Shape(V, F), Shape(V2, F2)
    g = GeodesicDistances(V2, F2)
    zo = geodesic_error(zoomout(src, tgt), gt, g).mean_x100
    nn = geodesic_error(euclidean_nn(src, tgt), gt, g).mean_x100
    assert zo < 5.0
    assert nn > 3 * zo + 5.0  # the extrinsic baseline is fooled by the turn, the intrinsic one is not


def test_zoomout_handles_isolated_vertices_and_small_sizes():
    V, F = asymmetric_blob(3)
    extra = np.array([[5.0, 5.0, 5.0]])
    src = Shape(np.vstack([V, extra]), F)  # vertex len(V) is used by no face
    tgt = Shape(V, F)
    p2p = zoomout(src, tgt, k_init=20, k_final=40, n_descr=10)
    assert p2p.shape == (len(V) + 1,) and p2p.max() < len(V)
    g = GeodesicDistances(V, F)
    assert geodesic_error(p2p[:-1], np.arange(len(V)), g).mean_x100 < 3.0


def test_zoomout_refuses_point_clouds_and_bad_options():
    V, F = asymmetric_blob(2)
    mesh, cloud = Shape(V, F), Shape(V)
    with pytest.raises(InputError, match="point cloud"):
        zoomout(cloud, mesh)
    with pytest.raises(InputError, match="point cloud"):
        zoomout(mesh, cloud)
    with pytest.raises(InputError):
        zoomout(mesh, mesh, k_init=50, k_final=40)
    with pytest.raises(InputError):
        zoomout(mesh, mesh, k_init=40, k_final=120, step=7)
    with pytest.raises(InputError, match="referenced vertices"):
        zoomout(mesh, mesh, k_final=len(V) + 1, k_init=10)
    assert BASELINES["zoomout"] is zoomout and BASELINES["euclidean_nn"] is euclidean_nn


def test_zoomout_is_the_same_on_every_call_even_with_repeated_eigenvalues():
    # a shape in two pieces has two zero eigenvalues: an unseeded eigensolver picked another basis each call
    m = trimesh.creation.icosphere(2)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    two = Shape(np.vstack([V, V * 0.8 + [3.0, 0, 0]]), np.vstack([F, F + len(V)]), name="two pieces")
    one = Shape(V * [1.2, 1.0, 0.9], F, name="one")
    maps = [zoomout(two, one, k_init=10, k_final=30, n_descr=10) for _ in range(3)]
    assert all(np.array_equal(maps[0], p) for p in maps[1:])
