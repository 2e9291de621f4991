"""How right were the orientation decisions of an ``ifmatch evaluate`` run on an open-world benchmark?

Each benchmark row carries the rotation each shape was fitted at (``quality_source_rotation`` /
``quality_target_rotation``: file frame -> canonical) and which facing the facing check kept
(``quality_*_facing_kept``); the benchmark's ``transforms.json`` holds every file's true transform
(``ifmatch.data.openworld.FileTransform``). Per shape this prints the angle between the kept rotation and the
truth, the same for the search's own decision and every frame the facing check fitted (newer rows record each
checked frame's rotation, ``quality_*_facing_rotation_*``, as with ``infer.orient_facing_candidates=survivors``;
in older rows the kept one is turned back when the check turned it), and a summary: shapes within 30 degrees,
back to front or upside down (over 90 degrees), before and after the check, and how many decisions the check
changed ("turned") right and wrong. With ``--given RUN`` (the same pairs with the
orientation given, ``--canonical`` on the canonical copies), the pairs are split by the larger decision error of
their two shapes, each group's mean set against the same pairs' with the orientation given, and how much of
the run's mean the worst group adds.

    python data_scripts/orientation_decisions.py results/open_world/test_search_wide
    python data_scripts/orientation_decisions.py OUT --transforms data/open_world/test/bench/transforms.json
    python data_scripts/orientation_decisions.py OUT --given results/open_world/test_canonical_shipped
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from ifmatch.orient import rotation_angle_deg, yaw_rotation


def _rotation(text: str) -> np.ndarray:
    return np.array([float(x) for x in text.split()], np.float64).reshape(3, 3)


def _frame_order(name: str) -> tuple:
    """The facing check's order of its frames: the search's, the turned one, then survivor1, survivor2, ..."""
    head = {"search": 0, "turned": 1}
    if name in head:
        return (head[name], 0, name)
    digits = "".join(c for c in name if c.isdigit())
    return (2, int(digits) if digits else 0, name)


def shape_decisions(results_csv: Path, method: str = "ifmatch") -> dict[str, dict]:
    """``{"<variant>/<shape>": {"rotation": (3, 3), "kept": "search" | "turned" | "survivor1" | ... | None,
    "figures": {"chamfer": {frame: value}, "unexplained": {...}}, "frames": {frame: (3, 3)}}}`` from the rows.

    ``frames`` holds each checked frame's rotation where the rows record it (``quality_*_facing_rotation_*``,
    newer runs); older rows checked two frames, the search's and the turned one, and record neither."""
    out: dict[str, dict] = {}
    with open(results_csv, newline="") as f:
        reader = csv.DictReader(f)
        fields = reader.fieldnames or []
        for row in reader:
            if row.get("method") != method or row.get("status") != "ok":
                continue
            for side, name in (("source", row["source"]), ("target", row["target"])):
                rot = row.get(f"quality_{side}_rotation") or ""
                if not rot.strip():
                    continue
                kept = row.get(f"quality_{side}_facing_kept") or None
                figs: dict[str, dict[str, float]] = {}
                frames: dict[str, np.ndarray] = {}
                for fig in ("chamfer", "unexplained", "rotation"):
                    pre = f"quality_{side}_facing_{fig}_"
                    for col in fields:
                        if col.startswith(pre) and row.get(col) not in (None, ""):
                            if fig == "rotation":
                                frames[col[len(pre):]] = _rotation(row[col])
                            else:
                                figs.setdefault(fig, {})[col[len(pre):]] = float(row[col])
                out[f"{row['variant']}/{name}"] = {"rotation": _rotation(rot), "kept": kept, "figures": figs,
                                                   "frames": frames}
    return out


