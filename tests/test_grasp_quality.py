"""Ferrari–Canny ε on hand-made contact sets with known force-closure status."""

from __future__ import annotations

import numpy as np
import pytest

from learning.grasp_quality import epsilon_quality, primitive_wrenches

RADIUS_M = 0.03


def _antipodal_on_sphere() -> tuple[np.ndarray, np.ndarray]:
    points = np.array([[RADIUS_M, 0.0, 0.0], [-RADIUS_M, 0.0, 0.0]])
    return points, -points / RADIUS_M  # fingers push towards the centre


def _tripod_on_cylinder(height_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    a = np.deg2rad([90.0, 210.0, 330.0])
    radial = np.stack([np.cos(a), np.sin(a), np.zeros(3)], axis=1)
    points = RADIUS_M * radial + np.array([0.0, 0.0, height_m])
    return points, -radial


def test_antipodal_soft_fingers_are_force_closure_only_with_friction() -> None:
    points, normals = _antipodal_on_sphere()
    soft = {"rho_m": RADIUS_M, "torsion_m": 0.005}
    assert epsilon_quality(points, normals, mu=0.5, **soft) > 0.0
    assert epsilon_quality(points, normals, mu=0.0, **soft) == 0.0


def test_antipodal_point_contacts_cannot_resist_twist_about_their_axis() -> None:
    points, normals = _antipodal_on_sphere()
    assert epsilon_quality(points, normals, mu=1.0, rho_m=RADIUS_M) == 0.0


def test_three_contacts_120_degrees_apart_on_a_cylinder_are_force_closure() -> None:
    points, normals = _tripod_on_cylinder()
    assert epsilon_quality(points, normals, mu=0.5, rho_m=RADIUS_M) > 0.0


def test_contacts_all_on_one_side_are_not_force_closure() -> None:
    rng = np.random.default_rng(0)
    points = np.column_stack([rng.uniform(-0.02, 0.02, (5, 2)), np.full(5, RADIUS_M)])
    normals = np.tile([0.0, 0.0, -1.0], (5, 1))  # all pushing down on the top face
    assert epsilon_quality(points, normals, mu=1.0, rho_m=RADIUS_M) == 0.0


def test_epsilon_grows_with_friction() -> None:
    points, normals = _tripod_on_cylinder()
    eps = [epsilon_quality(points, normals, mu=mu, rho_m=RADIUS_M) for mu in (0.2, 0.5, 1.0)]
    assert 0.0 < eps[0] < eps[1] < eps[2]


def test_epsilon_does_not_depend_on_object_scale_when_rho_scales() -> None:
    points, normals = _tripod_on_cylinder(height_m=0.01)
    e1 = epsilon_quality(points, normals, rho_m=RADIUS_M)
    e2 = epsilon_quality(3.0 * points, normals, rho_m=3.0 * RADIUS_M)
    assert e1 == pytest.approx(e2, rel=1e-6)


def test_primitive_wrench_torque_is_lever_cross_force_over_rho() -> None:
    w = primitive_wrenches(np.array([[0.0, 0.1, 0.0]]), np.array([[1.0, 0.0, 0.0]]), mu=0.0,
                           rho_m=0.2)
    np.testing.assert_allclose(w, [[1.0, 0.0, 0.0, 0.0, 0.0, -0.5]])
