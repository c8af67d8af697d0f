"""Checks a plan must pass before anything moves (SPEC §1, §6; PROTOCOL.md).

:func:`validate` refuses a plan with a :class:`~stewart_core.errors.WorkspaceError` that names
the leg, the time, the value and the limit ("leg 3 reaches 34.21 in at t = 4.10 s; stroke max
34.00 in"). It checks, in this order:

1. **commands** — every A and V on the indexer's grid and in its range, D within its range;
2. **speed and acceleration** — every move's A and peak V within the configured limits (exact:
   each move's profile is known in closed form);
3. **sequencing** — a normal-mode move starts from rest and is not cut off; a continuous-mode
   ramp ends before the next G (a G that came earlier would wait in the buffer); no leg changes
   direction while it moves (H acts only from rest); every leg ends at rest on its target in
   whole steps;
4. **line time** — every set-up command fits between its earliest send time and its due time,
   and every G can go out exactly on time, at the baud with the poll reserve kept free;
5. **motion**, sampled at ≥ 100 Hz over the quantized leg motion (and at every piece boundary
   for the stroke): stroke, forward kinematics converging, joint cone at both ends.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import WorkspaceError
from .geometry import PlatformGeometry
from .indexer import DISTANCE_LIMIT, on_grid
from .kinematics import check_limits
from .line import LineModel, line_free_times
from .motion import PresetProfile, whole_steps
from .plan import IndexerMove, MoveTable, Plan
from .simulate import MIN_RATE_HZ, Simulation, simulate

#: Slack for comparing times and limits computed in floating point.
TIME_EPS = 1e-9
VALUE_EPS = 1e-9


@dataclass(frozen=True)
class ValidationReport:
    """What an accepted plan was checked against."""

    samples: int
    rate_hz: float
    line_slack_s: float
    baud: int
    reserve: float


def _refuse(
    message: str, *, leg: int | None, limit: str, value: float, bound: float, time: float
) -> WorkspaceError:
    return WorkspaceError(message, leg=leg, limit=limit, value=value, bound=bound, time=time)


def check_commands(plan: Plan, unit: str = "in") -> None:
    """Values every move sends: on the grid, in the indexer's ranges, within the limits."""
    ix = plan.indexer
    table = plan.moves
    suspect = np.zeros(table.start.shape, dtype=bool)
    for values, (low, high), stop_ok in (
        (table.accel, ix.accel_range, False),
        (table.velocity, ix.velocity_range, True),
    ):
        suspect |= ~np.isfinite(values) | ~on_grid(values, ix.decimals)
        outside = (values < low - VALUE_EPS) | (values > high + VALUE_EPS)
        if stop_ok:
            outside &= ~((values == 0.0) & ~table.preset)
        suspect |= outside
    suspect |= table.preset & (np.abs(table.steps) > DISTANCE_LIMIT)
    peak = np.where(
        table.preset,
        np.minimum(table.velocity, np.sqrt(table.accel * np.abs(table.steps) / ix.steps_per_rev)),
        table.velocity,
    )
    suspect |= peak > ix.max_velocity + VALUE_EPS
    suspect |= table.accel > ix.max_acceleration + VALUE_EPS
    for index in np.nonzero(suspect)[0]:
        _check_move(plan, plan.moves[int(index)], unit)


