"""Synchronisation taps in one channel: pulse candidates, plausible triples, sub-sample times.

Thesis §4.3.1: each of the three taps is a short pulse in every channel. Candidates come from a
morphological top-hat on a uniform grid; each is timed on the raw samples by a raised-cosine
pulse on a linear baseline (docs/recorder.md tells why).

Arrays in, arrays out: times are seconds on the channel's own clock.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import white_tophat
from scipy.optimize import least_squares
from scipy.signal import find_peaks

__all__ = [
    "Pulse",
    "PulseSpec",
    "find_triples",
    "fit_pulse",
    "pulse_candidates",
    "pulse_sigmas",
    "pulse_times",
    "raised_cosine",
]

MIN_SAMPLES_IN_PULSE = 3


@dataclass(frozen=True)
class PulseSpec:
    """What a tap looks like in one signal; times in s.

    ``width_s`` bounds the pulse's full width (raised cosine support); ``spacing_s`` bounds
    the interval between consecutive taps; a candidate must stand ``min_snr`` noise σ above
    the top-hat baseline and reach ``min_relative`` of the strongest candidate in the window.
    """

    width_s: tuple[float, float]
    spacing_s: tuple[float, float] = (0.2, 1.0)
    min_snr: float = 6.0
    min_relative: float = 0.2


@dataclass(frozen=True)
class Pulse:
    """One fitted pulse: centre and its 1-σ uncertainty (s, channel clock), full width (s),
    amplitude (signal units) and the rms residual of the fit (signal units)."""

    time_s: float
    sigma_s: float
    width_s: float
    amplitude: float
    residual: float


def pulse_times(pulses: list[Pulse]) -> np.ndarray:
    """(n,) the pulses' centres, s."""
    return np.array([p.time_s for p in pulses])


def pulse_sigmas(pulses: list[Pulse]) -> np.ndarray:
    """(n,) the 1-σ of the pulses' centres, s."""
    return np.array([p.sigma_s for p in pulses])


def raised_cosine(t: np.ndarray, centre: float, width: float, amp: float) -> np.ndarray:
    """A raised-cosine pulse of full width ``width`` peaking ``amp`` at ``centre``."""
    x = (t - centre) / width
    return np.where(np.abs(x) < 0.5, amp * 0.5 * (1.0 + np.cos(2.0 * np.pi * x)), 0.0)


def pulse_candidates(
    t_s: np.ndarray, x: np.ndarray, spec: PulseSpec
) -> tuple[np.ndarray, np.ndarray, float]:
    """Peaks that look like taps in ``x`` (pulses pointing up) sampled at ``t_s``.

    Returns their approximate times (s), top-hat heights (signal units) and the noise σ.
    """
    finite = np.isfinite(x)
    t_s, x = t_s[finite], x[finite]
    if len(t_s) < 8:
        return np.empty(0), np.empty(0), float("nan")
    dt = float(np.median(np.diff(t_s)))
    if not dt > 0:  # most samples share a time: no uniform grid to look on
        return np.empty(0), np.empty(0), float("nan")
    grid = np.arange(t_s[0], t_s[-1], dt)
    xg = np.interp(grid, t_s, x)
    # Matched smoothing by the narrowest tap shape lifts pulses out of white noise.
    n_k = max(1, int(round(spec.width_s[0] / dt)))
    kernel = raised_cosine(np.arange(-n_k, n_k + 1) * dt, 0.0, spec.width_s[0], 1.0)
    kernel = kernel / kernel.sum() if kernel.sum() > 0 else np.ones(1)
    smooth = np.convolve(xg, kernel, mode="same")
    # An opening wider than the widest tap keeps slow content exactly, so the top-hat is the
    # pulses alone.
    size = max(3, int(np.ceil(2.5 * spec.width_s[1] / dt)))
    hat = white_tophat(smooth, size=size)
    raw_noise = 1.4826 * float(np.median(np.abs(np.diff(xg)))) / np.sqrt(2.0)
    noise = max(raw_noise * float(np.sqrt(np.sum(kernel**2))), 1e-12)
    peaks, props = find_peaks(
        hat,
        height=spec.min_snr * noise,
        distance=max(1, int(0.8 * spec.spacing_s[0] / dt)),
    )
    heights = props["peak_heights"]
    if len(peaks):
        keep = heights >= spec.min_relative * heights.max()
        peaks, heights = peaks[keep], heights[keep]
    return grid[peaks], heights, noise


