"""The report's three study cases (report §5, SPEC §8) and the pipeline that evaluates a plan.

- triangle — eq 36: corners (0,0) → (4,4) → (−4,4) → (0,0), sides of 8.17, 9.72, 7.54 s;
  Algorithm 2; the report's errors 7.79e-3 / 10.5e-3 in (avg / max).
- circle — eq 37: r = 1.6 in, α = 2πt/10, 0 ≤ t ≤ 10 s; Algorithm 3, n = 100, ρ = 0.1;
  0.469e-3 / 1.2e-3 in.
- spiral — eq 38: R = 0.16·e^√α, α = 6πt/45, 0 ≤ t ≤ 45 s; Algorithm 4, n = 100, t_t = 45 s;
  0.125 / 0.514 in.

All lie in the x–y plane of {B} at the gripper height z_G = 26.0 in (**[default]**: payload
z = 20.0 in with the default 6.0 in gripper offset), orientation zero.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .errors import ConfigError, WorkspaceError
from .geometry import PlatformGeometry
from .indexer import IndexerConfig
from .line import LineModel
from .paths import CirclePath, GripperPath, PolylinePath, SpiralPath
from .plan import Plan
from .planners import make_plan
from .simulate import Simulation, TrackingErrors, simulate, tracking_errors
from .validate import ValidationReport, validate

#: The gripper height of the study paths (SPEC §8 **[default]**).
STUDY_HEIGHT = 26.0


@dataclass(frozen=True)
class StudyCase:
    """One of the report's experiments: the path, the report's planner for it, its figures."""

    name: str
    title: str
    path: GripperPath
    planner: Mapping[str, Any]
    report_error_avg: float
    report_error_max: float
    figures: tuple[str, str] = field(default=("", ""))


CASES: dict[str, StudyCase] = {
    "triangle": StudyCase(
        name="triangle",
        title="Study case 1: tracking straight lines (eq 36)",
        path=PolylinePath(
            points=((0.0, 0.0), (4.0, 4.0), (-4.0, 4.0), (0.0, 0.0)),
            durations=(8.17, 9.72, 7.54),
            z=STUDY_HEIGHT,
        ),
        planner={"name": "straight_line", "accel_fraction": 0.2},
        report_error_avg=7.79e-3,
        report_error_max=10.5e-3,
        figures=("Figure 7", "Figure 8"),
    ),
    "circle": StudyCase(
        name="circle",
        title="Study case 2: tracking a circular path (eq 37)",
        path=CirclePath(radius=1.6, duration_s=10.0, turns=1.0, z=STUDY_HEIGHT),
        planner={"name": "arbitrary", "n": 100, "rho": 0.1},
        report_error_avg=0.469e-3,
        report_error_max=1.2e-3,
        figures=("Figure 9", "Figure 10"),
    ),
    "spiral": StudyCase(
        name="spiral",
        title="Study case 3: tracking a spiral path (eq 38)",
        path=SpiralPath(r0=0.16, growth=1.0, turns=3.0, duration_s=45.0, z=STUDY_HEIGHT),
        planner={"name": "gross", "n": 100, "travel_time_s": 45.0, "timing": "path-timed"},
        report_error_avg=0.125,
        report_error_max=0.514,
        figures=("Figure 11", "Figure 12"),
    ),
}


def study_case(name: str) -> StudyCase:
    """The study case called ``name`` (triangle, circle, spiral)."""
    if name not in CASES:
        raise ConfigError(f"case = {name!r} must be one of {sorted(CASES)}")
    return CASES[name]


@dataclass(frozen=True)
class Evaluation:
    """A plan with its simulation, SPEC §9 errors, and the validation verdict.

    ``validation`` is None when the plan was refused; ``refusal`` then holds the error.
    """

    plan: Plan
    simulation: Simulation
    errors: TrackingErrors
    validation: ValidationReport | None
    refusal: WorkspaceError | None

    @property
    def accepted(self) -> bool:
        return self.refusal is None


def evaluate(
    path: GripperPath,
    geometry: PlatformGeometry,
    indexer: IndexerConfig,
    planner: Mapping[str, Any] | str,
    *,
    line: LineModel | None = None,
    rate_hz: float = 100.0,
    plane_errors: bool = False,
) -> Evaluation:
    """Plan, simulate (once, at ``rate_hz``), validate and measure ``path``.

    A refused plan is still simulated and measured, so its figures can be shown next to the
    reason it was refused; callers that will send it must check :attr:`Evaluation.accepted`.
    """
    line = line or LineModel()
    plan = make_plan(path, geometry, indexer, planner, line=line)
    simulation = simulate(plan, geometry, rate_hz, path=path)
    validation: ValidationReport | None = None
    refusal: WorkspaceError | None = None
    try:
        validation = validate(plan, geometry, line=line, rate_hz=rate_hz, simulation=simulation)
    except WorkspaceError as exc:
        refusal = exc
    errors = tracking_errors(simulation, path, plane=plane_errors)
    return Evaluation(plan, simulation, errors, validation, refusal)
