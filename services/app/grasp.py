"""The grasp skill (thesis ch. 3): generate grasps, train a model, plan, bench.

Poses are in the object frame: position m, quaternion (w, x, y, z). A planner is either a
familiar object's model (:class:`learning.grasp.GraspModel`) or primitive models combined
for a compound object (:class:`learning.superquadric.CompoundGraspModel`, Eqs. 3.29–3.32);
both answer ``plan(q)`` and ``plan_batch(Q)``.
"""

from __future__ import annotations

import copy
import functools
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from learning.errors import ParameterError, PbdlabError
from services.app.progress import Progress, silent
from services.app.store import DEFAULT_STORE, ModelStore

if TYPE_CHECKING:
    from dashboards.live import LiveView, RerunTarget

__all__ = ["BenchGraspRequest", "CompoundPlanner", "GenerateGraspsRequest", "GeneratedGrasps",
           "PlanGraspRequest", "PlannedGrasp", "TrainGraspRequest", "TrainedGrasp",
           "bench_grasps", "combine", "compound_planner", "generate_grasps", "object_spec",
           "plan_grasp", "train_grasp"]


POSE_FIELDS = ("x", "y", "z", "qw", "qx", "qy", "qz")


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
        raise ParameterError(f"{name} must be a positive number, got {value!r}")


def object_spec(*, name: str | None = None, superquadric: tuple[float, ...] | None = None,
                compound: str | None = None) -> Any:
    """The object to grasp: a catalogue name, a superquadric (a1, a2, a3 m; e1, e2), or a
    compound object (a catalogue name or a JSON file of placed primitives)."""
    from services.sim.grasp.catalogue import COMPOUNDS, compound_path
    from services.sim.grasp.catalogue import object_spec as catalogue_spec
    from services.sim.grasp.world import ObjectSpec, compound_spec

    try:
        if name is not None:
            return catalogue_spec(name)
        if superquadric is not None:
            v = [float(x) for x in superquadric]
            if len(v) != 5 or not all(math.isfinite(x) and x > 0 for x in v):
                raise ParameterError(f"superquadric {superquadric!r}: expected five positive "
                                     f"numbers a1,a2,a3,e1,e2")
            return ObjectSpec("superquadric", tuple(v[:3]), exponents=(v[3], v[4]))
        if compound is not None:
            path = compound_path(compound) if compound in COMPOUNDS else Path(compound)
            doc = _read_object(path)
            _primitives(doc, str(path))  # the one-line refusals of compound_planner
            return compound_spec(path)
    except PbdlabError:
        raise
    except (ValueError, OSError) as exc:
        raise ParameterError(str(exc)) from None
    raise ParameterError("object: give a name, a superquadric or a compound")


@dataclass(frozen=True)
class GenerateGraspsRequest:
    spec: Any  # services.sim.grasp.world.ObjectSpec, from object_spec()
    out: Path
    n: int = 6000  # lattice poses: 1,800–2,400 grasps kept on the familiar objects
    seed: int = 0
    jobs: int = 2


@dataclass(frozen=True)
class GeneratedGrasps:
    name: str
    out: Path
    kept: int
    tried: int
    in_collision: int
    elapsed_s: float
    kept_per_s: float


def generate_grasps(req: GenerateGraspsRequest, progress: Progress = silent) -> GeneratedGrasps:
    """§3.2.1: hand poses on a lattice, kept when force-closure and not in collision."""
    from services.sim.grasp.data import generate, write_dataset

    if not (isinstance(req.n, int) and req.n >= 1):
        raise ParameterError(f"n must be at least 1 candidate pose, got {req.n!r}")
    ds = generate(req.spec, req.n, seed=req.seed, jobs=max(1, req.jobs),
                  progress=lambda done, total: progress("poses", done, total))
    write_dataset(req.out, ds)
    return GeneratedGrasps(ds.spec.name, req.out, ds.n_kept, ds.n_tried, ds.n_collision,
                           ds.elapsed_s, ds.kept_per_s)


@dataclass(frozen=True)
class TrainGraspRequest:
    data: Path
    out: Path
    n_components: int | None = None  # None: chosen by ``select``
    sigma: float | None = None  # cut-off planning projects onto, std devs; None: by ``select``
    seed: int = 0
    select: str = "planning"  # or "bic" (services.trainer.grasp)
    jobs: int = 2  # processes executing the planning scan's validation plans


@dataclass(frozen=True)
class TrainedGrasp:
    out: Path
    report: dict[str, Any]


