"""Tests for ifmatch.infer: the two-stage latent fit on meshes and clouds, frames, step budgets, early
stopping, the fit cache, the yaw grid and the rotation search. A quick model trained once per session."""

from __future__ import annotations

import json
import logging

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from _fixtures import humans_dir, quick_run, train_set  # noqa: F401
from _synthetic import ellipsoid_mesh, ellipsoid_training_data, fake_mesh_samples, regression_config
from ifmatch.checkpoint import load_model, template_of
from ifmatch.config import PRESETS, apply_overrides, get_preset
from ifmatch.data.corrupt import make_variant
from ifmatch.data.io import Shape, load_shape
from ifmatch.errors import InputError
from ifmatch.infer import FitCache, FitResult, Fitter, inference_config, yaw_grid
from ifmatch.model import IFMatchModel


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
    assert set(res.timings) == {"orient", "init", "stage1", "stage2"}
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


def test_a_wall_clock_cap_only_on_request_and_it_says_what_it_cut(loaded, test_meshes, caplog):
    assert all(p.infer.time_budget_s is None for p in PRESETS.values())  # every preset: a step budget
    capped = apply_overrides(get_preset("cpu"), ["infer.time_budget_s=60"])
    assert inference_config(capped).infer.time_budget_s is None  # a cap stored with a checkpoint is dropped
    assert inference_config(capped, ["infer.time_budget_s=5"]).infer.time_budget_s == 5.0  # ... asked for: kept
    with caplog.at_level(logging.WARNING, logger="ifmatch.infer"):
        tight = make_fitter(loaded, "infer.time_budget_s=0.01", "infer.patience=0", "infer.stage1_steps=500",
                            "infer.stage2_steps=500", "infer.n_restarts=3").fit(test_meshes[0])
    assert len(tight.history["stage1"]) + len(tight.history["stage2"]) < 50
    cuts = [r.getMessage() for r in caplog.records if "cut" in r.getMessage()]
    assert cuts and all("infer.time_budget_s=0.01 s cut" in m and "\n" not in m for m in cuts), cuts
    assert any("stage 1 at step" in m or "stage 2 at step" in m for m in cuts)
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="ifmatch.infer"):
        make_fitter(loaded, "infer.stage1_steps=3", "infer.stage2_steps=3").fit(test_meshes[0])
    assert not [r for r in caplog.records if "cut" in r.getMessage()]  # no cap: nothing cut, nothing said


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


def test_race_fits_only_the_start_with_the_lowest_chamfer_after_its_stage1_steps(loaded, test_meshes, monkeypatch):
    f = make_fitter(loaded, "infer.n_restarts=3", "infer.race_steps=4", "infer.patience=0", "infer.stage1_steps=10",
                    "infer.stage2_steps=6")
    calls = {"stage1": [], "stage2": 0}
    stage1, stage2, final = Fitter.stage1, Fitter.stage2, Fitter.final_score
    scores = []

    def spy1(self, inp, z, rotation, steps=None):
        calls["stage1"].append(steps)
        return stage1(self, inp, z, rotation, steps)

    def spy2(self, *a, **k):
        calls["stage2"] += 1
        return stage2(self, *a, **k)

    def spy_score(self, *a, **k):
        scores.append(final(self, *a, **k))
        return scores[-1]

    monkeypatch.setattr(Fitter, "stage1", spy1)
    monkeypatch.setattr(Fitter, "stage2", spy2)
    monkeypatch.setattr(Fitter, "final_score", spy_score)
    res = f.fit(test_meshes[0], use_cache=False)
    # three short stage-1 fits, then the winner's remaining 6 steps and one stage 2
    assert calls == {"stage1": [4, 4, 4, 6], "stage2": 1}
    assert res.n_starts == 3 and res.start == int(np.argmin(scores[:3]))
    assert len(res.history["stage1"]) == 10 and len(res.history["stage2"]) == 6
    # off (0) or one start: every start in full, as before
    calls.update(stage1=[], stage2=0)
    make_fitter(loaded, "infer.n_restarts=2", "infer.stage1_steps=3", "infer.stage2_steps=2").fit(test_meshes[0])
    assert calls["stage1"] == [None, None] and calls["stage2"] == 2
    with pytest.raises(InputError, match="race_steps"):
        make_fitter(loaded, "infer.race_steps=-1")
    shape = test_meshes[0]
    assert make_fitter(loaded, "infer.race_steps=4").cache_key(shape) != make_fitter(loaded).cache_key(shape)


