"""Superquadric primitives: the inside–outside function, the object sigmoid, and the JSON
form of a compound object made of placed primitives (thesis §3.4.1, Eqs. 3.24–3.27).

Shape parameters follow Eq. 3.24 (ε1 shapes the z profile, ε2 the x–y cross-section):
sphere (ε1, ε2) = (1, 1), box (0.1, 0.1), cylinder (0.1, 1) (why not the thesis' list:
docs/learning.md). Sizes are semi-axes, m. Grasp planning on such objects is
:mod:`learning.compound_grasp`.

Example
-------
>>> prims = parse_compound('{"primitives": [{"name": "cylinder", "a": [0.04, 0.04, 0.075], '
...                        '"eps": [0.1, 1.0]}, {"name": "sphere", "a": [0.07, 0.07, 0.07], '
...                        '"eps": [1, 1], "position": [0, 0, 0.12]}]}')
>>> float(prims[1].r(np.array([0.0, 0.0, 0.12])))   # the sphere's centre is inside
0.0
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from numbers import Real
from typing import Any

import numpy as np
from scipy.special import expit

from learning.errors import ParameterError
from learning.rotations import quat_to_matrix

__all__ = [
    "SHAPES",
    "SIGMOID_GAIN",
    "Primitive",
    "inside_outside",
    "object_sigmoid",
    "parse_compound",
    "r",
]

SHAPES: dict[str, tuple[float, float]] = {
    "sphere": (1.0, 1.0),
    "cylinder": (0.1, 1.0),
    "box": (0.1, 0.1),
}
SIGMOID_GAIN = 100.0  # Eq. 3.27
_QUAT_MIN_NORM = 1e-6


# ---------------------------------------------------------------------- geometry


def inside_outside(points: Any, a: Any, eps: Any, centre: Any = None,
                   rotation: Any = None) -> np.ndarray:
    """Eq. 3.24: r of ``points`` (..., 3), m; < 1 inside, = 1 on the surface, > 1 outside.

    ``a`` (3,) semi-axes (m), ``eps`` (ε1, ε2), ``centre`` (3,) and ``rotation`` (3, 3)
    (primitive frame → points' frame) the pose. Coordinates enter as |x| so that fractional
    powers of negative numbers do not turn into NaN. Far outside, r may overflow to inf
    (still "outside").
    """
    p = np.asarray(points, dtype=float)
    if p.shape[-1] != 3:
        raise ParameterError(f"points: expected (..., 3), found shape {p.shape}")
    if centre is not None:
        p = p - np.asarray(centre, dtype=float)
    if rotation is not None:
        p = p @ np.asarray(rotation, dtype=float)  # row-vector form of Rᵀ (p − c)
    e1, e2 = (float(e) for e in eps)
    u = np.abs(p) / np.asarray(a, dtype=float)
    with np.errstate(over="ignore"):
        xy = u[..., 0] ** (2.0 / e2) + u[..., 1] ** (2.0 / e2)
        out: np.ndarray = xy ** (e2 / e1) + u[..., 2] ** (2.0 / e1)
    return out


r = inside_outside


def object_sigmoid(r_value: Any, gain: float = SIGMOID_GAIN) -> np.ndarray:
    """Eq. 3.27: s = 1 / (1 + exp(−gain (r − 1))): → 0 inside, 0.5 on the surface, → 1 out.

    Computed with ``scipy.special.expit``, which neither overflows nor warns (r = inf → 1).
    """
    out: np.ndarray = expit(gain * (np.asarray(r_value, dtype=float) - 1.0))
    return out


@dataclass(frozen=True, eq=False)
class Primitive:
    """A superquadric placed in a compound object's frame.

    ``name`` picks the trained :class:`GraspModel` (the model must have been trained on
    this size and shape); ``a`` semi-axes (3,), m; ``eps`` (ε1, ε2); ``position`` (3,), m;
    ``quaternion_wxyz`` (4,), normalised on construction (a near-zero one is refused).
    """

    name: str
    a: np.ndarray
    eps: np.ndarray
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    quaternion_wxyz: np.ndarray = field(default_factory=lambda: np.array([1.0, 0, 0, 0]))

    def __post_init__(self) -> None:
        checked = _check_primitive_fields(
            {"name": self.name, "a": self.a, "eps": self.eps, "position": self.position,
             "quaternion_wxyz": self.quaternion_wxyz}, "Primitive")
        for key, value in checked.items():
            object.__setattr__(self, key, value)

    @property
    def rotation(self) -> np.ndarray:
        """(3, 3) primitive frame → compound frame."""
        return quat_to_matrix(self.quaternion_wxyz)

    def r(self, points: Any) -> np.ndarray:
        """Eq. 3.24 at ``points`` (..., 3) in the compound frame."""
        return inside_outside(points, self.a, self.eps, self.position, self.rotation)

    def sigmoid(self, points: Any, gain: float = SIGMOID_GAIN) -> np.ndarray:
        """Eq. 3.27 at ``points`` (..., 3) in the compound frame."""
        return object_sigmoid(self.r(points), gain)


# ---------------------------------------------------------------------- JSON

_TOP_FIELDS = frozenset({"name", "description", "primitives"})
_PRIM_FIELDS = ("name", "a", "eps", "position", "quaternion_wxyz")


def _numbers(value: Any, n: int, where: str) -> np.ndarray:
    if isinstance(value, np.ndarray):
        value = value.tolist()
    if not isinstance(value, list | tuple) or len(value) != n:
        raise ParameterError(f"{where}: expected a list of {n} numbers, found {value!r}")
    out = np.empty(n)
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, Real):
            raise ParameterError(f"{where}[{i}]: expected a number, found {v!r}")
        if not math.isfinite(float(v)):
            raise ParameterError(f"{where}[{i}]: expected a finite number, found {v!r}")
        out[i] = float(v)
    return out


def _check_primitive_fields(fields: Mapping[str, Any], where: str) -> dict[str, Any]:
    unknown = sorted(set(fields) - set(_PRIM_FIELDS))
    if unknown:
        raise ParameterError(f"{where}.{unknown[0]}: unknown field; expected one of "
                             f"{', '.join(_PRIM_FIELDS)}")
    for key in ("name", "a", "eps"):
        if key not in fields:
            raise ParameterError(f"{where}.{key}: missing")
    name = fields["name"]
    if not isinstance(name, str) or not name:
        raise ParameterError(f"{where}.name: expected a non-empty string, found {name!r}")
    a = _numbers(fields["a"], 3, f"{where}.a")
    eps = _numbers(fields["eps"], 2, f"{where}.eps")
    for key, arr in (("a", a), ("eps", eps)):
        bad = np.flatnonzero(arr <= 0)
        if len(bad):
            raise ParameterError(f"{where}.{key}[{bad[0]}]: expected a positive number, found "
                                 f"{arr[bad[0]]!r}")
    position = _numbers(fields.get("position", [0.0, 0.0, 0.0]), 3, f"{where}.position")
    quat = _numbers(fields.get("quaternion_wxyz", [1.0, 0.0, 0.0, 0.0]), 4,
                    f"{where}.quaternion_wxyz")
    norm = float(np.linalg.norm(quat))
    if norm < _QUAT_MIN_NORM:
        raise ParameterError(f"{where}.quaternion_wxyz: norm {norm:.3g} is too close to zero to "
                             "give a rotation")
    return {"name": name, "a": a, "eps": eps, "position": position,
            "quaternion_wxyz": quat / norm}


def parse_compound(doc: str | Mapping[str, Any]) -> list[Primitive]:
    """Primitives of a compound description (JSON text or the parsed object).

    ``{"name": optional, "primitives": [{"name", "a", "eps", "position"?,
    "quaternion_wxyz"?}, ...]}``. A ``ParameterError`` names the field and index, e.g.
    ``primitives[1].a[2]: expected a positive number, found -0.1``.
    """
    if isinstance(doc, str):
        try:
            doc = json.loads(doc)
        except json.JSONDecodeError as exc:
            raise ParameterError(f"compound: not valid JSON ({exc})") from exc
    if not isinstance(doc, Mapping):
        raise ParameterError(f"compound: expected a JSON object, found {type(doc).__name__}")
    unknown = sorted(set(doc) - _TOP_FIELDS)
    if unknown:
        raise ParameterError(f"{unknown[0]}: unknown field; expected primitives (and name, "
                             "description)")
    prims = doc.get("primitives")
    if not isinstance(prims, list) or not prims:
        raise ParameterError(f"primitives: expected a non-empty list, found {prims!r}")
    out = []
    for i, p in enumerate(prims):
        where = f"primitives[{i}]"
        if not isinstance(p, Mapping):
            raise ParameterError(f"{where}: expected an object, found {p!r}")
        out.append(Primitive(**_check_primitive_fields(p, where)))
    return out
