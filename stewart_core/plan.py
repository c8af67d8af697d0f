"""What every planner produces (SPEC §7): timed indexer moves, the command stream, a summary.

A :class:`Plan` is complete: the serial worker sends ``commands`` as they are, the simulation
replays ``moves`` with the motion profiles of :mod:`stewart_core.motion`, and the summary tells
the operator what the line and the legs will go through.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .indexer import IndexerConfig
from .motion import whole_steps

FloatArray = NDArray[np.float64]
Mode = Literal["MN", "MC"]

#: Seconds within which a continuous-mode ramp that ends at the next G counts as finished.
RAMP_EPS = 1e-9


class IndexerMove(NamedTuple):
    """One leg's move as the indexer runs it, every value already quantized.

    leg: 1–6. mode: "MN" (preset: ``steps`` signed, trapezoid/triangle from rest) or "MC"
    (continuous: ramp from the current speed to ``direction``·``velocity`` at ``accel`` and hold).
    start: seconds from the plan's start at which its G goes out. accel in rev/s², velocity in
    rev/s (magnitude), direction +1/−1 (+ lengthens the leg).

    A named tuple, like :class:`ScheduledCommand`: immutable, and cheap to make by the
    hundred thousand (a long continuous-mode plan has one per leg and segment).
    """

    leg: int
    mode: Mode
    start: float
    accel: float
    velocity: float
    direction: int
    steps: int | None = None


class ScheduledCommand(NamedTuple):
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


class CommandStream(Sequence[ScheduledCommand]):
    """The command stream in send order, held as columns: ``due``, ``text``, ``go``, ``after``.

    A sequence of :class:`ScheduledCommand` to whoever reads it command by command (the
    worker, the CLI); the checks and the summary read the columns. A long continuous-mode plan
    has over 100,000 commands, which as objects would cost the memory and the garbage
    collector's time of as many tuples. Immutable: the arrays are read-only.
    """

    __slots__ = ("after", "due", "go", "nbytes", "text")

    due: FloatArray
    text: tuple[str, ...]
    go: NDArray[np.bool_]
    after: FloatArray
    #: Characters each command takes on the line, its delimiter included.
    nbytes: NDArray[np.int64]

    def __init__(
        self,
        due: Sequence[float] | FloatArray,
        text: Sequence[str],
        go: Sequence[bool] | NDArray[np.bool_],
        after: Sequence[float] | FloatArray,
    ) -> None:
        arrays = {
            "due": np.array(due, dtype=float),
            "go": np.array(go, dtype=bool),
            "after": np.array(after, dtype=float),
        }
        texts = tuple(text)
        if any(len(column) != len(texts) for column in arrays.values()):
            raise ValueError("command stream columns differ in length")
        arrays["nbytes"] = np.fromiter(map(len, texts), np.int64, len(texts)) + 1
        for name, column in arrays.items():
            column.setflags(write=False)
            object.__setattr__(self, name, column)
        object.__setattr__(self, "text", texts)

    @classmethod
    def of(cls, commands: Sequence[ScheduledCommand]) -> CommandStream:
        """The stream of ``commands`` (any sequence of them; a stream is returned as it is)."""
        if isinstance(commands, CommandStream):
            return commands
        if not commands:
            return cls([], [], [], [])
        due, text, go, after = zip(*commands, strict=True)
        return cls(due, text, go, after)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("a command stream is immutable")

    def __len__(self) -> int:
        return len(self.text)

    @overload
    def __getitem__(self, index: int) -> ScheduledCommand: ...

    @overload
    def __getitem__(self, index: slice) -> CommandStream: ...

    def __getitem__(self, index: int | slice) -> ScheduledCommand | CommandStream:
        if isinstance(index, slice):
            return CommandStream(
                self.due[index], self.text[index], self.go[index], self.after[index]
            )
        return ScheduledCommand(
            float(self.due[index]), self.text[index], bool(self.go[index]), float(self.after[index])
        )

    def __iter__(self) -> Iterator[ScheduledCommand]:
        columns = (self.due.tolist(), self.text, self.go.tolist(), self.after.tolist())
        return map(ScheduledCommand, *columns)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CommandStream):
            return NotImplemented
        return (
            self.text == other.text
            and np.array_equal(self.due, other.due)
            and np.array_equal(self.go, other.go)
            and np.array_equal(self.after, other.after)
        )

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"CommandStream({len(self)} commands)"

    def __reduce__(self) -> tuple[type[CommandStream], tuple[Any, ...]]:
        return CommandStream, (self.due, self.text, self.go, self.after)


class MoveTable(Sequence[IndexerMove]):
    """Moves held as columns: ``leg``, ``preset`` (MN), ``start``, ``accel``, ``velocity``,
    ``direction`` and ``steps`` (0 for an MC move).

    A sequence of :class:`IndexerMove` to whoever reads it move by move (the worker, the
    tests); the checks, the replay and the summary read the columns. A long continuous-mode
    plan has a move per leg and segment, 60,000 for 10,000 segments. Immutable, like
    :class:`CommandStream`.
    """

    __slots__ = ("accel", "direction", "leg", "preset", "start", "steps", "velocity")

    leg: NDArray[np.int64]
    preset: NDArray[np.bool_]
    start: FloatArray
    accel: FloatArray
    velocity: FloatArray
    direction: NDArray[np.int64]
    steps: NDArray[np.int64]

    def __init__(
        self,
        leg: ArrayLike,
        preset: ArrayLike,
        start: ArrayLike,
        accel: ArrayLike,
        velocity: ArrayLike,
        direction: ArrayLike,
        steps: ArrayLike,
    ) -> None:
        columns = {
            "leg": np.array(leg, dtype=np.int64),
            "preset": np.array(preset, dtype=bool),
            "start": np.array(start, dtype=float),
            "accel": np.array(accel, dtype=float),
            "velocity": np.array(velocity, dtype=float),
            "direction": np.array(direction, dtype=np.int64),
            "steps": np.array(steps, dtype=np.int64),
        }
        size = columns["leg"].shape
        for name, column in columns.items():
            if column.ndim != 1 or column.shape != size:
                raise ValueError("move table columns must be one-dimensional and of one length")
            column.setflags(write=False)
            object.__setattr__(self, name, column)

    @classmethod
    def of(cls, moves: Sequence[IndexerMove]) -> MoveTable:
        """The table of ``moves`` (any sequence of them; a table is returned as it is)."""
        if isinstance(moves, MoveTable):
            return moves
        if not moves:
            return cls([], [], [], [], [], [], [])
        # Columns by transposing the named tuples: one pass in C, not one per field.
        leg, mode, start, accel, velocity, direction, steps = zip(*moves, strict=True)
        preset = [m == "MN" for m in mode]
        return cls(leg, preset, start, accel, velocity, direction, [d or 0 for d in steps])

    @classmethod
    def concatenate(cls, tables: Sequence[MoveTable]) -> MoveTable:
        """One table of ``tables``' moves, in their order."""
        if not tables:
            return cls.of(())
        columns = zip(*map(_columns, tables), strict=True)
        return cls(*(np.concatenate(column) for column in columns))

    def take(self, rows: NDArray[np.int64] | NDArray[np.bool_] | slice) -> MoveTable:
        """The rows ``rows`` selects (indices, a mask or a slice), in that order."""
        return MoveTable(*(column[rows] for column in _columns(self)))

    def of_leg(self, leg: int) -> MoveTable:
        """Leg ``leg``'s moves, in this table's order."""
        return self.take(self.leg == leg)

    def in_start_order(self) -> MoveTable:
        """The moves by start time, legs in order within one start (a stable sort)."""
        return self.take(np.lexsort((self.leg, self.start)))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("a move table is immutable")

    def __len__(self) -> int:
        return int(self.leg.size)

    @overload
    def __getitem__(self, index: int) -> IndexerMove: ...

    @overload
    def __getitem__(self, index: slice) -> MoveTable: ...

    def __getitem__(self, index: int | slice) -> IndexerMove | MoveTable:
        if isinstance(index, slice):
            return self.take(index)
        preset = bool(self.preset[index])
        return IndexerMove(
            int(self.leg[index]),
            "MN" if preset else "MC",
            float(self.start[index]),
            float(self.accel[index]),
            float(self.velocity[index]),
            int(self.direction[index]),
            int(self.steps[index]) if preset else None,
        )

    def __iter__(self) -> Iterator[IndexerMove]:
        preset = self.preset.tolist()
        modes = ["MN" if p else "MC" for p in preset]
        steps = [d if p else None for d, p in zip(self.steps.tolist(), preset, strict=True)]
        columns = (self.start, self.accel, self.velocity, self.direction)
        return map(IndexerMove, self.leg.tolist(), modes, *(c.tolist() for c in columns), steps)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, MoveTable):
            return NotImplemented
        return all(map(np.array_equal, _columns(self), _columns(other)))

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return f"MoveTable({len(self)} moves)"

    def __reduce__(self) -> tuple[type[MoveTable], tuple[Any, ...]]:
        return MoveTable, _columns(self)


