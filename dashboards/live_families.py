"""The families a live view tells apart, each a rig's batch of samples into the arrays and
the loggers of its ``.rrd`` layout: a demonstration (:class:`RawFamily`, the raw layout) and a
robot run (:class:`RunFamily`, the run layout)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from google.protobuf.message import Message

import schemas
from dashboards import bottle, raw
from recorder.decode import Payloads, decode_payloads
from recorder.mcap_scan import PADDING
from recorder.raw import metadata_json

__all__ = ["DROPPED", "LIVE_LOG", "Family", "KeyBatch", "OnceLogger", "Op", "RawFamily",
           "RunFamily", "live_blueprint"]

DROPPED = "/live/dropped"
LIVE_LOG = "/live/log"
CYCLE_GAP_S = 0.05  # a run's ticks are 10 ms apart in a cycle; release and reach take longer
_MAX_PENDING = 10_000  # ticks waiting for their other parts


@dataclass(frozen=True)
class OnceLogger(raw.ColumnLogger):
    """A column logger that sends each path's static archetypes once: the loggers repeat
    them for every batch, and a served buffer keeps every static message it is sent."""

    sent: set[str] = field(default_factory=set)

    def static(self, path: str, *archetypes: rr.AsComponents) -> None:
        if path not in self.sent:
            self.sent.add(path)
            super().static(path, *archetypes)


def live_blueprint(bp: rrb.Blueprint) -> rrb.Blueprint:
    """``bp`` with a row below it: the samples the live view dropped, and its log."""
    status = rrb.Horizontal(
        rrb.TimeSeriesView(name="Live view: samples dropped", origin=DROPPED),
        rrb.TextLogView(name="Live view", origin=LIVE_LOG),
    )
    parts: list[Any] = [rrb.Vertical(bp.root_container, status, row_shares=[10, 1])]
    if hasattr(bp, "time_panel"):
        parts.append(bp.time_panel)
    return rrb.Blueprint(*parts, collapse_panels=bp.collapse_panels)


Op = Callable[[OnceLogger], None]


@dataclass
class KeyBatch:
    """One key's samples of a drain, in arrival order: receive ns (unix), payloads, schema."""

    schema: str
    receive_ns: list[int] = field(default_factory=list)
    payloads: list[bytes] = field(default_factory=list)

    def payloads_view(self) -> tuple[np.ndarray, Payloads]:
        """Receive times and payloads sorted by receive time, as the decoders take them."""
        t = np.asarray(self.receive_ns, dtype=np.int64)
        order = np.argsort(t, kind="stable")
        data = b"".join(self.payloads[i] for i in order.tolist()) + bytes(PADDING)
        ln = np.fromiter((len(self.payloads[i]) for i in order.tolist()), np.int64, len(order))
        off = np.cumsum(ln) - ln
        return t[order], Payloads(data, np.frombuffer(data, dtype=np.uint8), off, ln)


_RAW_STREAMS: dict[str, type[Message]] = {
    "ft/wrench": schemas.ForceTorque, "tactile/glove": schemas.TactileFrame,
    "kinect/skeleton": schemas.SkeletonFrame, "session": schemas.SessionEvent}


_SLOTS: dict[type[Message], str] = {schemas.ForceTorque: "wrench", schemas.TactileFrame: "tactile",
          schemas.SkeletonFrame: "skeleton", schemas.SessionEvent: "events"}


