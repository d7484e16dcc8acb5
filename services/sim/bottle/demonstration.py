"""Simulated bottle-cap opening rig: the physical task and the demonstrator (thesis §4.3.1–4.3.2).

A demonstration is drawn deterministically from ``(setup, trial, seed)``: the demonstrator taps
the cap three times (the synchronisation signal), opens it in 4–6 reach–turn–release cycles
until the thread is undone and the cap lifts, then (optionally) taps three more times so that
clock drift can be estimated. Every quantity is evaluated analytically at true world time
``t`` in seconds, so tap pulses are exact at any sampling rate.

Frames. ``mocap_world``: metres, z up, the table top at ``TABLE_Z_M``, the demonstrator sits
behind the bottle facing +y with their right hand towards +x. Kinect camera frame: metres,
x to the demonstrator's right, y up, z away from the camera (the camera faces the
demonstrator from about 2 m). Wrench: sensor frame aligned with ``mocap_world``; Fz positive
pushing down on the cap, Tz positive in the opening (counter-clockwise from above) sense.

Calibration (``shared/notes/rig-calibration.md``): the friction levels line up so that b1's
break-away ≈ its own kinetic ≈ b2/b3's kinetic (lotion leaves little stick-slip), and the
honey of b4 sticks again between turns to about b2/b3's break-away, so each later b4 turn
(phase II) opens like a dry bottle's first (phase I); friction decays towards kinetic over
about the first radian; grip depends only weakly on cap radius; trials vary by about ±8 % in
amplitude and ±15 % in duration. These values make the thesis' clustering (Table 4.2)
emerge with the cap's displacement within each cycle as s, so keep them.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from types import MappingProxyType
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "BOTTLES",
    "CAPS",
    "JOINT_NAMES",
    "NOVEL_SETUPS",
    "PATCH_AREA_MM2",
    "PATCH_NAMES",
    "SETUPS",
    "TRAINING_SETUPS",
    "Bottle",
    "Cap",
    "Cycle",
    "BottleDemonstration",
    "Setup",
    "contact_patches",
    "friction_torque",
    "make_bottle_demonstration",
    "parse_setup",
    "table_4_2_cluster",
    "table_4_2_groups",
]


# ---------------------------------------------------------------------------- catalogue


@dataclass(frozen=True)
class Bottle:
    """A bottle and its thread friction.

    Attributes
    ----------
    name : str
        ``b1`` … ``b6``.
    description : str
        What the bottle is.
    breakaway_nm : float
        Static friction torque that must be exceeded to start the cap moving, N·m.
    kinetic_nm : float
        Kinetic friction torque once the seal has let go, N·m.
    decay_rad : float
        Angle constant of the exponential decay from break-away to kinetic, rad.
    height_m : float
        Height of the bottle mouth above the table, m.
    restick_nm : float
        Excess over kinetic, N·m, that a sticky thread regains while the hand is off the cap
        between turns; it lets go again over ``decay_rad`` at the start of every later turn.
    """

    name: str
    description: str
    breakaway_nm: float
    kinetic_nm: float
    decay_rad: float
    height_m: float
    restick_nm: float = 0.0


@dataclass(frozen=True)
class Cap:
    """A cap to grab (mounted on the bottle's own cap over the F/T sensor).

    Attributes
    ----------
    name : str
        ``c1`` … ``c5``.
    diameter_mm : float
        Cap diameter, mm.
    height_m : float
        Height of the grabbed cap (with the sensor) above the bottle mouth, m.
    """

    name: str
    diameter_mm: float
    height_m: float

    @property
    def radius_m(self) -> float:
        """Cap radius, m."""
        return self.diameter_mm * 5e-4


@dataclass(frozen=True)
class Setup:
    """A bottle–cap combination, named ``b3c2`` etc.; ``index`` is stable and seeds draws."""

    name: str
    bottle: Bottle
    cap: Cap
    index: int
    novel: bool


BOTTLES: MappingProxyType[str, Bottle] = MappingProxyType(
    {
        # Lubricated: hardly any stick-slip, so kinetic stays close to break-away.
        "b1": Bottle("b1", "body-lotion bottle, lubricated with lotion", 0.65, 0.55, 0.30, 0.18),
        "b2": Bottle("b2", "dry plastic bottle", 1.50, 0.60, 0.30, 0.20),
        "b3": Bottle("b3", "dry plastic bottle", 1.45, 0.58, 0.30, 0.22),
        # Honey glues the cap; while the hand is off it, the film sticks again (to about a dry
        # bottle's break-away) and lets go at the start of each later turn.
        "b4": Bottle("b4", "honey bottle, honey left on the thread", 3.50, 0.60, 0.35, 0.16,
                     restick_nm=0.90),
        "b5": Bottle("b5", "large dry plastic bottle (novel)", 2.20, 0.90, 0.30, 0.30),
        "b6": Bottle("b6", "glass bottle with a plastic cap (novel)", 1.00, 0.42, 0.30, 0.24),
    }
)

CAPS: MappingProxyType[str, Cap] = MappingProxyType(
    {
        "c1": Cap("c1", 25.0, 0.020),
        "c2": Cap("c2", 42.0, 0.022),
        "c3": Cap("c3", 56.0, 0.025),
        "c4": Cap("c4", 80.0, 0.028),
        "c5": Cap("c5", 110.0, 0.032),
    }
)

TRAINING_SETUPS: tuple[str, ...] = ("b1c3", "b2c3", "b3c1", "b3c2", "b3c3", "b3c4", "b4c3")
# b6 (glass) gets the thesis' reference cap c3, so only the bottle is novel.
NOVEL_SETUPS: tuple[str, ...] = ("b5c5", "b6c3")

SETUPS: MappingProxyType[str, Setup] = MappingProxyType(
    {
        name: Setup(name, BOTTLES[name[:2]], CAPS[name[2:]], i, name in NOVEL_SETUPS)
        for i, name in enumerate(TRAINING_SETUPS + NOVEL_SETUPS)
    }
)


def parse_setup(name: str) -> Setup:
    """Look up a setup by name (``b3c2``); raise ``ValueError`` naming it and the valid ones."""
    try:
        return SETUPS[name]
    except (KeyError, TypeError):
        valid = ", ".join(SETUPS)
        raise ValueError(f"unknown setup {name!r}; valid setups: {valid}") from None


# ---------------------------------------------------------------------------- glove & body

_FINGERS = ("thumb", "index", "middle", "ring", "little")
_SEGMENTS = ("distal", "middle", "proximal")
_PALM = ("palm_upper", "palm_thenar", "palm_hypothenar")
_FRONT_FINGER_AREA_MM2 = (
    (230.0, 180.0, 260.0),
    (190.0, 160.0, 210.0),
    (200.0, 170.0, 220.0),
    (185.0, 155.0, 200.0),
    (150.0, 120.0, 160.0),
)
_FRONT_PALM_AREA_MM2 = (900.0, 700.0, 650.0)
_SIDE_AREA_FACTOR = 0.55


def _patch_table() -> tuple[tuple[str, ...], tuple[float, ...]]:
    names: list[str] = []
    areas: list[float] = []
    for side, factor in (("front", 1.0), ("side", _SIDE_AREA_FACTOR)):
        for finger, row in zip(_FINGERS, _FRONT_FINGER_AREA_MM2, strict=True):
            names += [f"{side}_{finger}_{seg}" for seg in _SEGMENTS]
            areas += [round(a * factor, 1) for a in row]
        names += [f"{side}_{p}" for p in _PALM]
        areas += [round(a * factor, 1) for a in _FRONT_PALM_AREA_MM2]
    return tuple(names), tuple(areas)


PATCH_NAMES, PATCH_AREA_MM2 = _patch_table()
"""36 Tekscan-like patches: a front and a side set of 5 fingers × (distal, middle, proximal)
plus 3 palm patches each; areas in mm²."""

_TAP_PATCH = PATCH_NAMES.index("front_index_distal")
# Finger and segment shares of the grip: the thumb opposes all the others.
_FINGER_WEIGHT = {"thumb": 1.5, "index": 1.0, "middle": 0.9, "ring": 0.7}
_SEGMENT_WEIGHT = {
    "front_distal": 1.0,
    "side_distal": 0.5,
    "front_middle": 0.6,
    "front_proximal": 0.4,
}


def _contact_layout(cap: Cap) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """Fingers and (set, segment) pairs used on ``cap``: 2 fingers on c1, 3 on c2/c3, 4 above."""
    d = cap.diameter_mm
    n_fingers = 2 if d < 30.0 else 3 if d < 70.0 else 4
    segments = ["front_distal", "side_distal"]
    if d >= 50.0:
        segments.append("front_middle")
    if d >= 70.0:
        segments.append("front_proximal")
    return _FINGERS[:n_fingers], tuple(segments)


def contact_patches(cap: Cap) -> tuple[int, ...]:
    """Indices into ``PATCH_NAMES`` of the patches that touch ``cap`` while turning."""
    fingers, segments = _contact_layout(cap)
    names = []
    for finger in fingers:
        for seg in segments:
            side, part = seg.split("_")
            names.append(f"{side}_{finger}_{part}")
    return tuple(sorted(PATCH_NAMES.index(n) for n in names))


def _patch_weights(cap: Cap) -> np.ndarray:
    """Share of the grip force carried by each of ``contact_patches(cap)``; sums to 1."""
    weights = []
    for i in contact_patches(cap):
        side, finger, part = PATCH_NAMES[i].split("_")
        weights.append(_FINGER_WEIGHT[finger] * _SEGMENT_WEIGHT[f"{side}_{part}"])
    w = np.asarray(weights)
    return w / w.sum()


JOINT_NAMES: tuple[str, ...] = (
    "head",
    "neck",
    "torso",
    "shoulder_left",
    "shoulder_right",
    "elbow_left",
    "elbow_right",
    "wrist_left",
    "wrist_right",
    "hand_left",
    "hand_right",
)

TABLE_Z_M = 0.75
_BOTTLE_XY_M = (0.12, 0.0)
_PERSON_Y_M = -0.42
# Seated demonstrator in mocap_world, m; the right arm is solved by IK.
_BODY_M = {
    "head": (0.0, _PERSON_Y_M - 0.02, 1.42),
    "neck": (0.0, _PERSON_Y_M, 1.28),
    "torso": (0.0, _PERSON_Y_M, 1.05),
    "shoulder_left": (-0.19, _PERSON_Y_M, 1.23),
    "shoulder_right": (0.19, _PERSON_Y_M, 1.23),
    "elbow_left": (-0.24, _PERSON_Y_M + 0.05, 0.98),
    "wrist_left": (-0.22, _PERSON_Y_M + 0.28, 0.80),
    "hand_left": (-0.21, _PERSON_Y_M + 0.36, 0.78),
}
_UPPER_ARM_M = 0.29
_FOREARM_M = 0.26
_WRIST_TO_HAND_M = 0.08
# Kinect camera origin in mocap_world, m: about 2 m in front of the demonstrator.
_CAMERA_M = (0.0, 1.60, 1.10)

# ---------------------------------------------------------------------------- demonstrator

_GRIP_PER_TORQUE_N_PER_NM = 20.0
_GRIP_RADIUS_EXPONENT = -0.15  # weak: F ∝ τ/r would split the smallest cap off (calibration)
_GRIP_REF_RADIUS_M = 0.028
_BASELINE_GRIP_N = 1.5
_BASELINE_PUSH_N = 2.0
_CONTACT_EDGE_S = 0.06
_LATERAL_PER_TORQUE_N_PER_NM = 0.3
_GRIP_HEIGHT_M = 0.03  # lever of lateral forces above the sensor
_RIPPLE = 0.03  # noise-free torque variation along the thread
_LIFT_HEIGHT_M = 0.008
_LIFT_DURATION_S = 0.3
_REACH_S, _TURN_S, _RELEASE_S = 0.8, 1.6, 0.65
_TURN_RAD = 2.0


@dataclass(frozen=True)
class Cycle:
    """One reach–turn–release cycle; times in true world seconds, angles in rad.

    ``label`` is ``<setup>_<k>`` with k from 1. Contact (the turning stage) is
    ``[contact_start_s, contact_end_s)``; the cap rotates during
    ``[rotation_start_s, rotation_end_s]`` from ``angle_start_rad`` by ``turn_rad``.
    ``peak_torque_nm`` (N·m) and ``peak_grip_n`` (N) are the maxima over the contact.
    """

    label: str
    index: int
    reach_start_s: float
    contact_start_s: float
    rotation_start_s: float
    rotation_end_s: float
    contact_end_s: float
    release_end_s: float
    angle_start_rad: float
    turn_rad: float
    peak_torque_nm: float
    peak_grip_n: float


@dataclass(frozen=True, eq=False)
class _Taps:
    """Tap pulses (raised cosines centred on the true tap time); arrays of shape (k,)."""

    time_s: np.ndarray
    fz_n: np.ndarray
    fz_width_s: np.ndarray
    dip_m: np.ndarray
    dip_width_s: np.ndarray
    pressure_kpa: np.ndarray
    pressure_width_s: np.ndarray


@dataclass(frozen=True, eq=False)
class _Plan:
    """Everything drawn for one demonstration; per-cycle arrays have shape (n_cycles,)."""

    reach_start: np.ndarray
    contact_start: np.ndarray
    rot_start: np.ndarray
    rot_end: np.ndarray
    contact_end: np.ndarray
    release_end: np.ndarray
    angle_start: np.ndarray
    turn: np.ndarray
    cycle_scale: np.ndarray
    lateral_dir: np.ndarray
    ripple_phase: float
    grip_ratio: float
    taps: _Taps
    key_t: np.ndarray
    key_p: np.ndarray
    cap_base: np.ndarray
    lift_time: float


def friction_torque(
    bottle: Bottle, angle_rad: np.ndarray, turn_start_rad: np.ndarray | float = 0.0
) -> np.ndarray:
    """Nominal thread friction torque, N·m, at ``angle_rad`` turned since break-away.

    Break-away at 0 decays exponentially to kinetic over about the first radian (a seal, or
    honey, letting go); an instant drop would make cycle 1 look like the later ones. A later
    turn, starting at ``turn_start_rad`` > 0, first breaks what the thread re-stuck while at
    rest (``bottle.restick_nm``, e.g. honey re-adhering), which lets go the same way.
    """
    theta = np.maximum(np.asarray(angle_rad, dtype=float), 0.0)
    start = np.asarray(turn_start_rad, dtype=float)
    excess = bottle.breakaway_nm - bottle.kinetic_nm
    torque = bottle.kinetic_nm + excess * np.exp(-theta / bottle.decay_rad)
    since = np.maximum(theta - start, 0.0)
    return torque + np.where(start > 0.0, bottle.restick_nm, 0.0) * np.exp(
        -since / bottle.decay_rad
    )


def _smooth(x: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 0→1 on [0, 1], clipped outside."""
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x**2)


