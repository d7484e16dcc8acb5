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

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator
from pydantic.json_schema import SkipJsonSchema
from typing_extensions import TypedDict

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


class Pose(TypedDict):
    """A hand pose in the object frame: position m, orientation a quaternion (w, x, y, z),
    normalised on arrival (a norm under 1e-9 has no orientation and is refused, by the
    route, naming the pose). A TypedDict, not a model: a batch of 10,000 validates in a
    third of the time (bench/http_service.py)."""

    __pydantic_config__ = ConfigDict(  # type: ignore[misc]
        extra="forbid", strict=True, allow_inf_nan=False,
        json_schema_extra={"examples": [{"x": 0.0, "y": -0.12, "z": 0.05, "qw": 1.0,
                                         "qx": 0.0, "qy": 0.0, "qz": 0.0}]})

    x: Metres
    y: Metres
    z: Metres
    qw: QuatPart
    qx: QuatPart
    qy: QuatPart
    qz: QuatPart


POSE_KEYS = ("x", "y", "z", "qw", "qx", "qy", "qz")
MIN_QUAT_NORM = 1e-9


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


# ---------------------------------------------------------------------------- boxes (ch. 5)

MAX_MOTION_ROWS = 20_000  # rows of arm angles in one recognize request
MAX_MIX = 16  # primitives named in one mixture
# The columns of a motion, in order: learning.arm_angles.ANGLE_NAMES (tests check), named
# here so this module needs pydantic alone.
ANGLES = ("l_shoulder_yaw", "l_shoulder_pitch", "l_upper_arm_roll", "l_elbow",
          "r_shoulder_yaw", "r_shoulder_pitch", "r_upper_arm_roll", "r_elbow")

PrimitiveName = Annotated[str, Field(min_length=1, max_length=64,
                                     description="a primitive of the model (GET "
                                                 "/v1/models/{name} lists them)")]
Coefficient = Annotated[float, Bounded(-5.0, 5.0, "mixing coefficient c, 1 (dimensionless); "
                                                  "negative only with extrapolate")]
Mixture = dict[PrimitiveName, Coefficient]


def _whole(v: Any) -> Any:
    """2.0 is the integer 2 (JSON Schema's ``integer`` allows it); 2.5 and "2" stay refused."""
    return int(v) if isinstance(v, float) and v.is_integer() and abs(v) < 2**53 else v


Seed = Annotated[int, BeforeValidator(_whole),
                 Field(ge=0, le=2**32 - 1, description="sampling seed: the same seed, model "
                                                       "and mixture give the same motion")]
ArmAngle = Annotated[float, Bounded(-4 * math.pi, 4 * math.pi, "arm angle, rad")]
_MIX_FIELD = ("{primitive: c}; primitives not named get 0; the coefficients sum to 1 (±1e-6) "
              "and are ≥ 0 unless extrapolate (Eqs. 5.5–5.11)")


class GenerateRequest(Strict):
    """A mixture of proto-symbols to generate a motion from (Eqs. 5.5–5.12)."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"mix": {"small": 0.3, "big": 0.7}, "seed": 0},
        {"mix": {"small": 1.2, "big": -0.2}, "extrapolate": True}]})

    mix: Mixture = Field(min_length=1, max_length=MAX_MIX, description=_MIX_FIELD)
    extrapolate: bool = Field(False, description="allow negative coefficients: the motion lies "
                                                 "outside the demonstrations, its feasibility "
                                                 "is not guaranteed (§5.2.3)")
    seed: Seed = 0


class MotionAnswer(BaseModel):
    """A generated motion: the 8 arm angles, rad, one row per frame at ``rate_hz``."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"model": "boxes", "version": "3f…", "coefficients": {"big": 0.7, "high": 0.0,
                                                              "low": 0.0, "small": 0.3},
         "extrapolated": False, "frames": 107, "duration_s": 3.5333, "rate_hz": 30.0,
         "angles": list(ANGLES), "t_s": [0.0, 0.0333], "motion": [[0.0] * 8, [0.01] * 8]}]})

    model: str
    version: str
    coefficients: dict[str, float] = Field(description="the mixture over every primitive")
    extrapolated: bool = Field(description="some coefficient is negative")
    frames: int
    duration_s: float = Field(description="time of the last frame, s")
    rate_hz: float = Field(description="the model's frame rate, Hz")
    angles: list[str] = Field(description="the columns of motion, in order")
    t_s: list[float] = Field(description="time of each frame, s")
    motion: list[list[float]] = Field(description="one row of 8 arm angles, rad, per frame")


