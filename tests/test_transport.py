"""Zenoh sessions from flags or from a JSON5 config file, on loopback."""

from __future__ import annotations

import time

import zenoh

from services.transport import TransportConfig, open_session


def _delivers(a: zenoh.Session, b: zenoh.Session) -> bool:
    got: list[bytes] = []
    sub = b.declare_subscriber("pbd/t/x", lambda s: got.append(s.payload.to_bytes()))
    pub = a.declare_publisher("pbd/t/x")
    deadline = time.monotonic() + 10
    while not pub.matching_status.matching and time.monotonic() < deadline:
        time.sleep(0.01)
    pub.put(b"hello")
    while not got and time.monotonic() < deadline:
        time.sleep(0.01)
    sub.undeclare()
    return got == [b"hello"]


def test_config_file_endpoints_connect_two_sessions(tmp_path, endpoint):
    conf = tmp_path / "zenoh.json5"
    conf.write_text('{ mode: "peer", scouting: { multicast: { enabled: false } },\n'
                    f'  listen: {{ endpoints: ["{endpoint}"] }} }}\n')
    with open_session(TransportConfig(config_file=conf)) as a, \
            open_session(TransportConfig(connect=(endpoint,))) as b:
        assert _delivers(b, a)


def test_defaults_fill_in_hub_and_ephemeral_listen():
    assert TransportConfig().resolved() == (["tcp/127.0.0.1:7447"], ["tcp/127.0.0.1:0"])
    assert TransportConfig(listen=("tcp/127.0.0.1:9",)).resolved() == ([], ["tcp/127.0.0.1:9"])


def test_peers_connected_to_one_hub_reach_each_other(hub, endpoint):
    with open_session(TransportConfig(connect=(endpoint,))) as a, \
            open_session(TransportConfig(connect=(endpoint,))) as b:
        assert _delivers(a, b)
