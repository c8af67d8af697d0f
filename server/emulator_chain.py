"""The six-unit indexer chain as a state machine in emulated time (PROTOCOL.md, docs/emulator.md).

Nothing here does I/O or reads a clock: every method takes the emulated time it acts at, and
:meth:`Chain.advance` processes what is due in time order. :mod:`server.emulator` owns the
pseudo-terminal and the clock and drives one :class:`Chain` from a single loop.

The line (docs/emulator.md "The line"): host → chain characters are taken one per character time
(10 bit times at the baud); each passes the units in address order — a unit that is resetting or
has echo off does not pass it on — and what reaches the end of the chain is the echo. Chain → host
is paced the same way; a reply is queued right after the echo of the delimiter that ended its
command, replies of one character in address order.

Motion (SPEC §6) is integrated with :class:`~stewart_core.motion.PresetProfile` (MN) and
:class:`~stewart_core.motion.RampProfile` (MC, stops, homing), the profiles the planners'
simulation replays; the steps a motor has taken are :func:`~stewart_core.motion.whole_steps` of
the continuous travel. Switch crossings are found in advance by bisection on the profile, so the
chain has one pending event per unit and never polls.
"""

from __future__ import annotations

import functools
import heapq
import math
import re
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from stewart_core.geometry import PlatformGeometry
from stewart_core.indexer import IndexerConfig, format_number
from stewart_core.kinematics import inverse_kinematics
from stewart_core.motion import PresetProfile, RampProfile, whole_steps

Mode = Literal["MN", "MC"]
MotionKind = Literal["preset", "continuous", "homing"]
#: run: MN move or MC ramp/hold; stop: S or V0 deceleration; seek/brake/return: GH phases.
Phase = Literal["run", "stop", "seek", "brake", "return"]
Profile = PresetProfile | RampProfile

BITS_PER_CHAR = 10  # start + 8 data + stop (PROTOCOL.md "The line": 8N1)
RESET_BUSY_S = 1.0  # Z: busy about 1 s (PROTOCOL.md)
DELIMITERS = frozenset(b" \r\n")  # PROTOCOL.md: space or CR; LF is taken as white space too
MAX_TOKEN = 32  # longer tokens are garbage: dropped whole
MAX_BUFFERED = 1000  # commands a unit's buffer holds; more are ignored
MAX_HISTORY = 64  # segments of the current/last move kept for ``state``
DISTANCE_RANGE = 2_147_483_648  # D: ±2,147,483,648 steps (PROTOCOL.md)
STEP_TOLERANCE = 1e-6  # the tolerance of whole_steps: a switch at an exact step is reached there
TIME_RESOLUTION = 1e-10  # s: switch crossings are located to this (far below a step's time)

#: Immediate commands (PROTOCOL.md "The subset"): acted on when their delimiter arrives.
IMMEDIATE = frozenset({"S", "K", "R", "RA", "W3", "E", "F", "Z"})
#: Settings that report their value when sent without one (``1A`` → ``*A100.00``).
REPORTABLE = frozenset({"A", "V", "D", "LD", "MR"})

_NUMBER = r"(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)"
_VALUE_SYNTAX: dict[str, re.Pattern[str]] = {
    name: re.compile(pattern)
    for name, pattern in {
        "A": f"{_NUMBER}?",
        "V": f"{_NUMBER}?",
        "D": r"(?:[+-]?[0-9]+)?",
        "H": r"[+-]?",
        "LD": r"[0-3]?",
        "GH": rf"[+-]?{_NUMBER}",
        "SSA": r"[01]",
        "SSD": r"0",
        "MR": r"(?:[0-9]+)?",
    }.items()
}
_NO_VALUE = ("MN", "MC", "MPI", "MPA", "G", "PR", "PZ", "CR", *sorted(IMMEDIATE))
#: Longest first, so ``RA`` is not read as ``R`` with value ``A``.
_NAMES = sorted({*_VALUE_SYNTAX, *_NO_VALUE}, key=len, reverse=True)


@dataclass(frozen=True)
class Command:
    """One parsed command: ``1A12.5`` → address 1, name ``A``, value ``12.5``."""

    address: int | None
    name: str
    value: str

    @property
    def immediate(self) -> bool:
        """Immediate (PROTOCOL.md), or a setting's report, which reads without waiting."""
        return self.name in IMMEDIATE or (self.name in REPORTABLE and not self.value)