def _check_move(plan: Plan, move: IndexerMove, unit: str) -> None:
    """The scalar form of :func:`check_commands` for one move: raises with the reason."""
    ix = plan.indexer
    t = move.start
    for letter, value, (low, high) in (
        ("A", move.accel, ix.accel_range),
        ("V", move.velocity, ix.velocity_range),
    ):
        stop = letter == "V" and move.mode == "MC" and value == 0.0
        if not math.isfinite(value) or not on_grid(value, ix.decimals):
            raise _refuse(
                f"leg {move.leg}: {letter} {value!r} at t = {t:.2f} s is not on the indexer's "
                f"{ix.resolution:g} grid",
                leg=move.leg,
                limit="resolution",
                value=value,
                bound=ix.resolution,
                time=t,
            )
        if not stop and not low - VALUE_EPS <= value <= high + VALUE_EPS:
            raise _refuse(
                f"leg {move.leg}: {letter} {value:.2f} at t = {t:.2f} s is outside the "
                f"indexer's range {low:g}–{high:g}",
                leg=move.leg,
                limit=f"{letter.lower()}_range",
                value=value,
                bound=low if value < low else high,
                time=t,
            )
    steps = move.steps or 0
    if move.mode == "MN" and abs(steps) > DISTANCE_LIMIT:
        raise _refuse(
            f"leg {move.leg}: D {steps} at t = {t:.2f} s is outside ±{DISTANCE_LIMIT}",
            leg=move.leg,
            limit="d_range",
            value=float(steps),
            bound=DISTANCE_LIMIT,
            time=t,
        )
    peak = move.velocity
    if move.mode == "MN":
        peak = min(move.velocity, math.sqrt(move.accel * abs(steps) / ix.steps_per_rev))
    if peak > ix.max_velocity + VALUE_EPS:
        raise _refuse(
            f"leg {move.leg} runs at {peak:.2f} rev/s ({peak * ix.lead:.3f} {unit}/s) "
            f"at t = {t:.2f} s; speed max {ix.max_velocity:.2f} rev/s",
            leg=move.leg,
            limit="speed",
            value=peak,
            bound=ix.max_velocity,
            time=t,
        )
    if move.accel > ix.max_acceleration + VALUE_EPS and _accelerates(plan, move):
        raise _refuse(
            f"leg {move.leg} accelerates at {move.accel:.2f} rev/s² "
            f"({move.accel * ix.lead:.3f} {unit}/s²) at t = {t:.2f} s; "
            f"acceleration max {ix.max_acceleration:.2f} rev/s²",
            leg=move.leg,
            limit="acceleration",
            value=move.accel,
            bound=ix.max_acceleration,
            time=t,
        )


def _accelerates(plan: Plan, move: IndexerMove) -> bool:
    """Whether ``move`` changes speed at all (an MC G with an unchanged V does not)."""
    if move.mode == "MN":
        return (move.steps or 0) != 0
    track = plan.leg_track(move.leg)
    k = int(np.searchsorted(track.start, move.start, side="right")) - 1
    return bool(np.any(track.accel[max(k - 1, 0) : k + 2] != 0.0))


def check_sequence(plan: Plan) -> None:
    """Moves in an order the indexers can run: rest before MN, ramps done, no reversal in motion.

    Vectorised per leg: the leg's speed just before each G, and when the indexer's buffer
    moves on after it (a preset move's end, a continuous ramp's end).
    """
    spr = plan.indexer.steps_per_rev
    for leg in range(1, 7):
        moves = plan.leg_moves(leg)
        track = plan.leg_track(leg)
        if moves:
            v = track.evaluate(moves.start - 1e-12)[1] / spr
            moving = np.abs(v) > 1e-9
            bad = moves.preset & moving
            bad |= ~moves.preset & (moves.velocity > 0) & moving & (v * moves.direction < 0)
            d = np.abs(moves.steps) / spr
            peak = np.minimum(moves.velocity, np.sqrt(moves.accel * d))
            safe_peak = np.where(peak > 0, peak, 1.0)
            preset_time = np.where(peak > 0, peak / moves.accel + d / safe_peak, 0.0)
            ramp_time = np.abs(moves.direction * moves.velocity - v) / moves.accel
            busy = moves.start + np.where(moves.preset, preset_time, ramp_time)
            bad[:-1] |= moves.start[1:] < busy[:-1] - TIME_EPS
            for index in np.nonzero(bad)[0]:
                _check_step(moves, int(index), float(v[index]), spr)
        _check_end(plan, leg)


