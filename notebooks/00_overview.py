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
# # 00 · Overview: implicit field supervision for non-rigid shape matching
#
# **Paper:** R. Sundararaman, G. Pai, M. Ovsjanikov, *Implicit Field Supervision for Robust Non-Rigid Shape
# Matching*, ECCV 2022, §3 (method, Eqs. 1–10) and §4 (experiments). `docs/method_notes.md` lists every
# equation by its number, where it lives in `ifmatch` and which notebook teaches it, what the paper leaves open,
# and how the authors' public code differs.
#
# This notebook is the map of the course. It shows, mostly with pictures, what problem the paper solves,
# what data we use instead of SURREAL/SMPL, how the pieces of the method fit together, and why the problem
# is hard even for two bodies that are perfectly aligned in space. Every later notebook zooms into one box
# of the pipeline drawn here.
#
# ## Learning goals
# After this notebook you can
# 1. state the problem (a point-to-point map between two non-rigid shapes) and the map-naming convention
#    `p2p_21` used everywhere in `ifmatch`;
# 2. explain the three ideas of the paper: a fixed **template volume**, a **latent auto-decoder** whose code
#    drives two **hypernetworks** (Hyper-S → SDFNet, Hyper-D → DeFieldNet), and the **Signed Distance
#    Regularisation** (SDR) of off-surface points;
# 3. describe inference (MAP latent fit, Chamfer refinement, map through two deformed templates);
# 4. generate anny bodies with dense ground truth, render them, and read a colour-transfer picture;
# 5. measure a map's quality with the Princeton geodesic error, and see that the naive Euclidean
#    nearest neighbour is far from the perfect map.
#
# ## Runtime
# * **quick** (the default: `IFMATCH_MODE` unset or `quick`; what the tests run): decimated anny topology
#   `notoes_collapse10pc` (1,229 vertices), 4 + 2 bodies; about 40 s on 2 CPU cores, almost all of it rendering.
# * **full** (opt-in: `IFMATCH_MODE=full`): the watertight 13,348-vertex `anny-noeyes-notongue` topology, 8 + 4
#   bodies; about 5 minutes on a CPU (the geodesic rows of the error evaluation dominate). No GPU needed:
#   nothing is trained.
#
# ## What is simplified
# * The training bodies come from the offline **anny** body model, not SURREAL/SMPL (same role: one shared
#   mesh topology, so vertex index = ground-truth correspondence).
# * No network is trained here; the method is explained with the ground-truth map, which is what a perfect
#   deformation field would produce. Training is notebook 04, inference notebook 05.
#
# ## Contents
# 1. The problem and the map convention
# 2. The data: anny bodies in the canonical frame
# 3. The method in one picture: template volume, auto-decoder, two hypernetworks, SDR
# 4. Inference and the map through deformed templates
# 5. Why the problem is hard: the perfect map versus Euclidean nearest neighbours
# 6. The benchmark variants
# 7. A map of the notebooks and of the modules

# %%
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")  # headless pyvista (EGL)

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import ifmatch
from ifmatch.threads import configure_threads
from ifmatch.eval import baselines, geodesics, metrics
from ifmatch import config, match, model
from ifmatch.data import humans, io, sampling
from ifmatch.viz import plots, render

print(ifmatch.mode.banner())
QUICK = ifmatch.mode.is_quick()
print("torch threads:", configure_threads())  # 1 unless IFMATCH_THREADS says otherwise: docs/threads.md

# %% [markdown]
# The sizes of this notebook, in one place. The output folder is ignored by git; rerunning reuses nothing
# (bodies are regenerated deterministically from the seed, which takes seconds).

# %%
SEED = 0
TOPOLOGY = "notoes_collapse10pc" if QUICK else humans.DEFAULT_TOPOLOGY
N_TRAIN, N_TEST = (4, 2) if QUICK else (8, 4)
N_VOLUME = 30_000 if QUICK else 100_000  # near-surface points drawn in the template volume
OUT = Path("../out/notebooks/00_overview")
OUT.mkdir(parents=True, exist_ok=True)
print(f"topology {TOPOLOGY}, {N_TRAIN} train + {N_TEST} test bodies, output in {OUT.resolve()}")


