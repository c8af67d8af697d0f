"""Kinematics benchmark: batched IK and FK against per-pose baselines measured in the same run.

    python bench/kinematics.py [--json] [--quick]

Targets on a 2-core machine: IK ≥ 2,000,000 poses/s; cold FK ≥ 150,000 solves/s and ≥ 300×
scipy.optimize.fsolve per pose; one FK call ≤ 200 µs.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.optimize import fsolve

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stewart_core import PlatformGeometry, forward_kinematics, inverse_kinematics
from stewart_core.kinematics import fk_residual_and_jacobian

GEOMETRY = PlatformGeometry()


def workspace_poses(n: int, seed: int = 1) -> np.ndarray:
    """Random payload poses in the workspace: ±3 in sideways, 17–23 in high, ±15° tilts."""
    rng = np.random.default_rng(seed)
    tilt = math.radians(15)
    return np.column_stack(
        [
            rng.uniform(-3, 3, n),
            rng.uniform(-3, 3, n),
            rng.uniform(17, 23, n),
            rng.uniform(-tilt, tilt, (3, n)).T,
        ]
    )


def best_of(repeats: int, fn: Callable[[], object]) -> float:
    return interleaved_best(repeats, fn)[0]


def interleaved_best(repeats: int, *fns: Callable[[], object]) -> list[float]:
    """The fastest of ``repeats`` runs of each of ``fns``, run in turn: a slow spell of the
    machine then falls on all of them, not on the one that happened to run during it."""
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for fn, taken in zip(fns, times, strict=True):
            start = time.perf_counter()
            fn()
            taken.append(time.perf_counter() - start)
    return [min(taken) for taken in times]


def ik_loop(poses: np.ndarray) -> list[list[float]]:
    """Eq 16 one pose at a time in plain Python: the baseline for the batched IK."""
    g = GEOMETRY
    b = g.base_points.tolist()
    p = g.payload_points.tolist()
    radii = g.payload_radius**2 + g.base_radius**2
    out = []
    for x, y, z, al, be, ga in poses.tolist():
        ca, sa, cb, sb = math.cos(al), math.sin(al), math.cos(be), math.sin(be)
        cg, sg = math.cos(ga), math.sin(ga)
        r11, r12 = ca * cb, ca * sb * sg - sa * cg
        r21, r22 = sa * cb, sa * sb * sg + ca * cg
        r31, r32 = -sb, cb * sg
        row = []
        for (bx, by, _), (px, py, _) in zip(b, p, strict=True):
            sq = x * x + y * y + z * z + radii
            sq += 2 * (r11 * px + r12 * py) * (x - bx) + 2 * (r21 * px + r22 * py) * (y - by)
            sq += 2 * (r31 * px + r32 * py) * z - 2 * (x * bx + y * by)
            row.append(math.sqrt(sq))
        out.append(row)
    return out


def fsolve_one(lengths: np.ndarray) -> np.ndarray:
    def residual(a: np.ndarray) -> np.ndarray:
        f, _ = fk_residual_and_jacobian(GEOMETRY, a[:, None], lengths[:, None])
        return f[:, 0]

    solution: np.ndarray = fsolve(residual, GEOMETRY.home, xtol=1e-12)
    return solution


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="smaller inputs (a smoke run)")
    args = parser.parse_args()
    scale = 10 if args.quick else 1
    results: dict[str, object] = {}

    # Batched IK on 1,000,000 poses against a per-pose loop of the same formula.
    n_ik = 1_000_000 // scale
    poses = workspace_poses(n_ik)
    ik_s = best_of(3, lambda: inverse_kinematics(GEOMETRY, poses))
    n_loop = 20_000 // scale
    loop_s = best_of(1, lambda: ik_loop(poses[:n_loop]))
    ik_rate = n_ik / ik_s
    loop_rate = n_loop / loop_s
    check = np.abs(np.array(ik_loop(poses[:100])) - inverse_kinematics(GEOMETRY, poses[:100]))
    results["ik"] = {
        "poses": n_ik,
        "poses_per_s": ik_rate,
        "loop_poses_per_s": loop_rate,
        "speedup_vs_loop": ik_rate / loop_rate,
        "max_abs_diff_vs_loop": float(check.max()),
        "target_poses_per_s": 2_000_000,
    }

    # Batched cold FK from the home pose on 100,000 workspace poses against fsolve per pose.
    n_fk = 100_000 // scale
    fk_poses = workspace_poses(n_fk, seed=2)
    lengths = inverse_kinematics(GEOMETRY, fk_poses)
    result = forward_kinematics(GEOMETRY, lengths)
    n_fsolve = 300 // scale
    fk_s, fsolve_s = interleaved_best(
        5,
        lambda: forward_kinematics(GEOMETRY, lengths),
        lambda: [fsolve_one(lengths[i]) for i in range(n_fsolve)],
    )
    fk_rate = n_fk / fk_s
    fsolve_rate = n_fsolve / fsolve_s
    results["fk_cold"] = {
        "solves": n_fk,
        "solves_per_s": fk_rate,
        "mean_iterations": float(result.iterations.mean()),
        "converged_fraction": float(result.converged.mean()),
        "max_pose_error": float(np.abs(result.poses - fk_poses).max()),
        "fsolve_solves_per_s": fsolve_rate,
        "speedup_vs_fsolve": fk_rate / fsolve_rate,
        "target_solves_per_s": 150_000,
        "target_speedup_vs_fsolve": 300,
    }

    # Warm-started along a trajectory: the previous sample is the initial guess.
    t = np.linspace(0.0, 45.0, n_fk + 1)
    radius = 0.16 * np.exp(np.sqrt(6 * np.pi * t / 45))
    angle = 6 * np.pi * t / 45
    path = np.column_stack(
        [radius * np.cos(angle) / 4, radius * np.sin(angle) / 4, 20 + 0 * t, 0 * t, 0 * t, 0 * t]
    )
    path_lengths = inverse_kinematics(GEOMETRY, path)
    warm = forward_kinematics(GEOMETRY, path_lengths[1:], initial=path[:-1])
    warm_s = best_of(3, lambda: forward_kinematics(GEOMETRY, path_lengths[1:], initial=path[:-1]))
    results["fk_warm"] = {
        "solves": n_fk,
        "solves_per_s": n_fk / warm_s,
        "mean_iterations": float(warm.iterations.mean()),
        "converged_fraction": float(warm.converged.mean()),
        "speedup_vs_cold": (n_fk / warm_s) / fk_rate,
    }

    # One call, one length set: the latency a REST request or a poll sees.
    singles = []
    for i in range(2000 // scale):
        start = time.perf_counter()
        forward_kinematics(GEOMETRY, lengths[i])
        singles.append(time.perf_counter() - start)
    single_us = statistics.median(singles) * 1e6
    fsolve_single_us = fsolve_s / n_fsolve * 1e6
    results["fk_single"] = {
        "median_us": single_us,
        "p99_us": float(np.percentile(singles, 99) * 1e6),
        "fsolve_us": fsolve_single_us,
        "speedup_vs_fsolve": fsolve_single_us / single_us,
        "target_us": 200,
    }

    if args.json:
        print(json.dumps(results))
    else:
        ik, cold, warm_r, single = (
            results["ik"],
            results["fk_cold"],
            results["fk_warm"],
            results["fk_single"],
        )
        assert isinstance(ik, dict) and isinstance(cold, dict)
        assert isinstance(warm_r, dict) and isinstance(single, dict)
        print(
            f"IK batched      {ik['poses_per_s']:>12,.0f} poses/s   "
            f"{ik['speedup_vs_loop']:7.1f}x the per-pose loop (target 2,000,000/s)"
        )
        print(
            f"FK cold         {cold['solves_per_s']:>12,.0f} solves/s  "
            f"{cold['speedup_vs_fsolve']:7.1f}x fsolve, "
            f"{cold['mean_iterations']:.2f} iterations (target 150,000/s, 300x)"
        )
        print(
            f"FK warm         {warm_r['solves_per_s']:>12,.0f} solves/s  "
            f"{warm_r['speedup_vs_cold']:7.2f}x cold, {warm_r['mean_iterations']:.2f} iterations"
        )
        print(
            f"FK single call  {single['median_us']:>12.1f} µs median "
            f"(p99 {single['p99_us']:.1f} µs; {single['speedup_vs_fsolve']:.1f}x fsolve; "
            "target 200 µs)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
