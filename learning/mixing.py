"""New proto-symbols mixed from labelled ones (thesis §5.2.3, Eqs. 5.5–5.11)."""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np

from learning.hmm import (
    SUM_TOL,
    LeftToRightHMM,
    MimesisError,
    MimesisWarning,
    banded_transitions,
    check_same_shape,
)

__all__ = ["MimesisExtrapolationWarning", "mix"]


class MimesisExtrapolationWarning(MimesisWarning):
    """A mix with negative coefficients: outside the demonstrations, feasibility unknown."""


def mix(
    hmms: Sequence[LeftToRightHMM],
    coefficients: Sequence[float],
    *,
    allow_extrapolation: bool = False,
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
    covars = np.einsum("j,jnde->nde", c**2, np.stack([h.covars_ for h in hmms]))  # Eq. 5.11
    try:
        np.linalg.cholesky(covars)
    except np.linalg.LinAlgError as exc:
        raise MimesisError("the mixed covariances are not positive definite; check the "
                           "coefficients") from exc
    return LeftToRightHMM.from_parameters(means, covars, transmat,
                                          last_state_frames=float(s_hat[-1]))