def find_triples(
    times_s: np.ndarray, heights: np.ndarray, spec: PulseSpec
) -> list[tuple[int, int, int]]:
    """Index triples of consecutive candidates spaced like taps, in time order.

    A triple's pulses must be within a factor of four in height, and no other candidate of
    comparable height may fall within the longest spacing before or after it.
    """
    lo, hi = spec.spacing_s
    out = []
    for i in range(len(times_s) - 2):
        gaps = np.diff(times_s[i : i + 3])
        h = heights[i : i + 3]
        if not ((gaps >= lo) & (gaps <= hi)).all() or h.min() < 0.25 * h.max():
            continue
        near = (np.abs(times_s - times_s[i]) <= hi) | (np.abs(times_s - times_s[i + 2]) <= hi)
        near[i : i + 3] = False
        if (heights[near] >= 0.5 * h.min()).any():
            continue
        out.append((i, i + 1, i + 2))
    return out


def fit_pulse(
    t_s: np.ndarray, x: np.ndarray, centre_s: float, spec: PulseSpec
) -> Pulse | None:
    """Time one pulse near ``centre_s`` by least squares on the raw samples.

    Model: raised cosine (centre, width, amplitude) on a linear baseline, fitted over the
    widest pulse's support plus margin. None when the fit does not converge to a pulse of
    plausible width near ``centre_s``.
    """
    w_lo, w_hi = spec.width_s
    half = 0.5 * w_hi + 0.5 * w_lo
    sel = np.flatnonzero((np.abs(t_s - centre_s) <= half) & np.isfinite(x))
    if len(sel) < 5:
        return None
    ts = t_s[sel] - centre_s  # centred, so the parameters are well scaled
    xs = x[sel]
    base0 = float(np.median(np.concatenate([xs[:2], xs[-2:]])))
    amp0 = float(xs.max() - base0)
    if amp0 <= 0:
        return None

    def residual(p: np.ndarray) -> np.ndarray:
        c, w, a, b0, b1 = p
        return raised_cosine(ts, c, w, a) + b0 + b1 * ts - xs

    def jacobian(p: np.ndarray) -> np.ndarray:
        c, w, a = p[:3]
        x = (ts - c) / w
        inside = np.abs(x) < 0.5
        sin = np.where(inside, np.sin(2.0 * np.pi * x), 0.0)
        jac = np.empty((len(ts), 5))
        jac[:, 0] = a * np.pi * sin / w
        jac[:, 1] = a * np.pi * sin * x / w
        jac[:, 2] = np.where(inside, 0.5 * (1.0 + np.cos(2.0 * np.pi * x)), 0.0)
        jac[:, 3] = 1.0
        jac[:, 4] = ts
        return jac

    w0 = 0.5 * (w_lo + w_hi)
    p0 = np.array([ts[np.argmax(xs)], w0, amp0, base0, 0.0])
    scale = [0.1 * w0, 0.25 * w0, amp0, amp0, amp0 / w0]
    # Unbounded Levenberg-Marquardt (MINPACK), faster than the bounded trust-region solver;
    # implausible results are rejected below instead.
    try:
        fit = least_squares(residual, p0, jac=jacobian, method="lm", x_scale=scale)
    except ValueError:
        return None
    c, w, a = fit.x[:3]
    if not fit.success or a <= 0 or abs(c) > 0.5 * w_hi or not 0.5 * w_lo <= w <= 2.0 * w_hi:
        return None
    # A pulse must rest on enough samples to be a shape, not an exact fit to a few points
    # (which would claim a zero timing error).
    inside = int(np.count_nonzero(np.abs(ts - c) < 0.5 * w))
    if inside < MIN_SAMPLES_IN_PULSE or len(xs) - len(p0) < MIN_SAMPLES_IN_PULSE:
        return None
    dof = len(xs) - len(p0)
    rms = float(np.sqrt(np.sum(fit.fun**2) / dof))
    sigma = _centre_sigma(fit.jac, rms)
    return Pulse(
        time_s=float(centre_s + c), sigma_s=sigma, width_s=float(w), amplitude=float(a),
        residual=rms,
    )


def _centre_sigma(jac: np.ndarray, rms: float) -> float:
    """1-σ of the centre from the Gauss-Newton covariance; inf when it is singular."""
    try:
        cov = np.linalg.inv(jac.T @ jac) * rms**2
    except np.linalg.LinAlgError:
        return float("inf")
    return float(np.sqrt(max(cov[0, 0], 0.0)))
