"""The demo's steps: one demonstration end to end, then each skill learnt small and used.

Each step returns what it made; the CLI's ``pbdlab demo`` says it on screen. The sizes are
the demo's, chosen to finish in minutes, and smaller than the README's measured figures:
7 setups × 2 trials for the bottle, 3,000 grasp candidates per object, 5 box demonstrations
per primitive.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learning.errors import PbdlabError
from services.app.progress import Progress, silent

__all__ = ["BOTTLE_TRIALS", "DATA", "MODELS", "BoxStep", "BottleStep", "DemonstrationStep",
           "GRASP_CANDIDATES", "GRASP_COMPONENTS", "GRASP_POSES", "GraspStep", "boxes_step",
           "bottle_step", "demonstration_step", "grasp_step"]

BOTTLE_TRIALS = 2  # trials per setup of Table 4.1 (the thesis and the README use 3)
GRASP_POSES = 10  # starting poses planned and executed per object
GRASP_CANDIDATES = 3000  # lattice poses per object for the demo's small models
# The demo's planning-success scan (pbdlab train grasp scans 10–55 Gaussians on 200 poses).
GRASP_COMPONENTS = (10, 20, 40)
GRASP_VALIDATION_QUERIES = 100
BOX_TRIALS = 5  # demonstrations per primitive, as the thesis
MODELS = "models"  # OUT/models: every model folder the demo trains, as pbdlab serve reads
DATA = "data"  # OUT/data: the grasp dataset the demo's training job reads


@dataclass(frozen=True)
class DemonstrationStep:
    raw: Path
    raw_rrd: Path
    aligned: Path
    report_path: Path
    report: dict[str, Any]
    aligned_rrd: Path
    collect_lines: list[str]
    summary: list[str]


def recording_summary(raw: Path) -> list[str]:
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


def demonstration_step(out: Path, setup: str, trial: int, seed: int, speed: float
                       ) -> DemonstrationStep:
    """One demonstration through the rig and the recorder, aligned, both as Rerun files."""
    from dashboards import view
    from services.app.align import align_file, session_name
    from services.app.collect import CollectConfig, collect_dataset

    got = collect_dataset(CollectConfig(out=out, setups=(setup,), trials=1, speed=speed,
                                        seed=seed, first_trial=trial))
    if not got.ok:
        raise PbdlabError("; ".join(got.lines()))
    raw = got.files[0]
    rrd = raw.with_suffix("").with_suffix(".rrd")
    view.mcap_to_rrd(raw, rrd)
    name = session_name(raw)
    aligned, report = raw.with_name(f"{name}.aligned.mcap"), raw.with_name(f"{name}.alignment.json")
    done = align_file(raw, aligned, report)
    if done.error is not None or done.report is None:
        raise PbdlabError(str(done.error))
    aligned_rrd = raw.with_name(f"{name}.aligned.rrd")
    view.mcap_to_rrd(aligned, aligned_rrd)
    return DemonstrationStep(raw, rrd, aligned, report, done.report, aligned_rrd, got.lines(),
                             recording_summary(raw))


@dataclass(frozen=True)
class BottleStep:
    report: dict[str, Any]
    model: Path
    bottle: str
    result: Any  # services.controller.bottle.RunResult
    rrd: Path


def bottle_step(out: Path, seed: int, progress: Progress = silent,
                on_cycle: Any = None) -> BottleStep:
    """Learn the bottle skill from 7 setups × 2 trials and open b6, a bottle never seen."""
    from services.app.align import align_dataset
    from services.app.bottle import RunRequest, TrainBottleRequest, run_bottle, train_bottle
    from services.app.collect import CollectConfig, collect_dataset
    from services.transport import TransportConfig, free_loopback_endpoint

    raw, aligned, model = out / "training", out / "training-aligned", out / MODELS / "bottle"
    collected = collect_dataset(CollectConfig(out=raw, trials=BOTTLE_TRIALS, speed=0.0,
                                              seed=seed))
    if not collected.ok:
        raise PbdlabError(collected.lines()[-1])
    progress(collected.lines()[-1])
    done = align_dataset(raw, aligned, jobs=2)
    if not done.ok:
        raise PbdlabError(done.lines()[-1])
    progress(done.lines()[-1])
    trained = train_bottle(TrainBottleRequest(aligned, model), progress)
    bottle = "b6"
    rrd = out / f"robot_{bottle}.rrd"
    transport = TransportConfig(listen=(free_loopback_endpoint(),))
    result = run_bottle(RunRequest(model=model, bottle=bottle, rrd=rrd, transport=transport),
                        on_cycle=on_cycle)
    return BottleStep(trained.report, model, bottle, result, rrd)


@dataclass(frozen=True)
class GraspOutcome:
    label: str
    row: dict[str, Any] | None  # the bench row; None when the model could not be built
    note: str  # how the model was made, or why it was not


@dataclass(frozen=True)
class GraspStep:
    outcomes: list[GraspOutcome]


def _small_grasp_model(spec: Any, seed: int, out: Path | None = None, name: str = ""
                       ) -> tuple[Any, str]:
    """A small grasp model of ``spec``; with ``out``, also written as OUT/models/NAME (and
    its dataset as OUT/data/NAME.grasps), so the service can serve it and train on it."""
    from learning.grasp import GraspModel
    from services.sim.grasp.data import generate, write_dataset
    from services.trainer.artifact import file_sha256
    from services.trainer.grasp import fit_grasp

    ds = generate(spec, GRASP_CANDIDATES, seed=seed, jobs=2)
    if ds.n_kept < 20:
        return None, (f"{ds.n_kept} force-closure grasps of {GRASP_CANDIDATES}, too few for "
                      f"a model")
    trained_on = []
    if out is not None:
        data = out / DATA / f"{name}.grasps"
        write_dataset(data, ds)
        arrays = data / "arrays.npz"
        trained_on = [{"file": str(arrays), "sha256": file_sha256(arrays)}]
    fitted = fit_grasp(ds, trained_on, seed=seed, components=GRASP_COMPONENTS,
                       queries=GRASP_VALIDATION_QUERIES)
    if out is not None:
        fitted.write(out / MODELS / name)
    model = GraspModel.from_arrays(fitted.arrays)
    chosen = fitted.report["selection"]["chosen"]
    return model, (f"{ds.n_kept} force-closure grasps in {ds.elapsed_s:.0f} s, "
                   f"{model.n_components_} Gaussians at {model.sigma:g} σ chosen by planning "
                   f"success ({chosen['force_closure_rate']:.0%} of "
                   f"{GRASP_VALIDATION_QUERIES} validation plans)")


def grasp_step(seed: int, progress: Progress = silent, out: Path | None = None) -> GraspStep:
    """Small grasp models trained now; grasps planned and executed on the familiar cylinder
    and on the novel spray flask built from its box primitives with no retraining. With
    ``out`` the cylinder's model is written to OUT/models too."""
    from learning.superquadric import parse_compound
    from services.app.grasp import combine
    from services.sim.grasp.catalogue import FAMILIAR, PRIMITIVES, compound_path
    from services.sim.grasp.execute import bench_plans
    from services.sim.grasp.world import compound_spec

    outcomes = []
    cylinder, note = _small_grasp_model(FAMILIAR["cylinder"], seed, out, "cylinder")
    progress(f"familiar cylinder (4 × 15 cm): {note}")
    row = (bench_plans(FAMILIAR["cylinder"], cylinder, GRASP_POSES, seed=seed, jobs=2)
           if cylinder is not None else None)
    outcomes.append(GraspOutcome("cylinder", row, note))
    doc = json.loads(compound_path("spray_flask").read_text())
    prims = parse_compound(doc)
    models = {}
    for name in sorted({p.name for p in prims}):
        m, note = _small_grasp_model(PRIMITIVES[name], seed)
        progress(f"primitive {name}: {note}")
        if m is not None:
            models[name] = m
    label = "novel spray flask (3 boxes, primitives combined, no retraining)"
    if len(models) == len({p.name for p in prims}):
        combined = combine(doc, models, "spray_flask")
        outcomes.append(GraspOutcome(label, bench_plans(compound_spec(doc), combined,
                                                        GRASP_POSES, seed=seed, jobs=2),
                                     "combined from its primitives"))
    else:
        outcomes.append(GraspOutcome(label, None, "a primitive had too few grasps"))
    return GraspStep(outcomes)


