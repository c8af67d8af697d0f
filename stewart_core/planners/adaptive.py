"""The adaptive planner — ours, beyond the report: continuous mode sized to an error tolerance.

Same indexers, same command language (MC, A, V, H, G), but instead of Algorithm 3's uniform
segments and ramp-then-hold:

1. **Timing.** The path keeps its own duration between its knots (corners, waypoints), but each
   piece starts and ends at rest with a speed ramp of ``ramp_s`` (constant path acceleration,
   cruise scaled so the piece still takes its duration). A sharp corner cannot be
   turned at speed by legs that must stop before they reverse; stopping on it keeps the gripper
   on the path and costs only timing.
2. **Leg motion.** The warped path is sampled densely (``sample_s``), its payload poses (eq 35)
   turned into leg lengths (eq 16); leg velocities and their third derivative come from the
   samples.
3. **Segments.** Knots go at the pieces' ends, at every leg's reversal (its speed crosses zero
   there, so it is at rest exactly when H must change), and in between at a spacing h with
   h³·|l'''|/12 ≤ the leg tolerance (the error of a linear velocity ramp across a segment). The
   leg tolerance is the path ``tolerance`` divided by √6 times the largest gain from leg
   errors to gripper position along the path (IK Jacobian), so six legs each within it keep
   the gripper within the path tolerance. No segment is shorter than its commands' line
   time at the baud (with the poll reserve); when the stream does not fit, the spacing grows.
4. **Values.** Each segment ramps every leg from its actual speed toward the path's velocity at
   the segment's end and lands it on the segment's end target: for each of a few V on the grid
   near the ideal one, the ramp time τ = 2(V·h − Δ)/(V − v₀) that covers Δ exactly gives A; the
   pair whose motion is closest to the path at the segment's middle and end wins. Aiming at the
   path's own velocity (not at 2Δ/h − v₀) is what keeps V from oscillating segment to segment;
   landing at absolute targets carries every rounding into the next segment.
5. **Stream.** Only what changed is sent (an unchanged V needs neither V nor A), in the
   shortest valid form (``1V.5``), one broadcast G per segment; the plan ends with the same
   whole-step landing as Algorithm 3.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..geometry import PlatformGeometry
from ..indexer import IndexerConfig, format_number
from ..kinematics import gripper_to_payload, inverse_kinematics
from ..line import LineModel
from ..paths import GripperPath
from ..plan import Plan
from .base import (
    LEGS,
    CommandStyle,
    LegTargets,
    PlannerParams,
    StreamBuilder,
    assemble,
    bounded,
)
from .continuous import LegState, advance, land

NAME = "adaptive"

FloatArray = NDArray[np.float64]

#: Characters one segment's commands take in the worst common case: A and V for six legs in the
#: shortest form (``1A12.3 1V4.56``) and the G. The first estimate of the shortest segment.
SEGMENT_BYTES = 6 * 14 + 2
#: How many times a plan whose stream does not fit is planned again with longer segments.
LINE_RETRIES = 8


@dataclass(frozen=True)
class Params(PlannerParams):
    """The adaptive planner's choices.

    tolerance: path error to stay under, in the geometry's unit (default 1e-4 in).
    ramp_s: time each piece (between corners) takes to reach its speed from rest, and to stop.
    max_segment_s: longest segment. sample_s: spacing of the dense leg samples.
    """

    planner = NAME
    tolerance: float = bounded(1e-4, above=0.0, maxval=1.0)
    ramp_s: float = bounded(0.25, above=0.0, maxval=60.0)
    max_segment_s: float = bounded(0.5, above=0.0, maxval=60.0)
    sample_s: float = bounded(0.002, minval=1e-4, maxval=0.1)


# -- timing ------------------------------------------------------------------------------------


def warp(t: FloatArray, duration: float, ramp: float) -> FloatArray:
    """Path time at real time ``t`` within a piece: rest to rest, still ``duration`` long.

    Path speed ds/dt rises linearly from 0 to c over the ramp time r, holds c, and falls
    linearly to 0; c = D / (D − r) keeps the piece's duration. Constant path acceleration
    makes each leg's velocity nearly linear in time on a ramp — what an MC ramp is — and the
    ramps' ends become knots, so the kinks fall on segment boundaries.
    """
    r = ramp_time(duration, ramp)
    c = duration / (duration - r)
    head = 0.5 * c * t * t / r
    left = duration - t
    tail = duration - 0.5 * c * left * left / r
    middle = c * (t - 0.5 * r)
    result: FloatArray = np.where(t < r, head, np.where(t > duration - r, tail, middle))
    return result


def ramp_time(duration: float, ramp: float) -> float:
    """The ramp time of a piece: ``ramp``, at most a third of the piece."""
    return min(ramp, duration / 3.0)


@dataclass(frozen=True)
class DenseMotion:
    """The warped path's leg motion on a fine grid: steps (N, 6) and steps/s (N, 6)."""

    times: FloatArray
    path_times: FloatArray
    steps: FloatArray
    velocity: FloatArray
    jerk: FloatArray
    pieces: FloatArray


