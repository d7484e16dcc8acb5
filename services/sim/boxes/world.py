"""A pybullet world where the two-arm robot executes box-grasping motions (thesis §5.2.5, §5.3).

:class:`BoxWorld` runs a motion of arm angles (T, 8), rad, ordered as
``learning.arm_angles.ANGLE_NAMES``, against one box on a cylindrical stand and judges the
grasp (:class:`BoxRun`): it succeeds when the box is lifted and held without slipping. The
robot's kinematics are :mod:`learning.arm_kinematics`; the search for the box a motion lifts
is :mod:`services.app.box_effects`.

World frame: m, origin on the ground (a floor plane) under the torso, x forward, y left, z up;
the body frame B of ``arm_angles`` is the world frame moved up by ``SHOULDER_HEIGHT_M``. The box
stands in front of the robot, its length along y (between the palms), its depth along x.
Palm pads, the squeeze controller and what the defaults were tuned to: ``docs/simulator.md``,
section "boxes/world.py".

Examples
--------
>>> with BoxWorld(BoxWorldConfig(box_size_m=(0.30, 0.15, 0.12))) as world:  # doctest: +SKIP
...     run = world.execute(angles, rate_hz=30.0)
...     run.success, run.lifted_m
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import numpy as np
import pybullet as p

from learning.arm_angles import ANGLE_NAMES
from learning.arm_kinematics import (
    FOREARM_M,
    PALM_FACE_M,
    SHOULDER_HEIGHT_M,
    UPPER_ARM_M,
    ArmKinematicsError,
    check_angles,
    joint_limits_rad,
)
from learning.errors import PbdlabError

__all__ = [
    "DEFAULT_BOX_HEIGHT_M",
    "DEFAULT_BOX_X_M",
    "BoxRun",
    "BoxWorld",
    "BoxWorldConfig",
    "BoxWorldError",
    "robot_urdf_path",
]

# The demonstrator's box scaled to the robot's arms, and lowered into the reach of its fixed
# torso (docs/simulator.md, "boxes/world.py").
_HUMAN_BOX_FORWARD_M = 0.40
_ARM_SCALE = (UPPER_ARM_M + FOREARM_M) / (0.29 + 0.26)
DEFAULT_BOX_X_M = round(_ARM_SCALE * _HUMAN_BOX_FORWARD_M, 3)  # 0.40 m
DEFAULT_BOX_HEIGHT_M = round(SHOULDER_HEIGHT_M - 0.30, 3)  # 1.05 m

_URDF = Path(__file__).resolve().parents[1] / "urdf" / "two_arm_robot.urdf"
_MIRROR = np.array([1.0, -1.0, 1.0])
_CONTACT_M = 0.001  # a manifold point closer than this is a contact
_FACE_NORMAL = 0.7  # a robot–box contact whose box-frame normal has a component above this
# along ±y is on a side face (where the palms squeeze), along +z on the top, along −z beneath
_CRUSH_WINDOW_S = 0.1  # palm forces are averaged over this before the crush test
_START_SETTLE_S = 0.1  # the box settles on its stand before the motion starts


class BoxWorldError(PbdlabError, ValueError):
    """A motion or box world that cannot be run: bad shapes, values or configuration."""


def robot_urdf_path() -> Path:
    """Path of the two-arm robot's URDF."""
    return _URDF


