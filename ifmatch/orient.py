"""Input conventions: which way is up, which way the shape faces, its unit and offset, decided by the model.

Files arrive Y up or Z up (either sign, tilted by a few degrees), facing anywhere, in metres, centimetres or
millimetres, off-centre. The model was trained in one canonical frame (Y up, facing +Z, bounding-box centred,
unit sphere), so before a fit (:mod:`ifmatch.infer`) the input is turned into that frame. Scale and offset
are the normalisation's (bounding-box centre, largest norm), which depends on the frame: it is recomputed in
each hypothesis' frame (:func:`frame_normalisation`), never taken from the file's axes.

The decision comes from the model's own evidence, in three steps (:func:`decide`):

1. **Hypotheses** (:func:`hypotheses`): rotations ``yaw(theta) @ up_to_y(u)`` for up directions ``u`` among the
   six signed file axes and the four signed first principal axes of the input (these absorb a tilt), and
   ``n_yaw`` facings about each.
2. **Coarse ranking** (:func:`coarse_scores`): for every hypothesis, the best symmetric Chamfer between the
   input (in that frame) and the deformed templates of a fixed spread of training latents; cheap: the
   templates are deformed once, the rotations only turn the input.
3. **Refinement and scoring** (:func:`two_rounds`, :func:`refine`): the best few hypotheses, always with the
   facing turned by 180 degrees of the best ones (a plain Chamfer confuses front and back: the calibration
   showed it), get short Chamfer fits from their best retrieved latents, in two rounds (the best of round 1
   continue), then the fitted energy (:func:`fit_energies`) decides: both Chamfer directions, the SDF terms of Eq. 7 on the input (|f| on its points; the angle
   between the SDF gradient and the input's normals for a mesh), the latent's Mahalanobis distance to the
   training latents and the deformation's regularity. :func:`rule_score` combines them (the weights were
   chosen on validation bodies: ``data_scripts/orientation_study.py``, docs/results/orientation/).

:func:`describe` turns a decision into the line ``ifmatch match`` prints (up axis, tilt, yaw, unit guess,
offset); :func:`fit_quality` is the fit-quality figure and :func:`is_poor` its warning rule.
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from scipy.spatial import cKDTree

from . import losses
from .config import ORIENT_AXES
from .data.io import NORMALISATION_MARGIN, Normalisation
from .errors import InputError

__all__ = ["AXES", "axis_vector", "up_to_y", "yaw_rotation", "hypotheses", "frame_normalisation",
           "coarse_scores", "fit_energies", "rule_score", "refine", "decide", "Decision", "describe",
           "rotation_angle_deg", "fit_quality", "is_poor", "RULES", "turned_decision", "facing_choice",
           "facing_candidates", "FACING_CANDIDATES"]

AXES = ORIENT_AXES
#: a scoring rule: weights of the terms of :func:`fit_energies` in :func:`rule_score`
RULES: dict[str, dict[str, float]] = {
    "chamfer": {"log_chamfer": 1.0},
    "chamfer_in": {"log_chamfer_in": 1.0},
    "sdf": {"log_sdf_abs": 1.0},
    "normal": {"log_normal": 1.0},
    "chamfer+sdf": {"log_chamfer": 1.0, "log_sdf_abs": 1.0},
    "chamfer+normal": {"log_chamfer": 1.0, "log_normal": 1.0},
    "chamfer+sdf+normal": {"log_chamfer": 1.0, "log_sdf_abs": 1.0, "log_normal": 1.0},
    "chamfer+mahal": {"log_chamfer": 1.0, "mahal": 0.1},
    "chamfer+deform": {"log_chamfer": 1.0, "log_det": 1.0},
    "all": {"log_chamfer": 1.0, "log_sdf_abs": 1.0, "log_normal": 1.0, "mahal": 0.1, "log_det": 1.0},
}
DEFAULT_RULE = "chamfer"  # InferConfig.orient_rule's default


# ----------------------------------------------------------------------------------------------------------
# rotations
def axis_vector(axis: str) -> np.ndarray:
    """(3,) the unit vector of a signed axis name (``"x"``, ``"-z"``, ...; case-insensitive)."""
    a = str(axis).strip().lower()
    if a.lstrip("+") in AXES:
        a = a.lstrip("+")
    if a not in AXES:
        raise InputError(f"up axis must be one of {', '.join(AXES)}, got {axis!r}")
    v = np.zeros(3)
    v["xyz".index(a[-1])] = -1.0 if a.startswith("-") else 1.0
    return v


def up_to_y(u: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking the unit vector ``u`` to +Y (180 degrees about X for -Y)."""
    u = np.asarray(u, np.float64) / np.linalg.norm(u)
    y = np.array([0.0, 1.0, 0.0])
    c = float(u @ y)
    if c < -1 + 1e-9:
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross(u, y)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + K + K @ K / (1 + c)


