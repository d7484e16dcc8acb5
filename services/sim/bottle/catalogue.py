"""The bottle-cap task (thesis §4.3.1): bottles and their thread friction, caps, setups.

A setup is a bottle–cap pair named ``b3c2``; its ``index`` is stable and seeds every random
draw of its demonstrations. What each friction level was calibrated to:
``docs/simulator.md``, section "bottle/catalogue.py", and
``shared/notes/rig-calibration.md``. Torques in N·m, lengths in m, angles in rad.
"""

from __future__ import annotations

from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

__all__ = [
    "BOTTLES",
    "CAPS",
    "NOVEL_SETUPS",
    "SETUPS",
    "TRAINING_SETUPS",
    "Bottle",
    "Cap",
    "Setup",
    "friction_torque",
    "parse_setup",
    "table_4_2_cluster",
]


@dataclass(frozen=True)
class Bottle:
    """A bottle and its thread friction.

    Attributes
    ----------
    name : str
        ``b1`` … ``b6``.
    description : str
        What the bottle is.
    breakaway_nm : float
        Static friction torque that must be exceeded to start the cap moving, N·m.
    kinetic_nm : float
        Kinetic friction torque once the seal has let go, N·m.
    decay_rad : float
        Angle constant of the exponential decay from break-away to kinetic, rad.
    height_m : float
        Height of the bottle mouth above the table, m.
    restick_nm : float
        Excess over kinetic, N·m, that a sticky thread regains while the hand is off the cap
        between turns; it lets go again over ``decay_rad`` at the start of every later turn.
    """

    name: str
    description: str
    breakaway_nm: float
    kinetic_nm: float
    decay_rad: float
    height_m: float
    restick_nm: float = 0.0


@dataclass(frozen=True)
class Cap:
    """A cap to grab (mounted on the bottle's own cap over the F/T sensor).

    Attributes
    ----------
    name : str
        ``c1`` … ``c5``.
    diameter_mm : float
        Cap diameter, mm.
    height_m : float
        Height of the grabbed cap (with the sensor) above the bottle mouth, m.
    """

    name: str
    diameter_mm: float
    height_m: float

    @property
    def radius_m(self) -> float:
        """Cap radius, m."""
        return self.diameter_mm * 5e-4


@dataclass(frozen=True)
class Setup:
    """A bottle–cap combination, named ``b3c2`` etc.; ``index`` is stable and seeds draws."""

    name: str
    bottle: Bottle
    cap: Cap
    index: int
    novel: bool


BOTTLES: MappingProxyType[str, Bottle] = MappingProxyType(
    {
        # Lubricated: hardly any stick-slip, so kinetic stays close to break-away.
        "b1": Bottle("b1", "body-lotion bottle, lubricated with lotion", 0.65, 0.55, 0.30, 0.18),
        "b2": Bottle("b2", "dry plastic bottle", 1.50, 0.60, 0.30, 0.20),
        "b3": Bottle("b3", "dry plastic bottle", 1.45, 0.58, 0.30, 0.22),
        # Honey glues the cap; while the hand is off it, the film sticks again (to about a dry
        # bottle's break-away) and lets go at the start of each later turn.
        "b4": Bottle("b4", "honey bottle, honey left on the thread", 3.50, 0.60, 0.35, 0.16,
                     restick_nm=0.90),
        "b5": Bottle("b5", "large dry plastic bottle (novel)", 2.20, 0.90, 0.30, 0.30),
        "b6": Bottle("b6", "glass bottle with a plastic cap (novel)", 1.00, 0.42, 0.30, 0.24),
    }
)

CAPS: MappingProxyType[str, Cap] = MappingProxyType(
    {
        "c1": Cap("c1", 25.0, 0.020),
        "c2": Cap("c2", 42.0, 0.022),
        "c3": Cap("c3", 56.0, 0.025),
        "c4": Cap("c4", 80.0, 0.028),
        "c5": Cap("c5", 110.0, 0.032),
    }
)

TRAINING_SETUPS: tuple[str, ...] = ("b1c3", "b2c3", "b3c1", "b3c2", "b3c3", "b3c4", "b4c3")
# b6 (glass) gets the thesis' reference cap c3, so only the bottle is novel.
NOVEL_SETUPS: tuple[str, ...] = ("b5c5", "b6c3")

SETUPS: MappingProxyType[str, Setup] = MappingProxyType(
    {
        name: Setup(name, BOTTLES[name[:2]], CAPS[name[2:]], i, name in NOVEL_SETUPS)
        for i, name in enumerate(TRAINING_SETUPS + NOVEL_SETUPS)
    }
)


def parse_setup(name: str) -> Setup:
    """Look up a setup by name (``b3c2``); raise ``ValueError`` naming it and the valid ones."""
    try:
        return SETUPS[name]
    except (KeyError, TypeError):
        valid = ", ".join(SETUPS)
        raise ValueError(f"unknown setup {name!r}; valid setups: {valid}") from None


def friction_torque(
    bottle: Bottle, angle_rad: np.ndarray, turn_start_rad: np.ndarray | float = 0.0
) -> np.ndarray:
    """Nominal thread friction torque, N·m, at ``angle_rad`` turned since break-away.

    Break-away at 0 decays exponentially to kinetic over about the first radian (a seal, or
    honey, letting go); an instant drop would make cycle 1 look like the later ones. A later
    turn, starting at ``turn_start_rad`` > 0, first breaks what the thread re-stuck while at
    rest (``bottle.restick_nm``, e.g. honey re-adhering), which lets go the same way.
    """
    theta = np.maximum(np.asarray(angle_rad, dtype=float), 0.0)
    start = np.asarray(turn_start_rad, dtype=float)
    excess = bottle.breakaway_nm - bottle.kinetic_nm
    torque = bottle.kinetic_nm + excess * np.exp(-theta / bottle.decay_rad)
    since = np.maximum(theta - start, 0.0)
    return torque + np.where(start > 0.0, bottle.restick_nm, 0.0) * np.exp(
        -since / bottle.decay_rad
    )


# Thesis Table 4.2: phase I of these setups went with phase II of b4c3 (cluster 2).
_TABLE_4_2_PHASE_I_CLUSTER_2 = ("b2c3", "b3c1", "b3c2", "b3c3", "b3c4")


def table_4_2_cluster(setup: str, cycle: int) -> int:
    """The cluster (1, 2 or 3) thesis Table 4.2 puts cycle ``cycle`` of ``setup`` in."""
    if setup == "b4c3":
        return 1 if cycle == 1 else 2
    if setup in _TABLE_4_2_PHASE_I_CLUSTER_2 and cycle == 1:
        return 2
    return 3
