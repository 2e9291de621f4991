#!/usr/bin/env python
"""Merge the ``results.json`` of several ``ifmatch evaluate`` runs (same benchmark) into one Markdown table.

Rows: variants; columns: every method of every run (mean geodesic error x 100 over pairs, '*' where a
method does not apply); then seconds per pair (amortised: fits are cached per shape). A later file's method
replaces an earlier one of the same name; ``--rename FILE:OLD=NEW`` keeps both (e.g. two ifmatch models):

    python data_scripts/merge_tables.py results/bench4_ifmatch/results.json results/bench4_upstream_seed0/results.json \
        --rename "results/bench4_ifmatch/results.json:ifmatch=ifmatch (paper weights)"
"""

import argparse
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("results", nargs="+", type=Path, help="results.json files")
    ap.add_argument("--out", type=Path, default=None, help="write the table here too")
    ap.add_argument("--rename", action="append", default=[], metavar="FILE:OLD=NEW",
                    help="call method OLD of results file FILE (as given) NEW (repeatable)")
    ap.add_argument("--curves", type=Path, default=None, metavar="DIR",
                    help="also draw DIR/curves_<variant>.png with every method's accuracy curve")
    a = ap.parse_args()
    renames: dict[tuple[str, str], str] = {}
    for item in a.rename:
        path, sep, pair = item.rpartition(":")
        old, eq, new = pair.partition("=")
        if not (sep and eq and path and old and new):
            raise SystemExit(f"--rename {item!r}: expected FILE:OLD=NEW")
        if Path(path) not in a.results:
            raise SystemExit(f"--rename {item!r}: {path} is not one of the results files")
        renames[(str(Path(path)), old)] = new
    summary: dict[str, dict[str, dict]] = {}
    methods: list[str] = []
    curves: dict[str, dict] = {}
    for p in a.results:
        res = json.loads(p.read_text())
        for v, d in res["summary"].items():
            for m, e in d.items():
                m = renames.get((str(p), m), m)
                summary.setdefault(v, {})[m] = e
                if m not in methods:
                    methods.append(m)
        for v, d in res.get("curves", {}).items():
            for m, c in d.items():
                curves.setdefault(v, {})[renames.get((str(p), m), m)] = (c["thresholds"], c["fractions"])

    def cell(e, key, fmt):
        if e is None:
            return ""
        if e.get("status") == "*":
            return "*"
        x = e.get(key)
        return fmt.format(x) if isinstance(x, (int, float)) else str(x)

    head = "| variant | " + " | ".join(methods) + " | " + " | ".join(f"s/pair {m}" for m in methods) + " |"
    lines = [head, "|" + "---|" * (1 + 2 * len(methods))]
    for v in summary:
        errs = [cell(summary[v].get(m), "mean_error_x100", "{:.2f}") for m in methods]
        secs = [cell(summary[v].get(m), "seconds_per_pair", "{:.1f}") for m in methods]
        lines.append(f"| {v} | " + " | ".join(errs) + " | " + " | ".join(secs) + " |")
    text = "\n".join(lines) + "\n"
    print(text)
    if a.out:
        a.out.write_text(text)
    if a.curves:
        from ifmatch.eval.tables import write_curves_figure

        a.curves.mkdir(parents=True, exist_ok=True)
        for v, c in curves.items():
            write_curves_figure(a.curves / f"curves_{v}.png", v, c)
        print(f"wrote {len(curves)} curve figures to {a.curves}")


if __name__ == "__main__":
    main()