def test_stage2_target_points_subsets_only_stage2s_chamfer(loaded, test_meshes, monkeypatch):
    import ifmatch.infer as infer_mod

    sizes = []
    real = infer_mod.losses.ChamferTarget

    class Spy(real):
        def __init__(self, points, trim=0.0):
            sizes.append(len(points))
            super().__init__(points, trim)

    monkeypatch.setattr(infer_mod.losses, "ChamferTarget", Spy)
    shape = test_meshes[0]
    f = make_fitter(loaded, "infer.n_restarts=1", "infer.stage1_steps=2", "infer.stage2_steps=3",
                    "infer.stage2_target_points=50")
    f.fit(shape, use_cache=False)
    full = min(shape.n_vertices, f.cfg.infer.max_target_points)
    # retrieval's own subset, then stage 2 on 50 points, then the final score on all of them
    assert sizes[-2:] == [50, full] and full > 50
    with pytest.raises(InputError, match="stage2_target_points"):
        make_fitter(loaded, "infer.stage2_target_points=-5")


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


def test_infer_seed_shifts_every_fits_seed(loaded, test_meshes):
    small = ("infer.n_restarts=1", "infer.stage1_steps=3", "infer.stage2_steps=3")
    shape = test_meshes[0]
    base, shifted = make_fitter(loaded, *small), make_fitter(loaded, *small, "infer.seed=1")
    a = shifted.fit(shape, use_cache=False)
    b = base.fit(shape, seed=1, use_cache=False)  # the same draws as seed 1 under infer.seed 0
    np.testing.assert_array_equal(a.template_deformed, b.template_deformed)
    c = base.fit(shape, use_cache=False)
    assert not np.array_equal(a.template_deformed, c.template_deformed)
    # its own cache key, while infer.seed=0 keeps the keys of older fits
    assert shifted.cache_key(shape) != base.cache_key(shape)
    assert make_fitter(loaded, *small, "infer.seed=0").cache_key(shape) == base.cache_key(shape)
    with pytest.raises(InputError, match="seed"):
        make_fitter(loaded, "infer.seed=-1")


def test_field_refinement_lowers_the_chamfer_of_the_kept_fit_only_when_asked(loaded, test_meshes):
    small = ("infer.n_restarts=1", "infer.stage1_steps=3", "infer.stage2_steps=3", "infer.orient=canonical")
    shape = test_meshes[0]
    base = make_fitter(loaded, *small)
    off = base.fit(shape, use_cache=False)
    assert "refine" not in off.history and "refine" not in off.timings
    # off (0 steps, and the refinement's other settings at their defaults) keeps the keys of older fits
    assert make_fitter(loaded, *small, "infer.refine_steps=0", "infer.refine_lr=1e-4").cache_key(shape) \
        == base.cache_key(shape)
    on = make_fitter(loaded, *small, "infer.refine_steps=30", "infer.refine_lr=1e-3")
    assert on.cache_key(shape) != base.cache_key(shape)
    res = on.fit(shape, use_cache=False)
    h = res.history["refine"]
    assert len(h) == 30 and min(h[-5:]) < h[0] and res.timings["refine"] > 0
    # the decisions before it are those of the fit without it: same start, same latent
    np.testing.assert_array_equal(res.latent.numpy(), off.latent.numpy())
    assert res.score < off.score  # the final Chamfer of the refined template
    # the quality figure and its warning stay those of the latent's own fit (their calibration), both scores beside
    assert res.quality["latent_score"] == off.score and res.quality["refined_score"] == res.score
    assert {k: off.quality[k] for k in off.quality} == {k: res.quality[k] for k in off.quality}
    from ifmatch.match import describe_fit
    assert "the field refinement took its Chamfer" in describe_fit("a", res)
    assert "refinement" not in describe_fit("a", off)
    assert chamfer(res.template_deformed, shape.vertices) < chamfer(off.template_deformed, shape.vertices)
    # a huge penalty weight keeps the latent's own field
    stiff = make_fitter(loaded, *small, "infer.refine_steps=5", "infer.refine_weight=1e9").fit(shape, use_cache=False)
    assert np.abs(stiff.template_deformed - off.template_deformed).max() < 0.02 * np.ptp(shape.vertices)
    for bad in ("infer.refine_steps=-1", "infer.refine_lr=0", "infer.refine_weight=-1", "infer.refine_points=0"):
        with pytest.raises(InputError, match="refine"):
            make_fitter(loaded, bad)


