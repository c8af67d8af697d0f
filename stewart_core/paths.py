"""Gripper paths in {B} (SPEC §5, §8): frozen specs that sample poses in time and travel as JSON.

Every path gives the **gripper** pose ``[x, y, z, α, β, γ]`` (radians inside, as eq 19) at times
``0 ≤ t ≤ duration``; planners turn them into payload poses by eq 35
(:func:`payload_poses`). Planar paths (line, polyline, circle, spiral) lie at height ``z`` with
a fixed orientation ``roll_deg``/``pitch_deg``/``yaw_deg`` (the report's names: roll about z_B,
pitch about y_B, yaw about x_B, SPEC §2); timed waypoints carry a full pose per point.

JSON form: ``path.to_dict()`` gives ``{"type": "circle", "radius": 1.6, ...}`` and
:func:`path_from_dict` reads it back, refusing unknown types and fields, missing fields, wrong
types and out-of-range values with a :class:`~stewart_core.errors.ConfigError` naming the field
(``path.circle.radius = -1.0 must be > 0``).
"""

from __future__ import annotations

import csv
import io
import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .config import check_bounds, dataclass_kwargs
from .errors import ConfigError
from .geometry import PlatformGeometry
from .kinematics import gripper_to_payload

FloatArray = NDArray[np.float64]

#: Largest coordinate a path may use, in the geometry's unit: far beyond any stroke, it only
#: keeps nonsense (1e300) out of the arithmetic.
COORDINATE_LIMIT = 1.0e4
#: Longest path duration, seconds (about 11.6 days).
DURATION_LIMIT = 1.0e6
#: Most points a polyline or waypoint list may hold.
POINT_LIMIT = 100_000
#: Most turns a circle or spiral may make.
TURN_LIMIT = 1000.0

Orientation = tuple[float, float, float]


def _check_orientation(prefix: str, roll: float, pitch: float, yaw: float) -> None:
    check_bounds(f"{prefix}.roll_deg", roll, minval=-180.0, maxval=180.0)
    check_bounds(f"{prefix}.pitch_deg", pitch, minval=-90.0, maxval=90.0)
    check_bounds(f"{prefix}.yaw_deg", yaw, minval=-180.0, maxval=180.0)


def _check_point(name: str, point: Sequence[float], sizes: tuple[int, ...]) -> tuple[float, ...]:
    if isinstance(point, str | bytes) or not isinstance(point, Sequence) or len(point) not in sizes:
        sizes_text = " or ".join(str(s) for s in sizes)
        raise ConfigError(f"{name} = {point!r} must be a list of {sizes_text} numbers")
    values = []
    for i, v in enumerate(point):
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ConfigError(f"{name}[{i}] = {v!r} must be a number")
        check_bounds(f"{name}[{i}]", v, minval=-COORDINATE_LIMIT, maxval=COORDINATE_LIMIT)
        values.append(float(v))
    return tuple(values)


def _check_duration(name: str, value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"{name} = {value!r} must be a number")
    check_bounds(name, value, above=0.0, maxval=DURATION_LIMIT)
    return float(value)


