"""Synthetic humans: layout and JSON contents, geometry and frame, determinism, split disjointness, cache pruning, CLI."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from ifmatch.data import humans, poses
from ifmatch.errors import InputError

TOPO = "notoes_collapse10pc"
N_TRAIN, N_TEST, SEED = 5, 3, 7


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    out = tmp_path_factory.mktemp("humans") / "a"
    res = humans.make_humans(out, N_TRAIN, N_TEST, SEED, TOPO, progress=False)
    return out, res


def load(path: Path) -> trimesh.Trimesh:
    return trimesh.load(path, process=False)


def test_layout_and_json(data):
    out, res = data
    names = [f"tr_reg_{i:03d}" for i in range(N_TRAIN + N_TEST)]
    assert sorted(p.name for p in (out / "meshes").iterdir()) == [n + ".ply" for n in names]
    assert (out / "template.ply").is_file()
    split = json.loads((out / "split.json").read_text())
    assert split == {"train": names[:N_TRAIN], "test": names[N_TRAIN:], "topology": TOPO, "seed": SEED}
    assert res["train"] == split["train"] and res["test"] == split["test"]
    params = json.loads((out / "params.json").read_text())
    assert params["seed"] == SEED and params["topology"] == TOPO
    assert [b["name"] for b in params["bodies"]] == names
    assert [b["split"] for b in params["bodies"]] == ["train"] * N_TRAIN + ["test"] * N_TEST
    for b in params["bodies"]:
        assert set(b["phenotype"]) == {"gender", "age", "muscle", "weight", "height", "proportions"}
        assert 18.0 <= b["morphological_age"] <= 75.0
        assert b["pose"]["template"] in poses.TEMPLATES
        assert set(b["pose"]["angles"]) == set(poses.JOINT_RANGES)
        assert b["inside_fraction"] <= params["self_intersection"]["max_inside_fraction"]
    assert params["streams"]["train"] != params["streams"]["test"]


def test_meshes_share_faces_and_are_watertight(data):
    out, _ = data
    model = humans.load_anny(TOPO)
    faces = model.get_triangular_faces().numpy()
    t = load(out / "template.ply")
    for p in sorted((out / "meshes").iterdir()):
        m = load(p)
        assert np.array_equal(m.faces, t.faces) and np.array_equal(m.faces, faces)
        assert len(m.vertices) == len(model.template_vertices)
        assert m.is_watertight and m.volume > 0  # outward normals
    assert t.is_watertight


def test_canonical_frame(data):
    out, _ = data
    t = load(out / "template.ply")
    ext = t.vertices.max(0) - t.vertices.min(0)
    assert 1.5 < ext[1] < 2.0 and ext[1] > 2 * ext[2]  # Y up, metres
    kp = np.load(out / "keypoints.npz")
    L = humans.KEYPOINT_LABELS.index
    templates = {b["name"]: b["pose"]["template"] for b in json.loads((out / "params.json").read_text())["bodies"]}
    for name in kp.files:
        k = kp[name]
        assert k.shape == (21, 3) and k.dtype == np.float32 and np.isfinite(k).all()
        # +X is the subject's left (no template crosses the hips over)
        assert k[L("left_hip"), 0] > k[L("right_hip"), 0]
        if templates[name] in ("stand", "arms_up", "arms_spread", "wide_arms", "wide_stance"):
            # faces +Z: toes ahead of the heels on a standing body
            heels_z = k[[L("left_heel"), L("right_heel")], 2].mean()
            toes_z = k[[L("left_big_toe"), L("right_big_toe")], 2].mean()
            assert toes_z > heels_z + 0.05
    assert sorted(kp.files) == sorted(json.loads((out / "split.json").read_text())["train"]
                                      + json.loads((out / "split.json").read_text())["test"])
    # pelvis at the origin: the hips straddle it
    k = kp["tr_reg_000"]
    mid = k[[L("left_hip"), L("right_hip")]].mean(0)
    assert np.linalg.norm(mid) < 0.15


def test_template_keypoints_on_rest_pose(data):
    out, _ = data
    model = humans.load_anny(TOPO)
    w = humans.keypoint_weights(model)
    assert w.shape == (21, len(model.template_vertices))
    assert torch.allclose(w.sum(1), torch.ones(21, dtype=w.dtype), atol=1e-3)
    t = load(out / "template.ply")
    k = w.numpy() @ t.vertices
    L = humans.KEYPOINT_LABELS.index
    assert k[L("nose"), 1] > k[L("left_shoulder"), 1] > k[L("left_hip"), 1] > k[L("left_knee"), 1]
    assert k[L("nose"), 2] > k[L("left_ear"), 2]  # nose in front of the ears (+Z)
    assert k[L("left_big_toe"), 2] > k[L("left_heel"), 2] + 0.1  # toes in front of the heels
    assert k[L("left_shoulder"), 0] > 0 > k[L("right_shoulder"), 0]


def test_standing_height(tmp_path):
    # a stand-only data set: height along Y between 1.45 and 2.05 m for every adult
    res = humans.make_humans(tmp_path, 4, 0, 3, TOPO, progress=False, bent_fraction=0.0)
    params = json.loads((tmp_path / "params.json").read_text())
    for b in params["bodies"]:
        v = load(tmp_path / "meshes" / f"{b['name']}.ply").vertices
        if b["pose"]["template"] in ("stand", "walk", "arms_spread"):
            assert 1.40 < np.ptp(v[:, 1]) < 2.05
    assert len(res["train"]) == 4


def test_determinism(data, tmp_path):
    out, _ = data
    humans.make_humans(tmp_path / "b", N_TRAIN, N_TEST, SEED, TOPO, progress=False)
    assert digest(out) == digest(tmp_path / "b")
    humans.make_humans(tmp_path / "c", N_TRAIN, N_TEST, SEED + 1, TOPO, progress=False)
    assert digest(out)["meshes/tr_reg_000.ply"] != digest(tmp_path / "c")["meshes/tr_reg_000.ply"]


def test_train_and_test_are_disjoint_and_test_stream_independent(data, tmp_path):
    out, _ = data
    params = json.loads((out / "params.json").read_text())

    def key(b):
        return (tuple(b["phenotype"][k] for k in sorted(b["phenotype"])),
                tuple(b["pose"]["angles"][k] for k in sorted(b["pose"]["angles"])))

    train = [key(b) for b in params["bodies"] if b["split"] == "train"]
    test = [key(b) for b in params["bodies"] if b["split"] == "test"]
    for ph_t, po_t in test:
        for ph_r, po_r in train:
            assert not np.allclose(ph_t, ph_r, atol=1e-6)
            assert not np.allclose(po_t, po_r, atol=1e-6)
    # the test bodies do not depend on how many training bodies are drawn
    humans.make_humans(tmp_path, N_TRAIN + 2, N_TEST, SEED, TOPO, progress=False)
    other = json.loads((tmp_path / "params.json").read_text())
    a = [key(b) for b in params["bodies"] if b["split"] == "test"]
    b = [key(x) for x in other["bodies"] if x["split"] == "test"]
    assert a == b


def test_self_intersection_detects_overlap():
    box = trimesh.creation.box((1.0, 1.0, 1.0))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    assert humans.self_intersection_fraction(v, f) == 0.0
    # a second box overlapping the first: its corners inside the first count
    v2 = np.concatenate([v, v + 0.25])
    f2 = np.concatenate([f, f + len(v)])
    frac = humans.self_intersection_fraction(v2, f2)
    assert 0.05 < frac < 0.5


def test_rejection_gives_up_with_a_clear_error(tmp_path):
    # a negative threshold rejects every body: the redraw loop must stop with a clear error
    with pytest.raises(InputError, match="self-intersection"):
        humans.make_humans(tmp_path, 3, 0, 11, TOPO, progress=False, max_inside_fraction=-1.0, max_rounds=2)


def test_template_phenotype_is_prior_mean():
    model = humans.load_anny(TOPO)
    ph, age = humans.sample_phenotypes(model, 3000, 0)
    assert ph.shape == (3000, 6) and age.min() >= 18.0 and age.max() <= 75.0
    mean = dict(zip(model.phenotype_labels, ph.mean(0)))
    for k, v in humans.TEMPLATE_PHENOTYPE.items():
        assert abs(mean[k] - v) < 0.03, k
    # torch's global RNG is untouched
    state = torch.random.get_rng_state()
    humans.sample_phenotypes(model, 5, 1)
    assert torch.equal(state, torch.random.get_rng_state())


def test_bad_arguments(tmp_path):
    with pytest.raises(InputError):
        humans.make_humans(tmp_path, 0, 1, 0, TOPO, progress=False)
    with pytest.raises(InputError):
        humans.make_humans(tmp_path, 2, -1, 0, TOPO, progress=False)
    with pytest.raises(InputError):
        humans.make_humans(tmp_path, 2, 0, -3, TOPO, progress=False)
    with pytest.raises(InputError):
        humans.load_anny("smplx")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError):
        humans.make_humans(tmp_path / "file", 2, 0, 0, TOPO, progress=False)


def test_prune_anny_cache_on_fake_folder(tmp_path):
    v = tmp_path / "v14"
    v.mkdir()
    names = {
        "c_a": "build_compact_model_data_aaa.safetensors", "m_a": "build_model_data_aaa.safetensors",
        "l_a": "load_data_aaa.safetensors",
        "m_b": "build_model_data_bbb.safetensors", "l_b": "load_data_bbb.safetensors",  # compact b missing
        "other": "notes.txt",
    }
    for n in names.values():
        (v / n).write_bytes(b"x")
    configs = [
        (names["c_a"], [names["m_a"], names["l_a"], names["c_a"]]),  # a compact file is never deleted
        ("build_compact_model_data_bbb.safetensors", [names["m_b"], names["l_b"]]),
    ]
    deleted = humans.prune_anny_cache(tmp_path, configs)
    assert sorted(p.name for p in deleted) == sorted([names["m_a"], names["l_a"]])
    left = sorted(p.name for p in v.iterdir())
    assert left == sorted([names["c_a"], names["m_b"], names["l_b"], names["other"]])
    assert humans.prune_anny_cache(tmp_path / "missing", configs) == []


def test_cache_files_of_names_the_real_compact_file():
    # read-only check of the key mirroring against anny's real cache: the compact file this model was read from
    from anny.paths import get_anny_cache_path

    model = humans.load_anny(TOPO)
    compact, inter = humans.cache_files_of(model)
    assert compact.startswith("build_compact_model_data_") and compact.endswith(".safetensors")
    assert any(n.startswith("build_model_data_") for n in inter)
    folders = [p for p in Path(get_anny_cache_path()).iterdir() if p.is_dir()]
    assert any((f / compact).is_file() for f in folders)


def test_cli(tmp_path, capsys):
    from ifmatch.cli import main

    code = main(["data", "humans", "--out", str(tmp_path / "d"), "--n-train", "2", "--n-test", "1",
                 "--seed", "4", "--topology", TOPO, "--no-progress"])
    assert code == 0
    assert "2 train + 1 test" in capsys.readouterr().out
    split = json.loads((tmp_path / "d" / "split.json").read_text())
    assert split["seed"] == 4 and len(split["test"]) == 1
    assert main(["data", "humans", "--out", str(tmp_path / "e"), "--n-train", "0", "--topology", TOPO]) == 2
    assert "n_train" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["data", "humans", "--help"])
    assert "--n-test" in capsys.readouterr().out
