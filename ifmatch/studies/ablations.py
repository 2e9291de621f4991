"""The supplementary's ablation study (§4) as data and its runner.

Notebook ``07_ablations`` and ``ifmatch experiments ablations`` share it.

:data:`ABLATIONS` maps a name to an :class:`Ablation`: config overrides for **training** (strict
``section.key=value`` strings for :func:`ifmatch.config.apply_overrides`) and for **inference** (applied by
:class:`ifmatch.match.Matcher` at test time), a description that states the train / test objective, and the
paper's numbers (supplementary Table "ablation", mean geodesic error x 100 on SHREC'19 and FAUST-remesh).
Entries with ``kind == "fidelity"`` are not in the paper: they switch one piece from the paper's version to
what the authors' public code does (README, "Paper defaults and the public code's choices"), so a run can
measure which is better.

Ablations whose training overrides are equal share one training (``ours``, ``te_wo_sdr``, ``wo_chamfer``,
``test_time_dropout``): :func:`training_groups` deduplicates them and :func:`run_ablations` trains each
distinct configuration once, in ``out_dir/<train_key>/`` (resumable: a finished run is reused, a killed one
is resumed from its last checkpoint, :func:`ifmatch.studies.runs.train_or_reuse`).

Caveat printed beside every table: our bodies are anny synthetic humans, not SHREC'19 or FAUST, and the
models are far smaller than the paper's, so compare **orderings**, not values (:func:`check_orderings`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Sequence

import numpy as np

from ..config import LOSS_WEIGHTS, apply_overrides, config_hash, get_preset
from ..data.io import Shape, atomic_write_bytes, load_shape
from ..errors import InputError
from ..eval.benchmark import evaluate_benchmark
from ..match import Matcher
from .runs import CANONICAL, SURFACE_ONLY_OVERRIDES, TrainingSets, check_benchmark, read_split, train_or_reuse
from .tables import write_table
from ..viz.render import coordinate_colours, render_gallery

__all__ = [
    "Ablation", "ABLATIONS", "PAPER_ABLATIONS", "FIDELITY_ABLATIONS", "DEFAULT_VARIANTS",
    "ablation_config", "train_key", "training_groups", "run_ablations", "read_ablation_table", "check_orderings",
    "render_template_per_ablation",
]

#: Benchmark variants the ablations are evaluated on by default (a mesh and a point-cloud variant).
DEFAULT_VARIANTS: tuple[str, ...] = ("remeshed", "noisy_cloud")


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
    # -- paper vs public code (docs/method_notes.md): not in the paper's table --------------------------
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
    a = _get(name)
    return apply_overrides(get_preset(preset), [*extra_train_overrides, *a.train_overrides])


def train_key(name: str, preset: str = "quick", extra_train_overrides: Sequence[str] = ()) -> str:
    """Folder name of an ablation's training: ``<first ablation with these overrides>-<config hash>``.

    Ablations that differ only at test time get the same key (they share the training).
    """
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
    names = list(ABLATIONS) if names is None else list(names)
    for n in names:
        _get(n)
    read_split(data_dir)
    check_benchmark(bench_dir, variants)
    extra = [f"train.seed={int(seed)}", *extra_train_overrides]
    groups = training_groups(names, preset, extra)  # every override checked before anything is written
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    data = TrainingSets(Path(data_dir), progress)
    trained: dict[str, dict] = {}
    for key, members in groups.items():
        cfg = ablation_config(members[0], preset, extra)
        if progress:
            print(f"[ablations] training {key} for {', '.join(members)}", flush=True)
        trained[key] = train_or_reuse(cfg, data.loader(cfg), out / key, progress=progress, device=device)
    methods = {}
    for n in names:
        key = train_key(n, preset, extra)
        methods[n] = Matcher(trained[key]["checkpoint"], overrides=[CANONICAL, *extra_infer_overrides, *_get(n).infer_overrides],
                             cache_dir=out / "fits" / n)
    res = evaluate_benchmark(bench_dir, methods, out / "eval", clean_dir=data_dir, pairs=pairs, progress=progress,
                             seed=seed, variants=list(variants), keypoints="none")
    table = []
    for n in names:
        key = train_key(n, preset, extra)
        table.append(_result_row(n, key, res.summary, variants, trained[key]))
    _write_ablation_files(out, table, groups, preset=preset, seed=seed, variants=variants,
                          extra_train_overrides=extra_train_overrides)
    return table


def _result_row(name: str, key: str, summary: Mapping[str, Any], variants: Sequence[str], run: Mapping[str, Any]
                ) -> dict[str, Any]:
    """One row of :func:`run_ablations`' table from the benchmark's ``summary`` and the training ``run``."""
    a = ABLATIONS[name]
    row: dict[str, Any] = {"name": name, "label": a.label, "kind": a.kind, "train_key": key}
    errs = []
    for v in variants:
        s = summary[v][name]
        e = s["mean_error_x100"] if s["status"] == "ok" else float("nan")
        row[f"err_{v}"] = e
        errs.append(e)
    row["err_mean"] = float(np.mean(errs)) if errs else float("nan")
    row["paper_shrec19"], row["paper_faust"] = a.paper_shrec19, a.paper_faust
    summ = run["summary"]
    row.update(train_seconds=summ.get("seconds"), train_steps=summ.get("steps"), reused=run["reused"])
    return row


def _write_ablation_files(out: Path, table: list[dict], groups: Mapping[str, list[str]], *, preset: str, seed: int,
                          variants: Sequence[str], extra_train_overrides: Sequence[str]) -> None:
    """``ablations.md`` / ``.csv`` (the table and its notes) and ``ablations.json`` (the rows) in ``out``."""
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
        f"{len(groups)} distinct trainings for {len(table)} ablations (shared: "
        + "; ".join(", ".join(m) for m in groups.values() if len(m) > 1) + ").",
    ]
    write_table(out, "ablations", header, rows, "Ablations: mean geodesic error x 100", notes)
    atomic_write_bytes(out / "ablations.json", json.dumps(
        {"preset": preset, "seed": seed, "variants": list(variants),
         "extra_train_overrides": list(extra_train_overrides), "groups": groups, "rows": table}, indent=1, default=str).encode())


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
        m = Matcher(ckpt, overrides=[CANONICAL, *extra_infer_overrides, *ABLATIONS[n].infer_overrides], dense_subdiv=0,
                    cache_dir=out / "fits" / n)
        fit = m.fit(shape, seed=seed)
        tv, tf = np.asarray(m.template["vertices"]), np.asarray(m.template["faces"])
        deformed[n] = fit.template_deformed
        items.append((ABLATIONS[n].label, fit.template_deformed, tf, coordinate_colours(tv)))
    fig = render_gallery(items, path=path, ncols=ncols, camera=camera, window_size=window_size,
                         frame=np.asarray(shape.vertices))
    return fig, deformed

