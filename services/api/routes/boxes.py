"""Motion primitives of a boxes model (thesis ch. 5): generate a motion from a mixture of
proto-symbols, recognize an unseen motion, correct a mixture in words, and infer the mixture
for a wanted effect from an effects table.

The computing (sampling, HMM fits) runs off the event loop; the application layer keeps
those calls from interleaving (see ``services.app.boxes``), so one slow recognition delays
the other boxes requests, never the other routes.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from fastapi import APIRouter, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import HTTPException, RequestValidationError
from fastapi.responses import Response
from pydantic import ValidationError

from learning.arm_angles import ANGLE_NAMES
from learning.motion_words import GRAMMAR
from services.api.app import MiB, service
from services.api.bodies import (
    MAX_MOTION_ROWS,
    CoefficientAnswer,
    CoefficientRequest,
    CommandAnswer,
    CommandRequest,
    GenerateRequest,
    MotionAnswer,
    Problem,
    RecognizeAnswer,
    RecognizeRequest,
)
from services.api.registry import Entry, NotFound
from services.api.routes._answer import JsonRoute, answer
from services.api.routes.models import ModelName

__all__ = ["RECORDING_MAX_BYTES", "router"]

router = APIRouter(prefix="/v1/models/{name}", tags=["boxes"], route_class=JsonRoute)

RECORDING_MAX_BYTES = 32 * MiB  # an uploaded raw recording (a Kinect stream: ~12 kB/s)
JSON, BINARY, CSV = "application/json", "application/octet-stream", "text/csv"

_CSV_EXAMPLE = ("t_s," + ",".join(ANGLE_NAMES) + "\n0.000000,0.012000,1.402000,-0.030000,"
                "0.210000,-0.011000,1.398000,0.029000,0.208000\n")
_UNPROCESSABLE = ("a mixture naming an unknown primitive, not summing to 1, negative without "
                  "extrapolate, infeasible (Eq. 5.8) or too long; a sentence the grammar does "
                  "not know; a motion too short or too long; a table that does not parse")


def _boxes(request: Request, name: str) -> Entry:
    """The boxes model ``name``: 404 if there is none, 409 if of another kind."""
    return service(request).registry.get(name, "boxes")


def _motion(entry: Entry, res: Any) -> dict[str, Any]:
    """A :class:`~services.app.boxes.MotionResult` as the answer's fields."""
    g = res.motion
    return {"model": entry.name, "version": entry.version or "",
            "coefficients": res.coefficients, "extrapolated": res.extrapolated,
            "frames": res.frames, "duration_s": res.duration_s, "rate_hz": res.rate_hz,
            "angles": list(ANGLE_NAMES), "t_s": np.ascontiguousarray(g.t_s, dtype=float),
            "motion": np.ascontiguousarray(g.angles, dtype=float)}


def wants_csv(accept: str | None) -> bool:
    """Whether an ``Accept`` header prefers ``text/csv`` to JSON: by q, a named type before a
    wildcard at the same q, JSON on a tie or when neither is named."""
    csv_q = json_q = -1.0
    for part in (accept or "").split(","):
        media, *params = (p.strip() for p in part.split(";"))
        weight = 1.0
        for p in params:
            key, _, value = p.partition("=")
            if key.strip().lower() == "q":
                try:
                    weight = float(value)
                except ValueError:
                    weight = 0.0
        media = media.lower()
        if media == CSV:
            csv_q = max(csv_q, weight)
        elif media == JSON:
            json_q = max(json_q, weight)
        elif media in ("*/*", "application/*"):
            json_q = max(json_q, 0.999 * weight)
    return csv_q > 0 and csv_q > json_q


