"""The bottle demonstrator's schedule (thesis §4.3.2): taps, reach–turn–release cycles and
hand keyframes of one trial, drawn from a seeded generator.

:func:`draw_plan` makes every random draw of a demonstration, in a fixed order (so the same
seed gives the same data); :mod:`services.sim.bottle.demonstration` evaluates the plan at any
time. Times in s, angles in rad, positions in ``mocap_world`` m. Why the durations and
variabilities have their values: ``docs/simulator.md``, section "bottle/demonstration.py".
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from services.sim.bottle.body import BOTTLE_XY_M, PATCH_AREA_MM2, TABLE_Z_M, TAP_PATCH
from services.sim.bottle.catalogue import Setup

__all__ = ["LIFT_HEIGHT_M", "Plan", "Taps", "draw_plan", "pulses"]

_GRIP_PER_TORQUE_N_PER_NM = 20.0
_GRIP_RADIUS_EXPONENT = -0.15  # weak: F ∝ τ/r would split the smallest cap off (calibration)
_GRIP_REF_RADIUS_M = 0.028
LIFT_HEIGHT_M = 0.008
_REACH_S, _TURN_S, _RELEASE_S = 0.8, 1.6, 0.65
_TURN_RAD = 2.0


@dataclass(frozen=True, eq=False)
class Taps:
    """Tap pulses (raised cosines centred on the true tap time); arrays of shape (k,)."""

    time_s: np.ndarray
    fz_n: np.ndarray
    fz_width_s: np.ndarray
    dip_m: np.ndarray
    dip_width_s: np.ndarray
    pressure_kpa: np.ndarray
    pressure_width_s: np.ndarray


@dataclass(frozen=True, eq=False)
class Plan:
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
    taps: Taps
    key_t: np.ndarray
    key_p: np.ndarray
    cap_base: np.ndarray
    lift_time: float


def pulses(t: np.ndarray, centre: np.ndarray, width: np.ndarray, amp: np.ndarray) -> np.ndarray:
    """Sum of raised-cosine pulses of full width ``width`` s peaking at ``centre`` s."""
    out = np.zeros(len(t))
    for c, w, a in zip(centre, width, amp, strict=True):
        near = np.flatnonzero(np.abs(t - c) < 0.5 * w)
        out[near] += a * 0.5 * (1.0 + np.cos(2.0 * np.pi * (t[near] - c) / w))
    return out


def _draw_taps(rng: np.random.Generator, first_s: float) -> Taps:
    """Three taps from ``first_s``, 0.35–0.6 s apart, with per-tap amplitude and width."""
    time_s = first_s + np.concatenate([[0.0], np.cumsum(rng.uniform(0.35, 0.6, 2))])
    fz_n = rng.uniform(5.0, 10.0, 3)
    return Taps(
        time_s=time_s,
        fz_n=fz_n,
        fz_width_s=rng.uniform(0.020, 0.040, 3),
        dip_m=rng.uniform(0.015, 0.030, 3),
        dip_width_s=rng.uniform(0.120, 0.200, 3),
        # The whole tap force goes through the tapping fingertip: kPa = N / mm² × 1000.
        pressure_kpa=fz_n / PATCH_AREA_MM2[TAP_PATCH] * 1e3,
        pressure_width_s=rng.uniform(0.040, 0.060, 3),
    )


def _join_taps(a: Taps, b: Taps | None) -> Taps:
    """Start taps followed by the end taps, if any."""
    if b is None:
        return a
    return Taps(*(np.concatenate([getattr(a, f.name), getattr(b, f.name)]) for f in fields(Taps)))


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
    lifted_hover = hover + (0.0, 0.0, LIFT_HEIGHT_M)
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


def draw_plan(setup: Setup, rng: np.random.Generator, end_taps: bool) -> tuple[Plan, float]:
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
    cap_base = np.array([*BOTTLE_XY_M, TABLE_Z_M + setup.bottle.height_m + cap.height_m])
    key_t, key_p = _hand_keyframes(cap_base, start_taps.time_s, cyc, end_taps)
    radius_factor = (cap.radius_m / _GRIP_REF_RADIUS_M) ** _GRIP_RADIUS_EXPONENT
    plan = Plan(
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
