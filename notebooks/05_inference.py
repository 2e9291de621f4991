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
# # 05 · Inference: fitting unseen shapes, the map, and the outlier flag
#
# **Paper:** Sundararaman, Pai, Ovsjanikov, *Implicit Field Supervision for Robust Non-Rigid Shape
# Matching*, ECCV 2022, §3.6 (Inference). With the networks frozen, an unseen shape gets a latent code in two
# stages: a **MAP fit** under the SDF terms (and SDR where the input has a reliable signed distance),
#
# $$\alpha_i = \arg\min_{\alpha} \Lambda_1 \mathcal{L}_\mathrm{SDF} + \Lambda_3 \mathcal{L}_\mathrm{SDR},
#   \qquad \omega = \Gamma_{HD}(\alpha_i) \qquad (9)$$
#
# then a **Chamfer refinement** of the deformed template against the input points,
#
# $$\alpha_\mathrm{opt} = \arg\min_{\alpha} \sum_{\tilde s \in \partial\mathcal{S}} \min_{\tilde t_i}
#   |D_\omega(\tilde t_i) - \tilde s|^2 + \sum_{\tilde t_i \in \partial\mathcal{T}} \min_{\tilde s}
#   |D_\omega(\tilde t_i) - \tilde s|^2 \qquad (10)$$
#
# and finally two shapes are matched **through their deformed templates** by nearest neighbours.
#
# ## Learning goals
# After this notebook you can
# 1. fit a mesh and a point cloud (a virtual depth scan) with `ifmatch.infer.Fitter`, and read the loss
#    histories of both stages;
# 2. run the steps of one fit by hand (retrieval, stage 1, stage 2) and watch the Chamfer refinement move the
#    deformed template;
# 3. compute maps mesh→mesh and cloud→mesh with `ifmatch.match.Matcher`, show them by colour transfer and
#    by transferring a texture defined on the template;
# 4. measure the geodesic error of a map against the Euclidean nearest-neighbour baseline;
# 5. use the per-point outlier flag on a cluttered cloud and measure its precision and recall.
#
# ## Runtime
# * **quick** (the default: `IFMATCH_MODE` unset or `quick`; what the tests run): a tiny model is trained here
#   first (the `quick` preset, 12 decimated anny bodies, 300 steps, ~25 s), then every fit takes a second or
#   two; about a minute in all on 2 CPU cores. **Its maps are poor** (the model saw 12 bodies for seconds): read
#   the pictures for what each step does, not for accuracy.
# * **full** (opt-in: `IFMATCH_MODE=full`): the shipped model `ifmatch/assets/model_cpu.pt` (the `cpu` preset
#   with the public code's loss weights, chosen on a validation split, trained on 500 bodies in 28 min on 2
#   cores; see notebook 04 and the README), on held-out bodies of its data seed; a few minutes. If the
#   shipped model is missing, a `cpu`-preset model is trained here first (capped at 15 minutes) and the notebook
#   says so.
#
# ## What is simplified
# * Bodies and corruptions are synthetic (anny bodies, `ifmatch.data.corrupt` variants), so the ground truth is
#   exact; notebook 06 runs the benchmarks.
# * One fit per shape (the retrieval initialisation picks the best training latent, no restarts), no
#   rotation search: the inputs are upright in the canonical frame.
#
# ## Contents
# 1. A trained model and unseen shapes
# 2. Fitting an unseen mesh: stage 1 (MAP) and stage 2 (Chamfer)
# 3. Fitting a virtual depth scan
# 4. One fit, step by step
# 5. Colour transfer: mesh→mesh and cloud→mesh
# 6. Texture transfer through the template
# 7. Geodesic error versus the Euclidean baseline
# 8. The outlier flag on a cluttered cloud
# 9. Summary, exercises, next

# %%
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")  # headless pyvista (EGL)

import json
import shutil
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch
from scipy.spatial import cKDTree

import ifmatch
from ifmatch.threads import configure_threads
from ifmatch.eval import baselines, geodesics, metrics
from ifmatch import checkpoint, config, errors, infer, match, mode, spectral
from ifmatch.data import corrupt, humans, io
from ifmatch.viz import plots, render
from ifmatch import train as T