@functools.lru_cache(maxsize=4096)
def parse_command(token: str) -> Command | None:
    """A token (text between delimiters) as a command, or None if unknown or malformed.

    Leading digits are the address; then the longest known command name; the rest must be a value
    of that command's syntax.
    """
    digits = len(token) - len(token.lstrip("0123456789"))
    address = int(token[:digits]) if digits else None
    rest = token[digits:]
    for name in _NAMES:
        if rest.startswith(name):
            value = rest[len(name) :]
            syntax = _VALUE_SYNTAX.get(name)
            if (syntax is None and value) or (syntax is not None and not syntax.fullmatch(value)):
                return None
            return Command(address, name, value)
    return None


def _sign(x: float) -> int:
    return 1 if x > 0 else -1


@dataclass(frozen=True)
class Switches:
    """A leg's switches as physical step counts from its start length.

    ``cw``: the first step at or beyond ``leg_max`` (the CW, + limit is on from there);
    ``ccw``: the last step at or below ``leg_min``; ``home``: the first step at or beyond the home
    pose's leg length — the home switch is on from there up (docs/emulator.md "Process").
    """

    cw: int
    ccw: int
    home: int

    @classmethod
    def for_leg(
        cls, start: float, home_length: float, geometry: PlatformGeometry, step: float
    ) -> Switches:
        return cls(
            cw=math.ceil((geometry.leg_max - start) / step - STEP_TOLERANCE),
            ccw=math.floor((geometry.leg_min - start) / step + STEP_TOLERANCE),
            home=math.ceil((home_length - start) / step - STEP_TOLERANCE),
        )


@dataclass
class UnitSettings:
    """What Z and power-up restore (docs/emulator.md "Units": MN, A100, V1, D0, LD0, …)."""

    mode: Mode = "MN"
    accel: float = 100.0
    velocity: float = 1.0
    distance: int = 0
    direction: int = 1
    limits: int = 0
    absolute: bool = False
    echo: bool = True
    enabled: bool = True

    def to_dict(self) -> dict[str, Any]:
        return {
            "mode": self.mode,
            "A": self.accel,
            "V": self.velocity,
            "D": self.distance,
            "H": "+" if self.direction > 0 else "-",
            "LD": self.limits,
            "positioning": "absolute" if self.absolute else "incremental",
            "echo": self.echo,
            "enabled": self.enabled,
        }


