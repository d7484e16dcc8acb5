"""Kinematics of the two-arm box robot: palm faces, palm normals, the grasped box, and the
postures that put the palms at given points (the coordinates the boxes primitives are mixed in).

The robot (``services/sim/urdf/two_arm_robot.urdf``) has two 4-DOF arms whose joints are
:data:`learning.arm_angles.ANGLE_NAMES`, with the demonstrator's arm lengths and a palm pad
in place of each hand. Frame: the body frame B of :mod:`learning.arm_angles` (origin midway
between the shoulders, x forward, y left, z up), m; the world frame of the box world is B
moved down by ``SHOULDER_HEIGHT_M``. Why each constant has its value: ``docs/simulator.md``,
section "boxes/world.py".

Examples
--------
>>> import numpy as np
>>> grasp_estimate(np.zeros((1, 8)))["frame"]
0
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from learning.arm_angles import ANGLE_NAMES, points_from_angles
from learning.errors import ParameterError
from learning.rotations import rot_x, rot_y, rot_z

__all__ = [
    "FOREARM_M",
    "JOINT_LIMITS_RAD",
    "NOMINAL_PRESS_M",
    "PALM_FACE_M",
    "PALM_NORMAL",
    "SHOULDER_HALF_WIDTH_M",
    "SHOULDER_HEIGHT_M",
    "UPPER_ARM_M",
    "ArmKinematicsError",
    "PalmCoordinates",
    "check_angles",
    "grasp_estimate",
    "joint_limits_rad",
    "palm_normals",
    "palm_positions",
    "postures_for_palms",
]

# The robot's embodiment, m; must match urdf/two_arm_robot.urdf (a test checks the FK).
SHOULDER_HEIGHT_M = 1.35
SHOULDER_HALF_WIDTH_M = 0.19
UPPER_ARM_M = 0.29
FOREARM_M = 0.26
# Centre of the left palm pad's inner face in the palm (wrist) frame, m; the right is mirrored.
PALM_FACE_M = (0.0846, -0.0078, 0.0042)
# Its outward unit normal in the same frame with the pad's gimbal at rest.
PALM_NORMAL = (0.4569, -0.7848, 0.4189)
# Per arm (yaw, pitch, roll, elbow): (lower, upper), rad.
JOINT_LIMITS_RAD: tuple[tuple[float, float], ...] = ((-0.6, 2.0), (-2.0, 1.6), (-2.2, 2.2),
                                                     (0.0, 2.4))
# How far into each box face a motion is taken to press its palms, m: the FK box-length
# estimate adds it on both sides to the palm gap.
NOMINAL_PRESS_M = 0.015

_MIRROR = np.array([1.0, -1.0, 1.0])


class ArmKinematicsError(ParameterError):
    """Arm angles that are not a motion: wrong shape, no frames, NaN or inf."""


def check_angles(angles: np.ndarray) -> np.ndarray:
    """``angles`` as a float array (T, 8), rad, T ≥ 1, all finite; else ArmKinematicsError."""
    q = np.asarray(angles, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(ANGLE_NAMES) or len(q) == 0:
        raise ArmKinematicsError(f"expected angles (T, {len(ANGLE_NAMES)}) with T ≥ 1, rad, "
                                 f"found shape {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = np.unique(np.argwhere(~np.isfinite(q))[:, 0])
        raise ArmKinematicsError(f"expected finite angles, found NaN or inf in {len(bad)} "
                                 f"frame(s), first {int(bad[0])}")
    return q


def joint_limits_rad() -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper limits (8,), rad, of both arms' joints, ordered as ``ANGLE_NAMES``."""
    lim = np.array(JOINT_LIMITS_RAD * 2)
    return lim[:, 0], lim[:, 1]


def _forearm_rotations(q: np.ndarray) -> np.ndarray:
    """Forearm frames (T, 2, 3, 3) in B of (left, right): arm_angles' Rz·Ry·Rx·Ry(−e), the
    right arm's mirrored (M R M, M = diag(1, −1, 1))."""
    out = np.empty((len(q), 2, 3, 3))
    m = np.diag(_MIRROR)
    for arm, k in ((0, 0), (1, 4)):
        a, b, c, e = (q[:, k + i] for i in range(4))
        r = rot_z(a) @ rot_y(b) @ rot_x(c) @ rot_y(-e)
        out[:, arm] = r if arm == 0 else m @ r @ m
    return out


def palm_positions(angles: np.ndarray) -> np.ndarray:
    """Inner palm face centres (T, 2, 3) of (left, right) in the body frame B, m.

    ``angles`` (T, 8), rad, as ``ANGLE_NAMES``. The wrist comes from
    :func:`learning.arm_angles.points_from_angles` with the robot's lengths; the face centre is
    ``PALM_FACE_M`` from it in the forearm frame (mirrored for the right arm).
    """
    q = check_angles(angles)
    pts = points_from_angles(q, shoulder_half_width_m=SHOULDER_HALF_WIDTH_M,
                             upper_arm_m=UPPER_ARM_M, forearm_m=FOREARM_M)
    rot = _forearm_rotations(q)
    face = np.array(PALM_FACE_M)
    left = pts["wrist_left"] + rot[:, 0] @ face
    right = pts["wrist_right"] + rot[:, 1] @ (face * _MIRROR)
    return np.stack([left, right], axis=1)


