"""sampling.py: surface samples, near-surface / uniform samples, the preprocessed dict, cache and CLI."""

import argparse
import os
import warnings

import numpy as np
import pytest
import trimesh

from ifmatch.cli import main as cli_main
from ifmatch.data.cache import KEY_FIELD, CacheWarning, load_entry
from ifmatch.errors import CacheError, InputError
from ifmatch.data.io import load_mesh
from ifmatch.data.sampling import (
    FULL_SIZES,
    QUICK_SIZES,
    SAMPLE_KEYS,
    SIGMAS,
    add_cli,
    check_preprocessed,
    default_sizes,
    load_preprocessed,
    preprocess_cached,
    preprocess_file,
    preprocess_many,
    preprocess_mesh,
    preprocess_params,
    sample_surface,
    sample_volume,
    surface_targets,
)
from ifmatch.data.sdf import signed_distance


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=4)
    v = np.asarray(m.vertices, dtype=np.float64)
    return v / np.linalg.norm(v, axis=1, keepdims=True), np.asarray(m.faces, dtype=np.int64)


@pytest.fixture(scope="module")
def body():
    """A small non-convex closed mesh: a box with a smaller box-shaped bump (union via a capsule here)."""
    m = trimesh.creation.capsule(height=1.5, radius=0.3, count=[16, 16])
    v = np.asarray(m.vertices) * [1.0, 1.0, 0.5] + [3.0, -2.0, 1.0]  # off-centre, not unit scale
    return v, np.asarray(m.faces, dtype=np.int64)


def test_default_sizes_follow_mode(monkeypatch):
    monkeypatch.setenv("IFMATCH_MODE", "full")
    assert default_sizes() == FULL_SIZES == (20000, 400000)
    monkeypatch.setenv("IFMATCH_MODE", "quick")
    assert default_sizes() == QUICK_SIZES


def test_sample_surface_on_surface_with_true_normals(sphere):
    v, f = sphere
    p, n, fid, b = sample_surface(v, f, 5000, np.random.default_rng(0))
    assert p.shape == (5000, 3) and n.shape == (5000, 3) and fid.dtype == np.int64 and b.shape == (5000, 3)
    assert np.all(b >= 0) and np.allclose(b.sum(1), 1)
    np.testing.assert_allclose(p, np.einsum("nk,nkd->nd", b, v[f[fid]]), atol=1e-12)
    assert np.abs(signed_distance(p, v, f, method="exact")).max() < 1e-9
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)
    assert np.einsum("ij,ij->i", n, p / np.linalg.norm(p, axis=1, keepdims=True)).min() > 0.99  # outward


def test_sample_surface_area_weighted_and_uniform():
    # two triangles with areas 1 and 3
    v = np.array([[0, 0, 0], [2, 0, 0], [0, 1, 0], [10, 0, 0], [13, 0, 0], [10, 2, 0]], dtype=float)
    f = np.array([[0, 1, 2], [3, 4, 5]])
    p, n, fid, b = sample_surface(v, f, 40000, 1)
    frac = (fid == 1).mean()
    assert abs(frac - 0.75) < 4 * np.sqrt(0.75 * 0.25 / 40000)
    np.testing.assert_allclose(n, np.tile([0, 0, 1.0], (40000, 1)))
    # uniform on a triangle: each barycentric marginal has density 2(1 - b): mean 1/3, second moment 1/6
    np.testing.assert_allclose(b.mean(0), 1 / 3, atol=0.01)
    np.testing.assert_allclose((b**2).mean(0), 1 / 6, atol=0.01)
    # a zero-area face is never chosen
    f0 = np.array([[0, 1, 2], [0, 0, 1], [3, 4, 5]])
    assert not np.any(sample_surface(v, f0, 2000, 0)[2] == 1)
    with pytest.raises(InputError):
        sample_surface(v, np.array([[0, 0, 1]]), 10, 0)


