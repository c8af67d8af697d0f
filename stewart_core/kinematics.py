"""Inverse (eq 5–16) and forward (Algorithm 1, eq 18–29) kinematics, batched over poses.

Poses are ``[x, y, z, α, β, γ]`` of {P} in {B} (eq 19): position in the geometry's unit, then
the report's roll α about z, pitch β about y, yaw γ about x, in radians (eq 17).
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, overload

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .geometry import PlatformGeometry
from .rotation import rpy_matrix

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]


def _as_batch(values: ArrayLike, name: str) -> tuple[FloatArray, bool]:
    """(N, 6) float array and whether the input was a single (6,) row."""
    array = np.asarray(values, dtype=float)
    single = array.ndim == 1
    if single:
        array = array[None, :]
    if array.ndim != 2 or array.shape[1] != 6:
        raise ValueError(f"{name} must have shape (N, 6) or (6,), got {np.shape(values)}")
    return array, single


def _rotation_terms(
    alpha: FloatArray, beta: FloatArray, gamma: FloatArray
) -> tuple[FloatArray, ...]:
    """Eq 17 entry by entry: r11, r12, r13, r21, r22, r23, r31, r32, r33, then cα, sα, cβ, sβ·sγ."""
    ca, sa = np.cos(alpha), np.sin(alpha)
    cb, sb = np.cos(beta), np.sin(beta)
    cg, sg = np.cos(gamma), np.sin(gamma)
    sbsg, sbcg = sb * sg, sb * cg
    return (
        ca * cb,
        ca * sbsg - sa * cg,
        ca * sbcg + sa * sg,
        sa * cb,
        sa * sbsg + ca * cg,
        sa * sbcg - ca * sg,
        -sb,
        cb * sg,
        cb * cg,
        ca,
        sa,
        cb,
        sbsg,
    )


def _squared_lengths(geometry: PlatformGeometry, p: FloatArray) -> FloatArray:
    """l_i² by eq 16 in leg-major layout: p (N, 6) → (6, N)."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    r11, r12, _, r21, r22, _, r31, r32, *_ = _rotation_terms(p[:, 3], p[:, 4], p[:, 5])
    px2 = 2.0 * geometry.payload_points[:, 0:1]
    py2 = 2.0 * geometry.payload_points[:, 1:2]
    bx, by = geometry.base_points[:, 0:1], geometry.base_points[:, 1:2]
    radii = geometry.payload_radius**2 + geometry.base_radius**2
    sq = (x * x + y * y + z * z + radii) - 2.0 * (x * bx + y * by)
    sq += (r11 * px2 + r12 * py2) * (x - bx)
    sq += (r21 * px2 + r22 * py2) * (y - by)
    sq += (r31 * px2 + r32 * py2) * z
    return sq


# Poses per pass: keeps the (6, chunk) temporaries in cache.
_IK_CHUNK = 8192


def inverse_kinematics(geometry: PlatformGeometry, poses: ArrayLike) -> FloatArray:
    """Leg lengths l_i of payload poses by the closed form of eq 16.

    l_i² = x² + y² + z² + r_P² + r_B² + 2(r11 p_ix + r12 p_iy)(x − b_ix)
           + 2(r21 p_ix + r22 p_iy)(y − b_iy) + 2(r31 p_ix + r32 p_iy) z − 2(x b_ix + y b_iy)

    Args:
        poses: (N, 6) or (6,), finite.
    Returns:
        (N, 6) or (6,) leg lengths, matching the input's shape.
    Raises:
        ValueError: wrong shape or a non-finite value.

    Example: ``inverse_kinematics(PlatformGeometry(), [0, 0, 20, 0, 0, 0])`` gives six equal
    legs of about 22.98 in.
    """
    p, single = _as_batch(poses, "poses")
    if not np.isfinite(p).all():
        raise ValueError("poses must be finite (found NaN or infinity)")
    lengths = np.empty_like(p)
    for lo in range(0, p.shape[0], _IK_CHUNK):
        sq = _squared_lengths(geometry, p[lo : lo + _IK_CHUNK])
        np.maximum(sq, 0.0, out=sq)
        lengths[lo : lo + _IK_CHUNK] = np.sqrt(sq, out=sq).T
    return lengths[0] if single else lengths


