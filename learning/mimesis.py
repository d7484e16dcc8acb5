"""The mimesis model: motion primitives as left-to-right HMMs in a proto-symbol space (thesis
§5.2.2–5.2.4, Eqs. 5.1–5.12).

A primitive is encoded by a :class:`LeftToRightHMM`: N states in a chain, each with one
Gaussian output (full covariance), fitted by Baum–Welch (hmmlearn, scaling implementation)
from equal-segment initial values; the start vector and the zeros of the banded transition
matrix stay fixed. HMMs are compared by the Bhattacharyya distance summed over states
(:func:`hmm_distance`, Eqs. 5.1–5.3) and placed in a Euclidean proto-symbol space by MDS
(:class:`ProtoSymbolSpace`, Eq. 5.4), where a new motion is placed and recognised. New
primitives are mixed from labelled ones (:func:`mix`, Eqs. 5.5–5.11) and turned back into a
motion by averaging sampled state paths (:func:`generate`, §5.2.4, Eq. 5.12).

Units: sequences are frames at the recording rate, each row one observation in the caller's
units (e.g. joint angles in rad); durations are in frames; ``min_covar`` is in those units
squared. Log-likelihoods are natural logs of densities in those units.

Example
-------
>>> rng = np.random.default_rng(0)
>>> t = np.linspace(0, 1, 120)[:, None]
>>> seqs = [np.c_[np.sin(3 * t), t] + 0.02 * rng.normal(size=(120, 2)) for _ in range(6)]
>>> hmm = LeftToRightHMM(n_states=5).fit(seqs)
>>> motion = generate(hmm, n_samples=50, random_state=0)   # (≈120, 2)
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar, NamedTuple

import numpy as np
from hmmlearn.hmm import GaussianHMM
from scipy.optimize import least_squares
from sklearn.exceptions import ConvergenceWarning, NotFittedError
from sklearn.manifold import smacof
from sklearn.model_selection import KFold
from threadpoolctl import threadpool_limits

from learning.errors import PbdlabError

__all__ = [
    "LeftToRightHMM",
    "MimesisError",
    "MimesisExtrapolationWarning",
    "MimesisWarning",
    "ProtoSymbolSpace",
    "Recognition",
    "StateSelection",
    "bhattacharyya_gaussian",
    "classical_mds",
    "distance_matrix",
    "generate",
    "generate_frames",
    "hmm_distance",
    "mix",
    "select_n_states",
]

# A state whose expected occupancy over all training sequences falls below one frame has no
# data to re-estimate its output (0/0 means), and one never left (e.g. only reached on the
# last frame) gets a zero transition row (hmmlearn #285); like HTK's HERest, which skips
# models below a minimum occupancy, such a state keeps its previous values.
_MIN_OCCUPANCY = 1.0
_SUM_TOL = 1e-6


class MimesisError(PbdlabError, ValueError):
    """Root of the mimesis model's errors: bad input, an infeasible mix, a failed fit."""


class MimesisWarning(UserWarning):
    """Something the mimesis model repaired or could not guarantee."""


class MimesisExtrapolationWarning(MimesisWarning):
    """A mix with negative coefficients: outside the demonstrations, feasibility unknown."""


# ---------------------------------------------------------------------- validation


def _check_types(estimator: Any) -> None:
    for name, types in estimator._parameter_constraints.items():
        value = getattr(estimator, name)
        if isinstance(value, bool) or not isinstance(value, types):
            raise MimesisError(f"{name}: expected {types[0].__name__}, found {value!r}")


