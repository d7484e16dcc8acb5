"""The parts of a golden run: what each kind of raw file and each model gives, as metrics.

:func:`run_pipeline` replays every raw file through zenoh into the recorder
(:func:`services.app.replay.rerecord`) and, by kind of file and the models given, produces
the metrics :mod:`services.app.regress` records and checks (see there for the list). Each
part catches its own :class:`~learning.errors.PbdlabError`, so that one failing stage says
why its metrics are missing while the rest still run.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from learning.errors import PbdlabError
from recorder.alignment import AlignParams
from services.app.golden import GoldenError, Metric
from services.app.progress import Progress

__all__ = ["BOX_TRIAL", "KINDS", "RUN", "TRIAL", "Outputs", "Raw", "cycle_modules",
           "default_mixtures", "grasp_poses", "kind_of", "recording_metric", "run_pipeline"]

KINDS = ("bottle", "grasp", "boxes")
TRIAL, RUN, BOX_TRIAL = "bottle-trial", "robot-run", "box-trial"


# ------------------------------------------------------------------------------- inputs


def grasp_poses(n: int, seed: int) -> dict[str, Any]:
    """``n`` starting hand poses, seeded: positions 3–20 cm from the object's centre along
    uniformly random directions (m), uniformly random orientations (wxyz)."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    pos = u * rng.uniform(0.03, 0.20, size=(n, 1))
    quat = Rotation.random(n, random_state=rng).as_quat()[:, [3, 0, 1, 2]]
    return {"seed": seed, "position_m": pos.tolist(), "quaternion_wxyz": quat.tolist()}


def default_mixtures(primitives: Sequence[str]) -> list[dict[str, float]]:
    p = list(primitives)
    mixes = [{name: 1.0} for name in p]
    if len(p) >= 2:
        mixes.append({p[0]: 0.5, p[1]: 0.5})
    if len(p) >= 4:
        mixes.append({p[-2]: 0.5, p[-1]: 0.5})
    return mixes


def _mix_name(mix: Mapping[str, float]) -> str:
    return ",".join(f"{k}={v:g}" for k, v in mix.items())


def _params_metric(params: AlignParams) -> Metric:
    names = [f.name for f in fields(params)]
    return Metric.table("align/params", "align.params", ["value"],
                        [[repr(getattr(params, n))] for n in names], rows=names)


# ----------------------------------------------------------------------------- the parts


@dataclass
class Outputs:
    """What one run of the pipeline produced: metrics by id, and why others are missing
    (by id prefix)."""

    metrics: dict[str, Metric] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)

    def add(self, m: Metric) -> None:
        self.metrics[m.id] = m

    def why_missing(self, metric_id: str) -> str:
        best = max((p for p in self.errors if metric_id.startswith(p)), key=len, default=None)
        return self.errors[best] if best is not None else "not produced by this run"

    @contextmanager
    def stage(self, prefix: str) -> Iterator[None]:
        try:
            yield
        except PbdlabError as exc:
            self.errors[prefix] = str(exc)


def kind_of(path: Path) -> str:
    from recorder.reading import scan_file

    topics = {c.topic for c in scan_file(path).channels.values()}
    if any(t.endswith("/robot/state") for t in topics):
        return RUN
    if any(t.endswith("/ft/wrench") for t in topics):
        return TRIAL
    if any(t.endswith("/kinect/skeleton") for t in topics):
        return BOX_TRIAL
    raise GoldenError(f"{path}: neither a bottle trial, a box trial nor a robot run (no "
                      f"ft/wrench, kinect/skeleton or robot/state channel)")


