"""Off-screen 3D renders with pyvista: shapes, colour-transfer pairs, galleries.

Everything renders without a display (VTK's EGL window through Mesa; set before pyvista is imported).
Meshes are drawn as shaded surfaces, point clouds as small spheres. Colours are per vertex/point RGB in
[0, 1] (or uint8), per-point scalars (mapped through a colormap), or one colour name.

Correspondence is shown by colour transfer: each target point is coloured by its normalised coordinates
(:func:`coordinate_colours`, x y z -> R G B), and each source point takes the colour of the target point it
maps to; unmatched source points (``-1``, e.g. clutter or outliers flagged by the matcher) are black.

Cameras use the canonical frame (Y up, front towards +Z, +X = subject's left): ``"front"`` looks at the
subject's front from +Z, ``"back"`` from -Z, ``"left"`` from +X (the subject's left side), ``"right"`` from
-X, ``"top"`` from +Y; or pass ``(azimuth_deg, elevation_deg)`` (azimuth about +Y from +Z towards +X).
"""

from __future__ import annotations

import io as _bytes_io
import os
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import InputError

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")

BACKGROUND = "white"
DEFAULT_COLOUR = "lightsteelblue"
CAMERAS = {"front": (0.0, 0.0), "back": (180.0, 0.0), "left": (90.0, 0.0), "right": (-90.0, 0.0), "top": (0.0, 89.0)}


def _pv():
    import pyvista as pv

    pv.OFF_SCREEN = True
    return pv


