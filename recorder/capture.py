"""Capture: zenoh samples -> raw MCAP, with nothing lost and nothing decoded on the hot path.

The subscriber callback only appends ``(receive time, sample)`` to a deque; one writer thread
files batches into the MCAP file and flushes a chunk at least every ``flush_interval_s``, so a
killed recorder loses at most that much. Zenoh's default congestion control (DROP) loses
bursts; our publishers use BLOCK, so the subscriber must never block and never drop.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import zenoh
from google.protobuf.message import DecodeError

import schemas
from recorder.errors import RecordingError
from recorder.raw import (
    Channel,
    RawWriter,
    StreamStats,
    device_record_name,
    metadata_json,
    open_output,
)

INFO_TIMEOUT_S = 2.0
RECORDER_KEY = "pbd/@recorder"  # + "/<zenoh id>": each recorder's status queryable


@dataclass(frozen=True)
class Filed:
    """What one recorder on the network has filed: samples per key, and the key expression
    it records (None from a recorder that does not say)."""

    received: dict[str, int]
    keys: str | None = None

    def records(self, key: str) -> bool:
        """Whether this recorder subscribes to ``key`` (True when it does not say what)."""
        if self.keys is None:
            return True
        try:
            return zenoh.KeyExpr(self.keys).intersects(zenoh.KeyExpr(key))
        except zenoh.ZError:
            return True


def recorders_filed(session: zenoh.Session, timeout_s: float = 2.0) -> dict[str, Filed]:
    """Per recorder on the network (by zenoh id), what it has filed so far."""
    out: dict[str, Filed] = {}
    # Above the data's priority: after a network outage the link carries a backlog of
    # BLOCKed samples, and a query queued behind it would time out as if no recorder were
    # there (the reply goes at the query's priority).
    for reply in session.get(f"{RECORDER_KEY}/*", timeout=timeout_s,
                             priority=zenoh.Priority.INTERACTIVE_HIGH):
        if reply.ok is not None:
            try:
                data = json.loads(reply.ok.payload.to_bytes())
                keys = data.get("keys")
                out[str(reply.ok.key_expr)] = Filed(dict(data["received"]),
                                                    keys if isinstance(keys, str) else None)
            except (ValueError, KeyError, TypeError, AttributeError):
                continue
    return out


def received_counts(session: zenoh.Session, timeout_s: float = 2.0) -> dict[str, dict[str, int]]:
    """Per recorder on the network (by zenoh id), samples filed so far per key."""
    return {zid: f.received for zid, f in recorders_filed(session, timeout_s).items()}


@dataclass(frozen=True)
class CaptureConfig:
    """What to record, where, and when to stop."""

    out: Path
    keys: str = "pbd/**"
    duration_s: float | None = None
    until_stop: bool = False
    flush_interval_s: float = 0.5
    stop_grace_s: float = 1.0
    rig_gone_s: float = 60.0  # until_stop: a rig gone this long without its STOP ends it


@dataclass
class CaptureStatus:
    """A snapshot for the status line and the exit summary."""

    elapsed_s: float
    messages: int
    rate_hz: float
    queued: int
    quarantined: int
    streams: list[StreamStats]
    expected: dict[str, int] = field(default_factory=dict)
    sessions: list[dict[str, object]] = field(default_factory=list)
    liveliness: dict[str, list[dict[str, int | None]]] = field(default_factory=dict)

    @property
    def gaps(self) -> int:
        return sum(s.gaps for s in self.streams)

    def missing(self) -> dict[str, int]:
        """Per key, samples the publishers announced (STOP) that this recording lacks."""
        got = {s.key: s.messages + s.quarantined for s in self.streams}
        return {k: n - got.get(k, 0) for k, n in self.expected.items() if n > got.get(k, 0)}


class Capture:
    """Records ``cfg.keys`` from ``session`` into ``cfg.out``. Use as a context manager."""

    def __init__(self, session: zenoh.Session, cfg: CaptureConfig) -> None:
        self.session = session
        self.cfg = cfg
        self._queue: deque[tuple[int, zenoh.Sample]] = deque()
        self._stop = threading.Event()
        self._stop_seen_at: float | None = None
        self._expected: dict[str, int] = {}
        # per (rig, session id, anchor): what its START and STOP said, in the order started
        self._sessions: dict[tuple[str, str, int], dict[str, object]] = {}
        self._device_info: dict[tuple[str, str], dict[str, object]] = {}
        self._alive = _Liveliness()
        self._asks = InfoAsks(session)
        # sessions whose @info/session answer (the simulator's ground truth) is awaited
        self._truths: list[tuple[str, str]] = []
        self._last_channel: dict[str, tuple[zenoh.Encoding, Channel]] = {}
        self._error: RecordingError | None = None
        self._last_receive = time.monotonic()
        self._stream: IO[bytes] | None = None
        self._writer: RawWriter | None = None
        self._thread: threading.Thread | None = None
        self._sub: zenoh.Subscriber | None = None
        self._t0 = time.monotonic()
        self._status_key = RECORDER_KEY

    def __enter__(self) -> Capture:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        self._stream = open_output(str(self.cfg.out))
        self._writer = RawWriter(self._stream, channel_metadata=self._channel_metadata)
        self._writer.add_metadata("recorder", metadata_json({
            "keys": self.cfg.keys,
            "started_unix_ns": str(time.time_ns()),
            "zenoh_id": str(self.session.info.zid()),
        }))
        self._thread = threading.Thread(target=self._run, name="mcap-writer", daemon=True)
        self._thread.start()
        queue, now = self._queue, time.time_ns

        def on_sample(sample: zenoh.Sample) -> None:
            queue.append((now(), sample))

        # The status queryable first: a publisher that sees this subscriber match must also
        # find the recorder when it asks what was filed, or it could leave before its STOP
        # is in the file.
        self._status_key = f"{RECORDER_KEY}/{self.session.info.zid()}"
        self._status_q = self.session.declare_queryable(self._status_key, self._on_status_query)
        self._sub = self.session.declare_subscriber(self.cfg.keys, on_sample)
        self._alive_sub = self.session.liveliness().declare_subscriber(
            "pbd/*/@alive/*", self._alive.on_token, history=True)
        self._t0 = time.monotonic()

    def _on_status_query(self, query: zenoh.Query) -> None:
        """Publishers ask what reached the file before they announce STOP or exit."""
        w = self._writer
        received = {s.key: s.messages + s.quarantined for s in (w.streams if w else [])}
        # Under its own key: a publisher asks pbd/@recorder/*, and replies under the query's
        # key would be one reply however many recorders there are (zenoh consolidates them).
        query.reply(self._status_key, json.dumps({"received": received, "keys": self.cfg.keys}))

    def wait(
        self, status: Callable[[CaptureStatus], None] | None = None, interval_s: float = 1.0
    ) -> CaptureStatus:
        """Block until the duration ends, a session STOP has been drained, or :meth:`stop`."""
        next_status = time.monotonic() + interval_s
        last = (time.monotonic(), 0)
        while not self._stop.is_set():
            time.sleep(0.05)
            now = time.monotonic()
            if self._error is not None:
                break
            if self.cfg.duration_s is not None and now - self._t0 >= self.cfg.duration_s:
                break
            if self.cfg.until_stop and (self._stop_drained(now) or self._rigs_gone()):
                break
            if status is not None and now >= next_status:
                st = self.status()
                st.rate_hz = (st.messages - last[1]) / (now - last[0])
                last = (now, st.messages)
                status(st)
                next_status = now + interval_s
        return self.status()

    def stop(self) -> None:
        self._stop.set()

    def close(self) -> CaptureStatus:
        """Stop receiving, write what is queued, finish the file. Raises what went wrong."""
        if self._sub is not None:
            self._sub.undeclare()
            self._status_q.undeclare()
            self._alive_sub.undeclare()
            self._sub = None
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None
        final = self.status()
        if self._writer is not None and self._error is None:
            try:
                self._writer.add_metadata("recording_stats", _stats_metadata(final))
                self._writer.finish()
                assert self._stream is not None
                self._stream.close()
            except OSError as exc:
                self._fail(exc)
            self._writer = None
        if self._error is not None:
            raise self._error
        return final

    def status(self) -> CaptureStatus:
        w = self._writer
        elapsed = time.monotonic() - self._t0
        messages = w.messages if w else 0
        return CaptureStatus(
            elapsed_s=elapsed,
            messages=messages,
            rate_hz=messages / elapsed if elapsed > 0 else 0.0,
            queued=len(self._queue),
            quarantined=w.quarantined if w else 0,
            streams=list(w.streams) if w else [],
            expected=dict(self._expected),
            sessions=[dict(v) for v in self._sessions.values()],
            liveliness=self._alive.events(),
        )

    # -- writer thread -------------------------------------------------------------------

    def _run(self) -> None:
        assert self._writer is not None
        queue, writer = self._queue, self._writer
        last_flush = time.monotonic()
        try:
            while True:
                n = len(queue)
                if n == 0:
                    if self._stop.is_set():
                        break
                    time.sleep(0.002)
                else:
                    self._last_receive = time.monotonic()
                    for _ in range(n):
                        log_ns, sample = queue.popleft()
                        self._file(log_ns, sample)
                if self._truths:
                    self._file_answers(wait_s=0.0)
                now = time.monotonic()
                if now - last_flush >= self.cfg.flush_interval_s:
                    writer.flush()
                    last_flush = now
            self._file_answers(wait_s=INFO_TIMEOUT_S)
            writer.flush()
        except OSError as exc:
            self._fail(exc)

    def _file(self, log_ns: int, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        key = str(sample.key_expr)
        assert self._writer is not None
        # Comparing zenoh's Encoding objects is cheaper than turning one into text.
        known = self._last_channel.get(key)
        if known is not None and sample.encoding == known[0]:
            ch = known[1]
        else:
            ch = self._writer.channel(key, str(sample.encoding))
            self._last_channel[key] = (sample.encoding, ch)
        payload = sample.payload.to_bytes()
        seq = stamp = None
        att = sample.attachment
        if att is not None:
            try:
                seq, stamp = schemas.unpack_attachment(att.to_bytes())
            except ValueError:
                pass  # a foreign attachment: the payload's own fields are used instead
        ev = None
        if key.endswith("/session") and ch.encoding == _SESSION_ENCODING:
            try:
                ev = schemas.SessionEvent.FromString(payload)
            except DecodeError:
                pass  # quarantined by the writer
            if ev is not None and ev.kind == schemas.SessionEvent.START:
                # A session's devices, and its session key, count from their first
                # sequence number again: the START itself is the first of its key.
                for st in self._writer.streams:
                    if st.key.startswith(f"pbd/{ev.rig}/"):
                        st.restart()
        self._writer.write_to(ch, payload, log_ns, seq, stamp)
        if ev is not None:
            self._on_session_event(key, ev)

    def _on_session_event(self, key: str, ev: schemas.SessionEvent) -> None:
        assert self._writer is not None
        ident = (ev.rig, ev.session_id, ev.anchor_unix_ns)
        if ev.kind == schemas.SessionEvent.START:
            self._sessions[ident] = {"rig": ev.rig, "session_id": ev.session_id,
                                     "anchor_unix_ns": ev.anchor_unix_ns, "stopped": False}
            self._writer.add_metadata("session", metadata_json(_session_fields(ev)))
            # Asked off this thread, and filed when answered (_file_answers): a query here
            # stalled the writer up to 0.8 s per START under ten rigs (bench/soak.py).
            prefix = key.rsplit("/", 1)[0]
            truth = (f"{prefix}/@info/session", f"{ev.session_id}@{ev.anchor_unix_ns}")
            self._asks.ask(*truth)
            self._truths.append(truth)
            for device in INFO_DEVICES:  # the first samples find their metadata asked
                if (ev.rig, device) not in self._device_info:
                    self._asks.ask(f"{prefix}/@info/{device}")
        elif ev.kind == schemas.SessionEvent.STOP:
            # Per session: several rigs into one recorder, or one rig's sessions in turn,
            # each announce their own counts; keys are per rig, a rig's sessions add up.
            for k, n in ev.published.items():
                self._expected[k] = self._expected.get(k, 0) + n
            entry = self._sessions.setdefault(ident, {
                "rig": ev.rig, "session_id": ev.session_id,
                "anchor_unix_ns": ev.anchor_unix_ns, "start_missed": True})
            entry.update(stopped=True, published=dict(ev.published))
            if ev.note:
                entry["note"] = ev.note
            self._stop_seen_at = time.monotonic()

    def _file_answers(self, wait_s: float) -> None:
        """File the ground truth of each session whose @info/session has answered (waiting
        up to ``wait_s`` for those still asked)."""
        assert self._writer is not None
        waiting = []
        for truth in self._truths:
            if not self._asks.done(*truth, wait_s):
                waiting.append(truth)
                continue
            data = (self._asks.answer(*truth, 0.0) or {}).get("sim_ground_truth")
            if isinstance(data, dict):
                self._writer.add_metadata("sim_ground_truth", metadata_json(data))
        self._truths = waiting

    def _stop_drained(self, now: float) -> bool:
        """Every session this recorder saw start has stopped, and what their STOPs announced
        is in the file (or nothing came for ``stop_grace_s``)."""
        if self._stop_seen_at is None or self._queue:
            return False
        if not all(s.get("stopped") for s in self._sessions.values()):
            return False
        st = self.status()
        if self._expected and not st.missing():
            return True
        return now - max(self._stop_seen_at, self._last_receive) >= self.cfg.stop_grace_s

    def _rigs_gone(self) -> bool:
        """Every session still open belongs to a rig whose liveliness was lost
        ``rig_gone_s`` ago and not regained (killed, or cut off for good): its STOP will not
        come. Each such session is noted so."""
        open_ = [s for s in self._sessions.values() if not s.get("stopped")]
        if not open_:
            return False
        limit = time.time_ns() - int(self.cfg.rig_gone_s * 1e9)
        lost = [self._alive.lost_since(f"pbd/{s['rig']}/@alive/rig") for s in open_]
        if any(t is None or t > limit for t in lost):
            return False
        for entry, t in zip(open_, lost, strict=True):
            entry["note"] = (f"the rig left without a STOP: its liveliness was lost at "
                             f"{t} (unix ns) and not regained within {self.cfg.rig_gone_s:g} s")
        return True

    def _channel_metadata(self, key: str) -> Mapping[str, str]:
        parts = key.split("/")
        if len(parts) != 4 or parts[0] != "pbd":
            return {}
        _, rig, device, stream = parts
        if (rig, device) not in self._device_info:
            info = self._asks.answer(f"pbd/{rig}/@info/{device}") or {}
            self._device_info[rig, device] = info
            if info and self._writer is not None:
                first = all(r == rig for r, d in self._device_info if d == device)
                self._writer.add_metadata(device_record_name(rig, device, first),
                                          metadata_json(info))
        info = self._device_info[rig, device]
        meta = {k: v for k, v in info.items() if k != "streams"}
        streams = info.get("streams")
        if isinstance(streams, dict):
            meta.update(streams.get(stream, {}))
        return metadata_json(meta)

    def _fail(self, exc: OSError) -> None:
        self._error = RecordingError(
            f"writing {self.cfg.out} failed: {exc.strerror or exc}; what was flushed before "
            f"is readable (pbdlab recover {self.cfg.out} --out FIXED.mcap)"
        )
        self._stop.set()


_SESSION_ENCODING = schemas.encoding_for(schemas.SessionEvent)


# the devices whose @info a rig's START has asked, as their first samples will need it
INFO_DEVICES = ("ft", "mocap", "tactile", "kinect", "robot")


class InfoAsks:
    """``@info`` queries that never block the asker (the recorder's writer, the live
    view): each asked once, its first JSON object answer kept. ``tag`` tells apart asks
    of one selector at different times (one session's ground truth from the next's)."""

    def __init__(self, session: zenoh.Session) -> None:
        self._session = session
        self._lock = threading.Lock()
        self._done: dict[tuple[str, str], threading.Event] = {}
        self._answers: dict[tuple[str, str], dict[str, object]] = {}

    def ask(self, selector: str, tag: str = "") -> threading.Event:
        ident = (selector, tag)
        with self._lock:
            if ident in self._done:
                return self._done[ident]
            done = self._done[ident] = threading.Event()

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is None:
                return
            try:
                data = json.loads(reply.ok.payload.to_bytes())
            except ValueError:
                return
            if isinstance(data, dict):
                with self._lock:
                    self._answers.setdefault(ident, data)

        try:
            self._session.get(selector, zenoh.handlers.Callback(on_reply, done.set),
                              timeout=INFO_TIMEOUT_S)
        except zenoh.ZError:
            done.set()
        return done

    def done(self, selector: str, tag: str = "", wait_s: float = 0.0) -> bool:
        return self.ask(selector, tag).wait(wait_s)

    def answer(self, selector: str, tag: str = "",
               wait_s: float = INFO_TIMEOUT_S + 0.5) -> dict[str, object] | None:
        """The answer, asked if it was not, waiting up to ``wait_s`` (by default the query's
        own timeout and a margin)."""
        self.ask(selector, tag).wait(wait_s)
        return self.peek(selector, tag)

    def peek(self, selector: str, tag: str = "") -> dict[str, object] | None:
        """The answer if one came, without asking."""
        with self._lock:
            return self._answers.get((selector, tag))


class _Liveliness:
    """When each device's liveliness token (``pbd/<rig>/@alive/<name>``) was lost and regained:
    a process killed, a link cut, or a device's normal end (lost, never regained)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._events: dict[str, list[dict[str, int | None]]] = {}

    def on_token(self, sample: zenoh.Sample) -> None:
        key, now = str(sample.key_expr), time.time_ns()
        with self._lock:
            spans = self._events.setdefault(key, [])
            if sample.kind == zenoh.SampleKind.DELETE:
                spans.append({"lost_unix_ns": now, "regained_unix_ns": None})
            elif spans and spans[-1]["regained_unix_ns"] is None:
                spans[-1]["regained_unix_ns"] = now
            if not spans:
                del self._events[key]

    def lost_since(self, key: str) -> int | None:
        """When ``key``'s token was lost, while it is (None: alive, or never seen)."""
        with self._lock:
            spans = self._events.get(key)
            last = spans[-1] if spans else None
            return last["lost_unix_ns"] if last and last["regained_unix_ns"] is None else None

    def events(self) -> dict[str, list[dict[str, int | None]]]:
        with self._lock:
            return {k: [dict(e) for e in v] for k, v in self._events.items()}


