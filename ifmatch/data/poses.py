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

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import torch

from ifmatch.errors import InputError

__all__ = [
    "SIDED_DOFS",
    "MIDLINE_DOFS",
    "JOINT_RANGES",
    "TEMPLATES",
    "DEFAULT_TEMPLATES",
    "PoseRig",
    "as_generator",
    "sample_angles",
    "sample_poses",
    "pose_tensor",
    "rotations_from_angles",
]

# ---------------------------------------------------------------------------------------------------------
# Degrees of freedom and limits (degrees). Limits are generous but anatomical: no hyperextended knee or
# elbow, no arm through the torso.
SIDED_DOFS: dict[str, tuple[float, float]] = {
    "hip_flex": (-30.0, 125.0),
    "hip_abd": (-20.0, 65.0),
    "hip_rot": (-35.0, 35.0),
    "knee_flex": (0.0, 150.0),
    "ankle_flex": (-30.0, 50.0),
    "ankle_inv": (-20.0, 20.0),
    "clav_elev": (-10.0, 30.0),
    "clav_prot": (-15.0, 20.0),
    "sh_elev": (0.0, 178.0),
    "sh_plane": (-40.0, 110.0),
    "sh_twist": (-70.0, 70.0),
    "elbow_flex": (0.0, 145.0),
    "wrist_flex": (-60.0, 60.0),
    "wrist_dev": (-20.0, 25.0),
}
MIDLINE_DOFS: dict[str, tuple[float, float]] = {
    "spine_flex": (-30.0, 95.0),
    "spine_lat": (-40.0, 40.0),
    "spine_twist": (-50.0, 50.0),
    "neck_flex": (-40.0, 50.0),
    "neck_lat": (-30.0, 30.0),
    "neck_twist": (-60.0, 60.0),
    "head_flex": (-20.0, 30.0),
    "head_lat": (-15.0, 15.0),
    "head_twist": (-20.0, 20.0),
}
JOINT_RANGES: dict[str, tuple[float, float]] = {
    **{f"{k}_{s}": v for k, v in SIDED_DOFS.items() for s in ("l", "r")},
    **MIDLINE_DOFS,
}
ALL_DOFS: tuple[str, ...] = tuple(JOINT_RANGES)

# Body-part groups, used by the "mix" template (legs from one activity, arms from another, ...).
GROUPS: dict[str, tuple[str, ...]] = {
    "legs": ("hip_flex", "hip_abd", "hip_rot", "knee_flex", "ankle_flex", "ankle_inv"),
    "arms": ("clav_elev", "clav_prot", "sh_elev", "sh_plane", "sh_twist", "elbow_flex", "wrist_flex", "wrist_dev"),
    "torso": tuple(MIDLINE_DOFS),
}

# Relaxed standing: the range every template starts from for the DOFs it does not set.
NEUTRAL: dict[str, tuple[float, float]] = {
    "hip_flex": (-5.0, 10.0),
    "hip_abd": (0.0, 10.0),
    "hip_rot": (-10.0, 10.0),
    "knee_flex": (0.0, 10.0),
    "ankle_flex": (-5.0, 10.0),
    "ankle_inv": (-5.0, 5.0),
    "clav_elev": (-5.0, 5.0),
    "clav_prot": (-5.0, 5.0),
    "sh_elev": (12.0, 50.0),
    "sh_plane": (-10.0, 30.0),
    "sh_twist": (-20.0, 20.0),
    "elbow_flex": (5.0, 40.0),
    "wrist_flex": (-15.0, 15.0),
    "wrist_dev": (-5.0, 5.0),
    "spine_flex": (-5.0, 8.0),
    "spine_lat": (-5.0, 5.0),
    "spine_twist": (-8.0, 8.0),
    "neck_flex": (-10.0, 15.0),
    "neck_lat": (-8.0, 8.0),
    "neck_twist": (-15.0, 15.0),
    "head_flex": (-5.0, 10.0),
    "head_lat": (-5.0, 5.0),
    "head_twist": (-5.0, 5.0),
}

