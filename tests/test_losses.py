"""Tests of ifmatch.losses against analytic fields, torch.func.jacrev, finite differences and brute force."""

import math

import numpy as np
import pytest
import torch
from torch.func import jacrev, vmap

from ifmatch.errors import InputError
from ifmatch.config import LossConfig, loss_preset
from ifmatch import losses
from ifmatch.losses import (
    MAP_TERMS,
    SDF_TERMS,
    ChamferTarget,
    chamfer_distance,
    chamfer_terms,
    det3,
    jacobian,
    latent_loss,
    loss_weights,
    map_energy,
    sdf_batch,
    sdf_terms,
    smoothness_loss,
    spatial_gradient,
    surface_loss,
    total_loss,
    volume_loss,
)


def small_mlp(seed=0):
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(3, 16), torch.nn.Tanh(), torch.nn.Linear(16, 16), torch.nn.Tanh(),
                               torch.nn.Linear(16, 3)).double()


def analytic_field(x):
    """y = (x0 x1, sin x2, x0^2 + 3 x2) with Jacobian [[x1, x0, 0], [0, 0, cos x2], [2 x0, 0, 3]]."""
    return torch.stack([x[..., 0] * x[..., 1], torch.sin(x[..., 2]), x[..., 0] ** 2 + 3 * x[..., 2]], -1)


def analytic_jacobian(x):
    z = torch.zeros_like(x[..., 0])
    return torch.stack([
        torch.stack([x[..., 1], x[..., 0], z], -1),
        torch.stack([z, z, torch.cos(x[..., 2])], -1),
        torch.stack([2 * x[..., 0], z, 3 + z], -1),
    ], -2)


def rotation(angle, axis):
    axis = torch.tensor(axis, dtype=torch.float64)
    axis = axis / axis.norm()
    k = torch.tensor([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]], dtype=torch.float64)
    return torch.eye(3, dtype=torch.float64) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


# ---------------------------------------------------------------- gradients and Jacobians

def test_spatial_gradient_of_squared_norm():
    x = torch.randn(2, 7, 3, dtype=torch.float64, requires_grad=True)
    g = spatial_gradient((x ** 2).sum(-1), x)
    assert torch.allclose(g, 2 * x)
    with pytest.raises(InputError):
        spatial_gradient(x.detach().sum(-1), x.detach())


def test_jacobian_analytic_field():
    x = torch.randn(2, 5, 3, dtype=torch.float64, requires_grad=True)
    J = jacobian(analytic_field(x), x)
    assert J.shape == (2, 5, 3, 3)
    assert torch.allclose(J, analytic_jacobian(x.detach()))


def test_jacobian_mlp_matches_jacrev_and_finite_differences():
    net = small_mlp()
    x0 = torch.randn(2, 6, 3, dtype=torch.float64)
    x = x0.clone().requires_grad_()
    J = jacobian(net(x), x)
    ref = vmap(vmap(jacrev(net)))(x0)
    assert torch.allclose(J, ref, atol=1e-12)
    h = 1e-6
    for j in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[j] = h
        fd = (net(x0 + e) - net(x0 - e)).detach() / (2 * h)
        assert torch.allclose(J[..., :, j], fd, atol=1e-8)


def test_jacobian_losses_train_through_create_graph():
    # Gradients of L_smooth + L_vol w.r.t. the network parameters equal those through jacrev.
    net = small_mlp(1)
    x0 = torch.randn(1, 8, 3, dtype=torch.float64)
    x = x0.clone().requires_grad_()
    J = jacobian(net(x), x)
    loss = smoothness_loss(J) + volume_loss(J)
    params = list(net.parameters())[:-1]  # the output bias does not enter the Jacobian
    grads = torch.autograd.grad(loss, params)
    Jr = vmap(vmap(jacrev(net)))(x0)
    ref = torch.autograd.grad(smoothness_loss(Jr) + volume_loss(Jr), params)
    for a, b in zip(grads, ref):
        assert torch.allclose(a, b, atol=1e-10)


def test_det3_matches_linalg_det():
    m = torch.randn(4, 5, 3, 3, dtype=torch.float64)
    assert torch.allclose(det3(m), torch.linalg.det(m))


# ---------------------------------------------------------------- Eq. 5 and 6

