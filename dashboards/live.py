"""The live view: what crosses the bus, in Rerun while it happens, through the loggers that
write the ``.rrd`` files (:func:`dashboards.raw.log_streams`, :func:`dashboards.bottle.log_ticks`).

A slow or absent viewer never slows anything else. The zenoh callback only appends to a
bounded ring (:data:`RING_SIZE` samples) and drops the oldest when it is full, counting what it
dropped. A drain thread empties the ring every :data:`DRAIN_INTERVAL_S`, groups the samples by
rig and key, decodes each key's batch into the arrays of :mod:`recorder.arrays` with the
recorder's decoders, writes them to the ``.rrd`` file, and hands them to a viewer thread
through a second bounded queue (:data:`VIEWER_QUEUE` drains; the oldest dropped and counted).
The file and the viewer are separate recording streams of the same recording, because Rerun
holds back every sink of a stream behind a stalled gRPC connection. Closing waits at most
:data:`CLOSE_TIMEOUT_S` for the viewer.

Families, by rig (``pbd/<rig>/...``): a robot run (a rig with ``robot/*`` keys, a START from
the controller, or ``robot_run`` in its session info) in the run layout of
:mod:`dashboards.bottle`; any other rig in the raw layout of :mod:`dashboards.raw`. Each
session (START) is its own recording. Grasp plans and box lifts publish nothing on the bus;
their commands log through :meth:`LiveView.log_once` into the same sinks.

The families are in :mod:`dashboards.live_families`, the target and the viewer's processes in
:mod:`dashboards.live_viewer`.
"""

from __future__ import annotations

import json
import logging
import re
import threading
import time
import uuid
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import rerun as rr
import rerun.blueprint as rrb

import schemas

if TYPE_CHECKING:
    from recorder.capture import InfoAsks
from dashboards.live_families import (
    DROPPED,
    LIVE_LOG,
    Family,
    KeyBatch,
    OnceLogger,
    Op,
    RawFamily,
    RunFamily,
)
from dashboards.live_viewer import LiveError, RerunTarget, Viewer, parse_viewer
from dashboards.rrd import RrdWriteError, send_properties

__all__ = ["DROPPED", "LiveError", "LiveStats", "LiveView", "RerunTarget", "describe",
           "parse_viewer"]

log = logging.getLogger(__name__)

RING_SIZE = 1 << 16  # samples between two drains; at the rig's max speed about 0.5 s
DRAIN_INTERVAL_S = 0.1
VIEWER_QUEUE = 50  # drains waiting for the viewer (5 s at the drain interval)
CLOSE_TIMEOUT_S = 3.0
INFO_TIMEOUT_S = 1.0


@dataclass
class LiveStats:
    """What the view received and what it could not show.

    ``dropped`` samples fell off the full ring (the view fell behind the bus);
    ``dropped_viewer`` were decoded but never reached the viewer (it fell behind);
    ``skipped`` are samples of keys no layout shows, or payloads that do not decode.
    """

    received: int = 0
    dropped: int = 0
    dropped_viewer: int = 0
    skipped: int = 0
    recordings: list[str] = field(default_factory=list)
    files: list[Path] = field(default_factory=list)
    url: str | None = None
    web_url: str | None = None
    viewer_stalled: bool = False


@dataclass(eq=False)
class _Recording:
    """One recording (a session of a rig, or one command's result): its file stream, written
    on the drain thread, and its viewer stream, written on the viewer thread."""

    app_id: str
    recording_id: str
    name: str
    blueprint: rrb.Blueprint
    start_ns: int
    properties: dict[str, dict[str, str]]
    path: Path | None
    file: OnceLogger | None = None
    view: OnceLogger | None = None

    def stream(self, sinks: Sequence[Any]) -> OnceLogger:
        rec = rr.RecordingStream(self.app_id, recording_id=self.recording_id)
        if not rec.is_enabled():  # type: ignore[misc]  # rerun's stub, not the call, is wrong
            raise RrdWriteError("Rerun logging is disabled (RERUN=off)")
        rec.set_sinks(*sinks, default_blueprint=self.blueprint)
        rec.send_recording_name(self.name)
        rec.send_recording_start_time_nanos(self.start_ns)
        send_properties(rec, self.properties)
        return OnceLogger(rec, None, self.start_ns)


@dataclass(eq=False)
class _Rig:
    """What the view knows of one rig: its info replies, whether it runs a robot, and the
    recording its current session goes to."""

    name: str
    robot: bool = False
    info: dict[str, dict[str, Any]] = field(default_factory=dict)  # asked, per session
    offered: dict[str, dict[str, Any]] = field(default_factory=dict)
    session: schemas.SessionEvent | None = None
    family: Family | None = None
    recording: _Recording | None = None
    last_receive_ns: int = 0


