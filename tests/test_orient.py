"""Input conventions (ifmatch.orient): hypotheses, frame normalisation, the decision, overrides, fit quality."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from _fixtures import humans_dir, quick_cfg, quick_run, train_set  # noqa: F401
from ifmatch import cli, orient
from ifmatch.checkpoint import load_model, template_of
from ifmatch.commands import orient_overrides
from ifmatch.config import ORIENT_AXES, InferConfig, apply_overrides
from ifmatch.data.io import Shape, load_map, load_shape, normalise, save_mesh
from ifmatch.data.openworld import random_transform
from ifmatch.errors import InputError
from ifmatch.infer import Fitter
from ifmatch.match import Matcher


def _is_rotation(R):
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0)


# ----------------------------------------------------------------------------------------------------------
# hypotheses
@pytest.mark.parametrize("axis", ORIENT_AXES)
def test_up_to_y_takes_each_axis_up(axis):
    R = orient.up_to_y(orient.axis_vector(axis))
    _is_rotation(R)
    np.testing.assert_allclose(R @ orient.axis_vector(axis), [0, 1, 0], atol=1e-12)


def test_axis_names_are_checked():
    assert orient.axis_vector("+Z").tolist() == [0, 0, 1]
    with pytest.raises(InputError):
        orient.axis_vector("w")
    with pytest.raises(InputError):
        InferConfig(orient_up="up")
    with pytest.raises(InputError):
        InferConfig(orient="maybe")


def test_hypotheses_cover_every_up_axis_and_yaw():
    pts = np.random.default_rng(0).normal(size=(200, 3)) * [1, 3, 0.5]
    hyps = orient.hypotheses(pts, 12)
    assert len(hyps) == (6 + 4) * 12
    for h in hyps:
        _is_rotation(h["rotation"])
        np.testing.assert_allclose(h["rotation"] @ h["up"], [0, 1, 0], atol=1e-9)  # its up direction goes up
    ups = {h["up_name"] for h in hyps if h["source"] == "axis"}
    assert ups == set(ORIENT_AXES)
    assert sorted({h["yaw"] for h in hyps}) == [30.0 * k for k in range(12)]


def test_the_truth_of_random_file_conventions_is_near_a_hypothesis():
    # any facing, Y/Z up, tilt <= 20 degrees: the grid's nearest rotation is within the 30-degree success
    # radius (yaw half-step 15, tilt 20: at most 25 degrees)
    rng = np.random.default_rng(1)
    hyps = orient.hypotheses(np.eye(3), 12, principal=False)
    worst = 0.0
    for _ in range(60):
        tf = random_transform(rng)
        worst = max(worst, min(orient.rotation_angle_deg(h["rotation"] @ tf.rotation) for h in hyps))
    assert worst <= 25.5


def test_principal_axes_absorb_a_tilt():
    # an elongated body tilted by 18 degrees: a principal-axis hypothesis is within a few degrees of the truth
    rng = np.random.default_rng(2)
    body = rng.normal(size=(2000, 3)) * [0.2, 0.9, 0.1]
    tilt = orient._rot_x(18.0) @ orient.yaw_rotation(37.0)
    pts = body @ tilt.T
    hyps = orient.hypotheses(pts, 12)
    best = min(orient.rotation_angle_deg(h["rotation"] @ tilt) for h in hyps if h["source"] == "pca")
    best_axis = min(orient.rotation_angle_deg(h["rotation"] @ tilt) for h in hyps if h["source"] == "axis")
    assert best < 8.0 < best_axis


def test_frame_normalisation_is_the_bbox_of_the_rotated_shape():
    rng = np.random.default_rng(3)
    v = rng.normal(size=(300, 3)) * [0.3, 0.9, 0.2]
    np.testing.assert_allclose(orient.frame_normalisation(v, np.eye(3)).centre, normalise(v)[1].centre)
    assert orient.frame_normalisation(v, np.eye(3)).scale == normalise(v)[1].scale
    tf = random_transform(rng)
    R = tf.rotation.T  # the true file -> canonical rotation
    n = orient.frame_normalisation(tf.apply(v), R)
    x = n.apply(tf.apply(v)) @ R.T
    np.testing.assert_allclose(0.5 * (x.min(0) + x.max(0)), 0, atol=1e-9)  # bbox-centred in the fitted frame
    np.testing.assert_allclose(x, normalise(v)[0], atol=1e-9)  # unit, offset and rotation all undone
    # the file-frame bbox would not be centred in the fitted frame
    x_old = normalise(tf.apply(v))[0] @ R.T
    assert np.abs(0.5 * (x_old.min(0) + x_old.max(0))).max() > 1e-3


def test_describe_reads_the_conventions_back():
    rng = np.random.default_rng(4)
    v = rng.normal(size=(400, 3)) * [0.2, 0.5, 0.1] + [0, 0.9, 0]  # a 1.8 m tall blob, metres, Y up
    v[:, 1] = np.clip(v[:, 1], 0.0, 1.8)
    v[0, 1], v[1, 1] = 0.0, 1.8
    Z = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # canonical -> Z up
    f = 1000.0 * v @ Z.T + [5000, -200, 30]
    R = orient.yaw_rotation(0) @ orient.up_to_y(np.array([0, 0, 1.0]))
    n = orient.frame_normalisation(f, R)
    d = orient.describe(R, f, n)
    assert d["up_axis"] == "z" and d["tilt_deg"] == 0
    assert d["unit"] == "1 unit = 1 mm" and d["height"] == pytest.approx(1800, rel=1e-6)
    d2 = orient.describe(orient.yaw_rotation(90) @ R, f, n)
    assert d2["up_axis"] == "z" and d2["yaw_deg"] == pytest.approx(90)


def test_rule_scores_and_refinement_picks():
    e = {"chamfer": 0.01, "sdf_abs": 0.02, "normal": float("nan"), "mahal": 1.0, "det": 0.1}
    assert orient.rule_score(e, "chamfer") == pytest.approx(math.log(0.01))
    # a NaN term (a point cloud's normals) counts 0
    assert orient.rule_score(e, "chamfer+sdf+normal") == pytest.approx(math.log(0.01) + math.log(0.02))
    hyps = orient.hypotheses(np.eye(3), 12, principal=False)
    coarse = np.arange(len(hyps), dtype=float)
    picked = orient.pick_for_refinement(hyps, coarse, 2)
    assert picked[0] == 0
    # the best one's partner (same up, facing + 180 degrees) is always refined
    assert any(hyps[i]["up_name"] == hyps[0]["up_name"] and hyps[i]["yaw"] == 180.0 for i in picked)


def test_given_orientation_and_the_cli_overrides():
    assert orient_overrides(None, None, False) == []
    assert orient_overrides("z", 90, False) == ["infer.orient_up=z", "infer.orient_yaw=90.0"]
    assert orient_overrides(None, None, True) == ["infer.orient=canonical"]
    cfg = apply_overrides(quick_cfg(), orient_overrides("-z", 45, False))
    v = np.random.default_rng(0).normal(size=(50, 3))
    inp = SimpleNamespace(shape=Shape(vertices=v), normalisation=None)
    d = orient.decide(SimpleNamespace(cfg=cfg), inp, np.random.default_rng(0))
    assert d.how == "given"
    np.testing.assert_allclose(d.rotation @ [0, 0, -1.0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(d.rotation, orient.yaw_rotation(45) @ orient.up_to_y(np.array([0, 0, -1.0])))


# ----------------------------------------------------------------------------------------------------------
# with a model
@pytest.fixture(scope="module")
def loaded(quick_run):
    model, cfg, state = load_model(quick_run["ckpt"])
    return model, cfg, template_of(state)


@pytest.fixture(scope="module")
def body(humans_dir):
    name = json.loads((humans_dir / "split.json").read_text())["test"][0]
    return load_shape(humans_dir / "meshes" / f"{name}.ply")


def test_canonical_reproduces_the_fit_of_the_steps(loaded, body):
    # --canonical runs exactly the steps of a fit as before the search existed: prepare, retrieve_starts,
    # stage 1, stage 2, final_score, best start kept; the search's own stream leaves the fit's untouched
    model, cfg, tpl = loaded
    f = Fitter(model, apply_overrides(cfg, ["infer.orient=canonical"]), tpl)
    res = f.fit(body, use_cache=False)
    inp = f.prepare(body, seed=0)
    best = None
    for s in f.retrieve_starts(inp):
        z1, _ = f.stage1(inp, s.latent, s.rotation)
        z2, _ = f.stage2(inp, z1, s.rotation)
        sc = f.final_score(inp, z2, s.rotation)
        if best is None or sc < best[0]:
            best = (sc, z2, s.rotation)
    np.testing.assert_array_equal(res.template_deformed, f.template_in_input_frame(inp, best[1], best[2]))
    np.testing.assert_array_equal(res.rotation, np.eye(3))
    assert res.orientation["how"] == "canonical" and not math.isfinite(res.quality["margin"])
    assert set(res.quality) >= {"chamfer_rel", "unexplained", "p95", "margin", "poor"}


def test_search_records_its_hypotheses_and_is_cached(loaded, body, tmp_path):
    model, cfg, tpl = loaded
    f = Fitter(model, apply_overrides(cfg, ["infer.orient=search", "infer.orient_steps=3", "infer.orient_yaws=4",
                                            "infer.orient_first_steps=2", "infer.orient_refine=3"]),
               tpl, cache_dir=tmp_path)
    res = f.fit(body)
    # round 2: the 2 kept and the best one's partner (unless it is one of them)
    assert res.orientation["how"] == "search" and len(res.orientation["scores"]) in (2, 3)
    assert {s["round"] for s in res.orientation["scores"]} == {2}
    best = min(res.orientation["scores"], key=lambda s: s["score"])
    np.testing.assert_allclose(best["up"], np.asarray(res.orientation["rotation"]).T @ [0, 1, 0], atol=1e-3)
    assert math.isfinite(res.quality["margin"]) and res.quality["margin"] >= 0
    _ = [np.testing.assert_allclose(np.asarray(res.orientation["rotation"]), res.rotation)]
    again = Fitter(model, f.cfg, tpl, cache_dir=tmp_path).fit(body)  # from the disk cache
    assert again.orientation == json.loads(json.dumps(res.orientation)) and again.quality == res.quality


def test_the_shipped_model_decides_a_rotated_body(body):
    # the shipped model on a body in file conventions (Z up, millimetres, offset, a yaw): the decision is
    # within 30 degrees of the truth, and the unit is read back
    m = Matcher(overrides=["infer.stage1_steps=5", "infer.stage2_steps=10", "infer.n_restarts=1"])
    c = body.vertices
    tf = random_transform(np.random.default_rng(11))
    tf = type(tf)(up=tf.up, unit="mm", scale=1000.0, offset=np.array([300.0, -50, 1200]), yaw_deg=tf.yaw_deg,
                  tilt_deg=tf.tilt_deg, tilt_axis=tf.tilt_axis, rotation=tf.rotation)
    shape = Shape(vertices=tf.apply(c), faces=body.faces, name="filed")
    res = m.fit(shape)
    E = res.rotation @ tf.rotation  # the identity for a perfect decision
    up_err = math.degrees(math.acos(np.clip(E[1, 1], -1, 1)))
    facing_err = math.degrees(math.acos(np.clip(E[2, 2], -1, 1)))
    assert up_err < 25 and facing_err < 45, (up_err, facing_err)  # grid steps: 30 degrees of yaw
    assert res.orientation["unit"] == "1 unit = 1 mm"


def test_quality_warning_fires_on_a_random_cloud_and_not_on_a_body(body):
    # the default step budget (the warning's thresholds are for real fits), one start
    m = Matcher(overrides=["infer.n_restarts=1", "infer.orient=canonical"])
    good = m.fit(Shape(vertices=body.vertices, faces=body.faces, name="body"))
    cloud = np.random.default_rng(5).uniform(-0.8, 0.8, size=(1500, 3))
    bad = m.fit(Shape(vertices=cloud, name="cloud"))
    assert bad.quality["poor"] and not good.quality["poor"], (bad.quality, good.quality)
    assert bad.quality["unexplained"] > 3 * good.quality["unexplained"]


def test_cli_prints_the_decision_and_warns(body, humans_dir, tmp_path, capsys):
    a = save_mesh(tmp_path / "a.ply", body.vertices * 100.0 @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]).T,
                  body.faces)
    b = tmp_path / "b.xyz"
    np.savetxt(b, np.random.default_rng(6).uniform(-1, 1, size=(800, 3)))
    fast = ["--set", "infer.stage1_steps=3", "--set", "infer.stage2_steps=5", "--set", "infer.n_restarts=1"]
    assert cli.main(["match", str(a), str(b), "--out", str(tmp_path / "m.txt"), "--up", "z", "--yaw", "0",
                     *fast]) == 0
    cap = capsys.readouterr()
    assert "source: frame given: up z (tilt 0 deg), yaw 0 deg, 1 unit = 1 cm" in cap.out
    assert "warning: target fits poorly" in cap.err  # a random cloud (the source's 5 steps decide nothing)
    assert len(load_map(tmp_path / "m.txt")) == len(body.vertices)


def test_benchmark_rows_carry_the_quality_and_the_rotation():
    from ifmatch.eval.score import row_extras
    from ifmatch.infer import FitResult
    from ifmatch.match import row_quality

    R = orient.yaw_rotation(30) @ orient.up_to_y(np.array([0, 0, 1.0]))
    fit = FitResult(latent=torch.zeros(4), rotation=R, normalisation=normalise(np.eye(3) + 1)[1],
                    template_deformed=np.zeros((3, 3)),
                    orientation={"how": "search", "up_axis": "z", "tilt_deg": 0.0, "yaw_deg": 30.0,
                                 "unit": "1 unit = 1 m"},
                    quality={"chamfer_rel": 0.02, "unexplained": 0.01, "p95": 0.03, "margin": 0.5, "poor": False})
    ex = row_extras(object(), {"quality_source": row_quality(fit), "quality_target": row_quality(fit)})
    assert ex["quality_source_chamfer_rel"] == 0.02 and ex["quality_target_poor"] is False
    assert ex["quality_source_up_axis"] == "z" and ex["quality_source_yaw_deg"] == 30.0
    np.testing.assert_allclose(np.array(ex["quality_source_rotation"].split(), float).reshape(3, 3), R, atol=1e-6)


# ----------------------------------------------------------------------------------------------------------
# the facing check (infer.orient_facing_check): a second full fit turned by 180 degrees about up
def _decide_as(monkeypatch, rotation, how="search"):
    def decide(fitter, inp, rng):
        v = np.asarray(inp.shape.vertices, np.float64)
        return orient.Decision(np.asarray(rotation, np.float64), orient.frame_normalisation(v, rotation), how,
                               margin=0.5)
    monkeypatch.setattr(orient, "decide", decide)


def test_turned_decision_is_the_180_degree_partner_about_up():
    R = orient.yaw_rotation(40) @ orient.up_to_y(np.array([0, 0, 1.0]))
    v = np.random.default_rng(0).normal(size=(300, 3)) * [1, 3, 0.5] + [4, 0, -2]
    t = orient.turned_decision(orient.Decision(R, orient.frame_normalisation(v, R), "search"), v)
    np.testing.assert_allclose(t.rotation.T @ [0, 1, 0], R.T @ [0, 1, 0], atol=1e-12)  # same up
    assert abs(orient.rotation_angle_deg(t.rotation @ R.T) - 180.0) < 1e-6
    ref = orient.frame_normalisation(v, t.rotation)
    np.testing.assert_allclose(t.normalisation.centre, ref.centre) and np.testing.assert_allclose(
        t.normalisation.scale, ref.scale)


def test_facing_check_keeps_the_lower_chamfer_in_file_units(loaded, body, monkeypatch):
    model, cfg, tpl = loaded
    R = orient.yaw_rotation(180.0)
    _decide_as(monkeypatch, R)
    fast = ["infer.stage1_steps=3", "infer.stage2_steps=5", "infer.n_restarts=1", "infer.orient_facing_rule=chamfer"]
    off = Fitter(model, apply_overrides(cfg, fast + ["infer.orient_facing_check=false"]), tpl).fit(
        body, use_cache=False)
    assert "facing_check" not in off.orientation
    np.testing.assert_allclose(off.rotation, R)
    on = Fitter(model, apply_overrides(cfg, fast + ["infer.orient_facing_check=true"]), tpl).fit(body, use_cache=False)
    fc = on.orientation["facing_check"]
    a, b = fc["file_scores"]
    assert math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0
    assert fc["kept"] == ("turned" if b < a else "search")
    expect = np.eye(3) if fc["kept"] == "turned" else R
    np.testing.assert_allclose(on.rotation, expect, atol=1e-9)
    # the kept fit's own score, in the kept frame's normalised units
    assert math.isclose(on.score * on.normalisation.scale ** 2, min(a, b), rel_tol=1e-9)
    # a search kept its own facing gives the same fit as without the check
    if fc["kept"] == "search":
        np.testing.assert_array_equal(on.template_deformed, off.template_deformed)
    # only a searched frame is checked: a given one is the user's
    _decide_as(monkeypatch, R, how="given")
    given = Fitter(model, apply_overrides(cfg, fast + ["infer.orient_facing_check=true"]), tpl).fit(
        body, use_cache=False)
    assert "facing_check" not in given.orientation


def test_facing_rules():
    assert orient.facing_keeps_turned([2.0, 1.0], [0.1, 0.3]) is True  # chamfer: the lower Chamfer
    assert orient.facing_keeps_turned([2.0, 1.0], [0.1, 0.3], "unexplained") is False
    assert orient.facing_keeps_turned([1.0, 2.0], [0.3, 0.1], "unexplained") is True
    assert orient.facing_keeps_turned([2.0, 1.0], [0.2, 0.2], "unexplained") is True  # tie: the Chamfer
    with pytest.raises(InputError, match="resolve 'auto' first"):
        orient.facing_keeps_turned([1.0, 2.0], [0.1, 0.2], "auto")
    assert orient.resolve_facing_rule("auto", True) == "unexplained"
    assert orient.resolve_facing_rule("auto", False) == "chamfer"
    assert orient.resolve_facing_rule("chamfer", True) == "chamfer"
    with pytest.raises(InputError, match="orient_facing_rule"):
        orient.resolve_facing_rule("votes", True)


def test_facing_choice_is_the_argmin_of_the_rule_over_every_checked_fit():
    assert orient.facing_choice([3.0, 2.0, 1.0], [0.1, 0.2, 0.3]) == 2  # chamfer
    assert orient.facing_choice([3.0, 2.0, 1.0], [0.1, 0.2, 0.3], "unexplained") == 0
    assert orient.facing_choice([3.0, 2.0, 1.0], [0.2, 0.1, 0.1], "unexplained") == 2  # tie: the Chamfer
    assert orient.facing_choice([1.0, 1.0, 1.0], [0.1, 0.1, 0.1], "unexplained") == 0  # full tie: the first
    assert orient.facing_choice([1.0], [0.5]) == 0
    with pytest.raises(InputError, match="2 Chamfer figures for 3"):
        orient.facing_choice([1.0, 2.0], [0.1, 0.2, 0.3])
    with pytest.raises(InputError, match="resolve 'auto' first"):
        orient.facing_choice([1.0, 2.0], [0.1, 0.2], "auto")


def _survivor_decision(v, alternatives):
    R = orient.yaw_rotation(40) @ orient.up_to_y(np.array([0, 0, 1.0]))
    alts = [orient.yaw_rotation(a) @ R for a in alternatives]  # the survivors: yaws relative to the decision
    return orient.Decision(R, orient.frame_normalisation(v, R), "search", alternatives=alts), R


@pytest.mark.parametrize("alternatives, expect", [
    ((), ["turned"]),
    ((90.0,), ["turned", "survivor1"]),  # far from both: one more frame
    ((200.0,), ["survivor1"]),  # 20 deg from the turned frame: the survivor stands in for it
    ((20.0, 270.0), ["turned", "survivor2"]),  # survivor 1 is the decision's own neighbourhood: left out
])
def test_facing_candidates_of_the_survivors(alternatives, expect):
    v = np.random.default_rng(0).normal(size=(300, 3)) * [1, 3, 0.5] + [4, 0, -2]
    d, R = _survivor_decision(v, alternatives)
    got = orient.facing_candidates(d, v, "survivors")
    assert [name for name, _ in got] == expect
    for name, c in got:
        k = 180.0 if name == "turned" else alternatives[int(name[len("survivor"):]) - 1]
        np.testing.assert_allclose(c.rotation, orient.yaw_rotation(k) @ R, atol=1e-12)
        ref = orient.frame_normalisation(v, c.rotation)  # each frame with its own normalisation
        np.testing.assert_allclose(c.normalisation.centre, ref.centre)
        assert c.normalisation.scale == ref.scale and c.how == "search"
    # "turned" (the default) ignores the survivors
    assert [name for name, _ in orient.facing_candidates(d, v, "turned")] == ["turned"]
    with pytest.raises(InputError, match="orient_facing_candidates"):
        orient.facing_candidates(d, v, "all")


def test_decide_hands_the_other_survivors_on_best_first(loaded, body):
    model, cfg, tpl = loaded
    quick = ["infer.orient=search", "infer.orient_yaws=4", "infer.orient_principal=false", "infer.orient_refine=3",
             "infer.orient_first_steps=2", "infer.orient_steps=2", "infer.orient_keep=2"]
    f = Fitter(model, apply_overrides(cfg, quick), tpl)
    d = orient.decide(f, f.prepare(body, 0), np.random.default_rng(0))
    assert len(d.alternatives) == len(d.scores) - 1 >= 1
    ranked = sorted(d.scores, key=lambda s: s["score"])
    for R, s in zip(d.alternatives, ranked[1:]):  # each alternative is the hypothesis of its score row
        expect = orient.yaw_rotation(s["yaw"]) @ orient.up_to_y(np.asarray(s["up"]))
        np.testing.assert_allclose(R, expect, atol=1e-3)


def test_facing_check_with_survivors_fits_each_frame_and_keeps_the_rules_choice(loaded, body, monkeypatch):
    model, cfg, tpl = loaded
    R = orient.yaw_rotation(180.0)
    v = np.asarray(body.vertices, np.float64)

    def decide(fitter, inp, rng):  # a search whose round 2 kept a second frame, 90 degrees away
        return orient.Decision(R, orient.frame_normalisation(v, R), "search", margin=0.5,
                               alternatives=[orient.yaw_rotation(90.0) @ R])
    monkeypatch.setattr(orient, "decide", decide)
    fast = ["infer.stage1_steps=3", "infer.stage2_steps=5", "infer.n_restarts=1"]
    cfg3 = apply_overrides(cfg, fast + ["infer.orient_facing_candidates=survivors"])
    on = Fitter(model, cfg3, tpl).fit(body, use_cache=False)
    fc = on.orientation["facing_check"]
    assert fc["labels"] == ["search", "turned", "survivor1"] and len(fc["file_scores"]) == len(fc["unexplained"]) == 3
    k = orient.facing_choice(fc["file_scores"], fc["unexplained"], fc["rule"])
    assert fc["kept"] == fc["labels"][k]
    frames = [R, orient.yaw_rotation(180.0) @ R, orient.yaw_rotation(90.0) @ R]
    np.testing.assert_allclose(on.rotation, frames[k], atol=1e-9)
    assert math.isclose(on.quality["unexplained"], fc["unexplained"][k], rel_tol=1e-12)
    from ifmatch.match import row_quality  # the benchmark rows carry every checked frame's figures
    row = row_quality(on)
    assert row["facing_kept"] == fc["kept"]
    assert [row[f"facing_unexplained_{n}"] for n in fc["labels"]] == fc["unexplained"]
    assert [row[f"facing_chamfer_{n}"] for n in fc["labels"]] == fc["file_scores"]
    for n, Rf in zip(fc["labels"], frames):
        np.testing.assert_allclose(np.array(row[f"facing_rotation_{n}"].split(), float).reshape(3, 3), Rf, atol=1e-6)
    # "survivors" is the default; "turned" checks the turned frame only, and its fits keep the cache keys they
    # had before the option existed (the setting is left out of the key at that value)
    assert Fitter(model, apply_overrides(cfg, fast), tpl).cache_key(body) == Fitter(model, cfg3, tpl).cache_key(body)
    two = Fitter(model, apply_overrides(cfg, fast + ["infer.orient_facing_candidates=turned"]), tpl)
    assert two.fit(body, use_cache=False).orientation["facing_check"]["labels"] == ["search", "turned"]
    assert two.cache_key(body) != Fitter(model, cfg3, tpl).cache_key(body)
    with pytest.raises(InputError, match="orient_facing_candidates"):
        apply_overrides(cfg, ["infer.orient_facing_candidates=all"])


def test_facing_check_unexplained_rule_keeps_the_fit_that_explains_more_of_the_input(loaded, body, monkeypatch):
    model, cfg, tpl = loaded
    R = orient.yaw_rotation(180.0)
    _decide_as(monkeypatch, R)
    fast = ["infer.stage1_steps=3", "infer.stage2_steps=5", "infer.n_restarts=1"]
    on = Fitter(model, apply_overrides(cfg, fast), tpl).fit(  # the default rule ("auto": a mesh)
        body, use_cache=False)
    fc = on.orientation["facing_check"]
    u, c = fc["unexplained"], fc["file_scores"]
    assert all(0.0 <= x <= 1.0 for x in u)
    assert fc["kept"] == ("turned" if (u[1], c[1]) < (u[0], c[0]) else "search")
    # the recorded share is the kept fit's quality figure
    assert math.isclose(on.quality["unexplained"], u[fc["kept"] == "turned"], rel_tol=1e-12)
    assert fc["rule"] == "unexplained"
    # "auto" (the default) keeps the Chamfer rule for a point cloud
    cloud = Shape(vertices=np.asarray(body.vertices), name="cloud")
    fc = Fitter(model, apply_overrides(cfg, fast), tpl).fit(cloud, use_cache=False).orientation["facing_check"]
    assert fc["rule"] == "chamfer" and fc["kept"] == ("turned" if fc["file_scores"][1] < fc["file_scores"][0]
                                                      else "search")
    with pytest.raises(InputError, match="orient_facing_rule"):
        apply_overrides(cfg, ["infer.orient_facing_rule=votes"])


def test_the_shipped_model_turns_a_back_to_front_decision_around(body, monkeypatch):
    # a body whose search ended facing backwards (the decision turned by 180 degrees from the truth): the
    # second full fit at the turned facing fits better, and the check keeps it
    tf = random_transform(np.random.default_rng(3))
    shape = Shape(vertices=tf.apply(body.vertices), faces=body.faces, name="filed")
    truth = np.asarray(tf.rotation).T  # file -> canonical
    _decide_as(monkeypatch, orient.yaw_rotation(180.0) @ truth)
    m = Matcher(overrides=["infer.stage1_steps=40", "infer.stage2_steps=80", "infer.n_restarts=1",
                           "infer.orient_facing_check=true"])
    res = m.fit(shape)
    assert res.orientation["facing_check"]["kept"] == "turned", res.orientation["facing_check"]
    assert orient.rotation_angle_deg(res.rotation @ truth.T) < 1e-6
