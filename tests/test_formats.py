"""formats.py: the strict readers agree with trimesh on valid files and refuse truncated or inflated ones."""

import io
import struct
import warnings

import numpy as np
import pytest
import trimesh

from ifmatch.data import formats
from ifmatch.data.io import load_shape, save_mesh
from ifmatch.errors import InputError

READERS = {"ply": formats.read_ply, "off": formats.read_off, "obj": formats.read_obj, "stl": formats.read_stl}


@pytest.fixture(scope="module")
def mesh():
    m = trimesh.creation.icosphere(subdivisions=2)
    rng = np.random.default_rng(0)
    perm = rng.permutation(len(m.vertices))
    inv = np.argsort(perm)
    return trimesh.Trimesh(m.vertices[perm] + rng.normal(scale=1e-3, size=m.vertices.shape), inv[m.faces],
                           process=False)


def _trimesh_load(path):
    kw = {"process": False}
    if str(path).endswith(".obj"):
        kw.update(maintain_order=True, skip_materials=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return trimesh.load(str(path), **kw)


def one_line(fn, *args, match=None):
    with pytest.raises(InputError, match=match) as ei:
        fn(*args)
    assert "\n" not in str(ei.value) and len(str(ei.value)) < 400
    return str(ei.value)


# ------------------------------------------------------------------ oracle: trimesh on valid files
@pytest.mark.parametrize("kind", ["ply-ascii", "ply-binary", "ply-colours", "off", "obj", "stl", "stl-ascii",
                                  "ply-ifmatch"])
def test_same_arrays_as_trimesh(tmp_path, mesh, kind):
    m = mesh.copy()
    if kind == "ply-colours":
        m.visual.vertex_colors = (np.arange(len(m.vertices) * 4) % 255).reshape(-1, 4)
    ext = kind.split("-")[0]
    p = tmp_path / f"m.{ext}"
    if kind == "ply-ifmatch":
        save_mesh(p, m.vertices, m.faces)  # binary doubles, as the humans are written
    else:
        enc = {"ply-ascii": {"encoding": "ascii"}, "stl-ascii": {"file_type": "stl_ascii"}}.get(kind, {})
        data = m.export(file_type=enc.pop("file_type", ext), **enc)
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
    ref = _trimesh_load(p)
    ref_v, ref_f = np.asarray(ref.vertices), np.asarray(ref.faces)
    if ext == "stl":  # a triangle soup: we weld it (exact duplicates, first-occurrence order)
        ref_v, ref_f = formats.weld_exact(ref_v, ref_f)
        assert len(ref_v) == len(m.vertices)
    raw = READERS[ext](p.read_bytes(), str(p))
    np.testing.assert_array_equal(raw["vertices"], ref_v)
    np.testing.assert_array_equal(raw["faces"], ref_f)
    assert raw["vertices"].dtype == np.float64 and raw["faces"].dtype == np.int64


def test_ply_big_endian_normals_and_extra_element():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], ">f4")
    n = v[:, ::-1]
    head = ("ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
            "property float z\nproperty float nx\nproperty float ny\nproperty float nz\nelement edge 1\n"
            "property int vertex1\nproperty int vertex2\nend_header\n").encode()
    raw = formats.read_ply(head + np.hstack([v, n]).astype(">f4").tobytes() + np.array([0, 1], ">i4").tobytes(), "x")
    np.testing.assert_array_equal(raw["vertices"], v)
    np.testing.assert_array_equal(raw["normals"], n)
    assert raw["faces"] is None


def test_polygons_become_fans_and_obj_indices():
    quad_ply = (b"ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
                b"element face 2\nproperty list uchar int vertex_indices\nend_header\n"
                b"0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 2 0\n4 0 1 2 3\n3 1 4 2\n")
    np.testing.assert_array_equal(formats.read_ply(quad_ply, "q")["faces"], [[0, 1, 2], [0, 2, 3], [1, 4, 2]])
    off = b"COFF 5 1 0\n0 0 0 255 0 0 255\n1 0 0 1 2 3 4\n1 1 0 1 2 3 4\n0 1 0 1 2 3 4\n2 2 0 1 1 1 1\n5 0 1 2 3 4\n"
    np.testing.assert_array_equal(formats.read_off(off, "o")["faces"], [[0, 1, 2], [0, 2, 3], [0, 3, 4]])
    obj = b"o a\nv 0 0 0\nv 1 0 0\nvt 0 0\nv 1 1 0\nf 1/1 2/1 3/1\no b\nv 0 1 0\nf -1//1 -4//1 -2//1\n"
    raw = formats.read_obj(obj, "o")
    np.testing.assert_array_equal(raw["faces"], [[0, 1, 2], [3, 0, 2]])  # one mesh: OBJ indices are global


# ------------------------------------------------------------------ truncation, inflated counts, wrong types
def test_off_cut_in_its_face_section_refused(tmp_path, mesh):
    p = save_mesh(tmp_path / "m.off", mesh.vertices, mesh.faces)
    data = p.read_bytes()
    lines = data.splitlines(keepends=True)
    cut = b"".join(lines[: 2 + len(mesh.vertices) + 100])  # 100 of 320 faces (the old loader took them)
    msg = one_line(formats.read_off, cut, "m.off", match="truncated OFF")
    assert "ends after 162 vertices and 100 faces" in msg
    one_line(formats.read_off, b"".join(lines[:50]), "m.off", match="truncated OFF.*ends after 48 vertices")
    one_line(formats.read_off, data + b"0 0 0\n", "m.off", match="1 lines more than its header")
    one_line(formats.read_off, data[: len(data) - 7], "m.off")  # cut inside the last line


