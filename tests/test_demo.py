"""``ifmatch demo`` uses the shipped model only: it never trains a stand-in, and bad input is one line."""

import pytest

from ifmatch import cli, paths
from ifmatch.errors import InputError
from ifmatch.studies import demo


def test_without_the_shipped_model_it_stops_before_doing_anything(tmp_path, monkeypatch):
    monkeypatch.setattr(paths, "ASSETS_DIR", tmp_path / "no_assets")  # what default_checkpoint looks in
    out = tmp_path / "demo"
    with pytest.raises(InputError, match="no shipped model"):
        demo.run_demo(out)
    assert not out.exists()  # no bodies made, no model trained


def test_cli_errors_are_one_line(tmp_path, capsys, monkeypatch):
    assert cli.main(["demo", "--out", str(tmp_path / "d"), "--variant", "nope"]) == 2
    assert capsys.readouterr().err.strip().startswith("ifmatch: error: unknown variant 'nope'")
    monkeypatch.setattr(paths, "ASSETS_DIR", tmp_path / "no_assets")
    assert cli.main(["demo", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no shipped model" in err[0]
    assert not (tmp_path / "d").exists()


def test_the_stand_in_training_is_gone():
    assert not hasattr(demo, "_stand_in_checkpoint")
    assert "train" not in demo.__dict__ and "load_training_set" not in demo.__dict__
