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
# # 01 · Preprocessing: normalisation, surface and volume samples, signed distances
#
# **Paper:** supplementary §2.1 ("Pre-Processing") and the inputs of main-text Eq. 7 ($\mathcal{L}_{SDF}$:
# signed distances of volume points, surface normals), Eq. 1 ($\mathcal{L}_{surf}$: the template's surface
# samples and their ground-truth images) and Eqs. 2–4 (SDR: the target's volume samples with SDF).
#
# Everything the networks see is made here, once per shape, and cached: the shape is scaled into the unit
# sphere; points are sampled on the surface with their true normals, face ids and barycentric coordinates;
# points are sampled near the surface (two Gaussian scales) and uniformly in the cube, with exact signed
# distances. The template is processed the same way, and its (face id, barycentric) pairs give the
# ground-truth image of each template sample on every training body.
#
# ## Learning goals
# 1. Apply and invert the paper's normalisation (`io.normalise`) and check it.
# 2. Sample a mesh surface uniformly by area, with normals, face ids and barycentric coordinates
#    (`sampling.sample_surface`).
# 3. Build the shape volume $[\mathcal{S}]$: near-surface and uniform samples with signed distances
#    (`sampling.sample_volume`, `sdf.signed_distance`), and read an SDF slice (`plots.plot_sdf_slice`).
# 4. Verify signs (negative inside) on the body and against an analytic sphere.
# 5. Choose between the exact and the winding-number sign on a mesh with holes.
# 6. Turn the template's samples into L_surf targets on another body (`sampling.surface_targets`).
# 7. Use the cache (`sampling.preprocess_cached`) and look at the benchmark variants (`corrupt`).
#
# ## Runtime
# * **quick** (the default: `IFMATCH_MODE` unset or `quick`; what the tests run): topology `notoes_collapse10pc`
#   (1,229 vertices), 2,000 surface and 20,000 volume samples per shape; under a minute on 2 CPU cores.
# * **full** (opt-in: `IFMATCH_MODE=full`): `anny-noeyes-notongue` (13,348 vertices) with the paper's 20,000
#   surface and 400,000 volume samples; 2–4 minutes on a CPU (signed distances of 400k points take about 1 s per
#   shape; rendering and the slices take the rest).
#
# ## What is simplified (or changed) with respect to the paper
# * Signed distances are **exact** (libigl, on watertight meshes) instead of DeepSDF's 100 virtual scans,
#   and normals are the **true face normals** (the public code wrote zero normals, silently disabling the
#   normal term of Eq. 7).
# * The near-surface offsets follow DeepSDF (variances 0.005 and 0.0005, i.e. standard deviations 0.0707 and
#   0.0224 in the normalised frame); 47/50 of the volume samples are near the surface, 3/50 uniform.
#
# ## Contents
# 1. Normalisation
# 2. Surface samples
# 3. Volume samples
# 4. SDF slices and sign checks
# 5. Exact versus winding-number signs on a mesh with holes
# 6. The template's samples and their ground-truth images (L_surf)
# 7. The cache
# 8. The benchmark variants

# %%
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")  # headless pyvista (EGL)

import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import trimesh

import ifmatch
from ifmatch.threads import configure_threads
from ifmatch.data import corrupt, humans, io, sampling, sdf
from ifmatch.viz import plots, render

print(ifmatch.mode.banner())
QUICK = ifmatch.mode.is_quick()
print("torch threads:", configure_threads())  # 1 unless IFMATCH_THREADS says otherwise: docs/threads.md

# %% [markdown]
# Sizes in one place: the sampling sizes are the library's own defaults for the mode
# (`sampling.default_sizes()`), so what this notebook shows is what `ifmatch preprocess` would store.

# %%
SEED = 0
TOPOLOGY = "notoes_collapse10pc" if QUICK else humans.DEFAULT_TOPOLOGY
N_SURFACE, N_VOLUME = sampling.default_sizes()
SLICE_RES = 96 if QUICK else 200
OUT = Path("../out/notebooks/01_sdf_preprocessing")
OUT.mkdir(parents=True, exist_ok=True)
info = humans.make_humans(OUT / "humans", 2, 1, seed=SEED, topology=TOPOLOGY, progress=False)
template = io.load_mesh(OUT / "humans" / "template.ply")
body = io.load_mesh(OUT / "humans" / "meshes" / f"{info['test'][0]}.ply")
print(f"{TOPOLOGY}: {template.n_vertices} vertices; {N_SURFACE} surface / {N_VOLUME} volume samples")


