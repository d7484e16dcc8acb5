"""Tap-synchronised alignment of a raw recording (thesis §4.3.1–4.3.2).

Steps, each a function of arrays:

1. **Taps.** In every channel (device) the three synchronisation taps are found as a triple of
   pulses: Fz in the force-torque sensor, the hand marker's dip in mocap, the summed pressure
   in the tactile glove, the arm's dip in the Kinect skeleton. Each pulse is timed on the raw
   samples by a pulse-shape fit (:mod:`recorder.taps`). A second triple at the end, where the
   session has one, gives the drift.
2. **Clocks.** The channel with the most precise pulses is the reference; t = 0 is its last
   start pulse. Each other channel's pulse times are fitted to the reference's by a line
   (offset; and rate where there are two triples), with the residual of that fit. A skeleton's
   30 Hz dips through centimetre noise time a tap only to ~10 ms, so its offset is refined by
   registering its hand trajectory to the (already aligned) mocap hand.
3. **Resampling** to 100 Hz on the common clock: linear for scalars, slerp for rotations;
   grid points inside a gap longer than ``max_gap_samples`` source periods stay NaN.
4. **Filtering**: zero-phase Butterworth low-pass (``sosfiltfilt``) on each run between gaps.
5. **Derived signals** (§4.2.2): cap angle about the bottle axis (unwrapped), torque about it,
   total grip force over the patches in contact, hand position.
6. **Segmentation**: turning cycles where the grip force says the hand holds the cap, labelled
   ``<setup>_<k>``; phase I is cycle 1, phase II the rest.

Steps 3–4 live in :mod:`recorder.resample`, the hand-path registration of step 2 in
:mod:`recorder.registration`, the pulse fits of step 1 in :mod:`recorder.taps`.

Units: s, N, N·m, m, rad, kPa. Device stamps stay int64 ns until they are put on the common
clock, so float precision never limits the offset.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from functools import cached_property
from typing import Any

import numpy as np

from learning.errors import PbdlabError
from recorder import registration
from recorder.reading import RecordingArrays
from recorder.resample import (
    RATE_HZ,
    cap_angle,
    gap_runs,
    grid_over,
    lowpass,
    resample_linear,
    resample_rotation,
    sign_continuity,
)
from recorder.taps import Pulse, PulseSpec, find_triples, fit_pulse, pulse_candidates

__all__ = [
    "AlignParams",
    "AlignmentError",
    "Aligned",
    "ChannelClock",
    "Segment",
    "align",
    "tap_signals",
]

REQUIRED = ("ft", "mocap", "tactile")
CHANNELS = ("ft", "mocap", "tactile", "kinect")
_ARM_JOINTS = ("hand_right", "wrist_right")


class AlignmentError(PbdlabError, ValueError):
    """A recording cannot be aligned; the message names the file, the channel and the finding."""


@dataclass(frozen=True)
class AlignParams:
    """Alignment settings; every one is written to the aligned file's ``alignment`` record.

    ``cutoff_hz``/``filter_order``: zero-phase Butterworth low-pass after resampling.
    ``max_gap_samples``: a gap longer than this many source periods stays a gap.
    ``search_s``: taps are looked for in the first and last ``search_s`` of each channel.
    ``contact_kpa``: a patch whose pressure reaches this is in the grasp.
    ``grip_on_n``/``grip_off_n``: contact hysteresis on the total grip force above its idle
    level.
    ``min_cycle_s``/``merge_s``: shortest cycle kept; contact breaks shorter than this merge.
    ``bottle_axis``: the bottle axis in the mocap world frame (the F/T frame is aligned to it).
    ``refine_skeleton``: register the skeleton's hand path to the mocap hand after the taps.
    ``skeleton_drift_prior_ppm``: σ of the prior on the skeleton clock's drift in that
    registration (0: the skeleton runs at the reference's rate).
    """

    cutoff_hz: float = 10.0
    filter_order: int = 2
    max_gap_samples: float = 4.0
    search_s: float = 30.0
    contact_kpa: float = 1.0
    grip_on_n: float = 0.5
    grip_off_n: float = 0.3
    min_cycle_s: float = 0.3
    merge_s: float = 0.1
    bottle_axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    refine_skeleton: bool = True
    skeleton_drift_prior_ppm: float = 100.0

    def __post_init__(self) -> None:
        if not 0 < self.cutoff_hz < RATE_HZ / 2:
            raise ValueError(f"cutoff_hz must be in (0, {RATE_HZ / 2}) Hz, got {self.cutoff_hz}")
        if self.filter_order < 1:
            raise ValueError(f"filter_order must be ≥ 1, got {self.filter_order}")
        if self.max_gap_samples < 1:
            raise ValueError(f"max_gap_samples must be ≥ 1, got {self.max_gap_samples}")


# Tap shapes per channel; widths are wide bounds around what a person's tap produces.
PULSE_SPECS: dict[str, PulseSpec] = {
    "ft": PulseSpec(width_s=(0.01, 0.08)),
    "mocap": PulseSpec(width_s=(0.08, 0.30)),
    "tactile": PulseSpec(width_s=(0.02, 0.10)),
    "kinect": PulseSpec(width_s=(0.08, 0.30), min_snr=3.5),
}
_SIGNAL_NAMES = {
    "ft": "force_z",
    "mocap": "hand_down",
    "tactile": "pressure_sum",
    "kinect": "arm_down",
}


@dataclass(frozen=True)
class ChannelClock:
    """One channel's clock on the common one: ``t = (stamp_ns − zero_ns)·1e-9 / rate``.

    ``offset_s`` is this clock's reading minus the reference's at the same instant (s);
    ``drift_ppm`` its rate relative to the reference (None with one tap triple);
    ``pulses_s`` the pulse times on the common clock, ``pulse_sigma_s`` their 1-σ from the
    shape fit, ``residual_s`` the rms of the pulse times about the fitted clock line,
    ``offset_sigma_s`` the offset's 1-σ propagated from the fits (noise only, not model
    error), ``method`` ``taps`` or ``taps+trajectory``.
    """

    channel: str
    signal: str
    zero_ns: int
    rate: float
    offset_s: float
    drift_ppm: float | None
    pulses_s: tuple[float, ...]
    pulse_sigma_s: tuple[float, ...]
    residual_s: float
    method: str
    tap_offset_s: float | None = None
    offset_sigma_s: float = float("nan")

    def to_common(self, stamp_ns: np.ndarray) -> np.ndarray:
        """Device stamps (int64 ns) → common clock, s."""
        return (np.asarray(stamp_ns, dtype=np.int64) - self.zero_ns).astype(np.float64) * (
            1e-9 / self.rate
        )

    def report(self) -> dict[str, Any]:
        return {
            "signal": self.signal,
            "offset_s": self.offset_s,
            "drift_ppm": self.drift_ppm,
            "zero_stamp_ns": self.zero_ns,
            "pulse_times_s": list(self.pulses_s),
            "pulse_sigma_s": list(self.pulse_sigma_s),
            "residual_s": self.residual_s,
            "method": self.method,
            "offset_sigma_s": self.offset_sigma_s,
            "tap_offset_s": self.offset_s if self.tap_offset_s is None else self.tap_offset_s,
        }


@dataclass(frozen=True)
class Segment:
    """One turning cycle on the common clock (s): ``b1c3_1`` is cycle 1 of setup b1c3."""

    label: str
    setup: str
    trial: int
    cycle: int
    phase: str
    start_s: float
    end_s: float

    def report(self) -> dict[str, Any]:
        return {
            "label": self.label, "setup": self.setup, "trial": self.trial, "cycle": self.cycle,
            "phase": self.phase, "start_s": self.start_s, "end_s": self.end_s,
        }


@dataclass(frozen=True, eq=False)
class Aligned:
    """A recording on one 100 Hz clock. Arrays share their first axis (m,) with ``t_s``.

    ``streams``: resampled, filtered source streams, NaN where the source has a gap:
    ``wrench`` (m, 6) N and N·m; ``cap_translation``/``hand_translation`` (m, 3) m;
    ``cap_rotation``/``hand_rotation`` (m, 4) xyzw; ``tactile_kpa`` (m, p) kPa;
    ``skeleton_m`` (m, j, 3) m in the camera frame (with a Kinect).
    ``derived``: ``cap_angle_rad``, ``torque_nm``, ``grip_force_n`` (m,), ``hand_position_m``
    (m, 3). ``valid``: per stream, (m,) bool, False in gaps. ``gaps``: per stream, a list of
    (start_s, end_s) runs without data.
    """

    source: str
    setup: str
    trial: int
    session_id: str
    t_s: np.ndarray
    streams: dict[str, np.ndarray]
    derived: dict[str, np.ndarray]
    valid: dict[str, np.ndarray]
    gaps: dict[str, list[tuple[float, float]]]
    clocks: dict[str, ChannelClock]
    reference: str
    segments: list[Segment]
    contact_patches: tuple[str, ...]
    patch_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    params: AlignParams
    zero_unix_ns: int
    duration_s: float
    notes: list[str] = field(default_factory=list)

    def report(self) -> dict[str, Any]:
        """The alignment as JSON-able data: clocks per channel, segments, parameters."""
        p = self.params
        return {
            "source": self.source,
            "session_id": self.session_id,
            "setup": self.setup,
            "trial": self.trial,
            "reference": self.reference,
            "rate_hz": RATE_HZ,
            "zero_unix_ns": self.zero_unix_ns,
            "t_start_s": float(self.t_s[0]) if len(self.t_s) else None,
            "t_end_s": float(self.t_s[-1]) if len(self.t_s) else None,
            "channels": {name: c.report() for name, c in self.clocks.items()},
            "segments": [s.report() for s in self.segments],
            "contact_patches": list(self.contact_patches),
            "gaps": {k: [list(g) for g in v] for k, v in self.gaps.items()},
            "filter": {"kind": "butterworth, zero-phase (sosfiltfilt)", "cutoff_hz": p.cutoff_hz,
                       "order": p.filter_order},
            "params": {
                "max_gap_samples": p.max_gap_samples, "search_s": p.search_s,
                "contact_kpa": p.contact_kpa, "grip_on_n": p.grip_on_n,
                "grip_off_n": p.grip_off_n, "min_cycle_s": p.min_cycle_s,
                "merge_s": p.merge_s, "bottle_axis": list(p.bottle_axis),
                "refine_skeleton": p.refine_skeleton,
                "skeleton_drift_prior_ppm": p.skeleton_drift_prior_ppm,
            },
            "notes": list(self.notes),
        }


# --- channel signals ------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Signal:
    """The 1-D tap signal of one channel (pulses up), on the device clock."""

    channel: str
    stamp_ns: np.ndarray  # int64
    origin_ns: int
    x: np.ndarray

    @cached_property
    def t_s(self) -> np.ndarray:
        """Device clock since the first sample, s."""
        return (self.stamp_ns - self.origin_ns).astype(np.float64) * 1e-9


def tap_signals(rec: RecordingArrays) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Each present channel's 1-D tap signal (pulses up): (device stamps int64 ns, values).

    Fz (N); the hand marker's −z (m); the glove's total force Σ p·A (N; the pressure sum in
    kPa without patch areas); −mean camera y of the tracked arm joints (m, NaN where one is
    not tracked). In the order the recording holds them.
    """
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    if rec.wrench is not None:
        out["ft"] = (rec.wrench.stamp_ns, rec.wrench.force_n[:, 2])
    if "hand" in rec.poses:
        hand = rec.poses["hand"]
        out["mocap"] = (hand.stamp_ns, -hand.translation_m[:, 2])
    if rec.tactile is not None:
        total = rec.tactile.total_force_n()
        out["tactile"] = (rec.tactile.stamp_ns, total if total is not None
                          else rec.tactile.pressure_kpa.astype(np.float64).sum(axis=1))
    sk = rec.skeleton
    if sk is not None:
        joints = [sk.joint_names.index(j) for j in _ARM_JOINTS if j in sk.joint_names]
        if joints:
            down = -sk.position_m[:, joints, 1].mean(axis=1)  # camera y is up
            down[(sk.state[:, joints] != 2).any(axis=1)] = np.nan  # only tracked joints tap
            out["kinect"] = (sk.stamp_ns, down)
    return out


