"""``ifmatch experiments {ablations,training-size,sweeps}``: the parsers, and one-line errors for bad values
(found while parsing, or before the first training)."""

from __future__ import annotations

import argparse

import pytest

from _fixtures import humans_dir  # noqa: F401  (session fixture: anny bodies)
from _studies import tiny_bench  # noqa: F401
from ifmatch.cli import ArgumentParser, main
from ifmatch.studies import experiments as ex
from ifmatch.studies.training_size import TRAINING_SIZES


def _parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="ifmatch")
    ex.add_cli(p.add_subparsers())
    return p


def test_cli_parser_builds():
    p = _parser()
    args = p.parse_args(["experiments", "ablations", "--data", "d", "--bench", "b", "--out", "o", "--names",
                         "ours,wo_surf", "--preset", "quick"])
    assert args.func is ex._cli_ablations and args.names == ["ours", "wo_surf"]
    assert args.variants == ["remeshed", "noisy_cloud"] and args.seed == 0 and args.device == "cpu"
    args = p.parse_args(["experiments", "training-size", "--data", "d", "--bench", "b", "--out", "o", "--clean", "c",
                         "--sizes", "4, 8", "--variants", "remeshed"])
    assert args.func is ex._cli_training_size and str(args.clean) == "c" and args.sizes == [4, 8]
    assert args.variants == ["remeshed"]
    args = p.parse_args(["experiments", "training-size", "--data", "d", "--bench", "b", "--out", "o"])
    assert args.sizes == list(TRAINING_SIZES) and args.variants == list(ex.TRAINING_SIZE_VARIANTS)
    args = p.parse_args(["experiments", "sweeps", "--data", "d", "--out", "o", "--bodies", "3"])
    assert args.func is ex._cli_sweeps and args.bodies == 3 and args.checkpoint is None


COMMON = ["--data", "d", "--bench", "b", "--out", "o"]
BAD = [
    (["training-size", *COMMON, "--sizes", "abc"], "--sizes: 'abc' is not a comma-separated list"),
    (["training-size", *COMMON, "--sizes", "100,0"], "--sizes"),
    (["training-size", *COMMON, "--sizes", "100,,500"], "--sizes"),
    (["training-size", *COMMON, "--preset", "nosuch"], "unknown preset 'nosuch'"),
    (["training-size", *COMMON, "--variants", "remeshed,nosuch"], "unknown variant 'nosuch'"),
    (["training-size", *COMMON, "--seed", "-1"], "--seed"),
    (["training-size", *COMMON, "--device", "foo"], "unknown device 'foo'"),
    (["ablations", *COMMON, "--names", "ours,nosuch"], "unknown ablation 'nosuch'"),
    (["ablations", *COMMON, "--names", "ours,ours"], "names the same ablation twice"),
    (["ablations", *COMMON, "--seed", "x"], "--seed"),
    (["sweeps", "--data", "d", "--out", "o", "--bodies", "0"], "--bodies"),
    (["sweeps", "--data", "d", "--out", "o", "--seed", "1.5"], "--seed"),
]


@pytest.mark.parametrize("argv, message", BAD, ids=lambda v: " ".join(v[:1] + v[7:]) if isinstance(v, list) else None)
def test_bad_values_are_one_line_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as e:
        main(["experiments", *argv])
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1 and message in err, err


def test_bad_folders_fail_before_any_training(humans_dir, tiny_bench, tmp_path, capsys):  # noqa: F811
    out = tmp_path / "o"
    assert main(["experiments", "ablations", "--data", str(tmp_path), "--bench", str(tiny_bench),
                 "--out", str(out)]) == 2
    assert "no split.json" in capsys.readouterr().err
    assert main(["experiments", "ablations", "--data", str(humans_dir), "--bench", str(tmp_path),
                 "--out", str(out), "--variants", "noisy_cloud"]) == 2
    assert "variants.json" in capsys.readouterr().err
    # the tiny benchmark has noisy_cloud only; the default variants include remeshed: refused before training
    assert main(["experiments", "ablations", "--data", str(humans_dir), "--bench", str(tiny_bench),
                 "--out", str(out), "--names", "ours", "--preset", "quick"]) == 2
    err = capsys.readouterr().err
    assert "['remeshed'] not in" in err and len(err.strip().splitlines()) == 1
    assert main(["experiments", "training-size", "--data", str(humans_dir), "--bench", str(tiny_bench),
                 "--out", str(out), "--sizes", "2", "--preset", "quick"]) == 2
    assert "not in" in capsys.readouterr().err
    assert not out.exists()  # nothing trained, nothing written
    assert main(["experiments", "ablations", "--data", str(humans_dir), "--bench", str(tiny_bench), "--out",
                 str(out), "--variants", "noisy_cloud", "--set", "garbage", "--preset", "quick"]) == 2
    assert "section.key=value" in capsys.readouterr().err
    assert not out.exists()
