"""``ifmatch evaluate --dataset``: tiny files written in each public layout (FAUST registrations, FAUST / SCAPE
remeshed with .vts files, SHREC'19 models + groundtruth maps, SMAL), scored against hand-computed errors."""

import argparse
import csv
import json

import numpy as np
import pytest
import trimesh

from ifmatch.errors import InputError
from ifmatch.eval.benchmark import add_cli, evaluate_dataset
from ifmatch.eval.baselines import euclidean_nn
from ifmatch.eval.dataset_plan import load_dataset, plan_dataset
from ifmatch.eval.geodesics import GeodesicDistances
from ifmatch.data.io import save_mesh

ICO = trimesh.creation.icosphere(2)
V0, F0 = np.asarray(ICO.vertices), np.asarray(ICO.faces, dtype=np.int64)
N_TEMPLATE = 100  # template points of the remeshed layouts (fewer than the 162 vertices of a shape)


def _parser():
    p = argparse.ArgumentParser(prog="ifmatch")
    add_cli(p.add_subparsers(dest="command"))
    return p


def _identity(src, tgt):
    return np.arange(src.n_vertices, dtype=np.int64)


def _const(vertex):
    def f(src, tgt):
        return np.full(src.n_vertices, vertex, dtype=np.int64)
    return f


def _const_error(V, F, vertex, truth):
    """Mean over the ground-truth points of d(vertex, true vertex) / sqrt(area) x 100, by GeodesicDistances."""
    geo = GeodesicDistances(V, F)
    return float(100 * geo.pair_distances(np.full(len(truth), vertex), truth).mean() / np.sqrt(geo.area))


# ------------------------------------------------------------------ FAUST registrations
@pytest.fixture()
def faust(tmp_path):
    d = tmp_path / "MPI-FAUST" / "training" / "registrations"
    shapes = {}
    for i in (0, 1, 80, 81, 82):  # two training, three test registrations of one topology
        V = V0 * (1 + 0.05 * (i % 7)) + [0.0, 0.1 * (i % 3), 0.0]
        save_mesh(d / f"tr_reg_{i:03d}.ply", V, F0)
        shapes[f"tr_reg_{i:03d}"] = V
    return tmp_path / "MPI-FAUST", shapes


def test_faust_registrations_test_pairs_identity_truth(faust, tmp_path):
    root, shapes = faust
    plan = plan_dataset("faust", root)
    assert plan.meta["layout"] == "registrations" and plan.meta["split"] == "test"
    assert sorted((j.src.shape, j.target) for j in plan.jobs) == sorted(
        (a, b) for a in ("tr_reg_080", "tr_reg_081", "tr_reg_082") for b in ("tr_reg_080", "tr_reg_081", "tr_reg_082")
        if a != b)  # every ordered pair of the test split
    res = evaluate_dataset("faust", root, {"id": _identity, "c": _const(7), "euclidean": euclidean_nn}, tmp_path / "o",
                           progress=False)
    assert res.error("faust", "id") == pytest.approx(0.0, abs=1e-9)
    assert res.error("faust", "euclidean") == pytest.approx(0.0, abs=1e-6)  # scaled copies: NN is exact
    want = np.mean([_const_error(shapes[j.target], F0, 7, np.arange(len(V0))) for j in plan.jobs])
    assert res.error("faust", "c") == pytest.approx(want, rel=1e-6)
    for name in ("results.csv", "table.md", "table.csv", "stats.csv", "paired.csv", "results.json",
                 "curves_faust.png"):
        assert (tmp_path / "o" / name).is_file(), name
    js = json.loads((tmp_path / "o" / "results.json").read_text())
    assert js["meta"]["dataset"] == "faust" and js["meta"]["pairs"] == "all" and js["meta"]["n_jobs"] == 6
    assert {r["mode"] for r in js["rows"]} == {"mesh-to-mesh"}
    assert len(plan_dataset("faust", root, split="all").jobs) == 20


# ------------------------------------------------------------------ FAUST_r / SCAPE_r
def _write_remeshed(root, names, seed=0):
    """Each shape: the icosphere with its own vertex order and scale; its .vts gives, for each of the first
    N_TEMPLATE template vertices, the shape's vertex there (1-based)."""
    rng = np.random.default_rng(seed)
    out = {}
    for k, n in enumerate(names):
        perm = rng.permutation(len(V0))  # shape vertex i = template vertex perm[i]
        inv = np.empty_like(perm)
        inv[perm] = np.arange(len(perm))
        V = V0[perm] * (1.0 + 0.1 * k)
        save_mesh(root / "shapes" / f"{n}.off", V, inv[F0])
        (root / "corres").mkdir(parents=True, exist_ok=True)
        (root / "corres" / f"{n}.vts").write_text("".join(f"{inv[t] + 1}\n" for t in range(N_TEMPLATE)))
        out[n] = {"V": V, "F": inv[F0], "perm": perm, "inv": inv}
    return out