def _signals(rec: RecordingArrays) -> dict[str, _Signal]:
    where = str(rec.path)
    present = {
        "ft": rec.wrench is not None,
        "mocap": "hand" in rec.poses and "cap" in rec.poses,
        "tactile": rec.tactile is not None,
        "kinect": rec.skeleton is not None,
    }
    expected = set(REQUIRED)
    if "device/kinect" in rec.metadata:
        expected.add("kinect")
    missing = sorted(c for c in expected if not present[c])
    if missing:
        found = ", ".join(sorted(rec.messages)) or "none"
        raise AlignmentError(
            f"{where}: channel {', '.join(missing)} missing (found streams: {found})")
    raw = tap_signals(rec)
    if rec.skeleton is not None and "kinect" not in raw:
        raise AlignmentError(f"{where}: channel kinect has none of the joints {_ARM_JOINTS}")
    out: dict[str, _Signal] = {}
    for channel, (stamp_ns, x) in raw.items():
        stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
        if len(stamp_ns) < 16:
            raise AlignmentError(f"{where}: channel {channel} has only {len(stamp_ns)} samples")
        order = np.argsort(stamp_ns, kind="stable")
        out[channel] = _Signal(channel, stamp_ns[order], int(stamp_ns[order][0]),
                               np.asarray(x, dtype=np.float64)[order])
    return out