print(ifmatch.mode.banner())
QUICK = ifmatch.mode.is_quick()
print("torch threads:", configure_threads())  # 1 unless IFMATCH_THREADS says otherwise: docs/threads.md

# %% [markdown]
# ## 1. A trained model and unseen shapes
#
# The sizes of this notebook, in one place. Outputs go to `out/notebooks/05_inference` (ignored by git).

# %%
SEED = 0
N_TEST = 2
OUT = Path("../out/notebooks/05_inference")
OUT.mkdir(parents=True, exist_ok=True)


def show(image, title=None, width=7, path=None):
    """`ifmatch.viz.plots.show_image` with this notebook's default width."""
    plots.show_image(image, title, width, path)

# %% [markdown]
# **Which model.** In quick mode we train a tiny `quick`-preset model right here. In full mode we use the
# shipped checkpoint (`checkpoint.default_checkpoint()`); if it is absent (a fresh checkout before the model is
# released) we train a `cpu`-preset model instead, on fewer bodies and for at most 15 minutes, and say so.
# The test bodies are always the **test split** of the model's data seed: bodies the model never saw.

# %%
def train_here(preset, n_train, overrides):
    cfg = config.apply_overrides(config.get_preset(preset), overrides)
    data_dir = OUT / "humans_train"
    humans.make_humans(data_dir, n_train, N_TEST, seed=cfg.data.seed, topology=cfg.data.topology, progress=False)
    run = OUT / f"run_{preset}"
    shutil.rmtree(run, ignore_errors=True)
    s = T.train(cfg, T.load_training_set(data_dir, cfg, progress=False), run, progress=False)
    print(f"trained a {preset}-preset model here: {n_train} bodies, {s['steps']} steps, {s['seconds']:.0f} s")
    return run / "last.pt", data_dir


TEST_DIR = None  # a humans folder whose test split we use; None = generate one for the model's seed
if QUICK:
    CKPT, TEST_DIR = train_here("quick", 12, ["train.max_steps=300", "train.checkpoint_every=1000"])
    LABEL = "quick model trained in this notebook (tiny, undertrained)"
else:
    try:
        CKPT, LABEL = checkpoint.default_checkpoint(), "shipped model"
    except errors.InputError as exc:
        print(f"NOTE: {exc}\nNOTE: training a cpu-preset model here instead (numbers are not the shipped model's).")
        CKPT, TEST_DIR = train_here("cpu", 48, ["train.max_minutes=15"])
        LABEL = "cpu-preset model trained in this notebook (48 bodies, 15 min)"
print(f"checkpoint: {CKPT} ({LABEL})")

# %% [markdown]
# `Matcher` loads the checkpoint (model, config and the preprocessed template stored inside it) and wraps a
# `Fitter`; with a `cache_dir`, each shape is fitted once and reused by every pair it appears in. The
# checkpoint's `infer` section drives the fits; we print it.
#
# The test bodies come from the test split of the model's data seed (`make_humans` draws train and test
# bodies from separate random streams, so the test split of a seed never overlaps its train split). For the
# shipped model we regenerate that test split with one dummy training body: the test stream does not
# depend on the number of training bodies, only the file names do.

# %%
shutil.rmtree(OUT / "fit_cache", ignore_errors=True)
# these bodies are in the canonical frame (Y up, facing +Z): no orientation search (`ifmatch match` decides the
# up axis and facing by default; see docs/results/orientation/ for how reliably)
matcher = match.Matcher(CKPT, overrides=["infer.orient=canonical"], cache_dir=OUT / "fit_cache")
cfg = matcher.cfg
state = checkpoint.read_checkpoint(CKPT)
template = checkpoint.template_of(state)  # the preprocessed template stored with the model (normalised frame)
tfaces = np.asarray(template["faces"])
if TEST_DIR is None:
    TEST_DIR = OUT / "humans_test"
    humans.make_humans(TEST_DIR, 1, N_TEST, seed=cfg.data.seed, topology=cfg.data.topology, progress=False)
