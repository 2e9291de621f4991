"""A generator of broken files, for fuzzing any reader: ``broken_variants(good_bytes, rng)``.

Every variant is derived from the bytes of one valid file (or is a canned file of another format), so the
same generator serves every reader: meshes, clouds, maps, cache entries, checkpoints. A reader passes when
each variant ends in its one-line error or in a valid result (``tests/test_fuzz.py``).
"""

from __future__ import annotations

import io
import re
import struct

import numpy as np

__all__ = ["broken_variants", "is_text", "OTHER_FORMATS"]

_NUMBER = re.compile(rb"(?<![\w.])-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.])")
_DIGITS = re.compile(rb"\d+")


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def _npz_bytes(**arrays: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


OTHER_FORMATS: dict[str, bytes] = {
    "off": b"OFF\n3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n",
    "ply": (b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
            b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"),
    "obj": b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "stl": b"\0" * 80 + struct.pack("<I", 1) + np.zeros(12, "<f4").tobytes() + b"\0\0",
    "xyz": b"0 0 0\n1 0 0\n0 1 0\n",
    "map": b"0\n1\n-1\n",
    "npy": _npy_bytes(np.eye(3)),
    "npz": _npz_bytes(a=np.eye(3)),
    "json": b'{"vertices": [[0, 0, 0]]}',
    "pickle": b"\x80\x04\x95\x05\x00\x00\x00\x00\x00\x00\x00K\x01.",
}
"""Small valid files of other formats: a reader must refuse them, or read them as valid input."""


def is_text(data: bytes) -> bool:
    head = data[:2048]
    return bool(head) and all(b in b"\t\n\r" or 32 <= b < 127 for b in head)


def _replace(data: bytes, span: tuple[int, int], new: bytes) -> bytes:
    return data[: span[0]] + new + data[span[1]:]


def _cuts(data: bytes, rng: np.random.Generator, n: int) -> list[tuple[str, bytes]]:
    """Truncations: the first bytes, inside the header, at random offsets, one byte short; text files also
    cut after a line (``truncated-lines@k``: whole lines missing, which a format with counts must notice)."""
    size = len(data)
    offsets = {1, 2, 7, 16, 64, size // 4, size // 2, size - 1, size - 2}
    offsets.update(int(i) for i in rng.integers(1, max(size - 1, 2), size=max(n - len(offsets), 0)))
    out = [(f"truncated@{k}", data[:k]) for k in sorted(o for o in offsets if 0 < o < size)]
    newlines = [m.end() for m in re.finditer(rb"\n", data[: size - 1])]  # whole lines removed, at least one
    if newlines and is_text(data):
        picks = rng.choice(newlines, size=min(4, len(newlines)), replace=False)
        out += [(f"truncated-lines@{int(k)}", data[: int(k)]) for k in sorted(picks)]
    return out


def _flips(data: bytes, rng: np.random.Generator, n: int) -> list[tuple[str, bytes]]:
    """Single-bit flips anywhere, in the first 128 bytes (headers), and a burst of 16 random bytes."""
    out = []
    size = len(data)
    for j, pos in enumerate(list(rng.integers(0, size, size=n)) + list(rng.integers(0, min(size, 128), size=n // 2))):
        b = bytearray(data)
        b[int(pos)] ^= 1 << int(rng.integers(8))
        out.append((f"flipped@{int(pos)}#{j}", bytes(b)))
    pos = int(rng.integers(0, max(size - 16, 1)))
    out.append((f"burst@{pos}", data[:pos] + rng.bytes(16) + data[pos + 16:]))
    return out


def _values(data: bytes, rng: np.random.Generator) -> list[tuple[str, bytes]]:
    """NaN / inf / a word / a fraction / a huge number in place of values, and huge counts in headers."""
    out = []
    if is_text(data):
        numbers = list(_NUMBER.finditer(data))
        if numbers:
            picks = [numbers[int(i)] for i in rng.integers(0, len(numbers), size=4)]
            for label, new in (("nan", b"nan"), ("inf", b"-inf"), ("word", b"abc"), ("fraction", b"2.5"),
                               ("huge-value", b"1e400"), ("negative", b"-7")):
                m = picks[len(out) % len(picks)]
                out.append((f"{label}@{m.start()}", _replace(data, m.span(), new)))
    else:
        for label, pattern in (("nan64", struct.pack("<d", np.nan)), ("nan32", struct.pack("<f", np.nan)),
                               ("inf32", struct.pack("<f", np.inf))):
            pos = int(rng.integers(len(data) // 4, max(len(data) - len(pattern), len(data) // 4 + 1)))
            pos -= pos % len(pattern)
            out.append((f"{label}@{pos}", data[:pos] + pattern + data[pos + len(pattern):]))
        pos = int(rng.integers(0, max(min(len(data), 100) - 4, 1)))
        out.append((f"huge-int32@{pos}", data[:pos] + b"\xf0\xff\xff\x7f" + data[pos + 4:]))
    for j, m in enumerate(list(_DIGITS.finditer(data[:512]))[:4]):  # counts in text headers (PLY, OFF, npy)
        out.append((f"huge-count@{m.start()}", _replace(data, m.span(), b"100000000000")))
        out.append((f"huge-count-same-width@{m.start()}", _replace(data, m.span(), b"9" * (m.end() - m.start()))))
    return out


def broken_variants(good: bytes, rng: np.random.Generator, *, n_cuts: int = 12, n_flips: int = 6
                    ) -> list[tuple[str, bytes]]:
    """Broken versions of a valid file's bytes, each with a label naming what was done.

    Parameters
    ----------
    good : bytes
        A valid file.
    rng : numpy Generator
        Picks offsets and values (same generator state, same variants).
    n_cuts, n_flips : int
        How many truncations (at least) and bit flips (plus half as many in the first 128 bytes).

    Returns
    -------
    list of (label, bytes)
        Empty and whitespace-only files; truncations at many offsets; bit flips and a random burst;
        NaN, inf, words, fractions, huge values and huge counts in place of values (text or binary);
        binary garbage (alone, and after the good file's first 64 bytes); trailing data; CRLF line ends
        and invalid UTF-8 in text; and the canned files of other formats (:data:`OTHER_FORMATS`: a wrong
        extension). Some variants may still be valid files: a reader then has to return a valid result.
    """
    out = [("empty", b""), ("whitespace", b" \n\t\n")]
    out += _cuts(good, rng, n_cuts)
    out += _flips(good, rng, n_flips)
    out += _values(good, rng)
    out += [("garbage", rng.bytes(max(len(good) // 8, 64))), ("garbage-after-header", good[:64] + rng.bytes(256)),
            ("trailing-data", good + good[: min(len(good), 200)]), ("trailing-zeros", good + b"\0" * 64)]
    if is_text(good):
        out += [("crlf", good.replace(b"\n", b"\r\n")), ("bad-utf8", good[: len(good) // 2] + b"\xff\xfe\x00"
                                                          + good[len(good) // 2:])]
    out += [(f"wrong-format:{name}", data) for name, data in OTHER_FORMATS.items()]
    return out
