"""Grasp planning (thesis ch. 3) with a familiar object's model or a compound object's
primitives: one pose or a batch of up to 10,000 per request."""

from __future__ import annotations

import operator
from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import Response

from learning.grasp import pose_to_q
from learning.rotations import quat_to_o6_one
from services.api.app import service
from services.api.bodies import (
    MIN_QUAT_NORM,
    POSE_KEYS,
    CompoundOne,
    CompoundPlanRequest,
    PlanAnswer,
    PlanOne,
    PlanRequest,
    Pose,
)
from services.api.routes._answer import JsonRoute, answer
from services.api.routes.models import ModelName

router = APIRouter(tags=["grasp"], route_class=JsonRoute)

FINGERS = ("spread", "flex1", "flex2", "flex3")
INLINE = 256  # larger batches are planned off the event loop


def _rows(poses: list[Pose], field: str) -> np.ndarray:
    """(n, 7) x, y, z, qw, qx, qy, qz with the quaternions normalised; a quaternion without
    orientation is a 422 naming its pose (checked here at once, not per pose: a Python
    validator per pose doubled a 10,000-pose batch's validation)."""
    get = operator.itemgetter(*POSE_KEYS)
    P = np.array([get(p) for p in poses], dtype=float).reshape(-1, 7)
    norm = np.linalg.norm(P[:, 3:], axis=1)
    bad = np.flatnonzero(norm < MIN_QUAT_NORM)
    if len(bad):
        loc = ("body", field) if field == "pose" else ("body", field, int(bad[0]))
        raise RequestValidationError([{
            "loc": loc, "type": "value_error",
            "msg": f"quaternion (qw, qx, qy, qz) has norm {norm[bad[0]]:.1e}, below "
                   f"{MIN_QUAT_NORM:g}: no orientation"}])
    P[:, 3:] /= norm[:, None]
    return P


def _fingers(theta: list[float]) -> dict[str, float]:
    if len(theta) == 4:  # the three-finger hand: a literal is 3x faster than dict(zip())
        return {"spread": theta[0], "flex1": theta[1], "flex2": theta[2], "flex3": theta[3]}
    return dict(zip(FINGERS, theta, strict=False))


def _plans(planner: Any, P: np.ndarray) -> list[dict[str, Any]]:
    """§3.2.3 for the rows (one pose: ``plan``, no array overhead; more: ``plan_batch``, one
    pass); per pose the answer's fields, built as dict literals in one comprehension."""
    if len(P) == 1:
        x, y, z, *quat = P[0].tolist()
        one = planner.plan(np.array([x, y, z, *quat_to_o6_one(*quat)]))
        p = [*one.position.tolist(), *one.quaternion_wxyz.tolist()]
        row = {"pose": {"x": p[0], "y": p[1], "z": p[2], "qw": p[3], "qx": p[4], "qy": p[5],
                        "qz": p[6]},
               "fingers": _fingers(one.theta.tolist()), "component": int(one.component),
               "membership": float(one.membership), "projected": bool(one.projected),
               "mahalanobis": float(one.mahalanobis)}
        if hasattr(one, "primitive"):
            row["primitive"], row["feasible"] = int(one.primitive), bool(one.feasible)
        return [row]
    plans = planner.plan_batch(pose_to_q(P[:, :3], P[:, 3:]))
    rows = np.column_stack([plans.position, plans.quaternion_wxyz, plans.theta]).tolist()
    out = [{"pose": {"x": r[0], "y": r[1], "z": r[2], "qw": r[3], "qx": r[4], "qy": r[5],
                     "qz": r[6]},
            "fingers": _fingers(r[7:]), "component": k, "membership": m, "projected": j,
            "mahalanobis": d}
           for r, k, m, j, d in zip(rows, plans.component.tolist(), plans.membership.tolist(),
                                    plans.projected.tolist(), plans.mahalanobis.tolist(),
                                    strict=True)]
    if hasattr(plans, "primitive"):
        for row, k, f in zip(out, plans.primitive.tolist(), plans.feasible.tolist(),
                             strict=True):
            row["primitive"], row["feasible"] = k, f
    return out


async def _planned(planner: Any, poses: list[Pose], field: str) -> list[dict[str, Any]]:
    P = _rows(poses, field)
    if len(P) > INLINE:
        return await run_in_threadpool(_plans, planner, P)
    return _plans(planner, P)


@router.post("/v1/models/{name}/plan", response_model=PlanAnswer,
             summary="plan grasps from starting hand poses (§3.2.3): kept inside the "
                     "model's cut-off, else projected onto the nearest component; fingers "
                     "by GMR")
async def plan(request: Request, body: PlanRequest, name: str = ModelName) -> Response:
    entry = service(request).registry.get(name, "grasp")
    one = isinstance(body, PlanOne)
    poses = [body.pose] if isinstance(body, PlanOne) else body.poses
    plans = await _planned(entry.model.model, poses, "pose" if one else "poses")
    return answer({"model": entry.name, "version": entry.version, "plans": plans})


@router.post("/v1/grasp/compound/plan", response_model=PlanAnswer,
             summary="plan grasps on a compound object from its primitives' models (Eq. "
                     "3.29, trimmed by Eq. 3.32)")
async def plan_compound(request: Request, body: CompoundPlanRequest) -> Response:
    from services.app.grasp import combine

    registry = service(request).registry
    models = {prim: registry.get(model, "grasp") for prim, model in body.models.items()}
    planner = await run_in_threadpool(
        combine, body.object.model_dump(exclude_none=True),
        {prim: e.model.model for prim, e in models.items()})
    one = isinstance(body, CompoundOne)
    poses = [body.pose] if isinstance(body, CompoundOne) else body.poses
    plans = await _planned(planner, poses, "pose" if one else "poses")
    return answer({"model": "+".join(sorted({e.name for e in models.values()})),
                   "version": "+".join(e.version or "" for e in models.values()),
                   "plans": plans})
