"""Algorithm 2 — straight lines in normal mode: one synchronised trapezoid per side (SPEC §7).

For each side, from rest to rest: IK at both ends (eq 16), Δl_i per leg, k = the leg with the
largest |Δl_i|. Leg k gets a trapezoid with t_a = t_d and cruise t_c (eq 30–31); every other leg
the same t_a and t_c, scaled: a_i = Δl_i / (t_a (t_a + t_c)), v_fi = t_a·a_i. All six start on one
broadcast G. The timing comes either from the path (side duration T and the acceleration-time
fraction t_a/T, so v_fk = |Δl_k| / (T − t_a)) or from limits (a_k = a_max,
v_fk = min(v_max, √(a_k |Δl_k|))).

Quantization: D is whole steps between rounded corner targets, so the sides add up to the target
exactly; A and V are chosen on the indexer's grid to keep each leg's t_a and duration closest to
the shared ones, and a side that ends late (or early) moves the next side's start, whose duration
shrinks (or waits) so the path's corner times hold: the rounding is carried, not accumulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from ..geometry import PlatformGeometry
from ..indexer import IndexerConfig
from ..line import LineModel
from ..motion import PresetProfile
from ..paths import GripperPath, PolylinePath, WaypointsPath
from ..plan import Plan
from .base import (
    LEGS,
    CommandStyle,
    PlannerParams,
    StreamBuilder,
    assemble,
    bounded,
    grid_ceil,
    grid_floor,
    leg_targets,
)

NAME = "straight_line"


@dataclass(frozen=True)
class Params(PlannerParams):
    """Algorithm 2's choices.

    timing: "path" (each side takes its duration in the path) or "limits" (as fast as
        ``a_max_rev_s2`` and ``v_max_rev_s`` allow, the indexer's configured limits by default).
    accel_fraction: t_a/T for "path" timing (**[default]** 0.2, SPEC §8 case 1).
    """

    planner = NAME
    timing: str = bounded("path", choices=("path", "limits"))
    accel_fraction: float = bounded(0.2, above=0.0, maxval=0.5)
    a_max_rev_s2: float | None = bounded(None, above=0.0)
    v_max_rev_s: float | None = bounded(None, above=0.0)


@dataclass(frozen=True)
class SideTiming:
    """The shared timing of one side: acceleration time t_a (= t_d) and cruise time t_c."""

    accel_time: float
    cruise_time: float

    @property
    def duration(self) -> float:
        return 2.0 * self.accel_time + self.cruise_time


def side_timing(
    distance_k: float, params: Params, indexer: IndexerConfig, available: float
) -> SideTiming:
    """t_a and t_c of a side whose longest leg moves ``distance_k`` rev (step 3 of Alg 2)."""
    if params.timing == "path":
        accel_time = params.accel_fraction * available
        return SideTiming(accel_time, available - 2.0 * accel_time)
    a_k = params.a_max_rev_s2 or indexer.max_acceleration
    v_k = min(params.v_max_rev_s or indexer.max_velocity, math.sqrt(a_k * distance_k))
    accel_time = v_k / a_k
    return SideTiming(accel_time, max(distance_k / v_k - accel_time, 0.0))


def synchronised_values(
    distance: float, timing: SideTiming, indexer: IndexerConfig
) -> tuple[float, float]:
    """A and V (quantized) for a leg moving ``distance`` rev with the side's t_a and t_c.

    Exact values (step 4): a = Δl / (t_a (t_a + t_c)), v = t_a·a. Of the grid neighbours of v
    and of v/t_a, the pair whose profile's t_a and duration are closest to the side's wins.
    """
    d = abs(distance)
    ta, tc = timing.accel_time, timing.cruise_time
    accel = d / (ta * (ta + tc))
    velocity = ta * accel
    best: tuple[float, float, float] | None = None
    for v in {grid_floor(indexer, velocity), grid_ceil(indexer, velocity)}:
        for a in {grid_floor(indexer, v / ta), grid_ceil(indexer, v / ta)}:
            profile = PresetProfile(d, a, v)
            cost = abs(profile.accel_time - ta) + abs(profile.duration - timing.duration)
            if best is None or cost < best[0] - 1e-15:
                best = (cost, a, v)
    assert best is not None
    return best[1], best[2]


def corner_times(path: GripperPath) -> np.ndarray:
    """The corner times of a path Algorithm 2 can follow: a polyline (line) or linear waypoints."""
    if isinstance(path, PolylinePath) or (
        isinstance(path, WaypointsPath) and path.interpolation == "linear"
    ):
        return path.knots()
    raise ConfigError(
        f"planner.{NAME} follows straight sides only (line, polyline, linear waypoints), "
        f"not a {path.type}; use 'arbitrary' or 'adaptive'"
    )


def plan(
    path: GripperPath,
    geometry: PlatformGeometry,
    indexer: IndexerConfig,
    params: Params | None = None,
    *,
    line: LineModel | None = None,
) -> Plan:
    """Algorithm 2 on every side of ``path``, each side a move from rest (SPEC §7)."""
    params = params or Params()
    line = line or LineModel()
    knots = corner_times(path)
    targets = leg_targets(path, geometry, indexer, knots)
    corners = np.rint(targets.steps).astype(np.int64)
    spr = indexer.steps_per_rev
    builder = StreamBuilder(indexer, line, CommandStyle())
    start = 0.0
    sides = 0
    for j in range(len(knots) - 1):
        steps = corners[j + 1] - corners[j]
        if not steps.any():
            start = max(start, float(knots[j + 1]))
            continue
        k = int(np.argmax(np.abs(steps)))
        available = float(knots[j + 1]) - start
        timing = side_timing(abs(steps[k]) / spr, params, indexer, available)
        end = start
        for leg in LEGS:
            d = int(steps[leg - 1])
            if d == 0:
                accel, velocity = indexer.resolution, indexer.resolution
            else:
                accel, velocity = synchronised_values(d / spr, timing, indexer)
            builder.prepare(leg, "MN", accel, velocity, steps=d, hint=start)
        begun = builder.go(LEGS, start, strict=True)
        for leg in LEGS:
            move = builder.current_move(leg)
            profile = PresetProfile((move.steps or 0) / spr, move.accel, move.velocity)
            end = max(end, begun[move.leg] + profile.duration)
        sides += 1
        start = end if params.timing == "limits" else max(end, float(knots[j + 1]))
    return assemble(NAME, params, path, indexer, line, targets, builder.finish(), sides)
