"""Rerun layout and logging for a robot run opening a bottle (thesis Figs. 4-13 to 4-16).

The cap's accumulated displacement, the torque on the bottle's sensor, the grip force and
each module's responsibility factor, every turning cycle its own coloured series
(``/torque/cycles/3``). Rerun plots against the time panel's timeline, so every turning tick
is on two: ``displacement_mrad`` (the cap's accumulated displacement, milliradians; the
default, for torque and responsibilities against displacement as in Figs. 4-13 to 4-16) and
``t`` (s since the run started; the cap displacement plot needs it). ``/cycles`` has one text
row per cycle (dominant module, peak torque).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dashboards.aligned import cycle_color
from dashboards.rrd import StreamLogger, write_rrd

TIME = "t"
DISPLACEMENT = "displacement_mrad"
CAP = "/cap_displacement"
TORQUE = "/torque"
RESPONSIBILITY = "/responsibility"
GRIP = "/grip_force"
CYCLES = "/cycles"

# Module colours: the thesis' clusters 1, 2, 3 in red, green, blue, then more.
_MODULE_RGB = ((214, 39, 40), (44, 160, 44), (31, 119, 180), (255, 127, 14), (148, 103, 189))


def _whole_run() -> list[rrb.VisibleTimeRange]:
    """Every tick on either timeline, not the window around the cursor (Rerun's default for
    a sequence timeline), so all the cycles show at once."""
    return [rrb.VisibleTimeRange(timeline, start=rrb.TimeRangeBoundary.infinite(),
                                 end=rrb.TimeRangeBoundary.infinite())
            for timeline in (DISPLACEMENT, TIME)]


def _whole_axis() -> rrb.TimeAxis:
    """The x axis over every tick: a live view otherwise follows the newest one."""
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=rrb.TimeRangeBoundary.infinite(),
                                                 end=rrb.TimeRangeBoundary.infinite()))


def blueprint() -> rrb.Blueprint:
    """Displacement over time on top; torque and responsibilities over displacement below.

    The cap's displacement is plotted on ``t`` only: it shows when the time panel is on
    ``t`` (the view's name says so); the other plots show on either timeline."""
    whole = _whole_run()
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.TimeSeriesView(name="Cap displacement (rad) over time (s; time panel on t)",
                               origin=CAP, time_ranges=whole, axis_x=_whole_axis()),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="Torque (N·m) over displacement (mrad)", origin=TORQUE,
                                   time_ranges=whole, axis_x=_whole_axis()),
                rrb.TimeSeriesView(name="Responsibility factors over displacement (mrad)",
                                   origin=RESPONSIBILITY, time_ranges=whole, axis_x=_whole_axis()),
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="Grip force (N) over displacement (mrad)", origin=GRIP,
                                   time_ranges=whole, axis_x=_whole_axis()),
                rrb.TextLogView(name="Cycles", origin=CYCLES),
            ),
            row_shares=[2, 3, 2],
        ),
        rrb.TimePanel(timeline=DISPLACEMENT),
    )


def module_color(k: int) -> tuple[int, int, int]:
    """Colour of module ``k`` (0-based) in the responsibility plot."""
    return _MODULE_RGB[k % len(_MODULE_RGB)]


def log_run(rec: rr.RecordingStream, *, t_s: np.ndarray, cap_rad: np.ndarray,
            cycle: np.ndarray, turning: np.ndarray, torque_nm: np.ndarray, grip_n: np.ndarray,
            responsibilities: np.ndarray, module_names: Sequence[str],
            cycle_notes: Sequence[str], strict: bool | None = None) -> None:
    """Log one run column by column.

    Arrays are per control tick (n,): ``t_s`` s, ``cap_rad`` the cap's accumulated
    displacement (rad), ``cycle`` the 1-based cycle, ``turning`` whether the hand turned in
    that tick, ``torque_nm``, ``grip_n``; ``responsibilities`` (n, K). ``cycle_notes`` has
    one line per cycle.
    """
    out = StreamLogger(rec, strict)
    log_ticks(out, t_s=t_s, cap_rad=cap_rad, cycle=cycle, turning=turning, torque_nm=torque_nm,
              grip_n=grip_n, responsibilities=responsibilities, module_names=module_names)
    if len(cycle_notes):
        t = np.asarray(t_s, dtype=np.float64)
        starts = [float(t[np.argmax(np.asarray(cycle) == k + 1)]) for k in range(len(cycle_notes))]
        log_cycle_notes(out, starts, cycle_notes)


def log_ticks(out: StreamLogger, *, t_s: np.ndarray, cap_rad: np.ndarray, cycle: np.ndarray,
              turning: np.ndarray, torque_nm: np.ndarray, grip_n: np.ndarray,
              responsibilities: np.ndarray, module_names: Sequence[str]) -> None:
    """The ticks of a run, or of a batch of one (a live view's), as :func:`log_run` says."""
    rec, strict = out.rec, out.strict
    t = np.asarray(t_s, dtype=np.float64)
    time_index = [rr.TimeColumn(TIME, duration=np.round(t * 1e9).astype("timedelta64[ns]"))]
    out.static(CAP, rr.SeriesLines(names="cap displacement (rad)", colors=[(200, 60, 60)]))
    rec.send_columns(CAP, time_index, rr.Scalars.columns(scalars=cap_rad), strict=strict)
    mrad = np.round(np.asarray(cap_rad) * 1e3).astype(np.int64)
    turning = np.asarray(turning, dtype=bool)
    t_ns = np.round(t * 1e9).astype("timedelta64[ns]")
    for k in np.unique(np.asarray(cycle)[turning]):
        m = turning & (np.asarray(cycle) == k)
        index = [rr.TimeColumn(DISPLACEMENT, sequence=mrad[m]),
                 rr.TimeColumn(TIME, duration=t_ns[m])]
        for root, values, unit in ((TORQUE, torque_nm, "N·m"), (GRIP, grip_n, "N")):
            path = f"{root}/cycles/{int(k)}"
            out.static(path, rr.SeriesLines(names=f"cycle {int(k)} ({unit})",
                                            colors=[cycle_color(int(k))]))
            rec.send_columns(path, index, rr.Scalars.columns(scalars=np.asarray(values)[m]),
                             strict=strict)
        for j, name in enumerate(module_names):
            path = f"{RESPONSIBILITY}/{name}/cycle_{int(k)}"
            out.static(path, rr.SeriesLines(names=name, colors=[module_color(j)]))
            rec.send_columns(path, index,
                             rr.Scalars.columns(scalars=np.asarray(responsibilities)[m, j]),
                             strict=strict)


def log_cycle_notes(out: StreamLogger, start_s: Sequence[float], notes: Sequence[str]) -> None:
    """One text row per cycle at its start (s since the run started)."""
    starts = np.round(np.asarray(start_s, dtype=np.float64) * 1e9).astype("timedelta64[ns]")
    out.rec.send_columns(CYCLES, [rr.TimeColumn(TIME, duration=starts)],
                         rr.TextLog.columns(text=list(notes), level=["INFO"] * len(notes)),
                         strict=out.strict)


def write_run_rrd(path: str, title: str, **arrays: object) -> None:
    """Save a run as ``.rrd`` with :func:`blueprint` as its default layout."""
    write_rrd(path, "pbdlab-run", title, blueprint(), log_run, **arrays)
