"""Tests for ifmatch.data.datasets: tiny fake copies of each benchmark layout, written to tmp_path."""

import numpy as np
import pytest
import trimesh

from ifmatch.data.datasets import (
    SHREC19_PAIRS_FILE,
    SHREC19_PARTIAL,
    Dataset,
    PairRecord,
    ShapeRecord,
    load_faust_registrations,
    load_pair_map,
    load_remeshed,
    load_shared_topology,
    load_shrec19,
    load_vts,
    shrec19_gt_files,
    shrec19_pairs,
)
from ifmatch.errors import InputError
from ifmatch.data.io import save_mesh


def _sphere(k: int, subdivisions: int = 1):
    """A deformed icosphere: same topology for every k, different geometry."""
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    v = m.vertices * np.array([1.0 + 0.1 * k, 1.0, 1.0 - 0.05 * k]) + [0.0, 0.2 * k, 0.0]
    return v, m.faces


def _one_line(exc_info):
    msg = str(exc_info.value)
    assert msg and "\n" not in msg
    return msg


# ------------------------------------------------------------------ FAUST registrations
@pytest.mark.parametrize("layout", ["official", "flat"])
def test_faust_registrations(tmp_path, layout):
    folder = tmp_path / "training" / "registrations" if layout == "official" else tmp_path
    ids = [0, 1, 79, 80, 99]
    for i in ids:
        save_mesh(folder / f"tr_reg_{i:03d}.ply", *_sphere(i % 5))
    (folder / "tr_reg_readme.ply").write_text("not a registration")  # ignored: not tr_reg_XXX
    ds = load_faust_registrations(tmp_path)
    assert isinstance(ds, Dataset) and len(ds) == 5
    assert ds.names == [f"tr_reg_{i:03d}" for i in ids]
    assert [r.split for r in ds] == ["train", "train", "train", "test", "test"]
    assert load_faust_registrations(tmp_path, "train").names == ["tr_reg_000", "tr_reg_001", "tr_reg_079"]
    assert load_faust_registrations(tmp_path, split="test").names == ["tr_reg_080", "tr_reg_099"]
    r = ds["tr_reg_080"]
    assert not r.is_loaded
    np.testing.assert_array_equal(r.template_vertices, np.arange(42))
    s = r.shape  # lazy load
    assert r.is_loaded and s.name == "tr_reg_080" and s.vertices.shape == (42, 3)
    np.testing.assert_allclose(s.vertices, _sphere(0)[0])
    assert "tr_reg_000" in ds and "x" not in ds


def test_faust_errors(tmp_path):
    with pytest.raises(InputError) as ei:
        load_faust_registrations(tmp_path / "missing")
    assert "does not exist" in _one_line(ei)
    with pytest.raises(InputError) as ei:
        load_faust_registrations(tmp_path)
    assert "tr_reg" in _one_line(ei)
    save_mesh(tmp_path / "tr_reg_000.ply", *_sphere(0))
    with pytest.raises(InputError) as ei:
        load_faust_registrations(tmp_path, split="val")
    assert "split" in _one_line(ei)
    with pytest.raises(InputError):
        load_faust_registrations(tmp_path / "tr_reg_000.ply")  # a file, not a folder


# ------------------------------------------------------------------ FAUST_r / SCAPE_r
def _write_remeshed(root, names, shapes_dir="shapes", corr_dir="correspondences", n_template=100):
    """Meshes of 42 vertices and .vts files of one line per template point (n_template), each the 1-based
    index of the mesh vertex at that template point (the layout of the remeshed FAUST_r / SCAPE_r)."""
    rng = np.random.default_rng(0)
    gts = {}
    for k, n in enumerate(names):
        v, f = _sphere(k)
        save_mesh(root / shapes_dir / f"{n}.off", v, f)
        gt0 = rng.integers(0, len(v), size=n_template)
        gts[n] = gt0
        (root / corr_dir).mkdir(parents=True, exist_ok=True)
        (root / corr_dir / f"{n}.vts").write_text("".join(f"{i + 1}\n" for i in gt0))  # 1-based on disk
    return gts


