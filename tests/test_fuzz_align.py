"""Bad input for the aligner (issue 16): a simulated trial's arrays with NaN and infinite
runs, stamps that go backwards, repeat or jump, streams emptied, cut short or left out, and
random alignment parameters. Allowed: an :class:`~recorder.alignment.AlignmentError` (or
another :class:`~learning.errors.PbdlabError`) naming what is wrong, or an aligned result
whose arrays share the grid; never another exception. ``bench/fuzz.py`` runs them longer."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from learning.errors import PbdlabError
from recorder.align import align
from recorder.alignment import Aligned, AlignParams
from recorder.arrays import Poses, RecordingArrays, Skeleton, Tactile, Wrench
from tests.test_fuzz_recordings import HANG_S, ci, one_line, within

STREAMS = ("wrench", "tactile", "skeleton", "cap", "hand")
_VALUES = {Wrench: ("force_n", "torque_nm"), Poses: ("translation_m", "rotation_xyzw"),
           Tactile: ("pressure_kpa",), Skeleton: ("position_m",)}


@dataclass(frozen=True)
class Damage:
    """One change to one stream; positions and lengths are fractions of the stream."""

    stream: str
    kind: str
    at: float
    span: float
    value: float


_KINDS = ("nan", "inf", "constant", "reverse", "swap", "repeat", "jump", "rewind", "receive",
          "empty", "short", "window", "missing", "huge_stamp")


def damages() -> st.SearchStrategy[Damage]:
    return st.builds(Damage, st.sampled_from(STREAMS), st.sampled_from(_KINDS),
                     st.floats(0, 1), st.floats(0, 1),
                     st.sampled_from((0.0, -1.0, 1e-9, 1e9, 2.0**62)) | st.floats(-1e3, 1e3))


def _stream(rec: RecordingArrays, name: str) -> Any:
    return rec.poses.get(name) if name in ("cap", "hand") else getattr(rec, name)


def _with(rec: RecordingArrays, name: str, stream: Any) -> RecordingArrays:
    if name in ("cap", "hand"):
        poses = dict(rec.poses)
        if stream is None:
            poses.pop(name, None)
        else:
            poses[name] = stream
        return replace(rec, poses=poses)
    return replace(rec, **{name: stream})


def _rows(s: Any, sel: Any) -> Any:
    """``s`` with every per-sample array indexed by ``sel``."""
    n = len(s.receive_ns)
    out = {f.name: getattr(s, f.name)[sel] for f in fields(s)
           if isinstance(getattr(s, f.name), np.ndarray) and len(getattr(s, f.name)) == n
           and f.name != "patch_area_mm2"}
    return replace(s, **out)


def apply(rec: RecordingArrays, d: Damage) -> RecordingArrays:
    s = _stream(rec, d.stream)
    if s is None:
        return rec
    n = len(s.receive_ns)
    i = min(int(d.at * n), max(n - 1, 0))
    j = min(n, i + 1 + int(d.span * (n - i)))
    if d.kind == "missing":
        return _with(rec, d.stream, None)
    if d.kind == "empty":
        return _with(rec, d.stream, _rows(s, slice(0, 0)))
    if d.kind == "short":
        return _with(rec, d.stream, _rows(s, slice(0, int(d.span * 40))))
    if d.kind == "window":
        return _with(rec, d.stream, _rows(s, slice(i, j)))
    if not n:
        return rec
    if d.kind in ("nan", "inf", "constant"):
        fill = {"nan": np.nan, "inf": math.copysign(np.inf, d.value)}.get(d.kind, d.value)
        changed = {}
        for name in _VALUES[type(s)]:
            v = getattr(s, name).copy()
            v[i:j] = fill
            changed[name] = v
        return _with(rec, d.stream, replace(s, **changed))
    stamp, receive = s.stamp_ns.copy(), s.receive_ns.copy()
    if d.kind == "reverse":
        stamp[i:j] = stamp[i:j][::-1].copy()
    elif d.kind == "swap":
        stamp[[i, j - 1]] = stamp[[j - 1, i]]
    elif d.kind == "repeat":
        stamp[i:j] = stamp[i]
    elif d.kind == "jump":
        stamp[i:] += np.int64(int(abs(d.value) * 1e9) % 2**62)
    elif d.kind == "rewind":
        stamp[i:] -= np.int64(int(abs(d.value) * 1e9) % 2**62)
    elif d.kind == "huge_stamp":
        stamp[i:j] = np.int64(2**63 - 1) if d.value >= 0 else np.int64(-(2**63))
    elif d.kind == "receive":
        receive[i:j] = receive[i:j][::-1].copy()
    return _with(rec, d.stream, replace(s, stamp_ns=stamp, receive_ns=receive))


_FLOATS = st.sampled_from((0.0, -1.0, math.nan, math.inf, 1e-12, 1e12)) | st.floats(-100, 100)


def params() -> st.SearchStrategy[dict[str, Any]]:
    """Keyword arguments for AlignParams: a few fields, any values, some of the wrong type."""
    names = [f.name for f in fields(AlignParams)]
    value = _FLOATS | st.integers(-3, 12) | st.booleans() | st.none() | st.text(max_size=3) \
        | st.tuples(_FLOATS, _FLOATS, _FLOATS) | st.tuples(_FLOATS)
    return st.dictionaries(st.sampled_from(names), value, max_size=3)


def check_align(rec: RecordingArrays, changes: list[Damage], kwargs: dict[str, Any]) -> str:
    """``align`` on the damaged arrays: an aligned result on one grid, or one line."""
    for d in changes:
        rec = apply(rec, d)
    with within(HANG_S, "align"):
        try:
            p = AlignParams(**kwargs)
        except PbdlabError as exc:
            one_line(exc)
            return "params refused"
        try:
            out = align(rec, p)
        except PbdlabError as exc:
            one_line(exc)
            return "refused"
    _consistent(out)
    return "aligned"


def _consistent(out: Aligned) -> None:
    m = len(out.t_s)
    assert m >= 1 and np.isfinite(out.t_s).all() and (np.diff(out.t_s) > 0).all()
    for group in (out.streams, out.derived, out.valid):
        for name, a in group.items():
            assert len(a) == m, (name, a.shape, m)
    assert math.isfinite(out.duration_s)


# --- the tests ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def trial() -> RecordingArrays:
    from services.sim.recording import simulated_recording

    return simulated_recording("b3c2", 1, 0)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # NaN and inf in, by design
def test_damaged_streams_align_or_are_refused_naming_what_is_wrong(trial: RecordingArrays
                                                                   ) -> None:
    @given(st.lists(damages(), min_size=1, max_size=4))
    @example([Damage("wrench", "nan", 0.0, 1.0, 0.0)])  # a stream of NaN only
    @example([Damage("tactile", "short", 0.0, 0.3, 0.0)])  # 12 samples
    # What fuzzing found. One stamp at the int64 edge, a clock that jumps: grids of 10¹²
    # points (MemoryError) or no grid at all (ValueError in arange).
    @example([Damage("hand", "huge_stamp", 0.5, 0.0, 1.0)])
    @example([Damage("wrench", "huge_stamp", 0.17, 0.56, 0.002)])
    @example([Damage("skeleton", "huge_stamp", 0.12, 0.03, 375.0)])
    @example([Damage("cap", "jump", 0.0, 0.0, 1e9)])  # one body of two off its channel's clock
    @example([Damage("cap", "empty", 0.5, 0.5, 0.0)])  # IndexError resampling nothing
    # the hand path NaN: LinAlgError (SVD) registering the skeleton to it
    @example([Damage("hand", "constant", 0.8, 0.99999, 0.0),
              Damage("hand", "nan", 0.8, 0.99999, 0.0)])
    @example([Damage("skeleton", "repeat", 0.0, 1.0, 0.0)])  # every stamp the same
    @ci(25)
    def prop(changes: list[Damage]) -> None:
        check_align(trial, changes, {})

    prop()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_any_alignment_parameters_are_taken_or_refused_in_one_line(trial: RecordingArrays
                                                                   ) -> None:
    @given(params())
    @example({"cutoff_hz": math.nan})
    @example({"filter_order": 2.5})
    @example({"bottle_axis": (0.0, 0.0, 0.0)})
    @example({"cutoff_hz": 1e-9})  # a singular Butterworth design: LinAlgError in scipy
    @ci(25)
    def prop(kwargs: dict[str, Any]) -> None:
        check_align(trial, [], kwargs)

    prop()


def fuzz_targets(folder: Path) -> dict[str, tuple[st.SearchStrategy[Any], Callable[[Any], str]]]:
    """The properties above by name, as ``bench/fuzz.py`` runs them: (strategy, check)."""
    from services.sim.recording import simulated_recording

    rec = simulated_recording("b3c2", 1, 0)
    return {
        "align.damaged": (st.lists(damages(), min_size=1, max_size=4),
                          lambda ch: check_align(rec, ch, {})),
        "align.params": (st.tuples(st.lists(damages(), max_size=1), params()),
                         lambda a: check_align(rec, *a)),
    }
