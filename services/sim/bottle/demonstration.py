"""The simulated bottle-cap demonstrator (thesis §4.3.2): one trial as analytic signals.

A demonstration is drawn deterministically from ``(setup, trial, seed)``: the demonstrator taps
the cap three times (the synchronisation signal), opens it in 4–6 reach–turn–release cycles
until the thread is undone and the cap lifts, then (optionally) taps three more times so that
clock drift can be estimated. Every quantity is evaluated analytically at true world time
``t`` in seconds, so tap pulses are exact at any sampling rate. Wrench: sensor frame aligned
with ``mocap_world`` (:mod:`services.sim.bottle.body`); Fz positive pushing down on the cap,
Tz positive in the opening (counter-clockwise from above) sense.

The task (bottles, caps, friction) is :mod:`services.sim.bottle.catalogue`, the glove and
body :mod:`services.sim.bottle.body`; their public names are importable from here too, as
the demonstrator's vocabulary. Why the grip, timing and variability constants have their
values: ``docs/simulator.md``, section "bottle/demonstration.py".
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, NamedTuple

import numpy as np

from services.sim.bottle.body import (
    BODY_M,
    JOINT_NAMES,
    PATCH_AREA_MM2,
    PATCH_NAMES,
    TABLE_Z_M,
    TAP_PATCH,
    contact_patches,
    patch_weights,
    right_arm,
    to_camera,
)
from services.sim.bottle.catalogue import (
    BOTTLES,
    CAPS,
    NOVEL_SETUPS,
    SETUPS,
    TRAINING_SETUPS,
    Bottle,
    Cap,
    Setup,
    friction_torque,
    parse_setup,
    table_4_2_cluster,
)
from services.sim.bottle.schedule import LIFT_HEIGHT_M, Plan, draw_plan, pulses
from services.sim.motion import min_jerk

__all__ = [
    "BOTTLES",
    "CAPS",
    "JOINT_NAMES",
    "NOVEL_SETUPS",
    "PATCH_AREA_MM2",
    "PATCH_NAMES",
    "SETUPS",
    "TABLE_Z_M",
    "TRAINING_SETUPS",
    "Bottle",
    "BottleDemonstration",
    "Cap",
    "Cycle",
    "Setup",
    "as_times",
    "contact_patches",
    "friction_torque",
    "make_bottle_demonstration",
    "parse_setup",
    "table_4_2_cluster",
    "table_4_2_groups",
]
_BASELINE_GRIP_N = 1.5
_BASELINE_PUSH_N = 2.0
_CONTACT_EDGE_S = 0.06
_LATERAL_PER_TORQUE_N_PER_NM = 0.3
_GRIP_HEIGHT_M = 0.03  # lever of lateral forces above the sensor
_RIPPLE = 0.03  # noise-free torque variation along the thread
_LIFT_DURATION_S = 0.3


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


# ---------------------------------------------------------------------------- evaluation


def _active(start: np.ndarray, stop: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the last interval started at ``t`` and whether ``t`` lies in it."""
    idx = np.searchsorted(start, t, side="right") - 1
    safe = np.maximum(idx, 0)
    return safe, (idx >= 0) & (t < stop[safe])