def yaw_rotation(deg: float) -> np.ndarray:
    """(3, 3) rotation by ``deg`` degrees about +Y (the canonical up axis)."""
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle (degrees) of a rotation matrix: the geodesic distance of ``R`` to the identity."""
    return math.degrees(math.acos(float(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


def principal_axes(points: np.ndarray) -> np.ndarray:
    """(3, 3) rows: the principal axes of ``points`` (N, 3), largest variance first."""
    x = np.asarray(points, np.float64)
    x = x - x.mean(0)
    _, vec = np.linalg.eigh(x.T @ x / max(len(x), 1))
    return vec[:, ::-1].T.copy()


def hypotheses(points: np.ndarray, n_yaw: int = 12, *, principal: bool = True,
               ups: tuple[str, ...] = AXES) -> list[dict]:
    """Orientation hypotheses: each a rotation (input frame -> canonical) ``yaw(theta) @ up_to_y(u)``.

    Parameters
    ----------
    points : (N, 3) the input's points (any frame).
    n_yaw : facings per up direction, at equal steps from 0 degrees.
    principal : also use the four signed first two principal axes of the points as up directions.
    ups : the signed file axes used as up directions.

    Returns
    -------
    list of dict with ``rotation`` (3, 3), ``up`` (3,) the input-frame up direction, ``source`` ("axis" or
    "pca"), ``up_name`` and ``yaw`` (degrees).
    """
    if n_yaw < 1:
        raise InputError(f"n_yaw must be positive, got {n_yaw}")
    dirs = [(axis_vector(a), "axis", a) for a in ups]
    if principal:
        for i, v in enumerate(principal_axes(points)[:2]):  # a body's height is its first or second axis
            for sgn in (1.0, -1.0):
                dirs.append((sgn * v, "pca", f"{'+' if sgn > 0 else '-'}pc{i + 1}"))
    out = []
    for u, src, name in dirs:
        U = up_to_y(u)
        for k in range(n_yaw):
            yaw = 360.0 * k / n_yaw
            out.append({"rotation": yaw_rotation(yaw) @ U, "up": u, "source": src, "up_name": name, "yaw": yaw})
    return out


def frame_normalisation(vertices: np.ndarray, rotation: np.ndarray,
                        margin: float = NORMALISATION_MARGIN) -> Normalisation:
    """The normalisation of ``vertices`` whose result, turned by ``rotation``, is bounding-box centred.

    ``rotation @ normalisation.apply(x)`` is what the model sees: centred at the bounding box of the
    rotated shape (the bounding box depends on the frame) and scaled into the unit sphere like
    :func:`ifmatch.data.io.normalise` (which this equals for the identity).
    """
    v = np.asarray(vertices, np.float64)
    R = np.asarray(rotation, np.float64)
    vr = v @ R.T
    centre = R.T @ (0.5 * (vr.min(0) + vr.max(0)))
    radius = float(np.linalg.norm(v - centre, axis=1).max())
    if radius <= 0:
        raise InputError("normalise: all vertices coincide, cannot scale")
    return Normalisation(centre=centre, scale=radius * margin)


# ----------------------------------------------------------------------------------------------------------
# coarse ranking
def spread_latents(latents: torch.Tensor, n: int) -> np.ndarray:
    """Indices of ``n`` training latents spread by farthest-point sampling from the one nearest the mean."""
    z = latents.detach().cpu().numpy().astype(np.float64)
    n = min(n, len(z))
    idx = [int(np.argmin(((z - z.mean(0)) ** 2).sum(1)))]
    d = ((z - z[idx[0]]) ** 2).sum(1)
    while len(idx) < n:
        j = int(np.argmax(d))
        idx.append(j)
        d = np.minimum(d, ((z - z[j]) ** 2).sum(1))
    return np.asarray(idx)


def batched_chamfer(d: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(C,) symmetric Chamfer (squared distances, means) between each of ``C`` point sets and one set.

    Parameters
    ----------
    d : (C, P, 3) float tensor, e.g. deformed templates; x : (N, 3) float tensor, e.g. the input.
    """
    D = torch.cdist(d, x[None].expand(len(d), -1, -1)) ** 2  # (C, P, N)
    return D.min(2).values.mean(1) + D.min(1).values.mean(1)


