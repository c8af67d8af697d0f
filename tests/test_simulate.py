"""Exact leg motion (the pieces the emulator integrates), FK of it, and SPEC §9's errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stewart_core import PlatformGeometry, inverse_kinematics
from stewart_core.cases import CASES
from stewart_core.indexer import IndexerConfig
from stewart_core.motion import PresetProfile, RampProfile, whole_steps
from stewart_core.paths import CirclePath, PolylinePath, payload_poses
from stewart_core.plan import IndexerMove, LegTrack
from stewart_core.planners import make_plan
from stewart_core.simulate import (
    distance_to_polyline,
    sample_times,
    simulate,
    track,
    tracking_errors,
)

GEOMETRY = PlatformGeometry()
INDEXER = IndexerConfig()
SPR = INDEXER.steps_per_rev


@settings(max_examples=60, deadline=None)
@given(
    steps=st.integers(-400_000, 400_000),
    accel=st.integers(1, 99_900).map(lambda v: v / 100),
    velocity=st.integers(1, 5_000).map(lambda v: v / 100),
)
def test_preset_pieces_are_motion_py(steps: int, accel: float, velocity: float) -> None:
    """An MN move replayed from the plan equals PresetProfile, the emulator's profile."""
    move = IndexerMove(1, "MN", 2.0, accel, velocity, 1 if steps >= 0 else -1, steps)
    profile = PresetProfile(steps / SPR, accel, velocity)
    t = np.linspace(0.0, profile.duration + 1.0, 400)
    position, speed = LegTrack.from_moves([move], SPR).evaluate(t + 2.0)
    np.testing.assert_allclose(position, profile.position(t) * SPR, atol=1e-6 * max(1, abs(steps)))
    np.testing.assert_allclose(speed, profile.velocity_at(t) * SPR, atol=1e-6 * SPR)
    assert position[-1] == steps


@settings(max_examples=60, deadline=None)
@given(
    v1=st.integers(-2_000, 2_000).map(lambda v: v / 100),
    v2=st.integers(-2_000, 2_000).map(lambda v: v / 100),
    a1=st.integers(1, 10_000).map(lambda v: v / 100),
    a2=st.integers(1, 10_000).map(lambda v: v / 100),
    gap=st.floats(0.01, 2.0),
)
def test_ramp_pieces_are_motion_py(v1: float, v2: float, a1: float, a2: float, gap: float) -> None:
    """Two MC moves replayed equal RampProfile chained the way the emulator chains them."""
    if v1 * v2 < 0:
        v2 = -v2  # one direction: a reversal needs a stop first
    first = IndexerMove(1, "MC", 0.0, a1, abs(v1), 1 if v1 >= 0 else -1)
    second = IndexerMove(1, "MC", gap, a2, abs(v2), 1 if v2 > 0 else (1 if v1 >= 0 else -1))
    leg = LegTrack.from_moves([first, second], SPR)
    ramp1 = RampProfile(0.0, first.direction * first.velocity, a1)
    at_gap = float(ramp1.velocity_at(gap))
    ramp2 = RampProfile(at_gap, second.direction * second.velocity, a2)
    t1 = np.linspace(0.0, gap, 50, endpoint=False)
    t2 = np.linspace(0.0, 3.0, 50)
    pos1, vel1 = leg.evaluate(t1)
    np.testing.assert_allclose(pos1, ramp1.position(t1) * SPR, atol=1e-6 * SPR)
    np.testing.assert_allclose(vel1, ramp1.velocity_at(t1) * SPR, atol=1e-6 * SPR)
    pos2, vel2 = leg.evaluate(gap + t2)
    base = float(ramp1.position(gap)) * SPR
    expected = base + ramp2.position(t2) * SPR
    np.testing.assert_allclose(vel2, ramp2.velocity_at(t2) * SPR, atol=1e-6 * SPR)
    if second.velocity == 0.0:
        # Back at rest the motor stands on the steps it took (whole_steps of the travel).
        settled = t2 > ramp2.ramp_time + 1e-9
        np.testing.assert_allclose(pos2[~settled], expected[~settled], atol=1e-6 * SPR)
        assert (pos2[settled] == float(whole_steps(expected[-1]))).all()
    else:
        np.testing.assert_allclose(pos2, expected, atol=1e-6 * SPR)


