"""Tests for ifmatch.data.io: round trips, vertex order, validation errors, normalisation, canonical frame."""

import json
import re
import os

import numpy as np
import pytest
import trimesh

from ifmatch.errors import InputError
from ifmatch.data.io import (
    Normalisation,
    Shape,
    anny_to_canonical,
    canonical_to_anny,
    load_map,
    load_mesh,
    load_points,
    load_shape,
    normalise,
    save_cloud,
    save_map,
    save_mesh,
    validate_geometry,
)


@pytest.fixture
def shuffled_sphere():
    """An icosphere whose vertices are randomly permuted (so any reordering on load would show)."""
    m = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(m.vertices))
    inv = np.argsort(perm)
    v = m.vertices[perm] * np.array([1.0, 2.0, 0.5]) + rng.normal(scale=1e-3, size=(len(perm), 3))
    return v, inv[m.faces]


def one_line_error(fn, *args, match=None, **kwargs):
    with pytest.raises(InputError, match=match) as ei:
        fn(*args, **kwargs)
    msg = str(ei.value)
    assert msg and "\n" not in msg
    return msg


# ------------------------------------------------------------------ round trips
@pytest.mark.parametrize("ext", ["ply", "off", "obj"])
def test_mesh_round_trip_exact_and_order_kept(tmp_path, shuffled_sphere, ext):
    v, f = shuffled_sphere
    p = save_mesh(tmp_path / f"m.{ext}", v, f)
    s = load_mesh(p)
    assert s.is_mesh and not s.is_cloud
    assert s.vertices.dtype == np.float64 and s.faces.dtype == np.int64
    np.testing.assert_array_equal(s.vertices, v)  # exact: same values, same order
    np.testing.assert_array_equal(s.faces, f)
    assert s.flags["watertight"] is True and s.flags["winding_consistent"] is True
    assert s.flags["removed_faces"] == 0 and s.name == "m"


@pytest.mark.parametrize("ext", ["ply", "off", "obj"])
def test_order_kept_when_written_by_trimesh(tmp_path, shuffled_sphere, ext):
    v, f = shuffled_sphere
    p = tmp_path / f"t.{ext}"
    trimesh.Trimesh(v, f, process=False).export(p)
    s = load_shape(p)
    np.testing.assert_allclose(s.vertices, v, atol=1e-6)  # trimesh's ply is float32, obj 8 digits
    np.testing.assert_array_equal(s.faces, f)


def test_obj_with_uv_and_unreferenced_vertex_keeps_order(tmp_path):
    p = tmp_path / "uv.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 5 5\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\nvn 0 0 1\n"
                 "f 1/1/1 2/2/1 3/3/1\nf 1/2/1 3/1/1 5/3/1\n")
    s = load_mesh(p)
    np.testing.assert_array_equal(s.vertices, [[0, 0, 0], [1, 0, 0], [0, 1, 0], [5, 5, 5], [0, 0, 1]])
    np.testing.assert_array_equal(s.faces, [[0, 1, 2], [0, 2, 4]])
    assert s.flags["watertight"] is False


def test_stl_is_welded(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=1)
    p = save_mesh(tmp_path / "m.stl", m.vertices, m.faces)
    s = load_mesh(p)
    assert s.vertices.shape == m.vertices.shape and len(s.faces) == len(m.faces)
    assert s.flags["watertight"]
    # same surface: each welded vertex is one of the original ones (float32 precision)
    d = np.linalg.norm(s.vertices[:, None] - m.vertices[None], axis=2).min(1)
    assert d.max() < 1e-6


@pytest.mark.parametrize("ext", ["ply", "xyz", "npy"])
@pytest.mark.parametrize("with_normals", [False, True])
def test_cloud_round_trip(tmp_path, shuffled_sphere, ext, with_normals):
    v, _ = shuffled_sphere
    n = v / np.linalg.norm(v, axis=1, keepdims=True) if with_normals else None
    p = save_cloud(tmp_path / f"c.{ext}", v, n)
    s = load_shape(p)
    assert s.is_cloud and s.faces is None
    np.testing.assert_array_equal(s.vertices, v)
    if with_normals:
        np.testing.assert_array_equal(s.normals, n)
    else:
        assert s.normals is None
    one_line_error(load_mesh, p, match="mesh is required")


