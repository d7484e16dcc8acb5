"""Grasp model for familiar objects: GMM over (h, o, θ), projection, GMR (thesis §3.2.2–3.2.3).

A grasp is the hand configuration q = (h, o) and the finger joints θ, all in the object frame:

- h, hand position (3,), m;
- o, hand orientation as the 6-D continuous representation of Zhou et al. (2019, "On the
  continuity of rotation representations in neural networks"): the first two columns of the
  hand's rotation matrix, (R[:, 0], R[:, 1]). Nearby orientations are nearby numbers, which a
  Gaussian needs: quaternions cover each rotation twice (q and −q), so one cluster of grasps
  can split into two far-apart clouds, and axis–angle (or Euler angles) jump at ±π. A point of
  the model (a mean, a projected point) need not be orthonormal; :func:`o6_to_matrix` maps it
  back to a rotation by Gram–Schmidt;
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
from collections.abc import Sequence
from dataclasses import dataclass
from numbers import Integral, Real
from typing import Any, ClassVar

import numpy as np
from sklearn.exceptions import NotFittedError

from learning.gmm import (
    DEFAULT_CANDIDATES,
    GMM,
    Selection,
    check_parameter_types,
    check_rows,
    select_n_components,
)

__all__ = [
    "N_Q",
    "GraspModel",
    "GraspPlan",
    "GraspPlans",
    "matrix_to_quat",
    "o6_to_matrix",
    "pose_to_q",
    "quat_to_matrix",
    "quat_to_o6",
]

N_Q = 9  # h (3) + o6 (6)
_EPS_NORM = 1e-9
_O6_TOL = 1e-3


# ---------------------------------------------------------------------- rotations


def quat_to_matrix(q_wxyz: Any) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) w, x, y, z (normalised here)."""
    q = np.asarray(q_wxyz, dtype=float)
    if q.shape[-1] != 4:
        raise ValueError(f"q_wxyz: expected (..., 4), found shape {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not (np.isfinite(norm).all() and (norm > _EPS_NORM).all()):
        raise ValueError("q_wxyz: quaternions must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return np.stack(rows, axis=-1).reshape(q.shape[:-1] + (3, 3))


def quat_to_o6(q_wxyz: Any) -> np.ndarray:
    """6-D orientation (..., 6) = first two columns of the rotation of ``q_wxyz`` (..., 4).

    q and −q give the same o6 (no double cover).
    """
    r = quat_to_matrix(q_wxyz)
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def o6_to_matrix(o6: Any) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from 6-D orientations (..., 6) by Gram–Schmidt.

    b1 = a1/|a1|, b2 = (a2 − (b1·a2) b1)/|…|, b3 = b1 × b2, R = [b1 b2 b3] (columns). A
    ``ValueError`` names the first row whose a1 is near zero or whose a2 is parallel to a1.
    """
    v = np.asarray(o6, dtype=float)
    if v.shape[-1] != 6:
        raise ValueError(f"o6: expected (..., 6), found shape {v.shape}")
    a1, a2 = v[..., :3], v[..., 3:]
    n1 = np.sqrt(np.einsum("...i,...i->...", a1, a1))
    b1 = a1 / np.where(n1 > _EPS_NORM, n1, 1.0)[..., None]
    u2 = a2 - np.einsum("...i,...i->...", b1, a2)[..., None] * b1
    n2 = np.sqrt(np.einsum("...i,...i->...", u2, u2))
    bad = ~((n1 > _EPS_NORM) & (n2 > _EPS_NORM))
    if bad.any():
        first = np.argwhere(np.atleast_1d(bad))[0].tolist()
        raise ValueError(f"o6: row {first} is degenerate (first column near zero or columns "
                         "parallel); no rotation")
    b2 = u2 / n2[..., None]
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def matrix_to_quat(r: Any) -> np.ndarray:
    """Unit quaternions (..., 4) w, x, y, z with w ≥ 0 of rotation matrices (..., 3, 3).

    Shepperd's method: each row uses the largest of 1 + trace and the 1 + 2 R_ii − trace, so
    no division is by a small number.
    """
    m = np.asarray(r, dtype=float)
    if m.shape[-2:] != (3, 3):
        raise ValueError(f"r: expected (..., 3, 3), found shape {m.shape}")
    flat = m.reshape(-1, 3, 3)
    m00, m11, m22 = flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([1 + tr, 1 + 2 * m00 - tr, 1 + 2 * m11 - tr, 1 + 2 * m22 - tr], axis=1)
    case = np.argmax(cand, axis=1)
    s = np.sqrt(np.maximum(cand[np.arange(len(flat)), case], 1e-300))  # s = 2 |q_case|
    d21, d02, d10 = flat[:, 2, 1] - flat[:, 1, 2], flat[:, 0, 2] - flat[:, 2, 0], \
        flat[:, 1, 0] - flat[:, 0, 1]
    s21, s02, s10 = flat[:, 2, 1] + flat[:, 1, 2], flat[:, 0, 2] + flat[:, 2, 0], \
        flat[:, 1, 0] + flat[:, 0, 1]
    q = np.empty((len(flat), 4))
    # The other components are sums or differences of off-diagonals over 2 s.
    c0, c1, c2, c3 = (case == 0), (case == 1), (case == 2), (case == 3)
    q[c0] = np.stack([s[c0] / 2, d21[c0] / (2 * s[c0]), d02[c0] / (2 * s[c0]),
                      d10[c0] / (2 * s[c0])], axis=1)
    q[c1] = np.stack([d21[c1] / (2 * s[c1]), s[c1] / 2, s10[c1] / (2 * s[c1]),
                      s02[c1] / (2 * s[c1])], axis=1)
    q[c2] = np.stack([d02[c2] / (2 * s[c2]), s10[c2] / (2 * s[c2]), s[c2] / 2,
                      s21[c2] / (2 * s[c2])], axis=1)
    q[c3] = np.stack([d10[c3] / (2 * s[c3]), s02[c3] / (2 * s[c3]), s21[c3] / (2 * s[c3]),
                      s[c3] / 2], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(m.shape[:-2] + (4,))


def pose_to_q(position: Any, quaternion_wxyz: Any) -> np.ndarray:
    """Query q (..., 9) = [h, o6] from hand positions (..., 3), m, and quaternions (..., 4)."""
    h = np.asarray(position, dtype=float)
    if h.shape[-1] != 3:
        raise ValueError(f"position: expected (..., 3), found shape {h.shape}")
    o6 = quat_to_o6(quaternion_wxyz)
    lead = np.broadcast_shapes(h.shape[:-1], o6.shape[:-1])
    return np.concatenate([np.broadcast_to(h, lead + (3,)), np.broadcast_to(o6, lead + (6,))],
                          axis=-1)


def _o6_to_quat_one(v: np.ndarray) -> np.ndarray:
    """Gram–Schmidt and quaternion of one o6 (6,) in plain floats (a few µs, not ~70)."""
    a1x, a1y, a1z, a2x, a2y, a2z = (float(c) for c in v)
    n1 = math.sqrt(a1x * a1x + a1y * a1y + a1z * a1z)
    if not n1 > _EPS_NORM:
        raise ValueError("o6: first column near zero; no rotation")
    b1x, b1y, b1z = a1x / n1, a1y / n1, a1z / n1
    dot = b1x * a2x + b1y * a2y + b1z * a2z
    u2x, u2y, u2z = a2x - dot * b1x, a2y - dot * b1y, a2z - dot * b1z
    n2 = math.sqrt(u2x * u2x + u2y * u2y + u2z * u2z)
    if not n2 > _EPS_NORM:
        raise ValueError("o6: columns parallel; no rotation")
    b2x, b2y, b2z = u2x / n2, u2y / n2, u2z / n2
    b3x, b3y, b3z = b1y * b2z - b1z * b2y, b1z * b2x - b1x * b2z, b1x * b2y - b1y * b2x
    # R = [b1 b2 b3] as columns: R[i][j] is b_{j+1}'s i-th coordinate. Shepperd's method.
    m00, m11, m22 = b1x, b2y, b3z
    m21, m12 = b2z, b3y
    m02, m20 = b3x, b1z
    m10, m01 = b1y, b2x
    tr = m00 + m11 + m22
    cand = (1 + tr, 1 + 2 * m00 - tr, 1 + 2 * m11 - tr, 1 + 2 * m22 - tr)
    c = max(range(4), key=cand.__getitem__)
    s = math.sqrt(cand[c])
    f = 0.5 / s
    if c == 0:
        q = (0.5 * s, (m21 - m12) * f, (m02 - m20) * f, (m10 - m01) * f)
    elif c == 1:
        q = ((m21 - m12) * f, 0.5 * s, (m10 + m01) * f, (m02 + m20) * f)
    elif c == 2:
        q = ((m02 - m20) * f, (m10 + m01) * f, 0.5 * s, (m21 + m12) * f)
    else:
        q = ((m10 - m01) * f, (m02 + m20) * f, (m21 + m12) * f, 0.5 * s)
    sign = -1.0 if q[0] < 0 else 1.0
    norm = sign / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array([q[0] * norm, q[1] * norm, q[2] * norm, q[3] * norm])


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


def _check_q(q: Any, name: str) -> np.ndarray:
    arr = np.asarray(q, dtype=float)
    if arr.shape != (N_Q,):
        raise ValueError(f"{name}: expected shape ({N_Q},) = [h (3), o6 (6)], found "
                         f"{arr.shape}; pose_to_q() builds it from a position and quaternion")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: NaN or infinity")
    return arr


def _check_o6_rows(o6: np.ndarray, name: str) -> None:
    """Rows must be (near) orthonormal column pairs; a quaternion or Euler angles are not."""
    a1, a2 = o6[:, :3], o6[:, 3:]
    err = np.maximum.reduce([np.abs(np.einsum("ni,ni->n", a1, a1) - 1),
                             np.abs(np.einsum("ni,ni->n", a2, a2) - 1),
                             np.abs(np.einsum("ni,ni->n", a1, a2))])
    bad = np.flatnonzero(err > _O6_TOL)
    if len(bad):
        raise ValueError(f"{name}: {len(bad)} row(s) whose columns 3:9 are not two orthonormal "
                         f"vectors (first at row {bad[0]}); expected o6 from quat_to_o6()")


# ---------------------------------------------------------------------- model


class GraspModel:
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
        the thesis uses 1 (cut-off η = exp(−σ²/2), Eq. 3.16). In the 9-D q space a
        component's own data has d² ~ χ²₉, so only ~0.06 % of it lies within 1 σ: nearly
        every query, training grasps included, is projected onto a boundary.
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

    _parameter_constraints: ClassVar[dict[str, tuple[type, ...]]] = {
        "sigma": (Real,),
        "reg_covar": (Real,),
        "random_state": (Integral,),
    }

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

    def _validate_params(self) -> None:
        check_parameter_types(self)
        if not self.sigma > 0 or not self.reg_covar > 0:
            raise ValueError("sigma and reg_covar must be > 0")
        if self.metric not in ("mahalanobis", "euclidean"):
            raise ValueError(f"metric must be 'mahalanobis' or 'euclidean', found "
                             f"{self.metric!r}")
        if self.n_components is not None and (isinstance(self.n_components, bool) or not
                                              isinstance(self.n_components, Integral)
                                              or self.n_components < 1):
            raise ValueError(f"n_components must be an int ≥ 1 or None, found "
                             f"{self.n_components!r}")

    def fit(self, X: Any, *, groups: Any = None) -> GraspModel:
        """Fit on grasps ``X`` (n, 9 + n_theta) = [h (m), o6, θ (rad)]; returns ``self``.

        ``groups`` (n,), optional: labels that keep related rows in one CV fold.
        """
        self._validate_params()
        X = check_rows(X, None, "X")
        if X.shape[1] < N_Q + 1:
            raise ValueError(f"X: expected 9 + n_theta ≥ 10 columns [h, o6, θ], found "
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

    def _check_fitted(self) -> None:
        if not hasattr(self, "gmm_"):
            raise NotFittedError("this GraspModel is not fitted yet; call fit() or "
                                 "from_arrays() first")

    # ------------------------------------------------------------------ inference

    def mahalanobis(self, Q: Any) -> np.ndarray:
        """Mahalanobis distance of each query to each component's q-marginal.

        ``Q`` (9,) → (K,), or (n, 9) → (n, K).
        """
        self._check_fitted()
        arr = np.asarray(Q, dtype=float)
        if arr.ndim == 1:
            return np.sqrt(self._qc.mahalanobis_sq_one(_check_q(arr, "q")))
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
        self._check_fitted()
        q = _check_q(q, "q")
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
        return GraspPlan(q[:3].copy(), _o6_to_quat_one(q[3:]), theta, q, membership,
                         projected, k, d)

    def plan_batch(self, Q: Any) -> GraspPlans:
        """:meth:`plan` for rows ``Q`` (n, 9), in one pass (no Python loop over queries)."""
        self._check_fitted()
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

    # ------------------------------------------------------------------ arrays

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Plain arrays for an npz (no pickle): the GMM's, prefixed ``gmm_``, and settings."""
        self._check_fitted()
        out = {f"gmm_{key}": value for key, value in self.gmm_.to_arrays().items()}
        out["sigma"] = np.asarray(float(self.sigma))
        out["metric"] = np.asarray(self.metric)
        if self.selection_ is not None:
            out.update({f"selection_{key}": v for key, v in self.selection_.to_arrays().items()})
        return out

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray]) -> GraspModel:
        """The model :meth:`to_arrays` saved; a ``ValueError`` names what is missing."""
        gmm_arrays = {key[4:]: v for key, v in arrays.items() if key.startswith("gmm_")}
        if not gmm_arrays:
            raise ValueError("GraspModel arrays: missing gmm_* arrays")
        gmm = GMM.from_arrays(gmm_arrays)
        if gmm.in_dims_.tolist() != list(range(N_Q)):
            raise ValueError(f"GraspModel arrays: expected input_dims 0..8, found "
                             f"{gmm.in_dims_.tolist()}")
        model = cls(len(gmm.weights_), sigma=float(arrays.get("sigma", 1.0)),
                    metric=str(arrays.get("metric", "mahalanobis")), reg_covar=gmm.reg_covar)
        model._validate_params()
        sel = {key[10:]: v for key, v in arrays.items() if key.startswith("selection_")}
        model.selection_ = Selection.from_arrays(sel) if sel else None
        model._set(gmm)
        return model
