"""matplotlib figures: loss curves, accuracy curves, SDF slices, sweeps.

Every function takes ``ax=None`` (a new figure is made) and returns ``(fig, ax)``; nothing is shown or
saved here, so notebooks and scripts decide (``fig.savefig(...)``).
"""

from __future__ import annotations

import zlib
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from ..errors import InputError


def _axes(ax: Any, figsize: tuple[float, float] = (5.0, 3.5)):
    import matplotlib.pyplot as plt

    if ax is None:
        fig, ax = plt.subplots(figsize=figsize)
        return fig, ax
    return ax.figure, ax


# columns of a training log that are not loss terms (never drawn as curves)
BOOKKEEPING = ("step", "epoch", "seconds")

# One colour per method in every figure (accuracy curves, sweeps, training size), whatever else is drawn
# beside it: matplotlib's default colour cycle follows the order of the lines, so a method whose neighbour is
# missing from one panel (ZoomOut on point clouds) would change colour from one figure to the next.
METHOD_COLOURS: dict[str, str] = {
    "ifmatch": "#1f77b4",        # blue
    "surface_only": "#ff7f0e",   # orange
    "zoomout": "#2ca02c",        # green
    "euclidean": "#7f7f7f",      # grey: the baseline
    "euclidean_nn": "#7f7f7f",
}
# colours for any other name (a fixed function of the name, never one of the above)
OTHER_COLOURS = ("#d62728", "#9467bd", "#8c564b", "#e377c2", "#bcbd22", "#17becf", "#393b79", "#637939")


def method_colour(name: str) -> str:
    """The colour of a method in every figure of the package.

    ``name`` is looked up in :data:`METHOD_COLOURS`, then without a trailing parenthesised qualifier
    (``"ifmatch (quick stand-in)"`` is drawn as ``"ifmatch"``); any other name gets a colour of
    :data:`OTHER_COLOURS` chosen by a checksum of the name, so it too is the same in every figure.

    Parameters
    ----------
    name : str

    Returns
    -------
    str, a ``#rrggbb`` colour.
    """
    key = str(name).strip()
    if key in METHOD_COLOURS:
        return METHOD_COLOURS[key]
    base = key.split(" (", 1)[0].strip() if key.endswith(")") else key
    if base in METHOD_COLOURS:
        return METHOD_COLOURS[base]
    return OTHER_COLOURS[zlib.crc32(key.encode()) % len(OTHER_COLOURS)]


def _loss_series(log: Any, x_key: str) -> tuple[dict[str, tuple[np.ndarray, np.ndarray]], str]:
    """term -> (x, y) from a list of row dicts or a dict term -> list."""
    if isinstance(log, Mapping):
        series = {}
        for k, v in log.items():
            y = np.asarray(v, dtype=np.float64).reshape(-1)
            series[str(k)] = (np.arange(len(y)), y)
        return series, "step"
    rows = list(log)
    if not rows or not all(isinstance(r, Mapping) for r in rows):
        raise InputError("log must be a non-empty list of dicts (one per logged step) or a dict term -> values")
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys and k != x_key and k not in BOOKKEEPING]
    series = {}
    for k in keys:
        xs, ys = [], []
        for i, r in enumerate(rows):
            v = r.get(k)
            if isinstance(v, (int, float, np.number)) and not isinstance(v, bool):
                xs.append(r.get(x_key, i))
                ys.append(float(v))
        if ys:
            series[k] = (np.asarray(xs, dtype=np.float64), np.asarray(ys))
    return series, x_key if any(x_key in r for r in rows) else "row"


def plot_loss_curves(
    log: Sequence[Mapping[str, Any]] | Mapping[str, Sequence[float]],
    ax: Any = None,
    *,
    terms: Sequence[str] | None = None,
    x_key: str = "step",
    logy: bool = True,
    title: str | None = None,
):
    """One line per loss term.

    Parameters
    ----------
    log : list of dict, or dict term -> list of float
        Training log rows (e.g. ``{"step": 10, "total": 0.3, "sdf": 0.1, ...}``; non-numeric entries are
        skipped), or the series themselves (x = index).
    ax : matplotlib Axes, optional
    terms : list of str, optional
        Which terms to draw (default: every numeric one).
    x_key : str
        The row key holding the x value.
    logy : bool
        Log-scale y (terms must be positive for that; non-positive values are dropped by matplotlib).
    title : str, optional

    Returns
    -------
    fig, ax
    """
    series, xlabel = _loss_series(log, x_key)
    if terms is not None:
        missing = [t for t in terms if t not in series]
        if missing:
            raise InputError(f"terms not in the log: {', '.join(missing)}; have {', '.join(series)}")
        series = {t: series[t] for t in terms}
    if not series:
        raise InputError("the log has no numeric loss terms")
    fig, ax = _axes(ax)
    for k, (x, y) in series.items():
        ax.plot(x, y, label=k, lw=1.3, color="black" if k in ("total", "loss") else None)
    if logy and all((y > 0).any() for _, y in series.values()):
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel("loss")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return fig, ax


