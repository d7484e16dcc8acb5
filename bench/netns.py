"""Network namespaces for tests and benches: two hosts joined by a veth pair, processes run
inside one with ``ip netns exec``, the link cut and restored. Needs root and iproute2.

Each pair is its own network, invisible from the host and from every other pair, so the
same addresses serve every test, even in parallel; names carry this process's id and a
counter, so they never collide, and :func:`netns_pair` deletes them (and ends what ran
inside) however the test ends.
"""

from __future__ import annotations

import itertools
import os
import shutil
import signal
import subprocess
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

PREFIX = "pbdt"
_counter = itertools.count()


def unusable_reason() -> str | None:
    """Why namespaces cannot be made here, or None when they can."""
    if shutil.which("ip") is None:
        return "iproute2's ip is not installed"
    if os.geteuid() != 0:
        return f"ip netns needs root (this runs as uid {os.geteuid()})"
    res = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    if res.returncode != 0:
        return f"ip netns list failed: {res.stderr.strip()}"
    return None


def _ip(*args: str) -> None:
    res = subprocess.run(["ip", *args], capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {res.stderr.strip()}")


def _sweep_stale() -> None:
    """Delete namespaces a crashed earlier run left: ours by name, their creator dead."""
    res = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True)
    for line in res.stdout.splitlines():
        name = line.split()[0] if line.split() else ""
        if not name.startswith(PREFIX):
            continue
        pid = name[len(PREFIX):].split("-")[0]
        if pid.isdigit() and int(pid) != os.getpid() and not Path(f"/proc/{pid}").exists():
            subprocess.run(["ip", "netns", "del", name], capture_output=True)


@dataclass
class NetnsPair:
    """Namespaces ``a`` and ``b`` joined by veths ``veth_a`` (in a, ``addr_a``) and ``veth_b``
    (in b, ``addr_b``), on a /30 of their own."""

    a: str
    b: str
    veth_a: str
    veth_b: str
    addr_a: str = "10.231.0.1"
    addr_b: str = "10.231.0.2"
    procs: list[subprocess.Popen[bytes]] = field(default_factory=list)

    def popen(self, ns: str, cmd: Sequence[str], **kw: object) -> subprocess.Popen[bytes]:
        """``cmd`` inside namespace ``ns`` (its own process group); ended at teardown."""
        p = subprocess.Popen(["ip", "netns", "exec", ns, *cmd], start_new_session=True,
                             **kw)  # type: ignore[call-overload]
        self.procs.append(p)
        return p

    def run(self, ns: str, cmd: Sequence[str], timeout: float = 30.0
            ) -> subprocess.CompletedProcess[str]:
        return subprocess.run(["ip", "netns", "exec", ns, *cmd], capture_output=True,
                              text=True, timeout=timeout, start_new_session=True)

    def cut(self) -> None:
        """Take the link down on both ends: nothing passes until :meth:`restore`."""
        _ip("-n", self.a, "link", "set", self.veth_a, "down")
        _ip("-n", self.b, "link", "set", self.veth_b, "down")

    def restore(self) -> None:
        _ip("-n", self.a, "link", "set", self.veth_a, "up")
        _ip("-n", self.b, "link", "set", self.veth_b, "up")

    def end_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait()


@contextmanager
def netns_pair() -> Iterator[NetnsPair]:
    """Two fresh namespaces joined by a veth pair, both ends up with their addresses and
    loopback up; every process started through it ended and both deleted on exit."""
    _sweep_stale()
    n = next(_counter)
    tag = f"{os.getpid()}-{n}"
    # Interface names are per namespace: the veths' can be the same in every pair.
    pair = NetnsPair(a=f"{PREFIX}{tag}-a", b=f"{PREFIX}{tag}-b", veth_a="veth-a",
                     veth_b="veth-b")
    made: list[str] = []
    try:
        for ns in (pair.a, pair.b):
            _ip("netns", "add", ns)
            made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        # Made inside a, its peer inside b: no interface ever appears in the host's namespace.
        _ip("-n", pair.a, "link", "add", pair.veth_a, "type", "veth", "peer", "name",
            pair.veth_b, "netns", pair.b)
        _ip("-n", pair.a, "addr", "add", f"{pair.addr_a}/30", "dev", pair.veth_a)
        _ip("-n", pair.b, "addr", "add", f"{pair.addr_b}/30", "dev", pair.veth_b)
        pair.restore()
        yield pair
    finally:
        pair.end_all()
        for ns in made:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
