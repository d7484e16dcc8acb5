"""``pbdlab run bottle``: a model folder, a pybullet world, zenoh, and optionally a recording.

The edge around :func:`services.controller.bottle.run_bottle`: it loads and checks the
model, builds the robot world, publishes every turning tick on zenoh (``RobotNode``), records
the run into an MCAP file with the same recorder as ``pbdlab record`` when asked, and writes
the Rerun file.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

import schemas
from learning.mosaic import MosaicController
from services.controller.bottle import CycleResult, RunConfig, RunResult, Stepper, run_bottle
from services.controller.node import RobotNode, RunSession
from services.trainer.bottle import BottleModel
from services.transport import TransportConfig, open_session

__all__ = ["JOINT_NAMES", "RunRequest", "run_request"]

JOINT_NAMES = tuple(f"iiwa_joint_{i}" for i in range(1, 8))
ROBOT_CAP = "c5"  # the thesis' robot tests mount the 110 mm cap on every bottle


@dataclass(frozen=True)
class RunRequest:
    """What the command line asked for."""

    model: Path
    bottle: str
    tight: bool = False
    single: bool = False
    max_cycles: int = 10
    out: Path | None = None
    rrd: Path | None = None
    rig: str = "robot1"
    seed: int = 0
    transport: TransportConfig = TransportConfig()

    @property
    def loose(self) -> bool:
        """b4 starts loosely screwed unless asked otherwise (the thesis tested its phase II)."""
        return self.bottle == "b4" and not self.tight


def _publisher(node: RobotNode) -> Callable[[float, Any, tuple[float, float], np.ndarray, int,
                                             str], None]:
    def on_tick(t_s: float, r: Any, command: tuple[float, float], lam: np.ndarray, dominant: int,
                mode: str) -> None:
        state = schemas.RobotState(position_rad=r.arm_rad, velocity_rad_s=r.arm_vel_rad_s,
                                   effort_nm=r.arm_effort_nm, fingertip_force_n=r.fingertip_n,
                                   wrist_angle_rad=r.wrist_rad, mode=mode)
        cmd = schemas.RobotCommand(wrist_torque_nm=command[0], grip_force_n=command[1], mode=mode)
        node.publish(t_s, state=state, command=cmd, wrench=r.wrench, responsibilities=lam,
                     dominant=dominant)

    return on_tick


def _write_rrd(path: Path, result: RunResult, title: str) -> None:
    from dashboards.bottle import write_run_rrd

    notes = [f"cycle {c.index}: {c.ended}, turned {c.turned_rad:.2f} rad, peak torque "
             f"{c.peak_torque_nm:.2f} N·m, dominant {c.dominant}" for c in result.cycles]
    write_run_rrd(str(path), title, module_names=result.module_names, cycle_notes=notes,
                  **result.trace.arrays())


def _import_pybullet_quietly() -> None:
    """pybullet's C code prints its build time on stdout at import; send it to stderr, so
    ``--json`` output stays one JSON object."""
    import os
    import sys

    if "pybullet" in sys.modules:
        return
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        import pybullet  # noqa: F401
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def run_request(req: RunRequest, *, loaded: BottleModel | None = None,
                on_cycle: Callable[[CycleResult], None] | None = None,
                controller: tuple[Stepper, RunConfig] | None = None) -> RunResult:
    """Run one bottle; raises ``ArtifactError`` for a bad model folder. ``controller``: a
    turning controller that is not this process's (a session of the HTTP service) and the
    run configuration it gave; the model folder is then not read."""
    from recorder.capture import Capture, CaptureConfig

    _import_pybullet_quietly()
    from services.sim.bottle.world import BottleWorld, WorldConfig
    from services.trainer.bottle import load_bottle_model

    ctl: MosaicController | Stepper
    if controller is None:
        model = loaded if loaded is not None else load_bottle_model(req.model)
        ctl = model.fresh(single=req.single)
        cfg = RunConfig.of(model, max_cycles=req.max_cycles)
    else:
        ctl, cfg = controller[0], replace(controller[1], max_cycles=req.max_cycles)
    names = ctl.names_ if isinstance(ctl, MosaicController) else ctl.names
    setup = f"{req.bottle}{ROBOT_CAP}"
    with open_session(req.transport) as session:
        capture = None
        if req.out is not None:
            capture = Capture(session, CaptureConfig(out=req.out, until_stop=True))
            capture.start()
        try:
            node = RobotNode(session, RunSession(req.rig, setup), JOINT_NAMES, names)
            with node, BottleWorld(WorldConfig(req.bottle, loose=req.loose,
                                               seed=req.seed)) as world:
                result = run_bottle(world, ctl, cfg, bottle=req.bottle,
                                    on_tick=_publisher(node), on_cycle=on_cycle)
            if capture is not None:
                capture.wait()
        finally:
            if capture is not None:
                capture.close()
    if req.rrd is not None:
        kind = "one GMM" if req.single else "MOSAIC"
        _write_rrd(req.rrd, result, f"{setup} run ({kind}{', loose' if req.loose else ''})")
    return result
