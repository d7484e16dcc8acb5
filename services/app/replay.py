"""Replay a recording onto the bus; re-record a recording through a real zenoh pair.

The edge around :mod:`services.replay`: a request in, the zenoh session, progress, a typed
result out. :func:`rerecord` is the path the regression harness takes: the file replayed at
``speed`` through two zenoh sessions on a free loopback port into the pbdlab recorder.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import schemas
from recorder.capture import Capture, CaptureConfig, CaptureStatus
from services.app.progress import Progress, silent
from services.replay import ReplayConfig, load, play, schedule
from services.replay.schedule import Schedule
from services.transport import TransportConfig, free_loopback_endpoint, open_session

__all__ = ["ReplayRequest", "ReplayResult", "replay", "rerecord", "summary_lines"]


@dataclass(frozen=True)
class ReplayRequest:
    """One replay: the file, the selection, the pace, and the bus (see ReplayConfig)."""

    file: Path
    speed: float = 1.0  # recorded seconds per wall second; 0 as fast as the link takes
    start_s: float | None = None
    end_s: float | None = None
    keys: tuple[str, ...] = ()
    exclude: tuple[str, ...] = ()
    remap: tuple[tuple[str, str], ...] = ()
    rig: str | None = None
    loop: int = 1
    wait_subscribers_s: float = 10.0
    delivery_timeout_s: float = 60.0
    transport: TransportConfig = TransportConfig()  # empty: connect to the default hub

    def config(self) -> ReplayConfig:
        return ReplayConfig(speed=self.speed, start_s=self.start_s, end_s=self.end_s,
                            keys=self.keys, exclude=self.exclude, remap=self.remap,
                            rig=self.rig, loop=self.loop,
                            wait_subscribers_s=self.wait_subscribers_s,
                            delivery_timeout_s=self.delivery_timeout_s)


@dataclass(frozen=True)
class ReplayResult:
    """What a replay published and how fast."""

    file: Path
    profile: str  # the MCAP header's profile: "pbdlab-raw" for the recorder's files
    published: dict[str, int]  # messages per key, every loop
    bytes: int
    wall_s: float  # the whole replay: waiting for subscribers, publishing, draining
    publish_s: float  # from the first put to the last
    recorded_s: float  # recorded time played, every loop
    loops: int
    recorders: int  # recorders that held the drain handshake
    unmatched: list[str] = field(default_factory=list)  # keys no subscriber took
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (topic, why)
    truncated: str | None = None
    interrupted: bool = False

    @property
    def messages(self) -> int:
        return sum(self.published.values())

    @property
    def speed(self) -> float:
        """Recorded seconds per wall second while publishing."""
        return self.recorded_s / self.publish_s if self.publish_s > 0 else float("inf")


def prepare(req: ReplayRequest, progress: Progress = silent) -> Schedule:
    """Read and select what ``req`` replays; warnings (a torn file, channels that cannot be
    published) go to ``progress`` as one line each."""
    sched = schedule(load(req.file), req.config())
    if sched.truncated:
        progress(f"{req.file}: {sched.truncated}; replaying what came before")
    line = sched.skipped_line()
    if line:
        progress(line)
    return sched


def replay(req: ReplayRequest, progress: Progress = silent) -> ReplayResult:
    """Publish ``req.file`` on the bus; Ctrl-C ends it early with ``interrupted`` set."""
    sched = prepare(req, progress)
    cfg = req.config()
    with open_session(req.transport) as session:
        progress(f"replaying {len(sched)} messages on {len(sched.streams)} keys from "
                 f"{req.file}; waiting up to {req.wait_subscribers_s:g} s for subscribers")
        res = play(session, sched, cfg, status=progress)
    if res.unmatched and not res.interrupted:
        progress(f"no subscriber took {len(res.unmatched)} key(s): "
                 f"{', '.join(res.unmatched[:5])}{' …' if len(res.unmatched) > 5 else ''}")
    return ReplayResult(file=req.file, profile=sched.profile, published=dict(res.published),
                        bytes=res.bytes, wall_s=res.wall_s, publish_s=res.publish_s,
                        recorded_s=res.recorded_s, loops=res.loops, recorders=res.recorders,
                        unmatched=res.unmatched, skipped=list(sched.skipped),
                        truncated=sched.truncated, interrupted=res.interrupted)


def rerecord(source: Path, out: Path, *, speed: float = 0.0, keys: tuple[str, ...] = (),
             exclude: tuple[str, ...] = (), timeout_s: float = 120.0) -> CaptureStatus:
    """Replay `source` through a real zenoh pair on free loopback ports into a recorder
    (recorder.capture.Capture with until_stop) writing `out`; the recorder's final status."""
    cfg = ReplayConfig(speed=speed, keys=keys, exclude=exclude,
                       wait_subscribers_s=min(30.0, timeout_s), delivery_timeout_s=timeout_s)
    sched = schedule(load(Path(source)), cfg)
    has_stop = bool(np.any(sched.kind == schemas.SessionEvent.STOP))
    endpoint = free_loopback_endpoint()
    with open_session(TransportConfig(listen=(endpoint,))) as hub, \
            open_session(TransportConfig(connect=(endpoint,))) as peer:
        # "**": a foreign file's keys are outside pbd/ and are recorded too.
        cap = Capture(hub, CaptureConfig(out=Path(out), keys="**", until_stop=True))
        cap.start()
        watchdog = threading.Timer(timeout_s, cap.stop)
        watchdog.start()
        try:
            play(peer, sched, cfg)
            if not has_stop:
                cap.stop()  # drained by the handshake: everything is in the file
            cap.wait()
        finally:
            watchdog.cancel()
            final = cap.close()
    return final


def summary_lines(res: ReplayResult) -> list[str]:
    """The end-of-replay summary: messages per key, wall time, achieved speed."""
    state = "interrupted after" if res.interrupted else "replayed"
    speed = f"{res.speed:.2f}× recorded time" if res.speed != float("inf") else "at once"
    lines = [f"{state} {res.messages} messages ({res.bytes / 1e6:.1f} MB) on "
             f"{len(res.published)} keys from {res.file} in {res.wall_s:.1f} s "
             f"({res.loops} loop{'s' if res.loops != 1 else ''}, publishing {speed}, "
             f"{res.messages / res.publish_s if res.publish_s > 0 else 0:.0f} msg/s); "
             f"{res.recorders} recorder(s) drained"]
    for key in sorted(res.published):
        lines.append(f"  {key:40s} {res.published[key]:8d} msgs")
    return lines
