"""Bottle control sessions over HTTP: the robot's loop here, every turning tick a request.

The model is the session fixture's (the thesis' 21 demonstrations); the app is the real
one, in process (TestClient) or as a ``pbdlab serve`` process.
"""

from __future__ import annotations

import json
import shutil
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from services.api.app import ServiceConfig, create_app
from services.api.client import ApiError, Client
from services.controller.bottle import RunConfig, Stepper, TurnStepper
from services.trainer.artifact import read_artifact, write_artifact
from services.trainer.bottle import BOTTLE_KIND, BOTTLE_VERSION, load_bottle_model
from services.transport import free_loopback_endpoint
from tests.conftest import Procs, TrainedMosaic, call_cli, fuzz, start_service

# (displacement rad, torque N·m, grip N) of a turn's first ticks, as the robot felt them
TICKS = [(0.0, 0.0, 2.0), (0.0, 0.05, 2.7), (0.001, 0.2, 4.0), (0.004, 0.45, 6.0),
         (0.01, 0.6, 8.0), (0.03, 0.55, 8.5), (0.06, 0.4, 8.0), (0.1, 0.3, 7.5)]


@pytest.fixture
def models(trained_mosaic: TrainedMosaic, tmp_path: Path) -> Path:
    root = tmp_path / "models"
    shutil.copytree(trained_mosaic.model, root / "bottle")
    return root


@pytest.fixture
def api(models: Path) -> Iterator[Client]:
    with TestClient(create_app(ServiceConfig(models))) as http:
        yield Client(http=http)


def _local(folder: Path) -> TurnStepper:
    model = load_bottle_model(folder)
    return TurnStepper(model.fresh(), RunConfig.of(model))


def _ticks(stepper: Stepper) -> list[tuple[tuple[float, float], list[float], bool]]:
    stepper.begin()
    out = []
    for s, tau, grip in TICKS:
        t = stepper.step(s, tau, grip)
        out.append((t.command, t.responsibilities.tolist(), t.outside))
    return out


def test_a_session_answers_exactly_what_the_controller_in_process_does(
        api: Client, models: Path) -> None:
    info = api.open_session("bottle")
    assert info["modules"] == ["cluster1", "cluster2", "cluster3"]
    assert info["rate_hz"] == 100.0 and info["max_torque_nm"] == 4.5
    with api.stepper("bottle") as remote:
        assert _ticks(remote) == _ticks(_local(models / "bottle"))
        assert remote.config.turn_rad == pytest.approx(info["turn_rad"])
    step = api.step("bottle", info["id"], 0.0, 0.0, 2.0, reset=True)
    assert set(step) >= {"command", "responsibilities", "outside", "dominant", "tick"}
    assert sum(step["responsibilities"].values()) == pytest.approx(1.0)
    assert api.close_session("bottle", info["id"])["ticks"] == 1
    with pytest.raises(ApiError, match="404"):
        api.step("bottle", info["id"], 0.0, 0.0, 2.0)


def test_what_the_model_never_felt_is_outside_and_commands_nothing(api: Client) -> None:
    sid = api.open_session("bottle")["id"]
    answers = [api.step("bottle", sid, 50.0, -90.0, 900.0, reset=i == 0) for i in range(12)]
    assert answers[-1]["outside"] and answers[-1]["command"] == {"torque": 0.0, "grip": 0.0}
    assert not answers[0]["outside"]  # patience: one bad tick is not yet outside


def test_the_hand_limits_can_be_lowered_per_session(api: Client) -> None:
    sid = api.open_session("bottle", max_torque_nm=0.1, max_grip_n=3.0)["id"]
    for i, (s, tau, grip) in enumerate(TICKS):
        c = api.step("bottle", sid, s, tau, grip, reset=i == 0)["command"]
        assert c["torque"] <= 0.1 and c["grip"] <= 3.0
    res = api.http.post("/v1/models/bottle/sessions", json={"max_torque_nm": 9.0})
    assert res.status_code == 422  # limits can only be lowered


def test_sessions_are_bounded(models: Path) -> None:
    app = create_app(ServiceConfig(models, max_sessions=2))
    with TestClient(app) as http:
        api = Client(http=http)
        a = api.open_session("bottle")["id"]
        api.open_session("bottle")
        with pytest.raises(ApiError, match="409 all 2 control sessions are open"):
            api.open_session("bottle")
        api.close_session("bottle", a)
        assert api.open_session("bottle")["id"]


def test_an_idle_session_expires(models: Path) -> None:
    app = create_app(ServiceConfig(models, idle_timeout_s=0.5))
    with TestClient(app) as http:
        api = Client(http=http)
        sid = api.open_session("bottle")["id"]
        time.sleep(1.5)  # past the idle timeout: a lower bound, so sleeping longer is safe
        with pytest.raises(ApiError, match="404 session .* expired after 0.5 s"):
            api.step("bottle", sid, 0.0, 0.0, 2.0)
        assert api.open_session("bottle")["id"]


def test_an_open_session_keeps_its_version_when_the_model_is_replaced(
        api: Client, models: Path) -> None:
    old = _ticks(_local(models / "bottle"))
    info = api.open_session("bottle")
    # a new version of the model: the same manifest, the desired rate v(s) halved
    art = read_artifact(models / "bottle", kind=BOTTLE_KIND, version=BOTTLE_VERSION)
    arrays = dict(art.arrays)
    arrays["task.rate_by_s_rad_s"] = arrays["task.rate_by_s_rad_s"] * 0.5
    info_fields = {k: v for k, v in art.manifest.items()
                   if k not in ("kind", "version", "created", "arrays", "files")}
    write_artifact(models / "bottle", kind=BOTTLE_KIND, version=BOTTLE_VERSION, arrays=arrays,
                   info=info_fields)
    (entry,) = api.reload()
    assert entry["version"] != info["version"]
    stepper = api.stepper("bottle")
    stepper.id, stepper._reset = info["id"], True  # the session opened before the reload
    assert _ticks(stepper) == old
    new = api.open_session("bottle")
    assert new["version"] == entry["version"]
    assert new["rate_by_s_rad_s"] == pytest.approx(
        (np.asarray(info["rate_by_s_rad_s"]) * 0.5).tolist())


def test_the_step_route_under_schemathesis_on_a_live_session(models: Path) -> None:
    app = create_app(ServiceConfig(models))
    with TestClient(app) as http:
        sid = http.post("/v1/models/bottle/sessions", json={}).json()["id"]
    step = "/v1/models/{name}/sessions/{sid}/step"
    assert fuzz(app, max_examples=25, select=lambda op: op.path == step,
                path_parameters={"name": "bottle", "sid": sid}) == 1


def test_run_bottle_over_http_is_the_run_in_process(procs: Procs, b1_run: Any,
                                                    models: Path) -> None:
    """Same seed, same bottle: the same outcome, cycles and dominant modules, to the bit."""
    url = start_service(procs, models)
    # in this process (the robot's side starts no processes): the CLI's parser and handler
    res = call_cli("run", "bottle", "--api", url, "--model", "bottle", "--bottle", "b1",
                   "--json", "--listen", free_loopback_endpoint())
    assert res.returncode == 0, res.stderr
    remote = json.loads(res.stdout)
    assert remote == json.loads(json.dumps(b1_run.to_json()))
    assert remote["opened"] and remote["dominant_modules"]
    res = call_cli("run", "bottle", "--api", url, "--model", "nope", "--bottle", "b1",
                   "--listen", free_loopback_endpoint())
    assert res.returncode == 2 and "404" in res.stderr and "Traceback" not in res.stderr