test_names = json.loads((TEST_DIR / "split.json").read_text())["test"][:2]
A, B = (io.load_mesh(TEST_DIR / "meshes" / f"{n}.ply") for n in test_names)
print(f"test bodies {A.name}, {B.name}: {A.n_vertices} vertices ({cfg.data.topology})")
print(cfg.infer)
if TEST_DIR.name == "humans_train":
    assert not set(test_names) & set(state["train_names"]), "test bodies were not trained on"

# %% [markdown]
# ## 2. Fitting an unseen mesh
#
# `Fitter.fit` normalises the input like the training shapes, picks a starting latent by **retrieval** (the
# training latent whose deformed template is closest to the input in Chamfer distance; the calibration runs of
# `docs/calibration.md` showed that starting from the mean code can end in far worse local minima), then runs
#
# * **stage 1 (Eq. 9)**: only the latent moves, under the SDF terms on samples of the input (for a mesh:
#   surface points with normals and volume points with exact signed distances) plus $\mathcal{L}_\mathrm{SDR}$;
# * **stage 2 (Eq. 10)**: bidirectional Chamfer between the deformed template and the input points (nearest
#   neighbours from k-d trees, distances differentiable).
#
# Both stages stop early when the loss stalls (`patience`), and return the best latent seen.

# %%
fit_A = matcher.fit(A)
fit_B = matcher.fit(B)
for name, f in (("A", fit_A), ("B", fit_B)):
    print(name, {k: round(v, 2) for k, v in f.timings.items()}, "steps:", {k: len(v) for k, v in f.history.items()})


def plot_histories(fits, path):
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
    for label, f in fits.items():
        for ax, stage in zip(axes, ("stage1", "stage2")):
            ax.plot(f.history[stage], label=label)
    axes[0].set(title="stage 1: MAP (weighted SDF terms + SDR)", xlabel="step", ylabel="loss")
    axes[1].set(title="stage 2: Chamfer (Eq. 10)", xlabel="step", ylabel="Chamfer, unit sphere", yscale="log")
    for ax in axes:
        ax.legend(); ax.grid(alpha=0.3)
    fig.tight_layout(); fig.savefig(path, dpi=80)
    plt.show()


plot_histories({"mesh A": fit_A, "mesh B": fit_B}, OUT / "histories_meshes.png")

# %% [markdown]
# The fit's result holds the latent and, above all, `template_deformed`: the template's points moved by the
# fitted field and mapped back to the input's own frame (normalisation undone). Both stages must have
# improved on their first step.

# %%
for f in (fit_A, fit_B):
    h1, h2 = f.history["stage1"], f.history["stage2"]
    assert min(h1) < h1[0] and min(h2) < h2[0], "both stages improved on their start"
    assert f.template_deformed.shape == (len(matcher.fitter.dense), 3) and np.isfinite(f.template_deformed).all()
print("Chamfer, first -> best step:", [(round(f.history['stage2'][0], 4), round(min(f.history['stage2']), 4)) for f in (fit_A, fit_B)])

# %% [markdown]
# ### Beyond the paper: the field refinement (`--refine`)
#
# Both stages move the latent only, so the fitted field is always one the hypernetwork predicts for some code.
# On poses and bodies training never sampled, that is what limits the fit. `infer.refine_steps=N` (the
# `--refine` flag of `ifmatch match` / `ifmatch evaluate`; off by default, as in the paper) adds a last step:
# the DeFieldNet weights $\omega = \Gamma_{HD}(\alpha_\mathrm{opt})$ become free and take $N$ Adam steps on the
# same Chamfer (Eq. 10), plus a penalty on how far the field moves from the latent's own
# (`losses.field_change_penalty`: Jacobian and displacement differences; `docs/method_notes.md`). On the
# open-world benchmark's held-out bodies it lowers the shipped model's mean error by 0.8-1.8 (README). Here:
# the same mesh A refitted with it; the latent is the same, only the template it deforms moves.

