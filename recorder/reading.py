"""Reading raw pbdlab recordings: every message of an MCAP file decoded into arrays.

One front-to-back pass (:mod:`recorder.mcap_scan`), so a file cut short (a killed recorder) is
read up to the cut. This module picks the rig and the streams to show; :mod:`recorder.decode`
turns each stream's payloads into the arrays of :mod:`recorder.arrays`.
"""

from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import Message

from recorder.arrays import Events, Poses, RecordingArrays, Skeleton, Tactile, Wrench
from recorder.decode import Payloads, decode_payloads
from recorder.errors import NotARecordingError
from recorder.mcap_scan import (
    Channel,
    McapScan,
    McapScanError,
    UnsupportedCompression,
    scan_mcap,
)
from schemas import ForceTorque, FrameTransform, SessionEvent, SkeletonFrame, TactileFrame

__all__ = ["RecordingReadError", "read_recording", "scan_file"]

log = logging.getLogger(__name__)

# Streams the view shows, by the key after ``pbd/<rig>/``; ``mocap/<body>`` is matched apart.
_STREAMS: dict[str, type[Message]] = {
    "ft/wrench": ForceTorque,
    "tactile/glove": TactileFrame,
    "kinect/skeleton": SkeletonFrame,
    "session": SessionEvent,
}
_MOCAP_PREFIX = "mocap/"


class RecordingReadError(NotARecordingError, ValueError):
    """A recording that cannot be viewed; the message names the file and says why."""


@dataclass(frozen=True, eq=False)
class _Stream:
    """Every message of one stream, in file order: one or more channels of a topic that share
    an encoding and a schema name (a restarted writer registers its topics again)."""

    channel: Channel
    log_time: np.ndarray
    offset: np.ndarray
    length: np.ndarray


def read_recording(path: str | os.PathLike[str], *, rig: str | None = None) -> RecordingArrays:
    """Decode every message of a raw pbdlab MCAP recording into arrays.

    The file is read front to back, so a recording whose writer died (no summary, a torn last
    chunk) yields everything before the tear, with ``truncated`` set.

    Parameters
    ----------
    path : the ``.mcap`` file.
    rig : which rig's ``pbd/<rig>/...`` channels to read; by default the ``session`` metadata's
        rig, else the only rig in the file.

    Raises
    ------
    ViewError
        The file is missing, is not MCAP, or holds no pbdlab channel to show.
    """
    path = Path(path)
    scan = scan_file(path)
    streams = _streams(scan)
    metadata = {m.name: dict(m.metadata) for m in scan.metadata}
    rig = _choose_rig(path, streams, metadata, rig)
    starts = [int(s.log_time.min()) for s in streams if len(s.log_time)]
    if not starts:
        raise RecordingReadError(f"{path}: holds no messages")
    arrays: dict[str, Any] = {"wrench": None, "tactile": None, "skeleton": None, "events": None}
    poses: dict[str, Poses] = {}
    messages: dict[str, int] = {}
    skipped: dict[str, int] = {}
    u8 = np.frombuffer(scan.data, dtype=np.uint8)
    for st in sorted(streams, key=lambda s: s.channel.topic):
        topic = st.channel.topic
        if not len(st.log_time):
            continue
        decoded = _decode(st, rig, scan.data, u8)
        if decoded is None:
            skipped[topic] = skipped.get(topic, 0) + len(st.log_time)
            continue
        stream, n_bad = decoded
        if n_bad:
            log.warning("%s: %d messages on %s do not decode; skipped", path, n_bad, topic)
            skipped[topic] = skipped.get(topic, 0) + n_bad
        if not len(stream.receive_ns):
            continue
        messages[topic] = len(stream.receive_ns)
        if isinstance(stream, Poses):
            poses[topic.removeprefix(f"pbd/{rig}/{_MOCAP_PREFIX}")] = stream
        else:
            slot = {Wrench: "wrench", Tactile: "tactile", Skeleton: "skeleton", Events: "events"}
            arrays[slot[type(stream)]] = stream
    if not messages:
        raise RecordingReadError(f"{path}: no decodable pbdlab messages for rig {rig!r}")
    return RecordingArrays(
        path=path,
        rig=rig,
        start_ns=min(starts),
        poses=poses,
        metadata=metadata,
        messages=messages,
        skipped=skipped,
        truncated=not scan.complete,
        **arrays,
    )