# Activity templates: DOF -> (lo, hi). A key without side suffix applies to both sides (drawn independently);
# ``_l`` / ``_r`` keys are side-specific, and a template with ``"mirror": True`` swaps the sides half the time.
TEMPLATES: dict[str, dict[str, Any]] = {
    "stand": {},
    "walk": {
        "mirror": True,
        "hip_flex_l": (10.0, 35.0), "hip_flex_r": (-25.0, -5.0),
        "knee_flex_l": (0.0, 25.0), "knee_flex_r": (5.0, 60.0),
        "ankle_flex_r": (-5.0, 25.0),
        "sh_plane": (60.0, 95.0), "sh_elev_l": (0.0, 30.0), "sh_elev_r": (5.0, 35.0),
        "elbow_flex": (10.0, 45.0), "spine_twist": (-10.0, 10.0),
    },
    "run": {
        "mirror": True,
        "hip_flex_l": (40.0, 80.0), "hip_flex_r": (-30.0, -5.0),
        "knee_flex_l": (50.0, 110.0), "knee_flex_r": (20.0, 100.0),
        "ankle_flex": (-10.0, 35.0),
        "sh_plane": (50.0, 100.0), "sh_elev_l": (5.0, 40.0), "sh_elev_r": (15.0, 60.0),
        "elbow_flex": (70.0, 110.0), "spine_flex": (5.0, 20.0), "spine_twist": (-15.0, 15.0),
    },
    "sit": {
        "hip_flex": (75.0, 100.0), "hip_abd": (0.0, 25.0), "knee_flex": (70.0, 110.0),
        "ankle_flex": (-10.0, 20.0), "spine_flex": (-5.0, 20.0),
        "sh_elev": (15.0, 45.0), "sh_plane": (20.0, 70.0), "elbow_flex": (20.0, 80.0),
    },
    "crouch": {
        "hip_flex": (95.0, 120.0), "hip_abd": (10.0, 35.0), "knee_flex": (110.0, 145.0),
        "ankle_flex": (-30.0, -10.0), "spine_flex": (15.0, 40.0), "neck_flex": (-30.0, 0.0),
        "sh_elev": (20.0, 60.0), "sh_plane": (40.0, 90.0), "elbow_flex": (20.0, 90.0),
    },
    "arms_up": {
        "sh_elev": (140.0, 178.0), "sh_plane": (-10.0, 60.0), "clav_elev": (5.0, 25.0),
        "elbow_flex": (0.0, 40.0), "neck_flex": (-25.0, 5.0),
    },
    "kick": {
        "mirror": True,
        "hip_flex_l": (50.0, 100.0), "hip_abd_l": (-5.0, 25.0), "knee_flex_l": (0.0, 40.0),
        "ankle_flex_l": (0.0, 40.0), "hip_flex_r": (-15.0, 10.0), "knee_flex_r": (0.0, 25.0),
        "spine_flex": (-20.0, 5.0), "sh_elev": (30.0, 90.0), "sh_plane": (-20.0, 60.0),
        "elbow_flex": (10.0, 90.0),
    },
    "bend": {
        "spine_flex": (35.0, 75.0), "hip_flex": (20.0, 70.0), "knee_flex": (0.0, 30.0),
        "neck_flex": (-30.0, 15.0), "sh_elev": (20.0, 100.0), "sh_plane": (40.0, 100.0),
        "elbow_flex": (0.0, 60.0),
    },
    "arms_spread": {
        "sh_elev": (75.0, 110.0), "sh_plane": (-15.0, 20.0), "elbow_flex": (0.0, 20.0),
        "sh_twist": (-30.0, 30.0),
    },
    "wide_arms": {
        "sh_elev": (50.0, 150.0), "sh_plane": (-30.0, 100.0), "elbow_flex": (0.0, 100.0),
        "clav_elev": (0.0, 20.0), "sh_twist": (-50.0, 50.0), "hip_abd": (5.0, 25.0),
    },
    "wide_stance": {
        "hip_abd": (25.0, 50.0), "hip_rot": (-25.0, 10.0), "knee_flex": (0.0, 45.0),
        "ankle_inv": (-20.0, 5.0), "spine_lat": (-10.0, 10.0),
        "sh_elev": (15.0, 100.0), "sh_plane": (-20.0, 60.0),
    },
    "twist": {
        "spine_twist": (-50.0, 50.0), "neck_twist": (-45.0, 45.0), "spine_lat": (-20.0, 20.0),
        "spine_flex": (-10.0, 30.0), "hip_rot": (-25.0, 25.0),
        "sh_elev": (20.0, 110.0), "sh_plane": (-30.0, 100.0), "elbow_flex": (10.0, 110.0),
    },
    "kneel": {
        "mirror": True,
        "hip_flex_l": (-10.0, 25.0), "knee_flex_l": (95.0, 140.0), "ankle_flex_l": (20.0, 50.0),
        "hip_flex_r": (-10.0, 100.0), "knee_flex_r": (80.0, 140.0), "ankle_flex_r": (-10.0, 50.0),
        "spine_flex": (-10.0, 30.0), "sh_elev": (15.0, 90.0), "sh_plane": (0.0, 80.0),
        "elbow_flex": (10.0, 100.0),
    },
    # "mix": legs, arms and torso each from a different random template (handled in sample_angles).
    "mix": {},
    # Strongly bent bodies (the paper's 10% "bent" humans): big spine bends, arbitrary limbs.
    "bent": {
        "spine_flex": (45.0, 95.0), "spine_lat": (-40.0, 40.0), "spine_twist": (-45.0, 45.0),
        "neck_flex": (-40.0, 50.0), "neck_lat": (-30.0, 30.0), "neck_twist": (-45.0, 45.0),
        "hip_flex": (-20.0, 120.0), "hip_abd": (-10.0, 55.0), "hip_rot": (-30.0, 30.0),
        "knee_flex": (0.0, 140.0), "ankle_flex": (-25.0, 45.0),
        "sh_elev": (10.0, 175.0), "sh_plane": (-30.0, 105.0), "sh_twist": (-60.0, 60.0),
        "elbow_flex": (0.0, 140.0), "wrist_flex": (-50.0, 50.0),
    },
}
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


