"""Benchmark runner on a tiny hand-written benchmark: oracle = 0, Euclidean on a permutation = 0, known
wrong maps = their known error (through the gt arrays, onto clutter, part-to-whole), tables, "*" for
mesh-only methods on clouds, outlier-flag precision/recall, keypoints, failures, CLI."""

from __future__ import annotations

import argparse
import csv
import json
import os

import numpy as np
import pytest
import trimesh

from ifmatch.errors import InputError
from ifmatch.eval.benchmark import (
    add_cli,
    build_methods,
    evaluate_benchmark,
    load_benchmark,
    make_pairs,
    outlier_flag_counts,
)
from ifmatch.eval.geodesics import GeodesicDistances, exact_geodesic
from ifmatch.data.io import save_cloud, save_mesh

SHAPES = ["A", "B", "C"]
# Bodies = scaled and shifted copies of one icosphere (one topology); normalised error is scale-free.
SCALES = {"A": 1.0, "B": 1.5, "C": 0.8}
SHIFTS = {"A": np.zeros(3), "B": np.array([0.3, -0.2, 0.1]), "C": np.array([-1.0, 0.5, 2.0])}
N_CLUTTER = 16


def _write_entry(root, index, variant, shape, points, faces, gt, keypoints=None):
    rel = f"{variant}/{shape}.ply"
    (root / variant).mkdir(parents=True, exist_ok=True)
    if faces is None:
        save_cloud(root / rel, points)
    else:
        save_mesh(root / rel, points, faces)
    np.save(root / f"{variant}/{shape}.gt.npy", np.asarray(gt, dtype=np.int64))
    e = {"variant": variant, "shape": shape, "file": rel, "gt": f"{variant}/{shape}.gt.npy",
         "kind": "cloud" if faces is None else "mesh", "n": len(points)}
    if keypoints is not None:
        kp_rel = f"{variant}/{shape}.keypoints.npz"
        np.savez(root / kp_rel, keypoints=keypoints, visible=np.ones(len(keypoints), bool))
        e["keypoints"] = kp_rel
    index["entries"].append(e)


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """humans-like clean folder + a variants folder written by hand in corrupt.make_variants' layout."""
    tmp = tmp_path_factory.mktemp("bench")
    clean, root = tmp / "humans", tmp / "variants"
    (clean / "meshes").mkdir(parents=True)
    m = trimesh.creation.icosphere(2)
    V0, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    nv = len(V0)
    kp_ids = np.array([int(np.argmax(V0[:, 0])), int(np.argmin(V0[:, 0]))])  # +x and -x "joints"
    bodies, kps = {}, {}
    for s in SHAPES:
        bodies[s] = SCALES[s] * V0 + SHIFTS[s]
        kps[s] = bodies[s][kp_ids].astype(np.float32)
        save_mesh(clean / "meshes" / f"{s}.ply", bodies[s], F)
    np.savez(clean / "keypoints.npz", **kps)
    (clean / "split.json").write_text(json.dumps({"train": [], "test": SHAPES}))

    rng = np.random.default_rng(0)
    index = {"seed": 0, "split": "test", "variants": [], "overrides": {}, "entries": []}
    gts = {}
    for s in SHAPES:
        V = bodies[s]
        # re-meshed-like: a known vertex permutation with re-indexed faces
        perm = rng.permutation(nv)
        inv = np.empty(nv, np.int64)
        inv[perm] = np.arange(nv)
        _write_entry(root, index, "remeshed", s, V[perm], inv[F], perm)
        gts[("remeshed", s)] = perm
        # cloud with clutter: all vertices, permuted, plus uniform clutter in the bounding box, shuffled
        lo, hi = V.min(0), V.max(0)
        pts = np.vstack([V[perm], lo + (hi - lo) * rng.random((N_CLUTTER, 3))])
        gt = np.concatenate([perm, -np.ones(N_CLUTTER, np.int64)])
        sh = rng.permutation(len(pts))
        _write_entry(root, index, "clutter", s, pts[sh], None, gt[sh])
        gts[("clutter", s)] = gt[sh]
        # missing parts: the top of the sphere cut away (a mesh)
        keep_f = F[(V0[F][:, :, 1] < 0.5).all(axis=1)]
        used = np.unique(keep_f)
        remap = -np.ones(nv, np.int64)
        remap[used] = np.arange(len(used))
        _write_entry(root, index, "missing_parts", s, V[used], remap[keep_f], used)
        gts[("missing_parts", s)] = used
        # depth-scan-like: the front half as a cloud, with keypoints
        front = np.flatnonzero(V0[:, 2] > -0.3)
        _write_entry(root, index, "depth_scan", s, V[front], None, front, keypoints=kps[s].astype(np.float64))
        gts[("depth_scan", s)] = front
    index["variants"] = ["remeshed", "clutter", "missing_parts", "depth_scan"]
    for e in index["entries"]:
        e["source"] = str(clean / "meshes" / f"{e['shape']}.ply")
    (root / "variants.json").write_text(json.dumps(index))
    return {"root": root, "clean": clean, "V0": V0, "F": F, "bodies": bodies, "gts": gts, "kp_ids": kp_ids,
            "kps": kps}


def _gt_of(bench, shape):
    """Ground truth of a shape handed to a method (named '<variant>/<shape>', or a clean target 'B')."""
    if "/" in shape.name:
        v, s = shape.name.split("/")
        return bench["gts"][(v, s)]
    return np.arange(shape.n_vertices)


def _oracle(bench):
    def oracle(src, tgt):
        gs, gt = _gt_of(bench, src), _gt_of(bench, tgt)
        where = {int(g): j for j, g in enumerate(gt) if g >= 0}
        return np.array([where.get(int(g), 0) for g in gs], dtype=np.int64)
    return oracle