# %% [markdown]
# A small helper to show an image array (what every `ifmatch.viz.render` function returns) without axes.
# Showing renders through matplotlib keeps the notebook robust without a display: no pyvista widget, no
# jupyter backend.

# %%
def show(image, title=None, width=6, path=None):
    """`ifmatch.viz.plots.show_image` with this notebook's default width."""
    plots.show_image(image, title, width, path)


# %% [markdown]
# ## 1. The problem and the map convention
#
# Given two shapes $\mathcal{X}$ and $\mathcal{Y}$ (triangle meshes **or** point clouds) of the same kind of
# object in different poses, we want a point-to-point map $\Pi: \mathcal{X} \to \mathcal{Y}$: for every
# point of one shape, the point of the other that is "the same place on the body" (left elbow to left
# elbow). The shapes deform non-rigidly — articulation, different body shapes — so no single rigid motion
# aligns them, and real inputs are noisy, cluttered, partial and sampled differently from the training
# data.
#
# In `ifmatch` a map is an integer array named by its direction, as in pyFM: `p2p_21[i]` is, **for point
# `i` of shape 2, an index into shape 1**. A function that maps a source onto a target returns
# `p2p_src_to_tgt` of length `n_source`, with values in `[0, n_target)`, and `-1` where it refuses to
# answer (a point flagged as an outlier).
#
# ## 2. The data: anny bodies in the canonical frame
#
# The paper trains on SURREAL (SMPL bodies); those files are not freely redistributable. We use **anny**,
# an offline parametric body model that ships its assets: every anny body of one topology has the same
# vertices in the same order, so **the ground-truth map between two bodies is the identity on vertex
# indices**. `ifmatch.data.humans.make_humans` samples adult body shapes from anny's WHO-calibrated prior and poses
# from `ifmatch.data.poses` (activity templates such as walking, sitting, arms up, plus 10% strongly bent
# bodies), rejects grossly self-intersecting draws, and writes the layout described in `DEVELOPING.md`:
# `template.ply` (the mean body in the rest A-pose), `meshes/tr_reg_XXX.ply`, `keypoints.npz`, `split.json`
# and `params.json`.

# %%
info = humans.make_humans(OUT / "humans", N_TRAIN, N_TEST, seed=SEED, topology=TOPOLOGY, progress=False)
names = info["train"] + info["test"]
bodies = {n: io.load_mesh(OUT / "humans" / "meshes" / f"{n}.ply") for n in names}
template = io.load_mesh(OUT / "humans" / "template.ply")
keypoints = dict(np.load(OUT / "humans" / "keypoints.npz"))
print(f"{len(names)} bodies in {info['seconds']:.1f} s; rejected (self-intersecting): {info['rejected']}")
print(f"template: {template.n_vertices} vertices, {len(template.faces)} faces, flags {template.flags}")

# %% [markdown]
# All files are written in the **canonical frame** of FAUST/SMPL: metres, **Y up, the subject faces +Z,
# +X is the subject's left**, pelvis at the origin. (anny itself is Z up and faces −Y; `io.anny_to_canonical`
# rotates `(x, y, z) → (x, z, −y)`.) The paper aligns all shapes along Y, so this frame matters: the method
# is not rotation invariant. The cell below checks the frame on the data, and that all bodies share the
# template's topology.

# %%
V_t = template.vertices
extent = V_t.max(axis=0) - V_t.min(axis=0)
nose, lhip, rhip = (humans.KEYPOINT_LABELS.index(k) for k in ("nose", "left_hip", "right_hip"))
kp0 = keypoints[names[0]]
print("template extent (m):", np.round(extent, 2))
assert extent[1] > 1.4 and extent[1] == extent.max(), "Y is up: the body is tallest along Y"
assert kp0[nose, 2] > kp0[[lhip, rhip], 2].mean(), "the nose is in front (+Z) of the hips"
assert kp0[lhip, 0] > kp0[rhip, 0], "+X is the subject's left"
assert all(np.array_equal(b.faces, template.faces) for b in bodies.values()), "one shared topology"

# %% [markdown]
# Here are the template and the bodies. Each is coloured by its **own** normalised coordinates
# (`render.coordinate_colours`: x, y, z → red, green, blue), so colours say "where in space", not yet
# "which body part": compare the raised arms of different bodies.

