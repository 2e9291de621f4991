"""The supplementary's experiments as data and runners: ablations (§4), training-size, noise and clutter sweeps (§5).

Notebooks ``06_robustness`` / ``07_ablations`` and the command line (``ifmatch experiments``) share them.

Ablations
---------
:data:`ABLATIONS` maps a name to an :class:`Ablation`: config overrides for **training** (strict
``section.key=value`` strings for :func:`ifmatch.config.apply_overrides`) and for **inference** (applied by
:class:`ifmatch.match.Matcher` at test time), a description that states the train / test objective, and the
paper's numbers (supplementary Table "ablation", mean geodesic error x 100 on SHREC'19 and FAUST-remesh).
Entries with ``kind == "fidelity"`` are not in the paper: they switch one piece from the paper's version to
what the authors' public code does (``docs/method_notes.md``), so a run can measure which is better.

Ablations whose training overrides are equal share one training (``ours``, ``te_wo_sdr``, ``wo_chamfer``,
``test_time_dropout``): :func:`training_groups` deduplicates them and :func:`run_ablations` trains each
distinct configuration once, in ``out_dir/<train_key>/`` (resumable: a finished run is reused, a killed one
is resumed from its last checkpoint).

Sweeps
------
:func:`level_sweep` makes one benchmark per corruption level (``ifmatch.data.corrupt.make_variants`` with one
amount changed) and scores every method on it with :func:`ifmatch.eval.benchmark.evaluate_benchmark`;
:func:`noise_sweep` (SHREC'19 scenario 3: 20% outliers plus Gaussian noise of varying sigma) and
:func:`clutter_sweep` (FAUST clutter at 10-30%) are its two supplementary instances.
:func:`training_size_sweep` trains ifmatch and the surface-only template baseline (the 3D-CODED stand-in of
``ifmatch.eval.benchmark.build_methods``) on the first N training bodies for each N, resumable per (N, method).

Caveat printed beside every table: our bodies are anny synthetic humans, not SHREC'19 or FAUST, and the
models are far smaller than the paper's, so compare **orderings**, not values (:func:`check_orderings`).
"""

from __future__ import annotations

import argparse
import csv
import io as _io
import json
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ..errors import InputError

__all__ = [
    "Ablation", "ABLATIONS", "PAPER_ABLATIONS", "FIDELITY_ABLATIONS", "SURFACE_ONLY_OVERRIDES",
    "DEFAULT_VARIANTS", "NOISE_SIGMAS", "CLUTTER_FRACTIONS", "TRAINING_SIZES",
    "ablation_config", "train_key", "training_groups", "train_or_reuse", "run_ablations", "read_ablation_table",
    "check_orderings", "render_template_per_ablation", "level_sweep", "noise_sweep", "clutter_sweep",
    "training_size_sweep", "merge_training_size", "write_training_size", "plot_training_size", "plot_noise_sweep",
    "plot_clutter_sweep", "run_sweeps",
    "add_cli",
]

#: The model trained without the field regularisers (no SDR, smoothness or volume): the surface-only,
#: 3D-CODED-like template baseline (same as ``ifmatch evaluate --methods surface_only``).
SURFACE_ONLY_OVERRIDES: tuple[str, ...] = ("loss.sdr=0", "loss.smooth=0", "loss.vol=0")
#: Benchmark variants the ablations are evaluated on by default (a mesh and a point-cloud variant).
DEFAULT_VARIANTS: tuple[str, ...] = ("remeshed", "noisy_cloud")
#: Supplementary §5 levels: noise std (unit radii) of the outliers + noise sweep, clutter fractions.
NOISE_SIGMAS: tuple[float, ...] = (0.005, 0.01, 0.02, 0.05)
CLUTTER_FRACTIONS: tuple[float, ...] = (0.1, 0.15, 0.2, 0.25, 0.3)
#: Supplementary §5 training-set sizes (SURREAL shapes there, anny bodies here).
TRAINING_SIZES: tuple[int, ...] = (100, 500, 1000, 2000)


# ----------------------------------------------------------------------------------------------------------
# the ablation table as data
# ----------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Ablation:
    """One row of the ablation study.

    Attributes
    ----------
    label : short column/row title
    train_overrides : overrides of the training config (``"loss.sdr=0"``); empty = the full model
    infer_overrides : overrides applied at test time only (``"infer.use_sdr=false"``)
    description : what changes, with the train / test objective
    paper_shrec19, paper_faust : the paper's mean geodesic error x 100 (None where the paper has no number)
    kind : ``"paper"`` (supplementary Table) or ``"fidelity"`` (paper-vs-public-code switch)
    """

    label: str
    train_overrides: tuple[str, ...]
    infer_overrides: tuple[str, ...]
    description: str
    paper_shrec19: float | None = None
    paper_faust: float | None = None
    kind: str = "paper"