def _constant(bench, vertex):
    """Maps every source point to the target point that came from clean vertex ``vertex``."""
    def const(src, tgt):
        j = int(np.flatnonzero(_gt_of(bench, tgt) == vertex)[0])
        return np.full(src.n_vertices, j, dtype=np.int64)
    return const


def _expected_constant_error(bench, variant, vertex, pairs):
    """Mean over pairs of mean_i d(vertex, gt_i) / sqrt(area) x 100, independently of the runner."""
    errs = []
    for a, b in pairs:
        sa, sb = SHAPES[a], SHAPES[b]
        g = bench["gts"][(variant, sa)]
        g = g[g >= 0]
        geo = GeodesicDistances(bench["bodies"][sb], bench["F"])
        d = geo.pair_distances(np.full(len(g), vertex), g)
        errs.append(100 * d.mean() / np.sqrt(geo.area))
    return float(np.mean(errs))


@pytest.fixture(scope="module")
def run(bench, tmp_path_factory):
    out = tmp_path_factory.mktemp("out")
    calls = []

    def fake_zoomout(src, tgt):  # stands in for the mesh-only baseline: must never see a cloud
        calls.append((src.is_cloud, tgt.is_cloud))
        return _oracle(bench)(src, tgt)

    from ifmatch.eval.baselines import euclidean_nn

    methods = {"oracle": _oracle(bench), "euclidean": euclidean_nn, "wrong": _constant(bench, 0),
               "zoomout": fake_zoomout}
    res = evaluate_benchmark(bench["root"], methods, out, clean_dir=bench["clean"], progress=False,
                             command=["pytest"])
    return res, out, calls


def test_oracle_scores_zero_on_every_variant(run):
    res, _, _ = run
    for v in ("remeshed", "clutter", "missing_parts", "depth_scan"):
        s = res.summary[v]["oracle"]
        assert s["status"] == "ok" and s["n_pairs"] == 3 and s["n_ok"] == 3
        assert s["mean_error_x100"] == pytest.approx(0.0, abs=1e-6)
        assert s["coverage"] == pytest.approx(1.0)
        t, f = res.curves[v]["oracle"]
        assert np.all(f == 1.0)


def test_euclidean_on_a_known_permutation_scores_zero(run):
    # remeshed bodies are permuted, scaled and shifted copies: normalised NN recovers the permutation exactly
    res, _, _ = run
    assert res.error("remeshed", "euclidean") == pytest.approx(0.0, abs=1e-6)
    assert res.error("missing_parts", "euclidean") > 1.0  # partial source: normalisation shifts, NN errs


def test_known_wrong_map_scores_its_known_error(run, bench):
    res, _, _ = run
    pairs = make_pairs(3, "consecutive")
    for v in ("remeshed", "missing_parts", "clutter"):
        want = _expected_constant_error(bench, v, 0, pairs)
        assert want > 10
        assert res.error(v, "wrong") == pytest.approx(want, rel=1e-5)
    # and against exact polyhedral geodesics (one exact solve: distances are symmetric), within 3%
    V, F = bench["bodies"]["B"], bench["F"]
    d = exact_geodesic(V, F, 0)
    g = bench["gts"][("remeshed", "A")]
    exact = 100 * d[g].mean() / np.sqrt(trimesh.Trimesh(V, F, process=False).area)
    pair0 = [r for r in res.rows if r["variant"] == "remeshed" and r["method"] == "wrong" and r["pair"] == 0][0]
    assert (pair0["source"], pair0["target"]) == ("A", "B")
    assert pair0["error_x100"] == pytest.approx(exact, rel=0.03)


def test_predictions_onto_clutter_are_charged_through_the_nearest_clean_vertex(bench, tmp_path):
    from scipy.spatial import cKDTree

    from ifmatch.data.io import load_shape

    def to_clutter(src, tgt):  # every source point onto the target's first clutter point
        j = int(np.flatnonzero(_gt_of(bench, tgt) < 0)[0])
        return np.full(src.n_vertices, j, dtype=np.int64)

    res = evaluate_benchmark(bench["root"], {"m": to_clutter}, tmp_path, clean_dir=bench["clean"],
                             variants=["clutter"], progress=False)
    want = []
    for a, b in make_pairs(3, "consecutive"):
        sb = SHAPES[b]
        j = int(np.flatnonzero(bench["gts"][("clutter", sb)] < 0)[0])
        p = load_shape(bench["root"] / f"clutter/{sb}.ply").vertices[j]
        w = int(cKDTree(bench["bodies"][sb]).query(p)[1])  # nearest clean target vertex by position
        want.append(_expected_constant_error(bench, "clutter", w, [(a, b)]))
    assert res.error("clutter", "m") == pytest.approx(np.mean(want), rel=1e-5)
    nv = len(bench["V0"])
    assert all(r["n_pred_on_clutter"] == r["n_evaluated"] == nv for r in res.rows)
    assert res.summary["clutter"]["m"]["n_pred_on_clutter"] == 3 * nv


def test_part_to_whole_target_is_the_clean_mesh(run):
    res, _, _ = run
    rows = [r for r in res.rows if r["variant"] == "missing_parts"]
    assert {r["mode"] for r in rows} == {"part-to-whole"}
    assert {r["mode"] for r in res.rows if r["variant"] == "clutter"} == {"corrupted-to-corrupted"}


