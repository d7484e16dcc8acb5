"""Where a live view goes: :class:`RerunTarget` (a viewer and/or an ``.rrd`` file), and the
gRPC proxy its recordings stream to, served here on loopback, a native viewer spawned, or a
remote one (:class:`Viewer`)."""

from __future__ import annotations

import ipaddress
import os
import re
import signal
import socket
import subprocess
import time
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

import rerun as rr

from learning.errors import PbdlabError

__all__ = ["DEFAULT_GRPC_PORT", "DEFAULT_WEB_PORT", "LiveError", "RerunTarget", "Viewer",
           "parse_viewer", "rerun_binary"]

DEFAULT_GRPC_PORT = 9876
DEFAULT_WEB_PORT = 9090
VIEWERS = ("spawn", "serve", "connect")

_MEMORY = re.compile(r"^\d+(\.\d+)?\s*(B|[KMGT]i?B)$|^\d+(\.\d+)?%$")


class LiveError(PbdlabError):
    """A live view could not start: a viewer that did not come up, a port in use, a bad
    option."""


@dataclass(frozen=True)
class RerunTarget:
    """Where a live view goes: a viewer (``spawn`` a native one, ``serve`` gRPC and a web
    viewer here, ``connect`` to one at ``url``) and/or an ``.rrd`` file (``save``).

    ``memory_limit`` bounds the served buffer (serve) or the spawned viewer; ``bind`` is the
    address servers listen on (loopback unless asked). ``port``: the gRPC port (serve, spawn);
    ``web_port``: the web viewer's (serve; 0 for none).
    """

    viewer: str | None = "serve"
    port: int | None = None
    url: str | None = None
    save: Path | None = None
    memory_limit: str = "1GiB"
    bind: str = "127.0.0.1"
    web_port: int = DEFAULT_WEB_PORT

    def __post_init__(self) -> None:
        if self.viewer is not None and self.viewer not in VIEWERS:
            raise LiveError(f"viewer must be one of {', '.join(VIEWERS)} or None, got "
                            f"{self.viewer!r}")
        if self.viewer is None and self.save is None:
            raise LiveError("a Rerun target needs a viewer or a file to save to")
        if self.viewer == "connect" and not (self.url or "").startswith(
                ("rerun://", "rerun+http://", "rerun+https://")):
            raise LiveError(f"connect needs a rerun+http://HOST:PORT/proxy URL, got {self.url!r}")
        for name, port in (("port", self.port), ("web_port", self.web_port)):
            if port is not None and not 0 <= port <= 65535:
                raise LiveError(f"{name} must be in [0, 65535], got {port}")
        if not _MEMORY.match(self.memory_limit):
            raise LiveError(f"memory_limit {self.memory_limit!r}: expected e.g. 1GiB, 512MB "
                            f"or 25%")
        if self.save is not None and self.save.suffix != ".rrd":
            raise LiveError(f"save {self.save}: expected a .rrd file")

    @property
    def loopback(self) -> bool:
        """Whether servers listen on loopback only."""
        return _is_loopback(self.bind)

    @property
    def grpc_url(self) -> str | None:
        """The gRPC proxy the recordings stream to (a viewer reads it)."""
        if self.viewer == "connect":
            return self.url
        if self.viewer is None:
            return None
        port = DEFAULT_GRPC_PORT if self.port is None else self.port
        return f"rerun+http://{_client_host(self.bind)}:{port}/proxy"

    @property
    def web_url(self) -> str | None:
        """Where a browser opens the served view (serve with a web viewer)."""
        if self.viewer != "serve" or not self.web_port or self.grpc_url is None:
            return None
        return (f"http://{_client_host(self.bind)}:{self.web_port}/"
                f"?url={quote(self.grpc_url, safe='')}")

    def where(self) -> str:
        """One line: the web viewer, the gRPC proxy, the file."""
        parts = [f"web viewer {self.web_url}"] if self.web_url else []
        parts += [f"gRPC {self.grpc_url}"] if self.grpc_url else []
        parts += [f"file {self.save}"] if self.save else []
        return ", ".join(parts)


def parse_viewer(words: Sequence[str]) -> tuple[str | None, int | None, str | None]:
    """``spawn``, ``serve``, ``serve:PORT``, ``connect URL`` (or ``connect:URL``), ``none``
    (a file only) as (viewer, port, url); ValueError says what was expected."""
    head, _, tail = words[0].partition(":") if words else ("", "", "")
    rest = [tail] if tail else list(words[1:])
    if list(words) == ["none"]:
        return None, None, None
    if head not in VIEWERS or len(rest) > 1 or (head == "connect" and not rest):
        raise ValueError(f"expected spawn, serve[:PORT], connect URL or none, got "
                         f"{' '.join(words)!r}")
    if head == "connect":
        return head, None, rest[0]
    if not rest:
        return head, None, None
    if not rest[0].isdigit() or not 0 < int(rest[0]) <= 65535:
        raise ValueError(f"{head}: expected a port in [1, 65535], got {rest[0]!r}")
    return head, int(rest[0]), None


