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
# # 03 · Signed Distance Regularisation: RBF-interpolated SDFs and why off-surface points keep their distance
#
# **Paper:** §3 "DeFieldNet", *Signed Distance Regularization* (Eq. 2: the kernel matrix, Eq. 3: the
# interpolated SDF, Eq. 4: the clamped loss L_SDR) and supplementary §1 with its Figure 1 (a point near the
# template surface must keep its signed distance after the deformation).
#
# On-surface points of the template have ground-truth images (L_surf, Eq. 1). Points *off* the surface have
# none: nothing says where a point 3 cm outside the template's elbow should go. SDR asks for the one thing we
# can say: it should land 3 cm outside the target's elbow, $\sigma_{\mathcal T}(t) \approx \sigma_{\mathcal S}(t + D(t))$.
# The target's SDF is only known at its preprocessed samples, so $\sigma_{\mathcal S}$ at the moving point
# $t + D(t)$ is estimated by **radial basis function (RBF) interpolation** of its nearest samples, which is
# differentiable in the point, so gradients reach the deformation field.
#
# ## Learning goals
# After this notebook you can
# 1. build the RBF kernel matrix $\Phi$ of Eq. 2 by hand for one query, solve Eq. 3, and match
#    `ifmatch.sdr.rbf_interpolate`;
# 2. interpolate an SDF from scattered samples in 2-D (a circle) and 3-D (a sphere, `ifmatch.sdr.interpolated_sdf`)
#    and judge the error against the nearest-sample value;
# 3. explain the clamp of Eq. 4 (`clamp_sdf`, $\eta$) and the kernel choice (the paper's multiquadric
#    $\sqrt{\varepsilon_0 + r^2}$ versus the public code's linear $r$, and the role of $\varepsilon_0$), with
#    interactive sliders;
# 4. explain when $\Phi$ is singular or ill-conditioned and what the library does then
#    (`info["n_ill_conditioned"]`);
# 5. show on a toy 2-D pair (a circle deformed into an ellipse) that a deformation field fitted with SDR keeps
#    near-surface points at their signed distance, and one fitted with on-surface supervision alone does not.
#
# **Prerequisites:** notebook 00 (the pipeline); notebook 02 is not needed.
#
# ## Runtime
# * **quick** (the default: `IFMATCH_MODE` unset or `quick`; what the tests run): a few thousand samples per
#   shape, two 300-step fits of a tiny MLP; about 40–60 s on 2 CPU cores.
# * **full** (opt-in: `IFMATCH_MODE=full`): denser samples and 1,500-step fits; about 1-2 min on 2 CPU cores (it
#   used 1 min of CPU time, and took 9 min on the shared machine under a load average of 7-10). No GPU needed.
#
# ## What is simplified
# * 2-D shapes with exact (circle) or numerically exact (ellipse) SDFs instead of bodies, so that every error
#   can be measured against the truth. The library's functions work on 3-D points; 2-D points are simply
#   3-D points with $z = 0$ (the kernel depends only on distances).
# * The deformation field is a small ReLU MLP trained directly, not DeFieldNet driven by a hypernetwork
#   (notebook 02); only L_surf and L_SDR are used (no L_smooth, L_vol).
#
# ## Contents
# 1. Eqs. 2–3 by hand for one query point
# 2. Interpolating a 2-D SDF from scattered samples
# 3. A sphere in 3-D with `interpolated_sdf`: values and gradients
# 4. The clamp and the kernel, interactively
# 5. The singularity guard
# 6. SDR on a toy pair: circle → ellipse, with and without L_SDR (supplementary Fig. 1)

# %%
import logging
import os
import time
from pathlib import Path

import ipywidgets as widgets
import matplotlib.pyplot as plt
import numpy as np
import torch
from IPython.display import display
from scipy.spatial import cKDTree

import ifmatch
from ifmatch.threads import configure_threads
from ifmatch import config, losses, sdr
from ifmatch.data import sampling

print(ifmatch.mode.banner())
QUICK = ifmatch.mode.is_quick()
print("torch threads:", configure_threads())  # 1 unless IFMATCH_THREADS says otherwise: docs/threads.md

# %% [markdown]
# All sizes in one cell; the notebook owns its seeds. The sampling mimics `ifmatch.data.sampling`: most samples
# are surface points pushed off by Gaussian noise of two scales (DeepSDF's), a few are uniform in the square.

