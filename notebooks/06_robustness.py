# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#       format_version: '1.3'
#       jupytext_version: 1.16.4
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # 06 · Robustness: the benchmark table, accuracy curves, noise and clutter sweeps
#
# **Paper:** §4 (Tables 1 and 2: FAUST remesh / noisy and dense point clouds / clutter, SHREC'19 meshes /
# outliers / outliers + noise / missing parts) and supplementary §5 (varying the noise level and the amount of
# clutter). The paper's headline numbers (mean geodesic error x 100): FAUST remesh 2.6, noisy non-isometric
# point clouds 3.1, dense noisy clouds 4.1, clutter 8.1; SHREC'19 6.5 / 7.4 / 7.7 / 4.3.
#
# The claim under test is robustness: the error of a method that fits a *volume* (SDF + deformation field)
# should grow slowly as the input gets worse, whereas a method that trusts the raw points (Euclidean nearest
# neighbour after normalisation, or a spectral method such as ZoomOut) degrades fast or cannot run at all.
#
# ## Learning goals
# After this notebook you can
# 1. build a benchmark from held-out bodies with `ifmatch.data.corrupt.make_variants` and read its ground truth
#    (`gt = -1` for clutter and outliers);
# 2. run `ifmatch.eval.benchmark.evaluate_benchmark` for several methods and read `table.md` and the accuracy
#    curves (Kim et al. 2011) the way Tables 1–2 are read;
# 3. run the supplementary's two sweeps (`ifmatch.studies.sweeps.noise_sweep`, `clutter_sweep`) and interpret
#    error-versus-corruption curves;
# 4. tell a quick-mode smoke result from a paper-scale result.
#
# ## Runtime
# * **quick** (the default: `IFMATCH_MODE` unset or `quick`; what the tests run): 8 training + 3 test bodies of
#   the coarse `notoes_collapse10pc` topology, a tiny quick-preset model trained here for 60 steps (~20 s), 5
#   variants, ifmatch and Euclidean NN, sweeps at the supplementary's levels on 2,000-point clouds. About 2–3
#   minutes on 2 CPU cores. **The numbers are not meaningful**: the model has seen 60 steps of 8 bodies.
# * **full** (opt-in: `IFMATCH_MODE=full`): the shipped cpu-preset model (`ifmatch.checkpoint.default_checkpoint()`),
#   every variant of `ifmatch.data.corrupt.VARIANTS`, ifmatch + Euclidean + ZoomOut (meshes only) + the
#   surface-only template model when its checkpoint is there. When the README's recipe has made the project's
#   folders, full mode uses them: the 4 held-out bodies of `data/bench4` (the README's table: 10 variants x 4
#   bodies = 40 fits of ~15-30 s each, so ~20-40 min on 2 CPU cores with the surface-only model) and the sweeps
#   of `ifmatch experiments sweeps` in `results/sweeps_cpu` (cached fits are reused: seconds; ~20 min if not
#   there). Without them it makes 20 bodies here and sweeps 10 of them: **4–5 hours** on 2 CPU cores (minutes on
#   a GPU). If the shipped model is not there, full mode falls back to a labelled stand-in trained here with the
#   quick preset (a few minutes).
#
# ## What is simplified
# * Bodies are synthetic anny humans (shared topology = exact ground truth), not FAUST or SHREC'19, so
#   compare orderings and trends with the paper, not the values.
# * The models are CPU-sized (see `ifmatch/config.py`); the paper's model is ~100x larger and trained on 2,000
#   SURREAL shapes for 12 h on an A100.
# * Only two baselines: Euclidean NN (what every learned method must beat) and ZoomOut (axiomatic, meshes
#   only). The paper's learned baselines are not reimplemented.
#
# ## Contents
# 1. Set-up: mode, sizes, data
# 2. The model (shipped, or a labelled stand-in)
# 3. The benchmark variants
# 4. The benchmark table and the accuracy curves
# 5. The outlier flag on clutter and outliers
# 6. Noise sweep (supplementary §5, SHREC'19 setting)
# 7. Clutter sweep (supplementary §5, FAUST setting)
# 8. Summary, exercises

# %% [markdown]
# ## 1. Set-up
# The mode banner comes first, so a quick result is never mistaken for a paper-scale one. All sizes of this
# notebook live in the next cell.

# %%
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")  # headless pyvista (EGL)

import json
import shutil
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from IPython import get_ipython
from IPython.display import Markdown, display

import ifmatch
from ifmatch.threads import configure_threads
from ifmatch.eval import baselines, benchmark
from ifmatch import checkpoint, config, errors, match, mode, train
from ifmatch.data import corrupt, humans
from ifmatch.studies import sweeps
from ifmatch.viz import plots

