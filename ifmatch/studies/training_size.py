"""The supplementary's training-set size study (§5): error against the number of training bodies.

:func:`training_size_sweep` trains ifmatch and the surface-only template baseline (the 3D-CODED stand-in of
:func:`ifmatch.eval.benchmark.build_methods`) on the first N training bodies for each N, resumable per
(N, method), and scores both on one benchmark; :func:`merge_training_size` joins the results of sweeps over
several data folders (``data_scripts/merge_training_size.py``); :func:`write_training_size` writes the table and
the figure (``ifmatch experiments training-size``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from ..config import apply_overrides, config_hash, get_preset
from ..data.io import atomic_write_bytes
from ..errors import InputError
from ..eval.benchmark import evaluate_benchmark
from ..match import Matcher
from ..viz.plots import plot_sweep
from .runs import CANONICAL, SURFACE_ONLY_OVERRIDES, TrainingSets, check_benchmark, read_split, train_or_reuse
from .tables import write_table

__all__ = ["TRAINING_SIZES", "training_size_sweep", "merge_training_size", "write_training_size",
           "plot_training_size"]

#: Supplementary §5 training-set sizes (SURREAL shapes there, anny bodies here).
TRAINING_SIZES: tuple[int, ...] = (100, 500, 1000, 2000)


def training_size_sweep(
    data_dir: str | os.PathLike,
    bench_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    sizes: Sequence[int] = TRAINING_SIZES,
    preset: str = "cpu",
    *,
    variants: Sequence[str] = ("remeshed", "outliers_noise", "missing_parts"),
    methods: Sequence[str] = ("ifmatch", "surface_only"),
    seed: int = 0,
    extra_train_overrides: Sequence[str] = (),
    extra_infer_overrides: Sequence[str] = (),
    pairs: str | int = "consecutive",
    progress: bool = True,
    device: str = "cpu",
    clean_dir: str | os.PathLike | None = None,
) -> dict:
    """Error versus number of training bodies, for ifmatch and the surface-only template baseline.

    Supplementary §5 ("Training data"): 100, 500, 1000, 2000 training shapes, SHREC'19 scenarios 1, 3, 4
    (our ``remeshed``, ``outliers_noise``, ``missing_parts``). Each (size, method) trains on the first ``size``
    bodies of ``data_dir``'s training split into ``out_dir/n<size>/<method>-<hash>/``; finished runs are
    reused and killed runs resumed, so the sweep can be stopped and restarted. The preset's budget applies
    to every run (with a wall-time cap the larger sets see fewer epochs: say so when reporting).

    ``clean_dir`` (default ``data_dir``) is the humans folder whose test bodies ``bench_dir`` was made from, for
    the ground truth: a larger training folder of the same seed has the same test bodies under other names
    (``tr_reg_<n_train + i>``), so a benchmark made once can score sweeps over several folders; combine their
    results with :func:`merge_training_size`.

    Returns
    -------
    dict: ``sizes``, ``variants``, ``methods``, ``errors`` ({variant: {method: [error x 100 per size]}}),
    ``train_seconds`` ({method: [s per size]}), ``data_dirs`` (the training folder of each size); also written
    to ``out_dir/training_size.json`` / ``.md`` / ``.csv`` / ``.png``, rewritten after each size.
    """
    known = {"ifmatch": (), "surface_only": SURFACE_ONLY_OVERRIDES}
    for m in methods:
        if m not in known:
            raise InputError(f"unknown method {m!r}; choose from {', '.join(known)}")
    sizes = [int(s) for s in sizes]
    if not sizes or min(sizes) < 1:
        raise InputError(f"sizes must be positive integers, got {sizes}")
    data_dir, out = Path(data_dir), Path(out_dir)
    n_avail = len(read_split(data_dir)["train"])
    if max(sizes) > n_avail:
        raise InputError(f"{data_dir} has {n_avail} training bodies, the sweep asks for {max(sizes)}")
    check_benchmark(bench_dir, variants)
    data = TrainingSets(data_dir, progress)
    errors: dict[str, dict[str, list[float]]] = {v: {m: [] for m in methods} for v in variants}
    train_s: dict[str, list[float]] = {m: [] for m in methods}
    for n in sizes:
        matchers = {}
        for m in methods:
            cfg = apply_overrides(get_preset(preset), [f"train.seed={int(seed)}", *extra_train_overrides, *known[m]])
            run = out / f"n{n}" / f"{m}-{config_hash(cfg, ('data', 'model', 'loss', 'train'))[:8]}"
            if progress:
                print(f"[training size] {m} on {n} bodies -> {run}", flush=True)
            r = train_or_reuse(cfg, data.loader(cfg, limit=n), run, progress=progress, device=device)
            train_s[m].append(float(r["summary"].get("seconds") or float("nan")))
            infer = [*extra_infer_overrides] + (["infer.use_sdr=false"] if m == "surface_only" else [])
            matchers[m] = Matcher(r["checkpoint"], overrides=[CANONICAL, *infer], cache_dir=out / f"n{n}" / "fits" / m)
        res = evaluate_benchmark(bench_dir, matchers, out / f"n{n}" / "eval",
                                 clean_dir=data_dir if clean_dir is None else Path(clean_dir), pairs=pairs,
                                 seed=seed, progress=progress, variants=list(variants), keypoints="none")
        for v in variants:
            for m in methods:
                s = res.summary[v][m]
                errors[v][m].append(float(s["mean_error_x100"]) if s["status"] == "ok" else float("nan"))
        done = sizes[: len(train_s[methods[0]])]
        result = {"sizes": done, "variants": list(variants), "methods": list(methods), "errors": errors,
                  "train_seconds": train_s, "preset": preset, "seed": seed, "data_dirs": [str(data_dir)] * len(done)}
        write_training_size(result, out)  # after every size: a long sweep stopped later keeps what it measured
    return result


def merge_training_size(results: Sequence[Mapping[str, Any]]) -> dict:
    """One training-size result from several :func:`training_size_sweep` results (e.g. 100/500 bodies from one
    folder, 1000/2000 from a larger one), sorted by size.

    All must share preset, seed, variants and methods, and no size may appear twice (InputError otherwise).
    Results written before ``data_dirs`` was recorded get ``"unrecorded"`` for theirs.
    """
    if not results:
        raise InputError("merge_training_size: no results given")
    first = results[0]
    for r in results[1:]:
        for k in ("preset", "seed", "variants", "methods"):
            if r.get(k) != first.get(k):
                raise InputError(f"cannot merge training-size results with different {k}: "
                                 f"{first.get(k)!r} vs {r.get(k)!r}")
    rows = []  # (size, data_dir, {variant: {method: error}}, {method: seconds})
    for r in results:
        dirs = r.get("data_dirs") or ["unrecorded"] * len(r["sizes"])
        for i, n in enumerate(r["sizes"]):
            rows.append((int(n), dirs[i], {v: {m: r["errors"][v][m][i] for m in r["methods"]} for v in r["variants"]},
                         {m: r["train_seconds"][m][i] for m in r["methods"]}))
    sizes = [row[0] for row in rows]
    if len(set(sizes)) != len(sizes):
        raise InputError(f"merge_training_size: a size appears twice: {sorted(sizes)}")
    rows.sort(key=lambda row: row[0])
    variants, methods = list(first["variants"]), list(first["methods"])
    return {"sizes": [row[0] for row in rows], "variants": variants, "methods": methods,
            "errors": {v: {m: [row[2][v][m] for row in rows] for m in methods} for v in variants},
            "train_seconds": {m: [row[3][m] for row in rows] for m in methods},
            "preset": first["preset"], "seed": first["seed"], "data_dirs": [row[1] for row in rows]}


def write_training_size(result: Mapping[str, Any], out_dir: str | os.PathLike, notes: Sequence[str] = ()) -> Path:
    """Write ``training_size.json`` / ``.md`` / ``.csv`` / ``.png`` of a training-size result into ``out_dir``."""
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "training_size.json", json.dumps(dict(result), indent=1).encode())
    variants, methods, errors = result["variants"], result["methods"], result["errors"]
    header = ["training bodies"] + [f"{v} {m}" for v in variants for m in methods]
    rows = [[n] + [errors[v][m][i] for v in variants for m in methods] for i, n in enumerate(result["sizes"])]
    dirs = result.get("data_dirs") or []
    write_table(out, "training_size", header, rows, "Mean geodesic error x 100 versus training-set size",
                [f"preset {result['preset']!r}, seed {result['seed']}; surface_only = training with "
                 f"{', '.join(SURFACE_ONLY_OVERRIDES)}, tested without SDR (the 3D-CODED-like template baseline).",
                 *([f"training set of each size (its first n training bodies): "
                    f"{', '.join(f'{n}: {d}' for n, d in zip(result['sizes'], dirs))}"] if dirs else []),
                 *notes])
    fig = plot_training_size(result)
    fig.savefig(out / "training_size.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out / "training_size.json"


def plot_training_size(result: Mapping[str, Any]):
    """One panel per variant: error x 100 against the number of training bodies, one line per method.

    ``result`` is :func:`training_size_sweep`'s dict (or ``training_size.json`` read back). Returns the figure.
    """
    import matplotlib.pyplot as plt

    variants = list(result["variants"])
    fig, axes = plt.subplots(1, len(variants), figsize=(4 * len(variants), 3.2), squeeze=False)
    for ax, v in zip(axes[0], variants):
        plot_sweep(result["sizes"], result["errors"][v], ax=ax, xlabel="training bodies",
                   ylabel="mean geodesic error x 100", logx=True, title=v)
        ax.set_xticks(result["sizes"], [str(n) for n in result["sizes"]])
        ax.minorticks_off()
    fig.tight_layout()
    return fig