# %%
refiner = match.Matcher(CKPT, overrides=["infer.orient=canonical", *config.REFINE_OVERRIDES],
                        cache_dir=OUT / "fit_cache")
fit_Ar = refiner.fit(A)
print("the latent fit's final Chamfer -> after the refinement:", round(fit_Ar.quality["latent_score"], 5), "->",
      round(fit_Ar.quality["refined_score"], 5), f"({fit_Ar.timings['refine']:.1f} s)")
assert np.allclose(fit_Ar.latent.numpy(), fit_A.latent.numpy()), "the refinement leaves the latent as it was"
assert fit_Ar.quality["refined_score"] < fit_Ar.quality["latent_score"], "the refined field fits the input closer"

# %% [markdown]
# ## 3. Fitting a virtual depth scan
#
# A single depth camera sees one side of the body: `corrupt.make_variant("depth_scan", ...)` casts one ray
# per pixel of a Kinect-like camera in front of the body, keeps first hits only (self-occlusion), and adds
# depth noise and quantisation. The result is a point cloud with no faces and no back. Its `gt` gives, for
# each point, the vertex of the clean mesh it was seen on.
#
# A point cloud has no signed distance, so stage 1 uses what a cloud offers: SDF = 0 on its points, and the
# eikonal and off-surface terms on random points (no normals, no SDR). Stage 2 is the same Chamfer, which is
# the stage that matters most here.

# %%
scan = corrupt.make_variant("depth_scan", B.vertices, B.faces, SEED, shape=B.name)
S = io.Shape(scan.points, name="scan_of_B")
fit_S = matcher.fit(S)
print(f"depth scan of {B.name}: {len(scan.points)} points, sees {len(np.unique(scan.gt))} of {B.n_vertices} vertices;"
      f" fit {sum(fit_S.timings.values()):.1f} s")
plot_histories({"depth scan of B": fit_S}, OUT / "histories_scan.png")
assert min(fit_S.history["stage2"]) < fit_S.history["stage2"][0]

# %% [markdown]
# The scan (coloured by its ground truth: the coordinate colour of the vertex each point was seen on) next
# to the template deformed onto it. The deformed template is a *whole* body: the field completes the unseen
# back from what the latent space knows about bodies.

# %%
gt_col = render.gt_colours(scan.gt, B.vertices)
# the fitted points are the template's vertices unless the config asks for a denser (subdivided) template
fit_faces = tfaces if len(fit_S.template_deformed) == len(template["vertices"]) else None
img_scan = render.render_shape(scan.points, gt_col, camera=(25, 5), frame=B.vertices)
img_fit = render.render_shape((fit_S.template_deformed, fit_faces), "lightsteelblue", camera=(25, 5), frame=B.vertices)
img_true = render.render_shape(B, render.coordinate_colours(B.vertices), camera=(25, 5), frame=B.vertices)
show(np.concatenate([img_true, img_scan, img_fit], axis=1), f"body B, its depth scan, template fitted to the scan ({LABEL})",
     path=OUT / "scan_fit.png")

# %% [markdown]
# ## 4. One fit, step by step
#
# `Fitter.fit` runs public steps that we can also call one at a time, here on the scan: `prepare`
# (normalise, seed the random streams), `retrieve_starts` (the closest training latents by Chamfer),
# `stage1` (MAP, Eq. 9), `stage2` (Chamfer, Eq. 10) and, for any latent, the deformed template in the
# input's frame (`template_in_input_frame`: what the map is computed from). One start, early stopping off,
# and a callback that keeps the latent after 0, k, 2k, 4k and 8k refinement steps. The `Fitter` works on the
# template's own vertices (no denser map points), so each result can be drawn with the template's triangles.

