"""``pbdlab train bottle``: modules from demonstrations, thesis §4.3.3, end to end.

Cycles {s, τ, F} (first four of every trial) → z-scored per dimension over the dataset → DTW
matrix (thesis definition, :mod:`learning.dtw`) → threshold = largest same-setup same-cycle
distance + 10 % → Algorithm 1 (scipy's average linkage at the same threshold beside it) →
one module per cluster (forward and inverse GMM, components by BIC checked by 5-fold CV) →
a MOSAIC controller, and one GMM over all cycles as the non-modular baseline.

Clusters are numbered as the thesis numbers them, by the strategy's effort: cluster 1 has the
highest mean peak torque of its cycles (b4c3's phase I in Table 4.2), the last the lowest.

The model folder holds ``manifest.json`` + ``arrays.npz`` (:mod:`services.trainer.artifact`;
``mosaic.*`` the modular controller, ``single.*`` the baseline, ``task.*`` what the robot
needs of the task: turn per cycle, turning rate, the rate by displacement, the
grip-to-torque ratio and the lowest one used) and ``report/``: ``report.json``
(``clusters``, ``threshold`` and how it was derived), ``table_4_2.md``, ``heatmap.png``
(Fig. 4-10's order) and ``bic.png`` (Fig. 4-12).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from learning.clustering import (
    ClusterResult,
    Threshold,
    scipy_average_clusters,
    threshold_agglomerative,
    within_group_threshold,
)
from learning.dtw import distance_matrix, normalise
from learning.mosaic import Module, MosaicController, fit_module
from services.trainer.artifact import FittedModel, read_artifact
from services.trainer.bottle_dataset import Cycle, Dataset, DatasetError, load_cycles
from services.trainer.bottle_report import bic_png, heatmap_png, table_4_2

__all__ = ["BOTTLE_KIND", "BOTTLE_VERSION", "BottleModel", "TrainConfig",
           "TrainResult", "fit_bottle", "load_bottle_model", "train_bottle"]

BOTTLE_KIND = "bottle"
BOTTLE_VERSION = 1


@dataclass(frozen=True)
class TrainConfig:
    """``pbdlab train bottle`` options."""

    n_cycles: int = 4
    margin: float = 0.10
    max_gap_s: float = 0.1
    jobs: int = 2
    seed: int = 0
    n_components: int | None = None  # None: BIC scan per model; an int fixes every size
    reg_covar: float = 1e-3  # added to every covariance's diagonal, normalised units
    cross_validate: bool = True  # 5-fold CV beside each BIC scan (reported; BIC chooses)


@dataclass
class TrainResult:
    """What training produced: the folder, the report (as report.json) and stage times, s."""

    out: Path
    report: dict[str, Any]
    timings_s: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class BottleModel:
    """A loaded model: the modular controller, the one-GMM baseline and the task's rates."""

    path: Path
    manifest: dict[str, Any]
    controller: MosaicController
    single: MosaicController
    turn_rate_rad_s: float
    turn_rad: float
    grip_per_torque: float
    rate_by_s_rad_s: np.ndarray
    min_grip_per_torque: float = 0.0  # 0 for a model saved before it was kept

    def fresh(self, *, single: bool = False) -> MosaicController:
        """The chosen controller with its filter state reset."""
        ctl = self.single if single else self.controller
        ctl.reset()
        return ctl


def _peak_torque(c: Cycle) -> float:
    return float(np.max(c.data[:, 1]))


def _numbered(cycles: list[Cycle], result: ClusterResult) -> list[list[int]]:
    """Clusters ordered by decreasing mean peak torque (cluster 1 = the hardest strategy)."""
    return sorted(result.clusters, key=lambda m: -np.mean([_peak_torque(cycles[i]) for i in m]))


def _turn_profile(cycles: list[Cycle]) -> tuple[float, float]:
    """Median turn per cycle (rad) and turning rate (rad/s) while the cap moved (10–90 %)."""
    turns, rates = [], []
    for c in cycles:
        s = c.data[:, 0]
        total = float(s[-1])
        turns.append(total)
        lo, hi = np.argmax(s >= 0.1 * total), np.argmax(s >= 0.9 * total)
        if hi > lo:
            rates.append(0.8 * total / ((hi - lo) / 100.0))
    return float(np.median(turns)), float(np.median(rates))


