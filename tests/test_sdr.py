"""Tests of ifmatch.sdr against oracles: hand-computed interpolants, an analytic sphere SDF, finite differences."""

import logging
import math

import numpy as np
import pytest
import torch

from ifmatch.errors import InputError
from ifmatch.sdr import (
    DEFAULT_EPS0,
    KnnIndex,
    clamp_sdf,
    interpolated_sdf,
    knn_indices,
    rbf_interpolate,
    rbf_kernel,
    sdr_loss,
)

KINDS = [("multiquadric", DEFAULT_EPS0), ("multiquadric", 1e-4), ("linear", 0.0)]


def sphere_samples(n, rng, radius=0.5):
    """DeepSDF-style near-surface samples of a sphere: surface points + two-scale Gaussian offsets."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    half = n // 2
    off = np.concatenate([rng.normal(size=(half, 3)) * math.sqrt(0.005),
                          rng.normal(size=(n - half, 3)) * math.sqrt(0.0005)])
    x = radius * d + off
    return x, np.linalg.norm(x, axis=1) - radius


def test_rbf_kernel_values():
    r2 = torch.tensor([0.0, 1.0, 4.0])
    assert torch.allclose(rbf_kernel(r2, "multiquadric", 0.25), torch.tensor([0.5, math.sqrt(1.25), math.sqrt(4.25)]))
    assert torch.allclose(rbf_kernel(r2, "linear"), torch.tensor([0.0, 1.0, 2.0]), atol=1e-10)
    with pytest.raises(InputError):
        rbf_kernel(r2, "gaussian")
    with pytest.raises(InputError):
        rbf_kernel(r2, "multiquadric", 0.0)


def test_clamp_and_sdr_loss_hand_values():
    x = torch.tensor([[-0.3, -0.05, 0.0, 0.2]], requires_grad=True)
    assert torch.allclose(clamp_sdf(x, 0.1), torch.tensor([[-0.1, -0.05, 0.0, 0.1]]))
    t = torch.tensor([[-0.2, 0.0, 0.05, 0.05]])
    # |(-0.1) - (-0.1)|, |0 - (-0.05)|, |0.05 - 0|, |0.05 - 0.1|  -> mean (0 + .05 + .05 + .05) / 4
    loss = sdr_loss(t, x, eta=0.1)
    assert loss.item() == pytest.approx(0.0375, abs=1e-7)
    loss.backward()
    # Clamped entries (beyond eta) receive no gradient.
    assert x.grad[0, 0] == 0 and x.grad[0, 3] == 0 and x.grad[0, 1] != 0
    with pytest.raises(InputError):
        sdr_loss(t, x[:, :3], 0.1)


def test_two_point_interpolation_by_hand():
    # Centres at 0 and 1 on the x axis, values a and b.
    a, b, q = 0.3, -0.7, 0.25
    centres = torch.tensor([[[[0.0, 0, 0], [1.0, 0, 0]]]], dtype=torch.float64)
    values = torch.tensor([[[a, b]]], dtype=torch.float64)
    query = torch.tensor([[[q, 0, 0]]], dtype=torch.float64)
    # Linear kernel: Phi = [[0, 1], [1, 0]] -> w = (b, a), sigma = q b + (1 - q) a (linear interpolation).
    s, info = rbf_interpolate(query, centres, values, kind="linear")
    assert s.item() == pytest.approx(q * b + (1 - q) * a, abs=1e-12)
    assert info["n_ill_conditioned"] == 0
    # Multiquadric: Phi = [[p, r], [r, p]], p = sqrt(e), r = sqrt(e + 1); inverse = [[p, -r], [-r, p]] / (p^2 - r^2).
    e = 0.5
    p, r = math.sqrt(e), math.sqrt(e + 1)
    w0 = (p * a - r * b) / (p * p - r * r)
    w1 = (-r * a + p * b) / (p * p - r * r)
    expect = w0 * math.sqrt(e + q * q) + w1 * math.sqrt(e + (1 - q) ** 2)
    s, _ = rbf_interpolate(query, centres, values, kind="multiquadric", eps0=e)
    assert s.item() == pytest.approx(expect, abs=1e-12)


def test_three_point_interpolation_in_3d_matches_direct_formula():
    c = np.array([[0.1, 0.0, 0.2], [0.0, 0.3, -0.1], [-0.2, 0.1, 0.0]])
    v = np.array([0.05, -0.02, 0.01])
    q = np.array([0.03, 0.04, 0.05])
    e = 0.01
    phi = np.sqrt(e + ((c[:, None] - c[None]) ** 2).sum(-1))
    w = np.linalg.solve(phi, v)
    expect = float(np.sqrt(e + ((q - c) ** 2).sum(-1)) @ w)
    s, _ = rbf_interpolate(torch.tensor(q)[None, None], torch.tensor(c)[None, None], torch.tensor(v)[None, None],
                           kind="multiquadric", eps0=e)
    assert s.item() == pytest.approx(expect, abs=1e-12)


@pytest.mark.parametrize("kind,eps0", KINDS)
def test_interpolant_is_exact_at_its_centres(kind, eps0):
    g = torch.Generator().manual_seed(0)
    B, N, K = 2, 5, 8
    centres = torch.rand(B, N, K, 3, generator=g, dtype=torch.float64) * 0.05
    values = torch.randn(B, N, K, generator=g, dtype=torch.float64) * 0.01
    for j in (0, 3, 7):
        s, info = rbf_interpolate(centres[:, :, j].clone(), centres, values, kind=kind, eps0=eps0)
        assert info["n_ill_conditioned"] == 0
        assert torch.allclose(s, values[:, :, j], atol=1e-9)


def test_float32_inputs_are_solved_in_float64_and_returned_in_float32():
    g = torch.Generator().manual_seed(1)
    centres = torch.rand(1, 4, 8, 3, generator=g) * 0.02
    values = torch.randn(1, 4, 8, generator=g) * 0.01
    s, info = rbf_interpolate(centres[:, :, 2].clone(), centres, values)  # cond ~1e7: hard in float32
    assert s.dtype == torch.float32
    assert torch.allclose(s, values[:, :, 2], atol=1e-6)


def test_sphere_sdf_is_interpolated_accurately_between_samples():
    # Density of ~400k near-surface samples on a unit-sphere-normalised body (area ~2.4): 490k on a radius-0.5
    # sphere. Queries are fresh samples, i.e. between centres.
    rng = np.random.default_rng(0)
    P, S = sphere_samples(490_000, rng)
    Q, SQ = sphere_samples(3000, rng)
    keep = np.abs(SQ) < 0.1
    Q, SQ = Q[keep], SQ[keep]
    pts = torch.tensor(P, dtype=torch.float32)[None]
    sdf = torch.tensor(S, dtype=torch.float32)[None]
    q = torch.tensor(Q, dtype=torch.float32)[None]
    knn = KnnIndex(pts)
    errs = {}
    for kind, eps0 in [("multiquadric", DEFAULT_EPS0), ("linear", 0.0)]:
        s, info = interpolated_sdf(q, pts, sdf, kind=kind, eps0=eps0, knn=knn)
        assert info["n_ill_conditioned"] == 0
        errs[kind] = float((s[0].double() - torch.tensor(SQ)).abs().mean())
    nearest = knn.query(q, k=1)[0, :, 0].numpy()
    err_nn = float(np.abs(S[nearest] - SQ).mean())
    # Measured: multiquadric 3.7e-5, linear 3.0e-3, nearest sample's value 2.9e-3.
    assert errs["multiquadric"] < 2e-4
    assert errs["linear"] < 1e-2
    assert errs["multiquadric"] < 0.1 * err_nn


def test_sdr_is_zero_for_identity_deformation_on_own_samples():
    rng = np.random.default_rng(1)
    P, S = sphere_samples(20_000, rng)
    pts = torch.tensor(P, dtype=torch.float32)[None].repeat(2, 1, 1)
    sdf = torch.tensor(S, dtype=torch.float32)[None].repeat(2, 1)
    sel = torch.tensor(rng.choice(len(P), 500, replace=False))
    template = pts[:, sel].clone().requires_grad_()
    for kind, eps0 in KINDS:
        s, info = interpolated_sdf(template, pts, sdf, kind=kind, eps0=eps0)
        loss = sdr_loss(sdf[:, sel], s, eta=0.1)
        assert loss.item() < 1e-6
        assert info["n_ill_conditioned"] == 0


def test_gradient_wrt_query_matches_finite_differences():
    g = torch.Generator().manual_seed(2)
    B, N, K = 1, 6, 8
    centres = torch.rand(B, N, K, 3, generator=g, dtype=torch.float64) * 0.03
    values = torch.randn(B, N, K, generator=g, dtype=torch.float64) * 0.01
    q0 = centres.mean(2) + 0.003 * torch.randn(B, N, 3, generator=g, dtype=torch.float64)
    for kind, eps0 in KINDS:
        q = q0.clone().requires_grad_()
        s, _ = rbf_interpolate(q, centres, values, kind=kind, eps0=eps0)
        (grad,) = torch.autograd.grad(s.sum(), q)
        h = 1e-5
        fd = torch.zeros_like(q0)
        for d in range(3):
            e = torch.zeros(3, dtype=torch.float64)
            e[d] = h
            sp, _ = rbf_interpolate(q0 + e, centres, values, kind=kind, eps0=eps0)
            sm, _ = rbf_interpolate(q0 - e, centres, values, kind=kind, eps0=eps0)
            fd[..., d] = (sp - sm) / (2 * h)
        assert (grad - fd).abs().max() < 1e-5 * grad.abs().max(), kind


def test_linear_kernel_gradient_is_finite_at_a_centre():
    centres = torch.tensor([[[[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]]]], dtype=torch.float64)
    values = torch.tensor([[[0.1, 0.2, 0.3]]], dtype=torch.float64)
    q = centres[:, :, 0].clone().requires_grad_()
    s, _ = rbf_interpolate(q, centres, values, kind="linear")
    s.sum().backward()
    assert torch.isfinite(q.grad).all()


@pytest.mark.parametrize("kind,eps0", KINDS)
@pytest.mark.parametrize("fallback", ["pinv", "nearest"])
def test_duplicated_centre_is_counted_logged_and_finite(kind, eps0, fallback, caplog):
    g = torch.Generator().manual_seed(3)
    B, N, K = 1, 4, 8
    centres = torch.rand(B, N, K, 3, generator=g, dtype=torch.float64) * 0.05
    values = torch.randn(B, N, K, generator=g, dtype=torch.float64) * 0.01
    # Point 2: centre 5 duplicates centre 1 (same value: consistent data) -> Phi has two equal rows.
    centres[0, 2, 5] = centres[0, 2, 1]
    values[0, 2, 5] = values[0, 2, 1]
    q = (centres.mean(2) + 0.001).requires_grad_()
    with caplog.at_level(logging.WARNING, logger="ifmatch.sdr"):
        s, info = rbf_interpolate(q, centres, values, kind=kind, eps0=eps0, fallback=fallback)
    assert info["n_ill_conditioned"] == 1
    assert info["ill_conditioned"].tolist() == [[False, False, True, False]]
    assert "1 of 4 systems ill-conditioned" in caplog.text
    assert torch.isfinite(s).all()
    s.sum().backward()
    assert torch.isfinite(q.grad).all()
    if fallback == "pinv":
        # The minimum-norm solution still interpolates consistent data: exact at a (duplicated) centre.
        s2, _ = rbf_interpolate(centres[:, :, 1].clone(), centres, values, kind=kind, eps0=eps0)
        assert abs(s2[0, 2] - values[0, 2, 1]) < 1e-6
        # Well-conditioned neighbours are untouched by the fallback.
        ref, _ = rbf_interpolate(centres[:, [0, 1, 3], 1].clone(), centres[:, [0, 1, 3]], values[:, [0, 1, 3]],
                                 kind=kind, eps0=eps0)
        assert torch.allclose(s2[:, [0, 1, 3]], ref, atol=1e-12)
    else:
        nearest = (q.detach()[0, 2] - centres[0, 2]).norm(dim=-1).argmin()
        assert s[0, 2] == values[0, 2, nearest]


def test_centres_requiring_grad_are_refused():
    c = torch.rand(1, 2, 8, 3, requires_grad=True)
    with pytest.raises(InputError, match="detach"):
        rbf_interpolate(torch.rand(1, 2, 3), c, torch.rand(1, 2, 8))


def brute_knn(q, p, k):
    d = ((q[:, :, None] - p[:, None]) ** 2).sum(-1)
    return d.argsort(-1)[..., :k]


def test_knn_methods_match_brute_force():
    g = torch.Generator().manual_seed(4)
    p = torch.rand(2, 300, 3, generator=g, dtype=torch.float64)
    q = torch.rand(2, 50, 3, generator=g, dtype=torch.float64)
    ref = brute_knn(q, p, 8)
    for method in ("kdtree", "torch"):
        idx = knn_indices(q, p, 8, method=method, chunk_size=16)
        assert idx.dtype == torch.int64 and idx.shape == (2, 50, 8)
        assert torch.equal(idx, ref), method
    with pytest.raises(InputError):
        knn_indices(q, p, 301)


def test_knn_index_prebuilt_and_ids():
    g = torch.Generator().manual_seed(5)
    shapes = [torch.rand(200, 3, generator=g, dtype=torch.float64) for _ in range(3)]
    index = KnnIndex(shapes)
    assert len(index) == 3 and index.sizes() == [200, 200, 200]
    q = torch.rand(2, 40, 3, generator=g, dtype=torch.float64)
    idx = index.query(q, k=4, ids=[2, 0])
    assert torch.equal(idx[0], brute_knn(q[:1], shapes[2][None], 4)[0])
    assert torch.equal(idx[1], brute_knn(q[1:], shapes[0][None], 4)[0])
    # interpolated_sdf with the prebuilt index and ids equals building trees on the fly.
    pts = torch.stack([shapes[2], shapes[0]]).float()
    sdf = pts.norm(dim=-1) - 0.5
    a, _ = interpolated_sdf(q.float(), pts, sdf, knn=index, knn_ids=[2, 0])
    b, _ = interpolated_sdf(q.float(), pts, sdf)
    assert torch.allclose(a, b)
    with pytest.raises(InputError):
        index.query(q, k=4, ids=[0])
    with pytest.raises(InputError):
        interpolated_sdf(q.float(), pts[:, :100], sdf[:, :100], knn=index, knn_ids=[2, 0])


def test_interpolated_sdf_rows_of_their_own_and_precomputed_neighbours():
    # the training case: each batch row interpolates in its own shape's samples (different counts allowed),
    # found by a prebuilt index over a data set; and the same neighbours passed in precomputed
    g = torch.Generator().manual_seed(6)
    shapes = [torch.rand(n, 3, generator=g) * 2 - 1 for n in (300, 250, 400)]
    sdfs = [s.norm(dim=-1) - 0.5 for s in shapes]
    index = KnnIndex(shapes)
    q = (torch.rand(2, 30, 3, generator=g) * 2 - 1).requires_grad_()
    rows = [2, 1]
    a, info = interpolated_sdf(q, [shapes[i] for i in rows], [sdfs[i] for i in rows], k=8, knn=index, knn_ids=rows)
    assert a.shape == (2, 30) and info["n_systems"] == 60
    # the oracle: per row, the hand-gathered neighbours through rbf_interpolate
    for b, i in enumerate(rows):
        nb = brute_knn(q[b:b + 1].detach().double(), shapes[i][None].double(), 8)[0]
        ref, _ = rbf_interpolate(q[b:b + 1], shapes[i][nb][None], sdfs[i][nb][None])
        assert torch.allclose(a[b], ref[0], atol=1e-6)
    nb = index.query(q, k=8, ids=rows)
    c, _ = interpolated_sdf(q, [shapes[i] for i in rows], [sdfs[i] for i in rows], neighbours=nb)
    assert torch.equal(a, c)
    c.sum().backward()  # gradients reach the query through the final kernel evaluation
    assert torch.isfinite(q.grad).all() and q.grad.abs().sum() > 0
    with pytest.raises(InputError, match="neighbours"):
        interpolated_sdf(q, [shapes[2], shapes[1]], [sdfs[2], sdfs[1]], neighbours=nb[:, :5])
    with pytest.raises(InputError, match="batch sizes"):
        interpolated_sdf(q, [shapes[2]], [sdfs[2]])
