"""The writers of ``ifmatch evaluate``: summary per (variant, method), tables (Markdown + CSV), curves, JSON.

Files written into the output folder (:func:`write_outputs`): ``results.csv`` (one row per variant x
method x pair: :data:`~ifmatch.eval.score.ROW_FIELDS`, then any extra fields the methods returned),
``table.md`` / ``table.csv`` (rows: variants; columns: methods, mean error x 100, then seconds per pair;
``table.md`` then gives the statistics over pairs below), ``stats.csv`` (per variant and method: mean,
bootstrap 95% interval of the mean, median, share of pairs under 5 and over 15), ``paired.csv`` (per
variant, method and baseline: mean of the per-pair differences and its bootstrap 95% interval),
``curves_<variant>.png``, ``outlier_flag.md`` / ``.csv`` (when there is a flag to score) and
``results.json`` (everything, with the command line, seed, package version and machine).
"""

from __future__ import annotations

import csv
import io as _io
import json
import math
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ..data.io import atomic_write_bytes, jsonable
from ..errors import InputError
from .metrics import bootstrap_mean_ci, median_over_pairs, paired_difference, share_above, share_below
from .score import NOT_APPLICABLE, ROW_FIELDS, SKIPPED, precision_recall

__all__ = ["BASELINE_METHODS", "summarise", "choose_baselines", "pair_statistics", "write_outputs",
           "write_curves_figure", "csv_fields"]

NOT_RUN = "not run"
#: Methods compared against (paired differences) unless told otherwise.
BASELINE_METHODS = ("euclidean", "zoomout", "surface_only")
#: The shares of pairs the tables report: error x 100 under the first, over the second.
SHARE_UNDER, SHARE_OVER = 5.0, 15.0


def finite_mean(xs: Iterable[float]) -> float:
    a = np.array([x for x in xs if x is not None and np.isfinite(x)], dtype=np.float64)
    return float(a.mean()) if len(a) else float("nan")


def fmt(x: Any, digits: int = 2) -> str:
    if isinstance(x, str):
        return x
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}"


def csv_bytes(header: list[str], rows: list[list[Any]]) -> bytes:
    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow(["" if (isinstance(x, float) and not math.isfinite(x)) or x is None else x for x in r])
    return buf.getvalue().encode()


def md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * len(header)) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def csv_fields(rows: list[dict]) -> list[str]:
    """The columns of ``results.csv``: :data:`ROW_FIELDS`, then extra fields in order of first appearance."""
    extra: dict[str, None] = {}
    for r in rows:
        for k in r:
            if k not in ROW_FIELDS:
                extra.setdefault(k, None)
    return ROW_FIELDS + list(extra)


def _status(rs: list[dict], ok: list[dict], na: list[dict], failed: list[dict]) -> str:
    if not rs:
        return NOT_RUN
    if len(na) == len(rs):
        return NOT_APPLICABLE
    if ok:
        return "ok"
    return "failed" if failed else SKIPPED


def summarise(rows: list[dict], variants: list[str], methods: list[str],
              curve_counts: dict[tuple[str, str], list]) -> dict:
    """Per variant and method: status, pair counts, mean error over pairs, pooled error, seconds, coverage,
    keypoint and outlier-flag numbers where measured (the ``summary`` of ``results.json``)."""
    summary: dict[str, dict[str, dict]] = {}
    for v in variants:
        summary[v] = {}
        for m in methods:
            rs = [r for r in rows if r["variant"] == v and r["method"] == m]
            ok = [r for r in rs if r["status"] == "ok"]
            na = [r for r in rs if r["status"] == NOT_APPLICABLE]
            failed = [r for r in rs if r["status"] == "failed"]
            skipped = [r for r in rs if r["status"] == SKIPPED]
            cc = curve_counts.get((v, m))
            s = {
                "status": _status(rs, ok, na, failed), "n_pairs": len(rs), "n_ok": len(ok),
                "n_failed": len(failed), "n_not_applicable": len(na),
                "mean_error_x100": finite_mean(r["error_x100"] for r in ok),
                "pooled_error_x100": float(100 * cc[2] / cc[1]) if cc and cc[1] else float("nan"),
                "seconds_per_pair": finite_mean(r["seconds"] for r in ok),
                "seconds_total": float(sum(r["seconds"] for r in ok)),
                "coverage": (sum(r["n_evaluated"] for r in ok) / max(1, sum(r["n_evaluable"] for r in ok)))
                if ok else float("nan"),
                "n_pred_on_clutter": int(sum(r["n_pred_on_clutter"] for r in ok)),
                "failures": sorted({r["message"] for r in failed}),
            }
            if skipped:
                s["n_skipped"] = len(skipped)
                s["skipped"] = sorted({r["message"] for r in skipped})
            kp = [r for r in ok if r["keypoint_error"] is not None]
            if kp:
                s["keypoint_error"] = finite_mean(r["keypoint_error"] for r in kp)
                s["keypoint_error_x100"] = finite_mean(r["keypoint_error_x100"] for r in kp)
                s["n_keypoint_pairs"] = len(kp)
            fl = [r for r in ok if r["outlier_tp"] is not None]
            if fl:
                c = {k: int(sum(r[f"outlier_{k}"] for r in fl)) for k in ("tp", "fp", "fn", "tn")}
                p, rcl = precision_recall(c)
                s["outlier_flag"] = {**c, "precision": p, "recall": rcl, "n_pairs": len(fl)}
            summary[v][m] = s
    return summary