def dense_motion(
    path: GripperPath, geometry: PlatformGeometry, indexer: IndexerConfig, params: Params
) -> tuple[DenseMotion, tuple[float, ...]]:
    """Sample the warped path's legs; returns the motion and the start lengths."""
    knots = path.knots()
    times_parts: list[FloatArray] = []
    warped_parts: list[FloatArray] = []
    for a, b in itertools.pairwise(knots):
        count = max(math.ceil((b - a) / params.sample_s), 8)
        local = np.linspace(0.0, b - a, count + 1)
        if times_parts:
            local = local[1:]
        times_parts.append(a + local)
        warped_parts.append(a + warp(local, b - a, params.ramp_s))
    times = np.concatenate(times_parts)
    warped = np.concatenate(warped_parts)
    lengths = inverse_kinematics(geometry, gripper_to_payload(geometry, path.sample(warped)))
    start = lengths[0].copy()
    steps = (lengths - start) / indexer.step_length
    velocity = np.gradient(steps, times, axis=0, edge_order=2)
    second = np.gradient(velocity, times, axis=0, edge_order=2)
    jerk = np.abs(np.gradient(second, times, axis=0, edge_order=2)).max(axis=1)
    motion = DenseMotion(times, warped, steps, velocity, jerk, knots)
    return motion, tuple(float(v) for v in start)


def leg_gain(path: GripperPath, geometry: PlatformGeometry, count: int = 9) -> float:
    """Largest gripper-position change per unit leg change along the path (‖(J⁻¹)₁:₃‖₂).

    J = ∂l/∂(gripper pose) by central differences of eq 35 + eq 16 at ``count`` path points.
    """
    poses = path.sample(np.linspace(0.0, path.duration, count))
    h = 1e-6
    gain = 1.0
    for pose in poses:
        shifted = np.repeat(pose[None, :], 12, axis=0)
        for k in range(6):
            shifted[2 * k, k] += h
            shifted[2 * k + 1, k] -= h
        lengths = inverse_kinematics(geometry, gripper_to_payload(geometry, shifted))
        jac = ((lengths[0::2] - lengths[1::2]) / (2 * h)).T
        try:
            inverse = np.linalg.inv(jac)
        except np.linalg.LinAlgError:
            continue
        gain = max(gain, float(np.linalg.norm(inverse[:3], 2)))
    return gain


# -- knots -------------------------------------------------------------------------------------


def reversal_times(motion: DenseMotion, shortest: float) -> list[tuple[float, tuple[int, ...]]]:
    """Where legs reverse: (time, legs) for each zero crossing of a leg's path velocity.

    Crossings within ``shortest`` of a piece's end are left out (every leg is at rest there
    anyway); crossings closer together than ``shortest`` share one knot, at their mean.
    """
    v = motion.velocity
    t = motion.times
    found: list[tuple[float, int]] = []
    for leg in LEGS:
        s = v[:, leg - 1]
        for k in np.nonzero(s[:-1] * s[1:] < 0)[0]:
            t0 = float(t[k] - s[k] * (t[k + 1] - t[k]) / (s[k + 1] - s[k]))
            if np.min(np.abs(motion.pieces - t0)) > shortest:
                found.append((t0, leg))
    found.sort()
    groups: list[list[tuple[float, int]]] = []
    for item in found:
        if groups and item[0] - groups[-1][-1][0] < shortest:
            groups[-1].append(item)
        else:
            groups.append([item])
    return [
        (float(np.mean([time for time, _ in group])), tuple(sorted({leg for _, leg in group})))
        for group in groups
    ]


