"""How many components or states a model needs, chosen on held-out data.

:func:`select_n_components` picks a :class:`~learning.gmm.GMM`'s number of components by BIC
over a candidate grid and checks the choice with k-fold cross-validation;
:func:`select_n_states` picks a :class:`~learning.hmm.LeftToRightHMM`'s number of states by
cross-validated log-likelihood over whole sequences and the one-standard-error rule.
Timings are in docs/learning.md.
"""

from __future__ import annotations

import math
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sklearn.exceptions import ConvergenceWarning
from sklearn.model_selection import GroupKFold, KFold

from learning.base import check_rows, require_arrays
from learning.errors import ParameterError
from learning.gmm import _fit_sklearn, _scaler
from learning.hmm import LeftToRightHMM, MimesisError, MimesisWarning, check_sequences

__all__ = [
    "DEFAULT_CANDIDATES",
    "Selection",
    "StateSelection",
    "select_n_components",
    "select_n_states",
]

DEFAULT_CANDIDATES: tuple[int, ...] = (1, 2, 3, 4, 6, 8, 10, 12, 15, 20, 25, 30, 40)

@dataclass(frozen=True)
class Selection:
    """BIC scan with a cross-validation check, as :func:`select_n_components` returns it.

    Attributes
    ----------
    candidates : ndarray of int (C,)
        Component counts tried.
    bic : ndarray (C,)
        BIC of a fit on all scan rows (normalised units; lower is better; inf where a
        candidate had more components than rows).
    cv_mean, cv_se : ndarray (C,)
        Held-out mean log-likelihood per row over the folds, physical units, and its standard
        error (NaN where infeasible).
    n_components : int
        The BIC choice.
    cv_best : int
        The candidate with the best held-out log-likelihood.
    cv_agrees : bool
        The BIC choice is within one standard error of the CV optimum.
    stride, n_rows : int
        The scan used every ``stride``-th row, ``n_rows`` in all.
    n_folds : int
    grouped : bool
        Folds were whole groups (cycles) rather than contiguous blocks of rows; ``n_folds``
        is then at most the number of groups.
    fit_s : float
        Wall time of the scan, s.
    """

    candidates: np.ndarray
    bic: np.ndarray
    cv_mean: np.ndarray
    cv_se: np.ndarray
    n_components: int
    cv_best: int
    cv_agrees: bool
    stride: int
    n_rows: int
    n_folds: int
    grouped: bool
    fit_s: float

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for an npz."""
        return {
            "candidates": self.candidates.astype(np.int64), "bic": self.bic,
            "cv_mean": self.cv_mean, "cv_se": self.cv_se,
            "scalars": np.array([self.n_components, self.cv_best, int(self.cv_agrees),
                                 self.stride, self.n_rows, self.n_folds, int(self.grouped)],
                                dtype=np.int64),
            "fit_s": np.asarray(self.fit_s),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> Selection:
        """The scan :meth:`to_arrays` saved; a ``ParameterError`` names a missing array."""
        require_arrays(arrays, ("candidates", "bic", "cv_mean", "cv_se", "scalars"),
                       "Selection")
        k, best, agrees, stride, n_rows, n_folds, grouped = (int(v) for v in arrays["scalars"])
        return cls(np.asarray(arrays["candidates"], dtype=int), np.asarray(arrays["bic"]),
                   np.asarray(arrays["cv_mean"]), np.asarray(arrays["cv_se"]), k, best,
                   bool(agrees), stride, n_rows, n_folds, bool(grouped),
                   float(arrays.get("fit_s", np.nan)))


def select_n_components(
    X: Any,
    candidates: tuple[int, ...] = DEFAULT_CANDIDATES,
    *,
    groups: Any = None,
    n_folds: int = 5,
    max_rows: int = 800,
    reg_covar: float = 1e-4,
    max_iter: int = 100,
    tol: float = 1e-3,
    random_state: int = 0,
    cross_validate: bool = True,
) -> Selection:
    """Number of components by BIC, checked by ``n_folds``-fold cross-validation.

    With ``cross_validate`` False only BIC is computed (a sixth of the fits for 5 folds):
    the choice is the same, ``cv_mean``/``cv_se`` are NaN, ``cv_best`` is BIC's choice and
    ``n_folds`` is 0.

    For speed the scan uses every ``stride``-th row, with the stride the smallest that keeps
    at most ``max_rows`` rows: at 100 Hz neighbouring rows carry nearly the same information,
    and fits cost about rows × K. Folds are whole groups (``groups``, e.g. the cycle of each
    row, so that held-out rows are not neighbours of training rows) when there are at least
    ``n_folds`` groups; with 2 to ``n_folds`` − 1 groups, leave-one-group-out (fewer folds);
    without groups, ``n_folds`` contiguous blocks of rows. Candidates with more components than
    a fold's training rows are skipped (BIC inf, CV NaN). A candidate's CV score is the mean
    over folds of the held-out mean log-likelihood per row; the BIC choice "agrees" when it
    is within one standard error of the best.

    Each candidate costs 1 + n_folds EM fits (``max_iter`` 100 here; a scan fit stopped at the
    cap is kept without a warning).
    """
    t0 = time.perf_counter()
    X = check_rows(X, None, "X")
    cands = np.asarray(sorted(set(int(c) for c in candidates)), dtype=int)
    if len(cands) == 0 or cands[0] < 1:
        raise ParameterError(f"candidates must be integers ≥ 1, got {candidates!r}")
    if n_folds < 2:
        raise ParameterError(f"n_folds must be an int ≥ 2, got {n_folds!r}")
    if max_rows < 2 * n_folds:
        raise ParameterError(f"max_rows must be ≥ 2 × n_folds = {2 * n_folds}, got "
                             f"{max_rows!r}")
    g = None if groups is None else np.asarray(groups).reshape(-1)
    if g is not None and len(g) != len(X):
        raise ParameterError(f"groups: expected {len(X)} labels, found {len(g)}")
    stride = max(1, math.ceil(len(X) / max_rows))
    Xs = X[::stride]
    gs = None if g is None else g[::stride]
    if len(Xs) < 2 * n_folds:
        raise ParameterError(f"n_folds: X has {len(X)} rows, too few for {n_folds}-fold "
                             f"cross-validation; use n_folds ≤ {len(Xs) // 2} or more data")
    n_groups = 0 if gs is None else len(np.unique(gs))
    grouped = n_groups >= 2
    if grouped:
        # Whole groups out; with fewer groups than folds, leave one group out.
        n_folds = min(n_folds, n_groups)
        folds = list(GroupKFold(n_folds).split(Xs, groups=gs))
    else:
        folds = list(KFold(n_folds, shuffle=False).split(Xs))
    mean, scale = _scaler(Xs)
    Z = (Xs - mean) / scale
    log_jac = float(np.log(scale).sum())
    bic = np.full(len(cands), np.inf)
    cv = np.full((len(cands), n_folds), np.nan)
    with warnings.catch_warnings():
        # A scan fit that stops at max_iter still ranks fairly; the final fit reports its own.
        warnings.simplefilter("ignore", ConvergenceWarning)
        for i, k in enumerate(cands):
            if k > min(len(tr) for tr, _ in folds):
                continue
            bic[i] = _fit_sklearn(Z, k, reg_covar, max_iter, tol, 1, random_state).bic(Z)
            for j, (tr, te) in enumerate(folds if cross_validate else []):
                sk = _fit_sklearn(Z[tr], k, reg_covar, max_iter, tol, 1, random_state)
                cv[i, j] = sk.score(Z[te]) - log_jac
    if not np.isfinite(bic).any():
        raise ParameterError(f"candidates: {len(Xs)} scan rows are too few for any of "
                             f"{cands.tolist()}; use smaller candidates or more data")
    i_bic = int(np.argmin(bic))
    if not cross_validate:
        return Selection(cands, bic, cv[:, 0], cv[:, 0], int(cands[i_bic]), int(cands[i_bic]),
                         True, stride, len(Xs), 0, grouped, time.perf_counter() - t0)
    feasible = np.isfinite(bic)
    cv_mean = np.where(feasible, np.nanmean(np.where(feasible[:, None], cv, 0.0), axis=1),
                       np.nan)
    cv_se = np.where(feasible, np.nanstd(np.where(feasible[:, None], cv, 0.0), axis=1, ddof=1)
                     / math.sqrt(n_folds), np.nan)
    i_cv = int(np.nanargmax(cv_mean))
    agrees = bool(cv_mean[i_bic] >= cv_mean[i_cv] - cv_se[i_cv])
    return Selection(cands, bic, cv_mean, cv_se, int(cands[i_bic]), int(cands[i_cv]), agrees,
                     stride, len(Xs), n_folds, grouped, time.perf_counter() - t0)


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
    seqs = check_sequences(sequences, 1)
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