def _reach_example() -> list[Any]:
    """A 4 s reach at 10 Hz, at rest at both ends: both arms raised, elbows bent."""
    out = []
    for k in range(40):
        u = min(max((k - 8) / 24, 0.0), 1.0)
        s = 0.5 - 0.5 * math.cos(math.pi * u)  # 0 → 1, smooth
        row = [0.0, 1.2 * s, 0.1 * s, 1.0 * s, 0.0, 1.2 * s, -0.1 * s, 1.0 * s]
        out.append([round(v, 4) for v in row])
    return out


class RecognizeRequest(Strict):
    """An unseen motion as rows of the 8 arm angles (rad, in the order of ``angles`` in a
    generate answer) sampled uniformly at ``rate_hz``; resampled to the model's rate,
    filtered and trimmed as a recording is (§5.3). At most 120 s of motion."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"angles": _reach_example(), "rate_hz": 10.0}]})

    angles: list[Annotated[list[ArmAngle], Field(min_length=8, max_length=8)]] = Field(
        min_length=10, max_length=MAX_MOTION_ROWS,
        description="rows of " + ", ".join(ANGLES) + ", rad")
    rate_hz: float = Bounded(1.0, 1000.0, "rate of the rows, Hz")


class RecognizeAnswer(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"model": "boxes", "version": "3f…", "recognized": "grasp small box",
         "point": [0.1, -0.2, 0.0], "distances": {"grasp small box": 0.05,
                                                  "grasp big box": 0.9},
         "frames": 104, "setup": "box_small", "source": "recording"}]})

    model: str
    version: str
    recognized: str = Field(description="label of the nearest proto-symbol (§5.2.2)")
    point: list[float] = Field(description="the motion's place in the proto-symbol space")
    distances: dict[str, float] = Field(description="distance to each proto-symbol, by label")
    frames: int = Field(description="frames of movement the HMM was fitted to, at the "
                                    "model's rate")
    setup: str | None = Field(description="the recording's setup, from its metadata")
    source: Literal["angles", "recording"]


class CommandRequest(Strict):
    """A mixture being corrected and a sentence of the command grammar (§5.2.4)."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"mix": {"low": 1.0}, "sentence": "not high enough, go higher to grasp"}]})

    mix: Mixture = Field(min_length=1, max_length=MAX_MIX, description=_MIX_FIELD)
    sentence: str = Field(min_length=1, max_length=500,
                          description="the command, e.g. \"not high enough, go higher to "
                                      "grasp\" (the grammar is in the route's description)")
    seed: Seed = 0


