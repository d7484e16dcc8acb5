"""What each ``pbdlab`` subcommand does; argument parsing lives in services.cli."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from learning.errors import PbdlabError
from recorder.capture import Capture, CaptureConfig, CaptureStatus
from services.controller.bottle import CycleResult
from services.transport import DEFAULT_HUB, TransportConfig, open_session


def _err(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _devices(text: str) -> tuple[str, ...]:
    return tuple(d for d in text.split(",") if d and d != "none")


def cmd_sensors(args: argparse.Namespace) -> int:
    from services.sensors.rig import DeviceNode, RigConfig, run_rig
    from services.sim.setups import setup_devices

    with open_session(_transport(args)) as session:
        if args.device == "rig":
            here = (setup_devices(args.setup) if args.devices is None
                    else _devices(args.devices))
            cfg = RigConfig(setup=args.setup, trial=args.trial, seed=args.seed,
                            speed=args.speed, rig=args.rig, devices=here,
                            external=_devices(args.external),
                            wait_subscribers_s=args.wait_subscribers)
            result = run_rig(session, cfg, status=_err)
            print(json.dumps({"session_id": result.plan.session_id,
                              "published": result.published,
                              "wall_s": round(result.wall_s, 3)}))
        else:
            node = DeviceNode(session, args.device, rig=args.rig,
                              wait_subscribers_s=args.wait_subscribers)
            node.run(args.sessions, status=_err)
    return 0


def _transport(args: argparse.Namespace) -> TransportConfig:
    return TransportConfig(tuple(args.connect), tuple(args.listen), args.zenoh_config)


def status_line(st: CaptureStatus) -> str:
    return (f"{st.elapsed_s:7.1f} s  {st.messages:9d} msgs  {st.rate_hz:9.0f} msg/s  "
            f"{len(st.streams)} channels  gaps {st.gaps}  quarantined {st.quarantined}  "
            f"queued {st.queued}")


def summary_lines(path: Path, st: CaptureStatus) -> list[str]:
    lines = [f"recorded {st.messages} messages on {len(st.streams)} channels into {path} "
             f"in {st.elapsed_s:.1f} s"]
    for s in sorted(st.streams, key=lambda s: s.key):
        lines.append(f"  {s.key:32s} {s.schema:24s} {s.messages:8d} msgs  gaps {s.gaps}"
                     + (f"  quarantined {s.quarantined}" if s.quarantined else ""))
    missing = st.missing()
    if missing:
        lines.append(f"  MISSING versus what the publishers announced: {missing}")
    elif st.expected:
        lines.append("  every sample the publishers announced is in the file")
    return lines


def cmd_record(args: argparse.Namespace) -> int:
    if args.duration is None and not args.until_stop:
        _err("recording until interrupted (Ctrl-C); --duration S or --until-stop to end itself")
    cfg = CaptureConfig(out=args.out, keys=args.keys, duration_s=args.duration,
                        until_stop=args.until_stop)
    tty = sys.stderr.isatty()
    transport = _transport(args)
    if not (args.connect or args.listen or args.zenoh_config):
        transport = TransportConfig(listen=(DEFAULT_HUB,))  # the recorder is the hub
    with open_session(transport) as session:
        cap = Capture(session, cfg)
        cap.start()
        _err(f"recording {args.keys} into {args.out}")

        def show(st: CaptureStatus) -> None:
            if not args.quiet:
                _err(("\r" if tty else "") + status_line(st))

        try:
            cap.wait(show)
        except KeyboardInterrupt:
            pass
        final = cap.close()
    for line in summary_lines(args.out, final):
        _err(line)
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    from recorder.recover import recover

    if not args.file.exists():
        raise PbdlabError(f"{args.file} does not exist")
    report = recover(args.file, args.out)
    state = f"cut short ({report.reason})" if report.truncated else "complete"
    _err(f"recovered {report.messages} messages on {report.channels} channels and "
         f"{report.metadata} metadata records from {args.file} ({state}) into {args.out}")
    for s in report.streams:
        _err(f"  {s.key:32s} {s.messages:8d} msgs  gaps {s.gaps}")
    return 0


def cmd_collect(args: argparse.Namespace) -> int:
    from services.collect import CollectConfig, collect_dataset
    from services.sim.boxes.demonstration import BOX_SETUPS

    default = {"setups": BOX_SETUPS} if args.task == "boxes" else {}
    cfg = CollectConfig(out=args.out, trials=args.trials, speed=args.speed, seed=args.seed,
                        **({"setups": args.setups} if args.setups else default))
    result = collect_dataset(cfg)
    for line in result.lines():
        print(line)
    return 0 if result.ok else 1


def cmd_align(args: argparse.Namespace) -> int:
    from recorder.align import AlignParams
    from services.align_files import align_dataset, align_file

    try:
        params = AlignParams(cutoff_hz=args.cutoff_hz, filter_order=args.filter_order,
                             max_gap_samples=args.max_gap_samples,
                             refine_skeleton=not args.no_skeleton_refine)
    except ValueError as exc:
        raise PbdlabError(str(exc)) from None
    if args.source.is_dir():
        from collections.abc import Iterator

        from tqdm import tqdm

        from services.align_files import FileResult

        def progress(it: Iterator[FileResult], total: int) -> Iterator[FileResult]:
            # Each file's line as it is done, above a progress bar (on a terminal).
            with tqdm(total=total, desc="aligning", unit="file", file=sys.stderr,
                      disable=None) as bar:
                for result in it:
                    tqdm.write(result.line(), file=sys.stdout)
                    bar.update()
                    yield result

        dataset = align_dataset(args.source, args.out, params, jobs=max(1, args.jobs),
                                progress=progress)
        print(dataset.lines()[-1])
        return 0 if dataset.ok else 1
    if not args.source.exists():
        raise PbdlabError(f"{args.source}: no such file or folder")
    if args.out.is_dir():
        raise PbdlabError(f"{args.out} is a folder; give the aligned file to write")
    result = align_file(args.source, args.out, args.report, params)
    if result.error is not None:
        raise PbdlabError(result.error)
    print(result.line())
    assert result.report is not None
    for line in align_summary(result.report):
        print(line)
    if args.report is not None:
        print(f"report: {args.report}")
    return 0


def cmd_view(args: argparse.Namespace) -> int:
    from dashboards import view

    if args.out is not None:
        summary = view.mcap_to_rrd(args.file, args.out)
        shown = ", ".join(f"{t} {n}" for t, n in summary.messages.items())
        skipped = (f"; skipped {', '.join(f'{t} {n}' for t, n in summary.skipped.items())}"
                   if summary.skipped else "")
        _err(f"wrote {args.out}: {summary.kind} layout, rig {summary.rig}, messages {shown}"
             f"{skipped}{'; the file was cut short' if summary.truncated else ''}")
        return 0
    import time

    with view.serve(args.file, web_port=args.web_port, grpc_port=args.grpc_port) as live:
        _err(f"viewer: {live.url}  (Ctrl-C to stop)")
        try:
            while True:
                time.sleep(1)
        except KeyboardInterrupt:
            pass
    return 0


def demo_summary(raw: Path) -> list[str]:
    """Per-stream counts of a recording and what the simulator says happened in it."""
    from mcap.reader import make_reader

    with open(raw, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    streams = json.loads(meta["recording_stats"]["streams"])
    lines = [f"  {s['key']:30s} {s['schema']:24s} {s['messages']:7d} msgs, "
             f"{s['gaps']} sequence gaps" for s in streams]
    truth = meta.get("sim_ground_truth", {})
    if truth:
        taps = ", ".join(f"{t:.3f}" for t in json.loads(truth["tap_times_s"]))
        lines.append(f"  taps at {taps} s (world time); cap lifted at "
                     f"{float(truth['lift_time_s']):.2f} s")
        for c in json.loads(truth["cycles"]):
            lines.append(f"  cycle {c['label']}: contact {c['contact_start_s']:.2f}-"
                         f"{c['contact_end_s']:.2f} s, peak torque {c['peak_torque_nm']:.2f} N·m,"
                         f" peak grip {c['peak_grip_n']:.1f} N")
        clocks = json.loads(truth["devices"])
        lines.append("  device clocks: " + ", ".join(
            f"{d} {c['offset_s']:+.3f} s {c['drift_ppm']:+.0f} ppm" for d, c in clocks.items()))
    return lines


def cmd_demo(args: argparse.Namespace) -> int:
    from dashboards import view
    from services.collect import CollectConfig, collect_dataset

    cfg = CollectConfig(out=args.out, setups=(args.setup,), trials=1, speed=args.speed,
                        seed=args.seed, first_trial=args.trial)
    result = collect_dataset(cfg)
    for line in result.lines():
        print(line)
    if not result.ok:
        return 1
    raw = result.files[0]
    for line in demo_summary(raw):
        print(line)
    rrd = raw.with_suffix("").with_suffix(".rrd")
    view.mcap_to_rrd(raw, rrd)
    print(f"Rerun file (raw streams, receive time): {rrd}  (open with: rerun {rrd})")

    from services.align_files import align_file, session_name

    name = session_name(raw)
    aligned = raw.with_name(f"{name}.aligned.mcap")
    report = raw.with_name(f"{name}.alignment.json")
    done = align_file(raw, aligned, report)
    if done.error is not None:
        raise PbdlabError(done.error)
    assert done.report is not None
    print(f"aligned: {aligned} (report {report})")
    for line in align_summary(done.report):
        print(line)
    aligned_rrd = raw.with_name(f"{name}.aligned.rrd")
    view.mcap_to_rrd(aligned, aligned_rrd)
    print(f"Rerun file (aligned channels, cycles marked): {aligned_rrd}  "
          f"(open with: rerun {aligned_rrd})")
    if args.no_robot:
        return 0
    codes = [demo_robot(args), demo_grasps(args), demo_boxes(args)]
    return max(codes)


DEMO_GRASP_POSES = 10  # starting poses planned and executed per object in the demo
DEMO_GRASP_CANDIDATES = 3000  # lattice poses per object for the demo's small models
DEMO_GRASP_SIGMA = 0.25  # the cut-off that planned best in the README's sweep (thesis: 1)


def demo_grasps(args: argparse.Namespace) -> int:
    """Thesis ch. 3 in the demo: small grasp models trained now, a grasp planned in closed
    form and executed for a familiar object and for a novel object made of primitives."""

    from learning.grasp import GraspModel
    from learning.superquadric import CompoundGraspModel, parse_compound
    from services.sim.grasp.catalogue import FAMILIAR, PRIMITIVES, compound_path
    from services.sim.grasp.data import generate
    from services.sim.grasp.execute import bench_plans
    from services.sim.grasp.world import compound_spec

    print(f"\nGrasp planning (thesis ch. 3): SMALL models trained now, {DEMO_GRASP_CANDIDATES} "
          f"lattice poses per object (the README's figures use 20000), cut-off "
          f"{DEMO_GRASP_SIGMA:g} σ; {DEMO_GRASP_POSES} random starting poses each, planned "
          f"in closed form and executed in pybullet (fingers close until contact, then a "
          f"10 cm lift)")

    def small_model(spec: Any, name: str) -> GraspModel | None:
        ds = generate(spec, DEMO_GRASP_CANDIDATES, seed=args.seed, jobs=2)
        if ds.n_kept < 20:
            print(f"  {name}: {ds.n_kept} force-closure grasps of {DEMO_GRASP_CANDIDATES}, "
                  f"too few for a model")
            return None
        X = ds.features()
        k = min(20, ds.n_kept // 10)
        print(f"  {name}: {ds.n_kept} force-closure grasps in {ds.elapsed_s:.0f} s, "
              f"{k} Gaussians")
        return GraspModel(k, sigma=DEMO_GRASP_SIGMA, random_state=args.seed).fit(X)

    def show(label: str, spec: Any, planner: Any) -> None:
        row = bench_plans(spec, planner, DEMO_GRASP_POSES, seed=args.seed, jobs=2)
        n = row["queries"]
        print(f"  {label}: force closure {round(row['force_closure_rate'] * n)}/{n}, lifted "
              f"and held {round(row['lift_rate'] * n)}/{n}, in collision "
              f"{round(row['collision_rate'] * n)}/{n}; planning {row['plan_us_median']:.0f}"
              f" µs median (thesis: 4-22 ms)")

    cylinder = small_model(FAMILIAR["cylinder"], "familiar cylinder (4 × 15 cm)")
    if cylinder is not None:
        show("cylinder", FAMILIAR["cylinder"], cylinder)
    doc = json.loads(compound_path("spray_flask").read_text())
    prims = parse_compound(doc)
    models = {}
    for name in sorted({p.name for p in prims}):
        m = small_model(PRIMITIVES[name], f"primitive {name}")
        if m is not None:
            models[name] = m
    if len(models) == len({p.name for p in prims}):
        combined = CompoundGraspModel(sigma=DEMO_GRASP_SIGMA).fit(prims, models)
        show("novel spray flask (3 boxes, primitives combined, no retraining)",
             compound_spec(doc), combined)
    print("  (these rates fall short of the thesis' 85-100 %; the README has the measured "
          "figures and why)")
    return 0


DEMO_BOX_TRIALS = 5  # demonstrations per primitive, as the thesis


def demo_boxes(args: argparse.Namespace) -> int:
    """Thesis ch. 5 in the demo: box grasps recorded from the Kinect process, the mimesis
    model, its effects on the robot, and a box size no demonstration used."""
    import numpy as np

    from services.collect import CollectConfig, collect_dataset
    from services.mimesis_tasks import infer, lift_box, measure_effects
    from services.trainer.boxes import load_mimesis, train_mimesis

    print(f"\nMotion primitives (thesis ch. 5): grasping the smallest and the biggest box, "
          f"{DEMO_BOX_TRIALS} demonstrations each, seen by the Kinect")
    raw, model_dir = args.out / "boxes", args.out / "mimesis"
    got = collect_dataset(CollectConfig(out=raw, setups=("box_small", "box_big"),
                                      trials=DEMO_BOX_TRIALS, speed=0.0, seed=args.seed))
    print(got.lines()[-1])
    if not got.ok:
        return 1
    rep = train_mimesis(raw, model_dir, seed=args.seed, cross_validate=False,
                        progress=lambda text: print(f"  train: {text}"))
    model = load_mimesis(model_dir)
    print(f"  {rep['n_states']}-state HMMs fitted in {rep['fit_s']:.2f} s")
    table, _ = measure_effects(model, ("small", "big"), "size", seed=args.seed,
                               progress=lambda text: print(f"  effects: {text}"))
    lifted = table.effect[np.isfinite(table.effect)]
    if len(lifted) < 2:
        print("  fewer than two mixtures lifted a box: no regression, no new box")
        return 1
    # between the measured mixtures, not on one of them
    target_cm = float(np.round(lifted.min() + 0.35 * (lifted.max() - lifted.min()), 1))
    coeffs, reg = infer(table, target_cm)
    print(f"  effect = {reg.intercept:.1f} + {reg.slope:.1f}·c(small) cm; a {target_cm:g} cm "
          f"box, never demonstrated, needs small={coeffs['small']:.2f}, "
          f"big={coeffs['big']:.2f}")
    rrd = args.out / "robot_box.rrd"
    res = lift_box(model, table, "size", target_cm / 100.0, seed=args.seed, rrd=rrd)
    verdict = ("lifted and held it" if res["success"] else f"failed ({res['failure']})")
    print(f"  the robot {verdict}: the box rose {100 * res['lifted_m']:.1f} cm")
    print(f"Rerun file (proto-symbols, joint angles, box and palms): {rrd}  "
          f"(open with: rerun {rrd})")
    return 0 if res["success"] else 1


def demo_robot(args: argparse.Namespace) -> int:
    """The demo's second half: learn from a reduced dataset, open a bottle never seen."""
    from services.align_files import align_dataset
    from services.collect import CollectConfig, collect_dataset
    from services.controller.bottle_run import RunRequest, run_request
    from services.trainer.bottle import train_mosaic

    trials = 2
    print(f"\nLearning the skill (thesis ch. 4) from a REDUCED dataset: the 7 setups of "
          f"Table 4.1 × {trials} trials (the thesis, and the README's figures, use 3)")
    raw, aligned, model = args.out / "training", args.out / "training-aligned", args.out / "model"
    collected = collect_dataset(CollectConfig(out=raw, trials=trials, speed=0.0, seed=args.seed))
    print(collected.lines()[-1])
    if not collected.ok:
        return 1
    done = align_dataset(raw, aligned, jobs=2)
    print(done.lines()[-1])
    if not done.ok:
        return 1
    trained = train_mosaic(aligned, model, progress=lambda text: print(f"  train: {text}"))
    print(mosaic_summary(trained.report, model))
    bottle = "b6"
    print(f"\nThe robot opens {bottle}, a glass bottle no demonstration used "
          f"(KUKA iiwa + three-finger hand in pybullet, MOSAIC at 100 Hz):")
    rrd = args.out / f"robot_{bottle}.rrd"

    def show(c: CycleResult) -> None:
        print(f"  cycle {c.index}: {c.ended}, turned {c.turned_rad:.2f} rad, peak torque "
              f"{c.peak_torque_nm:.2f} N·m, dominant {c.dominant}")

    result = run_request(RunRequest(model=model, bottle=bottle, rrd=rrd,
                                    transport=_demo_transport()), on_cycle=show)
    verdict = "the cap came off" if result.opened else "the cap is still on"
    print(f"{bottle}: {verdict} after {len(result.cycles)} cycles, peak torque "
          f"{result.peak_torque:.2f} N·m")
    print(f"Rerun file (robot run: displacement, torque and responsibilities): {rrd}  "
          f"(open with: rerun {rrd})")
    return 0 if result.opened else 1