def _upstream_loss_overrides() -> tuple[str, ...]:
    from ..config import LOSS_WEIGHTS

    out = []
    for k, v in LOSS_WEIGHTS["upstream"].items():
        out.append(f"loss.{k}={str(v).lower() if isinstance(v, bool) else v}")
    return tuple(out)


ABLATIONS: dict[str, Ablation] = {
    "ours": Ablation(
        "Ours", (), (),
        "full model: train L_SDF + L_surf + L_SDR + L_smooth + L_vol (Eq. 8); test MAP with L_SDF (+ L_SDR on "
        "meshes), then Chamfer refinement (Eq. 9-10)", 6.5, 2.6),
    "wo_sdfnet": Ablation(
        "w/o SDFNet", ("model.use_sdfnet=false",), (),
        "no Hyper-S / SDFNet: train L_SDR + L_surf + L_vol + L_smooth (latents from the deformation alone); test "
        "without L_SDF. In this library stage 1 then has no term and is skipped: latent retrieval + Chamfer "
        "(the paper minimises the training objective without L_SDF)", 11.6, 14.8),
    "wo_field_reg": Ablation(
        "w/o field-regul.", SURFACE_ONLY_OVERRIDES, ("infer.use_sdr=false",),
        "no off-surface regularisers: train L_surf + L_SDF; test without L_SDR (the surface-only, "
        "3D-CODED-like model)", 7.3, 4.9),
    "tr_te_wo_sdr": Ablation(
        "Tr-Te w/o L_SDR", ("loss.sdr=0",), ("infer.use_sdr=false",),
        "train L_SDF + L_vol + L_smooth + L_surf; test MAP with L_SDF only", 7.5, 3.7),
    "te_wo_sdr": Ablation(
        "Te w/o L_SDR", (), ("infer.use_sdr=false",),
        "training as ours; test MAP with L_SDF only (Lambda_1 L_SDF)", 6.8, 3.6),
    "wo_surf": Ablation(
        "w/o L_surf", ("loss.surf=0",), (),
        "no correspondence supervision: train L_SDF + L_SDR + L_vol + L_smooth (the paper's equation also "
        "omits L_SDF, its text keeps the SDF representation; we keep L_SDF); test as ours", 17.0, 26.8),
    "wo_chamfer": Ablation(
        "w/o Opt (Chamfer)", (), ("infer.stage2_steps=0",),
        "training as ours; test MAP only, no Chamfer refinement (Eq. 10)", 10.8, 5.0),
    # -- paper vs public code (docs/method_notes.md): not in the paper's table ---------------------------------------
    "sdr_kernel_linear": Ablation(
        "SDR kernel linear", ("loss.sdr_kernel=linear",), (),
        "public code's RBF phi(r) = r instead of the paper's multiquadric sqrt(eps0 + r^2)", kind="fidelity"),
    "volume_displacement": Ablation(
        "L_vol on det(grad D)", ("loss.volume_form=displacement",), (),
        "public code's volume term |det(grad D) - 1| (Jacobian of the displacement) instead of "
        "|det(I + grad D) - 1|", kind="fidelity"),
    "def_activation_sine": Ablation(
        "DeFieldNet sine", ("model.def_activation=sine",), (),
        "public code's sine DeFieldNet instead of the paper's ReLU", kind="fidelity"),
    "loss_upstream": Ablation(
        "upstream loss weights", _upstream_loss_overrides(), (),
        "every field of loss_preset('upstream'): surf 5e3 squared, SDR 2e2 (linear kernel) + 2e2 on template "
        "surface points, vol 0.1 on det(grad D), off-surface 5e2, latent 1e6/256", kind="fidelity"),
    "test_time_dropout": Ablation(
        "test-time dropout", (), ("model.test_time_dropout=true",),
        "training as ours; dropout left on at test time (public code). No effect where the preset has no "
        "dropout (quick)", kind="fidelity"),
}

PAPER_ABLATIONS: tuple[str, ...] = tuple(k for k, a in ABLATIONS.items() if a.kind == "paper")
FIDELITY_ABLATIONS: tuple[str, ...] = tuple(k for k, a in ABLATIONS.items() if a.kind == "fidelity")


