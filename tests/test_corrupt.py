"""Benchmark variants: ground truth, counts, noise statistics, partiality, self-occlusion, determinism, CLI."""

import json

import igl
import numpy as np
import pytest
import trimesh

from ifmatch.data import corrupt as C
from ifmatch.data import io as ifio
from ifmatch.cli import main as cli_main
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
    """An ellipsoid 'body' (642 vertices), Y up, in metres-like units off the origin."""
    m = trimesh.creation.icosphere(3)
    return m.vertices * np.array([0.3, 0.9, 0.2]) + np.array([0.1, 1.0, -0.2]), np.asarray(m.faces)


def _dist_to_mesh(P, V, F):
    d2, _, _ = igl.point_mesh_squared_distance(np.asarray(P, float), np.asarray(V, float), np.asarray(F, np.int64))
    return np.sqrt(d2)


def test_registry_gt_valid_and_outlier_counts(body):
    V, F = body
    assert set(SMALL) == set(C.VARIANTS)
    for name, amounts in SMALL.items():
        v = C.make_variant(name, V, F, seed=3, shape="b", **amounts)
        assert v.name == name
        assert v.points.ndim == 2 and v.points.shape[1] == 3 and np.isfinite(v.points).all()
        assert v.gt.dtype == np.int64 and v.gt.shape == (len(v.points),)
        assert v.gt.min() >= -1 and v.gt.max() < len(V)
        expected_junk = {"clutter": 80, "clutter_20": 160, "outliers": 200, "outliers_noise": 200}.get(name, 0)
        assert int((v.gt == -1).sum()) == expected_junk, name
        if v.faces is not None:
            assert v.faces.min() >= 0 and v.faces.max() < len(v.points)
        assert isinstance(v.params, dict) and v.params
        json.dumps(C._jsonable(v.params))  # recorded params serialise


def test_cloud_counts_defaults(body):
    V, F = body
    assert len(C.make_variant("dense_noisy_cloud", V, F, 0).points) == 45000
    assert len(C.make_variant("outliers", V, F, 0).points) == 10000


def test_noise_level_matches_sigma():
    m = trimesh.creation.icosphere(4)
    V, F = m.vertices * 2.0, np.asarray(m.faces)
    _, r = C.unit_radius(V)
    assert r == pytest.approx(2.0 * 1.03, rel=1e-6)
    sigma = 0.01
    v = C.noisy_cloud(V, F, np.random.default_rng(0), n_points=20000, sigma=sigma)
    d = _dist_to_mesh(v.points, V, F)
    # Small noise on a smooth surface: distance = |normal component| ~ half-normal, mean sigma*sqrt(2/pi).
    assert d.mean() == pytest.approx(sigma * r * np.sqrt(2 / np.pi), rel=0.03)
    # Noise is isotropic: the full displacement from the gt vertex is much larger than the normal part.
    assert np.all(d < 6 * sigma * r)
    v0 = C.noisy_cloud(V, F, np.random.default_rng(0), n_points=2000, sigma=0.0)
    assert _dist_to_mesh(v0.points, V, F).max() < 1e-9


def test_outliers_displaced_and_inliers_on_surface(body):
    V, F = body
    _, r = C.unit_radius(V)
    v = C.outliers(V, F, np.random.default_rng(1), n_points=4000, fraction=0.2, outlier_sigma=0.1)
    d = _dist_to_mesh(v.points, V, F)
    out = v.gt == -1
    assert out.sum() == 800
    assert d[~out].max() < 1e-9
    assert d[out].mean() > 0.03 * r
    v2 = C.outliers(V, F, np.random.default_rng(1), n_points=4000, min_offset=0.15)
    assert (v2.gt == -1).sum() == 800
    vn = C.outliers_noise(V, F, np.random.default_rng(1), n_points=4000, noise_sigma=0.01)
    dn = _dist_to_mesh(vn.points, V, F)[vn.gt >= 0]
    assert dn.mean() == pytest.approx(0.01 * r * np.sqrt(2 / np.pi), rel=0.15)