def _pulses(t: np.ndarray, centre: np.ndarray, width: np.ndarray, amp: np.ndarray) -> np.ndarray:
    """Sum of raised-cosine pulses of full width ``width`` s peaking at ``centre`` s."""
    out = np.zeros(len(t))
    for c, w, a in zip(centre, width, amp, strict=True):
        near = np.flatnonzero(np.abs(t - c) < 0.5 * w)
        out[near] += a * 0.5 * (1.0 + np.cos(2.0 * np.pi * (t[near] - c) / w))
    return out


def _draw_taps(rng: np.random.Generator, first_s: float) -> _Taps:
    """Three taps from ``first_s``, 0.35–0.6 s apart, with per-tap amplitude and width."""
    time_s = first_s + np.concatenate([[0.0], np.cumsum(rng.uniform(0.35, 0.6, 2))])
    fz_n = rng.uniform(5.0, 10.0, 3)
    return _Taps(
        time_s=time_s,
        fz_n=fz_n,
        fz_width_s=rng.uniform(0.020, 0.040, 3),
        dip_m=rng.uniform(0.015, 0.030, 3),
        dip_width_s=rng.uniform(0.120, 0.200, 3),
        # The whole tap force goes through the tapping fingertip: kPa = N / mm² × 1000.
        pressure_kpa=fz_n / PATCH_AREA_MM2[_TAP_PATCH] * 1e3,
        pressure_width_s=rng.uniform(0.040, 0.060, 3),
    )


