"""The live view: the bus into Rerun through the file loggers, never in anyone's way.

Real parts only: zenoh on loopback, the rig, the recorder, Rerun's own sinks and binary."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
from collections import Counter
from pathlib import Path

import numpy as np
import psutil
from rerun.chunk import RrdReader

import schemas
from dashboards.live import DROPPED, LiveView, RerunTarget
from dashboards.live_viewer import rerun_binary
from dashboards.view import mcap_to_rrd
from recorder.capture import Capture, CaptureConfig
from services.app.recording import RecordRequest, record
from services.controller.node import RobotNode, RunSession
from services.sensors.rig import RigConfig, run_rig
from services.transport import TransportConfig, free_loopback_endpoint, free_port, open_session
from tests.conftest import Procs, call_cli, pbdlab_cmd
from tests.test_view import run_rerun

RAW_ENTITIES = {"/ft/torque_z", "/ft/force_z", "/tactile/pressure_kpa", "/tactile/sum",
                "/mocap/cap", "/mocap/hand", "/kinect/skeleton", "/session"}


def rows(path: Path) -> Counter[str]:
    """Rows per entity of an .rrd (static chunks left out)."""
    out: Counter[str] = Counter()
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            out[chunk.entity_path] += chunk.num_rows
    return out


def verified(path: Path, tmp_path: Path) -> bool:
    done = run_rerun("rrd", "verify", str(path), cwd=tmp_path, timeout_s=120)
    return done.returncode == 0 and "verified without error" in done.stdout + done.stderr


def listening(port: int) -> set[str]:
    """The addresses this machine listens on at ``port``."""
    return {c.laddr.ip for c in psutil.net_connections("tcp")
            if c.status == psutil.CONN_LISTEN and c.laddr.port == port}


def test_record_with_a_served_live_view_saves_every_raw_stream_as_the_file_view_shows_it(
        tmp_path: Path) -> None:
    """record --rerun serve --save: a demonstration at max speed; the recorder's file is
    complete, and the live .rrd holds each stream with as many rows as `pbdlab view` makes
    of that file, served on loopback only."""
    endpoint = free_loopback_endpoint()
    grpc, web = free_port(), free_port()
    target = RerunTarget(viewer="serve", port=grpc, web_port=web, save=tmp_path / "live.rrd")
    req = RecordRequest(out=tmp_path / "rec.mcap", until_stop=True,
                        transport=TransportConfig(listen=(endpoint,)), rerun=target)
    views: list[LiveView] = []
    done: dict[str, object] = {}
    recorder = threading.Thread(target=lambda: done.update(st=record(req, on_live=views.append)))
    recorder.start()
    with open_session(TransportConfig(connect=(endpoint,))) as peer:
        run_rig(peer, RigConfig(setup="b3c2", speed=0, wait_subscribers_s=30))
    recorder.join(60)
    assert not recorder.is_alive() and views, "the recorder did not finish"
    view = views[0]
    try:
        assert listening(grpc) == {"127.0.0.1"} and listening(web) == {"127.0.0.1"}
        import urllib.request

        with urllib.request.urlopen(f"http://127.0.0.1:{web}/", timeout=10) as page:
            assert page.status == 200
    finally:
        stats = view.close()
    assert done["st"].missing() == {}  # type: ignore[attr-defined]
    assert stats.dropped == 0 and stats.files == [tmp_path / "live.rrd"]
    assert verified(tmp_path / "live.rrd", tmp_path)
    mcap_to_rrd(tmp_path / "rec.mcap", tmp_path / "view.rrd")
    live, file_view = rows(tmp_path / "live.rrd"), rows(tmp_path / "view.rrd")
    assert RAW_ENTITIES <= set(file_view)
    assert {e: live[e] for e in file_view} == dict(file_view)
    assert live[DROPPED] > 0  # the count is shown, drain by drain


def _publish_run(session: object, rig: str, cycles: int, ticks: int) -> list[str]:
    """A robot run as the controller puts it on the bus: ``cycles`` turns of ``ticks`` ticks
    at 100 Hz with a pause between turns, two modules, the second dominant in even cycles."""
    names = ["m1", "m2"]
    node = RobotNode(session, RunSession(rig, "b1c5"), [f"j{i}" for i in range(7)], names)
    with node:
        time.sleep(0.3)
        t = 0.5
        for k in range(1, cycles + 1):
            for i in range(ticks):
                lam = [0.2, 0.8] if k % 2 == 0 else [0.9, 0.1]
                node.publish(t, state=schemas.RobotState(wrist_angle_rad=0.01 * i,
                                                         fingertip_force_n=[3.0, 3.0, 4.0]),
                             command=schemas.RobotCommand(), wrench=[0, 0, 0, 0, 0, 0.1 * k],
                             responsibilities=lam, dominant=int(np.argmax(lam)))
                t += 0.01
            t += 1.0  # release and reach
        time.sleep(0.3)
    return names


def test_a_robot_run_on_the_bus_is_shown_in_the_run_layout_cycle_by_cycle(
        hub: object, peer: object, tmp_path: Path) -> None:
    target = RerunTarget(viewer=None, save=tmp_path / "run.rrd")
    with LiveView(target) as view:
        view.subscribe(hub, "pbd/robot1/**")
        time.sleep(0.3)
        _publish_run(peer, "robot1", cycles=3, ticks=40)
        time.sleep(0.5)
    stats = view.stats()
    assert stats.recordings == ["b1c5_t1"] and stats.dropped == 0
    assert verified(tmp_path / "run.rrd", tmp_path)
    got = rows(tmp_path / "run.rrd")
    assert got["/cap_displacement"] == 120
    for k in (1, 2, 3):
        assert got[f"/torque/cycles/{k}"] == 40 and got[f"/grip_force/cycles/{k}"] == 40
        assert got[f"/responsibility/m1/cycle_{k}"] == 40
    assert got["/cycles"] == 3
    notes = [c.to_record_batch().column("TextLog:text").to_pylist()
             for c in RrdReader(tmp_path / "run.rrd").stream() if c.entity_path == "/cycles"]
    text = " ".join(str(n) for n in notes)
    assert "cycle 2: turned 0.39 rad, peak torque 0.20 N·m, dominant m2" in text


def test_a_full_ring_drops_the_oldest_and_counts_them(tmp_path: Path) -> None:
    """Nothing drains until close: 25 samples into a ring of 10 keep the newest 10."""
    target = RerunTarget(viewer=None, save=tmp_path / "ring.rrd")
    view = LiveView(target, ring_size=10, drain_interval_s=3600).start()
    view.offer("pbd/rig9/session", schemas.SessionEvent(kind=schemas.SessionEvent.START,
                                                        session_id="s1", rig="rig9"))
    for i in range(24):
        view.offer("pbd/rig9/ft/wrench", schemas.ForceTorque(stamp_ns=i, seq=i, torque_z=i))
    stats = view.close()
    assert (stats.received, stats.dropped) == (10, 15)
    assert stats.recordings == ["rig9 (joined mid-session)"]  # the START fell off the ring
    t, v = _scalars(tmp_path / "ring.rrd", "/ft/torque_z")
    assert v.tolist() == list(range(14, 24))
    _, dropped = _scalars(tmp_path / "ring.rrd", DROPPED)
    assert dropped.tolist() == [15.0]


def _scalars(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    values = [np.concatenate(c.to_record_batch().column("Scalars:scalars").to_numpy(
        zero_copy_only=False)) for c in RrdReader(path).stream()
        if c.entity_path == entity and not c.is_static]
    v = np.concatenate(values)
    return np.arange(len(v)), v


def _wait_line(proc: subprocess.Popen[str], needle: str, timeout_s: float = 60) -> str:
    """Read ``proc``'s stderr until a line holds ``needle``; what was read."""
    assert proc.stderr is not None
    seen, deadline = [], time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        if needle in line:
            return "".join(seen)
    raise AssertionError(f"no {needle!r} from {proc.args}: {''.join(seen)}")


