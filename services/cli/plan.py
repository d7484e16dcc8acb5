"""``pbdlab plan grasp``: a grasp from a starting hand pose, in closed form."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import pose
from services.cli.output import out_json


def register(sub: Any) -> None:
    p = sub.add_parser("plan", help="plan with a learnt model")
    kind = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    g = kind.add_parser(
        "grasp", help="plan a grasp from a starting hand pose in closed form (§3.2.3, §3.4.2)",
        description="Keeps the pose if it lies within the model's cut-off (1 σ by default) of "
                    "a Gaussian, else projects it onto the nearest component's boundary; the "
                    "fingers by GMR. With --object and --primitives, the primitives' models "
                    "are combined and trimmed by the object's sigmoids (Eq. 3.29, 3.32). "
                    "Prints JSON.")
    src = g.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", type=Path, help="grasp model folder (pbdlab train grasp)")
    src.add_argument("--object", type=Path, help="compound object JSON (needs --primitives)")
    g.add_argument("--primitives", type=Path, default=None,
                   help="folder of primitive model folders, one per primitive name")
    g.add_argument("--pose", type=pose, required=True, metavar="X,Y,Z,QW,QX,QY,QZ",
                   help="starting hand pose in the object frame: position m, quaternion")
    g.set_defaults(handler=grasp)


def grasp(args: argparse.Namespace) -> int:
    from services.app.grasp import PlanGraspRequest, plan_grasp
    position, quat = args.pose
    plan = plan_grasp(PlanGraspRequest(position, quat, model=args.model,
                                       object_path=args.object, primitives=args.primitives))
    out_json(plan.to_json())
    return 0
