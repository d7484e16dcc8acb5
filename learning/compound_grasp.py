"""Grasp models of compound objects made of superquadric primitives (thesis §3.4.2).

A novel object is approximated by superquadric primitives (:mod:`learning.superquadric`),
each with a :class:`~learning.grasp.GraspModel` trained on that primitive alone in its own
frame. :class:`CompoundGraspModel` places the primitives' grasp GMMs by the primitives' poses,
trims each by the other primitives' object sigmoids (Eq. 3.29) and plans with the
familiar-object projection of §3.2.3, skipping components whose projected hand position lies
inside another primitive (Eq. 3.32).

Example
-------
>>> prims = parse_compound(text)                                   # doctest: +SKIP
>>> model = CompoundGraspModel().fit(prims, {"cylinder": cyl_model, "sphere": sph_model})
>>> plan = model.plan(pose_to_q([0.2, 0, 0], [1, 0, 0, 0]))        # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from scipy.linalg import block_diag

from learning.base import Constraint, Estimator, Integral, Interval, Real, check_rows
from learning.errors import NotFittedError, ParameterError
from learning.gmm import GMM
from learning.grasp import N_Q, GraspModel, GraspPlan, GraspPlans, QComponents, check_q
from learning.rotations import matrix_to_quat, o6_to_matrix, o6_to_quat
from learning.superquadric import SIGMOID_GAIN, Primitive, inside_outside, object_sigmoid

__all__ = ["CompoundGraspModel", "CompoundPlan", "CompoundPlans"]

def _place_gmm(gmm: GMM, rotation: np.ndarray, position: np.ndarray) -> GMM:
    """The grasp GMM in the compound frame: h' = R h + p, o6' = (R a1, R a2), θ' = θ.

    The map is affine, x' = T x + t with T = diag(R, R, R, I), so means go to T μ + t and
    covariances to T Σ Tᵀ exactly. The new scaler is the transformed data scale's diagonal,
    which keeps the normalised covariances well conditioned.
    """
    weights, mu, cov = gmm.physical_parameters()
    d = mu.shape[1]
    t_mat = block_diag(rotation, rotation, rotation, np.eye(d - N_Q))
    shift = np.zeros(d)
    shift[:3] = position
    mu_p = mu @ t_mat.T + shift
    cov_p = t_mat @ cov @ t_mat.T
    mean_p = t_mat @ gmm.data_mean_ + shift
    scale_p = np.sqrt((t_mat * t_mat) @ (gmm.data_scale_ ** 2))
    return GMM.from_parameters(weights, (mu_p - mean_p) / scale_p,
                               cov_p / np.outer(scale_p, scale_p), input_dims=tuple(range(N_Q)),
                               data_mean=mean_p, data_scale=scale_p)


@dataclass(frozen=True, eq=False)
class CompoundPlan(GraspPlan):
    """One grasp planned on a compound object.

    Fields as :class:`learning.grasp.GraspPlan` (``component`` indexes the stacked components
    of all primitives, ``membership`` is the trimmed membership of the query), plus
    ``primitive`` (index of the chosen component's primitive), ``l`` (Eq. 3.32 at q*) and
    ``feasible`` (l > the model's threshold; False when no component had a feasible
    projection, in which case the nearest infeasible one was taken).
    """

    primitive: int
    l: float  # noqa: E741 - the thesis' l_k
    feasible: bool


@dataclass(frozen=True, eq=False)
class CompoundPlans(GraspPlans):
    """Many :class:`CompoundPlan` fields stacked along a first axis n."""

    primitive: np.ndarray
    l: np.ndarray  # noqa: E741
    feasible: np.ndarray

    def __getitem__(self, i: int) -> CompoundPlan:
        base = GraspPlans.__getitem__(self, i)
        return CompoundPlan(**{f: getattr(base, f) for f in _PLAN_FIELDS},
                            primitive=int(self.primitive[i]), l=float(self.l[i]),
                            feasible=bool(self.feasible[i]))


_PLAN_FIELDS = ("position", "quaternion_wxyz", "theta", "q", "membership", "projected",
                "component", "mahalanobis")


class CompoundGraspModel(Estimator):
    """Grasp distribution of an object made of superquadric primitives (§3.4, Eq. 3.29).

    Parameters
    ----------
    sigma : float or None
        Membership threshold and projection boundary, standard deviations (as GraspModel).
        None: each component keeps the cut-off of its primitive's model.
    feasibility_threshold : float
        A component's projection is feasible when l_k (Eq. 3.32) exceeds this. The thesis
        says "l_k < 1 means inside or on the surface"; a sigmoid is never exactly 1, so we
        cut at 0.5, which for one other primitive is exactly r > 1 (outside its surface).
    gain : float
        Object-sigmoid gain, 100 in Eq. 3.27.
    hand_points_m : ndarray (m, 3), optional
        Points of the open hand in its palm frame, m. Eq. 3.32 tests the palm position h
        alone, so a hand placed on one primitive may reach into a neighbour (the thesis'
        §3.6: "most of the non-successful grasps are caused by the collisions between the
        fingers and the non-grasping part", to be solved "by further trimming the grasp
        distribution according to the finger trajectories"). With these points, a component
        whose mean grasp puts any of them inside another primitive (Π_{j≠i} s_j at or below
        the threshold), at its mean or at any of the 18 points σ along its principal axes
        (where projected queries land), is trimmed at fit time, which costs planning
        nothing; and with
        ``hand_candidates`` > 0 the nearest feasible projections of each query are also
        tested at every point and the nearest that passes wins. None: the thesis' test only.
    hand_candidates : int
        How many of the nearest feasible projections are tested at the hand's points per
        query (0: none; the component trim alone).
    finger_points_m : (spreads (S,), flexions (L,), points (S, L, F, m, 3)), optional
        Points on each of the F fingers at a grid of spreads and flexions, palm frame, m
        (``GraspWorld.finger_points_m``). With them the trim also follows the fingers'
        closing: at each component's mean, the θ its model predicts there (GMR) says how far
        each finger closes; the finger's points at every flexion of the grid it passes, at
        the nearest spread, must stay outside the other primitives too.

    Attributes
    ----------
    primitives_ : list of Primitive
    gmms_ : list of GMM
        Each primitive's grasp GMM placed in the compound frame.
    owner_ : ndarray of int (K,)
        Primitive of each stacked component; K is the sum of the primitives' K_i.
    n_components_, n_theta_ : int
    """

    _parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "sigma": [Interval(Real, 0, None, closed="neither"), None],
        "feasibility_threshold": [Interval(Real, 0, 1, closed="neither")],
        "gain": [Interval(Real, 0, None, closed="neither")],
        "hand_candidates": [Interval(Integral, 0, None)],
    }
    _fitted_attribute: ClassVar[str] = "gmms_"

    def __init__(self, *, sigma: float | None = None, feasibility_threshold: float = 0.5,
                 gain: float = SIGMOID_GAIN, hand_points_m: Any = None,
                 hand_candidates: int = 0, finger_points_m: Any = None) -> None:
        self.sigma = sigma
        self.feasibility_threshold = feasibility_threshold
        self.gain = gain
        self.hand_points_m = hand_points_m
        self.hand_candidates = hand_candidates
        self.finger_points_m = finger_points_m

    def fit(self, primitives: Sequence[Primitive],
            models: Mapping[str, GraspModel]) -> CompoundGraspModel:
        """Place each primitive's model (``models[primitive.name]``); returns ``self``."""
        self._validate_params()
        if not primitives:
            raise ParameterError("primitives: expected at least one")
        self._hand: np.ndarray | None = None
        if self.hand_points_m is not None:
            pts = np.asarray(self.hand_points_m, dtype=float)
            if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 \
                    or not np.isfinite(pts).all():
                raise ParameterError(f"hand_points_m: expected finite (m, 3) points, found shape "
                                     f"{pts.shape}")
            self._hand = pts
        gmms, owner, n_theta, sig = [], [], set(), []
        for i, prim in enumerate(primitives):
            if prim.name not in models:
                raise ParameterError(f"primitives[{i}].name: no model named {prim.name!r}; have "
                                     f"{', '.join(sorted(models)) or 'none'}")
            model = models[prim.name]
            try:
                model.check_is_fitted()
            except NotFittedError as exc:
                raise NotFittedError(f"models[{prim.name!r}]: {exc}") from None
            gmms.append(_place_gmm(model.gmm_, prim.rotation, prim.position))
            owner.append(np.full(model.n_components_, i))
            sig.append(np.full(model.n_components_,
                               model.sigma if self.sigma is None else self.sigma))
            n_theta.add(model.n_theta_)
        if len(n_theta) != 1:
            raise ParameterError(f"models: all must have the same number of finger joints, found "
                                 f"{sorted(n_theta)}")
        self.primitives_ = list(primitives)
        self.gmms_ = gmms
        self.owner_ = np.concatenate(owner)
        self.n_components_ = len(self.owner_)
        self.n_theta_ = n_theta.pop()
        self._qc = QComponents.from_gmms(gmms)
        self._rot = [p.rotation for p in primitives]
        n = len(primitives)
        self._others = ~np.eye(n, dtype=bool)
        self.sigma_ = np.concatenate(sig)
        self.kept_ = np.ones(self.n_components_, dtype=bool)
        if self._hand is not None:
            self.kept_ = self._hand_clear_around_means()
        if self.finger_points_m is not None:
            self.kept_ &= self._fingers_clear()
            if not self.kept_.any():  # nothing left to plan with: keep the thesis' test
                self.kept_[:] = True
        return self

    def _fingers_clear(self) -> np.ndarray:
        """(K,) whether each component's fingers, closing at its mean as far as its GMR θ
        says, stay outside the other primitives."""
        try:
            spreads, flexes, pts = (np.asarray(v, dtype=float) for v in self.finger_points_m)
        except (TypeError, ValueError):
            raise ParameterError("finger_points_m: expected (spreads, flexions, points)") \
                from None
        if pts.ndim != 5 or pts.shape[:2] != (len(spreads), len(flexes)) or pts.shape[4] != 3:
            raise ParameterError(f"finger_points_m: points of shape (spreads, flexions, "
                                 f"fingers, m, 3) expected, found {pts.shape}")
        means = self._qc.means
        out = np.ones(len(means), dtype=bool)
        for k, (mu, owner) in enumerate(zip(means, self.owner_, strict=True)):
            theta = self.gmms_[owner].predict(mu[None])[0]
            a = int(np.argmin(np.abs(spreads - theta[0])))
            chunks = [pts[a, : max(1, int(np.searchsorted(flexes, theta[1 + i], "right"))), i]
                      for i in range(min(pts.shape[2], len(theta) - 1))]
            local = np.concatenate([c.reshape(-1, 3) for c in chunks])
            world = mu[:3] + local @ o6_to_matrix(mu[3:]).T
            own = self.trim(world)[:, owner]
            out[k] = bool(own.min() > self.feasibility_threshold)
        return out

    def _hand_clear_around_means(self) -> np.ndarray:
        """(K,) whether the hand clears the other primitives at each component's mean and
        at ± σ along each of its 9 whitened axes."""
        qc = self._qc
        # (q − μ)ᵀ U = z with Σ⁻¹ = U Uᵀ: the axis points are μ + σ_k U_k⁻ᵀ (±e_i)
        axes = np.vstack([np.eye(N_Q), -np.eye(N_Q)])  # (18, 9)
        steps = np.linalg.solve(qc.prec.transpose(0, 2, 1)[:, None],
                                axes[None, :, :, None])[..., 0]  # (K, 18, 9)
        q = np.concatenate([qc.means[:, None],
                            qc.means[:, None] + self.sigma_[:, None, None] * steps], axis=1)
        owner = np.broadcast_to(self.owner_[:, None], q.shape[:2])
        return np.asarray(self._hand_clear(q, owner).all(axis=1))

    def _hand_clear(self, q: np.ndarray, owner: np.ndarray) -> np.ndarray:
        """Whether the hand at grasps ``q`` (n, c, 9) on the primitives ``owner`` (n, c) keeps
        every hand point outside the other primitives, (n, c)."""
        assert self._hand is not None
        rot = o6_to_matrix(q[..., 3:])  # (n, c, 3, 3)
        pts = q[..., None, :3] + np.einsum("ncij,mj->ncmi", rot, self._hand)  # (n, c, m, 3)
        trim = self.trim(pts)  # (n, c, m, N)
        own = np.take_along_axis(trim, np.broadcast_to(owner[:, :, None, None],
                                                       (*trim.shape[:3], 1)), axis=3)[..., 0]
        out: np.ndarray = own.min(axis=2) > self.feasibility_threshold
        return out

    # ------------------------------------------------------------------ geometry

    def sigmoids(self, H: Any) -> np.ndarray:
        """Object sigmoids s_j (Eq. 3.27) of every primitive at positions ``H`` (..., 3):
        (..., N)."""
        self.check_is_fitted()
        h = np.asarray(H, dtype=float)
        return np.stack([object_sigmoid(inside_outside(h, p.a, p.eps, p.position, rot), self.gain)
                         for p, rot in zip(self.primitives_, self._rot, strict=True)], axis=-1)

    def trim(self, H: Any) -> np.ndarray:
        """Π_{j≠i} s_j at positions ``H`` (..., 3) for each primitive i: (..., N)."""
        s = self.sigmoids(H)
        out: np.ndarray = np.where(self._others, s[..., None, :], 1.0).prod(axis=-1)
        return out

    # ------------------------------------------------------------------ densities

    def density(self, X: Any) -> np.ndarray:
        """Eq. 3.29: Σ_i p_i(x) Π_{j≠i} s_j(h) at grasps ``X`` (n, 9 + n_theta), (n,).

        Not a normalised density (the trimmed parts are removed, not redistributed).
        """
        self.check_is_fitted()
        X = check_rows(X, N_Q + self.n_theta_, "X")
        p = np.stack([np.exp(g.log_likelihood(X)) for g in self.gmms_], axis=1)
        out: np.ndarray = (p * self.trim(X[:, :3])).sum(axis=1)
        return out

    def mahalanobis(self, Q: Any) -> np.ndarray:
        """Distance of queries ``Q`` (n, 9) to each stacked component's q-marginal, (n, K)."""
        self.check_is_fitted()
        return np.sqrt(self._qc.mahalanobis_sq(check_rows(Q, N_Q, "Q")))

    def membership(self, Q: Any) -> np.ndarray:
        """Eq. 3.13 on the trimmed model: Σ_k exp(−½ d_k²) Π_{j≠i(k)} s_j(h), (n,)."""
        Q = check_rows(Q, N_Q, "Q")
        d = self.mahalanobis(Q)
        trim = self.trim(Q[:, :3])[:, self.owner_]
        out: np.ndarray = (np.exp(-0.5 * d * d) * trim).sum(axis=1)
        return out

    def projections(self, Q: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For every query and component: q_k* (n, K, 9), d_k (n, K) and l_k (n, K).

        q_k* is q itself where d_k < σ, else its projection onto the σ boundary (Eq. 3.30–
        3.31); l_k = Π_{j≠i(k)} s_j(h_k*) (Eq. 3.32).
        """
        self.check_is_fitted()
        Q = check_rows(Q, N_Q, "Q")
        return self._projections(Q)

    def _projections(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q_star, d, l_k, _ = self._projections_and_trim(Q)
        return q_star, d, l_k

    def _projections_and_trim(self, Q: np.ndarray) -> tuple[np.ndarray, ...]:
        """q_k*, d_k, l_k and also the trim at the queries' own h (n, N), in one sigmoid
        pass (the single-query path is dominated by the sigmoids)."""
        d = np.sqrt(self._qc.mahalanobis_sq(Q))
        mu = self._qc.means[None]
        sig = self.sigma_[None]
        scale = np.where(d < sig, 1.0, sig / np.maximum(d, 1e-300))
        q_star = mu + scale[..., None] * (Q[:, None, :] - mu)
        trim = self.trim(np.concatenate([q_star[..., :3], Q[:, None, :3]], axis=1))
        k = self.n_components_
        l_k = np.take_along_axis(trim[:, :k], self.owner_[None, :, None], axis=2)[..., 0]
        return q_star, d, l_k, trim[:, k]

    def _hand_choice(self, q_all: np.ndarray, d: np.ndarray, ok: np.ndarray,
                     k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Among the nearest ``hand_candidates`` feasible projections, the nearest whose hand
        points all lie outside the other primitives; (component (n,), found (n,))."""
        assert self._hand is not None
        c = min(int(self.hand_candidates), d.shape[1])
        order = np.argsort(np.where(ok, d, np.inf), axis=1)[:, :c]  # (n, c)
        rows = np.arange(len(d))[:, None]
        clear = self._hand_clear(q_all[rows, order], self.owner_[order]) & ok[rows, order]
        found = clear.any(axis=1)
        first = np.argmax(clear, axis=1)
        chosen = np.where(found, order[np.arange(len(d)), first], k)
        return chosen, found

    # ------------------------------------------------------------------ planning

    def plan(self, q: Any) -> CompoundPlan:
        """§3.4.2 for one query ``q`` (9,) = [h, o6].

        Every component k gives q_k* (q itself if d_k < σ, else its σ-boundary projection)
        and l_k (Eq. 3.32); among those with l_k above the threshold the one with the least
        Mahalanobis distance d_k wins (the distance from q to q_k* in component k's metric
        is max(d_k − σ, 0), so this is the thesis' "nearest projection point"; ties between
        members go to the smaller d_k). θ is GMR of that component's primitive model at q*:
        the other primitives' sigmoids are the same for all of its components at q*, so they
        cancel in β (Eq. 3.23).
        """
        self.check_is_fitted()
        return self.plan_batch(check_q(q, "q")[None])[0]

    def plan_batch(self, Q: Any) -> CompoundPlans:
        """:meth:`plan` for rows ``Q`` (n, 9); loops over primitives only."""
        self.check_is_fitted()
        Q = check_rows(Q, N_Q, "Q")
        q_all, d, l_k, trim_q = self._projections_and_trim(Q)
        ok = (l_k > self.feasibility_threshold) & self.kept_[None]
        any_ok: np.ndarray = np.asarray(ok.any(axis=1))
        # Nearest by Mahalanobis among feasible projections; none feasible: nearest overall.
        k = np.argmin(np.where(ok | ~any_ok[:, None], d, np.inf), axis=1)
        rows = np.arange(len(Q))
        if self._hand is not None and self.hand_candidates > 0:
            k, any_ok = self._hand_choice(q_all, d, ok, k)
        q_star = q_all[rows, k]
        owner = self.owner_[k]
        theta = np.empty((len(Q), self.n_theta_))
        for i, gmm in enumerate(self.gmms_):
            sel = owner == i
            if sel.any():
                theta[sel] = gmm.predict(q_star[sel])
        if len(Q) == 1:
            quat = o6_to_quat(q_star[0, 3:])[None]
        else:
            quat = matrix_to_quat(o6_to_matrix(q_star[:, 3:]))
        membership = (np.exp(-0.5 * d * d) * trim_q[:, self.owner_]).sum(axis=1)
        return CompoundPlans(q_star[:, :3].copy(), quat, theta, q_star, membership,
                             d[rows, k] >= self.sigma_[k], k, d[rows, k], owner, l_k[rows, k],
                             any_ok)