def plot_accuracy_curves(
    curves: Mapping[str, tuple[Sequence[float], Sequence[float]]],
    ax: Any = None,
    *,
    xlabel: str = "geodesic error (x 100 / sqrt(area))",
    ylabel: str = "% correspondences",
    percent: bool = True,
    title: str | None = None,
):
    """Cumulative accuracy curves (Kim et al. 2011): fraction of points under each error threshold.

    Each method is drawn in its :func:`method_colour`.

    Parameters
    ----------
    curves : dict method -> (thresholds (T,), fractions (T,))
        ``fractions`` in [0, 1].
    ax : matplotlib Axes, optional
    xlabel, ylabel : str
    percent : bool
        Show fractions as percentages.
    title : str, optional

    Returns
    -------
    fig, ax
    """
    if not curves:
        raise InputError("curves is empty")
    fig, ax = _axes(ax)
    for name, (t, f) in curves.items():
        t, f = np.asarray(t, dtype=np.float64), np.asarray(f, dtype=np.float64)
        if t.shape != f.shape or t.ndim != 1:
            raise InputError(f"{name}: thresholds and fractions must be 1-D of equal length, got {t.shape}, {f.shape}")
        if f.size and (f.min() < 0 or f.max() > 1):
            raise InputError(f"{name}: fractions must lie in [0, 1]")
        ax.plot(t, 100 * f if percent else f, label=str(name), lw=1.5, color=method_colour(name))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 100 if percent else 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return fig, ax


def sdf_slice_grid(
    fn: Callable[[np.ndarray], Any],
    *,
    axis: str = "z",
    value: float = 0.0,
    bounds: tuple[float, float] = (-1.0, 1.0),
    resolution: int = 128,
) -> tuple[np.ndarray, tuple[float, float, float, float], tuple[str, str]]:
    """Evaluate an SDF on a square grid in the plane ``axis = value``.

    Parameters
    ----------
    fn : callable (M, 3) float64 array -> (M,) values
        numpy or torch output (a tensor is detached and moved to the CPU).
    axis : {"x", "y", "z"}
    value : float
    bounds : (lo, hi)
        Extent of both in-plane coordinates.
    resolution : int

    Returns
    -------
    grid : (resolution, resolution) float64
        ``grid[i, j]`` at in-plane coordinates (u_j, v_i), v increasing with i.
    extent : (u_lo, u_hi, v_lo, v_hi)
    labels : (u_name, v_name)
    """
    if axis not in ("x", "y", "z"):
        raise InputError(f"axis must be 'x', 'y' or 'z', got {axis!r}")
    if int(resolution) < 2:
        raise InputError(f"resolution must be >= 2, got {resolution!r}")
    k = "xyz".index(axis)
    u_ax, v_ax = [i for i in range(3) if i != k]
    s = np.linspace(bounds[0], bounds[1], int(resolution))
    uu, vv = np.meshgrid(s, s)
    P = np.zeros((uu.size, 3))
    P[:, u_ax], P[:, v_ax], P[:, k] = uu.ravel(), vv.ravel(), value
    out = fn(P)
    if hasattr(out, "detach"):
        out = out.detach().cpu().numpy()
    vals = np.asarray(out, dtype=np.float64).reshape(-1)
    if vals.size != uu.size:
        raise InputError(f"the SDF returned {vals.size} values for {uu.size} points")
    return vals.reshape(uu.shape), (bounds[0], bounds[1], bounds[0], bounds[1]), ("xyz"[u_ax], "xyz"[v_ax])