def errors(decisions: dict[str, dict], transforms: dict) -> list[dict]:
    """Per shape: the kept rotation's angle to the truth, the search's own (before the facing check) and
    every checked frame's (``frame_errors_deg``; without recorded frames: the search's and the turned one)."""
    rows = []
    for key in sorted(decisions):
        if key not in transforms:
            raise SystemExit(f"orientation_decisions: {key} is not in the transforms file")
        truth = np.asarray(transforms[key]["rotation"], np.float64)  # x_file = s R x_clean + o
        d = decisions[key]
        R, kept, frames = d["rotation"], d["kept"], dict(d.get("frames") or {})
        if "search" not in frames:
            if kept not in (None, "search", "turned"):
                raise SystemExit(f"orientation_decisions: {key} kept frame {kept!r} but the rows record no rotations")
            frames["search"] = yaw_rotation(180.0) @ R if kept == "turned" else R
            frames.setdefault("turned", yaw_rotation(180.0) @ frames["search"])
        frame_err = {k: rotation_angle_deg(frames[k] @ truth) for k in sorted(frames, key=_frame_order)}
        rows.append({"shape": key, "kept": kept, "error_deg": rotation_angle_deg(R @ truth),
                     "search_error_deg": frame_err["search"], "frame_errors_deg": frame_err,
                     "figures": d.get("figures", {})})
    return rows


def rule_summary(rows: list[dict]) -> dict | None:
    """What each facing rule ("chamfer", "unexplained") would have kept among the checked frames, replayed from
    their recorded figures: shapes back to front (over 90 degrees) and within 30 degrees; None without them."""
    from ifmatch.orient import facing_choice

    def frames_of(r):
        f = r["figures"]
        names = [n for n in f.get("chamfer", {}) if n in f.get("unexplained", {}) and n in r["frame_errors_deg"]]
        return sorted(names, key=_frame_order) if "search" in names else []

    have = [r for r in rows if len(frames_of(r)) >= 2]
    if not have:
        return None
    out = {"shapes": len(have)}
    for rule in ("chamfer", "unexplained"):  # "auto" is one of them per input kind
        err = []
        for r in have:
            names = frames_of(r)
            k = facing_choice([r["figures"]["chamfer"][n] for n in names],
                              [r["figures"]["unexplained"][n] for n in names], rule)
            err.append(r["frame_errors_deg"][names[k]])
        err = np.array(err)
        out[rule] = {"over_90": int((err > 90).sum()), "within_30": int((err < 30).sum())}
    return out


def summary(rows: list[dict]) -> dict:
    n = len(rows)
    s = np.array([r["search_error_deg"] for r in rows])
    k = np.array([r["error_deg"] for r in rows])
    return {"shapes": n, "within_30_search": int((s < 30).sum()), "within_30_kept": int((k < 30).sum()),
            "over_90_search": int((s > 90).sum()), "over_90_kept": int((k > 90).sum()),
            "turned": sum(r["kept"] not in (None, "search") for r in rows),
            "turned_right": int(((s > 90) & (k < 90)).sum()), "turned_wrong": int(((s < 90) & (k > 90)).sum())}


#: pair groups of :func:`pair_breakdown`: the larger decision error of a pair's two shapes, in degrees
ANGLE_GROUPS = ((0.0, 30.0), (30.0, 60.0), (60.0, 180.1))


def _pair_errors(results_csv: Path, method: str) -> dict[tuple[str, str, str], float]:
    with open(results_csv, newline="") as f:
        return {(r["variant"], r["source"], r["target"]): float(r["error_x100"]) for r in csv.DictReader(f)
                if r.get("method") == method and r.get("status") == "ok"}


