"""Request and response models of the HTTP API — pydantic lives here, at the edge, only.

Lengths are in the configuration's unit (inches by default); angles are degrees and say so in
their names (``roll_deg``). Orientation follows the report (SPEC §2): roll about z, pitch about
y, yaw about x, applied yaw first. Every number is finite and bounded; every list has a size
limit; unknown fields are refused, so a typo is a 422 naming the field instead of a default.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

#: Largest coordinate or leg length accepted anywhere, in the length unit.
MAX_LENGTH = 1.0e4
#: Largest angle accepted, degrees.
MAX_ANGLE_DEG = 360.0
#: Poses or length sets in one kinematics request.
MAX_BATCH = 10_000
#: Largest plan, run or log id (SQLite's integers are 64-bit).
MAX_ID = 2**62

Length = Annotated[float, Field(ge=-MAX_LENGTH, le=MAX_LENGTH)]
PositiveLength = Annotated[float, Field(gt=0.0, le=MAX_LENGTH)]
Angle = Annotated[float, Field(ge=-MAX_ANGLE_DEG, le=MAX_ANGLE_DEG)]
Six = Annotated[list[float], Field(min_length=6, max_length=6)]
SixInts = Annotated[list[int], Field(min_length=6, max_length=6)]
CaseName = Literal["triangle", "circle", "spiral"]


class Strict(BaseModel):
    """Base of every request model: no unknown fields, no NaN or infinity."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)


class Out(BaseModel):
    """Base of response models (NaN never leaves: values that are not known are null)."""

    model_config = ConfigDict(allow_inf_nan=False)


class ErrorOut(Out):
    """Every error body: ``detail`` is the message to show; the rest helps a program."""

    detail: str
    errors: list[dict[str, Any]] | None = None
    info: dict[str, Any] | None = None


# -- poses and kinematics ---------------------------------------------------------------------


class Pose(Strict):
    """A pose of {P} (or of the gripper) in {B}: position, then the report's roll/pitch/yaw."""

    x: Length = 0.0
    y: Length = 0.0
    z: Length
    roll_deg: Angle = 0.0
    pitch_deg: Angle = 0.0
    yaw_deg: Angle = 0.0


class PoseOut(Out):
    x: float
    y: float
    z: float
    roll_deg: float
    pitch_deg: float
    yaw_deg: float


class InverseRequest(Strict):
    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={"examples": [{"poses": [{"z": 20.0}, {"x": 1.0, "z": 21.0}]}]},
    )

    poses: Annotated[list[Pose], Field(min_length=1, max_length=MAX_BATCH)]
    frame: Literal["payload", "gripper"] = Field(
        default="payload", description="whose pose is given: the payload's {P} or the gripper's {G}"
    )


class ViolationOut(Out):
    pose_index: int
    leg: int
    limit: str
    value: float
    bound: float
    excess: float
    message: str


class InverseResponse(Out):
    lengths: list[list[float]] = Field(description="(N, 6) leg lengths, eq 16")
    within_limits: list[bool]
    violations: list[ViolationOut]
    violations_truncated: bool = Field(description="more violations exist than are listed")


class ForwardRequest(Strict):
    lengths: Annotated[
        list[Annotated[list[PositiveLength], Field(min_length=6, max_length=6)]],
        Field(min_length=1, max_length=MAX_BATCH),
    ]
    initial: Pose | None = Field(
        None, description="Newton's starting pose; the home pose if absent"
    )


class ForwardResponse(Out):
    poses: list[PoseOut | None] = Field(description="payload poses; null where not converged")
    converged: list[bool]
    iterations: list[int]
    residual: list[float | None]


# -- configuration ----------------------------------------------------------------------------


class ConfigBody(Strict):
    """The console TOML as JSON: each table optional; fields as in ``stewart config``."""

    geometry: dict[str, Any] | None = None
    indexer: dict[str, Any] | None = None
    serial: dict[str, Any] | None = None


class ConfigOut(Out):
    geometry: dict[str, Any]
    indexer: dict[str, Any]
    serial: dict[str, Any]


# -- plans ------------------------------------------------------------------------------------

PlannerParam = bool | int | float | Annotated[str, Field(max_length=64)] | None


class PlannerSpec(BaseModel):
    """``{"name": "arbitrary", "n": 100, "ramp_fraction": 0.1}``: the name, then parameters."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False)
    __pydantic_extra__: dict[str, PlannerParam] = Field(init=False)

    name: Annotated[str, Field(min_length=1, max_length=64)]


class PlanRequest(Strict):
    """Either a path spec or one of the report's study cases (SPEC §8)."""

    model_config = ConfigDict(
        extra="forbid",
        allow_inf_nan=False,
        json_schema_extra={
            "examples": [
                {"case": "triangle"},
                {
                    "path": {"type": "circle", "radius": 1.2, "duration_s": 20.0, "z": 26.0},
                    "planner": {"name": "arbitrary", "n": 100, "rho": 0.1},
                    "name": "small circle",
                },
            ]
        },
    )

    path: dict[str, Any] | None = Field(
        None, description='a gripper path: {"type": "line"|"polyline"|"circle"|…, …}'
    )
    case: CaseName | None = Field(None, description="a study case, planned as the report did")
    planner: PlannerSpec | None = Field(
        None, description="the planner and its parameters; a case defaults to the report's"
    )
    name: Annotated[str, Field(max_length=200)] | None = None

    @model_validator(mode="after")
    def _one_source(self) -> PlanRequest:
        if (self.path is None) == (self.case is None):
            raise ValueError('give exactly one of "path" or "case"')
        return self


