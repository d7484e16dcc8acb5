"""Shared fixtures: real zenoh sessions on loopback, free ports, subprocess hygiene."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from services.transport import TransportConfig, free_loopback_endpoint, open_session

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


@pytest.fixture
def hub(endpoint: str) -> Iterator[object]:
    """A zenoh peer listening on a free loopback port."""
    with open_session(TransportConfig(listen=(endpoint,))) as s:
        yield s


@pytest.fixture
def peer(hub: object, endpoint: str) -> Iterator[object]:
    """A second zenoh peer connected to ``hub``."""
    with open_session(TransportConfig(connect=(endpoint,))) as s:
        yield s


def pbdlab_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


class Procs:
    """Processes a test starts; every one is ended, with its group, at teardown."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, cmd: list[str], **kw: object) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(cmd, start_new_session=True, cwd=REPO, **kw)  # type: ignore[call-overload]
        self.procs.append(p)
        return p

    def end_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture
def procs() -> Iterator[Procs]:
    ps = Procs()
    yield ps
    ps.end_all()