def _demo_transport() -> TransportConfig:
    from services.transport import free_loopback_endpoint

    return TransportConfig(listen=(free_loopback_endpoint(),))


def align_summary(report: dict[str, object]) -> list[str]:
    """Per-channel clocks and the cycles of an alignment report, one line each."""
    lines = []
    channels = report["channels"]
    assert isinstance(channels, dict)
    for name, c in channels.items():
        if name == report["reference"]:
            lines.append(f"  clock {name:8s} reference: t = 0 at its last tap pulse")
            continue
        drift = f", drift {c['drift_ppm']:+.1f} ppm" if c["drift_ppm"] is not None else ""
        lines.append(f"  clock {name:8s} offset {c['offset_s']:+.6f} s vs {report['reference']}"
                     f"{drift}, tap fit residual {c['residual_s'] * 1e3:.2f} ms ({c['method']})")
    segments = report["segments"]
    assert isinstance(segments, list)
    for seg in segments:
        lines.append(f"  cycle {seg['label']} (phase {seg['phase']}): "
                     f"{seg['start_s']:.2f}-{seg['end_s']:.2f} s after the last tap")
    return lines


def cmd_train(args: argparse.Namespace) -> int:
    if args.model == "grasp":
        return train_grasp_cmd(args)
    if args.model == "boxes":
        from services import mimesis_cmds

        return mimesis_cmds.train(args)
    from tqdm import tqdm

    from services.trainer.bottle import TrainConfig, train_mosaic

    if args.cycles < 1:
        raise PbdlabError(f"--cycles must be ≥ 1, got {args.cycles}")
    if not 0.0 <= args.margin < 10.0:
        raise PbdlabError(f"--margin must be in [0, 10), got {args.margin}")
    cfg = TrainConfig(n_cycles=args.cycles, margin=args.margin, max_gap_s=args.max_gap_s,
                      jobs=max(1, args.jobs), seed=args.seed)
    stages = 8  # read, DTW, clustering, three modules and the baseline (typ.), writing
    with tqdm(total=stages, desc="training", unit="stage", file=sys.stderr,
              disable=None) as bar:
        def tick(text: str) -> None:
            bar.set_postfix_str(text)
            if bar.n < bar.total:
                bar.update()

        result = train_mosaic(args.dataset, args.out, cfg, progress=tick)
    print(mosaic_summary(result.report, args.out))
    return 0


