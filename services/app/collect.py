"""Collecting a dataset: per trial a recorder process and a rig process talking over zenoh."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.reader import make_reader

from dashboards.live_viewer import end_group
from learning.errors import PbdlabError
from services.app.progress import Progress, silent
from services.sim.bottle.demonstration import TRAINING_SETUPS
from services.sim.setups import check_setup, make_demonstration
from services.transport import TransportConfig, free_loopback_endpoint, open_session

if TYPE_CHECKING:
    from collections.abc import Callable

    from dashboards.live import LiveView, RerunTarget

RECORDER_READY_TIMEOUT_S = 60.0
RECORDER_EXIT_TIMEOUT_S = 60.0


class CollectError(PbdlabError):
    """A trial could not be collected."""


@dataclass(frozen=True)
class CollectConfig:
    out: Path
    setups: tuple[str, ...] = TRAINING_SETUPS
    trials: int = 3
    speed: float = 0.0
    seed: int = 0
    first_trial: int = 1
    rig: str = "bench1"
    rerun: RerunTarget | None = None  # a live view of every trial


@dataclass
class TrialResult:
    session_id: str
    path: Path
    messages: int
    gaps: int
    missing: dict[str, int]
    wall_s: float
    world_s: float


@dataclass
class CollectResult:
    trials: list[TrialResult] = field(default_factory=list)
    wall_s: float = 0.0

    @property
    def files(self) -> list[Path]:
        return [t.path for t in self.trials]

    @property
    def ok(self) -> bool:
        return all(not t.missing for t in self.trials)

    def lines(self) -> list[str]:
        world = sum(t.world_s for t in self.trials)
        msgs = sum(t.messages for t in self.trials)
        out = [f"{t.session_id}: {t.messages} msgs, gaps {t.gaps} (device drops), "
               f"{'MISSING ' + json.dumps(t.missing) if t.missing else 'nothing lost'}, "
               f"{t.world_s:.1f} s of demonstration in {t.wall_s:.1f} s -> {t.path}"
               for t in self.trials]
        if self.wall_s > 0:
            out.append(f"collected {len(self.trials)} trials, {msgs} messages, {world:.0f} s of "
                       f"demonstration in {self.wall_s:.1f} s wall "
                       f"({world / self.wall_s:.1f}x real time)")
        return out


def _pbdlab(*args: str) -> list[str]:
    return [sys.executable, "-m", "services.cli", *args]


def _end(proc: subprocess.Popen[bytes]) -> None:
    end_group(proc, 5)


def _watch_trial(view: LiveView, endpoint: str) -> tuple[Any, Any]:
    """A zenoh session of this process on the trial's recorder, watched by ``view`` once the
    recorder answers (so the rig, which waits for a subscriber, waits for the recorder)."""
    from recorder.capture import received_counts

    session = open_session(TransportConfig(connect=(endpoint,)))
    deadline = time.monotonic() + RECORDER_READY_TIMEOUT_S
    while not received_counts(session, timeout_s=0.5) and time.monotonic() < deadline:
        time.sleep(0.05)
    return session, view.subscribe(session)


def collect_trial(cfg: CollectConfig, setup: str, trial: int,
                  view: LiveView | None = None) -> TrialResult:
    """Record one trial: start a recorder, run the rig against it, check nothing was lost;
    ``view`` watches it from a session of this process."""
    path = cfg.out / f"{setup}_t{trial}.raw.mcap"
    endpoint = free_loopback_endpoint()
    t0 = time.monotonic()
    rec = subprocess.Popen(_pbdlab("record", "--out", str(path), "--until-stop", "--quiet",
                                   "--listen", endpoint),
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           start_new_session=True)
    watched = _watch_trial(view, endpoint) if view is not None else None
    rig = subprocess.Popen(_pbdlab("sensors", "rig", "--setup", setup, "--trial", str(trial),
                                   "--seed", str(cfg.seed), "--speed", str(cfg.speed),
                                   "--rig", cfg.rig, "--wait-subscribers",
                                   str(RECORDER_READY_TIMEOUT_S), "--connect", endpoint),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                           start_new_session=True)
    try:
        rig_out, rig_err = rig.communicate()
        if rig.returncode != 0:
            raise CollectError(f"rig for {setup}_t{trial} failed: "
                               f"{rig_err.decode().strip().splitlines()[-1:]}")
        try:
            _, rec_err = rec.communicate(timeout=RECORDER_EXIT_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            raise CollectError(f"recorder for {path} did not finish within "
                               f"{RECORDER_EXIT_TIMEOUT_S:.0f} s of the rig's STOP; the file "
                               f"holds what it received (pbdlab recover can close it)") from None
        if rec.returncode != 0:
            raise CollectError(f"recorder for {path} failed: "
                               f"{rec_err.decode().strip().splitlines()[-1:]}")
    finally:
        _end(rig)
        _end(rec)
        if watched is not None and view is not None:
            view.unsubscribe(watched[1])
            watched[0].close()
    stats = read_stats(path)
    demo = make_demonstration(setup, trial, cfg.seed)
    return TrialResult(f"{setup}_t{trial}", path, int(stats["messages"]), int(stats["gaps"]),
                       dict(stats["missing"]), time.monotonic() - t0, demo.duration_s)


def read_stats(path: Path) -> dict[str, Any]:
    """The ``recording_stats`` metadata record of a finished recording, decoded."""
    with open(path, "rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == "recording_stats":
                return {k: json.loads(v) for k, v in m.metadata.items()}
    raise CollectError(f"{path} has no recording_stats record (recorder did not finish)")


def collect_dataset(cfg: CollectConfig, progress: Progress = silent,
                    on_live: Callable[[LiveView], None] | None = None) -> CollectResult:
    """Collect ``cfg.setups`` × trials, bottle setups or box tasks (one raw file per trial);
    ``progress`` hears of each trial as it starts. With ``cfg.rerun`` one live view watches
    every trial (each its own recording), handed to ``on_live`` open at the end."""
    from services.app.live import showing

    for s in cfg.setups:
        try:
            check_setup(s)
        except ValueError as exc:
            raise CollectError(str(exc)) from None
    if cfg.trials < 1:
        raise CollectError(f"trials must be at least 1, got {cfg.trials}")
    try:
        cfg.out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CollectError(f"cannot create {cfg.out}: {exc.strerror}") from exc
    jobs = [(s, t) for s in cfg.setups for t in range(cfg.first_trial,
                                                      cfg.first_trial + cfg.trials)]
    result = CollectResult()
    t0 = time.monotonic()
    with showing(cfg.rerun, on_live) as view:
        for done, (setup, trial) in enumerate(jobs):
            progress(f"{setup}_t{trial}", done, len(jobs))
            result.trials.append(collect_trial(cfg, setup, trial, view))
    progress("collected", len(jobs), len(jobs))
    result.wall_s = time.monotonic() - t0
    return result