@dataclass
class Motion:
    """A unit's motion from rest back to rest: one W3 "move" (docs/emulator.md "Units").

    A motion is one or more *runs*, each monotonic in ``direction`` and starting at the whole step
    ``anchor`` (steps from the motion's start); a run is one or more *segments*, each a profile
    begun at ``t0`` with ``base`` steps of the run already travelled. Steps taken are
    ``anchor + whole_steps(travel)``, so quantization is that of one continuous profile per run
    (an MC motion's later ramps continue the first one's travel, as in the plan's replay).
    """

    kind: MotionKind
    steps_per_rev: int
    started_at: float
    direction: int
    home_speed: float = 0.0
    anchor: int = 0
    t0: float = 0.0
    base: float = 0.0
    profile: Profile = field(default_factory=lambda: RampProfile(0.0, 0.0, 1.0))
    target: int | None = None
    phase: Phase = "run"
    reversed: bool = False
    events: list[tuple[float, int, str, int]] = field(default_factory=list)
    segments: list[dict[str, Any]] = field(default_factory=list)

    def set_segment(
        self,
        t: float,
        profile: Profile,
        *,
        base: float = 0.0,
        target: int | None = None,
        phase: Phase = "run",
    ) -> None:
        self.t0, self.profile, self.base, self.target, self.phase = t, profile, base, target, phase
        record: dict[str, Any] = {"at": t, "phase": phase, "anchor": self.anchor, "base": base}
        if isinstance(profile, PresetProfile):
            record.update(
                profile="preset",
                steps=target,
                accel=profile.accel,
                velocity=profile.velocity,
            )
        else:
            record.update(profile="ramp", v0=profile.v0, v1=profile.v1, accel=profile.accel)
        self.segments = [*self.segments[-(MAX_HISTORY - 1) :], record]

    def new_run(self, anchor: int, direction: int) -> None:
        self.anchor, self.direction = anchor, direction

    @property
    def seg_end(self) -> float:
        """End of the preset, or of the ramp (after which a ramp holds v1)."""
        if isinstance(self.profile, PresetProfile):
            return self.t0 + self.profile.duration
        return self.t0 + self.profile.ramp_time

    @property
    def ends_at_rest(self) -> bool:
        return isinstance(self.profile, PresetProfile) or self.profile.v1 == 0.0

    def travel(self, t: float) -> float:
        """Continuous steps travelled in the current run at t (signed)."""
        return self.base + float(self.profile.position(t - self.t0)) * self.steps_per_rev

    def steps(self, t: float) -> int:
        """Whole steps taken since the motion began (the W3 value)."""
        if self.target is not None and t >= self.seg_end:
            return self.anchor + self.target  # a preset ends exactly on its distance
        return self.anchor + int(whole_steps(self.travel(t)))

    def speed(self, t: float) -> float:
        """Signed rev/s at t."""
        return float(self.profile.velocity_at(t - self.t0))

    def reach_time(self, k: int) -> float | None:
        """Earliest time in the current segment at which ``steps`` reaches k, or None.

        Travel is monotonic in ``direction`` within a run, so bisection on the continuous
        profile finds the first instant ``whole_steps`` shows k.
        """
        d = self.direction
        need = d * (k - self.anchor) - STEP_TOLERANCE
        if need <= 0:
            return self.t0

        def short(tau: float) -> bool:
            return d * self.travel(self.t0 + tau) < need

        if not short(0.0):
            return self.t0
        span = self.seg_end - self.t0
        if short(span):
            if self.ends_at_rest:
                return None
            assert isinstance(self.profile, RampProfile)
            # Holding v1 after the ramp: travel is linear from there.
            rest = need - d * self.travel(self.seg_end)
            return self.seg_end + rest / (abs(self.profile.v1) * self.steps_per_rev)
        lo, hi = 0.0, span
        for _ in range(100):  # bounded; ~40 halvings reach TIME_RESOLUTION
            mid = 0.5 * (lo + hi)
            if hi - lo <= TIME_RESOLUTION or mid in (lo, hi):
                break
            if short(mid):
                lo = mid
            else:
                hi = mid
        return self.t0 + hi