@dataclass(frozen=True)
class BoxWorldConfig:
    """One box scene and the robot's control settings.

    Attributes
    ----------
    box_size_m : (float, float, float)
        Box length (along y, between the palms), depth (along x) and height, m.
    box_centre_height_m : float
        Height of the box centre above the ground, m; the stand's top is at
        ``box_centre_height_m - box_size_m[2] / 2``.
    box_x_m : float
        Box centre in front of the mid-shoulder point, m (the default is the demonstrator's
        box scaled to the robot's arms, see ``DEFAULT_BOX_X_M``).
    box_mass_kg, box_friction : float
        Box mass, kg, and lateral friction (Bullet multiplies it with the pad's 1.2).
    stand_radius_m, stand_friction : float
        Radius of the cylindrical stand, m, and its friction.
    time_step_s : float
        Physics time step, s (240 Hz).
    solver_iterations : int
        Constraint solver iterations per step (50: the grasps' outcomes and lifted ranges
        are those of 100 iterations, at two thirds of the cost).
    joint_max_force_nm : (float, float, float, float)
        Motor force limit of (yaw, pitch, roll, elbow), both arms, N·m.
    joint_stiffness_nm_per_rad, joint_min_force_nm : (float, float, float, float)
        Each step a motor may push ``min(max, min_force + stiffness·|error|)``, N·m.
    crush_force_n : float
        A palm's squeeze, averaged over 0.1 s, above which the box counts as crushed, N.
    pad_stiffness_nm_per_rad, pad_damping_nms_per_rad : float
        Spring and damper of each palm pad's two passive gimbal joints, N·m/rad and
        N·m·s/rad: soft enough that a 10 N squeeze turns a pad flat onto a face (its centre
        of pressure within a few mm of the face centre), stiff enough to hold an unloaded pad
        at its rest normal.
    eject_speed_m_s : float
        A box moving faster than this, m/s, other than downwards (a fall), counts as
        ejected: no motion of these arms throws a box that fast (the demonstrator's palms
        move at 1.9 m/s at most), a solver blow-up does.
    min_squeeze_n : float
        A held box is squeezed by each palm with at least this on average over the hold, N
        (not carried on the pads' edges from below).
    settle_s, hold_s : float
        After the motion the last frame is held ``settle_s`` s and then ``hold_s`` s, over
        which slip and fall are judged.
    lift_min_m, slip_tol_m : float
        A held box is at least ``lift_min_m`` above its start and moves less than
        ``slip_tol_m`` relative to the palms' midpoint during the hold, m.
    max_motion_s : float
        Longest motion accepted, s.
    """

    box_size_m: tuple[float, float, float] = (0.30, 0.15, 0.12)
    box_centre_height_m: float = DEFAULT_BOX_HEIGHT_M
    box_x_m: float = DEFAULT_BOX_X_M
    box_mass_kg: float = 0.6
    box_friction: float = 1.0
    stand_radius_m: float = 0.06
    stand_friction: float = 0.6
    time_step_s: float = 1.0 / 240.0
    solver_iterations: int = 50
    joint_max_force_nm: tuple[float, float, float, float] = (30.0, 40.0, 20.0, 25.0)
    joint_stiffness_nm_per_rad: tuple[float, float, float, float] = (250.0, 1500.0, 250.0, 400.0)
    joint_min_force_nm: tuple[float, float, float, float] = (0.5, 8.0, 0.5, 3.0)
    crush_force_n: float = 40.0
    eject_speed_m_s: float = 4.0
    pad_stiffness_nm_per_rad: float = 0.5
    pad_damping_nms_per_rad: float = 0.01
    min_squeeze_n: float = 1.0
    settle_s: float = 0.25
    hold_s: float = 1.0
    lift_min_m: float = 0.05
    slip_tol_m: float = 0.01
    max_motion_s: float = 60.0

    def __post_init__(self) -> None:
        size = np.asarray(self.box_size_m, dtype=float)
        if size.shape != (3,) or not np.all(np.isfinite(size)) or np.any(size <= 0):
            raise BoxWorldError(f"expected box_size_m of 3 positive lengths, m, found "
                                f"{self.box_size_m!r}")
        bottom = self.box_centre_height_m - 0.5 * size[2]
        if not np.isfinite(bottom) or bottom <= 0.0:
            raise BoxWorldError(f"expected the box's bottom above the ground, found "
                                f"box_centre_height_m {self.box_centre_height_m} m for a "
                                f"{size[2]} m high box")
        positive = {"box_mass_kg": self.box_mass_kg, "stand_radius_m": self.stand_radius_m,
                    "time_step_s": self.time_step_s, "crush_force_n": self.crush_force_n,
                    "eject_speed_m_s": self.eject_speed_m_s,
                    "min_squeeze_n": self.min_squeeze_n,
                    "hold_s": self.hold_s, "lift_min_m": self.lift_min_m,
                    "slip_tol_m": self.slip_tol_m, "max_motion_s": self.max_motion_s}
        for name, value in positive.items():
            if not (np.isfinite(value) and value > 0):
                raise BoxWorldError(f"expected {name} > 0, found {value}")
        for name, value in {"box_x_m": self.box_x_m, "box_friction": self.box_friction,
                            "stand_friction": self.stand_friction,
                            "pad_stiffness_nm_per_rad": self.pad_stiffness_nm_per_rad,
                            "pad_damping_nms_per_rad": self.pad_damping_nms_per_rad,
                            "settle_s": self.settle_s}.items():
            if not np.isfinite(value) or (name != "box_x_m" and value < 0):
                raise BoxWorldError(f"expected {name} finite" + ("" if name == "box_x_m"
                                    else " and ≥ 0") + f", found {value}")
        for name, gains in {"joint_max_force_nm": self.joint_max_force_nm,
                            "joint_stiffness_nm_per_rad": self.joint_stiffness_nm_per_rad,
                            "joint_min_force_nm": self.joint_min_force_nm}.items():
            g = np.asarray(gains, dtype=float)
            if g.shape != (4,) or not np.all(np.isfinite(g)) or np.any(g < 0):
                raise BoxWorldError(f"expected {name} of 4 values ≥ 0 (yaw, pitch, roll, "
                                    f"elbow), found {gains!r}")
        if self.solver_iterations < 1:
            raise BoxWorldError(f"expected solver_iterations ≥ 1, found "
                                f"{self.solver_iterations}")

    @property
    def stand_top_m(self) -> float:
        """Height of the stand's top face (the box's bottom at rest), m."""
        return self.box_centre_height_m - 0.5 * self.box_size_m[2]


