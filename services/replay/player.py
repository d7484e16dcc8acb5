"""Publishing a :class:`~services.replay.schedule.Schedule` onto zenoh with its recorded timing.

Publishers are declared as the devices declare theirs (reliable, congestion control BLOCK),
one per key and encoding. The recorder's ``@info`` questions are answered from the file.
Before the recorded STOP goes out, every recorder that was listening when the replay began
must have filed everything published so far, and after it the STOP itself (the rig's drain
handshake, :func:`services.sensors.rig.run_rig`): a recorder with ``until_stop`` then ends
with the whole replay in its file, and no sample is left in flight when this session closes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh

import schemas
from recorder.capture import Filed
from recorder.delivery import ABSENT_S, DeliveryError, await_filed, listening_recorders
from services.replay.schedule import NOT_AN_EVENT, ReplayConfig, ReplayError, Schedule
from services.sensors.player import declare_publisher, reply_json, wait_matching

__all__ = ["PlayResult", "play"]

SLEEP_AHEAD_NS = 500_000  # sleep only when more than 0.5 ms ahead of the schedule
LONG_SLEEP_NS = 200_000_000  # a longer wait is slept in slices, reporting between them
INTERRUPT_DRAIN_S = 5.0
_STOP = schemas.SessionEvent.STOP
_START = schemas.SessionEvent.START

Status = Callable[[str, int, int], None]  # (text, messages done, messages in all)


@dataclass
class PlayResult:
    """What was published, how fast, and who held the drain handshake."""

    published: dict[str, int] = field(default_factory=dict)  # per key, every loop
    bytes: int = 0
    publish_s: float = 0.0  # wall time from the first put to the last
    wall_s: float = 0.0  # all of it: waiting for subscribers, publishing, draining
    recorded_s: float = 0.0  # recorded time played (the window's span, times the loops)
    loops: int = 0
    recorders: int = 0  # recorders found listening when the replay began
    unmatched: list[str] = field(default_factory=list)  # keys without a subscriber
    interrupted: bool = False

    @property
    def messages(self) -> int:
        return sum(self.published.values())

    @property
    def speed(self) -> float:
        """Recorded seconds per wall second while publishing (inf for a single instant)."""
        return self.recorded_s / self.publish_s if self.publish_s > 0 else float("inf")


def play(session: zenoh.Session, sched: Schedule, cfg: ReplayConfig,
         status: Status | None = None, stop: threading.Event | None = None) -> PlayResult:
    """Publish ``sched`` ``cfg.loop`` times on ``session``; KeyboardInterrupt or a set ``stop``
    end it early (a session that was started gets an interrupted STOP)."""
    t_begin = time.monotonic()
    pubs: dict[tuple[str, str], zenoh.Publisher] = {}
    queryables = [session.declare_queryable(key, reply_json(reply))
                  for key, reply in sched.queryables.items()]
    try:
        for st in sched.streams:
            if (st.key, st.encoding) not in pubs:
                pubs[(st.key, st.encoding)] = declare_publisher(session, st.key, st.encoding)
        res = PlayResult()
        res.unmatched = _wait_subscribers(pubs, cfg.wait_subscribers_s)
        baseline = listening_recorders(session, len(res.unmatched) < len(pubs))
        res.recorders = len(baseline)
        runner = _Runner(session, sched, cfg, pubs, baseline, res, status, stop)
        try:
            runner.run()
        except KeyboardInterrupt:
            res.interrupted = True
        if res.interrupted:
            runner.close_sessions()
        res.wall_s = time.monotonic() - t_begin
        return res
    finally:
        for q in queryables:
            q.undeclare()
        for p in pubs.values():
            p.undeclare()


def _wait_subscribers(pubs: dict[tuple[str, str], zenoh.Publisher], timeout_s: float
                      ) -> list[str]:
    """Wait up to ``timeout_s`` for a subscriber on every key; the keys still without one.

    Raises ReplayError when none has one (publishing then would reach nobody)."""
    if timeout_s > 0:
        wait_matching(list(pubs.values()), timeout_s)
    # zenoh's stubs type matching_status as bool; it is a MatchingStatus object
    unmatched = sorted({k for (k, _), p in pubs.items()
                        if not p.matching_status.matching})  # type: ignore[attr-defined]
    if timeout_s > 0 and len(unmatched) == len({k for k, _ in pubs}):
        raise ReplayError(f"no subscriber on any of the {len(unmatched)} keys to replay "
                          f"(e.g. {unmatched[0]}) after {timeout_s:g} s")
    return unmatched


def _drain(session: zenoh.Session, baseline: dict[str, Filed],
           sent: dict[str, int], timeout_s: float, absent_s: float | None = ABSENT_S) -> None:
    """Wait until each recorder of ``baseline`` filed ``sent`` more of the keys it records
    (the rig's drain handshake); one that does not answer, up to ``absent_s`` (None: not at
    all, after a STOP, which a ``record --until-stop`` leaves on)."""
    try:
        await_filed(session, baseline, sent, timeout_s, "replayed samples", absent_s=absent_s)
    except DeliveryError as exc:
        raise ReplayError(str(exc)) from None


class _Runner:
    """One replay's publishing loop and its bookkeeping.

    Counts are positions: ``loop`` whole loops and ``pos`` messages of the current one have
    been put, so the loop itself does nothing per message but pace and put.
    """

    def __init__(self, session: zenoh.Session, sched: Schedule, cfg: ReplayConfig,
                 pubs: dict[tuple[str, str], zenoh.Publisher],
                 baseline: dict[str, Filed], res: PlayResult, status: Status | None,
                 stop: threading.Event | None) -> None:
        self.session, self.sched, self.cfg, self.res = session, sched, cfg, res
        self.baseline, self.status, self.stop = baseline, status, stop
        self.stream_pub = [pubs[(st.key, st.encoding)] for st in sched.streams]
        self.keys = [st.key for st in sched.streams]
        self.totals = np.bincount(sched.stream, minlength=len(sched.streams))
        self.loop = self.pos = 0
        self.extra: dict[str, int] = {}  # interrupted STOPs, which the file does not hold
        self.stopped = False  # a STOP went out: recorders may have left on it
        self.open: dict[int, schemas.SessionEvent] = {}  # stream -> START not yet stopped
        self.events_sent: dict[int, int] = {}
        self.next_status = 0
        self.base = 0  # perf_counter_ns of the current loop's recorded time zero

    def counts(self) -> dict[str, int]:
        """Messages put so far per key, every loop."""
        per_stream = self.totals * self.loop + np.bincount(
            self.sched.stream[: self.pos], minlength=len(self.totals))
        out = dict(self.extra)
        for key, n in zip(self.keys, per_stream.tolist(), strict=True):
            if n:
                out[key] = out.get(key, 0) + n
        return out

    def run(self) -> None:
        sched, cfg, res = self.sched, self.cfg, self.res
        n = len(sched)
        self.payloads = [sched.payload(i) for i in range(n)]
        self.puts = [self.stream_pub[w].put for w in sched.stream.tolist()]
        self.due = (sched.t_ns / cfg.speed).astype(np.int64).tolist() if cfg.speed > 0 else None
        events = np.flatnonzero(sched.kind != NOT_AN_EVENT).tolist()
        t_first = time.perf_counter_ns()
        try:
            for loop in range(cfg.loop):
                self.loop, self.pos = loop, 0
                self.base = time.perf_counter_ns()
                self.next_status = self.base + int(cfg.status_interval_s * 1e9)
                start = 0
                for e in [*events, n]:
                    if not self._plain(start, e):
                        return
                    if e < n:
                        self._event(e)
                    start = e + 1
                self.loop, self.pos = loop + 1, 0
                res.loops = loop + 1
                res.publish_s = (time.perf_counter_ns() - t_first) / 1e9
                # a recorder --until-stop leaves once it filed a STOP: not waited for then
                self._drained(after_stop=self.stopped)
        finally:
            if self.pos:  # cut short: the time played and the wall time so far
                res.publish_s = (time.perf_counter_ns() - t_first) / 1e9
            part = float(sched.t_ns[self.pos - 1] - sched.t_ns[0]) / 1e9 if self.pos else 0.0
            res.recorded_s = sched.span_s * self.loop + part
            res.published = self.counts()
            per_loop = int(sched.length.sum())
            res.bytes = per_loop * self.loop + int(sched.length[: self.pos].sum())

    def _plain(self, a: int, b: int) -> bool:
        """Put messages a..b-1 (no session event among them); False when told to stop."""
        puts, payloads, atts, due = self.puts, self.payloads, self.sched.attachments, self.due
        clock, sleep = time.perf_counter_ns, time.sleep
        block = 1024 if due is None else 1  # between checks of ``stop`` and the status
        k = a
        try:
            for j in range(a, b, block):
                end = min(j + block, b)
                k = j
                if due is None:
                    for k in range(j, end):
                        puts[k](payloads[k], attachment=atts[k])
                else:
                    for k in range(j, end):
                        ahead = self.base + due[k] - clock()
                        if ahead > LONG_SLEEP_NS:
                            self.pos = k
                            if not self._wait(due[k]):
                                return False
                        elif ahead > SLEEP_AHEAD_NS:
                            sleep(ahead / 1e9)
                        puts[k](payloads[k], attachment=atts[k])
                self.pos = end
                if not self._tick():
                    return False
        except KeyboardInterrupt:
            self.pos = k  # k may or may not have gone out: count it as not
            raise
        return True

    def _wait(self, due_ns: int) -> bool:
        """Sleep through a long gap of the recording, reporting; False when told to stop."""
        while (ahead := self.base + due_ns - time.perf_counter_ns()) > SLEEP_AHEAD_NS:
            time.sleep(min(ahead, LONG_SLEEP_NS) / 1e9)
            if not self._tick():
                return False
        return True

    def _tick(self) -> bool:
        if self.stop is not None and self.stop.is_set():
            self.res.interrupted = True
            return False
        now = time.perf_counter_ns()
        if self.status is not None and now >= self.next_status:
            sched, n = self.sched, len(self.sched)
            done = self.loop * n + self.pos
            played = sched.t_ns[self.pos - 1] / 1e9 if self.pos else 0.0
            self.status(f"{played:7.1f} of {sched.span_s:.1f} s  {done} msgs  "
                        f"loop {self.loop + 1}/{self.cfg.loop}", done, n * self.cfg.loop)
            self.next_status = now + int(self.cfg.status_interval_s * 1e9)
        return True

    def _event(self, i: int) -> None:
        """Put session event i; around a STOP, the drain handshake."""
        kind = int(self.sched.kind[i])
        if self.due is not None:
            self.pos = i
            self._wait(self.due[i])
        if kind == _STOP:
            self.base += self._drained()  # the schedule resumes where it was
        w = int(self.sched.stream[i])
        self.puts[i](self.payloads[i], attachment=self.sched.attachments[i])
        self.pos = i + 1
        self.events_sent[w] = self.events_sent.get(w, 0) + 1
        if kind == _START:
            self.open[w] = schemas.SessionEvent.FromString(self.payloads[i])
        elif kind == _STOP:
            self.open.pop(w, None)
            self.stopped = True
            self.base += self._drained(after_stop=True)

    def _drained(self, after_stop: bool = False) -> int:
        """Run the drain handshake; the ns it took."""
        t0 = time.perf_counter_ns()
        _drain(self.session, self.baseline, self.counts(), self.cfg.delivery_timeout_s,
               None if after_stop else ABSENT_S)
        return time.perf_counter_ns() - t0

    def close_sessions(self) -> None:
        """An interrupted STOP for every session whose START went out, as the rig sends one."""
        for w, start in list(self.open.items()):
            ev = schemas.SessionEvent()
            ev.CopyFrom(start)
            ev.kind, ev.note = _STOP, "interrupted"
            ev.seq, ev.stamp_ns = start.seq + self.events_sent.get(w, 1), time.time_ns()
            self.stream_pub[w].put(ev.SerializeToString(),
                                   attachment=schemas.pack_attachment(ev.seq, ev.stamp_ns))
            self.extra[self.keys[w]] = self.extra.get(self.keys[w], 0) + 1
        self.open.clear()
        self.res.published = self.counts()
        try:
            _drain(self.session, self.baseline, self.res.published, INTERRUPT_DRAIN_S,
                   absent_s=None)
        except ReplayError:
            pass  # interrupted: what reached the recorders is what they keep
