"""Rerun layout and logging for grasp planning (thesis §3.2–3.5, Figs. 3-13(g), 3-15, 3-17).

One 3-D view in the object frame (m): the object (``/scene/object``, a mesh or its boxes),
the grasp model's hand-position marginal as 1-σ ellipsoids (``/scene/gmm``), the starting
hand positions as small points (``/scene/start``), the planned hand poses as arrows from the
palm along its approach axis, hand z (``/scene/plan/approach``), with a short arrow along
hand x (``/scene/plan/x``), and a line from each start to its plan (``/scene/projection``),
green where the grasp held, red where it did not, grey when unknown. ``/notes`` holds text
rows (model, timings, success rate).

Everything is static: a plan has no time, only a start and an end.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dashboards.aligned import TABLEAU10
from dashboards.rrd import StreamLogger, write_rrd

SCENE = "/scene"
OBJECT = f"{SCENE}/object"
GMM = f"{SCENE}/gmm"
START = f"{SCENE}/start"
PLAN = f"{SCENE}/plan"
PROJECTION = f"{SCENE}/projection"
NOTES = "/notes"
NOTE_TIMELINE = "note"  # sequence: row number of each note

AXIS_LENGTH_M = 0.05
APPROACH_LENGTH_M = 0.04
FINGER_AXIS_LENGTH_M = 0.015
START_RADIUS_M = 0.003
ARROW_RADIUS_M = 0.0015
LINE_RADIUS_M = 0.0006

_OBJECT_RGB = (170, 170, 190)
_START_RGB = (230, 230, 230)
_SUCCESS_RGB = (44, 160, 44)
_FAILURE_RGB = (214, 39, 40)
_UNKNOWN_RGB = (150, 150, 150)
_APPROACH_RGB = (31, 119, 180)
_FINGER_RGB = (255, 127, 14)
_COMPONENT_ALPHA = 70

Mesh = tuple[np.ndarray, np.ndarray]
Box = tuple[np.ndarray, np.ndarray, np.ndarray]


def blueprint() -> rrb.Blueprint:
    """The object-frame scene on the left, the notes on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(name="Grasp plans (object frame, m)", origin=SCENE),
            rrb.TextLogView(name="Notes", origin=NOTES),
            column_shares=[3, 1],
        ),
        collapse_panels=True,
    )


def component_color(k: int) -> tuple[int, int, int, int]:
    """RGBA of GMM component ``k`` (0-based)."""
    return (*TABLEAU10[k % len(TABLEAU10)], _COMPONENT_ALPHA)


def log_grasps(rec: rr.RecordingStream, *, object_mesh: Mesh | None = None,
               object_boxes: Sequence[Box] | None = None, gmm_means: np.ndarray,
               gmm_covs: np.ndarray, start_positions: np.ndarray, start_quats: np.ndarray,
               planned_positions: np.ndarray, planned_quats: np.ndarray,
               success: np.ndarray | None = None, notes: Sequence[str] = (),
               strict: bool | None = None) -> None:
    """Log one planning run, all in the object frame (positions m, quaternions w, x, y, z).

    ``object_mesh`` (vertices (v, 3), triangle indices (f, 3)) and/or ``object_boxes``, each
    (centre (3,), half sizes (3,), quaternion (4,)); ``gmm_means`` (K, 3) and ``gmm_covs``
    (K, 3, 3), the model's hand-position marginal (m, m²); ``start_*`` and ``planned_*``
    (n, 3) and (n, 4); ``success`` (n,) bool or None (unknown); ``notes`` one text row each.
    ``strict`` as in Rerun: True raises on data it cannot log; None or False warns.
    """
    out = StreamLogger(rec, strict)
    out.static(SCENE, rr.TransformAxes3D(AXIS_LENGTH_M))
    if object_mesh is not None:
        verts, faces = object_mesh
        out.static(f"{OBJECT}/mesh", rr.Mesh3D(
            vertex_positions=np.asarray(verts, dtype=np.float32),
            triangle_indices=np.asarray(faces, dtype=np.uint32), albedo_factor=_OBJECT_RGB))
    if object_boxes:
        centres, halves, quats = (np.array([b[i] for b in object_boxes], dtype=float)
                                  for i in range(3))
        out.static(f"{OBJECT}/boxes", rr.Boxes3D(
            centers=centres, half_sizes=halves, quaternions=_xyzw(quats),
            colors=[_OBJECT_RGB], fill_mode="solid"))
    _log_gmm(out, np.asarray(gmm_means, dtype=float), np.asarray(gmm_covs, dtype=float))
    start = np.asarray(start_positions, dtype=float).reshape(-1, 3)
    plan = np.asarray(planned_positions, dtype=float).reshape(-1, 3)
    if len(start) != len(plan) or len(np.asarray(start_quats).reshape(-1, 4)) != len(start):
        raise ValueError(f"start and planned poses: expected the same n, found "
                         f"{len(start)} starts and {len(plan)} plans")
    colors = _success_colors(success, len(plan))
    out.static(START, rr.Points3D(start, radii=START_RADIUS_M, colors=[_START_RGB]))
    rot = _quat_to_matrix(np.asarray(planned_quats, dtype=float).reshape(-1, 4))
    out.static(f"{PLAN}/approach", rr.Arrows3D(
        origins=plan, vectors=APPROACH_LENGTH_M * rot[:, :, 2], radii=ARROW_RADIUS_M,
        colors=colors))
    out.static(f"{PLAN}/x", rr.Arrows3D(
        origins=plan, vectors=FINGER_AXIS_LENGTH_M * rot[:, :, 0], radii=ARROW_RADIUS_M / 2,
        colors=[_FINGER_RGB]))
    if len(plan):
        out.static(PROJECTION, rr.LineStrips3D(
            np.stack([start, plan], axis=1), radii=LINE_RADIUS_M, colors=colors))
    if notes:
        rows = np.arange(len(notes), dtype=np.int64)
        rec.send_columns(NOTES, [rr.TimeColumn(NOTE_TIMELINE, sequence=rows)],
                         rr.TextLog.columns(text=list(notes), level=["INFO"] * len(notes)),
                         strict=strict)


