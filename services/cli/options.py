"""Options that several commands share, declared once, and the value types they parse."""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

from services.transport import TransportConfig

if TYPE_CHECKING:
    from dashboards.live import RerunTarget
    from services.api.client import Client

DEFAULT_JOBS = min(2, os.cpu_count() or 1)


def number(lo: float | None = None, hi: float | None = None, *, integer: bool = False,
           lo_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number (an int with ``integer``) within [lo, hi]."""
    def parse(text: str) -> float:
        try:
            value: float = int(text) if integer else float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if integer else 'a number'}, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
        low_bad = lo is not None and (value <= lo if lo_open else value < lo)
        if low_bad or (hi is not None and value > hi):
            left = "(" if lo_open else "["
            raise argparse.ArgumentTypeError(
                f"{text} is outside {left}{'-inf' if lo is None else f'{lo:g}'}, "
                f"{'inf' if hi is None else f'{hi:g}'}]")
        return value
    parse.__name__ = "integer" if integer else "number"
    return parse


positive_int = number(1, integer=True)


def speed(text: str) -> float:
    """World seconds per wall second; ``max`` (or 0) as fast as the link takes."""
    return 0.0 if text == "max" else number(0)(text)


def add_seed(p: argparse.ArgumentParser, what: str = "simulator") -> None:
    p.add_argument("--seed", type=number(0, integer=True), default=0,
                   help=f"{what} seed (default 0)")


def add_json(p: argparse.ArgumentParser, what: str = "the result") -> None:
    p.add_argument("--json", action="store_true", help=f"print {what} as one JSON object")


def add_jobs(p: argparse.ArgumentParser, what: str = "worker processes") -> None:
    p.add_argument("--jobs", type=positive_int, default=DEFAULT_JOBS,
                   help=f"{what} (default: up to 2)")


def add_speed(p: argparse.ArgumentParser, default: float = 1.0) -> None:
    p.add_argument("--speed", type=speed, default=default,
                   help="world seconds per wall second; 'max' or 0 = as fast as possible "
                        f"(default {'max' if default == 0 else f'{default:g}, real time'})")


def add_transport(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", default=[], metavar="E",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable); "
                        "default tcp/127.0.0.1:7447 when neither --connect nor --listen is given")
    g.add_argument("--listen", action="append", default=[], metavar="E",
                   help="endpoint to listen on (repeatable); default an ephemeral loopback port")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh JSON5 config file; --connect/--listen override its endpoints")


def transport(args: argparse.Namespace) -> TransportConfig:
    return TransportConfig(tuple(args.connect), tuple(args.listen), args.zenoh_config)


def add_rerun(p: argparse.ArgumentParser, what: str = "the run") -> None:
    """``--rerun VIEWER`` and its options: a live Rerun view of ``what``."""
    g = p.add_argument_group("Rerun live view")
    g.add_argument("--rerun", nargs="+", metavar="VIEWER", default=None,
                   help=f"show {what} live in Rerun: 'spawn' (a native viewer), "
                        "'serve[:PORT]' (gRPC on PORT, default 9876, and a web viewer), or "
                        "'connect URL' (a viewer at rerun+http://HOST:PORT/proxy), or 'none' "
                        "(--save only)")
    g.add_argument("--save", type=Path, default=None, metavar="FILE.rrd",
                   help="write the live view into this .rrd file (a second session beside "
                        "it, FILE.<session>.rrd)")
    g.add_argument("--memory-limit", default="1GiB", metavar="SIZE",
                   help="memory the served buffer (serve) or the viewer (spawn) may use; the "
                        "oldest data goes first (default 1GiB)")
    g.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="address the Rerun servers listen on (default 127.0.0.1; any other "
                        "is reachable from the network, and warned about)")
    g.add_argument("--web-port", type=number(0, 65535, integer=True), default=9090,
                   metavar="PORT", help="serve: the web viewer's port (default 9090; 0: none)")


def rerun_target(args: argparse.Namespace, default_viewer: str | None = None
                 ) -> RerunTarget | None:
    """The target of ``--rerun``/``--save``; None when neither was given (and no default)."""
    from dashboards.live import RerunTarget, parse_viewer
    from learning.errors import ParameterError

    if args.rerun is None and args.save is None and default_viewer is None:
        return None
    try:
        viewer, port, url = (parse_viewer(args.rerun) if args.rerun is not None
                             else (default_viewer, None, None))
    except ValueError as exc:
        raise ParameterError(f"--rerun: {exc}") from None
    return RerunTarget(viewer=viewer, port=port, url=url, save=args.save,
                       memory_limit=args.memory_limit, bind=args.bind,
                       web_port=int(args.web_port))


def setup_names(text: str) -> tuple[str, ...]:
    """Comma-separated setup names, each checked (bottle setups or box tasks)."""
    from services.sim.setups import check_setup

    try:
        return tuple(check_setup(s.strip()) for s in text.split(",") if s.strip())
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def one_setup(text: str) -> str:
    names = setup_names(text)
    if len(names) != 1:
        raise argparse.ArgumentTypeError(f"expected one setup, got {text!r}")
    return names[0]


def pose(text: str) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """``x,y,z,qw,qx,qy,qz``: position m and quaternion, seven numbers; the use case checks
    that they are finite and that the quaternion has a length."""
    parts = [p.strip() for p in text.split(",")]
    if len(parts) != 7:
        raise argparse.ArgumentTypeError(f"pose {text!r}: expected 7 numbers "
                                         f"x,y,z,qw,qx,qy,qz, found {len(parts)}")
    try:
        v = [float(p) for p in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"pose {text!r}: not all numbers") from None
    return (v[0], v[1], v[2]), (v[3], v[4], v[5], v[6])


def add_api(p: argparse.ArgumentParser, what: str) -> None:
    """``--api URL`` (and its token): the model lives on a ``pbdlab serve`` there."""
    g = p.add_argument_group("HTTP service")
    g.add_argument("--api", metavar="URL", default=None,
                   help=f"use the model on the pbdlab serve at URL, e.g. http://127.0.0.1:8000; "
                        f"--model is then its name there; {what}")
    g.add_argument("--token-file", type=Path, default=None,
                   help="file whose first line is the service's bearer token")


def api_client(args: argparse.Namespace) -> Client:
    """The client of ``--api`` (with the token of ``--token-file``)."""
    from services.api.client import Client, read_token

    token = read_token(args.token_file) if args.token_file is not None else None
    return Client(args.api, token=token)
