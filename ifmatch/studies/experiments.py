"""``ifmatch experiments {ablations,training-size,sweeps}``: the supplementary's studies from the command line.

The studies themselves are :mod:`ifmatch.studies.ablations` (§4), :mod:`ifmatch.studies.sweeps` (§5 noise and
clutter) and :mod:`ifmatch.studies.training_size` (§5 training data); every option value is checked while the
arguments are parsed, so a typo stops the command before the first training (one line, exit status 2).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from ..cli import device, int_list, name_list, nonnegative_int, positive_int, preset_name
from ..data.variants import VARIANTS
from .ablations import ABLATIONS, DEFAULT_VARIANTS, check_orderings, run_ablations
from .sweeps import run_sweeps
from .training_size import TRAINING_SIZES, training_size_sweep

__all__ = ["add_cli"]

TRAINING_SIZE_VARIANTS: tuple[str, ...] = ("remeshed", "outliers_noise", "missing_parts")


def _cli_ablations(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    table = run_ablations(args.data, args.bench, args.out, preset=args.preset, names=args.names or None,
                          seed=args.seed, extra_train_overrides=args.overrides, progress=not args.no_progress,
                          variants=args.variants, device=args.device)
    print((Path(args.out) / "ablations.md").read_text())
    for c in check_orderings(table):
        print(("holds:   " if c["holds"] else "fails:   ") + c["claim"])
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


def _cli_training_size(args: argparse.Namespace) -> int:
    training_size_sweep(args.data, args.bench, args.out, sizes=args.sizes, preset=args.preset, seed=args.seed,
                        extra_train_overrides=args.overrides, variants=args.variants,
                        progress=not args.no_progress, device=args.device, clean_dir=args.clean)
    print((Path(args.out) / "training_size.md").read_text())
    return 0


def _cli_sweeps(args: argparse.Namespace) -> int:
    run_sweeps(args.data, args.out, args.checkpoint, surface_only_checkpoint=args.surface_only_checkpoint,
               n_bodies=args.bodies, seed=args.seed, progress=not args.no_progress,
               extra_infer_overrides=args.infer_overrides)
    print((Path(args.out) / "sweeps.md").read_text())
    return 0


def _common(q: argparse.ArgumentParser, default_variants: tuple[str, ...]) -> None:
    """The options the ablations and the training-size sweep share."""
    q.add_argument("--data", required=True, type=Path, help="humans folder (`ifmatch data humans`)")
    q.add_argument("--bench", required=True, type=Path, help="benchmark folder (`ifmatch data variants`)")
    q.add_argument("--out", required=True, type=Path, help="output folder (runs, results, tables)")
    q.add_argument("--preset", default="cpu", type=preset_name, help="quick | cpu | paper (default: cpu)")
    q.add_argument("--seed", type=nonnegative_int, default=0)
    q.add_argument("--variants", default=list(default_variants), type=name_list(list(VARIANTS), "variant"),
                   help=f"comma-separated variants (default {','.join(default_variants)})")
    q.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="extra training override for every run (repeatable)")
    q.add_argument("--device", default="cpu", type=device, help="cpu, cuda or cuda:N")
    q.add_argument("--no-progress", action="store_true")


def add_cli(subparsers: Any) -> None:
    """``ifmatch experiments {ablations,training-size,sweeps}``."""
    p = subparsers.add_parser("experiments", help="the supplementary's ablations and training-size sweep",
                              description="Supplementary experiments (resumable: finished trainings are reused).")
    sub = p.add_subparsers(dest="experiment", required=True)

    a = sub.add_parser("ablations", help="train and evaluate the ablations (ablations.md / .csv)")
    _common(a, DEFAULT_VARIANTS)
    a.add_argument("--names", default=[], type=name_list(list(ABLATIONS), "ablation"),
                   help=f"comma-separated subset of: {', '.join(ABLATIONS)}")
    a.set_defaults(func=_cli_ablations)
    t = sub.add_parser("training-size", help="error versus training-set size (ifmatch vs surface-only)")
    _common(t, TRAINING_SIZE_VARIANTS)
    t.add_argument("--sizes", default=list(TRAINING_SIZES), type=int_list,
                   help=f"comma-separated training-set sizes (default {','.join(map(str, TRAINING_SIZES))})")
    t.add_argument("--clean", type=Path, default=None,
                   help="humans folder the benchmark was made from (default --data): a larger folder of the "
                   "same seed holds the same test bodies under other names")
    t.set_defaults(func=_cli_training_size)
    w = sub.add_parser("sweeps", help="noise and clutter sweeps of a trained model (sweeps.md, two figures)")
    w.add_argument("--data", required=True, type=Path, help="humans folder (`ifmatch data humans`): its test bodies")
    w.add_argument("--out", required=True, type=Path, help="output folder (benchmarks, fits, table, figures)")
    w.add_argument("--checkpoint", type=Path, default=None, help="model (default: the shipped one)")
    w.add_argument("--surface-only-checkpoint", type=Path, default=None,
                   help="also sweep the surface-only template model")
    w.add_argument("--bodies", type=positive_int, default=4, help="number of test bodies (consecutive pairs)")
    w.add_argument("--seed", type=nonnegative_int, default=0)
    w.add_argument("--set", dest="infer_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="inference override for the learned matchers (repeatable)")
    w.add_argument("--no-progress", action="store_true")
    w.set_defaults(func=_cli_sweeps)
