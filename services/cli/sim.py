"""``pbdlab sim grasps``: data that no demonstration gives."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import add_jobs, add_seed, number
from services.cli.output import bar, out


def register(sub: Any) -> None:
    p = sub.add_parser("sim", help="simulate data that no demonstration gives")
    kind = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    g = kind.add_parser(
        "grasps", help="generate force-closure grasps of an object in pybullet (§3.2.1)",
        description="Hand poses on a lattice around the object, palm towards its centre, "
                    "finger directions fixed by the lattice, a random spread and small "
                    "perturbations; the open hand's fingers are splayed and close until "
                    "contact; "
                    "a grasp is kept when it is not in collision and force-closure "
                    "(Ferrari–Canny ε > 0, friction cones linearised).")
    what = g.add_mutually_exclusive_group(required=True)
    what.add_argument("--object", help="cylinder, cuboid, sphere, duck, teddy, mug, or a "
                                       "primitive of Table 3.3 (sphere1, cylinder1, box1..box5)")
    what.add_argument("--superquadric", metavar="A1,A2,A3,E1,E2",
                      help="a superquadric of Eq. 3.24: semi-axes in m and exponents")
    what.add_argument("--compound", metavar="FILE|NAME",
                      help="a compound object: a JSON file of placed primitives, or one of "
                           "novel_object, spray_flask, bedside_table")
    g.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    g.add_argument("--n", type=number(1, 10_000_000, integer=True), default=6000,
                   help="candidate hand poses (default 6000)")
    add_seed(g)
    add_jobs(g)
    g.set_defaults(handler=grasps)


def _numbers(text: str) -> tuple[float, ...]:
    from learning.errors import ParameterError

    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ParameterError(f"superquadric {text!r}: expected five numbers a1,a2,a3,e1,e2") \
            from None


def grasps(args: argparse.Namespace) -> int:
    from services.app.grasp import GenerateGraspsRequest, generate_grasps, object_spec

    spec = object_spec(name=args.object, compound=args.compound,
                       superquadric=None if args.superquadric is None
                       else _numbers(args.superquadric))
    with bar("grasps", "pose") as progress:
        res = generate_grasps(GenerateGraspsRequest(spec, args.out, n=int(args.n),
                                                    seed=args.seed, jobs=args.jobs), progress)
    out(f"{res.name}: {res.kept} force-closure grasps of {res.tried} poses tried "
        f"({res.in_collision} in collision) in {res.elapsed_s:.1f} s: {res.kept_per_s:.1f} "
        f"feasible grasps/s (the thesis: 1 per 5 s); dataset: {args.out}")
    return 0 if res.kept else 1