# -- values ------------------------------------------------------------------------------------

#: Where in a segment the predicted motion is compared with the path (fractions of it).
CHECK_POINTS = np.array([0.25, 0.5, 0.75, 1.0])
#: V candidates around the path's velocity at the segment's end, in grid steps; two more
#: (:func:`choose`) catch up with the target when the leg is off it. Each is tried with three
#: ramp times: the one that lands exactly on the end target, the whole segment, and the one the
#: A the unit already holds gives (which costs no A command).
V_OFFSETS = np.array([0.0, -1.0, 1.0, -2.0, 2.0])
RAMP_KIND = np.repeat([0, 1, 2], V_OFFSETS.size + 2)
#: Weight of the end-speed error (times the segment's duration) against the predicted miss.
VELOCITY_WEIGHT = 0.25
#: The same when the line is short: any candidate that keeps the A wins.
FRUGAL_PENALTY = 1e9
#: Cost, in steps of predicted miss, of sending an A the unit does not already hold.
A_PENALTY = 1e-3


@dataclass(frozen=True)
class Choices:
    """Six legs' values for one segment: V (rev/s, magnitude), A (rev/s²), direction, and the
    predicted largest distance from the path's leg motion over the segment (steps)."""

    velocity: FloatArray
    accel: FloatArray
    direction: NDArray[np.int64]
    miss: FloatArray
    coasting_miss: FloatArray

    def coast(self, leg: int, speed: float, accel: float, spr: int) -> Choices:
        """These choices with leg ``leg`` (1–6) left as it is: same V, same A, no command."""
        k = leg - 1
        velocity, accel_, direction, miss = (
            self.velocity.copy(),
            self.accel.copy(),
            self.direction.copy(),
            self.miss.copy(),
        )
        velocity[k], accel_[k], miss[k] = abs(speed) / spr, accel, self.coasting_miss[k]
        direction[k] = 1 if speed >= 0 else -1
        return Choices(velocity, accel_, direction, miss, self.coasting_miss)


