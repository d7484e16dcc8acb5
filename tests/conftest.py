"""Shared fixtures: real zenoh sessions on loopback, free ports, subprocess hygiene, the CLI
in this process, and the trained models that several test files share (once per session).

The session fixtures record their demonstrations through the real rig and recorder, in this
process, over a zenoh session on loopback (a trial takes under a second; ``pbdlab collect``
spends most of its time starting two processes per trial), and train through ``pbdlab train``
as a user runs it. End-to-end runs of ``pbdlab collect`` live in one test per workflow."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import subprocess
import sys
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from services.transport import TransportConfig, free_loopback_endpoint, free_port, open_session

REPO = Path(__file__).resolve().parents[1]


# Session fixtures that train a model, and the groups of tests that share them: with
# pytest-xdist's --dist loadgroup every group runs on one worker, so each model is trained
# once; every other test file is a group of its own (its module fixtures are built once).
SHARED_MODELS = {"trained_mosaic": "bottle-model", "trained_mimesis": "boxes-model",
                 "sphere_grasps": "grasp-model"}


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        groups = [g for f, g in SHARED_MODELS.items() if f in getattr(item, "fixturenames", ())]
        item.add_marker(pytest.mark.xdist_group(groups[0] if groups else item.path.name))


@pytest.fixture
def endpoint() -> str:
    return free_loopback_endpoint()


@pytest.fixture
def hub(endpoint: str) -> Iterator[object]:
    """A zenoh peer listening on a free loopback port."""
    with open_session(TransportConfig(listen=(endpoint,))) as s:
        yield s


@pytest.fixture
def peer(hub: object, endpoint: str) -> Iterator[object]:
    """A second zenoh peer connected to ``hub``."""
    with open_session(TransportConfig(connect=(endpoint,))) as s:
        yield s


def pbdlab_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


class Procs:
    """Processes a test starts; every one is ended, with its group, at teardown."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, cmd: list[str], **kw: object) -> subprocess.Popen[bytes]:
        p = subprocess.Popen(cmd, start_new_session=True, cwd=REPO, **kw)  # type: ignore[call-overload]
        self.procs.append(p)
        return p

    def end_all(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


@pytest.fixture
def procs() -> Iterator[Procs]:
    ps = Procs()
    yield ps
    ps.end_all()


def run_cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """``pbdlab ARGS`` as a user runs it; its own process group."""
    return subprocess.run(pbdlab_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, start_new_session=True)


@dataclass(frozen=True)
class CliResult:
    """What ``pbdlab ARGS`` gave in this process: exit code and what it printed."""

    returncode: int
    stdout: str
    stderr: str


def call_cli(*args: str) -> CliResult:
    """``pbdlab ARGS`` in this process: the real parser and handlers, without the ~4 s a new
    interpreter spends importing them. For commands that start no processes of their own
    (``--jobs 1`` where a command has it): forking this process, which holds zenoh's threads,
    is not safe."""
    from services.cli import main

    out, err = io.StringIO(), io.StringIO()
    sigterm = signal.getsignal(signal.SIGTERM)  # main() installs its own
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main(list(args))
            except SystemExit as exc:  # argparse's errors and --help
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 2)
    finally:
        signal.signal(signal.SIGTERM, sigterm)
    return CliResult(code, out.getvalue(), err.getvalue())


def start_service(procs: Procs, models: Path, *args: str, host: str = "127.0.0.1",
                  wait_s: float = 120.0) -> str:
    """``pbdlab serve --models MODELS ARGS`` on a free port at ``host``, as a user starts it;
    its URL once ``/healthz`` answers. ``procs`` ends it."""
    from services.api.server import serve_command, wait_until_up

    port = free_port(host)
    url = f"http://{host}:{port}"
    wait_until_up(procs.start(serve_command(models, port, *args, host=host),
                              stderr=subprocess.PIPE), url, wait_s)
    return url


