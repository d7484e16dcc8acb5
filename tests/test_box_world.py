"""The two-arm box world (pybullet DIRECT): the robot's kinematics, grasps that lift a box and
grasps that do not, and the effect search of thesis §5.2.5."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pybullet as p
import pytest
from scipy.optimize import least_squares

from learning.arm_angles import ANGLE_NAMES, points_from_angles
from learning.arm_kinematics import (
    FOREARM_M,
    JOINT_LIMITS_RAD,
    PALM_FACE_M,
    PALM_NORMAL,
    SHOULDER_HALF_WIDTH_M,
    SHOULDER_HEIGHT_M,
    UPPER_ARM_M,
    grasp_estimate,
    palm_normals,
    palm_positions,
)
from learning.errors import PbdlabError
from services.app.box_effects import find_lifted_height, find_lifted_size
from services.sim.boxes.demonstration import BOX_SETUPS, make_box_demonstration
from services.sim.boxes.world import (
    BoxRun,
    BoxWorld,
    BoxWorldConfig,
    BoxWorldError,
    robot_urdf_path,
)

RATE_HZ = 30.0
SCENE = BoxWorldConfig()  # a 0.30 m box at the default place, 0.30 m below the shoulders
LENGTH_M = SCENE.box_size_m[0]
LO, HI = np.array(JOINT_LIMITS_RAD).T
PSI = np.array([1.45, -0.35, 0.0, 1.7])  # upper arm raised sideways, forearm up
REACH = np.array([0.1, 1.1, 0.0, 0.9])  # seeds the first solve: elbow down, forearm forward


def _solve(target_b: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """Left-arm angles (4,) putting the inner palm face centre at ``target_b`` (B, m), the
    palm facing the other hand (−y) as far as 4 joints allow."""
    def residual(a: np.ndarray) -> np.ndarray:
        q = np.r_[a, a][None]
        return np.r_[10.0 * (palm_positions(q)[0, 0] - target_b),
                     0.3 * (palm_normals(q)[0, 0] - (0.0, -1.0, 0.0)), 0.01 * (a - seed)]

    return least_squares(residual, np.clip(seed, LO + 1e-6, HI - 1e-6), bounds=(LO, HI),
                         xtol=1e-9, ftol=1e-9).x


def _min_jerk(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def grasp_motion(length_m: float, *, press_m: float, config: BoxWorldConfig = SCENE,
                 lift_m: float = 0.15, clear_m: float = 0.10) -> np.ndarray:
    """Angles (T, 8) at ``RATE_HZ``: from the Ψ pose to ``clear_m`` outside the palms' final
    targets, down to the box centre's height, in until the palms are ``press_m`` inside the
    faces of a box ``length_m`` long, then up ``lift_m`` and hold. Mirror-symmetric, so both
    arms get the left arm's angles."""
    x, z = config.box_x_m, config.box_centre_height_m - SHOULDER_HEIGHT_M
    y = 0.5 * length_m - press_m
    waypoints = [((x, y + clear_m, z + 0.12), 1.2), ((x, y + clear_m, z), 0.7), ((x, y, z), 0.6),
                 ((x, y, z), 0.3), ((x, y, z + lift_m), 1.0), ((x, y, z + lift_m), 0.4)]
    start = np.array(waypoints[0][0])
    q = _solve(start, REACH)
    frames = [PSI + (q - PSI) * s for s in _min_jerk(round(waypoints[0][1] * RATE_HZ))]
    for point, duration_s in waypoints[1:]:
        end = np.array(point)
        for s in _min_jerk(round(duration_s * RATE_HZ))[1:]:
            q = _solve(start + (end - start) * s, q)
            frames.append(q)
        start = end
    arm = np.array(frames)
    return np.concatenate([arm, arm], axis=1)


@pytest.fixture(scope="module")
def pressed() -> np.ndarray:
    """The motion for a 0.30 m box, palms pressed 1.5 cm into its faces."""
    return grasp_motion(LENGTH_M, press_m=0.015)


def _execute(angles: np.ndarray, config: BoxWorldConfig = SCENE) -> BoxRun:
    with BoxWorld(config) as world:
        return world.execute(angles, RATE_HZ)


