"""Grasp planning speed: familiar object and a 7-primitive novel object, against gmr, one run.

Fits a :class:`learning.grasp.GraspModel` (K = ``--components``, or by BIC with ``--bic``) on
synthetic grasps of a cylinder (radius 4 cm, height 15 cm, thesis Table 3.3's cylinder 1;
side grasps palm towards the axis, top grasps palm down, θ smooth in the pose) or on a
dataset folder (``--data DIR``, written by ``services.sim.grasp.data``). Draws ``--queries``
starting hand poses as §3.3 does: 3–50 cm from the object surface (measured along the ray
from the object centre) with uniformly random orientation.

Timed in this process, one query at a time (``plan``: median and p99 µs) and all at once
(``plan_batch``: plans/s, median of ``--repeats``). The baseline computes the same plan for
``--baseline-queries`` queries with the gmr package (2.0.3): the q-marginal covariances are
inverted once, then per query numpy gives the Mahalanobis distance to every component,
the nearest component and the projection onto its σ boundary (Eqs. 3.15–3.17), gmr's
``GMM.predict`` (built from ``gmm_.physical_parameters()``) gives θ by GMR (Eqs. 3.19–3.23),
and numpy Gram–Schmidt the orientation (a rotation matrix; ours also
converts it to a quaternion). The ratio compares medians on those queries.

The novel object is the thesis' bedside table (§3.5, Fig. 3-16, Table 3.3): three panels of
box 4 (52.5 × 3 × 52.5 cm: top, shelf, back) and four legs of box 5 (2.8 × 57.6 × 2.7 cm),
boxes ε = (0.1, 0.1). The thesis trained one GMM per box (20 Gaussians each); here the same
trained model stands in for both boxes' models, placed 7 times by a CompoundGraspModel, so
K = 7 × K_familiar (140 at the default, as the thesis' table) and the timing is that of a
real compound plan (sigmoid trimming, feasibility, GMR), though its grasps are not table
grasps. Its queries are 3–50 cm from a centred box around the table (its top at 31.8 cm).

Targets: familiar median ≤ 200 µs, novel (7 primitives) median ≤ 500 µs, familiar batched
≥ 20,000 plans/s. The thesis' figures (Tables 3.1, 3.2: Matlab, 2.8 GHz) are printed beside.

    python -m bench.grasp_plan [--data DIR] [--components 20 | --bic] [--queries 3000]
                               [--baseline-queries 200] [--repeats 5] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from learning.compound_grasp import CompoundGraspModel
from learning.grasp import GraspModel, pose_to_q
from learning.rotations import quat_to_matrix, quat_to_o6
from learning.superquadric import Primitive

TARGET_FAMILIAR_US = 200.0
TARGET_NOVEL_US = 500.0
TARGET_BATCH_PLANS_PER_S = 20_000.0
GAP_RANGE_M = (0.03, 0.50)  # §3.3: initial hand 3–50 cm from the object surface
PALM_FACE_M = 0.06  # palm frame origin to palm face (as services.sim.grasp.data)
CYLINDER = (0.04, 0.075)  # radius, half height, m
WARMUP = 200

# Thesis Table 3.1 (familiar): object, Gaussians, mean ms. Table 3.2 (novel): mean ms.
THESIS_FAMILIAR = (("iCub / cylinder", 40, 9.1), ("iCub / cuboid", 40, 9.4),
                   ("Barrett / ashtray", 15, 4.3), ("Barrett / shoe", 25, 6.9),
                   ("Barrett / joystick", 20, 5.9), ("Barrett / plane", 55, 15.1))
THESIS_NOVEL = (("pre-trained GMM, novel object", 13.8), ("combined, novel object", 21.9),
                ("combined, spray flask", 16.0), ("combined, bedside table", 21.1))

# Bedside table, z up (m). Table 3.3 gives box 4 as 52.5 × 3 × 52.5 and box 5 (legs) as
# 2.8 × 57.6 × 2.7 cm with the long side along y; we stand them on z.
BOX_EPS = (0.1, 0.1)
_PANEL = np.array([0.2625, 0.2625, 0.015])  # box 4 laid flat (semi-axes)
_LEG = np.array([0.014, 0.0135, 0.288])  # box 5 upright
_LEG_XY = 0.2625 - 0.014


def bedside_table() -> list[Primitive]:
    """Top, shelf and back panel (box 4) and four corner legs (box 5); origin at the
    table's centre."""
    back = np.array([np.cos(np.pi / 4), np.sin(np.pi / 4), 0.0, 0.0])  # panel stood up in x–z
    prims = [
        Primitive("box4", _PANEL, np.array(BOX_EPS), np.array([0.0, 0.0, 0.288 + 0.015])),
        Primitive("box4", _PANEL, np.array(BOX_EPS), np.array([0.0, 0.0, -0.1])),
        Primitive("box4", _PANEL, np.array(BOX_EPS), np.array([0.0, 0.2625 - 0.015, 0.0]), back),
    ]
    for sx in (-1, 1):
        for sy in (-1, 1):
            prims.append(Primitive("box5", _LEG, np.array(BOX_EPS),
                                   np.array([sx * _LEG_XY, sy * _LEG_XY, 0.0])))
    return prims


