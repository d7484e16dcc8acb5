"""Faults of the HTTP service: a training job's worker killed mid-way, and a served model's
folder changed on disk. The real app in process (lifespan included) with real worker
processes, as tests/test_api_jobs.py runs it, over a small bottle model of simulated trials.
What is pinned elsewhere is not repeated: a cancelled job (SIGTERM) and a crashed service's
job folders (test_api_jobs), a properly replaced model becoming a new version while an open
session keeps the old one (test_api_bottle)."""

from __future__ import annotations

import logging
import os
import shutil
import signal
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from bench.soak import make_bottle_model
from services.api.app import Service, ServiceConfig, create_app
from services.api.client import Client
from services.trainer.artifact import read_artifact, write_artifact
from services.trainer.bottle import BOTTLE_KIND, BOTTLE_VERSION
from tests.test_api_bottle import TICKS, _local
from tests.test_api_jobs import wait_for


@dataclass(frozen=True)
class Lab:
    bottle: Path  # a bottle model (3 setups × 2 simulated trials, 3 Gaussians a model)
    data: Path  # a data folder holding its dataset, ``aligned``


@pytest.fixture(scope="module")
def lab(tmp_path_factory: pytest.TempPathFactory) -> Lab:
    root = tmp_path_factory.mktemp("lab")
    return Lab(make_bottle_model(root / "models", root / "data"), root / "data")


@contextmanager
def serving(lab: Lab, tmp_path: Path) -> Iterator[tuple[Client, Path, Service]]:
    """The service over a models folder holding the lab's ``bottle``."""
    models = tmp_path / "models"
    shutil.copytree(lab.bottle, models / "bottle")
    app = create_app(ServiceConfig(models=models, data=lab.data, max_jobs=1))
    with TestClient(app) as http:
        yield Client(http=http), models, app.state.service


def _step(api: Client, sid: str, i: int) -> tuple[tuple[float, float], list[float], bool]:
    out = api.step("bottle", sid, *TICKS[i], reset=i == 0)
    return ((out["command"]["torque"], out["command"]["grip"]),
            list(out["responsibilities"].values()), out["outside"])


def _local_ticks(folder: Path) -> list[tuple[tuple[float, float], list[float], bool]]:
    stepper = _local(folder)
    stepper.begin()
    return [(t.command, t.responsibilities.tolist(), t.outside)
            for t in (stepper.step(*tick) for tick in TICKS)]


def test_a_worker_killed_mid_fit_fails_its_job_leaves_no_model_and_the_service_serves_on(
        lab: Lab, tmp_path: Path) -> None:
    with serving(lab, tmp_path) as (api, models, svc):
        # a BIC scan per model: ~10 s of fitting on a 2-core machine, killed in its first
        killed = api.submit_job("bottle", "aligned", name="half", cross_validate=False, jobs=1)
        queued = api.submit_job("bottle", "aligned", name="next", n_components=2, jobs=1)
        wait_for(api, killed["id"], lambda j: j["progress"] > 0)  # read; fitting now
        worker = svc.jobs.job(killed["id"]).process
        os.kill(worker.pid, signal.SIGKILL)  # the worker alone, as the OOM killer ends it
        end = api.wait_job(killed["id"], timeout_s=60, poll_s=0.05)
        assert end["state"] == "failed" and end["model"] is None
        assert end["error"].startswith("the worker was ended by SIGKILL"), end["error"]
        assert end["log"][-1] == f"error: {end['error']}"
        assert not (models / ".jobs" / killed["id"]).exists()  # its hidden folder is gone
        assert sorted(p.name for p in models.iterdir()) in (["bottle"], [".jobs", "bottle"])
        assert [m["name"] for m in api.reload()] == ["bottle"]  # nothing half-written
        # the slot is free again, and every route family answers
        wait_for(api, queued["id"], lambda j: j["state"] == "running")
        assert api.healthy() and api.http.get("/readyz").json()["models"] == 1
        sid = api.open_session("bottle")["id"]
        assert _step(api, sid, 0) == _local_ticks(models / "bottle")[0]
        assert api.cancel_job(queued["id"])["state"] == "cancelled"
        assert sorted(p.name for p in models.iterdir()) == ["bottle"]
        assert 'pbdlab_jobs{state="failed"} 1.0' in api.http.get("/metrics").text


def _tamper(folder: Path) -> None:
    """Change bytes of arrays.npz in place; the manifest's sha256 stays as it was."""
    path = folder / "arrays.npz"
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def test_a_tampered_model_is_refused_at_reload_and_its_last_good_version_serves_on(
        lab: Lab, tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    with serving(lab, tmp_path) as (api, models, _svc):
        good = _local_ticks(models / "bottle")
        version = api.model("bottle")["version"]
        running = api.open_session("bottle")["id"]
        half = len(TICKS) // 2
        assert [_step(api, running, i) for i in range(half)] == good[:half]
        _tamper(models / "bottle")
        with caplog.at_level(logging.WARNING, logger="services.api.registry"):
            (entry,) = api.reload()
        refusal = f"{models / 'bottle' / 'arrays.npz'}: sha256 differs from manifest.json; " \
                  f"the file was changed"
        assert entry["refused"] == refusal and "\n" not in refusal
        assert entry["ready"] and entry["version"] == version
        assert [r.getMessage() for r in caplog.records] == [
            f"model 'bottle': {refusal}; version {version} goes on being served"]
        assert api.http.get("/readyz").json()["refused"] == 1
        # the running session goes on as it began; a new one gets the last good version
        assert [_step(api, running, i) for i in range(half, len(TICKS))] == good[half:]
        fresh = api.open_session("bottle")
        assert fresh["version"] == version
        assert [_step(api, fresh["id"], i) for i in range(len(TICKS))] == good
        # a service started now has no good version to fall back on: it serves nothing
        with TestClient(create_app(ServiceConfig(models))) as http:
            cold = Client(http=http).model("bottle")
        assert not cold["ready"] and cold["error"] == refusal
        # a proper replacement (arrays and manifest written together) is the next version
        shutil.rmtree(models / "bottle")
        shutil.copytree(lab.bottle, models / "bottle")
        art = read_artifact(models / "bottle", kind=BOTTLE_KIND, version=BOTTLE_VERSION)
        arrays = {**art.arrays, "task.rate_by_s_rad_s": art.arrays["task.rate_by_s_rad_s"] / 2}
        write_artifact(models / "bottle", kind=BOTTLE_KIND, version=BOTTLE_VERSION,
                       arrays=arrays, info={k: v for k, v in art.manifest.items() if k not in
                                            ("kind", "version", "created", "arrays", "files")})
        (entry,) = api.reload()
        assert entry["ready"] and entry["version"] != version and "refused" not in entry
        assert api.open_session("bottle")["version"] == entry["version"]
        assert _step(api, running, 0) == good[0]  # still the version it was opened on
