"""Training speed: the DTW matrix against dtaidistance's own, and ``pbdlab train bottle`` whole.

Dataset: the 7 training setups × 3 trials, simulated (``--seed``, default 0) and aligned
without zenoh (setup, not timed), or the ``*.aligned.mcap`` files of ``--dataset DIR``.

DTW: the 84 cycles {s, τ, F}, z-scored, through ``learning.dtw.distance_matrix(jobs=2)`` (the
thesis' mean Euclidean point cost along the path; dtaidistance C paths in 2 worker processes)
and, alternating in the same process, the baseline ``dtaidistance.dtw_ndim.distance_matrix_fast``
(its own sqrt-of-summed-squares definition, OpenMP). Best and median of ``--repeats`` after one
untimed warm-up each; target ours / theirs ≤ 1.2. The Spearman correlation of the two
matrices' upper triangles is printed for information (the definitions differ).

Whole training: ``python -m services.cli train bottle DIR --out OUT`` in a fresh process,
wall clock, and the stage times it wrote to ``OUT/report/report.json``.

    python -m bench.train_bottle [--dataset DIR] [--repeats 3] [--seed 0] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from dtaidistance import dtw_ndim
from scipy.stats import spearmanr

from learning.dtw import distance_matrix, normalise
from services.app.align import simulate_aligned_dataset
from services.sim.bottle.demonstration import TRAINING_SETUPS
from services.trainer.bottle_dataset import load_cycles

TARGET_RATIO = 1.2
JOBS = 2


def time_dtw(series: list[np.ndarray], repeats: int) -> dict[str, Any]:
    """Both matrices, alternating; times in s."""
    runs: dict[str, Callable[[], np.ndarray]] = {
        "ours": lambda: distance_matrix(series, jobs=JOBS),
        "dtaidistance": lambda: np.asarray(dtw_ndim.distance_matrix_fast(series, ndim=3)),
    }
    mats = {name: f() for name, f in runs.items()}  # warm-up: pool fork, OpenMP threads
    times: dict[str, list[float]] = {name: [] for name in runs}
    for _ in range(repeats):
        for name, f in runs.items():
            t0 = time.perf_counter()
            f()
            times[name].append(time.perf_counter() - t0)
    iu = np.triu_indices(len(series), 1)
    rho = float(spearmanr(mats["ours"][iu], mats["dtaidistance"][iu]).statistic)
    best = {n: min(t) for n, t in times.items()}
    median = {n: statistics.median(t) for n, t in times.items()}
    ratio = best["ours"] / best["dtaidistance"]
    return {"series": len(series), "times_s": times, "best_s": best, "median_s": median,
            "ratio_best": ratio, "ratio_median": median["ours"] / median["dtaidistance"],
            "spearman": rho, "target_ratio": TARGET_RATIO, "pass": ratio <= TARGET_RATIO}


def time_training(folder: Path) -> dict[str, Any]:
    """``pbdlab train bottle`` as a subprocess: wall s, and its report's stage times, s."""
    with tempfile.TemporaryDirectory(prefix="pbdlab-train-bench-") as tmp:
        out = Path(tmp) / "model"
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "services.cli", "train", "bottle",
                               str(folder), "--out", str(out)], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            return {"wall_s": wall, "error": proc.stderr.strip().splitlines()[-1:]}
        report = json.loads((out / "report" / "report.json").read_text())
    stages = {k: float(v) for k, v in report["timings_s"].items()}
    inside = stages.get("total_s", sum(stages.values()))  # the trainer's own clock
    return {"wall_s": wall, "stages_s": stages, "clusters": len(report["clusters"]),
            "other_s": wall - inside}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path, default=None,
                    help="folder of *.aligned.mcap (default: simulate the 21 trials)")
    ap.add_argument("--repeats", type=int, default=3, help="timed DTW calls each (default 3)")
    ap.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="write all numbers")
    args = ap.parse_args()
    if args.repeats < 1:
        ap.error("--repeats must be ≥ 1")
    with tempfile.TemporaryDirectory(prefix="pbdlab-train-data-") as tmp:
        folder = args.dataset
        if folder is None:
            folder = Path(tmp)
            t0 = time.perf_counter()
            simulate_aligned_dataset(folder, TRAINING_SETUPS, 3, args.seed, jobs=JOBS)
            print(f"dataset: {len(TRAINING_SETUPS)} setups × 3 trials, seed {args.seed}, "
                  f"simulated and aligned in {time.perf_counter() - t0:.1f} s (not measured)")
        cycles = load_cycles(folder).cycles
        load = os.getloadavg()[0]
        series, _, _ = normalise([c.data for c in cycles])
        dtw = time_dtw(series, args.repeats)
        train = time_training(folder)
    lengths = [len(s) for s in series]
    print(f"1-min load average before timing: {load:.2f} on {os.cpu_count()} CPUs "
          "(other work on a shared machine slows both sides)")
    print(f"DTW {dtw['series']}×{dtw['series']} ({min(lengths)}–{max(lengths)} ticks per "
          f"cycle), best / median of {args.repeats}:")
    for name, what in (("ours", f"learning.dtw.distance_matrix(jobs={JOBS})"),
                       ("dtaidistance", "dtw_ndim.distance_matrix_fast (OpenMP)")):
        print(f"  {what:46} {dtw['best_s'][name]:.3f} s / {dtw['median_s'][name]:.3f} s")
    print(f"  ratio ours / dtaidistance: {dtw['ratio_best']:.2f} best, {dtw['ratio_median']:.2f} "
          f"median  (target <= {TARGET_RATIO}: {'PASS' if dtw['pass'] else 'MISS'})")
    print(f"  Spearman ρ of the upper triangles (thesis vs dtaidistance definition): "
          f"{dtw['spearman']:.4f}")
    if "error" in train:
        print(f"train bottle FAILED after {train['wall_s']:.1f} s: {train['error']}")
    else:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in train["stages_s"].items())
        print(f"train bottle (fresh process): {train['wall_s']:.1f} s wall, {train['clusters']} "
              f"clusters; stages s: {stages}; rest (start-up, imports, writing the folder) "
              f"{train['other_s']:.2f}")
    if args.json is not None:
        args.json.write_text(json.dumps({"load_average": load, "dtw": dtw, "train": train},
                                        indent=1))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
