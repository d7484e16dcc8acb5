"""Arm angles recovered from the simulated Kinect against the demonstrator's true angles.

Every box demonstration (4 primitives × 5 trials × seeds 0-2) is sampled as the Kinect
delivers it (noise, glitches, untracked joints, drops), converted to the 8 arm angles at
30 Hz, low-passed at 5 Hz, and compared with ``BoxDemonstration.angles`` at the same times.

    python -m bench.kinect_angles
"""

from __future__ import annotations

import numpy as np

from learning.arm_angles import ANGLE_NAMES
from learning.kinect_motion import lowpass, skeleton_to_angles
from services.sim.bottle.demonstration import JOINT_NAMES
from services.sim.boxes.demonstration import BOX_SETUPS, make_box_demonstration
from services.sim.devices import sample_device


def main() -> int:
    errors = []
    for seed in range(3):
        for setup in BOX_SETUPS:
            for trial in range(1, 6):
                demo = make_box_demonstration(setup, trial, seed)
                got = sample_device(demo, "kinect")
                t, q = skeleton_to_angles(got.clock_ns, got.values["positions"],
                                          got.values["states"], JOINT_NAMES)
                truth = demo.angles(got.t_s[0] + t)  # device-clock drift < 0.5 ms here
                errors.append(np.degrees(lowpass(q, 30.0, 5.0) - truth))
    e = np.concatenate(errors)
    print(f"{len(errors)} demonstrations, 5 Hz filter: RMS {np.sqrt(np.mean(e ** 2)):.2f}°")
    for j, name in enumerate(ANGLE_NAMES):
        print(f"  {name:18s} {np.sqrt(np.mean(e[:, j] ** 2)):.2f}°")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
