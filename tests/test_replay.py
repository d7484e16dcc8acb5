"""``pbdlab replay``: recordings back onto a real zenoh bus, into the real recorder.

Round trips compare the re-recorded file with the original message for message (payloads,
sequence numbers, device stamps, channel metadata, metadata records) and through
``pbdlab align``; foreign MCAP files, selections, the CLI end to end and bad input.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh
from mcap.writer import Writer

import schemas
from recorder.capture import Capture, CaptureConfig
from recorder.mcap_scan import scan_mcap
from services.app.align import align_file
from services.app.replay import ReplayRequest, replay, rerecord
from services.sensors.player import declare_publisher, wait_matching
from services.sensors.rig import RigConfig, run_rig
from services.transport import TransportConfig, free_loopback_endpoint, open_session
from tests.conftest import Procs, call_cli, pbdlab_cmd, record_trials, run_cli

# What only the recording process knows: when it ran, and its own counts.
PER_RECORDING = {"recorder", "recording_stats"}


@pytest.fixture(scope="module")
def bottle(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """b1c3 trial 1 through the rig at full speed (~25 000 messages, 2.6 MB)."""
    return record_trials(tmp_path_factory.mktemp("bottle"), ["b1c3"], [1])[0]


@pytest.fixture(scope="module")
def box(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """box_small through the rig at 4× real time: a recording with real timing (~1.5 s)."""
    path = tmp_path_factory.mktemp("box") / "box_small_t1.raw.mcap"
    endpoint = free_loopback_endpoint()
    with open_session(TransportConfig(listen=(endpoint,))) as hub, \
            open_session(TransportConfig(connect=(endpoint,))) as peer:
        with Capture(hub, CaptureConfig(out=path, until_stop=True)) as cap:
            run_rig(peer, RigConfig(setup="box_small", speed=4.0, devices=("kinect",),
                                    wait_subscribers_s=30, lead_s=0.2))
            cap.wait()
    return path


@pytest.fixture(scope="module")
def bottle_again(bottle: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The bottle trial replayed at max into a recorder."""
    out = tmp_path_factory.mktemp("again") / "b1c3_t1.raw.mcap"
    status = rerecord(bottle, out, speed=0.0)
    assert status.missing() == {} and status.messages > 20_000
    return out


def _channels(path: Path) -> dict[str, dict[str, Any]]:
    """Per topic: channel record, payloads, sequence numbers, publish and log times."""
    scan = scan_mcap(path.read_bytes())
    out = {}
    for cid, ch in scan.channels.items():
        m = scan.messages[cid]
        out[ch.topic] = {
            "metadata": ch.metadata, "encoding": ch.message_encoding,
            "schema": (ch.schema.name, ch.schema.data) if ch.schema else None,
            "payloads": [scan.data[o:o + n] for o, n in zip(m.offset.tolist(),
                                                          m.length.tolist(), strict=True)],
            "sequence": m.sequence.tolist(), "publish": m.publish_time.tolist(),
            "log": m.log_time.tolist(),
        }
    return out


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    return {m.name: dict(m.metadata) for m in scan_mcap(path.read_bytes()).metadata}


def _assert_same_recording(original: Path, again: Path) -> None:
    a, b = _channels(original), _channels(again)
    assert sorted(a) == sorted(b)
    for topic in a:
        for field in ("metadata", "encoding", "schema", "payloads", "sequence", "publish"):
            assert a[topic][field] == b[topic][field], f"{topic}: {field} differs"
    ma, mb = _metadata(original), _metadata(again)
    assert set(ma) - PER_RECORDING == set(mb) - PER_RECORDING
    for name in set(ma) - PER_RECORDING:
        assert ma[name] == mb[name], f"metadata record {name} differs"


def test_replay_at_speed_1_gives_the_same_recording_with_its_timing(box: Path,
                                                                    tmp_path: Path) -> None:
    again = tmp_path / "box.mcap"
    status = rerecord(box, again, speed=1.0)
    assert status.missing() == {} and status.expected
    _assert_same_recording(box, again)
    # Paced by log time: the replay takes at least the recorded span (no timing figure:
    # bench/replay_speed.py measures how close).
    log_a, log_b = (_channels(p)["pbd/bench1/kinect/skeleton"]["log"] for p in (box, again))
    assert log_b[-1] - log_b[0] >= 0.98 * (log_a[-1] - log_a[0]) > 0.5e9


