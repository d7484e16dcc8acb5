"""Publishing prepared streams onto zenoh with their world timing.

Reliable, congestion control BLOCK: a slow subscriber slows the publisher instead of losing
samples. ``speed`` is world seconds per wall second; 0 publishes as fast as the link takes.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Sequence

import numpy as np
import zenoh

import schemas
from services.sensors.messages import PreparedStream

SLEEP_AHEAD_NS = 500_000  # sleep only when more than 0.5 ms ahead of the schedule


def declare_publisher(session: zenoh.Session, key: str, cls: type | str) -> zenoh.Publisher:
    """A sensor publisher: reliable, BLOCK, with the schema declared in the encoding (the
    message class's, or an encoding as recorded, ``str``, for a replay)."""
    return session.declare_publisher(
        key,
        encoding=cls if isinstance(cls, str) else schemas.encoding_for(cls),
        congestion_control=zenoh.CongestionControl.BLOCK,
        reliability=zenoh.Reliability.RELIABLE,
    )


def reply_json(payload: Callable[[], object] | object) -> Callable[[zenoh.Query], None]:
    """A queryable callback answering JSON: ``payload()`` at each query when it is callable
    (a session's state), else ``payload`` serialised once."""
    text = None if callable(payload) else json.dumps(payload)

    def on_query(q: zenoh.Query) -> None:
        body = json.dumps(payload()) if text is None and callable(payload) else text
        q.reply(q.key_expr, body, encoding=zenoh.Encoding.APPLICATION_JSON)

    return on_query


def wait_matching(pubs: Sequence[zenoh.Publisher], timeout_s: float) -> bool:
    """True once every publisher has a matching subscriber, False at the timeout."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        # zenoh's stubs type matching_status as bool; it is a MatchingStatus object
        if all(p.matching_status.matching for p in pubs):  # type: ignore[attr-defined]
            return True
        time.sleep(0.01)
    return False


def play(
    pubs: Sequence[zenoh.Publisher],
    streams: Sequence[PreparedStream],
    anchor_unix_ns: int,
    speed: float,
    *,
    stop: threading.Event | None = None,
) -> list[int]:
    """Put every sample of ``streams`` (one publisher each), merged in world-time order.

    Returns the number of samples published per stream; a set ``stop`` ends early.
    """
    if not streams:
        return []
    t = np.concatenate([s.t_s for s in streams])
    which = np.concatenate([np.full(len(s), i) for i, s in enumerate(streams)])
    index = np.concatenate([np.arange(len(s)) for s in streams])
    order = np.argsort(t, kind="stable")
    targets = (anchor_unix_ns + t[order] * (1e9 / speed)).astype(np.int64) if speed > 0 else None
    pack, now = schemas.pack_attachment, time.time_ns
    sent = 0
    per_stream = [0] * len(streams)
    for k, (w, i) in enumerate(zip(which[order].tolist(), index[order].tolist(), strict=True)):
        if targets is not None:
            ahead = int(targets[k]) - now()
            if ahead > SLEEP_AHEAD_NS:
                time.sleep(ahead / 1e9)
        s = streams[w]
        pubs[w].put(s.payloads[i], attachment=pack(int(s.seq[i]), int(s.stamp_ns[i])))
        per_stream[w] += 1
        sent += 1
        if (sent & 0x3FF) == 0 and stop is not None and stop.is_set():
            break
    return per_stream
