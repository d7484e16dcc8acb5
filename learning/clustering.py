"""Threshold agglomerative clustering of DTW distances: thesis Algorithm 1 (§4.2.2, §4.3.3).

The threshold comes from the data: the largest distance between series of the same setup
and the same cycle (repeats of one strategy), plus a margin (10 % in the thesis). Clusters
merge with average linkage, level by level: at each level every cluster in turn finds its
nearest neighbour and absorbs it if they are closer than the threshold; levels repeat until
no pair is closer. That per-level rule differs from scipy's global closest-pair order unless
merges are mutual-nearest, so it is written here and scipy's average linkage cut at the
same threshold is reported beside it (:func:`scipy_average_clusters`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from learning.errors import ParameterError

__all__ = [
    "ClusterResult",
    "Threshold",
    "average_linkage",
    "scipy_average_clusters",
    "threshold_agglomerative",
    "within_group_threshold",
]


@dataclass(frozen=True)
class Threshold:
    """How the threshold was derived: ``value`` = ``largest`` × (1 + ``margin``).

    ``pair`` holds the indices of the two series at the largest within-group distance and
    ``group`` the key they share (e.g. ``("b3c2", 4)``).
    """

    value: float
    largest: float
    margin: float
    pair: tuple[int, int]
    group: tuple[object, ...]


@dataclass(frozen=True)
class ClusterResult:
    """Clusters as sorted member index lists; ``levels`` = passes that merged something;
    ``merges`` = (level, absorbing cluster members, absorbed members, distance) in order."""

    clusters: list[list[int]]
    levels: int
    merges: list[tuple[int, list[int], list[int], float]]

    def labels(self, n: int) -> np.ndarray:
        """Cluster index per series, shape (n,)."""
        out = np.full(n, -1, dtype=int)
        for k, members in enumerate(self.clusters):
            out[members] = k
        return out


def _check_matrix(dist: np.ndarray) -> np.ndarray:
    d = np.asarray(dist, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] != d.shape[1]:
        raise ParameterError(f"dist: expected a square distance matrix, found shape {d.shape}")
    if not np.isfinite(d).all():
        raise ParameterError("dist: the distance matrix holds non-finite values")
    if not np.allclose(d, d.T):
        raise ParameterError("dist: the distance matrix is not symmetric")
    return d


def within_group_threshold(dist: np.ndarray, groups: Sequence[tuple[object, ...]], *,
                           margin: float = 0.10) -> Threshold:
    """Largest distance between two series with the same group key, times ``1 + margin``.

    ``groups[i]`` is series i's key, e.g. ``(setup, cycle)``: the thesis' "same setup and
    same cycle". Raises ``ParameterError`` when no group has two members.
    """
    d = _check_matrix(dist)
    if len(groups) != len(d):
        raise ParameterError(f"groups: expected {len(d)} group keys, one per series, found "
                             f"{len(groups)}")
    best: tuple[float, int, int] | None = None
    by_key: dict[tuple[object, ...], list[int]] = {}
    for i, key in enumerate(groups):
        by_key.setdefault(tuple(key), []).append(i)
    for members in by_key.values():
        for a, i in enumerate(members):
            for j in members[a + 1:]:
                if best is None or d[i, j] > best[0]:
                    best = (float(d[i, j]), i, j)
    if best is None:
        raise ParameterError("groups: no two series share a group (setup and cycle); the "
                             "threshold needs repeated trials of at least one setup")
    largest, i, j = best
    return Threshold(largest * (1.0 + margin), largest, margin, (i, j), tuple(groups[i]))


def average_linkage(dist: np.ndarray, a: Sequence[int], b: Sequence[int]) -> float:
    """Mean distance over all pairs of a member of ``a`` and a member of ``b``."""
    return float(np.asarray(dist)[np.ix_(list(a), list(b))].mean())


def threshold_agglomerative(dist: np.ndarray, threshold: float) -> ClusterResult:
    """Algorithm 1: level-by-level nearest-neighbour merging below ``threshold``.

    Each series starts as a cluster. Within a level the clusters are visited in order; the
    current cluster A finds its nearest cluster B (average linkage) among the clusters as
    they stand, and absorbs B if their distance is below the threshold. A level that merges
    nothing ends the clustering.
    """
    d = _check_matrix(dist)
    clusters: list[list[int]] = [[i] for i in range(len(d))]
    merges: list[tuple[int, list[int], list[int], float]] = []
    level = 0
    mergeable = len(clusters) > 1
    while mergeable:
        mergeable = False
        i = 0
        while i < len(clusters):
            if len(clusters) < 2:
                break
            a = clusters[i]
            others = [k for k in range(len(clusters)) if k != i]
            link = [average_linkage(d, a, clusters[k]) for k in others]
            k_near = others[int(np.argmin(link))]
            if min(link) < threshold:
                if not mergeable:
                    level += 1
                mergeable = True
                b = clusters.pop(k_near)
                merges.append((level, sorted(a), sorted(b), min(link)))
                a.extend(b)
                if k_near < i:
                    i -= 1
            i += 1
    ordered = sorted((sorted(c) for c in clusters), key=lambda c: c[0])
    return ClusterResult(ordered, level, merges)


def scipy_average_clusters(dist: np.ndarray, threshold: float) -> list[list[int]]:
    """scipy average linkage cut at ``threshold`` (merges at ≤ threshold), as member lists."""
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    d = _check_matrix(dist)
    if len(d) < 2:
        return [[0]] if len(d) else []
    labels = fcluster(linkage(squareform(d, checks=False), "average"), threshold, "distance")
    groups: dict[int, list[int]] = {}
    for i, lab in enumerate(labels):
        groups.setdefault(int(lab), []).append(i)
    return sorted(groups.values(), key=lambda c: c[0])