@router.post("/generate", response_model=MotionAnswer,
             summary="generate a motion from a mixture of proto-symbols (Eqs. 5.5–5.12)",
             description="The primitives' HMMs are interpolated with the mixing coefficients "
                         "(durations Eqs. 5.6–5.8, means Eq. 5.10 in the palms' positions, "
                         "covariances 5.11), 100 state "
                         "paths are sampled and averaged after time normalisation (Eq. "
                         "5.12). The motion is the 8 arm angles, rad, one row per frame at "
                         "the model's rate (30 Hz). With `Accept: text/csv` the answer is the "
                         "CSV `pbdlab boxes generate --out` writes: `t_s` then the 8 angles. "
                         "The same model, mixture and seed give the same motion.",
             responses={200: {"content": {CSV: {"schema": {"type": "string"},
                                                "example": _CSV_EXAMPLE}},
                              "description": "the motion as JSON, or CSV with Accept: "
                                             "text/csv"},
                        422: {"description": _UNPROCESSABLE}})
async def generate(request: Request, body: GenerateRequest, name: str = ModelName) -> Response:
    from services.app.boxes import generate_mixture, motion_csv

    entry = _boxes(request, name)
    res = await run_in_threadpool(generate_mixture, entry.model, body.mix, seed=body.seed,
                                  allow_extrapolation=body.extrapolate)
    if wants_csv(request.headers.get("accept")):
        return Response(motion_csv(res.motion), media_type=CSV)
    return answer(_motion(entry, res))


async def _read_body(request: Request, limit: int) -> bytes:
    """The body, or 413 once it passes ``limit`` bytes (the service's own limit may be lower
    than this route's)."""
    length = request.headers.get("content-length", "")
    if length.isdigit() and int(length) > limit:
        raise HTTPException(413, f"the body has {int(length)} bytes; this route takes at most "
                                 f"{limit}")
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HTTPException(413, f"the body is over {limit} bytes; this route takes at "
                                     f"most {limit}")
        chunks.append(chunk)
    return b"".join(chunks)


def _validated(data: bytes) -> RecognizeRequest:
    """The JSON body checked as FastAPI checks a declared one: 422 with each field's path."""
    try:
        return RecognizeRequest.model_validate_json(data)
    except ValidationError as exc:
        errors = exc.errors(include_url=False, include_input=False, include_context=False)
        raise RequestValidationError([{**e, "loc": ("body", *e["loc"])} for e in errors]
                                     ) from None


@router.post("/recognize", response_model=RecognizeAnswer, max_body_size=RECORDING_MAX_BYTES,
             summary="name an unseen motion by its nearest proto-symbol (§5.2.2)",
             description="The motion comes as JSON (`Content-Type: application/json`): rows "
                         f"of the 8 arm angles, rad, at `rate_hz` (at most {MAX_MOTION_ROWS} "
                         "rows and 120 s), resampled to the model's rate; or as a raw MCAP "
                         "recording with a Kinect stream (`Content-Type: "
                         "application/octet-stream`, at most 32 MiB), as `pbdlab collect "
                         "boxes` writes it. Either is filtered at 1, 5 and 10 Hz and trimmed "
                         "to its movement (§5.3); an HMM with the model's number of states is "
                         "fitted to it and placed in the proto-symbol space by its "
                         "Bhattacharyya distances to the known HMMs.",
             openapi_extra={"requestBody": {"required": True, "content": {
                 JSON: {"schema": RecognizeRequest.model_json_schema()},
                 BINARY: {"schema": {"type": "string", "format": "binary"}}}}},
             responses={415: {"model": Problem, "description": "a Content-Type other than "
                                                               "application/json or "
                                                               "application/octet-stream"},
                        422: {"description": "rows that are not 8 finite angles in bounds, "
                                             "a motion too short or too long, bytes that are "
                                             "not a recording with a Kinect stream"}})
