"""What every planner shares: parameters, leg targets, the command stream, the finished Plan.

A planner module (in the manner of Klipper's ``klippy/kinematics/*.py``) defines ``NAME``, a
frozen ``Params`` dataclass built on :class:`PlannerParams`, and
``plan(path, geometry, indexer, params, *, line=None) -> Plan``. It computes leg targets by IK
(:func:`leg_targets`), decides each leg's moves, and hands every set-up and every G to a
:class:`StreamBuilder`, which writes the command text, times it on the line and records the
quantized :class:`~stewart_core.plan.IndexerMove` each G starts — so the commands and the moves
the simulation replays cannot disagree.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any, ClassVar, Self

import numpy as np
from numpy.typing import NDArray

from ..config import check_bounds, dataclass_kwargs
from ..errors import ConfigError
from ..geometry import PlatformGeometry
from ..indexer import IndexerConfig, command, format_distance, format_number
from ..kinematics import inverse_kinematics
from ..line import LineModel, line_free_times
from ..paths import GripperPath, payload_poses
from ..plan import (
    CommandStream,
    IndexerMove,
    LegTrack,
    Mode,
    MoveTable,
    Plan,
    PlanSummary,
)

FloatArray = NDArray[np.float64]

#: Legs 1–6, the unit addresses.
LEGS = (1, 2, 3, 4, 5, 6)

#: Window over which the summary's peak line utilization is measured, seconds.
UTILIZATION_WINDOW_S = 1.0

#: Slack before the first G beyond the line time its set-ups take, seconds: the lead-in is
#: sent back to back while the host is busiest (starting the run), so a few milliseconds of
#: scheduling delay there must not make the first G late.
LEAD_IN_MARGIN_S = 0.02


# -- parameters --------------------------------------------------------------------------------


def bounded(default: Any, **bounds: Any) -> Any:
    """A parameter field with its bounds stated where it is declared (``minval=2``...).

    ``choices=(...)`` for strings; ``above``/``below``/``minval``/``maxval`` for numbers.
    """
    return field(default=default, metadata=bounds)


@dataclass(frozen=True)
class PlannerParams:
    """Base of every planner's parameters: validated on construction, read from JSON.

    JSON form ``{"name": "arbitrary", "n": 100, "rho": 0.1}``; unknown fields, wrong types and
    out-of-range values raise :class:`~stewart_core.errors.ConfigError` naming the field.
    """

    planner: ClassVar[str] = ""

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            name = f"planner.{self.planner}.{f.name}"
            if value is None:
                continue
            choices = f.metadata.get("choices")
            if choices is not None:
                if value not in choices:
                    raise ConfigError(f"{name} = {value!r} must be one of {list(choices)}")
                continue
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"{name} = {value!r} must be a number")
            if f.type in ("int", "int | None") and not isinstance(value, int):
                raise ConfigError(f"{name} = {value!r} must be an integer")
            bounds = {
                k: f.metadata[k] for k in ("above", "below", "minval", "maxval") if k in f.metadata
            }
            check_bounds(name, value, **bounds)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any] | None) -> Self:
        """Parameters from their JSON form (``name`` is allowed and ignored here)."""
        kwargs = dataclass_kwargs(f"planner.{cls.planner}", cls, data or {}, ignore=("name",))
        return cls(**kwargs)

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.planner, **{f.name: getattr(self, f.name) for f in fields(self)}}


# -- targets -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class LegTargets:
    """Leg targets at path times: ``steps`` (N, 6) continuous steps from ``start_lengths``."""

    times: FloatArray
    start_lengths: tuple[float, ...]
    steps: FloatArray

    @property
    def final_steps(self) -> tuple[int, ...]:
        """The net displacement each leg must make, in whole steps (rounded once, here)."""
        return tuple(int(v) for v in np.rint(self.steps[-1]))


def leg_targets(
    path: GripperPath,
    geometry: PlatformGeometry,
    indexer: IndexerConfig,
    times: FloatArray,
) -> LegTargets:
    """IK (eq 16) of the payload poses (eq 35) at ``times``, as steps from the start pose."""
    lengths = inverse_kinematics(geometry, payload_poses(geometry, path, times))
    start = inverse_kinematics(geometry, payload_poses(geometry, path, [0.0]))[0]
    steps = (lengths - start) / indexer.step_length
    return LegTargets(times, tuple(float(v) for v in start), steps)


# -- the command stream ------------------------------------------------------------------------


@dataclass(frozen=True)
class CommandStyle:
    """How set-up commands are written.

    ``shortest``: ``12.5``/``.5`` instead of ``12.50``/``0.50``. ``only_changed``: skip an A,
    V or D a unit already holds (the report's planners send every value of every move).
    """

    shortest: bool = False
    only_changed: bool = False


@dataclass
class _Unit:
    """What one indexer holds once the set-ups sent so far are processed (None = unknown)."""

    mode: Mode | None = None
    accel: float | None = None
    velocity: float | None = None
    steps: int | None = None
    direction: int | None = None
    last_go_due: float = 0.0


@dataclass(frozen=True)
class Stream:
    """A finished stream: moves, commands, the send start of each command, path offset."""

    moves: MoveTable
    commands: CommandStream
    sent: FloatArray
    path_start: float
    late: tuple[tuple[float, float], ...]


class StreamBuilder:
    """Writes set-ups and Gs, schedules them on the line and records the moves they start.

    Times given to :meth:`go` are **path times**; the builder fixes the offset to plan time at
    the first G (once the first set-ups are on the line, and :data:`LEAD_IN_MARGIN_S` later).
    A G is sent exactly at its due time
    and acts when its delimiter arrives, ``nbytes`` character times later: that instant is the
    move's ``start``. Set-ups wait in a queue per leg; before each G the builder sends the ones
    that G needs, and any others that fit in the time left before it (earliest first), so a
    later G does not have to wait for them. Line time counts the poll reserve
    (:meth:`LineModel.send_time`).
    """

    def __init__(
        self, indexer: IndexerConfig, line: LineModel, style: CommandStyle | None = None
    ) -> None:
        self.indexer = indexer
        self.line = line
        self.style = style or CommandStyle()
        self.units = {leg: _Unit() for leg in LEGS}
        # Set-ups waiting for their leg's next G: (text, earliest send time).
        self._queue: dict[int, list[tuple[str, float]]] = {leg: [] for leg in LEGS}
        self._hint: dict[int, float] = {}
        # Set-ups sent whose G has not gone yet (indices into the stream lists).
        self._open: dict[int, list[int]] = {leg: [] for leg in LEGS}
        # The stream so far, one entry per command, in send order.
        self._text: list[str] = []
        self._after: list[float] = []
        self._sent_at: list[float] = []
        self._due: list[float] = []
        self._is_go: list[bool] = []
        # Moves in stream order: tables of the ones written so far, then the latest singly.
        self._move_tables: list[MoveTable] = []
        self._moves: list[IndexerMove] = []
        self._current: dict[int, IndexerMove] = {}
        self._late: list[tuple[float, float]] = []
        self.cursor = 0.0
        self.offset: float | None = None
        self._numbers: dict[float, str] = {}
        self._per_char = line.send_time(1)

    # -- set-ups --------------------------------------------------------------------------------

    def _number(self, value: float) -> str:
        text = self._numbers.get(value)
        if text is None:
            text = format_number(value, self.indexer.decimals, shortest=self.style.shortest)
            self._numbers[value] = text
        return text

    def prepare(
        self,
        leg: int,
        mode: Mode,
        accel: float,
        velocity: float,
        *,
        direction: int = 1,
        steps: int | None = None,
        hint: float | None = None,
    ) -> None:
        """Queue the set-ups that make ``leg``'s next G run this move (values quantized).

        MN: ``steps`` signed (its sign is the direction). MC: ``direction`` ±1 sent as H when
        it differs from the unit's. ``hint``: path time of the G that will use them (orders
        the early sending).
        """
        # The values the unit will hold are the ones the text carries.
        decimals = self.indexer.decimals
        accel, velocity = round(accel, decimals), round(velocity, decimals)
        unit = self.units[leg]
        texts = self._texts(unit, leg, mode, accel, velocity, direction, steps)
        after = unit.last_go_due
        self._queue[leg].extend((text, after) for text in texts)
        if hint is not None:
            self._hint[leg] = hint

    def setup_bytes(
        self, leg: int, mode: Mode, accel: float, velocity: float, direction: int = 1
    ) -> int:
        """Characters :meth:`prepare` would queue for these values (nothing is changed)."""
        decimals = self.indexer.decimals
        accel, velocity = round(accel, decimals), round(velocity, decimals)
        unit = replace(self.units[leg])
        return sum(len(t) + 1 for t in self._texts(unit, leg, mode, accel, velocity, direction))

    def _texts(
        self,
        unit: _Unit,
        leg: int,
        mode: Mode,
        accel: float,
        velocity: float,
        direction: int,
        steps: int | None = None,
    ) -> list[str]:
        """The set-up texts for one move, updating ``unit`` to what it will hold after them."""
        texts: list[str] = []
        every = not self.style.only_changed
        if unit.mode != mode:
            texts.append(command(leg, mode))
            unit.mode = mode
        ramps = True
        if mode == "MC":
            turning = velocity > 0 and unit.direction != direction
            if turning:
                texts.append(command(leg, "H", "+" if direction > 0 else "-"))
                unit.direction = direction
            # An MC G with the V (and direction) the unit already runs ramps for no time.
            ramps = turning or velocity != unit.velocity
        if unit.accel is None or (unit.accel != accel and ramps) or every:
            texts.append(f"{leg}A{self._number(accel)}")
            unit.accel = accel
        if every or unit.velocity != velocity:
            texts.append(f"{leg}V{self._number(velocity)}")
            unit.velocity = velocity
        if mode == "MN":
            if steps is None:
                raise ValueError("an MN move needs its distance in steps")
            if every or unit.steps != steps:
                texts.append(command(leg, "D", format_distance(steps)))
                unit.steps = steps
        return texts

    def _record(self, text: str, after: float, sent: float, due: float, go: bool) -> None:
        """One command onto the stream, the line busy with it from ``sent``."""
        self._text.append(text)
        self._after.append(after)
        self._sent_at.append(sent)
        self._due.append(due)
        self._is_go.append(go)
        self.cursor = max(self.cursor, sent) + (len(text) + 1) * self._per_char

    def _send(self, leg: int, text: str, after: float) -> None:
        self._open[leg].append(len(self._text))
        self._record(text, after, self.cursor if self.cursor > after else after, math.nan, False)

    def _send_queued(self, legs: Sequence[int], deadline: float | None) -> None:
        """Send ``legs``' queued set-ups; first, others that fit before ``deadline``."""
        queue = self._queue
        others = [leg for leg in LEGS if queue[leg] and leg not in legs]
        if deadline is not None and others:
            per_char = self._per_char
            needed = sum(len(t) + 1 for leg in legs for t, _ in queue[leg]) * per_char
            spare = deadline - self.cursor - needed
            for leg in sorted(others, key=lambda leg: self._hint.get(leg, 0.0)):
                cost = sum(len(t) + 1 for t, _ in queue[leg]) * per_char
                if cost > spare:
                    break
                spare -= cost
                for text, after in queue[leg]:
                    self._send(leg, text, after)
                queue[leg] = []
        for leg in legs:
            for text, after in queue[leg]:
                self._send(leg, text, after)
            queue[leg] = []

    # -- go ---------------------------------------------------------------------------------------

    def go(self, legs: Sequence[int], at: float, *, strict: bool = True) -> dict[int, float]:
        """Start ``legs`` at path time ``at``: one broadcast G for all six, else one G each.

        ``strict``: the G goes at its time even if the line is not free (the plan is then late
        and validation refuses it: continuous-mode timing cannot slip). Otherwise the G waits
        for the line and the move starts later (normal mode: the delay is part of the plan).
        Returns each started leg's move start in path time.
        """
        order = tuple(sorted(set(legs)))
        groups: list[tuple[int | None, tuple[int, ...]]] = (
            [(None, LEGS)] if order == LEGS else [(leg, (leg,)) for leg in order]
        )
        starts: dict[int, float] = {}
        for address, started in groups:
            text = command(address, "G")
            wire = self.line.wire_time(len(text) + 1)
            if self.offset is None:
                self._send_queued(LEGS, None)
                due = self.cursor + LEAD_IN_MARGIN_S
                self.offset = due + wire - at
            else:
                desired = at + self.offset - wire
                self._send_queued(started, desired)
                if self.cursor > desired + 1e-9:
                    if strict:
                        self._late.append((desired, self.cursor - desired))
                    else:
                        desired = self.cursor
                due = desired
            due = float(due)
            dues = self._due
            for leg in started:
                for index in self._open[leg]:
                    dues[index] = due
                self._open[leg] = []
            self._record(text, due, due, due, True)
            start = float(due + wire)
            for leg in started:
                unit = self.units[leg]
                unit.last_go_due = due
                move = self._move(leg, unit, start)
                self._moves.append(move)
                self._current[leg] = move
                starts[leg] = start - self.offset
                if unit.mode == "MN":
                    # D's sign set the direction: what H holds now is not ours to assume.
                    unit.direction = None
        return starts

    def continuous_segments(
        self,
        at: Sequence[float],
        accel: FloatArray,
        velocity: FloatArray,
        direction: NDArray[np.int64],
    ) -> None:
        """Continuous-mode segments for all six legs: row j's set-ups, then a G at ``at[j]``.

        ``accel``, ``velocity``, ``direction``: (n, 6), columns legs 1–6, A and V on the
        indexer's grid, direction ±1. The same stream and moves as :meth:`prepare` for each
        leg and ``go(LEGS, at[j])`` for each row, written as columns: Algorithm 3 has
        thousands of segments and over 100,000 commands.
        """
        times = list(at)
        if times and (self.offset is None or any(self._queue.values())):
            # The first G sets the plan's time offset: it takes the general path.
            for leg in LEGS:
                self.prepare(
                    leg,
                    "MC",
                    float(accel[0, leg - 1]),
                    float(velocity[0, leg - 1]),
                    direction=int(direction[0, leg - 1]),
                    hint=times[0],
                )
            self.go(LEGS, times[0], strict=True)
            times, accel, velocity, direction = times[1:], accel[1:], velocity[1:], direction[1:]
        if not times or self.offset is None:
            return
        n = len(times)
        go_text = command(None, "G")
        wire = self.line.wire_time(len(go_text) + 1)
        due = np.asarray(times, dtype=float) + self.offset - wire
        start = due + wire
        # Per row: each leg's slots for MC, H, A and V, then the G; a mask says which are sent.
        width = 4 * len(LEGS) + 1
        texts = np.empty((n, width), dtype=object)
        sends = np.zeros((n, width), dtype=bool)
        after = np.empty((n, width))
        after[0] = 0.0
        after[1:] = due[:-1, None]  # a set-up waits for the G that uses the values it replaces
        after[:, -1] = due
        texts[:, -1] = go_text
        sends[:, -1] = True
        every = not self.style.only_changed
        accel_held = np.empty((n, len(LEGS)))
        direction_held = np.empty((n, len(LEGS)), dtype=np.int64)
        for c, leg in enumerate(LEGS):
            unit = self.units[leg]
            a, v, d = accel[:, c], velocity[:, c], np.asarray(direction[:, c], dtype=np.int64)
            slot = 4 * c
            after[0, slot : slot + 4] = unit.last_go_due
            if unit.mode != "MC":
                texts[0, slot] = command(leg, "MC")
                sends[0, slot] = True
            # H where a running V's direction is not the one the unit holds (0: none yet).
            moving = v > 0
            last = np.maximum.accumulate(np.where(moving, np.arange(n), -1))
            held = np.where(last >= 0, d[np.maximum(last, 0)], unit.direction or 0)
            turning = moving & (np.concatenate([[unit.direction or 0], held[:-1]]) != d)
            texts[:, slot + 1] = np.where(d > 0, command(leg, "H", "+"), command(leg, "H", "-"))
            sends[:, slot + 1] = turning
            previous = np.concatenate(
                [[np.nan if unit.velocity is None else unit.velocity], v[:-1]]
            )
            changed = v != previous
            if every:
                sends_a, held_a = np.ones(n, dtype=bool), a
            else:
                sends_a, held_a = _accel_sends(unit.accel, a, turning | changed)
            texts[:, slot + 2] = self._value_texts(leg, "A", a)
            sends[:, slot + 2] = sends_a
            texts[:, slot + 3] = self._value_texts(leg, "V", v)
            sends[:, slot + 3] = changed | every
            accel_held[:, c] = held_a
            direction_held[:, c] = np.where(held != 0, held, 1)
            unit.mode = "MC"
            unit.accel, unit.velocity = float(held_a[-1]), float(v[-1])
            unit.direction = int(held[-1]) or unit.direction
            unit.last_go_due = float(due[-1])
            self._current[leg] = IndexerMove(
                leg, "MC", float(start[-1]), unit.accel, unit.velocity, int(direction_held[-1, c])
            )
        # The moves row by row, legs 1–6 in each: the order go() records them in.
        self._move_tables += [
            MoveTable.of(self._moves),
            MoveTable(
                np.tile(LEGS, n),
                np.zeros(n * len(LEGS), dtype=bool),
                np.repeat(start, len(LEGS)),
                accel_held.ravel(),
                velocity.ravel(),
                direction_held.ravel(),
                np.zeros(n * len(LEGS), dtype=np.int64),
            ),
        ]
        self._moves = []
        mask = sends.ravel()
        text = texts.ravel()[mask].tolist()
        after_sent = after.ravel()[mask]
        go = np.zeros((n, width), dtype=bool)
        go[:, -1] = True
        is_go = go.ravel()[mask]
        due_sent = np.repeat(due, sends.sum(axis=1))
        # Each command goes once the line is free and its ``after`` has come.
        length = (np.fromiter(map(len, text), np.int64, len(text)) + 1) * self._per_char
        free = line_free_times(after_sent, length, self.cursor)
        before = np.concatenate([[self.cursor], free[:-1]])
        late = is_go & (before > due_sent + 1e-9)
        self._late.extend(
            zip(due_sent[late].tolist(), (before - due_sent)[late].tolist(), strict=True)
        )
        self.cursor = float(free[-1])
        self._text.extend(text)
        self._after.extend(after_sent.tolist())
        self._sent_at.extend(np.where(is_go, due_sent, free - length).tolist())
        self._due.extend(due_sent.tolist())
        self._is_go.extend(is_go.tolist())

    def _value_texts(self, leg: int, letter: str, values: FloatArray) -> NDArray[np.object_]:
        """``1A12.50``-style texts for an array of values, each distinct value formatted once."""
        unique, index = np.unique(values, return_inverse=True)
        texts = np.array([f"{leg}{letter}{self._number(float(u))}" for u in unique], dtype=object)
        return texts[index]

    def _move(self, leg: int, unit: _Unit, start: float) -> IndexerMove:
        if unit.mode is None or unit.accel is None or unit.velocity is None:
            raise ValueError(f"leg {leg}: G before its mode, A and V were set")
        if unit.mode == "MN":
            steps = unit.steps or 0
            direction = 1 if steps >= 0 else -1
            return IndexerMove(leg, "MN", start, unit.accel, unit.velocity, direction, steps)
        return IndexerMove(leg, "MC", start, unit.accel, unit.velocity, unit.direction or 1)

    @property
    def late_count(self) -> int:
        """How many strict Gs so far could not go out on time (the line was still busy)."""
        return len(self._late)

    def current_move(self, leg: int) -> IndexerMove:
        """The move ``leg``'s latest G started."""
        return self._current[leg]

    def finish(self) -> Stream:
        """The stream in send order. Set-ups left without a G are an error of the planner."""
        if any(self._queue[leg] for leg in LEGS):
            raise ValueError("set-up commands queued with no G to use them")
        return Stream(
            moves=MoveTable.concatenate([*self._move_tables, MoveTable.of(self._moves)]),
            commands=CommandStream(self._due, self._text, self._is_go, self._after),
            sent=np.array(self._sent_at),
            path_start=self.offset or 0.0,
            late=tuple(self._late),
        )


