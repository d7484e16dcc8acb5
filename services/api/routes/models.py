"""The registry: ``GET /v1/models``, ``GET /v1/models/{name}``, ``POST /v1/models/reload``."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Path, Request
from fastapi.concurrency import run_in_threadpool

from services.api.app import service
from services.api.bodies import NAME_PATTERN
from services.api.routes._answer import JsonRoute

router = APIRouter(prefix="/v1/models", tags=["models"], route_class=JsonRoute)

ModelName = Path(pattern=NAME_PATTERN, description="the model folder's name under --models",
                 examples=["cylinder1"])


@router.get("", summary="every model: kind, version (sha256 of its arrays), created, what "
                        "it was trained on, its inputs and outputs with units")
async def list_models(request: Request) -> dict[str, Any]:
    svc = service(request)
    return {"root": str(svc.registry.root),
            "models": [e.describe() for e in svc.registry.entries()]}


@router.post("/reload", summary="rescan the models folder: a replaced folder is a new "
                                "version; open sessions keep theirs")
async def reload(request: Request) -> dict[str, Any]:
    svc = service(request)
    found = await run_in_threadpool(svc.registry.scan)
    return {"models": [e.describe() for e in found.values()]}


@router.get("/{name}", summary="one model")
async def get_model(request: Request, name: str = ModelName) -> dict[str, Any]:
    entry = service(request).registry.get(name, ready=False)
    return entry.describe()
