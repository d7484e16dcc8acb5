"""The ``pbdlab`` command line: one entry point, a subcommand per workflow."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path

from learning.errors import PbdlabError


def _speed(text: str) -> float:
    if text in ("max", "0"):
        return 0.0
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"speed must be a number or 'max', got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"speed must be positive, got {text}")
    return value


def _setup(text: str) -> str:
    from services.sim.bottle.demonstration import parse_setup

    try:
        return parse_setup(text).name
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _any_setup(text: str) -> str:
    from services.sim.setups import check_setup

    try:
        return check_setup(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _box_setups(text: str) -> tuple[str, ...]:
    from services.sim.boxes.demonstration import BOX_SETUPS, is_box_setup

    out = tuple(s.strip() for s in text.split(",") if s.strip())
    for s in out:
        if not is_box_setup(s):
            raise argparse.ArgumentTypeError(f"unknown box task {s!r}; expected some of "
                                             f"{', '.join(BOX_SETUPS)}")
    return out


def _setups(text: str) -> tuple[str, ...]:
    return tuple(_setup(s.strip()) for s in text.split(",") if s.strip())


def _add_transport(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument("--connect", action="append", default=[], metavar="E",
                   help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable); "
                        "default tcp/127.0.0.1:7447 when neither --connect nor --listen is given")
    g.add_argument("--listen", action="append", default=[], metavar="E",
                   help="endpoint to listen on (repeatable); default an ephemeral loopback port")
    g.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="zenoh JSON5 config file; --connect/--listen override its endpoints")


def _add_world(p: argparse.ArgumentParser, *, trial: bool = True) -> None:
    if trial:
        p.add_argument("--trial", type=int, default=1, help="trial number, 1-based (default 1)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed (default 0)")
    p.add_argument("--speed", type=_speed, default=1.0,
                   help="world seconds per wall second; 'max' or 0 = as fast as possible "
                        "(default 1, real time)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pbdlab",
        description="Experiment service for programming robots by demonstration.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("demo", help="collect, align and view one simulated demonstration, "
                                    "then learn from a reduced dataset and open a novel "
                                    "bottle with the robot, plan grasps on a familiar and a "
                                    "novel object, and lift a box of a size no "
                                    "demonstration used")
    p.add_argument("--out", type=Path, default=Path("pbdlab-demo"),
                   help="output folder (default ./pbdlab-demo)")
    p.add_argument("--setup", type=_setup, default="b3c2",
                   help="bottle/cap setup (default b3c2)")
    p.add_argument("--no-robot", action="store_true",
                   help="stop after the one demonstration; skip learning, grasps and robots")
    _add_world(p)
    p.set_defaults(speed=0.0)

    p = sub.add_parser("sensors", help="run simulated sensor processes")
    dev = p.add_subparsers(dest="device", required=True, metavar="DEVICE")
    r = dev.add_parser("rig", help="announce one demonstration and run its devices")
    r.add_argument("--setup", type=_any_setup, required=True,
                   help="bottle/cap setup: b1c3 b2c3 b3c1 b3c2 b3c3 b3c4 b4c3 (Table 4.1), "
                        "or the novel b5c5 b6c3; or a box task (Kinect only): box_small "
                        "box_big box_low box_high")
    _add_world(r)
    r.add_argument("--rig", default="bench1", help="rig name in the key expressions")
    r.add_argument("--devices", default=None,
                   help="devices to run in this process (default: every device that watches "
                        "the setup, ft,mocap,tactile,kinect or kinect; 'none' for none)")
    r.add_argument("--external", default="",
                   help="devices running in other processes to wait for, e.g. ft,mocap")
    r.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a subscriber (a recorder) before starting")
    _add_transport(r)
    for name in ("ft", "mocap", "tactile", "kinect"):
        d = dev.add_parser(name, help=f"run the {name} device: plays every session START "
                                      "announced on its rig")
        d.add_argument("--rig", default="bench1", help="rig name in the key expressions")
        d.add_argument("--sessions", type=int, default=None,
                       help="exit after this many sessions (default: run until interrupted)")
        d.add_argument("--wait-subscribers", type=float, default=0.0, metavar="S",
                       help="wait up to S seconds for a subscriber before publishing")
        _add_transport(d)

    p = sub.add_parser("record", help="record zenoh streams into a raw MCAP file")
    p.add_argument("--out", type=Path, required=True, help="MCAP file to write")
    stop = p.add_mutually_exclusive_group()
    stop.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    stop.add_argument("--until-stop", action="store_true",
                      help="stop when a session STOP has been received and drained")
    p.add_argument("--keys", default="pbd/**", help="key expression to record (default pbd/**)")
    p.add_argument("--quiet", action="store_true", help="no status line")
    _add_transport(p)
    p.epilog = ("With neither --connect nor --listen the recorder listens on "
                "tcp/127.0.0.1:7447, where the other processes connect by default.")

    p = sub.add_parser("recover", help="restore a recording whose recorder was killed")
    p.add_argument("file", type=Path, help="damaged MCAP file")
    p.add_argument("--out", type=Path, required=True, help="restored MCAP file to write")

    p = sub.add_parser("collect", help="collect a dataset: rig and recorder per trial")
    kind = p.add_subparsers(dest="task", required=True, metavar="TASK")
    c = kind.add_parser("bottle", help="bottle-cap demonstrations, one raw file per trial")
    c.add_argument("--out", type=Path, required=True, help="dataset folder")
    c.add_argument("--setups", type=_setups, default=None,
                   help="comma-separated setups (default the seven of Table 4.1)")
    c.add_argument("--trials", type=int, default=3, help="trials per setup (default 3)")
    _add_world(c, trial=False)
    c = kind.add_parser(
        "boxes", help="bimanual box grasps seen by the Kinect (thesis §5.3), a raw file per "
                      "trial",
        description="A person grasps and lifts a box with both hands from the Ψ pose: the "
                    "smallest (20 cm) and biggest (40 cm) box on an 84 cm stand, and a box "
                    "at 70 cm and at 150 cm. The Kinect process publishes the skeleton at "
                    "about 30 Hz over zenoh (its own clock, noise, glitches, drops) and a "
                    "recorder writes <task>_t<trial>.raw.mcap.")
    c.add_argument("--out", type=Path, required=True, help="dataset folder")
    c.add_argument("--setups", type=_box_setups, default=None,
                   help="comma-separated box tasks (default box_small,box_big,box_low,"
                        "box_high)")
    c.add_argument("--trials", type=int, default=5, help="trials per task (default 5)")
    _add_world(c, trial=False)

    p = sub.add_parser(
        "align", help="put a raw recording (or a dataset folder) on one 100 Hz clock by its taps",
        description="Find the three synchronisation taps in every channel, put every channel "
                    "on one clock (t = 0 at the last tap), resample to 100 Hz, low-pass, "
                    "derive cap angle, torque, grip force and hand position, and cut the "
                    "turning cycles by contact (labels <setup>_<cycle>).")
    p.add_argument("source", type=Path, help="raw MCAP recording, or a folder of *.raw.mcap")
    p.add_argument("--out", type=Path, required=True,
                   help="aligned MCAP file to write (a folder when SOURCE is a folder)")
    p.add_argument("--report", type=Path, default=None,
                   help="also write the alignment report as JSON (file mode; in folder mode "
                        "every file gets <session>.alignment.json)")
    p.add_argument("--cutoff-hz", type=float, default=10.0,
                   help="low-pass cut-off after resampling, Hz (default 10)")
    p.add_argument("--filter-order", type=int, default=2,
                   help="Butterworth order, applied forward and backward (default 2)")
    p.add_argument("--max-gap-samples", type=float, default=4.0,
                   help="a source gap longer than this many sample periods stays a gap "
                        "(default 4)")
    p.add_argument("--no-skeleton-refine", action="store_true",
                   help="time the Kinect by its taps only, not by its hand path")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes in folder mode (default: up to 2)")

    p = sub.add_parser("train", help="learn models from an aligned dataset")
    kind = p.add_subparsers(dest="model", required=True, metavar="MODEL")
    t = kind.add_parser(
        "bottle", help="bottle skill: DTW-cluster the cycles into modules, GMMs each (ch. 4)",
        description="Thesis ch. 4: the first cycles of every aligned trial as {s, τ, F}, DTW "
                    "distances, Algorithm 1 with a threshold from same-setup same-cycle "
                    "repeats, then a forward and an inverse GMM per cluster (components by "
                    "BIC, checked by 5-fold cross-validation), and one GMM over all data as a "
                    "baseline. Writes MODEL_DIR/manifest.json, arrays.npz and a report/.")
    t.add_argument("dataset", type=Path, help="folder of *.aligned.mcap (pbdlab align DIR --out)")
    t.add_argument("--out", type=Path, required=True, help="model folder to write")
    t.add_argument("--cycles", type=int, default=4,
                   help="cycles taken from every trial (default 4, as the thesis)")
    t.add_argument("--margin", type=float, default=0.10,
                   help="threshold margin over the largest same-setup same-cycle distance "
                        "(default 0.10)")
    t.add_argument("--max-gap-s", type=float, default=0.1,
                   help="longest run of missing ticks bridged inside a cycle, s (default 0.1)")
    t.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes for the DTW matrix (default: up to 2)")
    t.add_argument("--seed", type=int, default=0, help="seed of the GMM fits (default 0)")

    t = kind.add_parser(
        "grasp", help="learn the grasp GMM of one object from generated grasps (thesis ch. 3)",
        description="A GMM over (hand position, 6-D orientation, finger joints), components "
                    "by BIC checked by 5-fold cross-validation; writes a model folder.")
    t.add_argument("--data", type=Path, required=True, help="grasp dataset (pbdlab sim grasps)")
    t.add_argument("--out", type=Path, required=True, help="model folder to write")
    t.add_argument("--components", type=int, default=None,
                   help="fix the number of Gaussians (default: BIC over 1–40)")
    t.add_argument("--sigma", type=float, default=1.0,
                   help="membership cut-off in standard deviations that planning projects "
                        "onto (default 1, the thesis')")
    t.add_argument("--seed", type=int, default=0, help="seed of the fit (default 0)")

    t = kind.add_parser(
        "boxes", help="boxes skill: learn motion primitives from box demonstrations (ch. 5)",
        description="Reads every *.raw.mcap in DIR (pbdlab collect boxes), converts the "
                    "Kinect skeleton to 8 arm angles at 30 Hz, filters each demonstration at "
                    "1, 5 and 10 Hz, fits one left-to-right HMM (one full-covariance Gaussian "
                    "per state) per primitive with Baum-Welch, and places the HMMs in a 3-D "
                    "proto-symbol space (Bhattacharyya distances, classical MDS refined by "
                    "SMACOF). 5-fold cross-validation of the state count is reported.")
    t.add_argument("source", type=Path, help="folder of raw box recordings")
    t.add_argument("--out", type=Path, required=True, help="model folder to write")
    t.add_argument("--states", default="10",
                   help="states per HMM, or 'auto' for the cross-validated choice "
                        "(default 10, the thesis')")
    t.add_argument("--no-cv", action="store_true",
                   help="skip the cross-validation of the state count (faster)")
    t.add_argument("--seed", type=int, default=0, help="seed of the fits (default 0)")

    p = sub.add_parser("boxes", help="use a boxes (mimesis) model: generate, recognise, command, "
                                       "effects")
    act = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    m = act.add_parser("generate", help="generate a motion from a mixture of proto-symbols",
                       description="Interpolates the primitives' HMMs (Eqs. 5.5-5.11), "
                                   "samples 100 motions and averages them after time "
                                   "normalisation (Eq. 5.12). Coefficients must sum to 1 and "
                                   "be ≥ 0 unless --extrapolate.")
    m.add_argument("--model", type=Path, required=True, help="model folder (pbdlab train "
                                                               "mimesis)")
    m.add_argument("--mix", required=True, metavar="NAME=C,...",
                   help="mixture, e.g. small=0.3,big=0.7 (unnamed primitives get 0)")
    m.add_argument("--extrapolate", action="store_true",
                   help="allow negative coefficients (feasibility not guaranteed, §5.2.3)")
    m.add_argument("--out", type=Path, default=None,
                   help="CSV of the motion: t_s and the 8 arm angles, rad")
    m.add_argument("--rrd", type=Path, default=None,
                   help="Rerun file: proto-symbol space and the motion beside the primitives'")
    m.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    m.add_argument("--json", action="store_true", help="print a JSON summary")
    m = act.add_parser("recognize", help="name an unseen demonstration by its nearest "
                                         "proto-symbol",
                       description="Fits an HMM to the recording's filtered motion, places it "
                                   "in the proto-symbol space by its Bhattacharyya distances "
                                   "to the known HMMs and names the nearest proto-symbol.")
    m.add_argument("--model", type=Path, required=True, help="model folder")
    m.add_argument("recording", type=Path, help="raw MCAP recording with a Kinect stream")
    m.add_argument("--json", action="store_true", help="print the result as JSON")
    from learning.motion_words import GRAMMAR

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
    m.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    m.add_argument("--json", action="store_true", help="print the result as JSON")
    m = act.add_parser("effects", help="measure what box each mixture lifts (Tables 5.1, 5.3)",
                       description="For coefficients 1, 0.8, 0.5, 0.2, 0 of the first "
                                   "primitive of --pair, generates the motion and executes it "
                                   "on the two-arm robot against boxes of nearby sizes (or "
                                   "heights) until the range it lifts and holds is found; "
                                   "writes CSV: the two primitive names, then effect (cm: box "
                                   "length, or box centre height above the ground; empty "
                                   "where nothing was lifted).")
    m.add_argument("--model", type=Path, required=True, help="model folder")
    m.add_argument("--pair", required=True, metavar="A,B", help="two primitives, e.g. "
                                                                 "small,big")
    m.add_argument("--effect", choices=("size", "height"), default=None,
                   help="what to measure (default: size for small/big, height for low/high)")
    m.add_argument("--out", type=Path, required=True, help="effects CSV to write")
    m.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    m = act.add_parser("coefficient", help="infer the mixture for a wanted effect",
                       description="Fits effect = a + b·c (first-order regression, §5.2.5) "
                                   "to an effects table and solves it for --target. A target "
                                   "outside the measured range needs --extrapolate.")
    m.add_argument("--effects", type=Path, required=True, help="effects CSV")
    m.add_argument("--target", type=float, required=True,
                   help="wanted effect, in the table's unit (cm)")
    m.add_argument("--extrapolate", action="store_true",
                   help="allow coefficients outside [0, 1] (with a warning)")
    m.add_argument("--json", action="store_true",
                   help="print {primitive: coefficient} as JSON")

    p = sub.add_parser("sim", help="simulate data that no demonstration gives")
    kind = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    g = kind.add_parser(
        "grasps", help="generate force-closure grasps of an object in pybullet (§3.2.1)",
        description="Hand poses on a lattice around the object, palm towards its centre, "
                    "random spread and small perturbations; the fingers close until contact; "
                    "a grasp is kept when it is not in collision and force-closure "
                    "(Ferrari–Canny ε > 0, friction cones linearised).")
    what = g.add_mutually_exclusive_group(required=True)
    what.add_argument("--object", help="cylinder, cuboid, sphere, duck, teddy, mug, or a "
                                       "primitive of Table 3.3 (sphere1, cylinder1, box1..box5)")
    what.add_argument("--superquadric", metavar="A1,A2,A3,E1,E2",
                      help="a superquadric of Eq. 3.24: semi-axes in m and exponents")
    what.add_argument("--compound", metavar="FILE|NAME",
                      help="a compound object: a JSON file of placed primitives, or one of "
                           "novel_object, spray_flask, bedside_table")
    g.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    g.add_argument("--n", type=int, default=20000, help="candidate hand poses (default 20000)")
    g.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    g.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes (default: up to 2)")

    p = sub.add_parser("plan", help="plan with a learnt model")
    kind = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    g = kind.add_parser(
        "grasp", help="plan a grasp from a starting hand pose in closed form (§3.2.3, §3.4.2)",
        description="Keeps the pose if it lies within 1 σ of a Gaussian, else projects it "
                    "onto the nearest component's 1-σ boundary; the fingers by GMR. With "
                    "--object and --primitives, the primitives' models are combined and "
                    "trimmed by the object's sigmoids (Eq. 3.29, 3.32). Prints JSON.")
    src = g.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", type=Path, help="grasp model folder (pbdlab train grasp)")
    src.add_argument("--object", type=Path, help="compound object JSON (needs --primitives)")
    g.add_argument("--primitives", type=Path, default=None,
                   help="folder of primitive model folders, one per primitive name")
    g.add_argument("--pose", required=True, metavar="X,Y,Z,QW,QX,QY,QZ",
                   help="starting hand pose in the object frame: position m, quaternion")

    p = sub.add_parser("bench", help="measure a learnt model on its task")
    kind = p.add_subparsers(dest="what", required=True, metavar="WHAT")
    b = kind.add_parser(
        "grasp", help="plan grasps from random starting poses and execute them (Table 3.1)",
        description="Draws starting hand poses 3–50 cm from the object's surface with random "
                    "orientation (§3.3), plans each in closed form, executes each in pybullet "
                    "(fingers close until contact), and prints the row of Table 3.1: training "
                    "size, components, force-closure found, training and result quality, "
                    "planning time; plus the lift test (10 cm, held 1 s).")
    b.add_argument("--model", type=Path, required=True, help="grasp model folder")
    b.add_argument("--queries", type=int, default=3000, help="starting poses (default 3000)")
    b.add_argument("--seed", type=int, default=0, help="seed of the poses (default 0)")
    b.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1),
                   help="worker processes executing the grasps (default: up to 2)")
    b.add_argument("--no-lift", action="store_true", help="skip the lift test")
    b.add_argument("--sigma", type=float, default=None,
                   help="plan with this cut-off in standard deviations instead of the model's")
    b.add_argument("--approach-cm", type=float, default=0.0,
                   help="guarded approach: back a planned hand that penetrates the object off "
                        "along its approach axis, at most this far, before closing (default "
                        "0: a grasp in collision fails, as in the thesis)")
    b.add_argument("--json", action="store_true", help="print the row as one JSON object")

    p = sub.add_parser("run", help="run a learnt controller on a simulated robot")
    kind = p.add_subparsers(dest="task", required=True, metavar="TASK")
    r = kind.add_parser(
        "bottle", help="open a bottle with a MOSAIC model (Algorithm 2)",
        description="A KUKA arm with a three-finger hand opens a bottle in a pybullet world: "
                    "reach, turn (MOSAIC at 100 Hz: responsibilities from the forward models, "
                    "the command from the inverse models, plus the compensational torque), "
                    "release; four cycles, then more until the cap lifts. The run is "
                    "published on zenoh; --out records it.")
    r.add_argument("--model", type=Path, required=True, help="model folder (pbdlab train bottle)")
    r.add_argument("--bottle", choices=("b1", "b2", "b3", "b4", "b5", "b6"), required=True,
                   help="bottle to open (b1, b4 trained on; b5, b6 novel)")
    r.add_argument("--tight", action="store_true",
                   help="b4 screwed tight (default: b4 starts loosely screwed, as the thesis "
                        "tested it)")
    r.add_argument("--single-gmm", action="store_true",
                   help="use the model's one-GMM baseline instead of the modules")
    r.add_argument("--max-cycles", type=int, default=10,
                   help="give up after this many cycles (default 10)")
    r.add_argument("--out", type=Path, default=None, help="record the run into this MCAP file")
    r.add_argument("--rrd", type=Path, default=None, help="write a Rerun file of the run")
    r.add_argument("--json", action="store_true", help="print the result as one JSON object")
    r.add_argument("--rig", default="robot1", help="rig name in the key expressions")
    r.add_argument("--seed", type=int, default=0, help="sensor-noise seed (default 0)")
    _add_transport(r)
    r = kind.add_parser(
        "boxes", help="lift a box of a given size or height with a generated motion (§5.3)",
        description="Infers the mixing coefficients for the wanted box from an effects table "
                    "(pbdlab boxes effects; measured now and kept in the model folder if "
                    "none is given), generates the motion and executes it on the two-arm "
                    "robot in pybullet. Success: the box lifted at least 5 cm and held 1 s "
                    "without slipping.")
    r.add_argument("--model", type=Path, required=True, help="model folder (pbdlab train "
                                                               "mimesis)")
    want = r.add_mutually_exclusive_group(required=True)
    want.add_argument("--size", type=float, help="box length between the hands, m")
    want.add_argument("--height", type=float, help="box centre height above the ground, m")
    r.add_argument("--effects", type=Path, default=None,
                   help="effects CSV of the pair (default: MODEL/effects/size.csv or "
                        "height.csv, measured if missing)")
    r.add_argument("--extrapolate", action="store_true",
                   help="allow a box outside the measured range (feasibility not guaranteed)")
    r.add_argument("--rrd", type=Path, default=None, help="write a Rerun file of the run")
    r.add_argument("--seed", type=int, default=0, help="seed of the sampling (default 0)")
    r.add_argument("--json", action="store_true", help="print the result as one JSON object")

    p = sub.add_parser("view", help="show a recording in Rerun, or convert it to .rrd")
    p.add_argument("file", type=Path, help="MCAP recording")
    p.add_argument("--out", type=Path, help="write this .rrd instead of opening a viewer")
    p.add_argument("--web-port", type=int, default=None,
                   help="web viewer port when there is no display (default 9090)")
    p.add_argument("--grpc-port", type=int, default=None,
                   help="Rerun gRPC port (default 9876)")
    return parser


def _interrupt(signum: int, frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from services import commands

    handler = getattr(commands, f"cmd_{args.command}")
    signal.signal(signal.SIGTERM, _interrupt)
    try:
        return int(handler(args) or 0)
    except PbdlabError as exc:
        print(f"pbdlab {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"pbdlab {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
