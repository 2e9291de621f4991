"""Tests for ifmatch.match: the map through two deformed templates (synthetic oracles), confidence and the
outlier flag, the Matcher on anny bodies, and the `ifmatch match` command (mesh/cloud pairs, outliers,
render, bad inputs). A quick model trained once per session."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from _fixtures import humans_dir, quick_run, run_ifmatch, train_set  # noqa: F401
from ifmatch import cli
from ifmatch.data.corrupt import make_variant
from ifmatch.errors import InputError
from ifmatch.data.io import Shape, load_map, load_shape, save_cloud, save_mesh
from ifmatch.match import Matcher, dense_template_points, map_through_templates


# ----------------------------------------------------------------------------------------------------------
# map_through_templates on synthetic data
# ----------------------------------------------------------------------------------------------------------
def test_identity_setting_gives_identity_map():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(300, 3))
    tgt = rng.normal(size=(300, 3)) * 2 + 5  # another shape, same indexing
    res = map_through_templates(src, src, tgt, tgt)
    np.testing.assert_array_equal(res.p2p_src_to_tgt, np.arange(300))
    assert res.p2p_src_to_tgt.dtype == np.int64
    assert not res.outlier.any()
    np.testing.assert_allclose(res.confidence, 1.0)
    np.testing.assert_allclose(res.distance, 0.0)


def test_map_goes_through_the_template_index():
    # template point j lands at src_template[j] on the source and tgt_template[j] on the target: a source
    # point next to src_template[j] maps to the target point next to tgt_template[j]
    rng = np.random.default_rng(1)
    T = rng.normal(size=(50, 3))
    perm = rng.permutation(50)
    src_pts = T + 1e-3 * rng.normal(size=T.shape)
    tgt_pts = (T * 3.0)[perm]  # target points in another order
    res = map_through_templates(src_pts, T, T * 3.0, tgt_pts)
    inv = np.argsort(perm)
    np.testing.assert_array_equal(res.p2p_src_to_tgt, inv)


def test_outlier_flag_and_confidence():
    rng = np.random.default_rng(2)
    surf = rng.normal(size=(200, 3))
    surf /= np.linalg.norm(surf, axis=1, keepdims=True)  # points on a unit sphere
    far = rng.normal(size=(20, 3))
    far = 3.0 * far / np.linalg.norm(far, axis=1, keepdims=True)  # 2 units off the surface
    mid = surf[:10] * 1.02  # 0.02 off the surface: below the 0.04 threshold
    src = np.concatenate([surf, far, mid])
    res = map_through_templates(src, surf, surf, surf, src_scale=1.0, outlier_threshold=0.04)
    np.testing.assert_array_equal(res.outlier, np.r_[np.zeros(200, bool), np.ones(20, bool), np.zeros(10, bool)])
    assert np.all((res.confidence > 0) & (res.confidence <= 1)), res.confidence.min()
    assert np.all(res.confidence[:200] == 1.0)
    assert res.confidence[200:220].max() < res.confidence[220:].min() < 1.0
    np.testing.assert_allclose(res.distance[220:], 0.02, atol=1e-9)
    marked = res.with_outliers_marked()
    assert np.all(marked[200:220] == -1) and np.all(marked[:200] >= 0) and np.all(marked[220:] >= 0)
    assert np.all(res.p2p_src_to_tgt >= 0)  # the plain map never has -1
    # distances are relative to the source's scale: the same points at 100x scale are not outliers
    big = map_through_templates(src * 100, surf * 100, surf, surf, src_scale=100.0)
    np.testing.assert_array_equal(big.outlier, res.outlier)
    np.testing.assert_allclose(big.distance, res.distance, atol=1e-9)


def test_confidence_decreases_with_distance():
    T = np.zeros((1, 3))
    d = np.linspace(0, 0.5, 40)
    src = np.c_[d, np.zeros(40), np.zeros(40)]
    res = map_through_templates(src, T, T, T)
    assert np.all(np.diff(res.confidence) < 0) and res.confidence[0] == 1.0 and res.confidence[-1] > 0


def test_templates_must_match():
    with pytest.raises(InputError):
        map_through_templates(np.zeros((3, 3)), np.zeros((4, 3)), np.zeros((5, 3)), np.zeros((2, 3)))


def test_dense_template_points():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    f = np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]])
    np.testing.assert_array_equal(dense_template_points(v, f, 0), v)
    d1 = dense_template_points(v, f, 1)
    assert len(d1) == 4 + 6  # one midpoint per edge
    np.testing.assert_array_equal(d1[:4], v)


# ----------------------------------------------------------------------------------------------------------
# Matcher on anny bodies
# ----------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def split(humans_dir):
    return json.loads((humans_dir / "split.json").read_text())


@pytest.fixture(scope="module")
def matcher(quick_run, tmp_path_factory):
    return Matcher(quick_run["ckpt"], cache_dir=tmp_path_factory.mktemp("fits"))


def _mesh(humans_dir, name):
    return load_shape(humans_dir / "meshes" / f"{name}.ply")


def test_matcher_on_test_bodies(matcher, humans_dir, split):
    a, b = (_mesh(humans_dir, n) for n in split["test"])
    res, t = matcher.match(a, b)
    p2p = res.p2p_src_to_tgt
    assert p2p.shape == (len(a.vertices),) and p2p.dtype == np.int64
    assert p2p.min() >= 0 and p2p.max() < len(b.vertices)
    assert res.confidence.shape == res.outlier.shape == res.distance.shape == p2p.shape
    assert np.all((res.confidence > 0) & (res.confidence <= 1))
    assert {"fit_source", "fit_target", "map", "stages_source", "stages_target"} <= set(t)
    np.testing.assert_array_equal(matcher(a, b), p2p)  # baseline-style call, from the fit cache
    # not a collapse onto a few points (the weak quick model hits ~13% of the target's vertices: its fits
    # are ~0.1 m off the surface, so nearest-neighbour look-ups concentrate)
    assert len(np.unique(p2p)) > 0.05 * len(b.vertices)


def test_test_time_dropout_override_reaches_the_loaded_model(quick_run, humans_dir, split):  # noqa: F811
    from ifmatch.nets import Dropout

    def flags(m):
        return [d.always for d in m.fitter.model.modules() if isinstance(d, Dropout)]

    off, on = Matcher(quick_run["ckpt"]), Matcher(quick_run["ckpt"], overrides=["model.test_time_dropout=true"])
    assert flags(on) and all(flags(on)) and not any(flags(off))
    shape = _mesh(humans_dir, split["test"][0])
    assert on.fitter.cache_key(shape) != off.fitter.cache_key(shape)  # a cached fit without dropout is not reused


def test_matcher_beats_a_random_map_on_training_bodies(matcher, humans_dir, split):
    """Shapes the model saw, same topology: vertex i of the source corresponds to vertex i of the target.

    Measured with the 60-step quick model: mean error ~0.2 m against ~0.55-0.75 m for a random map (the
    Euclidean nearest neighbour gets ~0.22-0.29). Only the robust half is asserted."""
    rng = np.random.default_rng(0)
    names = split["train"]
    for s, t in [(names[0], names[1]), (names[2], names[3])]:
        a, b = _mesh(humans_dir, s), _mesh(humans_dir, t)
        p2p = matcher(a, b)
        err = np.linalg.norm(b.vertices[p2p] - b.vertices, axis=1).mean()
        rand = np.mean([np.linalg.norm(b.vertices[rng.integers(0, len(b.vertices), len(a.vertices))]
                                       - b.vertices, axis=1).mean() for _ in range(5)])
        assert err < 0.5 * rand, (s, t, err, rand)


# ----------------------------------------------------------------------------------------------------------
# the command line
# ----------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def files(humans_dir, split, tmp_path_factory):
    """Two test meshes and noisy clouds of them, plus a cloud with far outliers appended."""
    d = tmp_path_factory.mktemp("match_files")
    out = {}
    for i, n in enumerate(split["test"]):
        m = _mesh(humans_dir, n)
        out[f"mesh{i}"] = save_mesh(d / f"mesh{i}.ply", m.vertices, m.faces)
        v = make_variant("noisy_cloud", m.vertices, m.faces, seed=i, shape=n)
        out[f"cloud{i}"] = save_cloud(d / f"cloud{i}.ply", v.points)
    c = load_shape(out["cloud0"]).vertices
    rng = np.random.default_rng(0)
    far = c.mean(0) + rng.normal(size=(25, 3)) / 0.5 * np.ptp(c, axis=0).max()
    out["cloud0_outliers"] = save_cloud(d / "cloud0_outliers.ply", np.concatenate([c, far]))
    out["n_far"] = 25
    return out


def _match(files, src, tgt, out, ckpt, *extra):
    return cli.main(["match", str(files[src]), str(files[tgt]), "--out", str(out), "--checkpoint", str(ckpt), *extra])


@pytest.mark.parametrize("src,tgt", [("mesh0", "mesh1"), ("mesh0", "cloud1"), ("cloud0", "cloud1")])
def test_cli_match_pairs(files, quick_run, tmp_path, capsys, src, tgt):
    code = _match(files, src, tgt, tmp_path / "map.txt", quick_run["ckpt"])
    assert code == 0
    n_src, n_tgt = len(load_shape(files[src]).vertices), len(load_shape(files[tgt]).vertices)
    lines = (tmp_path / "map.txt").read_text().splitlines()
    assert len(lines) == n_src
    m = load_map(tmp_path / "map.txt", n_source=n_src, n_target=n_tgt)
    assert m.min() >= 0  # no -1 without --flag-outliers
    assert f"({n_src} lines)" in capsys.readouterr().out


def test_cli_flag_outliers_marks_exactly_the_flagged_points(files, quick_run, tmp_path, capsys):
    code = _match(files, "cloud0_outliers", "cloud1", tmp_path / "map.txt", quick_run["ckpt"], "--flag-outliers")
    assert code == 0
    written = load_map(tmp_path / "map.txt")
    src, tgt = load_shape(files["cloud0_outliers"]), load_shape(files["cloud1"])
    res, _ = Matcher(quick_run["ckpt"]).match(src, tgt)  # same seed: the same fits and flags
    np.testing.assert_array_equal(written == -1, res.outlier)
    np.testing.assert_array_equal(written[~res.outlier], res.p2p_src_to_tgt[~res.outlier])
    assert res.outlier[-files["n_far"]:].all()  # the far points appended to the cloud are all flagged
    assert f"{int(res.outlier.sum())} flagged outliers" in capsys.readouterr().out


def test_cli_render_writes_png(files, quick_run, tmp_path):
    code = _match(files, "mesh0", "cloud1", tmp_path / "map.txt", quick_run["ckpt"], "--render",
                  str(tmp_path / "pair.png"))
    assert code == 0
    png = (tmp_path / "pair.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 1000


def _bad_files(tmp_path, files):
    empty = tmp_path / "empty.ply"
    empty.write_bytes(b"")
    nan = tmp_path / "nan.xyz"
    nan.write_text("0 0 0\n1 0 0\nnan 1 0\n0 0 1\n")
    return {"missing": tmp_path / "nope.ply", "empty": empty, "nan": nan}


@pytest.mark.parametrize("which", ["missing", "empty", "nan"])
@pytest.mark.parametrize("side", ["source", "target"])
def test_cli_bad_input_exits_2(files, quick_run, tmp_path, capsys, which, side):
    bad = _bad_files(tmp_path, files)[which]
    good = files["mesh1"]
    src, tgt = (bad, good) if side == "source" else (good, bad)
    code = cli.main(["match", str(src), str(tgt), "--out", str(tmp_path / "map.txt"), "--checkpoint",
                     str(quick_run["ckpt"])])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("ifmatch: error:"), err
    assert bad.name in err[0]
    assert not (tmp_path / "map.txt").exists()


def test_cli_missing_or_corrupt_checkpoint_exits_2(files, quick_run, tmp_path, capsys):
    for ckpt in (tmp_path / "none.pt", tmp_path / "cut.pt"):
        if ckpt.name == "cut.pt":
            ckpt.write_bytes(quick_run["ckpt"].read_bytes()[:5000])
        code = _match(files, "mesh0", "mesh1", tmp_path / "map.txt", ckpt)
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and err[0].startswith("ifmatch: error:") and ckpt.name in err[0], err
    assert not (tmp_path / "map.txt").exists()


def test_cli_errors_in_a_fresh_process_have_no_traceback(files, tmp_path):
    nan = _bad_files(tmp_path, files)["nan"]
    p = run_ifmatch("match", nan, files["mesh1"], "--out", tmp_path / "m.txt", "--checkpoint", tmp_path / "x.pt")
    assert p.returncode == 2
    assert "Traceback" not in p.stderr and len(p.stderr.strip().splitlines()) == 1, p.stderr


@pytest.mark.slow
def test_same_input_and_seed_give_the_same_map_in_one_process_and_in_two(files, quick_run, tmp_path):
    """Issue 15: a fit's budget is its step count (no wall-clock cap by default), so the map of the same input
    and seed on the same machine is the same, whether fitted twice in one process or by two processes."""
    src, tgt = load_shape(files["mesh0"]), load_shape(files["cloud1"])
    assert Matcher(quick_run["ckpt"]).cfg.infer.time_budget_s is None
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as in the subprocesses (OMP_NUM_THREADS=1): the same kernels add up the same way
    try:
        maps = [Matcher(quick_run["ckpt"]).match(src, tgt)[0].p2p_src_to_tgt for _ in range(2)]  # no cache
    finally:
        torch.set_num_threads(threads)
    np.testing.assert_array_equal(maps[0], maps[1])
    for i in range(2):
        p = run_ifmatch("match", files["mesh0"], files["cloud1"], "--out", tmp_path / f"map{i}.txt",
                        "--checkpoint", quick_run["ckpt"], timeout=1800)  # a hang guard, not a timing
        assert p.returncode == 0, p.stderr[-2000:]
    first, second = (load_map(tmp_path / f"map{i}.txt") for i in range(2))
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(first, maps[0])


def test_describe_fit_names_the_facing_checks_evidence():
    from types import SimpleNamespace

    from ifmatch.match import describe_fit

    o = {"how": "search", "up_axis": "z", "tilt_deg": 3.0, "yaw_deg": 120.0, "unit": "1 unit = 1 mm",
         "height": 1750.0, "offset": [1.0, 2.0, 3.0]}
    q = {"chamfer_rel": 0.04, "unexplained": 0.05, "margin": float("nan")}
    fc = {"kept": "turned", "file_scores": [12.5, 9.75], "unexplained": [0.3, 0.05], "rule": "unexplained"}
    line = describe_fit("source", SimpleNamespace(orientation={**o, "facing_check": fc}, quality=q))
    assert "kept the turned facing (points unexplained: 30.0% searched, 5.0% turned)" in line
    line = describe_fit("source", SimpleNamespace(orientation={**o, "facing_check": {**fc, "rule": "chamfer"}},
                                                  quality=q))
    assert "(final Chamfer in file units: 12.5 searched, 9.75 turned)" in line
    assert "facing checked" not in describe_fit("target", SimpleNamespace(orientation=o, quality=q))
    # infer.orient_facing_candidates=survivors: every checked frame is named with its figure
    fc3 = {"kept": "survivor1", "labels": ["search", "turned", "survivor1"], "file_scores": [3.0, 2.0, 1.0],
           "unexplained": [0.3, 0.2, 0.1], "rule": "unexplained"}
    line = describe_fit("source", SimpleNamespace(orientation={**o, "facing_check": fc3}, quality=q))
    assert "checked by 2 more full fits (turned, survivor1): kept the survivor1 frame" in line
    assert "(points unexplained: 30.0% searched, 20.0% turned, 10.0% survivor1)" in line


# ----------------------------------------------------------------------------------------------------------
# infer.map_refine="zoomout" (--zoomout)
# ----------------------------------------------------------------------------------------------------------
ZO_SMALL = ["infer.map_refine=zoomout", "infer.zoomout_k_init=10", "infer.zoomout_k_final=30",
            "infer.zoomout_samples=500"]


def test_zoomout_refines_the_template_map_of_two_meshes_from_the_same_fits(quick_run, humans_dir, split,
                                                                          tmp_path):
    from ifmatch.spectral import zoomout_map

    a, b = (_mesh(humans_dir, n) for n in split["test"])
    plain = Matcher(quick_run["ckpt"], cache_dir=tmp_path)
    zo = Matcher(quick_run["ckpt"], cache_dir=tmp_path, overrides=ZO_SMALL)
    assert zo.fitter.cache_key(a) == plain.fitter.cache_key(a)  # the map settings are not part of a fit's key
    res0, t0 = plain.match(a, b)
    res, t = zo.match(a, b)
    assert "map_refine" not in t0 and t["map_refine"] == "zoomout" and t["zoomout"] >= 0 and t["spectra"] >= 0
    expected = zoomout_map(a, b, res0.p2p_src_to_tgt, k_init=10, k_final=30, samples=500)
    np.testing.assert_array_equal(res.p2p_src_to_tgt, expected)
    assert not np.array_equal(res.p2p_src_to_tgt, res0.p2p_src_to_tgt)
    # the confidence and the outlier flag stay the template map's
    np.testing.assert_array_equal(res.outlier, res0.outlier)
    np.testing.assert_array_equal(res.confidence, res0.confidence)
    assert len(zo._spectra) == 2
    zo.match(a, b)
    assert len(zo._spectra) == 2  # the spectra are kept for the next pair with the same shapes


def test_zoomout_leaves_a_pair_with_a_cloud_alone(files, quick_run, tmp_path, capsys):
    src, tgt = load_shape(files["mesh0"]), load_shape(files["cloud1"])
    res0, _ = Matcher(quick_run["ckpt"], cache_dir=tmp_path).match(src, tgt)
    res, t = Matcher(quick_run["ckpt"], cache_dir=tmp_path, overrides=ZO_SMALL).match(src, tgt)
    assert t["map_refine"].startswith("skipped")
    np.testing.assert_array_equal(res.p2p_src_to_tgt, res0.p2p_src_to_tgt)
    code = _match(files, "mesh0", "cloud1", tmp_path / "map.txt", quick_run["ckpt"], "--zoomout",
                  *[x for s in ZO_SMALL[1:] for x in ("--set", s)])
    assert code == 0
    assert "ZoomOut needs two meshes" in capsys.readouterr().err


def test_zoomout_leaves_a_partial_mesh_alone(quick_run, humans_dir, split, tmp_path):
    a, b = (_mesh(humans_dir, n) for n in split["test"])
    keep = a.vertices[a.faces].mean(1)[:, 1] < np.percentile(a.vertices[:, 1], 80)  # the head and shoulders cut off
    cut = Shape(a.vertices, a.faces[keep], name="cut")
    res0, _ = Matcher(quick_run["ckpt"], cache_dir=tmp_path).match(cut, b)
    res, t = Matcher(quick_run["ckpt"], cache_dir=tmp_path, overrides=ZO_SMALL).match(cut, b)
    assert t["map_refine"].startswith("skipped: the source has an open boundary"), t["map_refine"]
    np.testing.assert_array_equal(res.p2p_src_to_tgt, res0.p2p_src_to_tgt)
    # with the check switched off it runs
    _, t = Matcher(quick_run["ckpt"], cache_dir=tmp_path, overrides=ZO_SMALL + ["infer.zoomout_max_boundary=1e9"]
                   ).match(cut, b)
    assert t["map_refine"] == "zoomout"


def test_cli_zoomout_on_two_meshes_says_so(files, quick_run, tmp_path, capsys):
    code = _match(files, "mesh0", "mesh1", tmp_path / "map.txt", quick_run["ckpt"], "--zoomout",
                  *[x for s in ZO_SMALL[1:] for x in ("--set", s)])
    assert code == 0
    assert "map refined by ZoomOut" in capsys.readouterr().out
