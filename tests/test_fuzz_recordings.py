"""Bad input for the recording readers (issue 16): the MCAP scanner, ``read_recording`` and
``pbdlab recover`` on random bytes and on real recordings cut, bit-flipped and overwritten;
the protobuf wire decoders on random and mutated real payloads.

Allowed: a :class:`~learning.errors.PbdlabError` in one line, or a result; never another
exception, never a hang, and the input file never changed. The decoders must agree with
protobuf's own ``FromString`` on every payload it parses. ``bench/fuzz.py`` runs the same
properties for longer.
"""

from __future__ import annotations

import hashlib
import json
import signal
import struct
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf.message import DecodeError, Message
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType

from learning.errors import PbdlabError
from recorder.decode import Payloads, decode_payloads
from recorder.mcap_scan import MAGIC, PADDING, McapScanError, scan_mcap
from recorder.reading import read_recording
from recorder.recover import recover
from schemas import ForceTorque, FrameTransform, SessionEvent, SkeletonFrame, TactileFrame
from tests.conftest import rewrite_mcap

RAW = Path(__file__).parent / "data" / "regress" / "raw"
HANG_S = 30.0  # one example, on a slow busy machine; a hang is far longer


def ci(n: int) -> settings:
    """The CI budget: ``n`` deterministic examples, no deadline, no example database."""
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))


class Hang(AssertionError):
    """One example ran past :data:`HANG_S`."""


