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
# # 04 · Training: latents, two hypernetworks and the energy of Eq. 8
#
# **Paper:** Sundararaman, Pai, Ovsjanikov, *Implicit Field Supervision for Robust Non-Rigid Shape
# Matching*, ECCV 2022, §3.2–3.5: the on-surface loss $\mathcal{L}_\mathrm{surf}$ (Eq. 1), the Signed
# Distance Regularisation $\mathcal{L}_\mathrm{SDR}$ (Eq. 2–4), the smoothness and volume terms (Eq. 5–6),
# the SDFNet loss $\mathcal{L}_\mathrm{SDF}$ (Eq. 7) and their weighted sum, the training energy
#
# $$\mathcal{E}_\mathrm{Train} = \Lambda_1 \mathcal{L}_\mathrm{SDF} + \Lambda_2 \mathcal{L}_\mathrm{surf}
#   + \Lambda_3 \mathcal{L}_\mathrm{SDR} + \Lambda_4 \mathcal{L}_\mathrm{Smooth} + \Lambda_5 \mathcal{L}_\mathrm{vol}
#   \qquad (8)$$
#
# with $\Lambda = (1, 500, 50, 5, 20)$. Notebooks 02 and 03 built the networks and each loss term; here we
# train them together on a handful of anny bodies and look inside the result.
#
# ## Learning goals
# After this notebook you can
# 1. train a model with `ifmatch.train.train` from a humans folder and read its JSON-lines log;
# 2. tell the **unweighted** terms (what each loss function returns) from the **weighted** ones (what the
#    optimiser sees, `ifmatch.train.loss_weights`), and say which term dominates Eq. 8 when;
# 3. deform the template with a training latent, compare it vertex by vertex with the true body, and see
#    the error fall from the identity-like initialisation to the end of training;
# 4. look at the learned latent space (PCA) next to the parameters the bodies were generated with;
# 5. interrupt and resume a run, and check that the resumed run is the run you would have had.
#
# ## Runtime
# * **quick** (the default: `IFMATCH_MODE` unset or `quick`; what the tests run): the `quick` preset (latent 16,
#   widths 32) on 12 decimated bodies (1,229 vertices), 400 optimiser steps; about a minute on 2 CPU cores. The
#   model is tiny and undertrained: read the pictures for *what happens*, not for how good it gets.
# * **full** (opt-in: `IFMATCH_MODE=full`): the `cpu` preset (latent 128, the sizes of the shipped model) on 48
#   bodies for 1,500 steps, capped at 20 minutes; roughly 15–20 minutes on 2 CPU cores. The shipped model
#   (`ifmatch/assets/model_cpu.pt`) is the same preset with the public code's loss weights, trained on 500
#   bodies for 60 epochs (3,780 steps) in 28 min on the project's 2-core CPU machine with a second training on
#   the other core (`ifmatch train --preset cpu --loss-weights upstream`; README, "The shipped model"). The
#   paper trained ~12 h on a GPU.
#
# ## What is simplified
# * A dozen bodies instead of the paper's thousands of SURREAL shapes, and minutes instead of 30 epochs.
# * The coarse anny topology `notoes_collapse10pc` for training (`docs/calibration.md`: at equal time it beat
#   the full 13k-vertex mesh); the quick preset has no dropout.
# * The latent prior weight is our choice (`loss.latent = 1e-3`): the paper does not give one.
#
# ## Contents
# 1. Data and configuration
# 2. Training
# 3. The loss terms over time
# 4. Weighted versus unweighted terms
# 5. The template deformed to the training shapes
# 6. The latent space
# 7. Checkpoints and resuming
# 8. Summary, exercises, next

# %%
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")  # headless pyvista (EGL)

import json
import shutil
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

import ifmatch
from ifmatch.threads import configure_threads
from ifmatch import checkpoint, config, errors, losses, mode, model
from ifmatch.data import humans, io
from ifmatch.viz import plots, render
from ifmatch import train as T

print(ifmatch.mode.banner())
QUICK = ifmatch.mode.is_quick()
print("torch threads:", configure_threads())  # 1 unless IFMATCH_THREADS says otherwise: docs/threads.md

# %% [markdown]
# ## 1. Data and configuration
#
# All the sizes of this notebook sit in the next cell. The output folder (`out/` at the top of the
# repository) is ignored by git. Bodies are regenerated from the seed on every run (deterministic, a few
# seconds); the model is retrained from scratch.