def test_urdf_forward_kinematics_is_arm_angles_convention_with_the_robots_lengths() -> None:
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(robot_urdf_path()), useFixedBase=True, physicsClientId=client)
        info = [p.getJointInfo(robot, j, physicsClientId=client)
                for j in range(p.getNumJoints(robot, physicsClientId=client))]
        index = {i[1].decode(): i[0] for i in info}
        joints = [index[n] for n in ANGLE_NAMES]
        np.testing.assert_allclose([info[j][8:10] for j in joints], np.tile(JOINT_LIMITS_RAD,
                                                                            (2, 1)))
        q_all = np.random.default_rng(0).uniform(np.tile(LO, 2), np.tile(HI, 2), (25, 8))
        q_all[0] = 0.0
        fk = points_from_angles(q_all, shoulder_half_width_m=SHOULDER_HALF_WIDTH_M,
                                upper_arm_m=UPPER_ARM_M, forearm_m=FOREARM_M)
        palms, normals = palm_positions(q_all), palm_normals(q_all)
        lift = np.array([0.0, 0.0, SHOULDER_HEIGHT_M])
        for t, q in enumerate(q_all):
            for j, v in zip(joints, q, strict=True):
                p.resetJointState(robot, j, v, physicsClientId=client)
            for k, side in enumerate(("left", "right")):
                s = side[0]
                elbow, wrist, pad = (p.getLinkState(robot, index[f"{s}_{name}"],
                                                    computeForwardKinematics=True,
                                                    physicsClientId=client)
                                     for name in ("elbow", "wrist", "pad_tilt_x"))
                np.testing.assert_allclose(np.array(elbow[4]) - lift, fk[f"elbow_{side}"][t],
                                           atol=1e-6)
                np.testing.assert_allclose(np.array(wrist[4]) - lift, fk[f"wrist_{side}"][t],
                                           atol=1e-6)
                rot = np.array(p.getMatrixFromQuaternion(wrist[5])).reshape(3, 3)
                mirror = np.array([1.0, -1.0 if k else 1.0, 1.0])
                face = np.array(wrist[4]) - lift + rot @ (np.array(PALM_FACE_M) * mirror)
                np.testing.assert_allclose(face, palms[t, k], atol=1e-6)
                # the pad's gimbal (at rest) pivots on the face centre; its inner face is the
                # pad frame's -y side (+y on the right)
                np.testing.assert_allclose(np.array(pad[4]) - lift, palms[t, k], atol=1e-6)
                pad_rot = np.array(p.getMatrixFromQuaternion(pad[5])).reshape(3, 3)
                np.testing.assert_allclose(pad_rot @ (mirror * (0, -1, 0)), normals[t, k],
                                           atol=1e-4)
    finally:
        p.disconnect(client)
    # all-zero angles: both arms straight forward, the pads' normals PALM_NORMAL, mirrored
    np.testing.assert_allclose(fk["wrist_left"][0],
                               (UPPER_ARM_M + FOREARM_M, SHOULDER_HALF_WIDTH_M, 0.0))
    np.testing.assert_allclose(normals[0], [PALM_NORMAL, np.multiply(PALM_NORMAL, (1, -1, 1))],
                               atol=1e-12)
    # equal angles: mirror images through y -> -y
    same = palm_positions(np.c_[q_all[:, :4], q_all[:, :4]])
    np.testing.assert_allclose(same[:, 1], same[:, 0] * (1, -1, 1), atol=1e-12)


def test_fk_estimate_of_the_motion_is_the_box_it_was_built_for(pressed: np.ndarray) -> None:
    est = grasp_estimate(pressed)
    assert est["palm_gap_m"] == pytest.approx(LENGTH_M - 0.03, abs=0.002)
    assert est["box_length_m"] == pytest.approx(LENGTH_M, abs=0.002)
    assert est["box_centre_height_m"] == pytest.approx(SCENE.box_centre_height_m, abs=0.003)
    assert est["box_x_m"] == pytest.approx(SCENE.box_x_m, abs=0.003)
    assert est["frame"] < len(pressed) - 1.0 * RATE_HZ  # the grasp, before the lift


