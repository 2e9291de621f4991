"""Strict readers of the mesh and cloud file formats: .ply (ASCII and binary), .off, .obj, .stl, .xyz/.pts, .npy.

Each reader takes the file's bytes and returns raw arrays (``vertices`` (N, 3) float64, ``faces`` (F, 3) int64 or
None, ``normals`` (N, 3) float64 or None) in file order; :func:`ifmatch.data.io.load_shape` then validates
them. They exist because a general loader (trimesh) accepts a file cut in its face section or an ASCII PLY with
fewer rows than its header declares, and allocates whatever a header asks for. Here:

* every count in a header is checked against the bytes that follow **before** anything is allocated, so a
  huge count is a one-line error, never a ``MemoryError``;
* a file that ends before its declared data, or holds more than it declares, is refused (truncation);
* polygons are split into triangles as fans ``(0, k, k + 1)``, in file order; OBJ's 1-based and negative
  (relative) indices are resolved, and an index 0 is named as such;
* every error is an :class:`~ifmatch.errors.InputError` with a short one-line message (no bytes of the file
  beyond a short printable excerpt).
"""

from __future__ import annotations

import re
import struct
import warnings
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ifmatch.errors import InputError

__all__ = ["RawGeometry", "read_ply", "read_off", "read_obj", "read_stl", "read_text_points", "read_npy_cloud",
           "weld_exact", "npy_header", "excerpt", "reason"]

RawGeometry = dict  # {"vertices": (N, 3) float64, "faces": (F, 3) int64 | None, "normals": (N, 3) float64 | None}

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_FACE_LISTS = ("vertex_indices", "vertex_index")


def excerpt(text: Any, limit: int = 40) -> str:
    """A short printable ``repr`` of a piece of a file, for messages."""
    if isinstance(text, bytes):
        text = text.decode("ascii", errors="replace")
    s = "".join(c if c.isprintable() else "?" for c in str(text))
    return repr(s if len(s) <= limit else s[: limit - 3] + "...")


def reason(exc: BaseException, limit: int = 120) -> str:
    """The first line of an exception's message, printable and at most ``limit`` characters (for one-line errors)."""
    text = str(exc).strip().splitlines()
    msg = "".join(c if c.isprintable() else "?" for c in (text[0] if text else type(exc).__name__))
    return msg if len(msg) <= limit else msg[: limit - 3] + "..."


def _fans(rows: list[list[int]], where: str) -> np.ndarray:
    """Triangles from polygons given as index lists (fans from the first corner)."""
    tris: list[list[int]] = []
    for i, r in enumerate(rows):
        if len(r) < 3:
            raise InputError(f"{where}: face {i} has {len(r)} corners (a face needs at least 3)")
        tris.extend([r[0], r[k], r[k + 1]] for k in range(1, len(r) - 1))
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _numbers(tokens: Any, dtype: str, where: str, what: str) -> np.ndarray:
    """Text tokens (str or bytes, any nesting) as numbers of the PLY/NumPy type ``dtype``, widened to float64 / int64.

    Float types are rounded to their declared precision first (``float`` in a PLY header is 32-bit).
    """
    kind = np.dtype(dtype).kind
    try:
        a = np.asarray(tokens)
        if kind == "f":
            out = a.astype(np.float64)
            return out if np.dtype(dtype) == np.float64 else out.astype(dtype).astype(np.float64)
        return a.astype(np.int64)
    except (ValueError, OverflowError, TypeError):
        for t in np.asarray(tokens).reshape(-1).tolist():  # name the first bad token
            try:
                float(t) if kind == "f" else int(t)
            except (ValueError, OverflowError, TypeError):
                noun = "a number" if kind == "f" else "an integer"
                raise InputError(f"{where}: {what}: {excerpt(t)} is not {noun}") from None
        raise InputError(f"{where}: {what}: values out of range") from None