def palm_normals(angles: np.ndarray) -> np.ndarray:
    """Outward unit normals (T, 2, 3) of the inner palm faces of (left, right) in B.

    The direction each palm pushes; (0, −1, 0) and (0, 1, 0) for palms facing each other
    across a box.
    """
    rot = _forearm_rotations(check_angles(angles))
    n = np.array(PALM_NORMAL)
    return np.stack([rot[:, 0] @ n, rot[:, 1] @ (n * _MIRROR)], axis=1)


def grasp_estimate(angles: np.ndarray) -> dict[str, float]:
    """Forward-kinematics estimate of the box a motion (T, 8), rad, grasps (thesis §5.3.1).

    The grasp frame is the first frame whose palm gap (y distance between the inner face
    centres, left minus right) is within 2 mm of its minimum over the motion: the closest
    approach, before the lift carries the closed palms up.

    Returns
    -------
    dict
        ``frame`` (index), ``palm_gap_m`` (gap at that frame, m), ``box_length_m`` (the gap
        plus ``NOMINAL_PRESS_M`` on each side: the box the palms would squeeze as the
        controller is tuned for, m), ``box_centre_height_m`` (palm midpoint above the ground,
        m), ``box_x_m`` (palm midpoint in front of the shoulders, m).
    """
    palms = palm_positions(angles)
    gap = palms[:, 0, 1] - palms[:, 1, 1]
    k = int(np.argmax(gap <= gap.min() + 0.002))
    mid = 0.5 * (palms[k, 0] + palms[k, 1])
    return {"frame": k, "palm_gap_m": float(gap[k]),
            "box_length_m": float(gap[k] + 2.0 * NOMINAL_PRESS_M),
            "box_centre_height_m": float(mid[2] + SHOULDER_HEIGHT_M),
            "box_x_m": float(mid[0])}


# postures_for_palms: damping of the least-squares step (m), the largest step of one arm
# (rad), the tolerances on the palms (m) and on the step along the null space (rad), the most
# Gauss–Newton steps (from a joint-space mixture of two primitives 5–20 are taken), and how
# far off a palm may stay (m).
_DAMPING_M = 1e-3
_MAX_STEP_RAD = 0.3
_PALM_TOL_M = 1e-7
_SWIVEL_TOL_RAD = 1e-6
_MAX_STEPS = 50
_REACH_TOL_M = 1e-4


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """u × v for (..., 3) arrays (np.cross costs more than the rest of a solver step)."""
    return np.stack([u[..., 1] * v[..., 2] - u[..., 2] * v[..., 1],
                     u[..., 2] * v[..., 0] - u[..., 0] * v[..., 2],
                     u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0]], axis=-1)


