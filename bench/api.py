"""API benchmark against a real ``stewart serve`` (worker and time-scaled emulator behind it).

    python bench/api.py [--json] [--quick]

Measures, each next to a baseline taken in the same run:
- plan request latency p50/p99 per study case (after one cold request, reported apart),
  against planning the same case in-process;
- the FK endpoint's requests/s with a batch of 1 and of 1,000 length sets, against calling
  ``forward_kinematics`` in-process;
- emergency-stop latency (p50/p99/max) while 50 clients poll ``/api/status``, against the
  emergency stop on an otherwise idle server, and the pollers' own p99.

Targets: emergency stop and status p99 < 100 ms under that load.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from api_harness import (  # noqa: E402 - after the path set-up
    TOKEN,
    RawConnection,
    ServerProcess,
    poll_status,
    press_estop,
)

from server.config import ConsoleConfig  # noqa: E402
from server.console import PlanningError  # noqa: E402
from server.planning import CorePlanning  # noqa: E402
from stewart_core import forward_kinematics, inverse_kinematics  # noqa: E402

CASES = ("triangle", "circle", "spiral")
HEADERS = {"Authorization": f"Bearer {TOKEN}"}


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, round(q * (len(ordered) - 1)))]


def ms(values: list[float]) -> dict[str, float]:
    return {
        "p50_ms": quantile(values, 0.5) * 1000,
        "p99_ms": quantile(values, 0.99) * 1000,
        "max_ms": max(values) * 1000,
        "count": len(values),
    }


def bench_plans(client: httpx.Client, repeats: int) -> dict[str, Any]:
    planning, config = CorePlanning(), ConsoleConfig()
    out: dict[str, Any] = {}
    for case in CASES:
        # The first request of a case also pays for imports and caches: reported apart.
        started = time.perf_counter()
        client.post("/api/plans", json={"case": case})
        cold = time.perf_counter() - started
        with contextlib.suppress(PlanningError):
            planning.plan({"case": case}, config)
        http, direct, status = [], [], None
        for _ in range(repeats):
            started = time.perf_counter()
            response = client.post("/api/plans", json={"case": case})
            http.append(time.perf_counter() - started)
            status = response.status_code
            started = time.perf_counter()
            # A refusal (the server's 422) is timed all the same.
            with contextlib.suppress(PlanningError):
                planning.plan({"case": case}, config)
            direct.append(time.perf_counter() - started)
        out[case] = {
            "status": status,
            "cold_ms": cold * 1000,
            **ms(http),
            "in_process_p50_ms": quantile(direct, 0.5) * 1000,
            "ratio_p50": quantile(http, 0.5) / quantile(direct, 0.5),
        }
    return out


async def _fk_requests(base_url: str, body: bytes, seconds: float) -> tuple[int, float]:
    async with RawConnection(base_url) as connection:
        count, started = 0, time.perf_counter()
        while time.perf_counter() - started < seconds:
            status, _ = await connection.request("POST", "/api/kinematics/forward", body)
            assert status == 200
            count += 1
        return count, time.perf_counter() - started


def bench_fk(base_url: str, seconds: float) -> dict[str, Any]:
    """One client, back to back (a light hand-written client: the server is what is timed)."""
    config = ConsoleConfig()
    home = inverse_kinematics(config.geometry, config.geometry.home)
    rng = np.random.default_rng(1)
    out: dict[str, Any] = {}
    for batch in (1, 1000):
        lengths = home + rng.uniform(-0.5, 0.5, (batch, 6))
        body = json.dumps({"lengths": lengths.tolist()}).encode()
        count, elapsed = asyncio.run(_fk_requests(base_url, body, seconds))
        direct = min(_time(forward_kinematics, config.geometry, lengths) for _ in range(5))
        out[f"batch_{batch}"] = {
            "requests_per_s": count / elapsed,
            "solves_per_s": count * batch / elapsed,
            "request_ms": elapsed / count * 1000,
            "in_process_ms": direct * 1000,
            "ratio": (elapsed / count) / direct,
        }
    return out


def _time(fn: Any, *args: Any) -> float:
    started = time.perf_counter()
    fn(*args)
    return time.perf_counter() - started


async def _estop_load(base_url: str, clients: int, seconds: float, presses: int) -> dict[str, Any]:
    idle, _ = await press_estop(base_url, presses, 0.01)
    polls: list[float] = []
    until = time.monotonic() + seconds
    pollers = [asyncio.create_task(poll_status(base_url, until, polls)) for _ in range(clients)]
    await asyncio.sleep(seconds / 5)
    loaded, _ = await press_estop(base_url, presses, seconds / (2 * presses))
    await asyncio.gather(*pollers)
    return {
        "clients": clients,
        "estop_idle": ms(idle),
        "estop_loaded": ms(loaded),
        "status_polls": ms(polls),
        "status_polls_per_s": len(polls) / seconds,
        "ratio_p99": quantile(loaded, 0.99) / quantile(idle, 0.99),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--quick", action="store_true", help="fewer repeats (a smoke run)")
    args = parser.parse_args()
    repeats, seconds = (3, 1.0) if args.quick else (10, 3.0)
    with tempfile.TemporaryDirectory(prefix="stewart-bench-") as tmp:
        server = ServerProcess(Path(tmp), time_scale=20.0).start()
        try:
            server.ready()
            with httpx.Client(base_url=server.base_url, headers=HEADERS, timeout=60) as client:
                result = {"plans": bench_plans(client, repeats)}
            result["fk"] = bench_fk(server.base_url, seconds)
            result["estop"] = asyncio.run(
                _estop_load(server.base_url, clients=50, seconds=seconds, presses=20)
            )
        finally:
            server.stop()
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    for case, row in result["plans"].items():
        print(
            f"plan {case:8s} HTTP {row['status']}: p50 {row['p50_ms']:7.1f} ms  "
            f"p99 {row['p99_ms']:7.1f} ms  cold {row['cold_ms']:7.1f} ms  "
            f"(in-process p50 {row['in_process_p50_ms']:.1f} ms, ×{row['ratio_p50']:.2f})"
        )
    for name, row in result["fk"].items():
        print(
            f"FK {name:10s} {row['requests_per_s']:8.0f} req/s  {row['solves_per_s']:10.0f} "
            f"solves/s  ({row['request_ms']:.2f} ms vs {row['in_process_ms']:.3f} ms in-process)"
        )
    e = result["estop"]
    print(
        f"estop with {e['clients']} pollers: p50 {e['estop_loaded']['p50_ms']:.1f} ms  "
        f"p99 {e['estop_loaded']['p99_ms']:.1f} ms  max {e['estop_loaded']['max_ms']:.1f} ms "
        f"(idle p99 {e['estop_idle']['p99_ms']:.1f} ms); status p99 "
        f"{e['status_polls']['p99_ms']:.1f} ms at {e['status_polls_per_s']:.0f}/s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
