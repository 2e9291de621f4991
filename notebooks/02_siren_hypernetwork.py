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
# # 02 · SIREN and the hypernetwork: one body's SDF, then many bodies from latent codes
#
# **Paper:** §3 "SDFNet" (Eq. 7, the loss L_SDF), §3 "Overview" (the parameters of SDFNet and DeFieldNet are
# functions of a latent code, θ = Γ_HS(α_S), ω = Γ_HD(α_S)), §3 "Implementation details" (4-layer MLPs,
# sine activations in SDFNet) and supplementary §2.3 (network architecture). SIREN itself is Sitzmann et al.,
# *Implicit Neural Representations with Periodic Activation Functions*, NeurIPS 2020, §3.2 (initialisation)
# and its hypernetwork section.
#
# The SDF branch of IFMatch is a SIREN whose weights are not trained directly: a hypernetwork predicts them
# from the shape's latent code. Before we can trust that machinery we need to understand the small network at
# its end. This notebook builds up from one sine layer to the auto-decoder.
#
# ## Learning goals
# After this notebook you can
# 1. explain why SIREN needs its special initialisation, and show it with activation statistics through
#    depth (`ifmatch.nets.siren_init_`, `ifmatch.nets.batched_mlp`);
# 2. fit a single SIREN to the signed distance function of an anny body with the four terms of L_SDF
#    (`ifmatch.losses.sdf_terms`) and check the fit: loss, eikonal residual, signs at known points;
# 3. extract and render its zero level set with marching cubes;
# 4. describe how a hypernetwork (`ifmatch.nets.HyperNetwork`) turns a latent into every weight of a SIREN,
#    and why a *fresh* `ifmatch.model.IFMatchModel` already predicts a valid SIREN;
# 5. read the parameter counts of the presets (quick / cpu / paper ≈ 106 M) and say where the parameters are;
# 6. run the auto-decoder idea in miniature: two latent codes and one tiny hypernetwork fitted to two bodies.
#
# **Prerequisites:** notebook 00 (the data and the pipeline), basic PyTorch autograd.
#
# ## Runtime
# * **quick** (the default: `IFMATCH_MODE` unset or `quick`; what the tests run): decimated anny topology (1,229
#   vertices), a 3-64-64-64-1 SIREN fitted for 500 steps, a 32-wide hypernetwork for 500 steps; about 40–60 s on
#   2 CPU cores.
# * **full** (opt-in: `IFMATCH_MODE=full`): the 13,348-vertex watertight topology, the paper's 3-256×4-1 SIREN
#   for 3,000 steps, a 64-wide hypernetwork for 3,000 steps, marching cubes at 128³; roughly 10–20 minutes on 2
#   CPU cores, about a minute on a GPU. No step needs a GPU.
#
# ## What is simplified
# * One body (then two), not a data set: what generalises across shapes is notebook 04's business.
# * Only the SDF branch (Hyper-S → SDFNet) is trained here; DeFieldNet has the same structure (it is counted
#   in the parameter table) and is trained in notebook 04 together with the SDR of notebook 03.
# * No dropout (the paper uses 20 %): with a single shape it only slows the fit down.
#
# ## Contents
# 1. A sine layer and SIREN's initialisation, through depth
# 2. Fitting one body's SDF with one SIREN (L_SDF, Eq. 7)
# 3. The zero level set: marching cubes and a render
# 4. The hypernetwork: latent → SIREN weights; a fresh model is a valid SIREN
# 5. Parameter counts per preset
# 6. The auto-decoder in miniature: two latents, two bodies

# %%
import os

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")  # headless pyvista (EGL)

import dataclasses
import math
import tempfile
import time
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import torch

import ifmatch
from ifmatch.threads import configure_threads
from ifmatch import config, losses, model, nets
from ifmatch.data import humans, io, sampling, sdf
from ifmatch.viz import plots, render

print(ifmatch.mode.banner())
QUICK = ifmatch.mode.is_quick()
print("torch threads:", configure_threads())  # 1 unless IFMATCH_THREADS says otherwise: docs/threads.md

# %% [markdown]
# Every size of the notebook lives in this one cell. The notebook owns its seeds; the output folder
# `../out/notebooks/02_siren_hypernetwork/` is ignored by git.

# %%
SEED = 0
S = dict(
    topology="notoes_collapse10pc" if QUICK else humans.DEFAULT_TOPOLOGY,
    n_surface=2_000 if QUICK else 20_000, n_volume=10_000 if QUICK else 100_000,
    hidden=64 if QUICK else 256, hidden_layers=2 if QUICK else 3,      # SIREN 3 -> H x (layers + 1) -> 1
    steps=500 if QUICK else 3_000, batch_surface=500 if QUICK else 2_000, batch_volume=1_000 if QUICK else 4_000,
    mc_resolution=64 if QUICK else 128,
    ad_hidden=32 if QUICK else 64, ad_steps=500 if QUICK else 3_000,    # the auto-decoder of section 6
)
OUT = Path("../out/notebooks/02_siren_hypernetwork")
OUT.mkdir(parents=True, exist_ok=True)
torch.manual_seed(SEED)
print(S)

