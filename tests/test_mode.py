import pytest

from ifmatch.errors import InputError
from ifmatch.mode import banner, is_quick, parse_mode


@pytest.mark.parametrize("raw,expected", [(None, "full"), ("", "full"), ("quick", "quick"), (" QUICK ", "quick"), ("full", "full")])
def test_parse_mode_accepts(raw, expected):
    assert parse_mode(raw) == expected


@pytest.mark.parametrize("raw", ["false", "0", "1", "yes", "quik", "true"])
def test_parse_mode_rejects_anything_else(raw):
    with pytest.raises(InputError, match="IFMATCH_MODE"):
        parse_mode(raw)


def test_env_drives_mode(monkeypatch):
    monkeypatch.setenv("IFMATCH_MODE", "quick")
    assert is_quick() and "QUICK" in banner()
    monkeypatch.setenv("IFMATCH_MODE", "full")
    assert not is_quick() and "FULL" in banner()
    monkeypatch.setenv("IFMATCH_MODE", "CI")
    with pytest.raises(InputError):
        is_quick()