def test_clutter_uniform_in_padded_box(body):
    V, F = body
    _, r = C.unit_radius(V)
    v = C.clutter(V, F, np.random.default_rng(2), fraction=0.25, n_points=4000, padding=0.1)
    junk = v.points[v.gt == -1]
    assert len(junk) == 1000
    assert (v.gt[:2000] == -1).sum() > 300  # mixed in, not appended at the end
    lo, hi = V.min(0) - 0.1 * r, V.max(0) + 0.1 * r
    assert np.all(junk >= lo) and np.all(junk <= hi)
    frac_low = ((junk - lo) / (hi - lo) < 0.5).mean(axis=0)
    assert np.all(np.abs(frac_low - 0.5) < 0.06)
    assert _dist_to_mesh(v.points[v.gt >= 0], V, F).max() < 1e-9


@pytest.mark.parametrize("method", ["isotropic", "decimate"])
def test_remeshed_new_connectivity_gt_nearby(body, method):
    V, F = body
    v = C.remeshed(V, F, np.random.default_rng(0), target_vertices=300, method=method)
    assert v.faces is not None and len(v.faces) != len(F)
    assert 150 < len(v.points) < 600
    edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    max_edge = np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1).max()
    assert np.linalg.norm(v.points - V[v.gt], axis=1).max() <= max_edge
    assert _dist_to_mesh(v.points, V, F).max() < 1e-6  # re-projected onto the clean surface
    assert abs(np.corrcoef(np.arange(len(v.gt)), v.gt)[0, 1]) < 0.2  # vertex order unrelated to the clean one
    # gt is the nearest corner of the clean triangle each vertex lies on (brute-force oracle on a subset)
    _, fid, _ = igl.point_mesh_squared_distance(v.points, V, F)
    # (a vertex lying on a shared edge may have been assigned the neighbouring triangle: skip those)
    bary = igl.barycentric_coordinates(v.points, *(np.ascontiguousarray(V[F[fid]][:, k]) for k in range(3)))
    interior = np.flatnonzero(bary.min(axis=1) > 1e-7)
    assert len(interior) > 0.5 * len(v.points)
    for i in interior:
        corners = F[fid[i]]
        assert v.gt[i] == corners[np.argmin(np.linalg.norm(V[corners] - v.points[i], axis=1))]


def test_remeshed_jitter_makes_irregular(body):
    V, F = body

    def edge_cv(var):
        G = var.faces
        e = np.concatenate([G[:, [0, 1]], G[:, [1, 2]], G[:, [2, 0]]])
        L = np.linalg.norm(var.points[e[:, 0]] - var.points[e[:, 1]], axis=1)
        return L.std() / L.mean()

    smooth = C.remeshed(V, F, np.random.default_rng(0), target_vertices=300, jitter=0.0)
    rough = C.remeshed(V, F, np.random.default_rng(0), target_vertices=300, jitter=0.4)
    assert edge_cv(rough) > edge_cv(smooth)


def test_density_profile_on_plane():
    n = 41
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    v = C.density(V, F, np.random.default_rng(0), n_points=20000, ratio=10.0, direction=(1, 0, 0))
    t = v.points[:, 0]
    first, last = (t < 0.1).sum(), (t > 0.9).sum()
    assert last / first == pytest.approx(10.0**0.9, rel=0.2)
    assert v.params["direction"] == [1.0, 0.0, 0.0]
    with pytest.raises(InputError):
        C.density(V, F, np.random.default_rng(0), ratio=0.5)


