"""The corruptions: noise statistics, outliers, clutter, remeshing, density, partiality."""

import igl
import numpy as np
import pytest
import trimesh
from _meshes import dist_to_mesh as _dist_to_mesh
from _meshes import ellipsoid_body

from ifmatch.data import corrupt as C
from ifmatch.errors import InputError


@pytest.fixture(scope="module")
def body():
    return ellipsoid_body()


def test_noise_level_matches_sigma():
    m = trimesh.creation.icosphere(4)
    V, F = m.vertices * 2.0, np.asarray(m.faces)
    _, r = C.unit_radius(V)
    assert r == pytest.approx(2.0 * 1.03, rel=1e-6)
    sigma = 0.01
    v = C.noisy_cloud(V, F, np.random.default_rng(0), n_points=20000, sigma=sigma)
    d = _dist_to_mesh(v.points, V, F)
    # Small noise on a smooth surface: distance = |normal component| ~ half-normal, mean sigma*sqrt(2/pi).
    assert d.mean() == pytest.approx(sigma * r * np.sqrt(2 / np.pi), rel=0.03)
    # Noise is isotropic: the full displacement from the gt vertex is much larger than the normal part.
    assert np.all(d < 6 * sigma * r)
    v0 = C.noisy_cloud(V, F, np.random.default_rng(0), n_points=2000, sigma=0.0)
    assert _dist_to_mesh(v0.points, V, F).max() < 1e-9


def test_outliers_displaced_and_inliers_on_surface(body):
    V, F = body
    _, r = C.unit_radius(V)
    v = C.outliers(V, F, np.random.default_rng(1), n_points=4000, fraction=0.2, outlier_sigma=0.1)
    d = _dist_to_mesh(v.points, V, F)
    out = v.gt == -1
    assert out.sum() == 800
    assert d[~out].max() < 1e-9
    assert d[out].mean() > 0.03 * r
    v2 = C.outliers(V, F, np.random.default_rng(1), n_points=4000, min_offset=0.15)
    assert (v2.gt == -1).sum() == 800
    vn = C.outliers_noise(V, F, np.random.default_rng(1), n_points=4000, noise_sigma=0.01)
    dn = _dist_to_mesh(vn.points, V, F)[vn.gt >= 0]
    assert dn.mean() == pytest.approx(0.01 * r * np.sqrt(2 / np.pi), rel=0.15)


def test_clutter_uniform_in_padded_box(body):
    V, F = body
    _, r = C.unit_radius(V)
    v = C.clutter(V, F, np.random.default_rng(2), fraction=0.25, n_points=4000, padding=0.1)
    junk = v.points[v.gt == -1]
    assert len(junk) == 1000
    assert (v.gt[:2000] == -1).sum() > 300  # mixed in, not appended at the end
    lo, hi = V.min(0) - 0.1 * r, V.max(0) + 0.1 * r
    assert np.all(junk >= lo) and np.all(junk <= hi)
    frac_low = ((junk - lo) / (hi - lo) < 0.5).mean(axis=0)
    assert np.all(np.abs(frac_low - 0.5) < 0.06)
    assert _dist_to_mesh(v.points[v.gt >= 0], V, F).max() < 1e-9


@pytest.mark.parametrize("method", ["isotropic", "decimate"])
def test_remeshed_new_connectivity_gt_nearby(body, method):
    V, F = body
    v = C.remeshed(V, F, np.random.default_rng(0), target_vertices=300, method=method)
    assert v.faces is not None and len(v.faces) != len(F)
    assert 150 < len(v.points) < 600
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    max_edge = np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1).max()
    assert np.linalg.norm(v.points - V[v.gt], axis=1).max() <= max_edge
    assert _dist_to_mesh(v.points, V, F).max() < 1e-6  # re-projected onto the clean surface
    assert abs(np.corrcoef(np.arange(len(v.gt)), v.gt)[0, 1]) < 0.2  # vertex order unrelated to the clean one
    # gt is the nearest corner of the clean triangle each vertex lies on (brute-force oracle on a subset)
    _, fid, _ = igl.point_mesh_squared_distance(v.points, V, F)
    # (a vertex lying on a shared edge may have been assigned the neighbouring triangle: skip those)
    bary = igl.barycentric_coordinates(v.points, *(np.ascontiguousarray(V[F[fid]][:, k]) for k in range(3)))
    interior = np.flatnonzero(bary.min(axis=1) > 1e-7)
    assert len(interior) > 0.5 * len(v.points)
    for i in interior:
        corners = F[fid[i]]
        assert v.gt[i] == corners[np.argmin(np.linalg.norm(V[corners] - v.points[i], axis=1))]


def test_remeshed_jitter_makes_irregular(body):
    V, F = body

    def edge_cv(var):
        G = var.faces
        e = np.concatenate([G[:, [0, 1]], G[:, [1, 2]], G[:, [2, 0]]])
        L = np.linalg.norm(var.points[e[:, 0]] - var.points[e[:, 1]], axis=1)
        return L.std() / L.mean()

    smooth = C.remeshed(V, F, np.random.default_rng(0), target_vertices=300, jitter=0.0)
    rough = C.remeshed(V, F, np.random.default_rng(0), target_vertices=300, jitter=0.4)
    assert edge_cv(rough) > edge_cv(smooth)


def test_density_profile_on_plane():
    n = 41
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    v = C.density(V, F, np.random.default_rng(0), n_points=20000, ratio=10.0, direction=(1, 0, 0))
    t = v.points[:, 0]
    first, last = (t < 0.1).sum(), (t > 0.9).sum()
    assert last / first == pytest.approx(10.0**0.9, rel=0.2)
    assert v.params["direction"] == [1.0, 0.0, 0.0]
    with pytest.raises(InputError):
        C.density(V, F, np.random.default_rng(0), ratio=0.5)


@pytest.mark.parametrize("kw", [{"method": "plane"}, {"method": "ball", "n_regions": 2}])
def test_missing_parts_fraction_and_mesh(body, kw):
    V, F = body
    for frac in (0.1, 0.3):
        v = C.missing_parts(V, F, np.random.default_rng(4), fraction=frac, **kw)
        kept_area = C._face_areas(v.points, v.faces).sum()
        removed = 1 - kept_area / C._face_areas(V, F).sum()
        assert removed == pytest.approx(frac, abs=0.02)
        assert v.params["removed_area_fraction"] == pytest.approx(removed, abs=1e-9)
        assert np.array_equal(v.points, V[v.gt]) and len(np.unique(v.gt)) == len(v.gt)
        assert len(v.points) < len(V)
        assert not np.all(np.diff(v.gt) > 0)  # shuffled: file order does not reveal the correspondence
        # the faces are the clean faces that survived, re-indexed
        clean = {tuple(sorted(f)) for f in F.tolist()}
        assert all(tuple(sorted(f)) in clean for f in v.gt[v.faces].tolist())
    ordered = C.missing_parts(V, F, np.random.default_rng(4), shuffle=False, **kw)
    assert np.all(np.diff(ordered.gt) > 0)


def test_missing_parts_plane_removes_far_side(body):
    V, F = body
    v = C.missing_parts(V, F, np.random.default_rng(0), fraction=0.2, direction=(0, 1, 0))
    assert v.points[:, 1].max() < V[:, 1].max() - 0.1  # the top is gone
    assert np.isclose(v.points[:, 1].min(), V[:, 1].min())  # the bottom stays
