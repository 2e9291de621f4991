"""sdf.py against analytic oracles: the unit sphere and an ellipsoid (exact distance by a 1-D root find)."""

import numpy as np
import pytest
import trimesh

from ifmatch.errors import InputError
from ifmatch.data.sdf import (
    is_consistently_oriented,
    is_watertight,
    orient_outward,
    resolve_method,
    signed_distance,
    signed_volume,
)

AXES = np.array([1.0, 0.6, 0.4])


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=5, radius=1.0)
    v, f = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    v /= np.linalg.norm(v, axis=1, keepdims=True)  # vertices exactly on the sphere
    # The polyhedron lies between the sphere of radius r_min (closest face plane) and the unit sphere,
    # so |d_mesh - d_sphere| <= 1 - r_min for every query point outside that shell.
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    r_min = np.abs(np.einsum("ij,ij->i", n, v[f[:, 0]])).min()
    return v, f, 1.0 - r_min


def _query(rng, n, lo=-1.6, hi=1.6):
    return rng.uniform(lo, hi, size=(n, 3))


def ellipsoid_sdf(p: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """Exact signed distance to the ellipsoid sum (x_i / a_i)^2 = 1 (a_0 > a_1 > a_2), by bisection.

    Closest point x_i = a_i^2 p_i / (t + a_i^2), where t is the unique root of
    g(t) = sum (a_i p_i / (t + a_i^2))^2 - 1 on (-a_min^2, inf) (g decreases there).
    """
    q = np.abs(p)
    a2 = axes**2
    lo = np.full(len(q), -a2.min() + 1e-15)
    hi = np.full(len(q), 1.0)
    g = lambda t: ((axes * q / (t[:, None] + a2)) ** 2).sum(1) - 1.0  # noqa: E731
    while np.any(g(hi) > 0):
        hi = np.where(g(hi) > 0, hi * 2, hi)
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        pos = g(mid) > 0
        lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
    t = 0.5 * (lo + hi)
    x = a2 * q / (t[:, None] + a2)
    d = np.linalg.norm(q - x, axis=1)
    inside = ((p / axes) ** 2).sum(1) < 1
    return np.where(inside, -d, d)


def test_ellipsoid_oracle():
    p = np.array([[2.0, 0.0, 0.0], [0.0, 0.0, 0.9], [0.0, 0.0, 0.2]])
    np.testing.assert_allclose(ellipsoid_sdf(p, AXES), [1.0, 0.5, -0.2], atol=1e-9)
    # brute force: nearest of a dense parametric sampling of the surface
    rng = np.random.default_rng(5)
    u, w = np.meshgrid(np.linspace(0, np.pi, 800), np.linspace(0, 2 * np.pi, 1600), indexing="ij")
    surf = np.stack([np.sin(u) * np.cos(w), np.sin(u) * np.sin(w), np.cos(u)], -1).reshape(-1, 3) * AXES
    q = rng.uniform(-1.2, 1.2, size=(20, 3))
    brute = np.array([np.linalg.norm(surf - x, axis=1).min() for x in q])
    np.testing.assert_allclose(np.abs(ellipsoid_sdf(q, AXES)), brute, atol=3e-3)


@pytest.mark.parametrize("method", ["exact", "winding", "auto"])
def test_sphere_matches_analytic(sphere, method):
    v, f, tol = sphere
    rng = np.random.default_rng(0)
    p = _query(rng, 4000)
    r = np.linalg.norm(p, axis=1)
    p = p[np.abs(r - 1) > 2 * tol]
    s = signed_distance(p, v, f, method=method)
    assert s.shape == (len(p),) and s.dtype == np.float64
    np.testing.assert_allclose(s, np.linalg.norm(p, axis=1) - 1.0, atol=tol + 1e-9)
    assert tol < 1e-3  # the discretisation bound is itself small at subdivision 5


def test_sphere_near_surface_tolerance(sphere):
    v, f, tol = sphere
    rng = np.random.default_rng(1)
    d = rng.normal(size=(3000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    rad = rng.uniform(0.9, 1.1, size=3000)
    p = d * rad[:, None]
    s = signed_distance(p, v, f, method="exact")
    np.testing.assert_allclose(s, rad - 1.0, atol=tol + 1e-9)


@pytest.mark.parametrize("method", ["exact", "winding"])
def test_ellipsoid_matches_analytic(sphere, method):
    v, f, tol = sphere
    ve = v * AXES
    rng = np.random.default_rng(2)
    p = _query(rng, 4000, -1.3, 1.3)
    ref = ellipsoid_sdf(p, AXES)
    # Scaling the sphere polyhedron by the axes keeps its vertices on the ellipsoid; its faces sag by at
    # most a_max * (1 - r_min) along the radial direction.
    etol = AXES.max() * tol
    keep = np.abs(ref) > 2 * etol
    s = signed_distance(p[keep], ve, f, method=method)
    np.testing.assert_allclose(s, ref[keep], atol=etol + 1e-9)
    assert (s < 0).sum() > 100 and (s > 0).sum() > 100


def test_known_points_sign(sphere):
    v, f, _ = sphere
    inside = np.array([[0, 0, 0], [0.5, 0, 0], [0, -0.9, 0], [0.3, 0.3, 0.3]], dtype=float)
    outside = np.array([[2, 0, 0], [0, 0, -1.2], [0.8, 0.8, 0.8], [5, 5, 5]], dtype=float)
    for method in ("exact", "winding"):
        assert np.all(signed_distance(inside, v, f, method=method) < 0), method
        assert np.all(signed_distance(outside, v, f, method=method) > 0), method
    assert signed_distance(inside[:1], v, f)[0] == pytest.approx(-1.0, abs=1e-3)


def test_watertight_and_auto(sphere):
    v, f, _ = sphere
    assert is_watertight(v, f)
    assert is_consistently_oriented(v, f)
    assert resolve_method(v, f) == "exact"
    assert signed_volume(v, f) == pytest.approx(4 / 3 * np.pi, rel=2e-3)


def test_hole_goes_through_winding(sphere):
    v, f, tol = sphere
    centroids = v[f].mean(axis=1)
    cut = f[centroids[:, 2] < 0.97]  # remove a cap around +Z (a hole of radius ~0.24)
    assert not is_watertight(v, cut)
    assert resolve_method(v, cut, "auto") == "winding"
    rng = np.random.default_rng(3)
    p = _query(rng, 3000)
    r = np.linalg.norm(p, axis=1)
    # away from the hole (which is near +Z) and away from the surface
    p = p[(np.abs(r - 1) > 0.05) & (p[:, 2] < 0.6)]
    s = signed_distance(p, v, cut, method="auto")
    assert np.array_equal(s < 0, np.linalg.norm(p, axis=1) < 1)
    # the unsigned part is still the exact distance to the remaining faces where the radial projection
    # of p (its nearest sphere point) is far from the hole
    far = p[:, 2] / np.linalg.norm(p, axis=1) < 0.8
    np.testing.assert_allclose(np.abs(s[far]), np.abs(np.linalg.norm(p[far], axis=1) - 1), atol=tol + 1e-9)


def test_inside_out_mesh_fixed(sphere):
    v, f, _ = sphere
    inv = f[:, ::-1].copy()
    assert signed_volume(v, inv) < 0
    fixed, changed = orient_outward(v, inv)
    assert changed and signed_volume(v, fixed) > 0
    p = np.array([[0.0, 0.0, 0.0], [0.0, 1.5, 0.0]])
    for method in ("auto", "exact", "winding"):
        s = signed_distance(p, v, inv, method=method)
        assert s[0] < 0 < s[1], method
    # without the orientation fix the sign flips: the fix is what makes the test above pass
    assert signed_distance(p, v, inv, method="exact", orient=False)[0] > 0


def test_inconsistent_orientation_fixed(sphere):
    v, f, tol = sphere
    rng = np.random.default_rng(4)
    bad = f.copy()
    flip = rng.random(len(f)) < 0.3
    bad[flip] = bad[flip][:, ::-1]
    assert is_watertight(v, bad) and not is_consistently_oriented(v, bad)
    fixed, changed = orient_outward(v, bad)
    assert changed and is_consistently_oriented(v, fixed) and signed_volume(v, fixed) > 0
    p = _query(rng, 1000)
    p = p[np.abs(np.linalg.norm(p, axis=1) - 1) > 2 * tol]
    np.testing.assert_allclose(signed_distance(p, v, bad), np.linalg.norm(p, axis=1) - 1, atol=tol + 1e-9)


def test_two_components_one_inverted():
    a = trimesh.creation.icosphere(subdivisions=3)
    v1 = np.asarray(a.vertices)
    f1 = np.asarray(a.faces)
    v = np.vstack([v1, v1 + [3.0, 0, 0]])
    f = np.vstack([f1, (f1 + len(v1))[:, ::-1]])  # second sphere inside out: winding inconsistent overall
    s = signed_distance(np.array([[0.0, 0, 0], [3.0, 0, 0], [1.5, 0, 0]]), v, f)
    assert s[0] < 0 and s[1] < 0 and s[2] > 0


def test_bad_input():
    v = np.eye(3)
    f = np.array([[0, 1, 2]])
    with pytest.raises(InputError):
        signed_distance(np.zeros((2, 2)), v, f)
    with pytest.raises(InputError):
        signed_distance(np.zeros((2, 3)), v, np.array([[0, 1, 3]]))
    with pytest.raises(InputError):
        signed_distance(np.zeros((2, 3)), v * np.nan, f)
    with pytest.raises(InputError):
        signed_distance(np.zeros((2, 3)), v, f, method="scan")
    with pytest.raises(InputError):
        signed_distance(np.full((1, 3), np.inf), v, f)
    assert signed_distance(np.zeros((0, 3)), v, f).shape == (0,)


def test_hollow_shell_inner_kept():
    a = trimesh.creation.icosphere(subdivisions=3)
    v1 = np.asarray(a.vertices)
    f1 = np.asarray(a.faces)
    v = np.vstack([v1, 0.5 * v1])
    f = np.vstack([f1, (f1 + len(v1))[:, ::-1]])  # a hollow ball: inner shell faces inwards, correctly
    fixed, changed = orient_outward(v, f)
    assert not changed
    s = signed_distance(np.array([[0.0, 0, 0], [0.75, 0, 0], [1.5, 0, 0]]), v, f)
    assert s[0] > 0 and s[1] < 0 and s[2] > 0


def test_coherent_order_is_a_permutation_and_result_order_independent(sphere):
    from ifmatch.data.sdf import coherent_order

    v, f, _ = sphere
    rng = np.random.default_rng(7)
    p = rng.uniform(-1.3, 1.3, size=(6000, 3))  # above the reordering threshold
    o = coherent_order(p)
    assert np.array_equal(np.sort(o), np.arange(len(p)))
    assert np.array_equal(coherent_order(np.zeros((5, 3))), np.arange(5))
    for method in ("exact", "winding"):
        s = signed_distance(p, v, f, method=method)
        # per-point values must not depend on the internal reordering: compare with an unordered batch
        # (1500 points are below the threshold, so they are queried in the given order)
        np.testing.assert_array_equal(s[:1500], signed_distance(p[:1500], v, f, method=method))