def choose(
    position: FloatArray,
    speed: FloatArray,
    held: FloatArray,
    wanted: FloatArray,
    ideal: FloatArray,
    rest: NDArray[np.bool_],
    duration: float,
    indexer: IndexerConfig,
    a_penalty: float = A_PENALTY,
) -> Choices:
    """The grid V and A that keep each leg closest to the path over one segment (step 4).

    Vectorised over legs (6) × candidates (:data:`V_OFFSETS`). ``position``/``speed``: the
    legs' state (steps, steps/s); ``held``: the A each unit holds (NaN unknown); ``wanted``
    (4, 6): the path's leg positions at :data:`CHECK_POINTS`; ``ideal``: its leg velocity at the
    end; ``rest``: legs that must end the segment stopped; ``a_penalty``: how much predicted
    miss (steps) an A command is worth saving.
    """
    spr = indexer.steps_per_rev
    grid = indexer.resolution * spr
    res, dec = indexer.resolution, indexer.decimals
    p0, v0 = position[:, None], speed[:, None]
    delta = wanted[-1] - position
    # Catching up: the V that covers Δ at once, and the one a ramp over the whole segment needs.
    catch = np.stack([delta / duration, 2.0 * delta / duration - speed], axis=1)
    near = np.round(ideal / grid)[:, None] + V_OFFSETS
    v = np.tile(np.concatenate([near, np.round(catch / grid)], axis=1) * grid, 3)
    v = np.where(rest[:, None], 0.0, v)
    valid = (v * v0 >= 0) & (np.abs(v) <= indexer.max_velocity * spr + 1e-9)
    valid &= (v0 != 0) | (v * ideal[:, None] >= 0)
    change = v - v0
    size = np.abs(change)
    moving = size > 0
    landing = 2.0 * (v * duration - delta[:, None]) / np.where(moving, change, 1.0)
    known = np.where(np.isnan(held), indexer.max_acceleration, held)[:, None] * spr
    tau = np.where(RAMP_KIND == 0, landing, np.where(RAMP_KIND == 1, duration, size / known))
    tau = np.minimum(
        np.maximum(tau, np.maximum(size / (indexer.max_acceleration * spr), 1e-3 * duration)),
        duration,
    )
    accel = np.maximum(np.round(size / tau / spr, dec), res)
    accel = np.where(size > accel * spr * duration, accel + res, accel)
    accel = np.minimum(accel, indexer.max_acceleration)
    accel = np.where(moving, accel, np.where(np.isnan(held), res, held)[:, None])
    tau = size / (accel * spr)
    # A ramp must end within its segment: the next G would wait in the buffer for it.
    valid &= tau <= duration * (1.0 + 1e-9)
    a = np.sign(change) * accel * spr
    s = CHECK_POINTS * duration
    ramp = np.minimum(s, tau[..., None])
    x = p0[..., None] + v0[..., None] * ramp + 0.5 * a[..., None] * ramp * ramp
    x += v[..., None] * (s - ramp)
    miss = np.abs(x - wanted.T[:, None, :]).max(axis=2)
    # Leaving with the wrong speed costs the next segment about |V − v*|·h/2: counting it keeps
    # a correction from overshooting (what makes V oscillate), and one character less on the
    # line is worth a tiny miss (prefer the A the unit holds).
    cost = miss + VELOCITY_WEIGHT * np.abs(v - ideal[:, None]) * duration
    cost = np.where(valid, cost + np.where(accel == held[:, None], 0.0, a_penalty), np.inf)
    k = cost.argmin(axis=1)
    legs = np.arange(6)
    chosen_v, chosen_a, chosen_miss = v[legs, k], accel[legs, k], miss[legs, k]
    stuck = ~valid[legs, k]
    if stuck.any():
        # No candidate keeps the direction: stop (the next segment starts from rest).
        stop = np.minimum(
            np.round(np.abs(speed) / duration / spr + res, dec), indexer.max_acceleration
        )
        chosen_v = np.where(stuck, 0.0, chosen_v)
        chosen_a = np.where(stuck, stop, chosen_a)
        chosen_miss = np.where(stuck, np.inf, chosen_miss)
    direction = np.where(chosen_v > 0, 1, np.where(chosen_v < 0, -1, np.where(speed >= 0, 1, -1)))
    coasting = np.abs(position[:, None] + speed[:, None] * s - wanted.T).max(axis=1)
    return Choices(
        np.abs(chosen_v) / spr, chosen_a, direction.astype(np.int64), chosen_miss, coasting
    )


# -- the planner -------------------------------------------------------------------------------


def plan(
    path: GripperPath,
    geometry: PlatformGeometry,
    indexer: IndexerConfig,
    params: Params | None = None,
    *,
    line: LineModel | None = None,
) -> Plan:
    """Continuous-mode plan of ``path`` within ``params.tolerance`` where the line allows."""
    params = params or Params()
    line = line or LineModel()
    motion, start = dense_motion(path, geometry, indexer, params)
    # ‖δx‖ ≤ gain·‖δl‖₂ ≤ gain·√6·max|δl_i|: the per-leg bound that keeps the path error.
    tolerance = params.tolerance / (leg_gain(path, geometry) * math.sqrt(6.0)) / indexer.step_length
    shortest = line.send_time(SEGMENT_BYTES)
    built = None
    for attempt in range(LINE_RETRIES + 1):
        built = _build(motion, start, indexer, line, params, tolerance, shortest)
        if built[0].late_count == 0 or attempt == LINE_RETRIES:
            break
        shortest *= 1.15
    assert built is not None
    builder, targets = built
    segments = len(targets.times) - 1
    return assemble(NAME, params, path, indexer, line, targets, builder.finish(), segments)


