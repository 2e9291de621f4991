"""Geodesic distances: heat method vs exact (libigl MMP) and the analytic sphere, caching, components."""

import numpy as np
import pytest
import trimesh

from ifmatch.errors import InputError
from ifmatch.eval.geodesics import GeodesicDistances, exact_geodesic, surface_area, vertex_components


def _bumpy_sphere(subdiv: int = 3) -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.icosphere(subdiv)
    v = m.vertices
    r = 1.0 + 0.15 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1]) + 0.1 * v[:, 2] ** 2
    return v * r[:, None], np.asarray(m.faces)


def _two_spheres() -> tuple[np.ndarray, np.ndarray, int]:
    a = trimesh.creation.icosphere(2)
    b = trimesh.creation.icosphere(1)
    V = np.vstack([a.vertices, 0.5 * b.vertices + [3.0, 0.0, 0.0]])
    F = np.vstack([a.faces, b.faces + len(a.vertices)])
    return V, F, len(a.vertices)


def test_surface_area_of_unit_cube_and_sphere():
    box = trimesh.creation.box(extents=(1.0, 2.0, 3.0))
    assert surface_area(box.vertices, box.faces) == pytest.approx(2 * (2 + 3 + 6))
    s = trimesh.creation.icosphere(4, radius=2.0)
    assert surface_area(s.vertices, s.faces) == pytest.approx(4 * np.pi * 4.0, rel=5e-3)


def test_exact_geodesic_matches_great_circle_on_sphere():
    m = trimesh.creation.icosphere(3)
    V = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    d = exact_geodesic(m.vertices, m.faces, 7)
    ref = np.arccos(np.clip(V @ V[7], -1, 1))
    assert d[7] == 0
    assert np.abs(d - ref).mean() / ref.mean() < 0.01


def test_heat_agrees_with_exact_on_bumpy_mesh():
    V, F = _bumpy_sphere(3)
    rng = np.random.default_rng(0)
    src = rng.choice(len(V), 4, replace=False)
    heat = GeodesicDistances(V, F).distances_from(src)
    exact = np.stack([exact_geodesic(V, F, s) for s in src])
    assert heat.dtype == np.float32 and heat.shape == (4, len(V))
    rel = np.abs(heat - exact).mean() / exact.mean()
    assert rel < 0.02  # per-entry mean relative error; the heat method is ~1% off
    assert abs(heat.mean() - exact.mean()) / exact.mean() < 0.01


def test_rows_are_lazy_and_cached():
    V, F = _bumpy_sphere(2)
    g = GeodesicDistances(V, F)
    assert g.n_cached_rows == 0 and g.n_solves == 0
    a = g.distances_from([3, 5, 3])
    assert g.n_solves == 2 and g.n_cached_rows == 2
    np.testing.assert_array_equal(a[0], a[2])
    g.distances_from([5])
    assert g.n_solves == 2
    d = g.pair_distances(np.array([0, 1, 2]), np.array([3, 3, 9]))
    assert g.n_solves == 3
    np.testing.assert_allclose(d, [a[0, 0], a[0, 1], g.distances_from([9])[0, 2]], rtol=1e-6)


def test_no_cache_keeps_no_rows_and_gives_same_numbers():
    V, F = _bumpy_sphere(2)
    g0 = GeodesicDistances(V, F, cache=False)
    g1 = GeodesicDistances(V, F)
    a, b = np.array([1, 2, 3, 4]), np.array([10, 10, 20, 30])
    np.testing.assert_allclose(g0.pair_distances(a, b), g1.pair_distances(a, b), rtol=1e-6)
    assert g0.n_cached_rows == 0


def test_matrix_is_full_and_consistent_with_rows():
    m = trimesh.creation.icosphere(1)
    g = GeodesicDistances(m.vertices, m.faces)
    row = g.distances_from([4])[0].copy()
    M = g.matrix()
    assert M.shape == (len(m.vertices),) * 2 and M.dtype == np.float32
    np.testing.assert_allclose(M[4], row)
    np.testing.assert_allclose(np.diag(M), 0, atol=1e-6)
    # nearly symmetric (the heat method is not exactly symmetric)
    assert np.abs(M - M.T).mean() / M.mean() < 0.02
    np.testing.assert_allclose(g.pair_distances(np.array([0, 1]), np.array([2, 3])), M[[2, 3], [0, 1]])


def test_exact_method_matches_exact_function():
    V, F = _bumpy_sphere(1)
    g = GeodesicDistances(V, F, method="exact")
    np.testing.assert_allclose(g.distances_from([2])[0], exact_geodesic(V, F, 2), rtol=1e-6)


def test_components_are_labelled_and_cross_distances_filled():
    V, F, n_a = _two_spheres()
    labels = vertex_components(len(V), F)
    assert labels.max() == 1 and (labels[:n_a] == labels[0]).all() and (labels[n_a:] != labels[0]).all()
    g = GeodesicDistances(V, F)
    assert g.n_components == 2
    # diameter ~ pi on the unit sphere (the larger component; a coarse inscribed polyhedron, so a bit less)
    assert 0.95 * np.pi < g.diameter <= np.pi
    row = g.distances_from([0])[0]
    np.testing.assert_allclose(row[n_a:], g.diameter, rtol=1e-6)
    assert row[:n_a].max() < g.diameter * 1.02
    # exact: libigl's 0 on the other component is replaced by inf
    assert np.isinf(exact_geodesic(V, F, 0)[n_a:]).all()
    g_inf = GeodesicDistances(V, F, cross_component=np.inf, method="exact")
    assert np.isinf(g_inf.distances_from([n_a])[0][:n_a]).all()


def test_bad_input_raises():
    m = trimesh.creation.icosphere(1)
    g = GeodesicDistances(m.vertices, m.faces)
    with pytest.raises(InputError):
        g.distances_from([len(m.vertices)])
    with pytest.raises(InputError):
        g.pair_distances(np.array([0, 1]), np.array([0]))
    with pytest.raises(InputError):
        GeodesicDistances(m.vertices, m.faces, method="dijkstra")
    with pytest.raises(InputError):
        GeodesicDistances(m.vertices, np.array([[0, 1, 999]]))


def test_isolated_vertex_is_its_own_component():
    m = trimesh.creation.icosphere(2)
    V = np.vstack([m.vertices, [[5.0, 5.0, 5.0]]])
    iso = len(V) - 1
    for method in ("heat", "exact"):
        g = GeodesicDistances(V, m.faces, method=method)
        assert g.n_components == 2
        row = g.distances_from([0])[0]
        ref = GeodesicDistances(m.vertices, m.faces, method=method).distances_from([0])[0]
        np.testing.assert_allclose(row[:iso], ref, rtol=1e-6)
        assert row[iso] == pytest.approx(g.diameter)
        row_iso = g.distances_from([iso])[0]
        assert row_iso[iso] == 0 and np.allclose(row_iso[:iso], g.diameter)
