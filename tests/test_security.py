"""Security of the bus, across network namespaces: zenoh over TLS with mutual authentication
and the router's access-control list, with the shipped configs (``configs/zenoh/``).

The router (``python -m services.zenoh_router``) runs in one namespace, the clients in the
other, joined by a veth pair: every message crosses a real link, as between two hosts. Each
refusal is shown against an allowed message that went after it on the same path: the
allowed one is waited for, then the refused one must not have come (zenoh keeps the order
of one link's messages of one priority, so had it passed it would have come first).
"""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from bench.netns import NetnsPair, netns_pair, unusable_reason
from services.zenoh_certs import CertRequest, make_certs
from tests.conftest import REPO

CONFIGS = REPO / "configs" / "zenoh"
PORT = 7447  # every namespace pair is a network of its own: its ports are all free
RIG = "bench1"
WAIT_S = 10.0


class Node:
    """A ``tests/zenoh_node.py`` process inside a namespace: zenoh sessions by name."""

    def __init__(self, proc: subprocess.Popen[bytes]) -> None:
        self.proc = proc
        self.answers: queue.Queue[dict[str, Any]] = queue.Queue()
        self.samples: queue.Queue[tuple[str, str, str]] = queue.Queue()
        self.seen: list[tuple[str, str, str]] = []
        self._ids = iter(range(1, 1 << 30))
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            msg = json.loads(line)
            if "sample" in msg:
                self.samples.put(tuple(msg["sample"]))  # type: ignore[arg-type]
            else:
                self.answers.put(msg)

    def call(self, op: str, **kw: Any) -> dict[str, Any]:
        assert self.proc.stdin is not None
        cid = next(self._ids)
        self.proc.stdin.write((json.dumps({"id": cid, "op": op, **kw}) + "\n").encode())
        self.proc.stdin.flush()
        try:
            answer = self.answers.get(timeout=WAIT_S + 5)
        except queue.Empty:
            raise AssertionError(f"zenoh_node: no answer to {op} {kw}") from None
        assert answer["id"] == cid
        return answer

    def open(self, name: str, role: str, endpoint: str, **extra: Any) -> dict[str, Any]:
        """A session from the shipped client config of ``role``, connecting to ``endpoint``
        (``extra``: more config keys to set, by path)."""
        config = CONFIGS / ("recorder.json5" if role == "recorder" else "ft.json5")
        return self.call("open", name=name, config=str(config),
                         set={"connect/endpoints": [endpoint], **extra})

    def wait_sample(self, name: str, key: str, payload: str) -> None:
        deadline = time.monotonic() + WAIT_S
        while (name, key, payload) not in self.seen:
            try:
                self.seen.append(self.samples.get(timeout=max(0.0, deadline - time.monotonic())))
            except queue.Empty:
                raise AssertionError(f"{name} never received {key}={payload}; "
                                     f"it received {self.seen}") from None

    def received(self, name: str) -> list[tuple[str, str]]:
        """What session ``name`` received so far, as (key, payload)."""
        while not self.samples.empty():
            self.seen.append(self.samples.get())
        return [(k, p) for n, k, p in self.seen if n == name]


@dataclass
class Bus:
    """A router in namespace ``net.a`` behind TLS + mTLS + the ACL, and a :class:`Node` in
    ``net.b``; the processes run in ``cwd``, which holds the certificates where the configs
    name them (``configs/zenoh/certs/``)."""

    net: NetnsPair
    node: Node
    endpoint: str
    cwd: Path


@pytest.fixture
def bus(tmp_path: Path) -> Iterator[Bus]:
    pytest.importorskip("cryptography", reason="cryptography makes the test certificates "
                                               "(services/zenoh_certs.py)")
    reason = unusable_reason()
    if reason is not None:
        pytest.skip(f"network namespaces unusable: {reason}")
    with netns_pair() as net:
        # The configs name their files relative to the working directory, as
        # configs/zenoh/certs/*: the processes run in tmp_path, where they are.
        certs = tmp_path / "configs" / "zenoh" / "certs"
        make_certs(CertRequest(certs, router_hosts=(net.addr_a,), valid_days=1))
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        endpoint = f"tls/{net.addr_a}:{PORT}"
        router = net.popen(net.a, [sys.executable, "-m", "services.zenoh_router", "--config",
                                   str(CONFIGS / "router.json5"), "--listen", endpoint],
                           cwd=tmp_path, env=env, stderr=subprocess.PIPE)
        assert router.stderr is not None
        said = []
        for line in router.stderr:  # it says so once it listens; EOF if it exits
            said.append(line.decode())
            if line.startswith(b"zenoh router "):
                break
        assert said and said[-1].startswith("zenoh router "), "".join(said)
        node = Node(net.popen(net.b, [sys.executable, str(REPO / "tests" / "zenoh_node.py")],
                              cwd=tmp_path, env=env, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE))
        yield Bus(net, node, endpoint, tmp_path)