def choose_baselines(methods: list[str], baselines: list[str] | None = None) -> tuple[list[str], list[str]]:
    """(methods compared, baselines they are compared with) for the paired differences.

    Default: the methods named in :data:`BASELINE_METHODS` are the baselines and every other method is
    compared with each of them; when that leaves either side empty, the first method is compared with
    every other one.
    """
    if baselines is not None:
        unknown = [b for b in baselines if b not in methods]
        if unknown:
            raise InputError(f"baselines {unknown} are not among the methods ({', '.join(methods)})")
        base = list(baselines)
    else:
        base = [m for m in methods if m in BASELINE_METHODS]
    compared = [m for m in methods if m not in base]
    if (not base or not compared) and len(methods) > 1 and baselines is None:
        compared, base = methods[:1], methods[1:]
    return compared, base


def _ok_values(rows: list[dict], v: str, m: str) -> dict[int, float]:
    return {r["pair"]: r["error_x100"] for r in rows if r["variant"] == v and r["method"] == m
            and r["status"] == "ok" and r["error_x100"] is not None and np.isfinite(r["error_x100"])}


def pair_statistics(rows: list[dict], variants: list[str], methods: list[str], *, baselines: list[str] | None = None,
                    n_boot: int = 10_000, level: float = 0.95, seed: int = 0) -> dict:
    """Statistics over the pairs of each (variant, method), from the per-pair errors x 100.

    Returns
    -------
    dict with
        ``per_method``: variant -> method -> ``n_pairs``, ``mean_x100``, ``ci_low``, ``ci_high`` (bootstrap
        interval of the mean, pairs resampled, ``seed``), ``median_x100``, ``share_under_5``, ``share_over_15``
        (fractions); methods without a scored pair are left out.
        ``paired``: variant -> method -> baseline -> ``n_pairs`` (scored by both), ``mean_difference_x100``
        (method - baseline), ``ci_low``, ``ci_high``.
        ``settings``: the bootstrap's ``n_boot``, ``level``, ``seed``, the thresholds and the baselines.
    """
    compared, base = choose_baselines(methods, baselines)
    per: dict[str, dict] = {}
    paired: dict[str, dict] = {}
    for v in variants:
        per[v], paired[v] = {}, {}
        vals = {m: _ok_values(rows, v, m) for m in methods}
        for m in methods:
            x = np.array(list(vals[m].values()), dtype=np.float64)
            if not len(x):
                continue
            lo, hi = bootstrap_mean_ci(x, n_boot=n_boot, level=level, seed=seed)
            per[v][m] = {"n_pairs": int(len(x)), "mean_x100": float(x.mean()), "ci_low": lo, "ci_high": hi,
                         "median_x100": median_over_pairs(x), "share_under_5": share_below(x, SHARE_UNDER),
                         "share_over_15": share_above(x, SHARE_OVER)}
        for m in compared:
            for b in base:
                common = sorted(set(vals[m]) & set(vals[b]))
                if m == b or not common:
                    continue
                d, lo, hi = paired_difference([vals[m][k] for k in common], [vals[b][k] for k in common],
                                              n_boot=n_boot, level=level, seed=seed)
                paired[v].setdefault(m, {})[b] = {"n_pairs": len(common), "mean_difference_x100": d,
                                                  "ci_low": lo, "ci_high": hi}
    return {"per_method": per, "paired": paired,
            "settings": {"n_boot": int(n_boot), "level": float(level), "seed": int(seed), "share_under": SHARE_UNDER,
                         "share_over": SHARE_OVER, "compared": compared, "baselines": base}}


