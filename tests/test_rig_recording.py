"""The rig publishes one demonstration over zenoh; the recorder keeps every sample of it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

import schemas
from recorder.capture import Capture, CaptureConfig
from recorder.reading import read_recording
from services.sensors.rig import RigConfig, RigError, run_rig
from services.sim import devices
from services.sim.bottle import demonstration as bottle
from services.sim.boxes.demonstration import make_box_demonstration
from tests.conftest import REPO, Procs, pbdlab_cmd

SETUP, TRIAL, SEED = "b3c1", 2, 7
RERUN = Path(sys.executable).with_name("rerun")


def _record_rig(hub, peer, out: Path, cfg: RigConfig):
    cap = Capture(hub, CaptureConfig(out=out, until_stop=True))
    cap.start()
    result = run_rig(peer, cfg)
    cap.wait()
    return result, cap.close()


def _messages(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for _s, ch, msg in make_reader(f).iter_messages():
            out.setdefault(ch.topic, []).append(msg)
    return out


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    with open(path, "rb") as f:
        return {m.name: m.metadata for m in make_reader(f).iter_metadata()}


@pytest.fixture(scope="module")
def demo():
    return bottle.make_bottle_demonstration(SETUP, TRIAL, SEED)


def _check_trial(path: Path, demo, anchor_ns: int) -> None:
    msgs = _messages(path)
    keys = {"ft": ["wrench"], "mocap": ["cap", "hand"], "tactile": ["glove"],
            "kinect": ["skeleton"]}
    for device, streams in keys.items():
        truth = devices.sample_device(demo, device)
        for stream in streams:
            got = msgs[f"pbd/bench1/{device}/{stream}"]
            assert [m.sequence for m in got] == truth.seq.tolist(), f"{device}/{stream}"
            assert [m.publish_time for m in got] == (truth.clock_ns + anchor_ns).tolist()
    wrench = np.array([[w.force_z, w.torque_z] for w in
                       (schemas.ForceTorque.FromString(m.data)
                        for m in msgs["pbd/bench1/ft/wrench"])])
    ft = devices.sample_device(demo, "ft").values["wrench"]
    np.testing.assert_array_equal(wrench, ft[:, [2, 5]])


def test_recorded_trial_holds_every_published_sample(hub, peer, tmp_path, demo):
    out = tmp_path / f"{SETUP}_t{TRIAL}.raw.mcap"
    result, final = _record_rig(hub, peer, out, RigConfig(setup=SETUP, trial=TRIAL, seed=SEED,
                                                          speed=0, wait_subscribers_s=10))
    assert final.missing() == {}
    assert final.expected == result.published
    _check_trial(out, demo, result.plan.anchor_unix_ns)
    gaps = {s.key: s.gaps for s in final.streams}
    for device in ("ft", "tactile", "kinect"):
        key = f"pbd/bench1/{device}/{devices.device_info(device)['streams'][0]}"
        assert gaps[key] == devices.sample_device(demo, device).dropped


def test_ground_truth_and_session_are_in_the_metadata(hub, peer, tmp_path, demo):
    out = tmp_path / "gt.mcap"
    result, _ = _record_rig(hub, peer, out, RigConfig(setup=SETUP, trial=TRIAL, seed=SEED,
                                                      speed=0, wait_subscribers_s=10))
    meta = _metadata(out)
    assert meta["session"]["session_id"] == f"{SETUP}_t{TRIAL}"
    truth = meta["sim_ground_truth"]
    assert json.loads(truth["tap_times_s"]) == pytest.approx(list(demo.tap_times_s))
    clocks = json.loads(truth["devices"])
    assert clocks["ft"]["offset_s"] == pytest.approx(devices.device_clock(demo, "ft").offset_s)
    assert json.loads(meta["device/tactile"]["patch_names"]) == list(bottle.PATCH_NAMES)
    glove = [ch for ch in _channels(out) if ch.topic == "pbd/bench1/tactile/glove"][0]
    assert len(json.loads(glove.metadata["patch_area_mm2"])) == 36


def _channels(path: Path):
    with open(path, "rb") as f:
        return list(make_reader(f).get_summary().channels.values())


def test_devices_in_separate_processes_produce_the_same_demonstration(
        hub, peer, endpoint, tmp_path, procs: Procs, demo):
    for device in ("ft", "mocap", "tactile", "kinect"):
        procs.start(pbdlab_cmd("sensors", device, "--sessions", "1", "--connect", endpoint),
                    stderr=subprocess.DEVNULL)
    out = tmp_path / "separate.mcap"
    cfg = RigConfig(setup=SETUP, trial=TRIAL, seed=SEED, speed=0, devices=(),
                    external=("ft", "mocap", "tactile", "kinect"), wait_subscribers_s=10,
                    device_timeout_s=90)
    result, final = _record_rig(hub, peer, out, cfg)
    assert final.missing() == {}
    assert sum(result.published.values()) > 20_000
    _check_trial(out, demo, result.plan.anchor_unix_ns)
    for p in procs.procs:
        assert p.wait(30) == 0


def test_missing_external_device_is_named(peer):
    cfg = RigConfig(setup=SETUP, devices=(), external=("kinect",), device_timeout_s=0.5)
    with pytest.raises(RigError, match="kinect not alive"):
        run_rig(peer, cfg)


def test_real_time_playback_is_paced(hub, peer, tmp_path):
    out = tmp_path / "rt.mcap"
    stop = threading.Event()
    cap = Capture(hub, CaptureConfig(out=out, duration_s=1.5))
    cap.start()
    t = threading.Thread(target=run_rig, args=(peer, RigConfig(setup="b1c3", speed=1.0)),
                         kwargs={"stop": stop})
    t.start()
    cap.wait()
    final = cap.close()
    stop.set()
    t.join(30)
    n = {s.key: s.messages for s in final.streams}.get("pbd/bench1/ft/wrench", 0)
    # 1.5 s of recording minus the 1 s start lead: roughly 0.5 s of 1 kHz, far from all 20 k
    assert 100 < n < 2_000


def _rerun(*args: str, home: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "XDG_CONFIG_HOME": str(home), "XDG_DATA_HOME": str(home)}
    subprocess.run([str(RERUN), "analytics", "disable"], env=env, capture_output=True,
                   timeout=120, start_new_session=True)
    return subprocess.run([str(RERUN), *args], env=env, capture_output=True, text=True,
                          timeout=300, start_new_session=True, cwd=REPO)


def test_recording_passes_rerun_check_and_converts_without_raw_fallback(
        hub, peer, tmp_path):
    out = tmp_path / "check.mcap"
    _record_rig(hub, peer, out, RigConfig(setup="b4c3", speed=0, wait_subscribers_s=10))
    check = _rerun("mcap", "check", str(out), home=tmp_path)
    assert check.returncode == 0, check.stdout + check.stderr
    assert "pbd/bench1/ft/wrench" in check.stdout
    rows = [ln for ln in check.stdout.splitlines() if "pbd/bench1/" in ln]
    assert rows and all(ln.split()[0] == "ok" for ln in rows), check.stdout
    rrd = tmp_path / "check.rrd"
    conv = _rerun("mcap", "convert", str(out), "-o", str(rrd), "--application-id", "pbdlab",
                  home=tmp_path)
    assert conv.returncode == 0, conv.stderr
    stats = _rerun("rrd", "stats", str(rrd), home=tmp_path)
    assert stats.returncode == 0, stats.stderr
    assert "McapMessage:data" not in stats.stdout  # Rerun's raw fallback
    for component in ("pbdlab.ForceTorque:message", "pbdlab.TactileFrame:message",
                      "pbdlab.SkeletonFrame:message", "Transform3D:quaternion"):
        assert component in stats.stdout


def test_session_channel_tells_the_protocol_in_order(hub, peer, tmp_path):
    out = tmp_path / "events.mcap"
    _record_rig(hub, peer, out, RigConfig(setup="b2c3", speed=0, wait_subscribers_s=10))
    events = [schemas.SessionEvent.FromString(m.data) for m in
              _messages(out)["pbd/bench1/session"]]
    kinds = [schemas.SessionEvent.Kind.Name(e.kind) for e in events]
    assert kinds == ["START", "TAP_PROTOCOL", *["DEVICE_DONE"] * 4, "STOP"]
    assert [e.seq for e in events] == list(range(7))
    assert all(e.session_id == "b2c3_t1" for e in events)


def test_a_box_session_is_played_by_the_kinect_process_alone(
        hub, peer, endpoint, tmp_path, procs: Procs):
    kinect = procs.start(pbdlab_cmd("sensors", "kinect", "--sessions", "1", "--connect",
                                    endpoint), stderr=subprocess.DEVNULL)
    ft = procs.start(pbdlab_cmd("sensors", "ft", "--sessions", "1", "--connect", endpoint),
                     stderr=subprocess.PIPE, text=True)
    assert ft.stderr is not None and "ready" in ft.stderr.readline()  # listening for STARTs
    out = tmp_path / "box.mcap"
    cfg = RigConfig(setup="box_big", trial=2, seed=SEED, speed=0, devices=(),
                    external=("kinect",), wait_subscribers_s=10, device_timeout_s=90)
    result, final = _record_rig(hub, peer, out, cfg)
    assert final.missing() == {}
    assert set(result.published) == {"pbd/bench1/kinect/skeleton"}
    rec = read_recording(out)
    assert rec.skeleton is not None and rec.wrench is None
    demo = make_box_demonstration("box_big", 2, SEED)
    assert abs(len(rec.skeleton.stamp_ns) - 30 * demo.duration_s) < 0.1 * 30 * demo.duration_s
    assert _metadata(out)["session"]["setup"] == "box_big"
    assert kinect.wait(30) == 0
    # the force-torque node heard the START and left the session to the Kinect
    ft.terminate()
    assert "not watched by ft" in ft.communicate(timeout=30)[1]
    with pytest.raises(RigError, match="watched only by kinect"):
        run_rig(peer, RigConfig(setup="box_big", devices=("ft",)))


def test_a_device_that_never_finishes_still_ends_the_session_naming_it(hub, peer, tmp_path):
    # An ft process that announced itself alive and then hung (its liveliness token stays,
    # no DONE comes): the rig gives up, and its STOP still ends `record --until-stop`.
    out = tmp_path / "hung.mcap"
    token = peer.liveliness().declare_token("pbd/bench1/@alive/ft")
    try:
        # the duration only bounds the test if the STOP never comes (the bug: it hung)
        cap = Capture(hub, CaptureConfig(out=out, until_stop=True, duration_s=120))
        cap.start()
        cfg = RigConfig(setup=SETUP, trial=TRIAL, seed=SEED, speed=0,
                        devices=("mocap", "tactile", "kinect"), external=("ft",),
                        wait_subscribers_s=10, device_timeout_s=1.0)
        with pytest.raises(RigError, match="ft did not finish"):
            run_rig(peer, cfg)
        final = cap.wait()
        cap.close()
        assert final.elapsed_s < 120  # ended by the STOP
    finally:
        token.undeclare()
    events = [schemas.SessionEvent.FromString(m.data)
              for m in _messages(out)["pbd/bench1/session"]]
    stop = events[-1]
    assert stop.kind == schemas.SessionEvent.STOP and "ft did not finish" in stop.note
    assert sum(stop.published.values()) > 0  # what the local devices published
    assert final.missing() == {}  # and all of it was filed