# %%
model, _, _ = checkpoint.load_model(CKPT)
K = 10 if QUICK else 50
cfg_steps = config.apply_overrides(cfg, [f"infer.stage2_steps={8 * K + 1}", "infer.patience=0", "infer.n_restarts=1"])
fitter = infer.Fitter(model, cfg_steps, template)
inp = fitter.prepare(S, seed=SEED)
start = fitter.retrieve_starts(inp)[0]
z1, h1 = fitter.stage1(inp, start.latent, start.rotation)
snapshots = {0: z1}
z2, h2 = fitter.stage2(inp, z1, start.rotation,
                       on_step=lambda n, z, c: snapshots.update({n: z}) if n in (K, 2 * K, 4 * K, 8 * K) else None)
chamfer = {n: h2[n] for n in snapshots}  # h2[n]: the Chamfer of the latent after n updates
print(f"start: training latent {start.index} (retrieval Chamfer {start.chamfer:.4f}); stage 1: {len(h1)} steps")
print("Chamfer after n refinement steps:", {n: round(c, 4) for n, c in chamfer.items()})

# %% [markdown]
# The refinement lowers the Chamfer distance, and these steps *are* the fit: `Fitter.fit` with the same
# config and seed returns the same deformed template.

# %%
assert chamfer[8 * K] < chamfer[0], "the refinement lowered the Chamfer distance"
np.testing.assert_array_equal(fitter.fit(S, seed=SEED).template_deformed,
                              fitter.template_in_input_frame(inp, z2, start.rotation))

# %% [markdown]
# The scan (grey points) with the deformed template after each number of steps, all coloured by the
# template's own coordinates, so the same colour is the same template point in every panel. With the quick
# model the change is small and the arms never reach the scan's pose: twelve training bodies span too small
# a latent space (retrieval and stage 1 decide most of the fit).

# %%
tcol = render.coordinate_colours(np.asarray(template["vertices"]))
items = [(f"{n} steps, Chamfer {chamfer[n]:.4f}" if n else "0 steps (after stage 1)",
          fitter.template_in_input_frame(inp, z, start.rotation), tfaces, tcol) for n, z in snapshots.items()]
items.insert(0, ("depth scan", scan.points, None, "grey"))
fig = render.render_gallery(items, OUT / "chamfer_steps.png", ncols=6, camera=(25, 5), window_size=(200, 300), frame=B.vertices)
plt.show()

# %% [markdown]
# ## 5. Colour transfer: mesh→mesh and cloud→mesh
#
# The map of a source point $x$: its nearest point $j$ on the source's deformed template, the same template
# point $j$ on the target's deformed template, then the nearest target point
# (`match.map_through_templates`). Fits are per shape, so any pair of fitted shapes is matched in
# milliseconds. `Matcher.match(src, tgt)` fits both (here from the cache: A and B were fitted in section 2)
# and maps.
#
# `render.render_pair_colour_transfer` colours the target (right) by its coordinates and the source (left)
# through the map: a good map gives the same colour to the same body part.

# %%
res_AB, t_AB = matcher.match(A, B)
p2p_AB = res_AB.p2p_src_to_tgt
show(render.render_pair_colour_transfer(A.vertices, A.faces, B.vertices, B.faces, p2p_AB),
     f"mesh A -> mesh B ({LABEL})", path=OUT / "transfer_mesh_mesh.png")

# %% [markdown]
# The depth scan of B as the source and mesh A as the target: every scan point receives the colour of the A
# vertex it is mapped to. We reuse the two fits (`match.match_fits`), nothing is refitted.

# %%
res_SA = match.match_fits(S, A, fit_S, fit_A, outlier_threshold=cfg.infer.outlier_threshold)
p2p_SA = res_SA.p2p_src_to_tgt
show(render.render_pair_colour_transfer(scan.points, None, A.vertices, A.faces, p2p_SA, camera=(25, 5)),
     f"depth scan of B -> mesh A ({LABEL})", path=OUT / "transfer_cloud_mesh.png")
assert p2p_AB.shape == (A.n_vertices,) and p2p_SA.shape == (len(scan.points),)
assert p2p_AB.min() >= 0 and p2p_AB.max() < B.n_vertices and p2p_SA.max() < A.n_vertices

