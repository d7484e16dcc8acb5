"""The service's part of ``pbdlab demo``: ``pbdlab serve`` in the background over the models
the demo trained, one call of each route family through the client, then the service
stopped.

The service is a real ``pbdlab serve`` process on a free loopback port (its own process
group, ended with SIGTERM and waited for), so what the demo shows is what a lab's client
gets.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from learning.errors import PbdlabError
from services.api.client import Client, Pose
from services.api.server import serve_command, wait_until_up
from services.app.progress import Progress, silent
from services.transport import free_port

__all__ = ["RETRAINED", "service_step", "started"]

RETRAINED = "cylinder-retrained"  # the model the demo's training job writes


@contextmanager
def started(models: Path, data: Path | None = None, wait_s: float = 120.0) -> Iterator[str]:
    """``pbdlab serve`` on a free loopback port; its URL while the block runs."""
    port = free_port()
    args = ["--data", str(data)] if data is not None else []
    proc = subprocess.Popen(serve_command(models, port, *args), stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        wait_until_up(proc, f"http://127.0.0.1:{port}", wait_s)
        yield f"http://127.0.0.1:{port}"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
        if proc.stderr is not None:
            proc.stderr.close()


def service_step(models: Path, data: Path, progress: Progress = silent) -> list[str]:
    """One call per route family against the demo's models: the registry, a grasp plan, a
    bottle control session's first tick, a generated box motion, a training job (a grasp
    model retrained on the cylinder's dataset, then planned with)."""
    import shutil

    lines: list[str] = []
    shutil.rmtree(models / RETRAINED, ignore_errors=True)  # a model of an earlier demo run
    with started(models, data) as url, Client(url) as api:
        lines.append(f"  pbdlab serve --models {models} --data {data}: listening on {url} "
                     f"(OpenAPI at {url}/openapi.json, docs at {url}/docs)")
        listed = api.models()
        lines.append("  GET /v1/models: " + ", ".join(
            f"{m['name']} ({m['kind']}, version {str(m['version'])[:12]})" for m in listed))
        names = {m["kind"]: m["name"] for m in listed if m["ready"]}
        if "grasp" in names:
            t0 = time.perf_counter()
            plan = api.plan(names["grasp"], [Pose(0.0, -0.12, 0.05, 1.0, 0.0, 0.0, 0.0)])[0]
            ms = (time.perf_counter() - t0) * 1e3
            p = plan["pose"]
            lines.append(f"  POST /v1/models/{names['grasp']}/plan: hand at ({p['x']:.3f}, "
                         f"{p['y']:.3f}, {p['z']:.3f}) m, component {plan['component']}, "
                         f"{'projected' if plan['projected'] else 'kept'}, in {ms:.1f} ms")
        if "bottle" in names:
            session = api.open_session(names["bottle"])
            tick = api.step(names["bottle"], session["id"], 0.0, 0.0, 2.0, reset=True)
            api.close_session(names["bottle"], session["id"])
            lam = ", ".join(f"{k} {v:.2f}" for k, v in tick["responsibilities"].items())
            lines.append(f"  POST /v1/models/{names['bottle']}/sessions/…/step: command "
                         f"{tick['command']['torque']:.3f} N·m, {tick['command']['grip']:.2f} "
                         f"N; responsibilities {lam}")
        if "boxes" in names:
            info = api.model(names["boxes"])
            prims = info.get("primitives", [])
            mix = {p: 1.0 / len(prims) for p in prims} if prims else {}
            motion = api.generate(names["boxes"], mix)
            lines.append(f"  POST /v1/models/{names['boxes']}/generate "
                         f"{', '.join(f'{k}={v:.2f}' for k, v in mix.items())}: "
                         f"{motion['frames']} frames, {motion['duration_s']:.1f} s of 8 arm "
                         f"angles")
        grasp_sets = sorted(p.name for p in data.glob("*.grasps"))
        if grasp_sets:
            progress("training job: a grasp model on the cylinder's dataset, in its own "
                     "process")
            job = api.submit_job("grasp", grasp_sets[0], n_components=4, name=RETRAINED)
            done = api.wait_job(job["id"], timeout_s=600)
            if done["state"] != "done":
                raise PbdlabError(f"training job {job['id']}: {done['state']}: "
                                  f"{done.get('error')}")
            plan = api.plan(done["model"], [Pose(0.0, -0.12, 0.05, 1.0, 0.0, 0.0, 0.0)])[0]
            lines.append(f"  POST /v1/jobs (grasp on {grasp_sets[0]}): {done['state']}, model "
                         f"{done['model']!r} registered and planned with (component "
                         f"{plan['component']})")
    lines.append("  service stopped")
    return lines
