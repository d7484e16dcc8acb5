"""The FastAPI application: :func:`create_app` builds it around one :class:`Service`.

Errors: a body that fails validation is 422 with the field's path (FastAPI's own shape); an
error the application layer raises on purpose (a :class:`~learning.errors.PbdlabError`) is
422 in the same shape, or 404 (no such model, dataset, session, job), or 409 (a model of
another kind, one that does not load, every session slot taken); a body over
``max_body_bytes`` is 413; a missing or wrong token 401. Every route documents these, so a
client (and schemathesis) can rely on them.

Metrics (``GET /metrics``, Prometheus text): ``pbdlab_http_request_duration_seconds`` by
method, route template and status; ``pbdlab_sessions_open``; ``pbdlab_jobs`` by state;
``pbdlab_models`` by kind.
"""

from __future__ import annotations

import hmac
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import orjson
from fastapi import Depends, FastAPI, Request
from fastapi.exceptions import HTTPException, RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi_offline import FastAPIOffline
from prometheus_client import CollectorRegistry, Histogram
from prometheus_client.core import GaugeMetricFamily
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from learning.errors import PbdlabError
from services.api.bodies import Problem
from services.api.registry import NotFound, Registry, WrongKind
from services.api.sessions import SessionTable, TooManySessions

__all__ = ["ERRORS", "Service", "ServiceConfig", "create_app"]

MiB = 1 << 20


@dataclass(frozen=True)
class ServiceConfig:
    """What ``pbdlab serve`` was asked for."""

    models: Path
    data: Path | None = None  # the datasets training jobs may read
    token: str | None = None  # every route but /healthz needs it when set
    max_sessions: int = 64
    idle_timeout_s: float = 60.0
    max_jobs: int = 1
    max_body_bytes: int = 64 * MiB
    cors_origins: tuple[str, ...] = ()


@dataclass
class Service:
    """The state the routes share: registry, sessions, jobs, metrics."""

    config: ServiceConfig
    registry: Registry
    sessions: SessionTable
    jobs: Any = None  # services.api.jobs.JobManager
    metrics: CollectorRegistry = field(default_factory=CollectorRegistry)


def service(request: Request) -> Service:
    svc: Service = request.app.state.service
    return svc


# The error answers every route may give besides its own.
ERRORS: dict[int | str, dict[str, Any]] = {
    400: {"model": Problem, "description": "the body cannot be read (not UTF-8 JSON text)"},
    401: {"model": Problem, "description": "no or wrong bearer token (when the service has "
                                           "one)"},
    404: {"model": Problem, "description": "no such model, dataset, session or job"},
    409: {"model": Problem, "description": "a model of another kind, one that does not load, "
                                           "or no session slot free"},
    413: {"model": Problem, "description": "the body is larger than the service accepts"},
}

_bearer = HTTPBearer(auto_error=False, description="the token in the file given to "
                                                   "pbdlab serve --token-file")


def require_token(request: Request,
                  creds: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
                  ) -> None:
    token = request.app.state.service.config.token
    if token is None:
        return
    given = creds.credentials if creds is not None else ""
    if not hmac.compare_digest(given.encode(), token.encode()):  # constant time
        raise HTTPException(401, "a bearer token is required (Authorization: Bearer …)",
                            headers={"WWW-Authenticate": "Bearer"})


def _problem(status: int) -> Any:
    async def handler(request: Request, exc: Exception) -> JSONResponse:
        return JSONResponse({"detail": str(exc)}, status_code=status)
    return handler


async def _invalid(request: Request, exc: Exception) -> JSONResponse:
    """FastAPI's 422 without the offending input: it may hold NaN (which JSON cannot carry)
    or ten thousand poses; the path and the message say what was wrong."""
    assert isinstance(exc, RequestValidationError)
    return JSONResponse({"detail": [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg")),
                                     "type": str(e.get("type"))} for e in exc.errors()]},
                        status_code=422)


async def _unprocessable(request: Request, exc: Exception) -> JSONResponse:
    """An error the application layer raised on purpose: FastAPI's 422 shape."""
    return JSONResponse({"detail": [{"loc": ["body"], "msg": str(exc), "type": "value_error"}]},
                        status_code=422)


class _Metrics:
    """Pure ASGI: the request's duration by method, route template and status."""

    def __init__(self, app: ASGIApp, histogram: Histogram) -> None:
        self.app, self.histogram = app, histogram

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        t0 = time.perf_counter()
        status = [500]

        async def sending(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, sending)
        finally:
            route = scope.get("route")
            path = getattr(route, "path", None) or "unmatched"
            self.histogram.labels(scope["method"], path, str(status[0])).observe(
                time.perf_counter() - t0)


_STARLETTE_413 = (b"Content Too Large", b'{"detail":"Content Too Large"}')


