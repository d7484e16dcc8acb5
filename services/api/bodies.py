"""Request and answer bodies of the HTTP service: strict pydantic models.

Every model refuses unknown fields, NaN and infinity, and coercion (a string is not a
number, a number is not a boolean); every number is bounded and carries its unit in its
description. A validation error is a 422 naming the field's path and what was expected.
The field names are the service's contract (issue 13): a pose is ``x, y, z, qw, qx, qy,
qz``; a step's state is ``displacement, torque, grip``; a command ``torque, grip``.
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["MAX_POSES", "NAME_PATTERN", "Bounded", "Command", "Problem", "Strict"]

NAME_PATTERN = r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,127}$"  # a model, dataset or job name
NAME_RE = re.compile(NAME_PATTERN)
MAX_POSES = 10_000  # poses in one plan request


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


def Bounded(lo: float, hi: float, description: str, default: Any = ..., **kw: Any) -> Any:
    """A finite number in [lo, hi] with its unit in the description."""
    return Field(default, ge=lo, le=hi, description=description, allow_inf_nan=False, **kw)


class Problem(BaseModel):
    """What went wrong, in one line (404, 409, 401, 413)."""

    detail: str


# ---------------------------------------------------------------------------- grasp (ch. 3)

Metres = Annotated[float, Bounded(-10.0, 10.0, "m, object frame")]
QuatPart = Annotated[float, Bounded(-1e6, 1e6, "quaternion component; normalised on arrival")]


class Pose(Strict):
    """A hand pose in the object frame: position m, orientation a quaternion (w, x, y, z),
    normalised on arrival (a norm under 1e-9 has no orientation and is refused)."""

    model_config = ConfigDict(json_schema_extra={
        "examples": [{"x": 0.0, "y": -0.12, "z": 0.05, "qw": 1.0, "qx": 0.0, "qy": 0.0,
                      "qz": 0.0}]})

    x: Metres
    y: Metres
    z: Metres
    qw: QuatPart
    qx: QuatPart
    qy: QuatPart
    qz: QuatPart

    @model_validator(mode="after")
    def _unit_normalisable(self) -> Pose:
        if math.sqrt(self.qw ** 2 + self.qx ** 2 + self.qy ** 2 + self.qz ** 2) < 1e-9:
            raise ValueError("quaternion (qw, qx, qy, qz) has norm below 1e-9: no orientation")
        return self


class PlanOne(Strict):
    """One starting pose."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"pose": {"x": 0.0, "y": -0.12, "z": 0.05, "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}}]})

    pose: Pose


class PlanBatch(Strict):
    """A batch of starting poses, 1 to 10,000, planned in one pass."""

    poses: list[Pose] = Field(min_length=1, max_length=MAX_POSES)


PlanRequest = PlanOne | PlanBatch


class PosePlan(BaseModel):
    """One planned grasp (§3.2.3): the hand pose, the fingers by GMR, the component used."""

    pose: dict[str, float] = Field(description="planned hand pose: x, y, z m; qw, qx, qy, qz")
    fingers: dict[str, float] = Field(description="finger joints, rad, by name")
    component: int = Field(description="the Gaussian the plan used (nearest, Mahalanobis)")
    membership: float = Field(description="f(q) of the starting pose (Eq. 3.13)")
    projected: bool = Field(description="the pose was outside every component's cut-off and "
                                        "was projected onto the nearest boundary")
    mahalanobis: float = Field(description="distance of the starting pose to that component")
    primitive: int | None = Field(None, description="compound object: the primitive used")
    feasible: bool | None = Field(None, description="compound object: the sigmoid trim "
                                                    "(Eq. 3.32) kept the plan")


class PlanAnswer(BaseModel):
    model: str
    version: str
    plans: list[PosePlan]


