"""Synthetic humans: layout and JSON contents, geometry and frame, determinism, split disjointness, cache pruning, CLI."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from ifmatch.data import humans, pose_templates, poses, shapes
from ifmatch.errors import InputError

TOPO = "notoes_collapse10pc"
N_TRAIN, N_TEST, SEED = 5, 3, 7

# sha256 of every file `make_humans(out, n_train, n_test, seed, TOPO)` wrote with ifmatch 0.1 (commit 4a741d4),
# before the pose/shape families existed; split.json / params.json hashed without the later "family" key.
CLASSIC_HASHES = {
    (5, 3, 7): {
        "keypoints.npz": "52d675f6d169810f3b1058816da217e65620753c4ea237d7613f90899e40b472",
        "meshes/tr_reg_000.ply": "6153a49bc91e4aed12bb2f1817feb73166413947eff7a4562951ad19991308a6",
        "meshes/tr_reg_001.ply": "945cb5bb9204fb35366bd4302ff1f27bea4b3d3579515aa584deb9c2cc5de229",
        "meshes/tr_reg_002.ply": "81f6394181b7c2ca0f22943505751ca4ff96471812804f3d24103c449ae561ee",
        "meshes/tr_reg_003.ply": "222715bd8c9122661da966abce4367a07e27ce43382473eb4a3a0ec8c45388f2",
        "meshes/tr_reg_004.ply": "1b7b31c867e0fc68e954345163a390e4d768c9459593e790cf21d2b08ff7df25",
        "meshes/tr_reg_005.ply": "e82bc1db8fb0d39333c9ae372dea195e1ed17afa20ccc8351e55148042d2ad5a",
        "meshes/tr_reg_006.ply": "92bce92e13f8d69fb9119798d4e4716f5c4670b3984a601fb9244990f8d0bd34",
        "meshes/tr_reg_007.ply": "ece2620eb8aade176025d13c3c23bc868f4405155e1c2709f0da9cc4ee98577f",
        "params.json": "34ec3d67f0a1c3fd2eacb9a8ba9485d71040e3b448936e0645cdde67185d1864",
        "split.json": "e12f16bf1668258edbe8c81748f58ab70700f50923d97d6cdb1603ee236ab0a3",
        "template.ply": "4812c09ca525c212171c9fbd269f14c1293632bc8fbd1606ab849d9ce6aeb14b",
    },
    (6, 2, 123): {
        "keypoints.npz": "676f7204eb12b292a9828a1d50975db939229a7c4275bd41424a94ff873b51ad",
        "meshes/tr_reg_000.ply": "8a2d884662b5896c9006f825a81be8dacea036e1198328d3b6025d5b4a3f1c1c",
        "meshes/tr_reg_001.ply": "909d8e57e7b9b2e4efd1cc5a5b095469052e49a438b628fa4a1f0c1be85a1a07",
        "meshes/tr_reg_002.ply": "982ca0bd1bf34d88041158c6586fba2bb72c648325e1f5f150395d28656bc4a2",
        "meshes/tr_reg_003.ply": "ca45e39ac8e50b8ba25f8e8f26396a9d45e8e028c1be61dea62aeb1aab27cdf0",
        "meshes/tr_reg_004.ply": "eb2841b47d61100ce1834b9159d112735243642cb63a2b974de7eef07665f663",
        "meshes/tr_reg_005.ply": "d8e1ba36e6e147f723990b198b08fdd75eac0cedb5c8cd1963cd3be17b89b8e5",
        "meshes/tr_reg_006.ply": "ddc744dee6a54d194409d79ac4d198746f42727ceb3cb961d428e914b6e2e9d4",
        "meshes/tr_reg_007.ply": "ff75cf6bb5eb16214c68883cebdcaae30fdf9af13b6b7ecaebb5bdea3799d8a2",
        "params.json": "f1c968b1a161b9866a1e9903681846c78ce2b355bd886b63d974d8ad0900cfa0",
        "split.json": "8ec49ff0b422db59010f9cc780abf2cc0adc7be10484c01c8205dfc253584d01",
        "template.ply": "4812c09ca525c212171c9fbd269f14c1293632bc8fbd1606ab849d9ce6aeb14b",
    },
}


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
    assert split == {"train": names[:N_TRAIN], "test": names[N_TRAIN:], "topology": TOPO, "seed": SEED,
                     "family": "classic"}
    assert res["train"] == split["train"] and res["test"] == split["test"]
    params = json.loads((out / "params.json").read_text())
    assert params["seed"] == SEED and params["topology"] == TOPO and params["family"] == "classic"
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


# ---------------------------------------------------------------------------------------------------------
# families: classic byte for byte, wide recorded and held out
def classic_digest(folder: Path) -> dict[str, str]:
    """sha256 per file, split.json / params.json without their "family" key (added after ifmatch 0.1)."""
    out = {}
    for p in sorted(folder.rglob("*")):
        if not p.is_file():
            continue
        data = p.read_bytes()
        if p.name in ("split.json", "params.json"):
            obj = json.loads(data)
            assert obj.pop("family") == "classic"
            data = humans._json_bytes(obj)
        out[str(p.relative_to(folder))] = hashlib.sha256(data).hexdigest()
    return out


def test_classic_family_is_byte_identical_to_ifmatch_0_1(data, tmp_path):
    out, _ = data
    assert classic_digest(out) == CLASSIC_HASHES[(N_TRAIN, N_TEST, SEED)]
    humans.make_humans(tmp_path, 6, 2, 123, TOPO, family="classic", progress=False)
    assert classic_digest(tmp_path) == CLASSIC_HASHES[(6, 2, 123)]


@pytest.fixture(scope="module")
def wide(tmp_path_factory):
    out = tmp_path_factory.mktemp("wide")
    res = humans.make_humans(out, 8, 2, 5, TOPO, family="wide", progress=False)
    return out, res


def test_wide_family_is_recorded_and_differs_from_classic(wide, data):
    out, res = wide
    split = json.loads((out / "split.json").read_text())
    params = json.loads((out / "params.json").read_text())
    assert split["family"] == params["family"] == res["family"] == "wide"
    assert params["pose_sampler"]["family"] == "wide" and params["pose_sampler"]["held_out_region_excluded"]
    assert params["shape_prior"]["morphological_age_range"] == [18.0, 80.0]
    assert set(res["drawn_by_template"]) <= set(poses.FAMILIES["wide"].templates)
    for b in params["bodies"]:
        assert 18.0 <= b["morphological_age"] <= 80.0
        assert b["pose"]["template"] in poses.FAMILIES["wide"].templates
        assert set(b["pose"]["angles"]) == set(poses.FAMILIES["wide"].limits)
        assert not pose_templates.in_held_out_region(b["pose"]["angles"])
        assert not shapes.in_held_out_shape(b["phenotype"], shapes.HELD_OUT_MARGIN)[0]
        assert b["inside_fraction"] <= params["self_intersection"]["max_inside_fraction"]
    for p in (out / "meshes").iterdir():
        m = load(p)
        assert m.is_watertight and np.isfinite(m.vertices).all()
    assert digest(out)["meshes/tr_reg_000.ply"] != digest(data[0])["meshes/tr_reg_000.ply"]


def test_wide_shapes_span_the_whole_range():
    model = humans.load_anny(TOPO)
    ph, age = shapes.sample_shapes(model, 3000, 0, "wide")
    cols = dict(zip(model.phenotype_labels, ph.T))
    assert ph.shape == (3000, 6) and np.isfinite(ph).all() and ph.min() >= 0 and ph.max() <= 1
    assert age.min() >= 18.0 and age.max() <= 80.0 and age.min() < 19.0 and age.max() > 79.0
    assert np.mean(age > 75.0) > 0.05  # beyond the classic prior's 75
    for k in ("weight", "muscle", "height", "proportions", "gender"):
        assert cols[k].min() < 0.02 and cols[k].max() > 0.98, k
        assert np.mean(cols[k] < 0.1) > 0.03 and np.mean(cols[k] > 0.9) > 0.03, k
    # the classic prior's heights stay in its bulk: the wide family is wider
    ph_c, age_c = shapes.sample_shapes(model, 3000, 0, "classic")
    h_c = ph_c[:, list(model.phenotype_labels).index("height")]
    assert np.mean(h_c > 0.7) < 0.01 < np.mean(cols["height"] > 0.7)
    assert age_c.max() <= 75.0
    # held out by construction: never within the margin of the open-world block
    assert not shapes.in_held_out_shape(cols, shapes.HELD_OUT_MARGIN).any()
    ph_o, _ = shapes.sample_shapes(model, 500, 1, "open_world")
    assert shapes.in_held_out_shape(dict(zip(model.phenotype_labels, ph_o.T))).all()


def test_shape_families_are_deterministic_and_bad_family_refused(tmp_path):
    model = humans.load_anny(TOPO)
    a, _ = shapes.sample_shapes(model, 50, 3, "wide")
    b, _ = shapes.sample_shapes(model, 50, np.random.default_rng(3), "wide")
    assert np.array_equal(a, b)
    with pytest.raises(InputError, match="shape family"):
        shapes.sample_shapes(model, 5, 0, "nosuch")
    with pytest.raises(InputError, match="body family"):
        humans.make_humans(tmp_path, 2, 0, 0, TOPO, family="open_world", progress=False)


def test_non_empty_folder_needs_overwrite(tmp_path, capsys):
    from ifmatch.cli import main

    d = tmp_path / "d"
    args = ["data", "humans", "--out", str(d), "--n-train", "3", "--seed", "1", "--topology", TOPO, "--no-progress"]
    assert main(args) == 0
    before = digest(d)
    assert main(args[:5] + ["2"] + args[6:]) == 2  # same folder, fewer bodies: refused, nothing touched
    assert "not empty" in capsys.readouterr().err and digest(d) == before
    assert main(args[:5] + ["2"] + args[6:] + ["--overwrite"]) == 0
    assert sorted(p.name for p in (d / "meshes").iterdir()) == ["tr_reg_000.ply", "tr_reg_001.ply"]
    assert json.loads((d / "split.json").read_text())["train"] == ["tr_reg_000", "tr_reg_001"]
    (tmp_path / "e").mkdir()
    (tmp_path / "e" / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match="not empty"):
        humans.make_humans(tmp_path / "e", 2, 0, 0, TOPO, progress=False, overwrite=False)


@pytest.mark.parametrize("bad, words", [
    (["--n-train", "0"], "n_train"), (["--n-train", "2", "--n-test", "-1"], "n_test"),
    (["--n-train", "2", "--seed", "-3"], "seed"), (["--n-train", "2", "--family", "nosuch"], "family"),
    (["--n-train", "2", "--bent-fraction", "1.5"], "bent_fraction"),
])
def test_cli_bad_counts_and_seeds_are_one_line_errors(tmp_path, capsys, bad, words):
    from ifmatch.cli import main

    assert main(["data", "humans", "--out", str(tmp_path / "x"), "--topology", TOPO, *bad]) == 2
    err = capsys.readouterr().err.strip()
    assert words in err and len(err.splitlines()) == 1 and "Traceback" not in err


# ---------------------------------------------------------------------------------------------------------
# first use of anny: stdout kept, cache build shown
def test_load_anny_keeps_sys_stdout(monkeypatch):
    # A first build imports anny's warp helpers, whose import sets sys.stdout = sys.__stdout__ (a Jupyter
    # kernel's stream is lost). Do the same inside the construction and check that load_anny undoes it.
    import io
    import sys

    import anny

    real, swapped = anny.Anny, []

    def building(*args, **kwargs):
        # what anny/utils/warp_mesh_utils.py does at import (re-importing it costs a warp init: simulated)
        sys.stdout = sys.stderr
        sys.stdout = sys.__stdout__
        swapped.append(sys.stdout is not mine)
        return real(*args, **kwargs)

    monkeypatch.setattr(anny, "Anny", building)
    monkeypatch.setattr(humans, "_MODELS", {})
    mine = io.StringIO()
    monkeypatch.setattr(sys, "stdout", mine)
    model = humans.load_anny(TOPO, progress=False)
    assert swapped == [True]  # the helper really replaced it (so this test can fail)
    assert sys.stdout is mine and model is humans._MODELS[TOPO]


def test_cache_build_progress_speaks_only_when_files_are_written(tmp_path):
    import io
    import threading
    import time

    stream = io.StringIO()
    with humans.CacheBuildProgress(tmp_path, "topology 'x'", interval=0.05, stream=stream) as quiet:
        time.sleep(0.3)  # a warm construction: nothing written, quick
    assert quiet.messages == 0 and stream.getvalue() == ""
    with humans.CacheBuildProgress(tmp_path, "topology 'x'", interval=0.05, stream=stream, patience=0.1) as slow:
        time.sleep(0.4)  # a first build parses for a while before it writes: announced after `patience`
    assert slow.messages == 1 and "builds its cache" in stream.getvalue()
    stream = io.StringIO()

    def write():
        for i in range(4):
            (tmp_path / f"build_{i}.bin").write_bytes(b"\0" * 1_000_000)
            time.sleep(0.1)

    with humans.CacheBuildProgress(tmp_path, "topology 'x'", interval=0.05, stream=stream,
                                   expected_mb=4.0) as loud:
        t = threading.Thread(target=write)
        t.start()
        t.join()
        time.sleep(0.3)
    text = stream.getvalue()
    assert loud.messages == 1 and text.count("builds its cache") == 1 and "anny cache" in text
