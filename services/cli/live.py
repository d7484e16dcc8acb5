"""``pbdlab live``: what crosses the bus, live in Rerun."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from services.cli.options import add_rerun, add_transport, rerun_target, transport
from services.cli.output import err

if TYPE_CHECKING:
    from dashboards.live import LiveView, RerunTarget


def register(sub: Any) -> None:
    p = sub.add_parser(
        "live", help="watch the bus live in Rerun",
        description="Subscribes on zenoh and shows every session it sees in Rerun: a rig's "
                    "demonstration in the raw layout, a robot run in the run layout, each "
                    "session its own recording. It never slows anything on the bus: samples "
                    "go through a bounded ring, and what a slow viewer misses is counted and "
                    "shown (/live/dropped). Runs until Ctrl-C or SIGTERM, then closes the "
                    ".rrd of --save.",
        epilog="Default --rerun serve: gRPC on 127.0.0.1:9876 and the web viewer on "
               "127.0.0.1:9090. A viewer that connects late gets what the server buffered, "
               "up to --memory-limit (the oldest goes first; static data stays).")
    p.add_argument("--keys", default="pbd/**", help="key expression to watch (default pbd/**)")
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_rerun(p, "what crosses the bus")
    add_transport(p)
    p.set_defaults(handler=live)


def announce(target: RerunTarget | None, command: str) -> None:
    """Where a command's live view goes, and any warning, before it starts."""
    from services.app.live import target_warnings

    if target is None:
        return
    for warning in target_warnings(target):
        err(f"{command}: warning: {warning}")
    err(f"live view into {target.where()}")


def after_run(views: list[LiveView]) -> None:
    """After a command printed its result: with ``serve``, keep serving its live view until
    Ctrl-C; then close it and say what it showed."""
    from dashboards.live import describe
    from services.app.live import hold

    for view in views:
        try:
            hold(view, err)
        finally:
            for line in describe(view.close()):
                err(line)


def live(args: argparse.Namespace) -> int:
    from dashboards.live import LiveStats, describe
    from services.app.live import LiveRequest
    from services.app.live import live as watch

    target = rerun_target(args, default_viewer="serve")
    assert target is not None
    announce(target, "pbdlab live")
    tty = sys.stderr.isatty()
    last = (-1, -1)

    def show(st: LiveStats) -> None:
        nonlocal last
        now = (st.received, st.dropped + st.dropped_viewer)
        if not args.quiet and (tty or now != last):
            err(("\r" if tty else "") + f"{st.received:9d} samples  {len(st.recordings)} "
                f"recordings  dropped {now[1]}")
        last = now

    final = watch(LiveRequest(target=target, keys=args.keys, transport=transport(args)), show)
    for line in describe(final):
        err(line)
    return 0
