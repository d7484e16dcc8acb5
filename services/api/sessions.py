"""Bottle control sessions: each one its own MOSAIC filter state, desired motion and limits.

A session holds the model it was opened on (the loaded object, not the folder), so a model
replaced on disk and rescanned does not change a session that is open; it is closed by
``DELETE`` or after ``idle_timeout_s`` without a step. At most ``max_sessions`` are open;
one more is refused (409) until one closes or expires. An expired id is answered 404 saying
so (the last 4096 expired ids are remembered for that).
"""

from __future__ import annotations

import copy
import dataclasses
import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import schemas
from learning.errors import PbdlabError
from services.api.registry import Entry, NotFound
from services.controller.bottle import RunConfig, Tick, TurnStepper

__all__ = ["Session", "SessionTable", "StepLog", "TooManySessions"]


class TooManySessions(PbdlabError):
    """Every session slot is taken (409)."""


@dataclass
class Session:
    id: str
    model: str
    version: str
    stepper: TurnStepper
    config: RunConfig
    last_used: float
    ticks: int = 0
    lock: threading.Lock = dataclasses.field(default_factory=threading.Lock)

    def describe(self, idle_timeout_s: float) -> dict[str, Any]:
        c = self.config
        return {"id": self.id, "model": self.model, "version": self.version,
                "modules": list(self.stepper.names), "rate_hz": c.rate_hz,
                "turn_rad": c.turn_rad, "max_turn_s": c.max_turn_s, "min_cycles": c.min_cycles,
                "max_cycles": c.max_cycles, "grip_per_torque": c.grip_per_torque,
                "rate_by_s_rad_s": [float(v) for v in c.rate_by_s_rad_s],
                "max_torque_nm": c.max_torque_nm, "max_grip_n": c.max_grip_n,
                "idle_timeout_s": idle_timeout_s}


class StepLog:
    """Every control session's ticks offered to a live view (``pbdlab serve --rerun``) as a
    robot run of its own, rig ``serve-<id>``: the displacement, torque and grip it was given
    and the responsibilities it answered, as :class:`services.controller.node.RobotNode`
    puts them on the bus. The view takes them through its ring: a step never waits for it."""

    def __init__(self, view: Any) -> None:
        self.view = view


class _LoggedStepper(TurnStepper):
    """A session's stepper that offers each tick to a :class:`StepLog`. Ticks are stamped
    at the controller's rate from the session's opening; a new turn (``begin``) leaves a
    gap on that clock, where the view starts a new cycle."""

    def __init__(self, ctl: Any, cfg: RunConfig, log: StepLog) -> None:
        super().__init__(ctl, cfg)
        self._log, self._rig, self._tick = log, "", 0
        self._anchor_ns = time.time_ns()

    def opened(self, session: Session) -> None:
        self._rig = f"serve-{session.id[:8]}"
        self._log.view.offer_info(self._rig, "robot", {"streams": {
            "mosaic": {"columns": [*self.names, "dominant"]}}})
        self._event(schemas.SessionEvent.START, session)

    def closed(self, session: Session) -> None:
        self._event(schemas.SessionEvent.STOP, session)

    def _event(self, kind: int, session: Session) -> None:
        self._log.view.offer(f"pbd/{self._rig}/session", schemas.SessionEvent(
            stamp_ns=time.time_ns(), kind=kind, rig=self._rig, setup=session.model,  # type: ignore[arg-type]
            session_id=f"{session.model}-{session.id[:8]}", anchor_unix_ns=self._anchor_ns,
            operator="controller"))

    def begin(self) -> None:
        super().begin()
        self._tick += 50

    def step(self, displacement_rad: float, torque_nm: float, grip_n: float) -> Tick:
        tick = super().step(displacement_rad, torque_nm, grip_n)
        if self._rig:
            stamp = self._anchor_ns + round(self._tick * 1e9 / self.cfg.rate_hz)
            lam = [float(v) for v in tick.responsibilities]
            dominant = float(max(range(len(lam)), key=lam.__getitem__)) if lam else 0.0
            view, key = self._log.view, f"pbd/{self._rig}"
            view.offer(f"{key}/robot/state", schemas.RobotState(
                stamp_ns=stamp, seq=self._tick, wrist_angle_rad=float(displacement_rad),
                fingertip_force_n=[float(grip_n)], mode="turn"))
            view.offer(f"{key}/ft/wrench", schemas.ForceTorque(
                stamp_ns=stamp, seq=self._tick, torque_z=float(torque_nm)))
            view.offer(f"{key}/robot/mosaic", schemas.Series(t_ns=stamp, values=[*lam, dominant]))
        self._tick += 1
        return tick


class SessionTable:
    def __init__(self, max_sessions: int = 64, idle_timeout_s: float = 60.0) -> None:
        self.max_sessions, self.idle_timeout_s = max_sessions, idle_timeout_s
        self.step_log: StepLog | None = None  # pbdlab serve --rerun
        self._open: dict[str, Session] = {}
        self._expired: OrderedDict[str, None] = OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        """Sessions open (idle ones past the timeout are closed first)."""
        with self._lock:
            self._sweep(time.monotonic())
            return len(self._open)

    def _sweep(self, now: float) -> None:
        for sid in [s.id for s in self._open.values()
                    if now - s.last_used > self.idle_timeout_s]:
            del self._open[sid]
            self._expired[sid] = None
        while len(self._expired) > 4096:
            self._expired.popitem(last=False)

    def open(self, entry: Entry, *, single: bool = False, max_torque_nm: float | None = None,
             max_grip_n: float | None = None) -> Session:
        """A fresh controller on ``entry``'s loaded bottle model."""
        model = entry.model
        ctl = copy.copy(model.single if single else model.controller)  # its own filter state
        cfg = RunConfig.of(model)
        cfg = dataclasses.replace(
            cfg, max_torque_nm=min(cfg.max_torque_nm, max_torque_nm or cfg.max_torque_nm),
            max_grip_n=min(cfg.max_grip_n, max_grip_n or cfg.max_grip_n))
        stepper = (TurnStepper(ctl, cfg) if self.step_log is None
                   else _LoggedStepper(ctl, cfg, self.step_log))
        stepper.begin()
        now = time.monotonic()
        with self._lock:
            self._sweep(now)
            if len(self._open) >= self.max_sessions:
                raise TooManySessions(f"all {self.max_sessions} control sessions are open; "
                                      f"close one (DELETE) or wait {self.idle_timeout_s:g} s "
                                      f"for an idle one to expire")
            session = Session(secrets.token_hex(16), entry.name, str(entry.version), stepper,
                              cfg, now)
            self._open[session.id] = session
        if isinstance(stepper, _LoggedStepper):
            stepper.opened(session)
        return session

    def get(self, sid: str, model: str) -> Session:
        """The open session ``sid`` of ``model``; a step's hot path, so only this session's
        idle time is checked (the others are swept when a session opens)."""
        now = time.monotonic()
        with self._lock:
            session = self._open.get(sid)
            if session is not None and now - session.last_used > self.idle_timeout_s:
                del self._open[sid]
                self._expired[sid] = None
                session = None
            if session is None or session.model != model:
                if sid in self._expired:
                    raise NotFound(f"session {sid}: expired after {self.idle_timeout_s:g} s "
                                   f"without a step; open a new one")
                raise NotFound(f"session {sid!r}: no such session of model {model!r}")
            session.last_used = now
            return session

    def close(self, sid: str, model: str) -> Session:
        session = self.get(sid, model)
        with self._lock:
            self._open.pop(sid, None)
        if isinstance(session.stepper, _LoggedStepper):
            session.stepper.closed(session)
        return session
