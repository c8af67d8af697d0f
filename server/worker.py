"""The serial worker: the one process that drives the indexers (DESIGN.md, docs/worker.md).

The server starts it with :class:`WorkerHandle` (multiprocessing, spawn). Inside, three threads
share one :class:`~server.line.Line`:

- the main thread runs operations (connect, home, execute) one at a time, streaming a plan's
  commands ahead of time, each G on its scheduled instant, and position polls in the gaps;
- the line's reader thread checks the echo of every character and collects replies;
- the urgent thread waits on a pipe of its own for stop and emergency stop and puts ``S`` or
  ``K`` on the line at once, ahead of anything queued (Klipper's host/MCU split).

Any fault stops the motion with ``K``, is classified by probing the chain (which unit, what
reason), marks the position uncertain, and leaves the worker answering; a vanished port is
reopened as soon as it comes back.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import multiprocessing.connection
import re
import signal
import sys
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from stewart_core.kinematics import inverse_kinematics
from stewart_core.motion import PresetProfile
from stewart_core.plan import IndexerMove, Plan

from .config import ConsoleConfig
from .line import (
    ECHO_TIMEOUT,
    PORT_VANISHED,
    REPLY_TIMEOUT,
    Aborted,
    Line,
    LinkError,
    Reply,
)

BAD_REPLY = "bad_reply"
W3_REPLY = re.compile(r"[0-9A-Fa-f]{8}")
STOP = b"S"
ESTOP = b"K"

# Approach move from wherever the legs are to a plan's start (normal mode, leg space).
APPROACH_VELOCITY = 2.0  # rev/s
APPROACH_ACCEL = 10.0  # rev/s²
HOMING_VELOCITY = 2.0  # rev/s
# Position polls at most this often (wall seconds): about 30 a second for each unit, far more
# than the scene and the run's record need, without the worker's CPU crowding out its G timing.
POLL_INTERVAL = 0.005
# A leg this far from where the plan puts it has lost or not made its steps.
DEVIATION_LIMIT_STEPS = 2500
# In continuous mode every G's timing error moves the rest of the leg's path (a speed change
# made late), so a leg drifts from its plan without losing a step; it is allowed this much, and
# trimmed by one normal-mode move at the end if within it.
CONTINUOUS_DEVIATION_STEPS = 12500
TRIM_LIMIT_STEPS = 12500


class Fault(Exception):
    """A fault of the machine or the line, with a typed reason and the unit concerned."""

    def __init__(self, reason: str, message: str, unit: int | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.unit = unit


# -- the server's side ---------------------------------------------------------------------------


class WorkerHandle:
    """Start and talk to the worker process (see docs/worker.md for the messages)."""

    def __init__(self, config: ConsoleConfig, port: str, time_scale: float = 1.0) -> None:
        self._ctx = multiprocessing.get_context("spawn")
        self.config = config
        self.port = port
        self.time_scale = time_scale
        self.events: Any = self._ctx.Queue()
        self._commands, self._commands_child = self._ctx.Pipe(duplex=False)
        self._urgent, self._urgent_child = self._ctx.Pipe(duplex=False)
        self._process: Any = None
        self._send_lock = threading.Lock()

    def start(self) -> None:
        # Pipe() returns (receiver, sender): the child reads, this side writes.
        receive_commands, send_commands = self._commands, self._commands_child
        receive_urgent, send_urgent = self._urgent, self._urgent_child
        self._commands, self._urgent = send_commands, send_urgent
        self._process = self._ctx.Process(
            target=worker_main,
            args=(
                self.config.to_dict(),
                self.port,
                self.time_scale,
                receive_commands,
                receive_urgent,
                self.events,
            ),
            name="stewart-worker",
            daemon=True,
        )
        self._process.start()
        receive_commands.close()
        receive_urgent.close()

    def send(self, message: dict[str, Any]) -> None:
        with self._send_lock:
            self._commands.send(message)

    def stop(self) -> None:
        self._urgent.send_bytes(STOP + repr(time.monotonic()).encode())

    def estop(self) -> None:
        self._urgent.send_bytes(ESTOP + repr(time.monotonic()).encode())

    @property
    def alive(self) -> bool:
        return self._process is not None and self._process.is_alive()

    @property
    def pid(self) -> int | None:
        return None if self._process is None else int(self._process.pid)

    @property
    def exitcode(self) -> int | None:
        return None if self._process is None else self._process.exitcode

    def terminate(self) -> None:
        if self._process is not None and self._process.is_alive():
            self._process.terminate()

    def join(self, timeout: float | None = None) -> None:
        if self._process is not None:
            self._process.join(timeout)

    def shutdown(self, timeout: float = 3.0) -> None:
        """Ask the worker to close the port and exit; terminate it if it does not."""
        if self.alive:
            with contextlib.suppress(OSError, ValueError):
                self.send({"op": "shutdown"})
            self.join(timeout)
        if self.alive:
            self.terminate()
            self.join(timeout)


def worker_main(
    config: dict[str, Any],
    port: str,
    time_scale: float,
    commands: multiprocessing.connection.Connection,
    urgent: multiprocessing.connection.Connection,
    events: Any,
) -> None:
    """Entry point of the worker process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the server decides when the worker ends
    # The line's reader thread must not hold the main thread off a G for the default 5 ms.
    sys.setswitchinterval(0.0005)
    worker = Worker(ConsoleConfig.from_dict(config), port, time_scale, events.put)
    threading.Thread(target=worker.urgent_loop, args=(urgent,), daemon=True).start()
    worker.run(commands)


