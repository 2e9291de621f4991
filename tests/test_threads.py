import subprocess
import sys

import pytest
import torch

from ifmatch import cli
from ifmatch.errors import InputError
from ifmatch.threads import DEFAULT_THREADS, configure_threads, parse_threads, requested_threads
from tests._fixtures import subprocess_env


@pytest.fixture
def restore_threads():
    before = torch.get_num_threads()
    yield
    torch.set_num_threads(before)


@pytest.mark.parametrize("raw,expected", [(None, None), ("", None), (" 2 ", 2), ("0", 0), (3, 3), (0, 0)])
def test_parse_threads_accepts(raw, expected):
    assert parse_threads(raw) == expected


@pytest.mark.parametrize("raw", ["two", "-1", -1, "1.5", 1.5, True, "2 threads"])
def test_parse_threads_rejects(raw):
    with pytest.raises(InputError, match="IFMATCH_THREADS"):
        parse_threads(raw)


def test_precedence_argument_then_environment_then_default(monkeypatch):
    monkeypatch.delenv("IFMATCH_THREADS", raising=False)
    assert DEFAULT_THREADS == 1 and requested_threads() == 1
    monkeypatch.setenv("IFMATCH_THREADS", "2")
    assert requested_threads() == 2
    assert requested_threads(3) == 3
    monkeypatch.setenv("IFMATCH_THREADS", "lots")
    with pytest.raises(InputError):
        requested_threads()


def test_configure_threads_sets_torch(monkeypatch, restore_threads):
    monkeypatch.delenv("IFMATCH_THREADS", raising=False)
    torch.set_num_threads(2)
    assert configure_threads() == 1 == torch.get_num_threads()
    assert configure_threads(2) == 2 == torch.get_num_threads()
    monkeypatch.setenv("IFMATCH_THREADS", "1")
    assert configure_threads() == 1
    assert configure_threads(0) == 1  # 0 leaves the count in force


def test_cli_applies_the_global_flag(monkeypatch, restore_threads, tmp_path):
    monkeypatch.delenv("IFMATCH_THREADS", raising=False)
    seen = {}
    parser = cli.build_parser()
    parser.set_defaults(func=lambda args: seen.setdefault("n", torch.get_num_threads()) and 0)
    monkeypatch.setattr(cli, "build_parser", lambda: parser)
    torch.set_num_threads(1)
    assert cli.main(["--threads", "2"]) == 0 and seen["n"] == 2
    seen.clear()
    assert cli.main([]) == 0 and seen["n"] == 1


def test_bad_thread_count_is_one_line():
    env = {**subprocess_env(), "IFMATCH_THREADS": "many"}
    p = subprocess.run([sys.executable, "-m", "ifmatch", "match", "a.ply", "b.ply", "--out", "m.txt"],
                       capture_output=True, text=True, env=env, timeout=1800)
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert p.stderr.strip().splitlines() == [
        "ifmatch: error: IFMATCH_THREADS / --threads must be a non-negative integer, got 'many'"]
