"""The boxes controller (thesis §5.3): a mixture of proto-symbols → a generated motion →
the two-arm robot in pybullet, against a box of a given size or height.

The primitives' state means are mixed in the robot's palm positions (Eq. 5.10 on the palms,
:class:`learning.arm_kinematics.PalmCoordinates`), not in its joint angles: the average of two
arm postures does not hold the palms where the average of their palms is, and in the mixtures of
the low and high primitives it opened them by 4–5 cm during the lift and let the box go."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learning.arm_kinematics import PalmCoordinates
from learning.generation import generate
from learning.hmm import LeftToRightHMM
from learning.mixing import MimesisExtrapolationWarning, mix
from services.trainer.boxes import BoxesModel

__all__ = ["GENERATE_SAMPLES", "MIXING_COORDINATES", "Generated", "box_world_for",
           "execute_motion", "generate_motion", "lift_with", "mixed_hmm"]

GENERATE_SAMPLES = 100  # sampled state paths averaged into one motion (Eq. 5.12)
#: Where the state means of a mixture are mixed: the two palms' positions.
MIXING_COORDINATES = PalmCoordinates()


@dataclass(frozen=True)
class Generated:
    """A generated motion: times (T,), s, and arm angles (T, 8), rad, with its mixture."""

    coefficients: dict[str, float]
    t_s: np.ndarray
    angles: np.ndarray
    extrapolated: bool


def mixed_hmm(model: BoxesModel, coefficients: dict[str, float], *,
              allow_extrapolation: bool = False) -> tuple[LeftToRightHMM, bool]:
    """The interpolated (or extrapolated) HMM of a mixture, Eqs. 5.5–5.11, its means mixed in
    the palms' positions (``MIXING_COORDINATES``)."""
    names = [n for n, c in coefficients.items() if c != 0.0] or list(coefficients)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MimesisExtrapolationWarning)
        hmm = mix([model.hmms[n] for n in names], [coefficients[n] for n in names],
                  allow_extrapolation=allow_extrapolation, coordinates=MIXING_COORDINATES)
    extrapolated = any(issubclass(w.category, MimesisExtrapolationWarning) for w in caught)
    return hmm, extrapolated


def generate_motion(model: BoxesModel, coefficients: dict[str, float], *, seed: int = 0,
                    allow_extrapolation: bool = False) -> Generated:
    """A motion for the mixture, by repeated sampling and time-normalised averaging (Eq. 5.12)."""
    hmm, extrapolated = mixed_hmm(model, coefficients, allow_extrapolation=allow_extrapolation)
    angles = generate(hmm, n_samples=GENERATE_SAMPLES, random_state=seed)
    return Generated(dict(coefficients), np.arange(len(angles)) / model.rate_hz, angles,
                     extrapolated)


def box_world_for(angles: np.ndarray, kind: str, value_m: float) -> Any:
    """The world a motion is tried in: a box whose length (``kind`` "size") or centre height
    ("height") is ``value_m``, m; the other dimension and the box's distance are where the
    motion (T, 8), rad, closes by forward kinematics."""
    from learning.arm_kinematics import grasp_estimate
    from services.sim.boxes.world import BoxWorldConfig

    est = grasp_estimate(angles)
    base = BoxWorldConfig()
    if kind == "size":
        return BoxWorldConfig(box_size_m=(value_m, base.box_size_m[1], base.box_size_m[2]),
                              box_centre_height_m=est["box_centre_height_m"],
                              box_x_m=est["box_x_m"])
    return BoxWorldConfig(box_size_m=(est["box_length_m"], base.box_size_m[1],
                                      base.box_size_m[2]),
                          box_centre_height_m=value_m, box_x_m=est["box_x_m"])


def execute_motion(angles: np.ndarray, rate_hz: float, kind: str, value_m: float
                   ) -> tuple[Any, Any]:
    """Execute a motion (T, 8), rad at ``rate_hz``, on the two-arm robot against the box of
    :func:`box_world_for`, wherever the motion was generated (here or by a service).
    Returns the world config and the run."""
    from services.sim.boxes.world import BoxWorld

    cfg = box_world_for(angles, kind, value_m)
    with BoxWorld(cfg) as world:
        run = world.execute(angles, rate_hz)
    return cfg, run


def lift_with(model: BoxesModel, coefficients: dict[str, float], kind: str, value_m: float,
              *, seed: int = 0, allow_extrapolation: bool = False, rrd: Path | None = None
              ) -> tuple[Generated, Any, Any]:
    """Generate the mixture's motion and execute it against a box whose length (``kind``
    "size") or centre height ("height") is ``value_m``, m; the other dimension is where the
    motion closes by forward kinematics. Returns the motion, the world config and the run."""
    g = generate_motion(model, coefficients, seed=seed, allow_extrapolation=allow_extrapolation)
    cfg, run = execute_motion(g.angles, model.rate_hz, kind, value_m)
    if rrd is not None:
        from dashboards.boxes import write_box_run

        write_box_run(rrd, model, g, cfg, run)
    return g, cfg, run