def recording_metric(name: str, original: Path, copy: Path | None) -> Metric:
    """Per channel of ``original``: messages, and the first difference of ``copy`` (sequence
    number or payload, message by message; "" where they are the same). With ``copy`` None,
    what the golden stores: the original's counts and no difference."""
    from recorder.reading import scan_file

    a = scan_file(original)
    b = scan_file(copy) if copy is not None else a
    first_ns = min((int(m.log_time.min()) for m in a.messages.values() if len(m.log_time)),
                   default=0)

    def by_topic(scan: Any) -> dict[str, list[tuple[int, bytes]]]:
        out: dict[str, list[tuple[int, bytes]]] = {}
        for cid, ch in scan.channels.items():
            m = scan.messages.get(cid)
            rows = out.setdefault(ch.topic, [])
            if m is not None:
                rows += [(int(s), scan.data[o:o + n]) for s, o, n in
                         zip(m.sequence.tolist(), m.offset.tolist(), m.length.tolist(),
                             strict=True)]
        return out

    def times(scan: Any, topic: str) -> list[int]:
        return [int(t) for cid, ch in scan.channels.items() if ch.topic == topic
                for t in (scan.messages[cid].log_time.tolist() if cid in scan.messages else [])]

    ma, mb = by_topic(a), by_topic(b)
    rows, values = [], []
    for topic in list(ma) + [t for t in mb if t not in ma]:
        xa, xb = ma.get(topic, []), mb.get(topic, [])
        diff = ""
        for i, (p, q) in enumerate(zip(xa, xb, strict=False)):
            if p != q:
                what = "sequence number" if p[0] != q[0] else "payload"
                t = (times(a, topic)[i] - first_ns) / 1e9
                diff = f"message {i} ({t:+.3f} s into the original): {what} differs"
                break
        if not diff and len(xa) != len(xb):
            diff = (f"{len(xb)} messages, the original has {len(xa)}" if topic in ma
                    else f"{len(xb)} messages on a channel the original does not have")
        rows.append(topic)
        values.append([len(xb), diff])
    return Metric.table(f"{name}/recording", "recording.messages", ["messages", "difference"],
                        values, rows=rows, source=original.name)


def _align_metrics(name: str, source: str, report: dict[str, Any]) -> list[Metric]:
    chans = [c for c in report["channels"] if c != report["reference"]]
    ch = report["channels"]
    segs = report["segments"]
    return [
        Metric.table(f"{name}/align/offset_s", "align.offset_s", ["offset_s"],
                     [[ch[c]["offset_s"]] for c in chans], rows=chans, unit="s",
                     source=source),
        Metric.table(f"{name}/align/drift_ppm", "align.drift_ppm", ["drift_ppm"],
                     [[ch[c]["drift_ppm"]] for c in chans], rows=chans, unit="ppm",
                     source=source),
        Metric.table(f"{name}/align/segments", "align.segments",
                     ["phase", "start_s", "end_s"],
                     [[s["phase"], s["start_s"], s["end_s"]] for s in segs],
                     rows=[s["label"] for s in segs], unit="s", source=source),
    ]


def _cycles(aligned: Path, n: int) -> list[Any]:
    from services.trainer.bottle_dataset import load_cycles

    return load_cycles(aligned.parent, n_cycles=n, min_setups=1).cycles


def _cycles_metric(name: str, source: str, cycles: Sequence[Any]) -> Metric:
    rows = [c.label for c in cycles for _ in range(len(c.data))]
    t = np.concatenate([c.start_s + np.arange(len(c.data)) / 100.0 for c in cycles]) \
        if cycles else np.zeros(0)
    data = np.vstack([c.data for c in cycles]) if cycles else np.zeros((0, 3))
    return Metric.table(f"{name}/align/cycles", "align.cycles",
                        ["s_rad", "torque_nm", "grip_n"], data, rows=rows, t_s=t,
                        source=source)