@pytest.mark.parametrize("kw", [{"method": "plane"}, {"method": "ball", "n_regions": 2}])
def test_missing_parts_fraction_and_mesh(body, kw):
    V, F = body
    for frac in (0.1, 0.3):
        v = C.missing_parts(V, F, np.random.default_rng(4), fraction=frac, **kw)
        kept_area = C._face_areas(v.points, v.faces).sum()
        removed = 1 - kept_area / C._face_areas(V, F).sum()
        assert removed == pytest.approx(frac, abs=0.02)
        assert v.params["removed_area_fraction"] == pytest.approx(removed, abs=1e-9)
        assert np.array_equal(v.points, V[v.gt]) and len(np.unique(v.gt)) == len(v.gt)
        assert len(v.points) < len(V)
        assert not np.all(np.diff(v.gt) > 0)  # shuffled: file order does not reveal the correspondence
        # the faces are the clean faces that survived, re-indexed
        clean = {tuple(sorted(f)) for f in F.tolist()}
        assert all(tuple(sorted(f)) in clean for f in v.gt[v.faces].tolist())
    ordered = C.missing_parts(V, F, np.random.default_rng(4), shuffle=False, **kw)
    assert np.all(np.diff(ordered.gt) > 0)


def test_missing_parts_plane_removes_far_side(body):
    V, F = body
    v = C.missing_parts(V, F, np.random.default_rng(0), fraction=0.2, direction=(0, 1, 0))
    assert v.points[:, 1].max() < V[:, 1].max() - 0.1  # the top is gone
    assert np.isclose(v.points[:, 1].min(), V[:, 1].min())  # the bottom stays


def test_depth_scan_front_side_only():
    m = trimesh.creation.icosphere(4)
    V, F = m.vertices, np.asarray(m.faces)
    v = C.depth_scan(V, F, np.random.default_rng(0), distance=3.0, image_size=(120, 90),
                     noise_base=0.0, noise_quadratic=0.0, quantisation=0.0)
    assert len(v.points) > 500
    assert np.all(V[v.gt, 2] > 0) and np.all(v.points[:, 2] > 0)  # camera at +Z: no back-side point
    assert _dist_to_mesh(v.points, V, F).max() < 1e-6  # noise off: exactly on the surface
    # a camera behind the shape sees the other half
    back = C.depth_scan(V, F, np.random.default_rng(0), azimuth_deg=180.0, image_size=(60, 45))
    assert np.all(V[back.gt, 2] < 0)


def test_depth_scan_self_occlusion():
    front = trimesh.creation.icosphere(3, radius=1.0)
    hidden = trimesh.creation.icosphere(3, radius=0.4)
    side = trimesh.creation.icosphere(3, radius=0.4)
    hidden.apply_translation([0, 0, -2.0])  # directly behind the big sphere, seen from +Z
    side.apply_translation([2.0, 0, -2.0])  # behind too, but off to the side: visible
    parts = [front, hidden, side]
    V = np.concatenate([p.vertices for p in parts])
    offs = np.cumsum([0] + [len(p.vertices) for p in parts])
    F = np.concatenate([p.faces + o for p, o in zip(parts, offs)])
    v = C.depth_scan(V, F, np.random.default_rng(0), distance=4.0, image_size=(160, 120), fov_y_deg=60)
    part = np.searchsorted(offs, v.gt, side="right") - 1
    assert (part == 0).sum() > 100 and (part == 2).sum() > 10
    assert (part == 1).sum() == 0  # occluded by the nearer sphere


def test_depth_scan_noise_grows_with_depth_and_keypoints():
    m = trimesh.creation.icosphere(4)
    V, F = m.vertices, np.asarray(m.faces)
    kp = np.array([[0, 0, 0.95], [0, 0, -0.95], [0, 0, 0.0], [40.0, 0, 0]])
    res = []
    for dist in (2.5, 6.0):
        v = C.depth_scan(V, F, np.random.default_rng(0), distance=dist, image_size=(200, 150), fov_y_deg=50,
                         noise_base=0.002, noise_quadratic=0.002, quantisation=0.0, keypoints=kp)
        res.append(_dist_to_mesh(v.points, V, F).mean())
        assert np.array_equal(v.keypoints, kp)
        # just under the front skin: seen; at the back or outside the view: not; centre: 1 radius deep
        assert v.keypoints_visible.tolist() == [True, False, False, False]
    assert res[1] > 2.0 * res[0]
    q = C.depth_scan(V, F, np.random.default_rng(0), image_size=(60, 45), noise_base=0.0, noise_quadratic=0.0,
                     quantisation=0.01)
    eye, fwd, _, _ = C.camera_frame(V)
    z = (q.points - eye) @ fwd / C.unit_radius(V)[1]
    disparity = 1.0 / z / 0.01
    assert np.allclose(disparity, np.round(disparity), atol=1e-6)  # depth levels on the disparity lattice
    assert 1 < len(np.unique(np.round(disparity))) <= 17  # 1/z spans about 1/3.0 .. 1/2.03


