"""The simulated rig on zenoh: session announcement, device nodes, and the whole rig.

Every process derives the same world from (setup, trial, seed) and anchors it to the START
event's ``anchor_unix_ns``, so devices in separate processes, on separate hosts, publish the
streams of one demonstration. The rig coordinator waits for each device's DEVICE_DONE before
it announces STOP with the number of samples published per key. A device that never finishes
still gets the session ended: the STOP goes out with what was published and a note naming
the device, so a recorder waiting for it (``record --until-stop``) finishes its file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import queue
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import zenoh
from google.protobuf.message import DecodeError

import schemas
from learning.errors import PbdlabError
from recorder.capture import Filed
from recorder.delivery import ABSENT_S, DeliveryError, await_filed, listening_recorders
from services.sensors.messages import STREAMS, PreparedStream, prepare
from services.sensors.player import declare_publisher, play, reply_json, wait_matching
from services.sim import devices
from services.sim.setups import Demonstration, check_setup, make_demonstration, setup_devices

ALL_DEVICES = ("ft", "mocap", "tactile", "kinect")


class RigError(PbdlabError):
    """The rig could not run a session: a device missing, a bad setup, a timeout."""


@dataclass(frozen=True)
class SessionPlan:
    """What a START event announces."""

    rig: str
    setup: str
    trial: int
    seed: int
    speed: float
    anchor_unix_ns: int
    operator: str = "sim"

    @property
    def session_id(self) -> str:
        return f"{self.setup}_t{self.trial}"

    def event(self, kind: schemas.SessionEvent.Kind, seq: int,
              **extra: Any) -> schemas.SessionEvent:
        return schemas.SessionEvent(
            stamp_ns=time.time_ns(), seq=seq, kind=kind, rig=self.rig, setup=self.setup,
            trial=self.trial, session_id=self.session_id, seed=self.seed,
            anchor_unix_ns=self.anchor_unix_ns, speed=self.speed, operator=self.operator,
            **extra,
        )

    @classmethod
    def from_event(cls, ev: schemas.SessionEvent) -> SessionPlan:
        return cls(ev.rig, ev.setup, ev.trial, ev.seed, ev.speed, ev.anchor_unix_ns,
                   ev.operator)


@functools.lru_cache(maxsize=8)
def demonstration(setup: str, trial: int, seed: int) -> Demonstration:
    """The world of one session; every device and the session queryable share it."""
    return make_demonstration(setup, trial, seed)


def prepare_device(plan: SessionPlan, device: str) -> list[PreparedStream]:
    """Simulate one device for ``plan`` and serialise its samples."""
    demo = demonstration(plan.setup, plan.trial, plan.seed)
    s = devices.sample_device(demo, device)
    return prepare(device, s.t_s, s.seq, s.clock_ns, s.values, plan.anchor_unix_ns)


def session_info(plan: SessionPlan, running: bool = True) -> dict[str, object]:
    """The session queryable's reply: what the START says (``start``, while the session
    runs, so a device process started late or restarted can join it) plus the simulator's
    ground truth."""
    demo = demonstration(plan.setup, plan.trial, plan.seed)
    truth = dict(demo.ground_truth())
    truth["devices"] = devices.ground_truth_devices(demo)
    truth["anchor_unix_ns"] = plan.anchor_unix_ns
    out: dict[str, object] = {"session_id": plan.session_id, "sim_ground_truth": truth}
    if running:
        out["start"] = dataclasses.asdict(plan)
    return out


def session_in_progress(session: zenoh.Session, rig: str,
                        timeout_s: float = 2.0) -> SessionPlan | None:
    """The plan of the session ``rig`` is running now, from its session queryable; None when
    it runs none (or no rig answers)."""
    try:
        for reply in session.get(f"pbd/{rig}/@info/session", timeout=timeout_s):
            if reply.ok is None:
                continue
            start = json.loads(reply.ok.payload.to_bytes()).get("start")
            if isinstance(start, dict):
                return SessionPlan(**start)
    except (zenoh.ZError, ValueError, TypeError, AttributeError):
        return None
    return None


def remaining(streams: Sequence[PreparedStream], plan: SessionPlan,
              from_unix_ns: int) -> list[PreparedStream]:
    """The samples of ``streams`` still to come at ``from_unix_ns`` on ``plan``'s schedule:
    what a device joining a session late publishes (the rest is a gap in the recording)."""
    out = []
    for st in streams:
        due = plan.anchor_unix_ns + st.t_s * (1e9 / plan.speed)
        keep = np.flatnonzero(due >= from_unix_ns)
        out.append(dataclasses.replace(st, t_s=st.t_s[keep], seq=st.seq[keep],
                                       stamp_ns=st.stamp_ns[keep],
                                       payloads=[st.payloads[i] for i in keep.tolist()]))
    return out


@dataclass
class _Announcer:
    """The session key's publisher, with its own sequence numbers."""

    pub: zenoh.Publisher
    seq: int = 0
    lock: threading.Lock = field(default_factory=threading.Lock)

    def send(self, ev: schemas.SessionEvent) -> None:
        with self.lock:
            ev.seq, ev.stamp_ns = self.seq, time.time_ns()
            self.pub.put(ev.SerializeToString(),
                         attachment=schemas.pack_attachment(self.seq, ev.stamp_ns))
            self.seq += 1