# %% [markdown]
# ## 1 · A sine layer and SIREN's initialisation, through depth
#
# A SIREN hidden layer computes $h_{k+1} = \sin\big(\omega_0 (W_k h_k + b_k)\big)$ with $\omega_0 = 30$; the
# last layer is linear. The sine is what lets a small MLP represent fine detail *and* have well-behaved
# derivatives (the eikonal term of Eq. 7 differentiates the network with respect to its input).
#
# The price is that the initialisation must be right. SIREN's argument (§3.2 of Sitzmann et al.): if the
# input of a layer is arcsine-distributed in $[-1, 1]$ (what $\sin$ of a wide, roughly uniform argument gives,
# variance 1/2), and the weights are $U(-c, c)$ with $c = \sqrt{6/n}/\omega_0$ for fan-in $n$, then the
# pre-activation $\omega_0 W h$ has variance $n \cdot \tfrac{2}{n} \cdot \tfrac12 = 1$, *whatever the depth*.
# The first layer sees raw coordinates and gets $U(-1/n, 1/n)$ instead. `ifmatch.nets.siren_init_` does
# exactly this; biases keep PyTorch's `nn.Linear` default (`bias_init_`), as SIREN does.
#
# We compare three initialisations of an 8-layer, 256-wide SIREN:
# * **SIREN** (`siren_init_`);
# * **PyTorch default** `nn.Linear` init $U(-1/\sqrt n, 1/\sqrt n)$, which ignores $\omega_0$: the arguments
#   of the sines are about 30× too large;
# * **too small**: SIREN's init times 0.2.
#
# To teach the forward pass we write it by hand in a few lines, record the pre-activations, and check it
# against the library's `batched_mlp` (which evaluates a whole batch of *different* MLPs, one per shape,
# with one `torch.baddbmm` per layer; here the batch has one MLP).
#
# The two forwards add the same products in a different order, so they agree only up to rounding, and a
# network amplifies rounding as much as any other perturbation of its input: by its gain, which the gradient
# $|\nabla_x f|$ printed below measures. For the PyTorch default init that gain is ~$10^7$, so in float32
# (rounding ~$10^{-7}$) the two forwards may differ in the first digit; how much depends on the CPU and the
# thread count. We therefore run this experiment in **float64** (rounding ~$10^{-16}$, so a difference of
# ~$10^{-9}$ at most) and compare with a tolerance of $10^{-6}$: a wrong layer would be off by order 1.

# %%
def make_siren_params(layer_shapes, init, seed=0):
    """A list of (W (1, out, in), b (1, out)) for one SIREN with the named initialisation."""
    g = torch.Generator().manual_seed(seed)
    params = []
    for i, (d_out, d_in) in enumerate(layer_shapes):
        W, b = torch.empty(d_out, d_in), torch.empty(d_out)
        if init == "pytorch default":
            bound = 1.0 / math.sqrt(d_in)          # nn.Linear's kaiming_uniform(a=sqrt(5)) bound
            W.uniform_(-bound, bound, generator=g)
        else:
            nets.siren_init_(W, is_first=(i == 0), omega_0=30.0, generator=g)
        nets.bias_init_(b, d_in, generator=g)
        if init == "too small":
            W.mul_(0.2)
            b.mul_(0.2)
        params.append((W[None], b[None]))
    return params


# %%
def siren_forward_with_stats(params, x, omega_0=30.0):
    """Hand-written SIREN forward; returns the output and each hidden layer's pre-activations."""
    h, pre_acts = x, []
    for W, b in params[:-1]:
        pre = omega_0 * (h @ W[0].T + b[0])     # omega_0 (W h + b)
        pre_acts.append(pre)
        h = torch.sin(pre)
    W, b = params[-1]
    return h @ W[0].T + b[0], pre_acts


# %%
deep_shapes = nets.mlp_layer_shapes(3, 256, 6, 1)   # 3 -> 256, 6 x (256 -> 256), 256 -> 1: 8 linear layers
x_probe = (torch.rand(1, 4096, 3, dtype=torch.float64) * 2 - 1).requires_grad_()   # float64: see above
stats = {}
for init in ("SIREN", "pytorch default", "too small"):
    params = [(W.double(), b.double()) for W, b in make_siren_params(deep_shapes, init, seed=SEED)]
    out, pre_acts = siren_forward_with_stats(params, x_probe)
    assert torch.allclose(out, nets.batched_mlp(params, x_probe), rtol=0, atol=1e-6)   # same as the library
    grad = torch.autograd.grad(out.sum(), x_probe)[0].norm(dim=-1)
    stats[init] = dict(pre_std=[float(p.detach().std()) for p in pre_acts], last=pre_acts[-1].detach(),
                       out_std=float(out.std()), grad_median=float(grad.median()))
    print(f"{init:16s} pre-activation std per layer "
          f"{np.round(stats[init]['pre_std'], 2)}  |grad_x f| median {stats[init]['grad_median']:.3g}")