def test_faust_r(tmp_path):
    names = ["tr_reg_000", "tr_reg_001", "tr_reg_080", "tr_reg_099"]
    gts = _write_remeshed(tmp_path, names)
    ds = load_remeshed(tmp_path, "FAUST_r")
    assert ds.names == names
    assert [r.split for r in ds] == ["train", "train", "test", "test"]
    for r in ds:
        np.testing.assert_array_equal(r.template_vertices, gts[r.name])  # converted to 0-based
        assert r.template_vertices.dtype == np.int64 and len(r.template_vertices) == 100  # one per template point
    assert ds[2].shape.vertices.shape == (42, 3)
    assert load_remeshed(tmp_path, "faust_r", split="test").names == ["tr_reg_080", "tr_reg_099"]


def test_scape_r_alternative_folders_and_split(tmp_path):
    names = ["mesh000", "mesh050", "mesh051", "mesh070"]
    gts = _write_remeshed(tmp_path, names, shapes_dir="off", corr_dir="corres")
    ds = load_remeshed(tmp_path, "scape_r")
    assert ds.names == names
    assert [r.split for r in ds] == ["train", "train", "test", "test"]
    np.testing.assert_array_equal(ds["mesh070"].template_vertices, gts["mesh070"])


def test_remeshed_natural_order(tmp_path):
    _write_remeshed(tmp_path, ["mesh10", "mesh2", "mesh1"])
    assert load_remeshed(tmp_path, "scape_r").names == ["mesh1", "mesh2", "mesh10"]


def test_remeshed_errors(tmp_path):
    with pytest.raises(InputError) as ei:
        load_remeshed(tmp_path, "tosca_r")
    assert "unknown remeshed" in _one_line(ei)
    with pytest.raises(InputError) as ei:
        load_remeshed(tmp_path, "faust_r")
    assert "no meshes" in _one_line(ei)
    _write_remeshed(tmp_path, ["tr_reg_000", "tr_reg_001"])
    # a mesh without .vts
    save_mesh(tmp_path / "shapes" / "tr_reg_002.off", *_sphere(2))
    with pytest.raises(InputError) as ei:
        load_remeshed(tmp_path, "faust_r")
    assert "tr_reg_002.vts" in _one_line(ei)
    # a malformed .vts
    (tmp_path / "correspondences" / "tr_reg_002.vts").write_text("1\nfoo\n")
    with pytest.raises(InputError) as ei:
        load_remeshed(tmp_path, "faust_r")
    assert "line 2" in _one_line(ei)
    # a 0 in a 1-based file
    (tmp_path / "correspondences" / "tr_reg_002.vts").write_text("0\n1\n")
    with pytest.raises(InputError) as ei:
        load_remeshed(tmp_path, "faust_r")
    assert "1-based" in _one_line(ei)
    # a .vts of another length than the others: one line per template vertex in every file
    (tmp_path / "correspondences" / "tr_reg_002.vts").write_text("1\n2\n")
    with pytest.raises(InputError) as ei:
        load_remeshed(tmp_path, "faust_r")
    assert "tr_reg_002.vts has 2 lines" in _one_line(ei)
    # a .vts naming a vertex past its mesh: reported when the mesh is loaded
    (tmp_path / "correspondences" / "tr_reg_002.vts").write_text("43\n" * 100)
    ds = load_remeshed(tmp_path, "faust_r")
    with pytest.raises(InputError) as ei:
        ds["tr_reg_002"].shape
    assert "42 vertices" in _one_line(ei) and "vertex 43" in str(ei.value)


def test_load_vts_formats(tmp_path):
    p = tmp_path / "a.vts"
    p.write_text("3\n1\n\n2.0\n")
    np.testing.assert_array_equal(load_vts(p), [2, 0, 1])
    p.write_text("1 2\n")
    with pytest.raises(InputError, match="columns"):
        load_vts(p)
    p.write_text("")
    with pytest.raises(InputError, match="empty"):
        load_vts(p)
    with pytest.raises(InputError, match="no such"):
        load_vts(tmp_path / "none.vts")