def _hard_knots(
    motion: DenseMotion, params: Params, shortest: float
) -> list[tuple[float, tuple[int, ...]]]:
    """Knots every segmentation keeps: piece ends (all legs at rest), ramp ends, reversals."""
    found: dict[float, set[int]] = {}
    for k in motion.pieces:
        found.setdefault(float(k), set()).update(LEGS)
    for a, b in itertools.pairwise(motion.pieces):
        r = ramp_time(float(b - a), params.ramp_s)
        found.setdefault(float(a + r), set())
        found.setdefault(float(b - r), set())
    for time, legs in reversal_times(motion, shortest):
        found.setdefault(time, set()).update(legs)
    knots = sorted(found.items())
    # A ramp's end only helps; one closer than ``shortest`` to another knot would make a
    # segment too short for the line.
    kept = [
        (time, legs)
        for time, legs in knots
        if legs or all(abs(time - other) >= shortest for other, o in knots if o)
    ]
    return [(time, tuple(sorted(legs))) for time, legs in kept]


def _fit(h: float, remaining: float, floor: float) -> float:
    """A step of at least ``floor`` toward a hard knot ``remaining`` away. Within a few steps
    of the knot the rest is cut in equal parts (no short tail; a leg that must stop at the knot
    gets a whole segment to slow down in)."""
    h = max(h, floor)
    if h >= remaining - 1e-9:
        return remaining
    count = max(1, math.floor(remaining / h))
    return remaining / count if count <= 3 else h


#: Characters allowed for the next segment's commands beyond A and V for every leg at this
#: segment's values, when sizing a segment to carry them (an H, a longer number).
BYTE_MARGIN = 4


