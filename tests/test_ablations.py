"""Tests for ifmatch.studies.ablations: the ablation table as data, the paper's orderings, a tiny ablation run."""

from __future__ import annotations

import csv
import json

import matplotlib
import numpy as np
import pytest

from _fixtures import humans_dir, quick_run, train_set  # noqa: F401  (session fixtures: anny bodies, a quick model)
from _studies import TINY_INFER, TINY_TRAIN, tiny_bench  # noqa: F401
from ifmatch.config import LOSS_WEIGHTS, apply_overrides
from ifmatch.data.io import load_shape
from ifmatch.errors import InputError
from ifmatch.studies import ablations as ab
from ifmatch.studies.runs import DONE_FILE

PAPER = {  # supplementary ablation table: (SHREC'19, FAUST)
    "ours": (6.5, 2.6), "wo_sdfnet": (11.6, 14.8), "wo_field_reg": (7.3, 4.9), "tr_te_wo_sdr": (7.5, 3.7),
    "te_wo_sdr": (6.8, 3.6), "wo_surf": (17.0, 26.8), "wo_chamfer": (10.8, 5.0),
}


def test_every_paper_ablation_is_present_with_its_numbers():
    assert set(ab.PAPER_ABLATIONS) == set(PAPER)
    for n, (s, f) in PAPER.items():
        a = ab.ABLATIONS[n]
        assert (a.paper_shrec19, a.paper_faust) == (s, f)
        assert a.kind == "paper" and a.description
    for n in ("sdr_kernel_linear", "volume_displacement", "def_activation_sine", "loss_upstream",
              "test_time_dropout"):
        assert ab.ABLATIONS[n].kind == "fidelity"


def test_ablation_switches_are_the_papers():
    A = ab.ABLATIONS
    assert A["ours"].train_overrides == () and A["ours"].infer_overrides == ()
    assert "model.use_sdfnet=false" in A["wo_sdfnet"].train_overrides
    assert set(A["wo_field_reg"].train_overrides) == {"loss.sdr=0", "loss.smooth=0", "loss.vol=0"}
    assert "infer.use_sdr=false" in A["wo_field_reg"].infer_overrides
    assert A["tr_te_wo_sdr"].train_overrides == ("loss.sdr=0",)
    assert A["tr_te_wo_sdr"].infer_overrides == ("infer.use_sdr=false",)
    assert A["te_wo_sdr"].train_overrides == () and A["te_wo_sdr"].infer_overrides == ("infer.use_sdr=false",)
    assert A["wo_surf"].train_overrides == ("loss.surf=0",)
    assert A["wo_chamfer"].infer_overrides == ("infer.stage2_steps=0",)


@pytest.mark.parametrize("name", list(ab.ABLATIONS))
def test_overrides_are_valid_for_the_quick_preset(name):
    a = ab.ABLATIONS[name]
    cfg = ab.ablation_config(name, "quick")
    apply_overrides(cfg, list(a.infer_overrides))  # test-time overrides apply to the trained config
    assert cfg.name == "quick"


def test_upstream_loss_ablation_sets_every_upstream_field():
    cfg = ab.ablation_config("loss_upstream", "quick")
    for k, v in LOSS_WEIGHTS["upstream"].items():
        assert getattr(cfg.loss, k) == v, k


def test_fidelity_switches_change_what_they_say():
    assert ab.ablation_config("sdr_kernel_linear").loss.sdr_kernel == "linear"
    assert ab.ablation_config("volume_displacement").loss.volume_form == "displacement"
    assert ab.ablation_config("def_activation_sine").model.def_activation == "sine"
    cfg = apply_overrides(ab.ablation_config("test_time_dropout"),
                          list(ab.ABLATIONS["test_time_dropout"].infer_overrides))
    assert cfg.model.test_time_dropout


