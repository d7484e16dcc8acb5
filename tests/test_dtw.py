"""DTW as the thesis defines it, computed with dtaidistance's C code, against a direct DP."""

from __future__ import annotations

import numpy as np
import pytest

from learning.dtw import distance_matrix, dtw_average, normalise


def direct_dtw_average(a: np.ndarray, b: np.ndarray) -> float:
    """Least total Euclidean point cost over warping paths, divided by the path's length."""
    n, m = len(a), len(b)
    cost = np.full((n + 1, m + 1), np.inf)
    length = np.zeros((n + 1, m + 1), dtype=int)
    cost[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            steps = ((i - 1, j - 1), (i - 1, j), (i, j - 1))
            pi, pj = min(steps, key=lambda s: cost[s])
            cost[i, j] = cost[pi, pj] + float(np.linalg.norm(a[i - 1] - b[j - 1]))
            length[i, j] = length[pi, pj] + 1
    return float(cost[n, m] / length[n, m])


def _series(rng: np.random.Generator, k: int) -> list[np.ndarray]:
    return [np.cumsum(rng.normal(size=(int(rng.integers(8, 30)), 3)), axis=0) for _ in range(k)]


def test_pair_distance_is_the_average_matched_point_distance() -> None:
    rng = np.random.default_rng(1)
    for a, b in zip(_series(rng, 6), _series(rng, 6), strict=True):
        assert dtw_average(a, b) == pytest.approx(direct_dtw_average(a, b), rel=1e-12)


@pytest.mark.parametrize("jobs", [1, 2])
def test_matrix_matches_direct_implementation_in_and_across_processes(jobs: int) -> None:
    series = _series(np.random.default_rng(2), 7)
    got = distance_matrix(series, jobs=jobs)
    for i in range(7):
        assert got[i, i] == 0.0
        for j in range(i + 1, 7):
            want = direct_dtw_average(series[i], series[j])
            assert got[i, j] == pytest.approx(want, rel=1e-12)
            assert got[j, i] == got[i, j]


def test_time_warped_copy_is_closer_than_another_shape() -> None:
    t = np.linspace(0.0, 1.0, 100)
    base = np.column_stack([np.sin(2 * np.pi * t), np.cos(2 * np.pi * t)])
    warped_t = t**1.5  # same path, other speed
    warped = np.column_stack([np.sin(2 * np.pi * warped_t), np.cos(2 * np.pi * warped_t)])
    other = np.column_stack([np.sin(4 * np.pi * t), np.cos(2 * np.pi * t)])
    assert dtw_average(base, warped) < 0.2 * dtw_average(base, other)


def test_normalise_scores_each_dimension_over_all_series() -> None:
    rng = np.random.default_rng(3)
    series = [rng.normal([1.0, 50.0], [0.1, 10.0], size=(n, 2)) for n in (40, 60)]
    out, mean, std = normalise(series)
    stacked = np.concatenate(out)
    assert np.allclose(stacked.mean(axis=0), 0.0) and np.allclose(stacked.std(axis=0), 1.0)
    assert mean[1] == pytest.approx(np.concatenate(series)[:, 1].mean())


def test_constant_dimension_and_nan_are_refused_with_where() -> None:
    with pytest.raises(ValueError, match=r"dimension\(s\) \[1\] never vary"):
        normalise([np.column_stack([np.arange(5.0), np.ones(5)])])
    bad = np.zeros((6, 3))
    bad[4, 2] = np.nan
    with pytest.raises(ValueError, match="series 1: non-finite value at sample 4"):
        distance_matrix([np.ones((5, 3)), bad], jobs=1)
