"""The 3D scene on a real viser server: what it draws, from what, and at what rate.

Frames are rendered by calling ``render_once`` directly (no render thread) where the test needs
determinism, and through the thread where the rate bound and the sink's cost are the point.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Iterator

import numpy as np
import pytest
import viser.transforms as vtf

from server.config import ConsoleConfig
from server.scene import (
    PREVIEW_HOLD_S,
    PREVIEW_PLAYS,
    TRAIL_CHUNK,
    Preview,
    Scene,
    leg_segments,
    polyline_segments,
    stroke_colors,
    stroke_use,
    wxyz,
)
from stewart_core import forward_kinematics, inverse_kinematics, payload_to_gripper, rpy_matrix
from stewart_core.geometry import PlatformGeometry
from stewart_core.paths import path_from_dict
from stewart_core.plan import Plan
from stewart_core.planners import make_plan

GEOMETRY = PlatformGeometry()
IDLE = {"state": "idle", "run": None, "pose": None, "lengths": None}


@pytest.fixture(scope="module")
def triangle() -> Plan:
    path = path_from_dict(
        {
            "type": "polyline",
            "points": [[0, 0], [4, 4], [-4, 4], [0, 0]],
            "durations": [8.17, 9.72, 7.54],
        }
    )
    return make_plan(path, GEOMETRY, ConsoleConfig().indexer, {"name": "straight_line"})


@pytest.fixture
def scene() -> Iterator[Scene]:
    # Port 0: the system picks a free one; the scene reports the port viser really bound.
    made = Scene(GEOMETRY, host="127.0.0.1", port=0, start=False)
    try:
        yield made
    finally:
        made.close()


def executing(run_id: int, plan_id: int) -> dict[str, object]:
    return {"state": "executing", "run": {"id": run_id, "plan_id": plan_id}, "pose": None}


def test_stroke_colours_go_from_green_in_mid_stroke_to_red_at_the_limits() -> None:
    lengths = np.array([25.0, 16.0, 34.0, 20.0, 17.0, 40.0])  # stroke 16 … 34
    margin = stroke_use(lengths, 16.0, 34.0)
    assert margin[0] == pytest.approx(1.0)
    assert margin[1] == pytest.approx(0.0) and margin[2] == pytest.approx(0.0)
    assert margin[5] < 0.0
    colors = stroke_colors(lengths, 16.0, 34.0).astype(int)
    assert colors.shape == (6, 3)
    green, red = colors[0], colors[1]
    assert green[1] > green[0] and red[0] > red[1]
    assert (colors[2] == red).all() and (colors[5] == red).all()
    # Redness grows as the margin shrinks: 20 in (margin 0.44) < 17 in (margin 0.11).
    assert colors[3][0] - colors[3][1] < colors[4][0] - colors[4][1]


@pytest.mark.parametrize(
    "angles",
    [(0.0, 0.0, 0.0), (0.3, -0.2, 0.1), (np.pi - 0.01, 0.2, -0.4), (-2.0, 1.2, 2.9)],
)
def test_quaternion_is_the_rotation_of_eq_17(angles: tuple[float, float, float]) -> None:
    pose = np.array([1.0, 2.0, 20.0, *angles])
    q = wxyz(pose)
    assert np.linalg.norm(q) == pytest.approx(1.0)
    matrix = vtf.SO3(q).as_matrix()
    assert matrix == pytest.approx(rpy_matrix(*angles), abs=1e-12)


def test_legs_join_the_attachment_points_with_the_ik_lengths() -> None:
    pose = np.array([0.5, -1.0, 21.0, 0.1, 0.05, -0.02])
    segments = leg_segments(GEOMETRY, pose)
    assert segments[:, 0] == pytest.approx(GEOMETRY.base_points)
    lengths = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    assert lengths == pytest.approx(inverse_kinematics(GEOMETRY, pose), abs=1e-12)


def test_polyline_segments() -> None:
    points = np.arange(12.0).reshape(4, 3)
    open_ = polyline_segments(points)
    closed = polyline_segments(points, closed=True)
    assert open_.shape == (3, 2, 3) and closed.shape == (4, 2, 3)
    assert (open_[1:, 0] == open_[:-1, 1]).all()
    assert (closed[-1, 1] == points[0]).all()


def test_preview_plays_a_few_times_then_rests_at_the_end() -> None:
    times = np.linspace(0.0, 10.0, 101)
    preview = Preview(1, times, np.zeros((101, 6)), np.zeros((101, 6)))
    period = 10.0 + PREVIEW_HOLD_S
    assert preview.frame_at(0.0) == 0
    assert preview.frame_at(5.05) == 50
    assert preview.frame_at(10.5) == 100  # holding at the end
    assert preview.frame_at(period + 2.0) == 20  # the second play
    assert preview.frame_at(PREVIEW_PLAYS * period + 3.0) == 100  # done: resting
    assert preview.frame_at(1e6) == 100


def test_scene_holds_the_platform_and_the_planned_path(scene: Scene, triangle: Plan) -> None:
    nodes = scene.describe()["nodes"]
    assert nodes["grid"] and nodes["gripper_frame"]
    assert nodes["base_segments"] == 12  # hexagon outline and six spokes
    assert nodes["legs"] == 6
    assert nodes["planned_segments"] == 0  # nothing planned yet
    scene.on_plan(7, triangle, {})
    scene.on_state(IDLE)
    scene.render_once()
    described = scene.describe()
    assert described["plan_id"] == 7
    assert described["mode"] == "preview"
    planned = np.asarray(scene.planned.points)
    assert described["nodes"]["planned_segments"] == planned.shape[0] > 1000
    # The drawn path passes through the triangle's corners at the gripper height.
    ends = planned[:, 0]
    for corner in ((0, 0, 26), (4, 4, 26), (-4, 4, 26)):
        assert np.linalg.norm(ends - np.array(corner), axis=1).min() < 1e-4
    # The preview is the plan's own motion: its frames reproduce the plan's leg lengths.
    preview = scene._preview
    assert preview is not None and preview.plan_id == 7
    assert preview.duration == pytest.approx(triangle.duration, rel=1e-6)
    frames = np.linspace(0, preview.times.size - 1, 20).astype(int)
    replayed = inverse_kinematics(GEOMETRY, preview.poses[frames])
    assert replayed == pytest.approx(triangle.leg_lengths(preview.times[frames]), abs=1e-6)


def test_preview_plays_only_when_someone_watches(scene: Scene, triangle: Plan) -> None:
    scene.on_plan(1, triangle, {})
    scene.on_state(IDLE)
    for k in range(5):
        scene.render_once(now=100.0 + k)
    # No viewer is connected: the preview costs nothing.
    assert scene.preview_frames == 0
    assert scene.describe()["nodes"]["preview_visible"]


def test_live_samples_move_the_platform_and_grow_the_actual_path(
    scene: Scene, triangle: Plan
) -> None:
    scene.on_plan(3, triangle, {})
    scene.on_state(executing(5, 3))
    times = np.linspace(0.0, triangle.duration, 2 * TRAIL_CHUNK + 50)
    lengths = triangle.leg_lengths(times)
    poses = forward_kinematics(GEOMETRY, lengths, initial=GEOMETRY.home).poses
    # Half the samples come with the console's FK pose, half with lengths only (FK here).
    now = 0.0
    for k, (t, legs, pose) in enumerate(zip(times, lengths, poses, strict=True)):
        scene.on_sample(5, float(t), legs.tolist(), pose.tolist() if k % 2 else None)
        if k % 40 == 0:
            now += 0.2  # past the actual path's update interval
            scene.render_once(now)
    scene.render_once(now + 1.0)
    described = scene.describe()
    assert described["mode"] == "live" and described["run_id"] == 5
    # The legs show the last sample's lengths; the payload its FK pose.
    drawn = np.asarray(scene.live.legs.points)
    drawn_lengths = np.linalg.norm(drawn[:, 1] - drawn[:, 0], axis=1)
    assert drawn_lengths == pytest.approx(lengths[-1], abs=1e-4)
    assert np.asarray(scene.live.payload.position) == pytest.approx(poses[-1][:3], abs=1e-4)
    # The actual path: gripper points by eq 35, in chunks that join without a gap.
    trail = np.array(scene.trail.points)
    assert described["nodes"]["actual_points"] == len(trail) > 2 * TRAIL_CHUNK
    expected = payload_to_gripper(GEOMETRY, poses)[:, :3]
    assert np.linalg.norm(trail - expected[-1], axis=1).min() < 1e-6
    chunks = [np.asarray(c.points) for c in scene.trail._chunks]
    assert len(chunks) >= 2
    for before, after in itertools.pairwise(chunks):
        assert after[0, 0] == pytest.approx(before[-1, 1])
    assert described["nodes"]["actual_segments"] == len(trail) - 1

    # The run ends: the path stays until the next plan or run; a new run starts it afresh.
    scene.on_state(IDLE)
    scene.render_once()
    assert scene.describe()["nodes"]["actual_points"] == len(trail)
    scene.on_state(executing(6, 3))
    scene.render_once()
    assert scene.describe()["nodes"]["actual_points"] == 0


def test_approach_samples_move_the_platform_but_draw_no_path(scene: Scene, triangle: Plan) -> None:
    scene.on_plan(2, triangle, {})
    scene.on_state(executing(9, 2))
    for t in (-1.0, -0.5, -0.1):
        scene.on_sample(9, t, list(inverse_kinematics(GEOMETRY, GEOMETRY.home)), None)
    scene.render_once()
    assert scene.live_frames == 1
    assert scene.describe()["nodes"]["actual_points"] == 0


def test_no_preview_motion_after_an_emergency_stop(scene: Scene, triangle: Plan) -> None:
    scene.on_plan(4, triangle, {})
    scene.on_state({"state": "estopped", "run": None, "pose": None})
    scene.render_once()
    assert scene.describe()["mode"] == "idle"
    assert not scene.describe()["nodes"]["preview_visible"]


def test_render_rate_is_bounded_and_the_sink_never_waits(triangle: Plan) -> None:
    scene = Scene(GEOMETRY, host="127.0.0.1", port=0, live_rate_hz=30.0)
    try:
        scene.on_plan(1, triangle, {})
        scene.on_state(executing(1, 1))
        times = np.linspace(0.0, triangle.duration, 600)
        lengths = triangle.leg_lengths(times)
        poses = forward_kinematics(GEOMETRY, lengths, initial=GEOMETRY.home).poses.tolist()
        lengths_list = lengths.tolist()
        # 300 samples a second with their poses, as the console sends them: ten times what
        # the scene draws.
        started = time.perf_counter()
        slowest = 0.0
        for k in range(450):
            due = started + k / 300.0
            time.sleep(max(due - time.perf_counter(), 0.0))
            before = time.perf_counter()
            scene.on_sample(1, float(times[k]), lengths_list[k], poses[k])
            slowest = max(slowest, time.perf_counter() - before)
        elapsed = time.perf_counter() - started
        frames = scene.live_frames
        assert frames <= 30.0 * elapsed + 3  # bounded: most samples were superseded
        assert frames >= 20.0 * elapsed  # and never below 20 frames a second
        assert slowest < 0.05
        # Flooded, the sink still only stores: it never waits for a frame.
        flood = time.perf_counter()
        for k in range(5000):
            scene.on_sample(1, float(times[k % 600]), lengths_list[k % 600], poses[k % 600])
        assert time.perf_counter() - flood < 1.0
    finally:
        scene.close()