def field_jacobian(fn, n=20, seed=0):
    g = torch.Generator().manual_seed(seed)
    t = torch.randn(2, n, 3, generator=g, dtype=torch.float64, requires_grad=True)
    return jacobian(fn(t), t)


def test_rigid_motion_preserves_volume_under_the_deformation_form():
    R = rotation(0.7, [1.0, 2.0, -0.5])
    c = torch.tensor([0.3, -0.1, 0.2], dtype=torch.float64)
    J = field_jacobian(lambda t: t @ R.T + c - t)  # displacement D(t) = R t + c - t
    assert volume_loss(J, "deformation").item() < 1e-12
    # The public code's form takes det(R - I) = 0 for a rotation: penalty 1.
    assert volume_loss(J, "displacement").item() == pytest.approx(1.0, abs=1e-12)
    assert smoothness_loss(J).item() > 0.1  # a rotation is not a translation


@pytest.mark.parametrize("s", [0.8, 1.3])
def test_scaling_changes_volume(s):
    J = field_jacobian(lambda t: (s - 1.0) * t)
    assert volume_loss(J).item() == pytest.approx(abs(s ** 3 - 1.0), rel=1e-12)
    assert volume_loss(J, "displacement").item() == pytest.approx(abs((s - 1) ** 3 - 1.0), rel=1e-12)
    # Frobenius norm of (s - 1) I.
    assert smoothness_loss(J).item() == pytest.approx(abs(s - 1) * math.sqrt(3), rel=1e-12)


def test_translation_is_smooth():
    c = torch.tensor([0.5, -1.0, 2.0], dtype=torch.float64)
    J = field_jacobian(lambda t: c + 0 * t)
    assert smoothness_loss(J).item() == 0.0
    assert volume_loss(J).item() == 0.0
    with pytest.raises(InputError):
        volume_loss(J, "divergence")


def test_smoothness_is_mean_frobenius_norm_of_a_linear_map():
    A = torch.tensor([[1.0, 2, 0], [0, -1, 0], [3, 0, 1]], dtype=torch.float64)
    J = field_jacobian(lambda t: t @ A.T)
    assert smoothness_loss(J).item() == pytest.approx(4.0, rel=1e-12)  # sqrt(1+4+1+9+1)
    assert volume_loss(J).item() == pytest.approx(abs(torch.linalg.det(torch.eye(3) + A.float()).item() - 1),
                                                  rel=1e-6)


# ---------------------------------------------------------------- Eq. 1 and 7, latent prior

def test_surface_loss_hand_values():
    target = torch.zeros(2, 4, 3)
    pred = target + torch.tensor([3.0, 4.0, 0.0])
    assert surface_loss(pred, target).item() == pytest.approx(5.0)
    assert surface_loss(pred, target, squared=True).item() == pytest.approx(25.0)
    p = target.clone().requires_grad_()
    surface_loss(p, target).backward()  # norm at zero distance: zero (not NaN) gradient
    assert torch.isfinite(p.grad).all()


def sphere_batch(n_surf=50, n_off=70, seed=0):
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(1, n_surf, 3, generator=g, dtype=torch.float64)
    surf = 0.5 * d / d.norm(dim=-1, keepdim=True)
    off = torch.rand(1, n_off, 3, generator=g, dtype=torch.float64) * 2 - 1
    x = torch.cat([surf, off], 1).requires_grad_()
    on = torch.zeros(1, n_surf + n_off, dtype=torch.bool)
    on[:, :n_surf] = True
    gt = x.detach().norm(dim=-1) - 0.5
    gt[on] = 0.0
    normals = torch.zeros_like(x.detach())
    normals[:, :n_surf] = surf[0] / 0.5
    return x, on, gt, normals


def test_sdf_terms_vanish_for_the_exact_sphere_sdf():
    x, on, gt, normals = sphere_batch()
    pred = x.norm(dim=-1) - 0.5
    grad = spatial_gradient(pred, x)
    for form in ("cosine", "inner"):
        t = sdf_terms(pred, grad, gt, on, normals, offsurface_c=100.0, normal_form=form)
        assert set(t) == {"sdf_value", "sdf_offsurface", "sdf_normal", "sdf_eikonal"}
        assert t["sdf_value"].item() < 1e-12
        assert t["sdf_normal"].item() < 1e-12
        assert t["sdf_eikonal"].item() < 1e-12
        expect = torch.exp(-100.0 * gt[~on].abs()).mean()
        assert t["sdf_offsurface"].item() == pytest.approx(expect.item(), rel=1e-10)


