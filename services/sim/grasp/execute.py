"""Executing planned grasps in the grasp world, and the success rates of a planner (§3.3, §3.5).

:func:`execute` places the hand at a planned pose with the planned finger spread and closes it
as the thesis does: "the fingers will continue to clutch until contact is made; if they
contact the object surface before reaching the expected finger configuration, they will halt"
(§3.3). That is :meth:`GraspWorld.try_grasp` from the open hand: each finger stops at its
contact, so the planned flexions are where the model expects the fingers to end, not a
command (a finger never passes its contact to reach them, and never stops short of one). A
grasp succeeds when the placed hand is not in collision and the contacts are force closure
(Ferrari–Canny ε > 0 with the friction μ the training grasps were scored with).

:func:`bench_plans` is one row of Table 3.1/3.2: random starting hand poses 3–50 cm from the
object's surface with uniformly random orientation (§3.3), each planned by the planner (timed
one at a time in this process) and executed over spawn worker processes, each with its own
:class:`GraspWorld`. All random draws happen in the calling process from ``seed`` and every
trial resets the world, so the outcomes do not depend on ``jobs``.
"""

from __future__ import annotations

import multiprocessing as mp
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from learning.grasp import pose_to_q
from learning.grasp_quality import epsilon_quality
from services.sim.grasp.data import GenerationParams
from services.sim.grasp.world import GraspWorld, GraspWorldConfig, ObjectSpec

__all__ = ["GAP_RANGE_M", "Outcome", "Planner", "bench_plans", "draw_queries", "execute",
           "execute_rows", "query_poses"]

GAP_RANGE_M = (0.03, 0.50)  # §3.3: initial hand 3–50 cm from the object surface
_CHUNK = 10  # executions per task sent to a worker
_WARMUP = 20  # untimed single plans before timing
_COLUMNS = 10  # per execution, see _rows


@dataclass(frozen=True)
class Outcome:
    """One executed grasp: ``epsilon`` Ferrari–Canny ε (0 in collision or without contacts),
    ``lifted`` the lift test's result (None when not asked or in collision), ``theta_rad``
    the joints (spread, flex1..3) the hand ended in, rad."""

    in_collision: bool
    epsilon: float
    force_closure: bool
    lifted: bool | None
    n_contacts: int
    theta_rad: np.ndarray
    backed_off_m: float = 0.0


class _Plans(Protocol):
    position: np.ndarray
    quaternion_wxyz: np.ndarray
    theta: np.ndarray
    projected: np.ndarray


class Planner(Protocol):
    """What :func:`bench_plans` needs of a grasp model (GraspModel, CompoundGraspModel)."""

    n_components_: int

    def plan(self, q: Any) -> Any: ...

    def plan_batch(self, Q: Any) -> Any: ...


def execute(world: GraspWorld, position: np.ndarray, quat_wxyz: np.ndarray, theta: np.ndarray,
            *, mu: float = 0.5, n_edges: int = 8, lift: bool = False) -> Outcome:
    """Place the hand at ``position`` (m) / ``quat_wxyz`` in the object frame with the spread
    ``theta[0]`` (rad), close it until every finger stops, score ε with ``mu``/``n_edges``
    and, if ``lift``, run the lift test (on any collision-free result with contacts)."""
    r = world.try_grasp(np.asarray(position, dtype=float), np.asarray(quat_wxyz, dtype=float),
                        float(np.asarray(theta)[0]))
    n = len(r.contact_points_m)
    eps = 0.0
    if not r.in_collision and n:
        eps = epsilon_quality(r.contact_points_m, r.contact_normals, mu=mu, n_edges=n_edges,
                              rho_m=world.rho_m)
    lifted = None
    if lift and not r.in_collision:
        lifted = world.lift_test(r) if n else False
    return Outcome(bool(r.in_collision), float(eps), bool(not r.in_collision and eps > 0),
                   lifted, n, r.theta_rad, r.backed_off_m)


def draw_queries(world: GraspWorld, n: int, rng: np.random.Generator,
                 gap_m: tuple[float, float] = GAP_RANGE_M) -> tuple[np.ndarray, np.ndarray]:
    """``n`` starting hand poses: positions (n, 3), m, along uniformly random directions
    ``gap_m`` beyond the object's surface (measured along the same ray from the object
    centre), and uniformly random orientations (n, 4) wxyz."""
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    surface = world.surface_distance_m(u)
    surface = np.where(np.isfinite(surface), surface, np.nanmax(surface))
    gap = rng.uniform(*gap_m, n)
    quat = Rotation.random(n, random_state=rng).as_quat()[:, [3, 0, 1, 2]]
    return u * (surface + gap)[:, None], quat


def query_poses(spec: ObjectSpec, n: int, rng: np.random.Generator,
                config: GraspWorldConfig | None = None) -> np.ndarray:
    """:func:`draw_queries` around ``spec`` as planner queries q (n, 9) = [h, o6]."""
    with GraspWorld(config) as world:
        world.set_object(spec)
        pos, quat = draw_queries(world, n, rng)
    return pose_to_q(pos, quat)


# -- executions (in worker processes) ---------------------------------------------------------
_WORLD: GraspWorld | None = None

_Task = tuple[np.ndarray, np.ndarray, np.ndarray, float, int, bool]


def _init_worker(spec: ObjectSpec, config: GraspWorldConfig) -> None:
    global _WORLD
    _WORLD = GraspWorld(config)
    _WORLD.set_object(spec)


