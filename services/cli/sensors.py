"""``pbdlab sensors rig|ft|mocap|tactile|kinect``: the simulated rig and its devices."""

from __future__ import annotations

import argparse
from typing import Any

from services.cli.options import (
    add_rerun,
    add_seed,
    add_speed,
    add_transport,
    number,
    one_setup,
    positive_int,
    rerun_target,
    transport,
)
from services.cli.output import err, out_json

DEVICES = ("ft", "mocap", "tactile", "kinect")


def _devices(text: str) -> tuple[str, ...]:
    names = tuple(d.strip() for d in text.split(",") if d.strip() and d.strip() != "none")
    for d in names:
        if d not in DEVICES:
            raise argparse.ArgumentTypeError(f"unknown device {d!r}; expected some of "
                                             f"{', '.join(DEVICES)} or none")
    return names


def register(sub: Any) -> None:
    p = sub.add_parser("sensors", help="run simulated sensor processes")
    dev = p.add_subparsers(dest="device", required=True, metavar="DEVICE")
    r = dev.add_parser("rig", help="announce one demonstration and run its devices")
    r.add_argument("--setup", type=one_setup, required=True,
                   help="bottle/cap setup: b1c3 b2c3 b3c1 b3c2 b3c3 b3c4 b4c3 (Table 4.1), "
                        "or the novel b5c5 b6c3; or a box task (Kinect only): box_small "
                        "box_big box_low box_high")
    r.add_argument("--trial", type=positive_int, default=1, help="trial number (default 1)")
    add_seed(r)
    add_speed(r)
    r.add_argument("--rig", default="bench1", help="rig name in the key expressions")
    r.add_argument("--devices", type=_devices, default=None,
                   help="devices to run in this process (default: every device that watches "
                        "the setup, ft,mocap,tactile,kinect or kinect, and is not --external; "
                        "'none' for none)")
    r.add_argument("--external", type=_devices, default=(),
                   help="devices running in other processes to wait for, e.g. ft,mocap")
    r.add_argument("--wait-subscribers", type=number(0), default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber (a recorder) before starting")
    add_transport(r)
    add_rerun(r, "the demonstration")
    r.set_defaults(handler=rig)
    for name in DEVICES:
        d = dev.add_parser(name, help=f"run the {name} device: plays every session START "
                                      "announced on its rig")
        d.add_argument("--rig", default="bench1", help="rig name in the key expressions")
        d.add_argument("--sessions", type=positive_int, default=None,
                       help="exit after this many sessions (default: run until interrupted)")
        d.add_argument("--wait-subscribers", type=number(0), default=0.0, metavar="S",
                       help="wait up to S seconds for a subscriber before publishing")
        add_transport(d)
        d.set_defaults(handler=device)


def rig(args: argparse.Namespace) -> int:
    from services.sensors.rig import RigConfig, run_rig
    from services.sim.setups import setup_devices
    from services.transport import open_session

    # by default every device that watches the setup and does not run elsewhere
    here = (tuple(d for d in setup_devices(args.setup) if d not in args.external)
            if args.devices is None else args.devices)
    cfg = RigConfig(setup=args.setup, trial=args.trial, seed=args.seed, speed=args.speed,
                    rig=args.rig, devices=here, external=args.external,
                    wait_subscribers_s=args.wait_subscribers)
    from services.app.live import await_subscriber, watching
    from services.cli.live import after_run, announce

    rerun = rerun_target(args)
    announce(rerun, "pbdlab sensors rig")
    views: list[Any] = []
    with open_session(transport(args)) as session:
        if rerun is not None and args.wait_subscribers > 0:
            # The view's own subscriber must not count as the one the rig waits for.
            await_subscriber(session, f"pbd/{args.rig}/session", args.wait_subscribers)
        with watching(session, rerun, f"pbd/{args.rig}/**", views.append):
            result = run_rig(session, cfg, status=err)
    out_json({"session_id": result.plan.session_id, "published": result.published,
              "wall_s": round(result.wall_s, 3)})
    after_run(views)
    return 0


def device(args: argparse.Namespace) -> int:
    from services.sensors.rig import DeviceNode
    from services.transport import open_session

    with open_session(transport(args)) as session:
        DeviceNode(session, args.device, rig=args.rig,
                   wait_subscribers_s=args.wait_subscribers).run(args.sessions, status=err)
    return 0