def _accel_sends(
    held: float | None, accel: FloatArray, ramps: NDArray[np.bool_]
) -> tuple[NDArray[np.bool_], FloatArray]:
    """Which A values an ``only_changed`` stream sends, and the A the unit holds after each.

    As :meth:`StreamBuilder._texts`: an A goes when the unit has none yet, or when it differs
    from the one held and the G ramps (an MC G that keeps its V and direction does not).
    """
    sends, holds = [], []
    for value, ramp in zip(accel.tolist(), ramps.tolist(), strict=True):
        send = held is None or (held != value and ramp)
        if send:
            held = value
        sends.append(send)
        holds.append(held)
    return np.array(sends, dtype=bool), np.array(holds, dtype=float)


# -- quantized values --------------------------------------------------------------------------


def grid_floor(indexer: IndexerConfig, value: float) -> float:
    """The largest A or V on the indexer's grid ≤ ``value``, at least one grid step."""
    step = indexer.resolution
    return round(max(math.floor(value / step + 1e-9), 1) * step, indexer.decimals)


def grid_nearest(indexer: IndexerConfig, value: float) -> float:
    """``value`` rounded to the indexer's grid, at least one grid step."""
    return max(indexer.quantize(value), indexer.resolution)


def grid_ceil(indexer: IndexerConfig, value: float) -> float:
    """The smallest A or V on the indexer's grid ≥ ``value``, at least one grid step."""
    step = indexer.resolution
    return round(max(math.ceil(value / step - 1e-9), 1) * step, indexer.decimals)


