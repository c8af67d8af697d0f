"""The planners as the console uses them: a request in, a validated Plan and its pictures out.

``{"path": {...}, "planner": {"name": ..., ...}}`` or ``{"case": ...}`` becomes a
:class:`~stewart_core.plan.Plan` (SPEC §7) plus what the page draws before anything moves: the
leg velocity profiles (the report's Figures 7/9/11), the desired and predicted gripper paths
(Figures 8/10/12) and the predicted tracking errors (SPEC §9). Every refusal is a
:class:`~server.console.PlanningError` carrying the core's message.

The service bounds what one request may cost — segment counts and durations — below the
core's own (far wider) limits, so that no request can hold a worker thread for long.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from stewart_core.cases import evaluate, study_case
from stewart_core.errors import StewartError, WorkspaceError
from stewart_core.line import LineModel
from stewart_core.paths import GripperPath, path_from_dict
from stewart_core.planners import PLANNERS, parse_params
from stewart_core.simulate import Simulation, track, tracking_errors

from .config import ConsoleConfig
from .console import PlannedRequest, PlanningError
from .store import PlanRecord

#: Most points of each plotted series (velocity, desired, predicted).
MAX_SERIES_POINTS = 1000
#: Longest plan the service accepts, seconds (the simulation samples it at 100 Hz).
MAX_DURATION_S = 3600.0
#: Most segments a planner may be asked for in one request.
MAX_SEGMENTS = 20_000


def _error_info(exc: Exception) -> dict[str, Any]:
    if isinstance(exc, WorkspaceError):
        fields = ("leg", "limit", "value", "bound", "time")
        return {k: getattr(exc, k) for k in fields if getattr(exc, k) is not None}
    return {}


def _finite(values: np.ndarray) -> list[float | None]:
    return [float(v) if math.isfinite(v) else None for v in np.asarray(values).tolist()]


def thin(count: int, limit: int = MAX_SERIES_POINTS) -> np.ndarray:
    """Indices of at most ``limit`` evenly spread items of ``count``, first and last kept."""
    if count <= limit:
        return np.arange(count)
    return np.unique(np.linspace(0, count - 1, limit).round().astype(int))


def _series(times: np.ndarray, points: np.ndarray) -> dict[str, Any]:
    return {
        "t": times.tolist(),
        "x": _finite(points[:, 0]),
        "y": _finite(points[:, 1]),
        "z": _finite(points[:, 2]),
    }


def desired_series(path: GripperPath) -> dict[str, Any]:
    """The desired gripper path for plotting: uniform in time, every corner kept."""
    uniform = np.linspace(0.0, path.duration, MAX_SERIES_POINTS // 2)
    knots = path.knots()
    if knots.size > MAX_SERIES_POINTS // 2:
        knots = knots[thin(knots.size, MAX_SERIES_POINTS // 2)]
    times = np.unique(np.concatenate([uniform, knots]))
    return _series(times, path.sample(times)[:, :3])


def errors_dict(simulation: Simulation, path: GripperPath) -> dict[str, Any]:
    """SPEC §9's figures over the samples where forward kinematics converged."""
    ok = simulation.converged
    if not ok.any():
        return {"path_error_avg": None, "path_error_max": None, "samples": 0}
    if not ok.all():
        simulation = replace(
            simulation,
            times=simulation.times[ok],
            path_times=simulation.path_times[ok],
            lengths=simulation.lengths[ok],
            velocities=None if simulation.velocities is None else simulation.velocities[ok],
            payload=simulation.payload[ok],
            converged=simulation.converged[ok],
            actual=simulation.actual[ok],
            desired=simulation.desired[ok],
        )
    return tracking_errors(simulation, path, plane=True).to_dict()


def _case(name: str) -> tuple[GripperPath, dict[str, Any], dict[str, Any]]:
    """A study case's path, the report's planner for it, and the report's errors (SPEC §8)."""
    case = study_case(name)
    report = {"path_error_avg": case.report_error_avg, "path_error_max": case.report_error_max}
    return case.path, dict(case.planner), report


def _check_cost(path: GripperPath, planner: dict[str, Any]) -> None:
    if path.duration > MAX_DURATION_S:
        raise PlanningError(
            f"path duration {path.duration:.6g} s is longer than this console plans "
            f"({MAX_DURATION_S:g} s); split it"
        )
    n = planner.get("n")
    if isinstance(n, int | float) and not isinstance(n, bool) and n > MAX_SEGMENTS:
        raise PlanningError(f"planner.n = {n} is more than this console plans ({MAX_SEGMENTS})")


class CorePlanning:
    """:class:`~server.console.Planning` on ``stewart_core``'s paths, planners and simulation."""

    def plan(self, request: dict[str, Any], config: ConsoleConfig) -> PlannedRequest:
        try:
            return self._plan(request, config)
        except PlanningError:
            raise
        except (StewartError, ValueError) as exc:
            raise PlanningError(str(exc), _error_info(exc)) from None
        except ImportError as exc:
            # A planner listed by the core whose module is not installed.
            raise PlanningError(f"that planner is not available here ({exc.name})") from None

    def _plan(self, request: dict[str, Any], config: ConsoleConfig) -> PlannedRequest:
        report: dict[str, Any] | None = None
        case = request.get("case")
        if case is not None:
            path, planner, report = _case(str(case))
            if request.get("planner"):
                planner = dict(request["planner"])
        else:
            path = path_from_dict(request.get("path") or {})
            if not request.get("planner"):
                raise PlanningError(
                    f'a path needs a planner: {{"name": one of {list(PLANNERS)}, …}}'
                )
            planner = dict(request["planner"])
        _check_cost(path, planner)
        module, params = parse_params(planner)
        line = LineModel(baud=config.serial.baud)
        # Plan, simulate once at 100 Hz, validate (SPEC §7 checks), measure (SPEC §9).
        evaluation = evaluate(
            path, config.geometry, config.indexer, planner, line=line, plane_errors=True
        )
        if evaluation.refusal is not None:
            raise evaluation.refusal
        plan, simulation = evaluation.plan, evaluation.simulation
        keep = thin(simulation.times.size)
        velocities = simulation.velocities
        assert velocities is not None
        detail = {
            "path": path.to_dict(),
            "planner_params": params.to_dict(),
            "start_lengths": list(plan.start_lengths),
            "final_steps": list(plan.final_steps),
            "path_start": plan.path_start,
            "command_count": len(plan.commands),
            "velocity": {
                "t": simulation.times[keep].tolist(),
                "legs": [velocities[keep, leg].tolist() for leg in range(6)],
            },
            "desired": desired_series(path),
            "predicted": _series(simulation.times[keep], simulation.actual[keep]),
            "errors": evaluation.errors.to_dict(),
            "report_errors": report,
        }
        stored = {k: v for k, v in request.items() if v is not None}
        return PlannedRequest(plan=plan, planner=module.NAME, request=stored, detail=detail)

    def run_errors(
        self,
        record: PlanRecord,
        config: ConsoleConfig,
        t: np.ndarray,
        lengths: np.ndarray,
    ) -> dict[str, Any] | None:
        """SPEC §9 for a run: FK of the reported leg lengths against the plan's path."""
        path = path_from_dict(record.detail["path"])
        path_times = np.clip(t - float(record.detail.get("path_start", 0.0)), 0.0, path.duration)
        simulation = track(config.geometry, path, path_times, lengths, times=t)
        return errors_dict(simulation, path)