def publish_device_session(
    session: zenoh.Session,
    plan: SessionPlan,
    names: Sequence[str],
    announcer: _Announcer,
    *,
    wait_subscribers_s: float = 0.0,
    stop: threading.Event | None = None,
    from_unix_ns: int | None = None,
) -> dict[str, int]:
    """Play ``names`` devices of ``plan`` in this process; DEVICE_DONE for each. Counts per key.

    ``from_unix_ns``: join the session late, publishing only what is due from then on."""
    streams = [s for d in names for s in prepare_device(plan, d)]
    if from_unix_ns is not None:
        streams = remaining(streams, plan, from_unix_ns)
    pubs = [declare_publisher(session, s.key(plan.rig), s.cls) for s in streams]
    try:
        if wait_subscribers_s > 0 and not wait_matching(pubs, wait_subscribers_s):
            raise RigError(f"no subscriber for {plan.rig} streams after {wait_subscribers_s} s")
        sent = play(pubs, streams, plan.anchor_unix_ns, plan.speed, stop=stop)
    finally:
        for p in pubs:
            p.undeclare()
    counts = {s.key(plan.rig): n for s, n in zip(streams, sent, strict=True)}
    for d in names:
        mine = {k: n for k, n in counts.items() if k.split("/")[2] == d}
        announcer.send(plan.event(schemas.SessionEvent.DEVICE_DONE, 0, device=d, published=mine))
    return counts


@dataclass(frozen=True)
class RigConfig:
    """One demonstration: which setup, how fast, which devices run here and elsewhere."""

    setup: str
    trial: int = 1
    seed: int = 0
    speed: float = 1.0
    rig: str = "bench1"
    devices: tuple[str, ...] = ALL_DEVICES
    external: tuple[str, ...] = ()
    wait_subscribers_s: float = 0.0
    device_timeout_s: float = 30.0
    delivery_timeout_s: float = 60.0
    lead_s: float = 1.0
    operator: str = "sim"


@dataclass
class RigResult:
    plan: SessionPlan
    published: dict[str, int] = field(default_factory=dict)
    wall_s: float = 0.0


