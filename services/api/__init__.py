"""pbdlab's HTTP service: the learnt models over FastAPI (``pbdlab serve``).

A handler validates its body (strict pydantic models, :mod:`services.api.bodies`), calls the
application layer (:mod:`services.app`) or a loaded model, and shapes the answer; nothing
here parses command lines or prints.

- :mod:`services.api.app` — :func:`create_app`: the routes, errors, auth, body limit, metrics.
- :mod:`services.api.registry` — the model folders under ``--models``, loaded, by name.
- :mod:`services.api.sessions` — bottle control sessions (MOSAIC filter state per session).
- :mod:`services.api.jobs` — training jobs, each in its own process.
- :mod:`services.api.routes` — one module per route family.
- :mod:`services.api.server` — uvicorn around the app; refuses to leave loopback without a
  token.
- :mod:`services.api.client` — a typed client (httpx) used by the CLI and the tests; it
  imports nothing of the server.
"""
