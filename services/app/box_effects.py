"""The effect of a box-grasping motion, found by executing it (thesis §5.2.5, Tables 5.1, 5.3).

The forward-kinematics estimate (:func:`learning.arm_kinematics.grasp_estimate`) says which
box a motion should grasp; this experiment runs the motion in
:class:`services.sim.boxes.world.BoxWorld` against boxes of nearby lengths
(:func:`find_lifted_size`) or centre heights (:func:`find_lifted_height`) and reports the
range it lifts. Values in m, rates in Hz.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import TypeVar

import numpy as np

from learning.arm_kinematics import grasp_estimate
from services.sim.boxes.world import BoxRun, BoxWorld, BoxWorldConfig, BoxWorldError

__all__ = [
    "EffectSearch",
    "HeightResult",
    "SizeResult",
    "Trial",
    "find_lifted_height",
    "find_lifted_size",
]

_COARSE_STEP_M = 0.02
_GRID_HALF_STEPS = 2  # the first grid: estimate ± 4 cm
_MAX_REACH_M = 0.12  # the grid grows, while its ends still lift, up to estimate ± 12 cm
_FINE_STEP_M = 0.005  # the edges of the lifted range are bisected to this


@dataclass(frozen=True)
class Trial:
    """One execution in an effect search: the box length or centre height tried, m, and the
    run."""

    value_m: float
    run: BoxRun


@dataclass(frozen=True)
class EffectSearch:
    """The effect of a motion found by executing it (thesis Tables 5.1, 5.3).

    Attributes
    ----------
    estimate_m : float
        Forward-kinematics estimate the search started from, m.
    estimate : dict
        All of :func:`grasp_estimate`'s output.
    trials : tuple of Trial
        Every execution, ordered by value.
    lifted_range_m : (float, float) or None
        Smallest and largest value of the widest run of neighbouring successful trials (the
        one nearest the estimate on a tie), m; None when nothing was lifted.
    effect_m : float or None
        Centre of ``lifted_range_m``, m: the box length (or height) the motion grasps.
    """

    estimate_m: float
    estimate: dict[str, float]
    trials: tuple[Trial, ...]
    lifted_range_m: tuple[float, float] | None
    effect_m: float | None


class SizeResult(EffectSearch):
    """:func:`find_lifted_size`'s result: values are box lengths, m."""


class HeightResult(EffectSearch):
    """:func:`find_lifted_height`'s result: values are box centre heights above ground, m."""


def _lifted_range(trials: Sequence[Trial], estimate_m: float) -> tuple[float, float] | None:
    runs: list[tuple[float, float]] = []
    start: float | None = None
    prev = 0.0
    for t in (*trials, None):
        if t is not None and t.run.success:
            start = t.value_m if start is None else start
            prev = t.value_m
        elif start is not None:
            runs.append((start, prev))
            start = None
    if not runs:
        return None
    return max(runs, key=lambda r: (round(r[1] - r[0], 9), -abs(0.5 * (r[0] + r[1])
                                                                    - estimate_m)))


def _search(run_at: Callable[[float], BoxRun], estimate_m: float, floor_m: float,
            candidates: Sequence[float] | None) -> tuple[tuple[Trial, ...],
                                                         tuple[float, float] | None]:
    """Trials, ordered by value, and the lifted range: ``run_at`` over the candidates, or
    coarse to fine: the estimate ± 4 cm in 2 cm steps, grown by 2 cm at an end that still
    lifts (to ± 12 cm), then each edge of the lifted range bisected to 0.5 cm. Values at or
    below ``floor_m`` are not tried."""
    done: dict[float, Trial] = {}

    def trial(v: float) -> bool:
        v = round(float(v), 6)
        if v > floor_m and v not in done:
            done[v] = Trial(v, run_at(v))
        return v in done and done[v].run.success

    def ordered() -> tuple[Trial, ...]:
        return tuple(sorted(done.values(), key=lambda t: t.value_m))

    if candidates is not None:
        values = np.asarray(candidates, dtype=float).ravel()
        if len(values) == 0 or not np.all(np.isfinite(values)) or np.any(values <= floor_m):
            raise BoxWorldError(f"expected candidates > {floor_m} m, found {list(values)}")
        for v in values:
            trial(v)
        return ordered(), _lifted_range(ordered(), estimate_m)
    for i in range(-_GRID_HALF_STEPS, _GRID_HALF_STEPS + 1):
        trial(estimate_m + i * _COARSE_STEP_M)
    for sign in (-1, 1):
        i = _GRID_HALF_STEPS
        while trial(estimate_m + sign * i * _COARSE_STEP_M) and i * _COARSE_STEP_M < _MAX_REACH_M:
            i += 1
            trial(estimate_m + sign * i * _COARSE_STEP_M)
    span = _lifted_range(ordered(), estimate_m)
    if span is not None:
        for inside, direction in ((span[0], -1.0), (span[1], 1.0)):
            outside = inside + direction * _COARSE_STEP_M
            if not any(abs(v - outside) < 1e-5 for v in done):
                continue  # the range reaches the search's limit
            while abs(outside - inside) > _FINE_STEP_M + 1e-9:
                mid = 0.5 * (inside + outside)
                inside, outside = (mid, outside) if trial(mid) else (inside, mid)
    return ordered(), _lifted_range(ordered(), estimate_m)


