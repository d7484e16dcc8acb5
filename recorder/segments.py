"""Turning cycles: where the total grip force says the hand holds the cap.

Times in s on the common clock, forces in N.
"""

from __future__ import annotations

import numpy as np

from recorder.alignment import AlignParams, Segment

__all__ = ["contact_intervals", "cycle_segments"]


def contact_intervals(t_s: np.ndarray, grip_n: np.ndarray, params: AlignParams,
                      lo_s: float, hi_s: float) -> list[tuple[float, float]]:
    """Intervals in [lo_s, hi_s] where grip force holds, merged and pruned.

    Hysteresis: a contact needs the force to reach ``grip_on_n``; it runs from the first
    sample at or above ``grip_off_n`` before that to the first sample below it after. Both
    thresholds (N) count from the idle level, the 10th percentile of ``grip_n`` in the window.
    Returns (start_s, end_s) pairs; contacts closer than ``merge_s`` merge, and those shorter
    than ``min_cycle_s`` are dropped.
    """
    inside = (t_s >= lo_s) & (t_s <= hi_s) & np.isfinite(grip_n)
    idle = float(np.percentile(grip_n[inside], 10)) if inside.any() else 0.0
    g = np.where(inside, grip_n - idle, 0.0)
    state = False
    runs: list[list[float]] = []
    on, off = params.grip_on_n, params.grip_off_n
    # Hysteresis is sequential by nature; the loop runs only over threshold crossings.
    crossings = np.flatnonzero((g[1:] >= on) != (g[:-1] >= on)) + 1
    crossings = np.union1d(crossings, np.flatnonzero((g[1:] < off) != (g[:-1] < off)) + 1)
    below = np.flatnonzero(g < off)
    for k in crossings:
        if not state and g[k] >= on:
            # Contact starts where the force left the idle band, not where it crossed ``on``.
            j = np.searchsorted(below, k) - 1
            start = int(below[j]) + 1 if j >= 0 else int(k)
            runs.append([float(t_s[start]), float(t_s[k])])
            state = True
        elif state and g[k] < off:
            runs[-1][1] = float(t_s[k])
            state = False
    if state:
        runs[-1][1] = float(t_s[np.flatnonzero(inside)[-1]])
    merged: list[list[float]] = []
    for r in runs:
        if merged and r[0] - merged[-1][1] < params.merge_s:
            merged[-1][1] = r[1]
        else:
            merged.append(r)
    return [(a, b) for a, b in merged if b - a >= params.min_cycle_s]



def cycle_segments(t_s: np.ndarray, grip_n: np.ndarray, params: AlignParams, lo_s: float,
                   hi_s: float, setup: str, trial: int) -> list[Segment]:
    """The turning cycles in [lo_s, hi_s], labelled ``<setup>_<k>``; phase I is cycle 1."""
    intervals = contact_intervals(t_s, grip_n, params, lo_s, hi_s)
    return [
        Segment(label=f"{setup}_{k}", setup=setup, trial=trial, cycle=k,
                phase="I" if k == 1 else "II", start_s=a, end_s=b)
        for k, (a, b) in enumerate(intervals, start=1)
    ]
