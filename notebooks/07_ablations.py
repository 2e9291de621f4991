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
# # 07 · Ablations: which component does what, and paper versus public code
#
# **Paper:** supplementary §4 "Ablation Studies" (its Table: mean geodesic error x 100 on SHREC'19 /
# FAUST-remesh) and the paper-vs-code differences listed in `docs/method_notes.md`.
#
# | ablation | training objective | test objective | SHREC'19 | FAUST |
# |---|---|---|---|---|
# | ours | L_SDF + L_surf + L_SDR + L_smooth + L_vol | MAP (L_SDF + L_SDR) + Chamfer | 6.5 | 2.6 |
# | w/o SDFNet | L_SDR + L_surf + L_vol + L_smooth | without L_SDF | 11.6 | 14.8 |
# | w/o field-regul. | L_surf + L_SDF | without L_SDR | 7.3 | 4.9 |
# | Tr-Te w/o L_SDR | L_SDF + L_vol + L_smooth + L_surf | L_SDF only | 7.5 | 3.7 |
# | Te w/o L_SDR | as ours | L_SDF only | 6.8 | 3.6 |
# | w/o L_surf | L_SDR + L_vol + L_smooth (+ L_SDF here) | as ours | 17.0 | 26.8 |
# | w/o Opt | as ours | MAP only, no Chamfer refinement (Eq. 10) | 10.8 | 5.0 |
#
# The paper reads two messages from this table: SDFNet matters (a latent learned from the deformation alone
# is worse), and so does SDR (both in training and at test time). The correspondence supervision L_surf
# matters most of all. The *fidelity* rows are not in the paper: each switches one choice from the paper's
# text to what the authors' public code does (linear SDR kernel, volume term on det(grad D), sine DeFieldNet,
# the public loss weights, dropout left on at test time).
#
# ## Learning goals
# After this notebook you can
# 1. express an ablation as config overrides for training and for inference (`ifmatch.studies.ablations.ABLATIONS`)
#    and see which ablations share a training;
# 2. run the study with `ablations.run_ablations` (resumable; one training per distinct config) and read
#    `ablations.md` with the paper's numbers beside ours;
# 3. check the paper's orderings on this run's numbers (`ablations.check_orderings`), instead of trusting
#    them;
# 4. look at the template reconstructed by each ablation (the supplementary's ablation figure).
#
# ## Runtime
# * **quick** (the default: `IFMATCH_MODE` unset or `quick`; what the tests run): the seven paper ablations
#   (five distinct trainings) with the quick preset and **40 training steps** each on 8 anny bodies, evaluated
#   on 3 test bodies (re-meshed and noisy point clouds). About 3 minutes on 2 CPU cores. The models are far too
#   small and too briefly trained for the numbers to mean anything; the notebook shows the machinery, and the
#   ordering check says honestly how much of the paper's table such a run reproduces.
# * **full** (opt-in: `IFMATCH_MODE=full`): every ablation, paper and fidelity (12 rows, 9 distinct trainings),
#   with the `cpu` preset on the 500 bodies of `data/humans_cpu`, evaluated on `data/bench4` (4 held-out bodies,
#   re-meshed and noisy point cloud). Those trainings take about **4–6 h** on 2 CPU cores (3,780 steps each,
#   about 25 min alone, 40 min when two share the machine), so full mode has two sources:
#   - **the committed study** (what a fresh checkout has; about a minute): the table that
#     `data_scripts/ablations_cpu.sh` wrote into `docs/results/ablations_cpu/`, every row of it, read back and
#     checked against the paper's orderings; the template renders of section 7 need the trainings and are
#     skipped;
#   - **the study itself**, when the README's recipe has made `data/humans_cpu`, `data/bench4` and
#     `results/ablations_cpu` (finished trainings and cached fits are reused: minutes; killed ones resume), or
#     with `IFMATCH_ABLATIONS_TRAIN=1` (then it makes its own data, ~20 min more, and trains: hours).
#     `IFMATCH_ABLATIONS=ours,wo_surf,...` restricts that run to a subset.
#
# ## What is simplified
# * Synthetic anny bodies stand in for SHREC'19 and FAUST; the benchmark variants `remeshed` (a mesh) and
#   `noisy_cloud` (a point cloud) stand in for the two data sets.
# * With `model.use_sdfnet=false` there is no SDF term at test time, and this library's MAP stage then does
#   nothing: the "w/o SDFNet" test is latent retrieval + Chamfer refinement. The paper minimises its
#   training objective without L_SDF at test time, which would need the target's correspondences.
# * "w/o L_surf": the paper's equation drops L_SDF as well, its text keeps the SDF representation; we keep
#   L_SDF (only `loss.surf=0`).
#
# ## Contents
# 1. Set-up
# 2. The ablations as data, and the shared trainings
# 3. Data and benchmark
# 4. Running the study
# 5. Ours next to the paper
# 6. Which of the paper's orderings hold in this run
# 7. The reconstructed template per ablation
# 8. Summary, exercises