# %%
SEED = 0
PRESET = "quick" if QUICK else "cpu"
N_TRAIN = 12 if QUICK else 48
STEPS = 400 if QUICK else 1500
RESUME_STEPS = 40 if QUICK else 60  # the "2N" of section 7
OUT = Path("../out/notebooks/04_training")
OUT.mkdir(parents=True, exist_ok=True)

# %% [markdown]
# `make_humans` writes the folder layout of `DEVELOPING.md`: a template (mean body, rest pose), the
# meshes, `split.json` and `params.json` with every sampled parameter. We only need a train split here.
# The preset fixes the topology the model is trained on.

# %%
cfg0 = config.get_preset(PRESET)
DATA = OUT / "humans"
info = humans.make_humans(DATA, N_TRAIN, 0, seed=SEED, topology=cfg0.data.topology, progress=False)
print(f"{len(info['train'])} bodies ({cfg0.data.topology}) in {info['seconds']:.1f} s")

# %% [markdown]
# The preset sets the networks, the point counts per step and the budget; we change only the budget and
# the logging with **strict overrides** (`config.apply_overrides`: a typo in a key is an error, not a silent
# no-op). `max_steps` bounds the run whatever `epochs` says; `max_minutes` is a wall-time cap. The model
# description lists where the parameters are: almost all sit in the last layers of the hypernetwork heads,
# which output whole weight matrices.

# %%
cfg = config.apply_overrides(cfg0, [f"train.max_steps={STEPS}", "train.log_every=5",
                                    "train.checkpoint_every=100", "train.max_minutes=20"])
print(model.describe(cfg, N_TRAIN))
print("per shape and step:", {k: getattr(cfg.data, k) for k in ("n_surface", "n_sdr", "n_sdf_surface", "n_sdf_volume")})

# %% [markdown]
# `load_training_set` preprocesses every body once (normalised to the unit sphere, surface samples with
# normals, volume samples with signed distances; cached on disk) and keeps the samples in memory. For each
# template surface sample it also stores its ground-truth image on every training body: same triangle, same
# barycentric coordinates, since all bodies share the template's triangles. That is the supervision of
# $\mathcal{L}_\mathrm{surf}$.

# %%
data = T.load_training_set(DATA, cfg, progress=False)
print(f"{len(data)} shapes; template: {len(data.t_surface)} surface and {len(data.t_volume)} volume samples")
print("one shape:", {k: tuple(getattr(data.shapes[0], k).shape) for k in ("surface_points", "volume_points", "surface_targets")})

# %% [markdown]
# ## 2. Training
#
# One optimiser step takes a batch of shapes and, for each, draws fresh points: surface and volume samples
# of the shape for SDFNet, template surface samples for $\mathcal{L}_\mathrm{surf}$, and template volume
# samples for $\mathcal{L}_\mathrm{SDR}$, $\mathcal{L}_\mathrm{Smooth}$ and $\mathcal{L}_\mathrm{vol}$
# (`train.make_batch`). Adam updates the hypernetworks **and** the latent codes of the batch (the
# auto-decoder: there is no encoder). The run folder receives `last.pt` (atomic checkpoints, the template is
# stored inside), `config.json`, `log.jsonl` (one row every `log_every` steps) and `loss_curves.png`.

# %%
RUN = OUT / "run"
shutil.rmtree(RUN, ignore_errors=True)
summary = T.train(cfg, data, RUN, progress=False)
print(f"{summary['steps']} steps in {summary['seconds']:.1f} s (stopped by: {summary['stopped']})")
print(sorted(p.name for p in RUN.iterdir()))

