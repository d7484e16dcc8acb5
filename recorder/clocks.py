"""Channel clocks from tap pulses: each channel's line onto the reference's clock, and the
skeleton's clock from its taps and its hand path.

A clock maps device stamps (int64 ns) to the common clock (s, t = 0 at the reference's last
start pulse); see :class:`recorder.alignment.ChannelClock`.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from recorder import registration
from recorder.alignment import AlignmentError, AlignParams, ChannelClock
from recorder.arrays import RecordingArrays
from recorder.tap_search import PULSE_SPECS, SIGNAL_NAMES, ChannelTaps, TapSignal
from recorder.taps import fit_pulse, pulse_sigmas, pulse_times

__all__ = ["fit_clocks", "skeleton_clock"]

_MIN_PATH_S = 1.0  # the shortest hand path the skeleton's clock is registered on, s


def fit_clocks(signals: dict[str, TapSignal], taps: dict[str, ChannelTaps], ref: str
               ) -> dict[str, ChannelClock]:
    """Each tap-timed channel's clock: a weighted line of its pulse times on the reference's.

    Offset only with one triple; offset and rate with two. Weights are 1/σ² of both channels'
    pulse times. The reference's own clock has its zero at its last start pulse.
    """
    ref_sig = signals[ref]
    ref_t = pulse_times(taps[ref].all())
    ref_zero = ref_t[2]
    ref_zero_ns = ref_sig.stamp_ns_at(ref_zero)
    ref_sigma = pulse_sigmas(taps[ref].all())
    out = {}
    for name in taps:
        sig = signals[name]
        pulses = taps[name].all()
        own, sigma = pulse_times(pulses), pulse_sigmas(pulses)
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
        zero_ns = sig.stamp_ns_at(a)
        resid = own - (a + rate * common)
        dof = max(len(own) - (1 if rate == 1.0 else 2), 1)
        out[name] = ChannelClock(
            channel=name,
            signal=SIGNAL_NAMES[name],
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


def skeleton_clock(rec: RecordingArrays, sig: TapSignal, clocks: dict[str, ChannelClock],
                   ref: ChannelClock, params: AlignParams, where: str) -> ChannelClock:
    """The skeleton's clock: its taps found where its hand path puts them, then refined.

    A coarse lag from the hands' distance-from-mean signals (skeleton vs mocap), the arm dips
    fitted where that lag puts the reference's pulses (the tap offset), then, with
    ``refine_skeleton``, the hand path registered to the mocap hand
    (:func:`recorder.registration.register`). docs/recorder.md says why.
    """
    assert rec.skeleton is not None
    sk, hand = rec.skeleton, rec.poses["hand"]
    j = sk.joint_names.index("hand_right") if "hand_right" in sk.joint_names else None
    if j is None:
        raise AlignmentError(f"{where}: channel kinect has no hand_right joint to time taps")
    # Both hand paths in time order, without samples that are NaN or repeat a time: the
    # registration interpolates and differentiates them.
    tm, pm = _path(clocks["mocap"].to_common(hand.stamp_ns), hand.translation_m)
    keep = (sk.state[:, j] == 2) & np.isfinite(sk.position_m[:, j]).all(axis=1)
    tk = (sk.stamp_ns - sig.origin_ns).astype(np.float64) * 1e-9  # device clock, s
    tk, pk = _path(tk[keep], sk.position_m[keep, j])
    if len(tk) < 30:
        raise AlignmentError(f"{where}: channel kinect tracks the hand in only {len(tk)} "
                             "frames")
    for name, t in (("kinect", tk), ("mocap", tm)):
        if len(t) < 30 or t[-1] - t[0] < _MIN_PATH_S:
            raise AlignmentError(f"{where}: channel {name}: the hand path spans "
                                 f"{t[-1] - t[0] if len(t) else 0.0:.3g} s in {len(t)} "
                                 f"valid samples; too little to time the skeleton")
    zero = registration.coarse_lag(tm, pm, tk, pk)  # device time at common t = 0, s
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
    own, sigma = pulse_times(pulses), pulse_sigmas(pulses)
    w = 1.0 / np.maximum(sigma, 1e-6) ** 2
    tap_zero = float(np.average(own - np.array(common), weights=w))
    resid = own - np.array(common) - tap_zero
    zero_s, rate, method = tap_zero, 1.0, "taps"
    sigma_s = float(1.0 / np.sqrt(np.sum(w)))
    if params.refine_skeleton:
        fit = registration.register(tk - tap_zero, pk, tm, pm, params.skeleton_drift_prior_ppm)
        if fit is not None and np.isfinite(fit).all() and fit[1] > -1.0:
            shift, gain, sigma_s = fit  # common t = (device t − tap_zero)·(1 + gain) + shift
            zero_s, rate, method = tap_zero - shift / (1.0 + gain), 1.0 / (1.0 + gain), \
                "taps+trajectory"
    zero_ns = sig.stamp_ns_at(zero_s)
    return ChannelClock(
        channel="kinect", signal=SIGNAL_NAMES["kinect"], zero_ns=zero_ns, rate=rate,
        offset_s=(zero_ns - ref.zero_ns) * 1e-9,
        drift_ppm=(rate - 1.0) * 1e6 if method != "taps" and params.skeleton_drift_prior_ppm > 0
        else None,
        pulses_s=tuple(float(x) for x in (own - zero_s) / rate),
        pulse_sigma_s=tuple(float(x) for x in sigma),
        residual_s=float(np.sqrt(np.sum(resid**2) / max(len(own) - 1, 1))), method=method,
        tap_offset_s=(sig.stamp_ns_at(tap_zero) - ref.zero_ns) * 1e-9,
        offset_sigma_s=float(np.hypot(sigma_s, clocks["mocap"].offset_sigma_s)),
    )


def _path(t: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Samples (t s, p (n, 3)) sorted by time, without non-finite ones or repeated times."""
    ok = np.isfinite(t) & np.isfinite(p).all(axis=1)
    t, p = t[ok], p[ok]
    t, first = np.unique(t, return_index=True)  # sorted; the first sample of each time
    return t, p[first]