# %% [markdown]
# ## 1. Set-up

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
from ifmatch import config, mode
from ifmatch.data import corrupt, humans, io
from ifmatch.studies import ablations
from ifmatch.viz import plots

print(ifmatch.mode.banner())
QUICK = ifmatch.mode.is_quick()
print("torch threads:", configure_threads())  # 1 unless IFMATCH_THREADS says otherwise: docs/threads.md
T_START = time.perf_counter()

# %% [markdown]
# Every size of the notebook in one cell. Quick mode starts from a clean folder; full mode keeps its
# trainings (hours each) so that a rerun only evaluates.

# %%
SEED = 0
PRESET = "quick" if QUICK else "cpu"
CFG = config.get_preset(PRESET)
OUT = Path("../out/notebooks/07_ablations")
if QUICK:
    shutil.rmtree(OUT, ignore_errors=True)
OUT.mkdir(parents=True, exist_ok=True)
NAMES = list(ablations.PAPER_ABLATIONS) if QUICK else list(ablations.ABLATIONS)
if os.environ.get("IFMATCH_ABLATIONS"):  # a subset, e.g. the rows whose trainings have finished
    NAMES = os.environ["IFMATCH_ABLATIONS"].split(",")
N_TRAIN, N_TEST = (8, 3) if QUICK else (CFG.data.n_train, CFG.data.n_test)
# no wall-time cap: every row of the table sees the same number of steps, however loaded the machine is
TRAIN_BUDGET = ["train.max_steps=40", "train.max_minutes=none"] if QUICK else ["train.max_minutes=none"]
VARIANTS = list(ablations.DEFAULT_VARIANTS)
# Full mode uses the project's folders when `data_scripts/ablations_cpu.sh` made them (same data, benchmark and
# study folder, so its finished trainings and cached fits are reused); otherwise it makes its own below.
DATA, BENCH, STUDY = OUT / "humans", OUT / "bench", OUT / "study"
PROJECT = not QUICK and all(Path(p).is_file() for p in ("../data/humans_cpu/split.json", "../data/bench4/variants.json"))
if PROJECT:
    DATA, BENCH, STUDY = Path("../data/humans_cpu"), Path("../data/bench4"), Path("../results/ablations_cpu")
# Full mode without the project's folders reads the committed study instead of training for hours (Runtime)
TRAIN_HERE = QUICK or PROJECT or os.environ.get("IFMATCH_ABLATIONS_TRAIN") == "1"
COMMITTED = Path("../docs/results/ablations_cpu")  # written by data_scripts/ablations_cpu.sh (cpu preset)
if not TRAIN_HERE:
    STUDY = COMMITTED
print(f"preset {PRESET}, {len(NAMES)} ablations, variants {VARIANTS}, "
      + (f"data {DATA}, study {STUDY}" if TRAIN_HERE else f"the committed study in {COMMITTED}"))

# %% [markdown]
# ## 2. The ablations as data
# Each entry holds the overrides applied to the training config and those applied at test time, the paper's
# two numbers and a description of the objectives. Overrides are the strict `section.key=value` strings of
# `config.apply_overrides`: a typo fails loudly instead of silently training the full model.

# %%
for n in NAMES:
    a = ablations.ABLATIONS[n]
    tr = ", ".join(a.train_overrides) if len(a.train_overrides) < 4 else f"{len(a.train_overrides)} loss fields"
    print(f"{a.label:22s} train: {tr or '-':45s} test: {', '.join(a.infer_overrides) or '-'}")

# %% [markdown]
# Ablations that change only the test objective (`Te w/o L_SDR`, `w/o Opt`, test-time dropout) share the
# training of `ours`. `training_groups` finds the distinct trainings; the key is a hash of the training config,
# so a different budget or preset never reuses a wrong checkpoint.

# %%
groups = ablations.training_groups(NAMES, PRESET, [f"train.seed={SEED}", *TRAIN_BUDGET])
for key, members in groups.items():
    print(f"{key:28s} <- {', '.join(members)}")

# %%
assert len(groups) < len(NAMES)
assert any({"ours", "te_wo_sdr", "wo_chamfer"} <= set(m) for m in groups.values())

# %% [markdown]
# ## 3. Data and benchmark
# Training bodies and held-out test bodies of one topology (vertex index = ground truth), then the two
# benchmark variants of the test bodies.