def _join_taps(a: _Taps, b: _Taps | None) -> _Taps:
    """Start taps followed by the end taps, if any."""
    if b is None:
        return a
    return _Taps(*(np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in fields(_Taps)))


def _draw_cycles(rng: np.random.Generator, start_s: float) -> dict[str, np.ndarray]:
    """Stage times (s) and turn angles (rad) of 4–6 cycles starting at ``start_s``."""
    n = int(rng.integers(4, 7))
    dur_scale = rng.uniform(0.85, 1.15)  # ±15 % per trial
    angle_scale = rng.uniform(0.92, 1.08)  # ±8 % per trial
    jitter = rng.uniform(0.95, 1.05, (4, n))
    reach = _REACH_S * dur_scale * jitter[0]
    turn_s = _TURN_S * dur_scale * jitter[1]
    release = _RELEASE_S * dur_scale * jitter[2]
    pause = rng.uniform(0.05, 0.15, n)
    turn = np.clip(_TURN_RAD * angle_scale * jitter[3], 1.5, 2.5)
    up_frac = np.where(np.arange(n) == 0, 0.28, 0.20)  # breaking the seal takes longer
    down_frac = 0.15
    period = reach + turn_s + release + pause
    reach_start = start_s + np.concatenate([[0.0], np.cumsum(period[:-1])])
    contact_start = reach_start + reach
    contact_end = contact_start + turn_s
    return {
        "reach_start": reach_start,
        "contact_start": contact_start,
        "rot_start": contact_start + up_frac * turn_s,
        "rot_end": contact_end - down_frac * turn_s,
        "contact_end": contact_end,
        "release_end": contact_end + release,
        "angle_start": np.concatenate([[0.0], np.cumsum(turn[:-1])]),
        "turn": turn,
    }


