"""Turning cycles {s, τ, F} from a folder of aligned recordings (thesis §4.3.2–4.3.3).

A dataset folder is what ``pbdlab align DIR --out OUT`` writes: ``*.aligned.mcap`` files (and
an ``index.json``, not needed here). From every file the first ``n_cycles`` turning cycles
are taken; in each, s is the cap's displacement since the cycle's first tick (rad), τ the
torque about the bottle axis (N·m) and F the grip force (N), at 100 Hz.

Short source dropouts leave NaN ticks in the aligned signals. A run of at most
``max_gap_s`` inside a cycle is bridged linearly in time (the low-pass already limits what
can happen within it); one at most as long at the cycle's first or last ticks (where the
hand is only touching the cap) is trimmed off the cycle. A longer run is an error that names
the file, the cycle, the signal and the time, because bridging it would invent data.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from learning.errors import PbdlabError
from services.trainer.artifact import file_sha256

__all__ = ["Cycle", "DatasetError", "Dataset", "load_cycles"]

_SIGNALS = (("cap_angle_rad", "cap angle"), ("torque_nm", "torque"), ("grip_force_n", "grip force"))


class DatasetError(PbdlabError):
    """A dataset folder cannot be trained on: missing files, too few setups, bad cycles."""


@dataclass(frozen=True, eq=False)
class Cycle:
    """One turning cycle. ``data`` (n, 3): s rad, τ N·m, F N at 100 Hz from ``start_s``."""

    label: str  # <setup>_<k>
    setup: str
    trial: int
    cycle: int
    session_id: str  # <setup>_t<trial>
    file: str
    start_s: float
    data: np.ndarray = field(repr=False)
    bridged_ticks: int = 0

    @property
    def phase(self) -> str:
        """``I`` for the first cycle (static friction), ``II`` after."""
        return "I" if self.cycle == 1 else "II"


@dataclass(frozen=True, eq=False)
class Dataset:
    """Cycles ordered by setup, trial, cycle; ``files`` = (path, sha256) of every file read."""

    cycles: list[Cycle]
    files: list[tuple[Path, str]]

    @property
    def setups(self) -> list[str]:
        return sorted({c.setup for c in self.cycles})


def _edges(values: np.ndarray, t_s: np.ndarray, max_gap_s: float, where: str) -> slice:
    """The ticks left once NaN runs at the cycle's ends (at most ``max_gap_s`` each) go."""
    ok = np.flatnonzero(np.isfinite(values))
    if len(ok) < 3:
        raise DatasetError(f"{where}: no data in the cycle (t = {t_s[0]:.2f}–{t_s[-1]:.2f} s)")
    lo, hi = int(ok[0]), int(ok[-1])
    for side, span in (("start", t_s[lo] - t_s[0]), ("end", t_s[-1] - t_s[hi])):
        if span > max_gap_s:
            raise DatasetError(f"{where}: no data for {span:.3f} s at the cycle's {side} "
                               f"(t = {t_s[0] if side == 'start' else t_s[hi]:.2f} s), longer "
                               f"than the {max_gap_s:.3f} s that may be trimmed")
    return slice(lo, hi + 1)


def _bridge(values: np.ndarray, t_s: np.ndarray, max_gap_s: float, where: str) -> tuple[
        np.ndarray, int]:
    """Interior NaN runs of at most ``max_gap_s`` filled linearly; the count filled."""
    bad = ~np.isfinite(values)
    if not bad.any():
        return values, 0
    idx = np.flatnonzero(bad)
    for run in np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1):
        first, last = int(run[0]), int(run[-1])
        span = t_s[last + 1] - t_s[first - 1]
        if span > max_gap_s:
            raise DatasetError(f"{where}: NaN gap of {span:.3f} s at t = {t_s[first]:.2f} s, "
                               f"longer than the {max_gap_s:.3f} s that may be bridged")
    good = ~bad
    out = values.copy()
    out[bad] = np.interp(t_s[bad], t_s[good], values[good])
    return out, int(bad.sum())


def _file_cycles(path: Path, n_cycles: int, max_gap_s: float) -> list[Cycle]:
    from recorder.aligned_io import read_aligned
    from recorder.reading import RecordingReadError

    try:
        f = read_aligned(path, with_series=False)
    except RecordingReadError as exc:
        raise DatasetError(str(exc)) from None
    if len(f.segments) < n_cycles:
        raise DatasetError(f"{path.name}: {len(f.segments)} turning cycles, the training "
                           f"takes the first {n_cycles} of every trial")
    out = []
    for seg in f.segments[:n_cycles]:
        inside = (f.t_s >= seg["start_s"]) & (f.t_s <= seg["end_s"])
        t = f.t_s[inside]
        if len(t) < 3:
            raise DatasetError(f"{path.name} cycle {seg['label']}: {len(t)} ticks")
        where = f"{path.name} cycle {seg['label']}"
        keep = slice(0, len(t))
        for key, name in _SIGNALS:
            e = _edges(f.object[key][inside], t, max_gap_s, f"{where} {name}")
            keep = slice(max(keep.start, e.start), min(keep.stop, e.stop))
        t = t[keep]
        cols, bridged = [], 0
        for key, name in _SIGNALS:
            v, n = _bridge(f.object[key][inside][keep], t, max_gap_s, f"{where} {name}")
            cols.append(v)
            bridged += n
        cols[0] = cols[0] - cols[0][0]
        session = f"{seg['setup']}_t{seg['trial']}"
        out.append(Cycle(seg["label"], seg["setup"], int(seg["trial"]), int(seg["cycle"]),
                         session, path.name, float(t[0]), np.column_stack(cols), bridged))
    return out


def load_cycles(folder: Path, *, n_cycles: int = 4, max_gap_s: float = 0.1,
                setups: Sequence[str] | None = None, min_setups: int = 2) -> Dataset:
    """Read the first ``n_cycles`` cycles of every ``*.aligned.mcap`` in ``folder``.

    Raises :class:`DatasetError` when the folder holds no aligned files, a file cannot be
    read or has too few cycles, a cycle has an unbridgeable gap, or fewer than
    ``min_setups`` setups remain (modules are told apart by comparing setups).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise DatasetError(f"{folder}: not a folder")
    paths = sorted(folder.glob("*.aligned.mcap"))
    if not paths:
        hint = (" (it holds raw recordings: run pbdlab align on it first)"
                if any(folder.glob("*.raw.mcap")) else "")
        raise DatasetError(f"{folder}: no *.aligned.mcap files{hint}")
    cycles: list[Cycle] = []
    files = []
    for p in paths:
        got = _file_cycles(p, n_cycles, max_gap_s)
        if setups is not None and got[0].setup not in setups:
            continue
        cycles += got
        files.append((p, file_sha256(p)))
    found = sorted({c.setup for c in cycles})
    if len(found) < min_setups:
        raise DatasetError(f"{folder}: segments of {len(found)} setup(s) only "
                           f"({', '.join(found) or 'none'}); clustering compares setups, "
                           f"give at least {min_setups}")
    cycles.sort(key=lambda c: (c.setup, c.trial, c.cycle))
    return Dataset(cycles, files)
