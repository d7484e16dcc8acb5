"""The HTTP service under schemathesis' stateful testing (issue 16): call sequences built from
the OpenAPI document's links, over the golden run's three models (bottle, grasp, boxes) in
process. No 5xx, every answer as documented, and the stateful checks (a session closed is
gone, a resource created can be read back).

schemathesis infers links from path parameters and response schemas (GET /v1/models names
the models every ``{name}`` route takes). A session's id is only in the answer to opening
it, so the test adds the links that say so (``$response.body#/id`` into ``{sid}``) to the
document before schemathesis reads it. ``bench/fuzz.py`` runs the machine for longer.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from services.api.app import ServiceConfig, create_app

MODELS = Path(__file__).parent / "data" / "regress" / "models"
SESSIONS = "/v1/models/{name}/sessions"
# Opening a session answers its id: the session routes take it.
SESSION_LINKS = {"Step": (SESSIONS + "/{sid}/step", "post"),
                 "Close": (SESSIONS + "/{sid}", "delete")}


def served_models(root: Path) -> Path:
    """The golden run's bottle, grasp and boxes models as a service's --models folder."""
    for kind in ("bottle", "grasp", "boxes"):
        if not (root / kind).exists():
            shutil.copytree(MODELS / kind, root / kind)
    return root


def with_links(doc: dict[str, Any], n_models: int = 3) -> dict[str, Any]:
    """``doc`` with the OpenAPI links a client follows: from the model list (each of its
    ``n_models`` entries' ``name``) to every route of one model, and from opening a session
    to stepping and closing it (``id``). schemathesis' own inference reads the list's names
    at ``/name``, where there are none."""
    paths = doc["paths"]
    listed = paths["/v1/models"]["get"]["responses"]["200"].setdefault("links", {})
    for path, ops in paths.items():
        if "{name}" not in path or "{sid}" in path:
            continue
        for op in ops.values():
            for i in range(n_models):
                listed[f"{op['operationId']}_{i}"] = {
                    "operationId": op["operationId"],
                    "parameters": {"path.name": f"$response.body#/models/{i}/name"}}
    opened = paths[SESSIONS]["post"]["responses"]["201"].setdefault("links", {})
    for label, (path, method) in SESSION_LINKS.items():
        opened[label] = {"operationId": paths[path][method]["operationId"],
                         "parameters": {"path.name": "$request.path.name",
                                        "path.sid": "$response.body#/id"}}
    return doc


def state_machine(models: Path, *, max_examples: int, steps: int) -> tuple[type, settings]:
    """The stateful test of the service over ``models`` and its settings: deterministic,
    nothing written to disk."""
    import schemathesis
    from schemathesis.checks import positive_data_acceptance

    app = create_app(ServiceConfig(models))
    with_links(app.openapi())  # FastAPI serves the cached document, links and all
    # Without a --data folder every jobs route is a documented 404 (tests/test_api_jobs.py
    # runs real jobs): the sequences spend their steps on the models' routes instead.
    schema = schemathesis.openapi.from_asgi("/openapi.json", app).exclude(
        path_regex="^/v1/jobs")
    base = schema.as_state_machine()

    class Service(base):  # type: ignore[valid-type, misc]
        calls = 0

        def validate_response(self, response: Any, case: Any,
                              additional_checks: Any = None, **kwargs: Any) -> None:
            type(self).calls += 1
            # As tests/conftest.py's fuzz(): what JSON Schema cannot say (a quaternion's
            # norm, a word of the grammar) is a 422 by design.
            case.validate_response(response, additional_checks=additional_checks,
                                   excluded_checks=[positive_data_acceptance],
                                   transport_kwargs=kwargs or None,
                                   recorder=getattr(self, "recorder", None))

    return Service, settings(max_examples=max_examples, stateful_step_count=steps,
                             deadline=None, derandomize=True, database=None,
                             suppress_health_check=list(HealthCheck))


def test_call_sequences_answer_as_documented(tmp_path: Path) -> None:
    machine, config = state_machine(served_models(tmp_path / "models"), max_examples=12,
                                    steps=6)
    machine.run(settings=config)
    assert machine.calls >= 12  # each scenario made calls


def test_the_links_reach_a_session_step() -> None:
    """The added links are in the document schemathesis reads: without them no sequence
    could step a session it opened."""
    import schemathesis

    app = create_app(ServiceConfig(MODELS))
    with_links(app.openapi())
    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    names = [n for n in dir(schema.as_state_machine()) if "sessions" in n and "step" in n]
    assert any(n.startswith("POST_v1_models_name_sessions___201") for n in names), names


def fuzz_targets(folder: Path) -> dict[str, tuple[st.SearchStrategy[Any], Callable[[Any], Any]]]:
    """The stateful run for ``bench/fuzz.py``: each example is one run of ``n`` random
    scenarios (the machine draws its own steps)."""
    models = served_models(folder / "models")

    def run(n: int) -> tuple[str, int]:
        machine, config = state_machine(models, max_examples=n, steps=10)
        machine.run(settings=settings(config, derandomize=False))
        return f"{n} scenarios", machine.calls

    return {"api.stateful": (st.just(20), run)}
