"""A pybullet scene where a robot opens a bottle cap (thesis ch. 4, §4.3.4).

A KUKA iiwa on a pedestal beside a table holds the three-finger hand (``bottle/models.py``)
on its flange; the flange points straight down over a bottle fixed to the table through a
force-torque sensor. The cap (c5, 110 mm) turns on a revolute joint about the bottle's axis
against Coulomb thread friction that follows the demonstration rig's model
(:func:`services.sim.bottle.catalogue.friction_torque`), and sits on a prismatic joint that a
motor locks until ``thread_rad`` of rotation has undone the thread.

Torque reaches the cap only through the pads' friction: during :meth:`BottleWorld.step`
joint 7 (whose axis is the bottle's axis in the grasp pose) is torque-controlled, the
fingers press with the commanded grip, and joints 1–6 hold their pose. Too little grip
slips. Units: s, m, rad, N, N·m; angles and torques about the bottle axis are positive in the
opening sense (counter-clockwise seen from above).

Examples
--------
>>> with BottleWorld(WorldConfig("b1")) as world:           # doctest: +SKIP
...     world.reach()
...     reading = world.step(wrist_torque_nm=0.8, grip_n=18.0)
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType

import numpy as np
import pybullet as p

from services.sim.bottle.body import TABLE_Z_M
from services.sim.bottle.catalogue import BOTTLES
from services.sim.bottle.models import BottleGeometry
from services.sim.bottle.scene import build_scene, solve_flange_down
from services.sim.bottle.thread import CapThread
from services.sim.hand import OPEN_FLEX_RAD
from services.sim.hand_control import Hand
from services.sim.motion import min_jerk

__all__ = [
    "ARM_BASE_M",
    "BOTTLE_XY_M",
    "BottleWorld",
    "Reading",
    "WorldConfig",
]

ARM_BASE_M = (-0.50, 0.0, TABLE_Z_M)  # on a pedestal level with the table top
BOTTLE_XY_M = (0.0, 0.0)
# Flange to pad centres with straight fingers (see the hand URDF): 0.06 + 0.065 + 0.040 m.
_PAD_DEPTH_M = 0.165
# The pads, the finger springs and the thread's stick motor form a stiff, redundant contact
# problem: at pybullet's default 50 iterations the solver stops short and pads creep (one
# pad ends up carrying the turn and the cap is pushed sideways). 100 converge; the solver
# exits early once converged, so a margin costs little.
_SOLVER_ITERATIONS = 200
_ARM_JOINTS = 7
_WRIST = 6  # joint 7 of the iiwa, index 6
_ARM_HOLD_NM = 300.0  # the iiwa's effort limit; position motors of joints 1–6 use it
_WRIST_HOLD_NM = 50.0
_WRIST_WIND_RAD = 2.6  # grasp with the wrist wound back, leaving ~5.6 rad to turn open
_WRIST_SPEED_RAD_S = 3.0  # while unwinding on release
_ARM_SPEED_RAD_S = 0.6  # joint-space moves (reach after a lift, the lift itself)
_REST_POSE = (0.0, 0.5, 0.0, -1.2, 0.0, 1.4, 0.0)  # elbow up, seeds the IK
_PRELOAD_N = 1.5  # total pad force when reach() ends (a light touch)
_TOUCH_N = 0.2  # a pad touches when its normal force exceeds this
_LIFT_MAX_M = 0.05  # the lift pose is solved for this height; lift() blends towards it
_SETTLE_S = 0.2  # at set-up, before the F/T sensor is tared
_FT_NOISE = (0.05, 0.05, 0.05, 0.01, 0.01, 0.01)  # σ of the F/T reading, N and N·m


@dataclass(frozen=True)
class WorldConfig:
    """Configuration of one :class:`BottleWorld`.

    Attributes
    ----------
    bottle : str
        Key of ``services.sim.bottle.catalogue.BOTTLES`` (``"b1"`` … ``"b6"``).
    loose : bool
        Start with the seal already broken (the thesis' "loosely screwed" b4): only the
        kinetic level plus what re-sticks between turns is felt.
    thread_rad : float
        Accumulated cap rotation that undoes the thread, rad.
    control_hz, physics_hz : float
        Control rate (one :meth:`BottleWorld.step`) and physics rate, Hz; the ratio must be
        an integer.
    seed : int
        Seed of the F/T sensor noise (σ 0.05 N, 0.01 N·m).
    gui : bool
        Open the pybullet GUI instead of DIRECT mode.
    friction_scale : float
        Multiplies the bottle's thread torques (break-away, kinetic, re-stick): 0 is a cap
        that is not screwed on at all, 10 one glued shut; for tests of tasks outside what a
        model learnt.
    """

    bottle: str
    loose: bool = False
    thread_rad: float = 7.0
    control_hz: float = 100.0
    physics_hz: float = 1000.0
    seed: int = 0
    gui: bool = False
    friction_scale: float = 1.0


@dataclass(frozen=True)
class Reading:
    """Sensors at the end of one control period.

    Attributes
    ----------
    t_s : float
        Simulated time, s.
    wrist_rad : float
        Cap displacement s: wrist (joint 7) rotation since the grasp began, rad, opening
        positive (assumes the pads do not slip, as the thesis does).
    torque_nm : float
        Bottle F/T torque about the bottle axis, N·m, opening positive.
    grip_n : float
        Sum of the pads' normal contact forces on the cap, N.
    fingertip_n : tuple of float
        Pad normal forces on the cap, N, fingers 1, 2, 3.
    cap_angle_rad : float
        True accumulated cap rotation, rad (ground truth; ≠ ``wrist_rad`` change on slip).
    wrench : tuple of float
        Bottle F/T, world axes at the sensor: Fx, Fy, Fz in N, Tx, Ty, Tz in N·m; the load the
        bottle puts on the sensor, tared with the hand off it, except that Fz is positive
        pushing down (the demonstration rig's convention).
    arm_rad, arm_vel_rad_s, arm_effort_nm : tuple of float
        iiwa joints 1–7: angle rad, velocity rad/s, motor torque N·m (joint 7: commanded).
    thread_undone : bool
        Whether ``thread_rad`` has been turned (the cap is free to lift).
    """

    t_s: float
    wrist_rad: float
    torque_nm: float
    grip_n: float
    fingertip_n: tuple[float, float, float]
    cap_angle_rad: float
    wrench: tuple[float, ...]
    arm_rad: tuple[float, ...]
    arm_vel_rad_s: tuple[float, ...]
    arm_effort_nm: tuple[float, ...]
    thread_undone: bool



def _substeps(config: WorldConfig) -> int:
    """Validate ``config``; return the physics steps per control period."""
    if config.bottle not in BOTTLES:
        valid = ", ".join(BOTTLES)
        raise ValueError(f"unknown bottle {config.bottle!r}; valid bottles: {valid}")
    ratio = config.physics_hz / config.control_hz if config.control_hz > 0 else 0.0
    if round(ratio) < 1 or abs(ratio - round(ratio)) > 1e-9:
        raise ValueError(
            "physics_hz / control_hz must be a positive integer, found "
            f"{config.physics_hz} / {config.control_hz}"
        )
    if config.thread_rad <= 0:
        raise ValueError(f"thread_rad must be > 0 rad, found {config.thread_rad}")
    if not config.friction_scale >= 0:
        raise ValueError(f"friction_scale must be ≥ 0, found {config.friction_scale}")
    return int(round(ratio))


class BottleWorld:
    """The robot bottle-opening scene in its own pybullet client (a context manager).

    Parameters
    ----------
    config : WorldConfig

    Notes
    -----
    The world starts, at ``time_s`` 0, with the arm in the grasp pose (placed there, not
    driven) and the fingers open; :meth:`reach` closes them on the cap, :meth:`step` turns,
    :meth:`release` lets go and unwinds the wrist, :meth:`lift` tries to take the cap off.
    The F/T sensor is tared once the scene has settled, with the hand off the cap. The
    task methods advance simulated time; the wrist is torque-controlled only inside
    :meth:`step` and position-held otherwise. One grasp can turn the wrist about 5.6 rad
    open before joint 7 reaches its limit, so release and reach again before that.
    """

    def __init__(self, config: WorldConfig) -> None:
        self.config = config
        self._substeps = _substeps(config)
        self._dt_s = 1.0 / config.physics_hz
        self._rng = np.random.default_rng(config.seed)
        self._tmp = tempfile.TemporaryDirectory(prefix="pbdlab_robot_world_")
        self._client = -1
        try:
            self._client = p.connect(p.GUI if config.gui else p.DIRECT)
            if self._client < 0:
                raise RuntimeError("pybullet could not connect (no display for gui=True?)")
            self._setup()
        except BaseException:
            self.close()
            raise

    def _setup(self) -> None:
        c = self._client
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self._dt_s, numSubSteps=1, numSolverIterations=_SOLVER_ITERATIONS,
            physicsClientId=c,
        )
        bottle = BOTTLES[self.config.bottle]
        k = self.config.friction_scale
        if k != 1.0:
            bottle = replace(bottle, breakaway_nm=k * bottle.breakaway_nm,
                             kinetic_nm=k * bottle.kinetic_nm, restick_nm=k * bottle.restick_nm)
        geometry = BottleGeometry(mouth_m=bottle.height_m)
        self._scene = build_scene(c, Path(self._tmp.name), geometry, ARM_BASE_M, BOTTLE_XY_M,
                                  TABLE_Z_M)
        self._hand = Hand(c, self._scene.robot)
        self._thread = CapThread(
            c, self._scene.bottle, self._scene.thread_joint, self._scene.lift_joint, bottle,
            self.config.thread_rad, self.config.loose,
        )
        # Pad centres at the cap's mid-height, the flange straight down over the bottle axis.
        cap_mid_m = TABLE_Z_M + geometry.mouth_m + 0.5 * geometry.cap_height_m
        grasp_m = np.array([*BOTTLE_XY_M, cap_mid_m + _PAD_DEPTH_M])
        self._q_lift = solve_flange_down(self._scene, grasp_m + (0, 0, _LIFT_MAX_M), _REST_POSE)
        q = solve_flange_down(self._scene, grasp_m, _REST_POSE)
        # Joint 7 points down, so its positive sense is clockwise seen from above (closing).
        self._wrist_sign = 1.0 if self._wrist_axis_z() > 0 else -1.0
        q[_WRIST] = -self._wrist_sign * _WRIST_WIND_RAD
        self._q_grasp = q
        for j in range(_ARM_JOINTS):
            p.resetJointState(self._scene.robot, j, q[j], physicsClientId=c)
        self._arm_target = q.copy()
        self._hand.set_open()
        self._wrist_torque_nm: float | None = None  # None: the wrist is position-held
        self._grip_n: float | None = None  # None: the fingers are driven open
        self._wrist_zero_rad = float(q[_WRIST])
        self._tare = np.zeros(6)
        self._steps = 0
        self._run(round(_SETTLE_S * self.config.control_hz))
        self._tare = self._load()
        self._steps = 0

    def _wrist_axis_z(self) -> float:
        """World z component of joint 7's axis (its link frame's z) in the current pose."""
        state = p.getLinkState(self._scene.robot, _WRIST, computeForwardKinematics=True,
                               physicsClientId=self._client)
        return float(p.getMatrixFromQuaternion(state[5])[8])

    # ------------------------------------------------------------------ the task

    def reach(self) -> Reading:
        """Move to the grasp pose and close the fingers on the cap with a light preload.

        The grasp begins here: the cap displacement s is zeroed and the thread's re-stick
        (honey, b4) is counted from the cap's present angle.
        """
        self._wrist_torque_nm = None
        self._open_fingers()
        self._move_arm(self._q_grasp)
        self._close_on_cap(_PRELOAD_N)
        self._wrist_zero_rad = self._arm_rad(_WRIST)
        self._thread.begin_turn()
        return self.reading()

    def step(self, wrist_torque_nm: float, grip_n: float) -> Reading:
        """One control period with joint 7 torque-controlled.

        Parameters
        ----------
        wrist_torque_nm : float
            Torque of joint 7 about the bottle axis, N·m, opening positive.
        grip_n : float
            Total pad force the fingers press the cap with, N (a third per finger).
        """
        self._wrist_torque_nm = float(wrist_torque_nm)
        self._grip_n = float(grip_n)
        self._run(1)
        return self.reading()

    def release(self) -> Reading:
        """Open the fingers, then turn the wrist back to its grasp start angle."""
        self._hold_wrist_here()
        self._open_fingers()
        goal = self._arm_target.copy()
        goal[_WRIST] = self._q_grasp[_WRIST]
        self._move_arm(goal, speed_rad_s=_WRIST_SPEED_RAD_S)
        return self.reading()

    def lift(self, grip_n: float = 20.0, height_m: float = 0.04) -> bool:
        """LIFTCAP: close on the cap with ``grip_n`` N and raise the hand ``height_m`` m.

        Returns whether the cap came up with the hand (over half of ``height_m``): only once
        the thread is undone, since the cap's lift joint is locked until then and the pads
        slide off it. The hand stays up; :meth:`reach` brings it back.
        """
        if not 0.0 < height_m <= _LIFT_MAX_M:
            raise ValueError(f"height_m must be in (0, {_LIFT_MAX_M}] m, found {height_m}")
        self._hold_wrist_here()
        self._close_on_cap(float(grip_n))
        # Straight up: joints 1–6 blend from the grasp pose towards the pose solved higher up.
        goal = self._q_grasp + (height_m / _LIFT_MAX_M) * (self._q_lift - self._q_grasp)
        goal[_WRIST] = self._arm_target[_WRIST]
        self._move_arm(goal)
        self._run(round(0.2 * self.config.control_hz))
        return self._thread.lift_m > 0.5 * height_m

    def reading(self) -> Reading:
        """The sensors now (what :meth:`step` returns); draws F/T noise."""
        c, robot = self._client, self._scene.robot
        states = p.getJointStates(robot, list(range(_ARM_JOINTS)), physicsClientId=c)
        effort = [float(s[3]) for s in states]
        if self._wrist_torque_nm is not None:
            # pybullet reports no motor torque for a torque-controlled joint: the command.
            effort[_WRIST] = self._wrist_sign * self._wrist_torque_nm
        pads = self._pads_n()
        wrench = self._load() - self._tare + self._rng.normal(0.0, _FT_NOISE)
        return Reading(
            t_s=self.time_s,
            wrist_rad=self._wrist_sign * (float(states[_WRIST][0]) - self._wrist_zero_rad),
            torque_nm=float(wrench[5]),
            grip_n=float(sum(pads)),
            fingertip_n=pads,
            cap_angle_rad=self._thread.angle_rad,
            wrench=tuple(float(w) for w in wrench),
            arm_rad=tuple(float(s[0]) for s in states),
            arm_vel_rad_s=tuple(float(s[1]) for s in states),
            arm_effort_nm=tuple(effort),
            thread_undone=self._thread.undone,
        )

    # ------------------------------------------------------------------ state

    @property
    def time_s(self) -> float:
        """Simulated time since the world was ready, s."""
        return self._steps * self._dt_s

    @property
    def cap_angle_rad(self) -> float:
        """True accumulated cap rotation, rad, opening positive."""
        return self._thread.angle_rad

    @property
    def cap_lift_m(self) -> float:
        """Height of the cap above its seat, m (0 until it is lifted)."""
        return self._thread.lift_m

    @property
    def thread_undone(self) -> bool:
        """Whether the cap has turned ``thread_rad`` and is free to lift."""
        return self._thread.undone

    @property
    def friction_nm(self) -> float:
        """Thread friction level now (the cap joint's Coulomb limit), N·m."""
        return self._thread.level_nm()

    @property
    def thread_offset_rad(self) -> float:
        """Friction-model angle at cap angle 0, rad: 0, or past the seal's decay if loose."""
        return self._thread.offset_rad

    @property
    def turn_start_rad(self) -> float:
        """Friction-model angle at which the current grasp began, rad (0: first turn)."""
        return self._thread.turn_start_rad

    @property
    def client(self) -> int:
        """This world's pybullet physics client id (-1 once closed)."""
        return self._client

    # ------------------------------------------------------------------ lifecycle

    def close(self) -> None:
        """Disconnect the pybullet client and delete the generated URDFs (idempotent)."""
        if self._client >= 0:
            p.disconnect(physicsClientId=self._client)
            self._client = -1
        self._tmp.cleanup()

    def __enter__(self) -> BottleWorld:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # ------------------------------------------------------------------ internals

    def _arm_rad(self, joint: int) -> float:
        return float(p.getJointState(self._scene.robot, joint, physicsClientId=self._client)[0])

    def _pads_n(self) -> tuple[float, float, float]:
        return self._hand.pad_forces_n(self._scene.bottle, self._scene.cap_link)

    def _load(self) -> np.ndarray:
        """Untared sensor reading (6,) in the Reading's convention, N and N·m.

        pybullet gives the plate's action on the bottle, which is minus the load the bottle
        puts on the sensor; its z force is therefore already positive pushing down.
        """
        action = p.getJointState(self._scene.bottle, self._scene.ft_joint,
                                 physicsClientId=self._client)[2]
        return np.asarray(action) * (-1.0, -1.0, 1.0, -1.0, -1.0, -1.0)

    def _hold_wrist_here(self) -> None:
        self._wrist_torque_nm = None
        self._arm_target[_WRIST] = self._arm_rad(_WRIST)

    def _open_fingers(self) -> None:
        """Drive the fingers open; return once they are (≤ 1 s)."""
        self._grip_n = None
        for _ in range(round(1.0 * self.config.control_hz)):
            self._run(1)
            if np.all(np.abs(self._hand.flex_rad() - OPEN_FLEX_RAD) < 0.03):
                break

    def _close_on_cap(self, grip_n: float) -> None:
        """Close until every pad touches the cap (≤ 1.5 s), then settle at ``grip_n`` N."""
        self._grip_n = _PRELOAD_N
        for _ in range(round(1.5 * self.config.control_hz)):
            self._run(1)
            if min(self._pads_n()) > _TOUCH_N:
                break
        self._grip_n = grip_n
        self._run(round(0.05 * self.config.control_hz))

    def _move_arm(self, goal: np.ndarray, speed_rad_s: float = _ARM_SPEED_RAD_S) -> None:
        """Min-jerk joint-space move of the position-held joints to ``goal`` (7,), rad."""
        start = self._arm_target.copy()
        span_rad = float(np.max(np.abs(goal - start)))
        n = max(int(np.ceil(span_rad / speed_rad_s * self.config.control_hz)), 1)
        for k in range(1, n + 1):
            self._arm_target = start + (goal - start) * min_jerk(k / n)
            self._run(1)
        self._run(round(0.1 * self.config.control_hz))

    def _run(self, periods: int) -> None:
        """Advance ``periods`` control periods under the current commands."""
        c, robot = self._client, self._scene.robot
        for _ in range(periods):
            if self._grip_n is None:
                self._hand.command_open()
            else:
                self._hand.command_grip(self._grip_n, BOTTLE_XY_M)
            torque = self._wrist_torque_nm
            held = list(range(_ARM_JOINTS if torque is None else _WRIST))
            p.setJointMotorControlArray(
                robot, held, p.POSITION_CONTROL, targetPositions=self._arm_target[held].tolist(),
                forces=[_ARM_HOLD_NM] * _WRIST + [_WRIST_HOLD_NM] * (len(held) - _WRIST),
                physicsClientId=c,
            )
            if torque is not None:
                # A torque-controlled joint must first lose its velocity motor.
                p.setJointMotorControl2(robot, _WRIST, p.VELOCITY_CONTROL, force=0.0,
                                        physicsClientId=c)
            for _ in range(self._substeps):
                if torque is not None:
                    # pybullet clears applied joint torques after every step.
                    p.setJointMotorControl2(robot, _WRIST, p.TORQUE_CONTROL,
                                            force=self._wrist_sign * torque, physicsClientId=c)
                self._thread.update()
                self._hand.apply_springs()
                p.stepSimulation(physicsClientId=c)
                self._steps += 1