def test_mesh_only_method_is_star_on_clouds_and_run_on_meshes(run):
    res, out, calls = run
    assert calls and not any(c_src or c_tgt for c_src, c_tgt in calls)
    assert len(calls) == 6  # 3 pairs x {remeshed, missing_parts}
    assert res.error("clutter", "zoomout") == "*" and res.error("depth_scan", "zoomout") == "*"
    assert res.error("remeshed", "zoomout") == pytest.approx(0.0, abs=1e-6)
    md = (out / "table.md").read_text()
    clutter_line = [ln for ln in md.splitlines() if ln.startswith("| clutter |")][0]
    assert "*" in clutter_line
    with open(out / "table.csv") as f:
        table = {r["variant"]: r for r in csv.DictReader(f)}
    assert table["clutter"]["zoomout (err x100)"] == "*"
    assert table["remeshed"]["zoomout (err x100)"] != "*"


def test_tables_and_files_contain_the_numbers(run, bench):
    res, out, _ = run
    for name in ("results.csv", "table.md", "table.csv", "results.json", "curves_remeshed.png",
                 "curves_clutter.png", "curves_missing_parts.png", "curves_depth_scan.png"):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    md = (out / "table.md").read_text()
    wrong = res.error("remeshed", "wrong")
    line = [ln for ln in md.splitlines() if ln.startswith("| remeshed |")][0]
    assert f"{wrong:.2f}" in line and "0.00" in line
    assert "amortised" in md
    with open(out / "table.csv") as f:
        table = {r["variant"]: r for r in csv.DictReader(f)}
    assert float(table["missing_parts"]["wrong (err x100)"]) == pytest.approx(res.error("missing_parts", "wrong"),
                                                                              rel=1e-5)
    assert float(table["remeshed"]["oracle (s/pair)"]) >= 0
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4 * 4 * 3  # variants x methods x pairs
    assert {r["status"] for r in rows} == {"ok", "*"}
    js = json.loads((out / "results.json").read_text())
    assert js["meta"]["command"] == ["pytest"] and js["meta"]["machine"]["cpu_model"]
    assert js["meta"]["benchmark_seed"] == 0 and js["meta"]["pairs"] == "consecutive"
    assert js["summary"]["remeshed"]["wrong"]["mean_error_x100"] == pytest.approx(wrong)
    assert len(js["curves"]["clutter"]["oracle"]["fractions"]) == 101
    assert (out / "outlier_flag.md").exists() is False  # no method returned an outlier mask


def test_keypoint_error_on_depth_scans(run, bench):
    res, _, _ = run
    s = res.summary["depth_scan"]
    assert s["oracle"]["keypoint_error"] == pytest.approx(0.0, abs=1e-9)
    # "wrong" sends everything to clean vertex 0; the +x/-x keypoint whose cell vertex 0 is not in costs the
    # distance between the two target keypoints, the other one nothing: mean = D / 2 per pair.
    x0 = bench["V0"][0, 0]
    want = []
    for a, b in make_pairs(3, "consecutive"):
        kt = bench["kps"][SHAPES[b]].astype(np.float64)
        D = np.linalg.norm(kt[0] - kt[1])
        want.append(D / 2 if x0 != 0 else np.nan)
    assert s["wrong"]["keypoint_error"] == pytest.approx(np.mean(want), rel=1e-5)
    assert "keypoint_error" not in res.summary["remeshed"]["oracle"]  # auto: only variants with keypoints


class _FlagResult:
    def __init__(self, p2p, outlier):
        self.p2p_src_to_tgt, self.outlier = p2p, outlier


class _FlaggingMatcher:
    """Matcher-like: .match returns (result, timings); flags clutter plus the first clean point."""

    def __init__(self, bench):
        self.bench = bench

    def match(self, src, tgt):
        p2p = _oracle(self.bench)(src, tgt)
        gt = _gt_of(self.bench, src)
        flag = gt < 0
        flag[int(np.flatnonzero(gt >= 0)[0])] = True
        return _FlagResult(p2p, flag), {"map": 0.0}

    def __call__(self, src, tgt):
        return self.match(src, tgt)[0].p2p_src_to_tgt


def test_outlier_flag_precision_recall(bench, tmp_path):
    res = evaluate_benchmark(bench["root"], {"flagger": _FlaggingMatcher(bench)}, tmp_path,
                             clean_dir=bench["clean"], variants=["remeshed", "clutter"], progress=False)
    f = res.summary["clutter"]["flagger"]["outlier_flag"]
    assert (f["tp"], f["fp"], f["fn"]) == (3 * N_CLUTTER, 3, 0)
    assert f["precision"] == pytest.approx(N_CLUTTER / (N_CLUTTER + 1)) and f["recall"] == 1.0
    assert "outlier_flag" not in res.summary["remeshed"]["flagger"]  # no gt == -1 there
    text = (tmp_path / "outlier_flag.md").read_text()
    assert f"{N_CLUTTER / (N_CLUTTER + 1):.3f}" in text and "1.000" in text
    assert res.error("clutter", "flagger") == pytest.approx(0.0, abs=1e-6)
    assert all(json.loads(r["method_timings"]) == {"map": 0.0} for r in res.rows)  # .match's own timings


def test_outlier_flag_counts():
    c = outlier_flag_counts(np.array([1, 1, 0, 0], bool), np.array([-1, 3, -1, 2]))
    assert c == {"tp": 1, "fp": 1, "fn": 1, "tn": 1}
    with pytest.raises(InputError):
        outlier_flag_counts(np.ones(3, bool), np.zeros(4, int))