def _cap_angle(plan: Plan, t: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(plan.rot_start, t, side="right") - 1
    i = np.maximum(idx, 0)
    span = plan.rot_end[i] - plan.rot_start[i]
    theta = plan.angle_start[i] + plan.turn[i] * min_jerk((t - plan.rot_start[i]) / span)
    return np.where(idx >= 0, theta, 0.0)


class _Contact(NamedTuple):
    """Turning-stage state at each time: arrays (n,)."""

    inside: np.ndarray  # bool, in contact
    cycle: np.ndarray  # int, index of the current (or last) cycle
    torque_nm: np.ndarray
    edge: np.ndarray  # 0→1→0 envelope of the contact, dimensionless
    grip_n: np.ndarray


def _contact_state(plan: Plan, bottle: Bottle, t: np.ndarray) -> _Contact:
    """Torque follows the friction curve while the cap turns, with min-jerk ramps around it."""
    i, inside = _active(plan.contact_start, plan.contact_end, t)
    theta = _cap_angle(plan, t)
    ripple = 1.0 + _RIPPLE * np.sin(3.0 * theta + plan.ripple_phase)
    level = plan.cycle_scale[i] * friction_torque(bottle, theta, plan.angle_start[i]) * ripple
    up = (t - plan.contact_start[i]) / (plan.rot_start[i] - plan.contact_start[i])
    down = (t - plan.rot_end[i]) / (plan.contact_end[i] - plan.rot_end[i])
    torque = np.where(inside, level * min_jerk(up) * (1.0 - min_jerk(down)), 0.0)
    edge = min_jerk((t - plan.contact_start[i]) / _CONTACT_EDGE_S)
    edge = np.where(inside, edge * min_jerk((plan.contact_end[i] - t) / _CONTACT_EDGE_S), 0.0)
    grip = plan.grip_ratio * torque + _BASELINE_GRIP_N * edge
    return _Contact(inside, i, torque, edge, grip)


def _hand_translation(plan: Plan, t: np.ndarray) -> np.ndarray:
    idx = np.clip(np.searchsorted(plan.key_t, t, side="right") - 1, 0, len(plan.key_t) - 1)
    nxt = np.minimum(idx + 1, len(plan.key_t) - 1)
    span = plan.key_t[nxt] - plan.key_t[idx]
    frac = np.where(span > 0, (t - plan.key_t[idx]) / np.where(span > 0, span, 1.0), 1.0)
    lam = min_jerk(frac)[:, None]
    pos = plan.key_p[idx] + lam * (plan.key_p[nxt] - plan.key_p[idx])
    taps = plan.taps
    pos[:, 2] -= pulses(t, taps.time_s, taps.dip_width_s, taps.dip_m)
    return pos


def _hand_yaw(plan: Plan, t: np.ndarray) -> np.ndarray:
    """Wrist rotation about z, rad: follows the cap while turning, unwinds while releasing."""
    i, started = _active(plan.contact_start, plan.release_end, t)
    turning = started & (t < plan.contact_end[i])
    back = 1.0 - min_jerk((t - plan.contact_end[i]) / (plan.release_end[i] - plan.contact_end[i]))
    yaw = np.where(turning, _cap_angle(plan, t) - plan.angle_start[i], plan.turn[i] * back)
    return np.where(started, yaw, 0.0)


def _yaw_quaternion(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (n, 4) as x, y, z, w for rotations by ``yaw`` rad about +z."""
    q = np.zeros((len(yaw), 4))
    q[:, 2] = np.sin(0.5 * yaw)
    q[:, 3] = np.cos(0.5 * yaw)
    return q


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
    _plan: Plan = field(repr=False)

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
        out[:, 2] += pulses(t, taps.time_s, taps.fz_width_s, taps.fz_n)
        out[:, 3] = -_GRIP_HEIGHT_M * out[:, 1]  # r × F with r = (0, 0, h)
        out[:, 4] = _GRIP_HEIGHT_M * out[:, 0]
        out[:, 5] = state.torque_nm
        return out

    def cap_pose(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cap rigid body in mocap_world: translation (n, 3) m, quaternion (n, 4) x, y, z, w."""
        t = as_times(t)
        plan = self._plan
        trans = np.tile(plan.cap_base, (len(t), 1))
        trans[:, 2] += LIFT_HEIGHT_M * min_jerk((t - plan.lift_time) / _LIFT_DURATION_S)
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
        share = patch_weights(self.setup_spec.cap)
        area = np.asarray(PATCH_AREA_MM2)[idx]
        out[:, idx] = grip[:, None] * share[None, :] / area[None, :] * 1e3
        taps = self._plan.taps
        out[:, TAP_PATCH] += pulses(t, taps.time_s, taps.pressure_width_s, taps.pressure_kpa)
        return out

    def skeleton(self, t: np.ndarray) -> np.ndarray:
        """Kinect joints (n, 11, 3) in the camera frame, m, ordered as ``JOINT_NAMES``."""
        t = as_times(t)
        hand = _hand_translation(self._plan, t)
        elbow, wrist = right_arm(hand)
        static = np.zeros((len(JOINT_NAMES), 3))
        for j, name in enumerate(JOINT_NAMES):
            static[j] = BODY_M.get(name, (0.0, 0.0, 0.0))
        out = np.empty((len(t), len(JOINT_NAMES), 3))
        out[:] = to_camera(static)
        for name, p in (("elbow_right", elbow), ("wrist_right", wrist), ("hand_right", hand)):
            out[:, JOINT_NAMES.index(name)] = to_camera(p)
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


def _cycle_records(demo_setup: Setup, plan: Plan) -> list[Cycle]:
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
    plan, duration = draw_plan(spec, rng, end_taps)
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
