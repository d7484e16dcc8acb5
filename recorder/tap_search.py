"""The synchronisation taps of every channel: each channel's 1-D tap signal, and its start
(and end) triple of pulses matched to the reference channel's spacing.

Times are s on each channel's own device clock, counted from its first sample; stamps int64 ns.
The pulse shapes and fits are :mod:`recorder.taps`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from recorder.alignment import AlignmentError, AlignParams
from recorder.arrays import RecordingArrays
from recorder.raw import device_record
from recorder.taps import (
    Pulse,
    PulseSpec,
    find_triples,
    fit_pulse,
    pulse_candidates,
    pulse_sigmas,
    pulse_times,
)

__all__ = [
    "CHANNELS",
    "PULSE_SPECS",
    "REQUIRED",
    "SIGNAL_NAMES",
    "ChannelTaps",
    "TapSignal",
    "channel_signals",
    "find_taps",
    "tap_signals",
]

REQUIRED = ("ft", "mocap", "tactile")  # channels every recording must have
CHANNELS = ("ft", "mocap", "tactile", "kinect")
ARM_JOINTS = ("hand_right", "wrist_right")  # the skeleton joints whose dip is a tap


# Tap shapes per channel; widths are wide bounds around what a person's tap produces.
PULSE_SPECS: dict[str, PulseSpec] = {
    "ft": PulseSpec(width_s=(0.01, 0.08)),
    "mocap": PulseSpec(width_s=(0.08, 0.30)),
    "tactile": PulseSpec(width_s=(0.02, 0.10)),
    "kinect": PulseSpec(width_s=(0.08, 0.30), min_snr=3.5),
}
SIGNAL_NAMES = {
    "ft": "force_z",
    "mocap": "hand_down",
    "tactile": "pressure_sum",
    "kinect": "arm_down",
}


@dataclass(frozen=True, eq=False)
class TapSignal:
    """The 1-D tap signal of one channel (pulses up), on the device clock."""

    channel: str
    stamp_ns: np.ndarray  # int64
    origin_ns: int
    x: np.ndarray

    @cached_property
    def t_s(self) -> np.ndarray:
        """Device clock since the first sample, s."""
        return (self.stamp_ns - self.origin_ns).astype(np.float64) * 1e-9

    def stamp_ns_at(self, t_s: float) -> int:
        """The device stamp (ns) at ``t_s`` s on :attr:`t_s`'s clock, rounded to the ns."""
        return self.origin_ns + int(round(t_s * 1e9))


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
        joints = [sk.joint_names.index(j) for j in ARM_JOINTS if j in sk.joint_names]
        if joints:
            down = -sk.position_m[:, joints, 1].mean(axis=1)  # camera y is up
            down[(sk.state[:, joints] != 2).any(axis=1)] = np.nan  # only tracked joints tap
            out["kinect"] = (sk.stamp_ns, down)
    return out


def channel_signals(rec: RecordingArrays) -> dict[str, TapSignal]:
    where = str(rec.path)
    present = {
        "ft": rec.wrench is not None,
        "mocap": "hand" in rec.poses and "cap" in rec.poses,
        "tactile": rec.tactile is not None,
        "kinect": rec.skeleton is not None,
    }
    expected = set(REQUIRED)
    if device_record(rec.metadata, rec.rig, "kinect") is not None:
        expected.add("kinect")
    missing = sorted(c for c in expected if not present[c])
    if missing:
        found = ", ".join(sorted(rec.messages)) or "none"
        raise AlignmentError(
            f"{where}: channel {', '.join(missing)} missing (found streams: {found})")
    for channel, stream, stamps in _resampled(rec):
        _check_stamps(where, channel, stream, np.asarray(stamps, dtype=np.int64))
    raw = tap_signals(rec)
    if rec.skeleton is not None and "kinect" not in raw:
        raise AlignmentError(f"{where}: channel kinect has none of the joints {ARM_JOINTS}")
    out: dict[str, TapSignal] = {}
    for channel, (stamp_ns, x) in raw.items():
        stamp_ns = np.asarray(stamp_ns, dtype=np.int64)
        order = np.argsort(stamp_ns, kind="stable")
        out[channel] = TapSignal(channel, stamp_ns[order], int(stamp_ns[order][0]),
                               np.asarray(x, dtype=np.float64)[order])
    return out


MIN_SAMPLES = 16  # a stream with fewer cannot be timed or resampled
MAX_SPAN_S = 86_400.0  # a day: one device's stamps spanning more hold a damaged stamp
# A uniform grid at a stream's median sample period may hold this many times its samples
# (plus GRID_SLACK points): a stream most of whose stamps repeat, or a few stamps far apart,
# would otherwise ask for a grid of billions of points.
GRID_PER_SAMPLE, GRID_SLACK = 4, 100_000


def _resampled(rec: RecordingArrays) -> list[tuple[str, str, np.ndarray]]:
    """(channel, stream, device stamps) of every stream the aligner times or resamples."""
    out = []
    if rec.wrench is not None:
        out.append(("ft", "wrench", rec.wrench.stamp_ns))
    for body in ("cap", "hand"):
        if body in rec.poses:
            out.append(("mocap", body, rec.poses[body].stamp_ns))
    if rec.tactile is not None:
        out.append(("tactile", "glove", rec.tactile.stamp_ns))
    if rec.skeleton is not None:
        out.append(("kinect", "skeleton", rec.skeleton.stamp_ns))
    return out