# ----------------------------------------------------------------------------------------------------------
# PLY
# ----------------------------------------------------------------------------------------------------------
def _ply_header(data: bytes, where: str) -> tuple[str, list[dict], int]:
    """(format, elements, offset of the body). Each element: name, count, props [(name, type, count type)]."""
    if not data.startswith(b"ply"):
        raise InputError(f"{where}: not a PLY file (it does not start with 'ply')")
    m = re.search(rb"end_header[ \t]*\r?\n", data[:65536])
    if m is None:
        raise InputError(f"{where}: PLY header has no end_header line (truncated or not a PLY file)")
    try:
        lines = data[: m.start()].decode("ascii").splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{where}: PLY header is not ASCII text") from None
    fmt, elements = None, []
    for lineno, line in enumerate(lines[1:], 2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format" and len(tok) >= 2:
            fmt = tok[1]
        elif tok[0] == "element" and len(tok) == 3 and tok[2].isdigit():
            elements.append({"name": tok[1], "count": int(tok[2]), "props": []})
        elif tok[0] == "property" and elements and len(tok) == 3 and tok[1] in _PLY_TYPES:
            elements[-1]["props"].append((tok[2], _PLY_TYPES[tok[1]], None))
        elif (tok[0] == "property" and elements and len(tok) == 5 and tok[1] == "list"
              and tok[2] in _PLY_TYPES and tok[3] in _PLY_TYPES):
            elements[-1]["props"].append((tok[4], _PLY_TYPES[tok[3]], _PLY_TYPES[tok[2]]))
        else:
            raise InputError(f"{where}: PLY header line {lineno} is not valid: {excerpt(line)}")
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise InputError(f"{where}: PLY format {fmt!r} is not ascii, binary_little_endian or binary_big_endian")
    return fmt, elements, m.end()


def _ply_check_size(elements: list[dict], available: int, binary: bool, where: str) -> None:
    """Refuse counts that the bytes after the header cannot hold (before anything is allocated)."""
    need = 0
    for e in elements:
        if binary:
            row = sum(np.dtype(t).itemsize if c is None else np.dtype(c).itemsize for _, t, c in e["props"])
        else:
            row = 2 * len(e["props"])  # at least one character and one separator per value
        need += e["count"] * row
        if need > available:
            raise InputError(f"{where}: truncated PLY: the header declares {e['count']} {e['name']} rows, "
                             f"more than the {available} bytes after the header can hold")


def _ply_binary_element(e: dict, data: bytes, off: int, order: str, where: str) -> tuple[dict, int]:
    """Read one element of a binary PLY at ``off``: (name -> array or list of index rows, new offset)."""
    n, props = e["count"], e["props"]
    lists = [j for j, p in enumerate(props) if p[2] is not None]
    parts = [(name, order + t) for name, t, _ in props]
    if lists:  # fast path: one list, every row as long as the first (triangles: 3 items)
        if len(lists) > 1 or n == 0:
            return _ply_binary_rows(e, data, off, order, where)
        j = lists[0]
        name, t, c = props[j]
        at = off + sum(np.dtype(pt).itemsize for _, pt, _ in props[:j])
        if at + np.dtype(c).itemsize > len(data):
            return _ply_binary_rows(e, data, off, order, where)
        k = int(np.frombuffer(data, dtype=order + c, count=1, offset=at)[0])
        if k < 1:
            return _ply_binary_rows(e, data, off, order, where)
        parts[j:j + 1] = [("#count", order + c), (name, order + t, (k,))]
    dt = np.dtype(parts)
    m = min(n, (len(data) - off) // dt.itemsize)
    rec = np.frombuffer(data, dtype=dt, count=m, offset=off)
    if lists and (m < n or not np.all(rec["#count"] == k)):  # variable lengths, or cut: row by row
        return _ply_binary_rows(e, data, off, order, where)
    if m < n:
        raise InputError(f"{where}: truncated PLY: the header declares {n} {e['name']} rows, the file ends after {m}")
    return {name: rec[name] for name, _, _ in props}, off + n * dt.itemsize


_STRUCT = {"i1": "b", "u1": "B", "i2": "h", "u2": "H", "i4": "i", "u4": "I", "f4": "f", "f8": "d"}


def _ply_binary_rows(e: dict, data: bytes, off: int, order: str, where: str) -> tuple[dict, int]:
    """Row-by-row reading of a binary PLY element with variable-length lists (the slow path)."""
    out: dict[str, list] = {name: [] for name, _, _ in e["props"]}
    fmts = [(name, struct.Struct(order + _STRUCT[t]), None if c is None else struct.Struct(order + _STRUCT[c]))
            for name, t, c in e["props"]]
    try:
        for i in range(e["count"]):
            for name, item, count in fmts:
                if count is None:
                    out[name].append(item.unpack_from(data, off)[0])
                    off += item.size
                    continue
                k = count.unpack_from(data, off)[0]
                off += count.size
                if k < 0 or k > 64 and off + k * item.size > len(data):
                    raise InputError(f"{where}: corrupt PLY: {e['name']} row {i} declares {k} items")
                if off + k * item.size > len(data):
                    raise InputError(f"{where}: truncated PLY: the header declares {e['count']} {e['name']} rows, "
                                     f"the file ends in row {i}")
                out[name].append(list(struct.unpack_from(f"{order}{k}{item.format[-1]}", data, off)))
                off += k * item.size
    except struct.error:
        raise InputError(f"{where}: truncated PLY: the header declares {e['count']} {e['name']} rows, "
                         f"the file ends in row {i}") from None
    return out, off


def _ply_ascii_element(e: dict, tokens: list, pos: int, where: str) -> tuple[dict, int]:
    """Read one element of an ASCII PLY from the token list at ``pos``: (name -> values, new position)."""
    n, props = e["count"], e["props"]
    k = len(props)
    lists = [j for j, p in enumerate(props) if p[2] is not None]
    per = k if not lists else None
    if lists == [k - 1] and n and pos + k - 1 < len(tokens) and tokens[pos + k - 1].isdigit():
        per = k + int(tokens[pos + k - 1])  # rows as long as the first one (checked below)
    if per is not None:
        m = min(n, (len(tokens) - pos) // per)
        rows = np.asarray(tokens[pos:pos + m * per], dtype=bytes).reshape(m, per)
        if not lists or (m == n and np.all(rows[:, k - 1] == tokens[pos + k - 1])):
            if m < n:
                raise InputError(f"{where}: truncated PLY: the header declares {n} {e['name']} rows, "
                                 f"the file holds {m}")
            out = {name: _numbers(rows[:, j], t, where, f"{e['name']} {name}") for j, (name, t, c) in
                   enumerate(props) if c is None}
            if lists:
                name, t, _ = props[k - 1]
                out[name] = _numbers(rows[:, k:], t, where, f"{e['name']} {name}")
            return out, pos + n * per
    return _ply_ascii_rows(e, tokens, pos, where)


def _ply_ascii_rows(e: dict, tokens: list, pos: int, where: str) -> tuple[dict, int]:
    """Row-by-row reading of an ASCII PLY element with variable-length lists (the slow path)."""
    n = e["count"]
    out: dict[str, list] = {name: [] for name, _, _ in e["props"]}
    for i in range(n):
        for name, t, c in e["props"]:
            if pos >= len(tokens):
                raise InputError(f"{where}: truncated PLY: the header declares {n} {e['name']} rows, "
                                 f"the file ends in row {i}")
            if c is None:
                out[name].append(_numbers([tokens[pos]], t, where, f"{e['name']} {name}")[0])
                pos += 1
                continue
            cnt = int(_numbers([tokens[pos]], "i8", where, f"{e['name']} {name} count")[0])
            if cnt < 0 or pos + 1 + cnt > len(tokens):
                raise InputError(f"{where}: truncated PLY: {e['name']} row {i} declares {cnt} items")
            out[name].append(_numbers(tokens[pos + 1:pos + 1 + cnt], t, where, f"{e['name']} {name}").tolist())
            pos += 1 + cnt
    return out, pos


def read_ply(data: bytes, where: str) -> RawGeometry:
    """Read a PLY file (ASCII, binary little- or big-endian): vertices x y z, optional nx ny nz, faces.

    Returns
    -------
    dict
        ``vertices`` (N, 3) float64 (values of the declared type, e.g. float32, widened exactly), ``faces``
        (F, 3) int64 (polygons as fans) or None when there is no face element or it is empty, ``normals``
        (N, 3) float64 or None.
    """
    fmt, elements, off = _ply_header(data, where)
    binary = fmt != "ascii"
    _ply_check_size(elements, len(data) - off, binary, where)
    values: dict[str, dict] = {}
    if binary:
        order = "<" if fmt == "binary_little_endian" else ">"
        for e in elements:
            values[e["name"]], off = _ply_binary_element(e, data, off, order, where)
        if off != len(data) and data[off:].strip(b"\r\n\t \x00"):
            raise InputError(f"{where}: PLY holds {len(data) - off} bytes after the data its header declares")
    else:
        tokens = data[off:].split()
        pos = 0
        for e in elements:
            values[e["name"]], pos = _ply_ascii_element(e, tokens, pos, where)
        if pos != len(tokens):
            raise InputError(f"{where}: PLY holds {len(tokens) - pos} values after the data its header declares")
    return _ply_geometry(values, elements, where)


def _ply_geometry(values: dict, elements: list[dict], where: str) -> RawGeometry:
    vert = values.get("vertex")
    if vert is None or not all(k in vert for k in ("x", "y", "z")):
        raise InputError(f"{where}: PLY has no vertex element with x, y, z properties")
    vertices = np.column_stack([np.asarray(vert[k], dtype=np.float64).reshape(-1) for k in "xyz"])
    normals = None
    if all(k in vert for k in ("nx", "ny", "nz")):
        normals = np.column_stack([np.asarray(vert[k], dtype=np.float64).reshape(-1) for k in ("nx", "ny", "nz")])
    faces = None
    face = values.get("face")
    if face is not None:
        key = next((k for k in _FACE_LISTS if k in face), None)
        count = next(e["count"] for e in elements if e["name"] == "face")
        if key is None and count:
            raise InputError(f"{where}: PLY face element has no vertex_indices list")
        if count:
            col = face[key]
            if isinstance(col, np.ndarray) and col.ndim == 2 and col.shape[1] == 3:
                faces = col.astype(np.int64)
            else:
                faces = _fans([list(map(int, r)) for r in col], where)
    return {"vertices": vertices, "faces": faces, "normals": normals}


# ----------------------------------------------------------------------------------------------------------
# OFF
# ----------------------------------------------------------------------------------------------------------
def _text_lines(data: bytes, where: str) -> list[str]:
    if not data.strip():
        raise InputError(f"{where}: empty file ({len(data)} bytes)")
    text = data.decode("utf-8", errors="replace")
    return [s for s in (line.split("#", 1)[0].strip() for line in text.splitlines()) if s]


def read_off(data: bytes, where: str) -> RawGeometry:
    """Read an ASCII OFF file (``OFF`` / ``COFF`` / ``NOFF`` ..., counts on the next line or the same one).

    Vertex lines may carry more columns (normals, colours): the first three are the coordinates. Face lines
    are ``k i_1 ... i_k [colour]``, 0-based.
    """
    lines = _text_lines(data, where)
    head = lines[0].split()
    if not re.fullmatch(r"[A-Z]*OFF", head[0]):
        raise InputError(f"{where}: not an OFF file (first line {excerpt(lines[0])})")
    counts, body = (head[1:], lines[1:]) if len(head) > 1 else ((lines[1].split() if len(lines) > 1 else []), lines[2:])
    if len(counts) < 2 or not all(c.isdigit() for c in counts[:3]):
        raise InputError(f"{where}: OFF counts line must hold 'vertices faces [edges]', got {excerpt(' '.join(counts))}")
    nv, nf = int(counts[0]), int(counts[1])
    if nv + nf > len(body):
        got = f"{len(body)} vertices" if len(body) < nv else f"{nv} vertices and {len(body) - nv} faces"
        raise InputError(f"{where}: truncated OFF: the header declares {nv} vertices and {nf} faces, "
                         f"the file ends after {got}")
    if nv + nf < len(body):
        raise InputError(f"{where}: OFF holds {len(body) - nv - nf} lines more than its header declares "
                         f"({nv} vertices, {nf} faces)")
    if nv == 0:
        raise InputError(f"{where}: empty geometry (the OFF header declares 0 vertices)")
    rows = [ln.split() for ln in body[:nv]]
    short = next((i for i, r in enumerate(rows) if len(r) < 3), None)
    if short is not None:
        raise InputError(f"{where}: OFF vertex {short} has fewer than 3 coordinates: {excerpt(body[short])}")
    vertices = _numbers([r[:3] for r in rows], "f8", where, "vertex coordinates").reshape(nv, 3)
    faces = None
    if nf:
        frows = [ln.split() for ln in body[nv:]]
        try:
            ks = [int(r[0]) for r in frows]
        except ValueError:
            bad = next(r for r in frows if not r[0].lstrip("-").isdigit())
            raise InputError(f"{where}: OFF face line {excerpt(' '.join(bad))} does not start with a corner count") from None
        if all(k == 3 for k in ks) and all(len(r) >= 4 for r in frows):
            faces = _numbers([r[1:4] for r in frows], "i8", where, "face indices").reshape(nf, 3)
        else:
            bad = next((i for i, (k, r) in enumerate(zip(ks, frows)) if k < 0 or len(r) < 1 + k), None)
            if bad is not None:
                raise InputError(f"{where}: OFF face {bad} declares {ks[bad]} corners but lists {len(frows[bad]) - 1}")
            faces = _fans([_numbers(r[1:1 + k], "i8", where, "face indices").tolist() for k, r in zip(ks, frows)],
                          where)
    return {"vertices": vertices, "faces": faces, "normals": None}


# ----------------------------------------------------------------------------------------------------------
# OBJ
# ----------------------------------------------------------------------------------------------------------
def read_obj(data: bytes, where: str) -> RawGeometry:
    """Read the geometry of a Wavefront OBJ: every ``v`` (in order) and every ``f`` (as fans), one mesh.

    Texture coordinates, normals, groups, objects and materials are ignored; ``f a/b/c`` uses ``a``.
    Indices are 1-based, negative ones relative to the vertices read so far; 0 is an error.
    """
    verts: list[list[str]] = []
    polys: list[list[int]] = []
    for lineno, line in enumerate(data.decode("utf-8", errors="replace").splitlines(), 1):
        tok = line.split("#", 1)[0].split()
        if not tok:
            continue
        if tok[0] == "v":
            if len(tok) < 4:
                raise InputError(f"{where}: line {lineno}: a vertex needs 3 coordinates, got {excerpt(line)}")
            verts.append(tok[1:4])
        elif tok[0] == "f":
            idx = []
            for t in tok[1:]:
                head = t.split("/", 1)[0]
                try:
                    i = int(head)
                except ValueError:
                    raise InputError(f"{where}: line {lineno}: face index {excerpt(t)} is not an integer") from None
                if i == 0:
                    raise InputError(f"{where}: line {lineno}: face index 0 (OBJ indices start at 1)")
                idx.append(i - 1 if i > 0 else len(verts) + i)
            polys.append(idx)
    if not verts:
        raise InputError(f"{where}: empty geometry (no 'v' lines)")
    vertices = _numbers(verts, "f8", where, "vertex coordinates").reshape(-1, 3)
    faces = _fans(polys, where) if polys else None
    return {"vertices": vertices, "faces": faces, "normals": None}


# ----------------------------------------------------------------------------------------------------------
# STL
# ----------------------------------------------------------------------------------------------------------
def weld_exact(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge exactly equal vertices, keeping the order of first occurrence (for STL triangle soups)."""
    _, first, inv = np.unique(vertices, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # unique rows sorted by first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return vertices[first[order]], rank[inv.reshape(-1)][faces]


_STL_RECORD = np.dtype([("normal", "<f4", (3,)), ("v", "<f4", (3, 3)), ("attr", "<u2")])


def _soup(v: np.ndarray) -> RawGeometry:
    if len(v) == 0:
        return {"vertices": v, "faces": None, "normals": None}
    vertices, faces = weld_exact(v, np.arange(len(v), dtype=np.int64).reshape(-1, 3))
    return {"vertices": vertices, "faces": faces, "normals": None}


def read_stl(data: bytes, where: str) -> RawGeometry:
    """Read a binary or ASCII STL: its triangle soup welded (exact duplicates merged, first-occurrence order)."""
    if len(data) >= 84:
        n = int(np.frombuffer(data, dtype="<u4", count=1, offset=80)[0])
        if len(data) == 84 + 50 * n:
            rec = np.frombuffer(data, dtype=_STL_RECORD, count=n, offset=84)
            return _soup(rec["v"].reshape(-1, 3).astype(np.float64))
    head = data[:512].lstrip().lower()
    if head.startswith(b"solid") and (b"facet" in data[:4096].lower() or len(data) < 4096):
        nums = re.findall(rb"vertex\s+(\S+)\s+(\S+)\s+(\S+)", data)
        if not nums:
            raise InputError(f"{where}: empty geometry (an ASCII STL without vertices)")
        n_facets = len(re.findall(rb"\bendfacet\b", data))
        if len(nums) != 3 * n_facets or not re.search(rb"\bendsolid\b", data[-1024:]):
            raise InputError(f"{where}: truncated ASCII STL: {len(nums)} vertices, {n_facets} complete facets"
                             f"{'' if re.search(rb'endsolid', data[-1024:]) else ', no endsolid line'}")
        return _soup(_numbers([list(t) for t in nums], "f8", where, "vertex coordinates").reshape(-1, 3))
    if len(data) < 84:
        raise InputError(f"{where}: not an STL file ({len(data)} bytes, no 'solid' header)")
    raise InputError(f"{where}: truncated or corrupt binary STL: the header declares {n} triangles "
                     f"({84 + 50 * n} bytes), the file has {len(data)}")


# ----------------------------------------------------------------------------------------------------------
# Text clouds (.xyz, .pts)
# ----------------------------------------------------------------------------------------------------------
def read_text_points(path: Path) -> tuple[np.ndarray, int]:
    """Read a text cloud (.xyz, .pts): whitespace (or comma) separated, header lines skipped.

    Returns (rows, ncols): rows is (N, C) float64 with C = min columns over data rows. A header of one line
    holding one integer (the point count that .pts files start with) must match the number of rows.
    """
    try:  # fast path: a plain numeric table
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # loadtxt warns on an empty file
            data = np.loadtxt(path, dtype=np.float64, comments=("#", "//"), ndmin=2)
        if data.size and data.shape[1] >= 3:
            return data, int(data.shape[1])
    except ValueError:
        pass
    rows: list[list[float]] = []
    header: list[str] = []
    started = False
    with open(path, encoding="utf-8", errors="replace") as fh:
        for lineno, line in enumerate(fh, 1):
            s = line.strip()
            if not s or s.startswith(("#", "//")):
                continue
            toks = s.replace(",", " ").split()
            vals: list[float] = []
            for t in toks:
                try:
                    vals.append(float(t))
                except ValueError:
                    break
            if len(vals) < 3:
                if started:
                    raise InputError(f"{path}: line {lineno} has fewer than 3 numeric columns: {excerpt(s)}")
                header.append(s)
                continue  # header (a title, a point count, column names)
            started = True
            rows.append(vals)
    if not rows:
        raise InputError(f"{path}: empty geometry (no line with 3 numeric columns)")
    if len(header) == 1 and header[0].isdigit() and int(header[0]) != len(rows):
        raise InputError(f"{path}: {'truncated: ' if int(header[0]) > len(rows) else ''}the header declares "
                         f"{int(header[0])} points, the file holds {len(rows)}")
    ncols = min(len(r) for r in rows)
    widths = {len(r) for r in rows}
    if len(widths) > 1:  # e.g. a PLY/OFF file named .xyz: its face rows ("3 i j k") are one column wider
        first = next(i for i, r in enumerate(rows) if len(r) != len(rows[0]))
        raise InputError(f"{path}: point rows have different numbers of columns ({len(rows[0])} in the first, "
                         f"{len(rows[first])} in row {first + 1}); is it another format?")
    return np.array([r[:ncols] for r in rows], dtype=np.float64), ncols


# ----------------------------------------------------------------------------------------------------------
# .npy (clouds, and the members of cache entries)
# ----------------------------------------------------------------------------------------------------------
def npy_header(fp: BinaryIO, size: int, where: str) -> tuple[tuple[int, ...], np.dtype]:
    """Read and check the header of a ``.npy`` stream of ``size`` bytes: its shape and dtype.

    The data that the header declares must be exactly what follows it, so a corrupt header (a huge shape)
    is refused before anything is allocated. ``fp`` is left at the start of the data.

    Raises
    ------
    InputError
        Not a .npy stream, an unreadable header, an object dtype (pickles are never loaded), or a size
        that does not match.
    """
    from numpy.lib import format as npf

    start = fp.tell()
    if fp.read(4) == b"PK\x03\x04":
        raise InputError(f"{where}: holds a .npz (zip) archive, not a .npy array")
    fp.seek(start)
    try:
        version = npf.read_magic(fp)
        reader = npf.read_array_header_1_0 if version == (1, 0) else npf.read_array_header_2_0
        shape, _fortran, dtype = reader(fp)
    except Exception as exc:  # noqa: BLE001 - numpy raises ValueError, SyntaxError, UnicodeError ...
        raise InputError(f"{where}: not a readable .npy header ({type(exc).__name__})") from None
    if dtype.hasobject:
        raise InputError(f"{where}: holds Python objects (dtype {dtype}), which are never loaded")
    n = 1
    for d in shape:
        n *= int(d)
    need = n * dtype.itemsize
    have = size - (fp.tell() - start)
    if need != have:
        raise InputError(f"{where}: {'truncated' if need > have else 'corrupt'} .npy data: the header declares "
                         f"shape {tuple(shape)} ({need} bytes), {have} bytes follow it")
    return tuple(int(d) for d in shape), dtype


def read_npy_cloud(p: Path) -> tuple[np.ndarray, np.ndarray | None]:
    """Points (N, 3) and normals (N, 3) or None of a .npy cloud; the header is checked before any allocation."""
    try:
        with open(p, "rb") as fh:
            shape, dtype = npy_header(fh, p.stat().st_size, str(p))
    except InputError as exc:
        raise InputError(f"{p}: cannot read .npy file ({str(exc).removeprefix(f'{p}: ')})") from None
    if not shape or 0 in shape:
        raise InputError(f"{p}: empty geometry (no points)")
    if len(shape) != 2 or shape[1] not in (3, 6):
        raise InputError(f"{p}: a .npy cloud must have shape (N, 3) or (N, 6), got {shape}")
    if dtype.kind not in "iuf":
        raise InputError(f"{p}: .npy cloud is not real numbers (dtype {dtype})")
    try:
        arr = np.load(p, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 - numpy raises many types on a broken file
        raise InputError(f"{p}: cannot read .npy file ({reason(exc)})") from None
    return arr[:, :3], (arr[:, 3:6] if arr.shape[1] == 6 else None)
