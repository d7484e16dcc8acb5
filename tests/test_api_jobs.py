"""Training jobs over HTTP: the real app (lifespan included) with real worker processes
training grasp models on a small simulated dataset."""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from services.api.app import Service, ServiceConfig, create_app
from services.api.bodies import JobAnswer, JobList
from services.api.client import ApiError, Client, Pose
from tests.conftest import SphereGrasps


@pytest.fixture
def data(sphere_grasps: SphereGrasps, tmp_path: Path) -> Path:
    """A data folder: ``sphere`` (~50 force-closure grasps of the 5 cm ball) and ``empty``
    (a folder that is no dataset)."""
    root = tmp_path / "data"
    shutil.copytree(sphere_grasps.data, root / "sphere")
    (root / "empty").mkdir()
    return root


@contextlib.contextmanager
def serving(tmp_path: Path, data: Path | None, max_jobs: int = 1
            ) -> Iterator[tuple[Client, Path, Service]]:
    """The service over an empty models folder; leaving it runs the shutdown (close())."""
    models = tmp_path / "models"
    models.mkdir(parents=True)
    app = create_app(ServiceConfig(models=models, data=data, max_jobs=max_jobs))
    with TestClient(app) as http:
        yield Client(http=http), models, app.state.service


def wait_for(api: Client, job_id: str, until: Callable[[dict[str, Any]], bool],
             timeout_s: float = 60.0) -> dict[str, Any]:
    deadline = time.monotonic() + timeout_s
    while True:
        info = api.job(job_id)
        if until(info):
            return info
        assert info["state"] in ("queued", "running"), f"job {job_id} ended: {info}"
        assert time.monotonic() < deadline, f"job {job_id} never got there: {info}"
        time.sleep(0.02)


def test_grasp_jobs_run_in_turn_and_their_models_plan(data: Path, tmp_path: Path) -> None:
    with serving(tmp_path, data, max_jobs=1) as (api, models, _svc):
        first = api.submit_job("grasp", "sphere", n_components=2, seed=1)
        second = api.submit_job("grasp", "sphere", n_components=3, name="ball-k3")
        assert first["state"] == "running" and first["name"] == f"grasp-{first['id'][:8]}"
        assert second["state"] == "queued" and second["ahead"] == 0
        a = api.wait_job(first["id"], timeout_s=120, poll_s=0.05)
        b = api.wait_job(second["id"], timeout_s=120, poll_s=0.05)
        assert a["state"] == b["state"] == "done", (a["log"], b["log"])
        assert b["started"] >= a["ended"]  # one at a time, first in first out
        assert (a["model"], b["model"]) == (first["name"], "ball-k3")
        assert a["progress"] == 1.0 and any(line.startswith("fitted K=2") for line in a["log"])
        served = {m["name"]: m for m in api.models()}
        assert served[a["model"]]["kind"] == "grasp" and served[a["model"]]["ready"]
        assert served["ball-k3"]["parameters"]["n_components"] == 3
        plans = api.plan(a["model"], [Pose(0.0, -0.12, 0.05, 1.0, 0.0, 0.0, 0.0)])
        assert len(plans) == 1 and set(plans[0]["fingers"]) == {"spread", "flex1", "flex2",
                                                                 "flex3"}
        assert sorted(p.name for p in models.iterdir()) == sorted([a["model"], "ball-k3"])
        assert [j["id"] for j in api.jobs()] == [first["id"], second["id"]]
        for answer in (first, second, a, b):  # the answers are what the OpenAPI says
            JobAnswer.model_validate(answer)
        JobList.model_validate(api.http.get("/v1/jobs").json())


def test_cancelled_jobs_leave_no_model_and_no_folder(data: Path, tmp_path: Path) -> None:
    with serving(tmp_path, data, max_jobs=1) as (api, models, svc):
        # No n_components: a BIC scan over 1..40, ~1.5 s after the dataset is read on a
        # 2-core machine; a cancel takes a few ms (one poll of 20 ms before it).
        running = api.submit_job("grasp", "sphere", name="never")
        queued = api.submit_job("grasp", "sphere", n_components=2)
        dropped = api.cancel_job(queued["id"])
        assert dropped["state"] == "cancelled" and dropped["started"] is None
        wait_for(api, running["id"], lambda j: j["stage"].startswith("read "))
        worker = svc.jobs.job(running["id"]).process
        end = api.cancel_job(running["id"])
        assert end["state"] == "cancelled" and end["model"] is None, end
        assert worker.returncode is not None and worker.returncode < 0  # ended by a signal
        assert api.cancel_job(running["id"])["state"] == "cancelled"  # again: the same
        assert api.models() == [] and list(models.iterdir()) == []
        metrics = api.http.get("/metrics").text
        assert 'pbdlab_jobs{state="cancelled"} 2.0' in metrics


