"""Grasp quality: the Ferrari–Canny ε (L1) measure of a set of frictional contacts (thesis §3.2.1).

Each contact's Coulomb friction cone is linearised into ``n_edges`` forces with unit normal
component, ``f_j = n + μ (cos φ_j t1 + sin φ_j t2)``; each force gives a primitive wrench
``[f; (p − c) × f / ρ]``. The grasp wrench space of the L1 metric (Ferrari and Canny, 1992) is
the convex hull of all primitive wrenches; the grasp is force-closure when the origin lies
strictly inside it, and ε is the distance from the origin to the nearest facet (0 otherwise).

``ρ`` makes torques commensurable with forces; callers pass the object's largest distance from
``c`` to its surface (GraspIt!'s choice), so ε does not change when the object is scaled.
Optionally each contact is a soft finger: ``torsion_m`` adds ± a torsional moment
``torsion_m · n`` per edge (pure point contacts can never resist a torque about the line
through two antipodal contacts, so two-finger grasps need it).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from learning.errors import ParameterError

__all__ = ["epsilon_quality", "primitive_wrenches"]

_EPS_MIN = 1e-9  # ε below this is treated as the origin lying on the hull boundary


def _tangents(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (k, 3) each orthogonal to the unit ``normals`` (k, 3)."""
    # Cross with the world axis least aligned with n, so the tangent never degenerates.
    helper = np.eye(3)[np.argmin(np.abs(normals), axis=1)]
    t1 = np.cross(normals, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(normals, t1)
    return t1, t2


def primitive_wrenches(
    points_m: np.ndarray,
    normals: np.ndarray,
    *,
    mu: float = 0.5,
    n_edges: int = 8,
    center_m: np.ndarray | None = None,
    rho_m: float = 1.0,
    torsion_m: float = 0.0,
) -> np.ndarray:
    """Primitive wrenches (k · n_edges [· 2], 6) of ``k`` contacts.

    Parameters
    ----------
    points_m : (k, 3) contact points in the object frame, m.
    normals : (k, 3) contact normals pointing into the object (the direction the finger
        pushes); normalised here.
    mu : Coulomb friction coefficient; 0 gives one frictionless wrench per contact.
    n_edges : edges of each linearised friction cone.
    center_m : (3,) torque reference point (the object's centre), m; the origin by default.
    rho_m : characteristic length dividing torques, m.
    torsion_m : soft-finger torsional coefficient, m (0: point contact with friction).
    """
    p = np.asarray(points_m, dtype=float).reshape(-1, 3)
    n = np.asarray(normals, dtype=float).reshape(-1, 3)
    if p.shape != n.shape:
        raise ParameterError(f"normals: expected as many as points_m, found {n.shape} and "
                             f"{p.shape}")
    if not rho_m > 0.0:
        raise ParameterError(f"rho_m must be > 0, got {rho_m!r}")
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    c = np.zeros(3) if center_m is None else np.asarray(center_m, dtype=float)
    if mu > 0.0:
        t1, t2 = _tangents(n)
        phi = 2.0 * np.pi * np.arange(n_edges) / n_edges
        # (k, m, 3): the cone's edges, normal component 1
        cos, sin = np.cos(phi)[None, :, None], np.sin(phi)[None, :, None]
        forces = n[:, None, :] + mu * (cos * t1[:, None, :] + sin * t2[:, None, :])
    else:
        forces = n[:, None, :]
    torques = np.cross((p - c)[:, None, :], forces) / rho_m
    if torsion_m > 0.0:
        twist = (torsion_m / rho_m) * n[:, None, :]
        forces = np.concatenate([forces, forces], axis=1)
        torques = np.concatenate([torques + twist, torques - twist], axis=1)
    return np.concatenate([forces, torques], axis=2).reshape(-1, 6)


def epsilon_quality(
    points_m: np.ndarray,
    normals: np.ndarray,
    *,
    mu: float = 0.5,
    n_edges: int = 8,
    center_m: np.ndarray | None = None,
    rho_m: float = 1.0,
    torsion_m: float = 0.0,
) -> float:
    """Ferrari–Canny ε of the contacts: > 0 exactly for force-closure grasps.

    Arguments as for :func:`primitive_wrenches`. Wrench sets that do not span the 6-D wrench
    space (too few contacts, all wrenches in a hyperplane) cannot contain the origin in their
    interior and give 0, as do sets Qhull rejects as degenerate.
    """
    w = primitive_wrenches(
        points_m, normals, mu=mu, n_edges=n_edges, center_m=center_m, rho_m=rho_m,
        torsion_m=torsion_m,
    )
    if w.shape[0] < 7 or np.linalg.matrix_rank(w, tol=1e-9) < 6:
        return 0.0
    try:
        hull = ConvexHull(w)
    except QhullError:
        return 0.0
    # Facet equations a·x + b ≤ 0 inside, |a| = 1: -b is the origin's distance to each facet
    # plane, positive for all facets exactly when the origin is inside.
    eps = float(np.min(-hull.equations[:, -1]))
    return eps if eps > _EPS_MIN else 0.0