def _session_fields(ev: schemas.SessionEvent) -> dict[str, object]:
    return {
        "rig": ev.rig,
        "setup": ev.setup,
        "trial": ev.trial,
        "session_id": ev.session_id,
        "seed": ev.seed,
        "operator": ev.operator,
        "anchor_unix_ns": ev.anchor_unix_ns,
        "speed": ev.speed,
    }


def _stats_metadata(st: CaptureStatus) -> dict[str, str]:
    return metadata_json({
        "messages": st.messages,
        "quarantined": st.quarantined,
        "gaps": st.gaps,
        "streams": [_with_liveliness(s.as_dict(), st.liveliness) for s in st.streams],
        "expected": st.expected,
        "missing": st.missing(),
        "sessions": st.sessions,
        "liveliness": st.liveliness,
        "duration_s": round(st.elapsed_s, 3),
    })


def _with_liveliness(stream: dict[str, object],
                     liveliness: Mapping[str, list[dict[str, int | None]]]) -> dict[str, object]:
    """A stream's missing spans, each with when its device's liveliness was lost and regained
    when that happened inside the span (a killed or cut-off device, not a dropout)."""
    parts = str(stream["key"]).split("/")
    events = liveliness.get(f"pbd/{parts[1]}/@alive/{parts[2]}", []) if len(parts) == 4 else []
    spans = stream.get("missing_spans")
    if not events or not isinstance(spans, list):
        return stream
    for span in spans:
        for ev in events:
            lost = ev["lost_unix_ns"]
            if lost is not None and span["after_unix_ns"] <= lost <= span["before_unix_ns"]:
                span["liveliness_lost_unix_ns"] = lost
                span["liveliness_regained_unix_ns"] = ev["regained_unix_ns"]
                break
    return stream
