"""Planning benchmark: plan + validate + simulate, against baselines measured in the same run.

    python bench/planning.py [--json] [--repeats N]

Targets on a 2-core machine: each study case with the report's planner ≤ 100 ms (plan,
simulate at 100 Hz, validate, SPEC §9 errors); a 10,000-segment path ≤ 1 s. Baselines, timed
here on the same plans: the leg replay as first written (every move masked over every sample)
against the piece table, and FK cold-started from the home pose against FK started from the
planned poses. Also the adaptive planner's path error against the report's algorithm on each
study case (≥ 10× below it on the triangle and spiral at 9600 baud and the circle at 38400).
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from stewart_core import PlatformGeometry, forward_kinematics
from stewart_core.cases import CASES, evaluate
from stewart_core.indexer import IndexerConfig
from stewart_core.line import LineModel
from stewart_core.motion import PresetProfile, RampProfile
from stewart_core.paths import CirclePath, GripperPath, payload_poses
from stewart_core.plan import IndexerMove, Plan
from stewart_core.planners import make_plan
from stewart_core.simulate import sample_times, simulate, tracking_errors
from stewart_core.validate import validate

GEOMETRY = PlatformGeometry()
INDEXER = IndexerConfig()

#: (case, baud) pairs the adaptive planner is measured on, and the ratio it must reach.
ADAPTIVE_TARGETS = (("triangle", 9600, 10.0), ("spiral", 9600, 10.0), ("circle", 38400, 10.0))
#: The circle at 9600 baud: the line is the bound (no target; reported).
LINE_BOUND = ("circle", 9600)


def best_of(repeats: int, fn: Callable[[], object]) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def pipeline(path: GripperPath, planner: Any, line: LineModel) -> dict[str, float]:
    """Plan, simulate, validate and measure once; the time of each stage in seconds."""
    t0 = time.perf_counter()
    plan = make_plan(path, GEOMETRY, INDEXER, planner, line=line)
    t1 = time.perf_counter()
    simulation = simulate(plan, GEOMETRY, path=path)
    t2 = time.perf_counter()
    try:
        validate(plan, GEOMETRY, line=line, simulation=simulation)
        accepted = 1.0
    except Exception:
        accepted = 0.0
    t3 = time.perf_counter()
    errors = tracking_errors(simulation, path)
    t4 = time.perf_counter()
    return {
        "plan": t1 - t0,
        "simulate": t2 - t1,
        "validate": t3 - t2,
        "errors": t4 - t3,
        "total": t4 - t0,
        "accepted": accepted,
        "path_error_avg": errors.path_error_avg,
        "segments": float(plan.summary.segments),
        "commands": float(len(plan.commands)),
    }


def timed(path: GripperPath, planner: Any, line: LineModel, repeats: int) -> dict[str, float]:
    """The fastest of ``repeats`` runs of :func:`pipeline` (stage times from that run)."""
    runs = [pipeline(path, planner, line) for _ in range(repeats)]
    return min(runs, key=lambda r: r["total"])


def replay_masked(moves: Sequence[IndexerMove], times: np.ndarray, spr: int) -> np.ndarray:
    """The leg replay as first written: every move evaluated over every later sample."""
    position = np.zeros_like(times)
    base, speed = 0.0, 0.0
    for index, move in enumerate(moves):
        end = moves[index + 1].start if index + 1 < len(moves) else np.inf
        mask = times >= move.start
        local = times[mask] - move.start
        if move.mode == "MN":
            preset = PresetProfile((move.steps or 0) / spr, move.accel, move.velocity)
            position[mask] = (base + preset.position(local)) * spr
            base += (move.steps or 0) / spr
            speed = 0.0
        else:
            ramp = RampProfile(speed, move.direction * move.velocity, move.accel)
            position[mask] = (base + ramp.position(local)) * spr
            if np.isfinite(end):
                base += float(ramp.position(end - move.start))
                speed = float(ramp.velocity_at(end - move.start))
    return position


def replay_baseline(plan: Plan, repeats: int) -> dict[str, float]:
    times = sample_times(plan.path_start, plan.duration)
    spr = INDEXER.steps_per_rev
    masked = best_of(
        repeats, lambda: [replay_masked(plan.leg_moves(leg), times, spr) for leg in range(1, 7)]
    )

    def table() -> None:
        object.__setattr__(plan, "_tracks", None)  # rebuild the tables each time
        plan.leg_steps(times)

    pieces = best_of(repeats, table)
    return {
        "masked_s": masked,
        "table_s": pieces,
        "ratio": masked / pieces,
        "moves": len(plan.moves),
    }


def fk_baseline(path: GripperPath, repeats: int) -> dict[str, float]:
    times = sample_times(0.0, path.duration)
    poses = payload_poses(GEOMETRY, path, times)
    from stewart_core import inverse_kinematics

    lengths = inverse_kinematics(GEOMETRY, poses) + 1e-3  # a plan's small deviations
    cold = best_of(repeats, lambda: forward_kinematics(GEOMETRY, lengths))
    warm = best_of(repeats, lambda: forward_kinematics(GEOMETRY, lengths, initial=poses))
    return {"cold_s": cold, "warm_s": warm, "ratio": cold / warm, "samples": len(times)}


def adaptive_ratios() -> list[dict[str, Any]]:
    rows = []
    for case, baud, target in (*ADAPTIVE_TARGETS, (*LINE_BOUND, None)):
        line = LineModel(baud)
        path = CASES[case].path
        report = evaluate(path, GEOMETRY, INDEXER, CASES[case].planner, line=line)
        ours = evaluate(path, GEOMETRY, INDEXER, "adaptive", line=line)
        ratio = report.errors.path_error_avg / ours.errors.path_error_avg
        rows.append(
            {
                "case": case,
                "baud": baud,
                "report_algorithm_path_error_avg": report.errors.path_error_avg,
                "report_algorithm_accepted": report.accepted,
                "adaptive_path_error_avg": ours.errors.path_error_avg,
                "adaptive_path_error_max": ours.errors.path_error_max,
                "adaptive_accepted": ours.accepted,
                "adaptive_segments": ours.plan.summary.segments,
                "adaptive_link_utilization": ours.plan.summary.peak_line_utilization,
                "ratio": ratio,
                "target_ratio": target,
                "ok": None if target is None else bool(ratio >= target and ours.accepted),
            }
        )
    return rows


#: The long path: four turns of the study circle in 120 s, Algorithm 3 with 10,000 segments
#: (12 ms each: at 115,200 baud the stream fits the line; at 9600 it could not).
LONG_PATH = CirclePath(radius=1.6, duration_s=120.0, turns=4.0)
LONG_PLANNER = {"name": "arbitrary", "n": 10_000}
LONG_LINE = LineModel(115200)


def run(repeats: int) -> dict[str, Any]:
    out: dict[str, Any] = {
        "machine": {"python": platform.python_version(), "numpy": np.__version__},
        "cases": {},
    }
    for name, case in CASES.items():
        pipeline(case.path, case.planner, LineModel())  # warm up imports and caches
        stages = timed(case.path, case.planner, LineModel(), repeats)
        out["cases"][name] = {
            "planner": case.planner["name"],
            **{f"{k}_ms": v * 1e3 for k, v in stages.items() if k in PHASES},
            "target_ms": 100.0,
            "ok": stages["total"] <= 0.100,
            "accepted_at_9600": bool(stages["accepted"]),
            "segments": int(stages["segments"]),
        }
    long_run = timed(LONG_PATH, LONG_PLANNER, LONG_LINE, max(1, repeats // 2))
    out["long_path"] = {
        "path": "circle r = 1.6 in, 4 turns, 120 s",
        "planner": "arbitrary",
        "segments": int(long_run["segments"]),
        "commands": int(long_run["commands"]),
        "baud": LONG_LINE.baud,
        **{f"{k}_ms": v * 1e3 for k, v in long_run.items() if k in PHASES},
        "target_ms": 1000.0,
        "ok": long_run["total"] <= 1.0,
        "accepted": bool(long_run["accepted"]),
    }
    long_plan = make_plan(LONG_PATH, GEOMETRY, INDEXER, LONG_PLANNER, line=LONG_LINE)
    out["baselines"] = {
        "replay_long_path": replay_baseline(long_plan, max(1, repeats // 2)),
        "fk_spiral": fk_baseline(CASES["spiral"].path, repeats),
    }
    out["adaptive"] = adaptive_ratios()
    return out


PHASES = ("plan", "simulate", "validate", "errors", "total")


def print_table(result: dict[str, Any]) -> None:
    print("plan + simulate (100 Hz) + validate + errors, best of the repeats, ms:")
    heads = ("plan", "sim", "valid", "errors", "total")
    print(f"  {'case':9} {'planner':13} " + " ".join(f"{h:>7}" for h in heads))
    rows = [(k, v) for k, v in result["cases"].items()] + [("10k path", result["long_path"])]
    for name, row in rows:
        mark = "ok" if row["ok"] else f"over {row['target_ms']:.0f}"
        print(
            f"  {name:9} {row['planner']:13} {row['plan_ms']:7.1f} {row['simulate_ms']:7.1f} "
            f"{row['validate_ms']:7.1f} {row['errors_ms']:7.1f} {row['total_ms']:7.1f}  {mark}"
        )
    replay = result["baselines"]["replay_long_path"]
    fk = result["baselines"]["fk_spiral"]
    print(
        f"replay of the 10k plan ({replay['moves']} moves): masked "
        f"{replay['masked_s'] * 1e3:.0f} ms vs piece table {replay['table_s'] * 1e3:.1f} ms: "
        f"{replay['ratio']:.1f}x"
    )
    print(
        f"FK of the spiral at 100 Hz ({fk['samples']} samples): cold {fk['cold_s'] * 1e3:.1f} ms"
        f" vs started from the plan {fk['warm_s'] * 1e3:.1f} ms: {fk['ratio']:.1f}x"
    )
    print("adaptive against the report's algorithm (path error avg, in):")
    for row in result["adaptive"]:
        target = (
            "line-bound" if row["target_ratio"] is None else f"target {row['target_ratio']:.0f}x"
        )
        report = row["report_algorithm_path_error_avg"]
        print(
            f"  {row['case']:9} {row['baud']:6d} baud  report {report:.3g}"
            f"  adaptive {row['adaptive_path_error_avg']:.3g}  {row['ratio']:.1f}x ({target})"
        )


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    result = run(max(1, args.repeats))
    if args.json:
        print(json.dumps(result))
    else:
        print_table(result)
    return 0


if __name__ == "__main__":
    sys.exit(main())
