"""Pose sampler: ranges, determinism, records -> tensor, and sign conventions checked on posed anny bodies."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from ifmatch.data import poses
from ifmatch.errors import InputError
from ifmatch.data.io import anny_to_canonical

TOPO = "notoes_collapse10pc"


@pytest.fixture(scope="module")
def model():
    from ifmatch.data.humans import load_anny

    return load_anny(TOPO)


@pytest.fixture(scope="module")
def rig(model):
    return poses.PoseRig.from_model(model)


def neutral(rig: poses.PoseRig) -> dict[str, float]:
    """anny's rest pose in anatomical angles."""
    a = {k: 0.0 for k in poses.ALL_DOFS}
    for s in "lr":
        a[f"sh_elev_{s}"] = rig.rest_arm_elevation
        a[f"elbow_flex_{s}"] = rig.rest_elbow_bend
    return a


def joints(model, pose: torch.Tensor) -> np.ndarray:
    """Posed bone heads (B, bone_count, 3) in the canonical frame."""
    with torch.no_grad():
        out = model(pose_parameters=pose.to(model.dtype))
    rel = out["bone_poses"] @ torch.linalg.inv(out["rest_bone_poses"])
    h = out["rest_bone_heads"]
    hh = torch.cat([h, torch.ones_like(h[..., :1])], -1)[..., None]
    return anny_to_canonical((rel @ hh)[..., :3, 0].numpy())


def test_rest_geometry(rig):
    assert 30 < rig.rest_elbow_bend < 55
    assert 30 < rig.rest_arm_elevation < 55
    assert rig.bone_count == len(rig.bone_labels)


def test_neutral_angles_give_rest_pose(rig):
    t = poses.pose_tensor(rig, [neutral(rig)])
    assert t.shape == (1, rig.bone_count, 4, 4)
    # the rest arm is ~1 degree out of the frontal plane, so the swing is not exactly identity
    assert torch.allclose(t, torch.eye(4, dtype=t.dtype).expand_as(t), atol=0.03)


def test_sample_poses_shapes_ranges_and_json(rig):
    t, recs = poses.sample_poses(rig, 40, np.random.default_rng(0), bent_fraction=0.1)
    assert t.shape == (40, rig.bone_count, 4, 4)
    r = t[..., :3, :3]
    assert torch.allclose(r @ r.transpose(-1, -2), torch.eye(3, dtype=t.dtype).expand_as(r), atol=1e-10)
    assert torch.allclose(torch.linalg.det(r), torch.ones(r.shape[:2], dtype=t.dtype), atol=1e-10)
    assert torch.all(t[..., :3, 3] == 0)
    assert sum(rec["template"] == "bent" for rec in recs) == 4
    for rec in recs:
        for k, (lo, hi) in poses.JOINT_RANGES.items():
            assert lo <= rec["angles"][k] <= hi
    assert json.loads(json.dumps(recs)) == recs
    # records rebuild the exact tensor
    assert torch.equal(poses.pose_tensor(rig, recs), t)


def test_determinism_and_seed_forms(rig):
    a = poses.sample_poses(rig, 10, 3)[1]
    b = poses.sample_poses(rig, 10, np.random.default_rng(3))[1]
    c = poses.sample_poses(rig, 10, 4)[1]
    assert a == b and a != c


def test_every_template_is_drawn(rig):
    _, recs = poses.sample_poses(rig, 300, 0, bent_fraction=0.0)
    assert {r["template"] for r in recs} == set(poses.DEFAULT_TEMPLATES)


def test_bad_input(rig):
    with pytest.raises(InputError):
        poses.sample_poses(rig, 3, 0, templates=["moonwalk"])
    with pytest.raises(InputError):
        poses.sample_poses(rig, 3, 0, bent_fraction=1.5)
    with pytest.raises(InputError):
        poses.sample_poses(rig, 3, None)
    with pytest.raises(InputError):
        poses.pose_tensor(rig, [{"hip_flex_l": 3.0}])


def set_angle(rig, **kw) -> torch.Tensor:
    a = neutral(rig)
    a.update(kw)
    return poses.pose_tensor(rig, [a])


def test_knee_flexion_moves_foot_backwards(model, rig):
    ix = rig.bone_labels.index
    j0 = joints(model, set_angle(rig))[0]
    j1 = joints(model, set_angle(rig, knee_flex_l=90.0, knee_flex_r=90.0))[0]
    for s in "LR":
        foot, knee = ix(f"foot.{s}"), ix(f"lowerleg01.{s}")
        assert j1[foot, 2] < j0[foot, 2] - 0.2  # canonical -Z is backwards
        assert j1[foot, 1] > j0[foot, 1] + 0.1  # and the foot comes up
        assert np.allclose(j1[knee], j0[knee], atol=1e-6)