def write_grasp_rrd(path: str, title: str, **kw: object) -> None:
    """Save a planning run as ``.rrd`` with :func:`blueprint` as its default layout;
    ``kw`` as :func:`log_grasps`."""
    write_rrd(path, "pbdlab-grasp", title, blueprint(), log_grasps, **kw)



def _log_gmm(out: StreamLogger, means: np.ndarray, covs: np.ndarray) -> None:
    """1-σ ellipsoids: half sizes √λ and axes the eigenvectors of each covariance."""
    if means.shape[0] == 0:
        return
    if means.shape[1:] != (3,) or covs.shape != (len(means), 3, 3):
        raise ValueError(f"gmm_means, gmm_covs: expected (K, 3) and (K, 3, 3), found "
                         f"{means.shape} and {covs.shape}")
    lam, vec = np.linalg.eigh(0.5 * (covs + covs.transpose(0, 2, 1)))
    vec[:, :, 2] *= np.sign(np.linalg.det(vec))[:, None]  # proper rotations (det +1)
    k = len(means)
    out.static(GMM, rr.Ellipsoids3D(
        centers=means, half_sizes=np.sqrt(np.maximum(lam, 0.0)),
        quaternions=_xyzw(_matrix_to_quat(vec)),
        colors=[component_color(i) for i in range(k)], fill_mode="solid",
        labels=[f"k={i}" for i in range(k)], show_labels=False))


def _success_colors(success: np.ndarray | None, n: int) -> np.ndarray:
    if success is None:
        return np.tile(np.array(_UNKNOWN_RGB, dtype=np.uint8), (n, 1))
    ok = np.asarray(success, dtype=bool).reshape(-1)
    if len(ok) != n:
        raise ValueError(f"success: expected ({n},), found ({len(ok)},)")
    return np.where(ok[:, None], np.array(_SUCCESS_RGB), np.array(_FAILURE_RGB)).astype(np.uint8)


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    """Rerun's component order, x, y, z, w, normalised."""
    q = np.asarray(q_wxyz, dtype=float).reshape(-1, 4)
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    return q[:, [1, 2, 3, 0]]


def _quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    """(n, 3, 3) from (n, 4) w, x, y, z."""
    q = q_wxyz / np.linalg.norm(q_wxyz, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=1).reshape(-1, 3, 3)


def _matrix_to_quat(r: np.ndarray) -> np.ndarray:
    """(n, 4) w, x, y, z of rotations (n, 3, 3), Shepperd's method (largest pivot)."""
    tr = np.trace(r, axis1=1, axis2=2)
    d = np.diagonal(r, axis1=1, axis2=2)
    cand = np.column_stack([1 + tr, 1 + 2 * d - tr[:, None]])
    case = np.argmax(cand, axis=1)
    s = np.sqrt(np.maximum(cand[np.arange(len(r)), case], 1e-300))  # 2 |q_case|
    d21, d02, d10 = r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]
    s21, s02, s10 = r[:, 2, 1] + r[:, 1, 2], r[:, 0, 2] + r[:, 2, 0], r[:, 1, 0] + r[:, 0, 1]
    table = np.stack([
        np.column_stack([s * s, d21, d02, d10]),
        np.column_stack([d21, s * s, s10, s02]),
        np.column_stack([d02, s10, s * s, s21]),
        np.column_stack([d10, s02, s21, s * s]),
    ])  # each row 2 s q; the pivot entry is s² = 2 s (s/2)
    q = table[case, np.arange(len(r))]
    return q / np.linalg.norm(q, axis=1, keepdims=True)
