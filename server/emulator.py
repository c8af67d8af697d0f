"""The indexer emulator process: the six-unit chain on a pseudo-terminal (docs/emulator.md).

``stewart emulator --link PATH`` (or ``python -m server.emulator``) opens a pty, points the
symlink PATH at its slave device (raw, 8N1, no flow control, no echo at the tty level), listens
on a UNIX control socket, prints one JSON line ``{"link", "control", "pid", …}`` and runs until
SIGTERM/SIGINT. pyserial opens PATH like any port (PROTOCOL.md "The line").

One thread owns everything: a selector loop over the pty master, the control socket and a signal
wake-up socket advances :class:`~server.emulator_chain.Chain` to the emulated clock (K× wall
time) and writes what the chain delivers when it is due. It sleeps until the next due event, so
an idle emulator uses no CPU. When no host has the port open, reading the master fails with EIO
(and the fd polls as hung up), so the master leaves the selector until a host opens the port
again: inotify's ``IN_OPEN`` on the slave device wakes the loop at once (a probe every 250 ms is a
safety net; every 20 ms where inotify is unavailable).

:class:`EmulatorProcess` starts the emulator as a subprocess for the server and for tests.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import errno
import json
import math
import os
import selectors
import signal
import socket
import subprocess
import sys
import termios
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from .config import BAUD_RATES, ConsoleConfig
from .emulator_chain import Chain

PROBE_INTERVAL_S = 0.02  # wall seconds between checks for a host opening the port …
WATCHED_PROBE_INTERVAL_S = 0.25  # … and only as a safety net when inotify reports opens
IN_OPEN = 0x20  # <sys/inotify.h>
RX_BACKLOG_LIMIT = 4096  # stop reading the master beyond this: the host's writes then block
READ_CHUNK = 4096
MAX_CONTROL_LINE = 65536
SOCKET_PATH_MAX = 100  # sun_path is 108 bytes on Linux

Callback = Callable[[int], None]


class EmulatedClock:
    """Emulated seconds since start, running ``scale`` × wall time (docs/emulator.md "Time")."""

    def __init__(self, scale: float):
        self.scale = scale
        self._origin = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._origin) * self.scale

    def wall_delay(self, emulated: float) -> float:
        """Wall seconds from now until emulated time ``emulated`` (0 if past)."""
        return max(0.0, (emulated - self.now()) / self.scale)


def configure_line(fd: int, baud: int) -> None:
    """Raw 8N1, no flow control, no echo or line editing at the tty level."""
    iflag, oflag, cflag, lflag, ispeed, ospeed, cc = termios.tcgetattr(fd)
    iflag &= ~(
        termios.IGNBRK
        | termios.BRKINT
        | termios.PARMRK
        | termios.ISTRIP
        | termios.INLCR
        | termios.IGNCR
        | termios.ICRNL
        | termios.IXON
        | termios.IXOFF
        | termios.IXANY
    )
    oflag &= ~termios.OPOST
    lflag &= ~(termios.ECHO | termios.ECHONL | termios.ICANON | termios.ISIG | termios.IEXTEN)
    cflag &= ~(termios.CSIZE | termios.PARENB | termios.CSTOPB | termios.CRTSCTS)
    cflag |= termios.CS8 | termios.CREAD | termios.CLOCAL
    speed = getattr(termios, f"B{baud}", None)
    if speed is not None:
        ispeed = ospeed = speed
    cc[termios.VMIN] = 1
    cc[termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, [iflag, oflag, cflag, lflag, ispeed, ospeed, cc])


def _replace_symlink(target: str, link: Path) -> None:
    """Point ``link`` at ``target`` atomically (a reader never sees it missing or half-made)."""
    temporary = link.with_name(f".{link.name}.{os.getpid()}.tmp")
    with contextlib.suppress(FileNotFoundError):
        temporary.unlink()
    os.symlink(target, temporary)
    os.replace(temporary, link)


class OpenWatch:
    """inotify ``IN_OPEN`` on the slave device: a host opening the port wakes the loop at once,
    so its first characters are read without waiting for a probe."""

    def __init__(self, device: str):
        libc = ctypes.CDLL(None, use_errno=True)
        self.fd: int = libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
        if self.fd < 0:
            raise OSError(ctypes.get_errno(), "inotify_init1 failed")
        if libc.inotify_add_watch(self.fd, os.fsencode(device), IN_OPEN) < 0:
            error = ctypes.get_errno()
            os.close(self.fd)
            raise OSError(error, f"inotify_add_watch({device}) failed")

    def drain(self) -> None:
        with contextlib.suppress(BlockingIOError):
            while os.read(self.fd, 4096):
                pass

    def close(self) -> None:
        os.close(self.fd)


class PseudoTerminal:
    """A pty whose slave device is reachable at ``link``. Only the master stays open here."""

    def __init__(self, link: Path, baud: int):
        self.link = link
        self.master, slave = os.openpty()
        try:
            configure_line(slave, baud)
            self.device = os.ttyname(slave)
        finally:
            os.close(slave)
        os.set_blocking(self.master, False)
        self.watch: OpenWatch | None = None
        with contextlib.suppress(OSError, AttributeError):  # no inotify: probing alone
            self.watch = OpenWatch(self.device)
        try:
            _replace_symlink(self.device, link)
        except OSError:
            self.close()
            raise

    @property
    def probe_interval(self) -> float:
        return PROBE_INTERVAL_S if self.watch is None else WATCHED_PROBE_INTERVAL_S

    def close(self) -> None:
        if self.watch is not None:
            self.watch.close()
        os.close(self.master)
        with contextlib.suppress(OSError):
            if os.readlink(self.link) == self.device:
                self.link.unlink()


@dataclass
class _Connection:
    sock: socket.socket
    inbox: bytearray = field(default_factory=bytearray)
    outbox: bytearray = field(default_factory=bytearray)


class ControlServer:
    """The control channel: a UNIX stream socket, one JSON object per line each way."""

    def __init__(
        self,
        path: Path,
        selector: selectors.BaseSelector,
        handle: Callable[[dict[str, Any]], dict[str, Any]],
    ):
        if len(os.fsencode(path)) > SOCKET_PATH_MAX:
            raise ValueError(f"control socket path is too long for a UNIX socket: {path}")
        if path.is_socket():
            path.unlink()  # left behind by an emulator that was killed
        self.path = path
        self.selector = selector
        self.handle = handle
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(os.fspath(path))
        self.sock.listen(8)
        self.sock.setblocking(False)
        self.connections: dict[int, _Connection] = {}
        selector.register(self.sock, selectors.EVENT_READ, self._accept)

    def _accept(self, mask: int) -> None:
        try:
            sock, _ = self.sock.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        connection = _Connection(sock)
        self.connections[sock.fileno()] = connection
        self.selector.register(sock, selectors.EVENT_READ, lambda m: self._serve(connection, m))

    def _serve(self, connection: _Connection, mask: int) -> None:
        if mask & selectors.EVENT_READ:
            try:
                data = connection.sock.recv(65536)
            except BlockingIOError:
                data = None
            except OSError:
                data = b""
            if data == b"":
                self._drop(connection)
                return
            if data:
                connection.inbox += data
            while b"\n" in connection.inbox:
                line, _, rest = connection.inbox.partition(b"\n")
                connection.inbox = bytearray(rest)
                connection.outbox += self._answer(bytes(line))
            if len(connection.inbox) > MAX_CONTROL_LINE:
                connection.outbox += self._encode({"ok": False, "error": "line too long"})
                connection.inbox.clear()
        if connection.outbox:
            try:
                sent = connection.sock.send(connection.outbox)
                del connection.outbox[:sent]
            except BlockingIOError:
                pass
            except OSError:
                self._drop(connection)
                return
        events = selectors.EVENT_READ | (selectors.EVENT_WRITE if connection.outbox else 0)
        self.selector.modify(connection.sock, events, lambda m: self._serve(connection, m))

    @staticmethod
    def _encode(reply: dict[str, Any]) -> bytes:
        return json.dumps(reply).encode() + b"\n"

    def _answer(self, line: bytes) -> bytes:
        if not line.strip():
            return b""
        try:
            request = json.loads(line)
            if not isinstance(request, dict):
                raise ValueError("a request is a JSON object")
            reply = self.handle(request)
        except (ValueError, TypeError, KeyError) as exc:
            reply = {"ok": False, "error": str(exc) or type(exc).__name__}
        return self._encode(reply)

    def _drop(self, connection: _Connection) -> None:
        self.connections.pop(connection.sock.fileno(), None)
        with contextlib.suppress(KeyError, ValueError):
            self.selector.unregister(connection.sock)
        connection.sock.close()

    def close(self) -> None:
        for connection in list(self.connections.values()):
            self._drop(connection)
        with contextlib.suppress(KeyError, ValueError):
            self.selector.unregister(self.sock)
        self.sock.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


@dataclass
class Lateness:
    """How late (wall time) characters reached the host against their modelled time: the
    emulator's own scheduling delay, to tell it apart from a slow host."""

    writes: int = 0
    max_s: float = 0.0
    over_5ms: int = 0

    def add(self, late: float) -> None:
        self.writes += 1
        self.max_s = max(self.max_s, late)
        self.over_5ms += late > 0.005

    def to_dict(self) -> dict[str, Any]:
        return {"writes": self.writes, "max_ms": self.max_s * 1e3, "over_5ms": self.over_5ms}