# %%
if TRAIN_HERE and DATA == OUT / "humans":
    humans.make_humans(DATA, N_TRAIN, N_TEST, seed=SEED, topology=CFG.data.topology, progress=False)
    corrupt.make_variants(DATA, BENCH, SEED, variants=VARIANTS)
if TRAIN_HERE:
    entries = [e for e in json.loads((BENCH / "variants.json").read_text())["entries"] if e["variant"] in VARIANTS]
    test_names = sorted({e["shape"] for e in entries})
    print(f"{len(entries)} benchmark shapes; test bodies {test_names}")
else:
    print("the committed study was scored on data/bench4: 4 held-out bodies of data/humans_cpu, re-meshed and "
          "noisy point cloud (README, Results)")

# %% [markdown]
# ## 4. Running the study
# `run_ablations` trains each distinct configuration once (`OUT/<train_key>/last.pt`, with `done.json` once
# finished), builds one `Matcher` per ablation with its test-time overrides, and evaluates all of them in one
# `evaluate_benchmark` call (so the geodesic distances of each target are computed once). It writes
# `ablations.md` and `ablations.json`; `ablations.read_ablation_table` reads the rows back, which is how full
# mode shows the committed study without its trainings.

# %%
t0 = time.perf_counter()
if TRAIN_HERE:
    table = ablations.run_ablations(DATA, BENCH, STUDY, preset=PRESET, names=NAMES, seed=SEED,
                                      extra_train_overrides=TRAIN_BUDGET, progress=False, variants=VARIANTS)
    get_ipython().run_line_magic("matplotlib", "inline")  # train.train switched matplotlib to Agg: back inline
else:
    table = ablations.read_ablation_table(COMMITTED)
    NAMES = [r["name"] for r in table]
    print("COMMITTED results (data_scripts/ablations_cpu.sh, cpu preset, 3,780 steps per training): read back, "
          "not recomputed here")
print(f"study: {time.perf_counter() - t0:.0f} s, {len(table)} rows")
display(Markdown((STUDY / "ablations.md").read_text()))

# %%
assert [r["name"] for r in table] == NAMES
assert QUICK or set(NAMES) == set(ablations.ABLATIONS) or os.environ.get("IFMATCH_ABLATIONS"), "every row"
assert all(np.isfinite(r[f"err_{v}"]) for r in table for v in VARIANTS)
assert len({r["train_key"] for r in table}) == len(groups)  # each distinct training once

# %% [markdown]
# ## 5. Ours next to the paper
# The absolute values cannot be compared (other bodies, a model ~100x smaller). What can be compared is the
# *shape* of the table: each ablation's error relative to the full model. A bar above 1 means the component
# removed helped.

# %%
by = {r["name"]: r for r in table}
paper_rows = [n for n in NAMES if ablations.ABLATIONS[n].kind == "paper" and n != "ours"]
x = np.arange(len(paper_rows))
series = {f"this run ({v})": [by[n][f"err_{v}"] / by["ours"][f"err_{v}"] for n in paper_rows] for v in VARIANTS}
series["paper SHREC'19"] = [by[n]["paper_shrec19"] / by["ours"]["paper_shrec19"] for n in paper_rows]
series["paper FAUST"] = [by[n]["paper_faust"] / by["ours"]["paper_faust"] for n in paper_rows]
fig, ax = plt.subplots(figsize=(9, 3.6))
w = 0.8 / len(series)
for i, (lab, ys) in enumerate(series.items()):
    ax.bar(x + (i - (len(series) - 1) / 2) * w, ys, w, label=lab)
ax.axhline(1.0, color="k", lw=0.8)
ax.set_xticks(x, [ablations.ABLATIONS[n].label for n in paper_rows], rotation=20)
ax.set_yscale("log")
ax.set_ylabel("error / error of ours")
ax.legend(fontsize=8)
fig.tight_layout()
plt.show()

# %% [markdown]
# ## 6. Which of the paper's orderings hold in this run
# `check_orderings` tests each statement the paper's table supports ("w/o L_surf is the worst", "Te w/o L_SDR
# is worse than ours", ...) on this run's numbers, per variant and on the mean over variants, and counts the
# pairs of ablations ordered as in the paper (pairs on which SHREC'19 and FAUST disagree are left out). The
# text below is generated from the numbers of this run; nothing is asserted about the outcome.
#
# One tie is built in: a point cloud has no signed distance of its own, so the test-time SDR term is never
# used on `noisy_cloud`, and "Te w/o L_SDR" equals "ours" there by construction (the statement that it is
# worse cannot hold on clouds). The SDR test-time comparison is meaningful on the mesh variant only.