def train_grasp(req: TrainGraspRequest, progress: Progress = silent) -> TrainedGrasp:
    from services.trainer.grasp import train_grasp as fit_and_write

    if req.n_components is not None and not (isinstance(req.n_components, int)
                                             and req.n_components >= 1):
        raise ParameterError(f"n_components must be at least 1, got {req.n_components!r}")
    if req.sigma is not None:
        _positive("sigma", req.sigma)
    report = fit_and_write(req.data, req.out, seed=req.seed, n_components=req.n_components,
                           sigma=req.sigma, select=req.select, jobs=req.jobs,
                           progress=progress)
    return TrainedGrasp(req.out, report)


@dataclass(frozen=True)
class CompoundPlanner:
    planner: Any  # CompoundGraspModel
    object_path: Path
    primitives: int
    doc: dict[str, Any] = field(default_factory=dict)  # the object file, parsed


def combine(doc: Any, models: dict[str, Any], where: str = "object") -> Any:
    """The compound object ``doc`` (its JSON, parsed) planned with the primitives' fitted
    grasp models, by primitive name (Eq. 3.29); no retraining."""
    return _combined(_primitives(doc, where), models, where)


def _read_object(path: Path) -> Any:
    """An object file's JSON, or one line naming the file and what is wrong."""
    try:
        return json.loads(Path(path).read_text())
    except OSError as exc:
        raise ParameterError(f"{path}: {exc.strerror or exc}") from None
    except RecursionError:
        raise ParameterError(f"{path}: not valid JSON (nested too deeply)") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError
        raise ParameterError(f"{path}: {exc}") from None


def _primitives(doc: Any, where: str) -> list[Any]:
    """The primitives of a compound object's parsed JSON; one line naming ``where`` and the
    field when it is not one."""
    from learning.superquadric import parse_compound

    huge = _too_large(doc)
    if huge is not None:
        raise ParameterError(f"{where}: {huge}: a number too large for a float")
    try:
        return parse_compound(doc)
    except ValueError as exc:
        raise ParameterError(f"{where}: {_printable(str(exc))}") from None


def _printable(text: str) -> str:
    """``text`` on one line: a field name from the file may hold a newline."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _too_large(doc: Any) -> str | None:
    """Where the first integer that no float holds sits in ``doc`` (``primitives[0].a[1]``),
    or None: JSON has no size limit, and converting one raises OverflowError."""
    stack: list[tuple[str, Any]] = [("", doc)]
    while stack:
        where, value = stack.pop()
        if isinstance(value, int) and not isinstance(value, bool) \
                and abs(value) > sys.float_info.max:
            return where or "the document"
        if isinstance(value, dict):
            stack += [(f"{where}.{k}" if where else str(k), v)
                      for k, v in reversed(list(value.items()))]
        elif isinstance(value, list):
            stack += [(f"{where}[{i}]", v) for i, v in reversed(list(enumerate(value)))]
    return None


@functools.cache
def hand_points() -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Points on the open hand (palm frame, m), and on the fingers over a grid of spreads and
    flexions, for the combined models' hand trim: where the hand is and where its fingers
    sweep must stay outside the primitives it does not grasp (thesis §3.6)."""
    from services.sim.grasp.world import GraspWorld

    spreads, flexes = np.linspace(-0.52, 0.785, 7), np.linspace(-0.35, 2.0, 12)
    with GraspWorld() as world:
        return world.hand_points_m(), (spreads, flexes, world.finger_points_m(spreads, flexes))


def _combined(prims: list[Any], models: dict[str, Any], where: str) -> Any:
    from learning.compound_grasp import CompoundGraspModel

    names = {p.name for p in prims}
    missing = sorted(names - set(models))
    if missing:
        raise ParameterError(f"{where}: no grasp model for primitive {missing[0]!r}")
    hand, fingers = hand_points()
    try:
        return CompoundGraspModel(hand_points_m=hand, finger_points_m=fingers).fit(
            prims, {n: models[n] for n in names})
    except ParameterError as exc:
        raise ParameterError(f"{where}: {exc}") from None


def compound_planner(object_path: Path, primitives: Path,
                     store: ModelStore = DEFAULT_STORE) -> CompoundPlanner:
    """Primitive models from ``primitives/<name>/`` combined for the compound object in
    ``object_path`` (Eq. 3.29); no retraining."""
    doc = _read_object(object_path)
    prims = _primitives(doc, str(object_path))
    models = {}
    for name in sorted({p.name for p in prims}):
        folder = Path(primitives) / name
        if not folder.is_dir():
            raise ParameterError(f"{folder}: no model for primitive {name!r} (train one with "
                                 f"pbdlab train grasp)")
        models[name] = store.load(folder, "grasp").model
    return CompoundPlanner(_combined(prims, models, str(object_path)), Path(object_path),
                           len(prims), doc)