def mosaic_summary(report: dict[str, object], out: Path) -> str:
    """The clustering and the modules, as lines for the terminal."""
    th = report["threshold_derivation"]
    assert isinstance(th, dict)
    lines = [f"{report['n_cycles']} cycles; threshold {report['threshold']:.4f} = largest "
             f"same-setup same-cycle distance {th['largest_within_group']:.4f} "
             f"({th['group']['setup']} cycle {th['group']['cycle']}) × {1 + th['margin']:.2f}",
             f"{len(report['clusters'])} clusters after {report['merge_levels']} levels of "  # type: ignore[arg-type]
             f"merging (scipy average linkage at the same threshold "
             f"{'agrees' if report['scipy_agrees'] else 'differs'}):"]
    modules = report["modules"]
    assert isinstance(modules, dict)
    clusters = report["clusters"]
    assert isinstance(clusters, list)
    for k, labels in enumerate(clusters):
        m = modules[f"cluster{k + 1}"]
        lines.append(f"  cluster {k + 1}: {m['cycles']} cycles, forward K={m['forward_components']}"
                     f", inverse K={m['inverse_components']}: {' '.join(labels)}")
    lines.append(f"model: {out} (report in {out / 'report'})")
    return "\n".join(lines)


def cmd_boxes(args: argparse.Namespace) -> int:
    from services import mimesis_cmds

    return mimesis_cmds.mimesis(args)


