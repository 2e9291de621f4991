"""``python -m ifmatch.bench preprocess --tiny``: the last line is the JSON record."""

from _studies import run_bench


def test_preprocess_tiny_last_line_is_json():
    rec = run_bench("preprocess", "--tiny")
    assert rec["benchmark"] == "preprocess" and rec["tiny"] is True and rec["torch_threads"] >= 1
    assert rec["seconds_per_shape"] > 0 and rec["bodies_per_second"] > 0 and rec["bodies_note"]
    assert rec["mesh_vertices"] == 13348 and rec["sdf_method"] == "exact"
    assert 0 < rec["inside_fraction"] < 1
