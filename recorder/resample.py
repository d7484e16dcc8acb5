"""Resampling onto the 100 Hz common clock, zero-phase filtering, and rotation helpers.

Arrays in, arrays out; times in s on the common clock. A grid point inside a source gap
longer than ``max_gap_samples`` source periods is NaN (and invalid); nothing is ever filled
in where the source has no data.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, sosfiltfilt

from recorder.quaternion import quat_mul

__all__ = [
    "RATE_HZ",
    "cap_angle",
    "gap_runs",
    "grid_over",
    "lowpass",
    "resample_linear",
    "resample_rotation",
    "sign_continuity",
    "slerp",
]

RATE_HZ = 100.0


def grid_over(spans: list[tuple[float, float]]) -> np.ndarray:
    """The 100 Hz grid (s, multiples of 10 ms) covering every (start, end) span."""
    lo = min(s for s, _ in spans)
    hi = max(e for _, e in spans)
    k0, k1 = int(np.ceil(lo * RATE_HZ)), int(np.floor(hi * RATE_HZ))
    return np.arange(k0, k1 + 1) / RATE_HZ


def _bracket(t_src: np.ndarray, grid: np.ndarray, max_gap_samples: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left index, fraction and validity of each grid point between source samples."""
    period = float(np.median(np.diff(t_src))) if len(t_src) > 1 else np.inf
    i = np.clip(np.searchsorted(t_src, grid, side="right") - 1, 0, len(t_src) - 2)
    span = t_src[i + 1] - t_src[i]
    frac = np.where(span > 0, (grid - t_src[i]) / np.where(span > 0, span, 1.0), 0.0)
    on_sample = (np.abs(grid - t_src[i]) < 1e-6) | (np.abs(grid - t_src[i + 1]) < 1e-6)
    valid = (grid >= t_src[0]) & (grid <= t_src[-1]) & (
        (span <= max_gap_samples * period) | on_sample)
    return i, np.clip(frac, 0.0, 1.0), valid


def resample_linear(t_src: np.ndarray, values: np.ndarray, grid: np.ndarray,
                    max_gap_samples: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of (n, ...) ``values`` at ``grid``; NaN (and False) in gaps."""
    i, frac, valid = _bracket(t_src, grid, max_gap_samples)
    shape = (-1,) + (1,) * (values.ndim - 1)
    out = values[i] + frac.reshape(shape) * (values[i + 1] - values[i])
    out = np.asarray(out, dtype=np.float64)
    out[~valid] = np.nan
    return out, valid


def slerp(q0: np.ndarray, q1: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Spherical interpolation between unit quaternions (n, 4) xyzw, the short way round."""
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    small = theta < 1e-6
    sin = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1.0 - frac, np.sin((1.0 - frac) * theta) / sin)
    w1 = np.where(small, frac, np.sin(frac * theta) / sin)
    out = w0[:, None] * q0 + w1[:, None] * q1
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def resample_rotation(t_src: np.ndarray, q: np.ndarray, grid: np.ndarray,
                      max_gap_samples: float) -> tuple[np.ndarray, np.ndarray]:
    """Slerp of unit quaternions (n, 4) xyzw at ``grid``; NaN in gaps."""
    i, frac, valid = _bracket(t_src, grid, max_gap_samples)
    out = slerp(q[i], q[i + 1], frac)
    out[~valid] = np.nan
    return out, valid


def lowpass(x: np.ndarray, valid: np.ndarray, cutoff_hz: float, order: int) -> np.ndarray:
    """Zero-phase Butterworth low-pass along axis 0 of ``x`` (n, ...) sampled at 100 Hz;
    invalid or NaN samples stay NaN.

    Each column's holes are bridged linearly for the filter only, then put back as NaN; no
    value inside a hole is ever output. Too short an ``x`` comes back unfiltered.
    """
    sos = butter(order, cutoff_hz, fs=RATE_HZ, output="sos")
    n = len(x)
    # Rows of a C-contiguous (columns, samples) array: scipy filters the last axis in place
    # of copying through moveaxis.
    cols = np.array(np.asarray(x, dtype=np.float64).reshape(n, -1).T, order="C")
    ok = np.isfinite(cols) & np.asarray(valid, dtype=bool)[None, :]
    if n < 3 * (2 * order + 1) + 1:
        return cols.T.reshape(x.shape)  # too short to filter
    usable = ok.any(axis=1)
    # Columns with the same holes (all of a stream's, usually) are bridged together.
    groups: dict[bytes, list[int]] = {}
    for k in np.flatnonzero(usable & ~ok.all(axis=1)):
        groups.setdefault(np.packbits(ok[k]).tobytes(), []).append(int(k))
    for members in groups.values():
        _bridge(cols, members, ok[members[0]])
    if usable.all():
        cols = sosfiltfilt(sos, cols, axis=-1)
    elif usable.any():
        cols[usable] = sosfiltfilt(sos, cols[usable], axis=-1)
    cols[~ok] = np.nan
    return np.ascontiguousarray(cols.T).reshape(x.shape)


def _bridge(cols: np.ndarray, members: list[int], good: np.ndarray) -> None:
    """Fill ``cols[members]`` where not ``good`` by linear interpolation between good samples."""
    idx = np.arange(good.size)
    g = np.flatnonzero(good)
    bad = np.flatnonzero(~good)
    right = np.searchsorted(g, bad)  # first good sample after each hole sample
    lo = g[np.clip(right - 1, 0, len(g) - 1)]
    hi = g[np.clip(right, 0, len(g) - 1)]
    span = np.where(hi > lo, hi - lo, 1)
    frac = np.clip((idx[bad] - lo) / span, 0.0, 1.0)
    block = cols[members]
    block[:, bad] = block[:, lo] + frac * (block[:, hi] - block[:, lo])
    cols[members] = block


def gap_runs(grid: np.ndarray, valid: np.ndarray) -> list[tuple[float, float]]:
    edges = np.flatnonzero(np.diff(np.concatenate([[1], valid.astype(np.int8), [1]])))
    return [(float(grid[a]), float(grid[b - 1])) for a, b in zip(edges[::2], edges[1::2],
                                                                 strict=True)]


def cap_angle(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Accumulated rotation about ``axis`` since the first sample, rad (unwrapped twist)."""
    q0_conj = q[0] * np.array([-1.0, -1.0, -1.0, 1.0])
    rel = quat_mul(np.broadcast_to(q0_conj, q.shape), q)
    twist = 2.0 * np.arctan2(rel[:, :3] @ axis, rel[:, 3])
    return np.unwrap(twist, period=2.0 * np.pi)


def sign_continuity(q: np.ndarray) -> np.ndarray:
    """±1 per quaternion (n, 4) so that consecutive ones lie on the same hemisphere."""
    if len(q) < 2:
        return np.ones(len(q))
    step = np.sign(np.sum(q[1:] * q[:-1], axis=1))
    step[step == 0] = 1.0
    return np.concatenate([[1.0], np.cumprod(step)])