def _columns(table: MoveTable) -> tuple[NDArray[Any], ...]:
    """A table's columns in its constructor's order."""
    return (
        table.leg,
        table.preset,
        table.start,
        table.accel,
        table.velocity,
        table.direction,
        table.steps,
    )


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
    path_start: the plan time at which the path's t = 0 falls. Plan time 0 is when the worker
    starts sending; the first set-up commands go out before the first G, and a unit acts on a G
    when its delimiter arrives (``nbytes`` character times after ``due``), so the motion, and
    the path, begin a little after 0. The desired gripper pose at plan time t is
    ``path.sample(t - path_start)``.
    """

    planner: str
    params: dict[str, Any]
    path: dict[str, Any]
    indexer: IndexerConfig
    start_lengths: tuple[float, ...]
    moves: MoveTable
    commands: CommandStream
    final_steps: tuple[int, ...]
    summary: PlanSummary
    path_start: float = 0.0
    _legs: tuple[MoveTable, ...] = field(init=False, repr=False, compare=False)
    _tracks: tuple[LegTrack, ...] | None = field(
        init=False, repr=False, compare=False, default=None
    )

    def __post_init__(self) -> None:
        moves = MoveTable.of(self.moves)
        object.__setattr__(self, "moves", moves)
        object.__setattr__(self, "commands", CommandStream.of(self.commands))
        object.__setattr__(self, "_legs", tuple(moves.of_leg(leg) for leg in range(1, 7)))

    @property
    def tracks(self) -> tuple[LegTrack, ...]:
        """The six legs' motion tables (built once, on first use)."""
        if self._tracks is None:
            spr = self.indexer.steps_per_rev
            tracks = tuple(LegTrack.from_moves(m, spr) for m in self._legs)
            object.__setattr__(self, "_tracks", tracks)
            return tracks
        return self._tracks

    def with_tracks(self, tracks: tuple[LegTrack, ...]) -> Plan:
        """This plan with its motion tables already built (a planner that made them for the
        summary hands them over instead of rebuilding them). Returns ``self``."""
        if len(tracks) != 6:
            raise ValueError("a plan has six leg tracks")
        object.__setattr__(self, "_tracks", tracks)
        return self

    @property
    def duration(self) -> float:
        return self.summary.duration_s

    def leg_moves(self, leg: int) -> MoveTable:
        return self._legs[leg - 1]

    def leg_track(self, leg: int) -> LegTrack:
        """Leg ``leg``'s motion as a table of constant-acceleration pieces."""
        return self.tracks[leg - 1]

    def leg_steps(self, t: ArrayLike) -> FloatArray:
        """Exact (continuous) displacement in steps from the start, per leg: (N, 6)."""
        times = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.zeros((times.size, 6))
        tracks = self.tracks
        for leg in range(6):
            out[:, leg] = tracks[leg].evaluate(times)[0]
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
        tracks = self.tracks
        for leg in range(6):
            out[:, leg] = tracks[leg].evaluate(times)[1] / spr
        return out