@dataclass(frozen=True)
class EmulatorOptions:
    """What ``stewart emulator`` is started with (docs/emulator.md "Process and devices")."""

    link: Path
    control: Path
    config: ConsoleConfig = field(default_factory=ConsoleConfig)
    baud: int = 9600
    time_scale: float = 1.0
    start_lengths: tuple[float, ...] | None = None
    # A pipe's read end: its end of file means the process that started the emulator is gone.
    lifeline: int | None = None


def _number(request: dict[str, Any], name: str, low: float, high: float) -> float:
    value = request.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ValueError(f"{name} must be a number")
    if not low <= value <= high:
        raise ValueError(f"{name} must be within {low}…{high}, got {value}")
    return float(value)


def _count(request: dict[str, Any]) -> int:
    value = request.get("count")
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 1_000_000:
        raise ValueError("count must be an integer 0…1000000")
    return value


class Emulator:
    """The emulator's single loop: pty, control socket, signals and the chain (one owner)."""

    def __init__(self, options: EmulatorOptions):
        self.options = options
        self.clock = EmulatedClock(options.time_scale)
        self.chain = Chain(
            options.config.geometry, options.config.indexer, options.baud, options.start_lengths
        )
        self.selector = selectors.DefaultSelector()
        self.pty: PseudoTerminal | None = None
        self.host_open = False
        self._reading = False
        self._next_probe = 0.0
        self.reappear_at: float | None = None
        self.control: ControlServer | None = None
        self._stop = False
        self._wake_r, self._wake_w = socket.socketpair()
        self._old_handlers: dict[int, Any] = {}
        self.lateness = Lateness()

    # -- lifetime -----------------------------------------------------------------------------

    def open(self) -> dict[str, Any]:
        """Create the pty, its link and the control socket; return the ready line's fields."""
        for sock in (self._wake_r, self._wake_w):
            sock.setblocking(False)
        self.selector.register(self._wake_r, selectors.EVENT_READ, self._drain_wakeup)
        signal.set_wakeup_fd(self._wake_w.fileno())
        for sig in (signal.SIGTERM, signal.SIGINT):
            self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        if self.options.lifeline is not None:
            os.set_blocking(self.options.lifeline, False)
            self.selector.register(self.options.lifeline, selectors.EVENT_READ, self._on_lifeline)
        pty = self._install_pty()
        self.control = ControlServer(self.options.control, self.selector, self.handle_request)
        return {
            "link": os.fspath(self.options.link),
            "control": os.fspath(self.options.control),
            "pid": os.getpid(),
            "device": pty.device,
            "baud": self.options.baud,
            "time_scale": self.options.time_scale,
        }

    def close(self) -> None:
        self._forget_pty()
        if self.control is not None:
            self.control.close()
            self.control = None
        signal.set_wakeup_fd(-1)
        for sig, handler in self._old_handlers.items():
            signal.signal(sig, handler)
        self.selector.close()
        self._wake_r.close()
        self._wake_w.close()

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        self._stop = True

    def _on_lifeline(self, mask: int) -> None:
        assert self.options.lifeline is not None
        try:
            ended = not os.read(self.options.lifeline, 512)
        except BlockingIOError:
            return
        except OSError:
            ended = True
        if ended:
            self.selector.unregister(self.options.lifeline)
            self._stop = True

    def _drain_wakeup(self, mask: int) -> None:
        with contextlib.suppress(BlockingIOError):
            while self._wake_r.recv(512):
                pass

    def run(self) -> None:
        """Loop until SIGTERM/SIGINT: advance, deliver, then sleep until something is due."""
        while not self._stop:
            now = self.clock.now()
            self.chain.advance(now)
            self._deliver(now)
            if self.reappear_at is not None and now >= self.reappear_at:
                self._reappear()
            if self.pty is not None and not self.host_open and time.monotonic() >= self._next_probe:
                self._next_probe = time.monotonic() + self.pty.probe_interval
                self._read_master(0)
            self._update_reading()
            for key, mask in self.selector.select(self._timeout()):
                # An earlier callback of this batch may have closed this fd (vanish, a dropped
                # connection) or a new one may reuse its number: only current keys run.
                if self.selector.get_map().get(key.fd) is key:
                    key.data(mask)

    def _timeout(self) -> float | None:
        due = min(self.chain.next_event_time(), self.chain.next_output_time())
        if self.reappear_at is not None:
            due = min(due, self.reappear_at)
        delays = [] if math.isinf(due) else [self.clock.wall_delay(due)]
        if self.pty is not None and not self.host_open:
            delays.append(max(0.0, self._next_probe - time.monotonic()))
        return min(delays) if delays else None

    # -- the pty ------------------------------------------------------------------------------

    def _update_reading(self) -> None:
        want = self.pty is not None and self.host_open
        want = want and self.chain.rx_backlog < RX_BACKLOG_LIMIT
        if want and not self._reading:
            assert self.pty is not None
            self.selector.register(self.pty.master, selectors.EVENT_READ, self._read_master)
        elif self._reading and not want and self.pty is not None:
            self.selector.unregister(self.pty.master)
        self._reading = want

    def _read_master(self, mask: int) -> None:
        if self.pty is None:
            return
        try:
            data = os.read(self.pty.master, READ_CHUNK)
        except BlockingIOError:
            self.host_open = True  # a slave is open, nothing written yet
            return
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self._host_closed()
            return
        if not data:
            self._host_closed()
            return
        self.host_open = True
        self.chain.receive(data, self.clock.now())

    def _host_closed(self) -> None:
        """No slave is open: EIO until one is; probe instead of polling a hung-up fd."""
        if self._reading and self.pty is not None:
            self.selector.unregister(self.pty.master)
        self._reading = False
        self.host_open = False
        self._next_probe = time.monotonic() + (
            PROBE_INTERVAL_S if self.pty is None else self.pty.probe_interval
        )

    def _deliver(self, now: float) -> None:
        due = self.chain.next_output_time()
        data = self.chain.take_output(now)
        if not data or self.pty is None or not self.host_open:
            return  # nobody listening: the characters are lost, as on a real line
        self.lateness.add((now - due) / self.clock.scale)
        try:
            os.write(self.pty.master, data)  # a host that does not read loses what overflows
        except BlockingIOError:
            pass
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            self._host_closed()

    def _install_pty(self) -> PseudoTerminal:
        pty = self.pty = PseudoTerminal(self.options.link, self.options.baud)
        self.host_open = False
        self._next_probe = time.monotonic()
        if pty.watch is not None:
            self.selector.register(pty.watch.fd, selectors.EVENT_READ, self._host_opened)
        return pty

    def _host_opened(self, mask: int) -> None:
        assert self.pty is not None and self.pty.watch is not None
        self.pty.watch.drain()
        if not self.host_open:
            self._read_master(0)

    def _forget_pty(self) -> None:
        if self.pty is None:
            return
        if self._reading:
            self.selector.unregister(self.pty.master)
        if self.pty.watch is not None:
            self.selector.unregister(self.pty.watch.fd)
        self._reading = False
        self.host_open = False
        self.pty.close()
        self.pty = None

    def vanish(self, seconds: float) -> None:
        """Close the port and remove the link; a new pty appears at the link after ``seconds``."""
        now = self.clock.now()
        self._forget_pty()
        self.chain.line_reset(now)
        self.reappear_at = now + seconds

    def _reappear(self) -> None:
        self.reappear_at = None
        self.chain.line_reset(self.clock.now())
        self._install_pty()

    # -- the control channel ------------------------------------------------------------------

    def handle_request(self, request: dict[str, Any]) -> dict[str, Any]:
        """One control request (docs/emulator.md "Control channel")."""
        now = self.clock.now()
        self.chain.advance(now)
        op = request.get("op")
        faults = self.chain.faults
        if op == "drop":
            faults.drop = _count(request)
        elif op == "garble":
            faults.garble = _count(request)
        elif op == "mute":
            unit = self.chain.unit(request.get("unit"))
            on = request.get("on", True)
            if not isinstance(on, bool):
                raise ValueError("on must be true or false")
            (faults.mute.add if on else faults.mute.discard)(unit.address)
        elif op == "slow":
            unit = self.chain.unit(request.get("unit"))
            delay = _number(request, "delay", 0.0, 3600.0)
            if delay > 0.0:
                faults.slow[unit.address] = delay
            else:
                faults.slow.pop(unit.address, None)
        elif op == "trip":
            unit = self.chain.unit(request.get("unit"))
            direction = request.get("direction")
            if direction not in ("+", "-"):
                raise ValueError('direction must be "+" or "-"')
            unit.trip(now, 1 if direction == "+" else -1)
        elif op == "reset":
            self.chain.unit(request.get("unit")).reset(now)
        elif op == "vanish":
            self.vanish(_number(request, "seconds", 0.0, 3600.0))
        elif op == "clear":
            faults.drop = faults.garble = 0
            faults.mute.clear()
            faults.slow.clear()
            if self.reappear_at is not None:
                self._reappear()
        elif op != "state":
            raise ValueError(f"unknown op {op!r}")
        return {"ok": True, **self.state(now)}

    def state(self, now: float) -> dict[str, Any]:
        return {
            **self.chain.state(now),
            "link": os.fspath(self.options.link),
            "device": None if self.pty is None else self.pty.device,
            "host_open": self.host_open,
            "vanished": self.pty is None,
            "reappears_at": self.reappear_at,
            "time_scale": self.options.time_scale,
            "baud": self.options.baud,
            "lateness": self.lateness.to_dict(),
        }


