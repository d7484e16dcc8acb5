"""read_recording on real MCAP files: the recorder's writer, mcap's reference writer, records
put together by hand, torn files. Every array must equal what protobuf's ``FromString`` makes
of the messages mcap's own reader finds, in receive-time order."""

from __future__ import annotations

import io
import json
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zstandard
from google.protobuf.message import DecodeError
from mcap.data_stream import RecordBuilder
from mcap.reader import NonSeekingReader
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

import schemas
from recorder.arrays import RecordingArrays
from recorder.mcap_writer import MAGIC, McapWriter
from recorder.raw import RawWriter, metadata_json
from recorder.reading import RecordingReadError, read_recording
from schemas import ForceTorque, FrameTransform, SessionEvent, SkeletonFrame, TactileFrame
from services.sensors.messages import prepare
from services.sim import devices
from services.sim.bottle import demonstration as bottle

RIG = "bench1"
T0_NS = 1_760_000_000_000_000_000  # host clock at the start, unix ns
N_PATCHES, N_JOINTS = 36, 11


# --- recordings ------------------------------------------------------------------------------


def _channel_metadata(key: str) -> dict[str, str]:
    device = key.split("/")[2]
    if device not in devices.DEVICES:
        return {}
    return metadata_json({k: v for k, v in devices.device_info(device).items() if k != "streams"})


def simulated_rows(seconds: float) -> list[tuple[int, str, type, bytes, int, int]]:
    """The first ``seconds`` of a simulated demonstration, as the rig publishes it: (receive
    ns, key, class, payload, seq, stamp ns), sorted by receive time."""
    demo = bottle.make_bottle_demonstration("b3c2", 1, 7)
    rng = np.random.default_rng(7)
    rows: list[tuple[int, str, type, bytes, int, int]] = []
    for device in devices.DEVICES:
        s = devices.sample_device(demo, device)
        keep = s.t_s < seconds
        values = {k: v[keep] for k, v in s.values.items()}
        for ps in prepare(device, s.t_s[keep], s.seq[keep], s.clock_ns[keep], values, T0_NS):
            receive = T0_NS + (ps.t_s * 1e9).astype(np.int64)
            receive += rng.integers(200_000, 3_000_000, len(ps))
            rows += zip(receive.tolist(), [ps.key(RIG)] * len(ps), [ps.cls] * len(ps),
                        ps.payloads, ps.seq.tolist(), ps.stamp_ns.tolist(), strict=True)
    start = SessionEvent(stamp_ns=T0_NS, kind=SessionEvent.START, rig=RIG, session_id="b3c2_t1")
    rows.append((T0_NS + 1, f"pbd/{RIG}/session", SessionEvent, start.SerializeToString(), 0,
                 T0_NS))
    return sorted(rows, key=lambda r: r[0])


def write_raw(path: Path, rows: list[tuple[int, str, type, bytes, int, int]],
              chunk_size: int = 16 * 1024) -> Path:
    """A recording as the recorder writes it (recorder.raw.RawWriter)."""
    with path.open("wb") as f:
        w = RawWriter(f, chunk_size=chunk_size, channel_metadata=_channel_metadata)
        w.add_metadata("session", {"rig": RIG, "setup": "b3c2"})
        for receive_ns, key, cls, payload, seq, stamp in rows:
            w.write_to(w.channel(key, schemas.encoding_for(cls)), payload, receive_ns, seq, stamp)
        w.finish()
    return path


@pytest.fixture(scope="module")
def sim_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_raw(tmp_path_factory.mktemp("sim") / "b3c2_t1.raw.mcap", simulated_rows(2.0))


def _ft(i: int, **fields: float) -> bytes:
    values = {"force_x": 0.5 + i, "force_y": -1.25, "force_z": 3.0 + 0.001 * i,
              "torque_x": 0.01, "torque_y": -0.02, "torque_z": 0.1 * i + 0.05}
    values.update(fields)
    return ForceTorque(stamp_ns=T0_NS + i, seq=i, **values).SerializeToString()