def test_hip_flexion_and_abduction(model, rig):
    ix = rig.bone_labels.index
    j0 = joints(model, set_angle(rig))[0]
    jf = joints(model, set_angle(rig, hip_flex_l=80.0, hip_flex_r=80.0))[0]
    ja = joints(model, set_angle(rig, hip_abd_l=40.0, hip_abd_r=40.0))[0]
    for s, sign in (("L", 1), ("R", -1)):
        k = ix(f"lowerleg01.{s}")
        assert jf[k, 2] > j0[k, 2] + 0.2  # knee forwards (+Z)
        assert sign * (ja[k, 0] - j0[k, 0]) > 0.1  # knee away from the midline (+X is the subject's left)


def test_spine_flexion_bends_forwards(model, rig):
    ix = rig.bone_labels.index
    j0 = joints(model, set_angle(rig))[0]
    j1 = joints(model, set_angle(rig, spine_flex=60.0))[0]
    h = ix("head")
    assert j1[h, 2] > j0[h, 2] + 0.2 and j1[h, 1] < j0[h, 1] - 0.05
    jl = joints(model, set_angle(rig, spine_lat=30.0))[0]
    assert jl[h, 0] > j0[h, 0] + 0.1  # towards the subject's left


def elbow_angle(j: np.ndarray, rig, s: str) -> float:
    ix = rig.bone_labels.index
    u = j[ix(f"lowerarm01.{s}")] - j[ix(f"upperarm01.{s}")]
    f = j[ix(f"wrist.{s}")] - j[ix(f"lowerarm01.{s}")]
    return float(np.degrees(np.arccos(u @ f / np.linalg.norm(u) / np.linalg.norm(f)))), np.cross(u, f)


@pytest.mark.parametrize("flex", [0.0, 30.0, 90.0, 140.0])
def test_elbow_flexion_is_anatomical_and_never_hyperextends(model, rig, flex):
    j0 = joints(model, set_angle(rig))[0]
    j = joints(model, set_angle(rig, elbow_flex_l=flex, elbow_flex_r=flex))[0]
    for s in "LR":
        ang, axis = elbow_angle(j, rig, s)
        _, axis0 = elbow_angle(j0, rig, s)
        assert abs(ang - flex) < 3.0
        if flex > 5:  # the bend is on the same side as anny's natural rest bend (not a hyperextension)
            assert axis @ axis0 > 0


def test_arm_elevation_in_degrees_from_hanging(model, rig):
    ix = rig.bone_labels.index
    for elev in (20.0, 90.0, 170.0):
        j = joints(model, set_angle(rig, sh_elev_l=elev, sh_elev_r=elev))[0]
        for s in "LR":
            u = j[ix(f"lowerarm01.{s}")] - j[ix(f"upperarm01.{s}")]
            got = np.degrees(np.arccos(-u[1] / np.linalg.norm(u)))  # angle to straight down (-Y)
            assert abs(got - elev) < 4.0
    jp = joints(model, set_angle(rig, sh_elev_l=90.0, sh_plane_l=90.0))[0]
    u = jp[ix("lowerarm01.L")] - jp[ix("upperarm01.L")]
    assert u[2] > 0.8 * np.linalg.norm(u)  # plane 90 = arm straight forwards (+Z)


def test_arms_up_raises_hands_above_head(model, rig):
    ix = rig.bone_labels.index
    t, _ = poses.sample_poses(rig, 12, 0, templates=["arms_up"], bent_fraction=0.0)
    j = joints(model, t)
    for s in "LR":
        assert np.all(j[:, ix(f"wrist.{s}"), 1] > j[:, ix("head"), 1])
    t, _ = poses.sample_poses(rig, 12, 0, templates=["stand"], bent_fraction=0.0)
    j = joints(model, t)
    assert np.all(j[:, ix("wrist.L"), 1] < j[:, ix("neck01"), 1])


def test_wide_stance_and_arms_spread_cover_wide_poses(rig):
    _, recs = poses.sample_poses(rig, 30, 1, templates=["wide_stance"], bent_fraction=0.0)
    assert np.median([r["angles"]["hip_abd_l"] for r in recs]) > 25
    _, recs = poses.sample_poses(rig, 30, 1, templates=["arms_spread"], bent_fraction=0.0)
    assert np.median([r["angles"]["sh_elev_r"] for r in recs]) > 75


