"""A pose sampler for the anny body model (the stand-in for SURREAL's motion-capture poses).

anny ships no pose prior, so poses are drawn from *activity templates* (stand, walk, run, sit, crouch,
arms_up, kick, bend, arms_spread, wide_arms, wide_stance, twist, kneel, and random mixes of these per body
part), each a set of uniform ranges over named anatomical degrees of freedom, plus Gaussian noise, clipped
to per-joint limits. A fraction of the bodies (``bent_fraction``, 10% by default as in the paper's
training set) are drawn from the ``bent`` template: strong bends of the spine with arbitrary limbs.

Angles are anatomical and in degrees; every one is stored in the returned records, and
:func:`pose_tensor` turns records back into the exact pose tensor.

Conventions (anny frame: Z up, -Y is the front, +X is the subject's left; ``local-ref`` parameterisation:
a rotation of each bone about its head, relative to its parent, in world-aligned axes of the rest pose).
Everything is written for the left side; a right-side rotation is the mirror ``S R S``, ``S = diag(-1, 1, 1)``
(anny's convention: rx kept, ry and rz negated).

=================  ============================================================================
DOF                meaning (positive direction)
=================  ============================================================================
hip_flex           thigh forwards (rotation -x)
hip_abd            thigh outwards, away from the midline (-y on the left)
hip_rot            rotation about the vertical axis (z), symmetric range
knee_flex          foot backwards (+x); 0 = straight leg
ankle_flex         plantar flexion, toes down (+x)
ankle_inv          rotation about the foot's long axis (y), symmetric range
spine_flex         forward bend (+x), spread over spine05..spine01
spine_lat          bend towards the subject's left (+y)
spine_twist        rotation about the vertical axis (+z)
neck_*, head_*     as spine_* (neck spread over neck01..neck03)
clav_elev          shrug: lateral end of the clavicle up (-y on the left)
clav_prot          clavicle forwards (-z on the left)
sh_elev            angle between the upper arm and straight down (0 = hanging, 90 = horizontal,
                   180 = straight up); anny's rest A-pose is about 42
sh_plane           plane of elevation: 0 = sideways (frontal plane), 90 = forwards, < 0 backwards
sh_twist           rotation of the arm about its own axis
elbow_flex         anatomical flexion: 0 = straight arm (anny's rest forearm is bent about 43)
wrist_flex         about the elbow's flexion axis
wrist_dev          about the axis normal to the forearm and the flexion axis
=================  ============================================================================

Side-specific DOFs end in ``_l`` / ``_r`` (e.g. ``knee_flex_l``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np
import torch

from ifmatch.data.rng import as_generator
from ifmatch.data import pose_templates as T
from ifmatch.errors import InputError

__all__ = [
    "SIDED_DOFS",
    "MIDLINE_DOFS",
    "JOINT_RANGES",
    "TEMPLATES",
    "DEFAULT_TEMPLATES",
    "PoseRig",
    "sample_angles",
    "sample_poses",
    "pose_tensor",
    "rotations_from_angles",
]

# ---------------------------------------------------------------------------------------------------------
# Degrees of freedom and limits (degrees) of the classic family (the tables live in pose_templates.py).
# Limits are generous but anatomical: no hyperextended knee or elbow, no arm through the torso.
SIDED_DOFS: dict[str, tuple[float, float]] = T.CLASSIC_SIDED_DOFS
MIDLINE_DOFS: dict[str, tuple[float, float]] = T.CLASSIC_MIDLINE_DOFS
JOINT_RANGES: dict[str, tuple[float, float]] = {
    **{f"{k}_{s}": v for k, v in SIDED_DOFS.items() for s in ("l", "r")},
    **MIDLINE_DOFS,
}
ALL_DOFS: tuple[str, ...] = tuple(JOINT_RANGES)

# Body-part groups, used by the "mix" template (legs from one activity, arms from another, ...).
GROUPS: dict[str, tuple[str, ...]] = T.CLASSIC_GROUPS
NEUTRAL: dict[str, tuple[float, float]] = T.NEUTRAL
TEMPLATES: dict[str, dict[str, Any]] = T.CLASSIC_TEMPLATES
DEFAULT_TEMPLATES: tuple[str, ...] = tuple(k for k in TEMPLATES if k != "bent")
MIX_SOURCES: tuple[str, ...] = tuple(k for k in TEMPLATES if k not in ("mix", "bent"))

NOISE_DEG = 4.0  # standard deviation of the per-DOF Gaussian noise added to every template draw

# Bone names (anny rig) driven by each joint. Spine/neck angles are spread over several bones.
SPINE_BONES: tuple[tuple[str, float], ...] = (
    ("spine05", 0.30), ("spine04", 0.25), ("spine03", 0.20), ("spine02", 0.15), ("spine01", 0.10),
)
NECK_BONES: tuple[tuple[str, float], ...] = (("neck01", 0.4), ("neck02", 0.3), ("neck03", 0.3))
SIDED_BONES = {
    "hip": "upperleg01", "knee": "lowerleg01", "ankle": "foot", "clav": "clavicle",
    "shoulder": "upperarm01", "elbow": "lowerarm01", "wrist": "wrist",
}

_S = np.diag([-1.0, 1.0, 1.0])  # the left/right mirror of the anny frame


# ---------------------------------------------------------------------------------------------------------
# Rotations
def _axis_angle(axis: np.ndarray, deg: float) -> np.ndarray:
    """(3, 3) rotation of ``deg`` degrees about ``axis`` (right-handed; Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    t = np.deg2rad(deg)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(t) * k + (1.0 - np.cos(t)) * (k @ k)


_X, _Y, _Z = np.eye(3)


def _swing(u: np.ndarray, d: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``u`` to direction ``d`` (both (3,))."""
    u = u / np.linalg.norm(u)
    d = d / np.linalg.norm(d)
    axis = np.cross(u, d)
    s = np.linalg.norm(axis)
    c = float(np.clip(u @ d, -1.0, 1.0))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        raise InputError("arm direction opposite to the rest direction: swing undefined")
    return _axis_angle(axis, np.rad2deg(np.arctan2(s, c)))


def _angle(u: np.ndarray, v: np.ndarray) -> float:
    c = np.dot(u, v) / (np.linalg.norm(u) * np.linalg.norm(v))
    return float(np.rad2deg(np.arccos(np.clip(c, -1.0, 1.0))))


@dataclass(frozen=True)
class PoseRig:
    """What the sampler needs to know about an anny rig (left-side rest geometry at the mean phenotype).

    Attributes
    ----------
    bone_labels : tuple of str, length bone_count
    upper_arm : (3,) rest direction of the left upper arm (upperarm01 head -> lowerarm01 head)
    forearm : (3,) rest direction of the left forearm (lowerarm01 head -> wrist head)
    upper_arm_r, forearm_r : (3,) the same for the right arm, mirrored into the left-side convention
    """

    bone_labels: tuple[str, ...]
    upper_arm: np.ndarray
    forearm: np.ndarray
    upper_arm_r: np.ndarray
    forearm_r: np.ndarray

    @property
    def bone_count(self) -> int:
        return len(self.bone_labels)

    @property
    def rest_elbow_bend(self) -> float:
        """Angle (degrees) between the left upper arm and forearm in anny's rest pose (about 43)."""
        return _angle(self.upper_arm, self.forearm)

    @property
    def rest_arm_elevation(self) -> float:
        """Angle (degrees) between the left upper arm and straight down in the rest pose (about 42)."""
        return _angle(self.upper_arm, -_Z)

    @classmethod
    def from_model(cls, model: Any) -> "PoseRig":
        """Read the rig of an ``anny`` model (rest pose, default phenotype)."""
        labels = tuple(model.bone_labels)
        need = [f"{b}.{s}" for b in SIDED_BONES.values() for s in "LR"] + [b for b, _ in SPINE_BONES + NECK_BONES]
        missing = [b for b in need + ["head"] if b not in labels]
        if missing:
            raise InputError(f"anny model lacks the bones {missing[:4]}: not a full-body anny rig")
        with torch.no_grad():
            heads = model()["rest_bone_heads"][0].detach().cpu().double().numpy()
        ix = {b: i for i, b in enumerate(labels)}

        def dirs(s: str) -> tuple[np.ndarray, np.ndarray]:
            u = heads[ix[f"lowerarm01.{s}"]] - heads[ix[f"upperarm01.{s}"]]
            f = heads[ix[f"wrist.{s}"]] - heads[ix[f"lowerarm01.{s}"]]
            return u / np.linalg.norm(u), f / np.linalg.norm(f)

        ul, fl = dirs("L")
        ur, fr = dirs("R")
        return cls(labels, ul, fl, _S @ ur, _S @ fr)

    @classmethod
    def of(cls, model_or_rig: Any) -> "PoseRig":
        return model_or_rig if isinstance(model_or_rig, PoseRig) else cls.from_model(model_or_rig)


def _arm_direction(elev: float, plane: float) -> np.ndarray:
    """Left upper-arm direction for an elevation from straight down and a plane angle (0 sideways, 90 forwards)."""
    e, p = np.deg2rad(elev), np.deg2rad(plane)
    return np.array([np.sin(e) * np.cos(p), -np.sin(e) * np.sin(p), -np.cos(e)])


def _left_rotations(a: Mapping[str, float], side: str, u0: np.ndarray, f0: np.ndarray) -> dict[str, np.ndarray]:
    """Left-convention rotations of the sided bones for one side's angles (keys without the side suffix)."""
    g = {k: a[f"{k}_{side}"] for k in SIDED_DOFS}
    out = {}
    out["hip"] = _axis_angle(_Z, g["hip_rot"]) @ _axis_angle(_Y, -g["hip_abd"]) @ _axis_angle(_X, -g["hip_flex"])
    out["knee"] = _axis_angle(_X, g["knee_flex"])
    out["ankle"] = _axis_angle(_Y, g["ankle_inv"]) @ _axis_angle(_X, g["ankle_flex"])
    out["clav"] = _axis_angle(_Z, -g["clav_prot"]) @ _axis_angle(_Y, -g["clav_elev"])
    d = _arm_direction(g["sh_elev"], g["sh_plane"])
    out["shoulder"] = _axis_angle(d, g["sh_twist"]) @ _swing(u0, d)
    flex_axis = np.cross(u0, f0)  # positive rotation about it increases the bend (never hyperextends)
    rest_bend = _angle(u0, f0)
    out["elbow"] = _axis_angle(flex_axis, g["elbow_flex"] - rest_bend)
    dev_axis = np.cross(f0, flex_axis)
    out["wrist"] = _axis_angle(dev_axis, g["wrist_dev"]) @ _axis_angle(flex_axis, g["wrist_flex"])
    return out


def rotations_from_angles(rig: PoseRig, angles: Mapping[str, float]) -> dict[str, np.ndarray]:
    """Bone label -> (3, 3) local-ref rotation for one body's anatomical angles (degrees, :data:`JOINT_RANGES` keys).

    Missing DOFs are an error (records always hold every DOF); bones not listed stay at rest.
    """
    missing = [k for k in ALL_DOFS if k not in angles]
    if missing:
        raise InputError(f"pose angles lack {missing[:4]}{' ...' if len(missing) > 4 else ''}")
    rots: dict[str, np.ndarray] = {}
    for side, (u0, f0) in (("l", (rig.upper_arm, rig.forearm)), ("r", (rig.upper_arm_r, rig.forearm_r))):
        left = _left_rotations(angles, side, u0, f0)
        for joint, bone in SIDED_BONES.items():
            r = left[joint]
            rots[f"{bone}.{side.upper()}"] = r if side == "l" else _S @ r @ _S
    for prefix, bones in (("spine", SPINE_BONES), ("neck", NECK_BONES), ("head", (("head", 1.0),))):
        f, lat, tw = (angles[f"{prefix}_{k}"] for k in ("flex", "lat", "twist"))
        for bone, w in bones:
            rots[bone] = _axis_angle(_Z, w * tw) @ _axis_angle(_Y, w * lat) @ _axis_angle(_X, w * f)
    if "root_pitch" in angles:  # wide family: the whole body pitches forwards about the pelvis
        rots["root"] = _axis_angle(_X, angles["root_pitch"])
    return rots


def pose_tensor(
    model_or_rig: Any, records: Sequence[Mapping[str, Any]], *, dtype: torch.dtype = torch.float64
) -> torch.Tensor:
    """The anny pose tensor for pose records (or plain angle dicts).

    Parameters
    ----------
    model_or_rig : anny model or :class:`PoseRig`
    records : B dicts, each either the angle dict or a record with an ``"angles"`` entry
    dtype : torch dtype of the result

    Returns
    -------
    (B, bone_count, 4, 4) tensor of homogeneous local-ref transforms (zero translations).
    """
    rig = PoseRig.of(model_or_rig)
    ix = {b: i for i, b in enumerate(rig.bone_labels)}
    out = np.tile(np.eye(4), (len(records), rig.bone_count, 1, 1))
    for i, rec in enumerate(records):
        angles = rec["angles"] if "angles" in rec else rec
        for bone, r in rotations_from_angles(rig, angles).items():
            out[i, ix[bone], :3, :3] = r
    return torch.as_tensor(out, dtype=dtype)


# ---------------------------------------------------------------------------------------------------------
# Families
@dataclass(frozen=True)
class PoseFamily:
    """A named, versioned pose distribution (tables in :mod:`ifmatch.data.pose_templates`).

    Attributes
    ----------
    name : str
    limits : DOF -> (lo, hi) degrees; every drawn angle is clipped to these (the DOF order is the draw order)
    neutral : base DOF -> (lo, hi), the range of a DOF a template does not set
    templates : template name -> {DOF or base DOF: (lo, hi), "mirror": bool, couplings}
    groups : body-part group -> base DOFs (a group named ``*_l`` / ``*_r`` holds that side only), for ``mix``
    mix_sources : the templates a ``mix`` draws its parts from
    weights : default template name -> sampling weight
    bent_fraction : default fraction of ``bent`` poses
    exclude : poses for which it is true are redrawn (the held-out region), or None
    require : poses for which it is false are redrawn, or None
    """

    name: str
    limits: Mapping[str, tuple[float, float]]
    neutral: Mapping[str, tuple[float, float]]
    templates: Mapping[str, Mapping[str, Any]]
    groups: Mapping[str, tuple[str, ...]]
    mix_sources: tuple[str, ...]
    weights: Mapping[str, float]
    bent_fraction: float
    exclude: Callable[[Mapping[str, float]], bool] | None = None
    require: Callable[[Mapping[str, float]], bool] | None = None
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    @property
    def dofs(self) -> tuple[str, ...]:
        if "dofs" not in self._cache:
            self._cache["dofs"] = tuple(self.limits)
        return self._cache["dofs"]

    def bounds(self, template: str | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) arrays in :attr:`dofs` order: of a template's ranges, or the limits (``None``)."""
        key = ("bounds", template)
        if key not in self._cache:
            ranges = self.limits if template is None else _template_ranges(template, self)
            self._cache[key] = tuple(np.array([ranges[d][i] for d in self.dofs]) for i in (0, 1))
        return self._cache[key]

    def group_of(self, dof: str) -> str:
        base, side = (dof[:-2], dof[-1]) if dof.endswith(("_l", "_r")) else (dof, "")
        for g, members in self.groups.items():
            g_side = g[-1] if g.endswith(("_l", "_r")) else ""
            if base in members and g_side in ("", side):
                return g
        raise KeyError(dof)

    def describe(self) -> dict[str, Any]:
        """JSON-able summary (stored in ``params.json``)."""
        return {"family": self.name, "templates": list(self.weights), "weights": dict(self.weights),
                "bent_fraction": self.bent_fraction, "noise_deg": NOISE_DEG, "joint_ranges": dict(self.limits),
                "held_out_region_excluded": self.exclude is not None,
                "held_out_region_required": self.require is not None}


def _sided(d: Mapping[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
    return {f"{k}_{s}": v for k, v in d.items() for s in ("l", "r")}


FAMILIES: dict[str, PoseFamily] = {
    "classic": PoseFamily(
        "classic", JOINT_RANGES, NEUTRAL, TEMPLATES, GROUPS, MIX_SOURCES,
        {k: 1.0 for k in DEFAULT_TEMPLATES}, 0.1,
    ),
    "wide": PoseFamily(
        "wide", {**_sided(T.WIDE_SIDED_DOFS), **T.WIDE_MIDLINE_DOFS}, T.WIDE_NEUTRAL, T.WIDE_TEMPLATES,
        T.WIDE_GROUPS, tuple(k for k in T.WIDE_TEMPLATES if k not in ("mix", "bent")), T.WIDE_WEIGHTS, 0.1,
        exclude=T.in_held_out_region,
    ),
    "open_world": PoseFamily(
        "open_world", {**_sided(T.WIDE_SIDED_DOFS), **T.WIDE_MIDLINE_DOFS}, T.WIDE_NEUTRAL,
        T.OPEN_WORLD_TEMPLATES, T.WIDE_GROUPS, (), {k: 1.0 for k in T.OPEN_WORLD_TEMPLATES}, 0.0,
        require=T.in_held_out_region,
    ),
}
DEFAULT_FAMILY = "classic"  # of the Python API; ``ifmatch data humans`` defaults to "wide"
MAX_REDRAWS = 1000


def get_family(family: str | PoseFamily) -> PoseFamily:
    """A :class:`PoseFamily` from its name (:data:`FAMILIES`)."""
    if isinstance(family, PoseFamily):
        return family
    if family not in FAMILIES:
        raise InputError(f"unknown pose family {family!r}; choose from {', '.join(FAMILIES)}")
    return FAMILIES[family]


# ---------------------------------------------------------------------------------------------------------
# Sampling
def _template_ranges(name: str, fam: PoseFamily) -> dict[str, tuple[float, float]]:
    """Full DOF -> (lo, hi) for one template (neutral ranges where the template is silent)."""
    t = fam.templates[name]
    ranges: dict[str, tuple[float, float]] = {}
    for dof in fam.dofs:
        base = dof[:-2] if dof.endswith(("_l", "_r")) else dof
        ranges[dof] = t.get(dof, t.get(base, fam.neutral[base]))
    return ranges


def _draw(name: str, fam: PoseFamily, rng: np.random.Generator) -> dict[str, float]:
    """One uniform draw of a template's ranges, then its couplings (``pelvis_twist``, ``root_pitch_from_hips``)."""
    lo, hi = fam.bounds(name)
    a = dict(zip(fam.dofs, rng.uniform(lo, hi).tolist()))  # the same stream as one scalar draw per DOF
    t = fam.templates[name]
    if "pelvis_twist" in t:  # both thighs turn the same way in the world: the right side's rotation is mirrored
        tw = float(rng.uniform(*t["pelvis_twist"]))
        a["hip_rot_l"] += tw
        a["hip_rot_r"] -= tw
    if "root_pitch_from_hips" in t:
        f = float(rng.uniform(*t["root_pitch_from_hips"]))
        a["root_pitch"] = f * 0.5 * (a["hip_flex_l"] + a["hip_flex_r"])
    return a


def _swap_sides(a: dict[str, float], dofs: Sequence[str] = ALL_DOFS) -> dict[str, float]:
    out = dict(a)
    for dof in dofs:
        if dof.endswith("_l"):
            base = dof[:-2]
            out[f"{base}_l"], out[f"{base}_r"] = a[f"{base}_r"], a[f"{base}_l"]
    # mirroring a body also mirrors its midline bends and twists
    for k in ("spine_lat", "spine_twist", "neck_lat", "neck_twist", "head_lat", "head_twist"):
        out[k] = -a[k]
    return out


def sample_angles(
    template: str, rng: np.random.Generator | int, *, noise_deg: float = NOISE_DEG,
    family: str | PoseFamily = DEFAULT_FAMILY,
) -> dict[str, Any]:
    """Draw one pose from a template.

    Parameters
    ----------
    template : a key of the family's templates (:data:`TEMPLATES` for ``classic``)
    rng : generator or seed
    noise_deg : standard deviation (degrees) of the Gaussian noise added to every DOF before clipping
    family : pose family (name or :class:`PoseFamily`); its ``exclude`` / ``require`` rules are applied by
        :func:`sample_records`, not here

    Returns
    -------
    dict
        JSON-able record: ``template``, ``mirrored`` (sides swapped), ``parts`` (for ``mix``: the template
        each body part came from) and ``angles`` (DOF -> degrees, within the family's limits).
    """
    fam = get_family(family)
    if template not in fam.templates:
        raise InputError(f"unknown pose template {template!r}; choose from {', '.join(fam.templates)}")
    rng = as_generator(rng)
    parts: dict[str, str] = {}
    if template == "mix":
        parts = {g: str(rng.choice(fam.mix_sources)) for g in fam.groups}
        draws = {name: _draw(name, fam, rng) for name in sorted(set(parts.values()))}
        angles = {dof: draws[parts[fam.group_of(dof)]][dof] for dof in fam.dofs}
    else:
        angles = _draw(template, fam, rng)
    # the mirror draw is made for every template so that the stream does not depend on the template's flag
    mirrored = bool(rng.random() < 0.5) and (template == "mix" or fam.templates[template].get("mirror", False))
    if mirrored:
        angles = _swap_sides(angles, fam.dofs)
    n = len(fam.dofs)
    noise = rng.normal(0.0, noise_deg, size=n) if noise_deg > 0 else np.zeros(n)
    lo, hi = fam.bounds()
    clipped = np.clip(np.array([angles[d] for d in fam.dofs]) + noise, lo, hi)
    angles = dict(zip(fam.dofs, clipped.tolist()))
    return {"template": template, "mirrored": mirrored, "parts": parts, "angles": angles}


def _template_weights(
    templates: Sequence[str] | Mapping[str, float] | None, fam: PoseFamily
) -> tuple[list[str], np.ndarray]:
    if templates is None:
        templates = fam.weights
    if isinstance(templates, Mapping):
        names, w = list(templates), np.asarray([float(v) for v in templates.values()])
    else:
        names = list(templates)
        w = np.ones(len(names))
    if not names:
        raise InputError("no pose templates given")
    bad = [n for n in names if n not in fam.templates]
    if bad:
        raise InputError(f"unknown pose template {bad[0]!r}; choose from {', '.join(fam.templates)}")
    if np.any(~np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise InputError("template weights must be non-negative with a positive sum")
    return names, w / w.sum()


def _accepted(rec: Mapping[str, Any], fam: PoseFamily) -> bool:
    a = rec["angles"]
    return not (fam.exclude is not None and fam.exclude(a)) and (fam.require is None or fam.require(a))


def sample_records(
    n: int,
    rng: np.random.Generator | int,
    *,
    templates: Sequence[str] | Mapping[str, float] | None = None,
    bent_fraction: float | None = None,
    noise_deg: float = NOISE_DEG,
    family: str | PoseFamily = DEFAULT_FAMILY,
) -> list[dict[str, Any]]:
    """``n`` pose records: ``round(bent_fraction * n)`` from ``bent`` (at random positions), the rest from
    ``templates`` (names, or name -> weight; default: the family's weights, for ``classic``
    :data:`DEFAULT_TEMPLATES` with equal weights). ``bent_fraction`` defaults to the family's (0.1 for
    ``classic`` and ``wide``). A pose the family excludes (or does not require) is redrawn from the same
    template and stream."""
    if not isinstance(n, (int, np.integer)) or n < 0:
        raise InputError(f"number of poses must be a non-negative integer, got {n!r}")
    fam = get_family(family)
    bent_fraction = fam.bent_fraction if bent_fraction is None else bent_fraction
    if not 0.0 <= float(bent_fraction) <= 1.0:
        raise InputError(f"bent_fraction must lie in [0, 1], got {bent_fraction}")
    if bent_fraction > 0 and "bent" not in fam.templates:
        raise InputError(f"pose family {fam.name!r} has no 'bent' template: use bent_fraction=0")
    rng = as_generator(rng)
    names, p = _template_weights(templates, fam)
    n_bent = int(round(float(bent_fraction) * n))
    is_bent = np.zeros(n, dtype=bool)
    is_bent[rng.permutation(n)[:n_bent]] = True
    chosen = rng.choice(len(names), size=n, p=p)
    out = []
    for i in range(n):
        name = "bent" if is_bent[i] else names[chosen[i]]
        for _ in range(MAX_REDRAWS):
            rec = sample_angles(name, rng, noise_deg=noise_deg, family=fam)
            if _accepted(rec, fam):
                break
        else:
            raise InputError(f"pose template {name!r} of family {fam.name!r}: no acceptable pose in "
                             f"{MAX_REDRAWS} draws")
        out.append(rec)
    return out


def sample_poses(
    model: Any,
    n: int,
    rng: np.random.Generator | int,
    *,
    templates: Sequence[str] | Mapping[str, float] | None = None,
    bent_fraction: float | None = None,
    noise_deg: float = NOISE_DEG,
    dtype: torch.dtype | None = None,
    family: str | PoseFamily = DEFAULT_FAMILY,
) -> tuple[torch.Tensor, list[dict[str, Any]]]:
    """Sample ``n`` anny poses.

    Parameters
    ----------
    model : anny model (or :class:`PoseRig`)
    n : number of poses
    rng : ``numpy.random.Generator`` or integer seed
    templates : template names or name -> weight (default: the family's weights)
    bent_fraction : fraction of strongly bent poses (template ``bent``; default: the family's, 0.1)
    noise_deg : per-DOF Gaussian noise (degrees)
    dtype : torch dtype of the tensor (default: the model's, float64 for a rig)
    family : ``classic`` (default; ifmatch 0.1's sampler), ``wide`` or ``open_world`` (:data:`FAMILIES`)

    Returns
    -------
    pose_tensor : (n, bone_count, 4, 4) local-ref transforms for ``model(pose_parameters=...)``
    records : n JSON-able dicts (``template``, ``mirrored``, ``parts``, ``angles`` in degrees)
    """
    rig = PoseRig.of(model)
    records = sample_records(n, rng, templates=templates, bent_fraction=bent_fraction, noise_deg=noise_deg,
                             family=family)
    if dtype is None:
        dtype = getattr(model, "dtype", torch.float64)
    return pose_tensor(rig, records, dtype=dtype), records
