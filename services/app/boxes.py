"""The boxes skill (thesis ch. 5): train, generate, recognize, correct in words, measure
effects, infer a mixture, lift a box.

Mixtures are written ``small=0.3,big=0.7``; every primitive not named gets 0. A generated
motion is the 8 arm angles (rad) at the model's rate (30 Hz), written as CSV with a ``t_s``
column first. Effects tables are CSV with the two primitive names and ``effect`` (cm: the
box length, or the box centre height above the ground, that the robot lifted).
"""

from __future__ import annotations

import csv
import io
import json
import math
import struct
import tempfile
import threading
import warnings
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from learning.arm_angles import ANGLE_NAMES
from learning.effects import EffectTable, LinearEffect, parse_effects_csv
from learning.errors import PbdlabError
from services.app.progress import Progress, silent
from services.app.store import DEFAULT_STORE, ModelStore
from services.controller.boxes import Generated, generate_motion
from services.trainer.boxes import CUTOFFS_HZ, BoxesModel, fit_hmm, read_motion

if TYPE_CHECKING:
    from dashboards.live import LiveView, RerunTarget

__all__ = ["EFFECT_COEFFICIENTS", "EFFECT_FILES", "HEIGHT_PRIMITIVES", "MAX_MOTION_FRAMES",
           "MAX_RECOGNIZE_FRAMES", "MAX_RECORDING_S", "SIZE_PRIMITIVES", "BoxesRequestError",
           "CoefficientResult", "CorrectRequest", "Correction", "EffectsRequest",
           "EffectsResult", "GenerateRequest", "Generated", "LiftBoxRequest", "MotionResult",
           "NoEffectsTable", "TrainBoxesRequest", "coefficient", "coefficient_for", "correct",
           "correct_mixture", "effect_kind", "effects", "effects_table", "generate",
           "generate_mixture", "generate_motion", "infer", "keep_effects", "kept_effects", "lift",
           "lift_box", "lift_motion", "measure_effects", "mixture", "motion_csv", "pair_of",
           "parse_mix", "read_effects", "recognize", "recognize_angles", "recognize_file",
           "recognize_recording", "train_boxes", "write_text"]

# Table 5.1 / 5.3: the mixing coefficients of the first primitive of the pair.
EFFECT_COEFFICIENTS = (1.0, 0.8, 0.5, 0.2, 0.0)
SIZE_PRIMITIVES = ("small", "big")
HEIGHT_PRIMITIVES = ("low", "high")
# Bounds for requests that come from outside (the HTTP service): a mixture whose motion would
# be longer than this is refused before anything is sampled (100 samples of it are held in
# memory at once), and so is an unseen motion too long to fit an HMM to in a request.
MAX_MOTION_FRAMES = 1800  # 60 s at 30 Hz; demonstrations last a few seconds
MAX_RECOGNIZE_FRAMES = 3600  # 120 s at 30 Hz
MAX_RECORDING_S = 1200.0  # the Kinect stream of an uploaded recording, first to last stamp

# warnings.catch_warnings swaps process-wide state: generation (mixed_hmm records the
# extrapolation warning) and HMM fits (quiet_hmmlearn) must not interleave theirs when a
# service runs them in threads, or a warning lands in the wrong call and a filter leaks.
_WARNINGS = threading.Lock()


class BoxesRequestError(PbdlabError):
    """A mixture, primitive or effects request that cannot be carried out."""


