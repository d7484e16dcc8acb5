"""Gaussian mixture models and Gaussian mixture regression (thesis §3.2.2, Eqs. 3.5–3.10).

A :class:`GMM` is fitted by scikit-learn's EM (``GaussianMixture``, full covariances, k-means
initialisation) on data z-scored per dimension, always with one BLAS thread (two BLAS threads
on two shared cores are 3–14× slower). The model keeps the scaler, so every query is in
physical units, and it precomputes per component what inference needs: precision Cholesky
factors and log-determinants for the joint density, and, for GMR on the chosen input
dimensions, the regression matrices Σ_oi Σ_ii⁻¹ and the input-marginal precision factors.

Densities are reported in physical units: ``log_likelihood`` includes the Jacobian of the
normalisation, −Σ_d log σ_d, so it is the log-density of the data as recorded.

:func:`select_n_components` picks the number of components by BIC over a candidate grid and
checks the choice with k-fold cross-validation.

Example
-------
>>> rng = np.random.default_rng(0)
>>> x = rng.uniform(-3, 3, 500)
>>> X = np.c_[x, np.sin(x) + 0.05 * rng.normal(size=500)]
>>> gmm = GMM(8, input_dims=(0,), random_state=0).fit(X)
>>> y = gmm.predict(np.array([1.0]))   # E[sin-ish | x = 1], shape (1,)
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import logsumexp
from sklearn.exceptions import ConvergenceWarning, NotFittedError
from sklearn.mixture import GaussianMixture
from sklearn.model_selection import GroupKFold, KFold
from threadpoolctl import threadpool_limits

__all__ = [
    "DEFAULT_CANDIDATES",
    "GMM",
    "Selection",
    "check_parameter_types",
    "check_rows",
    "select_n_components",
]

DEFAULT_CANDIDATES: tuple[int, ...] = (1, 2, 3, 4, 6, 8, 10, 12, 15, 20, 25, 30, 40)
_LOG_2PI = math.log(2.0 * math.pi)


def check_rows(X: Any, n_features: int | None, name: str) -> np.ndarray:
    """``X`` as a float (n, d) array; a ``ValueError`` says what was wrong and where."""
    try:
        arr = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: expected an array of numbers, found {type(X).__name__}") \
            from exc
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D array (n_samples, n_features), found shape "
                         f"{arr.shape}")
    if n_features is not None and arr.shape[1] != n_features:
        raise ValueError(f"{name}: expected {n_features} columns, found {arr.shape[1]}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name}: no rows")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(f"{name}: {len(rows)} row(s) with NaN or infinity, first at row "
                         f"{rows[0]}")
    return arr


def check_parameter_types(estimator: Any) -> None:
    """Every hyperparameter named in ``estimator._parameter_constraints`` has one of its types
    (never a bool standing in for a number); ``ValueError`` naming it otherwise."""
    for name, types in estimator._parameter_constraints.items():
        value = getattr(estimator, name)
        if isinstance(value, bool) or not isinstance(value, types):
            raise ValueError(f"{name} must be {types[0].__name__}, found {value!r}")


def _check_positive_definite(cov: np.ndarray, what: str) -> np.ndarray:
    """Batched lower Cholesky factors of ``cov`` (K, d, d)."""
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError as exc:
        raise ValueError(f"{what} is not positive definite; increase reg_covar or use fewer "
                         "components") from exc


def _precision_cholesky(cov: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Upper factors U with Σ⁻¹ = U Uᵀ (K, d, d) and ½ log|Σ⁻¹| = Σ log diag U (K,)."""
    chol = _check_positive_definite(cov, what)
    eye = np.eye(cov.shape[-1])
    prec = np.stack([solve_triangular(c, eye, lower=True).T for c in chol])
    half_log_det = np.log(np.diagonal(prec, axis1=1, axis2=2)).sum(axis=1)
    return prec, half_log_det


