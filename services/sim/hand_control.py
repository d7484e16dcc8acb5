"""Driving the three-finger hand in a pybullet world: grip-force control and pad contacts.

Grip force is commanded per finger through its flexion joint: a velocity motor closing the
finger whose force limit is the torque that gives the wanted pad force at the pad's current
lever about the flexion axis, so a stalled pad presses with the commanded force. The distal
joints follow ``q_flex / 3`` by stiff position motors (the URDF's <mimic>, which pybullet
ignores), and each finger swings about the palm axis on a torsional spring. Why the spring
and its damping have their values: ``docs/simulator.md``, section "hand_control.py".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from services.sim.hand import DISTAL_RATIO, FINGERS, OPEN_FLEX_RAD, PAD_RADIUS_M

__all__ = ["Hand"]

_CLOSE_SPEED_RAD_S = 0.6  # closing speed until the pad touches
_FLEX_MAX_NM = 5.0  # the URDF's effort limit: at most ~45 N per pad
_DISTAL_HOLD_NM = 10.0  # far above pad force × distal lever, so the coupling stays rigid
_SPRING_NM_PER_RAD = 150.0
# Damping ratio ≈ 0.75 for a finger's 7.5e-4 kg·m² about the palm axis (≈ 70 Hz); applied
# explicitly at 1 kHz (ω·dt ≈ 0.45) it is well inside its stability limit.
_SPRING_NM_S_PER_RAD = 0.5
_MIN_LEVER_M = 0.03  # guard for degenerate poses: a real lever is about 0.105 m


@dataclass(frozen=True)
class _Finger:
    swing: int  # joint about the palm axis: fingerI_spread, or finger3_mount
    flex: int
    distal: int
    proximal_link: int  # link frame = flexion joint frame
    tip_link: int


class Hand:
    """The hand's joints on one multibody of one pybullet client.

    Parameters
    ----------
    client : int
        pybullet physics client id.
    body : int
        The multibody carrying the hand (joint names as in ``three_finger_hand.urdf``).
    """

    def __init__(self, client: int, body: int) -> None:
        self.client = client
        self.body = body
        names = {
            p.getJointInfo(body, j, physicsClientId=client)[1].decode(): j
            for j in range(p.getNumJoints(body, physicsClientId=client))
        }
        self.fingers = tuple(
            _Finger(
                swing=names[f"finger{i}_spread" if i != 3 else "finger3_mount"],
                flex=names[f"finger{i}_flex"],
                distal=names[f"finger{i}_distal"],
                proximal_link=names[f"finger{i}_flex"],
                tip_link=names[f"finger{i}_tip"],
            )
            for i in FINGERS
        )
        self._swing = [f.swing for f in self.fingers]
        if any(
            p.getJointInfo(body, j, physicsClientId=client)[2] != p.JOINT_REVOLUTE
            for j in self._swing
        ):
            raise ValueError("expected the arm model's hand, whose finger3_mount is revolute")
        # The swing joints are spring-driven by torque: their default motors must go.
        p.setJointMotorControlArray(body, self._swing, p.VELOCITY_CONTROL, forces=[0.0] * 3,
                                    physicsClientId=client)

    @property
    def tip_links(self) -> tuple[int, ...]:
        """Link indices of the three pads, fingers 1, 2, 3."""
        return tuple(f.tip_link for f in self.fingers)

    def set_open(self, flex_rad: float = OPEN_FLEX_RAD) -> None:
        """Put every finger at ``flex_rad`` at once (a reset, not a motion) and hold it there."""
        for f in self.fingers:
            p.resetJointState(self.body, f.flex, flex_rad, physicsClientId=self.client)
            p.resetJointState(
                self.body, f.distal, DISTAL_RATIO * flex_rad, physicsClientId=self.client
            )
        self.command_open(flex_rad)

    def command_open(self, flex_rad: float = OPEN_FLEX_RAD) -> None:
        """Drive the fingers to ``flex_rad`` (position control)."""
        for f in self.fingers:
            p.setJointMotorControl2(
                self.body, f.flex, p.POSITION_CONTROL, targetPosition=flex_rad,
                force=_FLEX_MAX_NM, physicsClientId=self.client,
            )
        self.couple_distal()

    def command_grip(self, grip_n: float, axis_xy: tuple[float, float]) -> None:
        """Close on an object whose axis is vertical through ``axis_xy`` (m) with ``grip_n`` N.

        Each pad gets a third of ``grip_n`` along the horizontal line to the axis; call it once
        per control period, since the lever changes as the finger moves.
        """
        per_pad_n = max(grip_n, 0.0) / len(self.fingers)
        for f in self.fingers:
            torque = min(per_pad_n * self._lever_m(f, axis_xy), _FLEX_MAX_NM)
            p.setJointMotorControl2(
                self.body, f.flex, p.VELOCITY_CONTROL, targetVelocity=_CLOSE_SPEED_RAD_S,
                force=torque, physicsClientId=self.client,
            )
        self.couple_distal()

    def couple_distal(self) -> None:
        """Point each distal motor at ``DISTAL_RATIO`` × its flexion angle."""
        for f in self.fingers:
            q = p.getJointState(self.body, f.flex, physicsClientId=self.client)[0]
            p.setJointMotorControl2(
                self.body, f.distal, p.POSITION_CONTROL, targetPosition=DISTAL_RATIO * q,
                force=_DISTAL_HOLD_NM, physicsClientId=self.client,
            )

    def flex_rad(self) -> np.ndarray:
        """Flexion angles (3,), rad, fingers 1, 2, 3."""
        return np.array(
            [p.getJointState(self.body, f.flex, physicsClientId=self.client)[0]
             for f in self.fingers]
        )

    def pad_forces_n(self, other: int, other_link: int) -> tuple[float, float, float]:
        """Normal contact force, N, of each pad on link ``other_link`` of body ``other``."""
        out = []
        for f in self.fingers:
            contacts = p.getContactPoints(
                bodyA=self.body, bodyB=other, linkIndexA=f.tip_link, linkIndexB=other_link,
                physicsClientId=self.client,
            )
            out.append(float(sum(c[9] for c in contacts)))
        return out[0], out[1], out[2]

    def apply_springs(self) -> None:
        """Torques of the swing springs about the tripod pose; call before every physics step
        (pybullet clears applied joint torques after each)."""
        states = p.getJointStates(self.body, self._swing, physicsClientId=self.client)
        torques = [-_SPRING_NM_PER_RAD * s[0] - _SPRING_NM_S_PER_RAD * s[1] for s in states]
        p.setJointMotorControlArray(self.body, self._swing, p.TORQUE_CONTROL, forces=torques,
                                    physicsClientId=self.client)

    def _lever_m(self, f: _Finger, axis_xy: tuple[float, float]) -> float:
        """Moment arm, m, of an inward horizontal pad force about the flexion axis."""
        pad = np.array(
            p.getLinkState(self.body, f.tip_link, computeForwardKinematics=True,
                           physicsClientId=self.client)[4]
        )
        prox = p.getLinkState(
            self.body, f.proximal_link, computeForwardKinematics=True, physicsClientId=self.client
        )
        joint = np.array(prox[4])
        rot = np.array(p.getMatrixFromQuaternion(prox[5])).reshape(3, 3)
        axis = rot @ np.array([0.0, -1.0, 0.0])  # the flexion axis, as in the URDF
        inward = np.array([axis_xy[0] - pad[0], axis_xy[1] - pad[1], 0.0])
        norm = float(np.linalg.norm(inward))
        if norm < 1e-9:
            return _MIN_LEVER_M
        inward /= norm
        contact = pad + PAD_RADIUS_M * inward
        lever = float(np.cross(contact - joint, inward) @ axis)
        return max(lever, _MIN_LEVER_M)