# ------------------------------------------------------------------ SHREC'19
def _write_shrec(root, mesh_dir="off", gt_dir="FARMgt_txt", ext="obj", gt_ext="txt", pairs_file=True):
    """Four shapes of different connectivity; gt maps that are checkable (nearest vertex on the rescaled sphere)."""
    subdiv = {1: 1, 2: 2, 3: 1, 40: 2}
    shapes = {}
    for k, (n, s) in enumerate(subdiv.items()):
        v, f = _sphere(k, subdivisions=s)
        save_mesh(root / mesh_dir / f"{n}.{ext}", v, f)
        shapes[n] = v
    pairs = [(1, 2), (2, 3), (3, 1), (1, 40)]
    gts = {}
    rng = np.random.default_rng(1)
    (root / gt_dir).mkdir(parents=True, exist_ok=True)
    for a, b in pairs:
        gt0 = rng.integers(0, len(shapes[b]), size=len(shapes[a]))
        gts[(str(a), str(b))] = gt0
        (root / gt_dir / f"{a}_{b}.{gt_ext}").write_text("".join(f"{i + 1}\n" for i in gt0))
    if pairs_file:
        (root / SHREC19_PAIRS_FILE).write_text("".join(f"{a},{b}\n" for a, b in pairs))
    return shapes, pairs, gts


def test_shrec19_official_layout(tmp_path):
    shapes, pairs, gts = _write_shrec(tmp_path)
    ds = load_shrec19(tmp_path)
    assert ds.names == ["1", "2", "3", "40"]  # numeric, not lexicographic
    assert all(r.split == "test" and r.template_vertices is None for r in ds)
    assert ds["2"].shape.vertices.shape == (162, 3)
    ps = shrec19_pairs(tmp_path)
    assert [(p.source, p.target) for p in ps] == [(str(a), str(b)) for a, b in pairs]  # pair-list order
    assert isinstance(ps[0], PairRecord) and ps[0].gt_path.name == "1_2.txt"
    src, tgt, gt_path = ps[1]  # a plain 3-tuple too
    m = load_pair_map(gt_path, n_source=len(shapes[2]), n_target=len(shapes[3]))
    np.testing.assert_array_equal(m, gts[("2", "3")])  # 0-based now
    assert m.dtype == np.int64
    assert [(p.source, p.target) for p in shrec19_pairs(tmp_path, exclude=SHREC19_PARTIAL)] == [
        ("1", "2"), ("2", "3"), ("3", "1")]


def test_shrec19_remeshed_layout_without_pair_list(tmp_path):
    _, _, gts = _write_shrec(tmp_path, mesh_dir="off", gt_dir="corres", ext="off", gt_ext="map", pairs_file=False)
    ps = shrec19_pairs(tmp_path)
    assert [(p.source, p.target) for p in ps] == [("1", "2"), ("1", "40"), ("2", "3"), ("3", "1")]
    assert all(p.gt_path.suffix == ".map" for p in ps)
    np.testing.assert_array_equal(load_pair_map(ps[1].gt_path), gts[("1", "40")])


def test_shrec19_errors(tmp_path):
    with pytest.raises(InputError) as ei:
        load_shrec19(tmp_path)
    assert "named by number" in _one_line(ei)
    shapes, _, _ = _write_shrec(tmp_path)
    # a listed pair without its file
    (tmp_path / SHREC19_PAIRS_FILE).write_text("1,2\n2,1\n")
    with pytest.raises(InputError) as ei:
        shrec19_pairs(tmp_path)
    assert "2_1" in _one_line(ei)
    (tmp_path / SHREC19_PAIRS_FILE).write_text("1;2\n")
    with pytest.raises(InputError) as ei:
        shrec19_pairs(tmp_path)
    assert "line 1" in _one_line(ei)
    # a pair naming a shape without mesh
    (tmp_path / SHREC19_PAIRS_FILE).unlink()
    (tmp_path / "FARMgt_txt" / "1_7.txt").write_text("1\n")
    with pytest.raises(InputError) as ei:
        shrec19_pairs(tmp_path)
    assert "shape 7" in _one_line(ei)
    # map checks
    gt = tmp_path / "FARMgt_txt" / "1_2.txt"
    with pytest.raises(InputError, match="source shape has 5"):
        load_pair_map(gt, n_source=5)
    with pytest.raises(InputError, match="past the 3 target"):
        load_pair_map(gt, n_target=3)
    gt.write_text("0\n5\n")
    with pytest.raises(InputError, match="0-based"):
        load_pair_map(gt)
    np.testing.assert_array_equal(load_pair_map(gt, one_based=False), [0, 5])