def _pose(i: int, child: str = "cap", nanos: int | None = None, qx: float = 0.1) -> bytes:
    m = FrameTransform(parent_frame_id="mocap_wörld", child_frame_id=child)
    schemas.stamp_to_timestamp(T0_NS + 8_333_333 * i, m.timestamp)
    if nanos is not None:
        m.timestamp.nanos = nanos
    m.translation.x, m.translation.y, m.translation.z = 0.5 + 1e-3 * i, -0.25, 0.8
    m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w = qx, 0.2, 0.3, 0.9
    return m.SerializeToString()


def _tactile(i: int, n: int = N_PATCHES, seq: int | None = None) -> bytes:
    p = np.float32(np.linspace(0.0, 5.0, n) + 0.1 * i)
    return TactileFrame(stamp_ns=T0_NS + i, seq=i if seq is None else seq,
                        pressure_kpa=p.tolist()).SerializeToString()


def _skeleton(i: int, n: int = N_JOINTS, body_id: int = 1, x0: float = 0.3,
              states: tuple[int, ...] = (2,)) -> bytes:
    m = SkeletonFrame(stamp_ns=T0_NS + i, seq=i, body_id=body_id)
    for j in range(n):
        m.joints.add(x=x0 if j == 0 else 0.01 * j + 0.1, y=0.5 + 0.02 * j, z=2.0 + 1e-3 * i,
                     state=states[j % len(states)])
    return m.SerializeToString()


def _unknown_field(data: bytes) -> bytes:
    return data + b"\x78\x2a"  # field 15, varint 42: protobuf keeps it aside


def _long_stamp(i: int, tenth: int) -> bytes:
    """A wrench whose stamp varint has 10 bytes, or 11 when ``tenth`` continues (the seq tag
    then ends the varint, and protobuf refuses it)."""
    return b"\x08" + bytes([0xFB, *[0xFF] * 8, tenth]) + _ft(i)[10:]


def _skeleton_bytes(i: int, joints: list[bytes]) -> bytes:
    head = SkeletonFrame(stamp_ns=T0_NS + i, seq=i, body_id=1).SerializeToString()
    return head + b"".join(b"\x22" + bytes([len(j)]) + j for j in joints)


def _joint(state: int = 2) -> bytes:
    return SkeletonFrame.Joint(x=0.1, y=0.2, z=0.3, state=state).SerializeToString()


