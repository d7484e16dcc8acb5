"""Algorithm 2 on the simulated robot: reach, turn with MOSAIC at 100 Hz, release, repeat.

Each turning tick reads the robot's sensors (cap displacement s from the wrist, torque τ
from the F/T sensor under the bottle, grip F from the fingertips), weights the modules by
how well each forward model predicts what was felt (Eq. 4.4, low-passed), takes the
responsibility-weighted inverse-model command (Eq. 4.5) for the desired next displacement
s*_{t+1} = s_t + v(s_t) / 100 Hz, with v(s) the demonstrations' median turning rate at that
displacement (the task is time independent, §4.2.2: the same displacement asks for the same
motion however long it took to get there), adds the compensational torque and sends it.
The turn ends when s reaches the demonstrations' median turn per cycle (or after
``max_turn_s``); after four cycles, and after each one from then on,
the robot tries to lift the cap (LIFTCAP). When the modules say the task is not one they
learnt the controller stops (§4.2.3, footnote).

The previous action a_{t−1} the modules are given is the one just taken, as this tick's
sensors measured it: a command sent at tick t−1 acts until tick t and is what the F/T sensor
and the fingertips read then. (Taking the reading of tick t−1 instead, which measured the
command of tick t−2, splits the loop into two chains, even and odd ticks, that each
integrate on their own: nothing couples them, and on some models they drifted apart into a
50 Hz chatter that diverged until the task looked outside.)

Compensational torque (§4.3.4): the modules command the torque the demonstrator put on the
cap, and a human hand moves the cap at its own pace with exactly the friction torque; a
torque-controlled wrist given that torque only keeps the cap at whatever speed it has, and
the hand's own give slows it down until it stalls. Once the cap turns (past
``moving_rad``), the command therefore adds a torque proportional to how far the wrist's
rate lags behind v(s) (``lag_gain_nms``, capped at ``max_compensation_nm``); faster than
v(s) it adds nothing. Before that the cap is held by its seal, and the compensation
integrates the lag instead (``stall_gain_nm_per_rad`` per rad the cap falls behind v(s)):
the modules push up to the largest torque their demonstrations held a stuck cap with, and a
seal a little tighter than any demonstrated needs a little more. Should that integral reach
``max_compensation_nm`` with the cap still unmoved, the cap needs more than the modules and
the compensation together: the task is outside what was learnt and the controller stops.
So that the extra torque does not slip, the grip rises with it by the demonstrator's own
grip-to-torque ratio, and the grip is never below the lowest grip-to-torque ratio any
demonstration used (``min_grip_per_torque``): where an inverse model extrapolates past its
cluster's torques, its grip can fall short of what holds the torque and the pads slip.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

import numpy as np

from learning.mosaic import MosaicController

__all__ = ["CycleResult", "RunConfig", "RunResult", "RunTrace", "Stepper", "Tick", "TurnStepper",
           "run_bottle"]


@dataclass(frozen=True)
class RunConfig:
    """How a run goes: cycles, turn per cycle, rate, limits, compensation gains."""

    turn_rad: float
    rate_by_s_rad_s: np.ndarray  # demonstrated turning rate over equal bins of [0, turn_rad]
    grip_per_torque: float = 0.0  # N of grip per N·m of compensational torque (no slip)
    min_cycles: int = 4
    max_cycles: int = 10
    max_turn_s: float = 6.0
    rate_hz: float = 100.0
    lag_gain_nms: float = 0.2  # compensational torque per rad/s below the demonstrated rate
    stall_gain_nm_per_rad: float = 1.0  # before the cap turns: N·m per rad it lags behind v(s)
    max_compensation_nm: float = 1.0
    moving_rad: float = 0.02  # past this the cap is turning (before it, the seal holds it)
    min_grip_per_torque: float = 0.0  # N per N·m: the grip is never less than this × torque
    max_torque_nm: float = 4.5  # the hand's limits: what it may ever be told to do
    max_grip_n: float = 100.0

    @classmethod
    def of(cls, model: Any, **overrides: Any) -> RunConfig:
        """The run configuration a trained bottle model (``services.trainer.bottle``) gives:
        its turn, demonstrated rate and grip coupling; ``overrides`` for the other fields."""
        return cls(**{"turn_rad": model.turn_rad, "rate_by_s_rad_s": model.rate_by_s_rad_s,
                      "grip_per_torque": model.grip_per_torque,
                      "min_grip_per_torque": model.min_grip_per_torque, **overrides})

    def rate_rad_s(self, s_rad: float) -> float:
        """The demonstrated turning rate at displacement ``s_rad`` (0 past the turn)."""
        rates = np.asarray(self.rate_by_s_rad_s, dtype=float)
        if s_rad >= self.turn_rad:
            return 0.0
        centres = (np.arange(len(rates)) + 0.5) * self.turn_rad / len(rates)
        return float(np.interp(s_rad, centres, rates))


@dataclass(frozen=True)
class CycleResult:
    """One turning cycle: turned rad (wrist), peak torque N·m, mean responsibility per module."""

    index: int
    turned_rad: float
    cap_turned_rad: float
    peak_torque_nm: float
    peak_grip_n: float
    dominant: str
    mean_responsibility: dict[str, float]
    ticks: int
    ended: str  # "turned", "timeout" or "outside"


@dataclass
class RunTrace:
    """Per control tick (turning ticks and the rest), for plots and recordings."""

    t_s: list[float] = field(default_factory=list)
    cap_rad: list[float] = field(default_factory=list)  # accumulated (true cap angle)
    cycle: list[int] = field(default_factory=list)
    turning: list[bool] = field(default_factory=list)
    torque_nm: list[float] = field(default_factory=list)
    grip_n: list[float] = field(default_factory=list)
    responsibilities: list[np.ndarray] = field(default_factory=list)

    def add(self, t_s: float, cap_rad: float, cycle: int, turning: bool, torque_nm: float,
            grip_n: float, lam: np.ndarray) -> None:
        self.t_s.append(t_s)
        self.cap_rad.append(cap_rad)
        self.cycle.append(cycle)
        self.turning.append(turning)
        self.torque_nm.append(torque_nm)
        self.grip_n.append(grip_n)
        self.responsibilities.append(lam)

    def arrays(self) -> dict[str, np.ndarray]:
        return {"t_s": np.asarray(self.t_s), "cap_rad": np.asarray(self.cap_rad),
                "cycle": np.asarray(self.cycle), "turning": np.asarray(self.turning),
                "torque_nm": np.asarray(self.torque_nm), "grip_n": np.asarray(self.grip_n),
                "responsibilities": np.asarray(self.responsibilities)}


@dataclass
class RunResult:
    """What the run printed: whether the cap came off, cycles, peaks, dominant modules."""

    bottle: str
    opened: bool
    cycles: list[CycleResult]
    module_names: list[str]
    outside: bool
    trace: RunTrace

    @property
    def peak_torque(self) -> float:
        return max((c.peak_torque_nm for c in self.cycles), default=0.0)

    @property
    def dominant_modules(self) -> list[str]:
        return [c.dominant for c in self.cycles]

    def to_json(self) -> dict[str, Any]:
        return {"bottle": self.bottle, "opened": self.opened, "cycles": len(self.cycles),
                "peak_torque": self.peak_torque, "dominant_modules": self.dominant_modules,
                "outside": self.outside,
                "per_cycle": [{"cycle": c.index, "turned_rad": c.turned_rad,
                               "cap_turned_rad": c.cap_turned_rad,
                               "peak_torque_nm": c.peak_torque_nm, "peak_grip_n": c.peak_grip_n,
                               "dominant": c.dominant, "ended": c.ended, "ticks": c.ticks,
                               "mean_responsibility": c.mean_responsibility}
                              for c in self.cycles]}


class Tick(NamedTuple):
    """One turning tick's answer: the command (τ N·m, F N) with the compensation and the
    hand's limits applied, the responsibilities, and whether the task is outside."""

    command: tuple[float, float]
    responsibilities: np.ndarray
    outside: bool