def _rows(world: GraspWorld, task: _Task) -> np.ndarray:
    """Rows (k, 10): in_collision, ε, force closure, lifted (−1 unknown), contacts, θ (4),
    back-off of the guarded approach (m)."""
    pos, quat, theta, mu, n_edges, lift = task
    out = np.zeros((len(pos), _COLUMNS))
    for i in range(len(pos)):
        o = execute(world, pos[i], quat[i], theta[i], mu=mu, n_edges=n_edges, lift=lift)
        out[i] = [o.in_collision, o.epsilon, o.force_closure,
                  -1 if o.lifted is None else o.lifted, o.n_contacts, *o.theta_rad,
                  o.backed_off_m]
    return out


def _worker_rows(task: _Task) -> np.ndarray:
    assert _WORLD is not None
    return _rows(_WORLD, task)


def _tasks(pos: np.ndarray, quat: np.ndarray, theta: np.ndarray, mu: float, n_edges: int,
           lift: bool) -> Iterator[_Task]:
    for s in range(0, len(pos), _CHUNK):
        yield pos[s:s + _CHUNK], quat[s:s + _CHUNK], theta[s:s + _CHUNK], mu, n_edges, lift


def _time_single_plans(planner: Planner, Q: np.ndarray) -> np.ndarray:
    """Wall time of each ``planner.plan(q)`` (n,), µs, after a warm-up."""
    for q in Q[:_WARMUP]:
        planner.plan(q)
    out = np.empty(len(Q))
    clock = time.perf_counter_ns
    for i, q in enumerate(Q):
        t0 = clock()
        planner.plan(q)
        out[i] = (clock() - t0) / 1e3
    return out


def execute_rows(spec: ObjectSpec, position: Any, quat_wxyz: Any, theta: Any, *, mu: float,
                 n_edges: int, lift: bool, jobs: int = 2,
                 config: GraspWorldConfig | None = None) -> np.ndarray:
    """Execute planned grasps (n, 3) m / (n, 4) wxyz / (n, n_theta) rad on ``spec`` over
    ``jobs`` spawn processes; rows (n, 10): in_collision, ε, force closure, lifted (−1 not
    asked), contacts, θ (4), back-off (m). The same whatever ``jobs`` is."""
    config = config or GraspWorldConfig()
    tasks = _tasks(np.asarray(position, dtype=float), np.asarray(quat_wxyz, dtype=float),
                   np.asarray(theta, dtype=float), mu, n_edges, lift)
    if jobs <= 1:
        with GraspWorld(config) as world:
            world.set_object(spec)
            parts = [_rows(world, t) for t in tasks]
    else:
        with mp.get_context("spawn").Pool(jobs, _init_worker, (spec, config)) as pool:
            parts = list(pool.imap(_worker_rows, tasks))
    return np.vstack(parts) if parts else np.zeros((0, _COLUMNS))


def bench_plans(
    spec: ObjectSpec,
    planner: Planner,
    queries: int = 500,
    seed: int = 0,
    jobs: int = 2,
    lift: bool = True,
    *,
    training_size: int | None = None,
    training_epsilon_mean: float | None = None,
    params: GenerationParams | None = None,
    config: GraspWorldConfig | None = None,
) -> dict[str, Any]:
    """Plan ``queries`` random starting poses on ``spec`` with ``planner`` and execute them.

    Returns the Table 3.1 row as a dict: ``training_size``, ``components``,
    ``force_closure_rate``, ``lift_rate`` (of all queries; None without ``lift``),
    ``lift_rate_of_force_closure``, ``collision_rate``, ``training_epsilon_mean``,
    ``result_epsilon_mean`` (over force-closure results), ``plan_us_median/mean/p99``,
    ``plan_us_var`` (µs²), ``queries``, ``projected_rate``, ``feasible_rate`` (compound
    planners only, else None), ``execute_s`` (wall time of the executions).
    """
    params = params or GenerationParams()
    config = config or GraspWorldConfig()
    Q = query_poses(spec, queries, np.random.default_rng(seed), config)
    plans: _Plans = planner.plan_batch(Q)
    plan_us = _time_single_plans(planner, Q)
    t0 = time.perf_counter()
    rows = execute_rows(spec, plans.position, plans.quaternion_wxyz, plans.theta, mu=params.mu,
                        n_edges=params.n_edges, lift=lift, jobs=jobs, config=config)
    execute_s = time.perf_counter() - t0
    fc = rows[:, 2] > 0
    as_planned = rows[:, 9] == 0
    lifted = rows[:, 3] > 0
    feasible = getattr(plans, "feasible", None)
    n = max(len(rows), 1)
    return {
        "object": spec.name,
        "training_size": training_size,
        "components": int(planner.n_components_),
        "force_closure_rate": float(fc.sum() / n),
        "lift_rate": float(lifted.sum() / n) if lift else None,
        "lift_rate_of_force_closure": float(lifted[fc].mean()) if lift and fc.any() else None,
        "collision_rate": float((rows[:, 0] > 0).sum() / n),
        "approach_m": config.approach_m,
        "force_closure_rate_as_planned": float((fc & as_planned).sum() / n),
        "backed_off_rate": float((~as_planned).sum() / n),
        "training_epsilon_mean": training_epsilon_mean,
        "result_epsilon_mean": float(rows[fc, 1].mean()) if fc.any() else 0.0,
        "plan_us_median": float(np.median(plan_us)),
        "plan_us_mean": float(plan_us.mean()),
        "plan_us_p99": float(np.percentile(plan_us, 99)),
        "plan_us_var": float(plan_us.var()),
        "queries": int(queries),
        "projected_rate": float(np.mean(plans.projected)),
        "feasible_rate": None if feasible is None else float(np.mean(feasible)),
        "execute_s": execute_s,
    }
