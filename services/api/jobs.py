"""Training jobs: each one a worker process; at most ``max_jobs`` run, the rest queue (FIFO).

A job trains one model (kind ``bottle``, ``grasp`` or ``boxes``) on a dataset folder under
the data folder. It runs in its own process (:mod:`services.api.job_worker`, in a new
process group), so a fit never holds the event loop or the GIL, and a cancel ends it and
its pool processes at once. The worker writes into ``<models>/.jobs/<id>/`` (the registry
skips dotted names); only when it succeeded is the model folder renamed to
``<models>/<name>`` and the registry rescanned (``on_done``), so a failed or cancelled job
registers nothing; its folder is removed either way. The worker holds a lock on
``<id>/worker.lock`` while it lives, so a service starting later removes the folders of
workers that died with a crashed service (and no one else's).

Per running job one supervisor thread waits for the process and two threads read its pipes:
progress as JSON lines on stdout, the log on stderr (the last 20 lines are kept). Every
table access holds one lock; routes may call from any thread.
"""

from __future__ import annotations

import fcntl
import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from services.api.registry import NotFound, WrongKind, check_name, inside

if TYPE_CHECKING:
    from services.api.app import ServiceConfig

__all__ = ["ENDED", "Job", "JobConflict", "JobManager"]

WORK = ".jobs"  # under the models folder; hidden from the registry
LOCK = "worker.lock"  # in a job's folder, locked by its worker while it lives
STALE_S = 10.0  # an unlocked job folder this old belongs to no living worker
LOG_LINES = 20
LINE_CHARS = 1000  # a longer log line is cut
KEEP_ENDED = 256  # ended jobs remembered for GET
GRACE_S = 3.0  # SIGTERM, then SIGKILL after this long
END_WAIT_S = 30.0  # longest wait for a killed job to be settled
ENDED = ("done", "failed", "cancelled")
# Progress lines each trainer gives without counts (read, fit, write; bottle: read, DTW,
# clusters, a fit per module, write): the fraction advances one step per line.
STAGES = {"grasp": 3, "boxes": 3, "bottle": 8}


class JobConflict(WrongKind):
    """409: the model's name is taken, or the job has ended already."""


def _iso(t: float | None) -> str | None:
    return None if t is None else datetime.fromtimestamp(t, UTC).isoformat(
        timespec="milliseconds")


@dataclass(eq=False)
class Job:
    """One training job; its fields change under the manager's lock only."""

    id: str
    kind: str
    dataset: str
    source: Path  # the dataset folder
    params: dict[str, Any]  # for the use case, without ``name``
    name: str  # the model folder it writes under the models folder
    work: Path  # <models>/.jobs/<id>: the worker's folder, removed when it ends
    created: float = field(default_factory=time.time)
    state: str = "queued"
    stage: str | None = None
    progress: float = 0.0
    stages_done: int = 0
    fraction: float = 0.0  # of the stage under way, where the trainer counts
    log: deque[str] = field(default_factory=lambda: deque(maxlen=LOG_LINES))
    model: str | None = None
    error: str | None = None
    ok: bool = False  # the worker said it wrote the model
    started: float | None = None
    ended: float | None = None
    process: subprocess.Popen[bytes] | None = None
    cancelling: bool = False  # a cancel asked the process to end
    settling: bool = False  # the process ended; the outcome is being settled
    over: threading.Event = field(default_factory=threading.Event)

    def describe(self, ahead: int | None = None) -> dict[str, Any]:
        return {"id": self.id, "kind": self.kind, "dataset": self.dataset,
                "params": {**self.params, "name": self.name}, "name": self.name,
                "state": self.state, "progress": self.progress, "stage": self.stage,
                "log": list(self.log), "model": self.model, "error": self.error,
                "ahead": ahead, "created": _iso(self.created), "started": _iso(self.started),
                "ended": _iso(self.ended)}


def _signal_group(pid: int, sig: signal.Signals) -> None:
    """Signal the worker's process group (the worker and its pool processes)."""
    try:
        os.killpg(pid, sig)
    except (ProcessLookupError, PermissionError):
        pass  # ended already