class Stepper(Protocol):
    """A turning controller: in this process (:class:`TurnStepper`) or a control session of
    the HTTP service (:class:`services.api.client.RemoteStepper`)."""

    names: tuple[str, ...]

    def begin(self) -> None:
        """The start of a turn: the filter starts afresh."""

    def step(self, displacement_rad: float, torque_nm: float, grip_n: float) -> Tick:
        """What the robot measured this tick → what it is told to do."""
        ...


class TurnStepper:
    """The state of one turning controller: the MOSAIC filter, the previous tick, the desired
    motion v(s), the compensation and the hand's limits; a tick in, a command out (the body
    of TURNING())."""

    def __init__(self, ctl: MosaicController, cfg: RunConfig) -> None:
        self.ctl, self.cfg = ctl, cfg
        self.names = tuple(ctl.names_)
        self._start()

    def begin(self) -> None:
        self.ctl.reset()
        self._start()

    def _start(self) -> None:
        self._prev_s: float | None = None
        self._grip_added = 0.0  # N the last command added to the modules' grip
        self._stall = 0.0  # N·m the compensation has integrated while the seal held
        self._outside = False

    def step(self, displacement_rad: float, torque_nm: float, grip_n: float) -> Tick:
        cfg, s_t = self.cfg, float(displacement_rad)
        # the first tick of a turn takes what it measures as the previous tick too
        s_prev = s_t if self._prev_s is None else self._prev_s
        # a_{t-1}: the action just taken, as this tick's sensors felt it. The modules see the
        # grip their own command produced: what the compensation added is taken off, or it
        # would be fed back and added again every tick.
        a_prev = np.array([torque_nm, grip_n - self._grip_added], dtype=float)
        rate = cfg.rate_rad_s(max(s_t, 0.0))
        step = self.ctl.step(s_t, s_prev, a_prev, s_t + rate / cfg.rate_hz)
        comp = self._compensation(s_t, s_prev, rate)
        if step.outside or self._outside:
            self._outside = True
            return Tick((0.0, 0.0), step.responsibilities, True)
        tau, grip = float(step.action[0]), float(step.action[1])
        # Inverse models that take a_{t-1} keep raising the command while the cap does not
        # move (the demonstrator's "push harder"); the hand's limits bound that.
        torque = min(tau + comp, cfg.max_torque_nm)
        added = cfg.grip_per_torque * comp
        command = (torque, min(max(grip + added, cfg.min_grip_per_torque * torque, 0.0),
                               cfg.max_grip_n))
        self._prev_s, self._grip_added = s_t, added
        return Tick(command, step.responsibilities, False)

    def _compensation(self, s_t: float, s_prev: float, rate: float) -> float:
        """The compensational torque, N·m, for the wrist's lag behind v(s) (see the module's
        docstring); latches the stop when the seal outlasts the whole compensation."""
        cfg = self.cfg
        lag = rate - (s_t - s_prev) * cfg.rate_hz  # rad/s behind the demonstrated rate
        top = cfg.max_compensation_nm
        if s_t > cfg.moving_rad:  # turning: proportional to the lag
            self._stall = 0.0
            return min(max(cfg.lag_gain_nms * lag, 0.0), top)
        self._stall = min(max(self._stall + cfg.stall_gain_nm_per_rad * lag / cfg.rate_hz, 0.0),
                          top)
        if self._stall >= top:
            self._outside = True
        return self._stall