def test_shrec19_pairs_given_and_gt_files(tmp_path):
    _write_shrec(tmp_path, mesh_dir="models", gt_dir="groundtruth")
    gt_dir, files = shrec19_gt_files(tmp_path)
    assert gt_dir == tmp_path / "groundtruth" and set(files) == {("1", "2"), ("2", "3"), ("3", "1"), ("1", "40")}
    ps = shrec19_pairs(tmp_path, pairs=[("3", "1"), ("01", "2")])  # the given order; numbers normalised
    assert [(p.source, p.target) for p in ps] == [("3", "1"), ("1", "2")]
    with pytest.raises(InputError) as ei:
        shrec19_pairs(tmp_path, pairs=[("2", "1")])
    assert "2_1" in _one_line(ei) and "no ground-truth file" in str(ei.value)


def test_shrec19_no_gt_folder(tmp_path):
    save_mesh(tmp_path / "1.off", *_sphere(0))
    with pytest.raises(InputError) as ei:
        shrec19_pairs(tmp_path)
    assert "ground-truth" in _one_line(ei)


# ------------------------------------------------------------------ shared topology
def test_shared_topology(tmp_path):
    for k, n in enumerate(["cat_10", "cat_2", "dog_1", "horse_1"]):
        save_mesh(tmp_path / f"{n}.ply", *_sphere(k))
    (tmp_path / "train.txt").write_text("cat_10\ncat_2.ply\n")
    (tmp_path / "test.txt").write_text("horse_1\n")
    ds = load_shared_topology(tmp_path, name="smal")
    assert ds.name == "smal"
    assert ds.names == ["cat_2", "cat_10", "dog_1", "horse_1"]  # natural order
    assert [r.split for r in ds] == ["train", "train", "", "test"]
    assert all(r.is_loaded for r in ds)
    for r in ds:
        np.testing.assert_array_equal(r.template_vertices, np.arange(42))
    assert ds.subset("train").names == ["cat_2", "cat_10"]
    np.testing.assert_array_equal(ds["dog_1"].shape.faces, _sphere(0)[1])


def test_shared_topology_errors(tmp_path):
    with pytest.raises(InputError) as ei:
        load_shared_topology(tmp_path)
    assert "no file matches" in _one_line(ei)
    v, f = _sphere(0)
    save_mesh(tmp_path / "a.ply", v, f)
    save_mesh(tmp_path / "b.ply", v, f[:, [1, 2, 0]][::-1])  # same triangles, other face array
    with pytest.raises(InputError) as ei:
        load_shared_topology(tmp_path)
    assert "faces differ" in _one_line(ei) and "b.ply" in str(ei.value)
    save_mesh(tmp_path / "b.ply", *_sphere(0, subdivisions=2))
    with pytest.raises(InputError) as ei:
        load_shared_topology(tmp_path)
    assert "162 vertices" in _one_line(ei)
    (tmp_path / "b.ply").unlink()
    save_mesh(tmp_path / "b.ply", v, f[:-1])
    with pytest.raises(InputError, match="faces vs"):
        load_shared_topology(tmp_path)
    (tmp_path / "b.ply").unlink()
    (tmp_path / "train.txt").write_text("zebra\n")
    with pytest.raises(InputError, match="zebra"):
        load_shared_topology(tmp_path)
    (tmp_path / "train.txt").write_text("a\n")
    (tmp_path / "test.txt").write_text("a\n")
    with pytest.raises(InputError, match="both"):
        load_shared_topology(tmp_path)


# ------------------------------------------------------------------ records
def test_record_and_dataset_checks(tmp_path):
    p = save_mesh(tmp_path / "x.off", *_sphere(0))
    with pytest.raises(InputError):
        ShapeRecord("x", p, split="val")
    with pytest.raises(InputError):
        ShapeRecord("x", p, np.array([0.5, 1.0]))
    with pytest.raises(InputError):
        ShapeRecord("x", p, np.array([-1, 2]))
    r = ShapeRecord("x", p, np.arange(42))
    assert r.shape.n_vertices == 42
    r.unload()
    assert not r.is_loaded
    with pytest.raises(InputError, match="duplicate"):
        Dataset("d", tmp_path, [r, ShapeRecord("x", p)])
    ds = Dataset("d", tmp_path, [r])
    with pytest.raises(InputError, match="no shape named"):
        ds["y"]
    assert ds[0] is r and list(ds) == [r]
