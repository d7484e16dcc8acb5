"""``/healthz`` (alive), ``/readyz`` (registry loaded), ``/metrics`` (Prometheus)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

from services.api.app import service
from services.api.routes._answer import JsonRoute

# no token on this one: a load balancer's liveness probe
router = APIRouter(tags=["health"], route_class=JsonRoute)
guarded = APIRouter(tags=["health"], route_class=JsonRoute)


@router.get("/healthz", summary="the process answers (no token needed)")
async def healthz() -> dict[str, str]:
    return {"status": "ok"}


@guarded.get("/readyz", summary="the registry is loaded: models by state (refused: a "
                               "changed folder refused, its last good version served)")
async def readyz(request: Request) -> dict[str, Any]:
    svc = service(request)
    entries = svc.registry.entries()
    return {"ready": svc.registry.scans > 0,
            "models": sum(e.error is None for e in entries),
            "broken": sum(e.error is not None for e in entries),
            "refused": sum(e.refused is not None for e in entries),
            "jobs": svc.jobs is not None}


@guarded.get("/metrics", summary="Prometheus text format: latency per route, sessions, jobs",
             responses={200: {"content": {CONTENT_TYPE_LATEST: {}},
                              "description": "Prometheus exposition format"}},
             response_class=Response)
async def metrics(request: Request) -> Response:
    return Response(generate_latest(service(request).metrics), media_type=CONTENT_TYPE_LATEST)
