"""Rerun layout and logging for an aligned bottle-cap file (thesis Fig. 4-9).

Three stacked plots on one timeline, ``t`` (s on the common clock, t = 0 at the last
synchronisation tap, negative before it): torque about the bottle axis ``/torque`` (N·m), cap
angular displacement ``/cap_angle`` (rad), total grip force ``/grip_force`` (N). Each holds
the whole trial in a neutral grey (``<root>/trial``) and each turning cycle's part again as its
own coloured series (``<root>/cycles/b3c2_1``, ...), one colour per cycle in every plot.
``/scene`` holds the hand path and the moving cap and hand (mocap world, m), ``/segments`` one
text row per cycle at its start, ``/clocks`` one row per channel clock at t = 0.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dashboards.rrd import AXIS_LENGTH_M, StreamLogger, cap_marker, hand_marker, send_properties

if TYPE_CHECKING:
    from recorder.aligned_io import AlignedFile

TIMELINE = "t"
TORQUE = "/torque"
CAP_ANGLE = "/cap_angle"
GRIP_FORCE = "/grip_force"
SCENE = "/scene"
SEGMENTS = "/segments"
CLOCKS = "/clocks"
TRIAL = "trial"  # the whole signal, under each plot's root
CYCLES = "cycles"

# (root, ObjectState field, legend name): the three plots of Fig. 4-9, top to bottom.
SIGNALS = (
    (TORQUE, "torque_nm", "torque about the bottle axis (N·m)"),
    (CAP_ANGLE, "cap_angle_rad", "cap angle (rad)"),
    (GRIP_FORCE, "grip_force_n", "grip force (N)"),
)

PATH_RADIUS_M = 0.002

_NEUTRAL_RGB = (150, 150, 150)
_HAND_RGB = (230, 230, 230)
# Tableau 10: distinct on the viewer's dark background; cycle k gets colour k-1 (mod 10).
TABLEAU10 = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207), (127, 127, 127),
)


def blueprint() -> rrb.Blueprint:
    """Torque, cap angle and grip force stacked on the left; scene, cycles, clocks right."""
    linked = rrb.TimeAxis(link=rrb.components.LinkAxis.LinkToGlobal)
    plots = rrb.Vertical(
        *(
            rrb.TimeSeriesView(name=title, origin=root, axis_x=linked)
            for root, title in (
                (TORQUE, "Exerted torque about the bottle axis (N·m)"),
                (CAP_ANGLE, "Cap angular displacement (rad)"),
                (GRIP_FORCE, "Total grip force (N)"),
            )
        )
    )
    side = rrb.Vertical(
        rrb.Spatial3DView(name="Hand path and cap (mocap world)", origin=SCENE),
        rrb.TextLogView(name="Turning cycles", origin=SEGMENTS),
        rrb.TextLogView(name="Channel clocks (vs reference, at t = 0)", origin=CLOCKS),
        row_shares=[3, 2, 2],
    )
    return rrb.Blueprint(
        rrb.Horizontal(plots, side, column_shares=[3, 2]),
        rrb.TimePanel(timeline=TIMELINE),
    )


def cycle_color(cycle: int) -> tuple[int, int, int]:
    """The colour of cycle ``cycle`` (1-based) in every plot and in the scene."""
    return TABLEAU10[(cycle - 1) % len(TABLEAU10)]


def log_aligned(rec: rr.RecordingStream, data: AlignedFile, *, strict: bool | None = None) -> None:
    """Log an aligned file into ``rec`` column by column (one ``send_columns`` per series).

    ``strict`` as in Rerun: True raises on data it cannot log; None or False warns and goes on.
    """
    out = _Logger(rec, strict)
    session = data.metadata.get("session", {})
    rec.send_recording_name(f"{session.get('session_id') or data.path.stem} (aligned)")
    send_properties(rec, data.metadata)
    t_ns = _ns(data.t_s)
    for root, field, name in SIGNALS:
        _log_signal(out, root, t_ns, data.object[field], name, data.segments)
    _log_scene(out, data, t_ns)
    _log_segments(out, data.segments)
    _log_clocks(out, data.alignment)


@dataclass(frozen=True)
class _Logger(StreamLogger):
    """A stream logger that also sends columns on the common clock ``t``."""

    def columns(self, path: str, t_ns: np.ndarray, columns: rr.ComponentColumnList) -> None:
        index = [rr.TimeColumn(TIMELINE, duration=t_ns.astype("timedelta64[ns]"))]
        self.rec.send_columns(path, index, columns, strict=self.strict)


def _ns(t_s: np.ndarray | float) -> np.ndarray:
    """Common-clock seconds as int64 ns (the file stores ns; this recovers them exactly)."""
    return np.round(np.asarray(t_s, dtype=np.float64) * 1e9).astype(np.int64)


def _scalars(out: _Logger, path: str, t_ns: np.ndarray, values: np.ndarray) -> None:
    """Finite values as a scalar series; a Clear at the first tick of each gap breaks the line
    there (Rerun's plots draw clears as holes), instead of bridging it."""
    ok = np.isfinite(values)
    if ok.any():
        out.columns(path, t_ns[ok], rr.Scalars.columns(scalars=values[ok]))
    gap_starts = np.flatnonzero(~ok & np.concatenate([[True], ok[:-1]]))
    if len(gap_starts):
        clears = rr.Clear.columns(is_recursive=[False] * len(gap_starts))
        out.columns(path, t_ns[gap_starts], clears)


def _in_segment(t_ns: np.ndarray, seg: dict[str, Any]) -> np.ndarray:
    """Ticks inside a cycle, both ends included (as the aligned file's ``contact`` flag)."""
    start, end = _ns(seg["start_s"]), _ns(seg["end_s"])
    return (t_ns >= start) & (t_ns <= end)


def _log_signal(out: _Logger, root: str, t_ns: np.ndarray, values: np.ndarray, name: str,
                segments: list[dict[str, Any]]) -> None:
    whole = f"{root}/{TRIAL}"
    out.static(whole, rr.SeriesLines(names=name, colors=[_NEUTRAL_RGB], widths=1.5))
    _scalars(out, whole, t_ns, values)
    for seg in segments:
        path = f"{root}/{CYCLES}/{seg['label']}"
        out.static(path, rr.SeriesLines(names=seg["label"], colors=[cycle_color(seg["cycle"])],
                                        widths=3.0))
        inside = _in_segment(t_ns, seg)
        _scalars(out, path, t_ns[inside], values[inside])


def _strips(points: np.ndarray) -> list[np.ndarray]:
    """Runs of finite rows of an (n, 3) path, so a gap is not drawn as a straight line."""
    ok = np.isfinite(points).all(axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(np.int8), [0]])))
    return [points[a:b] for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a > 1]


