"""Motion profiles shared by the simulated demonstrators and the bottle robot."""

from __future__ import annotations

from typing import overload

import numpy as np

__all__ = ["min_jerk"]


@overload
def min_jerk(x: float) -> float: ...
@overload
def min_jerk(x: np.ndarray) -> np.ndarray: ...
def min_jerk(x: np.ndarray | float) -> np.ndarray | float:
    """Minimum-jerk blend 0→1 of the phase ``x`` (a number or an array, dimensionless) on
    [0, 1], clipped outside: 10x³ − 15x⁴ + 6x⁵ (Flash & Hogan's model of reaching)."""
    c = np.clip(x, 0.0, 1.0)
    out: np.ndarray = c**3 * (10.0 - 15.0 * c + 6.0 * c**2)
    return out
