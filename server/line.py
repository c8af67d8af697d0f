"""The RS-232 line to the indexer chain, as the worker drives it (PROTOCOL.md, docs/emulator.md).

One :class:`Line` owns the pyserial port. It paces transmission at the baud rate (never more
than about one character ahead of the wire, so an emergency stop overtakes everything), checks
the echo of every character, collects ``*``-replies, and keeps the link statistics.
"""

from __future__ import annotations

import collections
import contextlib
import queue
import select
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import serial

DELIMITERS = (0x20, 0x0D)
#: Longest the reader waits for input before it looks at whether the line is closing.
READ_WAIT_S = 0.005

#: Reasons a fault can carry (docs/worker.md).
ECHO_MISMATCH = "echo_mismatch"
ECHO_TIMEOUT = "echo_timeout"
REPLY_TIMEOUT = "reply_timeout"
PORT_VANISHED = "port_vanished"


class LinkError(Exception):
    """The line failed: ``reason`` is one of the constants above, ``unit`` the unit if known."""

    def __init__(self, reason: str, message: str, unit: int | None = None) -> None:
        super().__init__(message)
        self.reason = reason
        self.unit = unit


class Aborted(Exception):
    """A stop or emergency stop was requested: the operation in progress must end now."""


#: How many deadline misses :class:`LinkStats` keeps in detail.
MISSES_KEPT = 20


@dataclass
class LinkStats:
    """Bytes each way, utilization, G lateness, deadline misses, retries and faults."""

    tx_bytes: int = 0
    rx_bytes: int = 0
    busy_s: float = 0.0
    started: float = field(default_factory=time.monotonic)
    g_late_ms: list[float] = field(default_factory=list)
    deadline_misses: int = 0
    retries: int = 0
    faults: int = 0
    # The first misses, for the operator: (command index, text, ms late).
    misses: list[tuple[int, str, float]] = field(default_factory=list)

    def miss(self, index: int, text: str, late_ms: float) -> None:
        """Count a command that went out, or finished, after its deadline."""
        self.deadline_misses += 1
        if len(self.misses) < MISSES_KEPT:
            self.misses.append((index, text, late_ms))

    def to_dict(self, time_scale: float) -> dict[str, object]:
        elapsed = max(time.monotonic() - self.started, 1e-9)
        late = sorted(self.g_late_ms)

        def pct(q: float) -> float | None:
            if not late:
                return None
            return late[min(len(late) - 1, round(q * (len(late) - 1)))]

        return {
            "tx_bytes": self.tx_bytes,
            "rx_bytes": self.rx_bytes,
            "utilization": min(self.busy_s / elapsed, 1.0),
            "g_late_ms": {
                "p50": pct(0.5),
                "p99": pct(0.99),
                "max": late[-1] if late else None,
                "count": len(late),
            },
            "deadline_misses": self.deadline_misses,
            "misses": [
                {"index": index, "text": text, "late_ms": late} for index, text, late in self.misses
            ],
            "retries": self.retries,
            "faults": self.faults,
            "time_scale": time_scale,
        }


class UrgentSend(NamedTuple):
    """When an urgent command's first character is completely on the wire (``done``), and
    the earliest the line let it start (``line_ready``: after the character in flight and the
    space that ends a command the stop cut short). Wall seconds."""

    done: float
    line_ready: float


@dataclass
class Reply:
    text: str  # without the leading '*' and the CR
    received: float  # monotonic wall time


