"""Replay of MCAP recordings onto zenoh: what to publish (:mod:`services.replay.schedule`)
and publishing it with the recorded timing (:mod:`services.replay.player`).

A raw pbdlab recording plays back as its devices published it: the same keys, payloads,
encodings and (sequence, device stamp) attachments, the session events, and the ``@info``
queryables a recorder asks for channel metadata. Any other MCAP file plays the channels
whose message encoding is known as bytes on keys derived from their topics.
"""

from __future__ import annotations

from services.replay.player import PlayResult, play
from services.replay.schedule import ReplayConfig, ReplayError, Schedule, load, schedule

__all__ = ["PlayResult", "ReplayConfig", "ReplayError", "Schedule", "load", "play", "schedule"]
