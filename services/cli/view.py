"""``pbdlab view``: a recording in Rerun, or converted to an .rrd file."""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from services.cli.options import number
from services.cli.output import err


def register(sub: Any) -> None:
    p = sub.add_parser("view", help="show a recording in Rerun, or convert it to .rrd")
    p.add_argument("file", type=Path, help="MCAP recording")
    p.add_argument("--out", type=Path, help="write this .rrd instead of opening a viewer")
    p.add_argument("--web-port", type=number(1, 65535, integer=True), default=None,
                   help="web viewer port when there is no display (default 9090)")
    p.add_argument("--grpc-port", type=number(1, 65535, integer=True), default=None,
                   help="Rerun gRPC port (default 9876)")
    p.set_defaults(handler=view)


def view(args: argparse.Namespace) -> int:
    from dashboards import view as dashboard

    if args.out is not None:
        summary = dashboard.mcap_to_rrd(args.file, args.out)
        shown = ", ".join(f"{t} {n}" for t, n in summary.messages.items())
        skipped = (f"; skipped {', '.join(f'{t} {n}' for t, n in summary.skipped.items())}"
                   if summary.skipped else "")
        err(f"wrote {args.out}: {summary.kind} layout, rig {summary.rig}, messages {shown}"
            f"{skipped}{'; the file was cut short' if summary.truncated else ''}")
        return 0
    with dashboard.serve(args.file, web_port=args.web_port, grpc_port=args.grpc_port) as live:
        err(f"viewer: {live.url}  (Ctrl-C to stop)")
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    return 0