def test_pts_header_and_extra_columns(tmp_path):
    p = tmp_path / "scan.pts"
    p.write_text("3\n1.0 2.0 3.0 100 255 0 0\n4 5 6 90 1 2 3\n\n-7e-1 8 9 80 4 5 6\n")
    s = load_points(p)
    np.testing.assert_array_equal(s.vertices, [[1, 2, 3], [4, 5, 6], [-0.7, 8, 9]])
    assert s.normals is None  # extra .pts columns are ignored
    p2 = tmp_path / "named.xyz"
    p2.write_text("# a comment\nx y z\n0,0,0\n1,1,1\n")
    np.testing.assert_array_equal(load_shape(p2).vertices, [[0, 0, 0], [1, 1, 1]])


def test_load_points_from_mesh_drops_faces(tmp_path, shuffled_sphere):
    v, f = shuffled_sphere
    s = load_points(save_mesh(tmp_path / "m.off", v, f))
    assert s.is_cloud and s.flags["from_mesh"] is True
    np.testing.assert_array_equal(s.vertices, v)


def test_ply_with_empty_face_element_is_cloud(tmp_path):
    p = tmp_path / "c.ply"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                 "element face 0\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    s = load_shape(p)
    assert s.is_cloud and len(s.vertices) == 3


# ------------------------------------------------------------------ validation
def test_missing_file_and_unknown_format(tmp_path):
    one_line_error(load_shape, tmp_path / "nope.ply", match="no such file")
    (tmp_path / "a.gltfx").write_text("x")
    one_line_error(load_shape, tmp_path / "a.gltfx", match="unknown format")
    one_line_error(load_shape, tmp_path, match="not a file")


def test_unreadable_files(tmp_path):
    p = tmp_path / "bad.ply"
    p.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 1000\nproperty double x\n\x00garbage")
    one_line_error(load_shape, p, match="bad.ply")
    q = tmp_path / "bad.npy"
    q.write_bytes(b"not numpy")
    one_line_error(load_shape, q, match="cannot read .npy")
    r = tmp_path / "bad.off"
    r.write_text("this is not an off file\n")
    one_line_error(load_shape, r, match="bad.off")


def test_empty_geometry(tmp_path):
    (tmp_path / "e.xyz").write_text("")
    one_line_error(load_shape, tmp_path / "e.xyz", match="empty geometry")
    np.save(tmp_path / "e.npy", np.zeros((0, 3)))
    one_line_error(load_shape, tmp_path / "e.npy", match="empty geometry")
    (tmp_path / "e.off").write_text("OFF\n0 0 0\n")
    one_line_error(load_shape, tmp_path / "e.off", match="empty")
    np.save(tmp_path / "w.npy", np.zeros((4, 2)))
    one_line_error(load_shape, tmp_path / "w.npy", match=r"\(N, 3\)")


def test_non_finite_coordinates(tmp_path):
    (tmp_path / "n.off").write_text("OFF\n3 1 0\n0 0 0\nnan 1 0\n0 1 0\n3 0 1 2\n")
    one_line_error(load_shape, tmp_path / "n.off", match="NaN or infinite")
    (tmp_path / "i.xyz").write_text("0 0 0\ninf 1 1\n")
    one_line_error(load_shape, tmp_path / "i.xyz", match="NaN or infinite")
    np.save(tmp_path / "n.npy", np.array([[0, 0, np.nan]]))
    one_line_error(load_shape, tmp_path / "n.npy", match="NaN or infinite")
    one_line_error(save_mesh, tmp_path / "x.ply", np.array([[np.inf, 0, 0]] * 3), [[0, 1, 2]])


def test_faces_past_vertices(tmp_path):
    (tmp_path / "f.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 9\n")
    msg = None
    try:
        load_shape(tmp_path / "f.obj")
    except InputError as exc:
        msg = str(exc)
    assert msg is not None and "\n" not in msg
    # validate_geometry directly: out of range and negative
    one_line_error(validate_geometry, np.eye(3), [[0, 1, 3]], match="outside")
    one_line_error(validate_geometry, np.eye(3), [[0, 1, -1]], match="outside")
    one_line_error(validate_geometry, np.eye(3), [[0, 1.5, 2]], match="integers")
    one_line_error(save_mesh, tmp_path / "x.off", np.eye(3), [[0, 1, 3]], match="outside")