def test_sdf_terms_hand_values_and_masks():
    # A field f(x) = 2 x0 + 0.1 (gradient (2, 0, 0)), two surface points and two off-surface points.
    x = torch.tensor([[[0.0, 0, 0], [0.5, 0, 0], [0.2, 0, 0], [-0.3, 0, 0]]], dtype=torch.float64,
                     requires_grad=True)
    pred = 2 * x[..., 0] + 0.1
    grad = spatial_gradient(pred, x)
    on = torch.tensor([[True, True, False, False]])
    gt = torch.tensor([[0.0, 0.0, 0.2, float("nan")]], dtype=torch.float64)  # last point: SDF unknown
    n = torch.tensor([[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 0], [0, 0, 0]]], dtype=torch.float64)
    t = sdf_terms(pred, grad, gt, on, n, offsurface_c=10.0, normal_form="inner")
    # f = (0.1, 1.1, 0.5, -0.5); |f - sigma| over the 3 known points: (0.1 + 1.1 + 0.3) / 3
    assert t["sdf_value"].item() == pytest.approx(0.5)
    assert t["sdf_offsurface"].item() == pytest.approx(math.exp(-5.0))
    assert t["sdf_eikonal"].item() == pytest.approx(1.0)
    # inner: 1 - <(2,0,0), n> = (-1 + 1) / 2 ; cosine: (0 + 1) / 2
    assert t["sdf_normal"].item() == pytest.approx(0.0)
    t = sdf_terms(pred, grad, gt, on, n, offsurface_c=10.0)
    assert t["sdf_normal"].item() == pytest.approx(0.5)
    sum(t.values()).backward()
    assert torch.isfinite(x.grad).all()


def test_sdf_terms_without_normals_give_exact_zero():
    x, on, gt, _ = sphere_batch()
    pred = x.norm(dim=-1) - 0.4
    grad = spatial_gradient(pred, x)
    t = sdf_terms(pred, grad, gt, on, None)
    assert t["sdf_normal"].item() == 0.0 and t["sdf_normal"].shape == ()
    total, _ = total_loss(t, {"sdf_value": 1.0, "sdf_offsurface": 1.0, "sdf_normal": 1.0, "sdf_eikonal": 1.0})
    total.backward()
    assert torch.isfinite(x.grad).all()
    # No off-surface points at all (a point cloud at test time): psi term is a graph-connected zero.
    t = sdf_terms(pred[:, :50], grad[:, :50], gt[:, :50], on[:, :50], None)
    assert t["sdf_offsurface"].item() == 0.0


def test_latent_loss():
    z = torch.tensor([[3.0, 4.0], [1.0, 0.0]])
    assert latent_loss(z).item() == pytest.approx((25 + 1) / 2)


# ---------------------------------------------------------------- Eq. 10

def brute_chamfer(a, b):
    """The dense oracle: every distance, then the minima."""
    d = ((a[..., :, None, :] - b[..., None, :, :]) ** 2).sum(-1)
    return d.min(-1).values.mean(), d.min(-2).values.mean()


def test_chamfer_matches_brute_force_values_and_gradients():
    g = torch.Generator().manual_seed(0)
    a0 = torch.rand(2, 37, 3, generator=g, dtype=torch.float64)
    b0 = torch.rand(2, 23, 3, generator=g, dtype=torch.float64)
    ref_ab, ref_ba = brute_chamfer(a0, b0)
    a_ref = a0.clone().requires_grad_()
    sum(brute_chamfer(a_ref, b0)).backward()
    a = a0.clone().requires_grad_()
    ab, ba = chamfer_terms(a, b0)  # batched: the mean over shapes of each half
    assert ab.item() == pytest.approx(ref_ab.item(), rel=1e-12)
    assert ba.item() == pytest.approx(ref_ba.item(), rel=1e-12)
    (ab + ba).backward()
    assert torch.allclose(a.grad, a_ref.grad)
    assert chamfer_distance(a0, b0.numpy()).item() == pytest.approx((ref_ab + ref_ba).item(), rel=1e-12)
    assert chamfer_distance(a0[0], a0[0]).item() == 0.0
    # one shape, the target's tree built once and reused; float32 moving points as in inference
    t = ChamferTarget(b0[1].numpy())
    for _ in range(2):
        x = a0[1].float().clone().requires_grad_()
        d_ab, d_ba = t(x)
        r_ab, r_ba = brute_chamfer(x.detach().double(), b0[1].float().double())
        assert d_ab.item() == pytest.approx(r_ab.item(), rel=1e-6)
        assert d_ba.item() == pytest.approx(r_ba.item(), rel=1e-6)
        (d_ab + d_ba).backward()
        assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    assert t.score(a0[1].numpy()) == pytest.approx((r_ab + r_ba).item(), rel=1e-6)