@pytest.mark.parametrize("name,names", [("faust", ["tr_reg_079", "tr_reg_080", "tr_reg_090", "tr_reg_099"]),
                                        ("scape", ["mesh050", "mesh051", "mesh060", "mesh070"])])
def test_remeshed_scored_at_the_template_points(tmp_path, name, names):
    shapes = _write_remeshed(tmp_path / "root", names)
    plan = plan_dataset(name, tmp_path / "root")
    assert plan.meta["layout"] == "remeshed" and {j.src.shape for j in plan.jobs} == set(names[1:])

    def oracle(src, tgt):  # through the template: source vertex i is template perm_s[i] = target inv_t[...]
        s, t = shapes[src.name.split("/")[1]], shapes[tgt.name.split("/")[1]]
        return t["inv"][s["perm"]]

    res = evaluate_dataset(name, tmp_path / "root", {"oracle": oracle, "c": _const(3)}, tmp_path / "o", progress=False)
    assert res.error(name, "oracle") == pytest.approx(0.0, abs=1e-9)
    want = np.mean([_const_error(shapes[j.target]["V"], shapes[j.target]["F"], 3,
                                 shapes[j.target]["inv"][:N_TEMPLATE]) for j in plan.jobs])
    assert res.error(name, "c") == pytest.approx(want, rel=1e-6)
    # only the template points count: 100 per pair, not the 162 vertices
    assert {r["n_evaluable"] for r in res.rows} == {N_TEMPLATE}
    everywhere = np.mean([_const_error(shapes[j.target]["V"], shapes[j.target]["F"], 3, np.arange(len(V0)))
                          for j in plan.jobs])
    assert abs(everywhere - want) > 1e-3


# ------------------------------------------------------------------ SHREC'19
@pytest.fixture()
def shrec(tmp_path):
    """Spheres of two connectivities and scales; x_y.txt = a nearest vertex of y on the unit sphere (1-based)."""
    root = tmp_path / "SHREC19"
    meshes = {"1": (trimesh.creation.icosphere(1), 1.0), "2": (trimesh.creation.icosphere(2), 1.7),
              "3": (trimesh.creation.icosphere(2), 0.6)}
    shapes = {}
    for n, (m, s) in meshes.items():
        save_mesh(root / "models" / f"{n}.obj", np.asarray(m.vertices) * s, m.faces)
        shapes[n] = (np.asarray(m.vertices) * s, np.asarray(m.faces))
    pairs = [("2", "1"), ("1", "3"), ("3", "2")]
    gts = {}
    (root / "groundtruth").mkdir(parents=True)
    from scipy.spatial import cKDTree

    for a, b in pairs:
        va, vb = shapes[a][0], shapes[b][0]
        gt = cKDTree(vb / np.linalg.norm(vb, axis=1, keepdims=True)).query(va / np.linalg.norm(va, axis=1,
                                                                                                keepdims=True))[1]
        gts[(a, b)] = gt
        (root / "groundtruth" / f"{a}_{b}.txt").write_text("".join(f"{i + 1}\n" for i in gt))
    (root / "PAIRS_list_SHREC19_connectivity.txt").write_text("".join(f"{a},{b}\n" for a, b in pairs))
    return root, shapes, pairs, gts


def test_shrec19_pairs_and_maps(shrec, tmp_path):
    root, shapes, pairs, gts = shrec
    plan = plan_dataset("shrec19", root)
    assert sorted((j.src.shape, j.target) for j in plan.jobs) == sorted(pairs)
    def oracle(src, tgt):  # x_y.txt read as "for each vertex of x, its vertex on y"
        return gts[(src.name.split("/")[1], tgt.name.split("/")[1])]

    res = evaluate_dataset("shrec19", root, {"oracle": oracle, "c": _const(0)}, tmp_path / "o", progress=False)
    assert res.error("shrec19", "oracle") == pytest.approx(0.0, abs=1e-9)
    want = np.mean([_const_error(*shapes[b], 0, gts[(a, b)]) for a, b in pairs])
    assert res.error("shrec19", "c") == pytest.approx(want, rel=1e-6)
    assert {r["n_evaluable"] for r in res.rows} == {len(shapes[a][0]) for a, _ in pairs}
    # a pairs file: its pairs, each needing its map
    (tmp_path / "p.txt").write_text("3 2\n")
    assert [(j.src.shape, j.target) for j in plan_dataset("shrec19", root, pairs=[("3", "2")]).jobs] == [("3", "2")]
    with pytest.raises(InputError, match="no ground-truth file") as ei:
        plan_dataset("shrec19", root, pairs=[("2", "3")])
    assert "2_3" in str(ei.value) and "\n" not in str(ei.value)


