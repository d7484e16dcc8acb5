"""Arm joint angles from skeleton joint positions, and back (thesis §5.3: 8 DOF per person).

The body frame B has its origin midway between the shoulders, x forward (the way the person
faces), y to the person's left, z up (along torso → neck, made orthogonal to y). Each arm has
four angles, in rad, that a robot arm with the same joints executes directly:

- ``shoulder_yaw`` a: about B's z axis; 0 with the upper arm pointing forward, positive
  swinging it outwards (to the left for the left arm, to the right for the right arm);
- ``shoulder_pitch`` b: about the yawed y axis; positive lowering the upper arm, so the upper
  arm direction is u = Rz(a)·Ry(b)·x̂ = (cos a cos b, sin a cos b, −sin b);
- ``upper_arm_roll`` c: about the upper arm itself;
- ``elbow`` e: flexion, 0 straight, positive bending the forearm towards the upper arm's
  rolled z axis: f = Rz(a)·Ry(b)·Rx(c)·Ry(−e)·x̂.

The right arm uses the same formulas on positions mirrored through the sagittal plane
(y → −y), so equal angles give mirror-image poses. The parametrisation is singular only with
the upper arm straight up or down (cos b = 0) or the elbow straight (sin e = 0); a person
reaching for a box from the Ψ pose passes through neither, and where the forearm roll is
undefined the last defined value is held.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from learning.errors import ParameterError
from learning.rotations import rot_x, rot_y, rot_z, unit

__all__ = [
    "ANGLE_NAMES",
    "ArmAnglesError",
    "angles_from_points",
    "angles_from_skeleton",
    "body_frames",
    "points_from_angles",
]

ANGLE_NAMES: tuple[str, ...] = (
    "l_shoulder_yaw", "l_shoulder_pitch", "l_upper_arm_roll", "l_elbow",
    "r_shoulder_yaw", "r_shoulder_pitch", "r_upper_arm_roll", "r_elbow",
)
_MIRROR = np.array([1.0, -1.0, 1.0])
# Below this sin(elbow) the forearm roll is not observable (a nearly straight arm).
_MIN_SIN_ELBOW = 0.05


class ArmAnglesError(ParameterError):
    """Skeleton positions that cannot be turned into arm angles."""


def body_frames(shoulder_l: np.ndarray, shoulder_r: np.ndarray, neck: np.ndarray,
                torso: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body frames from joint positions (n, 3) in any frame, m.

    Returns origins (n, 3) and rotations (n, 3, 3) whose columns are B's x (forward), y (left)
    and z (up) axes in the input frame.
    """
    y = unit(shoulder_l - shoulder_r)
    up = neck - torso
    z = unit(up - np.sum(up * y, axis=-1, keepdims=True) * y)
    x = np.cross(y, z)
    return 0.5 * (shoulder_l + shoulder_r), np.stack([x, y, z], axis=-1)


def _arm(upper: np.ndarray, fore: np.ndarray) -> np.ndarray:
    """Angles (n, 4) of one left-handed arm from upper-arm and forearm vectors (n, 3) in B."""
    u, f = unit(upper), unit(fore)
    a = np.arctan2(u[:, 1], u[:, 0])
    b = np.arcsin(np.clip(-u[:, 2], -1.0, 1.0))
    cos_e = np.clip(np.sum(u * f, axis=1), -1.0, 1.0)
    e = np.arccos(cos_e)
    # f in the frame after yaw and pitch: (cos e, −sin e sin c, sin e cos c)
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    y_axis = np.stack([-sa, ca, np.zeros_like(a)], axis=1)
    z_axis = np.stack([ca * sb, sa * sb, cb], axis=1)
    c = np.arctan2(-np.sum(f * y_axis, axis=1), np.sum(f * z_axis, axis=1))
    weak = np.sin(e) < _MIN_SIN_ELBOW
    if weak.all():
        c[:] = 0.0
    elif weak.any():
        idx = np.where(~weak, np.arange(len(c)), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.argmax(~weak))
        idx[:first] = first
        c = c[idx]
    return np.stack([a, b, np.unwrap(c), e], axis=1)


