"""Raw recording → Rerun: every message decoded, the .rrd valid and holding the input's numbers."""

from __future__ import annotations

import json
import os
import select
import signal
import subprocess
import sys
import textwrap
import time
import urllib.request
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer
from rerun.chunk import RrdReader

from dashboards.raw import TORQUE_Z, blueprint
from dashboards.view import ViewError, mcap_to_rrd, read_recording
from schemas import (
    ForceTorque,
    FrameTransform,
    SessionEvent,
    SkeletonFrame,
    TactileFrame,
    file_descriptor_set,
    stamp_to_timestamp,
)
from services.transport import free_port

RERUN = Path(sys.executable).with_name("rerun")
RIG = "bench1"
HOST_T0_NS = 1_760_000_000_000_000_000  # host clock at the start, unix ns
# Each device stamps on its own clock (time since its boot); the offsets differ by seconds.
DEVICE_OFFSET_NS = {"ft": 3_200_000_000, "mocap": 51_000_000_000, "tactile": 1_700_000_000,
                    "kinect": 400_000_000}
N_PATCHES = 36
N_JOINTS = 25
N_QUARANTINED = 3


@dataclass
class Fixture:
    """What the synthetic recording holds, for the assertions."""

    path: Path
    ft_receive_ns: np.ndarray
    force_z: np.ndarray
    torque_z: np.ndarray
    tactile_sum_n: np.ndarray
    cap_angle_rad: np.ndarray
    counts: dict[str, int]
    first_receive_ns: int


