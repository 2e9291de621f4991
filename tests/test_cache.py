"""cache.py: atomic writes survive interruption; stale, truncated, corrupt or incomplete entries are rebuilt."""

import os

import numpy as np
import pytest

from ifmatch.data.cache import (
    KEY_FIELD,
    CacheWarning,
    atomic_save_npz,
    atomic_write,
    cache_key,
    cached_npz,
    geometry_hash,
    load_entry,
)
from ifmatch.errors import CacheError, InputError

V = np.random.default_rng(0).normal(size=(10, 3))
F = np.array([[0, 1, 2], [2, 3, 4]])


def _listing(d):
    return sorted(os.listdir(d))


def test_atomic_write_roundtrip(tmp_path):
    p = atomic_write(tmp_path / "sub" / "a.bin", lambda f: f.write(b"hello"))
    assert p.read_bytes() == b"hello"
    mask = os.umask(0o022)
    os.umask(mask)
    assert (p.stat().st_mode & 0o777) == 0o666 & ~mask  # not mkstemp's 0600
    assert _listing(tmp_path / "sub") == ["a.bin"]


def test_interrupted_writer_leaves_nothing(tmp_path):
    target = tmp_path / "a.npz"

    def bad_writer(f):
        f.write(b"partial data" * 1000)
        raise RuntimeError("simulated crash")

    with pytest.raises(RuntimeError, match="simulated"):
        atomic_write(target, bad_writer)
    assert _listing(tmp_path) == []  # neither the target nor a temp file

    atomic_save_npz(target, x=np.arange(5))
    before = target.read_bytes()
    with pytest.raises(KeyboardInterrupt):
        atomic_write(target, lambda f: (f.write(b"junk"), (_ for _ in ()).throw(KeyboardInterrupt()))[0])
    assert target.read_bytes() == before  # old content intact
    assert _listing(tmp_path) == ["a.npz"]


def test_atomic_save_npz_refuses_objects(tmp_path):
    with pytest.raises(InputError):
        atomic_save_npz(tmp_path / "o.npz", x=np.array([{"a": 1}], dtype=object))
    assert _listing(tmp_path) == []


def test_keys_depend_on_geometry_and_params():
    k = cache_key(V, F, {"n": 3, "seed": 0})
    assert k == cache_key(V.copy(), F.copy(), {"seed": 0, "n": 3})  # order of params irrelevant
    v2 = V.copy()
    v2[3, 1] += 1e-12
    assert cache_key(v2, F, {"n": 3, "seed": 0}) != k
    assert cache_key(V, F[:, ::-1], {"n": 3, "seed": 0}) != k
    assert cache_key(V, F, {"n": 3, "seed": 1}) != k
    assert geometry_hash(V, F) != geometry_hash(V, None)
    with pytest.raises(InputError):
        cache_key(V, F, {"bad": object()})


def _builder(counter):
    def build():
        counter.append(1)
        return {"a": np.arange(1000, dtype=np.float32), "method": "exact"}

    return build


def test_cached_npz_hit_and_miss(tmp_path):
    p = tmp_path / "e.npz"
    calls = []
    key = cache_key(V, F, {"n": 1})
    d, hit = cached_npz(p, key, _builder(calls), required=("a", "method"))
    assert not hit and len(calls) == 1 and d["method"] == "exact" and d[KEY_FIELD] == key
    d2, hit = cached_npz(p, key, _builder(calls), required=("a", "method"))
    assert hit and len(calls) == 1
    np.testing.assert_array_equal(d2["a"], d["a"])
    assert d2["method"] == "exact" and isinstance(d2["method"], str)


def test_stale_key_rebuilt(tmp_path):
    p = tmp_path / "e.npz"
    calls = []
    cached_npz(p, "old", _builder(calls))
    with pytest.warns(CacheWarning, match="stale"):
        d, hit = cached_npz(p, "new", _builder(calls))
    assert not hit and len(calls) == 2
    assert load_entry(p, "new")[KEY_FIELD] == "new"


