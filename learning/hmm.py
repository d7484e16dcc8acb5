"""Left-to-right continuous HMMs, the motion primitives of the mimesis model (thesis §5.2.2).

A primitive is encoded by a :class:`LeftToRightHMM`: N states in a chain, each with one
Gaussian output (full covariance), fitted by Baum–Welch (hmmlearn, scaling implementation)
from equal-segment initial values; the start vector and the zeros of the banded transition
matrix stay fixed. Distances between HMMs are :mod:`learning.hmm_distance`, the proto-symbol
space :mod:`learning.protosymbols`, mixing :mod:`learning.mixing`, generation
:mod:`learning.generation`, the number of states :func:`learning.model_selection.select_n_states`.

Units: sequences are frames at the recording rate, each row one observation in the caller's
units (e.g. joint angles in rad); durations are in frames; ``min_covar`` is in those units
squared. Log-likelihoods are natural logs of densities in those units.

Example
-------
>>> rng = np.random.default_rng(0)
>>> t = np.linspace(0, 1, 120)[:, None]
>>> seqs = [np.c_[np.sin(3 * t), t] + 0.02 * rng.normal(size=(120, 2)) for _ in range(6)]
>>> hmm = LeftToRightHMM(n_states=5).fit(seqs)
>>> hmm.means_.shape
(5, 2)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np
from hmmlearn.hmm import GaussianHMM
from sklearn.exceptions import ConvergenceWarning
from threadpoolctl import threadpool_limits

from learning.base import (
    Constraint,
    Estimator,
    Integral,
    Interval,
    Options,
    Real,
    check_rows,
    require_arrays,
)
from learning.errors import ParameterError
from learning.gmm import SEED

__all__ = [
    "SUM_TOL",
    "LeftToRightHMM",
    "MimesisError",
    "MimesisWarning",
    "banded_transitions",
    "check_same_shape",
    "check_sequence",
    "check_sequences",
]

# A state whose expected occupancy over all training sequences falls below one frame has no
# data to re-estimate its output (0/0 means), and one never left (e.g. only reached on the
# last frame) gets a zero transition row (hmmlearn #285); like HTK's HERest, which skips
# models below a minimum occupancy, such a state keeps its previous values.
_MIN_OCCUPANCY = 1.0
#: Tolerance on probabilities and mixing coefficients that must sum to 1.
SUM_TOL = 1e-6


class MimesisError(ParameterError):
    """Root of the mimesis model's errors: bad input, an infeasible mix, a failed fit."""


class MimesisWarning(UserWarning):
    """Something the mimesis model repaired or could not guarantee."""


def check_sequence(seq: Any, n_features: int | None, name: str) -> np.ndarray:
    """One sequence as a finite float (n_frames, n_features) array; else MimesisError."""
    return check_rows(seq, n_features, name, rows="frames", columns="features",
                      error=MimesisError)


def check_sequences(sequences: Any, min_frames: int) -> list[np.ndarray]:
    """A list of sequences with the same features, each ≥ ``min_frames`` frames long."""
    if isinstance(sequences, np.ndarray) and sequences.ndim == 2:
        raise MimesisError("sequences: expected a list of (n_frames, n_features) arrays, found "
                           "one 2-D array; wrap it in a list")
    seqs = list(sequences)
    if not seqs:
        raise MimesisError("sequences: expected at least one sequence, found none")
    first = check_sequence(seqs[0], None, "sequences[0]")
    out = [first] + [check_sequence(s, first.shape[1], f"sequences[{i}]")
                     for i, s in enumerate(seqs[1:], start=1)]
    short = [i for i, s in enumerate(out) if len(s) < min_frames]
    if short:
        raise MimesisError(f"sequences[{short[0]}]: expected at least {min_frames} frames (one "
                           f"per state), found {len(out[short[0]])}; use fewer states")
    return out


def _band_mask(n: int) -> np.ndarray:
    """True where a left-to-right transition may be non-zero: a_ii and a_i,i+1."""
    idx = np.arange(n)
    mask = np.zeros((n, n), dtype=bool)
    mask[idx, idx] = True
    mask[idx[:-1], idx[:-1] + 1] = True
    return mask


def _check_positive_definite(cov: np.ndarray, what: str) -> None:
    sym = np.allclose(cov, np.swapaxes(cov, -1, -2), rtol=1e-8, atol=1e-12)
    try:
        np.linalg.cholesky(cov)
    except np.linalg.LinAlgError:
        sym = False
    if not sym:
        raise MimesisError(f"{what}: expected symmetric positive-definite covariances, found "
                           "one that is not")