def test_refine_field_moves_the_latents_field_a_little_per_step_and_refuses_dropout(loaded, test_meshes):
    f = make_fitter(loaded, "infer.refine_steps=1")
    inp = f.prepare(test_meshes[0], 0)
    z = f.retrieve_starts(inp)[0].latent
    R = np.eye(3)
    refined, hist = f.refine_field(inp, z, R)
    assert len(hist) == 1 and len(refined) == len(f.model.deform_params(z[None]))
    tpl = f.t_surface[:50]
    with torch.no_grad():  # one Adam step moves every weight by about the learning rate at most
        moved = (f._deform(z, tpl, refined) - f._deform(z, tpl)).abs().max()
    assert 0 < float(moved) < 0.05
    assert make_fitter(loaded).refine_field(inp, z, R) == (None, [])
    from ifmatch.nets import Dropout

    defnet, kept = f.model.defnet, f.model.defnet.drop
    defnet.drop = Dropout(0.2, always=True)  # test-time dropout on DeFieldNet (the model is the module's: restored)
    try:
        with pytest.raises(InputError, match="dropout"):
            f.refine_field(inp, z, R)
    finally:
        defnet.drop = kept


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


# ----------------------------------------------------------------------------------------------------------
# the public steps of a fit
# ----------------------------------------------------------------------------------------------------------
def test_the_steps_of_a_fit_give_what_fit_gives(loaded, test_meshes, mesh_fit):
    f = make_fitter(loaded)
    shape = test_meshes[0]
    inp = f.prepare(shape, seed=0)
    starts = f.retrieve_starts(inp)
    assert len(starts) == f.cfg.infer.n_restarts == mesh_fit.n_starts
    assert [s.chamfer for s in starts] == sorted(s.chamfer for s in starts)
    assert len({s.index for s in starts}) == len(starts)  # different training latents
    for s in starts:
        assert torch.equal(s.latent, f.train_latents[s.index])
    best = None
    for k, s in enumerate(starts):
        z1, h1 = f.stage1(inp, s.latent, s.rotation)
        z2, h2 = f.stage2(inp, z1, s.rotation)
        score = f.final_score(inp, z2, s.rotation)
        if best is None or score < best[0]:
            best = (score, z2, s.rotation, h1, h2, k)
    score, z2, R, h1, h2, k = best
    assert (score, k, h1, h2) == (mesh_fit.score, mesh_fit.start, mesh_fit.history["stage1"],
                                  mesh_fit.history["stage2"])
    np.testing.assert_array_equal(f.template_in_input_frame(inp, z2, R), mesh_fit.template_deformed)


def test_stage2_reports_each_step(loaded, test_meshes):
    f = make_fitter(loaded, "infer.patience=0", "infer.min_delta=0", "infer.stage2_steps=6")
    inp = f.prepare(test_meshes[1], seed=0)
    s = f.retrieve_starts(inp)[0]
    seen = []
    z, hist = f.stage2(inp, s.latent, s.rotation, on_step=lambda n, z, c: seen.append((n, z, c)))
    assert [n for n, _, _ in seen] == list(range(1, 7)) and [c for _, _, c in seen] == hist
    assert not torch.equal(seen[0][1], seen[-1][1])  # the latent moves step by step
    # the returned latent is the one kept with the lowest Chamfer: as before the refactor, the latent after the
    # update of that step (EarlyStop sees the loss of the step and the updated latent)
    assert torch.equal(z, seen[int(np.argmin(hist))][1])


def test_fit_cache_object(tmp_path, mesh_fit):
    c = FitCache(tmp_path / "fits")
    assert c.get("k1") is None
    c.put("k1", mesh_fit)
    assert c.get("k1") is mesh_fit and (tmp_path / "fits" / "fit-k1.npz").exists()
    again = FitCache(tmp_path / "fits").get("k1")  # another process: from the file
    assert again.timings == {"cached": 0.0}
    np.testing.assert_array_equal(again.template_deformed, mesh_fit.template_deformed)
    mem = FitCache()
    mem.put("k", mesh_fit)
    assert mem.get("k") is mesh_fit and mem.folder is None


