"""``pbdlab boxes generate|recognize|command|effects|coefficient``: use a boxes model."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import add_json, add_seed, number
from services.cli.output import err, lines_progress, out, out_json


def register(sub: Any) -> None:
    from learning.motion_words import GRAMMAR

    p = sub.add_parser("boxes", help="use a boxes model: generate, recognize, command, "
                                     "effects, coefficient")
    act = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    m = act.add_parser("generate", help="generate a motion from a mixture of proto-symbols",
                       description="Interpolates the primitives' HMMs (Eqs. 5.5-5.11), "
                                   "samples 100 motions and averages them after time "
                                   "normalisation (Eq. 5.12). Coefficients must sum to 1 and "
                                   "be ≥ 0 unless --extrapolate.")
    m.add_argument("--model", type=Path, required=True, help="model folder (pbdlab train boxes)")
    m.add_argument("--mix", required=True, metavar="NAME=C,...",
                   help="mixture, e.g. small=0.3,big=0.7 (unnamed primitives get 0)")
    m.add_argument("--extrapolate", action="store_true",
                   help="allow negative coefficients (feasibility not guaranteed, §5.2.3)")
    m.add_argument("--out", type=Path, default=None,
                   help="CSV of the motion: t_s and the 8 arm angles, rad")
    m.add_argument("--rrd", type=Path, default=None,
                   help="Rerun file: proto-symbol space and the motion beside the primitives'")
    add_seed(m, "sampling")
    add_json(m, "a summary")
    m.set_defaults(handler=generate)
    m = act.add_parser("recognize", help="name an unseen demonstration by its nearest "
                                         "proto-symbol",
                       description="Fits an HMM to the recording's filtered motion, places it "
                                   "in the proto-symbol space by its Bhattacharyya distances "
                                   "to the known HMMs and names the nearest proto-symbol.")
    m.add_argument("--model", type=Path, required=True, help="model folder")
    m.add_argument("recording", type=Path, help="raw MCAP recording with a Kinect stream")
    add_json(m)
    m.set_defaults(handler=recognize)
    m = act.add_parser("command", help="correct a motion in words",
                       formatter_class=argparse.RawDescriptionHelpFormatter,
                       description="Moves the mixing coefficients towards the proto-symbol "
                                   "the words name and generates the corrected motion.\n\n"
                                   + GRAMMAR)
    m.add_argument("--model", type=Path, required=True, help="model folder")
    m.add_argument("--from", dest="start", required=True, metavar="NAME=C,...",
                   help="the mixture being corrected, e.g. small=1")
    m.add_argument("sentence", help='the command, e.g. "not high enough, go higher to grasp"')
    m.add_argument("--out", type=Path, default=None, help="CSV of the corrected motion")
    add_seed(m, "sampling")
    add_json(m)
    m.set_defaults(handler=command)
    m = act.add_parser("effects", help="measure what box each mixture lifts (Tables 5.1, 5.3)",
                       description="For coefficients 1, 0.8, 0.5, 0.2, 0 of the first "
                                   "primitive of --pair, generates the motion and executes it "
                                   "on the two-arm robot against boxes of nearby sizes (or "
                                   "heights) until the range it lifts and holds is found; "
                                   "writes CSV: the two primitive names, then effect (cm: box "
                                   "length, or box centre height above the ground; empty "
                                   "where nothing was lifted).")
    m.add_argument("--model", type=Path, required=True, help="model folder")
    m.add_argument("--pair", required=True, metavar="A,B",
                   help="two primitives, e.g. small,big")
    m.add_argument("--effect", choices=("size", "height"), default=None,
                   help="what to measure (default: size for small/big, height for low/high)")
    m.add_argument("--out", type=Path, required=True, help="effects CSV to write")
    add_seed(m, "sampling")
    m.set_defaults(handler=effects)
    m = act.add_parser("coefficient", help="infer the mixture for a wanted effect",
                       description="Fits effect = a + b·c (first-order regression, §5.2.5) "
                                   "to an effects table and solves it for --target. A target "
                                   "outside the measured range needs --extrapolate.")
    m.add_argument("--effects", type=Path, required=True, help="effects CSV")
    m.add_argument("--target", type=number(), required=True,
                   help="wanted effect, in the table's unit (cm)")
    m.add_argument("--extrapolate", action="store_true",
                   help="allow coefficients outside [0, 1] (with a warning)")
    add_json(m, "{primitive: coefficient}")
    m.set_defaults(handler=coefficient)


def generate(args: argparse.Namespace) -> int:
    from services.app.boxes import GenerateRequest
    from services.app.boxes import generate as make

    res = make(GenerateRequest(args.model, args.mix, args.extrapolate, args.seed,
                                           args.out, args.rrd))
    _warn_if_extrapolated(res)
    if args.json:
        out_json(res.to_json())
    else:
        out(f"generated {res.frames} frames ({res.duration_s:.2f} s at {res.rate_hz:g} Hz) "
            f"for {args.mix}" + (f"; written to {args.out}" if args.out else ""))
    return 0


def _warn_if_extrapolated(res: Any) -> None:
    if res.extrapolated:
        err("warning: negative coefficients extrapolate beyond the demonstrations; the "
            "motion may exceed the robot's joint limits (§5.2.3)")


def recognize(args: argparse.Namespace) -> int:
    from services.app.boxes import recognize as name_it

    res = name_it(args.model, args.recording)
    if args.json:
        out_json(res)
    else:
        near = ", ".join(f"{k} {v:.2f}" for k, v in sorted(res["distances"].items(),
                                                           key=lambda kv: kv[1]))
        out(f"{args.recording}: {res['recognized']} (distances in the proto-symbol "
            f"space: {near})")
    return 0


def command(args: argparse.Namespace) -> int:
    from services.app.boxes import CorrectRequest, correct

    res = correct(CorrectRequest(args.model, args.start, args.sentence, args.seed, args.out))
    if args.json:
        out_json(res.to_json())
    else:
        mix_text = ",".join(f"{k}={v:.3g}" for k, v in res.to.items() if v)
        out(f"{args.sentence!r}: towards {res.target} by {res.step:g} → {mix_text}; "
            f"generated {res.motion.frames} frames"
            + (f", written to {args.out}" if args.out else ""))
    return 0


def effects(args: argparse.Namespace) -> int:
    from services.app.boxes import EffectsRequest
    from services.app.boxes import effects as measure

    res = measure(EffectsRequest(args.model, args.pair, args.out, args.effect, args.seed),
                  progress=lines_progress())
    out(f"{res.kind} effects of {res.pair[0]}/{res.pair[1]}: {res.lifted} of "
        f"{len(res.table.effect)} mixtures lifted a box; written to {args.out} (and "
        f"{res.kept})")
    out(res.table.to_csv().rstrip("\n"))
    return 0 if res.lifted >= 2 else 1


def coefficient(args: argparse.Namespace) -> int:
    from services.app.boxes import coefficient as infer

    res = infer(args.effects, args.target, allow_extrapolation=args.extrapolate)
    for w in res.warnings:
        err(f"warning: {w}")
    if args.json:
        out_json(res.coefficients)
    else:
        reg = res.regression
        a, b = reg.names
        out(f"effect = {reg.intercept:.2f} + {reg.slope:.2f}·c({a}) over {reg.n} mixtures "
            f"(R² {reg.r2:.3f}); for {args.target:g}: {a}={res.coefficients[a]:.2f}, "
            f"{b}={res.coefficients[b]:.2f}")
    return 0