def _get(name: str) -> Ablation:
    if name not in ABLATIONS:
        raise InputError(f"unknown ablation {name!r}; choose from {', '.join(ABLATIONS)}")
    return ABLATIONS[name]


def ablation_config(name: str, preset: str = "quick", extra_train_overrides: Sequence[str] = ()):
    """The training config of an ablation: ``preset`` + ``extra_train_overrides`` + the ablation's overrides.

    The extra overrides come first so an ablation's own switch always wins (e.g. a budget
    ``train.max_steps=40`` never undoes ``loss.sdr=0``).
    """
    from ..config import apply_overrides, get_preset

    a = _get(name)
    return apply_overrides(get_preset(preset), [*extra_train_overrides, *a.train_overrides])


def train_key(name: str, preset: str = "quick", extra_train_overrides: Sequence[str] = ()) -> str:
    """Folder name of an ablation's training: ``<first ablation with these overrides>-<config hash>``.

    Ablations that differ only at test time get the same key (they share the training).
    """
    from ..config import config_hash

    a = _get(name)
    first = next(k for k, b in ABLATIONS.items() if sorted(b.train_overrides) == sorted(a.train_overrides))
    cfg = ablation_config(name, preset, extra_train_overrides)
    return f"{first}-{config_hash(cfg, ('data', 'model', 'loss', 'train'))[:8]}"


def training_groups(names: Iterable[str] | None = None, preset: str = "quick",
                    extra_train_overrides: Sequence[str] = ()) -> dict[str, list[str]]:
    """``train_key -> [ablation names]``: each distinct training once, in ``ABLATIONS`` order."""
    names = list(ABLATIONS) if names is None else list(names)
    if len(set(names)) != len(names):
        raise InputError(f"an ablation is listed twice in {names}")
    groups: dict[str, list[str]] = {}
    for n in names:
        groups.setdefault(train_key(n, preset, extra_train_overrides), []).append(n)
    return groups


# ----------------------------------------------------------------------------------------------------------
# training once, resumably
# ----------------------------------------------------------------------------------------------------------
DONE_FILE = "done.json"


def train_or_reuse(cfg, data_loader: Callable[[], Any], run_dir: str | os.PathLike, *, progress: bool = True,
                   device: str = "cpu") -> dict:
    """Train ``cfg`` into ``run_dir`` unless a finished run of the same config is there.

    A run is finished when ``run_dir/done.json`` (written here after :func:`ifmatch.train.train` returns)
    names the same config hash and ``last.pt`` exists. A ``last.pt`` without it (a killed run) is resumed.
    ``data_loader`` is called only when training is needed (preprocessing is cached on disk anyway).

    Returns
    -------
    dict: ``checkpoint`` (Path), ``reused`` (bool), ``summary`` (train's summary or the stored one)
    """
    from ..config import config_hash
    from ..train import train

    run_dir = Path(run_dir)
    ckpt = run_dir / "last.pt"
    done = run_dir / DONE_FILE
    h = config_hash(cfg)
    if done.is_file() and ckpt.is_file():
        try:
            info = json.loads(done.read_text())
        except json.JSONDecodeError:
            info = {}
        if info.get("config_hash") == h:
            return {"checkpoint": ckpt, "reused": True, "summary": info.get("summary", {})}
    summary = train(cfg, data_loader(), run_dir, resume=ckpt.is_file(), progress=progress, device=device)
    from ..data.io import atomic_write_bytes

    keep = {k: v for k, v in summary.items() if k in ("steps", "seconds", "stopped", "last")}
    atomic_write_bytes(done, json.dumps({"config_hash": h, "summary": keep}, indent=1).encode())
    return {"checkpoint": ckpt, "reused": False, "summary": keep}


class _DataCache:
    """Training sets loaded once per (data folder, data section, seed, limit)."""

    def __init__(self, data_dir: Path, progress: bool):
        self.data_dir, self.progress, self.sets = Path(data_dir), progress, {}

    def loader(self, cfg, limit: int | None = None) -> Callable[[], Any]:
        from ..config import config_hash

        key = (config_hash(cfg, ("data",)), cfg.train.seed, limit)

        def load():
            if key not in self.sets:
                from ..train import load_training_set

                self.sets[key] = load_training_set(self.data_dir, cfg, limit=limit, progress=self.progress)
            return self.sets[key]

        return load


# ----------------------------------------------------------------------------------------------------------
# the ablation study
# ----------------------------------------------------------------------------------------------------------
def _fmt(x: Any, digits: int = 2) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return "nan" if not np.isfinite(x) else f"{x:.{digits}f}"
    return str(x)


