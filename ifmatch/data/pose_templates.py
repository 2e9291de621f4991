"""Pose families for :mod:`ifmatch.data.poses`: joint limits, activity templates, the held-out pose region.

Three families, each a frozen set of data (the sampling code is in :mod:`ifmatch.data.poses`):

``classic``
    The sampler of ifmatch 0.1 (every data set made before the ``wide`` family), kept byte for byte: same
    limits, templates, template order and random stream. Never edit its tables.
``wide``
    The default training family of ``ifmatch data humans``: every classic template plus turned torsos (spine
    and pelvis twist), arms crossed in front of the chest, arms overhead, hands behind the back or the head,
    wider stances, deep crouches, kneeling on one or both knees (upright or sitting back), standing on one
    leg (the other lifted in front or behind), bending forward to the knees or the toes with the legs kept
    vertical (``root_pitch``), and per-body-part mixes (legs, left arm, right arm and torso each from its own
    template). It never produces a pose of the held-out region below (rejected and redrawn).
``open_world``
    The pose family of the open-world benchmark: every pose lies in the held-out region, which the ``wide``
    family never samples, so the benchmark's poses are held out *by construction*.

The held-out region (:func:`in_held_out_region`), a union of three joint-angle boxes, mirrored left/right:

- ``goalpost``: both upper arms raised to 85-130 degrees from hanging, in a plane within 25 degrees behind
  to 35 degrees in front of the frontal plane, both elbows flexed 65-125 degrees ("hands up").
- ``side_stretch``: the spine bent sideways 20-45 degrees with the arm of the convex side raised over
  130 degrees (a lateral stretch with one arm overhead).
- ``side_leg_raise``: one leg raised sideways 40-70 degrees with its knee bent less than 35 degrees while
  the other leg is abducted less than 15 degrees (a side kick / balance on one leg).

Extra template keys (besides DOF ranges): ``mirror`` (swap the sides half the time), ``pelvis_twist`` (a
range ``t``: both thighs turn about the vertical by ``t`` in the same world direction, i.e. the pelvis is
turned against the feet), ``root_pitch_from_hips`` (a range ``f``: the whole body pitches forwards by ``f``
times the mean hip flexion, so that the legs stay vertical while the torso bends).
"""

from __future__ import annotations

from typing import Any, Mapping

