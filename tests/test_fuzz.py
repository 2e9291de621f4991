"""Fuzzing every reader with broken files (tests/_fuzz.py): a one-line error or a valid result, nothing else.

Each entry of :data:`READERS` is a reader, a valid file for it and what a valid result is. Adding a reader
is one line here.
"""

from __future__ import annotations

import io
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import trimesh
from _fuzz import is_text, broken_variants

from ifmatch import checkpoint
from ifmatch.config import get_preset
from ifmatch.data import io as ifio
from ifmatch.data.cache import atomic_save_npz
from ifmatch.data.sampling import SAMPLE_KEYS, load_preprocessed, preprocess_mesh
from ifmatch.errors import CacheError, CheckpointError, InputError
from ifmatch.model import IFMatchModel


@dataclass(frozen=True)
class Reader:
    """A reader under fuzzing: ``read(path)`` on broken variants of ``good()``'s bytes."""

    name: str
    suffix: str
    good: Callable[[Path], bytes]  # writes nothing itself: returns a valid file's bytes (a scratch folder given)
    read: Callable[[Path], Any]
    valid: Callable[[Any], None]  # asserts that a result is valid
    errors: tuple[type[Exception], ...] = (InputError,)
    counted: bool = True  # the format declares its sizes: a file cut short (bytes, or whole text lines) is an error


def _mesh() -> trimesh.Trimesh:
    m = trimesh.creation.icosphere(subdivisions=1)
    rng = np.random.default_rng(0)
    return trimesh.Trimesh(m.vertices + rng.normal(scale=1e-3, size=m.vertices.shape), m.faces, process=False)


def _saved(save: Callable[[Path], Any], suffix: str) -> Callable[[Path], bytes]:
    def make(tmp: Path) -> bytes:
        p = tmp / f"good{suffix}"
        save(p)
        return p.read_bytes()

    return make


def _exported(file_type: str, **kw: Any) -> Callable[[Path], bytes]:
    def make(tmp: Path) -> bytes:
        data = _mesh().export(file_type=file_type, **kw)
        return data if isinstance(data, bytes) else data.encode()

    return make


def _good_cloud(tmp: Path, suffix: str) -> bytes:
    m = _mesh()
    normals = m.vertex_normals if suffix in (".ply", ".xyz") else None
    p = tmp / f"good{suffix}"
    if suffix == ".pts":
        p.write_text(f"{len(m.vertices)}\n" + "".join(f"{x:.6f} {y:.6f} {z:.6f} 100 1 2 3\n" for x, y, z in m.vertices))
    else:
        ifio.save_cloud(p, m.vertices, normals)
    return p.read_bytes()


def _good_preprocessed(tmp: Path) -> bytes:
    m = _mesh()
    p = tmp / "good.npz"
    atomic_save_npz(p, **preprocess_mesh(m.vertices, m.faces, n_surface=64, n_volume=128), cache_key="k")
    return p.read_bytes()


def _good_checkpoint(tmp: Path) -> bytes:
    """A format-2 checkpoint: an untrained quick-preset model and a preprocessed 162-vertex sphere template."""
    import torch

    m = trimesh.creation.icosphere(subdivisions=2)
    template = preprocess_mesh(m.vertices, m.faces, n_surface=64, n_volume=128)
    data = type("Data", (), {"template": template, "names": ["a", "b"], "fingerprint": lambda self: "f" * 16})()
    torch.manual_seed(0)
    p = tmp / "good.pt"
    checkpoint.save_checkpoint(p, IFMatchModel(get_preset("quick").model, 2), None, get_preset("quick"), 1, data)
    return p.read_bytes()


def _valid_checkpoint(result: tuple) -> None:
    import torch

    model, cfg, state = result
    assert state["format"] == checkpoint.CHECKPOINT_FORMAT and cfg == get_preset("quick")
    assert all(bool(torch.isfinite(p).all()) for p in model.parameters())
    assert isinstance(state["template"], checkpoint.Template) and len(state["template"].vertices) == 162


def _valid_shape(s: ifio.Shape) -> None:
    assert s.vertices.ndim == 2 and s.vertices.shape[1] == 3 and len(s.vertices) > 0
    assert s.vertices.dtype == np.float64 and np.isfinite(s.vertices).all()
    if s.faces is not None:
        assert s.faces.dtype == np.int64 and s.faces.ndim == 2 and s.faces.shape[1] == 3
        assert s.faces.min() >= 0 and s.faces.max() < len(s.vertices)
    if s.normals is not None:
        assert s.normals.shape == s.vertices.shape and np.isfinite(s.normals).all()