def write_raw_recording(path: Path, *, seed: int = 7, duration_s: float = 3.0,
                        chunk_size: int = 1 << 20) -> Fixture:
    """A few seconds of a bottle-cap demonstration in the raw recording layout."""
    rng = np.random.default_rng(seed)
    counts: dict[str, int] = {}
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD, chunk_size=chunk_size)
        w.start(profile="", library="pbdlab-test")

        def channel(key: str, cls: type, metadata: dict[str, str] | None = None) -> int:
            schema = w.register_schema(cls.DESCRIPTOR.full_name, "protobuf",
                                       file_descriptor_set(cls))
            return w.register_channel(f"pbd/{RIG}/{key}", "protobuf", schema, metadata or {})

        last_receive: dict[int, int] = {}
        first_receive = [2**63]

        pending: list[tuple[int, int, int, int, bytes]] = []

        def add(ch: int, log_time: int, data: bytes, seq: int, publish_time: int) -> None:
            first_receive[0] = min(first_receive[0], log_time)
            pending.append((log_time, ch, seq, publish_time, data))

        def put(ch: int, key: str, device: str, t_s: float, seq: int, data: bytes) -> int:
            # Latency jitters, but one stream arrives in order.
            latency_ns = int(rng.uniform(0.2e6, 3e6))
            receive_ns = max(HOST_T0_NS + int(t_s * 1e9) + latency_ns, last_receive.get(ch, 0) + 1)
            last_receive[ch] = receive_ns
            add(ch, receive_ns, data, seq, int(t_s * 1e9) + DEVICE_OFFSET_NS[device])
            counts[f"pbd/{RIG}/{key}"] = counts.get(f"pbd/{RIG}/{key}", 0) + 1
            return receive_ns

        # Force-torque, 1 kHz: three taps on the cap (Fz pulses), then an opening twist (Tz).
        ft = channel("ft/wrench", ForceTorque)
        t_ft = np.arange(0.0, duration_s, 1e-3)
        fz = sum(15.0 * np.exp(-0.5 * ((t_ft - c) / 0.02) ** 2) for c in (0.4, 0.8, 1.2))
        fz = fz + rng.normal(0.0, 0.05, t_ft.size)
        tz = np.where(t_ft > 1.8, 0.9 * np.sin(np.pi * (t_ft - 1.8) / 1.2) ** 2, 0.0)
        tz = tz + rng.normal(0.0, 0.005, t_ft.size)
        ft_receive = []
        for i, t in enumerate(t_ft):
            stamp = int(t * 1e9) + DEVICE_OFFSET_NS["ft"]
            msg = ForceTorque(stamp_ns=stamp, seq=i, force_x=0.1, force_y=-0.2,
                              force_z=fz[i], torque_x=0.0, torque_y=0.01, torque_z=tz[i])
            ft_receive.append(put(ft, "ft/wrench", "ft", t, i, msg.SerializeToString()))

        # Mocap, 120 Hz: the cap turns about z; the hand follows a little above it.
        t_mc = np.arange(0.0, duration_s, 1 / 120)
        angle = np.where(t_mc > 1.8, (t_mc - 1.8) * np.pi / 1.2, 0.0)
        for body in ("cap", "hand"):
            ch = channel(f"mocap/{body}", FrameTransform)
            for i, t in enumerate(t_mc):
                m = FrameTransform(parent_frame_id="mocap_world", child_frame_id=body)
                stamp_to_timestamp(int(t * 1e9) + DEVICE_OFFSET_NS["mocap"], m.timestamp)
                m.translation.x, m.translation.y = 0.5, 0.0
                m.translation.z = 0.80 if body == "cap" else 0.86
                half = angle[i] / 2
                m.rotation.z, m.rotation.w = np.sin(half), np.cos(half)
                put(ch, f"mocap/{body}", "mocap", t, i, m.SerializeToString())

        # Tactile glove, ~100 Hz with jitter; grip rises while the cap turns.
        areas = rng.uniform(20.0, 60.0, N_PATCHES)
        names = [f"patch_{i:02d}" for i in range(N_PATCHES)]
        patches = {"patch_names": json.dumps(names), "patch_area_mm2": json.dumps(areas.tolist())}
        ch = channel("tactile/glove", TactileFrame, patches)
        t_tac = np.cumsum(rng.uniform(0.008, 0.012, int(duration_s * 100)))
        t_tac = t_tac[t_tac < duration_s]
        sums = []
        for i, t in enumerate(t_tac):
            p = np.float32(rng.uniform(0.0, 5.0, N_PATCHES) * (1.0 + (t > 1.8) * 4.0))
            m = TactileFrame(stamp_ns=int(t * 1e9) + DEVICE_OFFSET_NS["tactile"], seq=i,
                             pressure_kpa=p.tolist())
            sums.append(float(p.astype(np.float64) @ areas) * 1e-3)
            put(ch, "tactile/glove", "tactile", t, i, m.SerializeToString())

        # Kinect skeleton, 30 Hz; the last joints are not tracked.
        joints = [f"joint_{i}" for i in range(N_JOINTS)]
        ch = channel("kinect/skeleton", SkeletonFrame, {"joint_names": json.dumps(joints)})
        for i, t in enumerate(np.arange(0.0, duration_s, 1 / 30)):
            m = SkeletonFrame(stamp_ns=int(t * 1e9) + DEVICE_OFFSET_NS["kinect"], seq=i, body_id=1)
            for j in range(N_JOINTS):
                m.joints.add(x=0.01 * j, y=0.5 + 0.02 * j, z=2.0, state=2 if j < 20 else 0)
            put(ch, "kinect/skeleton", "kinect", t, i, m.SerializeToString())

        # Session events on the host clock.
        ch = channel("session", SessionEvent)
        for i, (t, kind) in enumerate(((0.0, SessionEvent.START), (duration_s, SessionEvent.STOP))):
            m = SessionEvent(stamp_ns=HOST_T0_NS + int(t * 1e9), seq=i, kind=kind, rig=RIG,
                             setup="b3c2", trial=1, session_id="b3c2_t1")
            add(ch, HOST_T0_NS + int(t * 1e9) + 1, m.SerializeToString(), i,
                HOST_T0_NS + int(t * 1e9))
        counts[f"pbd/{RIG}/session"] = 2

        # Payloads the recorder could not file: schema-less, kept raw.
        bad = w.register_channel(f"quarantine/pbd/{RIG}/ft/wrench", "application/octet-stream", 0)
        for i in range(N_QUARANTINED):
            add(bad, HOST_T0_NS + int(2e9) + i, b"\xff\x00garbage", i, 0)

        # The recorder files messages as they arrive: streams interleave in the file.
        for log_time, ch, seq, publish_time, data in sorted(pending, key=lambda m: m[0]):
            w.add_message(ch, log_time=log_time, data=data, sequence=seq,
                          publish_time=publish_time)
        w.add_metadata("session", {"rig": RIG, "setup": "b3c2", "trial": "1",
                                   "session_id": "b3c2_t1"})
        w.add_metadata("device/ft", {"model": "sim", "rate_hz": "1000"})
        w.add_metadata("recording_stats", {"messages": str(sum(counts.values()))})
        w.finish()
    return Fixture(path=path, ft_receive_ns=np.array(ft_receive, dtype=np.int64), force_z=fz,
                   torque_z=tz, tactile_sum_n=np.array(sums), cap_angle_rad=angle, counts=counts,
                   first_receive_ns=first_receive[0])


