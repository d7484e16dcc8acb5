"""Zenoh sessions driven over stdin/stdout, one JSON object a line: a test runs this inside a
network namespace (``ip netns exec NS python -m tests.zenoh_node``) and tells it what to do.

Commands (each answered by one line with the same ``id``, ``ok`` true or false)::

    {"id": 1, "op": "open", "name": "ft", "config": "ft.json5",
     "set": {"connect/endpoints": ["tls/10.0.0.1:7447"]}}   -> {"id": 1, "ok": true, "zid": ..}
    {"id": 2, "op": "sub", "name": "rec", "key": "pbd/**"}
    {"id": 3, "op": "put", "name": "ft", "key": "pbd/r/ft/force", "payload": "x"}
    {"id": 4, "op": "queryable", "name": "ft", "key": "pbd/r/@info/ft", "payload": "{}"}
    {"id": 5, "op": "get", "name": "rec", "selector": "pbd/r/@info/ft", "timeout_s": 2}
                                                        -> {.., "replies": [[key, payload]]}
    {"id": 6, "op": "matching", "name": "ft", "key": "pbd/r/ft/force", "timeout_s": 5}
                                    -> {.., "matching": true}  (a subscriber is known)
    {"id": 7, "op": "routers", "name": "ft"}              -> {.., "routers": [zid, ..]}
    {"id": 8, "op": "quit"}

and every sample a subscriber receives is a line ``{"sample": [name, key, payload]}``.
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import zenoh

_out = threading.Lock()


def _say(obj: dict[str, Any]) -> None:
    with _out:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()


def _on_sample(name: str) -> Callable[[zenoh.Sample], None]:
    def on_sample(sample: zenoh.Sample) -> None:
        _say({"sample": [name, str(sample.key_expr), sample.payload.to_string()]})
    return on_sample


def _answer(payload: str) -> Callable[[zenoh.Query], None]:
    def answer(query: zenoh.Query) -> None:
        query.reply(query.key_expr, payload)
    return answer


def main() -> int:
    sessions: dict[str, zenoh.Session] = {}
    keep: list[Any] = []  # subscribers and queryables live as long as their session
    for line in sys.stdin:
        cmd = json.loads(line)
        op, name = cmd["op"], cmd.get("name", "")
        answer: dict[str, Any] = {"id": cmd.get("id"), "ok": True}
        try:
            if op == "open":
                conf = zenoh.Config.from_file(cmd["config"])
                for key, value in cmd.get("set", {}).items():
                    conf.insert_json5(key, json.dumps(value))
                sessions[name] = s = zenoh.open(conf)
                answer["zid"] = str(s.info.zid())
            elif op == "sub":
                keep.append(sessions[name].declare_subscriber(cmd["key"], _on_sample(name)))
            elif op == "put":
                sessions[name].put(cmd["key"], cmd["payload"])
            elif op == "queryable":
                keep.append(sessions[name].declare_queryable(cmd["key"],
                                                             _answer(cmd["payload"])))
            elif op == "get":
                answer["replies"] = [
                    [str(r.ok.key_expr), r.ok.payload.to_string()]
                    for r in sessions[name].get(cmd["selector"], timeout=cmd["timeout_s"])
                    if r.ok is not None]
            elif op == "matching":
                with sessions[name].declare_publisher(cmd["key"]) as pub:
                    deadline = time.monotonic() + cmd["timeout_s"]
                    # zenoh's stubs type matching_status as bool; it is a MatchingStatus
                    status: Any = pub.matching_status
                    while not status.matching and time.monotonic() < deadline:
                        time.sleep(0.005)
                        status = pub.matching_status
                    answer["matching"] = status.matching
            elif op == "routers":
                answer["routers"] = [str(z) for z in sessions[name].info.routers_zid()]
            elif op == "quit":
                _say(answer)
                break
            else:
                raise ValueError(f"unknown op {op!r}")
        except (zenoh.ZError, KeyError, ValueError) as exc:
            answer = {"id": cmd.get("id"), "ok": False, "error": str(exc).split(" at /")[0]}
        _say(answer)
    for s in sessions.values():
        s.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