@dataclass(frozen=True)
class LegTrack:
    """One leg's motion as constant-acceleration pieces (SPEC §6), in steps and seconds.

    Piece k runs from ``start[k]`` with position ``position[k]`` (steps from the plan's start),
    velocity ``velocity[k]`` (steps/s) and acceleration ``accel[k]`` (steps/s²) until the next
    piece starts; before the first piece the leg is at rest at 0. An MN move is three pieces
    (accelerate, cruise, decelerate: :class:`~stewart_core.motion.PresetProfile`) and a rest
    piece at exactly its distance; an MC move is a ramp and a hold
    (:class:`~stewart_core.motion.RampProfile`), the hold cut short by the next move. When a
    motion comes back to rest the leg stands on a whole step: the steps that motion took,
    :func:`~stewart_core.motion.whole_steps` of its continuous travel (as the emulator counts).
    """

    start: FloatArray
    position: FloatArray
    velocity: FloatArray
    accel: FloatArray

    @classmethod
    def from_moves(cls, moves: Sequence[IndexerMove], steps_per_rev: int) -> LegTrack:
        """The pieces of one leg's moves, in start order (SPEC §6).

        MN moves start from rest and run their trapezoid; an MC move ramps from the speed the leg
        has at its start to its own signed velocity. Within a move, later moves take over at
        their start time.
        """
        moves_table = MoveTable.of(moves)
        rows: list[tuple[float, float, float, float]] = []
        spr = float(steps_per_rev)
        base = speed = anchor = 0.0  # anchor: whole steps where the motion from rest began
        count = len(moves_table)
        head = int(np.argmax(moves_table.preset)) if moves_table.preset.any() else count
        fast = None
        if head:
            following = float(moves_table.start[head]) if head < count else None
            run = _continuous_run(moves_table[:head], following, spr)
            if run is None:
                head = 0
            else:
                fast, base, speed, anchor = run
        ends = moves_table.start[head + 1 :].tolist() + ([math.inf] if head < count else [])
        for move, end in zip(moves_table[head:], ends, strict=True):
            if move.mode == "MN":
                # PresetProfile's trapezoid (triangle when V is not reached), in steps.
                steps = move.steps or 0
                d = abs(steps) / spr
                accel = move.accel
                vp = min(move.velocity, math.sqrt(accel * d))
                ta = vp / accel
                tc = max(d / vp - ta, 0.0) if vp > 0 else 0.0
                duration = 2.0 * ta + tc
                if end < move.start + duration - 1e-12:
                    raise ValueError(
                        f"leg {move.leg}: move at t = {move.start:.4f} s is cut off by the next one"
                    )
                sign = 1.0 if steps >= 0 else -1.0
                a, v = accel * spr, vp * spr
                s0 = move.start
                rows.append((s0, base, 0.0, sign * a))
                if v > 0.0:
                    rows.append((s0 + ta, base + sign * 0.5 * a * ta * ta, sign * v, 0.0))
                    rows.append(
                        (
                            s0 + ta + tc,
                            base + sign * (0.5 * a * ta * ta + v * tc),
                            sign * v,
                            -sign * a,
                        )
                    )
                base += steps
                rows.append((s0 + duration, base, 0.0, 0.0))
                speed = 0.0
                anchor = base
            else:
                # RampProfile: from the current speed to the move's signed V at A, then hold.
                target = move.direction * move.velocity * spr
                if speed == 0.0:
                    anchor = base
                change = target - speed
                tau = abs(change) / (move.accel * spr) if move.accel > 0 else 0.0
                a = math.copysign(move.accel * spr, change) if tau > 0 else 0.0
                rows.append((move.start, base, speed, a))
                span = end - move.start
                # A ramp that ends on the next G (to rounding) has ended: its speed is exact.
                if tau <= span + RAMP_EPS:
                    tau = min(tau, span)
                    held = base + speed * tau + 0.5 * a * tau * tau
                    if target == 0.0:
                        # Back at rest, the motor stands on the last whole step it took.
                        held = anchor + float(whole_steps(held - anchor))
                        anchor = held
                    rows.append((move.start + tau, held, target, 0.0))
                    if math.isfinite(end):
                        base = held + target * (span - tau)
                    speed = target
                else:
                    base += speed * span + 0.5 * a * span * span
                    speed += a * span
        if not rows and fast is None:
            rows.append((0.0, 0.0, 0.0, 0.0))
        table = np.array(rows, dtype=float).reshape(-1, 4)
        if fast is not None:
            table = np.concatenate([fast, table])
        return cls(table[:, 0].copy(), table[:, 1].copy(), table[:, 2].copy(), table[:, 3].copy())

    def evaluate(self, t: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Position (steps) and velocity (steps/s) at times t."""
        times = np.asarray(t, dtype=float)
        k = np.searchsorted(self.start, times, side="right") - 1
        before = k < 0
        k = np.maximum(k, 0)
        dt = np.where(before, 0.0, times - self.start[k])
        v0, a = self.velocity[k], self.accel[k]
        position = np.where(before, 0.0, self.position[k] + dt * (v0 + 0.5 * a * dt))
        velocity = np.where(before, 0.0, v0 + a * dt)
        return position, velocity

    @property
    def final_position(self) -> float:
        """Steps at the end (the last piece must be at rest for this to be the end)."""
        return float(self.position[-1])


def _continuous_run(
    moves: MoveTable, following: float | None, spr: float
) -> tuple[FloatArray, float, float, float] | None:
    """The pieces of a leading run of MC moves (from rest at 0), vectorised.

    The same rules as the loop of :meth:`LegTrack.from_moves` — a ramp and a hold per move, a
    return to rest put on the whole steps that motion took — for the thousands of segments a
    continuous-mode plan has. ``following``: the start of the move after the run (None: the
    run ends the plan). Returns the (2M, 4) table and the state after the run (position,
    speed, anchor), or None when a ramp is cut short by the next G (the loop handles that).
    """
    n = len(moves)
    start = moves.start
    target = moves.direction * moves.velocity * spr
    accel = moves.accel * spr
    end = np.append(start[1:], math.inf if following is None else following)
    speed = np.concatenate([[0.0], target[:-1]])
    change = target - speed
    tau = np.abs(change) / np.where(accel > 0, accel, np.inf)
    span = end - start
    if (tau > span + RAMP_EPS).any():
        return None
    tau = np.minimum(tau, span)
    a = np.where(tau > 0, np.copysign(accel, change), 0.0)
    ramp = speed * tau + 0.5 * a * tau * tau
    finite = np.isfinite(span)
    hold = np.where(finite, target * (np.where(finite, span, 0.0) - tau), 0.0)
    at_go = np.concatenate([[0.0], np.cumsum(ramp + hold)[:-1]])
    held = at_go + ramp
    # Returns to rest: each one shifts everything after it onto a whole step.
    base_shift = np.zeros(n)
    held_shift = np.zeros(n)
    rests = np.nonzero(speed == 0.0)[0]
    offset, previous, anchor = 0.0, 0, 0.0
    for k in np.nonzero(target == 0.0)[0]:
        base_shift[previous : k + 1] = offset
        held_shift[previous:k] = offset
        began = rests[np.searchsorted(rests, k, side="right") - 1]
        anchor = at_go[began] + offset
        unsnapped = held[k] + offset
        snapped = anchor + float(whole_steps(unsnapped - anchor))
        offset += snapped - unsnapped
        held_shift[k] = offset
        anchor = snapped
        previous = int(k) + 1
    base_shift[previous:] = offset
    held_shift[previous:] = offset
    table = np.empty((2 * n, 4))
    table[0::2, 0] = start
    table[0::2, 1] = at_go + base_shift
    table[0::2, 2] = speed
    table[0::2, 3] = a
    table[1::2, 0] = start + tau
    table[1::2, 1] = held + held_shift
    table[1::2, 2] = target
    table[1::2, 3] = 0.0
    last_speed = float(target[-1])
    position = float(held[-1] + held_shift[-1] + hold[-1])
    if last_speed != 0.0:
        anchor = float(at_go[rests[-1]] + base_shift[rests[-1]])
    return table, position, last_speed, anchor
