"""Aligned MCAP files: writing an :class:`~recorder.alignment.Aligned` and reading one back.

Layout (``pbdlab-aligned`` profile): for rig ``R``,

- ``pbd/R/aligned/object``: ``pbdlab.ObjectState`` every 100 Hz tick (cap angle, torque, grip
  force, hand position, contact), NaN where a source has a gap;
- ``pbd/R/aligned/<stream>``: ``pbdlab.Series`` per resampled source stream (``wrench``,
  ``cap``, ``hand``, ``tactile``, ``skeleton``), columns named in the channel metadata; ticks
  inside a source gap are not written;
- ``pbd/R/aligned/segments``: ``pbdlab.Segment`` per turning cycle;
- metadata ``alignment`` (offsets, pulse times, residuals, filter, parameters, as JSON) and the
  source's ``session``, ``device/*`` and ``sim_ground_truth`` records.

``log_time`` = ``zero_unix_ns`` (the reference device's stamp at t = 0) + t; ``publish_time``
the same. Every field of these messages has a fixed width (``sfixed64``, ``double``, packed
doubles), so a whole stream is encoded with one numpy structured array instead of a protobuf
message per tick.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from google.protobuf.message import Message

import schemas
from recorder.errors import RecordingError
from recorder.mcap_writer import McapWriter
from recorder.raw import metadata_json, open_output
from recorder.reading import RecordingReadError

if TYPE_CHECKING:  # reading an aligned file needs no scipy
    from recorder.alignment import Aligned

__all__ = ["AlignedFile", "read_aligned", "write_aligned", "PROFILE"]

PROFILE = "pbdlab-aligned"
_BLOCK_TICKS = 1000  # messages go in time order, ten seconds of every channel at a time


def _series_columns(aligned: Aligned) -> dict[str, tuple[str, list[str], str]]:
    """Series channel → (stream key in ``aligned.streams``, column names, units)."""
    cols: dict[str, tuple[str, list[str], str]] = {
        "wrench": ("wrench", ["fx", "fy", "fz", "tx", "ty", "tz"], "N, N·m"),
    }
    for body in ("cap", "hand"):
        cols[body] = (f"{body}", ["x", "y", "z", "qx", "qy", "qz", "qw"], "m, quaternion xyzw")
    cols["tactile"] = ("tactile_kpa", list(aligned.patch_names), "kPa")
    if "skeleton_m" in aligned.streams:
        names = [f"{j}.{a}" for j in aligned.joint_names for a in "xyz"]
        cols["skeleton"] = ("skeleton_m", names, "m, camera frame")
    return cols


def _series_values(aligned: Aligned, key: str) -> tuple[np.ndarray, np.ndarray]:
    """(m, k) values and (m,) validity of one series channel."""
    s, v = aligned.streams, aligned.valid
    if key in ("cap", "hand"):
        values = np.hstack([s[f"{key}_translation"], s[f"{key}_rotation"]])
        return values, v[f"{key}_translation"] & v[f"{key}_rotation"]
    if key == "skeleton_m":
        return s[key].reshape(len(aligned.t_s), -1), v[key]
    return s[key], v[key]


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _encode_series(t_ns: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``pbdlab.Series`` payloads (packed float32 values), one fixed-width row per tick."""
    k = values.shape[1]
    length = _varint(4 * k)
    dtype = np.dtype([("tag1", "u1"), ("t", "<i8"), ("tag2", "u1"), ("len", "u1", (len(length),)),
                      ("v", "<f4", (k,))])
    rows = np.zeros(len(t_ns), dtype=dtype)
    rows["tag1"] = 0x09  # field 1, fixed64
    rows["t"] = t_ns
    rows["tag2"] = 0x12  # field 2, length-delimited (packed)
    rows["len"] = np.frombuffer(length, dtype="u1")
    rows["v"] = values
    return rows