class CommandAnswer(MotionAnswer):
    """The corrected mixture and its generated motion."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"model": "boxes", "version": "3f…", "from": {"big": 0.0, "high": 0.0, "low": 1.0,
                                                      "small": 0.0},
         "command": "not high enough, go higher to grasp", "target": "high", "step": 0.25,
         "to": {"big": 0.0, "high": 0.25, "low": 0.75, "small": 0.0},
         "coefficients": {"big": 0.0, "high": 0.25, "low": 0.75, "small": 0.0},
         "extrapolated": False, "frames": 98, "duration_s": 3.2333, "rate_hz": 30.0,
         "angles": list(ANGLES), "t_s": [0.0], "motion": [[0.0] * 8]}]})

    start: dict[str, float] = Field(alias="from", description="the mixture corrected")
    command: str
    target: str = Field(description="the primitive the words move towards")
    step: float = Field(description="α of c' = (1 − α)·c + α·e_target")
    to: dict[str, float] = Field(description="the corrected mixture")


CsvTable = Annotated[str, Field(min_length=1, max_length=65_536,
                                description="an effects table: header 'a,b,effect' (two "
                                            "primitives), one row 'c_a,c_b,effect cm' per "
                                            "mixture; an empty effect where nothing was "
                                            "lifted")]


class CoefficientRequest(Strict):
    """A wanted effect and the effects table to read it from (§5.2.5): inline as CSV, or the
    one kept in the model folder (``kind``)."""

    model_config = ConfigDict(json_schema_extra={"examples": [
        {"target": 30.0, "effects_csv": "small,big,effect\n1,0,25\n0.8,0.2,28\n0.5,0.5,35\n"
                                        "0.2,0.8,39\n0,1,43\n"},
        {"target": 30.0, "kind": "size"}],
        "oneOf": [{"required": ["effects_csv"]}, {"required": ["kind"]}]})

    target: float = Bounded(-10_000.0, 10_000.0, "the wanted effect, cm: box length between "
                                                 "the hands (size) or box centre height "
                                                 "above the ground (height)")
    effects_csv: CsvTable | SkipJsonSchema[None] = None
    kind: Literal["size", "height"] | SkipJsonSchema[None] = Field(
        None, description="use the table pbdlab boxes effects kept in the model folder, "
                          "effects/size.csv or effects/height.csv")
    extrapolate: bool = Field(False, description="allow a target outside the measured range "
                                                 "(coefficients outside [0, 1], a warning)")

    @model_validator(mode="after")
    def _one_table(self) -> CoefficientRequest:
        given = self.model_fields_set & {"effects_csv", "kind"}
        if len(given) != 1 or (self.effects_csv is None and self.kind is None):
            raise ValueError("give either effects_csv (a table inline) or kind (size or "
                             "height: the table kept in the model folder), not both")
        return self


class Regression(BaseModel):
    intercept: float = Field(description="effect at c_a = 0, cm")
    slope: float = Field(description="cm per unit of c_a")
    r2: float
    n: int = Field(description="mixtures with a measured effect")


class CoefficientAnswer(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"model": "boxes", "version": "3f…", "target": 30.0, "table": "inline",
         "coefficients": {"small": 0.72, "big": 0.28},
         "regression": {"intercept": 43.4, "slope": -18.6, "r2": 0.99, "n": 5},
         "extrapolated": False, "warnings": []}]})

    model: str
    version: str
    target: float = Field(description="the wanted effect, cm")
    table: str = Field(description="inline, or the kept table's path in the model folder")
    coefficients: dict[str, float] = Field(description="{a: c, b: 1 − c} for the target")
    regression: Regression = Field(description="effect = intercept + slope · c_a")
    extrapolated: bool = Field(description="the target is outside the measured range")
    warnings: list[str]


# ---------------------------------------------------------------------------- jobs

JobState = Literal["queued", "running", "done", "failed", "cancelled"]
JobKind = Literal["bottle", "grasp", "boxes"]
MAX_SEED = 2**32 - 1  # numpy's seeds


class _JobParams(Strict):
    """What every kind of job takes: the model's name and the fit's seed."""

    name: str | None = Field(None, pattern=NAME_PATTERN,
                             description="the new model folder's name under the models "
                                         "folder; default '<kind>-<first 8 hex digits of the "
                                         "job id>'; a name that exists is refused (409)")
    seed: int = Field(0, ge=0, le=MAX_SEED, description="random seed of the fit")


class BottleParams(_JobParams):
    """``bottle`` (thesis ch. 4): DTW over the first cycles, Algorithm 1, a forward and an
    inverse GMM per cluster (services.trainer.bottle.TrainConfig)."""

    n_cycles: int = Field(4, ge=1, le=1000, description="cycles taken from every trial (the "
                                                         "thesis: 4)")
    margin: float = Bounded(0.0, 9.99, "threshold margin over the largest same-setup "
                                       "same-cycle DTW distance, 1", 0.10)
    max_gap_s: float = Bounded(0.0, 10.0, "longest run of missing ticks bridged inside a "
                                          "cycle, s", 0.1)
    n_components: int | None = Field(None, ge=1, le=1000,
                                     description="Gaussians of every GMM; null: a BIC scan "
                                                 "per model")
    cross_validate: bool = Field(True, description="5-fold cross-validation beside each BIC "
                                                   "scan (reported; BIC chooses)")
    jobs: int = Field(2, ge=1, le=32, description="worker processes for the DTW matrix and "
                                                  "the fits")


class GraspParams(_JobParams):
    """``grasp`` (thesis ch. 3): the grasp GMM of one object's generated grasps."""

    n_components: int | None = Field(None, ge=1, le=1000,
                                     description="Gaussians; null: BIC over 1..40")
    sigma: float = Field(1.0, gt=0.0, le=10.0, allow_inf_nan=False,
                         description="membership cut-off that planning projects onto, "
                                     "standard deviations (the thesis: 1)")