# %% [markdown]
# The printout already tells the story; the figure shows it. Left: the standard deviation of the sine
# arguments through depth. Middle: the distribution of the last hidden layer's *activations* $\sin(\cdot)$.
# Right: the output along a line through the unit cube.

# %%
line = torch.zeros(1, 512, 3)
line[0, :, 0] = torch.linspace(-1, 1, 512)
fig, axes = plt.subplots(1, 3, figsize=(13, 3.4))
for init, st in stats.items():
    axes[0].semilogy(range(1, len(st["pre_std"]) + 1), st["pre_std"], "o-", label=init)
    axes[1].hist(torch.sin(st["last"]).flatten().numpy(), bins=60, histtype="step", density=True, label=init)
    f_line = nets.batched_mlp(make_siren_params(deep_shapes, init, seed=SEED), line)[0, :, 0]
    axes[2].plot(line[0, :, 0], f_line / f_line.abs().max(), lw=0.8, label=init)
axes[0].set(xlabel="hidden layer", ylabel="std of ω0 (W h + b)", title="sine arguments through depth")
axes[1].set(xlabel="activation sin(·), last hidden layer", ylabel="density", title="activations")
axes[2].set(xlabel="x (y = z = 0)", ylabel="output / max|output|", title="the function at init")
axes[0].legend(fontsize=8)
fig.tight_layout()
fig.savefig(OUT / "siren_init_depth.png", dpi=90)
plt.show()

# %% [markdown]
# * **SIREN init**: after the first layer (whose large spread comes from the bias, $\omega_0 b$ with
#   $b \sim U(\pm 1/\sqrt3)$: random phases, as in SIREN) the spread is the same ≈1.5 at every depth
#   ($\sqrt{1 + \omega_0^2/(3n)}$: unit variance from the weights plus the bias's share); the activations keep
#   the arcsine shape (peaks at ±1) and the output is a smooth, low-amplitude function with moderate
#   gradients: a good starting point for gradient descent.
# * **PyTorch default**: arguments of size ~12 at every layer. The activations still look arcsine, but each
#   layer multiplies the input-gradient by ~$\omega_0\|W\|$: the output is noise along the line and its
#   gradient is of order $10^7$. The eikonal term ($|\nabla f| = 1$) cannot start from there.
# * **Too small**: the arguments shrink towards the small-angle regime, where $\sin$ is linear and the whole
#   network collapses into a nearly constant map (output std ~$10^{-6}$): vanishing signal.
#
# The assertions pin these three behaviours down.

# %%
siren_std = np.array(stats["SIREN"]["pre_std"][1:])        # hidden layers after the first
assert np.all((siren_std > 0.8) & (siren_std < 2.5)), siren_std            # stable through depth
assert siren_std.max() / siren_std.min() < 1.3
assert stats["pytorch default"]["grad_median"] > 1e4 * stats["SIREN"]["grad_median"]   # exploding gradient
assert stats["too small"]["out_std"] < 1e-3 * stats["SIREN"]["out_std"]                # collapsing signal

# %% [markdown]
# ## 2 · Fitting one body's SDF with one SIREN
#
# We take one anny body (`ifmatch.data.humans.make_humans` writes the template and bodies in the canonical
# frame) and preprocess it exactly as training does (`ifmatch.data.sampling.preprocess_mesh`): normalise it into
# the unit sphere, sample surface points with their normals, and near-surface + uniform volume points with
# their exact signed distances (negative inside).

# %%
data_dir = Path(tempfile.mkdtemp(prefix="ifmatch_nb02_"))
t0 = time.perf_counter()
humans.make_humans(data_dir, n_train=2, n_test=0, seed=SEED, topology=S["topology"], progress=False)
bodies = [io.load_mesh(data_dir / "meshes" / f"tr_reg_{i:03d}.ply") for i in range(2)]
samples = [sampling.preprocess_mesh(b.vertices, b.faces, n_surface=S["n_surface"], n_volume=S["n_volume"],
                                    seed=SEED + i) for i, b in enumerate(bodies)]
s0 = samples[0]
print(f"{len(bodies)} bodies, {len(s0['vertices'])} vertices each, SDF route {s0['sdf_method']!r}, "
      f"{time.perf_counter() - t0:.1f} s")
print({k: v.shape for k, v in s0.items() if hasattr(v, "shape")})

# %% [markdown]
# The loss is L_SDF of Eq. 7, in four named, unweighted terms (`ifmatch.losses.sdf_terms`):
#
# $$\mathcal L_{SDF} = \sum_{x\in[\mathcal S]} \big(\,\big|\|\nabla f(x)\| - 1\big| + |f(x) - \sigma_x|\,\big)
#   + \sum_{\tilde x \in \partial\mathcal S} \big(1 - \langle \nabla f(\tilde x), n(\tilde x)\rangle\big)
#   + \sum_{x \notin \partial\mathcal S} \exp(-C|f(x)|)$$
#
# * `sdf_value` $|f - \sigma|$ (surface points have $\sigma = 0$), `sdf_eikonal` $\big|\|\nabla f\| - 1\big|$,
#   `sdf_normal` (SIREN's cosine form by default), `sdf_offsurface` $\psi = e^{-C|f|}$ with $C = 100$, which
#   pushes spurious zero crossings away from the surface.
# * The weights are SIREN's (the paper uses "the same coefficients as Sitzmann et al."): they live in
#   `ifmatch.config.LossConfig` and `ifmatch.losses.total_loss` is the one place that applies them.
# * $\nabla_x f$ comes from autograd (`losses.spatial_gradient`, with `create_graph=True` so that the
#   eikonal and normal terms can themselves be back-propagated).