class RawFamily:
    """A rig's demonstration in the raw layout (receive time since its first sample)."""

    app_id = "pbdlab-live"

    def __init__(self, rig: str, info: Callable[[str], dict[str, Any]]) -> None:
        self.rig, self.info = rig, info

    def blueprint(self) -> rrb.Blueprint:
        return live_blueprint(raw.blueprint())

    def ops(self, batch: dict[str, KeyBatch]) -> tuple[list[Op], int, int]:
        """What to log, the samples it holds and the samples skipped."""
        kw: dict[str, Any] = {}
        poses: dict[str, Any] = {}
        shown = skipped = 0
        prefix = f"pbd/{self.rig}/"
        for key, kb in sorted(batch.items()):
            rest = key.removeprefix(prefix)
            cls: type[Message] | None = (
                schemas.FrameTransform if rest.startswith("mocap/") and len(rest) > 6
                else _RAW_STREAMS.get(rest))
            if cls is None or kb.schema != cls.DESCRIPTOR.full_name:
                skipped += len(kb.payloads)
                continue
            receive_ns, payloads = kb.payloads_view()
            stream, bad = decode_payloads(cls, key, receive_ns, payloads, self._meta(rest))
            skipped += bad
            shown += len(stream.receive_ns)
            if cls is schemas.FrameTransform:
                poses[rest.removeprefix("mocap/")] = stream
            else:
                kw[_SLOTS[cls]] = stream
        if poses:
            kw["poses"] = poses
        return ([lambda out: raw.log_streams(out, **kw)] if kw else []), shown, skipped

    def _meta(self, rest: str) -> dict[str, str]:
        """The channel metadata a recorder files (patch and joint names, areas)."""
        device, _, stream = rest.partition("/")
        if device not in ("tactile", "kinect"):
            return {}
        info = self.info(device)
        meta = {k: v for k, v in info.items() if k != "streams"}
        streams = info.get("streams")
        if isinstance(streams, dict):
            meta.update(streams.get(stream, {}))
        return metadata_json(meta)

    def index(self, start_ns: int, receive_ns: int) -> list[rr.TimeColumn]:
        since = np.array([receive_ns - start_ns], dtype="timedelta64[ns]")
        return [rr.TimeColumn(raw.RECEIVE_TIME, duration=since)]

    def finish(self) -> list[Op]:
        return []


@dataclass
class _Cycle:
    """The turning cycle a robot run is in, for its note when it ends."""

    index: int
    start_s: float
    base_rad: float  # displacement before this cycle
    turned_rad: float = 0.0
    peak_torque_nm: float = 0.0
    lam_sum: np.ndarray | None = None