def test_chamfer_trim_drops_the_largest_target_distances():
    rng = np.random.default_rng(1)
    b = rng.normal(size=(60, 3))
    a = torch.tensor(rng.normal(size=(40, 3)))
    d = ((a[:, None] - torch.tensor(b)[None]) ** 2).sum(-1).min(0).values  # (60,) target -> a
    ab, ba = ChamferTarget(b, trim=0.25)(a)
    assert ba.item() == pytest.approx(torch.sort(d).values[:45].mean().item(), rel=1e-12)
    assert ab.item() == pytest.approx(brute_chamfer(a, torch.tensor(b))[0].item(), rel=1e-12)  # a -> b untouched
    assert ChamferTarget(b, trim=0.25).score(a.numpy()) == pytest.approx((ab + ba).item(), rel=1e-12)
    with pytest.raises(InputError, match="trim"):
        ChamferTarget(b, trim=1.0)
    with pytest.raises(InputError, match="non-empty"):
        ChamferTarget(np.zeros((0, 3)))
    with pytest.raises(InputError):
        chamfer_terms(a[None], b)  # a batch needs a batch of targets


# ---------------------------------------------------------------- Eq. 8 / 9

def test_total_loss_weights_groups_and_switches():
    p = torch.tensor(2.0, requires_grad=True)
    terms = {"sdf_value": p * 1.0, "sdf_eikonal": p * 3.0, "surf": p * 5.0, "vol": p * 7.0}
    weights = {"sdf": 2.0, "sdf_value": 10.0, "sdf_eikonal": 1.0, "surf": 0.5, "vol": 0.0}
    total, weighted = total_loss(terms, weights)
    assert set(weighted) == {"sdf_value", "sdf_eikonal", "surf"}  # vol switched off
    assert weighted["sdf_value"].item() == pytest.approx(2 * 10 * 2.0)
    assert total.item() == pytest.approx(2 * 10 * 2 + 2 * 1 * 6 + 0.5 * 10)
    total.backward()
    assert p.grad.item() == pytest.approx(2 * 10 + 2 * 3 + 0.5 * 5)
    all_off, w = total_loss({"surf": p * 1.0}, {"surf": 0.0})
    assert all_off.item() == 0.0 and w == {}


def test_total_loss_errors_name_the_culprits():
    terms = {"surf": torch.tensor(1.0), "smooth": torch.tensor(1.0)}
    with pytest.raises(KeyError, match="smooth"):
        total_loss(terms, {"surf": 1.0})
    with pytest.raises(KeyError, match="smoth"):
        total_loss(terms, {"surf": 1.0, "smooth": 1.0, "smoth": 2.0})
    with pytest.raises(InputError):
        total_loss(terms, {"surf": 1.0, "smooth": -1.0})
    with pytest.raises(InputError):
        total_loss(terms, {"surf": float("nan"), "smooth": 1.0})


def test_loss_weights_are_lambda_times_inner_weights():
    cfg = LossConfig(sdf=2.0, sdf_value=3.0, surf=7.0)
    w = loss_weights(cfg)
    assert w["sdf_value"] == 6.0 and w["sdf_eikonal"] == 2.0 * cfg.sdf_eikonal and w["surf"] == 7.0
    assert set(w) == {*SDF_TERMS, "surf", "sdr", "sdr_surface", "smooth", "vol", "latent"}
    up = loss_weights(loss_preset("upstream"))
    assert up["sdr_surface"] == 200.0 and up["latent"] == 1e6 / 256


