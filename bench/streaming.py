"""Streaming benchmark: a circle plan sent in real time through the worker to the emulator.

    python bench/streaming.py [--json] [--quick]

For each line rate (9600 and 38400 baud) it plans the circle of study case 2 with the planner
the line can carry (the adaptive planner at 9600, the report's Algorithm 3 at 38400), streams
it through the real worker process to the real emulator process with no time scaling, and
reports line utilization, G lateness p50/p99/max against the schedule, deadline misses, the
emergency-stop latency and the actual path's error against the simulated one. The baseline,
measured in the same run on the same plan and emulator, is a plain sender that sleeps until
each command is due and writes it whole. Targets: G lateness p99 ≤ 5 ms, no deadline misses.

Last, the worker's look-up before a run of the moves each G starts, on a 10,000-segment plan,
against a scan of every move per G.
"""

from __future__ import annotations

import argparse
import json
import queue
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import serial

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from server.config import ConsoleConfig
from server.emulator import EmulatorProcess
from server.worker import Worker, WorkerHandle
from stewart_core import PlatformGeometry
from stewart_core.cases import evaluate, study_case
from stewart_core.indexer import IndexerConfig
from stewart_core.line import LineModel
from stewart_core.paths import CirclePath
from stewart_core.plan import Plan
from stewart_core.planners import make_plan
from stewart_core.simulate import track, tracking_errors

PLANNERS = {9600: {"name": "adaptive"}, 38400: {"name": "arbitrary", "n": 100, "rho": 0.1}}


