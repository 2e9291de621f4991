"""data_scripts/orientation_trace.py: the angle conventions, and one traced search on a written benchmark file."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _fixtures import humans_dir, quick_run, subprocess_env, train_set  # noqa: F401  (session fixtures)

from ifmatch import orient

SCRIPT = Path(__file__).resolve().parents[1] / "data_scripts" / "orientation_trace.py"
_spec = importlib.util.spec_from_file_location("orientation_trace", SCRIPT)
trace_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(trace_mod)


def test_up_error_and_angle_follow_the_transforms_convention():
    # transforms.json stores clean -> file; a hypothesis is file -> canonical: the right one is its transpose
    true = orient.yaw_rotation(40.0) @ orient.up_to_y(np.array([0.0, 0.0, 1.0]))  # some file frame, Z up
    true = true.T  # clean -> file
    right = true.T
    assert orient.rotation_angle_deg(right @ true) == pytest.approx(0.0, abs=1e-6)
    assert trace_mod.up_error_deg(right, true) == pytest.approx(0.0, abs=1e-6)
    back = orient.yaw_rotation(180.0) @ right  # front/back confused, up right
    assert orient.rotation_angle_deg(back @ true) == pytest.approx(180.0, abs=1e-6)
    assert trace_mod.up_error_deg(back, true) == pytest.approx(0.0, abs=1e-6)
    upside = orient.up_to_y(np.array([0.0, -1.0, 0.0])) @ right  # upside down
    assert trace_mod.up_error_deg(upside, true) == pytest.approx(180.0, abs=1e-6)


def test_trace_of_one_written_file(tmp_path, quick_run):
    from ifmatch.data import openworld

    bench = tmp_path / "ow"
    openworld.make_open_world(bench, 2, 0, n_val=0, topology="notoes_collapse10pc", remesh_vertices=(300, 400),
                              variants=["remeshed"], progress=False)
    test_bench = bench / "test" / "bench"
    name = sorted(p.stem for p in (test_bench / "remeshed").glob("*.ply"))[0]
    sets = ["infer.orient_yaws=4", "infer.orient_refine=2", "infer.orient_first_steps=2", "infer.orient_steps=2",
            "infer.orient_keep=1"]
    p = subprocess.run([sys.executable, str(SCRIPT), str(test_bench), name, "--checkpoint", str(quick_run["ckpt"]),
                        "--all-yaws", "--full-yaws", "180", *[a for s in [*sets, "infer.refine_steps=2"]
                                                               for a in ("--set", s)]],
                       capture_output=True, text=True, env=subprocess_env(), timeout=1800)
    assert p.returncode == 0, p.stderr[-2000:]
    rec = json.loads(p.stdout.strip().splitlines()[-1])["shapes"][name]
    assert f"## remeshed/{name}:" in p.stdout
    angles = [r["angle"] for k in ("coarse_top", "round1", "round2", "all_yaws") for r in rec[k]]
    assert all(0.0 <= a <= 180.0 + 1e-6 for a in angles)
    assert rec["nearest_angle"] <= min(angles) + 1e-6  # the nearest hypothesis is the nearest of all listed
    assert 0 <= rec["nearest_coarse_rank"] < rec["n_hypotheses"]
    coarse = [r["coarse"] for r in rec["coarse_top"]]
    assert coarse == sorted(coarse)
    for k in ("round1", "round2", "all_yaws"):
        scores = [r["score"] for r in rec[k]]
        assert scores == sorted(scores) and len(scores) > 0
    assert rec["decided_angle"] == rec["round2"][0]["angle"]
    assert all(0 <= r["index"] < rec["n_hypotheses"] for k in ("round1", "round2", "all_yaws") for r in rec[k])
    # --all-yaws fits the hypotheses about the true up: 4 yaws for each up direction found within 25 degrees
    assert len(rec["all_yaws"]) % 4 == 0 and len(rec["all_yaws"]) >= 4
    # --full-yaws: the decision and its 180-degree turn fitted in full, and refined (infer.refine_steps > 0)
    full = rec["full_fits"]
    assert [r["yaw"] for r in full] == [0.0, 180.0]
    assert full[0]["angle"] == pytest.approx(rec["decided_angle"], abs=1e-6)
    assert abs(full[0]["angle"] + full[1]["angle"] - 180.0) <= 2 * 20.0 + 1e-6  # turned about (nearly) the true up
    for r in full:
        assert 0.0 <= r["unexplained"] <= 1.0 and 0.0 <= r["refined_unexplained"] <= 1.0
        assert r["refined_chamfer"] > 0.0 and r["chamfer"] > 0.0
    assert "in full, decision turned by 180" in p.stdout
    # the file's up is one of the searched axes (tilt <= 20 deg) and a yaw lies within 45 deg of the truth
    assert rec["nearest_angle"] <= 45.0 + 20.0