def _valid_map(m: np.ndarray) -> None:
    assert m.ndim == 1 and m.dtype == np.int64 and len(m) > 0 and m.min() >= -1


def _valid_preprocessed(d: dict) -> None:
    assert all(k in d for k in SAMPLE_KEYS)
    for k in SAMPLE_KEYS:
        a = np.asarray(d[k])
        if a.dtype.kind == "f":
            assert np.isfinite(a).all(), k
    assert len(d["surface_points"]) == len(d["surface_normals"]) == len(d["surface_face_ids"])
    assert len(d["volume_points"]) == len(d["volume_sdf"])


READERS = [
    Reader("ply-binary", ".ply", _saved(lambda p: ifio.save_mesh(p, _mesh().vertices, _mesh().faces), ".ply"),
           ifio.load_shape, _valid_shape),
    Reader("ply-ascii", ".ply", _exported("ply", encoding="ascii"), ifio.load_shape, _valid_shape),
    Reader("ply-cloud", ".ply", lambda t: _good_cloud(t, ".ply"), ifio.load_shape, _valid_shape),
    Reader("off", ".off", _saved(lambda p: ifio.save_mesh(p, _mesh().vertices, _mesh().faces), ".off"),
           ifio.load_shape, _valid_shape),
    Reader("obj", ".obj", _exported("obj"), ifio.load_shape, _valid_shape, counted=False),
    Reader("stl", ".stl", _exported("stl"), ifio.load_shape, _valid_shape),
    Reader("stl-ascii", ".stl", _exported("stl_ascii"), ifio.load_shape, _valid_shape),
    Reader("xyz", ".xyz", lambda t: _good_cloud(t, ".xyz"), ifio.load_shape, _valid_shape, counted=False),
    Reader("pts", ".pts", lambda t: _good_cloud(t, ".pts"), ifio.load_shape, _valid_shape),
    Reader("npy", ".npy", lambda t: _good_cloud(t, ".npy"), ifio.load_shape, _valid_shape),
    Reader("map", ".txt", _saved(lambda p: ifio.save_map(p, np.arange(-1, 40)), ".txt"), ifio.load_map, _valid_map,
           counted=False),
    Reader("preprocessed", ".npz", _good_preprocessed, load_preprocessed, _valid_preprocessed, (CacheError,)),
    Reader("checkpoint", ".pt", _good_checkpoint, checkpoint.load_model, _valid_checkpoint, (CheckpointError,)),
]
MIN_CASES = 200


def _cases(reader: Reader, tmp: Path) -> list[tuple[str, bytes]]:
    good = reader.good(tmp)
    reader.valid(_read_quietly(reader, _write(tmp / f"good-check{reader.suffix}", good)))  # the seed is valid
    return broken_variants(good, np.random.default_rng(zlib.crc32(reader.name.encode())))


def _write(p: Path, data: bytes) -> Path:
    p.write_bytes(data)
    return p


def _read_quietly(reader: Reader, p: Path) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # e.g. degenerate faces dropped: a warning, not an error
        return reader.read(p)


def test_enough_cases(tmp_path):
    n = sum(len(_cases(r, tmp_path)) for r in READERS)
    assert n >= MIN_CASES, n


@pytest.mark.parametrize("reader", READERS, ids=lambda r: r.name)
def test_broken_files_give_one_line_errors_or_valid_results(tmp_path, reader):
    cases = _cases(reader, tmp_path)
    outcomes = {"error": 0, "valid": 0}
    for i, (label, data) in enumerate(cases):
        p = _write(tmp_path / f"case{i}{reader.suffix}", data)
        try:
            result = _read_quietly(reader, p)
        except reader.errors as exc:
            msg = str(exc)
            assert msg and "\n" not in msg and len(msg) < 400 and msg.isprintable(), (label, msg[:400])
            outcomes["error"] += 1
            continue
        except Exception as exc:  # noqa: BLE001 - the point of the test: name the case
            raise AssertionError(f"{reader.name} / {label}: {type(exc).__name__}: {str(exc)[:200]}") from exc
        try:
            reader.valid(result)
        except AssertionError as exc:
            raise AssertionError(f"{reader.name} / {label}: accepted an invalid result ({exc})") from None
        if reader.counted and (label.startswith("truncated-lines@") or (label.startswith("truncated@")
                                                                       and not is_text(data))):
            raise AssertionError(f"{reader.name} / {label}: a file cut short was accepted")
        outcomes["valid"] += 1
    assert outcomes["error"] > len(cases) // 3, outcomes  # the generator breaks files (text clouds have no counts)
