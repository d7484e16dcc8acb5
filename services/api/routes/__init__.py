"""The service's routes, one module per family; ``(router, needs the token)`` in order."""

from __future__ import annotations

from fastapi import APIRouter

from services.api.routes import bottle, boxes, grasp, health, jobs, models

__all__ = ["ROUTERS"]

ROUTERS: list[tuple[APIRouter, bool]] = [
    (health.router, False),
    (health.guarded, True),
    (models.router, True),
    (grasp.router, True),
    (bottle.router, True),
    (boxes.router, True),
    (jobs.router, True),
]
