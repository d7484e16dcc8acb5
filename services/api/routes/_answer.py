"""JSON in and out with orjson: request bodies parsed, answers serialised.

FastAPI parses a body with the standard library's ``json`` (which also takes NaN and
Infinity) and serialises through ``jsonable_encoder`` and the response model. For a batch of
10,000 poses the standard parser took ~5× orjson's time (bench/http_service.py), and orjson
refuses NaN and Infinity as JSON does; answers are built from typed values, so they are
serialised once, with orjson, and documented by the route's ``response_model``.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Any

import orjson
from fastapi import Request
from fastapi.responses import Response
from fastapi.routing import APIRoute

__all__ = ["JsonRoute", "answer"]

_OPTIONS = orjson.OPT_SERIALIZE_NUMPY


def answer(body: Any, status: int = 200) -> Response:
    """A JSON answer (the route's ``response_model`` documents it)."""
    return Response(orjson.dumps(body, option=_OPTIONS), status_code=status,
                    media_type="application/json")


class _Request(Request):
    async def json(self) -> Any:
        if not hasattr(self, "_json"):
            # orjson.JSONDecodeError is a json.JSONDecodeError: FastAPI answers it 422
            self._json = orjson.loads(await self.body())
        return self._json


class JsonRoute(APIRoute):
    """A route whose JSON body orjson parses."""

    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        handler = super().get_route_handler()

        async def parse_with_orjson(request: Request) -> Response:
            return await handler(_Request(request.scope, request.receive))

        return parse_with_orjson