def _exit_text(rc: int) -> str:
    if rc < 0:
        try:
            return f"the worker was ended by {signal.Signals(-rc).name}"
        except ValueError:
            return f"the worker was ended by signal {-rc}"
    return f"the worker exited with status {rc} and no error message"


def _sweep_stale(root: Path) -> None:
    """Remove the job folders no living worker holds: what a service that died left. A
    folder without a lock file, or one locked or made within ``STALE_S``, is left alone (a
    job another service process is starting this moment)."""
    if not root.is_dir():
        return
    for folder in root.iterdir():
        try:
            fd = os.open(folder / LOCK, os.O_RDONLY)
        except OSError:
            continue
        try:
            if time.time() - os.fstat(fd).st_mtime < STALE_S:
                continue
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            shutil.rmtree(folder, ignore_errors=True)
        except OSError:
            continue  # a worker holds it
        finally:
            os.close(fd)


def _worker_env() -> dict[str, str]:
    """The service's environment, with this checkout first on the path (so the worker
    imports the same code even when pbdlab is not installed)."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    env["PYTHONUNBUFFERED"] = "1"
    return env


class JobManager:
    """The jobs of one service: submit, look up, cancel, count; :meth:`close` ends all."""

    def __init__(self, config: ServiceConfig, on_done: Callable[[], object] = lambda: None
                 ) -> None:
        if config.data is None:
            raise NotFound("training jobs need a data folder (pbdlab serve --data DIR)")
        self.data = Path(config.data).resolve()
        self.models = Path(config.models).resolve()
        self.max_jobs = max(1, int(config.max_jobs))
        self.on_done = on_done
        self._jobs: dict[str, Job] = {}
        self._queue: deque[Job] = deque()
        self._lock = threading.Lock()
        self._closed = False
        _sweep_stale(self.models / WORK)
        self._remove_work_root()

    # ------------------------------------------------------------------ the routes' calls

    def submit(self, kind: str, dataset: str, params: dict[str, Any]) -> dict[str, Any]:
        """Queue a job (it starts at once when a slot is free); 404 for a dataset that is not
        a folder under the data folder, 409 for a model name that is taken."""
        source = inside(self.data, dataset, "dataset")
        if not source.is_dir():
            raise NotFound(f"dataset {dataset!r}: no such folder in the data folder "
                           f"{self.data}")
        params = dict(params)
        job_id = secrets.token_hex(8)
        name = check_name(params.pop("name", None) or f"{kind}-{job_id[:8]}", "model")
        target = self.models / name
        with self._lock:
            if self._closed:
                raise JobConflict("the service is shutting down; it takes no new jobs")
            if target.exists() or target.is_symlink():
                raise JobConflict(f"model {name!r}: {target} exists already; give "
                                  f"params.name another name")
            clash = next((j for j in self._jobs.values()
                          if j.name == name and j.state not in ENDED), None)
            if clash is not None:
                raise JobConflict(f"model {name!r}: job {clash.id} ({clash.state}) will "
                                  f"write it; give params.name another name")
            job = Job(job_id, kind, dataset, source, params, name, self.models / WORK / job_id)
            self._jobs[job_id] = job
            self._queue.append(job)
            self._forget_ended()
            self._pump()
            return self._describe(job)

    def job(self, job_id: str) -> Job:
        """The job itself (tests and the service read it; change it only through here)."""
        with self._lock:
            return self._get(job_id)

    def describe(self, job_id: str) -> dict[str, Any]:
        with self._lock:
            return self._describe(self._get(job_id))

    def entries(self) -> list[dict[str, Any]]:
        """Every job remembered, oldest first."""
        with self._lock:
            return [self._describe(j) for j in self._jobs.values()]

    def counts(self) -> dict[str, int]:
        """Jobs by state (``/metrics``)."""
        with self._lock:
            return dict(Counter(j.state for j in self._jobs.values()))

    def cancel(self, job_id: str) -> dict[str, Any]:
        """A queued job is dropped; a running one's process group is ended (SIGTERM, then
        SIGKILL after ``GRACE_S``) and its folder removed. Returns the job once it is
        settled; 409 if it had ended done or failed."""
        with self._lock:
            job = self._get(job_id)
            if job.state == "queued":
                self._queue.remove(job)
                job.state, job.ended = "cancelled", time.time()
                job.over.set()
                return self._describe(job)
            if job.state == "running" and not job.settling:
                job.cancelling = True
                self._signal(job, signal.SIGTERM)
        if not job.over.wait(GRACE_S):
            with self._lock:
                self._signal(job, signal.SIGKILL)
            job.over.wait(END_WAIT_S)
        with self._lock:
            if job.state in ("done", "failed"):
                raise JobConflict(f"job {job_id}: ended {job.state} already; nothing to "
                                  f"cancel")
            return self._describe(job)

    def close(self) -> None:
        """End every job: queued ones are dropped, running ones' processes ended and their
        folders removed. No job is taken afterwards."""
        with self._lock:
            self._closed = True
            for job in self._queue:
                job.state, job.ended = "cancelled", time.time()
                job.over.set()
            self._queue.clear()
            running = [j for j in self._jobs.values() if j.state == "running"]
            for job in running:
                job.cancelling = job.cancelling or not job.settling
                self._signal(job, signal.SIGTERM)
        deadline = time.monotonic() + GRACE_S
        for job in running:
            job.over.wait(max(0.0, deadline - time.monotonic()))
        with self._lock:
            for job in running:
                self._signal(job, signal.SIGKILL)
        deadline = time.monotonic() + END_WAIT_S
        for job in running:
            job.over.wait(max(0.0, deadline - time.monotonic()))
            shutil.rmtree(job.work, ignore_errors=True)  # one that did not settle in time
        with self._lock:
            self._remove_work_root()

    # ------------------------------------------------------------------ under the lock

    def _get(self, job_id: str) -> Job:
        job = self._jobs.get(job_id)
        if job is None:
            raise NotFound(f"job {job_id!r}: no such job (GET /v1/jobs lists them; the last "
                           f"{KEEP_ENDED} ended are kept)")
        return job

    def _describe(self, job: Job) -> dict[str, Any]:
        ahead = self._queue.index(job) if job.state == "queued" else None
        return job.describe(ahead)

    def _signal(self, job: Job, sig: signal.Signals) -> None:
        if job.process is not None and job.process.returncode is None:
            _signal_group(job.process.pid, sig)

    def _forget_ended(self) -> None:
        ended = [j.id for j in self._jobs.values() if j.state in ENDED]
        for job_id in ended[:max(0, len(ended) - KEEP_ENDED)]:
            del self._jobs[job_id]

    def _remove_work_root(self) -> None:
        try:
            (self.models / WORK).rmdir()
        except OSError:
            pass  # another job's folder is in it, or it is gone

    def _pump(self) -> None:
        """Start queued jobs while slots are free."""
        running = sum(j.state == "running" for j in self._jobs.values())
        while self._queue and running < self.max_jobs and not self._closed:
            self._start(self._queue.popleft())
            running += 1

    def _start(self, job: Job) -> None:
        job.state, job.started, job.stage = "running", time.time(), "starting the worker"
        spec = {"kind": job.kind, "dataset": str(job.source), "out": str(job.work / "model"),
                "params": job.params}
        try:
            job.work.mkdir(parents=True)
            lock = os.open(job.work / LOCK, os.O_WRONLY | os.O_CREAT, 0o600)
            try:
                fcntl.flock(lock, fcntl.LOCK_EX)  # the worker holds it until it ends
                proc = subprocess.Popen(
                    [sys.executable, "-m", "services.api.job_worker"], stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=job.work,
                    env=_worker_env(), pass_fds=(lock,),
                    start_new_session=True)  # its own group: killpg ends all
            finally:
                os.close(lock)
        except OSError as exc:
            shutil.rmtree(job.work, ignore_errors=True)
            job.state, job.ended = "failed", time.time()
            job.error = f"cannot start the worker: {exc}"
            job.log.append(f"error: {job.error}")
            job.over.set()
            return
        job.process = proc
        try:
            assert proc.stdin is not None
            proc.stdin.write((json.dumps(spec) + "\n").encode())
            proc.stdin.flush()  # stdin stays open: the worker ends itself when it closes
        except OSError:
            pass  # the worker ended already; the supervisor says how
        threading.Thread(target=self._supervise, args=(job, proc), name=f"job-{job.id}",
                         daemon=True).start()

    def _message(self, job: Job, line: str) -> None:
        """One line of the worker's protocol (see :mod:`services.api.job_worker`)."""
        try:
            msg = json.loads(line)
        except ValueError:
            msg = None
        if not isinstance(msg, dict):
            if line:
                job.log.append(line)
        elif "progress" in msg:
            self._advance(job, str(msg["progress"])[:LINE_CHARS], msg.get("done"),
                          msg.get("total"))
        elif "error" in msg:
            job.error = str(msg["error"])[:LINE_CHARS]
        elif msg.get("ok") is True:
            job.ok = True

    def _advance(self, job: Job, text: str, done: object, total: object) -> None:
        """Progress: ``done/total`` of a stage where the trainer counts, else one stage per
        line out of the kind's expected count (which grows if a trainer gives more)."""
        counted = (isinstance(done, int) and isinstance(total, int) and total > 0
                   and not isinstance(done, bool))
        if counted:
            assert isinstance(done, int) and isinstance(total, int)
            job.fraction = min(1.0, max(0.0, done / total))
            if text != job.stage:
                job.log.append(text)
            if done >= total:
                job.stages_done, job.fraction = job.stages_done + 1, 0.0
        else:
            job.stages_done, job.fraction = job.stages_done + 1, 0.0
            job.log.append(text)
        job.stage = text
        expected = max(STAGES.get(job.kind, 1), job.stages_done + 1)
        job.progress = max(job.progress, min(0.99, (job.stages_done + job.fraction) / expected))

    # ------------------------------------------------------------------ supervisor threads

    def _read(self, job: Job, stream: IO[bytes], protocol: bool) -> None:
        with stream:
            for raw in stream:
                line = raw.decode("utf-8", "replace").rstrip()[:LINE_CHARS]
                with self._lock:
                    if protocol:
                        self._message(job, line)
                    elif line:
                        job.log.append(line)

    def _supervise(self, job: Job, proc: subprocess.Popen[bytes]) -> None:
        assert proc.stdout is not None and proc.stderr is not None
        readers = [threading.Thread(target=self._read, args=(job, proc.stdout, True),
                                    daemon=True),
                   threading.Thread(target=self._read, args=(job, proc.stderr, False),
                                    daemon=True)]
        for reader in readers:
            reader.start()
        rc = proc.wait()
        _signal_group(proc.pid, signal.SIGKILL)  # pool processes a dead worker left behind
        for reader in readers:
            reader.join(END_WAIT_S)
        self._settle(job, rc)

    def _settle(self, job: Job, rc: int) -> None:
        """The worker ended with status ``rc``: move its model into place (only if it
        succeeded and nobody cancelled it), remove its folder, start the next job."""
        with self._lock:
            job.settling = True
            cancelled, last = job.cancelling, (job.log[-1] if job.log else None)
        built, target = job.work / "model", self.models / job.name
        state, error = "done", None
        if cancelled:
            state = "cancelled"
        elif rc != 0 or not job.ok:
            state = "failed"
            error = job.error or _exit_text(rc) + (f"; its log ends: {last}" if last else "")
        elif not (built / "manifest.json").is_file():
            state, error = "failed", "the worker ended without writing the model"
        elif target.exists() or target.is_symlink():
            state, error = "failed", f"model {job.name!r}: {target} appeared while the job " \
                                     f"ran; the new model was dropped"
        else:
            try:
                os.rename(built, target)
            except OSError as exc:
                state, error = "failed", f"model {job.name!r}: cannot move it into place " \
                                         f"({exc})"
        shutil.rmtree(job.work, ignore_errors=True)
        note = None
        if state == "done":
            try:
                self.on_done()  # the registry rescans: the job is done once it is served
            except Exception as exc:  # the model is in place; a reload finds it
                note = f"the registry's rescan failed ({exc}); POST /v1/models/reload"
        with self._lock:
            if proc_stdin := (job.process.stdin if job.process is not None else None):
                try:
                    proc_stdin.close()
                except OSError:
                    pass
            job.state, job.error, job.ended = state, error, time.time()
            if state == "done":
                job.model, job.progress = job.name, 1.0
            if error is not None and not any(error in line for line in job.log):
                job.log.append(f"error: {error}")
            if note is not None:
                job.log.append(note)
            job.over.set()
            self._remove_work_root()
            self._pump()
