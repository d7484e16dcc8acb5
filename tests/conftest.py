"""Shared fixtures: real zenoh sessions on loopback, free ports, subprocess hygiene."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from services.transport import TransportConfig, free_loopback_endpoint, open_session

REPO = Path(__file__).resolve().parents[1]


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


@dataclass(frozen=True)
class TrainedMosaic:
    """A dataset collected through the real rig and recorder, aligned, and trained on."""

    raw: Path
    aligned: Path
    model: Path
    train_stdout: str


def run_cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    """``pbdlab ARGS`` as a user runs it; its own process group."""
    return subprocess.run(pbdlab_cmd(*args), capture_output=True, text=True, timeout=timeout,
                          cwd=REPO, start_new_session=True)


@pytest.fixture(scope="session")
def trained_mosaic(tmp_path_factory: pytest.TempPathFactory) -> TrainedMosaic:
    """The thesis' 21 demonstrations (7 setups × 3 trials): ``pbdlab collect``, ``align``,
    ``train bottle``, once per test session (about a minute)."""
    root = tmp_path_factory.mktemp("mosaic")
    raw, aligned, model = root / "raw", root / "aligned", root / "model"
    for args in (("collect", "bottle", "--out", str(raw), "--speed", "max"),
                 ("align", str(raw), "--out", str(aligned)),
                 ("train", "bottle", str(aligned), "--out", str(model))):
        res = run_cli(*args)
        assert res.returncode == 0, f"pbdlab {' '.join(args)}: {res.stderr[-2000:]}"
    return TrainedMosaic(raw, aligned, model, res.stdout)


@dataclass(frozen=True)
class TrainedMimesis:
    raw: Path
    model: Path
    held_out: Path
    train_stdout: str


@pytest.fixture(scope="session")
def trained_mimesis(tmp_path_factory: pytest.TempPathFactory) -> TrainedMimesis:
    """Box demonstrations through the Kinect process and the recorder (``pbdlab collect
    boxes``, 3 trials of each primitive, and trial 4 held out), ``train boxes``: once per
    test session (about 40 s)."""
    root = tmp_path_factory.mktemp("mimesis")
    raw, held, model = root / "raw", root / "held", root / "model"
    for args in (("collect", "boxes", "--out", str(raw), "--speed", "max", "--trials", "3"),
                 ("collect", "boxes", "--out", str(held), "--speed", "max", "--trials", "1",
                  "--seed", "1"),
                 ("train", "boxes", str(raw), "--out", str(model))):
        res = run_cli(*args)
        assert res.returncode == 0, f"pbdlab {' '.join(args)}: {res.stderr[-2000:]}"
    return TrainedMimesis(raw, model, held, res.stdout)