def as_geometry(shape_or_points: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and faces of anything shape-like.

    Parameters
    ----------
    shape_or_points
        ``(N, 3)`` array (a cloud), ``(V, F)`` tuple, :class:`ifmatch.data.io.Shape`,
        :class:`ifmatch.data.corrupt.Variant` or a ``trimesh.Trimesh`` / ``trimesh.PointCloud``.

    Returns
    -------
    points : (N, 3) float64
    faces : (F, 3) int64 or None
    """
    if isinstance(shape_or_points, tuple) and len(shape_or_points) == 2:
        pts, faces = shape_or_points
    elif hasattr(shape_or_points, "points") and hasattr(shape_or_points, "gt"):  # corrupt.Variant
        pts, faces = shape_or_points.points, shape_or_points.faces
    elif hasattr(shape_or_points, "vertices"):  # io.Shape, trimesh objects
        pts, faces = shape_or_points.vertices, getattr(shape_or_points, "faces", None)
    else:
        pts, faces = shape_or_points, None
    P = np.asarray(pts, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise InputError(f"points must be a non-empty (N, 3) array, got shape {P.shape}")
    if not np.isfinite(P).all():
        raise InputError("points contain NaN or infinite values")
    if faces is not None:
        Fa = np.asarray(faces)
        if Fa.size == 0:
            Fa = None
        else:
            if Fa.ndim != 2 or Fa.shape[1] != 3 or not np.issubdtype(Fa.dtype, np.integer):
                raise InputError(f"faces must be an (F, 3) integer array, got shape {Fa.shape}")
            if Fa.min() < 0 or Fa.max() >= len(P):
                raise InputError(f"face indices out of range [0, {len(P)})")
            Fa = Fa.astype(np.int64)
        faces = Fa
    return P, faces


def coordinate_colours(points: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """RGB colours from normalised coordinates: x, y, z rescaled to [0, 1] over the reference's bounding box.

    Parameters
    ----------
    points : (N, 3) float
    reference : (M, 3) float, optional
        Points whose bounding box defines the scaling (default: ``points``).

    Returns
    -------
    (N, 3) float64 in [0, 1]
    """
    P = np.asarray(points, dtype=np.float64)
    R = P if reference is None else np.asarray(reference, dtype=np.float64)
    lo, hi = R.min(axis=0), R.max(axis=0)
    return np.clip((P - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)


def transfer_colours(p2p_src_to_tgt: np.ndarray, target_colours: np.ndarray, n_source: int | None = None) -> np.ndarray:
    """Source colours through a map: ``target_colours[p2p]``, black where the map says -1.

    Parameters
    ----------
    p2p_src_to_tgt : (Ns,) int
        For each source point an index into the target, -1 = unmatched.
    target_colours : (Nt, 3) float
    n_source : int, optional
        Expected length of the map (checked when given).

    Returns
    -------
    (Ns, 3) float64
    """
    p2p = np.asarray(p2p_src_to_tgt)
    C = np.asarray(target_colours, dtype=np.float64)
    if p2p.ndim != 1 or not np.issubdtype(p2p.dtype, np.integer):
        raise InputError(f"the map must be a 1-D integer array, got shape {p2p.shape} dtype {p2p.dtype}")
    if n_source is not None and len(p2p) != n_source:
        raise InputError(f"the map has {len(p2p)} entries but the source has {n_source} points")
    if len(p2p) and (p2p.min() < -1 or p2p.max() >= len(C)):
        raise InputError(f"map indices must lie in [-1, {len(C)})")
    out = np.zeros((len(p2p), 3))
    ok = p2p >= 0
    out[ok] = C[p2p[ok]]
    return out


def gt_colours(gt: np.ndarray, clean_vertices: np.ndarray) -> np.ndarray:
    """Colours of a variant's points from its ground truth: the clean vertex's coordinate colour, -1 black."""
    return transfer_colours(np.asarray(gt, dtype=np.int64), coordinate_colours(clean_vertices))


def _camera(pl: Any, P: np.ndarray, camera: str | Sequence[float], frame: np.ndarray | None = None) -> None:
    if isinstance(camera, str):
        if camera not in CAMERAS:
            raise InputError(f"camera must be one of {', '.join(CAMERAS)} or (azimuth, elevation), got {camera!r}")
        az, el = CAMERAS[camera]
    else:
        try:
            az, el = (float(c) for c in camera)
        except (TypeError, ValueError):
            raise InputError(f"camera must be a name or (azimuth_deg, elevation_deg), got {camera!r}") from None
    a, e = np.radians(az), np.radians(el)
    R = P if frame is None else np.asarray(frame, dtype=np.float64).reshape(-1, 3)
    centre = 0.5 * (R.min(axis=0) + R.max(axis=0))
    direction = np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])
    radius = max(float(np.linalg.norm(R - centre, axis=1).max()), 1e-9)
    up = (0.0, 1.0, 0.0) if abs(el) < 89.5 else (0.0, 0.0, -1.0)
    # fit the bounding sphere into the (30 degree, vertical) view angle, or into the horizontal one when the
    # window is narrower than tall (portrait tiles cut off spread arms otherwise); what lies outside a given
    # frame is cut off
    half_v = np.radians(pl.camera.view_angle) / 2.0
    w, h = pl.window_size
    half = min(half_v, float(np.arctan(np.tan(half_v) * w / max(h, 1))))
    dist = 1.05 * radius / np.sin(half)
    pl.camera_position = [tuple(centre + dist * direction), tuple(centre), up]
    pl.reset_camera_clipping_range()


def _add(pl: Any, P: np.ndarray, F: np.ndarray | None, colors: Any, point_size: float | None, cmap: str) -> None:
    pv = _pv()
    kw: dict[str, Any] = {}
    if colors is None:
        kw["color"] = DEFAULT_COLOUR
    elif isinstance(colors, str):
        kw["color"] = colors
    else:
        c = np.asarray(colors)
        if c.shape == (len(P), 3):
            c = c.astype(np.float64) / (255.0 if np.issubdtype(c.dtype, np.integer) else 1.0)
            kw.update(scalars=np.clip(c, 0, 1), rgb=True)
        elif c.shape == (len(P),):
            kw.update(scalars=c.astype(np.float64), cmap=cmap, show_scalar_bar=False)
        else:
            raise InputError(
                f"colors must be (N, 3) RGB, (N,) scalars or a colour name; got shape {c.shape} for N={len(P)}"
            )
    if F is not None:
        mesh = pv.PolyData.from_regular_faces(P, F)
        pl.add_mesh(mesh, smooth_shading=True, **kw)
    else:
        if point_size is None:
            point_size = float(np.clip(0.6 * pl.window_size[1] / np.sqrt(len(P)), 2.0, 12.0))
        pl.add_points(pv.PolyData(P), render_points_as_spheres=True, point_size=point_size, **kw)


def _save_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    import matplotlib.image as mpimg

    from ..data.io import atomic_write_bytes

    buf = _bytes_io.BytesIO()
    mpimg.imsave(buf, image, format="png")
    return atomic_write_bytes(Path(path), buf.getvalue())


def render_shape(
    shape_or_points: Any,
    colors: Any = None,
    *,
    path: str | os.PathLike | None = None,
    camera: str | Sequence[float] = "front",
    window_size: Sequence[int] = (400, 600),
    point_size: float | None = None,
    cmap: str = "viridis",
    background: str = BACKGROUND,
    frame: np.ndarray | None = None,
) -> np.ndarray:
    """Render one mesh (shaded surface) or point cloud (spheres) off screen.

    Parameters
    ----------
    shape_or_points
        See :func:`as_geometry`.
    colors : (N, 3) RGB in [0, 1] or uint8, (N,) scalars, a colour name, or None (one neutral colour)
    path : path, optional
        Also write the image there as PNG.
    camera : str or (azimuth_deg, elevation_deg)
        See the module docstring.
    window_size : (width, height)
    point_size : float, optional
        Sphere size in pixels for clouds (default: from the window height and the point count).
    cmap : str
        Colormap for scalar colours.
    background : str
    frame : (M, 3) float, optional
        Points whose bounding sphere the camera frames (default: the shape's own). Pass the clean shape to
        draw its variants at one common scale.

    Returns
    -------
    (height, width, 3) uint8
    """
    P, F = as_geometry(shape_or_points)
    pv = _pv()
    w, h = (int(s) for s in window_size)
    if w < 8 or h < 8:
        raise InputError(f"window_size must be at least 8 x 8, got {tuple(window_size)}")
    pl = pv.Plotter(off_screen=True, window_size=(w, h))
    try:
        pl.set_background(background)
        _add(pl, P, F, colors, point_size, cmap)
        _camera(pl, P, camera, frame)
        image = np.asarray(pl.screenshot(return_img=True))[..., :3].copy()
    finally:
        pl.close()
    if path is not None:
        _save_png(path, image)
    return image


def render_pair_colour_transfer(
    src_points: np.ndarray,
    src_faces: np.ndarray | None,
    tgt_points: np.ndarray,
    tgt_faces: np.ndarray | None,
    p2p_src_to_tgt: np.ndarray,
    path: str | os.PathLike | None = None,
    *,
    camera: str | Sequence[float] = "front",
    window_size: Sequence[int] = (400, 600),
) -> np.ndarray:
    """Source and target side by side, the target coloured by its coordinates and the source through the map.

    Parameters
    ----------
    src_points : (Ns, 3) float
    src_faces : (Fs, 3) int or None
    tgt_points : (Nt, 3) float
    tgt_faces : (Ft, 3) int or None
    p2p_src_to_tgt : (Ns,) int
        For each source point an index into the target; -1 (unmatched / outlier) is drawn black.
    path : path, optional
        Write the side-by-side image as PNG.
    camera, window_size
        As in :func:`render_shape` (per panel).

    Returns
    -------
    (height, 2 * width, 3) uint8
        Source on the left, target on the right.
    """
    S, SF = as_geometry((src_points, src_faces))
    T, TF = as_geometry((tgt_points, tgt_faces))
    tgt_col = coordinate_colours(T)
    src_col = transfer_colours(p2p_src_to_tgt, tgt_col, n_source=len(S))
    left = render_shape((S, SF), src_col, camera=camera, window_size=window_size)
    right = render_shape((T, TF), tgt_col, camera=camera, window_size=window_size)
    image = np.concatenate([left, right], axis=1)
    if path is not None:
        _save_png(path, image)
    return image


def render_gallery(
    items: Sequence[tuple[str, np.ndarray, np.ndarray | None, Any]],
    path: str | os.PathLike | None = None,
    ncols: int = 4,
    *,
    camera: str | Sequence[float] = "front",
    window_size: Sequence[int] = (300, 450),
    dpi: int = 100,
    frame: np.ndarray | None = None,
):
    """Render several shapes as tiles of one matplotlib figure with titles.

    Parameters
    ----------
    items : list of (title, points (N, 3), faces (F, 3) or None, colors)
        ``colors`` as in :func:`render_shape`.
    path : path, optional
        Save the figure as PNG.
    ncols : int
    camera, window_size, frame
        Per tile, as in :func:`render_shape` (one ``frame`` for every tile gives them a common scale).
    dpi : int

    Returns
    -------
    matplotlib.figure.Figure
        (Close it when done: ``plt.close(fig)``.)
    """
    import matplotlib.pyplot as plt

    if len(items) == 0:
        raise InputError("render_gallery needs at least one item")
    if int(ncols) < 1:
        raise InputError(f"ncols must be >= 1, got {ncols!r}")
    ncols = min(int(ncols), len(items))
    nrows = -(-len(items) // ncols)
    w, h = (int(s) for s in window_size)
    fig, axes = plt.subplots(nrows, ncols, figsize=(ncols * w / dpi, nrows * (h / dpi + 0.35)), dpi=dpi,
                             squeeze=False)
    for ax in axes.ravel():
        ax.axis("off")
    for ax, item in zip(axes.ravel(), items):
        if len(item) != 4:
            raise InputError("each gallery item must be (title, points, faces, colors)")
        title, pts, faces, colors = item
        ax.imshow(render_shape((pts, faces), colors, camera=camera, window_size=window_size, frame=frame))
        ax.set_title(str(title), fontsize=10)
    fig.tight_layout()
    if path is not None:
        from ..data.io import atomic_write_bytes

        buf = _bytes_io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        atomic_write_bytes(Path(path), buf.getvalue())
    return fig


def gallery_of_variants(
    vertices: np.ndarray,
    faces: np.ndarray,
    out_png: str | os.PathLike | None,
    seed: int,
    *,
    variants: Sequence[str] | None = None,
    amounts: dict[str, dict] | None = None,
    ncols: int = 4,
    window_size: Sequence[int] = (240, 360),
):
    """One shape under every benchmark variant, coloured by ground truth (clutter/outliers black).

    Every tile is framed on the clean shape, so sizes compare (far clutter/outliers may be cut off).

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    out_png : path or None
        Where to save the gallery.
    seed : int
        Passed to :func:`ifmatch.data.corrupt.make_variant`.
    variants : list of str, optional
        Registry names (default: all of :data:`ifmatch.data.corrupt.VARIANTS`).
    amounts : dict, optional
        ``variant -> {amount: value}`` overrides (e.g. fewer points for a quick gallery).
    ncols : int
    window_size : (width, height) per tile

    Returns
    -------
    matplotlib.figure.Figure
    """
    from ..data import corrupt

    V, F = as_geometry((vertices, faces))
    if F is None:
        raise InputError("gallery_of_variants needs a triangle mesh")
    names = list(corrupt.VARIANTS) if variants is None else list(variants)
    amounts = amounts or {}
    items: list[tuple[str, np.ndarray, np.ndarray | None, Any]] = [("clean", V, F, coordinate_colours(V))]
    for name in names:
        var = corrupt.make_variant(name, V, F, seed, **amounts.get(name, {}))
        items.append((f"{name} ({len(var.points)} {'pts' if var.is_cloud else 'verts'})", var.points, var.faces,
                      gt_colours(var.gt, V)))
    return render_gallery(items, out_png, ncols, window_size=window_size, frame=V)
