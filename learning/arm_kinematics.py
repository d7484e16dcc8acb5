"""Forward kinematics of the two-arm box robot: palm faces, palm normals and the grasped box.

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
    "check_angles",
    "grasp_estimate",
    "joint_limits_rad",
    "palm_normals",
    "palm_positions",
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
