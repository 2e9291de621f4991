#!/usr/bin/env python
"""Copy the first N bodies of a split of a humans folder into a new humans folder (meshes, keypoints, template).

Used to make the small benchmark of the README (`data/test6`: the first 6 test bodies of `data/humans_cpu`).
"""

import argparse
import json
import shutil
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("src", type=Path, help="humans folder (from `ifmatch data humans`)")
    ap.add_argument("dst", type=Path, help="new folder")
    ap.add_argument("--split", default="test")
    ap.add_argument("-n", type=int, default=6)
    a = ap.parse_args()
    split = json.loads((a.src / "split.json").read_text())
    names = split[a.split][: a.n]
    (a.dst / "meshes").mkdir(parents=True, exist_ok=True)
    for n in names:
        shutil.copy(a.src / "meshes" / f"{n}.ply", a.dst / "meshes" / f"{n}.ply")
    kp = np.load(a.src / "keypoints.npz")
    np.savez(a.dst / "keypoints.npz", **{n: kp[n] for n in names})
    shutil.copy(a.src / "template.ply", a.dst / "template.ply")
    note = f"first {len(names)} {a.split} bodies of {a.src}"
    (a.dst / "split.json").write_text(json.dumps({**split, "train": [], "test": names, "note": note}))
    print(f"wrote {len(names)} bodies to {a.dst} ({note})")


if __name__ == "__main__":
    main()