async def recognize(request: Request, name: str = ModelName) -> Response:
    from services.app.boxes import recognize_angles, recognize_recording

    svc = service(request)
    entry = _boxes(request, name)
    media = (request.headers.get("content-type") or "").split(";")[0].strip().lower()
    if media not in (JSON, BINARY):
        raise HTTPException(415, f"Content-Type {media or '(none)'!r}: expected {JSON} (rows "
                                 f"of arm angles) or {BINARY} (a raw MCAP recording)")
    data = await _read_body(request, min(RECORDING_MAX_BYTES, svc.config.max_body_bytes))
    if media == JSON:
        body = _validated(data)
        angles = np.asarray(body.angles, dtype=float)
        res = await run_in_threadpool(recognize_angles, entry.model, angles, body.rate_hz)
        source = "angles"
    else:
        res = await run_in_threadpool(recognize_recording, entry.model, data,
                                      name="recording")
        source = "recording"
    return answer({"model": entry.name, "version": entry.version or "", **res,
                   "source": source})


@router.post("/command", response_model=CommandAnswer,
             summary="correct a mixture in words and generate the corrected motion (§5.2.4)",
             description="The sentence moves the mixture towards the proto-symbol it names, "
                         "c' = (1 − step)·c + step·e_target, and the new mixture's motion is "
                         "generated as /generate does (no extrapolation). The grammar:\n\n"
                         + GRAMMAR.replace("\n", "\n\n"),
             responses={422: {"description": _UNPROCESSABLE}})
async def command(request: Request, body: CommandRequest, name: str = ModelName) -> Response:
    from services.app.boxes import correct_mixture

    entry = _boxes(request, name)
    res = await run_in_threadpool(correct_mixture, entry.model, body.mix, body.sentence,
                                  seed=body.seed)
    return answer({**_motion(entry, res.motion), "from": res.start, "command": res.sentence,
                   "target": res.target, "step": res.step, "to": res.to})


@router.post("/coefficient", response_model=CoefficientAnswer,
             summary="infer the mixture for a wanted effect from an effects table (§5.2.5, "
                     "Tables 5.2, 5.4)",
             description="Fits effect = intercept + slope · c_a (first order, least squares) "
                         "to the table's measured mixtures and solves it for `target`, cm. "
                         "The table comes inline (`effects_csv`) or is the one kept in the "
                         "model folder by `pbdlab boxes effects` (`kind`: size or height). A "
                         "target outside the measured range needs `extrapolate`.",
             responses={404: {"model": Problem, "description": "no such model, or the model "
                                                               "keeps no effects table of "
                                                               "that kind"},
                        422: {"description": "a table that does not parse or names another "
                                             "model's primitives, fewer than 2 measured "
                                             "mixtures, a target outside the measured range "
                                             "without extrapolate"}})
async def coefficient(request: Request, body: CoefficientRequest,
                      name: str = ModelName) -> Response:
    entry = _boxes(request, name)
    res, table = await run_in_threadpool(_coefficient, entry, body)
    coeffs = res.coefficients
    reg = res.regression
    return answer({"model": entry.name, "version": entry.version or "", "target": body.target,
                   "table": table, "coefficients": coeffs,
                   "regression": {"intercept": reg.intercept, "slope": reg.slope, "r2": reg.r2,
                                  "n": reg.n},
                   "extrapolated": any(not 0.0 <= c <= 1.0 for c in coeffs.values()),
                   "warnings": res.warnings})


def _coefficient(entry: Entry, body: CoefficientRequest) -> tuple[Any, str]:
    """The use case on the inline table, or on the kept one (a file: off the event loop)."""
    from services.app.boxes import NoEffectsTable, coefficient_for, effects_table, kept_effects

    if body.effects_csv is not None:
        table, where = effects_table(body.effects_csv, "effects_csv"), "inline"
    else:
        assert body.kind is not None  # the body's validator: one of the two
        try:
            table, path = kept_effects(entry.model, body.kind)
        except NoEffectsTable as exc:
            raise NotFound(f"model {entry.name!r}: {exc}") from None
        where = f"effects/{path.name}"
    return coefficient_for(table, body.target, allow_extrapolation=body.extrapolate,
                           primitives=entry.model.primitives), where
