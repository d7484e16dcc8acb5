"""One training job in its own process: ``python -m services.api.job_worker``.

:class:`services.api.jobs.JobManager` starts it in a new process group and writes one JSON
line on its stdin: ``{"kind", "dataset", "out", "params"}`` (paths absolute, params checked
by the service's strict models). It calls the kind's use case in ``services/app/`` and
writes the model folder ``out``.

Its stdout is the protocol, one JSON object a line: ``{"progress": text, "done": n|null,
"total": n|null}`` per progress call, then ``{"ok": true}`` or ``{"error": "one line"}``.
Everything else anything prints (pybullet's C code prints on import) goes to stderr, which
the service keeps as the job's log. Exit status 0 when the model was written, 2 for an
error raised on purpose (a :class:`~learning.errors.PbdlabError`), 1 for any other.

When the service dies its end of stdin closes; the worker then ends its whole process group
(the fits' pool processes too), so no job outlives the service that owns it.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import traceback
from pathlib import Path
from typing import Any

from learning.errors import PbdlabError

__all__ = ["main", "run"]


def run(spec: dict[str, Any], progress: Any) -> None:
    """Train the model ``spec`` asks for; ``progress(text, done=None, total=None)``."""
    kind, params = spec["kind"], dict(spec["params"])
    dataset, out = Path(spec["dataset"]), Path(spec["out"])
    if kind == "bottle":
        from services.app.bottle import TrainBottleRequest, train_bottle
        from services.trainer.bottle import TrainConfig

        train_bottle(TrainBottleRequest(dataset, out, TrainConfig(**params)), progress)
    elif kind == "grasp":
        from services.app.grasp import TrainGraspRequest, train_grasp

        train_grasp(TrainGraspRequest(dataset, out, **params), progress)
    elif kind == "boxes":
        from services.app.boxes import TrainBoxesRequest, train_boxes

        train_boxes(TrainBoxesRequest(dataset, out, **params), progress)
    else:
        raise PbdlabError(f"kind {kind!r}: expected bottle, grasp or boxes")


def _watch_parent(fd: int) -> None:
    """Block until the service closes our stdin (it ended or dropped the job), then end the
    process group. Reads the bare descriptor: a daemon thread inside a buffered reader
    would abort the interpreter's shutdown."""
    while os.read(fd, 4096):
        pass
    os.killpg(os.getpgid(0), signal.SIGKILL)


def main() -> int:
    proto = os.fdopen(os.dup(1), "w", buffering=1, encoding="utf-8")
    os.dup2(2, 1)  # whatever prints, C code included, joins the log on stderr
    sys.stdout = sys.stderr

    def emit(message: dict[str, Any]) -> None:
        proto.write(json.dumps(message) + "\n")

    def progress(text: str, done: int | None = None, total: int | None = None) -> None:
        emit({"progress": str(text), "done": done, "total": total})

    line = b""
    while not line.endswith(b"\n") and (chunk := os.read(0, 1)):
        line += chunk  # byte by byte: nothing after the spec may sit in a buffer
    try:
        spec = json.loads(line)
    except ValueError as exc:
        emit({"error": f"job spec on stdin: not JSON ({exc})"})
        return 2
    threading.Thread(target=_watch_parent, args=(0,), daemon=True).start()
    try:
        run(spec, progress)
    except PbdlabError as exc:
        sys.stderr.write(f"error: {exc}\n")
        emit({"error": str(exc)})
        return 2
    except Exception as exc:  # a bug: its traceback belongs in the job's log
        traceback.print_exc()
        emit({"error": f"{type(exc).__name__}: {exc}"})
        return 1
    emit({"ok": True})
    return 0


if __name__ == "__main__":
    sys.exit(main())