print(ifmatch.mode.banner())
QUICK = ifmatch.mode.is_quick()
print("torch threads:", configure_threads())  # 1 unless IFMATCH_THREADS says otherwise: docs/threads.md
T_START = time.perf_counter()

# %%
SEED = 0
TOPOLOGY = "notoes_collapse10pc"
OUT = Path("../out/notebooks/06_robustness")
if QUICK:
    shutil.rmtree(OUT, ignore_errors=True)  # quick mode starts clean; full mode keeps its (expensive) results
OUT.mkdir(parents=True, exist_ok=True)
N_TEST = 3 if QUICK else 20
VARIANTS = (["remeshed", "noisy_cloud", "clutter", "outliers_noise", "missing_parts"] if QUICK
            else list(corrupt.VARIANTS))
SWEEP_BODIES = N_TEST if QUICK else 10
SWEEP_POINTS = {"n_points": 2000} if QUICK else {}
NOISE_SIGMAS = sweeps.NOISE_SIGMAS
CLUTTER_FRACTIONS = sweeps.CLUTTER_FRACTIONS
DATA, BENCH, SWEEPS = OUT / "humans", OUT / "bench", OUT / "sweeps"
SURFACE_ONLY = None
# Full mode uses the project's folders when the README's recipe made them (data/humans_cpu, its 4-body
# benchmark data/bench4, the sweeps of `ifmatch experiments sweeps` in results/sweeps_cpu, whose cached fits
# are reused); otherwise it makes its own 20-body data set here.
PROJECT = not QUICK and all(Path(p).is_file() for p in ("../data/humans_cpu/split.json", "../data/bench4/variants.json"))
if PROJECT:
    DATA, BENCH, SWEEPS = Path("../data/humans_cpu"), Path("../data/bench4"), Path("../results/sweeps_cpu")
    N_TEST = SWEEP_BODIES = 4
    if Path("../runs/cpu_surface_only_seed0/last.pt").is_file():
        SURFACE_ONLY = Path("../runs/cpu_surface_only_seed0/last.pt")  # the surface-only template baseline
print(f"{N_TEST} test bodies, variants {VARIANTS}, data {DATA}, benchmark {BENCH}, output in {OUT.resolve()}")

# %% [markdown]
# ## 2. The model
# Full mode uses the model that ships with the package (trained with the `cpu` preset on 500 anny bodies).
# Quick mode, and full mode when the shipped model is missing, train a **stand-in** here with the `quick`
# preset: tiny networks, 60 steps. Its table says nothing about the method, only that the pipeline runs.

# %%
try:
    CKPT = None if QUICK else checkpoint.default_checkpoint()
except errors.InputError as exc:
    print(f"NOTE: {exc}\n      -> full mode falls back to a quick-preset stand-in trained here (labelled).")
    CKPT = None
STAND_IN = CKPT is None
N_TRAIN = 8 if STAND_IN else 1  # the shipped model brings its own training; the humans folder needs >= 1
if not PROJECT:
    humans.make_humans(DATA, N_TRAIN, N_TEST, seed=SEED, topology=TOPOLOGY, progress=False)
split = json.loads((DATA / "split.json").read_text())
print("test bodies evaluated:", split["test"][:N_TEST], f"(of {len(split['test'])} in {DATA})")

# %% [markdown]
# The stand-in is the quick preset with a fixed step budget (no wall-time cap, so a slow machine trains the
# same model). `train.train` writes `last.pt` with the resolved config and the preprocessed template.

# %%
if STAND_IN:
    cfg = config.apply_overrides(config.get_preset("quick"),
                                 ["train.max_steps=60" if QUICK else "train.max_steps=400", "train.max_minutes=none"])
    data = train.load_training_set(DATA, cfg, progress=False)
    summary = train.train(cfg, data, OUT / "stand_in", overwrite=True, progress=False)  # retrained on each run
    CKPT = OUT / "stand_in" / "last.pt"
    print(f"STAND-IN model (quick preset): {summary['steps']} steps in {summary['seconds']:.0f} s, "
          f"last total loss {summary['last']['total']:.3g}")
    get_ipython().run_line_magic("matplotlib", "inline")  # train.train switched matplotlib to Agg: back inline
MODEL_LABEL = "ifmatch (quick stand-in)" if STAND_IN else "ifmatch"
print("checkpoint:", CKPT)

# %% [markdown]
# ## 3. The benchmark variants
# `make_variants` writes, per variant and test body, the corrupted geometry and `<shape>.gt.npy`: for every
# output point the clean vertex it came from, `-1` for clutter and outlier points. Amounts are in unit radii
# of the normalised shape (noise 0.01 ≈ 9 mm on a 1.8 m body).