@dataclass(frozen=True)
class GripperPath(ABC):
    """A timed gripper path in {B}. Subclasses are frozen dataclasses registered by ``type``."""

    type: ClassVar[str]

    @property
    @abstractmethod
    def duration(self) -> float:
        """Seconds from the first pose to the last."""

    @abstractmethod
    def _poses(self, t: FloatArray) -> FloatArray:
        """Gripper poses (N, 6) at times already clipped to [0, duration]."""

    def sample(self, t: ArrayLike) -> FloatArray:
        """Gripper poses ``[x, y, z, α, β, γ]`` (N, 6) at times t (clipped to [0, duration])."""
        times = np.clip(np.atleast_1d(np.asarray(t, dtype=float)), 0.0, self.duration)
        return self._poses(times)

    def knots(self) -> FloatArray:
        """Times where the path is not smooth (corners, waypoints), with 0 and the duration.

        Planners put segment points there, and the reference polyline keeps them exactly.
        """
        return np.array([0.0, self.duration])

    def reference_times(self, tolerance: float = 1e-6, max_points: int = 1_000_000) -> FloatArray:
        """Times (M,) at which the desired path, joined by chords, stays within ``tolerance``.

        SPEC §9 measures the path error against the desired path "densely sampled": this
        bisects a uniform sampling (which holds every knot) wherever a chord's midpoint is more
        than ``tolerance`` from the curve's point at the middle time. Only new midpoints are
        sampled, so a singular spot (the spiral's √α at α = 0) costs a few points per level.
        """
        start = np.unique(np.concatenate([np.linspace(0.0, self.duration, 257), self.knots()]))
        lo, hi = start[:-1], start[1:]
        p_lo, p_hi = self.sample(lo)[:, :3], self.sample(hi)[:, :3]
        kept: list[FloatArray] = [start]
        count = start.size
        for _ in range(48):
            mid = 0.5 * (lo + hi)
            p_mid = self.sample(mid)[:, :3]
            coarse = np.linalg.norm(p_mid - 0.5 * (p_lo + p_hi), axis=1) > tolerance
            coarse &= hi - lo > 1e-9 * self.duration
            if not coarse.any() or count >= max_points:
                break
            kept.append(mid[coarse])
            count += int(coarse.sum())
            lo, mid, hi = lo[coarse], mid[coarse], hi[coarse]
            p_lo, p_mid, p_hi = p_lo[coarse], p_mid[coarse], p_hi[coarse]
            lo, hi = np.concatenate([lo, mid]), np.concatenate([mid, hi])
            p_lo, p_hi = np.concatenate([p_lo, p_mid]), np.concatenate([p_mid, p_hi])
        return np.sort(np.concatenate(kept))

    def reference_points(self, tolerance: float = 1e-6) -> FloatArray:
        """The desired gripper positions (M, 3) at :meth:`reference_times`: a polyline."""
        return self.sample(self.reference_times(tolerance))[:, :3]

    def to_dict(self) -> dict[str, Any]:
        """JSON form: ``{"type": ..., field: value, ...}`` with tuples as lists."""
        out: dict[str, Any] = {"type": self.type}
        for f in fields(self):
            if f.init:
                out[f.name] = _jsonable(getattr(self, f.name))
        return out


def _jsonable(value: Any) -> Any:
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    return value


def payload_poses(geometry: PlatformGeometry, path: GripperPath, t: ArrayLike) -> FloatArray:
    """Payload poses (N, 6) that put the gripper on ``path`` at times t: eq 35."""
    return gripper_to_payload(geometry, path.sample(t))


def _planar(z: float, orientation: Orientation, xy: FloatArray) -> FloatArray:
    """Poses (N, 6) from planar positions (N, 2) or positions (N, 3) and one orientation."""
    poses = np.empty((xy.shape[0], 6))
    poses[:, : xy.shape[1]] = xy
    if xy.shape[1] == 2:
        poses[:, 2] = z
    poses[:, 3:] = np.radians(orientation)
    return poses