class Viewer:
    """The gRPC proxy the viewer streams connect to, and what runs it."""

    def __init__(self, target: RerunTarget) -> None:
        self.target = target
        self.url: str | None = None
        self.web_url: str | None = None
        self._owner: rr.RecordingStream | None = None
        self._web: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        t = self.target
        port = DEFAULT_GRPC_PORT if t.port is None else t.port
        if t.viewer == "serve":
            _check_free(t.bind, port, "gRPC")
            # The server belongs to a stream that logs nothing and lives as long as the view;
            # every recording reaches it as a gRPC client.
            self._owner = rr.RecordingStream("pbdlab-live-server", recording_id=str(uuid.uuid4()))
            self._owner.set_sinks(rr.GrpcServerSink(bind_ip=t.bind, port=port,
                                                    server_memory_limit=t.memory_limit))
            self._owner.send_recording_name("live view server (the sessions are beside it)")
            if t.web_port and t.grpc_url:
                # rr.serve_web_viewer has no bind address and listens on every interface;
                # the CLI's web server takes --bind.
                self._web = _start_rerun(["--serve-web", "--bind", t.bind, "--web-viewer-port",
                                          str(t.web_port), t.grpc_url], t.bind, t.web_port,
                                         "web viewer")
        elif t.viewer == "spawn":
            # Our own spawn: rr.spawn gives no bind address, and its viewer listens on all.
            _start_rerun(["--port", str(port), "--bind", t.bind, "--memory-limit",
                          t.memory_limit, "--hide-welcome-screen"], t.bind, port,
                         "native viewer (is there a display? --rerun serve needs none)")
        self.url, self.web_url = t.grpc_url, t.web_url

    def sinks(self) -> list[Any]:
        return [] if self.url is None else [rr.GrpcSink(self.url)]

    def close(self) -> None:
        """Stop the server and the web viewer; a spawned native viewer stays open."""
        if self._owner is not None:
            self._owner.disconnect()
        if self._web is not None:
            end_group(self._web)


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def _client_host(bind: str) -> str:
    return "127.0.0.1" if bind in ("0.0.0.0", "::", "") else bind  # noqa: S104


def _check_free(host: str, port: int, what: str) -> None:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise LiveError(f"cannot serve {what} on {host}:{port}: {exc.strerror}") from None


def rerun_binary() -> str:
    import rerun_cli

    return str(Path(rerun_cli.__file__).with_name("rerun"))


def _start_rerun(args: list[str], host: str, port: int, what: str) -> subprocess.Popen[bytes]:
    """The Rerun binary with ``args`` in its own process group, once ``port`` answers."""
    _check_free(host, port, what)
    # The binary itself, not the wrapper on PATH, in this process's group: whatever ends
    # the group (a terminal's Ctrl-C, a supervisor's killpg) ends the viewer too.
    proc = subprocess.Popen([rerun_binary(), *args], stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            last = (proc.stderr.read().decode(errors="replace").strip().splitlines()
                    if proc.stderr else [])
            raise LiveError(f"the {what} exited {proc.returncode}: "
                            f"{last[-1] if last else 'no message'}")
        try:
            socket.create_connection((_client_host(host), port), timeout=0.2).close()
            return proc
        except OSError:
            time.sleep(0.1)
    end_group(proc)
    raise LiveError(f"the {what} did not listen on {host}:{port} within 30 s")


def end_group(proc: subprocess.Popen[bytes], grace_s: float = 3.0) -> None:
    """End ``proc``, with its process group when it leads one (``start_new_session``):
    SIGTERM, then SIGKILL after ``grace_s``. A wrapper such as the ``rerun`` on PATH runs its
    binary as a child, and ending only the wrapper would leave the binary running."""
    if proc.poll() is not None:
        return
    try:
        leads = os.getpgid(proc.pid) == proc.pid
    except ProcessLookupError:
        return
    send = (lambda sig: os.killpg(proc.pid, sig)) if leads else proc.send_signal
    send(signal.SIGTERM)
    try:
        proc.wait(grace_s)
    except subprocess.TimeoutExpired:
        send(signal.SIGKILL)
        proc.wait()