def test_sample_volume_blocks_and_sigmas(sphere):
    v, f = sphere
    vs = 0.9 * v  # well inside [-1, 1]^3, as a normalised shape
    pts, sdf = sample_volume(vs, f, 20000, np.random.default_rng(0), sdf_method="exact")
    assert pts.dtype == np.float32 and sdf.dtype == np.float32 and pts.shape == (20000, 3)
    n_near = round(20000 * 47 / 50)
    uni = pts[n_near:]
    assert len(uni) == 20000 - n_near and np.abs(uni).max() <= 1.0
    # sdf matches the analytic sphere of radius 0.9 (discretisation < 1e-3 at subdivision 4 scaled)
    np.testing.assert_allclose(sdf, np.linalg.norm(pts.astype(np.float64), axis=1) - 0.9, atol=2e-3)
    # near-surface blocks: the sdf is the radial part of the offset, so its spread is each sigma
    half = n_near // 2
    assert np.std(sdf[:half]) == pytest.approx(SIGMAS[0], rel=0.08)
    assert np.std(sdf[half:n_near]) == pytest.approx(SIGMAS[1], rel=0.08)
    assert np.abs(np.mean(sdf[half:n_near])) < 0.003
    # fraction of uniform samples inside ~ volume ratio
    assert (sdf[n_near:] < 0).mean() == pytest.approx(4 / 3 * np.pi * 0.9**3 / 8, abs=0.06)


def test_sample_volume_bad_arguments(sphere):
    v, f = sphere
    with pytest.raises(InputError):
        sample_volume(v, f, 10, 0, near_fraction=1.5)
    with pytest.raises(InputError):
        sample_volume(v, f, 10, 0, sigmas=(0.1, -1))
    with pytest.raises(InputError):
        sample_volume(v, f, -1, 0)
    with pytest.raises(InputError):
        sample_volume(v, f, 10, "seed")


def test_preprocess_mesh_contract(body):
    v, f = body
    d = preprocess_mesh(v, f, n_surface=500, n_volume=3000, seed=3)
    assert tuple(d) == SAMPLE_KEYS
    assert d["vertices"].dtype == np.float32 and d["faces"].dtype == np.int64
    for k in ("surface_points", "surface_normals", "surface_barycentric", "volume_points", "volume_sdf"):
        assert d[k].dtype == np.float32, k
    assert d["surface_face_ids"].dtype == np.int64
    assert d["surface_points"].shape == (500, 3) and d["volume_points"].shape == (3000, 3)
    assert d["volume_sdf"].shape == (3000,) and d["sdf_method"] == "exact"
    # normalised into the unit sphere, largest norm 1 / 1.03; the stored transform inverts it
    r = np.linalg.norm(d["vertices"], axis=1)
    assert r.max() == pytest.approx(1 / 1.03, rel=1e-5)
    back = d["vertices"] * d["normalisation_scale"] + d["normalisation_centre"]
    np.testing.assert_allclose(back, v, atol=1e-5)
    # the samples relate exactly to the stored mesh
    np.testing.assert_allclose(surface_targets(d, d["vertices"]), d["surface_points"], atol=1e-6)
    sdf = signed_distance(d["volume_points"], d["vertices"], d["faces"], method="exact")
    np.testing.assert_allclose(sdf, d["volume_sdf"], atol=1e-6)
    # normals point outwards: stepping along them leaves the shape
    step = d["surface_points"] + 0.01 * d["surface_normals"]
    assert np.all(signed_distance(step, d["vertices"], d["faces"]) > 0)


def test_preprocess_mesh_seeds_and_quick_defaults(body):
    v, f = body
    a = preprocess_mesh(v, f, seed=1)
    assert a["surface_points"].shape[0] == QUICK_SIZES[0] and a["volume_points"].shape[0] == QUICK_SIZES[1]
    b = preprocess_mesh(v, f, seed=1)
    c = preprocess_mesh(v, f, seed=2)
    np.testing.assert_array_equal(a["volume_points"], b["volume_points"])
    assert not np.array_equal(a["volume_points"], c["volume_points"])
    # independent streams: the surface size does not change the volume samples
    e = preprocess_mesh(v, f, seed=1, n_surface=7)
    np.testing.assert_array_equal(a["volume_points"], e["volume_points"])


def test_preprocess_inside_out_and_holes(sphere):
    v, f = sphere
    d = preprocess_mesh(v, f[:, ::-1], n_surface=300, n_volume=1000)
    assert d["sdf_method"] == "exact"
    p = d["surface_points"].astype(float)
    assert np.einsum("ij,ij->i", d["surface_normals"], p).min() > 0  # normals fixed to outward
    inside = np.linalg.norm(d["volume_points"], axis=1) < 1 / 1.03 - 0.01
    assert np.all(d["volume_sdf"][inside] < 0)
    cut = f[v[f].mean(1)[:, 1] < 0.95]
    h = preprocess_mesh(v, cut, n_surface=300, n_volume=1000)
    assert h["sdf_method"] == "winding" and len(h["faces"]) == len(cut)


