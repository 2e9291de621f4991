"""The registry and make_variant(s): ground truth, determinism, seed streams, bad input, the index, the CLI."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
import trimesh
from _meshes import ellipsoid_body

from ifmatch.cli import main as cli_main
from ifmatch.data import corrupt as C
from ifmatch.data import io as ifio
from ifmatch.data import variants as Vr
from ifmatch.errors import InputError

# Small amounts so the whole registry runs in well under a second per variant.
SMALL = {
    "remeshed": {"target_vertices": 300},
    "density": {"n_points": 800},
    "noisy_cloud": {"n_points": 800},
    "dense_noisy_cloud": {"n_points": 2000},
    "clutter": {"n_points": 800},
    "clutter_20": {"n_points": 800},
    "outliers": {"n_points": 1000},
    "outliers_noise": {"n_points": 1000},
    "missing_parts": {},
    "depth_scan": {"image_size": (80, 60)},
}


@pytest.fixture(scope="module")
def body():
    return ellipsoid_body()


def test_registry_gt_valid_and_outlier_counts(body):
    V, F = body
    assert set(SMALL) == set(Vr.VARIANTS)
    for name, amounts in SMALL.items():
        v = Vr.make_variant(name, V, F, seed=3, shape="b", **amounts)
        assert v.name == name
        assert v.points.ndim == 2 and v.points.shape[1] == 3 and np.isfinite(v.points).all()
        assert v.gt.dtype == np.int64 and v.gt.shape == (len(v.points),)
        assert v.gt.min() >= -1 and v.gt.max() < len(V)
        expected_junk = {"clutter": 80, "clutter_20": 160, "outliers": 200, "outliers_noise": 200}.get(name, 0)
        assert int((v.gt == -1).sum()) == expected_junk, name
        if v.faces is not None:
            assert v.faces.min() >= 0 and v.faces.max() < len(v.points)
        assert isinstance(v.params, dict) and v.params
        json.dumps(Vr._jsonable(v.params))  # recorded params serialise


def test_cloud_counts_defaults(body):
    V, F = body
    assert len(Vr.make_variant("dense_noisy_cloud", V, F, 0).points) == 45000
    assert len(Vr.make_variant("outliers", V, F, 0).points) == 10000


def test_determinism_and_seed_streams(body):
    V, F = body
    for name in ("remeshed", "noisy_cloud", "missing_parts", "depth_scan"):
        a = Vr.make_variant(name, V, F, 7, shape="s", **SMALL[name])
        b = Vr.make_variant(name, V, F, 7, shape="s", **SMALL[name])
        assert np.array_equal(a.points, b.points) and np.array_equal(a.gt, b.gt)
    by_int = C.noisy_cloud(V, F, 11, n_points=50)  # an int seed is accepted as well as a Generator
    assert np.array_equal(by_int.points, C.noisy_cloud(V, F, np.random.default_rng(11), n_points=50).points)
    with pytest.raises(InputError):
        C.noisy_cloud(V, F, None)
    a = Vr.make_variant("noisy_cloud", V, F, 7, shape="s", n_points=100)
    assert not np.array_equal(a.points, Vr.make_variant("noisy_cloud", V, F, 8, shape="s", n_points=100).points)
    assert not np.array_equal(a.points, Vr.make_variant("noisy_cloud", V, F, 7, shape="t", n_points=100).points)


def test_bad_input(body):
    V, F = body
    with pytest.raises(InputError):
        Vr.make_variant("nope", V, F, 0)
    with pytest.raises(InputError):
        Vr.make_variant("clutter", V, F, 0, fractoin=0.2)
    with pytest.raises(InputError):
        Vr.make_variant("clutter", V, F, 0, fraction=1.5)
    with pytest.raises(InputError):
        Vr.make_variant("noisy_cloud", V, None, 0)
    with pytest.raises(InputError):
        Vr.make_variant("noisy_cloud", V, F + len(V), 0)
    with pytest.raises(InputError):
        Vr.make_variant("depth_scan", V, F, 0, elevation_deg=90)  # up direction undefined
    with pytest.raises(InputError):
        Vr.make_variant("depth_scan", V, F, 0, image_size=(0, 10))
    with pytest.raises(InputError):
        Vr.make_variant("depth_scan", V, F, 0, max_incidence_deg=0.0)  # every hit is oblique
    with pytest.raises(InputError):
        Vr.parse_overrides(["clutter.fraction"])
    with pytest.raises(InputError):
        Vr.parse_overrides(["bogus.fraction=1"])


@pytest.fixture()
def humans_dir(tmp_path, body):
    V, F = body
    root = tmp_path / "humans"
    names = [f"tr_reg_{i:03d}" for i in range(3)]
    for i, n in enumerate(names):
        ifio.save_mesh(root / "meshes" / f"{n}.ply", V * (1 + 0.05 * i), F)
    (root / "split.json").write_text(json.dumps({"train": names[:1], "test": names[1:], "topology": "x", "seed": 0}))
    np.savez(root / "keypoints.npz", **{n: V[:5] for n in names})
    return root


def test_make_variants_writes_index_and_is_seeded(tmp_path, humans_dir):
    over = {k: SMALL[k] for k in ("clutter", "remeshed", "depth_scan", "missing_parts")}
    runs = []
    for out in ("a", "b"):
        entries = Vr.make_variants(humans_dir, tmp_path / out, 5, variants=list(over), **over)
        runs.append(entries)
    idx = json.loads((tmp_path / "a" / "variants.json").read_text())
    assert idx["seed"] == 5 and len(idx["entries"]) == 2 * 4
    assert {e["shape"] for e in idx["entries"]} == {"tr_reg_001", "tr_reg_002"}  # the test split only
    for e in idx["entries"]:
        shape = ifio.load_shape(tmp_path / "a" / e["file"])
        gt = np.load(tmp_path / "a" / e["gt"])
        assert len(gt) == shape.n_vertices == e["n"]
        assert (e["kind"] == "mesh") == shape.is_mesh
        if e["variant"] == "clutter":
            assert (gt == -1).sum() == e["params"]["n_clutter"] == 80
        if e["variant"] == "depth_scan":
            with np.load(tmp_path / "a" / e["keypoints"]) as z:
                assert z["keypoints"].shape == (5, 3) and z["visible"].dtype == bool
        for f in (e["file"], e["gt"]):
            assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    Vr.make_variants(humans_dir, tmp_path / "c", 6, variants=["clutter"], clutter=SMALL["clutter"])
    assert (tmp_path / "c" / "clutter" / "tr_reg_001.ply").read_bytes() != (
        tmp_path / "a" / "clutter" / "tr_reg_001.ply").read_bytes()


def test_make_variants_from_list_and_errors(tmp_path, humans_dir):
    files = [humans_dir / "meshes" / "tr_reg_000.ply"]
    entries = Vr.make_variants(files, tmp_path / "o", 0, variants=["noisy_cloud"], noisy_cloud={"n_points": 50})
    assert len(entries) == 1 and entries[0]["shape"] == "tr_reg_000"
    with pytest.raises(InputError):
        Vr.make_variants(tmp_path / "nowhere", tmp_path / "o", 0)
    with pytest.raises(InputError):
        Vr.make_variants(files, tmp_path / "o", 0, variants=["bogus"])


def test_cli(tmp_path, humans_dir, capsys):
    out = tmp_path / "cli"
    rc = cli_main(["data", "variants", "--data", str(humans_dir), "--out", str(out), "--seed", "1",
                   "--variants", "clutter,missing_parts", "--set", "clutter.fraction=0.25",
                   "--set", "clutter.n_points=400", "--set", "missing_parts.method=ball"])
    assert rc == 0
    idx = json.loads((out / "variants.json").read_text())
    cl = [e for e in idx["entries"] if e["variant"] == "clutter"]
    assert cl and all(e["params"]["fraction"] == 0.25 and e["params"]["n_clutter"] == 100 for e in cl)
    assert all(e["params"]["method"] == "ball" for e in idx["entries"] if e["variant"] == "missing_parts")
    capsys.readouterr()
    assert cli_main(["data", "variants", "--data", str(humans_dir), "--out", str(out), "--set", "clutter=1"]) == 2
    assert "VARIANT.AMOUNT=VALUE" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli_main(["data", "variants", "--help"])
    assert "unit radii" in capsys.readouterr().out


# ------------------------------------------------------------------ behaviour kept through the split of corrupt.py
GOLDEN = {"remeshed": {"target_vertices": 150}, "density": {"n_points": 200}, "noisy_cloud": {"n_points": 200},
          "dense_noisy_cloud": {"n_points": 300}, "clutter": {"n_points": 200}, "clutter_20": {"n_points": 200},
          "outliers": {"n_points": 200}, "outliers_noise": {"n_points": 200}, "missing_parts": {"method": "ball"},
          "depth_scan": {"image_size": (40, 30)}}


def test_variants_equal_those_before_the_split():
    """Every variant of a small ellipsoid equals what corrupt.py made before it was split (commit 4a741d4).

    ``tests/data/variants_golden.npz`` was written by that code with exactly these calls (points stored as
    float32 to keep the file small): gt, faces and recorded params must match exactly, points to float32.
    """
    m = trimesh.creation.icosphere(2)
    V = m.vertices * np.array([0.3, 0.9, 0.2]) + np.array([0.1, 1.0, -0.2])
    F = np.asarray(m.faces)
    kp = V[[0, 40, 80, 120]] * 0.98
    with np.load(Path(__file__).parent / "data" / "variants_golden.npz") as g:
        golden = {k: g[k] for k in g.files}
    assert set(GOLDEN) == set(Vr.VARIANTS)
    for name, amounts in GOLDEN.items():
        extra = {"keypoints": kp} if name == "depth_scan" else {}
        v = Vr.make_variant(name, V, F, seed=3, shape="b", **amounts, **extra)
        np.testing.assert_array_equal(v.gt, golden[f"{name}/gt"], err_msg=name)
        faces = np.zeros((0, 3), np.int64) if v.faces is None else v.faces
        np.testing.assert_array_equal(faces, golden[f"{name}/faces"], err_msg=name)
        np.testing.assert_allclose(v.points.astype(np.float32), golden[f"{name}/points"], rtol=0, atol=1e-6,
                                   err_msg=name)
        assert json.dumps(Vr._jsonable(v.params), sort_keys=True) == str(golden[f"{name}/params"]), name
        if v.keypoints_visible is not None:
            np.testing.assert_array_equal(v.keypoints_visible, golden[f"{name}/keypoints_visible"])


def test_old_import_path_still_works():
    from ifmatch.data.corrupt import VARIANTS, make_variant, make_variants

    assert VARIANTS is Vr.VARIANTS and make_variants is Vr.make_variants and make_variant is Vr.make_variant
    assert C.depth_scan is Vr.VARIANTS["depth_scan"]
    with pytest.raises(AttributeError):
        C.no_such_name  # noqa: B018


# ------------------------------------------------------------------ strict --set, seeds, outputs that are inputs
def test_parse_overrides_strict_types():
    got = Vr.parse_overrides(["clutter.fraction=0.2", "depth_scan.image_size=[160,120]", "missing_parts.shuffle=false",
                              "missing_parts.direction=0,1,0", "outliers_noise.noise_sigma=0.02",
                              "clutter_20.n_points=300", "missing_parts.method=ball"])
    assert got == {"clutter": {"fraction": 0.2}, "depth_scan": {"image_size": [160, 120]},
                   "missing_parts": {"shuffle": False, "direction": [0.0, 1.0, 0.0], "method": "ball"},
                   "outliers_noise": {"noise_sigma": 0.02}, "clutter_20": {"n_points": 300}}
    for item, match in [("clutter.fraction=abc", "clutter.fraction must be a finite float, got 'abc'"),
                        ("clutter.n_points=5.5", "clutter.n_points must be an int"),
                        ("clutter.fractoin=0.2", "clutter has no amount 'fractoin'"),
                        ("missing_parts.shuffle=maybe", "must be a bool"),
                        ("depth_scan.image_size=[1,]", "must be a list"),
                        ("depth_scan.image_size=[a,b]", "must be an int"),
                        ("depth_scan.keypoints=[1,2]", "cannot be set on the command line"),
                        ("clutter.fraction=nan", "finite float")]:
        with pytest.raises(InputError, match=re.escape(match)) as ei:
            Vr.parse_overrides([item])
        assert "\n" not in str(ei.value)


def test_negative_seed_is_one_line_error(body):
    V, F = body
    with pytest.raises(InputError, match="non-negative integer, got -1"):
        Vr.make_variant("noisy_cloud", V, F, -1, n_points=10)
    with pytest.raises(InputError, match="non-negative"):
        C.noisy_cloud(V, F, -3, n_points=10)


def test_out_equal_to_an_input_refused(tmp_path, humans_dir):
    before = sorted(p.name for p in humans_dir.rglob("*"))
    for out in (humans_dir, humans_dir / "meshes", humans_dir / "." / "meshes" / ".."):
        with pytest.raises(InputError, match="is also an input"):
            Vr.make_variants(humans_dir, out, 0, variants=["noisy_cloud"], noisy_cloud={"n_points": 20})
    assert sorted(p.name for p in humans_dir.rglob("*")) == before  # nothing written
    bench = tmp_path / "bench"  # a mesh listed explicitly whose output would replace it
    src = bench / "remeshed" / "tr_reg_001.ply"
    src.parent.mkdir(parents=True)
    src.write_bytes((humans_dir / "meshes" / "tr_reg_001.ply").read_bytes())
    with pytest.raises(InputError, match="is also an input"):
        Vr.make_variants([src], bench, 0, variants=["remeshed"])


def test_cli_one_line_errors(tmp_path, humans_dir, capsys):
    for argv, match in [(["--set", "clutter.fraction=abc"], "clutter.fraction must be a finite float"),
                        (["--seed", "-1"], "--seed must be a non-negative integer, got -1"),
                        (["--out", str(humans_dir)], "is also an input")]:
        out = ["--out", str(tmp_path / "v")] if "--out" not in argv else []
        rc = cli_main(["data", "variants", "--data", str(humans_dir), "--variants", "clutter", *out, *argv])
        err = capsys.readouterr().err
        assert rc == 2 and match in err and err.count("\n") == 1, (argv, err)