def _pct(x: float) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{100 * x:.0f}%"


def _stats_md(st: dict, variants: list[str]) -> list[str]:
    cfg = st["settings"]
    lvl = f"{100 * cfg['level']:.0f}%"
    h = ["variant", "method", "pairs", "mean", f"{lvl} interval", "median", f"< {cfg['share_under']:g}",
         f"> {cfg['share_over']:g}"]
    body = [[v, m, str(d["n_pairs"]), fmt(d["mean_x100"]), f"[{fmt(d['ci_low'])}, {fmt(d['ci_high'])}]",
             fmt(d["median_x100"]), _pct(d["share_under_5"]), _pct(d["share_over_15"])]
            for v in variants for m, d in st["per_method"][v].items()]
    md = [f"## Statistics over pairs (error x 100 of each pair; {lvl} bootstrap interval of the mean, pairs "
          f"resampled {cfg['n_boot']} times, seed {cfg['seed']}; shares of pairs under / over)", "",
          md_table(h, body), ""]
    ph = ["variant", "method", "baseline", "pairs", "mean difference", f"{lvl} interval"]
    pbody = [[v, m, b, str(d["n_pairs"]), fmt(d["mean_difference_x100"]), f"[{fmt(d['ci_low'])}, {fmt(d['ci_high'])}]"]
             for v in variants for m, bs in st["paired"][v].items() for b, d in bs.items()]
    if pbody:
        md += ["## Paired differences (method - baseline on the pairs both scored, mean of the per-pair "
               "differences of error x 100; negative: the method is better)", "", md_table(ph, pbody), ""]
    return md


def _write_stats_csv(res, variants: list[str]) -> None:
    st = res.stats
    h = ["variant", "method", "n_pairs", "mean_x100", "ci_low", "ci_high", "median_x100", "share_under_5",
         "share_over_15"]
    body = [[v, m] + [d[k] for k in h[2:]] for v in variants for m, d in st["per_method"][v].items()]
    res.files["stats.csv"] = atomic_write_bytes(res.out_dir / "stats.csv", csv_bytes(h, body))
    ph = ["variant", "method", "baseline", "n_pairs", "mean_difference_x100", "ci_low", "ci_high"]
    pbody = [[v, m, b] + [d[k] for k in ph[3:]] for v in variants for m, bs in st["paired"][v].items()
             for b, d in bs.items()]
    res.files["paired.csv"] = atomic_write_bytes(res.out_dir / "paired.csv", csv_bytes(ph, pbody))


def _cell(s: dict, key: str, digits: int) -> str:
    if s["status"] != "ok":
        return s["status"]
    txt = fmt(s[key], digits)
    n_bad = s["n_failed"] + s.get("n_skipped", 0)
    if n_bad:
        txt += f" ({s['n_ok']}/{s['n_ok'] + n_bad} pairs)"
    return txt


def _main_table(res, variants: list[str], methods: list[str]) -> tuple[list[str], list[list[str]], list[list]]:
    header = ["variant", "pairs"] + [f"{m} (err x100)" for m in methods] + [f"{m} (s/pair)" for m in methods]
    md_rows, csv_rows = [], []
    for v in variants:
        n = max(s["n_pairs"] for s in res.summary[v].values())
        md_rows.append([v, str(n)] + [_cell(res.summary[v][m], "mean_error_x100", 2) for m in methods]
                       + [_cell(res.summary[v][m], "seconds_per_pair", 3) for m in methods])
        r: list[Any] = [v, n]
        for key in ("mean_error_x100", "seconds_per_pair"):
            for m in methods:
                s = res.summary[v][m]
                r.append(s["status"] if s["status"] != "ok" else round(s[key], 6))
        csv_rows.append(r)
    return header, md_rows, csv_rows