def cmd_run(args: argparse.Namespace) -> int:
    if args.task == "boxes":
        from services import mimesis_cmds

        return mimesis_cmds.run_boxes(args)
    from services.controller.bottle_run import RunRequest, run_request

    if args.max_cycles < 1:
        raise PbdlabError(f"--max-cycles must be ≥ 1, got {args.max_cycles}")
    req = RunRequest(model=args.model, bottle=args.bottle, tight=args.tight,
                     single=args.single_gmm, max_cycles=args.max_cycles, out=args.out,
                     rrd=args.rrd, rig=args.rig, seed=args.seed, transport=_transport(args))

    def show(c: CycleResult) -> None:
        if not args.json:
            _err(f"  cycle {c.index}: {c.ended}, turned {c.turned_rad:.2f} rad (cap "
                 f"{c.cap_turned_rad:.2f}), peak torque {c.peak_torque_nm:.2f} N·m, peak grip "
                 f"{c.peak_grip_n:.1f} N, dominant {c.dominant}")

    if not args.json:
        kind = "one GMM over all data" if args.single_gmm else "MOSAIC modules"
        state = " (loosely screwed)" if req.loose else ""
        _err(f"opening {args.bottle}{state} with {kind} from {args.model}")
    result = run_request(req, on_cycle=show)
    if args.json:
        print(json.dumps(result.to_json()))
    else:
        verdict = "cap came off" if result.opened else "cap still on"
        if result.outside:
            verdict += " — stopped: the readings are outside what the model learnt"
        print(f"{args.bottle}: {verdict} after {len(result.cycles)} cycles; peak torque "
              f"{result.peak_torque:.2f} N·m; dominant modules by cycle: "
              f"{', '.join(result.dominant_modules)}")
        for path, what in ((args.out, "recording"), (args.rrd, "Rerun file")):
            if path is not None:
                print(f"{what}: {path}")
    return 0 if result.opened else 1