# %% [markdown]
# ### The deformation terms: Eqs. 1, 5 and 6
#
# Notebook 02 taught $\mathcal{L}_\mathrm{SDF}$ (Eq. 7) and notebook 03 the SDR (Eqs. 2–4). The three other
# terms of Eq. 8 look only at DeFieldNet's displacement $D_\omega$.
#
# **On-surface supervision (Eq. 1).** A template surface sample $\tilde t_i$ and its ground-truth image
# $\tilde x_i$ on the training shape (same triangle, same barycentric coordinates) should meet:
#
# $$\mathcal{L}_\mathrm{surf} = \sum_{\tilde x_i \in \partial\mathcal{S}} \big\lVert \tilde x_i - \hat{\tilde x}_i
#   \big\rVert_2, \qquad \hat{\tilde x}_i = \tilde t_i + D_\omega(\tilde t_i) \qquad (1)$$
#
# (`losses.surface_loss`; a mean rather than a sum, so that its weight does not depend on how many points a
# step draws; `loss.surf_squared=true` is the public code's squared distance).
#
# **Smoothness (Eq. 5).** Neighbouring template points should move alike: the Jacobian of the displacement,
# a $3 \times 3$ matrix per point of the template volume, should be small,
#
# $$\mathcal{L}_\mathrm{Smooth} = \sum_{t_i \in [\mathcal{T}]} \big\lVert \nabla D_\omega(t_i) \big\rVert_2
#   \qquad (5)$$
#
# (`losses.jacobian` by three autograd passes, `losses.smoothness_loss` its Frobenius norm: zero for a
# translation).
#
# **Volume preservation (Eq. 6).** A map that keeps volumes has a Jacobian of determinant 1:
#
# $$\mathcal{L}_\mathrm{vol} = \sum_{t_i \in [\mathcal{T}]} \big\lvert \det\big(\nabla D_\omega(t_i)\big) - 1
#   \big\rvert \qquad (6)$$
#
# The map that moves the template is $t \mapsto t + D_\omega(t)$, whose Jacobian is $I + \nabla D_\omega$, so
# `losses.volume_loss` takes the determinant of that by default (`loss.volume_form=deformation`: zero for the
# identity and for any rigid motion). The public code takes the determinant of $\nabla D_\omega$ itself
# (`loss.volume_form=displacement`), which charges 1 for the identity (`docs/method_notes.md`). Three fields
# with known answers show the difference.

# %%
pts = (torch.rand(1, 256, 3, generator=torch.Generator().manual_seed(SEED)) * 2 - 1).requires_grad_()
cos_a, sin_a = np.cos(0.3), np.sin(0.3)
R = torch.tensor([[cos_a, 0.0, sin_a], [0.0, 1.0, 0.0], [-sin_a, 0.0, cos_a]], dtype=torch.float32)  # 0.3 rad about Y
fields = {"translation": pts * 0 + torch.tensor([0.1, 0.0, 0.0]), "rotation": pts @ R.T - pts,
          "scaling x1.1": 0.1 * pts}
jac = {name: losses.jacobian(D, pts) for name, D in fields.items()}
for name, j in jac.items():
    print(f"{name:13s} L_smooth {float(losses.smoothness_loss(j)):.4f}   L_vol {float(losses.volume_loss(j)):.4f}"
          f"   (public code's form: {float(losses.volume_loss(j, form='displacement')):.4f})")

# %%
assert float(losses.smoothness_loss(jac["translation"])) < 1e-6 and float(losses.volume_loss(jac["translation"])) < 1e-6
assert abs(float(losses.smoothness_loss(jac["rotation"])) - 2 * np.sqrt(1 - cos_a)) < 1e-5   # |R - I|_F
assert float(losses.volume_loss(jac["rotation"])) < 1e-5                                     # rigid: volume kept
assert abs(float(losses.volume_loss(jac["scaling x1.1"])) - (1.1 ** 3 - 1)) < 1e-4            # det(1.1 I) - 1

# %% [markdown]
# ## 3. The loss terms over time
#
# The log has one row per `log_every` steps with every **unweighted** term, the weighted total, the epoch
# and the wall time. `plots.plot_loss_curves` draws one line per term; we choose the terms so that the
# bookkeeping columns (`epoch`, `seconds`) stay out of it. Terms that are zero by configuration (the
# optional upstream `sdr_surface`) are left out too.

# %%
rows = T.read_log(RUN / "log.jsonl")
TERMS = ["sdf_value", "sdf_offsurface", "sdf_normal", "sdf_eikonal", "surf", "sdr", "smooth", "vol", "latent"]
fig, axes = plt.subplots(1, 2, figsize=(12, 4))
plots.plot_loss_curves(rows, axes[0], terms=TERMS, title="unweighted terms")
plots.plot_loss_curves(rows, axes[1], terms=["total"], title="total (Eq. 8, weighted)")
fig.tight_layout()
fig.savefig(OUT / "loss_terms.png", dpi=80)
plt.show()

# %% [markdown]
# The total and the on-surface term must have fallen clearly; we compare the mean of the first and the
# last few logged rows (single rows are noisy: each step draws new points and a new batch).

# %%
def early_late(key, n=4):
    v = np.array([r[key] for r in rows])
    return v[:n].mean(), v[-n:].mean()

for k in ("total", "surf", "sdf_value"):
    a, b = early_late(k)
    print(f"{k:10s} {a:9.4f} -> {b:9.4f}")
