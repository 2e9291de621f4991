"""The command line: every registered subcommand has --help, errors are one line with exit code 2, and
``--version`` / ``--help`` work even when the commands cannot be registered (a bad ``IFMATCH_MODE``)."""

import argparse
import os
import subprocess
import sys

import pytest

from ifmatch import cli
from ifmatch.cli import build_parser, int_list, main, name_list, nonnegative_int, positive_int, preset_name
from ifmatch.errors import InputError

HANG_GUARD_S = 1800


def _subcommands():
    parser = build_parser()
    out = []
    for action in parser._subparsers._group_actions:
        for name, sub in action.choices.items():
            out.append((name,))
            if sub._subparsers is not None:
                for a in sub._subparsers._group_actions:
                    out.extend((name, n) for n in a.choices)
    return out


def test_every_command_module_registers():
    """No module is skipped silently: each of COMMAND_MODULES adds its commands."""
    words = set(_subcommands())
    assert {("data",), ("data", "humans"), ("data", "variants"), ("preprocess",), ("train",), ("match",),
            ("evaluate",), ("experiments",), ("experiments", "ablations"), ("experiments", "training-size"),
            ("experiments", "sweeps"), ("demo",)} <= words


@pytest.mark.parametrize("words", _subcommands(), ids=lambda w: " ".join(w))
def test_help_of_every_subcommand(words, capsys):
    with pytest.raises(SystemExit) as e:
        main([*words, "--help"])
    assert e.value.code == 0
    assert "usage: ifmatch" in capsys.readouterr().out


def _ifmatch(*argv, mode="quick"):
    env = {**os.environ, "IFMATCH_MODE": mode}
    env.pop("IFMATCH_DEBUG", None)
    return subprocess.run([sys.executable, "-m", "ifmatch", *argv], capture_output=True, text=True, env=env,
                          timeout=HANG_GUARD_S)


def test_python_dash_m_and_version():
    r = _ifmatch("--version")
    assert r.returncode == 0 and r.stdout.startswith("ifmatch ")


def test_version_and_help_survive_a_bad_mode(monkeypatch, capsys):
    r = _ifmatch("--version", mode="qiuck")  # a fresh process: nothing imported before main can catch it
    assert r.returncode == 0 and r.stdout.startswith("ifmatch ") and not r.stderr
    monkeypatch.setenv("IFMATCH_MODE", "qiuck")
    monkeypatch.delenv("IFMATCH_DEBUG", raising=False)
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0 and "usage: ifmatch" in out and "IFMATCH_MODE" in out
    for argv in (["train", "--help"], ["match", "a.ply", "b.ply", "--out", "m.txt"], []):
        assert main(argv) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("ifmatch: error: IFMATCH_MODE") and "'qiuck'" in err[0], argv


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2


@pytest.mark.parametrize("exc", [InputError("bad value\nsecond line"), OSError("disk full"), ValueError("nan")])
def test_errors_while_building_the_parser_are_one_line(exc, monkeypatch, capsys):
    def broken():
        raise exc

    monkeypatch.setattr(cli, "build_parser", broken)
    monkeypatch.delenv("IFMATCH_DEBUG", raising=False)
    assert main(["train"]) == 2
    err = capsys.readouterr().err
    assert err.strip().splitlines() == [f"ifmatch: error: {str(exc).splitlines()[0]}"]
    monkeypatch.setenv("IFMATCH_DEBUG", "1")
    with pytest.raises(type(exc)):
        main(["train"])


def _one_command_parser(func):
    def build():
        p = cli.ArgumentParser(prog="tool")
        p.add_argument("--n", type=positive_int, default=1)
        p.set_defaults(func=func)
        return p

    return build


def test_run_turns_command_errors_into_one_line_but_not_bugs(monkeypatch, capsys):
    monkeypatch.delenv("IFMATCH_DEBUG", raising=False)

    def fails(exc):
        def func(args):
            raise exc

        return func

    assert cli.run(_one_command_parser(fails(InputError("no such file: x.ply"))), [], prog="tool") == 2
    assert capsys.readouterr().err == "tool: error: no such file: x.ply\n"
    assert cli.run(_one_command_parser(fails(PermissionError(13, "Permission denied"))), [], prog="tool") == 2
    assert capsys.readouterr().err.startswith("tool: error: [Errno 13] Permission denied")
    with pytest.raises(ZeroDivisionError):  # a bug keeps its traceback
        cli.run(_one_command_parser(fails(ZeroDivisionError())), [], prog="tool")
    assert cli.run(_one_command_parser(lambda args: args.n + 2), ["--n", "3"], prog="tool") == 5
    with pytest.raises(SystemExit) as e:
        cli.run(_one_command_parser(lambda args: 0), ["--n", "0"], prog="tool")
    assert e.value.code == 2 and capsys.readouterr().err == "tool: error: argument --n: '0' is not a positive integer\n"


def test_argparse_errors_are_one_line(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--no-such-option"])
    err = capsys.readouterr().err
    assert e.value.code == 2 and len(err.strip().splitlines()) == 1 and err.startswith("ifmatch train: error:")


def test_option_types():
    assert positive_int(" 3") == 3 and nonnegative_int("0") == 0 and int_list("100, 500") == [100, 500]
    for f, bad in ((positive_int, "0"), (positive_int, "1.5"), (nonnegative_int, "-1"), (int_list, "abc"),
                   (int_list, "1,,2"), (int_list, "3,-4"), (int_list, ""), (preset_name, "nosuch")):
        with pytest.raises(argparse.ArgumentTypeError):
            f(bad)
    assert preset_name("quick") == "quick" and cli.device("cpu") == "cpu"
    with pytest.raises(argparse.ArgumentTypeError):
        cli.device("foo")
    names = name_list(["a", "b", "c"], "letter")
    assert names("c,a") == ["c", "a"]
    with pytest.raises(argparse.ArgumentTypeError, match="unknown letter 'x'"):
        names("a,x")
    with pytest.raises(argparse.ArgumentTypeError, match="twice"):
        names("a,a")
