"""Rerun layout for the mimesis model and box runs (thesis Figs. 5-4, 5-8, 5-10 in spirit).

Left: the proto-symbol space in 3-D, one labelled point per primitive (``/space/protos``)
and the mixture that made the motion (``/space/mixture``, the coefficient-weighted point).
Right: the generated arm angles, one series per joint (``/angles/<arm>/generated/<joint>``,
arm ``left`` or ``right``), beside the demonstrations' mean motion of each primitive in the
mixture (``/angles/<arm>/<primitive>/<joint>``), all on the timeline ``t`` (s from the
motion's start). A
box run adds the box centre and the two palms in 3-D (``/world``) on the same timeline.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from dashboards.aligned import TABLEAU10
from dashboards.rrd import write_rrd
from learning.arm_angles import ANGLE_NAMES

TIME = "t"
SPACE = "/space"
ANGLES = "/angles"
WORLD = "/world"

__all__ = ["blueprint", "log_box_run", "log_motion", "write_box_run", "write_motion_rrd"]


def blueprint(with_world: bool) -> rrb.Blueprint:
    """Proto-symbol space (and the robot's box) left, arm angles right."""
    left: list[Any] = [rrb.Spatial3DView(name="Proto-symbol space", origin=SPACE)]
    if with_world:
        left.append(rrb.Spatial3DView(name="Box and palms (m)", origin=WORLD))
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(*left),
            rrb.Vertical(
                # An entity filter takes /** only at its end, so each arm has its subtree.
                rrb.TimeSeriesView(name="Left arm angles (rad) over time (s)",
                                   origin=f"{ANGLES}/left"),
                rrb.TimeSeriesView(name="Right arm angles (rad) over time (s)",
                                   origin=f"{ANGLES}/right"),
            ),
        ),
        rrb.TimePanel(timeline=TIME),
    )


def _series(rec: rr.RecordingStream, source: str, t_s: np.ndarray, angles: np.ndarray,
            color: tuple[int, int, int], width: float, strict: bool | None) -> None:
    index = [rr.TimeColumn(TIME, duration=np.round(np.asarray(t_s) * 1e9)
                           .astype("timedelta64[ns]"))]
    for j, name in enumerate(ANGLE_NAMES):
        path = f"{ANGLES}/{'left' if name.startswith('l_') else 'right'}/{source}/{name}"
        rec.log(path, rr.SeriesLines(names=f"{source} {name}",
                                     colors=[color], widths=[width]), static=True, strict=strict)
        rec.send_columns(path, index, rr.Scalars.columns(scalars=angles[:, j]), strict=strict)


def log_motion(rec: rr.RecordingStream, *, labels: list[str], primitives: list[str],
               points: np.ndarray, coefficients: dict[str, float], t_s: np.ndarray,
               angles: np.ndarray, demos: dict[str, np.ndarray], rate_hz: float,
               strict: bool | None = None) -> None:
    """The proto-symbol space with the mixture's point, and the angles beside the demos."""
    colors = [TABLEAU10[i % len(TABLEAU10)] for i in range(len(primitives))]
    pts = np.asarray(points, dtype=float)
    if pts.shape[1] < 3:
        pts = np.pad(pts, ((0, 0), (0, 3 - pts.shape[1])))
    rec.log(f"{SPACE}/protos", rr.Points3D(pts, labels=labels, colors=colors, radii=0.6),
            static=True, strict=strict)
    c = np.array([coefficients.get(p, 0.0) for p in primitives])
    rec.log(f"{SPACE}/mixture", rr.Points3D([c @ pts], labels=["generated"],
                                            colors=[(0, 0, 0)], radii=0.8),
            static=True, strict=strict)
    for i, name in enumerate(primitives):
        if name in demos and coefficients.get(name, 0.0) != 0.0:
            d = demos[name]
            _series(rec, name, np.arange(len(d)) / rate_hz, d, colors[i], 1.0,
                    strict)
    _series(rec, "generated", t_s, angles, (0, 0, 0), 2.5, strict)


def _demo_means(model: Any) -> dict[str, np.ndarray]:
    """Each primitive's HMM state means played at their expected durations: what the
    demonstrations look like to the model, for the plot beside the generated motion."""
    out = {}
    for name, hmm in model.hmms.items():
        frames = np.maximum(np.round(hmm.expected_durations()).astype(int), 1)
        out[name] = np.repeat(hmm.means_, frames, axis=0)
    return out


def _motion_kw(model: Any, g: Any) -> dict[str, Any]:
    return {"labels": list(model.space.labels_), "primitives": model.primitives,
            "points": model.space.points_, "coefficients": g.coefficients, "t_s": g.t_s,
            "angles": g.angles, "demos": _demo_means(model), "rate_hz": model.rate_hz}


def write_motion_rrd(path: Any, model: Any, g: Any) -> None:
    """Save a generated motion with the proto-symbol space as ``.rrd``."""
    write_rrd(str(path), "pbdlab-mimesis", "mimesis motion", blueprint(False), log_motion,
              **_motion_kw(model, g))


def _log_run(rec: rr.RecordingStream, *, run: Any, cfg: Any, strict: bool | None = None,
             **motion: Any) -> None:
    log_motion(rec, strict=strict, **motion)
    half = 0.5 * np.asarray(cfg.box_size_m)
    rec.log(f"{WORLD}/stand", rr.Points3D([[cfg.box_x_m, 0.0, cfg.stand_top_m]],
                                          labels=["stand top"], radii=0.01),
            static=True, strict=strict)
    index = [rr.TimeColumn(TIME, duration=np.round(np.asarray(run.time_s) * 1e9)
                           .astype("timedelta64[ns]"))]
    n = len(run.time_s)
    rec.send_columns(f"{WORLD}/box", index,
                     rr.Boxes3D.columns(centers=np.asarray(run.box_m)[:, :3],
                                        half_sizes=np.tile(half, (n, 1))), strict=strict)
    palms = np.asarray(run.palm_m).reshape(n, -1, 3)
    rec.send_columns(f"{WORLD}/palms", index,
                     rr.Points3D.columns(positions=palms.reshape(-1, 3)).partition(
                         [palms.shape[1]] * n), strict=strict)


def write_box_run(path: Any, model: Any, g: Any, cfg: Any, run: Any) -> None:
    """Save a box run (space, angles, box and palms) as ``.rrd``."""
    write_rrd(str(path), "pbdlab-boxes", "box run", blueprint(True), _log_run,
              run=run, cfg=cfg, **_motion_kw(model, g))


def log_box_run(rec: rr.RecordingStream, model: Any, g: Any, cfg: Any, run: Any,
                strict: bool | None = None) -> None:
    """A box run into ``rec`` as :func:`write_box_run` saves it (for a live viewer)."""
    _log_run(rec, run=run, cfg=cfg, strict=strict, **_motion_kw(model, g))