# %% [markdown]
# ## 6. Texture transfer through the template
#
# The deformed templates give more than a pairwise map: every input point gets a **template coordinate**
# (its nearest deformed-template point), so anything painted on the template can be painted on every
# fitted shape. Here the template is painted with a checkerboard in height and angle around the vertical
# axis, a function of the template coordinates alone; each shape shows the texture through its own fit.
# Where the pattern bends with the limbs in the same way on the three shapes, the fits agree.

# %%
tpl_pts = matcher.fitter.dense.numpy()  # the template points the fits deform (normalised template frame)


def checker(p, n_rows=10, n_sectors=8):
    angle = np.arctan2(p[:, 0], p[:, 2])
    cell = np.floor((p[:, 1] + 1) * n_rows / 2) + np.floor((angle + np.pi) * n_sectors / (2 * np.pi))
    return np.where(cell % 2 == 0, 0.15, 0.9)[:, None] * np.array([1.0, 0.55, 0.2]) + 0.05


def texture_on(points, fit):
    _, j = cKDTree(fit.template_deformed).query(points)  # input point -> template point
    return checker(tpl_pts[j])

# %%
tex = [("template", tpl_pts, fit_faces, checker(tpl_pts)),
       ("mesh A", A.vertices, A.faces, texture_on(A.vertices, fit_A)),
       ("mesh B", B.vertices, B.faces, texture_on(B.vertices, fit_B)),
       ("depth scan of B", scan.points, None, texture_on(scan.points, fit_S))]
fig = render.render_gallery(tex, OUT / "texture_transfer.png", ncols=4, camera=(25, 5), window_size=(240, 360))
plt.show()
assert all(len(np.unique(c.round(6), axis=0)) == 2 for _, _, _, c in tex), "two-colour texture on every shape"

# %% [markdown]
# ## 7. Geodesic error versus the Euclidean baseline
#
# All test bodies share the template's topology, so the true map A→B is the identity on vertex indices, and
# for the scan the true target vertex is `scan.gt` (a vertex of B, hence the same index on A). The error of
# a predicted point is the geodesic distance on the target to the true point, divided by
# $\sqrt{\mathrm{area}}$ (Princeton protocol; tables report the mean ×100). The baseline is the Euclidean
# nearest neighbour after normalising both shapes (`baselines.euclidean_nn`): what you get with no method.

# %%
G_B = geodesics.GeodesicDistances(B.vertices, B.faces)
G_A = geodesics.GeodesicDistances(A.vertices, A.faces)
gt_AB = np.arange(A.n_vertices)
err = {
    "A->B ifmatch": metrics.geodesic_error(p2p_AB, gt_AB, G_B),
    "A->B Euclidean NN": metrics.geodesic_error(baselines.euclidean_nn(A, B), gt_AB, G_B),
    "scan->A ifmatch": metrics.geodesic_error(p2p_SA, scan.gt, G_A),
    "scan->A Euclidean NN": metrics.geodesic_error(baselines.euclidean_nn(S, A), scan.gt, G_A),
}
for k, e in err.items():
    print(f"{k:22s} mean error x100 = {e.mean_x100:6.2f}   ({len(e.errors)} points)")

# %% [markdown]
# A sanity check of the metric itself: the true map scores zero. In full mode the shipped model must beat the
# Euclidean baseline on the mesh pair (a much simpler CPU prototype reached 2.2 against 14.9 on held-out anny
# bodies, `docs/calibration.md`); the quick model is not expected to.

# %%
assert metrics.geodesic_error(gt_AB, gt_AB, G_B).mean_x100 == 0.0
assert all(np.isfinite(e.errors).all() and (e.errors >= 0).all() for e in err.values())
if not QUICK:
    assert err["A->B ifmatch"].mean_x100 < err["A->B Euclidean NN"].mean_x100