# -- the finished plan -------------------------------------------------------------------------


def line_utilization(stream: Stream, line: LineModel) -> float:
    """Peak share of the host → chain wire the commands occupy in any window of
    :data:`UTILIZATION_WINDOW_S` from the first G on (the lead-in burst before it is excluded:
    nothing moves yet)."""
    go = stream.commands.go
    if not go.any():
        return 0.0
    go_index = int(np.argmax(go))
    begin = stream.sent[go_index:]
    end = begin + stream.commands.nbytes[go_index:] * line.char_time
    busy = np.concatenate([[0.0], np.cumsum(end - begin)])
    window = UTILIZATION_WINDOW_S
    # Busy time in [s, s + W] for s at each command's start: whole commands by index, the last
    # one cut at the window's end.
    last = np.searchsorted(begin, begin + window, side="left")
    whole = busy[last - 1] - busy[np.arange(begin.size)]
    cut = np.minimum(end[last - 1], begin + window) - begin[last - 1]
    total = whole - (end[last - 1] - begin[last - 1]) + cut
    span = min(window, max(float(end[-1] - begin[0]), 1e-9))
    return float(min(total.max() / span, 1.0))


def assemble(
    planner: str,
    params: PlannerParams,
    path: GripperPath,
    indexer: IndexerConfig,
    line: LineModel,
    targets: LegTargets,
    stream: Stream,
    segments: int,
) -> Plan:
    """The Plan of a finished stream, with its summary figures (SPEC §7)."""
    spr = indexer.steps_per_rev
    tracks = tuple(LegTrack.from_moves(stream.moves.of_leg(leg), spr) for leg in LEGS)
    step = indexer.step_length
    leg_min, leg_max, peak_speed, peak_accel = [], [], [], []
    end = 0.0
    for track, start in zip(tracks, targets.start_lengths, strict=True):
        ends = np.append(track.start[1:], track.start[-1])
        end_v = track.velocity + track.accel * (ends - track.start)
        positions = start + track.position * step
        leg_min.append(float(positions.min()))
        leg_max.append(float(positions.max()))
        peak_speed.append(float(max(np.abs(track.velocity).max(), np.abs(end_v).max()) * step))
        peak_accel.append(float(np.abs(track.accel).max() * step))
        end = max(end, float(track.start[-1]))
    nbytes = stream.commands.nbytes
    ends = stream.commands.due + nbytes * line.char_time
    last_command = float(ends.max()) if ends.size else 0.0
    summary = PlanSummary(
        duration_s=max(end, last_command),
        segments=segments,
        leg_min=tuple(leg_min),
        leg_max=tuple(leg_max),
        peak_speed=tuple(peak_speed),
        peak_accel=tuple(peak_accel),
        total_bytes=int(nbytes.sum()),
        peak_line_utilization=line_utilization(stream, line),
        baud=line.baud,
    )
    plan = Plan(
        planner=planner,
        params=params.to_dict(),
        path=path.to_dict(),
        indexer=indexer,
        start_lengths=targets.start_lengths,
        moves=stream.moves.in_start_order(),
        commands=stream.commands,
        final_steps=targets.final_steps,
        summary=summary,
        path_start=stream.path_start,
    )
    return plan.with_tracks(tracks)
