"""Training jobs: ``POST /v1/jobs`` trains a model on a dataset under the data folder in a
worker process; ``GET`` follows it, ``DELETE`` cancels it; a finished model joins the
registry. The routes are plain functions (FastAPI runs them in its thread pool): starting or
ending a process takes a few milliseconds that must not hold the event loop."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Body, Request
from fastapi import Path as PathParam
from fastapi.responses import Response

from services.api.app import service
from services.api.bodies import JobAnswer, JobList, JobRequest, Problem
from services.api.jobs import JobManager
from services.api.registry import NotFound
from services.api.routes._answer import answer

router = APIRouter(prefix="/v1/jobs", tags=["jobs"])

JobId = PathParam(pattern=r"^[0-9a-f]{16}$", description="the id POST /v1/jobs gave",
                  examples=["0123456789abcdef"])

_NO_JOBS = {"model": Problem, "description": "no such job, or the service has no data "
                                             "folder (jobs need pbdlab serve --data DIR)"}


def _jobs(request: Request) -> JobManager:
    """The service's job manager; 404 when it was started without a data folder."""
    jobs: JobManager | None = service(request).jobs
    if jobs is None:
        raise NotFound("training jobs need a data folder: start the service with "
                       "pbdlab serve --data DIR")
    return jobs


@router.post("", status_code=202, response_model=JobAnswer,
             summary="train a model (kind bottle, grasp or boxes) on a dataset folder under "
                     "the data folder, in a worker process; at most max_jobs run at once, "
                     "the rest queue",
             responses={202: {"description": "the job, queued or running"},
                        404: {"model": Problem, "description": "no such dataset folder, or "
                                                               "the service has no data "
                                                               "folder"},
                        409: {"model": Problem, "description": "a model of that name exists, "
                                                               "or another job will write "
                                                               "it"}})
def submit_job(request: Request,
               body: Annotated[JobRequest, Body(discriminator="kind")]) -> Response:
    job = _jobs(request).submit(body.kind, body.dataset, body.params.model_dump())
    return answer(job, 202)


@router.get("", response_model=JobList, summary="every job, oldest first (the last 256 "
                                                 "ended are kept)",
            responses={404: _NO_JOBS})
def list_jobs(request: Request) -> Response:
    jobs = _jobs(request)
    return answer({"jobs": jobs.entries(), "max_jobs": jobs.max_jobs})


@router.get("/{job_id}", response_model=JobAnswer,
            summary="one job: state, progress 0–1, stage, the last lines of its log and, "
                    "when done, the new model's name",
            responses={404: _NO_JOBS})
def get_job(request: Request, job_id: str = JobId) -> Response:
    return answer(_jobs(request).describe(job_id))


@router.delete("/{job_id}", response_model=JobAnswer,
               summary="cancel a job: a queued one is dropped, a running one's process ends; "
                       "nothing it wrote is registered",
               responses={404: _NO_JOBS,
                          409: {"model": Problem, "description": "the job has ended done or "
                                                                 "failed already"}})
def cancel_job(request: Request, job_id: str = JobId) -> Response:
    return answer(_jobs(request).cancel(job_id))