def _check_stamps(where: str, channel: str, stream: str, stamp_ns: np.ndarray) -> None:
    """Refuse, naming the stream, device stamps that cannot be put on a grid: too few, a
    span beyond a day, or a median period that would need a grid far larger than the
    stream."""
    n = len(stamp_ns)
    name = f"channel {channel} ({stream})"
    if n < MIN_SAMPLES:
        raise AlignmentError(f"{where}: {name} has only {n} samples; at least {MIN_SAMPLES} "
                             f"are needed")
    ordered = np.sort(stamp_ns)
    span_s = (int(ordered[-1]) - int(ordered[0])) * 1e-9  # Python ints: no int64 wrap
    if span_s > MAX_SPAN_S:
        raise AlignmentError(f"{where}: {name}: device stamps span {span_s:.3g} s, more than "
                             f"a day; a stamp is damaged or the clock was reset")
    period_s = float(np.median(np.diff(ordered))) * 1e-9
    if period_s <= 0 or span_s / period_s > GRID_PER_SAMPLE * n + GRID_SLACK:
        raise AlignmentError(f"{where}: {name}: {n} samples over {span_s:.3g} s with a median "
                             f"period of {period_s:.3g} s; most device stamps repeat or are "
                             f"damaged")


@dataclass(frozen=True)
class ChannelTaps:
    """One channel's start triple of pulses and, where matched, its end triple."""

    start: list[Pulse]
    end: list[Pulse] | None

    def all(self) -> list[Pulse]:
        """The start pulses, then the end pulses (3 or 6)."""
        return self.start + (self.end or [])


def _window(sig: TapSignal, lo_s: float, hi_s: float) -> tuple[np.ndarray, np.ndarray]:
    t = sig.t_s
    sel = (t >= lo_s) & (t <= hi_s)
    return t[sel], sig.x[sel]


def _candidates(sig: TapSignal, lo_s: float, hi_s: float) -> tuple[np.ndarray, np.ndarray]:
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


def _fit_triple(sig: TapSignal, approx: np.ndarray, where: str) -> list[Pulse] | None:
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


def find_taps(
    signals: dict[str, TapSignal], params: AlignParams, where: str
) -> tuple[str, dict[str, ChannelTaps]]:
    """Start (and end) triples per channel, matched to the reference's spacing."""
    cands: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    own: dict[str, list[Pulse]] = {}
    signals = {n: s for n, s in signals.items() if n != "kinect"}  # see clocks.skeleton_clock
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
            f"of {SIGNAL_NAMES[name]}; found {_describe(cands[name][0])}")
    # The reference is the channel whose first triple is timed most precisely.
    ref = min(own, key=lambda n: float(np.mean([p.sigma_s for p in own[n]])))
    ref_times = pulse_times(own[ref])
    out: dict[str, ChannelTaps] = {}
    for name, sig in signals.items():
        if name == ref:
            out[name] = ChannelTaps(own[ref], None)
            continue
        pulses = _match(sig, cands[name], ref_times, where, params.search_s)
        out[name] = ChannelTaps(pulses, None)
    _find_end_taps(signals, params, out, ref, where)
    return ref, out


def _match(sig: TapSignal, cands: tuple[np.ndarray, np.ndarray], ref_times: np.ndarray,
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
        times, sigma = pulse_times(pulses), pulse_sigmas(pulses)
        if _pattern_ok(times, ref_times, 0.005 + 4.0 * float(sigma.max())):
            return pulses
    ref_gaps = ", ".join(f"{g:.3f}" for g in np.diff(ref_times))
    raise AlignmentError(
        f"{where}: channel {sig.channel}: no three taps spaced like the reference's "
        f"({ref_gaps} s apart) in the first {search_s:g} s of {SIGNAL_NAMES[sig.channel]}; "
        f"found {_describe(cands[0])}")


def _find_end_taps(signals: dict[str, TapSignal], params: AlignParams,
                   taps: dict[str, ChannelTaps], ref: str, where: str) -> None:
    """Fill in the end triples where the reference and a channel both have one.

    A real tap is felt by every device, so the reference's end triple stands only where some
    other channel has a triple spaced like it: in a file cut short, bumps between two cycles
    can look like taps in one channel alone."""
    def window(name: str) -> tuple[np.ndarray, np.ndarray] | None:
        t = signals[name].t_s
        lo = max(taps[name].start[-1].time_s + 2.0, t[-1] - params.search_s)
        return _candidates(signals[name], lo, t[-1]) if lo < t[-1] else None

    ref_cands = window(ref)
    triples = _triples(*ref_cands, ref) if ref_cands is not None else []
    ref_end = _fit_triple(signals[ref], triples[-1], where) if triples else None
    if ref_end is None:
        return
    ref_times = pulse_times(ref_end)
    matched: dict[str, list[Pulse]] = {}
    for name in signals:
        cands = window(name) if name != ref else None
        if cands is None:
            continue
        try:
            matched[name] = _match(signals[name], cands, ref_times, where, params.search_s,
                                   last=True)
        except AlignmentError:
            continue  # a channel whose end taps are unclear keeps the offset-only clock
    if len(signals) > 1 and not matched:
        return  # no other device felt these "taps"
    taps[ref] = ChannelTaps(taps[ref].start, ref_end)
    for name, end in matched.items():
        taps[name] = ChannelTaps(taps[name].start, end)

