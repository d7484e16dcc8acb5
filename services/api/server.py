"""``pbdlab serve``: uvicorn around :func:`services.api.app.create_app`.

Bound to anything but a loopback address, the service refuses to start without a token.
With ``workers`` > 1 uvicorn starts that many processes, each building the app from the
same configuration (passed in ``PBDLAB_SERVE_CONFIG``); the registry is read by each, but a
control session or a training job lives in the process that opened it, so those routes are
for one worker (or one keep-alive connection per session).
"""

from __future__ import annotations

import gc
import ipaddress
import json
import os
import socket
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

from learning.errors import ParameterError, PbdlabError
from services.api.app import ServiceConfig, create_app

__all__ = ["app_from_env", "is_loopback", "serve", "serve_command", "wait_until_up"]

ENV = "PBDLAB_SERVE_CONFIG"


def is_loopback(host: str) -> bool:
    """Whether every address ``host`` names is a loopback one (127.0.0.0/8, ::1)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, None)
    except OSError:
        return False
    return bool(infos) and all(ipaddress.ip_address(i[4][0]).is_loopback for i in infos)


def check(config: ServiceConfig, host: str) -> None:
    """One line for a configuration that must not start."""
    if not config.models.is_dir():
        raise ParameterError(f"models folder {config.models}: no such folder")
    if config.data is not None and not config.data.is_dir():
        raise ParameterError(f"data folder {config.data}: no such folder")
    if config.token is None and not is_loopback(host):
        raise ParameterError(f"host {host}: not a loopback address; listening there needs a "
                             f"token")


def _encode(config: ServiceConfig) -> str:
    d = asdict(config)
    return json.dumps({k: (str(v) if isinstance(v, Path) else v) for k, v in d.items()})


def _frozen(app: Any) -> Any:
    """The app, with everything allocated so far (numpy, scipy, the models) moved out of the
    garbage collector's reach: a 10,000-pose answer builds 30,000 dicts, and the full
    collections they set off walked that heap too; a batch plan took ~1.7x as long
    (bench/http_service.py compares, with ``PBDLAB_SERVE_GC_FREEZE=0`` on a second server)."""
    if os.environ.get("PBDLAB_SERVE_GC_FREEZE", "1") != "0":
        gc.collect()
        gc.freeze()
    return app


def app_from_env() -> Any:
    """The app for one uvicorn worker, from the configuration the parent left in ``ENV``."""
    d = json.loads(os.environ[ENV])
    d["models"] = Path(d["models"])
    d["data"] = Path(d["data"]) if d["data"] else None
    d["cors_origins"] = tuple(d["cors_origins"])
    return _frozen(create_app(ServiceConfig(**d)))


def serve(config: ServiceConfig, *, host: str = "127.0.0.1", port: int = 8000,
          workers: int = 1, log_level: str = "warning", access_log: bool = False,
          rerun: Any = None, on_live: Any = None) -> None:
    """Run until interrupted; the registry is scanned before the first answer. With
    ``rerun`` (a :class:`dashboards.live.RerunTarget`) every bottle control session is shown
    live in the run layout; ``on_live`` hears the view's stats when it closes."""
    import uvicorn

    check(config, host)
    kw: dict[str, Any] = {"host": host, "port": port, "log_level": log_level,
                          "access_log": access_log, "timeout_graceful_shutdown": 5}
    if rerun is not None:
        from dashboards.live import LiveView
        from services.api.sessions import StepLog

        if workers > 1:
            raise ParameterError("a live view shows the control sessions of one worker; "
                                 "use workers 1")
        app = _frozen(create_app(config))
        view = LiveView(rerun).start()
        try:
            app.state.service.sessions.step_log = StepLog(view)
            uvicorn.run(app, **kw)
        finally:
            stats = view.close()
        if on_live is not None:
            on_live(stats)
        return
    if workers > 1:
        os.environ[ENV] = _encode(config)
        uvicorn.run("services.api.server:app_from_env", factory=True, workers=workers, **kw)
    else:
        uvicorn.run(_frozen(create_app(config)), **kw)


def serve_command(models: Path, port: int, *args: str, host: str = "127.0.0.1") -> list[str]:
    """``pbdlab serve --models MODELS --host HOST --port PORT ARGS`` for a subprocess."""
    return [sys.executable, "-m", "services.cli", "serve", "--models", str(models), "--host",
            host, "--port", str(port), *args]


def wait_until_up(proc: subprocess.Popen[bytes], url: str, wait_s: float = 120.0) -> None:
    """Return once ``url``/healthz answers; one line if the process exits or ``wait_s``
    passes first (the process's last stderr line, when it was piped)."""
    import httpx

    deadline = time.monotonic() + wait_s
    while True:
        if proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
            last = err.strip().splitlines()[-1:] or [""]
            raise PbdlabError(f"pbdlab serve exited {proc.returncode}: {last[0]}")
        try:
            if httpx.get(f"{url}/healthz", timeout=2.0).status_code == 200:
                return
        except httpx.HTTPError:
            pass
        if time.monotonic() > deadline:
            raise PbdlabError(f"pbdlab serve did not answer at {url} within {wait_s:g} s")
        time.sleep(0.1)