def test_shared_trainings_are_deduplicated():
    groups = ab.training_groups(preset="quick")
    shared = [sorted(m) for m in groups.values() if len(m) > 1]
    assert sorted(["ours", "te_wo_sdr", "wo_chamfer", "test_time_dropout"]) in shared
    assert len(groups) == len(ab.ABLATIONS) - 3
    # trainings differing in their overrides get different keys; budgets go into the key too
    assert ab.train_key("ours") != ab.train_key("tr_te_wo_sdr")
    assert ab.train_key("ours") != ab.train_key("ours", extra_train_overrides=["train.max_steps=3"])
    assert ab.train_key("te_wo_sdr") == ab.train_key("ours")
    with pytest.raises(InputError):
        ab.training_groups(["ours", "ours"])
    with pytest.raises(InputError):
        ab.train_key("no_such_ablation")


def test_extra_overrides_never_undo_the_ablation():
    cfg = ab.ablation_config("tr_te_wo_sdr", "quick", ["loss.sdr=50"])
    assert cfg.loss.sdr == 0.0


def _table(errs):
    return [{"name": n, "err_mean": e} for n, e in errs.items()]


def test_check_orderings_on_the_papers_own_numbers_all_hold():
    for col in (0, 1):
        res = ab.check_orderings(_table({n: v[col] for n, v in PAPER.items()}))
        assert res and all(r["holds"] for r in res), [r["claim"] for r in res if not r["holds"]]
    rev = ab.check_orderings(_table({n: -v[0] for n, v in PAPER.items()}))
    assert not any(r["holds"] for r in rev if "ours has the lowest" in r["claim"] or "worst" in r["claim"])


def test_check_orderings_skips_claims_without_their_ablations():
    res = ab.check_orderings(_table({"ours": 1.0, "wo_surf": 2.0, "wo_chamfer": float("nan")}))
    claims = {r["claim"] for r in res}
    assert "w/o L_surf is worse than ours" in claims
    assert not any("Chamfer" in c for c in claims)


# ----------------------------------------------------------------------------------------------------------
# a tiny real run
# ----------------------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_run_ablations_tiny(humans_dir, tiny_bench, tmp_path):  # noqa: F811
    out = tmp_path / "abl"
    names = ["ours", "wo_chamfer", "tr_te_wo_sdr"]
    kw = dict(preset="quick", names=names, extra_train_overrides=TINY_TRAIN, progress=False,
              variants=["noisy_cloud"], extra_infer_overrides=TINY_INFER)
    table = ab.run_ablations(humans_dir, tiny_bench, out, **kw)
    assert [r["name"] for r in table] == names
    for r in table:
        assert np.isfinite(r["err_noisy_cloud"]) and r["err_noisy_cloud"] >= 0
        assert r["paper_faust"] == ab.ABLATIONS[r["name"]].paper_faust
    # two distinct trainings (ours and wo_chamfer share one)
    assert table[0]["train_key"] == table[1]["train_key"] != table[2]["train_key"]
    runs = [p for p in out.iterdir() if (p / "last.pt").is_file()]
    assert len(runs) == 2 and all((p / DONE_FILE).is_file() for p in runs)
    md = (out / "ablations.md").read_text()
    assert "w/o Opt (Chamfer)" in md and "10.8" in md
    with open(out / "ablations.csv") as fh:
        rows = list(csv.reader(fh))
    assert len(rows) == 1 + len(names)
    assert ab.read_ablation_table(out)[2]["name"] == "tr_te_wo_sdr"
    # resumable: a second call reuses both finished checkpoints
    mtimes = {p: (p / "last.pt").stat().st_mtime_ns for p in runs}
    again = ab.run_ablations(humans_dir, tiny_bench, out, **kw)
    assert all(r["reused"] for r in again)
    assert all((p / "last.pt").stat().st_mtime_ns == t for p, t in mtimes.items())
    # the supplementary figure from the same checkpoints
    matplotlib.use("Agg")
    test_name = json.loads((humans_dir / "split.json").read_text())["test"][0]
    shape = load_shape(humans_dir / "meshes" / f"{test_name}.ply")
    fig, deformed = ab.render_template_per_ablation(out, shape, names=names[:2], extra_train_overrides=TINY_TRAIN,
                                                    extra_infer_overrides=TINY_INFER, window_size=(64, 96))
    assert set(deformed) == set(names[:2]) and all(np.isfinite(v).all() for v in deformed.values())
    assert len(fig.axes) >= 3
