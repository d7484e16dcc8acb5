"""The ``pbdlab`` command line: argparse only. Each command group is one module that
declares its options and turns the application layer's results (:mod:`services.app`) into
text. Every :class:`~learning.errors.PbdlabError` (and an OS error on a file the user named)
becomes one line on stderr and exit 2; so does a bad argument."""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence
from typing import NoReturn

from learning.errors import PbdlabError

__all__ = ["build_parser", "main"]

GROUPS = ("demo", "sensors", "record", "recover", "collect", "align", "train", "run", "sim",
          "plan", "bench", "boxes", "view", "serve", "replay", "regress", "live")


class Parser(argparse.ArgumentParser):
    """An argument error is one line: which command, which argument, what was wrong."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    import importlib

    parser = Parser(prog="pbdlab",
                    description="Experiment service for programming robots by demonstration.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=Parser)
    for name in GROUPS:
        importlib.import_module(f"services.cli.{name}").register(sub)
    return parser


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        return int(args.handler(args) or 0)
    except PbdlabError as exc:
        print(f"pbdlab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file or folder the user named
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"pbdlab {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pbdlab {args.command}: interrupted", file=sys.stderr)
        return 130
