"""``pbdlab demo``: one demonstration end to end, then each skill learnt small and used."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.align import summary as align_summary
from services.cli.options import add_seed, add_speed, one_setup, positive_int
from services.cli.output import lines_progress, out


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="collect, align and view one simulated demonstration, "
                                    "then learn from a reduced dataset and open a novel "
                                    "bottle with the robot, plan grasps on a familiar and a "
                                    "novel object, lift a box of a size no "
                                    "demonstration used, and serve the models over HTTP "
                                    "(one call of each kind)")
    p.add_argument("--out", type=Path, default=Path("pbdlab-demo"),
                   help="output folder (default ./pbdlab-demo)")
    p.add_argument("--setup", type=one_setup, default="b3c2",
                   help="bottle/cap setup (default b3c2)")
    p.add_argument("--trial", type=positive_int, default=1, help="trial number (default 1)")
    p.add_argument("--no-robot", action="store_true",
                   help="stop after the one demonstration; skip learning, grasps and robots")
    add_seed(p)
    add_speed(p, default=0.0)
    p.set_defaults(handler=demo)


def demo(args: argparse.Namespace) -> int:
    from services.app import demo as steps

    one = steps.demonstration_step(args.out, args.setup, args.trial, args.seed, args.speed)
    for line in one.collect_lines + one.summary:
        out(line)
    out(f"Rerun file (raw streams, receive time): {one.raw_rrd}  (open with: rerun "
        f"{one.raw_rrd})")
    out(f"aligned: {one.aligned} (report {one.report_path})")
    for line in align_summary(one.report):
        out(line)
    out(f"Rerun file (aligned channels, cycles marked): {one.aligned_rrd}  "
        f"(open with: rerun {one.aligned_rrd})")
    if args.no_robot:
        return 0
    return max(bottle(args), grasps(args), boxes(args), service(args))


def bottle(args: argparse.Namespace) -> int:
    from services.app import demo as steps
    from services.cli.train import bottle_summary

    out(f"\nLearning the skill (thesis ch. 4) from a REDUCED dataset: the 7 setups of "
        f"Table 4.1 × {steps.BOTTLE_TRIALS} trials (the thesis, and the README's figures, "
        f"use 3)")

    def show(c: Any) -> None:
        out(f"  cycle {c.index}: {c.ended}, turned {c.turned_rad:.2f} rad, peak torque "
            f"{c.peak_torque_nm:.2f} N·m, dominant {c.dominant}")

    step = steps.bottle_step(args.out, args.seed, lines_progress("  "), on_cycle=show)
    out(bottle_summary(step.report, step.model))
    r = step.result
    out(f"{step.bottle}: {'the cap came off' if r.opened else 'the cap is still on'} after "
        f"{len(r.cycles)} cycles, peak torque {r.peak_torque:.2f} N·m (a glass bottle no "
        f"demonstration used; KUKA iiwa + three-finger hand in pybullet, MOSAIC at 100 Hz)")
    out(f"Rerun file (robot run: displacement, torque and responsibilities): {step.rrd}  "
        f"(open with: rerun {step.rrd})")
    return 0 if r.opened else 1


def grasps(args: argparse.Namespace) -> int:
    from services.app import demo as steps

    out(f"\nGrasp planning (thesis ch. 3): SMALL models trained now, {steps.GRASP_CANDIDATES} "
        f"lattice poses per object (pbdlab sim grasps' default is 6000), Gaussians and "
        f"cut-off chosen by planning success; {steps.GRASP_POSES} random starting poses each, "
        f"planned in closed form and executed in pybullet (fingers close until contact, then "
        f"a 10 cm lift)")
    step = steps.grasp_step(args.seed, lines_progress("  "), out=args.out)
    for o in step.outcomes:
        if o.row is None:
            out(f"  {o.label}: no model ({o.note})")
            continue
        row, n = o.row, o.row["queries"]
        out(f"  {o.label}: force closure {round(row['force_closure_rate'] * n)}/{n}, lifted "
            f"and held {round(row['lift_rate'] * n)}/{n}, in collision "
            f"{round(row['collision_rate'] * n)}/{n}; planning {row['plan_us_median']:.0f}"
            f" µs median (thesis: 4-22 ms)")
    out("  (the thesis: 85-100 % force closure on familiar objects, 82-92 % on novel ones; "
        "the README has the measured rates over 500 poses each)")
    return 0


def boxes(args: argparse.Namespace) -> int:
    from services.app import demo as steps

    out(f"\nMotion primitives (thesis ch. 5): grasping the smallest and the biggest box, "
        f"{steps.BOX_TRIALS} demonstrations each, seen by the Kinect")
    step = steps.boxes_step(args.out, args.seed, lines_progress("  "))
    out(f"  {step.report['n_states']}-state HMMs fitted in {step.report['fit_s']:.2f} s")
    out(f"  effect = {step.intercept:.1f} + {step.slope:.1f}·c(small) cm; a {step.target_cm:g} "
        f"cm box, never demonstrated, needs small={step.coefficients['small']:.2f}, "
        f"big={step.coefficients['big']:.2f}")
    res = step.lift
    verdict = "lifted and held it" if res["success"] else f"failed ({res['failure']})"
    out(f"  the robot {verdict}: the box rose {100 * res['lifted_m']:.1f} cm")
    out(f"Rerun file (proto-symbols, joint angles, box and palms): {step.rrd}  "
        f"(open with: rerun {step.rrd})")
    return 0 if res["success"] else 1


def service(args: argparse.Namespace) -> int:
    from services.api.demo import service_step
    from services.app import demo as steps

    out(f"\nThe models over HTTP: pbdlab serve in the background over {args.out / steps.MODELS}"
        f", one call of each kind through the Python client, then stopped")
    for line in service_step(args.out / steps.MODELS, args.out / steps.DATA,
                             lines_progress("  ")):
        out(line)
    return 0