def run_rig(session: zenoh.Session, cfg: RigConfig,
            status: Callable[[str], None] | None = None,
            stop: threading.Event | None = None) -> RigResult:
    """Announce one session, play the local devices, collect DONEs, announce STOP.

    A set ``stop`` cuts the session short: STOP goes out at once with what was published.
    """
    try:
        check_setup(cfg.setup)
    except ValueError as exc:
        raise RigError(str(exc)) from None
    watching = setup_devices(cfg.setup)
    both = sorted(set(cfg.devices) & set(cfg.external))
    if both:
        raise RigError(f"{', '.join(both)} cannot run both here and in another process "
                       f"(--devices and --external)")
    for d in (*cfg.devices, *cfg.external):
        if d not in STREAMS:
            raise RigError(f"unknown device {d!r}; expected some of {', '.join(ALL_DEVICES)}")
        if d not in watching:
            raise RigError(f"{cfg.setup} is watched only by {', '.join(watching)}, not {d}")
    say = status or (lambda _msg: None)
    t_start = time.monotonic()
    rig = cfg.rig
    tokens = [session.liveliness().declare_token(f"pbd/{rig}/@alive/{name}")
              for name in ("rig", *cfg.devices)]
    announcer = _Announcer(declare_publisher(session, f"pbd/{rig}/session",
                                             schemas.SessionEvent))
    done: queue.Queue[schemas.SessionEvent] = queue.Queue()
    sub = session.declare_subscriber(f"pbd/{rig}/session/**",
                                     _route_events({schemas.SessionEvent.DEVICE_DONE: done}))
    plan_box: list[SessionPlan] = []  # the plan once announced; emptied at STOP
    info_q = session.declare_queryable(
        f"pbd/{rig}/@info/session",
        reply_json(lambda: session_info(plan_box[0]) if plan_box else {}))
    device_qs = [session.declare_queryable(f"pbd/{rig}/@info/{d}",
                                           reply_json(_static_info(d))) for d in cfg.devices]
    try:
        _wait_tokens(session, rig, cfg.external, cfg.device_timeout_s, say)
        if cfg.wait_subscribers_s > 0 and not wait_matching([announcer.pub],
                                                            cfg.wait_subscribers_s):
            raise RigError(f"no subscriber on pbd/{rig}/session after {cfg.wait_subscribers_s} s")
        baseline = listening_recorders(session, cfg.wait_subscribers_s > 0)
        plan = SessionPlan(rig, cfg.setup, cfg.trial, cfg.seed, cfg.speed,
                           time.time_ns() + int(cfg.lead_s * 1e9), cfg.operator)
        plan_box.append(plan)
        announcer.send(plan.event(schemas.SessionEvent.START, 0))
        say(f"session {plan.session_id} started")
        demo = demonstration(cfg.setup, cfg.trial, cfg.seed)
        # A world without taps (the box tasks) gets no tap marker.
        marker = (_tap_marker(announcer, plan, float(demo.tap_times_s[0]))
                  if len(demo.tap_times_s) else None)
        published: dict[str, int] = {}
        if cfg.devices:
            published.update(publish_device_session(session, plan, cfg.devices, announcer,
                                                    wait_subscribers_s=cfg.wait_subscribers_s,
                                                    stop=stop))
        if stop is not None and stop.is_set():
            if marker is not None:
                marker.cancel()
            plan_box.clear()
            announcer.send(plan.event(schemas.SessionEvent.STOP, 0, note="interrupted"))
            return RigResult(plan, published, time.monotonic() - t_start)
        budget = cfg.device_timeout_s + (demo.duration_s / cfg.speed if cfg.speed > 0 else 0)
        try:
            _wait_done(done, plan, cfg.external, budget, published)
        except RigError as exc:
            # The session still ends for its recorders (a `record --until-stop` would wait
            # for ever), with what was published and which device failed.
            if marker is not None:
                marker.cancel()
            # as at a normal end, what was published is filed before the STOP goes out
            with contextlib.suppress(RigError):
                _await_recorders(session, baseline, published, cfg.delivery_timeout_s)
            plan_box.clear()
            announcer.send(plan.event(schemas.SessionEvent.STOP, 0, published=published,
                                      note=f"failed: {exc}"))
            raise
        if marker is not None:
            marker.join()
        session_key = f"pbd/{rig}/session"
        events = {session_key: 1 + (marker is not None) + len(cfg.devices),
                  **{f"{session_key}/{d}": 1 for d in cfg.external}}
        # Zenoh buffers what a publisher put; STOP goes out only once every recorder that
        # was listening has filed every sample, so no process ends with data in flight.
        try:
            _await_recorders(session, baseline, {**published, **events},
                             cfg.delivery_timeout_s)
        except RigError as exc:
            # Samples lost on the way (a link closed): the session still ends, saying so.
            plan_box.clear()
            announcer.send(plan.event(schemas.SessionEvent.STOP, 0, published=published,
                                      note=f"failed: {exc}"))
            raise
        plan_box.clear()
        announcer.send(plan.event(schemas.SessionEvent.STOP, 0, published=published))
        events[session_key] += 1
        # a `record --until-stop` leaves once it filed the STOP: not waited for then
        _await_recorders(session, baseline, events, cfg.delivery_timeout_s, absent_s=None)
        say(f"session {plan.session_id} stopped: {sum(published.values())} samples")
        return RigResult(plan, published, time.monotonic() - t_start)
    finally:
        for q in (info_q, *device_qs):
            q.undeclare()
        sub.undeclare()
        announcer.pub.undeclare()
        for token in tokens:
            token.undeclare()