# %%
if not PROJECT:
    corrupt.make_variants(DATA, BENCH, SEED, variants=VARIANTS)
entries = [e for e in json.loads((BENCH / "variants.json").read_text())["entries"] if e["variant"] in VARIANTS]
for v in VARIANTS:
    e = next(x for x in entries if x["variant"] == v)
    n_bad = int((np.load(BENCH / e["gt"]) < 0).sum())
    print(f"{v:18s} {e['kind']:5s} {e['n']:6d} points, {n_bad:5d} without ground truth  {e['params']}")

# %%
assert {e["variant"] for e in entries} == set(VARIANTS)
assert len(entries) == len(VARIANTS) * N_TEST

# %% [markdown]
# ## 4. The benchmark table and the accuracy curves
# Pairs are consecutive test bodies (each body once as source, once as target); both shapes are corrupted,
# except for `missing_parts`, which is part-to-whole (partial source, full clean target), as in SHREC'19
# scenario 4. The learned matcher caches each body's fit, so a body is fitted once per variant.
# ZoomOut needs meshes and a Laplacian eigenbasis: it runs in full mode only, and reads "*" on clouds.

# %%
matcher = match.Matcher(CKPT, overrides=["infer.orient=canonical"], cache_dir=OUT / "fits")  # canonical-frame files
methods = {MODEL_LABEL: matcher, "euclidean": baselines.euclidean_nn}
if not QUICK:
    methods["zoomout"] = baselines.zoomout
if SURFACE_ONLY is not None:
    methods["surface_only"] = match.Matcher(SURFACE_ONLY, overrides=["infer.orient=canonical", "infer.use_sdr=false"],
                                            cache_dir=OUT / "fits_surface_only")
t0 = time.perf_counter()
res = benchmark.evaluate_benchmark(BENCH, methods, OUT / "results", clean_dir=DATA, progress=False,
                                  seed=SEED, notes=[f"model: {MODEL_LABEL}, checkpoint {CKPT.name}"])
print(f"benchmark: {time.perf_counter() - t0:.0f} s")
display(Markdown((OUT / "results" / "table.md").read_text()))

# %% [markdown]
# Every cell of the table is the mean over pairs of the per-pair mean geodesic error divided by the square
# root of the target's area, x 100 (the paper's "cm" on FAUST-sized shapes). Check that every method produced
# a finite number on every variant it can run on:

# %%
err = {v: {m: res.summary[v][m]["mean_error_x100"] for m in methods if res.summary[v][m]["status"] == "ok"}
       for v in VARIANTS}
for v in VARIANTS:
    assert MODEL_LABEL in err[v] and "euclidean" in err[v], v
    assert all(np.isfinite(x) and x >= 0 for x in err[v].values()), v
wins = [v for v in VARIANTS if err[v][MODEL_LABEL] < err[v]["euclidean"]]
print(f"{MODEL_LABEL} beats Euclidean NN on {len(wins)}/{len(VARIANTS)} variants: {wins}")

# %% [markdown]
# The accuracy curves pool all points of all pairs: the fraction of points whose error is below a threshold.
# A curve that rises steeply near zero is a precise map; the height at the right end tells how many points
# are matched within a quarter of sqrt(area), roughly "the right body part".

# %%
ncols = min(3, len(VARIANTS))
nrows = int(np.ceil(len(VARIANTS) / ncols))
fig, axes = plt.subplots(nrows, ncols, figsize=(4.2 * ncols, 3.2 * nrows), squeeze=False)
for ax, v in zip(axes.ravel(), VARIANTS):
    curves = {m: (t * 100, f) for m, (t, f) in res.curves[v].items()}
    plots.plot_accuracy_curves(curves, ax=ax, title=v)
for ax in axes.ravel()[len(VARIANTS):]:
    ax.set_visible(False)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 5. The outlier flag
# The matcher also says which source points its fitted template does not explain (farther than
# `infer.outlier_threshold` from the deformed template). On clutter and outlier variants we can score that
# flag against `gt == -1`. None of the paper's baselines separates clutter; this goes beyond the paper.

# %%
flag_file = OUT / "results" / "outlier_flag.md"
if flag_file.exists():
    display(Markdown(flag_file.read_text()))
flags = {v: res.summary[v][MODEL_LABEL].get("outlier_flag") for v in VARIANTS}
for v, f in flags.items():
    if f:
        print(f"{v}: precision {f['precision']:.2f}, recall {f['recall']:.2f}")

# %%
assert any(f is not None for f in flags.values()), "clutter/outlier variants must have a scored flag"

