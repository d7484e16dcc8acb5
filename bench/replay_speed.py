"""Replay against its recording (timing) and against raw zenoh (throughput), in one run.

(a) Timing: the first ``--seconds`` of a bottle trial recorded through the rig at real time,
replayed at ``--speed 1`` into the pbdlab recorder in this process. Per sensor channel, the
error of each inter-message interval: |replayed interval - recorded interval| (both as the
recorder received them, MCAP log time), median and p99 over every interval.

(b) Throughput: the same trial recorded at full speed, replayed at max ``--loops`` times onto
a subscriber that only counts, against the raw ceiling measured in the same run: a plain loop
of ``publisher.put`` of the same payloads and attachments (BLOCK, reliable) onto the same
counting subscriber. Both are timed from the first sample received to the last.

    python -m bench.replay_speed [--setup b1c3] [--seconds 10] [--loops 5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

from recorder.capture import Capture, CaptureConfig
from recorder.mcap_scan import scan_mcap
from services.app.replay import rerecord
from services.replay import ReplayConfig, load, play, schedule
from services.sensors.player import declare_publisher
from services.sensors.rig import RigConfig, run_rig
from services.transport import TransportConfig, free_loopback_endpoint, open_session


def record(out: Path, setup: str, speed: float, seconds: float | None) -> Path:
    """One trial through the rig and the recorder; cut after ``seconds`` of wall time."""
    endpoint = free_loopback_endpoint()
    stop = threading.Event()
    with open_session(TransportConfig(listen=(endpoint,))) as hub, \
            open_session(TransportConfig(connect=(endpoint,))) as peer:
        with Capture(hub, CaptureConfig(out=out, until_stop=True)) as cap:
            timer = threading.Timer(seconds, stop.set) if seconds else None
            if timer is not None:
                timer.start()
            run_rig(peer, RigConfig(setup=setup, speed=speed, wait_subscribers_s=30,
                                    lead_s=0.2), stop=stop)
            cap.wait()
            if timer is not None:
                timer.cancel()
    return out


def log_times(path: Path) -> dict[str, np.ndarray]:
    scan = scan_mcap(path.read_bytes())
    return {ch.topic: scan.messages[cid].log_time for cid, ch in scan.channels.items()}


def timing(src: Path, out: Path) -> tuple[dict[str, np.ndarray], float]:
    """Interval errors per sensor channel (s) of a ``--speed 1`` replay, and its wall time."""
    t0 = time.perf_counter()
    rerecord(src, out, speed=1.0)
    wall = time.perf_counter() - t0
    a, b = log_times(src), log_times(out)
    errors = {}
    for topic, t_rec in a.items():
        if topic.endswith("/session"):
            continue  # events wait for the drain handshake by design
        t_rep = b[topic]
        assert len(t_rep) == len(t_rec), f"{topic}: {len(t_rep)} of {len(t_rec)} replayed"
        errors[topic] = np.abs(np.diff(t_rep) - np.diff(t_rec)) / 1e9
    return errors, wall


class Counter:
    """A subscriber that only counts, with the times of its first and last sample."""

    def __init__(self, session: zenoh.Session, expect: int) -> None:
        self.n, self.expect = 0, expect
        self.first = self.last = 0.0
        self.done = threading.Event()
        self.sub = session.declare_subscriber("pbd/**", self._on)

    def _on(self, _s: zenoh.Sample) -> None:
        self.n += 1
        if self.n == 1:
            self.first = time.perf_counter()
        if self.n == self.expect:
            self.last = time.perf_counter()
            self.done.set()

    def rate(self) -> float:
        if not self.done.wait(120):
            raise SystemExit(f"lost samples: {self.n} of {self.expect}")
        self.sub.undeclare()
        return self.expect / (self.last - self.first)


def throughput(src: Path, loops: int, ceiling_first: bool = False
               ) -> tuple[float, float, int, int]:
    """(replay msg/s, ceiling msg/s, messages, payload bytes) of one run each; the two in
    either order (alternate it across runs: the first of a pair can pay for warm-up)."""
    sched = schedule(load(src), ReplayConfig(speed=0.0, loop=loops, wait_subscribers_s=30))
    n = len(sched) * loops
    endpoint = free_loopback_endpoint()
    with open_session(TransportConfig(listen=(endpoint,))) as hub, \
            open_session(TransportConfig(connect=(endpoint,))) as peer:

        def replayed() -> float:
            counter = Counter(hub, n)
            play(peer, sched, ReplayConfig(speed=0.0, loop=loops, wait_subscribers_s=30))
            return counter.rate()

        def ceiling() -> float:
            pubs = {(st.key, st.encoding): declare_publisher(peer, st.key, st.encoding)
                    for st in sched.streams}
            stream_pub = [pubs[(st.key, st.encoding)] for st in sched.streams]
            items = [(stream_pub[w], sched.payload(i), sched.attachments[i])
                     for i, w in enumerate(sched.stream.tolist())]
            counter = Counter(hub, n)
            deadline = time.monotonic() + 30
            while not all(p.matching_status.matching  # type: ignore[attr-defined]
                          for p in pubs.values()) and time.monotonic() < deadline:
                time.sleep(0.01)
            for _ in range(loops):
                for pub, payload, att in items:
                    pub.put(payload, attachment=att)
            rate = counter.rate()
            for p in pubs.values():
                p.undeclare()
            return rate

        if ceiling_first:
            ceiling_rate = ceiling()
            replay_rate = replayed()
        else:
            replay_rate = replayed()
            ceiling_rate = ceiling()
    return replay_rate, ceiling_rate, n, sched.bytes * loops


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--setup", default="b1c3")
    ap.add_argument("--seconds", type=float, default=10.0,
                    help="wall seconds of the real-time recording (a)")
    ap.add_argument("--loops", type=int, default=5, help="replays of the trial per run (b)")
    ap.add_argument("--repeats", type=int, default=3, help="runs of (b)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        paced = record(root / "paced.mcap", args.setup, 1.0, args.seconds)
        errors, wall = timing(paced, root / "paced_again.mcap")
        pooled = np.concatenate(list(errors.values()))
        print(f"(a) {args.setup}, first {args.seconds:g} s at real time, replayed at --speed 1 "
              f"in {wall:.1f} s: interval error over {len(pooled)} intervals")
        for topic, e in sorted(errors.items()):
            print(f"    {topic:32s} median {np.median(e) * 1e6:8.1f} µs   "
                  f"p99 {np.percentile(e, 99) * 1e6:8.1f} µs   ({len(e)} intervals)")
        print(f"    all sensor channels            median {np.median(pooled) * 1e6:8.1f} µs   "
              f"p99 {np.percentile(pooled, 99) * 1e6:8.1f} µs")

        full = record(root / "full.mcap", args.setup, 0.0, None)
        runs = [throughput(full, args.loops, ceiling_first=k % 2 == 1)
                for k in range(args.repeats)]
        for r, (rep, ceil, n, nbytes) in enumerate(runs, 1):
            print(f"(b) run {r}: replay {rep:,.0f} msg/s ({rep * nbytes / n / 1e6:.1f} MB/s), "
                  f"raw put loop {ceil:,.0f} msg/s ({ceil * nbytes / n / 1e6:.1f} MB/s), "
                  f"ratio {rep / ceil:.2f}  ({n} msgs, {nbytes / 1e6:.1f} MB)")
        best_rep = max(r[0] for r in runs)
        best_ceil = max(r[1] for r in runs)
        print(f"(b) best of {args.repeats}: replay {best_rep:,.0f} msg/s, ceiling "
              f"{best_ceil:,.0f} msg/s, ratio replay/ceiling {best_rep / best_ceil:.2f}")


if __name__ == "__main__":
    main()