# -- polylines ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class PolylinePath(GripperPath):
    """Straight sides from corner to corner, each run at constant speed in its own duration.

    ``points``: (x, y) at height ``z``, or (x, y, z); ``durations``: one per side, seconds. The
    report's triangle (eq 36) is ``PolylinePath(((0, 0), (4, 4), (-4, 4), (0, 0)),
    (8.17, 9.72, 7.54))``.
    """

    type: ClassVar[str] = "polyline"

    points: tuple[tuple[float, ...], ...]
    durations: tuple[float, ...]
    z: float = 26.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0
    _corners: FloatArray = field(init=False, repr=False, compare=False)
    _times: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        name = f"path.{self.type}"
        points = _check_list(f"{name}.points", self.points, minimum=2)
        durations = _check_list(f"{name}.durations", self.durations, minimum=1)
        checked = tuple(
            _check_point(f"{name}.points[{i}]", p, (2, 3)) for i, p in enumerate(points)
        )
        if len({len(p) for p in checked}) != 1:
            raise ConfigError(f"{name}.points must all have 2 or all have 3 numbers")
        if len(durations) != len(checked) - 1:
            raise ConfigError(
                f"{name}.durations has {len(durations)} entries; "
                f"{len(checked)} points make {len(checked) - 1} sides"
            )
        times = tuple(_check_duration(f"{name}.durations[{i}]", d) for i, d in enumerate(durations))
        check_bounds(f"{name}.z", self.z, minval=-COORDINATE_LIMIT, maxval=COORDINATE_LIMIT)
        _check_orientation(name, self.roll_deg, self.pitch_deg, self.yaw_deg)
        object.__setattr__(self, "points", checked)
        object.__setattr__(self, "durations", times)
        corners = _planar(self.z, self.orientation, np.array(checked))[:, :3]
        object.__setattr__(self, "_corners", corners)
        object.__setattr__(self, "_times", np.concatenate([[0.0], np.cumsum(times)]))

    @property
    def orientation(self) -> Orientation:
        return (self.roll_deg, self.pitch_deg, self.yaw_deg)

    @property
    def duration(self) -> float:
        return float(self._times[-1])

    def knots(self) -> FloatArray:
        return self._times.copy()

    def corner_points(self) -> FloatArray:
        """The corners as gripper positions (K, 3)."""
        return self._corners.copy()

    def _poses(self, t: FloatArray) -> FloatArray:
        side = np.clip(
            np.searchsorted(self._times, t, side="right") - 1, 0, len(self.durations) - 1
        )
        fraction = (t - self._times[side]) / np.asarray(self.durations)[side]
        a, b = self._corners[side], self._corners[side + 1]
        xyz = a + (b - a) * fraction[:, None]
        return _planar(self.z, self.orientation, xyz)


def _check_list(name: str, value: Any, minimum: int) -> Sequence[Any]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence):
        raise ConfigError(f"{name} = {value!r} must be a list")
    if not minimum <= len(value) <= POINT_LIMIT:
        raise ConfigError(f"{name} must have {minimum} to {POINT_LIMIT} entries, got {len(value)}")
    return value


@dataclass(frozen=True)
class LinePath(PolylinePath):
    """A straight line from ``start`` to ``end`` in ``duration`` seconds (Algorithm 2's path).

    Built as a one-side polyline; its JSON form is ``{"type": "line", "start", "end",
    "duration", ...}``.
    """

    type: ClassVar[str] = "line"

    points: tuple[tuple[float, ...], ...] = field(init=False)
    durations: tuple[float, ...] = field(init=False)
    start: tuple[float, ...] = (0.0, 0.0)
    end: tuple[float, ...] = (1.0, 0.0)
    duration_s: float = 1.0

    def __post_init__(self) -> None:
        start = _check_point("path.line.start", self.start, (2, 3))
        end = _check_point("path.line.end", self.end, (2, 3))
        if len(start) != len(end):
            raise ConfigError("path.line.start and path.line.end must have the same length")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "end", end)
        object.__setattr__(self, "points", (start, end))
        duration = _check_duration("path.line.duration_s", self.duration_s)
        object.__setattr__(self, "duration_s", duration)
        object.__setattr__(self, "durations", (duration,))
        super().__post_init__()


# -- circle and spiral -------------------------------------------------------------------------