def test_failing_and_bad_methods_are_recorded_and_the_run_goes_on(bench, tmp_path):
    def boom(src, tgt):
        if src.name.endswith("/B"):
            raise RuntimeError("diverged")
        return _oracle(bench)(src, tgt)

    def too_short(src, tgt):
        return np.zeros(3, dtype=np.int64)

    with pytest.warns(UserWarning):
        res = evaluate_benchmark(bench["root"], {"boom": boom, "short": too_short}, tmp_path,
                                 clean_dir=bench["clean"], variants=["remeshed"], progress=False)
    s = res.summary["remeshed"]["boom"]
    assert (s["n_ok"], s["n_failed"]) == (2, 1) and s["mean_error_x100"] == pytest.approx(0.0, abs=1e-6)
    assert "RuntimeError: diverged" in s["failures"]
    assert res.summary["remeshed"]["short"]["status"] == "failed"
    md = (tmp_path / "table.md").read_text()
    assert "(2/3 pairs)" in md and "failed" in md


def test_make_pairs():
    assert make_pairs(3, "consecutive") == [(0, 1), (1, 2), (2, 0)]
    assert make_pairs(2, "consecutive") == [(0, 1), (1, 0)]
    every = make_pairs(4, "all")
    assert len(every) == 12 and all(i != j for i, j in every) and len(set(every)) == 12
    some = make_pairs(4, 5, seed=3)
    assert len(some) == 5 and set(some) <= set(every) and some == make_pairs(4, "5", seed=3)
    assert make_pairs(3, 100) == make_pairs(3, "all")
    for bad in (("x",), (0,), (True,)):
        with pytest.raises(InputError):
            make_pairs(3, *bad)
    with pytest.raises(InputError):
        make_pairs(1)


def test_pairs_all_and_sampled_in_the_runner(bench, tmp_path):
    res = evaluate_benchmark(bench["root"], {"o": _oracle(bench)}, tmp_path, clean_dir=bench["clean"],
                             variants=["remeshed"], pairs="all", progress=False)
    assert res.summary["remeshed"]["o"]["n_pairs"] == 6
    res = evaluate_benchmark(bench["root"], {"o": _oracle(bench)}, tmp_path, clean_dir=bench["clean"],
                             variants=["remeshed"], pairs=2, progress=False, seed=1)
    assert res.summary["remeshed"]["o"]["n_pairs"] == 2


def test_clean_meshes_from_the_index_sources(bench, tmp_path):
    res = evaluate_benchmark(bench["root"], {"o": _oracle(bench)}, tmp_path, variants=["missing_parts"],
                             progress=False)
    assert res.error("missing_parts", "o") == pytest.approx(0.0, abs=1e-6)


def test_bad_benchmarks_raise_input_error(bench, tmp_path):
    with pytest.raises(InputError, match="variants.json"):
        evaluate_benchmark(tmp_path, {"o": _oracle(bench)}, tmp_path / "o", progress=False)
    with pytest.raises(InputError, match="not in"):
        evaluate_benchmark(bench["root"], {"o": _oracle(bench)}, tmp_path / "o", variants=["nope"], progress=False)
    with pytest.raises(InputError, match="no methods"):
        evaluate_benchmark(bench["root"], {}, tmp_path / "o", progress=False)
    # a gt file whose length does not match its geometry
    bad = tmp_path / "bad"
    bad.mkdir()
    index = json.loads((bench["root"] / "variants.json").read_text())
    index["entries"] = [e for e in index["entries"] if e["variant"] == "remeshed"]
    for e in index["entries"]:
        for k in ("file", "gt"):
            (bad / e[k]).parent.mkdir(exist_ok=True)
            (bad / e[k]).write_bytes((bench["root"] / e[k]).read_bytes())
    np.save(bad / "remeshed/A.gt.npy", np.zeros(5, np.int64))
    (bad / "variants.json").write_text(json.dumps(index))
    # ... is not an error that ends the run: the pairs with A are skipped rows that say why
    res = evaluate_benchmark(bad, {"o": _oracle(bench)}, tmp_path / "o", clean_dir=bench["clean"], progress=False)
    by_pair = {(r["source"], r["target"]): r for r in res.rows}
    assert by_pair[("A", "B")]["status"] == by_pair[("C", "A")]["status"] == "skipped"
    assert "entries but the geometry" in by_pair[("A", "B")]["message"]
    assert by_pair[("B", "C")]["status"] == "ok" and res.error("remeshed", "o") == pytest.approx(0.0, abs=1e-6)
    md = (tmp_path / "o" / "table.md").read_text()
    assert "(1/3 pairs)" in md and "skipped on remeshed: 2 pairs" in md and "A.gt.npy" in md
    with open(tmp_path / "o" / "results.csv") as f:
        assert [r["status"] for r in csv.DictReader(f)].count("skipped") == 2
    # no clean mesh to be found for any body: nothing can be scored, one line
    for e in index["entries"]:
        e["source"] = "nowhere/x.ply"
    np.save(bad / "remeshed/A.gt.npy", bench["gts"][("remeshed", "A")])
    (bad / "variants.json").write_text(json.dumps(index))
    with pytest.raises(InputError, match="no pair can be evaluated: clean mesh"):
        evaluate_benchmark(bad, {"o": _oracle(bench)}, tmp_path / "o2", progress=False)
    index, by = load_benchmark(bench["root"])
    assert list(by) == ["remeshed", "clutter", "missing_parts", "depth_scan"] and len(by["clutter"]) == 3


def _parser():
    p = argparse.ArgumentParser(prog="ifmatch")
    add_cli(p.add_subparsers(dest="command"))
    return p


