"""Tests for ifmatch.infer: the two-stage latent fit on meshes and clouds, frames, step budgets, early
stopping, the fit cache, the yaw grid and the rotation search. A quick model trained once per session."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from _fixtures import humans_dir, quick_run, train_set  # noqa: F401
from ifmatch.config import apply_overrides
from ifmatch.data.corrupt import make_variant
from ifmatch.errors import InputError
from ifmatch.infer import FitResult, Fitter, NNChamfer, yaw_grid
from ifmatch.data.io import Shape, load_shape
from ifmatch.match import template_of
from ifmatch.train import load_model


@pytest.fixture(scope="module")
def loaded(quick_run):
    model, cfg, state = load_model(quick_run["ckpt"])
    return model, cfg, template_of(state)


def make_fitter(loaded, *overrides, **kw) -> Fitter:
    model, cfg, template = loaded
    return Fitter(model, apply_overrides(cfg, list(overrides)), template, **kw)


@pytest.fixture(scope="module")
def test_meshes(humans_dir):
    names = json.loads((humans_dir / "split.json").read_text())["test"]
    return [load_shape(humans_dir / "meshes" / f"{n}.ply") for n in names]


@pytest.fixture(scope="module")
def mesh_fit(loaded, test_meshes):
    return make_fitter(loaded).fit(test_meshes[0])


def chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return float((cKDTree(b).query(a)[0] ** 2).mean() + (cKDTree(a).query(b)[0] ** 2).mean())


def yaw(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


# ----------------------------------------------------------------------------------------------------------
def _check_fit(res, shape, template, cfg):
    assert isinstance(res, FitResult)
    assert res.template_deformed.shape == np.asarray(template["vertices"]).shape
    assert np.isfinite(res.template_deformed).all()
    assert res.latent.shape == (cfg.model.latent_dim,) and not res.latent.requires_grad
    np.testing.assert_allclose(res.rotation, np.eye(3))
    h1, h2 = res.history["stage1"], res.history["stage2"]
    assert 1 <= len(h1) <= cfg.infer.stage1_steps and 1 <= len(h2) <= cfg.infer.stage2_steps
    assert h2[-1] < h2[0], "stage-2 Chamfer did not decrease"
    assert min(h1) < h1[0]
    assert set(res.timings) == {"init", "stage1", "stage2"}
    assert 1 <= res.n_starts <= cfg.infer.n_restarts and 0 <= res.start < res.n_starts
    # the deformed template lies on the input, in the input's frame: Chamfer below the shape's size (the quick
    # model is weak) and below that of the undeformed template placed in the same frame
    size = np.linalg.norm(np.ptp(shape.vertices, axis=0))
    c_fit = chamfer(res.template_deformed, shape.vertices)
    rest = res.to_input_frame(np.asarray(template["vertices"], np.float64))
    assert c_fit < (0.2 * size) ** 2 and c_fit < chamfer(rest, shape.vertices)


def test_fit_mesh(loaded, test_meshes, mesh_fit):
    _check_fit(mesh_fit, test_meshes[0], loaded[2], loaded[1])
    # the deformed template is closer to its own shape than to the other test shape
    a, b = test_meshes
    assert chamfer(mesh_fit.template_deformed, a.vertices) < chamfer(mesh_fit.template_deformed, b.vertices)


def test_fit_point_cloud(loaded, test_meshes):
    m = test_meshes[1]
    v = make_variant("noisy_cloud", m.vertices, m.faces, 0, shape="t1")
    cloud = Shape(vertices=v.points, faces=None, name="cloud")
    res = make_fitter(loaded).fit(cloud)
    _check_fit(res, cloud, loaded[2], loaded[1])


def test_fit_follows_the_input_frame(loaded, test_meshes, mesh_fit):
    m = test_meshes[0]
    moved = Shape(vertices=m.vertices * 2.5 + np.array([1.0, -2.0, 3.0]), faces=m.faces, name="moved")
    res = make_fitter(loaded).fit(moved)
    expected = mesh_fit.template_deformed * 2.5 + np.array([1.0, -2.0, 3.0])
    np.testing.assert_allclose(res.template_deformed, expected, atol=1e-4)
    assert res.normalisation.scale == pytest.approx(2.5 * mesh_fit.normalisation.scale)
    # to_input_frame maps the normalised frame back
    x = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_allclose(res.normalisation.apply(res.to_input_frame(x)), x, atol=1e-12)


def test_fit_is_deterministic_per_seed(loaded, test_meshes, mesh_fit):
    again = make_fitter(loaded).fit(test_meshes[0])
    np.testing.assert_array_equal(again.template_deformed, mesh_fit.template_deformed)
    other = make_fitter(loaded).fit(test_meshes[0], seed=1)
    assert not np.array_equal(other.template_deformed, mesh_fit.template_deformed)


def test_step_budgets_are_respected(loaded, test_meshes):
    f = make_fitter(loaded, "infer.patience=0", "infer.stage1_steps=7", "infer.stage2_steps=5")
    res = f.fit(test_meshes[0])
    assert len(res.history["stage1"]) == 7 and len(res.history["stage2"]) == 5
    none = make_fitter(loaded, "infer.stage1_steps=0", "infer.stage2_steps=0").fit(test_meshes[0])
    assert none.history == {"stage1": [], "stage2": []}
    assert np.isfinite(none.template_deformed).all()


def test_restarts_keep_the_best_start_and_the_time_budget_stops_early(loaded, test_meshes):
    one = make_fitter(loaded, "infer.n_restarts=1").fit(test_meshes[0])
    three = make_fitter(loaded, "infer.n_restarts=3").fit(test_meshes[0])
    assert one.n_starts == 1 and three.n_starts == 3
    assert 0 <= three.start < 3
    # the best of three starts includes the first start, so it fits at least as well (same seed, same draws)
    assert three.score <= one.score * 1.05
    tight = make_fitter(loaded, "infer.time_budget_s=0.01", "infer.patience=0", "infer.stage1_steps=500",
                        "infer.stage2_steps=500", "infer.n_restarts=3").fit(test_meshes[0])
    assert len(tight.history["stage1"]) + len(tight.history["stage2"]) < 50


def test_early_stopping(loaded, test_meshes):
    # min_delta 0.9: no step improves by 90%, so each stage stops after its first step + `patience` stalls
    f = make_fitter(loaded, "infer.patience=2", "infer.min_delta=0.9", "infer.stage1_steps=50",
                    "infer.stage2_steps=50")
    res = f.fit(test_meshes[0])
    assert len(res.history["stage1"]) == 3 and len(res.history["stage2"]) == 3


def test_too_few_points_is_an_input_error(loaded):
    with pytest.raises(InputError, match="too few points"):
        make_fitter(loaded).fit(Shape(vertices=np.random.default_rng(0).normal(size=(5, 3)), faces=None))


def test_fit_without_sdfnet_skips_stage1(train_set, tmp_path):
    from _fixtures import quick_cfg
    from ifmatch.train import train

    cfg = quick_cfg("train.max_steps=2", "model.use_sdfnet=false")
    train(cfg, train_set, tmp_path, progress=False)
    model, cfg, state = load_model(tmp_path / "last.pt")
    res = Fitter(model, cfg, template_of(state)).fit(Shape(vertices=train_set.template["vertices"] * 1.7,
                                                           faces=train_set.template["faces"]))
    assert res.history["stage1"] == [] and len(res.history["stage2"]) > 0


# ----------------------------------------------------------------------------------------------------------
# the fit cache
# ----------------------------------------------------------------------------------------------------------
def test_fit_cache_hit_and_corruption(loaded, test_meshes, mesh_fit, tmp_path):
    f = make_fitter(loaded, cache_dir=tmp_path)
    first = f.fit(test_meshes[0])
    assert "cached" not in first.timings
    files = list(tmp_path.glob("fit-*.npz"))
    assert len(files) == 1
    np.testing.assert_array_equal(first.template_deformed, mesh_fit.template_deformed)
    assert f.fit(test_meshes[0]) is first  # the same fitter keeps its fits in memory

    def f_new():  # a new process: only the disk cache can answer
        return make_fitter(loaded, cache_dir=tmp_path)

    hit = f_new().fit(test_meshes[0])
    assert "cached" in hit.timings
    np.testing.assert_array_equal(hit.template_deformed, first.template_deformed)
    np.testing.assert_array_equal(hit.rotation, first.rotation)
    torch.testing.assert_close(hit.latent, first.latent)
    assert hit.history == first.history and hit.normalisation == first.normalisation
    # a corrupted file is detected, removed and refit (and written again)
    raw = bytearray(files[0].read_bytes())
    raw[len(raw) // 2: len(raw) // 2 + 64] = b"\x00" * 64
    files[0].write_bytes(bytes(raw))
    refit = f_new().fit(test_meshes[0])
    assert "cached" not in refit.timings
    np.testing.assert_array_equal(refit.template_deformed, first.template_deformed)
    assert "cached" in f_new().fit(test_meshes[0]).timings
    # a truncated file too
    files[0].write_bytes(files[0].read_bytes()[:100])
    assert "cached" not in f_new().fit(test_meshes[0]).timings


def test_fit_cache_keys(loaded, test_meshes, tmp_path):
    small = ("infer.stage1_steps=3", "infer.stage2_steps=3")
    f = make_fitter(loaded, *small, cache_dir=tmp_path)
    f.fit(test_meshes[0])
    assert "cached" in make_fitter(loaded, *small, cache_dir=tmp_path).fit(test_meshes[0]).timings
    # another seed is another fit, not the cached one
    s1 = f.fit(test_meshes[0], seed=1)
    assert "cached" not in s1.timings
    # another inference config too
    g = make_fitter(loaded, *small, "infer.stage2_steps=2", cache_dir=tmp_path)
    assert "cached" not in g.fit(test_meshes[0]).timings
    # use_cache=False never reads
    assert "cached" not in f.fit(test_meshes[0], use_cache=False).timings
    assert len(list(tmp_path.glob("fit-*.npz"))) == 3


# ----------------------------------------------------------------------------------------------------------
# rotations
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("n,flip", [(1, False), (4, False), (8, False), (4, True), (6, True)])
def test_yaw_grid_proper_rotations(n, flip):
    Rs = yaw_grid(n, flip)
    assert len(Rs) == (2 * n if flip else n)
    for R in Rs:
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
    y = np.array([0.0, 1.0, 0.0])
    ups = [R @ y for R in Rs]
    n_up = sum(np.allclose(u, y) for u in ups)
    n_down = sum(np.allclose(u, -y) for u in ups)
    assert (n_up, n_down) == ((n, n) if flip else (n, 0))
    flat = np.stack([R.ravel() for R in Rs])
    assert len(np.unique(np.round(flat, 9), axis=0)) == len(Rs)  # all distinct
    np.testing.assert_allclose(Rs[0], np.eye(3))


def test_rotation_search_recovers_yawed_input(loaded, test_meshes):
    # Only the Chamfer is asserted. Measured with the quick model: for this body the search settles on a
    # rotation that leaves it facing backwards (90 + 90 degrees), and on the upright body it also picks
    # 180 degrees, because its fit is better back to front (Chamfer 0.030 vs 0.064): Chamfer alone does not
    # tell front from back for a weak model.
    m = test_meshes[0]
    c = m.vertices.mean(0)
    turned = Shape(vertices=(m.vertices - c) @ yaw(90).T + c, faces=m.faces, name="turned")
    plain = make_fitter(loaded).fit(turned)
    searched = make_fitter(loaded, "infer.rotation_search=true", "infer.n_rotations=4").fit(turned)
    # the chosen rotation is one of the grid's and not the identity
    assert any(np.allclose(searched.rotation, R) for R in yaw_grid(4, False))
    assert not np.allclose(searched.rotation, np.eye(3))
    c_plain = chamfer(plain.template_deformed, turned.vertices)
    c_search = chamfer(searched.template_deformed, turned.vertices)
    assert c_search < 0.7 * c_plain, (c_search, c_plain)


def test_nn_chamfer_matches_brute_force():
    rng = np.random.default_rng(0)
    b = rng.normal(size=(60, 3))
    a = torch.tensor(rng.normal(size=(40, 3)), dtype=torch.float32, requires_grad=True)
    d_ab, d_ba = NNChamfer(b)(a)
    a_ = a.detach()
    D = ((a_.double()[:, None] - torch.tensor(b)[None]) ** 2).sum(-1)
    assert float(d_ab.detach()) == pytest.approx(float(D.min(1).values.mean()), rel=1e-5)
    assert float(d_ba.detach()) == pytest.approx(float(D.min(0).values.mean()), rel=1e-5)
    (d_ab + d_ba).backward()
    assert a.grad is not None and torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0
    _, trimmed = NNChamfer(b, trim=0.5)(a.detach())
    assert float(trimmed) < float(d_ba.detach())
