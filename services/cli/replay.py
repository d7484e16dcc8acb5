"""``pbdlab replay``: a recording back onto the bus."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from services.cli.options import add_transport, number, positive_int, speed, transport
from services.cli.output import err

EPILOG = """\
A pbdlab raw recording plays as its devices published it: the same keys, payloads, zenoh
encodings and (sequence, device stamp) attachments, the session events, and the @info
queryables the recorder asks for channel metadata, so `pbdlab record --until-stop` of a
replay ends by itself with the same channels. Before the recorded STOP goes out, every
recorder that was listening must have filed everything published so far.

--keys/--exclude take zenoh key expressions ('pbd/*/ft/**', '**/session'; the semantics of
`pbdlab record --keys`), matched against each channel's key as recorded (before --rig and
--remap). Quarantined payloads (channels 'quarantine/KEY') play on KEY, where they arrived;
--exclude 'quarantine/**' leaves them out. --remap OLD=NEW rewrites a key prefix of whole
chunks (pbd/bench1=pbd/lab2 moves pbd/bench1/ft/wrench, not pbd/bench10/...); the first
match wins, after --rig. --start/--end cut a window (s from the file's first message); the
session's START and STOP are kept at its edges. A session event's per-key counts are
rewritten only where the selection changed them (keys renamed, messages left out).

Any other MCAP file plays the channels whose message encoding is one of MCAP's well-known
ones (protobuf, json, cdr, ros1, cbor, msgpack, flatbuffer) as bytes on a key derived from
the topic ('/a/b' -> 'a/b'); the others are named in one line and the rest still plays.
There is no --paused: the replay starts once every key has a subscriber or after
--wait-subscribers S, whichever comes first."""


def remap_rule(text: str) -> tuple[str, str]:
    """``OLD=NEW``: two non-empty key prefixes."""
    old, sep, new = text.partition("=")
    if not sep or not old or not new:
        raise argparse.ArgumentTypeError(f"expected OLD=NEW (two key prefixes), got {text!r}")
    return old, new


def register(sub: Any) -> None:
    p = sub.add_parser("replay", help="publish a recording back onto zenoh",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", type=Path, help="MCAP file (a pbdlab raw recording, or any MCAP)")
    p.add_argument("--speed", type=speed, default=1.0,
                   help="recorded seconds per wall second; 'max' or 0 = as fast as the link "
                        "takes (default 1, the recorded timing)")
    p.add_argument("--start", type=number(0), metavar="S", help="from S s after the first message")
    p.add_argument("--end", type=number(0), metavar="S", help="up to S s after the first message")
    p.add_argument("--keys", nargs="+", action="extend", default=[], metavar="EXPR",
                   help="replay only keys that these zenoh key expressions include")
    p.add_argument("--exclude", nargs="+", action="extend", default=[], metavar="EXPR",
                   help="leave out keys that these zenoh key expressions include")
    p.add_argument("--remap", nargs="+", action="extend", default=[], type=remap_rule,
                   metavar="OLD=NEW", help="publish keys starting with OLD under NEW instead")
    p.add_argument("--rig", metavar="NAME", help="publish pbd/<rig>/... as pbd/NAME/...")
    p.add_argument("--loop", type=positive_int, default=1, metavar="N",
                   help="play the recording N times (default 1)")
    p.add_argument("--wait-subscribers", type=number(0), required=True, metavar="S",
                   help="wait up to S s for a subscriber on every key before publishing "
                        "(0: publish at once); required")
    p.add_argument("--delivery-timeout", type=number(0, lo_open=True), default=60.0,
                   metavar="S", help="how long a recorder may take to file what was "
                                     "published before STOP (default 60)")
    p.add_argument("--quiet", action="store_true", help="no status line")
    add_transport(p)
    p.set_defaults(handler=replay)


def replay(args: argparse.Namespace) -> int:
    from services.app.replay import ReplayRequest, summary_lines
    from services.app.replay import replay as run

    tty = sys.stderr.isatty()

    def show(text: str, done: int | None = None, total: int | None = None) -> None:
        if done is None:
            err(text)
        elif not args.quiet:
            err(("\r" if tty else "") + text)

    req = ReplayRequest(file=args.file, speed=args.speed, start_s=args.start, end_s=args.end,
                        keys=tuple(args.keys), exclude=tuple(args.exclude),
                        remap=tuple(args.remap), rig=args.rig, loop=int(args.loop),
                        wait_subscribers_s=args.wait_subscribers,
                        delivery_timeout_s=args.delivery_timeout, transport=transport(args))
    res = run(req, show)
    for line in summary_lines(res):
        err(line)
    if res.interrupted:
        err("pbdlab replay: interrupted")
        return 130
    return 0
