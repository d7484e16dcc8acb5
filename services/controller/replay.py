"""A recorded robot run replayed through its controller: recorded states in, commands compared.

``pbdlab run bottle --out run.mcap`` records every turning tick (``services/controller/node.py``):
the robot's state (wrist angle, fingertip forces), the bottle sensor's torque, the command
sent and the MOSAIC responsibilities. :func:`replay_run` feeds each recorded tick's
measurements to a fresh :class:`~services.controller.bottle.TurnStepper` of a model, turn by
turn, and returns what it commands beside what was recorded. The controller is deterministic,
so the same model gives the same commands to the last bit; a changed model or controller
shows where it first departs.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from google.protobuf.message import DecodeError, Message

import schemas
from learning.errors import PbdlabError
from recorder.mcap_scan import McapScan
from recorder.reading import scan_file
from services.controller.bottle import RunConfig, TurnStepper
from services.trainer.bottle import BottleModel, load_bottle_model

__all__ = ["RunReplay", "RunReplayError", "replay_run"]

# A gap of more than this many control periods between ticks starts a new turn: within a
# turn the ticks are one period apart; release and reach take far longer.
TURN_GAP_PERIODS = 1.5


class RunReplayError(PbdlabError):
    """The file is not a recorded robot run, or the model does not fit it."""


@dataclass(frozen=True)
class RunReplay:
    """Per turning tick (n of them): recorded and replayed command and responsibilities.

    Attributes
    ----------
    t_s : (n,) s since the run's anchor (the controller's clock).
    turn : (n,) int, 1-based turn each tick belongs to.
    recorded_command, command : (n, 2), wrist torque N·m and grip force N.
    recorded_responsibilities, responsibilities : (n, K), one column per module, both at the
        recording's float32 precision.
    module_names : the K modules.
    """

    t_s: np.ndarray
    turn: np.ndarray
    recorded_command: np.ndarray
    command: np.ndarray
    recorded_responsibilities: np.ndarray
    responsibilities: np.ndarray
    module_names: tuple[str, ...]

    @property
    def max_command_error(self) -> float:
        return _max_abs(self.command - self.recorded_command)

    @property
    def max_responsibility_error(self) -> float:
        return _max_abs(self.responsibilities - self.recorded_responsibilities)

    def first_divergence(self, tolerance: float = 1e-9) -> int | None:
        """The first tick whose command or responsibilities differ by more than
        ``tolerance``; None when none does."""
        worst = np.maximum(np.abs(self.command - self.recorded_command).max(axis=1, initial=0),
                           np.abs(self.responsibilities - self.recorded_responsibilities)
                           .max(axis=1, initial=0))
        over = np.flatnonzero(~(worst <= tolerance))  # NaN counts as a divergence
        return int(over[0]) if len(over) else None


def _max_abs(d: np.ndarray) -> float:
    return float(np.max(np.abs(d))) if d.size else 0.0


@dataclass(frozen=True)
class _Tick:
    wrist_rad: float
    torque_nm: float
    grip_n: float
    command: tuple[float, float]
    responsibilities: tuple[float, ...]


def replay_run(recording: str | os.PathLike[str], model: str | os.PathLike[str] | BottleModel,
               *, rig: str | None = None) -> RunReplay:
    """Replay the turning ticks of ``recording`` through ``model``'s controller.

    The controller is the one the run used: MOSAIC, or the single GMM when the recorded
    responsibilities name only ``single``'s module. Raises :class:`RunReplayError` for a
    file without a robot run, or a model whose modules are not the recorded ones.
    """
    path = Path(recording)
    loaded = model if isinstance(model, BottleModel) else load_bottle_model(Path(model))
    scan = scan_file(path)
    rig = rig or _robot_rig(scan, path)
    names, ticks = _ticks(scan, path, rig)
    single = tuple(loaded.single.names_)
    if names == single and names != tuple(loaded.controller.names_):
        ctl = loaded.fresh(single=True)
    else:
        ctl = loaded.fresh()
    if tuple(ctl.names_) != names:
        raise RunReplayError(f"{path}: the run's modules are {', '.join(names)}; the model's "
                             f"are {', '.join(ctl.names_)}")
    stepper = TurnStepper(ctl, RunConfig.of(loaded))
    period_ns = 1e9 / stepper.cfg.rate_hz
    turn, prev_ns = 0, None
    rows, commands, lams, turns = [], [], [], []
    for stamp_ns in sorted(ticks):
        tick = ticks[stamp_ns]
        if prev_ns is None or stamp_ns - prev_ns > TURN_GAP_PERIODS * period_ns:
            stepper.begin()
            turn += 1
        prev_ns = stamp_ns
        out = stepper.step(tick.wrist_rad, tick.torque_nm, tick.grip_n)
        rows.append(tick)
        commands.append(out.command)
        lams.append(out.responsibilities)
        turns.append(turn)
    k = len(names)
    anchor = _anchor_ns(scan, rig)
    stamps = np.array(sorted(ticks), dtype=np.int64)
    return RunReplay(
        t_s=(stamps - anchor) / 1e9 if anchor is not None else (stamps - stamps[:1]) / 1e9,
        turn=np.asarray(turns, dtype=np.int64),
        recorded_command=np.array([r.command for r in rows], dtype=float).reshape(-1, 2),
        command=np.array(commands, dtype=float).reshape(-1, 2),
        recorded_responsibilities=np.array([r.responsibilities for r in rows],
                                           dtype=float).reshape(-1, k),
        # the recording keeps responsibilities as float32 (schemas.Series): compare like with like
        responsibilities=np.array(lams, dtype=np.float32).astype(float).reshape(-1, k),
        module_names=names,
    )


def _robot_rig(scan: McapScan, path: Path) -> str:
    rigs = sorted({c.topic.split("/")[1] for c in scan.channels.values()
                   if c.topic.startswith("pbd/") and c.topic.endswith("/robot/state")})
    if not rigs:
        raise RunReplayError(f"{path}: no robot run in it (no pbd/<rig>/robot/state channel; "
                             f"record one with pbdlab run bottle --out)")
    if len(rigs) > 1:
        raise RunReplayError(f"{path}: robot runs of rigs {', '.join(rigs)}; name one")
    return rigs[0]


def _payloads(scan: McapScan, topic: str, cls: type[Message], path: Path) -> list[Message]:
    ids = [cid for cid, c in scan.channels.items() if c.topic == topic]
    out: list[Message] = []
    for cid in ids:
        m = scan.messages.get(cid)
        if m is None:
            continue
        for off, n in zip(m.offset.tolist(), m.length.tolist(), strict=True):
            try:
                out.append(cls.FromString(scan.data[off:off + n]))
            except DecodeError:
                raise RunReplayError(f"{path}: a {topic} message does not parse as "
                                     f"{cls.DESCRIPTOR.full_name}") from None
    return out


def _ticks(scan: McapScan, path: Path, rig: str) -> tuple[tuple[str, ...], dict[int, _Tick]]:
    """The module names and every tick that has all four messages, by stamp (ns)."""
    base = f"pbd/{rig}"
    mosaic = [c for c in scan.channels.values() if c.topic == f"{base}/robot/mosaic"]
    if not mosaic:
        raise RunReplayError(f"{path}: no {base}/robot/mosaic channel (the responsibilities)")
    try:
        columns = json.loads(mosaic[0].metadata.get("columns", "[]"))
    except ValueError:
        columns = []
    if not columns or columns[-1] != "dominant":
        raise RunReplayError(f"{path}: {base}/robot/mosaic does not name its module columns")
    names = tuple(str(c) for c in columns[:-1])
    states = {m.stamp_ns: m for m in _payloads(scan, f"{base}/robot/state",
                                                 schemas.RobotState, path)}
    cmds = {m.stamp_ns: m for m in _payloads(scan, f"{base}/robot/command",
                                               schemas.RobotCommand, path)}
    wrenches = {m.stamp_ns: m for m in _payloads(scan, f"{base}/ft/wrench",
                                                   schemas.ForceTorque, path)}
    series = {m.t_ns: m for m in _payloads(scan, f"{base}/robot/mosaic", schemas.Series, path)}
    ticks = {}
    for stamp, st in states.items():
        cmd, w, lam = cmds.get(stamp), wrenches.get(stamp), series.get(stamp)
        if cmd is None or w is None or lam is None or len(lam.values) != len(names) + 1:
            continue
        # the world's reading: grip = the pads' forces summed in order, torque = wrench Tz
        ticks[stamp] = _Tick(st.wrist_angle_rad, w.torque_z, sum(st.fingertip_force_n),
                             (cmd.wrist_torque_nm, cmd.grip_force_n), tuple(lam.values[:-1]))
    if not ticks:
        raise RunReplayError(f"{path}: no complete turning tick (state, command, wrench and "
                             f"responsibilities with one stamp) on {base}")
    return names, ticks


def _anchor_ns(scan: McapScan, rig: str) -> int | None:
    for meta in scan.metadata:
        if meta.name == "session":
            try:
                return int(meta.metadata.get("anchor_unix_ns", ""))
            except ValueError:
                return None
    return None
