"""``pbdlab train bottle|grasp|boxes``: learn a skill's model folder."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from services.cli.options import add_jobs, add_seed, number, positive_int
from services.cli.output import bar, lines_progress, out


def register(sub: Any) -> None:
    p = sub.add_parser("train", help="learn a skill's model: bottle, grasp or boxes")
    kind = p.add_subparsers(dest="model", required=True, metavar="SKILL")
    t = kind.add_parser(
        "bottle", help="bottle skill: DTW-cluster the cycles into modules, GMMs each (ch. 4)",
        description="Thesis ch. 4: the first cycles of every aligned trial as {s, τ, F}, DTW "
                    "distances, Algorithm 1 with a threshold from same-setup same-cycle "
                    "repeats, then a forward and an inverse GMM per cluster (components by "
                    "BIC, checked by 5-fold cross-validation), and one GMM over all data as a "
                    "baseline. Writes MODEL_DIR/manifest.json, arrays.npz and a report/.")
    t.add_argument("dataset", type=Path, help="folder of *.aligned.mcap (pbdlab align DIR --out)")
    t.add_argument("--out", type=Path, required=True, help="model folder to write")
    t.add_argument("--cycles", type=positive_int, default=4,
                   help="cycles taken from every trial (default 4, as the thesis)")
    t.add_argument("--margin", type=number(0, 9.99), default=0.10,
                   help="threshold margin over the largest same-setup same-cycle distance "
                        "(default 0.10)")
    t.add_argument("--max-gap-s", type=number(0, 10), default=0.1,
                   help="longest run of missing ticks bridged inside a cycle, s (default 0.1)")
    t.add_argument("--no-cv", action="store_true",
                   help="skip the 5-fold cross-validation beside each BIC scan (faster; the "
                        "models are the same, the report has no CV curves)")
    add_jobs(t, "worker processes for the DTW matrix and the fits")
    add_seed(t, "GMM fit")
    t.set_defaults(handler=bottle)

    t = kind.add_parser(
        "grasp", help="grasp skill: the grasp GMM of one object from generated grasps (ch. 3)",
        description="A GMM over (hand position, 6-D orientation, finger joints); the number "
                    "of Gaussians and the cut-off are chosen by planning success: each "
                    "candidate's Gaussians are checked in the grasp world on their cut-off "
                    "boundary (10 grasps each; fewer than 8 force-closure drops one), then "
                    "it plans 200 random starting poses, each executed (--select bic: "
                    "Gaussians by BIC, cut-off 1); writes a model folder.")
    t.add_argument("--data", type=Path, required=True, help="grasp dataset (pbdlab sim grasps)")
    t.add_argument("--out", type=Path, required=True, help="model folder to write")
    t.add_argument("--components", type=number(1, 1000, integer=True), default=None,
                   help="fix the number of Gaussians (default: chosen from 10, 20, 30, 40, 55)")
    t.add_argument("--sigma", type=number(0, 10, lo_open=True), default=None,
                   help="fix the membership cut-off in standard deviations that planning "
                        "projects onto (default: chosen from 1, 0.5, 0.25; the thesis' is 1)")
    t.add_argument("--select", choices=("planning", "bic"), default="planning",
                   help="how unset --components/--sigma are chosen: planning success "
                        "(default) or BIC over 1–40 with σ 1 (the thesis' rule)")
    add_seed(t, "fit")
    add_jobs(t)
    t.set_defaults(handler=grasp)

    t = kind.add_parser(
        "boxes", help="boxes skill: motion primitives from box demonstrations (ch. 5)",
        description="Reads every *.raw.mcap in DIR (pbdlab collect boxes), converts the "
                    "Kinect skeleton to 8 arm angles at 30 Hz, filters each demonstration at "
                    "1, 5 and 10 Hz, fits one left-to-right HMM (one full-covariance Gaussian "
                    "per state) per primitive with Baum-Welch, and places the HMMs in a 3-D "
                    "proto-symbol space (Bhattacharyya distances, classical MDS refined by "
                    "SMACOF). 5-fold cross-validation of the state count is reported.")
    t.add_argument("source", type=Path, help="folder of raw box recordings")
    t.add_argument("--out", type=Path, required=True, help="model folder to write")
    t.add_argument("--states", type=_states, default=10,
                   help="states per HMM (2-60), or 'auto' for the cross-validated choice "
                        "(default 10, the thesis')")
    t.add_argument("--no-cv", action="store_true",
                   help="skip the cross-validation of the state count (faster)")
    add_seed(t, "fit")
    t.set_defaults(handler=boxes)


def _states(text: str) -> int | None:
    return None if text == "auto" else int(number(2, 60, integer=True)(text))


def bottle(args: argparse.Namespace) -> int:
    from services.app.bottle import TrainBottleRequest, train_bottle
    from services.trainer.bottle import TrainConfig

    cfg = TrainConfig(n_cycles=args.cycles, margin=args.margin, max_gap_s=args.max_gap_s,
                      jobs=args.jobs, seed=args.seed, cross_validate=not args.no_cv)
    with bar("training", "stage") as progress:
        result = train_bottle(TrainBottleRequest(args.dataset, args.out, cfg), progress)
    out(bottle_summary(result.report, args.out))
    return 0


def bottle_summary(report: dict[str, Any], folder: Path) -> str:
    """The clustering and the modules, as lines for the terminal."""
    th = report["threshold_derivation"]
    lines = [f"{report['n_cycles']} cycles; threshold {report['threshold']:.4f} = largest "
             f"same-setup same-cycle distance {th['largest_within_group']:.4f} "
             f"({th['group']['setup']} cycle {th['group']['cycle']}) × {1 + th['margin']:.2f}",
             f"{len(report['clusters'])} clusters after {report['merge_levels']} levels of "
             f"merging (scipy average linkage at the same threshold "
             f"{'agrees' if report['scipy_agrees'] else 'differs'}):"]
    for k, labels in enumerate(report["clusters"]):
        m = report["modules"][f"cluster{k + 1}"]
        lines.append(f"  cluster {k + 1}: {m['cycles']} cycles, forward K={m['forward_components']}"
                     f", inverse K={m['inverse_components']}: {' '.join(labels)}")
    lines.append(f"model: {folder} (report in {folder / 'report'})")
    return "\n".join(lines)


def grasp(args: argparse.Namespace) -> int:
    from services.app.grasp import TrainGraspRequest, train_grasp

    res = train_grasp(TrainGraspRequest(args.data, args.out, n_components=args.components,
                                        sigma=args.sigma, seed=args.seed, select=args.select,
                                        jobs=args.jobs), lines_progress())
    report = res.report
    sel = report.get("selection") or {}
    how = ""
    if sel.get("by") == "bic":
        how = (f" (BIC; 5-fold CV best K={sel['cv_best']}, "
               f"{'agrees' if sel['cv_agrees'] else 'differs'})")
    elif sel.get("by") == "planning":
        how = (f" (planning success: {sel['chosen']['force_closure_rate']:.0%} of "
               f"{sel['queries']} validation plans force closure)")
    out(f"{report['object_name']}: {report['training_size']} grasps, "
        f"{report['components']} Gaussians, σ {report['sigma']:g}{how}; training mean ε "
        f"{report['training_quality_mean']:.4f}; model: {args.out}")
    return 0


def boxes(args: argparse.Namespace) -> int:
    from services.app.boxes import TrainBoxesRequest, train_boxes

    rep = train_boxes(TrainBoxesRequest(args.source, args.out, n_states=args.states,
                                        cross_validate=not args.no_cv, seed=args.seed),
                      lines_progress())
    cv = rep.get("states_cv_choice")
    cv_text = "" if cv is None else (f"; 5-fold CV prefers {cv} "
                                     f"({'agrees' if cv == rep['n_states'] else 'differs'})")
    out(f"{len(rep['primitives'])} primitives ({', '.join(rep['primitives'])}), "
        f"{rep['n_states']} states{cv_text}; fit {rep['fit_s']:.2f} s; proto-symbol space "
        f"stress-1 {rep['stress1']:.4f} (classical MDS {rep['classical_stress1']:.4f}); "
        f"model: {args.out}")
    return 0
