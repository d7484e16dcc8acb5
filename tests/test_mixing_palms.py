"""Mixing proto-symbols in coordinates other than the HMMs' outputs: the two-arm robot's palm
positions (``learning.arm_kinematics.PalmCoordinates``) and a toy one (fixed seeds)."""

from __future__ import annotations

import numpy as np
import pytest

from learning.arm_kinematics import (
    ArmKinematicsError,
    PalmCoordinates,
    _palms_and_jacobians,
    joint_limits_rad,
    palm_positions,
    postures_for_palms,
)
from learning.hmm import LeftToRightHMM, MimesisError, banded_transitions
from learning.mixing import mix

# A grasp in front of the chest (yaw, pitch, roll, elbow per arm, rad), mirrored, and one
# with the arms lower and more bent: both with their palms on a box's side faces.
_HIGH = np.array([0.26, 0.68, 0.40, 1.70] * 2)
_LOW = np.array([0.60, 1.00, 1.30, 1.00] * 2)


def _hmm(means: np.ndarray, var: float = 1e-3) -> LeftToRightHMM:
    n, d = means.shape
    return LeftToRightHMM.from_parameters(means, var * np.eye(d)[None].repeat(n, 0),
                                          banded_transitions(np.full(n, 0.8)),
                                          last_state_frames=5.0)


def _gap(q: np.ndarray) -> np.ndarray:
    palms = palm_positions(q)
    return palms[:, 0, 1] - palms[:, 1, 1]


def _with_gap(q: np.ndarray, gap_m: float) -> np.ndarray:
    """``q`` (n, 8) moved so that its palms are ``gap_m`` apart, their midpoint kept."""
    palms = palm_positions(q)
    mid = palms.mean(axis=1)
    target = np.stack([mid + [0.0, 0.5 * gap_m, 0.0], mid - [0.0, 0.5 * gap_m, 0.0]], axis=1)
    return postures_for_palms(target, q)


def test_palm_jacobian_is_the_derivative_of_the_palm_positions() -> None:
    rng = np.random.default_rng(0)
    lo, hi = joint_limits_rad()
    q = rng.uniform(lo, hi, (6, 8))
    palms, jac = _palms_and_jacobians(q)
    np.testing.assert_allclose(palms, palm_positions(q), atol=1e-12)
    eps = 1e-6
    for k in range(8):
        dq = q.copy()
        dq[:, k] += eps
        numeric = (palm_positions(dq) - palm_positions(q)) / eps
        arm = k // 4
        np.testing.assert_allclose(numeric[:, arm], jac[:, arm, :, k % 4], atol=1e-5)
        np.testing.assert_array_equal(numeric[:, 1 - arm], 0.0)


def test_postures_reach_the_palms_nearest_the_given_angles() -> None:
    q0 = np.stack([_HIGH, _LOW, 0.5 * (_HIGH + _LOW)])
    target = palm_positions(q0) + np.array([0.03, -0.02, 0.04])
    q = postures_for_palms(target, q0)
    np.testing.assert_allclose(palm_positions(q), target, atol=1e-6)
    # Nearest: swivelling either elbow (the motion that keeps its palm still) moves away.
    palms, jac = _palms_and_jacobians(q)
    for arm in (0, 1):
        for k in range(len(q)):
            null = np.linalg.svd(jac[k, arm])[2][-1]
            assert abs(null @ (q[k, 4 * arm:4 * arm + 4] - q0[k, 4 * arm:4 * arm + 4])) < 1e-5


def test_postures_already_on_the_palms_come_back_unchanged() -> None:
    q0 = np.stack([_HIGH, _LOW])
    np.testing.assert_array_equal(postures_for_palms(palm_positions(q0), q0), q0)


def test_a_palm_out_of_reach_is_named() -> None:
    target = palm_positions(_HIGH[None]).copy()
    target[0, 1, 0] += 1.0  # the right palm a metre further forward
    with pytest.raises(ArmKinematicsError, match="frame 0: the right palm's target .* out of "
                                                 "the arm's reach"):
        postures_for_palms(target, _HIGH[None])


def test_mixing_in_palm_positions_keeps_the_gap_the_joint_angles_average_opens() -> None:
    # Two grasps that both hold the palms 25 cm apart, very different in their joint angles.
    high = _with_gap(np.stack([_HIGH, _HIGH + 0.05]), 0.25)
    low = _with_gap(np.stack([_LOW, _LOW + 0.05]), 0.25)
    np.testing.assert_allclose(_gap(high), 0.25, atol=1e-6)
    np.testing.assert_allclose(_gap(low), 0.25, atol=1e-6)
    a, b = _hmm(high), _hmm(low)
    in_joints = mix([a, b], [0.5, 0.5])
    in_palms = mix([a, b], [0.5, 0.5], coordinates=PalmCoordinates())
    assert np.max(np.abs(_gap(in_joints.means_) - 0.25)) > 0.01
    np.testing.assert_allclose(_gap(in_palms.means_), 0.25, atol=1e-6)
    np.testing.assert_allclose(palm_positions(in_palms.means_),
                               0.5 * (palm_positions(high) + palm_positions(low)), atol=1e-6)
    # Durations and covariances are mixed as without coordinates (Eqs. 5.6, 5.11).
    np.testing.assert_allclose(in_palms.transmat_, in_joints.transmat_)
    np.testing.assert_allclose(in_palms.covars_, in_joints.covars_)
    one = mix([a, b], [1.0, 0.0], coordinates=PalmCoordinates())
    np.testing.assert_array_equal(one.means_, a.means_)


class _Cubes:
    """Toy coordinates: x ↦ x³ per feature (inverse: the real cube root)."""

    def forward(self, means: np.ndarray) -> np.ndarray:
        return means**3

    def inverse(self, points: np.ndarray, near: np.ndarray) -> np.ndarray:
        return np.cbrt(points)


def test_eq_5_10_is_taken_in_the_coordinates_given() -> None:
    a, b = _hmm(np.full((3, 2), 1.0)), _hmm(np.full((3, 2), 2.0))
    got = mix([a, b], [0.5, 0.5], coordinates=_Cubes())
    np.testing.assert_allclose(got.means_, np.cbrt(0.5 * (1.0 + 8.0)))


class _Broken:
    def __init__(self, rows: int) -> None:
        self.rows = rows

    def forward(self, means: np.ndarray) -> np.ndarray:
        return means[: self.rows]

    def inverse(self, points: np.ndarray, near: np.ndarray) -> np.ndarray:
        raise ArmKinematicsError("frame 1: out of reach")


@pytest.mark.parametrize(("coordinates", "message"), [
    (_Broken(2), r"coordinates.forward: expected one \(N, K\) array per HMM with N = 3"),
    (_Broken(3), r"no means reach these coefficients' mixture \(rows are states\): frame 1"),
])
def test_coordinates_that_fail_are_a_mimesis_error(coordinates: object, message: str) -> None:
    a, b = _hmm(np.zeros((3, 2))), _hmm(np.ones((3, 2)))
    with pytest.raises(MimesisError, match=message):
        mix([a, b], [0.5, 0.5], coordinates=coordinates)  # type: ignore[arg-type]