def _encode_object(t_ns: np.ndarray, cols: np.ndarray, contact: np.ndarray) -> np.ndarray:
    """``pbdlab.ObjectState`` payloads: t_ns, six doubles (fields 2–7) and contact (8)."""
    fields: list[tuple[str, Any]] = [("tag1", "u1"), ("t", "<i8")]
    for f in range(2, 8):
        fields += [(f"tag{f}", "u1"), (f"v{f}", "<f8")]
    fields += [("tag8", "u1"), ("contact", "u1")]
    rows = np.zeros(len(t_ns), dtype=np.dtype(fields))
    rows["tag1"] = 0x09
    rows["t"] = t_ns
    for f in range(2, 8):
        rows[f"tag{f}"] = (f << 3) | 1
        rows[f"v{f}"] = cols[:, f - 2]
    rows["tag8"] = 0x40
    rows["contact"] = contact
    return rows


def write_aligned(path: str | os.PathLike[str], aligned: Aligned, *, rig: str = "bench1",
                  source_metadata: dict[str, dict[str, str]] | None = None) -> int:
    """Write ``aligned`` to ``path``; returns the number of messages written."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    stream = open_output(str(tmp))
    try:
        with stream:
            # zstd's fast level: resampled doubles hardly compress (docs/recorder.md).
            writer = McapWriter(stream, profile=PROFILE, library="pbdlab align", zstd_level=-1,
                                chunk_size=1024 * 1024)
            count = _write(writer, aligned, rig, source_metadata or {})
        os.replace(tmp, path)  # a reader never sees half an aligned file
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise RecordingError(f"cannot write {path}: {exc.strerror or exc}") from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return count


def _write(w: McapWriter, aligned: Aligned, rig: str,
           source_metadata: dict[str, dict[str, str]]) -> int:
    schema_ids: dict[str, int] = {}

    def channel(topic: str, cls: type[Message], meta: dict[str, str]) -> int:
        name = cls.DESCRIPTOR.full_name
        if name not in schema_ids:
            schema_ids[name] = w.register_schema(name, "protobuf",
                                                 schemas.file_descriptor_set(cls))
        return w.register_channel(topic, "protobuf", schema_ids[name], meta)

    t_ns = np.round(aligned.t_s * 1e9).astype(np.int64)
    log_ns = t_ns + np.int64(aligned.zero_unix_ns)
    prefix = f"pbd/{rig}/aligned"
    d = aligned.derived
    contact = np.zeros(len(t_ns), dtype=np.uint8)
    for seg in aligned.segments:
        contact[(aligned.t_s >= seg.start_s) & (aligned.t_s <= seg.end_s)] = 1
    obj_cols = np.column_stack([d["cap_angle_rad"], d["torque_nm"], d["grip_force_n"],
                                d["hand_position_m"]])
    streams: list[tuple[int, np.ndarray, np.ndarray]] = []  # channel, rows, tick indices
    obj_meta: dict[str, str] = {"rate_hz": "100", "units": "rad, N·m, N, m",
                                "clock": "common, t=0 last tap",
                "contact_patches": json.dumps(list(aligned.contact_patches))}
    cid = channel(f"{prefix}/object", schemas.ObjectState, obj_meta)
    streams.append((cid, _encode_object(t_ns, obj_cols, contact), np.arange(len(t_ns))))
    for key, (stream_key, columns, units) in _series_columns(aligned).items():
        values, ok = _series_values(aligned, stream_key)
        idx = np.flatnonzero(ok)
        series_meta = {"rate_hz": "100", "columns": json.dumps(columns), "units": units,
                "clock": "common, t=0 last tap"}
        cid = channel(f"{prefix}/{key}", schemas.Series, series_meta)
        streams.append((cid, _encode_series(t_ns[idx], values[idx]), idx))
    # Messages in time order, one block of ticks of every channel at a time.
    for lo in range(0, len(t_ns), _BLOCK_TICKS):
        hi = lo + _BLOCK_TICKS
        for cid, rows, idx in streams:
            a, b = np.searchsorted(idx, [lo, hi])
            if a == b:
                continue
            ticks = idx[a:b]
            w.add_fixed_messages(cid, log_ns[ticks], rows[a:b], ticks)
    seg_id = channel(f"{prefix}/segments", schemas.Segment, {"labels": "<setup>_<cycle>"})
    for seg in aligned.segments:
        start = int(round(seg.start_s * 1e9))
        msg = schemas.Segment(label=seg.label, setup=seg.setup, trial=seg.trial, cycle=seg.cycle,
                              phase=seg.phase, start_ns=start, end_ns=int(round(seg.end_s * 1e9)))
        log = start + aligned.zero_unix_ns
        w.add_message(seg_id, log, msg.SerializeToString(), log, seg.cycle)
    w.add_metadata("alignment", metadata_json(aligned.report()))
    for name, record in sorted(source_metadata.items()):
        if name in ("session", "sim_ground_truth") or name.startswith("device/"):
            w.add_metadata(name, dict(record))
    w.finish()
    return w.message_count


# --- reading --------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class AlignedFile:
    """An aligned file read back. ``object``: (m,) arrays per ObjectState field on ``t_s``;
    ``series``: per channel (t_s (n,), values (n, k), column names); ``segments`` as dicts;
    ``alignment``: the report (JSON values decoded); ``metadata``: every record, raw."""

    path: Path
    rig: str
    t_s: np.ndarray
    object: dict[str, np.ndarray]
    series: dict[str, tuple[np.ndarray, np.ndarray, list[str]]]
    segments: list[dict[str, Any]]
    alignment: dict[str, Any]
    metadata: dict[str, dict[str, str]]


def read_aligned(path: str | os.PathLike[str], *, with_series: bool = True) -> AlignedFile:
    """Read an aligned file written by :func:`write_aligned`.

    With ``with_series=False`` only the object-state and segment channels are decoded (about a
    quarter of the time; what training needs), and ``series`` comes back empty.
    """
    from mcap.reader import make_reader

    path = Path(path)
    if not path.is_file():
        raise RecordingReadError(f"{path}: no such file")
    obj_rows: list[schemas.ObjectState] = []
    series: dict[str, tuple[list[int], list[list[float]], list[str]]] = {}
    segments: list[dict[str, Any]] = []
    rig = ""
    with path.open("rb") as f:
        try:
            reader = make_reader(f)
            header = reader.get_header()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
            topics = None
            if not with_series:
                summary = reader.get_summary()
                channels = summary.channels.values() if summary is not None else []
                topics = [c.topic for c in channels if c.topic.endswith(("/object", "/segments"))]
            messages = list(reader.iter_messages(topics=topics))
        except Exception as exc:
            raise RecordingReadError(f"{path}: not a readable MCAP file ({exc})") from exc
    if header.profile != PROFILE or "alignment" not in metadata:
        raise RecordingReadError(f"{path}: not an aligned pbdlab file (profile "
                                 f"{header.profile!r}); run pbdlab align on a raw recording")
    for _, channel, message in messages:
        topic = channel.topic
        rig = topic.split("/")[1]
        name = topic.rsplit("/", 1)[-1]
        if name == "object":
            obj_rows.append(schemas.ObjectState.FromString(message.data))
        elif name == "segments":
            seg = schemas.Segment.FromString(message.data)
            segments.append({"label": seg.label, "setup": seg.setup, "trial": seg.trial,
                             "cycle": seg.cycle, "phase": seg.phase,
                             "start_s": seg.start_ns * 1e-9, "end_s": seg.end_ns * 1e-9})
        else:
            msg = schemas.Series.FromString(message.data)
            cols = json.loads(channel.metadata.get("columns", "[]"))
            entry = series.setdefault(name, ([], [], cols))
            entry[0].append(msg.t_ns)
            entry[1].append(list(msg.values))
    obj_rows.sort(key=lambda m: m.t_ns)
    fields = ("cap_angle_rad", "torque_nm", "grip_force_n", "hand_x_m", "hand_y_m", "hand_z_m",
              "contact")
    obj = {f: np.array([getattr(m, f) for m in obj_rows], dtype=np.float64) for f in fields}
    out_series = {}
    for name, (t, v, cols) in series.items():
        order = np.argsort(t)
        out_series[name] = (np.asarray(t, dtype=np.float64)[order] * 1e-9,
                            np.asarray(v, dtype=np.float64).reshape(len(t), -1)[order], cols)
    alignment = {k: _json(v) for k, v in metadata["alignment"].items()}
    return AlignedFile(
        path=path, rig=rig,
        t_s=np.array([m.t_ns for m in obj_rows], dtype=np.float64) * 1e-9,
        object=obj, series=out_series, segments=sorted(segments, key=lambda s: s["cycle"]),
        alignment=alignment, metadata=metadata,
    )


def _json(text: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text
