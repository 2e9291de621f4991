"""Tests for ifmatch.studies.training_size: the sweep (tiny, resumable), merging results, the table and figure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _fixtures import humans_dir, quick_run, train_set  # noqa: F401  (session fixtures: anny bodies, a quick model)
from _studies import TINY_INFER, TINY_TRAIN, tiny_bench  # noqa: F401
from ifmatch.errors import InputError
from ifmatch.studies import training_size as ts


def test_training_size_sweep_rejects_too_large_sizes(humans_dir, tmp_path):  # noqa: F811
    with pytest.raises(InputError, match="training bodies"):
        ts.training_size_sweep(humans_dir, tmp_path, tmp_path / "o", sizes=(1000,), preset="quick")
    with pytest.raises(InputError):
        ts.training_size_sweep(humans_dir, tmp_path, tmp_path / "o", sizes=(2,), methods=("zoomout",))


@pytest.mark.slow
def test_training_size_sweep_tiny(humans_dir, tiny_bench, tmp_path, monkeypatch):  # noqa: F811
    out = tmp_path / "ts"
    kw = dict(preset="quick", variants=["noisy_cloud"], extra_train_overrides=TINY_TRAIN,
              extra_infer_overrides=TINY_INFER, progress=False)
    written = []
    real_write = ts.write_training_size
    monkeypatch.setattr(ts, "write_training_size",
                        lambda r, o, *a: written.append(list(r["sizes"])) or real_write(r, o, *a))
    res = ts.training_size_sweep(humans_dir, tiny_bench, out, sizes=(2, 4), **kw)
    assert written == [[2], [2, 4]]  # rewritten after each size
    for m in ("ifmatch", "surface_only"):
        assert len(res["errors"]["noisy_cloud"][m]) == 2
        assert all(np.isfinite(res["errors"]["noisy_cloud"][m]))
    assert (out / "training_size.md").is_file() and (out / "training_size.png").is_file()
    assert len(ts.plot_training_size(res).axes) == 1
    assert len(list(out.glob("n*/*/last.pt"))) == 4
    again = ts.training_size_sweep(humans_dir, tiny_bench, out, sizes=(2,), **kw)
    assert again["errors"]["noisy_cloud"]["ifmatch"][0] == pytest.approx(res["errors"]["noisy_cloud"]["ifmatch"][0])


def _ts_result(sizes, data_dir=None, **kw):
    r = {"sizes": list(sizes), "variants": ["remeshed"], "methods": ["ifmatch", "surface_only"], "preset": "cpu",
         "seed": 0,
         "errors": {"remeshed": {"ifmatch": [float(n) for n in sizes], "surface_only": [n + 0.5 for n in sizes]}},
         "train_seconds": {"ifmatch": [1.0] * len(sizes), "surface_only": [2.0] * len(sizes)}}
    if data_dir:
        r["data_dirs"] = [data_dir] * len(sizes)
    return {**r, **kw}


def test_merge_training_size_sorts_sizes_and_keeps_provenance(tmp_path):
    merged = ts.merge_training_size([_ts_result([1000, 2000], "data/big"), _ts_result([500, 100])])
    assert merged["sizes"] == [100, 500, 1000, 2000]
    assert merged["errors"]["remeshed"]["ifmatch"] == [100.0, 500.0, 1000.0, 2000.0]
    assert merged["errors"]["remeshed"]["surface_only"] == [100.5, 500.5, 1000.5, 2000.5]
    assert merged["data_dirs"] == ["unrecorded", "unrecorded", "data/big", "data/big"]
    ts.write_training_size(merged, tmp_path, notes=["a note"])
    md = (tmp_path / "training_size.md").read_text()
    assert "| 2000 | 2000.00 | 2000.50 |" in md and "a note" in md and "2000: data/big" in md
    assert json.loads((tmp_path / "training_size.json").read_text())["sizes"] == [100, 500, 1000, 2000]
    assert (tmp_path / "training_size.png").stat().st_size > 0


def test_merge_training_size_refuses_mismatched_results():
    with pytest.raises(InputError, match="twice"):
        ts.merge_training_size([_ts_result([100]), _ts_result([100, 500])])
    with pytest.raises(InputError, match="seed"):
        ts.merge_training_size([_ts_result([100]), _ts_result([500], seed=1)])
    with pytest.raises(InputError, match="no results"):
        ts.merge_training_size([])