def leg_vectors(geometry: PlatformGeometry, poses: ArrayLike) -> FloatArray:
    """ᴮq_i = d + R·ᴾp_i − ᴮb_i for each leg (eq 5–10): shape (N, 6, 3) or (6, 3)."""
    p, single = _as_batch(poses, "poses")
    r = rpy_matrix(p[:, 3], p[:, 4], p[:, 5])
    q = p[:, None, :3] + np.einsum("nij,kj->nki", r, geometry.payload_points)
    q -= geometry.base_points[None, :, :]
    result: FloatArray = q[0] if single else q
    return result


@dataclass(frozen=True)
class Violation:
    """One leg breaking one limit at one pose: ``excess`` is how far past ``bound`` it is."""

    pose_index: int
    leg: int
    limit: str
    value: float
    bound: float

    @property
    def excess(self) -> float:
        return abs(self.value - self.bound)

    @property
    def unit(self) -> str:
        return "deg" if self.limit.startswith("joint_cone") else "len"

    def describe(self, length_unit: str = "in") -> str:
        unit = "°" if self.unit == "deg" else f" {length_unit}"
        what = {
            "stroke_min": "stroke min",
            "stroke_max": "stroke max",
            "joint_cone_base": "joint cone (base end)",
            "joint_cone_payload": "joint cone (payload end)",
        }[self.limit]
        verb = "reaches" if self.unit == "len" else "tilts"
        return f"leg {self.leg} {verb} {self.value:.4g}{unit}; {what} {self.bound:.4g}{unit}"

    def to_dict(self) -> dict[str, float | int | str]:
        return {
            "pose_index": self.pose_index,
            "leg": self.leg,
            "limit": self.limit,
            "value": self.value,
            "bound": self.bound,
            "excess": self.excess,
        }


@dataclass(frozen=True)
class LimitReport:
    """Per-pose, per-leg limit state of a batch of poses (SPEC §1 stroke and joint cone).

    lengths, base_cone_deg, payload_cone_deg: (N, 6). within_limits: (N,).
    """

    lengths: FloatArray
    base_cone_deg: FloatArray
    payload_cone_deg: FloatArray
    leg_min: float
    leg_max: float
    joint_cone_deg: float

    @property
    def within_limits(self) -> BoolArray:
        stroke = (self.lengths >= self.leg_min) & (self.lengths <= self.leg_max)
        cone = (self.base_cone_deg <= self.joint_cone_deg) & (
            self.payload_cone_deg <= self.joint_cone_deg
        )
        result: BoolArray = np.all(stroke & cone, axis=1)
        return result

    def violations(self, limit: int | None = None) -> list[Violation]:
        """Every (pose, leg, limit) broken, in pose order; at most ``limit`` entries."""
        checks = [
            ("stroke_min", self.lengths, self.lengths < self.leg_min, self.leg_min),
            ("stroke_max", self.lengths, self.lengths > self.leg_max, self.leg_max),
            (
                "joint_cone_base",
                self.base_cone_deg,
                self.base_cone_deg > self.joint_cone_deg,
                self.joint_cone_deg,
            ),
            (
                "joint_cone_payload",
                self.payload_cone_deg,
                self.payload_cone_deg > self.joint_cone_deg,
                self.joint_cone_deg,
            ),
        ]
        found: list[Violation] = []
        for name, values, broken, bound in checks:
            for n, leg in zip(*np.nonzero(broken), strict=True):
                found.append(Violation(int(n), int(leg) + 1, name, float(values[n, leg]), bound))
        found.sort(key=lambda v: (v.pose_index, v.leg))
        return found if limit is None else found[:limit]


def check_limits(geometry: PlatformGeometry, poses: ArrayLike) -> LimitReport:
    """Stroke and joint-cone state of every leg at every pose (SPEC §1).

    The joint cone angle at the base end is the angle between ᴮq_i and z_B; at the payload end,
    between ᴮq_i and the payload normal z_P = R·e_z (third column of eq 17).
    """
    p, _ = _as_batch(poses, "poses")
    if not np.isfinite(p).all():
        raise ValueError("poses must be finite (found NaN or infinity)")
    q = leg_vectors(geometry, p)
    lengths = np.linalg.norm(q, axis=2)
    safe = np.where(lengths > 0, lengths, 1.0)
    r = rpy_matrix(p[:, 3], p[:, 4], p[:, 5])
    normal = r[:, :, 2]
    cos_base = q[:, :, 2] / safe
    cos_payload = np.einsum("nkj,nj->nk", q, normal) / safe
    return LimitReport(
        lengths=lengths,
        base_cone_deg=np.degrees(np.arccos(np.clip(cos_base, -1.0, 1.0))),
        payload_cone_deg=np.degrees(np.arccos(np.clip(cos_payload, -1.0, 1.0))),
        leg_min=geometry.leg_min,
        leg_max=geometry.leg_max,
        joint_cone_deg=geometry.joint_cone_deg,
    )


