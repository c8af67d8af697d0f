"""Continuous-mode (MC) bookkeeping shared by the arbitrary and adaptive planners (SPEC §6).

A leg in MC ramps at A from its current speed to V on each G and holds V; these helpers follow
its exact (quantized) position and speed from segment to segment, and finish a plan with the
short normal-mode moves that land every leg on its target in whole steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..indexer import IndexerConfig
from ..motion import PresetProfile, whole_steps
from ..plan import RAMP_EPS
from .base import LEGS, StreamBuilder, grid_ceil


@dataclass
class LegState:
    """A leg's exact motion at a segment boundary: position (steps) and speed (steps/s)."""

    position: float = 0.0
    speed: float = 0.0
    anchor: float = 0.0


def advance(state: LegState, v1: float, accel: float, duration: float) -> None:
    """Move ``state`` through an MC segment: ramp to ``v1`` at ``accel`` (steps/s²), hold."""
    state.position, state.speed, state.anchor = continuous_step(
        state.position, state.speed, state.anchor, v1, accel, duration
    )


def continuous_step(
    position: float, v0: float, anchor: float, v1: float, accel: float, duration: float
) -> tuple[float, float, float]:
    """Position, speed and anchor after an MC segment from ``position`` at speed ``v0``.

    The same arithmetic as :class:`~stewart_core.plan.LegTrack`: a finished ramp ends on
    exactly ``v1`` (a stop is an exact 0, not 1e-13, so the next segment may reverse), and a
    stop leaves the leg on a whole step (``anchor``: where its motion from rest began). Plain
    floats in and out: Algorithm 3 calls it once per leg and segment.
    """
    if v0 == 0.0:
        anchor = position
    tau = abs(v1 - v0) / accel if accel > 0 else 0.0
    a = math.copysign(accel, v1 - v0) if tau > 0 else 0.0
    if tau <= duration + RAMP_EPS:
        tau = min(tau, duration)
        held = position + v0 * tau + 0.5 * a * tau * tau
        if v1 == 0.0:
            held = anchor + float(whole_steps(held - anchor))
            anchor = held
        return held + v1 * (duration - tau), v1, anchor
    return position + v0 * duration + 0.5 * a * duration * duration, v0 + a * duration, anchor


def landing_steps(position: float, target: int) -> int:
    """Whole steps D that take a leg at rest on ``position`` (a whole step) to ``target``."""
    return target - round(position)


def land(
    builder: StreamBuilder,
    states: dict[int, LegState],
    final: tuple[int, ...],
    at: float,
    indexer: IndexerConfig,
) -> float:
    """After every leg is at rest: the short MN moves that put each exactly on its target.

    Returns the path time the last of them ends (``at`` if none is needed).
    """
    end = at
    spr = indexer.steps_per_rev
    needed = []
    for leg in LEGS:
        d = landing_steps(states[leg].position, final[leg - 1])
        if d != 0:
            # A few steps: a triangle at the acceleration limit lasts milliseconds.
            accel = indexer.max_acceleration
            velocity = grid_ceil(indexer, math.sqrt(accel * abs(d) / spr))
            builder.prepare(leg, "MN", accel, velocity, steps=d, hint=at)
            needed.append(leg)
    if needed:
        begun = builder.go(needed, at, strict=False)
        for leg in needed:
            move = builder.current_move(leg)
            profile = PresetProfile((move.steps or 0) / spr, move.accel, move.velocity)
            end = max(end, begun[leg] + profile.duration)
            states[leg].position += move.steps or 0
    return end
