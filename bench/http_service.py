"""pbdlab serve under load: controller steps, single and batched grasp plans, one run.

Starts ``pbdlab serve`` (uvicorn, one worker) on a free loopback port over ``--models`` and
drives it from this process with a small asyncio HTTP/1.1 client on keep-alive connections
(pre-encoded requests, Content-Length answers): httpx spends ~0.3 ms of Python per request,
which would measure the client, not the service. The baselines run in this process on the
same model folders: ``TurnStepper.step`` for the controller, ``GraspModel.plan`` and
``plan_batch`` for the planner.

1. Controller: ``--sessions`` control sessions (default 8), each stepped at 100 Hz on its
   own connection for ``--seconds``, with states replayed from a simulated demonstration
   cycle; p50 / p99 of the step's round trip. Target p99 ≤ 5 ms.
2. Single plans: ``--connections`` connections in a closed loop, one pose per request;
   requests/s. Target ≥ 2,000 req/s.
3. Batched: one request of 10,000 poses, ``--repeats`` times; plans/s from the median.
   Target ≥ 100,000 plans/s. Then the same on a second server started with
   ``PBDLAB_SERVE_GC_FREEZE=0`` (its heap left to the garbage collector).
4. Where the time goes: the route's stages timed in this process (body parse and
   validation, the model, the answer's serialisation) for one pose and for 10,000, and the
   choices made because of them against what they replaced (the standard library's JSON
   parser; a pose model with a validator per pose).

    python -m bench.http_service --models DIR [--grasp NAME] [--bottle NAME] [--seconds 10]
                                 [--sessions 8] [--connections 8] [--repeats 5] [--json]

``DIR`` holds model folders as ``pbdlab train grasp`` and ``pbdlab train bottle`` write them
(the README's "Models over HTTP" section gives the commands).
"""

from __future__ import annotations

import argparse
import asyncio
import gc
import json
import os
import socket
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

TARGET_STEP_P99_MS = 5.0
TARGET_PLAN_REQ_S = 2_000.0
TARGET_BATCH_PLANS_S = 100_000.0
BATCH = 10_000


# ---------------------------------------------------------------------- a small client


