"""``pbdlab serve``: the learnt models over HTTP (FastAPI on uvicorn)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import add_rerun, number, positive_int, rerun_target
from services.cli.output import err


def register(sub: Any) -> None:
    p = sub.add_parser(
        "serve", help="serve the learnt models over HTTP (FastAPI on uvicorn)",
        description="Serves every model folder under --models (what pbdlab train writes): "
                    "grasp planning, bottle control sessions, motion primitives, and "
                    "training jobs on the datasets under --data. The OpenAPI document is "
                    "at /openapi.json, the docs page at /docs. Off loopback a token file is "
                    "required; then every route but /healthz needs 'Authorization: Bearer "
                    "TOKEN'.")
    p.add_argument("--models", type=Path, default=Path("models"),
                   help="folder of model folders (default ./models)")
    p.add_argument("--data", type=Path, default=None,
                   help="folder of datasets training jobs may read (default: no jobs)")
    p.add_argument("--host", default="127.0.0.1",
                   help="address to listen on (default 127.0.0.1; any other needs --token-file "
                        "and is warned about)")
    p.add_argument("--port", type=number(1, 65535, integer=True), default=8000,
                   help="port (default 8000)")
    p.add_argument("--token-file", type=Path, default=None,
                   help="file whose first line is the bearer token (required off loopback)")
    p.add_argument("--workers", type=positive_int, default=1,
                   help="uvicorn worker processes (default 1; sessions and jobs live in the "
                        "worker that made them, so use 1 for those)")
    p.add_argument("--max-sessions", type=positive_int, default=64,
                   help="control sessions open at once (default 64)")
    p.add_argument("--idle-timeout-s", type=number(0.1, 86400), default=60.0,
                   help="a session without a step for this long is closed (default 60 s)")
    p.add_argument("--max-jobs", type=positive_int, default=1,
                   help="training jobs running at once; the rest queue (default 1)")
    p.add_argument("--max-body-mb", type=number(0.001, 1024), default=64.0,
                   help="largest request body, MiB (default 64)")
    p.add_argument("--cors-origin", action="append", default=[], metavar="ORIGIN",
                   help="allow browser calls from this origin (repeatable; default none)")
    p.add_argument("--log-level", choices=("critical", "error", "warning", "info", "debug"),
                   default="warning", help="uvicorn's log level (default warning)")
    add_rerun(p, "every bottle control session (its steps in the run layout)")
    p.set_defaults(handler=serve)


def serve(args: argparse.Namespace) -> int:
    from learning.errors import ParameterError
    from services.api.app import ServiceConfig
    from services.api.client import read_token
    from services.api.server import check, is_loopback, serve

    if args.token_file is None and not is_loopback(args.host):
        raise ParameterError(f"--host {args.host} is not a loopback address: give "
                             f"--token-file FILE (every route but /healthz then needs "
                             f"'Authorization: Bearer TOKEN')")
    token = read_token(args.token_file) if args.token_file is not None else None
    config = ServiceConfig(models=args.models, data=args.data, token=token,
                           max_sessions=args.max_sessions, idle_timeout_s=args.idle_timeout_s,
                           max_jobs=args.max_jobs,
                           max_body_bytes=int(args.max_body_mb * (1 << 20)),
                           cors_origins=tuple(args.cors_origin))
    check(config, args.host)
    from dashboards.live import describe
    from services.cli.live import announce

    rerun = rerun_target(args)
    if rerun is not None and args.workers > 1:
        raise ParameterError("--rerun shows the control sessions of one worker: use "
                             "--workers 1")
    announce(rerun, "pbdlab serve")
    if not is_loopback(args.host):
        err(f"pbdlab serve: warning: {args.host} is not a loopback address: anyone who can "
            f"reach this machine can call the service (with the token); HTTP is plain "
            f"text, so the token crosses the network readable: put a TLS proxy in front")
    err(f"pbdlab serve: http://{args.host}:{args.port} (models {args.models}"
        f"{f', datasets {args.data}' if args.data else ''}"
        f"{', token required' if token else ''}); docs at /docs; Ctrl-C stops")
    serve(config, host=args.host, port=int(args.port), workers=args.workers,
          log_level=args.log_level, access_log=args.log_level in ("info", "debug"),
          rerun=rerun, on_live=lambda st: err("\n".join(describe(st))))
    return 0