def _check_step(moves: MoveTable, index: int, v: float, spr: int) -> None:
    """The scalar form of :func:`check_sequence` for one move: raises with the reason."""
    move = moves[index]
    leg, t = move.leg, move.start
    if move.mode == "MN" and abs(v) > 1e-9:
        raise _refuse(
            f"leg {leg} starts a normal-mode move at t = {t:.2f} s while moving at "
            f"{v:.2f} rev/s; a preset move starts from rest",
            leg=leg,
            limit="at_rest",
            value=v,
            bound=0.0,
            time=t,
        )
    if move.mode == "MC" and move.velocity > 0 and abs(v) > 1e-9 and v * move.direction < 0:
        raise _refuse(
            f"leg {leg} reverses at t = {t:.2f} s while moving at {abs(v):.2f} rev/s; "
            "H takes effect only from rest",
            leg=leg,
            limit="direction",
            value=v,
            bound=0.0,
            time=t,
        )
    if index + 1 < len(moves):
        following = moves[index + 1].start
        busy = _busy_until(move, v, spr)
        if following < busy - TIME_EPS:
            raise _refuse(
                f"leg {leg}: the move at t = {t:.2f} s needs until t = {busy:.3f} s but "
                f"the next G comes at t = {following:.3f} s",
                leg=leg,
                limit="cutoff",
                value=following,
                bound=busy,
                time=t,
            )


def _check_end(plan: Plan, leg: int) -> None:
    """Leg ``leg`` ends at rest, on its target in whole steps."""
    spr = plan.indexer.steps_per_rev
    track = plan.leg_track(leg)
    _, end_speed = track.evaluate(np.array([plan.duration + 1.0]))
    if abs(float(end_speed[0])) > 1e-6:
        raise _refuse(
            f"leg {leg} is still moving at the end of the plan (t = {plan.duration:.2f} s)",
            leg=leg,
            limit="at_rest",
            value=float(end_speed[0]) / spr,
            bound=0.0,
            time=plan.duration,
        )
    reached = int(whole_steps(track.final_position))
    target = plan.final_steps[leg - 1]
    if reached != target:
        raise _refuse(
            f"leg {leg} ends {reached - target:+d} steps from its target ({target:+d} steps)",
            leg=leg,
            limit="final_steps",
            value=float(reached),
            bound=float(target),
            time=plan.duration,
        )


def _busy_until(move: IndexerMove, v0: float, spr: int) -> float:
    """When the indexer's buffer moves on after ``move``'s G: the end of a preset move, the end
    of a continuous-mode ramp."""
    if move.mode == "MN":
        return (
            move.start + PresetProfile((move.steps or 0) / spr, move.accel, move.velocity).duration
        )
    target = move.direction * move.velocity
    return move.start + (abs(target - v0) / move.accel if move.accel > 0 else 0.0)


def check_line(plan: Plan, line: LineModel) -> float:
    """Replay the stream on the line as the worker sends it; returns the smallest slack (s).

    Set-ups go in order, each no earlier than its ``after`` and completely by its ``due``; each
    G goes exactly at its due time, so the line must be free then. Times count the reserve.

    While nothing is late the line's cursor follows c_k = max(c_{k−1}, r_k) + cost_k with r_k
    the command's earliest start (``after``, or ``due`` for a G): :func:`line_free_times`.
    The first late command is refused.
    """
    commands = plan.commands
    if not commands:
        return math.inf
    cost = commands.nbytes * line.send_time(1)
    due, go = commands.due, commands.go
    cursor = line_free_times(np.where(go, due, commands.after), cost)
    previous = np.concatenate([[0.0], cursor[:-1]])
    late = np.where(go, previous - due, cursor - due)
    bad = np.nonzero(late > TIME_EPS)[0]
    if bad.size:
        k = int(bad[0])
        gos = np.nonzero(go[:k])[0]
        window = float(cursor[gos[-1]]) if gos.size else 0.0
        done = float(previous[k] if go[k] else cursor[k])
        _line_refusal(plan, line, float(due[k]), done - window, float(due[k]) - window)
    return float(-late.max())


def _line_refusal(plan: Plan, line: LineModel, due: float, needed: float, free: float) -> None:
    t = due - plan.path_start
    raise _refuse(
        f"the commands due by t = {due:.3f} s (path t = {t:.2f} s) need {needed * 1e3:.1f} ms of "
        f"line time; {max(free, 0.0) * 1e3:.1f} ms are free at {line.baud} baud "
        f"({line.reserve:.0%} kept for position polls)",
        leg=None,
        limit="line_time",
        value=needed,
        bound=max(free, 0.0),
        time=due,
    )


