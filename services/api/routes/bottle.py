"""Bottle control sessions (thesis ch. 4, Algorithm 2's TURNING over HTTP): open one, step
it once per 100 Hz tick with what the robot measured, close it."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi import Path as PathParam
from fastapi.responses import Response

from services.api.app import service
from services.api.bodies import SessionAnswer, SessionSettings, StepAnswer, StepRequest
from services.api.routes._answer import JsonRoute, answer
from services.api.routes.models import ModelName

router = APIRouter(prefix="/v1/models/{name}/sessions", tags=["bottle"],
                   route_class=JsonRoute)

SessionId = PathParam(pattern=r"^[0-9a-f]{32}$", description="the id POST …/sessions gave",
                      examples=["0123456789abcdef0123456789abcdef"])


@router.post("", status_code=201, response_model=SessionAnswer,
             summary="open a control session: its own MOSAIC filter, the desired motion v(s), "
                     "the hand's limits; closed by DELETE or after the idle timeout")
async def open_session(request: Request, body: SessionSettings | None = None,
                       name: str = ModelName) -> Response:
    svc = service(request)
    settings = body or SessionSettings()
    entry = svc.registry.get(name, "bottle")
    session = svc.sessions.open(entry, single=settings.single,
                                max_torque_nm=settings.max_torque_nm,
                                max_grip_n=settings.max_grip_n)
    return answer(session.describe(svc.sessions.idle_timeout_s), 201)


@router.post("/{sid}/step", response_model=StepAnswer,
             summary="one 100 Hz tick: the robot's measured state in, the command and the "
                     "responsibilities out (Eqs. 4.4–4.5 plus the compensational torque)")
async def step(request: Request, body: StepRequest, name: str = ModelName,
               sid: str = SessionId) -> Response:
    session = service(request).sessions.get(sid, name)
    s = body.state
    with session.lock:  # one tick at a time per session
        if body.reset:
            session.stepper.begin()
        tick = session.stepper.step(s.displacement, s.torque, s.grip)
        session.ticks += 1
        n = session.ticks
    names = session.stepper.names
    lam = tick.responsibilities.tolist()
    return answer({"command": {"torque": tick.command[0], "grip": tick.command[1]},
                   "responsibilities": dict(zip(names, lam, strict=True)),
                   "outside": tick.outside,
                   "dominant": names[max(range(len(lam)), key=lam.__getitem__)],
                   "tick": n})


@router.delete("/{sid}", summary="close the session")
async def close_session(request: Request, name: str = ModelName,
                        sid: str = SessionId) -> dict[str, object]:
    session = service(request).sessions.close(sid, name)
    return {"id": session.id, "closed": True, "ticks": session.ticks}