# %%
lcfg = config.LossConfig()
SDF_WEIGHTS = {k: getattr(lcfg, k) for k in losses.SDF_TERMS}
print("L_SDF inner weights:", SDF_WEIGHTS)


def as_tensors(s):
    return {k: torch.as_tensor(s[k]) for k in ("surface_points", "surface_normals", "volume_points", "volume_sdf")}


def sdf_batch(ts, n_surf, n_vol, rng):
    """One mini-batch of points with ground truth, from the builder training and inference use
    (`losses.sdf_batch`): surface samples first (SDF 0, normals), then volume samples (their SDF)."""
    b = losses.sdf_batch(rng, ts["surface_points"], n_surf, surface_normals=ts["surface_normals"],
                         volume_points=ts["volume_points"], volume_sdf=ts["volume_sdf"], n_volume=n_vol)
    return b["sdf_x"], b["sdf_gt"], b["sdf_on"], b["sdf_normals"]


# %% [markdown]
# The SIREN's parameters are the same list of `(W, b)` pairs as in section 1, now with `requires_grad`, and
# Adam at SIREN's learning rate 1e-4 (a few hundred steps in quick mode, a few thousand in full mode).

# %%
siren_shapes = nets.mlp_layer_shapes(3, S["hidden"], S["hidden_layers"], 1)
siren = [(W.clone().requires_grad_(), b.clone().requires_grad_())
         for W, b in make_siren_params(siren_shapes, "SIREN", seed=SEED)]
opt = torch.optim.Adam([p for pair in siren for p in pair], lr=3e-4 if QUICK else 1e-4)
print("SIREN layers (out, in):", siren_shapes, "-", sum(W.numel() + b.numel() for W, b in siren), "parameters")
ts0 = as_tensors(s0)


def sdf_loss(params_or_fn, x, gt, on, nrm):
    """L_SDF terms and weighted total for (B, N, 3) points; params_or_fn maps x -> (B, N)."""
    x = x.requires_grad_()
    pred = params_or_fn(x)
    terms = losses.sdf_terms(pred, losses.spatial_gradient(pred, x), gt, on, nrm)
    return terms, losses.total_loss(terms, SDF_WEIGHTS)[0]


# %%
gen = np.random.default_rng(SEED)
history, t0 = [], time.perf_counter()
for step in range(S["steps"]):
    x, gt, on, nrm = (a[None] for a in sdf_batch(ts0, S["batch_surface"], S["batch_volume"], gen))
    terms, loss = sdf_loss(lambda p: nets.batched_mlp(siren, p)[..., 0], x, gt, on, nrm)
    opt.zero_grad()
    loss.backward()
    opt.step()
    history.append({"total": loss.item(), **{k: v.item() for k, v in terms.items()}})
print(f"{S['steps']} steps in {time.perf_counter() - t0:.1f} s; loss {history[0]['total']:.1f} -> "
      f"{np.mean([h['total'] for h in history[-20:]]):.1f}")

# %%
fig, ax = plt.subplots(figsize=(6, 3.2))
for k in ("total",) + losses.SDF_TERMS:
    ax.semilogy([h[k] for h in history], lw=0.8, label=k)
ax.set(xlabel="step", ylabel="term (unweighted; total weighted)", title="fitting one SIREN: L_SDF terms")
ax.legend(fontsize=7, ncol=2)
fig.tight_layout()
plt.show()

# %% [markdown]
# Now the checks, on points the fit did not see in this form: all near-surface volume samples (the first
# 47/50 of `volume_points`), evaluated without the training mini-batching.
#
# * **The loss fell.**
# * **The eikonal residual is small**: a true SDF has $\|\nabla f\| = 1$ almost everywhere. We look at the
#   median of $\big|\|\nabla f\| - 1\big|$ near the surface (the mean is dominated by the medial axis and by
#   creases between limbs, where a true SDF is not differentiable either).
# * **The sign is right at known points**: the pelvis (the origin in metres, mapped by the body's
#   normalisation) is inside, the corners of the unit cube are outside, and the sign agrees with the exact
#   SDF wherever the true distance exceeds a small margin.

# %%
def siren_fn(P):
    """(M, 3) numpy/tensor -> (M,) tensor: the fitted SIREN, no gradient."""
    with torch.no_grad():
        return nets.batched_mlp(siren, torch.as_tensor(P, dtype=torch.float32)[None])[0, :, 0]