def check_motion(plan: Plan, geometry: PlatformGeometry, simulation: Simulation) -> None:
    """Stroke (samples and every piece boundary), FK convergence and joint cone (samples)."""
    unit = geometry.unit
    for leg in range(1, 7):
        track = plan.leg_track(leg)
        lengths = plan.start_lengths[leg - 1] + track.position * plan.indexer.step_length
        _stroke(leg, lengths, track.start, geometry, unit)
    for leg in range(1, 7):
        _stroke(leg, simulation.lengths[:, leg - 1], simulation.times, geometry, unit)
    failed = np.nonzero(~simulation.converged)[0]
    if failed.size:
        n = int(failed[0])
        t = float(simulation.times[n])
        legs = ", ".join(f"{v:.3f}" for v in simulation.lengths[n])
        raise _refuse(
            f"forward kinematics does not converge at t = {t:.2f} s (legs {legs} {unit}): "
            "the pose is singular or out of reach",
            leg=None,
            limit="fk",
            value=t,
            bound=0.0,
            time=t,
        )
    report = check_limits(geometry, simulation.payload)
    for which, angles in (("base", report.base_cone_deg), ("payload", report.payload_cone_deg)):
        over = angles > geometry.joint_cone_deg + VALUE_EPS
        if over.any():
            n, k = (int(i) for i in np.argwhere(over)[0])
            t = float(simulation.times[n])
            raise _refuse(
                f"leg {k + 1} tilts {angles[n, k]:.2f}° at its {which} joint at t = {t:.2f} s; "
                f"joint cone {geometry.joint_cone_deg:.2f}°",
                leg=k + 1,
                limit=f"joint_cone_{which}",
                value=float(angles[n, k]),
                bound=geometry.joint_cone_deg,
                time=t,
            )


def _stroke(
    leg: int, lengths: np.ndarray, times: np.ndarray, geometry: PlatformGeometry, unit: str
) -> None:
    for name, bad, bound in (
        ("max", lengths > geometry.leg_max + VALUE_EPS, geometry.leg_max),
        ("min", lengths < geometry.leg_min - VALUE_EPS, geometry.leg_min),
    ):
        if bad.any():
            n = int(np.argmax(bad))
            t, value = float(times[n]), float(lengths[n])
            raise _refuse(
                f"leg {leg} reaches {value:.2f} {unit} at t = {t:.2f} s; stroke {name} "
                f"{bound:.2f} {unit}",
                leg=leg,
                limit=f"stroke_{name}",
                value=value,
                bound=bound,
                time=t,
            )


def validate(
    plan: Plan,
    geometry: PlatformGeometry,
    *,
    line: LineModel | None = None,
    rate_hz: float = MIN_RATE_HZ,
    simulation: Simulation | None = None,
) -> ValidationReport:
    """Every check of this module; raises WorkspaceError on the first one that fails.

    ``simulation`` (from :func:`~stewart_core.simulate.simulate` at ≥ 100 Hz) saves sampling
    the motion and running FK a second time. ``line`` defaults to the plan's baud with the
    default poll reserve.
    """
    line = line or LineModel(plan.summary.baud)
    if simulation is None:
        simulation = simulate(plan, geometry, rate_hz)
    span = float(simulation.times[-1] - simulation.times[0]) if simulation.times.size else 0.0
    rate = (simulation.times.size - 1) / span if span > 0 else math.inf
    if rate < min(rate_hz, MIN_RATE_HZ) - 1e-6:
        raise ValueError(f"the simulation samples at {rate:.1f} Hz; validation needs ≥ 100 Hz")
    check_commands(plan, geometry.unit)
    check_sequence(plan)
    slack = check_line(plan, line)
    check_motion(plan, geometry, simulation)
    return ValidationReport(
        samples=int(simulation.times.size),
        rate_hz=float(rate),
        line_slack_s=float(slack),
        baud=line.baud,
        reserve=line.reserve,
    )
