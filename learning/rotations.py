"""Rotations: matrices about the axes, quaternions, and the 6-D continuous representation.

Quaternions are (w, x, y, z). The 6-D orientation ``o6`` (Zhou et al. 2019) is the first two
columns of a rotation matrix, (R[:, 0], R[:, 1]); :func:`o6_to_matrix` maps any non-degenerate
6-vector back to a rotation by Gram–Schmidt. Angles are in rad; every function takes a batch
(leading axes ``...``) unless it says otherwise.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from learning.errors import ParameterError

__all__ = [
    "matrix_to_quat",
    "o6_to_matrix",
    "o6_to_quat",
    "quat_to_matrix",
    "quat_to_o6",
    "quat_to_o6_one",
    "rot_x",
    "rot_y",
    "rot_z",
    "unit",
]

_EPS_NORM = 1e-9


def unit(v: np.ndarray) -> np.ndarray:
    """``v`` (..., n) divided by its norm along the last axis; a zero vector stays zero."""
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    out: np.ndarray = v / np.where(n > 0.0, n, 1.0)
    return out


def rot_x(a: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) by angles ``a`` (...), rad, about x."""
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1),
                     np.stack([z, s, c], -1)], -2)


def rot_y(a: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) by angles ``a`` (...), rad, about y."""
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1),
                     np.stack([-s, z, c], -1)], -2)


def rot_z(a: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) by angles ``a`` (...), rad, about z."""
    c, s, z, o = np.cos(a), np.sin(a), np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1),
                     np.stack([z, z, o], -1)], -2)