# %%
items = [("template (rest pose)", V_t, template.faces, render.coordinate_colours(V_t))]
items += [(f"{n} ({'train' if n in info['train'] else 'test'})", b.vertices, b.faces,
           render.coordinate_colours(b.vertices)) for n, b in bodies.items()]
fig = render.render_gallery(items, OUT / "bodies.png", ncols=4 if QUICK else 5, window_size=(240, 360))
plt.show()

# %% [markdown]
# ## 3. The method in one picture
#
# **Template volume.** The method fixes one template $\mathcal{T}$ (here the mean anny body in rest pose)
# and works with **volumes**, not surfaces: $[\mathcal{T}] = \{t : \sigma_t < \zeta\}$ is a cloud of points
# around the template's surface with known signed distance $\sigma_t$ (negative inside). The same is done for
# each target shape $\mathcal{S}$. Notebook 01 builds these samples; here we draw near-surface points of the
# normalised template (surface samples displaced by Gaussian noise), keep the band $|\sigma| < 0.1$, and
# show them in 3D and in a thin slab through the body, coloured by signed distance (blue inside, red outside).

# %%
V_tn, _ = io.normalise(V_t)
P_vol, sdf_vol = sampling.sample_volume(V_tn, template.faces, N_VOLUME, SEED, near_fraction=1.0)
band = np.abs(sdf_vol) < 0.1  # the band the SDR clamp eta = 0.1 acts on
slab = band & (np.abs(P_vol[:, 2]) < 0.03)  # a thin slab through the body, seen from the front
fig, axes = plt.subplots(1, 3, figsize=(12, 5))
axes[0].imshow(render.render_shape((V_tn, template.faces), window_size=(300, 450)))
axes[1].imshow(render.render_shape(P_vol[band][::4], "grey", window_size=(300, 450), frame=V_tn))
sc = axes[2].scatter(P_vol[slab, 0], P_vol[slab, 1], c=sdf_vol[slab], cmap="coolwarm", s=2, vmin=-0.1, vmax=0.1)
for ax, t in zip(axes, ("template surface", "template volume [T] (1/4 of the points)", "slab |z| < 0.03")):
    ax.set_title(t)
    ax.axis("off")
axes[2].set_aspect("equal")
fig.colorbar(sc, ax=axes[2], shrink=0.7, label="signed distance (normalised units)")
fig.savefig(OUT / "template_volume.png", dpi=80)
plt.show()

# %% [markdown]
# **Latent auto-decoder.** Every training shape $\mathcal{S}$ owns a latent code $\alpha_\mathcal{S}$
# (512 numbers in the paper), learned jointly with the networks as in DeepSDF: there is no encoder, a code
# is just a trainable vector, and at test time a new code is found by optimisation.
#
# **Two hypernetworks.** The code is fed to two separate hypernetworks that *output the weights* of two
# small coordinate networks:
#
# * **Hyper-S** → **SDFNet** $f_\theta$, $\theta = \Gamma_{HS}(\alpha_\mathcal{S})$: a SIREN that predicts
#   the signed distance of the shape at any point $x$ (Eq. 7: data term, eikonal term, normal alignment,
#   off-surface penalty). It is there to make the latent space *geometrically meaningful*; the ablation
#   without it loses the most accuracy after $\mathcal{L}_{surf}$.
# * **Hyper-D** → **DeFieldNet** $D_\omega$, $\omega = \Gamma_{HD}(\alpha_\mathcal{S})$: a ReLU MLP giving a
#   displacement $D_\omega(t)$ for every template point $t$, so $\hat x = t + D_\omega(t)$ lands on the
#   shape. It is supervised on the surface by the known correspondence ($\mathcal{L}_{surf}$, Eq. 1), kept
#   smooth ($\mathcal{L}_{smooth}$, Eq. 5) and volume preserving ($\mathcal{L}_{vol}$, Eq. 6).
#
# **Signed Distance Regularisation (SDR, Eqs. 2–4).** Off the surface nothing says where a template point
# should go. SDR asks a deformed point to keep its signed distance, $\sigma_t \approx \hat\sigma_{\hat x}$,
# where $\hat\sigma_{\hat x}$ is interpolated from the target's own SDF samples around $\hat x$ by a
# shifted-multiquadric radial basis function, and both sides are clamped to $\pm\eta$ so only the band near
# the surface counts. The training energy is Eq. 8:
# $\mathcal{E} = \Lambda_1\mathcal{L}_{SDF} + \Lambda_2\mathcal{L}_{surf} + \Lambda_3\mathcal{L}_{SDR}
# + \Lambda_4\mathcal{L}_{smooth} + \Lambda_5\mathcal{L}_{vol}$ with $(1, 500, 50, 5, 20)$.
#
# The sizes of the two configurations this project uses most: the tiny `quick` preset of the tests, and
# the paper-scale one (which is why the paper trains 12 h on an A100; the hypernetwork heads hold almost
# all parameters).

