"""``pbdlab boxes generate|recognize|command|effects|coefficient``: use a boxes model."""

from __future__ import annotations

import argparse
import math
import warnings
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


def _model(path: Path) -> Any:
    from services.app.store import DEFAULT_STORE

    return DEFAULT_STORE.load(path, "boxes")


def _summary(g: Any) -> dict[str, Any]:
    return {"coefficients": g.coefficients, "frames": len(g.t_s),
            "duration_s": float(g.t_s[-1]) if len(g.t_s) else 0.0,
            "extrapolated": g.extrapolated}


def _generate(model: Any, coeffs: dict[str, float], args: argparse.Namespace,
              extrapolate: bool) -> Any:
    from services.app.boxes import generate_motion, motion_csv, write_text

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = generate_motion(model, coeffs, seed=args.seed, allow_extrapolation=extrapolate)
    if g.extrapolated:
        err("warning: negative coefficients extrapolate beyond the demonstrations; the "
            "motion may exceed the robot's joint limits (§5.2.3)")
    if getattr(args, "out", None) is not None:
        write_text(args.out, motion_csv(g))
    return g


def generate(args: argparse.Namespace) -> int:
    from services.app.boxes import parse_mix

    model = _model(args.model)
    g = _generate(model, parse_mix(args.mix, model.primitives), args, args.extrapolate)
    if args.rrd is not None:
        from dashboards.boxes import write_motion_rrd

        write_motion_rrd(args.rrd, model, g)
    info = _summary(g)
    if args.json:
        out_json(info)
    else:
        out(f"generated {info['frames']} frames ({info['duration_s']:.2f} s at "
            f"{model.rate_hz:g} Hz) for {args.mix}"
            + (f"; written to {args.out}" if args.out else ""))
    return 0


def recognize(args: argparse.Namespace) -> int:
    from services.app.boxes import recognize_file

    res = recognize_file(_model(args.model), args.recording)
    if args.json:
        out_json(res)
    else:
        near = ", ".join(f"{k} {v:.2f}" for k, v in sorted(res["distances"].items(),
                                                           key=lambda kv: kv[1]))
        out(f"{args.recording}: {res['recognized']} (distances in the proto-symbol "
            f"space: {near})")
    return 0


def command(args: argparse.Namespace) -> int:
    from learning.motion_words import apply, parse
    from services.app.boxes import parse_mix

    model = _model(args.model)
    start = parse_mix(args.start, model.primitives)
    cmd = parse(args.sentence)
    new = apply(cmd, start)
    g = _generate(model, new, args, False)
    res = {"from": start, "command": args.sentence, "target": cmd.target,
           "step": cmd.step, "to": new, **{k: v for k, v in _summary(g).items()
                                           if k != "coefficients"}}
    if args.json:
        out_json(res)
    else:
        mix_text = ",".join(f"{k}={v:.3g}" for k, v in new.items() if v)
        out(f"{args.sentence!r}: towards {cmd.target} by {cmd.step:g} → {mix_text}; "
            f"generated {res['frames']} frames"
            + (f", written to {args.out}" if args.out else ""))
    return 0


def effects(args: argparse.Namespace) -> int:
    from services.app.boxes import effect_kind, keep_effects, pair_of, write_text

    model = _model(args.model)
    pair = pair_of(args.pair)
    kind = args.effect or effect_kind(pair)
    table, cache = keep_effects(model, pair, kind, seed=args.seed, progress=lines_progress())
    write_text(args.out, table.to_csv())
    lifted = sum(1 for e in table.effect if not math.isnan(e))
    out(f"{kind} effects of {pair[0]}/{pair[1]}: {lifted} of {len(table.effect)} mixtures "
        f"lifted a box; written to {args.out} (and {cache})")
    out(table.to_csv().rstrip("\n"))
    return 0 if lifted >= 2 else 1


def coefficient(args: argparse.Namespace) -> int:
    from services.app.boxes import infer, read_effects

    table = read_effects(args.effects)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        coeffs, reg = infer(table, args.target, allow_extrapolation=args.extrapolate)
    for w in caught:
        err(f"warning: {w.message}")
    if args.json:
        out_json(coeffs)
    else:
        a, b = reg.names
        out(f"effect = {reg.intercept:.2f} + {reg.slope:.2f}·c({a}) over {reg.n} mixtures "
            f"(R² {reg.r2:.3f}); for {args.target:g}: {a}={coeffs[a]:.2f}, "
            f"{b}={coeffs[b]:.2f}")
    return 0