# --- the view -----------------------------------------------------------------------------


Ask = Callable[[str], dict[str, Any] | None]


class LiveView:
    """A live view into ``target``; use as a context manager, feed it with :meth:`subscribe`
    (a zenoh session's samples), :meth:`offer` (samples made in this process) or
    :meth:`log_once` (a finished result)."""

    def __init__(self, target: RerunTarget, *, ring_size: int = RING_SIZE,
                 drain_interval_s: float = DRAIN_INTERVAL_S,
                 viewer_queue: int = VIEWER_QUEUE) -> None:
        self.target = target
        self.ring_size, self.drain_interval_s = ring_size, drain_interval_s
        self._ring: deque[tuple[int, Any]] = deque()
        self._ring_lock = threading.Lock()
        self._viewer_q: deque[tuple[_Recording, list[Op], int]] = deque()
        self._viewer_qmax = viewer_queue
        self._viewer_wake = threading.Event()
        self._stop = threading.Event()
        self._viewer_stop = threading.Event()
        self._stats = LiveStats()
        self._stats_lock = threading.Lock()
        self._rigs: dict[str, _Rig] = {}
        self._recordings: list[_Recording] = []
        self._subs: list[Any] = []
        self._ask: Ask | None = None
        # devices' @info answers asked (without waiting) when a rig's START goes by: the
        # drain may reach a session's samples after its rig left, with no one to answer
        self._prefetch: InfoAsks | None = None
        self._viewer = Viewer(target)
        self._threads: list[threading.Thread] = []
        self._last_note = 0.0
        self._noted_drops = 0
        self._error: BaseException | None = None
        self._closed = False

    # -- lifecycle -----------------------------------------------------------------------

    def start(self) -> LiveView:
        if self.target.save is not None and not self.target.save.parent.is_dir():
            raise RrdWriteError(f"cannot write {self.target.save}: no folder "
                                f"{self.target.save.parent}")
        if self.target.viewer is not None:
            self._viewer.start()
        self._stats.url, self._stats.web_url = self._viewer.url, self._viewer.web_url
        for name, run in (("live-drain", self._drain_loop), ("live-viewer", self._viewer_loop)):
            th = threading.Thread(target=run, name=name, daemon=True)
            th.start()
            self._threads.append(th)
        return self

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, timeout_s: float = CLOSE_TIMEOUT_S) -> LiveStats:
        """Stop taking samples, show what the ring holds, finish every file, and give the
        viewer at most ``timeout_s`` to take the rest (then leave it, and say so). Once."""
        if self._closed:
            return self.stats()
        self._closed = True
        for sub in self._subs:
            try:
                sub.undeclare()
            except Exception:  # noqa: S110  # its session is closed, and the subscriber with it
                pass
        self._subs.clear()
        self._stop.set()
        if self._threads:
            self._threads[0].join()
        for r in self._recordings:
            if r.file is not None:
                _finish(r.file.rec)
        self._viewer_stop.set()
        self._viewer_wake.set()
        deadline = time.monotonic() + timeout_s
        if len(self._threads) > 1:
            self._threads[1].join(timeout_s)
        closer = threading.Thread(target=self._close_viewer, name="live-close", daemon=True)
        closer.start()
        closer.join(max(0.1, deadline - time.monotonic()))
        if closer.is_alive() or (len(self._threads) > 1 and self._threads[1].is_alive()):
            # A stalled viewer: Rerun's exit handler would wait for it for ever.
            rr.unregister_shutdown()
            self._stats.viewer_stalled = True
            with self._stats_lock:
                self._stats.dropped_viewer += sum(n for _, _, n in self._viewer_q)
        self._threads.clear()
        if self._error is not None:
            raise LiveError(f"the live view failed: {self._error}") from self._error
        return self.stats()

    def _close_viewer(self) -> None:
        for r in self._recordings:
            if r.view is not None:
                try:
                    r.view.rec.flush(timeout_sec=1.0)
                except Exception as exc:  # rerun raises on a flush that timed out
                    log.warning("the live viewer did not take all of %s: %s", r.name, exc)
                r.view.rec.disconnect()
        self._viewer.close()

    def stats(self) -> LiveStats:
        with self._stats_lock:
            s = self._stats
            return LiveStats(s.received, s.dropped, s.dropped_viewer, s.skipped,
                             list(s.recordings), list(s.files), s.url, s.web_url,
                             s.viewer_stalled)

    # -- input ---------------------------------------------------------------------------

    def subscribe(self, session: Any, keys: str = "pbd/**") -> Any:
        """Watch ``keys`` on an open zenoh session (undeclared by :meth:`close`); the
        devices' ``@info`` replies are asked on it."""
        import zenoh

        def ask(selector: str) -> dict[str, Any] | None:
            try:
                for reply in session.get(selector, timeout=INFO_TIMEOUT_S):
                    if reply.ok is not None:
                        data = json.loads(reply.ok.payload.to_bytes())
                        return data if isinstance(data, dict) else None
            except (zenoh.ZError, ValueError):
                return None
            except Exception:  # a session closed under the view: no answer
                return None
            return None

        def on_session(sample: Any) -> None:
            try:
                ev = schemas.SessionEvent.FromString(sample.payload.to_bytes())
            except Exception:  # noqa: BLE001 - someone else's payload: the drain shows it
                return
            if ev.kind == schemas.SessionEvent.START:
                rig = str(sample.key_expr).split("/")[1]
                for device in INFO_DEVICES:
                    asks.ask(f"pbd/{rig}/@info/{device}")

        from recorder.capture import INFO_DEVICES, InfoAsks

        self._ask = ask
        self._prefetch = asks = InfoAsks(session)
        sub = session.declare_subscriber(keys, self.on_sample)
        self._subs.append(sub)
        self._subs.append(session.declare_subscriber("pbd/*/session", on_session))
        return sub

    def unsubscribe(self, sub: Any) -> None:
        """Stop watching one subscription of :meth:`subscribe` (what it brought stays)."""
        if sub in self._subs:
            self._subs.remove(sub)
            sub.undeclare()

    def on_sample(self, sample: Any) -> None:
        """The zenoh callback: one append to the ring, the oldest dropped when it is full.
        Never blocks: a publisher with BLOCK congestion control would wait for it."""
        now = time.time_ns()
        with self._ring_lock:
            if len(self._ring) >= self.ring_size:
                self._ring.popleft()
                self._stats.dropped += 1
            self._ring.append((now, sample))

    def offer(self, key: str, message: Any) -> None:
        """A protobuf ``message`` as if it had arrived on ``key`` now (a process that shows
        its own steps, without a bus)."""
        self.on_sample((key, message.DESCRIPTOR.full_name, message.SerializeToString()))

    def offer_info(self, rig: str, device: str, info: dict[str, Any]) -> None:
        """What ``pbd/<rig>/@info/<device>`` would answer, for offered samples."""
        self._rig(rig).offered[device] = info

    def log_once(self, app_id: str, name: str, blueprint: rrb.Blueprint,
                 log_fn: Callable[[rr.RecordingStream], None]) -> None:
        """One finished result (a grasp bench, a box lift) logged by ``log_fn`` into its own
        recording: the file now, the viewer on its thread."""
        r = self._open(app_id, str(uuid.uuid4()), name, blueprint, time.time_ns(), {}, name)
        op: Op = lambda out: log_fn(out.rec)  # noqa: E731
        if r.file is not None:
            op(r.file)
        self._to_viewer(r, [op], 0)

    # -- drain thread ----------------------------------------------------------------------

    def _drain_loop(self) -> None:
        try:
            while not self._stop.wait(self.drain_interval_s):
                self._drain()
            self._drain()
            for rig in self._rigs.values():
                self._finish_session(rig)
        except Exception as exc:  # a view must never take its host down: say it at close
            log.exception("live view drain failed")
            self._error = exc

    def _drain(self) -> None:
        with self._ring_lock:
            batch, self._ring = self._ring, deque()
        if not batch:
            return
        with self._stats_lock:
            self._stats.received += len(batch)
        by_rig: dict[str, list[tuple[int, str, str, bytes]]] = {}
        skipped = 0
        for receive_ns, sample in batch:
            key, schema, payload = _unpack(sample)
            parts = key.split("/", 2)
            if len(parts) < 3 or parts[0] != "pbd" or parts[1].startswith("@") \
                    or parts[2].startswith("@"):
                skipped += 1
                continue
            by_rig.setdefault(parts[1], []).append((receive_ns, key, schema, payload))
        for name, items in by_rig.items():
            skipped += self._rig_batch(self._rig(name), items)
        with self._stats_lock:
            self._stats.skipped += skipped

    def _rig(self, name: str) -> _Rig:
        rig = self._rigs.get(name)
        if rig is None:
            rig = self._rigs[name] = _Rig(name)
        return rig

    def _rig_batch(self, rig: _Rig, items: list[tuple[int, str, str, bytes]]) -> int:
        """Split a rig's samples at each new session's START; log each part."""
        session_key = f"pbd/{rig.name}/session"
        if not rig.robot:
            rig.robot = (any(k.startswith(f"pbd/{rig.name}/robot/") for _, k, _, _ in items)
                         or bool(self._info(rig, "session").get("robot_run")))
        skipped, part = 0, list[tuple[int, str, str, bytes]]()
        for item in items:
            if item[1] == session_key:
                ev = _event(item[3])
                if ev is not None and ev.kind == schemas.SessionEvent.START and (
                        rig.session is None or (ev.session_id, ev.anchor_unix_ns)
                        != (rig.session.session_id, rig.session.anchor_unix_ns)):
                    skipped += self._log_part(rig, part)
                    part = []
                    self._finish_session(rig)
                    rig.session, rig.info = ev, {}
                    rig.robot = (ev.operator == "controller"
                                 or bool(self._info(rig, "session").get("robot_run")))
                elif ev is not None and ev.kind == schemas.SessionEvent.STOP:
                    # The notes of the last cycle now; the recording stays open for
                    # stragglers until the next START or the end.
                    part.append(item)
                    skipped += self._log_part(rig, part)
                    part = []
                    self._flush_notes(rig)
                    continue
            part.append(item)
        return skipped + self._log_part(rig, part)

    def _log_part(self, rig: _Rig, items: list[tuple[int, str, str, bytes]]) -> int:
        if not items:
            return 0
        batch: dict[str, KeyBatch] = {}
        for receive_ns, key, schema, payload in items:
            kb = batch.get(key)
            if kb is None:
                kb = batch[key] = KeyBatch(schema)
            kb.receive_ns.append(receive_ns)
            kb.payloads.append(payload)
        family = rig.family
        if family is None or isinstance(family, RunFamily) != rig.robot:
            self._finish_session(rig)
            anchor = rig.session.anchor_unix_ns if rig.session is not None else None
            info: Callable[[str], dict[str, Any]] = lambda d: self._info(rig, d)  # noqa: E731
            family = rig.family = (RunFamily(rig.name, info, anchor or None) if rig.robot
                                   else RawFamily(rig.name, info))
        ops, shown, skipped = family.ops(batch)
        if not ops:
            return skipped
        first_ns = min(t for t, _, _, _ in items)
        last_ns = max(t for t, _, _, _ in items)
        if rig.recording is None:
            rig.recording = self._session_recording(rig, family, first_ns)
        rig.last_receive_ns = last_ns
        self._log(rig.recording, family, ops, shown, last_ns)
        return skipped

    def _session_recording(self, rig: _Rig, family: Family, start_ns: int) -> _Recording:
        ev = rig.session
        sid = ev.session_id if ev is not None else ""
        name = sid or f"{rig.name} (joined mid-session)"
        props = {"session": {"rig": rig.name, "session_id": sid, "setup": ev.setup,
                             "trial": str(ev.trial), "operator": ev.operator}} if ev else {}
        rid = str(uuid.uuid5(uuid.NAMESPACE_URL, f"pbdlab-live:{rig.name}:{sid}:"
                             f"{ev.anchor_unix_ns if ev else start_ns}"))
        return self._open(family.app_id, rid, name, family.blueprint(), start_ns, props,
                          sid or rig.name)

    def _open(self, app_id: str, rid: str, name: str, bp: rrb.Blueprint, start_ns: int,
              props: dict[str, dict[str, str]], file_tag: str) -> _Recording:
        r = _Recording(app_id, rid, name, bp, start_ns, props, self._file_for(file_tag))
        if r.path is not None:
            try:
                r.file = r.stream([rr.FileSink(str(r.path))])
            except RuntimeError as exc:  # rerun's Rust side: the file could not be created
                raise RrdWriteError(f"cannot write {r.path}: {exc}") from None
        self._recordings.append(r)
        with self._stats_lock:
            self._stats.recordings.append(name)
            if r.path is not None:
                self._stats.files.append(r.path)
        return r

    def _file_for(self, tag: str) -> Path | None:
        """The first recording is ``save`` itself; each later one goes beside it, named by
        its session."""
        save = self.target.save
        if save is None:
            return None
        if not self._recordings:
            return save
        safe = re.sub(r"[^A-Za-z0-9_.-]+", "_", tag) or "recording"
        path, n = save.with_name(f"{save.stem}.{safe}.rrd"), 2
        taken = {r.path for r in self._recordings}
        while path in taken:
            path, n = save.with_name(f"{save.stem}.{safe}.{n}.rrd"), n + 1
        return path

    def _log(self, r: _Recording, family: Family, ops: list[Op], shown: int,
             last_ns: int) -> None:
        """``ops`` and the drop count into the file now, and to the viewer's queue."""
        s = self.stats()
        dropped = s.dropped + s.dropped_viewer
        text = None
        now = time.monotonic()
        if dropped > self._noted_drops and now - self._last_note >= 1.0:
            self._noted_drops, self._last_note = dropped, now
            text = (f"the live view fell behind: {dropped} samples dropped so far (ring "
                    f"{self.ring_size}); the recorder and the publishers are not affected")

        index = family.index(r.start_ns, last_ns)

        def status(out: OnceLogger) -> None:
            out.rec.send_columns(DROPPED, index, rr.Scalars.columns(scalars=[float(dropped)]))
            if text is not None:
                out.rec.send_columns(LIVE_LOG, index, rr.TextLog.columns(
                    text=[text], level=["WARN"]))

        ops = [*ops, status]
        if r.file is not None:
            for op in ops:
                op(r.file)
        self._to_viewer(r, ops, shown)

    def _to_viewer(self, r: _Recording, ops: list[Op], n: int) -> None:
        if self.target.viewer is None:
            return
        with self._stats_lock:
            if len(self._viewer_q) >= self._viewer_qmax:
                self._stats.dropped_viewer += self._viewer_q.popleft()[2]
            self._viewer_q.append((r, ops, n))
        self._viewer_wake.set()

    def _flush_notes(self, rig: _Rig) -> None:
        if rig.family is not None and rig.recording is not None:
            ops = rig.family.finish()
            if ops:
                if rig.recording.file is not None:
                    for op in ops:
                        op(rig.recording.file)
                self._to_viewer(rig.recording, ops, 0)

    def _finish_session(self, rig: _Rig) -> None:
        """The last notes of the session's family; its file finished."""
        self._flush_notes(rig)
        if rig.recording is not None and rig.recording.file is not None:
            _finish(rig.recording.file.rec)
            rig.recording.file = None
        rig.recording, rig.family = None, None

    def _info(self, rig: _Rig, device: str) -> dict[str, Any]:
        """``pbd/<rig>/@info/<device>``, asked once (an offered one wins)."""
        if device in rig.offered:
            return rig.offered[device]
        if device not in rig.info:
            selector = f"pbd/{rig.name}/@info/{device}"
            known = self._prefetch.peek(selector) if self._prefetch is not None else None
            rig.info[device] = known if known is not None else (
                self._ask(selector) or {} if self._ask is not None else {})
        return rig.info[device]

    # -- viewer thread -------------------------------------------------------------------

    def _viewer_loop(self) -> None:
        while True:
            with self._stats_lock:
                entry = self._viewer_q.popleft() if self._viewer_q else None
            if entry is None:
                if self._viewer_stop.is_set():
                    return
                self._viewer_wake.wait(0.5)
                self._viewer_wake.clear()
                continue
            r, ops, _ = entry
            try:
                if r.view is None:
                    r.view = r.stream(self._viewer.sinks())
                for op in ops:
                    op(r.view)
            except Exception:  # the viewer is never worth the host's life
                log.exception("live view: logging to the viewer failed")