class Connection:
    """One keep-alive HTTP/1.1 connection: send a request, read one answer."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader, self.writer = reader, writer

    @classmethod
    async def open(cls, port: int) -> Connection:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        writer.get_extra_info("socket").setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        return cls(reader, writer)

    async def call(self, request: bytes) -> tuple[int, bytes]:
        self.writer.write(request)
        head = await self.reader.readuntil(b"\r\n\r\n")
        status = int(head[9:12])
        length = 0
        for line in head.split(b"\r\n"):
            if line[:15].lower() == b"content-length:":
                length = int(line[15:])
        body = await self.reader.readexactly(length)
        return status, body

    def close(self) -> None:
        self.writer.close()


def post(path: str, body: Any) -> bytes:
    data = json.dumps(body).encode()
    return (f"POST {path} HTTP/1.1\r\nHost: bench\r\nContent-Type: application/json\r\n"
            f"Content-Length: {len(data)}\r\n\r\n").encode() + data


def start_server(models: Path, env: dict[str, str] | None = None
                 ) -> tuple[subprocess.Popen[bytes], int]:
    from services.api.server import serve_command, wait_until_up
    from services.transport import free_port

    port = free_port()
    proc = subprocess.Popen(serve_command(models, port), stderr=subprocess.DEVNULL,
                            start_new_session=True, env={**os.environ, **(env or {})})
    try:
        wait_until_up(proc, f"http://127.0.0.1:{port}")
    except Exception:
        os.killpg(proc.pid, 9)
        raise
    return proc, port


# ---------------------------------------------------------------------- workloads


def demo_states(seed: int = 1) -> np.ndarray:
    """(n, 3) displacement rad, torque N·m, grip N of a held-out simulated cycle."""
    from services.sim.bottle.demonstration import make_bottle_demonstration

    return np.asarray(make_bottle_demonstration("b1c3", 1, seed).cycle_signals(1))


async def controller(port: int, model: str, sessions: int, seconds: float,
                     states: np.ndarray) -> list[float]:
    """Round-trip ms of every step of ``sessions`` sessions at 100 Hz each."""
    latencies: list[float] = []

    async def one(k: int) -> None:
        conn = await Connection.open(port)
        status, body = await conn.call(post(f"/v1/models/{model}/sessions", {}))
        assert status == 201, body
        sid = json.loads(body)["id"]
        path = f"/v1/models/{model}/sessions/{sid}/step"
        loop = asyncio.get_running_loop()
        start = loop.time() + 0.01 * k / sessions  # spread the sessions over the tick
        n = int(seconds * 100)
        for i in range(n):
            await asyncio.sleep(max(0.0, start + i * 0.01 - loop.time()))
            s, tau, grip = states[i % len(states)]
            req = post(path, {"state": {"displacement": float(s), "torque": float(tau),
                                        "grip": float(grip)}, "reset": i % len(states) == 0})
            t0 = time.perf_counter()
            status, body = await conn.call(req)
            latencies.append((time.perf_counter() - t0) * 1e3)
            assert status == 200, body
        conn.close()

    await asyncio.gather(*(one(k) for k in range(sessions)))
    return latencies


async def closed_loop(port: int, reqs: list[bytes], connections: int, seconds: float
                      ) -> tuple[int, float, list[float]]:
    """Requests answered, elapsed s and round-trip ms, closed loop on each connection."""
    latencies: list[float] = []
    done = 0
    t_end = time.perf_counter() + seconds

    async def one(k: int) -> None:
        nonlocal done
        conn = await Connection.open(port)
        i = k
        while time.perf_counter() < t_end:
            t0 = time.perf_counter()
            status, body = await conn.call(reqs[i % len(reqs)])
            latencies.append((time.perf_counter() - t0) * 1e3)
            assert status == 200, body
            done += 1
            i += connections
        conn.close()

    t0 = time.perf_counter()
    await asyncio.gather(*(one(k) for k in range(connections)))
    return done, time.perf_counter() - t0, latencies


HEALTHZ = b"GET /healthz HTTP/1.1\r\nHost: bench\r\n\r\n"


async def batch_plans(port: int, model: str, poses: list[dict[str, float]],
                      repeats: int) -> list[float]:
    conn = await Connection.open(port)
    req = post(f"/v1/models/{model}/plan", {"poses": poses})
    times = []
    for _ in range(repeats + 1):
        t0 = time.perf_counter()
        status, body = await conn.call(req)
        times.append(time.perf_counter() - t0)
        assert status == 200, body[:200]
    conn.close()
    return times[1:]  # the first pays for the connection and the caches


def random_poses(n: int, seed: int = 0) -> list[dict[str, float]]:
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.25, 0.25, (n, 3))
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    keys = ("x", "y", "z", "qw", "qx", "qy", "qz")
    return [dict(zip(keys, map(float, [*p, *q]), strict=True)) for p, q in zip(pos, quat,
                                                                             strict=True)]


# ---------------------------------------------------------------------- in process


def in_process(models: Path, grasp: str, bottle: str, states: np.ndarray,
               poses: list[dict[str, float]]) -> dict[str, Any]:
    """The baselines, and the route's stages timed one by one."""
    import orjson
    from pydantic import TypeAdapter

    from learning.grasp import pose_to_q
    from services.api.bodies import PlanOne, PlanRequest
    from services.api.routes._answer import answer
    from services.api.routes.grasp import _plans, _rows
    from services.controller.bottle import RunConfig, TurnStepper
    from services.trainer.bottle import load_bottle_model
    from services.trainer.grasp import load_grasp_model

    out: dict[str, Any] = {}
    bm = load_bottle_model(models / bottle)
    stepper = TurnStepper(bm.fresh(), RunConfig.of(bm))
    step_us = []
    for i in range(5000):
        s, tau, grip = states[i % len(states)]
        if i % len(states) == 0:
            stepper.begin()
        ns = time.perf_counter_ns()
        stepper.step(float(s), float(tau), float(grip))
        step_us.append((time.perf_counter_ns() - ns) / 1e3)
    out["step_in_process_us"] = {"p50": float(np.percentile(step_us, 50)),
                                 "p99": float(np.percentile(step_us, 99))}

    gm = load_grasp_model(models / grasp).model
    keys = ("x", "y", "z", "qw", "qx", "qy", "qz")
    P = np.array([[p[k] for k in keys] for p in poses])
    Q = pose_to_q(P[:, :3], P[:, 3:])
    for q in Q[:200]:
        gm.plan(q)
    t = []
    for q in Q[:3000]:
        ns = time.perf_counter_ns()
        gm.plan(q)
        t.append((time.perf_counter_ns() - ns) / 1e3)
    out["plan_in_process_us"] = float(np.median(t))
    gm.plan_batch(Q[:BATCH])
    tb = []
    for _ in range(5):
        start = time.perf_counter()
        gm.plan_batch(Q[:BATCH])
        tb.append(time.perf_counter() - start)
    out["batch_in_process_plans_s"] = BATCH / float(np.median(tb))

    out["choices_ms"] = choices(gm, poses[:BATCH])
    # the route's stages: parse + validate, rows, model + answer fields, serialise; the heap
    # frozen out of the collector as pbdlab serve does it (services/api/server.py)
    gc.collect()
    gc.freeze()
    adapter = TypeAdapter(PlanRequest)
    stages: dict[str, dict[str, float]] = {}
    for label, body in (("one pose", {"pose": poses[0]}), ("10,000 poses",
                                                          {"poses": poses[:BATCH]})):
        raw = json.dumps(body).encode()
        reps = 200 if label == "one pose" else 5
        timing: dict[str, list[float]] = {"parse + validate": [], "model + fields": [],
                                          "serialise": []}
        for _ in range(reps):
            t0 = time.perf_counter()
            req = adapter.validate_python(orjson.loads(raw))  # as JsonRoute parses
            t1 = time.perf_counter()
            if isinstance(req, PlanOne):
                rows = _rows([req.pose], "pose")
            else:
                rows = _rows(req.poses, "poses")
            plans = _plans(gm, rows)
            t2 = time.perf_counter()
            answer({"model": grasp, "version": "", "plans": plans})
            t3 = time.perf_counter()
            timing["parse + validate"].append(t1 - t0)
            timing["model + fields"].append(t2 - t1)
            timing["serialise"].append(t3 - t2)
        stages[label] = {k: float(np.median(v)) * 1e3 for k, v in timing.items()}
    out["stages_ms"] = stages
    return out