class Unit:
    """One indexer at ``address`` 1–6 (PROTOCOL.md "The subset", docs/emulator.md "Units").

    Positions are in steps: ``phys`` counts from the start length (+ lengthens the leg) and is
    where the motor is at rest or where the current motion began; ``zero`` is the physical step
    of the absolute counter's zero (power-up, PZ, Z).
    """

    def __init__(self, address: int, chain: Chain, switches: Switches, start_length: float):
        self.address = address
        self.chain = chain
        self.switches = switches
        self.start_length = start_length
        self.spr = chain.indexer.steps_per_rev
        self.phys = 0
        self.motion: Motion | None = None
        self.buffer: deque[Command] = deque()
        self.reset_until: float | None = None
        self.last_segments: list[dict[str, Any]] = []
        self.move_started_at: float | None = None
        self.move_ended_at: float | None = None
        self._token = bytearray()
        self._overflow = False
        self._power_up()

    def _power_up(self) -> None:
        """Defaults and counters 0: power-up, Z and injected resets."""
        self.settings = UnitSettings()
        self.buffer.clear()
        self.wait: Literal["rest", "ramp"] | None = None
        self.zero = self.phys
        self.last_move = 0
        self.stopped_by = 0  # +1 / -1: the last move was ended by the CW / CCW limit
        self.attention = False
        self._token.clear()
        self._overflow = False

    # -- what the unit reports --------------------------------------------------------------

    def steps(self, t: float) -> int:
        """Physical steps from the start length at t."""
        return self.phys + (self.motion.steps(t) if self.motion else 0)

    def counter(self, t: float) -> int:
        """The absolute position counter (PR)."""
        return self.steps(t) - self.zero

    def w3(self, t: float) -> int:
        return self.motion.steps(t) if self.motion else self.last_move

    def velocity(self, t: float) -> float:
        return self.motion.speed(t) if self.motion else 0.0

    @property
    def resetting(self) -> bool:
        return self.reset_until is not None

    def busy(self, t: float) -> bool:
        """R's busy: preset move, homing, or an MC ramp (including its stop)."""
        m = self.motion
        return m is not None and (m.kind != "continuous" or t < m.seg_end)

    def limit_enabled(self, direction: int) -> bool:
        """LD0 both, LD1 CW disabled, LD2 CCW disabled, LD3 none (PROTOCOL.md)."""
        return self.settings.limits in ((0, 2) if direction > 0 else (0, 1))

    def ra_code(self, t: float) -> str:
        """RA: '@' + last move ended by CW (1) / CCW (2) + CW on (4) / CCW on (8)."""
        here = self.steps(t)
        bits = {1: 1, -1: 2, 0: 0}[self.stopped_by]
        bits |= 4 if here >= self.switches.cw else 0
        bits |= 8 if here <= self.switches.ccw else 0
        return chr(0x40 | bits)

    def length(self, t: float) -> float:
        return self.start_length + self.steps(t) * self.chain.indexer.step_length

    def state(self, t: float) -> dict[str, Any]:
        m = self.motion
        here = self.steps(t)
        return {
            "unit": self.address,
            **self.settings.to_dict(),
            "position": self.counter(t),
            "w3": self.w3(t),
            "steps": here,
            "velocity": self.velocity(t),
            "moving": m is not None,
            "busy": self.busy(t),
            "resetting": self.resetting,
            "attention": self.attention,
            "limits": {
                "cw_on": here >= self.switches.cw,
                "ccw_on": here <= self.switches.ccw,
                "stopped_by": {1: "+", -1: "-", 0: None}[self.stopped_by],
            },
            "home_switch": here >= self.switches.home,
            "length": self.length(t),
            "buffered": len(self.buffer),
            "motion": None if m is None else {"kind": m.kind, "phase": m.phase},
            "move": {
                "started_at": self.move_started_at,
                "ended_at": self.move_ended_at,
                "segments": m.segments if m else self.last_segments,
            },
        }

    # -- input --------------------------------------------------------------------------------

    def feed(self, char: int, t: float) -> None:
        """One character off the line; a delimiter ends the token."""
        if char not in DELIMITERS:
            if len(self._token) >= MAX_TOKEN:
                self._overflow = True
            else:
                self._token.append(char)
            return
        token = self._token.decode("ascii", "replace")
        overflow = self._overflow
        self._token.clear()
        self._overflow = False
        command = parse_command(token) if token and not overflow else None
        if command is not None:
            self.execute(command, t)

    def execute(self, command: Command, t: float) -> None:
        if command.address is not None and command.address != self.address:
            return
        if not self.settings.enabled and command.name != "E":
            return  # F: only E is heard until communication is enabled again
        if command.immediate:
            self._immediate(command, t)
        elif len(self.buffer) < MAX_BUFFERED:
            self.buffer.append(command)
            self.run_buffer(t)

    def _reply(self, body: str, t: float) -> None:
        self.chain.emit(self, f"*{body}\r".encode("ascii"), t)

    def _immediate(self, command: Command, t: float) -> None:
        name = command.name
        if name in REPORTABLE:
            self._reply(self._report(name), t)
        elif name == "R":
            busy = self.busy(t)
            self._reply(("C" if busy else "S") if self.attention else ("B" if busy else "R"), t)
        elif name == "RA":
            self._reply(self.ra_code(t), t)
            self.attention = False
        elif name == "W3":
            self._reply(f"{self.w3(t) & 0xFFFFFFFF:08X}", t)
        elif name == "S":
            self.stop(t)
        elif name == "K":
            self.kill(t)
        elif name in ("E", "F"):
            self.settings.enabled = name == "E"
        elif name == "Z":
            self.reset(t)

    def _report(self, name: str) -> str:
        s, decimals = self.settings, self.chain.indexer.decimals
        if name == "A":
            return "A" + format_number(s.accel, decimals)
        if name == "V":
            return "V" + format_number(s.velocity, decimals)
        if name == "D":
            return f"D{s.distance:+d}"
        if name == "LD":
            return f"LD{s.limits}"
        return f"MR{self.spr}"

    # -- the buffer ---------------------------------------------------------------------------

    def run_buffer(self, t: float) -> None:
        """Run buffered commands in order until one must wait (PROTOCOL.md "buffered")."""
        while self.buffer and not self._blocked(t):
            self._buffered(self.buffer.popleft(), t)

    def _blocked(self, t: float) -> bool:
        m = self.motion
        if m is not None and self.wait == "rest":
            return True  # after an MN G or GH: until the move ends
        if m is not None and self.wait == "ramp" and t < m.seg_end:
            return True  # after an MC G: until the ramp to V is done
        self.wait = None
        head = self.buffer[0].name
        # A G or GH starts a new motion only from rest, except G into a running MC motion.
        return m is not None and (
            head == "GH" or (head == "G" and (self.settings.mode == "MN" or m.kind != "continuous"))
        )

    def _buffered(self, command: Command, t: float) -> None:
        s, name, value = self.settings, command.name, command.value
        indexer = self.chain.indexer
        if name == "MN":
            s.mode = "MN"
        elif name == "MC":
            s.mode = "MC"
        elif name == "A":
            accel = indexer.quantize(float(value))
            if indexer.accel_in_range(accel):
                s.accel = accel
        elif name == "V":
            # V0 is accepted although below the range: in MC, "V0 then G stops" (PROTOCOL.md).
            raw = float(value)
            velocity = indexer.quantize(raw)
            if raw == 0.0 or indexer.velocity_in_range(velocity):
                s.velocity = velocity
        elif name == "D":
            if abs(int(value)) <= DISTANCE_RANGE:
                s.distance = int(value)
        elif name == "H":
            s.direction = {"+": 1, "-": -1, "": -s.direction}[value]
        elif name == "LD":
            s.limits = int(value)
            if self.motion is not None:
                self._plan_events(t)
        elif name in ("MPI", "MPA"):
            s.absolute = name == "MPA"
        elif name == "SSA":
            s.echo = value == "0"
        elif name == "G":
            self._go(t)
        elif name == "GH":
            self._go_home(t, value)
        elif name == "PR":
            self._reply(f"{self.counter(t):+011d}", t)
        elif name == "PZ":
            self.zero = self.steps(t)
        elif name == "CR":
            self.chain.emit(self, b"\r", t)
        # SSD0 and MR (the configured resolution or another) change nothing: accepted, ignored.

    # -- motion -------------------------------------------------------------------------------

    def _start(self, t: float, kind: MotionKind, direction: int, home_speed: float = 0.0) -> Motion:
        self.motion = Motion(kind, self.spr, t, direction, home_speed=home_speed)
        self.stopped_by = 0  # RA's "last move terminated" describes the newest move
        self.move_started_at, self.move_ended_at = t, None
        return self.motion

    def _go(self, t: float) -> None:
        s = self.settings
        if s.mode == "MN":
            steps = s.distance - self.counter(t) if s.absolute else s.distance
            if steps == 0:
                self._start(t, "preset", 1)  # a move of no steps: W3 starts again from 0
                self._finish(t, 0)
                return
            if s.velocity == 0.0:
                return
            m = self._start(t, "preset", _sign(steps))
            m.set_segment(t, PresetProfile(steps / self.spr, s.accel, s.velocity), target=steps)
            self.wait = "rest"
        elif self.motion is None:
            if s.velocity == 0.0:
                return
            m = self._start(t, "continuous", s.direction)
            m.set_segment(t, RampProfile(0.0, s.direction * s.velocity, s.accel))
            self.wait = "ramp"
        else:
            # A G into a running MC motion: ramp from the present speed; its direction stays
            # (H only acts from rest, PROTOCOL.md).
            m = self.motion
            v1 = m.direction * s.velocity
            phase: Phase = "stop" if v1 == 0.0 else "run"
            m.set_segment(t, RampProfile(m.speed(t), v1, s.accel), base=m.travel(t), phase=phase)
            self.wait = "ramp"
        self._plan_events(t)

    def _go_home(self, t: float, value: str) -> None:
        """GHn / GH-n: seek the home switch at n rev/s (docs/emulator.md "GHn")."""
        speed = self.chain.indexer.quantize(float(value.lstrip("+-")))
        if not self.chain.indexer.velocity_in_range(speed):
            return
        direction = -1 if value.startswith("-") else 1
        m = self._start(t, "homing", direction, home_speed=speed)
        m.set_segment(t, RampProfile(0.0, direction * speed, self.settings.accel), phase="seek")
        self.wait = "rest"
        self._plan_events(t)

    def stop(self, t: float) -> None:
        """S: decelerate at A, clear the buffer."""
        self.buffer.clear()
        self.wait = None
        m = self.motion
        if m is None:
            return
        v = m.speed(t)
        if v == 0.0:
            self._finish(t, m.steps(t))
            return
        m.set_segment(t, RampProfile(v, 0.0, self.settings.accel), base=m.travel(t), phase="stop")
        self._plan_events(t)

    def kill(self, t: float, rel: int | None = None) -> None:
        """K (and limits, trips, resets): stop at once, clear the buffer."""
        self.buffer.clear()
        self.wait = None
        if self.motion is not None:
            self._finish(t, self.motion.steps(t) if rel is None else rel)

    def trip(self, t: float, direction: int) -> None:
        """An injected limit trip: stops as by K; RA shows the limit ended the move."""
        self.kill(t)
        self.stopped_by = direction
        self.attention = True

    def reset(self, t: float) -> None:
        """Z: stop at once, defaults, counters 0, busy (deaf, chain broken) for 1 s."""
        if self.motion is not None:
            self._finish(t, self.motion.steps(t))
        self._power_up()
        self.reset_until = t + RESET_BUSY_S

    def _finish(self, t: float, rel: int) -> None:
        assert self.motion is not None
        self.phys += rel
        self.last_move = rel
        self.last_segments = self.motion.segments
        self.motion = None
        self.move_ended_at = t

    def _plan_events(self, t: float) -> None:
        """Precompute the current segment's events: end, ramp done, limit, home switch."""
        m = self.motion
        assert m is not None
        events: list[tuple[float, int, str, int]] = []
        if m.ends_at_rest:
            events.append((m.seg_end, 2, "end", 0))
        elif m.kind == "continuous" and m.seg_end > t:
            events.append((m.seg_end, 3, "ramp", 0))
        if self.limit_enabled(m.direction):
            limit = self.switches.cw if m.direction > 0 else self.switches.ccw
            self._add_crossing(events, t, m, limit - self.phys, "limit")
        if m.phase == "seek":
            start = self.phys + m.anchor
            home = self.switches.home
            if m.direction > 0 and start < home:
                self._add_crossing(events, t, m, home - self.phys, "home")
            elif m.direction < 0 and start >= home:
                self._add_crossing(events, t, m, home - 1 - self.phys, "home")
        events.sort()
        m.events = events

    @staticmethod
    def _add_crossing(
        events: list[tuple[float, int, str, int]], t: float, m: Motion, k: int, kind: str
    ) -> None:
        at = m.reach_time(k)
        if at is not None:
            events.append((max(at, t), 0 if kind == "limit" else 1, kind, k))

    def next_event_time(self) -> float:
        times = [math.inf]
        if self.reset_until is not None:
            times.append(self.reset_until)
        if self.motion is not None and self.motion.events:
            times.append(self.motion.events[0][0])
        return min(times)

    def handle_event(self, t: float) -> None:
        """Process the event due at t (the one ``next_event_time`` named)."""
        if self.reset_until is not None and self.reset_until <= t:
            self.reset_until = None
            self.attention = True  # R answers *S after a reset
            return
        m = self.motion
        assert m is not None and m.events
        _, _, kind, k = m.events.pop(0)
        if kind == "limit":
            self._on_limit(t, m, k)
        elif kind == "home":
            # Home switch changed state: brake at A, then come back to it.
            brake = RampProfile(m.speed(t), 0.0, self.settings.accel)
            m.set_segment(t, brake, base=m.travel(t), phase="brake")
            self._plan_events(t)
        elif kind == "end":
            self._on_end(t, m)
        self.run_buffer(t)

    def _on_limit(self, t: float, m: Motion, k: int) -> None:
        here = m.steps(t)
        at = here if m.direction * here > m.direction * k else k
        if m.phase == "seek" and not m.reversed:
            # Homing that meets a limit turns round and seeks the switch the other way.
            m.reversed = True
            m.new_run(at, -m.direction)
            ramp = RampProfile(0.0, m.direction * m.home_speed, self.settings.accel)
            m.set_segment(t, ramp, phase="seek")
            self._plan_events(t)
            return
        direction = m.direction
        self.kill(t, at)
        self.stopped_by = direction
        self.attention = True

    def _on_end(self, t: float, m: Motion) -> None:
        if m.phase != "brake":
            self._finish(t, m.steps(t))
            return
        stopped = m.steps(t)
        back = self.switches.home - self.phys - stopped
        if back == 0:
            self._finish(t, stopped)
            return
        m.new_run(stopped, _sign(back))
        profile = PresetProfile(back / self.spr, self.settings.accel, m.home_speed)
        m.set_segment(t, profile, target=back, phase="return")
        self._plan_events(t)


