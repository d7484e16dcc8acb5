"""Screenshots of the web viewer showing a live run, one per layout, into ``--out``.

Each layout's run is a pbdlab command with ``--rerun serve`` (its gRPC server and web viewer
on loopback): a rig's demonstration at real time (raw), a robot opening b1 (run), a grasp
bench (grasp), a box lift (boxes). Headless Chromium is driven over its DevTools protocol (a
plain ``--screenshot`` catches only the loading screen). It opens the raw view while the
demonstration plays; the others once their command is done and keeps serving, so the
viewer connects late and is sent everything the server buffered. The models come from
``pbdlab demo --out DIR`` (``DIR/models``).

    python -m dashboards.screenshot --models pbdlab-demo/models --out docs/img
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import io
import json
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path
from urllib.parse import quote

from dashboards.live_viewer import end_group

WIDTH, HEIGHT = 1600, 1000
RENDER_S = 45.0  # the viewer's wasm loads, connects, catches up and draws: ~20 s to load


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _runs(models: Path, grasp: str) -> dict[str, list[str]]:
    """Per layout, the pbdlab command that makes its live run (without the --rerun part)."""
    zenoh = ["--listen", f"tcp/127.0.0.1:{_free_port()}"]
    return {
        "raw": ["sensors", "rig", "--setup", "b3c2", "--speed", "1", *zenoh],
        "run": ["run", "bottle", "--model", str(models / "bottle"), "--bottle", "b1", *zenoh],
        "grasp": ["bench", "grasp", "--model", str(models / grasp), "--queries", "300",
                  "--jobs", "1", "--no-lift"],
        "boxes": ["run", "boxes", "--model", str(models / "boxes"), "--size", "0.3"],
    }


def _wait_port(port: int, proc: subprocess.Popen[bytes], timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise SystemExit(f"{proc.args!r} exited {proc.returncode}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.2)
    raise SystemExit(f"nothing listens on 127.0.0.1:{port} after {timeout_s:g} s")


def _end(proc: subprocess.Popen[bytes]) -> None:
    end_group(proc, 30)


async def _capture(debug_port: int, url: str, wait_s: float) -> bytes:
    """Open ``url`` in the headless browser, wait, and return a PNG of the page."""
    import websockets

    with urllib.request.urlopen(f"http://127.0.0.1:{debug_port}/json/list", timeout=10) as r:
        page = next(t for t in json.load(r) if t["type"] == "page")
    async with websockets.connect(page["webSocketDebuggerUrl"], max_size=1 << 26) as ws:
        ids = iter(range(1, 1 << 30))

        async def call(method: str, **params: object) -> dict[str, object]:
            n = next(ids)
            await ws.send(json.dumps({"id": n, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == n:
                    return dict(msg.get("result", {}))

        await call("Emulation.setDeviceMetricsOverride", width=WIDTH, height=HEIGHT,
                   deviceScaleFactor=1, mobile=False)
        await call("Page.navigate", url=url)
        await asyncio.sleep(wait_s)
        shot = await call("Page.captureScreenshot", format="png")
        return base64.b64decode(str(shot["data"]))


def _small(png: bytes, width: int) -> bytes:
    """The screenshot scaled to ``width`` pixels, as a palette PNG (a few hundred kB)."""
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    img = img.resize((width, round(img.height * width / img.width)), Image.Resampling.LANCZOS)
    out = io.BytesIO()
    img.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, "PNG", optimize=True)
    return out.getvalue()


def shoot(layout: str, command: list[str], out: Path, chromium: str, width: int,
          wait_s: float = RENDER_S) -> Path:
    """Start ``command`` with a served live view, screenshot its web viewer, stop both."""
    grpc, web, debug = _free_port(), _free_port(), _free_port()
    cmd = [sys.executable, "-m", "services.cli", *command, "--rerun", f"serve:{grpc}",
           "--web-port", str(web)]
    run = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, start_new_session=True)
    done = threading.Event()

    def watch() -> None:  # the command says when its run is over and it keeps serving
        assert run.stderr is not None
        for line in run.stderr:
            if b"stays served" in line:
                done.set()

    threading.Thread(target=watch, daemon=True).start()
    profile = tempfile.mkdtemp(prefix="pbdlab-chromium-")
    browser = None
    try:
        _wait_port(web, run)
        if layout != "raw":
            if not done.wait(600):
                raise SystemExit(f"{cmd!r} did not finish its run within 600 s")
        browser = subprocess.Popen(
            [chromium, "--headless=new", "--no-sandbox", "--disable-gpu", "--use-gl=angle",
             "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             f"--remote-debugging-port={debug}", f"--user-data-dir={profile}",
             f"--window-size={WIDTH},{HEIGHT}", "about:blank"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        _wait_port(debug, browser)
        grpc_url = f"rerun+http://127.0.0.1:{grpc}/proxy"
        url = f"http://127.0.0.1:{web}/?url={quote(grpc_url, safe='')}"
        png = asyncio.run(_capture(debug, url, wait_s))
    finally:
        if browser is not None:
            _end(browser)
        _end(run)
        shutil.rmtree(profile, ignore_errors=True)
    path = out / f"live-{layout}.png"
    path.write_bytes(_small(png, width))
    return path


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", type=Path, required=True,
                    help="folder of model folders: bottle, boxes and the grasp model")
    ap.add_argument("--grasp", default="cylinder", help="grasp model's folder name")
    ap.add_argument("--out", type=Path, default=Path("docs/img"))
    ap.add_argument("--layouts", default="raw,run,grasp,boxes")
    ap.add_argument("--width", type=int, default=1200, help="PNG width, px (default 1200)")
    ap.add_argument("--wait", type=float, default=RENDER_S,
                    help=f"seconds between opening the viewer and the screenshot (default "
                         f"{RENDER_S:g})")
    ap.add_argument("--chromium", default=shutil.which("chromium") or "chromium")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    runs = _runs(args.models, args.grasp)
    for layout in args.layouts.split(","):
        path = shoot(layout, runs[layout], args.out, args.chromium, args.width, args.wait)
        print(f"{layout}: {path} ({path.stat().st_size // 1024} KiB)", flush=True)


if __name__ == "__main__":
    main()
