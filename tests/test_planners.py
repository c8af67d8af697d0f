"""The planners (SPEC §7): the report's properties, exact totals, limits, the command stream.

Study-case figures are pinned in tests/test_planners_cases.py.
"""

from __future__ import annotations

import math
import pickle
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from stewart_core import PlatformGeometry, inverse_kinematics
from stewart_core.cases import CASES, evaluate
from stewart_core.errors import ConfigError, WorkspaceError
from stewart_core.indexer import IndexerConfig
from stewart_core.line import LineModel
from stewart_core.motion import PresetProfile, whole_steps
from stewart_core.paths import CirclePath, GripperPath, LinePath, PolylinePath, payload_poses
from stewart_core.plan import IndexerMove, MoveTable, Plan
from stewart_core.planners import PLANNERS, load_planner, make_plan, parse_params
from stewart_core.planners.base import LEGS, CommandStyle, StreamBuilder, leg_targets
from stewart_core.planners.gross import sections
from stewart_core.validate import validate

GEOMETRY = PlatformGeometry()
INDEXER = IndexerConfig()


# -- an independent reading of the command stream -----------------------------------------------


def interpret(plan: Plan) -> list[IndexerMove]:
    """The moves the indexers would start, read from the command text alone (PROTOCOL.md).

    Each unit keeps its mode, A, V, D and direction (H); a G starts every addressed unit (all six
    when unaddressed) with what it holds, when its delimiter arrives.
    """
    char = 10.0 / plan.summary.baud
    units: dict[int, dict[str, Any]] = {leg: {} for leg in range(1, 7)}
    moves: list[IndexerMove] = []
    for command in plan.commands:
        text = command.text
        address = int(text[0]) if text[0].isdigit() else None
        body = text[1:] if address is not None else text
        targets = [address] if address is not None else list(range(1, 7))
        letters = body[:2] if body[:2] in ("MN", "MC") else body[:1]
        value = body[len(letters) :]
        for leg in targets:
            unit = units[leg]
            if letters in ("MN", "MC"):
                unit["mode"] = letters
            elif letters == "A":
                unit["A"] = float(value)
            elif letters == "V":
                unit["V"] = float(value)
            elif letters == "D":
                unit["D"] = int(value)
            elif letters == "H":
                unit["H"] = 1 if value == "+" else -1
            elif letters == "G":
                assert command.go
                start = command.due + command.nbytes * char
                if unit["mode"] == "MN":
                    d = unit["D"]
                    moves.append(
                        IndexerMove(leg, "MN", start, unit["A"], unit["V"], 1 if d >= 0 else -1, d)
                    )
                    unit.pop("H", None)
                else:
                    moves.append(
                        IndexerMove(leg, "MC", start, unit["A"], unit["V"], unit.get("H", 1))
                    )
            else:
                raise AssertionError(f"unexpected command {text!r}")
    return moves


def _key(move: IndexerMove) -> tuple[Any, ...]:
    return (move.leg, move.mode, round(move.start, 9), move.accel, move.velocity, move.steps)


def check_stream(plan: Plan) -> None:
    read = sorted(map(_key, interpret(plan)))
    recorded = sorted(map(_key, plan.moves))
    assert read == recorded
    for move, again in zip(
        sorted(plan.moves, key=_key), sorted(interpret(plan), key=_key), strict=True
    ):
        if move.mode == "MC" and move.velocity > 0:
            assert move.direction == again.direction
    for command in plan.commands:
        assert command.after <= command.due + 1e-12
        assert command.nbytes == len(command.text) + 1


def check_accepted(plan: Plan, path: GripperPath) -> None:
    """What every accepted plan must satisfy, checked without the validator's code."""
    check_stream(plan)
    ix = plan.indexer
    end = inverse_kinematics(GEOMETRY, payload_poses(GEOMETRY, path, [path.duration]))[0]
    target = np.rint((end - np.array(plan.start_lengths)) / ix.step_length).astype(int)
    assert plan.final_steps == tuple(int(v) for v in target)
    for leg in range(1, 7):
        track = plan.leg_track(leg)
        assert int(whole_steps(track.final_position)) == plan.final_steps[leg - 1]
        assert track.velocity[-1] == 0.0 and track.accel[-1] == 0.0
    for move in plan.moves:
        assert move.accel <= ix.max_acceleration + 1e-9
        assert move.velocity <= ix.max_velocity + 1e-9
        assert round(move.accel * 100) == pytest.approx(move.accel * 100, abs=1e-6)
        assert round(move.velocity * 100) == pytest.approx(move.velocity * 100, abs=1e-6)
    t = np.linspace(0.0, plan.duration, 2000)
    speeds = np.abs(plan.leg_velocities(t))
    assert speeds.max() <= ix.max_velocity + 1e-9
    lengths = plan.leg_lengths(t)
    assert lengths.min() >= GEOMETRY.leg_min - 1e-9
    assert lengths.max() <= GEOMETRY.leg_max + 1e-9


