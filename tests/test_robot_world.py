"""The robot bottle-opening world (thesis §4.3.4): a real pybullet scene in DIRECT mode."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pybullet as p
import pytest

from services.sim.bottle.demonstration import BOTTLES, friction_torque
from services.sim.bottle.world import BottleWorld, Reading, WorldConfig
from services.sim.hand import HAND_JOINTS, PAD_FRICTION, hand_urdf_path

CAP_RADIUS_M = 0.055


def _ramp_until_turning(world: BottleWorld, rate_nm_s: float = 4.0) -> float:
    """Raise the wrist torque (grip 20 N per N·m plus a margin) until the cap has turned
    0.02 rad; return the peak F/T torque before that, N·m."""
    start_rad = world.cap_angle_rad
    peak = 0.0
    tau = 0.0
    while tau < 6.0:
        tau += rate_nm_s / world.config.control_hz
        r = world.step(tau, 20.0 * tau + 4.5)
        peak = max(peak, r.torque_nm)
        if r.cap_angle_rad - start_rad > 0.02:
            return peak
    raise AssertionError(f"cap did not turn up to {tau:.2f} N·m")


def _turn(world: BottleWorld, reading: Reading, steps: int, speed_rad_s: float = 1.0
          ) -> list[float]:
    """Turn at ``speed_rad_s`` (a PI loop on ds/dt) for ``steps`` control periods; return the
    F/T torque minus the thread's friction level over the second half, N·m."""
    hz = world.config.control_hz
    integral, s_prev, r = world.friction_nm, reading.wrist_rad, reading
    errors = []
    for k in range(steps):
        err = speed_rad_s - (r.wrist_rad - s_prev) * hz
        s_prev = r.wrist_rad
        integral += 1.0 * err / hz
        tau = integral + 0.3 * err
        r = world.step(tau, 20.0 * abs(tau) + 3.0)
        if k >= steps // 2:
            errors.append(r.torque_nm - world.friction_nm)
    return errors


def test_hand_urdf_declares_three_fingers_with_spread_flex_coupled_distal_and_pads():
    client = p.connect(p.DIRECT)
    try:
        hand = p.loadURDF(str(hand_urdf_path()), physicsClientId=client)
        info = [p.getJointInfo(hand, j, physicsClientId=client)
                for j in range(p.getNumJoints(hand, physicsClientId=client))]
        kinds = {i[1].decode(): i[2] for i in info}
        children = {i[1].decode(): i[12].decode() for i in info}
        friction = {i[12].decode(): p.getDynamicsInfo(hand, i[0], physicsClientId=client)[1]
                    for i in info}
    finally:
        p.disconnect(client)
    assert set(kinds) == set(HAND_JOINTS)
    for k in (1, 2, 3):
        assert kinds[f"finger{k}_flex"] == p.JOINT_REVOLUTE
        assert kinds[f"finger{k}_distal"] == p.JOINT_REVOLUTE
        assert kinds[f"finger{k}_tip"] == p.JOINT_FIXED
        assert children[f"finger{k}_tip"] == f"finger{k}_tip_link"
        assert friction[f"finger{k}_tip_link"] == pytest.approx(PAD_FRICTION)
    assert kinds["finger1_spread"] == kinds["finger2_spread"] == p.JOINT_REVOLUTE
    assert kinds["finger3_mount"] == p.JOINT_FIXED  # finger 3 does not spread (Barrett)
    mimic = {j.get("name"): j.find("mimic") for j in ET.parse(hand_urdf_path()).iter("joint")}
    for k in (1, 2, 3):
        coupling = mimic[f"finger{k}_distal"]
        assert coupling is not None and coupling.get("joint") == f"finger{k}_flex"
        assert float(coupling.get("multiplier", "0")) == pytest.approx(1 / 3)


def test_cap_stays_below_breakaway_with_firm_grip_and_turns_above_it():
    with BottleWorld(WorldConfig("b2")) as world:
        world.reach()
        for _ in range(30):
            held = world.step(0.8 * BOTTLES["b2"].breakaway_nm, 40.0)
        assert abs(held.cap_angle_rad) < 2e-3
        assert held.torque_nm == pytest.approx(0.8 * BOTTLES["b2"].breakaway_nm, abs=0.05)
        for _ in range(20):
            turned = world.step(1.2 * BOTTLES["b2"].breakaway_nm, 40.0)
        assert turned.cap_angle_rad > 0.1
        # No slip at this grip: the wrist's s follows the cap (within the fingers' springs).
        assert turned.wrist_rad == pytest.approx(turned.cap_angle_rad, abs=0.02)


