"""Undo the file conventions of an open-world benchmark: a copy whose files are back in the canonical frame.

``ifmatch data open-world`` writes every file under its own transform ``x_file = scale * R @ x_clean + offset``
(random facing, up axis, unit, offset), stored in each ``variants.json`` entry. This script applies the inverse,
``FileTransform.invert``: ``x_clean = R.T @ (x_file - offset) / scale``, to every file and writes a benchmark of the same layout without
the transforms, so that a model can be scored on the held-out poses and shapes alone, apart from the
orientation decision (``ifmatch evaluate --benchmark OUT --clean DIR/test/clean --canonical``)::

    python data_scripts/canonical_frame_benchmark.py data/open_world/val/bench data/open_world_canonical/val

Vertex order, faces and ground-truth files are kept as they are (the ``.gt.npy`` files are copied).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

from ifmatch.data.openworld import FileTransform
from ifmatch.data.io import atomic_write_bytes, check_out_not_input, load_shape, save_cloud, save_mesh
from ifmatch.errors import InputError


def canonicalise(bench: Path, out: Path) -> int:
    index = json.loads((bench / "variants.json").read_text())
    check_out_not_input(out, bench)
    if out.exists() and any(out.iterdir()):
        raise InputError(f"{out} is not empty")
    entries = []
    for e in index["entries"]:
        t = e.get("transform")
        if t is None:
            raise InputError(f"{e['variant']}/{e['shape']} has no transform: not an open-world benchmark?")
        shape = load_shape(bench / e["file"])
        x = FileTransform.from_json(t).invert(shape.vertices)
        dst = out / e["file"]
        dst.parent.mkdir(parents=True, exist_ok=True)
        if shape.faces is not None and len(shape.faces):
            save_mesh(dst, x, shape.faces)
        else:
            save_cloud(dst, x)
        for key in ("gt", "keypoints"):
            if e.get(key):
                shutil.copyfile(bench / e[key], out / e[key])
        src = Path(e["source"])
        entries.append({**{k: v for k, v in e.items() if k != "transform"},
                        "source": str(src if src.is_absolute() else (bench / src).resolve())})
    atomic_write_bytes(out / "variants.json", json.dumps({**index, "entries": entries,
                                                           "canonicalised_from": str(bench.resolve())},
                                                          indent=1).encode())
    return len(entries)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("bench", type=Path, help="an open-world benchmark folder (with variants.json)")
    p.add_argument("out", type=Path, help="new, empty folder")
    a = p.parse_args(argv)
    try:
        n = canonicalise(a.bench, a.out)
    except InputError as exc:
        print(f"canonical_frame_benchmark: error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {n} files in the canonical frame to {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