def parse_mix(text: str, primitives: list[str]) -> dict[str, float]:
    """``small=0.3,big=0.7`` → {primitive: coefficient} over all ``primitives`` (0 if not
    named). Names must be known; values numbers; the check of the sum is :func:`mix`'s."""
    out = dict.fromkeys(primitives, 0.0)
    seen = set()
    for part in (p.strip() for p in text.split(",")):
        if not part:
            continue
        name, eq, value = part.partition("=")
        name = name.strip()
        if not eq:
            raise BoxesRequestError(f"mixture {text!r}: {part!r} is not name=coefficient")
        if name not in out:
            raise BoxesRequestError(f"mixture {text!r}: unknown primitive {name!r}; this "
                                      f"model has {', '.join(primitives)}")
        if name in seen:
            raise BoxesRequestError(f"mixture {text!r}: {name} given twice")
        try:
            out[name] = float(value)
        except ValueError:
            raise BoxesRequestError(f"mixture {text!r}: {value!r} for {name} is not a "
                                      f"number") from None
        if not math.isfinite(out[name]):
            raise BoxesRequestError(f"mixture {text!r}: {name}={value} is not finite")
        seen.add(name)
    if not seen:
        raise BoxesRequestError(f"mixture {text!r}: expected name=coefficient pairs, e.g. "
                                  f"{primitives[0]}=0.5,{primitives[-1]}=0.5")
    return out


def motion_csv(g: Generated) -> str:
    """``t_s`` then the 8 angles, rad, one row per frame."""
    out = io.StringIO()
    out.write(",".join(("t_s", *ANGLE_NAMES)) + "\n")
    np.savetxt(out, np.column_stack([g.t_s, g.angles]), delimiter=",", fmt="%.6f")
    return out.getvalue()


def recognize_file(model: BoxesModel, path: Path) -> dict[str, Any]:
    """Place an unseen recording in the proto-symbol space and name it (§5.2.2)."""
    motion = read_motion(path)
    res = _recognized(model, motion.versions, str(path), max_frames=None)
    return {"recording": str(path), "recognized": res["recognized"], "point": res["point"],
            "distances": res["distances"], "setup": motion.setup}


def _recognized(model: BoxesModel, versions: list[np.ndarray], where: str, *,
                max_frames: int | None) -> dict[str, Any]:
    """§5.2.2 on a motion's filtered versions (k, 8), rad: an HMM of the model's state count
    is fitted to them and placed by its distances to the known HMMs; the nearest names it."""
    n_states = int(model.manifest["parameters"]["n_states"])
    frames = min(len(s) for s in versions)
    if frames < 2 * n_states:
        raise BoxesRequestError(f"{where}: {frames} frames of movement, too short for "
                                f"{n_states} states")
    if max_frames is not None and frames > max_frames:
        raise BoxesRequestError(f"{where}: {frames} frames of movement; at most {max_frames} "
                                f"({max_frames / model.rate_hz:g} s at {model.rate_hz:g} Hz)")
    with _WARNINGS:
        hmm = fit_hmm(versions, n_states, 0)
    rec = model.space.recognize(hmm)
    labels = model.space.labels_
    return {"recognized": rec.label, "point": [float(v) for v in rec.point],
            "distances": {lab: float(d) for lab, d in zip(labels, rec.distances, strict=True)},
            "frames": frames}