# -- random paths -------------------------------------------------------------------------------

circles = st.builds(
    CirclePath,
    radius=st.floats(0.2, 2.0),
    duration_s=st.floats(5.0, 14.0),
    turns=st.sampled_from([1.0, -1.0, 0.5]),
    start_angle_deg=st.floats(-180.0, 180.0),
    center=st.tuples(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0)),
)
lines = st.builds(
    LinePath,
    start=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    end=st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    duration_s=st.floats(2.0, 8.0),
    z=st.floats(24.0, 28.0),
)
polylines = st.builds(
    lambda a, b, c, d: PolylinePath((a, b, c), d),
    st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    st.tuples(st.floats(-3.0, 3.0), st.floats(-3.0, 3.0)),
    st.tuples(st.floats(2.0, 6.0), st.floats(2.0, 6.0)),
)

PROPERTY_SETTINGS = settings(
    max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)


def _plan_and_check(path: GripperPath, planner: dict[str, Any], baud: int) -> Plan | None:
    line = LineModel(baud)
    plan = make_plan(path, GEOMETRY, INDEXER, planner, line=line)
    try:
        validate(plan, GEOMETRY, line=line)
    except WorkspaceError as exc:
        assert exc.limit is not None and exc.time is not None and str(exc)
        return None
    check_accepted(plan, path)
    return plan


@PROPERTY_SETTINGS
@given(path=lines | polylines)
def test_straight_line_property(path: GripperPath) -> None:
    _plan_and_check(path, {"name": "straight_line"}, 9600)


@PROPERTY_SETTINGS
@given(path=circles | lines)
def test_arbitrary_property(path: GripperPath) -> None:
    _plan_and_check(path, {"name": "arbitrary", "n": 30}, 38400)


@PROPERTY_SETTINGS
@given(path=circles | polylines)
def test_gross_property(path: GripperPath) -> None:
    _plan_and_check(path, {"name": "gross", "n": 40}, 9600)


@PROPERTY_SETTINGS
@given(path=circles | polylines)
def test_adaptive_property(path: GripperPath) -> None:
    plan = _plan_and_check(path, {"name": "adaptive", "tolerance": 5e-4}, 38400)
    assert plan is not None, "the adaptive planner should manage these gentle paths"


# -- Algorithm 2 ------------------------------------------------------------------------------


def test_algorithm_2_legs_share_ta_and_tc() -> None:
    plan = make_plan(CASES["triangle"].path, GEOMETRY, INDEXER, "straight_line")
    spr = INDEXER.steps_per_rev
    starts = sorted({m.start for m in plan.moves})
    assert len(starts) == 3
    for start in starts:
        side = [m for m in plan.moves if m.start == start]
        profiles = [PresetProfile((m.steps or 0) / spr, m.accel, m.velocity) for m in side]
        longest = max(profiles, key=lambda p: abs(p.distance))
        for move, profile in zip(side, profiles, strict=True):
            if move.velocity < 0.5:
                continue  # a 0.01 grid step is more than 2 % of a slow leg's V
            assert profile.accel_time == pytest.approx(longest.accel_time, rel=0.03)
            assert profile.cruise_time == pytest.approx(longest.cruise_time, rel=0.03)
            assert profile.cruise_time > 0  # a trapezoid, as Algorithm 2 asks
        # t_a / T is the default 0.2.
        assert longest.accel_time / longest.duration == pytest.approx(0.2, rel=0.03)


def test_algorithm_2_polyline_sides_start_from_rest_at_the_corners() -> None:
    plan = make_plan(CASES["triangle"].path, GEOMETRY, INDEXER, "straight_line")
    starts = sorted({m.start for m in plan.moves})
    corners = np.array([0.0, 8.17, 17.89]) + plan.path_start
    np.testing.assert_allclose(starts, corners, atol=0.05)
    v = plan.leg_velocities(np.array(starts) - 1e-9)
    assert np.abs(v).max() < 1e-6