def _key(device: str, stream: str) -> str:
    return f"pbd/{RIG}/{device}/{stream}"


def test_only_a_client_with_a_certificate_of_our_ca_connects(bus: Bus,
                                                             tmp_path: Path) -> None:
    node, tls = bus.node, "transport/link/tls"
    opened = node.open("recorder", "recorder", bus.endpoint)
    assert opened["ok"], opened
    assert node.call("sub", name="recorder", key="pbd/**")["ok"]
    assert node.open("ft", "ft", bus.endpoint)["ok"]

    # TLS without a client certificate: the router's mTLS refuses the link
    no_cert = node.open("anon", "ft", bus.endpoint, **{f"{tls}/enable_mtls": False})
    # a certificate with the right common name, signed by another CA
    rogue = tmp_path / "rogue"
    make_certs(CertRequest(rogue, router_hosts=(bus.net.addr_a,), roles=("ft",),
                           valid_days=1))
    forged = node.open("forged", "ft", bus.endpoint,
                       **{f"{tls}/connect_private_key": str(rogue / "ft.key"),
                          f"{tls}/connect_certificate": str(rogue / "ft.pem")})
    # plain TCP to the TLS port
    plain = node.open("plain", "ft", f"tcp/{bus.net.addr_a}:{PORT}",
                      **{"transport/link/protocols": ["tcp"]})
    for refused in (no_cert, forged, plain):
        assert not refused["ok"] and "Unable to connect" in refused["error"], refused

    # ... while the certified device's sample reaches the certified recorder
    assert node.call("matching", name="ft", key=_key("ft", "wrench"), timeout_s=WAIT_S)[
        "matching"]
    assert node.call("put", name="ft", key=_key("ft", "wrench"), payload="1")["ok"]
    node.wait_sample("recorder", _key("ft", "wrench"), "1")


def test_the_ft_device_may_put_on_its_own_keys_only(bus: Bus) -> None:
    node = bus.node
    assert node.open("recorder", "recorder", bus.endpoint)["ok"]
    assert node.call("sub", name="recorder", key="pbd/**")["ok"]
    assert node.open("ft", "ft", bus.endpoint)["ok"]
    # the router has the recorder's subscriber (it told ft): what ft puts now is routed
    assert node.call("matching", name="ft", key=_key("ft", "wrench"), timeout_s=WAIT_S)[
        "matching"]
    refused = [_key("mocap", "pose"), f"pbd/{RIG}/session", f"pbd/{RIG}/session/mocap",
               "pbd/other/thing"]
    for key in refused:
        assert node.call("put", name="ft", key=key, payload="forged")["ok"]  # no error...
    node.call("put", name="ft", key=_key("ft", "wrench"), payload="real")
    node.call("put", name="ft", key=f"pbd/{RIG}/session/ft", payload="done")
    node.wait_sample("recorder", f"pbd/{RIG}/session/ft", "done")
    # ... but the refused puts went nowhere; they went before the allowed ones, on one link
    assert node.received("recorder") == [(_key("ft", "wrench"), "real"),
                                         (f"pbd/{RIG}/session/ft", "done")]


