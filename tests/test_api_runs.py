"""Execution through the API against a real ``stewart serve``: the worker process drives the
time-scaled emulator process on a pseudo-terminal.

Each study case is planned, executed and followed on the websocket to completion, then read
back; two executes race; the emergency stop answers under 50 polling clients; a killed worker
is a fault and is replaced; a configuration change restarts the line. The restart test (kill -9
of the server mid-run) is in test_api_restart.py.
"""

from __future__ import annotations

import asyncio
import csv
import io
import os
import signal
import threading
import time
from typing import Any

import httpx
import pytest
from api_harness import (
    ServerProcess,
    execute_and_follow,
    pid_alive,
    poll_status,
    press_estop,
    server_fixture,
)

pytestmark = pytest.mark.integration

server = server_fixture("runs", time_scale=5.0)


def set_baud(server: ServerProcess, baud: int) -> None:
    """Configure the line's baud; the worker (and the emulator) restart with it."""
    with server.client() as c:
        if c.get("/api/status").json()["state"] in ("fault", "estopped"):
            c.post("/api/reset").raise_for_status()
        config = c.get("/api/config").json()
        pid = c.get("/api/status").json()["worker"]["pid"]
        config["serial"]["baud"] = baud
        assert c.put("/api/config", json=config).status_code == 200
    server.wait_status(lambda s: s["worker"]["pid"] not in (None, pid) and s["state"] == "unhomed")


def plan_case(server: ServerProcess, case: str) -> dict[str, Any]:
    with server.client(timeout=60) as c:
        response = c.post("/api/plans", json={"case": case})
    assert response.status_code == 201, response.text
    plan: dict[str, Any] = response.json()
    return plan


def check_plan_shape(plan: dict[str, Any]) -> None:
    """What the page draws: six velocity series on one time axis, desired and predicted paths."""
    velocity = plan["velocity"]
    assert len(velocity["legs"]) == 6
    assert all(len(leg) == len(velocity["t"]) > 100 for leg in velocity["legs"])
    assert max(abs(v) for leg in velocity["legs"] for v in leg) > 0
    for series in ("desired", "predicted"):
        columns = plan[series]
        assert len(columns["x"]) == len(columns["y"]) == len(columns["t"]) > 100
    assert plan["errors"]["path_error_avg"] >= 0
    assert plan["errors"]["path_error_max"] >= plan["errors"]["path_error_avg"]
    assert plan["report_errors"]["path_error_avg"] > 0
    assert plan["summary"]["duration_s"] == pytest.approx(plan["velocity"]["t"][-1], abs=0.05)


def run_case(server: ServerProcess, case: str) -> None:
    """Plan a study case, execute it, follow it on the websocket to the end, read it back."""
    plan = plan_case(server, case)
    check_plan_shape(plan)
    server.homed()
    final, seen = execute_and_follow(server, plan["id"])
    assert final["state"] == "completed", final["fault"]
    assert final["final_steps"] == final["expected_steps"]

    progress = [(at, m) for at, m in seen if m["type"] == "progress"]
    samples = [m for _, m in seen if m["type"] == "sample"]
    assert samples and all(m["run_id"] == final["id"] for m in samples)
    assert progress, "no progress messages"
    span = progress[-1][0] - progress[0][0]
    if span > 0.5:
        # At least 10 a second while running (wall time; the emulator is time-scaled).
        assert (len(progress) - 1) / span >= 10.0
    assert progress[-1][1]["progress"] <= 1.0

    with server.client() as c:
        run = c.get(f"/api/runs/{final['id']}").json()
        text = c.get(f"/api/runs/{final['id']}/samples.csv").text
        commands = c.get(f"/api/plans/{plan['id']}/commands").text
        listed = c.get("/api/runs", params={"plan_id": plan["id"]}).json()
    assert run["state"] == "completed" and run["progress"] == 1.0
    assert run["sample_count"] == len(run["samples"]["t"]) >= len(samples) > 0
    assert run["errors"]["samples"] > 0
    # The reported path stays near the plan: within the predicted error plus a margin for
    # positions read one leg at a time while the others are estimated.
    assert run["errors"]["path_error_max"] < plan["errors"]["path_error_max"] + 0.05
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0][:2] == ["t_s", "steps1"] and len(rows) - 1 == run["sample_count"]
    assert len(commands.splitlines()) == plan["command_count"]
    assert listed[0]["id"] == final["id"]


@pytest.mark.parametrize("case", ["triangle", "spiral"])
def test_study_case_runs_to_completion(server: ServerProcess, case: str) -> None:
    run_case(server, case)


