"""Record the bus into a raw MCAP file; restore a recording whose recorder was killed."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from learning.errors import ParameterError
from recorder.capture import Capture, CaptureConfig, CaptureStatus
from recorder.recover import RecoverReport
from recorder.recover import recover as restore
from services.transport import DEFAULT_HUB, TransportConfig, open_session

if TYPE_CHECKING:
    from dashboards.live import LiveView, RerunTarget

__all__ = ["RecordRequest", "record", "recover", "status_line", "summary_lines"]


@dataclass(frozen=True)
class RecordRequest:
    out: Path
    keys: str = "pbd/**"
    duration_s: float | None = None  # None: until a STOP (until_stop) or interrupted
    until_stop: bool = False
    transport: TransportConfig = TransportConfig()  # empty: listen on the default hub
    rerun: RerunTarget | None = None  # a live view of what is recorded


def record(req: RecordRequest, on_status: Callable[[CaptureStatus], None] | None = None,
           on_live: Callable[[LiveView], None] | None = None) -> CaptureStatus:
    """Capture until the duration, a drained STOP, or KeyboardInterrupt; the final counts.
    With ``req.rerun`` a live view watches the same keys on the same session (declared after
    the recorder, so a publisher waiting for a subscriber waits for the recorder), handed to
    ``on_live`` open when the file is finished (else closed)."""
    if req.duration_s is not None and not (math.isfinite(req.duration_s) and req.duration_s > 0):
        raise ParameterError(f"duration_s must be a positive number of seconds, got "
                             f"{req.duration_s!r}")
    transport = req.transport
    if not (transport.connect or transport.listen or transport.config_file):
        transport = TransportConfig(listen=(DEFAULT_HUB,))  # the recorder is the hub
    cfg = CaptureConfig(out=req.out, keys=req.keys, duration_s=req.duration_s,
                        until_stop=req.until_stop)
    from services.app.live import showing

    with open_session(transport) as session, showing(req.rerun, on_live) as view:
        cap = Capture(session, cfg)
        cap.start()
        if view is not None:
            view.subscribe(session, req.keys)
        try:
            cap.wait(on_status or (lambda _st: None))
        except KeyboardInterrupt:
            pass
        return cap.close()


def status_line(st: CaptureStatus) -> str:
    return (f"{st.elapsed_s:7.1f} s  {st.messages:9d} msgs  {st.rate_hz:9.0f} msg/s  "
            f"{len(st.streams)} channels  gaps {st.gaps}  quarantined {st.quarantined}  "
            f"queued {st.queued}")


def summary_lines(path: Path, st: CaptureStatus) -> list[str]:
    lines = [f"recorded {st.messages} messages on {len(st.streams)} channels into {path} "
             f"in {st.elapsed_s:.1f} s"]
    for s in sorted(st.streams, key=lambda s: s.key):
        lines.append(f"  {s.key:32s} {s.schema:24s} {s.messages:8d} msgs  gaps {s.gaps}"
                     + (f"  quarantined {s.quarantined}" if s.quarantined else ""))
    missing = st.missing()
    if missing:
        lines.append(f"  MISSING versus what the publishers announced: {missing}")
    elif st.expected:
        lines.append("  every sample the publishers announced is in the file")
    return lines


def recover(source: Path, out: Path) -> RecoverReport:
    """Restore what a killed recorder's file holds into a finished, indexed file."""
    if not Path(source).exists():
        raise ParameterError(f"{source} does not exist")
    return restore(Path(source), Path(out))
