"""A real worker process on a real emulator process, for the integration tests."""

from __future__ import annotations

import queue
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from server.config import ConsoleConfig
from server.emulator import EmulatorProcess
from server.worker import WorkerHandle
from stewart_core import PlatformGeometry, inverse_kinematics
from stewart_core.indexer import IndexerConfig, format_number
from stewart_core.plan import CommandStream, IndexerMove, Plan, PlanSummary, ScheduledCommand

Event = dict[str, Any]


class Rig:
    """Emulator + worker. Every event the worker sent is kept in ``seen`` in arrival order."""

    def __init__(self, time_scale: float, baud: int = 9600) -> None:
        self.time_scale = time_scale
        self.directory = Path(tempfile.mkdtemp(prefix="rig-", dir="/tmp"))
        self.emulator = EmulatorProcess.spawn(
            self.directory / "tty", time_scale=time_scale, baud=baud
        )
        config = ConsoleConfig()
        if baud != config.serial.baud:
            config = ConsoleConfig.from_dict(
                {**config.to_dict(), "serial": {**config.serial.to_dict(), "baud": baud}}
            )
        self.config = config
        self.worker = WorkerHandle(config, str(self.emulator.link), time_scale=time_scale)
        self.worker.start()
        self.seen: list[tuple[float, Event]] = []

    def close(self) -> None:
        self.worker.shutdown()
        self.emulator.terminate()
        shutil.rmtree(self.directory, ignore_errors=True)

    def wait(
        self, predicate: Callable[[Event], bool], timeout: float = 20.0, what: str = "event"
    ) -> Event:
        """The next event (after those already seen) that satisfies ``predicate``."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                event = self.worker.events.get(timeout=0.1)
            except queue.Empty:
                continue
            self.seen.append((time.monotonic(), event))
            if predicate(event):
                return event
        recent = [
            {k: v for k, v in e.items() if k != "stats"}
            for _, e in self.seen[-12:]
            if e["type"] not in ("log", "sample", "progress")
        ]
        raise AssertionError(f"timed out after {timeout} s waiting for {what}; recent: {recent}")

    def wait_each(self, kinds: set[str], timeout: float = 20.0) -> dict[str, Event]:
        """One event of each kind, in whatever order they come (a stop's report and the run's
        end race each other)."""
        found: dict[str, Event] = {}
        self.wait(
            lambda e: (
                bool(found.setdefault(e["type"], e) if e["type"] in kinds else None)
                and set(found) >= kinds
            ),
            timeout,
            f"each of {sorted(kinds)}",
        )
        return found

    def wait_state(self, state: str, timeout: float = 20.0) -> Event:
        return self.wait(
            lambda e: e["type"] == "state" and e["state"] == state, timeout, f"state {state}"
        )

    def events(self, kind: str) -> list[Event]:
        return [e for _, e in self.seen if e["type"] == kind]

    def ready(self) -> None:
        """Connected and homed (current position taken as home)."""
        self.wait_state("unhomed")
        self.worker.send({"op": "home", "mode": "set"})
        self.wait_state("idle")

    def machine_seconds(self, wall: float) -> float:
        return wall * self.time_scale

    def units_at_rest(self, machine_timeout: float = 3.0) -> list[dict[str, Any]]:
        """The emulator's units once none moves, polled for at most ``machine_timeout``.

        A stop the worker has written still has the characters handed to the port before it
        to cross the emulated line, so the units take it a few character times later.
        """
        deadline = time.monotonic() + machine_timeout / self.time_scale
        while True:
            units: list[dict[str, Any]] = self.emulator.request("state")["units"]
            if not any(u["moving"] for u in units) or time.monotonic() > deadline:
                return units
            time.sleep(0.001)


def manual_summary(
    duration: float,
    segments: int,
    commands: Sequence[ScheduledCommand],
    velocity: float,
    accel: float,
) -> PlanSummary:
    """The summary of a hand-made plan that stays near the home pose, at 9600 baud."""
    geometry = PlatformGeometry()
    home = tuple(float(v) for v in inverse_kinematics(geometry, geometry.home))
    lead = IndexerConfig().lead
    return PlanSummary(
        duration_s=duration,
        segments=segments,
        leg_min=home,
        leg_max=home,
        peak_speed=(velocity * lead,) * 6,
        peak_accel=(accel * lead,) * 6,
        total_bytes=sum(c.nbytes for c in commands),
        peak_line_utilization=0.0,
        baud=9600,
    )


def preset_plan(
    steps: Sequence[int], accel: float = 10.0, velocity: float = 1.0, start: float = 0.3
) -> Plan:
    """One synchronised normal-mode move per leg from the home pose, G broadcast at ``start``."""
    geometry = PlatformGeometry()
    indexer = IndexerConfig()
    home = inverse_kinematics(geometry, geometry.home)
    commands: list[ScheduledCommand] = []
    moves: list[IndexerMove] = []
    char_time = 10.0 / 9600
    for unit, count in enumerate(steps, start=1):
        if count == 0:
            continue
        for text in (
            f"{unit}MN",
            f"{unit}A{format_number(accel)}",
            f"{unit}V{format_number(velocity)}",
            f"{unit}D{count:+d}",
        ):
            commands.append(ScheduledCommand(start, text))
    commands.append(ScheduledCommand(start, "G", go=True))
    acts = start + 2 * char_time
    for unit, count in enumerate(steps, start=1):
        if count:
            moves.append(
                IndexerMove(unit, "MN", acts, accel, velocity, 1 if count > 0 else -1, count)
            )
    longest = max(abs(s) for s in steps) / indexer.steps_per_rev
    duration = acts + velocity / accel + longest / velocity + 0.1
    summary = manual_summary(duration, 1, commands, velocity, accel)
    return Plan(
        planner="manual",
        params={},
        path={},
        indexer=indexer,
        start_lengths=tuple(float(v) for v in home),
        moves=tuple(moves),
        commands=CommandStream.of(commands),
        final_steps=tuple(int(s) for s in steps),
        summary=summary,
    )


def continuous_plan(velocity: float = 1.0, accel: float = 10.0, hold: float = 6.0) -> Plan:
    """Every leg ramps up in continuous mode (+ for odd legs, − for even), holds, and stops."""
    geometry = PlatformGeometry()
    indexer = IndexerConfig()
    home = inverse_kinematics(geometry, geometry.home)
    char_time = 10.0 / 9600
    start = 0.3
    commands: list[ScheduledCommand] = []
    for unit in range(1, 7):
        direction = "+" if unit % 2 else "-"
        for text in (f"{unit}MC", f"{unit}A{format_number(accel)}", f"{unit}H{direction}"):
            commands.append(ScheduledCommand(start, text))
        commands.append(ScheduledCommand(start, f"{unit}V{format_number(velocity)}"))
    commands.append(ScheduledCommand(start, "G", go=True))
    stop_at = start + hold
    for unit in range(1, 7):
        commands.append(ScheduledCommand(stop_at, f"{unit}V0", after=start + 0.1))
    commands.append(ScheduledCommand(stop_at, "G", go=True))
    moves = []
    for unit in range(1, 7):
        sign = 1 if unit % 2 else -1
        moves.append(IndexerMove(unit, "MC", start + 2 * char_time, accel, velocity, sign))
        moves.append(IndexerMove(unit, "MC", stop_at + 2 * char_time, accel, 0.0, sign))
    summary = manual_summary(stop_at + velocity / accel + 0.2, 2, commands, velocity, accel)
    draft = Plan(
        "manual",
        {},
        {},
        indexer,
        tuple(float(v) for v in home),
        tuple(moves),
        tuple(commands),
        (0,) * 6,
        summary,
    )
    final = np.rint(draft.leg_steps(summary.duration_s)[0]).astype(int)
    return Plan(
        "manual",
        {},
        {},
        indexer,
        draft.start_lengths,
        draft.moves,
        draft.commands,
        tuple(int(v) for v in final),
        summary,
    )