def cycle_modules(controller: Any, cycles: Sequence[np.ndarray]) -> tuple[list[str], np.ndarray]:
    """Each cycle's module, and the mean forward log-likelihood per tick (nats) under each.

    A bottle model's modules are told apart by their forward models (Eq. 4.4: a module's
    responsibility is its normalised forward likelihood). Over a whole cycle of independent
    ticks with equal priors, the module with the largest posterior is the one with the
    largest summed forward log-likelihood, Σ_t ln p(η_t | Ω_F^k): Eq. 4.4 taken over the
    cycle, unfiltered, in each module's own layout and as the controller weighs it (a model
    fitted on the angle's increments: the grip marginalised out). Returns (names (n,),
    loglik (n, K)).
    """
    from learning.mosaic import task_log_likelihood

    def loglik(m: Any, cycle: np.ndarray) -> float:
        rows = m.forward_rows(cycle)
        ll = (task_log_likelihood(m.forward, rows) if m.forward_increments
              else m.forward.log_likelihood(rows))
        return float(np.mean(ll))

    modules = controller.modules_
    ll = np.array([[loglik(m, c) for m in modules]
                   for c in cycles]).reshape(len(cycles), len(modules))
    names = [modules[int(k)].name for k in np.argmax(ll, axis=1)] if len(cycles) else []
    return names, ll


def _bottle_cycle_metrics(name: str, source: str, model: Any,
                          cycles: Sequence[Any]) -> list[Metric]:
    names, ll = cycle_modules(model.controller, [c.data for c in cycles])
    labels = [c.label for c in cycles]
    return [
        Metric.table(f"{name}/bottle/clusters", "bottle.clusters", ["module"],
                     [[n] for n in names], rows=labels, source=source),
        Metric.table(f"{name}/bottle/loglik", "bottle.loglik",
                     list(model.controller.names_), ll, rows=labels, unit="nats",
                     source=source),
    ]


def _run_metrics(name: str, source: str, recording: Path, model: Any) -> list[Metric]:
    from services.controller.replay import replay_run

    r = replay_run(recording, model)
    turns = [f"turn {int(k)}" for k in r.turn]
    return [
        Metric.table(f"{name}/bottle/commands", "run.commands", ["torque_nm", "grip_n"],
                     r.command, rows=turns, t_s=r.t_s, source=source),
        Metric.table(f"{name}/bottle/responsibilities", "run.responsibilities",
                     list(r.module_names), r.responsibilities, rows=turns, t_s=r.t_s,
                     source=source),
    ]


def _recognition_metrics(name: str, source: str, recording: Path, model: Any) -> list[Metric]:
    from services.app.boxes import recognize_file

    r = recognize_file(model, recording)
    labels = sorted(r["distances"])
    return [
        Metric.table(f"{name}/boxes/recognized", "boxes.recognized", ["label"],
                     [[r["recognized"]]], source=source),
        Metric.table(f"{name}/boxes/distances", "boxes.distances", ["distance"],
                     [[r["distances"][k]] for k in labels], rows=labels, source=source),
    ]


def _grasp_metrics(model_path: Path, poses: Mapping[str, Any], store: Any) -> list[Metric]:
    from services.app.grasp import PlanGraspRequest, plan_grasp

    plans, comps, rows = [], [], []
    fingers: list[str] = []
    for i, (p, q) in enumerate(zip(poses["position_m"], poses["quaternion_wxyz"],
                                   strict=True)):
        g = plan_grasp(PlanGraspRequest(tuple(p), tuple(q), model=model_path), store)
        fingers = g.finger_joint_names
        plans.append([*g.position_m, *g.quaternion_wxyz, *g.finger_joints_rad, g.membership,
                      g.mahalanobis])
        comps.append([g.component, g.projected])
        rows.append(f"pose {i}")
    cols = ["x_m", "y_m", "z_m", "qw", "qx", "qy", "qz", *[f"{f}_rad" for f in fingers],
            "membership", "mahalanobis"]
    return [Metric.table("grasp/plans", "grasp.plans", cols, plans, rows=rows),
            Metric.table("grasp/components", "grasp.components", ["component", "projected"],
                         comps, rows=rows)]


