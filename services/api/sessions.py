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

from learning.errors import PbdlabError
from services.api.registry import Entry, NotFound
from services.controller.bottle import RunConfig, TurnStepper

__all__ = ["Session", "SessionTable", "TooManySessions"]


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


class SessionTable:
    def __init__(self, max_sessions: int = 64, idle_timeout_s: float = 60.0) -> None:
        self.max_sessions, self.idle_timeout_s = max_sessions, idle_timeout_s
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
        stepper = TurnStepper(ctl, cfg)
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
        return session
