"""Kinematics core: eq 16 against eq 5–10, Algorithm 1 round trips, Jacobian, limits, failures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stewart_core import (
    PlatformGeometry,
    check_limits,
    forward_kinematics,
    gripper_to_payload,
    inverse_kinematics,
    leg_vectors,
    payload_to_gripper,
    rpy_matrix,
)
from stewart_core.kinematics import fk_residual_and_jacobian
from stewart_core.rotation import matrix_to_rpy

GEOMETRY = PlatformGeometry()
TILT = math.radians(15.0)


def random_poses(rng: np.random.Generator, n: int, geometry: PlatformGeometry) -> np.ndarray:
    """Poses around the home pose: ±3 length units sideways, ±3 in height, ±15° tilts."""
    home = geometry.home
    return np.column_stack(
        [
            home[0] + rng.uniform(-3, 3, n),
            home[1] + rng.uniform(-3, 3, n),
            home[2] + rng.uniform(-3, 3, n),
            rng.uniform(-TILT, TILT, (3, n)).T,
        ]
    )


def random_geometry(rng: np.random.Generator) -> PlatformGeometry:
    base = rng.uniform(10, 40)
    payload = rng.uniform(0.4, 0.9) * base
    return PlatformGeometry(
        base_radius=base,
        base_pair_angle_deg=rng.uniform(10, 100),
        payload_radius=payload,
        payload_pair_angle_deg=rng.uniform(5, 100),
        home_pose=(0.0, 0.0, rng.uniform(0.6, 1.0) * base, 0.0, 0.0, 0.0),
        leg_min=1.0,
        leg_max=10 * base,
    )


def test_attachment_points_follow_eq_1_to_4() -> None:
    # Λ_1 = 60 − θ_B/2, Λ_2 = Λ_1 + θ_B (degrees), on a circle of radius r_B.
    b = GEOMETRY.base_points
    lam1 = math.radians(60 - 52.14 / 2)
    lam2 = lam1 + math.radians(52.14)
    assert b[0] == pytest.approx([29.267 * math.cos(lam1), 29.267 * math.sin(lam1), 0.0])
    assert b[1] == pytest.approx([29.267 * math.cos(lam2), 29.267 * math.sin(lam2), 0.0])
    assert np.linalg.norm(GEOMETRY.payload_points, axis=1) == pytest.approx([22.238] * 6)
    # Pairs are symmetric: 3-fold rotation maps pair 1 onto pair 2.
    rot = rpy_matrix(math.radians(120), 0, 0)
    assert rot @ b[0] == pytest.approx(b[2])


def test_rpy_matrix_is_eq_17() -> None:
    a, b, g = 0.3, -0.2, 0.1
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    ry = np.array([[math.cos(b), 0, math.sin(b)], [0, 1, 0], [-math.sin(b), 0, math.cos(b)]])
    rx = np.array([[1, 0, 0], [0, math.cos(g), -math.sin(g)], [0, math.sin(g), math.cos(g)]])
    assert rpy_matrix(a, b, g) == pytest.approx(rz @ ry @ rx)
    assert matrix_to_rpy(rpy_matrix(a, b, g)) == pytest.approx([a, b, g])


@pytest.mark.parametrize("seed", range(4))
def test_eq16_matches_vector_form(seed: int) -> None:
    rng = np.random.default_rng(seed)
    geometry = GEOMETRY if seed == 0 else random_geometry(rng)
    poses = random_poses(rng, 2000, geometry)
    closed = inverse_kinematics(geometry, poses)
    vector = np.linalg.norm(leg_vectors(geometry, poses), axis=2)
    assert np.abs(closed - vector).max() < 1e-11


def test_ik_shapes_and_bad_input() -> None:
    assert inverse_kinematics(GEOMETRY, GEOMETRY.home).shape == (6,)
    assert inverse_kinematics(GEOMETRY, np.tile(GEOMETRY.home, (3, 1))).shape == (3, 6)
    with pytest.raises(ValueError, match="shape"):
        inverse_kinematics(GEOMETRY, np.zeros(5))
    with pytest.raises(ValueError, match="finite"):
        inverse_kinematics(GEOMETRY, [0, 0, np.nan, 0, 0, 0])


@settings(max_examples=300, deadline=None)
@given(
    x=st.floats(-3, 3),
    y=st.floats(-3, 3),
    z=st.floats(17, 23),
    roll=st.floats(-TILT, TILT),
    pitch=st.floats(-TILT, TILT),
    yaw=st.floats(-TILT, TILT),
)
def test_fk_inverts_ik(x: float, y: float, z: float, roll: float, pitch: float, yaw: float) -> None:
    pose = np.array([x, y, z, roll, pitch, yaw])
    result = forward_kinematics(GEOMETRY, inverse_kinematics(GEOMETRY, pose))
    assert result.converged[0]
    assert np.abs(result.poses[0, :3] - pose[:3]).max() <= 1e-9
    assert np.abs(result.poses[0, 3:] - pose[3:]).max() <= 1e-9
    assert result.residual[0] <= 1e-9


@pytest.mark.parametrize("seed", range(3))
def test_batched_fk_round_trip_on_other_geometries(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    geometry = random_geometry(rng)
    poses = random_poses(rng, 5000, geometry)
    result = forward_kinematics(geometry, inverse_kinematics(geometry, poses))
    assert result.converged.all()
    assert np.abs(result.poses - poses).max() <= 1e-9
    assert (result.iterations >= 1).all()


def test_single_and_batch_paths_agree() -> None:
    rng = np.random.default_rng(7)
    poses = random_poses(rng, 50, GEOMETRY)
    lengths = inverse_kinematics(GEOMETRY, poses)
    batch = forward_kinematics(GEOMETRY, lengths)
    for n in range(len(poses)):
        single = forward_kinematics(GEOMETRY, lengths[n])
        assert single.converged[0] == batch.converged[n]
        assert single.iterations[0] == batch.iterations[n]
        assert single.poses[0] == pytest.approx(batch.poses[n], abs=1e-12)


def test_warm_start_takes_fewer_iterations() -> None:
    t = np.linspace(0, 10, 500)
    path = np.column_stack(
        [1.6 * np.cos(t), 1.6 * np.sin(t), np.full_like(t, 20.0), 0.1 * np.sin(t), 0 * t, 0 * t]
    )
    lengths = inverse_kinematics(GEOMETRY, path)
    cold = forward_kinematics(GEOMETRY, lengths)
    warm = forward_kinematics(GEOMETRY, lengths[1:], initial=path[:-1])
    assert warm.converged.all() and cold.converged.all()
    assert warm.iterations.mean() < cold.iterations.mean()
    with pytest.raises(ValueError, match="initial"):
        forward_kinematics(GEOMETRY, lengths, initial=np.zeros((3, 6)))


@pytest.mark.parametrize("seed", range(3))
def test_jacobian_matches_central_differences(seed: int) -> None:
    rng = np.random.default_rng(seed)
    geometry = GEOMETRY if seed == 0 else random_geometry(rng)
    poses = random_poses(rng, 20, geometry)
    lengths = inverse_kinematics(geometry, random_poses(rng, 20, geometry))
    _, jac = fk_residual_and_jacobian(geometry, poses.T.copy(), lengths.T.copy())
    h = 1e-6
    for j in range(6):
        step = np.zeros(6)
        step[j] = h
        f_plus, _ = fk_residual_and_jacobian(geometry, (poses + step).T.copy(), lengths.T.copy())
        f_minus, _ = fk_residual_and_jacobian(geometry, (poses - step).T.copy(), lengths.T.copy())
        numeric = (f_plus - f_minus) / (2 * h)
        assert np.abs(jac[:, j] - numeric).max() < 1e-5 * max(1.0, np.abs(numeric).max())


def test_infeasible_lengths_are_not_converged() -> None:
    home_lengths = inverse_kinematics(GEOMETRY, GEOMETRY.home)
    too_long = home_lengths.copy()
    too_long[0] += 40.0  # one leg longer than the others can reach
    batch = forward_kinematics(GEOMETRY, np.stack([np.ones(6), too_long, home_lengths]))
    assert batch.converged.tolist() == [False, False, True]
    for lengths in (np.ones(6), too_long):
        single = forward_kinematics(GEOMETRY, lengths)
        assert not single.converged[0]
        # Whatever iterate is left, it does not reproduce the lengths.
        assert not single.residual[0] <= 1e-7


def test_non_finite_and_non_positive_lengths_are_rejected() -> None:
    home_lengths = inverse_kinematics(GEOMETRY, GEOMETRY.home)
    bad = np.tile(home_lengths, (4, 1))
    bad[0, 2] = np.nan
    bad[1, 0] = np.inf
    bad[2, 5] = -1.0
    result = forward_kinematics(GEOMETRY, bad)
    assert result.converged.tolist() == [False, False, False, True]
    assert not forward_kinematics(GEOMETRY, bad[0]).converged[0]
    assert not forward_kinematics(GEOMETRY, home_lengths, initial=[np.nan] * 6).converged[0]


def test_iteration_cap_is_reported() -> None:
    lengths = inverse_kinematics(GEOMETRY, [2.0, -1.0, 21.0, 0.2, -0.1, 0.1])
    capped = forward_kinematics(GEOMETRY, lengths, max_iterations=1)
    assert not capped.converged[0]
    assert capped.iterations[0] == 1


def test_start_that_solves_it_takes_no_step() -> None:
    pose = np.array([0.5, -0.3, 21.0, 0.05, -0.02, 0.1])
    lengths = inverse_kinematics(GEOMETRY, pose)
    home_lengths = inverse_kinematics(GEOMETRY, GEOMETRY.home)
    single = forward_kinematics(GEOMETRY, lengths, initial=pose)
    batch = forward_kinematics(GEOMETRY, np.stack([lengths, lengths]), initial=pose)
    cold = forward_kinematics(GEOMETRY, np.stack([home_lengths, lengths]))
    assert single.converged[0] and single.iterations[0] == 0
    assert batch.converged.all() and (batch.iterations == 0).all()
    assert cold.converged.all() and cold.iterations.tolist()[0] == 0
    assert forward_kinematics(GEOMETRY, home_lengths).iterations[0] == 0


def test_singular_configuration_is_not_converged() -> None:
    # A flat platform in the base plane: every leg lies in the plane, ∂f/∂z = 0 for all legs.
    flat = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    lengths = inverse_kinematics(GEOMETRY, flat)
    result = forward_kinematics(GEOMETRY, lengths, initial=flat)
    assert not result.converged[0]
    batch = forward_kinematics(GEOMETRY, np.stack([lengths, lengths]), initial=flat)
    assert not batch.converged.any()


def test_limit_report_names_leg_limit_and_excess() -> None:
    poses = np.array([GEOMETRY.home, [0, 0, 35.0, 0, 0, 0], [0, 0, 20.0, 0, 0.6, 0]])
    report = check_limits(GEOMETRY, poses)
    assert report.within_limits.tolist() == [True, False, False]
    violations = report.violations()
    assert {v.pose_index for v in violations} == {1, 2}
    tilted = {v.limit for v in violations if v.pose_index == 2}
    assert tilted == {"stroke_max", "joint_cone_payload"}
    high = [v for v in violations if v.pose_index == 1]
    assert {v.limit for v in high} == {"stroke_max"} and len(high) == 6
    assert high[0].excess == pytest.approx(high[0].value - 34.0)
    assert "stroke max 34" in high[0].describe()
    cone = check_limits(GEOMETRY, GEOMETRY.home).base_cone_deg
    assert cone.max() < GEOMETRY.joint_cone_deg


def test_gripper_offset_eq_35_round_trip() -> None:
    gripper = np.array([[1.0, 2.0, 26.0, 0.1, -0.05, 0.02]])
    payload = gripper_to_payload(GEOMETRY, gripper)
    assert payload_to_gripper(GEOMETRY, payload) == pytest.approx(gripper)
    level = gripper_to_payload(GEOMETRY, [0, 0, 26.0, 0, 0, 0])
    assert level == pytest.approx([0, 0, 20.0, 0, 0, 0])