def train_grasp_cmd(args: argparse.Namespace) -> int:
    from services.trainer.grasp import train_grasp

    if args.components is not None and args.components < 1:
        raise PbdlabError(f"--components must be ≥ 1, got {args.components}")
    report = train_grasp(args.data, args.out, seed=args.seed, n_components=args.components,
                         sigma=args.sigma, progress=_err)
    sel = report.get("selection")
    cv = "" if sel is None else (f"; 5-fold CV best K={sel['cv_best']} "
                                 f"({'agrees' if sel['cv_agrees'] else 'differs'})")
    print(f"{report['object_name']}: {report['training_size']} grasps, "
          f"{report['components']} Gaussians{cv}; training mean ε "
          f"{report['training_quality_mean']:.4f}; model: {args.out}")
    return 0


def _grasp_spec(args: argparse.Namespace) -> object:
    from services.sim.grasp.catalogue import COMPOUNDS, compound_path, object_spec
    from services.sim.grasp.world import ObjectSpec

    try:
        if args.object is not None:
            return object_spec(args.object)
        if args.superquadric is not None:
            v = [float(x) for x in args.superquadric.split(",")]
            if len(v) != 5 or not all(x > 0 for x in v):
                raise ValueError(f"--superquadric {args.superquadric!r}: expected five positive "
                                 f"numbers a1,a2,a3,e1,e2")
            return ObjectSpec("superquadric", tuple(v[:3]), exponents=(v[3], v[4]))
        from services.sim.grasp.world import compound_spec

        path = compound_path(args.compound) if args.compound in COMPOUNDS else Path(
            args.compound)
        return compound_spec(path)
    except (ValueError, OSError) as exc:
        raise PbdlabError(str(exc)) from None