class RunFamily:
    """A robot run in the run layout: the ticks of ``robot/state``, ``ft/wrench`` and
    ``robot/mosaic`` joined by stamp. The bus carries the wrist's displacement, not the
    cap's (which only the simulator knows), so the displacement is the wrist's, accumulated
    over cycles; a new cycle starts where the ticks pause (release and reach)."""

    app_id = "pbdlab-live-run"

    def __init__(self, rig: str, info: Callable[[str], dict[str, Any]], anchor_ns: int | None
                 ) -> None:
        self.rig, self.info, self.anchor_ns = rig, info, anchor_ns
        self._names: list[str] | None = None
        self._pending: dict[int, list[Any]] = {}
        self._cycle: _Cycle | None = None
        self._tick_t = 0.0  # the last tick's time, s since the anchor
        self._last: tuple[float, float] = (0.0, 0.0)  # the last tick's t, s, and mrad

    def blueprint(self) -> rrb.Blueprint:
        return live_blueprint(bottle.blueprint())

    def names(self, k: int) -> list[str]:
        if self._names is None:
            streams = self.info("robot").get("streams", {})
            cols = streams.get("mosaic", {}).get("columns", []) if isinstance(streams, dict) else []
            self._names = [str(c) for c in cols[:-1]] if len(cols) == k + 1 else []
        if len(self._names) != k:
            self._names = [f"module_{j + 1}" for j in range(k)]
        return self._names

    def ops(self, batch: dict[str, KeyBatch]) -> tuple[list[Op], int, int]:
        prefix = f"pbd/{self.rig}/"
        skipped = 0
        parts: dict[str, tuple[type[Message], int]] = {
            "robot/state": (schemas.RobotState, 0), "ft/wrench": (schemas.ForceTorque, 1),
            "robot/mosaic": (schemas.Series, 2)}
        for key, kb in batch.items():
            rest = key.removeprefix(prefix)
            cls, slot = parts.get(rest, (Message, -1))
            if slot < 0 or kb.schema != cls.DESCRIPTOR.full_name:
                skipped += len(kb.payloads) if rest != "session" else 0
                continue
            _, p = kb.payloads_view()
            msgs: list[Any]
            msgs, ok = p.parse(cls, np.arange(len(p)))
            skipped += len(p) - len(ok)
            for m in msgs:
                stamp = m.t_ns if cls is schemas.Series else m.stamp_ns
                self._pending.setdefault(int(stamp), [None, None, None])[slot] = m
        ready = sorted(s for s, v in self._pending.items() if all(x is not None for x in v))
        ticks = [self._pending.pop(s) + [s] for s in ready]
        # A tick whose parts never all come is let go after 2 s of stamps, or when too many
        # wait (a robot that publishes no responsibilities is not a run this layout shows).
        late = [s for s in self._pending if ready and s < ready[-1] - 2_000_000_000]
        late += sorted(self._pending)[:max(0, len(self._pending) - _MAX_PENDING)]
        for s in set(late):
            del self._pending[s]
            skipped += 1
        return self._log(ticks), 3 * len(ticks), skipped

    def _log(self, ticks: list[list[Any]]) -> list[Op]:
        if not ticks:
            return []
        if self.anchor_ns is None:
            self.anchor_ns = int(ticks[0][3])
        n = len(ticks)
        t = np.array([(tk[3] - self.anchor_ns) / 1e9 for tk in ticks])
        wrist = np.array([tk[0].wrist_angle_rad for tk in ticks])
        grip = np.array([sum(tk[0].fingertip_force_n) for tk in ticks])
        torque = np.array([tk[1].torque_z for tk in ticks])
        values = np.array([list(tk[2].values) for tk in ticks], dtype=float)
        lam = values[:, :-1]
        names = self.names(lam.shape[1])
        cycle = np.empty(n, dtype=np.int64)
        disp = np.empty(n)
        notes: list[tuple[float, str]] = []
        c = self._cycle
        for i in range(n):
            if c is None or t[i] - self._tick_t > CYCLE_GAP_S or wrist[i] < c.turned_rad - 0.1:
                if c is not None:
                    notes.append(self._note(c, names))
                base = 0.0 if c is None else c.base_rad + c.turned_rad
                c = _Cycle(1 if c is None else c.index + 1, float(t[i]), base,
                           lam_sum=np.zeros(lam.shape[1]))
            c.turned_rad = max(c.turned_rad, float(wrist[i]))
            c.peak_torque_nm = max(c.peak_torque_nm, float(torque[i]))
            assert c.lam_sum is not None
            c.lam_sum += lam[i]
            cycle[i], disp[i] = c.index, c.base_rad + wrist[i]
            self._tick_t = float(t[i])
        self._cycle = c
        self._last = (float(t[-1]), float(np.round(disp[-1] * 1e3)))
        ops: list[Op] = [lambda out: bottle.log_ticks(
            out, t_s=t, cap_rad=disp, cycle=cycle, turning=np.ones(n, dtype=bool),
            torque_nm=torque, grip_n=grip, responsibilities=lam, module_names=names)]
        return ops + self._notes(notes)

    @staticmethod
    def _note(c: _Cycle, names: list[str]) -> tuple[float, str]:
        dominant = names[int(np.argmax(c.lam_sum))] if c.lam_sum is not None else ""
        return c.start_s, (f"cycle {c.index}: turned {c.turned_rad:.2f} rad, peak torque "
                           f"{c.peak_torque_nm:.2f} N·m, dominant {dominant}")

    @staticmethod
    def _notes(notes: list[tuple[float, str]]) -> list[Op]:
        if not notes:
            return []
        starts, texts = [s for s, _ in notes], [x for _, x in notes]
        return [lambda out: bottle.log_cycle_notes(out, starts, texts)]

    def index(self, start_ns: int, receive_ns: int) -> list[rr.TimeColumn]:
        t, mrad = self._last
        return [rr.TimeColumn(bottle.TIME, duration=np.array([round(t * 1e9)],
                                                             dtype="timedelta64[ns]")),
                rr.TimeColumn(bottle.DISPLACEMENT, sequence=np.array([int(mrad)]))]

    def finish(self) -> list[Op]:
        """The note of the cycle the run ended in."""
        c, self._cycle = self._cycle, None
        if c is None or c.lam_sum is None:
            return []
        return self._notes([self._note(c, self.names(len(c.lam_sum)))])


Family = RawFamily | RunFamily
