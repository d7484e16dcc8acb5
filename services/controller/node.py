"""The robot on Zenoh: state, commands, the bottle's F/T sensor and the module weights.

A run is announced like a demonstration (START, DEVICE_DONE, STOP on ``pbd/<rig>/session``)
so ``pbdlab record --until-stop`` records it and knows when it has every sample. Keys:

- ``pbd/<rig>/robot/state`` (``pbdlab.RobotState``): arm joints, fingertip forces, wrist angle;
- ``pbd/<rig>/robot/command`` (``pbdlab.RobotCommand``): wrist torque and grip force sent;
- ``pbd/<rig>/ft/wrench`` (``pbdlab.ForceTorque``): the sensor under the bottle;
- ``pbd/<rig>/robot/mosaic`` (``pbdlab.Series``): responsibilities per module, columns named
  in the channel metadata (``@info/robot`` queryable), then the dominant module's index.

Stamps are the controller's clock (world time of the simulation, from the START anchor).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh

import schemas
from services.sensors.player import declare_publisher, reply_json

__all__ = ["RobotNode", "RunSession"]


@dataclass(frozen=True)
class RunSession:
    """What START announces for a robot run; ``setup`` e.g. ``b1c5``, trial = run number."""

    rig: str
    setup: str
    trial: int = 1
    operator: str = "controller"

    @property
    def session_id(self) -> str:
        return f"{self.setup}_t{self.trial}"


@dataclass
class RobotNode:
    """Publishers for one run on an open zenoh session; use as a context manager."""

    session: zenoh.Session
    run: RunSession
    joint_names: Sequence[str]
    module_names: Sequence[str]
    anchor_unix_ns: int = field(default_factory=time.time_ns)
    _pubs: dict[str, zenoh.Publisher] = field(default_factory=dict, init=False)
    _seq: dict[str, int] = field(default_factory=dict, init=False)
    _decl: list[Any] = field(default_factory=list, init=False)

    def __enter__(self) -> RobotNode:
        rig = self.run.rig
        streams = {"robot/state": schemas.RobotState, "robot/command": schemas.RobotCommand,
                   "ft/wrench": schemas.ForceTorque, "robot/mosaic": schemas.Series,
                   "session": schemas.SessionEvent}
        for name, cls in streams.items():
            self._pubs[name] = declare_publisher(self.session, f"pbd/{rig}/{name}", cls)
            self._seq[name] = 0
        robot_info = {"nominal_rate_hz": 100.0, "joint_names": list(self.joint_names),
                      "units": "rad, rad/s, N·m, N",
                      "streams": {"mosaic": {"columns": [*self.module_names, "dominant"]}}}
        ft_info = {"nominal_rate_hz": 100.0, "mount": "under the bottle",
                   "units": "N, N·m; Tz positive opening"}
        session_info = {"session_id": self.run.session_id, "robot_run": True}
        for device, info in (("robot", robot_info), ("ft", ft_info), ("session", session_info)):
            self._decl.append(self.session.declare_queryable(f"pbd/{rig}/@info/{device}",
                                                             reply_json(info)))
        self._decl.append(self.session.liveliness().declare_token(f"pbd/{rig}/@alive/robot"))
        self._event(schemas.SessionEvent.START)
        return self

    def __exit__(self, *exc: object) -> None:
        self.finish()

    def _stamp(self, t_s: float) -> int:
        return self.anchor_unix_ns + int(round(t_s * 1e9))

    def _put(self, name: str, msg: Any, stamp_ns: int) -> None:
        seq = self._seq[name]
        self._pubs[name].put(msg.SerializeToString(),
                             attachment=schemas.pack_attachment(seq, stamp_ns))
        self._seq[name] = seq + 1

    def _event(self, kind: schemas.SessionEvent.Kind, **extra: Any) -> None:
        now = time.time_ns()
        ev = schemas.SessionEvent(stamp_ns=now, seq=self._seq["session"], kind=kind,
                                  rig=self.run.rig, setup=self.run.setup, trial=self.run.trial,
                                  session_id=self.run.session_id,
                                  anchor_unix_ns=self.anchor_unix_ns, operator=self.run.operator,
                                  **extra)
        self._put("session", ev, now)

    def publish(self, t_s: float, *, state: schemas.RobotState, command: schemas.RobotCommand,
                wrench: Sequence[float], responsibilities: Sequence[float] | np.ndarray,
                dominant: int) -> None:
        """One control tick's messages, stamped ``t_s`` world seconds after the anchor."""
        stamp = self._stamp(t_s)
        for name, msg in (("robot/state", state), ("robot/command", command)):
            msg.stamp_ns, msg.seq = stamp, self._seq[name]
            self._put(name, msg, stamp)
        fx, fy, fz, tx, ty, tz = (float(v) for v in wrench)
        self._put("ft/wrench", schemas.ForceTorque(
            stamp_ns=stamp, seq=self._seq["ft/wrench"], force_x=fx, force_y=fy, force_z=fz,
            torque_x=tx, torque_y=ty, torque_z=tz), stamp)
        self._put("robot/mosaic", schemas.Series(
            t_ns=stamp, values=[*map(float, responsibilities), float(dominant)]), stamp)

    def published(self) -> dict[str, int]:
        """Samples published per key so far (session events excluded)."""
        return {f"pbd/{self.run.rig}/{k}": n for k, n in self._seq.items() if k != "session"}

    def finish(self) -> None:
        """DEVICE_DONE and STOP with the counts, then undeclare everything (idempotent)."""
        if not self._pubs:
            return
        counts = self.published()
        self._event(schemas.SessionEvent.DEVICE_DONE, device="robot", published=counts)
        self._event(schemas.SessionEvent.STOP, published=counts)
        for p in self._pubs.values():
            p.undeclare()
        for d in self._decl:
            d.undeclare()
        self._pubs.clear()
        self._decl.clear()