def test_two_executes_at_once_exactly_one_starts(server: ServerProcess) -> None:
    plan = plan_case(server, "triangle")
    server.homed()
    barrier = threading.Barrier(2)
    answers: list[httpx.Response] = []

    def execute() -> None:
        with server.client() as c:
            barrier.wait(5)
            answers.append(c.post(f"/api/plans/{plan['id']}/execute"))

    threads = [threading.Thread(target=execute) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    codes = sorted(r.status_code for r in answers)
    assert codes == [202, 409], [r.text for r in answers]
    started = next(r for r in answers if r.status_code == 202).json()
    refused = next(r for r in answers if r.status_code == 409).json()
    assert f"run {started['id']} is active" in refused["detail"]
    with server.client() as c:
        assert c.post("/api/stop").json()["sent"] is True
    server.wait_status(lambda s: s["run"] is None and s["state"] in ("idle", "unhomed"))
    with server.client() as c:
        run = c.get(f"/api/runs/{started['id']}").json()
        assert len(c.get("/api/runs", params={"plan_id": plan["id"]}).json()) == 1
    assert run["state"] == "stopped"


async def _estop_under_load(base_url: str, clients: int, presses: int) -> dict[str, Any]:
    """``clients`` connections polling status back to back; meanwhile ``presses`` emergency
    stops, the first while the run moves (the rest find it stopped: the stop always answers)."""
    polls: list[float] = []
    until = time.monotonic() + 0.5 + presses * 0.05 + 0.5
    pollers = [asyncio.create_task(poll_status(base_url, until, polls)) for _ in range(clients)]
    await asyncio.sleep(0.5)  # let the load build before the stop is pressed
    estops, answers = await press_estop(base_url, presses, 0.05)
    await asyncio.gather(*pollers)
    estops.sort()
    polls.sort()
    return {
        "first": answers[0],
        "estop_p99_s": estops[int(0.99 * (len(estops) - 1))],
        "estop_max_s": estops[-1],
        "polls": len(polls),
        "poll_p99_s": polls[int(0.99 * (len(polls) - 1))],
    }


def test_estop_answers_at_once_while_50_clients_poll(server: ServerProcess) -> None:
    plan = plan_case(server, "spiral")
    server.homed()
    with server.events() as ws:
        ws.recv(timeout=10)
        with server.client() as c:
            run = c.post(f"/api/plans/{plan['id']}/execute").json()
        # Wait until the run really moves: its first sample.
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            message = ws.recv(timeout=max(deadline - time.monotonic(), 0.01))
            if '"type":"sample"' in message:
                break
    result = asyncio.run(_estop_under_load(server.base_url, clients=50, presses=20))
    assert result["first"]["state"] == "estopped" and result["first"]["sent"] is True
    assert result["estop_p99_s"] < 0.1, result
    assert result["polls"] > 200, result
    with server.client() as c:
        stopped = c.get(f"/api/runs/{run['id']}").json()
        refused = c.post(f"/api/plans/{plan['id']}/execute")
        actions = [line["text"] for line in c.get("/api/log", params={"kind": "action"}).json()]
    assert stopped["state"] == "estopped", stopped["fault"]
    assert refused.status_code == 409 and "emergency stop" in refused.json()["detail"]
    assert any(text.startswith("emergency stop") for text in actions)


def test_a_killed_worker_is_a_fault_and_is_replaced(server: ServerProcess) -> None:
    status = server.homed()
    old = status["worker"]["pid"]
    os.kill(old, signal.SIGKILL)
    fault = server.wait_status(lambda s: s["state"] == "fault", timeout=30)
    assert fault["fault"]["reason"] == "worker_died"
    assert fault["homed"] is False
    replaced = server.wait_status(
        lambda s: s["worker"]["alive"] and s["worker"]["pid"] not in (None, old), timeout=30
    )
    assert not pid_alive(old)
    assert replaced["worker"]["restarts"] >= 1
    with server.client() as c:
        assert c.post("/api/plans/1/execute").status_code == 409
        c.post("/api/reset").raise_for_status()
    ready = server.wait_status(lambda s: s["state"] in ("unhomed", "idle"), timeout=30)
    assert ready["homed"] is False and ready["state"] == "unhomed"
    assert server.homed()["state"] == "idle"


def test_the_circle_runs_at_38400_baud(server: ServerProcess) -> None:
    """The circle's 100 continuous-mode segments need more line time than 9600 baud has: the
    planner refuses it there (PROTOCOL.md), and it runs at 38400."""
    with server.client(timeout=60) as c:
        refused = c.post("/api/plans", json={"case": "circle"})
    assert refused.status_code == 422 and "line time" in refused.json()["detail"]
    set_baud(server, 38400)
    try:
        run_case(server, "circle")
    finally:
        set_baud(server, 9600)


def test_a_configuration_change_restarts_the_line(server: ServerProcess) -> None:
    plan = plan_case(server, "triangle")
    status = server.homed()
    with server.client() as c:
        config = c.get("/api/config").json()
        same = c.put("/api/config", json=config)
        assert same.status_code == 200
        assert c.get("/api/status").json()["worker"]["pid"] == status["worker"]["pid"]
        changed = {**config, "serial": {**config["serial"], "baud": 19200}}
        assert c.put("/api/config", json=changed).json()["serial"]["baud"] == 19200
    restarted = server.wait_status(
        lambda s: s["worker"]["pid"] != status["worker"]["pid"] and s["state"] == "unhomed"
    )
    assert restarted["homed"] is False
    server.homed()
    with server.client() as c:
        stale = c.post(f"/api/plans/{plan['id']}/execute")
        assert stale.status_code == 409 and "another configuration" in stale.json()["detail"]
        assert c.put("/api/config", json=config).status_code == 200
        assert c.get("/api/config").json() == config
