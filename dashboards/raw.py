"""Rerun layout and logging for a raw bottle-cap recording.

Entities: ``/ft/{force,torque}_{x,y,z}`` (N, N·m), ``/tactile/sum`` (N),
``/tactile/pressure_kpa`` (kPa, one series per patch), ``/mocap/<body>`` (poses in the mocap
world, m), ``/kinect/skeleton`` (joint points in the camera frame, m), ``/session`` (events).
Everything is on one timeline, ``receive_time``: host receive time since the first message.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dashboards.rrd import AXIS_LENGTH_M, StreamLogger, cap_marker, hand_marker, send_properties

if TYPE_CHECKING:
    from recorder.arrays import Events, Poses, RecordingArrays, Skeleton, Tactile, Wrench

RECEIVE_TIME = "receive_time"
TORQUE_Z = "/ft/torque_z"
FORCE_Z = "/ft/force_z"
TACTILE_SUM = "/tactile/sum"
TACTILE_PATCHES = "/tactile/pressure_kpa"
SKELETON = "/kinect/skeleton"

JOINT_RADIUS_M = 0.02

_TRACKED_RGB = (80, 200, 120)
_INFERRED_RGB = (230, 170, 60)


def blueprint() -> rrb.Blueprint:
    """Torque, force and tactile plots on the left; cap, hand and skeleton on the right."""
    plots = rrb.Vertical(
        rrb.TimeSeriesView(name="Torque about the bottle axis (N·m)", contents=[TORQUE_Z]),
        rrb.TimeSeriesView(name="Push and grip force (N)", contents=[FORCE_Z, TACTILE_SUM]),
        rrb.Tabs(
            rrb.TimeSeriesView(name="Tactile sum (N)", contents=[TACTILE_SUM]),
            rrb.TimeSeriesView(name="Tactile patches (kPa)", contents=[TACTILE_PATCHES]),
        ),
    )
    scenes = rrb.Vertical(
        rrb.Tabs(
            rrb.Spatial3DView(name="Cap and hand (mocap)", origin="/mocap"),
            rrb.Spatial3DView(name="Skeleton (Kinect)", origin="/kinect"),
        ),
        rrb.TextLogView(name="Session", origin="/session"),
        row_shares=[4, 1],
    )
    return rrb.Blueprint(
        rrb.Horizontal(plots, scenes, column_shares=[3, 2]),
        rrb.TimePanel(timeline=RECEIVE_TIME),
    )


def log_recording(
    rec: rr.RecordingStream, data: RecordingArrays, *, strict: bool | None = None
) -> None:
    """Log decoded arrays into ``rec`` column by column (one ``send_columns`` per series).

    ``strict`` as in Rerun: True raises on data it cannot log; None or False warns and goes on.
    """
    out = ColumnLogger(rec, strict, data.start_ns)
    session = data.metadata.get("session", {})
    rec.send_recording_name(session.get("session_id") or data.path.stem)
    rec.send_recording_start_time_nanos(data.start_ns)
    send_properties(rec, data.metadata)
    log_streams(out, wrench=data.wrench, tactile=data.tactile, poses=data.poses,
                skeleton=data.skeleton, events=data.events)


def log_streams(out: ColumnLogger, *, wrench: Wrench | None = None,
                tactile: Tactile | None = None, poses: Mapping[str, Poses] | None = None,
                skeleton: Skeleton | None = None, events: Events | None = None) -> None:
    """Log the streams given, each column by column: a whole file's, or a batch of a live view
    (dashboards.live, whose logger sends each static archetype once)."""
    if wrench is not None:
        _log_wrench(out, wrench)
    if tactile is not None:
        _log_tactile(out, tactile)
    if poses is not None:
        out.static("/mocap", rr.TransformAxes3D(AXIS_LENGTH_M * 3))
        for body, p in sorted(poses.items()):
            _log_poses(out, body, p)
    if skeleton is not None:
        _log_skeleton(out, skeleton)
    if events is not None:
        _log_events(out, events)


@dataclass(frozen=True)
class ColumnLogger(StreamLogger):
    """A stream logger that also sends columns on receive time since ``start_ns`` (unix ns)."""

    start_ns: int

    def columns(self, path: str, receive_ns: np.ndarray, columns: rr.ComponentColumnList) -> None:
        since_start = (receive_ns - self.start_ns).astype("timedelta64[ns]")
        index = [rr.TimeColumn(RECEIVE_TIME, duration=since_start)]
        self.rec.send_columns(path, index, columns, strict=self.strict)


# The static archetypes are built once per name: the live view logs every batch, and
# building them was a tenth of its drain (py-spy, b3c2 at the rig's rate).
@functools.lru_cache(maxsize=256)
def _series_lines(*names: str) -> rr.SeriesLines:
    return rr.SeriesLines(names=names[0] if len(names) == 1 else list(names))


@functools.lru_cache(maxsize=16)
def _joint_context(*joint_names: str) -> rr.AnnotationContext:
    """Joint names in one annotation context; each point carries only its joint index."""
    joints = rr.ClassDescription(info=(0, "joint"),
                                 keypoint_annotations=list(enumerate(joint_names)))
    return rr.AnnotationContext([joints])


def _log_wrench(out: ColumnLogger, w: Wrench) -> None:
    for quantity, values, unit in (("force", w.force_n, "N"), ("torque", w.torque_nm, "N·m")):
        for axis, column in zip("xyz", values.T, strict=True):
            path = f"/ft/{quantity}_{axis}"
            out.static(path, _series_lines(f"{quantity}_{axis} ({unit})"))
            out.columns(path, w.receive_ns, rr.Scalars.columns(scalars=column))


def _log_tactile(out: ColumnLogger, t: Tactile) -> None:
    n_frames, n_patches = t.pressure_kpa.shape
    total = t.total_force_n()
    if total is not None:
        out.static(TACTILE_SUM, _series_lines("tactile Σ p·A (N)"))
        out.columns(TACTILE_SUM, t.receive_ns, rr.Scalars.columns(scalars=total))
    if n_patches:
        out.static(TACTILE_PATCHES, _series_lines(*t.patch_names))
        columns = rr.Scalars.columns(scalars=t.pressure_kpa.astype(np.float64).ravel())
        lengths = np.full(n_frames, n_patches)
        out.columns(TACTILE_PATCHES, t.receive_ns, columns.partition(lengths=lengths))


def _log_poses(out: ColumnLogger, body: str, p: Poses) -> None:
    path = f"/mocap/{body}"
    marker: rr.Boxes3D | rr.Points3D
    marker = cap_marker(body) if body == "cap" else hand_marker(body)
    out.static(path, marker, rr.TransformAxes3D(AXIS_LENGTH_M))
    columns = rr.Transform3D.columns(translation=p.translation_m, quaternion=p.rotation_xyzw)
    out.columns(path, p.receive_ns, columns)


def _log_skeleton(out: ColumnLogger, s: Skeleton) -> None:
    path = SKELETON
    out.static(path, _joint_context(*s.joint_names))
    seen = (s.state > 0) & np.isfinite(s.position_m).all(axis=2)
    frame, joint = np.nonzero(seen)
    tracked = s.state[frame, joint] == 2
    colors = np.where(tracked[:, None], _TRACKED_RGB, _INFERRED_RGB).astype(np.uint8)
    columns = rr.Points3D.columns(
        positions=s.position_m[frame, joint],
        colors=colors,
        radii=np.full(len(frame), JOINT_RADIUS_M, dtype=np.float32),
        class_ids=np.zeros(len(frame), dtype=np.uint16),
        keypoint_ids=joint.astype(np.uint16),
    )
    out.columns(path, s.receive_ns, columns.partition(lengths=seen.sum(axis=1)))


def _log_events(out: ColumnLogger, e: Events) -> None:
    columns = rr.TextLog.columns(text=list(e.text), level=["INFO"] * len(e.text))
    out.columns("/session", e.receive_ns, columns)
