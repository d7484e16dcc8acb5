"""A simulated demonstration as decoded recording arrays, without the transport or a file.

What ``recorder.reading.read_recording`` returns for a raw file of the same demonstration,
built straight from the device samples, so the aligner can be swept over many clocks quickly.
Receive times are the world times at the anchor (a lossless, zero-latency transport).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from recorder.arrays import Poses, RecordingArrays, Skeleton, Tactile, Wrench
from recorder.raw import metadata_json
from services.sim.bottle.body import JOINT_NAMES, PATCH_AREA_MM2, PATCH_NAMES
from services.sim.bottle.demonstration import make_bottle_demonstration
from services.sim.devices import (
    DEVICES,
    DeviceClock,
    DeviceSpec,
    device_clock,
    device_info,
    sample_device,
)

__all__ = ["ANCHOR_UNIX_NS", "simulated_recording"]

ANCHOR_UNIX_NS = 1_800_000_000_000_000_000
RIG = "bench1"


def simulated_recording(
    setup: str,
    trial: int,
    seed: int = 0,
    *,
    devices: tuple[str, ...] = DEVICES,
    clocks: Mapping[str, DeviceClock] | None = None,
    specs: Mapping[str, DeviceSpec] | None = None,
    end_taps: bool = True,
) -> RecordingArrays:
    """The arrays of one simulated trial; ``clocks`` and ``specs`` replace devices' own.

    The ``sim_ground_truth`` metadata holds each device's true clock, as a rig recording's does.
    """
    demo = make_bottle_demonstration(setup, trial, seed, end_taps=end_taps)
    clocks = dict(clocks or {})
    truth = demo.ground_truth()
    truth["devices"] = {}
    truth["anchor_unix_ns"] = ANCHOR_UNIX_NS
    metadata: dict[str, dict[str, str]] = {
        "session": {"rig": RIG, "setup": demo.setup, "trial": str(demo.trial),
                    "session_id": demo.session_id, "seed": str(seed)},
    }
    arrays: dict[str, object] = {"wrench": None, "tactile": None, "skeleton": None}
    poses: dict[str, Poses] = {}
    for device in devices:
        clock = clocks.get(device) or device_clock(demo, device)
        s = sample_device(demo, device, clock=clock, spec=(specs or {}).get(device))
        truth["devices"][device] = {"offset_s": clock.offset_s, "drift_ppm": clock.drift_ppm,
                                    "jitter_s": clock.jitter_s}
        metadata[f"device/{device}"] = metadata_json(device_info(device))
        stamp = s.clock_ns + np.int64(ANCHOR_UNIX_NS)
        receive = np.round(s.t_s * 1e9).astype(np.int64) + np.int64(ANCHOR_UNIX_NS)
        topic = f"pbd/{RIG}/{device}"
        v = s.values
        if device == "ft":
            arrays["wrench"] = Wrench(f"{topic}/wrench", receive, stamp, s.seq,
                                      v["wrench"][:, :3].copy(), v["wrench"][:, 3:].copy())
        elif device == "mocap":
            for body in ("cap", "hand"):
                poses[body] = Poses(f"{topic}/{body}", "mocap_world", body, receive, stamp,
                                    v[f"{body}_translation"], v[f"{body}_rotation"])
        elif device == "tactile":
            arrays["tactile"] = Tactile(f"{topic}/glove", PATCH_NAMES,
                                        np.asarray(PATCH_AREA_MM2, dtype=np.float64), receive,
                                        stamp, s.seq, v["pressure_kpa"])
        else:
            arrays["skeleton"] = Skeleton(f"{topic}/skeleton", JOINT_NAMES, receive, stamp,
                                          s.seq, np.ones(len(stamp), np.uint32), v["positions"],
                                          v["states"].astype(np.int8))
    metadata["sim_ground_truth"] = metadata_json(truth)
    messages = {f"pbd/{RIG}/{d}": 1 for d in devices}
    return RecordingArrays(
        path=Path(f"<sim {demo.session_id} seed {seed}>"),
        rig=RIG,
        start_ns=ANCHOR_UNIX_NS,
        poses=poses,
        events=None,
        metadata=metadata,
        messages=messages,
        skipped={},
        truncated=False,
        **arrays,  # type: ignore[arg-type]
    )