@dataclass(frozen=True)
class BoxStep:
    report: dict[str, Any]
    intercept: float
    slope: float
    target_cm: float
    coefficients: dict[str, float]
    lift: dict[str, Any]
    rrd: Path


def boxes_step(out: Path, seed: int, progress: Progress = silent) -> BoxStep:
    """Record the smallest and biggest box grasps, learn them, measure the size effects and
    lift a box size between the measured mixtures, never demonstrated."""
    from services.app.boxes import infer, lift_box, measure_effects
    from services.app.collect import CollectConfig, collect_dataset
    from services.app.store import DEFAULT_STORE
    from services.trainer.boxes import train_boxes

    raw, model_dir = out / "boxes", out / MODELS / "boxes"
    got = collect_dataset(CollectConfig(out=raw, setups=("box_small", "box_big"),
                                        trials=BOX_TRIALS, speed=0.0, seed=seed))
    if not got.ok:
        raise PbdlabError(got.lines()[-1])
    progress(got.lines()[-1])
    rep = train_boxes(raw, model_dir, seed=seed, cross_validate=False, progress=progress)
    model = DEFAULT_STORE.load(model_dir, "boxes")
    table, _ = measure_effects(model, ("small", "big"), "size", seed=seed, progress=progress)
    lifted = table.effect[np.isfinite(table.effect)]
    if len(lifted) < 2:
        raise PbdlabError("fewer than two mixtures lifted a box: no regression, no new box")
    # between the measured mixtures, not on one of them
    target_cm = float(np.round(lifted.min() + 0.35 * (lifted.max() - lifted.min()), 1))
    coeffs, reg = infer(table, target_cm)
    rrd = out / "robot_box.rrd"
    res = lift_box(model, table, "size", target_cm / 100.0, seed=seed, rrd=rrd)
    return BoxStep(rep, reg.intercept, reg.slope, target_cm, coeffs, res, rrd)