def _motion_metrics(model: Any, mixtures: Sequence[Mapping[str, float]],
                    seed: int) -> list[Metric]:
    from learning.arm_angles import ANGLE_NAMES
    from services.app.boxes import generate_mixture

    out = []
    for mix in mixtures:
        g = generate_mixture(model, mix, seed=seed).motion
        out.append(Metric.table(f"boxes/motion/{_mix_name(mix)}", "boxes.motions",
                                [f"{a}_rad" for a in ANGLE_NAMES], g.angles, t_s=g.t_s))
    return out


@dataclass(frozen=True)
class Raw:
    name: str
    path: Path
    kind: str


def run_pipeline(raws: Sequence[Raw], models: Mapping[str, Path], inputs: Mapping[str, Any],
                  params: AlignParams, work: Path, progress: Progress) -> Outputs:
    from services.app.align import align_file
    from services.app.replay import rerecord
    from services.app.store import ModelStore

    out = Outputs()
    store = ModelStore()  # private: a model replaced on disk is loaded again
    loaded: dict[str, Any] = {}
    for kind, path in models.items():  # a model that does not load is bad input
        loaded[kind] = store.load(path, kind)
    if any(r.kind == TRIAL for r in raws):
        out.add(_params_metric(params))
    total = len(raws) + len(models)
    for i, raw in enumerate(raws):
        name, src = raw.name, raw.path.name
        folder = work / name
        folder.mkdir(parents=True, exist_ok=True)
        copy = folder / f"{name}.raw.mcap"
        progress(f"{src}: replaying through zenoh into the recorder", i, total)
        with out.stage(f"{name}/"):
            rerecord(raw.path, copy)
            out.add(recording_metric(name, raw.path, copy))
        if f"{name}/" in out.errors:
            continue
        if raw.kind == TRIAL:
            progress(f"{src}: aligning", i, total)
            res = align_file(copy, folder / f"{name}.aligned.mcap", None, params)
            if res.error is not None or res.report is None:
                out.errors[f"{name}/"] = f"alignment failed: {res.error}"
                continue
            for m in _align_metrics(name, src, res.report):
                out.add(m)
            n = len(res.report["segments"])
            try:
                if n == 0:
                    raise PbdlabError("the alignment found no turning cycle")
                cycles = _cycles(folder / f"{name}.aligned.mcap", n)
            except PbdlabError as exc:  # the models' metrics of the file need the cycles
                out.errors[f"{name}/align/cycles"] = out.errors[f"{name}/bottle/"] = str(exc)
                continue
            out.add(_cycles_metric(name, src, cycles))
            if "bottle" in loaded:
                with out.stage(f"{name}/bottle/"):
                    for m in _bottle_cycle_metrics(name, src, loaded["bottle"], cycles):
                        out.add(m)
        elif raw.kind == RUN and "bottle" in loaded:
            progress(f"{src}: the controller on every recorded tick", i, total)
            with out.stage(f"{name}/bottle/"):
                for m in _run_metrics(name, src, copy, loaded["bottle"]):
                    out.add(m)
        elif raw.kind == BOX_TRIAL and "boxes" in loaded:
            progress(f"{src}: recognition", i, total)
            with out.stage(f"{name}/boxes/"):
                for m in _recognition_metrics(name, src, copy, loaded["boxes"]):
                    out.add(m)
    if "grasp" in loaded and "grasp_poses" in inputs:
        progress("grasp plans", len(raws), total)
        with out.stage("grasp/"):
            for m in _grasp_metrics(models["grasp"], inputs["grasp_poses"], store):
                out.add(m)
    if "boxes" in loaded and "boxes_mixtures" in inputs:
        progress("boxes motions", len(raws) + 1, total)
        with out.stage("boxes/"):
            for m in _motion_metrics(loaded["boxes"], inputs["boxes_mixtures"],
                                     int(inputs.get("boxes_seed", 0))):
                out.add(m)
    return out