def run_emulator(
    options: EmulatorOptions, ready: Callable[[dict[str, Any]], None] | None = None
) -> None:
    """Run until SIGTERM/SIGINT; ``ready`` gets the ready line's fields once it is listening."""
    emulator = Emulator(options)
    try:
        info = emulator.open()
        if ready is not None:
            ready(info)
        emulator.run()
    finally:
        emulator.close()


# -- command line -----------------------------------------------------------------------------


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value) or not 0.0 < value <= 10_000.0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a number in (0, 10000]")
    return value


def _baud(text: str) -> int:
    if not text.isdigit() or int(text) not in BAUD_RATES:
        raise argparse.ArgumentTypeError(f"baud must be one of {list(BAUD_RATES)}")
    return int(text)


def _descriptor(text: str) -> int:
    try:
        fd = int(text)
        os.fstat(fd)
    except (ValueError, OSError):
        raise argparse.ArgumentTypeError(f"{text!r} is not an open file descriptor") from None
    return fd


def add_emulator_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--link", required=True, metavar="PATH", help="symlink to the pty slave")
    parser.add_argument(
        "--control", metavar="PATH", help="control socket (default: PATH.control next to --link)"
    )
    parser.add_argument("--config", metavar="FILE.toml", help="console configuration")
    parser.add_argument(
        "--baud", type=_baud, help="line rate for line timing (default: [serial] baud)"
    )
    parser.add_argument(
        "--time-scale", type=_positive_float, default=1.0, metavar="K", help="run K× wall time"
    )
    parser.add_argument(
        "--start-lengths",
        nargs=6,
        type=_positive_float,
        metavar="L",
        help="leg lengths at power-up (default: the home pose's)",
    )
    parser.add_argument(
        "--lifeline",
        type=_descriptor,
        metavar="FD",
        help="an inherited pipe's read end: exit when it closes (its writer is gone)",
    )
    parser.set_defaults(func=cmd_emulator)


