"""Dynamic time warping between multivariate cycles, as thesis §4.2.2 defines it.

The thesis' DTW distance is "the average distance between the corresponding points": the
warping path of least total Euclidean point cost, that total divided by the number of matched
pairs on the path, built from dtaidistance's C ``warping_path_ndim`` with
``inner_dist="euclidean"``; pairs are shared out over worker processes (why not
``distance_matrix_fast``, and how fast: docs/learning.md).

Every dimension is z-scored over the whole dataset first (:func:`normalise`), so that torque
(N·m), grip force (N) and displacement (rad) weigh alike.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor

import numpy as np
from dtaidistance import dtw_cc

from learning.errors import ParameterError

__all__ = ["distance_matrix", "dtw_average", "normalise", "pair_distances"]


def _as_series(x: np.ndarray, name: str) -> np.ndarray:
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 1 or a.shape[1] < 1:
        raise ParameterError(f"{name}: expected an array (n_samples, n_dims), found shape "
                             f"{a.shape}")
    if not np.isfinite(a).all():
        row = int(np.flatnonzero(~np.isfinite(a).all(axis=1))[0])
        raise ParameterError(f"{name}: non-finite value at sample {row}; bridge or drop gaps "
                             "first")
    return a


def normalise(series: Sequence[np.ndarray]) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
    """Z-score every dimension over all samples of all ``series`` (each (n_i, d)).

    Returns the normalised series, the per-dimension mean (d,) and standard deviation (d,).
    A dimension that never varies raises ``ParameterError`` (it would divide by zero).
    """
    if len(series) == 0:
        raise ParameterError("series: expected at least one series to normalise, found none")
    arrays = [_as_series(s, f"series {i}") for i, s in enumerate(series)]
    dims = {a.shape[1] for a in arrays}
    if len(dims) != 1:
        raise ParameterError(f"series: expected one number of dimensions, found {sorted(dims)}")
    stacked = np.concatenate(arrays)
    mean = stacked.mean(axis=0)
    std = stacked.std(axis=0)
    if np.any(std <= 0.0):
        raise ParameterError(f"series: dimension(s) {np.flatnonzero(std <= 0.0).tolist()} never "
                             "vary; drop them")
    return [np.ascontiguousarray((a - mean) / std) for a in arrays], mean, std


def dtw_average(a: np.ndarray, b: np.ndarray) -> float:
    """Thesis DTW distance of two series (n, d) and (m, d): least Euclidean path total / length."""
    a = _as_series(a, "a")
    b = _as_series(b, "b")
    if a.shape[1] != b.shape[1]:
        raise ParameterError(f"a, b: expected the same number of dimensions, found {a.shape[1]} "
                             f"and {b.shape[1]}")
    path, total = dtw_cc.warping_path_ndim(a, b, ndim=a.shape[1], include_distance=True,
                                           inner_dist="euclidean")
    return float(total) / len(path)


def pair_distances(series: Sequence[np.ndarray], pairs: Sequence[tuple[int, int]]) -> np.ndarray:
    """:func:`dtw_average` for each ``(i, j)`` of ``pairs``, in one process; shape (len(pairs),)."""
    return np.array([dtw_average(series[i], series[j]) for i, j in pairs])


def _work(n_a: int, n_b: int) -> int:
    return n_a * n_b


def _balanced_chunks(series: Sequence[np.ndarray], pairs: list[tuple[int, int]],
                     n_chunks: int) -> list[list[tuple[int, int]]]:
    """Deal pairs out so each chunk gets about the same number of DP cells (longest first)."""
    cost = [_work(len(series[i]), len(series[j])) for i, j in pairs]
    chunks: list[list[tuple[int, int]]] = [[] for _ in range(n_chunks)]
    load = [0] * n_chunks
    for k in np.argsort(cost)[::-1]:
        c = int(np.argmin(load))
        chunks[c].append(pairs[k])
        load[c] += cost[k]
    return [c for c in chunks if c]


def distance_matrix(series: Sequence[np.ndarray], *, jobs: int | None = None) -> np.ndarray:
    """Symmetric (n, n) matrix of :func:`dtw_average` between all pairs of ``series``.

    ``jobs`` worker processes share the pairs (default: the CPUs available, at most 8);
    ``jobs=1`` computes in this process. The diagonal is 0.
    """
    arrays = [_as_series(s, f"series {i}") for i, s in enumerate(series)]
    if len({a.shape[1] for a in arrays}) > 1:
        raise ParameterError(f"series: expected one number of dimensions, found "
                             f"{sorted({a.shape[1] for a in arrays})}")
    n = len(arrays)
    ii, jj = np.triu_indices(n, 1)
    pairs = list(zip(ii.tolist(), jj.tolist(), strict=True))
    if jobs is None:
        jobs = min(8, len(os.sched_getaffinity(0)))
    jobs = max(1, min(int(jobs), len(pairs) or 1))
    values = np.empty(len(pairs))
    if jobs == 1:
        values[:] = pair_distances(arrays, pairs)
    else:
        chunks = _balanced_chunks(arrays, pairs, 2 * jobs)
        index = {p: k for k, p in enumerate(pairs)}
        # fork: the workers start in milliseconds and inherit the loaded C extension
        ctx = multiprocessing.get_context("fork")
        with ProcessPoolExecutor(jobs, mp_context=ctx) as pool:
            results = pool.map(pair_distances, [arrays] * len(chunks), chunks)
            for chunk, dists in zip(chunks, results, strict=True):
                values[[index[p] for p in chunk]] = dists
    out = np.zeros((n, n))
    out[ii, jj] = values
    out[jj, ii] = values
    return out
