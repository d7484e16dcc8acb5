"""``pbdlab bench grasp``: the row of Table 3.1 for a grasp model."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import (
    add_jobs,
    add_json,
    add_rerun,
    add_seed,
    number,
    positive_int,
    rerun_target,
)
from services.cli.output import out, out_json


def register(sub: Any) -> None:
    p = sub.add_parser("bench", help="measure a learnt model on its task")
    kind = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    b = kind.add_parser(
        "grasp", help="plan grasps from random starting poses and execute them (Table 3.1)",
        description="Draws starting hand poses 3–50 cm from the object's surface with random "
                    "orientation (§3.3), plans each in closed form, executes each in pybullet "
                    "(fingers close until contact), and prints the row of Table 3.1: training "
                    "size, components, force-closure found, training and result quality, "
                    "planning time; plus the lift test (10 cm, held 1 s). With --object and "
                    "--primitives, the same for a compound object planned with its "
                    "primitives' models combined, no retraining (a row of Table 3.2).")
    what = b.add_mutually_exclusive_group(required=True)
    what.add_argument("--model", type=Path, help="grasp model folder (a row of Table 3.1)")
    what.add_argument("--object", type=Path, metavar="COMPOUND.json",
                      help="a compound object (needs --primitives): its primitives' models "
                           "combined, no retraining (a row of Table 3.2)")
    b.add_argument("--primitives", type=Path, metavar="DIR",
                   help="with --object: DIR/<primitive name>/ model folders (pbdlab train "
                        "grasp)")
    b.add_argument("--queries", type=positive_int, default=3000,
                   help="starting poses (default 3000)")
    add_seed(b, "starting-pose")
    add_jobs(b, "worker processes executing the grasps")
    b.add_argument("--no-lift", action="store_true", help="skip the lift test")
    b.add_argument("--sigma", type=number(0, 10, lo_open=True), default=None,
                   help="plan with this cut-off in standard deviations instead of the model's")
    b.add_argument("--approach-cm", type=number(0, 20), default=0.0,
                   help="guarded approach: back a planned hand that penetrates the object off "
                        "along its approach axis, at most this far, before closing (default "
                        "0: a grasp in collision fails, as in the thesis)")
    add_json(b, "the row")
    add_rerun(b, "the starting poses and plans when the bench is done (it publishes nothing "
                 "on the bus)")
    b.set_defaults(handler=grasp)


def grasp(args: argparse.Namespace) -> int:
    from learning.errors import PbdlabError
    from services.app.grasp import BenchGraspRequest, bench_grasps
    from services.cli.live import after_run, announce

    rerun = rerun_target(args)
    views: list[Any] = []
    announce(rerun, "pbdlab bench grasp")
    if (args.object is None) != (args.primitives is None):
        raise PbdlabError("--object and --primitives go together (a compound object and its "
                          "primitives' model folders)")
    row = bench_grasps(BenchGraspRequest(args.model, queries=args.queries, seed=args.seed,
                                         jobs=args.jobs, lift=not args.no_lift,
                                         sigma=args.sigma, approach_cm=args.approach_cm,
                                         rerun=rerun, object_path=args.object,
                                         primitives=args.primitives), on_live=views.append)
    if args.json:
        out_json(row)
    else:
        out("\n".join(row_lines(row)))
    after_run(views)
    return 0


def _num(x: float | None) -> str:
    return "—" if x is None else f"{x:.4f}"


def row_lines(row: dict[str, Any]) -> list[str]:
    """A bench row in the layout of thesis Table 3.1 (one line per row of the table)."""
    def pct(x: float | None) -> str:
        return "—" if x is None else f"{100 * x:.1f} %"

    return [f"object: {row['object']} ({row['queries']} starting poses, "
            f"{pct(row['projected_rate'])} projected)",
            f"  Number of training data          {row['training_size'] or '—'}",
            f"  Average grasp quality (train)    "
            f"{_num(row['training_epsilon_mean'])}",
            f"  Number of Gaussians              {row['components']} "
            f"(cut-off {row.get('sigma', 1.0):g} σ)",
            f"  Force-closure grasp found        {pct(row['force_closure_rate'])}"
            + (f" ({pct(row['force_closure_rate_as_planned'])} without the guarded "
               f"approach of {100 * row['approach_m']:g} cm)" if row.get("approach_m") else ""),
            f"  Lifted 10 cm and held 1 s        {pct(row['lift_rate'])}",
            f"  Average grasp quality (result)   {row['result_epsilon_mean']:.4f}",
            f"  Mean of computation time         {row['plan_us_mean'] / 1e3:.4f} ms "
            f"(median {row['plan_us_median']:.1f} µs, p99 {row['plan_us_p99']:.1f} µs)",
            f"  Variance                         {row['plan_us_var'] / 1e6:.6f} ms²"]
