"""The recorder's errors: one root, a few specific ones."""

from __future__ import annotations


class PbdlabError(Exception):
    """Root of every error pbdlab raises on purpose; the CLI prints it as one line."""


class RecordingError(PbdlabError):
    """A recording could not be written: the path, the disk, the transport."""


class NotARecordingError(PbdlabError):
    """A file is not an MCAP file, or not one pbdlab wrote."""