def _chamfer(tree_a: cKDTree, a: np.ndarray, tree_b: cKDTree, b: np.ndarray) -> float:
    da, _ = tree_b.query(a, k=1, workers=1)
    db, _ = tree_a.query(b, k=1, workers=1)
    return float((da ** 2).mean() + (db ** 2).mean())


@torch.no_grad()
def deformed_training_templates(fitter, rng: np.random.Generator, n_template: int = 192) -> torch.Tensor:
    """(M, P, 3) the template (``n_template`` surface samples) deformed by every training latent."""
    t = fitter.t_surface[rng.choice(len(fitter.t_surface), min(n_template, len(fitter.t_surface)), replace=False)]
    z = fitter.train_latents
    return torch.cat([fitter.model.deform(z[i:i + 64], t[None].expand(len(z[i:i + 64]), -1, -1))
                      for i in range(0, len(z), 64)])


def _input_in_frame(vertices: np.ndarray, sub: np.ndarray, R: np.ndarray) -> torch.Tensor:
    return torch.as_tensor(frame_normalisation(vertices, R).apply(sub) @ np.asarray(R).T, dtype=torch.float32)


@torch.no_grad()
def coarse_scores(fitter, vertices: np.ndarray, hyps: list[dict], templates: torch.Tensor,
                  rng: np.random.Generator, *, n_latents: int = 32, n_input: int = 384) -> np.ndarray:
    """(H,) for each hypothesis the best symmetric Chamfer over a spread of training latents.

    The input (``vertices``, original frame; ``n_input`` of its points) is normalised in each hypothesis'
    frame (:func:`frame_normalisation`) and compared with the deformed templates (canonical frame,
    :func:`deformed_training_templates`) of ``n_latents`` training latents (:func:`spread_latents`).
    """
    d = templates[torch.as_tensor(spread_latents(fitter.train_latents, n_latents))]
    v = np.asarray(vertices, np.float64)
    sub = v[rng.choice(len(v), min(n_input, len(v)), replace=False)]
    return np.array([float(batched_chamfer(d, _input_in_frame(v, sub, h["rotation"])).min()) for h in hyps])


