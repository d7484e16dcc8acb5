"""``pbdlab train boxes``, ``pbdlab mimesis ...`` and ``pbdlab run boxes``."""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path
from typing import Any

from learning.errors import PbdlabError

EFFECT_FILES = {"size": "size.csv", "height": "height.csv"}


def _err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _write(path: Path, text: str) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    except OSError as exc:
        raise PbdlabError(f"{path}: cannot write ({exc.strerror})") from None


def train(args: argparse.Namespace) -> int:
    from services.trainer.boxes import train_mimesis

    if args.states == "auto":
        n_states: int | None = None
    else:
        try:
            n_states = int(args.states)
        except ValueError:
            raise PbdlabError(f"--states must be a number or 'auto', got {args.states!r}") from None
    rep = train_mimesis(args.source, args.out, n_states=n_states, seed=args.seed,
                        cross_validate=not args.no_cv, progress=_err)
    cv = rep.get("states_cv_choice")
    cv_text = "" if cv is None else (f"; 5-fold CV prefers {cv} "
                                     f"({'agrees' if cv == rep['n_states'] else 'differs'})")
    print(f"{len(rep['primitives'])} primitives ({', '.join(rep['primitives'])}), "
          f"{rep['n_states']} states{cv_text}; fit {rep['fit_s']:.2f} s; proto-symbol space "
          f"stress-1 {rep['stress1']:.4f} (classical MDS {rep['classical_stress1']:.4f}); "
          f"model: {args.out}")
    return 0


def _model(path: Path) -> Any:
    from services.trainer.boxes import load_mimesis

    return load_mimesis(path)


def _summary(g: Any) -> dict[str, Any]:
    return {"coefficients": g.coefficients, "frames": len(g.t_s),
            "duration_s": float(g.t_s[-1]) if len(g.t_s) else 0.0,
            "extrapolated": g.extrapolated}


def _generate(model: Any, coeffs: dict[str, float], args: argparse.Namespace,
              extrapolate: bool) -> Any:
    from services.mimesis_tasks import generate_motion, motion_csv

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = generate_motion(model, coeffs, seed=args.seed, allow_extrapolation=extrapolate)
    if g.extrapolated:
        _err("warning: negative coefficients extrapolate beyond the demonstrations; the "
             "motion may exceed the robot's joint limits (§5.2.3)")
    if getattr(args, "out", None) is not None:
        _write(args.out, motion_csv(g))
    return g


def mimesis(args: argparse.Namespace) -> int:
    from services.mimesis_tasks import parse_mix

    if args.action == "coefficient":
        return _coefficient(args)
    model = _model(args.model)
    if args.action == "generate":
        coeffs = parse_mix(args.mix, model.primitives)
        g = _generate(model, coeffs, args, args.extrapolate)
        if args.rrd is not None:
            from dashboards.boxes import write_motion_rrd

            write_motion_rrd(args.rrd, model, g)
        info = _summary(g)
        if args.json:
            print(json.dumps(info))
        else:
            print(f"generated {info['frames']} frames ({info['duration_s']:.2f} s at "
                  f"{model.rate_hz:g} Hz) for {args.mix}"
                  + (f"; written to {args.out}" if args.out else ""))
        return 0
    if args.action == "recognize":
        from services.mimesis_tasks import recognize_file

        res = recognize_file(model, args.recording)
        if args.json:
            print(json.dumps(res))
        else:
            near = ", ".join(f"{k} {v:.2f}" for k, v in sorted(res["distances"].items(),
                                                               key=lambda kv: kv[1]))
            print(f"{args.recording}: {res['recognized']} (distances in the proto-symbol "
                  f"space: {near})")
        return 0
    if args.action == "command":
        from learning.motion_words import apply, parse

        start = parse_mix(args.start, model.primitives)
        cmd = parse(args.sentence)
        new = apply(cmd, start)
        g = _generate(model, new, args, False)
        res = {"from": start, "command": args.sentence, "target": cmd.target,
               "step": cmd.step, "to": new, **{k: v for k, v in _summary(g).items()
                                               if k != "coefficients"}}
        if args.json:
            print(json.dumps(res))
        else:
            mix_text = ",".join(f"{k}={v:.3g}" for k, v in new.items() if v)
            print(f"{args.sentence!r}: towards {cmd.target} by {cmd.step:g} → {mix_text}; "
                  f"generated {res['frames']} frames"
                  + (f", written to {args.out}" if args.out else ""))
        return 0
    if args.action == "effects":
        return _effects(model, args)
    raise PbdlabError(f"unknown mimesis action {args.action!r}")


