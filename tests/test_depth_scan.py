"""The virtual depth scan: front side only, self-occlusion, noise growing with depth, keypoint visibility."""

import numpy as np
import trimesh
from _meshes import dist_to_mesh as _dist_to_mesh

from ifmatch.data import depth_scan as D
from ifmatch.data.corrupt import unit_radius


def test_depth_scan_front_side_only():
    m = trimesh.creation.icosphere(4)
    V, F = m.vertices, np.asarray(m.faces)
    v = D.depth_scan(V, F, np.random.default_rng(0), distance=3.0, image_size=(120, 90),
                     noise_base=0.0, noise_quadratic=0.0, quantisation=0.0)
    assert len(v.points) > 500
    assert np.all(V[v.gt, 2] > 0) and np.all(v.points[:, 2] > 0)  # camera at +Z: no back-side point
    assert _dist_to_mesh(v.points, V, F).max() < 1e-6  # noise off: exactly on the surface
    # a camera behind the shape sees the other half
    back = D.depth_scan(V, F, np.random.default_rng(0), azimuth_deg=180.0, image_size=(60, 45))
    assert np.all(V[back.gt, 2] < 0)


def test_depth_scan_self_occlusion():
    front = trimesh.creation.icosphere(3, radius=1.0)
    hidden = trimesh.creation.icosphere(3, radius=0.4)
    side = trimesh.creation.icosphere(3, radius=0.4)
    hidden.apply_translation([0, 0, -2.0])  # directly behind the big sphere, seen from +Z
    side.apply_translation([2.0, 0, -2.0])  # behind too, but off to the side: visible
    parts = [front, hidden, side]
    V = np.concatenate([p.vertices for p in parts])
    offs = np.cumsum([0] + [len(p.vertices) for p in parts])
    F = np.concatenate([p.faces + o for p, o in zip(parts, offs)])
    v = D.depth_scan(V, F, np.random.default_rng(0), distance=4.0, image_size=(160, 120), fov_y_deg=60)
    part = np.searchsorted(offs, v.gt, side="right") - 1
    assert (part == 0).sum() > 100 and (part == 2).sum() > 10
    assert (part == 1).sum() == 0  # occluded by the nearer sphere


def test_depth_scan_noise_grows_with_depth_and_keypoints():
    m = trimesh.creation.icosphere(4)
    V, F = m.vertices, np.asarray(m.faces)
    kp = np.array([[0, 0, 0.95], [0, 0, -0.95], [0, 0, 0.0], [40.0, 0, 0]])
    res = []
    for dist in (2.5, 6.0):
        v = D.depth_scan(V, F, np.random.default_rng(0), distance=dist, image_size=(200, 150), fov_y_deg=50,
                         noise_base=0.002, noise_quadratic=0.002, quantisation=0.0, keypoints=kp)
        res.append(_dist_to_mesh(v.points, V, F).mean())
        assert np.array_equal(v.keypoints, kp)
        # just under the front skin: seen; at the back or outside the view: not; centre: 1 radius deep
        assert v.keypoints_visible.tolist() == [True, False, False, False]
    assert res[1] > 2.0 * res[0]
    q = D.depth_scan(V, F, np.random.default_rng(0), image_size=(60, 45), noise_base=0.0, noise_quadratic=0.0,
                     quantisation=0.01)
    eye, fwd, _, _ = D.camera_frame(V)
    z = (q.points - eye) @ fwd / unit_radius(V)[1]
    disparity = 1.0 / z / 0.01
    assert np.allclose(disparity, np.round(disparity), atol=1e-6)  # depth levels on the disparity lattice
    assert 1 < len(np.unique(np.round(disparity))) <= 17  # 1/z spans about 1/3.0 .. 1/2.03
