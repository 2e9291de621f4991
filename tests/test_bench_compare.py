"""ifmatch.studies.bench_compare: ``python -m ifmatch.bench BENCH --compare REF`` runs this code's bench and REF's
side by side, each side importing its own package, and reports both figures and their ratio (never a timing
is checked here)."""

import json
import subprocess
from pathlib import Path

import pytest

import ifmatch
from ifmatch.errors import IfmatchError, InputError
from ifmatch.studies import bench_compare as bc

ROOT = Path(ifmatch.__file__).resolve().parents[1]


def _fake_checkout(root: Path, body: str) -> Path:
    """A folder with an ``ifmatch`` package whose ``ifmatch.bench`` runs ``body``."""
    (root / "ifmatch").mkdir(parents=True)
    (root / "ifmatch" / "__init__.py").write_text("")
    (root / "ifmatch" / "bench.py").write_text("import json, sys\n" + body + "\n")
    return root.resolve()


def test_child_argv_drops_only_the_compare_options():
    argv = ["infer", "--tiny", "--compare", "HEAD~1", "--set", "infer.stage1_steps=5", "--compare-repeats", "3",
            "--compare=x", "--compare-rep=4", "--checkpoint", "m.pt"]
    assert bc.child_argv(argv) == ["infer", "--tiny", "--set", "infer.stage1_steps=5", "--checkpoint", "m.pt"]


def test_a_side_runs_its_own_package_with_the_same_arguments(tmp_path):
    fake = _fake_checkout(tmp_path / "old", 'print("working"); '
                          'print(json.dumps({"benchmark": "train", "seconds_per_step": 2.0, "argv": sys.argv[1:]}))')
    out = bc._run_side("old", str(fake), "train", ["--tiny", "--steps", "1"], "old 1/1")
    assert out["package"] == str(fake / "ifmatch" / "__init__.py")  # not this checkout's, whatever PYTHONPATH says
    assert out["record"] == {"benchmark": "train", "seconds_per_step": 2.0, "argv": ["train", "--tiny", "--steps", "1"]}


def test_a_failing_side_is_one_clear_error(tmp_path):
    fake = _fake_checkout(tmp_path / "bad", 'sys.stderr.write("Traceback...\\nboom: no such option\\n"); '
                          'raise SystemExit(3)')
    with pytest.raises(IfmatchError, match="exit status 3: boom: no such option"):
        bc._run_side("old", str(fake), "train", [], "old 1/1")
    quiet = _fake_checkout(tmp_path / "quiet", 'print("no record")')
    with pytest.raises(IfmatchError, match="no JSON record"):
        bc._run_side("old", str(quiet), "train", [], "old 1/1")


def test_compare_interleaves_the_sides_and_reports_both_figures(monkeypatch, tmp_path):
    calls = []
    values = {"new": iter([1.0, 3.0, 2.0]), "old": iter([4.0, 6.0, 5.0])}

    def fake_run(side, root, bench, argv, label):
        calls.append((side, root, tuple(argv)))
        v = next(values[side])
        return {"package": f"{root}/ifmatch/__init__.py", "wall_seconds": 0.1,
                "record": {"benchmark": bench, "seconds_per_step": v, "cpu_seconds_per_step": 2 * v, "flop_ratio": 1}}

    monkeypatch.setattr(bc, "_run_side", fake_run)
    old = _fake_checkout(tmp_path / "old", "")
    rec = bc.compare("train", str(old), ["train", "--tiny", "--compare", str(old), "--compare-repeats", "3"],
                     repeats=3)
    assert [c[0] for c in calls] == ["new", "old", "old", "new", "new", "old"] == rec["order"]
    assert {c[1] for c in calls if c[0] == "new"} == {str(ROOT)} and {c[1] for c in calls if c[0] == "old"} == {
        str(old)}
    assert all(c[2] == ("--tiny",) for c in calls) and rec["argv"] == ["train", "--tiny"]
    assert rec["figure"] == "seconds_per_step" and rec["new"]["value"] == 2.0 and rec["old"]["value"] == 5.0
    assert rec["ratio"] == pytest.approx(0.4) and rec["figures"]["cpu_seconds_per_step"]["ratio"] == pytest.approx(0.4)
    assert rec["ratio_of_pairs"] == pytest.approx(0.4)  # median of 1/4, 3/6, 2/5
    assert rec["figures"]["flop_ratio"]["ratio"] == 1.0 and "gflops" not in rec["figures"]  # only what both report
    assert rec["new"]["packages"] == [f"{ROOT}/ifmatch/__init__.py"] and rec["old"]["source"] == "folder"
    assert json.loads(json.dumps(rec)) == rec


def test_refs_are_folders_or_commits(tmp_path):
    with pytest.raises(InputError, match="not an ifmatch checkout"):
        bc.resolve_ref(str(tmp_path), tmp_path)
    with pytest.raises(InputError, match="neither a folder nor a commit"):
        bc.resolve_ref("no-such-ref-of-this-repository", tmp_path)
    head = bc._git(ROOT, "rev-parse", "HEAD")
    if head is None:
        pytest.skip("not a git checkout: git refs cannot be tested")
    side = bc.resolve_ref("HEAD", tmp_path / "export")
    assert side["source"] == "git" and side["commit"] == head
    bench = Path(side["root"]) / "ifmatch" / "bench.py"
    assert bench.read_bytes() == subprocess.run(["git", "-C", str(ROOT), "show", "HEAD:ifmatch/bench.py"],
                                                capture_output=True, check=True).stdout


@pytest.mark.slow
def test_compare_against_the_working_tree_itself_tiny():
    """Two real runs of the tiny train bench (the parent in this process: the sides run in their own anyway)."""
    argv = ["train", "--tiny", "--steps", "1", "--warmup", "0", "--compare", str(ROOT), "--compare-repeats", "1"]
    rec = json.loads(json.dumps(bc.compare("train", str(ROOT), argv, repeats=1)))  # what the last line holds
    assert rec["benchmark"] == "train" and rec["compare"] is True and rec["figure"] == "seconds_per_step"
    assert rec["order"] == ["new", "old"] and rec["argv"] == ["train", "--tiny", "--steps", "1", "--warmup", "0"]
    for side in ("new", "old"):
        (r,) = rec["records"][side]  # each side ran once, the tiny train bench of this checkout
        assert r["benchmark"] == "train" and r["tiny"] is True and r["steps_timed"] == 1
        assert rec[side]["packages"] == [str(ROOT / "ifmatch" / "__init__.py")] and rec[side]["root"] == str(ROOT)
        assert rec[side]["value"] == r["seconds_per_step"] > 0
    assert rec["ratio"] == pytest.approx(rec["new"]["value"] / rec["old"]["value"])
    assert {"seconds_per_step", "cpu_seconds_per_step", "flop_ratio"} <= set(rec["figures"])
