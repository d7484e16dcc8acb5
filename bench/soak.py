"""Soak: the recorder and the HTTP service under load for ``--seconds``, one run, each figure
beside its target and its baseline measured in the same run.

1. Recorder load. ``pbdlab record`` (its own process, as a user starts it) takes ten times
   the rig's real rate: ten rigs under different names at once at speed 1 (default), or
   ``--rigs 1 --speed 10``, the rig ten times faster; each rig plays session after session
   (b3c2, trials 1–3). Measured first: the rig's rate at speed 1 (a session's samples over
   its world duration, 1,368 msg/s) and the raw transport's ceiling, the same payloads (the
   rig's streams and attachments, its play loop at full speed) from a child process into a
   subscriber that only counts. Then: samples lost by sequence number (the file read back
   with :func:`recorder.reading.scan_file`, every key's sequence numbers against what the
   simulator published, session by session), the recorder's counts — its last status line,
   its exit summary, its status queryable — against the file's, ``recording_stats``'
   sequence accounting against the simulated devices' drops, and the recorder's RSS over
   time with its growth after warm-up (target ≤ 10 %).
2. HTTP service load. ``pbdlab serve`` over a small bottle model, a grasp model and a data
   folder: ``--sessions`` (8) bottle control sessions stepping at 100 Hz each, alone first
   (the QUIET p99), then for ``--seconds`` together with a client planning grasp batches
   (``--batch`` poses every ``--batch-interval`` s) and training jobs back to back (a BIC
   scan each; the model removed and the registry reloaded after each, so the registry does
   not grow; one still running at the end is cancelled), then alone again (how much the
   machine itself drifted). Answers counted by status (target: no error), the step's p99
   against the quiet one (target ≤ 2×), the service's RSS growth after warm-up (target
   ≤ 10 %).

    python -m bench.soak [--seconds 600] [--part recorder|http|both] [--rigs 10]
                         [--speed 1] [--sessions 8] [--batch 1000] [--json]

A progress line on stderr every ~30 s. The models are made in a temporary folder while the
service starts: a simulated dataset of 3 setups × 2 trials and its bottle model, the 5 cm
ball's grasps and its grasp model. Warm-up for the RSS figures is a tenth of the run, at
most a minute.
"""

from __future__ import annotations

import argparse
import asyncio
import functools
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import psutil

from bench.http_service import Connection, demo_states, post, random_poses

SETUP = "b3c2"
TRIALS = (1, 2, 3)  # sessions cycle through these trials of SETUP, seed 0
TARGET_RSS_GROWTH = 0.10
TARGET_P99_RATIO = 2.0
TARGET_LOAD = 10.0  # × the rig's real rate
PROGRESS_S = 30.0


# ---------------------------------------------------------------------- shared pieces


class Ticker:
    """A progress line on stderr at most every ``every_s`` (``None`` prints nothing)."""

    def __init__(self, every_s: float | None = PROGRESS_S) -> None:
        self.every_s, self._next = every_s, time.monotonic() + (every_s or 0.0)

    def due(self) -> bool:
        return self.every_s is not None and time.monotonic() >= self._next

    def say(self, line: str) -> None:
        print(line, file=sys.stderr, flush=True)
        self._next = time.monotonic() + (self.every_s or 0.0)


