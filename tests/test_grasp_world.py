"""The grasp world (pybullet DIRECT) and grasp data generation on small objects."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as p
import pytest

from learning.grasp_quality import epsilon_quality
from learning.superquadric import inside_outside
from services.sim.grasp.data import generate, read_dataset, write_dataset
from services.sim.grasp.world import (
    GraspWorld,
    GraspWorldConfig,
    ObjectSpec,
    superquadric_surface,
)

CYLINDER = ObjectSpec("cylinder", (0.03, 0.15))
FROM_ABOVE = np.array([0.0, 1.0, 0.0, 0.0])  # wxyz: palm normal (+z) turned to −z
# Palm 19 cm above the centre: the straight fingers reach 4 cm down the cylinder's side.
AROUND_TOP_M = np.array([0.0, 0.0, 0.19])


@pytest.fixture(scope="module")
def world() -> Iterator[GraspWorld]:
    with GraspWorld() as w:
        w.set_object(CYLINDER)
        yield w


def test_hand_placed_around_a_cylinder_closes_on_it_with_three_fingers(world: GraspWorld) -> None:
    r = world.try_grasp(AROUND_TOP_M, FROM_ABOVE, 0.0)
    assert not r.in_collision
    assert r.n_fingers_in_contact == 3
    assert np.all(r.theta_rad[1:] < 1.5)  # stopped by the object, not the joint limit
    # contacts lie on the cylinder's side, normals pointing at its axis
    np.testing.assert_allclose(np.hypot(*r.contact_points_m[:, :2].T), 0.03, atol=1e-3)
    radial = r.contact_points_m[:, :2] / 0.03
    np.testing.assert_allclose(np.sum(r.contact_normals[:, :2] * radial, axis=1), -1.0, atol=0.05)


def test_hand_placed_inside_the_object_is_reported_in_collision(world: GraspWorld) -> None:
    r = world.try_grasp(np.array([0.0, 0.0, 0.05]), FROM_ABOVE, 0.0)
    assert r.in_collision
    assert len(r.contact_points_m) == 0


def test_hand_closing_on_nothing_reaches_the_joint_limit(world: GraspWorld) -> None:
    r = world.try_grasp(np.array([0.0, 0.0, 0.30]), FROM_ABOVE, 0.0)
    assert not r.in_collision and len(r.contact_points_m) == 0
    assert np.all(r.theta_rad[1:] > 1.9)


def test_force_closure_grasp_on_the_cylinder_passes_the_lift_test(world: GraspWorld) -> None:
    r = world.try_grasp(AROUND_TOP_M, FROM_ABOVE, 0.0)
    assert epsilon_quality(r.contact_points_m, r.contact_normals, rho_m=world.rho_m) > 0.0
    assert world.lift_test(r)
    # the world is ready for the next grasp: the object is static again
    assert p.getDynamicsInfo(world.object, -1, physicsClientId=world.client)[0] == 0.0


def test_hand_closing_on_nothing_fails_the_lift_test(world: GraspWorld) -> None:
    r = world.try_grasp(np.array([0.0, 0.0, 0.30]), FROM_ABOVE, 0.0)
    assert not world.lift_test(r)


@pytest.mark.parametrize("a_m", [(0.04, 0.04, 0.04), (0.05, 0.03, 0.02)])
def test_superquadric_with_unit_exponents_is_the_ellipsoid_of_its_semi_axes(
    a_m: tuple[float, float, float],
) -> None:
    verts, tris = superquadric_surface(a_m, (1.0, 1.0))
    np.testing.assert_allclose(inside_outside(verts, a_m, (1.0, 1.0)), 1.0,
                               atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(verts / np.asarray(a_m), axis=1), 1.0, atol=1e-9)
    assert tris.max() == len(verts) - 1
    np.testing.assert_allclose(verts.max(axis=0), a_m, rtol=0.01)


def test_superquadric_surface_satisfies_eq_3_24_for_boxy_shapes() -> None:
    a_m, eps = (0.03, 0.04, 0.05), (0.3, 0.6)
    verts, _ = superquadric_surface(a_m, eps)
    np.testing.assert_allclose(inside_outside(verts, a_m, eps), 1.0, atol=1e-9)
    assert inside_outside(np.zeros(3), a_m, eps) < 1.0


def test_superquadric_object_in_the_world_spans_its_semi_axes() -> None:
    a_m = (0.05, 0.03, 0.02)
    with GraspWorld() as w:
        w.set_object(ObjectSpec("superquadric", a_m, exponents=(1.0, 1.0)))
        lo, hi = p.getAABB(w.object, physicsClientId=w.client)
        np.testing.assert_allclose(hi, a_m, atol=0.003)  # Bullet adds a small margin
        np.testing.assert_allclose(w.surface_distance_m(np.eye(3)), a_m, atol=0.002)


def test_generation_on_a_cylinder_keeps_force_closure_grasps_for_a_seed(tmp_path: Path) -> None:
    seen: list[tuple[int, int]] = []
    a = generate(CYLINDER, 240, seed=7, jobs=2, progress=lambda i, n: seen.append((i, n)))
    b = generate(CYLINDER, 240, seed=7, jobs=1)
    assert 0 < a.n_kept < a.n_tried - a.n_collision
    assert np.all(a.epsilon > 0.0)
    assert seen[-1] == (240, 240)
    np.testing.assert_array_equal(a.theta_rad, b.theta_rad)
    np.testing.assert_array_equal(a.h_m, b.h_m)
    back = read_dataset(write_dataset(tmp_path / "cyl", a))
    np.testing.assert_array_equal(back.quat_wxyz, a.quat_wxyz)
    assert back.spec == CYLINDER and back.n_tried == 240


def test_guarded_approach_stops_a_penetrating_hand_at_first_contact() -> None:
    # From above, the open hand clears the cylinder's top from about 10.6 cm up.
    pose = np.array([0.0, 0.0, 0.10])
    with GraspWorld() as strict:
        strict.set_object(CYLINDER)
        assert strict.try_grasp(pose, FROM_ABOVE, 0.0).in_collision
    with GraspWorld(GraspWorldConfig(approach_m=0.05)) as guarded:
        guarded.set_object(CYLINDER)
        r = guarded.try_grasp(pose, FROM_ABOVE, 0.0)
        assert not r.in_collision
        assert 0.004 <= r.backed_off_m <= 0.012
        np.testing.assert_allclose(r.hand_position_m, [0.0, 0.0, 0.10 + r.backed_off_m])
        # first contact: a millimetre and a half further in, it penetrates
        guarded._place(r.hand_position_m - [0.0, 0.0, 0.0015], FROM_ABOVE, 0.0, np.zeros(3))
        assert guarded.in_collision()
        # deeper than the allowed approach: still a collision
        assert guarded.try_grasp(np.array([0.0, 0.0, 0.05]), FROM_ABOVE, 0.0).in_collision
