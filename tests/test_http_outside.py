"""``pbdlab serve`` from the outside: a real process, hit over TCP with httpx, as a client
on the network sees it. The token, the body limit and the name checks, and an address off
loopback (in a network namespace, reached from a second one: a host on the network).

The in-process checks of the same rules (``tests/test_api.py``, through the ASGI app) do
not pass uvicorn, its HTTP parser or a socket; these do.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass

import httpx
import pytest

from bench.netns import NetnsPair, netns_pair, unusable_reason
from services.api.server import serve_command, wait_until_up
from tests.conftest import REPO, Procs, free_port

MODELS = REPO / "tests" / "data" / "regress" / "models"  # bottle, boxes, grasp (read only)
TOKEN = "s3cret-t0ken"
LIMIT = 10_000  # bytes: --max-body-mb below
POSE = {"x": 0.0, "y": -0.12, "z": 0.05, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}
OFF_LOOPBACK_PORT = 8000  # inside a fresh namespace every port is free


@dataclass
class Served:
    url: str  # the loopback service, token required
    off: NetnsPair | None  # the namespaces of the 0.0.0.0 service (None: unusable)
    off_stderr: str  # what that service wrote before it answered


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Served]:
    """Both services start at once (each spends ~5 s importing): one on 127.0.0.1 with a
    token and a 10 kB body limit; one on 0.0.0.0 in namespace ``a`` of a pair (no host
    interface sees it), reached from ``b``."""
    root = tmp_path_factory.mktemp("http")
    token = root / "token"
    token.write_text(TOKEN + "\n")
    args = ("--token-file", str(token), "--max-body-mb", str(LIMIT / (1 << 20)))
    procs = Procs()
    port = free_port()
    url = f"http://127.0.0.1:{port}"
    reason = unusable_reason()
    try:
        local = procs.start(serve_command(MODELS, port, *args), stderr=subprocess.PIPE)
        if reason is not None:
            wait_until_up(local, url)
            yield Served(url, None, "")
            return
        with netns_pair() as net:
            off = net.popen(net.a, serve_command(MODELS, OFF_LOOPBACK_PORT, *args,
                                                 host="0.0.0.0"),
                            cwd=REPO, stderr=subprocess.PIPE)
            wait_until_up(local, url)
            assert off.stderr is not None
            head = []
            for line in off.stderr:  # its banner comes once the app is built, before uvicorn
                head.append(line.decode())
                if line.startswith(b"pbdlab serve: http://"):
                    break
            yield Served(url, net, "".join(head))
    finally:
        procs.end_all()


def _auth(token: str = TOKEN) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"}


def test_without_the_right_bearer_token_every_guarded_route_is_401(served: Served) -> None:
    wrong = [{}, _auth("wrong"), _auth(TOKEN[:-1]), _auth(TOKEN + "x"), {"Authorization": ""},
             {"Authorization": "Bearer"}, {"Authorization": f"Basic {TOKEN}"},
             {"Authorization": TOKEN}, {"X-Token": TOKEN}]
    with httpx.Client(base_url=served.url) as http:
        assert http.get("/healthz").status_code == 200
        for headers in wrong:
            for method, path, body in (("GET", "/v1/models", None), ("GET", "/metrics", None),
                                       ("POST", "/v1/models/grasp/plan", {"pose": POSE}),
                                       ("POST", "/v1/models/reload", None)):
                res = http.request(method, path, headers=headers, json=body)
                assert res.status_code == 401, (headers, path, res.text)
                assert res.headers["www-authenticate"] == "Bearer"
                assert "bearer token is required" in res.json()["detail"]
                assert TOKEN[:6] not in res.text
        res = http.post("/v1/models/grasp/plan", headers=_auth(), json={"pose": POSE})
        assert res.status_code == 200 and res.json()["plans"], res.text


def test_a_body_over_the_limit_is_413_whether_its_length_is_declared_or_streamed(
        served: Served) -> None:
    big = json.dumps({"poses": [POSE] * 200}).encode()
    assert len(big) > LIMIT

    def chunks() -> Iterator[bytes]:  # no Content-Length: the server counts as it reads
        for i in range(0, len(big), 1000):
            yield big[i:i + 1000]

    with httpx.Client(base_url=served.url, headers=_auth()) as http:
        for route, ctype in (("/v1/models/grasp/plan", "application/json"),
                             ("/v1/models/boxes/recognize", "application/octet-stream")):
            for content in (big, chunks()):
                res = http.post(route, content=content, headers={"content-type": ctype})
                assert res.status_code == 413, (route, res.text)
                # one documented shape, declared or streamed, naming the limit in force
                assert res.headers["content-type"] == "application/json", res.text
                assert str(LIMIT) in res.json()["detail"], res.text
        res = http.post("/v1/models/grasp/plan", json={"poses": [POSE] * 10})
        assert res.status_code == 200  # under the limit, the same body is planned


# Each is refused by its shape: a traversal (decoded or not), overlong, unicode, control
# characters, hidden, blank.
BAD_NAMES = ["..%2F..%2Fetc%2Fpasswd", "..", "%2E%2E", "..%5C..%5Cboot.ini", "a" * 129,
             "a" * 20_000, "mod%C3%A8le", "%E5%90%8D%E5%89%8D", "x%00y", "x%0Ay", ".hidden",
             "%20", "grasp%2F..%2Fgrasp"]


@pytest.mark.parametrize("name", BAD_NAMES, ids=range(len(BAD_NAMES)))
def test_a_bad_model_name_is_4xx_with_a_message_never_echoed(served: Served,
                                                             name: str) -> None:
    raw = httpx.URL(f"http://x/{name}").path[1:]  # as the server decodes it
    with httpx.Client(base_url=served.url, headers=_auth()) as http:
        for method, path, body in (("GET", f"/v1/models/{name}", None),
                                   ("POST", f"/v1/models/{name}/plan", {"pose": POSE}),
                                   ("POST", f"/v1/models/{name}/sessions", {}),
                                   ("POST", f"/v1/models/{name}/generate",
                                    {"primitive": "small"})):
            res = http.request(method, path, json=body)
            assert 400 <= res.status_code < 500, (path, res.status_code, res.text)
            detail = res.json()["detail"]
            assert detail, res.text
            if len(raw) > 2:
                assert raw not in res.text and name not in res.text, res.text


def test_off_loopback_it_warns_and_another_host_needs_the_token(served: Served) -> None:
    if served.off is None:
        pytest.skip(f"network namespaces unusable: {unusable_reason()}")
    assert "pbdlab serve: warning: 0.0.0.0 is not a loopback address" in served.off_stderr
    assert "token required" in served.off_stderr
    net = served.off
    url = f"http://{net.addr_a}:{OFF_LOOPBACK_PORT}"
    probe = (  # from namespace b, a host on the network
        "import httpx, json, sys, time\n"
        f"url, auth = {url!r}, {{'Authorization': 'Bearer {TOKEN}'}}\n"
        "deadline = time.monotonic() + 60\n"
        "while True:\n"
        "    try:\n"
        "        up = httpx.get(url + '/healthz').status_code; break\n"
        "    except httpx.TransportError:\n"
        "        if time.monotonic() > deadline: raise\n"
        "        time.sleep(0.1)\n"
        "print(json.dumps([up, httpx.get(url + '/v1/models').status_code,\n"
        "                  httpx.get(url + '/v1/models', headers=auth).status_code]))\n")
    t0 = time.monotonic()
    res = net.run(net.b, [sys.executable, "-c", probe], timeout=90)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads(res.stdout) == [200, 401, 200], (res.stdout, time.monotonic() - t0)

