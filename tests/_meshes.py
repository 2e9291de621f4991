"""Small meshes and a distance oracle shared by the tests of the benchmark variants, the baselines and the
spectral map refinement."""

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


def asymmetric_blob(subdiv: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """An ellipsoid with three unequal axes and two bumps at generic places: no intrinsic symmetry."""
    m = trimesh.creation.icosphere(subdiv)
    v = m.vertices
    r = (1.0 + 0.25 * np.exp(-8 * np.sum((v - [0.6, 0.5, 0.6]) ** 2, 1))
         + 0.15 * np.exp(-6 * np.sum((v - [-0.7, 0.2, -0.3]) ** 2, 1)))
    return v * r[:, None] * [1.6, 1.0, 0.7], np.asarray(m.faces)


def permuted(V, F, seed):
    """The same mesh with vertices in another order: returns (V2, F2, p2p_src_to_tgt ground truth)."""
    perm = np.random.default_rng(seed).permutation(len(V))  # new vertex j = old vertex perm[j]
    inv = np.argsort(perm)  # old vertex i -> new vertex inv[i]
    return V[perm], inv[F], inv