def test_truncated_file_rebuilt(tmp_path):
    p = tmp_path / "e.npz"
    calls = []
    cached_npz(p, "k", _builder(calls))
    raw = p.read_bytes()
    for cut in (len(raw) // 2, 40, 0):
        p.write_bytes(raw[:cut])
        with pytest.raises(CacheError):
            load_entry(p, "k")
        with pytest.warns(CacheWarning, match="unreadable"):
            d, hit = cached_npz(p, "k", _builder(calls))
        assert not hit
        np.testing.assert_array_equal(load_entry(p, "k")["a"], np.arange(1000, dtype=np.float32))


def test_flipped_byte_detected(tmp_path):
    p = tmp_path / "e.npz"
    cached_npz(p, "k", _builder([]))
    raw = bytearray(p.read_bytes())
    i = raw.find(np.arange(1000, dtype=np.float32)[500:502].tobytes())
    assert i > 0
    raw[i] ^= 0xFF  # corrupt the array data, not the zip structure: only the CRC can tell
    p.write_bytes(bytes(raw))
    with pytest.raises(CacheError):
        load_entry(p, "k")


def test_missing_array_rebuilt(tmp_path):
    p = tmp_path / "e.npz"
    atomic_save_npz(p, a=np.arange(3), **{KEY_FIELD: "k"})
    with pytest.raises(CacheError, match="lacks"):
        load_entry(p, "k", required=("a", "method"))
    calls = []
    with pytest.warns(CacheWarning):
        d, hit = cached_npz(p, "k", _builder(calls), required=("a", "method"))
    assert not hit and calls and load_entry(p, "k", required=("a", "method"))["method"] == "exact"


def test_builder_must_produce_required(tmp_path):
    with pytest.raises(CacheError):
        cached_npz(tmp_path / "e.npz", "k", lambda: {"a": 1}, required=("b",))
    assert _listing(tmp_path) == []


# ------------------------------------------------------------------ one short line for any broken entry
def _npz_with_member(path, payload: bytes, name="a.npy"):
    import zipfile

    with zipfile.ZipFile(path, "w") as zf:  # valid zip structure and CRCs: only the .npy inside is wrong
        zf.writestr(name, payload)


def test_corrupt_entry_message_is_one_short_line(tmp_path):
    import struct

    p = tmp_path / "e.npz"
    garbage = bytes(range(256)) * 924  # 236,544 bytes of binary "header"
    _npz_with_member(p, b"\x93NUMPY\x02\x00" + struct.pack("<I", len(garbage)) + garbage)
    with pytest.raises(CacheError) as ei:
        load_entry(p)
    msg = str(ei.value)
    assert "\n" not in msg and len(msg) < 300 and msg.isprintable(), msg[:300]
    with pytest.warns(CacheWarning) as rec:
        cached_npz(p, "k", _builder([]))
    assert len(str(rec[0].message)) < 300


def test_huge_shape_in_a_member_header_refused_before_allocating(tmp_path):
    import io

    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10**12, 3)})
    p = tmp_path / "e.npz"
    _npz_with_member(p, buf.getvalue() + b"\0" * 64)  # would be 24 TB: a MemoryError before this check
    with pytest.raises(CacheError, match=r"truncated \.npy data.*\(1000000000000, 3\)"):
        load_entry(p)
    _npz_with_member(p, b"not an npy at all")
    with pytest.raises(CacheError, match="not a readable .npy header"):
        load_entry(p)


# ------------------------------------------------------------------ stale temporary files of killed writers
_KILLED_WRITER = r"""
import sys, time
from ifmatch.data.cache import atomic_write
def writer(f):
    f.write(b"half")
    f.flush()
    print("writing", flush=True)
    time.sleep(600)
atomic_write(sys.argv[1], writer)
"""


