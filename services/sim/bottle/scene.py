"""Building the bottle-opening scene in its own pybullet client, and IK for the flange.

Kept apart from :mod:`services.sim.bottle.world` (which runs the task) so each stays short.
World frame: m, z up, the table top at ``TABLE_Z_M``; the bottle stands at ``bottle_xy_m``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from services.sim.bottle.models import (
    FLANGE_OFFSET_M,
    BottleGeometry,
    bottle_urdf,
    write_arm_with_hand,
)
from services.sim.hand import PAD_FRICTION

__all__ = ["Scene", "build_scene", "solve_flange_down"]

_TABLE_SIZE_M = (0.6, 0.8)  # x, y extent of the table top
_CAP_FRICTION = 1.0  # Bullet multiplies coefficients: pad × cap = PAD_FRICTION


@dataclass(frozen=True)
class Scene:
    """Body and joint indices of a built scene (all in ``client``)."""

    client: int
    robot: int
    bottle: int
    ft_joint: int
    lift_joint: int
    thread_joint: int
    cap_link: int


def _static_box(client: int, half_m: tuple[float, float, float], pos_m: tuple[float, ...]) -> int:
    col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half_m, physicsClientId=client)
    vis = p.createVisualShape(
        p.GEOM_BOX, halfExtents=half_m, rgbaColor=(0.55, 0.4, 0.3, 1), physicsClientId=client
    )
    return int(
        p.createMultiBody(0.0, col, vis, basePosition=pos_m, physicsClientId=client)
    )


def build_scene(
    client: int,
    directory: Path,
    geometry: BottleGeometry,
    arm_base_m: tuple[float, float, float],
    bottle_xy_m: tuple[float, float],
    table_z_m: float,
) -> Scene:
    """Load table, pedestal, arm with hand and bottle into ``client``; URDFs go to ``directory``.

    Damping that would eat torque between the wrist and the cap is removed: the iiwa's wrist
    damping (its torque mode compensates joint friction) and the bodies' default velocity
    damping on hand and cap.
    """
    tx, ty = _TABLE_SIZE_M
    half_z = table_z_m / 2
    _static_box(client, (tx / 2, ty / 2, half_z), (bottle_xy_m[0], bottle_xy_m[1], half_z))
    _static_box(client, (0.12, 0.12, half_z), (arm_base_m[0], arm_base_m[1], half_z))  # pedestal
    robot = p.loadURDF(
        str(write_arm_with_hand(directory)), arm_base_m, useFixedBase=True,
        physicsClientId=client,
    )
    bottle_path = Path(directory) / "bottle.urdf"
    bottle_path.write_text(bottle_urdf(geometry))
    bottle = p.loadURDF(
        str(bottle_path), (bottle_xy_m[0], bottle_xy_m[1], table_z_m), useFixedBase=True,
        physicsClientId=client,
    )
    joints = _joint_indices(client, bottle)
    for j in range(p.getNumJoints(robot, physicsClientId=client)):
        p.changeDynamics(robot, j, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                         physicsClientId=client)
    for link in range(p.getNumJoints(bottle, physicsClientId=client)):
        p.changeDynamics(bottle, link, linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                         physicsClientId=client)
    for j in range(p.getNumJoints(robot, physicsClientId=client)):
        if p.getJointInfo(robot, j, physicsClientId=client)[12].decode().endswith("_tip_link"):
            p.changeDynamics(robot, j, lateralFriction=PAD_FRICTION, physicsClientId=client)
    p.changeDynamics(bottle, joints["cap_thread"], lateralFriction=_CAP_FRICTION,
                     physicsClientId=client)
    p.enableJointForceTorqueSensor(bottle, joints["ft_sensor"], True, physicsClientId=client)
    return Scene(
        client=client, robot=robot, bottle=bottle, ft_joint=joints["ft_sensor"],
        lift_joint=joints["cap_lift"], thread_joint=joints["cap_thread"],
        cap_link=joints["cap_thread"],
    )


def _joint_indices(client: int, body: int) -> dict[str, int]:
    return {
        p.getJointInfo(body, j, physicsClientId=client)[1].decode(): j
        for j in range(p.getNumJoints(body, physicsClientId=client))
    }


def solve_flange_down(
    scene: Scene,
    flange_m: np.ndarray,
    rest_rad: tuple[float, ...],
    n_arm: int = 7,
    tol_m: float = 1e-6,
) -> np.ndarray:
    """Joint angles (n_arm,), rad, with the flange face at ``flange_m`` pointing straight down.

    Joint 7's axis is then vertical, so joint 7's own angle only yaws the hand; callers set
    it. Iterates pybullet's IK from ``rest_rad``, resetting the arm to each answer, until the
    flange is within ``tol_m``; the arm is left at the answer.
    """
    c, robot = scene.client, scene.robot
    for j, rest in enumerate(rest_rad):
        p.resetJointState(robot, j, rest, physicsClientId=c)
    # IK targets joint 7's frame, which lies FLANGE_OFFSET_M above the face when pointing down.
    target = np.asarray(flange_m, dtype=float) + (0.0, 0.0, FLANGE_OFFSET_M)
    down = p.getQuaternionFromEuler((np.pi, 0.0, 0.0))
    for _ in range(20):
        sol = p.calculateInverseKinematics(
            robot, n_arm - 1, target.tolist(), down, maxNumIterations=200,
            residualThreshold=1e-9, physicsClientId=c,
        )
        q = np.asarray(sol[:n_arm])
        for j in range(n_arm):
            p.resetJointState(robot, j, q[j], physicsClientId=c)
        state = p.getLinkState(robot, n_arm - 1, computeForwardKinematics=True, physicsClientId=c)
        z_axis = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)[:, 2]
        if np.linalg.norm(np.array(state[4]) - target) < tol_m and z_axis[2] < -1.0 + 1e-10:
            return q
    raise ValueError(
        f"no IK solution with the flange down at {np.round(flange_m, 3).tolist()} m; "
        "move the bottle or the arm base closer"
    )