@dataclass(frozen=True)
class PlanGraspRequest:
    """A starting pose and either a model folder or a compound object with its primitives."""

    position_m: tuple[float, float, float]
    quaternion_wxyz: tuple[float, float, float, float]
    model: Path | None = None
    object_path: Path | None = None
    primitives: Path | None = None


@dataclass(frozen=True)
class PlannedGrasp:
    position_m: list[float]
    quaternion_wxyz: list[float]
    finger_joints_rad: list[float]
    finger_joint_names: list[str]
    membership: float
    projected: bool
    component: int
    mahalanobis: float
    plan_us: float
    source: dict[str, Any] = field(default_factory=dict)  # model, or object and primitives

    def to_json(self) -> dict[str, Any]:
        out = {k: v for k, v in self.__dict__.items() if k != "source"}
        out.update(self.source)
        return out


def _pose(req: PlanGraspRequest) -> np.ndarray:
    from learning.grasp import pose_to_q

    p = np.asarray(req.position_m, dtype=float)
    q = np.asarray(req.quaternion_wxyz, dtype=float)
    if p.shape != (3,) or q.shape != (4,):
        raise ParameterError(f"pose: expected 3 position and 4 quaternion numbers, got "
                             f"{p.size} and {q.size}")
    values = [*p.tolist(), *q.tolist()]
    bad = [n for n, v in zip(POSE_FIELDS, values, strict=True) if not math.isfinite(v)]
    if bad:
        raise ParameterError(f"pose {values}: {', '.join(bad)} not finite")
    norm = float(np.linalg.norm(q))
    if norm < 1e-6:
        raise ParameterError(f"pose: quaternion of norm {norm:.1e} has no orientation")
    return np.asarray(pose_to_q(p, q / norm))


def plan_grasp(req: PlanGraspRequest, store: ModelStore = DEFAULT_STORE) -> PlannedGrasp:
    """§3.2.3 / §3.4.2: the grasp nearest the starting pose, in closed form; the time is of
    a warm call (the first pays for imports and caches)."""
    if (req.model is None) == (req.object_path is None):
        raise ParameterError("plan: give either model or object_path (with primitives)")
    q = _pose(req)
    planner: Any
    if req.model is not None:
        planner = store.load(req.model, "grasp").model
        source: dict[str, Any] = {"model": str(req.model)}
    else:
        if req.primitives is None:
            raise ParameterError("object_path needs primitives: a folder of one model folder "
                                 "per primitive")
        assert req.object_path is not None
        built = compound_planner(req.object_path, req.primitives, store)
        planner = built.planner
        source = {"object": str(req.object_path), "primitives": built.primitives}
    planner.plan(q)
    t0 = time.perf_counter_ns()
    plan = planner.plan(q)
    elapsed_us = (time.perf_counter_ns() - t0) / 1e3
    if hasattr(plan, "primitive"):  # a compound plan says which primitive and its weight
        source.update(primitive=int(plan.primitive), l=float(plan.l),
                      feasible=bool(plan.feasible))
    return PlannedGrasp(plan.position.tolist(), plan.quaternion_wxyz.tolist(),
                        plan.theta.tolist(),
                        ["spread", "flex1", "flex2", "flex3"][: len(plan.theta)],
                        float(plan.membership), bool(plan.projected), int(plan.component),
                        float(plan.mahalanobis), elapsed_us, source)


@dataclass(frozen=True)
class BenchGraspRequest:
    """A model folder, or a compound object with its primitives' model folders (the row of
    Table 3.2: the primitive models combined, no retraining)."""

    model: Path | None = None
    queries: int = 3000
    seed: int = 0
    jobs: int = 2
    lift: bool = True
    sigma: float | None = None  # None: the model's own cut-off
    approach_cm: float = 0.0  # guarded approach, at most this far back along the approach axis
    rerun: RerunTarget | None = None  # the plans shown live when the bench is done
    object_path: Path | None = None
    primitives: Path | None = None