# ---------------------------------------------------------------------------------------------------------
# classic (ifmatch 0.1; frozen)
CLASSIC_SIDED_DOFS: dict[str, tuple[float, float]] = {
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
CLASSIC_MIDLINE_DOFS: dict[str, tuple[float, float]] = {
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

CLASSIC_TEMPLATES: dict[str, dict[str, Any]] = {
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
    # "mix": legs, arms and torso each from a different random template (handled by the sampler).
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
CLASSIC_GROUPS: dict[str, tuple[str, ...]] = {
    "legs": ("hip_flex", "hip_abd", "hip_rot", "knee_flex", "ankle_flex", "ankle_inv"),
    "arms": ("clav_elev", "clav_prot", "sh_elev", "sh_plane", "sh_twist", "elbow_flex", "wrist_flex", "wrist_dev"),
    "torso": tuple(CLASSIC_MIDLINE_DOFS),
}

# ---------------------------------------------------------------------------------------------------------
# wide (the default training family)
# Wider limits: arms further across the chest (plane up to 135) and behind the back (down to -100), larger
# arm twists (the twist is measured from the swing of the rest arm, so hands behind the head or the back
# need about +-130), deeper elbow and knee flexion, larger spine twist and lateral bend, and a whole-body
# forward pitch (root_pitch) for bending forwards with the legs vertical.
WIDE_SIDED_DOFS: dict[str, tuple[float, float]] = {
    **CLASSIC_SIDED_DOFS,
    "hip_abd": (-20.0, 70.0),
    "hip_rot": (-40.0, 40.0),
    "ankle_flex": (-35.0, 50.0),
    "clav_prot": (-15.0, 25.0),
    "sh_plane": (-100.0, 135.0),
    "sh_twist": (-140.0, 140.0),
    "elbow_flex": (0.0, 150.0),
    "wrist_flex": (-70.0, 70.0),
}
WIDE_MIDLINE_DOFS: dict[str, tuple[float, float]] = {
    **CLASSIC_MIDLINE_DOFS,
    "spine_flex": (-30.0, 100.0),
    "spine_lat": (-45.0, 45.0),
    "spine_twist": (-65.0, 65.0),
    "root_pitch": (-15.0, 115.0),
}
WIDE_NEUTRAL: dict[str, tuple[float, float]] = {**NEUTRAL, "root_pitch": (0.0, 0.0)}

_ARMS_FREE = {"sh_elev": (15.0, 110.0), "sh_plane": (-30.0, 100.0), "elbow_flex": (5.0, 110.0)}
WIDE_NEW_TEMPLATES: dict[str, dict[str, Any]] = {
    "turn": {  # torso turned against the feet: spine twist plus a pelvis twist, the head following
        "mirror": True, "spine_twist": (40.0, 65.0), "pelvis_twist": (10.0, 30.0), "neck_twist": (5.0, 45.0),
        "spine_flex": (-10.0, 25.0), "spine_lat": (-15.0, 15.0), **_ARMS_FREE,
    },
    "arms_crossed": {  # forearms folded across the chest, the left one above the right (mirrored)
        "mirror": True,
        "sh_elev_l": (40.0, 55.0), "sh_plane_l": (100.0, 120.0), "elbow_flex_l": (95.0, 115.0),
        "sh_twist_l": (50.0, 70.0),
        "sh_elev_r": (35.0, 50.0), "sh_plane_r": (95.0, 115.0), "elbow_flex_r": (85.0, 100.0),
        "sh_twist_r": (40.0, 60.0),
    },
    "arms_overhead": {
        "sh_elev": (150.0, 178.0), "sh_plane": (-20.0, 90.0), "elbow_flex": (0.0, 60.0),
        "clav_elev": (10.0, 30.0), "neck_flex": (-25.0, 10.0),
    },
    "hands_behind_back": {
        "sh_elev": (35.0, 55.0), "sh_plane": (-90.0, -70.0), "elbow_flex": (70.0, 95.0),
        "sh_twist": (90.0, 120.0), "clav_prot": (-15.0, -5.0),
    },
    "hands_behind_head": {
        "sh_elev": (145.0, 165.0), "sh_plane": (-20.0, 10.0), "elbow_flex": (95.0, 115.0),
        "sh_twist": (-120.0, -95.0), "clav_elev": (5.0, 20.0),
    },
    "wide_stance_deep": {  # wide stance, also squatting (sumo)
        "hip_abd": (30.0, 60.0), "hip_rot": (-30.0, 5.0), "hip_flex": (-5.0, 60.0), "knee_flex": (0.0, 80.0),
        "ankle_inv": (-20.0, 5.0), "spine_lat": (-12.0, 12.0), "spine_flex": (-5.0, 25.0), **_ARMS_FREE,
    },
    "deep_crouch": {
        "hip_flex": (90.0, 115.0), "hip_abd": (25.0, 50.0), "knee_flex": (115.0, 140.0),
        "ankle_flex": (-35.0, -15.0), "spine_flex": (25.0, 50.0), "neck_flex": (-35.0, 0.0),
        "sh_elev": (50.0, 100.0), "sh_plane": (70.0, 100.0), "elbow_flex": (0.0, 50.0),
    },
    "kneel_one": {  # left knee down, right foot planted in front
        "mirror": True,
        "hip_flex_l": (-10.0, 20.0), "knee_flex_l": (80.0, 115.0), "ankle_flex_l": (20.0, 50.0),
        "hip_flex_r": (70.0, 100.0), "knee_flex_r": (75.0, 110.0), "ankle_flex_r": (-15.0, 15.0),
        "spine_flex": (-10.0, 25.0), **_ARMS_FREE,
    },
    "kneel_both": {  # upright on both knees
        "hip_flex": (-10.0, 20.0), "hip_abd": (0.0, 15.0), "knee_flex": (80.0, 110.0),
        "ankle_flex": (20.0, 50.0), "spine_flex": (-10.0, 25.0), **_ARMS_FREE,
    },
    "kneel_sit": {  # on both knees, sitting back towards the heels
        "hip_flex": (40.0, 100.0), "hip_abd": (0.0, 20.0), "knee_flex": (125.0, 150.0),
        "ankle_flex": (20.0, 50.0), "spine_flex": (-5.0, 30.0), **_ARMS_FREE,
    },
    "one_leg_front": {  # standing on the right leg, the left knee lifted in front
        "mirror": True,
        "hip_flex_l": (50.0, 100.0), "hip_abd_l": (0.0, 25.0), "knee_flex_l": (60.0, 120.0),
        "ankle_flex_l": (0.0, 40.0), "hip_flex_r": (-5.0, 10.0), "knee_flex_r": (0.0, 10.0),
        "sh_elev": (20.0, 100.0), "sh_plane": (-20.0, 90.0), "elbow_flex": (5.0, 90.0),
    },
    "one_leg_back": {  # standing on the right leg, the left foot lifted behind (knee bent)
        "mirror": True,
        "hip_flex_l": (-25.0, 15.0), "hip_abd_l": (0.0, 20.0), "knee_flex_l": (80.0, 135.0),
        "ankle_flex_l": (10.0, 50.0), "hip_flex_r": (-5.0, 10.0), "knee_flex_r": (0.0, 10.0),
        "sh_elev": (20.0, 100.0), "sh_plane": (-20.0, 90.0), "elbow_flex": (5.0, 90.0),
    },
    "bend_knees": {  # bending forwards, hands towards the knees, legs vertical
        "spine_flex": (25.0, 55.0), "hip_flex": (40.0, 70.0), "knee_flex": (0.0, 35.0),
        "root_pitch_from_hips": (0.85, 1.0), "neck_flex": (-35.0, 5.0),
        "sh_elev": (50.0, 100.0), "sh_plane": (60.0, 100.0), "elbow_flex": (0.0, 40.0),
    },
    "bend_toes": {  # folded forwards, hands towards the toes, legs vertical
        "spine_flex": (45.0, 85.0), "hip_flex": (70.0, 105.0), "knee_flex": (0.0, 20.0),
        "root_pitch_from_hips": (0.9, 1.0), "neck_flex": (-30.0, 20.0),
        "sh_elev": (110.0, 170.0), "sh_plane": (70.0, 100.0), "elbow_flex": (0.0, 30.0),
    },
}
WIDE_TEMPLATES: dict[str, dict[str, Any]] = {
    **{k: v for k, v in CLASSIC_TEMPLATES.items() if k not in ("mix", "bent")},
    **WIDE_NEW_TEMPLATES,
    "mix": {},
    "bent": CLASSIC_TEMPLATES["bent"],
}
WIDE_GROUPS: dict[str, tuple[str, ...]] = {
    "legs": CLASSIC_GROUPS["legs"] + ("root_pitch",),
    "arm_l": CLASSIC_GROUPS["arms"],
    "arm_r": CLASSIC_GROUPS["arms"],
    "torso": tuple(CLASSIC_MIDLINE_DOFS),
}
# sampling weights of the wide family (the rest of the mass is the mixes, which combine all of these)
WIDE_WEIGHTS: dict[str, float] = {
    **{k: 1.0 for k in WIDE_TEMPLATES if k not in ("mix", "bent")},
    # crouches lose most of their draws to the self-intersection test (thigh-calf contact): drawn more often
    "stand": 0.5, "walk": 0.5, "turn": 2.0, "crouch": 2.0, "deep_crouch": 3.0, "mix": 6.0,
}

# ---------------------------------------------------------------------------------------------------------
# the held-out pose region and the open-world family
HELD_OUT_BOXES: dict[str, str] = {
    "goalpost": "both arms: sh_elev 85-130, sh_plane -25..35, elbow_flex 65-125",
    "side_stretch": "spine_lat 20-45 towards one side and the arm of the other side sh_elev >= 130",
    "side_leg_raise": "one leg hip_abd 40-70 with knee_flex <= 35, the other hip_abd <= 15",
}


def held_out_boxes(angles: Mapping[str, float]) -> list[str]:
    """Names of the held-out boxes (:data:`HELD_OUT_BOXES`) that a pose lies in (angles in degrees)."""
    a = angles
    hit = []
    if all(85.0 <= a[f"sh_elev_{s}"] <= 130.0 and -25.0 <= a[f"sh_plane_{s}"] <= 35.0
           and 65.0 <= a[f"elbow_flex_{s}"] <= 125.0 for s in "lr"):
        hit.append("goalpost")
    lat = a["spine_lat"]
    # spine_lat > 0 bends towards the subject's left: the convex side is the right
    if (20.0 <= lat <= 45.0 and a["sh_elev_r"] >= 130.0) or (-45.0 <= lat <= -20.0 and a["sh_elev_l"] >= 130.0):
        hit.append("side_stretch")
    for s, o in (("l", "r"), ("r", "l")):
        if 40.0 <= a[f"hip_abd_{s}"] <= 70.0 and a[f"knee_flex_{s}"] <= 35.0 and a[f"hip_abd_{o}"] <= 15.0:
            hit.append("side_leg_raise")
            break
    return hit


def in_held_out_region(angles: Mapping[str, float]) -> bool:
    """Whether a pose lies in the held-out region (never produced by the ``wide`` family)."""
    return bool(held_out_boxes(angles))


# Open-world templates: each draws its signature DOFs strictly inside one held-out box (a margin from the
# box's edges, so that the Gaussian noise, clipped to the box, keeps it inside); the other DOFs are broad.
_OW_LEGS = {"hip_flex": (-10.0, 40.0), "hip_abd": (0.0, 25.0), "knee_flex": (0.0, 50.0)}
OPEN_WORLD_TEMPLATES: dict[str, dict[str, Any]] = {
    "goalpost": {  # the twist turns the forearms up (about -90 from the swing of the rest arm)
        "sh_elev": (90.0, 120.0), "sh_plane": (-20.0, 30.0), "elbow_flex": (70.0, 115.0),
        "sh_twist": (-110.0, -70.0), "spine_twist": (-25.0, 25.0), **_OW_LEGS,
    },
    "side_stretch": {
        "mirror": True, "spine_lat": (24.0, 42.0), "sh_elev_r": (135.0, 178.0), "sh_plane_r": (-20.0, 40.0),
        "elbow_flex_r": (0.0, 50.0), "sh_elev_l": (10.0, 70.0), "elbow_flex_l": (5.0, 100.0),
        "neck_lat": (0.0, 25.0), "hip_abd": (0.0, 30.0),
    },
    "side_leg_raise": {
        "mirror": True, "hip_abd_l": (44.0, 66.0), "knee_flex_l": (0.0, 30.0), "hip_flex_l": (-10.0, 30.0),
        "hip_abd_r": (-10.0, 10.0), "knee_flex_r": (0.0, 20.0), "spine_lat": (-25.0, 5.0),
        "sh_elev": (40.0, 120.0), "sh_plane": (-20.0, 60.0), "elbow_flex": (0.0, 80.0),
    },
    "goalpost_leg_raise": {  # both signatures at once
        "mirror": True, "sh_elev": (90.0, 120.0), "sh_plane": (-20.0, 30.0), "elbow_flex": (70.0, 115.0),
        "sh_twist": (-110.0, -70.0), "hip_abd_l": (44.0, 66.0), "knee_flex_l": (0.0, 30.0), "hip_abd_r": (-10.0, 10.0),
        "knee_flex_r": (0.0, 20.0),
    },
}
