"""Simulated device clocks and sampling for the bottle-cap rig (thesis §4.3.1, "Sensors").

Each device samples a demonstration (``services.sim.setups.Demonstration``) at its own
irregular instants, stamps each sample with its own clock (an offset of 0.3–5 s, a drift of
10–80 ppm and stamp jitter), drops samples now and then, and adds sensor noise. ``t_s`` is the
true world time of each acquisition, so the aligner's output can be checked against it;
``clock_ns`` is what the publisher sends as ``stamp_ns = anchor_unix_ns + clock_ns``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from enum import IntEnum
from types import MappingProxyType
from typing import Any

import numpy as np

from recorder.quaternion import quat_mul
from services.sim.bottle.body import JOINT_NAMES, PATCH_AREA_MM2, PATCH_NAMES
from services.sim.bottle.demonstration import BottleDemonstration
from services.sim.setups import Demonstration, setup_devices

__all__ = [
    "DEVICES",
    "DEVICE_SPECS",
    "DeviceClock",
    "DeviceSamples",
    "DeviceSpec",
    "TrackingState",
    "device_clock",
    "device_info",
    "ground_truth_devices",
    "sample_device",
]

DEVICES: tuple[str, ...] = ("ft", "mocap", "tactile", "kinect")


class TrackingState(IntEnum):
    """Kinect joint tracking state, as in ``DeviceSamples.values["states"]``."""

    NOT_TRACKED = 0
    INFERRED = 1
    TRACKED = 2


@dataclass(frozen=True)
class DeviceSpec:
    """Timing and noise of one device; times in s, rates in Hz.

    Sampling intervals are ``1 / nominal_rate_hz`` of the device clock plus Gaussian
    ``interval_jitter_s``, or uniform in ``interval_range_s`` where given. A dropout starts at
    a sample with ``dropout_prob`` and lasts 1 to ``dropout_burst_max`` samples. Noise σ:
    ``force_noise_n`` N, ``torque_noise_nm`` N·m, ``position_noise_m`` m per axis,
    ``rotation_noise_rad`` rad per axis, ``pressure_noise_kpa`` kPa on contact patches and
    ``idle_pressure_noise_kpa`` elsewhere. Kinect joints jump ``glitch_m`` (min, max) m with
    probability ``glitch_prob`` (state INFERRED) and are NOT_TRACKED with ``not_tracked_prob``.
    """

    name: str
    nominal_rate_hz: float
    interval_jitter_s: float
    stamp_jitter_s: float
    dropout_prob: float
    dropout_burst_max: int = 1
    interval_range_s: tuple[float, float] | None = None
    force_noise_n: float = 0.0
    torque_noise_nm: float = 0.0
    position_noise_m: float = 0.0
    rotation_noise_rad: float = 0.0
    pressure_noise_kpa: float = 0.0
    idle_pressure_noise_kpa: float = 0.0
    glitch_prob: float = 0.0
    glitch_m: tuple[float, float] = (0.0, 0.0)
    not_tracked_prob: float = 0.0


DEVICE_SPECS: MappingProxyType[str, DeviceSpec] = MappingProxyType(
    {
        "ft": DeviceSpec("ft", 1000.0, 2e-6, 5e-6, 1e-3, force_noise_n=0.05, torque_noise_nm=0.005),
        "mocap": DeviceSpec(
            "mocap",
            120.0,
            2e-5,
            2e-5,
            1e-3,
            dropout_burst_max=5,
            position_noise_m=2e-4,
            rotation_noise_rad=1e-3,
        ),
        "tactile": DeviceSpec(
            "tactile",
            100.0,
            0.0,
            1e-4,
            5e-3,
            interval_range_s=(0.008, 0.012),
            pressure_noise_kpa=0.3,
            idle_pressure_noise_kpa=0.02,
        ),
        "kinect": DeviceSpec(
            "kinect",
            30.0,
            5e-4,
            2e-4,
            5e-3,
            position_noise_m=8e-3,
            glitch_prob=2e-3,
            glitch_m=(0.03, 0.08),
            not_tracked_prob=2e-4,
        ),
    }
)


@dataclass(frozen=True)
class DeviceClock:
    """A device clock: reading at true world time t (s) is ``offset_s + t·(1 + drift_ppm·1e-6)``.

    Each stamp also carries Gaussian jitter of σ ``jitter_s`` s.
    """

    offset_s: float
    drift_ppm: float
    jitter_s: float

    def reading_s(self, t_s: np.ndarray) -> np.ndarray:
        """Jitter-free clock reading, s, at true world times ``t_s`` (s)."""
        return self.offset_s + np.asarray(t_s, dtype=float) * (1.0 + self.drift_ppm * 1e-6)


@dataclass
class DeviceSamples:
    """What one device delivered over a demonstration; arrays share their first axis (n,).

    ``t_s``: true acquisition times, s, increasing. ``seq``: uint64 sequence numbers from 0;
    a dropped sample consumes one and is absent, so gaps in ``seq`` are the drops.
    ``clock_ns``: device clock readings, ns relative to the session anchor, strictly
    increasing. ``values``: per-device arrays (see ``device_info``). ``dropped``: count.
    """

    device: str
    t_s: np.ndarray
    seq: np.ndarray
    clock_ns: np.ndarray
    values: dict[str, np.ndarray]
    dropped: int


def _spec(device: str) -> DeviceSpec:
    try:
        return DEVICE_SPECS[device]
    except (KeyError, TypeError):
        valid = ", ".join(DEVICES)
        raise ValueError(f"unknown device {device!r}; valid devices: {valid}") from None


def _rng(demo: Demonstration, device: str, stream: int, *extra: int) -> np.random.Generator:
    """Generator for (seed, trial, setup, device, stream, extra…); never Python ``hash()``."""
    keys = [demo.seed, demo.trial, demo.setup_spec.index, 10 * DEVICES.index(device) + stream]
    return np.random.default_rng(np.random.SeedSequence([*keys, *extra]))


def device_clock(demo: Demonstration, device: str) -> DeviceClock:
    """The clock of ``device`` during ``demo``; deterministic per (device, setup, trial, seed)."""
    spec = _spec(device)
    rng = _rng(demo, device, 1)
    sign = rng.choice([-1.0, 1.0], 2)
    return DeviceClock(
        offset_s=float(sign[0] * rng.uniform(0.3, 5.0)),
        drift_ppm=float(sign[1] * rng.uniform(10.0, 80.0)),
        jitter_s=spec.stamp_jitter_s,
    )


def _acquisition_times(
    spec: DeviceSpec, clock: DeviceClock, duration_s: float, rng: np.random.Generator
) -> np.ndarray:
    """True times (s) of every attempted acquisition in [0, duration_s]."""
    period = 1.0 / spec.nominal_rate_hz
    n = int(np.ceil(duration_s * spec.nominal_rate_hz * 1.3)) + 16
    if spec.interval_range_s is not None:
        steps = rng.uniform(*spec.interval_range_s, n)
    else:
        steps = period + rng.normal(0.0, spec.interval_jitter_s, n)
    # The device paces itself on its own clock, so world-time intervals shrink by the drift.
    steps = np.maximum(steps, 0.3 * period) / (1.0 + clock.drift_ppm * 1e-6)
    t = rng.uniform(0.0, period) + np.concatenate([[0.0], np.cumsum(steps[:-1])])
    return t[t <= duration_s]


def _dropouts(spec: DeviceSpec, n: int, rng: np.random.Generator) -> np.ndarray:
    """Boolean mask (n,) of dropped samples; the first and last are always kept."""
    starts = np.flatnonzero(rng.random(n) < spec.dropout_prob)
    lengths = rng.integers(1, spec.dropout_burst_max + 1, len(starts))
    drop = np.zeros(n, dtype=bool)
    for s, length in zip(starts, lengths, strict=True):
        drop[s : s + length] = True
    drop[[0, -1]] = False
    return drop


def _stamps_ns(clock: DeviceClock, t_s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Jittered clock readings, int64 ns, forced strictly increasing."""
    reading = clock.reading_s(t_s) + rng.normal(0.0, clock.jitter_s, len(t_s))
    ns = np.round(reading * 1e9).astype(np.int64)
    steps = np.arange(len(ns), dtype=np.int64)
    return np.maximum.accumulate(ns - steps) + steps