# --- taps -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Taps:
    start: list[Pulse]
    end: list[Pulse] | None


def _window(sig: _Signal, lo_s: float, hi_s: float) -> tuple[np.ndarray, np.ndarray]:
    t = sig.t_s
    sel = (t >= lo_s) & (t <= hi_s)
    return t[sel], sig.x[sel]


def _candidates(sig: _Signal, lo_s: float, hi_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Pulse candidates' approximate times (s, device clock) and heights in a window."""
    t, x = _window(sig, lo_s, hi_s)
    times, heights, _ = pulse_candidates(t, x, PULSE_SPECS[sig.channel])
    return times, heights


def _triples(times: np.ndarray, heights: np.ndarray, channel: str) -> list[np.ndarray]:
    return [times[list(tr)] for tr in find_triples(times, heights, PULSE_SPECS[channel])]


def _guided(times: np.ndarray, heights: np.ndarray, pattern: np.ndarray, tol_s: float,
            last: bool = False) -> list[np.ndarray]:
    """Strong triples of candidates spaced like ``pattern``, earliest (or ``last``) first.

    For a channel whose taps do not stand apart by themselves (a stray pulse close by), the
    reference's spacing says which three candidates are the taps.
    """
    offsets = pattern - pattern[0]
    scored: list[tuple[float, np.ndarray]] = []
    for i, t_i in enumerate(times):
        picks = [i]
        for off in offsets[1:]:
            d = np.abs(times - (t_i + off))
            j = int(np.argmin(d))
            if d[j] > tol_s:
                break
            picks.append(j)
        if len(picks) == 3:
            scored.append((float(heights[picks].sum()), times[picks]))
    if not scored:
        return []
    # Of the triples nearly as strong as the best, the earliest is the start (the latest the
    # end): a long search window can hold both.
    best = max(sc for sc, _ in scored)
    strong = [t for sc, t in scored if sc >= 0.6 * best]
    return strong if not last else strong[::-1]


def _fit_triple(sig: _Signal, approx: np.ndarray, where: str) -> list[Pulse] | None:
    spec = PULSE_SPECS[sig.channel]
    pulses = []
    for c in approx:
        p = fit_pulse(sig.t_s, sig.x, float(c), spec)
        if p is None:
            return None
        pulses.append(p)
    return pulses


def _pattern_ok(a: np.ndarray, b: np.ndarray, tol_s: float) -> bool:
    return bool(np.all(np.abs(np.diff(a) - np.diff(b)) <= tol_s))


def _describe(times: np.ndarray) -> str:
    if not len(times):
        return "no pulses"
    shown = ", ".join(f"{t:.3f}" for t in times[:8])
    more = f" (+{len(times) - 8} more)" if len(times) > 8 else ""
    return f"{len(times)} pulse(s) at {shown}{more} s (device clock)"


def _find_taps(
    signals: dict[str, _Signal], params: AlignParams, where: str
) -> tuple[str, dict[str, _Taps]]:
    """Start (and end) triples per channel, matched to the reference's spacing."""
    cands: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    own: dict[str, list[Pulse]] = {}
    signals = {n: s for n, s in signals.items() if n != "kinect"}  # timed by _skeleton_clock
    for name, sig in signals.items():
        t = sig.t_s
        cands[name] = _candidates(sig, t[0], min(t[-1], t[0] + params.search_s))
        for approx in _triples(*cands[name], name)[:1]:
            pulses = _fit_triple(sig, approx, where)
            if pulses is not None:
                own[name] = pulses
    if not own:
        name = next(iter(signals))
        raise AlignmentError(
            f"{where}: channel {name}: no three taps in the first {params.search_s:g} s "
            f"of {_SIGNAL_NAMES[name]}; found {_describe(cands[name][0])}")
    # The reference is the channel whose first triple is timed most precisely.
    ref = min(own, key=lambda n: float(np.mean([p.sigma_s for p in own[n]])))
    ref_times = np.array([p.time_s for p in own[ref]])
    out: dict[str, _Taps] = {}
    for name, sig in signals.items():
        if name == ref:
            out[name] = _Taps(own[ref], None)
            continue
        pulses = _match(sig, cands[name], ref_times, where, params.search_s)
        out[name] = _Taps(pulses, None)
    _find_end_taps(signals, params, out, ref, where)
    return ref, out


def _match(sig: _Signal, cands: tuple[np.ndarray, np.ndarray], ref_times: np.ndarray,
           where: str, search_s: float, last: bool = False) -> list[Pulse]:
    """The triple of ``sig`` spaced like the reference's, fitted: its own first, else guided."""
    spec = PULSE_SPECS[sig.channel]
    coarse_tol = 0.25 * spec.width_s[1] + 0.01
    own = _triples(*cands, sig.channel)
    tried = (own[::-1] if last else own) + _guided(*cands, ref_times, coarse_tol, last)
    for approx in tried:
        if not _pattern_ok(approx, ref_times, coarse_tol):
            continue
        pulses = _fit_triple(sig, approx, where)
        if pulses is None:
            continue
        times = np.array([p.time_s for p in pulses])
        sigma = np.array([p.sigma_s for p in pulses])
        if _pattern_ok(times, ref_times, 0.005 + 4.0 * float(sigma.max())):
            return pulses
    ref_gaps = ", ".join(f"{g:.3f}" for g in np.diff(ref_times))
    raise AlignmentError(
        f"{where}: channel {sig.channel}: no three taps spaced like the reference's "
        f"({ref_gaps} s apart) in the first {search_s:g} s of {_SIGNAL_NAMES[sig.channel]}; "
        f"found {_describe(cands[0])}")


def _find_end_taps(signals: dict[str, _Signal], params: AlignParams, taps: dict[str, _Taps],
                   ref: str, where: str) -> None:
    """Fill in the end triples where the reference and a channel both have one."""
    def window(name: str) -> tuple[np.ndarray, np.ndarray] | None:
        t = signals[name].t_s
        lo = max(taps[name].start[-1].time_s + 2.0, t[-1] - params.search_s)
        return _candidates(signals[name], lo, t[-1]) if lo < t[-1] else None

    ref_cands = window(ref)
    triples = _triples(*ref_cands, ref) if ref_cands is not None else []
    ref_end = _fit_triple(signals[ref], triples[-1], where) if triples else None
    if ref_end is None:
        return
    ref_times = np.array([p.time_s for p in ref_end])
    taps[ref] = _Taps(taps[ref].start, ref_end)
    for name in signals:
        cands = window(name) if name != ref else None
        if cands is None:
            continue
        try:
            end = _match(signals[name], cands, ref_times, where, params.search_s, last=True)
        except AlignmentError:
            continue  # a channel whose end taps are unclear keeps the offset-only clock
        taps[name] = _Taps(taps[name].start, end)


# --- clocks ---------------------------------------------------------------------------------


def _clocks(signals: dict[str, _Signal], taps: dict[str, _Taps], ref: str) -> dict[str,
                                                                                   ChannelClock]:
    ref_sig = signals[ref]
    ref_t = np.array([p.time_s for p in _all(taps[ref])])
    ref_zero = ref_t[2]
    ref_zero_ns = ref_sig.origin_ns + int(round(ref_zero * 1e9))
    ref_sigma = np.array([p.sigma_s for p in _all(taps[ref])])
    out = {}
    for name in taps:
        sig = signals[name]
        pulses = _all(taps[name])
        own = np.array([p.time_s for p in pulses])
        sigma = np.array([p.sigma_s for p in pulses])
        common = ref_t[: len(own)] - ref_zero  # reference pulses on the common clock
        # Both channels' pulse timing errors enter each pair; weights are 1/σ².
        ref_var = 0.0 if name == ref else ref_sigma[: len(own)] ** 2
        pair_var = np.maximum(sigma, 1e-7) ** 2 + ref_var
        one_line = len(own) == 3 or name == ref
        design = np.stack([np.ones(len(common)), common], axis=1)[:, : 1 if one_line else 2]
        weights = 1.0 / pair_var
        normal = design.T @ (design * weights[:, None])
        coef = np.linalg.solve(normal, design.T @ ((own - (common if one_line else 0.0)) * weights))
        a, rate = float(coef[0]), (1.0 if one_line else float(coef[1]))
        a_sigma = float(np.sqrt(np.linalg.inv(normal)[0, 0]))
        if name == ref:
            a_sigma = float(sigma[2])  # the zero is its last start pulse
        zero_ns = sig.origin_ns + int(round(a * 1e9))
        resid = own - (a + rate * common)
        dof = max(len(own) - (1 if rate == 1.0 else 2), 1)
        out[name] = ChannelClock(
            channel=name,
            signal=_SIGNAL_NAMES[name],
            zero_ns=zero_ns,
            rate=rate,
            offset_s=(zero_ns - ref_zero_ns) * 1e-9,
            drift_ppm=None if len(own) == 3 and name != ref else (rate - 1.0) * 1e6,
            pulses_s=tuple(float(x) for x in (own - a) / rate),
            pulse_sigma_s=tuple(float(s) for s in sigma),
            residual_s=float(np.sqrt(np.sum(resid**2) / dof)) if name != ref else 0.0,
            method="taps",
            offset_sigma_s=a_sigma,
        )
    if taps[ref].end is None:
        out[ref] = replace(out[ref], drift_ppm=None)
    return out


def _all(t: _Taps) -> list[Pulse]:
    return t.start + (t.end or [])


def _skeleton_clock(rec: RecordingArrays, sig: _Signal, clocks: dict[str, ChannelClock],
                    ref: ChannelClock, params: AlignParams, where: str) -> ChannelClock:
    """The skeleton's clock: its taps found where its hand path puts them, then refined.

    A 30 Hz skeleton sees a 2 cm tap dip through ~1 cm of joint noise, too weak to pick the
    taps out alone. So (1) the hand's distance from its mean position, which a camera's pose
    does not change, is cross-correlated with the mocap hand's for a coarse lag; (2) the dips
    are fitted where that lag puts the reference's pulses, which gives the tap offset; (3)
    with ``refine_skeleton`` the whole hand path is registered to the mocap hand by Gauss-Newton,
    fitting the rigid camera→world transform (Kabsch) at each step. The rate is taken as the
    reference's: over one trial its drift is below what this data can resolve.
    """
    assert rec.skeleton is not None
    sk, hand = rec.skeleton, rec.poses["hand"]
    j = sk.joint_names.index("hand_right") if "hand_right" in sk.joint_names else None
    if j is None:
        raise AlignmentError(f"{where}: channel kinect has no hand_right joint to time taps")
    tm = clocks["mocap"].to_common(hand.stamp_ns)
    order = np.argsort(tm)
    tm, pm = tm[order], hand.translation_m[order]
    keep = (sk.state[:, j] == 2) & np.isfinite(sk.position_m[:, j]).all(axis=1)
    tk = (sk.stamp_ns - sig.origin_ns).astype(np.float64) * 1e-9  # device clock, s
    pk = sk.position_m[:, j]
    if keep.sum() < 30:
        raise AlignmentError(f"{where}: channel kinect tracks the hand in only {keep.sum()} "
                             "frames")
    zero = registration.coarse_lag(tm, pm, tk[keep], pk[keep])  # device time at common t = 0, s
    spec = PULSE_SPECS["kinect"]
    pulses, common = [], []
    for t_ref in ref.pulses_s:
        p = fit_pulse(sig.t_s, sig.x, zero + t_ref, spec)
        if p is not None and abs(p.time_s - zero - t_ref) <= 0.25 * spec.width_s[1]:
            pulses.append(p)
            common.append(t_ref)
    if len(pulses) < 2:
        raise AlignmentError(
            f"{where}: channel kinect: no tap dips where the hand path puts them "
            f"(near {', '.join(f'{zero + t:.3f}' for t in ref.pulses_s[:3])} s, device clock)")
    own = np.array([p.time_s for p in pulses])
    sigma = np.array([p.sigma_s for p in pulses])
    w = 1.0 / np.maximum(sigma, 1e-6) ** 2
    tap_zero = float(np.average(own - np.array(common), weights=w))
    resid = own - np.array(common) - tap_zero
    zero_s, rate, method = tap_zero, 1.0, "taps"
    sigma_s = float(1.0 / np.sqrt(np.sum(w)))
    if params.refine_skeleton:
        fit = registration.register(tk[keep] - tap_zero, pk[keep], tm, pm,
                                    params.skeleton_drift_prior_ppm)
        if fit is not None:
            shift, gain, sigma_s = fit  # common t = (device t − tap_zero)·(1 + gain) + shift
            zero_s, rate, method = tap_zero - shift / (1.0 + gain), 1.0 / (1.0 + gain), \
                "taps+trajectory"
    zero_ns = sig.origin_ns + int(round(zero_s * 1e9))
    return ChannelClock(
        channel="kinect", signal=_SIGNAL_NAMES["kinect"], zero_ns=zero_ns, rate=rate,
        offset_s=(zero_ns - ref.zero_ns) * 1e-9,
        drift_ppm=(rate - 1.0) * 1e6 if method != "taps" and params.skeleton_drift_prior_ppm > 0
        else None,
        pulses_s=tuple(float(x) for x in (own - zero_s) / rate),
        pulse_sigma_s=tuple(float(x) for x in sigma),
        residual_s=float(np.sqrt(np.sum(resid**2) / max(len(own) - 1, 1))), method=method,
        tap_offset_s=(sig.origin_ns + int(round(tap_zero * 1e9)) - ref.zero_ns) * 1e-9,
        offset_sigma_s=float(np.hypot(sigma_s, clocks["mocap"].offset_sigma_s)),
    )


# --- segmentation ---------------------------------------------------------------------------


def contact_intervals(t_s: np.ndarray, grip_n: np.ndarray, params: AlignParams,
                      lo_s: float, hi_s: float) -> list[tuple[float, float]]:
    """Intervals in [lo_s, hi_s] where grip force holds, merged and pruned.

    Hysteresis: a contact needs the force to reach ``grip_on_n``; it runs from the first
    sample at or above ``grip_off_n`` before that to the first sample below it after.

    Thresholds count from the idle level (the 10th percentile in the window, the hand being
    off the cap between cycles): a glove's noise clipped at zero reads as a small positive
    force on every patch, and summed over the sixteen patches of a four-finger grasp it
    sits above an absolute off threshold.
    """
    inside = (t_s >= lo_s) & (t_s <= hi_s) & np.isfinite(grip_n)
    idle = float(np.percentile(grip_n[inside], 10)) if inside.any() else 0.0
    g = np.where(inside, grip_n - idle, 0.0)
    state = False
    runs: list[list[float]] = []
    on, off = params.grip_on_n, params.grip_off_n
    # Hysteresis is sequential by nature; the loop runs only over threshold crossings.
    crossings = np.flatnonzero((g[1:] >= on) != (g[:-1] >= on)) + 1
    crossings = np.union1d(crossings, np.flatnonzero((g[1:] < off) != (g[:-1] < off)) + 1)
    below = np.flatnonzero(g < off)
    for k in crossings:
        if not state and g[k] >= on:
            # Contact starts where the force left the idle band, not where it crossed ``on``.
            j = np.searchsorted(below, k) - 1
            start = int(below[j]) + 1 if j >= 0 else int(k)
            runs.append([float(t_s[start]), float(t_s[k])])
            state = True
        elif state and g[k] < off:
            runs[-1][1] = float(t_s[k])
            state = False
    if state:
        runs[-1][1] = float(t_s[np.flatnonzero(inside)[-1]])
    merged: list[list[float]] = []
    for r in runs:
        if merged and r[0] - merged[-1][1] < params.merge_s:
            merged[-1][1] = r[1]
        else:
            merged.append(r)
    return [(a, b) for a, b in merged if b - a >= params.min_cycle_s]


# --- the whole alignment --------------------------------------------------------------------


def align(rec: RecordingArrays, params: AlignParams | None = None) -> Aligned:
    """Align one raw recording; raises AlignmentError naming the file, channel and finding."""
    params = params or AlignParams()
    where = str(rec.path)
    signals = _signals(rec)
    ref, taps = _find_taps(signals, params, where)
    clocks = _clocks(signals, taps, ref)
    notes = []
    if "kinect" in signals:
        clocks["kinect"] = _skeleton_clock(rec, signals["kinect"], clocks, clocks[ref], params,
                                           where)
    missing_end = [n for n in clocks if clocks[n].drift_ppm is None]
    if taps[ref].end is not None and missing_end:
        notes.append(f"no end taps matched in {', '.join(missing_end)}: offset only")

    streams, valid, t_src = _resample(rec, clocks, params)
    grid = streams.pop("grid_over")
    axis = np.asarray(params.bottle_axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    end_taps = taps[ref].end
    first_end_s = (end_taps[0].time_s - taps[ref].start[2].time_s) if end_taps else np.inf
    lo_s, hi_s = 0.1, min(float(grid[-1]), first_end_s - 0.1)
    derived, patches = _derived(rec, streams, valid, t_src, grid, axis, params, lo_s, hi_s)

    setup = rec.metadata.get("session", {}).get("setup", "") or "unknown"
    trial = int(rec.metadata.get("session", {}).get("trial", "0") or 0)
    intervals = contact_intervals(grid, derived["grip_force_n"], params, lo_s, hi_s)
    segments = [
        Segment(label=f"{setup}_{k}", setup=setup, trial=trial, cycle=k,
                phase="I" if k == 1 else "II", start_s=a, end_s=b)
        for k, (a, b) in enumerate(intervals, start=1)
    ]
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


def _resample(rec: RecordingArrays, clocks: dict[str, ChannelClock], params: AlignParams
              ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Every stream on the 100 Hz grid, filtered; also each stream's source times (common s)."""
    assert rec.wrench is not None and rec.tactile is not None
    sources: dict[str, tuple[str, np.ndarray, np.ndarray, str]] = {
        "wrench": ("ft", rec.wrench.stamp_ns, np.hstack([rec.wrench.force_n,
                                                          rec.wrench.torque_nm]), "linear"),
        "tactile_kpa": ("tactile", rec.tactile.stamp_ns,
                        rec.tactile.pressure_kpa.astype(np.float64), "linear"),
    }
    for body in ("cap", "hand"):
        p = rec.poses[body]
        sources[f"{body}_translation"] = ("mocap", p.stamp_ns, p.translation_m, "linear")
        sources[f"{body}_rotation"] = ("mocap", p.stamp_ns, p.rotation_xyzw, "slerp")
    if rec.skeleton is not None and "kinect" in clocks:
        sk = rec.skeleton
        pos = np.where((sk.state > 0)[:, :, None], sk.position_m, np.nan)
        sources["skeleton_m"] = ("kinect", sk.stamp_ns, pos, "linear")
    t_src = {}
    for name, (channel, stamp, values, _) in sources.items():
        t = clocks[channel].to_common(stamp)
        order = np.argsort(t, kind="stable")
        t_src[name] = t[order]
        sources[name] = (channel, stamp, values[order], sources[name][3])
    grid = grid_over([(float(t[0]), float(t[-1])) for t in t_src.values()])
    streams: dict[str, np.ndarray] = {"grid_over": grid}
    valid: dict[str, np.ndarray] = {}
    def one(name: str) -> tuple[np.ndarray, np.ndarray]:
        _, _, values, kind = sources[name]
        t = t_src[name]
        if kind == "slerp":
            out, ok = resample_rotation(t, values, grid, params.max_gap_samples)
            out[ok] *= sign_continuity(out[ok])[:, None]  # filter one smooth path
            out = lowpass(out, ok, params.cutoff_hz, params.filter_order)
            out /= np.linalg.norm(out, axis=1, keepdims=True)
        else:
            out, ok = resample_linear(t, values, grid, params.max_gap_samples)
            # untracked skeleton joints are NaN inside valid frames: lowpass keeps them NaN
            out = lowpass(out, ok, params.cutoff_hz, params.filter_order)
        return out, ok

    # numpy and scipy release the GIL in these loops, so streams resample side by side.
    with ThreadPoolExecutor(max_workers=min(len(sources), os.cpu_count() or 1)) as pool:
        results = dict(zip(sources, pool.map(one, list(sources)), strict=True))
    for name, (out, ok) in results.items():
        streams[name] = out
        valid[name] = ok
    return streams, valid, t_src


def _derived(rec: RecordingArrays, streams: dict[str, np.ndarray], valid: dict[str, np.ndarray],
             t_src: dict[str, np.ndarray], grid: np.ndarray, axis: np.ndarray,
             params: AlignParams, lo_s: float, hi_s: float
             ) -> tuple[dict[str, np.ndarray], tuple[str, ...]]:
    assert rec.tactile is not None
    # The angle is unwrapped at the mocap's own rate, where a turn between samples is small.
    cap = rec.poses["cap"]
    # In stamp order, which is the order of the common times in ``t_src`` (a rising map).
    q = cap.rotation_xyzw[np.argsort(cap.stamp_ns, kind="stable")]
    angle_src = cap_angle(q, axis) if len(q) else np.empty(0)
    angle, ok = resample_linear(t_src["cap_rotation"], angle_src, grid, params.max_gap_samples)
    angle = lowpass(angle, ok, params.cutoff_hz, params.filter_order)
    torque = streams["wrench"][:, 3:] @ axis
    pressure = streams["tactile_kpa"]
    window = (grid >= lo_s) & (grid <= hi_s) & valid["tactile_kpa"]
    if window.any():
        peak = np.percentile(pressure[window], 99, axis=0)  # no NaN where valid
    else:
        peak = np.zeros(pressure.shape[1])
    in_contact = peak >= params.contact_kpa
    area = rec.tactile.patch_area_mm2
    if area is None:
        area = np.ones(pressure.shape[1])  # without areas, a pressure sum (kPa) stands in
    grip = pressure[:, in_contact] @ area[in_contact] * 1e-3
    derived = {
        "cap_angle_rad": angle,
        "torque_nm": torque,
        "grip_force_n": grip,
        "hand_position_m": streams["hand_translation"],
    }
    valid["cap_angle_rad"] = ok
    names = tuple(n for n, c in zip(rec.tactile.patch_names, in_contact, strict=True) if c)
    return derived, names