def test_algorithm_2_limits_timing() -> None:
    path = LinePath(start=(0, 0), end=(2, 0), duration_s=10.0)
    plan = make_plan(path, GEOMETRY, INDEXER, {"name": "straight_line", "timing": "limits"})
    validate(plan, GEOMETRY)
    fastest = max(plan.moves, key=lambda m: abs(m.steps or 0))
    assert fastest.accel == INDEXER.max_acceleration
    assert plan.duration < 2.0  # as fast as the limits allow, not the path's 10 s


def test_straight_line_refuses_curves() -> None:
    with pytest.raises(ConfigError, match="straight sides"):
        make_plan(CASES["circle"].path, GEOMETRY, INDEXER, "straight_line")


# -- Algorithm 4 ------------------------------------------------------------------------------


@pytest.mark.parametrize("timing", ["path-timed", "length-proportional"])
def test_algorithm_4_triangles_follow_eq_33_34(timing: str) -> None:
    path = CASES["spiral"].path
    n = 100
    plan = make_plan(path, GEOMETRY, INDEXER, {"name": "gross", "n": n, "timing": timing})
    spr = INDEXER.steps_per_rev
    targets = leg_targets(path, GEOMETRY, INDEXER, np.linspace(0.0, path.duration, n + 1))
    points = np.rint(targets.steps).astype(np.int64)
    for leg in range(1, 7):
        parts = sections(points[:, leg - 1])
        moves = plan.leg_moves(leg)
        assert [m.steps for m in moves] == [s.steps for s in parts]
        total = sum(abs(s.steps) for s in parts)
        for part, move in zip(parts, moves, strict=True):
            if timing == "path-timed":
                travel = path.duration * (part.last - part.first) / n  # eq 32, path-timed
            else:
                travel = path.duration * abs(part.steps) / total
            d = abs(part.steps) / spr
            a = 4.0 * d / travel**2  # eq 33
            v = a * travel / 2.0  # eq 34
            assert move.accel == pytest.approx(max(a, 0.01), abs=0.005 + 1e-9)
            profile = PresetProfile(d, move.accel, move.velocity)
            assert profile.cruise_time < 1e-9  # a triangle
            assert move.velocity - math.sqrt(move.accel * d) < 0.01 + 1e-9
            assert move.velocity == pytest.approx(v, abs=0.01 + v * 0.01)


def test_algorithm_4_sections_split_at_extremes() -> None:
    parts = sections(np.array([0, 5, 9, 9, 4, 0, 2, 2, 8]))
    assert [(s.first, s.last, s.steps) for s in parts] == [(0, 3, 9), (3, 5, -9), (5, 8, 8)]
    assert sections(np.zeros(5, dtype=np.int64)) == []


# -- Algorithm 3 ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def circle_plans() -> dict[float, Any]:
    line = LineModel(38400)
    return {
        rho: evaluate(
            CASES["circle"].path, GEOMETRY, INDEXER, {"name": "arbitrary", "rho": rho}, line=line
        )
        for rho in (0.1, 1.0)
    }


def test_algorithm_3_legs_rest_at_every_reversal(circle_plans: dict[float, Any]) -> None:
    plan = circle_plans[0.1].plan
    spr = INDEXER.steps_per_rev
    reversals = 0
    for leg in range(1, 7):
        track = plan.leg_track(leg)
        direction = 0
        for move in plan.leg_moves(leg):
            if move.mode != "MC" or move.velocity == 0:
                continue
            if direction and move.direction != direction:
                reversals += 1
                speed = track.evaluate(np.array([move.start - 1e-9]))[1][0] / spr
                assert speed == 0.0
            direction = move.direction
    assert reversals >= 6  # every leg of the circle turns back at least once


def rough(plan: Plan) -> float:
    """Σ|Δ²V| / Σ|ΔV| over each leg's continuous-mode V sequence: ~2 when V zig-zags."""
    worst = 0.0
    for leg in range(1, 7):
        v = np.array([m.direction * m.velocity for m in plan.leg_moves(leg) if m.mode == "MC"])
        worst = max(worst, np.abs(np.diff(v, 2)).sum() / np.abs(np.diff(v)).sum())
    return worst


def test_the_oscillating_variant_is_worse(circle_plans: dict[float, Any]) -> None:
    """SPEC §7's warning: τ = t_j (ρ = 1) makes V oscillate and the path error grow."""
    stable, tempting = circle_plans[0.1], circle_plans[1.0]
    assert stable.accepted and tempting.accepted
    assert tempting.errors.path_error_avg > 3.0 * stable.errors.path_error_avg
    assert rough(tempting.plan) > 1.2 > 0.6 > rough(stable.plan)