# ------------------------------------------------------------------ SMAL
def test_smal_shared_topology_all_pairs_or_test_txt(tmp_path):
    root = tmp_path / "smal"
    for k, n in enumerate(["cat", "dog", "horse", "cow"]):
        save_mesh(root / f"{n}.ply", V0 * [1 + 0.2 * k, 1, 1], F0)
    plan = plan_dataset("smal", root)
    assert len(plan.jobs) == 12 and plan.meta["split"].startswith("all")
    res = evaluate_dataset("smal", root, {"id": _identity}, tmp_path / "o", progress=False)
    assert res.error("smal", "id") == pytest.approx(0.0, abs=1e-9)
    (root / "test.txt").write_text("dog\nhorse\n")
    (root / "train.txt").write_text("cat\ncow\n")
    assert sorted((j.src.shape, j.target) for j in plan_dataset("smal", root).jobs) == [("dog", "horse"),
                                                                                         ("horse", "dog")]
    sub = tmp_path / "smal2" / "shapes"
    for n in ("a", "b"):
        save_mesh(sub / f"{n}.off", V0, F0)
    assert load_dataset("smal", tmp_path / "smal2")[0].names == ["a", "b"]


# ------------------------------------------------------------------ the command line and its errors
def _run_cli(argv, capsys):
    from ifmatch.cli import main

    code = main(argv)
    return code, capsys.readouterr()


def test_cli_dataset_writes_the_benchmark_tables(faust, tmp_path, capsys):
    root, _ = faust
    code, cap = _run_cli(["evaluate", "--dataset", "faust", "--root", str(root), "--out", str(tmp_path / "o"),
                          "--methods", "euclidean", "--no-progress"], capsys)
    assert code == 0, cap.err
    with open(tmp_path / "o" / "table.csv") as f:
        t = list(csv.DictReader(f))
    assert [r["variant"] for r in t] == ["faust"] and t[0]["pairs"] == "6"
    assert float(t[0]["euclidean (err x100)"]) == pytest.approx(0.0, abs=1e-6)
    assert "data set faust (registrations layout)" in (tmp_path / "o" / "table.md").read_text()


@pytest.mark.parametrize("case", ["wrong root", "missing vts", "pair names a missing shape", "no test shapes",
                                  "root without --dataset", "out is the root"])
def test_cli_dataset_errors_are_one_line(case, faust, tmp_path, capsys):
    root, _ = faust
    argv = ["evaluate", "--dataset", "faust", "--root", str(root), "--out", str(tmp_path / "o"),
            "--methods", "euclidean", "--no-progress"]
    expect = {"wrong root": "does not exist", "missing vts": "no correspondence file tr_reg_081.vts",
              "pair names a missing shape": "names shape 'tr_reg_050'", "no test shapes": "pass --split all",
              "root without --dataset": "--root is for --dataset", "out is the root": "is also an input"}[case]
    if case == "wrong root":
        argv[4] = str(tmp_path / "nowhere")
    elif case == "missing vts":
        shapes = _write_remeshed(tmp_path / "r", ["tr_reg_080", "tr_reg_081"])
        (tmp_path / "r" / "corres" / "tr_reg_081.vts").unlink()
        assert shapes
        argv[4] = str(tmp_path / "r")
    elif case == "pair names a missing shape":
        (tmp_path / "pairs.txt").write_text("tr_reg_080 tr_reg_081\ntr_reg_050 tr_reg_080\n")
        argv += ["--pairs", str(tmp_path / "pairs.txt")]
    elif case == "no test shapes":
        for p in (root / "training" / "registrations").glob("tr_reg_08*.ply"):
            p.unlink()
    elif case == "root without --dataset":
        argv[1:3] = ["--benchmark", str(root)]
    elif case == "out is the root":
        argv[argv.index("--out") + 1] = str(root)
    code, cap = _run_cli(argv, capsys)
    lines = cap.err.strip().splitlines()
    assert code == 2 and len(lines) == 1 and expect in lines[0], cap.err
    assert "Traceback" not in cap.err