def test_shutdown_ends_running_jobs_and_removes_their_folders(data: Path,
                                                              tmp_path: Path) -> None:
    with serving(tmp_path, data, max_jobs=1) as (api, models, svc):
        running = api.submit_job("grasp", "sphere")
        queued = api.submit_job("grasp", "sphere")
        worker = svc.jobs.job(running["id"]).process
        assert (models / ".jobs" / running["id"]).is_dir()
    assert worker.returncode is not None and worker.returncode < 0
    assert [svc.jobs.job(j["id"]).state for j in (running, queued)] == ["cancelled"] * 2
    assert list(models.iterdir()) == []


def test_a_new_service_removes_job_folders_no_living_worker_holds(data: Path,
                                                                  tmp_path: Path) -> None:
    """What a crashed service left under .jobs goes; a folder whose lock is held stays."""
    work = tmp_path / "models" / ".jobs"
    for job_id in ("dead", "held"):
        (work / job_id / "model").mkdir(parents=True)
        (work / job_id / "worker.lock").touch()
        os.utime(work / job_id / "worker.lock", (time.time() - 3600,) * 2)
    held = os.open(work / "held" / "worker.lock", os.O_RDONLY)
    try:
        fcntl.flock(held, fcntl.LOCK_EX)  # as a living worker holds its lock
        create_app(ServiceConfig(models=tmp_path / "models", data=data))
    finally:
        os.close(held)
    assert [p.name for p in work.iterdir()] == ["held"]


def test_a_job_on_a_folder_that_is_no_dataset_fails_and_registers_nothing(
        data: Path, tmp_path: Path) -> None:
    with serving(tmp_path, data) as (api, models, _svc):
        job = api.submit_job("grasp", "empty", n_components=2)
        end = api.wait_job(job["id"], timeout_s=120, poll_s=0.05)
        assert end["state"] == "failed" and end["model"] is None
        assert "not a grasp dataset" in end["error"]
        assert any("not a grasp dataset" in line for line in end["log"])
        assert api.models() == [] and list(models.iterdir()) == []
        with pytest.raises(ApiError) as exc:
            api.cancel_job(job["id"])
        assert exc.value.status == 409 and "ended failed" in str(exc.value)


def _status(call: Callable[[], object]) -> tuple[int | None, str]:
    with pytest.raises(ApiError) as exc:
        call()
    return exc.value.status, str(exc.value)


def test_bad_jobs_are_refused_before_anything_runs(data: Path, tmp_path: Path) -> None:
    with serving(tmp_path, data) as (api, models, svc):
        (models / "taken").mkdir()
        assert _status(lambda: api.submit_job("grasp", "nowhere"))[0] == 404
        assert _status(lambda: api.submit_job("grasp", "sphere", components=2)) == (
            422, "POST /v1/jobs: 422 body.grasp.params.components: Extra inputs are not "
                 "permitted")
        assert _status(lambda: api.submit_job("juggle", "sphere"))[0] == 422
        assert _status(lambda: api.submit_job("grasp", "sphere", n_components="2"))[0] == 422
        assert _status(lambda: api.submit_job("grasp", "sphere", sigma=0.0))[0] == 422
        assert _status(lambda: api.submit_job("grasp", "../data"))[0] == 422
        status, text = _status(lambda: api.submit_job("grasp", "sphere", name="taken"))
        assert status == 409 and "'taken'" in text
        assert _status(lambda: api.job("not-an-id"))[0] == 422
        assert _status(lambda: api.job("0123456789abcdef"))[0] == 404
        assert api.jobs() == [] and svc.jobs.counts() == {}
        assert api.http.get("/openapi.json").json()["paths"]["/v1/jobs"]["post"][
            "responses"].keys() >= {"202", "404", "409", "422"}
    with serving(tmp_path / "nodata", None) as (api, _models, _svc):
        status, text = _status(lambda: api.submit_job("grasp", "sphere"))
        assert status == 404 and "pbdlab serve --data DIR" in text
        assert _status(api.jobs)[0] == 404
