"""Finished rows on disk: keys that change with what a row depends on, NaN-exact round trips, bad files ignored."""

import json
import os
from pathlib import Path

import numpy as np

from ifmatch.eval.plan import Item, Job
from ifmatch.eval.store import RowStore, method_signature


def _job(tmp_path, k=0):
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    for p in (a, b):
        if not p.exists():
            p.write_text("x")
    return Job("v", k, Item("v", "a", a, files=(a,)), Item("v", "b", b, files=(b,)), "b", "m")


def test_round_trip_keeps_nan_and_the_curve(tmp_path):
    s = RowStore(tmp_path / "pairs", {"geodesic_method": "heat"})
    job = _job(tmp_path)
    key = s.key(job, "m", "sig")
    row = {"pair": 0, "error_x100": 1.25, "coverage": float("nan"), "note": None, "n": np.int64(3)}
    curve = (np.arange(5, dtype=np.int64), 7, 0.1 + 0.2)
    s.put(job, "m", key, row, curve)
    got_row, got_curve = s.get(job, "m", key)
    assert got_row["error_x100"] == 1.25 and np.isnan(got_row["coverage"]) and got_row["n"] == 3
    assert got_curve[0].tolist() == [0, 1, 2, 3, 4] and got_curve[1] == 7 and got_curve[2] == 0.1 + 0.2
    assert s.n_reused == 1 and s.n_written == 1
    assert not list((tmp_path / "pairs").rglob("*.tmp"))


def test_key_changes_with_files_method_protocol_and_pair(tmp_path):
    s = RowStore(tmp_path / "pairs", {"geodesic_method": "heat"})
    job = _job(tmp_path)
    k0 = s.key(job, "m", "sig")
    assert s.key(job, "m", "sig") == k0
    assert s.key(job, "m", "other sig") != k0 and s.key(job, "n", "sig") != k0 and s.key(_job(tmp_path, 1), "m", "sig") != k0
    assert RowStore(tmp_path / "pairs", {"geodesic_method": "exact"}).key(job, "m", "sig") != k0
    assert s.key(job, "m", "sig", (tmp_path / "a.ply",)) != k0
    st = (tmp_path / "b.ply").stat()
    os.utime(tmp_path / "b.ply", ns=(st.st_atime_ns, st.st_mtime_ns + 5))
    assert s.key(job, "m", "sig") != k0


def test_stale_corrupt_or_disabled_entries_are_not_reused(tmp_path):
    s = RowStore(tmp_path / "pairs", {})
    job = _job(tmp_path)
    key = s.key(job, "m", "sig")
    s.put(job, "m", key, {"pair": 0}, None)
    assert s.get(job, "m", "another key") is None
    assert RowStore(tmp_path / "pairs", {}, resume=False).get(job, "m", key) is None
    s.path(job, "m").write_text('{"key": "' + key + '", "row": ')  # cut short
    assert s.get(job, "m", key) is None
    s.path(job, "m").write_text(json.dumps({"key": key, "row": {"pair": 0}, "curve": None}))
    assert s.get(job, "m", key) == ({"pair": 0}, None)
    # odd method names get their own folder each
    assert s.path(job, "plain Chamfer (paper)") != s.path(job, "plain Chamfer (paper) ")


def test_method_signature(tmp_path):
    class Learned:
        def __init__(self, ck, cfg):
            self.checkpoint, self.cfg = ck, cfg

    from ifmatch.config import apply_overrides, get_preset

    ck = tmp_path / "m.pt"
    ck.write_bytes(b"weights")
    cfg = get_preset("quick")
    a = method_signature(Learned(ck, cfg))
    assert a == method_signature(Learned(Path(ck), cfg))
    assert method_signature(Learned(ck, apply_overrides(cfg, ["infer.chamfer_trim=0.1"]))) != a
    ck.write_bytes(b"other weights")
    assert method_signature(Learned(ck, cfg)) != a

    def f(src, tgt):
        return None

    assert method_signature(f).endswith("test_method_signature.<locals>.f")
    f.signature = "mine"
    assert method_signature(f) == "mine"