@dataclass
class Rss:
    """RSS samples of one process: (s since the start, bytes)."""

    samples: list[tuple[float, int]] = field(default_factory=list)

    def sample(self, proc: psutil.Process, t0: float) -> int:
        try:
            rss = int(proc.memory_info().rss)
        except psutil.Error:
            return 0
        self.samples.append((time.monotonic() - t0, rss))
        return rss

    def figures(self, warmup_s: float) -> dict[str, Any]:
        """MiB after warm-up (median of the 5 samples from ``warmup_s``), at the end (median
        of the last 5), the peak, and the growth between the first two as a fraction."""
        if not self.samples:
            return {"warm_mib": 0.0, "end_mib": 0.0, "peak_mib": 0.0, "growth": 0.0,
                    "samples": 0}
        t = np.array([s[0] for s in self.samples])
        mib = np.array([s[1] for s in self.samples]) / 2**20
        start = min(int(np.searchsorted(t, warmup_s)), max(0, len(t) - 5))
        warm = float(np.median(mib[start:start + 5]))
        end = float(np.median(mib[-5:]))
        step = max(1, len(t) // 20)  # about 20 points of the curve
        return {"warm_mib": warm, "end_mib": end, "peak_mib": float(mib.max()),
                "growth": (end - warm) / warm if warm else 0.0, "samples": len(t),
                "warmup_s": warmup_s,
                "timeline": [[round(float(a), 1), round(float(b), 1)]
                             for a, b in zip(t[::step], mib[::step], strict=True)]}


def warmup_for(seconds: float) -> float:
    """The first tenth of a run, at most a minute, is warm-up for the RSS figures."""
    return min(60.0, seconds / 10)


def _pbdlab(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def _end(proc: subprocess.Popen[Any], sig: int = signal.SIGKILL) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        proc.wait()


# ---------------------------------------------------------------------- recorder: baselines


def rig_rate(setup: str = SETUP, trial: int = 1, seed: int = 0) -> dict[str, Any]:
    """The rig's real rate at speed 1: a session's samples over its world duration, per key
    (msg/s) and the mean payload size (bytes)."""
    from services.sensors.rig import SessionPlan, prepare_device
    from services.sim.setups import setup_devices

    plan = SessionPlan("rate", setup, trial, seed, 1.0, time.time_ns())
    streams = [s for d in setup_devices(setup) for s in prepare_device(plan, d)]
    world_s = (max(float(s.t_s[-1]) for s in streams)
               - min(float(s.t_s[0]) for s in streams))
    n = sum(len(s) for s in streams)
    return {"setup": setup, "samples": n, "world_s": world_s, "rate_hz": n / world_s,
            "streams": {s.key("<rig>"): {"rate_hz": len(s) / world_s,
                                         "payload_bytes": sum(map(len, s.payloads)) / len(s)}
                        for s in streams}}


CEILING_KEY = "pbd/ceiling"


def publish_ceiling(endpoint: str, sessions: int, setup: str = SETUP) -> None:
    """Child process: ``sessions`` sessions' streams of ``setup`` as fast as BLOCK allows
    (the rig's own publisher and play loop, speed max), then one marker on ``…/done``."""
    from services.sensors.player import declare_publisher, play, wait_matching
    from services.sensors.rig import SessionPlan, prepare_device
    from services.sim.setups import setup_devices
    from services.transport import TransportConfig, open_session

    plan = SessionPlan("ceiling", setup, 1, 0, 0.0, time.time_ns())
    streams = [s for d in setup_devices(setup) for s in prepare_device(plan, d)]
    with open_session(TransportConfig(connect=(endpoint,))) as s:
        pubs = [declare_publisher(s, f"{CEILING_KEY}/{st.device}/{st.stream}", st.cls)
                for st in streams]
        if not wait_matching(pubs, 30):
            raise SystemExit("no subscriber")
        time.sleep(0.2)
        for _ in range(sessions):
            play(pubs, streams, 0, 0.0)
        time.sleep(1.0)


def transport_ceiling(sessions: int = 6, setup: str = SETUP) -> dict[str, float]:
    """msg/s of a count-only subscriber in this process, first to last sample, fed the rig's
    payloads by a child process at full speed (the raw zenoh pub/sub, no recorder)."""
    from services.sensors.rig import SessionPlan, prepare_device
    from services.sim.setups import setup_devices
    from services.transport import TransportConfig, free_loopback_endpoint, open_session

    plan = SessionPlan("ceiling", setup, 1, 0, 0.0, 0)
    n = sessions * sum(len(s) for d in setup_devices(setup) for s in prepare_device(plan, d))
    endpoint = free_loopback_endpoint()
    count, times, done = [0], [0.0, 0.0], threading.Event()

    def on_sample(_s: object) -> None:
        count[0] += 1
        if count[0] == 1:
            times[0] = time.perf_counter()
        if count[0] == n:
            times[1] = time.perf_counter()
            done.set()

    with open_session(TransportConfig(listen=(endpoint,))) as s:
        sub = s.declare_subscriber(f"{CEILING_KEY}/**", on_sample)
        child = subprocess.Popen([sys.executable, "-m", "bench.soak", "--publish-ceiling",
                                  endpoint, "--ceiling-sessions", str(sessions)],
                                 start_new_session=True)
        try:
            done.wait(300)
            child.wait(60)
        finally:
            _end(child)
            sub.undeclare()
    if count[0] != n:
        raise SystemExit(f"transport ceiling run lost samples: {count[0]} of {n}")
    return {"messages": n, "rate_hz": n / (times[1] - times[0])}


# ---------------------------------------------------------------------- recorder: the soak


STATUS_RE = re.compile(r"^\s*([\d.]+) s\s+(\d+) msgs\s+(\d+) msg/s\s+(\d+) channels\s+gaps (\d+)"
                       r"\s+quarantined (\d+)\s+queued (\d+)")
SUMMARY_RE = re.compile(r"^recorded (\d+) messages on (\d+) channels")
STREAM_RE = re.compile(r"^  (\S+)\s+\S+\s+(\d+) msgs\s+gaps (\d+)")


class RecorderProcess:
    """``pbdlab record --out OUT --listen ENDPOINT`` with its stderr read as it comes: the last
    status line, the exit summary (total and per key)."""

    def __init__(self, out: Path, endpoint: str) -> None:
        self.proc = subprocess.Popen(_pbdlab("record", "--out", str(out), "--listen", endpoint),
                                     stderr=subprocess.PIPE, text=True, start_new_session=True)
        self.last_status: dict[str, float] | None = None
        self.max_queued = 0  # the most samples waiting for the writer at a status line
        self.queued: list[tuple[float, int]] = []  # (elapsed s, queued) of every status line
        self.summary_total: int | None = None
        self.summary: dict[str, int] = {}
        self.tail: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            line = line.rstrip("\n").split("\r")[-1]
            self.tail = [*self.tail[-20:], line]
            if m := STATUS_RE.match(line):
                self.max_queued = max(self.max_queued, int(m[7]))
                self.queued.append((float(m[1]), int(m[7])))
                self.last_status = {"elapsed_s": float(m[1]), "messages": int(m[2]),
                                    "rate_hz": int(m[3]), "channels": int(m[4]),
                                    "gaps": int(m[5]), "quarantined": int(m[6]),
                                    "queued": int(m[7])}
            elif m := SUMMARY_RE.match(line):
                self.summary_total = int(m[1])
            elif m := STREAM_RE.match(line):
                self.summary[m[1]] = int(m[2])

    def stop(self, timeout_s: float = 300.0) -> int:
        """Ctrl-C, as a user ends it: the file is finished and the summary printed."""
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
        try:
            rc = self.proc.wait(timeout_s)
        finally:
            _end(self.proc)
        self._reader.join(10)
        return rc


def _await_recorder(session: Any, rec: RecorderProcess, timeout_s: float = 120.0) -> None:
    """Until the recorder answers on its status queryable (it is subscribed by then)."""
    from recorder.capture import recorders_filed

    deadline = time.monotonic() + timeout_s
    while not recorders_filed(session, 0.5):
        if rec.proc.poll() is not None or time.monotonic() > deadline:
            raise SystemExit(f"pbdlab record did not come up: {rec.tail[-3:]}")
        time.sleep(0.1)


def _await_status_line(rec: RecorderProcess, filed: dict[str, Any],
                       timeout_s: float = 10.0) -> None:
    """Until a status line counts what the queryable says was filed (one is printed every
    second), or ``timeout_s``; the comparison with the file is made after."""
    total = sum(sum(f.received.values()) for f in filed.values())
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if rec.last_status is not None and rec.last_status["messages"] >= total:
            return
        time.sleep(0.1)


@dataclass
class Played:
    """One session the rig played: which trial, what it published per key."""

    rig: str
    trial: int
    published: dict[str, int]
    wall_s: float


def _rig_loop(session: Any, rig: str, speed: float, deadline: float, played: list[Played],
              errors: list[str]) -> None:
    """Sessions of SETUP, trial after trial, until ``deadline`` (the last one finishes)."""
    from services.sensors.rig import RigConfig, run_rig

    k = 0
    while time.monotonic() < deadline:
        trial = TRIALS[k % len(TRIALS)]
        cfg = RigConfig(setup=SETUP, trial=trial, seed=0, speed=speed, rig=rig,
                        wait_subscribers_s=30.0, lead_s=0.2)
        try:
            res = run_rig(session, cfg)
        except Exception as exc:  # the soak reports it; the other rigs go on
            errors.append(f"{rig} session {k + 1}: {exc}")
            return
        played.append(Played(rig, trial, res.published, res.wall_s))
        k += 1


@functools.lru_cache(maxsize=len(TRIALS))
def expected_sequences(trial: int, seed: int = 0) -> dict[str, np.ndarray]:
    """Per stream (key after ``pbd/<rig>/``), the sequence numbers the rig publishes in a
    session of SETUP ``trial`` (a dropped sample consumes one, as a device's does)."""
    from services.sensors.rig import SessionPlan, prepare_device
    from services.sim.setups import setup_devices

    plan = SessionPlan("seq", SETUP, trial, seed, 1.0, 0)
    return {f"{s.device}/{s.stream}": np.asarray(s.seq, dtype=np.uint64)
            for d in setup_devices(SETUP) for s in prepare_device(plan, d)}


def _session_events(n_devices: int) -> int:
    """Events on ``pbd/<rig>/session`` per session: START, TAP_PROTOCOL, a DEVICE_DONE per
    device, STOP."""
    return 3 + n_devices


def _file_streams(scan: Any) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Per topic, in file order: sequence numbers (uint64) and log times (ns)."""
    parts: dict[str, list[Any]] = {}
    for cid, ch in scan.channels.items():
        m = scan.messages.get(cid)
        if m is not None and len(m.index):
            parts.setdefault(ch.topic, []).append(m)
    seqs, times = {}, {}
    for topic, ms in parts.items():
        order = np.argsort(np.concatenate([m.index for m in ms]), kind="stable")
        seqs[topic] = np.concatenate([m.sequence for m in ms]).astype(np.uint64)[order]
        times[topic] = np.concatenate([m.log_time for m in ms])[order]
    return seqs, times


def _wanted(played: list[Played]) -> dict[str, np.ndarray]:
    """Per key, every sequence number the rigs published, session after session."""
    from services.sim.setups import setup_devices

    want: dict[str, list[np.ndarray]] = {}
    events = np.arange(_session_events(len(setup_devices(SETUP))), dtype=np.uint64)
    for p in played:
        for stream, seq in expected_sequences(p.trial).items():
            want.setdefault(f"pbd/{p.rig}/{stream}", []).append(seq)
        want.setdefault(f"pbd/{p.rig}/session", []).append(events)
    return {k: np.concatenate(v) & np.uint64(0xFFFFFFFF)  # MCAP's sequence is uint32
            for k, v in want.items()}


def _true_gaps(played: list[Played]) -> int:
    """Sequence numbers the simulated devices dropped (within each session)."""
    total = 0
    for p in played:
        for seq in expected_sequences(p.trial).values():
            total += int(np.sum(np.diff(seq.astype(np.int64)) - 1))
    return total


def _playing_rate(times: dict[str, np.ndarray], gap_s: float = 0.1) -> float:
    """msg/s while the rigs play: per rig, its sensor samples over the time between them
    that is shorter than ``gap_s`` (between sessions there is more), summed over rigs."""
    rigs: dict[str, list[np.ndarray]] = {}
    for topic, t in times.items():
        parts = topic.split("/")
        if len(parts) == 4 and parts[0] == "pbd":
            rigs.setdefault(parts[1], []).append(t)
    rate = 0.0
    for ts in rigs.values():
        d = np.diff(np.sort(np.concatenate(ts)))
        playing_s = float(d[d < gap_s * 1e9].sum()) / 1e9
        rate += (len(d) + 1) / playing_s if playing_s > 0 else 0.0
    return rate


def check_file(path: Path, played: list[Played]) -> dict[str, Any]:
    """The file read back: per key its count and its sequence numbers against what was
    published, session by session (lost = published but not in the file), and what its
    ``recording_stats`` say about sequence gaps against the simulated devices' drops."""
    from recorder.reading import scan_file

    scan = scan_file(path)
    seqs, times = _file_streams(scan)
    want = _wanted(played)
    lost: dict[str, int] = {}
    extra: dict[str, int] = {}
    for topic, w in want.items():
        got = seqs.get(topic, np.zeros(0, np.uint64))
        if len(got) == len(w) and np.array_equal(got, w):
            continue
        short = Counter(w.tolist()) - Counter(got.tolist())
        over = Counter(got.tolist()) - Counter(w.tolist())
        if short:
            lost[topic] = sum(short.values())
        if over:
            extra[topic] = sum(over.values())
    meta = {m.name: dict(m.metadata) for m in scan.metadata}
    stats = meta.get("recording_stats", {})
    expected = json.loads(stats.get("expected", "{}") or "{}")
    streams = json.loads(stats.get("streams", "[]") or "[]")
    return {"messages": int(sum(len(s) for s in seqs.values())),
            "counts": {t: int(len(s)) for t, s in seqs.items()},
            "published": int(sum(len(w) for w in want.values())),
            "lost": lost, "extra": extra, "unexpected_topics": sorted(set(seqs) - set(want)),
            "complete": scan.complete, "bytes": path.stat().st_size,
            "playing_hz": _playing_rate(times),
            "stats_expected": int(sum(expected.values())) if isinstance(expected, dict) else 0,
            "stats_gaps": int(sum(s.get("gaps", 0) for s in streams)),
            "stats_out_of_order": int(sum(s.get("out_of_order", 0) for s in streams)),
            "true_gaps": _true_gaps(played),
            "device_records": sorted(k for k in meta if k.startswith("device/"))}


def recorder_soak(seconds: float, *, speed: float = 1.0, rigs: int = 10, out: Path,
                  ticker: Ticker | None = None, sample_s: float = 1.0) -> dict[str, Any]:
    """The recorder under ``rigs`` rigs at ``speed`` for ``seconds``; everything checked."""
    from recorder.capture import recorders_filed
    from services.transport import TransportConfig, free_loopback_endpoint, open_session

    tick = ticker or Ticker(None)
    endpoint = free_loopback_endpoint()
    rec = RecorderProcess(out, endpoint)
    played: list[Played] = []
    errors: list[str] = []
    rss = Rss()
    try:
        ps = psutil.Process(rec.proc.pid)
        with open_session(TransportConfig(connect=(endpoint,))) as session:
            _await_recorder(session, rec)
            t0 = time.monotonic()
            deadline = t0 + seconds
            threads = [threading.Thread(target=_rig_loop, name=f"rig-{i}", daemon=True,
                                        args=(session, f"soak{i}" if rigs > 1 else "soak",
                                              speed, deadline, played, errors))
                       for i in range(rigs)]
            for th in threads:
                th.start()
            while any(th.is_alive() for th in threads):
                now = rss.sample(ps, t0)
                if tick.due():
                    tick.say(f"recorder soak {time.monotonic() - t0:6.0f} s: "
                             f"{len(played)} sessions, "
                             f"{sum(sum(p.published.values()) for p in played):,} samples "
                             f"published, status line "
                             f"{(rec.last_status or {}).get('messages', 0):,} msgs, "
                             f"RSS {now / 2**20:.0f} MiB")
                time.sleep(sample_s)
            for th in threads:
                th.join()
            wall_s = time.monotonic() - t0
            rss.sample(ps, t0)
            filed = recorders_filed(session)
            _await_status_line(rec, filed)
        status_line = rec.last_status
        rc = rec.stop()
    finally:
        _end(rec.proc)
    check = check_file(out, played)
    published = sum(sum(p.published.values()) for p in played)
    queryable = next(iter(filed.values())).received if len(filed) == 1 else {}
    return {
        "seconds": seconds, "speed": speed, "rigs": rigs, "sessions": len(played),
        "errors": errors, "recorder_rc": rc, "wall_s": wall_s,
        "published": published, "offered_hz": published / wall_s,
        "offered_playing_hz": check["playing_hz"],
        "file": check,
        "status_line": status_line, "summary_total": rec.summary_total,
        "summary": rec.summary, "queryable": queryable, "recorders": len(filed),
        "counts_equal": {
            "status_line": bool(status_line and status_line["messages"] == check["messages"]),
            "summary": (rec.summary_total == check["messages"]
                        and rec.summary == check["counts"]),
            "queryable": queryable == check["counts"]},
        "rss": rss.figures(warmup_for(wall_s)),
        "max_queued": rec.max_queued, "queued_timeline": rec.queued,
        "recorder_tail": rec.tail[-5:],
    }


# ---------------------------------------------------------------------- HTTP service


def make_bottle_model(models: Path, data: Path, name: str = "bottle") -> Path:
    """``data/aligned`` (3 setups × 2 simulated trials) and the bottle model ``models/name``
    trained on it (3 Gaussians a model, no scan). A few seconds."""
    from services.app.align import simulate_aligned_dataset
    from services.sim.bottle.demonstration import TRAINING_SETUPS
    from services.trainer.bottle import TrainConfig, train_bottle

    if not (data / "aligned").is_dir():
        simulate_aligned_dataset(data / "aligned", TRAINING_SETUPS[:3], 2, 0)
    train_bottle(data / "aligned", models / name,
                 TrainConfig(n_components=3, cross_validate=False, jobs=1))
    return models / name


def make_grasp_model(models: Path, work: Path, name: str = "ball") -> Path:
    """The 5 cm ball's grasps (120 lattice poses, ~60 kept) in ``work`` and its grasp model
    ``models/name`` (4 Gaussians)."""
    from services.app.grasp import (
        GenerateGraspsRequest,
        TrainGraspRequest,
        generate_grasps,
        object_spec,
        train_grasp,
    )

    generate_grasps(GenerateGraspsRequest(object_spec(name="sphere"), work / "ball.grasps",
                                          n=120, seed=3, jobs=1))
    train_grasp(TrainGraspRequest(work / "ball.grasps", models / name, n_components=4,
                                  select="bic", jobs=1))
    return models / name


def make_models(root: Path) -> tuple[Path, Path]:
    """``root/models`` with ``bottle`` and ``ball``, ``root/data`` with ``aligned`` (the
    bottle model's dataset, for training jobs)."""
    models, data = root / "models", root / "data"
    make_bottle_model(models, data)
    make_grasp_model(models, root)
    return models, data


def start_service(models: Path, data: Path, log: Path,
                  ready: Callable[[], object] = lambda: None
                  ) -> tuple[subprocess.Popen[bytes], int]:
    """``pbdlab serve --models MODELS --data DATA`` on a free loopback port; ``ready()`` runs
    while it starts (the models being made), and the registry is rescanned once both are
    done."""
    import httpx

    from services.api.server import serve_command, wait_until_up
    from services.transport import free_port

    port = free_port()
    models.mkdir(parents=True, exist_ok=True)
    data.mkdir(parents=True, exist_ok=True)
    with log.open("wb") as err:
        proc = subprocess.Popen(serve_command(models, port, "--data", str(data)), stderr=err,
                                start_new_session=True)
    try:
        ready()
        url = f"http://127.0.0.1:{port}"
        wait_until_up(proc, url)
        httpx.post(f"{url}/v1/models/reload", timeout=60).raise_for_status()
    except BaseException:
        _end(proc)
        raise
    return proc, port


def call(method: str, path: str) -> bytes:
    """A request without a body (GET, DELETE)."""
    return f"{method} {path} HTTP/1.1\r\nHost: soak\r\n\r\n".encode()


@dataclass
class Load:
    """What the clients saw: answers by route family and status, step round trips (ms)."""

    statuses: Counter[tuple[str, int]] = field(default_factory=Counter)
    step_ms: list[float] = field(default_factory=list)
    plans: int = 0
    jobs: Counter[str] = field(default_factory=Counter)
    job_errors: list[str] = field(default_factory=list)
    failures: list[str] = field(default_factory=list)  # the first few error answers

    expected: set[tuple[str, int]] = field(default_factory=set)  # 4xx that are no error

    def note(self, family: str, status: int, body: bytes,
             expected: tuple[int, ...] = ()) -> None:
        self.statuses[(family, status)] += 1
        if status in expected:
            self.expected.add((family, status))
        elif status >= 400 and len(self.failures) < 5:
            self.failures.append(f"{family} {status}: {body[:200]!r}")

    def errors(self) -> int:
        return sum(n for (f, s), n in self.statuses.items()
                   if s >= 400 and (f, s) not in self.expected)


async def _stepping(port: int, model: str, k: int, sessions: int, t_end: float,
                    states: np.ndarray, load: Load) -> None:
    """One control session on its own connection, a step every 10 ms until ``t_end``."""
    conn = await Connection.open(port)
    status, body = await conn.call(post(f"/v1/models/{model}/sessions", {}))
    load.note("open", status, body)
    if status != 201:
        conn.close()
        return
    sid = json.loads(body)["id"]
    path = f"/v1/models/{model}/sessions/{sid}/step"
    loop = asyncio.get_running_loop()
    start = loop.time() + 0.01 * k / sessions  # spread the sessions over the tick
    i = 0
    while (now := loop.time()) < t_end:
        await asyncio.sleep(max(0.0, start + i * 0.01 - now))
        s, tau, grip = states[i % len(states)]
        req = post(path, {"state": {"displacement": float(s), "torque": float(tau),
                                    "grip": float(grip)}, "reset": i % len(states) == 0})
        t0 = time.perf_counter()
        status, body = await conn.call(req)
        load.step_ms.append((time.perf_counter() - t0) * 1e3)
        load.note("step", status, body)
        i += 1
    status, body = await conn.call(call("DELETE", f"/v1/models/{model}/sessions/{sid}"))
    load.note("close", status, body)
    conn.close()


async def _planning(port: int, model: str, t_end: float, batch: int, interval_s: float,
                    load: Load) -> None:
    """Grasp batches of ``batch`` poses, one every ``interval_s`` (or back to back when a
    batch takes longer)."""
    conn = await Connection.open(port)
    req = post(f"/v1/models/{model}/plan", {"poses": random_poses(batch)})
    loop = asyncio.get_running_loop()
    while (t := loop.time()) < t_end:
        status, body = await conn.call(req)
        load.note("plan", status, body)
        load.plans += batch if status == 200 else 0
        await asyncio.sleep(max(0.0, t + interval_s - loop.time()))
    conn.close()


async def _training(port: int, models: Path, t_end: float, params: dict[str, Any],
                    load: Load) -> None:
    """Training jobs back to back: submit, follow, then remove the model and reload (the
    registry stays as it was, so its growth is not counted as the service's). A job still
    running at the end is cancelled."""
    conn = await Connection.open(port)
    loop = asyncio.get_running_loop()
    name = str(params.get("name", "soak-job"))
    job = post("/v1/jobs", {"kind": "bottle", "dataset": "aligned",
                            "params": {**params, "name": name}})
    while loop.time() < t_end:
        status, body = await conn.call(job)
        load.note("jobs", status, body)
        if status != 202:
            break
        job_id = json.loads(body)["id"]
        info: dict[str, Any] = {"state": "running"}
        while info["state"] in ("queued", "running"):
            await asyncio.sleep(0.25)
            status, body = await conn.call(call("GET", f"/v1/jobs/{job_id}"))
            load.note("jobs", status, body)
            info = _job_state(status, body)
            if info["state"] in ("queued", "running") and loop.time() >= t_end:
                status, body = await conn.call(call("DELETE", f"/v1/jobs/{job_id}"))
                # 409: it ended done or failed since the GET; the next GET says which
                load.note("cancel", status, body, expected=(200, 409))
                info = _job_state(status, body) if status == 200 else info
        load.jobs[info["state"]] += 1
        if info["state"] == "cancelled":
            break
        if info["state"] != "done":
            load.job_errors.append(f"job {job_id}: {info.get('error')}")
            break
        await loop.run_in_executor(None, shutil.rmtree, models / name)
        status, body = await conn.call(post("/v1/models/reload", {}))
        load.note("reload", status, body)
    conn.close()


def _job_state(status: int, body: bytes) -> dict[str, Any]:
    if status == 200:
        return dict(json.loads(body))
    return {"state": f"answered {status}", "error": body[:200].decode(errors="replace")}


async def _watch(proc: psutil.Process, rss: Rss, t0: float, t_end: float, load: Load,
                 ticker: Ticker, what: str) -> None:
    loop = asyncio.get_running_loop()
    while loop.time() < t_end:
        now = rss.sample(proc, t0)
        if ticker.due():
            ticker.say(f"http soak, {what} {time.monotonic() - t0:6.0f} s: "
                       f"{len(load.step_ms):,} steps, p99 {_p99(load.step_ms):.2f} ms, "
                       f"{load.errors()} errors, {load.plans:,} plans, jobs {dict(load.jobs)}, "
                       f"service RSS {now / 2**20:.0f} MiB")
        await asyncio.sleep(1.0)


def _p99(ms: list[float]) -> float:
    return float(np.percentile(ms, 99)) if ms else 0.0


async def _phase(port: int, pid: int, models: Path, seconds: float, *, sessions: int,
                 loaded: bool, states: np.ndarray, batch: int, interval_s: float,
                 job_params: dict[str, Any], ticker: Ticker) -> tuple[Load, Rss]:
    load, rss = Load(), Rss()
    loop = asyncio.get_running_loop()
    t0, t_end = time.monotonic(), loop.time() + seconds
    work = [_stepping(port, "bottle", k, sessions, t_end, states, load)
            for k in range(sessions)]
    if loaded:
        work += [_planning(port, "ball", t_end, batch, interval_s, load),
                 _training(port, models, t_end, job_params, load)]
    work.append(_watch(psutil.Process(pid), rss, t0, t_end, load, ticker,
                       "load" if loaded else "quiet"))
    await asyncio.gather(*work)
    rss.sample(psutil.Process(pid), t0)
    return load, rss


def http_soak(seconds: float, *, quiet_s: float, root: Path, sessions: int = 8,
              batch: int = 1000, interval_s: float = 0.1,
              job_params: dict[str, Any] | None = None,
              ticker: Ticker | None = None) -> dict[str, Any]:
    """The service: ``sessions`` sessions alone for ``quiet_s``, then with grasp batches and
    training jobs for ``seconds``."""
    tick = ticker or Ticker(None)
    params = job_params or {"cross_validate": False, "jobs": 1}
    models, data = root / "models", root / "data"
    t_make = time.monotonic()
    proc, port = start_service(models, data, root / "serve.log",
                               ready=lambda: make_models(root))
    make_s = time.monotonic() - t_make
    states = demo_states()
    try:
        # warm-up, not counted: the first requests of a fresh process are slower
        warm, _ = asyncio.run(_phase(port, proc.pid, models, min(5.0, quiet_s),
                                     sessions=sessions, loaded=False, states=states,
                                     batch=batch, interval_s=interval_s, job_params=params,
                                     ticker=Ticker(None)))
        quiet, _ = asyncio.run(_phase(port, proc.pid, models, quiet_s, sessions=sessions,
                                      loaded=False, states=states, batch=batch,
                                      interval_s=interval_s, job_params=params, ticker=tick))
        loaded, rss = asyncio.run(_phase(port, proc.pid, models, seconds, sessions=sessions,
                                         loaded=True, states=states, batch=batch,
                                         interval_s=interval_s, job_params=params,
                                         ticker=tick))
        # quiet again: whether the machine itself got busier while the load ran
        after, _ = asyncio.run(_phase(port, proc.pid, models, quiet_s, sessions=sessions,
                                      loaded=False, states=states, batch=batch,
                                      interval_s=interval_s, job_params=params, ticker=tick))
        alive = proc.poll() is None
    finally:
        _end(proc, signal.SIGTERM)
    log_tail = (root / "serve.log").read_text(errors="replace").strip().splitlines()[-5:]
    q99, l99 = _p99(quiet.step_ms), _p99(loaded.step_ms)
    statuses: dict[str, int] = {}
    phases = (warm, quiet, loaded, after)
    for phase in phases:
        for (family, status), n in phase.statuses.items():
            statuses[f"{family} {status}"] = statuses.get(f"{family} {status}", 0) + n
    return {
        "seconds": seconds, "quiet_s": quiet_s, "sessions": sessions,
        "start_s": make_s,
        "statuses": dict(sorted(statuses.items())),
        "errors": sum(p.errors() for p in phases),
        "failures": [f for p in phases for f in p.failures],
        "quiet": {"steps": len(quiet.step_ms), "p50_ms": float(np.median(quiet.step_ms)),
                  "p99_ms": q99},
        "quiet_after": {"steps": len(after.step_ms), "p50_ms": float(np.median(after.step_ms)),
                        "p99_ms": _p99(after.step_ms)},
        "load": {"steps": len(loaded.step_ms), "p50_ms": float(np.median(loaded.step_ms)),
                 "p99_ms": l99, "plans": loaded.plans, "plans_hz": loaded.plans / seconds,
                 "batch": batch, "interval_s": interval_s},
        "p99_ratio": l99 / q99 if q99 else float("inf"),
        "jobs": dict(loaded.jobs), "job_errors": loaded.job_errors,
        "rss": rss.figures(warmup_for(seconds)), "service_alive": alive,
        "service_log": log_tail,
    }


# ---------------------------------------------------------------------- the report


def _mark(ok: bool) -> str:
    return "ok" if ok else "MISS"


def table(res: dict[str, Any]) -> list[str]:
    """One row a figure: what, the figure, its target, the ratio against its baseline."""
    rows: list[tuple[str, str, str, str, bool]] = []
    if "recorder" in res:
        r, base, ceil = res["recorder"], res["rig_rate"], res["ceiling"]
        f = r["file"]
        lost = sum(f["lost"].values())
        rows += [
            ("rig's real rate, speed 1", f"{base['rate_hz']:,.0f} msg/s", "baseline", "1.0×",
             True),
            (f"offered: {r['rigs']} rig(s) × speed {r['speed']:g}, while playing",
             f"{r['offered_playing_hz']:,.0f} msg/s", f"≈ {TARGET_LOAD:g}× the rig",
             f"{r['offered_playing_hz'] / base['rate_hz']:.1f}× rig", True),
            (f"offered over the whole run ({r['sessions']} sessions)",
             f"{r['offered_hz']:,.0f} msg/s", "—",
             f"{r['offered_hz'] / base['rate_hz']:.1f}× rig", True),
            ("raw transport ceiling (same payloads)", f"{ceil['rate_hz']:,.0f} msg/s",
             "> offered", f"offered = {r['offered_playing_hz'] / ceil['rate_hz']:.2f}× it",
             ceil["rate_hz"] > r["offered_playing_hz"]),
            ("samples lost by sequence number", f"{lost:,} of {f['published']:,}", "0",
             "—", lost == 0 and not f["extra"] and not r["errors"]),
            ("status line / exit summary / queryable = file",
             "/".join("=" if r["counts_equal"][k] else "≠"
                      for k in ("status_line", "summary", "queryable"))
             + f" ({f['messages']:,} msgs)", "all =", "—", all(r["counts_equal"].values())),
            ("recording_stats: sequence gaps / out of order",
             f"{f['stats_gaps']:,} / {f['stats_out_of_order']:,}",
             f"{f['true_gaps']:,} (dropped) / 0", "—",
             f["stats_gaps"] == f["true_gaps"] and f["stats_out_of_order"] == 0),
            ("recorder queue peak (samples waiting, status lines)", f"{r['max_queued']:,}",
             "—", "—", True),
            ("recorder RSS growth after warm-up",
             f"{100 * r['rss']['growth']:+.1f} % ({r['rss']['warm_mib']:.0f} → "
             f"{r['rss']['end_mib']:.0f} MiB, peak {r['rss']['peak_mib']:.0f})",
             f"≤ {100 * TARGET_RSS_GROWTH:.0f} %", "—",
             r["rss"]["growth"] <= TARGET_RSS_GROWTH),
        ]
    if "http" in res:
        h = res["http"]
        rows += [
            ("HTTP answers ≥ 400 (by status below)", f"{h['errors']:,}", "0", "—",
             h["errors"] == 0 and h["service_alive"]),
            ("training jobs failed (done / cancelled at the end)",
             f"{len(h['job_errors'])} ({h['jobs'].get('done', 0)} / "
             f"{h['jobs'].get('cancelled', 0)})", "0", "—", not h["job_errors"]),
            (f"step p99, {h['sessions']} sessions × 100 Hz, quiet",
             f"{h['quiet']['p99_ms']:.2f} ms", "baseline", "1.0×", True),
            ("step p99 with grasp batches + training jobs", f"{h['load']['p99_ms']:.2f} ms",
             f"≤ {TARGET_P99_RATIO:g}× quiet", f"{h['p99_ratio']:.2f}×",
             h["p99_ratio"] <= TARGET_P99_RATIO),
            ("step p99, quiet again after the load", f"{h['quiet_after']['p99_ms']:.2f} ms",
             "(the machine's drift)", f"{h['quiet_after']['p99_ms'] / h['quiet']['p99_ms']:.2f}×",
             True),
            ("service RSS growth after warm-up",
             f"{100 * h['rss']['growth']:+.1f} % ({h['rss']['warm_mib']:.0f} → "
             f"{h['rss']['end_mib']:.0f} MiB, peak {h['rss']['peak_mib']:.0f})",
             f"≤ {100 * TARGET_RSS_GROWTH:.0f} %", "—",
             h["rss"]["growth"] <= TARGET_RSS_GROWTH),
        ]
    width = max(len(r[0]) for r in rows)
    fig = max(len(r[1]) for r in rows)
    tgt = max(len(r[2]) for r in rows)
    lines = [f"{'figure':{width}}  {'measured':{fig}}  {'target':{tgt}}  ratio"]
    for what, value, target, ratio, ok in rows:
        lines.append(f"{what:{width}}  {value:{fig}}  {target:{tgt}}  {ratio:18}  {_mark(ok)}")
    return lines


def notes(res: dict[str, Any]) -> list[str]:
    out = []
    if "recorder" in res:
        r = res["recorder"]
        f = r["file"]
        out.append(f"recorder: {r['wall_s']:.0f} s, {f['messages']:,} messages, "
                   f"{f['bytes'] / 2**20:,.0f} MiB; status line {r['status_line']}")
        out.append("  RSS MiB over time (s, MiB): " + ", ".join(
            f"{t:.0f} {m:.0f}" for t, m in r["rss"].get("timeline", [])))
        peaks = sorted(r["queued_timeline"], key=lambda q: -q[1])[:5]
        out.append("  largest queues (s, samples): " + ", ".join(
            f"{t:.0f} {n:,}" for t, n in sorted(peaks)))
        if f["lost"] or f["extra"] or f["unexpected_topics"]:
            out.append(f"  lost per key {f['lost']}, extra {f['extra']}, unexpected topics "
                       f"{f['unexpected_topics']}")
        out.append(f"  recording_stats.expected sums to {f['stats_expected']:,} of "
                   f"{r['published']:,} published; device records {f['device_records']}")
        for e in r["errors"]:
            out.append(f"  rig error: {e}")
        if r["recorder_rc"] != 0:
            out.append(f"  pbdlab record exited {r['recorder_rc']}: {r['recorder_tail']}")
    if "http" in res:
        h = res["http"]
        out.append(f"http: answers by route family and status {h['statuses']}")
        out.append(f"  steps quiet {h['quiet']['steps']:,} (p50 {h['quiet']['p50_ms']:.2f} "
                   f"ms), loaded {h['load']['steps']:,} (p50 {h['load']['p50_ms']:.2f} ms), "
                   f"quiet again {h['quiet_after']['steps']:,} (p50 "
                   f"{h['quiet_after']['p50_ms']:.2f} ms); "
                   f"{h['load']['plans']:,} grasp plans in batches of {h['load']['batch']} "
                   f"({h['load']['plans_hz']:,.0f}/s); training jobs {h['jobs']}")
        out.append("  service RSS MiB over time (s, MiB): " + ", ".join(
            f"{t:.0f} {m:.0f}" for t, m in h["rss"].get("timeline", [])))
        for f in h["failures"] + h["job_errors"]:
            out.append(f"  {f}")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="each part's load, s")
    ap.add_argument("--part", choices=("recorder", "http", "both"), default="both")
    ap.add_argument("--rigs", type=int, default=10,
                    help="rigs at once under different names (default 10; 1 with --speed 10)")
    ap.add_argument("--speed", type=float, default=1.0,
                    help="world seconds per wall second of each rig (default 1, real time)")
    ap.add_argument("--sessions", type=int, default=8, help="bottle control sessions")
    ap.add_argument("--quiet-s", type=float, default=None,
                    help="the quiet baseline's length, s (default a tenth, 10–60 s)")
    ap.add_argument("--batch", type=int, default=1000, help="poses in a grasp batch")
    ap.add_argument("--batch-interval", type=float, default=0.1, help="s between batches")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--publish-ceiling", metavar="ENDPOINT", help=argparse.SUPPRESS)
    ap.add_argument("--ceiling-sessions", type=int, default=6, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.publish_ceiling:
        publish_ceiling(args.publish_ceiling, args.ceiling_sessions)
        return 0
    if args.seconds <= 0 or args.rigs < 1 or args.speed <= 0 or args.sessions < 1:
        ap.error("--seconds, --speed, --rigs and --sessions must be positive")
    ticker = Ticker()
    res: dict[str, Any] = {"cpus": os.cpu_count(), "seconds": args.seconds}
    with tempfile.TemporaryDirectory(prefix="soak-") as tmp:
        if args.part in ("recorder", "both"):
            res["rig_rate"] = rig_rate()
            res["ceiling"] = transport_ceiling()
            res["recorder"] = recorder_soak(args.seconds, speed=args.speed, rigs=args.rigs,
                                            out=Path(tmp) / "soak.mcap", ticker=ticker)
        if args.part in ("http", "both"):
            quiet_s = args.quiet_s or min(60.0, max(10.0, args.seconds / 10))
            res["http"] = http_soak(args.seconds, quiet_s=quiet_s, root=Path(tmp) / "http",
                                    sessions=args.sessions, batch=args.batch,
                                    interval_s=args.batch_interval, ticker=ticker)
    if args.json:
        print(json.dumps(res, indent=1, default=_jsonable))
        return 0
    for line in [*table(res), *notes(res)]:
        print(line)
    return 0


def _jsonable(o: object) -> object:
    if isinstance(o, np.generic):
        return o.item()
    if hasattr(o, "__dataclass_fields__"):
        return asdict(o)  # type: ignore[call-overload]
    return str(o)


if __name__ == "__main__":
    raise SystemExit(main())
