"""Small meshes and a distance oracle shared by the tests of the benchmark variants."""

import igl
import numpy as np
import trimesh


def ellipsoid_body():
    """An ellipsoid 'body' (642 vertices), Y up, in metres-like units off the origin: (V, 3), (F, 3)."""
    m = trimesh.creation.icosphere(3)
    return m.vertices * np.array([0.3, 0.9, 0.2]) + np.array([0.1, 1.0, -0.2]), np.asarray(m.faces)


def dist_to_mesh(P, V, F):
    """Exact distance of each point to the mesh (libigl), (N,)."""
    d2, _, _ = igl.point_mesh_squared_distance(np.asarray(P, float), np.asarray(V, float), np.asarray(F, np.int64))
    return np.sqrt(d2)