class _UniformTooLarge:
    """Starlette's body-limit 413, plain text for a declared Content-Length over the limit
    and a bare JSON "Content Too Large" for a streamed body, as the documented
    ``{"detail": ...}`` naming the limit in force (the route's or the service's)."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        held: list[Message] = []

        async def send_uniform(message: Message) -> None:
            if message["type"] == "http.response.start" and message["status"] == 413:
                held.append(message)
                return
            if not held:
                await send(message)
                return
            held.append(message)
            if message.get("more_body", False):
                return
            body = b"".join(m.get("body", b"") for m in held[1:])
            if body not in _STARLETTE_413:
                for m in held:
                    await send(m)
                return
            limit = scope.get("starlette.max_body_size")  # the limiter's, while it answers
            text = orjson.dumps({"detail": f"the body is larger than the {limit} bytes this "
                                           f"route accepts" if limit is not None
                                 else "the body is larger than this route accepts"})
            await send({"type": "http.response.start", "status": 413, "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(text)).encode())]})
            await send({"type": "http.response.body", "body": text})

        await self.app(scope, receive, send_uniform)


class _Gauges:
    """Sessions open, jobs by state, models by kind: read when Prometheus scrapes."""

    def __init__(self, svc: Service) -> None:
        self.svc = svc

    def collect(self) -> Iterator[GaugeMetricFamily]:
        yield GaugeMetricFamily("pbdlab_sessions_open", "bottle control sessions open",
                                value=len(self.svc.sessions))
        jobs = GaugeMetricFamily("pbdlab_jobs", "training jobs by state", labels=["state"])
        counts = self.svc.jobs.counts() if self.svc.jobs is not None else {}
        for state in ("queued", "running", "done", "failed", "cancelled"):
            jobs.add_metric([state], counts.get(state, 0))
        yield jobs
        models = GaugeMetricFamily("pbdlab_models", "models in the registry by kind",
                                   labels=["kind"])
        kinds: dict[str, int] = {}
        for e in self.svc.registry.entries():
            kinds[e.kind or "unknown"] = kinds.get(e.kind or "unknown", 0) + 1
        for kind, n in sorted(kinds.items()):
            models.add_metric([kind], n)
        yield models


def create_app(config: ServiceConfig) -> FastAPI:
    """The service over ``config.models``; the registry is scanned before it answers."""
    from services.api.routes import ROUTERS

    registry = Registry(config.models)
    registry.scan()
    svc = Service(config, registry, SessionTable(config.max_sessions, config.idle_timeout_s))
    if config.data is not None:
        from services.api.jobs import JobManager

        svc.jobs = JobManager(config, on_done=registry.scan)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        yield
        if svc.jobs is not None:
            svc.jobs.close()  # running jobs end; nothing half-written is registered

    # fastapi-offline: the docs page with Swagger UI's files served from the package, not a
    # CDN; a lab network often has no way out.
    app = FastAPIOffline(
        title="pbdlab", version="0.1.0", lifespan=lifespan, max_body_size=config.max_body_bytes,
        description="The learnt models of pbdlab over HTTP: grasp planning (thesis ch. 3), "
                    "the bottle controller's control sessions (ch. 4), motion primitives "
                    "(ch. 5) and training jobs. Units are SI (m, rad, N, N·m, s) unless a "
                    "field says otherwise.")
    app.state.service = svc
    # Every 413 in the documented shape: Starlette's body limit answers a declared
    # Content-Length over it in plain text, a streamed body in JSON. (FastAPIOffline is a
    # function, so the stack is wrapped on the instance, where Starlette builds it lazily.)
    build = app.build_middleware_stack
    setattr(app, "build_middleware_stack",  # noqa: B010
            lambda: _UniformTooLarge(build()))
    histogram = Histogram("pbdlab_http_request_duration_seconds",
                          "HTTP request duration by method, route and status",
                          ["method", "route", "status"], registry=svc.metrics,
                          buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25,
                                   0.5, 1.0, 2.5, 5.0, 10.0))
    svc.metrics.register(_Gauges(svc))  # type: ignore[arg-type]
    app.add_middleware(_Metrics, histogram=histogram)
    if config.cors_origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(CORSMiddleware, allow_origins=list(config.cors_origins),
                           allow_methods=["*"], allow_headers=["*"])
    app.add_exception_handler(NotFound, _problem(404))
    app.add_exception_handler(WrongKind, _problem(409))
    app.add_exception_handler(TooManySessions, _problem(409))
    app.add_exception_handler(PbdlabError, _unprocessable)
    app.add_exception_handler(RequestValidationError, _invalid)
    # The token guards every route but /healthz, and the OpenAPI document says so only when
    # the service has one: a schema that demands a header nobody checks would lie.
    errors = ERRORS if config.token else {k: v for k, v in ERRORS.items() if k != 401}
    for router, guarded in ROUTERS:
        deps = [Depends(require_token)] if guarded and config.token else []
        app.include_router(router, dependencies=deps, responses=errors if guarded else None)
    return app