@dataclass(frozen=True)
class _RoundPath(GripperPath):
    """Shared fields of the circle and the spiral: centre, turns, start angle, height, attitude."""

    center: tuple[float, ...] = (0.0, 0.0)
    turns: float = 1.0
    start_angle_deg: float = 0.0
    duration_s: float = 10.0
    z: float = 26.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0

    def _check_round(self) -> None:
        name = f"path.{self.type}"
        object.__setattr__(self, "center", _check_point(f"{name}.center", self.center, (2,)))
        check_bounds(f"{name}.turns", self.turns, minval=-TURN_LIMIT, maxval=TURN_LIMIT)
        if self.turns == 0:
            raise ConfigError(f"{name}.turns must not be 0 (negative turns run clockwise)")
        check_bounds(f"{name}.start_angle_deg", self.start_angle_deg, minval=-360.0, maxval=360.0)
        _check_duration(f"{name}.duration_s", self.duration_s)
        check_bounds(f"{name}.z", self.z, minval=-COORDINATE_LIMIT, maxval=COORDINATE_LIMIT)
        _check_orientation(name, self.roll_deg, self.pitch_deg, self.yaw_deg)
        for f in fields(self):
            value = getattr(self, f.name)
            if f.init and isinstance(value, int) and not isinstance(value, bool):
                object.__setattr__(self, f.name, float(value))

    @property
    def duration(self) -> float:
        return float(self.duration_s)

    def _angle(self, t: FloatArray) -> FloatArray:
        """Swept angle |α(t)| = 2π·|turns|·t / duration (radians, from 0)."""
        result: FloatArray = (2.0 * math.pi * abs(self.turns) / self.duration_s) * t
        return result

    def _round_poses(self, swept: FloatArray, radius: FloatArray | float) -> FloatArray:
        direction = math.copysign(1.0, self.turns)
        angle = math.radians(self.start_angle_deg) + direction * swept
        xy = np.empty((swept.size, 2))
        xy[:, 0] = self.center[0] + radius * np.cos(angle)
        xy[:, 1] = self.center[1] + radius * np.sin(angle)
        return _planar(self.z, (self.roll_deg, self.pitch_deg, self.yaw_deg), xy)


@dataclass(frozen=True)
class CirclePath(_RoundPath):
    """x = c_x + r cos α, y = c_y + r sin α with α = α₀ + 2π·turns·t/T (eq 37, SPEC §8 case 2)."""

    type: ClassVar[str] = "circle"

    radius: float = 1.6

    def __post_init__(self) -> None:
        check_bounds("path.circle.radius", self.radius, above=0.0, maxval=COORDINATE_LIMIT)
        self._check_round()

    def _poses(self, t: FloatArray) -> FloatArray:
        return self._round_poses(self._angle(t), self.radius)


@dataclass(frozen=True)
class SpiralPath(_RoundPath):
    """R = r0·e^(growth·√α), α = 2π·turns·t/T (eq 38, SPEC §8 case 3 **[reconstructed]**).

    The report's spiral is r0 = 0.16, growth 1, three turns in 45 s: R grows from 0.16 to about
    12.3 in. α is the swept angle from the start; ``start_angle_deg`` only turns the spiral.
    """

    type: ClassVar[str] = "spiral"

    r0: float = 0.16
    growth: float = 1.0
    turns: float = 3.0
    duration_s: float = 45.0

    def __post_init__(self) -> None:
        check_bounds("path.spiral.r0", self.r0, above=0.0, maxval=COORDINATE_LIMIT)
        check_bounds("path.spiral.growth", self.growth, minval=0.0, maxval=10.0)
        self._check_round()
        end_radius = self.r0 * math.exp(self.growth * math.sqrt(2 * math.pi * abs(self.turns)))
        if not end_radius <= COORDINATE_LIMIT:
            raise ConfigError(
                f"path.spiral reaches radius {end_radius:.4g}, beyond {COORDINATE_LIMIT:g}"
            )

    def _poses(self, t: FloatArray) -> FloatArray:
        swept = self._angle(t)
        return self._round_poses(swept, self.r0 * np.exp(self.growth * np.sqrt(swept)))


# -- timed waypoints ---------------------------------------------------------------------------

WAYPOINT_COLUMNS = ("t", "x", "y", "z", "roll_deg", "pitch_deg", "yaw_deg")


