"""What every pbdlab Rerun layout shares: a strict-or-warn logger, recording properties, the
cap and hand markers of the bottle-cap scenes, and saving to ``.rrd``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

from learning.errors import PbdlabError

__all__ = [
    "AXIS_LENGTH_M",
    "RrdWriteError",
    "StreamLogger",
    "cap_marker",
    "hand_marker",
    "save_to",
    "send_properties",
    "write_rrd",
]

AXIS_LENGTH_M = 0.03  # a body's axes in the bottle-cap scenes; the world's are 3× as long
CAP_HALF_SIZE_M = (0.016, 0.016, 0.008)
HAND_RADIUS_M = 0.012
CAP_RGB = (200, 60, 60)


@dataclass(frozen=True)
class StreamLogger:
    """One recording stream and its strictness (True raises, None or False warns)."""

    rec: rr.RecordingStream
    strict: bool | None

    def static(self, path: str, *archetypes: rr.AsComponents) -> None:
        self.rec.log(path, *archetypes, static=True, strict=self.strict)


def send_properties(rec: rr.RecordingStream, metadata: dict[str, dict[str, str]]) -> None:
    """Each non-empty MCAP metadata record as a recording property of that name."""
    for name, values in sorted(metadata.items()):
        if values:
            rec.send_property(name, rr.AnyValues(**values))  # type: ignore[arg-type]


def cap_marker(label: str = "cap") -> rr.Boxes3D:
    """The cap as a box in its own frame (half sizes in m)."""
    return rr.Boxes3D(half_sizes=[CAP_HALF_SIZE_M], colors=[CAP_RGB], labels=[label])


def hand_marker(label: str, rgb: tuple[int, int, int] | None = None) -> rr.Points3D:
    """A mocap body other than the cap as a point at its frame's origin (radius in m)."""
    return rr.Points3D([[0.0, 0.0, 0.0]], radii=HAND_RADIUS_M,
                       colors=None if rgb is None else [rgb], labels=[label])


class RrdWriteError(PbdlabError):
    """An ``.rrd`` file could not be opened for writing: the path, or Rerun switched off."""


def save_to(path: str, blueprint: rrb.Blueprint, application_id: str,
            recording_id: str | None = None) -> rr.RecordingStream:
    """A recording stream sent to the file ``path`` with ``blueprint`` as its default
    layout; a folder that does not exist, or Rerun switched off, is one line naming the
    file (checked before the stream exists, so nothing is buffered and dropped)."""
    folder = Path(path).parent
    if not folder.is_dir():
        raise RrdWriteError(f"cannot write {path}: no folder {folder}")
    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if not rec.is_enabled():  # type: ignore[misc]  # rerun's stub, not the call, is wrong
        raise RrdWriteError(f"Rerun logging is disabled (RERUN=off); cannot write {path}")
    try:
        rec.save(path, default_blueprint=blueprint)
    except RuntimeError as exc:  # rerun's Rust side: the file could not be created
        raise RrdWriteError(f"cannot write {path}: {exc}") from None
    return rec


def write_rrd(path: str, application_id: str, title: str, blueprint: rrb.Blueprint,
              log: Callable[..., None], **kw: Any) -> None:
    """Save ``log(rec, **kw)`` as ``.rrd`` with ``blueprint`` as its default layout."""
    rec = save_to(path, blueprint, application_id)
    rec.send_recording_name(title)
    log(rec, **kw)
    rec.flush()
    rec.disconnect()