def test_palms_pressed_into_a_030_box_lift_and_hold_it(pressed: np.ndarray) -> None:
    with BoxWorld(SCENE) as world:
        run = world.execute(pressed, RATE_HZ)
        again = world.execute(pressed, RATE_HZ)
    assert run.success and run.held and run.failure is None
    assert run.lifted_m == pytest.approx(0.15, abs=0.02)
    assert run.slip_m < 0.005
    assert not run.hit_stand and not run.hit_box_top
    assert run.min_palm_gap_m == pytest.approx(LENGTH_M, abs=0.005)  # stopped by the box
    assert 5.0 < run.max_palm_force_n < SCENE.crush_force_n
    assert run.max_penetration_m < 0.005
    # every execute rebuilds the scene: the same motion gives the same run
    np.testing.assert_array_equal(run.box_m, again.box_m)
    assert len(run.box_m) == len(run.time_s) == len(run.palm_m)


def test_a_box_6cm_smaller_is_never_touched(pressed: np.ndarray) -> None:
    small = BoxWorldConfig(box_size_m=(LENGTH_M - 0.06, 0.15, 0.12))
    run = _execute(pressed, small)
    assert not run.success and run.failure == "not_lifted"
    assert run.max_palm_force_n == 0.0
    assert abs(run.lifted_m) < 0.005


def test_palms_that_stay_2cm_outside_the_faces_do_not_lift() -> None:
    run = _execute(grasp_motion(LENGTH_M, press_m=-0.02))
    assert not run.success and run.failure == "not_lifted"
    assert run.max_palm_force_n == 0.0
    assert run.min_palm_gap_m > LENGTH_M + 0.02


def test_palms_driven_far_inside_crush_the_box() -> None:
    run = _execute(grasp_motion(LENGTH_M, press_m=0.045))
    assert not run.success and run.failure == "crushed"
    assert run.max_palm_force_n > SCENE.crush_force_n


def test_lifted_size_is_found_near_the_fk_estimate(pressed: np.ndarray) -> None:
    res = find_lifted_size(pressed, RATE_HZ, height_m=SCENE.box_centre_height_m)
    assert res.estimate_m == pytest.approx(LENGTH_M, abs=0.002)
    assert res.effect_m is not None and res.lifted_range_m is not None
    assert res.effect_m == pytest.approx(res.estimate_m, abs=0.02)
    lo, hi = res.lifted_range_m
    assert lo < LENGTH_M < hi
    values = [t.value_m for t in res.trials]
    assert values == sorted(values)
    # the range is bounded by a box the palms miss and one they crush
    assert {t.run.failure for t in res.trials if t.value_m < lo} <= {"not_lifted", "dropped"}
    assert {t.run.failure for t in res.trials if t.value_m > hi} == {"crushed"}
    assert lo <= res.estimate["palm_gap_m"] + 0.006


def test_lifted_height_is_centred_on_the_palms_height(pressed: np.ndarray) -> None:
    h = SCENE.box_centre_height_m
    res = find_lifted_height(pressed, RATE_HZ, size_m=LENGTH_M,
                             candidates=[h + d for d in (-0.16, -0.08, 0.0, 0.08, 0.16)])
    assert [t.run.success for t in res.trials] == [False, True, True, True, False]
    assert res.effect_m == pytest.approx(h, abs=1e-6)
    assert res.estimate_m == pytest.approx(h, abs=0.003)


@pytest.mark.parametrize("setup", BOX_SETUPS)
def test_the_demonstrators_own_grasps_lift_boxes_around_their_fk_estimate(setup: str) -> None:
    # The person's true angles, executed as they are: within the joint limits, and lifting
    # the box the FK estimates and boxes 1.5 cm shorter and longer (a range >= 3 cm wide).
    demo = make_box_demonstration(setup, 1, 0)
    angles = demo.angles(np.arange(0.0, demo.duration_s, 1.0 / RATE_HZ))
    est = grasp_estimate(angles)
    res = find_lifted_size(angles, RATE_HZ, height_m=est["box_centre_height_m"],
                           candidates=[est["box_length_m"] + d for d in (-0.015, 0.0, 0.015)])
    assert [t.run.failure for t in res.trials] == [None, None, None]
    for t in res.trials:
        assert t.run.clipped_rad == 0.0
        assert t.run.lifted_m > 0.05 and t.run.slip_m < 0.005
        assert 5.0 < t.run.max_palm_force_n < SCENE.crush_force_n
        assert t.run.max_speed_m_s < 1.0
    assert res.effect_m == pytest.approx(est["box_length_m"], abs=1e-6)


