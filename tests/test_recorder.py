"""The recorder against a real zenoh session and real MCAP files."""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader

import schemas
from recorder.capture import Capture, CaptureConfig
from recorder.errors import RecordingError
from recorder.recover import recover
from services.sensors.player import declare_publisher, wait_matching
from tests.conftest import Procs, pbdlab_cmd


def _wrench(seq: int) -> bytes:
    msg = schemas.ForceTorque(stamp_ns=1_000 + seq, seq=seq, torque_z=0.01 * seq)
    return msg.SerializeToString()


def _put(pub: zenoh.Publisher, seq: int, payload: bytes | None = None) -> None:
    pub.put(payload if payload is not None else _wrench(seq),
            attachment=schemas.pack_attachment(seq, 1_000 + seq))


def _read(path: Path) -> tuple[dict[str, list], dict[str, dict[str, str]]]:
    by_topic: dict[str, list] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for _schema, channel, message in reader.iter_messages():
            by_topic.setdefault(channel.topic, []).append((channel, message))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    return by_topic, meta


def _drain(cap: Capture, n: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while cap.status().messages + cap.status().quarantined < n and time.monotonic() < deadline:
        time.sleep(0.02)


def test_every_sample_is_written_unchanged_with_gaps_counted(hub, peer, tmp_path):
    out = tmp_path / "r.mcap"
    cap = Capture(hub, CaptureConfig(out=out))
    cap.start()
    pub = declare_publisher(peer, "pbd/t/ft/wrench", schemas.ForceTorque)
    assert wait_matching([pub], 10)
    sent = [s for s in range(5000) if s not in (100, 2000, 2001)]
    for s in sent:
        _put(pub, s)
    _drain(cap, len(sent))
    final = cap.close()
    topics, meta = _read(out)
    msgs = topics["pbd/t/ft/wrench"]
    assert [m.sequence for _, m in msgs] == sent
    assert msgs[7][1].data == _wrench(sent[7])
    assert msgs[7][1].publish_time == 1_000 + sent[7]
    assert msgs[0][0].message_encoding == "protobuf"
    stream = {s.key: s for s in final.streams}["pbd/t/ft/wrench"]
    assert stream.gaps == 3
    stats = json.loads(meta["recording_stats"]["streams"])
    assert stats[0]["gaps"] == 3 and stats[0]["messages"] == len(sent)


def test_malformed_payload_is_quarantined_and_recording_goes_on(hub, peer, tmp_path):
    out = tmp_path / "q.mcap"
    cap = Capture(hub, CaptureConfig(out=out))
    cap.start()
    pub = declare_publisher(peer, "pbd/t/ft/wrench", schemas.ForceTorque)
    assert wait_matching([pub], 10)
    _put(pub, 0)
    _put(pub, 1, b"\xff\xff\xff\xff not protobuf")
    for s in range(2, 50):
        _put(pub, s)
    _drain(cap, 50)
    final = cap.close()
    topics, _ = _read(out)
    assert len(topics["pbd/t/ft/wrench"]) == 49
    quarantine = topics["quarantine/pbd/t/ft/wrench"]
    assert [m.data for _, m in quarantine] == [b"\xff\xff\xff\xff not protobuf"]
    assert quarantine[0][0].metadata["key"] == "pbd/t/ft/wrench"
    assert final.quarantined == 1


def test_unknown_encoding_is_recorded_as_bytes(hub, peer, tmp_path):
    out = tmp_path / "u.mcap"
    cap = Capture(hub, CaptureConfig(out=out))
    cap.start()
    pub = peer.declare_publisher("pbd/t/other/blob", encoding="text/plain",
                                 congestion_control=zenoh.CongestionControl.BLOCK)
    assert wait_matching([pub], 10)
    for i in range(10):
        pub.put(f"hello {i}".encode())
    _drain(cap, 10)
    cap.close()
    topics, _ = _read(out)
    blob = topics["pbd/t/other/blob"]
    assert [m.data for _, m in blob] == [f"hello {i}".encode() for i in range(10)]
    assert blob[0][0].schema_id == 0
    assert blob[0][0].metadata["zenoh_encoding"] == "text/plain"


def test_unwritable_path_is_a_clear_error(hub, tmp_path):
    cap = Capture(hub, CaptureConfig(out=tmp_path / "missing-dir" / "r.mcap"))
    with pytest.raises(RecordingError, match="cannot write .*missing-dir/r.mcap"):
        cap.start()


def _record(procs: Procs, out: Path, endpoint: str, **kw: object) -> subprocess.Popen[bytes]:
    return procs.start(pbdlab_cmd("record", "--out", str(out), "--listen", endpoint, "--quiet"),
                       stderr=subprocess.PIPE, **kw)


def test_killed_recorder_loses_at_most_a_second_and_recover_restores_it(
        procs, endpoint, tmp_path):
    from services.transport import TransportConfig, open_session

    out, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    rec = _record(procs, out, endpoint)
    with open_session(TransportConfig(connect=(endpoint,))) as s:
        pub = declare_publisher(s, "pbd/t/ft/wrench", schemas.ForceTorque)
        assert wait_matching([pub], 30)
        sent_at: list[float] = []
        t_end = time.monotonic() + 3.0
        seq = 0
        while time.monotonic() < t_end:
            _put(pub, seq)
            sent_at.append(time.monotonic())
            seq += 1
            time.sleep(0.001)
        t_kill = time.monotonic()
        os.kill(rec.pid, signal.SIGKILL)
        rec.wait()
    with open(out, "rb") as f, pytest.raises(Exception):  # noqa: B017 - no footer: indexed read fails
        list(make_reader(f).iter_messages())
    report = recover(out, fixed)
    topics, meta = _read(fixed)
    got = [m.sequence for _, m in topics["pbd/t/ft/wrench"]]
    assert got == list(range(len(got)))  # a prefix, nothing reordered or duplicated
    lost_window = t_kill - sent_at[len(got) - 1] if got else float("inf")
    assert lost_window <= 1.5, f"lost the last {lost_window:.2f} s"
    assert report.messages == len(got) and "recovered" in meta


def test_full_disk_stops_with_clear_error_and_readable_file(procs, endpoint, tmp_path):
    from services.transport import TransportConfig, open_session

    out, fixed = tmp_path / "full.mcap", tmp_path / "fixed.mcap"
    limit = 300_000

    def small_disk() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    rec = _record(procs, out, endpoint, preexec_fn=small_disk)
    with open_session(TransportConfig(connect=(endpoint,))) as s:
        pub = declare_publisher(s, "pbd/t/tactile/glove", schemas.TactileFrame)
        assert wait_matching([pub], 30)
        seq = 0
        t_end = time.monotonic() + 30
        while rec.poll() is None and time.monotonic() < t_end:
            pub.put(schemas.TactileFrame(stamp_ns=seq, seq=seq,
                                         pressure_kpa=[float(seq % 97)] * 36).SerializeToString(),
                    attachment=schemas.pack_attachment(seq, seq))
            seq += 1
            if seq % 200 == 0:
                time.sleep(0.01)
    _, err = rec.communicate(timeout=30)
    assert rec.returncode == 2
    line = err.decode().strip().splitlines()[-1]
    assert "full.mcap" in line and "failed" in line and "Traceback" not in err.decode()
    report = recover(out, fixed)
    assert report.messages > 100
    topics, _ = _read(fixed)
    got = [m.sequence for _, m in topics["pbd/t/tactile/glove"]]
    assert got == list(range(len(got)))
