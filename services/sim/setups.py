"""Which simulated world a setup name stands for, and which devices watch it.

A bottle-cap setup (``b3c2``, thesis ch. 4) is watched by all four devices; a box task
(``box_small``, thesis ch. 5) only by the Kinect, whose skeleton is all chapter 5 uses.
"""

from __future__ import annotations

from services.sim.bottle import demonstration as bottle
from services.sim.boxes import demonstration as boxes

__all__ = ["World", "check_setup", "make_world", "world_devices"]

World = bottle.Demonstration | boxes.BoxDemonstration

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


def make_world(setup: str, trial: int, seed: int) -> World:
    """The demonstration of (setup, trial, seed), either kind."""
    if boxes.is_box_setup(setup):
        return boxes.make_box_demonstration(setup, trial, seed)
    return bottle.make_demonstration(setup, trial, seed)


def world_devices(setup: str) -> tuple[str, ...]:
    """The devices that watch ``setup``."""
    return BOX_DEVICES if boxes.is_box_setup(setup) else ALL_DEVICES