# %% [markdown]
# ## 6. Noise sweep (supplementary §5, SHREC'19 setting)
# The supplementary keeps 20% of the points as strong outliers (Gaussian displacement sigma 0.1) and varies
# the Gaussian noise on the other 80%. `sweeps.noise_sweep` writes one benchmark per level and scores
# every method on it. The learned matcher fits every noisy body afresh (new geometry, new fit).

# `sweeps.run_sweeps` (the command `ifmatch experiments sweeps`) runs both sweeps for a checkpoint, Euclidean
# NN and, when given, the surface-only model, with fits cached on disk: run here, it also computes the
# clutter sweep of section 7.

# %%
t0 = time.perf_counter()
sweep = sweeps.run_sweeps(DATA, SWEEPS, CKPT, surface_only_checkpoint=SURFACE_ONLY, n_bodies=SWEEP_BODIES,
                           sigmas=NOISE_SIGMAS, fractions=CLUTTER_FRACTIONS, seed=SEED, fixed=SWEEP_POINTS,
                           progress=False)
print(f"both sweeps: {time.perf_counter() - t0:.0f} s")
noise, clut = sweep["noise"], sweep["clutter"]
for r in (noise, clut):  # the stand-in keeps its label
    r["errors"] = {(MODEL_LABEL if m == "ifmatch" else m): ys for m, ys in r["errors"].items()}
for m, ys in noise["errors"].items():
    print(f"{m:26s}", "  ".join(f"{s:g}: {y:5.2f}" for s, y in zip(noise["levels"], ys)))

# %%
fig, ax = sweeps.plot_noise_sweep(noise)
plt.show()

# %% [markdown]
# Each level is its own benchmark folder; check that the amounts written are the levels asked for and that
# every method scored every level. The trend is printed, not asserted: in quick mode it says little.

# %%
for s in noise["levels"]:
    idx = json.loads((SWEEPS / "noise" / f"outliers_noise_noise_sigma_{s:g}" / "bench" / "variants.json").read_text())
    assert all(e["params"]["noise_sigma"] == s for e in idx["entries"])
assert all(np.isfinite(y) for ys in noise["errors"].values() for y in ys)
slope = {m: (ys[-1] - ys[0]) for m, ys in noise["errors"].items()}
print("error increase from the lowest to the highest noise level:", {m: round(s, 2) for m, s in slope.items()})

# %% [markdown]
# ## 7. Clutter sweep (supplementary §5, FAUST setting)
# Point clouds with a fraction of points drawn uniformly in the (padded) bounding box: 10% in the main paper,
# 15–30% in the supplementary. Clutter points have no ground truth; a prediction *onto* a clutter point of the
# target is charged through that point's nearest clean vertex.

# %%
for m, ys in clut["errors"].items():
    print(f"{m:26s}", "  ".join(f"{s:g}: {y:5.2f}" for s, y in zip(clut["levels"], ys)))
fig, ax = sweeps.plot_clutter_sweep(clut)
plt.show()

# %%
assert len(clut["levels"]) == len(CLUTTER_FRACTIONS)
assert all(np.isfinite(y) for ys in clut["errors"].values() for y in ys)
print(f"notebook total: {time.perf_counter() - T_START:.0f} s ({'quick' if QUICK else 'full'} mode)")

# %% [markdown]
# ## Summary
# * A benchmark is a folder of corrupted copies of held-out bodies with per-point ground truth;
#   `evaluate_benchmark` turns it into the paper's table (mean normalised geodesic error x 100 per variant and
#   method), accuracy curves and an outlier-flag score.
# * The supplementary's two sweeps are `sweeps.noise_sweep` and `sweeps.clutter_sweep`: one
#   benchmark per level, the same methods on each.
# * In quick mode the model is a 60-step stand-in; its numbers only show that every step runs. Whether
#   ifmatch beats Euclidean NN, and how fast each degrades, is printed above from this run's numbers; run full
#   mode (shipped model) for results worth comparing with the paper's orderings.
#
# ## Exercises
# 1. Add `infer.chamfer_trim=0.1` to the matcher (`match.Matcher(CKPT, overrides=[...])`) and rerun the
#    clutter sweep: does dropping the worst 10% of Chamfer distances help at 30% clutter?
# 2. Run `noise_sweep(..., variant="noisy_cloud")` (noise without outliers) and compare with the curve above:
#    how much of the error is due to the outliers?
# 3. Plot the outlier flag's precision and recall against the clutter fraction.
#
# **Next:** `07_ablations` removes one component at a time (SDFNet, L_surf, L_SDR, the field regularisers,
# the Chamfer refinement) and switches paper choices to the public code's.