def test_off_face_past_vertices(tmp_path):
    (tmp_path / "f.off").write_text("OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n3 0 1 7\n")
    one_line_error(load_shape, tmp_path / "f.off")


def test_degenerate_and_duplicate_faces_removed_with_warning(tmp_path, shuffled_sphere):
    v, f = shuffled_sphere
    n = len(v)
    # extra vertex collinear with vertices 0 and 1 -> a zero-area face; the vertex itself must be kept
    v2 = np.vstack([v, 0.5 * (v[0] + v[1])])
    bad = np.array([[0, 0, 1], [0, 1, n], f[3][::-1], f[5]])
    f2 = np.vstack([f[:10], bad, f[10:]])
    p = save_mesh(tmp_path / "d.ply", v2, f2)
    with pytest.warns(UserWarning, match="removed 2 degenerate and 2 duplicate"):
        s = load_mesh(p)
    np.testing.assert_array_equal(s.vertices, v2)  # nothing merged, nothing reordered
    np.testing.assert_array_equal(s.faces, f)  # the originals, first occurrences kept, in order
    assert s.flags["removed_faces"] == 4
    assert s.flags["watertight"] is True


def test_all_faces_degenerate_is_error():
    with pytest.warns(UserWarning):
        one_line_error(validate_geometry, np.eye(3), [[0, 0, 1], [1, 1, 2]], match="no valid face")


def test_open_mesh_is_flagged_not_rejected(tmp_path, shuffled_sphere):
    v, f = shuffled_sphere
    s = load_mesh(save_mesh(tmp_path / "open.off", v, f[:-3]))
    assert s.flags["watertight"] is False
    assert len(s.faces) == len(f) - 3 and len(s.vertices) == len(v)


def test_inconsistent_winding_flagged(tmp_path, shuffled_sphere):
    v, f = shuffled_sphere
    f = f.copy()
    f[0] = f[0][::-1]
    s = load_mesh(save_mesh(tmp_path / "w.ply", v, f))
    assert s.flags["watertight"] is True and s.flags["winding_consistent"] is False


def test_save_rejects_bad_suffix(tmp_path):
    one_line_error(save_mesh, tmp_path / "m.xyz", np.eye(3), [[0, 1, 2]], match="cannot save a mesh")
    one_line_error(save_cloud, tmp_path / "c.obj", np.eye(3), match="cannot save a cloud")
    one_line_error(save_cloud, tmp_path / "c.ply", np.eye(3), np.ones((2, 3)), match="normals shape")


def test_shape_dataclass_checks():
    s = Shape(vertices=[[0, 0, 0]], name="p")
    assert s.is_cloud and s.vertices.dtype == np.float64 and s.flags == {}
    with pytest.raises(InputError):
        Shape(vertices=np.zeros((3, 2)))
    with pytest.raises(InputError):
        Shape(vertices=np.zeros((3, 3)), faces=np.zeros((1, 4), int))


# ------------------------------------------------------------------ atomic writes
def test_writes_are_atomic_and_leave_no_temp(tmp_path, monkeypatch):
    p = save_map(tmp_path / "sub" / "m.txt", np.array([1, 2]))
    assert p.read_text() == "1\n2\n"
    calls = []
    real = os.replace

    def spy(src, dst):
        calls.append((os.path.dirname(src), os.path.dirname(dst)))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    save_mesh(tmp_path / "a.off", np.eye(3), [[0, 1, 2]])
    assert calls and calls[0][0] == calls[0][1]  # temp file in the destination folder

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError):
        save_map(p, np.array([7]))
    assert p.read_text() == "1\n2\n"  # the old file is intact
    assert sorted(x.name for x in p.parent.iterdir()) == ["m.txt"]  # the temp file was removed