@dataclass(frozen=True)
class BoxRun:
    """Outcome of one motion executed against one box (world frame, m, s, N).

    Attributes
    ----------
    success : bool
        ``held`` and the arms never touched the stand.
    held : bool
        The box ended at least ``lift_min_m`` above its start, and over the final hold it
        moved less than ``slip_tol_m`` relative to the palms' midpoint, stayed off the stand,
        was squeezed by both palms and was not crushed.
    failure : str or None
        Why it failed, the first of: ``"start_collision"`` (the first frame overlaps the box
        or stand; nothing is simulated), ``"ejected"`` (the box moved faster than
        ``eject_speed_m_s`` other than by falling, or went under the floor: a physics
        failure, not a grasp), ``"hit_stand"``, ``"crushed"``, ``"dropped"`` (the box ended
        below the stand's top: knocked or let fall off it), ``"not_lifted"``, ``"on_stand"``,
        ``"not_squeezed"`` (lifted on the pads' edges, say), ``"slipped"``; None on success.
    lifted_m : float
        Rise of the box centre, end against start, m.
    slip_m : float
        Largest change of the box centre relative to the palms' midpoint during the hold, m.
    min_palm_gap_m : float
        Closest distance between the two palm pads over the run, m.
    max_penetration_m : float
        Deepest robot–box overlap over the run, m.
    max_palm_force_n : float
        Largest squeeze of either palm on the box's side faces, averaged over 0.1 s, N.
    hit_stand, hit_box_top, hit_box_bottom : bool
        Whether any robot link touched the stand, the box's top face or its bottom face.
    tilt_rad : float
        Angle between the box's z axis and the vertical at the end, rad.
    clipped_rad : float
        How far the motion went beyond the joint limits at most (it is executed clipped), rad.
    max_speed_m_s : float
        Fastest the box moved over the run, but for the downward part of its velocity, m/s.
    time_s : ndarray (n,)
        Simulated time of each physics step, s, from the motion's start.
    box_m : ndarray (n, 3)
        Box centre at each step, m.
    palm_m : ndarray (n, 2, 3)
        Inner palm face centres (left, right) at each step, m.
    palm_force_n : ndarray (n, 2)
        Squeeze of (left, right) palm on the box's side faces, averaged over 0.1 s, N.
    """

    success: bool
    held: bool
    failure: str | None
    lifted_m: float
    slip_m: float
    min_palm_gap_m: float
    max_penetration_m: float
    max_palm_force_n: float
    hit_stand: bool
    hit_box_top: bool
    hit_box_bottom: bool
    tilt_rad: float
    clipped_rad: float
    max_speed_m_s: float
    time_s: np.ndarray = field(repr=False)
    box_m: np.ndarray = field(repr=False)
    palm_m: np.ndarray = field(repr=False)
    palm_force_n: np.ndarray = field(repr=False)


