"""Faults on the real parts: several rigs into one recorder, a device process killed and
started again mid-session, the recorder stopped and killed, the disk filling up."""

from __future__ import annotations

import json
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

from recorder.capture import Capture, CaptureConfig
from recorder.reading import read_recording
from recorder.recover import recover
from recorder.tap_search import channel_signals
from services.app.align import align_file
from services.sensors.rig import (
    DeviceNode,
    RigConfig,
    RigError,
    RigResult,
    demonstration,
    run_rig,
)
from services.sim import devices
from services.transport import TransportConfig, open_session
from tests.conftest import Procs, pbdlab_cmd

SETUP, TRIAL, SEED = "b3c1", 2, 7


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        return {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}


def _stats(path: Path) -> dict[str, object]:
    return {k: json.loads(v) if v[:1] in "[{" else v
            for k, v in _metadata(path)["recording_stats"].items()}


def _sequences(path: Path, topic: str) -> list[int]:
    with open(path, "rb") as f:
        return [m.sequence for _s, ch, m in make_reader(f).iter_messages(topics=[topic])]


def _in_thread(fn, *args, **kw) -> tuple[threading.Thread, list[object]]:
    box: list[object] = []

    def run() -> None:
        try:
            box.append(fn(*args, **kw))
        except BaseException as exc:  # noqa: BLE001 - handed to the test thread
            box.append(exc)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, box


def _result(thread: threading.Thread, box: list[object], timeout_s: float) -> object:
    thread.join(timeout_s)
    assert not thread.is_alive(), f"did not end within {timeout_s} s"
    if isinstance(box[0], BaseException):
        raise box[0]
    return box[0]


def test_several_rigs_into_one_recorder_account_for_each_session(hub, peer, tmp_path):
    # Three rigs at once, as `pbdlab sensors rig --rig loadN` would run them.
    out = tmp_path / "three.mcap"
    rigs = ("load1", "load2", "load3")
    with Capture(hub, CaptureConfig(out=out)):
        runs = [_in_thread(run_rig, peer, RigConfig(setup=SETUP, trial=TRIAL, seed=SEED,
                                                    speed=0, rig=rig, wait_subscribers_s=10))
                for rig in rigs]
        results = [_result(t, box, 120) for t, box in runs]
    assert all(isinstance(r, RigResult) for r in results)
    stats = _stats(out)
    published = {k: n for r in results for k, n in r.published.items()}
    assert stats["expected"] == published  # every rig's announcement, not the first's only
    assert stats["missing"] == {}
    sessions = stats["sessions"]
    assert sorted(s["rig"] for s in sessions) == list(rigs)
    for s in sessions:
        assert s["stopped"] and s["published"] == next(
            r.published for r in results if r.plan.rig == s["rig"])
    meta = _metadata(out)
    assert "device/ft" in meta  # the first rig's, where one-rig files keep it
    assert sum(f"device/{r}/ft" in meta for r in rigs) == len(rigs) - 1
    for rig in rigs:  # each rig's streams read with its own device records
        rec = read_recording(out, rig=rig)
        assert set(channel_signals(rec)) == {"ft", "mocap", "tactile", "kinect"}


