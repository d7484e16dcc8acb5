"""How reliably the clustering reproduces thesis Table 4.2, over simulator seeds.

For each seed of ``--seeds`` the 7 training setups × 3 trials are simulated and aligned
(without zenoh) into a temporary folder, and the training's clustering runs alone: first four
cycles of every trial, z-scored, DTW matrix (thesis definition), threshold from the same-setup
same-cycle repeats + 10 %, then Algorithm 1 and scipy's average linkage at that threshold.
Each result is compared, series by series (all 84), with Table 4.2's three clusters:

    A = b4c3_1;  B = cycle 1 of b2c3, b3c1–b3c4 and cycles 2–4 of b4c3;
    C = cycles 1–4 of b1c3 and cycles 2–4 of b2c3, b3c1–b3c4.

A seed matches when there are exactly three clusters with exactly these members.

    python -m bench.table_4_2 [--seeds 0-9 | --seeds 0,3,7] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

from learning.clustering import (
    scipy_average_clusters,
    threshold_agglomerative,
    within_group_threshold,
)
from learning.dtw import distance_matrix, normalise
from services.app.align import simulate_aligned_dataset
from services.sim.bottle.demonstration import TRAINING_SETUPS, table_4_2_cluster
from services.trainer.bottle_dataset import Cycle, DatasetError, load_cycles


def table_cluster(setup: str, cycle: int) -> str:
    """Table 4.2's cluster (A, B or C for 1, 2, 3) of cycle ``cycle`` of ``setup``."""
    return "ABC"[table_4_2_cluster(setup, cycle) - 1]


def matches(clusters: list[list[int]], expected: list[str]) -> bool:
    """Exactly Table 4.2's partition of the series."""
    want = {frozenset(i for i, e in enumerate(expected) if e == k) for k in set(expected)}
    return {frozenset(c) for c in clusters} == want


def _grouped(cycles: list[Cycle], members: list[int]) -> str:
    """Members as ``label t1/t3`` groups."""
    by: dict[str, list[str]] = {}
    for i in members:
        by.setdefault(cycles[i].label, []).append(f"t{cycles[i].trial}")
    return ", ".join(f"{lab} {'/'.join(ts)}" for lab, ts in by.items())


def how(clusters: list[list[int]], cycles: list[Cycle], expected: list[str]) -> list[str]:
    """Each found cluster's make-up by Table 4.2 cluster: the series away from their own
    cluster's majority, and the members of every piece split off a Table cluster."""
    lines, seen = [], set()
    for members in sorted(clusters, key=len, reverse=True):
        counts = Counter(expected[i] for i in members)
        major = counts.most_common(1)[0][0]
        line = f"cluster of {len(members)}: " + ", ".join(
            f"{n} of {x}" for x, n in sorted(counts.items()))
        stray = [i for i in members if expected[i] != major]
        if stray:
            line += f"; strays: {_grouped(cycles, stray)}"
        if major in seen:
            line += f"; split off {major}: {_grouped(cycles, members)}"
        seen.add(major)
        lines.append(line)
    return lines


def run_seed(seed: int) -> dict[str, Any]:
    """One seed's clustering against Table 4.2; ``error`` when its dataset cannot be read."""
    with tempfile.TemporaryDirectory(prefix=f"pbdlab-t42-s{seed}-") as tmp:
        simulate_aligned_dataset(Path(tmp), TRAINING_SETUPS, 3, seed, jobs=2)
        try:
            cycles = load_cycles(Path(tmp)).cycles
        except DatasetError as exc:  # as train would refuse it: a finding, not a crash
            return {"seed": seed, "error": str(exc)}
    series, _, _ = normalise([c.data for c in cycles])
    dist = distance_matrix(series, jobs=2)
    th = within_group_threshold(dist, [(c.setup, c.cycle) for c in cycles])
    alg1 = threshold_agglomerative(dist, th.value)
    ref = scipy_average_clusters(dist, th.value)
    expected = [table_cluster(c.setup, c.cycle) for c in cycles]
    i, j = th.pair
    return {
        "seed": seed, "threshold": th.value, "largest": th.largest,
        "pair": [f"{cycles[i].label}/t{cycles[i].trial}", f"{cycles[j].label}/t{cycles[j].trial}"],
        "algorithm1": {"clusters": len(alg1.clusters), "levels": alg1.levels,
                       "match": matches(alg1.clusters, expected),
                       "how": how(alg1.clusters, cycles, expected)},
        "scipy": {"clusters": len(ref), "match": matches(ref, expected),
                  "how": how(ref, cycles, expected)},
    }


def parse_seeds(text: str) -> list[int]:
    """``0-9`` or ``0,3,7`` (or both, comma-separated)."""
    out: list[int] = []
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        out += list(range(int(lo), int(hi) + 1)) if hi else [int(lo)]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=parse_seeds, default=list(range(10)),
                    help="simulator seeds, e.g. 0-9 or 0,3,7 (default 0-9)")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="write all results")
    args = ap.parse_args()
    t0 = time.perf_counter()
    print(f"{'seed':>4} {'threshold':>9} {'largest':>8}  {'largest pair':27} {'Alg.1 n':>7} "
          f"{'levels':>6} {'match':>5} {'scipy n':>7} {'match':>5}")
    results = []
    for seed in args.seeds:
        r = run_seed(seed)
        results.append(r)
        if "error" in r:
            print(f"{seed:4d} dataset refused (counts as not reproduced): {r['error']}")
            continue
        a, s = r["algorithm1"], r["scipy"]
        print(f"{seed:4d} {r['threshold']:9.4f} {r['largest']:8.4f}  {' ~ '.join(r['pair']):27} "
              f"{a['clusters']:7d} {a['levels']:6d} {'yes' if a['match'] else 'NO':>5} "
              f"{s['clusters']:7d} {'yes' if s['match'] else 'NO':>5}")
        for name, res in (("Algorithm 1", a), ("scipy", s)):
            if not res["match"]:
                for line in res["how"]:
                    print(f"       {name}: {line}")
    n = len(results)
    ok = [r for r in results if "error" not in r]
    n_a = sum(r["algorithm1"]["match"] for r in ok)
    n_s = sum(r["scipy"]["match"] for r in ok)
    refused = f", {n - len(ok)} dataset(s) refused" if len(ok) < n else ""
    print(f"Algorithm 1 reproduced Table 4.2 on {n_a}/{n} seeds, scipy on {n_s}/{n}{refused} "
          f"({time.perf_counter() - t0:.0f} s)")
    if args.json is not None:
        args.json.write_text(json.dumps({"algorithm1_matches": n_a, "scipy_matches": n_s,
                                         "seeds": results}, indent=1))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
