"""The boxes skill (thesis ch. 5): train, generate, recognize, correct in words, measure
effects, infer a mixture, lift a box.

Mixtures are written ``small=0.3,big=0.7``; every primitive not named gets 0. A generated
motion is the 8 arm angles (rad) at the model's rate (30 Hz), written as CSV with a ``t_s``
column first. Effects tables are CSV with the two primitive names and ``effect`` (cm: the
box length, or the box centre height above the ground, that the robot lifted).
"""

from __future__ import annotations

import io
import json
import math
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from learning.arm_angles import ANGLE_NAMES
from learning.effects import EffectTable, LinearEffect, parse_effects_csv
from learning.errors import PbdlabError
from services.app.progress import Progress, silent
from services.app.store import DEFAULT_STORE, ModelStore
from services.controller.boxes import Generated, generate_motion
from services.trainer.boxes import BoxesModel, fit_hmm, read_motion

__all__ = ["EFFECT_COEFFICIENTS", "EFFECT_FILES", "BoxesRequestError", "CoefficientResult",
           "CorrectRequest", "Correction", "EffectsRequest", "EffectsResult", "GenerateRequest",
           "Generated", "LiftBoxRequest", "MotionResult", "TrainBoxesRequest", "coefficient",
           "correct", "effect_kind", "effects", "generate", "generate_motion", "infer",
           "keep_effects", "lift", "lift_box", "measure_effects", "motion_csv", "pair_of",
           "parse_mix", "read_effects", "recognize", "recognize_file", "train_boxes",
           "write_text"]

# Table 5.1 / 5.3: the mixing coefficients of the first primitive of the pair.
EFFECT_COEFFICIENTS = (1.0, 0.8, 0.5, 0.2, 0.0)
SIZE_PRIMITIVES = ("small", "big")
HEIGHT_PRIMITIVES = ("low", "high")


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
    n_states = int(model.manifest["parameters"]["n_states"])
    seqs = motion.versions
    if min(len(s) for s in seqs) < 2 * n_states:
        raise BoxesRequestError(f"{path}: {min(len(s) for s in seqs)} frames of movement, "
                                  f"too short for {n_states} states")
    hmm = fit_hmm(seqs, n_states, 0)
    rec = model.space.recognize(hmm)
    labels = model.space.labels_
    return {"recording": str(path), "recognized": rec.label,
            "point": [float(v) for v in rec.point],
            "distances": {lab: float(d) for lab, d in zip(labels, rec.distances, strict=True)},
            "setup": motion.setup}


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
    return parse_effects_csv(text, str(path))


def infer(table: EffectTable, target: float, *, allow_extrapolation: bool = False
          ) -> tuple[dict[str, float], LinearEffect]:
    """The mixture for ``target`` (cm) from an effects table, and the regression."""
    reg = LinearEffect.fit(table)
    return reg.coefficients(target, allow_extrapolation=allow_extrapolation), reg


def lift_box(model: BoxesModel, table: EffectTable, kind: str, value_m: float, *,
             seed: int = 0, allow_extrapolation: bool = False,
             rrd: Path | None = None) -> dict[str, Any]:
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
    return {"kind": kind, "value_m": value_m, "coefficients": coeffs_pair,
            "regression": {"intercept": reg.intercept, "slope": reg.slope, "r2": reg.r2},
            "box_size_m": list(cfg.box_size_m), "box_centre_height_m": cfg.box_centre_height_m,
            "success": bool(run.success), "failure": run.failure,
            "lifted_m": float(run.lifted_m), "slip_m": float(run.slip_m),
            "extrapolated": g.extrapolated, "frames": len(g.t_s)}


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


@dataclass(frozen=True)
class LiftBoxRequest:
    model: Path
    kind: str  # "size" (box length between the hands) or "height" (box centre above ground)
    value_m: float
    effects: Path | None = None  # default MODEL/effects/<kind>.csv, measured if missing
    allow_extrapolation: bool = False
    seed: int = 0
    rrd: Path | None = None


def lift(req: LiftBoxRequest, store: ModelStore | None = None, progress: Progress = silent
         ) -> dict[str, Any]:
    """Tables 5.2 / 5.4 end to end: the effects table (measured now if none is kept), the
    mixture for the box, its motion, executed on the two-arm robot."""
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
    return lift_box(model, table, req.kind, float(req.value_m), seed=req.seed,
                    allow_extrapolation=req.allow_extrapolation, rrd=req.rrd)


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
    table = read_effects(effects_csv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        coeffs, reg = infer(table, target, allow_extrapolation=allow_extrapolation)
    return CoefficientResult(coeffs, reg, [str(w.message) for w in caught])