def test_a_killed_device_rejoins_the_session_and_the_gap_is_named(hub, peer, procs, endpoint,
                                                                   tmp_path):
    out, rig, speed = tmp_path / "restarted.mcap", "kr", 2.0
    n_ft = len(devices.sample_device(demonstration(SETUP, TRIAL, SEED), "ft").seq)
    first = procs.start(pbdlab_cmd("sensors", "ft", "--rig", rig, "--connect", endpoint,
                                   "--sessions", "1"), stderr=subprocess.PIPE)
    cap = Capture(hub, CaptureConfig(out=out, until_stop=True, duration_s=300))
    cap.start()
    cfg = RigConfig(setup=SETUP, trial=TRIAL, seed=SEED, speed=speed, rig=rig,
                    devices=("mocap", "tactile", "kinect"), external=("ft",),
                    wait_subscribers_s=10, device_timeout_s=120)
    thread, box = _in_thread(run_rig, peer, cfg)
    key = f"pbd/{rig}/ft/wrench"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # a quarter of the session, taps long past
        if sum(s.messages for s in cap.status().streams if s.key == key) >= n_ft // 4:
            break
        time.sleep(0.02)
    killed_ns = time.time_ns()
    first.send_signal(signal.SIGKILL)
    first.wait()
    # Started again (in this process, so the test does not wait on an interpreter's start):
    # the same DeviceNode a `pbdlab sensors ft` runs, on a session of its own.
    with open_session(TransportConfig(connect=(endpoint,))) as again:
        node, played = _in_thread(DeviceNode(again, "ft", rig=rig).run, 1)
        result = _result(thread, box, 300)
        assert _result(node, played, 60) == 1
    final = cap.wait()
    cap.close()
    assert isinstance(result, RigResult) and final.elapsed_s < 300  # ended by its STOP
    seqs = _sequences(out, key)
    assert seqs[0] < n_ft // 4 < seqs[-1]  # both parts are in the file
    stream = next(s for s in _stats(out)["streams"] if s["key"] == key)
    span = max(stream["missing_spans"], key=lambda s: s["last_missing"] - s["first_missing"])
    # the outage is named: the missing sequence numbers, and the liveliness lost and regained
    assert span["after_unix_ns"] <= killed_ns <= span["before_unix_ns"]
    assert span["first_missing"] - 1 in seqs and span["last_missing"] + 1 in seqs
    assert not set(range(span["first_missing"], span["last_missing"] + 1)) & set(seqs)
    lost, regained = span["liveliness_lost_unix_ns"], span["liveliness_regained_unix_ns"]
    assert span["after_unix_ns"] <= lost < regained <= span["before_unix_ns"]
    # The aligner leaves the outage a gap, never filled in.
    aligned = align_file(out, tmp_path / "restarted.aligned.mcap")
    if aligned.error is not None:
        assert "\n" not in aligned.error
    else:
        gaps = [g for k, runs in aligned.report["gaps"].items() if k.startswith("wrench")
                for g in runs]
        outage = (span["last_missing"] - span["first_missing"]) / n_ft
        assert gaps and max(b - a for a, b in gaps) > 0.5 * outage * (
            demonstration(SETUP, TRIAL, SEED).duration_s)


def _recorder(procs: Procs, out: Path, endpoint: str, **kw: object) -> subprocess.Popen[bytes]:
    return procs.start(pbdlab_cmd("record", "--out", str(out), "--connect", endpoint,
                                  "--quiet"), stderr=subprocess.PIPE, **kw)


def _await_recorder(peer, n: int = 1, timeout_s: float = 60) -> None:
    from recorder.capture import recorders_filed

    deadline = time.monotonic() + timeout_s
    while len(recorders_filed(peer)) < n:
        assert time.monotonic() < deadline, "the recorder never came up"
        time.sleep(0.1)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_a_recorder_stopped_or_killed_at_the_rigs_real_rate(hub, peer, procs, endpoint,
                                                           tmp_path, sig):
    out, fixed = tmp_path / "rec.mcap", tmp_path / "fixed.mcap"
    rec = _recorder(procs, out, endpoint)
    _await_recorder(peer)
    stop = threading.Event()
    thread, box = _in_thread(run_rig, peer, RigConfig(setup=SETUP, trial=TRIAL, seed=SEED,
                                                      speed=1.0, rig="rt",
                                                      wait_subscribers_s=10), stop=stop)
    time.sleep(3.0)  # taps and a second of turning, at the real rate
    sent_ns = time.time_ns()
    rec.send_signal(sig)
    rec.wait(timeout=60)
    stop.set()
    _result(thread, box, 120)
    if sig == signal.SIGTERM:
        assert rec.returncode == 0, rec.stderr.read().decode() if rec.stderr else ""
        with open(out, "rb") as f:  # finished and indexed: the summary is there
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count > 0 and "recording_stats" in _metadata(out)
        return
    report = recover(out, fixed)
    assert report.messages > 0
    with open(fixed, "rb") as f:
        last_ns = max(m.log_time for _s, _c, m in make_reader(f).iter_messages())
    # the loss is bounded by the writer's flush interval (0.5 s); bench/faults.py measures it
    assert (sent_ns - last_ns) / 1e9 < 2.5


def test_a_full_disk_is_one_line_the_file_recoverable_the_devices_unaffected(
        hub, peer, procs, endpoint, tmp_path):
    small = tmp_path / "small"
    small.mkdir()
    mounted = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(small)],
                             capture_output=True, text=True)
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        full, fixed = small / "full.mcap", tmp_path / "fixed.mcap"
        rec = _recorder(procs, full, endpoint)
        _await_recorder(peer)
        cfg = RigConfig(setup=SETUP, trial=TRIAL, seed=SEED, speed=0, rig="full",
                        wait_subscribers_s=10, delivery_timeout_s=5)
        with Capture(hub, CaptureConfig(out=tmp_path / "whole.mcap")):
            # the rig ends its session, and says which recorder did not get all of it
            with pytest.raises(RigError, match="stopped answering"):
                run_rig(peer, cfg)
        published = dict(_stats(tmp_path / "whole.mcap")["sessions"][0]["published"])
        _, err = rec.communicate(timeout=60)
        errors = [ln for ln in err.decode().splitlines() if "error" in ln]
        assert rec.returncode == 2 and len(errors) == 1 and "Traceback" not in err.decode()
        assert str(full) in errors[0] and "No space left on device" in errors[0]
        report = recover(full, fixed)
        assert report.messages > 0
        seqs = _sequences(fixed, "pbd/full/ft/wrench")
        assert seqs == sorted(seqs)
        # the devices went on: the other recorder has every sample the rig published
        stats = _stats(tmp_path / "whole.mcap")
        assert stats["expected"] == published and stats["missing"] == {}
        assert "stopped answering" in stats["sessions"][0]["note"]
    finally:
        subprocess.run(["umount", "-l", str(small)], capture_output=True)