def plot_sdf_slice(
    fn_or_grid: Callable[[np.ndarray], Any] | np.ndarray,
    ax: Any = None,
    *,
    axis: str = "z",
    value: float = 0.0,
    bounds: tuple[float, float] = (-1.0, 1.0),
    resolution: int = 128,
    levels: int = 12,
    cmap: str = "RdBu",
    colorbar: bool = True,
    title: str | None = None,
):
    """A signed-distance slice: diverging colours centred at 0 (negative inside), iso-lines, zero level black.

    Parameters
    ----------
    fn_or_grid : callable or (H, W) array
        An SDF (see :func:`sdf_slice_grid`) or precomputed values; a grid is drawn over ``bounds``.
    ax : matplotlib Axes, optional
    axis, value, bounds, resolution
        The slice (for a callable).
    levels : int
        Number of iso-lines (0: none).
    cmap : str
    colorbar : bool
    title : str, optional

    Returns
    -------
    fig, ax
    """
    from matplotlib.colors import TwoSlopeNorm

    if callable(fn_or_grid):
        grid, extent, (ul, vl) = sdf_slice_grid(fn_or_grid, axis=axis, value=value, bounds=bounds,
                                                resolution=resolution)
    else:
        grid = np.asarray(fn_or_grid, dtype=np.float64)
        if grid.ndim != 2 or min(grid.shape) < 2:
            raise InputError(f"an SDF grid must be 2-D with both sides >= 2, got shape {grid.shape}")
        extent, (ul, vl) = (bounds[0], bounds[1], bounds[0], bounds[1]), ("u", "v")
    if not np.isfinite(grid).all():
        raise InputError("the SDF slice contains NaN or infinite values")
    fig, ax = _axes(ax, (4.5, 4.0))
    m = max(float(np.abs(grid).max()), 1e-12)
    im = ax.imshow(grid, origin="lower", extent=extent, cmap=cmap, norm=TwoSlopeNorm(0.0, -m, m))
    u = np.linspace(extent[0], extent[1], grid.shape[1])
    v = np.linspace(extent[2], extent[3], grid.shape[0])
    if levels:
        ax.contour(u, v, grid, levels=int(levels), colors="grey", linewidths=0.4)
    if grid.min() < 0 < grid.max():
        ax.contour(u, v, grid, levels=[0.0], colors="black", linewidths=1.4)
    if colorbar:
        fig.colorbar(im, ax=ax, shrink=0.8, label="signed distance")
    ax.set_xlabel(ul)
    ax.set_ylabel(vl)
    ax.set_aspect("equal")
    ax.set_title(title if title else (f"{axis} = {value:g}" if callable(fn_or_grid) else "SDF slice"))
    return fig, ax


def plot_sweep(
    x: Sequence[float],
    ys: Mapping[str, Sequence[float]],
    ax: Any = None,
    xlabel: str = "",
    ylabel: str = "",
    *,
    marker: str = "o",
    logx: bool = False,
    title: str | None = None,
):
    """A parameter sweep: one line per method over the swept amount (e.g. error vs. clutter fraction).

    Each method is drawn in its :func:`method_colour`.

    Parameters
    ----------
    x : (K,) float
        The swept values.
    ys : dict name -> (K,) float
        NaN entries (a method that failed at that setting) leave gaps.
    ax : matplotlib Axes, optional
    xlabel, ylabel : str
    marker : str
    logx : bool
    title : str, optional

    Returns
    -------
    fig, ax
    """
    xv = np.asarray(x, dtype=np.float64)
    if xv.ndim != 1 or len(xv) == 0:
        raise InputError("x must be a non-empty 1-D sequence")
    if not ys:
        raise InputError("ys is empty")
    fig, ax = _axes(ax)
    for name, y in ys.items():
        yv = np.asarray(y, dtype=np.float64)
        if yv.shape != xv.shape:
            raise InputError(f"{name}: {len(yv)} values for {len(xv)} x values")
        ax.plot(xv, yv, marker=marker, label=str(name), lw=1.5, color=method_colour(name))
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title)
    return fig, ax


def show_image(image: np.ndarray, title: str | None = None, width: float = 6, path=None):
    """Show an image array (what every ``ifmatch.viz.render`` function returns) without axes; optionally save it.

    Showing renders through matplotlib keeps notebooks robust without a display (no pyvista widget, no
    jupyter backend). Returns ``(fig, ax)``.
    """
    import matplotlib.pyplot as plt

    h, w = np.asarray(image).shape[:2]
    fig, ax = plt.subplots(figsize=(width, width * h / w))
    ax.imshow(image)
    ax.axis("off")
    if title:
        ax.set_title(title)
    if path is not None:
        fig.savefig(path, dpi=80, bbox_inches="tight")
    plt.show()
    return fig, ax