# -- Forward kinematics -------------------------------------------------------------------------


@dataclass(frozen=True)
class ForwardResult:
    """Result of :func:`forward_kinematics` for a batch of N length sets.

    poses: (N, 6) — the solution where ``converged``, otherwise the last iterate (do not use).
    converged: (N,) — True only where the pose was verified to reproduce the lengths by IK.
    iterations: (N,) Newton iterations taken.
    residual: (N,) max |IK(pose) − l| over the six legs, in the length unit (inf if non-finite).
    """

    poses: FloatArray
    converged: BoolArray
    iterations: IntArray
    residual: FloatArray


def fk_residual_and_jacobian(
    geometry: PlatformGeometry, poses: FloatArray, lengths: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """f_i(a) of eq 18 and its analytic Jacobian A_ij = ∂f_i/∂a_j, eq 20–29, batch-last.

    With x_i = x − b_ix, y_i = y − b_iy, z_i = z and [u_i, v_i, w_i] = R·ᴾp_i:
    ∂f/∂x = 2(x_i + u_i), ∂f/∂y = 2(y_i + v_i), ∂f/∂z = 2(z_i + w_i),
    ∂f/∂α = 2(−x_i v_i + y_i u_i), ∂f/∂β = 2[(x_i cα + y_i sα) w_i − (p_ix cβ + p_iy sβ sγ) z_i],
    ∂f/∂γ = 2 p_iy (x_i r13 + y_i r23 + z_i r33).

    Args:
        poses: (6, N) — one pose per column.
        lengths: (6, N) — one length set per column.
    Returns:
        f (6, N) and A (6, 6, N), A[i, j] = ∂f_i/∂a_j.
    """
    x, y, z, alpha, beta, gamma = poses
    terms = _rotation_terms(alpha, beta, gamma)
    r11, r12, r13, r21, r22, r23, r31, r32, r33, ca, sa, cb, sbsg = terms
    px, py = geometry.payload_points[:, 0:1], geometry.payload_points[:, 1:2]
    xi = x - geometry.base_points[:, 0:1]
    yi = y - geometry.base_points[:, 1:2]
    zi = z
    u = r11 * px + r12 * py
    v = r21 * px + r22 * py
    w = r31 * px + r32 * py
    qx, qy, qz = xi + u, yi + v, zi + w
    f = qx * qx + qy * qy + qz * qz - lengths * lengths
    jac = np.empty((6, 6, poses.shape[1]))
    jac[:, 0] = 2.0 * qx
    jac[:, 1] = 2.0 * qy
    jac[:, 2] = 2.0 * qz
    jac[:, 3] = 2.0 * (yi * u - xi * v)
    jac[:, 4] = 2.0 * ((xi * ca + yi * sa) * w - (px * cb + py * sbsg) * zi)
    jac[:, 5] = 2.0 * py * (xi * r13 + yi * r23 + zi * r33)
    return f, jac


def _residual(geometry: PlatformGeometry, poses: FloatArray, lengths: FloatArray) -> FloatArray:
    """f_i(a) of eq 18 alone, batch-last: poses and lengths (6, N) → (6, N)."""
    sq = _squared_lengths(geometry, poses.T)
    result: FloatArray = sq - lengths * lengths
    return result


def _lu_solve(
    jac: FloatArray, rhs: FloatArray, *, shared: bool = False
) -> tuple[FloatArray, BoolArray]:
    """Solve A·δa = B per item by LU decomposition (LAPACK gesv): jac (M, 6, 6), rhs (M, 6).

    With ``shared`` one matrix ``jac[0]`` serves every right-hand side (factored once).
    Returns δa (M, 6) and a flag per item, False where A is exactly singular.
    """
    if shared:
        try:
            delta: FloatArray = np.linalg.solve(jac[0], rhs.T).T
            return delta, np.ones(len(rhs), dtype=bool)
        except np.linalg.LinAlgError:
            return np.zeros_like(rhs), np.zeros(len(rhs), dtype=bool)
    try:
        solved = np.asarray(np.linalg.solve(jac, rhs[:, :, None])[:, :, 0], dtype=np.float64)
        return solved, np.ones(len(rhs), dtype=np.bool_)
    except np.linalg.LinAlgError:
        delta = np.zeros_like(rhs)
        ok = np.ones(len(rhs), dtype=bool)
        for n in range(len(rhs)):
            try:
                delta[n] = np.linalg.solve(jac[n], rhs[n])
            except np.linalg.LinAlgError:
                ok[n] = False
        return delta, ok


def hadamard_ratio(jac: FloatArray, det: FloatArray) -> FloatArray:
    """|det A| / Π‖A_:j‖ per item (M,), in [0, 1]: 0 singular, tiny ill-conditioned.

    Independent of the columns' units (length vs angle), unlike a plain determinant.
    ``jac`` is batch-last (6, 6, M) and ``det`` its determinants (M,).
    """
    norms = np.sqrt((jac**2).sum(axis=0)).prod(axis=0)
    ratio: FloatArray = np.divide(np.abs(det), norms, out=np.zeros(len(det)), where=norms > 0)
    return ratio


@dataclass(frozen=True)
class _Tolerances:
    tol_f: float
    tol_a: float
    max_iterations: int
    min_hadamard_ratio: float
    verify_tol: float


# Items per pass: small enough for the temporaries to stay in cache.
_CHUNK = 4096


def forward_kinematics(
    geometry: PlatformGeometry,
    lengths: ArrayLike,
    initial: ArrayLike | None = None,
    *,
    tol_f: float = 1e-10,
    tol_a: float = 1e-12,
    max_iterations: int = 30,
    min_hadamard_ratio: float = 1e-10,
    verify_tol: float = 1e-7,
) -> ForwardResult:
    """Payload poses from leg lengths by Newton–Raphson, Algorithm 1 (eq 18–29), batched.

    For each item: start from ``initial`` (one pose, or one per item; the home pose when None),
    then repeat — compute f_i (eq 18); stop when Σ|f_i| < ``tol_f``; compute A_ij (eq 20–29) and
    LU-solve A·δa = −f; a ← a + δa; stop when Σ|δa_j| < ``tol_a`` — for at most
    ``max_iterations`` solves.

    An item is reported not converged when its lengths or start are non-finite or not positive,
    its Jacobian is singular, an iterate turns non-finite, the cap is reached, the Jacobian of
    its last step (of the start when that needs no step) is ill-conditioned
    (:func:`hadamard_ratio` below ``min_hadamard_ratio``), or — the final guard — IK (eq 16)
    of the result misses the lengths by more than ``verify_tol``. A pose with ``converged``
    True always reproduces its lengths.

    Args:
        lengths: (N, 6) or (6,).
        initial: (6,) or (N, 6) starting poses.
    Returns:
        ForwardResult with (N, …) arrays (N = 1 for a single (6,) input).
    """
    lengths_b, _ = _as_batch(lengths, "lengths")
    n_items = lengths_b.shape[0]
    start = geometry.home if initial is None else np.asarray(initial, dtype=float)
    if start.shape not in ((6,), (n_items, 6)):
        raise ValueError(f"initial must have shape (6,) or ({n_items}, 6), got {start.shape}")
    if max_iterations < 1:
        raise ValueError("max_iterations must be >= 1")
    options = _Tolerances(tol_f, tol_a, max_iterations, min_hadamard_ratio, verify_tol)
    if n_items == 1:
        # One item: plain floats beat a dozen tiny array operations per iteration.
        pose, ok, count, res = _newton_single(geometry, lengths_b[0], start.reshape(6), options)
        return ForwardResult(
            poses=pose[None, :],
            converged=np.array([ok]),
            iterations=np.array([count], dtype=np.int64),
            residual=np.array([res]),
        )
    poses = np.empty((n_items, 6))
    converged = np.zeros(n_items, dtype=bool)
    iterations = np.zeros(n_items, dtype=np.int64)
    residual = np.full(n_items, np.inf)
    start = np.broadcast_to(start, (n_items, 6))
    for lo in range(0, n_items, _CHUNK):
        hi = min(lo + _CHUNK, n_items)
        chunk = _newton_chunk(geometry, lengths_b[lo:hi], start[lo:hi], options)
        poses[lo:hi], converged[lo:hi], iterations[lo:hi], residual[lo:hi] = chunk
    return ForwardResult(poses=poses, converged=converged, iterations=iterations, residual=residual)


def _newton_chunk(
    geometry: PlatformGeometry,
    lengths: FloatArray,
    start: FloatArray,
    options: _Tolerances,
) -> tuple[FloatArray, BoolArray, IntArray, FloatArray]:
    """Algorithm 1 on one chunk of items; see :func:`forward_kinematics`.

    Items still iterating form a working set, batch-last. Finished items stay in it, masked,
    until a quarter of it has finished: compacting every pass costs more than the few
    columns it saves, since most items finish on the same pass.
    """
    tol_f, tol_a, max_iterations = options.tol_f, options.tol_a, options.max_iterations
    count = lengths.shape[0]
    poses = np.array(start.T, dtype=float)  # (6, M): batch-last for fast elementwise work
    targets = np.ascontiguousarray(lengths.T)
    iterations = np.zeros(count, dtype=np.int64)
    residual = np.full(count, np.inf)
    ratio = np.zeros(count)  # Hadamard ratio of the Jacobian of each item's last step
    failed = ~(np.isfinite(targets).all(axis=0) & np.isfinite(poses).all(axis=0))
    failed |= ~(targets > 0).all(axis=0)
    done = np.zeros(count, dtype=bool)
    work = np.nonzero(~failed)[0]
    a, t = poses[:, work], targets[:, work]
    live = np.ones(work.size, dtype=bool)
    settled = np.zeros(work.size, dtype=bool)
    steps = np.zeros(work.size, dtype=np.int64)
    step_ratio = np.zeros(work.size)
    # A = ∂f/∂a depends on a only, so items that start from one pose share the first Jacobian:
    # factor it once (a cold start from home is the common case).
    shared_start = work.size > 1 and bool((a == a[:, :1]).all())
    for sweep in range(max_iterations + 1):
        if work.size == 0:
            break
        shared = shared_start and sweep == 0
        if shared:
            f = _residual(geometry, a, t)
            _, jac = fk_residual_and_jacobian(geometry, a[:, :1], t[:, :1])
        else:
            f, jac = fk_residual_and_jacobian(geometry, a, t)
        finish = live & ((np.abs(f).sum(axis=0) < tol_f) | settled)
        if finish.any():
            if sweep == 0:  # the start solves it: no step was taken, judge the start
                step_ratio[finish] = _conditioning(jac[:, :, :1] if shared else jac[:, :, finish])
            index = work[finish]
            reached = np.sqrt(np.maximum(f[:, finish] + t[:, finish] ** 2, 0.0))
            residual[index] = np.abs(reached - t[:, finish]).max(axis=0)
            ratio[index] = step_ratio[finish]
            done[index] = True
            live &= ~finish
        if sweep == max_iterations or not live.any():
            break
        if shared:
            delta, solvable = _lu_solve(jac.transpose(2, 0, 1), -f.T, shared=True)
            delta = delta.T
            step_ratio[:] = _conditioning(jac)[0]
        else:
            delta, det, solvable = block_lu_solve(jac, -f)
            step_ratio = hadamard_ratio(jac, det)
        finite = solvable & np.isfinite(delta).all(axis=0)
        failed[work[live & ~finite]] = True
        live &= finite
        a += np.where(live, delta, 0.0)
        steps += live
        # A step below tol_a ends the item; one more pass evaluates f at its final pose.
        settled = np.abs(delta).sum(axis=0) < tol_a
        if np.count_nonzero(live) < 0.75 * work.size:
            poses[:, work], iterations[work] = a, steps
            work, a, t = work[live], a[:, live], t[:, live]
            settled, steps, step_ratio = settled[live], steps[live], step_ratio[live]
            live = np.ones(work.size, dtype=bool)
    poses[:, work], iterations[work] = a, steps
    result = np.ascontiguousarray(poses.T)
    solved = done & ~failed
    converged = solved & (residual <= options.verify_tol) & (ratio >= options.min_hadamard_ratio)
    # Final guard for the rest: IK (eq 16) of the last iterate, for the residual they report.
    unchecked = ~solved & np.isfinite(result).all(axis=1) & np.isfinite(lengths).all(axis=1)
    if unchecked.any():
        lk = inverse_kinematics(geometry, result[unchecked])
        residual[unchecked] = np.abs(lk - lengths[unchecked]).max(axis=1)
    return result, converged, iterations, residual


def _conditioning(jac: FloatArray) -> FloatArray:
    """:func:`hadamard_ratio` of a few batch-last Jacobians (6, 6, M), by LAPACK determinants."""
    return hadamard_ratio(jac, np.linalg.det(jac.transpose(2, 0, 1)))


def _adjugate3(m: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Adjugate (3, 3, M) and determinant (M,) of a batch of 3×3 matrices (3, 3, M)."""
    adj = np.empty_like(m)
    adj[0, 0] = m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1]
    adj[0, 1] = m[0, 2] * m[2, 1] - m[0, 1] * m[2, 2]
    adj[0, 2] = m[0, 1] * m[1, 2] - m[0, 2] * m[1, 1]
    adj[1, 0] = m[1, 2] * m[2, 0] - m[1, 0] * m[2, 2]
    adj[1, 1] = m[0, 0] * m[2, 2] - m[0, 2] * m[2, 0]
    adj[1, 2] = m[0, 2] * m[1, 0] - m[0, 0] * m[1, 2]
    adj[2, 0] = m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0]
    adj[2, 1] = m[0, 1] * m[2, 0] - m[0, 0] * m[2, 1]
    adj[2, 2] = m[0, 0] * m[1, 1] - m[0, 1] * m[1, 0]
    det: FloatArray = m[0, 0] * adj[0, 0] + m[0, 1] * adj[1, 0] + m[0, 2] * adj[2, 0]
    return adj, det


def _matmul3(a: FloatArray, b: FloatArray) -> FloatArray:
    """(3, k, M) @ (k, n, M) → (3, n, M), batch-last."""
    product: FloatArray = a[:, 0, None] * b[None, 0]
    for k in range(1, a.shape[1]):
        product += a[:, k, None] * b[None, k]
    return product


def _matvec3(a: FloatArray, v: FloatArray) -> FloatArray:
    """(3, 3, M) @ (3, M) → (3, M), batch-last."""
    product: FloatArray = a[:, 0] * v[0] + a[:, 1] * v[1] + a[:, 2] * v[2]
    return product


def block_lu_solve(jac: FloatArray, rhs: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
    """Solve A·x = b per item by block LU decomposition with 3×3 blocks, batch-last.

    With A = [[P, Q], [R, T]]: A = [[I, 0], [R·P⁻¹, I]] · [[P, Q], [0, S]], S = T − R·P⁻¹·Q,
    so x₂ = S⁻¹(b₂ − R·P⁻¹·b₁), x₁ = P⁻¹(b₁ − Q·x₂) and det A = det P · det S. The 3×3 inverses
    are closed-form over the whole batch. Items whose leading block P is poorly conditioned
    (where block elimination without pivoting loses accuracy) are solved by LAPACK's pivoted LU.

    Args:
        jac: (6, 6, M). rhs: (6, M).
    Returns:
        x (6, M), det A (M,), and a flag (M,) that is False where A is singular.
    """
    p, q = jac[:3, :3], jac[:3, 3:]
    r, t = jac[3:, :3], jac[3:, 3:]
    adj_p, det_p = _adjugate3(p)
    row_norms = np.sqrt((p[:, 0] ** 2 + p[:, 1] ** 2 + p[:, 2] ** 2).prod(axis=0))
    well = np.abs(det_p) > 1e-6 * row_norms
    inv_p = adj_p / np.where(well, det_p, 1.0)
    pq = _matmul3(inv_p, q)
    schur = t - _matmul3(r, pq)
    adj_s, det_s = _adjugate3(schur)
    inv_s = adj_s / np.where(det_s == 0.0, 1.0, det_s)
    y1 = _matvec3(inv_p, rhs[:3])
    x2 = _matvec3(inv_s, rhs[3:] - _matvec3(r, y1))
    x1 = y1 - _matvec3(pq, x2)
    x = np.concatenate([x1, x2])
    det = det_p * det_s
    ok = well & (det_s != 0.0)
    poor = np.nonzero(~well)[0]
    if poor.size:
        solved, solvable = _lu_solve(np.moveaxis(jac[:, :, poor], 2, 0), rhs[:, poor].T)
        x[:, poor] = solved.T
        ok[poor] = solvable
        det[poor] = np.linalg.det(np.moveaxis(jac[:, :, poor], 2, 0))
    return x, det, ok


def _newton_single(
    geometry: PlatformGeometry,
    lengths: FloatArray,
    start: FloatArray,
    options: _Tolerances,
) -> tuple[FloatArray, bool, int, float]:
    """Algorithm 1 for one item with Python floats: the same equations as the batch path.

    The final check uses the leg vectors of eq 5–10 at the solution (|q_i| against l_i).
    """
    tol_f, tol_a, max_iterations = options.tol_f, options.tol_a, options.max_iterations
    targets = lengths.tolist()
    a = start.tolist()
    if not all(math.isfinite(v) for v in (*targets, *a)) or min(targets) <= 0.0:
        return np.array(a), False, 0, math.inf
    legs = _legs(geometry, targets)
    # From the home pose the first Jacobian is always the same: factored once per geometry.
    home = _home_step(geometry) if a == list(geometry.home_pose) else None
    done = False
    iterations = 0
    last_step: tuple[list[list[float]], _LU] | None = None
    while True:
        if home is not None and iterations == 0:
            f = [sq - leg[4] for sq, leg in zip(home.squared_lengths, legs, strict=True)]
            half_jac = home.half_jacobian
        else:
            f, half_jac = _eval_single(legs, a)
        if done or sum(map(abs, f)) < tol_f:
            done = True
            break
        if iterations >= max_iterations:
            break
        # ½A·δ = ½f, and a − δ is the step of eq 29.
        step: tuple[list[float], _LU] | None
        if home is not None and iterations == 0:
            step = [0.5 * sum(map(operator.mul, row, f)) for row in home.inverse], home.lu
        else:
            step = _lu_solve6(half_jac, [0.5 * v for v in f])
        if step is None or not math.isfinite(sum(step[0])):
            break
        delta, factors = step
        a = [ai - di for ai, di in zip(a, delta, strict=True)]
        iterations += 1
        last_step = half_jac, factors
        # Σ|δa| below tol_a: stop after one more evaluation at the final pose, for the checks.
        done = sum(map(abs, delta)) < tol_a
    pose = np.array(a)
    if not math.isfinite(sum(a) + sum(f)):
        return pose, False, iterations, math.inf
    residual = max(
        abs(math.sqrt(max(fi + li * li, 0.0)) - li) for fi, li in zip(f, targets, strict=True)
    )
    if not (done and residual <= options.verify_tol):
        return pose, False, iterations, residual
    if last_step is None:  # the start solves it: judge the Jacobian there
        at_start = _lu_solve6(half_jac, f)
        if at_start is None:
            return pose, False, iterations, residual
        last_step = half_jac, at_start[1]
    # Hadamard ratio of the last step's Jacobian; the factor ½ cancels in it. In plain floats,
    # like the rest of this path: :func:`hadamard_ratio` on one matrix costs 15 µs more.
    matrix, factors = last_step
    norms = math.prod(math.hypot(*column) for column in zip(*matrix, strict=True))
    well_conditioned = norms > 0.0 and abs(factors.det()) / norms >= options.min_hadamard_ratio
    return pose, well_conditioned, iterations, residual


@dataclass(frozen=True)
class _HomeStep:
    """l_i² at the home pose, ½A there (eq 20–29), its inverse and its LU factors."""

    squared_lengths: list[float]
    half_jacobian: list[list[float]]
    inverse: list[list[float]]
    lu: _LU


@functools.lru_cache(maxsize=16)
def _home_step(geometry: PlatformGeometry) -> _HomeStep | None:
    """The first Newton step's matrix from the home pose, or None where it is singular."""
    # With l_i = 0, f_i of eq 18 is l_i² at the pose.
    squared, half_jac = _eval_single(_legs(geometry, [0.0] * 6), list(geometry.home_pose))
    # Solved against the identity: the inverse and the factors in one decomposition.
    solved = _lu_solve6(half_jac, np.eye(6).tolist())
    if solved is None:
        return None
    inverse, factors = solved
    return _HomeStep(squared, half_jac, inverse, factors)


def _legs(
    geometry: PlatformGeometry, lengths: list[float]
) -> list[tuple[float, float, float, float, float]]:
    """b_ix, b_iy, p_ix, p_iy and l_i² per leg, the constants of :func:`_eval_single`."""
    return [
        (bx, by, px, py, length * length)
        for (bx, by, _), (px, py, _), length in zip(
            geometry.base_points.tolist(), geometry.payload_points.tolist(), lengths, strict=True
        )
    ]


@dataclass(frozen=True)
class _LU:
    """LAPACK's LU factors of one matrix: PA = LU, with the row swaps in ``pivots``."""

    lu: FloatArray
    pivots: NDArray[np.int32]

    def det(self) -> float:
        det = float(np.prod(self.lu.diagonal()))
        swaps = sum(1 for i, p in enumerate(self.pivots.tolist()) if p != i)
        return -det if swaps % 2 else det


@functools.cache
def _gesv() -> Callable[..., tuple[FloatArray, NDArray[np.int32], FloatArray, int]]:
    """LAPACK dgesv, imported on first use (scipy.linalg takes a quarter second to load)."""
    from scipy.linalg.lapack import dgesv

    return dgesv  # type: ignore[no-any-return]


@overload
def _lu_solve6(matrix: list[list[float]], rhs: list[float]) -> tuple[list[float], _LU] | None: ...


@overload
def _lu_solve6(
    matrix: list[list[float]], rhs: list[list[float]]
) -> tuple[list[list[float]], _LU] | None: ...


def _lu_solve6(matrix: list[list[float]], rhs: Any) -> tuple[Any, _LU] | None:
    """Solve A·x = b for one 6×6 A by LU decomposition with partial pivoting (LAPACK gesv).

    ``rhs`` is one right-hand side (6 numbers) or several (6 rows). Returns x, shaped as
    ``rhs``, and the factors, or None where A is exactly singular. LAPACK is called directly:
    for one small system, ``numpy.linalg.solve``'s checks cost more than the solve.
    """
    lu, pivots, x, info = _gesv()(matrix, rhs)
    if info != 0:
        return None
    return x.tolist(), _LU(lu, pivots)


def _eval_single(
    legs: list[tuple[float, float, float, float, float]], a: list[float]
) -> tuple[list[float], list[list[float]]]:
    """f_i (eq 18) and the rows of ½A (eq 20–29) at one pose, with Python floats.

    ``legs`` holds b_ix, b_iy, p_ix, p_iy and l_i² per leg.
    """
    x, y, z, alpha, beta, gamma = a
    ca, sa = math.cos(alpha), math.sin(alpha)
    cb, sb = math.cos(beta), math.sin(beta)
    cg, sg = math.cos(gamma), math.sin(gamma)
    sbsg, sbcg = sb * sg, sb * cg
    r11, r12, r13 = ca * cb, ca * sbsg - sa * cg, ca * sbcg + sa * sg
    r21, r22, r23 = sa * cb, sa * sbsg + ca * cg, sa * sbcg - ca * sg
    r31, r32, r33 = -sb, cb * sg, cb * cg
    f: list[float] = []
    rows: list[list[float]] = []
    for bx, by, px, py, length_sq in legs:
        xi, yi = x - bx, y - by
        u = r11 * px + r12 * py
        v = r21 * px + r22 * py
        w = r31 * px + r32 * py
        qx, qy, qz = xi + u, yi + v, z + w
        f.append(qx * qx + qy * qy + qz * qz - length_sq)
        rows.append(
            [
                qx,
                qy,
                qz,
                yi * u - xi * v,
                (xi * ca + yi * sa) * w - (px * cb + py * sbsg) * z,
                py * (xi * r13 + yi * r23 + z * r33),
            ]
        )
    return f, rows


# -- Gripper and payload, eq 35 -----------------------------------------------------------------


def gripper_to_payload(geometry: PlatformGeometry, gripper_poses: ArrayLike) -> FloatArray:
    """Payload poses that put the gripper at ``gripper_poses``: ᴮT_P = ᴮT_G · (ᴾT_G)⁻¹ (eq 35).

    The gripper offset ᴾT_G is a pure translation t, so the orientation is shared and
    d_P = d_G − R·t. Shape (N, 6) or (6,) as the input.
    """
    g, single = _as_batch(gripper_poses, "gripper poses")
    r = rpy_matrix(g[:, 3], g[:, 4], g[:, 5])
    out = g.copy()
    out[:, :3] -= r @ np.asarray(geometry.gripper_offset)
    return out[0] if single else out


def payload_to_gripper(geometry: PlatformGeometry, payload_poses: ArrayLike) -> FloatArray:
    """Gripper poses ᴮT_P·ᴾT_G of payload poses (eq 35): (N, 6) or (6,)."""
    p, single = _as_batch(payload_poses, "payload poses")
    r = rpy_matrix(p[:, 3], p[:, 4], p[:, 5])
    out = p.copy()
    out[:, :3] += r @ np.asarray(geometry.gripper_offset)
    return out[0] if single else out
