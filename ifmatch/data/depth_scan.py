"""The single-view virtual depth scan variant (Kinect-like): a pinhole camera in front of the shape.

One ray per pixel (:func:`pixel_rays`); only the first hit along each ray is kept (embree through trimesh), so
the far side and anything behind a nearer part is missing (self-occlusion; :func:`first_hits`). Depth ``z``
(along the optical axis, in unit radii) gets noise ``N(0, noise_base + noise_quadratic * z**2)`` and is
quantised in disparity ``1/z`` with step ``quantisation`` (a depth step of about ``quantisation * z**2``),
then the point is put back on its pixel's ray (:func:`sensor_points`). Keypoints are passed through with a
visibility flag (:func:`keypoint_visibility`). Lengths are in unit radii (see :mod:`ifmatch.data.corrupt`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import trimesh

from ..errors import InputError
from .corrupt import Variant, _count, _positive, nearest_corner, unit_radius
from .io import check_mesh
from .rng import as_generator

__all__ = ["camera_frame", "pixel_rays", "first_hits", "sensor_points", "keypoint_visibility", "depth_scan"]


def camera_frame(
    vertices: np.ndarray, *, distance: float = 3.0, azimuth_deg: float = 0.0, elevation_deg: float = 0.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A camera looking at the shape's bounding-box centre, Y up; azimuth 0 = in front (+Z, canonical frame).

    Parameters
    ----------
    vertices : (V, 3) float
    distance : float
        Camera-to-centre distance in unit radii.
    azimuth_deg, elevation_deg : float
        Rotation of the viewpoint about +Y (towards +X) and above the horizontal plane.

    Returns
    -------
    eye, forward, right, up : (3,) float64 each
        Camera centre and its orthonormal frame (``forward`` points at the shape).
    """
    centre, r = unit_radius(vertices)
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    towards_cam = np.array([np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
    eye = centre + _positive("distance", distance) * r * towards_cam
    forward = -towards_cam
    right = np.cross(forward, [0.0, 1.0, 0.0])
    if np.linalg.norm(right) < 1e-8:
        raise InputError("elevation of +-90 degrees leaves the camera's up direction undefined")
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return eye, forward, right, up


def pixel_rays(
    forward: np.ndarray, right: np.ndarray, up: np.ndarray, width: int, height: int, fov_y_deg: float
) -> np.ndarray:
    """Unit directions of the rays through the centres of the pixels, row by row from the top left.

    Parameters
    ----------
    forward, right, up : (3,) float
        The camera frame (:func:`camera_frame`).
    width, height : int
        Sensor resolution.
    fov_y_deg : float
        Vertical field of view; the horizontal one follows from the aspect ratio ``width / height``.

    Returns
    -------
    (height * width, 3) float64
    """
    tan = np.tan(np.radians(fov_y_deg) / 2.0)
    xs = (2.0 * (np.arange(width) + 0.5) / width - 1.0) * tan * width / height
    ys = (1.0 - 2.0 * (np.arange(height) + 0.5) / height) * tan
    gx, gy = np.meshgrid(xs, ys)
    dirs = forward + gx.reshape(-1, 1) * right + gy.reshape(-1, 1) * up
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    return dirs


def first_hits(mesh, eye: np.ndarray, dirs: np.ndarray, max_incidence_deg: float):
    """The first surface hit of each ray from ``eye``, grazing hits dropped.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    eye : (3,) float
    dirs : (R, 3) float
        Unit ray directions.
    max_incidence_deg : float
        Hits whose ray meets the surface further than this from the normal are dropped.

    Returns
    -------
    loc : (H, 3) float64
        Hit points.
    ray_dirs : (H, 3) float64
        Direction of the ray of each hit.
    tri : (H,) int
        Hit triangle.
    """
    loc, ray_idx, tri = mesh.ray.intersects_location(np.broadcast_to(eye, dirs.shape), dirs, multiple_hits=False)
    if len(loc) == 0:
        raise InputError("the depth scan saw nothing: the shape is outside the camera's view")
    ray_dirs = dirs[ray_idx]
    normals = mesh.face_normals[tri]
    cos_inc = np.abs(np.einsum("ij,ij->i", normals, ray_dirs))
    ok = cos_inc >= np.cos(np.radians(max_incidence_deg))
    loc, tri, ray_dirs = loc[ok], tri[ok], ray_dirs[ok]
    if len(loc) == 0:
        raise InputError("the depth scan kept no hit (all grazing); raise max_incidence_deg")
    return loc, ray_dirs, tri


def sensor_points(
    loc: np.ndarray, ray_dirs: np.ndarray, eye: np.ndarray, forward: np.ndarray, r: float,
    rng: np.random.Generator, noise_base: float, noise_quadratic: float, quantisation: float,
) -> np.ndarray:
    """What the sensor reports for each hit: noisy, disparity-quantised depth, put back on the pixel's ray.

    Parameters
    ----------
    loc, ray_dirs : (H, 3) float
        Hits and their ray directions (:func:`first_hits`).
    eye, forward : (3,) float
        Camera centre and optical axis.
    r : float
        The unit radius (depths are in unit radii).
    rng : numpy Generator
    noise_base, noise_quadratic, quantisation : float
        See :func:`depth_scan`.

    Returns
    -------
    (H, 3) float64
    """
    cos_axis = ray_dirs @ forward  # depth along the optical axis = ray length * cos
    z = ((loc - eye) @ forward) / r
    z = z + rng.normal(size=len(z)) * (noise_base + noise_quadratic * z**2)
    if quantisation > 0:
        # Disparity (inverse depth) is what a structured-light / stereo sensor quantises uniformly; the depth
        # step is then quantisation * z**2.
        z = 1.0 / (np.round((1.0 / z) / quantisation) * quantisation)
    return eye + ray_dirs * (z * r / cos_axis)[:, None]


def keypoint_visibility(
    keypoints: np.ndarray, mesh, eye: np.ndarray, frame: tuple[np.ndarray, np.ndarray, np.ndarray],
    half_extent: tuple[float, float], tolerance: float,
) -> np.ndarray:
    """Which keypoints the camera sees: inside the image and at most ``tolerance`` behind the first surface hit.

    Parameters
    ----------
    keypoints : (K, 3) float
    mesh : trimesh.Trimesh
    eye : (3,) float
    frame : (forward, right, up), (3,) float each
    half_extent : (x, y) float
        Half the image plane's size at unit depth (``tan(fov_x / 2)``, ``tan(fov_y / 2)``).
    tolerance : float
        In the shape's units (joints lie a little under the skin).

    Returns
    -------
    (K,) bool
    """
    if keypoints.ndim != 2 or keypoints.shape[1] != 3:
        raise InputError(f"keypoints must be (K, 3), got shape {keypoints.shape}")
    forward, right, up = frame
    rel = keypoints - eye
    depth = rel @ forward
    with np.errstate(divide="ignore", invalid="ignore"):
        px, py = (rel @ right) / depth, (rel @ up) / depth
    inside = (depth > 0) & (np.abs(px) <= half_extent[0]) & (np.abs(py) <= half_extent[1])
    visible = np.zeros(len(keypoints), dtype=bool)
    if inside.any():
        kd = rel[inside] / np.linalg.norm(rel[inside], axis=1, keepdims=True)
        hloc, hidx, _ = mesh.ray.intersects_location(np.broadcast_to(eye, kd.shape), kd, multiple_hits=False)
        first = np.full(len(kd), np.inf)
        first[hidx] = np.linalg.norm(hloc - eye, axis=1)
        visible[np.flatnonzero(inside)] = np.linalg.norm(rel[inside], axis=1) <= first + tolerance
    return visible


def depth_scan(
    vertices: np.ndarray,
    faces: np.ndarray,
    rng: np.random.Generator,
    *,
    distance: float = 3.0,
    azimuth_deg: float = 0.0,
    elevation_deg: float = 0.0,
    image_size: Sequence[int] = (320, 240),
    fov_y_deg: float = 43.0,
    noise_base: float = 0.001,
    noise_quadratic: float = 0.001,
    quantisation: float = 0.0015,
    max_incidence_deg: float = 85.0,
    keypoints: np.ndarray | None = None,
    keypoint_tolerance: float = 0.1,
) -> Variant:
    """A single-view virtual depth scan with a pinhole camera (Kinect-like; see the module docstring).

    Parameters
    ----------
    vertices, faces : (V, 3) float, (F, 3) int
    rng : numpy Generator or int seed
    distance, azimuth_deg, elevation_deg : float
        The viewpoint, see :func:`camera_frame` (distance in unit radii).
    image_size, fov_y_deg : (width, height) int, float
        Sensor resolution (one ray per pixel) and vertical field of view (Kinect v1: 43 degrees).
    noise_base, noise_quadratic, quantisation : float
        Depth noise std ``noise_base + noise_quadratic * z**2`` (unit radii) and disparity step (inverse unit
        radii: the depth step at ``z = 1``, growing as ``z**2``); zeros turn them off.
    max_incidence_deg : float
        Drop grazing hits whose ray meets the surface further than this from the normal.
    keypoints, keypoint_tolerance : (K, 3) float or None, float
        Passed through; ``keypoints_visible`` says which the camera sees (:func:`keypoint_visibility`,
        tolerance in unit radii).

    Returns
    -------
    Variant
        Point cloud; ``gt`` = nearest corner of the hit triangle; ``params["eye"]`` the camera centre.
    """
    V, F = check_mesh(vertices, faces, "depth_scan")
    rng = as_generator(rng)
    W, H = (_count("image_size", s) for s in image_size)
    fov = float(fov_y_deg)
    if not 0 < fov < 180:
        raise InputError(f"fov_y_deg must lie in (0, 180), got {fov_y_deg!r}")
    for n_, v_ in (("noise_base", noise_base), ("noise_quadratic", noise_quadratic), ("quantisation", quantisation)):
        _positive(n_, v_, allow_zero=True)
    _, r = unit_radius(V)
    eye, fwd, right, up = camera_frame(V, distance=distance, azimuth_deg=azimuth_deg, elevation_deg=elevation_deg)
    mesh = trimesh.Trimesh(V, F, process=False)
    loc, ray_dirs, tri = first_hits(mesh, eye, pixel_rays(fwd, right, up, W, H, fov), max_incidence_deg)
    gt = nearest_corner(V, F, tri.astype(np.int64), loc)
    pts = sensor_points(loc, ray_dirs, eye, fwd, r, rng, noise_base, noise_quadratic, quantisation)
    tan = np.tan(np.radians(fov) / 2.0)
    kp = None if keypoints is None else np.asarray(keypoints, dtype=np.float64)
    kv = None if kp is None else keypoint_visibility(kp, mesh, eye, (fwd, right, up), (tan * W / H, tan),
                                                     keypoint_tolerance * r)
    params = {"distance": float(distance), "azimuth_deg": float(azimuth_deg), "elevation_deg": float(elevation_deg),
              "image_size": [W, H], "fov_y_deg": fov, "noise_base": float(noise_base),
              "noise_quadratic": float(noise_quadratic), "quantisation": float(quantisation),
              "max_incidence_deg": float(max_incidence_deg), "keypoint_tolerance": float(keypoint_tolerance),
              "eye": eye.tolist()}  # this order is kept in variants.json
    return Variant(pts, None, gt, "depth_scan", params, keypoints=kp, keypoints_visible=kv)