def _rate_by_displacement(cycles: list[Cycle], turn_rad: float, bins: int = 40) -> np.ndarray:
    """Median cap velocity, rad/s, in ``bins`` equal displacement bins over [0, turn_rad]
    (ticks where the cap moved); a bin nothing fell in takes its neighbours' value."""
    s = np.concatenate([c.data[1:, 0] for c in cycles])
    v = np.concatenate([np.diff(c.data[:, 0]) * 100.0 for c in cycles])
    moving = v > 0.05
    idx = np.clip((s[moving] / turn_rad * bins).astype(int), 0, bins - 1)
    out = np.full(bins, np.nan)
    for b in range(bins):
        if (idx == b).any():
            out[b] = np.median(v[moving][idx == b])
    good = np.isfinite(out)
    return np.interp(np.arange(bins), np.flatnonzero(good), out[good])


def _grip_ratios(cycles: list[Cycle]) -> np.ndarray:
    """Grip-to-torque ratios, N per N·m, of the ticks above half each cycle's peak torque."""
    return np.concatenate([c.data[m, 2] / c.data[m, 1] for c in cycles
                           if (m := c.data[:, 1] > 0.5 * c.data[:, 1].max()).any()])


def _grip_per_torque(cycles: list[Cycle]) -> float:
    """Median grip-to-torque ratio, N per N·m, over the ticks above half each cycle's peak."""
    return float(np.median(_grip_ratios(cycles)))


def _min_grip_per_torque(cycles: list[Cycle]) -> float:
    """The lowest grip-to-torque ratio, N per N·m, any demonstration turned with (ticks
    above half each cycle's peak torque): the robot never grips with less."""
    return float(np.min(_grip_ratios(cycles)))


def _fit_job(args: tuple[list[np.ndarray], str, int | None, int, float, bool]) -> Module:
    cycles, name, k, seed, reg, cv = args
    return fit_module(cycles, name=name, n_components=k, random_state=seed, reg_covar=reg,
                      cross_validate=cv)


def _fit_all(groups: list[tuple[str, list[np.ndarray]]], cfg: TrainConfig,
             tick: Callable[[str], None]) -> list[Module]:
    work = [(cycles, name, cfg.n_components, cfg.seed, cfg.reg_covar, cfg.cross_validate)
            for name, cycles in groups]
    # biggest first: the two worker processes then finish together
    order = sorted(range(len(work)), key=lambda i: -sum(len(c) for c in work[i][0]))
    out: dict[int, Module] = {}
    if cfg.jobs > 1:
        with ProcessPoolExecutor(max_workers=cfg.jobs) as pool:
            futures = {pool.submit(_fit_job, work[i]): i for i in order}
            for fut in futures:
                out[futures[fut]] = fut.result()
                tick(f"fitted {work[futures[fut]][1]}")
    else:
        for i in order:
            out[i] = _fit_job(work[i])
            tick(f"fitted {work[i][1]}")
    return [out[i] for i in range(len(work))]


def _selection_json(m: Module) -> dict[str, Any]:
    out: dict[str, Any] = {"forward_components": m.forward.n_components,
                           "inverse_components": m.inverse.n_components}
    for part, sel in (("forward", m.forward_selection), ("inverse", m.inverse_selection)):
        if sel is not None:
            out[f"{part}_selection"] = {
                "candidates": sel.candidates.tolist(), "bic": sel.bic.tolist(),
                "bic_choice": sel.n_components, "rows_scanned": sel.n_rows,
                "folds": sel.n_folds}
            if sel.n_folds:  # cross-validated
                out[f"{part}_selection"].update(
                    cv_mean_loglik=sel.cv_mean.tolist(), cv_se=sel.cv_se.tolist(),
                    cv_best=sel.cv_best, cv_agrees=sel.cv_agrees)
    return out