class Session:
    """An emulator process and a worker process on one pseudo-terminal."""

    def __init__(self, baud: int, directory: Path) -> None:
        self.emulator = EmulatorProcess.spawn(directory / f"tty{baud}", baud=baud)
        base = ConsoleConfig()
        self.config = ConsoleConfig.from_dict(
            {**base.to_dict(), "serial": {**base.serial.to_dict(), "baud": baud}}
        )
        self.worker = WorkerHandle(self.config, str(self.emulator.link))
        self.worker.start()
        self.seen: list[dict[str, Any]] = []

    def wait(self, kind: str, state: str | None = None, timeout: float = 20.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                event = self.worker.events.get(timeout=0.2)
            except queue.Empty:
                continue
            self.seen.append(event)
            if event["type"] == kind and (state is None or event.get("state") == state):
                return event
        recent = [
            {k: v for k, v in e.items() if k != "stats"}
            for e in self.seen[-30:]
            if e["type"] not in ("log", "sample", "progress", "stats")
        ]
        raise RuntimeError(f"no {kind} {state or ''} within {timeout} s; recent: {recent}")

    def home(self) -> None:
        self.worker.send({"op": "home", "mode": "set"})
        self.wait("state", "idle")

    def close(self) -> None:
        self.worker.shutdown()
        self.emulator.terminate()


def baseline_lateness(port: str, baud: int, plan: Plan) -> list[float]:
    """A plain sender: sleep until each command is due, write it whole; G lateness in ms."""
    late: list[float] = []
    with serial.Serial(port, baud, timeout=0.01) as line:
        start = time.monotonic() + 0.01
        for command in plan.commands:
            due = start + (command.due if command.go else command.after)
            pause = due - time.monotonic()
            if pause > 0:
                time.sleep(pause)
            written = time.monotonic()
            line.write((command.text + " ").encode())
            line.read(line.in_waiting)
            if command.go:
                late.append(max(written - due, 0.0) * 1000.0)
        time.sleep(max(start + plan.duration - time.monotonic(), 0.0))
        line.write(b"K ")
    return late


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else 0.0


def run_rate(baud: int, directory: Path, quick: bool) -> dict[str, Any]:
    geometry = PlatformGeometry()
    case = study_case("circle")
    evaluation = evaluate(
        case.path, geometry, IndexerConfig(), PLANNERS[baud], line=LineModel(baud)
    )
    if not evaluation.accepted:
        raise RuntimeError(f"circle plan refused at {baud} baud: {evaluation.refusal}")
    plan = evaluation.plan
    session = Session(baud, directory)
    try:
        session.wait("state", "unhomed")
        session.home()
        session.worker.send({"op": "execute", "run_id": baud, "plan": plan})
        done = session.wait("done", timeout=plan.duration + 30)
        if done["outcome"] != "completed":
            faults = [e for e in session.seen if e["type"] == "fault"]
            raise RuntimeError(f"run at {baud} baud ended {done['outcome']}: {faults}")
        stats = done["stats"]
        samples = [e for e in session.seen if e["type"] == "sample" and e["t"] >= plan.path_start]
        times = np.array([s["t"] for s in samples])
        lengths = np.array([s["lengths"] for s in samples])
        actual = tracking_errors(
            track(geometry, case.path, times - plan.path_start, lengths), case.path
        )
        # Emergency stop in the middle of runs: request to K on the line.
        latencies, line_waits = [], []
        for attempt in range(1 if quick else 3):
            if attempt:
                session.worker.send({"op": "reset"})
                session.wait("state", "unhomed")
                session.home()
            session.worker.send({"op": "execute", "run_id": f"estop{attempt}", "plan": plan})
            session.wait("sample")
            time.sleep(0.5 + 0.3 * attempt)
            mark = len(session.seen)
            session.worker.estop()
            sent = session.wait("estop_sent")
            latencies.append(sent["latency_ms"])
            line_waits.append(sent["line_wait_ms"])
            # The run's end and the stop's report race each other: either may come first.
            if not any(e["type"] == "done" for e in session.seen[mark:]):
                session.wait("done")
        session.worker.send({"op": "reset"})
        session.wait("state", "unhomed")
        # The baseline drives the same emulator directly, once the worker has let go of the port.
        session.worker.shutdown()
        base_late = baseline_lateness(str(session.emulator.link), baud, plan)
    finally:
        session.close()
    late = stats["g_late_ms"]
    return {
        "baud": baud,
        "planner": plan.planner,
        "duration_s": plan.duration,
        "segments": plan.summary.segments,
        "command_bytes": plan.summary.total_bytes,
        "line_utilization": stats["utilization"],
        "g_late_ms": {"p50": late["p50"], "p99": late["p99"], "max": late["max"]},
        "g_count": late["count"],
        "deadline_misses": stats["deadline_misses"],
        "misses": stats["misses"],
        "baseline_g_late_ms": {
            "p50": percentile(base_late, 50),
            "p99": percentile(base_late, 99),
            "max": max(base_late, default=0.0),
        },
        "p99_ratio_vs_baseline": (late["p99"] or 0.0) / max(percentile(base_late, 99), 1e-9),
        "estop_latency_ms": {
            "median": statistics.median(latencies),
            "max": max(latencies),
            # The part the line imposed (character in flight, space ending a cut command).
            "line_wait_median": statistics.median(line_waits),
            "char_time_ms": 10000.0 / baud,
        },
        "trim_steps": done["trim_steps"],
        "simulated_path_error_avg": evaluation.errors.path_error_avg,
        "actual_path_error_avg": actual.path_error_avg,
        "actual_path_error_max": actual.path_error_max,
        "actual_samples": len(samples),
        "target_g_late_p99_ms": 5.0,
    }


def lookup_benchmark(sampled_gs: int = 50) -> dict[str, Any]:
    """The worker's look-up, before a run starts, of the moves each G starts, on a
    10,000-segment plan, against a scan of every move per G (timed on ``sampled_gs`` Gs and
    scaled to all of them: the scan of the whole plan takes the better part of a minute)."""
    path = CirclePath(radius=1.6, duration_s=120.0, turns=4.0)
    line = LineModel(115200)
    planner = {"name": "arbitrary", "n": 10_000}
    plan = make_plan(path, PlatformGeometry(), IndexerConfig(), planner, line=line)
    start = time.perf_counter()
    found = Worker._go_legs(plan)
    search_s = time.perf_counter() - start
    moves = list(plan.moves)
    char = line.char_time
    gos = [i for i, c in enumerate(plan.commands) if c.go]
    start = time.perf_counter()
    for index in gos[:: max(len(gos) // sampled_gs, 1)][:sampled_gs]:
        cmd = plan.commands[index]
        acts = cmd.due + cmd.nbytes * char
        matched = [m for m in moves if abs(m.start - acts) < 1e-6]
        assert len(matched) == len(found[index])
    scan_s = (time.perf_counter() - start) / sampled_gs * len(gos)
    return {
        "gs": len(gos),
        "moves": len(moves),
        "search_s": search_s,
        "scan_s_estimated": scan_s,
        "ratio": scan_s / search_s,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="one emergency stop per rate")
    parser.add_argument(
        "--baud", type=int, nargs="+", choices=sorted(PLANNERS), default=sorted(PLANNERS)
    )
    args = parser.parse_args()
    directory = Path(tempfile.mkdtemp(prefix="bench-", dir="/tmp"))
    try:
        results = [run_rate(baud, directory, args.quick) for baud in args.baud]
    finally:
        shutil.rmtree(directory, ignore_errors=True)
    lookup = lookup_benchmark()
    if args.json:
        print(json.dumps({"rates": results, "go_lookup": lookup}))
        return 0
    for r in results:
        late, base = r["g_late_ms"], r["baseline_g_late_ms"]
        print(
            f"{r['baud']:>6} baud {r['planner']:<10} {r['segments']:>4} segments, "
            f"{r['command_bytes']} bytes, line {r['line_utilization'] * 100:.0f}% busy"
        )
        print(
            f"       G late p50/p99/max {late['p50']:.3f}/{late['p99']:.3f}/{late['max']:.3f} ms "
            f"(baseline {base['p50']:.3f}/{base['p99']:.3f}/{base['max']:.3f} ms, "
            f"p99 ratio {r['p99_ratio_vs_baseline']:.2f}), {r['deadline_misses']} deadline misses"
        )
        for miss in r["misses"]:
            print(f"         missed: #{miss['index']} {miss['text']} {miss['late_ms']:.3f} ms late")
        print(
            f"       E-stop latency median {r['estop_latency_ms']['median']:.3f} ms, "
            f"max {r['estop_latency_ms']['max']:.3f} ms, of which the line "
            f"{r['estop_latency_ms']['line_wait_median']:.3f} ms (one character: "
            f"{r['estop_latency_ms']['char_time_ms']:.3f} ms)"
        )
        print(
            f"       path error avg: simulated {r['simulated_path_error_avg']:.2e} in, "
            f"actual {r['actual_path_error_avg']:.2e} in ({r['actual_samples']} samples)"
        )
    print(
        f"before a run, each G's moves ({lookup['gs']} Gs, {lookup['moves']} moves): "
        f"{lookup['search_s'] * 1e3:.0f} ms by binary search vs a scan of every move per G "
        f"{lookup['scan_s_estimated']:.1f} s (estimated): {lookup['ratio']:.0f}x"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