class Line:
    """Paced, echo-checked access to the serial port.

    All times given to and returned by this class are wall-clock monotonic seconds; the
    emulated-time factor ``time_scale`` only shortens the character time.
    """

    def __init__(
        self,
        port: str,
        baud: int,
        *,
        time_scale: float = 1.0,
        echo_timeout: float = 0.2,
        on_log: Callable[[str, str], None] | None = None,
    ) -> None:
        self.port_name = port
        self.baud = baud
        self.time_scale = time_scale
        # 10 bit times per character (8N1), in wall seconds.
        self.char_time = 10.0 / baud / time_scale
        # How far ahead of the wire the writer may run: one character, or one scheduler
        # quantum when characters are shorter than that (a time-scaled emulator).
        self.allowance = max(self.char_time, 0.001)
        self.echo_timeout = echo_timeout
        self.stats = LinkStats()
        self._on_log = on_log
        self._serial: serial.Serial | None = None
        self._lock = threading.Lock()
        # Held while characters are read and taken, so a late verdict can read what is waiting
        # without reordering it against the reader thread.
        self._rx_lock = threading.Lock()
        self._expected: collections.deque[tuple[int, float]] = collections.deque()
        self._replies: queue.Queue[Reply] = queue.Queue()
        self._reply_buffer = bytearray()
        self._in_reply = False
        self._error: LinkError | None = None
        self._line_free_at = 0.0
        self._last_byte = 0x20
        self._reader: threading.Thread | None = None
        self._closing = threading.Event()
        self.abort = threading.Event()

    # -- open / close ------------------------------------------------------------------------

    def open(self) -> None:
        try:
            self._serial = serial.Serial(
                self.port_name,
                self.baud,
                bytesize=serial.EIGHTBITS,
                parity=serial.PARITY_NONE,
                stopbits=serial.STOPBITS_ONE,
                timeout=READ_WAIT_S,
                write_timeout=1.0,
                xonxoff=False,
                rtscts=False,
                exclusive=True,
            )
        except (serial.SerialException, OSError) as exc:
            raise LinkError(PORT_VANISHED, f"cannot open {self.port_name}: {exc}") from None
        self._serial.reset_input_buffer()
        self._error = None
        self._expected.clear()
        self._closing.clear()
        self._reader = threading.Thread(target=self._read_loop, name="line-rx", daemon=True)
        self._reader.start()

    def close(self) -> None:
        self._closing.set()
        if self._reader is not None:
            self._reader.join(timeout=1.0)
            self._reader = None
        if self._serial is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self._serial.close()
            self._serial = None

    @property
    def is_open(self) -> bool:
        return self._serial is not None

    # -- transmit ----------------------------------------------------------------------------

    def send(self, text: str, *, urgent: bool = False) -> float:
        """Put ``text`` and a space delimiter on the line, paced at the baud rate.

        Returns the wall time the delimiter is fully on the wire. A non-urgent send stops with
        :class:`Aborted` as soon as a stop was requested (at most the character in progress
        goes out); an urgent one (S, K) ignores the abort flag.
        """
        self.check()
        data = (text + " ").encode("ascii")
        done_at = time.monotonic()
        for byte in data:
            while True:
                if not urgent and self.abort.is_set():
                    raise Aborted()
                wait = self._line_free_at - self.allowance - time.monotonic()
                if wait <= 0:
                    break
                time.sleep(min(wait, 0.002))
            done_at = self._write_byte(byte, urgent=urgent)
        if self._on_log is not None:
            self._on_log("tx", text)
        return done_at

    def send_now(self, text: str) -> UrgentSend:
        """Write ``text`` at once, ahead of anything queued (stop and emergency stop).

        A command cut short by the stop is ended with a space first, so the stop is a command
        of its own and not the tail of another one.
        """
        data = (text + " ").encode("ascii")
        with self._lock:
            line_free = max(self._line_free_at, time.monotonic())
            if self._last_byte not in DELIMITERS:
                data = b" " + data
        first_done = 0.0
        for byte in data:
            done_at = self._write_byte(byte, urgent=True)
            if not first_done and byte not in DELIMITERS:
                first_done = done_at
        if self._on_log is not None:
            self._on_log("tx", text)
        return UrgentSend(first_done, line_free + (len(data) - len(text) - 1) * self.char_time)

    def _write_byte(self, byte: int, *, urgent: bool = False) -> float:
        with self._lock:
            # Checked under the lock: once a stop has set ``abort`` and written its character,
            # no other character can follow it.
            if not urgent and self.abort.is_set():
                raise Aborted()
            port = self._serial
            if port is None:
                raise LinkError(PORT_VANISHED, f"{self.port_name} is closed")
            now = time.monotonic()
            try:
                port.write(bytes((byte,)))
            except (serial.SerialException, OSError) as exc:
                self._fail(LinkError(PORT_VANISHED, f"{self.port_name} vanished: {exc}"))
                raise self._error from None  # type: ignore[misc]
            start = max(now, self._line_free_at)
            self._line_free_at = start + self.char_time
            self._expected.append((byte, now))
            self._last_byte = byte
            self.stats.tx_bytes += 1
            self.stats.busy_s += self.char_time
            return self._line_free_at

    def line_free_at(self) -> float:
        return self._line_free_at

    def tx_time(self, nchars: int) -> float:
        """Wall seconds ``nchars`` characters take on the wire."""
        return nchars * self.char_time

    # -- receive -----------------------------------------------------------------------------

    def _read_loop(self) -> None:
        while not self._closing.is_set():
            port = self._serial
            if port is None:
                return
            try:
                # Wait outside the lock, so a verdict that takes what is waiting never waits
                # on this thread's wait.
                if not select.select([port.fileno()], [], [], READ_WAIT_S)[0]:
                    continue
            except (serial.SerialException, OSError, TypeError, ValueError) as exc:
                if not self._closing.is_set():
                    self._fail(LinkError(PORT_VANISHED, f"{self.port_name} vanished: {exc}"))
                return
            with self._rx_lock:
                try:
                    # Nothing waiting once readable: taken by a verdict, or the port hung up
                    # (then the read raises).
                    data = port.read(port.in_waiting or 1)
                except (serial.SerialException, OSError, TypeError) as exc:
                    if not self._closing.is_set():
                        self._fail(LinkError(PORT_VANISHED, f"{self.port_name} vanished: {exc}"))
                    return
                if data:
                    self._receive(data)

    def _take_waiting(self) -> None:
        """Take what the port already holds, before a timeout is declared.

        On a loaded host the reader thread can go unscheduled for longer than a timeout while
        the echo or reply sits in the port: the chain answered in time, this process had not
        read it yet.
        """
        port = self._serial
        if port is None:
            return
        with self._rx_lock:
            try:
                waiting = port.in_waiting
                if waiting:
                    self._receive(port.read(waiting))
            except (serial.SerialException, OSError, TypeError):
                return  # the reader thread reports a vanished port

    def _receive(self, data: bytes) -> None:
        now = time.monotonic()
        completed: list[str] = []
        with self._lock:
            self.stats.rx_bytes += len(data)
            for byte in data:
                if self._in_reply:
                    if byte == 0x0D:
                        text = self._reply_buffer.decode("ascii", errors="replace")
                        self._replies.put(Reply(text, now))
                        completed.append(text)
                        self._reply_buffer.clear()
                        self._in_reply = False
                    else:
                        self._reply_buffer.append(byte)
                    continue
                if self._expected and byte == self._expected[0][0]:
                    self._expected.popleft()
                    continue
                if byte == ord("*"):
                    self._in_reply = True
                    continue
                if self._error is None:
                    want = chr(self._expected[0][0]) if self._expected else "nothing"
                    self._error = LinkError(
                        ECHO_MISMATCH,
                        f"echo mismatch: sent {want!r}, received {chr(byte)!r}",
                    )
                    self.stats.faults += 1
        if self._on_log is not None:
            for text in completed:
                self._on_log("rx", "*" + text)

    def _fail(self, error: LinkError) -> None:
        if self._error is None:
            self._error = error
            self.stats.faults += 1

    def check(self) -> None:
        """Raise the line's standing fault, if any (echo mismatch or timeout, port gone)."""
        # The echo must be back within the character's own time plus the allowance.
        limit = self.echo_timeout + 4 * self.char_time
        if self._error is None and self.oldest_echo_age() > limit:
            self._take_waiting()
            with self._lock:
                late = bool(self._expected) and time.monotonic() - self._expected[0][1] > limit
                if late and self._error is None:
                    self._error = LinkError(
                        ECHO_TIMEOUT,
                        f"no echo for {chr(self._expected[0][0])!r} within "
                        f"{self.echo_timeout * self.time_scale * 1000:.0f} ms",
                    )
                    self.stats.faults += 1
        if self._error is not None:
            raise self._error

    @property
    def error(self) -> LinkError | None:
        return self._error

    def clear_error(self, settle: float = 0.0) -> None:
        """Forget a standing echo fault and resynchronise.

        ``settle``: wall seconds to let echoes still on their way come back first (after a
        stop, its own echo is usually in flight), so they are not taken for the next command's.
        """
        deadline = time.monotonic() + settle
        while self._expected and self._error is None and time.monotonic() < deadline:
            time.sleep(0.001)
        if settle and self._serial is not None:
            time.sleep(min(settle, 4 * self.char_time + 0.002))
        with self._lock:
            self._error = None
            self._expected.clear()
            self._reply_buffer.clear()
            self._in_reply = False
        self.drain_replies()

    def oldest_echo_age(self) -> float:
        """Wall seconds since the oldest character still waiting for its echo was sent."""
        with self._lock:
            return time.monotonic() - self._expected[0][1] if self._expected else 0.0

    def wait_echo(self, deadline: float) -> None:
        """Wait until every character sent so far has echoed (or raise at ``deadline``)."""
        while self._expected:
            self.check()
            if time.monotonic() > deadline:
                self._take_waiting()
                if self._expected:
                    raise LinkError(ECHO_TIMEOUT, "echo did not come back in time")
            time.sleep(0.0005)

    def next_reply(self, timeout: float) -> Reply | None:
        """The next ``*``-reply within ``timeout`` wall seconds, or None."""
        deadline = time.monotonic() + timeout
        while True:
            self.check()
            try:
                return self._replies.get(timeout=min(max(deadline - time.monotonic(), 0), 0.01))
            except queue.Empty:
                if time.monotonic() >= deadline:
                    return self.take_reply()

    def poll_reply(self) -> Reply | None:
        try:
            return self._replies.get_nowait()
        except queue.Empty:
            return None

    def take_reply(self) -> Reply | None:
        """The next reply, counting what the port holds but was not read yet: the last look
        before a reply is declared late."""
        self._take_waiting()
        return self.poll_reply()

    def drain_replies(self) -> None:
        while self.poll_reply() is not None:
            pass
