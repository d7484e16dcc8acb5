"""Aligning against real time: read + align + write of a long four-stream raw recording.

A raw file of ``--minutes`` of the simulated rig (ft 1 kHz, mocap 2 × 120 Hz, tactile 100 Hz
with 36 patches, Kinect 30 Hz; one simulated trial repeated back to back on continuous device
clocks) is written with the recorder's own writer, then aligned as ``pbdlab align`` does.
Prints each stage's time, the × real-time figure (target ≥ 300 ×: an hour in under 12 s), and
in the same run the reference ``mcap`` reader's time just to iterate the same file, the
baseline a reader written on the reference library would start from.

    python -m bench.align_speed [--minutes 60] [--keep FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from recorder.align import align
from recorder.aligned_io import write_aligned
from recorder.raw import RawWriter, metadata_json
from recorder.reading import read_recording
from services.sensors.messages import prepare
from services.sim.bottle.demonstration import make_bottle_demonstration
from services.sim.devices import DEVICES, device_info, sample_device

TARGET_X = 300.0
RIG = "bench1"
ANCHOR_NS = 1_800_000_000_000_000_000


def write_long_recording(path: Path, minutes: float, setup: str = "b3c2") -> float:
    """Write ``minutes`` of rig data to ``path``; returns the recorded span, s."""
    demo = make_bottle_demonstration(setup, 1, 0)
    samples = {d: sample_device(demo, d) for d in DEVICES}
    tiles = max(1, int(np.ceil(minutes * 60.0 / demo.duration_s)))

    def channel_metadata(key: str) -> dict[str, str]:
        return metadata_json(device_info(key.split("/")[2]))

    with path.open("wb") as f:
        w = RawWriter(f, channel_metadata=channel_metadata)
        w.add_metadata("session", {"rig": RIG, "setup": setup, "trial": "1",
                                   "session_id": f"{setup}_t1", "seed": "0"})
        for k in range(tiles):
            shift_ns = int(round(k * demo.duration_s * 1e9))
            streams = []
            for d in DEVICES:
                s = samples[d]
                n_seq = int(s.seq[-1]) + 1
                streams += prepare(d, s.t_s, s.seq + np.uint64(k * n_seq), s.clock_ns,
                                   s.values, ANCHOR_NS + shift_ns)
            # File the tile's samples in time order, as a recorder receives them.
            rows = [(int(st.t_s[i] * 1e9) + shift_ns, j, i) for j, st in enumerate(streams)
                    for i in range(len(st))]
            rows.sort()
            chans = [w.channel(st.key(RIG), f"application/protobuf;{st.cls.DESCRIPTOR.full_name}")
                     for st in streams]
            for t_ns, j, i in rows:
                st = streams[j]
                w.write_to(chans[j], st.payloads[i], ANCHOR_NS + t_ns, int(st.seq[i]),
                           int(st.stamp_ns[i]))
            w.flush()
        w.finish()
    return tiles * demo.duration_s


def reference_iteration_s(path: Path) -> tuple[float, int]:
    """Seconds for the reference mcap reader to iterate every message, and the count."""
    from mcap.reader import make_reader

    t0 = time.perf_counter()
    n = 0
    with path.open("rb") as f:
        for _ in make_reader(f).iter_messages():
            n += 1
    return time.perf_counter() - t0, n


def measure(raw: Path, out: Path) -> dict[str, float | int]:
    """Stage times of read + align + write in this (fresh) process."""
    t0 = time.perf_counter()
    rec = read_recording(raw)
    t1 = time.perf_counter()
    aligned = align(rec)
    t2 = time.perf_counter()
    write_aligned(out, aligned, rig=rec.rig, source_metadata=rec.metadata)
    t3 = time.perf_counter()
    return {"read_s": t1 - t0, "align_s": t2 - t1, "write_s": t3 - t2,
            "messages": sum(rec.messages.values()), "cycles": len(aligned.segments)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="recording length (default 60)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the raw file here")
    ap.add_argument("--measure", nargs=2, type=Path, metavar=("RAW", "OUT"),
                    help=argparse.SUPPRESS)  # the child process of a run
    args = ap.parse_args()
    if args.measure:
        print(json.dumps(measure(*args.measure)))
        return
    with tempfile.TemporaryDirectory(prefix="pbdlab-align-speed-") as tmp:
        raw = args.keep or Path(tmp) / "long.raw.mcap"
        t0 = time.perf_counter()
        span_s = write_long_recording(raw, args.minutes)
        print(f"wrote {raw.stat().st_size / 1e6:.0f} MB, {span_s / 60:.1f} min of rig data "
              f"in {time.perf_counter() - t0:.1f} s (setup, not measured)")
        os.sync()  # the file's write-back must not be charged to the reader
        # Fresh processes, as a user runs it: the stages twice (the first read of a file just
        # written is measurably slower than a re-read), then the command itself.
        runs = [_measure_child(raw, Path(tmp) / "a.mcap") for _ in range(2)]
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "services.cli", "align", str(raw), "--out",
                        str(Path(tmp) / "b.mcap")], capture_output=True, check=True)
        cli_s = time.perf_counter() - t0
        t_ref, n_msgs = reference_iteration_s(raw)
    print(f"messages: {n_msgs}; cycles found: {runs[0]['cycles']}")
    print(f"{'':28} {'read s':>7} {'align s':>8} {'write s':>8} {'total s':>8} {'x real time':>12}")
    for label, st in zip(("first pass after writing", "second pass (file cached)"), runs,
                         strict=True):
        total = st["read_s"] + st["align_s"] + st["write_s"]
        print(f"{label:28} {st['read_s']:7.2f} {st['align_s']:8.2f} {st['write_s']:8.2f} "
              f"{total:8.2f} {span_s / total:11.0f}x  "
              f"({'PASS' if span_s / total >= TARGET_X else 'MISS'} vs >= {TARGET_X:.0f}x)")
    print(f"read: {runs[0]['read_s'] / n_msgs * 1e6:.2f} / {runs[1]['read_s'] / n_msgs * 1e6:.2f} "
          f"µs per message")
    print(f"pbdlab align as a command (third pass, interpreter start-up included): {cli_s:.2f} s "
          f"-> {span_s / cli_s:.0f}x real time")
    best = min(st["read_s"] + st["align_s"] + st["write_s"] for st in runs)
    print(f"baseline: reference mcap reader just iterating the file: {t_ref:.2f} s "
          f"({span_s / t_ref:.0f}x real time); pbdlab read+align+write / that = "
          f"{best / t_ref:.2f}")


def _measure_child(raw: Path, out: Path) -> dict[str, float]:
    child = subprocess.run([sys.executable, "-m", "bench.align_speed", "--measure", str(raw),
                            str(out)], capture_output=True, text=True, check=True)
    result: dict[str, float] = json.loads(child.stdout.strip().splitlines()[-1])
    return result


if __name__ == "__main__":
    main()
