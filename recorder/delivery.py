"""A publisher's side of the recorder's status protocol: which recorders listen, and waiting
until each has filed what was published.

Zenoh buffers what a publisher put; a process that announces STOP, or exits, before every
recorder filed its samples could leave data in flight. The rig and the replayer both ask
each recorder's status queryable (``recorder.capture.RECORDER_KEY``) before STOP and wait.
"""

from __future__ import annotations

import time

import zenoh

from recorder.capture import Filed, recorders_filed
from recorder.errors import RecordingError

__all__ = ["DISCOVERY_S", "DeliveryError", "await_filed", "listening_recorders"]

DISCOVERY_S = 3.0


class DeliveryError(RecordingError):
    """A recorder did not file what was published within the time allowed."""


def listening_recorders(session: zenoh.Session, expect_one: bool,
                        discovery_s: float = DISCOVERY_S) -> dict[str, Filed]:
    """What every recorder on the network has filed so far, by recorder id.

    With ``expect_one`` (a subscriber is known to be there) the query is repeated for up to
    ``discovery_s``: a recorder whose status queryable has not reached this session yet
    would otherwise be skipped, and nothing would hold the publisher until it filed STOP.
    """
    deadline = time.monotonic() + (discovery_s if expect_one else 0.0)
    while True:
        found = recorders_filed(session)
        if found or time.monotonic() >= deadline:
            return found
        time.sleep(0.05)


STALL_S = 10.0


def await_filed(session: zenoh.Session, baseline: dict[str, Filed], expected: dict[str, int],
                timeout_s: float, what: str = "samples", stall_s: float = STALL_S) -> None:
    """Wait until each recorder of ``baseline`` still there filed ``expected`` more per key,
    over the keys it records (a recorder of other keys is not waited for).

    Raises :class:`DeliveryError` naming the first recorder and key still short, at
    ``timeout_s``, or sooner when the recorders still short filed nothing for ``stall_s``
    (what they lack was lost on the way and will not come)."""
    deadline = time.monotonic() + timeout_s
    progress, moved = None, time.monotonic()
    while baseline:
        now = recorders_filed(session)
        lagging = [(zid, key, got, n)
                   for zid, base in baseline.items() if zid in now
                   for key, n in expected.items() if now[zid].records(key)
                   for got in (now[zid].received.get(key, 0) - base.received.get(key, 0),)
                   if got < n]
        if not lagging:
            return
        t = time.monotonic()
        if lagging != progress:
            progress, moved = lagging, t
        if t > deadline or t - moved > stall_s:
            zid, key, got, n = lagging[0]
            within = (f"within {timeout_s:g} s" if t > deadline
                      else f"and nothing more for {stall_s:g} s")
            raise DeliveryError(f"recorder {zid} filed {got} of {n} {what} of {key} {within}")
        time.sleep(0.02)