def test_sampling_meets_spec_9() -> None:
    t = sample_times(0.0, 3.0, 50.0)
    assert t.size >= 1000 and np.diff(t).max() <= 0.01 + 1e-12
    t = sample_times(2.0, 47.0)
    assert t.size == 4501 and t[0] == 2.0 and t[-1] == 47.0
    with pytest.raises(ValueError):
        sample_times(0.0, 1.0, float("nan"))


@pytest.fixture(scope="module")
def triangle() -> tuple[object, object]:
    plan = make_plan(CASES["triangle"].path, GEOMETRY, INDEXER, "straight_line")
    return plan, simulate(plan, GEOMETRY)


def test_simulation_samples_the_motion(triangle: tuple[object, object]) -> None:
    plan, sim = triangle
    assert sim.times[0] == plan.path_start and sim.times[-1] == pytest.approx(plan.duration)
    assert sim.converged.all()
    np.testing.assert_allclose(sim.path_times, sim.times - plan.path_start)
    # FK's poses reproduce the leg lengths (Algorithm 1 verified by eq 16).
    np.testing.assert_allclose(inverse_kinematics(GEOMETRY, sim.payload), sim.lengths, atol=1e-7)
    np.testing.assert_allclose(sim.lengths, plan.leg_lengths(sim.times))
    assert sim.velocities is not None
    assert np.abs(sim.velocities).max() <= INDEXER.max_velocity


def test_errors_of_a_perfect_track_are_zero() -> None:
    path = CirclePath(radius=1.0, duration_s=5.0)
    t = np.linspace(0.0, 5.0, 1001)
    lengths = inverse_kinematics(GEOMETRY, payload_poses(GEOMETRY, path, t))
    errors = tracking_errors(track(GEOMETRY, path, t, lengths), path, plane=True)
    assert errors.path_error_max < 1e-6  # the reference polyline's own tolerance
    assert errors.timing_error_max < 1e-9
    assert errors.plane_error_max is not None and errors.plane_error_max < 1e-6


def test_path_error_and_timing_error_are_separate() -> None:
    """A track that is exactly on the path but late has no path error, only timing error."""
    path = CirclePath(radius=1.0, duration_s=5.0)
    t = np.linspace(0.5, 5.0, 901)
    late = inverse_kinematics(GEOMETRY, payload_poses(GEOMETRY, path, t - 0.5))
    errors = tracking_errors(track(GEOMETRY, path, t, late), path)
    assert errors.path_error_max < 1e-6
    assert errors.timing_error_max == pytest.approx(2 * np.sin(np.pi * 0.5 / 5.0), rel=1e-6)


def test_fk_is_retried_from_the_previous_sample() -> None:
    """Reported lengths far from the plan's poses still resolve, sample to sample."""
    path = CirclePath(radius=1.0, duration_s=5.0)
    t = np.linspace(0.0, 5.0, 11)
    lengths = inverse_kinematics(GEOMETRY, payload_poses(GEOMETRY, path, t)) + 0.5
    result = track(GEOMETRY, path, t, lengths)
    assert result.converged.all()
    np.testing.assert_allclose(inverse_kinematics(GEOMETRY, result.payload), lengths, atol=1e-7)


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    scale=st.floats(0.001, 2.0),
)
def test_distance_to_polyline_matches_brute_force(seed: int, scale: float) -> None:
    rng = np.random.default_rng(seed)
    line = CASES["triangle"].path.reference_points()
    points = line[rng.integers(0, len(line), 60)] + rng.normal(0.0, scale, (60, 3))
    a, b = line[:-1], line[1:]
    ab = b - a
    ap = points[:, None, :] - a[None]
    u = np.clip((ap * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    brute = np.linalg.norm(ap - u[..., None] * ab, axis=-1).min(axis=1)
    fast = distance_to_polyline(points, line)
    # Chords next to the nearest vertices: exact for points near the path, a hair over far off.
    np.testing.assert_allclose(fast, brute, rtol=0.02, atol=1e-12)
    assert (fast >= brute - 1e-12).all()


def test_distance_to_a_square() -> None:
    square = PolylinePath(((0, 0), (1, 0), (1, 1), (0, 1), (0, 0)), (1, 1, 1, 1), z=0.0)
    line = square.reference_points()
    d = distance_to_polyline(np.array([[0.5, -0.2, 0.0], [0.5, 0.5, 0.0], [2.0, 2.0, 0.0]]), line)
    np.testing.assert_allclose(d, [0.2, 0.5, np.sqrt(2)], atol=1e-12)