def test_adaptive_does_not_oscillate() -> None:
    evaluation = evaluate(
        CASES["circle"].path, GEOMETRY, INDEXER, "adaptive", line=LineModel(38400)
    )
    assert rough(evaluation.plan) < 0.6


# -- refusals ---------------------------------------------------------------------------------


def test_beyond_the_stroke_is_refused_with_leg_time_value_limit() -> None:
    path = LinePath(start=(0, 0, 26), end=(0, 0, 40), duration_s=20.0)
    plan = make_plan(path, GEOMETRY, INDEXER, "straight_line")
    with pytest.raises(WorkspaceError) as info:
        validate(plan, GEOMETRY)
    error = info.value
    assert error.limit == "stroke_max" and error.bound == 34.0
    assert error.leg in range(1, 7) and error.value is not None and error.value > 34.0
    assert error.time is not None and 0 < error.time < plan.duration
    message = str(error)
    assert message.startswith(f"leg {error.leg} reaches {error.value:.2f} in at t = ")
    assert message.endswith("s; stroke max 34.00 in")


def test_too_short_segments_for_the_baud_are_refused() -> None:
    path = CASES["circle"].path
    plan = make_plan(path, GEOMETRY, INDEXER, {"name": "arbitrary", "n": 400})
    with pytest.raises(WorkspaceError, match=r"line time.*9600 baud") as info:
        validate(plan, GEOMETRY)
    assert info.value.limit == "line_time" and info.value.time is not None


def test_too_fast_is_refused() -> None:
    path = LinePath(start=(0, 0, 24), end=(0, 0, 30), duration_s=1.2)
    plan = make_plan(path, GEOMETRY, INDEXER, {"name": "straight_line", "accel_fraction": 0.5})
    with pytest.raises(WorkspaceError, match=r"speed max 25\.00 rev/s") as info:
        validate(plan, GEOMETRY)
    assert info.value.limit == "speed"


@pytest.mark.parametrize(
    "bad",
    [
        {"type": "line", "start": [0, 0], "end": [1, 0], "duration_s": -1.0},
        {"type": "circle", "radius": float("nan")},
    ],
)
def test_bad_paths_never_reach_a_planner(bad: dict[str, Any]) -> None:
    from stewart_core.paths import path_from_dict

    with pytest.raises(ConfigError):
        path_from_dict(bad)


