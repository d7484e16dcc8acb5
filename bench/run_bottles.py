"""The robot results: the modular model and the one-GMM baseline on bottles b1, b4, b5, b6.

Each run is ``python -m services.cli run bottle --model DIR --bottle B [--single-gmm] --json``
in a fresh process (b4 loosely screwed, as the thesis tested it; b5 and b6 are novel), timed
by wall clock. Prints per run: opened, cycles, peak torque (N·m), the dominant module of each
cycle and the wall time; then whether the thesis' expectation holds for the modular model:
cluster3 the most frequent dominant module on b1, cluster2 on b4. A run that fails is
reported and the bench goes on (exit code 0: it is a measurement).

``--model DIR`` takes a folder written by ``pbdlab train bottle``; without it the 7 training
setups × 3 trials are simulated (seed 0), aligned and trained on first (not timed).

``--seeds 1,2,3,4,5`` instead trains one model per dataset seed (the defaults each time) and
runs the modular model on b1, b4 loose, b4 tight, b5 and b6 with each: the seed × bottle
table of which opened, and whether cluster 3 leads on b1 and cluster 2 on b4. Two more
columns are caps no demonstration had, which the controller should stop on as outside what
it learnt: b1 glued (ten times its friction) and b1 with no thread (no friction), run in this
process (``pbdlab run bottle`` has no option for them).

    python -m bench.run_bottles [--model DIR] [--json OUT]
    python -m bench.run_bottles --seeds 1,2,3,4,5 [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

BOTTLES = ("b1", "b4", "b5", "b6")
EXPECTED = {"b1": "cluster3", "b4": "cluster2"}  # thesis §4.4: the module that should lead


def run_one(model: Path, bottle: str, single: bool, *, tight: bool = False) -> dict[str, Any]:
    """One run's JSON result plus ``wall_s``; ``error`` instead when it printed none."""
    cmd = [sys.executable, "-m", "services.cli", "run", "bottle", "--model", str(model),
           "--bottle", bottle, "--json", "--listen", "tcp/127.0.0.1:0"]
    cmd += (["--single-gmm"] if single else []) + (["--tight"] if tight else [])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    base = {"bottle": bottle, "model": "single GMM" if single else "MOSAIC", "wall_s": wall,
            "rc": proc.returncode}
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("{")]
    if not lines:
        tail = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {**base, "error": tail}
    return {**base, **json.loads(lines[-1])}


def expectation(r: dict[str, Any]) -> str:
    """Whether ``EXPECTED[bottle]`` is strictly the most frequent dominant module."""
    want = EXPECTED[r["bottle"]]
    counts = Counter(r["dominant_modules"])
    others = max((n for m, n in counts.items() if m != want), default=0)
    held = counts[want] > others
    return (f"{r['bottle']}: expected {want} to dominate; dominant counts "
            f"{dict(sorted(counts.items()))} -> {'holds' if held else 'does NOT hold'}")


def train_default(out: Path, seed: int = 0) -> None:
    from services.app.align import simulate_aligned_dataset
    from services.sim.bottle.demonstration import TRAINING_SETUPS
    from services.trainer.bottle import TrainConfig, train_bottle

    data = out.parent / f"dataset-{seed}"
    simulate_aligned_dataset(data, TRAINING_SETUPS, 3, seed, jobs=2)
    train_bottle(data, out, TrainConfig())


SEED_RUNS = (("b1", False), ("b4", False), ("b4", True), ("b5", False), ("b6", False))
UNLEARNT = (("glued", 10.0), ("no thread", 0.0))  # b1 with its friction scaled


def run_unlearnt(model: Path, friction_scale: float) -> dict[str, Any]:
    """The modular model on b1 with its thread friction scaled, in this process."""
    from services.controller.bottle import RunConfig, run_bottle
    from services.controller.bottle_run import _import_pybullet_quietly
    from services.trainer.bottle import load_bottle_model

    _import_pybullet_quietly()
    from services.sim.bottle.world import BottleWorld, WorldConfig

    loaded = load_bottle_model(model)
    t0 = time.perf_counter()
    with BottleWorld(WorldConfig("b1", friction_scale=friction_scale)) as world:
        result = run_bottle(world, loaded.fresh(), RunConfig.of(loaded), bottle="b1")
    return {**result.to_json(), "model": "MOSAIC", "friction_scale": friction_scale,
            "wall_s": time.perf_counter() - t0}