class CompoundPrimitive(Strict):
    """One placed superquadric, as in the files ``pbdlab plan grasp --object`` reads."""

    name: str = Field(pattern=NAME_PATTERN, description="the primitive's name; ``models`` "
                                                        "maps it to a grasp model")
    a: list[Annotated[float, Bounded(1e-4, 5.0, "m")]] = Field(
        min_length=3, max_length=3, description="half-sizes a1, a2, a3, m")
    eps: list[Annotated[float, Bounded(0.05, 4.0, "shape exponent")]] = Field(
        min_length=2, max_length=2, description="shape exponents e1, e2")
    position: list[Metres] = Field(default=[0.0, 0.0, 0.0], min_length=3, max_length=3)
    quaternion_wxyz: list[QuatPart] = Field(default=[1.0, 0.0, 0.0, 0.0], min_length=4,
                                            max_length=4)


class CompoundObject(Strict):
    name: str | None = Field(None, max_length=200)
    description: str | None = Field(None, max_length=2000)
    primitives: list[CompoundPrimitive] = Field(min_length=1, max_length=32)


class CompoundBase(Strict):
    object: CompoundObject = Field(description="the compound object, as the JSON files "
                                               "pbdlab plan grasp --object reads")
    models: dict[str, Annotated[str, Field(pattern=NAME_PATTERN)]] = Field(
        description="primitive name → grasp model name in the registry",
        min_length=1, max_length=16)


class CompoundOne(CompoundBase):
    """A compound object (``primitives`` placed in its frame), the primitive models by
    primitive name, and one starting pose."""

    pose: Pose


class CompoundBatch(CompoundBase):
    """As :class:`CompoundOne` with a batch of 1 to 10,000 poses."""

    poses: list[Pose] = Field(min_length=1, max_length=MAX_POSES)


CompoundPlanRequest = CompoundOne | CompoundBatch


# --------------------------------------------------------------------------- bottle (ch. 4)


class SessionSettings(Strict):
    """Optional settings of a control session; the hand's limits can only be lowered."""

    single: bool = Field(False, description="drive with the model's one-GMM baseline instead "
                                            "of the modules")
    max_torque_nm: float | None = Bounded(0.01, 4.5, "N·m; the wrist torque never exceeds it",
                                          None)
    max_grip_n: float | None = Bounded(0.1, 100.0, "N; the grip never exceeds it", None)


class RobotState(Strict):
    """What the robot measured this 100 Hz tick."""

    displacement: float = Bounded(-1000.0, 1000.0, "cap displacement s since the turn "
                                                   "began (wrist angle), rad")
    torque: float = Bounded(-100.0, 100.0, "torque on the cap, N·m")
    grip: float = Bounded(-1000.0, 1000.0, "grip force, N")


class StepRequest(Strict):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"state": {"displacement": 0.0, "torque": 0.0, "grip": 2.0}, "reset": True}]})

    state: RobotState
    reset: bool = Field(False, description="the first tick of a turn (Algorithm 2's "
                                           "TURNING): the filter starts afresh")


class Command(BaseModel):
    torque: float = Field(description="wrist torque, N·m")
    grip: float = Field(description="grip force, N")


class StepAnswer(BaseModel):
    command: Command
    responsibilities: dict[str, float] = Field(description="λ per module (Eq. 4.4)")
    outside: bool = Field(description="every forward model rejects what was measured: the "
                                      "task is not one the model learnt; the command is zero")
    dominant: str
    tick: int = Field(description="ticks since the session opened")


class SessionAnswer(BaseModel):
    id: str
    model: str
    version: str
    modules: list[str]
    rate_hz: float
    turn_rad: float = Field(description="the demonstrations' median turn per cycle: a turn "
                                        "is done past it")
    max_turn_s: float
    min_cycles: int
    max_cycles: int
    grip_per_torque: float
    rate_by_s_rad_s: list[float] = Field(description="the desired turning rate v(s) over "
                                                     "equal bins of [0, turn_rad], rad/s")
    max_torque_nm: float
    max_grip_n: float
    idle_timeout_s: float


# ---------------------------------------------------------------------------- jobs

JobState = Literal["queued", "running", "done", "failed", "cancelled"]