def _threshold_json(th: Threshold, cycles: list[Cycle]) -> dict[str, Any]:
    i, j = th.pair
    return {"value": th.value, "largest_within_group": th.largest, "margin": th.margin,
            "group": {"setup": th.group[0], "cycle": th.group[1]},
            "pair": [cycles[i].session_id, cycles[j].session_id],
            "rule": "largest DTW distance between trials of the same setup and the same cycle, "
                    "times (1 + margin)"}


def _labels(cycles: list[Cycle], members: list[int]) -> list[str]:
    return sorted({cycles[i].label for i in members})


def train_bottle(dataset: Path, out: Path, cfg: TrainConfig | None = None, *,
                 progress: Callable[[str], None] | None = None) -> TrainResult:
    """Read the aligned files in ``dataset``, fit, and write the model folder ``out``.

    ``progress`` is called with a short description after each of the stages (read, DTW,
    clustering, each module fit, writing). Raises :class:`DatasetError` for a dataset that
    cannot be trained on.
    """
    cfg = cfg or TrainConfig()
    tick = progress or (lambda _s: None)
    t0 = time.perf_counter()
    data: Dataset = load_cycles(Path(dataset), n_cycles=cfg.n_cycles, max_gap_s=cfg.max_gap_s)
    read_s = time.perf_counter() - t0
    tick(f"read {len(data.cycles)} cycles of {len(data.setups)} setups")
    fitted = fit_bottle(data, cfg, progress=tick)
    times = fitted.report["timings_s"]
    times["read_s"] = read_s
    times["total_s"] += read_s
    fitted.write(Path(out))
    tick(f"wrote {out}")
    return TrainResult(Path(out), fitted.report, times)


