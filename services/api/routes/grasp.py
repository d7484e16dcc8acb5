"""Grasp planning (thesis ch. 3) with a familiar object's model or a compound object's
primitives: one pose or a batch of up to 10,000 per request."""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import Response

from services.api.app import service
from services.api.bodies import (
    CompoundOne,
    CompoundPlanRequest,
    PlanAnswer,
    PlanOne,
    PlanRequest,
    Pose,
)
from services.api.routes._answer import answer
from services.api.routes.models import ModelName

router = APIRouter(tags=["grasp"])

FINGERS = ("spread", "flex1", "flex2", "flex3")
INLINE = 256  # larger batches are planned off the event loop


def _rows(poses: list[Pose]) -> np.ndarray:
    """(n, 7) x, y, z, qw, qx, qy, qz with the quaternions normalised."""
    P = np.array([(p.x, p.y, p.z, p.qw, p.qx, p.qy, p.qz) for p in poses], dtype=float)
    P[:, 3:] /= np.linalg.norm(P[:, 3:], axis=1, keepdims=True)
    return P


def _plans(planner: Any, P: np.ndarray) -> list[dict[str, Any]]:
    """§3.2.3 in one pass over the rows; per pose the answer's fields."""
    from learning.grasp import pose_to_q

    plans = planner.plan_batch(pose_to_q(P[:, :3], P[:, 3:]))
    poses = np.column_stack([plans.position, plans.quaternion_wxyz]).tolist()
    theta = plans.theta.tolist()
    names = FINGERS[: plans.theta.shape[1]]
    extra: list[dict[str, Any]] = [{}] * len(P)
    if hasattr(plans, "primitive"):
        extra = [{"primitive": k, "feasible": f} for k, f in
                 zip(plans.primitive.tolist(), plans.feasible.tolist(), strict=True)]
    return [{"pose": dict(zip(("x", "y", "z", "qw", "qx", "qy", "qz"), p, strict=True)),
             "fingers": dict(zip(names, t, strict=True)), "component": k, "membership": m,
             "projected": j, "mahalanobis": d, **e}
            for p, t, k, m, j, d, e in zip(poses, theta, plans.component.tolist(),
                                           plans.membership.tolist(),
                                           plans.projected.tolist(),
                                           plans.mahalanobis.tolist(), extra, strict=True)]


async def _planned(planner: Any, poses: list[Pose]) -> list[dict[str, Any]]:
    P = _rows(poses)
    if len(P) > INLINE:
        return await run_in_threadpool(_plans, planner, P)
    return _plans(planner, P)


@router.post("/v1/models/{name}/plan", response_model=PlanAnswer,
             summary="plan grasps from starting hand poses (§3.2.3): kept inside the "
                     "model's cut-off, else projected onto the nearest component; fingers "
                     "by GMR")
async def plan(request: Request, body: PlanRequest, name: str = ModelName) -> Response:
    entry = service(request).registry.get(name, "grasp")
    poses = [body.pose] if isinstance(body, PlanOne) else body.poses
    plans = await _planned(entry.model.model, poses)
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
    poses = [body.pose] if isinstance(body, CompoundOne) else body.poses
    plans = await _planned(planner, poses)
    return answer({"model": "+".join(sorted({e.name for e in models.values()})),
                   "version": "+".join(e.version or "" for e in models.values()),
                   "plans": plans})
