"""``ifmatch demo``: the main job on built-in defaults (the README's first command).

1. Takes two held-out anny bodies (seed 1000, full 13,348-vertex topology: not the training topology, and
   not the training seed) and corrupts the source with a benchmark variant (default: noisy point cloud). The
   default pair ships with the package (``ifmatch/assets/demo_bodies.npz``, written by
   :func:`write_demo_bodies` from :func:`ifmatch.data.humans.make_humans`), so the demo does not wait for
   anny's one-off asset cache (minutes on a fresh clone); another ``--seed`` or ``--topology`` makes new
   bodies with anny.
2. Matches the corrupted source to the clean target with the shipped model (``ifmatch/assets/model_cpu.pt``)
   or ``--checkpoint``; without either it stops with a one-line error (it never trains a model: the shipped
   one is committed). Torch runs on one thread unless ``--threads`` / ``IFMATCH_THREADS`` say otherwise
   (``docs/threads.md``).
3. Writes the colour-transfer picture, the variants gallery and the map, and prints the mean geodesic error
   (Princeton protocol, x 100) of ifmatch and of the Euclidean nearest-neighbour baseline on the same pair.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from ..checkpoint import default_checkpoint
from ..data import corrupt
from ..data.cache import atomic_write
from ..data.humans import make_humans
from ..data.io import Shape, load_mesh, save_cloud, save_map
from ..errors import InputError
from ..eval import baselines, geodesics, metrics
from ..match import Matcher
from ..paths import ASSETS_DIR
from ..viz.render import gallery_of_variants, render_pair_colour_transfer

DEMO_SEED, DEMO_TOPOLOGY = 1000, "anny-noeyes-notongue"
DEMO_BODIES = ASSETS_DIR / "demo_bodies.npz"


def write_demo_bodies(path: Path = DEMO_BODIES, *, seed: int = DEMO_SEED, topology: str = DEMO_TOPOLOGY) -> Path:
    """Make the demo's two held-out bodies with anny and store them (how ``assets/demo_bodies.npz`` was made).

    The file holds ``names`` (2,), ``vertices`` (2, V, 3) float64 exactly as :func:`ifmatch.data.io.load_mesh`
    reads the bodies that ``make_humans(out, n_train=1, n_test=2, seed=seed, topology=topology)`` writes,
    ``faces`` (F, 3) int64 (shared: vertex index = ground truth), ``seed`` and ``topology``.
    """
    with tempfile.TemporaryDirectory(prefix="ifmatch-demo-") as tmp:
        make_humans(Path(tmp), n_train=1, n_test=2, seed=seed, topology=topology, progress=True)
        names = json.loads((Path(tmp) / "split.json").read_text())["test"]
        meshes = [load_mesh(Path(tmp) / "meshes" / f"{n}.ply") for n in names]
    arrays = dict(names=np.array(names), vertices=np.stack([m.vertices for m in meshes]), faces=meshes[0].faces,
                  seed=np.array(seed), topology=np.array(topology))
    return atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


def _demo_pair(out: Path, seed: int, topology: str) -> tuple[list[str], Shape, Shape, str]:
    """(names, source, target, where they came from): the shipped pair for the defaults, else new anny bodies."""
    if (seed, topology) == (DEMO_SEED, DEMO_TOPOLOGY) and DEMO_BODIES.is_file():
        with np.load(DEMO_BODIES) as z:
            names = [str(n) for n in z["names"]]
            shapes = [Shape(vertices=z["vertices"][i], faces=z["faces"], name=names[i]) for i in range(2)]
        return names, shapes[0], shapes[1], f"shipped with the package ({DEMO_BODIES.name})"
    bodies = out / "bodies"
    if not (bodies / "split.json").exists():
        make_humans(bodies, n_train=1, n_test=2, seed=seed, topology=topology, progress=True)
    names = json.loads((bodies / "split.json").read_text())["test"]
    shapes = [load_mesh(bodies / "meshes" / f"{n}.ply") for n in names[:2]]
    return names[:2], shapes[0], shapes[1], f"made by anny in {bodies}"


def run_demo(out: Path, *, checkpoint: Path | None = None, variant: str = "noisy_cloud", seed: int = DEMO_SEED,
             topology: str = DEMO_TOPOLOGY, n_eval: int = 1000) -> dict:
    """Run the demo; returns the printed summary as a dict (also written to ``out/summary.json``).

    ``checkpoint`` None means the shipped model (:func:`ifmatch.checkpoint.default_checkpoint`, an
    :class:`~ifmatch.errors.InputError` if the checkout lacks it).
    """
    out = Path(out)
    t0 = time.perf_counter()
    if checkpoint is None:
        checkpoint, label = default_checkpoint(), "shipped model"
    else:
        label = f"checkpoint {checkpoint}"
    out.mkdir(parents=True, exist_ok=True)
    names, src_clean, tgt, origin = _demo_pair(out, seed, topology)
    v = corrupt.make_variant(variant, src_clean.vertices, src_clean.faces, seed)
    src = Shape(vertices=v.points, faces=v.faces, name=f"{names[0]}-{variant}")
    if v.faces is None:
        save_cloud(out / f"source_{variant}.ply", v.points)
    t_data = time.perf_counter() - t0

    # no per-fit wall-time cap here: the demo's number must not depend on how loaded the machine is (under load
    # the preset's 60 s cap cut both fits short and the same command gave 7.72 instead of 3.43)
    # the demo's bodies are made in the canonical frame: no orientation search (its map stays as it was)
    matcher = Matcher(checkpoint, overrides=["infer.time_budget_s=none", "infer.orient=canonical"])
    res, timings = matcher.match(src, tgt, seed=0)
    p2p = res.p2p_src_to_tgt
    save_map(out / "map_source_to_target.txt", p2p)
    p2p_eucl = baselines.euclidean_nn(src, tgt)

    # error on n_eval random evaluable source points (geodesic rows cost ~10 ms each on 13k vertices)
    rng = np.random.default_rng(0)
    ok = np.flatnonzero(v.gt >= 0)
    pick = rng.choice(ok, size=min(n_eval, len(ok)), replace=False)
    geo = geodesics.GeodesicDistances(tgt.vertices, tgt.faces)
    errs = {}
    for name, m in (("ifmatch", p2p), ("euclidean_nn", p2p_eucl)):
        r = metrics.geodesic_error(m[pick], v.gt[pick], geo)
        errs[name] = float(r.mean_x100)
    render_pair_colour_transfer(src.vertices, src.faces, tgt.vertices, tgt.faces, p2p,
                                path=out / "colour_transfer.png")
    render_pair_colour_transfer(src.vertices, src.faces, tgt.vertices, tgt.faces, p2p_eucl,
                                path=out / "colour_transfer_euclidean.png")
    gallery_of_variants(src_clean.vertices, src_clean.faces, out / "variants_gallery.png", seed)
    summary = {
        "model": label,
        "pair": [names[0], names[1]],
        "bodies": origin,
        "variant": variant,
        "n_source_points": int(len(src.vertices)),
        "n_eval_points": int(len(pick)),
        "geodesic_error_x100": errs,
        "seconds": {"data": round(t_data, 2), "fit_source": round(timings["fit_source"], 2),
                    "fit_target": round(timings["fit_target"], 2), "map": round(timings["map"], 3),
                    "total": round(time.perf_counter() - t0, 2)},
        "files": sorted(p.name for p in out.glob("*.png")) + ["map_source_to_target.txt"],
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    return summary


def add_cli(sub) -> None:
    p = sub.add_parser("demo", help="make two held-out bodies, match a corrupted pair, write the picture",
                       description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    p.add_argument("--checkpoint", type=Path, default=None, help="model (default: the shipped model)")
    p.add_argument("--variant", default="noisy_cloud", help="corruption of the source (see `ifmatch data variants`)")
    p.add_argument("--seed", type=int, default=1000, help="seed of the held-out bodies and the corruption")
    p.add_argument("--topology", default="anny-noeyes-notongue", help="anny topology of the demo bodies")
    p.set_defaults(func=_cli)


def _cli(args: argparse.Namespace) -> int:
    if args.variant not in corrupt.VARIANTS:
        raise InputError(f"unknown variant {args.variant!r}; choose one of {sorted(corrupt.VARIANTS)}")
    s = run_demo(args.out, checkpoint=args.checkpoint, variant=args.variant, seed=args.seed, topology=args.topology)
    print(f"model: {s['model']}")
    print(f"bodies: {s['bodies']}")
    print(f"pair: {s['pair'][0]} ({s['variant']}, {s['n_source_points']} points) -> {s['pair'][1]} (clean mesh)")
    for k, v in s["geodesic_error_x100"].items():
        print(f"mean geodesic error x100 ({s['n_eval_points']} source points), {k}: {v:.2f}")
    print("seconds: " + ", ".join(f"{k} {v}" for k, v in s["seconds"].items()))
    print(f"wrote {args.out}/colour_transfer.png, variants_gallery.png, map_source_to_target.txt, summary.json")
    return 0
