"""What a set of posed bodies covers, measured on their keypoints (not on the sampler's own angles).

Each predicate reads the 21 keypoints of :data:`ifmatch.data.humans.KEYPOINT_LABELS` in the canonical
frame (Y up, facing +Z, +X the subject's left, metres), so a sign error in the pose sampler (an elbow bent
the wrong way, a twist or a side swapped) shows up here. Used by the tests and to report a family's coverage.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from ifmatch.data.humans import KEYPOINT_LABELS

__all__ = ["PREDICATES", "coverage", "torso_twist_deg", "knee_angle_deg", "trunk_pitch_deg"]

_L = KEYPOINT_LABELS.index


def _k(kp: np.ndarray, name: str) -> np.ndarray:
    return kp[:, _L(name)]


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    c = np.sum(u * v, axis=-1) / (np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1) + 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def knee_angle_deg(kp: np.ndarray, side: str) -> np.ndarray:
    """(B,) knee flexion (0 = straight leg) of side ``"left"`` / ``"right"`` from (B, 21, 3) keypoints."""
    hip, knee, ankle = (_k(kp, f"{side}_{j}") for j in ("hip", "knee", "ankle"))
    return _angle(knee - hip, ankle - knee)


def torso_twist_deg(kp: np.ndarray) -> np.ndarray:
    """(B,) angle between the shoulder line and the hip line, both projected normal to the trunk axis."""
    hips = _k(kp, "left_hip") - _k(kp, "right_hip")
    shoulders = _k(kp, "left_shoulder") - _k(kp, "right_shoulder")
    axis = 0.5 * (_k(kp, "left_shoulder") + _k(kp, "right_shoulder")) - 0.5 * (_k(kp, "left_hip") + _k(kp, "right_hip"))
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)

    def flat(v: np.ndarray) -> np.ndarray:
        return v - np.sum(v * axis, axis=-1, keepdims=True) * axis

    return _angle(flat(hips), flat(shoulders))


def trunk_pitch_deg(kp: np.ndarray) -> np.ndarray:
    """(B,) angle of the trunk (mid-hips to mid-shoulders) from straight up (+Y)."""
    axis = 0.5 * (_k(kp, "left_shoulder") + _k(kp, "right_shoulder")) - 0.5 * (_k(kp, "left_hip") + _k(kp, "right_hip"))
    return _angle(axis, np.array([0.0, 1.0, 0.0]))


def _leg_from_vertical(kp: np.ndarray, side: str) -> np.ndarray:
    return _angle(_k(kp, f"{side}_hip") - _k(kp, f"{side}_ankle"), np.array([0.0, 1.0, 0.0]))


def _arm_above_head(kp):
    top = _k(kp, "nose")[:, 1] + 0.10
    return (_k(kp, "left_wrist")[:, 1] > top) | (_k(kp, "right_wrist")[:, 1] > top)


def _arms_crossed(kp):
    lw, rw = _k(kp, "left_wrist"), _k(kp, "right_wrist")
    chest_z = 0.5 * (_k(kp, "left_shoulder")[:, 2] + _k(kp, "right_shoulder")[:, 2])
    y_lo = 0.5 * (_k(kp, "left_hip")[:, 1] + _k(kp, "left_shoulder")[:, 1])
    # each wrist past the midline, in front of the chest, between the belly and the shoulders
    return ((lw[:, 0] < 0) & (rw[:, 0] > 0) & (lw[:, 2] > chest_z) & (rw[:, 2] > chest_z)
            & (lw[:, 1] > y_lo) & (rw[:, 1] > y_lo))


def _hand_behind_back(kp):
    out = np.zeros(len(kp), dtype=bool)
    for s in ("left", "right"):
        w = _k(kp, f"{s}_wrist")
        sh, hip = _k(kp, f"{s}_shoulder"), _k(kp, f"{s}_hip")
        out |= (w[:, 2] < np.minimum(sh[:, 2], hip[:, 2]) - 0.05) & (w[:, 1] < sh[:, 1]) & (np.abs(w[:, 0]) < 0.2)
    return out


def _hand_behind_head(kp):
    out = np.zeros(len(kp), dtype=bool)
    ears_z = 0.5 * (_k(kp, "left_ear")[:, 2] + _k(kp, "right_ear")[:, 2])
    ears_y = 0.5 * (_k(kp, "left_ear")[:, 1] + _k(kp, "right_ear")[:, 1])
    for s in ("left", "right"):
        w = _k(kp, f"{s}_wrist")
        out |= (w[:, 2] < ears_z) & (w[:, 1] > ears_y - 0.12) & (np.abs(w[:, 0]) < 0.15)
    return out


def _wide_stance(kp):
    return np.abs(_k(kp, "left_ankle")[:, 0] - _k(kp, "right_ankle")[:, 0]) > 0.75


def _deep_knee(kp):
    return np.maximum(knee_angle_deg(kp, "left"), knee_angle_deg(kp, "right")) > 90.0


def _both_knees_deep(kp):
    return np.minimum(knee_angle_deg(kp, "left"), knee_angle_deg(kp, "right")) > 90.0


def _one_leg(kp):
    # one leg straight and vertical, the other foot lifted at least 25 cm above it
    out = np.zeros(len(kp), dtype=bool)
    for s, o in (("left", "right"), ("right", "left")):
        stance = (knee_angle_deg(kp, s) < 20.0) & (_leg_from_vertical(kp, s) < 20.0)
        out |= stance & (_k(kp, f"{o}_ankle")[:, 1] > _k(kp, f"{s}_ankle")[:, 1] + 0.25)
    return out


def _bent_forward(kp):
    legs_vertical = (_leg_from_vertical(kp, "left") < 25.0) & (_leg_from_vertical(kp, "right") < 25.0)
    return legs_vertical & (trunk_pitch_deg(kp) > 60.0)


def _twist_40(kp):
    return torso_twist_deg(kp) > 40.0


PREDICATES: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "arm_above_head": _arm_above_head,
    "arms_crossed": _arms_crossed,
    "hand_behind_back": _hand_behind_back,
    "hand_behind_head": _hand_behind_head,
    "wide_stance_75cm": _wide_stance,
    "knee_over_90": _deep_knee,
    "both_knees_over_90": _both_knees_deep,
    "one_leg_lifted": _one_leg,
    "bent_forward_legs_vertical": _bent_forward,
    "torso_twist_over_40": _twist_40,
}


def coverage(keypoints: np.ndarray) -> dict[str, float]:
    """Fraction of bodies for which each of :data:`PREDICATES` holds.

    Parameters
    ----------
    keypoints : (B, 21, 3) canonical-frame keypoints

    Returns
    -------
    dict name -> fraction in [0, 1]
    """
    kp = np.asarray(keypoints, dtype=np.float64)
    return {name: float(np.mean(f(kp))) for name, f in PREDICATES.items()}
