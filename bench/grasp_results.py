"""Grasp planning results in simulation against the thesis' Tables 3.1 and 3.2, one run.

Familiar objects (§3.3, Table 3.1): for the cylinder, cuboid, duck, teddy and mug of
:data:`services.sim.grasp_catalogue.FAMILIAR`, generate ``--n`` lattice candidates
(:func:`services.sim.grasp.data.generate`; 6,000 by default, as ``pbdlab sim grasps``), fit
the grasp model as ``pbdlab train grasp`` does with its defaults (K and σ chosen by planning
success, :mod:`services.trainer.grasp`; ``--select bic`` for the thesis' BIC rule), then plan
``--queries`` random starting poses (3–50 cm from the surface, random orientation) and execute
them in the grasp world with a lift test (:func:`services.sim.grasp.execute.bench_plans`).
The thesis' Barrett rows are printed beside
(ashtray, shoe, joystick, plane: force closure 85–100 %); its objects were GraspIt!'s, ours
are pybullet_data's, so only the scale of the figures compares.

Novel objects (§3.5, Table 3.2): a primitive model is trained the same way for each shape
primitive of Table 3.3 a compound needs (sphere1, cylinder1, box1..box5, in their own
frames), the combined model is built from the shipped JSON (novel object, spray flask,
bedside table) as ``pbdlab bench grasp --object`` builds it (with the hand trim;
``--no-hand-trim`` for Eq. 3.32's palm test alone) and benched on the compound body; beside it a
model trained directly on grasps generated on the compound itself (the thesis did this for
the novel object only: 98.1 %). Last, feasible grasps per second of generation against the
thesis' "roughly one per five seconds" (GraspIt!).

    python -m bench.grasp_results [--n 6000] [--queries 500] [--jobs 2] [--seed 0]
                                  [--select planning|bic] [--components K] [--sigma S]
                                  [--no-hand-trim] [--only NAME,...] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from learning.compound_grasp import CompoundGraspModel
from learning.grasp import GraspModel
from learning.superquadric import parse_compound
from services.app.grasp import GenerateGraspsRequest, combine
from services.sim.grasp.catalogue import FAMILIAR, PRIMITIVES, compound_path
from services.sim.grasp.data import GraspDataset, generate
from services.sim.grasp.execute import bench_plans
from services.sim.grasp.world import ObjectSpec, compound_spec
from services.trainer.grasp import fit_grasp

FAMILIAR_OBJECTS = ("cylinder", "cuboid", "duck", "teddy", "mug")
NOVEL_OBJECTS = ("novel_object", "spray_flask", "bedside_table")
# Table 3.1, Barrett hand: object, training size, mean ε train, K, force closure, ε result, ms.
THESIS_BARRETT = (("ashtray", 1560, 0.0975, 15, 1.00, 0.1644, 4.3),
                  ("shoe", 629, 0.0019, 25, 0.99, 0.0034, 6.9),
                  ("joystick", 1500, 0.0061, 20, 0.98, 0.0064, 5.9),
                  ("plane", 1374, 0.0002, 55, 0.85, 0.0003, 15.1))
# Table 3.2: force closure and mean ms.
THESIS_NOVEL = {"novel_object (direct)": (0.981, 13.8), "novel_object": (0.921, 21.9),
                "spray_flask": (0.910, 16.0), "bedside_table": (0.822, 21.1)}
THESIS_KEPT_PER_S = 1.0 / 5.0  # §3.2.1: "roughly one per five seconds"


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _fit(ds: GraspDataset, args: argparse.Namespace) -> tuple[GraspModel, dict[str, Any]]:
    k = None if args.components is None else min(args.components, ds.n_kept // 10)
    fitted = fit_grasp(ds, [], seed=args.seed, n_components=k, sigma=args.sigma,
                       select=args.select, jobs=args.jobs)
    return GraspModel.from_arrays(fitted.arrays), fitted.report.get("selection", {})


MIN_KEPT = 20  # fewer force-closure grasps than this: no model (as pbdlab train grasp)


def _train(spec: ObjectSpec, label: str, args: argparse.Namespace
           ) -> tuple[GraspDataset, GraspModel | None, dict[str, Any]]:
    n, seed, jobs = args.n, args.seed, args.jobs
    t0 = time.perf_counter()
    ds = generate(spec, n, seed=seed, jobs=jobs)
    gen = {"object": label, "tried": ds.n_tried, "kept": ds.n_kept,
           "collision": ds.n_collision, "generate_s": ds.elapsed_s,
           "kept_per_s": ds.kept_per_s, "tried_per_s": ds.tried_per_s}
    if ds.n_kept < MIN_KEPT:
        _log(f"  {label}: kept {ds.n_kept}/{n}, too few for a model; skipped")
        return ds, None, gen
    model, gen["selection"] = _fit(ds, args)
    gen["fit_s"] = time.perf_counter() - t0 - ds.elapsed_s
    _log(f"  {label}: kept {ds.n_kept}/{n} in {ds.elapsed_s:.1f} s, K={model.n_components_}, "
         f"σ={model.sigma:g} (chosen in {gen['fit_s']:.0f} s)")
    return ds, model, gen


def _bench(spec: ObjectSpec, planner: Any, label: str, args: argparse.Namespace,
           ds: GraspDataset | None) -> dict[str, Any]:
    row = bench_plans(spec, planner, args.queries, seed=args.seed + 1, jobs=args.jobs,
                      lift=True, training_size=None if ds is None else ds.n_kept,
                      training_epsilon_mean=None if ds is None else float(ds.epsilon.mean()))
    row["label"] = row["base"] = label
    row["sigma"] = float(np.mean(getattr(planner, "sigma_", planner.sigma)))
    _log(f"  {label}: force closure {row['force_closure_rate']:.1%}, "
         f"lift {row['lift_rate']:.1%}, executed in {row['execute_s']:.1f} s")
    return row


def _wanted(name: str, args: argparse.Namespace) -> bool:
    only = [v.strip() for v in args.only.split(",") if v.strip()]
    return not only or name in only


def run(args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {"n": args.n, "queries": args.queries, "seed": args.seed,
                           "components": args.components, "sigma": args.sigma,
                           "select": args.select, "hand_trim": not args.no_hand_trim,
                           "jobs": args.jobs, "familiar": [], "novel": [], "generation": [],
                           "skipped": []}
    _log("familiar objects")
    for name in [o for o in FAMILIAR_OBJECTS if _wanted(o, args)]:
        spec = FAMILIAR[name]
        ds, model, gen = _train(spec, name, args)
        out["generation"].append(gen)
        if model is None:
            out["skipped"].append(f"{name}: {ds.n_kept} force-closure grasps of {args.n}")
            continue
        out["familiar"].append(_bench(spec, model, name, args, ds))
    _log("primitives")
    needed: list[str] = []
    docs = {c: json.loads(compound_path(c).read_text()) for c in NOVEL_OBJECTS
            if _wanted(c, args)}
    for doc in docs.values():
        for prim in doc["primitives"]:
            if prim["name"] not in needed:
                needed.append(prim["name"])
    models: dict[str, GraspModel] = {}
    prim_data: dict[str, int] = {}
    for name in needed:
        ds, model, gen = _train(PRIMITIVES[name], name, args)
        out["generation"].append(gen)
        if model is not None:
            models[name], prim_data[name] = model, ds.n_kept
    _log("compound objects")
    for cname, doc in docs.items():
        spec = compound_spec(doc)
        prims = parse_compound(doc)
        missing = sorted({p.name for p in prims} - set(models))
        if missing:
            out["skipped"].append(f"{cname} (combined): no model for {', '.join(missing)}")
        else:
            if args.no_hand_trim:
                combined = CompoundGraspModel(sigma=args.sigma).fit(prims, models)
            else:
                combined = combine(doc, models)
                if args.sigma is not None:
                    combined.sigma_[:] = args.sigma
            row = _bench(spec, combined, cname, args, None)
            row["training_size"] = sum(prim_data[name] for name in {q.name for q in prims})
            row["components_kept"] = int(combined.kept_.sum())
            out["novel"].append(row)
        label = f"{cname} (direct)"
        if cname != "novel_object":  # the thesis trained the novel object's direct model only
            continue
        ds, direct, gen = _train(spec, label, args)
        out["generation"].append(gen)
        if direct is None:
            out["skipped"].append(f"{label}: {ds.n_kept} force-closure grasps of {args.n}")
        else:
            out["novel"].append(_bench(spec, direct, label, args, ds))
    return out


def _pct(v: float | None) -> str:
    return "—" if v is None else f"{100 * v:.1f}%"


def _num(v: float | None, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def report(res: dict[str, Any]) -> str:
    """The results as text tables in the layout of Tables 3.1 and 3.2."""
    k = res["select"] if res.get("components") is None else res["components"]
    sig = res["select"] if res.get("sigma") is None else f"{res['sigma']:g} σ"
    lines = [f"Table 3.1 layout: familiar objects, three-finger hand in pybullet "
             f"(--n {res['n']}, --queries {res['queries']}, K {k}, cut-off {sig}); thesis "
             f"Barrett columns right"]
    fam = res["familiar"]
    cols = [r["label"] for r in fam] + [f"thesis {t[0]}" for t in THESIS_BARRETT]
    lines.append(f"{'':30s}" + "".join(f"{c:>16s}" for c in cols))

    def line(title: str, ours: list[str], thesis: list[str]) -> None:
        lines.append(f"{title:30s}" + "".join(f"{v:>16s}" for v in ours + thesis))

    line("Number of training data", [str(r["training_size"]) for r in fam],
         [str(t[1]) for t in THESIS_BARRETT])
    line("Average grasp quality (train)", [_num(r["training_epsilon_mean"], ".4f") for r in fam],
         [f"{t[2]:.4f}" for t in THESIS_BARRETT])
    line("Number of Gaussians", [str(r["components"]) for r in fam],
         [str(t[3]) for t in THESIS_BARRETT])
    line("Cut-off (σ)", [f"{r['sigma']:g}" for r in fam], ["1"] * len(THESIS_BARRETT))
    line("Force-closure grasp found", [_pct(r["force_closure_rate"]) for r in fam],
         [_pct(t[4]) for t in THESIS_BARRETT])
    line("Lifted (lift test)", [_pct(r["lift_rate"]) for r in fam], ["—"] * len(THESIS_BARRETT))
    line("In collision", [_pct(r["collision_rate"]) for r in fam], ["—"] * len(THESIS_BARRETT))
    line("Average grasp quality (result)", [_num(r["result_epsilon_mean"], ".4f") for r in fam],
         [f"{t[5]:.4f}" for t in THESIS_BARRETT])
    line("Mean computation time (ms)", [f"{r['plan_us_mean'] / 1e3:.3f}" for r in fam],
         [f"{t[6]:.1f}" for t in THESIS_BARRETT])
    line("Median / p99 (µs)", [f"{r['plan_us_median']:.0f}/{r['plan_us_p99']:.0f}" for r in fam],
         ["—"] * len(THESIS_BARRETT))
    line("Variance (ms²)", [f"{r['plan_us_var'] / 1e6:.2e}" for r in fam],
         ["—"] * len(THESIS_BARRETT))
    line("Projected queries", [_pct(r["projected_rate"]) for r in fam], ["—"] * 4)

    lines += ["", "Table 3.2 layout: novel objects (combined primitive GMMs) and direct models"]
    lines.append(f"{'approach and object':34s}{'K':>5s}{'train':>7s}{'FC found':>10s}"
                 f"{'thesis':>8s}{'lifted':>8s}{'collide':>8s}{'feasible':>9s}"
                 f"{'mean ms':>9s}{'thesis':>8s}{'p99 µs':>8s}{'var ms²':>10s}")
    for r in res["novel"]:
        base = r.get("base", r["label"])
        kind = "direct GMM" if base.endswith("(direct)") else "combined GMM"
        th = THESIS_NOVEL.get(base)
        lines.append(
            f"{kind + ', ' + base.replace(' (direct)', ''):34s}{r['components']:>5d}"
            f"{r['training_size']:>7d}{_pct(r['force_closure_rate']):>10s}"
            f"{_pct(th[0]) if th else '—':>8s}{_pct(r['lift_rate']):>8s}"
            f"{_pct(r['collision_rate']):>8s}{_pct(r['feasible_rate']):>9s}"
            f"{r['plan_us_mean'] / 1e3:>9.3f}{(f'{th[1]:.1f}' if th else '—'):>8s}"
            f"{r['plan_us_p99']:>8.0f}{r['plan_us_var'] / 1e6:>10.1e}")

    lines += ["", f"Generation: feasible (force-closure) grasps per second of wall time, "
                  f"{res['jobs']} worker(s); thesis (GraspIt!): {THESIS_KEPT_PER_S:.1f}/s"]
    lines.append(f"{'object':28s}{'tried':>7s}{'kept':>7s}{'kept %':>8s}{'collide %':>10s}"
                 f"{'gen s':>8s}{'kept/s':>8s}{'× thesis':>9s}")
    for g in res["generation"]:
        lines.append(f"{g['object']:28s}{g['tried']:>7d}{g['kept']:>7d}"
                     f"{g['kept'] / g['tried']:>8.1%}{g['collision'] / g['tried']:>10.1%}"
                     f"{g['generate_s']:>8.1f}{g['kept_per_s']:>8.1f}"
                     f"{g['kept_per_s'] / THESIS_KEPT_PER_S:>9.0f}")
    if res["skipped"]:
        lines += ["", "Skipped (no model):"] + [f"  {s}" for s in res["skipped"]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=GenerateGraspsRequest.n,
                    help="lattice candidates per object (default: pbdlab sim grasps')")
    ap.add_argument("--queries", type=int, default=500, help="starting poses per object")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--components", type=int, default=None,
                    help="Gaussians per model, at most one per 10 grasps (default: chosen)")
    ap.add_argument("--sigma", type=float, default=None,
                    help="membership cut-off in standard deviations (default: chosen)")
    ap.add_argument("--select", choices=("planning", "bic"), default="planning",
                    help="how K and σ are chosen when not given (as pbdlab train grasp)")
    ap.add_argument("--no-hand-trim", action="store_true",
                    help="combined models with Eq. 3.32's palm test alone")
    ap.add_argument("--only", default="",
                    help="comma-separated objects to run (familiar or compound names)")
    ap.add_argument("--json", type=Path, default=None, help="write the results here")
    args = ap.parse_args(argv)
    if args.sigma is not None and not args.sigma > 0:
        ap.error(f"--sigma: the cut-off must be > 0, got {args.sigma}")
    t0 = time.perf_counter()
    res = run(args)
    res["elapsed_s"] = time.perf_counter() - t0
    print(report(res))
    print(f"\n(total {res['elapsed_s']:.0f} s)")
    if args.json:
        args.json.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