TAP_MARKER_LEAD_S = 0.5


def _tap_marker(announcer: _Announcer, plan: SessionPlan, first_tap_s: float) -> threading.Timer:
    """Announce TAP_PROTOCOL shortly before the first tap (a marker, not a measurement)."""
    world_s = max(0.0, first_tap_s - TAP_MARKER_LEAD_S)
    # As fast as possible has no schedule: the marker follows START at once.
    wall_s = ((plan.anchor_unix_ns - time.time_ns()) / 1e9 + world_s / plan.speed
              if plan.speed > 0 else 0.0)
    timer = threading.Timer(max(0.0, wall_s), announcer.send, args=(plan.event(
        schemas.SessionEvent.TAP_PROTOCOL, 0, note=f"three taps from world time {world_s:.2f} s"),))
    timer.start()
    return timer


def _await_recorders(session: zenoh.Session, baseline: dict[str, Filed],
                     expected: dict[str, int], timeout_s: float,
                     absent_s: float | None = ABSENT_S) -> None:
    try:
        await_filed(session, baseline, expected, timeout_s, absent_s=absent_s)
    except DeliveryError as exc:
        raise RigError(str(exc)) from None


def _static_info(device: str) -> Callable[[], dict[str, object]]:
    info = devices.device_info(device)
    return lambda: info


def _route_events(
    routes: dict[int, queue.Queue[schemas.SessionEvent]],
) -> Callable[[zenoh.Sample], None]:
    """A subscriber callback that queues session events by kind; others are ignored."""

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            ev = schemas.SessionEvent.FromString(sample.payload.to_bytes())
        except DecodeError:
            return  # someone else's bad payload; the recorder quarantines it
        target = routes.get(ev.kind)
        if target is not None:
            target.put(ev)

    return on_sample


def _wait_done(done: queue.Queue[schemas.SessionEvent], plan: SessionPlan,
               external: Sequence[str], timeout_s: float, published: dict[str, int]) -> None:
    """Wait for every external device's DONE of ``plan``, adding what each published to
    ``published`` as it arrives (kept when another device never finishes)."""
    waiting = set(external)
    deadline = time.monotonic() + timeout_s
    while waiting:
        try:
            ev = done.get(timeout=max(0.0, deadline - time.monotonic()))
        except queue.Empty:
            raise RigError(f"devices {', '.join(sorted(waiting))} did not finish session "
                           f"{plan.session_id} within {timeout_s:.0f} s") from None
        if ev.session_id == plan.session_id and ev.anchor_unix_ns == plan.anchor_unix_ns:
            waiting.discard(ev.device)
            if ev.device in external:
                published.update(ev.published)


def _wait_tokens(session: zenoh.Session, rig: str, names: Sequence[str], timeout_s: float,
                 say: Callable[[str], None]) -> None:
    if not names:
        return
    alive: set[str] = set()
    lock = threading.Lock()

    def on_token(sample: zenoh.Sample) -> None:
        with lock:
            name = str(sample.key_expr).rsplit("/", 1)[-1]
            if sample.kind == zenoh.SampleKind.PUT:
                alive.add(name)
            else:
                alive.discard(name)

    sub = session.liveliness().declare_subscriber(f"pbd/{rig}/@alive/*", on_token, history=True)
    try:
        deadline = time.monotonic() + timeout_s
        say(f"waiting for devices {', '.join(names)}")
        while time.monotonic() < deadline:
            with lock:
                if set(names) <= alive:
                    return
            time.sleep(0.02)
        with lock:
            missing = sorted(set(names) - alive)
        raise RigError(f"devices {', '.join(missing)} not alive on pbd/{rig} "
                       f"after {timeout_s:.0f} s")
    finally:
        sub.undeclare()


