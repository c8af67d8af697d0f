"""Algorithm 3 — arbitrary paths in continuous mode, with look-ahead at reversals (SPEC §7).

1. Divide the path into n segments (n + 1 points, uniform in time); 2. IK at every point (eq 16);
3. Δ_ij = l_i,j+1 − l_ij; 4. per segment, travel time t_j and, per leg, the A and V that carry it
exactly Δ_ij in t_j. **[reconstructed]** stable form: ramp for τ = ρ·t_j from the current speed
v₀ to V, then hold V:

    Δ = v₀τ/2 + Vτ/2 + V(t_j − τ)   ⇒   V = (Δ − v₀τ/2) / (t_j − τ/2),   A = |V − v₀| / τ

5. Look-ahead: a leg whose Δ changes sign after segment j must end segment j at rest — it ramps
to V = 0 over t' = 2Δ_ij/v₀ (τ = t'); that t' becomes the travel time of all legs for this segment
and the next one, then the travel time returns to its old value. The last segment ends every
leg at rest the same way.

ρ = 1 is the "tempting" variant SPEC §7 warns about (V = 2Δ/t_j − v₀: velocities oscillate
segment after segment); it is kept as a parameter value so tests can show it is worse.

Quantization: each segment aims at the *absolute* target l_i,j+1 from the leg's actual
(quantized) position and speed, so the rounding of A and V is carried into the next segment and
never accumulates. A is rounded up, so a ramp always ends within its segment (a G that comes
before the ramp is done would wait in the indexer's buffer). Every leg ends at rest; a last
normal-mode move of a few steps per leg (:func:`landing_steps`) then puts it exactly on its
target in whole steps.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry import PlatformGeometry
from ..indexer import IndexerConfig
from ..line import LineModel
from ..paths import GripperPath
from ..plan import Plan
from .base import (
    LEGS,
    CommandStyle,
    PlannerParams,
    StreamBuilder,
    assemble,
    bounded,
    leg_targets,
)
from .continuous import LegState, continuous_step, land

NAME = "arbitrary"

#: Bounds on a look-ahead travel time, as multiples of the nominal one (**[reconstructed]**: the
#: report gives none, and t' = 2Δ/v₀ is unbounded when Δ or v₀ is tiny). Only stretched: a
#: shorter segment would steepen every other leg's ramp and crowd the line. The last segment,
#: which delays nothing after it, may stretch further so every leg stops on its target.
LOOKAHEAD_RANGE = (1.0, 2.0)
FINAL_STOP_MAX = 4.0


@dataclass(frozen=True)
class Params(PlannerParams):
    """Algorithm 3's choices: n segments (**[default]** 100) and the ramp fraction ρ (0.1)."""

    planner = NAME
    n: int = bounded(100, minval=1, maxval=1_000_000)
    rho: float = bounded(0.1, above=0.0, maxval=1.0)


def ramp_and_hold(
    delta: float, v0: float, duration: float, rho: float, max_accel: float
) -> tuple[float, float]:
    """V (signed) and A that cover ``delta`` in ``duration`` from speed ``v0``: ramp, then hold.

    The ramp lasts τ = ρ·duration (SPEC §7's stable form) unless that needs more than
    ``max_accel``; then it ramps at ``max_accel`` for as long as it takes (**[reconstructed]**:
    the report does not say how its ramps respect a_max). With e = Δ − v₀t the distance condition
    Δ = V·t − (V − v₀)·τ/2 and τ = |V − v₀|/a give V − v₀ = sign(e)·a·(t − √(t² − 2|e|/a)); when
    even a ramp over the whole segment falls short (t² < 2|e|/a) it ramps all the way and the
    shortfall is carried into the next segment. Units: steps, seconds.
    """
    tau = rho * duration
    velocity = (delta - v0 * tau / 2.0) / (duration - tau / 2.0)
    if abs(velocity - v0) <= max_accel * tau:
        return velocity, abs(velocity - v0) / tau
    excess = delta - v0 * duration
    root = duration * duration - 2.0 * abs(excess) / max_accel
    change = max_accel * (duration - math.sqrt(root)) if root > 0 else max_accel * duration
    return v0 + math.copysign(change, excess), max_accel


def reversals(points: NDArray[np.float64]) -> NDArray[np.bool_]:
    """(n, 6): True where a leg must be at rest at the end of segment j — its Δ changes sign
    after it (look-ahead), and at the last segment."""
    delta = np.diff(points, axis=0)
    sign = np.sign(delta)
    stop = np.zeros(delta.shape, dtype=bool)
    stop[:-1] = sign[:-1] * sign[1:] < 0
    stop[-1] = True
    return stop


