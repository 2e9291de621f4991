#!/usr/bin/env python
"""Render 24 bodies of the wide training family and 24 of the open-world benchmark (docs/figures/).

Example: ``python data_scripts/figure_body_families.py --out docs/figures``

The wide bodies are the first 24 training bodies of ``ifmatch data humans --family wide --seed SEED``; the
open-world bodies are the clean test bodies of ``ifmatch data open-world --seed SEED`` (same streams), drawn
without the corrupted variants. Each tile is titled with its pose template and age / weight / muscle / height.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ifmatch.data import humans, openworld, poses
from ifmatch.viz.render import render_gallery


def _title(rec: dict) -> str:
    p, ph = rec["pose"], rec["phenotype"]
    t = p["template"]
    if p["parts"]:
        t += " (" + "/".join(p["parts"][g][:9] for g in ("legs", "arm_l", "arm_r", "torso") if g in p["parts"]) + ")"
    return (f"{t}\nage {rec['morphological_age']:.0f}, w {ph['weight']:.2f}, m {ph['muscle']:.2f}, "
            f"h {ph['height']:.2f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("docs/figures"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--topology", default=humans.DEFAULT_TOPOLOGY)
    args = ap.parse_args(argv)
    model = humans.load_anny(args.topology)
    rig = poses.PoseRig.from_model(model)
    faces = model.get_triangular_faces().numpy().astype(np.int64)

    streams = humans._split_streams(args.seed)["train"]
    wide = humans.draw_split(model, rig, faces, args.n, streams, "wide", bent_fraction=None,
                             max_inside_fraction=humans.MAX_INSIDE_FRACTION, max_rounds=50)
    root = np.random.SeedSequence([args.seed, openworld.OPEN_WORLD_TAG, openworld.SPLITS["test"]])
    shape_ss, pose_ss = root.spawn(2)
    ow = humans.draw_split(model, rig, faces, args.n, {"shape": shape_ss, "pose": pose_ss}, "open_world",
                           bent_fraction=0.0, max_inside_fraction=humans.MAX_INSIDE_FRACTION, max_rounds=50)
    args.out.mkdir(parents=True, exist_ok=True)
    for name, bodies in (("body_family_wide", wide), ("body_family_open_world", ow)):
        items = [(_title(r), v, faces, None) for v, r in zip(bodies.vertices, bodies.records)]
        path = args.out / f"{name}.png"
        render_gallery(items, path, ncols=8, camera=(25.0, 10.0), window_size=(260, 340))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
