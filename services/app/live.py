"""Watch the bus live in Rerun (``pbdlab live``), and the same view inside the commands that
have a zenoh session of their own (``--rerun`` on record, sensors rig, collect, run bottle).

The view itself is :class:`dashboards.live.LiveView`: a bounded ring behind the zenoh callback,
so watching never slows a publisher or a recorder.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from typing import Any

from dashboards.live import LiveStats, LiveView, RerunTarget
from services.transport import TransportConfig, free_loopback_endpoint, open_session

__all__ = ["LiveRequest", "await_subscriber", "hold", "live", "live_session", "showing",
           "target_warnings", "watching", "with_live_endpoint"]

STATUS_INTERVAL_S = 1.0


@dataclass(frozen=True)
class LiveRequest:
    target: RerunTarget
    keys: str = "pbd/**"
    transport: TransportConfig = TransportConfig()  # empty: connect to the default hub


def target_warnings(target: RerunTarget) -> list[str]:
    """What a user should be told before the view starts."""
    if target.viewer in ("serve", "spawn") and not target.loopback:
        return [f"the Rerun servers listen on {target.bind}, not loopback: anyone who can "
                f"reach this machine can watch (they have no token)"]
    return []


def live(req: LiveRequest, on_status: Callable[[LiveStats], None] | None = None,
         stop: threading.Event | None = None) -> LiveStats:
    """Watch ``req.keys`` until KeyboardInterrupt (SIGTERM in the CLI) or ``stop``; every file
    is closed and valid when it returns. ``on_status`` hears once at the start (the viewer's
    addresses) and then every second."""
    stop = stop or threading.Event()
    with open_session(req.transport) as session, LiveView(req.target) as view:
        view.subscribe(session, req.keys)
        try:
            while True:
                if on_status is not None:
                    on_status(view.stats())
                if stop.wait(STATUS_INTERVAL_S):
                    break
        except KeyboardInterrupt:
            pass
        return view.close()


Handover = Callable[[LiveView], None]


@contextmanager
def showing(target: RerunTarget | None, handover: Handover | None = None
            ) -> Iterator[LiveView | None]:
    """A live view of ``target`` (None: no view), closed when the block ends; or, when the
    block ends well and ``handover`` is given, handed to it open (a command that prints its
    result first, then keeps serving until Ctrl-C, closes it then)."""
    if target is None:
        yield None
        return
    view = LiveView(target).start()
    try:
        yield view
    except BaseException:
        view.close()
        raise
    if handover is None:
        view.close()
    else:
        handover(view)


@contextmanager
def watching(session: Any, target: RerunTarget | None, keys: str = "pbd/**",
             handover: Handover | None = None) -> Iterator[LiveView | None]:
    """:func:`showing`, watching ``keys`` on a command's own zenoh session."""
    with showing(target, handover) as view:
        if view is not None:
            view.subscribe(session, keys)
        yield view


def await_subscriber(session: Any, key: str, timeout_s: float) -> None:
    """Wait for a subscriber of ``key`` elsewhere on the bus (the recorder a rig waits for)
    before a live view in this process subscribes and would count as one; the rig's own
    error when none comes."""
    from services.sensors.player import wait_matching
    from services.sensors.rig import RigError

    pub = session.declare_publisher(key)
    try:
        if not wait_matching([pub], timeout_s):
            raise RigError(f"no subscriber on {key} after {timeout_s:g} s")
    finally:
        pub.undeclare()


def with_live_endpoint(transport: TransportConfig, endpoint: str) -> TransportConfig:
    """``transport`` that also connects to ``endpoint`` (a live view's session in this
    process, for a command whose session is opened deeper down)."""
    connect, listen = transport.resolved()
    if transport.config_file is not None and not transport.connect:
        connect = []  # the file's own endpoints stay; only the view's is added
    return replace(transport, connect=(*connect, endpoint), listen=tuple(listen))


@contextmanager
def live_session(target: RerunTarget | None, keys: str = "pbd/**",
                 handover: Handover | None = None
                 ) -> Iterator[tuple[LiveView | None, str | None]]:
    """:func:`watching` on a session of its own, listening on a free loopback endpoint that
    the command's session then connects to: (view, endpoint), or (None, None)."""
    if target is None:
        yield None, None
        return
    endpoint = free_loopback_endpoint()
    with open_session(TransportConfig(listen=(endpoint,))) as session, \
            watching(session, target, keys, handover) as view:
        yield view, endpoint


def hold(view: LiveView | None, say: Callable[[str], None]) -> None:
    """For ``--rerun serve`` on a command that ends by itself: the served data lives in this
    process, so keep serving it until Ctrl-C (or SIGTERM)."""
    if view is None or view.target.viewer != "serve":
        return
    stats = view.stats()
    say(f"done; the live view stays served at {stats.web_url or stats.url} until Ctrl-C")
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