def test_mirror_swaps_sides(rig):
    _, recs = poses.sample_poses(rig, 40, 2, templates=["kick"], bent_fraction=0.0)
    for r in recs:
        a = r["angles"]
        kicking = "l" if not r["mirrored"] else "r"
        other = "r" if kicking == "l" else "l"
        assert a[f"hip_flex_{kicking}"] > a[f"hip_flex_{other}"]
    assert {r["mirrored"] for r in recs} == {True, False}


def test_bent_poses_are_strongly_bent(rig):
    _, recs = poses.sample_poses(rig, 20, 5, bent_fraction=1.0)
    assert all(r["template"] == "bent" for r in recs)
    assert min(r["angles"]["spine_flex"] for r in recs) > 30


# ---------------------------------------------------------------------------------------------------------
# families
from dataclasses import replace  # noqa: E402

from ifmatch.data import coverage, pose_templates  # noqa: E402


@pytest.mark.parametrize("family", list(poses.FAMILIES))
def test_every_template_of_every_family_is_valid(rig, family):
    fam = poses.FAMILIES[family]
    for name in fam.templates:
        t, recs = poses.sample_poses(rig, 12, 0, templates=[name], bent_fraction=0.0, family=family)
        r = t[..., :3, :3]
        assert torch.isfinite(t).all()
        assert torch.allclose(r @ r.transpose(-1, -2), torch.eye(3, dtype=t.dtype).expand_as(r), atol=1e-10)
        assert torch.allclose(torch.linalg.det(r), torch.ones(r.shape[:2], dtype=t.dtype), atol=1e-10)
        for rec in recs:
            assert rec["template"] == name and set(rec["angles"]) == set(fam.limits)
            for k, (lo, hi) in fam.limits.items():
                assert lo <= rec["angles"][k] <= hi and np.isfinite(rec["angles"][k]), (name, k)
        assert json.loads(json.dumps(recs)) == recs
        assert torch.equal(poses.pose_tensor(rig, recs), t)
    # the wide limits contain the classic ones: a classic pose is a valid wide pose
    for k, (lo, hi) in poses.JOINT_RANGES.items():
        assert poses.FAMILIES["wide"].limits[k][0] <= lo and hi <= poses.FAMILIES["wide"].limits[k][1]


def test_unknown_family_and_bent_in_open_world(rig):
    with pytest.raises(InputError, match="pose family"):
        poses.sample_poses(rig, 3, 0, family="nosuch")
    with pytest.raises(InputError, match="bent"):
        poses.sample_poses(rig, 3, 0, family="open_world", bent_fraction=0.1)


def test_wide_never_samples_the_held_out_region_but_would_without_the_rule():
    n = 3000
    recs = poses.sample_records(n, 0, family="wide")
    assert not any(pose_templates.in_held_out_region(r["angles"]) for r in recs)
    raw = poses.sample_records(n, 0, family=replace(poses.FAMILIES["wide"], exclude=None))
    hits = {b for r in raw for b in pose_templates.held_out_boxes(r["angles"])}
    assert hits == set(pose_templates.HELD_OUT_BOXES)  # the rule is what keeps them out
    ow = poses.sample_records(400, 1, family="open_world")
    assert all(pose_templates.in_held_out_region(r["angles"]) for r in ow)
    assert {b for r in ow for b in pose_templates.held_out_boxes(r["angles"])} == set(pose_templates.HELD_OUT_BOXES)


def test_held_out_boxes_on_hand_made_poses(rig):
    a = neutral(rig)
    assert pose_templates.held_out_boxes(a) == []
    g = {**a, **{f"{k}_{s}": v for s in "lr" for k, v in (("sh_elev", 100.0), ("sh_plane", 0.0), ("elbow_flex", 90.0))}}
    assert pose_templates.held_out_boxes(g) == ["goalpost"]
    assert pose_templates.held_out_boxes({**g, "elbow_flex_r": 30.0}) == []  # one arm only
    s = {**a, "spine_lat": 30.0, "sh_elev_r": 150.0}
    assert pose_templates.held_out_boxes(s) == ["side_stretch"]
    assert pose_templates.held_out_boxes({**a, "spine_lat": 30.0, "sh_elev_l": 150.0}) == []  # concave side
    k = {**a, "hip_abd_r": 50.0, "knee_flex_r": 10.0, "hip_abd_l": 5.0}
    assert pose_templates.held_out_boxes(k) == ["side_leg_raise"]