def test_cli_help(capsys):
    with pytest.raises(SystemExit) as e:
        _parser().parse_args(["evaluate", "--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for opt in ("--benchmark", "--checkpoint", "--out", "--methods", "--clean", "--pairs",
                "--surface-only-checkpoint"):
        assert opt in text


def test_cli_help_through_the_ifmatch_command(capsys):
    from ifmatch.cli import main

    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--help"])
    assert e.value.code == 0 and "--surface-only-checkpoint" in capsys.readouterr().out


def test_cli_runs_the_euclidean_baseline(bench, tmp_path, capsys):
    args = _parser().parse_args(["evaluate", "--benchmark", str(bench["root"]), "--out", str(tmp_path),
                                 "--methods", "euclidean,surface_only", "--clean", str(bench["clean"]),
                                 "--pairs", "2", "--variants", "remeshed", "--no-progress"])
    assert args.func(args) == 0
    out = capsys.readouterr()
    assert "surface_only skipped" in out.err
    md = (tmp_path / "table.md").read_text()
    assert "euclidean (err x100)" in md and "surface_only skipped" in md
    js = json.loads((tmp_path / "results.json").read_text())
    assert js["meta"]["pairs"] == 2 and js["summary"]["remeshed"]["euclidean"]["n_pairs"] == 2
    with pytest.raises(SystemExit):
        _parser().parse_args(["evaluate", "--benchmark", "x", "--out", "y", "--pairs", "zero"])


def test_build_methods_rejects_unknown_and_empty():
    with pytest.raises(InputError, match="unknown method"):
        build_methods(["nope"])
    with pytest.raises(InputError, match="no method left"):
        build_methods(["surface_only"])
    methods, notes = build_methods(["euclidean", "zoomout"])
    assert set(methods) == {"euclidean", "zoomout"} and notes == []


def test_reads_what_corrupt_make_variants_writes(tmp_path):
    # the real writer of the layout: index, files, gt arrays, recorded clean sources
    from ifmatch.eval.baselines import euclidean_nn
    from ifmatch.data.corrupt import make_variants

    m = trimesh.creation.icosphere(2)
    (tmp_path / "h" / "meshes").mkdir(parents=True)
    for i, s in enumerate("abc"):
        save_mesh(tmp_path / "h" / "meshes" / f"{s}.ply", m.vertices * (1 + 0.1 * i), m.faces)
    (tmp_path / "h" / "split.json").write_text(json.dumps({"train": [], "test": list("abc")}))
    make_variants(tmp_path / "h", tmp_path / "v", 0, variants=["clutter", "missing_parts"],
                  clutter={"n_points": 200})
    bench = {"gts": {}}
    for v in ("clutter", "missing_parts"):
        for s in "abc":
            bench["gts"][(v, s)] = np.load(tmp_path / "v" / v / f"{s}.gt.npy")
    res = evaluate_benchmark(tmp_path / "v", {"euclidean": euclidean_nn, "oracle": _oracle(bench)},
                             tmp_path / "out", progress=False)
    assert res.error("missing_parts", "oracle") == pytest.approx(0.0, abs=1e-6)  # clean full target
    e = res.error("clutter", "euclidean")
    assert 0 < e < 15  # scaled spheres: nearest neighbour is close but sampled clouds differ
    rows = [r for r in res.rows if r["variant"] == "clutter"]
    assert all(r["n_no_gt"] == 20 and r["n_evaluable"] == 180 for r in rows)


def test_build_methods_passes_inference_overrides_to_the_learned_matchers():
    methods, _ = build_methods(["ifmatch", "euclidean"], infer_overrides=["infer.chamfer_trim=0.1"])
    assert methods["ifmatch"].cfg.infer.chamfer_trim == pytest.approx(0.1)
    plain, _ = build_methods(["ifmatch"])
    assert plain["ifmatch"].cfg.infer.chamfer_trim == 0.0
    with pytest.raises(InputError):
        build_methods(["ifmatch"], infer_overrides=["infer.no_such_key=1"])
    args = _parser().parse_args(["evaluate", "--benchmark", "x", "--out", "y", "--set", "infer.chamfer_trim=0.1",
                                 "--set", "infer.time_budget_s=none"])
    assert args.infer_overrides == ["infer.chamfer_trim=0.1", "infer.time_budget_s=none"]


# ------------------------------------------------------------------ statistics, resume, Ctrl-C, inputs
class _Counting:
    """A method that counts its calls and, when told, raises KeyboardInterrupt on call number ``stop_at``."""

    def __init__(self, fn, stop_at=None):
        self.fn, self.stop_at, self.calls = fn, stop_at, 0
        self.signature = "counting oracle"  # the same method across instances (for resume)

    def __call__(self, src, tgt):
        self.calls += 1
        if self.stop_at is not None and self.calls == self.stop_at:
            raise KeyboardInterrupt
        return self.fn(src, tgt)


def _strip_times(rows):
    return [{k: v for k, v in r.items() if k not in ("seconds", "method_timings")} for r in rows]


def test_tables_report_statistics_over_pairs_and_paired_differences(run):
    res, out, _ = run
    # "wrong" on remeshed: its three per-pair errors, by hand from the rows
    errs = np.array([r["error_x100"] for r in res.rows if r["variant"] == "remeshed" and r["method"] == "wrong"])
    s = res.stats["per_method"]["remeshed"]["wrong"]
    assert s["mean_x100"] == pytest.approx(errs.mean()) and s["median_x100"] == pytest.approx(np.median(errs))
    assert s["share_under_5"] == 0.0 and s["share_over_15"] == pytest.approx(np.mean(errs > 15))
    # oracle is not a baseline, euclidean and zoomout are: oracle - euclidean, per pair, on remeshed = 0 - 0
    d = res.stats["paired"]["remeshed"]["oracle"]["euclidean"]
    assert d["n_pairs"] == 3 and d["mean_difference_x100"] == pytest.approx(0.0, abs=1e-6)
    d = res.stats["paired"]["missing_parts"]["wrong"]["euclidean"]
    eu = {r["pair"]: r["error_x100"] for r in res.rows if r["variant"] == "missing_parts" and r["method"] == "euclidean"}
    wr = {r["pair"]: r["error_x100"] for r in res.rows if r["variant"] == "missing_parts" and r["method"] == "wrong"}
    assert d["mean_difference_x100"] == pytest.approx(np.mean([wr[k] - eu[k] for k in wr]))
    assert "zoomout" not in res.stats["paired"]["clutter"]["wrong"]  # "*" on clouds: nothing to pair
    md = (out / "table.md").read_text()
    assert "## Statistics over pairs" in md and "## Paired differences" in md
    line = [ln for ln in md.splitlines() if ln.startswith("| remeshed | wrong | 3 |")][0]
    assert f"{s['mean_x100']:.2f}" in line and f"[{s['ci_low']:.2f}, {s['ci_high']:.2f}]" in line
    with open(out / "stats.csv") as f:
        st = {(r["variant"], r["method"]): r for r in csv.DictReader(f)}
    assert float(st[("remeshed", "wrong")]["median_x100"]) == pytest.approx(s["median_x100"])
    with open(out / "paired.csv") as f:
        pr = list(csv.DictReader(f))
    assert {(r["method"], r["baseline"]) for r in pr if r["variant"] == "remeshed"} == {
        ("oracle", "euclidean"), ("oracle", "zoomout"), ("wrong", "euclidean"), ("wrong", "zoomout")}
    assert json.loads((out / "results.json").read_text())["stats"]["settings"]["n_boot"] == 10_000


def test_each_finished_pair_is_written_and_a_rerun_redoes_nothing(bench, tmp_path):
    m = _Counting(_oracle(bench))
    first = evaluate_benchmark(bench["root"], {"o": m}, tmp_path, clean_dir=bench["clean"],
                               variants=["remeshed", "clutter"], progress=False)
    assert m.calls == 6 and len(list((tmp_path / "pairs").rglob("pair*.json"))) == 6
    again = _Counting(_oracle(bench))
    second = evaluate_benchmark(bench["root"], {"o": again}, tmp_path, clean_dir=bench["clean"],
                                variants=["remeshed", "clutter"], progress=False)
    assert again.calls == 0 and second.meta["resumed_rows"] == 6
    assert second.rows == first.rows and second.summary == first.summary  # seconds too: those of the first run
    assert "6 rows reused" in (tmp_path / "table.md").read_text()
    # a changed input file: only its pairs are redone (A is the source of one pair and the target of another)
    f = bench["root"] / "remeshed" / "A.ply"
    st = f.stat()
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    try:
        third = _Counting(_oracle(bench))
        evaluate_benchmark(bench["root"], {"o": third}, tmp_path, clean_dir=bench["clean"],
                           variants=["remeshed", "clutter"], progress=False)
        assert third.calls == 2
    finally:
        os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    # another method under the same name is another signature: redone; resume=False redoes everything
    other = _Counting(_oracle(bench))
    other.signature = "another oracle"
    evaluate_benchmark(bench["root"], {"o": other}, tmp_path, clean_dir=bench["clean"], variants=["remeshed"],
                       progress=False)
    assert other.calls == 3
    fresh = _Counting(_oracle(bench))
    fresh.signature = "another oracle"
    evaluate_benchmark(bench["root"], {"o": fresh}, tmp_path, clean_dir=bench["clean"], variants=["remeshed"],
                       progress=False, resume=False)
    assert fresh.calls == 3


def test_ctrl_c_keeps_what_is_done_and_the_rerun_finishes_the_rest(bench, tmp_path):
    from ifmatch.eval.benchmark import EvaluationInterrupted

    full = evaluate_benchmark(bench["root"], {"o": _Counting(_oracle(bench))}, tmp_path / "full",
                              clean_dir=bench["clean"], variants=["remeshed", "clutter"], progress=False)
    m = _Counting(_oracle(bench), stop_at=4)
    with pytest.raises(EvaluationInterrupted) as ei:
        evaluate_benchmark(bench["root"], {"o": m}, tmp_path / "cut", clean_dir=bench["clean"],
                           variants=["remeshed", "clutter"], progress=False)
    assert "3 of 6 pairs" in str(ei.value) and "\n" not in str(ei.value)
    assert isinstance(ei.value, KeyboardInterrupt)
    md = (tmp_path / "cut" / "table.md").read_text()
    assert "INTERRUPTED after 3 of 6 pairs" in md
    with open(tmp_path / "cut" / "results.csv") as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["ok"] * 3
    assert ei.value.results.meta["interrupted"] == {"pairs_done": 3, "pairs_total": 6}
    rest = _Counting(_oracle(bench))
    done = evaluate_benchmark(bench["root"], {"o": rest}, tmp_path / "cut", clean_dir=bench["clean"],
                              variants=["remeshed", "clutter"], progress=False)
    assert rest.calls == 3  # only the pairs the interrupted run had not finished
    assert _strip_times(done.rows) == _strip_times(full.rows)
    assert "INTERRUPTED" not in (tmp_path / "cut" / "table.md").read_text()


def test_cli_ctrl_c_exits_130_with_one_line(bench, tmp_path, capsys, monkeypatch):
    import ifmatch.eval.benchmark as B
    from ifmatch.cli import main

    monkeypatch.setattr(B, "build_methods", lambda *a, **k: ({"euclidean": _Counting(_oracle(bench), 2)}, []))
    code = main(["evaluate", "--benchmark", str(bench["root"]), "--clean", str(bench["clean"]), "--out",
                 str(tmp_path), "--methods", "euclidean", "--variants", "remeshed", "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130 and len(err) == 1 and "interrupted after 1 of 3 pairs" in err[0] and "resume" in err[0]
    assert (tmp_path / "table.md").is_file() and len(list((tmp_path / "pairs").rglob("*.json"))) == 1


def test_out_is_checked_before_any_method_runs(bench, tmp_path):
    m = _Counting(_oracle(bench))
    kw = dict(clean_dir=bench["clean"], variants=["remeshed"], progress=False)
    with pytest.raises(InputError, match="is also an input"):
        evaluate_benchmark(bench["root"], {"o": m}, bench["root"], **kw)
    with pytest.raises(InputError, match="is also an input"):
        evaluate_benchmark(bench["root"], {"o": m}, bench["root"] / "remeshed", **kw)
    with pytest.raises(InputError, match="is also an input"):
        evaluate_benchmark(bench["root"], {"o": m}, bench["clean"], **kw)
    with pytest.raises(InputError, match="is also an input"):
        evaluate_benchmark(bench["root"], {"o": m}, bench["root"] / "remeshed" / "A.ply", **kw)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        evaluate_benchmark(bench["root"], {"o": m}, tmp_path / "file", **kw)
    with pytest.raises(InputError, match="cannot write"):
        evaluate_benchmark(bench["root"], {"o": m}, tmp_path / "file" / "out", **kw)
    assert m.calls == 0 and not list(bench["root"].glob("*.csv"))


def test_every_input_is_read_before_the_first_method_call(bench, tmp_path, monkeypatch):
    import ifmatch.eval.plan as P

    events = []
    real = P.load_shape
    monkeypatch.setattr(P, "load_shape", lambda *a, **k: (events.append("load"), real(*a, **k))[1])

    def method(src, tgt):
        events.append("call")
        return _oracle(bench)(src, tgt)

    evaluate_benchmark(bench["root"], {"o": method}, tmp_path, clean_dir=bench["clean"],
                       variants=["remeshed", "missing_parts"], progress=False)
    first_call = events.index("call")
    assert events.count("load") == 9 and "load" not in events[first_call:]  # 6 variant files + 3 clean meshes


def test_a_truncated_file_is_a_skipped_row_with_its_reason(bench, tmp_path):
    bad = tmp_path / "bench"
    index = json.loads((bench["root"] / "variants.json").read_text())
    index["entries"] = [e for e in index["entries"] if e["variant"] == "clutter"]
    for e in index["entries"]:
        (bad / e["file"]).parent.mkdir(parents=True, exist_ok=True)
        for k in ("file", "gt"):
            (bad / e[k]).write_bytes((bench["root"] / e[k]).read_bytes())
    data = (bad / "clutter" / "C.ply").read_bytes()
    (bad / "clutter" / "C.ply").write_bytes(data[: len(data) // 2])  # cut in the middle of its points
    (bad / "variants.json").write_text(json.dumps(index))
    m = _Counting(_oracle(bench))
    res = evaluate_benchmark(bad, {"o": m}, tmp_path / "out", clean_dir=bench["clean"], progress=False)
    rows = {(r["source"], r["target"]): r for r in res.rows}
    assert rows[("A", "B")]["status"] == "ok" and m.calls == 1
    assert rows[("B", "C")]["status"] == rows[("C", "A")]["status"] == "skipped"
    assert "C.ply" in rows[("B", "C")]["message"]
    assert res.summary["clutter"]["o"]["n_skipped"] == 2
    assert "skipped on clutter: 2 pairs" in (tmp_path / "out" / "table.md").read_text()


class _QualityResult:
    def __init__(self, p2p):
        self.p2p_src_to_tgt, self.outlier = p2p, None
        self.quality_source = {"chamfer": 0.01, "outliers": 0.5}
        self.quality_target = 0.02
        self.extras = {"note": "x", "error_x100": 99.0}  # a clashing name is prefixed


def test_extra_per_pair_fields_reach_results_csv(bench, tmp_path):
    class WithQuality:
        def match(self, src, tgt):
            return _QualityResult(_oracle(bench)(src, tgt)), {"map": 0.0, "quality_target": 0.03}

        def __call__(self, src, tgt):
            return self.match(src, tgt)[0].p2p_src_to_tgt

    res = evaluate_benchmark(bench["root"], {"q": WithQuality(), "e": _oracle(bench)}, tmp_path,
                             clean_dir=bench["clean"], variants=["remeshed"], progress=False)
    with open(tmp_path / "results.csv") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        header = reader.fieldnames
    extra = ["quality_source_chamfer", "quality_source_outliers", "quality_target", "note", "extra_error_x100"]
    assert header[-len(extra):] == extra and header[: -len(extra)][:3] == ["variant", "method", "pair"]
    q = [r for r in rows if r["method"] == "q"][0]
    assert float(q["quality_source_chamfer"]) == 0.01 and float(q["quality_target"]) == 0.03  # timings' wins
    assert float(q["error_x100"]) == pytest.approx(0.0, abs=1e-6) and q["extra_error_x100"] == "99.0"
    assert json.loads(q["method_timings"]) == {"map": 0.0}
    assert all(r["quality_target"] == "" for r in rows if r["method"] == "e")
    assert res.error("remeshed", "q") == pytest.approx(0.0, abs=1e-6)  # the table is unaffected


def test_cli_pairs_file(bench, tmp_path):
    (tmp_path / "pairs.txt").write_text("# source target\nB A\nC.ply,B\n")
    args = _parser().parse_args(["evaluate", "--benchmark", str(bench["root"]), "--out", str(tmp_path / "o"),
                                 "--methods", "euclidean", "--clean", str(bench["clean"]), "--pairs",
                                 str(tmp_path / "pairs.txt"), "--variants", "remeshed", "--no-progress"])
    assert args.func(args) == 0
    with open(tmp_path / "o" / "results.csv") as f:
        assert [(r["source"], r["target"]) for r in csv.DictReader(f)] == [("B", "A"), ("C", "B")]
    (tmp_path / "pairs.txt").write_text("B Z\n")
    args.pairs = tmp_path / "pairs.txt"
    with pytest.raises(InputError, match="names shape 'Z'"):
        args.func(args)


FAST_FIT = ["--set", "infer.stage1_steps=2", "--set", "infer.stage2_steps=2", "--set", "infer.n_restarts=1",
            "--set", "infer.n_points=100", "--set", "infer.retrieval_points=64", "--set", "infer.time_budget_s=none"]


@pytest.mark.slow
def test_cli_fits_go_to_a_cache_under_out_and_a_rerun_refits_nothing(bench, tmp_path, capsys):
    # the shipped model on the tiny benchmark with a few fit steps: three shapes, three fits
    out = tmp_path / "out"
    argv = ["evaluate", "--benchmark", str(bench["root"]), "--clean", str(bench["clean"]), "--out", str(out),
            "--methods", "ifmatch", "--variants", "remeshed", "--no-progress", *FAST_FIT]
    assert _parser().parse_args(argv).func(_parser().parse_args(argv)) == 0

    def fits():
        return {p: (p.stat().st_mtime_ns, p.stat().st_ino) for p in (out / "fits").rglob("*") if p.is_file()}

    first = fits()
    assert len(first) == 3 and all(p.parent == out / "fits" / "ifmatch" for p in first)
    table = json.loads((out / "results.json").read_text())["rows"]
    # the pairs lost (as if killed before their rows were written): redone from the cached fits, no new fit
    for p in (out / "pairs").rglob("*.json"):
        p.unlink()
    args = _parser().parse_args(argv)
    assert args.func(args) == 0
    assert fits() == first  # every fit is written when it is made, so an unchanged cache means no refit
    again = json.loads((out / "results.json").read_text())["rows"]
    assert _strip_times(again) == _strip_times(table)
    # and with the rows there, the matcher is not even called
    import ifmatch.match as M

    calls = []
    real = M.Matcher.match
    try:
        M.Matcher.match = lambda self, *a, **k: (calls.append(1), real(self, *a, **k))[1]
        args = _parser().parse_args(argv)
        assert args.func(args) == 0
    finally:
        M.Matcher.match = real
    assert calls == [] and fits() == first
    assert "3 rows reused" in capsys.readouterr().out
    # --zoomout acts on the maps only: from a copy of the fits it refits nothing, and each row says it ran
    import shutil

    out2 = tmp_path / "out_zoomout"
    shutil.copytree(out / "fits", out2 / "fits")
    argv2 = [a if a != str(out) else str(out2) for a in argv] + [
        "--zoomout", "--set", "infer.zoomout_k_init=10", "--set", "infer.zoomout_k_final=30",
        "--set", "infer.zoomout_samples=500"]
    args = _parser().parse_args(argv2)
    assert args.func(args) == 0
    assert sorted(p.name for p in (out2 / "fits").rglob("*.npz")) == sorted(p.name for p in first)
    rows = json.loads((out2 / "results.json").read_text())["rows"]
    assert rows and all(json.loads(r["method_timings"])["map_refine"] == "zoomout" for r in rows)


@pytest.mark.slow
def test_fit_shards_fit_each_shape_once_and_the_scoring_run_refits_nothing(bench, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ["evaluate", "--benchmark", str(bench["root"]), "--clean", str(bench["clean"]), "--out", str(out),
            "--methods", "ifmatch,euclidean", "--variants", "remeshed", "--no-progress", *FAST_FIT]

    def run(*extra):
        args = _parser().parse_args(argv + list(extra))
        return args.func(args)

    def fits():
        return {p.name: p.stat().st_mtime_ns for p in (out / "fits").rglob("*.npz")}

    assert run("--fit-shard", "1/2") == 0
    one = fits()
    assert len(one) == 2 and not (out / "results.json").exists()  # 3 shapes dealt out: 2 + 1, no scoring
    assert run("--fit-shard", "2/2") == 0
    both = fits()
    assert len(both) == 3 and all(both[k] == v for k, v in one.items())
    assert "share 2/2" in capsys.readouterr().out
    assert run() == 0 and fits() == both  # the scoring run reuses every fit
    assert json.loads((out / "results.json").read_text())["summary"]["remeshed"]["ifmatch"]["n_ok"] > 0
    with pytest.raises(SystemExit):
        _parser().parse_args(argv + ["--fit-shard", "3/2"])
    with pytest.raises(InputError, match="no learned method"):
        args = _parser().parse_args(argv[:-len(FAST_FIT)] + ["--fit-shard", "1/1"])
        args.methods = "euclidean"
        args.func(args)


def test_a_fit_shard_reads_only_its_shapes_and_skips_a_bad_file(bench, tmp_path, capsys):
    import shutil

    root = tmp_path / "bench"
    shutil.copytree(bench["root"], root)
    index = json.loads((root / "variants.json").read_text())
    bad = next(e for e in index["entries"] if e["variant"] == "remeshed")
    (root / bad["file"]).write_text("not a mesh")
    out = tmp_path / "out"
    # no clean meshes at all: a fit shard does not need them (the scoring run does)
    argv = ["evaluate", "--benchmark", str(root), "--clean", str(tmp_path / "missing"), "--out", str(out),
            "--methods", "ifmatch", "--variants", "remeshed", "--no-progress", "--fit-shard", "1/1", *FAST_FIT]
    args = _parser().parse_args(argv)
    assert args.func(args) == 0
    printed = capsys.readouterr().out
    assert f"not fitted: remeshed/{bad['shape']}" in printed and "fitted 2 of 3 shapes" in printed
    assert len(list((out / "fits").rglob("*.npz"))) == 2