def angles_from_points(shoulder: Sequence[np.ndarray], elbow: Sequence[np.ndarray],
                       wrist: Sequence[np.ndarray]) -> np.ndarray:
    """Angles (n, 8), rad, ordered as ``ANGLE_NAMES``, from (left, right) positions in B.

    Each of ``shoulder``, ``elbow``, ``wrist`` is a pair (left, right) of arrays (n, 3) in the
    body frame, m.
    """
    left = _arm(elbow[0] - shoulder[0], wrist[0] - elbow[0])
    right = _arm((elbow[1] - shoulder[1]) * _MIRROR, (wrist[1] - elbow[1]) * _MIRROR)
    return np.concatenate([left, right], axis=1)


def angles_from_skeleton(positions: np.ndarray, joint_names: Sequence[str]) -> np.ndarray:
    """Arm angles (n, 8), rad, from skeleton positions (n, J, 3) in the camera frame, m.

    ``joint_names`` must name shoulder_left/right, elbow_left/right, wrist_left/right, neck
    and torso. Rows with a non-finite joint among those give NaN angles.
    """
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[1] != len(joint_names):
        raise ArmAnglesError(f"expected positions (n, {len(joint_names)}, 3) to match the "
                             f"joint names, found shape {pos.shape}")
    need = ("shoulder_left", "shoulder_right", "elbow_left", "elbow_right", "wrist_left",
            "wrist_right", "neck", "torso")
    missing = [n for n in need if n not in joint_names]
    if missing:
        raise ArmAnglesError(f"skeleton lacks joints {missing}; it has {list(joint_names)}")
    j = {n: pos[:, list(joint_names).index(n)] for n in need}
    origin, rot = body_frames(j["shoulder_left"], j["shoulder_right"], j["neck"], j["torso"])

    def in_body(p: np.ndarray) -> np.ndarray:
        return np.einsum("nij,ni->nj", rot, p - origin)

    out = np.full((len(pos), len(ANGLE_NAMES)), np.nan)
    ok = np.isfinite(pos[:, [list(joint_names).index(n) for n in need]]).all(axis=(1, 2))
    if ok.any():
        b = {n: in_body(v[ok]) for n, v in j.items() if n not in ("neck", "torso")}
        out[ok] = angles_from_points((b["shoulder_left"], b["shoulder_right"]),
                                     (b["elbow_left"], b["elbow_right"]),
                                     (b["wrist_left"], b["wrist_right"]))
    return out


def points_from_angles(angles: np.ndarray, *, shoulder_half_width_m: float,
                       upper_arm_m: float, forearm_m: float) -> dict[str, np.ndarray]:
    """Forward kinematics: elbow and wrist positions (n, 3) in B, m, from angles (n, 8).

    Returns a dict with shoulder_left/right, elbow_left/right and wrist_left/right; the
    shoulders sit at (0, ±``shoulder_half_width_m``, 0).
    """
    q = np.atleast_2d(np.asarray(angles, dtype=float))
    if q.shape[1] != len(ANGLE_NAMES):
        raise ArmAnglesError(f"expected angles (n, {len(ANGLE_NAMES)}), found {q.shape}")
    x = np.array([1.0, 0.0, 0.0])
    out: dict[str, np.ndarray] = {}
    for side, k, sign in (("left", 0, 1.0), ("right", 4, -1.0)):
        a, b, c, e = (q[:, k + i] for i in range(4))
        r_upper = rot_z(a) @ rot_y(b)
        r_fore = r_upper @ rot_x(c) @ rot_y(-e)
        shoulder = np.tile([0.0, sign * shoulder_half_width_m, 0.0], (len(q), 1))
        elbow = shoulder + upper_arm_m * (r_upper @ x) * np.array([1.0, sign, 1.0])
        wrist = elbow + forearm_m * (r_fore @ x) * np.array([1.0, sign, 1.0])
        out[f"shoulder_{side}"], out[f"elbow_{side}"], out[f"wrist_{side}"] = shoulder, elbow, wrist
    return out