class GMM:
    """Gaussian mixture on z-scored data, queried in physical units, with fast GMR.

    Parameters
    ----------
    n_components : int
        Number of Gaussian components K.
    input_dims : tuple of int or None
        Dimensions GMR conditions on (Eq. 3.6's q); the outputs are the remaining
        dimensions in increasing order. ``None``: no regression, :meth:`predict` raises.
    reg_covar : float
        Added to every covariance diagonal, in normalised units (data variance 1): 1e-4 keeps
        σ ≥ 1 % of the data's spread in every direction.
    max_iter, tol, n_init : int, float, int
        EM settings passed to ``sklearn.mixture.GaussianMixture``.
    random_state : int
        Seed of the k-means initialisation.

    Attributes
    ----------
    weights_ : ndarray (K,)
        Priors π_k.
    means_ : ndarray (K, D)
        Component means in normalised units.
    covariances_ : ndarray (K, D, D)
        Component covariances in normalised units.
    data_mean_, data_scale_ : ndarray (D,)
        The scaler: z = (x − data_mean_) / data_scale_, physical units.
    n_features_in_ : int
    in_dims_, out_dims_ : ndarray of int
        GMR input and output dimensions (empty when ``input_dims`` is None).
    converged_, n_iter_ : bool, int
        From EM (a model rebuilt by :meth:`from_arrays` reports ``True``, 0).
    """

    _parameter_constraints: ClassVar[dict[str, tuple[type, ...]]] = {
        "n_components": (Integral,),
        "reg_covar": (Real,),
        "max_iter": (Integral,),
        "tol": (Real,),
        "n_init": (Integral,),
        "random_state": (Integral,),
    }

    def __init__(
        self,
        n_components: int = 1,
        *,
        input_dims: tuple[int, ...] | None = None,
        reg_covar: float = 1e-4,
        max_iter: int = 200,
        tol: float = 1e-3,
        n_init: int = 1,
        random_state: int = 0,
    ) -> None:
        self.n_components = n_components
        self.input_dims = input_dims
        self.reg_covar = reg_covar
        self.max_iter = max_iter
        self.tol = tol
        self.n_init = n_init
        self.random_state = random_state

    # ------------------------------------------------------------------ fitting

    def _validate_params(self) -> None:
        check_parameter_types(self)
        if self.n_components < 1 or self.max_iter < 1 or self.n_init < 1:
            raise ValueError("n_components, max_iter and n_init must be ≥ 1")
        if not self.reg_covar > 0 or not self.tol > 0:
            raise ValueError("reg_covar and tol must be > 0")

    def fit(self, X: Any) -> GMM:
        """Fit on rows ``X`` (n_samples, n_features) in physical units; returns ``self``."""
        self._validate_params()
        X = check_rows(X, None, "X")
        if X.shape[0] < self.n_components:
            raise ValueError(f"X: {X.shape[0]} rows cannot fit {self.n_components} components; "
                             "use fewer components")
        mean, scale = _scaler(X)
        sk = _fit_sklearn((X - mean) / scale, self.n_components, self.reg_covar,
                          self.max_iter, self.tol, self.n_init, self.random_state)
        self._set(sk.weights_, sk.means_, sk.covariances_, mean, scale)
        self.converged_ = bool(sk.converged_)
        self.n_iter_ = int(sk.n_iter_)
        return self

    @classmethod
    def from_parameters(
        cls,
        weights: Any,
        means: Any,
        covariances: Any,
        *,
        input_dims: tuple[int, ...] | None = None,
        data_mean: Any = None,
        data_scale: Any = None,
    ) -> GMM:
        """A fitted model from given parameters (normalised units unless no scaler is given,
        in which case the scaler is the identity and the parameters are physical)."""
        means = np.asarray(means, dtype=float)
        if means.ndim != 2:
            raise ValueError(f"means: expected (K, D), found shape {means.shape}")
        k, d = means.shape
        weights = np.asarray(weights, dtype=float)
        covariances = np.asarray(covariances, dtype=float)
        if weights.shape != (k,) or covariances.shape != (k, d, d):
            raise ValueError(f"expected weights ({k},) and covariances ({k}, {d}, {d}), found "
                             f"{weights.shape} and {covariances.shape}")
        if not (np.isfinite(weights).all() and (weights > 0).all()):
            raise ValueError("weights must be finite and > 0")
        mean = np.zeros(d) if data_mean is None else np.asarray(data_mean, dtype=float)
        scale = np.ones(d) if data_scale is None else np.asarray(data_scale, dtype=float)
        if mean.shape != (d,) or scale.shape != (d,) or not (scale > 0).all():
            raise ValueError(f"data_mean and data_scale must be ({d},), scale > 0")
        model = cls(k, input_dims=input_dims)
        model._set(weights / weights.sum(), means, covariances, mean, scale)
        model.converged_ = True
        model.n_iter_ = 0
        return model

    def _set(self, weights: np.ndarray, means: np.ndarray, cov: np.ndarray, mean: np.ndarray,
             scale: np.ndarray) -> None:
        d = means.shape[1]
        self.weights_ = np.array(weights, dtype=float)
        self.means_ = np.array(means, dtype=float)
        self.covariances_ = np.array(cov, dtype=float)
        self.data_mean_ = np.array(mean, dtype=float)
        self.data_scale_ = np.array(scale, dtype=float)
        self.n_features_in_ = d
        # Joint density: log N(z) = log π + Σ log diag U − D/2 log 2π − ½‖Uᵀ(z − μ)‖², and
        # the Jacobian −Σ log σ_d turns it into a density in physical units.
        self.prec_chol_, half_log_det = _precision_cholesky(self.covariances_, "a covariance")
        self.log_norm_ = (np.log(self.weights_) + half_log_det - 0.5 * d * _LOG_2PI
                          - np.log(self.data_scale_).sum())
        self._mean_prec = np.einsum("kd,kde->ke", self.means_, self.prec_chol_)
        self._set_regression()

    def _set_regression(self) -> None:
        d = self.n_features_in_
        if self.input_dims is None:
            self.in_dims_ = np.zeros(0, dtype=int)
            self.out_dims_ = np.zeros(0, dtype=int)
            return
        ins = np.asarray(self.input_dims, dtype=int).reshape(-1)
        if len(ins) == 0 or len(set(ins.tolist())) != len(ins) or ins.min() < 0 \
                or ins.max() >= d or len(ins) == d:
            raise ValueError(f"input_dims must be distinct indices in [0, {d}) leaving at least "
                             f"one output, found {self.input_dims!r}")
        outs = np.setdiff1d(np.arange(d), ins)
        cov = self.covariances_
        s_ii = cov[:, ins[:, None], ins]
        s_oi = cov[:, outs[:, None], ins]
        s_oo = cov[:, outs[:, None], outs]
        self.in_dims_, self.out_dims_ = ins, outs
        # Eq. 3.10's input marginal p(q | μ_q, Σ_qq), normalised units; its Jacobian is the same
        # for every component, so it cancels in β and is left out.
        self.in_prec_chol_, half_log_det = _precision_cholesky(s_ii, "an input covariance")
        self.in_log_norm_ = np.log(self.weights_) + half_log_det - 0.5 * len(ins) * _LOG_2PI
        self._in_mean_prec = np.einsum("kd,kde->ke", self.means_[:, ins], self.in_prec_chol_)
        # Eq. 3.7: μ̂_k = μ_o + Σ_oi Σ_ii⁻¹ (q − μ_i) = offset_k + regression_k q.
        self.regression_ = np.linalg.solve(s_ii, s_oi.transpose(0, 2, 1)).transpose(0, 2, 1)
        self.offset_ = self.means_[:, outs] - np.einsum("koi,ki->ko", self.regression_,
                                                        self.means_[:, ins])
        # Eq. 3.8: Σ̂_k = Σ_oo − Σ_oi Σ_ii⁻¹ Σ_io.
        self.cond_cov_ = s_oo - self.regression_ @ s_oi.transpose(0, 2, 1)
        k, i = len(self.weights_), len(ins)
        # Flattened forms so that one query is a couple of matrix-vector products.
        self._in_prec_flat = self.in_prec_chol_.transpose(1, 0, 2).reshape(i, k * i)
        self._reg_flat = self.regression_.transpose(2, 0, 1).reshape(i, k * len(outs))

    def _check_fitted(self) -> None:
        if not hasattr(self, "weights_"):
            raise NotFittedError(f"this {type(self).__name__} is not fitted yet; call fit() or "
                                 "from_arrays() first")

    # ------------------------------------------------------------------ inference

    def log_likelihood(self, X: Any) -> np.ndarray:
        """Log-density of rows ``X`` (n, D) in physical units, (n,); ln of 1/(units of X)."""
        self._check_fitted()
        X = check_rows(X, self.n_features_in_, "X")
        z = (X - self.data_mean_) / self.data_scale_
        y = np.matmul(z[None], self.prec_chol_) - self._mean_prec[:, None, :]
        log_comp = self.log_norm_[:, None] - 0.5 * np.einsum("knd,knd->kn", y, y)
        out: np.ndarray = logsumexp(log_comp, axis=0)
        return out

    def predict(self, x_in: Any, *, return_cov: bool = False) -> Any:
        """GMR (Eqs. 3.7–3.10): E[x_out | x_in] in physical units.

        ``x_in`` is one query (I,) → (O,), or a batch (n, I) → (n, O), with I and O the input
        and output dimensions. With ``return_cov`` also Eq. 3.9's Σ_k β_k² Σ̂_k, (O, O) or
        (n, O, O), in physical units (the thesis' formula, not the mixture's exact variance).
        """
        self._check_fitted()
        if len(self.in_dims_) == 0:
            raise ValueError("this GMM has no input_dims; set input_dims to use predict()")
        x = np.asarray(x_in, dtype=float)
        n_in = len(self.in_dims_)
        if x.ndim == 1 and x.shape[0] == n_in and np.isfinite(x).all():
            return self._predict_one(x, return_cov)
        x = check_rows(x[None] if x.ndim == 1 else x, n_in, "x_in")
        return self._predict_many(x, return_cov)

    def _predict_one(self, x: np.ndarray, return_cov: bool) -> Any:
        ins, outs = self.in_dims_, self.out_dims_
        z = (x - self.data_mean_[ins]) / self.data_scale_[ins]
        k = len(self.weights_)
        y = (z @ self._in_prec_flat).reshape(k, -1) - self._in_mean_prec
        log_beta = self.in_log_norm_ - 0.5 * np.einsum("kd,kd->k", y, y)
        beta = np.exp(log_beta - log_beta.max())
        beta /= beta.sum()
        mu = self.offset_ + (z @ self._reg_flat).reshape(k, -1)
        scale_o = self.data_scale_[outs]
        mean = self.data_mean_[outs] + scale_o * (beta @ mu)
        if not return_cov:
            return mean
        cov = np.einsum("k,kab->ab", beta * beta, self.cond_cov_) * np.outer(scale_o, scale_o)
        return mean, cov

    def _predict_many(self, x: np.ndarray, return_cov: bool) -> Any:
        ins, outs = self.in_dims_, self.out_dims_
        z = (x - self.data_mean_[ins]) / self.data_scale_[ins]
        y = np.matmul(z[None], self.in_prec_chol_) - self._in_mean_prec[:, None, :]
        log_beta = self.in_log_norm_[:, None] - 0.5 * np.einsum("knd,knd->kn", y, y)
        beta = np.exp(log_beta - log_beta.max(axis=0))
        beta /= beta.sum(axis=0)
        mu = self.offset_[:, None, :] + np.einsum("koi,ni->kno", self.regression_, z)
        scale_o = self.data_scale_[outs]
        mean = self.data_mean_[outs] + scale_o * np.einsum("kn,kno->no", beta, mu)
        if not return_cov:
            return mean
        cov = np.einsum("kn,kab->nab", beta * beta, self.cond_cov_) * np.outer(scale_o, scale_o)
        return mean, cov

    def physical_parameters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Priors (K,), means (K, D) and covariances (K, D, D) in physical units."""
        self._check_fitted()
        s = self.data_scale_
        return (self.weights_.copy(), self.data_mean_ + self.means_ * s,
                self.covariances_ * s[None, :, None] * s[None, None, :])

    # ------------------------------------------------------------------ arrays

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Everything needed to rebuild the model, as plain arrays (for an npz, no pickle)."""
        self._check_fitted()
        ins = np.zeros(0, dtype=np.int64) if self.input_dims is None \
            else np.asarray(self.input_dims, dtype=np.int64)
        return {
            "weights": self.weights_.copy(),
            "means": self.means_.copy(),
            "covariances": self.covariances_.copy(),
            "data_mean": self.data_mean_.copy(),
            "data_scale": self.data_scale_.copy(),
            "input_dims": ins,
            "reg_covar": np.asarray(float(self.reg_covar)),
            "converged": np.asarray(self.converged_),
            "n_iter": np.asarray(self.n_iter_, dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> GMM:
        """The model :meth:`to_arrays` saved; a ``ValueError`` names a missing array."""
        required = ("weights", "means", "covariances", "data_mean", "data_scale", "input_dims")
        missing = [key for key in required if key not in arrays]
        if missing:
            raise ValueError(f"GMM arrays: missing {', '.join(missing)}")
        ins = np.asarray(arrays["input_dims"], dtype=int)
        model = cls.from_parameters(arrays["weights"], arrays["means"], arrays["covariances"],
                                    input_dims=tuple(ins.tolist()) if len(ins) else None,
                                    data_mean=arrays["data_mean"],
                                    data_scale=arrays["data_scale"])
        model.n_components = len(model.weights_)
        if "reg_covar" in arrays:
            model.reg_covar = float(arrays["reg_covar"])
        model.converged_ = bool(arrays.get("converged", True))
        model.n_iter_ = int(arrays.get("n_iter", 0))
        return model


def _scaler(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = X.mean(axis=0)
    scale = X.std(axis=0)
    # A constant column keeps unit scale; reg_covar then gives it a narrow spread.
    return mean, np.where(scale > 0, scale, 1.0)


def _fit_sklearn(Z: np.ndarray, k: int, reg_covar: float, max_iter: int, tol: float,
                 n_init: int, seed: int) -> GaussianMixture:
    sk = GaussianMixture(k, covariance_type="full", init_params="kmeans", reg_covar=reg_covar,
                         max_iter=max_iter, tol=tol, n_init=n_init, random_state=seed)
    with threadpool_limits(1):
        sk.fit(Z)
    return sk


# ---------------------------------------------------------------------- model selection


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
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> Selection:
        missing = [k for k in ("candidates", "bic", "cv_mean", "cv_se", "scalars")
                   if k not in arrays]
        if missing:
            raise ValueError(f"Selection arrays: missing {', '.join(missing)}")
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
) -> Selection:
    """Number of components by BIC, checked by ``n_folds``-fold cross-validation.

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
    cap is kept without a warning). Measured on two shared cores, the default 13 candidates
    on 800 rows of 4- or 6-D cycle data take 2–5 s.
    """
    t0 = time.perf_counter()
    X = check_rows(X, None, "X")
    cands = np.asarray(sorted(set(int(c) for c in candidates)), dtype=int)
    if len(cands) == 0 or cands[0] < 1:
        raise ValueError(f"candidates must be integers ≥ 1, found {candidates!r}")
    if n_folds < 2 or max_rows < 2 * n_folds:
        raise ValueError("n_folds must be ≥ 2 and max_rows ≥ 2 × n_folds")
    g = None if groups is None else np.asarray(groups).reshape(-1)
    if g is not None and len(g) != len(X):
        raise ValueError(f"groups: expected {len(X)} labels, found {len(g)}")
    stride = max(1, math.ceil(len(X) / max_rows))
    Xs = X[::stride]
    gs = None if g is None else g[::stride]
    if len(Xs) < 2 * n_folds:
        raise ValueError(f"X: {len(X)} rows are too few for {n_folds}-fold cross-validation")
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
            for j, (tr, te) in enumerate(folds):
                sk = _fit_sklearn(Z[tr], k, reg_covar, max_iter, tol, 1, random_state)
                cv[i, j] = sk.score(Z[te]) - log_jac
    if not np.isfinite(bic).any():
        raise ValueError(f"X: {len(Xs)} scan rows are too few for any of {cands.tolist()}")
    feasible = np.isfinite(bic)
    cv_mean = np.where(feasible, np.nanmean(np.where(feasible[:, None], cv, 0.0), axis=1),
                       np.nan)
    cv_se = np.where(feasible, np.nanstd(np.where(feasible[:, None], cv, 0.0), axis=1, ddof=1)
                     / math.sqrt(n_folds), np.nan)
    i_bic = int(np.argmin(bic))
    i_cv = int(np.nanargmax(cv_mean))
    agrees = bool(cv_mean[i_bic] >= cv_mean[i_cv] - cv_se[i_cv])
    return Selection(cands, bic, cv_mean, cv_se, int(cands[i_bic]), int(cands[i_cv]), agrees,
                     stride, len(Xs), n_folds, grouped, time.perf_counter() - t0)
