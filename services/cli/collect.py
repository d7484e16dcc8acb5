"""``pbdlab collect bottle|boxes``: a dataset, a rig and a recorder process per trial."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import (
    add_rerun,
    add_seed,
    add_speed,
    positive_int,
    rerun_target,
    setup_names,
)
from services.cli.output import bar, out


def register(sub: Any) -> None:
    p = sub.add_parser("collect", help="collect a dataset: rig and recorder per trial")
    kind = p.add_subparsers(dest="task", required=True, metavar="TASK")
    c = kind.add_parser("bottle", help="bottle-cap demonstrations, one raw file per trial")
    c.add_argument("--out", type=Path, required=True, help="dataset folder")
    c.add_argument("--setups", type=setup_names, default=None,
                   help="comma-separated setups (default the seven of Table 4.1)")
    c.add_argument("--trials", type=positive_int, default=3, help="trials per setup (default 3)")
    add_seed(c)
    add_speed(c)
    add_rerun(c, "every trial")
    c.set_defaults(handler=collect)
    c = kind.add_parser(
        "boxes", help="bimanual box grasps seen by the Kinect (thesis §5.3), a raw file per "
                      "trial",
        description="A person grasps and lifts a box with both hands from the Ψ pose: the "
                    "smallest (20 cm) and biggest (40 cm) box on an 84 cm stand, and a box "
                    "at 70 cm and at 150 cm. The Kinect process publishes the skeleton at "
                    "about 30 Hz over zenoh (its own clock, noise, glitches, drops) and a "
                    "recorder writes <task>_t<trial>.raw.mcap.")
    c.add_argument("--out", type=Path, required=True, help="dataset folder")
    c.add_argument("--setups", type=setup_names, default=None,
                   help="comma-separated box tasks (default box_small,box_big,box_low,"
                        "box_high)")
    c.add_argument("--trials", type=positive_int, default=5, help="trials per task (default 5)")
    add_seed(c)
    add_speed(c)
    add_rerun(c, "every trial")
    c.set_defaults(handler=collect)


def collect(args: argparse.Namespace) -> int:
    from learning.errors import ParameterError
    from services.app.collect import CollectConfig, collect_dataset
    from services.sim.boxes.demonstration import BOX_SETUPS, is_box_setup

    setups = args.setups
    if setups is None:
        setups = BOX_SETUPS if args.task == "boxes" else None
    elif any(is_box_setup(s) != (args.task == "boxes") for s in setups):
        raise ParameterError(f"setups {','.join(setups)}: collect {args.task} takes "
                             f"{'box tasks' if args.task == 'boxes' else 'bottle setups'} only")
    from services.cli.live import after_run, announce

    rerun = rerun_target(args)
    announce(rerun, "pbdlab collect")
    views: list[Any] = []
    cfg = CollectConfig(out=args.out, trials=args.trials, speed=args.speed, seed=args.seed,
                        rerun=rerun, **({"setups": setups} if setups else {}))
    with bar("collect", "trial") as progress:
        result = collect_dataset(cfg, progress, on_live=views.append)
    for line in result.lines():
        out(line)
    after_run(views)
    return 0 if result.ok else 1
