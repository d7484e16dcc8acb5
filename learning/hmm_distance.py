"""Distances between HMMs: the Bhattacharyya distance of Gaussians summed over states
(thesis §5.2.3, Eqs. 5.1–5.3), in nats.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from learning.hmm import LeftToRightHMM, MimesisError, check_same_shape

__all__ = ["bhattacharyya_gaussian", "distance_matrix", "hmm_distance"]


def _bd_batch(mu_p: np.ndarray, cov_p: np.ndarray, mu_q: np.ndarray,
              cov_q: np.ndarray) -> np.ndarray:
    """Eq. 5.1 over a batch: means (..., D), covariances (..., D, D) → (...)."""
    s = 0.5 * (cov_p + cov_q)
    diff = mu_p - mu_q
    sign_s, logdet_s = np.linalg.slogdet(s)
    sign_p, logdet_p = np.linalg.slogdet(cov_p)
    sign_q, logdet_q = np.linalg.slogdet(cov_q)
    if (np.asarray(sign_p) <= 0).any() or (np.asarray(sign_q) <= 0).any() \
            or (np.asarray(sign_s) <= 0).any():
        raise MimesisError("Bhattacharyya distance: expected positive-definite covariances, "
                           "found a determinant ≤ 0")
    maha = np.einsum("...d,...d->...", diff, np.linalg.solve(s, diff[..., None])[..., 0])
    out: np.ndarray = maha / 8.0 + 0.5 * (logdet_s - 0.5 * (logdet_p + logdet_q))
    return out


def bhattacharyya_gaussian(mu_p: Any, cov_p: Any, mu_q: Any, cov_q: Any) -> float:
    """Bhattacharyya distance −log ∫ √(p q) dx between two Gaussians (Eq. 5.1), nats.

    ``mu_p``, ``mu_q`` (D,); ``cov_p``, ``cov_q`` (D, D) positive definite (scalars for
    D = 1). Computed with ``slogdet`` and ``solve``; never negative.
    """
    mp, mq = np.atleast_1d(np.asarray(mu_p, dtype=float)), np.atleast_1d(
        np.asarray(mu_q, dtype=float))
    cp, cq = np.atleast_2d(np.asarray(cov_p, dtype=float)), np.atleast_2d(
        np.asarray(cov_q, dtype=float))
    d = mp.shape[0]
    if mp.shape != (d,) or mq.shape != (d,) or cp.shape != (d, d) or cq.shape != (d, d):
        raise MimesisError(f"expected means ({d},) and covariances ({d}, {d}), found "
                           f"{mp.shape}, {mq.shape}, {cp.shape}, {cq.shape}")
    return max(float(_bd_batch(mp, cp, mq, cq)), 0.0)


def hmm_distance(a: LeftToRightHMM, b: LeftToRightHMM) -> float:
    """DB(a, b) = Σ_i √BD(state i of a, state i of b) (Eq. 5.3); both must have the same
    number of states and features."""
    check_same_shape([a, b])
    bd = _bd_batch(a.means_, a.covars_, b.means_, b.covars_)
    return float(np.sqrt(np.maximum(bd, 0.0)).sum())


def distance_matrix(hmms: Sequence[LeftToRightHMM]) -> np.ndarray:
    """Symmetric (M, M) matrix of :func:`hmm_distance` with a zero diagonal."""
    hmms = list(hmms)
    if not hmms:
        raise MimesisError("hmms: expected at least one HMM, found none")
    check_same_shape(hmms)
    m = len(hmms)
    out = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1, m):
            out[i, j] = out[j, i] = hmm_distance(hmms[i], hmms[j])
    return out
