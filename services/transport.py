"""Zenoh sessions as pbdlab opens them: peers on loopback, multicast scouting off.

Every process takes ``--connect``/``--listen`` endpoints or a zenoh JSON5 config file. With
neither, a process listens on an ephemeral loopback port and connects to the hub endpoint
``tcp/127.0.0.1:7447``; peers find each other through the hub by gossip. The recorder is the
hub by default: with neither flag it listens on that endpoint.

Across a network, use the configs in ``configs/zenoh/`` instead: every process a TLS client
of one router (``python -m services.zenoh_router``) with its own certificate
(``python -m services.zenoh_certs``), and the router's access-control list.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from learning.errors import PbdlabError

DEFAULT_HUB = "tcp/127.0.0.1:7447"
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"


@dataclass(frozen=True)
class TransportConfig:
    """Where a zenoh session listens and what it connects to."""

    connect: Sequence[str] = field(default_factory=tuple)
    listen: Sequence[str] = field(default_factory=tuple)
    config_file: Path | None = None
    mode: str = "peer"

    def resolved(self) -> tuple[list[str], list[str]]:
        """(connect, listen) with the defaults filled in."""
        connect, listen = list(self.connect), list(self.listen)
        if not connect and not listen:
            connect = [DEFAULT_HUB]
        if not listen:
            listen = [EPHEMERAL_LOOPBACK]
        return connect, listen


ZENOH_WAIT_BEFORE_CLOSE_US = 5_000_000  # zenoh's default
# Just under the lease (10 s), not past it: a link the lease closed while a put was blocked
# on it never came back (measured across two network namespaces: a 15 s cut with 15 s here
# left the hosts apart for good, with 9 s they are back ~1 s after the link), and a cut up to
# ~5 s, which TCP's retransmission picks up within ~6 s, only delays the samples.
BLOCK_BEFORE_CLOSE_US = 9_000_000


def zenoh_config(cfg: TransportConfig) -> zenoh.Config:
    """A zenoh.Config for ``cfg``; a config file, when given, is the starting point."""
    if cfg.config_file is not None:
        conf = zenoh.Config.from_file(str(cfg.config_file))
    else:
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(cfg.mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
    block = "transport/link/tx/queue/congestion_control/block/wait_before_close"
    if json.loads(conf.get_json(block)) == ZENOH_WAIT_BEFORE_CLOSE_US:
        # A publisher BLOCKed this long closes its link, and what it puts until the link is
        # back is lost: zenoh's 5 s made a 5 s network outage lose samples (tests/
        # test_faults.py). A short outage now only delays them.
        conf.insert_json5(block, str(BLOCK_BEFORE_CLOSE_US))
    connect, listen = cfg.resolved()
    if cfg.config_file is None or cfg.connect:
        conf.insert_json5("connect/endpoints", json.dumps(connect))
    if cfg.config_file is None or cfg.listen:
        conf.insert_json5("listen/endpoints", json.dumps(listen))
    return conf


class TransportError(PbdlabError):
    """A zenoh session could not be opened: a port in use, a bad endpoint, a bad config."""


def open_session(cfg: TransportConfig) -> zenoh.Session:
    """Open a zenoh session for ``cfg`` (a context manager: ``with open_session(c) as s``)."""
    try:
        return zenoh.open(zenoh_config(cfg))
    except zenoh.ZError as exc:
        first = str(exc).split(" at /")[0]
        raise TransportError(f"cannot open a zenoh session ({_where(cfg)}): {first}") from None


def _where(cfg: TransportConfig) -> str:
    """The endpoints a session was asked for: a config file's own, unless overridden."""
    if cfg.config_file is None:
        connect, listen = cfg.resolved()
        return f"listen {', '.join(listen)}; connect {', '.join(connect) or 'none'}"
    parts = [f"config {cfg.config_file}"]
    parts += [f"listen {', '.join(cfg.listen)}"] if cfg.listen else []
    parts += [f"connect {', '.join(cfg.connect)}"] if cfg.connect else []
    return "; ".join(parts)


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port at ``host`` (loopback by default) that was free a moment ago."""
    with socket.socket() as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def free_loopback_endpoint() -> str:
    """A ``tcp/127.0.0.1:PORT`` endpoint on a port that was free a moment ago."""
    return f"tcp/127.0.0.1:{free_port()}"