@dataclass(frozen=True)
class WaypointsPath(GripperPath):
    """Timed 6-DOF waypoints ``(t, x, y, z, roll_deg, pitch_deg, yaw_deg)`` joined in time.

    ``interpolation`` "linear" (straight in pose space between waypoints; every waypoint is a
    knot) or "cubic" (a C² cubic spline per coordinate, clamped: it starts and ends at rest).
    Times must increase strictly; the path's t = 0 is the first waypoint's time.
    """

    type: ClassVar[str] = "waypoints"

    waypoints: tuple[tuple[float, ...], ...] = ()
    interpolation: str = "linear"
    _times: FloatArray = field(init=False, repr=False, compare=False)
    _values: FloatArray = field(init=False, repr=False, compare=False)
    _spline: Callable[[FloatArray], FloatArray] | None = field(
        init=False, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        name = "path.waypoints"
        rows = _check_list(f"{name}.waypoints", self.waypoints, minimum=2)
        checked = tuple(
            _check_point(f"{name}.waypoints[{i}]", row, (7,)) for i, row in enumerate(rows)
        )
        for i, row in enumerate(checked):
            _check_orientation(f"{name}.waypoints[{i}]", *row[4:7])
        if self.interpolation not in ("linear", "cubic"):
            raise ConfigError(
                f"{name}.interpolation = {self.interpolation!r} must be 'linear' or 'cubic'"
            )
        table = np.array(checked)
        steps = np.diff(table[:, 0])
        if not (steps > 0).all():
            bad = int(np.argmin(steps > 0)) + 1
            raise ConfigError(f"{name}.waypoints[{bad}]: times must increase strictly")
        times = table[:, 0] - table[0, 0]
        _check_duration(f"{name} duration", float(times[-1]))
        values = table[:, 1:].copy()
        values[:, 3:] = np.radians(values[:, 3:])
        object.__setattr__(self, "waypoints", checked)
        object.__setattr__(self, "_times", times)
        object.__setattr__(self, "_values", values)
        spline = None
        if self.interpolation == "cubic":
            from scipy.interpolate import CubicSpline

            spline = CubicSpline(times, values, bc_type="clamped")
        object.__setattr__(self, "_spline", spline)

    @classmethod
    def from_csv(cls, source: str | Path, interpolation: str = "linear") -> WaypointsPath:
        """Read waypoints from CSV text or a file: seven numeric columns in the order of
        :data:`WAYPOINT_COLUMNS`, an optional header line naming them."""
        if isinstance(source, Path) or (isinstance(source, str) and "\n" not in source):
            try:
                text = Path(source).read_text()
            except OSError as exc:
                raise ConfigError(f"{source}: {exc.strerror}") from None
        else:
            text = source
        rows: list[tuple[float, ...]] = []
        for number, row in enumerate(csv.reader(io.StringIO(text)), start=1):
            if not row or all(not cell.strip() for cell in row):
                continue
            cells = [cell.strip() for cell in row]
            if number == 1 and tuple(cells) == WAYPOINT_COLUMNS:
                continue
            if len(cells) != len(WAYPOINT_COLUMNS):
                raise ConfigError(
                    f"waypoints CSV line {number}: expected 7 columns, got {len(cells)}"
                )
            try:
                rows.append(tuple(float(cell) for cell in cells))
            except ValueError:
                raise ConfigError(f"waypoints CSV line {number}: not all numbers: {row}") from None
        return cls(waypoints=tuple(rows), interpolation=interpolation)

    @property
    def duration(self) -> float:
        return float(self._times[-1])

    def knots(self) -> FloatArray:
        if self.interpolation == "linear":
            return self._times.copy()
        return super().knots()

    def _poses(self, t: FloatArray) -> FloatArray:
        if self._spline is not None:
            return np.asarray(self._spline(t), dtype=float)
        out = np.empty((t.size, 6))
        for column in range(6):
            out[:, column] = np.interp(t, self._times, self._values[:, column])
        return out


# -- JSON --------------------------------------------------------------------------------------

PATH_TYPES: dict[str, type[GripperPath]] = {
    cls.type: cls for cls in (LinePath, PolylinePath, CirclePath, SpiralPath, WaypointsPath)
}


def path_from_dict(data: Mapping[str, Any]) -> GripperPath:
    """The path a JSON object describes (the inverse of ``to_dict``).

    Raises:
        ConfigError: not an object, unknown ``type``, unknown or missing field, a value of the
            wrong type or out of range — the message names the field.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f"path must be an object, got {type(data).__name__}")
    kind = data.get("type")
    if kind not in PATH_TYPES:
        raise ConfigError(f"path.type = {kind!r} must be one of {sorted(PATH_TYPES)}")
    cls = PATH_TYPES[kind]
    return cls(**dataclass_kwargs(f"path.{kind}", cls, data, ignore=("type",)))
