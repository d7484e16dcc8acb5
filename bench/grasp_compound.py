"""Combined primitive grasp models with the thesis' feasibility test and with the hand test.

Eq. 3.32 keeps a projection when the palm position lies outside the other primitives; a hand
placed on one box of the spray flask may still reach into its neighbour. With
``CompoundGraspModel(hand_points_m=...)`` the nearest feasible projections are also tested at
the corners of the open hand's links (:meth:`GraspWorld.hand_points_m`). This bench trains the
compound's primitive models (``--n`` lattice candidates each, K = ``--components``), then
plans and executes the same ``--queries`` starting poses with the thesis' test alone and with
the hand test for each ``--candidates`` count, and prints force closure, lift, collisions and
planning time (median of single plans in this process).

    python -m bench.grasp_compound [--object spray_flask] [--n 8000] [--components 40]
                                   [--sigma 0.25] [--queries 200] [--candidates 8,40]
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from learning.compound_grasp import CompoundGraspModel
from learning.grasp import GraspModel
from learning.superquadric import parse_compound
from services.sim.grasp.catalogue import COMPOUNDS, PRIMITIVES, compound_path
from services.sim.grasp.data import generate
from services.sim.grasp.execute import bench_plans
from services.sim.grasp.world import GraspWorld, compound_spec


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--object", choices=COMPOUNDS, default="spray_flask")
    ap.add_argument("--n", type=int, default=8000, help="lattice candidates per primitive")
    ap.add_argument("--components", type=int, default=40)
    ap.add_argument("--sigma", type=float, default=0.25)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument("--candidates", default="8,40",
                    help="hand-test candidate counts, comma-separated")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = ap.parse_args(argv)
    doc = json.loads(compound_path(args.object).read_text())
    prims = parse_compound(doc)
    models = {}
    for name in sorted({p.name for p in prims}):
        ds = generate(PRIMITIVES[name], args.n, seed=args.seed, jobs=2)
        if ds.n_kept < 20:
            print(f"{name}: {ds.n_kept} grasps kept of {args.n}; no model", file=sys.stderr)
            return 1
        X = ds.features()
        k = min(args.components, ds.n_kept // 10)
        models[name] = GraspModel(k, sigma=args.sigma, random_state=args.seed).fit(X)
        print(f"{name}: {ds.n_kept} grasps, K={k}", file=sys.stderr, flush=True)
    with GraspWorld() as world:
        points = world.hand_points_m()
    settings: list[tuple[str, dict[str, Any]]] = [("thesis test (palm position)", {})]
    for c in (int(v) for v in args.candidates.split(",") if v.strip()):
        settings.append((f"hand test, {c} candidates",
                         {"hand_points_m": points, "hand_candidates": c}))
    rows = []
    for label, kw in settings:
        model = CompoundGraspModel(sigma=args.sigma, **kw).fit(prims, models)
        row = bench_plans(compound_spec(doc), model, args.queries, seed=args.seed + 1, jobs=2)
        row["label"] = label
        rows.append(row)
    if args.json:
        print(json.dumps(rows))
        return 0
    print(f"{args.object}: {len(prims)} primitives, {args.queries} starting poses, cut-off "
          f"{args.sigma:g} σ, {len(points)} hand points")
    print(f"{'feasibility':34s}{'FC':>8s}{'lifted':>8s}{'collide':>9s}{'median µs':>11s}")
    for r in rows:
        print(f"{r['label']:34s}{r['force_closure_rate']:>8.1%}{r['lift_rate']:>8.1%}"
              f"{r['collision_rate']:>9.1%}{r['plan_us_median']:>11.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