def _pair(text: str) -> tuple[str, str]:
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if len(parts) != 2 or parts[0] == parts[1]:
        raise PbdlabError(f"--pair must name two different primitives, e.g. small,big; got "
                          f"{text!r}")
    return parts[0], parts[1]


def _measure_and_keep(model: Any, pair: tuple[str, str], kind: str, seed: int) -> Any:
    """Measure the effects table and keep it, with every trial, in ``MODEL/effects/``."""
    from services.mimesis_tasks import measure_effects

    table, details = measure_effects(model, pair, kind, seed=seed, progress=_err)
    cache = Path(model.folder) / "effects" / EFFECT_FILES[kind]
    _write(cache, table.to_csv())
    _write(cache.with_suffix(".json"), json.dumps(details, indent=1) + "\n")
    return table


def _effects(model: Any, args: argparse.Namespace) -> int:
    from services.mimesis_tasks import effect_kind

    pair = _pair(args.pair)
    kind = args.effect or effect_kind(pair)
    table = _measure_and_keep(model, pair, kind, args.seed)
    _write(args.out, table.to_csv())
    cache = Path(args.model) / "effects" / EFFECT_FILES[kind]
    lifted = sum(1 for e in table.effect if not math.isnan(e))
    print(f"{kind} effects of {pair[0]}/{pair[1]}: {lifted} of {len(table.effect)} mixtures "
          f"lifted a box; written to {args.out} (and {cache})")
    print(table.to_csv(), end="")
    return 0 if lifted >= 2 else 1


def _coefficient(args: argparse.Namespace) -> int:
    from services.mimesis_tasks import infer, read_effects

    table = read_effects(args.effects)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        coeffs, reg = infer(table, args.target, allow_extrapolation=args.extrapolate)
    for w in caught:
        _err(f"warning: {w.message}")
    if args.json:
        print(json.dumps(coeffs))
    else:
        a, b = reg.names
        print(f"effect = {reg.intercept:.2f} + {reg.slope:.2f}·c({a}) over {reg.n} mixtures "
              f"(R² {reg.r2:.3f}); for {args.target:g}: {a}={coeffs[a]:.2f}, "
              f"{b}={coeffs[b]:.2f}")
    return 0


def run_boxes(args: argparse.Namespace) -> int:
    from services.mimesis_tasks import lift_box, read_effects

    model = _model(args.model)
    kind = "size" if args.size is not None else "height"
    value_m = float(args.size if args.size is not None else args.height)
    if not (math.isfinite(value_m) and value_m > 0):
        raise PbdlabError(f"--{kind} must be a positive length in m, got {value_m}")
    path = args.effects or Path(args.model) / "effects" / EFFECT_FILES[kind]
    if path.is_file():
        table = read_effects(path)
    else:
        pair = ("small", "big") if kind == "size" else ("high", "low")
        _err(f"no effects table at {path}: measuring it now (pbdlab boxes effects --pair "
             f"{','.join(pair)})")
        table = _measure_and_keep(model, pair, kind, args.seed)
        _write(path, table.to_csv())
    res = lift_box(model, table, kind, value_m, seed=args.seed,
                   allow_extrapolation=args.extrapolate, rrd=args.rrd)
    if args.json:
        print(json.dumps(res))
    else:
        mix_text = ", ".join(f"{k}={v:.2f}" for k, v in res["coefficients"].items())
        verdict = "lifted and held" if res["success"] else f"failed ({res['failure']})"
        print(f"box {kind} {100 * value_m:.1f} cm: {mix_text} → {verdict}; box rose "
              f"{100 * res['lifted_m']:.1f} cm, slip {1000 * res['slip_m']:.1f} mm"
              + (f"; Rerun file: {args.rrd}" if args.rrd else ""))
    return 0 if res["success"] else 1