@contextmanager
def within(seconds: float, what: str) -> Iterator[None]:
    """Fail with :class:`Hang` when the block runs longer than ``seconds`` (main thread)."""
    def alarm(_sig: int, _frame: object) -> None:
        raise Hang(f"{what}: still running after {seconds:g} s")

    old = signal.signal(signal.SIGALRM, alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def one_line(exc: BaseException) -> str:
    """The refusal an edge prints; it must say something, on one line."""
    line = str(exc)
    assert line and "\n" not in line, f"{type(exc).__name__} not one line: {line!r}"
    return line


# --- the corpus: real recordings, and the same records uncompressed and unchunked ----------


def _rewrite(src: Path, dst: Path, *, compression: CompressionType, chunked: bool) -> Path:
    """``src`` through mcap's reference writer, so that mutations land on record fields
    instead of compressed bytes."""
    return rewrite_mcap(src, dst, chunk_size=4096, compression=compression,
                        use_chunking=chunked)


def _sim_recording(dst: Path) -> Path:
    """0.3 s of a simulated bottle demonstration as the recorder writes it: every stream."""
    from tests.test_reading import simulated_rows, write_raw

    return write_raw(dst, simulated_rows(0.3), chunk_size=4096)


def _record_starts(data: bytes) -> list[int]:
    """File offsets of the records, top level and inside uncompressed chunks: where a
    mutation of a length or id field is most telling."""
    starts, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        starts.append(pos)
        if op == 0x06:  # chunk: 8+8+8+4 bytes, compression string, records length, records
            body = pos + 9 + 28
            (n,) = struct.unpack_from("<I", data, body)
            comp = data[body + 4: body + 4 + n]
            inner = body + 4 + n + 8
            if comp == b"":
                (size,) = struct.unpack_from("<Q", data, body + 4 + n)
                at = inner
                while at + 9 <= inner + size:
                    starts.append(at)
                    at += 9 + struct.unpack_from("<Q", data, at + 1)[0]
        pos += 9 + length
    return starts


@dataclass(frozen=True)
class Source:
    name: str
    data: bytes
    starts: tuple[int, ...]


def make_sources(folder: Path) -> list[Source]:
    """The recordings mutations start from: two of the golden run's, one simulated trial with
    every stream, and the same records uncompressed (chunked and not) and lz4-compressed."""
    folder.mkdir(parents=True, exist_ok=True)
    sim = _sim_recording(folder / "sim.raw.mcap")
    paths = [RAW / "box_small_t1.raw.mcap", RAW / "run_b1.mcap", sim,
             _rewrite(sim, folder / "sim.plain.mcap", compression=CompressionType.NONE,
                      chunked=True),
             _rewrite(RAW / "run_b1.mcap", folder / "run.lz4.mcap", compression=CompressionType.LZ4,
                      chunked=True),
             _rewrite(RAW / "box_small_t1.raw.mcap", folder / "box.flat.mcap",
                      compression=CompressionType.NONE, chunked=False)]
    out = []
    for p in paths:
        data = p.read_bytes()
        out.append(Source(p.name, data, tuple(_record_starts(data))))
    return out


# --- mutations --------------------------------------------------------------------------

# Values that break a length, a count or an id: zero, one, the edges of each width.
_EDGES = (0, 1, 2, 7, 8, 0x7F, 0x80, 0xFF, 0xFFFF, 0x7FFFFFFF, 0xFFFFFFFF, 2**63 - 1, 2**63,
          2**64 - 1)
# Field offsets from a record's start: opcode, length, first fields, ids, string lengths.
_FIELD_AT = (0, 1, 5, 9, 11, 13, 15, 17, 23, 31, 37, 45)


@dataclass(frozen=True)
class Mutation:
    """One change to a file: ``kind`` at ``at`` (an offset, or a record's start + a field
    offset), with ``value``; ``cut`` keeps the first bytes (a fraction of the length)."""

    kind: str  # flip, u8, u32, u64, bytes, delete, repeat
    at: int
    record: int | None
    field: int
    value: int
    raw: bytes

    def offset(self, src: Source, size: int) -> int:
        if self.record is not None and src.starts:
            return (src.starts[self.record % len(src.starts)] + self.field) % size
        return self.at % size


def mutations() -> st.SearchStrategy[Mutation]:
    return st.builds(
        Mutation,
        kind=st.sampled_from(("flip", "flip", "u8", "u32", "u64", "bytes", "delete", "repeat")),
        at=st.integers(0, 2**31),
        record=st.none() | st.integers(0, 10_000),
        field=st.sampled_from(_FIELD_AT),
        value=st.sampled_from(_EDGES) | st.integers(0, 2**64 - 1),
        raw=st.binary(min_size=1, max_size=32))


def mutate(src: Source, changes: list[Mutation], cut: float | None) -> bytes:
    d = bytearray(src.data)
    for m in changes:
        if not d:
            break
        at = m.offset(src, len(d))
        if m.kind == "flip":
            d[at] ^= 1 << (m.value % 8)
        elif m.kind in ("u8", "u32", "u64"):
            width = {"u8": 1, "u32": 4, "u64": 8}[m.kind]
            d[at: at + width] = (m.value % 2 ** (8 * width)).to_bytes(width, "little")
        elif m.kind == "bytes":
            d[at: at + len(m.raw)] = m.raw
        elif m.kind == "delete":
            del d[at: at + 1 + m.value % 64]
        else:
            d[at:at] = d[at: at + 1 + m.value % 64]
    if cut is not None:
        d = d[: int(len(d) * cut)]
    return bytes(d)


def damaged(sources: list[Source]) -> st.SearchStrategy[bytes]:
    """A real recording with up to 6 changes and maybe cut at a random offset."""
    return st.builds(lambda i, ch, cut: mutate(sources[i % len(sources)], ch, cut),
                     st.integers(0, len(sources) - 1), st.lists(mutations(), max_size=6),
                     st.none() | st.floats(0, 1))


def junk() -> st.SearchStrategy[bytes]:
    """Random bytes, with and without the MCAP magic in front."""
    return st.builds(lambda magic, b: (MAGIC if magic else b"") + b, st.booleans(),
                     st.binary(max_size=512))


# --- the properties ---------------------------------------------------------------------


def check_scan(data: bytes) -> str:
    """``scan_mcap``: a scan whose messages lie inside its data, or McapScanError."""
    with within(HANG_S, "scan_mcap"):
        try:
            scan = scan_mcap(data)
        except McapScanError as exc:
            one_line(exc)
            return "refused"
    for cid, m in scan.messages.items():
        assert cid in scan.channels
        assert (m.length >= 0).all() and (m.offset + m.length <= len(scan.data)).all()
    return "torn" if scan.tear is not None else "read"


def check_file(data: bytes, folder: Path) -> str:
    """``read_recording`` and ``recover`` on ``data`` as a file: a result or one line; the
    file unchanged; what ``recover`` writes reads to its footer."""
    src, dst = folder / "in.mcap", folder / "recovered.mcap"
    src.write_bytes(data)
    dst.unlink(missing_ok=True)
    sha = hashlib.sha256(data).hexdigest()
    outcome = []
    with within(HANG_S, "read_recording"):
        try:
            read_recording(src)
            outcome.append("read")
        except PbdlabError as exc:
            one_line(exc)
            outcome.append("refused")
    with within(HANG_S, "recover"):
        try:
            recover(src, dst)
            outcome.append("recovered")
        except PbdlabError as exc:
            one_line(exc)
            outcome.append("refused")
    assert hashlib.sha256(src.read_bytes()).hexdigest() == sha, "the input file changed"
    if outcome[-1] == "recovered":
        again = scan_mcap(dst.read_bytes())
        assert again.complete and again.tear is None, again.tear
    return "/".join(outcome)


# --- payloads ---------------------------------------------------------------------------

DECODED: tuple[type[Message], ...] = (ForceTorque, FrameTransform, TactileFrame, SkeletonFrame,
                                      SessionEvent)


@dataclass(frozen=True)
class Real:
    """Real payloads of one decoded type, and the channel metadata they came with."""

    payloads: list[bytes]
    meta: dict[str, str]


def real_payloads() -> dict[type[Message], Real]:
    """Eight payloads of each decoded type, spread over the golden run's recordings."""
    from recorder.reading import scan_file

    by_name = {cls.DESCRIPTOR.full_name: cls for cls in DECODED}
    out: dict[type[Message], Real] = {}
    for path in (RAW / "b3c2_t2.raw.mcap", RAW / "box_small_t1.raw.mcap"):
        scan = scan_file(path)
        for cid, ch in scan.channels.items():
            cls = by_name.get(ch.schema.name if ch.schema else "")
            m = scan.messages[cid]
            if cls is None or not len(m.offset) or cls in out:
                continue
            picks = np.linspace(0, len(m.offset) - 1, 8).astype(int).tolist()
            out[cls] = Real([scan.data[int(m.offset[k]): int(m.offset[k] + m.length[k])]
                             for k in picks], dict(ch.metadata))
    assert set(out) == set(DECODED), set(DECODED) - set(out)
    return out


def payload_batches(real: dict[type[Message], Real]
                    ) -> st.SearchStrategy[tuple[type[Message], list[bytes]]]:
    """One message type and 1–12 payloads: real ones, real ones cut, bit-flipped or spliced
    with random bytes, and random bytes."""
    def one(cls: type[Message]) -> st.SearchStrategy[bytes]:
        base = st.sampled_from(real[cls].payloads)
        cut = st.builds(lambda b, f: b[: int(len(b) * f)], base, st.floats(0, 1))
        flipped = st.builds(_flip, base, st.integers(0, 2**16), st.integers(0, 7))
        spliced = st.builds(lambda b, i, raw: b[: i % (len(b) + 1)] + raw + b[i % (len(b) + 1):],
                            base, st.integers(0, 2**16), st.binary(max_size=12))
        return st.one_of(base, cut, flipped, spliced, st.binary(max_size=80))

    return st.sampled_from(DECODED).flatmap(
        lambda cls: st.tuples(st.just(cls), st.lists(one(cls), min_size=1, max_size=12)))


def _flip(b: bytes, i: int, bit: int) -> bytes:
    if not b:
        return b
    d = bytearray(b)
    d[i % len(d)] ^= 1 << bit
    return bytes(d)


def check_payloads(cls: type[Message], payloads: list[bytes], meta: dict[str, str]) -> str:
    """``decode_payloads``: each payload decoded to what protobuf's ``FromString`` gives, or
    counted bad: those protobuf refuses, a pose stamp beyond int64 ns, a tactile frame
    without the channel's patch count. Nothing raises."""
    joined = b"".join(payloads) + bytes(PADDING)
    ln = np.array([len(p) for p in payloads], dtype=np.int64)
    off = np.concatenate([[0], np.cumsum(ln)[:-1]]).astype(np.int64)
    receive = np.arange(len(payloads), dtype=np.int64) * 1000
    p = Payloads(joined, np.frombuffer(joined, np.uint8), off, ln)
    topic = "pbd/rig/mocap/cap" if cls is FrameTransform else "pbd/rig/x"
    with within(HANG_S, f"decode {cls.__name__}"):
        stream, n_bad = decode_payloads(cls, topic, receive, p, meta)
    msgs = [m for b in payloads if (m := _expected(cls, b, meta)) is not None]
    kept = [i for i, b in enumerate(payloads) if _expected(cls, b, meta) is not None]
    assert n_bad == len(payloads) - len(msgs), (n_bad, len(payloads), len(msgs))
    assert stream.receive_ns.tolist() == receive[kept].tolist()
    _agrees(cls, stream, msgs)
    return "all" if not n_bad else "some" if n_bad < len(payloads) else "none"


def _expected(cls: type[Message], b: bytes, meta: dict[str, str]) -> Any:
    """protobuf's message for ``b``, or None where the decoder must count it bad."""
    try:
        m = cls.FromString(b)
    except DecodeError:
        return None
    if cls is FrameTransform:
        ns = m.timestamp.seconds * 1_000_000_000 + m.timestamp.nanos
        return m if -(2**63) <= ns < 2**63 else None
    if cls is TactileFrame:
        return m if len(m.pressure_kpa) == len(json.loads(meta["patch_names"])) else None
    return m


def _agrees(cls: type[Message], stream: Any, msgs: list[Any]) -> None:
    same = np.testing.assert_array_equal
    if cls in (ForceTorque, TactileFrame, SkeletonFrame):
        assert stream.stamp_ns.tolist() == [m.stamp_ns for m in msgs]
        assert stream.seq.tolist() == [m.seq for m in msgs]
    if cls is ForceTorque:
        values = [[m.force_x, m.force_y, m.force_z, m.torque_x, m.torque_y, m.torque_z]
                  for m in msgs]
        same(np.column_stack([stream.force_n, stream.torque_nm]).reshape(-1, 6),
             np.array(values).reshape(-1, 6))
    elif cls is FrameTransform:
        assert stream.stamp_ns.tolist() == [m.timestamp.seconds * 1_000_000_000
                                            + m.timestamp.nanos for m in msgs]
        same(stream.translation_m.reshape(-1, 3), np.array(
            [[m.translation.x, m.translation.y, m.translation.z] for m in msgs]).reshape(-1, 3))
        same(stream.rotation_xyzw.reshape(-1, 4), np.array(
            [[m.rotation.x, m.rotation.y, m.rotation.z, m.rotation.w] for m in msgs]
        ).reshape(-1, 4))
    elif cls is TactileFrame:
        width = stream.pressure_kpa.shape[1]
        same(stream.pressure_kpa, np.array([list(m.pressure_kpa) for m in msgs],
                                           dtype=np.float32).reshape(len(msgs), width))
    elif cls is SkeletonFrame:
        assert stream.body_id.tolist() == [m.body_id for m in msgs]
        for i, m in enumerate(msgs):
            n = len(m.joints)
            same(stream.position_m[i, :n], np.array([[j.x, j.y, j.z] for j in m.joints]
                                                    ).reshape(n, 3))
            assert np.isnan(stream.position_m[i, n:]).all()
            states = [j.state for j in m.joints]
            if all(-128 <= v < 128 for v in states):
                assert stream.state[i, :n].tolist() == states
    else:
        assert len(stream.kind) == len(msgs)


# --- the tests --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sources(tmp_path_factory: pytest.TempPathFactory) -> list[Source]:
    return make_sources(tmp_path_factory.mktemp("corpus"))


@pytest.fixture(scope="module")
def scratch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def test_random_bytes_are_scanned_or_refused_in_one_line() -> None:
    @given(junk())
    @ci(150)
    def prop(data: bytes) -> None:
        check_scan(data)

    prop()


def test_damaged_recordings_are_scanned_to_the_damage_or_refused(sources: list[Source]
                                                                  ) -> None:
    @given(damaged(sources))
    @ci(150)
    def prop(data: bytes) -> None:
        check_scan(data)

    prop()


def test_damaged_recordings_read_and_recover_or_refuse_and_stay_unchanged(
        sources: list[Source], scratch: Path) -> None:
    @given(damaged(sources) | junk())
    @ci(60)
    def prop(data: bytes) -> None:
        check_file(data, scratch)

    prop()


def _pose_at(seconds: int) -> bytes:
    m = FrameTransform(parent_frame_id="mocap_world", child_frame_id="cap")
    m.timestamp.seconds, m.timestamp.nanos = seconds, 5
    m.translation.x, m.rotation.w = 0.5, 1.0
    return m.SerializeToString()


def _skeleton_cut() -> bytes:
    m = SkeletonFrame(stamp_ns=7, seq=1, body_id=1)
    for j in range(3):
        m.joints.add(x=0.1 * j, y=0.5, z=2.0, state=2)
    return m.SerializeToString()[:-9]  # inside the last joint


def test_payloads_decode_as_protobuf_does_or_count_as_bad() -> None:
    real = real_payloads()

    @given(payload_batches(real))
    # seconds · 1e9 beyond int64: the vectorised path wrapped it, protobuf's overflowed
    @example((FrameTransform, [_pose_at(2**62), _pose_at(1_800_000_000)]))
    @example((FrameTransform, [_pose_at(9_223_372_036)]))  # nanos carry it past int64
    # a frame cut inside a joint: its joints were indexed past the decoded joint count
    @example((SkeletonFrame, [_skeleton_cut()]))
    @ci(100)
    def prop(batch: tuple[type[Message], list[bytes]]) -> None:
        check_payloads(*batch, real[batch[0]].meta)

    prop()


# --- the damage fuzzing found, by hand ------------------------------------------------------


def _by_hand(chunk: bytes, *, compression: str = "zstd", size: int | None = None,
             index: list[int] | None = None, raw_len: int = 0) -> bytes:
    """Header, schema, channel, one chunk holding ``chunk`` (claiming ``size`` bytes
    uncompressed) with a message index of ``index`` offsets, and a footer."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, MessageIndex, Schema

    b = RecordBuilder()
    b.write(MAGIC)
    Header(profile="pbdlab-raw", library="by hand").write(b)
    Schema(id=1, name="pbdlab.SessionEvent", encoding="protobuf", data=b"").write(b)
    Channel(id=1, topic="pbd/rig/session", message_encoding="protobuf", schema_id=1,
            metadata={}).write(b)
    Chunk(compression=compression, data=chunk, message_start_time=0, message_end_time=9,
          uncompressed_crc=0, uncompressed_size=raw_len if size is None else size).write(b)
    if index is not None:
        MessageIndex(channel_id=1, records=[(i, o) for i, o in enumerate(index)]).write(b)
    DataEnd(data_section_crc=0).write(b)
    Footer(summary_start=0, summary_offset_start=0, summary_crc=0).write(b)
    b.write(MAGIC)
    return bytes(b.end())


def _messages(n: int) -> bytes:
    from mcap.data_stream import RecordBuilder
    from mcap.records import Message

    inner = RecordBuilder()
    for i in range(n):
        Message(channel_id=1, log_time=i, publish_time=i, sequence=i,
                data=SessionEvent(stamp_ns=i).SerializeToString()).write(inner)
    return bytes(inner.end())


def _recovered(data: bytes, folder: Path) -> Any:
    src = folder / "in.mcap"
    src.write_bytes(data)
    return recover(src, folder / "out.mcap")


def test_a_message_index_offset_past_2_63_falls_back_to_walking_the_chunk(
        tmp_path: Path) -> None:
    import zstandard

    raw = _messages(5)
    # read as int64 the last offset turned negative, so the bounds check on the first and
    # the last let the middle one (past the chunk's end) through to an IndexError
    data = _by_hand(zstandard.compress(raw), raw_len=len(raw), index=[0, 10**9, 2**64 - 1])
    scan = scan_mcap(data)
    assert scan.tear is None and len(scan.messages[1].index) == 5
    assert check_file(data, tmp_path) == "read/recovered"


@pytest.mark.parametrize(("size", "why"), [
    (2**64 - 1, "claims"),  # overflowed zstd's C size
    (2**40, "claims"),  # zstd would have allocated a terabyte
])
def test_a_chunk_claiming_an_impossible_size_is_where_reading_stops(
        tmp_path: Path, size: int, why: str) -> None:
    import zstandard

    raw = _messages(5)
    data = _by_hand(zstandard.compress(raw), size=size)
    scan = scan_mcap(data)
    assert scan.tear is not None and why in scan.tear.reason and not scan.messages[1].index.size
    report = _recovered(data, tmp_path)
    assert report.truncated and why in report.reason and report.messages == 0


def test_a_zstd_frame_claiming_terabytes_is_where_reading_stops(tmp_path: Path) -> None:
    import zstandard

    raw = _messages(5)
    frame = zstandard.ZstdCompressor().compress(raw)
    # The frame header again with an 8-byte content size of 2**45 (RFC 8878 §3.1.1.1): zstd
    # allocates what it says.
    fhd, single = frame[4], bool(frame[4] & 0x20)
    fcs = {0: int(single), 1: 2, 2: 4, 3: 8}[fhd >> 6]
    kept = 5 + (not single) + (0, 1, 2, 4)[fhd & 3]  # window descriptor, dictionary id
    forged = (frame[:4] + bytes([fhd | 0xC0]) + frame[5:kept] + struct.pack("<Q", 2**45)
              + frame[kept + fcs:])
    assert zstandard.get_frame_parameters(forged).content_size == 2**45
    data = _by_hand(forged, raw_len=len(raw))
    scan = scan_mcap(data)
    assert scan.tear is not None and "frame holds 35184372088832 bytes" in scan.tear.reason
    report = _recovered(data, tmp_path)
    assert report.truncated and "frame holds" in report.reason


def test_recover_stops_at_a_chunk_that_does_not_decompress(tmp_path: Path) -> None:
    raw = _messages(5)
    data = _by_hand(b"\x28\xb5\x2f\xfd" + bytes(40), raw_len=len(raw))  # zstd magic, junk
    report = _recovered(data, tmp_path)  # was zstandard.ZstdError out of mcap's reader
    assert report.truncated and "zstd" in report.reason.lower()


def test_recover_stops_at_a_length_no_c_size_holds(tmp_path: Path) -> None:
    raw = _messages(5)
    data = bytearray(_by_hand(raw, compression="", raw_len=len(raw)))
    chunk = data.index(b"\x06", len(MAGIC) + 1)  # the chunk record after header/schema/channel
    body = chunk + 9 + 28  # its compression string's length, then its records' length
    struct.pack_into("<Q", data, body + 4, 2**64 - 1)
    report = _recovered(bytes(data), tmp_path)  # was OverflowError out of mcap's reader
    assert report.truncated and report.messages == 0


def fuzz_targets(folder: Path) -> dict[str, tuple[st.SearchStrategy[Any], Callable[[Any], str]]]:
    """The properties above by name, as ``bench/fuzz.py`` runs them: (strategy, check)."""
    sources = make_sources(folder / "corpus")
    scratch = folder / "scratch"
    scratch.mkdir()
    real = real_payloads()
    return {
        "mcap_scan.random": (junk(), check_scan),
        "mcap_scan.damaged": (damaged(sources), check_scan),
        "read+recover.damaged": (damaged(sources) | junk(),
                                 lambda d: check_file(d, scratch)),
        "decode.payloads": (payload_batches(real),
                            lambda b: check_payloads(b[0], b[1], real[b[0]].meta)),
    }