def edge_payloads() -> dict[str, list[bytes]]:
    """Per key, payloads in the usual layout and ones that are not (zero-valued fields left
    out, 10-byte varints, fields repeated or out of order, unknown fields, garbage)."""
    reordered = ForceTorque(seq=46).SerializeToString() + ForceTorque(  # seq before stamp
        stamp_ns=T0_NS, force_x=1.0, force_y=2.0, force_z=3.0, torque_x=4.0, torque_y=5.0,
        torque_z=6.0).SerializeToString()
    bad_utf8 = _pose(3).replace("mocap_wörld".encode(), b"\xff" * len("mocap_wörld".encode()))
    unpacked = b"".join(b"\x1d" + np.float32(v).tobytes() for v in np.linspace(1, 2, 36))
    return {
        "ft/wrench": [
            *(_ft(i) for i in range(40)),
            _ft(40, force_x=0.0), _ft(41, torque_z=0.0),
            ForceTorque(stamp_ns=-123_456_789, seq=2**64 - 1, force_x=1.0, force_y=2.0,
                        force_z=3.0, torque_x=4.0, torque_y=5.0, torque_z=6.0).SerializeToString(),
            ForceTorque(stamp_ns=0, seq=43, force_x=1.0, force_y=2.0, force_z=3.0, torque_x=4.0,
                        torque_y=5.0, torque_z=6.0).SerializeToString(),
            _ft(44) + ForceTorque(torque_z=9.0).SerializeToString(),  # a field repeated
            _unknown_field(_ft(45)), reordered, b"", b"\x0f\xff garbage", b"\x08\x80",
            *(_ft(i) for i in range(47, 60)),
            _ft(60, force_x=0.0) + b"\x49" + np.float64(7.0).tobytes(),  # unknown fixed64
            _long_stamp(61, 0x7F), _long_stamp(62, 0x81),  # 10 bytes: low 64 bits; 11 bytes
        ],
        "mocap/cap": [
            *(_pose(i) for i in range(20)), _pose(20, nanos=0), _pose(21, qx=0.0),
            _pose(22, child="lid"), bad_utf8, _unknown_field(_pose(24)),
            *(_pose(i) for i in range(25, 40)),
        ],
        "mocap/hand": [_pose(0, child="hand", qx=0.0), *(_pose(i, child="hand")
                                                           for i in range(1, 10))],
        # frame ids that protobuf refuses, the same in every message
        "mocap/lid": [_pose(i).replace(b"cap", b"\xffap") for i in range(8)],
        # a second timestamp between the frame ids: protobuf merges it into the first
        "mocap/tool": [_pose(i).replace(b"\x1a\x03cap", b"\x0a\x02\x08\x07\x1a\x03cap")
                       for i in range(8)],
        "tactile/glove": [
            *(_tactile(i) for i in range(1, 20)), _tactile(20, seq=0),
            _tactile(21, n=35), TactileFrame(stamp_ns=T0_NS, seq=22).SerializeToString(),
            b"\x08\x05\x10\x16" + unpacked, *(_tactile(i) for i in range(23, 30)),
            _tactile(30) + TactileFrame(pressure_kpa=[1.0]).SerializeToString(),  # 37 patches
        ],
        "kinect/skeleton": [
            *(_skeleton(i) for i in range(10)), _skeleton(10, body_id=0),
            _skeleton(11, x0=0.0), _skeleton(12, states=(2, 0, 1)), _skeleton(13, n=5),
            _skeleton(14, n=N_JOINTS + 1), _skeleton(15, n=0), b"\x22\x05garbage",
            b"\x08\x05\x10\x03\x18",  # torn in body_id
            _skeleton_bytes(20, [_joint(), _joint(0) + b"\x28\x07", _joint(1)]),  # unknown 5
            *(_skeleton(i) for i in range(16, 20)), _skeleton_bytes(21, [_joint()] * 3),
        ],
    }


CLASSES = {"ft/wrench": ForceTorque, "mocap/cap": FrameTransform, "mocap/hand": FrameTransform,
           "mocap/lid": FrameTransform, "mocap/tool": FrameTransform,
           "tactile/glove": TactileFrame, "kinect/skeleton": SkeletonFrame,
           "session": SessionEvent}
METADATA = {"tactile/glove": {"patch_names": json.dumps([f"p{i}" for i in range(N_PATCHES)]),
                              "patch_area_mm2": json.dumps([25.0] * N_PATCHES)},
            "kinect/skeleton": {"joint_names": json.dumps([f"j{i}" for i in range(N_JOINTS)])}}


