"""What an alignment takes and gives: its parameters, per-channel clocks, turning cycles, and
the aligned recording with its JSON report.

Times are s on the common clock (t = 0 at the reference's last start tap) unless a name says
ns; device stamps are int64 ns on each device's own clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from learning.errors import ParameterError, PbdlabError
from recorder.resample import RATE_HZ

__all__ = ["AlignParams", "Aligned", "AlignmentError", "ChannelClock", "Segment"]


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
        for name, lo, hi in _RANGES:
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ParameterError(f"{name} must be a number, got {value!r}")
            if not lo <= value <= hi or (name == "cutoff_hz" and not value < hi):
                raise ParameterError(f"{name} must be in {_interval(name, lo, hi)}, got "
                                     f"{value!r}")
        if isinstance(self.filter_order, bool) or not isinstance(self.filter_order, int):
            raise ParameterError(f"filter_order must be a whole number, got "
                                 f"{self.filter_order!r}")
        if not isinstance(self.refine_skeleton, bool):
            raise ParameterError(f"refine_skeleton must be true or false, got "
                                 f"{self.refine_skeleton!r}")
        axis = self.bottle_axis
        if not isinstance(axis, tuple | list) or len(axis) != 3 or any(
                isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v)
                for v in axis) or math.hypot(*axis) < 1e-9:
            raise ParameterError(f"bottle_axis must be three finite numbers, not all zero, "
                                 f"got {axis!r}")


# (field, low, high) of every numeric parameter, ends included (NaN is in no range), but
# for the Nyquist frequency. Below 0.01 Hz (a 100 s period) the Butterworth design is
# singular (1e-9 Hz at order 2).
MIN_CUTOFF_HZ = 0.01
_RANGES = (("cutoff_hz", MIN_CUTOFF_HZ, RATE_HZ / 2), ("filter_order", 1, 8),
           ("max_gap_samples", 1.0, math.inf), ("search_s", 1.0, math.inf),
           ("contact_kpa", 0.0, math.inf), ("grip_on_n", 0.0, math.inf),
           ("grip_off_n", 0.0, math.inf), ("min_cycle_s", 0.0, math.inf),
           ("merge_s", 0.0, math.inf), ("skeleton_drift_prior_ppm", 0.0, math.inf))


def _interval(name: str, lo: float, hi: float) -> str:
    if name == "cutoff_hz":
        return f"[{lo:g}, {hi:g}) Hz"
    return f"[{lo:g}, {hi:g}]" if math.isfinite(hi) else f"[{lo:g}, ∞)"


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

