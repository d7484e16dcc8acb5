"""Algorithm 1 (threshold agglomerative clustering) and its data-derived threshold."""

from __future__ import annotations

import numpy as np
import pytest

from learning.clustering import (
    average_linkage,
    scipy_average_clusters,
    threshold_agglomerative,
    within_group_threshold,
)


def _points_matrix(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(points[:, None, :] - points[None, :, :], axis=-1)


def test_threshold_is_largest_same_group_distance_plus_margin() -> None:
    pts = np.array([[0.0], [0.1], [5.0], [5.4], [9.0]])
    groups = [("a", 1), ("a", 1), ("b", 1), ("b", 1), ("c", 1)]
    th = within_group_threshold(_points_matrix(pts), groups)
    assert th.largest == pytest.approx(0.4)
    assert th.value == pytest.approx(0.44)
    assert th.pair == (2, 3) and th.group == ("b", 1)


def test_threshold_needs_a_repeated_group() -> None:
    with pytest.raises(ValueError, match="repeated trials"):
        within_group_threshold(np.zeros((2, 2)), [("a", 1), ("b", 1)])


def test_separated_groups_become_one_cluster_each() -> None:
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    pts = np.concatenate([c + rng.normal(scale=0.3, size=(5, 2)) for c in centres])
    d = _points_matrix(pts)
    got = threshold_agglomerative(d, 3.0)
    assert got.clusters == [list(range(0, 5)), list(range(5, 10)), list(range(10, 15))]
    assert got.clusters == scipy_average_clusters(d, 3.0)
    assert got.levels >= 1 and all(m[3] < 3.0 for m in got.merges)


def test_nothing_merges_at_or_above_the_threshold() -> None:
    d = _points_matrix(np.array([[0.0], [1.0], [2.0]]))
    assert threshold_agglomerative(d, 1.0).clusters == [[0], [1], [2]]
    # [0, 1] then sits 1.5 from [2] on average, above 1.0001
    assert threshold_agglomerative(d, 1.0001).clusters == [[0, 1], [2]]
    assert threshold_agglomerative(d, 1.6).clusters == [[0, 1, 2]]


def test_merging_goes_level_by_level_with_average_linkage() -> None:
    # 0-1 and 2-3 pair up on level 1; the pairs' average distance (2 + 2.5 + 1.5 + 2) / 4 = 2
    # is below 2.1, so level 2 joins them, although 0-3 alone (2.5) is above the threshold.
    d = _points_matrix(np.array([[0.0], [0.5], [2.0], [2.5]]))
    got = threshold_agglomerative(d, 2.1)
    assert got.clusters == [[0, 1, 2, 3]]
    assert got.levels == 2
    assert average_linkage(d, [0, 1], [2, 3]) == pytest.approx(2.0)


def test_per_level_rule_can_differ_from_scipy_order() -> None:
    # Algorithm 1 lets the first cluster absorb its nearest neighbour (0-1 at 1.0) before the
    # globally closest pair (1-2 at 0.1) merges; scipy merges 1-2 first, and 0 is then 1.05
    # from them on average, above the threshold. Hence both are reported side by side.
    d = _points_matrix(np.array([[0.0], [1.0], [1.1]]))
    assert threshold_agglomerative(d, 1.04).clusters == [[0, 1, 2]]
    assert scipy_average_clusters(d, 1.04) == [[0], [1, 2]]


def test_bad_matrices_are_refused() -> None:
    with pytest.raises(ValueError, match="square"):
        threshold_agglomerative(np.zeros((2, 3)), 1.0)
    with pytest.raises(ValueError, match="symmetric"):
        threshold_agglomerative(np.array([[0.0, 1.0], [2.0, 0.0]]), 1.0)