@pytest.fixture
def raw(tmp_path: Path) -> Fixture:
    return write_raw_recording(tmp_path / "b3c2_t1.mcap")


def run_rerun(*args: str, cwd: Path, timeout_s: float = 300) -> subprocess.CompletedProcess[str]:
    """The bundled rerun CLI in its own session; the whole group is ended afterwards.

    The CLI is a Python wrapper around a binary, so ending the wrapper alone can leave the
    binary running. Analytics are turned off in a private config home, not the user's.
    """
    env = {**os.environ, "XDG_CONFIG_HOME": str(cwd / "xdg-config"),
           "XDG_DATA_HOME": str(cwd / "xdg-data"), "XDG_CACHE_HOME": str(cwd / "xdg-cache")}
    proc = subprocess.Popen([str(RERUN), *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout_s)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


@pytest.fixture
def rerun_cli(tmp_path: Path):
    """Run the rerun CLI with analytics disabled for this test's private config."""
    run_rerun("analytics", "disable", cwd=tmp_path)

    def run(*args: str) -> subprocess.CompletedProcess[str]:
        return run_rerun(*args, cwd=tmp_path)

    return run


def rrd_scalars(path: Path, entity: str) -> tuple[np.ndarray, np.ndarray]:
    """(receive_time ns, value) of a scalar series in an .rrd, sorted by time."""
    times, values = [], []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        times.append(batch.column("receive_time").cast("int64").to_numpy())
        values.append(np.concatenate(batch.column("Scalars:scalars").to_numpy(zero_copy_only=False)))
    t, v = np.concatenate(times), np.concatenate(values)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def test_every_message_is_decoded_and_quarantine_counted(raw: Fixture) -> None:
    data = read_recording(raw.path)

    assert data.rig == RIG
    assert data.messages == raw.counts
    assert data.skipped == {f"quarantine/pbd/{RIG}/ft/wrench": N_QUARANTINED}
    assert not data.truncated
    np.testing.assert_array_equal(data.wrench.torque_nm[:, 2], raw.torque_z)
    np.testing.assert_array_equal(data.wrench.force_n[:, 2], raw.force_z)
    np.testing.assert_array_equal(data.wrench.receive_ns, raw.ft_receive_ns)
    assert data.wrench.seq.tolist() == list(range(len(raw.torque_z)))


def test_tactile_sum_is_pressure_times_area_in_newtons(raw: Fixture) -> None:
    tactile = read_recording(raw.path).tactile

    assert tactile.pressure_kpa.shape[1] == N_PATCHES
    assert tactile.patch_names[0] == "patch_00"
    np.testing.assert_allclose(tactile.total_force_n(), raw.tactile_sum_n, rtol=1e-9)


def test_cap_rotation_and_skeleton_tracking_survive(raw: Fixture) -> None:
    data = read_recording(raw.path)

    cap = data.poses["cap"]
    assert (cap.parent_frame, cap.child_frame) == ("mocap_world", "cap")
    angle = 2 * np.arctan2(cap.rotation_xyzw[:, 2], cap.rotation_xyzw[:, 3])
    np.testing.assert_allclose(angle, raw.cap_angle_rad, atol=1e-12)
    assert set(data.poses) == {"cap", "hand"}
    assert data.skeleton.position_m.shape[1:] == (N_JOINTS, 3)
    assert (data.skeleton.state[:, :20] == 2).all() and (data.skeleton.state[:, 20:] == 0).all()
    assert data.events.kind == ("START", "STOP")


def test_timeline_zero_is_the_first_received_message(raw: Fixture) -> None:
    data = read_recording(raw.path)

    assert data.start_ns == raw.first_receive_ns
    assert 2.9 < data.duration_s < 3.1


def test_rrd_verifies_and_holds_the_input_torque(raw: Fixture, rerun_cli, tmp_path: Path) -> None:
    rrd = tmp_path / "b3c2_t1.rrd"

    summary = mcap_to_rrd(raw.path, rrd)

    assert summary.rrd_path == rrd and summary.messages == raw.counts
    verify = rerun_cli("rrd", "verify", str(rrd))
    assert verify.returncode == 0, verify.stderr
    assert "1 file verified without error" in verify.stdout + verify.stderr
    # The first-run analytics notice went to `rerun analytics disable`, not here.
    assert "Welcome to Rerun" not in verify.stdout + verify.stderr
    t_ns, torque = rrd_scalars(rrd, TORQUE_Z)
    np.testing.assert_array_equal(torque, raw.torque_z)
    np.testing.assert_array_equal(t_ns, raw.ft_receive_ns - raw.first_receive_ns)
    reader = RrdReader(rrd)
    assert [r.application_id for r in reader.recordings()] == ["pbdlab"]
    assert len(reader.blueprints()) == 1


def test_rrd_print_lists_every_entity(raw: Fixture, rerun_cli, tmp_path: Path) -> None:
    rrd = tmp_path / "out.rrd"
    mcap_to_rrd(raw.path, rrd)

    printed = rerun_cli("rrd", "print", str(rrd))

    assert printed.returncode == 0, printed.stderr
    for entity in ("/ft/torque_z", "/ft/force_z", "/tactile/sum", "/tactile/pressure_kpa",
                   "/mocap/cap", "/mocap/hand", "/kinect/skeleton", "/session"):
        assert entity in printed.stdout


def test_truncated_recording_keeps_the_chunks_before_the_tear(tmp_path: Path) -> None:
    whole = write_raw_recording(tmp_path / "whole.mcap", chunk_size=16 * 1024)
    torn = tmp_path / "torn.mcap"
    torn.write_bytes(whole.path.read_bytes()[: whole.path.stat().st_size * 2 // 3])

    data = read_recording(torn)

    assert data.truncated
    n = len(data.wrench.torque_nm)
    assert 0 < n < len(whole.torque_z)
    np.testing.assert_array_equal(data.wrench.torque_nm[:, 2], whole.torque_z[:n])


def test_missing_file_error_names_the_file(tmp_path: Path) -> None:
    missing = tmp_path / "nope.mcap"
    with pytest.raises(ViewError, match="nope.mcap"):
        mcap_to_rrd(missing, tmp_path / "x.rrd")
    assert not (tmp_path / "x.rrd").exists()


def test_non_mcap_error_names_the_file(tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n")
    with pytest.raises(ViewError, match="notes.mcap.*not an MCAP"):
        read_recording(text)


def test_recording_without_pbdlab_channels_is_refused(tmp_path: Path) -> None:
    other = tmp_path / "other.mcap"
    with other.open("wb") as f:
        w = Writer(f)
        w.start()
        ch = w.register_channel("/camera/info", "json", 0)
        w.add_message(ch, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    with pytest.raises(ViewError, match="other.mcap.*no pbdlab channels"):
        read_recording(other)


def write_wrench_channels(path: Path, topics_payloads: dict[str, list[bytes]]) -> None:
    """A file with ForceTorque channels holding the given payloads, 1 ms apart."""
    with path.open("wb") as f:
        w = Writer(f, compression=CompressionType.ZSTD)
        w.start()
        schema = w.register_schema("pbdlab.ForceTorque", "protobuf",
                                   file_descriptor_set(ForceTorque))
        for topic, payloads in topics_payloads.items():
            ch = w.register_channel(topic, "protobuf", schema)
            for i, data in enumerate(payloads):
                w.add_message(ch, log_time=HOST_T0_NS + i * 1_000_000, data=data, sequence=i,
                              publish_time=i)
        w.finish()


def test_payload_that_does_not_decode_is_skipped_and_counted(tmp_path: Path) -> None:
    good = [ForceTorque(seq=i, torque_z=0.1 * i).SerializeToString() for i in range(4)]
    path = tmp_path / "torn_payload.mcap"
    write_wrench_channels(path, {"pbd/bench1/ft/wrench": [*good[:2], b"\x0f\xff", *good[2:]]})

    data = read_recording(path)

    assert data.messages == {"pbd/bench1/ft/wrench": 4}
    assert data.skipped == {"pbd/bench1/ft/wrench": 1}
    np.testing.assert_array_equal(data.wrench.torque_nm[:, 2], [0.1 * i for i in range(4)])


def test_several_rigs_need_a_choice(tmp_path: Path) -> None:
    path = tmp_path / "two_rigs.mcap"
    one = [ForceTorque(torque_z=1.0).SerializeToString()]
    two = [ForceTorque(torque_z=2.0).SerializeToString()] * 2
    write_wrench_channels(path, {"pbd/bench1/ft/wrench": one, "pbd/bench2/ft/wrench": two})

    with pytest.raises(ViewError, match="two_rigs.mcap.*bench1, bench2"):
        read_recording(path)
    data = read_recording(path, rig="bench2")
    assert data.rig == "bench2" and data.wrench.torque_nm[:, 2].tolist() == [2.0, 2.0]
    assert data.skipped == {"pbd/bench1/ft/wrench": 1}


def rrd_views(path: Path) -> dict[str, tuple[str, str, list[str]]]:
    """Views of the .rrd's blueprint: view entity → (kind, origin, content queries)."""
    reader = RrdReader(path)
    fields: dict[str, dict[str, list]] = {}
    for chunk in reader.stream(store=reader.blueprints()[0]):
        if not chunk.entity_path.startswith("/view/"):
            continue
        view = chunk.entity_path.removesuffix("/ViewContents")
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if name.startswith(("ViewBlueprint:", "ViewContents:")):
                fields.setdefault(view, {})[name.split(":")[1]] = batch.column(name)[-1].as_py()
    return {
        view: (f["class_identifier"][0], f["space_origin"][0], f["query"])
        for view, f in fields.items()
    }


def test_rrd_embeds_the_bottle_blueprint(raw: Fixture, tmp_path: Path) -> None:
    rrd = tmp_path / "out.rrd"
    mcap_to_rrd(raw.path, rrd)

    views = sorted(rrd_views(rrd).values())

    plotted = [sorted(queries) for kind, _, queries in views if kind == "TimeSeries"]
    assert ["/ft/torque_z"] in plotted
    assert ["/ft/force_z", "/tactile/sum"] in plotted
    assert ["/tactile/sum"] in plotted
    assert ("3D", "/mocap", ["$origin/**"]) in views
    assert blueprint().time_panel.timeline == "receive_time"


def test_serve_without_display_hosts_the_web_viewer(raw: Fixture, tmp_path: Path) -> None:
    web_port, grpc_port = free_port(), free_port()
    script = textwrap.dedent(f"""
        import sys, time
        from dashboards.view import serve
        live = serve({str(raw.path)!r}, web_port={web_port}, grpc_port={grpc_port}, native=False)
        print(live.url, flush=True)
        time.sleep(600)
    """)
    env = {**os.environ, "RERUN_FLUSH_TICK_SECS": "0.05"}
    env.pop("DISPLAY", None)
    env.pop("WAYLAND_DISPLAY", None)
    proc = subprocess.Popen([sys.executable, "-c", script], cwd=Path(__file__).parents[1], env=env,
                            stdout=subprocess.PIPE, text=True, start_new_session=True)
    try:
        # A guard against a hang, not a timing requirement.
        ready, _, _ = select.select([proc.stdout], [], [], 600)
        assert ready, "serve printed no URL"
        url = proc.stdout.readline().strip()
        assert url == (f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A"
                       f"{grpc_port}%2Fproxy")
        page = fetch_when_up(f"http://127.0.0.1:{web_port}/", proc)
        assert b"<html" in page.lower()
    finally:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def fetch_when_up(url: str, proc: subprocess.Popen[str], attempts: int = 600) -> bytes:
    for _ in range(attempts):
        if proc.poll() is not None:
            pytest.fail(f"serve exited with {proc.returncode}")
        try:
            with urllib.request.urlopen(url, timeout=10) as response:
                return response.read()
        except OSError:
            time.sleep(0.1)
    pytest.fail(f"{url} never answered")