def recognize_angles(model: BoxesModel, angles: np.ndarray, rate_hz: float, *,
                     max_frames: int = MAX_RECOGNIZE_FRAMES) -> dict[str, Any]:
    """§5.2.2 for a motion given as arm angles (n, 8), rad, ordered as ``ANGLE_NAMES``,
    sampled at ``rate_hz``: resampled (linearly) onto the model's grid, then filtered and
    trimmed as a recording is (§5.3), fitted and named as :func:`recognize_file` does."""
    from learning.kinect_motion import KinectMotionError, training_motions

    q = np.asarray(angles, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(ANGLE_NAMES) or len(q) < 2:
        raise BoxesRequestError(f"angles: expected (n ≥ 2, {len(ANGLE_NAMES)}) rows of "
                                f"{', '.join(ANGLE_NAMES)}, rad; found shape {q.shape}")
    if not np.isfinite(q).all():
        raise BoxesRequestError("angles: expected finite numbers, found NaN or infinity")
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise BoxesRequestError(f"rate_hz: expected a positive number, found {rate_hz!r}")
    duration_s = (len(q) - 1) / rate_hz
    grid_frames = int(math.floor(duration_s * model.rate_hz + 1e-9)) + 1
    if grid_frames > max_frames:
        raise BoxesRequestError(f"angles: {len(q)} rows at {rate_hz:g} Hz last "
                                f"{duration_s:.1f} s; at most {max_frames / model.rate_hz:g} s")
    if rate_hz == model.rate_hz:
        t, grid = np.arange(len(q)) / rate_hz, q
    else:
        t = np.arange(grid_frames) / model.rate_hz
        src = np.arange(len(q)) / rate_hz
        grid = np.column_stack([np.interp(t, src, q[:, j]) for j in range(q.shape[1])])
    try:
        versions = training_motions(t, grid, CUTOFFS_HZ)
    except KinectMotionError as exc:
        raise BoxesRequestError(f"angles: {exc}") from None
    return {**_recognized(model, versions, "angles", max_frames=max_frames), "setup": None}


def recognize_recording(model: BoxesModel, data: bytes, *, name: str = "recording",
                        max_frames: int = MAX_RECOGNIZE_FRAMES) -> dict[str, Any]:
    """§5.2.2 for a raw MCAP recording held in memory (e.g. an upload), named ``name`` in
    every message. The reader takes a file, so the bytes go to a private temporary one."""
    from recorder.reading import read_recording

    with tempfile.TemporaryDirectory(prefix="pbdlab-recognize-") as tmp:
        path = Path(tmp) / "recording.raw.mcap"
        path.write_bytes(data)
        try:
            # The angles go on a 30 Hz grid from the first stamp to the last: one stamp
            # garbled far away would ask for a grid of billions of frames.
            sk = read_recording(path).skeleton
            if sk is not None and len(sk.stamp_ns) > 1:
                span_s = (int(sk.stamp_ns.max()) - int(sk.stamp_ns.min())) / 1e9
                if span_s > MAX_RECORDING_S:
                    raise BoxesRequestError(f"{name}: the Kinect stream spans {span_s:.0f} s "
                                            f"from its first stamp to its last; at most "
                                            f"{MAX_RECORDING_S:g} s")
            motion = read_motion(path)
        except PbdlabError as exc:
            # read_motion prefixes the reader's message, which names the file already.
            text = str(exc).replace(f"{path}: {path}: ", f"{path}: ")
            raise BoxesRequestError(text.replace(str(path), name)) from None
        except (ValueError, IndexError, KeyError, OverflowError, struct.error) as exc:
            # Bytes from outside may be shaped in ways the reader never meets in our files.
            raise BoxesRequestError(f"{name}: not a readable recording ({type(exc).__name__}: "
                                    f"{exc})") from None
    setup = motion.setup if motion.setup != "recording.raw.mcap" else None
    return {**_recognized(model, motion.versions, name, max_frames=max_frames), "setup": setup}


def effect_kind(pair: tuple[str, str]) -> str:
    """``size`` for small/big, ``height`` for low/high; anything else needs saying."""
    if set(pair) == set(SIZE_PRIMITIVES):
        return "size"
    if set(pair) == set(HEIGHT_PRIMITIVES):
        return "height"
    raise BoxesRequestError(f"pair {','.join(pair)}: say which effect to measure "
                              f"(effect: size or height)")


def measure_effects(model: BoxesModel, pair: tuple[str, str], kind: str, *, seed: int = 0,
                    progress: Progress = silent) -> tuple[EffectTable, list[dict[str, Any]]]:
    """Tables 5.1 / 5.3: for each coefficient of ``EFFECT_COEFFICIENTS`` the motion mixing
    pair[0] (c) and pair[1] (1 − c) is generated and executed against boxes of nearby sizes
    (or heights) until the range it lifts is found; the effect is its centre, cm."""
    from learning.arm_kinematics import grasp_estimate
    from services.app.box_effects import find_lifted_height, find_lifted_size

    tick = progress
    for name in pair:
        if name not in model.hmms:
            raise BoxesRequestError(f"unknown primitive {name!r}; this model has "
                                      f"{', '.join(model.primitives)}")
    effects, details = [], []
    for c in EFFECT_COEFFICIENTS:
        coeffs = dict.fromkeys(model.primitives, 0.0)
        coeffs[pair[0]], coeffs[pair[1]] = c, 1.0 - c
        g = generate_motion(model, coeffs, seed=seed)
        est = grasp_estimate(g.angles)
        if kind == "size":
            found: Any = find_lifted_size(g.angles, model.rate_hz,
                                          height_m=est["box_centre_height_m"])
        else:
            # The box each motion closes on, by FK; the search is over its height.
            found = find_lifted_height(g.angles, model.rate_hz, size_m=est["box_length_m"])
        effect = math.nan if found.effect_m is None else 100.0 * found.effect_m
        effects.append(effect)
        details.append({"coefficients": {pair[0]: c, pair[1]: 1.0 - c},
                        "estimate_m": found.estimate_m, "effect_m": found.effect_m,
                        "lifted_range_m": found.lifted_range_m,
                        "trials": [{"value_m": t.value_m, "success": t.run.success,
                                    "failure": t.run.failure} for t in found.trials]})
        tick(f"{pair[0]}={c:g} {pair[1]}={1 - c:g}: FK estimate {100 * found.estimate_m:.1f} "
             f"cm; lifted {'nothing' if math.isnan(effect) else f'{effect:.1f} cm'} in "
             f"{len(found.trials)} executions")
    table = EffectTable(pair, np.asarray(EFFECT_COEFFICIENTS), np.asarray(effects))
    return table, details


def read_effects(path: Path) -> EffectTable:
    try:
        text = Path(path).read_text()
    except OSError as exc:
        raise BoxesRequestError(f"{path}: cannot read ({exc.strerror})") from None
    return effects_table(text, str(path))


def effects_table(text: str, where: str = "effects") -> EffectTable:
    """An effects table from CSV text (:func:`learning.effects.parse_effects_csv`); text the
    csv module cannot split (a bare carriage return inside a field) is refused in one line."""
    try:
        return parse_effects_csv(text, where)
    except csv.Error as exc:
        raise BoxesRequestError(f"{where}: not CSV ({exc})") from None


def infer(table: EffectTable, target: float, *, allow_extrapolation: bool = False
          ) -> tuple[dict[str, float], LinearEffect]:
    """The mixture for ``target`` (cm) from an effects table, and the regression."""
    reg = LinearEffect.fit(table)
    return reg.coefficients(target, allow_extrapolation=allow_extrapolation), reg


def lift_box(model: BoxesModel, table: EffectTable, kind: str, value_m: float, *,
             seed: int = 0, allow_extrapolation: bool = False,
             rrd: Path | None = None, view: LiveView | None = None) -> dict[str, Any]:
    """Tables 5.2 / 5.4: the mixture for a box of length (or centre height) ``value_m``
    from the effects table, its generated motion, executed against that box."""
    from services.controller.boxes import lift_with

    coeffs_pair, reg = infer(table, 100.0 * value_m, allow_extrapolation=allow_extrapolation)
    coeffs = dict.fromkeys(model.primitives, 0.0)
    for name, c in coeffs_pair.items():
        if name not in coeffs:
            raise BoxesRequestError(f"the effects table names {name!r}; this model has "
                                    f"{', '.join(model.primitives)}")
        coeffs[name] = c
    g, cfg, run = lift_with(model, coeffs, kind, value_m, seed=seed,
                            allow_extrapolation=allow_extrapolation, rrd=rrd)
    if view is not None:
        from dashboards.boxes import blueprint, log_box_run

        view.log_once("pbdlab-boxes", f"box {kind} {100 * value_m:.1f} cm", blueprint(True),
                      lambda rec: log_box_run(rec, model, g, cfg, run))
    regression = {"intercept": reg.intercept, "slope": reg.slope, "r2": reg.r2}
    return _lifted(kind, value_m, coeffs_pair, regression, g.extrapolated, len(g.t_s), cfg, run)


def lift_motion(t_s: np.ndarray, angles: np.ndarray, rate_hz: float, kind: str,
                value_m: float, *, coefficients: Mapping[str, float],
                regression: Mapping[str, float], extrapolated: bool) -> dict[str, Any]:
    """:func:`lift_box` for a motion generated elsewhere (a ``pbdlab serve``): times (T,), s,
    and arm angles (T, 8), rad, at ``rate_hz``, executed here against the box; the mixture
    and the regression it came from are reported as they were given. The same motion gives
    the same run as :func:`lift_box` does in process."""
    from services.controller.boxes import execute_motion

    if kind not in EFFECT_FILES:
        raise BoxesRequestError(f"kind must be size or height, got {kind!r}")
    q = np.ascontiguousarray(angles, dtype=float)
    t = np.asarray(t_s, dtype=float)
    if q.ndim != 2 or q.shape[1] != len(ANGLE_NAMES) or len(q) < 2 or t.shape != (len(q),):
        raise BoxesRequestError(f"motion: expected (T ≥ 2, {len(ANGLE_NAMES)}) angles and T "
                                f"times, found {q.shape} and {t.shape}")
    if not (np.isfinite(q).all() and math.isfinite(rate_hz) and rate_hz > 0):
        raise BoxesRequestError("motion: expected finite angles and a positive rate")
    cfg, run = execute_motion(q, rate_hz, kind, value_m)
    return _lifted(kind, value_m, dict(coefficients),
                   {k: regression[k] for k in ("intercept", "slope", "r2")}, extrapolated,
                   len(t), cfg, run)


def _lifted(kind: str, value_m: float, coefficients: dict[str, float],
            regression: dict[str, float], extrapolated: bool, frames: int, cfg: Any, run: Any
            ) -> dict[str, Any]:
    return {"kind": kind, "value_m": value_m, "coefficients": coefficients,
            "regression": regression,
            "box_size_m": list(cfg.box_size_m), "box_centre_height_m": cfg.box_centre_height_m,
            "success": bool(run.success), "failure": run.failure,
            "lifted_m": float(run.lifted_m), "slip_m": float(run.slip_m),
            "extrapolated": extrapolated, "frames": frames}


EFFECT_FILES = {"size": "size.csv", "height": "height.csv"}


def write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` atomically (a temporary file renamed over it)."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(text)
        tmp.replace(path)
    except OSError as exc:
        raise BoxesRequestError(f"{path}: cannot write ({exc.strerror})") from None


@dataclass(frozen=True)
class TrainBoxesRequest:
    source: Path  # folder of raw box recordings (pbdlab collect boxes)
    out: Path
    n_states: int | None = 10  # None: the cross-validated choice
    cross_validate: bool = True
    seed: int = 0


def train_boxes(req: TrainBoxesRequest, progress: Progress = silent) -> dict[str, Any]:
    """One left-to-right HMM per primitive and the proto-symbol space; the report."""
    from services.trainer.boxes import train_boxes as read_fit_write

    return read_fit_write(req.source, req.out, n_states=req.n_states, seed=req.seed,
                          cross_validate=req.cross_validate, progress=progress)


def pair_of(text: str) -> tuple[str, str]:
    """``small,big`` → ("small", "big"); two different names."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if len(parts) != 2 or parts[0] == parts[1]:
        raise BoxesRequestError(f"pair must name two different primitives, e.g. small,big; "
                                f"got {text!r}")
    return parts[0], parts[1]


def keep_effects(model: BoxesModel, pair: tuple[str, str], kind: str, *, seed: int = 0,
                 progress: Progress = silent) -> tuple[EffectTable, Path]:
    """Measure the effects table and keep it, with every trial, in ``MODEL/effects/``."""
    table, details = measure_effects(model, pair, kind, seed=seed, progress=progress)
    cache = Path(model.folder) / "effects" / EFFECT_FILES[kind]
    write_text(cache, table.to_csv())
    write_text(cache.with_suffix(".json"), json.dumps(details, indent=1) + "\n")
    return table, cache


class NoEffectsTable(BoxesRequestError):
    """The model folder keeps no effects table of the kind asked for."""


def kept_effects(model: BoxesModel, kind: str) -> tuple[EffectTable, Path]:
    """The effects table :func:`keep_effects` kept in ``MODEL/effects/`` for ``kind`` (size
    or height), and its path; :class:`NoEffectsTable` if none was measured."""
    if kind not in EFFECT_FILES:
        raise BoxesRequestError(f"kind must be size or height, got {kind!r}")
    path = Path(model.folder) / "effects" / EFFECT_FILES[kind]
    if not path.is_file():
        pair = SIZE_PRIMITIVES if kind == "size" else HEIGHT_PRIMITIVES
        raise NoEffectsTable(f"no {kind} effects table kept in the model folder (effects/"
                             f"{EFFECT_FILES[kind]}); measure the effects of {','.join(pair)} "
                             f"on the robot first")
    return read_effects(path), path


@dataclass(frozen=True)
class LiftBoxRequest:
    model: Path
    kind: str  # "size" (box length between the hands) or "height" (box centre above ground)
    value_m: float
    effects: Path | None = None  # default MODEL/effects/<kind>.csv, measured if missing
    allow_extrapolation: bool = False
    seed: int = 0
    rrd: Path | None = None
    rerun: RerunTarget | None = None  # the run shown live when it is done


def lift(req: LiftBoxRequest, store: ModelStore | None = None, progress: Progress = silent,
         on_live: Callable[[LiveView], None] | None = None) -> dict[str, Any]:
    """Tables 5.2 / 5.4 end to end: the effects table (measured now if none is kept), the
    mixture for the box, its motion, executed on the two-arm robot. With ``req.rerun`` the
    run goes to a live view too (the layout of its ``.rrd``), handed to ``on_live`` open."""
    if req.kind not in EFFECT_FILES:
        raise BoxesRequestError(f"kind must be size or height, got {req.kind!r}")
    if not (isinstance(req.value_m, int | float) and math.isfinite(req.value_m)
            and 0 < req.value_m < 5):
        raise BoxesRequestError(f"{req.kind} must be a length in (0, 5) m, got {req.value_m!r}")
    model = _load(req.model, store)
    path = req.effects or Path(req.model) / "effects" / EFFECT_FILES[req.kind]
    if Path(path).is_file():
        table = read_effects(path)
    else:
        pair = SIZE_PRIMITIVES if req.kind == "size" else HEIGHT_PRIMITIVES
        progress(f"no effects table at {path}: measuring it now ({','.join(pair)})")
        table, _ = keep_effects(model, pair, req.kind, seed=req.seed, progress=progress)
        write_text(Path(path), table.to_csv())
    from services.app.live import showing

    with showing(req.rerun, on_live) as view:
        return lift_box(model, table, req.kind, float(req.value_m), seed=req.seed,
                        allow_extrapolation=req.allow_extrapolation, rrd=req.rrd, view=view)


def _load(model: Path, store: ModelStore | None) -> BoxesModel:
    loaded: BoxesModel = (store or DEFAULT_STORE).load(model, "boxes")
    return loaded


@dataclass(frozen=True)
class MotionResult:
    """A generated motion's summary; the motion itself is in ``motion``."""

    coefficients: dict[str, float]
    frames: int
    duration_s: float
    rate_hz: float
    extrapolated: bool
    motion: Generated

    def to_json(self) -> dict[str, Any]:
        return {"coefficients": self.coefficients, "frames": self.frames,
                "duration_s": self.duration_s, "extrapolated": self.extrapolated}


def _motion(model: BoxesModel, coefficients: dict[str, float], *, seed: int,
            allow_extrapolation: bool, out: Path | None, rrd: Path | None) -> MotionResult:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = generate_motion(model, coefficients, seed=seed,
                            allow_extrapolation=allow_extrapolation)
    if out is not None:
        write_text(out, motion_csv(g))
    if rrd is not None:
        from dashboards.boxes import write_motion_rrd

        write_motion_rrd(rrd, model, g)
    return MotionResult(g.coefficients, len(g.t_s), float(g.t_s[-1]) if len(g.t_s) else 0.0,
                        model.rate_hz, g.extrapolated, g)


@dataclass(frozen=True)
class GenerateRequest:
    model: Path
    mix: str  # e.g. "small=0.3,big=0.7"; primitives not named get 0
    allow_extrapolation: bool = False
    seed: int = 0
    out: Path | None = None  # CSV: t_s and the 8 arm angles, rad
    rrd: Path | None = None


def generate(req: GenerateRequest, store: ModelStore | None = None) -> MotionResult:
    """Eqs. 5.5–5.12: the mixture's HMM, sampled and averaged into one motion."""
    model = _load(req.model, store)
    return _motion(model, parse_mix(req.mix, model.primitives), seed=req.seed,
                   allow_extrapolation=req.allow_extrapolation, out=req.out, rrd=req.rrd)


def mixture(model: BoxesModel, mix: Mapping[str, float]) -> dict[str, float]:
    """{primitive: coefficient} over all of the model's primitives, in the model's order (0
    if not named), as :func:`parse_mix` gives for text; names must be known and values
    finite. The check of the sum and of negative values is :func:`mix`'s."""
    if not mix:
        raise BoxesRequestError(f"mix: expected primitive: coefficient pairs, e.g. "
                                f"{{{model.primitives[0]!r}: 0.5, {model.primitives[-1]!r}: "
                                f"0.5}}; found none")
    out = dict.fromkeys(model.primitives, 0.0)
    for name, c in mix.items():
        if name not in out:
            raise BoxesRequestError(f"mix: unknown primitive {name!r}; this model has "
                                    f"{', '.join(model.primitives)}")
        if not (isinstance(c, int | float) and math.isfinite(c)):
            raise BoxesRequestError(f"mix: {name}={c!r} is not a finite number")
        out[name] = float(c)
    return out


def generate_mixture(model: BoxesModel, mix: Mapping[str, float], *, seed: int = 0,
                     allow_extrapolation: bool = False,
                     max_frames: int = MAX_MOTION_FRAMES) -> MotionResult:
    """:func:`generate` on a loaded model and a mixture in memory ({primitive: c}; the
    unnamed get 0); the same seed gives the same motion. A mixture whose expected motion
    (Eq. 5.5) is longer than ``max_frames`` is refused before it is sampled."""
    from learning.generation import generate_frames
    from services.controller.boxes import mixed_hmm

    coefficients = mixture(model, mix)
    with _WARNINGS:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            hmm, _ = mixed_hmm(model, coefficients, allow_extrapolation=allow_extrapolation)
        expected = generate_frames(hmm)
        if expected > max_frames:
            raise BoxesRequestError(
                f"mix {_mix_text(coefficients)}: the motion would last {expected:.0f} frames "
                f"({expected / model.rate_hz:.0f} s); at most {max_frames} "
                f"({max_frames / model.rate_hz:g} s)")
        return _motion(model, coefficients, seed=seed, allow_extrapolation=allow_extrapolation,
                       out=None, rrd=None)


def _mix_text(coefficients: Mapping[str, float]) -> str:
    return ",".join(f"{k}={v:g}" for k, v in coefficients.items() if v)


def correct_mixture(model: BoxesModel, start: Mapping[str, float], sentence: str, *,
                    seed: int = 0) -> Correction:
    """:func:`correct` on a loaded model and a mixture in memory: the words move the
    mixture towards the proto-symbol they name (§5.2.4), the new one is generated."""
    from learning.motion_words import apply, parse

    begin = mixture(model, start)
    cmd = parse(sentence)
    new = apply(cmd, begin)
    motion = generate_mixture(model, new, seed=seed)
    return Correction(begin, sentence, cmd.target, cmd.step, new, motion)


@dataclass(frozen=True)
class CorrectRequest:
    model: Path
    start: str  # the mixture being corrected, e.g. "small=1"
    sentence: str  # e.g. "not high enough, go higher to grasp"
    seed: int = 0
    out: Path | None = None


@dataclass(frozen=True)
class Correction:
    start: dict[str, float]
    sentence: str
    target: str
    step: float
    to: dict[str, float]
    motion: MotionResult

    def to_json(self) -> dict[str, Any]:
        m = self.motion.to_json()
        return {"from": self.start, "command": self.sentence, "target": self.target,
                "step": self.step, "to": self.to,
                **{k: v for k, v in m.items() if k != "coefficients"}}


def correct(req: CorrectRequest, store: ModelStore | None = None) -> Correction:
    """§5.2.4: move the mixture towards the proto-symbol the words name, and generate."""
    from learning.motion_words import apply, parse

    model = _load(req.model, store)
    start = parse_mix(req.start, model.primitives)
    cmd = parse(req.sentence)
    new = apply(cmd, start)
    motion = _motion(model, new, seed=req.seed, allow_extrapolation=False, out=req.out,
                     rrd=None)
    return Correction(start, req.sentence, cmd.target, cmd.step, new, motion)


def recognize(model: Path, recording: Path, store: ModelStore | None = None) -> dict[str, Any]:
    """§5.2.2: the recording's HMM placed in the proto-symbol space, named by the nearest."""
    return recognize_file(_load(model, store), recording)


@dataclass(frozen=True)
class EffectsRequest:
    model: Path
    pair: str  # e.g. "small,big"
    out: Path  # effects CSV
    effect: str | None = None  # "size" or "height"; default from the pair
    seed: int = 0


@dataclass(frozen=True)
class EffectsResult:
    kind: str
    pair: tuple[str, str]
    table: EffectTable
    kept: Path  # the copy kept in the model folder
    lifted: int  # mixtures that lifted a box


def effects(req: EffectsRequest, store: ModelStore | None = None, progress: Progress = silent
            ) -> EffectsResult:
    """Tables 5.1 / 5.3, written to ``out`` and kept in ``MODEL/effects/``."""
    model = _load(req.model, store)
    pair = pair_of(req.pair)
    kind = req.effect or effect_kind(pair)
    if kind not in EFFECT_FILES:
        raise BoxesRequestError(f"effect must be size or height, got {kind!r}")
    table, kept = keep_effects(model, pair, kind, seed=req.seed, progress=progress)
    write_text(req.out, table.to_csv())
    lifted = sum(1 for e in table.effect if not math.isnan(e))
    return EffectsResult(kind, pair, table, kept, lifted)


@dataclass(frozen=True)
class CoefficientResult:
    coefficients: dict[str, float]
    regression: LinearEffect
    warnings: list[str]


def coefficient(effects_csv: Path, target: float, *, allow_extrapolation: bool = False
                ) -> CoefficientResult:
    """Tables 5.2 / 5.4: the mixture whose effect is ``target`` (the table's unit, cm)."""
    if not math.isfinite(target):
        raise BoxesRequestError(f"target must be a finite number, got {target!r}")
    return coefficient_for(read_effects(effects_csv), target,
                           allow_extrapolation=allow_extrapolation)


def coefficient_for(table: EffectTable, target: float, *, allow_extrapolation: bool = False,
                    primitives: list[str] | None = None) -> CoefficientResult:
    """:func:`coefficient` on a table in memory; with ``primitives`` (a model's), a table
    naming another primitive is refused."""
    if not math.isfinite(target):
        raise BoxesRequestError(f"target must be a finite number, got {target!r}")
    if primitives is not None:
        for name in table.names:
            if name not in primitives:
                raise BoxesRequestError(f"the effects table names {name!r}; this model has "
                                        f"{', '.join(primitives)}")
    with _WARNINGS, warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        coeffs, reg = infer(table, target, allow_extrapolation=allow_extrapolation)
    return CoefficientResult(coeffs, reg, [str(w.message) for w in caught])
