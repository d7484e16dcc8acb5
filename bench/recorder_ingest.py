"""Recorder ingest against the raw zenoh publish->subscribe ceiling, measured in one run.

A publisher process pushes N force-torque samples (BLOCK, as fast as the link takes) to
this process, twice: once into a subscriber that only counts (the ceiling), once into the
pbdlab recorder writing MCAP. Zero loss is checked by reading the file back.

    python -m bench.recorder_ingest [--messages 200000] [--repeats 3] [--same-process]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

from mcap.reader import make_reader

import schemas
from recorder.capture import Capture, CaptureConfig
from services.sensors.player import declare_publisher, wait_matching
from services.transport import TransportConfig, free_loopback_endpoint, open_session

KEY = "pbd/bench/ft/wrench"


def publish(endpoint: str, n: int) -> None:
    """Child process: put ``n`` wrench samples with attachments as fast as BLOCK allows."""
    payloads = [schemas.ForceTorque(stamp_ns=i, seq=i, force_z=1.0, torque_z=0.5)
                .SerializeToString() for i in range(n)]
    atts = [schemas.pack_attachment(i, i) for i in range(n)]
    with open_session(TransportConfig(connect=(endpoint,))) as s:
        pub = declare_publisher(s, KEY, schemas.ForceTorque)
        if not wait_matching([pub], 30):
            raise SystemExit("no subscriber")
        time.sleep(0.2)
        for p, a in zip(payloads, atts, strict=True):
            pub.put(p, attachment=a)
        time.sleep(1.0)


class _Thread:
    """The publisher in a thread of this process (the arrangement of notes/measured-facts)."""

    def __init__(self, endpoint: str, n: int) -> None:
        self._t = threading.Thread(target=publish, args=(endpoint, n))
        self._t.start()

    def wait(self) -> None:
        self._t.join()


SAME_PROCESS = False


def _spawn(endpoint: str, n: int) -> subprocess.Popen[bytes] | _Thread:
    if SAME_PROCESS:
        return _Thread(endpoint, n)
    return subprocess.Popen([sys.executable, "-m", "bench.recorder_ingest", "--publish",
                             endpoint, "--messages", str(n)])


def ceiling(n: int) -> float:
    """msg/s of a count-only subscriber, first to last sample."""
    endpoint = free_loopback_endpoint()
    times: list[float] = []
    done = threading.Event()
    count = [0]

    def on_sample(_s: object) -> None:
        count[0] += 1
        if count[0] == 1:
            times.append(time.perf_counter())
        if count[0] == n:
            times.append(time.perf_counter())
            done.set()

    with open_session(TransportConfig(listen=(endpoint,))) as s:
        sub = s.declare_subscriber(KEY, on_sample)
        proc = _spawn(endpoint, n)
        done.wait(120)
        proc.wait()
        sub.undeclare()
    if count[0] != n:
        raise SystemExit(f"ceiling run lost samples: {count[0]} of {n}")
    return n / (times[1] - times[0])


def handoff_floor(n: int) -> float:
    """msg/s of the recorder's pattern with no work: callback appends, a thread pops.

    What any Python recorder that keeps each sample pays before writing a byte.
    """
    endpoint = free_loopback_endpoint()
    q: deque[tuple[int, object]] = deque()
    now = time.time_ns
    with open_session(TransportConfig(listen=(endpoint,))) as s:
        sub = s.declare_subscriber(KEY, lambda smp: q.append((now(), smp)))
        proc = _spawn(endpoint, n)
        done, t_first = 0, None
        deadline = time.monotonic() + 120
        while done < n and time.monotonic() < deadline:
            k = len(q)
            if not k:
                time.sleep(0.0005)
                continue
            if t_first is None:
                t_first = time.perf_counter()
            for _ in range(k):
                q.popleft()
            done += k
        t_last = time.perf_counter()
        proc.wait()
        sub.undeclare()
    assert t_first is not None and done == n
    return n / (t_last - t_first)


def recorder(n: int, out: Path) -> float:
    """msg/s through the pbdlab recorder, first sample received to last one written."""
    endpoint = free_loopback_endpoint()
    with open_session(TransportConfig(listen=(endpoint,))) as s:
        cap = Capture(s, CaptureConfig(out=out))
        cap.start()
        proc = _spawn(endpoint, n)
        t_first = None
        deadline = time.monotonic() + 120
        while cap.status().messages < n and time.monotonic() < deadline:
            if t_first is None and cap.status().messages + cap.status().queued > 0:
                t_first = time.perf_counter()
            time.sleep(0.0005)
        t_last = time.perf_counter()
        proc.wait()
        cap.close()
    with open(out, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None, f"{out} has no summary"
    written = summary.statistics.message_count
    if written != n:
        raise SystemExit(f"recorder lost samples: wrote {written} of {n}")
    assert t_first is not None
    return n / (t_last - t_first)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=200_000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--same-process", action="store_true",
                    help="publish from a thread of this process instead of a child process")
    ap.add_argument("--publish", metavar="ENDPOINT", help=argparse.SUPPRESS)
    args = ap.parse_args()
    global SAME_PROCESS
    SAME_PROCESS = args.same_process
    if args.publish:
        publish(args.publish, args.messages)
        return
    ceil, floor, rec = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        for r in range(args.repeats):
            ceil.append(ceiling(args.messages))
            floor.append(handoff_floor(args.messages))
            rec.append(recorder(args.messages, Path(tmp) / f"ingest{r}.mcap"))
            print(f"run {r + 1}: ceiling {ceil[-1]:,.0f} msg/s, handoff {floor[-1]:,.0f} msg/s, "
                  f"recorder {rec[-1]:,.0f} msg/s (zero loss, {args.messages} msgs)", flush=True)
    best_c, best_f, best_r = max(ceil), max(floor), max(rec)
    print(f"raw zenoh ceiling (count-only callback): {best_c:,.0f} msg/s (best of {args.repeats})")
    print(f"python handoff floor (append + pop):     {best_f:,.0f} msg/s")
    print(f"pbdlab recorder to MCAP, zero loss:      {best_r:,.0f} msg/s")
    print(f"ratio recorder/ceiling: {best_r / best_c:.2f}   recorder/handoff: {best_r / best_f:.2f}"
          f"   (target: >= 0.40 of the ceiling and >= 50,000 msg/s)")


if __name__ == "__main__":
    main()