def test_surface_targets_on_deformed_mesh(body):
    v, f = body
    t = preprocess_mesh(v, f, n_surface=400, n_volume=100)
    np.testing.assert_array_equal(surface_targets(t, t["vertices"]), t["surface_points"])
    a = np.array([[1.0, 0.2, 0.0], [0.0, 0.7, 0.1], [0.0, 0.0, 1.3]])
    moved = t["vertices"].astype(float) @ a.T + [0.1, 0.2, 0.3]  # same topology, affine deformation
    np.testing.assert_allclose(surface_targets(t, moved), t["surface_points"] @ a.T + [0.1, 0.2, 0.3],
                               atol=1e-5)
    with pytest.raises(InputError):
        surface_targets(t, moved[:-1])
    with pytest.raises(InputError):
        surface_targets({"faces": t["faces"]}, moved)


def _write_meshes(tmp_path, body, sphere):
    d = tmp_path / "meshes"
    d.mkdir()
    trimesh.Trimesh(*body, process=False).export(d / "a.ply")
    trimesh.Trimesh(*sphere, process=False).export(d / "b.ply")
    (d / "notes.txt").write_text("not a mesh")
    return d


def test_preprocess_many_parallel_and_cached(tmp_path, body, sphere):
    src = _write_meshes(tmp_path, body, sphere)
    out = tmp_path / "pre"
    kw = dict(n_surface=200, n_volume=1000, seed=0, progress=False)
    files = preprocess_many(sorted(src.glob("*.ply")), out, workers=2, **kw)
    assert [p.name for p in files] == ["a.npz", "b.npz"]
    d = load_entry(files[0], required=SAMPLE_KEYS)
    m = load_mesh(src / "a.ply")  # the .ply stores float32 coordinates: compare with what was read
    ref = preprocess_mesh(m.vertices, m.faces, n_surface=200, n_volume=1000, seed=0)
    np.testing.assert_array_equal(d["volume_sdf"], ref["volume_sdf"])
    assert d["sdf_method"] == "exact" and KEY_FIELD in d
    # second run: valid entries are kept untouched
    mtimes = [os.stat(p).st_mtime_ns for p in files]
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        preprocess_many(sorted(src.glob("*.ply")), out, workers=2, **kw)
    assert [os.stat(p).st_mtime_ns for p in files] == mtimes
    # a truncated entry and a changed parameter are rebuilt
    raw = files[1].read_bytes()
    files[1].write_bytes(raw[: len(raw) // 3])
    with pytest.warns(CacheWarning):
        preprocess_many(sorted(src.glob("*.ply")), out, workers=1, **kw)
    assert load_entry(files[1], required=SAMPLE_KEYS)["volume_points"].shape == (1000, 3)
    with pytest.warns(CacheWarning, match="stale"):
        preprocess_many(sorted(src.glob("*.ply"))[:1], out, workers=1, **{**kw, "seed": 5})
    assert [f for f in os.listdir(out) if f.endswith(".tmp")] == []


def test_preprocess_many_bad_input(tmp_path, body):
    with pytest.raises(InputError):
        preprocess_many([], tmp_path)
    bad = tmp_path / "x" / "a.off"
    bad.parent.mkdir()
    bad.write_text("OFF\n0 0 0\n")
    with pytest.raises(InputError):
        preprocess_many([bad], tmp_path / "o", progress=False)
    d1, d2 = tmp_path / "d1", tmp_path / "d2"
    for d in (d1, d2):
        d.mkdir()
        trimesh.Trimesh(*body, process=False).export(d / "same.ply")
    with pytest.raises(InputError, match="same output"):
        preprocess_many([d1 / "same.ply", d2 / "same.ply"], tmp_path / "o", progress=False)


def test_preprocess_cached_content_addressed(tmp_path, body, monkeypatch):
    monkeypatch.setenv("IFMATCH_CACHE_DIR", str(tmp_path / "cache"))
    a = preprocess_cached(*body, n_surface=50, n_volume=200)
    files = list((tmp_path / "cache" / "preprocess").glob("*.npz"))
    assert len(files) == 1
    b = preprocess_cached(*body, n_surface=50, n_volume=200)
    np.testing.assert_array_equal(a["volume_sdf"], b["volume_sdf"])
    preprocess_cached(*body, n_surface=50, n_volume=201)
    assert len(list((tmp_path / "cache" / "preprocess").glob("*.npz"))) == 2


def _parse(argv):
    parser = argparse.ArgumentParser(prog="ifmatch")
    add_cli(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


def test_cli(tmp_path, body, sphere, capsys):
    src = _write_meshes(tmp_path, body, sphere)
    out = tmp_path / "pre"
    args = _parse(["preprocess", str(src), "--out", str(out), "--n-surface", "100", "--n-volume", "300",
                   "--workers", "1", "--quiet"])
    assert args.func(args) == 0
    assert sorted(os.listdir(out)) == ["a.npz", "b.npz"]
    args = _parse(["preprocess", str(src / "b.ply"), "--out", str(out), "--template", "--n-surface", "100",
                   "--n-volume", "300", "--sdf-method", "winding"])
    assert args.func(args) == 0
    t = load_entry(out / "template.npz", required=SAMPLE_KEYS)
    assert t["sdf_method"] == "winding" and t["surface_points"].shape == (100, 3)
    args = _parse(["preprocess", str(src), "--out", str(out), "--template"])
    with pytest.raises(InputError):
        args.func(args)
    args = _parse(["preprocess", str(tmp_path / "missing"), "--out", str(out)])
    with pytest.raises(InputError):
        args.func(args)
    with pytest.raises(SystemExit):
        _parse(["preprocess", str(src), "--out", str(out), "--sdf-method", "scan"])


def test_preprocess_many_reports_failures_after_finishing_others(tmp_path, body, sphere, monkeypatch):
    import ifmatch.data.sampling as sampling

    src = _write_meshes(tmp_path, body, sphere)
    real = sampling.preprocess_mesh

    def flaky(v, f, **kw):
        if len(v) == len(body[0]):
            raise InputError("simulated bad mesh")
        return real(v, f, **kw)

    monkeypatch.setattr(sampling, "preprocess_mesh", flaky)
    with pytest.raises(InputError, match="1 of 2 meshes failed.*a.ply.*simulated"):
        preprocess_many(sorted(src.glob("*.ply")), tmp_path / "o", workers=1, n_surface=10, n_volume=50,
                        progress=False)
    assert sorted(os.listdir(tmp_path / "o")) == ["b.npz"]


# ------------------------------------------------------------------ bad arguments, outputs that are inputs, workers
def test_seeds_and_counts_checked_before_any_allocation(body):
    with pytest.raises(InputError, match="seed must be a non-negative integer, got -1"):
        preprocess_mesh(*body, n_surface=10, n_volume=10, seed=-1)
    with pytest.raises(InputError, match="seed must be a non-negative integer"):
        preprocess_params(seed=-1)
    with pytest.raises(InputError, match=r"n_surface must be at most 20,000,000 .* got 10,000,000,000"):
        preprocess_params(n_surface=10**10)
    with pytest.raises(InputError, match="at most"):
        sample_surface(*body, 10**10, 0)  # would be a MemoryError (74.5 GiB) without the bound
    with pytest.raises(InputError, match="non-negative"):
        sample_surface(*body, 10, None)  # None (fresh entropy) is refused: be explicit


@pytest.mark.parametrize("argv, match", [
    (["--seed", "-1"], "--seed must be a non-negative integer, got -1"),
    (["--n-surface", "1e10"], "--n-surface must be at most 20,000,000"),
    (["--n-volume", "10000000000"], "--n-volume must be at most 20,000,000"),
    (["--n-surface", "2.5"], "--n-surface must be a non-negative integer, got '2.5'"),
    (["--n-surface", "abc"], "--n-surface must be a non-negative integer, got 'abc'"),
])
def test_cli_bad_numbers_are_one_line_errors(tmp_path, body, argv, match, capsys):
    src = tmp_path / "m.ply"
    trimesh.Trimesh(*body, process=False).export(src)
    rc = cli_main(["preprocess", str(src), "--out", str(tmp_path / "pre"), "--quiet", *argv])
    err = capsys.readouterr().err
    assert rc == 2 and match in err and err.count("\n") == 1, err
    assert not (tmp_path / "pre").exists()


def test_cli_scientific_counts_accepted(tmp_path, body):
    src = tmp_path / "m.ply"
    trimesh.Trimesh(*body, process=False).export(src)
    args = _parse(["preprocess", str(src), "--out", str(tmp_path / "pre"), "--n-surface", "1e2",
                   "--n-volume", "3e2", "--workers", "1", "--quiet"])
    assert args.func(args) == 0
    assert load_preprocessed(tmp_path / "pre" / "m.npz")["volume_points"].shape == (300, 3)


def test_out_equal_to_an_input_refused(tmp_path, body):
    folder = tmp_path / "meshes"
    folder.mkdir()
    src = folder / "m.ply"
    trimesh.Trimesh(*body, process=False).export(src)
    before = src.read_bytes()
    for target, out in ((folder, folder), (src, src), (folder, tmp_path / "meshes" / ".." / "meshes")):
        args = _parse(["preprocess", str(target), "--out", str(out), "--quiet"])
        with pytest.raises(InputError, match="is also an input"):
            args.func(args)
    with pytest.raises(InputError, match="is also an input"):
        preprocess_many([src], src, progress=False)
    with pytest.raises(InputError, match="is also an input"):
        preprocess_file(src, src)
    assert sorted(os.listdir(folder)) == ["m.ply"] and src.read_bytes() == before


def test_check_preprocessed_refuses_inconsistent_entries(tmp_path, body):
    good = preprocess_mesh(*body, n_surface=20, n_volume=30)
    assert check_preprocessed(dict(good)) is not None
    broken = {
        "NaN": {"volume_sdf": np.full(30, np.nan, np.float32)},
        "shape": {"surface_normals": np.zeros((19, 3), np.float32)},
        "dtype": {"faces": good["faces"].astype(np.float64)},
        "face ids": {"surface_face_ids": good["surface_face_ids"] + len(good["faces"])},
        "method": {"sdf_method": "scan"},
        "scale": {"normalisation_scale": np.array(0.0)},
        "faces": {"faces": good["faces"] + len(good["vertices"])},
    }
    for what, change in broken.items():
        with pytest.raises(CacheError, match="invalid preprocessed entry") as ei:
            check_preprocessed({**good, **change}, "e.npz")
        assert "\n" not in str(ei.value), what
    # through the cache: an entry with the right key but NaN inside is rebuilt, not trusted
    p = tmp_path / "e.npz"
    from ifmatch.data.cache import atomic_save_npz
    from ifmatch.data.sampling import _key

    params = preprocess_params(n_surface=20, n_volume=30)
    v, f = body
    atomic_save_npz(p, **{**good, "volume_sdf": np.full(30, np.nan, np.float32)},
                    cache_key=_key(np.asarray(v, float), np.asarray(f, np.int64), params))
    with pytest.warns(CacheWarning, match="NaN"):
        out = preprocess_cached(*body, path=p, n_surface=20, n_volume=30)
    assert np.isfinite(out["volume_sdf"]).all() and np.isfinite(load_preprocessed(p)["volume_sdf"]).all()


_PARENT = r"""
import sys
import trimesh
from ifmatch.data.io import save_mesh
from ifmatch.data.sampling import preprocess_many
d = sys.argv[1]
m = trimesh.creation.icosphere(4)
paths = [save_mesh(f"{d}/m{i}.ply", m.vertices * (1 + 0.1 * i), m.faces) for i in range(4)]
preprocess_many(paths, f"{d}/out", workers=2, progress=False, n_surface=100, n_volume=4_000_000)
"""


def _children(pid: int) -> list[int]:
    """Pool workers (spawned interpreters) whose parent is ``pid``, from /proc."""
    kids = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = open(f"/proc/{entry}/stat", "rb").read()
            cmd = open(f"/proc/{entry}/cmdline", "rb").read()
        except OSError:
            continue
        if int(stat.rsplit(b")", 1)[1].split()[1]) == pid and b"spawn_main" in cmd:
            kids.append(int(entry))
    return kids


def _alive(pid: int) -> bool:
    try:
        return open(f"/proc/{pid}/stat", "rb").read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except OSError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads the process table from /proc")
def test_workers_end_with_a_killed_parent(tmp_path):
    """kill -9 of the process running preprocess_many ends its pool's workers (they used to run on forever)."""
    import signal
    import subprocess
    import sys
    import time

    from _fixtures import subprocess_env

    parent = subprocess.Popen([sys.executable, "-c", _PARENT, str(tmp_path)], env=subprocess_env(),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    workers: list[int] = []
    try:
        guard = time.monotonic() + 600  # a hang guard for a loaded machine, not a timing
        while len(workers) < 2 and time.monotonic() < guard and parent.poll() is None:
            workers = _children(parent.pid)
            time.sleep(0.2)
        assert len(workers) == 2, "the pool did not start"
        time.sleep(1.0)  # let the workers reach their first job
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        guard = time.monotonic() + 120
        while any(_alive(w) for w in workers) and time.monotonic() < guard:
            time.sleep(0.2)
        assert not any(_alive(w) for w in workers), "pool workers outlived their killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        for w in workers:  # only the processes this test started
            if _alive(w):
                os.kill(w, signal.SIGKILL)