# %%
SEED = 0
S = dict(
    n_near=3_000 if QUICK else 12_000, n_uniform=300 if QUICK else 1_200,
    sigmas=(0.02, 0.07),                   # 2-D analogue of sampling.SIGMAS (two Gaussian scales)
    n_sphere=20_000 if QUICK else 100_000,  # 3-D sphere samples
    fit_steps=300 if QUICK else 1_500, batch=256,
)
K = config.LossConfig().sdr_k          # neighbours per query (paper / upstream: 8)
EPS0 = sdr.DEFAULT_EPS0                # the library's multiquadric shift (squared length), 1e-2
OUT = Path("../out/notebooks/03_sdr_intuition")
OUT.mkdir(parents=True, exist_ok=True)
rng = np.random.default_rng(SEED)
torch.manual_seed(SEED)
print(S, "K =", K, "eps0 =", EPS0)

# %%
R = 0.5                                           # the template circle's radius


def circle_sdf(P):
    """Exact SDF of the circle |p| = R in the z = 0 plane (negative inside); P (M, 2) or (M, 3)."""
    return np.linalg.norm(P[:, :2], axis=1) - R


def to3d(P2):
    """(M, 2) -> (M, 3) with z = 0: 2-D points as the library's 3-D points."""
    return np.column_stack([P2, np.zeros(len(P2))])


