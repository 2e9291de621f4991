"""Open-world benchmark: layout read by the evaluator, held out by construction, exact transforms, determinism."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ifmatch.data import humans, openworld, pose_templates, shapes
from ifmatch.data.io import load_mesh, load_shape
from ifmatch.errors import InputError

TOPO = "notoes_collapse10pc"
KW = dict(topology=TOPO, remesh_vertices=(300, 400), progress=False)


def digest(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def ow(tmp_path_factory):
    out = tmp_path_factory.mktemp("ow") / "bench"
    res = openworld.make_open_world(out, 3, 5, n_val=2, **KW)
    return out, res


def test_layout_is_a_variants_benchmark(ow):
    from ifmatch.eval.benchmark import load_benchmark

    out, res = ow
    assert res["test"]["names"] == ["ow_000", "ow_001", "ow_002"] and res["val"]["names"] == ["owval_000", "owval_001"]
    for split, names in (("test", res["test"]["names"]), ("val", res["val"]["names"])):
        index, by_variant = load_benchmark(out / split / "bench")
        assert list(by_variant) == list(openworld.VARIANTS)
        for v, ents in by_variant.items():
            assert [e.shape for e in ents] == names
            for e in ents:
                assert e.file.is_file() and e.gt.is_file()
                assert (out / split / "bench" / e.source).resolve() == (out / split / "clean" / "meshes"
                                                                      / f"{e.shape}.ply").resolve()
        split_json = json.loads((out / split / "clean" / "split.json").read_text())
        assert split_json["test"] == names and split_json["family"] == "open_world"
        kp = np.load(out / split / "clean" / "keypoints.npz")
        assert sorted(kp.files) == names and kp[names[0]].shape == (21, 3)
    desc = json.loads((out / "open_world.json").read_text())
    assert "--clean" in desc["evaluate"]["test"] and desc["bodies"] == {"test": 3, "val": 2}


def test_held_out_by_construction(ow):
    out, _ = ow
    for split in ("test", "val"):
        params = json.loads((out / split / "clean" / "params.json").read_text())
        assert params["family"] == "open_world"
        for b in params["bodies"]:
            assert pose_templates.in_held_out_region(b["pose"]["angles"])  # the wide family never is
            assert b["pose"]["template"] in pose_templates.OPEN_WORLD_TEMPLATES
            assert shapes.in_held_out_shape(b["phenotype"])[0]  # the wide family keeps a margin away
            assert 18.0 <= b["morphological_age"] <= 80.0
    a = json.loads((out / "test" / "clean" / "params.json").read_text())["bodies"]
    b = json.loads((out / "val" / "clean" / "params.json").read_text())["bodies"]
    assert all(x["phenotype"] != y["phenotype"] for x in a for y in b)  # separate streams


def test_transforms_are_stored_exact_and_invertible(ow):
    out, _ = ow
    bench = out / "test" / "bench"
    index = json.loads((bench / "variants.json").read_text())
    stored = json.loads((bench / "transforms.json").read_text())
    ups, units = set(), set()
    for e in index["entries"]:
        tf = openworld.FileTransform.from_json(e["transform"])
        assert stored[f"{e['variant']}/{e['shape']}"] == e["transform"]
        R = tf.rotation
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-12) and np.isclose(np.linalg.det(R), 1.0)
        assert tf.scale == openworld.UNITS[tf.unit] and 0 <= tf.tilt_deg <= 20 and 0 <= tf.yaw_deg < 360
        assert np.allclose(R, openworld.up_rotation(tf.up) @ openworld._axis_angle(tf.tilt_axis, tf.tilt_deg)
                           @ openworld._axis_angle(np.array([0.0, 1.0, 0.0]), tf.yaw_deg))
        ups.add(tf.up)
        units.add(tf.unit)
        clean = load_mesh(out / "test" / "clean" / "meshes" / f"{e['shape']}.ply")
        pts = load_shape(bench / e["file"]).vertices
        gt = np.load(bench / e["gt"])
        assert len(gt) == len(pts) and gt.min() >= -1 and gt.max() < len(clean.vertices)
        if e["variant"] in ("remeshed", "partial"):
            assert (gt >= 0).all()
        back = tf.invert(pts)
        assert np.allclose(tf.apply(back), pts, atol=1e-6 * tf.scale)
        ok = gt >= 0
        # back in the clean frame (metres) each point lies next to its ground-truth clean vertex
        d = np.linalg.norm(back[ok] - clean.vertices[gt[ok]], axis=1)
        assert np.median(d) < 0.06, (e["variant"], np.median(d))
        # ... and the file frame is not the clean one (units, offset)
        assert np.median(np.linalg.norm(pts[ok] - clean.vertices[gt[ok]], axis=1)) > 0.1
        if e["variant"] == "remeshed":
            assert 240 <= len(pts) <= 520  # the remesher hits its target to ~20%
            assert not np.array_equal(load_mesh(bench / e["file"]).faces.shape, clean.faces.shape)
            if tf.tilt_deg < 15:  # the up axis is where the body is tallest
                ext = np.ptp(back @ R.T, axis=0)
                assert int(np.argmax(ext)) == {"Y": 1, "Z": 2}[tf.up]
    assert len(index["entries"]) == 15 and (len(ups) > 1 or len(units) > 1)


def test_oracle_alignment_scores_near_zero_through_the_evaluator(ow, tmp_path):
    """A method that knows the source's ground truth and the target's stored transform scores ~0 through the
    evaluator, nearest neighbours in the file frames do not: files, gt, clean meshes and transforms agree."""
    from ifmatch.eval.benchmark import evaluate_benchmark

    out, _ = ow
    bench = out / "test" / "bench"
    tfs = {k: openworld.FileTransform.from_json(v) for k, v in json.loads((bench / "transforms.json").read_text()).items()}

    def oracle(src, tgt):  # source gt -> the target body's clean vertex -> its file point, by the stored transform
        gt = np.load(bench / f"{src.name}.gt.npy")
        clean_t = load_mesh(out / "test" / "clean" / "meshes" / f"{tgt.name.split('/')[1]}.ply").vertices
        return cKDTree(tfs[tgt.name].invert(tgt.vertices)).query(clean_t[np.maximum(gt, 0)])[1]

    def naive(src, tgt):
        return cKDTree(tgt.vertices).query(src.vertices)[1]

    evaluate_benchmark(bench, {"oracle": oracle, "naive": naive}, tmp_path, clean_dir=out / "test" / "clean",
                       progress=False, variants=["remeshed", "partial"])
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert all(r["status"] == "ok" for r in rows) and len(rows) == 2 * 2 * 3

    def err(method, variant):
        return [r["error_x100"] for r in rows if r["method"] == method and r["variant"] == variant]

    # what is left for the oracle is the discretisation of ~350-point shapes (and, for partial, the source
    # points whose counterpart was cut from the target)
    assert max(err("oracle", "remeshed")) < 3.0 and np.mean(err("oracle", "partial")) < 6.0
    assert min(err("naive", "remeshed") + err("naive", "partial")) > 10.0


def test_determinism_and_seed(tmp_path):
    kw = dict(n_val=0, variants=["remeshed", "noisy_cloud"], **KW)
    openworld.make_open_world(tmp_path / "a", 2, 1, **kw)
    openworld.make_open_world(tmp_path / "b", 2, 1, **kw)
    da, db = digest(tmp_path / "a"), digest(tmp_path / "b")
    da.pop("open_world.json"), db.pop("open_world.json")  # holds the output path
    assert da == db
    openworld.make_open_world(tmp_path / "c", 2, 2, **kw)
    assert digest(tmp_path / "c")["test/clean/meshes/ow_000.ply"] != da["test/clean/meshes/ow_000.ply"]


def test_bad_arguments_and_cli(tmp_path, capsys):
    from ifmatch.cli import main

    with pytest.raises(InputError, match="n_bodies"):
        openworld.make_open_world(tmp_path / "x", 1, 0, **KW)
    with pytest.raises(InputError, match="variant"):
        openworld.make_open_world(tmp_path / "x", 2, 0, variants=["nosuch"], **KW)
    with pytest.raises(InputError, match="remesh"):
        openworld.make_open_world(tmp_path / "x", 2, 0, **{**KW, "remesh_vertices": (500, 100)})
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "keep.txt").write_text("mine")
    code = main(["data", "open-world", "--out", str(tmp_path / "full"), "--n-bodies", "2", "--topology", TOPO])
    assert code == 2 and "not empty" in capsys.readouterr().err
    assert (tmp_path / "full" / "keep.txt").read_text() == "mine"
    assert main(["data", "open-world", "--out", str(tmp_path / "y"), "--n-bodies", "2", "--seed", "-1"]) == 2
    assert "seed" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["data", "open-world", "--help"])
    assert "held out" in capsys.readouterr().out


def test_transform_round_trip_and_up_rotation():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(50, 3))
    for _ in range(20):
        tf = openworld.random_transform(rng)
        assert np.allclose(tf.invert(tf.apply(x)), x, atol=1e-9)
        assert openworld.FileTransform.from_json(json.loads(json.dumps(tf.to_json()))).to_json() == tf.to_json()
    # Z up: the canonical up (+Y) becomes +Z and the front (+Z) becomes -Y
    U = openworld.up_rotation("Z")
    assert np.allclose(U @ [0, 1, 0], [0, 0, 1]) and np.allclose(U @ [0, 0, 1], [0, -1, 0])
    with pytest.raises(InputError):
        openworld.up_rotation("X")


def test_predictions_on_outliers_are_charged_in_the_clean_frame(ow, tmp_path):
    """A prediction on an outlier point of an open-world file is charged through that point's nearest clean
    vertex *in the clean frame* (the stored transform undone), not through file-frame coordinates (mm, turned,
    offset): a method that picks outlier points lying next to the true vertex scores as well as the oracle."""
    from ifmatch.eval.benchmark import evaluate_benchmark

    out, _ = ow
    bench = out / "test" / "bench"
    tfs = {k: openworld.FileTransform.from_json(v) for k, v in json.loads((bench / "transforms.json").read_text()).items()}

    def near_outliers(src, tgt):  # the true vertex's nearest *outlier* point where one lies within 5 cm
        gt_s, gt_t = np.load(bench / f"{src.name}.gt.npy"), np.load(bench / f"{tgt.name}.gt.npy")
        clean_t = load_mesh(out / "test" / "clean" / "meshes" / f"{tgt.name.split('/')[1]}.ply").vertices
        x = tfs[tgt.name].invert(tgt.vertices)
        want = clean_t[np.maximum(gt_s, 0)]
        d_all, i_all = cKDTree(x).query(want)
        bad = np.flatnonzero(gt_t < 0)
        d_out, i_out = cKDTree(x[bad]).query(want)
        return np.where(d_out < 0.05, bad[i_out], i_all)

    evaluate_benchmark(bench, {"near_outliers": near_outliers}, tmp_path, clean_dir=out / "test" / "clean",
                       progress=False, variants=["outliers_noise"])
    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
    share = sum(r["n_pred_on_clutter"] for r in rows) / sum(r["n_evaluated"] for r in rows)
    assert share > 0.05  # the charge through outlier points is exercised
    assert max(r["error_x100"] for r in rows) < 6.0


def test_plan_items_carry_the_file_transform_and_depend_on_the_index(ow, tmp_path):
    import shutil

    from ifmatch.eval.plan import plan_benchmark

    out, _ = ow
    bench = out / "test" / "bench"
    plan = plan_benchmark(bench, clean_dir=out / "test" / "clean", variants=["remeshed"])
    it = plan.jobs[0].src
    tf = openworld.FileTransform.from_json(json.loads((bench / "transforms.json").read_text())[it.key])
    assert bench / "variants.json" in it.files and np.allclose(it.to_clean.rotation, tf.rotation)
    x = np.random.default_rng(0).normal(size=(5, 3))
    assert np.allclose(it.clean_frame(tf.apply(x)), x)
    # a malformed transform is a clear error
    bad = tmp_path / "bench"
    shutil.copytree(bench, bad)
    index = json.loads((bad / "variants.json").read_text())
    del index["entries"][0]["transform"]["rotation"]
    (bad / "variants.json").write_text(json.dumps(index))
    with pytest.raises(InputError, match="transform of .* is malformed"):
        plan_benchmark(bad, clean_dir=out / "test" / "clean")
