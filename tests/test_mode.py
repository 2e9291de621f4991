import subprocess
import sys

import pytest

from ifmatch.errors import InputError
from ifmatch.mode import ModeError, banner, explicitly_quick, is_quick, parse_mode
from tests._fixtures import subprocess_env


@pytest.mark.parametrize("raw,expected", [(None, "quick"), ("", "quick"), ("  ", "quick"), ("quick", "quick"),
                                          (" QUICK ", "quick"), ("full", "full"), ("Full", "full")])
def test_parse_mode_accepts(raw, expected):
    assert parse_mode(raw) == expected


@pytest.mark.parametrize("raw", ["false", "0", "1", "yes", "quik", "true", "paper"])
def test_parse_mode_rejects_anything_else(raw):
    with pytest.raises(InputError, match="IFMATCH_MODE"):
        parse_mode(raw)


def test_unset_means_quick_for_notebooks_but_not_for_library_sizes(monkeypatch):
    monkeypatch.delenv("IFMATCH_MODE", raising=False)
    assert is_quick() and "QUICK" in banner()
    assert not explicitly_quick()  # `ifmatch preprocess` keeps the paper's sizes when nothing is set
    monkeypatch.setenv("IFMATCH_MODE", "quick")
    assert is_quick() and explicitly_quick()
    monkeypatch.setenv("IFMATCH_MODE", "full")
    assert not is_quick() and not explicitly_quick() and "FULL" in banner()
    monkeypatch.setenv("IFMATCH_MODE", "CI")
    with pytest.raises(ModeError):
        is_quick()
    with pytest.raises(ModeError):
        explicitly_quick()


def test_bad_mode_renders_as_one_line_in_ipython(capsys, monkeypatch):
    # IPython calls _render_traceback_ instead of printing a traceback: what a notebook cell shows
    from IPython.core.interactiveshell import InteractiveShell

    monkeypatch.setenv("IFMATCH_MODE", "quik")  # restored after the test (the shell shares this process)
    shell = InteractiveShell.instance()
    shell.run_cell("import ifmatch.mode\nifmatch.mode.banner()")
    shown = [line for line in capsys.readouterr().out.splitlines() if line.strip()]
    assert shown == ["ModeError: IFMATCH_MODE must be 'quick' or 'full' (unset means quick), got 'quik'"], shown


# --version and --help still answer under a bad mode (tests/test_cli.py); every command stops with one line
@pytest.mark.parametrize("args", [["match", "a.ply", "b.ply", "--out", "m.txt"], ["data", "humans", "--out", "x"]])
def test_bad_mode_is_one_line_on_every_command(args):
    env = {**subprocess_env(), "IFMATCH_MODE": "quik"}
    p = subprocess.run([sys.executable, "-m", "ifmatch", *args], capture_output=True, text=True, env=env,
                       timeout=1800)
    assert p.returncode == 2
    assert p.stderr.strip().splitlines() == [
        "ifmatch: error: IFMATCH_MODE must be 'quick' or 'full' (unset means quick), got 'quik'"], p.stderr
    assert "Traceback" not in p.stdout + p.stderr
