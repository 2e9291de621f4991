"""Metrics: Princeton geodesic error against exact geodesics and an analytic case, point-cloud composition,
exclusions, accuracy curves, keypoint error; statistics over pairs against hand-computed cases."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from ifmatch.errors import InputError
from ifmatch.eval.geodesics import GeodesicDistances, surface_area
from ifmatch.eval.metrics import (
    GeodesicErrorResult,
    accuracy_curve,
    cloud_to_mesh_vertices,
    evaluate_pair,
    geodesic_error,
    bootstrap_mean_ci,
    keypoint_error,
    mean_error_x100,
    median_over_pairs,
    paired_difference,
    share_above,
    share_below,
)


def _bumpy_sphere(subdiv):
    m = trimesh.creation.icosphere(subdiv)
    v = m.vertices
    r = 1.0 + 0.15 * np.sin(3 * v[:, 0]) * np.cos(2 * v[:, 1]) + 0.1 * v[:, 2] ** 2
    return v * r[:, None], np.asarray(m.faces)


@pytest.fixture(scope="module")
def bumpy():
    V, F = _bumpy_sphere(3)
    return V, F, GeodesicDistances(V, F)


def test_identity_scores_zero(bumpy):
    V, F, g = bumpy
    idx = np.arange(len(V))
    res = geodesic_error(idx, idx, g)
    assert res.valid.all() and res.n_no_gt == 0 and res.n_no_pred == 0
    assert np.abs(res.errors).max() < 1e-6 and res.mean_x100 < 1e-4


def test_heat_error_agrees_with_exact_within_one_percent():
    # 2562 vertices: the heat method's slight underestimate is -0.6% here (-1.0% at 642 vertices)
    V, F = _bumpy_sphere(4)
    g = GeodesicDistances(V, F)
    rng = np.random.default_rng(1)
    gt = rng.choice(len(V), 8, replace=False)[rng.integers(0, 8, 400)]  # 400 pairs, 8 exact solves
    pred = rng.integers(0, len(V), 400)
    heat = geodesic_error(pred, gt, g)
    exact = geodesic_error(pred, gt, GeodesicDistances(V, F, method="exact"))
    assert exact.mean_x100 > 20  # a random map: far from zero
    assert abs(heat.mean_x100 - exact.mean_x100) / exact.mean_x100 < 0.01


def test_antipodal_map_on_sphere_scores_the_known_error():
    r = 2.0
    m = trimesh.creation.icosphere(3, radius=r)
    V = np.asarray(m.vertices)
    _, antipode = cKDTree(V).query(-V)
    assert np.allclose(V[antipode], -V)
    g = GeodesicDistances(V, m.faces)
    res = geodesic_error(antipode, np.arange(len(V)), g, 4 * np.pi * r**2)
    # d = pi r, normalised by sqrt(4 pi r^2): sqrt(pi) / 2 = 0.886, whatever r
    assert res.errors.mean() == pytest.approx(np.sqrt(np.pi) / 2, rel=0.02)
    # with the mesh's own area (the default) the polyhedral values agree as closely
    assert geodesic_error(antipode, np.arange(len(V)), g).errors.mean() == pytest.approx(np.sqrt(np.pi) / 2, rel=0.02)


def test_minus_one_entries_are_excluded_and_counted(bumpy):
    V, F, g = bumpy
    gt = np.arange(10)
    pred = np.arange(10)
    pred[[0, 5]] = 200  # wrong
    gt[[1, 2]] = -1  # clutter in the source
    pred[[3]] = -1  # the method flags an outlier
    pred[[2]] = -1  # both: counted once, as no gt
    res = geodesic_error(pred, gt, g)
    assert res.n_no_gt == 2 and res.n_no_pred == 1
    np.testing.assert_array_equal(res.valid, [1, 0, 0, 0, 1, 1, 1, 1, 1, 1])
    assert len(res.errors) == 7
    assert (res.errors[[0, 2]] > 0).all() and np.allclose(res.errors[[1, 3, 4, 5, 6]], 0, atol=1e-6)
    pp = res.per_point()
    assert np.isnan(pp[[1, 2, 3]]).all() and pp[0] == res.errors[0]


def test_cloud_to_mesh_vertices_is_nearest_vertex(bumpy):
    V, F, _ = bumpy
    rng = np.random.default_rng(2)
    idx = rng.integers(0, len(V), 50)
    P = V[idx] + 1e-4 * rng.standard_normal((50, 3))
    np.testing.assert_array_equal(cloud_to_mesh_vertices(P, V), idx)


def _noisy_cloud(V, rng, n_keep, n_clutter, noise=3e-3):
    """A cloud variant: a random subset of vertices with noise, plus clutter; gt = source vertex or -1."""
    keep = rng.choice(len(V), n_keep, replace=False)
    pts = V[keep] + noise * rng.standard_normal((n_keep, 3))
    clutter = rng.uniform(-1.5, 1.5, (n_clutter, 3))
    P = np.vstack([pts, clutter])
    gt = np.r_[keep, -np.ones(n_clutter, dtype=np.int64)]
    perm = rng.permutation(len(P))
    return P[perm], gt[perm]


def test_evaluate_pair_cloud_to_cloud_composition(bumpy):
    V, F, g = bumpy
    rng = np.random.default_rng(3)
    Ps, gs = _noisy_cloud(V, rng, 400, 40)
    Pt, gtt = _noisy_cloud(V, rng, 500, 50)
    # A perfect map: each source point to the target point carrying the vertex geodesically closest to its gt
    # vertex among those the target kept. Clutter source points map anywhere (they are excluded).
    tgt_vertex_to_point = {v: i for i, v in enumerate(gtt) if v >= 0}
    kept = np.array(sorted(tgt_vertex_to_point))
    pred = np.zeros(len(Ps), dtype=np.int64)
    best_dist = np.zeros(len(Ps))
    for i, v in enumerate(gs):
        if v < 0:
            continue
        row = g.distances_from([v])[0][kept]
        pred[i] = tgt_vertex_to_point[kept[np.argmin(row)]]
        best_dist[i] = row.min()
    res = evaluate_pair(pred, gs, gtt, V, F, g, tgt_points=Pt)
    assert res.n_no_gt == 40 and res.valid.sum() == 400 and res.n_pred_on_clutter == 0
    np.testing.assert_allclose(res.errors, best_dist[gs >= 0] / np.sqrt(g.area), atol=1e-6)

    # Sending one point to a clutter point is charged through the clutter point's nearest vertex.
    i = int(np.flatnonzero(gs >= 0)[0])
    j = int(np.flatnonzero(gtt < 0)[0])
    pred2 = pred.copy()
    pred2[i] = j
    res2 = evaluate_pair(pred2, gs, gtt, V, F, g, tgt_points=Pt)
    assert res2.n_pred_on_clutter == 1
    nv = cloud_to_mesh_vertices(Pt[[j]], V)[0]
    expect = g.pair_distances(np.array([nv]), np.array([gs[i]]))[0] / np.sqrt(g.area)
    assert res2.errors[0] == pytest.approx(expect, rel=1e-6)
    with pytest.raises(InputError):
        evaluate_pair(pred2, gs, gtt, V, F, g)  # cannot charge the clutter hit without coordinates

    # Target gt unknown: the nearest vertex of the clean mesh is used instead (noise is small, so the
    # composed errors stay close to the gt-based ones).
    res3 = evaluate_pair(pred, gs, None, V, F, g, tgt_points=Pt)
    assert res3.mean_x100 == pytest.approx(res.mean_x100, abs=0.5)


def test_evaluate_pair_mesh_to_mesh_and_partial_source(bumpy):
    V, F, g = bumpy
    n = len(V)
    # mesh to mesh, shared topology: identity is perfect; src gt None means the source is the clean mesh
    assert evaluate_pair(np.arange(n), None, None, V, F, g).mean_x100 < 1e-4
    # partial source: 100 vertices present, their gt = the vertex they came from
    rng = np.random.default_rng(4)
    present = rng.choice(n, 100, replace=False)
    res = evaluate_pair(present.copy(), present, None, V, F, g)
    assert len(res.errors) == 100 and res.mean_x100 < 1e-4
    # an explicit clean ground-truth map between meshes (here a relabelling) is applied to the source gt
    perm = rng.permutation(n)
    res = evaluate_pair(perm[present], present, None, V, F, g, gt_clean_src_to_tgt=perm)
    assert res.mean_x100 < 1e-4


def test_accuracy_curve_monotone_and_reaches_one():
    rng = np.random.default_rng(5)
    e = rng.exponential(0.05, 1000)
    t, frac = accuracy_curve(e)
    assert t[0] == 0 and t[-1] == pytest.approx(0.25) and len(t) == 101
    assert (np.diff(frac) >= 0).all() and 0 <= frac[0] and frac[-1] <= 1
    t2, frac2 = accuracy_curve(e, np.linspace(0, e.max(), 11))
    assert frac2[-1] == 1.0
    # exact fractions on a hand example
    _, f = accuracy_curve(np.array([0.0, 0.1, 0.2, 0.3]), np.array([0.0, 0.1, 0.25, 1.0]))
    np.testing.assert_allclose(f, [0.25, 0.5, 0.75, 1.0])
    assert mean_error_x100(np.array([0.01, 0.03])) == pytest.approx(2.0)
    res = GeodesicErrorResult(np.array([0.02]), np.array([True]), 0, 0)
    assert mean_error_x100(res) == pytest.approx(2.0)
    with pytest.raises(InputError):
        mean_error_x100(np.array([0.1, np.nan]))


@pytest.fixture(scope="module")
def body_like_cloud():
    rng = np.random.default_rng(6)
    P = rng.uniform(-1, 1, (3000, 3)) * [0.3, 1.0, 0.2]
    kps = np.array([[0, 0.8, 0], [0, -0.8, 0], [0.2, 0, 0], [-0.2, 0, 0], [0, 0.2, 0.1]], dtype=float)
    return P, kps


def test_keypoint_error_zero_for_identity(body_like_cloud):
    P, kps = body_like_cloud
    idx = np.arange(len(P))
    for reduce in ("mean", "vote"):
        err = keypoint_error(P, kps, idx, P, kps, k=32, reduce=reduce)
        assert err.shape == (5,) and np.allclose(err, 0)
    # the target may be a moved copy, distances are in the target's units
    err = keypoint_error(P, kps, idx, 2 * P + 1, 2 * kps + 1)
    assert np.allclose(err, 0)


def test_keypoint_error_of_a_reflection(body_like_cloud):
    P, kps = body_like_cloud
    # map every source point to the target point nearest to its mirror image in y: keypoint 0 (top) lands on
    # keypoint 1 (bottom), 1.6 apart; the side keypoints 2, 3 are symmetric in y and stay right.
    _, mirror = cKDTree(P).query(P * [1, -1, 1])
    err = keypoint_error(P, kps, mirror, P, kps)
    assert err[0] == pytest.approx(1.6) and err[1] == pytest.approx(1.6)
    assert err[2] == pytest.approx(0) and err[3] == pytest.approx(0)
    # missing (NaN) target keypoints give NaN and are not used by G
    kt = kps.copy()
    kt[4] = np.nan
    err = keypoint_error(P, kps, np.arange(len(P)), P, kt)
    assert np.isnan(err[4]) and np.allclose(err[:4], 0)


# ------------------------------------------------------------------ statistics over pairs
def test_median_and_shares_by_hand():
    assert median_over_pairs([1.0, 3.0, 2.0, 10.0]) == 2.5
    assert share_below([1.0, 5.0, 4.9, 6.0], 5) == 0.5  # 5 itself is not under 5
    assert share_above([15.0, 15.1, 3.0], 15) == pytest.approx(1 / 3)  # nor is 15 over 15
    assert np.isnan(share_below([], 5)) and np.isnan(median_over_pairs([]))
    with pytest.raises(InputError):
        share_above([1.0, np.nan], 15)


def test_bootstrap_interval_by_hand():
    # constant values: every resample has the same mean
    assert bootstrap_mean_ci([3.0, 3.0, 3.0]) == (3.0, 3.0)
    # two values {0, 1}: resample means are 0, 1/2, 1 with probabilities 1/4, 1/2, 1/4, so the 2.5% and 97.5%
    # quantiles are 0 and 1
    assert bootstrap_mean_ci([0.0, 1.0]) == (0.0, 1.0)
    # {0, 0, 3}: means 0, 1, 2, 3 with probabilities 8/27, 12/27, 6/27, 1/27. 95%: 3 has 1/27 > 2.5% -> (0, 3);
    # 90%: 3 has 1/27 < 5% while 2 or more has 7/27 -> the 95% quantile is 2
    assert bootstrap_mean_ci([0.0, 0.0, 3.0]) == (0.0, 3.0)
    assert bootstrap_mean_ci([0.0, 0.0, 3.0], level=0.9) == (0.0, 2.0)
    assert bootstrap_mean_ci([7.0]) == (7.0, 7.0)
    assert all(np.isnan(bootstrap_mean_ci([])))
    with pytest.raises(InputError):
        bootstrap_mean_ci([1.0], level=1.0)


def test_bootstrap_interval_matches_the_normal_approximation_and_is_seeded():
    x = np.random.default_rng(5).normal(10.0, 2.0, size=400)
    lo, hi = bootstrap_mean_ci(x, n_boot=20_000, seed=1)
    half = 1.96 * x.std() / np.sqrt(len(x))  # the textbook interval for a mean of 400 normal values
    assert lo < x.mean() < hi
    assert (hi - lo) / 2 == pytest.approx(half, rel=0.06)
    assert (lo + hi) / 2 == pytest.approx(x.mean(), abs=0.1 * half)
    assert bootstrap_mean_ci(x, n_boot=2000, seed=3) == bootstrap_mean_ci(x, n_boot=2000, seed=3)
    assert bootstrap_mean_ci(x, n_boot=2000, seed=3) != bootstrap_mean_ci(x, n_boot=2000, seed=4)


def test_paired_difference_by_hand_and_pairs_resampled_together():
    assert paired_difference([1.0, 2.0], [0.0, 0.0]) == (1.5, 1.0, 2.0)  # d = {1, 2}: as the {0, 1} case + 1
    b = np.array([2.0, 30.0, 5.0, 12.0, 40.0])
    assert paired_difference(b - 0.5, b) == (-0.5, -0.5, -0.5)  # a constant gap: no uncertainty at all
    # between-pair spread is large, the gap per pair small: the paired interval is narrow where resampling
    # each method's pairs on its own would give a wide one
    rng = np.random.default_rng(0)
    base = rng.uniform(2, 40, size=60)
    a = base + rng.normal(-1.0, 0.2, size=60)
    d, lo, hi = paired_difference(a, base)
    assert lo < d < hi < 0
    lo_a, hi_a = bootstrap_mean_ci(a)
    assert hi - lo < 0.05 * (hi_a - lo_a)
    with pytest.raises(InputError, match="same length"):
        paired_difference([1.0], [1.0, 2.0])
