"""A plan's exact leg motion → forward kinematics → the gripper path it draws (SPEC §9).

:func:`simulate` samples the quantized leg motion of a :class:`~stewart_core.plan.Plan` (the same
constant-acceleration pieces the emulator integrates), solves Algorithm 1 at every sample, and
puts the actual gripper point (eq 35: ᴮT_P·ᴾT_G) next to the desired one. :func:`track` does the
same for any timed leg lengths — the positions the indexers report during a run.
:func:`tracking_errors` gives SPEC §9's figures: the **path error** (distance from each actual
point to the nearest point of the desired path, densely sampled) and, separately, the **timing
error** (distance to the desired point at the same time).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .geometry import PlatformGeometry
from .kinematics import forward_kinematics, payload_to_gripper
from .paths import GripperPath, path_from_dict, payload_poses
from .plan import Plan

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: SPEC §9: sample at least this often and at least this many times.
MIN_RATE_HZ = 100.0
MIN_SAMPLES = 1000


@dataclass(frozen=True)
class Simulation:
    """Samples of one motion, all arrays with N rows.

    times: plan time (s); path_times: the path's own time, ``times − path_start``; lengths (N, 6)
    and velocities (N, 6, rev/s, None for reported runs); payload (N, 6) poses by FK;
    converged (N,) FK flags; actual and desired (N, 3) gripper points (desired at the same
    path time).
    """

    times: FloatArray
    path_times: FloatArray
    lengths: FloatArray
    velocities: FloatArray | None
    payload: FloatArray
    converged: BoolArray
    actual: FloatArray
    desired: FloatArray


def sample_times(start: float, end: float, rate_hz: float = MIN_RATE_HZ) -> FloatArray:
    """Uniform times over [start, end] at ≥ ``rate_hz`` (≥ 100 Hz) and ≥ 1,000 samples (SPEC §9)."""
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        raise ValueError(f"rate_hz = {rate_hz!r} must be a positive number")
    rate = max(rate_hz, MIN_RATE_HZ)
    count = max(MIN_SAMPLES, math.ceil((end - start) * rate) + 1)
    return np.linspace(start, end, count)


def track(
    geometry: PlatformGeometry,
    path: GripperPath,
    path_times: ArrayLike,
    lengths: ArrayLike,
    *,
    times: ArrayLike | None = None,
    velocities: FloatArray | None = None,
) -> Simulation:
    """FK (Algorithm 1) of timed leg lengths and the desired gripper points at those times.

    Each sample's Newton iteration starts from the payload pose the path asks for at that time
    (the best guess there is); any sample that fails from there is retried sample to sample,
    from the previous sample's solution, before it is reported not converged.
    """
    tp = np.asarray(path_times, dtype=float)
    measured = np.asarray(lengths, dtype=float)
    wanted = payload_poses(geometry, path, tp)
    result = forward_kinematics(geometry, measured, initial=wanted)
    poses, converged = result.poses.copy(), result.converged.copy()
    for n in np.nonzero(~converged)[0]:
        if n == 0:
            continue
        retry = forward_kinematics(geometry, measured[n], initial=poses[n - 1])
        if retry.converged[0]:
            poses[n], converged[n] = retry.poses[0], True
    actual = payload_to_gripper(geometry, poses)[:, :3]
    desired = path.sample(tp)[:, :3]
    return Simulation(
        times=tp.copy() if times is None else np.asarray(times, dtype=float),
        path_times=tp,
        lengths=measured,
        velocities=velocities,
        payload=poses,
        converged=converged,
        actual=actual,
        desired=desired,
    )


def plan_path(plan: Plan) -> GripperPath:
    """The gripper path a plan follows, from its JSON form."""
    return path_from_dict(plan.path)


def simulate(
    plan: Plan,
    geometry: PlatformGeometry,
    rate_hz: float = MIN_RATE_HZ,
    *,
    path: GripperPath | None = None,
) -> Simulation:
    """Sample ``plan``'s exact quantized leg motion from the path's start to the plan's end.

    ``rate_hz`` is raised to SPEC §9's minimum of 100 Hz and 1,000 samples.
    """
    times = sample_times(plan.path_start, plan.duration, rate_hz)
    path = path or plan_path(plan)
    return track(
        geometry,
        path,
        times - plan.path_start,
        plan.leg_lengths(times),
        times=times,
        velocities=plan.leg_velocities(times),
    )


@dataclass(frozen=True)
class TrackingErrors:
    """SPEC §9's figures in the geometry's length unit, over ``samples`` samples.

    path_error_*: 3-D distance to the nearest point of the desired path. timing_error_*: to
    the desired point at the same time. plane_error_*: the path error seen in the x–y plane
    of {B} only (the plane of the report's Figures 8, 10, 12, where its figures were read);
    None unless asked for. worst_time: plan time of the largest path error.
    """

    path_error_avg: float
    path_error_max: float
    timing_error_avg: float
    timing_error_max: float
    samples: int
    worst_time: float
    plane_error_avg: float | None = None
    plane_error_max: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def distance_to_polyline(points: ArrayLike, polyline: ArrayLike, neighbours: int = 2) -> FloatArray:
    """Distance from each point (N, D) to the polyline through ``polyline`` (M, D).

    The nearest point lies on a chord next to one of the nearest vertices when the polyline is
    dense (as :meth:`GripperPath.reference_points` makes it): a k-d tree finds ``neighbours``
    vertices, and the chords on both sides of each are measured exactly.
    """
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=float)
    line = np.asarray(polyline, dtype=float)
    if line.shape[0] == 1:
        result: FloatArray = np.linalg.norm(p - line[0], axis=1)
        return result
    k = min(neighbours, line.shape[0])
    _, nearest = cKDTree(line).query(p, k=k)
    nearest = np.asarray(nearest).reshape(p.shape[0], k)
    chords = np.concatenate([nearest - 1, nearest], axis=1)
    chords = np.clip(chords, 0, line.shape[0] - 2)
    a = line[chords]
    ab = line[chords + 1] - a
    ap = p[:, None, :] - a
    length2 = np.einsum("nkj,nkj->nk", ab, ab)
    u = np.einsum("nkj,nkj->nk", ap, ab) / np.where(length2 > 0, length2, 1.0)
    u = np.clip(u, 0.0, 1.0)
    gap = ap - u[..., None] * ab
    distance: FloatArray = np.sqrt(np.einsum("nkj,nkj->nk", gap, gap).min(axis=1))
    return distance


def tracking_errors(
    simulation: Simulation,
    path: GripperPath,
    *,
    tolerance: float = 1e-6,
    plane: bool = False,
) -> TrackingErrors:
    """Path error (avg, max) against ``path`` densely sampled, and the timing error (SPEC §9).

    ``tolerance``: how close the reference polyline stays to the curve
    (:meth:`GripperPath.reference_points`); it bounds the error this adds to the figures.
    ``plane``: also measure the path error in the x–y plane.
    """
    reference = path.reference_points(tolerance)
    path_error = distance_to_polyline(simulation.actual, reference)
    timing_error = np.linalg.norm(simulation.actual - simulation.desired, axis=1)
    worst = int(np.argmax(path_error))
    plane_error = None
    if plane:
        plane_error = distance_to_polyline(simulation.actual[:, :2], reference[:, :2])
    return TrackingErrors(
        path_error_avg=float(path_error.mean()),
        path_error_max=float(path_error.max()),
        timing_error_avg=float(timing_error.mean()),
        timing_error_max=float(timing_error.max()),
        samples=int(path_error.size),
        worst_time=float(simulation.times[worst]),
        plane_error_avg=None if plane_error is None else float(plane_error.mean()),
        plane_error_max=None if plane_error is None else float(plane_error.max()),
    )