def _left_palm_jacobian(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Inner palm face centre (n, 3) of a left arm in B, m, and its Jacobian (n, 3, 4), m/rad,
    from (yaw, pitch, roll, elbow) (n, 4), rad: each column is the joint's axis crossed with
    the lever from the joint to the palm (the shoulder for yaw and pitch, the elbow for roll and
    elbow). The frames are :func:`_forearm_rotations`' written out column by column."""
    ca, sa, cb, sb, cc, sc, ce, se = (f(q[:, i]) for i in range(4) for f in (np.cos, np.sin))
    zero = np.zeros_like(ca)
    upper = np.stack([ca * cb, sa * cb, -sb], axis=-1)       # Rz(a)·Ry(b): x (the upper arm)
    yawed_y = np.stack([-sa, ca, zero], axis=-1)            # its y (the pitch axis)
    pitched_z = np.stack([ca * sb, sa * sb, cb], axis=-1)
    roll_y = cc[:, None] * yawed_y + sc[:, None] * pitched_z  # after the roll about x
    roll_z = cc[:, None] * pitched_z - sc[:, None] * yawed_y
    fore_x = ce[:, None] * upper + se[:, None] * roll_z      # after the elbow, Ry(−e)
    fore_z = ce[:, None] * roll_z - se[:, None] * upper
    face = np.array([FOREARM_M, 0.0, 0.0]) + np.array(PALM_FACE_M)
    shoulder = np.array([0.0, SHOULDER_HALF_WIDTH_M, 0.0])
    elbow = shoulder + UPPER_ARM_M * upper
    palm = elbow + face[0] * fore_x + face[1] * roll_y + face[2] * fore_z
    z = np.broadcast_to([0.0, 0.0, 1.0], palm.shape)
    jac = np.stack([_cross(z, palm - shoulder), _cross(yawed_y, palm - shoulder),
                    _cross(upper, palm - elbow), _cross(-roll_y, palm - elbow)], axis=-1)
    return palm, jac


def _palms_and_jacobians(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Palm face centres (n, 2, 3) in B, m, and each arm's Jacobian (n, 2, 3, 4), m/rad, of
    angles (n, 8); the right arm is a mirrored left arm."""
    n = len(q)
    palm, jac = _left_palm_jacobian(np.concatenate([q[:, :4], q[:, 4:]]))
    palm = np.stack([palm[:n], palm[n:] * _MIRROR], axis=1)
    return palm, np.stack([jac[:n], jac[n:] * _MIRROR[:, None]], axis=1)


def _null_directions(jac: np.ndarray) -> np.ndarray:
    """Unit vectors (..., 4) spanning the null space of Jacobians (..., 3, 4) of rank 3: the
    signed 3 × 3 minors (a four-dimensional cross product); zero where the rank is lower."""
    j = [jac[..., k] for k in range(4)]

    def det(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.sum(u * _cross(v, w), axis=-1)

    minors = np.stack([det(j[1], j[2], j[3]), -det(j[0], j[2], j[3]), det(j[0], j[1], j[3]),
                       -det(j[0], j[1], j[2])], axis=-1)
    norm = np.linalg.norm(minors, axis=-1, keepdims=True)
    out: np.ndarray = minors / np.where(norm > 1e-12, norm, np.inf)
    return out


def postures_for_palms(palms_m: np.ndarray, near_rad: np.ndarray) -> np.ndarray:
    """Arm angles (n, 8), rad, that put the inner palm faces at ``palms_m`` (n, 2, 3) in B, m.

    Each arm has one joint more than its palm has coordinates (the elbow may swivel about the
    shoulder–palm line), so of the postures that reach the palms this is the one nearest
    ``near_rad`` (n, 8), rad, in joint angles: Gauss–Newton steps from ``near_rad``, each the
    damped least-squares step to the palms plus the step towards ``near_rad`` along the
    direction that moves them not at all (the Jacobian's null space). Angles already on the
    palms come back unchanged; an ArmKinematicsError names a palm out of the arm's reach.
    """
    target = np.asarray(palms_m, dtype=float)
    q0 = check_angles(near_rad)
    if target.shape != (len(q0), 2, 3) or not np.all(np.isfinite(target)):
        raise ArmKinematicsError(f"expected finite palm positions ({len(q0)}, 2, 3), m, found "
                                 f"shape {target.shape}")
    q = q0.copy()
    for _ in range(_MAX_STEPS):
        palms, jac = _palms_and_jacobians(q)
        err = target - palms
        null = _null_directions(jac)
        swivel = np.sum(null * (q0 - q).reshape(-1, 2, 4), axis=-1, keepdims=True)
        if np.max(np.abs(err)) < _PALM_TOL_M and np.max(np.abs(swivel)) < _SWIVEL_TOL_RAD:
            break
        jt = np.swapaxes(jac, -1, -2)
        reach = (jt @ np.linalg.solve(jac @ jt + _DAMPING_M**2 * np.eye(3),
                                      err[..., None]))[..., 0]            # (n, 2, 4)
        step = reach + swivel * null
        size = np.linalg.norm(step, axis=-1, keepdims=True)
        step *= np.minimum(1.0, _MAX_STEP_RAD / np.where(size > 0, size, 1.0))
        q = q + step.reshape(-1, 8)
    else:
        err = target - _palms_and_jacobians(q)[0]
    miss = np.linalg.norm(err, axis=-1)
    if miss.max() > _REACH_TOL_M:
        k, arm = np.unravel_index(int(np.argmax(miss)), miss.shape)
        raise ArmKinematicsError(f"frame {k}: the {('left', 'right')[arm]} palm's target "
                                 f"{np.round(target[k, arm], 3).tolist()} m is out of the "
                                 f"arm's reach (missed by {100 * miss.max():.1f} cm)")
    return q


@dataclass(frozen=True)
class PalmCoordinates:
    """The robot's arm angles seen as its two palm positions: the coordinates in which
    :func:`learning.mixing.mix` mixes the boxes primitives' state means (Eq. 5.10 on the palms).

    ``forward`` maps angles (N, 8), rad, to palm face centres (N, 6), m (left x, y, z, right
    x, y, z in B); ``inverse`` maps such points back to the angles nearest ``near`` (N, 8)
    (:func:`postures_for_palms`).
    """

    def forward(self, means: np.ndarray) -> np.ndarray:
        return palm_positions(means).reshape(-1, 6)

    def inverse(self, points: np.ndarray, near: np.ndarray) -> np.ndarray:
        return postures_for_palms(np.asarray(points, dtype=float).reshape(-1, 2, 3), near)