assert early_late("total")[1] < 0.8 * early_late("total")[0], "the training energy fell"
assert early_late("surf")[1] < 0.6 * early_late("surf")[0], "L_surf fell"

# %% [markdown]
# Reading the curves: $\mathcal{L}_\mathrm{surf}$ (mean distance, unit-sphere units, between deformed
# template samples and their true images) falls steadily. The Jacobian terms $\mathcal{L}_\mathrm{Smooth}$
# and $\mathcal{L}_\mathrm{vol}$ start near zero (a fresh DeFieldNet is almost the identity map, which has
# $\nabla D \approx 0$ and $\det(I + \nabla D) \approx 1$) and **rise** as the field learns to move the
# template: they are regularisers that the data term pays for. The latent prior rises as the codes spread
# out from their $\mathcal{N}(0, 0.01^2)$ initialisation.
#
# ## 4. Weighted versus unweighted terms
#
# Every loss function returns an unweighted, named term; the weights live in the config and one function
# combines them (`losses.total_loss`). `train.loss_weights` lists them: $\Lambda_1$ times SIREN's inner
# weights for the four SDF terms, then $\Lambda_2 \ldots \Lambda_5$ and the latent prior.

# %%
w = T.loss_weights(cfg.loss)
for k in TERMS:
    print(f"{k:15s} weight {w[k]:>8g}")

# %% [markdown]
# The logged total must be exactly the weighted sum of the logged terms: that is Eq. 8 (plus the prior),
# checked on every row.

# %%
recomputed = np.array([sum(w[k] * r[k] for k in w) for r in rows])
logged = np.array([r["total"] for r in rows])
assert np.allclose(recomputed, logged, rtol=1e-4), "total = sum of weight x term"
print("max relative difference:", float(np.max(np.abs(recomputed - logged) / logged)))

# %% [markdown]
# Weights change the picture completely. Unweighted, the SDF normal, eikonal and smoothness terms look
# largest; weighted, the SDF value term ($\Lambda_1 \cdot 3000$) and $\Lambda_2 \mathcal{L}_\mathrm{surf}$
# carry the energy, and the latent prior is negligible. The bars show each term's share of the total at the
# first and the last logged step: as $\mathcal{L}_\mathrm{surf}$ falls, the SDF terms take a larger share.

# %%
weighted_rows = [{"step": r["step"], **{k: w[k] * r[k] for k in TERMS}} for r in rows]
fig, axes = plt.subplots(1, 2, figsize=(12, 4))
plots.plot_loss_curves(weighted_rows, axes[0], terms=TERMS, title="weighted terms (what Adam sees)")
share = np.array([[w[k] * rows[i][k] / rows[i]["total"] for k in TERMS] for i in (0, -1)])
x = np.arange(len(TERMS))
axes[1].bar(x - 0.2, share[0], 0.4, label=f"step {rows[0]['step']}")
axes[1].bar(x + 0.2, share[1], 0.4, label=f"step {rows[-1]['step']}")
axes[1].set_xticks(x, TERMS, rotation=45, ha="right")
axes[1].set_ylabel("share of the total")
axes[1].legend()
fig.tight_layout()
fig.savefig(OUT / "weighted_terms.png", dpi=80)
plt.show()

# %% [markdown]
# ## 5. The template deformed to the training shapes
#
# A trained latent $\alpha_i$ defines a deformation $t \mapsto t + D_{\omega_i}(t)$ of the whole template
# volume. Applied to the template's **vertices** it gives a mesh with the template's triangles that should
# lie on body $i$, vertex for vertex (all bodies share the template's topology, so vertex $v$ of the
# template should land on vertex $v$ of the body). Both live in the normalised frame of their own shape.
#
# For the "before" picture we rebuild the model exactly as `train` initialises it (same seed, same
# constructor), so the comparison is init versus end of the same run.

# %%
trained, cfg_run, state = checkpoint.load_model(RUN / "last.pt")
torch.manual_seed(cfg_run.train.seed)
init = model.IFMatchModel(cfg_run.model, len(data)).eval()
tv = torch.as_tensor(np.asarray(data.template["vertices"], np.float32))
faces = np.asarray(data.template["faces"])
names = state["train_names"]
gt = np.stack([io.normalise(io.load_mesh(DATA / "meshes" / f"{n}.ply").vertices)[0] for n in names])


def deformed_vertices(net, ids):
    z = net.latents.weight[ids]
    with torch.no_grad():
        return net.deform(z, tv[None].expand(len(ids), -1, -1)).numpy()