@pytest.mark.parametrize("encoding", ["ascii", "binary"])
def test_ply_with_fewer_rows_than_its_header_refused(mesh, encoding):
    data = mesh.export(file_type="ply", encoding=encoding)
    end = data.index(b"end_header\n") + len(b"end_header\n")
    if encoding == "ascii":
        lines = data[end:].splitlines(keepends=True)
        one_line(formats.read_ply, data[:end] + b"".join(lines[:100]), "m.ply",
                 match="truncated PLY: the header declares 162 vertex rows, the file holds 100")
        one_line(formats.read_ply, data[:end] + b"".join(lines[:162 + 50]), "m.ply",
                 match="truncated PLY: the header declares 320 face rows, the file ends in row 50")
    else:
        for cut in (end + 12 * 100, end + 12 * 162 + 13 * 50 + 5, len(data) - 1):
            one_line(formats.read_ply, data[:cut], "m.ply", match="truncated")
    one_line(formats.read_ply, data + b"1 2 3 4\n" if encoding == "ascii" else data + b"\x01" * 13, "m.ply",
             match="after the data its header declares")


def test_huge_counts_refused_before_allocating():
    xyz = "property float x\nproperty float y\nproperty float z\n"
    one_line(formats.read_ply, f"ply\nformat ascii 1.0\nelement vertex 100000000000\n{xyz}end_header\n0 0 0\n".encode(),
             "h", match="declares 100000000000 vertex rows")
    one_line(formats.read_ply, f"ply\nformat binary_little_endian 1.0\nelement vertex 10000000000000\n{xyz}"
             f"end_header\n".encode() + b"\0" * 36, "h", match="truncated PLY")
    one_line(formats.read_off, b"OFF\n100000000000 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n", "h", match="truncated OFF")
    stl = b"\0" * 80 + struct.pack("<I", 4_000_000_000) + b"\0" * 100
    one_line(formats.read_stl, stl, "h.stl", match="declares 4000000000 triangles")
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10**13, 3)})
    head = buf.getvalue()
    one_line(formats.npy_header, io.BytesIO(head + b"\0" * 48), len(head) + 48, "h.npy", match="truncated .npy")


def test_wrong_types_and_garbage():
    one_line(formats.read_ply, b"ply\nformat ascii 1.0\nelement vertex 1\nproperty string x\nend_header\na\n", "w",
             match="header line 4 is not valid")
    one_line(formats.read_ply, b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n"
             b"property float z\nend_header\n0 zero 0\n", "w", match="'zero' is not a number")
    one_line(formats.read_ply, b"ply\nformat ascii 2.0\n", "w", match="no end_header")
    one_line(formats.read_ply, b"\x00\xff" * 100, "w", match="not a PLY file")
    one_line(formats.read_off, b"OFF\n3 1 0\na b c\n1 0 0\n0 1 0\n3 0 1 2\n", "w", match="'a' is not a number")
    one_line(formats.read_off, b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1.5 2\n", "w", match="not an integer")
    one_line(formats.read_off, b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\nthree 0 1 2\n", "w", match="corner count")
    one_line(formats.read_off, b"ply\n", "w", match="not an OFF file")
    one_line(formats.read_obj, b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 x 3\n", "w", match="'x' is not an integer")
    one_line(formats.read_obj, b"v 0 0\n", "w", match="needs 3 coordinates")
    one_line(formats.read_stl, b"solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nendloop\n",
             "w", match="truncated ASCII STL: 2 vertices, 0 complete facets, no endsolid line")


def test_messages_of_the_issue_through_load_shape(tmp_path):
    cases = {
        "empty.off": (b"", "empty file (0 bytes)"),
        "cut.off": (b"OFF\n3 1 0\n0 0 0\n1 0 0\n", "truncated OFF"),
        "zero.obj": (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 0 1 2\n", "line 4: face index 0 (OBJ indices start at 1)"),
        "nan.ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
                    b"element face 1\nproperty list uchar int vertex_indices\nend_header\n"
                    b"0 0 0\nnan 0 0\n0 1 inf\n3 0 1 2\n", "2 vertices have NaN or infinite coordinates"),
        "complex.npy": (None, "not real numbers"),
        "strings.npy": (None, "not real numbers"),
    }
    np.save(tmp_path / "complex.npy", np.ones((3, 3), complex))
    np.save(tmp_path / "strings.npy", np.full((3, 3), "a"))
    for name, (data, match) in cases.items():
        if data is not None:
            (tmp_path / name).write_bytes(data)
        msg = one_line(load_shape, tmp_path / name)
        assert match in msg and "unpack" not in msg and "reshape" not in msg and "degenerate" not in msg, msg


def test_text_cloud_rows_of_changing_width_refused(tmp_path):
    # a PLY (or OFF) file named .xyz: its vertex rows have 3 numbers, its face rows "3 i j k" four
    p = tmp_path / "mesh.xyz"
    p.write_text("ply\nformat ascii 1.0\nelement vertex 3\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    msg = one_line(load_shape, p)
    assert "columns" in msg and "row 4" in msg
    p.write_text("x y z\n0 0 0\n1 0 0\n0 1 0\n")  # a header line and rows of one width still load
    assert load_shape(p).vertices.shape == (3, 3)