def edge_messages() -> list[tuple[int, str, bytes]]:
    """(receive ns, key, payload) of every edge payload, streams interleaved; a few arrive out
    of order, and two share a receive time."""
    rows = []
    for k, (key, payloads) in enumerate(edge_payloads().items()):
        for i, data in enumerate(payloads):
            rows.append((T0_NS + 1_000_000 * i + k * 17 + (5_000_000 if i == 3 else 0), key, data))
    rows.append((T0_NS + 7_000_000, "ft/wrench", _ft(99)))  # same receive time as #7
    session = SessionEvent(stamp_ns=T0_NS, kind=SessionEvent.START, rig=RIG).SerializeToString()
    rows.append((T0_NS, "session", session))
    return sorted(rows, key=lambda r: r[0] // 2_000_000)  # roughly by receive time


def write_reference(path: Path, compression: CompressionType, *, chunked: bool = True) -> Path:
    """The edge messages through mcap's own writer (schemas and channels inside chunks)."""
    with path.open("wb") as f:
        w = Writer(f, compression=compression, chunk_size=4096, use_chunking=chunked)
        w.start(profile="", library="pbdlab-test")
        w.add_metadata("session", {"rig": RIG})
        ids = {}
        for key, cls in CLASSES.items():
            sid = w.register_schema(cls.DESCRIPTOR.full_name, "protobuf",
                                    schemas.file_descriptor_set(cls))
            ids[key] = w.register_channel(f"pbd/{RIG}/{key}", "protobuf", sid,
                                          METADATA.get(key, {}))
        other = w.register_channel("pbd/rig2/ft/wrench", "protobuf", 1)
        w.add_message(other, log_time=T0_NS, data=_ft(0), publish_time=0)
        for seq, (log_time, key, data) in enumerate(edge_messages()):
            w.add_message(ids[key], log_time=log_time, data=data, publish_time=seq, sequence=seq)
        w.finish()
    return path


# --- what protobuf and mcap's reader say -----------------------------------------------------


@dataclass
class Expected:
    receive_ns: np.ndarray
    msgs: list
    bad: int


def reference(path: Path) -> dict[str, Expected]:
    """Per topic: the messages mcap's reader finds, sorted by receive time (stable), decoded
    with FromString; payloads that do not decode are counted."""
    found: dict[str, list[tuple[int, type | None, bytes]]] = {}
    with path.open("rb") as f:
        for schema, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
            cls = schemas.message_type(schema.name) if schema else None
            found.setdefault(channel.topic, []).append((message.log_time, cls, message.data))
    out = {}
    for topic, rows in found.items():
        order = np.argsort([t for t, _, _ in rows], kind="stable")
        times, msgs, bad = [], [], 0
        for i in order:
            t, cls, data = rows[i]
            try:
                msgs.append(cls.FromString(data))  # type: ignore[union-attr]
                times.append(t)
            except DecodeError:
                bad += 1
        out[topic] = Expected(np.array(times, dtype=np.int64), msgs, bad)
    return out


def eq(got: np.ndarray, want: object, dtype: type) -> None:
    assert got.dtype == dtype
    np.testing.assert_array_equal(got, np.asarray(want, dtype=dtype))


def assert_matches_reference(data: RecordingArrays, path: Path) -> None:
    ref = reference(path)
    topic = f"pbd/{RIG}/"
    w, r = data.wrench, ref[topic + "ft/wrench"]
    assert w is not None
    eq(w.receive_ns, r.receive_ns, np.int64)
    eq(w.stamp_ns, [m.stamp_ns for m in r.msgs], np.int64)
    eq(w.seq, [m.seq for m in r.msgs], np.uint64)
    eq(w.force_n, [(m.force_x, m.force_y, m.force_z) for m in r.msgs], np.float64)
    eq(w.torque_nm, [(m.torque_x, m.torque_y, m.torque_z) for m in r.msgs], np.float64)
    for body, poses in data.poses.items():
        r = ref[topic + "mocap/" + body]
        eq(poses.receive_ns, r.receive_ns, np.int64)
        eq(poses.stamp_ns, [m.timestamp.seconds * 10**9 + m.timestamp.nanos for m in r.msgs],
           np.int64)
        eq(poses.translation_m, [(m.translation.x, m.translation.y, m.translation.z)
                                 for m in r.msgs], np.float64)
        eq(poses.rotation_xyzw, [(m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w)
                                 for m in r.msgs], np.float64)
        assert (poses.parent_frame, poses.child_frame) == (r.msgs[0].parent_frame_id,
                                                           r.msgs[0].child_frame_id)
    t, r = data.tactile, ref[topic + "tactile/glove"]
    assert t is not None
    full = [i for i, m in enumerate(r.msgs) if len(m.pressure_kpa) == len(t.patch_names)]
    eq(t.receive_ns, r.receive_ns[full], np.int64)
    eq(t.stamp_ns, [r.msgs[i].stamp_ns for i in full], np.int64)
    eq(t.seq, [r.msgs[i].seq for i in full], np.uint64)
    eq(t.pressure_kpa, [list(r.msgs[i].pressure_kpa) for i in full], np.float32)
    s, r = data.skeleton, ref[topic + "kinect/skeleton"]
    assert s is not None
    eq(s.receive_ns, r.receive_ns, np.int64)
    eq(s.stamp_ns, [m.stamp_ns for m in r.msgs], np.int64)
    eq(s.body_id, [m.body_id for m in r.msgs], np.uint32)
    n_joints = s.position_m.shape[1]
    position = np.full((len(r.msgs), n_joints, 3), np.nan)
    state = np.zeros((len(r.msgs), n_joints), dtype=np.int8)
    for i, m in enumerate(r.msgs):
        for j, joint in enumerate(m.joints):
            position[i, j] = joint.x, joint.y, joint.z
            state[i, j] = joint.state
    eq(s.position_m, position, np.float64)
    eq(s.state, state, np.int8)
    assert n_joints == max(len(m.joints) for m in r.msgs)
    assert data.events is not None
    eq(data.events.receive_ns, ref[topic + "session"].receive_ns, np.int64)
    for key in ("ft/wrench", "tactile/glove", "kinect/skeleton", "session"):
        want = len(ref[topic + key].msgs)
        assert data.messages[topic + key] + data.skipped.get(topic + key, 0) == want + ref[
            topic + key].bad


# --- tests -----------------------------------------------------------------------------------


def test_recorder_file_decodes_as_protobuf_does(sim_file: Path) -> None:
    data = read_recording(sim_file)

    assert not data.truncated and data.rig == RIG and not data.skipped
    assert set(data.poses) == {"cap", "hand"}
    assert data.tactile is not None and data.tactile.patch_names == bottle.PATCH_NAMES
    assert data.skeleton is not None and data.skeleton.joint_names == bottle.JOINT_NAMES
    assert data.metadata["session"]["setup"] == "b3c2"
    assert_matches_reference(data, sim_file)


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.ZSTD,
                                         CompressionType.LZ4], ids=["plain", "zstd", "lz4"])
