"""Broken and edge-case input files for ``data_scripts/probe_inputs.py``, written without ifmatch.

:data:`FORMATS` writes one triangle mesh (or its vertices, for the point-cloud formats) in each format the
loaders read; :func:`loader_cases` derives, for each format, the bad and edge-case variants the probe table
covers (empty, truncated at several places, flipped bytes, NaN/inf, huge counts, wrong types, wrong
extension, faces past the vertices, a directory, an unreadable file) with the outcome each must have:
``"error"`` (one line, exit 2) or ``"error-or-valid"`` (when the damage cannot be detected, e.g. an OBJ or
XYZ file cut at a line boundary, which has no counts to check it against).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Callable

import numpy as np


def off_bytes(v: np.ndarray, f: np.ndarray) -> bytes:
    lines = ["OFF", f"{len(v)} {len(f)} 0"] + [f"{a:.6f} {b:.6f} {c:.6f}" for a, b, c in v]
    lines += [f"3 {a} {b} {c}" for a, b, c in f]
    return ("\n".join(lines) + "\n").encode()


def obj_bytes(v: np.ndarray, f: np.ndarray) -> bytes:
    lines = [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    return ("\n".join(lines) + "\n").encode()


def _ply_header(kind: str, nv: int, nf: int | None) -> bytes:
    h = [f"ply", f"format {kind} 1.0", f"element vertex {nv}", "property float x", "property float y",
         "property float z"]
    if nf is not None:
        h += [f"element face {nf}", "property list uchar int vertex_indices"]
    return ("\n".join(h + ["end_header"]) + "\n").encode()


def ply_ascii_bytes(v: np.ndarray, f: np.ndarray) -> bytes:
    body = [f"{a:.6f} {b:.6f} {c:.6f}" for a, b, c in v] + [f"3 {a} {b} {c}" for a, b, c in f]
    return _ply_header("ascii", len(v), len(f)) + ("\n".join(body) + "\n").encode()


def ply_binary_bytes(v: np.ndarray, f: np.ndarray) -> bytes:
    faces = np.zeros(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    faces["n"], faces["i"] = 3, f
    return _ply_header("binary_little_endian", len(v), len(f)) + v.astype("<f4").tobytes() + faces.tobytes()


def stl_bytes(v: np.ndarray, f: np.ndarray) -> bytes:
    rec = np.zeros(len(f), dtype=[("n", "<f4", (3,)), ("v", "<f4", (3, 3)), ("a", "<u2")])
    rec["v"] = v[f]
    return b"probe".ljust(80, b" ") + struct.pack("<I", len(f)) + rec.tobytes()


def xyz_bytes(v: np.ndarray, f=None) -> bytes:
    return ("\n".join(f"{a:.6f} {b:.6f} {c:.6f}" for a, b, c in v) + "\n").encode()


def npy_bytes(v: np.ndarray, f=None) -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.asarray(v, dtype=np.float32))
    return buf.getvalue()


@dataclass(frozen=True)
class Format:
    name: str
    suffix: str
    write: Callable[[np.ndarray, np.ndarray], bytes]
    mesh: bool  # has faces
    binary: bool


FORMATS = [
    Format("off", ".off", off_bytes, True, False),
    Format("obj", ".obj", obj_bytes, True, False),
    Format("ply-ascii", ".ply", ply_ascii_bytes, True, False),
    Format("ply-binary", ".ply", ply_binary_bytes, True, True),
    Format("stl", ".stl", stl_bytes, True, True),
    Format("xyz", ".xyz", xyz_bytes, False, False),
    Format("pts", ".pts", xyz_bytes, False, False),
    Format("npy", ".npy", npy_bytes, False, True),
]


def _huge(fmt: Format, v: np.ndarray, f: np.ndarray, good: bytes) -> tuple[str, bytes]:
    big = 10**12
    if fmt.name == "off":
        return "vertex count 10^12 in the header", good.replace(f"{len(v)} {len(f)} 0".encode(), f"{big} {len(f)} 0".encode(), 1)
    if fmt.name.startswith("ply"):
        return "element vertex 10^12", good.replace(f"element vertex {len(v)}".encode(), f"element vertex {big}".encode(), 1)
    if fmt.name == "stl":
        return "triangle count 2^32-1", good[:80] + struct.pack("<I", 2**32 - 1) + good[84:]
    if fmt.name == "npy":
        old = f"({len(v)}, 3)".encode()
        new = f"({big}, 3)".encode()
        hdr_end = good.index(b"\n") + 1
        hdr = good[:hdr_end].replace(old, new).replace(b" " * (len(new) - len(old)) + b"\n", b"\n")
        return "shape (10^12, 3) in the header", hdr + good[hdr_end:]
    if fmt.name == "obj":
        return "face index 10^12", good.replace(b"\nf 1 ", f"\nf {big} ".encode(), 1) if b"\nf 1 " in good else \
            good + f"f {big} 1 2\n".encode()
    return "coordinate 1e999 (overflows to inf)", b"1e999 0 0\n" + good


def _wrong_type(fmt: Format, v: np.ndarray, f: np.ndarray, good: bytes) -> tuple[str, bytes]:
    if fmt.name == "ply-binary":
        return "property type 'string'", good.replace(b"property float x", b"property string x", 1)
    if fmt.name == "stl":
        return "ASCII 'solid' header with words for numbers", b"solid x\nfacet normal a b c\nouter loop\nvertex a b c\n"
    if fmt.name == "npy":
        return "array of strings", npy_str()
    text = good.decode()
    tenth = f"{v[10, 0]:.6f} {v[10, 1]:.6f}"  # row 11: not the first row, which a text cloud may take as a header
    return "'abc' for a coordinate (vertex 10)", text.replace(tenth, f"abc {v[10, 1]:.6f}", 1).encode()


def npy_str() -> bytes:
    import io

    buf = io.BytesIO()
    np.save(buf, np.array([["a", "b", "c"]] * 10))
    return buf.getvalue()


def _cut(data: bytes, at: float) -> bytes:
    return data[: int(len(data) * at)]


def _flip(data: bytes, rng: np.random.Generator, start: int) -> tuple[int, bytes]:
    i = int(rng.integers(start, len(data)))
    b = bytearray(data)
    b[i] ^= 0xFF
    return i, bytes(b)


def _header_len(fmt: Format, good: bytes) -> int:
    if fmt.name.startswith("ply"):
        return good.index(b"end_header\n") + len(b"end_header\n")
    if fmt.name == "off":
        return good.index(b"\n", 4) + 1
    if fmt.name == "stl":
        return 84
    if fmt.name == "npy":
        return good.index(b"\n") + 1
    return 0


def loader_cases(fmt: Format, v: np.ndarray, f: np.ndarray, rng: np.random.Generator, other: bytes
                 ) -> list[tuple[str, str, bytes | str]]:
    """``(what, expectation, content)`` for one format; content ``"<dir>"`` / ``"<unreadable>"`` are made
    by the caller (a directory with the file's name; a good file the probing user may not read)."""
    good = fmt.write(v, f)
    h = _header_len(fmt, good)
    body = len(good) - h
    undetectable = "error" if (fmt.mesh and fmt.name != "obj") or fmt.binary else "error-or-valid"
    cases: list[tuple[str, str, bytes | str]] = [
        ("empty file (0 bytes)", "error", b""),
        (f"cut inside the header/first record (byte {max(h // 2, 5)})", "error", good[: max(h // 2, 5)]),
        ("cut at 40% of the body (vertex section)",
         "error" if (fmt.mesh and fmt.name != "obj") or fmt.binary else "error-or-valid",
         good[: h + int(body * 0.4)]),
        ("cut at 85% of the body (face section / last rows)",
         "error-or-valid" if fmt.name == "obj" else undetectable, good[: h + int(body * 0.85)]),
        ("last byte dropped", "error" if fmt.binary else "error-or-valid", good[:-1]),
    ]
    for k in range(2):
        i, data = _flip(good, rng, h)
        cases.append((f"byte {i} flipped (0xFF xor)", "error-or-valid", data))
    vn = v.copy()
    vn[3, 1] = np.nan
    cases.append(("NaN coordinate (vertex 3)", "error", fmt.write(vn, f)))
    vi = v.copy()
    vi[5, 2] = np.inf
    cases.append(("inf coordinate (vertex 5)", "error", fmt.write(vi, f)))
    what, data = _huge(fmt, v, f, good)
    cases.append((what, "error", data))
    what, data = _wrong_type(fmt, v, f, good)
    cases.append((what, "error", data))
    cases.append(("another format's bytes under this suffix", "error", other))
    if fmt.name == "stl":  # a triangle soup has no indices: a header that declares no triangles instead
        cases.append(("triangle count 0 (no geometry)", "error", good[:80] + struct.pack("<I", 0)))
    elif fmt.mesh:
        fb = f.copy()
        fb[7, 1] = len(v) + 5
        cases.append((f"face index {len(v) + 5} past the {len(v)} vertices", "error", fmt.write(v, fb)))
    else:
        cases.append(("two columns per point", "error",
                      npy_bytes(v[:, :2]) if fmt.name == "npy" else
                      "\n".join(f"{a:.4f} {b:.4f}" for a, b in v[:, :2]).encode()))
    cases.append(("a directory with this name", "error", "<dir>"))
    cases.append(("a good file the user may not read (mode 000, run as nobody)", "error", "<unreadable>"))
    return cases
