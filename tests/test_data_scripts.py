"""The scripts of data_scripts/: the small table scripts (the README's tables go through them) and the
reproduction script's command lines."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from _fixtures import subprocess_env

SCRIPTS = Path(__file__).resolve().parents[1] / "data_scripts"


def _results(path: Path, errors: dict[str, float]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    summary = {"remeshed": {m: {"status": "ok", "mean_error_x100": e, "seconds_per_pair": 1.0}
                            for m, e in errors.items()}}
    curves = {"remeshed": {m: {"thresholds": [0.0, 0.1, 0.25], "fractions": [0.0, 0.8, 1.0]} for m in errors}}
    path.write_text(json.dumps({"summary": summary, "curves": curves}))
    return path


def _run(script: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(SCRIPTS / script), *args], capture_output=True, text=True,
                          env=subprocess_env(), timeout=1800)


def test_merge_tables_later_file_wins_unless_renamed(tmp_path):
    a = _results(tmp_path / "a" / "results.json", {"ifmatch": 4.63, "euclidean": 22.4})
    b = _results(tmp_path / "b" / "results.json", {"ifmatch": 4.15})
    p = _run("merge_tables.py", str(a), str(b))
    assert p.returncode == 0, p.stderr
    head, _, row = p.stdout.splitlines()[:3]
    assert head.count("| ifmatch |") == 1 and "| remeshed | 4.15 | 22.40 |" in row
    p = _run("merge_tables.py", str(a), str(b), "--rename", f"{a}:ifmatch=ifmatch (paper weights)")
    assert p.returncode == 0, p.stderr
    assert "| remeshed | 4.63 | 22.40 | 4.15 |" in p.stdout and "ifmatch (paper weights)" in p.stdout
    p = _run("merge_tables.py", str(a), str(b), "--curves", str(tmp_path / "curves"))
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "curves" / "curves_remeshed.png").stat().st_size > 0
    p = _run("merge_tables.py", str(a), "--rename", f"{tmp_path / 'other.json'}:ifmatch=x")
    assert p.returncode != 0 and "not one of the results files" in p.stderr


def test_merge_training_size_script_writes_one_table(tmp_path):
    def res(sizes, d):
        return {"sizes": sizes, "variants": ["remeshed"], "methods": ["ifmatch"], "preset": "cpu", "seed": 0,
                "errors": {"remeshed": {"ifmatch": [10.0 / n for n in sizes]}},
                "train_seconds": {"ifmatch": [1.0] * len(sizes)}, "data_dirs": [d] * len(sizes)}
    (tmp_path / "small.json").write_text(json.dumps(res([100, 500], "data/humans_cpu")))
    (tmp_path / "large.json").write_text(json.dumps(res([1000], "data/humans_2000")))
    p = _run("merge_training_size.py", str(tmp_path / "large.json"), str(tmp_path / "small.json"),
             "--out", str(tmp_path / "out"), "--note", "three sizes")
    assert p.returncode == 0, p.stderr
    merged = json.loads((tmp_path / "out" / "training_size.json").read_text())
    assert merged["sizes"] == [100, 500, 1000] and merged["data_dirs"][-1] == "data/humans_2000"
    assert "three sizes" in (tmp_path / "out" / "training_size.md").read_text()
    p = _run("merge_training_size.py", str(tmp_path / "missing.json"), "--out", str(tmp_path / "o2"))
    assert p.returncode != 0 and "no such file" in p.stderr


def _shell_commands(script: Path, program: str) -> list[list[str]]:
    """The ``program ...`` command lines of a shell script, continuation lines joined, comments dropped."""
    import shlex

    text = script.read_text().replace("\\\n", " ")
    lines = [ln.strip() for ln in text.splitlines()]
    return [shlex.split(ln, comments=True) for ln in lines if ln.startswith(program + " ")]


def test_the_shipped_models_data_is_written_as_the_classic_family():
    """``ifmatch data humans`` defaults to the wide family; the shipped model, its tables and the training-size
    study were made on classic bodies: every command that writes their folders must say so."""
    import re

    root = SCRIPTS.parent
    texts = {p.name: p.read_text() for p in [*SCRIPTS.glob("*.sh"), root / "README.md"]}
    found = 0
    for name, text in texts.items():
        text = re.sub(r"\\\n\s*", " ", text)  # shell continuation lines
        text = re.sub(r"\n  (?=\S)", " ", text)  # a README bullet's inline command wrapped onto its next line
        for cmd in re.findall(r"ifmatch data humans [^\n`]*", text):
            if re.search(r"--out data/humans_(cpu|2000)\b", cmd):
                found += 1
                assert "--family classic" in cmd, f"{name}: `{cmd.strip()}` writes the wide family"
    assert found >= 4  # reproduce_cpu.sh x2, open_world_benchmark.sh, README x2


def test_every_ifmatch_command_of_reproduce_cpu_parses():
    """A typo in an option of the reproduction script fails here, not hours into a run."""
    from ifmatch.cli import build_parser

    commands = _shell_commands(SCRIPTS / "reproduce_cpu.sh", "ifmatch")
    assert len(commands) >= 10
    parser = build_parser()
    for argv in commands:
        if any("$" in a for a in argv):  # shell variables (the bench_of_first function) are filled at run time
            continue
        try:
            args = parser.parse_args(argv[1:])
        except SystemExit:
            pytest.fail(f"reproduce_cpu.sh: `{' '.join(argv)}` does not parse")
        assert getattr(args, "func", None), argv
        if argv[1] == "train":
            assert args.resume, f"reproduce_cpu.sh must resume its trainings: {' '.join(argv)}"


def _recipe_commands_parse(script: str, values: dict[str, str]) -> int:
    """Parse every ``ifmatch ...`` line of a recipe (continuations joined, a ``[ ... ] ||`` guard and the
    open-world recipe's ``sharded`` function stripped) with ``$VAR`` / ``${VAR}`` filled from ``values`` and the
    per-setting arrays (``"${SETS[@]}"``) left empty; fails on a line that does not parse. Returns the count."""
    import re
    import shlex

    from ifmatch.cli import build_parser

    text = (SCRIPTS / script).read_text().replace("\\\n", " ")
    parser = build_parser()
    n = 0
    for line in (ln.strip() for ln in text.splitlines()):
        if line.startswith("[ ") and "||" in line:
            line = line.split("||", 1)[1].strip()
        if line.startswith("sharded "):  # the script's function: the command, twice with --fit-shard, then plain
            line = line[len("sharded "):]
        if not line.startswith("ifmatch "):
            continue
        line = re.sub(r'"\$\{[A-Z]+\[@\]\}"', "", line)  # "${SETS[@]}", "${R[@]}": empty for the default
        for _ in range(3):  # a value may hold other variables (T="--benchmark $OW/test/bench ...")
            line = re.sub(r"\$\{?([A-Za-z]+)\}?", lambda m: values.get(m.group(1), m.group(0)), line)
        argv = shlex.split(line, comments=True)
        assert not any("$" in a for a in argv), line
        try:
            args = parser.parse_args(argv[1:])
        except SystemExit:
            pytest.fail(f"{script}: `{line}` does not parse")
        assert getattr(args, "func", None), argv
        n += 1
    return n


def test_every_ifmatch_command_of_the_open_world_recipe_parses(tmp_path, monkeypatch):
    """The open-world recipe's commands with its shell variables filled in (loop variables by one value)."""
    import re

    monkeypatch.chdir(tmp_path)  # the pairs file the recipe writes before the commands that read it
    (tmp_path / "results" / "open_world").mkdir(parents=True)
    (tmp_path / "results" / "open_world" / "val_first6_pairs.txt").write_text("owval_000 owval_001\n")

    text = (SCRIPTS / "open_world_benchmark.sh").read_text().replace("\\\n", " ")
    values = dict(re.findall(r"^([A-Z]+)=\$?\{?([^}\n]*?)\}?$", text, flags=re.M))
    values.update({"OUT": "results/open_world", "M": "shipped", "V": "noisy_cloud", "CK": "ifmatch/assets/model_cpu.pt",
                   "K": "1", "S": "test", "W": "1e-3", "LR": "1e-4", "R": "100"})
    values = {k: v.strip('"') for k, v in values.items()}  # quoted values (EV, CH) are word-split by the shell
    assert _recipe_commands_parse("open_world_benchmark.sh", values) >= 10


def test_canonical_frame_benchmark_inverts_each_files_transform(tmp_path):
    import numpy as np
    import trimesh

    from ifmatch.data.io import load_shape, save_cloud, save_mesh
    from ifmatch.data.openworld import random_transform  # the generator's own transforms

    m = trimesh.creation.icosphere(2)
    clean = np.asarray(m.vertices) * [0.3, 0.9, 0.2]
    bench = tmp_path / "bench"
    entries = []
    rng = np.random.default_rng(0)
    for i, kind in enumerate(("mesh", "cloud")):
        tf = random_transform(rng)
        x, t = tf.apply(clean), tf.to_json()
        f = bench / "v" / f"s{i}.ply"
        f.parent.mkdir(parents=True, exist_ok=True)
        save_mesh(f, x, np.asarray(m.faces)) if kind == "mesh" else save_cloud(f, x)
        np.save(bench / "v" / f"s{i}.gt.npy", np.arange(len(clean)))
        entries.append({"variant": "v", "shape": f"s{i}", "source": "../clean/s.ply", "file": f"v/s{i}.ply",
                        "gt": f"v/s{i}.gt.npy", "kind": kind, "transform": t})
    (bench / "variants.json").write_text(json.dumps({"entries": entries}))
    p = _run("canonical_frame_benchmark.py", str(bench), str(tmp_path / "out"))
    assert p.returncode == 0, p.stderr
    index = json.loads((tmp_path / "out" / "variants.json").read_text())
    assert all("transform" not in e for e in index["entries"])
    for e in index["entries"]:
        back = load_shape(tmp_path / "out" / e["file"]).vertices
        assert np.abs(back - clean).max() < 1e-4 * np.abs(clean).max() + 1e-5, e["file"]
    assert _run("canonical_frame_benchmark.py", str(bench), str(tmp_path / "out")).returncode == 2  # not empty


def test_compare_runs_pairs_rows_by_variant_source_target(tmp_path):
    head = "variant,method,pair,source,target,status,error_x100\n"
    a = tmp_path / "a.csv"
    b = tmp_path / "b.csv"
    a.write_text(head + "".join(f"v,ifmatch,{i},s{i},t{i},ok,{10 + i}\n" for i in range(6)) + "v,ifmatch,9,x,y,failed,\n")
    b.write_text(head + "".join(f"v,ifmatch,{i},s{i},t{i},ok,{8 + i}\n" for i in reversed(range(5))))
    p = _run("compare_runs.py", str(a), str(b), "--labels", "A,B")
    assert p.returncode == 0, p.stderr
    row = p.stdout.strip().splitlines()[-1]
    assert row.startswith("| v | 5 | 12.00 [") and row.endswith("| -2.00 [-2.00, -2.00] |"), row
    assert _run("compare_runs.py", str(a), str(tmp_path / "missing.csv")).returncode == 2
    # a side of several runs is their per-pair mean, on the pairs all of them scored
    c = tmp_path / "c.csv"
    c.write_text(head + "".join(f"v,ifmatch,{i},s{i},t{i},ok,{12 + i}\n" for i in range(4)))
    p = _run("compare_runs.py", str(a), f"{b},{c}", "--labels", "A,B")
    assert p.returncode == 0, p.stderr
    row = p.stdout.strip().splitlines()[-1]  # pairs 0-3: B = mean(8+i, 12+i) = 10+i, A = 10+i
    assert row.startswith("| v | 4 | 11.50 [") and row.endswith("| +0.00 [+0.00, +0.00] |"), row
    assert _run("compare_runs.py", str(a), f"{b},{tmp_path / 'missing.csv'}").returncode == 2


@pytest.mark.parametrize("script", sorted(p.name for p in SCRIPTS.glob("*.py")))
def test_every_data_script_compiles_and_answers_help(script):
    """A script that is only run by hand (a study, a probe) still has to parse: a SyntaxError there once
    went unnoticed until the study was rerun."""
    import py_compile

    py_compile.compile(str(SCRIPTS / script), doraise=True, cfile=None)
    if '__name__ == "__main__"' not in (SCRIPTS / script).read_text():
        return  # a module of other scripts (the probe harness and groups): compiling is its check
    p = _run(script, "--help")
    assert p.returncode == 0, p.stderr[-2000:]
    assert "usage" in p.stdout.lower()


def _write_orientation_rows(folder, truth: dict, kept: dict, errors: tuple | None = None) -> None:
    """transforms.json of ``truth`` ({key: rotation}) and a results.csv of two pairs (s0->s1, s1->s2) whose
    rows carry each shape's kept rotation, facing kept and, if given, both facings' figures: ``kept`` maps a
    key to (rotation, facing kept[, chamfer [search, turned], unexplained [search, turned]]); ``errors``, the
    two pairs' error_x100."""
    import csv as csv_

    import numpy as np

    (folder / "transforms.json").write_text(json.dumps({k: {"rotation": v.tolist()} for k, v in truth.items()}))
    with_figures = any(len(v) > 2 for v in kept.values())
    figs = [f"facing_{g}_{f}" for g in ("chamfer", "unexplained") for f in ("search", "turned")] if with_figures \
        else []
    fields = ["variant", "method", "status", "source", "target"] + [
        f"quality_{s}_{f}" for s in ("source", "target") for f in ["rotation", "facing_kept"] + figs]
    fields += ["error_x100"] if errors is not None else []
    with open(folder / "results.csv", "w", newline="") as f:
        w = csv_.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for i, (a, b) in enumerate((("s0", "s1"), ("s1", "s2"))):
            row = {"variant": "remeshed", "method": "ifmatch", "status": "ok", "source": a, "target": b}
            if errors is not None:
                row["error_x100"] = errors[i]
            for side, n in (("source", a), ("target", b)):
                R, k, *figures = kept[f"remeshed/{n}"]
                row[f"quality_{side}_rotation"] = " ".join(f"{x:.9f}" for x in np.ravel(R))
                row[f"quality_{side}_facing_kept"] = k
                for g, vals in zip(("chamfer", "unexplained"), figures):
                    row[f"quality_{side}_facing_{g}_search"], row[f"quality_{side}_facing_{g}_turned"] = vals
            w.writerow(row)


def _orientation_summary(folder):
    """orientation_decisions.py on ``folder``'s results.csv and transforms.json: the process and its summary."""
    p = _run("orientation_decisions.py", str(folder / "results.csv"), "--transforms", str(folder / "transforms.json"))
    assert p.returncode == 0, p.stderr
    return p, json.loads(p.stdout.strip().splitlines()[-1])


def test_orientation_decisions_counts_the_facing_checks_turns(tmp_path):
    from ifmatch.orient import yaw_rotation

    truth = {f"remeshed/s{i}": yaw_rotation(37.0 * i) for i in range(3)}
    # s0 decided right, s1 decided back to front and turned right by the check, s2 right but turned wrong
    kept = {"remeshed/s0": (truth["remeshed/s0"].T, "search"),
            "remeshed/s1": (truth["remeshed/s1"].T, "turned"),
            "remeshed/s2": (yaw_rotation(180.0) @ truth["remeshed/s2"].T, "turned")}
    _write_orientation_rows(tmp_path, truth, kept)
    p, s = _orientation_summary(tmp_path)
    assert s == {"shapes": 3, "within_30_search": 2, "within_30_kept": 2, "over_90_search": 1, "over_90_kept": 1,
                 "turned": 2, "turned_right": 1, "turned_wrong": 1}
    assert "facing rules replayed" not in p.stdout  # no figures of both facings in these rows


def test_orientation_decisions_splits_the_pairs_by_their_worse_decision(tmp_path):
    from ifmatch.orient import yaw_rotation

    truth = {f"remeshed/s{i}": yaw_rotation(37.0 * i) for i in range(3)}
    # s0 and s1 decided 10 degrees off, s2 back to front: pair s0->s1 in the first group, s1->s2 in the last
    kept = {"remeshed/s0": (yaw_rotation(10.0) @ truth["remeshed/s0"].T, "search"),
            "remeshed/s1": (yaw_rotation(-10.0) @ truth["remeshed/s1"].T, "search"),
            "remeshed/s2": (yaw_rotation(180.0) @ truth["remeshed/s2"].T, "search")}
    run, given = tmp_path / "run", tmp_path / "given"
    run.mkdir(), given.mkdir()
    _write_orientation_rows(run, truth, kept, errors=(5.0, 40.0))
    _write_orientation_rows(given, truth, kept, errors=(4.0, 6.0))
    p = _run("orientation_decisions.py", str(run), "--transforms", str(run / "transforms.json"), "--given",
             str(given / "results.csv"))
    assert p.returncode == 0, p.stderr
    groups = json.loads(p.stdout.strip().splitlines()[-1])["pair_groups"]
    assert [g["pairs"] for g in groups] == [1, 0, 1] and all(g["of"] == 2 for g in groups)
    assert groups[0]["mean"] == 5.0 and groups[0]["mean_given"] == 4.0 and groups[0]["adds_to_mean"] == 0.5
    assert groups[2]["mean"] == 40.0 and groups[2]["adds_to_mean"] == 17.0 and groups[1]["adds_to_mean"] == 0.0
    assert _run("orientation_decisions.py", str(run), "--transforms", str(run / "transforms.json"), "--given",
                str(tmp_path / "nowhere")).returncode == 2


def test_orientation_decisions_replays_each_facing_rule(tmp_path):
    from ifmatch.orient import yaw_rotation

    truth = {f"remeshed/s{i}": yaw_rotation(37.0 * i) for i in range(3)}
    # (kept rotation, kept, chamfer [search, turned], unexplained [search, turned]); the search was right for
    # s0 and s2 and back to front for s1
    kept = {"remeshed/s0": (truth["remeshed/s0"].T, "search", [1.0, 2.0], [0.3, 0.1]),
            "remeshed/s1": (truth["remeshed/s1"].T, "turned", [2.0, 1.0], [0.1, 0.3]),
            "remeshed/s2": (yaw_rotation(180.0) @ truth["remeshed/s2"].T, "turned", [2.0, 1.0], [0.1, 0.2])}
    _write_orientation_rows(tmp_path, truth, kept)
    p = _run("orientation_decisions.py", str(tmp_path / "results.csv"), "--transforms",
             str(tmp_path / "transforms.json"))
    assert p.returncode == 0, p.stderr
    # chamfer keeps: s0 search (right), s1 turned (right), s2 turned (wrong); unexplained: s0 turned (wrong),
    # s1 search (wrong), s2 search (right)
    assert "chamfer: 1 of 3 back to front" in p.stdout and "unexplained: 2 of 3 back to front" in p.stdout


def test_orientation_decisions_reads_every_checked_frame_of_the_survivors(tmp_path):
    import csv as csv_

    import numpy as np

    from ifmatch.orient import yaw_rotation

    truth = {f"remeshed/s{i}": yaw_rotation(37.0 * i) for i in range(3)}
    (tmp_path / "transforms.json").write_text(json.dumps({k: {"rotation": v.tolist()} for k, v in truth.items()}))
    rot = lambda R: " ".join(f"{x:.9f}" for x in np.ravel(R))  # noqa: E731
    # each shape: (frame -> (rotation, chamfer, unexplained)), frame kept. s0: the search 150 deg off, a survivor
    # 10 deg off kept; s1: the search right and kept; s2: the search right, a survivor 100 deg off kept (wrong)
    shapes = {
        "s0": ({"search": (yaw_rotation(150.0) @ truth["remeshed/s0"].T, 1.0, 0.3),
                "survivor1": (yaw_rotation(10.0) @ truth["remeshed/s0"].T, 2.0, 0.1)}, "survivor1"),
        "s1": ({"search": (truth["remeshed/s1"].T, 1.0, 0.1), "turned": (yaw_rotation(180.0) @ truth["remeshed/s1"].T,
                                                                         2.0, 0.2)}, "search"),
        "s2": ({"search": (truth["remeshed/s2"].T, 1.0, 0.2), "turned": (yaw_rotation(180.0) @ truth["remeshed/s2"].T,
                                                                         3.0, 0.3),
                "survivor1": (yaw_rotation(100.0) @ truth["remeshed/s2"].T, 2.0, 0.1)}, "survivor1")}
    cols = sorted({f"quality_{side}_facing_{g}_{n}" for side in ("source", "target") for fr, _ in shapes.values()
                   for n in fr for g in ("chamfer", "unexplained", "rotation")})
    fields = ["variant", "method", "status", "source", "target", "quality_source_rotation", "quality_target_rotation",
              "quality_source_facing_kept", "quality_target_facing_kept"] + cols
    with open(tmp_path / "results.csv", "w", newline="") as f:
        w = csv_.DictWriter(f, fieldnames=fields)
        w.writeheader()
        for a, b in (("s0", "s1"), ("s1", "s2")):
            row = {"variant": "remeshed", "method": "ifmatch", "status": "ok", "source": a, "target": b}
            for side, n in (("source", a), ("target", b)):
                frames, kept = shapes[n]
                row[f"quality_{side}_rotation"] = rot(frames[kept][0])
                row[f"quality_{side}_facing_kept"] = kept
                for name, (R, c, u) in frames.items():
                    row[f"quality_{side}_facing_rotation_{name}"] = rot(R)
                    row[f"quality_{side}_facing_chamfer_{name}"] = c
                    row[f"quality_{side}_facing_unexplained_{name}"] = u
            w.writerow(row)
    p, s = _orientation_summary(tmp_path)
    assert s == {"shapes": 3, "within_30_search": 2, "within_30_kept": 2, "over_90_search": 1, "over_90_kept": 1,
                 "turned": 2, "turned_right": 1, "turned_wrong": 1}
    assert "| remeshed/s2 | survivor1 | 0 | 100 | search 0, turned 180, survivor1 100 |" in p.stdout
    # replayed over every checked frame: chamfer keeps each search (s0 wrong); unexplained the lowest share
    # (s0 right, s1 right, s2 wrong)
    assert "chamfer: 1 of 3 back to front, 2 within 30 deg" in p.stdout
    assert "unexplained: 1 of 3 back to front, 2 within 30 deg" in p.stdout


def test_compare_training_logs_means_each_window_and_term(tmp_path):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    a.write_text("\n".join(json.dumps({"step": s, "total": 10.0, "surf": 1.0}) for s in range(10, 210, 10)) + "\n")
    # b: twice a's surf in the second window, a line cut by a kill at the end
    b.write_text("\n".join(json.dumps({"step": s, "total": 10.0, "surf": 1.0 if s <= 100 else 2.0})
                           for s in range(10, 210, 10)) + '\n{"step": 21')
    p = _run("compare_training_logs.py", str(a), str(b), "--window", "100", "--terms", "total,surf")
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s["windows"] == 2 and s["last_window"] == 200
    assert s["last_ratio"] == {"total": 1.0, "surf": 2.0} and s["mean_ratio"]["surf"] == 1.5
    assert "| 101-200 | surf | 1 | 2 | 2.000 |" in p.stdout
    assert _run("compare_training_logs.py", str(a), str(tmp_path / "none.jsonl")).returncode == 2
    one = _run("compare_training_logs.py", str(a), str(b), "--labels", "base")  # one name: refused, not filled in
    assert one.returncode == 2 and "two names" in one.stderr


@pytest.mark.parametrize("script", ["speed_knobs.sh", "training_speed.sh"])
def test_every_ifmatch_command_of_the_speed_recipes_parses(script):
    """Their ifmatch commands with the shell variables filled in and the per-setting arrays left empty."""
    values = {"OUT": "results/x", "OW": "data/open_world", "DATA": "data/humans_cpu", "NAME": "default", "M": "base",
              "split": "test", "P": "48", "SUFFIX": "", "cfg": "default"}
    assert _recipe_commands_parse(script, values) >= 1