def test_the_recorder_may_subscribe_and_ask_but_not_put(bus: Bus) -> None:
    node = bus.node
    for name in ("recorder", "watcher"):  # two recorders: the second watches the first
        assert node.open(name, "recorder", bus.endpoint)["ok"]
    assert node.call("sub", name="watcher", key="pbd/**")["ok"]
    assert node.open("ft", "ft", bus.endpoint)["ok"]
    info = f"pbd/{RIG}/@info/ft"
    assert node.call("queryable", name="ft", key=info, payload='{"device": "ft"}')["ok"]
    assert node.call("matching", name="ft", key=_key("ft", "wrench"), timeout_s=WAIT_S)[
        "matching"]

    node.call("put", name="recorder", key=_key("ft", "wrench"), payload="forged")
    node.call("put", name="recorder", key=f"pbd/{RIG}/session", payload="forged")
    # The recorder's query goes after its puts on its link: once its answer is back, the
    # router has dealt with the puts (and queued them to the watcher, had they passed).
    replies = node.call("get", name="recorder", selector=info, timeout_s=WAIT_S)["replies"]
    assert replies == [[info, '{"device": "ft"}']]
    node.call("put", name="ft", key=_key("ft", "wrench"), payload="real")
    node.wait_sample("watcher", _key("ft", "wrench"), "real")
    assert node.received("watcher") == [(_key("ft", "wrench"), "real")]


def test_the_client_configs_leave_no_way_around_the_router() -> None:
    """Zenoh's ACL binds only what passes the router: peers that scout, gossip or listen
    connect to each other directly. Every shipped client config is a client, scouts not,
    listens nowhere, speaks TLS only and shows its certificate."""
    import zenoh

    def get(conf: zenoh.Config, key: str) -> Any:
        return json.loads(conf.get_json(key))

    router = zenoh.Config.from_file(str(CONFIGS / "router.json5"))
    assert get(router, "mode") == "router" and get(router, "access_control/enabled")
    assert get(router, "access_control/default_permission") == "deny"
    assert get(router, "transport/link/tls/enable_mtls")
    for name in ("ft.json5", "recorder.json5", "rig.json5"):
        conf = zenoh.Config.from_file(str(CONFIGS / name))
        assert get(conf, "mode") == "client", name
        assert get(conf, "listen/endpoints") == [], name
        assert not get(conf, "scouting/multicast/enabled"), name
        assert not get(conf, "scouting/gossip/enabled"), name
        assert get(conf, "transport/link/protocols") == ["tls"], name
        tls = get(conf, "transport/link/tls")
        assert tls["enable_mtls"] and tls["verify_name_on_connect"], name
        role = name.removesuffix(".json5")
        assert tls["connect_certificate"] == f"configs/zenoh/certs/{role}.pem", name
        subjects = get(router, "access_control/subjects")
        assert {"id": role, "cert_common_names": [role]} in [
            {k: v for k, v in s.items() if v is not None} for s in subjects], name


def test_a_recording_through_tls_and_the_acl_files_every_sample(bus: Bus) -> None:
    """The shipped ACL is not only tight but enough: the rig, an ft device process and the
    recorder, each with its own certificate and config, record a demonstration in full."""
    net, tmp = bus.net, bus.cwd
    env = {**os.environ, "PYTHONPATH": str(REPO)}

    def pbdlab(role: str, *args: str) -> subprocess.Popen[bytes]:
        return net.popen(net.b, [sys.executable, "-m", "services.cli", *args,
                                 "--zenoh-config", str(CONFIGS / f"{role}.json5"),
                                 "--connect", bus.endpoint],
                         cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)

    out = tmp / "b1c3_t1.raw.mcap"
    recorder = pbdlab("recorder", "record", "--out", str(out), "--until-stop", "--quiet")
    ft = pbdlab("ft", "sensors", "ft", "--rig", RIG, "--sessions", "1")
    for proc, ready in ((recorder, b"recording pbd/**"), (ft, b"ft ready on")):
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert ready in line, line + proc.stderr.read()
    rig = pbdlab("rig", "sensors", "rig", "--setup", "b1c3", "--rig", RIG, "--speed", "0",
                 "--devices", "mocap,tactile,kinect", "--external", "ft",
                 "--wait-subscribers", str(WAIT_S))
    results = {}
    for name, proc in (("rig", rig), ("ft", ft), ("recorder", recorder)):
        stdout, stderr = proc.communicate(timeout=60)
        assert proc.returncode == 0, f"{name}: {stderr.decode()[-2000:]}"
        results[name] = (stdout.decode(), stderr.decode())
    published = json.loads(results["rig"][0])["published"]
    assert published[_key("ft", "wrench")] > 0 and published[_key("mocap", "hand")] > 0
    assert "every sample the publishers announced is in the file" in results["recorder"][1]