def test_determinism_and_seed_streams(body):
    V, F = body
    for name in ("remeshed", "noisy_cloud", "missing_parts", "depth_scan"):
        a = C.make_variant(name, V, F, 7, shape="s", **SMALL[name])
        b = C.make_variant(name, V, F, 7, shape="s", **SMALL[name])
        assert np.array_equal(a.points, b.points) and np.array_equal(a.gt, b.gt)
    by_int = C.noisy_cloud(V, F, 11, n_points=50)  # an int seed is accepted as well as a Generator
    assert np.array_equal(by_int.points, C.noisy_cloud(V, F, np.random.default_rng(11), n_points=50).points)
    with pytest.raises(InputError):
        C.noisy_cloud(V, F, None)
    a = C.make_variant("noisy_cloud", V, F, 7, shape="s", n_points=100)
    assert not np.array_equal(a.points, C.make_variant("noisy_cloud", V, F, 8, shape="s", n_points=100).points)
    assert not np.array_equal(a.points, C.make_variant("noisy_cloud", V, F, 7, shape="t", n_points=100).points)


def test_bad_input(body):
    V, F = body
    with pytest.raises(InputError):
        C.make_variant("nope", V, F, 0)
    with pytest.raises(InputError):
        C.make_variant("clutter", V, F, 0, fractoin=0.2)
    with pytest.raises(InputError):
        C.make_variant("clutter", V, F, 0, fraction=1.5)
    with pytest.raises(InputError):
        C.make_variant("noisy_cloud", V, None, 0)
    with pytest.raises(InputError):
        C.make_variant("noisy_cloud", V, F + len(V), 0)
    with pytest.raises(InputError):
        C.make_variant("depth_scan", V, F, 0, elevation_deg=90)  # up direction undefined
    with pytest.raises(InputError):
        C.make_variant("depth_scan", V, F, 0, image_size=(0, 10))
    with pytest.raises(InputError):
        C.make_variant("depth_scan", V, F, 0, max_incidence_deg=0.0)  # every hit is oblique
    with pytest.raises(InputError):
        C.parse_overrides(["clutter.fraction"])
    with pytest.raises(InputError):
        C.parse_overrides(["bogus.fraction=1"])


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
        entries = C.make_variants(humans_dir, tmp_path / out, 5, variants=list(over), **over)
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
    C.make_variants(humans_dir, tmp_path / "c", 6, variants=["clutter"], clutter=SMALL["clutter"])
    assert (tmp_path / "c" / "clutter" / "tr_reg_001.ply").read_bytes() != (
        tmp_path / "a" / "clutter" / "tr_reg_001.ply").read_bytes()


def test_make_variants_from_list_and_errors(tmp_path, humans_dir):
    files = [humans_dir / "meshes" / "tr_reg_000.ply"]
    entries = C.make_variants(files, tmp_path / "o", 0, variants=["noisy_cloud"], noisy_cloud={"n_points": 50})
    assert len(entries) == 1 and entries[0]["shape"] == "tr_reg_000"
    with pytest.raises(InputError):
        C.make_variants(tmp_path / "nowhere", tmp_path / "o", 0)
    with pytest.raises(InputError):
        C.make_variants(files, tmp_path / "o", 0, variants=["bogus"])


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
