"""A recording's streams on the common 100 Hz grid, filtered, and the signals derived from them.

Arrays in s (common clock), N, N·m, m, rad, kPa. The resampling and filter primitives are
:mod:`recorder.resample`.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from recorder.alignment import AlignmentError, AlignParams, ChannelClock
from recorder.arrays import RecordingArrays
from recorder.resample import (
    cap_angle,
    grid_over,
    lowpass,
    resample_linear,
    resample_rotation,
    sign_continuity,
)
from recorder.tap_search import MAX_SPAN_S

__all__ = ["derived_signals", "resample_streams"]


def resample_streams(
    rec: RecordingArrays, clocks: dict[str, ChannelClock], params: AlignParams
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
    spans = {name: (float(t[0]), float(t[-1])) for name, t in t_src.items()}
    _check_union(spans, str(rec.path))
    grid = grid_over(list(spans.values()))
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


def _check_union(spans: dict[str, tuple[float, float]], where: str) -> None:
    """The grid covers every stream: refuse streams that lie more than a day apart on the
    common clock (a stream whose stamps are not on its channel's clock: the mocap bodies
    share one fit), naming the earliest and the latest."""
    first = min(spans, key=lambda n: spans[n][0])
    last = max(spans, key=lambda n: spans[n][1])
    width = spans[last][1] - spans[first][0]
    if not width <= MAX_SPAN_S:
        raise AlignmentError(
            f"{where}: streams {first} (from {spans[first][0]:.6g} s) and {last} (to "
            f"{spans[last][1]:.6g} s) lie {width:.3g} s apart on the common clock, more than "
            f"a day; their device stamps are not on one clock")


def derived_signals(rec: RecordingArrays, streams: dict[str, np.ndarray],
                    valid: dict[str, np.ndarray], t_src: dict[str, np.ndarray], grid: np.ndarray,
                    axis: np.ndarray, params: AlignParams, lo_s: float, hi_s: float
                    ) -> tuple[dict[str, np.ndarray], tuple[str, ...]]:
    """Cap angle (rad, unwrapped), torque about ``axis`` (N·m), grip force (N) and hand position
    (m) on ``grid``, and the patches in contact (99th-percentile pressure in [lo_s, hi_s]
    reaches ``contact_kpa``). Adds ``cap_angle_rad`` to ``valid``.
    """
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
