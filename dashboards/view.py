"""pbdlab recordings in Rerun: save an .rrd, or serve a live view.

Either kind of file opens. A raw recording (decoded by recorder.reading: every message, nothing
resampled) is shown on host receive time (MCAP ``log_time``), because each device stamps on its
own clock, with the bottle-cap layout. An aligned file (header profile ``pbdlab-aligned``, read
by recorder.aligned_io) is shown on its common clock, t = 0 at the last tap, with the aligned
layout (cycles marked). The header's profile alone decides which.
"""

from __future__ import annotations

import os
import sys
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING

import rerun as rr
import rerun.blueprint as rrb

from dashboards import aligned, raw
from dashboards.live_viewer import DEFAULT_WEB_PORT
from dashboards.rrd import save_to
from recorder.arrays import RecordingArrays
from recorder.reading import RecordingReadError, read_recording

if TYPE_CHECKING:
    from dashboards.live_viewer import Viewer
    from recorder.aligned_io import AlignedFile


ViewError = RecordingReadError

@dataclass(frozen=True)
class ViewSummary:
    """What a conversion or a live view showed: messages per topic, shown and skipped.

    ``kind`` is ``raw`` or ``aligned``, the file's kind and so the layout it was shown with.
    """

    mcap_path: Path
    rrd_path: Path | None
    rig: str
    duration_s: float
    messages: dict[str, int]
    skipped: dict[str, int]
    truncated: bool
    kind: str = "raw"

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

    @classmethod
    def of_aligned(cls, data: AlignedFile, rrd_path: Path | None = None) -> ViewSummary:
        prefix = f"pbd/{data.rig}/aligned"
        messages = {f"{prefix}/object": len(data.t_s)}
        messages |= {f"{prefix}/{name}": len(t) for name, (t, _, _) in sorted(data.series.items())}
        messages[f"{prefix}/segments"] = len(data.segments)
        return cls(
            mcap_path=data.path,
            rrd_path=rrd_path,
            rig=data.rig,
            duration_s=float(data.t_s[-1] - data.t_s[0]) if len(data.t_s) else 0.0,
            messages=messages,
            skipped={},
            truncated=False,
            kind="aligned",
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
    viewer: Viewer | None = field(default=None, repr=False)

    def close(self) -> None:
        """Stop the gRPC server and the web viewer (a native viewer keeps what it received)."""
        self.recording.disconnect()
        if self.viewer is not None:
            self.viewer.close()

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


def recording_id(data: RecordingArrays | AlignedFile) -> str:
    """A stable id for this recording: the same file gives the same id, two files two ids.

    An aligned file and the raw recording it came from get different ids.
    """
    session = data.metadata.get("session", {})
    name = session.get("session_id", data.path.stem)
    if isinstance(data, RecordingArrays):
        key = f"pbdlab:{data.rig}:{name}:{data.start_ns}"
    else:
        key = f"pbdlab-aligned:{data.rig}:{name}:{data.alignment.get('zero_unix_ns')}"
    return str(uuid.uuid5(uuid.NAMESPACE_URL, key))


@dataclass(frozen=True)
class _Dashboard:
    """A file ready to show: its layout, its logger and what the view will say it showed."""

    blueprint: rrb.Blueprint
    log: Callable[[rr.RecordingStream, bool | None], None]
    recording_id: str
    summary: ViewSummary


def is_aligned(path: str | os.PathLike[str]) -> bool:
    """Whether ``path`` is an aligned file, by its MCAP header's profile.

    Anything whose header cannot be read (missing, not MCAP) is not; the raw reader then says
    what is wrong with it.
    """
    from mcap.reader import make_reader

    from recorder.aligned_io import PROFILE

    try:
        with open(path, "rb") as f:
            return make_reader(f).get_header().profile == PROFILE
    except Exception:  # whatever the header reader raises, the file is not an aligned one
        return False


def _open(mcap_path: str | os.PathLike[str], rig: str | None) -> _Dashboard:
    """Read either kind of file and pick its layout and logger."""
    if not is_aligned(mcap_path):
        data_raw = read_recording(mcap_path, rig=rig)
        return _Dashboard(
            blueprint=raw.blueprint(),
            log=lambda rec, strict: raw.log_recording(rec, data_raw, strict=strict),
            recording_id=recording_id(data_raw),
            summary=ViewSummary.of(data_raw),
        )
    from recorder.aligned_io import read_aligned

    data = read_aligned(mcap_path)
    if rig is not None and rig != data.rig:
        raise RecordingReadError(f"{data.path}: an aligned file of rig {data.rig!r}, not {rig!r}")
    return _Dashboard(
        blueprint=aligned.blueprint(),
        log=lambda rec, strict: aligned.log_aligned(rec, data, strict=strict),
        recording_id=recording_id(data),
        summary=ViewSummary.of_aligned(data),
    )


def mcap_to_rrd(
    mcap_path: str | os.PathLike[str],
    rrd_path: str | os.PathLike[str],
    *,
    application_id: str = "pbdlab",
    rig: str | None = None,
) -> ViewSummary:
    """Convert a recording into an .rrd with its blueprint embedded.

    A raw recording gets the bottle-cap blueprint, an aligned file the aligned one (cycles
    marked, common clock). The file appears complete or not at all: it is written beside
    ``rrd_path`` and renamed.

    Raises
    ------
    ViewError
        As :func:`read_recording`, or :func:`recorder.aligned_io.read_aligned` for an aligned
        file.
    """
    board = _open(mcap_path, rig)
    rrd_path = Path(rrd_path)
    partial = rrd_path.with_name(f".{rrd_path.name}.partial")
    rec = save_to(str(partial), board.blueprint, application_id, board.recording_id)
    try:
        board.log(rec, True)
        rec.flush()
        rec.disconnect()  # closes the file sink and writes its footer
        os.replace(partial, rrd_path)
    except BaseException:
        rec.disconnect()
        partial.unlink(missing_ok=True)
        raise
    return replace(board.summary, rrd_path=rrd_path)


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
    bind: str = "127.0.0.1",
) -> LiveView:
    """Show a recording (raw or aligned) live: a native viewer if there is a display, else the
    web viewer.

    The servers listen on ``bind``, loopback by default, through the live view's
    :class:`~dashboards.live_viewer.Viewer` (the SDK's ``serve_grpc``, ``serve_web_viewer``
    and ``spawn`` bind every interface). The gRPC server and the web viewer run until
    :meth:`LiveView.close`; keep the returned object for as long as the view should have data.

    Parameters
    ----------
    web_port : web viewer HTTP port, default 9090; unused by a native viewer.
    grpc_port : gRPC proxy port, default 9876.
    native : force the native viewer (True) or the web viewer (False); default: has a display.
    """
    from dashboards.live_viewer import RerunTarget, Viewer

    board = _open(mcap_path, rig)
    native = has_display() if native is None else native
    viewer = Viewer(RerunTarget(viewer="spawn" if native else "serve", port=grpc_port,
                                memory_limit=server_memory_limit, bind=bind,
                                web_port=DEFAULT_WEB_PORT if web_port is None else web_port))
    viewer.start()
    rec = rr.RecordingStream(application_id, recording_id=board.recording_id)
    rec.set_sinks(*viewer.sinks(), default_blueprint=board.blueprint)
    board.log(rec, None)
    rec.flush()
    url = viewer.web_url or viewer.url or ""
    return LiveView(url=url, native=native, summary=board.summary, recording=rec, viewer=viewer)