def _cell(r: dict[str, Any]) -> str:
    """``open 4c c3``: the outcome, the cycles, the module dominant in most cycles (``c3=c2``
    when two lead in as many)."""
    if "error" in r:
        return "FAILED"
    counts = Counter(m for m in r["dominant_modules"] if m).most_common()
    lead = "=".join(f"c{m.removeprefix('cluster')}" for m, n in counts if n == counts[0][1])
    return (f"{'open' if r['opened'] else 'OUTSIDE' if r['outside'] else 'shut'}"
            f" {r['cycles']}c" + (f" {lead}" if lead else ""))


def across_seeds(seeds: list[int], root: Path) -> list[dict[str, Any]]:
    """One model per dataset seed, the modular model on every bottle; prints the table."""
    results = []
    names = [b + (" tight" if t else " loose" if b == "b4" else "") for b, t in SEED_RUNS]
    names += [f"b1 {n}" for n, _ in UNLEARNT]
    print(f"{'seed':>4}  " + "  ".join(f"{n:>12}" for n in names))
    for seed in seeds:
        model = root / f"model-{seed}"
        train_default(model, seed)
        row = []
        for bottle, tight in SEED_RUNS:
            r = {**run_one(model, bottle, False, tight=tight), "seed": seed, "tight": tight}
            results.append(r)
            row.append(f"{_cell(r):>12}")
        for _, scale in UNLEARNT:
            r = {**run_unlearnt(model, scale), "seed": seed}
            results.append(r)
            row.append(f"{_cell(r):>12}")
        print(f"{seed:4d}  " + "  ".join(row), flush=True)
    print("(open/shut/OUTSIDE: cap off, not off, stopped outside what it learnt; Nc: cycles; "
          "cK: the module dominant in most cycles; glued: 10× b1's friction, no thread: none)")
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", type=Path, default=None,
                    help="model folder (default: simulate seed 0 and train one)")
    ap.add_argument("--json", type=Path, default=None, metavar="OUT", help="write all results")
    ap.add_argument("--seeds", default=None, metavar="S,S,...",
                    help="train one model per dataset seed and run every bottle with each")
    args = ap.parse_args()
    if args.seeds is not None:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="pbdlab-run-bench-") as tmp:
            runs = across_seeds([int(s) for s in args.seeds.split(",")], Path(tmp))
        print(f"wall time, training included: {time.perf_counter() - t0:.0f} s")
        if args.json is not None:
            args.json.write_text(json.dumps({"runs": runs}, indent=1))
        return
    t_start = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="pbdlab-run-bench-") as tmp:
        model = args.model
        if model is None:
            model = Path(tmp) / "model"
            t0 = time.perf_counter()
            train_default(model)
            print(f"model: seed 0 dataset, trained in {time.perf_counter() - t0:.0f} s "
                  "(not measured)")
        results = [run_one(model, b, single) for b in BOTTLES for single in (False, True)]
    print(f"{'bottle':8} {'model':10} {'opened':6} {'cycles':>6} {'peak N·m':>8}  "
          f"{'dominant module per cycle':34} {'wall s':>6}")
    for r in results:
        name = r["bottle"] + (" loose" if r["bottle"] == "b4" else "")
        if "error" in r:
            print(f"{name:8} {r['model']:10} FAILED (rc {r['rc']}): {r['error']}  "
                  f"{r['wall_s']:.1f}")
            continue
        dom = ("single GMM, every cycle" if r["model"] == "single GMM" else
               " ".join(m.removeprefix("cluster") for m in r["dominant_modules"]))
        print(f"{name:8} {r['model']:10} {'yes' if r['opened'] else 'NO':6} {r['cycles']:6d} "
              f"{r['peak_torque']:8.3f}  {dom:34} {r['wall_s']:6.1f}"
              + ("  (stopped: outside the model)" if r["outside"] else ""))
    print("(dominant module: the cluster number; the baseline has its one GMM only)")
    checks = [expectation(r) for r in results
              if r["model"] == "MOSAIC" and r["bottle"] in EXPECTED and "error" not in r]
    for line in checks:
        print(line)
    print(f"wall time, training included: {time.perf_counter() - t_start:.0f} s")
    if args.json is not None:
        args.json.write_text(json.dumps({"runs": results, "expectations": checks}, indent=1))
        print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