def fuzz(app: object, *, max_examples: int, select: object = None,
         path_parameters: dict[str, str] | None = None,
         headers: dict[str, str] | None = None) -> int:
    """schemathesis over the routes of ``app`` that ``select(operation)`` keeps (all by
    default), each with ``max_examples`` deterministic examples (derandomize): no 5xx, every
    answer as the OpenAPI document says. "positive_data_acceptance" is left out: what JSON
    Schema cannot say (a quaternion's norm, a sum of 1, a word of the grammar) is a 422 by
    design. Returns how many routes were fuzzed."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings
    from schemathesis.checks import positive_data_acceptance

    schema = schemathesis.openapi.from_asgi("/openapi.json", app)
    operations = [r.ok() for r in schema.get_all_operations()]
    operations = [op for op in operations if select is None or select(op)]  # type: ignore[operator]
    examples = settings(max_examples=max_examples, deadline=None, derandomize=True,
                        database=None, suppress_health_check=list(HealthCheck))
    for operation in operations:
        @given(case=operation.as_strategy())
        @examples
        def answers_as_documented(case: schemathesis.Case) -> None:
            if path_parameters:
                case.path_parameters = dict(path_parameters)
            case.call_and_validate(headers=headers, excluded_checks=[positive_data_acceptance])

        answers_as_documented()
    return len(operations)


def last_line(text: str) -> str:
    lines = text.strip().splitlines()
    return lines[-1] if lines else ""


def record_trials(out: Path, setups: Sequence[str], trials: Sequence[int], seed: int = 0, *,
                  devices: tuple[str, ...] | None = None) -> list[Path]:
    """Record ``setup_tN.raw.mcap`` files as ``pbdlab collect`` names them: the rig's devices
    publish over a zenoh peer on loopback at full speed, the recorder captures from another,
    every sample must arrive."""
    from recorder.capture import Capture, CaptureConfig
    from services.sensors.rig import ALL_DEVICES, RigConfig, run_rig

    out.mkdir(parents=True, exist_ok=True)
    endpoint = free_loopback_endpoint()
    paths = []
    with open_session(TransportConfig(listen=(endpoint,))) as hub, \
            open_session(TransportConfig(connect=(endpoint,))) as peer:
        for setup in setups:
            for trial in trials:
                path = out / f"{setup}_t{trial}.raw.mcap"
                cap = Capture(hub, CaptureConfig(out=path, until_stop=True))
                cap.start()
                run_rig(peer, RigConfig(setup=setup, trial=trial, seed=seed, speed=0,
                                        devices=devices or ALL_DEVICES,
                                        wait_subscribers_s=30))
                cap.wait()
                status = cap.close()
                assert status.missing() == {}, f"{path.name} lost samples: {status.missing()}"
                paths.append(path)
    return paths


@dataclass(frozen=True)
class TrainedMosaic:
    """The thesis' demonstrations recorded through the rig and recorder, aligned, trained on
    by ``pbdlab train bottle`` with the product's settings."""

    raw: Path
    aligned: Path
    model: Path
    train_stdout: str


@pytest.fixture(scope="session")
def trained_mosaic(tmp_path_factory: pytest.TempPathFactory) -> TrainedMosaic:
    """The thesis' 21 demonstrations (7 setups × 3 trials, seed 0), aligned and trained on by
    ``pbdlab train bottle``; once per test session. The aligned files come from the
    simulator's sampled arrays through the same aligner and writer as ``pbdlab align``
    (:func:`simulate_aligned_dataset`: 2 s, against 30–60 s through the rig, Zenoh and the
    recorder, which ``test_rig_recording``, ``test_replay`` and the golden run test;
    alignment reads device stamps only, so the files are the same, and
    ``test_a_short_dropout_at_a_cycle_edge…`` compares one with its recorded twin). ``raw``
    holds that trial (b2c3_t1) recorded through the rig. The training (BIC over every
    candidate size, as the product does) is most of it: Table 4.2 and the b1/b4/b6 runs pin
    its result. ``--no-cv`` leaves out the cross-validation beside each scan, which is only
    reported: the models are the same (``test_gmm``: the choice does not depend on it), in a
    third of the time."""
    from services.app.align import simulate_aligned_dataset
    from services.sim.bottle.demonstration import TRAINING_SETUPS

    root = tmp_path_factory.mktemp("mosaic")
    raw, aligned, model = root / "raw", root / "aligned", root / "model"
    record_trials(raw, ("b2c3",), (1,))
    simulate_aligned_dataset(aligned, TRAINING_SETUPS, 3, 0)
    res = run_cli("train", "bottle", str(aligned), "--out", str(model), "--no-cv")
    assert res.returncode == 0, f"pbdlab train bottle: {res.stderr[-2000:]}"
    return TrainedMosaic(raw, aligned, model, res.stdout)


