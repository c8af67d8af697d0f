"""What every planner produces (SPEC §7): timed indexer moves, the command stream, a summary.

A :class:`Plan` is complete: the serial worker sends ``commands`` as they are, the simulation
replays ``moves`` with the motion profiles of :mod:`stewart_core.motion`, and the summary tells
the operator what the line and the legs will go through.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .indexer import IndexerConfig
from .motion import PresetProfile, RampProfile

FloatArray = NDArray[np.float64]
Mode = Literal["MN", "MC"]


@dataclass(frozen=True)
class IndexerMove:
    """One leg's move as the indexer runs it, every value already quantized.

    leg: 1–6. mode: "MN" (preset: ``steps`` signed, trapezoid/triangle from rest) or "MC"
    (continuous: ramp from the current speed to ``direction``·``velocity`` at ``accel`` and hold).
    start: seconds from the plan's start at which its G goes out. accel in rev/s², velocity in
    rev/s (magnitude), direction +1/−1 (+ lengthens the leg).
    """

    leg: int
    mode: Mode
    start: float
    accel: float
    velocity: float
    direction: int
    steps: int | None = None


@dataclass(frozen=True)
class ScheduledCommand:
    """One command of the stream. ``text`` has no delimiter (one space or CR follows on the line).

    For a G (``go`` True) ``due`` is the time it must go out; for a set-up command, the time by
    which it must be completely on the line. ``after`` is the earliest time it may be sent (a set-up
    command must not overwrite the values a running segment still needs), 0 when unconstrained.
    """

    due: float
    text: str
    go: bool = False
    after: float = 0.0

    @property
    def nbytes(self) -> int:
        return len(self.text) + 1


@dataclass(frozen=True)
class PlanSummary:
    """Figures shown before anything moves. Lengths in the geometry unit, speeds per second."""

    duration_s: float
    segments: int
    leg_min: tuple[float, ...]
    leg_max: tuple[float, ...]
    peak_speed: tuple[float, ...]
    peak_accel: tuple[float, ...]
    total_bytes: int
    peak_line_utilization: float
    baud: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "duration_s": self.duration_s,
            "segments": self.segments,
            "leg_min": list(self.leg_min),
            "leg_max": list(self.leg_max),
            "peak_speed": list(self.peak_speed),
            "peak_accel": list(self.peak_accel),
            "total_bytes": self.total_bytes,
            "peak_line_utilization": self.peak_line_utilization,
            "baud": self.baud,
        }


@dataclass(frozen=True)
class Plan:
    """A planned motion from rest at ``start_lengths`` to rest at start + ``final_steps``.

    moves: every leg's moves in start order. commands: the whole stream in send order.
    final_steps: per leg, the net displacement in whole steps (exactly the target).
    path: the JSON form of the gripper path it follows (see :mod:`stewart_core.paths`).
    """

    planner: str
    params: dict[str, Any]
    path: dict[str, Any]
    indexer: IndexerConfig
    start_lengths: tuple[float, ...]
    moves: tuple[IndexerMove, ...]
    commands: tuple[ScheduledCommand, ...]
    final_steps: tuple[int, ...]
    summary: PlanSummary
    _legs: tuple[tuple[IndexerMove, ...], ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        legs = tuple(tuple(m for m in self.moves if m.leg == leg) for leg in range(1, 7))
        object.__setattr__(self, "_legs", legs)

    @property
    def duration(self) -> float:
        return self.summary.duration_s

    def leg_moves(self, leg: int) -> tuple[IndexerMove, ...]:
        return self._legs[leg - 1]

    def leg_steps(self, t: ArrayLike) -> FloatArray:
        """Exact (continuous) displacement in steps from the start, per leg: (N, 6)."""
        times = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((times.size, 6))
        spr = self.indexer.steps_per_rev
        for leg in range(6):
            out[:, leg] = _replay(self._legs[leg], times, spr)[0]
        return out

    def leg_lengths(self, t: ArrayLike) -> FloatArray:
        """Leg lengths at times t: (N, 6)."""
        steps = self.leg_steps(t)
        result: FloatArray = np.asarray(self.start_lengths) + steps * self.indexer.step_length
        return result

    def leg_velocities(self, t: ArrayLike) -> FloatArray:
        """Leg speeds in rev/s (signed, + lengthens) at times t: (N, 6)."""
        times = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((times.size, 6))
        spr = self.indexer.steps_per_rev
        for leg in range(6):
            out[:, leg] = _replay(self._legs[leg], times, spr)[1]
        return out


def _replay(
    moves: tuple[IndexerMove, ...], times: FloatArray, steps_per_rev: int
) -> tuple[FloatArray, FloatArray]:
    """Position (steps) and velocity (rev/s) of one leg running ``moves`` (SPEC §6).

    MN moves start from rest and run their trapezoid; an MC move ramps from the speed the leg
    has at its start to its own signed velocity. Within a move, later moves take over at their
    start time.
    """
    position = np.zeros_like(times)
    velocity = np.zeros_like(times)
    base_rev = 0.0
    speed = 0.0
    for index, move in enumerate(moves):
        end = moves[index + 1].start if index + 1 < len(moves) else np.inf
        if move.mode == "MN":
            steps = move.steps or 0
            preset = PresetProfile(steps / steps_per_rev, move.accel, move.velocity)
            if end < move.start + preset.duration - 1e-12:
                raise ValueError(
                    f"leg {move.leg}: move at t = {move.start:.4f} s is cut off by the next one"
                )
            mask = times >= move.start
            local = times[mask] - move.start
            position[mask] = (base_rev + preset.position(local)) * steps_per_rev
            velocity[mask] = preset.velocity_at(local)
            base_rev += steps / steps_per_rev
            speed = 0.0
        else:
            ramp = RampProfile(speed, move.direction * move.velocity, move.accel)
            mask = times >= move.start
            local = times[mask] - move.start
            position[mask] = (base_rev + ramp.position(local)) * steps_per_rev
            velocity[mask] = ramp.velocity_at(local)
            span = (end - move.start) if np.isfinite(end) else 0.0
            base_rev += float(ramp.position(span)) if np.isfinite(end) else 0.0
            speed = float(ramp.velocity_at(span)) if np.isfinite(end) else speed
    return position, velocity
