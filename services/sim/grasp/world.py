"""A pybullet world for testing grasps of the three-finger hand on one object (thesis §3.2.1).

The object sits at the world origin with identity orientation, so the world frame *is* the
object frame: hand poses, contact points and normals are all in the object frame, m. The hand
floats free, held by a fixed constraint; :meth:`GraspWorld.try_grasp` places it and closes the
fingers against the static object, :meth:`GraspWorld.lift_test` lifts a grasped object. The
objects are :mod:`services.sim.grasp.shapes` (``ObjectSpec`` and ``compound_spec`` are
importable from here too, as this world's inputs). Why the hand is held by a constraint and
how the shapes are built: ``docs/simulator.md``, section "grasp/world.py and grasp/shapes.py".
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
import pybullet as p
import pybullet_data

from services.sim.grasp.shapes import (
    MESHES,
    ObjectSpec,
    Part,
    compound_com,
    compound_spec,
    read_obj_vertices,
    superquadric_surface,
    write_obj,
)
from services.sim.hand import DISTAL_RATIO, FINGERS, hand_urdf_path

__all__ = [
    "MESHES",
    "GraspResult",
    "GraspWorld",
    "GraspWorldConfig",
    "ObjectSpec",
    "Part",
    "compound_spec",
    "superquadric_surface",
]

@dataclass(frozen=True)
class GraspWorldConfig:
    """Simulation and hand-control settings (s, rad, N·m, m)."""

    time_step_s: float = 1.0 / 240.0
    # The open hand: fingers splayed to the flexion's lower limit (URDF), so an open hand
    # around an object's side leaves its fingertips 9.7 cm from the palm axis, not 5.6 cm.
    open_flex_rad: float = -0.35
    # Closing (kinematic, as GraspIt!'s "clutch until contact"): each finger sweeps from open
    # in steps of ``close_step_rad`` until one of its links touches the object, then the
    # touching angle is bisected to ``close_resolution_rad`` (0.25 mm at the fingertip).
    close_step_rad: float = 0.04
    close_resolution_rad: float = 0.002
    close_speed_rad_s: float = 2.0  # flexion speed of the lift test's grip
    contact_tol_m: float = 0.001  # a hand–object pair closer than this is a contact
    collision_tol_m: float = 0.0005  # deeper interpenetration of the placed hand: collision
    hold_force_n: float = 2000.0  # the hand constraint's force limit
    # Flexion torque in the lift test: as while closing, so the object is held in the contact
    # state the grasp was scored in (3 N·m squeezed fingertip grasps out: 14 vs 18 of 30 held).
    grip_torque_nm: float = 1.0
    settle_s: float = 0.3
    lift_m: float = 0.10
    lift_s: float = 1.0
    hold_s: float = 1.0
    slip_tol_m: float = 0.02  # the object may move this far in the hand frame and still pass
    # Guarded approach: a placed hand that penetrates the object is backed off along its
    # approach axis (−z of the palm frame) to the first free pose, at most this far; 0 keeps
    # the thesis' rule that a planned grasp in collision fails.
    approach_m: float = 0.0
    approach_resolution_m: float = 0.001


@dataclass(frozen=True)
class GraspResult:
    """Outcome of one closing of the hand, object frame.

    ``theta_rad`` is (spread, flex1, flex2, flex3); ``contact_normals`` point into the object
    (the direction the hand pushes), unit; ``contact_links`` the hand link of each contact.
    """

    hand_position_m: np.ndarray
    hand_quat_wxyz: np.ndarray
    theta_rad: np.ndarray
    in_collision: bool
    contact_points_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_links: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    backed_off_m: float = 0.0  # how far the guarded approach stopped short of the plan, m

    @property
    def n_fingers_in_contact(self) -> int:
        """Fingers with at least one link (proximal, distal, pad) touching the object."""
        return len({int(link) // 4 for link in self.contact_links if link >= 0})


def _xyzw(q_wxyz: np.ndarray) -> list[float]:
    w, x, y, z = (float(v) for v in q_wxyz)
    return [x, y, z, w]


_POINT_SPACING_M = 0.01  # hand points: a grid this fine on every face


def _grid(lo: float, hi: float) -> np.ndarray:
    return np.linspace(lo, hi, max(2, int(np.ceil((hi - lo) / _POINT_SPACING_M)) + 1))


def _shape_points(geometry: int, dims: Any) -> np.ndarray:
    """Points on one collision shape's surface in its own frame, 1 cm apart on every face
    (see :meth:`GraspWorld.hand_points_m`)."""
    if geometry == p.GEOM_BOX:
        half = 0.5 * np.asarray(dims[:3], dtype=float)
        faces = []
        for axis in range(3):
            u, v = [a for a in range(3) if a != axis]
            gu, gv = np.meshgrid(_grid(-half[u], half[u]), _grid(-half[v], half[v]))
            for side in (-1.0, 1.0):
                f = np.zeros((gu.size, 3))
                f[:, u], f[:, v], f[:, axis] = gu.ravel(), gv.ravel(), side * half[axis]
                faces.append(f)
        return np.vstack(faces)
    if geometry == p.GEOM_CYLINDER:
        return _cylinder_points(float(dims[1]), float(dims[0]))
    radius = float(dims[0])
    return radius * np.vstack([np.eye(3), -np.eye(3)])


def _cylinder_points(radius: float, length: float) -> np.ndarray:
    """Points 1 cm apart on a z-axis cylinder centred at the origin: both end discs and the
    side."""
    a = np.linspace(0, 2 * np.pi, max(8, int(2 * np.pi * radius / _POINT_SPACING_M)),
                    endpoint=False)
    ring = np.c_[radius * np.cos(a), radius * np.sin(a)]
    side = np.vstack([np.c_[ring, np.full(len(a), z)]
                      for z in _grid(-0.5 * length, 0.5 * length)])
    gx, gy = np.meshgrid(_grid(-radius, radius), _grid(-radius, radius))
    disc = np.c_[gx.ravel(), gy.ravel()][np.hypot(gx.ravel(), gy.ravel()) < radius]
    ends = [np.c_[disc, np.full(len(disc), z)] for z in (-0.5 * length, 0.5 * length)]
    return np.vstack([side, *ends])


def _palm_axis(q_wxyz: np.ndarray) -> np.ndarray:
    """The approach axis (the palm frame's z, unit) of a hand at orientation ``q_wxyz``."""
    return np.array(p.getMatrixFromQuaternion(_xyzw(q_wxyz))).reshape(3, 3)[:, 2]


class GraspWorld:
    """The hand and one object in a private pybullet DIRECT client; a context manager.

    Example
    -------
    >>> with GraspWorld() as world:                       # doctest: +SKIP
    ...     world.set_object(ObjectSpec("cylinder", (0.03, 0.15)))
    ...     r = world.try_grasp(np.array([0.14, 0, 0]), q_wxyz, 0.0)
    """

    def __init__(self, config: GraspWorldConfig | None = None) -> None:
        self.config = config or GraspWorldConfig()
        self.client = p.connect(p.DIRECT)
        c = self.client
        p.setTimeStep(self.config.time_step_s, physicsClientId=c)
        # Sorted contact pairs: without it the solver order, and so a grasp's outcome, depends
        # on which grasps this world tried before (it does, in 1 of 6 trials on a cylinder).
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)
        self.hand = p.loadURDF(str(hand_urdf_path()), useFixedBase=False, physicsClientId=c)
        names = {p.getJointInfo(self.hand, j, physicsClientId=c)[1].decode(): j
                 for j in range(p.getNumJoints(self.hand, physicsClientId=c))}
        self._spread = [names["finger1_spread"], names["finger2_spread"]]
        self._flex = [names[f"finger{i}_flex"] for i in FINGERS]
        self._distal = [names[f"finger{i}_distal"] for i in FINGERS]
        self._flex_limit = p.getJointInfo(self.hand, self._flex[0], physicsClientId=c)[9]
        self._finger_links = [(names[f"finger{i}_flex"], names[f"finger{i}_distal"],
                               names[f"finger{i}_tip"]) for i in FINGERS]
        self._hold = p.createConstraint(self.hand, -1, -1, -1, p.JOINT_FIXED, [0, 0, 0],
                                        [0, 0, 0], [0, 0, 5.0], physicsClientId=c)
        self.spec: ObjectSpec | None = None
        self.object = -1
        self._shape = -1
        self.rho_m = 1.0
        self.frame_offset_m = np.zeros(3)

    # -- lifetime ---------------------------------------------------------------------------
    def close(self) -> None:
        if self.client >= 0:
            p.disconnect(self.client)
            self.client = -1

    def __enter__(self) -> GraspWorld:
        return self

    def __exit__(self, et: type[BaseException] | None, e: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- object -----------------------------------------------------------------------------
    def set_object(self, spec: ObjectSpec) -> None:
        """Replace the object by ``spec``, static at the origin (its centre there).

        Sets :attr:`rho_m`, the largest distance from the centre to the surface (m), the
        torque scale for grasp quality.
        """
        c = self.client
        if self.object >= 0:
            p.removeBody(self.object, physicsClientId=c)
        self.spec = spec
        self.frame_offset_m = np.zeros(3)
        s = spec.size_m
        if spec.kind == "cylinder":
            self._shape = p.createCollisionShape(p.GEOM_CYLINDER, radius=s[0], height=s[1],
                                                 physicsClientId=c)
            self.rho_m = float(np.hypot(s[0], 0.5 * s[1]))
        elif spec.kind == "cuboid":
            half = [0.5 * v for v in s]
            self._shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            self.rho_m = float(np.linalg.norm(half))
        elif spec.kind == "sphere":
            self._shape = p.createCollisionShape(p.GEOM_SPHERE, radius=s[0], physicsClientId=c)
            self.rho_m = float(s[0])
        elif spec.kind == "compound":
            # Generated meshes live only until pybullet has read them: a pool worker's world is
            # never closed, and nothing may be left in the temporary folder.
            with tempfile.TemporaryDirectory(prefix="pbdlab_grasp_") as tmp:
                self._shape, self.rho_m = self._compound_shape(spec.parts, Path(tmp))
        else:
            with tempfile.TemporaryDirectory(prefix="pbdlab_grasp_") as tmp:
                self._mesh_shape(spec, Path(tmp))
        self.object = self._make_body(mass_kg=0.0)

    def _mesh_shape(self, spec: ObjectSpec, tmp: Path) -> None:
        """Collision shape of a mesh or superquadric, centred on its bounding box."""
        path, scale, verts = self._mesh_file(spec, tmp)
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        centre = 0.5 * (lo + hi)
        self.frame_offset_m = centre
        self.rho_m = float(np.max(np.linalg.norm(verts - centre, axis=1)))
        self._shape = p.createCollisionShape(
            p.GEOM_MESH, fileName=str(path), meshScale=[scale] * 3,
            collisionFramePosition=(-centre).tolist(), physicsClientId=self.client)

    def _mesh_file(self, spec: ObjectSpec, tmp: Path) -> tuple[Path, float, np.ndarray]:
        """Mesh path, scale and scaled vertices (v, 3), m, for a mesh or superquadric; a
        generated mesh is written under ``tmp``."""
        if spec.kind == "mesh":
            rel, scale = MESHES[spec.mesh]
            path = Path(pybullet_data.getDataPath()) / rel
            return path, scale, scale * read_obj_vertices(path)
        a = (spec.size_m[0], spec.size_m[1], spec.size_m[2])
        verts, tris = superquadric_surface(a, spec.exponents)
        path = tmp / f"{spec.name}.obj"
        write_obj(path, verts, tris)
        if max(spec.exponents) > 2.0:
            # Concave: decompose, so it can be dynamic in the lift test (see module doc).
            out = path.with_suffix(".vhacd.obj")
            p.vhacd(str(path), str(out), os.devnull, resolution=200000, physicsClientId=self.client)
            path = out
        return path, 1.0, verts

    def _compound_shape(self, parts: tuple[Part, ...], tmp: Path) -> tuple[int, float]:
        """One collision shape array of the parts and ρ, m (from the superquadric surfaces,
        which for the flat exponents of boxes reach their corners to within a mm)."""
        kw: dict[str, list[Any]] = {k: [] for k in (
            "shapeTypes", "radii", "halfExtents", "lengths", "fileNames", "meshScales",
            "collisionFramePositions", "collisionFrameOrientations")}
        rho = 0.0
        for i, part in enumerate(parts):
            s = part.size_m
            shape, radius, half, length, fname = p.GEOM_BOX, 0.0, [0.0] * 3, 0.0, ""
            if part.kind == "cuboid":
                half = [0.5 * v for v in s]
            elif part.kind == "cylinder":
                shape, radius, length = p.GEOM_CYLINDER, s[0], s[1]
            elif part.kind == "sphere":
                shape, radius = p.GEOM_SPHERE, s[0]
            else:
                verts, tris = superquadric_surface(part.semi_axes_m, part.exponents)
                path = tmp / f"part{i}_{part.name}.obj"
                write_obj(path, verts, tris)
                shape, fname = p.GEOM_MESH, str(path)
            for key, value in (("shapeTypes", shape), ("radii", radius), ("halfExtents", half),
                               ("lengths", length), ("fileNames", fname),
                               ("meshScales", [1.0, 1.0, 1.0]),
                               ("collisionFramePositions", list(part.position_m)),
                               ("collisionFrameOrientations", _xyzw(np.array(part.quat_wxyz)))):
                kw[key].append(value)
            verts, _ = superquadric_surface(part.semi_axes_m, part.exponents, 12, 24)
            r = np.array(p.getMatrixFromQuaternion(_xyzw(np.array(part.quat_wxyz)))).reshape(3, 3)
            placed = verts @ r.T + np.asarray(part.position_m)
            rho = max(rho, float(np.max(np.linalg.norm(placed, axis=1))))
        shape_id = p.createCollisionShapeArray(physicsClientId=self.client, **kw)
        return shape_id, rho

    def _make_body(self, mass_kg: float) -> int:
        assert self.spec is not None
        c = self.client
        com = [0.0, 0.0, 0.0]
        if self.spec.kind == "compound" and mass_kg > 0:
            com = compound_com(self.spec.parts).tolist()
        body = p.createMultiBody(mass_kg, self._shape, -1, [0, 0, 0], [0, 0, 0, 1],
                                 baseInertialFramePosition=com, physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=self.spec.friction, physicsClientId=c)
        return body

    def surface_distance_m(self, directions: np.ndarray, far_m: float = 1.0) -> np.ndarray:
        """Distance (n,), m, from the centre to the outermost surface point along each unit
        direction (n, 3); NaN where a ray misses."""
        d = np.asarray(directions, dtype=float).reshape(-1, 3)
        self._park()
        hits = p.rayTestBatch((far_m * d).tolist(), np.zeros_like(d).tolist(),
                              physicsClientId=self.client)
        out = np.full(len(d), np.nan)
        for i, h in enumerate(hits):
            if h[0] == self.object:
                out[i] = far_m * (1.0 - h[2])
        return out

    def _park(self) -> None:
        """Move the hand out of the way of rays (it is placed anew by every grasp)."""
        p.resetBasePositionAndOrientation(self.hand, [0, 0, 10.0], [0, 0, 0, 1],
                                          physicsClientId=self.client)

    # -- grasping ---------------------------------------------------------------------------
    def _place(self, pos: np.ndarray, q_wxyz: np.ndarray, spread: float,
               flex: np.ndarray) -> None:
        c, h = self.client, self.hand
        # Park first and refresh contacts, so no cached contact of the previous grasp warm-
        # starts this one: each grasp's outcome depends on its own pose alone.
        self._park()
        p.performCollisionDetection(physicsClientId=c)
        orn = _xyzw(q_wxyz)
        p.resetBasePositionAndOrientation(h, pos.tolist(), orn, physicsClientId=c)
        p.resetBaseVelocity(h, [0, 0, 0], [0, 0, 0], physicsClientId=c)
        p.changeConstraint(self._hold, pos.tolist(), orn, maxForce=self.config.hold_force_n,
                           physicsClientId=c)
        for j in self._spread:
            p.resetJointState(h, j, spread, 0.0, physicsClientId=c)
        for jf, jd, q in zip(self._flex, self._distal, flex, strict=True):
            p.resetJointState(h, jf, float(q), 0.0, physicsClientId=c)
            p.resetJointState(h, jd, DISTAL_RATIO * float(q), 0.0, physicsClientId=c)
        p.setJointMotorControlArray(h, self._spread, p.POSITION_CONTROL,
                                    targetPositions=[spread] * 2, forces=[20.0] * 2,
                                    physicsClientId=c)

    def _drive_fingers(self, torque_nm: float) -> np.ndarray:
        """Command closing at the configured speed with ``torque_nm``; couple the distal
        joints; return the flexion (q, q̇) as (3, 2)."""
        c, h = self.client, self.hand
        states = np.array([s[:2] for s in p.getJointStates(h, self._flex, physicsClientId=c)])
        p.setJointMotorControlArray(h, self._flex, p.VELOCITY_CONTROL,
                                    targetVelocities=[self.config.close_speed_rad_s] * 3,
                                    forces=[torque_nm] * 3, physicsClientId=c)
        p.setJointMotorControlArray(h, self._distal, p.POSITION_CONTROL,
                                    targetPositions=(DISTAL_RATIO * states[:, 0]).tolist(),
                                    forces=[10.0] * 3, physicsClientId=c)
        return states

    def _link_points(self, link: int) -> np.ndarray:
        """Points on link ``link``'s collision shapes (-1: the palm) as the hand is placed,
        world frame (the palm frame when the hand is at the origin), m."""
        c, h = self.client, self.hand
        frame = (p.getBasePositionAndOrientation(h, physicsClientId=c) if link < 0
                 else p.getLinkState(h, link, physicsClientId=c)[:2])
        out = [np.zeros((0, 3))]
        for shape in p.getCollisionShapeData(h, link, physicsClientId=c):
            if shape[2] == p.GEOM_MESH:  # the palm's cylinder, loaded as a hull:
                lo, hi = (np.asarray(v) for v in p.getAABB(h, link, physicsClientId=c))
                out.append(_cylinder_points(0.5 * (hi[0] - lo[0]), hi[2] - lo[2])
                           + 0.5 * (lo + hi))
                continue
            pos, orn = p.multiplyTransforms(frame[0], frame[1], shape[5], shape[6])
            rot = np.array(p.getMatrixFromQuaternion(orn)).reshape(3, 3)
            out.append(_shape_points(shape[2], shape[3]) @ rot.T + np.asarray(pos))
        return np.concatenate(out)

    def _place_open_at_origin(self, spread: float, flex: float) -> None:
        self._place(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), spread, np.full(3, flex))

    def hand_points_m(self, spreads_rad: tuple[float, ...] = (0.0, 0.4, 0.785)) -> np.ndarray:
        """Points on the open hand's collision shapes, in the palm frame, m: a 1 cm grid on
        every face of the fingers' boxes and the palm's cylinder, the 6 poles of a pad; for
        each spread. Where the open hand is, for the compound model's neighbour
        test (:class:`learning.compound_grasp.CompoundGraspModel`)."""
        out = []
        for spread in spreads_rad:
            self._place_open_at_origin(spread, self.config.open_flex_rad)
            out += [self._link_points(link)
                    for link in range(-1, p.getNumJoints(self.hand, physicsClientId=self.client))]
        self._park()
        return np.unique(np.round(np.concatenate(out), 6), axis=0)

    def finger_points_m(self, spreads_rad: np.ndarray, flexes_rad: np.ndarray) -> np.ndarray:
        """Points on each finger's links (the same 1 cm grid as :meth:`hand_points_m`) at
        every spread and flexion, palm frame, m: (spreads, flexes, 3 fingers, m, 3). Where
        the fingers sweep while they close, for the combined models' hand trim."""
        out = []
        for spread in spreads_rad:
            for flex in flexes_rad:
                self._place_open_at_origin(float(spread), float(flex))
                out.append([np.concatenate([self._link_points(link) for link in links])
                            for links in self._finger_links])
        self._park()
        return np.array(out, dtype=float).reshape(len(spreads_rad), len(flexes_rad),
                                                  len(FINGERS), -1, 3)

    def in_collision(self) -> bool:
        """Whether the hand, as placed, penetrates the object deeper than the tolerance."""
        pts = p.getClosestPoints(self.hand, self.object, 0.0, physicsClientId=self.client)
        return any(pt[8] < -self.config.collision_tol_m for pt in pts)

    def try_grasp(self, hand_position_m: np.ndarray, hand_quat_wxyz: np.ndarray,
                  spread_rad: float) -> GraspResult:
        """Place the open hand (palm frame pose in the object frame, m and wxyz), drop it if
        it penetrates the object, else close every finger until it touches the object or hits
        its limit (:meth:`_close_finger`)."""
        if self.object < 0:
            raise RuntimeError("call set_object first")
        cfg, c = self.config, self.client
        pos = np.asarray(hand_position_m, dtype=float)
        quat = np.asarray(hand_quat_wxyz, dtype=float)
        quat = quat / np.linalg.norm(quat)
        open_flex = np.full(3, cfg.open_flex_rad)
        self._place(pos, quat, spread_rad, open_flex)
        backed = 0.0
        if self.in_collision():
            free = self._guarded_approach(pos, quat, spread_rad)
            if free is None:
                return GraspResult(pos, quat, np.r_[spread_rad, open_flex], True)
            backed = free
            pos = pos - backed * _palm_axis(quat)
            self._place(pos, quat, spread_rad, open_flex)
        flex = np.array([self._close_finger(i) for i in range(len(FINGERS))])
        theta = np.r_[p.getJointState(self.hand, self._spread[0], physicsClientId=c)[0], flex]
        return GraspResult(pos, quat, theta, False, *self._contacts(), backed_off_m=backed)

    def _close_finger(self, i: int) -> float:
        """Close finger ``i`` (0-based) from open until a link of it touches the object or
        the flexion limit; return its flexion, rad (the finger is left there).

        The object is static and the hand held, so closing the fingers is kinematic: each
        finger stops at its first contact, independently of the others (Bullet does not
        collide a hand's links with each other). Stepping a dynamic simulation to the stall
        gave the same stops at 10–30× the cost; the sweep is what makes generation fast.
        """
        cfg = self.config
        lo = cfg.open_flex_rad  # known free (the open hand was tested)
        q = lo
        while q < self._flex_limit:
            q = min(q + cfg.close_step_rad, self._flex_limit)
            if self._finger_touches(i, q):
                hi = q
                while hi - lo > cfg.close_resolution_rad:
                    mid = 0.5 * (lo + hi)
                    lo, hi = (lo, mid) if self._finger_touches(i, mid) else (mid, hi)
                self._set_finger(i, hi)
                return hi
            lo = q
        return q

    def _set_finger(self, i: int, q: float) -> None:
        c, h = self.client, self.hand
        p.resetJointState(h, self._flex[i], q, 0.0, physicsClientId=c)
        p.resetJointState(h, self._distal[i], DISTAL_RATIO * q, 0.0, physicsClientId=c)

    def _finger_touches(self, i: int, q: float) -> bool:
        """Whether finger ``i`` at flexion ``q`` touches or penetrates the object."""
        self._set_finger(i, q)
        c = self.client
        return any(p.getClosestPoints(self.hand, self.object, 0.0, linkIndexA=link,
                                      physicsClientId=c)
                   for link in self._finger_links[i])

    def _guarded_approach(self, pos: np.ndarray, quat: np.ndarray,
                          spread: float) -> float | None:
        """The least back-off (m) along the approach axis that frees the placed open hand,
        to ``approach_resolution_m``: a hand moved in along its approach axis stops there at
        first contact. None if ``approach_m`` of back-off does not free it."""
        cfg = self.config
        if cfg.approach_m <= 0:
            return None
        axis = _palm_axis(quat)
        flex = np.full(3, cfg.open_flex_rad)

        def free(d: float) -> bool:
            self._place(pos - d * axis, quat, spread, flex)
            return not self.in_collision()

        if not free(cfg.approach_m):
            return None
        lo, hi = 0.0, cfg.approach_m  # in collision at lo, free at hi
        while hi - lo > cfg.approach_resolution_m:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if free(mid) else (mid, hi)
        return hi

    def _contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points on the object, inward normals and hand links of every hand–object pair
        closer than ``contact_tol_m`` in the closed hand."""
        pts = p.getClosestPoints(self.hand, self.object, self.config.contact_tol_m,
                                 physicsClientId=self.client)
        if not pts:
            return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, dtype=int)
        points = np.array([pt[6] for pt in pts])  # on the object (B)
        normals = -np.array([pt[7] for pt in pts])  # normalOnB points B -> A: flip inwards
        links = np.array([pt[3] for pt in pts], dtype=int)
        return points, normals, links

    def lift_test(self, result: GraspResult) -> bool:
        """Grip the object of ``result`` (made dynamic, ``spec.mass_kg``), turn gravity on
        (−z of the object frame), raise the hand ``lift_m`` in ``lift_s`` and hold ``hold_s``;
        True if the object stayed in the hand (moved < ``slip_tol_m`` in the hand frame and
        still touching it)."""
        if self.spec is None:
            raise RuntimeError("call set_object first")
        if result.in_collision:
            return False
        cfg, c, h = self.config, self.client, self.hand
        p.removeBody(self.object, physicsClientId=c)
        self.object = self._make_body(mass_kg=self.spec.mass_kg)
        try:
            self._place(result.hand_position_m, result.hand_quat_wxyz,
                        float(result.theta_rad[0]), result.theta_rad[1:])
            p.setGravity(0, 0, 0, physicsClientId=c)
            steps = lambda t: int(round(t / cfg.time_step_s))  # noqa: E731
            for _ in range(steps(cfg.settle_s)):
                self._drive_fingers(cfg.grip_torque_nm)
                p.stepSimulation(physicsClientId=c)
            start = self._object_in_hand()
            p.setGravity(0, 0, -9.81, physicsClientId=c)
            orn = _xyzw(result.hand_quat_wxyz)
            n_lift = steps(cfg.lift_s)
            for k in range(n_lift + steps(cfg.hold_s)):
                up = cfg.lift_m * min(1.0, (k + 1) / n_lift)
                pivot = (result.hand_position_m + np.array([0.0, 0.0, up])).tolist()
                p.changeConstraint(self._hold, pivot, orn, maxForce=cfg.hold_force_n,
                                   physicsClientId=c)
                self._drive_fingers(cfg.grip_torque_nm)
                p.stepSimulation(physicsClientId=c)
            moved = float(np.linalg.norm(self._object_in_hand() - start))
            touching = len(p.getContactPoints(h, self.object, physicsClientId=c)) > 0
            return moved < cfg.slip_tol_m and touching
        finally:
            p.setGravity(0, 0, 0, physicsClientId=c)
            p.removeBody(self.object, physicsClientId=c)
            self.object = self._make_body(mass_kg=0.0)

    def _object_in_hand(self) -> np.ndarray:
        """The object's centre in the palm frame, m."""
        c = self.client
        hp, hq = p.getBasePositionAndOrientation(self.hand, physicsClientId=c)
        op, _ = p.getBasePositionAndOrientation(self.object, physicsClientId=c)
        inv_p, inv_q = p.invertTransform(hp, hq)
        local, _ = p.multiplyTransforms(inv_p, inv_q, op, [0, 0, 0, 1])
        return np.array(local)
