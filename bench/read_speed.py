"""Reading raw recordings into arrays against mcap's stream reader + protobuf, in one run.

The baseline is what any reader built on the reference library pays before it has a single
array: ``mcap.stream_reader.StreamReader`` over every record and ``FromString`` of every
payload. ``recorder.reading.read_recording`` does all of that and builds the arrays too.
Without FILES it records simulated bottle demonstrations back to back (the four rig streams
at their rates, session events, the recorder's channel metadata) through the recorder's own
writer into a temporary file.

    python -m bench.read_speed [FILES...] [--minutes 5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from google.protobuf.message import Message as ProtoMessage
from mcap.records import Channel, Message, Schema
from mcap.stream_reader import StreamReader

import schemas
from recorder.raw import RawWriter, metadata_json
from recorder.reading import read_recording
from services.sensors.messages import prepare
from services.sim import devices
from services.sim.bottle import demonstration as bottle

RIG = "bench1"
HOST_T0_NS = 1_760_000_000_000_000_000  # host clock at the first demonstration, unix ns
HOUR_MESSAGES = 4_900_000  # one hour of the four rig streams


def _channel_metadata(key: str) -> dict[str, str]:
    device = key.split("/")[2]
    if device not in devices.DEVICES:
        return {}
    return metadata_json({k: v for k, v in devices.device_info(device).items() if k != "streams"})


def build_recording(path: Path, minutes: float, seed: int = 0) -> int:
    """Demonstrations of the training setups back to back, ``minutes`` of world time in all.

    Each sample is received 0.2–3 ms after its acquisition; streams interleave in the file by
    receive time, as the recorder files them. Returns the number of messages written.
    """
    rng = np.random.default_rng(seed)
    start_ns, n = HOST_T0_NS, 0
    with path.open("wb") as f:
        w = RawWriter(f, channel_metadata=_channel_metadata)
        w.add_metadata("session", {"rig": RIG})
        trial = 0
        while start_ns - HOST_T0_NS < minutes * 60e9:
            trial += 1
            setup = bottle.TRAINING_SETUPS[trial % len(bottle.TRAINING_SETUPS)]
            demo = bottle.make_bottle_demonstration(setup, trial, seed)
            n += _write_demonstration(w, demo, start_ns, rng)
            start_ns += int((demo.duration_s + 1.0) * 1e9)
        w.finish()
    return n


def _write_demonstration(w: RawWriter, demo: bottle.BottleDemonstration, anchor_ns: int,
                         rng: np.random.Generator) -> int:
    rows: list[tuple[int, str, type[ProtoMessage], bytes, int, int]] = []
    for device in devices.DEVICES:
        s = devices.sample_device(demo, device)
        for ps in prepare(device, s.t_s, s.seq, s.clock_ns, s.values, anchor_ns):
            latency = rng.uniform(0.2e6, 3e6, len(ps)).astype(np.int64)
            receive = anchor_ns + (ps.t_s * 1e9).astype(np.int64) + latency
            key = ps.key(RIG)
            rows += zip(receive.tolist(), [key] * len(ps), [ps.cls] * len(ps), ps.payloads,
                        ps.seq.tolist(), ps.stamp_ns.tolist(), strict=True)
    for seq, (kind, t_s) in enumerate(((schemas.SessionEvent.START, 0.0),
                                       (schemas.SessionEvent.STOP, demo.duration_s))):
        stamp = anchor_ns + int(t_s * 1e9)
        ev = schemas.SessionEvent(stamp_ns=stamp, seq=seq, kind=kind, rig=RIG, setup=demo.setup,
                                  trial=demo.trial, session_id=demo.session_id)
        rows.append((stamp + 1, f"pbd/{RIG}/session", schemas.SessionEvent,
                     ev.SerializeToString(), seq, stamp))
    rows.sort(key=lambda r: r[0])
    for receive_ns, key, cls, payload, seq, stamp in rows:
        w.write_to(w.channel(key, schemas.encoding_for(cls)), payload, receive_ns, seq, stamp)
    return len(rows)


def baseline(path: Path) -> int:
    """StreamReader over the file and FromString of every protobuf payload; messages read."""
    classes: dict[int, type[ProtoMessage] | None] = {}
    names: dict[int, str] = {}
    n = 0
    with path.open("rb") as f:
        for record in StreamReader(f).records:
            if isinstance(record, Message):
                cls = classes.get(record.channel_id)
                if cls is not None:
                    cls.FromString(record.data)
                n += 1
            elif isinstance(record, Schema):
                names[record.id] = record.name
            elif isinstance(record, Channel) and record.message_encoding == "protobuf":
                classes[record.id] = schemas.message_type(names.get(record.schema_id, ""))
    return n


def fast(path: Path) -> int:
    data = read_recording(path)
    return sum(data.messages.values()) + sum(data.skipped.values())


def best_rate(read: Callable[[Path], int], paths: list[Path], repeats: int
              ) -> tuple[float, int]:
    """Best of ``repeats`` runs over all ``paths``: (seconds, messages)."""
    best, n = float("inf"), 0
    for _ in range(repeats):
        t = time.perf_counter()
        n = sum(read(p) for p in paths)
        best = min(best, time.perf_counter() - t)
    return best, n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", type=Path, help="raw recordings (default: simulate one)")
    ap.add_argument("--minutes", type=float, default=5.0,
                    help="world time of the simulated recording (default 5)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        paths = list(args.files)
        if not paths:
            paths = [Path(tmp) / "bench.raw.mcap"]
            t = time.perf_counter()
            n = build_recording(paths[0], args.minutes)
            print(f"simulated {args.minutes:g} min of rig data: {n:,} messages, "
                  f"{paths[0].stat().st_size / 1e6:.1f} MB ({time.perf_counter() - t:.1f} s)")
        t_new, n_new = best_rate(fast, paths, args.repeats)
        t_old, n_old = best_rate(baseline, paths, args.repeats)
    if n_new != n_old:
        raise SystemExit(f"read_recording saw {n_new} messages, the stream reader {n_old}")
    print(f"files: {len(paths)}  messages: {n_new:,}  (best of {args.repeats})")
    for label, secs in (("mcap StreamReader + FromString", t_old),
                        ("recorder.read_recording", t_new)):
        print(f"{label:32s} {n_new / secs:>12,.0f} msg/s  {secs / n_new * 1e6:6.3f} µs/msg  "
              f"({secs / n_new * HOUR_MESSAGES:5.1f} s per hour of rig data)")
    print(f"ratio read_recording/baseline speed: {t_old / t_new:.1f}x   "
          f"(target: >= 5x and <= 1 µs/msg)")


if __name__ == "__main__":
    main()