def _build(
    motion: DenseMotion,
    start: tuple[float, ...],
    indexer: IndexerConfig,
    line: LineModel,
    params: Params,
    tolerance: float,
    shortest: float,
) -> tuple[StreamBuilder, LegTargets]:
    """Segment the motion with an error-controlled step (like an ODE solver's), build the stream.

    From each knot, try the step h; if the predicted miss exceeds the leg tolerance, shrink h
    and try again; after a step, grow h toward what the miss says the tolerance allows. A
    segment is never shorter than ``shortest`` nor than the line time of its own commands
    the next segment's commands are expected to need (they go out during it: A and V for every
    leg at this segment's values, plus :data:`BYTE_MARGIN`). A segment whose
    commands do not fit in the one before is chosen again sparing A commands. Steps end on
    every hard knot, where the legs concerned must be at rest.
    """
    t = motion.times
    table = np.hstack([motion.steps, motion.velocity])
    final = np.rint(motion.steps[-1])
    hard = _hard_knots(motion, params, shortest)
    longest = max(params.max_segment_s, shortest)
    builder = StreamBuilder(indexer, line, CommandStyle(shortest=True, only_changed=True))
    spr = indexer.steps_per_rev
    go_time = line.send_time(2)
    states = {leg: LegState() for leg in LEGS}
    position, speed = np.zeros(6), np.zeros(6)
    held = np.full(6, np.nan)
    knots = [0.0]
    clock, step, previous = 0.0, shortest, math.inf

    def attempt(
        h: float, stop: bool, resting: tuple[int, ...], last: bool, penalty: float
    ) -> tuple[Choices, int]:
        rest = np.array([stop and leg in resting for leg in LEGS])
        rows = _interp_rows(clock + CHECK_POINTS * h, t, table)
        wanted, ideal = rows[:, :6], rows[-1, 6:]
        if last:
            wanted[-1] = final
        choice = choose(position, speed, held, wanted, ideal, rest, h, indexer, penalty)
        nbytes = 2 + sum(
            builder.setup_bytes(
                leg,
                "MC",
                float(choice.accel[leg - 1]),
                float(choice.velocity[leg - 1]),
                int(choice.direction[leg - 1]),
            )
            for leg in LEGS
        )
        return choice, nbytes

    def next_bytes(choice: Choices) -> int:
        """What the next segment's commands may take: A and V for every leg, and the G."""
        total = 2 + BYTE_MARGIN
        for k in range(6):
            a = format_number(float(choice.accel[k]), indexer.decimals, shortest=True)
            v = format_number(float(choice.velocity[k]), indexer.decimals, shortest=True)
            total += len(a) + len(v) + 6
        return total

    for end, resting in hard[1:]:
        last = end == hard[-1][0]
        while clock < end - 1e-9:
            remaining = end - clock
            floor = shortest
            h = _fit(step, remaining, floor)
            for _ in range(12):
                stop = h >= remaining - 1e-9
                choice, nbytes = attempt(h, stop, resting, last and stop, A_PENALTY)
                # The first segment's set-ups (modes, directions) go out before the motion.
                need = line.send_time(next_bytes(choice)) if knots[1:] else shortest
                if h < need * 0.9999 and not stop:
                    floor = max(floor, need)
                    h = _fit(h, remaining, floor)
                    continue
                worst = float(np.max(choice.miss))
                if worst <= tolerance or h <= floor * 1.0001 or (stop and h < 2 * floor):
                    break
                h = _fit(h * max(0.5, 0.9 * (tolerance / worst) ** (1 / 3)), remaining, floor)
            else:
                # Out of tries: the values must be those of the step actually taken.
                stop = h >= remaining - 1e-9
                choice, nbytes = attempt(h, stop, resting, last and stop, A_PENALTY)
            if line.send_time(nbytes) > previous - go_time:
                # This segment's commands go out during the one before: spare the A commands,
                # then, if that is not enough, leave the legs that lose least as they are.
                choice, nbytes = attempt(h, stop, resting, last and stop, FRUGAL_PENALTY)
                order = np.argsort(choice.coasting_miss)
                for k in order:
                    if line.send_time(nbytes) <= previous - go_time:
                        break
                    leg = int(k) + 1
                    if (stop and leg in resting) or np.isnan(held[k]):
                        continue
                    saved = builder.setup_bytes(
                        leg,
                        "MC",
                        float(choice.accel[k]),
                        float(choice.velocity[k]),
                        int(choice.direction[k]),
                    )
                    choice = choice.coast(leg, float(speed[k]), float(held[k]), spr)
                    nbytes -= saved
            for leg in LEGS:
                k = leg - 1
                builder.prepare(
                    leg,
                    "MC",
                    float(choice.accel[k]),
                    float(choice.velocity[k]),
                    direction=int(choice.direction[k]),
                    hint=clock,
                )
            builder.go(LEGS, clock, strict=True)
            for leg in LEGS:
                k = leg - 1
                move = builder.current_move(leg)
                state = states[leg]
                advance(state, move.direction * move.velocity * spr, move.accel * spr, h)
                position[k], speed[k], held[k] = state.position, state.speed, move.accel
            clock += h
            previous = h
            knots.append(clock)
            worst = float(np.max(choice.miss))
            grow = 2.0 if worst <= 0 else min(2.0, 0.9 * (tolerance / worst) ** (1 / 3))
            step = min(max(h * grow, shortest), longest)
    times = np.array(knots)
    steps = _interp_rows(times, t, motion.steps)
    steps[-1] = final
    targets = LegTargets(times, start, steps)
    land(builder, states, targets.final_steps, clock, indexer)
    return builder, targets


def _interp_rows(x: FloatArray, xp: FloatArray, table: FloatArray) -> FloatArray:
    """Linear interpolation of every column of ``table`` (N, C) at ``x`` (clamped): (len(x), C)."""
    i = np.minimum(np.maximum(np.searchsorted(xp, x, side="right"), 1), len(xp) - 1)
    w = np.minimum(np.maximum((x - xp[i - 1]) / (xp[i] - xp[i - 1]), 0.0), 1.0)[:, None]
    result: FloatArray = table[i - 1] * (1.0 - w) + table[i] * w
    return result