# %% [markdown]
# The per-vertex error is the Euclidean distance between the deformed template vertex and the same vertex of
# the true body (unit-sphere units: 0.01 is about 9 mm on a 1.8 m body).

# %%
ids = list(range(len(names)))
err_init = np.linalg.norm(deformed_vertices(init, ids) - gt, axis=-1)   # (n_shapes, V)
D_end = deformed_vertices(trained, ids)
err_end = np.linalg.norm(D_end - gt, axis=-1)
print(f"mean per-vertex error: init {err_init.mean():.4f}  end {err_end.mean():.4f}")
print("per shape (end):", np.round(err_end.mean(1), 3))
assert err_end.mean() < 0.6 * err_init.mean(), "training brought the deformed template closer to the bodies"
assert (err_end.mean(1) < err_init.mean(1)).all(), "... for every training shape"

# %% [markdown]
# Three bodies: the true body, the template deformed with the initial latent (that is nearly the template
# itself, in its rest pose), and with the trained latent. Both deformed templates are coloured by their
# per-vertex error on one fixed scale, from dark blue (0) to yellow (three times the mean trained error and
# above). At initialisation the error is the whole pose difference, so most of the body saturates; after
# training what remains sits mostly at the extremities (hands, feet), which move most from the rest pose.

# %%
cmap, vmax = plt.get_cmap("viridis"), 3 * float(err_end.mean())
D_init = deformed_vertices(init, ids)
items = []
for i in (0, 3, 6):
    items.append((f"{names[i]} (true)", gt[i], faces, None))
    items.append((f"init, err {err_init[i].mean():.3f}", D_init[i], faces, cmap(np.clip(err_init[i] / vmax, 0, 1))[:, :3]))
    items.append((f"trained, err {err_end[i].mean():.3f}", D_end[i], faces, cmap(np.clip(err_end[i] / vmax, 0, 1))[:, :3]))
fig = render.render_gallery(items, OUT / "deformed_template.png", ncols=3, window_size=(220, 330))
plt.show()

# %% [markdown]
# ## 6. The latent space
#
# The codes are the only per-shape state. With 12 shapes and a 16-dimensional code (quick mode) we cannot
# expect structure, but the tool is the one to use on a real run: project the codes on their two principal
# components and colour them by what generated each body, read from `params.json` (pose template and
# phenotype).

# %%
params = json.loads((DATA / "params.json").read_text())
body = {b["name"]: b for b in params["bodies"]}
Z = trained.latents.weight.detach().numpy()
Zc = Z - Z.mean(0)
U, S, Vt = np.linalg.svd(Zc, full_matrices=False)
pc = Zc @ Vt[:2].T
explained = S**2 / (S**2).sum()
print(f"latents {Z.shape}, std {Z.std():.3f} (init std {cfg_run.model.latent_init_std}); "
      f"PC1+PC2 explain {explained[:2].sum():.0%}")

# %%
pose_of = [body[n]["pose"].get("template", "?") for n in names]
height = np.array([body[n]["phenotype"]["height"] for n in names])
fig, axes = plt.subplots(1, 2, figsize=(11, 4))
for k, p in enumerate(sorted(set(pose_of))):
    m = np.array([q == p for q in pose_of])
    axes[0].scatter(pc[m, 0], pc[m, 1], label=p, s=40, color=plt.get_cmap("tab20")(k))
axes[0].legend(fontsize=7, title="pose template")
sc = axes[1].scatter(pc[:, 0], pc[:, 1], c=height, cmap="viridis", s=40)
fig.colorbar(sc, ax=axes[1], label="phenotype 'height' (anny, 0..1)")
for ax in axes:
    ax.set(xlabel="PC 1", ylabel="PC 2")
fig.tight_layout()
fig.savefig(OUT / "latent_pca.png", dpi=80)
plt.show()

# %% [markdown]
# The codes left their initialisation (their spread grew far beyond 0.01), and the singular values are
# sorted, as a PCA must give. Whether pose or body shape dominates the first components is a question for a
# real run (exercise 3).

# %%
assert Z.std() > 3 * cfg_run.model.latent_init_std, "the latents moved away from their initialisation"
assert np.all(np.diff(S) <= 1e-9) and 0 < explained[:2].sum() <= 1 + 1e-9