# ------------------------------------------------------------------ maps
def test_map_round_trip_and_validation(tmp_path):
    m = np.array([0, 5, -1, 3, 3])
    p = save_map(tmp_path / "m.txt", m)
    out = load_map(p)
    assert out.dtype == np.int64
    np.testing.assert_array_equal(out, m)
    np.testing.assert_array_equal(load_map(p, n_source=5, n_target=6), m)
    one_line_error(load_map, p, n_target=5, match="out of range")
    one_line_error(load_map, p, n_source=4, match="expected 4")
    one_line_error(load_map, tmp_path / "none.txt", match="no such map")
    (tmp_path / "f.txt").write_text("1\n2.5\n")
    one_line_error(load_map, tmp_path / "f.txt", match="line 2")
    (tmp_path / "n.txt").write_text("1\n-2\n")
    one_line_error(load_map, tmp_path / "n.txt", match=">= -1")
    (tmp_path / "e.txt").write_text("\n")
    one_line_error(load_map, tmp_path / "e.txt", match="empty")
    one_line_error(save_map, tmp_path / "x.txt", np.array([0, -3]), match=">= -1")
    one_line_error(save_map, tmp_path / "x.txt", np.array([0.5]), match="integers")
    one_line_error(save_map, tmp_path / "x.txt", np.zeros((2, 2), int), match="1-D")


# ------------------------------------------------------------------ normalisation
def test_normalise_matches_definition_and_inverts():
    rng = np.random.default_rng(1)
    v = rng.normal(size=(200, 3)) * [3.0, 1.0, 0.2] + [10.0, -4.0, 2.0]
    vn, t = normalise(v)
    centre = (v.min(0) + v.max(0)) / 2
    np.testing.assert_allclose(t.centre, centre)
    np.testing.assert_allclose(t.scale, np.linalg.norm(v - centre, axis=1).max() * 1.03)
    np.testing.assert_allclose(vn, (v - centre) / t.scale)
    np.testing.assert_allclose(np.linalg.norm(vn, axis=1).max(), 1 / 1.03)
    np.testing.assert_allclose((vn.min(0) + vn.max(0)) / 2, 0, atol=1e-12)
    np.testing.assert_allclose(t.invert(vn), v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t.invert(t.apply(v[:3, None])), v[:3, None])  # (..., 3) works


def test_normalisation_dict_round_trip_and_errors():
    t = Normalisation(centre=[1.0, 2.0, 3.0], scale=2.5)
    d = json.loads(json.dumps(t.to_dict()))
    assert Normalisation.from_dict(d) == t
    with pytest.raises(InputError):
        Normalisation.from_dict({"centre": [0, 0, 0]})
    with pytest.raises(InputError):
        Normalisation.from_dict({"centre": [0, 0, 0], "scale": 1, "extra": 2})
    with pytest.raises(InputError):
        Normalisation(centre=[0, 0], scale=1.0)
    with pytest.raises(InputError):
        Normalisation(centre=[0, 0, 0], scale=0.0)
    one_line_error(normalise, np.ones((4, 3)), match="coincide")


def test_normalisation_on_torch():
    torch = pytest.importorskip("torch")
    t = Normalisation(centre=[1.0, 2.0, 3.0], scale=2.0)
    x = torch.tensor([[3.0, 2.0, 1.0]], requires_grad=True)
    y = t.apply(x)
    assert isinstance(y, torch.Tensor) and y.dtype == torch.float32
    torch.testing.assert_close(y, torch.tensor([[1.0, 0.0, -1.0]]))
    torch.testing.assert_close(t.invert(y), x)


# ------------------------------------------------------------------ canonical frame
def test_anny_to_canonical():
    x = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
    y = anny_to_canonical(x)
    np.testing.assert_array_equal(y[0], [1.0, 3.0, -2.0])
    np.testing.assert_array_equal(y[1], [0.0, 1.0, 0.0])  # anny up (+Z) -> canonical up (+Y)
    np.testing.assert_array_equal(y[2], [0.0, 0.0, 1.0])  # anny front (-Y) -> canonical front (+Z)
    np.testing.assert_array_equal(canonical_to_anny(y), x)
    assert anny_to_canonical(x.astype(np.float32)).dtype == np.float32
    with pytest.raises(InputError):
        anny_to_canonical(np.zeros((2, 2)))