# %%
def show(image, title=None, width=6, path=None):
    """`ifmatch.viz.plots.show_image` with this notebook's default width."""
    plots.show_image(image, title, width, path)


# %% [markdown]
# ## 1. Normalisation
#
# The paper "scale[s] all shapes to fit within a unit sphere and align[s] them along the Y-axis". The
# upstream code (and DeepSDF) centre each mesh at its **bounding-box centre** and divide by the largest vertex
# norm times 1.03: $x_n = (x - c)/s$. `io.normalise` returns the normalised vertices and a
# `Normalisation(centre, scale)` with `.apply` and `.invert`. The bodies are already upright along Y
# (canonical frame, notebook 00), so alignment is only this similarity.

# %%
V, F = body.vertices, body.faces
Vn, norm = io.normalise(V)
print(f"centre {np.round(norm.centre, 3)} m, scale {norm.scale:.3f} m")
print("bounding box before:", np.round(V.min(0), 2), np.round(V.max(0), 2))
print("bounding box after: ", np.round(Vn.min(0), 2), np.round(Vn.max(0), 2))
assert np.isclose(np.linalg.norm(Vn, axis=1).max(), 1 / 1.03), "largest norm = 1/1.03: inside the unit sphere"
assert np.allclose(Vn.min(0) + Vn.max(0), 0.0, atol=1e-12), "bounding box centred at the origin"
assert np.allclose(norm.invert(Vn), V), "invert undoes apply"

# %% [markdown]
# ## 2. Surface samples
#
# `sampling.sample_surface` picks faces with probability proportional to their area and a uniform point in
# each picked triangle (two uniform numbers folded into the lower triangle). It returns the points, the
# unit **face normals** (right-hand rule; after `sdf.orient_outward` they point out of the body), the face
# ids and the barycentric coordinates. The normals feed the normal-alignment term of Eq. 7,
# $1 - \langle\nabla f_\theta(\tilde x), \hat n(\tilde x)\rangle$.

# %%
F_out, _ = sdf.orient_outward(Vn, F)  # consistent, outward faces (triangle order kept)
pts, nrm, fid, bary = sampling.sample_surface(Vn, F_out, N_SURFACE, np.random.default_rng(SEED))
print(pts.shape, nrm.shape, fid.shape, bary.shape)
assert np.all(bary >= 0) and np.allclose(bary.sum(1), 1.0), "barycentric coordinates are convex weights"
assert np.allclose(np.einsum("nk,nkd->nd", bary, Vn[F_out[fid]]), pts), "points = bary-weighted corners"
assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0), "unit normals"

# %% [markdown]
# Are the normals *outward*? Step a little along them: the signed distance should become positive, and a
# step against them negative. (A few points on thin parts, fingers and toes, can fail for the larger step,
# which crosses the part; a tiny step must always work.)

# %%
eps = 2e-3
s_out = sdf.signed_distance(pts + eps * nrm, Vn, F_out)
s_in = sdf.signed_distance(pts - eps * nrm, Vn, F_out)
print(f"outside after +eps: {100 * (s_out > 0).mean():.1f}%, inside after -eps: {100 * (s_in < 0).mean():.1f}%")
assert (s_out > 0).mean() > 0.99 and (s_in < 0).mean() > 0.99

# %% [markdown]
# The samples, coloured by their normals ($n \mapsto (n + 1)/2$ as RGB: facing +Z is blue, +X red, +Y
# green), from the front and from the side.

# %%
nrm_rgb = 0.5 * (nrm + 1.0)
views = [render.render_shape(pts, nrm_rgb, camera=cam, window_size=(300, 450)) for cam in ("front", "left")]
show(np.concatenate(views, axis=1), "surface samples coloured by normal (front, subject's left)",
     path=OUT / "surface_normals.png")