def _table_md(res, variants: list[str], methods: list[str], header, md_rows) -> str:
    md = ["# Mean geodesic error x 100 and seconds per pair", "", md_table(header, md_rows), ""]
    kp_rows = [[v] + [fmt(res.summary[v][m].get("keypoint_error_x100"), 2) + " / "
                      + fmt(res.summary[v][m].get("keypoint_error"), 4)
                      if "keypoint_error" in res.summary[v][m] else "" for m in methods]
               for v in variants if any("keypoint_error" in res.summary[v][m] for m in methods)]
    if kp_rows:
        md += ["## Keypoint error (x100 / sqrt(area)  /  raw, shape units)", "",
               md_table(["variant"] + methods, kp_rows), ""]
    if getattr(res, "stats", None):
        md += _stats_md(res.stats, variants)
    md += ["Notes:", ""] + [f"- {n}" for n in res.meta["notes"]]
    failures = [(v, m, res.summary[v][m]["failures"]) for v in variants for m in methods
                if res.summary[v][m]["failures"]]
    md += [f"- {m} failed on {v}: {'; '.join(f)}" for v, m, f in failures]
    for v in variants:
        why = sorted({w for m in methods for w in res.summary[v][m].get("skipped", [])})
        if why:
            n = max(res.summary[v][m].get("n_skipped", 0) for m in methods)
            md.append(f"- skipped on {v}: {n} pairs with a bad input file: {'; '.join(why)}")
    return "\n".join(md) + "\n"


def _write_outlier_flag(res, variants: list[str], methods: list[str]) -> None:
    out, files = res.out_dir, res.files
    fl = [(v, m, res.summary[v][m]["outlier_flag"]) for v in variants for m in methods
          if "outlier_flag" in res.summary[v][m]]
    if not fl:
        return
    h = ["variant", "method", "precision", "recall", "tp", "fp", "fn", "pairs"]
    body = [[v, m, fmt(f["precision"], 3), fmt(f["recall"], 3), str(f["tp"]), str(f["fp"]), str(f["fn"]),
             str(f["n_pairs"])] for v, m, f in fl]
    text = ("# Outlier flag against gt == -1 (clutter / outlier points), pooled over pairs\n\n"
            + md_table(h, body) + "\n")
    files["outlier_flag.md"] = atomic_write_bytes(out / "outlier_flag.md", text.encode())
    files["outlier_flag.csv"] = atomic_write_bytes(
        out / "outlier_flag.csv",
        csv_bytes(h, [[v, m, f["precision"], f["recall"], f["tp"], f["fp"], f["fn"], f["n_pairs"]]
                      for v, m, f in fl]))


def write_outputs(res, variants: list[str], methods: list[str]) -> None:
    """Write every output file of a :class:`~ifmatch.eval.benchmark.BenchmarkResults` (atomically) and
    record them in ``res.files``."""
    out = res.out_dir
    out.mkdir(parents=True, exist_ok=True)
    files = res.files
    fields = csv_fields(res.rows)
    files["results.csv"] = atomic_write_bytes(
        out / "results.csv", csv_bytes(fields, [[r.get(f) for f in fields] for r in res.rows]))
    header, md_rows, csv_rows = _main_table(res, variants, methods)
    files["table.csv"] = atomic_write_bytes(out / "table.csv", csv_bytes(header, csv_rows))
    files["table.md"] = atomic_write_bytes(out / "table.md",
                                           _table_md(res, variants, methods, header, md_rows).encode())
    if getattr(res, "stats", None):
        _write_stats_csv(res, variants)
    _write_outlier_flag(res, variants, methods)
    for v in variants:
        if res.curves.get(v):
            files[f"curves_{v}.png"] = write_curves_figure(out / f"curves_{v}.png", v, res.curves[v])
    files["results.json"] = out / "results.json"
    atomic_write_bytes(out / "results.json", json.dumps(jsonable(res.to_json()), indent=1).encode())


def write_curves_figure(path: Path, variant: str, curves: dict[str, tuple[np.ndarray, np.ndarray]]) -> Path:
    """Write one variant's accuracy curves (every method; thresholds on the tables' x 100 scale) to ``path``
    atomically; also used by ``data_scripts/merge_tables.py --curves``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from ..viz.plots import plot_accuracy_curves

    fig = Figure(figsize=(4.5, 3.5), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    x100 = {m: (100 * np.asarray(t), np.asarray(f)) for m, (t, f) in curves.items()}  # the tables' scale
    plot_accuracy_curves(x100, ax=ax)
    ax.set_title(variant)
    fig.tight_layout()
    buf = _io.BytesIO()
    fig.savefig(buf, format="png")
    return atomic_write_bytes(path, buf.getvalue())