@dataclass
class Faults:
    """Injected faults of the control channel (docs/emulator.md "Control channel")."""

    drop: int = 0
    garble: int = 0
    mute: set[int] = field(default_factory=set)
    slow: dict[int, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "drop": self.drop,
            "garble": self.garble,
            "mute": sorted(self.mute),
            "slow": {str(u): d for u, d in sorted(self.slow.items())},
        }


def garble(char: int) -> int:
    """A changed character: a letter's case bit 0x20 flipped, anything else becomes ``?``."""
    if chr(char).isascii() and chr(char).isalpha():
        return char ^ 0x20
    return ord("!") if char == ord("?") else ord("?")


class Chain:
    """Six units on one line, with the line's timing, in emulated seconds."""

    def __init__(
        self,
        geometry: PlatformGeometry,
        indexer: IndexerConfig,
        baud: int,
        start_lengths: Sequence[float] | None = None,
    ):
        self.geometry = geometry
        self.indexer = indexer
        self.char_time = BITS_PER_CHAR / baud
        home = [float(v) for v in inverse_kinematics(geometry, geometry.home)]
        starts = list(home if start_lengths is None else start_lengths)
        if len(starts) != 6:
            raise ValueError(f"need 6 start lengths, got {len(starts)}")
        for leg, length in enumerate(starts, start=1):
            if not geometry.leg_min <= length <= geometry.leg_max:
                raise ValueError(
                    f"start length of leg {leg} ({length}) is outside the stroke "
                    f"{geometry.leg_min}…{geometry.leg_max}"
                )
        step = indexer.step_length
        self.home_lengths = home
        self.units = [
            Unit(leg, self, Switches.for_leg(starts[leg - 1], home[leg - 1], geometry, step), s)
            for leg, s in zip(range(1, 7), starts, strict=True)
        ]
        self.faults = Faults()
        self.now = 0.0
        self._rx: deque[tuple[float, int]] = deque()  # (time taken, char) host → chain
        self._tx: deque[tuple[float, int]] = deque()  # (time delivered, char) chain → host
        self._rx_free = 0.0
        self._tx_free = 0.0
        self._delayed: list[tuple[float, int, int, bytes]] = []  # slow replies
        self._sequence = 0
        self._collecting: list[tuple[Unit, bytes]] | None = None

    # -- the line -----------------------------------------------------------------------------

    def receive(self, data: bytes, t: float) -> None:
        """Characters the host wrote at t: taken one per character time (docs/emulator.md)."""
        for char in data:
            self._rx_free = max(t, self._rx_free) + self.char_time
            self._rx.append((self._rx_free, char))

    @property
    def rx_backlog(self) -> int:
        return len(self._rx)

    def _send(self, data: bytes, t: float) -> None:
        for char in data:
            self._tx_free = max(t, self._tx_free) + self.char_time
            self._tx.append((self._tx_free, char))

    def next_output_time(self) -> float:
        return self._tx[0][0] if self._tx else math.inf

    def take_output(self, t: float) -> bytes:
        """Characters delivered to the host by t, after the injected drop/garble faults."""
        out = bytearray()
        while self._tx and self._tx[0][0] <= t:
            char = self._tx.popleft()[1]
            if self.faults.drop > 0:
                self.faults.drop -= 1
            elif self.faults.garble > 0:
                self.faults.garble -= 1
                out.append(garble(char))
            else:
                out.append(char)
        return bytes(out)

    def line_reset(self, t: float) -> None:
        """The port went away: what was on the wire either way is lost."""
        self._rx.clear()
        self._tx.clear()
        self._rx_free = self._tx_free = t

    def emit(self, unit: Unit, data: bytes, t: float) -> None:
        """A unit's reply, subject to mute and slow."""
        if unit.address in self.faults.mute:
            return
        delay = self.faults.slow.get(unit.address, 0.0)
        if delay > 0.0:
            self._sequence += 1
            heapq.heappush(self._delayed, (t + delay, self._sequence, unit.address, data))
        elif self._collecting is not None:
            self._collecting.append((unit, data))
        else:
            self._deliver(unit, data, t)

    def _deliver(self, unit: Unit, data: bytes, t: float) -> None:
        # A reply travels through the units after its own; a broken link there loses it.
        for other in self.units[unit.address :]:
            if other.resetting or not other.settings.echo:
                return
        self._send(data, t)

    def _take(self, char: int, t: float) -> None:
        """One character enters the chain at unit 1 and passes down it."""
        self._collecting = []
        passed = True
        for unit in self.units:
            if unit.resetting:
                passed = False
                break
            passes_on = unit.settings.echo
            unit.feed(char, t)
            if not passes_on:
                passed = False
                break
        replies, self._collecting = self._collecting, None
        if passed:
            self._send(bytes([char]), t)
        for unit, data in replies:
            self._deliver(unit, data, t)

    # -- time ---------------------------------------------------------------------------------

    def next_event_time(self) -> float:
        """The earliest pending internal event: a character taken, a unit event, a slow reply."""
        times = [u.next_event_time() for u in self.units]
        if self._delayed:
            times.append(self._delayed[0][0])
        if self._rx:
            times.append(self._rx[0][0])
        return min(times)

    def advance(self, t: float) -> None:
        """Process every event due by t, in time order (unit events first at equal times).

        Every event consumes something (a character, a slow reply, a unit's planned event), so
        the loop ends; the guard turns a planning bug into an error instead of a hang.
        """
        same_instant = 0
        while True:
            best: float = math.inf
            source: Unit | str | None = None
            for unit in self.units:
                te = unit.next_event_time()
                if te < best:
                    best, source = te, unit
            if self._delayed and self._delayed[0][0] < best:
                best, source = self._delayed[0][0], "delayed"
            others = best
            if self._rx and self._rx[0][0] < best:
                best, source = self._rx[0][0], "rx"
            if best > t:
                break
            same_instant = same_instant + 1 if best <= self.now else 0
            if same_instant > 100_000:
                raise RuntimeError(f"emulator: events do not advance at t = {best}")
            self.now = max(self.now, best)
            if isinstance(source, Unit):
                source.handle_event(best)
            elif source == "delayed":
                _, _, address, data = heapq.heappop(self._delayed)
                self._deliver(self.units[address - 1], data, best)
            else:
                self._take_run(t, others)
        self.now = max(self.now, t)

    def _take_run(self, t: float, others: float) -> None:
        """Take the characters due by t and before ``others`` (the next other event), up to
        and including the first delimiter.

        Only a delimiter can change a unit (it ends a command), so the other events need not be
        looked at again between the characters of a token.
        """
        while self._rx:
            at, char = self._rx[0]
            if at > t or at >= others:
                return
            self._rx.popleft()
            self.now = max(self.now, at)
            self._take(char, at)
            if char in DELIMITERS:
                return

    # -- faults and inspection ----------------------------------------------------------------

    def unit(self, address: object) -> Unit:
        """The unit at ``address`` as a control request gives it (validated: an int 1–6)."""
        if isinstance(address, bool) or not isinstance(address, int) or not 1 <= address <= 6:
            raise ValueError(f"unit must be 1–6, got {address!r}")
        return self.units[address - 1]

    def state(self, t: float) -> dict[str, Any]:
        return {
            "time": t,
            "faults": self.faults.to_dict(),
            "home_lengths": self.home_lengths,
            "units": [u.state(t) for u in self.units],
        }
