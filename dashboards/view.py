"""Raw pbdlab recordings in Rerun: save an .rrd, or serve a live view.

Decoding is recorder.reading's: every message, nothing resampled. The common timeline is the
host receive time (MCAP ``log_time``), because each device stamps on its own clock.
"""

from __future__ import annotations

import os
import sys
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from urllib.parse import quote

import rerun as rr

from dashboards import bottle
from recorder.reading import (
    RecordingArrays,
    RecordingReadError,
    read_recording,
)

DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090

ViewError = RecordingReadError

@dataclass(frozen=True)
class ViewSummary:
    """What a conversion or a live view showed: messages per topic, shown and skipped."""

    mcap_path: Path
    rrd_path: Path | None
    rig: str
    duration_s: float
    messages: dict[str, int]
    skipped: dict[str, int]
    truncated: bool

    @classmethod
    def of(cls, data: RecordingArrays, rrd_path: Path | None = None) -> ViewSummary:
        return cls(
            mcap_path=data.path,
            rrd_path=rrd_path,
            rig=data.rig,
            duration_s=data.duration_s,
            messages=dict(data.messages),
            skipped=dict(data.skipped),
            truncated=data.truncated,
        )


@dataclass
class LiveView:
    """A recording being served; keep it open for as long as the viewer should have data.

    ``url`` is the web viewer's address (http) or, for a native viewer, the gRPC proxy the
    viewer was told to read (``rerun+http://.../proxy``).
    """

    url: str
    native: bool
    summary: ViewSummary
    recording: rr.RecordingStream = field(repr=False)

    def close(self) -> None:
        """Stop the gRPC server (a native viewer keeps what it received)."""
        self.recording.disconnect()

    def __enter__(self) -> LiveView:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

# --- edges: files and viewers ----------------------------------------------------------------


def recording_id(data: RecordingArrays) -> str:
    """A stable id for this recording: the same file gives the same id, two files two ids."""
    session = data.metadata.get("session", {})
    key = f"pbdlab:{data.rig}:{session.get('session_id', data.path.stem)}:{data.start_ns}"
    return str(uuid.uuid5(uuid.NAMESPACE_URL, key))


def _new_stream(data: RecordingArrays, application_id: str) -> rr.RecordingStream:
    return rr.RecordingStream(application_id, recording_id=recording_id(data))


def mcap_to_rrd(
    mcap_path: str | os.PathLike[str],
    rrd_path: str | os.PathLike[str],
    *,
    application_id: str = "pbdlab",
    rig: str | None = None,
) -> ViewSummary:
    """Convert a raw recording into an .rrd with the bottle-cap blueprint embedded.

    The file appears complete or not at all: it is written beside ``rrd_path`` and renamed.

    Raises
    ------
    ViewError
        As :func:`read_recording`.
    """
    data = read_recording(mcap_path, rig=rig)
    rrd_path = Path(rrd_path)
    partial = rrd_path.with_name(f".{rrd_path.name}.partial")
    rec = _new_stream(data, application_id)
    if not rec.is_enabled():  # type: ignore[misc]  # rerun's stub, not the call, is wrong
        raise RuntimeError(f"Rerun logging is disabled (RERUN=off); cannot write {rrd_path}")
    try:
        rec.save(partial, default_blueprint=bottle.blueprint())
        bottle.log_recording(rec, data, strict=True)
        rec.flush()
        rec.disconnect()  # closes the file sink and writes its footer
        os.replace(partial, rrd_path)
    except BaseException:
        rec.disconnect()
        partial.unlink(missing_ok=True)
        raise
    return ViewSummary.of(data, rrd_path)


def has_display() -> bool:
    """Whether a native viewer window could open here."""
    if sys.platform.startswith("linux"):
        return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))
    return True


def serve(
    mcap_path: str | os.PathLike[str],
    *,
    web_port: int | None = None,
    grpc_port: int | None = None,
    native: bool | None = None,
    application_id: str = "pbdlab",
    rig: str | None = None,
    server_memory_limit: str = "1GiB",
) -> LiveView:
    """Show a raw recording live: a native viewer if there is a display, else the web viewer.

    The servers bind all interfaces (Rerun's choice; the SDK has no bind option). The gRPC
    server runs until :meth:`LiveView.close`, the web viewer's HTTP server until the process
    exits; keep the returned object for as long as the view should have data.

    Parameters
    ----------
    web_port : web viewer HTTP port, default 9090; unused by a native viewer.
    grpc_port : gRPC proxy port, default 9876.
    native : force the native viewer (True) or the web viewer (False); default: has a display.
    """
    data = read_recording(mcap_path, rig=rig)
    grpc_port = DEFAULT_GRPC_PORT if grpc_port is None else grpc_port
    native = has_display() if native is None else native
    rec = _new_stream(data, application_id)
    bp = bottle.blueprint()
    if native:
        bundled = Path(sys.executable).with_name("rerun")
        rr.spawn(
            port=grpc_port,
            server_memory_limit=server_memory_limit,
            executable_path=str(bundled) if bundled.exists() else None,
            default_blueprint=bp,
            recording=rec,
        )
        url = f"rerun+http://127.0.0.1:{grpc_port}/proxy"
    else:
        grpc_url = rec.serve_grpc(
            grpc_port=grpc_port, default_blueprint=bp, server_memory_limit=server_memory_limit
        )
        web_port = DEFAULT_WEB_PORT if web_port is None else web_port
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=grpc_url)
        url = f"http://127.0.0.1:{web_port}/?url={quote(grpc_url, safe='')}"
    bottle.log_recording(rec, data)
    rec.flush()
    return LiveView(url=url, native=native, summary=ViewSummary.of(data), recording=rec)