def as_generator(rng: np.random.Generator | int | None) -> np.random.Generator:
    """A ``numpy.random.Generator`` from a generator or an integer seed (``None`` is refused: be explicit)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, (int, np.integer)) and not isinstance(rng, bool):
        return np.random.default_rng(int(rng))
    raise InputError(f"expected a numpy.random.Generator or an integer seed, got {type(rng).__name__}")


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
# Sampling
def _template_ranges(name: str) -> dict[str, tuple[float, float]]:
    """Full DOF -> (lo, hi) for one template (neutral ranges where the template is silent)."""
    t = TEMPLATES[name]
    ranges: dict[str, tuple[float, float]] = {}
    for dof in ALL_DOFS:
        base = dof[:-2] if dof.endswith(("_l", "_r")) else dof
        ranges[dof] = t.get(dof, t.get(base, NEUTRAL[base]))
    return ranges


def _draw(ranges: Mapping[str, tuple[float, float]], rng: np.random.Generator) -> dict[str, float]:
    return {dof: float(rng.uniform(*ranges[dof])) for dof in ALL_DOFS}


def _swap_sides(a: dict[str, float]) -> dict[str, float]:
    out = dict(a)
    for dof in ALL_DOFS:
        if dof.endswith("_l"):
            base = dof[:-2]
            out[f"{base}_l"], out[f"{base}_r"] = a[f"{base}_r"], a[f"{base}_l"]
    # mirroring a body also mirrors its midline bends and twists
    for k in ("spine_lat", "spine_twist", "neck_lat", "neck_twist", "head_lat", "head_twist"):
        out[k] = -a[k]
    return out


def _group_of(dof: str) -> str:
    base = dof[:-2] if dof.endswith(("_l", "_r")) else dof
    return next(g for g, members in GROUPS.items() if base in members)


def sample_angles(
    template: str, rng: np.random.Generator | int, *, noise_deg: float = NOISE_DEG
) -> dict[str, Any]:
    """Draw one pose from a template.

    Parameters
    ----------
    template : a key of :data:`TEMPLATES`
    rng : generator or seed
    noise_deg : standard deviation (degrees) of the Gaussian noise added to every DOF before clipping

    Returns
    -------
    dict
        JSON-able record: ``template``, ``mirrored`` (sides swapped), ``parts`` (for ``mix``: the template
        each body part came from) and ``angles`` (DOF -> degrees, within :data:`JOINT_RANGES`).
    """
    if template not in TEMPLATES:
        raise InputError(f"unknown pose template {template!r}; choose from {', '.join(TEMPLATES)}")
    rng = as_generator(rng)
    parts: dict[str, str] = {}
    if template == "mix":
        parts = {g: str(rng.choice(MIX_SOURCES)) for g in GROUPS}
        draws = {name: _draw(_template_ranges(name), rng) for name in sorted(set(parts.values()))}
        angles = {dof: draws[parts[_group_of(dof)]][dof] for dof in ALL_DOFS}
    else:
        angles = _draw(_template_ranges(template), rng)
    # the mirror draw is made for every template so that the stream does not depend on the template's flag
    mirrored = bool(rng.random() < 0.5) and (template == "mix" or TEMPLATES[template].get("mirror", False))
    if mirrored:
        angles = _swap_sides(angles)
    noise = rng.normal(0.0, noise_deg, size=len(ALL_DOFS)) if noise_deg > 0 else np.zeros(len(ALL_DOFS))
    for dof, e in zip(ALL_DOFS, noise):
        lo, hi = JOINT_RANGES[dof]
        angles[dof] = float(np.clip(angles[dof] + e, lo, hi))
    return {"template": template, "mirrored": mirrored, "parts": parts, "angles": angles}


def _template_weights(templates: Sequence[str] | Mapping[str, float] | None) -> tuple[list[str], np.ndarray]:
    if templates is None:
        templates = DEFAULT_TEMPLATES
    if isinstance(templates, Mapping):
        names, w = list(templates), np.asarray([float(v) for v in templates.values()])
    else:
        names = list(templates)
        w = np.ones(len(names))
    if not names:
        raise InputError("no pose templates given")
    bad = [n for n in names if n not in TEMPLATES]
    if bad:
        raise InputError(f"unknown pose template {bad[0]!r}; choose from {', '.join(TEMPLATES)}")
    if np.any(~np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise InputError("template weights must be non-negative with a positive sum")
    return names, w / w.sum()


def sample_records(
    n: int,
    rng: np.random.Generator | int,
    *,
    templates: Sequence[str] | Mapping[str, float] | None = None,
    bent_fraction: float = 0.1,
    noise_deg: float = NOISE_DEG,
) -> list[dict[str, Any]]:
    """``n`` pose records: ``round(bent_fraction * n)`` from ``bent`` (at random positions), the rest from
    ``templates`` (names, or name -> weight; default :data:`DEFAULT_TEMPLATES`, equal weights)."""
    if not isinstance(n, (int, np.integer)) or n < 0:
        raise InputError(f"number of poses must be a non-negative integer, got {n!r}")
    if not 0.0 <= float(bent_fraction) <= 1.0:
        raise InputError(f"bent_fraction must lie in [0, 1], got {bent_fraction}")
    rng = as_generator(rng)
    names, p = _template_weights(templates)
    n_bent = int(round(float(bent_fraction) * n))
    is_bent = np.zeros(n, dtype=bool)
    is_bent[rng.permutation(n)[:n_bent]] = True
    chosen = rng.choice(len(names), size=n, p=p)
    return [
        sample_angles("bent" if is_bent[i] else names[chosen[i]], rng, noise_deg=noise_deg) for i in range(n)
    ]


def sample_poses(
    model: Any,
    n: int,
    rng: np.random.Generator | int,
    *,
    templates: Sequence[str] | Mapping[str, float] | None = None,
    bent_fraction: float = 0.1,
    noise_deg: float = NOISE_DEG,
    dtype: torch.dtype | None = None,
) -> tuple[torch.Tensor, list[dict[str, Any]]]:
    """Sample ``n`` anny poses.

    Parameters
    ----------
    model : anny model (or :class:`PoseRig`)
    n : number of poses
    rng : ``numpy.random.Generator`` or integer seed
    templates : template names or name -> weight (default: every template but ``bent``)
    bent_fraction : fraction of strongly bent poses (template ``bent``)
    noise_deg : per-DOF Gaussian noise (degrees)
    dtype : torch dtype of the tensor (default: the model's, float64 for a rig)

    Returns
    -------
    pose_tensor : (n, bone_count, 4, 4) local-ref transforms for ``model(pose_parameters=...)``
    records : n JSON-able dicts (``template``, ``mirrored``, ``parts``, ``angles`` in degrees)
    """
    rig = PoseRig.of(model)
    records = sample_records(n, rng, templates=templates, bent_fraction=bent_fraction, noise_deg=noise_deg)
    if dtype is None:
        dtype = getattr(model, "dtype", torch.float64)
    return pose_tensor(rig, records, dtype=dtype), records