def _log_scene(out: _Logger, data: AlignedFile, t_ns: np.ndarray) -> None:
    out.static(SCENE, rr.TransformAxes3D(AXIS_LENGTH_M * 3))
    hand = np.column_stack([data.object[f"hand_{a}_m"] for a in "xyz"])
    trial = _strips(hand)
    if trial:
        out.static(f"{SCENE}/hand_path/{TRIAL}", rr.LineStrips3D(
            trial, radii=PATH_RADIUS_M / 2, colors=[_NEUTRAL_RGB]))
    for seg in data.segments:
        strips = _strips(hand[_in_segment(t_ns, seg)])
        if strips:
            out.static(f"{SCENE}/hand_path/{CYCLES}/{seg['label']}", rr.LineStrips3D(
                strips, radii=PATH_RADIUS_M, colors=[cycle_color(seg["cycle"])],
                labels=[seg["label"]] * len(strips), show_labels=False))
    bodies: dict[str, rr.AsComponents] = {
        "cap": cap_marker(),
        "hand": hand_marker("hand", _HAND_RGB),
    }
    for body, marker in bodies.items():
        if body not in data.series:
            continue
        t_s, values, _ = data.series[body]  # x, y, z, qx, qy, qz, qw; gap ticks absent
        path = f"{SCENE}/{body}"
        out.static(path, marker, rr.TransformAxes3D(AXIS_LENGTH_M))
        columns = rr.Transform3D.columns(translation=values[:, :3], quaternion=values[:, 3:7])
        out.columns(path, _ns(t_s), columns)


def _log_segments(out: _Logger, segments: list[dict[str, Any]]) -> None:
    if not segments:
        return
    text = [
        f"{s['label']}  phase {s['phase']}  {s['start_s']:+.3f} s → {s['end_s']:+.3f} s "
        f"({s['end_s'] - s['start_s']:.3f} s)"
        for s in segments
    ]
    columns = rr.TextLog.columns(text=text, level=["INFO"] * len(text),
                                 color=[cycle_color(s["cycle"]) for s in segments])
    out.columns(SEGMENTS, _ns(np.array([s["start_s"] for s in segments])), columns)


def _log_clocks(out: _Logger, alignment: dict[str, Any]) -> None:
    channels = alignment.get("channels")
    if not isinstance(channels, dict) or not channels:
        return
    reference = alignment.get("reference")
    text = [_clock_line(name, c, name == reference) for name, c in channels.items()]
    columns = rr.TextLog.columns(text=text, level=["INFO"] * len(text))
    out.columns(CLOCKS, np.zeros(len(text), dtype=np.int64), columns)


def _clock_line(name: str, c: dict[str, Any], is_reference: bool) -> str:
    drift = c.get("drift_ppm")
    drift_text = "no end taps" if drift is None else f"drift {drift:+.1f} ppm"
    residual_ms = 1e3 * float(c.get("residual_s") or 0.0)
    role = " (reference)" if is_reference else ""
    return (f"{name}{role}: offset {float(c.get('offset_s', 0.0)):+.6f} s, {drift_text}, "
            f"residual {residual_ms:.2f} ms, {len(c.get('pulse_times_s', []))} pulses, "
            f"{c.get('method', '?')}")