def cmd_sim(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from services.sim.grasp.data import generate, write_dataset

    if args.n < 1:
        raise PbdlabError(f"--n must be ≥ 1, got {args.n}")
    spec = _grasp_spec(args)
    with tqdm(total=args.n, desc="grasps", unit="pose", file=sys.stderr, disable=None) as bar:
        def progress(done: int, total: int) -> None:
            bar.update(done - bar.n)

        ds = generate(spec, args.n, seed=args.seed, jobs=max(1, args.jobs),  # type: ignore[arg-type]
                      progress=progress)
    write_dataset(args.out, ds)
    print(f"{ds.spec.name}: {ds.n_kept} force-closure grasps of {ds.n_tried} poses tried "
          f"({ds.n_collision} in collision) in {ds.elapsed_s:.1f} s: {ds.kept_per_s:.1f} "
          f"feasible grasps/s (the thesis: 1 per 5 s); dataset: {args.out}")
    return 0 if ds.n_kept else 1


def cmd_plan(args: argparse.Namespace) -> int:
    import time

    from learning.grasp import pose_to_q
    from services.trainer.grasp import load_grasp_model, parse_pose, plan_json

    position, quat = parse_pose(args.pose)
    q = pose_to_q(position, quat)
    planner: Any
    if args.model is not None:
        planner = load_grasp_model(args.model).model
        extra: dict[str, object] = {"model": str(args.model)}
    else:
        planner, extra = _compound_planner(args.object, args.primitives)
    planner.plan(q)  # the first call pays for imports and caches; time a warm one
    t0 = time.perf_counter_ns()
    plan = planner.plan(q)
    elapsed_us = (time.perf_counter_ns() - t0) / 1e3
    for key in ("primitive", "l", "feasible"):
        if hasattr(plan, key):
            value = getattr(plan, key)
            extra[key] = bool(value) if key == "feasible" else (
                float(value) if key == "l" else int(value))
    print(json.dumps(plan_json(plan, elapsed_us, extra)))
    return 0


def _compound_planner(path: Path, primitives: Path | None) -> tuple[Any, dict[str, object]]:
    from learning.superquadric import CompoundGraspModel, parse_compound
    from services.trainer.grasp import load_grasp_model

    if primitives is None:
        raise PbdlabError("--object needs --primitives DIR (a model folder per primitive)")
    try:
        prims = parse_compound(json.loads(Path(path).read_text()))
    except OSError as exc:
        raise PbdlabError(f"{path}: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise PbdlabError(f"{path}: {exc}") from None
    models = {}
    for name in sorted({p.name for p in prims}):
        folder = primitives / name
        if not folder.is_dir():
            raise PbdlabError(f"{folder}: no model for primitive {name!r} (train it with "
                              f"pbdlab train grasp)")
        models[name] = load_grasp_model(folder).model
    planner = CompoundGraspModel().fit(prims, models)
    return planner, {"object": str(path), "primitives": len(prims)}


def cmd_bench(args: argparse.Namespace) -> int:
    from services.sim.grasp.execute import bench_plans
    from services.sim.grasp.world import GraspWorldConfig, ObjectSpec
    from services.trainer.grasp import load_grasp_model

    if args.queries < 1:
        raise PbdlabError(f"--queries must be ≥ 1, got {args.queries}")
    if args.sigma is not None and not args.sigma > 0:
        raise PbdlabError(f"--sigma must be > 0, got {args.sigma}")
    if not 0.0 <= args.approach_cm <= 20.0:
        raise PbdlabError(f"--approach-cm must be in [0, 20], got {args.approach_cm}")
    loaded = load_grasp_model(args.model)
    if args.sigma is not None:
        loaded.model.sigma = args.sigma
    metrics = loaded.manifest.get("metrics", {})
    spec = ObjectSpec.from_dict(loaded.object_spec)
    row = bench_plans(spec, loaded.model, args.queries, seed=args.seed, jobs=max(1, args.jobs),
                      lift=not args.no_lift, training_size=metrics.get("training_size"),
                      training_epsilon_mean=metrics.get("training_quality_mean"),
                      config=GraspWorldConfig(approach_m=args.approach_cm / 100.0))
    row["sigma"] = float(loaded.model.sigma)
    if args.json:
        print(json.dumps(row))
        return 0
    print("\n".join(grasp_row_lines(row)))
    return 0


def grasp_row_lines(row: dict[str, Any]) -> list[str]:
    """A bench row in the layout of thesis Table 3.1 (one line per row of the table)."""
    def pct(x: float | None) -> str:
        return "—" if x is None else f"{100 * x:.1f} %"

    return [f"object: {row['object']} ({row['queries']} starting poses, "
            f"{pct(row['projected_rate'])} projected)",
            f"  Number of training data          {row['training_size']}",
            f"  Average grasp quality (train)    {row['training_epsilon_mean']:.4f}",
            f"  Number of Gaussians              {row['components']} "
            f"(cut-off {row.get('sigma', 1.0):g} σ)",
            f"  Force-closure grasp found        {pct(row['force_closure_rate'])}"
            + (f" ({pct(row['force_closure_rate_as_planned'])} without the guarded "
               f"approach of {100 * row['approach_m']:g} cm)" if row.get("approach_m") else ""),
            f"  Lifted 10 cm and held 1 s        {pct(row['lift_rate'])}",
            f"  Average grasp quality (result)   {row['result_epsilon_mean']:.4f}",
            f"  Mean of computation time         {row['plan_us_mean'] / 1e3:.4f} ms "
            f"(median {row['plan_us_median']:.1f} µs, p99 {row['plan_us_p99']:.1f} µs)",
            f"  Variance                         {row['plan_us_var'] / 1e6:.6f} ms²"]
