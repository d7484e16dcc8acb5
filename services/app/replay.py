"""Replay a recording onto the bus; re-record a recording through a real zenoh pair.

The edge around :mod:`services.replay`: a request in, the zenoh session, progress, a typed
result out. :func:`rerecord` is the path the regression harness takes: the file replayed at
``speed`` through two zenoh sessions on a free loopback port into the pbdlab recorder.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

import schemas
from recorder.capture import Capture, CaptureConfig, CaptureStatus
from services.app.progress import Progress, silent
from services.replay import PlayResult, ReplayConfig, load, play, schedule
from services.replay.schedule import Schedule
from services.transport import TransportConfig, free_loopback_endpoint, open_session

__all__ = ["ReplayRequest", "ReplayResult", "replay", "rerecord", "summary_lines"]


@dataclass(frozen=True, kw_only=True)
class ReplayRequest(ReplayConfig):
    """One replay: the file and the bus, beside the selection and the pace of
    :class:`~services.replay.ReplayConfig` (which it is, for the player)."""

    file: Path
    transport: TransportConfig = TransportConfig()  # empty: connect to the default hub


@dataclass(kw_only=True)
class ReplayResult(PlayResult):
    """What a replay published and how fast (:class:`~services.replay.PlayResult`), and what
    the file held that it could not play."""

    file: Path
    profile: str  # the MCAP header's profile: "pbdlab-raw" for the recorder's files
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (topic, why)
    truncated: str | None = None


def prepare(req: ReplayRequest, progress: Progress = silent) -> Schedule:
    """Read and select what ``req`` replays; warnings (a torn file, channels that cannot be
    published) go to ``progress`` as one line each."""
    sched = schedule(load(req.file), req)
    if sched.truncated:
        progress(f"{req.file}: {sched.truncated}; replaying what came before")
    line = sched.skipped_line()
    if line:
        progress(line)
    return sched


def replay(req: ReplayRequest, progress: Progress = silent) -> ReplayResult:
    """Publish ``req.file`` on the bus; Ctrl-C ends it early with ``interrupted`` set."""
    sched = prepare(req, progress)
    with open_session(req.transport) as session:
        progress(f"replaying {len(sched)} messages on {len(sched.streams)} keys from "
                 f"{req.file}; waiting up to {req.wait_subscribers_s:g} s for subscribers")
        res = play(session, sched, req, status=progress)
    if res.unmatched and not res.interrupted:
        progress(f"no subscriber took {len(res.unmatched)} key(s): "
                 f"{', '.join(res.unmatched[:5])}{' …' if len(res.unmatched) > 5 else ''}")
    return ReplayResult(**{f.name: getattr(res, f.name) for f in fields(PlayResult)},
                        file=req.file, profile=sched.profile, skipped=list(sched.skipped),
                        truncated=sched.truncated)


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
