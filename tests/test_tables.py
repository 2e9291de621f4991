"""The writers' statistics over pairs (hand-computed rows), the choice of baselines and the open row schema."""

import numpy as np
import pytest

from ifmatch.errors import InputError
from ifmatch.eval.score import ROW_FIELDS
from ifmatch.eval.tables import choose_baselines, csv_fields, pair_statistics


def _row(v, m, k, err, status="ok"):
    r = {f: None for f in ROW_FIELDS}
    r.update(variant=v, method=m, pair=k, status=status, error_x100=err)
    return r


def _rows():
    # ifmatch: 2, 4, 20 (pair 3 failed); euclidean: 10, 6, 12, 30; zoomout: "*" on every pair
    rows = [_row("v", "ifmatch", k, e) for k, e in enumerate([2.0, 4.0, 20.0])]
    rows.append(_row("v", "ifmatch", 3, None, "failed"))
    rows += [_row("v", "euclidean", k, e) for k, e in enumerate([10.0, 6.0, 12.0, 30.0])]
    rows += [_row("v", "zoomout", k, None, "*") for k in range(4)]
    return rows


def test_statistics_per_method_by_hand():
    st = pair_statistics(_rows(), ["v"], ["ifmatch", "euclidean", "zoomout"], n_boot=4000)
    s = st["per_method"]["v"]["ifmatch"]
    assert s["n_pairs"] == 3 and s["mean_x100"] == pytest.approx(26 / 3) and s["median_x100"] == 4.0
    assert s["share_under_5"] == pytest.approx(2 / 3) and s["share_over_15"] == pytest.approx(1 / 3)
    assert s["ci_low"] <= s["mean_x100"] <= s["ci_high"] and s["ci_low"] >= 2.0 and s["ci_high"] <= 20.0
    e = st["per_method"]["v"]["euclidean"]
    assert e["n_pairs"] == 4 and e["mean_x100"] == 14.5 and e["median_x100"] == 11.0
    assert e["share_under_5"] == 0.0 and e["share_over_15"] == 0.25
    assert "zoomout" not in st["per_method"]["v"]  # no scored pair


def test_paired_difference_on_the_pairs_both_scored():
    st = pair_statistics(_rows(), ["v"], ["ifmatch", "euclidean", "zoomout"], n_boot=4000)
    d = st["paired"]["v"]["ifmatch"]["euclidean"]
    # pairs 0, 1, 2: 2 - 10, 4 - 6, 20 - 12 = -8, -2, 8; pair 3 failed for ifmatch and is left out
    assert d["n_pairs"] == 3 and d["mean_difference_x100"] == pytest.approx(-2 / 3)
    assert d["ci_low"] >= -8 and d["ci_high"] <= 8 and d["ci_low"] < -2 / 3 < d["ci_high"]
    assert "zoomout" not in st["paired"]["v"]["ifmatch"]  # a baseline without scored pairs
    assert st["settings"]["compared"] == ["ifmatch"] and st["settings"]["baselines"] == ["euclidean", "zoomout"]


def test_choose_baselines():
    assert choose_baselines(["ifmatch", "euclidean", "zoomout"]) == (["ifmatch"], ["euclidean", "zoomout"])
    # two learned models against the baselines
    assert choose_baselines(["a", "b", "euclidean"]) == (["a", "b"], ["euclidean"])
    # no known baseline among them (e.g. candidates on a validation split): the first against the others
    assert choose_baselines(["trim 0", "trim 0.1", "trim 0.2"]) == (["trim 0"], ["trim 0.1", "trim 0.2"])
    assert choose_baselines(["euclidean", "zoomout"]) == (["euclidean"], ["zoomout"])
    assert choose_baselines(["ifmatch", "x", "y"], ["y"]) == (["ifmatch", "x"], ["y"])
    assert choose_baselines(["ifmatch"]) == (["ifmatch"], [])
    with pytest.raises(InputError, match="not among"):
        choose_baselines(["ifmatch", "euclidean"], ["zoomout"])


def test_csv_fields_keep_the_fixed_columns_first_then_extras_in_order():
    rows = _rows()
    rows[0]["quality_source"] = 0.1
    rows[5]["quality_target"] = 0.2
    rows[1]["quality_source"] = 0.3
    assert csv_fields(rows) == ROW_FIELDS + ["quality_source", "quality_target"]
    assert csv_fields(_rows()) == ROW_FIELDS
    assert np.isfinite(pair_statistics(rows, ["v"], ["ifmatch", "euclidean"])["per_method"]["v"]["ifmatch"]
                       ["mean_x100"])
