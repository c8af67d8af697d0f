"""The 3D scene: a viser server showing the platform, its legs, the planned and the actual path.

The scene runs in the server's process: viser serves its own page and websocket on the viser
port (bound like the HTTP server) and the operator's page embeds it in an iframe. What it shows:

- the grid, the base outline (through ᴮb_i, eq 3–4) and the base frame;
- the **live** platform: payload outline (through ᴾp_i), gripper platform and gripper frame
  {G} (eq 35), and the six legs as one line-segments node coloured by stroke use (green in mid
  stroke, towards red as a leg nears ``leg_min`` or ``leg_max``);
- a translucent **preview** platform that, between runs, plays the latest plan's simulated motion
  (the plan's quantized leg lengths → forward kinematics, Algorithm 1);
- the planned gripper path and the actual path, growing as the worker's samples arrive.

The console calls the four sink methods (:class:`server.console.SceneSink`) from its own threads,
some under its lock: they only store the newest data and wake the render thread, so neither a
plan nor an emergency stop ever waits on the scene. The render thread draws at a bounded rate,
takes only the latest sample (stale frames are dropped), and groups each frame's updates with
``server.atomic()`` so a client never sees the legs of one instant with the payload of another.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from stewart_core import forward_kinematics, payload_to_gripper, rpy_matrix
from stewart_core.geometry import PlatformGeometry
from stewart_core.paths import path_from_dict, payload_poses
from stewart_core.plan import Plan

from .config import ConsoleConfig

log = logging.getLogger("stewart.scene")

FloatArray = NDArray[np.float64]

#: Most live frames per second while executing (the worker samples faster than this).
LIVE_RATE_HZ = 30.0
#: Preview frames per second (drawn only while a viewer is connected). Each frame is a render
#: in every viewer, which costs a machine without a GPU dearly: the preview is a sketch.
PREVIEW_RATE_HZ = 10.0
#: Actual-path updates per second: each resends only the newest chunk.
TRAIL_RATE_HZ = 10.0
#: Segments per actual-path node; a full chunk is never sent again.
TRAIL_CHUNK = 256
#: Most points kept of one run's actual path.
TRAIL_MAX_POINTS = 20_000
#: Samples waiting for the render thread; beyond this the oldest are dropped.
INBOX_LIMIT = 10_000
#: Most frames of one plan preview (a long plan is previewed at a coarser time step).
PREVIEW_MAX_FRAMES = 3000
#: The preview rests this long at the plan's end before it starts again.
PREVIEW_HOLD_S = 1.0
#: Times the preview plays before it rests at the plan's end (again for a new plan, after a
#: run, and when a viewer connects): an endless loop would keep every viewer rendering.
PREVIEW_PLAYS = 3
#: Points of the planned path drawn (the path is sampled uniformly in time, knots kept).
PLANNED_POINTS = 2000
#: Plans whose drawn path is kept, so a run of an older plan still shows its path.
PLAN_CACHE = 8

# Colours (RGB). The page is dark; so is the viewer.
BASE_COLOR = (150, 160, 175)
PAYLOAD_COLOR = (90, 170, 255)
GRIPPER_COLOR = (255, 200, 60)
PREVIEW_COLOR = (120, 130, 150)
PLANNED_COLOR = (80, 200, 255)
ACTUAL_COLOR = (255, 120, 40)


# -- pure helpers -------------------------------------------------------------------------------


def stroke_use(lengths: FloatArray, leg_min: float, leg_max: float) -> FloatArray:
    """Each leg's margin to its nearer stroke limit, as a fraction of half the stroke.

    1 in mid stroke, 0 at a limit, negative beyond it: shape (6,).
    """
    half = 0.5 * (leg_max - leg_min)
    middle = 0.5 * (leg_max + leg_min)
    margin: FloatArray = 1.0 - np.abs(np.asarray(lengths, dtype=float) - middle) / half
    return margin


def stroke_colors(lengths: FloatArray, leg_min: float, leg_max: float) -> NDArray[np.uint8]:
    """Leg colours (6, 3) by stroke use: green with ≥ 40 % margin, amber at 20 %, red at 0."""
    margin = np.clip(stroke_use(lengths, leg_min, leg_max), 0.0, 1.0)
    green = np.array([70.0, 200.0, 110.0])
    amber = np.array([255.0, 190.0, 40.0])
    red = np.array([240.0, 40.0, 40.0])
    low = np.clip(margin / 0.2, 0.0, 1.0)[:, None]  # red → amber over the last 20 %
    high = np.clip((margin - 0.2) / 0.2, 0.0, 1.0)[:, None]  # amber → green from 20 % to 40 %
    colors = np.where(
        margin[:, None] < 0.2, red + (amber - red) * low, amber + (green - amber) * high
    )
    return np.asarray(np.rint(colors), dtype=np.uint8)


def wxyz(pose: FloatArray) -> FloatArray:
    """Unit quaternion (w, x, y, z) of a pose's rotation R = Rz(α)·Ry(β)·Rx(γ) (eq 17)."""
    r = rpy_matrix(pose[3], pose[4], pose[5])
    # Shepperd's method: pick the largest of the four candidates for numerical safety.
    trace = r[0, 0] + r[1, 1] + r[2, 2]
    candidates = (trace, r[0, 0], r[1, 1], r[2, 2])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    elif k == 1:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = ((r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s)
    elif k == 2:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = ((r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = ((r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s)
    out = np.array(q, dtype=float)
    unit: FloatArray = out / np.linalg.norm(out)
    return unit


def polyline_segments(points: FloatArray, *, closed: bool = False) -> FloatArray:
    """Segments (M, 2, 3) joining consecutive points (and the last to the first if closed)."""
    pts = np.asarray(points, dtype=float)
    ends = np.roll(pts, -1, axis=0) if closed else pts[1:]
    starts = pts if closed else pts[:-1]
    return np.stack([starts, ends], axis=1)


def circle_points(radius: float, z: float = 0.0, count: int = 48) -> FloatArray:
    """Points (count, 3) on a circle of ``radius`` about the z axis at height z."""
    angle = np.linspace(0.0, 2.0 * math.pi, count, endpoint=False)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle), np.full(count, z)], axis=1)


def leg_segments(geometry: PlatformGeometry, pose: FloatArray) -> FloatArray:
    """The six legs (6, 2, 3): from ᴮb_i to d + R·ᴾp_i (eq 5–10)."""
    r = rpy_matrix(pose[3], pose[4], pose[5])
    tops = pose[:3] + geometry.payload_points @ r.T
    return np.stack([geometry.base_points, tops], axis=1)


def leg_lengths_of(geometry: PlatformGeometry, pose: FloatArray) -> FloatArray:
    segments = leg_segments(geometry, pose)
    lengths: FloatArray = np.linalg.norm(segments[:, 1] - segments[:, 0], axis=1)
    return lengths


def planned_points(plan: Plan, count: int = PLANNED_POINTS) -> FloatArray:
    """The desired gripper path (M, 3) of a plan: uniform in time, corners kept."""
    path = path_from_dict(plan.path)
    times = np.unique(np.concatenate([np.linspace(0.0, path.duration, count), path.knots()]))
    points: FloatArray = path.sample(times)[:, :3]
    return points


@dataclass(frozen=True)
class Preview:
    """A plan's simulated motion, ready to play: plan times (F,), payload poses and lengths."""

    plan_id: int
    times: FloatArray
    poses: FloatArray
    lengths: FloatArray

    @property
    def duration(self) -> float:
        return float(self.times[-1]) if self.times.size else 0.0

    def frame_at(self, elapsed: float, plays: int = PREVIEW_PLAYS) -> int:
        """The frame to show ``elapsed`` seconds after the preview started: it plays ``plays``
        times, then stays on the last frame."""
        period = self.duration + PREVIEW_HOLD_S
        if period <= 0 or elapsed >= plays * period:
            return self.times.size - 1
        index = int(np.searchsorted(self.times, elapsed % period, side="right")) - 1
        return min(index, self.times.size - 1)


def make_preview(
    plan_id: int,
    plan: Plan,
    geometry: PlatformGeometry,
    rate_hz: float = PREVIEW_RATE_HZ,
    max_frames: int = PREVIEW_MAX_FRAMES,
) -> Preview | None:
    """Frames of a plan's exact quantized leg motion, posed by forward kinematics.

    Each frame's Newton iteration starts from the payload pose the path asks for at that time
    (the plan follows it closely); frames that do not converge are left out.
    """
    duration = plan.duration
    count = int(min(max(math.ceil(duration * rate_hz) + 1, 2), max_frames))
    times = np.linspace(0.0, duration, count)
    lengths = plan.leg_lengths(times)
    try:
        guess = payload_poses(geometry, path_from_dict(plan.path), times - plan.path_start)
    except Exception:
        guess = None
    result = forward_kinematics(geometry, lengths, initial=guess)
    ok = np.asarray(result.converged, dtype=bool)
    if not ok.any():
        return None
    return Preview(plan_id, times[ok], np.asarray(result.poses)[ok], lengths[ok])


def pose_from_status(status: Mapping[str, Any]) -> FloatArray | None:
    """The payload pose of a status snapshot (degrees at the edge) in radians, if known."""
    pose = status.get("pose")
    if not isinstance(pose, Mapping):
        return None
    try:
        values = [float(pose[k]) for k in ("x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg")]
    except (KeyError, TypeError, ValueError):
        return None
    values[3:] = [math.radians(v) for v in values[3:]]
    return np.array(values)


# -- scene parts --------------------------------------------------------------------------------


class Rig:
    """One drawn platform: the payload frame with its outline and gripper, and the legs.

    The payload's parts are children of one frame node, so a pose change is one small update
    (position and quaternion) plus the legs' segments and colours.
    """

    def __init__(
        self,
        server: Any,
        name: str,
        geometry: PlatformGeometry,
        *,
        color: tuple[int, int, int],
        thickness: float,
        ghost: bool = False,
    ) -> None:
        self.geometry = geometry
        self.ghost = ghost
        scene = server.scene
        home = geometry.home
        self.payload = scene.add_frame(
            f"{name}/payload", show_axes=False, position=home[:3], wxyz=wxyz(home)
        )
        offset = np.asarray(geometry.gripper_offset)
        outline = polyline_segments(geometry.payload_points, closed=True)
        spokes = np.stack([np.zeros((6, 3)), geometry.payload_points], axis=1)
        standoff = np.array([[[0.0, 0.0, 0.0], offset]])
        self.outline = scene.add_line_segments(
            f"{name}/payload/outline",
            np.concatenate([outline, spokes, standoff]),
            color,
            thickness=thickness,
            thickness_units="screen",
        )
        disc = circle_points(geometry.gripper_radius) + offset
        self.disc = scene.add_line_segments(
            f"{name}/payload/gripper_platform",
            polyline_segments(disc, closed=True),
            GRIPPER_COLOR if not ghost else color,
            thickness=thickness,
            thickness_units="screen",
        )
        size = 0.35 * geometry.gripper_radius
        self.gripper = scene.add_frame(
            f"{name}/payload/gripper",
            show_axes=not ghost,
            axes_length=size,
            axes_radius=0.04 * size,
            origin_radius=0.08 * size,
            position=offset,
        )
        segments = leg_segments(geometry, home)
        self.legs = scene.add_line_segments(
            f"{name}/legs",
            segments,
            self._colors(leg_lengths_of(geometry, home)),
            thickness=thickness + (1.0 if not ghost else 0.0),
            thickness_units="screen",
        )
        self.pose = home
        self.lengths = leg_lengths_of(geometry, home)
        self._shown_colors = np.asarray(self.legs.colors)

    def _colors(self, lengths: FloatArray) -> NDArray[np.uint8]:
        colors = stroke_colors(lengths, self.geometry.leg_min, self.geometry.leg_max)
        if self.ghost:
            # Washed out towards grey: a near-limit leg is still visible in the preview.
            colors = np.rint(0.55 * colors + 0.45 * np.array(PREVIEW_COLOR)).astype(np.uint8)
        return np.repeat(colors[:, None, :], 2, axis=1)

    def show(self, pose: FloatArray, lengths: FloatArray | None = None) -> None:
        """Move to ``pose`` (payload, radians); legs coloured by ``lengths`` (else IK's)."""
        self.pose = np.asarray(pose, dtype=float)
        self.lengths = (
            leg_lengths_of(self.geometry, self.pose)
            if lengths is None
            else np.asarray(lengths, dtype=float)
        )
        self.payload.position = self.pose[:3]
        self.payload.wxyz = wxyz(self.pose)
        self.legs.points = leg_segments(self.geometry, self.pose).astype(np.float32)
        colors = self._colors(self.lengths)
        if not np.array_equal(colors, self._shown_colors):
            # Colours change slowly: resent only when they do.
            self.legs.colors = colors
            self._shown_colors = colors

    def set_visible(self, visible: bool) -> None:
        if self.payload.visible != visible:
            self.payload.visible = visible
            self.legs.visible = visible


class Trail:
    """The actual gripper path of one run, growing: chunks of line segments.

    Points closer than ``spacing`` to the last kept one are skipped; each update resends only the
    newest chunk, so the cost of a frame does not grow with the run.
    """

    def __init__(self, server: Any, name: str, spacing: float) -> None:
        self.server = server
        self.name = name
        self.spacing = spacing
        self.points: list[FloatArray] = []
        self._chunks: list[Any] = []
        self._chunk_start = 0
        self._dirty = False

    @property
    def count(self) -> int:
        return len(self.points)

    def add(self, points: FloatArray) -> None:
        for point in np.asarray(points, dtype=float):
            if not np.isfinite(point).all() or len(self.points) >= TRAIL_MAX_POINTS:
                continue
            if self.points and np.linalg.norm(point - self.points[-1]) < self.spacing:
                continue
            self.points.append(point)
            self._dirty = True

    def draw(self) -> None:
        """Send the points added since the last draw (call inside ``atomic``)."""
        if not self._dirty:
            return
        self._dirty = False
        while len(self.points) - self._chunk_start >= 2:
            end = min(self._chunk_start + TRAIL_CHUNK, len(self.points) - 1)
            segments = polyline_segments(np.array(self.points[self._chunk_start : end + 1]))
            index = self._chunk_start // TRAIL_CHUNK
            if index < len(self._chunks):
                self._chunks[index].points = segments.astype(np.float32)
            else:
                self._chunks.append(
                    self.server.scene.add_line_segments(
                        f"{self.name}/{index}",
                        segments,
                        ACTUAL_COLOR,
                        thickness=3.0,
                        thickness_units="screen",
                    )
                )
            if end - self._chunk_start < TRAIL_CHUNK:
                break
            # Full: the next chunk starts at this one's last point, so the path is unbroken.
            self._chunk_start = end

    def clear(self) -> None:
        for chunk in self._chunks:
            chunk.remove()
        self._chunks = []
        self.points = []
        self._chunk_start = 0
        self._dirty = False

    def segment_count(self) -> int:
        return sum(int(np.asarray(c.points).shape[0]) for c in self._chunks)


# -- the scene ----------------------------------------------------------------------------------


@dataclass
class _Inbox:
    """What the console has told the scene since the render thread last looked."""

    plans: list[tuple[int, Plan]]
    sample: tuple[int, float, FloatArray, FloatArray | None] | None = None
    sample_seq: int = 0
    trail: deque[tuple[int, float, FloatArray | None, FloatArray]] | None = None
    state: str = "disconnected"
    run_id: int | None = None
    run_plan_id: int | None = None
    idle_pose: FloatArray | None = None
    idle_lengths: FloatArray | None = None
    idle_seq: int = 0


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """viser prints a banner on stdout; ``stewart serve``'s stdout carries only its own URL."""
    with contextlib.redirect_stdout(io.StringIO()):
        yield


class Scene:
    """The console's 3D scene (a :class:`server.console.SceneSink`) on its own viser server."""

    def __init__(
        self,
        geometry: PlatformGeometry,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        live_rate_hz: float = LIVE_RATE_HZ,
        preview_rate_hz: float = PREVIEW_RATE_HZ,
        start: bool = True,
    ) -> None:
        import viser

        self.geometry = geometry
        self.host = host
        self.live_rate_hz = live_rate_hz
        self.preview_rate_hz = preview_rate_hz
        with _quiet():
            self.server = viser.ViserServer(host=host, port=port, label="Stewart platform")
        # viser moves to the next free port when the asked one is taken: report the real one.
        self.port = int(self.server.get_port())
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._closing = threading.Event()
        self._inbox = _Inbox(plans=[], trail=deque(maxlen=INBOX_LIMIT))
        self._plan_paths: OrderedDict[int, FloatArray] = OrderedDict()
        self._preview: Preview | None = None
        self._preview_started = 0.0
        self._preview_frame = -1
        self._mode = "idle"
        self._shown_run: int | None = None
        self._shown_plan: int | None = None
        self._live_seq = 0
        self._idle_seq = 0
        self._last_trail = 0.0
        self._last_preview = 0.0
        self._label_text = ""
        self._frames: deque[float] = deque(maxlen=256)
        self.live_frames = 0
        self.preview_frames = 0
        self._replay = threading.Event()
        self._build()
        # A viewer that connects sees the preview from its start.
        self.server.on_client_connect(lambda _client: self._replay.set())
        self._thread: threading.Thread | None = None
        if start:
            self._thread = threading.Thread(target=self._run, name="scene-render", daemon=True)
            self._thread.start()

    # -- construction -----------------------------------------------------------------------

    def _build(self) -> None:
        server = self.server
        g = self.geometry
        server.gui.configure_theme(dark_mode=True, show_logo=False, show_share_button=False)
        # The page has the controls; the viewer's own panel would only cover the view.
        server.gui.main_panel.minimize()
        server.scene.set_up_direction("+z")
        reach = 1.6 * g.base_radius
        # From the front right and above, close enough that the platform fills the view.
        server.initial_camera.position = (0.9 * reach, -1.2 * reach, 0.9 * reach)
        server.initial_camera.look_at = (0.0, 0.0, 0.55 * g.home[2])
        size = 2.0 * math.ceil(reach / 10.0) * 10.0
        self.grid = server.scene.add_grid(
            "/grid",
            width=size,
            height=size,
            plane="xy",
            cell_size=2.0,
            section_size=10.0,
            cell_color=(60, 66, 78),
            section_color=(95, 104, 120),
        )
        server.scene.add_frame(
            "/base/frame", axes_length=0.25 * g.base_radius, axes_radius=0.006 * g.base_radius
        )
        self.base = server.scene.add_line_segments(
            "/base/outline",
            np.concatenate(
                [
                    polyline_segments(g.base_points, closed=True),
                    np.stack([np.zeros((6, 3)), g.base_points], axis=1),
                ]
            ),
            BASE_COLOR,
            thickness=3.0,
            thickness_units="screen",
        )
        self.live = Rig(server, "/live", g, color=PAYLOAD_COLOR, thickness=3.0)
        self.ghost = Rig(server, "/preview", g, color=PREVIEW_COLOR, thickness=1.5, ghost=True)
        self.ghost.set_visible(False)
        self.planned = server.scene.add_line_segments(
            "/paths/planned",
            np.zeros((1, 2, 3)),
            PLANNED_COLOR,
            thickness=2.0,
            thickness_units="screen",
            visible=False,
        )
        self.planned_count = 0
        self.trail = Trail(server, "/paths/actual", spacing=1e-3)
        self.label = server.scene.add_label(
            "/status",
            "",
            position=(0.0, 0.0, g.home[2] + g.gripper_offset[2] + 0.4 * g.base_radius),
            anchor="bottom-center",
        )

    # -- the sink (console threads: store, wake, return) ------------------------------------

    def on_plan(self, plan_id: int, plan: Plan, detail: dict[str, Any]) -> None:
        with self._lock:
            self._inbox.plans.append((plan_id, plan))
            del self._inbox.plans[:-PLAN_CACHE]
        self._wake.set()

    def on_sample(self, run_id: int, t: float, lengths: list[float], pose: list[float]) -> None:
        lengths_a = np.asarray(lengths, dtype=float)
        pose_a = None if pose is None or len(pose) != 6 else np.asarray(pose, dtype=float)
        with self._lock:
            inbox = self._inbox
            inbox.sample = (run_id, t, lengths_a, pose_a)
            inbox.sample_seq += 1
            if t >= 0.0 and inbox.trail is not None:
                inbox.trail.append((run_id, t, pose_a, lengths_a))
        self._wake.set()

    def on_state(self, status: dict[str, Any]) -> None:
        run = status.get("run") if isinstance(status.get("run"), Mapping) else None
        pose = pose_from_status(status)
        lengths = status.get("lengths")
        with self._lock:
            inbox = self._inbox
            inbox.state = str(status.get("state", inbox.state))
            # The status names the active run, or none (homing moves without one).
            inbox.run_id = None if run is None else int(run["id"])
            inbox.run_plan_id = None if run is None else int(run["plan_id"])
            if pose is not None:
                inbox.idle_pose = pose
                inbox.idle_lengths = None if lengths is None else np.asarray(lengths, float)
                inbox.idle_seq += 1
        self._wake.set()

    def on_run(self, run: dict[str, Any]) -> None:
        with self._lock:
            inbox = self._inbox
            if run.get("state") in ("running", "stopping"):
                inbox.run_id = int(run["id"])
                inbox.run_plan_id = int(run["plan_id"])
        self._wake.set()

    # -- rendering (the render thread only) ------------------------------------------------

    def _run(self) -> None:
        period = 1.0 / self.live_rate_hz
        due = time.monotonic()
        while not self._closing.is_set():
            busy = self._mode in ("live", "preview")
            self._wake.wait(period if busy else 0.5)
            self._wake.clear()
            # Bounded rate whatever wakes us (samples arriving faster are superseded), on a
            # fixed beat: a late wake-up is made up by the next frame, not added to it.
            now = time.monotonic()
            if now < due:
                self._closing.wait(due - now)
                now = time.monotonic()
            if self._closing.is_set():
                break
            due = due + period if now - due < period else now + period
            try:
                self.render_once(now)
            except Exception:
                log.exception("scene frame failed")
                self._closing.wait(0.5)

    def render_once(self, now: float | None = None) -> None:
        """Draw whatever is due: new plans, the live pose, the actual path, the preview."""
        now = time.monotonic() if now is None else now
        with self._lock:
            inbox = self._inbox
            plans, inbox.plans = inbox.plans, []
            sample, sample_seq = inbox.sample, inbox.sample_seq
            trail = list(inbox.trail or ())
            if inbox.trail is not None:
                inbox.trail.clear()
            state, run_id, run_plan_id = inbox.state, inbox.run_id, inbox.run_plan_id
            idle_pose, idle_lengths, idle_seq = inbox.idle_pose, inbox.idle_lengths, inbox.idle_seq
        for plan_id, plan in plans:
            self._add_plan(plan_id, plan)
        executing = state in ("executing", "stopping") and run_id is not None
        if run_id is not None and run_id != self._shown_run and executing:
            self._start_run(run_id, run_plan_id)
        # After a stop, a fault or an emergency stop the preview stays still: nothing should
        # look as if it moved.
        previewing = self._preview is not None and state in ("idle", "unhomed")
        mode = "live" if executing else ("preview" if previewing else "idle")
        with self.server.atomic():
            replay = self._replay.is_set()
            if replay:
                self._replay.clear()
            if mode != self._mode or (replay and mode == "preview"):
                self.ghost.set_visible(mode == "preview")
                if mode == "preview":
                    self._preview_started = now
                    self._preview_frame = -1
                self._mode = mode
            self._draw_live(now, sample, sample_seq, idle_pose, idle_lengths, idle_seq, executing)
            self._draw_trail(now, trail)
            if mode == "preview":
                self._draw_preview(now)
            self._draw_label(mode, run_id, sample)

    def _add_plan(self, plan_id: int, plan: Plan) -> None:
        """A new plan: its path is drawn and its preview computed (here, off the console)."""
        try:
            points = planned_points(plan)
        except Exception as exc:
            log.warning("plan %d: no path to draw (%s)", plan_id, exc)
            return
        self._plan_paths[plan_id] = points
        self._plan_paths.move_to_end(plan_id)
        while len(self._plan_paths) > PLAN_CACHE:
            self._plan_paths.popitem(last=False)
        try:
            self._preview = make_preview(plan_id, plan, self.geometry, self.preview_rate_hz)
        except Exception as exc:
            log.warning("plan %d: no preview (%s)", plan_id, exc)
            self._preview = None
        self._preview_started = time.monotonic()
        self._preview_frame = -1
        with self.server.atomic():
            self._show_planned(plan_id)
            if self._mode != "live":
                # The last run's path belongs to another plan: start clean for this one.
                self.trail.clear()

    def _show_planned(self, plan_id: int | None) -> None:
        points = None if plan_id is None else self._plan_paths.get(plan_id)
        if points is None or len(points) < 2:
            self.planned.visible = False
            self.planned_count = 0
            self._shown_plan = None
            return
        self.planned.points = polyline_segments(points).astype(np.float32)
        self.planned.visible = True
        self.planned_count = len(points)
        self._shown_plan = plan_id
        extent = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
        self.trail.spacing = max(extent / 4000.0, 1e-4)

    def _start_run(self, run_id: int, plan_id: int | None) -> None:
        self._shown_run = run_id
        with self.server.atomic():
            self.trail.clear()
            if plan_id is not None and plan_id != self._shown_plan:
                self._show_planned(plan_id)

    def _draw_live(
        self,
        now: float,
        sample: tuple[int, float, FloatArray, FloatArray | None] | None,
        sample_seq: int,
        idle_pose: FloatArray | None,
        idle_lengths: FloatArray | None,
        idle_seq: int,
        executing: bool,
    ) -> None:
        pose: FloatArray | None = None
        lengths: FloatArray | None = None
        if sample is not None and sample_seq != self._live_seq:
            self._live_seq = sample_seq
            _, _, lengths, pose = sample
            if pose is None:
                pose = self._forward(lengths)
        elif idle_pose is not None and idle_seq != self._idle_seq and not executing:
            self._idle_seq = idle_seq
            pose, lengths = idle_pose, idle_lengths
        if pose is None:
            return
        self.live.show(pose, lengths)
        self.live_frames += 1
        self._frames.append(now)

    def _forward(self, lengths: FloatArray) -> FloatArray | None:
        """FK of a sample that came without a pose, warm-started from the pose shown."""
        result = forward_kinematics(self.geometry, lengths, initial=self.live.pose)
        return np.asarray(result.poses[0]) if bool(result.converged[0]) else None

    def _draw_trail(self, now: float, trail: list[Any]) -> None:
        run = self._shown_run
        mine = [item for item in trail if run is None or item[0] == run]
        if mine:
            poses = np.array([np.full(6, np.nan) if p is None else p for _, _, p, _ in mine])
            missing = np.isnan(poses[:, 0])
            if missing.any():
                # One batched solve for the samples that came without a pose, all started
                # from the pose shown (samples of one frame lie close together).
                lengths = np.array([item[3] for item, m in zip(mine, missing, strict=True) if m])
                result = forward_kinematics(self.geometry, lengths, initial=self.live.pose)
                solved = np.asarray(result.poses, dtype=float)
                solved[~np.asarray(result.converged, dtype=bool)] = np.nan
                poses[missing] = solved
            poses = poses[np.isfinite(poses).all(axis=1)]
            if len(poses):
                self.trail.add(payload_to_gripper(self.geometry, poses)[:, :3])
        # 0.9: the loop's own period jitters; a strict test would skip every other chance.
        if now - self._last_trail >= 0.9 / TRAIL_RATE_HZ or self._mode != "live":
            self.trail.draw()
            self._last_trail = now

    def _draw_preview(self, now: float) -> None:
        preview = self._preview
        if preview is None or not self.server.get_clients():
            return  # nobody is watching: spend no time on it
        if now - self._last_preview < 0.9 / self.preview_rate_hz:
            return
        frame = preview.frame_at(now - self._preview_started)
        self._last_preview = now
        if frame == self._preview_frame:
            return
        self._preview_frame = frame
        self.ghost.show(preview.poses[frame], preview.lengths[frame])
        self.preview_frames += 1

    def _draw_label(
        self, mode: str, run_id: int | None, sample: tuple[int, float, Any, Any] | None
    ) -> None:
        if mode == "live":
            # No running clock here: a label is page layout in the viewer, dear at 30 Hz.
            t = 0.0 if sample is None else sample[1]
            text = f"run {run_id}" if t >= 0 else f"run {run_id} · to the start"
        elif mode == "preview" and self._preview is not None:
            text = f"preview of plan {self._preview.plan_id} ({self._preview.duration:.1f} s)"
        elif self._shown_plan is not None:
            text = f"plan {self._shown_plan}"
        else:
            text = "no plan"
        if text != self._label_text:
            self._label_text = text
            self.label.text = text

    # -- inspection and shutdown ------------------------------------------------------------

    def live_rate(self, window_s: float = 1.0) -> float:
        """Live frames per second over the last ``window_s`` seconds."""
        now = time.monotonic()
        recent = [t for t in list(self._frames) if now - t <= window_s]
        return len(recent) / window_s

    def describe(self) -> dict[str, Any]:
        """What the scene holds, read back from the viser handles (for GET /api/scene)."""
        legs = np.asarray(self.live.legs.points)
        planned = np.asarray(self.planned.points) if self.planned.visible else np.zeros((0, 2, 3))
        return {
            "enabled": True,
            "host": self.host,
            "port": self.port,
            "clients": len(self.server.get_clients()),
            "mode": self._mode,
            "plan_id": self._shown_plan,
            "run_id": self._shown_run,
            "nodes": {
                "grid": self.grid.visible,
                "base_segments": int(np.asarray(self.base.points).shape[0]),
                "payload_segments": int(np.asarray(self.live.outline.points).shape[0]),
                "gripper_frame": bool(self.live.gripper.show_axes),
                "legs": int(legs.shape[0]),
                "leg_lengths": [float(v) for v in np.linalg.norm(legs[:, 1] - legs[:, 0], axis=1)],
                "leg_colors": np.asarray(self.live.legs.colors)[:, 0].tolist(),
                "planned_segments": int(planned.shape[0]),
                "actual_points": self.trail.count,
                "actual_segments": self.trail.segment_count(),
                "preview_visible": bool(self.ghost.payload.visible),
            },
            "payload_position": [float(v) for v in np.asarray(self.live.payload.position)],
            "live_frames": self.live_frames,
            "preview_frames": self.preview_frames,
            "live_rate_hz": self.live_rate(),
        }

    def close(self) -> None:
        self._closing.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(2.0)
        self.server.stop()


def create_scene(config: ConsoleConfig, *, host: str, port: int) -> Scene:
    """The factory ``stewart serve`` calls: a running scene for this configuration."""
    scene = Scene(config.geometry, host=host, port=port)
    log.info("3D scene on http://%s:%d/", host, scene.port)
    return scene