def test_a_box_knocked_off_its_stand_lands_on_the_floor_and_is_dropped(
        pressed: np.ndarray) -> None:
    # 16 cm longer than the motion's box: the palms come down on its top and push it off.
    run = _execute(pressed, BoxWorldConfig(box_size_m=(LENGTH_M + 0.16, 0.15, 0.12)))
    assert not run.success and run.failure == "dropped"
    assert run.hit_box_top
    bottom = run.box_m[:, 2] - 0.5 * 0.15  # lying on a side at most 0.15 m high
    assert bottom.min() > -0.01 and run.box_m[-1, 2] < 0.1  # on the floor, not under it
    assert run.lifted_m == pytest.approx(run.box_m[-1, 2] - SCENE.box_centre_height_m, abs=1e-3)
    assert run.max_speed_m_s < SCENE.eject_speed_m_s


def test_a_box_moving_faster_than_a_hand_can_push_it_is_reported_ejected(
        pressed: np.ndarray) -> None:
    # No physics blow-up to hand: a limit below the lift's 0.3 m/s shows how one is reported.
    run = _execute(pressed, BoxWorldConfig(eject_speed_m_s=0.1))
    assert not run.success and not run.held and run.failure == "ejected"
    assert run.max_speed_m_s > 0.1
    assert run.lifted_m == pytest.approx(0.15, abs=0.02)  # otherwise the same run


def test_an_arm_touching_the_stand_fails_the_grasp() -> None:
    # The palms close 10 cm below the box's centre, beside a stand wider than the box.
    low = BoxWorldConfig(box_centre_height_m=SCENE.box_centre_height_m - 0.10)
    run = _execute(grasp_motion(LENGTH_M, press_m=0.015, config=low),
                   BoxWorldConfig(stand_radius_m=0.2))
    assert run.hit_stand and run.failure == "hit_stand" and not run.success


@pytest.mark.parametrize("mutate", [
    lambda q: np.where(np.arange(q.size).reshape(q.shape) == 17, np.nan, q),
    lambda q: q[:, :7],
    lambda q: q[0],
    lambda q: q[:0],
], ids=["nan", "seven_columns", "one_dimensional", "no_frames"])
def test_malformed_angles_are_refused_with_a_clear_error(
        pressed: np.ndarray, mutate: Callable[[np.ndarray], np.ndarray]) -> None:
    bad = mutate(pressed)
    with BoxWorld(SCENE) as world, pytest.raises(BoxWorldError, match="expected"):
        world.execute(bad, RATE_HZ)
    with pytest.raises(PbdlabError, match="expected"):
        find_lifted_size(bad, RATE_HZ, height_m=1.0)


def test_bad_scenes_are_refused_and_unreachable_boxes_are_failed_runs(
        pressed: np.ndarray) -> None:
    for kwargs in ({"box_size_m": (0.0, 0.15, 0.12)}, {"box_size_m": (-0.3, 0.15, 0.12)},
                   {"box_centre_height_m": 0.05}, {"box_mass_kg": 0.0},
                   {"eject_speed_m_s": 0.0}, {"pad_stiffness_nm_per_rad": -1.0}):
        with pytest.raises(BoxWorldError, match="expected"):
            BoxWorldConfig(**kwargs)
    with BoxWorld(SCENE) as world, pytest.raises(BoxWorldError, match="rate_hz"):
        world.execute(pressed, 0.0)
    with pytest.raises(BoxWorldError, match="candidates"):
        find_lifted_size(pressed, RATE_HZ, height_m=1.0, candidates=[0.3, -0.1])
    far = _execute(pressed, BoxWorldConfig(box_x_m=1.2))
    assert not far.success and far.failure == "not_lifted"
    inside = _execute(pressed, BoxWorldConfig(box_x_m=0.05))  # overlaps the torso
    assert not inside.success and inside.failure == "start_collision"
    beyond = pressed.copy()
    beyond[:, 3] += 1.0  # the elbows past their limit: executed clipped, and said so
    assert _execute(beyond).clipped_rad == pytest.approx(0.3, abs=1e-6)