def options_from_args(args: argparse.Namespace) -> EmulatorOptions:
    config = ConsoleConfig() if args.config is None else ConsoleConfig.from_toml(args.config)
    link = Path(args.link).absolute()
    control = (
        Path(args.control).absolute() if args.control else link.with_name(link.name + ".control")
    )
    return EmulatorOptions(
        link=link,
        control=control,
        config=config,
        baud=config.serial.baud if args.baud is None else args.baud,
        time_scale=args.time_scale,
        start_lengths=None if args.start_lengths is None else tuple(args.start_lengths),
        lifeline=args.lifeline,
    )


def _print_ready(info: dict[str, Any]) -> None:
    print(json.dumps(info), flush=True)


def cmd_emulator(args: argparse.Namespace) -> int:
    run_emulator(options_from_args(args), ready=_print_ready)
    return 0


def register_emulator_command(sub: Any) -> None:
    """Add ``stewart emulator`` to the CLI's subparsers."""
    parser = sub.add_parser("emulator", help="emulate the six-indexer chain on a pseudo-terminal")
    add_emulator_arguments(parser)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m server.emulator", description=__doc__)
    add_emulator_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return cmd_emulator(args)
    except (ValueError, OSError) as exc:
        print(f"emulator: error: {exc}", file=sys.stderr)
        return 2