# %%
for preset, n in (("quick", None), ("paper", 1000)):
    print(model.describe(config.get_preset(preset), n), "\n")

# %% [markdown]
# ## 4. Inference and the map through deformed templates
#
# For an unseen shape the networks are frozen and only its latent code is optimised, in two stages:
#
# 1. **MAP fit** (Eq. 9): minimise $\Lambda_1\mathcal{L}_{SDF} + \Lambda_3\mathcal{L}_{SDR}$ over
#    $\alpha$ (for a point cloud every input point gets SDF 0 and no normal);
# 2. **Chamfer refinement** (Eq. 10): adjust $\alpha$ so that the deformed template surface and the input
#    points are close in both directions.
#
# Then the template deformed onto $\mathcal{X}$ and the template deformed onto $\mathcal{Y}$ share the
# template's indexing. **The map:** for each point of $\mathcal{X}$, find its nearest point on
# $\mathcal{X}$'s deformed template, take the same template point on $\mathcal{Y}$'s deformed template, and
# return its nearest point of $\mathcal{Y}$. That last step is `match.map_through_templates`. Below we feed
# it *perfect* deformations — the template deformed onto a body is the body itself, since all share the
# topology — to see that the composition then recovers the ground truth exactly. We use the two bodies whose
# normalised vertices are farthest apart on average (the most different poses), here and in section 5.

# %%
normed = {n: io.normalise(b.vertices)[0] for n, b in bodies.items()}
pose_gap = {(a, b): np.linalg.norm(normed[a] - normed[b], axis=1).mean() for a in names for b in names if a < b}
src_name, tgt_name = max(pose_gap, key=pose_gap.get)  # the two bodies whose poses differ most
src, tgt = bodies[src_name], bodies[tgt_name]
res = match.map_through_templates(src.vertices, src.vertices, tgt.vertices, tgt.vertices)
assert np.array_equal(res.p2p_src_to_tgt, np.arange(src.n_vertices)), "perfect templates -> identity map"
print(f"{src_name} -> {tgt_name}: perfect deformed templates give the identity map; "
      f"{res.outlier.sum()} points flagged as outliers")

# %% [markdown]
# ## 5. Why the problem is hard: the perfect map versus Euclidean nearest neighbours
#
# A **colour-transfer** picture shows a map: the target (right) is coloured by its coordinates, and every
# source point (left) takes the colour of the target point it is mapped to. A perfect map paints the
# source with the same body-part colours as the target, whatever the two poses. Here is the ground-truth map
# (vertex `i` ↦ vertex `i`).

# %%
p2p_gt = np.arange(src.n_vertices)
img_gt = render.render_pair_colour_transfer(src.vertices, src.faces, tgt.vertices, tgt.faces, p2p_gt,
                                            OUT / "map_gt.png", window_size=(300, 450))
show(img_gt, f"ground-truth map {src_name} (left) -> {tgt_name} (right)")

# %% [markdown]
# The simplest thing one can do without any method is `baselines.euclidean_nn`: normalise both shapes
# into the unit sphere and send every source vertex to the nearest target vertex in space. The bodies are
# upright and face the same way, so it works on the torso, but wherever the poses differ (arms, legs, a
# bent back) it maps points to whatever body part happens to be close: colours from one arm bleed onto the
# other limb or onto the torso.