def test_a_stalled_viewer_leaves_the_recording_complete_and_the_view_exits_cleanly(
        procs: Procs, tmp_path: Path) -> None:
    """`pbdlab live --rerun connect` to a real gRPC server that is stopped (SIGSTOP) for the
    whole demonstration at max speed, with a recorder on the same bus: the recorder has every
    sample, and SIGTERM ends the view (its flush to the stopped server bounded) with a valid
    .rrd and its drop count."""
    port = free_port()
    server = procs.start([rerun_binary(), "--serve-grpc", "--bind", "127.0.0.1", "--port",
                          str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while not listening(port) and time.monotonic() < deadline:
        time.sleep(0.1)
    os.kill(server.pid, signal.SIGSTOP)
    endpoint = free_loopback_endpoint()
    with open_session(TransportConfig(listen=(endpoint,))) as hub:
        live = procs.start(pbdlab_cmd("live", "--rerun", "connect",
                                      f"rerun+http://127.0.0.1:{port}/proxy", "--save",
                                      str(tmp_path / "stalled.rrd"), "--connect", endpoint),
                           stderr=subprocess.PIPE, text=True)
        _wait_line(live, "samples")  # its first status line: it is subscribed
        cap = Capture(hub, CaptureConfig(out=tmp_path / "rec.mcap", until_stop=True))
        cap.start()
        with open_session(TransportConfig(connect=(endpoint,))) as peer:
            run_rig(peer, RigConfig(setup="b3c2", speed=0, wait_subscribers_s=30))
        cap.wait()
        status = cap.close()
        assert status.missing() == {} and status.messages > 20_000
        time.sleep(1.0)
        t0 = time.monotonic()
        live.send_signal(signal.SIGTERM)
        _, err = live.communicate(timeout=60)
    took = time.monotonic() - t0
    os.kill(server.pid, signal.SIGCONT)
    assert live.returncode == 0, err
    assert took < 30, f"the view took {took:.1f} s to close"
    summary = [ln for ln in err.splitlines() if " samples received, " in ln]
    assert summary, err
    dropped = int(summary[0].split(" received, ")[1].split()[0])
    assert dropped >= 0
    assert verified(tmp_path / "stalled.rrd", tmp_path)
    assert rows(tmp_path / "stalled.rrd")["/ft/torque_z"] > 0


def test_pbdlab_live_ends_on_sigterm_with_a_valid_rrd_and_warns_off_loopback(
        procs: Procs, tmp_path: Path) -> None:
    endpoint = free_loopback_endpoint()
    out = tmp_path / "cli.rrd"
    live = procs.start(pbdlab_cmd("live", "--rerun", f"serve:{free_port()}", "--web-port", "0",
                                  "--bind", "0.0.0.0", "--save", str(out), "--listen",
                                  endpoint), stderr=subprocess.PIPE, text=True)
    head = _wait_line(live, "samples")
    assert "warning: the Rerun servers listen on 0.0.0.0, not loopback" in head
    with open_session(TransportConfig(connect=(endpoint,))) as peer:
        run_rig(peer, RigConfig(setup="box_small", speed=0, devices=("kinect",),
                                wait_subscribers_s=30))
    time.sleep(1.0)
    live.send_signal(signal.SIGTERM)
    _, err = live.communicate(timeout=60)
    assert live.returncode == 0, err
    assert verified(out, tmp_path)
    assert rows(out)["/kinect/skeleton"] > 100


def test_a_bad_viewer_is_one_line_and_exit_2() -> None:
    done = call_cli("live", "--rerun", "serve:http")
    assert done.returncode == 2
    assert done.stderr.strip() == ("pbdlab live: error: --rerun: serve: expected a port in "
                                   "[1, 65535], got 'http'")


def test_sensors_rig_with_rerun_saves_the_demonstration_it_plays(tmp_path: Path) -> None:
    """``--rerun``/``--save`` on a command: the rig's own session is watched in process and
    its demonstration lands in the raw layout's file, the Kinect skeleton frame by frame."""
    from services.sim import devices
    from services.sim.setups import make_demonstration
    from tests.conftest import run_cli

    out = tmp_path / "rig.rrd"
    res = run_cli("sensors", "rig", "--setup", "box_small", "--speed", "max", "--rerun", "none",
                  "--save", str(out), "--listen", free_loopback_endpoint(), timeout=300)
    assert res.returncode == 0, res.stderr
    assert verified(out, tmp_path)
    sent = devices.sample_device(make_demonstration("box_small", 1, 0), "kinect")
    assert rows(out)["/kinect/skeleton"] == len(sent.t_s)  # every frame the Kinect published


def test_serve_with_rerun_shows_each_control_session_in_the_run_layout(
        tmp_path: Path, procs: Procs) -> None:
    """``serve --rerun none --save``: a control session's ticks reach the run layout's file,
    which is whole once the service ends on SIGTERM."""
    import shutil

    from services.api.client import Client
    from tests.conftest import REPO, start_service

    models = tmp_path / "models"
    models.mkdir()
    shutil.copytree(REPO / "tests" / "data" / "regress" / "models" / "bottle", models / "bottle")
    out = tmp_path / "serve.rrd"
    url = start_service(procs, models, "--rerun", "none", "--save", str(out))
    service = procs.procs[-1]
    with Client(url) as client:
        sid = client.open_session("bottle")["id"]
        for i in range(30):
            client.step("bottle", sid, 0.01 * i, 0.3, 8.0)
        client.close_session("bottle", sid)
    time.sleep(1.0)  # the view drains every 100 ms
    service.send_signal(signal.SIGTERM)
    assert service.wait(timeout=60) == 0
    assert verified(out, tmp_path)
    entities = rows(out)
    assert entities["/torque/cycles/1"] == 30 and entities["/grip_force/cycles/1"] == 30