def bench_grasps(req: BenchGraspRequest, store: ModelStore = DEFAULT_STORE,
                 on_live: Callable[[LiveView], None] | None = None) -> dict[str, Any]:
    """The row of Table 3.1: random starting poses planned and executed in pybullet. With
    ``req.rerun`` the plans go to a live view in the grasp layout, handed to ``on_live``
    open."""
    from services.sim.grasp.execute import bench_plans
    from services.sim.grasp.world import GraspWorldConfig, ObjectSpec

    if not (isinstance(req.queries, int) and req.queries >= 1):
        raise ParameterError(f"queries must be at least 1, got {req.queries!r}")
    if req.sigma is not None:
        _positive("sigma", req.sigma)
    if not (math.isfinite(req.approach_cm) and 0.0 <= req.approach_cm <= 20.0):
        raise ParameterError(f"approach_cm must be in [0, 20], got {req.approach_cm!r}")
    config = GraspWorldConfig(approach_m=req.approach_cm / 100.0)
    if (req.model is None) == (req.object_path is None):
        raise ParameterError("bench: give either model or object_path (with primitives)")
    if req.object_path is not None:
        return _bench_compound(req, store, config)
    assert req.model is not None
    loaded = store.load(req.model, "grasp")
    model = loaded.model
    if req.sigma is not None:  # a copy: the cached model keeps its own cut-off
        model = copy.copy(model)
        model.sigma = req.sigma
    metrics = loaded.manifest.get("metrics", {})
    row = bench_plans(ObjectSpec.from_dict(loaded.object_spec), model, req.queries,
                      seed=req.seed, jobs=max(1, req.jobs), lift=req.lift,
                      training_size=metrics.get("training_size"),
                      training_epsilon_mean=metrics.get("training_quality_mean"),
                      config=config)
    row["sigma"] = float(model.sigma)
    if req.rerun is not None:
        from services.app.live import showing

        with showing(req.rerun, on_live) as view:
            assert view is not None
            _show_bench(view, ObjectSpec.from_dict(loaded.object_spec), model, req, row)
    return row


def _bench_compound(req: BenchGraspRequest, store: ModelStore, config: Any) -> dict[str, Any]:
    """The row of Table 3.2 for the compound object of ``req.object_path``."""
    from services.sim.grasp.execute import bench_plans
    from services.sim.grasp.world import compound_spec

    if req.primitives is None:
        raise ParameterError("object_path needs primitives: a folder of one model folder per "
                             "primitive")
    if req.rerun is not None:
        raise ParameterError("rerun: the live view shows a model's bench (model), not a "
                             "compound object's")
    assert req.object_path is not None
    built = compound_planner(req.object_path, req.primitives, store)
    planner = built.planner
    if req.sigma is not None:
        planner = copy.copy(planner)
        planner.sigma_ = np.full(planner.n_components_, req.sigma)
    # the primitives are the folder's models, whatever their names
    spec = compound_spec(built.doc, names={p.name for p in planner.primitives_})
    row = bench_plans(spec, planner, req.queries, seed=req.seed, jobs=max(1, req.jobs),
                      lift=req.lift, config=config)
    row.update(object=str(req.object_path), primitives=str(req.primitives),
               sigma=float(np.mean(planner.sigma_)),
               components_kept=int(planner.kept_.sum()))
    return row


def _show_bench(view: LiveView, spec: Any, model: Any, req: BenchGraspRequest,
                row: dict[str, Any]) -> None:
    """The bench's starting poses and plans in the grasp layout: the same seed draws the same
    poses as the bench did. The bench keeps no per-query outcome, so the lines are grey."""
    from scipy.spatial import ConvexHull

    from dashboards.grasp import blueprint, log_grasps
    from learning.grasp import pose_to_q
    from services.sim.grasp.execute import draw_queries
    from services.sim.grasp.world import GraspWorld, GraspWorldConfig

    rng = np.random.default_rng(req.seed)
    n = 600  # directions of the object's surface mesh (star-shaped from its centre)
    k = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * k / n), np.pi * (1 + 5 ** 0.5) * k
    u = np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]
    with GraspWorld(GraspWorldConfig(approach_m=req.approach_cm / 100.0)) as world:
        world.set_object(spec)
        start, start_q = draw_queries(world, req.queries, rng)
        r = world.surface_distance_m(u)
    verts = u * np.where(np.isfinite(r), r, np.nanmax(r))[:, None]
    plans = model.plan_batch(pose_to_q(start, start_q))
    g = model.gmm_
    scale = g.data_scale_[:3]
    means = g.data_mean_[:3] + g.means_[:, :3] * scale
    covs = g.covariances_[:, :3, :3] * np.outer(scale, scale)
    notes = [f"{key}: {value:.4g}" if isinstance(value, float) else f"{key}: {value}"
             for key, value in row.items() if value is not None]  # the bench's row
    view.log_once("pbdlab-grasp", f"grasp bench {row['object']}", blueprint(),
                  lambda rec: log_grasps(
                      rec, object_mesh=(verts, ConvexHull(u).simplices), gmm_means=means,
                      gmm_covs=covs, start_positions=start, start_quats=start_q,
                      planned_positions=np.asarray(plans.position),
                      planned_quats=np.asarray(plans.quaternion_wxyz), notes=notes))
