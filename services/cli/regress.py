"""``pbdlab regress``: record a golden run of raw files and models, check it again."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from services.cli.options import add_seed, number
from services.cli.output import err, lines_progress, out

_PIPELINE = ("Each raw file is replayed through zenoh into the recorder, and what the "
             "recording gives is kept: a bottle trial's alignment (clock offsets, drifts, "
             "cycles and the cycles' {s, τ, F}) and, with a bottle model, each cycle's module; "
             "a robot run's commands and responsibilities on every tick (bottle model); a box "
             "trial's recognition (boxes model); grasp plans for fixed poses (grasp model); "
             "boxes motions for fixed mixtures (boxes model).")


def register(sub: Any) -> None:
    p = sub.add_parser("regress", help="golden-run regression: record what the pipeline "
                                       "makes of raw files, check it again",
                       description=_PIPELINE)
    cmds = p.add_subparsers(dest="regress_command", required=True, metavar="ACTION",
                            parser_class=type(p))

    r = cmds.add_parser("record", help="run the pipeline and write GOLDEN_DIR/golden.json",
                        description=_PIPELINE + " Writes GOLDEN_DIR/golden.json, and "
                        "GOLDEN_DIR/tolerances.json unless the folder has one (an edited one "
                        "is kept).")
    r.add_argument("golden", type=Path, metavar="GOLDEN_DIR", help="golden folder to write")
    r.add_argument("--raw", type=Path, nargs="+", required=True, metavar="FILE",
                   help="raw recordings: bottle trials, box trials, robot runs")
    r.add_argument("--model", type=Path, action="append", default=[], metavar="M",
                   help="model folder (repeatable; at most one of each kind)")
    r.add_argument("--grasp-poses", type=number(1, 1000, integer=True), default=8,
                   help="starting hand poses planned with a grasp model (default 8)")
    add_seed(r, "grasp-pose and boxes-motion")
    r.add_argument("--work", type=Path, default=None, metavar="DIR",
                   help="keep the re-recorded and aligned files here")
    r.set_defaults(handler=record)

    c = cmds.add_parser("check", help="run the pipeline again and compare with the golden",
                        description="Check the raw files' sha256, replay them through zenoh "
                        "into the recorder, align, run the models and compare every metric "
                        "with GOLDEN_DIR/golden.json within GOLDEN_DIR/tolerances.json: one "
                        "line per metric, then the first divergence. Exit 0 when every metric "
                        "passes, 1 on a regression, 2 on bad input.")
    c.add_argument("golden", type=Path, metavar="GOLDEN_DIR", help="golden folder")
    c.add_argument("--model", type=Path, action="append", default=[], metavar="M",
                   help="model folder to check in place of the golden's model of its kind "
                        "(repeatable)")
    c.add_argument("--report", type=Path, default=None, metavar="FILE",
                   help="also write the result as JSON")
    c.add_argument("--junit", type=Path, default=None, metavar="FILE",
                   help="also write JUnit XML, one testcase per metric")
    c.add_argument("--work", type=Path, default=None, metavar="DIR",
                   help="keep the re-recorded and aligned files here")
    c.add_argument("--quiet", action="store_true", help="print failed metrics only")
    c.set_defaults(handler=check)


def record(args: argparse.Namespace) -> int:
    from services.app.regress import RecordRequest, record_golden

    res = record_golden(RecordRequest(golden=args.golden, raw=tuple(args.raw),
                                      models=tuple(args.model), grasp_poses=args.grasp_poses,
                                      seed=args.seed, work=args.work),
                        lines_progress("regress record: "))
    for line in res.lines():
        out(line)
    return 0


def check(args: argparse.Namespace) -> int:
    from services.app.regress import CheckRequest, check_golden

    res = check_golden(CheckRequest(golden=args.golden, models=tuple(args.model),
                                    work=args.work),
                       lines_progress("regress check: ") if not args.quiet else _quiet)
    for line in res.lines():
        if not args.quiet or not line.startswith(("PASS", "SKIP", "note")):
            out(line)
    if args.report is not None:
        args.report.write_text(json.dumps(res.to_json(), indent=2) + "\n")
        err(f"report: {args.report}")
    if args.junit is not None:
        args.junit.write_bytes(res.junit_xml())
        err(f"JUnit XML: {args.junit}")
    return 0 if res.passed else 1


def _quiet(text: str, done: int | None = None, total: int | None = None) -> None:
    pass