def _noisy_rotation(q: np.ndarray, sigma_rad: float, rng: np.random.Generator) -> np.ndarray:
    """``q`` (n, 4) xyzw perturbed by a small random rotation of σ ``sigma_rad`` per axis."""
    half = 0.5 * rng.normal(0.0, sigma_rad, (len(q), 3))
    delta = np.concatenate([half, np.ones((len(q), 1))], axis=1)
    out = quat_mul(q, delta)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def _ft_values(
    demo: BottleDemonstration, spec: DeviceSpec, t: np.ndarray, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    sigma = np.repeat([spec.force_noise_n, spec.torque_noise_nm], 3)
    return {"wrench": demo.wrench(t) + rng.normal(0.0, 1.0, (len(t), 6)) * sigma}


def _mocap_values(
    demo: BottleDemonstration, spec: DeviceSpec, t: np.ndarray, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    for body, pose in (("cap", demo.cap_pose), ("hand", demo.hand_pose)):
        trans, rot = pose(t)
        out[f"{body}_translation"] = trans + rng.normal(0.0, spec.position_noise_m, trans.shape)
        out[f"{body}_rotation"] = _noisy_rotation(rot, spec.rotation_noise_rad, rng)
    return out


def _tactile_values(
    demo: BottleDemonstration, spec: DeviceSpec, t: np.ndarray, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    sigma = np.full(len(PATCH_NAMES), spec.idle_pressure_noise_kpa)
    sigma[list(demo.contact_patches)] = spec.pressure_noise_kpa
    pressure = demo.tactile(t) + rng.normal(0.0, 1.0, (len(t), len(PATCH_NAMES))) * sigma
    return {"pressure_kpa": np.maximum(pressure, 0.0).astype(np.float32)}


def _kinect_values(
    demo: Demonstration, spec: DeviceSpec, t: np.ndarray, rng: np.random.Generator
) -> dict[str, np.ndarray]:
    pos = demo.skeleton(t)
    pos += rng.normal(0.0, spec.position_noise_m, pos.shape)
    states = np.full(pos.shape[:2], TrackingState.TRACKED, dtype=np.int32)
    glitch = rng.random(states.shape) < spec.glitch_prob
    direction = rng.normal(0.0, 1.0, (int(glitch.sum()), 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    pos[glitch] += direction * rng.uniform(*spec.glitch_m, (len(direction), 1))
    states[glitch] = TrackingState.INFERRED
    states[rng.random(states.shape) < spec.not_tracked_prob] = TrackingState.NOT_TRACKED
    return {"positions": pos, "states": states}


# The bottle-only devices take a BottleDemonstration; sample_device has already checked that
# the demonstration is watched by the device (setup_devices), so the table is typed loosely.
_VALUES: dict[str, Callable[[Any, DeviceSpec, np.ndarray, np.random.Generator],
                            dict[str, np.ndarray]]] = {
    "ft": _ft_values,
    "mocap": _mocap_values,
    "tactile": _tactile_values,
    "kinect": _kinect_values,
}


def sample_device(
    demo: Demonstration, device: str, *, seed_offset: int = 0, clock: DeviceClock | None = None,
    spec: DeviceSpec | None = None,
) -> DeviceSamples:
    """Sample ``demo`` over world time [0, ``demo.duration_s``] as ``device`` would.

    Deterministic for (demo's setup, trial, seed, ``device``, ``seed_offset`` ≥ 0); the clock
    does not depend on ``seed_offset``, only the timing, drops and noise do. ``clock`` and
    ``spec`` replace the device's own (for sweeps over clocks and sensor noise).
    """
    spec = spec or _spec(device)
    if device not in setup_devices(demo.setup):
        raise ValueError(f"{demo.setup} is watched only by {', '.join(setup_devices(demo.setup))}"
                         f", not by {device}")
    if int(seed_offset) != seed_offset or seed_offset < 0:
        raise ValueError(f"seed_offset must be an integer ≥ 0, found {seed_offset!r}")
    clock = clock or device_clock(demo, device)
    rng = _rng(demo, device, 2, int(seed_offset))
    t_all = _acquisition_times(spec, clock, demo.duration_s, rng)
    drop = _dropouts(spec, len(t_all), rng)
    t = t_all[~drop]
    return DeviceSamples(
        device=device,
        t_s=t,
        seq=np.flatnonzero(~drop).astype(np.uint64),
        clock_ns=_stamps_ns(clock, t, rng),
        values=_VALUES[device](demo, spec, t, rng),
        dropped=int(drop.sum()),
    )


_STREAMS = {
    "ft": ["wrench"],
    "mocap": ["cap", "hand"],
    "tactile": ["glove"],
    "kinect": ["skeleton"],
}


def _extra_info(device: str) -> dict[str, object]:
    if device == "ft":
        return {
            "units": {"force": "N", "torque": "N·m"},
            "fields": ["fx", "fy", "fz", "tx", "ty", "tz"],
            "frame_id": "ft_sensor",
        }
    if device == "mocap":
        return {
            "units": {"translation": "m", "rotation": "quaternion xyzw"},
            "parent_frame_id": "mocap_world",
            "child_frame_ids": {"cap": "cap", "hand": "hand"},
        }
    if device == "tactile":
        return {
            "units": {"pressure": "kPa", "area": "mm²"},
            "patch_names": list(PATCH_NAMES),
            "patch_area_mm2": list(PATCH_AREA_MM2),
        }
    return {
        "units": {"position": "m"},
        "frame_id": "kinect_camera",
        "joint_names": list(JOINT_NAMES),
        "joint_states": {str(int(s)): s.name for s in TrackingState},
    }


def device_info(device: str) -> dict[str, object]:
    """JSON-able static description of ``device``: rate (Hz), clock, streams, units, names."""
    spec = _spec(device)
    info: dict[str, object] = {
        "device": device,
        "nominal_rate_hz": spec.nominal_rate_hz,
        "clock": "device",
        "streams": list(_STREAMS[device]),
    }
    info.update(_extra_info(device))
    return info


def ground_truth_devices(
    demo: Demonstration, samples: Mapping[str, DeviceSamples] | None = None
) -> dict[str, dict[str, float | int]]:
    """JSON-able clock truth per device: offset_s (s), drift_ppm, jitter_s (s), rate (Hz), drops.

    ``samples`` (per device) avoids resampling; missing devices are sampled with
    ``seed_offset=0``.
    """
    out: dict[str, dict[str, float | int]] = {}
    for device in setup_devices(demo.setup):
        clock = device_clock(demo, device)
        got = samples.get(device) if samples is not None else None
        if got is None:
            got = sample_device(demo, device)
        out[device] = {
            "offset_s": clock.offset_s,
            "drift_ppm": clock.drift_ppm,
            "jitter_s": clock.jitter_s,
            "nominal_rate_hz": DEVICE_SPECS[device].nominal_rate_hz,
            "dropped": got.dropped,
        }
    return out
