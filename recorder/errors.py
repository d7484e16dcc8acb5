"""The recorder's errors, under pbdlab's one root (:class:`learning.errors.PbdlabError`)."""

from __future__ import annotations

from learning.errors import PbdlabError

__all__ = ["NotARecordingError", "RecordingError"]


class RecordingError(PbdlabError):
    """A recording could not be written: the path, the disk, the transport."""


class NotARecordingError(PbdlabError):
    """A file is not an MCAP file, or not one pbdlab wrote."""