# -- starting it from Python ------------------------------------------------------------------


def control_request(
    path: str | Path, request: dict[str, Any], timeout: float = 5.0
) -> dict[str, Any]:
    """Send one control request and return the reply (one connection per request)."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout)
        sock.connect(os.fspath(path))
        sock.sendall(json.dumps(request).encode() + b"\n")
        reply = bytearray()
        while not reply.endswith(b"\n"):
            chunk = sock.recv(65536)
            if not chunk:
                raise ConnectionError("emulator closed the control connection")
            reply += chunk
    result: dict[str, Any] = json.loads(reply)
    return result


@dataclass
class EmulatorProcess:
    """A running ``python -m server.emulator`` subprocess and its paths."""

    process: subprocess.Popen[str]
    link: Path
    control: Path
    info: dict[str, Any]

    @property
    def pid(self) -> int:
        return self.process.pid

    @classmethod
    def spawn(
        cls,
        link: str | Path,
        *,
        control: str | Path | None = None,
        config_path: str | Path | None = None,
        baud: int | None = None,
        time_scale: float = 1.0,
        start_lengths: Sequence[float] | None = None,
        ready_timeout: float = 15.0,
        command: Sequence[str] = (sys.executable, "-m", "server.emulator"),
    ) -> EmulatorProcess:
        """Start the emulator and wait (bounded) for its ready line."""
        argv = [*command, "--link", os.fspath(link), "--time-scale", repr(time_scale)]
        if control is not None:
            argv += ["--control", os.fspath(control)]
        if config_path is not None:
            argv += ["--config", os.fspath(config_path)]
        if baud is not None:
            argv += ["--baud", str(baud)]
        if start_lengths is not None:
            argv += ["--start-lengths", *(repr(float(v)) for v in start_lengths)]
        process = subprocess.Popen(
            argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True
        )
        try:
            info = _read_ready_line(process, ready_timeout)
        except BaseException:
            process.kill()
            process.wait()
            raise
        return cls(process, Path(info["link"]), Path(info["control"]), info)

    def request(self, op: str, **fields: Any) -> dict[str, Any]:
        reply = control_request(self.control, {"op": op, **fields})
        if not reply.get("ok"):
            raise RuntimeError(f"emulator refused {op}: {reply.get('error')}")
        return reply

    def terminate(self, timeout: float = 5.0) -> int:
        """SIGTERM by pid, then SIGKILL if it has not exited within ``timeout``."""
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        if self.process.stdout is not None:
            self.process.stdout.close()
        return self.process.returncode

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc: object) -> None:
        self.terminate()


def _read_ready_line(process: subprocess.Popen[str], timeout: float) -> dict[str, Any]:
    assert process.stdout is not None
    with selectors.DefaultSelector() as selector:
        selector.register(process.stdout, selectors.EVENT_READ)
        if not selector.select(timeout):
            raise TimeoutError(f"emulator did not report ready within {timeout} s")
    line = process.stdout.readline()
    if not line:
        raise RuntimeError(f"emulator exited with status {process.wait()} before it was ready")
    info: dict[str, Any] = json.loads(line)
    return info


if __name__ == "__main__":
    sys.exit(main())