# ----------------------------------------------------------------------------------------------------------
# refinement: short fits scored by the fitted energy
def latent_statistics(latents: torch.Tensor, shrink: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """Mean (L,) and inverse covariance (L, L) of the training latents (covariance shrunk to its diagonal)."""
    z = latents.detach().cpu().numpy().astype(np.float64)
    mu = z.mean(0)
    C = np.cov(z, rowvar=False) if len(z) > 1 else np.eye(z.shape[1])
    C = (1 - shrink) * C + shrink * np.diag(np.diag(C)) + 1e-8 * np.eye(len(mu))
    return mu, np.linalg.inv(C)


def fit_energies(fitter, points: np.ndarray, normals: np.ndarray | None, z: torch.Tensor,
                 rng: np.random.Generator, *, n: int = 1000) -> dict[str, float]:
    """The fitted energy's terms of latent ``z`` against the input ``points`` (canonical normalised frame).

    Parameters
    ----------
    points : (N, 3) input points in the hypothesis' normalised frame; normals : (N, 3) their unit normals
        (a mesh), or None (a point cloud).
    z : (L,) latent; n : points sampled per term.

    Returns
    -------
    dict with ``chamfer`` (symmetric, Eq. 10), ``chamfer_tpl`` (template -> input), ``chamfer_in``
    (input -> template), ``sdf_abs`` (mean |f(x)| on input points: Eq. 7's on-surface term), ``normal``
    (mean 1 - cos(grad f, n); NaN without normals), ``mahal`` (Mahalanobis distance of ``z`` to the training
    latents, divided by sqrt(L)), ``det`` (mean |det(I + grad D) - 1| on template points), ``disp`` (mean |D|).
    """
    if not hasattr(fitter, "_orient_latent_stats"):
        fitter._orient_latent_stats = latent_statistics(fitter.train_latents)
    mu, P = fitter._orient_latent_stats
    pts = np.asarray(points, np.float64)
    pick = rng.choice(len(pts), min(n, len(pts)), replace=False)
    t = fitter.t_surface[rng.choice(len(fitter.t_surface), min(n, len(fitter.t_surface)), replace=False)]
    zz = z.detach()[None]
    with torch.no_grad():
        dt = fitter.model.deform(zz, t[None])[0]
        a, b = losses.ChamferTarget(pts[pick])(dt)
    out = {"chamfer": float(a + b), "chamfer_tpl": float(a), "chamfer_in": float(b)}
    x = torch.as_tensor(pts[pick], dtype=torch.float32)[None].requires_grad_(True)
    if fitter.cfg.model.use_sdfnet:
        f = fitter.model.sdf(zz, x)
        g = losses.spatial_gradient(f, x, create_graph=False)[0]
        out["sdf_abs"] = float(f.detach().abs().mean())
        if normals is not None:
            nn_ = torch.as_tensor(np.asarray(normals, np.float64)[pick], dtype=torch.float32)
            cos = torch.nn.functional.cosine_similarity(g, nn_, dim=-1)
            out["normal"] = float((1 - cos).mean())
        else:
            out["normal"] = float("nan")
    else:
        out["sdf_abs"], out["normal"] = float("nan"), float("nan")
    tq = t[: min(256, len(t))][None].clone().requires_grad_(True)
    y = fitter.model.deform(zz, tq)
    J = losses.jacobian(y, tq, create_graph=False)[0]  # (P, 3, 3) = I + grad D
    out["det"] = float((losses.det3(J) - 1).abs().mean())
    out["disp"] = float((y.detach() - tq.detach()).norm(dim=-1).mean())
    dz = z.detach().cpu().numpy().astype(np.float64) - mu
    out["mahal"] = float(math.sqrt(max(dz @ P @ dz, 0.0) / len(dz)))
    return out


def rule_score(energies: dict[str, float], rule: str | dict[str, float]) -> float:
    """The score of one hypothesis under a rule (lower is better): a weighted sum of its terms.

    ``log_<term>`` is the natural log of a term of :func:`fit_energies` (scale-free: a constant factor on a
    term shifts every hypothesis alike), any other name the term itself. A NaN term (e.g. ``normal`` for a
    point cloud) counts 0, for every hypothesis alike.
    """
    w = RULES[rule] if isinstance(rule, str) else rule
    s = 0.0
    for k, wk in w.items():
        v = energies[k[4:]] if k.startswith("log_") else energies[k]
        v = math.log(max(v, 1e-12)) if k.startswith("log_") else v
        if math.isfinite(v):
            s += wk * v
    return s


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n = np.zeros_like(v)
    for k in range(3):
        np.add.at(n, f[:, k], fn)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def short_fitter(fitter, steps: int, n_points: int = 500, max_target_points: int = 3000):
    """A shallow copy of ``fitter`` (same model) whose stage 2 runs ``steps`` steps on smaller samples."""
    f2 = copy.copy(fitter)
    I = fitter.cfg.infer
    f2.cfg = replace(fitter.cfg, infer=replace(I, stage2_steps=int(steps), n_points=min(n_points, I.n_points),
                                               max_target_points=min(max_target_points, I.max_target_points)))
    return f2


def refine(fitter, inp, hyp: dict, templates: torch.Tensor, rng: np.random.Generator, *, steps: int = 60,
           z0: torch.Tensor | None = None) -> dict:
    """A short fit of one hypothesis and its fitted energy.

    The input is normalised in the hypothesis' frame, the best training latent there is retrieved (Chamfer
    against ``templates``, :func:`deformed_training_templates`), refined by ``steps`` Chamfer steps (``Fitter.stage2``), and scored by
    :func:`fit_energies`; with ``z0`` (a latent of an earlier round) the steps continue from it instead.
    Returns the hypothesis with ``latent``, ``energies``, ``normalisation``, ``seconds``.
    """
    t0 = time.perf_counter()
    R = np.asarray(hyp["rotation"], np.float64)
    v = np.asarray(inp.shape.vertices, np.float64)
    norm = frame_normalisation(v, R)
    h_inp = replace(inp, points=norm.apply(v), normalisation=norm, rotations=[R], rng=rng, t0=t0, deadline=None,
                    cuts=[], _samples={})
    f2 = short_fitter(fitter, steps)
    if z0 is None:
        sub = v[rng.choice(len(v), min(384, len(v)), replace=False)]
        with torch.no_grad():
            c = batched_chamfer(templates, _input_in_frame(v, sub, R))
        j = int(torch.argmin(c))
        z0, c0 = fitter.train_latents[j].clone(), float(c[j])
    else:
        j, c0 = -1, float("nan")
    z, hist = f2.stage2(h_inp, z0, R)
    pts = h_inp.rotated(R)
    normals = None
    if inp.shape.is_mesh:
        normals = _vertex_normals(v, inp.shape.faces) @ R.T
    e = fit_energies(fitter, pts, normals, z, rng)
    return {**hyp, "latent": z.detach().clone(), "energies": e, "normalisation": norm,
            "retrieval_chamfer": c0, "retrieved": j, "steps": len(hist), "seconds": time.perf_counter() - t0}


def _partner(hyps: list[dict], h: int) -> int:
    """Index of the hypothesis with the same up direction as ``h`` and the facing turned by 180 degrees."""
    target = (hyps[h]["yaw"] + 180.0) % 360.0
    same = [i for i, g in enumerate(hyps) if g["up_name"] == hyps[h]["up_name"]]
    return min(same, key=lambda i: abs(((hyps[i]["yaw"] - target) + 180.0) % 360.0 - 180.0))


def pick_for_refinement(hyps: list[dict], coarse: np.ndarray, k: int, min_angle: float = 40.0,
                        partners: int = 1) -> list[int]:
    """The ``k`` best hypotheses (lowest ``coarse``) at least ``min_angle`` degrees apart, plus the 180-degree
    partners (:func:`_partner`) of the best ``partners`` of them."""
    order = np.argsort(coarse, kind="stable")
    chosen: list[int] = []
    for i in order:
        if len(chosen) >= k:
            break
        R = hyps[i]["rotation"]
        if all(rotation_angle_deg(R @ hyps[j]["rotation"].T) >= min_angle for j in chosen):
            chosen.append(int(i))
    for b in list(chosen[:partners]):
        p = _partner(hyps, b)
        if all(rotation_angle_deg(hyps[p]["rotation"] @ hyps[j]["rotation"].T) >= min_angle for j in chosen):
            chosen.append(p)
    return chosen


def local_grid(fitter, vertices: np.ndarray, R: np.ndarray, z: torch.Tensor, rng: np.random.Generator, *,
               step: float = 8.0, n_step: int = 2) -> np.ndarray:
    """A finer local grid around rotation ``R``: tilts about canonical X and Z and yaws, ``step`` degrees apart.

    Each candidate ``dR @ R`` is scored by the symmetric Chamfer between the input (normalised in its
    frame) and the template deformed by ``z``; returns the best rotation (``R`` itself if nothing is better).
    """
    t = fitter.t_surface[rng.choice(len(fitter.t_surface), min(512, len(fitter.t_surface)), replace=False)]
    with torch.no_grad():
        d = fitter.model.deform(z.detach()[None], t[None])[0].numpy().astype(np.float64)
    td = cKDTree(d)
    v = np.asarray(vertices, np.float64)
    sub = v[rng.choice(len(v), min(2048, len(v)), replace=False)]
    offs = [step * k for k in range(-n_step, n_step + 1)]
    best, best_R = math.inf, R
    for ax in offs:
        for az in offs:
            for ay in offs:
                dR = _rot_x(ax) @ _rot_z(az) @ yaw_rotation(ay)
                Rc = dR @ R
                x = frame_normalisation(v, Rc).apply(sub) @ Rc.T
                c = _chamfer(td, d, cKDTree(x), x)
                if c < best - 1e-12:
                    best, best_R = c, Rc
    return best_R


def _rot_x(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _rot_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def two_rounds(fitter, inp, hyps: list[dict], coarse: np.ndarray, templates: torch.Tensor,
               rng: np.random.Generator, first_round: list | None = None) -> list[dict]:
    """Successive halving of the hypotheses by short fits (``infer.orient_*``); returns the last round's.

    Round 1: the ``orient_refine`` best coarse hypotheses (40 degrees apart) and the partners of the best two
    get ``orient_first_steps`` Chamfer steps each. Round 2: the ``orient_keep`` best of them under the rule,
    and the partner of the best, continue for ``orient_steps`` steps. Each result carries its ``coarse``,
    ``round`` and rule ``score``; ``first_round``, a list, receives round 1's.
    """
    I = fitter.cfg.infer

    def run(i, steps, z0=None, rnd=1):
        r = refine(fitter, inp, hyps[i], templates, rng, steps=steps, z0=z0)
        r.update(index=i, coarse=float(coarse[i]), round=rnd, score=rule_score(r["energies"], I.orient_rule))
        return r

    first = {i: run(i, I.orient_first_steps) for i in pick_for_refinement(hyps, coarse, I.orient_refine,
                                                                           partners=2)}
    if first_round is not None:
        first_round.extend(first.values())
    if I.orient_keep >= len(first) or I.orient_steps <= 0:
        return list(first.values())
    keep = pick_for_refinement(hyps, np.array([first[i]["score"] if i in first else np.inf
                                               for i in range(len(hyps))]), I.orient_keep, partners=1)
    # a kept hypothesis that round 1 did not fit (the partner of its best) starts from its retrieved latent
    return [run(i, I.orient_steps, first[i]["latent"], 2) if i in first
            else run(i, I.orient_first_steps + I.orient_steps, None, 2) for i in keep]


# ----------------------------------------------------------------------------------------------------------
# the decision
@dataclass
class Decision:
    """The orientation chosen for one input.

    rotation : (3, 3) input frame -> canonical; normalisation : the input's normalisation in that frame;
    how : "search", "given" (``--up`` / ``--yaw``) or "canonical"; scores : per refined hypothesis, its
    up direction, yaw, coarse Chamfer, energies and rule score; margin : second-best minus best rule score
    (NaN with a single hypothesis); seconds : time spent deciding; alternatives : (3, 3) rotations of the
    search's other round-2 survivors, best first (``infer.orient_facing_candidates=survivors`` fits them in full).
    """

    rotation: np.ndarray
    normalisation: Normalisation
    how: str
    scores: list = field(default_factory=list)
    margin: float = float("nan")
    seconds: float = 0.0
    alternatives: list = field(default_factory=list)


def turned_decision(decision: Decision, vertices: np.ndarray) -> Decision:
    """``decision`` with the facing turned by 180 degrees about the decided up axis (its front/back partner),
    the normalisation recomputed in that frame (``infer.orient_facing_check`` fits both in full)."""
    R = yaw_rotation(180.0) @ np.asarray(decision.rotation, np.float64)
    return Decision(R, frame_normalisation(vertices, R), decision.how, scores=decision.scores,
                    margin=decision.margin, seconds=0.0)


#: How the facing check chooses between the decided facing and its 180-degree partner (``infer.orient_facing_rule``).
FACING_RULES = ("auto", "chamfer", "unexplained")


def resolve_facing_rule(rule: str, is_mesh: bool) -> str:
    """The rule the facing check applies to one input: ``"auto"`` is ``"unexplained"`` for a mesh and
    ``"chamfer"`` for a point cloud (each chosen on the open-world validation bodies: the unexplained share
    decided fewer meshes back to front, and on clouds the two rules tied, so clouds keep the first rule)."""
    if rule not in FACING_RULES:
        raise InputError(f"infer.orient_facing_rule must be one of {list(FACING_RULES)}, got {rule!r}")
    if rule == "auto":
        return "unexplained" if is_mesh else "chamfer"
    return rule


def facing_choice(file_scores: list[float], unexplained: list[float], rule: str = "chamfer") -> int:
    """Which of the facing check's full fits to keep (index 0: the search's decision; the others its
    alternatives, :func:`facing_candidates`).

    ``"chamfer"``: the lowest final Chamfer in file units. ``"unexplained"``: the lowest share of input points the
    fitted template leaves unexplained (farther than ``infer.outlier_threshold``), ties broken by the Chamfer.
    ``"auto"`` must be resolved first (:func:`resolve_facing_rule`). A tie keeps the earlier fit.
    """
    if rule not in ("chamfer", "unexplained"):
        raise InputError(f"facing rule must be 'chamfer' or 'unexplained' (resolve 'auto' first), got {rule!r}")
    if len(file_scores) != len(unexplained) or not file_scores:
        raise InputError(f"facing check: {len(file_scores)} Chamfer figures for {len(unexplained)} shares")
    keys = [(u, c) if rule == "unexplained" else (c,) for u, c in zip(unexplained, file_scores)]
    return min(range(len(keys)), key=lambda i: (keys[i], i))


def facing_keeps_turned(file_scores: list[float], unexplained: list[float], rule: str = "chamfer") -> bool:
    """Whether the facing check keeps the turned fit (index 1) over the decided one (index 0)
    (:func:`facing_choice` of two fits)."""
    return facing_choice(file_scores[:2], unexplained[:2], rule) == 1


#: Which frames the facing check fits in full beside the decided one (``infer.orient_facing_candidates``).
FACING_CANDIDATES = ("turned", "survivors")


def facing_candidates(decision: Decision, vertices: np.ndarray, mode: str = "turned",
                      min_angle: float = 40.0) -> list[tuple[str, Decision]]:
    """The frames the facing check fits in full beside ``decision``, each with its label.

    ``"turned"``: the decided frame turned by 180 degrees about up (:func:`turned_decision`). ``"survivors"``:
    the search's other round-2 survivors (``decision.alternatives``, labelled ``survivor1``, ...), and the
    turned frame unless a survivor lies within ``min_angle`` degrees of it (then that survivor, whose short fit
    the search already preferred, stands for the turned facing). A survivor within ``min_angle`` of the decision
    itself is left out.
    """
    if mode not in FACING_CANDIDATES:
        raise InputError(f"infer.orient_facing_candidates must be one of {list(FACING_CANDIDATES)}, got {mode!r}")
    turned = turned_decision(decision, vertices)
    if mode == "turned":
        return [("turned", turned)]
    v = np.asarray(vertices, np.float64)
    out: list[tuple[str, Decision]] = []
    for k, R in enumerate(decision.alternatives, start=1):
        R = np.asarray(R, np.float64)
        if rotation_angle_deg(R @ np.asarray(decision.rotation).T) < min_angle:
            continue
        out.append((f"survivor{k}", Decision(R, frame_normalisation(v, R), decision.how, scores=decision.scores,
                                             margin=decision.margin, seconds=0.0)))
    if all(rotation_angle_deg(d.rotation @ turned.rotation.T) >= min_angle for _, d in out):
        out.insert(0, ("turned", turned))
    return out


def given_rotation(points: np.ndarray, up: str | None, yaw: float | None) -> np.ndarray:
    """The rotation of a user's ``--up`` / ``--yaw`` (defaults: +Y up, yaw 0)."""
    U = up_to_y(axis_vector(up)) if up else np.eye(3)
    return yaw_rotation(float(yaw or 0.0)) @ U


def decide(fitter, inp, rng: np.random.Generator) -> Decision:
    """The orientation of a prepared input (:class:`ifmatch.infer.FitInput`) under ``fitter.cfg.infer``.

    ``infer.orient``: "canonical" keeps the file's frame (today's fit); "search" runs the three steps of
    the module docstring, unless ``infer.orient_up`` / ``infer.orient_yaw`` fix it.
    """
    I = fitter.cfg.infer
    if I.orient_rule not in RULES:
        raise InputError(f"infer.orient_rule must be one of {list(RULES)}, got {I.orient_rule!r}")
    t0 = time.perf_counter()
    v = np.asarray(inp.shape.vertices, np.float64)
    if I.orient == "canonical" and I.orient_up is None and I.orient_yaw is None:
        return Decision(np.eye(3), inp.normalisation, "canonical")
    if I.orient_up is not None or I.orient_yaw is not None:
        R = given_rotation(v, I.orient_up, I.orient_yaw)
        return Decision(R, frame_normalisation(v, R), "given", seconds=time.perf_counter() - t0)
    hyps = hypotheses(v, I.orient_yaws, principal=I.orient_principal)
    templates = deformed_training_templates(fitter, rng)
    coarse = coarse_scores(fitter, v, hyps, templates, rng, n_latents=I.orient_latents)
    refined = two_rounds(fitter, inp, hyps, coarse, templates, rng)
    order = sorted(range(len(refined)), key=lambda j: refined[j]["score"])
    best = refined[order[0]]
    R = best["rotation"]
    if I.orient_local:
        R = local_grid(fitter, v, R, best["latent"], rng)
    margin = refined[order[1]]["score"] - best["score"] if len(order) > 1 else float("nan")
    scores = [{"up": [round(float(a), 4) for a in r["up"]], "up_name": r["up_name"], "yaw": r["yaw"],
               "coarse": r["coarse"], "round": r["round"], "score": r["score"], **r["energies"]} for r in refined]
    alternatives = [np.asarray(refined[j]["rotation"], np.float64) for j in order[1:]]
    return Decision(R, frame_normalisation(v, R), "search", scores=scores, margin=float(margin),
                    seconds=time.perf_counter() - t0, alternatives=alternatives)


# ----------------------------------------------------------------------------------------------------------
# reporting
def _unit_guess(height: float) -> str:
    for unit, lo, hi in (("m", 0.5, 3.0), ("cm", 50.0, 300.0), ("mm", 500.0, 3000.0)):
        if lo <= height <= hi:
            return f"1 unit = 1 {unit}"
    return "unit unknown"


def describe(rotation: np.ndarray, vertices: np.ndarray, normalisation: Normalisation) -> dict:
    """What a rotation says about the input's conventions, for printing and for ``FitResult.orientation``.

    Returns
    -------
    dict with ``up_axis`` (the signed file axis nearest the decided up direction), ``tilt_deg`` (angle
    between them), ``yaw_deg`` (facing about the up axis, 0 = the canonical frame's facing after
    :func:`up_to_y` of that axis), ``height`` (extent along up, file units), ``unit`` (a guess from a
    human's height), ``offset`` (the normalisation centre, file units), ``rotation`` (as a list).
    """
    R = np.asarray(rotation, np.float64)
    u = R.T @ np.array([0.0, 1.0, 0.0])  # input-frame direction that becomes up
    i = int(np.argmax(np.abs(u)))
    name = ("-" if u[i] < 0 else "") + "xyz"[i]
    tilt = math.degrees(math.acos(float(np.clip(abs(u[i]), -1, 1))))
    # the residual after the nearest axis' up_to_y: a yaw (plus the tilt)
    Rres = R @ up_to_y(axis_vector(name)).T
    f = Rres @ np.array([0.0, 0.0, 1.0])
    yaw = math.degrees(math.atan2(f[0], f[2])) % 360.0
    v = np.asarray(vertices, np.float64)
    h = v @ u
    height = float(h.max() - h.min())
    return {"up_axis": name, "tilt_deg": round(tilt, 2), "yaw_deg": round(yaw, 2), "height": height,
            "unit": _unit_guess(height), "offset": [float(c) for c in normalisation.centre],
            "rotation": R.tolist()}


def fit_quality(points: np.ndarray, template: np.ndarray, score: float, margin: float,
                threshold: float) -> dict[str, float]:
    """The fit-quality figure of one fit.

    Parameters
    ----------
    points : (N, 3) the input's points; template : (T, 3) the fitted deformed template; both in the
        normalised fitted frame (unit sphere).
    score : the fit's final symmetric Chamfer (Eq. 10, squared distances); margin : the orientation
        decision's margin (NaN without a search); threshold : the outlier distance (``infer.outlier_threshold``).

    Returns
    -------
    dict: ``chamfer_rel`` (sqrt of the final Chamfer: an RMS distance relative to the shape's radius),
    ``unexplained`` (share of input points farther than ``threshold`` from the fitted template),
    ``p95`` (95th percentile of those distances), ``margin``.
    """
    d, _ = cKDTree(np.asarray(template, np.float64)).query(np.asarray(points, np.float64), k=1, workers=1)
    return {"chamfer_rel": float(math.sqrt(max(score, 0.0))), "unexplained": float((d > threshold).mean()),
            "p95": float(np.percentile(d, 95)), "margin": float(margin)}


def is_poor(quality: dict, max_unexplained: float, max_chamfer_rel: float) -> bool:
    """The warning rule: a fit is poor when too many input points are unexplained or the Chamfer is high."""
    return bool(quality.get("unexplained", 0.0) > max_unexplained or quality.get("chamfer_rel", 0.0) > max_chamfer_rel)