def fit_bottle(data: Dataset, cfg: TrainConfig | None = None, *,
               progress: Callable[[str], None] | None = None) -> FittedModel:
    """DTW, Algorithm 1 and the modules' GMMs on the cycles of ``data``; nothing written."""
    cfg = cfg or TrainConfig()
    tick = progress or (lambda _s: None)
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    cycles = data.cycles
    t1 = time.perf_counter()
    series, mean, std = normalise([c.data for c in cycles])
    dist = distance_matrix(series, jobs=cfg.jobs)
    times["dtw_s"] = time.perf_counter() - t1
    tick(f"DTW matrix {len(cycles)}×{len(cycles)}")

    try:
        th = within_group_threshold(dist, [(c.setup, c.cycle) for c in cycles], margin=cfg.margin)
    except ValueError as exc:
        where = data.files[0][0].parent if data.files else "dataset"
        raise DatasetError(f"{where}: {exc}") from None
    result = threshold_agglomerative(dist, th.value)
    clusters = _numbered(cycles, result)
    reference = scipy_average_clusters(dist, th.value)
    tick(f"{len(clusters)} clusters after {result.levels} levels of merging")

    t2 = time.perf_counter()
    names = [f"cluster{k + 1}" for k in range(len(clusters))]
    groups = [(n, [cycles[i].data for i in m]) for n, m in zip(names, clusters, strict=True)]
    groups.append(("single", [c.data for c in cycles]))
    modules = _fit_all(groups, cfg, tick)
    controller = MosaicController().fit(modules[:-1])
    single = MosaicController().fit(modules[-1:])
    times["fit_s"] = time.perf_counter() - t2
    turn_rad, rate = _turn_profile(cycles)

    cluster_of = np.empty(len(cycles), dtype=int)
    for k, m in enumerate(clusters):
        cluster_of[m] = k + 1
    table = table_4_2(cycles, cluster_of.tolist())
    report: dict[str, Any] = {
        "clusters": [_labels(cycles, m) for m in clusters],
        "threshold": th.value,
        "threshold_derivation": _threshold_json(th, cycles),
        "merge_levels": result.levels,
        "members": [[f"{cycles[i].label}/t{cycles[i].trial}" for i in m] for m in clusters],
        "split_labels": sorted({c.label for c in cycles
                                if len({int(cluster_of[i]) for i, d in enumerate(cycles)
                                        if d.label == c.label}) > 1}),
        "scipy_average_clusters": sorted(
            (_labels(cycles, m) for m in reference), key=lambda ls: ls[0]),
        "scipy_agrees": sorted(map(sorted, reference)) == sorted(map(sorted, clusters)),
        "modules": {n: {"cycles": len(m), **_selection_json(mod)}
                    for n, m, mod in zip(names, clusters, modules, strict=False)},
        "single_gmm": _selection_json(modules[-1]),
        "normalisation": {"dims": ["s_rad", "torque_nm", "grip_n"], "mean": mean.tolist(),
                          "std": std.tolist()},
        "task": {"turn_rad": turn_rad, "turn_rate_rad_s": rate,
                 "grip_per_torque_n_per_nm": _grip_per_torque(cycles),
                 "min_grip_per_torque_n_per_nm": _min_grip_per_torque(cycles)},
        "n_cycles": len(cycles),
        "timings_s": times,
    }
    arrays: dict[str, np.ndarray] = {f"mosaic.{k}": v for k, v in controller.to_arrays().items()}
    arrays.update({f"single.{k}": v for k, v in single.to_arrays().items()})
    arrays.update({"task.turn_rad": np.asarray(turn_rad),
                   "task.turn_rate_rad_s": np.asarray(rate),
                   "task.rate_by_s_rad_s": _rate_by_displacement(cycles, turn_rad),
                   "task.grip_per_torque": np.asarray(_grip_per_torque(cycles)),
                   "task.min_grip_per_torque": np.asarray(_min_grip_per_torque(cycles)),
                   "dtw.distance": dist,
                   "dtw.labels": np.asarray([f"{c.label}/t{c.trial}" for c in cycles])})
    curves = [(n, mod.forward_selection.candidates.tolist(),
               {"forward": mod.forward_selection.bic.tolist(),
                "inverse": mod.inverse_selection.bic.tolist()},
               {"forward": mod.forward.n_components, "inverse": mod.inverse.n_components})
              for n, mod in zip(names, modules, strict=False)
              if mod.forward_selection is not None and mod.inverse_selection is not None]
    times["total_s"] = time.perf_counter() - t0  # all but writing the folder
    files = {"report/table_4_2.md": table.encode(),
             "report/heatmap.png": heatmap_png(dist, cycles, th.value)}
    if curves:
        files["report/bic.png"] = bic_png(curves)
    info = {"trained_on": [{"file": p.name, "sha256": h} for p, h in data.files],
            "parameters": {"n_cycles": cfg.n_cycles, "margin": cfg.margin,
                           "max_gap_s": cfg.max_gap_s, "seed": cfg.seed,
                           "n_components": cfg.n_components,
                           "dtw": "thesis: least Euclidean path total / path length, "
                                  "dimensions z-scored over the dataset"},
            "metrics": {"clusters": len(clusters), "threshold": th.value,
                        "merge_levels": result.levels, "scipy_agrees": report["scipy_agrees"]},
            "modules": names}
    return FittedModel(BOTTLE_KIND, BOTTLE_VERSION, arrays, info, report,
                       report_name="report/report.json", files=files)


def load_bottle_model(folder: Path) -> BottleModel:
    """Load a model folder written by :func:`train_bottle` (checked: files, version, sha256)."""
    from services.trainer.artifact import ArtifactError

    art = read_artifact(Path(folder), kind=BOTTLE_KIND, version=BOTTLE_VERSION)

    def part(prefix: str) -> dict[str, np.ndarray]:
        return {k[len(prefix):]: v for k, v in art.arrays.items() if k.startswith(prefix)}

    try:
        controller = MosaicController.from_arrays(part("mosaic."))
        single = MosaicController.from_arrays(part("single."))
        turn_rad = float(art.arrays["task.turn_rad"])
        rate = float(art.arrays["task.turn_rate_rad_s"])
        grip_ratio = float(art.arrays["task.grip_per_torque"])
        rate_by_s = np.asarray(art.arrays["task.rate_by_s_rad_s"], dtype=float)
        min_grip_ratio = float(art.arrays.get("task.min_grip_per_torque", 0.0))
    except (KeyError, ValueError) as exc:
        raise ArtifactError(f"{Path(folder) / 'arrays.npz'}: {exc}") from None
    return BottleModel(Path(folder), art.manifest, controller, single, rate, turn_rad,
                       grip_ratio, rate_by_s, min_grip_ratio)