_E = TypeVar("_E", bound=EffectSearch)


def _effect(cls: type[_E], estimate: dict[str, float], estimate_m: float,
            found: tuple[tuple[Trial, ...], tuple[float, float] | None]) -> _E:
    trials, span = found
    effect = None if span is None else 0.5 * (span[0] + span[1])
    return cls(estimate_m, estimate, trials, span, effect)


def find_lifted_size(angles: np.ndarray, rate_hz: float, *, height_m: float,
                     candidates: Sequence[float] | None = None,
                     config: BoxWorldConfig | None = None,
                     box_x_m: float | None = None) -> SizeResult:
    """The box length a motion lifts: execute it against boxes of nearby lengths.

    Parameters
    ----------
    angles : ndarray (T, 8)
        The motion, rad (as :meth:`BoxWorld.execute`).
    rate_hz : float
        Its frame rate, Hz.
    height_m : float
        Box centre height above the ground, m.
    candidates : sequence of float, optional
        Box lengths to try, m; by default, coarse to fine around the FK estimate
        (:func:`grasp_estimate`'s ``box_length_m``): ± 4 cm in 2 cm steps, grown at an end
        that still lifts (up to ± 12 cm), each edge of the lifted range then bisected to
        0.5 cm.
    config : BoxWorldConfig, optional
        The rest of the scene (box depth, height, mass …); its length and centre height are
        replaced.
    box_x_m : float, optional
        Box centre in front of the shoulders, m; by default the palms' midpoint at the grasp
        (FK), so the box sits where the motion closes.
    """
    estimate = grasp_estimate(angles)
    base = config or BoxWorldConfig()
    x = estimate["box_x_m"] if box_x_m is None else box_x_m
    base = replace(base, box_centre_height_m=height_m, box_x_m=x)  # validates both

    def run_at(length_m: float) -> BoxRun:
        size = (length_m, base.box_size_m[1], base.box_size_m[2])
        with BoxWorld(replace(base, box_size_m=size)) as world:
            return world.execute(angles, rate_hz)

    found = _search(run_at, estimate["box_length_m"], 0.0, candidates)
    return _effect(SizeResult, estimate, estimate["box_length_m"], found)


def find_lifted_height(angles: np.ndarray, rate_hz: float, *, size_m: float,
                       candidates: Sequence[float] | None = None,
                       config: BoxWorldConfig | None = None,
                       box_x_m: float | None = None) -> HeightResult:
    """The box centre height a motion lifts from: execute it against boxes at nearby heights.

    As :func:`find_lifted_size`, with ``size_m`` the box length, m, and the values tried box
    centre heights above the ground, m, around :func:`grasp_estimate`'s
    ``box_centre_height_m`` (heights that would put the box's bottom at or below the ground
    are skipped).
    """
    estimate = grasp_estimate(angles)
    base = config or BoxWorldConfig()
    x = estimate["box_x_m"] if box_x_m is None else box_x_m
    size = (size_m, base.box_size_m[1], base.box_size_m[2])
    base = replace(base, box_size_m=size, box_x_m=x)  # validates size and x

    def run_at(height_m: float) -> BoxRun:
        with BoxWorld(replace(base, box_centre_height_m=height_m)) as world:
            return world.execute(angles, rate_hz)

    found = _search(run_at, estimate["box_centre_height_m"], 0.5 * base.box_size_m[2],
                    candidates)
    return _effect(HeightResult, estimate, estimate["box_centre_height_m"], found)