@pytest.mark.parametrize(
    ("spec", "field"),
    [
        ({"name": "warp"}, "planner.name"),
        ({"name": "gross", "n": 0}, "planner.gross.n"),
        ({"name": "gross", "n": 2.5}, "planner.gross.n"),
        ({"name": "arbitrary", "rho": 1.5}, "planner.arbitrary.rho"),
        ({"name": "arbitrary", "rho": "0.1"}, "planner.arbitrary.rho"),
        ({"name": "adaptive", "tolerance": -1}, "planner.adaptive.tolerance"),
        ({"name": "straight_line", "timing": "fast"}, "planner.straight_line.timing"),
        ({"name": "gross", "speed": 3}, "speed"),
        ({}, "planner.name"),
    ],
)
def test_bad_planner_params(spec: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        parse_params(spec)
    assert field in str(info.value)


def test_registry_loads_every_planner() -> None:
    for name in PLANNERS:
        module = load_planner(name)
        assert name == module.NAME
        params = module.Params()
        assert parse_params(params.to_dict())[1] == params


# -- quantization and the plan object ------------------------------------------------------------


def test_zero_length_path_makes_an_empty_plan() -> None:
    path = LinePath(start=(1, 1), end=(1, 1), duration_s=2.0)
    for name in ("straight_line", "gross"):
        plan = make_plan(path, GEOMETRY, INDEXER, name)
        assert len(plan.moves) == 0 and plan.final_steps == (0,) * 6
        validate(plan, GEOMETRY)


def test_plans_pickle_for_the_worker() -> None:
    plan = make_plan(CASES["triangle"].path, GEOMETRY, INDEXER, "straight_line")
    again = pickle.loads(pickle.dumps(plan))
    assert again.moves == plan.moves and again.commands == plan.commands
    t = np.linspace(0.0, plan.duration, 50)
    np.testing.assert_array_equal(again.leg_steps(t), plan.leg_steps(t))


def test_first_setups_go_before_the_first_g() -> None:
    plan = make_plan(CASES["circle"].path, GEOMETRY, INDEXER, "arbitrary", line=LineModel(38400))
    first_g = next(i for i, c in enumerate(plan.commands) if c.go)
    assert plan.commands[first_g].text == "G"
    setups = plan.commands[:first_g]
    assert {c.text[0] for c in setups} == set("123456")
    assert all(c.due == plan.commands[first_g].due for c in setups)
    # The path starts when the first G's delimiter has reached the chain.
    assert plan.path_start == pytest.approx(plan.commands[first_g].due + 2 * 10 / 38400)
    assert plan.leg_steps([plan.path_start])[0] == pytest.approx(np.zeros(6))


# -- the bulk continuous-mode stream and the move table ------------------------------------------

segment_rows = st.lists(
    st.tuples(
        st.floats(0.004, 0.2),  # time since the previous G: some rows crowd the line
        st.lists(
            st.tuples(
                st.sampled_from([0.5, 2.0, 12.25]),  # A
                st.sampled_from([0.0, 0.5, 3.75]),  # V (0: a stop)
                st.sampled_from([1, -1]),  # direction
            ),
            min_size=6,
            max_size=6,
        ),
    ),
    min_size=1,
    max_size=12,
)


@settings(max_examples=60, deadline=None)
@given(
    rows=segment_rows,
    shortest=st.booleans(),
    only_changed=st.booleans(),
    preset_first=st.booleans(),
    baud=st.sampled_from([9600, 115200]),
)
def test_bulk_continuous_segments_match_one_segment_at_a_time(
    rows: list[tuple[float, list[tuple[float, float, int]]]],
    shortest: bool,
    only_changed: bool,
    preset_first: bool,
    baud: int,
) -> None:
    """continuous_segments writes what prepare() per leg and go() per row would: the same
    commands (text, due, after), moves, unit state and late Gs; send times to rounding."""
    style = CommandStyle(shortest=shortest, only_changed=only_changed)
    line = LineModel(baud)
    at = list(np.cumsum([gap for gap, _ in rows]))
    accel, velocity, direction = (
        np.array([[leg[k] for leg in legs] for _, legs in rows]) for k in range(3)
    )
    builders = []
    for bulk in (False, True):
        builder = StreamBuilder(INDEXER, line, style)
        if preset_first:
            # Normal-mode moves first: the switch to MC, and a direction nobody has set.
            for leg in LEGS:
                builder.prepare(leg, "MN", 10.0, 1.0, steps=100 * leg - 250)
            builder.go(LEGS, 0.0, strict=False)
        if bulk:
            builder.continuous_segments(at, accel, velocity, direction)
        else:
            for j, t in enumerate(at):
                for leg in LEGS:
                    c = leg - 1
                    builder.prepare(
                        leg, "MC", accel[j, c], velocity[j, c], direction=int(direction[j, c])
                    )
                builder.go(LEGS, t, strict=True)
        builders.append(builder)
    one, many = (b.finish() for b in builders)
    assert many.commands == one.commands
    assert many.moves == one.moves
    assert list(many.moves) == list(one.moves)
    np.testing.assert_allclose(many.sent, one.sent, rtol=0, atol=1e-12)
    assert len(many.late) == len(one.late)
    assert builders[1].units == builders[0].units
    assert builders[1].cursor == pytest.approx(builders[0].cursor, abs=1e-12)
    for leg in LEGS:
        assert builders[1].current_move(leg) == builders[0].current_move(leg)


def test_move_table_reads_as_the_moves_it_holds() -> None:
    moves = [
        IndexerMove(2, "MC", 0.5, 1.25, 3.0, -1),
        IndexerMove(1, "MN", 0.5, 10.0, 2.0, 1, 120),
        IndexerMove(1, "MC", 0.25, 2.5, 0.0, 1),
        IndexerMove(3, "MN", 1.0, 10.0, 2.0, -1, -7),
    ]
    table = MoveTable.of(moves)
    assert MoveTable.of(table) is table
    assert list(table) == moves and [table[k] for k in range(4)] == moves
    assert all(
        type(v) is type(w)
        for m, n in zip(table, moves, strict=True)
        for v, w in zip(m, n, strict=True)
    )
    assert list(table[1:3]) == moves[1:3]
    assert list(table.of_leg(1)) == [moves[1], moves[2]]
    assert list(table.in_start_order()) == sorted(moves, key=lambda m: (m.start, m.leg))
    assert list(MoveTable.concatenate([table[:1], table[1:]])) == moves
    assert pickle.loads(pickle.dumps(table)) == table
    assert len(MoveTable.of([])) == 0 and list(MoveTable.of([])) == []
    with pytest.raises(AttributeError):
        table.start = table.accel  # type: ignore[misc]
    with pytest.raises(ValueError):
        table.start[0] = 9.0