def test_ft_torque_while_turning_steadily_matches_the_friction_level():
    with BottleWorld(WorldConfig("b1")) as world:
        errors = _turn(world, world.reach(), 120)
        angle = world.cap_angle_rad
        assert angle > 0.5
        assert world.friction_nm == pytest.approx(
            float(friction_torque(BOTTLES["b1"], np.asarray(angle)))
        )
        assert abs(np.mean(errors)) < 0.02
        assert np.std(errors) < 0.05


def test_too_little_grip_slips_the_wrist_turns_and_the_cap_does_not():
    grip_n = 4.0  # μ·F·r ≈ 0.27 N·m, far below the torque
    with BottleWorld(WorldConfig("b2")) as world:
        start = world.reach()
        for _ in range(20):
            r = world.step(1.0, grip_n)
        assert r.wrist_rad > 0.3
        assert abs(r.cap_angle_rad) < 0.01
        assert r.torque_nm < PAD_FRICTION * grip_n * CAP_RADIUS_M * 1.3
        back = world.release()
        assert back.arm_rad[6] == pytest.approx(start.arm_rad[6], abs=0.01)
        assert back.grip_n == 0.0


@pytest.mark.parametrize(
    ("bottle", "loose", "expected_nm"),
    [
        ("b1", False, BOTTLES["b1"].breakaway_nm),
        ("b4", False, BOTTLES["b4"].breakaway_nm),
        ("b4", True, BOTTLES["b4"].kinetic_nm + BOTTLES["b4"].restick_nm),
        ("b5", False, BOTTLES["b5"].breakaway_nm),
        ("b6", False, BOTTLES["b6"].breakaway_nm),
    ],
)
def test_cap_breaks_free_at_the_bottle_models_torque(bottle, loose, expected_nm):
    # A loose b4 (seal long broken) lets go at kinetic + re-stick; a tight one needs its
    # full break-away.
    with BottleWorld(WorldConfig(bottle, loose=loose)) as world:
        world.reach()
        assert _ramp_until_turning(world) == pytest.approx(expected_nm, rel=0.05, abs=0.03)


def test_sticky_bottle_resticks_between_turns():
    b4 = BOTTLES["b4"]
    with BottleWorld(WorldConfig("b4")) as world:
        world.reach()
        _ramp_until_turning(world)
        _turn(world, world.reading(), 60)
        world.release()
        world.reach()
        theta = world.cap_angle_rad
        assert theta > 0.5
        expected = float(friction_torque(b4, np.asarray(theta), theta))
        assert expected > b4.kinetic_nm + b4.restick_nm  # the honey has stuck again
        assert _ramp_until_turning(world) == pytest.approx(expected, rel=0.05)


def test_lift_fails_before_the_thread_is_undone_and_succeeds_after():
    with BottleWorld(WorldConfig("b1", thread_rad=0.4)) as world:
        assert world.lift() is False
        assert world.cap_lift_m < 1e-3
        world.reach()
        r = world.step(0.0, 15.0)
        while not r.thread_undone:
            r = world.step(0.75 if r.cap_angle_rad < 0.5 else 0.0, 15.0)
            assert r.t_s < 10.0
        world.release()
        assert world.lift() is True
        assert world.cap_lift_m > 0.02


def test_two_worlds_in_one_process_are_independent():
    with BottleWorld(WorldConfig("b1")) as a, BottleWorld(WorldConfig("b1")) as b:
        assert a.client != b.client
        ra, rb = a.reach(), b.reach()
        assert ra == rb  # same config and seed, interleaved: identical
        with BottleWorld(WorldConfig("b6", seed=3)) as other:
            other.reach()
            for _ in range(30):
                other.step(1.5, 40.0)
            assert other.cap_angle_rad > 0.1
        for _ in range(30):
            ra = a.step(0.3, 10.0)
        assert abs(b.cap_angle_rad) < 1e-3
        assert b.time_s < a.time_s
        for _ in range(30):
            rb = b.step(0.3, 10.0)
        assert isinstance(rb, Reading)
        assert rb == ra


def test_unknown_bottle_name_raises_value_error_naming_it_and_the_valid_ones():
    with pytest.raises(ValueError, match=r"'b9'.*b1, b2, b3, b4, b5, b6"):
        BottleWorld(WorldConfig("b9"))