def near_curve_samples(curve, n, sigmas, rng):
    """n points of the dense polyline `curve` (M, 2) moved by isotropic Gaussian noise, half per sigma."""
    base = curve[rng.integers(0, len(curve), n)]
    return base + rng.standard_normal((n, 2)) * np.repeat(sigmas, [n - n // 2, n // 2])[:, None]


theta = np.linspace(0, 2 * np.pi, 40_000, endpoint=False)
circle = R * np.column_stack([np.cos(theta), np.sin(theta)])
P_circ = np.vstack([near_curve_samples(circle, S["n_near"], S["sigmas"], rng),
                    rng.uniform(-1, 1, (S["n_uniform"], 2))])
sig_circ = circle_sdf(P_circ)
print(f"{len(P_circ)} samples, SDF range [{sig_circ.min():.2f}, {sig_circ.max():.2f}]")

# %% [markdown]
# ## 1 · Eqs. 2–3 by hand for one query point
#
# For a query $\hat x$ take its $K$ nearest samples $p_1..p_K$ with known SDF values $\Delta = (\sigma_1..\sigma_K)$.
# Eq. 2 builds the $K\times K$ kernel matrix $\Phi_{ij} = \varphi(\|p_i - p_j\|) = \sqrt{\varepsilon_0 + \|p_i - p_j\|^2}$;
# Eq. 3 solves $\Phi w = \Delta$ and evaluates $\hat\sigma(\hat x) = \sum_k w_k\, \varphi(\|\hat x - p_k\|)$.
# By construction the interpolant reproduces every $\sigma_k$ at its own $p_k$; between them it is a smooth
# combination of "cones with rounded tips" (the multiquadric).

# %%
x_hat = np.array([0.33, 0.41])                        # a query near the circle (|x| - R = 0.026)
tree = cKDTree(P_circ)
_, nn = tree.query(x_hat, k=K)
p, delta = P_circ[nn], sig_circ[nn]                  # (K, 2) centres, (K,) their SDF values

Phi = np.sqrt(EPS0 + ((p[:, None, :] - p[None, :, :]) ** 2).sum(-1))       # Eq. 2, (K, K)
w = np.linalg.solve(Phi, delta)
phi_x = np.sqrt(EPS0 + ((x_hat - p) ** 2).sum(-1))                        # (K,)
sigma_by_hand = phi_x @ w                                                   # Eq. 3
print("Phi is symmetric:", np.allclose(Phi, Phi.T), " cond(Phi) =", f"{np.linalg.cond(Phi, 1):.2e}")
print(f"by hand {sigma_by_hand:.6f}   exact {circle_sdf(x_hat[None])[0]:.6f}   nearest sample {delta[0]:.6f}")

# %% [markdown]
# The library does the same for a whole batch of queries, each with its own $K$ centres, in float64, and
# returns an `info` dict that we will need in section 5. Shapes: query `(B, N, 3)`, centres `(B, N, K, 3)`,
# values `(B, N, K)`.

# %%
q_t = torch.tensor(to3d(x_hat[None]))[None]                  # (1, 1, 3)
c_t = torch.tensor(to3d(p))[None, None]                        # (1, 1, K, 3)
v_t = torch.tensor(delta)[None, None]                          # (1, 1, K)
sigma_lib, info = sdr.rbf_interpolate(q_t, c_t, v_t, kind="multiquadric", eps0=EPS0)
print(f"library {sigma_lib.item():.6f}; info: n_ill_conditioned={info['n_ill_conditioned']}, "
      f"max_cond={info['max_cond']:.2e}")

# %%
assert abs(sigma_lib.item() - sigma_by_hand) < 1e-9                      # the library = Eqs. 2-3
assert np.allclose(Phi @ w, delta)                                       # it interpolates the samples
exact = circle_sdf(x_hat[None])[0]
assert abs(sigma_by_hand - exact) < abs(delta[0] - exact)                # better than the nearest sample

# %% [markdown]
# ## 2 · Interpolating a 2-D SDF from scattered samples
#
# Now every point of a grid is a query (`sdr.interpolated_sdf` finds the neighbours with a k-d tree,
# gathers them and calls `rbf_interpolate`; training's L_SDR and stage 1 of inference call this same
# function). We compare with the simplest alternative, the value of the nearest sample, whose error is of the
# order of the sample spacing.

# %%
g = np.linspace(-1, 1, 121 if QUICK else 241)
GX, GY = np.meshgrid(g, g)
grid2 = np.column_stack([GX.ravel(), GY.ravel()])
P_circ_t = torch.tensor(to3d(P_circ), dtype=torch.float32)[None]
sig_circ_t = torch.tensor(sig_circ, dtype=torch.float32)[None]
q_grid = torch.tensor(to3d(grid2), dtype=torch.float32)[None]
sigma_grid, info_grid = sdr.interpolated_sdf(q_grid, P_circ_t, sig_circ_t, k=K, eps0=EPS0)
err_rbf = np.abs(sigma_grid[0].numpy() - circle_sdf(grid2))
err_nn = np.abs(sig_circ[tree.query(grid2)[1]] - circle_sdf(grid2))
band = np.abs(circle_sdf(grid2)) < 0.1                          # the band SDR cares about (eta = 0.1)
print(f"|error| in the band |sigma| < 0.1: RBF mean {err_rbf[band].mean():.2e}, "
      f"nearest sample {err_nn[band].mean():.2e}; ill-conditioned systems: {info_grid['n_ill_conditioned']}")

# %%
fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
axes[0].scatter(P_circ[:, 0], P_circ[:, 1], c=sig_circ, s=1, cmap="RdBu", vmin=-0.3, vmax=0.3)
axes[0].set_title("samples, coloured by SDF")
im = axes[1].imshow(sigma_grid[0].numpy().reshape(GX.shape), origin="lower", extent=(-1, 1, -1, 1),
                    cmap="RdBu", vmin=-0.5, vmax=0.5)
axes[1].contour(GX, GY, sigma_grid[0].numpy().reshape(GX.shape), levels=[-0.1, 0, 0.1], colors="k",
                linewidths=[0.5, 1.2, 0.5])
axes[1].set_title("RBF-interpolated SDF (levels -0.1, 0, 0.1)")
fig.colorbar(im, ax=axes[1], shrink=0.8)
im = axes[2].imshow(np.log10(err_rbf + 1e-8).reshape(GX.shape), origin="lower", extent=(-1, 1, -1, 1),
                    cmap="magma", vmin=-6, vmax=-1)
axes[2].set_title("log10 |RBF error|")
fig.colorbar(im, ax=axes[2], shrink=0.8)
for ax in axes:
    ax.set_aspect("equal")
fig.tight_layout()
fig.savefig(OUT / "rbf_2d.png", dpi=90)
plt.show()

# %% [markdown]
# Near the circle, where the samples are dense, the interpolated SDF is accurate to ~$10^{-4}$ or better; far
# from it (sparse uniform samples) the error grows. That is fine: SDR only uses the band $|\sigma| < \eta$,
# which is exactly where the preprocessing puts most of its samples.

# %%
assert err_rbf[band].mean() < 0.2 * err_nn[band].mean()           # much better than the nearest sample
assert err_rbf[band].mean() < 2e-3
assert np.all(np.sign(sigma_grid[0].numpy()[band & (np.abs(circle_sdf(grid2)) > 0.02)])
              == np.sign(circle_sdf(grid2)[band & (np.abs(circle_sdf(grid2)) > 0.02)]))

# %% [markdown]
# ## 3 · A sphere in 3-D with `interpolated_sdf`: values and gradients
#
# The same in 3-D, on a sphere of radius 0.5 sampled like a preprocessed shape (the two Gaussian scales of
# `ifmatch.data.sampling.SIGMAS`). Because $\hat\sigma$ is a differentiable function of the query, autograd gives
# its gradient, which for an SDF should be the outward unit normal $x/\|x\|$: this gradient is what pulls the
# deformed points of DeFieldNet onto the right level set.

# %%
u = rng.standard_normal((S["n_sphere"], 3))
u /= np.linalg.norm(u, axis=1, keepdims=True)
scales = np.repeat(sampling.SIGMAS, [S["n_sphere"] - S["n_sphere"] // 2, S["n_sphere"] // 2])
P_sph = 0.5 * u + rng.standard_normal((S["n_sphere"], 3)) * scales[:, None]
sig_sph = np.linalg.norm(P_sph, axis=1) - 0.5
v = rng.standard_normal((2000, 3))
v /= np.linalg.norm(v, axis=1, keepdims=True)
Q_sph = v * (0.5 + rng.uniform(-0.1, 0.1, (2000, 1)))          # queries within 0.1 of the sphere
q = torch.tensor(Q_sph, dtype=torch.float32)[None].requires_grad_()
sigma_sph, info_sph = sdr.interpolated_sdf(q, torch.tensor(P_sph, dtype=torch.float32)[None],
                                           torch.tensor(sig_sph, dtype=torch.float32)[None], k=K, eps0=EPS0)
grad = losses.spatial_gradient(sigma_sph, q, create_graph=False)[0]
err_sph = np.abs(sigma_sph[0].detach().numpy() - (np.linalg.norm(Q_sph, axis=1) - 0.5))
cosang = (torch.nn.functional.normalize(grad, dim=-1) * torch.tensor(v, dtype=torch.float32)).sum(-1)
angle = np.degrees(np.arccos(cosang.clamp(-1, 1).numpy()))
print(f"sphere: mean |error| {err_sph.mean():.2e}, max {err_sph.max():.2e}; gradient angle to the normal: "
      f"median {np.median(angle):.2f} deg, |grad| median {grad.norm(dim=-1).median():.3f}; "
      f"ill-conditioned {info_sph['n_ill_conditioned']} of {info_sph['n_systems']}")

# %%
assert err_sph.mean() < 5e-3
assert np.median(angle) < 5.0                                  # gradient ~ outward normal
assert abs(grad.norm(dim=-1).median() - 1) < 0.1               # and ~ unit length (an SDF)

# %% [markdown]
# ## 4 · The clamp and the kernel, interactively
#
# **The clamp (Eq. 4).** $\mathcal L_{SDR} = \sum_i \big|\mathrm{clamp}(\sigma_{t_i}, \eta) - \mathrm{clamp}(\hat\sigma_{\hat x_i}, \eta)\big|$
# with $\mathrm{clamp}(x, \eta) = \min(\eta, \max(-\eta, x))$ (`sdr.clamp_sdf`; `sdr.sdr_loss` is its mean).
# Two points that are both farther than $\eta$ from their surfaces (on the same side) cost nothing, whatever their
# distances: a large non-rigid deformation may legitimately change the SDF far away (think of the space between
# the legs), and only a band of width $\eta$ around the surface is asked to keep its distance. The paper uses
# $\eta = 0.1$ for shapes in the unit sphere.
#
# **The kernel.** The paper uses the shifted multiquadric $\sqrt{\varepsilon_0 + r^2}$; the public code uses the
# linear $\varphi(r) = r$ (the $\varepsilon_0 \to 0$ limit). $\varepsilon_0$ is a *squared length*: with
# $\varepsilon_0 \ll$ (neighbourhood radius)² the kernel is a sharp cone and the interpolant has kinks at the
# samples; with $\varepsilon_0 \gg$ (radius)² it approaches the flat, polynomial limit, which is more accurate
# but makes $\Phi$ nearly singular (its condition number explodes). The library's default $10^{-2}$ was
# measured on the body data (see `ifmatch/sdr.py`).
#
# The sliders below redraw two panels: left, the SDF along the line $y = 0$ through the circle and its clamp
# at $\eta$; right, the interpolation error along the same line for the chosen kernel and $\varepsilon_0$,
# with the mean error in the band, the worst condition number and the number of ill-conditioned systems in
# the title. The callback also *returns* these numbers (`ui.result`), which the test cell below uses.

# %%
class warnings_quiet:
    """Silence the library's ill-conditioning warning inside a block (we show the count instead)."""
    def __enter__(self):
        self.logger = logging.getLogger("ifmatch.sdr")
        self.level = self.logger.level
        self.logger.setLevel(logging.ERROR)

    def __exit__(self, *exc):
        self.logger.setLevel(self.level)


line = np.column_stack([np.linspace(-1, 1, 801), np.zeros(801)])
line_t = torch.tensor(to3d(line), dtype=torch.float32)[None]
line_band = np.abs(circle_sdf(line)) < 0.1


def interpolation_report(kind, eps0, queries=line_t):
    """Interpolate the circle's SDF at `queries` (1, N, 3) with the given kernel: (values, info)."""
    s, inf = sdr.interpolated_sdf(queries, P_circ_t, sig_circ_t, k=K, kind=kind, eps0=eps0)
    return s[0].numpy(), inf


# %%
def redraw(eta=0.1, log10_eps0=float(np.log10(EPS0)), kernel="multiquadric"):
    eps0 = 10.0 ** log10_eps0
    exact_line = circle_sdf(line)
    clamped = sdr.clamp_sdf(torch.tensor(exact_line), eta).numpy()
    with warnings_quiet():
        s_line, inf = interpolation_report(kernel, eps0)
    err = np.abs(s_line - exact_line)
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.2))
    axes[0].plot(line[:, 0], exact_line, "k", lw=1, label="σ (exact)")
    axes[0].plot(line[:, 0], clamped, "C3", lw=2, label=f"clamp(σ, η={eta:.2f})")
    axes[0].axhspan(-eta, eta, color="C3", alpha=0.08)
    axes[0].set(xlabel="x (y = 0)", title="the clamp of Eq. 4: only the band |σ| < η matters")
    axes[0].legend(fontsize=8)
    axes[1].semilogy(line[:, 0], err + 1e-10, lw=0.8)
    axes[1].set(xlabel="x (y = 0)", ylabel="|interpolated - exact|", ylim=(1e-8, 1),
                title=f"{kernel}, eps0={eps0:.0e}: band mean {err[line_band].mean():.1e}, "
                      f"cond {inf['max_cond']:.0e}, ill {inf['n_ill_conditioned']}")
    axes[1].title.set_fontsize(8)
    fig.tight_layout()
    plt.show()
    return {"eta": eta, "eps0": eps0, "kernel": kernel, "clamp_max": float(np.abs(clamped).max()),
            "band_error": float(err[line_band].mean()), "max_cond": inf["max_cond"],
            "n_ill_conditioned": inf["n_ill_conditioned"]}


# %%
eta_slider = widgets.FloatSlider(value=0.1, min=0.02, max=0.4, step=0.01, description="eta")
eps_slider = widgets.FloatSlider(value=float(np.log10(EPS0)), min=-6.0, max=0.0, step=0.5,
                                 description="log10 eps0")
kernel_dd = widgets.Dropdown(options=["multiquadric", "linear"], value="multiquadric", description="kernel")
ui = widgets.interactive(redraw, eta=eta_slider, log10_eps0=eps_slider, kernel=kernel_dd)
display(ui)

# %% [markdown]
# Try it: move $\eta$ and watch the flat parts of the red curve; switch to the linear kernel and see the error
# rise by an order of magnitude or more; push $\log_{10}\varepsilon_0$ to 0 and watch the condition number.
#
# The cell below drives the same widgets from code (setting `.value` runs the callback exactly as dragging
# the slider does) and checks what the text claims.

# %%
results = {}
eta_slider.value = 0.05                       # each assignment changes a value, so the callback runs
results["eta 0.05"] = ui.result
kernel_dd.value = "linear"
results["linear"] = ui.result
kernel_dd.value = "multiquadric"
results["mq 1e-2"] = ui.result
eps_slider.value = 0.0
results["mq 1e0"] = ui.result
eps_slider.value = -2.0                       # back to the default
for k, r in results.items():
    print(f"{k:9s} band error {r['band_error']:.2e}  max cond {r['max_cond']:.1e}  ill {r['n_ill_conditioned']}")

# %%
assert abs(results["eta 0.05"]["clamp_max"] - 0.05) < 1e-9                # the clamp caps |sigma| at eta
assert results["linear"]["band_error"] > 5 * results["mq 1e-2"]["band_error"]   # linear is much coarser
assert results["mq 1e0"]["max_cond"] > 1e3 * results["mq 1e-2"]["max_cond"] or \
    results["mq 1e0"]["n_ill_conditioned"] > results["mq 1e-2"]["n_ill_conditioned"]   # flat limit: ill-posed

# %% [markdown]
# ## 5 · The singularity guard
#
# Eq. 3 needs $\Phi^{-1}$. The supplementary argues invertibility from the positivity of $\varphi$, but positive
# entries do not make a matrix invertible: $\begin{pmatrix}1&1\\1&1\end{pmatrix}$ is positive and singular, and
# it is exactly what two **duplicated** samples produce (two equal rows). The right statement is Micchelli's
# theorem: for **distinct** centres the multiquadric (and the linear) kernel matrix is non-singular. Distinct is
# not enough in floating point, though: nearly coincident samples, or a large $\varepsilon_0$ (the flat limit
# above), give condition numbers beyond what even float64 can solve reliably.
#
# `rbf_interpolate` therefore computes the 1-norm condition number of every system. A system that is singular,
# non-finite or above `max_cond` (default $10^{12}$) is **counted** in `info["n_ill_conditioned"]`, flagged in
# `info["ill_conditioned"]`, logged as a warning, and solved by a fallback: `"pinv"` (default) drops the
# eigenvalues below $\lambda_{max}/\text{max\_cond}$ (a minimum-norm least-squares solution, still
# differentiable in the query) or `"nearest"` takes the nearest centre's value. Training logs the count, so
# a data problem (duplicated samples) shows up instead of silently producing garbage.
#
# We duplicate one centre of the query of section 1 and look.

# %%
p_dup = p.copy()
p_dup[1] = p_dup[0]                                   # two identical samples: Phi has two equal rows
delta_dup = delta.copy()
delta_dup[1] = delta_dup[0]
c_dup = torch.tensor(to3d(p_dup))[None, None]
v_dup = torch.tensor(delta_dup)[None, None]
Phi_dup = np.sqrt(EPS0 + ((p_dup[:, None] - p_dup[None]) ** 2).sum(-1))
print("rank of Phi with a duplicate:", np.linalg.matrix_rank(Phi_dup), "of", K)
guard = {}
for fb in ("pinv", "nearest"):
    s_fb, info_fb = sdr.rbf_interpolate(q_t, c_dup, v_dup, eps0=EPS0, fallback=fb)
    guard[fb] = (s_fb.item(), info_fb)
    print(f"fallback {fb:7s}: sigma_hat {s_fb.item():.6f}  n_ill_conditioned {info_fb['n_ill_conditioned']} "
          f"(exact {exact:.6f})")

# %% [markdown]
# The warning above is the library's log line. Both fallbacks return a finite value; `pinv` is close to the
# interpolant without the duplicate (the duplicate carries no new information), `nearest` to the nearest
# sample. The flagged mask tells which systems took the fallback. Finally, a well-separated neighbourhood with
# a huge $\varepsilon_0$ shows the *other* route to the guard: nothing is duplicated, yet the system is too
# ill-conditioned to trust.

# %%
with warnings_quiet():
    _, info_flat = sdr.rbf_interpolate(q_t, c_t, v_t, eps0=10.0)
print(f"eps0 = 10: n_ill_conditioned {info_flat['n_ill_conditioned']} (condition beyond {sdr.DEFAULT_MAX_COND:.0e})")

# %%
for fb, (val, inf) in guard.items():
    assert inf["n_ill_conditioned"] == 1 and bool(inf["ill_conditioned"].all()) and np.isfinite(val)
assert abs(guard["pinv"][0] - sigma_by_hand) < 1e-3            # duplicate adds nothing: same answer
assert guard["nearest"][0] == delta[0]
assert info["n_ill_conditioned"] == 0 and info_flat["n_ill_conditioned"] == 1

# %% [markdown]
# ## 6 · SDR on a toy pair: circle → ellipse (supplementary Fig. 1)
#
# **Template:** the circle of radius 0.5. **Target:** the ellipse with semi-axes $a = 0.7$, $b = 0.35$. The
# ground-truth correspondence on the surface maps the template point at angle $\alpha$ to
# $(a\cos\alpha, b\sin\alpha)$. The target's SDF samples come from a numerically exact ellipse SDF: the
# distance to a 40,000-point polyline (error $\ll 10^{-5}$), negative inside.
#
# We fit a small ReLU MLP displacement field $D$, $\hat x = t + D(t)$, twice:
# * **surface only:** $\Lambda_2\,\mathcal L_{surf}$ on template surface points (`losses.surface_loss`);
# * **with SDR:** plus $\Lambda_3\,\mathcal L_{SDR}$ on template near-surface samples $t$ with their exact SDF
#   $\sigma_t$: the deformed points are interpolated in the target's samples (`sdr.interpolated_sdf` with a
#   prebuilt `sdr.KnnIndex`) and compared with `sdr.sdr_loss`, clamp $\eta = 0.1$.
#
# On the surface both fits are supervised; off the surface only SDR says anything. The measure of success is
# the **SDF-preservation error** of held-out near-surface template points, $|\sigma_{\mathcal S}(t + D(t)) - \sigma_{\mathcal T}(t)|$,
# computed with the exact ellipse SDF (not the interpolant being trained).
#
# The weights: $\Lambda_2 = 500$ as in the paper; for $\Lambda_3$ we use the same 500 rather than the
# paper's 50, so that the effect shows within a few hundred steps (with 50 it is smaller, in the same
# direction: exercise 3). The neighbourhoods of these 2-D samples are denser than the body's, so we use
# $\varepsilon_0 = 10^{-3}$ to stay away from the flat limit (section 4; the guard counts are printed).

# %%
A, B = 0.7, 0.35
ellipse = np.column_stack([A * np.cos(theta), B * np.sin(theta)])
ellipse_tree = cKDTree(ellipse)


def ellipse_sdf(P):
    """Numerically exact SDF of the ellipse (x/A)^2 + (y/B)^2 = 1, negative inside; P (M, 2)."""
    d = ellipse_tree.query(P[:, :2])[0]
    return np.where((P[:, 0] / A) ** 2 + (P[:, 1] / B) ** 2 < 1, -d, d)


P_ell = np.vstack([near_curve_samples(ellipse, S["n_near"], S["sigmas"], rng),
                   rng.uniform(-1, 1, (S["n_uniform"], 2))])
tgt_points = torch.tensor(to3d(P_ell), dtype=torch.float32)[None]
tgt_sdf = torch.tensor(ellipse_sdf(P_ell), dtype=torch.float32)[None]
tgt_knn = sdr.KnnIndex(tgt_points)                       # built once, queried every step
EPS0_TOY, ETA = 1e-3, 0.1
W_SURF, W_SDR = config.LossConfig().surf, 500.0

# %%
def template_surface(n, g):
    """n template surface points and their ground-truth images on the ellipse, as tensors (n, 2)."""
    a = g.uniform(0, 2 * np.pi, n)
    t = R * np.column_stack([np.cos(a), np.sin(a)])
    return torch.tensor(t, dtype=torch.float32), torch.tensor(np.column_stack([A * np.cos(a), B * np.sin(a)]),
                                                              dtype=torch.float32)


def make_field(seed=SEED):
    """A small ReLU MLP 2 -> 64 -> 64 -> 2: the displacement D(t)."""
    torch.manual_seed(seed)
    return torch.nn.Sequential(torch.nn.Linear(2, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64),
                               torch.nn.ReLU(), torch.nn.Linear(64, 2))


def pad3(x):
    """(N, 2) -> (1, N, 3): the library's (B, N, 3) layout."""
    return torch.nn.functional.pad(x, (0, 1))[None]


# %%
def fit_field(use_sdr, steps=S["fit_steps"], batch=S["batch"]):
    field, g = make_field(), np.random.default_rng(SEED + 1)
    opt = torch.optim.Adam(field.parameters(), lr=1e-3)
    log = {"loss": [], "n_ill": 0, "n_systems": 0}
    for _ in range(steps):
        t_s, x_s = template_surface(batch, g)
        loss = W_SURF * losses.surface_loss(pad3(t_s + field(t_s)), pad3(x_s))
        if use_sdr:
            t_v = near_curve_samples(circle, 2 * batch, S["sigmas"], g)
            sigma_t = torch.tensor(circle_sdf(t_v), dtype=torch.float32)[None]
            t_v = torch.tensor(t_v, dtype=torch.float32)
            with warnings_quiet():
                sigma_hat, inf = sdr.interpolated_sdf(pad3(t_v + field(t_v)), tgt_points, tgt_sdf, k=K,
                                                      eps0=EPS0_TOY, knn=tgt_knn)
            loss = loss + W_SDR * sdr.sdr_loss(sigma_t, sigma_hat, ETA)
            log["n_ill"] += inf["n_ill_conditioned"]
            log["n_systems"] += inf["n_systems"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        log["loss"].append(loss.item())
    return field, log


# %%
t0 = time.perf_counter()
field_surf, log_surf = fit_field(use_sdr=False)
field_sdr, log_sdr = fit_field(use_sdr=True)
print(f"two fits of {S['fit_steps']} steps in {time.perf_counter() - t0:.1f} s; ill-conditioned RBF systems "
      f"during the SDR fit: {log_sdr['n_ill']} of {log_sdr['n_systems']}")

# %% [markdown]
# Evaluation on held-out template points: surface points (is the supervised part learnt?) and near-surface
# points within $\eta$ of the circle (is their signed distance kept?).

# %%
g_eval = np.random.default_rng(SEED + 2)
t_eval_s, x_eval_s = template_surface(2000, g_eval)
t_eval_v = near_curve_samples(circle, 6000, (0.02, 0.05), g_eval)
t_eval_v = t_eval_v[np.abs(circle_sdf(t_eval_v)) < ETA]
preservation = {}
for name, field in (("surface only", field_surf), ("with SDR", field_sdr)):
    with torch.no_grad():
        surf_err = (t_eval_s + field(t_eval_s) - x_eval_s).norm(dim=-1).mean().item()
        x_hat_v = (torch.tensor(t_eval_v, dtype=torch.float32)
                   + field(torch.tensor(t_eval_v, dtype=torch.float32))).numpy()
    preservation[name] = np.abs(ellipse_sdf(x_hat_v) - circle_sdf(t_eval_v))
    print(f"{name:12s}: on-surface error {surf_err:.4f}; SDF-preservation error of near-surface points "
          f"mean {preservation[name].mean():.4f}, 90th percentile {np.quantile(preservation[name], 0.9):.4f}")
    preservation[name + " surf"] = surf_err

# %% [markdown]
# The picture of supplementary Fig. 1: template **level sets** (the circles $\sigma_{\mathcal T} = \pm0.05, \pm0.1$,
# coloured) pushed through each field, drawn over the target's level sets at the same values (thin grey).
# An SDF-preserving field maps each coloured curve onto the grey curve of the same value.

# %%
levels = (-0.1, -0.05, 0.0, 0.05, 0.1)
ell_grid = ellipse_sdf(np.column_stack([GX.ravel(), GY.ravel()])).reshape(GX.shape)
fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
for ax, (name, field) in zip(axes, (("surface only", field_surf), ("with SDR", field_sdr))):
    ax.contour(GX, GY, ell_grid, levels=levels, colors="grey", linewidths=0.6)
    for lev, col in zip(levels, plt.cm.coolwarm(np.linspace(0, 1, len(levels)))):
        ring = torch.tensor((R + lev) * np.column_stack([np.cos(theta[::100]), np.sin(theta[::100])]),
                            dtype=torch.float32)
        with torch.no_grad():
            moved = (ring + field(ring)).numpy()
        ax.plot(moved[:, 0], moved[:, 1], color=col, lw=1.3, label=f"σ_T = {lev:+.2f}")
    ax.set(xlim=(-0.9, 0.9), ylim=(-0.6, 0.6), aspect="equal",
           title=f"{name}: mean |Δσ| = {preservation[name].mean():.4f}")
axes[0].legend(fontsize=7, loc="upper right")
fig.tight_layout()
fig.savefig(OUT / "sdr_toy_pair.png", dpi=90)
plt.show()

# %% [markdown]
# With on-surface supervision alone, the zero level set lands on the ellipse, but the offset circles follow
# whatever the MLP extrapolates, roughly the linear stretch: curves outside the long axis move too far out,
# curves near the short axis too little. With SDR, the offset curves sit on the target's level sets: the
# field maps the template *volume* near the surface onto the target's, which is the paper's point.

# %%
assert preservation["surface only surf"] < 0.02 and preservation["with SDR surf"] < 0.02   # both learnt L_surf
assert preservation["with SDR"].mean() < 0.8 * preservation["surface only"].mean()         # SDR keeps sigma
assert log_sdr["n_ill"] <= 0.01 * log_sdr["n_systems"]                                   # guard rarely needed
assert log_surf["loss"][-1] < 0.2 * log_surf["loss"][0]

# %% [markdown]
# ## Summary
# * SDR needs the target's SDF at moving points; RBF interpolation of the $K = 8$ nearest samples (Eqs. 2–3)
#   gives it, differentiably: we built $\Phi$ by hand for one point and matched `sdr.rbf_interpolate`.
# * Near the surface, where samples are dense, the interpolated SDF is one to two orders of magnitude more
#   accurate than the nearest sample, in 2-D and 3-D, and its gradient is the surface normal.
# * The clamp of Eq. 4 restricts SDR to a band $|\sigma| < \eta$. The multiquadric's $\varepsilon_0$ trades
#   accuracy against conditioning; the linear kernel of the public code is much coarser.
# * $\Phi$ is non-singular for distinct centres (Micchelli), not because its entries are positive; duplicated or
#   nearly coincident samples, or a too large $\varepsilon_0$, make it (numerically) singular. The library counts
#   these systems (`info["n_ill_conditioned"]`), logs them and solves them with a pseudo-inverse or the nearest value.
# * On a circle → ellipse toy pair, a deformation field fitted with SDR keeps near-surface points at their
#   signed distance much better than one fitted with on-surface correspondences alone (supplementary Fig. 1).
#
# ## Exercises
# 1. In section 2, halve the number of near-surface samples. How does the band error of the RBF and of the
#    nearest sample change? Which one degrades faster, and why?
# 2. With the sliders, find the $\varepsilon_0$ where the band error stops improving and the condition number
#    passes $10^{12}$. Compare with $(\text{distance to the 8th neighbour})^2$.
# 3. Rerun section 6 with `W_SDR = 50` (the paper's $\Lambda_3$) and with more steps. Then replace the ellipse by
#    a *bent bar* (a rectangle bent along an arc): where does the surface-only field fail most?
# 4. Set $\eta = 0.02$ in the toy fit. Which points does SDR still constrain, and what happens to the offset
#    curves at $\pm 0.05$?
#
# **Next:** notebook 04 trains the whole model (latents, Hyper-S/SDFNet, Hyper-D/DeFieldNet) with L_SDF, L_surf,
# L_SDR, L_smooth and L_vol on anny bodies.