def test_replay_at_max_gives_the_same_recording_message_for_message(
        bottle: Path, bottle_again: Path) -> None:
    _assert_same_recording(bottle, bottle_again)


def _assert_close(a: Any, b: Any, where: str = "report") -> None:
    if isinstance(a, dict):
        assert isinstance(b, dict) and sorted(a) == sorted(b), where
        for k in a:
            if k != "source":  # the file's path
                _assert_close(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _assert_close(x, y, f"{where}[{i}]")
    elif isinstance(a, (int, float)) and not isinstance(a, bool) and a is not None:
        assert isinstance(b, (int, float)), where
        assert (math.isnan(a) and math.isnan(b)) or abs(a - b) <= 1e-9, f"{where}: {a} != {b}"
    else:
        assert a == b, where


def test_alignment_of_the_replayed_recording_is_the_original_s(
        bottle: Path, bottle_again: Path, tmp_path: Path) -> None:
    first = align_file(bottle, tmp_path / "a.aligned.mcap")
    second = align_file(bottle_again, tmp_path / "b.aligned.mcap")
    assert first.error is None and second.error is None, (first.error, second.error)
    assert first.report and first.report["segments"]
    _assert_close(first.report, second.report)


def _replay_into_recorder(out: Path, req: dict[str, Any], *, until_stop: bool = True,
                          keys: str = "**") -> tuple[Any, Any, list[str]]:
    """``replay`` over a zenoh pair into a recorder; (replay result, recorder status, lines)."""
    endpoint = free_loopback_endpoint()
    lines: list[str] = []

    def progress(text: str, done: int | None = None, total: int | None = None) -> None:
        if done is None:
            lines.append(text)

    with open_session(TransportConfig(listen=(endpoint,))) as hub:
        cap = Capture(hub, CaptureConfig(out=out, keys=keys, until_stop=until_stop))
        cap.start()
        fired = threading.Event()
        watchdog = threading.Timer(60, lambda: (fired.set(), cap.stop()))
        watchdog.start()
        try:
            res = replay(ReplayRequest(**req, wait_subscribers_s=10,
                                       transport=TransportConfig(connect=(endpoint,))), progress)
            if not until_stop:
                cap.stop()
            cap.wait()
        finally:
            watchdog.cancel()
            status = cap.close()
    assert not fired.is_set(), "the recorder did not end by itself"
    return res, status, lines


def _foreign(path: Path) -> dict[str, list[tuple[int, int, bytes]]]:
    """An MCAP file from the reference writer, not pbdlab's: a json and a protobuf channel, a
    channel of an unknown encoding and one whose topic is no zenoh key."""
    sent: dict[str, list[tuple[int, int, bytes]]] = {}
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        js = w.register_schema(name="demo.Ab", encoding="jsonschema", data=b"{}")
        pb = w.register_schema(name="pbdlab.ForceTorque", encoding="protobuf",
                               data=schemas.file_descriptor_set(schemas.ForceTorque))
        ids = {"/a/b": w.register_channel("/a/b", "json", js),
               "/pb/wrench": w.register_channel("/pb/wrench", "protobuf", pb),
               "/x/raw": w.register_channel("/x/raw", "x-custom", 0),
               "/bad/*/topic": w.register_channel("/bad/*/topic", "json", 0)}
        for i in range(40):
            log = 1_700_000_000_000_000_000 + i * 1_000_000
            for topic, cid in ids.items():
                data = (schemas.ForceTorque(stamp_ns=log, seq=i, force_z=i).SerializeToString()
                        if topic == "/pb/wrench" else json.dumps({"i": i}).encode())
                # The json channel's first message has no device stamp (publish = log time).
                publish = log if (i == 0 and topic == "/a/b") else log - 5_000
                w.add_message(cid, log_time=log, data=data, publish_time=publish, sequence=i)
                sent.setdefault(topic, []).append((i, publish, data))
        w.finish()
    return sent


def test_foreign_mcap_plays_on_derived_keys_and_names_the_rest_in_one_line(
        tmp_path: Path) -> None:
    src, out = tmp_path / "foreign.mcap", tmp_path / "again.mcap"
    sent = _foreign(src)
    res, _, lines = _replay_into_recorder(out, {"file": src, "speed": 0.0,
                                                "remap": (("pb", "robot/pb"),)},
                                          until_stop=False)
    assert res.published == {"a/b": 40, "robot/pb/wrench": 40}
    [line] = [ln for ln in lines if "not replayed" in ln]
    assert "/x/raw" in line and "x-custom" in line and "/bad/*/topic" in line
    got = _channels(out)
    assert got["a/b"]["metadata"]["zenoh_encoding"] == "application/json;demo.Ab"
    assert got["robot/pb/wrench"]["metadata"]["zenoh_encoding"] == \
        "application/protobuf;pbdlab.ForceTorque"
    assert got["robot/pb/wrench"]["encoding"] == "protobuf"  # the recorder knows the schema
    for topic, key in (("/a/b", "a/b"), ("/pb/wrench", "robot/pb/wrench")):
        assert got[key]["payloads"] == [d for _, _, d in sent[topic]]
        assert got[key]["sequence"] == [s for s, _, _ in sent[topic]]
        assert got[key]["publish"][1:] == [p for _, p, _ in sent[topic]][1:]
    # Without a device stamp the message went without an attachment, as it was received.
    assert got["a/b"]["publish"][0] == got["a/b"]["log"][0]


def test_attachments_survive_a_64_bit_sequence_quarantine_and_no_attachment(
        hub: zenoh.Session, peer: zenoh.Session, tmp_path: Path) -> None:
    src, again = tmp_path / "odd.mcap", tmp_path / "again.mcap"
    big = 1 << 32
    with Capture(hub, CaptureConfig(out=src)) as cap:
        ft = declare_publisher(peer, "pbd/t/ft/wrench", schemas.ForceTorque)
        text = peer.declare_publisher("pbd/t/other/blob", encoding="text/plain",
                                      congestion_control=zenoh.CongestionControl.BLOCK)
        assert wait_matching([ft, text], 10)
        for s in range(big + 3, big + 23):
            payload = (b"\xff\xff not protobuf" if s == big + 10 else
                       schemas.ForceTorque(stamp_ns=s, seq=s).SerializeToString())
            ft.put(payload, attachment=schemas.pack_attachment(s, 5_000 + s))
            text.put(f"hello {s}".encode())
        deadline = time.monotonic() + 20
        while cap.status().messages + cap.status().quarantined < 40 and \
                time.monotonic() < deadline:
            time.sleep(0.02)
    rerecord(src, again)
    a, b = _channels(src), _channels(again)
    assert sorted(a) == sorted(b) == ["pbd/t/ft/wrench", "pbd/t/other/blob",
                                      "quarantine/pbd/t/ft/wrench"]
    for topic in a:
        assert a[topic]["payloads"] == b[topic]["payloads"], topic
        assert a[topic]["metadata"] == b[topic]["metadata"], topic
    assert b["pbd/t/ft/wrench"]["sequence"] == a["pbd/t/ft/wrench"]["sequence"]
    assert b["pbd/t/ft/wrench"]["publish"] == a["pbd/t/ft/wrench"]["publish"]
    # The recorder counted the replayed sequence numbers in 64 bits, as the originals.
    stats = [json.loads(_metadata(p)["recording_stats"]["streams"]) for p in (src, again)]
    firsts = [{s["key"]: s["first_seq"] for s in st} for st in stats]
    assert firsts[0]["pbd/t/ft/wrench"] == firsts[1]["pbd/t/ft/wrench"] == big + 3
    # Text that came without an attachment plays without one: stamped on receipt again.
    blob = b["pbd/t/other/blob"]
    assert blob["publish"] == blob["log"] and blob["sequence"] == [0] * 20


def test_a_window_of_some_keys_on_another_rig_is_a_whole_session(
        bottle: Path, tmp_path: Path) -> None:
    out = tmp_path / "part.mcap"
    res, status, _ = _replay_into_recorder(out, {
        "file": bottle, "speed": 0.0, "start_s": 0.2, "end_s": 0.6, "rig": "lab2",
        "keys": ("pbd/*/ft/**", "pbd/*/session"), "exclude": ("**/mocap/**",)})
    got = _channels(out)
    assert sorted(got) == ["pbd/lab2/ft/wrench", "pbd/lab2/session"]
    # The recorder ended by itself, with every sample the (rewritten) STOP announced.
    assert status.expected == {"pbd/lab2/ft/wrench": res.published["pbd/lab2/ft/wrench"]}
    assert status.missing() == {}
    original = _channels(bottle)["pbd/bench1/ft/wrench"]
    t0 = min(min(c["log"]) for c in _channels(bottle).values())
    inside = [p for p, t in zip(original["payloads"], original["log"], strict=True)
              if t0 + 0.2e9 <= t <= t0 + 0.6e9]
    assert got["pbd/lab2/ft/wrench"]["payloads"] == inside
    events = [schemas.SessionEvent.FromString(p) for p in got["pbd/lab2/session"]["payloads"]]
    assert events[0].kind == schemas.SessionEvent.START
    assert events[-1].kind == schemas.SessionEvent.STOP
    assert {e.rig for e in events} == {"lab2"}
    assert _metadata(out)["session"]["rig"] == "lab2"
    assert "device/ft" in _metadata(out) and "device/mocap" not in _metadata(out)


def test_a_file_cut_short_plays_up_to_its_tear(bottle: Path, tmp_path: Path) -> None:
    torn, out = tmp_path / "torn.mcap", tmp_path / "again.mcap"
    data = bottle.read_bytes()
    torn.write_bytes(data[: len(data) // 2])
    res, _, lines = _replay_into_recorder(out, {"file": torn, "speed": 0.0}, until_stop=False)
    assert any("unreadable near byte" in ln for ln in lines), lines
    original, got = _channels(bottle), _channels(out)
    assert 0 < res.messages < sum(len(c["payloads"]) for c in original.values())
    for topic, c in got.items():
        assert c["payloads"] == original[topic]["payloads"][: len(c["payloads"])], topic


def test_cli_replay_into_cli_record_ends_by_itself(box: Path, tmp_path: Path,
                                                  procs: Procs) -> None:
    endpoint, out = free_loopback_endpoint(), tmp_path / "cli.mcap"
    recorder = procs.start(pbdlab_cmd("record", "--out", str(out), "--until-stop", "--quiet",
                                      "--listen", endpoint),
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    res = run_cli("replay", str(box), "--connect", endpoint, "--wait-subscribers", "30",
                  "--speed", "max", timeout=120)
    assert res.returncode == 0, res.stderr
    assert "1 recorder(s) drained" in res.stderr and "pbd/bench1/kinect/skeleton" in res.stderr
    assert recorder.wait(timeout=60) == 0
    assert "every sample the publishers announced is in the file" in \
        recorder.stderr.read().decode()  # type: ignore[union-attr]
    _assert_same_recording(box, out)


def test_ctrl_c_stops_the_replay_cleanly_and_the_recorder_still_ends(
        bottle: Path, tmp_path: Path, procs: Procs) -> None:
    endpoint, out = free_loopback_endpoint(), tmp_path / "cut.mcap"
    recorder = procs.start(pbdlab_cmd("record", "--out", str(out), "--until-stop", "--quiet",
                                      "--listen", endpoint),
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    # The full-speed recording spans ~0.9 s: at 0.05× its replay takes ~18 s.
    player = procs.start(pbdlab_cmd("replay", str(bottle), "--connect", endpoint,
                                    "--wait-subscribers", "30", "--speed", "0.05"),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    assert player.stderr is not None
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(
        ln.decode() for ln in iter(player.stderr.readline, b"")), daemon=True)  # type: ignore[union-attr]
    reader.start()
    deadline = time.monotonic() + 60
    while not any(" msgs " in ln for ln in lines) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert any(" msgs " in ln for ln in lines), lines
    os.kill(player.pid, signal.SIGINT)
    assert player.wait(timeout=30) == 130
    reader.join(timeout=10)
    text = "".join(lines)
    assert "Traceback" not in text and "interrupted" in text
    assert recorder.wait(timeout=30) == 0  # the interrupted STOP ended it
    events = [schemas.SessionEvent.FromString(p)
              for p in _channels(out)["pbd/bench1/session"]["payloads"]]
    assert events[-1].kind == schemas.SessionEvent.STOP and events[-1].note == "interrupted"


@pytest.mark.parametrize(("args", "expected"), [
    (["{missing}"], "no such file"),
    (["{text}"], "not an MCAP file"),
    (["{bottle}", "--remap", "pbd/bench1"], "expected OLD=NEW"),
    (["{bottle}", "--remap", "pbd/*=x"], "is not a zenoh key"),
    (["{bottle}", "--keys", "nothing/**"], "no channel left to replay"),
    (["{bottle}", "--start", "3", "--end", "1"], "start_s 3 is after end_s 1"),
    (["{bottle}", "--start", "500"], "no message between 500 s"),
    (["{bottle}", "--keys", "a//b"], "is not a zenoh key expression"),
    (["{bottle}", "--speed", "fast"], "expected a number"),
], ids=["missing", "text", "remap-form", "remap-key", "empty", "window", "late", "keys",
        "speed"])
def test_bad_input_is_one_line_and_exit_2(args: list[str], expected: str, bottle: Path,
                                          tmp_path: Path) -> None:
    text = tmp_path / "notes.txt"
    text.write_text("not a recording\n")
    files = {"missing": tmp_path / "nope.mcap", "text": text, "bottle": bottle}
    argv = [a.format(**files) for a in args]
    res = call_cli("replay", *argv, "--wait-subscribers", "0",
                   "--connect", free_loopback_endpoint())
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and expected in lines[0], res.stderr
    assert "Traceback" not in res.stderr


def test_no_subscriber_is_one_line(box: Path) -> None:
    res = call_cli("replay", str(box), "--wait-subscribers", "0.5",
                   "--listen", free_loopback_endpoint())
    assert res.returncode == 2
    assert "no subscriber on any of the 2 keys" in res.stderr.strip().splitlines()[-1]


def test_selection_counts_match_the_schedule(box: Path) -> None:
    from services.replay import ReplayConfig, load, schedule

    sched = schedule(load(box), ReplayConfig(loop=1))
    counts = np.bincount(sched.stream, minlength=len(sched.streams))
    assert {st.key: int(n) for st, n in zip(sched.streams, counts, strict=True)} == {
        t: len(c["payloads"]) for t, c in _channels(box).items()}


def test_a_recorder_of_other_keys_does_not_hold_the_drain(tmp_path: Path) -> None:
    """Recorders say which keys they record; the drain handshake (rig and replay) waits only
    for those that record the published keys, so a recorder of another rig costs nothing (it
    once held a publisher until the delivery timeout)."""
    from recorder.delivery import await_filed, recorders_filed

    endpoint, key = free_loopback_endpoint(), "pbd/bench9/ft/wrench"
    with open_session(TransportConfig(listen=(endpoint,))) as hub, \
            open_session(TransportConfig(connect=(endpoint,))) as other, \
            open_session(TransportConfig(connect=(endpoint,))) as pub_session:
        mine = Capture(hub, CaptureConfig(out=tmp_path / "mine.mcap"))
        elsewhere = Capture(other, CaptureConfig(out=tmp_path / "other.mcap",
                                                 keys="pbd/another_rig/**"))
        mine.start()
        elsewhere.start()
        try:
            pub = declare_publisher(pub_session, key, schemas.ForceTorque)
            assert wait_matching([pub], 10)
            deadline = time.monotonic() + 30
            while len(baseline := recorders_filed(pub_session)) < 2:
                assert time.monotonic() < deadline, "both recorders' status never arrived"
                time.sleep(0.05)
            for i in range(200):
                pub.put(schemas.ForceTorque(seq=i, stamp_ns=i).SerializeToString(),
                        attachment=schemas.pack_attachment(i, i))
            assert sorted(f.keys for f in baseline.values()) == ["pbd/**", "pbd/another_rig/**"]
            assert [f.records(key) for f in sorted(baseline.values(), key=lambda f: f.keys or "")
                    ] == [True, False]
            await_filed(pub_session, baseline, {key: 200}, timeout_s=30)
            pub.undeclare()
        finally:
            status, other_status = mine.close(), elsewhere.close()
    assert status.messages == 200 and other_status.messages == 0
