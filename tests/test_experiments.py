"""Tests for ifmatch.studies.experiments: the ablation table as data, a tiny ablation run, sweeps on a fake matcher."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from _fixtures import humans_dir, quick_run, train_set  # noqa: F401  (session fixtures: anny bodies, a quick model)
from ifmatch.studies import experiments as ex
from ifmatch.config import LOSS_WEIGHTS, apply_overrides, get_preset
from ifmatch.errors import InputError

PAPER = {  # supplementary ablation table: (SHREC'19, FAUST)
    "ours": (6.5, 2.6), "wo_sdfnet": (11.6, 14.8), "wo_field_reg": (7.3, 4.9), "tr_te_wo_sdr": (7.5, 3.7),
    "te_wo_sdr": (6.8, 3.6), "wo_surf": (17.0, 26.8), "wo_chamfer": (10.8, 5.0),
}


def test_every_paper_ablation_is_present_with_its_numbers():
    assert set(ex.PAPER_ABLATIONS) == set(PAPER)
    for n, (s, f) in PAPER.items():
        a = ex.ABLATIONS[n]
        assert (a.paper_shrec19, a.paper_faust) == (s, f)
        assert a.kind == "paper" and a.description
    for n in ("sdr_kernel_linear", "volume_displacement", "def_activation_sine", "loss_upstream",
              "test_time_dropout"):
        assert ex.ABLATIONS[n].kind == "fidelity"


def test_ablation_switches_are_the_papers():
    A = ex.ABLATIONS
    assert A["ours"].train_overrides == () and A["ours"].infer_overrides == ()
    assert "model.use_sdfnet=false" in A["wo_sdfnet"].train_overrides
    assert set(A["wo_field_reg"].train_overrides) == {"loss.sdr=0", "loss.smooth=0", "loss.vol=0"}
    assert "infer.use_sdr=false" in A["wo_field_reg"].infer_overrides
    assert A["tr_te_wo_sdr"].train_overrides == ("loss.sdr=0",)
    assert A["tr_te_wo_sdr"].infer_overrides == ("infer.use_sdr=false",)
    assert A["te_wo_sdr"].train_overrides == () and A["te_wo_sdr"].infer_overrides == ("infer.use_sdr=false",)
    assert A["wo_surf"].train_overrides == ("loss.surf=0",)
    assert A["wo_chamfer"].infer_overrides == ("infer.stage2_steps=0",)


@pytest.mark.parametrize("name", list(ex.ABLATIONS))
def test_overrides_are_valid_for_the_quick_preset(name):
    a = ex.ABLATIONS[name]
    cfg = ex.ablation_config(name, "quick")
    apply_overrides(cfg, list(a.infer_overrides))  # test-time overrides apply to the trained config
    assert cfg.name == "quick"


def test_upstream_loss_ablation_sets_every_upstream_field():
    cfg = ex.ablation_config("loss_upstream", "quick")
    for k, v in LOSS_WEIGHTS["upstream"].items():
        assert getattr(cfg.loss, k) == v, k


def test_fidelity_switches_change_what_they_say():
    assert ex.ablation_config("sdr_kernel_linear").loss.sdr_kernel == "linear"
    assert ex.ablation_config("volume_displacement").loss.volume_form == "displacement"
    assert ex.ablation_config("def_activation_sine").model.def_activation == "sine"
    cfg = apply_overrides(ex.ablation_config("test_time_dropout"), list(ex.ABLATIONS["test_time_dropout"].infer_overrides))
    assert cfg.model.test_time_dropout


def test_shared_trainings_are_deduplicated():
    groups = ex.training_groups(preset="quick")
    shared = [sorted(m) for m in groups.values() if len(m) > 1]
    assert sorted(["ours", "te_wo_sdr", "wo_chamfer", "test_time_dropout"]) in shared
    assert len(groups) == len(ex.ABLATIONS) - 3
    # trainings differing in their overrides get different keys; budgets go into the key too
    assert ex.train_key("ours") != ex.train_key("tr_te_wo_sdr")
    assert ex.train_key("ours") != ex.train_key("ours", extra_train_overrides=["train.max_steps=3"])
    assert ex.train_key("te_wo_sdr") == ex.train_key("ours")
    with pytest.raises(InputError):
        ex.training_groups(["ours", "ours"])
    with pytest.raises(InputError):
        ex.train_key("no_such_ablation")


def test_extra_overrides_never_undo_the_ablation():
    cfg = ex.ablation_config("tr_te_wo_sdr", "quick", ["loss.sdr=50"])
    assert cfg.loss.sdr == 0.0


def _table(errs):
    return [{"name": n, "err_mean": e} for n, e in errs.items()]


def test_check_orderings_on_the_papers_own_numbers_all_hold():
    for col in (0, 1):
        res = ex.check_orderings(_table({n: v[col] for n, v in PAPER.items()}))
        assert res and all(r["holds"] for r in res), [r["claim"] for r in res if not r["holds"]]
    rev = ex.check_orderings(_table({n: -v[0] for n, v in PAPER.items()}))
    assert not any(r["holds"] for r in rev if "ours has the lowest" in r["claim"] or "worst" in r["claim"])


def test_check_orderings_skips_claims_without_their_ablations():
    res = ex.check_orderings(_table({"ours": 1.0, "wo_surf": 2.0, "wo_chamfer": float("nan")}))
    claims = {r["claim"] for r in res}
    assert "w/o L_surf is worse than ours" in claims
    assert not any("Chamfer" in c for c in claims)


# ----------------------------------------------------------------------------------------------------------
# a tiny real run
# ----------------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def tiny_bench(humans_dir, tmp_path_factory):  # noqa: F811
    from ifmatch.data.corrupt import make_variants

    d = tmp_path_factory.mktemp("exp_bench")
    make_variants(humans_dir, d, 0, variants=["noisy_cloud"], noisy_cloud={"n_points": 400})
    return d


TINY_TRAIN = ["train.max_steps=4", "train.max_minutes=none", "train.checkpoint_every=100"]
TINY_INFER = ["infer.stage1_steps=3", "infer.stage2_steps=3", "infer.n_points=128", "infer.retrieval_points=64"]


@pytest.mark.slow
def test_run_ablations_tiny(humans_dir, tiny_bench, tmp_path):  # noqa: F811
    out = tmp_path / "abl"
    names = ["ours", "wo_chamfer", "tr_te_wo_sdr"]
    kw = dict(preset="quick", names=names, extra_train_overrides=TINY_TRAIN, progress=False,
              variants=["noisy_cloud"], extra_infer_overrides=TINY_INFER)
    table = ex.run_ablations(humans_dir, tiny_bench, out, **kw)
    assert [r["name"] for r in table] == names
    for r in table:
        assert np.isfinite(r["err_noisy_cloud"]) and r["err_noisy_cloud"] >= 0
        assert r["paper_faust"] == ex.ABLATIONS[r["name"]].paper_faust
    # two distinct trainings (ours and wo_chamfer share one)
    assert table[0]["train_key"] == table[1]["train_key"] != table[2]["train_key"]
    runs = [p for p in out.iterdir() if (p / "last.pt").is_file()]
    assert len(runs) == 2 and all((p / ex.DONE_FILE).is_file() for p in runs)
    md = (out / "ablations.md").read_text()
    assert "w/o Opt (Chamfer)" in md and "10.8" in md
    with open(out / "ablations.csv") as fh:
        rows = list(csv.reader(fh))
    assert len(rows) == 1 + len(names)
    assert ex.read_ablation_table(out)[2]["name"] == "tr_te_wo_sdr"
    # resumable: a second call reuses both finished checkpoints
    mtimes = {p: (p / "last.pt").stat().st_mtime_ns for p in runs}
    again = ex.run_ablations(humans_dir, tiny_bench, out, **kw)
    assert all(r["reused"] for r in again)
    assert all((p / "last.pt").stat().st_mtime_ns == t for p, t in mtimes.items())
    # the supplementary figure from the same checkpoints
    import matplotlib

    matplotlib.use("Agg")
    from ifmatch.data.io import load_shape

    test_name = json.loads((humans_dir / "split.json").read_text())["test"][0]
    shape = load_shape(humans_dir / "meshes" / f"{test_name}.ply")
    fig, deformed = ex.render_template_per_ablation(out, shape, names=names[:2], extra_train_overrides=TINY_TRAIN,
                                                    extra_infer_overrides=TINY_INFER, window_size=(64, 96))
    assert set(deformed) == set(names[:2]) and all(np.isfinite(v).all() for v in deformed.values())
    assert len(fig.axes) >= 3


# ----------------------------------------------------------------------------------------------------------
# sweeps on fake matchers
# ----------------------------------------------------------------------------------------------------------
def test_clutter_and_noise_sweeps_on_fake_matchers(humans_dir, tmp_path):  # noqa: F811
    from ifmatch.eval.baselines import euclidean_nn

    def constant(src, tgt):
        return np.zeros(src.n_vertices, dtype=np.int64)

    root = tmp_path / "clutter"
    res = ex.clutter_sweep({"euclidean": euclidean_nn, "constant": constant}, humans_dir, fractions=(0.1, 0.3),
                           out_dir=root, fixed={"n_points": 300})
    assert res["levels"] == [0.1, 0.3] and res["param"] == "fraction"
    for m in ("euclidean", "constant"):
        assert len(res["errors"][m]) == 2 and all(np.isfinite(res["errors"][m]))
    assert all(c > e for c, e in zip(res["errors"]["constant"], res["errors"]["euclidean"]))
    assert (root / "clutter_fraction_0.3" / "results" / "table.md").is_file()

    nres = ex.noise_sweep({"euclidean": euclidean_nn}, humans_dir, sigmas=(0.005, 0.05), out_dir=tmp_path / "noise",
                          fixed={"n_points": 300})
    assert nres["variant"] == "outliers_noise" and nres["param"] == "noise_sigma"
    e = nres["errors"]["euclidean"]
    assert len(e) == 2 and all(np.isfinite(e)) and e[1] > e[0]  # more noise, worse nearest neighbours
    tmp = ex.noise_sweep({"constant": constant}, humans_dir, sigmas=(0.01, 0.05), variant="noisy_cloud",
                         fixed={"n_points": 200})
    assert tmp["out_dir"] is None and len(tmp["errors"]["constant"]) == 2
    with pytest.raises(InputError):
        ex.noise_sweep({"c": constant}, humans_dir, variant="remeshed")
    with pytest.raises(InputError):
        ex.level_sweep({"c": constant}, humans_dir, "clutter", "fraction", [])


@pytest.mark.slow
def test_run_sweeps_writes_table_figures_and_reuses_fits(humans_dir, quick_run, tmp_path):  # noqa: F811
    out = tmp_path / "sw"
    kw = dict(n_bodies=2, sigmas=(0.01, 0.05), fractions=(0.1,), fixed={"n_points": 200},
              extra_infer_overrides=TINY_INFER, progress=False)
    res = ex.run_sweeps(humans_dir, out, quick_run["ckpt"], surface_only_checkpoint=quick_run["ckpt"], **kw)
    assert set(res["noise"]["errors"]) == {"ifmatch", "surface_only", "euclidean"}
    assert res["noise"]["levels"] == [0.01, 0.05] and res["clutter"]["levels"] == [0.1]
    assert all(np.isfinite(y) for r in (res["noise"], res["clutter"]) for ys in r["errors"].values() for y in ys)
    for f in ("sweeps.json", "sweeps.md", "noise_sweep.png", "clutter_sweep.png"):
        assert (out / f).is_file(), f
    md = (out / "sweeps.md").read_text()
    assert "clutter 10%" in md and "noise sigma 0.05" in md
    n_fits = len(list((out / "fits").rglob("*.npz")))
    assert n_fits > 0
    again = ex.run_sweeps(humans_dir, out, quick_run["ckpt"], **kw)  # cached fits: same numbers, no new fit
    assert again["noise"]["errors"]["ifmatch"] == pytest.approx(res["noise"]["errors"]["ifmatch"])
    assert len(list((out / "fits").rglob("*.npz"))) == n_fits
    with pytest.raises(InputError, match="n_bodies"):
        ex.run_sweeps(humans_dir, out, quick_run["ckpt"], n_bodies=99)


def test_training_size_sweep_rejects_too_large_sizes(humans_dir, tmp_path):  # noqa: F811
    with pytest.raises(InputError, match="training bodies"):
        ex.training_size_sweep(humans_dir, tmp_path, tmp_path / "o", sizes=(1000,), preset="quick")
    with pytest.raises(InputError):
        ex.training_size_sweep(humans_dir, tmp_path, tmp_path / "o", sizes=(2,), methods=("zoomout",))


@pytest.mark.slow
def test_training_size_sweep_tiny(humans_dir, tiny_bench, tmp_path, monkeypatch):  # noqa: F811
    out = tmp_path / "ts"
    kw = dict(preset="quick", variants=["noisy_cloud"], extra_train_overrides=TINY_TRAIN,
              extra_infer_overrides=TINY_INFER, progress=False)
    written = []
    real_write = ex.write_training_size
    monkeypatch.setattr(ex, "write_training_size",
                        lambda r, o, *a: written.append(list(r["sizes"])) or real_write(r, o, *a))
    res = ex.training_size_sweep(humans_dir, tiny_bench, out, sizes=(2, 4), **kw)
    assert written == [[2], [2, 4]]  # rewritten after each size
    for m in ("ifmatch", "surface_only"):
        assert len(res["errors"]["noisy_cloud"][m]) == 2
        assert all(np.isfinite(res["errors"]["noisy_cloud"][m]))
    assert (out / "training_size.md").is_file() and (out / "training_size.png").is_file()
    assert len(ex.plot_training_size(res).axes) == 1
    assert len(list(out.glob("n*/*/last.pt"))) == 4
    again = ex.training_size_sweep(humans_dir, tiny_bench, out, sizes=(2,), **kw)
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
    merged = ex.merge_training_size([_ts_result([1000, 2000], "data/big"), _ts_result([500, 100])])
    assert merged["sizes"] == [100, 500, 1000, 2000]
    assert merged["errors"]["remeshed"]["ifmatch"] == [100.0, 500.0, 1000.0, 2000.0]
    assert merged["errors"]["remeshed"]["surface_only"] == [100.5, 500.5, 1000.5, 2000.5]
    assert merged["data_dirs"] == ["unrecorded", "unrecorded", "data/big", "data/big"]
    ex.write_training_size(merged, tmp_path, notes=["a note"])
    md = (tmp_path / "training_size.md").read_text()
    assert "| 2000 | 2000.00 | 2000.50 |" in md and "a note" in md and "2000: data/big" in md
    assert json.loads((tmp_path / "training_size.json").read_text())["sizes"] == [100, 500, 1000, 2000]
    assert (tmp_path / "training_size.png").stat().st_size > 0


def test_merge_training_size_refuses_mismatched_results():
    with pytest.raises(InputError, match="twice"):
        ex.merge_training_size([_ts_result([100]), _ts_result([100, 500])])
    with pytest.raises(InputError, match="seed"):
        ex.merge_training_size([_ts_result([100]), _ts_result([500], seed=1)])
    with pytest.raises(InputError, match="no results"):
        ex.merge_training_size([])


def test_sweep_plots_draw_one_line_per_method():
    noise = {"levels": [0.005, 0.01, 0.05], "errors": {"ifmatch": [1.0, 2.0, 3.0], "euclidean": [9.0, 9.0, 9.5]}}
    fig, ax = ex.plot_noise_sweep(noise)
    assert len(ax.get_lines()) == 2 and ax.get_xscale() == "log" and "sigma" in ax.get_xlabel()
    clutter = {"levels": [0.1, 0.2], "errors": {"ifmatch": [4.0, 5.0]}}
    fig, ax = ex.plot_clutter_sweep(clutter)
    assert list(ax.get_lines()[0].get_xdata()) == [10.0, 20.0] and "%" in ax.get_xlabel()


def test_cli_parser_builds():
    import argparse

    p = argparse.ArgumentParser()
    ex.add_cli(p.add_subparsers())
    args = p.parse_args(["experiments", "ablations", "--data", "d", "--bench", "b", "--out", "o", "--names",
                         "ours,wo_surf", "--preset", "quick"])
    assert args.func is ex._cli_ablations and args.names == "ours,wo_surf"
    args = p.parse_args(["experiments", "training-size", "--data", "d", "--bench", "b", "--out", "o", "--clean", "c"])
    assert args.func is ex._cli_training_size and str(args.clean) == "c"
    args = p.parse_args(["experiments", "sweeps", "--data", "d", "--out", "o", "--bodies", "3"])
    assert args.func is ex._cli_sweeps and args.bodies == 3 and args.checkpoint is None