# %%
p2p_nn = baselines.euclidean_nn(src, tgt)
img_nn = render.render_pair_colour_transfer(src.vertices, src.faces, tgt.vertices, tgt.faces, p2p_nn,
                                            OUT / "map_nn.png", window_size=(300, 450))
show(img_nn, f"Euclidean nearest neighbour {src_name} (left) -> {tgt_name} (right)")

# %% [markdown]
# **The Princeton geodesic error** (supplementary Eq. 11) makes this a number: for each source point, the
# geodesic distance *on the target surface* between the predicted and the true image, divided by
# $\sqrt{\mathrm{area}(\mathcal{Y})}$. Tables report the mean × 100 (the paper's "cm"; FAUST remeshed 2.6
# for the method). `geodesics.GeodesicDistances` computes distance rows on the target with the heat method
# (one row per ground-truth vertex, cached) and `metrics.geodesic_error` does the rest.

# %%
geo = geodesics.GeodesicDistances(tgt.vertices, tgt.faces)
err_gt = metrics.geodesic_error(p2p_gt, p2p_gt, geo)
err_nn = metrics.geodesic_error(p2p_nn, p2p_gt, geo)
print(f"mean geodesic error x100: ground truth {err_gt.mean_x100:.2f}, Euclidean NN {err_nn.mean_x100:.2f}")
print(f"Euclidean NN: {100 * (err_nn.errors > 0.1).mean():.0f}% of vertices off by more than 10 (x100 units)")
assert err_gt.mean_x100 == 0.0
assert err_nn.mean_x100 > 1.0, "nearest neighbours in space are not the right points"

# %% [markdown]
# Where does nearest-neighbour matching go wrong? Colour each source vertex by its error (dark = right,
# yellow = far off). The mistakes concentrate where the two poses differ, and they are large: a point sent
# to the wrong limb is half a body away along the surface, however close it is in space.

# %%
err_rgb = plt.get_cmap("inferno")(np.clip(err_nn.per_point() / 0.3, 0, 1))[:, :3]
items = [(f"{src_name}: NN error", src.vertices, src.faces, err_rgb),
         (f"{tgt_name}: target", tgt.vertices, tgt.faces, render.coordinate_colours(tgt.vertices))]
fig = render.render_gallery(items, OUT / "nn_error.png", ncols=2, window_size=(300, 450))
plt.show()

# %% [markdown]
# Over a spread of pairs of our small set, from similar to very different poses (the "pose gap" is the mean
# distance between corresponding normalised vertices), the Euclidean baseline is never close to zero, and
# it grows with the pose gap. The method has to close this gap *and* stay robust when the input is no
# longer a clean mesh.