def _hand_keyframes(
    cap_top: np.ndarray, taps: np.ndarray, cyc: dict[str, np.ndarray], end_taps: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Hand-marker keyframes (times s, positions m); min-jerk between consecutive ones."""
    hover = cap_top + (0.0, 0.0, 0.07)
    grasp = cap_top + (0.0, 0.0, 0.045)
    rest = cap_top + (0.08, -0.15, 0.08)
    lifted_hover = hover + (0.0, 0.0, _LIFT_HEIGHT_M)
    leave = taps[-1] + 0.25
    times = [0.0, leave, leave + 0.5]
    points = [hover, hover, rest]
    for k in range(len(cyc["reach_start"])):
        times += [cyc["reach_start"][k], cyc["contact_start"][k], cyc["contact_end"][k]]
        times.append(cyc["release_end"][k])
        points += [rest, grasp, grasp, rest]
    if end_taps:
        done = cyc["release_end"][-1]
        times += [done + 0.1, done + 0.7]
        points += [rest, lifted_hover]
    return np.asarray(times), np.asarray(points)


def _draw_plan(setup: Setup, rng: np.random.Generator, end_taps: bool) -> tuple[_Plan, float]:
    """Draw the whole demonstration; returns the plan and its duration, s."""
    friction_scale = rng.uniform(0.92, 1.08)  # ±8 % amplitude per trial
    ripple_phase = rng.uniform(0.0, 2.0 * np.pi)
    start_taps = _draw_taps(rng, rng.uniform(0.9, 1.1))
    cyc = _draw_cycles(rng, start_taps.time_s[-1] + rng.uniform(0.9, 1.2))
    n = len(cyc["turn"])
    cycle_scale = friction_scale * rng.uniform(0.97, 1.03, n)
    lateral_dir = rng.uniform(0.0, 2.0 * np.pi, n)
    last = cyc["release_end"][-1]
    end = _draw_taps(rng, last + rng.uniform(0.9, 1.2)) if end_taps else None
    tail = rng.uniform(0.8, 1.2)
    duration = (end.time_s[-1] if end is not None else last) + tail
    cap = setup.cap
    cap_base = np.array([*_BOTTLE_XY_M, TABLE_Z_M + setup.bottle.height_m + cap.height_m])
    key_t, key_p = _hand_keyframes(cap_base, start_taps.time_s, cyc, end_taps)
    radius_factor = (cap.radius_m / _GRIP_REF_RADIUS_M) ** _GRIP_RADIUS_EXPONENT
    plan = _Plan(
        **cyc,
        cycle_scale=cycle_scale,
        lateral_dir=lateral_dir,
        ripple_phase=float(ripple_phase),
        grip_ratio=_GRIP_PER_TORQUE_N_PER_NM * radius_factor,
        taps=_join_taps(start_taps, end),
        key_t=key_t,
        key_p=key_p,
        cap_base=cap_base,
        lift_time=float(cyc["contact_end"][-1]),
    )
    return plan, float(duration)


# ---------------------------------------------------------------------------- evaluation


def _active(start: np.ndarray, stop: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the last interval started at ``t`` and whether ``t`` lies in it."""
    idx = np.searchsorted(start, t, side="right") - 1
    safe = np.maximum(idx, 0)
    return safe, (idx >= 0) & (t < stop[safe])


def _cap_angle(plan: _Plan, t: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(plan.rot_start, t, side="right") - 1
    i = np.maximum(idx, 0)
    span = plan.rot_end[i] - plan.rot_start[i]
    theta = plan.angle_start[i] + plan.turn[i] * _smooth((t - plan.rot_start[i]) / span)
    return np.where(idx >= 0, theta, 0.0)


class _Contact(NamedTuple):
    """Turning-stage state at each time: arrays (n,)."""

    inside: np.ndarray  # bool, in contact
    cycle: np.ndarray  # int, index of the current (or last) cycle
    torque_nm: np.ndarray
    edge: np.ndarray  # 0→1→0 envelope of the contact, dimensionless
    grip_n: np.ndarray


def _contact_state(plan: _Plan, bottle: Bottle, t: np.ndarray) -> _Contact:
    """Torque follows the friction curve while the cap turns, with min-jerk ramps around it."""
    i, inside = _active(plan.contact_start, plan.contact_end, t)
    theta = _cap_angle(plan, t)
    ripple = 1.0 + _RIPPLE * np.sin(3.0 * theta + plan.ripple_phase)
    level = plan.cycle_scale[i] * friction_torque(bottle, theta, plan.angle_start[i]) * ripple
    up = (t - plan.contact_start[i]) / (plan.rot_start[i] - plan.contact_start[i])
    down = (t - plan.rot_end[i]) / (plan.contact_end[i] - plan.rot_end[i])
    torque = np.where(inside, level * _smooth(up) * (1.0 - _smooth(down)), 0.0)
    edge = _smooth((t - plan.contact_start[i]) / _CONTACT_EDGE_S)
    edge = np.where(inside, edge * _smooth((plan.contact_end[i] - t) / _CONTACT_EDGE_S), 0.0)
    grip = plan.grip_ratio * torque + _BASELINE_GRIP_N * edge
    return _Contact(inside, i, torque, edge, grip)


def _hand_translation(plan: _Plan, t: np.ndarray) -> np.ndarray:
    idx = np.clip(np.searchsorted(plan.key_t, t, side="right") - 1, 0, len(plan.key_t) - 1)
    nxt = np.minimum(idx + 1, len(plan.key_t) - 1)
    span = plan.key_t[nxt] - plan.key_t[idx]
    frac = np.where(span > 0, (t - plan.key_t[idx]) / np.where(span > 0, span, 1.0), 1.0)
    lam = _smooth(frac)[:, None]
    pos = plan.key_p[idx] + lam * (plan.key_p[nxt] - plan.key_p[idx])
    taps = plan.taps
    pos[:, 2] -= _pulses(t, taps.time_s, taps.dip_width_s, taps.dip_m)
    return pos


def _hand_yaw(plan: _Plan, t: np.ndarray) -> np.ndarray:
    """Wrist rotation about z, rad: follows the cap while turning, unwinds while releasing."""
    i, started = _active(plan.contact_start, plan.release_end, t)
    turning = started & (t < plan.contact_end[i])
    back = 1.0 - _smooth((t - plan.contact_end[i]) / (plan.release_end[i] - plan.contact_end[i]))
    yaw = np.where(turning, _cap_angle(plan, t) - plan.angle_start[i], plan.turn[i] * back)
    return np.where(started, yaw, 0.0)


def _yaw_quaternion(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) as x, y, z, w for rotations by ``yaw`` rad about +z."""
    q = np.zeros((len(yaw), 4))
    q[:, 2] = np.sin(0.5 * yaw)
    q[:, 3] = np.cos(0.5 * yaw)
    return q


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _right_arm(hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Elbow and wrist (n, 3), m, reaching ``hand`` by 2-link IK with the elbow below."""
    shoulder = np.asarray(_BODY_M["shoulder_right"])
    wrist = hand - _WRIST_TO_HAND_M * _unit(hand - shoulder)
    d_vec = wrist - shoulder
    lo, hi = abs(_UPPER_ARM_M - _FOREARM_M) + 1e-6, _UPPER_ARM_M + _FOREARM_M - 1e-6
    d = np.clip(np.linalg.norm(d_vec, axis=1), lo, hi)
    u = _unit(d_vec)
    a = (_UPPER_ARM_M**2 - _FOREARM_M**2 + d**2) / (2.0 * d)
    h = np.sqrt(np.maximum(_UPPER_ARM_M**2 - a**2, 0.0))
    down = np.array([0.3, 0.0, -1.0])  # elbow below and slightly outwards
    v = _unit(down - (u @ down)[:, None] * u)
    elbow = shoulder + a[:, None] * u + h[:, None] * v
    return elbow, wrist


def _to_camera(p_world: np.ndarray) -> np.ndarray:
    """mocap_world (x, y, z) → Kinect camera (x right, y up, z away from camera), m."""
    c = _CAMERA_M
    out = np.empty(p_world.shape)
    out[..., 0] = p_world[..., 0] - c[0]
    out[..., 1] = p_world[..., 2] - c[2]
    out[..., 2] = c[1] - p_world[..., 1]
    return out


def as_times(t: np.ndarray) -> np.ndarray:
    """Times ``t`` as a 1-D float array, s; anything else is a ValueError."""
    arr = np.atleast_1d(np.asarray(t, dtype=float))
    if arr.ndim != 1:
        raise ValueError(f"expected a 1-D array of times in s, found shape {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class BottleDemonstration:
    """One simulated demonstration; evaluators take true world times ``t`` (n,) in s.

    Attributes
    ----------
    setup, trial, seed : str, int, int
        What it was drawn from; ``session_id`` is ``<setup>_t<trial>``.
    duration_s : float
        Length of the demonstration, s (world time runs from 0).
    tap_times_s, end_tap_times_s : ndarray, shape (3,) and (3,) or (0,)
        True times of the start and end taps, s.
    cycles : list of Cycle
    lift_time_s : float
        When the thread is undone and the cap starts to lift, s.
    contact_patches : tuple of int
        Indices into ``PATCH_NAMES`` touching the cap while turning.
    """

    setup: str
    trial: int
    seed: int
    session_id: str
    setup_spec: Setup
    duration_s: float
    tap_times_s: np.ndarray
    end_tap_times_s: np.ndarray
    cycles: list[Cycle]
    lift_time_s: float
    contact_patches: tuple[int, ...]
    _plan: _Plan = field(repr=False)

    def contact(self, t: np.ndarray) -> np.ndarray:
        """Whether the hand grips the cap (the turning stage), bool (n,)."""
        t = as_times(t)
        return _active(self._plan.contact_start, self._plan.contact_end, t)[1]

    def cap_angle(self, t: np.ndarray) -> np.ndarray:
        """Accumulated cap rotation about the bottle axis, rad (n,), positive opening."""
        return _cap_angle(self._plan, as_times(t))

    def grip_force(self, t: np.ndarray) -> np.ndarray:
        """Total grip force on the cap, N (n,); zero outside contact."""
        return _contact_state(self._plan, self.setup_spec.bottle, as_times(t)).grip_n

    def wrench(self, t: np.ndarray) -> np.ndarray:
        """F/T reading (n, 6): Fx, Fy, Fz in N (Fz positive pushing down), Tx, Ty, Tz in N·m.

        Tz is the turning torque, positive opening; taps add push-down pulses to Fz.
        """
        t = as_times(t)
        plan = self._plan
        state = _contact_state(plan, self.setup_spec.bottle, t)
        i = state.cycle
        lateral = _LATERAL_PER_TORQUE_N_PER_NM * state.torque_nm
        out = np.empty((len(t), 6))
        out[:, 0] = lateral * np.cos(plan.lateral_dir[i])
        out[:, 1] = lateral * np.sin(plan.lateral_dir[i])
        taps = plan.taps
        out[:, 2] = _BASELINE_PUSH_N * state.edge + 0.05 * state.grip_n
        out[:, 2] += _pulses(t, taps.time_s, taps.fz_width_s, taps.fz_n)
        out[:, 3] = -_GRIP_HEIGHT_M * out[:, 1]  # r × F with r = (0, 0, h)
        out[:, 4] = _GRIP_HEIGHT_M * out[:, 0]
        out[:, 5] = state.torque_nm
        return out

    def cap_pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cap rigid body in mocap_world: translation (n, 3) m, quaternion (n, 4) x, y, z, w."""
        t = as_times(t)
        plan = self._plan
        trans = np.tile(plan.cap_base, (len(t), 1))
        trans[:, 2] += _LIFT_HEIGHT_M * _smooth((t - plan.lift_time) / _LIFT_DURATION_S)
        return trans, _yaw_quaternion(_cap_angle(plan, t))

    def hand_pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Hand marker in mocap_world: translation (n, 3) m, quaternion (n, 4) x, y, z, w."""
        t = as_times(t)
        return _hand_translation(self._plan, t), _yaw_quaternion(_hand_yaw(self._plan, t))

    def tactile(self, t: np.ndarray) -> np.ndarray:
        """Noise-free glove pressures (n, 36), kPa, ordered as ``PATCH_NAMES``.

        Over the contact patches Σ pressure × area × 1e-3 = grip force in N (kPa·mm² = mN).
        """
        t = as_times(t)
        grip = self.grip_force(t)
        out = np.zeros((len(t), len(PATCH_NAMES)))
        idx = list(self.contact_patches)
        share = _patch_weights(self.setup_spec.cap)
        area = np.asarray(PATCH_AREA_MM2)[idx]
        out[:, idx] = grip[:, None] * share[None, :] / area[None, :] * 1e3
        taps = self._plan.taps
        out[:, _TAP_PATCH] += _pulses(t, taps.time_s, taps.pressure_width_s, taps.pressure_kpa)
        return out

    def skeleton(self, t: np.ndarray) -> np.ndarray:
        """Kinect joints (n, 11, 3) in the camera frame, m, ordered as ``JOINT_NAMES``."""
        t = as_times(t)
        hand = _hand_translation(self._plan, t)
        elbow, wrist = _right_arm(hand)
        static = np.zeros((len(JOINT_NAMES), 3))
        for j, name in enumerate(JOINT_NAMES):
            static[j] = _BODY_M.get(name, (0.0, 0.0, 0.0))
        out = np.empty((len(t), len(JOINT_NAMES), 3))
        out[:] = _to_camera(static)
        for name, p in (("elbow_right", elbow), ("wrist_right", wrist), ("hand_right", hand)):
            out[:, JOINT_NAMES.index(name)] = _to_camera(p)
        return out

    def cycle_signals(self, index: int, rate_hz: float = 100.0) -> np.ndarray:
        """Noise-free {s, τ, F} of cycle ``index`` (1-based) over its contact, shape (n, 3):
        the cap's displacement since the contact began (rad), the torque about the bottle
        axis (N·m) and the grip force (N), at ``rate_hz``."""
        c = self.cycles[index - 1]
        t = np.arange(c.contact_start_s, c.contact_end_s, 1.0 / rate_hz)
        s = self.cap_angle(t)
        return np.column_stack([s - s[0], self.wrench(t)[:, 5], self.grip_force(t)])

    def ground_truth(self) -> dict[str, Any]:
        """JSON-serialisable description of what was simulated (times s, torques N·m)."""
        return {
            "setup": self.setup,
            "trial": self.trial,
            "seed": self.seed,
            "session_id": self.session_id,
            "duration_s": self.duration_s,
            "tap_times_s": self.tap_times_s.tolist(),
            "end_tap_times_s": self.end_tap_times_s.tolist(),
            "cycles": [asdict(c) for c in self.cycles],
            "lift_time_s": self.lift_time_s,
            "contact_patches": list(self.contact_patches),
            "contact_patch_names": [PATCH_NAMES[i] for i in self.contact_patches],
            "bottle": asdict(self.setup_spec.bottle),
            "cap": asdict(self.setup_spec.cap),
        }


def _cycle_records(demo_setup: Setup, plan: _Plan) -> list[Cycle]:
    """Cycle summaries with peaks found on a 0.5 ms grid over each contact."""
    cycles = []
    for k in range(len(plan.turn)):
        t = np.arange(plan.contact_start[k], plan.contact_end[k], 5e-4)
        state = _contact_state(plan, demo_setup.bottle, t)
        cycles.append(
            Cycle(
                label=f"{demo_setup.name}_{k + 1}",
                index=k + 1,
                reach_start_s=float(plan.reach_start[k]),
                contact_start_s=float(plan.contact_start[k]),
                rotation_start_s=float(plan.rot_start[k]),
                rotation_end_s=float(plan.rot_end[k]),
                contact_end_s=float(plan.contact_end[k]),
                release_end_s=float(plan.release_end[k]),
                angle_start_rad=float(plan.angle_start[k]),
                turn_rad=float(plan.turn[k]),
                peak_torque_nm=float(state.torque_nm.max()),
                peak_grip_n=float(state.grip_n.max()),
            )
        )
    return cycles


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def make_bottle_demonstration(
    setup: str, trial: int, seed: int = 0, *, end_taps: bool = True
) -> BottleDemonstration:
    """Draw the demonstration of ``setup`` (e.g. ``"b3c2"``), trial ``trial`` (≥ 1).

    Deterministic for ``(setup, trial, seed)``: the generator is seeded from
    ``SeedSequence([seed, trial, setup index])``. With ``end_taps`` the demonstrator taps
    three more times about 1 s after the last release, so clock drift can be estimated.
    """
    spec = parse_setup(setup)
    if int(trial) != trial or trial < 1:
        raise ValueError(f"trial must be an integer ≥ 1, found {trial!r}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be an integer ≥ 0, found {seed!r}")
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(trial), spec.index]))
    plan, duration = _draw_plan(spec, rng, end_taps)
    return BottleDemonstration(
        setup=spec.name,
        trial=int(trial),
        seed=int(seed),
        session_id=f"{spec.name}_t{int(trial)}",
        setup_spec=spec,
        duration_s=duration,
        tap_times_s=_readonly(plan.taps.time_s[:3]),
        end_tap_times_s=_readonly(plan.taps.time_s[3:]),
        cycles=_cycle_records(spec, plan),
        lift_time_s=plan.lift_time,
        contact_patches=contact_patches(spec.cap),
        _plan=plan,
    )


