"""Motions generated from an HMM by the averaging method (thesis §5.2.4, Eq. 5.12)."""

from __future__ import annotations

import numpy as np

from learning.base import Integral, Interval
from learning.hmm import LeftToRightHMM, MimesisError

__all__ = ["generate", "generate_frames"]

_N_SAMPLES = Interval(Integral, 1, None)


def generate_frames(hmm: LeftToRightHMM) -> float:
    """Expected number of frames of a generated motion, Σ_i s_i (Eq. 5.5 with the last
    state's ``last_state_frames_``); divide by the recording rate for seconds. The length
    of :func:`generate`'s output is a sample estimate of it."""
    return float(hmm.expected_durations().sum())


def generate(
    hmm: LeftToRightHMM,
    *,
    n_samples: int = 100,
    random_state: int | np.random.Generator | None = None,
    max_frames: int = 100_000,
) -> np.ndarray:
    """Motion (T_avg, D) from an HMM by the averaging method (§5.2.4, Eq. 5.12).

    Each of ``n_samples`` paths starts in state 0 and moves left to right; a state's stay is
    geometric with mean 1/(1 − a_ii) frames (at least one frame per state), and the absorbing
    last state's stay is geometric with mean ``last_state_frames_`` (the expected duration
    seen in training: the thesis stops on reaching it, so its stay is otherwise undefined).
    Each frame is drawn from its state's Gaussian. Every sample k of T_k frames is
    time-normalised to T_avg = round(mean T_k) frames by linear interpolation, θ̄_k(t) =
    θ_k(t (T_k − 1)/(T_avg − 1)) (Eq. 5.12 on frame indices, first and last frames aligned),
    and the samples are averaged. A :class:`MimesisError` is raised if a sample would exceed
    ``max_frames``.
    """
    hmm.check_is_fitted()
    if not _N_SAMPLES.is_satisfied_by(n_samples):
        raise MimesisError(f"n_samples must be {_N_SAMPLES}, got {n_samples!r}")
    rng = np.random.default_rng(random_state)
    n, d = hmm.means_.shape
    expected = generate_frames(hmm)
    if expected > max_frames:
        raise MimesisError(f"expected motion length {expected:.0f} frames exceeds max_frames "
                           f"= {max_frames}; raise max_frames")
    stay = 1.0 / hmm.expected_durations()                  # geometric success probabilities
    durations = rng.geometric(np.minimum(stay, 1.0), size=(n_samples, n))   # (S, N) ≥ 1
    lengths = durations.sum(axis=1)                        # T_k
    if lengths.max() > max_frames:
        raise MimesisError(f"a sampled motion has {lengths.max()} frames, more than "
                           f"max_frames = {max_frames}; raise max_frames")
    # All samples' frames in one flat array, sample after sample.
    states = np.repeat(np.tile(np.arange(n), n_samples), durations.ravel())
    chol = np.linalg.cholesky(hmm.covars_)
    z = rng.standard_normal((len(states), d, 1))
    frames = hmm.means_[states] + np.matmul(chol[states], z)[..., 0]
    starts = np.concatenate(([0], np.cumsum(lengths)[:-1]))
    t_avg = max(int(round(float(lengths.mean()))), 1)
    # Eq. 5.12: output frame t of sample k reads sample k at u = t (T_k − 1)/(T_avg − 1).
    frac = np.linspace(0.0, 1.0, t_avg) if t_avg > 1 else np.zeros(1)
    u = frac[None, :] * (lengths[:, None] - 1)
    lo = np.floor(u).astype(int)
    hi = np.minimum(lo + 1, lengths[:, None] - 1)
    w = (u - lo)[..., None]
    base = starts[:, None]
    samples = (1.0 - w) * frames[base + lo] + w * frames[base + hi]     # (S, T_avg, D)
    out: np.ndarray = samples.mean(axis=0)
    return out
