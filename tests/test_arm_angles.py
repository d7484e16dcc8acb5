"""Arm angles from skeleton positions and back (the 8 DOF of thesis §5.3)."""

from __future__ import annotations

import numpy as np
import pytest

from learning.arm_angles import (
    ANGLE_NAMES,
    ArmAnglesError,
    angles_from_points,
    angles_from_skeleton,
    points_from_angles,
)

DIMS = {"shoulder_half_width_m": 0.19, "upper_arm_m": 0.29, "forearm_m": 0.26}


def _random_angles(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    one = np.column_stack([rng.uniform(-0.5, 1.8, n), rng.uniform(-1.2, 1.2, n),
                           rng.uniform(-1.2, 1.2, n), rng.uniform(0.3, 2.2, n)])
    return np.concatenate([one, one[rng.permutation(n)]], axis=1)


def _points(q: np.ndarray) -> dict[str, np.ndarray]:
    return points_from_angles(q, **DIMS)


def test_angles_survive_forward_and_inverse_kinematics() -> None:
    q = _random_angles(200)
    p = _points(q)
    back = angles_from_points((p["shoulder_left"], p["shoulder_right"]),
                              (p["elbow_left"], p["elbow_right"]),
                              (p["wrist_left"], p["wrist_right"]))
    np.testing.assert_allclose(back, q, atol=1e-9)


def test_zero_angles_point_both_arms_forward_and_equal_angles_mirror() -> None:
    p = _points(np.zeros((1, 8)))
    np.testing.assert_allclose(p["wrist_left"][0], [0.55, 0.19, 0.0], atol=1e-12)
    np.testing.assert_allclose(p["wrist_right"][0], [0.55, -0.19, 0.0], atol=1e-12)
    q = _random_angles(5, seed=3)
    q[:, 4:] = q[:, :4]
    p = _points(q)
    np.testing.assert_allclose(p["wrist_right"], p["wrist_left"] * [1.0, -1.0, 1.0], atol=1e-12)


def test_psi_pose_from_a_camera_facing_skeleton() -> None:
    # Person facing a camera (x right, y up, z away): their left is the camera's +x and
    # their forward is the camera's −z. Upper arms 45° up and out, forearms vertical.
    names = ("head", "neck", "torso", "shoulder_left", "shoulder_right", "elbow_left",
             "elbow_right", "wrist_left", "wrist_right", "hand_left", "hand_right")
    s, up = 0.29 / np.sqrt(2.0), 0.26
    pos = {"head": (0, 1.65, 2.5), "neck": (0, 1.45, 2.5), "torso": (0, 1.1, 2.5),
           "shoulder_left": (0.19, 1.42, 2.5), "shoulder_right": (-0.19, 1.42, 2.5),
           "elbow_left": (0.19 + s, 1.42 + s, 2.5), "elbow_right": (-0.19 - s, 1.42 + s, 2.5),
           "wrist_left": (0.19 + s, 1.42 + s + up, 2.5),
           "wrist_right": (-0.19 - s, 1.42 + s + up, 2.5),
           "hand_left": (0.19 + s, 1.5 + s + up, 2.5),
           "hand_right": (-0.19 - s, 1.5 + s + up, 2.5)}
    frame = np.array([[pos[n] for n in names]], dtype=float)
    q = angles_from_skeleton(frame, names)[0]
    np.testing.assert_allclose(np.degrees(q), [90, -45, 0, 45] * 2, atol=1e-9)
    frame[0, names.index("wrist_left")] = np.nan
    assert np.isnan(angles_from_skeleton(frame, names)).all()


def test_a_skeleton_without_the_arm_joints_is_refused() -> None:
    with pytest.raises(ArmAnglesError, match="lacks joints"):
        angles_from_skeleton(np.zeros((1, 2, 3)), ("head", "neck"))
    with pytest.raises(ArmAnglesError, match="expected angles"):
        points_from_angles(np.zeros((1, 7)), **DIMS)
    assert len(ANGLE_NAMES) == 8
