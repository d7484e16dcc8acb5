"""Gaussian mixture models and Gaussian mixture regression (thesis §3.2.2, Eqs. 3.5–3.10).

A :class:`GMM` is fitted by scikit-learn's EM (``GaussianMixture``, full covariances, k-means
initialisation) on data z-scored per dimension, always with one BLAS thread (see
docs/learning.md). The model keeps the scaler, so every query is in
physical units, and it precomputes per component what inference needs: precision Cholesky
factors and log-determinants for the joint density, and, for GMR on the chosen input
dimensions, the regression matrices Σ_oi Σ_ii⁻¹ and the input-marginal precision factors.

Densities are reported in physical units: ``log_likelihood`` includes the Jacobian of the
normalisation, −Σ_d log σ_d, so it is the log-density of the data as recorded.

:func:`learning.model_selection.select_n_components` picks the number of components.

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
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np
from scipy.linalg import solve_triangular
from scipy.special import logsumexp
from sklearn.mixture import GaussianMixture
from threadpoolctl import threadpool_limits

from learning.base import (
    Constraint,
    Estimator,
    Integral,
    Interval,
    Real,
    check_rows,
    require_arrays,
)
from learning.errors import ParameterError

__all__ = ["GMM", "SEED"]

_LOG_2PI = math.log(2.0 * math.pi)
#: A seed scikit-learn accepts.
SEED = Interval(Integral, 0, 2**32 - 1, closed="both")


def _check_positive_definite(cov: np.ndarray, what: str) -> np.ndarray:
    """Batched lower Cholesky factors of ``cov`` (K, d, d)."""
    try:
        return np.linalg.cholesky(cov)
    except np.linalg.LinAlgError as exc:
        raise ParameterError(f"{what} is not positive definite; increase reg_covar or use "
                             "fewer components") from exc


def _precision_cholesky(cov: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Upper factors U with Σ⁻¹ = U Uᵀ (K, d, d) and ½ log|Σ⁻¹| = Σ log diag U (K,)."""
    chol = _check_positive_definite(cov, what)
    eye = np.eye(cov.shape[-1])
    prec = np.stack([solve_triangular(c, eye, lower=True).T for c in chol])
    half_log_det = np.log(np.diagonal(prec, axis1=1, axis2=2)).sum(axis=1)
    return prec, half_log_det


class GMM(Estimator):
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

    _parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "n_components": [Interval(Integral, 1, None)],
        "reg_covar": [Interval(Real, 0, None, closed="neither")],
        "max_iter": [Interval(Integral, 1, None)],
        "tol": [Interval(Real, 0, None, closed="neither")],
        "n_init": [Interval(Integral, 1, None)],
        "random_state": [SEED],
    }
    _fitted_attribute: ClassVar[str] = "weights_"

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

    def fit(self, X: Any) -> GMM:
        """Fit on rows ``X`` (n_samples, n_features) in physical units; returns ``self``."""
        self._validate_params()
        X = check_rows(X, None, "X")
        if X.shape[0] < self.n_components:
            raise ParameterError(f"n_components: X has {X.shape[0]} rows and cannot fit "
                                 f"{self.n_components} components; use n_components ≤ "
                                 f"{X.shape[0]}")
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
            raise ParameterError(f"means: expected (K, D), found shape {means.shape}")
        k, d = means.shape
        weights = np.asarray(weights, dtype=float)
        covariances = np.asarray(covariances, dtype=float)
        if weights.shape != (k,) or covariances.shape != (k, d, d):
            raise ParameterError(f"weights, covariances: expected ({k},) and ({k}, {d}, {d}), "
                                 f"found {weights.shape} and {covariances.shape}")
        if not (np.isfinite(weights).all() and (weights > 0).all()):
            raise ParameterError(f"weights: expected finite values > 0, found "
                                 f"{weights.tolist()}")
        mean = np.zeros(d) if data_mean is None else np.asarray(data_mean, dtype=float)
        scale = np.ones(d) if data_scale is None else np.asarray(data_scale, dtype=float)
        if mean.shape != (d,) or scale.shape != (d,) or not (scale > 0).all():
            raise ParameterError(f"data_mean, data_scale: expected ({d},) each with scale > 0, "
                                 f"found {mean.shape} and {scale.shape}")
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
            raise ParameterError(f"input_dims must be distinct indices in [0, {d}) leaving at "
                                 f"least one output, got {self.input_dims!r}")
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

    # ------------------------------------------------------------------ inference

    def log_likelihood(self, X: Any) -> np.ndarray:
        """Log-density of rows ``X`` (n, D) in physical units, (n,); ln of 1/(units of X)."""
        self.check_is_fitted()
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
        self.check_is_fitted()
        if len(self.in_dims_) == 0:
            raise ParameterError("this GMM has no input_dims; set input_dims to use predict()")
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
        # (k, n, o) by a batched matmul: 12x faster than the same einsum at n = 10,000
        mu = self.offset_[:, None, :] + np.matmul(z, self.regression_.transpose(0, 2, 1))
        scale_o = self.data_scale_[outs]
        mean = self.data_mean_[outs] + scale_o * np.einsum("kn,kno->no", beta, mu)
        if not return_cov:
            return mean
        cov = np.einsum("kn,kab->nab", beta * beta, self.cond_cov_) * np.outer(scale_o, scale_o)
        return mean, cov

    def physical_parameters(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Priors (K,), means (K, D) and covariances (K, D, D) in physical units."""
        self.check_is_fitted()
        s = self.data_scale_
        return (self.weights_.copy(), self.data_mean_ + self.means_ * s,
                self.covariances_ * s[None, :, None] * s[None, None, :])

    # ------------------------------------------------------------------ arrays

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Everything needed to rebuild the model, as plain arrays (for an npz, no pickle)."""
        self.check_is_fitted()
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
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> GMM:
        """The model :meth:`to_arrays` saved; a ``ParameterError`` names a missing array."""
        require_arrays(arrays, ("weights", "means", "covariances", "data_mean", "data_scale",
                                "input_dims"), "GMM")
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
        try:
            sk.fit(Z)
        except ValueError as exc:   # a numerical failure, e.g. a collapsed covariance
            raise ParameterError(f"n_components={k}, reg_covar={reg_covar:g}: the EM fit on "
                                 f"{len(Z)} rows failed ({exc}); use fewer components or a "
                                 "larger reg_covar") from exc
    return sk
