"""Kill -9 the server mid-run: after a restart on the same database the run is ``interrupted``
and its samples are there; nothing the killed server started is left running. SIGTERM mid-run:
K first, the run ``interrupted``, and a clean exit."""

from __future__ import annotations

import csv
import io
import signal
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from api_harness import ServerProcess, iter_events, pid_alive

pytestmark = pytest.mark.integration


def run_spiral_until(
    server: ServerProcess, under_way: Callable[[dict[str, Any], dict[str, Any]], bool]
) -> dict[str, Any]:
    """Home, plan the report's spiral and execute it; follow the events until
    ``under_way(message, run)``. The run must still be running then."""
    server.homed()
    with server.client(timeout=60) as c:
        plan = c.post("/api/plans", json={"case": "spiral"}).json()
    with server.events() as ws:
        ws.recv(timeout=10)
        with server.client() as c:
            run: dict[str, Any] = c.post(f"/api/plans/{plan['id']}/execute").json()
        for message in iter_events(ws, time.monotonic() + 60):
            if message["type"] == "run" and message["run"]["state"] != "running":
                pytest.fail(f"the run ended too soon: {message['run']}")
            if under_way(message, run):
                return run
    pytest.fail("the run never got under way")


def test_a_run_cut_off_by_a_kill_is_interrupted_with_its_samples(tmp_path: Path) -> None:
    db = tmp_path / "console.sqlite3"
    (tmp_path / "first").mkdir()
    (tmp_path / "second").mkdir()
    first = ServerProcess(tmp_path / "first", db=db, time_scale=5.0).start()
    stored = 0

    def samples_stored(message: dict[str, Any], run: dict[str, Any]) -> bool:
        nonlocal stored
        if message["type"] != "sample":
            return False
        with first.client() as c:
            stored = c.get(f"/api/runs/{run['id']}").json()["sample_count"]
        return stored >= 3

    try:
        run = run_spiral_until(first, samples_stored)
        children = set(first.children)
        first.kill()
    finally:
        first.stop()
    for pid in children:
        assert not pid_alive(pid), f"pid {pid} outlived the killed server"

    second = ServerProcess(tmp_path / "second", db=db).start()
    try:
        with second.client() as c:
            after = c.get(f"/api/runs/{run['id']}").json()
            text = c.get(f"/api/runs/{run['id']}/samples.csv").text
            status = c.get("/api/status").json()
            faults = [line["text"] for line in c.get("/api/log", params={"kind": "fault"}).json()]
    finally:
        second.stop()
    assert after["state"] == "interrupted", after["fault"]
    assert after["fault"]["reason"] == "interrupted"
    assert after["sample_count"] >= stored
    assert len(after["samples"]["t"]) == after["sample_count"]
    assert len(list(csv.reader(io.StringIO(text)))) - 1 == after["sample_count"]
    # Errors of the part that ran are computed from the samples that survived.
    assert after["errors"]["samples"] > 0
    assert status["run"] is None and status["homed"] is False
    assert f"run {run['id']} interrupted by a console restart" in faults


def test_sigterm_mid_run_stops_the_legs_keeps_the_run_and_exits_cleanly(tmp_path: Path) -> None:
    db = tmp_path / "console.sqlite3"
    (tmp_path / "first").mkdir()
    (tmp_path / "second").mkdir()
    first = ServerProcess(tmp_path / "first", db=db, time_scale=5.0).start()
    try:
        run = run_spiral_until(
            first, lambda message, run: message["type"] == "progress" and message["progress"] > 0.05
        )
        children = set(first.children)
        assert first.process is not None and len(children) == 2  # the worker and the emulator
        first.process.send_signal(signal.SIGTERM)
        code = first.process.wait(30)
        left = [pid for pid in children if pid_alive(pid)]
    finally:
        first.stop()
    # A normal exit with the signal's status: the emulator stopped, the store closed (its
    # write-ahead log checkpointed away) and multiprocessing cleaned up on the way out.
    assert code == 128 + signal.SIGTERM
    assert left == []
    assert not db.with_name(db.name + "-wal").exists()
    stderr = first.stderr_text()
    assert "Traceback" not in stderr and "leaked" not in stderr, stderr

    second = ServerProcess(tmp_path / "second", db=db).start()
    try:
        with second.client() as c:
            after = c.get(f"/api/runs/{run['id']}").json()
            lines = c.get("/api/log", params={"run_id": run["id"], "limit": 10_000}).json()
            actions = c.get("/api/log", params={"kind": "action"}).json()
    finally:
        second.stop()
    assert after["state"] == "interrupted", after["fault"]
    assert after["fault"]["reason"] == "interrupted"
    assert 0.0 < after["progress"] < 1.0
    assert after["expected_steps"] is not None  # the worker's account of the run, kept
    # The legs were stopped by K before the worker closed the port.
    sent = [line["text"] for line in lines if line["kind"] == "tx"]
    assert "K" in sent[-8:], sent[-8:]
    assert [line["text"] for line in lines if line["kind"] == "action"][-1] == (
        f"run {run['id']} interrupted"
    )
    assert "K on the line" in [line["text"] for line in actions]
