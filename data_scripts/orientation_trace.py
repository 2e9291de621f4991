"""Where does the orientation search lose a shape? Every hypothesis against the file's true transform.

For each named shape of an open-world benchmark (``ifmatch data open-world``), this reruns the search of
:mod:`ifmatch.orient` step by step with the checkpoint's inference settings (same seed and random stream as a
fit) and prints, per shape: how many hypotheses there are and the angle of the nearest one to the truth; that
hypothesis' rank in the coarse ranking; the coarse top entries; round 1 and round 2 of the short fits (angle to
the truth and rule score, best first); and, with ``--all-yaws``, a short fit (``infer.orient_first_steps``) of
every hypothesis whose up direction is within 25 degrees of the true one, ranked by the same rule: whether the
short fits would have told the right facing had round 1 tried every yaw. With ``--full-yaws 240,60`` the
search's decision (the best of round 2) and that decision turned by each given yaw about up are fitted in full:
angle to the truth, the share of points left unexplained and the final Chamfer, and the same after the field
refinement when ``--set infer.refine_steps=N`` asks for one. The last line is a JSON record.

    python data_scripts/orientation_trace.py data/open_world/val/bench owval_004 --all-yaws
    python data_scripts/orientation_trace.py data/open_world/val/bench owval_000 owval_004 --variant remeshed
    python data_scripts/orientation_trace.py data/open_world/val/bench owval_004 --full-yaws 240,60 \
        --set infer.refine_steps=100
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from ifmatch import orient
from ifmatch.data.io import load_shape
from ifmatch.infer import ORIENT_STREAM
from ifmatch.match import Matcher
from ifmatch.paths import ASSETS_DIR

UP_WITHIN_DEG = 25.0  # a file is tilted by up to 20 degrees from its axis


def up_error_deg(rotation: np.ndarray, true_rotation: np.ndarray) -> float:
    """Angle between the canonical up (+Y) a hypothesis ``rotation`` (file -> canonical) puts in the file and
    the true one (``true_rotation``: clean -> file, as ``transforms.json`` stores it)."""
    e = np.array([0.0, 1.0, 0.0])
    u, t = np.asarray(rotation).T @ e, np.asarray(true_rotation) @ e
    return float(np.degrees(np.arccos(np.clip(u @ t, -1.0, 1.0))))


def trace(fitter, shape, true_rotation: np.ndarray, *, seed: int = 0, all_yaws: bool = False) -> dict:
    """The search's steps for ``shape`` (a loaded file) with every hypothesis' angle to the truth."""
    I = fitter.cfg.infer
    Rt = np.asarray(true_rotation, np.float64)
    inp = fitter.prepare(shape, seed)
    rng = np.random.default_rng([int(seed), ORIENT_STREAM])
    v = np.asarray(shape.vertices, np.float64)
    hyps = orient.hypotheses(v, I.orient_yaws, principal=I.orient_principal)
    templates = orient.deformed_training_templates(fitter, rng)
    coarse = orient.coarse_scores(fitter, v, hyps, templates, rng, n_latents=I.orient_latents)
    angle = np.array([orient.rotation_angle_deg(h["rotation"] @ Rt) for h in hyps])
    rank = np.empty(len(hyps), int)
    rank[np.argsort(coarse, kind="stable")] = np.arange(len(hyps))
    first: list = []
    second = orient.two_rounds(fitter, inp, hyps, coarse, templates, rng, first_round=first)

    def rows(results):
        return sorted([{"angle": float(angle[r["index"]]), "score": float(r["score"]), "index": int(r["index"])}
                       for r in results], key=lambda r: r["score"])

    nearest = int(np.argmin(angle))
    out = {"n_hypotheses": len(hyps), "nearest_angle": float(angle[nearest]),
           "nearest_coarse_rank": int(rank[nearest]),
           "coarse_top": [{"angle": float(angle[i]), "coarse": float(coarse[i])}
                          for i in np.argsort(coarse, kind="stable")[:8]],
           "round1": rows(first), "round2": rows(second)}
    out["decided_angle"] = out["round2"][0]["angle"] if out["round2"] else float("nan")
    out["decided_rotation"] = (np.asarray(hyps[out["round2"][0]["index"]]["rotation"]).tolist()
                               if out["round2"] else None)
    if all_yaws:
        near_up = [i for i, h in enumerate(hyps) if up_error_deg(h["rotation"], Rt) <= UP_WITHIN_DEG]
        fits = []
        for i in near_up:
            r = orient.refine(fitter, inp, hyps[i], templates, rng, steps=I.orient_first_steps)
            fits.append({"angle": float(angle[i]), "score": float(orient.rule_score(r["energies"], I.orient_rule)),
                         "index": int(i)})
        fits.sort(key=lambda r: r["score"])
        out["all_yaws"] = fits
        best_near = [k for k, r in enumerate(fits) if r["angle"] <= 30.0]
        out["all_yaws_rank_within_30"] = best_near[0] if best_near else None
    return out


def full_fits(fitter, shape, true_rotation: np.ndarray, decided: np.ndarray, yaws: list[float], *,
              seed: int = 0) -> list[dict]:
    """The traced decision ``decided`` (file -> canonical) and its turns by ``yaws`` degrees about up, each
    fitted in full (and refined when ``infer.refine_steps`` > 0): angle to the truth, unexplained share and
    final Chamfer, before and after."""
    Rt = np.asarray(true_rotation, np.float64)
    v = np.asarray(shape.vertices, np.float64)
    out = []
    for y in [0.0, *yaws]:
        R = orient.yaw_rotation(float(y)) @ np.asarray(decided, np.float64)
        ff = fitter._fit_in_frame(fitter.prepare(shape, seed),
                                  orient.Decision(R, orient.frame_normalisation(v, R), "search"))
        tpl = fitter.template_in_input_frame(ff.inp, ff.latent, ff.rotation)
        row = {"yaw": float(y), "angle": float(orient.rotation_angle_deg(R @ Rt)),
               "unexplained": float(fitter._unexplained(ff.inp, tpl)), "chamfer": float(ff.score)}
        if fitter.cfg.infer.refine_steps > 0:
            refined, _ = fitter.refine_field(ff.inp, ff.latent, ff.rotation)
            tpl = fitter.template_in_input_frame(ff.inp, ff.latent, ff.rotation, refined)
            row.update(refined_unexplained=float(fitter._unexplained(ff.inp, tpl)),
                       refined_chamfer=float(fitter.final_score(ff.inp, ff.latent, ff.rotation, refined)))
        out.append(row)
    return out


def _fmt(rows: list[dict], key: str) -> str:
    return ", ".join(f"{r['angle']:.0f} ({r[key]:.3f})" for r in rows)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("bench", type=Path, help="an open-world split's bench folder (holds transforms.json)")
    p.add_argument("shapes", nargs="+", help="shape names, e.g. owval_004")
    p.add_argument("--variant", default="remeshed", help="the variant folder (default remeshed)")
    p.add_argument("--checkpoint", type=Path, default=ASSETS_DIR / "model_cpu.pt")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--all-yaws", action="store_true",
                   help="also short-fit every hypothesis whose up is within 25 degrees of the true up")
    p.add_argument("--full-yaws", default=None, metavar="DEG,DEG",
                   help="also fit in full the search's decision and it turned by these yaws (degrees)")
    args = p.parse_args(argv)
    try:
        yaws = [float(a) for a in args.full_yaws.split(",")] if args.full_yaws else None
    except ValueError:
        p.error(f"--full-yaws takes degrees separated by commas, got {args.full_yaws!r}")
    transforms = json.loads((args.bench / "transforms.json").read_text())
    fitter = Matcher(args.checkpoint, overrides=args.overrides).fitter
    records = {}
    for name in args.shapes:
        key = f"{args.variant}/{name}"
        if key not in transforms:
            p.error(f"{key} is not in {args.bench / 'transforms.json'}")
        files = [f for f in sorted((args.bench / args.variant).glob(f"{name}.*"))
                 if f.suffix in (".ply", ".obj", ".off", ".xyz", ".pts")]
        if not files:
            p.error(f"no mesh or cloud file for {key} under {args.bench / args.variant}")
        shape, true_rotation = load_shape(files[0]), np.asarray(transforms[key]["rotation"])
        t = trace(fitter, shape, true_rotation, all_yaws=args.all_yaws)
        records[name] = t
        print(f"## {key}: {t['n_hypotheses']} hypotheses, nearest {t['nearest_angle']:.0f} deg at coarse rank "
              f"{t['nearest_coarse_rank']}; decided {t['decided_angle']:.0f} deg")
        print("- coarse top (deg to the truth, Chamfer):", _fmt(t["coarse_top"], "coarse"))
        print("- round 1 (deg, rule score, best first):", _fmt(t["round1"], "score"))
        print("- round 2:", _fmt(t["round2"], "score"))
        if "all_yaws" in t:
            print(f"- every yaw about the true up, short fits (best first; first within 30 deg at rank "
                  f"{t['all_yaws_rank_within_30']}):", _fmt(t["all_yaws"], "score"))
        if yaws is not None:
            t["full_fits"] = full_fits(fitter, shape, true_rotation, np.asarray(t["decided_rotation"]), yaws)
            for r in t["full_fits"]:
                after = (f"; refined: unexplained {r['refined_unexplained']:.3f}, Chamfer {r['refined_chamfer']:.5f}"
                         if "refined_unexplained" in r else "")
                print(f"- in full, decision turned by {r['yaw']:g}: {r['angle']:.0f} deg, unexplained "
                      f"{r['unexplained']:.3f}, Chamfer {r['chamfer']:.5f}{after}")
        sys.stdout.flush()
    print(json.dumps({"bench": str(args.bench), "variant": args.variant, "shapes": records}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
