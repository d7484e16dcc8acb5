"""pbdlab serve: the real FastAPI app over a folder of real model folders.

In process through FastAPI's TestClient (the ASGI app itself, no socket), schemathesis over
every route, and one real ``pbdlab serve`` (uvicorn) process per address family of the
token rule. The grasp model is the sphere's, small (~50 grasps, 4 Gaussians): these tests
check the service, not Table 3.1.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.api.app import ServiceConfig, create_app
from services.api.client import ApiError, Client, Pose
from tests.conftest import Procs, SphereGrasps, call_cli, fuzz, start_service

POSE = Pose(0.0, -0.12, 0.05, 1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class Served:
    models: Path  # the service's --models folder: sphere (grasp)
    data: Path  # the sphere's grasp dataset


@pytest.fixture
def served(sphere_grasps: SphereGrasps, tmp_path: Path) -> Served:
    models = tmp_path / "served"
    shutil.copytree(sphere_grasps.model, models / "sphere")
    return Served(models, sphere_grasps.data)


@pytest.fixture
def api(served: Served) -> Iterator[Client]:
    with TestClient(create_app(ServiceConfig(served.models))) as http:
        yield Client(http=http)


def _raw(api: Client, method: str, path: str, **kw: object) -> httpx.Response:
    return api.http.request(method, path, **kw)  # type: ignore[arg-type]


def test_health_readiness_and_the_registry(api: Client, served: Served) -> None:
    assert _raw(api, "GET", "/healthz").json() == {"status": "ok"}
    ready = _raw(api, "GET", "/readyz").json()
    assert ready["ready"] and ready["models"] == 1 and ready["broken"] == 0
    (entry,) = api.models()
    manifest = json.loads((served.models / "sphere" / "manifest.json").read_text())
    assert entry["name"] == "sphere" and entry["kind"] == "grasp" and entry["ready"]
    assert entry["version"] == manifest["files"]["arrays.npz"]  # the arrays' sha256
    assert entry["created"] == manifest["created"]
    assert entry["trained_on"] == manifest["trained_on"]
    assert entry["parameters"]["n_components"] == 4
    assert entry["inputs"]["pose"]["x"] == "m" and entry["outputs"]["fingers"] == "rad"
    assert api.model("sphere") == entry


def test_one_plan_is_the_plan_made_in_process(api: Client, served: Served) -> None:
    from services.app.grasp import PlanGraspRequest, plan_grasp

    (plan,) = api.plan("sphere", [POSE])
    local = plan_grasp(PlanGraspRequest(POSE[:3], POSE[3:], model=served.models / "sphere"))
    p = plan["pose"]
    assert [p[k] for k in ("x", "y", "z", "qw", "qx", "qy", "qz")] == pytest.approx(
        local.position_m + local.quaternion_wxyz, abs=1e-12)
    assert list(plan["fingers"]) == local.finger_joint_names
    assert list(plan["fingers"].values()) == pytest.approx(local.finger_joints_rad, abs=1e-12)
    assert (plan["component"], plan["projected"]) == (local.component, local.projected)
    assert plan["membership"] == pytest.approx(local.membership, rel=1e-9)


def test_a_batch_is_planned_in_one_pass_as_plan_batch_does(api: Client, served: Served) -> None:
    from learning.grasp import pose_to_q
    from services.trainer.grasp import load_grasp_model

    rng = np.random.default_rng(0)
    pos = rng.uniform(-0.15, 0.15, (500, 3))
    quat = rng.normal(size=(500, 4)) * 3.0  # not unit: the service normalises
    plans = api.plan("sphere", [Pose(*p, *q) for p, q in zip(pos, quat, strict=True)])
    unit = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    ref = load_grasp_model(served.models / "sphere").model.plan_batch(pose_to_q(pos, unit))
    got = np.array([[pl["pose"][k] for k in ("x", "y", "z")] for pl in plans])
    np.testing.assert_allclose(got, ref.position, atol=1e-12)
    assert [pl["component"] for pl in plans] == ref.component.tolist()
    assert [pl["projected"] for pl in plans] == ref.projected.tolist()


def test_a_compound_object_is_planned_from_its_primitives_models(api: Client) -> None:
    # two balls side by side, both planned with the sphere's model
    obj = {"primitives": [
        {"name": "ball", "a": [0.04, 0.04, 0.04], "eps": [1.0, 1.0], "position": [0, 0, 0]},
        {"name": "ball", "a": [0.04, 0.04, 0.04], "eps": [1.0, 1.0],
         "position": [0.09, 0, 0]}]}
    plans = api.plan_compound(obj, {"ball": "sphere"}, [POSE, Pose(0.2, 0, 0, 1, 0, 0, 0)])
    assert len(plans) == 2 and {p["primitive"] for p in plans} <= {0, 1}
    assert all(isinstance(p["feasible"], bool) for p in plans)
    with pytest.raises(ApiError, match="no grasp model for primitive 'ball'"):
        api.plan_compound(obj, {"other": "sphere"}, [POSE])


POSE_JSON = POSE.to_json()
BAD_BODIES = [
    ({"pose": {**POSE_JSON, "x": "0.1"}}, "pose.x"),  # a string is not a number
    ({"pose": {**POSE_JSON, "qw": True}}, "pose.qw"),  # a boolean is not a number
    ({"pose": {**POSE_JSON, "x": 11.0}}, "pose.x"),  # out of bounds
    ({"pose": {**POSE_JSON, "qw": 0.0}}, "pose.no orientation"),
    ({"pose": {**POSE_JSON, "w": 1.0}}, "pose.w"),  # unknown field
    ({"pose": POSE_JSON, "poses": [POSE_JSON]}, "poses"),  # both
    ({"poses": []}, "poses"),
    ({"poses": [POSE_JSON] * 10_001}, "poses"),  # over the batch limit
    ({}, "pose"),
]


@pytest.mark.parametrize(("body", "where"), BAD_BODIES, ids=range(len(BAD_BODIES)))
def test_a_bad_body_is_422_naming_the_field(api: Client, body: dict, where: str) -> None:
    res = _raw(api, "POST", "/v1/models/sphere/plan", json=body)
    assert res.status_code == 422
    text = json.dumps(res.json()["detail"])
    assert all(part in text for part in where.split(".")), text


@pytest.mark.parametrize("text", ['{"pose": {"x": NaN}}', '{"pose": {"x": Infinity}}',
                                  '{"pose": ', "\xff\xfe"])
def test_nan_infinity_and_broken_json_are_refused(api: Client, text: str) -> None:
    res = _raw(api, "POST", "/v1/models/sphere/plan", content=text.encode("latin-1"),
               headers={"content-type": "application/json"})
    assert res.status_code in (400, 422), res.text


def test_unknown_model_is_404_wrong_kind_409_and_no_name_escapes(api: Client) -> None:
    body = {"pose": POSE_JSON}
    assert _raw(api, "POST", "/v1/models/nothing/plan", json=body).status_code == 404
    res = _raw(api, "POST", "/v1/models/sphere/sessions", json={})
    assert res.status_code == 409 and "grasp model" in res.json()["detail"]
    for name in ("..", ".hidden", "a%2F..%2F..%2Fetc"):
        assert _raw(api, "GET", f"/v1/models/{name}").status_code in (404, 422)
    sid = "0" * 32
    res = _raw(api, "POST", f"/v1/models/sphere/sessions/{sid}/step",
               json={"state": {"displacement": 0.0, "torque": 0.0, "grip": 0.0}})
    assert res.status_code == 404 and "no such session" in res.json()["detail"]


def test_a_body_over_the_limit_is_413(served: Served) -> None:
    app = create_app(ServiceConfig(served.models, max_body_bytes=50_000))
    with TestClient(app) as http:
        res = http.post("/v1/models/sphere/plan", json={"poses": [POSE_JSON] * 1000})
    assert res.status_code == 413


def test_a_replaced_model_is_a_new_version_after_reload(served: Served, tmp_path: Path) -> None:
    models = tmp_path / "models"
    shutil.copytree(served.models / "sphere", models / "sphere")
    with TestClient(create_app(ServiceConfig(models))) as http:
        api = Client(http=http)
        before = api.model("sphere")["version"]
        res = call_cli("train", "grasp", "--data", str(served.data), "--out",
                       str(models / "sphere"), "--components", "3", "--sigma", "1")
        assert res.returncode == 0, res.stderr
        assert api.model("sphere")["version"] == before  # the table is the last scan's
        (entry,) = api.reload()
        assert entry["version"] != before and entry["parameters"]["n_components"] == 3
        (models / "broken").mkdir()
        (models / "broken" / "manifest.json").write_text("{")
        names = {m["name"]: m for m in api.reload()}
        assert not names["broken"]["ready"] and "manifest" in names["broken"]["error"]
        res = http.post("/v1/models/broken/plan", json={"pose": POSE_JSON})
        assert res.status_code == 409 and "does not load" in res.json()["detail"]


def test_metrics_count_requests_by_route(api: Client) -> None:
    api.plan("sphere", [POSE])
    text = _raw(api, "GET", "/metrics").text
    assert 'pbdlab_http_request_duration_seconds_count{method="POST",route="/v1/models/' \
           '{name}/plan",status="200"}' in text
    assert "pbdlab_sessions_open 0.0" in text and 'pbdlab_models{kind="grasp"} 1.0' in text


def test_with_a_token_every_route_but_healthz_needs_it(served: Served) -> None:
    app = create_app(ServiceConfig(served.models, token="s3cret"))
    with TestClient(app) as http:
        assert http.get("/healthz").status_code == 200
        for path in ("/readyz", "/metrics", "/v1/models"):
            assert http.get(path).status_code == 401
            assert http.get(path, headers={"Authorization": "Bearer wrong"}).status_code == 401
        api = Client(http=http, token="s3cret")
        assert api.models()[0]["name"] == "sphere"


# ------------------------------------------------------------------ schemathesis, in process

def test_every_route_answers_as_documented(served: Served) -> None:
    app = create_app(ServiceConfig(served.models, token="fuzz"))
    assert fuzz(app, max_examples=8, headers={"Authorization": "Bearer fuzz"}) >= 10


def test_off_loopback_the_server_needs_a_token(procs: Procs, served: Served,
                                               tmp_path: Path) -> None:
    res = call_cli("serve", "--models", str(served.models), "--host", "0.0.0.0")
    assert res.returncode == 2 and "--token-file" in res.stderr
    assert "Traceback" not in res.stderr
    token = tmp_path / "token"
    token.write_text("t0ken\n")
    # 127.0.0.2 is loopback too; the token file makes the service require the header
    url = start_service(procs, served.models, "--token-file", str(token), host="127.0.0.2")
    assert httpx.get(f"{url}/healthz").status_code == 200
    assert httpx.get(f"{url}/v1/models").status_code == 401
    with Client(url, token="t0ken") as api:  # each route family of a real uvicorn process
        assert api.healthy() and api.models()[0]["name"] == "sphere"
        assert api.plan("sphere", [POSE])[0]["fingers"]
        res = api.http.post("/v1/models/sphere/sessions", json={})
        assert res.status_code == 409  # a grasp model has no control sessions
        assert api.http.get("/v1/jobs").status_code == 404  # no --data: no jobs
        assert "pbdlab_http_request_duration_seconds" in api.http.get("/metrics").text
    res = call_cli("plan", "grasp", "--api", url, "--model", "sphere", "--pose",
                   "0,-0.12,0.05,1,0,0,0")
    assert res.returncode == 2 and "401" in res.stderr
    res = call_cli("plan", "grasp", "--api", url, "--token-file", str(token), "--model",
                   "sphere", "--pose", "0,-0.12,0.05,1,0,0,0")
    assert res.returncode == 0, res.stderr


def test_the_demo_step_calls_each_route_family_and_stops_the_service(
        served: Served, tmp_path: Path) -> None:
    from services.api.demo import RETRAINED, service_step

    models, data = tmp_path / "models", tmp_path / "data"
    shutil.copytree(served.models / "sphere", models / "sphere")
    shutil.copytree(served.data, data / "sphere.grasps")
    lines = service_step(models, data)
    text = "\n".join(lines)
    assert "GET /v1/models: sphere (grasp" in text and "/v1/models/sphere/plan" in text
    assert f"model '{RETRAINED}' registered and planned with" in text
    assert lines[-1] == "  service stopped"
    assert (models / RETRAINED / "manifest.json").is_file()
