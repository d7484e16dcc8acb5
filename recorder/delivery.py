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

__all__ = ["ABSENT_S", "DISCOVERY_S", "DeliveryError", "await_filed", "listening_recorders"]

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
# A recorder cut off comes back once the link does (~1-4 s after the network, past zenoh's
# 10 s lease at worst); one absent longer than this is gone.
ABSENT_S = 20.0


def await_filed(session: zenoh.Session, baseline: dict[str, Filed], expected: dict[str, int],
                timeout_s: float, what: str = "samples", stall_s: float = STALL_S,
                absent_s: float | None = ABSENT_S) -> None:
    """Wait until each recorder of ``baseline`` filed ``expected`` more per key, over the
    keys it records (a recorder of other keys is not waited for).

    A recorder that no longer answers may be cut off and come back: it is waited for up to
    ``absent_s``, then it is gone and its file lacks what was published since. With
    ``absent_s`` None it is not waited for (after a STOP: a ``record --until-stop`` leaves
    as soon as it filed it).

    Raises :class:`DeliveryError` naming the first recorder and key still short, at
    ``timeout_s``; sooner when the recorders still short answer but filed nothing for
    ``stall_s`` (what they lack was lost on the way and will not come), or one was absent
    for ``absent_s``."""
    t0 = time.monotonic()
    deadline = t0 + timeout_s
    progress, moved = None, t0
    absent_since: dict[str, float] = {}
    while baseline:
        now = recorders_filed(session)
        t = time.monotonic()
        for zid in baseline:
            if zid in now:
                absent_since.pop(zid, None)
            else:
                absent_since.setdefault(zid, t)
        lagging = [(zid, key, got, n)
                   for zid, base in baseline.items() if zid in now
                   for key, n in expected.items() if now[zid].records(key)
                   for got in (now[zid].received.get(key, 0) - base.received.get(key, 0),)
                   if got < n]
        waiting = absent_since if absent_s is not None else {}
        if not lagging and not waiting:
            return
        gone = [zid for zid, since in waiting.items() if absent_s and t - since > absent_s]
        if gone:
            raise DeliveryError(f"recorder {gone[0]} stopped answering {absent_s:g} s ago; its "
                                f"file lacks what was published since")
        if lagging != progress:
            progress, moved = lagging, t
        if lagging and (t > deadline or (not waiting and t - moved > stall_s)):
            zid, key, got, n = lagging[0]
            within = (f"within {timeout_s:g} s" if t > deadline
                      else f"and nothing more for {stall_s:g} s")
            raise DeliveryError(f"recorder {zid} filed {got} of {n} {what} of {key} {within}")
        if t > deadline:
            zid = next(iter(waiting))
            raise DeliveryError(f"recorder {zid} stopped answering; its file lacks what was "
                                f"published since")
        time.sleep(0.02)