def test_anny_to_canonical_is_a_rotation_and_works_on_torch():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(2)
    x = rng.normal(size=(10, 4, 3))
    y = anny_to_canonical(x)
    assert y.shape == x.shape
    np.testing.assert_allclose(np.linalg.norm(y, axis=-1), np.linalg.norm(x, axis=-1))
    # orientation preserved: the triple product of three points keeps its sign
    a, b, c = x[0, :3]
    a2, b2, c2 = y[0, :3]
    np.testing.assert_allclose(np.dot(a, np.cross(b, c)), np.dot(a2, np.cross(b2, c2)))
    xt = torch.as_tensor(x)
    torch.testing.assert_close(anny_to_canonical(xt), torch.as_tensor(y))
    torch.testing.assert_close(canonical_to_anny(anny_to_canonical(xt)), xt)


# ------------------------------------------------------------------ truncated files, one validator, outputs
def test_truncated_off_and_ascii_ply_refused(tmp_path, shuffled_sphere):
    v, f = shuffled_sphere
    p = save_mesh(tmp_path / "m.off", v, f)
    lines = p.read_bytes().splitlines(keepends=True)
    p.write_bytes(b"".join(lines[: 2 + len(v) + len(f) // 2]))  # cut in the face section
    one_line_error(load_shape, p, match="truncated OFF")
    q = tmp_path / "a.ply"
    data = trimesh.Trimesh(v, f, process=False).export(file_type="ply", encoding="ascii")
    end = data.index(b"end_header\n") + len(b"end_header\n")
    q.write_bytes(data[:end] + b"".join(data[end:].splitlines(keepends=True)[: len(v) // 2]))
    one_line_error(load_shape, q, match=f"declares {len(v)} vertex rows, the file holds {len(v) // 2}")


def test_check_mesh_is_the_one_validator():
    from ifmatch.data import corrupt, io, sdf
    from ifmatch.eval import geodesics

    assert sdf.check_mesh is io.check_mesh and geodesics.check_mesh is io.check_mesh
    assert not hasattr(corrupt, "_check_mesh") and not hasattr(geodesics, "_check_mesh")
    v, f = io.check_mesh(np.eye(3).tolist(), [[0, 1, 2.0]], "m")
    assert v.dtype == np.float64 and f.dtype == np.int64 and v.flags.c_contiguous
    for verts, faces, match in [(np.eye(3), None, "m: needs a triangle mesh"),
                                (np.eye(3), [[0, 1, 3]], "m: 1 faces index outside the 3 vertices"),
                                (np.eye(3), [[0, 1.5, 2]], "m: face indices are not integers"),
                                (np.eye(3), np.zeros((0, 3), int), "F >= 1"),
                                (np.zeros((0, 3)), [[0, 1, 2]], "m: empty geometry"),
                                (np.eye(3) * np.nan, [[0, 1, 2]], "m: 3 vertices have NaN"),
                                (np.full((3, 3), "a"), [[0, 1, 2]], "m: vertices are not real numbers"),
                                (np.ones((3, 3), bool), [[0, 1, 2]], "not real numbers"),
                                ([[0, 0], [1, 1, 1]], [[0, 1, 2]], "m: vertices are not an (N, 3) array")]:
        one_line_error(io.check_mesh, verts, faces, "m", match=re.escape(match))


def test_check_out_not_input(tmp_path):
    from ifmatch.data.io import check_out_not_input

    a = tmp_path / "a.ply"
    a.write_bytes(b"x")
    (tmp_path / "link.ply").symlink_to(a)
    assert check_out_not_input(tmp_path / "map.txt", a, None) == tmp_path / "map.txt"
    for out in (a, tmp_path / "link.ply", tmp_path / "sub" / ".." / "a.ply", tmp_path):
        (tmp_path / "sub").mkdir(exist_ok=True)
        one_line_error(check_out_not_input, out, tmp_path / "other.ply", a, tmp_path, match="is also an input")
    assert "--map-out" in one_line_error(check_out_not_input, a, a, option="--map-out")


def test_map_with_huge_entry_is_one_line_error(tmp_path):
    (tmp_path / "m.txt").write_text("0\n" + "9" * 30 + "\n")
    one_line_error(load_map, tmp_path / "m.txt", match="line 2")


def test_unreadable_file_is_one_input_error(tmp_path, shuffled_sphere, monkeypatch):
    v, f = shuffled_sphere
    p = save_mesh(tmp_path / "m.off", v, f)

    def denied(*a, **k):  # what reading a mode-000 file does for a user who is not root
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(type(p), "read_bytes", denied)
    one_line_error(load_shape, p, match="cannot read the file")