def test_map_energy_is_eq9_plus_the_prior():
    p = torch.tensor(1.5, requires_grad=True)
    terms = {k: p * (i + 1) for i, k in enumerate(SDF_TERMS)} | {"sdr": p * 10.0, "latent": p * 100.0}
    w = loss_weights(LossConfig())
    total, weighted = map_energy(terms, w, latent_weight=0.5)
    expected = sum(w[k] * (i + 1) * 1.5 for i, k in enumerate(SDF_TERMS)) + w["sdr"] * 15.0 + 0.5 * 150.0
    assert total.item() == pytest.approx(expected)
    assert set(weighted) == set(MAP_TERMS)
    # the paper's test energy has no prior (weight 0: left out) and SDR only where the input has an SDF
    total, weighted = map_energy({k: terms[k] for k in (*SDF_TERMS, "latent")}, w)
    assert "latent" not in weighted and "sdr" not in weighted
    assert total.item() == pytest.approx(sum(w[k] * (i + 1) * 1.5 for i, k in enumerate(SDF_TERMS)))
    with pytest.raises(InputError, match="surf"):
        map_energy({**terms, "surf": p}, w)  # L_surf has no place at test time (no ground truth)


def test_sdf_batch_mesh_and_cloud():
    g = torch.Generator().manual_seed(0)
    sp, sn = torch.rand(50, 3, generator=g), torch.rand(50, 3, generator=g)
    vp, vs = torch.rand(80, 3, generator=g), torch.rand(80, generator=g) - 0.5
    b = sdf_batch(np.random.default_rng(3), sp, 7, surface_normals=sn, volume_points=vp, volume_sdf=vs, n_volume=5)
    r = np.random.default_rng(3)
    ia, ib = r.integers(0, 50, 7), r.integers(0, 80, 5)  # the draws, in this order
    assert torch.equal(b["sdf_x"], torch.cat([sp[ia], vp[ib]]))
    assert torch.equal(b["sdf_gt"], torch.cat([torch.zeros(7), vs[ib]]))
    assert b["sdf_on"].tolist() == [True] * 7 + [False] * 5
    assert torch.equal(b["sdf_normals"], torch.cat([sn[ia], torch.zeros(5, 3)]))
    # a cloud: no normals, uniform points in [-1, 1]^3 with unknown SDF, from torch's generator
    c = sdf_batch(np.random.default_rng(3), sp, 7, n_uniform=9, generator=torch.Generator().manual_seed(5))
    assert c["sdf_normals"] is None and c["sdf_x"].shape == (16, 3) and c["sdf_on"].sum() == 7
    assert torch.isnan(c["sdf_gt"][7:]).all() and (c["sdf_gt"][:7] == 0).all()
    assert torch.equal(c["sdf_x"][7:], torch.rand(9, 3, generator=torch.Generator().manual_seed(5)) * 2 - 1)
    assert c["sdf_x"][7:].abs().max() <= 1
    # the batch feeds sdf_terms as it is
    x = c["sdf_x"][None].clone().requires_grad_()
    f = x.norm(dim=-1) - 0.5
    t = sdf_terms(f, spatial_gradient(f, x), c["sdf_gt"][None], c["sdf_on"][None], None)
    assert t["sdf_normal"].item() == 0.0 and t["sdf_eikonal"].item() == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(InputError, match="volume"):
        sdf_batch(np.random.default_rng(0), sp, 3, n_volume=2)


def test_field_change_penalty_is_zero_for_the_same_field_and_weighs_its_two_parts():
    g = torch.Generator().manual_seed(0)
    d, j = torch.randn(2, 5, 3, generator=g), torch.randn(2, 5, 3, 3, generator=g)
    assert float(losses.field_change_penalty(d, j, d, j)) == 0.0
    dj = torch.zeros_like(j); dj[..., 0, 1] = 2.0  # every point's Jacobian changes by 2 in one entry
    dd = torch.zeros_like(d); dd[..., 2] = 0.5  # every displacement by 0.5 in z
    assert float(losses.field_change_penalty(d + dd, j, d, j, disp_weight=10.0)) == pytest.approx(10 * 0.25)
    assert float(losses.field_change_penalty(d, j + dj, d, j, disp_weight=10.0)) == pytest.approx(4.0)
    with pytest.raises(InputError):
        losses.field_change_penalty(d, j, d[:, :4], j)