class BoxesParams(_JobParams):
    """``boxes`` (thesis ch. 5): one left-to-right HMM per primitive and the proto-symbol
    space."""

    n_states: int | None = Field(10, ge=2, le=60, description="states per HMM; null: the "
                                                              "cross-validated choice (the "
                                                              "thesis: 10)")
    cross_validate: bool = Field(True, description="5-fold cross-validation of the state "
                                                   "count (reported)")


_DATASET = "a folder under the service's data folder"


class BottleJob(Strict):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"kind": "bottle", "dataset": "aligned", "params": {"n_cycles": 4, "jobs": 2}}]})

    kind: Literal["bottle"]
    dataset: str = Field(pattern=NAME_PATTERN, description=f"{_DATASET}: *.aligned.mcap "
                                                           f"(pbdlab align)")
    params: BottleParams = Field(default_factory=BottleParams)


class GraspJob(Strict):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"kind": "grasp", "dataset": "cylinder1.data", "params": {"n_components": 4}}]})

    kind: Literal["grasp"]
    dataset: str = Field(pattern=NAME_PATTERN, description=f"{_DATASET}: a grasp dataset "
                                                           f"(pbdlab sim grasps)")
    params: GraspParams = Field(default_factory=GraspParams)


class BoxesJob(Strict):
    model_config = ConfigDict(json_schema_extra={"examples": [
        {"kind": "boxes", "dataset": "boxes", "params": {"n_states": 10}}]})

    kind: Literal["boxes"]
    dataset: str = Field(pattern=NAME_PATTERN, description=f"{_DATASET}: *.raw.mcap "
                                                           f"(pbdlab collect boxes)")
    params: BoxesParams = Field(default_factory=BoxesParams)


JobRequest = BottleJob | GraspJob | BoxesJob  # told apart by ``kind``


class JobAnswer(BaseModel):
    """A training job as it stands."""

    id: str = Field(description="16 hex digits")
    kind: JobKind
    dataset: str
    params: dict[str, Any] = Field(description="what the job runs with, defaults filled in")
    name: str = Field(description="the model folder it writes under the models folder")
    state: JobState
    progress: float = Field(ge=0.0, le=1.0, description="0 to 1: counted where the trainer "
                                                        "counts, else by stage")
    stage: str | None = Field(description="the trainer's last progress line")
    log: list[str] = Field(description="the last 20 lines of the worker's log: its "
                                       "progress, warnings and, when it failed, the error")
    model: str | None = Field(description="done: the new model's name, in the registry "
                                          "(GET /v1/models/{name})")
    error: str | None = Field(description="failed: what went wrong, in one line")
    ahead: int | None = Field(description="queued: jobs before it in the queue")
    created: str = Field(description="ISO 8601, UTC")
    started: str | None = Field(description="ISO 8601, UTC; null while queued")
    ended: str | None = Field(description="ISO 8601, UTC; null until it ends")


class JobList(BaseModel):
    jobs: list[JobAnswer] = Field(description="oldest first; the last 256 ended jobs are "
                                              "kept")
    max_jobs: int = Field(description="jobs running at once; the rest queue (first in, "
                                      "first out)")
