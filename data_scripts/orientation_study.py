"""Orientation study: which scoring rule tells the input's up axis and facing, measured (issue 12 items 1, 5).

Bodies that the shipped model never saw (humans ``--family wide``: the shipped model was trained on the classic
family) are written under file conventions drawn by ``ifmatch.data.openworld.random_transform`` (yaw 0-360,
tilt <= 20 degrees, Y or Z up, m/cm/mm, offsets up to 2 m), one seeded transform per body. Per body, the
search of :mod:`ifmatch.orient` is run step by step and every intermediate is cached on disk (resumable):

- the coarse ranking of every hypothesis (the cost of rule ``coarse``);
- short fits (``orient_steps`` Chamfer steps from the best retrieved latent) of the refined hypotheses (the
  best ``orient_refine`` coarse ones and the best one's 180-degree partner), plus, for reference only, the
  hypothesis nearest the truth ("oracle") and the file's own frame ("canonical": today's ``--canonical``);
- each refined hypothesis' fitted energy (:func:`ifmatch.orient.fit_energies`), its fit-quality figure and
  its deformed dense template in the file frame (for the maps).

The report (``--report``) applies every rule of ``ifmatch.orient.RULES`` (and ``coarse``: the best coarse
hypothesis unrefined) to the cached hypotheses: share of bodies within 30 degrees of the truth, front/back
confusion (up right, facing off by more than 90 degrees), mean geodesic error x 100 of the maps of pairs
(both bodies' short fits at the chosen hypotheses), and seconds per body. Rules are chosen on ``val``,
reported on ``test``. It also calibrates the fit-quality warning on ``val`` (precision/recall on pairs
over 15) and writes ``table.md``, ``table.json`` and ``figure.png``.

Run (detached, resumable)::

    python data_scripts/orientation_study.py --split val --n 12
    python data_scripts/orientation_study.py --split test --n 20
    python data_scripts/orientation_study.py --report
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from ifmatch import orient
from ifmatch.data.io import Shape, atomic_write_bytes, load_shape
from ifmatch.data.openworld import FileTransform, random_transform
from ifmatch.eval.geodesics import GeodesicDistances
from ifmatch.eval.metrics import geodesic_error
from ifmatch.match import Matcher, map_through_templates

DATA = Path("data/humans_wide")  # --data: an `ifmatch data humans --family wide` folder (val: its first training
# bodies, test: its test bodies; the shipped model saw none of them)
OUT = Path(__file__).resolve().parents[1] / "docs" / "results" / "orientation"
SEEDS = {"val": 101, "test": 202}
FAST = ["infer.n_points=500", "infer.max_target_points=3000"]


def bodies(split: str, n: int) -> list[str]:
    sp = json.loads((DATA / "split.json").read_text())
    names = sp["train"][:n] if split == "val" else sp["test"][:n]  # the shipped model saw none of them
    return names


def angle_errors(R: np.ndarray, R_file: np.ndarray) -> tuple[float, float, float]:
    """(rotation error, up error, facing error) in degrees of a hypothesis ``R`` (file -> canonical)."""
    E = R @ R_file  # identity when right (x_file = s R_file x_clean + o)
    up = math.degrees(math.acos(np.clip(E[1, 1], -1, 1)))
    f = E @ np.array([0.0, 0.0, 1.0])
    face = math.degrees(math.acos(np.clip(f[2], -1, 1)))
    return orient.rotation_angle_deg(E), up, face


def study_body(matcher: Matcher, split: str, i: int, name: str, cache: Path) -> dict:
    path = cache / f"{split}-{name}.json"
    if path.exists():
        return json.loads(path.read_text())
    fitter = matcher.fitter
    I = fitter.cfg.infer
    clean = load_shape(DATA / "meshes" / f"{name}.ply")
    tf = random_transform(np.random.default_rng([SEEDS[split], i]))
    shape = Shape(vertices=tf.apply(clean.vertices), faces=clean.faces, name=name)
    rng = np.random.default_rng([SEEDS[split], i, 7])
    inp = fitter.prepare(shape, 0)
    v = np.asarray(shape.vertices, np.float64)
    t0 = time.perf_counter()
    hyps = orient.hypotheses(v, I.orient_yaws, principal=I.orient_principal)
    templates = orient.deformed_training_templates(fitter, rng)
    coarse = orient.coarse_scores(fitter, v, hyps, templates, rng, n_latents=I.orient_latents)
    t_coarse = time.perf_counter() - t0
    errs = [angle_errors(h["rotation"], tf.rotation) for h in hyps]
    oracle = int(np.argmin([e[0] for e in errs]))
    hyps.append({"rotation": np.eye(3), "up": np.array([0.0, 1.0, 0.0]), "source": "file", "up_name": "file",
                 "yaw": 0.0})
    errs.append(angle_errors(np.eye(3), tf.rotation))
    coarse_all = np.append(coarse, np.nan)
    # the two rounds of the search, round 1 kept too (orient.two_rounds, which returns round 2 only)
    first_idx = orient.pick_for_refinement(hyps[:-1], coarse, I.orient_refine, partners=2)
    first: list = []
    second = orient.two_rounds(fitter, inp, hyps[:-1], coarse, templates, rng, first_round=first)
    dense = fitter.dense
    refined = []
    for r in first + second:
        h = r["index"]
        with torch.no_grad():
            d = fitter.model.deform(r["latent"][None], dense[None])[0].numpy().astype(np.float64)
        tpl = r["normalisation"].invert(d @ hyps[h]["rotation"])
        s = r["normalisation"].scale
        e = r["energies"]
        q = orient.fit_quality(v / s, tpl / s, e["chamfer"], float("nan"), I.outlier_threshold)
        np.save(cache / f"{split}-{name}-h{h}-r{r['round']}.npy", tpl.astype(np.float32))
        refined.append({"h": h, "round": r["round"], "energies": e, "quality": q, "seconds": r["seconds"]})
    t_local0 = time.perf_counter()
    best = min(second, key=lambda r: orient.rule_score(r["energies"], orient.DEFAULT_RULE))
    R_loc = orient.local_grid(fitter, v, hyps[best["index"]]["rotation"], best["latent"], rng, n_step=1)
    t_local = time.perf_counter() - t_local0
    best = {"h": best["index"]}
    picked = first_idx
    coarse = coarse_all
    out = {"name": name, "split": split, "transform": tf.to_json(), "t_coarse": t_coarse, "t_local": t_local,
           "hyps": [{"up_name": h["up_name"], "yaw": h["yaw"], "source": h["source"], "err": errs[k][0],
                     "up_err": errs[k][1], "face_err": errs[k][2], "coarse": float(coarse[k])}
                    for k, h in enumerate(hyps)],
           "picked": picked, "oracle": oracle, "canonical": len(hyps) - 1, "refined": refined,
           "t_search": t_coarse + sum(x["seconds"] for x in refined),
           "local": {"from": best["h"], "err_before": errs[best["h"]][0],
                     "err_after": angle_errors(R_loc, tf.rotation)[0]}}
    atomic_write_bytes(path, json.dumps(out, indent=1, default=float).encode())
    return out


def run_split(split: str, n: int, cache: Path, start: int = 0) -> None:
    matcher = Matcher(overrides=FAST)
    cache.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(bodies(split, n)):
        if i < start:
            continue
        t = time.perf_counter()
        rec = study_body(matcher, split, i, name, cache)
        print(f"{split} {name}: {time.perf_counter() - t:.1f} s, oracle err {rec['hyps'][rec['oracle']]['err']:.1f}",
              flush=True)


# ----------------------------------------------------------------------------------------------------------
# report
def choose(rec: dict, rule: str) -> tuple[int, int]:
    """(hypothesis, round of its fit) a rule picks for one body; round 0: no fit (oracle, canonical)."""
    if rule == "coarse":
        return rec["picked"][0], 1
    if rule == "oracle":
        return rec["oracle"], 0
    if rule == "canonical":
        return rec["canonical"], 0
    rnd = 1 if rule.startswith("r1:") else 2
    cands = [r for r in rec["refined"] if r["round"] == rnd]
    return min(cands, key=lambda r: orient.rule_score(r["energies"], rule.removeprefix("r1:")))["h"], rnd


def pair_errors(recs: list[dict], chosen: list[int], cache: Path, geo: dict) -> list[float]:
    out = []
    n = len(recs)
    for a in range(n):
        for b in (a + 1, a + 3):
            if b >= n and n < 4:
                continue
            b %= n
            ra, rb = recs[a], recs[b]
            tf_a = ra["transform"]
            clean_b = load_shape(DATA / "meshes" / f"{rb['name']}.ply")
            va = FileTransform.from_json(tf_a).apply(load_shape(DATA / "meshes" / f"{ra['name']}.ply").vertices)
            vb = FileTransform.from_json(rb["transform"]).apply(clean_b.vertices)
            fa = cache / f"{ra['split']}-{ra['name']}-h{chosen[a][0]}-r{chosen[a][1]}.npy"
            fb = cache / f"{rb['split']}-{rb['name']}-h{chosen[b][0]}-r{chosen[b][1]}.npy"
            if not (fa.exists() and fb.exists()):  # a hypothesis without a fit (oracle, canonical)
                return []
            ta, tb = np.load(fa), np.load(fb)
            m = map_through_templates(va, ta.astype(np.float64), tb.astype(np.float64), vb)
            if rb["name"] not in geo:
                geo[rb["name"]] = GeodesicDistances(clean_b.vertices, clean_b.faces)
            e = geodesic_error(m.p2p_src_to_tgt, np.arange(len(va)), geo[rb["name"]])
            out.append((a, b, 100 * float(e.errors.mean())))
    return out


RULE_ORDER = ["canonical", "coarse", "r1:chamfer", "r1:chamfer+normal", *orient.RULES, "oracle"]


def load_split(cache: Path, split: str) -> list[dict]:
    recs = [json.loads(p.read_text()) for p in sorted(cache.glob(f"{split}-*.json"))]
    order = {n: i for i, n in enumerate(bodies(split, 10_000))}
    return sorted(recs, key=lambda r: order[r["name"]])


def rule_rows(recs: list[dict], cache: Path, geo: dict) -> tuple[list[dict], dict]:
    rows, pairs_of = [], {}
    for rule in RULE_ORDER:
        ch = [choose(r, rule) for r in recs]
        hy = [r["hyps"][c[0]] for r, c in zip(recs, ch)]
        pe = pair_errors(recs, ch, cache, geo)
        pairs_of[rule] = pe
        err = np.array([p[2] for p in pe])
        if rule == "canonical":
            sec = [0.0 for _ in recs]
        elif rule == "coarse":
            sec = [r["t_coarse"] for r in recs]
        elif rule == "oracle":
            sec = [float("nan") for _ in recs]
        elif rule.startswith("r1:"):
            sec = [r["t_coarse"] + sum(x["seconds"] for x in r["refined"] if x["round"] == 1) for r in recs]
        else:
            sec = [r["t_search"] for r in recs]
        rows.append({"rule": rule, "n_bodies": len(recs), "within30": float(np.mean([h["err"] < 30 for h in hy])),
                     "front_back": float(np.mean([h["up_err"] < 45 and h["face_err"] > 90 for h in hy])),
                     "up_wrong": float(np.mean([h["up_err"] >= 45 for h in hy])),
                     "mean_angle_err": float(np.mean([h["err"] for h in hy])), "n_pairs": len(err),
                     "pair_error_x100": float(err.mean()) if len(err) else float("nan"),
                     "pairs_over_15": float((err > 15).mean()) if len(err) else float("nan"),
                     "pair_error_both_right": float(np.mean([p[2] for p in pe if hy[p[0]]["err"] < 30
                                                             and hy[p[1]]["err"] < 30] or [np.nan])),
                     "seconds_per_body": float(np.mean(sec))})
    return rows, pairs_of


def calibrate(recs: list[dict], pairs: list[tuple], rule: str, grid=None) -> list[dict]:
    """Precision / recall of the warning (either body of a pair poor) against pairs over 15, per threshold."""
    q = []
    for r in recs:
        h, rnd = choose(r, rule)
        q.append(next(x["quality"] for x in r["refined"] if x["h"] == h and x["round"] == rnd))
    bad = np.array([p[2] > 15 for p in pairs])
    out = []
    grid = grid or [(u, c) for u in (0.02, 0.04, 0.06, 0.08, 0.1, 0.15, 0.2, 1.0)
                    for c in (0.03, 0.04, 0.05, 0.06, 0.08, 10.0)]
    for u, c in grid:
        poor = [orient.is_poor(x, u, c) for x in q]
        flag = np.array([poor[a] or poor[b] for a, b, _ in pairs])
        tp = int((flag & bad).sum())
        prec = tp / max(int(flag.sum()), 1)
        rec = tp / max(int(bad.sum()), 1)
        out.append({"max_unexplained": u, "max_chamfer": c, "flagged": int(flag.sum()), "bad": int(bad.sum()),
                    "precision": prec, "recall": rec, "f1": 2 * prec * rec / max(prec + rec, 1e-12)})
    return out


def _md_table(rows: list[dict]) -> str:
    head = ("| rule | bodies | within 30 deg | front/back | up wrong | mean angle err (deg) | pairs | "
            "pair error x100 | pairs > 15 | pair error, both right | s / body (search) |\n"
            "|---|---|---|---|---|---|---|---|---|---|---|\n")
    return head + "".join(
        f"| {r['rule']} | {r['n_bodies']} | {r['within30']:.2f} | {r['front_back']:.2f} | {r['up_wrong']:.2f} | "
        f"{r['mean_angle_err']:.1f} | {r['n_pairs']} | {r['pair_error_x100']:.2f} | {r['pairs_over_15']:.2f} | "
        f"{r['pair_error_both_right']:.2f} | {r['seconds_per_body']:.1f} |\n" for r in rows)


def report(cache: Path) -> int:
    geo: dict = {}
    res: dict = {}
    for split in ("val", "test"):
        recs = load_split(cache, split)
        if not recs:
            continue
        rows, pairs_of = rule_rows(recs, cache, geo)
        loc = [r["local"] for r in recs]
        res[split] = {"rows": rows, "recs": recs, "pairs": pairs_of,
                      "local": {"err_before": float(np.mean([x["err_before"] for x in loc])),
                                "err_after": float(np.mean([x["err_after"] for x in loc])),
                                "seconds": float(np.mean([r["t_local"] for r in recs]))}}
    val = [r for r in res["val"]["rows"] if r["rule"] in orient.RULES]
    best = max(val, key=lambda r: (r["within30"], -r["pair_error_x100"]))["rule"]
    cal = calibrate(res["val"]["recs"], res["val"]["pairs"][best], best)
    pick = max(cal, key=lambda c: (c["f1"], c["precision"]))
    test_cal = None
    if "test" in res:
        test_cal = calibrate(res["test"]["recs"], res["test"]["pairs"][best], best,
                             [(pick["max_unexplained"], pick["max_chamfer"])])[0]
    lines = ["# Orientation study (data_scripts/orientation_study.py)", "",
             "Bodies the shipped model never saw (humans, wide family) under random file conventions "
             "(openworld.random_transform: yaw 0-360, tilt <= 20 deg, Y/Z up, m/cm/mm, offsets); short fits "
             f"({FAST}, infer.orient_steps Chamfer steps) of each hypothesis. Rule chosen on val: **{best}**.", ""]
    for split in ("val", "test"):
        if split in res:
            L = res[split]["local"]
            lines += [f"## {split}", "", _md_table(res[split]["rows"]),
                      f"Local grid (tilt/yaw +-16 deg, 8 deg steps) around the {orient.DEFAULT_RULE} choice: mean "
                      f"rotation error {L['err_before']:.1f} -> {L['err_after']:.1f} deg, {L['seconds']:.1f} s/body.",
                      ""]
    lines += ["## Fit-quality warning (calibrated on val, pairs over 15 = bad)", "",
              f"Chosen: unexplained > {pick['max_unexplained']} or chamfer_rel > {pick['max_chamfer']}: val precision "
              f"{pick['precision']:.2f}, recall {pick['recall']:.2f} ({pick['flagged']} flagged, {pick['bad']} bad)."]
    if test_cal:
        lines.append(f"Test: precision {test_cal['precision']:.2f}, recall {test_cal['recall']:.2f} "
                     f"({test_cal['flagged']} flagged, {test_cal['bad']} bad).")
    if (OUT / "bench.json").exists():
        B = json.loads((OUT / "bench.json").read_text())
        lines += ["", "## Seconds per shape, default fit with the search vs --canonical (bench.json, side by side)", ""]
        lines += [f"- {r['name']}: default {r['search_total_s']:.0f} s (of which the orientation search "
                  f"{r['search_orient_s']:.0f} s)"
                  + (f", search without the facing check {r['search_alone_total_s']:.0f} s"
                     if "search_alone_total_s" in r else "")
                  + f", --canonical on the clean body {r['canonical_total_s']:.0f} s; decision error "
                  f"{r['err_deg']:.0f} deg" for r in B["rows"]]
        lines.append(f"- mean ratio {B['ratio_total']:.2f}"
                     + (f" (search without the facing check: {B['ratio_alone']:.2f})" if "ratio_alone" in B else ""))
    OUT.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(OUT / "table.md", ("\n".join(lines) + "\n").encode())
    js = {s: {"rows": r["rows"], "local": r["local"], "pairs": r["pairs"]} for s, r in res.items()}
    js.update({"chosen_rule": best, "warning": pick, "warning_test": test_cal, "calibration_grid": cal})
    atomic_write_bytes(OUT / "table.json", json.dumps(js, indent=1, default=float).encode())
    figure(res, OUT / "figure.png")
    print("\n".join(lines))
    return 0


def figure(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    w = 0.4
    for k, split in enumerate(s for s in ("val", "test") if s in res):
        rows = res[split]["rows"]
        x = np.arange(len(rows)) + k * w
        axes[0].bar(x, [r["within30"] for r in rows], w, label=split)
        axes[1].bar(x, [r["pair_error_x100"] for r in rows], w, label=split)
    for ax, t in zip(axes, ("share of bodies within 30 deg", "mean pair geodesic error x100")):
        ax.set_xticks(np.arange(len(RULE_ORDER)) + w / 2, RULE_ORDER, rotation=60, ha="right", fontsize=8)
        ax.set_title(t)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def bench(n: int, out: Path) -> int:
    """Seconds per shape of the default fit (search + facing check), the search alone and ``--canonical``.

    For each of ``n`` test bodies, one after the other: the default fit (``infer.orient=search`` with
    ``infer.orient_facing_check``) of the body under its file conventions, the same without the facing check,
    and the ``--canonical`` fit of the same body in the canonical frame (what a fit without any search costs).
    All with the default inference settings of the shipped model.
    """
    search = Matcher()
    alone = Matcher(overrides=["infer.orient_facing_check=false"])
    canon = Matcher(overrides=["infer.orient=canonical"])
    rows = []
    for i, name in enumerate(bodies("test", n)):
        clean = load_shape(DATA / "meshes" / f"{name}.ply")
        tf = random_transform(np.random.default_rng([SEEDS["test"], i]))
        filed = Shape(vertices=tf.apply(clean.vertices), faces=clean.faces, name=name)
        t0 = time.perf_counter()
        rs = search.fitter.fit(filed, use_cache=False)
        t1 = time.perf_counter()
        ra = alone.fitter.fit(filed, use_cache=False)
        t2 = time.perf_counter()
        rc = canon.fitter.fit(clean, use_cache=False)
        t3 = time.perf_counter()
        rows.append({"name": name, "search_total_s": t1 - t0, "search_orient_s": rs.timings["orient"],
                     "search_alone_total_s": t2 - t1, "canonical_total_s": t3 - t2,
                     "err_deg": orient.rotation_angle_deg(rs.rotation @ tf.rotation),
                     "err_deg_alone": orient.rotation_angle_deg(ra.rotation @ tf.rotation),
                     "facing_kept": rs.orientation.get("facing_check", {}).get("kept"),
                     "quality_search": rs.quality, "quality_canonical": rc.quality})
        print(json.dumps(rows[-1], default=float), flush=True)
    r = {"rows": rows,
         "ratio_total": float(np.mean([x["search_total_s"] / x["canonical_total_s"] for x in rows])),
         "ratio_alone": float(np.mean([x["search_alone_total_s"] / x["canonical_total_s"] for x in rows]))}
    atomic_write_bytes(out / "bench.json", json.dumps(r, indent=1, default=float).encode())
    print("mean ratio (default / canonical)", r["ratio_total"], "(search alone / canonical)", r["ratio_alone"])
    return 0


def main(argv=None) -> int:
    global DATA
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DATA, help="humans folder of the wide family (default data/humans_wide)")
    ap.add_argument("--split", choices=("val", "test"))
    ap.add_argument("--n", type=int, default=12)
    ap.add_argument("--start", type=int, default=0, help="first body index (split a split across processes)")
    ap.add_argument("--cache", type=Path, default=Path(__file__).resolve().parents[1] / ".cache" / "orientation")
    ap.add_argument("--report", action="store_true")
    ap.add_argument("--bench", type=int, default=0, metavar="N", help="time N default fits against --canonical")
    a = ap.parse_args(argv)
    DATA = a.data
    torch.set_num_threads(1)
    if a.report:
        return report(a.cache)
    if a.bench:
        OUT.mkdir(parents=True, exist_ok=True)
        return bench(a.bench, OUT)
    run_split(a.split, a.n, a.cache, a.start)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
