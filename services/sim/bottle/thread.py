"""The cap's thread in the pybullet bottle: Coulomb friction that follows the rig's model, and
the lift lock that holds the cap down until the thread is undone (thesis §4.3.4).

The friction level is :func:`services.sim.bottle.catalogue.friction_torque` (the same bottle
model as the demonstration rig) at the model angle ``offset + cap angle``, where ``offset`` is
0 for a tight bottle and several decay constants for a loose one (its seal broke long ago), and
the re-stick is counted from the angle at which the current grasp began.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from services.sim.bottle.catalogue import Bottle, friction_torque

__all__ = ["CapThread"]

LOOSE_DECAYS = 8.0  # "loose": the seal let go 8 decay constants ago (excess < 0.04 %)
_RESTICK_MIN_RAD = 0.02  # a turn this small (the preload's creep) is not yet a first turn
_SLIDING = 0.999  # the thread slides while its friction motor is saturated to this fraction
_UNTHREADED_NM = 0.02  # a cap resting on an undone thread still drags a little
_LOCK_N = 5000.0  # far above the pull of any grip the hand can make (≤ ~150 N × μ)


class CapThread:
    """Friction and lock of the cap joints of one bottle body.

    Parameters
    ----------
    client, body : int
        pybullet client and the bottle multibody.
    thread_joint, lift_joint : int
        The cap's revolute (about the bottle axis, opening positive) and prismatic (+z) joints.
    bottle : Bottle
        Friction parameters.
    thread_rad : float
        Accumulated cap rotation that undoes the thread, rad.
    loose : bool
        Start with the seal broken: only kinetic friction plus re-stick is felt.
    """

    def __init__(
        self,
        client: int,
        body: int,
        thread_joint: int,
        lift_joint: int,
        bottle: Bottle,
        thread_rad: float,
        loose: bool,
    ) -> None:
        self.client, self.body = client, body
        self.thread_joint, self.lift_joint = thread_joint, lift_joint
        self.bottle = bottle
        self.thread_rad = thread_rad
        self.offset_rad = LOOSE_DECAYS * bottle.decay_rad if loose else 0.0
        # A loose bottle has turned before, so even its first grasp meets re-stuck thread.
        self.turn_start_rad = self.offset_rad
        self.undone = False
        self._stick_rad = 0.0
        self._level_nm = self.level_nm()
        p.setJointMotorControl2(body, lift_joint, p.POSITION_CONTROL, targetPosition=0.0,
                                force=_LOCK_N, physicsClientId=client)

    @property
    def angle_rad(self) -> float:
        """True accumulated cap rotation, rad, opening positive."""
        return float(p.getJointState(self.body, self.thread_joint, physicsClientId=self.client)[0])

    @property
    def lift_m(self) -> float:
        """Height of the cap above its seat, m."""
        return float(p.getJointState(self.body, self.lift_joint, physicsClientId=self.client)[0])

    def begin_turn(self) -> None:
        """A grasp begins: the re-stick is counted from here on."""
        theta = self.offset_rad + self.angle_rad
        self.turn_start_rad = theta if theta > _RESTICK_MIN_RAD else 0.0

    def level_nm(self, angle_rad: float | None = None) -> float:
        """Friction level, N·m, at cap angle ``angle_rad`` (default: now)."""
        if self.undone:
            return _UNTHREADED_NM
        theta = self.offset_rad + (self.angle_rad if angle_rad is None else angle_rad)
        return float(friction_torque(self.bottle, np.asarray(theta), self.turn_start_rad))

    def update(self) -> None:
        """Set this physics step's friction; free the lift once the thread is undone."""
        theta, _, _, motor_nm = p.getJointState(
            self.body, self.thread_joint, physicsClientId=self.client
        )
        if not self.undone and theta >= self.thread_rad:
            self.undone = True
            p.setJointMotorControl2(self.body, self.lift_joint, p.VELOCITY_CONTROL, force=0.0,
                                    physicsClientId=self.client)
        # Stick-slip as a position motor at the stick angle whose force is capped at the
        # friction level: it holds the cap below that torque and resists with exactly that
        # torque above it (a bare velocity motor lets a stuck cap creep, the iterative
        # solver never quite converging). While the motor is saturated the thread slides, so
        # the stick angle follows the cap.
        if abs(motor_nm) >= _SLIDING * self._level_nm:
            self._stick_rad = theta
        self._level_nm = self.level_nm(theta)
        p.setJointMotorControl2(
            self.body, self.thread_joint, p.POSITION_CONTROL, targetPosition=self._stick_rad,
            targetVelocity=0.0, force=self._level_nm, physicsClientId=self.client,
        )
