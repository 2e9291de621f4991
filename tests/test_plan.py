"""Plans: pairs files, the --out check, and every input read up front with the reason a bad one is skipped."""

import json

import numpy as np
import pytest
import trimesh

from ifmatch.data.io import save_mesh
from ifmatch.errors import InputError
from ifmatch.eval.plan import check_out_dir, load_inputs, pair_indices, plan_benchmark, read_pairs_file


def test_read_pairs_file(tmp_path):
    p = tmp_path / "pairs.txt"
    p.write_text("# comment\n\na b\nc.ply,d  # trailing comment\ne;f\n")
    assert read_pairs_file(p) == [("a", "b"), ("c", "d"), ("e", "f")]
    assert pair_indices(["a", "b", "c", "d", "e", "f"], read_pairs_file(p), 0, "x") == [(0, 1), (2, 3), (4, 5)]
    with pytest.raises(InputError, match="names shape 'f'"):
        pair_indices(["a", "b", "c", "d", "e"], read_pairs_file(p), 0, "x")
    p.write_text("a b c\n")
    with pytest.raises(InputError, match="line 1"):
        read_pairs_file(p)
    p.write_text("# nothing\n")
    with pytest.raises(InputError, match="no pairs"):
        read_pairs_file(p)
    with pytest.raises(InputError, match="not found"):
        read_pairs_file(tmp_path / "none.txt")


def _bench(tmp_path):
    m = trimesh.creation.icosphere(1)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    root = tmp_path / "b"
    (root / "v").mkdir(parents=True)
    entries = []
    for s in "ABC":
        save_mesh(tmp_path / "h" / "meshes" / f"{s}.ply", V, F)
        save_mesh(root / "v" / f"{s}.ply", V, F)
        np.save(root / "v" / f"{s}.gt.npy", np.arange(len(V)))
        entries.append({"variant": "v", "shape": s, "file": f"v/{s}.ply", "gt": f"v/{s}.gt.npy", "kind": "mesh"})
    (root / "variants.json").write_text(json.dumps({"entries": entries}))
    return root, tmp_path / "h"


def test_check_out_dir(tmp_path):
    root, clean = _bench(tmp_path)
    plan = plan_benchmark(root, clean_dir=clean)
    assert check_out_dir(tmp_path / "new" / "out", plan).is_dir()
    for bad in (root, root / "v", clean, clean / "meshes", root / ".." / "b"):
        with pytest.raises(InputError, match="is also an input"):
            check_out_dir(bad, plan)
    with pytest.raises(InputError, match="is also an input"):
        check_out_dir(root / "v" / "A.ply", plan)
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="not a folder"):
        check_out_dir(tmp_path / "file", plan)
    with pytest.raises(InputError, match="cannot write"):
        check_out_dir(root / "v" / "A.ply" / "sub", plan)
    assert not list((tmp_path / "new" / "out").iterdir())  # the probe file is gone


def test_load_inputs_records_each_bad_file_and_which_pairs_it_skips(tmp_path):
    root, clean = _bench(tmp_path)
    (root / "v" / "B.ply").write_text("ply\nformat ascii 1.0\nelement vertex 100\n")  # a cut header
    (clean / "meshes" / "C.ply").unlink()
    plan = plan_benchmark(root, clean_dir=clean, pairs="all")
    inp = load_inputs(plan)
    assert set(inp.bad) == {"v/B", "clean:C"} and "B.ply" in inp.bad["v/B"]
    why = {(j.src.shape, j.target): t for j, t in zip(plan.jobs, inp.truths)}
    assert not isinstance(why[("C", "A")], str)  # C is fine as a source: only its clean mesh is missing
    assert "B.ply" in why[("A", "B")] and "B.ply" in why[("B", "A")]
    assert "clean mesh of 'C'" in why[("A", "C")]
    (clean / "meshes" / "A.ply").unlink()
    with pytest.raises(InputError, match="no pair can be evaluated"):
        load_inputs(plan_benchmark(root, clean_dir=clean, pairs="all"))