def test_reference_writer_file_with_odd_payloads_decodes_as_protobuf_does(
        tmp_path: Path, compression: CompressionType) -> None:
    if compression == CompressionType.LZ4:
        pytest.importorskip("lz4")
    path = write_reference(tmp_path / "edge.mcap", compression)

    data = read_recording(path)

    assert_matches_reference(data, path)
    assert data.skipped == {"pbd/rig2/ft/wrench": 1, f"pbd/{RIG}/ft/wrench": 3,
                            f"pbd/{RIG}/mocap/cap": 1, f"pbd/{RIG}/mocap/lid": 8,
                            f"pbd/{RIG}/tactile/glove": 3, f"pbd/{RIG}/kinect/skeleton": 2}
    assert set(data.poses) == {"cap", "hand", "tool"}
    assert data.poses["cap"].child_frame == "cap" and data.poses["hand"].child_frame == "hand"
    assert (data.poses["tool"].stamp_ns // 10**9 == 7).all()  # seconds from the second one
    assert data.poses["cap"].parent_frame == "mocap_wörld"


def test_messages_outside_chunks_decode_as_protobuf_does(tmp_path: Path) -> None:
    path = write_reference(tmp_path / "unchunked.mcap", CompressionType.NONE, chunked=False)

    assert_matches_reference(read_recording(path), path)


def test_zero_valued_fields_take_protobufs_defaults(tmp_path: Path) -> None:
    path = write_reference(tmp_path / "edge.mcap", CompressionType.ZSTD)

    data = read_recording(path)

    w, cap, sk = data.wrench, data.poses["cap"], data.skeleton
    assert w is not None and sk is not None
    by_seq = {s: i for i, s in enumerate(w.seq.tolist())}
    assert w.force_n[by_seq[40], 0] == 0.0 and w.torque_nm[by_seq[41], 2] == 0.0
    assert w.stamp_ns[by_seq[2**64 - 1]] == -123_456_789 and w.stamp_ns[by_seq[43]] == 0
    assert w.torque_nm[by_seq[44], 2] == 9.0 and w.force_n[by_seq[1], 0] == 1.5
    assert w.stamp_ns[by_seq[61]] == -5 and 62 not in by_seq
    assert (T0_NS + 8_333_333 * 20) // 10**9 * 10**9 in cap.stamp_ns
    assert cap.rotation_xyzw[cap.translation_m[:, 0] == 0.5 + 1e-3 * 21, 0].tolist() == [0.0]
    by_seq = {s: i for i, s in enumerate(sk.seq.tolist())}
    assert sk.body_id[by_seq[10]] == 0 and sk.position_m[by_seq[11], 0, 0] == 0.0
    assert sk.state[by_seq[12], :3].tolist() == [2, 0, 1]
    assert sk.state[by_seq[20], :4].tolist() == [2, 0, 1, 0]
    assert np.isnan(sk.position_m[by_seq[13], 5:]).all()
    assert sk.position_m.shape[1:] == (N_JOINTS + 1, 3)


def test_usual_payloads_take_the_vectorised_path(sim_file: Path) -> None:
    """Protobuf is needed only where proto3 left a zero out: here, each stream's seq 0."""
    from recorder import pbwire, reading

    scan = reading.scan_file(sim_file)
    u8 = np.frombuffer(scan.data, dtype=np.uint8)
    fast = {"ft/wrench": pbwire.wrench_fast, "mocap/cap": pbwire.poses_fast,
            "mocap/hand": pbwire.poses_fast, "tactile/glove": pbwire.tactile_fast,
            "kinect/skeleton": pbwire.skeleton_fast}
    for st in reading._streams(scan):
        key = st.channel.topic.removeprefix(f"pbd/{RIG}/")
        if key in fast:
            ok = fast[key](u8, st.offset, st.offset + st.length)[0]
            cls = CLASSES[key]
            msgs = [cls.FromString(scan.data[o : o + n])
                    for o, n in zip(st.offset.tolist(), st.length.tolist(), strict=True)]
            zero = [getattr(m, "seq", 1) == 0 for m in msgs]
            assert (~ok).tolist() == zero, key


def test_garbage_payload_is_skipped_and_counted(tmp_path: Path, caplog) -> None:
    good = [_ft(i) for i in range(6)]
    path = tmp_path / "garbage.mcap"
    with path.open("wb") as f:
        w = McapWriter(f)
        sid = w.register_schema("pbdlab.ForceTorque", "protobuf",
                                schemas.file_descriptor_set(ForceTorque))
        cid = w.register_channel(f"pbd/{RIG}/ft/wrench", "protobuf", sid)
        for i, payload in enumerate([*good[:3], b"\x0f\xff", *good[3:]]):
            w.add_message(cid, T0_NS + i, payload, i, i)
        w.finish()

    with caplog.at_level(logging.WARNING):
        data = read_recording(path)

    assert data.messages == {f"pbd/{RIG}/ft/wrench": 6}
    assert data.skipped == {f"pbd/{RIG}/ft/wrench": 1}
    assert data.wrench is not None
    np.testing.assert_array_equal(data.wrench.torque_nm[:, 2], [0.1 * i + 0.05 for i in range(6)])
    assert "1 messages on pbd/bench1/ft/wrench do not decode" in caplog.text


def test_topic_registered_again_is_one_stream_in_receive_order(tmp_path: Path) -> None:
    path = tmp_path / "restart.mcap"
    with path.open("wb") as f:
        w = McapWriter(f, chunk_size=512)
        sid = w.register_schema("pbdlab.ForceTorque", "protobuf",
                                schemas.file_descriptor_set(ForceTorque))
        first = w.register_channel(f"pbd/{RIG}/ft/wrench", "protobuf", sid)
        for i in range(0, 20, 2):
            w.add_message(first, T0_NS + i, _ft(i), i)
        again = w.register_channel(f"pbd/{RIG}/ft/wrench", "protobuf", sid)
        for i in range(1, 20, 2):
            w.add_message(again, T0_NS + i, _ft(i), i)
        w.add_message(first, T0_NS + 5, _ft(99), 0)  # same receive time as #5: after it
        w.finish()

    data = read_recording(path)

    assert data.messages == {f"pbd/{RIG}/ft/wrench": 21}
    assert data.wrench is not None
    assert data.wrench.seq.tolist() == [0, 1, 2, 3, 4, 5, 99, *range(6, 20)]


def test_messages_received_at_the_same_time_keep_file_order(tmp_path: Path) -> None:
    path = tmp_path / "ties.mcap"
    with path.open("wb") as f:
        w = McapWriter(f, chunk_size=4096)
        sid = w.register_schema("pbdlab.ForceTorque", "protobuf",
                                schemas.file_descriptor_set(ForceTorque))
        cid = w.register_channel(f"pbd/{RIG}/ft/wrench", "protobuf", sid)
        for i in range(300):
            w.add_message(cid, T0_NS + (i % 3 == 0), _ft(i), i)
        w.finish()

    data = read_recording(path)

    assert data.wrench is not None
    seq = data.wrench.seq.tolist()
    assert seq == [i for i in range(300) if i % 3] + list(range(0, 300, 3))


def test_records_put_together_by_hand_inside_and_outside_chunks(tmp_path: Path) -> None:
    """Messages before, inside and after a chunk (no message index), as the spec allows."""
    b = RecordBuilder()
    b.write(MAGIC)
    Header(profile="", library="by hand").write(b)
    Schema(id=1, name="pbdlab.ForceTorque", encoding="protobuf",
           data=schemas.file_descriptor_set(ForceTorque)).write(b)
    topic = f"pbd/{RIG}/ft/wrench"

    def message(i: int) -> Message:
        return Message(channel_id=3, log_time=T0_NS + i, data=_ft(i), publish_time=i, sequence=i)

    message(100).write(b)  # before its channel: belongs to no channel
    Channel(id=3, topic=topic, message_encoding="protobuf", schema_id=1, metadata={}).write(b)

    for i in range(3):
        message(i).write(b)
    inner = RecordBuilder()
    for i in range(3, 8):
        message(i).write(inner)
    raw = inner.end()
    Chunk(compression="zstd", data=zstandard.compress(raw), message_start_time=T0_NS + 3,
          message_end_time=T0_NS + 7, uncompressed_crc=0, uncompressed_size=len(raw)).write(b)
    for i in range(8, 10):
        message(i).write(b)
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    b.write(MAGIC)
    path = tmp_path / "by_hand.mcap"
    path.write_bytes(b.end())

    data = read_recording(path)

    assert not data.truncated and data.wrench is not None
    assert data.wrench.seq.tolist() == list(range(10))
    assert data.messages == {topic: 10} and not data.skipped


def _mcap_reader_counts(data: bytes) -> dict[str, int]:
    """Messages per topic that mcap's StreamReader yields before the file gives out."""
    topics: dict[int, str] = {}
    counts: dict[str, int] = {}
    try:
        for record in StreamReader(io.BytesIO(data)).records:
            if isinstance(record, Channel):
                topics.setdefault(record.id, record.topic)
            elif isinstance(record, Message) and record.channel_id in topics:
                topic = topics[record.channel_id]
                counts[topic] = counts.get(topic, 0) + 1
    except Exception:  # noqa: BLE001 - any tear ends the reference read
        pass
    return counts


def _records(data: bytes) -> list[tuple[int, int]]:
    """(offset, opcode) of each record of a whole MCAP file, by the spec's framing."""
    out, pos = [], len(MAGIC)
    while pos < len(data) - len(MAGIC):
        out.append((pos, data[pos]))
        pos += 9 + int.from_bytes(data[pos + 1 : pos + 9], "little")
    return out


def test_torn_file_keeps_what_came_before_the_tear(sim_file: Path, tmp_path: Path,
                                                   caplog) -> None:
    whole_bytes = sim_file.read_bytes()
    whole = read_recording(sim_file)
    records = _records(whole_bytes)
    footer = records[-1][0]
    chunk_ends = [records[i + 1][0] for i, (_, op) in enumerate(records[:-1]) if op == 0x06]
    rng = np.random.default_rng(3)
    cuts = sorted({*np.linspace(len(whole_bytes) // 10, footer, 7).astype(int).tolist(),
                   *rng.integers(len(whole_bytes) // 10, footer, 4).tolist(),
                   chunk_ends[2], chunk_ends[3] + 5, chunk_ends[4] - 3, footer + 3})
    torn = tmp_path / "torn.mcap"
    for cut in cuts:
        torn.write_bytes(whole_bytes[:cut])
        caplog.clear()

        with caplog.at_level(logging.WARNING):
            data = read_recording(torn)

        assert data.truncated, cut
        assert "unreadable near byte" in caplog.text
        seen = {t: data.messages.get(t, 0) + data.skipped.get(t, 0) for t in whole.messages}
        assert {t: n for t, n in seen.items() if n} == _mcap_reader_counts(whole_bytes[:cut])
        assert data.wrench is not None and whole.wrench is not None
        n = len(data.wrench.seq)
        np.testing.assert_array_equal(data.wrench.torque_nm, whole.wrench.torque_nm[:n])
        np.testing.assert_array_equal(data.wrench.receive_ns, whole.wrench.receive_ns[:n])
        for body, poses in data.poses.items():
            k = len(poses.stamp_ns)
            np.testing.assert_array_equal(poses.rotation_xyzw, whole.poses[body].rotation_xyzw[:k])


def test_torn_reference_writer_file_reads_to_the_tear(tmp_path: Path) -> None:
    whole_bytes = write_reference(tmp_path / "edge.mcap", CompressionType.NONE).read_bytes()
    whole = read_recording(tmp_path / "edge.mcap")
    torn = tmp_path / "torn.mcap"
    for cut in np.linspace(len(whole_bytes) // 4, len(whole_bytes) - 200, 7).astype(int):
        torn.write_bytes(whole_bytes[:cut])

        data = read_recording(torn)

        assert data.truncated
        assert data.wrench is not None and whole.wrench is not None
        n = len(data.wrench.seq)
        np.testing.assert_array_equal(data.wrench.seq, whole.wrench.seq[:n])


def test_missing_closing_magic_loses_nothing(sim_file: Path, tmp_path: Path) -> None:
    torn = tmp_path / "no_magic.mcap"
    torn.write_bytes(sim_file.read_bytes()[:-3])

    data = read_recording(torn)

    assert not data.truncated  # the footer was read
    assert data.messages == read_recording(sim_file).messages


@pytest.mark.parametrize("head", [b"", b"\x89MCA", MAGIC, MAGIC + b"\x01\x20\x00",
                                  b"not a recording\n"])
def test_non_mcap_head_is_an_error_naming_the_file(tmp_path: Path, head: bytes) -> None:
    path = tmp_path / "notes.mcap"
    path.write_bytes(head)

    with pytest.raises(RecordingReadError, match=r"notes\.mcap: not an MCAP file \("):
        read_recording(path)


def test_recording_with_channels_but_no_messages_is_an_error(tmp_path: Path) -> None:
    path = tmp_path / "empty.mcap"
    with path.open("wb") as f:
        w = McapWriter(f)
        sid = w.register_schema("pbdlab.ForceTorque", "protobuf",
                                schemas.file_descriptor_set(ForceTorque))
        w.register_channel(f"pbd/{RIG}/ft/wrench", "protobuf", sid)
        w.finish()

    with pytest.raises(RecordingReadError, match=r"empty\.mcap: holds no messages"):
        read_recording(path)