n_near = int(round(len(s0["volume_points"]) * sampling.NEAR_FRACTION))
xv = ts0["volume_points"][:n_near][None].clone().requires_grad_()
fv = nets.batched_mlp(siren, xv)[..., 0]
eik = (losses.spatial_gradient(fv, xv, create_graph=False).norm(dim=-1) - 1).abs()[0].detach()
err = (fv[0].detach() - ts0["volume_sdf"][:n_near]).abs()
norm0 = io.Normalisation(s0["normalisation_centre"], s0["normalisation_scale"])
known = np.vstack([norm0.apply(np.zeros((1, 3))), [[0.95, 0.95, 0.95], [-0.95, 0.95, -0.95]]])
exact_known = sdf.signed_distance(known, s0["vertices"].astype(np.float64), s0["faces"])
print(f"near-surface |f - sigma|: mean {err.mean():.4f}, median {err.median():.4f} (unit-sphere units)")
print(f"eikonal residual near the surface: median {eik.median():.3f}, 90th percentile {eik.quantile(0.9):.3f}")
print("known points: exact SDF", np.round(exact_known, 3), " SIREN", np.round(siren_fn(known).numpy(), 3))

# %%
first, last = np.mean([h["total"] for h in history[:10]]), np.mean([h["total"] for h in history[-20:]])
assert last < 0.5 * first, (first, last)                                 # the loss fell
assert eik.median() < 0.15, float(eik.median())                            # eikonal residual small
assert exact_known[0] < 0 < exact_known[1] and exact_known[2] > 0          # pelvis inside, corners outside
assert np.array_equal(np.sign(siren_fn(known).numpy()), np.sign(exact_known))
margin = ts0["volume_sdf"][:n_near].abs() > 0.02
sign_ok = (torch.sign(fv[0].detach()) == torch.sign(ts0["volume_sdf"][:n_near]))[margin].float().mean()
print(f"sign agreement where |sigma| > 0.02: {sign_ok:.3f}")
assert sign_ok > 0.97

# %% [markdown]
# A slice through the body: the frontal plane $z = z_\text{pelvis}$ of the normalised frame (through the
# pelvis, so that the torso is cut), exact SDF against the fitted SIREN, with `ifmatch.viz.plots.plot_sdf_slice`.

# %%
def exact_fn(P):
    """(M, 3) -> (M,) exact signed distance to body 0 (negative inside)."""
    return sdf.signed_distance(P, s0["vertices"].astype(np.float64), s0["faces"])


Z_CUT = float(known[0, 2])                      # the pelvis's z in the normalised frame
fig, axes = plt.subplots(1, 2, figsize=(9, 4))
plots.plot_sdf_slice(exact_fn, ax=axes[0], axis="z", value=Z_CUT, resolution=96, title="exact SDF")
plots.plot_sdf_slice(siren_fn, ax=axes[1], axis="z", value=Z_CUT, resolution=96, title="fitted SIREN")
fig.tight_layout()
fig.savefig(OUT / "sdf_slices.png", dpi=90)
plt.show()

# %% [markdown]
# Near the body the two slices agree (the zero level set, black, is the same curve); far from it the SIREN's
# field is wavy and too small (see the cube corners printed above: ~0.4–0.5 instead of ~0.8). Only 3/50 of the
# volume samples are uniform, so the far field is barely supervised, which is acceptable because matching only
# uses the region near the surface.

# %% [markdown]
# ## 3 · The zero level set: marching cubes and a render
#
# The SIREN is a continuous function; to look at the surface it represents we evaluate it on a regular grid
# and extract the zero level set with marching cubes (`igl.marching_cubes`, from libigl, which the project
# pins). libigl expects the grid values with **x varying fastest**, so we build the grid in $(z, y, x)$ order.
# The mesh is then drawn with `ifmatch.viz.render.render_shape` (pyvista, off screen), next to the real body.

# %%
import igl

res = S["mc_resolution"]
g1 = np.linspace(-1, 1, res)
Z, Y, X = np.meshgrid(g1, g1, g1, indexing="ij")
grid = np.column_stack([X.ravel(), Y.ravel(), Z.ravel()])          # x fastest, as libigl wants
values = torch.cat([siren_fn(c) for c in np.array_split(grid, 16)]).double().numpy()
V_mc, F_mc, _ = igl.marching_cubes(values, grid, res, res, res, 0.0)
print(f"marching cubes at {res}^3: {len(V_mc)} vertices, {len(F_mc)} faces")
d_mc = np.abs(exact_fn(V_mc))
print(f"distance of the reconstructed vertices to the true surface: median {np.median(d_mc):.4f}, "
      f"95th percentile {np.quantile(d_mc, 0.95):.4f}")

# %%
img_fit = render.render_shape((V_mc, F_mc), camera=(30, 10), window_size=(300, 450), path=OUT / "siren_mc.png",
                              frame=s0["vertices"])
img_gt = render.render_shape((s0["vertices"], s0["faces"]), camera=(30, 10), window_size=(300, 450),
                             frame=s0["vertices"])