def posed_keypoints(model, rig, n, seed, **kw):
    from ifmatch.data.humans import TEMPLATE_PHENOTYPE, _posed

    t, recs = poses.sample_poses(rig, n, seed, dtype=model.dtype, **kw)
    ph = np.tile([[TEMPLATE_PHENOTYPE[k] for k in model.phenotype_labels]], (n, 1))
    return _posed(model, ph, t)[1], recs


def test_wide_family_covers_what_it_should(model, rig):
    # fractions measured on the keypoints of posed bodies (so a sign error in the sampler shows up)
    kp_w, _ = posed_keypoints(model, rig, 500, 0, family="wide")
    kp_c, _ = posed_keypoints(model, rig, 500, 0, family="classic")
    w, c = coverage.coverage(kp_w), coverage.coverage(kp_c)
    floors = {"arm_above_head": 0.10, "arms_crossed": 0.01, "hand_behind_back": 0.02, "hand_behind_head": 0.02,
              "wide_stance_75cm": 0.04, "knee_over_90": 0.25, "both_knees_over_90": 0.12, "one_leg_lifted": 0.04,
              "bent_forward_legs_vertical": 0.03, "torso_twist_over_40": 0.025}
    for k, lo in floors.items():
        assert w[k] >= lo, (k, w[k])
    for k in ("arms_crossed", "hand_behind_back", "hand_behind_head", "bent_forward_legs_vertical",
              "torso_twist_over_40"):
        assert w[k] > 2 * c[k] + 0.005, (k, w[k], c[k])  # what the classic sampler (nearly) never made


@pytest.mark.parametrize("template, predicate", [
    ("arms_crossed", "arms_crossed"), ("hands_behind_back", "hand_behind_back"),
    ("hands_behind_head", "hand_behind_head"), ("arms_overhead", "arm_above_head"),
    ("turn", "torso_twist_over_40"), ("bend_toes", "bent_forward_legs_vertical"),
    ("one_leg_front", "one_leg_lifted"), ("one_leg_back", "one_leg_lifted"), ("kneel_both", "knee_over_90"),
    ("deep_crouch", "both_knees_over_90"), ("wide_stance_deep", "wide_stance_75cm"),
])
def test_each_new_template_makes_its_pose(model, rig, template, predicate):
    kp, _ = posed_keypoints(model, rig, 40, 2, family="wide", templates=[template], bent_fraction=0.0)
    assert coverage.coverage(kp)[predicate] >= 0.6


def test_root_pitch_and_pelvis_twist_signs(model, rig):
    ix = rig.bone_labels.index
    j0 = joints(model, set_angle(rig))[0]
    j1 = joints(model, set_angle(rig, root_pitch=60.0))[0]
    h, f = ix("head"), ix("foot.L")
    assert j1[h, 2] > j0[h, 2] + 0.2 and j1[f, 2] < j0[f, 2] - 0.2  # head forwards (+Z), feet backwards
    # a pelvis twist turns both knees the same way round the vertical
    fam = poses.FAMILIES["wide"]
    a = {**neutral(rig), "root_pitch": 0.0}
    rng = np.random.default_rng(0)
    rec = poses._draw("t", replace(fam, templates={"t": {"pelvis_twist": (30.0, 30.0)}}), rng)
    a.update(hip_rot_l=rec["hip_rot_l"] - 0.0, hip_rot_r=rec["hip_rot_r"])
    assert rec["hip_rot_l"] - rec["hip_rot_r"] > 30.0  # +t on the left, -t on the right (mirrored convention)
    jt = joints(model, poses.pose_tensor(rig, [a]))[0]
    for s in "LR":
        toe = ix(f"toe1-1.{s}")
        d0, d1 = j0[toe] - j0[ix(f"foot.{s}")], jt[toe] - jt[ix(f"foot.{s}")]
        turn = np.degrees(np.arctan2(d1[0], d1[2]) - np.arctan2(d0[0], d0[2]))
        assert turn > 15.0, (s, turn)  # both feet turn towards +X (the same world direction)


def test_open_world_goalpost_forearms_point_up(model, rig):
    kp, _ = posed_keypoints(model, rig, 20, 3, family="open_world", templates=["goalpost"], bent_fraction=0.0)
    L = __import__("ifmatch.data.humans", fromlist=["KEYPOINT_LABELS"]).KEYPOINT_LABELS.index
    for s in ("left", "right"):
        assert np.all(kp[:, L(f"{s}_wrist"), 1] > kp[:, L(f"{s}_elbow"), 1] + 0.1)  # hands above the elbows