TABLE_HALF_EXTENT_M = np.array([0.2625, 0.2625, 0.318])  # centred box around bedside_table()


# ---------------------------------------------------------------------- data


def _frames(z_axis: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    """Rotations (n, 3, 3) with columns x, y, z: z given, y the hint made orthogonal."""
    y = y_hint - np.einsum("ni,ni->n", y_hint, z_axis)[:, None] * z_axis
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    return np.stack([np.cross(y, z_axis), y, z_axis], axis=-1)


def _small_rotations(rng: np.random.Generator, n: int, scale_rad: float) -> np.ndarray:
    v = scale_rad * rng.normal(size=(n, 3))
    angle = np.linalg.norm(v, axis=1)
    axis = v / np.maximum(angle, 1e-12)[:, None]
    return quat_to_matrix(np.c_[np.cos(angle / 2), np.sin(angle / 2)[:, None] * axis])


def synthetic_grasps(n: int, seed: int) -> np.ndarray:
    """(n, 13) grasps [h, o6, θ] of the cylinder: 70 % side grasps (palm z towards the axis,
    hand y along it), 30 % top grasps (palm down, any roll); θ = spread and three flexions,
    smooth in the pose with 0.01 rad noise."""
    rng = np.random.default_rng(seed)
    radius, half_h = CYLINDER
    side = rng.random(n) < 0.7
    phi = rng.uniform(0, 2 * np.pi, n)
    roll = rng.uniform(0, np.pi, n)
    gap = rng.uniform(0.0, 0.02, n)
    z = rng.uniform(-0.8 * half_h, 0.8 * half_h, n)
    reach = radius + PALM_FACE_M + gap
    h = np.where(side[:, None], np.c_[reach * np.cos(phi), reach * np.sin(phi), z],
                 np.c_[0.01 * rng.normal(size=(n, 2)), half_h + PALM_FACE_M + gap])
    z_axis = np.where(side[:, None], np.c_[-np.cos(phi), -np.sin(phi), np.zeros(n)],
                      np.tile([0.0, 0.0, -1.0], (n, 1)))
    y_hint = np.where(side[:, None], np.tile([0.0, 0.0, 1.0], (n, 1)),
                      np.c_[np.cos(roll), np.sin(roll), np.zeros(n)])
    rot = _small_rotations(rng, n, 0.1) @ _frames(z_axis, y_hint)
    side_theta = np.column_stack([0.3 + 0.2 * np.sin(phi), 1.0 + 3 * z, 1.0 - 3 * z,
                                  0.8 + 0.1 * np.cos(phi)])
    top_theta = np.column_stack([0.6 + 0.1 * np.cos(2 * roll), 1.2 + 5 * gap,
                                 1.2 + 5 * gap, 1.2 + 5 * gap])
    theta = np.where(side[:, None], side_theta, top_theta)
    theta += 0.01 * rng.normal(size=theta.shape)
    return np.c_[h, rot[:, :, 0], rot[:, :, 1], theta]


def dataset_grasps(path: Path) -> tuple[np.ndarray, Callable[[np.ndarray], np.ndarray], str]:
    """X = [h, quat_to_o6(quat), θ] of a dataset folder, its surface distance along rays
    from the centre (pybullet ray test on the dataset's object), and the object's name."""
    from services.sim.grasp.data import read_dataset
    from services.sim.grasp.world import GraspWorld

    ds = read_dataset(path)
    X = np.c_[ds.h_m, quat_to_o6(ds.quat_wxyz), ds.theta_rad]

    def surface(directions: np.ndarray) -> np.ndarray:
        with GraspWorld() as world:
            world.set_object(ds.spec)
            d = world.surface_distance_m(directions)
        return np.where(np.isfinite(d), d, np.nanmax(d))

    return X, surface, ds.spec.name


def cylinder_surface(directions: np.ndarray) -> np.ndarray:
    """Centre-to-surface distance (n,), m, of the synthetic cylinder along unit rays."""
    radius, half_h = CYLINDER
    with np.errstate(divide="ignore"):
        out: np.ndarray = np.minimum(radius / np.linalg.norm(directions[:, :2], axis=1),
                                     half_h / np.abs(directions[:, 2]))
    return out


def box_surface(half_extent: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """Centre-to-surface distance along unit rays (n, 3) of an axis-aligned box."""
    def surface(directions: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            out: np.ndarray = np.min(half_extent / np.abs(directions), axis=1)
        return out
    return surface


def random_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    """Uniformly random unit quaternions (n, 4), w, x, y, z."""
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def start_poses(n: int, surface: Callable[[np.ndarray], np.ndarray],
                seed: int) -> tuple[np.ndarray, np.ndarray]:
    """§3.3's starting hand poses: positions (n, 3) 3–50 cm beyond the surface along a
    random ray, quaternions (n, 4) uniform."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    gap = rng.uniform(*GAP_RANGE_M, n)
    return u * (surface(u) + gap)[:, None], random_quats(rng, n)


# ---------------------------------------------------------------------- baseline


class GmrPlanner:
    """GraspModel.plan written with numpy and gmr (the baseline)."""

    def __init__(self, model: GraspModel) -> None:
        import gmr

        priors, means, covs = model.gmm_.physical_parameters()
        self.gmr = gmr.GMM(len(priors), priors=priors, means=means, covariances=covs)
        self.mu_q = means[:, :9]
        self.inv_q = np.linalg.inv(covs[:, :9, :9])
        self.sigma = float(model.sigma)
        self.in_dims = np.arange(9)

    def plan(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position (3,), rotation (3, 3), θ) for one query q (9,)."""
        diff = q - self.mu_q
        d2 = np.einsum("ki,kij,kj->k", diff, self.inv_q, diff)
        k = int(np.argmin(d2))
        d = float(np.sqrt(d2[k]))
        if d >= self.sigma:  # Eqs. 3.15–3.17: onto component k's σ boundary
            q = self.mu_q[k] + (self.sigma / d) * (q - self.mu_q[k])
        theta = self.gmr.predict(self.in_dims, q[None])[0]
        a1, a2 = q[3:6], q[6:9]  # Gram–Schmidt of o6*
        b1 = a1 / np.linalg.norm(a1)
        b2 = a2 - (b1 @ a2) * b1
        b2 /= np.linalg.norm(b2)
        return q[:3].copy(), np.column_stack([b1, b2, np.cross(b1, b2)]), theta


# ---------------------------------------------------------------------- timing


def time_single(plan: Callable[[np.ndarray], Any], Q: np.ndarray) -> np.ndarray:
    """Per-query wall time (n,), µs, after a warm-up on the first queries."""
    for q in Q[:WARMUP]:
        plan(q)
    out = np.empty(len(Q))
    clock = time.perf_counter_ns
    for i, q in enumerate(Q):
        t0 = clock()
        plan(q)
        out[i] = clock() - t0
    return out / 1e3


def time_batch(plan_batch: Callable[[np.ndarray], Any], Q: np.ndarray, repeats: int) -> float:
    """Plans/s of one ``plan_batch`` call on all of ``Q``, median of ``repeats``."""
    plan_batch(Q[:WARMUP])
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        plan_batch(Q)
        rates.append(len(Q) / (time.perf_counter() - t0))
    return float(np.median(rates))


def _stats(us: np.ndarray) -> dict[str, float]:
    return {"median_us": float(np.median(us)), "p99_us": float(np.percentile(us, 99)),
            "mean_us": float(us.mean())}


def run(*, data: Path | None, n_components: int | None, n_queries: int, n_baseline: int,
        repeats: int, seed: int = 0) -> dict[str, Any]:
    surface: Callable[[np.ndarray], np.ndarray] = cylinder_surface
    if data is None:
        X, obj = synthetic_grasps(1500, seed), "synthetic cylinder"
    else:
        X, surface, obj = dataset_grasps(data)
    t0 = time.perf_counter()
    model = GraspModel(n_components, random_state=seed).fit(X)
    fit_s = time.perf_counter() - t0
    pos, quat = start_poses(n_queries, surface, seed + 1)
    Q = pose_to_q(pos, quat)

    single = time_single(model.plan, Q)
    batch = time_batch(model.plan_batch, Q, repeats)
    plans = model.plan_batch(Q)

    base = GmrPlanner(model)
    sub = Q[:n_baseline]
    gmr_us = time_single(base.plan, sub)
    ref = [base.plan(q) for q in sub]
    ours = [model.plan(q) for q in sub]
    d_theta = max(float(np.abs(o.theta - r[2]).max()) for o, r in zip(ours, ref, strict=True))
    d_pos = max(float(np.abs(o.position - r[0]).max()) for o, r in zip(ours, ref, strict=True))
    d_rot = max(float(np.abs(quat_to_matrix(o.quaternion_wxyz) - r[1]).max())
                for o, r in zip(ours, ref, strict=True))
    d_batch = float(np.abs(plans.theta[:n_baseline] - np.array([o.theta for o in ours])).max())

    prims = bedside_table()
    compound = CompoundGraspModel().fit(prims, {"box4": model, "box5": model})
    npos, nquat = start_poses(n_queries, box_surface(TABLE_HALF_EXTENT_M), seed + 2)
    NQ = pose_to_q(npos, nquat)
    novel_single = time_single(compound.plan, NQ)
    novel_batch = time_batch(compound.plan_batch, NQ, repeats)
    nplans = compound.plan_batch(NQ)

    fam, nov = _stats(single), _stats(novel_single)
    ours_sub, gmr_stats = _stats(single[:n_baseline]), _stats(gmr_us)
    return {
        "object": obj, "training_rows": int(len(X)), "n_theta": model.n_theta_,
        "components": model.n_components_, "k_by": "fixed" if n_components else "bic",
        "fit_s": fit_s, "queries": n_queries,
        "projected_fraction": float(np.mean(plans.projected)),
        "familiar": {**fam, "batch_plans_per_s": batch},
        "baseline": {"queries": n_baseline, "gmr": gmr_stats, "ours": ours_sub,
                     "ratio_median": gmr_stats["median_us"] / ours_sub["median_us"],
                     "max_theta_diff_rad": d_theta, "max_position_diff_m": d_pos,
                     "max_rotation_diff": d_rot,
                     "max_single_vs_batch_theta_diff_rad": d_batch},
        "novel": {**nov, "batch_plans_per_s": novel_batch, "primitives": len(prims),
                  "components": compound.n_components_,
                  "feasible_fraction": float(np.mean(nplans.feasible))},
        "thesis_ms": {"table_3_1": [list(r) for r in THESIS_FAMILIAR],
                      "table_3_2": [list(r) for r in THESIS_NOVEL]},
        "targets": {"familiar_median_us": TARGET_FAMILIAR_US,
                    "novel_median_us": TARGET_NOVEL_US,
                    "batch_plans_per_s": TARGET_BATCH_PLANS_PER_S},
        "pass": {"familiar": fam["median_us"] <= TARGET_FAMILIAR_US,
                 "novel": nov["median_us"] <= TARGET_NOVEL_US,
                 "batch": batch >= TARGET_BATCH_PLANS_PER_S},
    }


def report(r: dict[str, Any]) -> None:
    def verdict(ok: bool) -> str:
        return "PASS" if ok else "MISS"

    f, b, n, p = r["familiar"], r["baseline"], r["novel"], r["pass"]
    print(f"object: {r['object']}, {r['training_rows']} grasps, n_theta {r['n_theta']}; "
          f"K = {r['components']} ({r['k_by']}), fit {r['fit_s']:.1f} s")
    print(f"queries: {r['queries']} starting poses 3–50 cm from the surface, random "
          f"orientation; {100 * r['projected_fraction']:.1f} % projected")
    print("\nfamiliar object (GraspModel.plan, one query per call)")
    print(f"  median {f['median_us']:7.1f} µs   p99 {f['p99_us']:7.1f} µs   mean "
          f"{f['mean_us']:7.1f} µs   {verdict(p['familiar'])} vs median <= "
          f"{TARGET_FAMILIAR_US:.0f} µs")
    print(f"  batched (plan_batch, {r['queries']} at once): {f['batch_plans_per_s']:,.0f} "
          f"plans/s   {verdict(p['batch'])} vs >= {TARGET_BATCH_PLANS_PER_S:,.0f}")
    print("  thesis Table 3.1 (Matlab, 2.8 GHz), mean ms: " + ", ".join(
        f"{name} K={k} {ms}" for name, k, ms in THESIS_FAMILIAR))
    ratio = 5.9e3 / f["median_us"]
    print(f"  vs Barrett / joystick (K=20, 5.9 ms): {ratio:,.0f}x faster")
    print(f"\nbaseline: numpy Mahalanobis + projection, gmr 2.0.3 predict for θ "
          f"({b['queries']} queries)")
    print(f"  gmr  median {b['gmr']['median_us']:7.1f} µs   p99 {b['gmr']['p99_us']:7.1f} µs")
    print(f"  ours median {b['ours']['median_us']:7.1f} µs   p99 {b['ours']['p99_us']:7.1f} µs"
          f"   (same queries)")
    print(f"  ratio gmr / ours (medians): {b['ratio_median']:.1f}x; max |Δθ| "
          f"{b['max_theta_diff_rad']:.1e} rad, max |Δh*| {b['max_position_diff_m']:.1e} m, "
          f"max |ΔR*| {b['max_rotation_diff']:.1e}; "
          f"plan vs plan_batch max |Δθ| {b['max_single_vs_batch_theta_diff_rad']:.1e} rad")
    print(f"\nnovel object: bedside table, {n['primitives']} box primitives, K = "
          f"{n['components']} (the trained model placed 7 times, a stand-in for box models)")
    print(f"  median {n['median_us']:7.1f} µs   p99 {n['p99_us']:7.1f} µs   mean "
          f"{n['mean_us']:7.1f} µs   {verdict(p['novel'])} vs median <= "
          f"{TARGET_NOVEL_US:.0f} µs")
    print(f"  batched: {n['batch_plans_per_s']:,.0f} plans/s (no target); feasible plans "
          f"{100 * n['feasible_fraction']:.1f} %")
    print("  thesis Table 3.2 (Matlab, 2.8 GHz), mean ms: " + ", ".join(
        f"{name} {ms}" for name, ms in THESIS_NOVEL))
    print(f"  vs bedside table (21.1 ms): {21.1e3 / n['median_us']:,.0f}x faster")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, help="dataset folder (services.sim.grasp.data)")
    k = ap.add_mutually_exclusive_group()
    k.add_argument("--components", type=int, default=20, help="K (default 20)")
    k.add_argument("--bic", action="store_true", help="choose K by BIC (slow)")
    ap.add_argument("--queries", type=int, default=3000, help="starting poses (default 3000)")
    ap.add_argument("--baseline-queries", type=int, default=200,
                    help="queries planned with gmr (default 200)")
    ap.add_argument("--repeats", type=int, default=5, help="batched timings (default 5)")
    ap.add_argument("--json", type=Path, metavar="OUT", help="also write the results here")
    args = ap.parse_args()
    if args.queries < WARMUP or not 1 <= args.baseline_queries <= args.queries:
        ap.error(f"--queries must be ≥ {WARMUP} and --baseline-queries in [1, --queries]")
    if not args.bic and args.components < 1:
        ap.error("--components must be ≥ 1")
    r = run(data=args.data, n_components=None if args.bic else args.components,
            n_queries=args.queries, n_baseline=args.baseline_queries,
            repeats=max(args.repeats, 1))
    report(r)
    if args.json:
        args.json.write_text(json.dumps(r, indent=2))


if __name__ == "__main__":
    main()
