"""``pbdlab run bottle|boxes``: a learnt controller on a simulated robot."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import (
    add_api,
    add_json,
    add_rerun,
    add_seed,
    add_transport,
    api_client,
    number,
    positive_int,
    rerun_target,
    transport,
)
from services.cli.output import err, out, out_json


def register(sub: Any) -> None:
    from services.sim.bottle.demonstration import BOTTLES

    p = sub.add_parser("run", help="run a learnt controller on a simulated robot")
    kind = p.add_subparsers(dest="task", required=True, metavar="TASK")
    r = kind.add_parser(
        "bottle", help="open a bottle with a MOSAIC model (Algorithm 2)",
        description="A KUKA arm with a three-finger hand opens a bottle in a pybullet world: "
                    "reach, turn (MOSAIC at 100 Hz: responsibilities from the forward models, "
                    "the command from the inverse models, plus the compensational torque), "
                    "release; four cycles, then more until the cap lifts. The run is "
                    "published on zenoh; --out records it.")
    r.add_argument("--model", type=Path, required=True,
                   help="model folder (pbdlab train bottle), or its name on the service with "
                        "--api")
    r.add_argument("--bottle", choices=sorted(BOTTLES), required=True,
                   help="bottle to open (b1, b4 trained on; b5, b6 novel)")
    r.add_argument("--tight", action="store_true",
                   help="b4 screwed tight (default: b4 starts loosely screwed, as the thesis "
                        "tested it)")
    r.add_argument("--single-gmm", action="store_true",
                   help="use the model's one-GMM baseline instead of the modules")
    r.add_argument("--max-cycles", type=positive_int, default=10,
                   help="give up after this many cycles (default 10)")
    r.add_argument("--out", type=Path, default=None, help="record the run into this MCAP file")
    r.add_argument("--rrd", type=Path, default=None, help="write a Rerun file of the run")
    add_json(r)
    r.add_argument("--rig", default="robot1", help="rig name in the key expressions")
    add_seed(r, "sensor-noise")
    add_transport(r)
    add_api(r, "every turning tick is one request to its control session, the robot runs "
               "here")
    add_rerun(r, "the run (robot state, F/T, responsibilities on the bus)")
    r.set_defaults(handler=bottle)

    r = kind.add_parser(
        "boxes", help="lift a box of a given size or height with a generated motion (§5.3)",
        description="Infers the mixing coefficients for the wanted box from an effects table "
                    "(pbdlab boxes effects; measured now and kept in the model folder if "
                    "none is given), generates the motion and executes it on the two-arm "
                    "robot in pybullet. Success: the box lifted at least 5 cm and held 1 s "
                    "without slipping.")
    r.add_argument("--model", required=True,
                   help="model folder (pbdlab train boxes), or its name on the service with "
                        "--api")
    want = r.add_mutually_exclusive_group(required=True)
    want.add_argument("--size", type=number(0, 5, lo_open=True),
                      help="box length between the hands, m")
    want.add_argument("--height", type=number(0, 5, lo_open=True),
                      help="box centre height above the ground, m")
    r.add_argument("--effects", type=Path, default=None,
                   help="effects CSV of the pair (default: MODEL/effects/size.csv or "
                        "height.csv, measured if missing; with --api the one kept in the "
                        "model folder on the service, or this file sent to it)")
    r.add_argument("--extrapolate", action="store_true",
                   help="allow a box outside the measured range (feasibility not guaranteed)")
    r.add_argument("--rrd", type=Path, default=None, help="write a Rerun file of the run")
    add_seed(r, "sampling")
    add_json(r)
    add_api(r, "the mixture and the motion come from the service, the robot runs here")
    add_rerun(r, "the box run when it is done (it publishes nothing on the bus)")
    r.set_defaults(handler=boxes)


def bottle(args: argparse.Namespace) -> int:
    from services.app.bottle import RunRequest, run_bottle
    from services.cli.live import after_run, announce

    req = RunRequest(model=args.model, bottle=args.bottle, tight=args.tight,
                     single=args.single_gmm, max_cycles=args.max_cycles, out=args.out,
                     rrd=args.rrd, rig=args.rig, seed=args.seed, transport=transport(args))

    def show(c: Any) -> None:
        if not args.json:
            err(f"  cycle {c.index}: {c.ended}, turned {c.turned_rad:.2f} rad (cap "
                f"{c.cap_turned_rad:.2f}), peak torque {c.peak_torque_nm:.2f} N·m, peak grip "
                f"{c.peak_grip_n:.1f} N, dominant {c.dominant}")

    from services.app.store import DEFAULT_STORE

    rerun = rerun_target(args)
    views: list[Any] = []
    announce(rerun, "pbdlab run bottle")
    if not args.json:
        kind = "one GMM over all data" if args.single_gmm else "MOSAIC modules"
        state = " (loosely screwed)" if req.loose else ""
        where = f" on {args.api}" if args.api else ""
        err(f"opening {args.bottle}{state} with {kind} from {args.model}{where}")
    if args.api is not None:
        with api_client(args) as api, api.stepper(str(args.model),
                                                  single=args.single_gmm) as remote:
            result = run_bottle(req, on_cycle=show, controller=(remote, remote.config),
                                rerun=rerun, on_live=views.append)
    else:
        DEFAULT_STORE.load(args.model, "bottle")  # a bad folder is refused before it starts
        result = run_bottle(req, on_cycle=show, rerun=rerun, on_live=views.append)
    if args.json:
        out_json(result.to_json())
    else:
        verdict = "cap came off" if result.opened else "cap still on"
        if result.outside:
            verdict += " — stopped: the readings are outside what the model learnt"
        out(f"{args.bottle}: {verdict} after {len(result.cycles)} cycles; peak torque "
            f"{result.peak_torque:.2f} N·m; dominant modules by cycle: "
            f"{', '.join(result.dominant_modules)}")
        for path, what in ((args.out, "recording"), (args.rrd, "Rerun file")):
            if path is not None:
                out(f"{what}: {path}")
    after_run(views)
    return 0 if result.opened else 1


def boxes(args: argparse.Namespace) -> int:
    from services.app.boxes import LiftBoxRequest, lift
    from services.cli.live import after_run, announce
    from services.cli.output import lines_progress

    kind = "size" if args.size is not None else "height"
    value_m = float(args.size if args.size is not None else args.height)
    rerun = rerun_target(args)
    views: list[Any] = []
    if args.api is not None:
        if rerun is not None:
            from learning.errors import ParameterError

            raise ParameterError("--rerun and --save need the model folder here (the view "
                                 "shows its primitives); they cannot be used with --api")
        res = _boxes_remote(args, kind, value_m)
    else:
        announce(rerun, "pbdlab run boxes")
        res = lift(LiftBoxRequest(model=Path(args.model), kind=kind, value_m=value_m,
                                  effects=args.effects, allow_extrapolation=args.extrapolate,
                                  seed=args.seed, rrd=args.rrd, rerun=rerun),
                   progress=lines_progress(), on_live=views.append)
    if args.json:
        out_json(res)
    else:
        mix_text = ", ".join(f"{k}={v:.2f}" for k, v in res["coefficients"].items())
        verdict = "lifted and held" if res["success"] else f"failed ({res['failure']})"
        out(f"box {kind} {100 * value_m:.1f} cm: {mix_text} → {verdict}; box rose "
            f"{100 * res['lifted_m']:.1f} cm, slip {1000 * res['slip_m']:.1f} mm"
            + (f"; Rerun file: {args.rrd}" if args.rrd else ""))
    after_run(views)
    return 0 if res["success"] else 1


def _boxes_remote(args: argparse.Namespace, kind: str, value_m: float) -> dict[str, Any]:
    """``run boxes --api``: the mixture (from the effects table) and the motion come from
    the service; the motion is executed here, as the in-process run executes its own."""
    import numpy as np

    from learning.errors import ParameterError
    from services.api.client import ApiError
    from services.app.boxes import EFFECT_FILES, HEIGHT_PRIMITIVES, SIZE_PRIMITIVES, lift_motion

    if args.rrd is not None:
        raise ParameterError("--rrd needs the model folder here (the view shows its "
                             "primitives); it cannot be written with --api")
    effects_csv = args.effects.read_text() if args.effects is not None else None
    name = str(args.model)
    with api_client(args) as api:
        try:
            co = api.coefficient(name, 100.0 * value_m, effects_csv=effects_csv,
                                 kind=None if effects_csv is not None else kind,
                                 extrapolate=args.extrapolate)
        except ApiError as exc:
            if exc.status != 404 or effects_csv is not None or "effects table" not in str(exc):
                raise
            pair = SIZE_PRIMITIVES if kind == "size" else HEIGHT_PRIMITIVES
            raise ParameterError(
                f"model {name!r} on {args.api} keeps no {kind} effects table: run pbdlab "
                f"boxes effects --model MODEL --pair {','.join(pair)} --out FILE on the "
                f"service's machine (it keeps the table in MODEL/effects/"
                f"{EFFECT_FILES[kind]}), or give --effects FILE") from None
        gen = api.generate(name, co["coefficients"], extrapolate=args.extrapolate,
                           seed=args.seed)
    if not args.json:
        err(f"mixture {', '.join(f'{k}={v:.2f}' for k, v in co['coefficients'].items())} and "
            f"its motion ({gen['frames']} frames) from {args.api}; executing it here")
    return lift_motion(np.asarray(gen["t_s"], dtype=float),
                       np.asarray(gen["motion"], dtype=float), float(gen["rate_hz"]), kind,
                       value_m, coefficients=co["coefficients"], regression=co["regression"],
                       extrapolated=bool(gen["extrapolated"]))
