"""Tap-synchronised alignment of a raw recording (thesis §4.3.1–4.3.2): :func:`align`.

Steps, one module each: tap signals and tap triples per channel (:mod:`recorder.tap_search`,
pulse fits in :mod:`recorder.taps`); channel clocks from the pulses (:mod:`recorder.clocks`,
the skeleton's refined by :mod:`recorder.registration`); every stream resampled to 100 Hz on
the common clock, low-passed, and the derived signals (:mod:`recorder.streams`, primitives in
:mod:`recorder.resample`); turning cycles (:mod:`recorder.segments`). The parameters and the
result are :mod:`recorder.alignment`. docs/recorder.md tells the method in full.

Units: s, N, N·m, m, rad, kPa. Device stamps stay int64 ns until they are put on the common
clock.
"""

from __future__ import annotations

import numpy as np

from recorder.alignment import Aligned, AlignmentError, AlignParams
from recorder.arrays import RecordingArrays
from recorder.clocks import fit_clocks, skeleton_clock
from recorder.resample import RATE_HZ, gap_runs
from recorder.segments import cycle_segments
from recorder.streams import derived_signals, resample_streams
from recorder.tap_search import channel_signals, find_taps

__all__ = ["align"]


def align(rec: RecordingArrays, params: AlignParams | None = None) -> Aligned:
    """Align one raw recording; raises AlignmentError naming the file, channel and finding."""
    params = params or AlignParams()
    where = str(rec.path)
    signals = channel_signals(rec)
    ref, taps = find_taps(signals, params, where)
    clocks = fit_clocks(signals, taps, ref)
    notes = []
    if "kinect" in signals:
        clocks["kinect"] = skeleton_clock(rec, signals["kinect"], clocks, clocks[ref], params,
                                          where)
    missing_end = [n for n in clocks if clocks[n].drift_ppm is None]
    if taps[ref].end is not None and missing_end:
        notes.append(f"no end taps matched in {', '.join(missing_end)}: offset only")

    streams, valid, t_src = resample_streams(rec, clocks, params)
    grid = streams.pop("grid_over")
    if len(grid) < 2:
        raise AlignmentError(f"{where}: the streams span {len(grid)} point(s) of the "
                             f"{RATE_HZ:g} Hz grid; nothing to align")
    axis = np.asarray(params.bottle_axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    end_taps = taps[ref].end
    first_end_s = (end_taps[0].time_s - taps[ref].start[2].time_s) if end_taps else np.inf
    lo_s, hi_s = 0.1, min(float(grid[-1]), first_end_s - 0.1)
    derived, patches = derived_signals(rec, streams, valid, t_src, grid, axis, params, lo_s, hi_s)

    setup = rec.metadata.get("session", {}).get("setup", "") or "unknown"
    trial = int(rec.metadata.get("session", {}).get("trial", "0") or 0)
    segments = cycle_segments(grid, derived["grip_force_n"], params, lo_s, hi_s, setup, trial)
    if not segments:
        notes.append("no turning cycle found: the grip force never held the cap")
    assert rec.tactile is not None
    return Aligned(
        source=where,
        setup=setup,
        trial=trial,
        session_id=rec.metadata.get("session", {}).get("session_id", rec.path.stem),
        t_s=grid,
        streams=streams,
        derived=derived,
        valid=valid,
        gaps={k: gap_runs(grid, v) for k, v in valid.items()},
        clocks=clocks,
        reference=ref,
        segments=segments,
        contact_patches=patches,
        patch_names=rec.tactile.patch_names,
        joint_names=rec.skeleton.joint_names if rec.skeleton is not None else (),
        params=params,
        zero_unix_ns=clocks[ref].zero_ns,
        duration_s=float(grid[-1] - grid[0]),
        notes=notes,
    )
