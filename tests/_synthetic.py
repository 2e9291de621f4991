"""Synthetic ellipsoid data for the training and fitting regression tests (no anny, no preprocessing).

Everything is made from numpy draws (platform-independent streams) with +, *, / and sqrt only (correctly
rounded in IEEE arithmetic), so the data are the same bits on every x86-64 machine; only torch's float32
kernels may differ in the last digits there. ``fake_mesh_samples`` stands in for
``ifmatch.data.sampling.preprocess_mesh`` in the fit tests, so that those tests do not change when the
preprocessing does.
"""

from __future__ import annotations

import numpy as np

R = 0.5  # radius of the template sphere (normalised frame)


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    p = rng.normal(size=(n, 3))
    return p / np.sqrt((p * p).sum(1, keepdims=True))


def _ellipsoid_sdf(p: np.ndarray, axes: np.ndarray) -> np.ndarray:
    """An approximate signed distance to the ellipsoid ``|x / axes| = R`` (negative inside)."""
    q = p / axes
    return (np.sqrt((q * q).sum(1)) - R) * axes.min()


def _shape(rng: np.random.Generator, axes: np.ndarray, vertices: np.ndarray, faces: np.ndarray,
           n_surface: int, n_volume: int) -> dict:
    u = _unit(rng, n_surface)
    surface = R * u * axes
    normals = u / axes
    normals /= np.sqrt((normals * normals).sum(1, keepdims=True))
    shell = _unit(rng, n_volume - n_volume // 4) * (R * (1.0 + 0.1 * rng.normal(size=(n_volume - n_volume // 4, 1))))
    volume = np.concatenate([shell * axes, rng.random((n_volume // 4, 3)) * 2 - 1])
    return {"vertices": vertices * axes, "faces": faces, "surface_points": surface.astype(np.float32),
            "surface_normals": normals.astype(np.float32), "volume_points": volume.astype(np.float32),
            "volume_sdf": _ellipsoid_sdf(volume, axes).astype(np.float32)}


def ellipsoid_training_data(n_shapes: int = 6, seed: int = 0, n_vertices: int = 200, n_faces: int = 300,
                            n_surface: int = 1000, n_volume: int = 2000) -> tuple[dict, list[tuple[str, dict]]]:
    """(template, [(name, shape), ...]) in the layout of ``sampling.preprocess_mesh``: a sphere template and
    ellipsoids of the same (random) connectivity."""
    rng = np.random.default_rng(seed)
    vertices = R * _unit(rng, n_vertices)
    faces = np.stack([rng.permutation(n_vertices)[:3] for _ in range(n_faces)]).astype(np.int64)
    template = _shape(rng, np.ones(3), vertices, faces, n_surface, n_volume)
    template["surface_face_ids"] = rng.integers(0, n_faces, n_surface)
    b = rng.random((n_surface, 3)) + 0.1
    template["surface_barycentric"] = b / b.sum(1, keepdims=True)
    shapes = [(f"ell_{i}", _shape(rng, 0.7 + 0.6 * rng.random(3), vertices, faces, n_surface, n_volume))
              for i in range(n_shapes)]
    return template, shapes


def fake_mesh_samples(vertices: np.ndarray, n_surface: int, n_volume: int, seed: int) -> dict:
    """Surface and volume samples of the sphere-like input ``vertices`` (normalised frame) as a function of the
    vertices and ``seed`` alone: the input's points, their radial directions, and radial offsets with the
    SDF of the sphere of their mean radius."""
    rng = np.random.default_rng(seed)
    v = np.asarray(vertices, np.float64)
    norm = np.sqrt((v * v).sum(1, keepdims=True))
    r = norm.mean()
    i = rng.integers(0, len(v), n_surface)
    j = rng.integers(0, len(v), n_volume)
    vol = v[j] * (1.0 + 0.1 * rng.normal(size=(n_volume, 1)))
    return {"surface_points": v[i], "surface_normals": (v / norm)[i], "volume_points": vol,
            "volume_sdf": np.sqrt((vol * vol).sum(1)) - r}


def ellipsoid_mesh(seed: int, axes=(1.1, 0.8, 0.9), n_vertices: int = 200, scale: float = 1.7,
                   shift=(0.3, -0.2, 0.1)) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of an input ellipsoid in a frame of its own (scaled and moved)."""
    rng = np.random.default_rng(seed)
    v = R * _unit(rng, n_vertices) * np.asarray(axes)
    faces = np.stack([rng.permutation(n_vertices)[:3] for _ in range(2 * n_vertices)]).astype(np.int64)
    return v * scale + np.asarray(shift), faces


def regression_config(loss: str = "paper"):
    """The quick preset of commit 4a741d4, spelled out (so that later changes to the presets do not move the
    recorded regression values), with 3 training steps logged every step and a short, uncapped fit."""
    from ifmatch.config import Config, DataConfig, InferConfig, ModelConfig, TrainConfig, loss_preset

    return Config(
        name="regression",
        data=DataConfig(topology="notoes_collapse10pc", n_train=8, n_test=4, n_surface_pre=2000, n_volume_pre=4000,
                        n_surface=256, n_sdr=256, n_sdf_surface=256, n_sdf_volume=512),
        model=ModelConfig(latent_dim=16, sdf_hidden=32, sdf_layers=1, def_hidden=32, def_layers=1,
                          hyper_hidden=32, hyper_layers=1, dropout=0.0, sdf_dropout=0.0, def_dropout=0.0),
        loss=loss_preset(loss),
        train=TrainConfig(batch_size=4, epochs=5, lr=1e-3, lr_latent=1e-3, checkpoint_every=20, log_every=1,
                          num_threads=1, max_steps=3),
        infer=InferConfig(stage1_steps=6, stage1_lr=1e-3, stage2_steps=6, stage2_lr=1e-3, patience=0,
                          n_points=128, max_target_points=2000, retrieval_points=64, n_restarts=2, n_rotations=4,
                          dense_template_subdiv=0, orient="canonical"),  # the frame as given, as then
    )