def _finish(rec: rr.RecordingStream) -> None:
    """Flush a file stream and close it (its footer written)."""
    rec.flush(timeout_sec=10.0)
    rec.disconnect()


def _unpack(sample: Any) -> tuple[str, str, bytes]:
    """(key, schema name, payload) of a zenoh sample or an offered tuple."""
    if isinstance(sample, tuple):
        return sample
    _, schema = schemas.parse_encoding(str(sample.encoding))
    return str(sample.key_expr), schema, sample.payload.to_bytes()


def _event(payload: bytes) -> schemas.SessionEvent | None:
    from google.protobuf.message import DecodeError

    try:
        return schemas.SessionEvent.FromString(payload)
    except DecodeError:
        return None


def describe(stats: LiveStats) -> list[str]:
    """The lines a command prints about its live view when it ends."""
    lines = [f"live view: {stats.received} samples received, {stats.dropped} dropped (ring "
             f"full), {stats.dropped_viewer} not shown (viewer behind), {stats.skipped} "
             f"skipped (not shown by any layout); recordings: "
             f"{', '.join(stats.recordings) or 'none'}"]
    lines += [f"  Rerun file: {p}" for p in stats.files]
    if stats.viewer_stalled:
        lines.append(f"  the viewer at {stats.url} stopped taking data; left after "
                     f"{CLOSE_TIMEOUT_S:g} s")
    return lines