def _tmps(d):
    return sorted(n for n in os.listdir(d) if n.endswith(".tmp"))


def test_killed_writer_tmp_removed_by_next_write_live_one_kept(tmp_path):
    import subprocess
    import sys

    from _fixtures import subprocess_env

    procs = [subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(tmp_path / f"{n}.bin")],
                              stdout=subprocess.PIPE, env=subprocess_env()) for n in ("dead", "live")]
    try:
        for pr in procs:
            assert pr.stdout.readline().strip() == b"writing"
        dead, live = procs
        dead.kill()
        dead.wait()
        names = _tmps(tmp_path)
        assert len(names) == 2 and any(f".{dead.pid}-" in n for n in names)  # the pid is in the name
        atomic_write(tmp_path / "other.bin", lambda f: f.write(b"x"))  # first write here: sweeps the folder
        left = _tmps(tmp_path)
        assert len(left) == 1 and f".{live.pid}-" in left[0]  # the live writer's file is never touched
    finally:
        for pr in procs:
            pr.kill()
            pr.wait()


def test_sweep_by_age_for_files_it_cannot_attribute(tmp_path):
    import time

    from ifmatch.data.cache import STALE_TMP_AGE_S, sweep_stale_tmp

    legacy_old, legacy_new = tmp_path / ".a.npz.abcd1234.tmp", tmp_path / ".b.npz.wxyz_789.tmp"
    foreign = tmp_path / ".c.npz.1-00000000.q1w2e3r4.tmp"  # another host's pid: cannot be checked here
    user = tmp_path / ".notes.tmp"  # not a name atomic_write makes
    for f in (legacy_old, legacy_new, foreign, user):
        f.write_bytes(b"x")
    old = time.time() - STALE_TMP_AGE_S - 60
    for f in (legacy_old, foreign, user):
        os.utime(f, (old, old))
    removed = sweep_stale_tmp(tmp_path)
    assert sorted(p.name for p in removed) == sorted([legacy_old.name, foreign.name])
    assert legacy_new.exists() and user.exists()


def test_sweep_sees_through_pid_reuse(tmp_path):
    import subprocess
    import time

    from ifmatch.data.cache import _HOST_TAG, sweep_stale_tmp

    other = subprocess.Popen(["sleep", "60"])  # a live process that cannot have written the file below
    try:
        f = tmp_path / f".a.npz.{other.pid}-{_HOST_TAG}.abcd1234.tmp"
        f.write_bytes(b"x")
        old = time.time() - 3600
        os.utime(f, (old, old))  # written an hour before that process started: its writer is gone
        g = tmp_path / f".b.npz.{other.pid}-{_HOST_TAG}.abcd1234.tmp"
        g.write_bytes(b"x")  # written after it started: it may be the writer
        assert [p.name for p in sweep_stale_tmp(tmp_path)] == [f.name] and g.exists()
    finally:
        other.kill()
        other.wait()


def test_folder_lock_refuses_a_live_holder_and_takes_a_dead_ones(tmp_path):
    import json as _json
    import subprocess
    import sys

    from ifmatch.data.cache import hold_folder_lock, release_folder_lock
    from ifmatch.errors import InputError

    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        lock = tmp_path / "run" / "train.lock"
        lock.parent.mkdir()
        import socket

        lock.write_text(_json.dumps({"pid": child.pid, "host": socket.gethostname()}))
        with pytest.raises(InputError, match=f"in use by process {child.pid}"):
            hold_folder_lock(tmp_path / "run")
    finally:
        child.kill()
        child.wait()
    held = hold_folder_lock(tmp_path / "run")  # its holder is dead now: taken over
    assert _json.loads(held.read_text())["pid"] == os.getpid()
    assert hold_folder_lock(tmp_path / "run") == held  # this process again (a call that stopped early)
    release_folder_lock(held)
    assert not held.exists()