# %% [markdown]
# ## 3. Volume samples
#
# The shape volume $[\mathcal{S}]$ is a cloud of points with known signed distance. As in DeepSDF,
# `sampling.sample_volume` draws 47/50 of them **near the surface** — new surface samples displaced by an
# isotropic Gaussian, half with standard deviation $\sqrt{0.005} \approx 0.071$, half with
# $\sqrt{0.0005} \approx 0.022$ — and 3/50 **uniformly** in $[-1, 1]^3$ (so the SDF is also known far from
# the body). The points come back in these three blocks, as float32, with their signed distances computed
# on exactly those float32 points by `sdf.signed_distance` (negative inside).

# %%
t0 = time.perf_counter()
vp, vs = sampling.sample_volume(Vn, F_out, N_VOLUME, np.random.default_rng(SEED + 1), orient=False)
print(f"{len(vp)} volume samples with SDF in {time.perf_counter() - t0:.2f} s")
n_near = int(round(N_VOLUME * sampling.NEAR_FRACTION))
blocks = {"wide (sd 0.071)": slice(0, n_near - n_near // 2), "narrow (sd 0.022)": slice(n_near - n_near // 2, n_near),
          "uniform": slice(n_near, None)}
for name, sl in blocks.items():
    print(f"{name:18s} {len(vs[sl]):7d} points, median |sdf| {np.median(np.abs(vs[sl])):.4f}, "
          f"inside {100 * (vs[sl] < 0).mean():4.1f}%")

# %%
med = {k: np.median(np.abs(vs[sl])) for k, sl in blocks.items()}
assert med["narrow (sd 0.022)"] < med["wide (sd 0.071)"] < med["uniform"]
assert np.all(np.abs(vp[blocks["uniform"]]) <= 1.0), "uniform samples fill [-1, 1]^3"
assert vp.dtype == np.float32 and vs.dtype == np.float32

# %% [markdown]
# The distributions of signed distance per block: the two near-surface scales concentrate the supervision
# where the zero level set is (and the narrow one sits well inside the SDR clamp $\eta = 0.1$), the uniform
# block is mostly outside the body.

# %%
fig, ax = plt.subplots(figsize=(7, 3.2))
for name, sl in blocks.items():
    ax.hist(vs[sl], bins=np.linspace(-0.15, 0.6, 90), histtype="step", density=True, label=name)
ax.axvline(0.0, color="k", lw=0.8)
ax.axvspan(-0.1, 0.1, color="grey", alpha=0.15, label="SDR clamp |sdf| < 0.1")
ax.set_xlabel("signed distance (normalised units)")
ax.set_ylabel("density")
ax.legend(fontsize=8)
fig.savefig(OUT / "sdf_histograms.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# ## 4. SDF slices and sign checks
#
# `plots.plot_sdf_slice` evaluates an SDF on a grid in one plane and draws it with a diverging colour map
# centred at zero (red inside, blue outside), iso-lines, and the zero level set in black. Here is the body's
# exact SDF in the frontal plane and in the sagittal plane through the pelvis (in the sagittal slice the
# horizontal axis is y, the body's height: the head is on the right). Inside values are small (a body is
# thin), so the inside shows as a pale red; the black zero line is the surface.

# %%
body_sdf = lambda P: sdf.signed_distance(P, Vn, F_out, orient=False)  # noqa: E731
pelvis = norm.apply(np.zeros((1, 3)))  # the pelvis is the origin of the canonical frame (see below)
fig, axes = plt.subplots(1, 2, figsize=(10, 4.3))
for ax, k in zip(axes, (2, 0)):
    axis = "xyz"[k]
    plots.plot_sdf_slice(body_sdf, ax=ax, axis=axis, value=float(pelvis[0, k]), resolution=SLICE_RES,
                         title=f"slice {axis} = {pelvis[0, k]:.2f} through the pelvis")
fig.savefig(OUT / "sdf_slices.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# **Sign checks at known points.** The bodies are written with the pelvis (anny's root joint) at the origin
# of the canonical frame, so `norm.apply(0)` is the pelvis in the normalised frame: it must be inside the
# body. A corner of the cube is far outside: its SDF is positive and close to its distance from the body.

# %%
corner = np.array([[0.95, 0.95, 0.95]])
s_pelvis, s_corner = body_sdf(pelvis)[0], body_sdf(corner)[0]
d_corner = np.linalg.norm(Vn - corner, axis=1).min()
print(f"SDF at the pelvis {s_pelvis:+.4f}, at the corner {s_corner:+.4f} (nearest vertex {d_corner:.4f})")
assert s_pelvis < 0, "negative inside"
assert s_corner > 0 and abs(s_corner - d_corner) < 0.02, "positive outside, about the distance to the body"

# %% [markdown]
# **An analytic oracle.** For a sphere of radius $r$ the SDF is $\|p\| - r$. A finely subdivided icosphere
# is only an approximation of the sphere (its faces lie slightly inside), so the error is bounded by the
# chordal deviation — here well under 1e-3 at radius 0.5.

# %%
sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
Q = np.random.default_rng(SEED).uniform(-1, 1, size=(5000, 3))
err = np.abs(sdf.signed_distance(Q, sphere.vertices, sphere.faces) - (np.linalg.norm(Q, axis=1) - 0.5))
print(f"sphere: max |SDF - (|p| - r)| = {err.max():.2e}")
assert err.max() < 1e-3

# %% [markdown]
# ## 5. Exact versus winding-number signs on a mesh with holes
#
# The **distance** is the same for every route: the distance to the closest point of the mesh. Only the
# **sign** is a question. `sdf.signed_distance` offers two routes:
#
# * `"exact"`: libigl's angle-weighted pseudonormal test at the closest point — exact for a closed,
#   consistently oriented mesh, but meaningless where the closest point lies on the rim of a hole;
# * `"winding"`: the sign of the generalised winding number ($w > 1/2$ inside) — a global, robust notion of
#   inside that tolerates holes, gaps and self-intersections (scans, partial shapes, triangle soup).
#
# `method="auto"` picks exact for watertight meshes and winding otherwise. We punch holes into the body in
# two ways — an opened skull cap, and 5% of the faces removed at random (like a bad scan) — and compare each
# route with the sign on the intact mesh, separately near the holes (within 0.1) and away from them.

# %%
from scipy.spatial import cKDTree  # noqa: E402

cent = Vn[F_out].mean(axis=1)
nose = norm.apply(np.load(OUT / "humans" / "keypoints.npz")[body.name][humans.KEYPOINT_LABELS.index("nose")])
head_v = Vn[np.linalg.norm(Vn - nose, axis=1) < 0.15]
crown = head_v[head_v[:, 1].argmax()]  # the top of the head
holes = {"skull cap open": np.linalg.norm(cent - crown, axis=1) < 0.08,
         "5% faces removed": np.random.default_rng(SEED).random(len(F_out)) < 0.05}
rows = {}
for name, removed in holes.items():
    Fh = F_out[~removed]
    near = cKDTree(cent[removed]).query(vp)[0] < 0.1
    print(f"{name}: {removed.sum()} faces removed, watertight {sdf.is_watertight(Vn, Fh)}, "
          f"auto -> {sdf.resolve_method(Vn, Fh)}")
    for method in ("exact", "winding"):
        wrong = np.sign(sdf.signed_distance(vp, Vn, Fh, method=method)) != np.sign(vs)
        rows[name, method] = (int(wrong[near].sum()), int(wrong[~near].sum()))
        print(f"   {method:8s} wrong signs: {rows[name, method][0]:5d} near the holes, "
              f"{rows[name, method][1]:4d} away from them (of {len(vp)})")

# %% [markdown]
# What to read from the table. Right next to a hole, "inside" is no longer defined by the mesh, and both
# routes disagree with the intact body on some points (for a large clean opening the winding number, which
# "sees" the opening, may even disagree more). But the winding route **never** flips a sign away from the
# holes, while the pseudonormal test can (with scattered holes it does), because a far point whose closest
# point is on a rim inherits an arbitrary sign. With many small holes the exact route is clearly worse everywhere. That is why the
# library's automatic choice is winding as soon as a mesh is not watertight, and why training meshes should
# be watertight (all anny bodies are).

# %%
assert all(rows[name, "winding"][1] == 0 for name in holes), "winding: no wrong sign away from the holes"
assert sum(rows["5% faces removed", "winding"]) < sum(rows["5% faces removed", "exact"])

# %% [markdown]
# A sagittal slice through the opened skull, for both routes (the mesh is shifted so that the head is at
# the centre of the slice; the horizontal axis is height, the crown on the right). The exact route leaks a wrong sign out of the opening along the rim; the
# winding number closes the opening smoothly.

# %%
head = crown - np.array([0.0, 0.1, 0.0])
Fcap = F_out[~holes["skull cap open"]]
fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
for ax, (title, faces, method) in zip(axes, [("intact (exact)", F_out, "exact"), ("open: exact", Fcap, "exact"),
                                              ("open: winding", Fcap, "winding")]):
    fn = lambda P, f=faces, m=method: sdf.signed_distance(P + head, Vn, f, method=m)  # noqa: E731
    plots.plot_sdf_slice(fn, ax=ax, axis="x", value=0.0, bounds=(-0.2, 0.2), resolution=SLICE_RES, title=title)
fig.savefig(OUT / "holes_slices.png", dpi=80, bbox_inches="tight")
plt.show()

# %% [markdown]
# ## 6. The template's samples and their ground-truth images (L_surf)
#
# $\mathcal{L}_{surf}$ (Eq. 1) needs pairs $(\tilde t_i, \tilde x_i)$: a point on the template and the same
# point on the training shape. Because every anny body shares the template's triangles, a template sample
# given as (face id, barycentric coordinates) has an exact image on any body: the same barycentric
# combination of the same face's corners there. `sampling.preprocess_mesh` stores the pairs with the
# template's samples; `sampling.surface_targets(template_sample, body_vertices)` applies them to a body.
# (The public code's users asked exactly how these pairs are made; this is the answer.)

# %%
tmpl = sampling.preprocess_mesh(template.vertices, template.faces, seed=SEED)
body_pre = sampling.preprocess_mesh(V, F, seed=SEED)
targets = sampling.surface_targets(tmpl, body_pre["vertices"])
print({k: getattr(v, "shape", v) for k, v in tmpl.items()})
assert np.array_equal(sampling.surface_targets(tmpl, tmpl["vertices"]), tmpl["surface_points"]), "own vertices"
on_surface = np.abs(sdf.signed_distance(targets, body_pre["vertices"], body_pre["faces"]))
print(f"targets on the body surface: max |sdf| = {on_surface.max():.2e}")
assert on_surface.max() < 1e-5

# %% [markdown]
# Colour each template sample by its position on the template (`render.coordinate_colours`) and give its
# target on the body the **same** colour. If the pairs are right, the body shows the template's colour
# layout body part by body part, whatever its pose — compare the hands, the feet and the head.

# %%
col = render.coordinate_colours(tmpl["surface_points"])
img_t = render.render_shape(tmpl["surface_points"], col, window_size=(300, 450))
img_b = render.render_shape(targets, col, window_size=(300, 450))
show(np.concatenate([img_t, img_b], axis=1), f"template samples (left) and their images on {body.name} (right)",
     path=OUT / "surface_targets.png")

# %% [markdown]
# A numeric version of the same check: the nearest **template vertex** of each template sample and the
# nearest **body vertex** of its target should be the same vertex index for most samples (up to samples that
# sit in the middle of a triangle, where two corners are almost equally close and pose changes the winner).

# %%
nv_t = cKDTree(tmpl["vertices"]).query(tmpl["surface_points"])[1]
nv_b = cKDTree(body_pre["vertices"]).query(targets)[1]
same = (nv_t == nv_b).mean()
print(f"same nearest vertex index on template and body: {100 * same:.1f}% of the samples")
assert same > 0.8

# %% [markdown]
# ## 7. The cache
#
# Preprocessing the paper's 400,000 volume points costs about a second per shape (more on a large set), so
# `sampling.preprocess_cached` stores each result as one `.npz`, keyed by a hash of the mesh, of every
# sampling parameter and of the format version, and written atomically. A second call with the same inputs
# reads the file instead of recomputing; a different parameter gives a different key and a new entry.
# We point it at a file in this notebook's output folder (default: `<repo>/.cache/preprocess/`).

# %%
entry = OUT / "cache" / "body.npz"
entry.unlink(missing_ok=True)
t0 = time.perf_counter()
first = sampling.preprocess_cached(V, F, path=entry, seed=SEED)
t1 = time.perf_counter()
mtime = entry.stat().st_mtime_ns
second = sampling.preprocess_cached(V, F, path=entry, seed=SEED)
t2 = time.perf_counter()
print(f"first call (miss, computes and writes) {t1 - t0:.3f} s; second call (hit, reads) {t2 - t1:.3f} s")

# %%
assert entry.stat().st_mtime_ns == mtime, "a hit does not rewrite the entry"
assert first["cache_key"] == second["cache_key"]
assert all(np.array_equal(first[k], second[k]) for k in sampling.SAMPLE_KEYS)
assert np.array_equal(second["volume_sdf"], body_pre["volume_sdf"]), "same as the uncached computation"

# %% [markdown]
# ## 8. The benchmark variants
#
# Training uses clean watertight meshes only; the evaluation corrupts the **test** bodies
# (`ifmatch.data.corrupt`, `ifmatch data variants`). Each variant returns points (and faces for mesh variants)
# plus `gt`: for every output point the clean vertex it came from, `-1` for clutter and outlier points.
# `render.gt_colours` turns that ground truth into colours — the clean body's coordinate colour for each
# point, black for `-1` — so the pictures below show what a perfect matcher would return. Quick mode uses
# fewer points per variant.

# %%
amounts = {} if not QUICK else {
    "remeshed": {"target_vertices": 2000}, "density": {"n_points": 3000}, "noisy_cloud": {"n_points": 3000},
    "dense_noisy_cloud": {"n_points": 12000}, "clutter": {"n_points": 3000}, "clutter_20": {"n_points": 3000},
    "outliers": {"n_points": 4000}, "outliers_noise": {"n_points": 4000},
}
variants = {name: corrupt.make_variant(name, V, F, SEED, shape=body.name, **amounts.get(name, {}))
            for name in corrupt.VARIANTS}
for name, var in variants.items():
    kind = "mesh" if not var.is_cloud else "cloud"
    print(f"{name:18s} {kind:5s} {len(var.points):6d} points, {int((var.gt < 0).sum()):5d} without ground truth (-1)")

# %% [markdown]
# The clutter variants add 10% and 20% of uniform points in the bounding box; the outlier variants
# displace 20% of the points by large Gaussian noise; all of these get `gt = -1`. Mesh variants keep faces;
# every `gt` index points at a clean vertex.

# %%
frac = {n: (v.gt < 0).mean() for n, v in variants.items()}
assert np.isclose(frac["clutter"], 0.1) and np.isclose(frac["clutter_20"], 0.2), frac
assert np.isclose(frac["outliers"], 0.2) and np.isclose(frac["outliers_noise"], 0.2), frac
assert all(v.gt.max() < len(V) for v in variants.values())
assert variants["remeshed"].faces is not None and variants["missing_parts"].faces is not None

# %%
items = [("clean", V, F, render.coordinate_colours(V))]
items += [(name, var.points, var.faces, render.gt_colours(var.gt, V)) for name, var in variants.items()]
fig = render.render_gallery(items, OUT / "variants.png", ncols=4, window_size=(220, 330), frame=V)
plt.show()

# %% [markdown]
# ## Summary
# * Every shape is normalised by its bounding-box centre and 1.03 × its largest vertex norm; the transform
#   is stored so results can be mapped back.
# * Surface samples are area-uniform and carry true outward normals, face ids and barycentric coordinates;
#   volume samples are 47/50 near the surface (two Gaussian scales) and 3/50 uniform, with exact signed
#   distances, negative inside — checked at the pelvis, far outside and on an analytic sphere.
# * The exact pseudonormal sign is right on watertight meshes; on meshes with holes the winding number is
#   the robust choice (it never flips a sign away from the holes), and `method="auto"` switches to it.
# * The template's (face id, barycentric) pairs give exact L_surf targets on every body of the same topology.
# * `preprocess_cached` makes preprocessing a one-time cost; the benchmark variants carry per-point ground
#   truth with `-1` for clutter and outliers.
#
# ## Exercises
# 1. Replace the Gaussian offsets by a single scale of 0.07 (`sigmas=(0.07,)`). How does the fraction of
#    volume points inside the SDR clamp $|\sigma| < 0.1$ change?
# 2. Flip the faces of the body (`F[:, ::-1]`) and call `sdf.signed_distance` with `orient=False` and with
#    the default `orient=True`. Which one still gives a negative SDF at the pelvis?
# 3. Open a hole at a foot instead of the skull and repeat section 5. Where does the exact route go wrong?
# 4. Call `preprocess_cached` with `n_volume` changed by one. Is the old entry reused? Why is that right?
#
# **Next:** `02_siren_hypernetwork` builds the networks that consume these samples: the batched SIREN and the
# hypernetwork heads that predict its weights from a latent code.