# %%
pairs = sorted(pose_gap, key=pose_gap.get)[:: max(1, len(pose_gap) // 5)]  # similar ... different poses
rows = []
for a, b in pairs:
    g = geodesics.GeodesicDistances(bodies[b].vertices, bodies[b].faces)
    e = metrics.geodesic_error(baselines.euclidean_nn(bodies[a], bodies[b]), np.arange(len(bodies[a].vertices)), g)
    rows.append(e.mean_x100)
    print(f"{a} -> {b}: pose gap {pose_gap[a, b]:.3f}, Euclidean NN error x100 = {e.mean_x100:5.2f}")
assert min(rows) > 0.5

# %% [markdown]
# ## 6. The benchmark variants
#
# The paper's point is robustness: trained on clean watertight meshes, it is evaluated on remeshed meshes,
# point clouds of varying density, noise, clutter, outliers, missing parts (and real depth scans).
# `ifmatch.data.corrupt` makes each variant with ground truth: for every output point, the clean vertex it came
# from, or `-1` for clutter/outlier points (drawn black below). Colours are the clean body's coordinate
# colours carried through that ground truth, so a correct method would reproduce exactly these pictures.
# Notebook 01 looks at them one by one.

# %%
fig = render.gallery_of_variants(tgt.vertices, tgt.faces, OUT / "variants.png", seed=SEED, ncols=4,
                                 window_size=(200, 300))
plt.show()

# %% [markdown]
# ## 7. A map of the notebooks and of the modules
#
# | notebook | what it teaches |
# |---|---|
# | `00_overview` | this page: problem, data, method, map, metric, variants |
# | `01_sdf_preprocessing` | normalisation, surface/volume samples, signed distances, template pairs, cache, variants |
# | `02_siren_hypernetwork` | SIREN and the hypernetwork: one body's SDF (Eq. 7), then bodies from latent codes |
# | `03_sdr_intuition` | the SDR: RBF interpolation of an SDF (Eqs. 2–3) and the clamped L_SDR (Eq. 4) |
# | `04_training` | training: L_surf, L_smooth, L_vol (Eqs. 1, 5, 6), latents and the energy of Eq. 8 |
# | `05_inference` | fitting unseen shapes (Eqs. 9–10), the map, and the outlier flag |
# | `06_robustness` | the benchmark table, accuracy curves, noise and clutter sweeps |
# | `07_ablations` | which component does what, and paper versus public code |
#
# The library follows the data flow, one module per step (see `DEVELOPING.md`):
#
# | module | one line |
# |---|---|
# | `mode`, `paths`, `errors`, `config` | quick/full switch; cache folders; error types; frozen configs and presets |
# | `io` | load/save meshes, clouds and maps; validation; `normalise`; the canonical frame |
# | `poses`, `humans` | anny pose sampler; synthetic bodies with ground truth (`ifmatch data humans`) |
# | `datasets` | FAUST / SCAPE / SHREC'19 / SMAL-style loaders |
# | `corrupt` | the benchmark variants with ground truth (`ifmatch data variants`) |
# | `sdf` | the one signed-distance function (negative inside; exact or winding number) |
# | `sampling`, `cache` | surface, near-surface and uniform samples, template pairs; the on-disk cache |
# | `nets`, `model` | batched SIREN and hypernetwork heads; latents + Hyper-S/SDFNet + Hyper-D/DeFieldNet |
# | `losses`, `sdr` | the loss terms of Eqs. 1, 5–7; RBF interpolation and L_SDR (Eqs. 2–4) |
# | `train` | the training loop, checkpoints, resume (`ifmatch train`) |
# | `infer`, `match` | MAP fit and Chamfer refinement (Eqs. 9–10); the map and outlier flags (`ifmatch match`) |
# | `metrics`, `geodesics`, `baselines`, `evaluate` | geodesic error, curves, keypoints; baselines; benchmark runner |
# | `plots`, `render` | matplotlib figures; off-screen pyvista renders (used on this page) |
# | `cli`, `bench` | the `ifmatch` command; timing benchmarks |

# %% [markdown]
# ## Summary
# * Shape matching asks for a map $\Pi: \mathcal{X}\to\mathcal{Y}$; in `ifmatch` maps are `p2p_src_to_tgt`
#   index arrays, `-1` for "no answer".
# * anny bodies share one topology, so the ground truth is the identity on vertex indices; all data live in
#   the canonical frame (Y up, facing +Z, +X = subject's left).
# * The method learns, per shape, a latent code that drives two hypernetworks: Hyper-S predicts an SDF
#   network (a geometric regulariser of the latent space), Hyper-D predicts a deformation field of the
#   template *volume*, supervised on the surface and regularised off it by SDR, smoothness and volume terms.
# * At test time a code is fitted (MAP + Chamfer) and two shapes are matched through their deformed
#   templates; with perfect deformations this composition is exact.
# * Euclidean nearest neighbours on aligned bodies already make large geodesic errors wherever the poses
#   differ — before any noise, clutter or missing parts.
#
# ## Exercises
# 1. Pick the pair with the largest Euclidean error above and render its colour transfer from the side
#    (`camera="left"`). Which body parts are mismatched?
# 2. Swap source and target in `euclidean_nn`. Is the error symmetric? Why not?
# 3. Perturb the perfect deformed templates in `map_through_templates` with Gaussian noise of growing
#    standard deviation and plot the geodesic error of the resulting map against it.
# 4. Rotate the source body by 90° about Y before `euclidean_nn`. What does this say about the method's
#    need for the canonical frame?
#
# **Next:** `01_sdf_preprocessing` builds the inputs of Eq. 7 and of the SDR: normalised meshes, surface
# samples with normals, volume samples with signed distances, and the template's (face id, barycentric)
# pairs.