# ------------------------------------------------------------------ the world


def _resample(q: np.ndarray, rate_hz: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Joint targets (n, 8), rad, and velocities (n, 8), rad/s, at the physics rate: the
    frames joined by straight lines (a one-frame motion is one target at rest)."""
    if len(q) == 1:
        return q.copy(), np.zeros_like(q)
    t_frames = np.arange(len(q)) / rate_hz
    t = np.arange(0.0, t_frames[-1] + 0.5 * dt_s, dt_s)
    seg = np.clip(np.searchsorted(t_frames, t, side="right") - 1, 0, len(q) - 2)
    w = np.clip((t - t_frames[seg]) * rate_hz, 0.0, 1.0)[:, None]
    return (1.0 - w) * q[seg] + w * q[seg + 1], (q[seg + 1] - q[seg]) * rate_hz


@dataclass
class _Record:
    """What :meth:`BoxWorld._simulate` logs at each of n + 1 physics steps."""

    n: int
    box: np.ndarray = field(init=False)
    speed: np.ndarray = field(init=False)  # m/s, but for the downward component
    palm: np.ndarray = field(init=False)
    squeeze: np.ndarray = field(init=False)
    gap: np.ndarray = field(init=False)
    penetration: np.ndarray = field(init=False)
    flags: dict[str, bool] = field(default_factory=lambda: dict.fromkeys(
        ("stand", "top", "bottom", "on_stand"), False))
    orientation: tuple[float, ...] = (0.0, 0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        self.box = np.empty((self.n + 1, 3))
        self.speed = np.empty(self.n + 1)
        self.palm = np.empty((self.n + 1, 2, 3))
        self.squeeze = np.zeros((self.n + 1, 2))
        self.gap = np.empty(self.n + 1)
        self.penetration = np.zeros(self.n + 1)


class BoxWorld:
    """The robot, a stand and a box in a private pybullet DIRECT client; a context manager.

    Each :meth:`execute` rebuilds the scene, so a run does not depend on the runs before it.

    Parameters
    ----------
    config : BoxWorldConfig, optional
    """

    def __init__(self, config: BoxWorldConfig | None = None) -> None:
        self.config = config or BoxWorldConfig()
        self.client = p.connect(p.DIRECT)
        if self.client < 0:
            raise BoxWorldError(f"expected a pybullet DIRECT client, found id {self.client}")
        self.robot = self.box = self.stand = self.floor = -1
        self._joints: list[int] = []
        self._gimbals: list[int] = []
        self._palms: tuple[int, int] = (-1, -1)
        self._pads: tuple[int, int] = (-1, -1)

    def close(self) -> None:
        if self.client >= 0:
            p.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> BoxWorld:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- scene ---------------------------------------------------------------------------
    def _build(self) -> None:
        cfg, c = self.config, self.client
        p.resetSimulation(physicsClientId=c)
        p.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
        # Sorted pairs: a run's outcome depends on its own inputs only.
        p.setPhysicsEngineParameter(fixedTimeStep=cfg.time_step_s, numSubSteps=0,
                                    numSolverIterations=cfg.solver_iterations,
                                    deterministicOverlappingPairs=1, physicsClientId=c)
        self.robot = p.loadURDF(str(_URDF), useFixedBase=True,
                                flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        names = {p.getJointInfo(self.robot, j, physicsClientId=c)[1].decode(): j
                 for j in range(p.getNumJoints(self.robot, physicsClientId=c))}
        self._joints = [names[n] for n in ANGLE_NAMES]
        # A link's index is its parent joint's: the palm frames (the wrists), the pads on
        # their gimbals and the gimbals' passive joints.
        self._palms = (names["l_wrist"], names["r_wrist"])
        self._pads = (names["l_pad_tilt_x"], names["r_pad_tilt_x"])
        self._gimbals = [names[f"{s}_pad_tilt_{a}"] for s in "lr" for a in "zx"]
        p.setJointMotorControlArray(self.robot, self._gimbals, p.VELOCITY_CONTROL,
                                    forces=[0.0] * len(self._gimbals), physicsClientId=c)
        floor = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=c)
        self.floor = p.createMultiBody(0.0, floor, -1, [0.0, 0.0, 0.0], physicsClientId=c)
        top = cfg.stand_top_m
        col = p.createCollisionShape(p.GEOM_CYLINDER, radius=cfg.stand_radius_m, height=top,
                                     physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_CYLINDER, radius=cfg.stand_radius_m, length=top,
                                  rgbaColor=(0.5, 0.5, 0.5, 1), physicsClientId=c)
        self.stand = p.createMultiBody(0.0, col, vis, [cfg.box_x_m, 0.0, 0.5 * top],
                                       physicsClientId=c)
        p.changeDynamics(self.stand, -1, lateralFriction=cfg.stand_friction, physicsClientId=c)
        # Box frame: x depth, y length (between the palms), z height.
        half = [0.5 * cfg.box_size_m[1], 0.5 * cfg.box_size_m[0], 0.5 * cfg.box_size_m[2]]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        vis = p.createVisualShape(p.GEOM_BOX, halfExtents=half, rgbaColor=(0.8, 0.6, 0.35, 1),
                                  physicsClientId=c)
        self.box = p.createMultiBody(cfg.box_mass_kg, col, vis,
                                     [cfg.box_x_m, 0.0, cfg.box_centre_height_m],
                                     physicsClientId=c)
        p.changeDynamics(self.box, -1, lateralFriction=cfg.box_friction, physicsClientId=c)

    def _place(self, q: np.ndarray) -> None:
        for j, v in zip(self._joints + self._gimbals, [*q, *([0.0] * len(self._gimbals))],
                        strict=True):
            p.resetJointState(self.robot, j, float(v), 0.0, physicsClientId=self.client)

    def _overlaps(self, body: int) -> bool:
        pts = p.getClosestPoints(self.robot, body, 0.0, physicsClientId=self.client)
        return any(pt[8] < -_CONTACT_M for pt in pts)

    # -- running -------------------------------------------------------------------------
    def execute(self, angles: np.ndarray, rate_hz: float) -> BoxRun:
        """Run a motion against the box and judge the grasp.

        Parameters
        ----------
        angles : ndarray (T, 8)
            Joint angles, rad, ordered as ``ANGLE_NAMES``, one frame every 1 / ``rate_hz`` s.
            Frames are joined by straight lines at the physics rate and clipped to the joint
            limits; the robot starts in the first frame (placed, not driven) with the box at
            rest on its stand, and holds the last frame ``settle_s + hold_s`` s at the end.
        rate_hz : float
            Frame rate of ``angles``, Hz.

        Returns
        -------
        BoxRun

        Raises
        ------
        BoxWorldError
            For non-finite or mis-shaped angles, a non-positive rate or a motion longer than
            ``max_motion_s``. Boxes out of reach, or motions that never close on the box, are
            failed runs, not errors.
        """
        cfg = self.config
        try:
            q = check_angles(angles)
        except ArmKinematicsError as exc:
            raise BoxWorldError(str(exc)) from None
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise BoxWorldError(f"expected rate_hz > 0, found {rate_hz}")
        if (len(q) - 1) / rate_hz > cfg.max_motion_s:
            raise BoxWorldError(f"expected a motion of at most {cfg.max_motion_s} s, found "
                                f"{(len(q) - 1) / rate_hz:.1f} s")
        lo, hi = joint_limits_rad()
        clipped = float(max(0.0, np.max(lo - q), np.max(q - hi)))
        targets, velocities = _resample(np.clip(q, lo, hi), rate_hz, cfg.time_step_s)
        self._build()
        self._place(targets[0])
        if self._overlaps(self.box) or self._overlaps(self.stand):
            return _failed_start(clipped)
        for _ in range(round(_START_SETTLE_S / cfg.time_step_s)):
            self._drive(targets[0], np.zeros(8))
            p.stepSimulation(physicsClientId=self.client)
        n_hold = round(cfg.hold_s / cfg.time_step_s)
        rec = _Record(len(targets) + round(cfg.settle_s / cfg.time_step_s) + n_hold)
        self._simulate(targets, velocities, rec, n_hold)
        return _judge(cfg, rec, n_hold, clipped)

    def _drive(self, target: np.ndarray, velocity: np.ndarray) -> None:
        """One step's motor commands: position control whose force bound grows with the
        following error (docs/simulator.md, "boxes/world.py"), capped at the joint's maximum;
        and the pad gimbals' spring and damper torques (they have no motors)."""
        cfg, c = self.config, self.client
        q = np.array([s[0] for s in p.getJointStates(self.robot, self._joints,
                                                      physicsClientId=c)])
        bound = (np.tile(cfg.joint_min_force_nm, 2)
                 + np.tile(cfg.joint_stiffness_nm_per_rad, 2) * np.abs(target - q))
        force = np.minimum(np.tile(cfg.joint_max_force_nm, 2), bound)
        p.setJointMotorControlArray(self.robot, self._joints, p.POSITION_CONTROL,
                                    targetPositions=target.tolist(),
                                    targetVelocities=velocity.tolist(),
                                    forces=force.tolist(), physicsClientId=c)
        g = p.getJointStates(self.robot, self._gimbals, physicsClientId=c)
        spring = [-cfg.pad_stiffness_nm_per_rad * s[0] - cfg.pad_damping_nms_per_rad * s[1]
                  for s in g]
        p.setJointMotorControlArray(self.robot, self._gimbals, p.TORQUE_CONTROL,
                                    forces=spring, physicsClientId=c)

    def _simulate(self, targets: np.ndarray, velocities: np.ndarray, rec: _Record,
                  n_hold: int) -> None:
        c = self.client
        self._log(rec, 0, hold=False)
        still = np.zeros(8)
        for k in range(1, rec.n + 1):
            moving = k <= len(targets)
            i = k - 1 if moving else len(targets) - 1
            self._drive(targets[i], velocities[i] if moving else still)
            p.stepSimulation(physicsClientId=c)
            self._log(rec, k, hold=k > rec.n - n_hold)

    def _log(self, rec: _Record, k: int, *, hold: bool) -> None:
        c, robot, box = self.client, self.robot, self.box
        pos, orn = p.getBasePositionAndOrientation(box, physicsClientId=c)
        rec.box[k], rec.orientation = pos, orn
        v = p.getBaseVelocity(box, physicsClientId=c)[0]
        rec.speed[k] = np.sqrt(v[0] ** 2 + v[1] ** 2 + max(v[2], 0.0) ** 2)
        states = p.getLinkStates(robot, list(self._palms), computeForwardKinematics=True,
                                 physicsClientId=c)
        for i, s in enumerate(states):
            r = np.array(p.getMatrixFromQuaternion(s[5])).reshape(3, 3)
            rec.palm[k, i] = np.asarray(s[4]) + r @ (np.array(PALM_FACE_M) * _MIRROR ** i)
        pads = p.getClosestPoints(robot, robot, 1.0, self._pads[0], self._pads[1],
                                  physicsClientId=c)
        rec.gap[k] = min((pt[8] for pt in pads), default=np.inf)
        r_box = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
        for pt in p.getContactPoints(robot, box, physicsClientId=c):
            if pt[8] > _CONTACT_M:
                continue
            rec.penetration[k] = max(rec.penetration[k], -pt[8])
            n_box = r_box.T @ np.asarray(pt[7])  # the box face's outward normal, box frame
            if abs(n_box[1]) > _FACE_NORMAL and pt[3] in self._pads:
                rec.squeeze[k, self._pads.index(pt[3])] += pt[9]
            rec.flags["top"] |= bool(n_box[2] > _FACE_NORMAL)
            rec.flags["bottom"] |= bool(n_box[2] < -_FACE_NORMAL)
        rec.flags["stand"] |= any(pt[8] < _CONTACT_M for pt in p.getContactPoints(
            robot, self.stand, physicsClientId=c))
        if hold:
            rec.flags["on_stand"] |= any(pt[8] < _CONTACT_M for pt in p.getContactPoints(
                box, self.stand, physicsClientId=c))


def _failed_start(clipped: float) -> BoxRun:
    return BoxRun(False, False, "start_collision", 0.0, 0.0, float("nan"), 0.0, 0.0, False,
                  False, False, 0.0, clipped, 0.0, np.zeros(0), np.zeros((0, 3)),
                  np.zeros((0, 2, 3)), np.zeros((0, 2)))


def _judge(cfg: BoxWorldConfig, rec: _Record, n_hold: int, clipped: float) -> BoxRun:
    width = max(1, round(_CRUSH_WINDOW_S / cfg.time_step_s))
    kernel = np.ones(width) / width
    squeeze = np.stack([np.convolve(rec.squeeze[:, i], kernel, mode="same") for i in (0, 1)],
                       axis=1)
    rel = rec.box - rec.palm.mean(axis=1)
    hold = rel[-n_hold - 1:]
    slip = float(np.max(np.linalg.norm(hold - hold[0], axis=1)))
    lifted = float(rec.box[-1, 2] - rec.box[0, 2])
    held_squeeze = float(rec.squeeze[-n_hold - 1:].mean(axis=0).min())
    causes = {"ejected": bool(rec.speed.max() > cfg.eject_speed_m_s
                              or rec.box[:, 2].min() < 0.0),
              "hit_stand": rec.flags["stand"],
              "crushed": bool(squeeze.max() > cfg.crush_force_n),
              "dropped": bool(rec.box[-1, 2] < cfg.stand_top_m),
              "not_lifted": lifted < cfg.lift_min_m,
              "on_stand": rec.flags["on_stand"],
              "not_squeezed": held_squeeze < cfg.min_squeeze_n,
              "slipped": slip >= cfg.slip_tol_m}
    failure = next((cause for cause, happened in causes.items() if happened), None)
    held = not any(happened for cause, happened in causes.items() if cause != "hit_stand")
    z_axis = np.array(p.getMatrixFromQuaternion(rec.orientation)).reshape(3, 3)[:, 2]
    return BoxRun(
        success=failure is None, held=held, failure=failure, lifted_m=lifted, slip_m=slip,
        min_palm_gap_m=float(rec.gap.min()), max_penetration_m=float(rec.penetration.max()),
        max_palm_force_n=float(squeeze.max()), hit_stand=rec.flags["stand"],
        hit_box_top=rec.flags["top"], hit_box_bottom=rec.flags["bottom"],
        tilt_rad=float(np.arccos(np.clip(z_axis[2], -1.0, 1.0))), clipped_rad=clipped,
        max_speed_m_s=float(rec.speed.max()), time_s=np.arange(rec.n + 1) * cfg.time_step_s,
        box_m=rec.box, palm_m=rec.palm, palm_force_n=squeeze)