class Series(Out):
    """Columns sampled uniformly in time for plotting."""

    t: list[float]
    x: list[float | None]
    y: list[float | None]
    z: list[float | None]


class VelocitySeries(Out):
    """Leg velocities in rev/s (+ lengthens), the report's Figures 7/9/11: ``legs[i][k]``."""

    t: list[float]
    legs: list[list[float]]


class Errors(Out):
    """SPEC §9: distance to the nearest point of the path, and to the point due at the time."""

    path_error_avg: float | None
    path_error_max: float | None
    timing_error_avg: float | None = None
    timing_error_max: float | None = None
    samples: int | None = None
    worst_time: float | None = Field(None, description="plan time of the largest path error")
    plane_error_avg: float | None = Field(None, description="path error in the x–y plane")
    plane_error_max: float | None = None


class ReportErrors(Out):
    """The report's measured figures for its study cases (SPEC §8)."""

    path_error_avg: float
    path_error_max: float


class SummaryOut(Out):
    duration_s: float
    segments: int
    leg_min: list[float]
    leg_max: list[float]
    peak_speed: list[float]
    peak_accel: list[float]
    total_bytes: int
    peak_line_utilization: float
    baud: int


class PlanListItem(Out):
    id: int
    created_at: float
    name: str | None
    planner: str
    case: str | None
    summary: SummaryOut


class PlanOut(PlanListItem):
    """Everything the page draws before anything moves."""

    path: dict[str, Any] = Field(description="the path spec as the planner read it")
    planner_params: dict[str, Any]
    start_lengths: list[float]
    final_steps: list[int] = Field(description="net steps per leg (exact targets)")
    path_start: float = Field(description="plan time at which the path's t = 0 falls")
    command_count: int
    velocity: VelocitySeries
    desired: Series
    predicted: Series
    errors: Errors
    report_errors: ReportErrors | None = Field(None, description="the report's, for its cases")


# -- runs and control -------------------------------------------------------------------------


class FaultOut(Out):
    reason: str
    unit: int | None = None
    message: str
    position_uncertain: bool | None = None
    run_id: int | None = None
    at: float | None = None


class RunOut(Out):
    """A run. ``t`` is plan time (0 while the worker brings the legs to the plan's start)."""

    id: int
    plan_id: int
    state: Literal[
        "running", "stopping", "completed", "stopped", "estopped", "fault", "interrupted"
    ]
    created_at: float
    ended_at: float | None
    duration_s: float
    t: float
    progress: float
    fault: FaultOut | None
    errors: Errors | None
    final_steps: list[int] | None = Field(description="each unit's PR at the end (since home)")
    expected_steps: list[int] | None = Field(description="where the plan puts them (since home)")
    sample_count: int


class RunSamples(Out):
    """Actual samples: t, gripper point by FK of the reported lengths, and the lengths."""

    t: list[float]
    x: list[float | None]
    y: list[float | None]
    z: list[float | None]
    lengths: list[list[float]]


class RunDetail(RunOut):
    samples: RunSamples


class HomeRequest(Strict):
    mode: Literal["switches", "set"] = Field(
        default="switches",
        description='"switches": go to the home switches; "set": take the current position as home',
    )


class ActiveRunOut(Out):
    id: int
    plan_id: int
    t: float
    duration_s: float
    progress: float


class WorkerOut(Out):
    alive: bool
    pid: int | None
    restarts: int
    state: str


StateName = Literal["disconnected", "unhomed", "idle", "executing", "stopping", "fault", "estopped"]


class LineOut(Out):
    """Where the worker's serial line goes: a real port or the emulator's pseudo-terminal."""

    port: str | None
    emulator: bool
    emulator_pid: int | None = None
    control: str | None = None
    time_scale: float = 1.0


class StatusOut(Out):
    state: StateName
    homed: bool
    activity: Literal["run", "homing"] | None
    pose: PoseOut | None = Field(description="payload pose by FK of the leg lengths")
    gripper: PoseOut | None
    lengths: list[float] | None
    steps: list[int] | None
    link: dict[str, Any] | None = Field(description="the worker's link statistics")
    fault: FaultOut | None
    run: ActiveRunOut | None
    worker: WorkerOut
    estop_latency_ms: float | None
    line: LineOut | None
    unit: str


class ControlOut(StatusOut):
    sent: bool = Field(description="the command reached the worker")
    handoff_ms: float | None = None


class HealthOut(Out):
    status: Literal["ok"]
    version: str


class LogLine(Out):
    id: int
    at: float
    kind: str
    run_id: int | None
    text: str
    data: Any = None