# Thesis Table 4.2: phase I of these setups went with phase II of b4c3 (cluster 2).
_TABLE_4_2_PHASE_I_CLUSTER_2 = ("b2c3", "b3c1", "b3c2", "b3c3", "b3c4")


def table_4_2_cluster(setup: str, cycle: int) -> int:
    """The cluster (1, 2 or 3) thesis Table 4.2 puts cycle ``cycle`` of ``setup`` in."""
    if setup == "b4c3":
        return 1 if cycle == 1 else 2
    if setup in _TABLE_4_2_PHASE_I_CLUSTER_2 and cycle == 1:
        return 2
    return 3


def table_4_2_groups(seed: int, trials: tuple[int, ...]) -> list[list[np.ndarray]]:
    """Noise-free cycles (:meth:`BottleDemonstration.cycle_signals`) of the training setups'
    first four cycles, grouped as Table 4.2's clusters 1–3: phase I before phase II in each,
    then by setup, trial and cycle."""
    demos = {(s, t): make_bottle_demonstration(s, t, seed) for s in TRAINING_SETUPS for t in trials}
    keys = [(s, t, 1) for s in TRAINING_SETUPS for t in trials]
    keys += [(s, t, k) for s in TRAINING_SETUPS for t in trials for k in (2, 3, 4)]
    groups: list[list[np.ndarray]] = [[], [], []]
    for s, t, k in keys:
        groups[table_4_2_cluster(s, k) - 1].append(demos[(s, t)].cycle_signals(k))
    return groups
