"""ifmatch.studies.tables: the .csv and .md every study writes (the evaluation's own are tests/test_tables.py)."""

import csv

from ifmatch.studies.tables import format_cell, write_table


def test_cells():
    assert format_cell(None) == "" and format_cell(float("nan")) == "nan" and format_cell(1.23456) == "1.23"
    assert format_cell(2.5, digits=0) == "2" and format_cell(7) == "7" and format_cell("x") == "x"


def test_write_table(tmp_path):
    paths = write_table(tmp_path, "t", ["name", "err"], [["a", 1.0], ["b", None]], "Title", ["note one"])
    with open(paths["csv"]) as fh:
        assert list(csv.reader(fh)) == [["name", "err"], ["a", "1.0"], ["b", ""]]
    assert paths["md"].read_text() == ("# Title\n\n| name | err |\n|---|---|\n| a | 1.00 |\n| b |  |\n\n"
                                       "Notes:\n\n- note one\n")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["t.csv", "t.md"]  # no temporary file left behind