# %%
curves = {k: (100 * t, f) for k, (t, f) in ((k, metrics.accuracy_curve(e)) for k, e in err.items())}
fig, ax = plots.plot_accuracy_curves(curves, title=f"accuracy curves ({LABEL})")
fig.savefig(OUT / "accuracy.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# ### Beyond the paper: the map refined by ZoomOut (`--zoomout`)
#
# The map above is the nearest-neighbour map through the two deformed templates: where a fitted template is
# right at large scale but slides a little along the surface, the map slides with it. `infer.map_refine=zoomout`
# (`--zoomout` of `ifmatch match` / `ifmatch evaluate`; off by default, as in the paper) refines a mesh-to-mesh
# map intrinsically: the map becomes a small functional map between the two meshes' first Laplace-Beltrami
# eigenfunctions (20 of them) and is upsampled one eigenfunction at a time to 120 (ZoomOut;
# `spectral.zoomout_map`, `docs/method_notes.md`). It keeps the map's large-scale choices and cannot mend a map
# that is wrong at large scale; point clouds keep the template map. On the open-world benchmark's held-out
# bodies it is the largest single gain we measured (README). Quick mode uses fewer eigenfunctions and samples
# (the quick model's map is too coarse for the refinement to say much).

# %%
ZO_K, ZO_SAMPLES = ((10, 40), 1000) if QUICK else ((20, 120), 3000)
p2p_AB_zo = spectral.zoomout_map(A, B, p2p_AB, k_init=ZO_K[0], k_final=ZO_K[1], samples=ZO_SAMPLES)
err["A->B ifmatch + ZoomOut"] = metrics.geodesic_error(p2p_AB_zo, gt_AB, G_B)
for k in ("A->B ifmatch", "A->B ifmatch + ZoomOut"):
    print(f"{k:24s} mean error x100 = {err[k].mean_x100:6.2f}")
assert p2p_AB_zo.shape == p2p_AB.shape and p2p_AB_zo.min() >= 0 and p2p_AB_zo.max() < B.n_vertices
show(render.render_pair_colour_transfer(A.vertices, A.faces, B.vertices, B.faces, p2p_AB_zo),
     f"mesh A -> mesh B, refined by ZoomOut ({LABEL})", path=OUT / "transfer_mesh_mesh_zoomout.png")

# %% [markdown]
# ## 8. The outlier flag on a cluttered cloud
#
# Real scans contain points that belong to no body (the floor, furniture, sensor noise).
# `corrupt.make_variant("clutter", ...)` replaces a fraction of the points by points uniform in the padded
# bounding box; their ground truth is `-1`. The matcher flags a source point as an **outlier** when it lies
# farther than `infer.outlier_threshold` (unit-sphere units) from its fitted template: the fitted body does
# not explain it. (The paper's baselines have no such flag; it is an addition of this implementation.)

# %%
N_CL, FRAC = (3000, 0.2) if QUICK else (5000, 0.1)
cl = corrupt.make_variant("clutter", B.vertices, B.faces, SEED, shape=B.name, n_points=N_CL, fraction=FRAC)
C = io.Shape(cl.points, name="cluttered_B")
res_CA, _ = matcher.match(C, A)  # fits C, reuses the cached fit of A
flag, junk = res_CA.outlier, cl.gt == -1
tp, fp, fn = int((flag & junk).sum()), int((flag & ~junk).sum()), int((~flag & junk).sum())
precision, recall = tp / max(tp + fp, 1), tp / max(tp + fn, 1)
print(f"{junk.sum()} clutter points of {len(junk)}; flagged {flag.sum()}: precision {precision:.2f}, recall {recall:.2f}"
      f" at threshold {cfg.infer.outlier_threshold}")

# %% [markdown]
# Flagged points in red, the others by the colour they receive through the map to A (black would be an
# unmatched point; here every point is matched and the flag is separate: `MatchResult.with_outliers_marked()`
# gives the map with `-1` at flagged points).

# %%
col = render.transfer_colours(res_CA.p2p_src_to_tgt, render.coordinate_colours(A.vertices))
col[flag] = [0.9, 0.05, 0.05]
img_gt = render.render_shape(cl.points, np.where(junk[:, None], [0.9, 0.05, 0.05], [0.75, 0.75, 0.8]), camera=(25, 5))
img_flag = render.render_shape(cl.points, col, camera=(25, 5))
show(np.concatenate([img_gt, img_flag], axis=1), "true clutter (red) | flagged by the matcher (red)", path=OUT / "outliers.png")

# %% [markdown]
# The flag is a threshold on `MatchResult.distance`, so its quality is best read over all thresholds: the
# histogram of distances for clutter and body points, and the precision/recall pair as the threshold moves.
# The flag can only work when the threshold is above the model's own fitting error on body points: a poorly
# fitted body (the quick model) puts many body points beyond the default 0.04 and precision drops.

# %%
d = res_CA.distance
ths = np.linspace(0.01, 0.3, 30)
pr = np.array([[((d > t) & junk).sum() / max((d > t).sum(), 1), ((d > t) & junk).sum() / junk.sum()] for t in ths])
fig, axes = plt.subplots(1, 2, figsize=(11, 3.5))
bins = np.linspace(0, max(d.max(), 0.3), 60)
axes[0].hist(d[~junk], bins, alpha=0.6, label="body points"); axes[0].hist(d[junk], bins, alpha=0.6, label="clutter")
axes[0].axvline(cfg.infer.outlier_threshold, color="k", ls="--", label="threshold")
axes[0].set(xlabel="distance to the fitted template (unit sphere)", ylabel="points"); axes[0].legend()
axes[1].plot(ths, pr[:, 0], label="precision"); axes[1].plot(ths, pr[:, 1], label="recall")
axes[1].axvline(cfg.infer.outlier_threshold, color="k", ls="--"); axes[1].set(xlabel="threshold"); axes[1].legend()
fig.tight_layout(); fig.savefig(OUT / "outlier_pr.png", dpi=80); plt.show()

# %% [markdown]
# The checks: the flag is exactly `distance > threshold`; our precision and recall agree with the counts;
# and the flag is informative: a clutter point is flagged more often than a body point (in full mode, the
# flag must also find most of the clutter).

# %%
assert np.array_equal(flag, d > cfg.infer.outlier_threshold)
assert np.isclose(precision, (flag & junk).sum() / flag.sum()) and np.isclose(recall, flag[junk].mean())
assert flag[junk].mean() > flag[~junk].mean(), "clutter is flagged more often than body points"
if not QUICK:
    assert recall > 0.5

# %% [markdown]
# ## 9. Summary
#
# * `Fitter.fit` finds a latent for an unseen mesh or cloud: retrieval of the closest training code, stage 1
#   (MAP under the SDF terms, plus SDR for meshes; Eq. 9), stage 2 (Chamfer; Eq. 10), each with early
#   stopping; the result is the template deformed into the input's frame.
# * A depth scan sees half a body; the fit still returns a whole deformed template, completed by the
#   latent space.
# * Shapes are matched through their deformed templates: one fit per shape, then any pair in milliseconds
#   (mesh→mesh, cloud→mesh alike). The same template coordinates transfer a texture to every fitted shape.
# * The geodesic error (Princeton protocol) compares maps; the Euclidean nearest neighbour is the floor.
# * The distance of each point to its fitted template gives a per-point outlier flag; its precision and
#   recall depend on how well the model fits bodies, and therefore on the model.
#
# In quick mode all of this ran on a model trained for seconds on 12 bodies: the machinery is real, the
# accuracy is not. Run the notebook with `IFMATCH_MODE=full` for the shipped model.
#
# ## Exercises
# 1. Fit with `infer.init=mean` (`Matcher(CKPT, overrides=[...])`). How much worse is the Chamfer distance,
#    and the map?
# 2. Set `infer.chamfer_trim=0.2` for the cluttered cloud: the Chamfer term then ignores the 20% worst
#    input points. Does the body fit, and the outlier flag, improve?
# 3. Turn the body: rotate `A.vertices` by 90° about +Y before fitting. What happens to the map, and what
#    does `infer.rotation_search=true` change?
# 4. Make depth scans from the side (`azimuth_deg=90`) and from behind. Which body parts suffer most?
#
# ## Next
# Notebook 06 runs the benchmark variants (remeshed, noisy, cluttered, partial, depth scans) over many pairs
# and compares with the baselines.