# %%
cols = [f"err_{v}" for v in VARIANTS] + ["err_mean"]
checks = {col: {c["id"]: c for c in ablations.check_orderings(table, key=col)} for col in cols}


def cell(x):
    if x is None:
        return "-"  # an ablation it needs did not run
    if x["id"] == "pairwise":
        return x["claim"].split(": ")[-1]  # "agree/total"
    return "holds" if x["holds"] else "does not hold"


lines = [f"**The paper's orderings in this run** ({'QUICK mode: tiny models, 40 steps' if QUICK else PRESET + ' preset'})",
         "", "| paper's statement | " + " | ".join(VARIANTS) + " | mean over variants |", "|---" * (len(cols) + 1) + "|"]
for cid, c in checks["err_mean"].items():
    text = "pairs of ablations ordered as in the paper" if cid == "pairwise" else c["claim"]
    lines.append(f"| {text} | " + " | ".join(cell(checks[col].get(cid)) for col in cols) + " |")
display(Markdown("\n".join(lines)))

# %%
n_hold = sum(c["holds"] for c in checks["err_mean"].values() if c["kind"] == "claim")
n_all = sum(c["kind"] == "claim" for c in checks["err_mean"].values())
print(f"{n_hold}/{n_all} of the paper's ordering statements hold on the mean error of this run")
assert n_all >= 5 or set(NAMES) < set(ablations.PAPER_ABLATIONS)  # every statement checked when all ran

# %% [markdown]
# ## 7. The reconstructed template per ablation
# The supplementary's ablation figure shows the template mesh deformed onto a test shape by each ablation.
# The template keeps its faces, coloured by its own rest-pose coordinates: a smooth deformation keeps the
# colours smooth and the surface unfolded; folds, spikes or shrunken limbs show what a missing term lets
# happen. (The paper reports SDR giving a visibly smoother reconstruction.)

# %%
deformed = {}
if TRAIN_HERE:
    shape = io.load_mesh(DATA / "meshes" / f"{test_names[0]}.ply")
    fig, deformed = ablations.render_template_per_ablation(
        STUDY, shape, names=NAMES, preset=PRESET, seed=SEED, extra_train_overrides=TRAIN_BUDGET,
        path=OUT / "template_per_ablation.png", ncols=4, window_size=(220, 330) if QUICK else (300, 450))
    plt.show()
else:  # the renders need the trainings; show the ones an earlier full run of this notebook made
    print("the renders need the study's trainings (IFMATCH_ABLATIONS_TRAIN=1, or the README's recipe); below, the "
          "figure of an earlier full run on the project's folders (11 rows: the det(grad D) training had not "
          "finished)")
    plots.show_image(plt.imread("../docs/figures/ablations_cpu_templates.png"), width=12)

# %% [markdown]
# A number to go with the picture: how far the deformed template's vertices lie from the input surface
# (one-sided Chamfer, template -> shape, in units of the shape's size). Large values mean the template was not
# pulled onto the shape.

# %%
from scipy.spatial import cKDTree

if deformed:
    scale = float(np.linalg.norm(shape.vertices - shape.vertices.mean(0), axis=1).max())
    tree = cKDTree(shape.vertices)
    fit_err = {n: float(tree.query(d)[0].mean() / scale) for n, d in deformed.items()}
    for n, e in sorted(fit_err.items(), key=lambda t: t[1]):
        print(f"{ablations.ABLATIONS[n].label:22s} template -> shape distance {100 * e:5.2f} % of the radius")
    assert set(fit_err) == set(NAMES) and all(np.isfinite(list(fit_err.values())))
print(f"notebook total: {time.perf_counter() - T_START:.0f} s ({'quick' if QUICK else 'full'} mode)")

# %% [markdown]
# ## Summary
# * An ablation is data: training overrides, test-time overrides, the paper's numbers. Ablations that differ
#   only at test time share one training; `run_ablations` trains each distinct config once and can be
#   stopped and rerun.
# * The table of this run sits beside the paper's, and the orderings the paper claims are checked on this
#   run's numbers (section 6), not assumed. In quick mode the models are tiny and briefly trained, so few
#   orderings are expected to survive; in full mode (cpu preset) the check is the reproduction test.
# * The template per ablation shows what each term does to the deformation field.
#
# ## Exercises
# 1. Add the fidelity rows in quick mode (`NAMES = list(ablations.ABLATIONS)`): which public-code choice
#    changes the error most?
# 2. Raise the budget to `train.max_steps=300`: do more of the paper's orderings hold?
# 3. Run `ifmatch.studies.training_size.training_size_sweep` with sizes (4, 8) on this data (supplementary §5) and compare the
#    full model with the surface-only baseline.
#
# **Previous:** `06_robustness` (benchmark table, noise and clutter sweeps).
