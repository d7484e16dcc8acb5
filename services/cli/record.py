"""``pbdlab record``: the bus into a raw MCAP file."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from services.cli.options import add_rerun, add_transport, number, rerun_target, transport
from services.cli.output import err


def register(sub: Any) -> None:
    p = sub.add_parser("record", help="record zenoh streams into a raw MCAP file",
                       epilog="With neither --connect nor --listen the recorder listens on "
                              "tcp/127.0.0.1:7447, where the other processes connect by "
                              "default.")
    p.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--duration", type=number(0, lo_open=True), metavar="S",
                      help="stop after S seconds")
    stop.add_argument("--until-stop", action="store_true",
                      help="stop when a session STOP has been received and drained")
    p.add_argument("--keys", default="pbd/**", help="key expression to record (default pbd/**)")
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_transport(p)
    add_rerun(p, "what is recorded")
    p.set_defaults(handler=record)


def record(args: argparse.Namespace) -> int:
    from services.app.recording import RecordRequest, status_line, summary_lines
    from services.app.recording import record as run

    if args.duration is None and not args.until_stop:
        err("recording until interrupted (Ctrl-C); --duration S or --until-stop to end itself")
    if args.out.is_dir():
        err(f"pbdlab record: error: {args.out} is a folder; give the MCAP file to write")
        return 2
    from services.cli.live import after_run, announce

    rerun = rerun_target(args)
    views: list[Any] = []
    tty = sys.stderr.isatty()
    err(f"recording {args.keys} into {args.out}")
    announce(rerun, "pbdlab record")

    def show(st: Any) -> None:
        if not args.quiet:
            err(("\r" if tty else "") + status_line(st))

    final = run(RecordRequest(out=args.out, keys=args.keys, duration_s=args.duration,
                              until_stop=args.until_stop, transport=transport(args),
                              rerun=rerun), show, on_live=views.append)
    for line in summary_lines(args.out, final):
        err(line)
    after_run(views)
    return 0