def quat_to_matrix(q_wxyz: Any) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) w, x, y, z (normalised here)."""
    q = np.asarray(q_wxyz, dtype=float)
    if q.shape[-1] != 4:
        raise ParameterError(f"q_wxyz: expected (..., 4), found shape {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not (np.isfinite(norm).all() and (norm > _EPS_NORM).all()):
        raise ParameterError("q_wxyz: quaternions must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    rows = [
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ]
    return np.stack(rows, axis=-1).reshape(q.shape[:-1] + (3, 3))


def quat_to_o6(q_wxyz: Any) -> np.ndarray:
    """6-D orientation (..., 6) = first two columns of the rotation of ``q_wxyz`` (..., 4).

    q and −q give the same o6 (no double cover).
    """
    r = quat_to_matrix(q_wxyz)
    return np.concatenate([r[..., :, 0], r[..., :, 1]], axis=-1)


def quat_to_o6_one(w: float, x: float, y: float, z: float) -> list[float]:
    """:func:`quat_to_o6` of one unit quaternion in plain floats: ~1 µs against numpy's
    ~30 µs of per-call overhead on a (4,) array, which a single HTTP plan paid."""
    return [1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y),
            2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)]


def o6_to_matrix(o6: Any) -> np.ndarray:
    """Rotation matrices (..., 3, 3) from 6-D orientations (..., 6) by Gram–Schmidt.

    b1 = a1/|a1|, b2 = (a2 − (b1·a2) b1)/|…|, b3 = b1 × b2, R = [b1 b2 b3] (columns). A
    ``ParameterError`` names the first row whose a1 is near zero or whose a2 is parallel to a1.
    """
    v = np.asarray(o6, dtype=float)
    if v.shape[-1] != 6:
        raise ParameterError(f"o6: expected (..., 6), found shape {v.shape}")
    a1, a2 = v[..., :3], v[..., 3:]
    n1 = np.sqrt(np.einsum("...i,...i->...", a1, a1))
    b1 = a1 / np.where(n1 > _EPS_NORM, n1, 1.0)[..., None]
    u2 = a2 - np.einsum("...i,...i->...", b1, a2)[..., None] * b1
    n2 = np.sqrt(np.einsum("...i,...i->...", u2, u2))
    bad = ~((n1 > _EPS_NORM) & (n2 > _EPS_NORM))
    if bad.any():
        first = np.argwhere(np.atleast_1d(bad))[0].tolist()
        raise ParameterError(f"o6: row {first} is degenerate (first column near zero or columns "
                             "parallel); no rotation")
    b2 = u2 / n2[..., None]
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def matrix_to_quat(r: Any) -> np.ndarray:
    """Unit quaternions (..., 4) w, x, y, z with w ≥ 0 of rotation matrices (..., 3, 3).

    Shepperd's method: each row uses the largest of 1 + trace and the 1 + 2 R_ii − trace, so
    no division is by a small number.
    """
    m = np.asarray(r, dtype=float)
    if m.shape[-2:] != (3, 3):
        raise ParameterError(f"r: expected (..., 3, 3), found shape {m.shape}")
    flat = m.reshape(-1, 3, 3)
    m00, m11, m22 = flat[:, 0, 0], flat[:, 1, 1], flat[:, 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([1 + tr, 1 + 2 * m00 - tr, 1 + 2 * m11 - tr, 1 + 2 * m22 - tr], axis=1)
    case = np.argmax(cand, axis=1)
    s = np.sqrt(np.maximum(cand[np.arange(len(flat)), case], 1e-300))  # s = 2 |q_case|
    d21, d02, d10 = flat[:, 2, 1] - flat[:, 1, 2], flat[:, 0, 2] - flat[:, 2, 0], \
        flat[:, 1, 0] - flat[:, 0, 1]
    s21, s02, s10 = flat[:, 2, 1] + flat[:, 1, 2], flat[:, 0, 2] + flat[:, 2, 0], \
        flat[:, 1, 0] + flat[:, 0, 1]
    q = np.empty((len(flat), 4))
    # The other components are sums or differences of off-diagonals over 2 s.
    c0, c1, c2, c3 = (case == 0), (case == 1), (case == 2), (case == 3)
    q[c0] = np.stack([s[c0] / 2, d21[c0] / (2 * s[c0]), d02[c0] / (2 * s[c0]),
                      d10[c0] / (2 * s[c0])], axis=1)
    q[c1] = np.stack([d21[c1] / (2 * s[c1]), s[c1] / 2, s10[c1] / (2 * s[c1]),
                      s02[c1] / (2 * s[c1])], axis=1)
    q[c2] = np.stack([d02[c2] / (2 * s[c2]), s10[c2] / (2 * s[c2]), s[c2] / 2,
                      s21[c2] / (2 * s[c2])], axis=1)
    q[c3] = np.stack([d10[c3] / (2 * s[c3]), s02[c3] / (2 * s[c3]), s21[c3] / (2 * s[c3]),
                      s[c3] / 2], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(m.shape[:-2] + (4,))


def o6_to_quat(v: np.ndarray) -> np.ndarray:
    """Unit quaternion (4,) w, x, y, z, w ≥ 0, of one o6 (6,): Gram–Schmidt and Shepperd in
    plain floats, for single queries (a few µs, not ~70 as through the array functions)."""
    a1x, a1y, a1z, a2x, a2y, a2z = (float(c) for c in v)
    n1 = math.sqrt(a1x * a1x + a1y * a1y + a1z * a1z)
    if not n1 > _EPS_NORM:
        raise ParameterError("o6: first column near zero; no rotation")
    b1x, b1y, b1z = a1x / n1, a1y / n1, a1z / n1
    dot = b1x * a2x + b1y * a2y + b1z * a2z
    u2x, u2y, u2z = a2x - dot * b1x, a2y - dot * b1y, a2z - dot * b1z
    n2 = math.sqrt(u2x * u2x + u2y * u2y + u2z * u2z)
    if not n2 > _EPS_NORM:
        raise ParameterError("o6: columns parallel; no rotation")
    b2x, b2y, b2z = u2x / n2, u2y / n2, u2z / n2
    b3x, b3y, b3z = b1y * b2z - b1z * b2y, b1z * b2x - b1x * b2z, b1x * b2y - b1y * b2x
    # R = [b1 b2 b3] as columns: R[i][j] is b_{j+1}'s i-th coordinate. Shepperd's method.
    m00, m11, m22 = b1x, b2y, b3z
    m21, m12 = b2z, b3y
    m02, m20 = b3x, b1z
    m10, m01 = b1y, b2x
    tr = m00 + m11 + m22
    cand = (1 + tr, 1 + 2 * m00 - tr, 1 + 2 * m11 - tr, 1 + 2 * m22 - tr)
    c = max(range(4), key=cand.__getitem__)
    s = math.sqrt(cand[c])
    f = 0.5 / s
    if c == 0:
        q = (0.5 * s, (m21 - m12) * f, (m02 - m20) * f, (m10 - m01) * f)
    elif c == 1:
        q = ((m21 - m12) * f, 0.5 * s, (m10 + m01) * f, (m02 + m20) * f)
    elif c == 2:
        q = ((m02 - m20) * f, (m10 + m01) * f, 0.5 * s, (m21 + m12) * f)
    else:
        q = ((m10 - m01) * f, (m02 + m20) * f, (m21 + m12) * f, 0.5 * s)
    sign = -1.0 if q[0] < 0 else 1.0
    norm = sign / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return np.array([q[0] * norm, q[1] * norm, q[2] * norm, q[3] * norm])