def _median_ms(f: Any, reps: int = 5) -> float:
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)) * 1e3


def choices(gm: Any, poses: list[dict[str, float]]) -> dict[str, list[float]]:
    """The route's design choices against what they replaced, on one 10,000-pose batch:
    [chosen, replaced] ms."""
    import orjson
    from pydantic import BaseModel, ConfigDict, Field, model_validator

    from services.api.bodies import PlanBatch
    from services.api.routes.grasp import _rows

    raw = json.dumps({"poses": poses}).encode()
    bounded = Field(ge=-1e6, le=1e6, allow_inf_nan=False)

    class PoseModel(BaseModel):  # a pose as a model with its norm checked per pose
        model_config = ConfigDict(extra="forbid", strict=True)
        x: float = bounded
        y: float = bounded
        z: float = bounded
        qw: float = bounded
        qx: float = bounded
        qy: float = bounded
        qz: float = bounded

        @model_validator(mode="after")
        def _norm(self) -> PoseModel:
            if (self.qw ** 2 + self.qx ** 2 + self.qy ** 2 + self.qz ** 2) ** 0.5 < 1e-9:
                raise ValueError("no orientation")
            return self

    class BatchModel(BaseModel):
        model_config = ConfigDict(extra="forbid", strict=True)
        poses: list[PoseModel]

    obj = orjson.loads(raw)
    return {
        "parse: orjson, json": [_median_ms(lambda: orjson.loads(raw)),
                                _median_ms(lambda: json.loads(raw))],
        "validate: TypedDict + one norm check, model with a validator per pose": [
            _median_ms(lambda: _rows(PlanBatch.model_validate(obj).poses, "poses")),
            _median_ms(lambda: BatchModel.model_validate(obj))],
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", type=Path, required=True)
    ap.add_argument("--grasp", default="cylinder1", help="grasp model's name in --models")
    ap.add_argument("--bottle", default="bottle", help="bottle model's name in --models")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--sessions", type=int, default=8)
    ap.add_argument("--connections", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    for name in (args.grasp, args.bottle):
        if not (args.models / name / "manifest.json").is_file():
            ap.error(f"{args.models / name}: not a model folder")

    states = demo_states()
    poses = random_poses(BATCH)
    base = in_process(args.models, args.grasp, args.bottle, states, poses)
    proc, port = start_server(args.models)
    try:
        steps = asyncio.run(controller(port, args.bottle, args.sessions, args.seconds, states))
        hz, hz_s, _ = asyncio.run(closed_loop(port, [HEALTHZ], args.connections,
                                              args.seconds / 2))
        reqs = [post(f"/v1/models/{args.grasp}/plan", {"pose": p}) for p in poses[:2000]]
        n, elapsed, plan_ms = asyncio.run(closed_loop(port, reqs, args.connections,
                                                      args.seconds))
        batch_s = asyncio.run(batch_plans(port, args.grasp, poses, args.repeats))
    finally:
        os.killpg(proc.pid, 15)
        proc.wait()
    # the same batches on a server that leaves its heap to the garbage collector
    proc, port = start_server(args.models, {"PBDLAB_SERVE_GC_FREEZE": "0"})
    try:
        unfrozen_s = asyncio.run(batch_plans(port, args.grasp, poses, args.repeats))
    finally:
        os.killpg(proc.pid, 15)
        proc.wait()
    res = {
        "cpus": os.cpu_count(),
        "step_http_ms": {"p50": float(np.percentile(steps, 50)),
                         "p99": float(np.percentile(steps, 99)), "n": len(steps),
                         "sessions": args.sessions, "rate_hz_each": 100},
        "healthz_http_req_s": hz / hz_s,
        "plan_http_req_s": n / elapsed,
        "plan_http_ms": {"p50": float(np.percentile(plan_ms, 50)),
                         "p99": float(np.percentile(plan_ms, 99))},
        "batch_http_plans_s": BATCH / float(np.median(batch_s)),
        "batch_http_ms": float(np.median(batch_s)) * 1e3,
        "batch_http_ms_heap_not_frozen": float(np.median(unfrozen_s)) * 1e3,
        **base,
    }
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    st, pin = res["step_http_ms"], base["step_in_process_us"]
    print(f"controller step, {args.sessions} sessions × 100 Hz, keep-alive, 1 worker: "
          f"p50 {st['p50']:.2f} ms, p99 {st['p99']:.2f} ms over {st['n']} steps "
          f"(target p99 ≤ {TARGET_STEP_P99_MS:g} ms); in process p50 {pin['p50']:.1f} µs, "
          f"p99 {pin['p99']:.1f} µs: HTTP p99 is {1e3 * st['p99'] / pin['p99']:.0f}× the "
          f"step itself")
    print(f"single plan over HTTP, {args.connections} connections: "
          f"{res['plan_http_req_s']:,.0f} req/s (target ≥ {TARGET_PLAN_REQ_S:,.0f}), p50 "
          f"{res['plan_http_ms']['p50']:.2f} ms; in process {base['plan_in_process_us']:.0f} "
          f"µs a plan ({1e6 / base['plan_in_process_us']:,.0f}/s): "
          f"{res['plan_http_req_s'] * base['plan_in_process_us'] / 1e6:.2f}× of it")
    print(f"  the framework's floor on this machine: GET /healthz (no body, no model) "
          f"{res['healthz_http_req_s']:,.0f} req/s on the same connections; the plan route "
          f"gets {res['plan_http_req_s'] / res['healthz_http_req_s']:.2f}× of it")
    print(f"batched plans over HTTP, {BATCH:,} poses a request: "
          f"{res['batch_http_plans_s']:,.0f} plans/s ({res['batch_http_ms']:.0f} ms a request; "
          f"target ≥ {TARGET_BATCH_PLANS_S:,.0f}); in process plan_batch "
          f"{base['batch_in_process_plans_s']:,.0f} plans/s: "
          f"{res['batch_http_plans_s'] / base['batch_in_process_plans_s']:.2f}× of it")
    print(f"choice, 10,000 poses — the served heap frozen out of the garbage collector, not: "
          f"{res['batch_http_ms']:.0f} ms a request against "
          f"{res['batch_http_ms_heap_not_frozen']:.0f} ms "
          f"({res['batch_http_ms_heap_not_frozen'] / res['batch_http_ms']:.1f}×)")
    for what, (chosen, replaced) in base["choices_ms"].items():
        print(f"choice, 10,000 poses — {what}: {chosen:.1f} ms against {replaced:.1f} ms "
              f"({replaced / chosen:.1f}×)")
    for label, stages in base["stages_ms"].items():
        parts = ", ".join(f"{k} {v:.3f} ms" for k, v in stages.items())
        print(f"where the time goes, {label} (in process): {parts}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