STOP_WAIT_S = 120.0
JOIN_POLL_S = 2.0


def _wait_stop(stops: queue.Queue[schemas.SessionEvent], plan: SessionPlan,
               timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            ev = stops.get(timeout=0.2)
        except queue.Empty:
            continue
        if ev.anchor_unix_ns == plan.anchor_unix_ns:
            return True
    return False


class DeviceNode:
    """One device in its own process: plays every START it hears on its rig."""

    def __init__(self, session: zenoh.Session, device: str, *, rig: str = "bench1",
                 wait_subscribers_s: float = 0.0) -> None:
        if device not in STREAMS:
            raise RigError(f"unknown device {device!r}; expected one of {', '.join(ALL_DEVICES)}")
        self.session, self.device, self.rig = session, device, rig
        self.wait_subscribers_s = wait_subscribers_s
        self.stop = threading.Event()

    def run(self, sessions: int | None = None,
            status: Callable[[str], None] | None = None) -> int:
        """Serve sessions until ``sessions`` have been played (None: until stopped)."""
        say = status or (lambda _msg: None)
        starts: queue.Queue[schemas.SessionEvent] = queue.Queue()
        stops: queue.Queue[schemas.SessionEvent] = queue.Queue()
        on_event = _route_events({schemas.SessionEvent.START: starts,
                                  schemas.SessionEvent.STOP: stops})

        key = f"pbd/{self.rig}"
        sub = self.session.declare_subscriber(f"{key}/session", on_event)
        info = self.session.declare_queryable(f"{key}/@info/{self.device}",
                                              reply_json(_static_info(self.device)))
        token = self.session.liveliness().declare_token(f"{key}/@alive/{self.device}")
        announcer = _Announcer(declare_publisher(self.session, f"{key}/session/{self.device}",
                                                 schemas.SessionEvent))
        played = 0
        # A session already running (this process restarted, or started late) is joined
        # where it stands: what was due before now stays a gap in the recording. The rig is
        # asked at the start and whenever no START came for a while (a query can time out).
        seen: set[SessionPlan] = set()
        next_ask = 0.0
        try:
            say(f"{self.device} ready on {key}")
            while not self.stop.is_set() and (sessions is None or played < sessions):
                from_ns = None
                try:
                    plan = SessionPlan.from_event(starts.get(timeout=0.2))
                except queue.Empty:
                    if time.monotonic() < next_ask:
                        continue
                    next_ask = time.monotonic() + JOIN_POLL_S
                    running = session_in_progress(self.session, self.rig)
                    if running is None or running in seen:
                        continue
                    plan, from_ns = running, time.time_ns()
                    if from_ns <= plan.anchor_unix_ns:
                        from_ns = None  # not started yet (its START is on the way): all of it
                if plan in seen:
                    continue  # the START of a session this process joined, or skipped
                seen.add(plan)
                if self.device not in setup_devices(plan.setup):
                    say(f"{self.device}: {plan.session_id} is not watched by {self.device}; "
                        f"skipped")
                    continue
                if from_ns is not None and plan.speed <= 0:
                    say(f"{self.device}: {plan.session_id} runs as fast as possible and "
                        f"has no schedule to join; skipped")
                    continue
                say(f"{self.device}: {'joining' if from_ns else 'playing'} {plan.session_id}")
                publish_device_session(self.session, plan, [self.device], announcer,
                                       wait_subscribers_s=self.wait_subscribers_s,
                                       stop=self.stop, from_unix_ns=from_ns)
                played += 1
                # Leaving before the rig's STOP could drop samples still in zenoh's queues.
                _wait_stop(stops, plan, STOP_WAIT_S)
        finally:
            announcer.pub.undeclare()
            token.undeclare()
            info.undeclare()
            sub.undeclare()
        return played
