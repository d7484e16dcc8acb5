"""The proto-symbol space: HMMs placed as points whose Euclidean distances approximate their
Bhattacharyya distances (thesis §5.2.3, Eq. 5.4), where a new motion is placed and recognised.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import ClassVar, NamedTuple

import numpy as np
from scipy.optimize import least_squares
from sklearn.manifold import smacof
from threadpoolctl import threadpool_limits

from learning.base import Constraint, Estimator, InstanceOf, Integral, Interval, require_arrays
from learning.errors import ParameterError
from learning.hmm import LeftToRightHMM, MimesisError
from learning.hmm_distance import distance_matrix, hmm_distance

__all__ = ["ProtoSymbolSpace", "Recognition", "classical_mds"]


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


class ProtoSymbolSpace(Estimator):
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

    _parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "n_dims": [Interval(Integral, 1, None)],
        "refine": [InstanceOf(bool)],
    }
    _fitted_attribute: ClassVar[str] = "points_"

    def __init__(self, *, n_dims: int = 3, refine: bool = True) -> None:
        self.n_dims = n_dims
        self.refine = refine

    def fit(self, hmms: Sequence[LeftToRightHMM], labels: Sequence[str]) -> ProtoSymbolSpace:
        """Place the HMMs (M ≥ 2, same states and features), labelled ``labels`` (M,)."""
        self._validate_params()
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

    def place(self, hmm: LeftToRightHMM) -> np.ndarray:
        """Point (n_dims,) of a new HMM: minimises Σ_j (DB_j − ‖x − p_j‖)² over the
        proto-symbols p_j, by least squares started from Gower's linear solution."""
        self.check_is_fitted()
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

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The placed proto-symbols and their HMMs (prefixes ``hmm0.``, ``hmm1.``…)."""
        self.check_is_fitted()
        out: dict[str, np.ndarray] = {
            "labels": np.asarray(self.labels_, dtype=str),
            "points": self.points_.copy(),
            "classical_points": self.classical_points_.copy(),
            "distances": self.distances_.copy(),
            "stress": np.array([self.stress_, self.stress1_, self.classical_stress_,
                                self.classical_stress1_, self.negative_eigen_fraction_]),
            "n_iter": np.asarray(self.n_iter_, dtype=np.int64),
            "n_dims": np.asarray(self.n_dims, dtype=np.int64),
            "refine": np.asarray(bool(self.refine)),
        }
        for i, h in enumerate(self.hmms_):
            out.update({f"hmm{i}.{k}": v for k, v in h.to_arrays().items()})
        return out

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> ProtoSymbolSpace:
        """The space :meth:`to_arrays` saved, without refitting; a ``ParameterError`` names a
        missing array."""
        require_arrays(arrays, ("labels", "points", "classical_points", "distances", "stress",
                                "n_iter", "n_dims", "refine"), "ProtoSymbolSpace")
        labels = [str(x) for x in np.asarray(arrays["labels"]).reshape(-1)]
        space = cls(n_dims=int(arrays["n_dims"]), refine=bool(arrays["refine"]))
        space._validate_params()
        hmms = []
        for i in range(len(labels)):
            p = f"hmm{i}."
            hmms.append(LeftToRightHMM.from_arrays(
                {k[len(p):]: v for k, v in arrays.items() if k.startswith(p)}))
        points = np.asarray(arrays["points"], dtype=float)
        if points.shape != (len(labels), space.n_dims):
            raise ParameterError(f"ProtoSymbolSpace arrays: points: expected "
                                 f"({len(labels)}, {space.n_dims}), found {points.shape}")
        space.points_ = points
        space.labels_ = labels
        space.hmms_ = hmms
        space.classical_points_ = np.asarray(arrays["classical_points"], dtype=float)
        space.distances_ = np.asarray(arrays["distances"], dtype=float)
        (space.stress_, space.stress1_, space.classical_stress_, space.classical_stress1_,
         space.negative_eigen_fraction_) = (float(v) for v in arrays["stress"])
        space.n_iter_ = int(arrays["n_iter"])
        return space