def test_a_link_cut_between_hosts_for_5_s_loses_nothing_after_it(tmp_path):
    from bench.netns import netns_pair, unusable_reason

    why = unusable_reason()
    if why is not None:
        pytest.skip(why)
    out, rig = tmp_path / "cut.mcap", "net"
    demo = demonstration(SETUP, TRIAL, SEED)
    with netns_pair() as net:  # the sensors on host a, the recorder on host b
        endpoint = f"tcp/{net.addr_b}:7447"
        rec = net.popen(net.b, pbdlab_cmd("record", "--out", str(out), "--listen", endpoint,
                                          "--until-stop", "--quiet"), stderr=subprocess.PIPE)
        rigp = net.popen(net.a, pbdlab_cmd(
            "sensors", "rig", "--setup", SETUP, "--trial", str(TRIAL), "--seed", str(SEED),
            "--speed", "1", "--rig", rig, "--connect", endpoint, "--wait-subscribers", "60"),
            stderr=subprocess.PIPE, stdout=subprocess.PIPE)
        assert rigp.stderr is not None
        for line in rigp.stderr:  # the rig says when its session starts
            if b"started" in line:
                break
        time.sleep(4.0)  # past the lead and the taps
        cut_ns = time.time_ns()
        net.cut()
        time.sleep(5.0)
        net.restore()
        restored_ns = time.time_ns()
        rig_out, rig_err = rigp.communicate(timeout=120)
        assert rigp.returncode == 0, rig_err.decode()
        _, err = rec.communicate(timeout=120)
        assert rec.returncode == 0, err.decode()  # ended by the STOP, across the cut
    # Nothing lost at all: the rig's publishers BLOCK through the outage (a link closes only
    # after services.transport's 9 s, not zenoh's 5 s) and catch up once it is back.
    stats = _stats(out)
    assert stats["missing"] == {} and json.loads(rig_out)["published"] == stats["expected"]
    for device, streams in (("ft", ["wrench"]), ("mocap", ["cap", "hand"]),
                            ("tactile", ["glove"]), ("kinect", ["skeleton"])):
        published = devices.sample_device(demo, device).seq.tolist()
        for stream in streams:
            assert _sequences(out, f"pbd/{rig}/{device}/{stream}") == published
    # the outage shows in the log times: a pause as long as the cut, then the catch-up
    with open(out, "rb") as f:
        log = sorted(m.log_time for _s, _c, m in make_reader(f).iter_messages(
            topics=[f"pbd/{rig}/ft/wrench"]))
    pause = max(b - a for a, b in zip(log, log[1:], strict=False))
    assert pause >= 0.5 * (restored_ns - cut_ns)


def test_a_rig_killed_mid_session_ends_record_until_stop_with_a_note(hub, procs, endpoint,
                                                                     tmp_path):
    out, rig = tmp_path / "orphan.mcap", "gone"
    cap = Capture(hub, CaptureConfig(out=out, until_stop=True, rig_gone_s=2.0,
                                     duration_s=300))
    cap.start()
    rigp = procs.start(pbdlab_cmd("sensors", "rig", "--setup", SETUP, "--trial", str(TRIAL),
                                  "--seed", str(SEED), "--speed", "1", "--rig", rig,
                                  "--connect", endpoint, "--wait-subscribers", "60"),
                       stderr=subprocess.PIPE, stdout=subprocess.DEVNULL)
    assert rigp.stderr is not None
    for line in rigp.stderr:
        if b"started" in line:
            break
    time.sleep(1.0)
    rigp.send_signal(signal.SIGKILL)
    rigp.wait()
    final = cap.wait()
    cap.close()
    assert final.elapsed_s < 300  # ended without a STOP
    (session,) = _stats(out)["sessions"]
    assert not session["stopped"] and "the rig left without a STOP" in session["note"]


def test_an_external_device_is_not_also_played_by_the_rig(peer):
    cfg = RigConfig(setup=SETUP, devices=("ft", "mocap"), external=("ft",))
    with pytest.raises(RigError, match="ft cannot run both here and in another process"):
        run_rig(peer, cfg)