class _ContinuousLeg:
    """One leg through Algorithm 3's segments: its exact state and the (A, V, direction) it is
    sent per segment, on the indexer's grid.

    The legs share only the travel times, and those depart from the nominal one only at a
    look-ahead; so each leg runs on its own, in plain floats, from one look-ahead to the next.
    """

    def __init__(self, targets: list[float], stops: list[bool], indexer: IndexerConfig) -> None:
        self.targets, self.stops = targets, stops
        self.position = self.speed = self.anchor = 0.0
        self.accel: list[float] = []
        self.velocity: list[float] = []
        self.direction: list[int] = []
        self._spr = indexer.steps_per_rev
        self._decimals = indexer.decimals
        self._max_accel = indexer.max_acceleration * indexer.steps_per_rev
        self._accel_limit = indexer.max_acceleration

    def rest_time(self, j: int) -> float | None:
        """t' = 2Δ/v₀ (step 5) if the leg must stop at the end of segment j while moving on."""
        wanted = self.targets[j + 1] - self.position
        if self.stops[j] and self.speed * wanted > 0:
            return 2.0 * abs(wanted / self.speed)
        return None

    def run_segments(self, begin: int, end: int, durations: list[float], rho: float) -> None:
        """Segments ``begin`` to ``end`` − 1, each aiming at the absolute target from the exact
        (quantized) state the previous one left (step 4; the rounding carries over)."""
        spr, max_accel = self._spr, self._max_accel
        scale = 10.0**self._decimals
        to_grid = scale / spr  # steps/s (or steps/s²) → grid units of V (or A)
        accel_limit = self._accel_limit
        targets, stops = self.targets, self.stops
        position, v0, anchor = self.position, self.speed, self.anchor
        accel_out, velocity_out = self.accel.append, self.velocity.append
        direction_out = self.direction.append
        for j in range(begin, end):
            duration = durations[j]
            ramp_time = rho * duration
            w = targets[j + 1] - position
            if stops[j]:
                v1 = 0.0
                if v0 * w > 0:
                    accel = max(v0 * v0 / (2.0 * abs(w)), abs(v0) / duration)
                else:
                    accel = abs(v0) / ramp_time
            else:
                v1, accel = ramp_and_hold(w, v0, duration, rho, max_accel)
                if v0 != 0 and v1 * v0 < 0:
                    # A moving leg cannot reverse (PROTOCOL: H waits for rest): stop instead.
                    v1, accel = 0.0, min(abs(v0) / ramp_time, max_accel)
            velocity = round(abs(v1) * to_grid) / scale  # k / 100: exactly what round() gives
            direction = 1 if v1 > 0 else -1 if v1 < 0 else (1 if v0 >= 0 else -1)
            # A for the quantized V, rounded up: the ramp ends no later than the exact one.
            ramp = abs(v1 - v0) / accel if accel > 0 else 0.0
            change = abs(direction * velocity * spr - v0)
            wanted_accel = (change / ramp if ramp > 0 else accel) * to_grid
            accel_q = max(math.ceil(wanted_accel - 1e-9), 1) / scale
            if accel <= max_accel + 1e-9:
                # Within the limit before rounding: stay there (the ramp lasts a little longer).
                accel_q = min(accel_q, accel_limit)
            accel_out(accel_q)
            velocity_out(velocity)
            direction_out(direction)
            position, v0, anchor = continuous_step(
                position, v0, anchor, direction * velocity * spr, accel_q * spr, duration
            )
        self.position, self.speed, self.anchor = position, v0, anchor


def plan(
    path: GripperPath,
    geometry: PlatformGeometry,
    indexer: IndexerConfig,
    params: Params | None = None,
    *,
    line: LineModel | None = None,
) -> Plan:
    """Algorithm 3 on ``path`` with n uniform segments and ramp fraction ρ."""
    params = params or Params()
    line = line or LineModel()
    n, rho = params.n, params.rho
    times = np.linspace(0.0, path.duration, n + 1)
    targets = leg_targets(path, geometry, indexer, times)
    points = targets.steps.copy()
    final = targets.final_steps
    points[-1] = final
    stops = reversals(points)
    legs = [_ContinuousLeg(points[:, c].tolist(), stops[:, c].tolist(), indexer) for c in range(6)]
    nominal = path.duration / n
    durations = [nominal] * n
    low, high = LOOKAHEAD_RANGE
    done = 0
    # Look-ahead (step 5): where a leg stops, the stopping legs' t' = 2Δ/v₀ sets the travel
    # time of this segment and the next (unless the next sets its own).
    for j in np.flatnonzero(stops.any(axis=1)).tolist():
        for leg in legs:
            leg.run_segments(done, j, durations, rho)
        done = j
        rests = [t for t in (leg.rest_time(j) for leg in legs) if t is not None]
        if rests:
            longest = FINAL_STOP_MAX if j == n - 1 else high
            duration = min(max(max(rests), low * nominal), longest * nominal)
            durations[j] = duration
            if j + 1 < n:
                durations[j + 1] = duration
    for leg in legs:
        leg.run_segments(done, n, durations, rho)
    clock = list(itertools.accumulate(durations, initial=0.0))
    builder = StreamBuilder(indexer, line, CommandStyle())
    builder.continuous_segments(
        clock[:-1],
        np.array([leg.accel for leg in legs]).T,
        np.array([leg.velocity for leg in legs]).T,
        np.array([leg.direction for leg in legs]).T,
    )
    states = {
        address: LegState(leg.position, leg.speed, leg.anchor)
        for address, leg in zip(LEGS, legs, strict=True)
    }
    land(builder, states, final, clock[-1], indexer)
    return assemble(NAME, params, path, indexer, line, targets, builder.finish(), n)
