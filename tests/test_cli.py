"""The command line: every registered subcommand has --help, and errors are one line with exit code 2."""

import subprocess
import sys

import pytest

from ifmatch.cli import build_parser, main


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


@pytest.mark.parametrize("words", _subcommands(), ids=lambda w: " ".join(w))
def test_help_of_every_subcommand(words, capsys):
    with pytest.raises(SystemExit) as e:
        main([*words, "--help"])
    assert e.value.code == 0
    assert "usage: ifmatch" in capsys.readouterr().out


def test_python_dash_m_and_version():
    r = subprocess.run([sys.executable, "-m", "ifmatch", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("ifmatch ")


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2