fig, axes = plt.subplots(1, 2, figsize=(6, 4.5))
for ax, im, title in zip(axes, (img_gt, img_fit), ("the body", f"SIREN zero level set ({res}³)")):
    ax.imshow(im)
    ax.set_title(title, fontsize=9)
    ax.axis("off")
plt.show()

# %%
assert len(F_mc) > 500 and img_fit.std() > 5                 # a real surface, not a blank image
assert np.median(d_mc) < 0.02                                  # the zero level set lies on the body

# %% [markdown]
# ## 4 · The hypernetwork: from a latent code to SIREN weights
#
# One SIREN per shape does not scale and gives no shared representation. IFMatch (like SIREN's own
# hypernetwork experiment and DIF-Net) keeps a **latent code** $\alpha_S$ per shape and a **hypernetwork**
# $\Gamma_{HS}$ that maps it to *every* weight and bias of that shape's SDFNet: $\theta = \Gamma_{HS}(\alpha_S)$.
#
# In `ifmatch.nets.HyperNetwork` each target tensor (every $W_k$ and every $b_k$) has its own **head**, a small
# ReLU MLP `latent -> hidden -> hidden -> numel` (`HyperHead`). The trick that makes a fresh model usable:
# each head's last layer has weights scaled by 1/100 and its bias set to a *sample of the target layer's own
# SIREN initialisation*. With small latents the head outputs (almost) that sample, so before any training
# every shape already gets a correctly initialised SIREN (section 1's good case).
#
# `ifmatch.model.IFMatchModel` bundles the latent table (`nn.Embedding`, init $N(0, 0.01^2)$), Hyper-S →
# SDFNet and Hyper-D → DeFieldNet. The predicted networks come out as the same `[(W (B, out, in), b (B, out))]`
# lists we used above, one slice per shape of the batch.

# %%
quick_cfg = config.get_preset("quick").model
fresh = model.IFMatchModel(quick_cfg, n_shapes=4)
z = fresh.latent(torch.arange(4))
theta = fresh.sdf_params(z)                         # Hyper-S: one SDFNet per shape
print(model.describe(quick_cfg, 4))
print("predicted SDFNet tensors:", [(tuple(W.shape), tuple(b.shape)) for W, b in theta])

# %% [markdown]
# Are these valid SIRENs? Compare each predicted layer with the SIREN init range: first layer
# $U(-1/n, 1/n)$, later layers $U(-\sqrt{6/n}/\omega_0, +\sqrt{6/n}/\omega_0)$. A uniform $U(-c, c)$ has
# standard deviation $c/\sqrt3$ and never exceeds $c$.
#
# The head's output is `bias + W_last @ hidden(z)`, and `hidden(z)` is *not* zero at $z \approx 0$ (the ReLU
# layers have biases). So the predicted weights are the init sample **plus a small perturbation**
# $0.01\,W_\text{last}\,\text{hidden}(0)$, mostly the same for every shape, plus a still smaller latent-dependent part.
# We measure both: the perturbation is ~15–25 % of the init's standard deviation (in quadrature: the
# spread grows by only ~1–8 %), and a few percent of the weights land slightly outside $[-c, c]$. That is still a SIREN
# init in every sense that matters: the sine arguments keep the spread a SIREN of this width has,
# $\sqrt{1 + \omega_0^2/(3n)}$ (the formula of section 1; ≈3.2 for this narrow $n = 32$ network, whose
# bias share $\omega_0 b$ is larger), checked in the last lines of the cell below.

# %%
n_layers = len(theta)
rows = []
for k, (W, b) in enumerate(theta):
    d_in = W.shape[-1]
    c = 1.0 / d_in if k == 0 else math.sqrt(6.0 / d_in) / quick_cfg.omega_0
    sample = fresh.hyper_s.weight_heads[k].out.bias.view(W.shape[1:])   # the init sample in the head's bias
    pert = (W - sample).std().item() / (c / math.sqrt(3))
    spread = (W - W.mean(0, keepdim=True)).abs().max().item()           # differences between shapes
    outside = (W.abs() > c).float().mean().item()
    rows.append(dict(k=k, c=c, wmax=W.abs().max().item(), std_ratio=W.std().item() / (c / math.sqrt(3)),
                     pert=pert, outside=outside, spread=spread))
    print(f"layer {k}: c={c:.4f} max|W|={rows[-1]['wmax']:.4f} std(W)/(c/sqrt3)={rows[-1]['std_ratio']:.3f} "
          f"perturbation/(c/sqrt3)={pert:.3f} outside [-c,c]: {outside:.1%} shape-to-shape {spread:.1e}")

# %%
for r in rows:
    assert abs(r["std_ratio"] - 1) < 0.1, r                # spread like a U(-c, c) sample
    assert r["pert"] < 0.3 and r["outside"] < 0.1, r       # a small perturbation of the init sample
    assert r["wmax"] < 1.5 * r["c"], r                      # nothing far outside the SIREN range
    assert 0 < r["spread"] < 0.1 * r["c"], r                # latents matter, but only slightly at init
