"""``pbdlab plan grasp``: a grasp from a starting hand pose, in closed form."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import add_api, api_client, pose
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
    src.add_argument("--model", type=Path,
                     help="grasp model folder (pbdlab train grasp), or its name with --api")
    src.add_argument("--object", type=Path, help="compound object JSON (needs --primitives)")
    g.add_argument("--primitives", type=Path, default=None,
                   help="folder of primitive model folders, one per primitive name (with "
                        "--api: the service's models named as the primitives)")
    g.add_argument("--pose", type=pose, required=True, metavar="X,Y,Z,QW,QX,QY,QZ",
                   help="starting hand pose in the object frame: position m, quaternion")
    add_api(g, "the plan is computed there")
    g.set_defaults(handler=grasp)


def grasp(args: argparse.Namespace) -> int:
    from services.app.grasp import PlanGraspRequest, plan_grasp
    position, quat = args.pose
    if args.api is not None:
        out_json(_remote(args, (*position, *quat)))
        return 0
    plan = plan_grasp(PlanGraspRequest(position, quat, model=args.model,
                                       object_path=args.object, primitives=args.primitives))
    out_json(plan.to_json())
    return 0


def _remote(args: argparse.Namespace, pose: tuple[float, ...]) -> dict[str, Any]:
    """The plan from the service, in the same fields as a plan made here."""
    import json
    import time

    from learning.errors import ParameterError
    from services.api.client import Pose

    with api_client(args) as api:
        t0 = time.perf_counter()
        if args.model is not None:
            plan = api.plan(str(args.model), [Pose(*pose)])[0]
            source: dict[str, Any] = {"model": str(args.model)}
        else:
            try:
                obj = json.loads(Path(args.object).read_text())
            except (OSError, ValueError) as exc:
                raise ParameterError(f"{args.object}: {exc}") from None
            names = {p.get("name") for p in obj.get("primitives", []) if isinstance(p, dict)}
            models = {str(n): str(n) for n in names if isinstance(n, str)}
            plan = api.plan_compound(obj, models, [Pose(*pose)])[0]
            source = {"object": str(args.object),
                      "primitives": len(obj.get("primitives", [])),
                      "primitive": plan["primitive"], "feasible": plan["feasible"]}
        elapsed_us = (time.perf_counter() - t0) * 1e6
    p = plan["pose"]
    return {"position_m": [p["x"], p["y"], p["z"]],
            "quaternion_wxyz": [p["qw"], p["qx"], p["qy"], p["qz"]],
            "finger_joints_rad": list(plan["fingers"].values()),
            "finger_joint_names": list(plan["fingers"]), "membership": plan["membership"],
            "projected": plan["projected"], "component": plan["component"],
            "mahalanobis": plan["mahalanobis"], "request_us": elapsed_us, "api": args.api,
            **source}
