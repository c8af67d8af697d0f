"""Gripper path specs (stewart_core.paths): sampling, knots, JSON both ways, refusals."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from stewart_core import PlatformGeometry
from stewart_core.cases import CASES
from stewart_core.errors import ConfigError
from stewart_core.paths import (
    CirclePath,
    LinePath,
    PolylinePath,
    SpiralPath,
    WaypointsPath,
    path_from_dict,
    payload_poses,
)

TRIANGLE = CASES["triangle"].path


def test_triangle_follows_eq_36() -> None:
    """The polyline through the report's corners is eq 36's three straight-line laws."""
    for lo, hi, law in (
        (0.0, 8.17, lambda t: (0.4896 * t, 0.4896 * t)),
        (8.17, 17.89, lambda t: (-0.823 * t + 10.72, 4.0 + 0 * t)),
        (17.89, 25.43, lambda t: (0.5304 * t - 13.49, -(0.5304 * t - 13.49))),
    ):
        t = np.linspace(lo, hi, 50)
        x, y = law(t)
        poses = TRIANGLE.sample(t)
        assert np.abs(poses[:, 0] - x).max() < 6e-3
        assert np.abs(poses[:, 1] - y).max() < 6e-3
    assert TRIANGLE.duration == pytest.approx(25.43)
    np.testing.assert_allclose(TRIANGLE.knots(), [0.0, 8.17, 17.89, 25.43])
    np.testing.assert_allclose(TRIANGLE.sample([8.17])[0, :3], [4.0, 4.0, 26.0])


def test_circle_and_spiral_follow_eq_37_38() -> None:
    circle = CASES["circle"].path
    t = np.linspace(0.0, 10.0, 101)
    poses = circle.sample(t)
    np.testing.assert_allclose(poses[:, 0], 1.6 * np.cos(2 * np.pi * t / 10), atol=1e-12)
    np.testing.assert_allclose(poses[:, 1], 1.6 * np.sin(2 * np.pi * t / 10), atol=1e-12)
    np.testing.assert_allclose(poses[:, 2], 26.0)
    spiral = CASES["spiral"].path
    t = np.linspace(0.0, 45.0, 91)
    alpha = 6 * np.pi * t / 45
    radius = 0.16 * np.exp(np.sqrt(alpha))
    poses = spiral.sample(t)
    np.testing.assert_allclose(np.hypot(poses[:, 0], poses[:, 1]), radius, rtol=1e-12)
    assert radius[-1] == pytest.approx(12.29, abs=0.01)
    # Negative turns run clockwise, and the start angle turns the start point.
    cw = CirclePath(radius=1.0, turns=-1.0, start_angle_deg=90.0, duration_s=4.0)
    np.testing.assert_allclose(cw.sample([0.0, 1.0])[:, :2], [[0.0, 1.0], [1.0, 0.0]], atol=1e-12)


def test_height_and_orientation_are_parameters() -> None:
    path = LinePath(start=(0, 0), end=(1, 0), duration_s=1, z=24.5, roll_deg=10, yaw_deg=-5)
    pose = path.sample([0.5])[0]
    np.testing.assert_allclose(pose, [0.5, 0.0, 24.5, math.radians(10), 0.0, math.radians(-5)])
    three_d = LinePath(start=(0, 0, 25), end=(0, 0, 27), duration_s=2)
    assert three_d.sample([1.0])[0, 2] == pytest.approx(26.0)


def test_payload_poses_are_eq_35() -> None:
    geometry = PlatformGeometry()
    path = CirclePath(radius=1.0, duration_s=5.0, pitch_deg=5.0)
    t = np.linspace(0.0, 5.0, 7)
    gripper = path.sample(t)
    payload = payload_poses(geometry, path, t)
    # ᴮT_P·ᴾT_G puts the gripper back where the path wants it.
    c, s = math.cos(math.radians(5)), math.sin(math.radians(5))
    offset = np.array([6.0 * s, 0.0, 6.0 * c])
    np.testing.assert_allclose(payload[:, :3] + offset, gripper[:, :3], atol=1e-12)


def test_waypoints_linear_and_cubic() -> None:
    rows = ((0, 0, 0, 26, 0, 0, 0), (1, 1, 0, 26, 0, 0, 10), (3, 1, 2, 25, 0, 5, 0))
    linear = WaypointsPath(waypoints=rows)
    np.testing.assert_allclose(linear.knots(), [0, 1, 3])
    np.testing.assert_allclose(linear.sample([0.5])[0, :2], [0.5, 0.0])
    assert linear.sample([1.0])[0, 5] == pytest.approx(math.radians(10))  # yaw
    cubic = WaypointsPath(waypoints=rows, interpolation="cubic")
    np.testing.assert_allclose(cubic.sample([0, 1, 3])[:, :3], [[0, 0, 26], [1, 0, 26], [1, 2, 25]])
    # Clamped: at rest at both ends.
    ends = cubic.sample([0.0, 1e-4, 3.0 - 1e-4, 3.0])
    assert np.abs(ends[1] - ends[0]).max() < 1e-6
    assert np.abs(ends[3] - ends[2]).max() < 1e-6
    # A waypoint list may start at any time: the path's t = 0 is its first waypoint.
    shifted = WaypointsPath(waypoints=tuple((t + 5, *rest) for t, *rest in rows))
    np.testing.assert_allclose(shifted.sample([0.5]), linear.sample([0.5]))


def test_waypoints_from_csv(tmp_path: Any) -> None:
    text = "t,x,y,z,roll_deg,pitch_deg,yaw_deg\n0,0,0,26,0,0,0\n2,1,1,26,0,0,0\n"
    from_text = WaypointsPath.from_csv(text)
    assert from_text.duration == 2.0
    file = tmp_path / "w.csv"
    file.write_text("0,0,0,26,0,0,0\n\n2,1,1,26,0,0,0\n")
    assert WaypointsPath.from_csv(file) == from_text
    with pytest.raises(ConfigError, match="line 2"):
        WaypointsPath.from_csv("0,0,0,26,0,0,0\n1,2,3\n")
    with pytest.raises(ConfigError, match="not all numbers"):
        WaypointsPath.from_csv("0,0,0,26,0,0,0\n1,a,0,26,0,0,0\n")


@pytest.mark.parametrize(
    "path",
    [
        TRIANGLE,
        CASES["circle"].path,
        CASES["spiral"].path,
        LinePath(start=(0, 0, 25), end=(1, 2, 26), duration_s=3, roll_deg=4),
        WaypointsPath(waypoints=((0, 0, 0, 26, 0, 0, 0), (1, 1, 0, 26, 1, 2, 3))),
        WaypointsPath(
            waypoints=((0, 0, 0, 26, 0, 0, 0), (1, 1, 0, 26, 1, 2, 3), (2, 0, 0, 26, 0, 0, 0)),
            interpolation="cubic",
        ),
    ],
)
def test_json_round_trip(path: Any) -> None:
    import json

    data = json.loads(json.dumps(path.to_dict()))
    again = path_from_dict(data)
    assert again == path
    assert type(again) is type(path)
    t = np.linspace(0.0, path.duration, 33)
    np.testing.assert_array_equal(again.sample(t), path.sample(t))


@settings(max_examples=40, deadline=None)
@given(
    radius=st.floats(0.01, 100.0),
    turns=st.floats(-20.0, 20.0).filter(lambda v: abs(v) > 1e-3),
    duration=st.floats(0.1, 1e4),
    start=st.floats(-360.0, 360.0),
    z=st.floats(-100.0, 100.0),
)
def test_circle_round_trip_property(
    radius: float, turns: float, duration: float, start: float, z: float
) -> None:
    path = CirclePath(radius=radius, turns=turns, duration_s=duration, start_angle_deg=start, z=z)
    assert path_from_dict(path.to_dict()) == path


BAD_PATHS: list[tuple[Any, str]] = [
    ({"type": "circle", "radius": -1.0}, "path.circle.radius"),
    ({"type": "circle", "radius": float("nan")}, "path.circle.radius"),
    ({"type": "circle", "duration_s": -2.0}, "path.circle.duration_s"),
    ({"type": "circle", "duration_s": 0}, "path.circle.duration_s"),
    ({"type": "circle", "radius": "1"}, "path.circle.radius"),
    ({"type": "circle", "radius": True}, "path.circle.radius"),
    ({"type": "circle", "turns": 0}, "path.circle.turns"),
    ({"type": "circle", "colour": "red"}, "colour"),
    ({"type": "circle", "center": [0, 0, 0]}, "path.circle.center"),
    ({"type": "spiral", "r0": 0}, "path.spiral.r0"),
    ({"type": "spiral", "growth": 100}, "path.spiral.growth"),
    ({"type": "ellipse"}, "path.type"),
    ({"radius": 1}, "path.type"),
    ([1, 2], "path must be an object"),
    ({"type": "line", "start": [0, 0], "end": [1, 0], "duration_s": -1}, "duration_s"),
    ({"type": "line", "start": [0, 0], "end": [1e9, 0]}, "path.line.end[0]"),
    ({"type": "line", "start": [0, 0], "end": [1, 0, 2]}, "same length"),
    ({"type": "line", "start": "0,0"}, "path.line.start"),
    ({"type": "line", "roll_deg": 400}, "roll_deg"),
    ({"type": "polyline"}, "path.polyline.points is required"),
    ({"type": "polyline", "points": [[0, 0]], "durations": []}, "path.polyline.points"),
    ({"type": "polyline", "points": [[0, 0], [1, 1]], "durations": [1, 2]}, "durations has 2"),
    ({"type": "polyline", "points": [[0, 0], [1, None]], "durations": [1]}, "points[1][1]"),
    ({"type": "polyline", "points": [[0, 0], [1, 1]], "durations": [float("inf")]}, "durations"),
    ({"type": "polyline", "points": [[0, 0], [1, 1, 1]], "durations": [1]}, "all have 2"),
    ({"type": "waypoints", "waypoints": [[0, 0, 0, 26, 0, 0, 0]]}, "waypoints"),
    (
        {"type": "waypoints", "waypoints": [[0, 0, 0, 26, 0, 0, 0], [0, 1, 0, 26, 0, 0, 0]]},
        "increase strictly",
    ),
    (
        {
            "type": "waypoints",
            "waypoints": [[0, 0, 0, 26, 0, 0, 0], [1, 1, 0, 26, 0, 0, 0]],
            "interpolation": "quintic",
        },
        "interpolation",
    ),
    (
        {"type": "waypoints", "waypoints": [[0, 0, 0, 26, 0, 0, 0], [1, 1, 0, 26, 0, 95, 0]]},
        "pitch_deg",
    ),
]


@pytest.mark.parametrize(("data", "field"), BAD_PATHS)
def test_bad_dicts_are_refused_naming_the_field(data: Any, field: str) -> None:
    with pytest.raises(ConfigError) as info:
        path_from_dict(data)
    assert field in str(info.value)


JSONISH = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner),
    max_leaves=12,
)


@settings(max_examples=200, deadline=None)
@given(
    kind=st.sampled_from(["line", "polyline", "circle", "spiral", "waypoints", "x"]),
    fields=st.dictionaries(
        st.sampled_from(
            [
                "start",
                "end",
                "points",
                "durations",
                "radius",
                "turns",
                "duration_s",
                "r0",
                "waypoints",
                "interpolation",
                "z",
                "center",
                "other",
            ]
        ),
        JSONISH,
        max_size=4,
    ),
)
def test_arbitrary_dicts_never_crash(kind: str, fields: dict[str, Any]) -> None:
    """Whatever a REST client sends, the answer is a path or a ConfigError, nothing else."""
    try:
        path = path_from_dict({"type": kind, **fields})
    except ConfigError:
        return
    assert math.isfinite(path.duration) and path.duration > 0
    assert np.isfinite(path.sample([0.0, path.duration])).all()


@pytest.mark.parametrize("path", [CASES["circle"].path, CASES["spiral"].path, TRIANGLE])
def test_reference_polyline_stays_within_tolerance(path: Any) -> None:
    tolerance = 1e-6
    times = path.reference_times(tolerance)
    assert np.isin(path.knots(), times).all()
    points = path.sample(times)[:, :3]
    middle = path.sample(0.5 * (times[:-1] + times[1:]))[:, :3]
    sag = np.linalg.norm(middle - 0.5 * (points[:-1] + points[1:]), axis=1)
    # Bisection stops at chords of 1e-9 of the duration (the spiral's √α singularity at 0).
    long_enough = np.diff(times) > 2e-9 * path.duration
    assert sag[long_enough].max() <= tolerance * 1.0001
    assert sag.max() < 1e-5


def test_polyline_durations_and_corners() -> None:
    path = PolylinePath(points=((0, 0), (3, 4)), durations=(5,))
    assert path.duration == 5.0
    np.testing.assert_allclose(path.corner_points(), [[0, 0, 26], [3, 4, 26]])
    # Times outside [0, duration] are clipped.
    np.testing.assert_allclose(path.sample([-1.0, 9.0])[:, :2], [[0, 0], [3, 4]])
    assert SpiralPath().duration == 45.0