with torch.no_grad():
    pts = torch.rand(4, 2048, 3) * 2 - 1
    _, pre_acts = siren_forward_with_stats([(W[:1], b[:1]) for W, b in theta], pts[:1])
    expected = math.sqrt(1 + quick_cfg.omega_0 ** 2 / (3 * quick_cfg.sdf_hidden))   # weights + bias share
    print("sine-argument std per hidden layer:", [round(float(p.std()), 2) for p in pre_acts[1:]],
          f"expected {expected:.2f}")
    assert all(abs(p.std() / expected - 1) < 0.3 for p in pre_acts[1:])   # healthy sine arguments
    assert torch.isfinite(fresh.sdf_with(theta, pts)).all()

# %% [markdown]
# ## 5 · Parameter counts per preset
#
# Where do the parameters go? Each head's last layer maps `hidden` features to `numel` target values, so it
# costs $(h + 1)\cdot\text{numel}$: a 256×256 SIREN weight matrix needs a head with $257 \cdot 65{,}536 \approx
# 16.8$ M parameters. `ifmatch.model.count_parameters` computes the counts from the config without building
# the model (the paper's would take ~0.4 GB), and `describe` prints them.

# %%
counts = {}
for name in ("quick", "cpu", "paper"):
    cfg = config.get_preset(name)
    counts[name] = model.count_parameters(cfg.model, cfg.data.n_train)
    print(model.describe(cfg), "\n")

# %%
fig, ax = plt.subplots(figsize=(6, 2.6))
names = list(counts)
for j, (part, colour) in enumerate((("hyper_s", "C0"), ("hyper_d", "C1"), ("latents", "C2"))):
    left = [sum(counts[n][p] for p in ("hyper_s", "hyper_d", "latents")[:j]) for n in names]
    ax.barh(names, [counts[n][part] for n in names], left=left, color=colour, label=part)
ax.set_xscale("log")
ax.set(xlabel="parameters (log scale; stacked)", title="model size per preset")
ax.legend(fontsize=8, loc="lower right")
fig.tight_layout()
plt.show()

# %% [markdown]
# The counts from the config must agree with a built model; we check that for the small presets (and, in
# full mode, for the paper preset too). The paper preset lands at ~106 M, which is the size of the public
# code's model (latent 512, widths 256, heads `latent -> 256 -> 256 -> numel`); the per-shape SDFNet has only
# ~0.2 M parameters, 0.4 % of Hyper-S.

# %%
check = ("quick", "cpu") if QUICK else ("quick", "cpu", "paper")
for name in check:
    cfg = config.get_preset(name)
    built = model.IFMatchModel(cfg.model, cfg.data.n_train).parameter_counts()
    assert built == counts[name], (name, built, counts[name])
    del built
assert 100e6 < counts["paper"]["total"] < 110e6, counts["paper"]["total"]
assert counts["quick"]["total"] < counts["cpu"]["total"] < counts["paper"]["total"]
assert counts["paper"]["sdfnet_per_shape"] < 0.01 * counts["paper"]["hyper_s"]

# %% [markdown]
# ## 6 · The auto-decoder in miniature: two latents, two bodies
#
# An **auto-decoder** (DeepSDF) has no encoder: each training shape's latent code is a free parameter,
# optimised by back-propagation together with the decoder. Here the decoder is Hyper-S + SDFNet. We take
# two bodies (two poses and body shapes), a tiny hypernetwork (`quick` preset's model, widths 32 or 64), and
# fit both latents and the hypernetwork with L_SDF plus the latent prior $\lambda\|\alpha\|^2$
# (`losses.latent_loss`, weight from `LossConfig.latent`). Only the SDF branch is trained.
#
# Both latents start almost equal ($N(0, 0.01^2)$), so at step 0 the two bodies get almost the same SIREN.
# If the auto-decoder works, each latent ends up describing *its own* body: its SDF error on its own body is
# small and on the other body large.

# %%
ad_cfg = dataclasses.replace(quick_cfg, sdf_hidden=S["ad_hidden"], hyper_hidden=S["ad_hidden"])
torch.manual_seed(SEED)
ad = model.IFMatchModel(ad_cfg, n_shapes=2)
ad_opt = torch.optim.Adam([
    {"params": [p for n, p in ad.named_parameters() if not n.startswith("latents")], "lr": 1e-4},
    {"params": ad.latents.parameters(), "lr": 1e-3},
])
ts_both = [as_tensors(s) for s in samples]
print(model.describe(ad_cfg, 2))


def cross_errors(m):
    """errors[a, b] = mean |f_a - sigma_b| over body b's near-surface samples, f_a from latent a."""
    with torch.no_grad():
        zz = m.latent(torch.arange(2))
        return np.array([[(m.sdf(zz[a:a + 1], t["volume_points"][None, :n_near]) - t["volume_sdf"][:n_near])
                          .abs().mean().item() for t in ts_both] for a in range(2)])


err_before = cross_errors(ad)

