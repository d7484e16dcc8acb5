"""What every pbdlab Rerun layout shares: a strict-or-warn logger and saving to ``.rrd``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import rerun as rr
import rerun.blueprint as rrb

__all__ = ["StreamLogger", "write_rrd"]


@dataclass(frozen=True)
class StreamLogger:
    """One recording stream and its strictness (True raises, None or False warns)."""

    rec: rr.RecordingStream
    strict: bool | None

    def static(self, path: str, *archetypes: rr.AsComponents) -> None:
        self.rec.log(path, *archetypes, static=True, strict=self.strict)


def write_rrd(path: str, application_id: str, title: str, blueprint: rrb.Blueprint,
              log: Callable[..., None], **kw: Any) -> None:
    """Save ``log(rec, **kw)`` as ``.rrd`` with ``blueprint`` as its default layout."""
    rec = rr.RecordingStream(application_id)
    rec.save(path, default_blueprint=blueprint)
    rec.send_recording_name(title)
    log(rec, **kw)
    rec.flush()
    rec.disconnect()