@pytest.fixture(scope="session")
def b1_run(trained_mosaic: TrainedMosaic) -> object:
    """The session model opening b1 in process (seed 0, a private zenoh port): the run
    ``test_run_bottle`` checks and the run over HTTP is compared with."""
    from services.controller.bottle_run import RunRequest, run_request

    transport = TransportConfig(listen=(free_loopback_endpoint(),))
    return run_request(RunRequest(model=trained_mosaic.model, bottle="b1", transport=transport))


@dataclass(frozen=True)
class SphereGrasps:
    data: Path  # grasp dataset of the 5 cm ball: 200 lattice poses, seed 3 (~50 grasps)
    model: Path  # its grasp model, 4 Gaussians


@pytest.fixture(scope="session")
def sphere_grasps(tmp_path_factory: pytest.TempPathFactory) -> SphereGrasps:
    """``pbdlab sim grasps --object sphere`` and ``pbdlab train grasp`` in this process: a
    small grasp model for tests of structure (plans, the service, jobs), not of Table 3.1."""
    root = tmp_path_factory.mktemp("sphere")
    data, model = root / "sphere.data", root / "sphere"
    res = call_cli("sim", "grasps", "--object", "sphere", "--out", str(data), "--n", "200",
                   "--seed", "3", "--jobs", "1")
    assert res.returncode == 0, res.stderr
    assert "feasible grasps/s" in res.stdout
    # K and σ given: tests of the planning scan run it themselves, smaller
    # (tests/test_grasp_exec.py)
    res = call_cli("train", "grasp", "--data", str(data), "--out", str(model),
                   "--components", "4", "--sigma", "1")
    assert res.returncode == 0, res.stderr
    return SphereGrasps(data, model)


@dataclass(frozen=True)
class TrainedMimesis:
    raw: Path
    model: Path
    held_out: Path
    train_stdout: str


BOX_PRIMITIVES = ("small", "big", "low", "high")


@pytest.fixture(scope="session")
def trained_mimesis(tmp_path_factory: pytest.TempPathFactory) -> TrainedMimesis:
    """Box demonstrations through the Kinect device and the recorder (3 trials of each
    primitive, seed 0, and trial 1 of seed 1 held out, as ``pbdlab collect boxes`` records
    them), ``pbdlab train boxes``: once per test session."""
    root = tmp_path_factory.mktemp("mimesis")
    raw, held, model = root / "raw", root / "held", root / "model"
    setups = [f"box_{p}" for p in BOX_PRIMITIVES]
    record_trials(raw, setups, (1, 2, 3), devices=("kinect",))
    record_trials(held, setups, (1,), seed=1, devices=("kinect",))
    res = run_cli("train", "boxes", str(raw), "--out", str(model))
    assert res.returncode == 0, f"pbdlab train boxes: {res.stderr[-2000:]}"
    return TrainedMimesis(raw, model, held, res.stdout)


def rewrite_mcap(src: Path, dst: Path, *, edit: Any = None, **writer_kw: Any) -> Path:
    """``src``'s schemas, channels, messages and metadata written again through mcap's
    reference writer (``writer_kw``: its chunking and compression); ``edit(i, channel,
    data)`` may change the i-th message's bytes."""
    from mcap.reader import make_reader
    from mcap.writer import Writer

    with open(src, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        rows = list(reader.iter_messages(log_time_order=False))
    with open(dst, "wb") as out:
        w = Writer(out, **writer_kw)
        w.start(profile=header.profile, library=header.library)
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for name, meta in metadata:
            w.add_metadata(name, meta)
        for i, (schema, channel, msg) in enumerate(rows):
            if schema is not None and schema.id not in schemas:
                schemas[schema.id] = w.register_schema(schema.name, schema.encoding,
                                                       schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    channel.topic, channel.message_encoding,
                    schemas.get(channel.schema_id, 0), dict(channel.metadata))
            data = msg.data if edit is None else edit(i, channel, msg.data)
            w.add_message(channels[channel.id], msg.log_time, data, msg.publish_time,
                          msg.sequence)
        w.finish()
    return dst

