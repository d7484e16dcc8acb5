"""The bottle skill (thesis ch. 4): train the MOSAIC modules, open a bottle with the robot."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING

from learning.errors import ParameterError
from services.app.progress import Progress, silent
from services.app.store import DEFAULT_STORE, ModelStore
from services.controller.bottle import CycleResult, RunConfig, RunResult, Stepper
from services.controller.bottle_run import RunRequest
from services.sim.bottle.demonstration import BOTTLES as _BOTTLES
from services.trainer.bottle import TrainConfig, TrainResult

if TYPE_CHECKING:
    from dashboards.live import LiveView, RerunTarget

__all__ = ["BOTTLES", "RunRequest", "TrainBottleRequest", "run_bottle", "train_bottle"]

BOTTLES = tuple(sorted(_BOTTLES))  # the bottles the robot world can hold


@dataclass(frozen=True)
class TrainBottleRequest:
    dataset: Path  # folder of *.aligned.mcap
    out: Path  # model folder to write
    config: TrainConfig = TrainConfig()


def train_bottle(req: TrainBottleRequest, progress: Progress = silent) -> TrainResult:
    """DTW over the first cycles, Algorithm 1, a forward and an inverse GMM per cluster."""
    from services.trainer.bottle import train_bottle as read_fit_write

    cfg = req.config
    if not (isinstance(cfg.n_cycles, int) and cfg.n_cycles >= 1):
        raise ParameterError(f"n_cycles must be at least 1, got {cfg.n_cycles!r}")
    if not (math.isfinite(cfg.margin) and 0.0 <= cfg.margin < 10.0):
        raise ParameterError(f"margin must be in [0, 10), got {cfg.margin!r}")
    if not (math.isfinite(cfg.max_gap_s) and 0.0 <= cfg.max_gap_s <= 10.0):
        raise ParameterError(f"max_gap_s must be in [0, 10] s, got {cfg.max_gap_s!r}")
    if cfg.n_components is not None and not (isinstance(cfg.n_components, int)
                                             and cfg.n_components >= 1):
        raise ParameterError(f"n_components must be at least 1, got {cfg.n_components!r}")
    return read_fit_write(req.dataset, req.out, cfg, progress=progress)


def run_bottle(req: RunRequest, on_cycle: Callable[[CycleResult], None] | None = None,
               store: ModelStore = DEFAULT_STORE,
               controller: tuple[Stepper, RunConfig] | None = None,
               rerun: RerunTarget | None = None,
               on_live: Callable[[LiveView], None] | None = None) -> RunResult:
    """Algorithm 2 on the robot in pybullet, published on zenoh (recorded with ``out``).
    With ``controller`` (a remote session and its run configuration) the turning ticks go
    there and ``req.model`` is not read. With ``rerun`` a live view watches the run on the
    bus from a session of its own that the run's session connects to, handed to ``on_live``
    open when the run is done (else closed)."""
    from services.app.live import live_session, with_live_endpoint

    with live_session(rerun, f"pbd/{req.rig}/**", on_live) as (_view, endpoint):
        if endpoint is not None:
            req = replace(req, transport=with_live_endpoint(req.transport, endpoint))
        return _run(req, on_cycle, store, controller)


def _run(req: RunRequest, on_cycle: Callable[[CycleResult], None] | None, store: ModelStore,
         controller: tuple[Stepper, RunConfig] | None) -> RunResult:
    from services.controller.bottle_run import run_request

    if req.bottle not in BOTTLES:
        raise ParameterError(f"bottle {req.bottle!r} is unknown; expected one of "
                             f"{', '.join(BOTTLES)}")
    if not (isinstance(req.max_cycles, int) and req.max_cycles >= 1):
        raise ParameterError(f"max_cycles must be at least 1, got {req.max_cycles!r}")
    if controller is not None:
        return run_request(req, on_cycle=on_cycle, controller=controller)
    return run_request(req, loaded=store.load(req.model, "bottle"), on_cycle=on_cycle)