# ----------------------------------------------------------------------------------------------------------
# regression: a short fit stays what it was before the refactor of issue 13
# ----------------------------------------------------------------------------------------------------------
# Recorded with the code of commit 4a741d4 (before the refactor) by the calls of the test below, on the
# project's 2-core x86-64 machine: a fresh regression_config() model (seed 0, latents x 100 so that retrieval
# ranks clearly apart), the ellipsoid template, seed 3, input samples from _synthetic.fake_mesh_samples.
RECORDED_FIT_MESH = {
    "stage1": [
        640.8458251953125, 627.887451171875, 598.85498046875, 635.81884765625, 642.5567016601562, 658.7943115234375
    ],
    "stage2": [
        0.23155024647712708, 0.2315131425857544, 0.2314760982990265, 0.23143905401229858, 0.2314019501209259,
        0.2313648909330368
    ],
    "latent": [
        -0.891537606716156, -0.40996885299682617, -0.7963330149650574, 0.5687173008918762, 0.606134295463562,
        0.4758617877960205, 1.9587197303771973, -1.0720552206039429, -0.08041733503341675, 0.11974452435970306,
        -0.5970035791397095, -1.2409247159957886, -0.09322657436132431, -1.042542815208435, -0.30369752645492554,
        0.24897682666778564
    ],
    "template_mean": [0.26540615591507166, -0.20145193682111606, 0.08924720403329889],
    "template_rows": [
        [0.38102193937939227, -0.2829701362806638, 0.5658093009136167],
        [0.1406411119654251, -0.16434665270297294, -0.36576127767364003],
        [0.6751897514767905, 0.017357588141225844, 0.27969442628669344],
        [-0.04346442751486834, -0.5608706841850263, 0.11886335330807775],
    ],
    "score": 0.22935667634010315, "start": 0, "n_starts": 2,
}
RECORDED_FIT_CLOUD = {
    "stage1": [
        493.7842712402344, 493.2797546386719, 496.7408447265625, 457.9609680175781, 522.1253662109375,
        500.27874755859375
    ],
    "stage2": [
        0.16745442152023315, 0.16741374135017395, 0.16737312078475952, 0.1673324704170227, 0.16729184985160828,
        0.16725125908851624
    ],
    "latent": [
        -0.8933355212211609, -0.40890637040138245, -0.7958319783210754, 0.5677216053009033, 0.6019453406333923,
        0.4767041504383087, 1.9603625535964966, -1.0727676153182983, -0.07937529683113098, 0.11427298933267593,
        -0.5960220098495483, -1.2418746948242188, -0.09219053387641907, -1.043491244316101, -0.30265679955482483,
        0.24789029359817505
    ],
    "template_mean": [0.24960350591085592, -0.19225700734816656, 0.087701717104345],
    "template_rows": [
        [0.3755027112348045, -0.281038840063084, 0.6069648035772139],
        [0.11370931274757576, -0.1518533550571677, -0.40805227675415173],
        [0.6959417206009425, 0.046166299754488854, 0.2952350989519865],
        [-0.08685367881940148, -0.5838240458992507, 0.11992835595672391],
    ],
    "score": 0.1650918424129486, "start": 1, "n_starts": 2,
}

# Tolerance from float32 arithmetic (unit roundoff 6e-8): 12 Adam steps of the latent, each on means over
# <= 2 * 128 points (plus 2,000 Chamfer targets) whose summation order may change with the CPU; the Chamfer
# retrieval ranks the starts >= 1e-3 apart (relative), far above float32 noise.
FIT_RTOL, FIT_ATOL = 2e-4, 1e-6


@pytest.mark.parametrize("which", ["mesh", "cloud"])
def test_short_fit_matches_the_values_recorded_before_the_refactor(monkeypatch, which):
    cfg = regression_config()
    template, shapes = ellipsoid_training_data()
    torch.manual_seed(0)
    model = IFMatchModel(cfg.model, len(shapes))
    with torch.no_grad():
        model.latents.weight.mul_(100.0)
    n = cfg.infer.n_points
    monkeypatch.setattr(Fitter, "input_samples", lambda self, v, f, seed: fake_mesh_samples(v, 2 * n, 8 * n, seed))
    if which == "mesh":
        v, f = ellipsoid_mesh(1)
        shape, rec = Shape(vertices=v, faces=f, name="mesh"), RECORDED_FIT_MESH
    else:
        shape = Shape(vertices=ellipsoid_mesh(2, axes=(0.9, 1.2, 0.8), n_vertices=500)[0], name="cloud")
        rec = RECORDED_FIT_CLOUD
    r = Fitter(model, cfg, template).fit(shape, seed=3)
    assert (r.start, r.n_starts) == (rec["start"], rec["n_starts"])
    kw = dict(rtol=FIT_RTOL, atol=FIT_ATOL)
    for stage in ("stage1", "stage2"):
        np.testing.assert_allclose(r.history[stage], rec[stage], **kw, err_msg=stage)
    np.testing.assert_allclose(r.score, rec["score"], **kw)
    np.testing.assert_allclose(r.latent.numpy(), rec["latent"], **kw)
    np.testing.assert_allclose(r.template_deformed[[0, 50, 100, 199]], rec["template_rows"], **kw)
    np.testing.assert_allclose(r.template_deformed.mean(0), rec["template_mean"], **kw)


def test_latent_adam_is_torch_adam_bit_for_bit():
    from ifmatch.infer import LatentAdam

    torch.manual_seed(0)
    z1 = torch.randn(16, requires_grad=True)
    z2 = z1.detach().clone().requires_grad_(True)
    o1, o2 = torch.optim.Adam([z1], lr=1e-3), LatentAdam(z2, 1e-3)
    for i in range(50):
        g = torch.randn(16) * (i + 1)
        z1.grad = g.clone()
        o1.step()
        o2.step(g.clone())
        assert torch.equal(z1, z2), i