# %% [markdown]
# ## 7. Checkpoints and resuming
#
# Long runs die or run out of budget: a cluster job hits its wall-time limit, a laptop sleeps. `train`
# writes `last.pt` atomically (a kill leaves the old file or the new one, never half a file), and
# `train(..., resume=True)` continues from it. Each epoch's data order and each step's point draws are
# functions of (seed, step) alone, so a resumed run sees exactly the batches an uninterrupted run would
# have seen.
#
# We train N steps, then resume the same run with a budget of 2N. The budget fields (`max_steps`,
# `epochs`, `max_minutes`, logging) may change between the two calls; everything that shapes the
# optimisation may not (it is checked: a checkpoint made with another loss, model or data is refused).

# %%
N = RESUME_STEPS // 2
RES = OUT / "run_resume"
shutil.rmtree(RES, ignore_errors=True)
first = T.train(config.apply_overrides(cfg, [f"train.max_steps={N}"]), data, RES, progress=False)
cfg_r = config.apply_overrides(cfg, [f"train.max_steps={2 * N}"])
second = T.train(cfg_r, data, RES, resume=True, progress=False)
print(f"first call: {first['steps']} steps; after resume: {second['steps']} steps")

# %% [markdown]
# The checks: the checkpoint says 2N; the log holds each logged step once (a resumed run also drops rows
# written after the last checkpoint, as a killed run leaves them); and the losses are those of the first
# 2N steps of the uninterrupted run of section 2 (same seed and data, only a larger `max_steps`).

# %%
ck = checkpoint.read_checkpoint(RES / "last.pt")
rows_r = T.read_log(RES / "log.jsonl")
steps_r = [r["step"] for r in rows_r]
print(f"checkpoint step {ck['step']}, logged steps {steps_r}")
assert first["steps"] == N and second["steps"] == ck["step"] == 2 * N
assert steps_r == sorted(set(steps_r)) and steps_r[-1] == 2 * N
ref = {r["step"]: r for r in rows}
assert all(np.isclose(r["total"], ref[r["step"]]["total"], rtol=1e-5) for r in rows_r if r["step"] in ref), \
    "the resumed run reproduces the uninterrupted one"

# %% [markdown]
# A resume with a changed loss weight is refused with a one-line `CheckpointError`, so two halves of a run
# can never silently mix two objectives.

# %%
other = config.apply_overrides(cfg_r, ["loss.surf=400"])
try:
    T.train(other, data, RES, resume=True, progress=False)
    refused = None
except errors.CheckpointError as exc:
    refused = str(exc)
print(refused)
assert refused is not None and "another config" in refused

# %% [markdown]
# ## 8. Summary
#
# * `train.train(cfg, data, out_dir)` optimises the latents and both hypernetworks on Eq. 8; the log holds
#   the **unweighted** terms and the weighted total, and the total is exactly
#   $\sum_k w_k \cdot \mathrm{term}_k$ with the weights of `train.loss_weights`.
# * The weights, not the raw magnitudes, decide what the optimiser works on: here the SDF value term and
#   $\Lambda_2 \mathcal{L}_\mathrm{surf}$; the smoothness and volume terms grow from zero as the field
#   learns to move the template.
# * A trained latent deforms the template onto its body vertex by vertex; the per-vertex error fell clearly
#   from the (near-identity) initialisation, most at the extremities.
# * The latent codes spread out from their initialisation; PCA plus the generating parameters in
#   `params.json` is the way to ask what they encode.
# * Checkpoints are atomic; a run can be resumed with a larger budget (not with another loss, model or
#   data), and the resumed run reproduces the uninterrupted one step for step.
#
# In quick mode everything above comes from a tiny model trained for under a minute: the curves and the
# checks are real, the accuracy is not paper-scale.
#
# ## Exercises
# 1. Set `loss.smooth=0` and `loss.vol=0` (the "no field regularisers" ablation). Does $\mathcal{L}_\mathrm{surf}$
#    fall faster? Render the deformed template *volume* (`data.t_volume`) of both runs: what happens off
#    the surface?
# 2. Set `loss.sdf=0` (no SDFNet term). How do the latent codes and the per-vertex error change?
# 3. In full mode, colour the latent PCA by `morphological_age`, `weight` and the pose template. Which
#    varies along PC 1?
# 4. Simulate a queue of short jobs: set `train.max_minutes=0.02` and call `train(..., resume=True)` in a
#    loop until `max_steps` is reached. Then kill a run instead (`ifmatch train ... &`, `kill -9`) and
#    resume it with `ifmatch train ... --resume`. Which steps does the log show in each case?
#
# ## Next
# Notebook 05 fits the latent of **unseen** shapes with the trained networks frozen (Eq. 9–10), and maps
# pairs of shapes through their deformed templates.