def _check_sequence(seq: Any, n_features: int | None, name: str) -> np.ndarray:
    try:
        arr = np.asarray(seq, dtype=float)
    except (TypeError, ValueError) as exc:
        raise MimesisError(f"{name}: expected an array of numbers, found "
                           f"{type(seq).__name__}") from exc
    if arr.ndim != 2:
        raise MimesisError(f"{name}: expected a 2-D array (n_frames, n_features), found shape "
                           f"{arr.shape}")
    if n_features is not None and arr.shape[1] != n_features:
        raise MimesisError(f"{name}: expected {n_features} features, found {arr.shape[1]}")
    if arr.shape[0] == 0 or arr.shape[1] == 0:
        raise MimesisError(f"{name}: expected frames and features, found shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise MimesisError(f"{name}: expected finite values, found NaN or infinity")
    return arr


def _check_sequences(sequences: Any, min_frames: int) -> list[np.ndarray]:
    if isinstance(sequences, np.ndarray) and sequences.ndim == 2:
        raise MimesisError("sequences: expected a list of (n_frames, n_features) arrays, found "
                           "one 2-D array; wrap it in a list")
    seqs = list(sequences)
    if not seqs:
        raise MimesisError("sequences: expected at least one sequence, found none")
    first = _check_sequence(seqs[0], None, "sequences[0]")
    out = [first] + [_check_sequence(s, first.shape[1], f"sequences[{i}]")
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


# ---------------------------------------------------------------------- the HMM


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


class LeftToRightHMM:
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

    _parameter_constraints: ClassVar[dict[str, tuple[type, ...]]] = {
        "n_states": (Integral,),
        "n_iter": (Integral,),
        "tol": (Real,),
        "min_covar": (Real,),
        "covariance_type": (str,),
        "random_state": (Integral,),
    }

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

    def _validate_params(self) -> None:
        _check_types(self)
        if self.n_states < 1 or self.n_iter < 1:
            raise MimesisError(f"n_states and n_iter: expected ≥ 1, found {self.n_states} and "
                               f"{self.n_iter}")
        if not self.tol > 0 or not self.min_covar > 0:
            raise MimesisError(f"tol and min_covar: expected > 0, found {self.tol} and "
                               f"{self.min_covar}")
        if self.covariance_type not in ("full", "diag"):
            raise MimesisError(f"covariance_type: expected 'full' or 'diag', found "
                               f"{self.covariance_type!r}")

    def fit(self, sequences: Sequence[np.ndarray]) -> LeftToRightHMM:
        """Fit on a list of sequences, each (n_frames_i, D) with n_frames_i ≥ N; ``self``."""
        self._validate_params()
        seqs = _check_sequences(sequences, self.n_states)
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
        model.transmat_ = _banded(a_ii)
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
        if not np.allclose(rows, 1.0, atol=_SUM_TOL) or transmat[-1, -1] != 1.0:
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

    def _check_fitted(self) -> None:
        if not hasattr(self, "means_"):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet; call fit() or "
                                 "from_parameters() first")

    def score(self, sequence: Any) -> float:
        """Log-likelihood of one sequence (n_frames, D), natural log (forward algorithm)."""
        self._check_fitted()
        seq = _check_sequence(sequence, self.n_features_, "sequence")
        with threadpool_limits(1):
            return float(self._scorer.score(seq))

    def expected_durations(self) -> np.ndarray:
        """Expected frames in each state, (N,): 1/(1 − a_ii) (Eq. 5.5), and
        ``last_state_frames_`` for the absorbing last state."""
        self._check_fitted()
        a = np.diagonal(self.transmat_)[:-1]
        return np.append(1.0 / (1.0 - a), self.last_state_frames_)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """What :meth:`from_arrays` needs, as plain arrays (for an npz, no pickle)."""
        self._check_fitted()
        return {"means": self.means_.copy(), "covars": self.covars_.copy(),
                "transmat": self.transmat_.copy(),
                "last_state_frames": np.asarray(self.last_state_frames_)}

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> LeftToRightHMM:
        """The model :meth:`to_arrays` saved; a :class:`MimesisError` names a missing array."""
        missing = [k for k in ("means", "covars", "transmat", "last_state_frames")
                   if k not in arrays]
        if missing:
            raise MimesisError(f"HMM arrays: missing {', '.join(missing)}")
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


def _banded(a_ii: np.ndarray) -> np.ndarray:
    """Left-to-right transition matrix from self-transitions; the last state absorbing."""
    n = len(a_ii)
    a = np.diag(np.asarray(a_ii, dtype=float))
    a[-1, -1] = 1.0
    idx = np.arange(n - 1)
    a[idx, idx + 1] = 1.0 - a[idx, idx]
    return a


# ---------------------------------------------------------------------- model selection


@dataclass(frozen=True)
class StateSelection:
    """Held-out likelihood per number of states, as :func:`select_n_states` returns it.

    Attributes
    ----------
    candidates : ndarray of int (C,)
    cv_mean : ndarray (C,)
        Mean over folds of the held-out log-likelihood per frame (natural log); NaN where a
        candidate could not be fitted (too many states for the sequences).
    cv_se : ndarray (C,)
        Its standard error over folds.
    chosen : int
        The smallest candidate within one standard error of the best (the one-SE rule).
    best : int
        The candidate with the highest ``cv_mean``.
    n_folds : int
    """

    candidates: np.ndarray
    cv_mean: np.ndarray
    cv_se: np.ndarray
    chosen: int
    best: int
    n_folds: int


def select_n_states(
    sequences: Sequence[np.ndarray],
    candidates: tuple[int, ...] = (4, 6, 8, 10, 12, 14),
    folds: int = 5,
    random_state: int = 0,
    *,
    n_iter: int = 50,
    tol: float = 1e-3,
    min_covar: float = 1e-4,
    covariance_type: str = "full",
) -> StateSelection:
    """Number of states by k-fold cross-validation over whole sequences.

    Sequences are shuffled (``random_state``) into ``min(folds, n_sequences)`` folds; each
    candidate is fitted on the other folds and scored on the held-out sequences, as
    log-likelihood per held-out frame. Rule: the best candidate is the one with the highest
    mean; the chosen one is the smallest candidate whose mean is within one standard error
    (of the best's mean over folds) of the best — fewer states are preferred when the data
    cannot tell them apart (Hastie, Tibshirani & Friedman, §7.10). A candidate that cannot be
    fitted in some fold (more states than frames, an unreachable state) scores NaN.
    Convergence and repair warnings of the scan's fits are suppressed.
    """
    seqs = _check_sequences(sequences, 1)
    cands = np.asarray(sorted({int(c) for c in candidates}), dtype=int)
    if len(cands) == 0 or cands[0] < 1:
        raise MimesisError(f"candidates: expected integers ≥ 1, found {candidates!r}")
    if len(seqs) < 2 or folds < 2:
        raise MimesisError(f"expected at least 2 sequences and 2 folds, found {len(seqs)} and "
                           f"{folds}")
    n_folds = min(folds, len(seqs))
    splits = list(KFold(n_folds, shuffle=True, random_state=random_state).split(seqs))
    scores = np.full((len(cands), n_folds), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        warnings.simplefilter("ignore", MimesisWarning)
        for i, k in enumerate(cands):
            for j, (train, test) in enumerate(splits):
                train_seqs = [seqs[t] for t in train]
                if k > min(len(s) for s in train_seqs):
                    break
                try:
                    hmm = LeftToRightHMM(n_states=int(k), n_iter=n_iter, tol=tol,
                                         min_covar=min_covar, covariance_type=covariance_type,
                                         random_state=random_state).fit(train_seqs)
                except MimesisError:
                    break
                frames = sum(len(seqs[t]) for t in test)
                scores[i, j] = sum(hmm.score(seqs[t]) for t in test) / frames
    ok = np.isfinite(scores).all(axis=1)
    if not ok.any():
        raise MimesisError(f"no candidate in {cands.tolist()} could be fitted; use fewer states")
    cv_mean = np.where(ok, np.where(ok[:, None], scores, 0.0).mean(axis=1), np.nan)
    cv_se = np.where(ok, np.std(np.where(ok[:, None], scores, 0.0), axis=1, ddof=1)
                     / math.sqrt(n_folds), np.nan)
    i_best = int(np.nanargmax(cv_mean))
    within = ok & (cv_mean >= cv_mean[i_best] - cv_se[i_best])
    i_chosen = int(np.flatnonzero(within)[0])
    return StateSelection(cands, cv_mean, cv_se, int(cands[i_chosen]), int(cands[i_best]),
                          n_folds)


# ---------------------------------------------------------------------- distances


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


def _check_same_shape(hmms: Sequence[LeftToRightHMM]) -> tuple[int, int]:
    for h in hmms:
        h._check_fitted()
    shapes = [h.means_.shape for h in hmms]
    if len(set(shapes)) > 1:
        raise MimesisError(f"expected HMMs with the same number of states and features, found "
                           f"(states, features) {sorted(set(shapes))}")
    n, d = shapes[0]
    return int(n), int(d)


def hmm_distance(a: LeftToRightHMM, b: LeftToRightHMM) -> float:
    """DB(a, b) = Σ_i √BD(state i of a, state i of b) (Eq. 5.3); both must have the same
    number of states and features."""
    _check_same_shape([a, b])
    bd = _bd_batch(a.means_, a.covars_, b.means_, b.covars_)
    return float(np.sqrt(np.maximum(bd, 0.0)).sum())


def distance_matrix(hmms: Sequence[LeftToRightHMM]) -> np.ndarray:
    """Symmetric (M, M) matrix of :func:`hmm_distance` with a zero diagonal."""
    hmms = list(hmms)
    if not hmms:
        raise MimesisError("hmms: expected at least one HMM, found none")
    _check_same_shape(hmms)
    m = len(hmms)
    out = np.zeros((m, m))
    for i in range(m):
        for j in range(i + 1, m):
            out[i, j] = out[j, i] = hmm_distance(hmms[i], hmms[j])
    return out


# ---------------------------------------------------------------------- proto-symbol space


class Recognition(NamedTuple):
    """Nearest proto-symbol to a placed HMM: its ``label``, the placed ``point``
    (n_dims,) and the Euclidean ``distances`` (M,) from it to every proto-symbol."""

    label: str
    point: np.ndarray
    distances: np.ndarray


def _raw_stress(dist: np.ndarray, points: np.ndarray) -> float:
    """Σ_{i<j} (DB_ij − d_ij)² (Eq. 5.4, squared as intended)."""
    d = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)
    iu = np.triu_indices(len(dist), 1)
    return float(((dist[iu] - d[iu]) ** 2).sum())


def _stress1(raw: float, dist: np.ndarray) -> float:
    iu = np.triu_indices(len(dist), 1)
    denom = float((dist[iu] ** 2).sum())
    return math.sqrt(raw / denom) if denom > 0 else 0.0


def classical_mds(dist: np.ndarray, n_dims: int) -> tuple[np.ndarray, float]:
    """Torgerson–Gower classical MDS: points (M, n_dims) and the fraction of the
    eigenvalues' total magnitude Σ|λ| carried by negative eigenvalues (0 for a Euclidean
    matrix); negative eigenvalues, and dimensions beyond M − 1, give zero coordinates."""
    m = len(dist)
    j = np.eye(m) - 1.0 / m
    b = -0.5 * j @ (dist**2) @ j
    vals, vecs = np.linalg.eigh(0.5 * (b + b.T))
    order = np.argsort(vals)[::-1]
    vals, vecs = vals[order], vecs[:, order]
    total = float(np.abs(vals).sum())
    # Eigenvalues at rounding level count as zero, not as a non-Euclidean loss.
    tiny = 1e-10 * max(total, 1e-300)
    neg = float(np.abs(vals[vals < -tiny]).sum())
    k = min(n_dims, m)
    points = np.zeros((m, n_dims))
    points[:, :k] = vecs[:, :k] * np.sqrt(np.clip(vals[:k], 0.0, None))
    return points, (neg / total if total > 0 else 0.0)


class ProtoSymbolSpace:
    """Proto-symbol space: HMMs as points whose Euclidean distances approximate their
    Bhattacharyya distances (Eq. 5.4), by classical MDS and optional SMACOF refinement.

    Parameters
    ----------
    n_dims : int
        Dimension of the space.
    refine : bool
        Refine the classical solution by SMACOF (``sklearn.manifold.smacof``, metric,
        started from it); SMACOF minimises the raw stress, so it never ends worse.

    Attributes
    ----------
    points_ : ndarray (M, n_dims)
        Proto-symbols, one per training HMM.
    labels_ : list of str
    hmms_ : list of LeftToRightHMM
    distances_ : ndarray (M, M)
        Bhattacharyya distances DB_ij (Eq. 5.3).
    stress_, stress1_ : float
        Raw stress Σ_{i<j}(DB_ij − d_ij)² of ``points_`` and Kruskal's stress-1,
        √(raw / Σ_{i<j} DB_ij²).
    classical_points_ : ndarray (M, n_dims)
    classical_stress_, classical_stress1_ : float
        The same for the classical solution alone.
    negative_eigen_fraction_ : float
        Σ|negative eigenvalues| / Σ|eigenvalues| of the double-centred matrix: how far DB is
        from Euclidean (0 when it is Euclidean); those directions are dropped.
    n_iter_ : int
        SMACOF iterations (0 without refinement).
    """

    points_: np.ndarray
    labels_: list[str]
    hmms_: list[LeftToRightHMM]
    distances_: np.ndarray
    stress_: float
    stress1_: float
    classical_stress_: float
    classical_stress1_: float
    negative_eigen_fraction_: float

    def __init__(self, *, n_dims: int = 3, refine: bool = True) -> None:
        self.n_dims = n_dims
        self.refine = refine

    def fit(self, hmms: Sequence[LeftToRightHMM], labels: Sequence[str]) -> ProtoSymbolSpace:
        """Place the HMMs (M ≥ 2, same states and features), labelled ``labels`` (M,)."""
        if not isinstance(self.refine, bool):
            raise MimesisError(f"refine: expected bool, found {self.refine!r}")
        if isinstance(self.n_dims, bool) or not isinstance(self.n_dims, Integral) \
                or self.n_dims < 1:
            raise MimesisError(f"n_dims: expected an integer ≥ 1, found {self.n_dims!r}")
        hmms, labels = list(hmms), [str(x) for x in labels]
        if len(hmms) < 2 or len(labels) != len(hmms):
            raise MimesisError(f"expected at least 2 HMMs and one label each, found "
                               f"{len(hmms)} HMMs and {len(labels)} labels")
        dist = distance_matrix(hmms)
        points, self.negative_eigen_fraction_ = classical_mds(dist, self.n_dims)
        self.classical_points_ = points
        self.classical_stress_ = _raw_stress(dist, points)
        self.classical_stress1_ = _stress1(self.classical_stress_, dist)
        self.n_iter_ = 0
        if self.refine and self.classical_stress_ > 0:
            with threadpool_limits(1):
                refined, _, n_iter = smacof(dist, metric=True, n_components=self.n_dims,
                                            init=points, n_init=1, max_iter=300, eps=1e-9,
                                            normalized_stress=False, return_n_iter=True)
            if _raw_stress(dist, refined) < self.classical_stress_:
                points, self.n_iter_ = refined, int(n_iter)
        self.points_ = np.asarray(points, dtype=float)
        self.labels_ = labels
        self.hmms_ = hmms
        self.distances_ = dist
        self.stress_ = _raw_stress(dist, self.points_)
        self.stress1_ = _stress1(self.stress_, dist)
        return self

    def _check_fitted(self) -> None:
        if not hasattr(self, "points_"):
            raise NotFittedError("this ProtoSymbolSpace is not fitted yet; call fit() first")

    def place(self, hmm: LeftToRightHMM) -> np.ndarray:
        """Point (n_dims,) of a new HMM: minimises Σ_j (DB_j − ‖x − p_j‖)² over the
        proto-symbols p_j, by least squares started from Gower's linear solution."""
        self._check_fitted()
        delta = np.array([hmm_distance(hmm, h) for h in self.hmms_])
        centre = self.points_.mean(axis=0)
        p = self.points_ - centre
        # Gower (1968): ‖x − p_j‖² = δ_j² is linear in x once the mean over j is subtracted.
        sq = (p**2).sum(axis=1) - delta**2
        x0 = np.linalg.lstsq(p, 0.5 * (sq - sq.mean()), rcond=None)[0]

        def residuals(x: np.ndarray) -> np.ndarray:
            out: np.ndarray = delta - np.linalg.norm(x - p, axis=1)
            return out

        def jacobian(x: np.ndarray) -> np.ndarray:
            diff = x - p
            norm = np.linalg.norm(diff, axis=1)
            out: np.ndarray = -diff / np.maximum(norm, 1e-12)[:, None]
            return out

        sol = least_squares(residuals, x0, jac=jacobian, method="lm", xtol=1e-12, ftol=1e-12)
        out: np.ndarray = sol.x + centre
        return out

    def recognize(self, hmm: LeftToRightHMM) -> Recognition:
        """The nearest proto-symbol to the placed HMM (:meth:`place`)."""
        point = self.place(hmm)
        dists = np.linalg.norm(self.points_ - point, axis=1)
        return Recognition(self.labels_[int(np.argmin(dists))], point, dists)


# ---------------------------------------------------------------------- interpolation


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
    if abs(total - 1.0) > _SUM_TOL:
        raise MimesisError(f"coefficients: expected a sum of 1, found {total:.9g}")
    if (c < 0).any():
        if not allow_extrapolation:
            raise MimesisError(f"coefficients: expected all ≥ 0, found {c.tolist()}; pass "
                               "allow_extrapolation=True to extrapolate")
        warnings.warn(f"extrapolating with coefficients {c.tolist()}: the new motion lies "
                      "outside the demonstrations and its feasibility (joint limits, "
                      "singularities) is not guaranteed (§5.2.3)",
                      MimesisExtrapolationWarning, stacklevel=2)
    n, _ = _check_same_shape(hmms)
    durations = np.stack([h.expected_durations() for h in hmms])   # (m, N)
    s_hat = c @ durations                                          # Eq. 5.6 (and 5.8)
    bad = np.flatnonzero(~(s_hat >= 1.0))
    if len(bad):
        i = int(bad[0])
        raise MimesisError(f"state {i}: Σ_j c_j/(1 − a_ii^j) = {s_hat[i]:.6g} < 1 (Eq. 5.8); "
                           "these coefficients give no feasible duration")
    a_ii = (s_hat[:-1] - 1.0) / s_hat[:-1]                          # Eq. 5.7
    transmat = _banded(np.append(a_ii, 1.0))
    means = np.einsum("j,jnd->nd", c, np.stack([h.means_ for h in hmms]))       # Eq. 5.10
    covars = np.einsum("j,jnde->nde", c**2, np.stack([h.covars_ for h in hmms]))  # Eq. 5.11
    try:
        np.linalg.cholesky(covars)
    except np.linalg.LinAlgError as exc:
        raise MimesisError("the mixed covariances are not positive definite; check the "
                           "coefficients") from exc
    return LeftToRightHMM.from_parameters(means, covars, transmat,
                                          last_state_frames=float(s_hat[-1]))


# ---------------------------------------------------------------------- generation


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
    hmm._check_fitted()
    if isinstance(n_samples, bool) or not isinstance(n_samples, Integral) or n_samples < 1:
        raise MimesisError(f"n_samples: expected an integer ≥ 1, found {n_samples!r}")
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
