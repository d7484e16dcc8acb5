"""Simulated bimanual box grasps seen by a Kinect (thesis §5.3): the task and the demonstrator.

Four setups, one per motion primitive of thesis §5.3 (five trials each, ``box_small_t1`` …):
grasping the smallest and the biggest feasible box on a 0.84 m stand, and a box held at a low
and at a high position. From the Kinect's Ψ start pose the demonstrator reaches for the box,
closes both palms on the centres of its two side faces (pressing ``SQUEEZE_M`` into each),
lifts it and holds it. The motion is the eight arm angles of :mod:`learning.arm_angles`
(:meth:`BoxDemonstration.angles`, the truth): key poses solved by closed-form inverse
kinematics, minimum-jerk paths between them, and the inverse kinematics at every instant.

Frames. ``box_world`` W: m, z up from the floor, x forward (the way the person faces), y to the
person's left, origin on the floor below the mid-shoulder point of the upright demonstrator.
The body frame B of :mod:`learning.arm_angles` is W rotated about the hip (a forward lean plus
a small sideways sway). Kinect camera: x to the demonstrator's right, y up, z away from the
camera, at ``CAMERA_POSITION_M`` in W, level, so a camera y reading is a height:
z_W = y + 1.10. How each pose and distance was chosen: ``docs/simulator.md``, section
"boxes/demonstration.py". One algorithm (catalogue, inverse kinematics, plan, evaluation)
that reads best whole, hence its length.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any

import numpy as np

from learning.arm_angles import ANGLE_NAMES, angles_from_points, points_from_angles
from learning.errors import PbdlabError
from learning.rotations import rot_x, rot_y, unit
from services.sim.bottle.body import JOINT_NAMES
from services.sim.bottle.demonstration import as_times
from services.sim.motion import min_jerk

__all__ = [
    "BOX_CENTRE_X_M",
    "BOX_SETUPS",
    "BOX_TASKS",
    "CAMERA_POSITION_M",
    "DEMONSTRATOR",
    "PSI_ANGLES_RAD",
    "SQUEEZE_M",
    "BoxDemonstration",
    "BoxPhases",
    "BoxTask",
    "BoxTaskError",
    "Demonstrator",
    "is_box_setup",
    "make_box_demonstration",
    "parse_box_task",
]


class BoxTaskError(PbdlabError, ValueError):
    """An unknown box setup, a bad trial or seed, or a hand target out of reach."""


# ---------------------------------------------------------------------------- catalogue


@dataclass(frozen=True)
class BoxTask:
    """A box to grasp with both hands (one of the thesis' four primitives).

    Attributes
    ----------
    name : str
        ``box_small``, ``box_big``, ``box_low`` or ``box_high``.
    primitive : str
        ``small``, ``big``, ``low`` or ``high``.
    label : str
        What the primitive does, e.g. ``grasp small box``.
    index : int
        Stable and unique, ≥ 100 (the bottle setups use 0–8); seeds the random draws.
    length_m, depth_m, height_m : float
        Box size, m: length between the hands (along the person's y), depth (along x), height.
    centre_z_m : float
        Height of the box centre above the floor, m.
    stand_top_m : float or None
        Height of the cylindrical stand's top, m, where the box sits on one.
    lift_m : float
        How far the demonstrator lifts the box, m.
    """

    name: str
    primitive: str
    label: str
    index: int
    length_m: float
    depth_m: float
    height_m: float
    centre_z_m: float
    stand_top_m: float | None
    lift_m: float


@dataclass(frozen=True)
class Demonstrator:
    """The demonstrator's body, m: segment lengths as the Kinect sees them.

    ``neck_above_m``, ``torso_below_m`` and ``head_above_m`` place the neck, torso (mid-spine)
    and head joints on B's z axis relative to the mid-shoulder point; the hip, the pivot of the
    lean, is ``shoulder_height_m - hip_height_m`` below it.
    """

    shoulder_height_m: float = 1.42
    shoulder_half_width_m: float = 0.19
    upper_arm_m: float = 0.29
    forearm_m: float = 0.26
    wrist_to_hand_m: float = 0.08
    hip_height_m: float = 0.95
    neck_above_m: float = 0.05
    torso_below_m: float = 0.26
    head_above_m: float = 0.20

    @property
    def torso_length_m(self) -> float:
        """Hip to mid-shoulder, m."""
        return self.shoulder_height_m - self.hip_height_m


DEMONSTRATOR = Demonstrator()
BOX_CENTRE_X_M = 0.40
SQUEEZE_M = 0.015  # each palm is pressed this far into its side face
_STAND_TOP_M = 0.84

BOX_TASKS: MappingProxyType[str, BoxTask] = MappingProxyType(
    {
        "box_small": BoxTask("box_small", "small", "grasp small box", 100,
                             0.20, 0.15, 0.10, _STAND_TOP_M + 0.05, _STAND_TOP_M, 0.15),
        "box_big": BoxTask("box_big", "big", "grasp big box", 101,
                           0.40, 0.20, 0.15, _STAND_TOP_M + 0.075, _STAND_TOP_M, 0.15),
        "box_low": BoxTask("box_low", "low", "grasp low box", 102,
                           0.30, 0.20, 0.15, 0.70, 0.625, 0.15),
        # Thesis §5.3.2: the high box is lifted less "because of the joint limits of the arms".
        "box_high": BoxTask("box_high", "high", "grasp high box", 103,
                            0.30, 0.20, 0.15, 1.50, 1.425, 0.07),
    }
)
BOX_SETUPS: tuple[str, ...] = tuple(BOX_TASKS)

# Kinect Ψ pose (upper arms 45° above horizontal out to the sides, forearms up), rad, per arm:
# yaw 90°, pitch -45°, roll 0, elbow 60°; the palms face in.
PSI_ANGLES_RAD: tuple[float, ...] = tuple(np.radians([90.0, -45.0, 0.0, 60.0] * 2).tolist())

CAMERA_POSITION_M: tuple[float, float, float] = (2.5, 0.10, 1.10)


@dataclass(frozen=True)
class _Style:
    """How the demonstrator does one primitive; distances m, angles rad, times s."""

    lean_rad: float  # forward lean of the torso about the hip while at the box
    hip_drop_m: float  # knee bend lowering the hip while at the box
    first_out_m: float  # first reach target: this far outside each side face ...
    first_up_m: float  # ... and this far above the face centre
    first_swivel_rad: float  # elbows turned out (positive) at the first target
    close_s: float  # first target → contact
    lift_s: float


_STYLES: MappingProxyType[str, _Style] = MappingProxyType(
    {
        "small": _Style(0.45, 0.0, 0.04, 0.03, 0.0, 0.45, 0.8),
        # Arms open, hands and elbows wide, before closing on the big box.
        "big": _Style(0.45, 0.0, 0.15, 0.12, np.radians(45.0), 0.65, 0.8),
        "low": _Style(0.68, 0.05, 0.04, 0.03, 0.0, 0.45, 0.8),
        "high": _Style(0.0, 0.0, 0.04, 0.03, 0.0, 0.45, 0.6),
    }
)
# Elbow preference for the IK (left arm, B): forward, out and down, as when hugging a box.
_ELBOW_PREFERENCE = np.array([0.6, 0.3, -1.0])
_HOLD_START_S, _SQUEEZE_S, _HOLD_END_S = 1.0, 0.25, 0.8
# Reach time grows with the hands' travel (Fitts-like): s = a + b · travel_m.
_REACH_BASE_S, _REACH_PER_M_S = 0.5, 0.7
_REACH_BULGE_M = 0.25
_MIRROR = np.array([1.0, -1.0, 1.0])
_KEY_NAMES = ("psi", "reach_start", "pre_grasp", "contact", "lift_start", "lift_end", "end")


def parse_box_task(name: str) -> BoxTask:
    """Look up a box setup by name (``box_small``); raise ``BoxTaskError`` listing valid ones."""
    try:
        return BOX_TASKS[name]
    except (KeyError, TypeError):
        valid = ", ".join(BOX_SETUPS)
        raise BoxTaskError(f"expected a box setup ({valid}), found {name!r}") from None


def is_box_setup(name: str) -> bool:
    """Whether ``name`` is one of ``BOX_SETUPS`` (a setup name, not a trial name)."""
    return isinstance(name, str) and name in BOX_TASKS


# ---------------------------------------------------------------------------- kinematics


def _body_pose(lean_rad: np.ndarray, sway_rad: np.ndarray, hip_drop_m: np.ndarray,
               body: Demonstrator) -> tuple[np.ndarray, np.ndarray]:
    """Origins (n, 3) and rotations (n, 3, 3) of B in W: lean about y, sway about x, at the hip."""
    rot = rot_y(lean_rad) @ rot_x(sway_rad)
    hip = np.zeros((len(lean_rad), 3))
    hip[:, 2] = body.hip_height_m - hip_drop_m
    return hip + rot @ np.array([0.0, 0.0, body.torso_length_m]), rot


def _left_arm_ik(hand_b: np.ndarray, swivel_rad: np.ndarray,
                 body: Demonstrator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shoulder, elbow, wrist (n, 3) in B of a left arm whose hand joint reaches ``hand_b``.

    ``hand_b`` is (n, 3), m; the elbow lies on the circle the two links allow, at the point
    nearest ``_ELBOW_PREFERENCE`` turned by ``swivel_rad`` (n,) about the shoulder→hand axis.
    """
    shoulder = np.tile([0.0, body.shoulder_half_width_m, 0.0], (len(hand_b), 1))
    l1, l2 = body.upper_arm_m, body.forearm_m + body.wrist_to_hand_m
    d_vec = hand_b - shoulder
    d = np.linalg.norm(d_vec, axis=1)
    bad = ~((abs(l1 - l2) + 1e-3 < d) & (d < l1 + l2 - 1e-3))
    if bad.any():
        raise BoxTaskError(f"expected hand targets within {abs(l1 - l2):.3f}–{l1 + l2:.3f} m "
                           f"of the shoulder, found {d[bad][0]:.3f} m")
    u = d_vec / d[:, None]
    along = (l1**2 - l2**2 + d**2) / (2.0 * d)
    radius = np.sqrt(l1**2 - along**2)
    v = _swivel_zero(u)
    sw = np.asarray(swivel_rad, dtype=float)[:, None]
    v = v * np.cos(sw) + np.cross(u, v) * np.sin(sw)
    elbow = shoulder + along[:, None] * u + radius[:, None] * v
    wrist = elbow + body.forearm_m * unit(hand_b - elbow)
    return shoulder, elbow, wrist


def _swivel_zero(u: np.ndarray) -> np.ndarray:
    """Unit vectors (n, 3) ⟂ ``u`` (n, 3) towards ``_ELBOW_PREFERENCE``: where swivel 0 puts
    the elbow."""
    return unit(_ELBOW_PREFERENCE - (u @ _ELBOW_PREFERENCE)[:, None] * u)


def _swivel_of(shoulder: np.ndarray, elbow: np.ndarray, hand: np.ndarray) -> np.ndarray:
    """Swivel angles (n,), rad, of left-arm elbows (n, 3) about the shoulder→hand axis."""
    u = unit(hand - shoulder)
    r = elbow - shoulder
    r = r - np.sum(r * u, axis=1, keepdims=True) * u
    v = _swivel_zero(u)
    return np.arctan2(np.sum(np.cross(u, v) * r, axis=1), np.sum(v * r, axis=1))


def _ik_angles(hands_b: np.ndarray, swivel_rad: np.ndarray, body: Demonstrator) -> np.ndarray:
    """Angles (n, 8), rad, putting the (left, right) hand joints at ``hands_b`` (n, 2, 3) in B.

    ``swivel_rad`` (n, 2) per arm; the right arm is solved as a mirrored left arm. The caller
    picks the branch of yaws and rolls (``_near``).
    """
    sl, el, wl = _left_arm_ik(hands_b[:, 0], swivel_rad[:, 0], body)
    sr, er, wr = (p * _MIRROR for p in _left_arm_ik(hands_b[:, 1] * _MIRROR,
                                                     swivel_rad[:, 1], body))
    return angles_from_points((sl, sr), (el, er), (wl, wr))


def _near(angles: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """``angles`` shifted by whole turns to lie within π of ``reference`` (same shape), rad."""
    return reference + (angles - reference + np.pi) % (2.0 * np.pi) - np.pi


def _arm_points_b(angles: np.ndarray, body: Demonstrator) -> dict[str, np.ndarray]:
    """Shoulders, elbows, wrists and hands (n, 3) in B from angles (n, 8)."""
    pts = points_from_angles(angles, shoulder_half_width_m=body.shoulder_half_width_m,
                             upper_arm_m=body.upper_arm_m, forearm_m=body.forearm_m)
    for side in ("left", "right"):
        fore = unit(pts[f"wrist_{side}"] - pts[f"elbow_{side}"])
        pts[f"hand_{side}"] = pts[f"wrist_{side}"] + body.wrist_to_hand_m * fore
    return pts


def _camera_rotation() -> np.ndarray:
    """Rows: the camera's x (demonstrator's right), y (up), z (towards the person) in W."""
    cam = np.asarray(CAMERA_POSITION_M)
    look = np.array([-cam[0], -cam[1], 0.0])  # level, towards the mid-shoulder line
    z = unit(look)
    y = np.array([0.0, 0.0, 1.0])
    return np.stack([np.cross(y, z), y, z])


_CAMERA_ROT = _camera_rotation()


def _to_camera(p_world: np.ndarray) -> np.ndarray:
    """W (x forward, y left, z up) → Kinect camera (x right, y up, z away from camera), m."""
    return (p_world - np.asarray(CAMERA_POSITION_M)) @ _CAMERA_ROT.T


# ---------------------------------------------------------------------------- demonstrator


@dataclass(frozen=True)
class BoxPhases:
    """When the grasp's stages happen, true world time in s.

    The hands leave the Ψ pose at ``reach_start_s``, touch the box sides (palms pressed in) at
    ``contact_s``, and lift it from ``lift_start_s`` to ``lift_end_s``.
    """

    reach_start_s: float
    contact_s: float
    lift_start_s: float
    lift_end_s: float


@dataclass(frozen=True, eq=False)
class _Plan:
    """Everything drawn for one demonstration; key arrays share their first axis (k,).

    Between consecutive key poses the hands follow minimum-jerk paths in W (Flash & Hogan's
    model of reaching; straight but for ``key_bulge``), the lean, hip drop and elbow swivels
    minimum-jerk blends, and the angles are the inverse kinematics of that at every instant.
    """

    key_t: np.ndarray  # s
    key_hands: np.ndarray  # (k, 2, 3) left, right hand joint in W, m
    key_bulge: np.ndarray  # (k, 2, 3) m: the path from key k bows out by this at its middle
    key_swivel: np.ndarray  # (k, 2) rad
    key_lean: np.ndarray  # rad
    key_drop: np.ndarray  # m
    key_angles: np.ndarray  # (k, 8) rad, branches continuous from key to key
    box_centre: np.ndarray  # (3,) W, m
    lift_m: float
    sway_amp_rad: float
    sway_period_s: float
    sway_phase_rad: float


def _key_blend(key_t: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment start and end indices and the min-jerk blend (n,) for each time."""
    i = np.clip(np.searchsorted(key_t, t, side="right") - 1, 0, len(key_t) - 1)
    j = np.minimum(i + 1, len(key_t) - 1)
    span = key_t[j] - key_t[i]
    frac = np.where(span > 0, (t - key_t[i]) / np.where(span > 0, span, 1.0), 1.0)
    return i, j, min_jerk(frac)


@dataclass(frozen=True, eq=False)
class BoxDemonstration:
    """One simulated box grasp; evaluators take true world times ``t`` (n,) in s.

    Attributes
    ----------
    setup, trial, seed : str, int, int
        What it was drawn from; ``session_id`` is ``<setup>_t<trial>``.
    setup_spec : BoxTask
    duration_s : float
        Length of the demonstration, s (world time runs from 0).
    tap_times_s, end_tap_times_s : ndarray, shape (0,)
        This task has no synchronisation taps.
    phases : BoxPhases
    demonstrator : Demonstrator
    """

    setup: str
    trial: int
    seed: int
    session_id: str
    setup_spec: BoxTask
    duration_s: float
    tap_times_s: np.ndarray
    end_tap_times_s: np.ndarray
    phases: BoxPhases
    demonstrator: Demonstrator
    _plan: _Plan = field(repr=False)

    def angles(self, t: np.ndarray) -> np.ndarray:
        """True arm angles (n, 8), rad, ordered as ``learning.arm_angles.ANGLE_NAMES``."""
        p = self._plan
        i, j, lam = _key_blend(p.key_t, as_times(t))

        def blend(key: np.ndarray) -> np.ndarray:
            w = lam.reshape((-1,) + (1,) * (key.ndim - 1))
            return key[i] + w * (key[j] - key[i])

        hands_w = blend(p.key_hands) + (4.0 * lam * (1.0 - lam))[:, None, None] * p.key_bulge[i]
        hands_b = _hands_b(hands_w, blend(p.key_lean), blend(p.key_drop), self.demonstrator)
        q = _ik_angles(hands_b, blend(p.key_swivel), self.demonstrator)
        return _near(q, blend(p.key_angles))

    def body_pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Body frame B in W: origins (n, 3), m, and rotations (n, 3, 3) (columns x, y, z)."""
        p = self._plan
        t = as_times(t)
        i, j, lam = _key_blend(p.key_t, t)
        lean = p.key_lean[i] + lam * (p.key_lean[j] - p.key_lean[i])
        drop = p.key_drop[i] + lam * (p.key_drop[j] - p.key_drop[i])
        sway = p.sway_amp_rad * np.sin(2.0 * np.pi * t / p.sway_period_s + p.sway_phase_rad)
        return _body_pose(lean, sway, drop, self.demonstrator)

    def joints_world(self, t: np.ndarray) -> np.ndarray:
        """Kinect joints (n, 11, 3) in W, m, ordered as ``JOINT_NAMES``."""
        t = as_times(t)
        body = self.demonstrator
        pts = _arm_points_b(self.angles(t), body)
        axis = {"head": body.head_above_m, "neck": body.neck_above_m,
                "torso": -body.torso_below_m}
        for name, z in axis.items():
            pts[name] = np.tile([0.0, 0.0, z], (len(t), 1))
        in_b = np.stack([pts[name] for name in JOINT_NAMES], axis=1)
        origin, rot = self.body_pose(t)
        return origin[:, None, :] + np.einsum("nij,nkj->nki", rot, in_b)

    def skeleton(self, t: np.ndarray) -> np.ndarray:
        """Kinect joints (n, 11, 3) in the camera frame, m, ordered as ``JOINT_NAMES``."""
        return _to_camera(self.joints_world(t))

    def ground_truth(self) -> dict[str, Any]:
        """JSON-serialisable description of what was simulated (m, s, rad)."""
        spec, p = self.setup_spec, self._plan
        return {
            "setup": self.setup,
            "trial": self.trial,
            "seed": self.seed,
            "session_id": self.session_id,
            "primitive": spec.primitive,
            "label": spec.label,
            "duration_s": self.duration_s,
            "box": {
                "length_m": spec.length_m,
                "depth_m": spec.depth_m,
                "height_m": spec.height_m,
                "centre_m": p.box_centre.tolist(),
                "centre_height_m": float(p.box_centre[2]),
                "stand_top_m": spec.stand_top_m,
            },
            "key_poses": [
                {"name": "open" if n == "pre_grasp" and spec.primitive == "big" else n,
                 "t_s": float(t), "angles_rad": q.tolist(), "lean_rad": float(lean)}
                for n, t, q, lean in zip(_KEY_NAMES, p.key_t, p.key_angles, p.key_lean,
                                         strict=True)
            ],
            "angle_names": list(ANGLE_NAMES),
            "phases": {
                "reach_start_s": self.phases.reach_start_s,
                "contact_s": self.phases.contact_s,
                "lift_start_s": self.phases.lift_start_s,
                "lift_end_s": self.phases.lift_end_s,
            },
            "squeeze_m": SQUEEZE_M,
            "hand_separation_at_contact_m": spec.length_m - 2.0 * SQUEEZE_M,
            "lift_m": p.lift_m,
            "camera_position_m": list(CAMERA_POSITION_M),
        }


def _hands_b(hands_w: np.ndarray, lean_rad: np.ndarray, drop_m: np.ndarray,
             body: Demonstrator) -> np.ndarray:
    """Hand targets (n, 2, 3) in W → B, m, for a body leaning ``lean_rad`` (n,) with the hip
    ``drop_m`` (n,) down; the sway is left out (the hands ride on it)."""
    origin, rot = _body_pose(lean_rad, np.zeros_like(lean_rad), drop_m, body)
    return np.einsum("nji,nkj->nki", rot, hands_w - origin[:, None, :])


def _psi_hands(psi: np.ndarray, body: Demonstrator) -> tuple[np.ndarray, np.ndarray]:
    """Hand joints (2, 3) in W of the upright Ψ pose ``psi`` (8,), and its swivels (2,), rad."""
    pts = _arm_points_b(psi[None], body)
    swivel = np.array([
        _swivel_of(pts[f"shoulder_{s}"] * m, pts[f"elbow_{s}"] * m, pts[f"hand_{s}"] * m)[0]
        for s, m in (("left", 1.0), ("right", _MIRROR))
    ])
    origin, _ = _body_pose(np.zeros(1), np.zeros(1), np.zeros(1), body)
    return origin[0] + np.stack([pts["hand_left"][0], pts["hand_right"][0]]), swivel


def _draw_plan(spec: BoxTask, rng: np.random.Generator,
               body: Demonstrator) -> tuple[_Plan, float]:
    """Key poses and timing of one demonstration; returns the plan and its duration, s."""
    style = _STYLES[spec.primitive]
    centre = np.array([BOX_CENTRE_X_M, 0.0, spec.centre_z_m])
    centre[:2] += rng.uniform(-0.01, 0.01, 2)  # box placement ±1 cm
    lean = style.lean_rad + rng.uniform(-0.05, 0.05)
    psi = np.asarray(PSI_ANGLES_RAD) + np.radians(rng.uniform(-3.0, 3.0, 8))
    psi_w, psi_swivel = _psi_hands(psi, body)
    side = np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]])
    half = 0.5 * spec.length_m
    out = style.first_out_m + rng.uniform(-0.01, 0.01)
    first_w = centre + (half + out) * side + [0.0, 0.0, style.first_up_m]
    contact_w = centre + (half - SQUEEZE_M) * side
    lift = spec.lift_m + rng.uniform(-0.01, 0.01)
    lifted_w = contact_w + [0.0, 0.0, lift]

    travel = float(np.linalg.norm(first_w - psi_w, axis=1).mean())
    nominal = np.array([_HOLD_START_S, _REACH_BASE_S + _REACH_PER_M_S * travel, style.close_s,
                        _SQUEEZE_S, style.lift_s, _HOLD_END_S])
    seg = nominal * rng.uniform(0.9, 1.1, len(nominal))  # segment durations ±10 %
    key_t = np.concatenate([[0.0], np.cumsum(seg)])
    key_hands = np.stack([psi_w, psi_w, first_w, contact_w, contact_w, lifted_w, lifted_w])
    swivel = np.radians(rng.uniform(-4.0, 4.0, (3, 2)))  # first target, contact, lifted
    swivel[0] += style.first_swivel_rad
    key_swivel = np.stack([psi_swivel, psi_swivel, swivel[0], swivel[1], swivel[1], swivel[2],
                           swivel[2]])
    at_box = np.array([0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    key_lean, key_drop = lean * at_box, style.hip_drop_m * at_box
    key_bulge = np.zeros_like(key_hands)
    key_bulge[1] = [_REACH_BULGE_M, 0.0, 0.0]  # the hands come down in front, not past the ears
    key_angles = _ik_angles(_hands_b(key_hands, key_lean, key_drop, body), key_swivel, body)
    key_angles[0] = key_angles[1] = _near(key_angles[0], psi)
    for k in range(2, len(key_angles)):  # solved one by one: keep each near the one before
        key_angles[k] = _near(key_angles[k], key_angles[k - 1])
    plan = _Plan(
        key_t=key_t,
        key_hands=key_hands,
        key_bulge=key_bulge,
        key_swivel=key_swivel,
        key_lean=key_lean,
        key_drop=key_drop,
        key_angles=key_angles,
        box_centre=centre,
        lift_m=float(lift),
        sway_amp_rad=float(np.radians(rng.uniform(0.2, 0.5))),
        sway_period_s=float(rng.uniform(2.5, 4.0)),
        sway_phase_rad=float(rng.uniform(0.0, 2.0 * np.pi)),
    )
    return plan, float(key_t[-1])


def make_box_demonstration(setup: str, trial: int, seed: int = 0, *,
                           demonstrator: Demonstrator = DEMONSTRATOR) -> BoxDemonstration:
    """Draw the demonstration of box ``setup`` (e.g. ``"box_small"``), trial ``trial`` (≥ 1).

    Deterministic for ``(setup, trial, seed)``: the generator is seeded from
    ``SeedSequence([seed, trial, setup index])``. Trials differ in segment durations (±10 %),
    box placement (±1 cm), the Ψ pose and elbow swivels (a few degrees), the lean (±3°), the
    lift (±1 cm) and a slow sideways sway of the torso (0.2–0.5°).
    """
    spec = parse_box_task(setup)
    if int(trial) != trial or trial < 1:
        raise BoxTaskError(f"expected a trial number ≥ 1, found {trial!r}")
    if int(seed) != seed or seed < 0:
        raise BoxTaskError(f"expected a seed ≥ 0, found {seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(trial), spec.index]))
    plan, duration = _draw_plan(spec, rng, demonstrator)
    empty = np.zeros(0)
    empty.setflags(write=False)
    return BoxDemonstration(
        setup=spec.name,
        trial=int(trial),
        seed=int(seed),
        session_id=f"{spec.name}_t{int(trial)}",
        setup_spec=spec,
        duration_s=duration,
        tap_times_s=empty,
        end_tap_times_s=empty,
        phases=BoxPhases(*(float(plan.key_t[k]) for k in (1, 3, 4, 5))),
        demonstrator=demonstrator,
        _plan=plan,
    )
