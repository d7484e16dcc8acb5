"""``pbdlab recover``: restore a recording whose recorder was killed."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.output import err


def register(sub: Any) -> None:
    p = sub.add_parser("recover", help="restore a recording whose recorder was killed")
    p.add_argument("file", type=Path, help="damaged MCAP file")
    p.add_argument("--out", type=Path, required=True, help="restored MCAP file to write")
    p.set_defaults(handler=recover)


def recover(args: argparse.Namespace) -> int:
    from services.app.recording import recover as restore

    report = restore(args.file, args.out)
    state = f"cut short ({report.reason})" if report.truncated else "complete"
    err(f"recovered {report.messages} messages on {report.channels} channels and "
        f"{report.metadata} metadata records from {args.file} ({state}) into {args.out}")
    for s in report.streams:
        err(f"  {s.key:32s} {s.messages:8d} msgs  gaps {s.gaps}")
    return 0