# on_tick(t_s, reading, command (τ, F), responsibilities, dominant index, mode)
TickHook = Callable[[float, Any, tuple[float, float], np.ndarray, int, str], None]


def _turn(world: Any, stepper: Stepper, cfg: RunConfig, k: int, trace: RunTrace,
          on_tick: TickHook | None) -> CycleResult:
    """One TURNING(): controller ticks until the turn is done, it times out, or it is
    outside."""
    names = list(stepper.names)
    stepper.begin()
    reading = world.reach()
    cap0 = reading.cap_angle_rad
    lams: list[np.ndarray] = []
    peak_tau, peak_f, ended = 0.0, 0.0, "timeout"
    for _ in range(int(cfg.max_turn_s * cfg.rate_hz)):
        tick = stepper.step(reading.wrist_rad, reading.torque_nm, reading.grip_n)
        if tick.outside:
            ended = "outside"
            break
        lams.append(tick.responsibilities)
        trace.add(reading.t_s, reading.cap_angle_rad, k, True, reading.torque_nm,
                  reading.grip_n, tick.responsibilities)
        if on_tick is not None:
            on_tick(reading.t_s, reading, tick.command, tick.responsibilities,
                    int(np.argmax(tick.responsibilities)), "turn")
        reading = world.step(*tick.command)
        peak_tau = max(peak_tau, reading.torque_nm)
        peak_f = max(peak_f, reading.grip_n)
        if reading.wrist_rad >= cfg.turn_rad:
            ended = "turned"
            break
    mean = np.mean(lams, axis=0) if lams else np.zeros(len(names))
    turned = reading.wrist_rad
    cap_turned = reading.cap_angle_rad - cap0
    end = world.release()
    trace.add(end.t_s, end.cap_angle_rad, k, False, end.torque_nm, end.grip_n,
              np.full(len(names), np.nan))
    return CycleResult(k, float(turned), float(cap_turned), peak_tau, peak_f,
                       names[int(np.argmax(mean))] if lams else "",
                       {n: float(v) for n, v in zip(names, mean, strict=True)}, len(lams), ended)


def run_bottle(world: Any, ctl: MosaicController | Stepper, cfg: RunConfig, *,
               bottle: str = "",
               on_tick: TickHook | None = None,
               on_cycle: Callable[[CycleResult], None] | None = None) -> RunResult:
    """Algorithm 2: four reach–turn–release cycles, then more until the cap lifts.

    ``world`` is a :class:`services.sim.bottle.world.BottleWorld` (or a hardware driver with
    the same reach/step/release/lift contract). Stops early when the controller says the
    task is outside what it learnt, or after ``cfg.max_cycles``. Before it reports a stop as
    outside, the robot tries LIFTCAP once: a cap that spins freely because its thread has
    just come undone feels like one with no thread, and only the lift tells them apart.
    ``ctl`` is a fitted controller (run here) or a :class:`Stepper` (e.g. a session of the
    HTTP service).
    """
    stepper = TurnStepper(ctl, cfg) if isinstance(ctl, MosaicController) else ctl
    trace = RunTrace()
    cycles: list[CycleResult] = []
    opened = outside = False
    for k in range(1, cfg.max_cycles + 1):
        result = _turn(world, stepper, cfg, k, trace, on_tick)
        cycles.append(result)
        if on_cycle is not None:
            on_cycle(result)
        if result.ended == "outside":
            opened = world.lift()
            outside = not opened
            break
        if k >= cfg.min_cycles and world.lift():
            opened = True
            break
    return RunResult(bottle, opened, cycles, list(stepper.names), outside, trace)