def scan_file(path: Path) -> McapScan:
    """Every record of the MCAP file ``path``, with one-line errors for a missing, non-MCAP
    or unsupported file; a torn tail is logged and left out."""
    if not path.is_file():
        raise RecordingReadError(f"{path}: no such file")
    try:
        scan = scan_mcap(path.read_bytes())
    except UnsupportedCompression as exc:
        raise RecordingReadError(f"{path}: {exc}") from exc
    except McapScanError as exc:
        raise RecordingReadError(f"{path}: not an MCAP file ({exc})") from exc
    if scan.tear is not None:
        log.warning("%s: unreadable near byte %d (%s); keeping what came before",
                    path, scan.tear.offset, scan.tear.reason)
    return scan


def _streams(scan: McapScan) -> list[_Stream]:
    """Channels grouped by (topic, encoding, schema name), in order of first registration."""
    groups: dict[tuple[str, str, str], list[Channel]] = {}
    for ch in scan.channels.values():
        key = (ch.topic, ch.message_encoding, ch.schema.name if ch.schema else "")
        groups.setdefault(key, []).append(ch)
    streams = []
    for channels in groups.values():
        parts = [scan.messages[ch.id] for ch in channels]
        if len(parts) == 1:
            m = parts[0]
            streams.append(_Stream(channels[0], m.log_time, m.offset, m.length))
            continue
        order = np.argsort(np.concatenate([m.index for m in parts]))
        columns = ([getattr(m, name) for m in parts] for name in ("log_time", "offset", "length"))
        log_time, offset, length = (np.concatenate(c)[order] for c in columns)
        streams.append(_Stream(channels[0], log_time, offset, length))
    return streams


def _choose_rig(
    path: Path, streams: list[_Stream], metadata: dict[str, dict[str, str]], rig: str | None
) -> str:
    rigs = sorted({r for st in streams if (r := _rig_of(st.channel.topic)) is not None})
    if not rigs:
        raise RecordingReadError(f"{path}: holds no pbdlab channels (pbd/<rig>/...)")
    if rig is None:
        rig = metadata.get("session", {}).get("rig")
        if rig not in rigs:
            if len(rigs) > 1:
                raise RecordingReadError(
                    f"{path}: holds several rigs ({', '.join(rigs)}); choose one")
            rig = rigs[0]
    elif rig not in rigs:
        raise RecordingReadError(f"{path}: no channels for rig {rig!r} (found {', '.join(rigs)})")
    return rig


def _rig_of(topic: str) -> str | None:
    parts = topic.split("/", 2)
    return parts[1] if len(parts) == 3 and parts[0] == "pbd" and parts[1] else None


def _decode(
    st: _Stream, rig: str, data: bytes, u8: np.ndarray
) -> tuple[Wrench | Poses | Tactile | Skeleton | Events, int] | None:
    """Decode a stream the view shows; None for one it skips."""
    topic, schema = st.channel.topic, st.channel.schema
    prefix = f"pbd/{rig}/"
    if not topic.startswith(prefix) or schema is None:
        return None
    if st.channel.message_encoding != "protobuf" or schema.encoding != "protobuf":
        return None
    key = topic.removeprefix(prefix)
    if key.startswith(_MOCAP_PREFIX) and len(key) > len(_MOCAP_PREFIX):
        cls: type[Message] | None = FrameTransform
    else:
        cls = _STREAMS.get(key)
    if cls is None or schema.name != cls.DESCRIPTOR.full_name:
        return None
    order = np.argsort(st.log_time, kind="stable")
    receive_ns = st.log_time[order]
    p = Payloads(data, u8, st.offset[order], st.length[order])
    return decode_payloads(cls, topic, receive_ns, p, st.channel.metadata)