# -- the worker process --------------------------------------------------------------------------


@dataclass
class LegTrack:
    """What one leg is doing during a run, to turn W3 (relative) into absolute steps."""

    origin: int | None = None  # absolute steps at the start of the unit's current move
    previous_origin: int | None = None  # the same for the move before it
    # How much later than planned (plan seconds) the unit's latest G took effect: its move runs
    # the planned profile that much later, so it is compared with the plan that much earlier.
    shift: float = 0.0
    busy_until: float = -math.inf  # plan time its current preset move ends
    continuous: bool = False  # its current move is in continuous mode
    deviation: float = 0.0  # last measured − planned, steps


@dataclass
class RunContext:
    run_id: Any
    plan: Plan
    start_abs: np.ndarray  # (6,) absolute steps at the plan's start
    t0: float = 0.0  # wall time of plan time 0
    legs: list[LegTrack] = field(default_factory=lambda: [LegTrack() for _ in range(6)])
    poll_unit: int = 0
    # The poll awaiting its reply: unit, plan time of the latch, origin of the move it reads.
    outstanding: tuple[int, float, tuple[int | None, int | None], float] | None = None
    last_progress: float = 0.0
    last_poll: float = 0.0


class Worker:
    def __init__(
        self,
        config: ConsoleConfig,
        port: str,
        time_scale: float,
        emit: Any,
    ) -> None:
        self.config = config
        self.port = port
        self.time_scale = float(time_scale)
        self._emit_raw = emit
        self.state = "disconnected"
        self.homed = False
        self.abs_steps: np.ndarray | None = None
        self.resync = False
        self.line: Line | None = None
        self.run_ctx: RunContext | None = None
        self.fault: dict[str, Any] | None = None
        self._urgent_lock = threading.Lock()
        self._stop_kind: bytes | None = None
        self._shutdown = False
        self._last_stats = 0.0
        self._strict = False
        self._connect_error: str | None = None
        geometry = config.geometry
        self.home_lengths = inverse_kinematics(geometry, geometry.home)
        self.step_length = config.indexer.step_length
        self.steps_per_rev = config.indexer.steps_per_rev
        self.reply_timeout = config.serial.reply_timeout_s

    # -- events ----------------------------------------------------------------------------

    def emit(self, kind: str, **fields: Any) -> None:
        # A closed queue means the server went away; it will start a new worker.
        with contextlib.suppress(OSError, ValueError):
            self._emit_raw({"type": kind, **fields})

    def emit_state(self) -> None:
        lengths = None
        steps = None
        if self.homed and self.abs_steps is not None:
            steps = [int(v) for v in self.abs_steps]
            lengths = [float(v) for v in self.home_lengths + self.abs_steps * self.step_length]
        self.emit(
            "state",
            state=self.state,
            homed=self.homed,
            steps=steps,
            lengths=lengths,
            stats=self.stats(),
            fault=self.fault,
        )

    def stats(self) -> dict[str, Any]:
        if self.line is None:
            return {}
        return self.line.stats.to_dict(self.time_scale)

    def set_state(self, state: str) -> None:
        if state != self.state:
            self.state = state
            self.emit_state()

    def log(self, direction: str, text: str) -> None:
        self.emit("log", direction=direction, text=text)

    # -- time ------------------------------------------------------------------------------

    def wall(self, emulated_seconds: float) -> float:
        """Wall seconds for a span of machine (emulated) time."""
        return emulated_seconds / self.time_scale

    # -- main loop -------------------------------------------------------------------------

    def run(self, commands: multiprocessing.connection.Connection) -> None:
        next_connect = 0.0
        while not self._shutdown:
            now = time.monotonic()
            try:
                if self.line is None and now >= next_connect:
                    self.op_connect()
                    next_connect = time.monotonic() + 0.25
                if self.line is not None and self.line.error is not None and self.state != "fault":
                    self.handle_fault(self.line.error)
            except Aborted:
                self.settle_after_stop()
            error = None if self.line is None else self.line.error
            if error is not None and error.reason == PORT_VANISHED:
                self.drop_line()
            try:
                if commands.poll(0.05):
                    message = commands.recv()
                    self.dispatch(message)
            except (EOFError, OSError):
                break
            if time.monotonic() - self._last_stats > 1.0:
                self._last_stats = time.monotonic()
                if self.line is not None:
                    self.emit("stats", **self.stats())
        self.drop_line()

    def dispatch(self, message: dict[str, Any]) -> None:
        op = message.get("op")
        if op == "shutdown":
            self._shutdown = True
            return
        if op == "query":
            self.emit_state()
            return
        if op == "stop":
            self.request_stop(STOP, time.monotonic())
            return
        if op == "estop":
            self.request_stop(ESTOP, time.monotonic())
            return
        # Every other command is explicit: it ends the silence after a stop.
        self._stop_kind = None
        if self.line is not None:
            self.line.abort.clear()
        try:
            if op == "connect":
                self.drop_line()
                self.op_connect()
            elif op == "reset":
                self.op_reset()
            elif op == "home":
                self.op_home(str(message.get("mode", "switches")))
            elif op == "execute":
                self.op_execute(message["run_id"], message["plan"])
            else:
                self.emit("error", message=f"unknown worker command {op!r}")
        except Aborted:
            self.settle_after_stop()

    def settle_after_stop(self) -> None:
        """An operation was cut short by S or K: say where that leaves the machine."""
        if self._stop_kind == ESTOP:
            self.homed = False
            self.set_state("estopped")
            return
        self.resync = True  # S decelerates: no step is lost, but where it stopped is unread
        if self.state in ("homing", "executing", "stopping"):
            self.set_state("idle" if self.homed else "unhomed")

    # -- stop and emergency stop -----------------------------------------------------------

    def urgent_loop(self, urgent: multiprocessing.connection.Connection) -> None:
        while True:
            try:
                data = urgent.recv_bytes()
            except (EOFError, OSError):
                return
            kind = data[:1]
            try:
                requested = float(data[1:].decode())
            except ValueError:
                requested = time.monotonic()
            self.request_stop(kind, requested)

    def request_stop(self, kind: bytes, requested: float) -> None:
        """Put S or K on the line now; nothing else goes out until the next command."""
        with self._urgent_lock:
            line = self.line
            self._stop_kind = kind if self._stop_kind != ESTOP else ESTOP
            if line is None:
                if kind == ESTOP:
                    self.homed = False
                    self.set_state("estopped")
                return
            line.abort.set()
            try:
                sent, line_ready = line.send_now(kind.decode())
            except LinkError:
                sent = line_ready = time.monotonic()
            starts = sent - line.char_time
            latency = max(starts - requested, 0.0) * 1000.0
            # What the line imposed: the character in flight, the space that ends a cut command.
            line_wait = min(max(line_ready - requested, 0.0) * 1000.0, latency)
            self.emit(
                "estop_sent" if kind == ESTOP else "stop_sent",
                latency_ms=latency,
                latency_machine_ms=latency * self.time_scale,
                line_wait_ms=line_wait,
            )
            if kind == ESTOP:
                self.homed = False
                self.set_state("estopped")
            elif self.state == "executing":
                self.set_state("stopping")

    # -- connect ---------------------------------------------------------------------------

    def open_line(self) -> Line:
        line = Line(
            self.port,
            self.config.serial.baud,
            time_scale=self.time_scale,
            # Machine time, but never below what a loaded host may take to schedule a read.
            echo_timeout=max(self.wall(0.15), 0.1),
            on_log=self.log,
        )
        line.open()
        return line

    def drop_line(self) -> None:
        if self.line is not None:
            self.line.close()
            self.line = None
        if self.state not in ("fault", "estopped"):
            self.set_state("disconnected")

    def op_connect(self) -> None:
        try:
            line = self.open_line()
        except LinkError:
            if self.state not in ("fault", "estopped"):
                self.set_state("disconnected")
            return
        self.line = line
        self.relaxed_timeouts()
        try:
            # Whatever the chain was doing while we were away, stop it first, and make sure
            # every unit answers and is at rest.
            for attempt in range(3):
                line.send_now("K")
                line.wait_echo(time.monotonic() + self.wall(0.5) + 1.0)
                busy = [u for u in range(1, 7) if self.query(u, "R").startswith(("B", "C"))]
                if not busy:
                    break
                if attempt == 2:
                    raise Fault("busy", f"unit {busy[0]} stays busy after K", busy[0])
            for unit in range(1, 7):
                for setup in ("LD0", f"MR{self.config.indexer.steps_per_rev}", "MPI"):
                    line.send(f"{unit}{setup}")
            line.wait_echo(time.monotonic() + self.wall(0.5) + 1.0)
        except (LinkError, Fault) as exc:
            # Not a fault of a motion: say why, and try again shortly.
            message = f"connecting to {self.port} failed: {exc}"
            if message != self._connect_error:
                self._connect_error = message
                self.emit("error", message=message)
            self.drop_line()
            return
        self._connect_error = None
        self.homed = False
        self.abs_steps = None
        if self.state not in ("fault", "estopped"):
            self.set_state("unhomed")
        else:
            self.emit_state()

    def strict_timeouts(self) -> None:
        """While legs move: a missing echo or reply is a fault within 0.15 s machine time."""
        self._strict = True
        if self.line is not None:
            self.line.echo_timeout = max(self.wall(0.15), 0.1)

    def relaxed_timeouts(self) -> None:
        """At rest (connect, home, reset): allow a loaded host half a second more."""
        self._strict = False
        if self.line is not None:
            self.line.echo_timeout = max(self.wall(0.15), 0.5)

    def op_reset(self) -> None:
        """Clear a fault or an emergency stop; the position stays uncertain until homed."""
        self.fault = None
        self.relaxed_timeouts()
        if self.line is None:
            self.set_state("disconnected")
            return
        try:
            self.line.clear_error(settle=self.wall(0.1) + 0.05)
            self.probe_chain()
        except (LinkError, Fault) as exc:
            self.report_fault(exc if isinstance(exc, Fault) else Fault(exc.reason, str(exc)))
            return
        self.set_state("idle" if self.homed else "unhomed")

    # -- queries ---------------------------------------------------------------------------

    def query(self, unit: int | None, command: str, timeout: float | None = None) -> str:
        """Send a report command and return its reply (without ``*``)."""
        assert self.line is not None
        self.line.drain_replies()
        self.line.send(f"{'' if unit is None else unit}{command}")
        slack = 0.02 if self._strict else 0.5
        wait = self.wall(self.reply_timeout if timeout is None else timeout) + slack
        reply = self.line.next_reply(wait)
        if reply is None:
            raise Fault(
                REPLY_TIMEOUT,
                f"unit {unit} did not answer {command} within "
                f"{(self.reply_timeout if timeout is None else timeout) * 1000:.0f} ms",
                unit,
            )
        return reply.text

    def read_positions(self) -> np.ndarray:
        """Absolute step counters of the six units (PR)."""
        values = []
        for unit in range(1, 7):
            text = self.query(unit, "PR")
            try:
                values.append(int(text.strip().lstrip("+") or "0"))
            except ValueError:
                raise Fault("bad_reply", f"unit {unit} answered PR with {text!r}", unit) from None
        return np.array(values, dtype=np.int64)

    def wait_ready(self, units: Iterable[int], timeout: float) -> None:
        """Poll R until every unit is at rest (``*R``/``*S``), within ``timeout`` machine s."""
        pending = set(units)
        deadline = time.monotonic() + self.wall(timeout) + 0.5
        while pending:
            for unit in sorted(pending):
                status = self.query(unit, "R")
                if status.startswith(("R", "S")):
                    pending.discard(unit)
            if pending:
                if time.monotonic() > deadline:
                    raise Fault("timeout", f"unit {min(pending)} still busy after {timeout:.1f} s")
                time.sleep(self.wall(0.02))

    # -- homing ----------------------------------------------------------------------------

    def op_home(self, mode: str) -> None:
        if self.line is None:
            self.emit("error", message="not connected")
            return
        if self.state in ("fault", "estopped", "executing"):
            self.emit("error", message=f"cannot home while {self.state}")
            return
        self.set_state("homing")
        try:
            self.wait_ready(range(1, 7), 5.0)
            if mode == "set":
                self.line.send("PZ")
            else:
                self.home_on_switches()
            self.line.wait_echo(time.monotonic() + 1.0)
            self.abs_steps = self.read_positions()
        except LinkError as exc:
            self.handle_fault(exc)
            return
        except Fault as exc:
            self.report_fault(exc)
            return
        if np.any(self.abs_steps != 0):
            self.report_fault(
                Fault("homing_failed", f"counters not zero after PZ: {self.abs_steps}")
            )
            return
        self.homed = True
        self.resync = False
        self.set_state("idle")

    def home_on_switches(self) -> None:
        """GH each leg to its home switch (reversing off an end-of-travel limit), then PZ."""
        assert self.line is not None
        stroke = self.config.geometry.leg_max - self.config.geometry.leg_min
        # GH turns round once at an end-of-travel limit: at most twice the stroke.
        travel_s = 2 * stroke / (HOMING_VELOCITY * self.config.indexer.lead) + 2.0
        for unit in range(1, 7):
            self.line.send(f"{unit}A{APPROACH_ACCEL:.2f}")
            self.line.send(f"{unit}GH-{HOMING_VELOCITY:.2f}")
        self.wait_ready(range(1, 7), travel_s)
        missed = [unit for unit in range(1, 7) if self.query(unit, "RA") not in ("@", "")]
        if missed:
            raise Fault("homing_failed", f"unit {missed[0]} found no home switch", missed[0])
        self.line.send("PZ")

    # -- execution -------------------------------------------------------------------------

    def op_execute(self, run_id: Any, plan: Plan) -> None:
        if self.line is None or self.state != "idle" or not self.homed:
            reason = "not homed" if not self.homed else f"state is {self.state}"
            self.emit("done", run_id=run_id, outcome="refused", message=f"cannot execute: {reason}")
            return
        if plan.indexer.steps_per_rev != self.config.indexer.steps_per_rev:
            self.emit("done", run_id=run_id, outcome="refused", message="plan's indexer differs")
            return
        start_abs = np.rint(
            (np.asarray(plan.start_lengths) - self.home_lengths) / self.step_length
        ).astype(np.int64)
        ctx = RunContext(run_id=run_id, plan=plan, start_abs=start_abs)
        self.run_ctx = ctx
        self.strict_timeouts()
        self.set_state("executing")
        outcome = "completed"
        final: np.ndarray | None = None
        trim: list[int] = [0] * 6
        try:
            if self.resync or self.abs_steps is None:
                self.abs_steps = self.read_positions()
                self.resync = False
            self.approach(ctx)
            self.stream(ctx)
            final, trim = self.finish(ctx)
        except Aborted:
            outcome = "estopped" if self._stop_kind == ESTOP else "stopped"
        except LinkError as exc:
            outcome = "fault"
            self.handle_fault(exc)
        except Fault as exc:
            outcome = "fault"
            if exc.reason == "position_deviation" and self.line is not None:
                # A leg off its plan: stop everything, then ask the chain why.
                with contextlib.suppress(LinkError):
                    self.line.send_now("K")
                exc = self.classify(exc)
            self.report_fault(exc)
        expected = ctx.start_abs + np.asarray(plan.final_steps, dtype=np.int64)
        self.emit(
            "done",
            run_id=run_id,
            outcome=outcome,
            final_steps=None if final is None else [int(v) for v in final],
            expected_steps=[int(v) for v in expected],
            trim_steps=trim,
            stats=self.stats(),
        )
        self.run_ctx = None
        self.relaxed_timeouts()
        if outcome == "completed":
            self.set_state("idle")
        elif outcome == "stopped":
            self.resync = True  # S decelerates: no step lost, but where it stopped is unread
            self.wait_stop(ctx)
            self.set_state("idle")

    def wait_stop(self, ctx: RunContext) -> None:
        """After S the legs decelerate at their A: wait that long without touching the line."""
        moves = ctx.plan.moves
        accel = float(moves.accel.min()) if len(moves) else APPROACH_ACCEL
        speed = float(moves.velocity.max()) if len(moves) else APPROACH_VELOCITY
        time.sleep(self.wall(speed / max(accel, 0.01)))

    def approach(self, ctx: RunContext) -> None:
        """Move every leg in normal mode from where it is to the plan's start, together."""
        assert self.line is not None and self.abs_steps is not None
        distance = ctx.start_abs - self.abs_steps
        if not distance.any():
            return
        spr = self.config.indexer.steps_per_rev
        longest = float(np.abs(distance).max()) / spr
        # Same accel and cruise times for every leg (Algorithm 2, step 4), on the longest leg's.
        velocity = min(APPROACH_VELOCITY, math.sqrt(APPROACH_ACCEL * longest))
        for unit, steps in enumerate(distance.tolist(), start=1):
            if steps == 0:
                continue
            share = abs(steps) / spr / longest
            a = max(round(APPROACH_ACCEL * share, 2), 0.01)
            v = max(round(velocity * share, 2), 0.01)
            self.line.send(f"{unit}MN")
            self.line.send(f"{unit}A{a:.2f}")
            self.line.send(f"{unit}V{v:.2f}")
            self.line.send(f"{unit}D{steps:+d}")
        self.line.send("G")
        duration = velocity / APPROACH_ACCEL + longest / velocity + 1.0
        moved = [unit for unit in range(1, 7) if distance[unit - 1] != 0]
        self.wait_ready(moved, duration * 2 + 2.0)
        self.abs_steps = self.read_positions()
        off = self.abs_steps - ctx.start_abs
        if off.any():
            unit = int(np.argmax(np.abs(off))) + 1
            raise Fault(
                "position_mismatch",
                f"unit {unit} ended the approach {int(off[unit - 1]):+d} steps off",
                unit,
            )

    def stream(self, ctx: RunContext) -> None:
        """Send the plan's commands: set-up ahead of time, every G on its instant, polls between.

        Plan time 0 is when sending starts (stewart_core.plan.Plan); a G starts going out at its
        ``due`` and its unit acts when the delimiter arrives, ``nbytes`` characters later.
        """
        line = self.line
        assert line is not None
        plan = ctx.plan
        go_legs = self._go_legs(plan)
        ctx.t0 = time.monotonic() + 0.005
        for index, cmd in enumerate(plan.commands):
            if cmd.go:
                send_at = ctx.t0 + self.wall(cmd.due)
                self.idle_until(ctx, send_at, spin=True)
                started = time.monotonic()
                acted = line.send(cmd.text)
                late_ms = (started - send_at) * self.time_scale * 1000.0
                line.stats.g_late_ms.append(max(late_ms, 0.0))
                if late_ms > 5.0:
                    line.stats.miss(index, cmd.text, late_ms)
                acted_at = (acted - ctx.t0) * self.time_scale
                for move, from_rest in go_legs.get(index, ()):
                    track = ctx.legs[move.leg - 1]
                    # A G that reaches a unit still finishing its preset move waits for it.
                    begins = max(acted_at, track.busy_until)
                    # A late preset move runs its whole profile late; a late continuous-mode
                    # G changes speed late, which is not a shift of the plan: no shift there.
                    track.shift = begins - move.start if move.mode == "MN" else 0.0
                    track.continuous = move.mode == "MC"
                    if move.mode == "MN":
                        profile = PresetProfile(
                            (move.steps or 0) / self.steps_per_rev, move.accel, move.velocity
                        )
                        track.busy_until = begins + profile.duration
                    if from_rest:
                        planned = self._planned_abs(ctx, move.start)[move.leg - 1]
                        track.previous_origin = track.origin
                        track.origin = round(float(planned))
            else:
                self.idle_until(ctx, ctx.t0 + self.wall(cmd.after), spin=False)
                done = line.send(cmd.text)
                over = done - (ctx.t0 + self.wall(cmd.due))
                if over > 1e-4:
                    line.stats.miss(index, cmd.text, over * self.time_scale * 1000.0)
            self.collect(ctx)
        self.idle_until(ctx, ctx.t0 + self.wall(plan.duration), spin=False)
        self.collect(ctx, wait=True)

    @staticmethod
    def _go_legs(plan: Plan) -> dict[int, tuple[tuple[IndexerMove, bool], ...]]:
        """For each G of the stream: the moves it starts, and whether each starts from rest.

        A G from rest starts a new move (W3 counts from zero): every normal-mode move, and a
        continuous-mode move after a stop. A move starts when its G's delimiter reaches the
        chain: ``nbytes`` characters after the G's ``due``. Found by binary search on the
        moves' start times: a long continuous-mode plan has 10,000 Gs and 60,000 moves.
        """
        table = plan.moves
        order = np.argsort(table.start, kind="stable")
        starts = table.start[order]
        moves = list(table)
        from_rest = np.zeros(len(table), dtype=bool)
        for leg in range(1, 7):
            rows = np.flatnonzero(table.leg == leg)  # the leg's moves, in plan order
            preset, velocity = table.preset[rows], table.velocity[rows]
            after_rest = np.concatenate([[True], preset[:-1] | (velocity[:-1] == 0.0)])
            stopping = ~preset & (velocity == 0.0)
            from_rest[rows] = (preset | after_rest) & ~stopping
        commands = plan.commands
        gos = np.flatnonzero(commands.go)
        acts = commands.due[gos] + commands.nbytes[gos] * (10.0 / plan.summary.baud)
        first = np.searchsorted(starts, acts - 1e-6, side="right")
        last = np.searchsorted(starts, acts + 1e-6, side="left")
        out: dict[int, tuple[tuple[IndexerMove, bool], ...]] = {}
        for index, low, high in zip(gos.tolist(), first.tolist(), last.tolist(), strict=True):
            text = commands.text[index]
            address = int(text[0]) if text[:1].isdigit() else None
            started = (int(k) for k in order[low:high])
            out[index] = tuple(
                (moves[k], bool(from_rest[k]))
                for k in started
                if address is None or moves[k].leg == address
            )
        return out

    def _planned_abs(self, ctx: RunContext, t: float) -> np.ndarray:
        steps: np.ndarray = ctx.start_abs + ctx.plan.leg_steps(t)[0]
        return steps

    def idle_until(self, ctx: RunContext, when: float, *, spin: bool) -> None:
        """Wait for a wall instant, polling positions while the line has room for it."""
        line = self.line
        assert line is not None
        poll_chars = 4  # "nW3" and its delimiter
        while True:
            line.check()
            if line.abort.is_set():
                raise Aborted()
            now = time.monotonic()
            left = when - now
            if left <= 0:
                return
            self.collect(ctx)
            room = when - max(now, line.line_free_at())
            if (
                ctx.outstanding is None
                and room > line.tx_time(poll_chars + 2)
                and now - ctx.last_poll >= POLL_INTERVAL
            ):
                self.poll(ctx)
                ctx.last_poll = now
                continue
            self.progress(ctx)
            if spin and left < 0.002:
                continue  # the last two milliseconds before a G: spin for precision
            time.sleep(min(max(left - (0.0015 if spin else 0.0), 0.0), 0.003))

    def poll(self, ctx: RunContext) -> None:
        """Ask the next moving leg for W3 (steps since its move started)."""
        line = self.line
        assert line is not None
        for _ in range(6):
            ctx.poll_unit = ctx.poll_unit % 6 + 1
            if ctx.legs[ctx.poll_unit - 1].origin is not None:
                break
        else:
            return
        unit = ctx.poll_unit
        # W3 counts from the start of the move in progress when it is latched: remember that
        # move's origin now, before a later G starts another.
        track = ctx.legs[unit - 1]
        origins = (track.origin, track.previous_origin)
        done = line.send(f"{unit}W3")
        latch = (done + line.char_time - ctx.t0) * self.time_scale
        ctx.outstanding = (unit, latch, origins, track.shift)

    def collect(self, ctx: RunContext, wait: bool = False) -> None:
        """Turn the W3 reply, if it came, into a sample; a late reply is a fault."""
        line = self.line
        assert line is not None
        if ctx.outstanding is None:
            return
        unit, latch, origins, shift = ctx.outstanding
        reply: Reply | None
        reply = line.next_reply(self.wall(self.reply_timeout) + 0.05) if wait else line.poll_reply()
        if reply is None and not wait:  # (next_reply has already taken what was waiting)
            age = time.monotonic() - (ctx.t0 + self.wall(latch))
            if age <= self.wall(self.reply_timeout) + 0.02:
                return
            reply = line.take_reply()
        if reply is None:
            if line.oldest_echo_age() > 4 * line.char_time + 0.01:
                # Our own characters are not coming back either: the chain is broken.
                raise LinkError(ECHO_TIMEOUT, f"no echo and no answer from unit {unit}")
            raise Fault(
                REPLY_TIMEOUT,
                f"unit {unit} did not answer W3 within {self.reply_timeout * 1000:.0f} ms",
                unit,
            )
        ctx.outstanding = None
        if not W3_REPLY.fullmatch(reply.text):
            # Characters were lost or changed on the way back: the line is not to be trusted.
            raise LinkError(BAD_REPLY, f"unit {unit} answered W3 with {reply.text!r}", unit)
        raw = int(reply.text, 16)
        relative = raw - (1 << 32) if raw & (1 << 31) else raw
        track = ctx.legs[unit - 1]
        if origins[0] is None:
            return
        # Each leg against the plan delayed by its own latest G's lateness.
        shifts = np.array([leg.shift for leg in ctx.legs])
        shifts[unit - 1] = shift
        planned = ctx.start_abs + np.diagonal(ctx.plan.leg_steps(latch - shifts))
        # A G that reached a unit still finishing its move waits in the buffer: until it runs,
        # W3 still counts the old move. Read it against whichever origin it fits.
        candidates = [o + relative for o in origins if o is not None]
        measured = min(candidates, key=lambda c: abs(c - float(planned[unit - 1])))
        track.deviation = measured - float(planned[unit - 1])
        estimate = planned + np.array([leg.deviation for leg in ctx.legs])
        estimate[unit - 1] = measured
        self.emit(
            "sample",
            run_id=ctx.run_id,
            t=latch,
            unit=unit,
            measured=int(measured),
            steps=[round(v) for v in estimate],
            lengths=[float(v) for v in self.home_lengths + estimate * self.step_length],
        )
        # Allow for the poll's latch time being known only to the host's timing precision.
        velocity = ctx.plan.leg_velocities(latch - shift)[0, unit - 1]
        speed = abs(float(velocity)) * self.steps_per_rev
        uncertainty = 0.01 + 0.01 * self.time_scale
        limit = CONTINUOUS_DEVIATION_STEPS if track.continuous else DEVIATION_LIMIT_STEPS
        if abs(track.deviation) > limit + speed * uncertainty:
            raise Fault(
                "position_deviation",
                f"unit {unit} is {track.deviation:+.0f} steps from its planned position "
                f"at t = {latch:.2f} s",
                unit,
            )

    def progress(self, ctx: RunContext) -> None:
        now = time.monotonic()
        if now - ctx.last_progress < 0.05:
            return
        ctx.last_progress = now
        t = min(max((now - ctx.t0) * self.time_scale, 0.0), ctx.plan.duration)
        self.emit("progress", run_id=ctx.run_id, t=t, duration=ctx.plan.duration)

    def finish(self, ctx: RunContext) -> tuple[np.ndarray, list[int]]:
        """Wait for rest, read PR of every unit and compare with the plan's targets."""
        assert self.line is not None
        plan = ctx.plan
        self.emit("progress", run_id=ctx.run_id, t=plan.duration, duration=plan.duration)
        self.wait_ready(range(1, 7), 5.0)
        expected = ctx.start_abs + np.asarray(plan.final_steps, dtype=np.int64)
        final = self.read_positions()
        off = expected - final
        trim = [0] * 6
        continuous = bool((~plan.moves.preset).any())
        if off.any() and continuous and np.abs(off).max() <= TRIM_LIMIT_STEPS:
            # Continuous mode lands where its G's timing put it: one normal-mode move per leg
            # takes it to the exact target.
            for unit, steps in enumerate(off.tolist(), start=1):
                if steps:
                    self.line.send(f"{unit}MN")
                    self.line.send(f"{unit}A{APPROACH_ACCEL:.2f}")
                    self.line.send(f"{unit}V{0.5:.2f}")
                    self.line.send(f"{unit}D{steps:+d}")
                    self.line.send(f"{unit}G")
                    trim[unit - 1] = steps
            self.wait_ready(range(1, 7), 5.0)
            final = self.read_positions()
            off = expected - final
        self.abs_steps = final
        if off.any():
            unit = int(np.argmax(np.abs(off))) + 1
            self.homed = False
            raise Fault(
                "position_mismatch",
                f"unit {unit} ended {int(-off[unit - 1]):+d} steps from its target",
                unit,
            )
        return final, trim

    # -- faults ----------------------------------------------------------------------------

    def handle_fault(self, error: LinkError) -> None:
        """A line fault: stop everything, find which unit and why, report it."""
        fault = Fault(error.reason, str(error), error.unit)
        if error.reason != PORT_VANISHED and self.line is not None:
            with contextlib.suppress(LinkError):
                self.line.send_now("K")
            fault = self.classify(fault)
        self.report_fault(fault)

    def classify(self, fault: Fault) -> Fault:
        """Probe the chain after a line fault: a reset unit, a tripped limit, a mute unit."""
        line = self.line
        assert line is not None
        deadline = time.monotonic() + self.wall(1.6) + 0.5  # a reset keeps a unit busy 1 s
        while True:
            line.clear_error(settle=self.wall(0.05))
            try:
                found = self.probe_chain()
            except Aborted:
                return fault  # a stop came in meanwhile: report what we know
            except LinkError:
                if time.monotonic() > deadline:
                    return fault
                continue
            except Fault as probe:
                if probe.reason == REPLY_TIMEOUT and fault.reason != ECHO_TIMEOUT:
                    return probe
                if time.monotonic() > deadline:
                    return probe
                continue
            return found or fault

    def probe_chain(self) -> Fault | None:
        """Ask every unit for R; read RA where attention is needed. Returns a found fault."""
        found: Fault | None = None
        for unit in range(1, 7):
            status = self.query(unit, "R")
            if status.startswith(("S", "C")):
                limits = self.query(unit, "RA")
                code = ord(limits[:1] or "@") - 0x40
                if code & 0b1111 and found is None:
                    side = "+ (CW)" if code & 0b0101 else "- (CCW)"
                    found = Fault("limit_tripped", f"unit {unit} hit its {side} limit", unit)
                elif found is None:
                    found = Fault(
                        "unit_reset", f"unit {unit} reset (settings and counters lost)", unit
                    )
        return found

    def report_fault(self, fault: Fault) -> None:
        if self.line is not None and fault.reason not in (PORT_VANISHED,):
            with contextlib.suppress(LinkError):
                self.line.send_now("K")
        self.homed = False
        self.fault = {
            "reason": fault.reason,
            "unit": fault.unit,
            "message": str(fault),
            "position_uncertain": True,
        }
        self.emit("fault", **self.fault)
        if fault.reason == PORT_VANISHED:
            self.drop_line()
        self.set_state("fault")
        self.emit_state()
