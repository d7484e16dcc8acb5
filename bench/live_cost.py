"""What a live viewer costs a recording: the recorder's throughput and CPU time with and without
``pbdlab live`` watching the same bus, measured in one run.

Each run plays one bottle demonstration with a rig process (``pbdlab sensors rig``) into the
recorder in this process (:class:`recorder.capture.Capture`, the hub its peers connect to, as
``pbdlab record`` is). With a viewer, a ``pbdlab live --rerun serve`` process watches the same
bus, as a user would start it: a process of its own, so what it costs the recorder is what
it takes from the machine and from the publishers' fan-out. Runs alternate without and
with the viewer; the ratios compare medians of the same run.

    python -m bench.live_cost [--setup b3c2] [--repeats 3] [--skip-real-time]
"""

from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import psutil

from recorder.capture import Capture, CaptureConfig
from services.transport import TransportConfig, free_loopback_endpoint, free_port, open_session


@dataclass
class Run:
    speed: str
    viewer: bool
    messages: int
    wall_s: float  # the rig's session, START to STOP
    recorder_cpu_s: float  # this process: the recorder and its zenoh session
    viewer_cpu_s: float  # the pbdlab live process, from the rig's start to its own end
    missing: int
    viewer_received: int = 0
    viewer_dropped: int = 0  # ring full or viewer behind

    @property
    def rate(self) -> float:
        return self.messages / self.wall_s


def _pbdlab(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def _viewer(endpoint: str) -> subprocess.Popen[str]:
    proc = subprocess.Popen(_pbdlab("live", "--rerun", f"serve:{free_port()}", "--web-port",
                                    "0", "--connect", endpoint),
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    assert proc.stderr is not None
    while "samples" not in (line := proc.stderr.readline()):  # its first status: subscribed
        if not line:
            raise SystemExit(f"pbdlab live exited {proc.wait()}")
    time.sleep(0.5)
    return proc


def _cpu_s(proc: subprocess.Popen[str]) -> float:
    """CPU time (user + system, s) of ``proc`` and its children so far."""
    p = psutil.Process(proc.pid)
    return sum(t.user + t.system for t in (p.cpu_times(), *(c.cpu_times() for c in
                                                              p.children(recursive=True))))


def _end(proc: subprocess.Popen[str]) -> tuple[float, int, int]:
    """SIGTERM; the process's CPU time just before, s, and the samples it says it received
    and dropped."""
    t = _cpu_s(proc)
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        return t, -1, -1
    line = next(ln for ln in err.splitlines() if " samples received, " in ln)
    words = line.replace(",", "").split()
    received = int(words[2])
    dropped = int(words[5]) + int(words[9])  # ring full + viewer behind
    return t, received, dropped


def one(setup: str, speed: str, viewer: bool, out: Path) -> Run:
    endpoint = free_loopback_endpoint()
    with open_session(TransportConfig(listen=(endpoint,))) as hub:
        live = _viewer(endpoint) if viewer else None
        cap = Capture(hub, CaptureConfig(out=out, until_stop=True))
        cap.start()
        viewer0 = _cpu_s(live) if live is not None else 0.0
        cpu0 = time.process_time()
        rig = subprocess.run(_pbdlab("sensors", "rig", "--setup", setup, "--speed", speed,
                                     "--connect", endpoint, "--wait-subscribers", "30"),
                             capture_output=True, text=True, start_new_session=True)
        if rig.returncode != 0:
            raise SystemExit(f"rig failed: {rig.stderr[-500:]}")
        cap.wait()
        status = cap.close()
        cpu = time.process_time() - cpu0
        viewer_cpu, received, dropped = _end(live) if live is not None else (0.0, 0, 0)
        viewer_cpu -= viewer0
    import json

    wall = json.loads(rig.stdout.strip().splitlines()[-1])["wall_s"]
    return Run(speed, viewer, status.messages, float(wall), cpu, viewer_cpu,
               sum(status.missing().values()), received, dropped)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="b3c2")
    ap.add_argument("--repeats", type=int, default=3, help="pairs of runs at max speed")
    ap.add_argument("--skip-real-time", action="store_true", help="leave out speed 1")
    args = ap.parse_args(argv)
    print(f"cores: {os.cpu_count()}; setup {args.setup}; recorder in this process, rig and "
          f"viewer (pbdlab live --rerun serve) in their own", flush=True)
    runs: list[Run] = []
    plan = [("max", v) for _ in range(args.repeats) for v in (False, True)]
    if not args.skip_real_time:
        plan = [("1", False), ("1", True), *plan]
    with tempfile.TemporaryDirectory() as tmp:
        for i, (speed, viewer) in enumerate(plan):
            r = one(args.setup, speed, viewer, Path(tmp) / f"run{i}.mcap")
            runs.append(r)
            print(f"  speed {speed:>3}  viewer {'yes' if viewer else 'no ':3}  "
                  f"{r.messages:6d} msgs in {r.wall_s:6.2f} s = {r.rate:8.0f} msg/s  "
                  f"recorder CPU {r.recorder_cpu_s:5.2f} s  viewer CPU {r.viewer_cpu_s:5.2f} s"
                  f"  missing {r.missing}"
                  + (f"  viewer got {r.viewer_received}, dropped {r.viewer_dropped}"
                     if viewer else ""), flush=True)
    for speed in sorted({r.speed for r in runs}, reverse=True):
        off = [r for r in runs if r.speed == speed and not r.viewer]
        on = [r for r in runs if r.speed == speed and r.viewer]

        def med(rs: list[Run], f: str) -> float:
            return statistics.median(getattr(r, f) for r in rs)

        print(f"speed {speed}: recorder throughput with/without viewer "
              f"{med(on, 'rate') / med(off, 'rate'):.3f} ({med(on, 'rate'):.0f} vs "
              f"{med(off, 'rate'):.0f} msg/s); recorder CPU with/without "
              f"{med(on, 'recorder_cpu_s') / med(off, 'recorder_cpu_s'):.3f} "
              f"({med(on, 'recorder_cpu_s'):.2f} vs {med(off, 'recorder_cpu_s'):.2f} s); the "
              f"viewer process used {med(on, 'viewer_cpu_s'):.2f} s CPU for "
              f"{med(on, 'messages'):.0f} samples; lost {sum(r.missing for r in runs)}")


if __name__ == "__main__":
    main()
