"""The supplementary's robustness sweeps (§5): error against the amount of one corruption.

Notebook ``06_robustness`` and ``ifmatch experiments sweeps`` share them.

:func:`level_sweep` makes one benchmark per corruption level (:func:`ifmatch.data.variants.make_variants` with
one amount changed) and scores every method on it with :func:`ifmatch.eval.benchmark.evaluate_benchmark`;
:func:`noise_sweep` (SHREC'19 scenario 3: 20% outliers plus Gaussian noise of varying sigma) and
:func:`clutter_sweep` (FAUST clutter at 10-30%) are its two supplementary instances, and :func:`run_sweeps`
runs both for a trained model beside the Euclidean baseline and writes the table and the two figures.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from ..data.variants import VARIANTS, make_variants
from ..data.io import atomic_write_bytes
from ..errors import InputError
from ..eval.baselines import euclidean_nn
from ..eval.benchmark import evaluate_benchmark
from ..match import Matcher
from ..viz.plots import plot_sweep
from .runs import CANONICAL, read_split
from .tables import write_table

__all__ = ["NOISE_SIGMAS", "CLUTTER_FRACTIONS", "level_sweep", "noise_sweep", "clutter_sweep", "run_sweeps",
           "plot_noise_sweep", "plot_clutter_sweep"]

#: Supplementary §5 levels: noise std (unit radii) of the outliers + noise sweep, clutter fractions.
NOISE_SIGMAS: tuple[float, ...] = (0.005, 0.01, 0.02, 0.05)
CLUTTER_FRACTIONS: tuple[float, ...] = (0.1, 0.15, 0.2, 0.25, 0.3)


def level_sweep(
    matcher_by_name: Mapping[str, Callable],
    clean_bodies: str | os.PathLike | Sequence[str | os.PathLike],
    variant: str,
    param: str,
    levels: Sequence[float],
    out_dir: str | os.PathLike | None = None,
    *,
    seed: int = 0,
    pairs: str | int = "consecutive",
    fixed: Mapping[str, Any] | None = None,
    progress: bool = False,
) -> dict:
    """Mean geodesic error x 100 of every method at every level of one corruption amount.

    For each level a benchmark ``out_dir/<variant>_<param>_<level>/`` is written with
    :func:`ifmatch.data.variants.make_variants` (``variant`` with ``param=level`` and ``fixed`` amounts) from the
    clean bodies and scored with :func:`ifmatch.eval.benchmark.evaluate_benchmark`.

    Parameters
    ----------
    matcher_by_name : dict name -> method (as ``evaluate_benchmark``'s ``methods``)
    clean_bodies : a humans folder (its test split) or a list of clean mesh files of one topology
    variant, param : e.g. ``"clutter", "fraction"``
    levels : the amounts
    out_dir : folder for the per-level benchmarks and results (default: a temporary folder, removed)

    Returns
    -------
    dict: ``variant``, ``param``, ``levels`` (list), ``errors`` ({method: [error x 100 per level]}),
    ``seconds`` ({method: [s/pair per level]}), ``out_dir`` (None for a temporary folder)
    """
    if variant not in VARIANTS:
        raise InputError(f"unknown variant {variant!r}; known: {', '.join(VARIANTS)}")
    levels = [float(x) for x in levels]
    if not levels:
        raise InputError("levels is empty")
    if not matcher_by_name:
        raise InputError("no methods to sweep")
    tmp = None
    if out_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="ifmatch_sweep_")
        root = Path(tmp.name)
    else:
        root = Path(out_dir)
    clean_dir = Path(clean_bodies) if isinstance(clean_bodies, (str, os.PathLike)) else None
    errors: dict[str, list[float]] = {m: [] for m in matcher_by_name}
    seconds: dict[str, list[float]] = {m: [] for m in matcher_by_name}
    try:
        for lv in levels:
            d = root / f"{variant}_{param}_{lv:g}"
            make_variants(clean_bodies, d / "bench", seed, variants=[variant],
                          **{variant: {**(fixed or {}), param: lv}})
            res = evaluate_benchmark(d / "bench", dict(matcher_by_name), d / "results", clean_dir=clean_dir,
                                     pairs=pairs, seed=seed, progress=progress, keypoints="none")
            for m in matcher_by_name:
                s = res.summary[variant][m]
                ok = s["status"] == "ok"
                errors[m].append(float(s["mean_error_x100"]) if ok else float("nan"))
                seconds[m].append(float(s["seconds_per_pair"]) if ok else float("nan"))
    finally:
        if tmp is not None:
            tmp.cleanup()
    return {"variant": variant, "param": param, "levels": levels, "errors": errors, "seconds": seconds,
            "out_dir": None if tmp is not None else root}


def noise_sweep(matcher_by_name: Mapping[str, Callable], clean_bodies, sigmas: Sequence[float] = NOISE_SIGMAS,
                out_dir: str | os.PathLike | None = None, *, variant: str = "outliers_noise", **kw) -> dict:
    """Supplementary §5, SHREC'19 setting: 20% outliers (sigma 0.1) plus Gaussian noise ``sigma`` on the rest.

    ``variant="noisy_cloud"`` sweeps plain surface noise instead. Returns :func:`level_sweep`'s dict.
    """
    param = {"outliers_noise": "noise_sigma", "outliers": "noise_sigma", "noisy_cloud": "sigma",
             "dense_noisy_cloud": "sigma", "clutter": "sigma"}.get(variant)
    if param is None:
        raise InputError(f"noise_sweep: variant {variant!r} has no noise amount")
    return level_sweep(matcher_by_name, clean_bodies, variant, param, sigmas, out_dir, **kw)


def clutter_sweep(matcher_by_name: Mapping[str, Callable], clean_bodies,
                  fractions: Sequence[float] = CLUTTER_FRACTIONS, out_dir: str | os.PathLike | None = None,
                  **kw) -> dict:
    """Supplementary §5, FAUST setting: point clouds with a fraction of uniform clutter points (10-30%)."""
    return level_sweep(matcher_by_name, clean_bodies, "clutter", "fraction", fractions, out_dir, **kw)


def run_sweeps(
    data_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    checkpoint: str | os.PathLike | None = None,
    *,
    surface_only_checkpoint: str | os.PathLike | None = None,
    n_bodies: int = 4,
    sigmas: Sequence[float] = NOISE_SIGMAS,
    fractions: Sequence[float] = CLUTTER_FRACTIONS,
    seed: int = 0,
    fixed: Mapping[str, Any] | None = None,
    extra_infer_overrides: Sequence[str] = (),
    progress: bool = True,
) -> dict:
    """Both supplementary §5 sweeps for a trained model, Euclidean NN and (optionally) the surface-only model.

    The first ``n_bodies`` test bodies of ``data_dir`` (a humans folder) are corrupted at every level
    (:func:`noise_sweep`: 20% outliers + Gaussian noise ``sigmas``; :func:`clutter_sweep`: ``fractions`` of
    clutter points), consecutive pairs are matched. Fits are cached on disk per method under
    ``out_dir/fits/`` (a rerun only scores), benchmarks and per-level results under ``out_dir/noise`` and
    ``out_dir/clutter``.

    Writes ``sweeps.json``, ``sweeps.md`` and the two figures ``noise_sweep.png`` / ``clutter_sweep.png``.

    Returns
    -------
    dict: ``noise`` and ``clutter`` (each :func:`level_sweep`'s dict without ``out_dir``), ``bodies``,
    ``checkpoint``, ``seed``
    """
    import matplotlib.pyplot as plt

    data_dir, out = Path(data_dir), Path(out_dir)
    test = read_split(data_dir)["test"]
    if not 2 <= int(n_bodies) <= len(test):
        raise InputError(f"n_bodies must be between 2 and {len(test)} (test bodies of {data_dir}), got {n_bodies}")
    bodies = [data_dir / "meshes" / f"{n}.ply" for n in test[: int(n_bodies)]]
    out.mkdir(parents=True, exist_ok=True)
    infer = list(extra_infer_overrides)
    methods: dict[str, Callable] = {
        "ifmatch": Matcher(Path(checkpoint) if checkpoint else None, overrides=[CANONICAL, *infer],
                           cache_dir=out / "fits" / "ifmatch")}
    if surface_only_checkpoint is not None:
        methods["surface_only"] = Matcher(Path(surface_only_checkpoint), overrides=[CANONICAL, *infer, "infer.use_sdr=false"],
                                          cache_dir=out / "fits" / "surface_only")
    methods["euclidean"] = euclidean_nn
    kw = dict(seed=seed, fixed=dict(fixed or {}), progress=progress)
    noise = noise_sweep(methods, bodies, sigmas=sigmas, out_dir=out / "noise", **kw)
    clutter = clutter_sweep(methods, bodies, fractions=fractions, out_dir=out / "clutter", **kw)
    for r in (noise, clutter):
        r.pop("out_dir", None)
    for stem, plot in (("noise_sweep", plot_noise_sweep(noise)), ("clutter_sweep", plot_clutter_sweep(clutter))):
        plot[0].savefig(out / f"{stem}.png", dpi=120, bbox_inches="tight")
        plt.close(plot[0])
    result = {"noise": noise, "clutter": clutter, "bodies": [b.stem for b in bodies],
              "checkpoint": str(methods["ifmatch"].checkpoint), "seed": seed}
    atomic_write_bytes(out / "sweeps.json", json.dumps(result, indent=1).encode())
    names = list(methods)
    rows = [[f"outliers 20% + noise sigma {lv:g}"] + [noise["errors"][m][i] for m in names]
            for i, lv in enumerate(noise["levels"])]
    rows += [[f"clutter {100 * lv:g}%"] + [clutter["errors"][m][i] for m in names]
             for i, lv in enumerate(clutter["levels"])]
    write_table(out, "sweeps", ["setting"] + names, rows, "Noise and clutter sweeps: mean geodesic error x 100",
                [f"{len(bodies)} held-out bodies of {data_dir} ({', '.join(b.stem for b in bodies)}), "
                 f"consecutive pairs, seed {seed}; model {result['checkpoint']}.",
                 "surface_only: the model trained without SDR, smoothness and volume terms, fitted without SDR."])
    return result


def plot_noise_sweep(noise: Mapping[str, Any]):
    """Error x 100 against the noise sigma (log axis) of :func:`noise_sweep`'s result. Returns ``(fig, ax)``."""
    fig, ax = plot_sweep(noise["levels"], noise["errors"], xlabel="noise sigma (unit radii)",
                         ylabel="mean geodesic error x 100", logx=True,
                         title="20% outliers + Gaussian noise on the rest")
    ax.set_xticks(noise["levels"], [f"{s:g}" for s in noise["levels"]])
    ax.minorticks_off()
    return fig, ax


def plot_clutter_sweep(clutter: Mapping[str, Any]):
    """Error x 100 against the clutter percentage of :func:`clutter_sweep`'s result. Returns ``(fig, ax)``."""
    return plot_sweep([100 * f for f in clutter["levels"]], clutter["errors"], xlabel="clutter (% of points)",
                      ylabel="mean geodesic error x 100", title="clutter points")
