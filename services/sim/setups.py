"""Which simulated demonstration a setup name stands for, and which devices watch it.

A bottle-cap setup (``b3c2``, thesis ch. 4) is watched by all four devices; a box task
(``box_small``, thesis ch. 5) only by the Kinect, whose skeleton is all chapter 5 uses.
"""

from __future__ import annotations

from services.sim.bottle import demonstration as bottle
from services.sim.boxes import demonstration as boxes

__all__ = ["Demonstration", "check_setup", "make_demonstration", "setup_devices"]

Demonstration = bottle.BottleDemonstration | boxes.BoxDemonstration

ALL_DEVICES: tuple[str, ...] = ("ft", "mocap", "tactile", "kinect")
BOX_DEVICES: tuple[str, ...] = ("kinect",)


def check_setup(name: str) -> str:
    """The setup's canonical name; an unknown one raises ValueError listing both families."""
    if boxes.is_box_setup(name):
        return name
    try:
        return bottle.parse_setup(name).name
    except ValueError as exc:
        raise ValueError(f"{exc}; or a box task: {', '.join(boxes.BOX_SETUPS)}") from None


def make_demonstration(setup: str, trial: int, seed: int) -> Demonstration:
    """The demonstration of (setup, trial, seed), either kind."""
    if boxes.is_box_setup(setup):
        return boxes.make_box_demonstration(setup, trial, seed)
    return bottle.make_bottle_demonstration(setup, trial, seed)


def setup_devices(setup: str) -> tuple[str, ...]:
    """The devices that watch ``setup``."""
    return BOX_DEVICES if boxes.is_box_setup(setup) else ALL_DEVICES