class _BandedGaussianHMM(GaussianHMM):
    """hmmlearn's GaussianHMM with a covariance floor after every M-step and HTK-style repair
    of states that received (almost) no data or were never left."""

    _covars_: np.ndarray
    repaired_states_: set[int]

    def _do_mstep(self, stats: dict[str, np.ndarray]) -> None:
        old = (self.transmat_.copy(), self.means_.copy(), self._covars_.copy())
        super()._do_mstep(stats)
        d = self.n_features
        floor = np.eye(d) if self.covariance_type == "full" else np.ones(d)
        self._covars_ = self._covars_ + self.min_covar * floor
        # hmmlearn #285: a state never left gets a zero transition row, a state with no data
        # 0/0 means; both keep their previous values.
        no_exit = ~np.isclose(self.transmat_.sum(axis=1), 1.0)
        self.transmat_[no_exit] = old[0][no_exit]
        no_data = stats["post"] < _MIN_OCCUPANCY
        self.means_[no_data] = old[1][no_data]
        self._covars_[no_data] = old[2][no_data]
        self.repaired_states_.update(np.flatnonzero(no_exit | no_data).tolist())


def _segment_ids(n_frames: int, n_states: int) -> np.ndarray:
    """State of each frame under equal-length segmentation."""
    return (np.arange(n_frames) * n_states) // n_frames


