"""``python -m ifmatch.bench infer --tiny``: the last line is the JSON record, with every stage timed."""

import pytest

from _studies import run_bench


@pytest.mark.slow
def test_infer_tiny_last_line_is_json():
    rec = run_bench("infer", "--tiny", "--geodesic-sources", "50", "--set", "infer.stage1_steps=5",
                    "--set", "infer.stage2_steps=5")
    assert rec["benchmark"] == "infer" and rec["tiny"] is True and rec["model"].startswith("freshly initialised")
    for k in ("stage1_seconds", "stage2_seconds", "map_seconds", "seconds_per_shape", "geodesic_seconds_per_pair",
              "geodesic_setup_seconds", "peak_rss_gb"):
        assert rec[k] > 0, k
    assert rec["stage1_steps_run"] <= 5 and rec["stage2_steps_run"] <= 5
    assert rec["geodesic_rows_solved"] == 50 and rec["geodesic_setup_extrapolated"] is True
    assert rec["geodesic_pair_points"] == rec["body_vertices"] == 1229
    assert rec["infer_settings"]["stage1_steps"] == 5 and rec["torch_threads"] >= 1
    assert rec["orient"] == "canonical"  # the fit itself is timed; the search only when asked for


@pytest.mark.slow
def test_infer_times_the_orientation_search_when_asked():
    rec = run_bench("infer", "--tiny", "--geodesic-sources", "20", "--set", "infer.stage1_steps=2",
                    "--set", "infer.stage2_steps=2", "--set", "infer.orient=search", "--set", "infer.orient_yaws=2",
                    "--set", "infer.orient_steps=1", "--set", "infer.orient_first_steps=1")
    assert rec["orient"] == "search"
