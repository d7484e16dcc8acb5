"""Answers serialised once, with orjson (numpy arrays and floats as they are)."""

from __future__ import annotations

from typing import Any

import orjson
from fastapi.responses import Response

__all__ = ["answer"]

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def answer(body: Any, status: int = 200) -> Response:
    """A JSON answer; the route's ``response_model`` documents it. FastAPI's own path
    (jsonable_encoder, then validation against the response model) took most of a batch
    plan's time; the bodies here are built from typed values, so it is skipped."""
    return Response(orjson.dumps(body, option=_OPTIONS), status_code=status,
                    media_type="application/json")