class LeftToRightHMM(Estimator):
    """Left-to-right continuous HMM with one Gaussian per state (thesis §5.2.2).

    State i may stay (a_ii) or move to i+1 (a_i,i+1); the last state is absorbing; every
    path starts in state 0. Initial means and covariances come from cutting every sequence
    into ``n_states`` equal segments, the self-transitions from the mean segment length;
    Baum–Welch then re-estimates transitions, means and covariances ("tmc"), never the
    start vector, and the zeros of the transition matrix stay exactly zero (checked).

    Parameters
    ----------
    n_states : int
        Number of states N (≥ 1).
    n_iter : int
        Most Baum–Welch iterations.
    tol : float
        Convergence threshold on the gain in total training log-likelihood per iteration.
    min_covar : float
        Added to every covariance diagonal after each M-step, in data units squared.
    covariance_type : {"full", "diag"}
        "diag" is a cheaper baseline; its ``covars_`` are still (N, D, D), diagonal.
    random_state : int
        Passed to hmmlearn (the fit itself is deterministic: no random initialisation).

    Attributes
    ----------
    means_ : ndarray (N, D)
    covars_ : ndarray (N, D, D)
    transmat_ : ndarray (N, N)
        Banded: only a_ii and a_i,i+1 are non-zero; a_NN = 1.
    startprob_ : ndarray (N,)
        [1, 0, …, 0].
    n_features_ : int
        D.
    state_frames_ : ndarray (N,)
        Expected frames per training sequence spent in each state (posterior occupancy).
    last_state_frames_ : float
        Expected duration of the absorbing last state, frames (``state_frames_[-1]``, at
        least 1): Eq. 5.5 gives ∞ for a_NN = 1, so generation and mixing use this.
    repaired_states_ : list of int
        States that in some iteration got less than one frame of data, or were never left,
        and kept their previous parameters (hmmlearn #285); a :class:`MimesisWarning` says so.
    converged_ : bool
        The last iteration gained less than ``tol`` (not merely hit ``n_iter``).
    n_iter_ : int
        Iterations run (0 for a model built by :meth:`from_parameters`).
    """

    _parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "n_states": [Interval(Integral, 1, None)],
        "n_iter": [Interval(Integral, 1, None)],
        "tol": [Interval(Real, 0, None, closed="neither")],
        "min_covar": [Interval(Real, 0, None, closed="neither")],
        "covariance_type": [Options({"full", "diag"})],
        "random_state": [SEED],
    }
    _fitted_attribute: ClassVar[str] = "means_"

    def __init__(
        self,
        *,
        n_states: int = 10,
        n_iter: int = 50,
        tol: float = 1e-3,
        min_covar: float = 1e-4,
        covariance_type: str = "full",
        random_state: int = 0,
    ) -> None:
        self.n_states = n_states
        self.n_iter = n_iter
        self.tol = tol
        self.min_covar = min_covar
        self.covariance_type = covariance_type
        self.random_state = random_state

    def fit(self, sequences: Sequence[np.ndarray]) -> LeftToRightHMM:
        """Fit on a list of sequences, each (n_frames_i, D) with n_frames_i ≥ N; ``self``."""
        self._validate_params()
        seqs = check_sequences(sequences, self.n_states)
        n = self.n_states
        X = np.concatenate(seqs)
        lengths = np.array([len(s) for s in seqs])
        ids = np.concatenate([_segment_ids(len(s), n) for s in seqs])
        means, covs, a_ii = _segment_stats(X, ids, n, len(seqs), self.min_covar)
        model = _BandedGaussianHMM(
            n_components=n, covariance_type=self.covariance_type, min_covar=self.min_covar,
            covars_prior=0.0, covars_weight=1.0, n_iter=self.n_iter, tol=self.tol,
            params="tmc", init_params="", implementation="scaling",
            random_state=self.random_state)
        model.startprob_ = _start(n)
        model.transmat_ = banded_transitions(a_ii)
        model.means_ = means
        model.covars_ = covs if self.covariance_type == "full" \
            else np.diagonal(covs, axis1=1, axis2=2).copy()
        model.repaired_states_ = set()
        with threadpool_limits(1):
            model.fit(X, lengths)
            post = model.predict_proba(X, lengths)
        self._check_structure(model)
        history = list(model.monitor_.history)
        self.converged_ = len(history) >= 2 and history[-1] - history[-2] < self.tol
        self.n_iter_ = int(model.monitor_.iter)
        self.repaired_states_ = sorted(int(i) for i in model.repaired_states_)
        self.state_frames_ = post.sum(axis=0) / len(seqs)
        self._set(model.means_, model.covars_, model.transmat_,
                  max(float(self.state_frames_[-1]), 1.0))
        if self.repaired_states_:
            warnings.warn(f"states {self.repaired_states_} received less than one frame of "
                          "data or were never left, and kept their previous parameters "
                          "(hmmlearn #285); the "
                          "sequences may be too short for n_states", MimesisWarning,
                          stacklevel=2)
        if not self.converged_:
            warnings.warn(f"Baum–Welch did not converge in {self.n_iter} iterations; increase "
                          "n_iter or tol", ConvergenceWarning, stacklevel=2)
        return self

    def _check_structure(self, model: Any) -> None:
        n = self.n_states
        a = model.transmat_
        if not np.array_equal(model.startprob_, _start(n)):
            raise MimesisError(f"the fit changed the start vector: expected {_start(n)}, "
                               f"found {model.startprob_}")
        outside = a[~_band_mask(n)]
        if (outside != 0).any():
            raise MimesisError(f"the fit broke the left-to-right structure: expected zeros "
                               f"outside the band, found {np.count_nonzero(outside)} non-zero")
        stuck = np.flatnonzero(np.diagonal(a, 1) == 0)
        if len(stuck):
            i = int(stuck[0])
            raise MimesisError(f"state {i + 1} is unreachable: no training sequence leaves "
                               f"state {i} (a_{i},{i + 1} = 0); use fewer than {n} states")
        if not np.isfinite(model.means_).all() or not np.isfinite(model._covars_).all():
            raise MimesisError("the fit produced NaN parameters; use fewer states or a larger "
                               "min_covar")

    @classmethod
    def from_parameters(
        cls,
        means: Any,
        covars: Any,
        transmat: Any,
        *,
        last_state_frames: float | None = None,
    ) -> LeftToRightHMM:
        """A fitted model from given parameters (e.g. a mix), validated.

        ``means`` (N, D), ``covars`` (N, D, D) symmetric positive definite, ``transmat``
        (N, N) left-to-right with rows summing to 1 and an absorbing last state.
        ``last_state_frames`` (frames, ≥ 1) defaults to the mean expected duration of the
        other states (1 for a one-state model).
        """
        means = np.array(means, dtype=float)
        if means.ndim != 2:
            raise MimesisError(f"means: expected (N, D), found shape {means.shape}")
        n, d = means.shape
        covars = np.array(covars, dtype=float)
        transmat = np.array(transmat, dtype=float)
        if covars.shape != (n, d, d) or transmat.shape != (n, n):
            raise MimesisError(f"expected covars ({n}, {d}, {d}) and transmat ({n}, {n}), "
                               f"found {covars.shape} and {transmat.shape}")
        if not (np.isfinite(means).all() and np.isfinite(covars).all()
                and np.isfinite(transmat).all()):
            raise MimesisError("parameters: expected finite values, found NaN or infinity")
        _check_positive_definite(covars, "covars")
        if (transmat[~_band_mask(n)] != 0).any() or (transmat < 0).any():
            raise MimesisError("transmat: expected a left-to-right matrix (only a_ii and "
                               "a_i,i+1 non-negative, all else zero)")
        rows = transmat.sum(axis=1)
        if not np.allclose(rows, 1.0, atol=SUM_TOL) or transmat[-1, -1] != 1.0:
            raise MimesisError(f"transmat: expected rows summing to 1 and a_NN = 1, found row "
                               f"sums {np.round(rows, 6).tolist()} and a_NN = {transmat[-1, -1]}")
        if n > 1 and (np.diagonal(transmat, 1) == 0).any():
            raise MimesisError("transmat: expected every a_i,i+1 > 0, found a state that never "
                               "leaves")
        if last_state_frames is None:
            last_state_frames = float(np.mean(1.0 / (1.0 - np.diagonal(transmat)[:-1]))) \
                if n > 1 else 1.0
        if not (math.isfinite(last_state_frames) and last_state_frames >= 1.0):
            raise MimesisError(f"last_state_frames: expected ≥ 1 frame, found "
                               f"{last_state_frames}")
        model = cls(n_states=n)
        model._set(means, covars, transmat, float(last_state_frames))
        model.converged_ = True
        model.n_iter_ = 0
        model.repaired_states_ = []
        model.state_frames_ = model.expected_durations()
        return model

    def _set(self, means: np.ndarray, covars: np.ndarray, transmat: np.ndarray,
             last_state_frames: float) -> None:
        n, d = means.shape
        self.means_ = np.array(means, dtype=float)
        self.covars_ = np.array(covars, dtype=float)
        self.transmat_ = np.array(transmat, dtype=float)
        self.startprob_ = _start(n)
        self.n_features_ = d
        self.last_state_frames_ = last_state_frames
        # Scoring always goes through a full-covariance model; diagonal ones are exact in it.
        scorer = GaussianHMM(n_components=n, covariance_type="full", init_params="",
                             params="", implementation="scaling")
        scorer.n_features = d
        scorer.startprob_ = self.startprob_
        scorer.transmat_ = self.transmat_
        scorer.means_ = self.means_
        scorer.covars_ = self.covars_
        self._scorer = scorer

    def score(self, sequence: Any) -> float:
        """Log-likelihood of one sequence (n_frames, D), natural log (forward algorithm)."""
        self.check_is_fitted()
        seq = check_sequence(sequence, self.n_features_, "sequence")
        with threadpool_limits(1):
            return float(self._scorer.score(seq))

    def expected_durations(self) -> np.ndarray:
        """Expected frames in each state, (N,): 1/(1 − a_ii) (Eq. 5.5), and
        ``last_state_frames_`` for the absorbing last state."""
        self.check_is_fitted()
        a = np.diagonal(self.transmat_)[:-1]
        return np.append(1.0 / (1.0 - a), self.last_state_frames_)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """What :meth:`from_arrays` needs, as plain arrays (for an npz, no pickle)."""
        self.check_is_fitted()
        return {"means": self.means_.copy(), "covars": self.covars_.copy(),
                "transmat": self.transmat_.copy(),
                "last_state_frames": np.asarray(self.last_state_frames_)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> LeftToRightHMM:
        """The model :meth:`to_arrays` saved; a ``ParameterError`` names a missing array."""
        require_arrays(arrays, ("means", "covars", "transmat", "last_state_frames"), "HMM")
        return cls.from_parameters(arrays["means"], arrays["covars"], arrays["transmat"],
                                   last_state_frames=float(arrays["last_state_frames"]))


def _segment_stats(X: np.ndarray, ids: np.ndarray, n: int, n_seq: int,
                   min_covar: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Means (N, D), covariances (N, D, D) and self-transitions (N,) of a segmentation in
    which every sequence visits every state once (a left-to-right cut)."""
    d = X.shape[1]
    means = np.stack([X[ids == i].mean(axis=0) for i in range(n)])
    covs = np.stack([np.cov(X[ids == i], rowvar=False, bias=True).reshape(d, d)
                     for i in range(n)]) + min_covar * np.eye(d)
    # Each sequence leaves each state once: a_ii = (frames − visits)/frames (Eq. 5.5 inverted),
    # kept ≥ 0.1 so that no diagonal starts at zero (Baum–Welch never revives a zero).
    frames = np.bincount(ids, minlength=n).astype(float)
    a_ii = np.maximum(1.0 - n_seq / frames, 0.1)
    return means, covs, a_ii


def _start(n: int) -> np.ndarray:
    p = np.zeros(n)
    p[0] = 1.0
    return p


def banded_transitions(a_ii: np.ndarray) -> np.ndarray:
    """Left-to-right transition matrix from self-transitions; the last state absorbing."""
    n = len(a_ii)
    a = np.diag(np.asarray(a_ii, dtype=float))
    a[-1, -1] = 1.0
    idx = np.arange(n - 1)
    a[idx, idx + 1] = 1.0 - a[idx, idx]
    return a


def check_same_shape(hmms: Sequence[LeftToRightHMM]) -> tuple[int, int]:
    """(N, D) shared by fitted ``hmms``; a :class:`MimesisError` if they differ."""
    for h in hmms:
        h.check_is_fitted()
    shapes = [h.means_.shape for h in hmms]
    if len(set(shapes)) > 1:
        raise MimesisError(f"expected HMMs with the same number of states and features, found "
                           f"(states, features) {sorted(set(shapes))}")
    n, d = shapes[0]
    return int(n), int(d)