# %%
gen = np.random.default_rng(SEED)
ad_hist, t0 = [], time.perf_counter()
for step in range(S["ad_steps"]):
    batch = [sdf_batch(t, S["batch_surface"] // 2, S["batch_volume"] // 2, gen) for t in ts_both]
    x, gt, on, nrm = (torch.stack(a) for a in zip(*batch))       # (2, N, ...): one row per body
    z = ad.latent(torch.arange(2))
    terms, loss = sdf_loss(lambda p: ad.sdf(z, p), x, gt, on, nrm)
    loss = loss + lcfg.latent * losses.latent_loss(z)
    ad_opt.zero_grad()
    loss.backward()
    ad_opt.step()
    ad_hist.append(loss.item())
err_after = cross_errors(ad)
print(f"{S['ad_steps']} steps in {time.perf_counter() - t0:.1f} s; loss {np.mean(ad_hist[:10]):.1f} -> "
      f"{np.mean(ad_hist[-20:]):.1f}")
print("mean |f_latent_a - sigma_body_b| (rows: latent a, columns: body b)")
print("before:\n", err_before.round(4), "\nafter:\n", err_after.round(4))

# %% [markdown]
# Rows are latents, columns are bodies. Before training all four entries are similar (both latents give the
# same generic SIREN). After training the diagonal (each latent on its own body) is small and the
# off-diagonal is several times larger: the latent codes have become the only thing that tells the two
# reconstructions apart. Slices of the two decoded SDFs make it visible.

# %%
with torch.no_grad():
    z_fit = ad.latent(torch.arange(2))


def decoded_fn(a):
    """Body a's SDF as decoded from latent a: (M, 3) -> (M,)."""
    def fn(P):
        with torch.no_grad():
            return ad.sdf(z_fit[a:a + 1], torch.as_tensor(P, dtype=torch.float32)[None])[0]
    return fn


def true_fn(a):
    return lambda P: sdf.signed_distance(P, samples[a]["vertices"].astype(np.float64), samples[a]["faces"])


# %%
fig, axes = plt.subplots(1, 2, figsize=(9, 4))
uv = np.linspace(-1, 1, 96)
for a, ax in enumerate(axes):
    plots.plot_sdf_slice(decoded_fn(a), ax=ax, axis="z", value=Z_CUT, resolution=96,
                         title=f"latent {a}: decoded SDF")
    true_grid = plots.sdf_slice_grid(true_fn(a), axis="z", value=Z_CUT, resolution=96)[0]
    ax.contour(uv, uv, true_grid, levels=[0.0], colors="lime", linewidths=0.9)
fig.suptitle("black: decoded zero level set; green: the true body", fontsize=9)
fig.tight_layout()
fig.savefig(OUT / "auto_decoder.png", dpi=90)
plt.show()

# %%
assert np.mean(ad_hist[-20:]) < 0.5 * np.mean(ad_hist[:10])            # the loss fell
assert np.all(np.diag(err_after) < 0.5 * np.diag(err_before))          # both bodies reconstructed
assert np.all(np.diag(err_after) < 0.03)
off = err_after[[0, 1], [1, 0]]
assert np.all(off > 2.0 * np.diag(err_after)), err_after               # each latent fits *its* body

# %% [markdown]
# ## Summary
# * A SIREN's sines need SIREN's initialisation: weights $U(\pm\sqrt{6/n}/\omega_0)$ keep the sine arguments at a
#   constant spread through depth; PyTorch's default makes the function noise with gradients ~$10^7$, a
#   too-small init collapses it to a constant.
# * One SIREN fits one body's SDF with the four terms of L_SDF (Eq. 7) in a few hundred steps; the eikonal
#   residual is small near the surface, signs are right, and marching cubes recovers the body.
# * A hypernetwork predicts every weight of the SIREN from a latent; initialising each head's last bias with a
#   SIREN init sample makes a fresh `IFMatchModel` a valid SIREN for every shape.
# * Almost all parameters sit in the heads' last layers ((hidden + 1) × numel): ~0.1 M (quick), ~3 M (cpu),
#   ~106 M (paper), for a per-shape SDFNet of only ~0.2 M.
# * In the auto-decoder the latent codes are free parameters: two codes fitted with one decoder reconstruct
#   two different bodies, each code its own.
#
# ## Exercises
# 1. Change $\omega_0$ in section 1 to 1 and to 100 while keeping `siren_init_`'s bound. What happens to the
#    first layer's spread, and to the function along the line?
# 2. Switch off one L_SDF term at a time in section 2 (set its weight to 0 in `SDF_WEIGHTS`) and look at the
#    slice: which term removes the spurious zero crossings far from the body?
# 3. In section 4, draw the latents with standard deviation 1 instead of 0.01. Do the predicted weights stay
#    inside the SIREN range? Why does the model initialise latents so small?
# 4. In section 6, fit four bodies with the same tiny hypernetwork. How does the diagonal error grow with
#    the number of shapes at a fixed width?
#
# **Next:** notebook 03 explains the Signed Distance Regularisation (SDR): how the SDF of a *deformed* point is
# estimated by RBF interpolation, and why it keeps off-surface points at their signed distance.