def _write_table(out_dir: Path, stem: str, header: list[str], rows: list[list[Any]], title: str,
                 notes: Sequence[str]) -> dict[str, Path]:
    from ..data.io import atomic_write_bytes

    buf = _io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    csv_path = atomic_write_bytes(out_dir / f"{stem}.csv", buf.getvalue().encode())
    md = [f"# {title}", "", "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(_fmt(c) for c in r) + " |" for r in rows]
    md += ["", "Notes:", ""] + [f"- {n}" for n in notes]
    md_path = atomic_write_bytes(out_dir / f"{stem}.md", ("\n".join(md) + "\n").encode())
    return {"csv": Path(csv_path), "md": Path(md_path)}


def run_ablations(
    data_dir: str | os.PathLike,
    bench_dir: str | os.PathLike,
    out_dir: str | os.PathLike,
    preset: str = "quick",
    names: Sequence[str] | None = None,
    seed: int = 0,
    extra_train_overrides: Sequence[str] = (),
    progress: bool = True,
    *,
    variants: Sequence[str] = DEFAULT_VARIANTS,
    pairs: str | int = "consecutive",
    extra_infer_overrides: Sequence[str] = (),
    device: str = "cpu",
) -> list[dict]:
    """Train each distinct training config once, evaluate every ablation, write ``ablations.md`` / ``.csv``.

    Parameters
    ----------
    data_dir : humans folder (``ifmatch data humans``): training split and clean test meshes
    bench_dir : benchmark folder (``ifmatch data variants``) made from that folder's test split
    out_dir : receives ``<train_key>/`` run folders, ``fits/<ablation>/`` fit caches, ``eval/`` (the
        benchmark runner's files for all ablations at once), ``ablations.md`` / ``.csv`` / ``.json``
    preset : config preset of the trainings (``quick``, ``cpu``, ``paper``)
    names : ablations to run (default all of :data:`ABLATIONS`)
    seed : training seed (``train.seed``) and benchmark pair seed
    extra_train_overrides : applied to every training before the ablation's own (budgets: ``train.max_steps=40``)
    progress : tqdm bars
    variants : benchmark variants to evaluate on
    pairs : as :func:`ifmatch.eval.benchmark.make_pairs`
    extra_infer_overrides : applied to every matcher before the ablation's own (e.g. a smaller fit budget)

    Returns
    -------
    list of dict, one per ablation in ``names`` order: ``name``, ``label``, ``kind``, ``train_key``,
    ``err_<variant>`` (mean geodesic error x 100), ``err_mean`` (mean over variants), ``paper_shrec19``,
    ``paper_faust``, ``train_seconds``, ``train_steps``, ``reused``.
    """
    from ..eval.benchmark import evaluate_benchmark
    from ..match import Matcher

    names = list(ABLATIONS) if names is None else list(names)
    for n in names:
        _get(n)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    extra = [f"train.seed={int(seed)}", *extra_train_overrides]
    groups = training_groups(names, preset, extra)
    data = _DataCache(Path(data_dir), progress)
    trained: dict[str, dict] = {}
    for key, members in groups.items():
        cfg = ablation_config(members[0], preset, extra)
        if progress:
            print(f"[ablations] training {key} for {', '.join(members)}", flush=True)
        trained[key] = train_or_reuse(cfg, data.loader(cfg), out / key, progress=progress, device=device)
    methods = {}
    for n in names:
        key = train_key(n, preset, extra)
        methods[n] = Matcher(trained[key]["checkpoint"], overrides=[*extra_infer_overrides, *_get(n).infer_overrides],
                             cache_dir=out / "fits" / n)
    res = evaluate_benchmark(bench_dir, methods, out / "eval", clean_dir=data_dir, pairs=pairs, progress=progress,
                             seed=seed, variants=list(variants), keypoints="none")
    table = []
    for n in names:
        a, key = ABLATIONS[n], train_key(n, preset, extra)
        row: dict[str, Any] = {"name": n, "label": a.label, "kind": a.kind, "train_key": key}
        errs = []
        for v in variants:
            s = res.summary[v][n]
            e = s["mean_error_x100"] if s["status"] == "ok" else float("nan")
            row[f"err_{v}"] = e
            errs.append(e)
        row["err_mean"] = float(np.mean(errs)) if errs else float("nan")
        row["paper_shrec19"], row["paper_faust"] = a.paper_shrec19, a.paper_faust
        summ = trained[key]["summary"]
        row.update(train_seconds=summ.get("seconds"), train_steps=summ.get("steps"), reused=trained[key]["reused"])
        table.append(row)
    header = ["ablation", "kind", "train_key"] + [f"{v} (err x100)" for v in variants] + [
        "mean (err x100)", "paper SHREC'19", "paper FAUST", "train s", "train steps"]
    rows = [[r["label"], r["kind"], r["train_key"]] + [r[f"err_{v}"] for v in variants]
            + [r["err_mean"], r["paper_shrec19"], r["paper_faust"],
               None if r["train_seconds"] is None else round(r["train_seconds"], 1), r["train_steps"]]
            for r in table]
    notes = [
        f"preset {preset!r}, seed {seed}, extra training overrides: {list(extra_train_overrides) or 'none'}.",
        "ours: mean geodesic error x 100 on anny test bodies (benchmark variants), mean over pairs.",
        "paper: supplementary ablation table on SHREC'19 and FAUST-remesh; other data and model sizes, so "
        "compare orderings, not values.",
        f"{len(groups)} distinct trainings for {len(names)} ablations (shared: "
        + "; ".join(", ".join(m) for m in groups.values() if len(m) > 1) + ").",
    ]
    _write_table(out, "ablations", header, rows, "Ablations: mean geodesic error x 100", notes)
    from ..data.io import atomic_write_bytes

    atomic_write_bytes(out / "ablations.json", json.dumps(
        {"preset": preset, "seed": seed, "variants": list(variants), "extra_train_overrides": list(extra_train_overrides),
         "groups": groups, "rows": table}, indent=1, default=str).encode())
    return table


def read_ablation_table(out_dir: str | os.PathLike) -> list[dict]:
    """The rows :func:`run_ablations` returned, read back from ``out_dir/ablations.json``."""
    p = Path(out_dir) / "ablations.json"
    if not p.is_file():
        raise InputError(f"{p}: no ablation results (run run_ablations first)")
    return json.loads(p.read_text())["rows"]


# ----------------------------------------------------------------------------------------------------------
# the paper's orderings, checked on numbers
# ----------------------------------------------------------------------------------------------------------
def _ordering_claims() -> list[tuple[str, list[str], Callable[[dict[str, float]], bool]]]:
    """(claim, ablations it needs, test on {name: error}) for each ordering the paper's table shows."""
    paper = [n for n in PAPER_ABLATIONS]
    others = [n for n in paper if n != "ours"]
    return [
        ("ours has the lowest error of the paper's ablations", paper,
         lambda e: all(e["ours"] <= e[n] for n in others)),
        ("w/o L_surf is the worst", paper, lambda e: all(e["wo_surf"] >= e[n] for n in paper)),
        ("w/o SDFNet is the second worst", paper,
         lambda e: sorted(paper, key=lambda n: -e[n])[1] == "wo_sdfnet"),
        ("w/o SDFNet is worse than ours", ["ours", "wo_sdfnet"], lambda e: e["wo_sdfnet"] > e["ours"]),
        ("w/o L_surf is worse than ours", ["ours", "wo_surf"], lambda e: e["wo_surf"] > e["ours"]),
        ("w/o field-regul. is worse than ours", ["ours", "wo_field_reg"], lambda e: e["wo_field_reg"] > e["ours"]),
        ("test w/o SDR is worse than ours (SDR helps at test time)", ["ours", "te_wo_sdr"],
         lambda e: e["te_wo_sdr"] > e["ours"]),
        ("train+test w/o SDR is worse than test w/o SDR (SDR helps in training)", ["te_wo_sdr", "tr_te_wo_sdr"],
         lambda e: e["tr_te_wo_sdr"] > e["te_wo_sdr"]),
        ("w/o Chamfer refinement is worse than ours", ["ours", "wo_chamfer"], lambda e: e["wo_chamfer"] > e["ours"]),
    ]


def check_orderings(table: Sequence[Mapping[str, Any]], key: str = "err_mean") -> list[dict]:
    """Which of the paper's orderings hold in ``table`` (rows of :func:`run_ablations`), by column ``key``.

    Claims need every ablation they compare; claims with a missing or NaN value are skipped. Also the
    fraction of pairs of paper ablations ordered as in the paper on both data sets (``kind="pairwise"``).

    Returns
    -------
    list of dict: ``id`` (stable across tables), ``claim`` (text), ``holds`` (bool), ``values`` ({name: error}
    or the pair counts), ``kind`` (``claim``/``pairwise``)
    """
    err = {r["name"]: float(r[key]) for r in table if r.get(key) is not None and np.isfinite(float(r[key]))}
    out = []
    for claim, need, test in _ordering_claims():
        if all(n in err for n in need):
            out.append({"id": claim, "claim": claim, "holds": bool(test(err)), "values": {n: err[n] for n in need},
                        "kind": "claim"})
    have = [n for n in PAPER_ABLATIONS if n in err]
    agree = total = 0
    for i, a in enumerate(have):
        for b in have[i + 1:]:
            pa, pb = ABLATIONS[a], ABLATIONS[b]
            s1 = np.sign(pa.paper_shrec19 - pb.paper_shrec19)
            s2 = np.sign(pa.paper_faust - pb.paper_faust)
            if s1 == 0 or s1 != s2:
                continue  # the paper's two data sets disagree: no ordering to check
            total += 1
            agree += int(np.sign(err[a] - err[b]) == s1)
    if total:
        out.append({"id": "pairwise", "claim": f"pairs of ablations ordered as in the paper: {agree}/{total}",
                    "holds": agree == total,
                    "values": {"agree": agree, "total": total}, "kind": "pairwise"})
    return out


# ----------------------------------------------------------------------------------------------------------
# the supplementary figure: reconstructed template per ablation
# ----------------------------------------------------------------------------------------------------------
def render_template_per_ablation(
    out_dir: str | os.PathLike,
    shape: Any,
    names: Sequence[str] | None = None,
    preset: str = "quick",
    seed: int = 0,
    extra_train_overrides: Sequence[str] = (),
    *,
    extra_infer_overrides: Sequence[str] = (),
    path: str | os.PathLike | None = None,
    ncols: int = 4,
    window_size: Sequence[int] = (260, 400),
    camera: str = "front",
):
    """The template deformed onto ``shape`` by each ablation's fitted latent (supplementary ablation figure).

    Uses the checkpoints :func:`run_ablations` wrote in ``out_dir`` (same ``preset``, ``seed`` and
    ``extra_train_overrides``). Colours are the template's own coordinates, so a fold or a tear of the
    deformation shows as a colour discontinuity. The first tile is the input shape.

    Parameters
    ----------
    shape : :class:`ifmatch.data.io.Shape` or path to a mesh / cloud

    Returns
    -------
    fig : matplotlib Figure
    deformed : dict name -> (T, 3) deformed template vertices (input frame)
    """
    from ..data.io import Shape, load_shape
    from ..match import Matcher
    from ..viz.render import coordinate_colours, render_gallery

    if not isinstance(shape, Shape):
        shape = load_shape(Path(shape))
    names = list(ABLATIONS) if names is None else list(names)
    out = Path(out_dir)
    extra = [f"train.seed={int(seed)}", *extra_train_overrides]
    deformed: dict[str, np.ndarray] = {}
    items: list[tuple[str, np.ndarray, np.ndarray | None, Any]] = [
        ("input", np.asarray(shape.vertices), shape.faces, "lightgrey")]
    for n in names:
        ckpt = out / train_key(n, preset, extra) / "last.pt"
        if not ckpt.is_file():
            raise InputError(f"{ckpt}: no checkpoint for ablation {n!r} (run run_ablations with the same settings)")
        m = Matcher(ckpt, overrides=[*extra_infer_overrides, *ABLATIONS[n].infer_overrides], dense_subdiv=0,
                    cache_dir=out / "fits" / n)
        fit = m.fit(shape, seed=seed)
        tv, tf = np.asarray(m.template["vertices"]), np.asarray(m.template["faces"])
        deformed[n] = fit.template_deformed
        items.append((ABLATIONS[n].label, fit.template_deformed, tf, coordinate_colours(tv)))
    fig = render_gallery(items, path=path, ncols=ncols, camera=camera, window_size=window_size,
                         frame=np.asarray(shape.vertices))
    return fig, deformed


# ----------------------------------------------------------------------------------------------------------
# sweeps over corruption levels
# ----------------------------------------------------------------------------------------------------------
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
    :func:`ifmatch.data.corrupt.make_variants` (``variant`` with ``param=level`` and ``fixed`` amounts) from the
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
    from ..data.corrupt import VARIANTS, make_variants
    from ..eval.benchmark import evaluate_benchmark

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
            make_variants(clean_bodies, d / "bench", seed, variants=[variant], **{variant: {**(fixed or {}), param: lv}})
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

    from ..eval.baselines import euclidean_nn
    from ..data.io import atomic_write_bytes
    from ..match import Matcher

    data_dir, out = Path(data_dir), Path(out_dir)
    split = data_dir / "split.json"
    if not split.is_file():
        raise InputError(f"{data_dir} is not a data folder made by `ifmatch data humans` (no split.json)")
    test = json.loads(split.read_text())["test"]
    if not 2 <= int(n_bodies) <= len(test):
        raise InputError(f"n_bodies must be between 2 and {len(test)} (test bodies of {data_dir}), got {n_bodies}")
    bodies = [data_dir / "meshes" / f"{n}.ply" for n in test[: int(n_bodies)]]
    out.mkdir(parents=True, exist_ok=True)
    infer = list(extra_infer_overrides)
    methods: dict[str, Callable] = {
        "ifmatch": Matcher(Path(checkpoint) if checkpoint else None, overrides=infer, cache_dir=out / "fits" / "ifmatch")}
    if surface_only_checkpoint is not None:
        methods["surface_only"] = Matcher(Path(surface_only_checkpoint), overrides=[*infer, "infer.use_sdr=false"],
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
    _write_table(out, "sweeps", ["setting"] + names, rows, "Noise and clutter sweeps: mean geodesic error x 100",
                 [f"{len(bodies)} held-out bodies of {data_dir} ({', '.join(b.stem for b in bodies)}), "
                  f"consecutive pairs, seed {seed}; model {result['checkpoint']}.",
                  "surface_only: the model trained without SDR, smoothness and volume terms, fitted without SDR."])
    return result


# ----------------------------------------------------------------------------------------------------------
# training-set size
# ----------------------------------------------------------------------------------------------------------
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
    from ..config import apply_overrides, config_hash, get_preset
    from ..eval.benchmark import evaluate_benchmark
    from ..match import Matcher

    known = {"ifmatch": (), "surface_only": SURFACE_ONLY_OVERRIDES}
    for m in methods:
        if m not in known:
            raise InputError(f"unknown method {m!r}; choose from {', '.join(known)}")
    sizes = [int(s) for s in sizes]
    if not sizes or min(sizes) < 1:
        raise InputError(f"sizes must be positive integers, got {sizes}")
    data_dir, out = Path(data_dir), Path(out_dir)
    split = data_dir / "split.json"
    if not split.is_file():
        raise InputError(f"{data_dir} is not a data folder made by `ifmatch data humans` (no split.json)")
    n_avail = len(json.loads(split.read_text())["train"])
    if max(sizes) > n_avail:
        raise InputError(f"{data_dir} has {n_avail} training bodies, the sweep asks for {max(sizes)}")
    data = _DataCache(data_dir, progress)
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
            matchers[m] = Matcher(r["checkpoint"], overrides=infer, cache_dir=out / f"n{n}" / "fits" / m)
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

    from ..data.io import atomic_write_bytes

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "training_size.json", json.dumps(dict(result), indent=1).encode())
    variants, methods, errors = result["variants"], result["methods"], result["errors"]
    header = ["training bodies"] + [f"{v} {m}" for v in variants for m in methods]
    rows = [[n] + [errors[v][m][i] for v in variants for m in methods] for i, n in enumerate(result["sizes"])]
    dirs = result.get("data_dirs") or []
    _write_table(out, "training_size", header, rows, "Mean geodesic error x 100 versus training-set size",
                 [f"preset {result['preset']!r}, seed {result['seed']}; surface_only = training with "
                  f"{', '.join(SURFACE_ONLY_OVERRIDES)}, tested without SDR (the 3D-CODED-like template baseline).",
                  *([f"training set of each size (its first n training bodies): "
                     f"{', '.join(f'{n}: {d}' for n, d in zip(result['sizes'], dirs))}"] if dirs else []),
                  *notes])
    fig = plot_training_size(result)
    fig.savefig(out / "training_size.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    return out / "training_size.json"


def plot_noise_sweep(noise: Mapping[str, Any]):
    """Error x 100 against the noise sigma (log axis) of :func:`noise_sweep`'s result. Returns ``(fig, ax)``."""
    from ..viz.plots import plot_sweep

    fig, ax = plot_sweep(noise["levels"], noise["errors"], xlabel="noise sigma (unit radii)",
                         ylabel="mean geodesic error x 100", logx=True,
                         title="20% outliers + Gaussian noise on the rest")
    ax.set_xticks(noise["levels"], [f"{s:g}" for s in noise["levels"]])
    ax.minorticks_off()
    return fig, ax


def plot_clutter_sweep(clutter: Mapping[str, Any]):
    """Error x 100 against the clutter percentage of :func:`clutter_sweep`'s result. Returns ``(fig, ax)``."""
    from ..viz.plots import plot_sweep

    return plot_sweep([100 * f for f in clutter["levels"]], clutter["errors"], xlabel="clutter (% of points)",
                      ylabel="mean geodesic error x 100", title="clutter points")


def plot_training_size(result: Mapping[str, Any]):
    """One panel per variant: error x 100 against the number of training bodies, one line per method.

    ``result`` is :func:`training_size_sweep`'s dict (or ``training_size.json`` read back). Returns the figure.
    """
    import matplotlib.pyplot as plt

    from ..viz.plots import plot_sweep

    variants = list(result["variants"])
    fig, axes = plt.subplots(1, len(variants), figsize=(4 * len(variants), 3.2), squeeze=False)
    for ax, v in zip(axes[0], variants):
        plot_sweep(result["sizes"], result["errors"][v], ax=ax, xlabel="training bodies",
                   ylabel="mean geodesic error x 100", logx=True, title=v)
        ax.set_xticks(result["sizes"], [str(n) for n in result["sizes"]])
        ax.minorticks_off()
    fig.tight_layout()
    return fig


# ----------------------------------------------------------------------------------------------------------
# command line (registered by ifmatch/cli.py)
# ----------------------------------------------------------------------------------------------------------
def _cli_ablations(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    table = run_ablations(args.data, args.bench, args.out, preset=args.preset,
                          names=args.names.split(",") if args.names else None, seed=args.seed,
                          extra_train_overrides=args.overrides, progress=not args.no_progress,
                          variants=args.variants.split(","), device=args.device)
    print((Path(args.out) / "ablations.md").read_text())
    for c in check_orderings(table):
        print(("holds:   " if c["holds"] else "fails:   ") + c["claim"])
    print(f"{time.perf_counter() - t0:.0f} s")
    return 0


def _cli_training_size(args: argparse.Namespace) -> int:
    training_size_sweep(args.data, args.bench, args.out, sizes=[int(s) for s in args.sizes.split(",")],
                        preset=args.preset, seed=args.seed, extra_train_overrides=args.overrides,
                        variants=args.variants.split(","), progress=not args.no_progress, device=args.device,
                        clean_dir=args.clean)
    print((Path(args.out) / "training_size.md").read_text())
    return 0


def _cli_sweeps(args: argparse.Namespace) -> int:
    run_sweeps(args.data, args.out, args.checkpoint, surface_only_checkpoint=args.surface_only_checkpoint,
               n_bodies=args.bodies, seed=args.seed, progress=not args.no_progress,
               extra_infer_overrides=args.infer_overrides)
    print((Path(args.out) / "sweeps.md").read_text())
    return 0


def add_cli(subparsers: Any) -> None:
    """``ifmatch experiments {ablations,training-size,sweeps}``."""
    p = subparsers.add_parser("experiments", help="the supplementary's ablations and training-size sweep",
                              description="Supplementary experiments (resumable: finished trainings are reused).")
    sub = p.add_subparsers(dest="experiment", required=True)

    def common(q, default_variants):
        q.add_argument("--data", required=True, type=Path, help="humans folder (`ifmatch data humans`)")
        q.add_argument("--bench", required=True, type=Path, help="benchmark folder (`ifmatch data variants`)")
        q.add_argument("--out", required=True, type=Path, help="output folder (runs, results, tables)")
        q.add_argument("--preset", default="cpu", help="quick | cpu | paper (default: cpu)")
        q.add_argument("--seed", type=int, default=0)
        q.add_argument("--variants", default=",".join(default_variants), help="comma-separated variants")
        q.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                       help="extra training override for every run (repeatable)")
        q.add_argument("--device", default="cpu")
        q.add_argument("--no-progress", action="store_true")

    a = sub.add_parser("ablations", help="train and evaluate the ablations (ablations.md / .csv)")
    common(a, DEFAULT_VARIANTS)
    a.add_argument("--names", default="", help=f"comma-separated subset of: {', '.join(ABLATIONS)}")
    a.set_defaults(func=_cli_ablations)
    t = sub.add_parser("training-size", help="error versus training-set size (ifmatch vs surface-only)")
    common(t, ("remeshed", "outliers_noise", "missing_parts"))
    t.add_argument("--sizes", default=",".join(str(s) for s in TRAINING_SIZES))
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
    w.add_argument("--bodies", type=int, default=4, help="number of test bodies (consecutive pairs)")
    w.add_argument("--seed", type=int, default=0)
    w.add_argument("--set", dest="infer_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="inference override for the learned matchers (repeatable)")
    w.add_argument("--no-progress", action="store_true")
    w.set_defaults(func=_cli_sweeps)