def pair_breakdown(results_csv: Path, given_csv: Path, rows: list[dict], method: str = "ifmatch") -> list[dict]:
    """The pairs of both runs grouped by the larger decision error of their shapes (:data:`ANGLE_GROUPS`):
    per group the pair count, both runs' means over those pairs, and the group's share of the run's mean
    (``sum of its errors / all pairs``) against the same with the orientation given."""
    angle = {r["shape"]: r["error_deg"] for r in rows}
    run, given = _pair_errors(results_csv, method), _pair_errors(given_csv, method)
    both = [k for k in run if k in given and f"{k[0]}/{k[1]}" in angle and f"{k[0]}/{k[2]}" in angle]
    if not both:
        return []
    out = []
    for lo, hi in ANGLE_GROUPS:
        ks = [k for k in both if lo <= max(angle[f"{k[0]}/{k[1]}"], angle[f"{k[0]}/{k[2]}"]) < hi]
        e, g = np.array([run[k] for k in ks]), np.array([given[k] for k in ks])
        out.append({"degrees": [lo, min(hi, 180.0)], "pairs": len(ks), "of": len(both),
                    "mean": float(e.mean()) if len(ks) else float("nan"),
                    "mean_given": float(g.mean()) if len(ks) else float("nan"),
                    "adds_to_mean": float((e - g).sum() / len(both))})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", type=Path, help="an `ifmatch evaluate` output folder (or its results.csv)")
    ap.add_argument("--transforms", type=Path, default=None,
                    help="the benchmark's transforms.json (default: next to the benchmark recorded in results.json)")
    ap.add_argument("--method", default="ifmatch")
    ap.add_argument("--given", type=Path, default=None,
                    help="the same pairs with the orientation given (an evaluate folder or its results.csv)")
    a = ap.parse_args(argv)
    csv_path = a.results / "results.csv" if a.results.is_dir() else a.results
    if not csv_path.is_file():
        print(f"orientation_decisions: {csv_path}: no such file", file=sys.stderr)
        return 2
    tpath = a.transforms
    if tpath is None:
        meta = json.loads((csv_path.parent / "results.json").read_text())["meta"]
        tpath = Path(meta["benchmark_dir"]) / "transforms.json"
    if not tpath.is_file():
        print(f"orientation_decisions: {tpath}: no such file (pass --transforms)", file=sys.stderr)
        return 2
    rows = errors(shape_decisions(csv_path, a.method), json.loads(tpath.read_text()))
    if not rows:
        print("orientation_decisions: no row with a recorded rotation", file=sys.stderr)
        return 2
    print("| shape | facing kept | search error (deg) | kept error (deg) | checked frames (deg) |")
    print("|---|---|---|---|---|")
    for r in rows:
        fr = ", ".join(f"{k} {v:.0f}" for k, v in r["frame_errors_deg"].items())
        print(f"| {r['shape']} | {r['kept'] or '-'} | {r['search_error_deg']:.0f} | {r['error_deg']:.0f} | {fr} |")
    rs = rule_summary(rows)
    if rs is not None:
        print("\nfacing rules replayed from the checked frames' figures: " + "; ".join(
            f"{k}: {v['over_90']} of {rs['shapes']} back to front, {v['within_30']} within 30 deg"
            for k, v in rs.items() if k != "shapes"))
    s = summary(rows)
    print(f"\n{s['shapes']} shapes: within 30 deg {s['within_30_search']} -> {s['within_30_kept']} (search -> kept), "
          f"over 90 deg {s['over_90_search']} -> {s['over_90_kept']}; the facing check changed {s['turned']}: "
          f"{s['turned_right']} right, {s['turned_wrong']} wrong")
    if a.given is not None:
        given_csv = a.given / "results.csv" if a.given.is_dir() else a.given
        if not given_csv.is_file():
            print(f"orientation_decisions: {given_csv}: no such file", file=sys.stderr)
            return 2
        groups = pair_breakdown(csv_path, given_csv, rows, a.method)
        print("\n| larger decision error of the pair | pairs | mean x100 | same pairs, orientation given | "
              "adds to the run's mean |")
        print("|---|---|---|---|---|")
        for g in groups:
            print(f"| {g['degrees'][0]:.0f}-{g['degrees'][1]:.0f} deg | {g['pairs']} of {g['of']} | {g['mean']:.2f} | "
                  f"{g['mean_given']:.2f} | {g['adds_to_mean']:+.2f} |")
        s["pair_groups"] = groups
    print(json.dumps(s))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
