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


def test_the_shipped_demo_bodies():
    # written by demo.write_demo_bodies() (make_humans, seed 1000, full topology); checked equal to a fresh
    # make_humans run when it was written (a test of that would build anny's full-topology cache: minutes)
    import numpy as np

    from ifmatch.data.sdf import check_mesh

    with np.load(demo.DEMO_BODIES) as z:
        assert list(z["names"]) == ["tr_reg_001", "tr_reg_002"]
        assert int(z["seed"]) == demo.DEMO_SEED and str(z["topology"]) == demo.DEMO_TOPOLOGY
        v, f = z["vertices"], z["faces"]
    assert v.shape == (2, 13348, 3) and v.dtype == np.float64 and f.shape == (26692, 3)
    for i in range(2):
        check_mesh(v[i], f, "demo body")
    assert np.abs(v[0] - v[1]).mean() > 0.01  # two different bodies (metres)
    assert 1.4 < np.ptp(v[0][:, 1]) < 2.1  # upright (Y up), human height


def test_default_pair_needs_no_anny(tmp_path, monkeypatch):
    monkeypatch.setattr(demo, "make_humans", lambda *a, **k: (_ for _ in ()).throw(AssertionError("anny called")))
    names, src, tgt, origin = demo._demo_pair(tmp_path, demo.DEMO_SEED, demo.DEMO_TOPOLOGY)
    assert names == ["tr_reg_001", "tr_reg_002"] and "shipped" in origin
    assert src.faces is not None and len(src.vertices) == len(tgt.vertices) == 13348
    with pytest.raises(AssertionError, match="anny called"):
        demo._demo_pair(tmp_path, 7, demo.DEMO_TOPOLOGY)  # another seed makes new bodies
