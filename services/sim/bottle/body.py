"""The bottle demonstrator's glove and body: tactile patches, the seated pose, the Kinect view.

Frames. ``mocap_world``: metres, z up, the table top at ``TABLE_Z_M``, the demonstrator sits
behind the bottle facing +y with their right hand towards +x. Kinect camera frame: metres,
x to the demonstrator's right, y up, z away from the camera (the camera faces the
demonstrator from about 2 m).
"""

from __future__ import annotations

import numpy as np

from learning.rotations import unit
from services.sim.bottle.catalogue import Cap

__all__ = [
    "BODY_M",
    "BOTTLE_XY_M",
    "JOINT_NAMES",
    "PATCH_AREA_MM2",
    "PATCH_NAMES",
    "TABLE_Z_M",
    "TAP_PATCH",
    "contact_patches",
    "patch_weights",
    "right_arm",
    "to_camera",
]

_FINGERS = ("thumb", "index", "middle", "ring", "little")
_SEGMENTS = ("distal", "middle", "proximal")
_PALM = ("palm_upper", "palm_thenar", "palm_hypothenar")
_FRONT_FINGER_AREA_MM2 = (
    (230.0, 180.0, 260.0),
    (190.0, 160.0, 210.0),
    (200.0, 170.0, 220.0),
    (185.0, 155.0, 200.0),
    (150.0, 120.0, 160.0),
)
_FRONT_PALM_AREA_MM2 = (900.0, 700.0, 650.0)
_SIDE_AREA_FACTOR = 0.55


def _patch_table() -> tuple[tuple[str, ...], tuple[float, ...]]:
    names: list[str] = []
    areas: list[float] = []
    for side, factor in (("front", 1.0), ("side", _SIDE_AREA_FACTOR)):
        for finger, row in zip(_FINGERS, _FRONT_FINGER_AREA_MM2, strict=True):
            names += [f"{side}_{finger}_{seg}" for seg in _SEGMENTS]
            areas += [round(a * factor, 1) for a in row]
        names += [f"{side}_{p}" for p in _PALM]
        areas += [round(a * factor, 1) for a in _FRONT_PALM_AREA_MM2]
    return tuple(names), tuple(areas)


PATCH_NAMES, PATCH_AREA_MM2 = _patch_table()
"""36 Tekscan-like patches: a front and a side set of 5 fingers × (distal, middle, proximal)
plus 3 palm patches each; areas in mm²."""

TAP_PATCH = PATCH_NAMES.index("front_index_distal")
# Finger and segment shares of the grip: the thumb opposes all the others.
_FINGER_WEIGHT = {"thumb": 1.5, "index": 1.0, "middle": 0.9, "ring": 0.7}
_SEGMENT_WEIGHT = {
    "front_distal": 1.0,
    "side_distal": 0.5,
    "front_middle": 0.6,
    "front_proximal": 0.4,
}


def _contact_layout(cap: Cap) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Fingers and (set, segment) pairs used on ``cap``: 2 fingers on c1, 3 on c2/c3, 4 above."""
    d = cap.diameter_mm
    n_fingers = 2 if d < 30.0 else 3 if d < 70.0 else 4
    segments = ["front_distal", "side_distal"]
    if d >= 50.0:
        segments.append("front_middle")
    if d >= 70.0:
        segments.append("front_proximal")
    return _FINGERS[:n_fingers], tuple(segments)


def contact_patches(cap: Cap) -> tuple[int, ...]:
    """Indices into ``PATCH_NAMES`` of the patches that touch ``cap`` while turning."""
    fingers, segments = _contact_layout(cap)
    names = []
    for finger in fingers:
        for seg in segments:
            side, part = seg.split("_")
            names.append(f"{side}_{finger}_{part}")
    return tuple(sorted(PATCH_NAMES.index(n) for n in names))


def patch_weights(cap: Cap) -> np.ndarray:
    """Share of the grip force carried by each of ``contact_patches(cap)``; sums to 1."""
    weights = []
    for i in contact_patches(cap):
        side, finger, part = PATCH_NAMES[i].split("_")
        weights.append(_FINGER_WEIGHT[finger] * _SEGMENT_WEIGHT[f"{side}_{part}"])
    w = np.asarray(weights)
    return w / w.sum()


JOINT_NAMES: tuple[str, ...] = (
    "head",
    "neck",
    "torso",
    "shoulder_left",
    "shoulder_right",
    "elbow_left",
    "elbow_right",
    "wrist_left",
    "wrist_right",
    "hand_left",
    "hand_right",
)

TABLE_Z_M = 0.75
BOTTLE_XY_M = (0.12, 0.0)
_PERSON_Y_M = -0.42
# Seated demonstrator in mocap_world, m; the right arm is solved by IK.
BODY_M = {
    "head": (0.0, _PERSON_Y_M - 0.02, 1.42),
    "neck": (0.0, _PERSON_Y_M, 1.28),
    "torso": (0.0, _PERSON_Y_M, 1.05),
    "shoulder_left": (-0.19, _PERSON_Y_M, 1.23),
    "shoulder_right": (0.19, _PERSON_Y_M, 1.23),
    "elbow_left": (-0.24, _PERSON_Y_M + 0.05, 0.98),
    "wrist_left": (-0.22, _PERSON_Y_M + 0.28, 0.80),
    "hand_left": (-0.21, _PERSON_Y_M + 0.36, 0.78),
}
_UPPER_ARM_M = 0.29
_FOREARM_M = 0.26
_WRIST_TO_HAND_M = 0.08
# Kinect camera origin in mocap_world, m: about 2 m in front of the demonstrator.
_CAMERA_M = (0.0, 1.60, 1.10)


def right_arm(hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and wrist (n, 3), m, reaching ``hand`` by 2-link IK with the elbow below."""
    shoulder = np.asarray(BODY_M["shoulder_right"])
    wrist = hand - _WRIST_TO_HAND_M * unit(hand - shoulder)
    d_vec = wrist - shoulder
    lo, hi = abs(_UPPER_ARM_M - _FOREARM_M) + 1e-6, _UPPER_ARM_M + _FOREARM_M - 1e-6
    d = np.clip(np.linalg.norm(d_vec, axis=1), lo, hi)
    u = unit(d_vec)
    a = (_UPPER_ARM_M**2 - _FOREARM_M**2 + d**2) / (2.0 * d)
    h = np.sqrt(np.maximum(_UPPER_ARM_M**2 - a**2, 0.0))
    down = np.array([0.3, 0.0, -1.0])  # elbow below and slightly outwards
    v = unit(down - (u @ down)[:, None] * u)
    elbow = shoulder + a[:, None] * u + h[:, None] * v
    return elbow, wrist


def to_camera(p_world: np.ndarray) -> np.ndarray:
    """mocap_world (x, y, z) → Kinect camera (x right, y up, z away from camera), m."""
    c = _CAMERA_M
    out = np.empty(p_world.shape)
    out[..., 0] = p_world[..., 0] - c[0]
    out[..., 1] = p_world[..., 2] - c[2]
    out[..., 2] = c[1] - p_world[..., 1]
    return out
