"""Algorithm 4 — gross motion in normal mode: one triangle per leg section (SPEC §7, eq 32–34).

1. Divide the path into n segments (n + 1 points, uniform in time); 2. IK at every point (eq 16);
3. for each leg, its extreme points (local maxima and minima of its sequence) cut it into
sections; 4. section lengths Δl_ij; 5. travel times t_ij (eq 32, **[reconstructed]**):
``path-timed`` (default) t_ij = t_t·k_ij/n, k_ij = path segments the section spans, so every leg
passes its extremes when the path does; or ``length-proportional`` t_ij = t_t·Δl_ij / Σ_p Δl_ip;
6. a triangle per section: a_ij = 4Δl_ij / t_ij² (eq 33), v_ij^max = a_ij·t_ij/2 (eq 34).

Each leg runs its own sections, so its G is addressed (``3G``); Gs due at the same time go out one
after the other, each move starting when its own G's delimiter arrives (a few ms apart at
9600 baud), and that start is what the plan records. Quantization: D is whole steps between
rounded extreme targets (the sections add up exactly); A is the grid value nearest eq 33 and V
is rounded *up* from eq 34 so the indexer still runs a triangle (a V below the peak would make it
a trapezoid); a section that ends late delays that leg's next one.
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry import PlatformGeometry
from ..indexer import IndexerConfig
from ..line import LineModel
from ..motion import PresetProfile
from ..paths import GripperPath
from ..plan import Plan
from .base import (
    LEGS,
    CommandStyle,
    PlannerParams,
    StreamBuilder,
    assemble,
    bounded,
    grid_ceil,
    grid_nearest,
    leg_targets,
)

NAME = "gross"


@dataclass(frozen=True)
class Params(PlannerParams):
    """Algorithm 4's choices: n segments (**[default]** 100), total travel time t_t (the
    path's duration when None), and the reading of eq 32."""

    planner = NAME
    n: int = bounded(100, minval=1, maxval=1_000_000)
    travel_time_s: float | None = bounded(None, above=0.0, maxval=1.0e6)
    timing: str = bounded("path-timed", choices=("path-timed", "length-proportional"))


@dataclass(frozen=True)
class Section:
    """One leg section between extremes: segment points ``first``…``last``, signed ``steps``."""

    first: int
    last: int
    steps: int


def sections(points: NDArray[np.int64]) -> list[Section]:
    """Split one leg's target sequence (whole steps at the n + 1 points) at its extremes.

    An extreme is where the sign of the change flips; flat stretches join the section before,
    so a leg that pauses does not make a zero-length section.
    """
    delta = np.diff(points)
    out: list[Section] = []
    first = 0
    sign = 0
    for j, d in enumerate(delta):
        s = int(np.sign(d))
        if s == 0:
            continue
        if sign != 0 and s != sign:
            out.append(Section(first, j, int(points[j] - points[first])))
            first = j
        sign = s
    if sign != 0:
        last = int(np.nonzero(delta)[0][-1]) + 1
        out.append(Section(first, last, int(points[last] - points[first])))
    return out


def triangle_values(steps: int, travel_time: float, indexer: IndexerConfig) -> tuple[float, float]:
    """A (eq 33) and V (eq 34) on the grid for a triangle of ``steps`` in ``travel_time``."""
    distance = abs(steps) / indexer.steps_per_rev
    accel = grid_nearest(indexer, 4.0 * distance / travel_time**2)
    # V at least the triangle's peak √(A·d), so the indexer keeps the triangle (SPEC §6).
    velocity = grid_ceil(indexer, math.sqrt(accel * distance))
    return accel, velocity


def plan(
    path: GripperPath,
    geometry: PlatformGeometry,
    indexer: IndexerConfig,
    params: Params | None = None,
    *,
    line: LineModel | None = None,
) -> Plan:
    """Algorithm 4 on ``path``: triangles per leg section, each leg on its own Gs."""
    params = params or Params()
    line = line or LineModel()
    n = params.n
    total = params.travel_time_s or path.duration
    times = np.linspace(0.0, path.duration, n + 1)
    targets = leg_targets(path, geometry, indexer, times)
    points = np.rint(targets.steps).astype(np.int64)
    builder = StreamBuilder(indexer, line, CommandStyle())
    # Per leg: its sections with their nominal start (path time) and travel time.
    schedule: dict[int, list[tuple[float, float, Section]]] = {}
    for leg in LEGS:
        parts = sections(points[:, leg - 1])
        if params.timing == "path-timed":
            timed = [(total * s.first / n, total * (s.last - s.first) / n, s) for s in parts]
        else:
            length = sum(abs(s.steps) for s in parts) or 1
            timed, clock = [], 0.0
            for s in parts:
                duration = total * abs(s.steps) / length
                timed.append((clock, duration, s))
                clock += duration
        schedule[leg] = timed
    # Events in time order: (start, leg, index in that leg's schedule).
    queue: list[tuple[float, int, int]] = []
    for leg in LEGS:
        if schedule[leg]:
            _, duration, section = schedule[leg][0]
            accel, velocity = triangle_values(section.steps, duration, indexer)
            builder.prepare(leg, "MN", accel, velocity, steps=section.steps, hint=0.0)
            heapq.heappush(queue, (schedule[leg][0][0], leg, 0))
    first = [leg for leg in LEGS if schedule[leg] and schedule[leg][0][0] == 0.0]
    if len(first) == 6:
        # Every leg starts at t = 0: one broadcast G, as Algorithm 2 does.
        queue = [event for event in queue if event[0] != 0.0 or event[1] not in first]
        begun = builder.go(LEGS, 0.0, strict=True)
        for leg in first:
            _follow(builder, schedule, queue, leg, 0, begun[leg], indexer)
    while queue:
        at, leg, index = heapq.heappop(queue)
        begun = builder.go((leg,), at, strict=False)
        _follow(builder, schedule, queue, leg, index, begun[leg], indexer)
    segments = sum(len(v) for v in schedule.values())
    return assemble(NAME, params, path, indexer, line, targets, builder.finish(), segments)


def _follow(
    builder: StreamBuilder,
    schedule: dict[int, list[tuple[float, float, Section]]],
    queue: list[tuple[float, int, int]],
    leg: int,
    index: int,
    begun: float,
    indexer: IndexerConfig,
) -> None:
    """After leg ``leg``'s section ``index`` began at ``begun``: queue its next section."""
    move = builder.current_move(leg)
    profile = PresetProfile((move.steps or 0) / indexer.steps_per_rev, move.accel, move.velocity)
    end = begun + profile.duration
    if index + 1 >= len(schedule[leg]):
        return
    nominal, duration, section = schedule[leg][index + 1]
    at = max(nominal, end)
    accel, velocity = triangle_values(section.steps, duration, indexer)
    builder.prepare(leg, "MN", accel, velocity, steps=section.steps, hint=at)
    heapq.heappush(queue, (at, leg, index + 1))
