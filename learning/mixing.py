"""New proto-symbols mixed from labelled ones (thesis §5.2.3, Eqs. 5.5–5.11)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from learning.errors import ParameterError
from learning.hmm import (
    SUM_TOL,
    LeftToRightHMM,
    MimesisError,
    MimesisWarning,
    banded_transitions,
    check_same_shape,
)

__all__ = ["MimesisExtrapolationWarning", "MixingCoordinates", "mix"]


class MimesisExtrapolationWarning(MimesisWarning):
    """A mix with negative coefficients: outside the demonstrations, feasibility unknown."""


class MixingCoordinates(Protocol):
    """Coordinates other than the HMMs' outputs in which Eq. 5.10 mixes the states' means,
    e.g. the palm positions of a motion of arm angles
    (:class:`learning.arm_kinematics.PalmCoordinates`)."""

    def forward(self, means: np.ndarray) -> np.ndarray:
        """Means (N, D) in the HMMs' output space → points (N, K) in these coordinates."""
        ...

    def inverse(self, points: np.ndarray, near: np.ndarray) -> np.ndarray:
        """Points (N, K) → means (N, D): where several fit, the ones nearest ``near``."""
        ...


def mix(
    hmms: Sequence[LeftToRightHMM],
    coefficients: Sequence[float],
    *,
    allow_extrapolation: bool = False,
    coordinates: MixingCoordinates | None = None,
) -> LeftToRightHMM:
    """A new proto-symbol from m HMMs with mixing coefficients c_j (Eqs. 5.5–5.11).

    Per state: expected durations ŝ_i = Σ c_j s_i^(j) (Eq. 5.6, the last state's from
    ``last_state_frames_``), which must be ≥ 1 (Eq. 5.8); â_ii = (ŝ_i − 1)/ŝ_i (Eq. 5.7),
    â_i,i+1 = 1 − â_ii, the last state stays absorbing; μ̂_i = Σ c_j μ_i^(j) (Eq. 5.10);
    Σ̂_i = Σ c_j² Σ_i^(j) (Eq. 5.11 for full matrices: the covariance of a weighted sum of
    independent outputs, so a 50/50 mix is narrower than either).

    ``coefficients`` (m,) must sum to 1 (±1e-6) and be ≥ 0 unless ``allow_extrapolation``,
    in which case a :class:`MimesisExtrapolationWarning` says feasibility (e.g. joint limits)
    is no longer guaranteed by the demonstrations (§5.2.3).

    With ``coordinates``, Eq. 5.10 is taken there: μ̂_i = inverse(Σ c_j forward(μ_i^(j))),
    nearest Σ c_j μ_i^(j). For arm angles mixed in palm positions, two primitives that hold
    the palms 25 cm apart give a mixture that holds them 25 cm apart, which the angles'
    average does not (the FK is not linear). A single non-zero coefficient returns that
    HMM's means unchanged; the covariances stay Eq. 5.11 in the output space.
    """
    hmms = list(hmms)
    c = np.asarray(coefficients, dtype=float).reshape(-1)
    if not hmms or len(c) != len(hmms):
        raise MimesisError(f"expected one coefficient per HMM, found {len(c)} coefficients for "
                           f"{len(hmms)} HMMs")
    if not np.isfinite(c).all():
        raise MimesisError(f"coefficients: expected finite numbers, found {c.tolist()}")
    total = float(c.sum())
    if abs(total - 1.0) > SUM_TOL:
        raise MimesisError(f"coefficients: expected a sum of 1, found {total:.9g}")
    if (c < 0).any():
        if not allow_extrapolation:
            raise MimesisError(f"coefficients: expected all ≥ 0, found {c.tolist()}; pass "
                               "allow_extrapolation=True to extrapolate")
        warnings.warn(f"extrapolating with coefficients {c.tolist()}: the new motion lies "
                      "outside the demonstrations and its feasibility (joint limits, "
                      "singularities) is not guaranteed (§5.2.3)",
                      MimesisExtrapolationWarning, stacklevel=2)
    n, _ = check_same_shape(hmms)
    durations = np.stack([h.expected_durations() for h in hmms])   # (m, N)
    s_hat = c @ durations                                          # Eq. 5.6 (and 5.8)
    bad = np.flatnonzero(~(s_hat >= 1.0))
    if len(bad):
        i = int(bad[0])
        raise MimesisError(f"state {i}: Σ_j c_j/(1 − a_ii^j) = {s_hat[i]:.6g} < 1 (Eq. 5.8); "
                           "these coefficients give no feasible duration")
    a_ii = (s_hat[:-1] - 1.0) / s_hat[:-1]                          # Eq. 5.7
    transmat = banded_transitions(np.append(a_ii, 1.0))
    means = np.einsum("j,jnd->nd", c, np.stack([h.means_ for h in hmms]))       # Eq. 5.10
    if coordinates is not None and np.count_nonzero(c) > 1:
        means = _mix_in(coordinates, hmms, c, means)
    covars = np.einsum("j,jnde->nde", c**2, np.stack([h.covars_ for h in hmms]))  # Eq. 5.11
    try:
        np.linalg.cholesky(covars)
    except np.linalg.LinAlgError as exc:
        raise MimesisError("the mixed covariances are not positive definite; check the "
                           "coefficients") from exc
    return LeftToRightHMM.from_parameters(means, covars, transmat,
                                          last_state_frames=float(s_hat[-1]))


def _mix_in(coordinates: MixingCoordinates, hmms: Sequence[LeftToRightHMM], c: np.ndarray,
            near: np.ndarray) -> np.ndarray:
    """Eq. 5.10 in ``coordinates``: the means (N, D) whose points are Σ c_j of the HMMs'."""
    points = [np.asarray(coordinates.forward(h.means_), dtype=float) for h in hmms]
    if len({p.shape for p in points}) > 1 or points[0].ndim != 2 \
            or len(points[0]) != len(near):
        raise MimesisError(f"coordinates.forward: expected one (N, K) array per HMM with N = "
                           f"{len(near)}, found shapes {sorted({p.shape for p in points})}")
    try:
        means = np.asarray(coordinates.inverse(np.einsum("j,jnk->nk", c, np.stack(points)),
                                               near), dtype=float)
    except ParameterError as exc:
        raise MimesisError(f"no means reach these coefficients' mixture (rows are states): "
                           f"{exc}") from None
    if means.shape != near.shape or not np.isfinite(means).all():
        raise MimesisError(f"coordinates.inverse: expected finite means {near.shape}, found "
                           f"shape {means.shape}")
    return means
