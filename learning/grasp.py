"""Grasp model for familiar objects: GMM over (h, o, θ), projection, GMR (thesis §3.2.2–3.2.3).

A grasp is the hand configuration q = (h, o) and the finger joints θ, all in the object frame:

- h, hand position (3,), m;
- o, hand orientation as the 6-D continuous representation of :mod:`learning.rotations`
  (why not quaternions or Euler angles: docs/learning.md). A point of the model (a mean, a
  projected point) need not be orthonormal; ``o6_to_matrix`` maps it back to a rotation;
- θ, finger joints (n_theta,), rad; the hand defines how many (4 for a Barrett-like hand:
  spread and three flexions).

:class:`GraspModel` fits a :class:`learning.gmm.GMM` on rows [h, o6, θ] and plans a grasp
from any starting q in closed form: keep q if it is within ``sigma`` standard deviations
(Mahalanobis) of some component, else project it onto the ``sigma`` boundary of the nearest
component along the line to that component's mean (Eqs. 3.15–3.17), then predict θ by GMR
at the projected point (Eqs. 3.19–3.23).

Example
-------
>>> model = GraspModel(n_components=8, random_state=0).fit(X)   # X (n, 9 + n_theta)
>>> plan = model.plan(pose_to_q([0.2, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]))
>>> plan.position, plan.quaternion_wxyz, plan.theta
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from learning.base import (
    Constraint,
    Estimator,
    Integral,
    Interval,
    Options,
    Real,
    check_rows,
)
from learning.errors import ParameterError
from learning.gmm import GMM, SEED
from learning.model_selection import DEFAULT_CANDIDATES, Selection, select_n_components
from learning.rotations import matrix_to_quat, o6_to_matrix, o6_to_quat, quat_to_o6

__all__ = [
    "N_Q",
    "GraspModel",
    "GraspPlan",
    "GraspPlans",
    "QComponents",
    "check_q",
    "pose_to_q",
]

N_Q = 9  # h (3) + o6 (6)
_O6_TOL = 1e-3


def pose_to_q(position: Any, quaternion_wxyz: Any) -> np.ndarray:
    """Query q (..., 9) = [h, o6] from hand positions (..., 3), m, and quaternions (..., 4)."""
    h = np.asarray(position, dtype=float)
    if h.shape[-1] != 3:
        raise ParameterError(f"position: expected (..., 3), found shape {h.shape}")
    o6 = quat_to_o6(quaternion_wxyz)
    lead = np.broadcast_shapes(h.shape[:-1], o6.shape[:-1])
    return np.concatenate([np.broadcast_to(h, lead + (3,)), np.broadcast_to(o6, lead + (6,))],
                          axis=-1)


# ---------------------------------------------------------------------- results


@dataclass(frozen=True, eq=False)
class GraspPlan:
    """One planned grasp.

    Attributes
    ----------
    position : ndarray (3,)
        Hand position h* in the object frame, m.
    quaternion_wxyz : ndarray (4,)
        Hand orientation after Gram–Schmidt of o6*, w ≥ 0.
    theta : ndarray (n_theta,)
        Finger joints by GMR at q*, rad.
    q : ndarray (9,)
        q* = [h*, o6*] as planned (o6* not re-orthonormalised; θ was predicted here).
    membership : float
        f(q) of the query (Eq. 3.13), before any projection.
    projected : bool
        The query was outside every component's ``sigma`` boundary and was projected.
    component : int
        The nearest component (Mahalanobis); q* lies on its boundary when ``projected``.
    mahalanobis : float
        Mahalanobis distance of the query to that component.
    """

    position: np.ndarray
    quaternion_wxyz: np.ndarray
    theta: np.ndarray
    q: np.ndarray
    membership: float
    projected: bool
    component: int
    mahalanobis: float


@dataclass(frozen=True, eq=False)
class GraspPlans:
    """Many planned grasps: the fields of :class:`GraspPlan` stacked along a first axis n."""

    position: np.ndarray
    quaternion_wxyz: np.ndarray
    theta: np.ndarray
    q: np.ndarray
    membership: np.ndarray
    projected: np.ndarray
    component: np.ndarray
    mahalanobis: np.ndarray

    def __len__(self) -> int:
        return len(self.position)

    def __getitem__(self, i: int) -> GraspPlan:
        return GraspPlan(self.position[i], self.quaternion_wxyz[i], self.theta[i], self.q[i],
                         float(self.membership[i]), bool(self.projected[i]),
                         int(self.component[i]), float(self.mahalanobis[i]))


# ---------------------------------------------------------------------- stacked components


@dataclass(frozen=True)
class QComponents:
    """q-marginals of K components in physical units, laid out for one-product queries.

    ``prec`` (K, 9, 9) are upper factors U_k with Σ_qq,k⁻¹ = U_k U_kᵀ, so the squared
    Mahalanobis distance is ‖(q − μ_k)ᵀ U_k‖²; Mahalanobis distance is affine-invariant, so
    physical and normalised units give the same number.
    """

    means: np.ndarray
    prec: np.ndarray
    mean_prec: np.ndarray
    prec_flat: np.ndarray

    @classmethod
    def from_gmms(cls, gmms: Sequence[GMM]) -> QComponents:
        means, precs = [], []
        for g in gmms:
            ins = g.in_dims_
            s, m = g.data_scale_[ins], g.data_mean_[ins]
            means.append(m + g.means_[:, ins] * s)
            # z = (q − m)/s, so zᵀU = qᵀ diag(1/s) U − …: physical factor rows divided by s.
            precs.append(g.in_prec_chol_ / s[None, :, None])
        mu, prec = np.concatenate(means), np.concatenate(precs)
        k, d = mu.shape
        return cls(mu, prec, np.einsum("kd,kde->ke", mu, prec),
                   prec.transpose(1, 0, 2).reshape(d, k * d))

    def mahalanobis_sq_one(self, q: np.ndarray) -> np.ndarray:
        """(K,) for one q (9,)."""
        y = (q @ self.prec_flat).reshape(self.mean_prec.shape) - self.mean_prec
        out: np.ndarray = np.einsum("kd,kd->k", y, y)
        return out

    def mahalanobis_sq(self, Q: np.ndarray) -> np.ndarray:
        """(n, K) for queries Q (n, 9)."""
        y = (Q @ self.prec_flat).reshape(len(Q), *self.mean_prec.shape) - self.mean_prec
        out: np.ndarray = np.einsum("nkd,nkd->nk", y, y)
        return out

    def project(self, Q: np.ndarray, d: np.ndarray, k: np.ndarray, sigma: float) -> np.ndarray:
        """Eqs. 3.15–3.17 for rows Q (n, 9) onto component k (n,) with distances d (n,).

        q* = q + α (q − μ) and (q* − μ)ᵀ Σ⁻¹ (q* − μ) = σ² give (1 + α) d = σ, so
        α = σ/d − 1 (the root between q and μ) and q* = μ + σ (q − μ)/d.
        """
        mu = self.means[k]
        out: np.ndarray = mu + (sigma / d)[:, None] * (Q - mu)
        return out


def check_q(q: Any, name: str) -> np.ndarray:
    """One query ``q`` (9,) = [h, o6], finite; a ``ParameterError`` names ``name``."""
    arr = np.asarray(q, dtype=float)
    if arr.shape != (N_Q,):
        raise ParameterError(f"{name}: expected shape ({N_Q},) = [h (3), o6 (6)], found "
                             f"{arr.shape}; pose_to_q() builds it from a position and quaternion")
    if not np.isfinite(arr).all():
        raise ParameterError(f"{name}: NaN or infinity")
    return arr


def _check_o6_rows(o6: np.ndarray, name: str) -> None:
    """Rows must be (near) orthonormal column pairs; a quaternion or Euler angles are not."""
    a1, a2 = o6[:, :3], o6[:, 3:]
    err = np.maximum.reduce([np.abs(np.einsum("ni,ni->n", a1, a1) - 1),
                             np.abs(np.einsum("ni,ni->n", a2, a2) - 1),
                             np.abs(np.einsum("ni,ni->n", a1, a2))])
    bad = np.flatnonzero(err > _O6_TOL)
    if len(bad):
        raise ParameterError(f"{name}: {len(bad)} row(s) whose columns 3:9 are not two orthonormal "
                             f"vectors (first at row {bad[0]}); expected o6 from quat_to_o6()")


# ---------------------------------------------------------------------- model


class GraspModel(Estimator):
    """GMM grasp distribution over [h, o6, θ] with closed-form grasp planning (§3.2).

    Parameters
    ----------
    n_components : int or None
        K. ``None``: chosen by BIC over ``candidates`` and checked by 5-fold cross-validation
        (:func:`learning.gmm.select_n_components`); the scan is kept in ``selection_``.
    candidates : tuple of int
        Component counts the BIC scan tries.
    sigma : float
        Membership threshold and projection boundary in standard deviations (Mahalanobis);
        the thesis uses 1 (cut-off η = exp(−σ²/2), Eq. 3.16; what that means in 9-D:
        docs/learning.md).
    metric : {"mahalanobis", "euclidean"}
        How "nearest component" is measured for a query outside the model. The thesis uses
        the Mahalanobis distance of q to each component (§3.2.3 and §3.6): since the projected
        point lies on the σ boundary along the line to the mean, that is also the nearest
        projected point in each component's own metric (distance d_k − σ). "euclidean" picks
        the projected point nearest to q in the model's z-scored units.
    reg_covar, random_state : float, int
        Passed to :class:`learning.gmm.GMM`.

    Attributes
    ----------
    gmm_ : GMM
        Fitted on [h, o6, θ] with ``input_dims = range(9)``.
    n_components_, n_theta_ : int
    selection_ : Selection or None
        The BIC/CV scan when K was chosen by it.
    """

    _parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "n_components": [Interval(Integral, 1, None), None],
        "sigma": [Interval(Real, 0, None, closed="neither")],
        "metric": [Options({"mahalanobis", "euclidean"})],
        "reg_covar": [Interval(Real, 0, None, closed="neither")],
        "random_state": [SEED],
    }
    _fitted_attribute: ClassVar[str] = "gmm_"

    def __init__(
        self,
        n_components: int | None = None,
        *,
        candidates: tuple[int, ...] = DEFAULT_CANDIDATES,
        sigma: float = 1.0,
        metric: str = "mahalanobis",
        reg_covar: float = 1e-4,
        random_state: int = 0,
    ) -> None:
        self.n_components = n_components
        self.candidates = candidates
        self.sigma = sigma
        self.metric = metric
        self.reg_covar = reg_covar
        self.random_state = random_state

    def fit(self, X: Any, *, groups: Any = None) -> GraspModel:
        """Fit on grasps ``X`` (n, 9 + n_theta) = [h (m), o6, θ (rad)]; returns ``self``.

        ``groups`` (n,), optional: labels that keep related rows in one CV fold.
        """
        self._validate_params()
        X = check_rows(X, None, "X")
        if X.shape[1] < N_Q + 1:
            raise ParameterError(f"X: expected 9 + n_theta ≥ 10 columns [h, o6, θ], found "
                                 f"{X.shape[1]}")
        _check_o6_rows(X[:, 3:N_Q], "X")
        self.selection_: Selection | None = None
        k = self.n_components
        if k is None:
            self.selection_ = select_n_components(X, self.candidates, groups=groups,
                                                  reg_covar=self.reg_covar,
                                                  random_state=self.random_state)
            k = self.selection_.n_components
        gmm = GMM(int(k), input_dims=tuple(range(N_Q)), reg_covar=self.reg_covar,
                  random_state=self.random_state).fit(X)
        self._set(gmm)
        return self

    def _set(self, gmm: GMM) -> None:
        self.gmm_ = gmm
        self.n_components_ = len(gmm.weights_)
        self.n_theta_ = gmm.n_features_in_ - N_Q
        self._qc = QComponents.from_gmms([gmm])
        ins = gmm.in_dims_
        self._z_scale = gmm.data_scale_[ins]

    # ------------------------------------------------------------------ inference

    def mahalanobis(self, Q: Any) -> np.ndarray:
        """Mahalanobis distance of each query to each component's q-marginal.

        ``Q`` (9,) → (K,), or (n, 9) → (n, K).
        """
        self.check_is_fitted()
        arr = np.asarray(Q, dtype=float)
        if arr.ndim == 1:
            return np.sqrt(self._qc.mahalanobis_sq_one(check_q(arr, "q")))
        return np.sqrt(self._qc.mahalanobis_sq(check_rows(arr, N_Q, "Q")))

    def membership(self, Q: Any) -> Any:
        """Eqs. 3.13–3.14: f(q) = Σ_k exp(−½ d_k²), priors ignored, each term in [0, 1].

        ``Q`` (9,) → float, or (n, 9) → (n,). A query belongs to the model when
        f(q) > η = exp(−σ²/2) is met by one term, i.e. min_k d_k < σ (:meth:`belongs`).
        """
        d = self.mahalanobis(Q)
        f = np.exp(-0.5 * d * d).sum(axis=-1)
        return float(f) if np.ndim(f) == 0 else f

    def belongs(self, Q: Any) -> Any:
        """Whether the Mahalanobis distance to some component is < ``sigma``: bool or (n,)."""
        d = self.mahalanobis(Q)
        out = d.min(axis=-1) < self.sigma
        return bool(out) if np.ndim(out) == 0 else out

    def _choose(self, Q: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Component per row (n,) by the configured metric, for rows Q (n, 9), d (n, K)."""
        if self.metric == "mahalanobis":
            out: np.ndarray = np.argmin(d, axis=1)
            return out
        # Euclidean in z-scored units: ‖q − q_k*‖ = ‖q − μ_k‖ · max(1 − σ/d_k, 0).
        diff = (Q[:, None, :] - self._qc.means[None]) / self._z_scale
        e = np.linalg.norm(diff, axis=2) * np.maximum(1 - self.sigma / d, 0.0)
        return np.argmin(e, axis=1)

    def plan(self, q: Any) -> GraspPlan:
        """Plan one grasp from the starting hand configuration ``q`` (9,) = [h, o6].

        If q belongs (some d_k < σ) it is kept; else it is projected onto the σ boundary of
        the nearest component (Eqs. 3.15–3.17). θ is GMR at q* with all components
        (Eqs. 3.19–3.23); the returned orientation is o6* after Gram–Schmidt.
        """
        self.check_is_fitted()
        q = check_q(q, "q")
        d2 = self._qc.mahalanobis_sq_one(q)
        if self.metric == "mahalanobis":
            k = int(np.argmin(d2))
        else:
            k = int(self._choose(q[None], np.sqrt(d2)[None])[0])
        d = math.sqrt(d2[k])
        membership = float(np.exp(-0.5 * d2).sum())
        projected = bool(np.sqrt(d2.min()) >= self.sigma)
        if projected:
            mu = self._qc.means[k]
            q = mu + (self.sigma / d) * (q - mu)
        theta = self.gmm_.predict(q)
        return GraspPlan(q[:3].copy(), o6_to_quat(q[3:]), theta, q, membership,
                         projected, k, d)

    def plan_batch(self, Q: Any) -> GraspPlans:
        """:meth:`plan` for rows ``Q`` (n, 9), in one pass (no Python loop over queries)."""
        self.check_is_fitted()
        Q = check_rows(Q, N_Q, "Q")
        d = np.sqrt(self._qc.mahalanobis_sq(Q))
        k = self._choose(Q, d)
        rows = np.arange(len(Q))
        dk = d[rows, k]
        projected = d.min(axis=1) >= self.sigma
        q_star = np.where(projected[:, None], self._qc.project(Q, dk, k, self.sigma), Q)
        theta = self.gmm_.predict(q_star)
        quat = matrix_to_quat(o6_to_matrix(q_star[:, 3:]))
        return GraspPlans(q_star[:, :3].copy(), quat, theta, q_star,
                          np.exp(-0.5 * d * d).sum(axis=1), projected, k, dk)

    # ------------------------------------------------------------------ validation

    def boundary_points(self, per_component: int, rng: np.random.Generator) -> np.ndarray:
        """``per_component`` grasps q (K·per_component, 9) on each component's ``sigma``
        boundary, in uniformly random directions of its whitened space, component by
        component: where planning puts a projected query (Eq. 3.17). θ for them is GMR
        (``gmm_.predict``)."""
        self.check_is_fitted()
        qc = self._qc
        k = len(qc.means)
        z = rng.normal(size=(k, per_component, N_Q))
        z *= self.sigma / np.linalg.norm(z, axis=2, keepdims=True)
        # (q − μ)ᵀ U = z with Σ⁻¹ = U Uᵀ, so q − μ = U⁻ᵀ z
        dq = np.linalg.solve(qc.prec.transpose(0, 2, 1)[:, None], z[..., None])[..., 0]
        out: np.ndarray = (qc.means[:, None, :] + dq).reshape(-1, N_Q)
        return out

    def pruned(self, keep: Any) -> GraspModel:
        """A copy with only the components ``keep`` (K,) bool, priors renormalised: a
        component whose σ-boundary grasps failed in simulation plans nothing then."""
        self.check_is_fitted()
        mask = np.asarray(keep, dtype=bool)
        if mask.shape != (self.n_components_,) or not mask.any():
            raise ParameterError(f"keep: expected ({self.n_components_},) booleans with at least "
                                 f"one True, got shape {mask.shape}")
        g = self.gmm_
        weights = g.weights_[mask] / g.weights_[mask].sum()
        gmm = GMM.from_parameters(weights, g.means_[mask], g.covariances_[mask],
                                  input_dims=tuple(range(N_Q)), data_mean=g.data_mean_,
                                  data_scale=g.data_scale_)
        gmm.reg_covar = g.reg_covar
        model = GraspModel(int(mask.sum()), sigma=self.sigma, metric=self.metric,
                           reg_covar=self.reg_covar, random_state=self.random_state)
        model.selection_ = self.selection_
        model._set(gmm)
        return model

    # ------------------------------------------------------------------ arrays

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for an npz (no pickle): the GMM's, prefixed ``gmm_``, and settings."""
        self.check_is_fitted()
        out = {f"gmm_{key}": value for key, value in self.gmm_.to_arrays().items()}
        out["sigma"] = np.asarray(float(self.sigma))
        out["metric"] = np.asarray(self.metric)
        if self.selection_ is not None:
            out.update({f"selection_{key}": v for key, v in self.selection_.to_arrays().items()})
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> GraspModel:
        """The model :meth:`to_arrays` saved; a ``ParameterError`` names what is missing."""
        gmm_arrays = {key[4:]: v for key, v in arrays.items() if key.startswith("gmm_")}
        if not gmm_arrays:
            raise ParameterError("GraspModel arrays: missing gmm_* arrays")
        gmm = GMM.from_arrays(gmm_arrays)
        if gmm.in_dims_.tolist() != list(range(N_Q)):
            raise ParameterError(f"GraspModel arrays: expected input_dims 0..8, found "
                                 f"{gmm.in_dims_.tolist()}")
        model = cls(len(gmm.weights_), sigma=float(arrays.get("sigma", 1.0)),
                    metric=str(arrays.get("metric", "mahalanobis")), reg_covar=gmm.reg_covar)
        model._validate_params()
        sel = {key[10:]: v for key, v in arrays.items() if key.startswith("selection_")}
        model.selection_ = Selection.from_arrays(sel) if sel else None
        model._set(gmm)
        return model
