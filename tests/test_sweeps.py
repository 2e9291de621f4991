"""Tests for ifmatch.studies.sweeps: noise and clutter sweeps on fake matchers and on a quick model, the figures."""

from __future__ import annotations

import numpy as np
import pytest

from _fixtures import humans_dir, quick_run, train_set  # noqa: F401  (session fixtures: anny bodies, a quick model)
from _studies import TINY_INFER
from ifmatch.errors import InputError
from ifmatch.eval.baselines import euclidean_nn
from ifmatch.studies import sweeps as sw


def test_clutter_and_noise_sweeps_on_fake_matchers(humans_dir, tmp_path):  # noqa: F811
    def constant(src, tgt):
        return np.zeros(src.n_vertices, dtype=np.int64)

    root = tmp_path / "clutter"
    res = sw.clutter_sweep({"euclidean": euclidean_nn, "constant": constant}, humans_dir, fractions=(0.1, 0.3),
                           out_dir=root, fixed={"n_points": 300})
    assert res["levels"] == [0.1, 0.3] and res["param"] == "fraction"
    for m in ("euclidean", "constant"):
        assert len(res["errors"][m]) == 2 and all(np.isfinite(res["errors"][m]))
    assert all(c > e for c, e in zip(res["errors"]["constant"], res["errors"]["euclidean"]))
    assert (root / "clutter_fraction_0.3" / "results" / "table.md").is_file()

    nres = sw.noise_sweep({"euclidean": euclidean_nn}, humans_dir, sigmas=(0.005, 0.05), out_dir=tmp_path / "noise",
                          fixed={"n_points": 300})
    assert nres["variant"] == "outliers_noise" and nres["param"] == "noise_sigma"
    e = nres["errors"]["euclidean"]
    assert len(e) == 2 and all(np.isfinite(e)) and e[1] > e[0]  # more noise, worse nearest neighbours
    tmp = sw.noise_sweep({"constant": constant}, humans_dir, sigmas=(0.01, 0.05), variant="noisy_cloud",
                         fixed={"n_points": 200})
    assert tmp["out_dir"] is None and len(tmp["errors"]["constant"]) == 2
    with pytest.raises(InputError):
        sw.noise_sweep({"c": constant}, humans_dir, variant="remeshed")
    with pytest.raises(InputError):
        sw.level_sweep({"c": constant}, humans_dir, "clutter", "fraction", [])


@pytest.mark.slow
def test_run_sweeps_writes_table_figures_and_reuses_fits(humans_dir, quick_run, tmp_path):  # noqa: F811
    out = tmp_path / "sw"
    kw = dict(n_bodies=2, sigmas=(0.01, 0.05), fractions=(0.1,), fixed={"n_points": 200},
              extra_infer_overrides=TINY_INFER, progress=False)
    res = sw.run_sweeps(humans_dir, out, quick_run["ckpt"], surface_only_checkpoint=quick_run["ckpt"], **kw)
    assert set(res["noise"]["errors"]) == {"ifmatch", "surface_only", "euclidean"}
    assert res["noise"]["levels"] == [0.01, 0.05] and res["clutter"]["levels"] == [0.1]
    assert all(np.isfinite(y) for r in (res["noise"], res["clutter"]) for ys in r["errors"].values() for y in ys)
    for f in ("sweeps.json", "sweeps.md", "noise_sweep.png", "clutter_sweep.png"):
        assert (out / f).is_file(), f
    md = (out / "sweeps.md").read_text()
    assert "clutter 10%" in md and "noise sigma 0.05" in md
    n_fits = len(list((out / "fits").rglob("*.npz")))
    assert n_fits > 0
    again = sw.run_sweeps(humans_dir, out, quick_run["ckpt"], **kw)  # cached fits: same numbers, no new fit
    assert again["noise"]["errors"]["ifmatch"] == pytest.approx(res["noise"]["errors"]["ifmatch"])
    assert len(list((out / "fits").rglob("*.npz"))) == n_fits
    with pytest.raises(InputError, match="n_bodies"):
        sw.run_sweeps(humans_dir, out, quick_run["ckpt"], n_bodies=99)


def test_sweep_plots_draw_one_line_per_method():
    noise = {"levels": [0.005, 0.01, 0.05], "errors": {"ifmatch": [1.0, 2.0, 3.0], "euclidean": [9.0, 9.0, 9.5]}}
    fig, ax = sw.plot_noise_sweep(noise)
    assert len(ax.get_lines()) == 2 and ax.get_xscale() == "log" and "sigma" in ax.get_xlabel()
    clutter = {"levels": [0.1, 0.2], "errors": {"ifmatch": [4.0, 5.0]}}
    fig, ax = sw.plot_clutter_sweep(clutter)
    assert list(ax.get_lines()[0].get_xdata()) == [10.0, 20.0] and "%" in ax.get_xlabel()
