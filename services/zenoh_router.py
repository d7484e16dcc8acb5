"""A zenoh router from a JSON5 config file, for rigs without ``zenohd``.

    python -m services.zenoh_router --config configs/zenoh/router.json5

The router is what a deployment with TLS and an access-control list needs: every pbdlab
process connects to it as a client (``configs/zenoh/ft.json5``, ``recorder.json5``), so
everything they exchange passes its checks. It runs until SIGINT or SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

import zenoh

from services.transport import TransportConfig, TransportError, open_session, zenoh_config

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m services.zenoh_router",
                                description="Run a zenoh router from a config file "
                                            "(configs/zenoh/router.json5) until interrupted.")
    p.add_argument("--config", type=Path, required=True, metavar="FILE",
                   help="zenoh JSON5 config file (its mode must be router)")
    p.add_argument("--listen", action="append", default=[], metavar="E",
                   help="endpoint to listen on instead of the file's (repeatable)")
    args = p.parse_args(argv)
    if not args.config.is_file():
        p.error(f"--config {args.config}: no such file")
    cfg = TransportConfig(listen=tuple(args.listen), config_file=args.config)
    try:
        mode = json.loads(zenoh_config(cfg).get_json("mode"))
    except zenoh.ZError as exc:
        p.error(f"--config {args.config}: {str(exc).split(' at /')[0]}")
    if mode != "router":
        p.error(f"--config {args.config}: mode is {mode!r}; a router's is 'router'")
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        session = open_session(cfg)
    except TransportError as exc:
        print(f"zenoh_router: error: {exc}", file=sys.stderr)
        return 2
    with session:
        print(f"zenoh router {session.info.zid()} up ({args.config})", file=sys.stderr,
              flush=True)
        stop.wait()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
